"""The design space: graph genotypes and what they decode into.

``genotype`` (populations and the design space), ``graph`` (the edge rule, decoding),
``phenotype`` (element densities on the background mesh), ``geometry`` (exact outlines with
Shapely), ``descriptors`` (behavioural features), ``parts`` (0/1 parts on a refined mesh).
Nothing here imports the search, the tasks or what reads a run.
"""

"""The search: Pareto Dominated Novelty Search and its parts.

``engine`` (``PDNS`` over the ``EngineState`` pytree), ``competition`` (dominated novelty,
constraint domination, truncation), ``selection``, ``operators`` (graph crossover and
mutations), ``refine`` and ``polish`` (gradient-assisted variation and fixed-topology polish),
``metrics`` (hypervolume, IGD, coverage), ``benchmark_problems`` (ZDT1, DTLZ2). It may import
the design space, nothing above it.
"""

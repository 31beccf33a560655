"""What reads a finished run: plots, the report, exports, the Pareto analysis, the studies.

``plot`` (a design as Fig. 1 A-C, run plots), ``scene_plot`` (grasp scenes and frames),
``drawing`` (matplotlib helpers both plotting modules use), ``run_folder`` (a run folder
opened for reading), ``report`` (the HTML page), ``export`` (SVG/DXF/STL/JSON), ``analyse``
(front statistics), ``studies`` (robustness under offsets and unseen objects). The commands
are ``python -m pdns_jax.plot``, ``.report``, ``.export`` and ``.analyse``.
"""

"""What every task gives the engine and the run: one batched, jittable evaluation.

A task is static configuration (close over it in ``jit``) with these members:

- ``name``, ``n_objectives``, ``objective_names`` (for logs and plots);
- ``space`` (:class:`~pdns_jax.design.genotype.DesignSpace`), ``rasteriser``
  (:class:`~pdns_jax.design.phenotype.Rasteriser`), ``mesh`` (the background mesh), ``region`` (the
  admissible region as Shapely geometry, or None) and ``volume_limit``;
- ``design(nodes, alive) -> (graph, densities [nely, nelx])`` for one design;
- ``evaluate(population) -> Evaluation`` for a batch.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax


class Evaluation(NamedTuple):
    """Per-design results of one batch (leading axis: designs).

    Attributes:
      objectives: ``[B, m]`` minimised.
      descriptors: ``[B, d]`` in [0, 1].
      constraints: ``[B]``, feasible when ``<= 0`` (each task documents its rule).
      status: ``[B]`` int32, 0 when every simulation of the design converged, else the status
        of the first one that did not (:class:`fem_jax.newton.NewtonStatus` or
        :class:`fem_jax.solvers.SolveStatus`).
      overflow: ``[B]`` int32 rasteriser truncation (0: exact densities).
      extras: task-specific per-design arrays (leading axis ``B``; ``{}`` when none), e.g. the
        grasp task's per-scenario statuses and time histories.
    """

    objectives: jax.Array
    descriptors: jax.Array
    constraints: jax.Array
    status: jax.Array
    overflow: jax.Array
    extras: Any = {}

"""Tasks: the only bridge from graph designs to simulations.

``structural`` binds the linear-FEM benchmarks (MBB beam, force inverter, compliant gripper);
``grasp`` the four soft-gripper grasp scenarios. Both follow :mod:`pdns_jax.tasks.base`.
"""

from __future__ import annotations

from pdns_jax.tasks.base import Evaluation
from pdns_jax.tasks.structural import StructuralTask, boundary_points

__all__ = ["Evaluation", "StructuralTask", "GraspTask", "boundary_points", "make_task"]


_TASKS: dict = {}


def make_task(config):
    """The task of a validated :class:`pdns_jax.runtime.config.Config`.

    Tasks are cached per defining settings (task, genotype, descriptor, grasp set-up,
    scenarios), so a resumed or repeated run in the same process reuses its compiled
    simulations.
    """
    key = repr((config.task, config.genotype, config.descriptor, config.grasp, config.scenario))
    if key not in _TASKS:
        if config.task.name == "grasp":
            from pdns_jax.tasks.grasp import make_grasp_task as build
        else:
            from pdns_jax.tasks.structural import make_structural_task as build
        _TASKS[key] = build(config)
    return _TASKS[key]


def __getattr__(name):
    if name == "GraspTask":
        from pdns_jax.tasks.grasp import GraspTask

        return GraspTask
    raise AttributeError(name)

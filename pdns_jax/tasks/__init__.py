"""Tasks: the only bridge from graph designs to simulations.

``structural`` binds the linear-FEM benchmarks (MBB beam, force inverter, compliant gripper);
``grasp`` the four soft-gripper grasp scenarios. Both follow :mod:`pdns_jax.tasks.base`.
"""

from __future__ import annotations

from pdns_jax.tasks.base import Evaluation
from pdns_jax.tasks.structural import StructuralTask, boundary_points

__all__ = ["Evaluation", "StructuralTask", "GraspTask", "boundary_points", "make_task"]


def make_task(config):
    """The task of a validated :class:`pdns_jax.config.Config`."""
    if config.task.name == "grasp":
        from pdns_jax.tasks.grasp import make_grasp_task

        return make_grasp_task(config)
    from pdns_jax.tasks.structural import make_structural_task

    return make_structural_task(config)


def __getattr__(name):
    if name == "GraspTask":
        from pdns_jax.tasks.grasp import GraspTask

        return GraspTask
    raise AttributeError(name)

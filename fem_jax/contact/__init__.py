"""Incremental Potential Contact in 2D: barrier, obstacles, contact boundary, friction.

See ``docs/contact.md``. Public: :class:`Wall`, :class:`Disc`, :class:`Polygon` (rigid
obstacles), :class:`SoftDisc` (a deformable object on its own mesh), :class:`ContactModel`
(options a scene declares), :class:`ContactTerm` and :class:`SoftContactTerm` (terms of the
incremental potential), :class:`ContactLayer` (the simulator's view of a scene's contact),
:func:`staircase_surface` and the barrier primitives.
"""

from fem_jax.contact.barrier import (
    barrier,
    friction_f0,
    friction_f1,
    point_segment_sq_distance,
    segment_parameter,
)
from fem_jax.contact.layer import ContactLayer
from fem_jax.contact.obstacles import Disc, Polygon, Wall
from fem_jax.contact.soft import SoftContactTerm, SoftDisc
from fem_jax.contact.surface import Surface, staircase_surface
from fem_jax.contact.term import ContactModel, ContactTerm

__all__ = ["barrier", "friction_f0", "friction_f1", "point_segment_sq_distance",
           "segment_parameter", "Wall", "Disc", "Polygon", "Surface", "staircase_surface",
           "ContactModel", "ContactTerm", "SoftDisc", "SoftContactTerm", "ContactLayer"]

"""Load stepping: quasi-static and implicit Newmark (average acceleration), ``lax.scan`` over steps.

Both are written as incremental potentials minimised by :func:`~fem_jax.newton.newton_solve`
at each step ``n -> n + 1`` (time ``t_{n+1} = (n + 1) dt``)::

    quasi-static:  E(u) = Psi(u) - f_{n+1} . u
    Newmark:       E(u) = Psi(u) - f_{n+1} . u + |u - u_tilde|_M^2 / (2 beta dt^2),
                   u_tilde = u_n + dt v_n + dt^2 (1/2 - beta) a_n,   beta = 1/4, gamma = 1/2,

whose stationarity is ``M a_{n+1} + f_int(u_{n+1}) = f_{n+1}`` with
``a_{n+1} = (u_{n+1} - u_tilde) / (beta dt^2)``, ``v_{n+1} = v_n + dt ((1 - gamma) a_n +
gamma a_{n+1})`` (Kane, Marsden, Ortiz & West 2000). Displacement control: the DOFs in
``scene.dirichlet`` follow ``dirichlet_path[n]`` (e.g. pads translated along a path, see
:func:`pad_dirichlet`); nodes touching no material are held at zero.

The scene is static configuration: which terms exist (inertia on/off, material model, loads,
contact with or without friction) is decided when the simulator is built, so an effect a scene
does not ask for is not computed: a scene without contact builds no contact term.

Contact (``scene.contact``, :mod:`fem_jax.contact`): the contact boundary is derived from the
densities once per simulation; a design whose boundary overflows its capacity or whose start
configuration touches an obstacle is not simulated (``CAPACITY_EXCEEDED``,
``START_INTERSECTING``). Rigid obstacles listed in ``ContactModel.moving`` follow ``pose_path``:
their poses are held DOFs appended to ``u``, driven like the pads (Newton's predictor moves
the body with them, the step filter sees their motion). With friction each load step is solved
``friction_iterations`` times at most, the lagged normal forces and tangents refreshed from the
last solution in between.

Adaptive load stepping (``scene.adaptive``, :class:`AdaptiveSteps`, quasi-static only): each
step of the path is a *keyframe*; between keyframes the path is interpolated linearly and
walked in substeps of ``2^-level`` steps, the first one the shortest. A substep is cut in half
(from the same state) when Newton fails or needs more than ``cut_iters`` iterations, or when
the pads' reactions or the contact force depart from their linear extrapolation over the last
two substeps by more than ``rtol`` of their scale (contact starts, slip, ride-over), down to
``2^-levels`` steps; it grows again (doubles) where that error stays below ``rtol / 4``. Every
keyframe ends a substep. Each accepted substep is a row of the :class:`History` (``t`` holds
its place on the path in steps, so integrals over the stroke see what the substeps resolve);
the rows are ``rows_per_step * n_steps`` at most, and when
they run out the remaining keyframes are reached without cutting (``History.refine_denied``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from fem_jax.contact import ContactModel
from fem_jax.contact.layer import ContactLayer
from fem_jax.hyperelastic import ElasticTerm, VoidModel
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonConfig, NewtonStatus, newton_solve
from fem_jax.potential import IncrementalPotential, InertiaTerm, LoadTerm

__all__ = ["Scene", "AdaptiveSteps", "History", "ContactHistory", "make_simulator",
           "pad_dirichlet"]

_BETA, _GAMMA = 0.25, 0.5
_T_EPS = 1e-9  # path positions (in steps) closer than this are the same keyframe


@dataclasses.dataclass(frozen=True)
class AdaptiveSteps:
    """Static options of adaptive load stepping (module docstring).

    Attributes:
      levels: a step is cut into ``2^levels`` substeps at most (0: uniform steps, the path's).
      rtol: largest departure of the reactions and the contact force from their linear
        extrapolation, relative to the largest value seen so far, that a substep may have.
      rows_per_step: the History holds ``rows_per_step * n_steps`` rows (accepted substeps).
      cut_iters: Newton budget of a substep that can still be cut: one that needs more is cut
        (a substep at the last level, or with no rows to spare, has the scene's full budget).
    """

    levels: int = 3
    rtol: float = 0.05
    rows_per_step: int = 4
    cut_iters: int = 12

    def __post_init__(self):
        if not (isinstance(self.levels, int) and 0 <= self.levels <= 20):
            raise ValueError(f"AdaptiveSteps: levels must be an int in [0, 20], got "
                             f"{self.levels!r}")
        if not self.rtol > 0:
            raise ValueError(f"AdaptiveSteps: rtol must be > 0, got {self.rtol!r}")
        for name in ("rows_per_step", "cut_iters"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"AdaptiveSteps: {name} must be an int >= 1, got {value!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """Static description of a simulation (close over it; hashable by identity).

    Attributes:
      mesh: the structured background mesh.
      dirichlet: bool ``[n_dofs]``, displacement-controlled DOFs (supports and pads).
      pad_of_dof: int ``[n_dofs]``, pad index of each controlled DOF (``-1``: none); reactions
        are summed per pad and component.
      n_pads: number of pads (>= 1 when ``pad_of_dof`` uses them).
      material, void: the solid and its density interpolation.
      inertia: Newmark dynamics (True) or quasi-static stepping (False).
      loads: whether a dead-load path ``f_ext`` is applied (False: no load term at all).
      dt: step length (s); only the inertia term reads it.
      newton: Newton options.
      coords: optional mapped reference node coordinates ``[n_nodes, 2]`` (mm).
      linear_solve: the Newton linear solver (default :func:`fem_jax.solvers.solve_spd`).
      record_dofs: int ``[n_rec]`` DOFs whose displacement is recorded after every step
        (``History.u_record``); default none. Ids ``>= mesh.n_dofs`` are the deformable
        object's DOFs (``n_dofs + j`` is the object's DOF ``j``).
      contact: a :class:`~fem_jax.contact.ContactModel` (obstacles, barrier and friction
        options) or ``None`` for no contact at all.
      adaptive: :class:`AdaptiveSteps` or ``None`` (one solve per step of the path).
      extrapolate: quasi-static only: start each step's Newton solve from the last step's
        increment, scaled to this step's (where the controlled DOFs move along the same
        direction and the extrapolated state is admissible: no inversion, no contact crossed),
        instead of the tangent predictor from the last state.
      material_elements: optional sorted int ``[n_m]``, the only elements that may hold
        material (a design's admissible region): the finite-strain part of the elastic energy
        is computed on these alone (:class:`~fem_jax.hyperelastic.ElasticTerm`); a design with
        material elsewhere is not simulated (``INVALID_INPUT``).
    """

    mesh: StructuredMesh
    dirichlet: np.ndarray
    pad_of_dof: np.ndarray
    n_pads: int
    material: Material = Material()
    void: VoidModel = VoidModel()
    inertia: bool = False
    loads: bool = False
    dt: float = 1.0
    newton: NewtonConfig = NewtonConfig()
    coords: np.ndarray | None = None
    linear_solve: object = None
    record_dofs: np.ndarray | None = None
    contact: ContactModel | None = None
    adaptive: AdaptiveSteps | None = None
    extrapolate: bool = False
    material_elements: np.ndarray | None = None

    def __post_init__(self):
        n = self.mesh.n_dofs
        if np.shape(self.dirichlet) != (n,) or np.asarray(self.dirichlet).dtype != bool:
            raise ValueError(f"Scene: dirichlet must be bool [{n}], got {np.shape(self.dirichlet)}")
        pad = np.asarray(self.pad_of_dof)
        if pad.shape != (n,) or pad.min() < -1 or pad.max() >= max(self.n_pads, 1):
            raise ValueError(f"Scene: pad_of_dof must be int [{n}] in [-1, n_pads), got range "
                             f"[{pad.min()}, {pad.max()}] for n_pads={self.n_pads}")
        if np.any((pad >= 0) & ~np.asarray(self.dirichlet)):
            raise ValueError("Scene: every pad DOF must be a dirichlet DOF")
        if not self.dt > 0:
            raise ValueError(f"Scene: dt must be > 0, got {self.dt!r}")
        if self.inertia and not self.material.density > 0:
            raise ValueError("Scene: inertia needs material.density > 0")
        if self.adaptive is not None and not isinstance(self.adaptive, AdaptiveSteps):
            raise ValueError(f"Scene: adaptive must be AdaptiveSteps or None, got "
                             f"{type(self.adaptive).__name__}")
        if self.adaptive is not None and self.inertia:
            raise ValueError("Scene: adaptive load stepping is quasi-static only (inertia=False)")
        if self.extrapolate and self.inertia:
            raise ValueError("Scene: extrapolate is quasi-static only (inertia=False)")
        rec = np.zeros(0, np.int64) if self.record_dofs is None else np.asarray(self.record_dofs)
        soft = None if self.contact is None else getattr(self.contact, "soft", None)
        n_rec = n + (soft.mesh.n_dofs if soft is not None else 0)
        if rec.ndim != 1 or (rec.size and (rec.min() < 0 or rec.max() >= n_rec)):
            raise ValueError(f"Scene: record_dofs must be 1-D DOF ids in [0, {n_rec})")
        object.__setattr__(self, "record_dofs", rec.astype(np.int64))
        if self.contact is not None and not isinstance(self.contact, ContactModel):
            raise ValueError(f"Scene: contact must be a ContactModel or None, got "
                             f"{type(self.contact).__name__}")
        if self.contact is not None:
            if self.coords is not None:
                raise ValueError("Scene: contact on mapped coordinates is not supported")
            if not self.contact.solid_threshold > self.void.node_threshold:
                raise ValueError(f"Scene: contact.solid_threshold ({self.contact.solid_threshold})"
                                 f" must exceed void.node_threshold ({self.void.node_threshold})")
            soft = self.contact.soft
            if soft is not None and self.inertia:
                raise ValueError("Scene: inertia with a deformable object is not supported")
            if soft is not None and soft.material.thickness != self.material.thickness:
                raise ValueError(f"Scene: the soft object's thickness ({soft.material.thickness})"
                                 f" must equal the body's ({self.material.thickness})")


def pad_dirichlet(mesh: StructuredMesh, pads, translations):
    """Displacement control of rigid pads: node sets translated along paths.

    Args:
      mesh: the mesh.
      pads: sequence of node-id arrays (one per pad; a support is a pad with a zero path).
      translations: ``[n_steps, n_pads, 2]`` pad displacement (mm) at the end of each step.

    Returns:
      ``(dirichlet bool [n_dofs], pad_of_dof int [n_dofs], path float64 [n_steps, n_dofs])``.
    """
    tr = np.asarray(translations, dtype=np.float64)
    if tr.ndim != 3 or tr.shape[1:] != (len(pads), 2):
        raise ValueError(f"translations must be [n_steps, {len(pads)}, 2], got {tr.shape}")
    dirichlet = np.zeros(mesh.n_dofs, bool)
    pad_of_dof = np.full(mesh.n_dofs, -1, np.int32)
    path = np.zeros((tr.shape[0], mesh.n_dofs))
    for p, nodes in enumerate(pads):
        nodes = np.asarray(nodes, dtype=np.int64)
        if np.any(dirichlet[2 * nodes]):
            raise ValueError(f"pad {p} shares nodes with an earlier pad")
        for c in range(2):
            dirichlet[2 * nodes + c] = True
            pad_of_dof[2 * nodes + c] = p
            path[:, 2 * nodes + c] = tr[:, p, c][:, None]
    return dirichlet, pad_of_dof, path


class ContactHistory(NamedTuple):
    """Contact outputs of one simulation (leading batch axis under ``vmap``).

    Attributes:
      force_normal, force_tangential: ``[n_steps, 2]`` force of the body on the reported
        objects (N): barrier (normal) and friction (tangential) parts, summed over pairs.
      length: ``[n_steps]`` contact length on the reported objects (mm): boundary segments
        whose pressure (their pairs' normal force over the segment's area) exceeds
        ``contact_pressure_rel * E``, projected on the tangent of that force.
      area: ``[n_steps]`` that length times the out-of-plane thickness (mm^2).
      min_distance: ``[n_steps]`` smallest distance of any pair, walls included (mm).
      kappa: ``[n_steps]`` barrier stiffness used in each step (N/mm^5).
      friction_updates: ``[n_steps]`` lagged-friction solves of each step.
      object_energy: ``[n_steps]`` strain energy of a deformable object (N mm; 0 if rigid).
      pair_overflow: ``[n_steps]`` body-object segment pairs that carry energy beyond the
        slots of ``pair_capacity``, plus body segment pairs within reach of each other beyond
        ``self_capacity`` (both get no energy and no Hessian); a step that ends with any is
        ``CAPACITY_EXCEEDED``; always 0 for rigid objects without self-contact.
      self_pairs: ``[n_steps]`` segment pairs of the body within dhat of each other (0 without
        self-contact).
      obstacle_force: ``[n_steps, n_moving, 3]`` force (N, x and y) and moment (N mm,
        counter-clockwise, about the obstacle's anchor where it is now) of the body on each
        moving obstacle, barrier and friction together; empty without moving obstacles. A
        failed step keeps the last converged step's, as the reactions do.
      segments: int32, contact segments of the design.
      start_segment, start_pair, start_distance: the closest pair at the start (segment slot,
        pair index in obstacle order; -1, -1 for the deformable object; -1, -2 for a pair of the
        body's own segments) and its distance (mm); ``<= 0`` gives ``START_INTERSECTING``.
      object_u: ``[n_object_dofs]`` final displacement of a deformable object (mm; empty if
        rigid), on the object's mesh.
    """

    force_normal: jax.Array
    force_tangential: jax.Array
    length: jax.Array
    area: jax.Array
    min_distance: jax.Array
    kappa: jax.Array
    friction_updates: jax.Array
    object_energy: jax.Array
    pair_overflow: jax.Array
    self_pairs: jax.Array
    obstacle_force: jax.Array
    segments: jax.Array
    start_segment: jax.Array
    start_pair: jax.Array
    start_distance: jax.Array
    object_u: jax.Array


class History(NamedTuple):
    """Result of one simulation (leading batch axis under ``vmap``).

    Attributes:
      u, v: displacement (mm) and velocity (mm/s) ``[n_dofs]`` after the last step.
      reactions: ``[n_steps, n_pads, 2]`` force each pad applies to the body (N).
      strain_energy, kinetic_energy: ``[n_steps]`` (N mm); kinetic is zero without inertia.
      load_work: ``[n_steps]`` ``f_{n} . u_n`` (N mm), zero without loads.
      pad_work: ``[n_steps]`` cumulative work of the pads on the body (N mm, trapezoid rule;
        moving obstacles' work is not in it).
      u_record: ``[n_steps, n_rec]`` displacement (mm) of ``scene.record_dofs`` after each step.
      iterations, step_status: ``[n_steps]`` Newton iterations and :class:`NewtonStatus`.
      status: int32, ``CONVERGED`` or the status of the first failed step (later steps are not
        attempted and repeat the last accepted state).
      failed_step: int32, index of that step or -1.
      t: ``[n_steps]`` place on the path (in steps: row ``i`` of a uniform run is ``i + 1``)
        of each row's end state.
      n_rows: int32, rows filled (``n_steps`` without adaptive stepping).
      refine_denied: bool, adaptive stepping wanted to cut a substep but the rows had run out.

    With adaptive stepping (``scene.adaptive``) every ``[n_steps]`` axis above is ``[n_rows
    capacity]`` instead, one row per accepted substep; rows past ``n_rows`` repeat the last
    one (same ``t``, zero iterations), so sums and trapezoids over the rows are unaffected.
    """

    u: jax.Array
    v: jax.Array
    reactions: jax.Array
    strain_energy: jax.Array
    kinetic_energy: jax.Array
    load_work: jax.Array
    pad_work: jax.Array
    u_record: jax.Array
    iterations: jax.Array
    step_status: jax.Array
    status: jax.Array
    failed_step: jax.Array
    t: jax.Array
    n_rows: jax.Array
    refine_denied: jax.Array
    contact: ContactHistory | None = None


def make_simulator(scene: Scene):
    """Build ``simulate(densities, dirichlet_path, load_path=None, u0=None, v0=None,
    pose_path=None)``.

    ``densities`` ``[nely, nelx]`` in [0, 1]; ``dirichlet_path`` ``[n_steps, n_dofs]`` (mm,
    read on ``scene.dirichlet``); ``load_path`` ``[n_steps, n_dofs]`` (N, required iff
    ``scene.loads``); ``u0``, ``v0`` ``[n_dofs]`` initial state (default at rest);
    ``pose_path`` ``[n_steps, n_moving, 3]`` the pose ``(tx, ty, theta)`` (mm, mm, rad) of each
    moving obstacle (``scene.contact.moving``) at the end of each step, from the rest pose
    ``(0, 0, 0)`` (required iff the scene has moving obstacles). Returns a
    :class:`History`. One design per call: ``jax.vmap`` it over designs (and ``jit``).
    ``simulate.potential`` is the incremental potential it minimises (its terms are the
    effects the scene declares) and ``simulate.contact`` the
    :class:`~fem_jax.contact.layer.ContactLayer` or ``None``.
    """
    mesh = scene.mesh
    elastic = ElasticTerm.create(mesh, scene.material, scene.void, scene.coords,
                                 material_elements=scene.material_elements)
    terms = [elastic]
    if scene.loads:
        terms.append(LoadTerm())
    if scene.inertia:
        terms.append(InertiaTerm.create(mesh))
    solve = scene.linear_solve
    if solve is None:
        from fem_jax.solvers import solve_spd as solve
    contact = None
    n1, n2, n3 = mesh.n_dofs, 0, 0
    solver_mesh = mesh
    if scene.contact is not None:
        contact = ContactLayer.create(mesh, scene.contact, scene.material, scene.coords)
        terms = contact.terms(terms)
        n2, n3 = contact.n_object_dofs, contact.n_pose_dofs
        solver_mesh = contact.solver_mesh
        solve = contact.linear_solve(solve)
    potential = IncrementalPotential(tuple(terms))
    dirichlet = jnp.asarray(scene.dirichlet)
    pad_of_dof = jnp.asarray(scene.pad_of_dof)
    comp = jnp.arange(mesh.n_dofs) % 2
    seg = jnp.where(pad_of_dof >= 0, 2 * pad_of_dof + comp, 2 * max(scene.n_pads, 1))
    n_seg = 2 * max(scene.n_pads, 1) + 1
    record = jnp.asarray(scene.record_dofs)
    held_object = jnp.asarray(np.zeros(0, bool) if contact is None else contact.object_fixed())
    # Moving obstacles' rotations are held DOFs whose gradient is a moment (N mm), not a
    # reaction force: left out of Newton's force scale.
    dof = np.arange(n1 + n2 + n3)
    not_angle = None if n3 == 0 else jnp.asarray((dof < n1 + n2) | ((dof - n1 - n2) % 3 != 2))

    def full(x_body, fill=0.0):
        """A body vector ``[n1]`` extended over the object's DOFs and the poses ``[n1 + n2 +
        n3]``."""
        if n2 + n3 == 0:
            return x_body
        return jnp.concatenate([x_body, jnp.full((n2 + n3,), fill, x_body.dtype)])

    def simulate(densities, dirichlet_path, load_path=None, u0=None, v0=None, pose_path=None):
        n_steps = dirichlet_path.shape[0]
        if pose_path is not None:
            pose_path = jnp.asarray(pose_path)
        if (pose_path is not None) != (n3 > 0):
            raise ValueError(f"pose_path must be given iff the scene has moving obstacles "
                             f"({n3 // 3} here)")
        if pose_path is not None and pose_path.shape != (n_steps, n3 // 3, 3):
            raise ValueError(f"pose_path must be [{n_steps}, {n3 // 3}, 3], got "
                             f"{pose_path.shape}")
        if dirichlet_path.shape != (n_steps, mesh.n_dofs):
            raise ValueError(f"dirichlet_path must be [n_steps, {mesh.n_dofs}], got "
                             f"{dirichlet_path.shape}")
        if scene.loads != (load_path is not None):
            raise ValueError(f"load_path must be given iff scene.loads (= {scene.loads})")
        if load_path is not None and load_path.shape != dirichlet_path.shape:
            raise ValueError(f"load_path must be {dirichlet_path.shape}, got {load_path.shape}")
        dtype = jnp.result_type(densities)
        if not jnp.issubdtype(dtype, jnp.inexact):
            dtype = jnp.result_type(float)
        u0 = jnp.zeros(mesh.n_dofs, dtype) if u0 is None else jnp.asarray(u0, dtype)
        v0 = jnp.zeros(mesh.n_dofs, dtype) if v0 is None else jnp.asarray(v0, dtype)
        densities = jnp.asarray(densities, dtype)
        dirichlet_path = jnp.asarray(dirichlet_path, dtype)
        if densities.shape != mesh.shape:
            raise ValueError(f"densities must be {mesh.shape}, got {densities.shape}")
        # Invalid designs (non-finite input, densities outside [0, 1], material outside the
        # scene's material elements) are not simulated: they run on zeros, so nothing
        # non-finite enters the kernel, and report INVALID_INPUT.
        valid = (jnp.all(jnp.isfinite(densities)) & jnp.all((densities >= 0) & (densities <= 1))
                 & elastic.admits({"densities": densities})
                 & jnp.all(jnp.isfinite(dirichlet_path)) & jnp.all(jnp.isfinite(u0))
                 & jnp.all(jnp.isfinite(v0)))
        if load_path is not None:
            load_path = jnp.asarray(load_path, dtype)
            valid = valid & jnp.all(jnp.isfinite(load_path))
            load_path = jnp.where(valid, load_path, 0.0)
        if pose_path is None:
            pose_path = jnp.zeros((n_steps, 0), dtype)
        pose_path = jnp.asarray(pose_path, dtype).reshape(n_steps, n3)
        valid = valid & jnp.all(jnp.isfinite(pose_path))
        pose_path = jnp.where(valid, pose_path, 0.0)
        densities = jnp.where(valid, densities, 0.0)
        dirichlet_path = jnp.where(valid, dirichlet_path, 0.0)
        u0, v0 = jnp.where(valid, u0, 0.0), jnp.where(valid, v0, 0.0)
        base = {"densities": densities}
        body_fixed = dirichlet | ~elastic.active_dofs(base)
        fixed = jnp.concatenate([body_fixed, held_object, jnp.ones(n3, bool)])
        mass = elastic.lumped_mass(base, dtype) if scene.inertia else None
        u0f = full(u0)

        # Contact: boundary from the densities, start check, barrier stiffness (per design).
        cdata0, cstart = {}, ()
        status0 = jnp.where(valid, NewtonStatus.CONVERGED, NewtonStatus.INVALID_INPUT)
        if contact is not None:
            cdata0, overflow, start_ok, cstart = contact.init_data(densities, u0f, dtype)
            status0 = jnp.where(status0 != NewtonStatus.CONVERGED, status0, jnp.where(
                overflow, NewtonStatus.CAPACITY_EXCEEDED, jnp.where(
                    start_ok, NewtonStatus.CONVERGED, NewtonStatus.START_INTERSECTING)))

        def step_data(f):
            data = dict(base, **cdata0)
            if scene.loads:
                data["f_ext"] = f
            return data

        def reactions(g):
            per_pad = jax.ops.segment_sum(g[:n1], seg, n_seg)[:-1]
            return per_pad.reshape(max(scene.n_pads, 1), 2)[: scene.n_pads]

        data0 = step_data(jnp.zeros(mesh.n_dofs, dtype))  # the initial state carries no load
        if scene.inertia:
            data0.update(u_tilde=u0, mass=mass, inertia_coef=jnp.zeros((), dtype))
        alive0 = status0 == NewtonStatus.CONVERGED
        u_eval = jnp.where(alive0, u0f, 0.0)
        g_full = jnp.where(alive0, potential.gradient(u_eval, data0), 0.0)
        controlled = full(dirichlet, False)
        if n3:
            controlled = controlled.at[n1 + n2:].set(True)
        # The carried gradient: on the pads (reactions) and the poses (forces and moments on
        # the moving obstacles), kept from the last converged step.
        g0 = jnp.where(controlled, g_full, 0.0)
        if scene.inertia:  # M a_0 = -f_int(u_0) on the free DOFs (no load at t = 0)
            a0 = jnp.where(fixed[:n1], 0.0, -g_full[:n1] / jnp.where(mass > 0, mass, 1.0))
        else:
            a0 = jnp.zeros_like(u0)
        ccarry0 = ()
        if contact is not None:
            g_b = jnp.where(alive0, contact.barrier_gradient(u_eval, data0), 0.0)
            kappa0 = contact.initial_kappa(g_full - contact.kappa_min * g_b, g_b, ~fixed)
            ccarry0 = (kappa0, jnp.asarray(jnp.inf, dtype))
        carry0 = (u0f, v0, a0, g0, jnp.zeros((), dtype), status0.astype(jnp.int32),
                  jnp.where(alive0, -1, 0).astype(jnp.int32), jnp.asarray(0, jnp.int32), ccarry0,
                  jnp.zeros_like(u0f))

        def first_guess(data, u, du, target):
            """Where Newton starts a step: ``u + c du`` (``du`` the last step's increment, the
            controlled DOFs at ``target``) when this step moves the controlled DOFs by ``c``
            times the last step's move (``c > 0``) and that state is admissible, else ``u``."""
            inc = jnp.where(controlled, target - u, 0.0)
            last = jnp.where(controlled, du, 0.0)
            ll = jnp.dot(last, last)
            c = jnp.dot(inc, last) / jnp.where(ll > 0, ll, 1.0)
            along = (ll > 0) & (c > 0) & (jnp.linalg.norm(inc - c * last)
                                          <= 1e-6 * jnp.linalg.norm(inc))
            step = jnp.where(fixed, jnp.where(controlled, inc, 0.0), c * du)
            step = jnp.where(along, step, 0.0)
            ok = along & (potential.max_step(u, step, data) >= 1.0)
            ok = ok & jnp.isfinite(potential.energy(u + jnp.where(ok, step, 0.0), data))
            return u + jnp.where(ok, step, 0.0)

        def solve_step(data, u, target, force_scale, alive, budget, du):
            """Newton for one load step from ``u`` (``budget`` iterations per solve at most);
            with friction, repeated with refreshed lagged state. Returns the result, the data
            it ended with and the number of solves."""

            @jax.jit  # traced once, for the placeholder's shapes and every solve below
            def newton(data, u, target, force_scale, skip):
                return newton_solve(potential, solver_mesh, solve, data, u, fixed, target,
                                    scene.newton, force_scale=force_scale, skip=skip,
                                    reaction_dofs=not_angle, max_iters=budget)

            if contact is not None:
                data = dict(data, contact=dict(data["contact"], u_ref=u))
            start = first_guess(data, u, du, target) if scene.extrapolate else u
            if contact is None:
                return newton(data, start, target, force_scale, ~alive), data, 1
            if not contact.frictional:
                return newton(data, start, target, force_scale, ~alive), data, jnp.asarray(1)

            def lag(state):
                res, d_old, j, _ = state
                d_new = contact.lagged(res.u, d_old)
                r = newton(d_new, jnp.where(j == 0, start, res.u), target, force_scale, ~alive)
                # A re-solve that fails keeps the converged solution it started from; the
                # first solve (j = 0) is kept whatever its status.
                kept = (r.status == NewtonStatus.CONVERGED) | (j == 0)
                r = jax.tree_util.tree_map(lambda a, b: jnp.where(kept, a, b), r, res)
                r = r._replace(iterations=res.iterations + r.iterations,
                               halvings=res.halvings + r.halvings,
                               projected=res.projected + r.projected)
                d_new = jax.tree_util.tree_map(lambda a, b: jnp.where(kept, a, b), d_new, d_old)
                lam_new, lam_old = contact.normal_forces(d_new), contact.normal_forces(d_old)
                scale = jnp.maximum(jnp.max(jnp.abs(lam_new)), jnp.finfo(dtype).tiny)
                change = jnp.where(kept & (j > 0), jnp.max(jnp.abs(lam_new - lam_old)) / scale,
                                   jnp.where(j == 0, jnp.inf, 0.0))
                return r, d_new, j + 1, change

            # One traced Newton solve serves every pass (compile time): the loop starts from a
            # placeholder result at ``u`` whose lagged state is the previous step's solution.
            shapes = jax.eval_shape(newton, data, u, target, force_scale, ~alive)
            res0 = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
            res0 = res0._replace(u=u, status=jnp.asarray(NewtonStatus.CONVERGED, jnp.int32))
            res, data, n_solves, _ = lax.while_loop(
                lambda st: (st[2] < scene.contact.friction_iterations)
                & (st[0].status == NewtonStatus.CONVERGED) & (st[3] > scene.contact.friction_rtol),
                lag, (res0, data, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, dtype)))
            return res, data, n_solves

        def step(carry, xs):
            u, v, a, g_prev, w_pad, status, failed, k, ccarry, du = carry
            target, f, poses, budget = xs
            data = step_data(f)
            force_scale = jnp.linalg.norm(f) if scene.loads else jnp.zeros((), dtype)
            if scene.inertia:
                coef = 1.0 / (_BETA * scene.dt ** 2)
                u_tilde = u[:n1] + scene.dt * v + scene.dt ** 2 * (0.5 - _BETA) * a
                data.update(u_tilde=u_tilde, mass=mass, inertia_coef=jnp.asarray(coef, dtype))
            if contact is not None:
                kappa, d_prev = ccarry
                data["contact"] = dict(data["contact"], kappa=kappa)
            target = full(jnp.where(dirichlet, target, 0.0))
            if n3:
                target = target.at[n1 + n2:].set(poses)
            alive = status == NewtonStatus.CONVERGED
            res, data, n_solves = solve_step(data, u, target, force_scale, alive, budget, du)
            n_over = jnp.zeros((), jnp.int32)
            if contact is not None and contact.has_pair_capacity:
                # Missing pair Hessians explain a failed solve too: report the capacity.
                n_over = jnp.where(alive, contact.overflow(res.u, data), 0)
                over = n_over > 0
                res = res._replace(status=jnp.where(
                    over, NewtonStatus.CAPACITY_EXCEEDED, res.status).astype(jnp.int32))
            ok = alive & (res.status == NewtonStatus.CONVERGED)
            u_new = jnp.where(ok, res.u, u)
            if scene.inertia:
                a_new = jnp.where(fixed[:n1] & ~dirichlet, 0.0, coef * (u_new[:n1] - u_tilde))
                v_new = v + scene.dt * ((1.0 - _GAMMA) * a + _GAMMA * a_new)
                a_new, v_new = jnp.where(ok, a_new, a), jnp.where(ok, v_new, v)
                kinetic = 0.5 * jnp.sum(mass * v_new * v_new)
            else:
                a_new, v_new, kinetic = a, v, jnp.zeros((), dtype)
            is_pad = full(dirichlet, False)
            g = jnp.where(ok, jnp.where(controlled, res.gradient, 0.0), g_prev)
            # Work of the controlled DOFs on the body, trapezoid rule in time.
            w_pad = w_pad + 0.5 * jnp.sum(jnp.where(is_pad, (g + g_prev) * (u_new - u), 0.0))
            step_status = jnp.where(alive, res.status, status).astype(jnp.int32)
            ub_new = u_new[:n1]
            out = (reactions(g), elastic.energy(ub_new, base), kinetic,
                   jnp.dot(f, ub_new) if scene.loads else jnp.zeros((), dtype), w_pad,
                   u_new[record], res.iterations, step_status)
            cout = ()
            if contact is not None:
                o = contact.outputs(u_new, data)
                ccarry = (contact.update_kappa(kappa, o["min_distance"], d_prev),
                          o["min_distance"])
                cout = (o["force_normal"], o["force_tangential"], o["length"],
                        o["length"] * scene.material.thickness, o["min_distance"], kappa,
                        jnp.where(alive, n_solves, 0), o["object_energy"], n_over,
                        o["self_pairs"], -g[n1 + n2:].reshape(n3 // 3, 3))
            return (u_new, v_new, a_new, g, w_pad, step_status,
                    jnp.where((failed < 0) & ~ok, k, failed), k + 1, ccarry,
                    jnp.where(ok, u_new - u, du)), (out, cout)

        loads = load_path if scene.loads else jnp.zeros((n_steps, 0), dtype)
        xs = (dirichlet_path, loads, pose_path)
        if scene.adaptive is None:
            budget = jnp.full(n_steps, scene.newton.max_iters, jnp.int32)
            carry, (out, cout) = lax.scan(step, carry0, (*xs, budget))
            t_rows = jnp.arange(1, n_steps + 1).astype(dtype)
            n_rows, denied, failed = jnp.asarray(n_steps, jnp.int32), jnp.asarray(False), carry[6]
        else:
            start = (u0, jnp.zeros_like(loads[0]), jnp.zeros_like(pose_path[0]))
            m0 = (reactions(g0).ravel(), jnp.zeros(2 if contact is not None else 0, dtype))
            carry, (out, cout), t_rows, n_rows, denied = _walk(step, carry0, xs, start, m0)
            t_last = t_rows[n_rows - 1]
            failed = jnp.where(carry[5] != NewtonStatus.CONVERGED,
                               jnp.ceil(t_last - _T_EPS) - 1, -1).astype(jnp.int32)
        u, v, _, _, _, status, _, _, _, _ = carry
        chist = None
        if contact is not None:
            chist = ContactHistory(*cout, *cstart, u[n1: n1 + n2])
        return History(u[:n1], v, *out, status, failed, t_rows, n_rows, denied, chist)

    def _walk(step, carry0, xs, start, m0):
        """Adaptive stepping (module docstring): ``step`` tried on substeps of the path ``xs``
        (keyframes; ``start`` is the path at ``t = 0``, ``m0`` the monitored forces there).
        Returns the final carry, the rows, their ``t``, the rows filled and ``refine_denied``."""
        ad = scene.adaptive
        n_steps = xs[0].shape[0]
        cap = ad.rows_per_step * n_steps
        dtype = carry0[0].dtype
        keys = tuple(jnp.concatenate([a[None], x]) for a, x in zip(start, xs, strict=True))

        def at(t):
            k = jnp.clip(jnp.ceil(t - _T_EPS).astype(jnp.int32), 1, n_steps)
            w = t - (k - 1)  # keyframes exactly (w = 1): a uniform walk is the scan's
            return tuple(jnp.where(w >= 1.0, x[k], x[k - 1] + w * (x[k] - x[k - 1]))
                         for x in keys)

        def monitored(row):
            out, cout = row
            force = (cout[0] + cout[1]).ravel() if cout else jnp.zeros(0, dtype)
            return out[0].ravel(), force

        full_budget = jnp.asarray(scene.newton.max_iters, jnp.int32)
        shapes = jax.eval_shape(step, carry0, (*at(jnp.asarray(1.0, dtype)), full_budget))[1]
        rows0 = jax.tree_util.tree_map(lambda a: jnp.zeros((cap,) + a.shape, a.dtype), shapes)
        tiny = jnp.finfo(dtype).tiny
        zero = jnp.zeros((), dtype)
        # The first substep is the shortest (nothing to extrapolate from yet); later ones grow.
        state0 = (carry0, zero, jnp.asarray(ad.levels, jnp.int32), jnp.asarray(0, jnp.int32), rows0,
                  jnp.zeros(cap, dtype), (zero - 1.0, m0), (zero, m0),
                  jax.tree_util.tree_map(lambda m: jnp.linalg.norm(m), m0),
                  jnp.asarray(0, jnp.int32), jnp.asarray(False), jnp.asarray(False))

        def body(st):
            carry, t, level, r, rows, t_buf, (ta, ma), (tb, mb), scale, pending, denied, _ = st
            key = jnp.floor(t + _T_EPS) + 1.0  # the next keyframe
            forced = cap - r <= n_steps - key + 1  # rows left only for the keyframes ahead
            t_new = jnp.where(forced, key, jnp.minimum(t + 2.0 ** -level.astype(dtype), key))
            t_new = jnp.where(key - t_new < _T_EPS, key, t_new)
            alive = carry[5] == NewtonStatus.CONVERGED
            can_cut = alive & (level < ad.levels) & ~forced
            budget = jnp.where(can_cut, min(ad.cut_iters, scene.newton.max_iters), full_budget)
            new_carry, (out, cout) = step(carry, (*at(t_new), budget))
            ok = new_carry[5] == NewtonStatus.CONVERGED
            m = monitored((out, cout))
            frac = (t_new - tb) / (tb - ta)
            err = jnp.max(jnp.stack([
                jnp.linalg.norm(mn - m1 - (m1 - m0_) * frac) / jnp.maximum(
                    jnp.maximum(sc, jnp.linalg.norm(mn)), tiny)
                for mn, m1, m0_, sc in zip(m, mb, ma, scale, strict=True)] + [zero]))
            err = jnp.where(ta >= 0, err, 0.0)  # no extrapolation before the first substep
            bad = ~ok | (err > ad.rtol)
            reject = can_cut & bad
            accept = ~reject
            out = out[:6] + (out[6] + pending,) + out[7:]
            keep = lambda new, old: jnp.where(accept, new, old)  # noqa: E731
            rows = jax.tree_util.tree_map(lambda b, x: b.at[r].set(keep(x, b[r])), rows,
                                          (out, cout))
            carry = jax.tree_util.tree_map(keep, new_carry, carry)
            grow = accept & ok & (err < 0.25 * ad.rtol)
            state = (carry, keep(t_new, t),
                     jnp.where(reject, level + 1, jnp.where(grow, jnp.maximum(level - 1, 0),
                                                            level)),
                     r + accept.astype(jnp.int32), rows, t_buf.at[r].set(keep(t_new, t_buf[r])),
                     jax.tree_util.tree_map(keep, (tb, mb), (ta, ma)),
                     jax.tree_util.tree_map(keep, (t_new, m), (tb, mb)),
                     jax.tree_util.tree_map(lambda sc, mn: keep(jnp.maximum(
                         sc, jnp.linalg.norm(mn)), sc), scale, m),
                     jnp.where(accept, 0, out[6]),
                     denied | (accept & forced & alive & bad & (ad.levels > 0)), accept & ~ok)
            return state

        st = lax.while_loop(lambda st: (st[1] < n_steps - _T_EPS) & ~st[-1], body, state0)
        carry, _, _, r, rows, t_buf = st[:6]
        filled = jnp.arange(cap) < r
        idx = jnp.minimum(jnp.arange(cap), r - 1)
        (out, cout) = jax.tree_util.tree_map(lambda b: b[idx], rows)
        out = out[:6] + (jnp.where(filled, out[6], 0),) + out[7:]
        if cout:
            cout = cout[:6] + (jnp.where(filled, cout[6], 0),) + cout[7:]
        return carry, (out, cout), t_buf[idx], r, st[10]

    simulate.potential, simulate.contact = potential, contact
    return simulate

"""Contact and friction as one term of the incremental potential (IPC, Li et al. 2020).

For the body's contact segments ``s`` (:mod:`fem_jax.contact.surface`) and the pairs ``k`` each
obstacle forms with them (:mod:`fem_jax.contact.obstacles`)::

    B(u) = kappa * sum_{s,k} w_sk b(d_sk(u)^2, dhat^2)                          (barrier)
    D(u) = sum_{s,k} mu_k lambda_sk f0(|T_sk . (g_sk(u) - g_sk(u_ref))|, eps_v)  (friction)

``w_sk`` = pair weight (mm: the rest boundary length the pair stands for, projected on the
obstacle's tangent against the wall and the disc, see :mod:`fem_jax.contact.obstacles`) x
out-of-plane thickness, so ``B`` is a surface integral that counts each length of the contact
once and forces converge under mesh refinement; ``b`` and ``f0`` are IPC's
barrier and mollifier (:mod:`fem_jax.contact.barrier`). Friction is *lagged*: the normal force
``lambda_sk = -kappa w_sk db/dd`` (N), the closest-point parameter ``beta_sk`` of the body point
``g_sk = (1 - beta) pa + beta pb`` and the tangent ``T_sk`` are frozen at a lagged state and
refreshed a few times per load step; ``u_ref`` is the displacement at the start of the step.

Every pair involves the 8 DOFs of one element, so :meth:`ContactTerm.element_hessians` returns
``[n_el, 8, 8]`` like the elastic term. :meth:`ContactTerm.max_step` is the continuous
collision check: additive CCD (Li, Kaufman & Jiang 2021) on every pair, which uses only the
distance functions and a bound on how fast a pair can approach, so its step is never past the
time of impact and the rescaling ``s`` stops each pair at ``s`` times its starting distance
(``s = 0.2``: 0.8 of the time of impact for a head-on approach, as ipc-toolkit rescales).

The barrier stiffness follows IPC's rules, per design: ``kappa_min`` makes the barrier
pressure at gap ``dhat / 2`` equal to ``kappa_pressure * E`` (E the body's Young's modulus);
the start value is ``argmin |grad E + kappa grad B|`` clamped to ``[kappa_min, 100 kappa_min]``;
it doubles (up to ``kappa_max_factor * kappa_min``) after a load step whose minimum distance
fell below ``kappa_growth_threshold * dhat`` and shrank.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.contact.barrier import barrier, friction_f0, friction_f1
from fem_jax.mesh import StructuredMesh
from fem_jax.potential import CoupledHessian

__all__ = ["ContactModel", "ContactTerm"]


@dataclasses.dataclass(frozen=True, eq=False)
class ContactModel:
    """Static options of contact (part of a scene).

    Attributes:
      obstacles: tuple of :class:`~fem_jax.contact.obstacles.Wall`, ``Disc``, ``Polygon``.
      dhat_rel: barrier activation distance ``dhat`` as a fraction of the element size.
      kappa_pressure: barrier pressure at gap ``dhat / 2`` (fraction of E) that sets
        ``kappa_min``.
      kappa_max_factor: ``kappa`` never exceeds this multiple of ``kappa_min``.
      kappa_growth_threshold: ``kappa`` doubles after a step whose minimum distance fell below
        this fraction of ``dhat`` and shrank.
      eps_v_rel: friction sliding threshold ``eps_v`` (tangential displacement per load step)
        as a fraction of the element size.
      friction_iterations: lagged friction updates per load step (>= 1); the loop stops early
        when the normal forces change by less than ``friction_rtol``.
      friction_rtol: relative change of the lagged normal forces that ends the updates.
      capacity: contact segments per design (``None``: ``2 (nelx + nely) + n_el / 4``).
      solid_threshold: density from which an element is solid for the contact boundary.
      ccd_iterations: additive-CCD iterations per pair and step (a pair that needs more keeps
        its last, still safe, step).
      ccd_separation: the ``s`` of additive CCD.
      contact_pressure_rel: a pair is *in contact* where its barrier pressure exceeds this
        fraction of E (contact length and area count those pairs).
      soft: a deformable object (:class:`~fem_jax.contact.soft.SoftDisc`) on its own mesh, or
        ``None``.
      pair_capacity: body-object segment pairs given Hessians per Newton iteration.
      self_contact: whether the body's boundary segments repel each other
        (:mod:`fem_jax.contact.self_contact`; frictionless).
      self_capacity: segment pairs of the body within reach of each other that self-contact
        can hold (more is ``CAPACITY_EXCEEDED``).
      moving: indices into ``obstacles`` of the rigid obstacles that follow a prescribed rigid
        motion, in the order of the simulator's ``pose_path`` (a pose ``(tx, ty, theta)``:
        mm, mm, rad counter-clockwise about the obstacle's ``anchor``); the others stay put.
    """

    obstacles: tuple
    dhat_rel: float = 0.1
    kappa_pressure: float = 0.1
    kappa_max_factor: float = 1e4
    kappa_growth_threshold: float = 1e-2
    eps_v_rel: float = 1e-2
    friction_iterations: int = 3
    friction_rtol: float = 1e-3
    capacity: int | None = None
    solid_threshold: float = 0.5
    ccd_iterations: int = 32
    ccd_separation: float = 0.2
    contact_pressure_rel: float = 1e-3
    soft: object = None
    pair_capacity: int = 256
    self_contact: bool = False
    self_capacity: int = 512
    moving: tuple = ()

    def __post_init__(self):
        obstacles = tuple(self.obstacles)
        if not obstacles:
            raise ValueError("ContactModel: obstacles must not be empty")
        for o in obstacles:
            if not hasattr(o, "sq_distances"):
                raise ValueError(f"ContactModel: {type(o).__name__} is not an obstacle")
        object.__setattr__(self, "obstacles", obstacles)
        for name in ("dhat_rel", "kappa_pressure", "eps_v_rel", "contact_pressure_rel",
                     "friction_rtol", "kappa_growth_threshold"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ContactModel: {name} must be finite and > 0, got {v!r}")
        if not self.kappa_max_factor >= 1:
            raise ValueError(f"ContactModel: kappa_max_factor must be >= 1, got "
                             f"{self.kappa_max_factor!r}")
        if self.friction_iterations < 1 or self.ccd_iterations < 1:
            raise ValueError("ContactModel: friction_iterations and ccd_iterations must be >= 1")
        if self.capacity is not None and self.capacity < 1:
            raise ValueError(f"ContactModel: capacity must be >= 1, got {self.capacity!r}")
        if not 0 < self.solid_threshold <= 1:
            raise ValueError(f"ContactModel: solid_threshold must lie in (0, 1], got "
                             f"{self.solid_threshold!r}")
        if self.soft is not None and not hasattr(self.soft, "outline"):
            raise ValueError(f"ContactModel: soft must be a SoftDisc, got "
                             f"{type(self.soft).__name__}")
        for name in ("pair_capacity", "self_capacity"):
            if getattr(self, name) < 1:
                raise ValueError(f"ContactModel: {name} must be >= 1, got "
                                 f"{getattr(self, name)!r}")
        moving = tuple(int(i) for i in self.moving)
        if len(set(moving)) != len(moving) or any(not 0 <= i < len(obstacles) for i in moving):
            raise ValueError(f"ContactModel: moving must be distinct obstacle indices in "
                             f"[0, {len(obstacles)}), got {self.moving!r}")
        object.__setattr__(self, "moving", moving)
        if not 0 < self.ccd_separation < 1:
            raise ValueError(f"ContactModel: ccd_separation must lie in (0, 1), got "
                             f"{self.ccd_separation!r}")

    @property
    def frictional(self) -> bool:
        return any(o.mu > 0 for o in self.obstacles)


def _dbarrier_dx(x, xh):
    """``db/dx`` of the barrier (mm^2), elementwise; 0 outside ``(0, xh)``."""
    return jnp.vectorize(jax.grad(barrier))(x, xh)


@dataclasses.dataclass(frozen=True, eq=False)
class ContactTerm:
    """Barrier and lagged friction against rigid obstacles (one design; see module docstring).

    Reads ``data["contact"]``, a dict with the :class:`~fem_jax.contact.surface.Surface`
    fields ``element, local, length, mask`` and ``kappa`` (N/mm^5), ``lam [cap, K]`` (N),
    ``beta [cap, K]``, ``tangent [cap, K, 2]`` (lagged friction state, tangents in each
    obstacle's frame) and ``u_ref`` (``u`` at the start of the load step), with ``K =
    n_pairs`` summed over the obstacles. Build with :meth:`create`.

    ``u`` is the body's displacement ``[n_dofs]`` or any longer vector that starts with it
    (the simulator's ``[u_body, u_object, poses]``). With moving obstacles
    (``model.moving``) its last ``3 n_moving`` entries are their poses ``(tx, ty, theta)``:
    each pair is evaluated in its obstacle's frame, friction slip included, so the poses are
    DOFs of the potential; the Hessian then couples body and poses
    (:class:`~fem_jax.potential.CoupledHessian`), which is what lets Newton's predictor move
    the body with a pushing obstacle.
    """

    mesh: StructuredMesh
    model: ContactModel
    element_coords: np.ndarray  # [n_el, 4, 2] rest node positions (mm)
    thickness: float
    dhat: float
    kappa_min: float
    eps_v: float
    pair_mu: np.ndarray  # [K]
    pair_object: np.ndarray  # [K] bool: pair with a reported object
    contact_pressure: float  # MPa, from which a pair counts as in contact
    pose_of: tuple  # per obstacle: its row of the pose block, -1 for a fixed obstacle
    anchors: np.ndarray  # [n_obstacles, 2] centres of rotation (mm)
    pair_pose: np.ndarray  # [K] the pose row of each pair's obstacle, -1 for fixed ones
    n_elements: int  # element rows of the Hessian (the body's first, then an object's)

    @classmethod
    def create(cls, mesh: StructuredMesh, model: ContactModel, material, coords=None,
               n_elements=None):
        """Static set-up from the mesh (optionally mapped ``coords``) and the body's material;
        ``n_elements`` element rows of the Hessian (default the body's)."""
        xy = np.asarray(mesh.coords if coords is None else coords, np.float64)
        h = min(mesh.hx, mesh.hy)
        dhat = model.dhat_rel * h
        d = 0.5 * dhat
        with jax.ensure_compile_time_eval():  # static set-up, also when built inside a trace
            slope = 2.0 * d * abs(float(_dbarrier_dx(jnp.asarray(d * d), dhat * dhat)))
        kappa_min = model.kappa_pressure * material.E / slope
        mu = np.concatenate([np.full(o.n_pairs, o.mu) for o in model.obstacles])
        obj = np.concatenate([np.full(o.n_pairs, o.is_object) for o in model.obstacles])
        pose_of = tuple(model.moving.index(i) if i in model.moving else -1
                        for i in range(len(model.obstacles)))
        anchors = np.asarray([o.anchor for o in model.obstacles], np.float64)
        pair_pose = np.concatenate([np.full(o.n_pairs, k)
                                    for o, k in zip(model.obstacles, pose_of, strict=True)])
        return cls(mesh, model, xy[mesh.elements], float(material.thickness), dhat, kappa_min,
                   model.eps_v_rel * h, mu, obj, model.contact_pressure_rel * material.E,
                   pose_of, anchors, pair_pose,
                   mesh.n_elements if n_elements is None else int(n_elements))

    @property
    def capacity(self) -> int:
        m = self.mesh
        return self.model.capacity or 2 * (m.nelx + m.nely) + m.n_elements // 4

    @property
    def n_pairs(self) -> int:
        return int(self.pair_mu.shape[0])

    @property
    def n_moving(self) -> int:
        return len(self.model.moving)

    # --- frames of moving obstacles --------------------------------------------------------

    def _poses(self, u):
        """Poses of the moving obstacles, the last entries of ``u``: ``[n_moving, 3]``."""
        m = self.n_moving
        return u[u.shape[0] - 3 * m:].reshape(m, 3)

    def _to_frame(self, i, p, poses):
        """World point ``p`` (mm) in the frame of obstacle ``i`` (its rest position)."""
        k = self.pose_of[i]
        if k < 0:
            return p
        c = jnp.asarray(self.anchors[i], p.dtype)
        return c + _rotate(p - c - poses[k, :2], -poses[k, 2])

    def _pair_angles(self, poses):
        """Rotation of each pair's obstacle (rad) ``[K]``."""
        if self.n_moving == 0:
            return jnp.zeros(self.n_pairs, poses.dtype)
        k = jnp.asarray(self.pair_pose)
        return jnp.where(k >= 0, poses[jnp.maximum(k, 0), 2], 0.0)

    def _pair_points(self, p, poses):
        """Point ``p`` in the frame of each pair's obstacle ``[K, 2]``."""
        return jnp.concatenate([jnp.broadcast_to(self._to_frame(i, p, poses), (o.n_pairs, 2))
                                for i, o in enumerate(self.model.obstacles)])

    # --- per segment ----------------------------------------------------------------------

    def _endpoints(self, ue, element, local):
        x = jnp.asarray(self.element_coords, ue.dtype)[element] + ue.reshape(4, 2)
        return x[local[0]], x[local[1]]

    def _in_frames(self, pa, pb, poses):
        """``[(obstacle, pa, pb), ...]``: the segment's end points in each obstacle's frame."""
        return [(o, self._to_frame(i, pa, poses), self._to_frame(i, pb, poses))
                for i, o in enumerate(self.model.obstacles)]

    def _per_obstacle(self, method, pa, pb, poses):
        """``method(pa, pb)`` of every obstacle in its own frame, concatenated ``[K]``."""
        return jnp.concatenate([getattr(o, method)(qa, qb)
                                for o, qa, qb in self._in_frames(pa, pb, poses)])

    def _segment_energy(self, ue, ue_ref, element, local, length, mask, kappa, lam, beta, tang,
                        poses, poses_ref):
        pa, pb = self._endpoints(ue, element, local)
        xh = self.dhat ** 2
        x = jnp.where(mask, self._per_obstacle("sq_distances", pa, pb, poses), xh)
        w = self._weights(pa, pb, length, poses)
        e = kappa * jnp.sum(w * barrier(x, xh))
        if self.model.frictional:
            y = jnp.abs(self._slip(ue, ue_ref, element, local, beta, tang, poses, poses_ref))
            mu = jnp.asarray(self.pair_mu, ue.dtype)
            e = e + jnp.sum(jnp.where(mask, mu * lam, 0.0) * friction_f0(y, self.eps_v))
        return e

    def _weights(self, pa, pb, length, poses):
        """Pair weights ``w_sk`` (mm^2: quadrature length x thickness) of one segment ``[K]``."""
        return jnp.concatenate([o.weights(qa, qb, length, self.dhat) for o, qa, qb
                                in self._in_frames(pa, pb, poses)]) * self.thickness

    def _slip(self, ue, ue_ref, element, local, beta, tang, poses, poses_ref):
        """Tangential displacement (mm) of each pair's body point relative to its obstacle
        over the load step, in the obstacle's frame ``[K]``."""
        pa, pb = self._endpoints(ue, element, local)
        ra, rb = self._endpoints(ue_ref, element, local)
        da = self._pair_points(pa, poses) - self._pair_points(ra, poses_ref)
        db = self._pair_points(pb, poses) - self._pair_points(rb, poses_ref)
        dg = (1.0 - beta)[:, None] * da + beta[:, None] * db
        return jnp.sum(tang * dg, axis=-1)

    def _per_segment(self, u, c):
        edofs = jnp.asarray(self.mesh.element_dofs)[c["element"]]
        return u[edofs], c["u_ref"][edofs]

    def _args(self, c):
        return (c["element"], c["local"], c["length"], c["mask"], c["kappa"], c["lam"],
                c["beta"], c["tangent"])

    # --- the term protocol -----------------------------------------------------------------

    def energy(self, u, data):
        c = data["contact"]
        ue, ur = self._per_segment(u, c)
        per = jax.vmap(self._segment_energy, (0, 0, 0, 0, 0, 0, None, 0, 0, 0, None, None))(
            ue, ur, *self._args(c), self._poses(u), self._poses(c["u_ref"]))
        return jnp.sum(per)

    def element_hessians(self, u, data):
        """``[n_elements, 8, 8]``; with moving obstacles a
        :class:`~fem_jax.potential.CoupledHessian` whose ``elements`` are these and whose
        16 x 16 blocks couple each segment's element to each moving obstacle's pose (8 body
        DOFs, 3 pose DOFs, 5 unused)."""
        c = data["contact"]
        ue, ur = self._per_segment(u, c)
        m, ref = self.n_moving, self._poses(c["u_ref"])

        def segment(x, ur_s, *args):  # x = [u_e (8), poses (3 m)]
            return self._segment_energy(x[:8], ur_s, *args, x[8:].reshape(m, 3), ref)

        x = jnp.concatenate([ue, jnp.broadcast_to(self._poses(u).reshape(-1),
                                                  (ue.shape[0], 3 * m))], axis=1)
        args = self._args(c)
        axes = (0, 0, 0, 0, 0, 0, None, 0, 0, 0)

        def hessians(rows, valid):
            sub = [a if ax is None else a[rows] for a, ax in zip((x, ur, *args), axes,
                                                                 strict=True)]
            hess = jax.vmap(jax.hessian(segment), axes)(*sub)
            hess = jnp.where(valid[:, None, None], hess, 0.0)
            return hess, jax.ops.segment_sum(hess[:, :8, :8], c["element"][rows],
                                             self.n_elements)

        n_slots = c["mask"].shape[0]
        if m == 0:
            # Only segments within dhat of an obstacle, or carrying lagged friction, have a
            # non-zero Hessian: a few dozen of the hundreds of slots in a grasp. They are
            # gathered and computed ``_active_slots`` at a time, in as many chunks as they
            # fill (one in a grasp): one copy of the Hessian code in the program.
            active = self._active(u, c)
            cap, n_act = self._active_slots(n_slots), jnp.sum(active)
            rows = jnp.nonzero(active, size=-(-n_slots // cap) * cap, fill_value=0)[0]

            def chunk(k, blocks):
                first = k * cap
                sel = jax.lax.dynamic_slice(rows, (first,), (cap,))
                return blocks + hessians(sel, first + jnp.arange(cap) < n_act)[1]

            zeros = jnp.zeros((self.n_elements, 8, 8), x.dtype)
            return jax.lax.fori_loop(0, (n_act + cap - 1) // cap, chunk, zeros)
        hess, blocks = hessians(jnp.arange(n_slots), c["mask"])
        pairs, dofs = self._pose_blocks(hess, c["element"], u.shape[0])
        # The body-body blocks are element matrices (Newton projects them); the pose blocks
        # couple the body to held poses and never enter a solve's free rows.
        zeros = jnp.zeros_like(blocks)
        return CoupledHessian(blocks, zeros, pairs, dofs, zeros, pairs)

    def _active_slots(self, n_slots: int) -> int:
        """Of ``n_slots`` segment slots, those whose Hessians are computed at a time: an eighth
        on the CPU (at least 32); every slot elsewhere, where ``vmap`` runs a loop to its
        longest member."""
        if jax.default_backend() != "cpu":
            return n_slots
        return min(n_slots, max(32, n_slots // 8))

    def _active(self, u, c):
        """Segments whose energy has a non-zero Hessian, bool ``[capacity]``: a pair within
        dhat (the barrier and its derivatives vanish from dhat on) or lagged friction."""
        ue, _ = self._per_segment(u, c)
        poses = self._poses(u)

        def one(ue_s, element, local, lam):
            pa, pb = self._endpoints(ue_s, element, local)
            near = self._per_obstacle("sq_distances", pa, pb, poses) < self.dhat ** 2
            if self.model.frictional:
                near = near | (jnp.asarray(self.pair_mu, ue.dtype) * lam != 0)
            return jnp.any(near)

        return c["mask"] & jax.vmap(one)(ue, c["element"], c["local"], c["lam"])

    def _pose_blocks(self, hess, element, n_dofs):
        """16 x 16 body-pose blocks from the segments' Hessians ``[cap, 8 + 3m, 8 + 3m]``.
        Their pose-pose parts are left out (the blocks' diagonal stays zero, as
        :class:`~fem_jax.potential.CoupledHessian` has it): poses are always held, so those
        rows never enter a solve."""
        cap = hess.shape[0]
        edofs = jnp.asarray(self.mesh.element_dofs)[element]
        first = n_dofs - 3 * self.n_moving
        pairs, dofs = [], []
        for k in range(self.n_moving):
            sl = slice(8 + 3 * k, 11 + 3 * k)
            blk = jnp.zeros((cap, 16, 16), hess.dtype)
            blk = blk.at[:, :8, 8:11].set(hess[:, :8, sl]).at[:, 8:11, :8].set(hess[:, sl, :8])
            pose = first + 3 * k + jnp.arange(3, dtype=edofs.dtype)
            dofs.append(jnp.concatenate([edofs, jnp.broadcast_to(pose, (cap, 3)),
                                         jnp.broadcast_to(pose[:1], (cap, 5))], axis=1))
            pairs.append(blk)
        return jnp.concatenate(pairs), jnp.concatenate(dofs)

    def max_step(self, u, du, data):
        """Largest step in (0, 1] along ``du`` that additive CCD proves collision-free.

        Run per (segment, obstacle): the distance is the minimum over that obstacle's pairs
        and the approach rate bound the maximum of theirs, so a segment sliding along the wall
        is not slowed down by a far-away object's bound. A moving obstacle's pose moves along
        the step too; in its frame an end point ``p`` then moves at most at ``|dw| + |dtheta|
        (|w| + |dw|)`` (``w = p - anchor - translation``, ``dw`` its change over the step),
        the bound used for all its pairs."""
        c = data["contact"]
        edofs = jnp.asarray(self.mesh.element_dofs)[c["element"]]
        ue, due = u[edofs], du[edofs]
        poses, dposes = self._poses(u), self._poses(du)
        obstacles = self.model.obstacles

        def dist(t):  # t [cap, n_obs] -> distances [cap, n_obs]
            def one(ue_s, due_s, t_s, element, local):
                out = []
                for i, o in enumerate(obstacles):
                    pa, pb = self._endpoints(ue_s + t_s[i] * due_s, element, local)
                    at = poses + t_s[i] * dposes
                    out.append(jnp.min(o.distances(self._to_frame(i, pa, at),
                                                   self._to_frame(i, pb, at))))
                return jnp.stack(out)

            return jax.vmap(one)(ue, due, t, c["element"], c["local"])

        def bound(ue_s, due_s, element, local):
            x = due_s.reshape(4, 2)
            da, db = x[local[0]], x[local[1]]
            pa, pb = self._endpoints(ue_s, element, local)
            out = []
            for i, o in enumerate(obstacles):
                k = self.pose_of[i]
                if k < 0:
                    out.append(jnp.max(o.motion_bound(da, db)))
                    continue
                anchor = jnp.asarray(self.anchors[i], u.dtype)
                out.append(jnp.maximum(_frame_speed(pa, da, anchor, poses[k], dposes[k]),
                                       _frame_speed(pb, db, anchor, poses[k], dposes[k])))
            return jnp.stack(out)

        d0 = dist(jnp.zeros((ue.shape[0], len(obstacles)), u.dtype))
        lp = jax.vmap(bound)(ue, due, c["element"], c["local"])
        t = _additive_ccd(dist, d0, lp, self.model.ccd_separation, self.model.ccd_iterations)
        t = jnp.where(c["mask"][:, None], t, 1.0)
        return jnp.minimum(jnp.min(t), 1.0).astype(u.dtype)

    # --- lagged friction, stiffness and outputs --------------------------------------------

    def _pair_state(self, u, c):
        """Per pair at ``u``: squared distance, normal force magnitude (N), beta, normal (in
        the pair's obstacle frame)."""
        ue, _ = self._per_segment(u, c)
        poses = self._poses(u)

        def one(ue_s, element, local, length, mask):
            pa, pb = self._endpoints(ue_s, element, local)
            xh = self.dhat ** 2
            x = jnp.where(mask, self._per_obstacle("sq_distances", pa, pb, poses), xh)
            w = self._weights(pa, pb, length, poses)
            lam = -c["kappa"] * w * _dbarrier_dx(x, xh) * 2.0 * jnp.sqrt(x)
            beta, normal = self._frames(pa, pb, poses)
            return x, jnp.where(mask, lam, 0.0), beta, normal

        return jax.vmap(one)(ue, c["element"], c["local"], c["length"], c["mask"])

    def _frames(self, pa, pb, poses):
        parts = [o.frames(qa, qb) for o, qa, qb in self._in_frames(pa, pb, poses)]
        return (jnp.concatenate([p[0] for p in parts]), jnp.concatenate([p[1] for p in parts]))

    def surface_data(self, surf, kappa, u_ref, dtype=None) -> dict:
        """The per-design contact data ``c`` of a body's boundary ``surf`` (its
        :func:`~fem_jax.contact.surface.staircase_surface` in this term's slots): the barrier
        stiffness ``kappa``, no lagged friction yet, and the reference displacements
        ``u_ref [n_dofs]`` (mm) of the friction increments."""
        dtype = jnp.asarray(u_ref).dtype if dtype is None else dtype
        k = self.n_pairs
        return {"element": surf.element, "local": surf.local, "length": surf.length,
                "mask": surf.mask, "kappa": jnp.asarray(kappa, dtype),
                "lam": jnp.zeros((self.capacity, k), dtype),
                "beta": jnp.zeros((self.capacity, k), dtype),
                "tangent": jnp.zeros((self.capacity, k, 2), dtype), "u_ref": u_ref}

    def pair_pressures(self, u, c):
        """Every pair's barrier pressure at ``u``: ``(point [cap, K, 2], pressure [cap, K],
        weight [cap, K])``: the pair's body point (mm, world frame at ``u``), its normal force
        over its weight (MPa) and the weight ``w_sk`` (mm^2); the weight is 0 for unused
        slots and the pressure 0 where the weight is not positive (a polygon's subtracted
        duplicates)."""
        ue, _ = self._per_segment(u, c)
        poses = self._poses(u)

        def one(ue_s, element, local, length):
            pa, pb = self._endpoints(ue_s, element, local)
            beta, _ = self._frames(pa, pb, poses)
            return (pa[None] + beta[:, None] * (pb - pa)[None],
                    self._weights(pa, pb, length, poses))

        point, weight = jax.vmap(one)(ue, c["element"], c["local"], c["length"])
        weight = jnp.where(c["mask"][:, None], weight, 0.0)
        lam = self.normal_forces(u, c)
        pressure = jnp.where(weight > 0, lam / jnp.where(weight > 0, weight, 1.0), 0.0)
        return point, pressure, weight

    def normal_forces(self, u, c):
        """Normal force magnitude of every pair at ``u`` (N), ``[cap, K]``."""
        return self._pair_state(u, c)[1]

    def lagged_friction(self, u, c):
        """Friction state frozen at ``u``: ``(lam [cap, K], beta [cap, K], tangent [cap, K,
        2])``, tangents in each pair's obstacle frame."""
        _, lam, beta, normal = self._pair_state(u, c)
        tangent = jnp.stack([-normal[..., 1], normal[..., 0]], axis=-1)
        return lam, beta, tangent

    def barrier_gradient(self, u, data):
        """``grad_u B(u)`` for ``kappa = 1``, shaped like ``u`` (IPC's initial-stiffness
        rule)."""
        c = dict(data["contact"], kappa=jnp.ones((), u.dtype), lam=jnp.zeros_like(
            data["contact"]["lam"]))
        return jax.grad(self.energy)(u, dict(data, contact=c))

    def initial_kappa(self, grad_energy, grad_barrier, free):
        """``argmin_kappa |g_E + kappa g_B|`` on the free DOFs, clamped to ``[kappa_min, 100
        kappa_min]``; ``kappa_min`` where there is no contact, or where even ``100 kappa_min``
        would give the barrier no force that matters (below 1e-3 of an element's length at
        the contact pressure, ``1e-6 E h`` per unit thickness): a pair at ``dhat`` up to
        rounding has a gradient of 1e-30 and the ratio would be the rounding noise of
        ``g_E``."""
        ge, gb = jnp.where(free, grad_energy, 0.0), jnp.where(free, grad_barrier, 0.0)
        den = jnp.dot(gb, gb)
        h = min(self.mesh.hx, self.mesh.hy)
        negligible = 1e-3 * self.contact_pressure * h * self.thickness
        touching = 100.0 * self.kappa_min * jnp.max(jnp.abs(gb)) > negligible
        k = -jnp.dot(gb, ge) / jnp.where(den > 0, den, 1.0)
        k = jnp.where(touching, k, self.kappa_min)
        return jnp.clip(k, self.kappa_min, 100.0 * self.kappa_min)

    def update_kappa(self, kappa, d_min, d_min_prev):
        """Double ``kappa`` when the minimum distance is tiny and still shrinking."""
        tiny = self.model.kappa_growth_threshold * self.dhat
        grow = (d_min < tiny) & (d_min < d_min_prev)
        return jnp.where(grow, jnp.minimum(2.0 * kappa, self.model.kappa_max_factor
                                           * self.kappa_min), kappa)

    def min_distance(self, u, c):
        """Smallest signed distance over all pairs of real segments (mm)."""
        ue, _ = self._per_segment(u, c)
        poses = self._poses(u)

        def one(ue_s, element, local):
            pa, pb = self._endpoints(ue_s, element, local)
            return self._per_obstacle("distances", pa, pb, poses)

        d = jax.vmap(one)(ue, c["element"], c["local"])
        return jnp.min(jnp.where(c["mask"][:, None], d, jnp.inf))

    def start_check(self, u, c, densities):
        """At ``u``: ``(ok, segment, pair, distance)`` of the closest pair; ``ok`` is false
        when any pair touches or penetrates (distance <= 0), a boundary point is inside an
        obstacle, a boundary segment crosses an obstacle's outline, or (at rest) a probe point
        of an obstacle (disc centre, polygon vertex) lies in a solid element, i.e. the
        obstacle is embedded in the material."""
        ue, _ = self._per_segment(u, c)
        poses = self._poses(u)

        def one(ue_s, element, local):
            pa, pb = self._endpoints(ue_s, element, local)
            ends = self._in_frames(pa, pb, poses)
            # A hit counts for the pairs of the obstacle hit, not for the segment's other pairs
            # (which would tie at distance 0 and name the first obstacle, the wall).
            hit = [jnp.full(o.n_pairs, o.inside(qa) | o.inside(qb) | o.crosses(qa, qb))
                   for o, qa, qb in ends]
            d = jnp.concatenate([o.distances(qa, qb) for o, qa, qb in ends])
            return d, jnp.concatenate(hit)

        d, hit = jax.vmap(one)(ue, c["element"], c["local"])
        d = jnp.where(c["mask"][:, None], d, jnp.inf)
        d = jnp.where(hit & c["mask"][:, None], jnp.minimum(d, 0.0), d)
        # An obstacle embedded in the material (at rest): its closest pair is the one named.
        embedded = jnp.concatenate([
            jnp.full(o.n_pairs, jnp.any(self.solid_at(
                np.asarray(o.probes, float).reshape(-1, 2), densities)))
            for o in self.model.obstacles]) & jnp.all(u == 0)
        named = jnp.where(jnp.any(embedded), jnp.where(embedded[None, :], d, jnp.inf), d)
        flat = jnp.argmin(named)
        seg, pair = jnp.divmod(flat, d.shape[1])
        dmin = jnp.min(d)
        dmin = jnp.where(jnp.any(embedded), jnp.minimum(dmin, 0.0), dmin)
        return dmin > 0, seg.astype(jnp.int32), pair.astype(jnp.int32), dmin

    def solid_at(self, points, densities):
        """Whether each point lies in a solid element of the rest mesh (bool ``[n]``)."""
        m = self.mesh
        if points.shape[0] == 0:
            return jnp.zeros(0, bool)
        ix = np.floor((points[:, 0] - m.x0) / m.hx).astype(int)
        iy = np.floor((points[:, 1] - m.y0) / m.hy).astype(int)
        on = (ix >= 0) & (ix < m.nelx) & (iy >= 0) & (iy < m.nely)
        rho = jnp.reshape(densities, m.shape)[np.clip(iy, 0, m.nely - 1),
                                              np.clip(ix, 0, m.nelx - 1)]
        return jnp.asarray(on) & (rho >= self.model.solid_threshold)

    def outputs(self, u, c):
        """Contact outputs at ``u`` (friction with the lagged state in ``c``).

        Returns a dict: ``force_normal [2]``, ``force_tangential [2]`` (N, force of the body on
        the reported objects: barrier and friction parts), ``length`` (mm: contact length on
        the reported objects, see :meth:`contact_length`), ``min_distance`` (mm, all
        obstacles).
        """
        x, lam_now, _, normal = self._pair_state(u, c)
        poses = self._poses(u)
        angle = self._pair_angles(poses)
        normal = _rotate(normal, angle[None, :])  # world frame
        obj = jnp.asarray(self.pair_object)
        # minus the barrier's derivative under a translation of the objects, i.e. its gradient
        # summed over the body's nodes (it depends on relative positions only); with weights
        # that follow the configuration this is more than the pairs' sum of lambda n
        g = jax.grad(self._barrier_of)(u, c, obj)[: self.mesh.n_dofs]
        f_n = jnp.sum(g.reshape(-1, 2), axis=0)
        f_t = jnp.zeros(2, u.dtype)
        if self.model.frictional:
            ue, ur = self._per_segment(u, c)
            y = jax.vmap(self._slip, (0, 0, 0, 0, 0, 0, None, None))(
                ue, ur, c["element"], c["local"], c["beta"], c["tangent"], poses,
                self._poses(c["u_ref"]))
            mag = (jnp.asarray(self.pair_mu, u.dtype) * c["lam"]
                   * friction_f1(jnp.abs(y), self.eps_v) * jnp.sign(y))
            tangent = _rotate(c["tangent"], angle[None, :])
            f_t = jnp.sum(jnp.where(obj[None, :, None], mag[..., None] * tangent, 0.0), (0, 1))
        return {"force_normal": f_n, "force_tangential": f_t,
                "length": self.contact_length(u, c, lam_now, normal),
                "min_distance": self.min_distance(u, c)}

    def _barrier_of(self, u, c, pairs):
        """The barrier (N mm) of the pairs flagged in ``pairs`` (bool ``[K]``), penetrating
        pairs left out."""
        ue, _ = self._per_segment(u, c)
        poses = self._poses(u)
        xh = self.dhat ** 2

        def one(ue_s, element, local, length, mask):
            pa, pb = self._endpoints(ue_s, element, local)
            x = self._per_obstacle("sq_distances", pa, pb, poses)
            # a penetrating pair (a refused start) gives no force, as its lambda is 0
            x = jnp.where(mask & (x > 0), x, xh)
            w = self._weights(pa, pb, length, poses)
            return jnp.sum(jnp.where(pairs, w * barrier(x, xh), 0.0))

        per = jax.vmap(one)(ue, c["element"], c["local"], c["length"], c["mask"])
        return c["kappa"] * jnp.sum(per)

    def contact_length(self, u, c, lam, normal):
        """Length (mm) of body boundary in contact with the reported objects.

        A boundary segment is in contact where the normal force of all its pairs with the
        reported objects, over the segment's area (rest length x thickness), exceeds
        ``contact_pressure``; it then counts its length projected on the tangent of that force,
        so a staircase boundary along a slope or an arc counts the length of the surface it
        approximates, not the sum of its steps. With the pressure field converging under
        refinement, so does this length (``docs/contact.md``). Per segment, not per pair:
        against a polygon the segment's end-point pairs and the polygon's vertex pairs share
        the segment's pressure, and neither family alone measures it.
        """
        ue, _ = self._per_segment(u, c)
        pa, pb = jax.vmap(self._endpoints)(ue, c["element"], c["local"])
        obj = jnp.asarray(self.pair_object)
        force = jnp.sum(jnp.where(obj[None, :, None], lam[..., None] * normal, 0.0), axis=1)
        squared = jnp.sum(force * force, axis=-1)
        touched = squared > 0
        magnitude = jnp.where(touched, jnp.sqrt(jnp.where(touched, squared, 1.0)), 0.0)
        n = force / jnp.where(touched, magnitude, 1.0)[:, None]
        proj = jnp.abs(n[:, 0] * (pb - pa)[:, 1] - n[:, 1] * (pb - pa)[:, 0])
        area = c["length"] * self.thickness
        pressure = magnitude / jnp.where(area > 0, area, 1.0)
        on = (pressure > self.contact_pressure) & c["mask"]
        return jnp.sum(jnp.where(on, proj, 0.0))


def _frame_speed(p, dp, anchor, pose, dpose):
    """Bound on the speed (mm per unit step) of world point ``p`` moving by ``dp`` in the frame
    of an obstacle at ``pose`` moving by ``dpose`` (see ``ContactTerm.max_step``)."""
    w = jnp.linalg.norm(p - anchor - pose[:2])
    dw = jnp.linalg.norm(dp - dpose[:2])
    return dw + jnp.abs(dpose[2]) * (w + dw)


def _rotate(v, angle):
    """Vectors ``v [..., 2]`` rotated counter-clockwise by ``angle`` (rad, broadcast)."""
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([cos * v[..., 0] - sin * v[..., 1], sin * v[..., 0] + cos * v[..., 1]],
                     axis=-1)


def _additive_ccd(dist, d0, lp, s, iterations):
    """Additive CCD: the largest step fraction ``t`` in [0, 1] found safe, ``[cap, n]``.

    ``dist(t [cap, n]) -> [cap, n]`` distances after the step fraction ``t``; ``d0`` at
    ``t = 0``; ``lp`` bounds ``|d distance / dt|``. A step ``0.9 d / lp`` (the first
    ``(1 - s) d0 / lp``) cannot pass through contact; a pair stops once it would come closer
    than ``s d0``, or reaches ``t = 1``, or after ``iterations`` advances.
    """
    moving = (lp > 0) & (d0 > 0)
    lps = jnp.where(moving, lp, 1.0)
    t = jnp.where(moving, 0.0, jnp.where(d0 > 0, 1.0, 0.0))
    done = ~moving
    tc = (1.0 - s) * d0 / lps
    gap = s * d0

    def body(state):
        t, tc, done, k = state
        t_try = jnp.minimum(t + tc, 1.0)
        d = dist(jnp.where(done, t, t_try))
        stop = (d < gap) & (t > 0)
        reached = t_try >= 1.0
        t_new = jnp.where(done | stop, t, t_try)
        done_new = done | stop | reached
        return t_new, 0.9 * jnp.maximum(d, 0.0) / lps, done_new, k + 1

    t, _, _, _ = jax.lax.while_loop(lambda st: ~jnp.all(st[2]) & (st[3] < iterations), body,
                                    (t, tc, done, 0))
    return t

"""A deformable object: the half-disc on the symmetry plane, and its contact with the body.

:class:`SoftDisc` is the upper half ``y >= cy`` of a disc on a mapped structured Q4 mesh (the
elliptical square-to-disc map of ``[-1, 1] x [0, 1]``: ``x = cx + R u sqrt(1 - v^2 / 2)``,
``y = cy + R v sqrt(1 - u^2 / 2)``), Neo-Hookean with its own material. Its flat side lies on
the symmetry plane (``u_y = 0`` there; the mirror finger presses the other half) and its centre
is held (``u_x = 0``), so the object stays in place while the body pulls.

:class:`SoftContactTerm` is the barrier and lagged friction between the body's contact segments
and the object's outline: for every (body segment, object segment) pair, the two body end
points against the object segment and the two object end points against the body segment, each
weighted by half its segment's rest length times the thickness (the same surface integral as
the rigid pairs of :mod:`fem_jax.contact.term`).

Pairs that carry energy (within ``dhat``, or holding lagged friction) are found at every
evaluation without computing every pair's distance: a box test over all segment pairs (bounding
boxes grown by ``dhat``) compacted into ``_BOX_SLOTS x pair_capacity`` slots, then the exact
test on those, compacted into ``pair_capacity`` slots. Energy, gradient and the Hessians (16 x
16, exact, and projected to PSD per pair as IPC does for Newton's fallback: see
:class:`~fem_jax.potential.CoupledHessian`) run over those pairs, so they are exact unless more
pairs carry energy than there are slots (``overflow`` counts them; the simulator reports a step that
ends with any as ``CAPACITY_EXCEEDED``). The step filter runs additive CCD on the pairs whose
boxes swept over the step overlap (the step halved until they fit).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.contact.barrier import barrier, friction_f0, segment_pair_sq_distances
from fem_jax.contact.barrier import segment_parameter as _param
from fem_jax.contact.term import _additive_ccd, _dbarrier_dx
from fem_jax.hyperelastic import project_psd
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.potential import coupling_hessian

__all__ = ["SoftDisc", "SoftContactTerm"]

_BOX_SLOTS = 4  # box-test candidates per energy-carrying pair slot
_MAX_HALVINGS = 30  # step halvings the step filter tries to fit its candidates


@dataclasses.dataclass(frozen=True, eq=False)
class SoftDisc:
    """Deformable half-disc object (static).

    Attributes:
      centre: ``(cx, cy)`` (mm); the flat side lies on ``y = cy``.
      radius: (mm). material: its solid (e.g. E / 3 of the gripper).
      n_radial: elements across the radius (the mesh is ``2 n_radial x n_radial``).
      mu: friction coefficient against the body.
    """

    centre: tuple
    radius: float
    material: Material = Material(E=0.5)
    n_radial: int = 12
    mu: float = 0.0
    is_object = True

    def __post_init__(self):
        c = np.asarray(self.centre, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"SoftDisc: centre must be a finite 2-vector, got {self.centre}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"SoftDisc: radius must be finite and > 0, got {self.radius!r}")
        if not (isinstance(self.n_radial, (int, np.integer)) and self.n_radial >= 2):
            raise ValueError(f"SoftDisc: n_radial must be an integer >= 2, got {self.n_radial!r}")
        if not (math.isfinite(self.mu) and self.mu >= 0):
            raise ValueError(f"SoftDisc: mu must be finite and >= 0, got {self.mu!r}")
        object.__setattr__(self, "centre", (float(c[0]), float(c[1])))

    @property
    def mesh(self) -> StructuredMesh:
        """Connectivity: ``2 n_radial x n_radial`` elements of the reference rectangle."""
        return StructuredMesh(2 * self.n_radial, self.n_radial, 2.0, 1.0, -1.0, 0.0)

    @property
    def coords(self) -> np.ndarray:
        """Mapped node coordinates ``[n_nodes, 2]`` (mm)."""
        uv = self.mesh.coords
        u, v = uv[:, 0], uv[:, 1]
        x = self.centre[0] + self.radius * u * np.sqrt(1.0 - 0.5 * v * v)
        y = self.centre[1] + self.radius * v * np.sqrt(1.0 - 0.5 * u * u)
        return np.stack([x, y], axis=1)

    def outline(self):
        """The curved outline as element segments: ``(element [S], local [S, 2])`` from the
        left end of the flat side round to its right end."""
        m = self.mesh
        nx, ny = m.nelx, m.nely
        left = [(iy * nx, (0, 3)) for iy in range(ny)]  # upwards along u = -1
        top = [((ny - 1) * nx + ix, (3, 2)) for ix in range(nx)]
        right = [(iy * nx + nx - 1, (2, 1)) for iy in reversed(range(ny))]
        segs = left + top + right
        return (np.array([e for e, _ in segs], np.int32), np.array([l for _, l in segs], np.int32))

    def dirichlet(self) -> np.ndarray:
        """Held DOFs, bool ``[n_dofs]``: ``u_y`` on the flat side, ``u_x`` at the centre."""
        m = self.mesh
        fixed = np.zeros(m.n_dofs, bool)
        flat = np.arange(m.nelx + 1)
        fixed[2 * flat + 1] = True
        fixed[2 * self.n_radial] = True
        return fixed

    def inside(self, p):
        c = jnp.asarray(self.centre, p.dtype)
        return (jnp.sum((p - c) ** 2) < self.radius ** 2) & (p[1] >= self.centre[1])


@dataclasses.dataclass(frozen=True, eq=False)
class SoftContactTerm:
    """Barrier and lagged friction between the body (first in ``u``) and a :class:`SoftDisc`.

    Reads ``data["contact"]`` (the body's surface and ``kappa``, ``u_ref`` over both bodies) and
    ``data["soft"]``: ``lam, beta [S1, S2, 4]``, ``tangent [S1, S2, 4, 2]`` (lagged friction).
    Pair ``k`` of a segment pair: body end points a, b against the object segment (k = 0, 1),
    object end points a, b against the body segment (k = 2, 3). All pair arithmetic broadcasts
    over ``[S1, S2]``; per-pair functions are used only for the Hessians of the closest pairs.
    """

    n_body_dofs: int
    body_mesh: StructuredMesh
    body_coords: np.ndarray  # [n_el1, 4, 2]
    obj: SoftDisc
    obj_coords: np.ndarray  # [n_el2, 4, 2]
    obj_element: np.ndarray  # [S2]
    obj_local: np.ndarray  # [S2, 2]
    obj_length: np.ndarray  # [S2]
    thickness: float
    dhat: float
    eps_v: float
    pair_capacity: int
    ccd_separation: float
    ccd_iterations: int
    contact_pressure: float

    @classmethod
    def create(cls, body_mesh, obj: SoftDisc, model, body_material, pair_capacity=256):
        """Static set-up (``model`` a :class:`~fem_jax.contact.ContactModel`)."""
        om = obj.mesh
        xy = obj.coords
        element, local = obj.outline()
        ends = xy[om.elements[element[:, None], local]]  # [S2, 2, 2]
        h = min(body_mesh.hx, body_mesh.hy)
        return cls(body_mesh.n_dofs, body_mesh, body_mesh.coords[body_mesh.elements], obj,
                   xy[om.elements], element, local,
                   np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1), float(body_material.thickness),
                   model.dhat_rel * h, model.eps_v_rel * h, int(pair_capacity),
                   model.ccd_separation, model.ccd_iterations,
                   model.contact_pressure_rel * body_material.E)

    @property
    def frictional(self) -> bool:
        return self.obj.mu > 0

    @property
    def n_obj_segments(self) -> int:
        return int(self.obj_element.shape[0])

    # --- geometry --------------------------------------------------------------------------

    def _dofs(self, c):
        """Body element DOFs ``[S1, 8]`` and object element DOFs ``[S2, 8]`` (global)."""
        bd = jnp.asarray(self.body_mesh.element_dofs)[c["element"]]
        od = jnp.asarray(self.obj.mesh.element_dofs)[jnp.asarray(self.obj_element)]
        return bd, od + self.n_body_dofs

    def _points(self, u, c):
        """End points at ``u``, broadcast-ready: body ``ga, gb [S1, 1, 2]``, object
        ``oa, ob [1, S2, 2]``."""
        bd, od = self._dofs(c)
        xb = jnp.asarray(self.body_coords, u.dtype)[c["element"]] + u[bd].reshape(-1, 4, 2)
        xo = jnp.asarray(self.obj_coords, u.dtype)[jnp.asarray(self.obj_element)] + u[
            od].reshape(-1, 4, 2)

        def end(x, local, k):
            return jnp.take_along_axis(x, local[:, k, None, None], axis=1)[:, 0]

        lo = jnp.asarray(self.obj_local)
        return (end(xb, c["local"], 0)[:, None], end(xb, c["local"], 1)[:, None],
                end(xo, lo, 0)[None], end(xo, lo, 1)[None])

    def _pair_points(self, uu, eg, lg, eo, lo):
        """End points of one pair from its two elements' displacements ``uu [16]``."""
        xb = jnp.asarray(self.body_coords, uu.dtype)[eg] + uu[:8].reshape(4, 2)
        xo = jnp.asarray(self.obj_coords, uu.dtype)[eo] + uu[8:].reshape(4, 2)
        return xb[lg[0]], xb[lg[1]], xo[lo[0]], xo[lo[1]]

    _sq = staticmethod(segment_pair_sq_distances)

    def _weights(self, len_g, len_o):
        len_g, len_o = jnp.broadcast_arrays(len_g, len_o)
        return jnp.stack([len_g, len_g, len_o, len_o], axis=-1) * (0.5 * self.thickness)

    def _core(self, pts, refs, len_g, len_o, mask, kappa, lam, beta, tang):
        """Energy (N mm) of segment pairs, any broadcast shape ``[...]``: end points ``pts``
        and their step-start positions ``refs`` (4 arrays ``[..., 2]`` each)."""
        ga, gb, oa, ob = jnp.broadcast_arrays(*pts)
        xh = self.dhat ** 2
        x = jnp.where(mask[..., None], self._sq(ga, gb, oa, ob), xh)
        e = kappa * jnp.sum(self._weights(len_g, len_o) * barrier(x, xh), axis=-1)
        if self.frictional:
            dga, dgb, doa, dob = jnp.broadcast_arrays(*(p - r for p, r in zip(pts, refs,
                                                                            strict=True)))
            dp = jnp.stack([dga, dgb, doa, dob], axis=-2)
            seg_a = jnp.stack([doa, doa, dga, dga], axis=-2)
            seg_b = jnp.stack([dob, dob, dgb, dgb], axis=-2)
            rel = dp - ((1.0 - beta)[..., None] * seg_a + beta[..., None] * seg_b)
            y = jnp.abs(jnp.sum(tang * rel, axis=-1))
            fric = jnp.where(mask[..., None], self.obj.mu * lam, 0.0) * friction_f0(y, self.eps_v)
            e = e + jnp.sum(fric, axis=-1)
        return e

    def _lengths_mask(self, c):
        return (c["length"][:, None], jnp.asarray(self.obj_length)[None, :],
                jnp.broadcast_to(c["mask"][:, None], (c["mask"].shape[0], self.n_obj_segments)))

    # --- the term protocol -----------------------------------------------------------------

    def _boxes(self, u, c, du=None):
        """Bounding boxes ``(body lo, hi [S1, 2], object lo, hi [S2, 2])`` of the segments at
        ``u``, or swept from ``u`` to ``u + du``."""
        ga, gb, oa, ob = self._points(u, c)
        body, obj = [ga[:, 0], gb[:, 0]], [oa[0], ob[0]]
        if du is not None:
            ma, mb, na, nb = self._points(u + du, c)
            body, obj = body + [ma[:, 0], mb[:, 0]], obj + [na[0], nb[0]]
        body, obj = jnp.stack(body), jnp.stack(obj)
        return body.min(0), body.max(0), obj.min(0), obj.max(0)

    def _box_pairs(self, boxes, c, grow, extra=None):
        """Segment pairs whose boxes come within ``grow`` (or flagged in ``extra [S1, S2]``),
        compacted: ``(i, j, valid [slots], count)``."""
        blo, bhi, olo, ohi = boxes
        near = c["mask"][:, None]
        for k in range(2):
            near = near & (blo[:, None, k] - grow <= ohi[None, :, k]) & (
                olo[None, :, k] - grow <= bhi[:, None, k])
        if extra is not None:
            near = near | extra
        slots = min(_BOX_SLOTS * self.pair_capacity, near.size)
        count = jnp.sum(near).astype(jnp.int32)
        (flat,) = jnp.nonzero(near.reshape(-1), size=slots, fill_value=0)
        i, j = jnp.divmod(flat, self.n_obj_segments)
        return i, j, jnp.arange(slots) < count, count

    def _gather_points(self, u, c, i, j):
        """End points of the segment pairs ``(i, j)`` at ``u``: four arrays ``[P, 2]``."""
        ga, gb, oa, ob = self._points(u, c)
        return ga[i, 0], gb[i, 0], oa[0, j], ob[0, j]

    def _pairs(self, u, data):
        """The segment pairs that carry energy at ``u`` (within dhat, or holding lagged
        friction: a pair that separates keeps its lagged friction force for the rest of the
        load step), compacted: ``(i, j, valid [pair_capacity], count, excess)``; ``excess``
        counts those the slots cannot hold, and every box candidate beyond the box slots (never
        tested exactly), so an incomplete selection is never silent."""
        c = data["contact"]
        lagged = None
        if self.frictional:
            lagged = jnp.any(data["soft"]["lam"] > 0, axis=-1) & c["mask"][:, None]
        i, j, valid, n_box = self._box_pairs(self._boxes(u, c), c, self.dhat, lagged)
        d2 = jnp.min(self._sq(*self._gather_points(u, c, i, j)), axis=-1)
        needed = valid & (d2 < self.dhat ** 2)
        if lagged is not None:
            needed = needed | (valid & lagged[i, j])
        n = jnp.sum(needed).astype(jnp.int32)
        (k,) = jnp.nonzero(needed, size=self.pair_capacity, fill_value=0)
        excess = jnp.maximum(n - self.pair_capacity, 0) + jnp.maximum(n_box - valid.shape[0], 0)
        return i[k], j[k], jnp.arange(self.pair_capacity) < n, n, excess.astype(jnp.int32)

    def _pair_args(self, data, i, j):
        """Per-pair lengths and lagged friction state of the pairs ``(i, j)``."""
        c, s = data["contact"], data["soft"]
        return (c["length"][i], jnp.asarray(self.obj_length)[j], s["lam"][i, j],
                s["beta"][i, j], s["tangent"][i, j])

    def energy(self, u, data):
        c = data["contact"]
        i, j, valid, _, _ = self._pairs(u, data)
        len_g, len_o, lam, beta, tang = self._pair_args(data, i, j)
        e = self._core(self._gather_points(u, c, i, j), self._gather_points(c["u_ref"], c, i, j),
                       len_g, len_o, valid, c["kappa"], lam, beta, tang)
        return jnp.sum(e)

    def _distances(self, u, c):
        """Smallest squared distance of each segment pair ``[S1, S2]`` (inf for empty slots)."""
        d2 = jnp.min(self._sq(*self._points(u, c)), axis=-1)
        return jnp.where(c["mask"][:, None], d2, jnp.inf)

    def element_hessians(self, u, data):
        """:class:`CoupledHessian` of the pairs that carry energy."""
        c, s = data["contact"], data["soft"]
        i, j, active, _, _ = self._pairs(u, data)
        bd, od = self._dofs(c)
        dofs = jnp.concatenate([bd[i], od[j]], axis=1)  # [k, 16]
        eo = jnp.asarray(self.obj_element)[j]
        lo = jnp.asarray(self.obj_local)[j]
        len_o = jnp.asarray(self.obj_length)[j]

        def pair(uu, rr, eg, lg, len_g, mask, eo_, lo_, len_o_, lam, beta, tang):
            return self._core(self._pair_points(uu, eg, lg, eo_, lo_),
                              self._pair_points(rr, eg, lg, eo_, lo_), len_g, len_o_, mask,
                              c["kappa"], lam, beta, tang)

        args = (u[dofs], c["u_ref"][dofs], c["element"][i], c["local"][i], c["length"][i],
                active, eo, lo, len_o, s["lam"][i, j], s["beta"][i, j], s["tangent"][i, j])

        # A grasp has a few to a few dozen active pairs of the 256 slots (the active ones come
        # first): their Hessians (and PSD projections) are computed ``_few_slots`` at a time,
        # in as many chunks as they fill: one copy of the Hessian code in the program. A last
        # chunk that would run past the slots starts earlier and writes its overlap again.
        few, cap = self._few_slots, self.pair_capacity
        n_act = jnp.sum(active)

        def chunk(k, hh):
            first = jnp.minimum(k * few, cap - few)
            sub = [jax.lax.dynamic_slice_in_dim(a, first, few) for a in args]
            valid = first + jnp.arange(few) < n_act
            h = jnp.where(valid[:, None, None], jax.vmap(jax.hessian(pair))(*sub), 0.0)
            return tuple(jax.lax.dynamic_update_slice_in_dim(a, b, first, 0)
                         for a, b in zip(hh, (h, project_psd(h)), strict=True))

        zeros = jnp.zeros((cap, 16, 16), u.dtype)
        h, h_psd = jax.lax.fori_loop(0, (n_act + few - 1) // few, chunk, (zeros, zeros))
        n_el1 = self.body_mesh.n_elements
        return coupling_hessian(h, h_psd, c["element"][i], n_el1 + eo, dofs,
                                n_el1 + self.obj.mesh.n_elements)

    @property
    def _few_slots(self) -> int:
        """Pair slots whose Hessians are computed at a time: 32 on the CPU; all of them
        elsewhere, where ``vmap`` runs a loop to its longest member."""
        if jax.default_backend() != "cpu":
            return self.pair_capacity
        return min(self.pair_capacity, 32)

    def overflow(self, u, data):
        """Segment pairs that carry energy and that the selection cannot hold (int32, 0 when
        all fit)."""
        return self._pairs(u, data)[4]

    def max_step(self, u, du, data):
        """Additive CCD on the segment pairs whose boxes swept over the step overlap (the step
        halved until they fit in their slots; 0 if they never do, a crowded state that the
        energy's own count reports); relative motion bound: the largest end-point motion of
        each segment, added."""
        c = data["contact"]

        def select(alpha):
            return self._box_pairs(self._boxes(u, c, alpha * du), c, 0.0)

        def crowded(state):
            alpha, k = state
            _, _, valid, count = select(alpha)
            return (count > valid.shape[0]) & (k < _MAX_HALVINGS)

        alpha, _ = jax.lax.while_loop(crowded, lambda s: (0.5 * s[0], s[1] + 1),
                                      (jnp.ones((), u.dtype), 0))
        i, j, valid, count = select(alpha)
        pts = self._gather_points(u, c, i, j)
        dpts = [m - p for m, p in zip(self._gather_points(u + alpha * du, c, i, j), pts,
                                      strict=True)]
        lg = jnp.maximum(jnp.linalg.norm(dpts[0], axis=-1), jnp.linalg.norm(dpts[1], axis=-1))
        lo = jnp.maximum(jnp.linalg.norm(dpts[2], axis=-1), jnp.linalg.norm(dpts[3], axis=-1))
        lp = (lg + lo)[:, None]

        def dist(t):  # t [P, 1] -> distances [P, 1]
            at = [p + t * d for p, d in zip(pts, dpts, strict=True)]
            d = jnp.sqrt(jnp.min(self._sq(*at), axis=-1, keepdims=True))
            return jnp.where(valid[:, None], d, jnp.inf)

        d0 = dist(jnp.zeros(lp.shape, u.dtype))
        t = _additive_ccd(dist, d0, lp, self.ccd_separation, self.ccd_iterations)
        safe = alpha * jnp.minimum(jnp.min(t), 1.0)
        return jnp.where(count > valid.shape[0], 0.0, safe).astype(u.dtype)

    # --- lagged friction and outputs --------------------------------------------------------

    def lagged_friction(self, u, c):
        """Friction state frozen at ``u``: ``lam, beta [S1, S2, 4]``, ``tangent [..., 2]``."""
        ga, gb, oa, ob = jnp.broadcast_arrays(*self._points(u, c))
        len_g, len_o, mask = self._lengths_mask(c)
        xh = self.dhat ** 2
        x = jnp.where(mask[..., None], self._sq(ga, gb, oa, ob), xh)
        lam = -c["kappa"] * self._weights(len_g, len_o) * _dbarrier_dx(x, xh) * 2.0 * jnp.sqrt(x)
        beta = jnp.stack([_param(ga, oa, ob), _param(gb, oa, ob), _param(oa, ga, gb),
                          _param(ob, ga, gb)], axis=-1)
        tang = jnp.stack([ob - oa, ob - oa, gb - ga, gb - ga], axis=-2)
        tang = tang / jnp.maximum(jnp.linalg.norm(tang, axis=-1, keepdims=True), 1e-300)
        return jnp.where(mask[..., None], lam, 0.0), beta, tang

    def start_check(self, u0, c, solid_at):
        """``(ok, distance)`` at ``u0``: the smallest pair distance, ``<= 0`` when a body
        boundary point lies inside the object or touches it, or (at rest) the object's centre
        lies in solid material (``solid_at``: points ``[n, 2]`` -> bool ``[n]``)."""
        d = jnp.sqrt(jnp.min(self._distances(u0, c)))
        ga, gb, _, _ = self._points(u0, c)
        inside = jax.vmap(self.obj.inside)
        any_inside = jnp.any(c["mask"] & (inside(ga[:, 0]) | inside(gb[:, 0])))
        centre = np.asarray([[self.obj.centre[0], self.obj.centre[1] + 0.5 * self.obj.radius]])
        embedded = jnp.any(solid_at(centre)) & jnp.all(u0 == 0)
        d = jnp.where(any_inside | embedded, jnp.minimum(d, 0.0), d)
        return d > 0, d

    def outputs(self, u, data):
        """Forces on the object (N; barrier and friction parts), contact length (mm: half of
        each body segment per end point whose strongest pair pressure exceeds
        ``contact_pressure``, projected on that object segment), minimum distance (mm)."""
        c, s = data["contact"], data["soft"]
        n1 = self.n_body_dofs
        no_fric = dict(s, lam=jnp.zeros_like(s["lam"]))
        g_b = jax.grad(self.energy)(u, dict(data, soft=no_fric))
        g_all = jax.grad(self.energy)(u, data)
        obj = slice(n1, n1 + self.obj.mesh.n_dofs)
        f_n = -g_b[obj].reshape(-1, 2).sum(axis=0)
        f_t = -(g_all - g_b)[obj].reshape(-1, 2).sum(axis=0)
        lam = self.lagged_friction(u, c)[0]
        ga, gb, oa, ob = self._points(u, c)
        seg_o = ob - oa
        proj = jnp.abs(jnp.sum(seg_o * (gb - ga), axis=-1)) / jnp.maximum(
            jnp.linalg.norm(seg_o, axis=-1), 1e-300)  # [S1, S2]
        area = c["length"][:, None, None] * (0.5 * self.thickness)
        pressure = lam[..., :2] / jnp.where(area > 0, area, 1.0)  # body end points [S1, S2, 2]
        best = jnp.argmax(pressure, axis=1)  # each end point's strongest object segment [S1, 2]
        p_best = jnp.max(pressure, axis=1)
        proj_best = jnp.take_along_axis(proj, best, 1)  # [S1, 2]
        length = jnp.sum(jnp.where(c["mask"][:, None] & (p_best > self.contact_pressure),
                                   0.5 * proj_best, 0.0))
        return {"force_normal": f_n, "force_tangential": f_t, "length": length,
                "min_distance": jnp.sqrt(jnp.min(self._distances(u, c)))}

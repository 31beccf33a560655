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
the rigid pairs of :mod:`fem_jax.contact.term`). Energies and the collision check run over all
pairs; Hessians (16 x 16, projected to PSD, as IPC does) are built for the ``pair_capacity``
closest segment pairs only, and a design with more active pairs than that is counted
(``overflow``; the Newton direction then misses those couplings and converges more slowly).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.contact.barrier import barrier, friction_f0, point_segment_sq_distance
from fem_jax.contact.barrier import segment_parameter as _param
from fem_jax.contact.term import _additive_ccd, _dbarrier_dx
from fem_jax.hyperelastic import project_psd
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.potential import CoupledHessian

__all__ = ["SoftDisc", "SoftContactTerm"]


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


def _ps(p, a, b):
    return point_segment_sq_distance(p, a, b)


@dataclasses.dataclass(frozen=True, eq=False)
class SoftContactTerm:
    """Barrier and lagged friction between the body (first in ``u``) and a :class:`SoftDisc`.

    Reads ``data["contact"]`` (the body's surface and ``kappa``, ``u_ref`` over both bodies) and
    ``data["soft"]``: ``lam, beta [S1, S2, 4]``, ``tangent [S1, S2, 4, 2]`` (lagged friction).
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

    def _ends(self, coords, element, local, ue):
        x = jnp.asarray(coords, ue.dtype)[element] + ue.reshape(4, 2)
        return x[local[0]], x[local[1]]

    def _pair_points(self, ug, uo, eg, lg, eo, lo):
        ga, gb = self._ends(self.body_coords, eg, lg, ug)
        oa, ob = self._ends(self.obj_coords, eo, lo, uo)
        return ga, gb, oa, ob

    @staticmethod
    def _sq(ga, gb, oa, ob):
        return jnp.stack([_ps(ga, oa, ob), _ps(gb, oa, ob), _ps(oa, ga, gb), _ps(ob, ga, gb)])

    def _pair_energy(self, uu, rr, eg, lg, len_g, mask, eo, lo, len_o, kappa, lam, beta, tang):
        """Energy of one (body segment, object segment) pair; ``uu, rr [16]`` displacements
        (current, step start) of the two elements."""
        ga, gb, oa, ob = self._pair_points(uu[:8], uu[8:], eg, lg, eo, lo)
        xh = self.dhat ** 2
        x = jnp.where(mask, self._sq(ga, gb, oa, ob), xh)
        w = jnp.stack([len_g, len_g, len_o, len_o]) * (0.5 * self.thickness)
        e = kappa * jnp.sum(w * barrier(x, xh))
        if self.frictional:
            ra, rb, qa, qb = self._pair_points(rr[:8], rr[8:], eg, lg, eo, lo)
            dp = jnp.stack([ga - ra, gb - rb, oa - qa, ob - qb])
            seg_a = jnp.stack([oa - qa, oa - qa, ga - ra, ga - ra])
            seg_b = jnp.stack([ob - qb, ob - qb, gb - rb, gb - rb])
            rel = dp - ((1.0 - beta)[:, None] * seg_a + beta[:, None] * seg_b)
            y = jnp.abs(jnp.sum(tang * rel, axis=-1))
            e = e + jnp.sum(jnp.where(mask, self.obj.mu * lam, 0.0) * friction_f0(y, self.eps_v))
        return e

    def _all(self, fn, u, c, *extra):
        """``fn`` over all pairs ``[S1, S2]`` (nested vmap)."""
        bd, od = self._dofs(c)
        ub, uo = u[bd], u[od]
        rb, ro = c["u_ref"][bd], c["u_ref"][od]
        eo, lo, leno = (jnp.asarray(a) for a in (self.obj_element, self.obj_local,
                                                  self.obj_length))

        def row(ug, rg, eg, lg, len_g, mask, *row_extra):
            def one(uo_j, ro_j, eo_j, lo_j, len_o, *pair_extra):
                return fn(jnp.concatenate([ug, uo_j]), jnp.concatenate([rg, ro_j]), eg, lg,
                          len_g, mask, eo_j, lo_j, len_o, *pair_extra)

            return jax.vmap(one)(uo, ro, eo, lo, leno, *row_extra)

        return jax.vmap(row)(ub, rb, c["element"], c["local"], c["length"], c["mask"],
                             *extra)

    # --- the term protocol -----------------------------------------------------------------

    def energy(self, u, data):
        c, s = data["contact"], data["soft"]
        kappa = c["kappa"]

        def fn(uu, rr, eg, lg, len_g, mask, eo, lo, len_o, lam, beta, tang):
            return self._pair_energy(uu, rr, eg, lg, len_g, mask, eo, lo, len_o, kappa, lam,
                                     beta, tang)

        return jnp.sum(self._all(fn, u, c, s["lam"], s["beta"], s["tangent"]))

    def _distances(self, u, c):
        """Smallest squared distance of each pair ``[S1, S2]`` (``inf`` for empty slots)."""
        def fn(uu, rr, eg, lg, len_g, mask, eo, lo, len_o):
            return jnp.where(mask, jnp.min(self._sq(*self._pair_points(uu[:8], uu[8:], eg, lg,
                                                                        eo, lo))), jnp.inf)

        return self._all(fn, u, c)

    def element_hessians(self, u, data):
        """:class:`CoupledHessian` of the ``pair_capacity`` closest segment pairs."""
        c, s = data["contact"], data["soft"]
        n1, n2 = c["element"].shape[0], self.n_obj_segments
        d2 = self._distances(u, c).reshape(-1)
        k = min(self.pair_capacity, n1 * n2)
        _, idx = jax.lax.top_k(-d2, k)
        i, j = jnp.divmod(idx, n2)
        active = d2[idx] < self.dhat ** 2
        bd, od = self._dofs(c)
        dofs = jnp.concatenate([bd[i], od[j]], axis=1)  # [k, 16]
        eo, lo, leno = (jnp.asarray(a)[j] for a in (self.obj_element, self.obj_local,
                                                     self.obj_length))

        def hess(uu, rr, eg, lg, len_g, mask, eo_, lo_, len_o, lam, beta, tang):
            return jax.hessian(self._pair_energy)(uu, rr, eg, lg, len_g, mask, eo_, lo_, len_o,
                                                   c["kappa"], lam, beta, tang)

        h = jax.vmap(hess)(u[dofs], c["u_ref"][dofs], c["element"][i], c["local"][i],
                           c["length"][i], c["mask"][i] & active, eo, lo, leno,
                           s["lam"][i, j], s["beta"][i, j], s["tangent"][i, j])
        h = project_psd(jnp.where(active[:, None, None], h, 0.0))
        n_el1 = self.body_mesh.n_elements
        n_el = n_el1 + self.obj.mesh.n_elements
        e_body = c["element"][i]
        e_obj = n_el1 + jnp.asarray(self.obj_element)[j]
        contact = jnp.zeros((n_el, 8, 8), u.dtype)
        contact = contact.at[e_body].add(h[:, :8, :8]).at[e_obj].add(h[:, 8:, 8:])
        pairs = h.at[:, :8, :8].set(0.0).at[:, 8:, 8:].set(0.0)
        return CoupledHessian(jnp.zeros((n_el, 8, 8), u.dtype), contact, pairs, dofs)

    def overflow(self, u, c):
        """Active segment pairs beyond ``pair_capacity`` (int32, 0 when all fit)."""
        n_active = jnp.sum(self._distances(u, c) < self.dhat ** 2)
        return jnp.maximum(n_active - self.pair_capacity, 0).astype(jnp.int32)

    def max_step(self, u, du, data):
        """Additive CCD on every pair (relative motion bound: the largest end-point motion
        of each segment, added)."""
        c = data["contact"]
        bd, od = self._dofs(c)

        def motion(d8, local):
            x = d8.reshape(4, 2)
            return jnp.maximum(jnp.linalg.norm(x[local[0]]), jnp.linalg.norm(x[local[1]]))

        lg = jax.vmap(motion)(du[bd], c["local"])
        lo = jax.vmap(motion)(du[od], jnp.asarray(self.obj_local))
        lp = lg[:, None] + lo[None, :]

        def pair_distance(uu, eg, lg_, mask, eo, lo_):
            pts = self._pair_points(uu[:8], uu[8:], eg, lg_, eo, lo_)
            return jnp.where(mask, jnp.sqrt(jnp.min(self._sq(*pts))), jnp.inf)

        def dist(t):
            return _pairwise_at(self, u, du, c, t, pair_distance)

        d0 = dist(jnp.zeros(lp.shape, u.dtype))
        t = _additive_ccd(dist, d0, lp, self.ccd_separation, self.ccd_iterations)
        return jnp.minimum(jnp.min(t), 1.0).astype(u.dtype)

    # --- lagged friction and outputs --------------------------------------------------------

    def lagged_friction(self, u, c):
        """Friction state frozen at ``u``: ``lam, beta [S1, S2, 4]``, ``tangent [..., 2]``."""
        kappa = c["kappa"]
        xh = self.dhat ** 2

        def fn(uu, rr, eg, lg, len_g, mask, eo, lo, len_o):
            ga, gb, oa, ob = self._pair_points(uu[:8], uu[8:], eg, lg, eo, lo)
            x = jnp.where(mask, self._sq(ga, gb, oa, ob), xh)
            w = jnp.stack([len_g, len_g, len_o, len_o]) * (0.5 * self.thickness)
            lam = -kappa * w * _dbarrier_dx(x, xh) * 2.0 * jnp.sqrt(x)
            beta = jnp.stack([_param(ga, oa, ob), _param(gb, oa, ob), _param(oa, ga, gb),
                              _param(ob, ga, gb)])
            tang = jnp.stack([ob - oa, ob - oa, gb - ga, gb - ga])
            tang = tang / jnp.maximum(jnp.linalg.norm(tang, axis=-1, keepdims=True), 1e-300)
            return jnp.where(mask, lam, 0.0), beta, tang

        return self._all(fn, u, c)

    def start_check(self, c):
        """``(ok, distance)`` at rest: the smallest pair distance, ``<= 0`` when a body
        boundary point lies inside the object or touches it."""
        u0 = jnp.zeros(self.n_body_dofs + self.obj.mesh.n_dofs, c["length"].dtype)
        d = jnp.sqrt(jnp.min(self._distances(u0, c)))
        bd, _ = self._dofs(c)

        def inside(ue, element, local, mask):
            a, b = self._ends(self.body_coords, element, local, ue)
            return mask & (self.obj.inside(a) | self.obj.inside(b))

        any_inside = jnp.any(jax.vmap(inside)(u0[bd], c["element"], c["local"], c["mask"]))
        d = jnp.where(any_inside, jnp.minimum(d, 0.0), d)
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
        f_n = -g_b[n1:].reshape(-1, 2).sum(axis=0)
        f_t = -(g_all - g_b)[n1:].reshape(-1, 2).sum(axis=0)
        lam = self.lagged_friction(u, c)[0]

        def seg_proj(uu, rr, eg, lg, len_g, mask, eo, lo, len_o):
            ga, gb, oa, ob = self._pair_points(uu[:8], uu[8:], eg, lg, eo, lo)
            return jnp.abs(jnp.dot(ob - oa, gb - ga)) / jnp.maximum(
                jnp.linalg.norm(ob - oa), 1e-300)

        proj = self._all(seg_proj, u, c)  # [S1, S2]
        area = c["length"][:, None, None] * (0.5 * self.thickness)
        pressure = lam[..., :2] / jnp.where(area > 0, area, 1.0)  # body end points [S1, S2, 2]
        best = jnp.argmax(pressure, axis=1)  # each end point's strongest object segment [S1, 2]
        p_best = jnp.max(pressure, axis=1)
        proj_best = jnp.take_along_axis(proj, best, 1)  # [S1, 2]
        length = jnp.sum(jnp.where(c["mask"][:, None] & (p_best > self.contact_pressure),
                                   0.5 * proj_best, 0.0))
        return {"force_normal": f_n, "force_tangential": f_t, "length": length,
                "min_distance": jnp.sqrt(jnp.min(self._distances(u, c)))}


def _pairwise_at(term, u, du, c, t, fn):
    """``fn`` over all pairs with each pair's elements moved to its own step fraction
    ``t [S1, S2]``."""
    bd, od = term._dofs(c)
    ub, uo, dub, duo = u[bd], u[od], du[bd], du[od]
    eo, lo = jnp.asarray(term.obj_element), jnp.asarray(term.obj_local)

    def row(ug, dg, eg, lg, mask, t_row):
        def one(uo_j, do_j, eo_j, lo_j, t_ij):
            uu = jnp.concatenate([ug + t_ij * dg, uo_j + t_ij * do_j])
            return fn(uu, eg, lg, mask, eo_j, lo_j)

        return jax.vmap(one)(uo, duo, eo, lo, t_row)

    return jax.vmap(row)(ub, dub, c["element"], c["local"], c["mask"], t)

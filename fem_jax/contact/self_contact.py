"""Self-contact of the body: its contact segments against each other (IPC barrier, frictionless).

For every pair of the body's contact segments ``(i, j)`` that share no node, the two end points
of ``i`` against segment ``j`` and the two end points of ``j`` against segment ``i`` carry
IPC's barrier ``kappa w b(d^2, dhat^2)``, each weighted by half its segment's rest length times
the thickness (the surface integral of :mod:`fem_jax.contact.term` and
:mod:`fem_jax.contact.soft`; the same ``kappa`` and ``dhat``).

Candidates, with fixed shapes and exact energies: at every evaluation the segment pairs whose
bounding boxes, grown by ``dhat``, overlap are compacted into ``capacity`` slots
(``jnp.nonzero`` with a fixed size). A pair outside that set is farther than ``dhat`` apart and
carries no energy, so the energy, its gradient and the Hessian over the candidates are those of
all pairs, unless more pairs overlap than there are slots (:meth:`SelfContactTerm.overflow`
counts them; the simulator reports ``CAPACITY_EXCEEDED``). The step filter selects the pairs
whose boxes swept over the step overlap (halving the step until they fit) and runs additive CCD
on them. Segments sharing a node are never paired (a segment's neighbours would need an
element folded flat to come within ``dhat``), so the resolution of self-contact is one
element: material may overlap inside the corner cell of a staircase corner, nowhere else.

Every pair couples two elements, so the Hessian is a :class:`~fem_jax.potential.CoupledHessian`
(16 x 16 blocks, exact, with their per-pair PSD projections for Newton's fallback) and the
body is solved by
:func:`fem_jax.coupled.coupled_solve`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.contact.barrier import barrier, segment_pair_sq_distances
from fem_jax.contact.term import _additive_ccd
from fem_jax.hyperelastic import project_psd
from fem_jax.mesh import StructuredMesh
from fem_jax.potential import coupling_hessian

__all__ = ["SelfContactTerm"]

_NEIGHBOUR_SLOTS = 64  # segments of its 3 x 3 broad-phase cells a segment is tested against
_CELL_RANGE = 1 << 15  # cells per axis of the broad-phase key (clipped beyond)
_MAX_HALVINGS = 30  # step halvings the step filter tries to fit its candidates


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _segments_cross(pa, pb, qa, qb):
    """Whether segments ``[pa, pb]`` and ``[qa, qb]`` cross at an interior point of both."""
    o1, o2 = _cross(pb - pa, qa - pa), _cross(pb - pa, qb - pa)
    o3, o4 = _cross(qb - qa, pa - qa), _cross(qb - qa, pb - qa)
    return (o1 * o2 < 0) & (o3 * o4 < 0)


@dataclasses.dataclass(frozen=True, eq=False)
class SelfContactTerm:
    """Barrier between the body's own contact segments (one design; module docstring).

    Reads ``data["contact"]``: the surface (``element, local, length, mask``) and ``kappa``.
    Build with :meth:`create`.
    """

    mesh: StructuredMesh
    element_coords: np.ndarray  # [n_el, 4, 2] rest node positions (mm)
    thickness: float
    dhat: float
    capacity: int
    ccd_separation: float
    ccd_iterations: int

    @classmethod
    def create(cls, mesh: StructuredMesh, model, material, coords=None):
        """Static set-up (``model`` a :class:`~fem_jax.contact.ContactModel`)."""
        xy = np.asarray(mesh.coords if coords is None else coords, np.float64)
        h = min(mesh.hx, mesh.hy)
        return cls(mesh, xy[mesh.elements], float(material.thickness), model.dhat_rel * h,
                   int(model.self_capacity), model.ccd_separation, model.ccd_iterations)

    # --- geometry --------------------------------------------------------------------------

    def _ends(self, u, c):
        """End points ``pa, pb [S, 2]`` of the segments at ``u`` (mm)."""
        ed = jnp.asarray(self.mesh.element_dofs)[c["element"]]
        x = jnp.asarray(self.element_coords, u.dtype)[c["element"]] + u[ed].reshape(-1, 4, 2)
        return (jnp.take_along_axis(x, c["local"][:, 0, None, None], 1)[:, 0],
                jnp.take_along_axis(x, c["local"][:, 1, None, None], 1)[:, 0])

    def _select(self, lo, hi, c, grow):
        """Candidate pairs: segments ``i < j`` sharing no node whose boxes ``[lo, hi]``
        (``[S, 2]``) come within ``grow`` of each other.

        Broad phase on a uniform grid of cells as large as the largest box plus ``grow``: two
        such boxes can only meet if their lower corners lie in the same or adjacent cells, so
        each segment is tested against the first ``_NEIGHBOUR_SLOTS`` segments of its 3 x 3
        cells, found by sorting the cell keys. Returns ``(i, j, valid [capacity], found,
        excess)``: ``found`` pairs met the test, ``excess`` is how many are not represented (found
        beyond ``capacity``, plus every segment a crowded neighbourhood could not offer), so an
        incomplete selection is never silent.
        """
        s, k = lo.shape[0], _NEIGHBOUR_SLOTS
        mask = c["mask"]
        size = jnp.max(jnp.where(mask[:, None], hi - lo, 0.0)) + grow
        size = jnp.maximum(size, 1e-9 * min(self.mesh.hx, self.mesh.hy))
        origin = jnp.min(jnp.where(mask[:, None], lo, jnp.inf), axis=0)
        cell = jnp.clip(jnp.floor((lo - origin) / size), 0, _CELL_RANGE - 3).astype(jnp.int32) + 1
        key = jnp.where(mask, cell[:, 0] * _CELL_RANGE + cell[:, 1], _CELL_RANGE ** 2)
        order = jnp.argsort(key)
        sorted_key = key[order]
        offsets = jnp.asarray([dx * _CELL_RANGE + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)])
        query = key[:, None] + offsets[None, :]  # [S, 9]
        first = jnp.searchsorted(sorted_key, query, side="left", method="scan_unrolled")
        n_cell = jnp.searchsorted(sorted_key, query, side="right", method="scan_unrolled") - first
        # Slot m of segment i: the (m - before)-th segment of the neighbour cell holding it.
        end = jnp.cumsum(n_cell, axis=1)  # [S, 9]
        slot = jnp.arange(k)
        which = jax.vmap(lambda e: jnp.searchsorted(e, slot, side="right",
                                                    method="scan_unrolled"))(end)  # 0..9
        offered = which < 9
        which = jnp.minimum(which, 8)
        before = jnp.take_along_axis(end - n_cell, which, 1)
        pos = jnp.take_along_axis(first, which, 1) + slot[None, :] - before
        j = order[jnp.clip(pos, 0, s - 1)]  # [S, K]
        i = jnp.broadcast_to(jnp.arange(s)[:, None], j.shape)
        near = offered & (i < j) & mask[:, None] & mask[j]
        for a in range(2):
            near = near & (lo[:, None, a] - grow <= hi[j, a]) & (lo[j, a] - grow <= hi[:, None, a])
        nodes = jnp.take_along_axis(jnp.asarray(self.mesh.elements)[c["element"]], c["local"], 1)
        for a in range(2):
            for b in range(2):
                near = near & (nodes[:, None, a] != nodes[j, b])
        missed = jnp.sum(jnp.where(mask, jnp.maximum(end[:, -1] - k, 0), 0))
        found = jnp.sum(near).astype(jnp.int32)
        (flat,) = jnp.nonzero(near.reshape(-1), size=self.capacity, fill_value=0)
        excess = (jnp.maximum(found - self.capacity, 0) + missed).astype(jnp.int32)
        return flat // k, j.reshape(-1)[flat], jnp.arange(self.capacity) < found, found, excess

    def _near(self, u, c):
        pa, pb = self._ends(u, c)
        return (pa, pb, *self._select(jnp.minimum(pa, pb), jnp.maximum(pa, pb), c, self.dhat))

    _sq = staticmethod(segment_pair_sq_distances)

    def _pair_energy(self, ga, gb, oa, ob, len_i, len_j, valid, kappa):
        xh = self.dhat ** 2
        x = jnp.where(valid[..., None], self._sq(ga, gb, oa, ob), xh)
        w = jnp.stack([len_i, len_i, len_j, len_j], axis=-1) * (0.5 * self.thickness)
        return kappa * jnp.sum(w * barrier(x, xh), axis=-1)

    # --- the term protocol -----------------------------------------------------------------

    def energy(self, u, data):
        c = data["contact"]
        pa, pb, i, j, valid, _, _ = self._near(u, c)
        return jnp.sum(self._pair_energy(pa[i], pb[i], pa[j], pb[j], c["length"][i],
                                         c["length"][j], valid, c["kappa"]))

    def element_hessians(self, u, data):
        """:class:`CoupledHessian` of the candidate pairs (exact, and projected to PSD per
        pair)."""
        c = data["contact"]
        _, _, i, j, valid, _, _ = self._near(u, c)
        ed = jnp.asarray(self.mesh.element_dofs)[c["element"]]
        dofs = jnp.concatenate([ed[i], ed[j]], axis=1)  # [P, 16]
        ei, ej = c["element"][i], c["element"][j]
        coords = jnp.asarray(self.element_coords, u.dtype)

        def pair(uu, ei_, li, ej_, lj, len_i, len_j, v):
            xi = coords[ei_] + uu[:8].reshape(4, 2)
            xj = coords[ej_] + uu[8:].reshape(4, 2)
            return self._pair_energy(xi[li[0]], xi[li[1]], xj[lj[0]], xj[lj[1]], len_i, len_j,
                                     v, c["kappa"])

        h = jax.vmap(jax.hessian(pair))(u[dofs], ei, c["local"][i], ej, c["local"][j],
                                        c["length"][i], c["length"][j], valid)
        h = jnp.where(valid[:, None, None], h, 0.0)
        n_el = self.mesh.n_elements
        return coupling_hessian(h, project_psd(h), ei, ej, dofs, n_el)

    def max_step(self, u, du, data):
        """Additive CCD on the pairs whose boxes swept over the step overlap; the step is
        halved first until they fit in ``capacity`` (0 if they never do: a crowded state, which
        the energy's own count reports as overflow)."""
        c = data["contact"]
        pa, pb = self._ends(u, c)
        qa, qb = self._ends(u + du, c)
        da, db = qa - pa, qb - pb

        def select(alpha):
            ea, eb = pa + alpha * da, pb + alpha * db
            lo = jnp.minimum(jnp.minimum(pa, pb), jnp.minimum(ea, eb))
            hi = jnp.maximum(jnp.maximum(pa, pb), jnp.maximum(ea, eb))
            return self._select(lo, hi, c, 0.0)

        alpha, _ = jax.lax.while_loop(
            lambda s: (select(s[0])[4] > 0) & (s[1] < _MAX_HALVINGS),
            lambda s: (0.5 * s[0], s[1] + 1), (jnp.ones((), u.dtype), 0))
        i, j, valid, _, excess = select(alpha)
        moves = alpha * jnp.maximum(jnp.linalg.norm(da, axis=1), jnp.linalg.norm(db, axis=1))
        lp = (moves[i] + moves[j])[:, None]

        def dist(t):  # t [P, 1] -> distances [P, 1]
            s = alpha * t
            d2 = self._sq(pa[i] + s * da[i], pb[i] + s * db[i], pa[j] + s * da[j],
                          pb[j] + s * db[j])
            return jnp.where(valid[:, None], jnp.sqrt(jnp.min(d2, axis=-1, keepdims=True)),
                             jnp.inf)

        d0 = dist(jnp.zeros((self.capacity, 1), u.dtype))
        t = _additive_ccd(dist, d0, lp, self.ccd_separation, self.ccd_iterations)
        safe = alpha * jnp.minimum(jnp.min(t), 1.0)
        return jnp.where(excess > 0, 0.0, safe).astype(u.dtype)

    # --- checks and outputs ----------------------------------------------------------------

    def overflow(self, u, data):
        """Segment pairs within reach of each other that the selection cannot hold: beyond
        ``capacity``, plus segments a crowded broad-phase neighbourhood could not offer
        (int32, 0 when the energy is complete)."""
        return self._near(u, data["contact"])[6]

    def min_distance(self, u, c):
        """Smallest distance (mm) of any candidate pair, ``inf`` when none is within ``dhat``;
        0 where two segments cross."""
        pa, pb, i, j, valid, _, _ = self._near(u, c)
        ga, gb, oa, ob = pa[i], pb[i], pa[j], pb[j]
        d = jnp.sqrt(jnp.min(self._sq(ga, gb, oa, ob), axis=-1))
        d = jnp.where(_segments_cross(ga, gb, oa, ob), 0.0, d)
        return jnp.min(jnp.where(valid, d, jnp.inf))

    def active_pairs(self, u, c):
        """Candidate segment pairs with a point-segment pair within ``dhat`` (int32)."""
        pa, pb, i, j, valid, _, _ = self._near(u, c)
        d2 = jnp.min(self._sq(pa[i], pb[i], pa[j], pb[j]), axis=-1)
        return jnp.sum(valid & (d2 < self.dhat ** 2)).astype(jnp.int32)

"""Rigid obstacles behind one geometry interface: a half-plane wall, a disc, a simple polygon.

The deformable body's contact boundary is a set of segments ``[pa, pb]`` (mm, current
positions, see :mod:`fem_jax.contact.surface`). An obstacle turns one segment into a fixed
number ``n_pairs`` of contact *pairs*; pair ``k`` couples the body's material point
``g = (1 - beta_k) pa + beta_k pb`` with the obstacle's closest point. Every method works on one
segment (batch with ``vmap``):

* ``sq_distances(pa, pb) -> [n_pairs]``: squared distances (mm^2) fed to the barrier; ``0``
  where the pair penetrates (the barrier is then ``+inf``);
* ``distances(pa, pb) -> [n_pairs]``: signed distances (mm), negative when penetrating (only
  the disc and the wall have an inside; polygon pairs are unsigned, the step filter keeps them
  apart);
* ``weights(pa, pb, length, dhat) -> [n_pairs]``: quadrature weight of each pair (mm), from
  the segment's rest ``length`` (``dhat`` the barrier's reach, mm): against the wall and the
  disc the segment carries its length projected on the obstacle's tangent (:func:`facing`),
  so a side edge meeting the obstacle at a corner counts nothing and each length of the
  obstacle's surface is counted once; against a polygon the mean of the body's and the
  polygon's quadratures with duplicates subtracted (some weights are negative, see
  :class:`Polygon`);
* ``frames(pa, pb) -> (beta [n_pairs], normal [n_pairs, 2])``: closest-point parameter on the
  segment and unit normal pointing from the obstacle to the body (friction, force directions);
* ``motion_bound(da, db) -> [n_pairs]``: a bound on how fast each pair's distance can shrink
  when the end points move by ``da, db`` (the continuous collision check);
* ``inside(p) -> bool``: whether a point lies inside the obstacle; ``probes`` ``[n, 2]``:
  points of the obstacle that must not lie in solid material at rest; ``crosses(pa, pb)``:
  whether the segment crosses the obstacle's outline (the start-configuration check);

``mu`` is the Coulomb friction coefficient of the body against the obstacle; ``is_object``
marks obstacles whose contact force and contact length are reported (the symmetry wall is not).
``anchor`` ``(x, y)`` (mm) is the point an obstacle that follows a prescribed rigid motion
rotates about (``ContactModel.moving``): the wall's point nearest the origin, the disc's
centre, the mean of the polygon's vertices. The methods above always take points in the
obstacle's own frame (its rest position).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.contact.barrier import point_segment_sq_distance, segment_parameter

__all__ = ["Wall", "Disc", "Polygon"]


def _unit(v):
    """``v / |v|``, 0 for ``v = 0`` with a zero derivative there (the weights of an unused
    slot whose segment passes through a disc's centre are differentiated)."""
    sq = jnp.dot(v, v)
    ok = sq > 0
    safe = jnp.where(ok, v, jnp.ones_like(v))
    return jnp.where(ok, safe / jnp.sqrt(jnp.dot(safe, safe)), jnp.zeros_like(v))


# Width of the smoothed |cos| in :func:`facing` (a segment within about 3 degrees of the
# obstacle's normal direction counts nearly nothing; a parallel one counts exactly 1).
_FACING_EPS = 0.05


def facing(e, normal):
    """Share of segment ``e = pb - pa`` ``[..., 2]`` that faces an obstacle whose unit normal
    at the closest point is ``normal`` ``[..., 2]`` (broadcasting): ``|cos|`` of the angle
    between ``e`` and the obstacle's tangent, smoothed near 0 (``x^2 sqrt(1 + eps^2) /
    sqrt(x^2 + eps^2)``) so the weight stays twice differentiable when a side edge turns
    through the normal direction. In [0, 1]: 1 for a segment along the obstacle's surface, 0
    for one along its normal, never above ``|cos|``."""
    sq = jnp.sum(e * e, axis=-1)
    x = (e[..., 0] * normal[..., 1] - e[..., 1] * normal[..., 0]) / jnp.sqrt(
        jnp.where(sq > 0, sq, 1.0))
    eps = _FACING_EPS
    return x * x * math.sqrt(1.0 + eps * eps) / jnp.sqrt(x * x + eps * eps)


def _smoothstep(t):
    return t * t * (3.0 - 2.0 * t)


def _check_mu(name, mu):
    if not (math.isfinite(mu) and mu >= 0):
        raise ValueError(f"{name}: mu must be finite and >= 0, got {mu!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Wall:
    """Rigid half-plane ``{x : normal . x <= offset}``; the body stays where ``normal . x >
    offset``. Pairs: the segment's two end points, each weighing half the segment's length
    projected on the wall (:func:`facing`): the trapezoid rule for the barrier along the
    boundary, in which a side edge standing on the wall adds nothing to its corner node.

    Attributes:
      normal: unit vector ``(nx, ny)`` into the admissible side.
      offset: ``normal . x`` on the wall (mm).
      mu: friction coefficient (default 0: a frictionless symmetry plane).
      is_object: whether forces on it are reported as the object's.
    """

    normal: tuple = (0.0, 1.0)
    offset: float = 0.0
    mu: float = 0.0
    is_object: bool = False
    n_pairs = 2

    def __post_init__(self):
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (2,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            raise ValueError(f"Wall: normal must be a finite non-zero 2-vector, got {self.normal}")
        if not math.isfinite(self.offset):
            raise ValueError(f"Wall: offset must be finite, got {self.offset!r}")
        _check_mu("Wall", self.mu)
        object.__setattr__(self, "normal", tuple(float(c) for c in n / np.linalg.norm(n)))

    def distances(self, pa, pb):
        n = jnp.asarray(self.normal, pa.dtype)
        return jnp.stack([jnp.dot(n, pa), jnp.dot(n, pb)]) - self.offset

    def sq_distances(self, pa, pb):
        d = self.distances(pa, pb)
        return jnp.where(d > 0, d * d, 0.0)

    def weights(self, pa, pb, length, dhat):
        share = 0.5 * length * facing(pb - pa, jnp.asarray(self.normal, pa.dtype))
        return jnp.stack([share, share])

    def frames(self, pa, pb):
        n = jnp.asarray(self.normal, pa.dtype)
        return jnp.array([0.0, 1.0], pa.dtype), jnp.stack([n, n])

    def motion_bound(self, da, db):
        n = jnp.asarray(self.normal, da.dtype)
        return jnp.stack([jnp.abs(jnp.dot(n, da)), jnp.abs(jnp.dot(n, db))])

    def inside(self, p):
        return jnp.dot(jnp.asarray(self.normal, p.dtype), p) <= self.offset

    probes = np.zeros((0, 2))

    @property
    def anchor(self):
        return (self.offset * self.normal[0], self.offset * self.normal[1])

    def crosses(self, pa, pb):
        return self.inside(pa) | self.inside(pb)


@dataclasses.dataclass(frozen=True, eq=False)
class Disc:
    """Rigid disc (analytic distance). Three pairs per segment: the disc against the whole
    segment, ``d = |c - closest point of [pa, pb]| - radius`` (so a small disc cannot slip
    between two boundary nodes), then against each end point. The segment's length ``L``
    projected on the disc's tangent (:func:`facing`) is shared: ``g L`` at the closest point
    and ``(1 - g) L / 2`` at each end (the trapezoid rule, which reads the barrier where the
    nodes are), with ``g`` a smoothstep of how much closer than its nearer end the segment's
    inside comes to the disc, from 0 (no closer: a face beside or along a large disc, a
    corner) to 1 at ``dhat`` closer (a small disc between two nodes). The weights are
    continuous with a continuous derivative as the closest point moves.

    Attributes:
      centre: ``(x, y)`` (mm). radius: (mm, > 0). mu: friction coefficient.
      is_object: whether forces on it are reported as the object's (default True).
    """

    centre: tuple
    radius: float
    mu: float = 0.0
    is_object: bool = True
    n_pairs = 3

    def __post_init__(self):
        c = np.asarray(self.centre, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"Disc: centre must be a finite 2-vector, got {self.centre}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"Disc: radius must be finite and > 0, got {self.radius!r}")
        _check_mu("Disc", self.mu)
        object.__setattr__(self, "centre", (float(c[0]), float(c[1])))

    def distances(self, pa, pb):
        c = jnp.asarray(self.centre, pa.dtype)
        sq = jnp.stack([point_segment_sq_distance(c, pa, pb), jnp.sum((pa - c) ** 2),
                        jnp.sum((pb - c) ** 2)])
        # Floored so that a centre on an (unused) segment cannot give a NaN gradient.
        return jnp.sqrt(jnp.maximum(sq, jnp.finfo(pa.dtype).tiny)) - self.radius

    def sq_distances(self, pa, pb):
        d = self.distances(pa, pb)
        return jnp.where(d > 0, d * d, 0.0)

    def weights(self, pa, pb, length, dhat):
        d = self.distances(pa, pb)
        # the nearer end's distance, smoothed over 0.02 dhat (never below the exact minimum)
        eps = 0.02 * dhat
        nearer = 0.5 * (d[1] + d[2] - jnp.sqrt((d[1] - d[2]) ** 2 + eps * eps) + eps)
        g = _smoothstep(jnp.clip((nearer - d[0]) / dhat, 0.0, 1.0))
        c = jnp.asarray(self.centre, pa.dtype)
        t = segment_parameter(c, pa, pb)
        share = length * facing(pb - pa, _unit(pa + t * (pb - pa) - c))
        return share * jnp.stack([g, 0.5 * (1.0 - g), 0.5 * (1.0 - g)])

    def frames(self, pa, pb):
        c = jnp.asarray(self.centre, pa.dtype)
        t = segment_parameter(c, pa, pb)
        beta = jnp.stack([t, jnp.zeros_like(t), jnp.ones_like(t)])
        return beta, jnp.stack([_unit(pa + t * (pb - pa) - c), _unit(pa - c), _unit(pb - c)])

    def motion_bound(self, da, db):
        la, lb = jnp.linalg.norm(da), jnp.linalg.norm(db)
        return jnp.stack([jnp.maximum(la, lb), la, lb])

    def inside(self, p):
        c = jnp.asarray(self.centre, p.dtype)
        return jnp.sum((p - c) ** 2) <= self.radius ** 2

    @property
    def probes(self):
        return np.asarray([self.centre])

    @property
    def anchor(self):
        return self.centre

    def crosses(self, pa, pb):
        return self.distances(pa, pb)[0] <= 0


@dataclasses.dataclass(frozen=True, eq=False)
class Polygon:
    """Rigid simple polygon (concave allowed), vertices counter-clockwise or clockwise.

    The barrier is the mean of two quadratures of the same contact (Convergent IPC, Li et al.
    2023, as ipc-toolkit's area-weighted potential with its improved max approximator): the
    body's nodes against the polygon and the polygon's vertices against the body, each point
    weighted by the boundary length it stands for projected on the contact's tangent
    (:func:`facing`). A point's barrier against the polygon is the sum over the edges minus the
    sum over the vertices, so a point whose closest point is a vertex (both edges clamp to it)
    counts it once. Pairs per body segment, ``n`` each: the segment's end ``pa`` against every
    edge, ``pb`` against every edge (weight ``L / 4`` projected), ``pa`` against every vertex,
    ``pb`` against every vertex (the subtracted duplicates of both quadratures: ``-L / 4`` and
    ``-A / 4`` projected, ``A`` the vertex's half-edges), then every vertex against the
    segment (``A / 2`` projected). Distances are unsigned point-segment distances with the
    clamped parameter. A body node where more than two boundary segments meet (a pinch of the
    staircase boundary) is counted once per pair of them.

    Attributes:
      vertices: ``[n_vertices, 2]`` (mm), the closed outline without repeating the first vertex.
      mu: friction coefficient. is_object: whether forces on it are reported (default True).
    """

    vertices: np.ndarray
    mu: float = 0.0
    is_object: bool = True

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"Polygon: vertices must be finite [n >= 3, 2], got {v.shape}")
        e = np.roll(v, -1, axis=0) - v
        if np.any(np.linalg.norm(e, axis=1) == 0):
            raise ValueError("Polygon: repeated consecutive vertices")
        _check_mu("Polygon", self.mu)
        object.__setattr__(self, "vertices", v)

    @property
    def n_pairs(self) -> int:
        return 5 * len(self.vertices)

    def _edges(self, dtype):
        v = jnp.asarray(self.vertices, dtype)
        return v, jnp.roll(v, -1, axis=0)

    def sq_distances(self, pa, pb):
        a, b = self._edges(pa.dtype)
        return jnp.concatenate([_vmap_ps(pa, a, b), _vmap_ps(pb, a, b),
                                jnp.sum((pa - a) ** 2, -1), jnp.sum((pb - a) ** 2, -1),
                                _vmap_ps_rev(a, pa, pb)])

    def distances(self, pa, pb):
        return jnp.sqrt(self.sq_distances(pa, pb))

    def weights(self, pa, pb, length, dhat):
        a, b = self._edges(pa.dtype)
        _, normal = self.frames(pa, pb)
        n = len(self.vertices)
        e = pb - pa
        body = jax.vmap(facing, (None, 0))(e, normal[:4 * n]) * (0.25 * length)  # [4n]
        edge = b - a  # edge j runs from vertex j; vertex j's half-edges are j - 1 and j

        def vertex_share(normals):  # [n] half-edges of each vertex projected, / 2
            ahead = jax.vmap(facing)(edge, normals) * jnp.linalg.norm(edge, axis=1)
            behind = jax.vmap(facing)(jnp.roll(edge, 1, axis=0), normals) * jnp.roll(
                jnp.linalg.norm(edge, axis=1), 1)
            return 0.25 * (ahead + behind)

        dup_a = -body[2 * n:3 * n] - 0.5 * vertex_share(normal[2 * n:3 * n])
        dup_b = -body[3 * n:4 * n] - 0.5 * vertex_share(normal[3 * n:4 * n])
        return jnp.concatenate([body[:2 * n], dup_a, dup_b, vertex_share(normal[4 * n:])])

    def frames(self, pa, pb):
        a, b = self._edges(pa.dtype)
        n = len(self.vertices)

        def end_normals(p):
            t = _vmap_param(p, a, b)
            q = a + t[:, None] * (b - a)
            return _vmap_unit(p[None, :] - q)

        t_v = _vmap_param_rev(a, pa, pb)
        g_v = pa[None, :] + t_v[:, None] * (pb - pa)[None, :]
        zeros, ones = jnp.zeros(n, pa.dtype), jnp.ones(n, pa.dtype)
        beta = jnp.concatenate([zeros, ones, zeros, ones, t_v])
        normal = jnp.concatenate([end_normals(pa), end_normals(pb), _vmap_unit(pa[None] - a),
                                  _vmap_unit(pb[None] - a), _vmap_unit(g_v - a)])
        return beta, normal

    def motion_bound(self, da, db):
        n = len(self.vertices)
        la, lb = jnp.linalg.norm(da), jnp.linalg.norm(db)
        return jnp.concatenate([jnp.full(n, la), jnp.full(n, lb), jnp.full(n, la),
                                jnp.full(n, lb), jnp.full(n, jnp.maximum(la, lb))])

    @property
    def probes(self):
        return self.vertices

    @property
    def anchor(self):
        return tuple(float(c) for c in self.vertices.mean(axis=0))

    def crosses(self, pa, pb):
        """Whether segment ``[pa, pb]`` touches or crosses any polygon edge (a proper crossing,
        or an end point of one segment lying on the other; collinear segments only where
        they overlap)."""
        a, b = self._edges(pa.dtype)

        def orient(p, q, r):
            return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (
                q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

        def within(p, q, r):  # r, collinear with [p, q], lies in its bounding box
            return ((jnp.minimum(p[..., 0], q[..., 0]) <= r[..., 0])
                    & (r[..., 0] <= jnp.maximum(p[..., 0], q[..., 0]))
                    & (jnp.minimum(p[..., 1], q[..., 1]) <= r[..., 1])
                    & (r[..., 1] <= jnp.maximum(p[..., 1], q[..., 1])))

        o1, o2 = orient(pa, pb, a), orient(pa, pb, b)
        o3, o4 = orient(a, b, pa), orient(a, b, pb)
        proper = (o1 * o2 < 0) & (o3 * o4 < 0)
        touch = (((o1 == 0) & within(pa, pb, a)) | ((o2 == 0) & within(pa, pb, b))
                 | ((o3 == 0) & within(a, b, pa)) | ((o4 == 0) & within(a, b, pb)))
        return jnp.any(proper | touch)

    def inside(self, p):
        """Even-odd rule (a point on the outline counts as inside)."""
        a, b = self._edges(p.dtype)
        crosses = ((a[:, 1] > p[1]) != (b[:, 1] > p[1])) & (
            p[0] < a[:, 0] + (p[1] - a[:, 1]) * (b[:, 0] - a[:, 0])
            / jnp.where(b[:, 1] != a[:, 1], b[:, 1] - a[:, 1], 1.0))
        on_outline = jnp.min(_vmap_ps(p, a, b)) == 0
        return (jnp.sum(crosses) % 2 == 1) | on_outline


def _vmap_ps(p, a, b):
    """Squared distances from point ``p`` to segments ``[a_i, b_i]`` ``[n]``."""
    return jax.vmap(point_segment_sq_distance, (None, 0, 0))(p, a, b)


def _vmap_ps_rev(v, pa, pb):
    """Squared distances from points ``v_i`` to one segment ``[pa, pb]`` ``[n]``."""
    return jax.vmap(point_segment_sq_distance, (0, None, None))(v, pa, pb)


def _vmap_param(p, a, b):
    return jax.vmap(segment_parameter, (None, 0, 0))(p, a, b)


def _vmap_param_rev(v, pa, pb):
    return jax.vmap(segment_parameter, (0, None, None))(v, pa, pb)


def _vmap_unit(v):
    return jax.vmap(_unit)(v)

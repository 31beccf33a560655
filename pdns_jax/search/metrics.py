"""Quality and diversity figures of a population (objectives minimised).

``hypervolume`` is exact (moocore, with pymoo's indicator as fallback) and runs on the host,
outside ``jit``; the others are jittable JAX functions.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from pdns_jax.search.competition import _dominated_by, _prepare


def nondominated_mask(objectives: jax.Array, constraints: jax.Array | None = None) -> jax.Array:
    """``[N]`` bool: finite, feasible rows that no other row dominates (dense ``[N, N]``)."""
    f, _, v, ok = _prepare(objectives, jnp.zeros((objectives.shape[0], 1)), constraints)
    dominated = _dominated_by(f, v, ok, f, v, ok).any(-1)
    return ok & (v == 0) & ~dominated


def hypervolume(objectives, reference, constraints=None) -> float:
    """Exact hypervolume dominated by the feasible, finite rows of ``objectives [N, m]``.

    Rows that do not strictly dominate ``reference [m]`` add nothing and are dropped first.
    Host function (NumPy in, float out); uses moocore, or pymoo's indicator if moocore is absent.
    """
    f = np.asarray(objectives, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    if f.ndim != 2 or ref.shape != (f.shape[1],):
        raise ValueError(
            f"objectives [N, m] and reference [m] expected, got {f.shape}, {ref.shape}"
        )
    keep = np.isfinite(f).all(1) & (f < ref).all(1)
    if constraints is not None:
        keep &= np.asarray(constraints) <= 0
    f = f[keep]
    if len(f) == 0:
        return 0.0
    try:
        import moocore

        return float(moocore.hypervolume(f, ref=ref))
    except ImportError:  # pragma: no cover - moocore is a declared dependency of the benchmarks
        from pymoo.indicators.hv import HV

        return float(HV(ref_point=ref)(f))


@dataclasses.dataclass(frozen=True, eq=False)
class HypervolumeReference:
    """A task's fixed hypervolume reference, so that curves compare across runs and resumes.

    Objectives are first normalised per column, ``f / unit`` or ``log10(f / unit)`` where
    ``log`` (for objectives spanning decades, like compliance), and the hypervolume is taken
    in those units against ``point``. All three are ``[m]`` and stored in the results
    (``hv_reference``, ``hv_unit``, ``hv_log``).
    """

    point: np.ndarray
    unit: np.ndarray
    log: np.ndarray

    def normalise(self, objectives) -> np.ndarray:
        f = np.asarray(objectives, dtype=np.float64) / self.unit
        logged = np.log10(np.maximum(f, np.finfo(np.float64).tiny))
        return np.where(self.log, logged, f)

    def __call__(self, objectives, constraints=None) -> float:
        """Hypervolume of the feasible rows of ``objectives [N, m]``."""
        return hypervolume(self.normalise(objectives), self.point, constraints)

    def attrs(self) -> dict:
        return {"hv_reference": self.point, "hv_unit": self.unit, "hv_log": self.log}

    @classmethod
    def from_attrs(cls, attrs: dict) -> HypervolumeReference:
        point = np.asarray(attrs["hv_reference"], np.float64)
        unit = np.asarray(attrs.get("hv_unit", np.ones_like(point)), np.float64)
        log = np.asarray(attrs.get("hv_log", np.zeros(point.shape, bool)), bool)
        return cls(point, unit, log)


@jax.jit
def igd(objectives: jax.Array, reference_front: jax.Array) -> jax.Array:
    """Inverted generational distance: mean over ``reference_front [R, m]`` of the Euclidean
    distance to the nearest finite row of ``objectives [N, m]`` (``+inf`` when none is finite)."""
    f = jnp.asarray(objectives)
    ok = jnp.isfinite(f).all(-1)
    f = jnp.where(ok[:, None], f, 0)
    dist = jnp.sqrt(jnp.square(reference_front[:, None, :] - f[None]).sum(-1))
    return jnp.where(ok[None], dist, jnp.inf).min(-1).mean()


@jax.jit
def mean_pairwise_distance(descriptors: jax.Array) -> jax.Array:
    """Mean Euclidean distance over all pairs ``i != j`` of ``descriptors [N, d]`` (N >= 2)."""
    d = jnp.asarray(descriptors)
    n = d.shape[0]
    dist = jnp.sqrt(jnp.square(d[:, None, :] - d[None]).sum(-1))
    return dist.sum() / (n * (n - 1))


@functools.partial(jax.jit, static_argnames="bins")
def occupied_cells(descriptors: jax.Array, lower: jax.Array, upper: jax.Array, *, bins: int):
    """Number of distinct cells of a ``bins``-per-axis grid over ``[lower, upper]`` holding an
    individual (descriptor-space coverage; values outside are clipped to the border cells).

    Coverage as a fraction is ``occupied_cells / min(N, bins**d)``.
    """
    d = jnp.asarray(descriptors)
    t = (d - lower) / (upper - lower)
    cell = jnp.clip(jnp.floor(t * bins), 0, bins - 1).astype(jnp.int32)
    cell = jnp.where(jnp.isfinite(t), cell, 0)
    order = jnp.lexsort(cell.T[::-1])
    s = cell[order]
    new = jnp.concatenate([jnp.ones(1, bool), (s[1:] != s[:-1]).any(-1)])
    return new.sum()

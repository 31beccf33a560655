"""Density and sensitivity filters on the element grid (Bruns & Tortorelli 2001; Sigmund 1997)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["filter_matrix"]


def filter_matrix(nelx: int, nely: int, rmin: float) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cone filter of the 88-line code: ``H_ij = max(0, rmin - dist(i, j))`` over element centres
    (unit elements), truncated at the domain boundary.

    Element order is the mesh's (``e = iy * nelx + ix``). Returns ``(H, Hs)`` with ``H`` a CSR
    ``[n_el, n_el]`` symmetric matrix and ``Hs = H.sum(1)`` ``[n_el]``; the density filter is
    ``x_phys = H x / Hs``.
    """
    if not (np.isfinite(rmin) and rmin > 0):
        raise ValueError(f"filter_matrix: rmin must be finite and > 0, got {rmin!r}")
    r = int(np.ceil(rmin)) - 1
    iy, ix = np.divmod(np.arange(nelx * nely), nelx)
    rows, cols, vals = [], [], []
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            w = rmin - np.hypot(dx, dy)
            if w <= 0:
                continue
            jx, jy = ix + dx, iy + dy
            ok = (jx >= 0) & (jx < nelx) & (jy >= 0) & (jy < nely)
            rows.append(np.nonzero(ok)[0])
            cols.append(jy[ok] * nelx + jx[ok])
            vals.append(np.full(ok.sum(), w))
    h = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(nelx * nely,) * 2,
    )
    return h, np.asarray(h.sum(axis=1)).ravel()

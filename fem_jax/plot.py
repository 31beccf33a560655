"""Plots of density fields and deformed meshes (matplotlib; imported lazily by callers)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_density", "plot_deformed"]


def _axes(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots()
    return ax


def plot_density(mesh, rho, ax=None, title: str | None = None, cmap: str = "gray_r"):
    """Element densities ``rho [nely, nelx]`` on ``mesh`` (black = solid, row 0 at the bottom).

    Returns the matplotlib ``Axes``.
    """
    rho = np.asarray(rho, float)
    if rho.shape != mesh.shape:
        raise ValueError(f"plot_density: rho must be {mesh.shape}, got {rho.shape}")
    ax = _axes(ax)
    extent = (mesh.x0, mesh.x0 + mesh.width, mesh.y0, mesh.y0 + mesh.height)
    ax.imshow(rho, origin="lower", extent=extent, cmap=cmap, vmin=0.0, vmax=1.0,
              interpolation="nearest")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if title:
        ax.set_title(title)
    return ax


def plot_deformed(mesh, u, rho=None, scale: float | None = None, ax=None,
                  title: str | None = None, threshold: float = 0.5):
    """Deformed mesh: elements with ``rho > threshold`` (all if ``rho`` is None) drawn at
    ``x + scale * u``, shaded by density, over the undeformed outline.

    Args:
      mesh: the mesh. u: float ``[n_dofs]`` displacements (mm). rho: ``[nely, nelx]`` or None.
      scale: displacement magnification (default: largest displacement = 10 % of the domain).

    Returns the matplotlib ``Axes``.
    """
    from matplotlib.collections import PolyCollection

    u = np.asarray(u, float).reshape(-1, 2)
    if u.shape[0] != mesh.n_nodes:
        raise ValueError(f"plot_deformed: u must be [{mesh.n_dofs}], got {u.size}")
    if scale is None:
        umax = np.abs(u).max()
        scale = 0.1 * max(mesh.width, mesh.height) / umax if umax > 0 else 1.0
    dens = np.ones(mesh.n_elements) if rho is None else np.asarray(rho, float).reshape(-1)
    keep = dens > threshold if rho is not None else np.ones(mesh.n_elements, bool)
    ax = _axes(ax)
    xy = mesh.coords + scale * u
    polys = xy[mesh.elements[keep]]
    shade = np.clip(dens[keep], 0, 1)
    ax.add_collection(PolyCollection(polys, array=shade, cmap="viridis", clim=(0, 1),
                                     edgecolors="k", linewidths=0.1))
    x0, y0, w, h = mesh.x0, mesh.y0, mesh.width, mesh.height
    ax.plot([x0, x0 + w, x0 + w, x0, x0], [y0, y0, y0 + h, y0 + h, y0], "k--", lw=0.8)
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_title(title or f"deformed (x{scale:.3g})")
    return ax

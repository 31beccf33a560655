"""Matplotlib helpers shared by the plotting modules (host-side, any backend)."""

from __future__ import annotations

import numpy as np
import shapely

__all__ = ["draw_polygon", "draw_region"]


def draw_region(ax, region):
    """The outline of the admissible ``region`` (a Shapely geometry or None), in grey."""
    if region is None:
        return
    for ring in shapely.get_rings(region):
        xy = np.asarray(ring.coords)
        ax.plot(xy[:, 0], xy[:, 1], color="0.6", lw=0.8)


def draw_polygon(ax, shape, color):
    """``shape`` (a Shapely polygon or multipolygon) filled in ``color``, its holes white."""
    polygons = getattr(shape, "geoms", [shape])
    for poly in polygons:
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        ext = np.asarray(poly.exterior.coords)
        ax.fill(ext[:, 0], ext[:, 1], color=color, lw=0)
        for hole in poly.interiors:
            xy = np.asarray(hole.coords)
            ax.fill(xy[:, 0], xy[:, 1], color="white", lw=0)

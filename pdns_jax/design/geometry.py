"""Topology phenotype as exact geometry (Shapely): the union of the beams, clipped.

Host-side (NumPy/Shapely, not jittable): for export, plotting and as the reference that the
rasterised densities are checked against.
"""

from __future__ import annotations

import numpy as np
import shapely

from pdns_jax.design.graph import Graph

_QUAD_SEGS = 16  # segments per quarter circle of the round caps


def rectangle_minus_discs(bounds, discs=(), clearance: float = 0.0):
    """Admissible region: the rectangle ``(xmin, xmax, ymin, ymax)`` minus keep-out discs.

    ``discs``: ``[(cx, cy, radius), ...]`` (mm), each grown by ``clearance`` (mm).
    Raises ``ValueError`` when nothing is left.
    """
    xmin, xmax, ymin, ymax = bounds
    region = shapely.box(xmin, ymin, xmax, ymax)
    for cx, cy, radius in discs:
        if radius < 0:
            raise ValueError(f"disc radius must be >= 0, got {radius}")
        region = region.difference(shapely.Point(cx, cy).buffer(radius + clearance, _QUAD_SEGS))
    if region.is_empty or region.area <= 0:
        raise ValueError(f"the admissible region is empty: bounds {bounds}, discs {list(discs)}")
    return region


def beams(graph: Graph) -> list:
    """One Shapely capsule per edge of a decoded graph (round caps, thickness in mm)."""
    adj = np.asarray(graph.adjacency)
    pos = np.asarray(graph.positions, dtype=float)
    th = np.asarray(graph.thickness, dtype=float)
    i, j = np.nonzero(np.triu(adj, k=1))
    lines = shapely.linestrings(np.stack([pos[i], pos[j]], axis=1)) if i.size else []
    return [
        shapely.buffer(line, 0.5 * t, quad_segs=_QUAD_SEGS)
        for line, t in zip(lines, th[i, j], strict=True)
    ]


def topology(graph: Graph, region=None):
    """Union of the beams of ``graph`` clipped to ``region`` (a Shapely geometry or None)."""
    shape = shapely.union_all(beams(graph))
    if region is not None:
        shape = shape.intersection(region)
    return shape


def write_svg(shape, path, *, fill: str = "#4a6fa5", region=None) -> None:
    """Write ``shape`` (and the outline of ``region``) as a standalone SVG file (units mm)."""
    frame = region if region is not None else shape
    if frame.is_empty:
        raise ValueError("cannot write an SVG of an empty geometry without a region")
    xmin, ymin, xmax, ymax = frame.bounds
    width, height = xmax - xmin, ymax - ymin
    # SVG's y axis points down: mirror about the frame's mid-height.
    flip = f"matrix(1 0 0 -1 0 {ymin + ymax})"
    parts = []
    if region is not None:
        parts.append(region.svg(scale_factor=0.1, fill_color="#f2f2f2"))
    if not shape.is_empty:
        parts.append(shape.svg(scale_factor=0.1, fill_color=fill))
    svg = (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}mm" height="{height}mm" '
        f'viewBox="{xmin} {ymin} {width} {height}"><g transform="{flip}">'
        + "".join(parts)
        + "</g></svg>\n"
    )
    with open(path, "w", encoding="utf-8") as f:
        f.write(svg)

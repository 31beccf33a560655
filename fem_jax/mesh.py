"""Fixed structured background mesh of bilinear quadrilaterals (Q4).

Layout (used by every layer of the simulator and by the phenotype rasteriser):

* The mesh covers the rectangle ``[x0, x0 + width] x [y0, y0 + height]`` (mm) with
  ``nelx`` columns and ``nely`` rows of equal elements of size ``hx = width / nelx``,
  ``hy = height / nely``.
* Element densities are arrays ``[nely, nelx]``; row ``iy = 0`` is the **bottom** row
  (smallest y), column ``ix = 0`` the left column. Element id ``e = iy * nelx + ix``, so
  ``densities.reshape(-1)`` is indexed by element id.
* Nodes ``[(nely + 1) * (nelx + 1)]``, node id ``n = iy * (nelx + 1) + ix`` (row-major from the
  bottom-left corner). Node coordinates ``coords[n] = (x0 + ix * hx, y0 + iy * hy)``.
* Degrees of freedom: ``2 n`` is the x-displacement of node ``n``, ``2 n + 1`` its y-displacement.
* Element connectivity is counter-clockwise: bottom-left, bottom-right, top-right, top-left.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

_EDGES = ("left", "right", "bottom", "top")


@dataclasses.dataclass(frozen=True)
class StructuredMesh:
    """A structured Q4 mesh over a rectangle. Static (hashable): close over it in ``jit``.

    Attributes:
      nelx, nely: number of element columns and rows (>= 1).
      width, height: size of the rectangle (mm, > 0).
      x0, y0: coordinates of its bottom-left corner (mm).
    """

    nelx: int
    nely: int
    width: float = 1.0
    height: float = 1.0
    x0: float = 0.0
    y0: float = 0.0

    def __post_init__(self):
        for name in ("nelx", "nely"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"StructuredMesh: {name} must be an integer >= 1, got {value!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"StructuredMesh: {name} must be finite and > 0, got {value!r}")
        for name in ("x0", "y0"):
            if not np.isfinite(getattr(self, name)):
                value = getattr(self, name)
                raise ValueError(f"StructuredMesh: {name} must be finite, got {value!r}")

    @classmethod
    def unit_elements(cls, nelx: int, nely: int) -> StructuredMesh:
        """Mesh of unit square elements with its bottom-left corner at the origin (top88 style)."""
        return cls(nelx, nely, float(nelx), float(nely))

    @property
    def hx(self) -> float:
        return self.width / self.nelx

    @property
    def hy(self) -> float:
        return self.height / self.nely

    @property
    def n_elements(self) -> int:
        return self.nelx * self.nely

    @property
    def n_nodes(self) -> int:
        return (self.nelx + 1) * (self.nely + 1)

    @property
    def n_dofs(self) -> int:
        return 2 * self.n_nodes

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of a density field: ``(nely, nelx)``."""
        return (self.nely, self.nelx)

    @cached_property
    def coords(self) -> np.ndarray:
        """Node coordinates, float64 ``[n_nodes, 2]`` (mm)."""
        ix, iy = np.meshgrid(np.arange(self.nelx + 1), np.arange(self.nely + 1))
        return np.stack(
            [self.x0 + ix.reshape(-1) * self.hx, self.y0 + iy.reshape(-1) * self.hy], axis=1
        )

    @cached_property
    def elements(self) -> np.ndarray:
        """Element connectivity, int32 ``[n_elements, 4]``, counter-clockwise from bottom-left."""
        ix, iy = np.meshgrid(np.arange(self.nelx), np.arange(self.nely))
        bl = (iy * (self.nelx + 1) + ix).reshape(-1)
        return np.stack([bl, bl + 1, bl + self.nelx + 2, bl + self.nelx + 1], axis=1).astype(
            np.int32
        )

    @cached_property
    def element_dofs(self) -> np.ndarray:
        """DOFs of each element, int32 ``[n_elements, 8]``: ``(ux, uy)`` of each node in turn."""
        e = self.elements
        return np.stack([2 * e, 2 * e + 1], axis=2).reshape(self.n_elements, 8).astype(np.int32)

    @cached_property
    def centroids(self) -> np.ndarray:
        """Element centres, float64 ``[nely, nelx, 2]`` (mm)."""
        xc = self.x0 + (np.arange(self.nelx) + 0.5) * self.hx
        yc = self.y0 + (np.arange(self.nely) + 0.5) * self.hy
        gx, gy = np.meshgrid(xc, yc)
        return np.stack([gx, gy], axis=-1)

    # --- node sets -------------------------------------------------------------------------

    def node_id(self, ix: int, iy: int) -> int:
        """Node id of grid position ``(ix, iy)``."""
        if not (0 <= ix <= self.nelx and 0 <= iy <= self.nely):
            raise ValueError(f"node ({ix}, {iy}) outside the {self.nelx}x{self.nely} grid")
        return iy * (self.nelx + 1) + ix

    def nearest_node(self, point) -> int:
        """Id of the node closest to ``point = (x, y)`` (mm)."""
        d = np.linalg.norm(self.coords - np.asarray(point, dtype=float), axis=1)
        return int(np.argmin(d))

    def nodes_in_box(self, xmin, xmax, ymin, ymax) -> np.ndarray:
        """Ids of nodes with ``xmin <= x <= xmax`` and ``ymin <= y <= ymax`` (a small tolerance
        of 1e-9 element sizes is added so that boxes on grid lines catch their nodes)."""
        tol = 1e-9 * max(self.hx, self.hy)
        x, y = self.coords[:, 0], self.coords[:, 1]
        sel = (x >= xmin - tol) & (x <= xmax + tol) & (y >= ymin - tol) & (y <= ymax + tol)
        ids = np.nonzero(sel)[0]
        if ids.size == 0:
            raise ValueError(f"no mesh node in box x=[{xmin}, {xmax}], y=[{ymin}, {ymax}]")
        return ids

    def nodes_near(self, point, radius: float) -> np.ndarray:
        """Ids of nodes within ``radius`` (mm) of ``point``; at least the nearest node (a pad)."""
        d = np.linalg.norm(self.coords - np.asarray(point, dtype=float), axis=1)
        ids = np.nonzero(d <= radius + 1e-9 * max(self.hx, self.hy))[0]
        return ids if ids.size else np.array([int(np.argmin(d))])

    def edge_nodes(self, edge: str) -> np.ndarray:
        """Ids of the nodes on one edge: ``left``, ``right``, ``bottom`` or ``top``."""
        if edge not in _EDGES:
            raise ValueError(f"edge must be one of {_EDGES}, got {edge!r}")
        x1, y1 = self.x0 + self.width, self.y0 + self.height
        box = {
            "left": (self.x0, self.x0, self.y0, y1),
            "right": (x1, x1, self.y0, y1),
            "bottom": (self.x0, x1, self.y0, self.y0),
            "top": (self.x0, x1, y1, y1),
        }[edge]
        return self.nodes_in_box(*box)

    @staticmethod
    def dofs(nodes, component: str = "xy") -> np.ndarray:
        """DOF ids of ``nodes`` for ``component`` in ``{"x", "y", "xy"}``."""
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        if component == "x":
            return 2 * nodes
        if component == "y":
            return 2 * nodes + 1
        if component == "xy":
            return np.stack([2 * nodes, 2 * nodes + 1], axis=1).reshape(-1)
        raise ValueError(f"component must be 'x', 'y' or 'xy', got {component!r}")

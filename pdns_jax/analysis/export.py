"""A front design as a printable part: ``python -m pdns_jax.export RUN_DIR --design I --out DIR``.

Host code. The design's exact topology (the Shapely union of its beams clipped to the admissible
region, :func:`pdns_jax.design.geometry.topology`) is reduced to the one piece that holds the
boundary nodes (F and S in the grasp scenes; islands apart from it would fall off a print and are
reported, not exported) and written to ``DIR`` as:

- ``design_I.svg`` and ``design_I.dxf``: outlines in mm (DXF: closed LWPOLYLINEs, layer
  ``OUTLINE`` for outer boundaries, ``HOLES`` for holes; ezdxf);
- ``design_I.stl``: the part extruded to the scene's out-of-plane thickness (grasp:
  ``grasp.thickness``, 20 mm by default; structural tasks: the problem's, in element units),
  built by manifold3d, which only makes watertight 2-manifolds, and written by trimesh;
- ``design_I.json``: genotype, graph (alive node positions, beams with thickness), objectives
  with their names, constraint, statuses, areas and volume.

The grasp scenes define no mounting tab, so none is added: F and S are where a printed finger is
held and driven. A design with no material, or whose boundary nodes lie in different pieces, is
an :class:`ExportError` naming the design.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.polygon import orient

from pdns_jax.design.geometry import topology, write_svg
from pdns_jax.design.graph import decode_graph
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.cli import ArgumentParser
from pdns_jax.runtime.results import load
from pdns_jax.tasks import make_task


class ExportError(ValueError):
    """A design that cannot be exported (no front, bad index, empty or disconnected)."""


def part_outline(shape, anchors: np.ndarray, reach: float):
    """The piece of ``shape`` (Polygon or MultiPolygon, mm) that holds every anchor point
    ``[k, 2]`` (within ``reach`` mm), and the area of the other pieces (mm^2)."""
    pieces = list(getattr(shape, "geoms", [shape])) if not shape.is_empty else []
    for piece in pieces:
        if all(piece.distance(shapely.Point(p)) <= reach for p in anchors):
            return orient(piece, 1.0), float(shape.area - piece.area)
    holding = [[i for i, piece in enumerate(pieces)
                if piece.distance(shapely.Point(p)) <= reach] for p in anchors]
    raise ExportError(f"the boundary nodes are not joined by one piece of material "
                      f"({len(pieces)} pieces; pieces at each boundary node: {holding})")


def _rings(polygon) -> list[np.ndarray]:
    """Exterior (counter-clockwise) then holes (clockwise), open, ``[n, 2]`` each."""
    return [np.asarray(polygon.exterior.coords)[:-1]] + [
        np.asarray(r.coords)[:-1] for r in polygon.interiors]


def write_dxf(polygon, path) -> None:
    """Closed LWPOLYLINEs in mm: the outer boundary on layer OUTLINE, holes on HOLES."""
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010")
    doc.units = units.MM
    msp = doc.modelspace()
    for i, ring in enumerate(_rings(polygon)):
        msp.add_lwpolyline(ring.tolist(), close=True,
                           dxfattribs={"layer": "OUTLINE" if i == 0 else "HOLES"})
    doc.saveas(path)


def extrude(polygon, thickness: float):
    """The part as a trimesh ``Trimesh`` (mm): ``polygon`` extruded along z by ``thickness``."""
    import manifold3d
    import trimesh

    solid = manifold3d.Manifold.extrude(manifold3d.CrossSection(_rings(polygon)), thickness)
    if solid.status() != manifold3d.Error.NoError:
        raise ExportError(f"extrusion failed: {solid.status()}")
    mesh = solid.to_mesh()
    return trimesh.Trimesh(vertices=mesh.vert_properties[:, :3], faces=mesh.tri_verts,
                           process=False)


def export_design(run_dir, design: int, out, *, thickness: float | None = None) -> dict:
    """Export front design ``design`` of the run in ``run_dir`` into folder ``out``.

    Returns ``{"svg", "dxf", "stl", "json"}`` paths. Raises :class:`ExportError` for a run
    without a front, an index outside it, or a design that is empty or disconnected.
    """
    run_dir, out = Path(run_dir), Path(out)
    res = load(run_dir)
    front = res["front"]
    if front is None:
        raise ExportError(f"{run_dir}: the run has no final front yet (finish or resume it)")
    n_front = front["nodes"].shape[0]
    if not 0 <= design < n_front:
        raise ExportError(f"--design {design}: the front holds designs 0 .. {n_front - 1}")
    config = config_lib.from_results_attrs(res["attrs"])
    task = make_task(config)
    if thickness is None:
        thickness = (config.grasp.thickness if config.task.name == "grasp"
                     else task.problem.material.thickness)
    graph = decode_graph(front["nodes"][design], front["alive"][design], task.space)
    shape = topology(graph, task.region)
    if shape.is_empty:
        raise ExportError(f"design {design} has no material")
    anchors = np.asarray(task.space.to_physical(task.space.fixed_array()[:, :2]))
    reach = config.grasp.pad_radius if config.task.name == "grasp" else 1.0
    try:
        polygon, dropped = part_outline(shape, anchors, reach)
    except ExportError as err:
        raise ExportError(f"design {design}: {err}") from None

    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"design_{design}"
    paths = {k: stem.with_suffix(f".{k}") for k in ("svg", "dxf", "stl", "json")}
    write_svg(polygon, paths["svg"])
    write_dxf(polygon, paths["dxf"])
    mesh = extrude(polygon, float(thickness))
    mesh.export(paths["stl"])

    adj = np.asarray(graph.adjacency)
    pos = np.asarray(graph.positions)
    i, j = np.nonzero(np.triu(adj, k=1))
    names = [str(n) for n in front["mesh"].get("objective_names", [])]
    extras = front.get("extras", {})
    info = {
        "run": str(run_dir), "design": design, "task": config.task.name,
        "objective_names": names,
        "objectives": front["objectives"][design].tolist(),
        "constraint": float(front["constraints"][design]),
        "status": int(front["status"][design]),
        "scenario_status": (np.asarray(extras["status"][design]).tolist()
                            if "status" in extras else None),
        "genotype": {"nodes": front["nodes"][design].tolist(),
                     "alive": front["alive"][design].tolist()},
        "graph": {"positions_mm": pos.tolist(), "alive": front["alive"][design].tolist(),
                  "beams": [{"i": int(a), "j": int(b),
                             "thickness_mm": float(np.asarray(graph.thickness)[a, b])}
                            for a, b in zip(i, j, strict=True)]},
        "area_mm2": float(polygon.area), "dropped_islands_area_mm2": dropped,
        "thickness_mm": float(thickness), "volume_mm3": float(mesh.volume),
        "units": "mm (structural tasks: element units)",
    }
    paths["json"].write_text(json.dumps(info, indent=1), encoding="utf-8")
    return paths


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m pdns_jax.export",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", help="run folder holding results.h5")
    parser.add_argument("--design", type=int, required=True, help="index into the final front")
    parser.add_argument("--out", required=True, help="folder for the exported files")
    parser.add_argument("--thickness", type=float, help="extrusion (mm; default: the scene's)")
    args = parser.parse_args(argv)
    if args.thickness is not None and not args.thickness > 0:
        print(f"error: --thickness must be > 0, got {args.thickness}", file=sys.stderr)
        return 2
    try:
        paths = export_design(args.run_dir, args.design, args.out, thickness=args.thickness)
    except (ExportError, config_lib.ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return 0

"""Export of a front design: SVG, DXF and STL outlines that match the exact geometry, and a
round trip back onto the background mesh."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from pdns_jax.analysis.export import ExportError, export_design, main
from pdns_jax.design.geometry import topology
from pdns_jax.design.graph import decode_graph

ROOT = Path(__file__).parents[2]


def svg_shape(path):
    """The SVG's even-odd path read back from the file as a Shapely geometry (mm)."""
    d = re.search(r' d="([^"]+)"', Path(path).read_text()).group(1)
    shape = shapely.Polygon()
    for ring in d.split("M")[1:]:
        xy = [[float(v) for v in p.split(",")] for p in re.findall(r"-?[\d.e-]+,-?[\d.e-]+", ring)]
        shape = shape.symmetric_difference(shapely.Polygon(xy))
    return shape


def test_exported_outlines_and_solid_match_the_exact_geometry(grasp_run, tmp_path):
    import ezdxf
    import trimesh

    out, task, rec, _ = grasp_run
    paths = export_design(out, 0, tmp_path)
    graph = decode_graph(rec["nodes"][0], rec["alive"][0], task.space)
    exact = topology(graph, task.region)
    info = json.loads(paths["json"].read_text())
    area = info["area_mm2"]
    assert area == pytest.approx(exact.area - info["dropped_islands_area_mm2"], rel=1e-12)
    assert area > 100 and info["thickness_mm"] == 20.0
    assert svg_shape(paths["svg"]).area == pytest.approx(area, rel=1e-6)

    doc = ezdxf.readfile(paths["dxf"])
    plines = list(doc.modelspace().query("LWPOLYLINE"))
    assert all(p.closed for p in plines) and plines[0].dxf.layer == "OUTLINE"
    dxf = shapely.Polygon(np.array(plines[0].get_points("xy")),
                          [np.array(p.get_points("xy")) for p in plines[1:]])
    assert dxf.area == pytest.approx(area, rel=1e-9)

    mesh = trimesh.load(paths["stl"])
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume
    assert mesh.volume == pytest.approx(area * 20.0, rel=1e-6)
    np.testing.assert_allclose(mesh.bounds[:, 2], [0.0, 20.0], atol=1e-6)
    assert info["objective_names"] == ["f1", "f2", "f3", "f4"] and info["status"] == 0
    assert len(info["graph"]["beams"]) > 10 and info["scenario_status"] == [0, 0, 0, 0]


def test_round_trip_gives_the_densities_back(grasp_run, tmp_path):
    """The exported outline's exact cover of each background element against the design's
    rasterised densities: volume within the rasteriser's documented 1 %, elements within the
    anti-aliasing error of a partly covered edge element."""
    out, task, _, rho = grasp_run
    paths = export_design(out, 0, tmp_path)
    shape = svg_shape(paths["svg"])
    mesh = task.mesh
    ix, iy = np.meshgrid(np.arange(mesh.nelx), np.arange(mesh.nely))
    x0, y0 = mesh.x0 + ix * mesh.hx, mesh.y0 + iy * mesh.hy
    boxes = shapely.box(x0, y0, x0 + mesh.hx, y0 + mesh.hy)
    cover = shapely.area(shapely.intersection(boxes, shape)) / (mesh.hx * mesh.hy)
    assert cover.sum() == pytest.approx(rho[0].sum(), rel=0.01)
    assert np.abs(cover - rho[0]).max() < 0.35
    assert np.abs(cover - rho[0]).mean() < 0.01


def test_bad_designs_are_clear_errors(grasp_run, tmp_path, capsys):
    out, *_ = grasp_run
    with pytest.raises(ExportError, match="design 1: the boundary nodes are not joined"):
        export_design(out, 1, tmp_path)
    with pytest.raises(ExportError, match="design 2 has no material"):
        export_design(out, 2, tmp_path)
    assert main([str(out), "--design", "7", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == "error: --design 7: the front holds designs 0 .. 2"
    assert main([str(out), "--design", "0", "--out", str(tmp_path), "--thickness", "0"]) == 2
    assert main([str(tmp_path / "none"), "--design", "0", "--out", str(tmp_path)]) == 1
    assert "no results file" in capsys.readouterr().err


def test_cli_exports_a_design(grasp_run, tmp_path):
    out, *_ = grasp_run
    proc = subprocess.run([sys.executable, "-m", "pdns_jax.export", str(out), "--design", "0",
                           "--out", str(tmp_path), "--thickness", "5"], capture_output=True,
                          text=True, timeout=300, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert {p.name for p in tmp_path.iterdir()} == {f"design_0.{k}"
                                                     for k in ("svg", "dxf", "stl", "json")}
    assert json.loads((tmp_path / "design_0.json").read_text())["thickness_mm"] == 5.0

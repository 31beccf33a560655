import xml.etree.ElementTree as ET

import jax.numpy as jnp
import numpy as np
import pytest

from pdns_jax.design.geometry import rectangle_minus_discs, topology, write_svg
from pdns_jax.design.graph import Graph


def chain_graph(points, thickness):
    n = len(points)
    adj = np.zeros((n, n), bool)
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = True
    return Graph(jnp.asarray(adj), jnp.ones(n, bool), jnp.where(adj, thickness, 0.0),
                 jnp.asarray(points, dtype=float))


def test_region_area_is_rectangle_minus_disc():
    region = rectangle_minus_discs((0, 50, -18, 8), [(25.0, -5.0, 4.0)], clearance=0.5)
    assert region.area == pytest.approx(50 * 26 - np.pi * 4.5**2, rel=1e-3)


def test_region_that_is_all_keep_out_raises():
    with pytest.raises(ValueError, match="empty"):
        rectangle_minus_discs((0, 1, 0, 1), [(0.5, 0.5, 5.0)])


def test_union_of_beams_area_and_perimeter():
    # An L of two beams (length 10, thickness 2, r = 1): the capsules overlap in the joint disc
    # plus the unit square of the inner corner minus its quarter disc.
    g = chain_graph([(0, 0), (10, 0), (10, 10)], 2.0)
    shape = topology(g)
    area = 2 * (20 + np.pi) - np.pi - (1 - np.pi / 4)
    assert shape.area == pytest.approx(area, rel=1e-3)
    # Straight sides 10 + 10 + 9 + 9, two end semicircles and the outer quarter arc.
    assert shape.length == pytest.approx(38 + 2.5 * np.pi, rel=1e-3)


def test_clipping_and_svg_export(tmp_path):
    region = rectangle_minus_discs((0, 20, 0, 10), [(10.0, 0.0, 3.0)])
    g = chain_graph([(0, 1), (20, 1)], 2.0)
    shape = topology(g, region)
    assert shape.area < topology(g).area and region.contains(shape.buffer(-1e-6))
    path = tmp_path / "design.svg"
    write_svg(shape, path, region=region)
    root = ET.parse(path).getroot()
    paths = root.findall(".//{http://www.w3.org/2000/svg}path")
    assert root.tag.endswith("svg") and len(paths) >= 2

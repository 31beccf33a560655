"""Finished 0/1 parts of graph and SIMP designs (the evaluation protocol of the structural
benchmarks)."""

import numpy as np
import pytest

from fem_jax.mesh import StructuredMesh
from pdns_jax.design.graph import Graph
from pdns_jax.design.parts import graph_part, interpolate, simp_part

COARSE = StructuredMesh(20, 10, 20.0, 10.0)


def _beam(start, end, thickness, n_max=4):
    pos = np.zeros((n_max, 2))
    pos[0], pos[1] = start, end
    adj = np.zeros((n_max, n_max), bool)
    adj[0, 1] = adj[1, 0] = True
    th = np.where(adj, thickness, 0.0)
    return Graph(adj, np.arange(n_max) < 2, th, pos)


@pytest.mark.parametrize("factor", [2, 4])
def test_graph_part_is_the_beam_s_area(factor):
    """A horizontal beam from (4, 5) to (16, 5), 2 mm thick, on elements 1 / factor mm: the
    rows between y = 4 and 6 are solid and the rows outside void along its straight part; the
    part's area is the capsule's (24 + pi mm^2) within half an element along its outline."""
    fine = StructuredMesh(20 * factor, 10 * factor, 20.0, 10.0)
    part = graph_part(_beam((4.0, 5.0), (16.0, 5.0), 2.0), fine)
    h = 1.0 / factor
    straight = slice(5 * factor, 15 * factor)
    rows = np.arange(fine.nely)
    inside = (rows >= 4 * factor) & (rows < 6 * factor)
    np.testing.assert_array_equal(part[:, straight], np.broadcast_to(
        inside[:, None], part[:, straight].shape))
    area = part.sum() * h * h
    perimeter = 2 * 12.0 + 2 * np.pi
    assert abs(area - (24.0 + np.pi)) < 0.5 * h * perimeter


def test_graph_part_of_no_beam_is_empty():
    g = _beam((4.0, 5.0), (16.0, 5.0), 2.0)
    g = g._replace(adjacency=np.zeros_like(g.adjacency))
    assert not graph_part(g, COARSE).any()


def test_simp_part_of_a_black_and_white_field_is_that_field():
    """Element-aligned 0/1 bands refined by 4: the same part, element for element (corners
    of a 0/1 field are rounded by the interpolation, straight edges are kept)."""
    fine = StructuredMesh(80, 40, 20.0, 10.0)
    band = np.zeros(COARSE.shape)
    band[2:7] = 1.0
    np.testing.assert_array_equal(simp_part(band, COARSE, fine),
                                  np.kron(band, np.ones((4, 4))) > 0)
    column = np.zeros(COARSE.shape)
    column[:, 15:17] = 1.0
    np.testing.assert_array_equal(simp_part(column, COARSE, fine),
                                  np.kron(column, np.ones((4, 4))) > 0)


def test_interpolation_reproduces_a_linear_field():
    """Bilinear interpolation is exact for ``a + b x + c y`` between the outer coarse element
    centres, and holds the outer values beyond them."""
    c = COARSE.centroids
    rho = 0.2 + 0.01 * c[..., 0] + 0.03 * c[..., 1]
    fine = StructuredMesh(60, 30, 20.0, 10.0)
    f = fine.centroids
    x = np.clip(f[..., 0], 0.5, 19.5)
    y = np.clip(f[..., 1], 0.5, 9.5)
    np.testing.assert_allclose(interpolate(rho, COARSE, fine), 0.2 + 0.01 * x + 0.03 * y,
                               atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_simp_part_is_the_volume_keeping_threshold(seed):
    """A random grey field: the part's volume fraction is the field's (to one fine element),
    and every solid element is at least as dense as every void one after interpolation."""
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.0, 1.0, COARSE.shape) ** 2
    fine = StructuredMesh(60, 30, 20.0, 10.0)
    part = simp_part(rho, COARSE, fine)
    field = interpolate(rho, COARSE, fine)
    assert abs(part.mean() - rho.mean()) <= 1.0 / part.size
    assert field[part].min() >= field[~part].max()


def test_simp_part_checks_its_meshes():
    with pytest.raises(ValueError, match="rho"):
        simp_part(np.zeros((3, 3)), COARSE, COARSE)
    with pytest.raises(ValueError, match="domain"):
        simp_part(np.zeros(COARSE.shape), COARSE, StructuredMesh(40, 20, 20.0, 12.0))

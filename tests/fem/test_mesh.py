import numpy as np
import pytest

from fem_jax.mesh import StructuredMesh


def test_numbering_and_connectivity():
    m = StructuredMesh(3, 2, width=6.0, height=2.0, x0=1.0, y0=-1.0)
    assert m.n_nodes == 12 and m.n_elements == 6 and m.shape == (2, 3)
    np.testing.assert_allclose(m.coords[m.node_id(3, 2)], [7.0, 1.0])
    # Element (ix=1, iy=1): counter-clockwise from its bottom-left node.
    e = 1 * 3 + 1
    np.testing.assert_array_equal(m.elements[e], [5, 6, 10, 9])
    xy = m.coords[m.elements[e]]
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    np.testing.assert_allclose(area, m.hx * m.hy)  # positive: counter-clockwise
    np.testing.assert_allclose(m.centroids[1, 1], xy.mean(axis=0))
    np.testing.assert_array_equal(m.element_dofs[e][:2], [10, 11])


def test_node_sets():
    m = StructuredMesh.unit_elements(4, 2)
    np.testing.assert_array_equal(m.edge_nodes("left"), [0, 5, 10])
    np.testing.assert_array_equal(m.edge_nodes("top"), [10, 11, 12, 13, 14])
    assert m.nearest_node((3.9, 0.1)) == 4
    np.testing.assert_array_equal(m.dofs([1, 3], "y"), [3, 7])
    assert set(m.nodes_near((2.0, 1.0), 1.0)) == {2, 6, 7, 8, 12}


@pytest.mark.parametrize("kwargs", [dict(nelx=0, nely=3), dict(nelx=2, nely=2, width=-1.0)])
def test_bad_mesh(kwargs):
    with pytest.raises(ValueError):
        StructuredMesh(**kwargs)


def test_empty_box_raises():
    with pytest.raises(ValueError, match="no mesh node"):
        StructuredMesh(2, 2).nodes_in_box(5, 6, 5, 6)

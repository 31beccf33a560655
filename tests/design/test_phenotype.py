import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely

from fem_jax.mesh import StructuredMesh
from pdns_jax.design.genotype import DesignSpace, random_population
from pdns_jax.design.geometry import rectangle_minus_discs, topology
from pdns_jax.design.graph import Graph, decode_graph
from pdns_jax.design.phenotype import (
    Rasteriser,
    beam_coverage,
    connected_material,
    densities,
    design_densities,
    edge_overflow,
    volume_fraction,
    work_needed,
)

# The grasping domain of SPEC: D = [0, 50] x [-18, 8] mm minus the large object (r = 17.5 mm at
# (28, -18)) grown by the 0.5 mm clearance; fixed nodes F = (0, 8) and S = (0, -6).
BOUNDS = (0.0, 50.0, -18.0, 8.0)
REGION = rectangle_minus_discs(BOUNDS, [(28.0, -18.0, 17.5)], clearance=0.5)
MESH = StructuredMesh(100, 40, 50.0, 26.0, 0.0, -18.0)
SPACE = DesignSpace.with_fixed_points(
    32, BOUNDS, [(0.0, 8.0), (0.0, -6.0)], d_max=0.3, th_max=3.0
)


def one_beam_graph(a, b, thickness):
    adj = jnp.array([[False, True], [True, False]])
    th = jnp.array([[0.0, thickness], [thickness, 0.0]])
    return Graph(adj, jnp.ones(2, bool), th, jnp.array([a, b], dtype=float))


def connected_graphs(seed, count, n_alive=20):
    """``count`` decoded random designs of SPACE with more than 5 beams each."""
    pop = random_population(jax.random.key(seed), SPACE, 4 * count, n_alive)
    graphs = [decode_graph(pop.nodes[p], pop.alive[p], SPACE) for p in range(4 * count)]
    graphs = [g for g in graphs if g.adjacency.sum() > 10][:count]
    assert len(graphs) == count
    return graphs


def exact_element_fractions(mesh, shape):
    c = mesh.centroids.reshape(-1, 2)
    boxes = shapely.box(c[:, 0] - mesh.hx / 2, c[:, 1] - mesh.hy / 2,
                        c[:, 0] + mesh.hx / 2, c[:, 1] + mesh.hy / 2)
    return (shapely.area(shapely.intersection(boxes, shape)) / (mesh.hx * mesh.hy)).reshape(
        mesh.shape
    )


@pytest.mark.parametrize("thickness", [0.3, 1.0, 3.0])
def test_single_beam_area_matches_capsule(thickness):
    rast = Rasteriser(MESH)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = rng.uniform([3, -15], [47, 5], size=(2, 2))
        rho = densities(one_beam_graph(a, b, thickness), rast)
        area = float(jnp.sum(rho)) * MESH.hx * MESH.hy
        r, length = thickness / 2, np.hypot(*(b - a))
        exact = np.pi * r**2 + 2 * r * length
        assert abs(area - exact) / exact < 0.02, (thickness, area, exact)


def test_element_densities_are_the_covered_fractions():
    """Each element's density against Shapely's exact covered fraction of that element."""
    rast = Rasteriser(MESH, REGION)
    for graph in connected_graphs(5, 3):
        rho = np.asarray(densities(graph, rast))
        exact = exact_element_fractions(MESH, topology(jax.tree.map(np.asarray, graph), REGION))
        err = np.abs(rho - exact)
        touched = (exact > 0) | (rho > 0)
        assert touched.sum() > 100
        assert err.max() < 0.2 and err[touched].mean() < 0.02, (err.max(), err[touched].mean())
        assert rho[exact == 0].max() < 0.1  # no material far from the beams


def test_volume_fraction_matches_shapely_area_on_50_random_designs():
    pop = random_population(jax.random.key(11), SPACE, 80, 20)
    rast = Rasteriser(MESH, REGION)
    batched = jax.jit(jax.vmap(lambda n, a: design_densities(n, a, SPACE, rast)))
    vf = np.asarray(volume_fraction(batched(pop.nodes, pop.alive)))
    overflow = jax.vmap(lambda n, a: edge_overflow(decode_graph(n, a, SPACE), rast))(
        pop.nodes, pop.alive
    )
    assert int(overflow.max()) == 0
    graphs = jax.vmap(lambda n, a: decode_graph(n, a, SPACE))(pop.nodes, pop.alive)
    checked = 0
    for p in range(80):
        graph = jax.tree.map(lambda x, p=p: np.asarray(x[p]), graphs)
        if not graph.adjacency.any():
            assert vf[p] == 0.0
            continue
        exact = topology(graph, REGION).area / (MESH.width * MESH.height)
        assert abs(vf[p] - exact) <= 0.01 * exact, (p, vf[p], exact)
        checked += 1
    assert checked >= 50


@pytest.mark.parametrize("tile", [1, 3, 8])
def test_tiled_work_list_equals_brute_force(tile):
    """Densities from the tiled work list equal the max over *all* beams at every sub-cell."""
    rast = Rasteriser(MESH, REGION, tile=tile, subsamples=2)
    s = 2
    off = (np.arange(s) + 0.5) / s - 0.5
    ox, oy = np.meshgrid(off * MESH.hx, off * MESH.hy)
    points = (MESH.centroids.reshape(-1, 1, 2) + np.stack([ox.ravel(), oy.ravel()], -1)).reshape(
        -1, 2
    )
    for graph in connected_graphs(3, 2):
        i, j = np.nonzero(np.triu(np.asarray(graph.adjacency), 1))
        cover = jax.vmap(
            lambda a, b, r: beam_coverage(points, a, b, r, MESH.hx / s, MESH.hy / s)
        )(graph.positions[i], graph.positions[j], 0.5 * graph.thickness[i, j])
        brute = np.asarray(cover.max(axis=0).reshape(-1, s * s).mean(-1)).reshape(MESH.shape)
        np.testing.assert_allclose(densities(graph, rast), brute * rast.admissible, atol=1e-12)


def test_overflow_is_reported():
    (graph,) = connected_graphs(3, 1)
    assert int(edge_overflow(graph, Rasteriser(MESH, REGION))) == 0
    assert int(edge_overflow(graph, Rasteriser(MESH, REGION, max_pairs=10))) > 0
    assert int(edge_overflow(graph, Rasteriser(MESH, REGION, max_beams=2))) > 0
    edges, pairs = (int(v) for v in work_needed(graph, Rasteriser(MESH, REGION)))
    assert edges == int(graph.adjacency.sum()) // 2
    tight = Rasteriser(MESH, REGION, max_beams=edges, max_pairs=pairs)
    assert int(edge_overflow(graph, tight)) == 0
    np.testing.assert_allclose(densities(graph, tight), densities(graph, Rasteriser(MESH, REGION)))
    short = Rasteriser(MESH, REGION, max_beams=edges, max_pairs=pairs - 1)
    assert int(edge_overflow(graph, short)) == 1


def test_gradient_of_volume_fraction_matches_finite_differences():
    space = DesignSpace.with_fixed_points(8, BOUNDS, [(0.0, 8.0), (0.0, -6.0)], d_max=0.6,
                                          th_max=3.0)
    rast = Rasteriser(StructuredMesh(50, 20, 50.0, 26.0, 0.0, -18.0), REGION)
    nodes = random_population(jax.random.key(8), space, 1, 6).nodes[0]
    alive = jnp.ones(8, bool)

    @jax.jit
    def vf(genes):  # continuous genes x, y, w_th of the free nodes
        full = nodes.at[2:, jnp.array([0, 1, 3])].set(genes)
        return volume_fraction(design_densities(full, alive, space, rast))

    genes = nodes[2:, jnp.array([0, 1, 3])]
    grad = np.asarray(jax.jit(jax.grad(vf))(genes))
    assert np.abs(grad).max() > 1e-3
    eps = 1e-6
    for idx in [(0, 0), (1, 1), (2, 2), (3, 0), (4, 2), (5, 1)]:
        step = jnp.zeros_like(genes).at[idx].set(eps)
        fd = (vf(genes + step) - vf(genes - step)) / (2 * eps)
        assert abs(grad[idx] - fd) <= 1e-4 * np.abs(grad).max() + 1e-5 * abs(fd), (idx, grad, fd)


def test_degenerate_beams_are_finite():
    rast = Rasteriser(StructuredMesh(20, 10, 10.0, 5.0))
    point = jnp.array([5.0, 2.5])

    @jax.jit
    def total(a, th):
        return jnp.sum(densities(one_beam_graph(a, point, th), rast))

    for th in [0.0, 1.0]:
        # a zero-length beam (a disc), and a zero-thickness one
        value, grads = jax.jit(jax.value_and_grad(total, argnums=(0, 1)))(point, th)
        assert np.isfinite(value) and all(np.isfinite(g).all() for g in grads)
    disc = float(total(point, 1.0)) * 0.5 * 0.5
    assert abs(disc - np.pi * 0.25) / (np.pi * 0.25) < 0.05
    assert float(total(point, 0.0)) == 0.0


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="empty"):
        Rasteriser(MESH, shapely.Polygon())
    with pytest.raises(ValueError, match="overlap"):
        Rasteriser(MESH, shapely.box(100, 100, 101, 101))
    with pytest.raises(ValueError, match="tile"):
        Rasteriser(MESH, tile=0)
    with pytest.raises(ValueError, match="nelx"):
        StructuredMesh(0, 10)
    with pytest.raises(ValueError, match="region"):
        Rasteriser(MESH, region="not a polygon")


@pytest.mark.parametrize("bridge", [0.0, 0.0099, 0.0101, 0.5])
def test_connected_material_keeps_what_touches_the_anchors(bridge):
    """Material (rho > threshold) linked to the anchors through shared nodes (diagonal
    neighbours included) is kept as it is, other material is set to 0, void elements keep
    their value. A bridge element swept
    across the threshold joins the far block exactly when it is material."""
    rho = np.zeros((7, 9))
    rho[0, 0:3] = 1.0
    rho[1, 3] = 0.3  # diagonal neighbour of (0, 2): shares a node
    rho[2, 4] = bridge
    rho[3:5, 5:8] = 0.8  # the far block, reached through the bridge only
    rho[6, 0] = 0.7  # an island
    anchors = np.zeros((7, 9), bool)
    anchors[0, 0] = True
    out = np.asarray(connected_material(jnp.asarray(rho), jnp.asarray(anchors), 0.01))
    expected = rho.copy()
    expected[6, 0] = 0.0
    if bridge <= 0.01:
        expected[3:5, 5:8] = 0.0
    np.testing.assert_array_equal(out, expected)
    # Batched, and nothing at all without an anchor in the material.
    both = jax.vmap(connected_material, in_axes=(0, None, None))(
        jnp.stack([jnp.asarray(rho), jnp.zeros((7, 9))]), jnp.asarray(anchors), 0.01)
    np.testing.assert_array_equal(np.asarray(both[0]), expected)
    np.testing.assert_array_equal(np.asarray(both[1]), 0.0)
    faint = np.where(rho > 0, 0.005, 0.0)  # void everywhere: returned as it is
    np.testing.assert_array_equal(
        np.asarray(connected_material(jnp.asarray(faint), jnp.asarray(anchors), 0.01)), faint)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pdns_jax.design.genotype import Population
from pdns_jax.runtime.config import ConfigError, load
from pdns_jax.tasks import boundary_points, make_task


@pytest.mark.parametrize(
    "name, expected",
    [
        ("mbb", [(0.0, 8.0), (24.0, 0.0)]),  # load at the top-left corner, roller bottom-right
        ("inverter", [(0.0, 8.0), (24.0, 8.0), (0.0, 0.5)]),  # input, output, clamped pair
        ("gripper", [(0.0, 0.0), (24.0, 1.0), (0.0, 7.0)]),  # input, jaw tip, clamp (y 6..8)
    ],
)
def test_boundary_nodes_sit_on_loads_and_supports(name, expected):
    task = make_task(load(f"configs/{name}.toml", ["task.nelx=24", "task.nely=8",
                                                   "genotype.n_init=8"]))
    np.testing.assert_allclose(boundary_points(task.problem), expected)
    np.testing.assert_allclose(task.space.to_physical(task.space.fixed_array()[:, :2]), expected)


def test_linked_and_unlinked_designs():
    task = make_task(load("configs/mbb.toml", ["task.nelx=24", "task.nely=8",
                                               "genotype.n_max=6", "genotype.n_init=2",
                                               "genotype.d_max=1.0"]))
    fixed = task.space.fixed_array()
    nodes = np.zeros((2, 6, 4))
    nodes[:, :2] = fixed
    nodes[:, :, 2] = 0.0
    nodes[:, :, 3] = 0.5
    # design 0: load node - middle node - roller (d_max = 1 links them); design 1: the two
    # boundary nodes alone, with w_d = 1 so that W >= 1 and no edge forms
    nodes[0, 2, :2] = (0.5, 0.5)
    alive = np.array([[1, 1, 1, 0, 0, 0], [1, 1, 0, 0, 0, 0]], bool)
    nodes[1, :2, 2] = 1.0
    ev = jax.jit(task.evaluate)(Population(jnp.asarray(nodes), jnp.asarray(alive)))
    assert ev.objectives.shape == (2, 1) and ev.descriptors.shape == (2, 10)
    assert float(ev.constraints[1]) == 1.0  # not linked: infeasible (1 + no excess)
    assert float(ev.constraints[0]) < 1.0 and float(ev.objectives[0, 0]) < float(
        ev.objectives[1, 0])
    assert np.isfinite(np.asarray(ev.objectives)).all() and (np.asarray(ev.overflow) == 0).all()


def test_too_many_initial_nodes_names_the_key():
    with pytest.raises(ConfigError, match="genotype.n_init"):
        make_task(load("configs/inverter.toml", ["genotype.n_max=8", "genotype.n_init=6"]))


def test_unlinked_and_truncated_designs_are_infeasible():
    """A design whose graph does not link the boundary nodes, or whose rasterisation left
    beams out (overflow), is infeasible (1 + excess), whatever its volume; a sound design's
    constraint is its volume excess. Random MBB designs give both kinds, and their solves are
    all OK (the status flags bad solves, not the ill-conditioned systems of void-heavy
    designs). The same designs on a rasteriser capped at 8 (tile, beam) pairs overflow, and
    those are infeasible."""
    import dataclasses

    from fem_jax import linear
    from fem_jax.solvers import SolveStatus
    from pdns_jax.design.genotype import random_population
    from pdns_jax.design.graph import decode_graph, reachable

    task = make_task(load("configs/mbb.toml", ["task.nelx=30", "task.nely=10"]))
    pop = random_population(jax.random.key(3), task.space, 48, 8)
    ev = jax.jit(task.evaluate)(pop)
    status, c = np.asarray(ev.status), np.asarray(ev.constraints)
    assert np.all(status == SolveStatus.OK)
    rho = jax.vmap(lambda n, a: task.design(n, a)[1])(pop.nodes, pop.alive)
    excess = np.asarray(jax.vmap(lambda r: linear.volume_fraction(task.problem, r))(rho)) - 0.3
    seed = np.arange(task.space.n_max) == 0
    linked = np.array([bool(reachable(decode_graph(n, a, task.space).adjacency, seed)[
        : task.space.n_fixed].all()) for n, a in zip(pop.nodes, pop.alive, strict=True)])
    sound = linked & (np.asarray(ev.overflow) == 0)
    assert sound.any() and (~linked).any()
    np.testing.assert_allclose(c[~sound], 1.0 + np.maximum(excess[~sound], 0.0), rtol=1e-12)
    np.testing.assert_allclose(c[sound], excess[sound], rtol=1e-12, atol=1e-15)

    capped = dataclasses.replace(task, rasteriser=dataclasses.replace(task.rasteriser,
                                                                      max_pairs=8))
    ev8 = jax.jit(capped.evaluate)(pop)
    truncated = linked & (np.asarray(ev8.overflow) > 0)
    assert truncated.any()
    assert np.all(np.asarray(ev8.constraints)[truncated] >= 1.0)


def test_cover_penal_is_the_stiffness_exponent_of_partly_covered_elements():
    """``task.cover_penal`` p: a design's objective is the linear FEM's with E = E_min +
    cover^p (E0 - E_min) on the same rasterised cover; full and empty elements do not depend
    on p, partly covered ones are stiffer for smaller p, so every sound design's compliance
    is lower at p = 1 than at p = 3."""
    from fem_jax import linear, problems
    from pdns_jax.design.genotype import random_population

    overrides = ["task.nelx=30", "task.nely=10", "genotype.d_max=0.5"]
    tasks = [make_task(load("configs/mbb.toml", [*overrides, f"task.cover_penal={p}"]))
             for p in (1.0, 3.0)]
    pop = random_population(jax.random.key(5), tasks[0].space, 12, 10)
    evs = [jax.jit(t.evaluate)(pop) for t in tasks]
    sound = np.all([np.asarray(ev.constraints) < 1.0 for ev in evs], axis=0)
    assert sound.sum() >= 3
    rho = jax.vmap(lambda n, a: tasks[0].design(n, a)[1])(pop.nodes, pop.alive)
    partial = np.asarray((rho > 0.05) & (rho < 0.95)).any(axis=(1, 2))
    assert partial[sound].all()
    for p, task, ev in zip((1.0, 3.0), tasks, evs, strict=True):
        assert task.problem.material.penal == p
        problem = problems.mbb_beam(30, 10, volfrac=0.3, material=problems.Material(penal=p))
        direct = jax.vmap(lambda r, problem=problem: linear.evaluate(problem, r)[0])(rho)
        np.testing.assert_allclose(np.asarray(ev.objectives[sound, 0]),
                                   np.asarray(direct)[sound], rtol=1e-9)
    f = np.stack([np.asarray(ev.objectives[sound, 0]) for ev in evs])
    assert np.all(f[0] < f[1])


@pytest.mark.parametrize("name, volume", [("mbb", False), ("mbb", True), ("inverter", False)])
def test_hypervolume_reference_is_fixed_per_problem(name, volume):
    """Compliance in decades above the full solid's against 9 (the all-void domain at
    E_min = 1e-9 E_0); mechanism output against 0; volume fraction against 1."""
    from fem_jax import linear

    task = make_task(load(f"configs/{name}.toml", ["task.nelx=24", "task.nely=8",
                                                   "genotype.n_init=8",
                                                   f"task.volume_objective={str(volume).lower()}"]))
    ref = task.hv_reference
    assert ref.point.shape == ref.unit.shape == ref.log.shape == (task.n_objectives,)
    if name == "mbb":
        solid = float(linear.evaluate(task.problem, np.ones((8, 24)))[0])
        assert ref.unit[0] == pytest.approx(solid, rel=1e-12) and ref.log[0]
        assert ref.point[0] == pytest.approx(9.0)  # log10(E_0 / E_min): the all-void domain
        assert ref.normalise([[10 * solid] + [0.5] * volume])[0, 0] == pytest.approx(1.0)
    else:
        assert ref.point[0] == 0.0 and not ref.log[0]
    if volume:
        assert ref.point[1] == 1.0 and not ref.log[1]

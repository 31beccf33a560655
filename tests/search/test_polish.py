import dataclasses

import jax
import numpy as np
import pytest

from pdns_jax.design.genotype import chain_population
from pdns_jax.design.graph import decode_graph
from pdns_jax.runtime.config import load
from pdns_jax.search.polish import polisher
from pdns_jax.tasks import make_task


@pytest.fixture(scope="module")
def task():
    """A small MBB beam; the rasteriser's pair cap raised so that no chain design overflows."""
    task = make_task(load("configs/mbb.toml", ["task.nelx=30", "task.nely=10",
                                               "genotype.n_max=14", "genotype.n_init=10",
                                               "genotype.d_max=0.3", "task.volfrac=0.22"]))
    return dataclasses.replace(task, rasteriser=dataclasses.replace(task.rasteriser,
                                                                    max_pairs=400))


STEPS = 20


@pytest.fixture(scope="module")
def polished(task):
    """Eight chain designs, the first over the volume limit (every free node at full
    thickness), polished in two rounds with nodes thinner than w_th 0.3 pruned between them."""
    pop = chain_population(jax.random.key(3), task.space, 8, 10)
    nodes = np.asarray(pop.nodes).copy()
    nodes[0, task.space.n_fixed:, 3] = 1.0
    pop = pop._replace(nodes=jax.numpy.asarray(nodes))
    before = jax.tree_util.tree_map(np.asarray, jax.jit(task.evaluate)(pop))
    out = jax.jit(polisher(task, steps=STEPS, rounds=2, prune_below=0.3))(pop.nodes, pop.alive)
    return pop, before, jax.tree_util.tree_map(np.asarray, out)


def test_polish_never_worsens_and_its_objective_is_the_tasks(task, polished):
    """Every sound input comes back at least as good; the reported objective and soundness are
    those the task's own evaluation gives the returned genes and alive mask; most designs
    improve, and some by more than 5 %."""
    pop, before, (nodes, alive, value, sound, path) = polished
    ok_before = before.constraints <= 0
    assert ok_before[1:].sum() >= 3  # the chain designs include sound ones to polish
    after = jax.tree_util.tree_map(np.asarray, jax.jit(task.evaluate)(
        pop._replace(nodes=jax.numpy.asarray(nodes), alive=jax.numpy.asarray(alive))))
    np.testing.assert_array_equal(after.constraints <= 0, sound)
    np.testing.assert_allclose(after.objectives[sound, 0], value[sound], rtol=1e-9)
    f0 = before.objectives[:, 0]
    assert np.all(sound[ok_before]) and np.all(value[ok_before] <= f0[ok_before])
    gain = 1 - value[ok_before] / f0[ok_before]
    assert np.mean(gain > 0) >= 0.5 and gain.max() > 0.05, gain
    assert path.shape == (8, 2 * STEPS)
    assert not np.isnan(path[:, 0]).any()  # the projected starts, the heavy design's included


def test_pruning_removes_thin_free_nodes_and_only_helps(task, polished):
    """Some designs lose nodes between the rounds (never a boundary-condition node, never a
    node that was dead), and the second round only ever improves on the first: each result
    is at least as good as every sound iterate of round one, and some are better."""
    pop, _, (_, alive, value, _, path) = polished
    start = np.asarray(pop.alive)
    assert np.any(start & ~alive) and not np.any(alive & ~start)
    assert np.all(alive[:, : task.space.n_fixed])
    first = np.nanmin(path[:, :STEPS], axis=1)
    assert np.all(value <= first * (1 + 1e-12)) and np.any(value < first * (1 - 1e-3))


def test_polish_brings_compliance_designs_to_the_volume_limit(task, polished):
    """The design at full thickness exceeds the volume limit, the others lie below it; the
    projection scales their thickness weights (a compliance problem: up as well as down), so
    every design comes back sound at the limit, within the bisection's tolerance."""
    pop, before, (nodes, alive, _, sound, _) = polished
    assert before.constraints[0] > 0 and np.all(before.constraints[1:] < -1e-3)
    assert np.all(sound)
    for i in range(nodes.shape[0]):
        _, rho = task.design(jax.numpy.asarray(nodes[i]), alive[i])
        volume = float(np.mean(np.asarray(rho)))
        assert task.volume_limit - 2e-3 <= volume <= task.volume_limit


def test_polish_keeps_the_beams_between_surviving_nodes(task, polished):
    """The beams among the nodes that survive are those the input had between them (the edge
    rule's adjacency after pruning); distance weights, boundary-condition rows and dead rows
    are untouched, genes stay inside [0, 1], positions do move."""
    pop, _, (nodes, alive, _, _, _) = polished
    for i in range(nodes.shape[0]):
        a = decode_graph(pop.nodes[i], alive[i], task.space).adjacency
        b = decode_graph(jax.numpy.asarray(nodes[i]), alive[i], task.space).adjacency
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    start = np.asarray(pop.nodes)
    np.testing.assert_array_equal(nodes[..., 2], start[..., 2])
    n_fixed = task.space.n_fixed
    np.testing.assert_array_equal(nodes[:, :n_fixed], start[:, :n_fixed])
    dead = ~np.asarray(pop.alive)
    np.testing.assert_array_equal(nodes[dead], start[dead])
    assert (nodes >= 0).all() and (nodes <= 1).all()
    assert np.abs(nodes[..., :2] - start[..., :2]).max() > 1e-3


@pytest.mark.parametrize("kwargs", [{"steps": 0}, {"steps": 3, "learning_rate": 0.0},
                                    {"steps": 3, "bisections": 0}, {"steps": 3, "rounds": 0},
                                    {"steps": 3, "prune_below": 1.0}])
def test_polish_rejects_bad_settings(task, kwargs):
    with pytest.raises(ValueError):
        polisher(task, **kwargs)


def test_polished_designs_rejoin_the_search_through_tell(task, polished):
    """The memetic step of ``benchmarks/topology_optima.py``: designs polished outside the
    search join an engine state as offspring (a batch of another size than the generation's)
    and survive the truncation when better than every survivor; the state stays the engine's
    (same shapes, evaluation count up by the batch)."""
    from pdns_jax.design.genotype import Population
    from pdns_jax.run import build_engine, evaluator, initial_state, tell_fn

    config = load("configs/mbb.toml", ["task.nelx=30", "task.nely=10", "genotype.n_max=14",
                                       "genotype.n_init=10", "task.volfrac=0.22",
                                       "algorithm.pop_size=6", "algorithm.n_offspring=6"])
    engine = build_engine(config, task)
    state = initial_state(config, task, engine, evaluator(task))
    pop, _, (nodes, alive, value, sound, _) = polished
    best = int(np.argmin(np.where(sound, value, np.inf)))
    assert value[best] < np.min(np.where(np.asarray(state.constraints) <= 0,
                                         np.asarray(state.objectives[:, 0]), np.inf))
    pick = [best, (best + 1) % len(value)]
    offered = Population(jax.numpy.asarray(nodes[pick]), jax.numpy.asarray(alive[pick]))
    after = tell_fn(engine)(state, offered, jax.jit(task.evaluate)(offered))
    assert jax.tree_util.tree_structure(after) == jax.tree_util.tree_structure(state)
    assert after.objectives.shape == state.objectives.shape
    assert int(after.n_evals) == int(state.n_evals) + 2
    kept = np.asarray(after.constraints) <= 0
    np.testing.assert_allclose(np.min(np.asarray(after.objectives[kept, 0])), value[best],
                               rtol=1e-9)

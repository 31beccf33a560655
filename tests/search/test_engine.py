"""Engine: runs on ZDT1, graph genotypes, constraints, NaNs; determinism, jit, no recompilation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdns_jax  # noqa: F401  (enables float64)
from pdns_jax.design.genotype import DesignSpace, random_population, validate_population
from pdns_jax.search.benchmark_problems import dtlz2, zdt1
from pdns_jax.search.competition import dominance_matrix
from pdns_jax.search.engine import PDNS, EngineState
from pdns_jax.search.metrics import hypervolume, nondominated_mask
from pdns_jax.search.operators import GraphVariation, graph_variation, real_variation

N_VAR = 30
REF = np.full(2, 1.1)


def zdt1_eval(x):
    f = zdt1(x)
    return f, f, None


_VARIATIONS = {}


def make_engine(pop_size=40, n_var=N_VAR, **kw):
    # one variation object per size: equal engines share their compiled step
    if n_var not in _VARIATIONS:
        _VARIATIONS[n_var] = real_variation(np.zeros(n_var), np.ones(n_var))
    return PDNS(pop_size=pop_size, variation=_VARIATIONS[n_var], **kw)


def start(engine, seed=0, evaluate=zdt1_eval, n_var=N_VAR):
    key = jax.random.key(seed)
    x0 = jax.random.uniform(jax.random.fold_in(key, 1), (engine.pop_size, n_var))
    return engine.init(key, x0, evaluate)


def test_zdt1_beats_random_search():
    engine = make_engine(kappa=8)
    state, log = engine.run(start(engine), zdt1_eval, 100)
    evals = int(state.n_evals)
    assert evals == 40 * 101
    hv = hypervolume(state.objectives, REF)
    x = jax.random.uniform(jax.random.key(7), (evals, N_VAR))
    hv_random = hypervolume(zdt1(x), REF)
    assert hv > 0.55 and hv > hv_random + 0.3, (hv, hv_random)  # measured: 0.66 and 0.0
    np.testing.assert_array_equal(log["generation"], np.arange(1, 101))
    assert int(log["n_front"][-1]) == int(nondominated_mask(state.objectives).sum())


def test_elitism_and_monotone_hypervolume():
    engine = make_engine(kappa=8)
    state = start(engine, seed=3)
    hv_prev = hypervolume(state.objectives, REF)
    for _ in range(25):
        front_prev = np.asarray(state.objectives)[np.asarray(nondominated_mask(state.objectives))]
        fits = int(nondominated_mask(state.objectives).sum()) < engine.pop_size
        state, m = engine.run(state, zdt1_eval, 1, scan=False)  # cached jitted step
        hv = hypervolume(state.objectives, REF)
        if fits:  # the whole front survives: every old front point is kept or dominated
            assert hv >= hv_prev - 1e-12
            new = np.asarray(state.objectives)
            for p in front_prev:
                kept = np.all(new == p, axis=1).any()
                dominated = np.any(np.all(new <= p, 1) & np.any(new < p, 1))
                assert kept or dominated
        hv_prev = hv


def test_same_key_same_run_and_eager_equals_jit():
    engine = make_engine(kappa=8)
    s0 = start(engine, seed=5)
    a, _ = engine.run(s0, zdt1_eval, 4, scan=False)
    b, _ = engine.run(s0, zdt1_eval, 4, scan=False)
    jax.tree_util.tree_map(np.testing.assert_array_equal, a, b)
    # eager and jitted ask/tell agree (whole multi-generation runs are not compared bit for bit:
    # XLA fusion may change the last bit of a child, which can flip an exact objective tie)
    key = jax.random.key(11)
    off_eager = engine.ask(key, s0)
    off_jit = jax.jit(engine.ask)(key, s0)
    np.testing.assert_allclose(off_eager, off_jit, rtol=1e-12, atol=1e-15)
    f, d, _ = zdt1_eval(off_jit)
    told_eager = engine.tell(s0, off_jit, f, d)
    told_jit = jax.jit(engine.tell)(s0, off_jit, f, d)
    jax.tree_util.tree_map(np.testing.assert_array_equal, told_eager, told_jit)
    c, _ = engine.run(start(engine, seed=6), zdt1_eval, 4, scan=False)
    assert not np.array_equal(a.genotypes, c.genotypes)


def test_no_recompilation_between_generations():
    traces = []

    def counting_eval(x):
        traces.append(1)  # runs once per trace, not per call
        return zdt1_eval(x)

    engine = make_engine(pop_size=16)
    state = start(engine, seed=1, evaluate=counting_eval)
    traces.clear()
    state, _ = engine.run(state, counting_eval, 5, scan=False)
    assert len(traces) == 1
    traces.clear()
    seen = []
    state, log = engine.run(
        state, counting_eval, 6, log_every=2, callback=lambda s, m: seen.append(int(s.generation))
    )
    assert len(traces) == 1 and seen == [7, 9, 11]
    assert log["generation"].shape == (6,)


def test_state_is_plain_array_pytree():
    engine = make_engine(pop_size=8)
    state = start(engine)
    assert isinstance(state, EngineState)
    for leaf in jax.tree_util.tree_leaves(state):
        assert isinstance(leaf, jax.Array) and not jax.dtypes.issubdtype(
            leaf.dtype, jax.dtypes.prng_key
        )
    assert state.key.dtype == jnp.uint32 and state.generation.dtype == jnp.int32


def test_nan_and_constraints():
    def eval_with_faults(x):
        f = zdt1(x)
        f = jnp.where((x[:, 1] > 0.8)[:, None], jnp.nan, f)  # a failing simulation
        g = 0.3 - x[:, 0]  # feasible when x0 >= 0.3
        return f, f, g

    engine = make_engine(pop_size=30)
    state, _ = engine.run(start(engine, evaluate=eval_with_faults), eval_with_faults, 15)
    assert np.isfinite(state.objectives).all()
    assert (state.constraints <= 0).all() and (state.genotypes[:, 0] >= 0.3).all()


def test_dtlz2_front_larger_than_population_keeps_spread():
    def ev(x):
        f = dtlz2(x, 3)
        return f, f, None

    engine = make_engine(pop_size=30, n_var=7)
    state, log = engine.run(start(engine, n_var=7, evaluate=ev), ev, 30)
    assert int(log["n_front"][-1]) == 30
    dom = np.asarray(dominance_matrix(state.objectives))
    assert not dom.any()  # the whole population is mutually non-dominated
    # close to the unit sphere, and spread: every objective reaches both ends
    r = np.linalg.norm(np.asarray(state.objectives), axis=1)
    assert np.median(r) < 1.3
    assert (np.asarray(state.objectives).max(0) > 0.6).all()


def test_single_objective_dns():
    def sphere(x):
        f = jnp.square(x - 0.3).sum(-1, keepdims=True)
        return f, x[:, :2], None

    engine = make_engine(pop_size=30, n_var=5)
    s0 = start(engine, n_var=5, evaluate=sphere)
    state, _ = engine.run(s0, sphere, 40)
    assert float(state.objectives.min()) < 0.1 * float(s0.objectives.min())
    # quality diversity: the population stays spread in descriptor space, not collapsed
    assert float(np.asarray(state.descriptors).std(0).min()) > 0.02


def test_graph_genotype_run():
    space = DesignSpace.with_fixed_points(12, (0.0, 40.0, 0.0, 20.0), [(0.0, 0.0), (0.0, 20.0)])
    target = jnp.asarray([0.8, 0.5])

    def ev(pop):
        w = pop.alive.astype(float)
        n = w.sum(1)
        centroid = (pop.nodes[:, :, :2] * w[..., None]).sum(1) / n[:, None]
        reach = jnp.where(pop.alive, jnp.linalg.norm(pop.nodes[:, :, :2] - target, axis=-1), 9.0)
        f = jnp.stack([reach.min(1), n / space.n_max], 1)  # reach the target with few nodes
        return f, jnp.concatenate([centroid, n[:, None] / space.n_max], 1), None

    engine = PDNS(pop_size=24, variation=graph_variation(space, GraphVariation(p_add=0.3)))
    pop0 = random_population(jax.random.key(0), space, 24, 3)
    s0 = engine.init(jax.random.key(1), pop0, ev)
    state, _ = engine.run(s0, ev, 20)
    validate_population(state.genotypes, space)  # fixed nodes intact, genes in [0, 1]
    assert float(state.objectives[:, 0].min()) < float(s0.objectives[:, 0].min())


def test_bad_input():
    engine = make_engine(pop_size=8)
    with pytest.raises(ValueError, match="pop_size"):
        PDNS(pop_size=0, variation=engine.variation)
    with pytest.raises(ValueError, match="at least pop_size"):
        engine.init(jax.random.key(0), jnp.zeros((4, N_VAR)), zdt1_eval)
    with pytest.raises(ValueError, match="objectives"):
        engine.init(jax.random.key(0), jnp.zeros((8, N_VAR)), lambda x: (x[:, 0], x, None))
    state = start(engine)
    with pytest.raises(ValueError, match="widths"):
        engine.tell(state, jnp.zeros((8, N_VAR)), jnp.zeros((8, 3)), jnp.zeros((8, 2)))


@pytest.mark.parametrize("tiebreak_space", ["descriptors", "objectives"])
def test_infeasible_objectives_are_never_read(tiebreak_space):
    """Constraint-domination ranks infeasible rows by their violation alone: a run in which
    every infeasible design's objectives are replaced (by zeros, as a task that does not
    simulate such designs reports them, or by noise) keeps the same populations and fronts,
    generation for generation. This is what lets the grasp task skip their simulations."""
    engine = make_engine(pop_size=24, k=3, kappa=3, tiebreak_space=tiebreak_space)

    def evaluate(fill):
        def ev(x):
            f = zdt1(x)
            g = x[:, 1] - 0.04  # most of the initial designs infeasible
            bad = g > 0
            junk = {"zeros": jnp.zeros_like(f), "noise": jnp.sin(97.0 * x[:, :2]) - 2.0}
            return jnp.where(bad[:, None], junk[fill] if fill else f, f), x[:, :3], g
        return ev

    runs = {}
    for fill in (None, "zeros", "noise"):
        state = start(engine, seed=4, evaluate=evaluate(fill))
        step = jax.jit(lambda s, fill=fill: engine.step(s, evaluate(fill))[0])
        history = []
        for _ in range(6):
            state = step(state)
            history.append(state)
        runs[fill] = history
    mixed = [0 < (np.asarray(s.constraints) <= 0).sum() < engine.pop_size for s in runs[None]]
    assert sum(mixed) >= 3  # populations that hold feasible and infeasible designs together
    for fill in ("zeros", "noise"):
        for plain, other in zip(runs[None], runs[fill], strict=True):
            np.testing.assert_array_equal(np.asarray(plain.genotypes), np.asarray(other.genotypes))
            np.testing.assert_array_equal(np.asarray(plain.constraints),
                                          np.asarray(other.constraints))
            feasible = np.asarray(plain.constraints) <= 0
            np.testing.assert_array_equal(np.asarray(plain.objectives)[feasible],
                                          np.asarray(other.objectives)[feasible])

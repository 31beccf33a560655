"""Pareto analysis of a run on a synthetic results file with known structure."""

import json

import numpy as np
import pytest

from pdns_jax.analysis import analyse
from tests.conftest import ROOT


def _front_on_a_plane(n_front, rng):
    """Mutually non-dominated points ``(t, -t, s, -s) + c``: a plane in objective space."""
    t, s = rng.normal(size=n_front), rng.normal(size=n_front) * 0.6
    return np.stack([t, -t, s, -s], 1) - 5.0


@pytest.fixture(scope="module")
def synthetic_run(tmp_path_factory):
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime.results import ResultsWriter
    from pdns_jax.tasks import make_task

    rng = np.random.default_rng(3)
    config = config_lib.load(ROOT / "configs" / "grasp_small.toml")
    task = make_task(config)
    n_front, n_dominated, n_infeasible = 12, 25, 3
    front = _front_on_a_plane(n_front, rng)
    # Dominated: a front point worsened in every objective.
    dominated = front[rng.integers(0, n_front, n_dominated)] + rng.uniform(0.1, 2.0, (
        n_dominated, 4))
    infeasible = np.full((n_infeasible, 4), -100.0)  # would dominate everything
    f = np.concatenate([front, dominated, infeasible])
    n = len(f)
    perm = rng.permutation(n)
    f = f[perm]
    constraints = np.where(perm >= n_front + n_dominated, 0.5, -0.1)
    n_max = task.space.n_max
    nodes = rng.uniform(0.05, 0.95, (n, n_max, 4))
    nodes[:, :2] = np.asarray(task.space.fixed_genes)
    alive = np.arange(n_max)[None].repeat(n, 0) < 10
    rec = {"nodes": nodes, "alive": alive, "objectives": f,
           "descriptors": np.zeros((n, 10)), "constraints": constraints,
           "status": np.zeros(n, np.int32), "overflow": np.zeros(n, np.int32),
           "fitness": np.zeros(n)}
    out = tmp_path_factory.mktemp("analyse") / "run"
    out.mkdir()
    attrs = {"config": config.to_toml(), "version": "0", "task": "grasp", "n_objectives": 4,
             "config_changes": "[]", **task.hv_reference.attrs()}
    writer = ResultsWriter(out / "results.h5", attrs=attrs, template=rec)
    writer.append_generation(3, 4 * n, rec)
    writer.close()
    is_front = perm < n_front
    return out, f, constraints, is_front


def test_front_size_pca_and_correlations_match_the_construction(synthetic_run):
    out, f, constraints, is_front = synthetic_run
    a = analyse.write_analysis(out, k=3)
    assert a["front_size"] == is_front.sum() == 12
    assert sorted(a["front"]) == sorted(np.nonzero(is_front)[0].tolist())
    assert a["population_size"] == len(f) and a["feasible"] == (constraints <= 0).sum()
    # The front lies on a plane: two components explain all of its variance.
    assert a["pc12"] == pytest.approx(1.0, abs=1e-12)
    # Standardised, the front is (z1, -z1, z3, -z3): PC1 explains (1 + |r(z1, z3)|) / 2.
    t = f[is_front][:, 0]
    s = f[is_front][:, 2]
    assert a["pc1"] == pytest.approx(0.5 * (1 + abs(np.corrcoef(t, s)[0, 1])), rel=1e-9)
    assert sum(a["explained_variance"]) == pytest.approx(1.0)
    # ... along (1, -1, sign r, -sign r) / 2: each objective loads equally, f2 against f1.
    pc1 = np.asarray(a["components"][0])
    np.testing.assert_allclose(np.abs(pc1), 0.5, atol=1e-6)
    assert pc1[0] == pytest.approx(-pc1[1], abs=1e-6) and pc1[2] == pytest.approx(-pc1[3], abs=1e-6)
    # Correlations against NumPy's on the same rows.
    ok = constraints <= 0
    np.testing.assert_allclose(a["population_correlation"], np.corrcoef(f[ok].T), atol=1e-6)
    np.testing.assert_allclose(a["front_correlation"], np.corrcoef(f[is_front].T), atol=1e-6)
    assert a["front_correlation"][0][1] == pytest.approx(-1.0)  # f2 = -f1 on the front
    for name, rows in a["elites"].items():  # the best feasible rows, best first
        j = int(name[1]) - 1
        order = np.argsort(np.where(ok, f[:, j], np.inf))[:3]
        assert rows == order.tolist()
    saved = json.loads((out / "analysis" / "analysis.json").read_text())
    assert saved["front_size"] == 12 and saved["paper"]["front_size"] == 89
    for png in ("pca.png", "correlations.png", "elites.png"):
        assert (out / "analysis" / png).stat().st_size > 5000


def test_constant_objective_and_tiny_fronts_are_not_nan_errors():
    f = np.array([[0.0, -1.0], [0.0, -2.0], [0.0, -3.0]])
    r = analyse.correlations(f)
    assert np.isnan(r[0, 1]) and r[1, 1] == pytest.approx(1.0)
    p = analyse.pca(f)
    assert p["explained"][0] == pytest.approx(1.0)
    assert np.isnan(analyse.correlations(f[:1])).all()


def test_nondominated_against_brute_force():
    rng = np.random.default_rng(0)
    f = rng.integers(0, 4, (60, 3)).astype(float)  # many ties and clones
    brute = [not any((g <= fi).all() and (g < fi).any() for g in f) for fi in f]
    assert analyse.nondominated(f).tolist() == brute


def test_cli_prints_the_paper_beside_ours(synthetic_run, capsys):
    out, *_ = synthetic_run
    assert analyse.main([str(out), "--elites", "2"]) == 0
    text = capsys.readouterr().out
    assert "89 of 300" in text and "12 of 40" in text and "PC1 + PC2" in text
    assert analyse.main([str(out / "missing")]) == 1
    assert "no results file" in capsys.readouterr().err

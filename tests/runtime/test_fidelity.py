"""A second fidelity: the front simulated again on a finer mesh, and the statistics of the two."""

from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import kendalltau

from pdns_jax.analysis.analyse import write_analysis
from pdns_jax.analysis.fidelity import fidelity_stats, relative_errors
from pdns_jax.analysis.report import write_report
from pdns_jax.design.genotype import Population
from pdns_jax.run import run
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.results import ResultsWriter, load
from pdns_jax.tasks import make_task
from pdns_jax.tasks.fidelity import select_front

ROOT = Path(__file__).parent.parent.parent
TINY = [
    "task.nelx=16", "task.nely=6", "genotype.n_max=10", "genotype.n_init=6",
    "genotype.d_max=0.5", "algorithm.pop_size=8", "algorithm.n_offspring=8",
    "budget.generations=6", "run.checkpoint_every=2", "run.progress=false",
]
FINE = ["fidelity.final_nelx=32", "fidelity.final_nely=12", "fidelity.reevaluate_every=2",
        "fidelity.max_designs=3", "task.volume_objective=true"]


def tiny_config(*extra):
    return config_lib.load(ROOT / "configs" / "demo.toml", [*TINY, *extra])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same search without and with a second fidelity, with it stopped after 3
    generations and resumed, logged every 5 generations only, and re-evaluated at the end
    only."""
    base = tmp_path_factory.mktemp("fidelity")
    run(tiny_config("task.volume_objective=true"), base / "plain")
    run(tiny_config(*FINE), base / "fine")
    run(tiny_config(*FINE), base / "resumed", stop_after=3)
    run(tiny_config(*FINE), base / "resumed", resume=True)
    run(tiny_config(*FINE, "run.log_every=5"), base / "sparse")
    run(tiny_config(*FINE, "fidelity.reevaluate_every=0"), base / "at_end")
    out = {name: load(base / name) for name in ("plain", "fine", "resumed", "sparse", "at_end")}
    out["fine_dir"] = base / "fine"
    return out


def test_the_search_is_the_same_with_a_second_fidelity(runs):
    plain, fine = runs["plain"], runs["fine"]
    assert len(plain["generations"]) == len(fine["generations"]) == 7
    for a, b in zip(plain["generations"], fine["generations"], strict=True):
        for key in ("nodes", "alive", "objectives", "descriptors", "fitness", "status"):
            np.testing.assert_array_equal(a[key], b[key])
    assert plain["fidelity"]["generation"].size == 0


def test_reevaluated_designs_get_the_fine_meshs_own_objectives(runs):
    """Every logged re-evaluation (generations 2, 4, 6; at most 3 front designs each) holds
    the coarse values the search had and what the fine task gives those designs simulated
    directly."""
    res = runs["fine"]
    fid = res["fidelity"]
    assert sorted(set(fid["generation"].tolist())) == [2, 4, 6]
    config = tiny_config(*FINE)
    fine_task = make_task(config_lib.fine_config(config))
    assert fine_task.mesh.nelx == 32 and fine_task.mesh.nely == 12
    # unit elements: the domain doubles, and so do the beams (the same designs, resolved 2x)
    assert fine_task.space.th_max == 2 * make_task(config).space.th_max
    np.testing.assert_allclose(fid["fine"][:, 1], fid["coarse"][:, 1], rtol=0.15)  # volume
    gens = {g["generation"]: g for g in res["generations"]}
    for gen in (2, 4, 6):
        rows = fid["generation"] == gen
        index = fid["index"][rows]
        assert 1 <= index.size <= 3
        rec = gens[gen]
        np.testing.assert_array_equal(fid["coarse"][rows], rec["objectives"][index])
        pop = Population(jnp.asarray(rec["nodes"][index]), jnp.asarray(rec["alive"][index]))
        direct = np.asarray(fine_task.evaluate(pop).objectives)
        # to the linear solver's accuracy (backward error <= 1e-10): the batch differs
        np.testing.assert_allclose(fid["fine"][rows], direct, rtol=1e-9)
        assert not np.array_equal(fid["fine"][rows], fid["coarse"][rows])  # another mesh
        # the slots are distinct designs of that generation's feasible front
        keys = {rec["nodes"][i].tobytes() + rec["alive"][i].tobytes() for i in index}
        assert len(keys) == index.size
        feasible = np.flatnonzero(rec["constraints"] <= 0)
        f = rec["objectives"]
        for i in index:
            assert i in feasible
            assert not any(np.all(f[k] <= f[i]) and np.any(f[k] < f[i]) for k in feasible)
    front = res["front"]
    last = fid["generation"] == 6
    assert np.isfinite(front["objectives_fine"]).all(1).sum() >= last.sum()  # and clones
    for i, f in zip(fid["index"][last], fid["fine"][last], strict=True):
        j = np.flatnonzero((front["nodes"] == gens[6]["nodes"][i]).all((1, 2)))
        np.testing.assert_array_equal(front["objectives_fine"][j[0]], f)


def test_a_resumed_run_reevaluates_as_an_uninterrupted_one(runs):
    a, b = runs["fine"], runs["resumed"]
    for key in ("generation", "index", "coarse", "fine", "fine_status"):
        np.testing.assert_array_equal(a["fidelity"][key], b["fidelity"][key])
    np.testing.assert_array_equal(a["front"]["objectives_fine"], b["front"]["objectives_fine"])


def test_a_reevaluated_generation_is_logged_and_the_end_is_reevaluated_alone(runs):
    """With ``log_every = 5`` the re-evaluated generations 2 and 4 are logged too (their slots
    refer to them); with ``reevaluate_every = 0`` the final front alone is re-evaluated, and
    its designs get those values (clones included)."""
    sparse = runs["sparse"]
    assert [g["generation"] for g in sparse["generations"]] == [0, 2, 4, 5, 6]
    for key in ("index", "coarse", "fine"):
        np.testing.assert_array_equal(sparse["fidelity"][key], runs["fine"]["fidelity"][key])
    at_end = runs["at_end"]
    fid = at_end["fidelity"]
    assert fid["generation"].size >= 1 and set(fid["generation"].tolist()) == {6}
    np.testing.assert_array_equal(fid["fine"], runs["fine"]["fidelity"]["fine"][
        runs["fine"]["fidelity"]["generation"] == 6])
    front, last = at_end["front"], at_end["generations"][-1]
    assert front["objectives_fine"].shape == front["objectives"].shape
    for k in range(front["nodes"].shape[0]):
        slot = np.flatnonzero((last["nodes"] == front["nodes"][k]).all((1, 2))
                              & (last["alive"] == front["alive"][k]).all(1))
        rows = np.flatnonzero(np.isin(fid["index"], slot))
        if rows.size:  # re-evaluated itself or through a clone
            np.testing.assert_array_equal(front["objectives_fine"][k], fid["fine"][rows[0]])
            assert front["fine_status"][k] == fid["fine_status"][rows[0]]
        else:
            assert np.isnan(front["objectives_fine"][k]).all() and front["fine_status"][k] == -1


def test_a_resume_drops_the_rows_after_its_checkpoint(tmp_path):
    """Rows of re-evaluations after the checkpoint a resume starts from are dropped (they
    are written again), those up to it are kept; a file without /fidelity reads as empty."""
    template = {"nodes": np.zeros((2, 3, 4)), "alive": np.ones((2, 3), bool),
                "objectives": np.zeros((2, 2)), "descriptors": np.zeros((2, 1)),
                "constraints": np.zeros(2), "status": np.zeros(2, np.int32),
                "overflow": np.zeros(2, np.int32), "fitness": np.zeros(2)}
    path = tmp_path / "results.h5"
    writer = ResultsWriter(path, attrs={"n_objectives": 2}, template=template)
    for gen in range(4):
        writer.append_generation(gen, 2 * gen, template)
        if gen in (1, 3):
            writer.append_fidelity(gen, {"index": np.array([0, 1]), "coarse": np.ones((2, 2)),
                                         "fine": np.full((2, 2), gen), "fine_status":
                                         np.zeros(2, np.int32)})
    writer.close()
    assert load(path)["fidelity"]["generation"].tolist() == [1, 1, 3, 3]
    ResultsWriter(path, attrs={}, template=template, keep_through=2).close()
    fid = load(path)["fidelity"]
    assert fid["generation"].tolist() == [1, 1] and (fid["fine"] == 1).all()
    with h5py.File(path, "a") as f:
        del f["fidelity"]
    assert load(path)["fidelity"]["coarse"].shape == (0, 2)


def test_select_front_keeps_each_objectives_best():
    f = np.array([[0.0, 9.0], [1.0, 8.0], [2.0, 1.0], [3.0, 0.0], [4.0, 5.0], [9.0, 9.0]])
    front = np.array([True, True, True, True, True, False])
    assert select_front(f, front, 10).tolist() == [0, 1, 2, 3, 4]
    assert select_front(f, front, 2).tolist() == [0, 3]  # the best of each objective
    assert select_front(f, front, 3).tolist() == [0, 1, 3]
    assert select_front(f, front, 4).tolist() == [0, 1, 2, 3]


def test_fidelity_stats_on_a_front_with_known_ranks():
    """Six designs: the coarse mesh is 10 % off in objective a everywhere (same order), swaps
    b's two best (designs 3 and 4) and rates design 5 worse in b, so two of the 15 pairs are
    ranked the other way in b (tau = 11/15); design 4 is on the coarse front only, design 5
    on the fine one only."""
    fine = np.array([[1.0, 5.0], [2.0, 4.0], [3.0, 3.0], [4.0, 1.0], [5.0, 2.0], [2.5, 3.5]])
    coarse = fine.copy()
    coarse[:, 0] *= 1.1
    coarse[3, 1], coarse[4, 1], coarse[5, 1] = 2.0, 1.0, 4.5
    stats = fidelity_stats(coarse, fine, ["a", "b"])
    assert stats["n"] == 6
    a, b = stats["objectives"]["a"], stats["objectives"]["b"]
    np.testing.assert_allclose([a["median_error"], a["worst_error"]], 0.1, rtol=1e-12)
    assert a["kendall_tau"] == pytest.approx(1.0)
    assert b["kendall_tau"] == pytest.approx(11 / 15)
    assert b["kendall_tau"] == pytest.approx(kendalltau(coarse[:, 1], fine[:, 1])[0])
    np.testing.assert_allclose(b["worst_error"], 1.0)  # design 3: 2 against 1
    np.testing.assert_allclose(b["median_error"], (1 / 3.5 + 0.0) / 2)  # errors 0,0,0,2/7,.5,1
    assert stats["front_fine"] == [0, 1, 2, 3, 5]
    assert stats["front_coarse"] == [0, 1, 2, 3, 4]
    assert stats["left_front"] == [4] and stats["joined_front"] == [5]


def test_fidelity_stats_skip_missing_and_zero_scores():
    """A design the fine mesh did not simulate (NaN) is left out; a score of 0 (holds nothing)
    is measured against a thousandth of the objective's largest value, not divided by."""
    fine = np.array([[0.0], [-10.0], [np.nan]])
    coarse = np.array([[0.001], [-9.0], [-4.0]])
    np.testing.assert_allclose(relative_errors(coarse[:2], fine[:2])[:, 0], [0.1, 0.1])
    stats = fidelity_stats(coarse, fine, ["f"])
    assert stats["n"] == 2 and stats["objectives"]["f"]["kendall_tau"] == 1.0
    failed = fidelity_stats(coarse, fine, ["f"], fine_status=np.array([0, 1, 0]))
    assert failed["n"] == 1 and failed["failed"] == 1  # its failure score is not a value
    # every fine value left is 0: the floor is 1, the error the absolute difference
    assert failed["objectives"]["f"]["median_error"] == pytest.approx(0.001)
    with pytest.raises(ValueError, match="must both be"):
        fidelity_stats(coarse, fine[:, :0], ["f"])


@pytest.mark.parametrize("extra, match", [
    (["fidelity.final_nelx=32"], "final_nelx and final_nely together"),
    (["fidelity.reevaluate_every=2"], "need a fine mesh"),
    (["fidelity.final_nelx=32", "fidelity.final_nely=12", "fidelity.final_set=['algorithm.k=3']"],
     "not a setting of the fine evaluation"),
    (["fidelity.final_nelx=32", "fidelity.final_nely=12", "fidelity.final_set=['grasp.E=1.0']"],
     "not a setting of the fine evaluation"),  # grasp keys only in a grasp run
    (["fidelity.final_nelx=32", "fidelity.final_nely=6"], "refines both axes alike"),
    (["fidelity.max_designs=0"], "must be an integer >= 1|must be >= 1"),
])
def test_bad_fidelity_settings_are_one_line_errors(extra, match):
    with pytest.raises(config_lib.ConfigError, match=match):
        tiny_config(*extra)


def test_analysis_and_report_show_the_two_fidelities(runs):
    """``pdns_jax.analyse`` stores each re-evaluation's statistics (those of its rows) and
    plots them; the report has a section with the plot and the last one's figures."""
    run_dir = runs["fine_dir"]
    a = write_analysis(run_dir, plots=True)
    fid = runs["fine"]["fidelity"]
    assert [p["generation"] for p in a["fidelity"]] == [2, 4, 6]
    for p in a["fidelity"]:
        rows = (fid["generation"] == p["generation"]) & (fid["fine_status"] == 0)
        c, f = fid["coarse"][rows], fid["fine"][rows]
        assert p["n"] == rows.sum() and p["index"] == fid["index"][
            fid["generation"] == p["generation"]].tolist()
        err = np.abs(c[:, 0] - f[:, 0]) / np.abs(f[:, 0])  # compliance: never 0
        assert p["objectives"][a["objective_names"][0]]["median_error"] == pytest.approx(
            np.median(err), rel=1e-12)
    assert (run_dir / "analysis" / "fidelity.png").stat().st_size > 5000
    page = write_report(run_dir, frames=False).read_text()
    assert "Second fidelity" in page and "Kendall tau" in page
    assert (run_dir / "report" / "img" / "fidelity.png").stat().st_size > 5000

"""The robustness study's parts: design-set extraction, perturbed evaluation, unseen objects."""

import dataclasses

import numpy as np
import shapely

from pdns_jax.analysis import studies
from tests.conftest import ROOT


def _write_run(path, names, f, constraints, rng):
    """A run folder whose last logged generation has objectives ``f [N, m]`` for scenarios
    ``names`` of ``configs/grasp_small.toml``, written as a run writes it."""
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime.results import ResultsWriter
    from pdns_jax.tasks import make_task

    config = config_lib.load(ROOT / "configs" / "grasp_small.toml")
    config = dataclasses.replace(config, scenario=[s for s in config.scenario
                                                   if s.name in names])
    task = make_task(config)
    n = len(f)
    nodes = rng.uniform(0, 1, (n, task.space.n_max, 4))
    rec = {"nodes": nodes, "alive": np.ones((n, task.space.n_max), bool), "objectives": f,
           "descriptors": np.zeros((n, 10)), "constraints": constraints,
           "status": np.zeros(n, np.int32), "overflow": np.zeros(n, np.int32),
           "fitness": np.zeros(n)}
    path.mkdir(parents=True)
    attrs = {"config": config.to_toml(), "version": "0", "task": "grasp",
             "n_objectives": len(names), "config_changes": "[]", **task.hv_reference.attrs()}
    writer = ResultsWriter(path / "results.h5", attrs=attrs, template=rec)
    writer.append_generation(0, n, {k: np.zeros_like(v) for k, v in rec.items()})
    writer.append_generation(2, 2 * n, rec)  # the last logged generation is the one used
    writer.close()
    return rec


def test_design_sets_follow_the_papers_list(tmp_path):
    rng = np.random.default_rng(1)
    f4 = np.array([[-3, -1, -1, -1], [-1, -3, -1, -1], [-1, -1, -3, -1], [-1, -1, -1, -3],
                   [-2, -2, -2, -2], [-2, -2, -2, -2],  # a clone: counts once
                   [0, 0, 0, 0], [-9, -9, -9, -9]], float)  # dominated; infeasible
    c4 = np.array([-1, -1, -1, -1, -1, -1, -1, 1.0])
    runs = {"4obj": tmp_path / "4obj", "1obj_f2": tmp_path / "1obj_f2",
            "2obj_f4_f1": tmp_path / "2obj_f4_f1"}
    rec4 = _write_run(runs["4obj"], ["f1", "f2", "f3", "f4"], f4, c4, rng)
    f1 = np.array([[-1.0], [-5.0], [-7.0], [-2.0]])
    _write_run(runs["1obj_f2"], ["f2"], f1, np.array([-1, -1, 1.0, -1]), rng)
    f2 = np.array([[-1, -4], [-2, -3], [-3, -2], [-1, -1], [-4, -1.0]])
    _write_run(runs["2obj_f4_f1"], ["f4", "f1"], f2, -np.ones(5), rng)
    sets = studies.extract_design_sets(runs, random_4obj=10, elites_per_objective=2,
                                       random_2obj=3)
    assert sorted(sets) == sorted(["4obj_random", "4obj_elites_f1", "4obj_elites_f2",
                                   "4obj_elites_f3", "4obj_elites_f4", "1obj_f2_best",
                                   "2obj_f4_f1_random"])
    assert sets["4obj_random"]["rows"] == [0, 1, 2, 3, 4]  # the distinct feasible front
    assert sets["4obj_elites_f3"]["rows"] == [2, 4]  # row 5 is a clone of 4
    np.testing.assert_array_equal(sets["4obj_elites_f3"]["nodes"], rec4["nodes"][[2, 4]])
    assert sets["1obj_f2_best"]["rows"] == [1]  # row 2 is better but infeasible
    two = sets["2obj_f4_f1_random"]["rows"]
    assert len(two) == 3 and set(two) <= {0, 1, 2, 4}  # row 3 is dominated
    again = studies.extract_design_sets(runs, random_4obj=10, elites_per_objective=2,
                                        random_2obj=3)
    assert again["2obj_f4_f1_random"]["rows"] == two  # seeded


def test_unseen_objects_are_simple_polygons_clear_of_every_design():
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task

    config = config_lib.load(ROOT / "configs" / "grasp_small.toml")
    task = make_task(config)
    f1 = config.scenario[0]
    for name, vertices in studies.UNSEEN.items():
        spec = studies.polygon_scenario(f1, name, vertices, f1.object_x, f1.object_y)
        outline = shapely.Polygon(np.asarray(spec.vertices) + [spec.object_x, spec.object_y])
        assert outline.is_valid and outline.area > 50, name
        assert outline.convex_hull.area > 1.05 * outline.area, name  # concave
        g = config.grasp
        assert shapely.box(g.x0, g.y0, g.x0 + g.width, g.y0 + g.height).contains(outline)
        # Inside the large disc: every design that keeps clear of it keeps clear of these.
        assert task.region.intersection(outline).area == 0, name


def test_a_moved_object_that_cuts_a_design_is_a_status_not_a_crash():
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import reference_finger

    config = config_lib.load(ROOT / "configs" / "grasp_small.toml",
                             ["scenario.f1.close_steps=1", "scenario.f1.pull_steps=1"])
    task = make_task(config)
    finger = reference_finger(task)
    empty_alive = np.arange(task.space.n_max)[None] < task.space.n_fixed
    nodes = np.concatenate([finger.nodes, finger.nodes])
    alive = np.concatenate([finger.alive, empty_alive])
    rho = studies.design_densities_for(task, nodes, alive)
    f1 = studies.moved(config.scenario[0], 10.0)  # the disc now covers the finger's tip
    values, status = studies.evaluate(config, f1, rho)
    assert status.tolist() == [studies.INTERSECTING, 0]
    assert values.tolist() == [0.0, 0.0]


def test_grid_summary_best_per_run_and_figures(tmp_path):
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime.config import default_scenarios
    from pdns_jax.tasks import make_task

    rng = np.random.default_rng(2)
    offsets = [-10.0, 0.0, 10.0]
    names = ["4obj_random", "4obj_elites_f1", "2obj_f4_f1_random", "1obj_f1_best"]
    runs = ["4obj", "4obj", "2obj_f4_f1", "1obj_f1"]
    sets = {}
    for name, run, n in zip(names, runs, (5, 2, 3, 1), strict=True):
        values = -rng.uniform(0, 1, (n, 4, 3))
        status = np.zeros((n, 4, 3), int)
        sets[name] = {"run": run, "label": name, "values": values.tolist(),
                      "status": status.tolist()}
    sets["4obj_elites_f1"]["values"][1][0] = [-5.0, -6.0, -7.0]  # the best 4obj design on f1
    sets["4obj_random"]["status"][0][2][1] = studies.INTERSECTING
    sets["4obj_random"]["values"][0][2][1] = 0.0
    result = {"offsets": offsets, "scenarios": ["f1", "f2", "f3", "f4"], "sets": sets}
    s = studies.summarise(sets["4obj_random"]["values"], sets["4obj_random"]["status"])
    assert s["intersecting"][2] == [0, 1, 0] and s["failed"][2] == [0, 0, 0]
    np.testing.assert_allclose(s["mean"], np.mean(sets["4obj_random"]["values"], 0))
    best = studies.best_per_run(result)
    assert sorted(best) == ["1obj_f1", "2obj_f4_f1", "4obj"]
    assert best["4obj"]["f1"] == {"set": "4obj_elites_f1", "index": 1, "score": -6.0,
                                  "values": [-5.0, -6.0, -7.0], "intersecting": 0}
    studies.plot_grid(result, tmp_path / "grid.png")
    studies.plot_unseen_scores(best, tmp_path / "bars.png")
    config = config_lib.load(ROOT / "configs" / "grasp_small.toml")
    f1 = default_scenarios()[0]
    specs = [studies.polygon_scenario(f1, n, v, 28.0, -18.0) for n, v in studies.UNSEEN.items()]
    studies.plot_unseen_objects(make_task(config), specs, offsets, tmp_path / "objects.png")
    for png in ("grid.png", "bars.png", "objects.png"):
        assert (tmp_path / png).stat().st_size > 10000

"""The grasp task: scenes from the config, the reference finger in all four scenarios,
objectives, failures and the volume constraint, batch-order invariance."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely

from fem_jax.newton import NewtonStatus
from pdns_jax.design.genotype import Population
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.config import ConfigError
from pdns_jax.tasks import make_task
from pdns_jax.tasks.grasp import chain_design, polygon_outline, reference_finger

# 1 mm elements, short load paths, coarse soft objects: the same scenes at test cost.
SMALL = {"task": {"name": "grasp", "nelx": 50, "nely": 26},
         "genotype": {"n_max": 48, "th_max": 3.0},
         "grasp": {"soft_radial": 6, "newton_rtol": 1e-6}}
STEPS = {"f1": (3, 4), "f2": (3, 4), "f3": (3, 5), "f4": (3, 6)}


def small_config(**sections):
    data = {k: dict(v) for k, v in SMALL.items()}
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    config = config_lib.from_dict(data)
    for s in config.scenario:
        s.close_steps, s.pull_steps = STEPS[s.name]
    return config


def _concat(*pops):
    return Population(jnp.concatenate([p.nodes for p in pops]),
                      jnp.concatenate([p.alive for p in pops]))


@pytest.fixture(scope="module")
def task():
    return make_task(small_config())


@pytest.fixture(scope="module")
def designs(task):
    """Reference finger, a finger that never reaches any object (a link from S up to F along
    the base), and the reference finger made thicker than the volume limit allows."""
    ref = reference_finger(task)
    sp = task.space
    idle = chain_design(sp, [([(0.0, -6.0), (2.0, -2.0), (2.0, 4.0), (0.0, 8.0)], 0.6)], 3.0)
    heavy = ref._replace(nodes=ref.nodes.at[0, sp.n_fixed:, 3].set(1.0))
    return _concat(ref, idle, heavy)


@pytest.fixture(scope="module")
def evaluated(task, designs):
    evaluate = jax.jit(task.evaluate)
    return evaluate, jax.tree_util.tree_map(np.asarray, evaluate(designs))


def test_reference_finger_grasps_every_object(task, evaluated):
    """Non-zero pull force in each scenario, finite objectives of the expected sign, no
    failure, nothing interpenetrating at any step."""
    _, ev = evaluated
    assert ev.status[0] == 0 and np.all(ev.extras["status"][0] == 0)
    f = ev.objectives[0]
    assert np.all(np.isfinite(f)), f
    assert f[0] < 0 and f[3] < 0  # -int A ds and -int F ds
    for sc in task.scenarios:
        h = ev.extras["histories"][sc.name]
        assert h["pull_force"][0].max() > 0.02, (sc.name, h["pull_force"][0])
        assert np.all(h["min_distance"][0] > 0), sc.name
    for j in (1, 2):  # energy_pull: a held soft object, not crushed
        h = ev.extras["histories"][task.scenarios[j].name]
        assert h["object_energy"][0].max() > 0
        assert f[j] < 0, f
    assert ev.constraints[0] <= 0


def test_idle_finger_scores_zero_and_is_dominated(evaluated):
    """No force on the object: the pads' reactions cancel (to the Newton tolerance, 1e-6 of
    the pad forces); pull force, contact area, object energy and objectives are exactly 0."""
    _, ev = evaluated
    assert np.all(ev.extras["status"][1] == 0)
    for h in ev.extras["histories"].values():
        pad_force = np.abs(h["reactions"][1]).max()
        assert pad_force > 1e-3  # the link is stretched by the closure
        assert abs(h["reactions"][1][..., 0].sum(-1)).max() < 1e-4 * pad_force
        np.testing.assert_array_equal(h["contact_force"][1], 0.0)
        np.testing.assert_array_equal(h["pull_force"][1], 0.0)
        np.testing.assert_array_equal(h["contact_area"][1], 0.0)
        np.testing.assert_array_equal(h["object_energy"][1], 0.0)
    np.testing.assert_array_equal(ev.objectives[1], 0.0)
    assert not np.signbit(ev.objectives[1]).any()
    assert ev.constraints[1] <= 0
    ref, idle = ev.objectives[0], ev.objectives[1]
    assert np.all(ref <= idle) and np.any(ref < idle)


def test_hypervolume_counts_fingers_that_hold_some_objects(task, evaluated):
    """Against the fixed reference (+1 in every objective): a finger that holds nothing has
    hypervolume 1; the reference finger adds its scores; a finger that holds only the large
    rigid disc still counts."""
    _, ev = evaluated
    reference = task.hv_reference
    idle, finger = ev.objectives[1:2], ev.objectives[0:1]
    assert reference(idle, np.zeros(1)) == pytest.approx(1.0)
    assert reference(finger, np.zeros(1)) == pytest.approx(np.prod(1.0 - finger[0]))
    partial = np.array([[finger[0, 0], 0.0, 0.0, 0.0]])
    assert reference(partial, np.zeros(1)) == pytest.approx(1.0 - finger[0, 0])
    assert 1.0 - finger[0, 0] > 1.0


def test_over_the_volume_limit_is_infeasible(task, designs, evaluated):
    """The constraint is V - V_max for a linked design whose simulations converged, and for a
    linked design over the volume limit, which is not simulated (its objectives are 0)."""
    _, ev = evaluated
    rho = jax.vmap(lambda n, a: task.design(n, a)[1])(designs.nodes, designs.alive)
    volume = np.asarray(rho).mean(axis=(1, 2))
    assert volume[2] > task.volume_limit > volume[0]
    np.testing.assert_allclose(ev.constraints, volume - task.volume_limit, rtol=1e-12)
    assert np.all(ev.extras["status"][2] == NewtonStatus.NOT_SIMULATED)
    assert int(ev.status[2]) == NewtonStatus.NOT_SIMULATED
    np.testing.assert_array_equal(ev.objectives[2], 0.0)
    assert np.all(ev.extras["status"][:2] == 0)
    for sc in task.scenarios:
        assert np.all(ev.extras["histories"][sc.name]["iterations"][2] == 0)


def test_objectives_do_not_depend_on_batch_order(designs, evaluated):
    evaluate, ev = evaluated
    order = np.array([2, 0, 1])
    shuffled = jax.tree_util.tree_map(lambda x: x[order], designs)
    again = jax.tree_util.tree_map(np.asarray, evaluate(shuffled))
    np.testing.assert_array_equal(again.objectives, ev.objectives[order])
    np.testing.assert_array_equal(again.constraints, ev.constraints[order])
    np.testing.assert_array_equal(again.extras["status"], ev.extras["status"][order])


def test_islands_are_not_simulated_and_batch_size_changes_nothing(task, designs):
    """The reference finger with an island (a block of material 2.6 mm from it, as clipping to
    the admissible region leaves) has the reference finger's body and, simulated in a batch
    of two, its objective and histories bit for bit; the reference finger alone (a batch of
    one) gives them too."""
    rho = jnp.asarray(task.design(designs.nodes[0], designs.alive[0])[1])
    island = rho.at[19:21, 10:14].set(1.0)  # x 10-14 mm, y 1-3 mm
    assert float(rho[17:23, 8:16].max()) == 0.0
    np.testing.assert_array_equal(task.body(island), rho)
    np.testing.assert_array_equal(task.body(rho), rho)  # the reference finger is connected
    sim = jax.jit(lambda r: task.simulate(r, task.scenarios[0]))
    pair = jax.tree_util.tree_map(np.asarray, sim(jnp.stack([rho, island])))
    alone = jax.tree_util.tree_map(np.asarray, sim(rho[None]))
    value, status, history = pair
    assert np.all(status == 0) and value[0] < 0
    for batch in (jax.tree_util.tree_map(lambda x: x[1:], pair), alone):
        for a, b in zip(jax.tree_util.tree_leaves(batch),
                        jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[:1], pair)),
                        strict=True):
            np.testing.assert_array_equal(a, b)


def test_failed_simulation_gets_its_status_and_the_worst_treatment(task):
    """A Newton budget of 2 iterations cannot follow the closure: BUDGET_EXHAUSTED, finite
    objectives no better than holding nothing, infeasible."""
    config = small_config()
    config.scenario = [dataclasses.replace(config.scenario[0], newton_iters=2)]
    failing = make_task(config)
    ev = jax.jit(failing.evaluate)(reference_finger(failing))
    assert int(ev.status[0]) == 1 and int(ev.extras["status"][0, 0]) == 1
    assert np.all(np.isfinite(np.asarray(ev.objectives))) and float(ev.objectives[0, 0]) >= 0
    assert float(ev.constraints[0]) >= 1.0


@pytest.mark.parametrize("sections, message", [
    ({"scenario": [{"name": "f1", "object": "cube"}]}, "scenario[0].object: must be one of"),
    ({"scenario": [{"name": "f1", "object_x": 200.0}]}, "lies outside the domain"),
    ({"scenario": [{"name": "f1", "delta_x": -1.0}]}, "scenario[0].delta_x: must be >= 0"),
    ({"scenario": [{"name": "f1", "diameter": 120.0, "object_y": 0.0}]},
     "admissible region"),
    ({"scenario": [{"name": "f1", "self_contact": True, "contact": False}]},
     "self-contact needs contact = true"),
    ({"scenario": [{"name": "f1", "step_levels": 2, "inertia": True}]},
     "scenario[0] (f1).step_levels: adaptive load stepping is quasi-static only"),
    ({"scenario": [{"name": "f1", "step_levels": 13}]}, "scenario[0].step_levels: must be <="),
    ({"scenario": [{"name": "f1", "step_rtol": 0.0}]}, "scenario[0].step_rtol: must be >"),
    ({"scenario": [{"name": "f1", "soft": True, "object_y": -10.0}]}, "symmetry plane"),
    ({"scenario": [{"name": "a"}, {"name": "a"}]}, "is used twice"),
    ({"scenario": [{"name": "f1", "colour": 1}]}, "scenario[0].colour: unknown key"),
    ({"grasp": {"sliding_y": -17.9}}, "boundary node sliding"),
    ({"algorithm": {"gradient_steps": 2}}, "only available for the structural tasks"),
    ({"scenario": [{"name": "f1", "object": "polygon", "vertices": [[0, 0], [1, 0]]}]},
     "scenario[0] (f1).vertices: a polygon needs at least 3 vertices, got 2"),
    ({"scenario": [{"name": "f1", "object": "polygon",
                    "vertices": [[0, 0], [4, 4], [4, 0], [0, 4]]}]}, "simple polygon"),
    ({"scenario": [{"name": "f1", "object": "polygon", "vertices": [[0, 0], [4, 0], [0, 4]],
                    "soft": True}]}, "polygon objects are rigid"),
    ({"scenario": [{"name": "f1", "object": "polygon", "vertices": [[0, 0], [4, 0], [0, 4]],
                    "object_x": 300.0}]}, "the polygon (bounds"),
    ({"scenario": [{"name": "f1", "vertices": [[0, 0], [4, 0], [0, 4]]}]},
     "only a polygon object has vertices"),
    ({"scenario": [{"name": "f1", "object": "polygon", "vertices": [[0, 0], [4, "a"]]}]},
     "must be a list of [x, y] number pairs"),
    ({"grasp": {"keep_out": [[28.0, -18.0]]}},
     "grasp.keep_out: must be a list of [x, y, diameter] number triples"),
    ({"grasp": {"keep_out": [[28.0, -18.0, 0.0]]}}, "every diameter must be > 0"),
    ({"grasp": {"keep_out": [[0.0, 8.0, 3.0]]}}, "boundary node fixed"),
])
def test_bad_scenes_are_one_clear_line(sections, message):
    with pytest.raises(ConfigError, match=None) as err:
        data = {k: dict(v) for k, v in SMALL.items()}
        for k, v in sections.items():
            data[k] = v if k == "scenario" else dict(data.get(k, {}), **v)
        make_task(config_lib.from_dict(data))
    assert message in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_self_contact_flag_reaches_its_scene():
    """``scenario.<name>.self_contact`` switches the body's self-contact on in that scene
    (rigid or soft) only; off by default."""
    assert not any(sc.scene.contact.self_contact for sc in make_task(small_config()).scenarios)
    for name in ("f1", "f2"):  # the rigid disc, the soft disc
        config = small_config()
        next(s for s in config.scenario if s.name == name).self_contact = True
        on = {sc.name: sc.scene.contact.self_contact for sc in make_task(config).scenarios}
        assert on == {s: s == name for s in ("f1", "f2", "f3", "f4")}


def test_cover_penal_is_the_stiffness_exponent_of_partly_covered_elements():
    """``grasp.cover_penal`` p reaches every scene: an element covered by a fraction rho of
    material has stiffness E rho^p (p = 3 by default); at or below the void threshold, the
    floor."""
    rho = jnp.array([0.0, 0.01, 0.0101, 0.25, 0.5, 0.99, 1.0])
    for p in (1.0, 2.0, 3.0, 4.5):
        config = small_config() if p == 3.0 else small_config(grasp={"cover_penal": p})
        voids = {sc.scene.void for sc in make_task(config).scenarios}
        assert len(voids) == 1
        (void,) = voids
        e_min = void.e_min
        expect = np.where(rho > void.node_threshold, e_min + (1 - e_min) * rho**p, e_min)
        np.testing.assert_allclose(np.asarray(void.stiffness(rho)), expect, rtol=1e-12)


def test_keep_out_discs_leave_the_region_like_objects():
    """A run on the pin alone that keeps out of the large disc evolves in the same region as
    the run on all four objects."""
    full = make_task(small_config())
    pin = small_config()
    pin.scenario = [s for s in pin.scenario if s.name == "f4"]
    alone = make_task(pin)
    pin.grasp.keep_out = [[28.0, -18.0, 35.0]]
    kept = make_task(pin)
    assert alone.region.area > full.region.area + 100
    assert kept.region.symmetric_difference(full.region).area < 1e-9


def test_scenario_override_from_the_command_line(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[task]\nname = "grasp"\n')
    config = config_lib.load(path, ["scenario.f3.delta_x=12", "scenario.f1.soft=true"])
    by_name = {s.name: s for s in config.scenario}
    assert by_name["f3"].delta_x == 12.0 and by_name["f1"].soft
    with pytest.raises(ConfigError, match="no scenario named 'f9'"):
        config_lib.load(path, ["scenario.f9.delta_x=1"])


CLI_CONFIG = """
[task]
name = "grasp"
nelx = 25
nely = 13
[grasp]
soft_radial = 4
[genotype]
n_max = 16
n_init = 10
th_max = 3.0
[algorithm]
pop_size = 4
n_offspring = 4
[budget]
generations = 2
[run]
checkpoint_every = 1
progress = false
[[scenario]]
name = "f1"
close_steps = 2
pull_steps = 2
[[scenario]]
name = "f4"
object_x = 37.0
diameter = 10.0
delta_x = 16.0
objective = "pull"
close_steps = 2
pull_steps = 2
step_levels = 2
step_rows = 2
"""


def test_grasp_run_through_the_cli_writes_plots_and_resumes_bit_identically(tmp_path,
                                                                            monkeypatch):
    """Two generations through ``python -m pdns_jax.run`` (f4 with adaptive steps): results
    with per-scenario histories of the front, checkpoints, plots with grasp frames; one
    generation, then a resume, gives the same records bit for bit; the report draws the
    elites' frames from the states the plots recorded."""
    from pdns_jax.analysis import scene_plot
    from pdns_jax.analysis.report import write_report
    from pdns_jax.run import main, run
    from pdns_jax.runtime.checkpoint import Checkpointer
    from pdns_jax.runtime.config import load as config_load
    from pdns_jax.runtime.results import load

    path = tmp_path / "grasp.toml"
    path.write_text(CLI_CONFIG)
    out = tmp_path / "straight"
    assert main(["--config", str(path), "--out", str(out)]) == 0
    res = load(out)
    front = res["front"]
    assert len(res["generations"]) == 3 and front is not None
    n_front = front["objectives"].shape[0]
    assert front["objectives"].shape == (n_front, 2) and n_front >= 1
    assert list(front["mesh"]["objective_names"]) == ["f1", "f4"]
    assert front["extras"]["status"].shape == (n_front, 2)
    hist = front["extras"]["histories"]["f4"]  # adaptive steps: 2 rows per step at most
    assert hist["pull_force"].shape == (n_front, 8)
    assert hist["reactions"].shape == (n_front, 8, 2, 2)
    t = hist["t"]
    assert np.all(np.diff(t, axis=1) >= 0) and np.all(t[:, -1] == 4.0)
    assert np.all(np.isin([1.0, 2.0, 3.0, 4.0], t[0]))  # every step ends a row
    np.testing.assert_array_equal(front["extras"]["histories"]["f1"]["t"][0], [1, 2, 3, 4])
    ckpt = Checkpointer(out / "checkpoints")
    assert ckpt.latest() == 2
    ckpt.close()
    plots = {p.name for p in (out / "plots").iterdir()}
    assert {"progress.png", "front.png", "gallery.png"} <= plots
    assert any(name.startswith("frames_best_") for name in plots), plots
    n_framed = sum(name.startswith("frames_best_") for name in plots)
    assert len(list((out / "frame_states").glob("*.npz"))) == 2 * n_framed  # two scenarios

    def no_simulation(*args):
        raise AssertionError("the report simulated an elite the plots had recorded")

    monkeypatch.setattr(scene_plot, "record_simulation", no_simulation)
    page = write_report(out).read_text()  # the elites' frames from the plots' states
    assert page.count('alt="grasp frames of design') == n_framed
    monkeypatch.undo()

    resumed = tmp_path / "resumed"
    run(config_load(path), resumed, stop_after=1)  # as if interrupted after generation 1
    assert main(["--config", str(path), "--out", str(resumed), "--resume"]) == 0
    a, b = load(out), load(resumed)
    for ga, gb in zip(a["generations"], b["generations"], strict=True):
        for key in ("nodes", "alive", "objectives", "constraints", "fitness", "status"):
            np.testing.assert_array_equal(ga[key], gb[key])
    for name in ("f1", "f4"):
        np.testing.assert_array_equal(a["front"]["extras"]["histories"][name]["pull_force"],
                                      b["front"]["extras"]["histories"][name]["pull_force"])


def test_polygon_object_pulls_like_the_disc_it_approximates():
    """The large rigid disc (f1) against a rigid 64-gon of its upper half, vertices at
    r (1 + (1 - cos(pi/64))/2) so that the facets straddle the circle (closed below the
    symmetry plane): the reference finger's pull force agrees to 5 % in every pull step, and so
    does its contact area integrated over the pull (the f1 objective; measured 0.2 %)."""
    config = small_config()
    disc = config.scenario[0]
    n, r = 64, 0.5 * disc.diameter
    rv = r * (1 + (1 - np.cos(np.pi / n)) / 2)
    arc = [[float(rv * np.cos(t)), float(rv * np.sin(t))] for t in np.linspace(0, np.pi, n + 1)]
    polygon = dataclasses.replace(disc, name="p1", object="polygon",
                                  vertices=arc + [[-rv, -2.0], [rv, -2.0]])
    config.scenario = [disc, polygon]
    task = make_task(config)
    keep_out = shapely.Polygon(polygon_outline(polygon)).buffer(config.grasp.clearance)
    assert task.region.intersection(keep_out).area < 1e-9  # no material starts in the object
    ev = jax.tree_util.tree_map(np.asarray, jax.jit(task.evaluate)(reference_finger(task)))
    assert np.all(ev.extras["status"] == 0)
    pull = slice(disc.close_steps, None)
    f_disc = ev.extras["histories"]["f1"]["pull_force"][0, pull]
    f_poly = ev.extras["histories"]["p1"]["pull_force"][0, pull]
    assert f_disc.min() > 0.1
    np.testing.assert_allclose(f_poly, f_disc, rtol=0.05)
    assert np.all(ev.extras["histories"]["p1"]["min_distance"][0] > 0)
    a_disc, a_poly = ev.objectives[0]
    assert a_disc < -300
    assert a_poly == pytest.approx(a_disc, rel=0.02)


def test_adaptive_steps_reach_the_fine_step_objective_on_the_reference_finger():
    """The pin (f4, a pull force integral with a ride-over event): the reference finger's
    objective with adaptive substeps on the coarse path equals that of 16x finer uniform steps
    within 2 % (measured -0.292 against -0.292, 0.06 %), where the coarse uniform path is off
    by more than 30 % (-0.089, 70 %); every step of the path ends a row."""
    def f4_task(close, pull, **adaptive):
        config = small_config()
        config.scenario = [dataclasses.replace(config.scenario[3], close_steps=close,
                                               pull_steps=pull, **adaptive)]
        return make_task(config)

    values = {}
    for name, task_ in (("coarse", f4_task(3, 6)), ("fine", f4_task(48, 96)),
                        ("adaptive", f4_task(3, 6, step_levels=4, step_rtol=0.05,
                                             step_rows=8))):
        rho = task_.design(*(x[0] for x in reference_finger(task_)))[1]
        value, status, history = jax.jit(lambda r, t=task_: t.simulate(r[None],
                                                                       t.scenarios[0]))(rho)
        assert int(status[0]) == 0
        values[name] = float(value[0])
        if name == "adaptive":
            t = np.asarray(history["t"][0])
            assert np.all(np.isin(np.arange(1.0, 10.0), t)) and t[-1] == 9.0
            assert 9 < np.count_nonzero(np.diff(t)) + 1 < 72
    fine = values["fine"]
    assert fine < -0.1
    assert abs(values["adaptive"] / fine - 1) < 0.02, values
    assert abs(values["coarse"] / fine - 1) > 0.3, values

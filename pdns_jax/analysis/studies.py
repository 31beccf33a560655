"""The paper's robustness study (section "Robustness to perturbations"): design sets drawn from
finished runs, evaluated under object-position perturbations and on unseen objects.

Host code around the batched, jitted simulations of :mod:`pdns_jax.tasks.grasp`. A design is
always rasterised by the task of the run that evolved it (its own admissible region), then
simulated in a test scenario built on the same mesh: the four scenarios of a reference
configuration with the object moved along x, or an unseen rigid polygon. A moved object that
cuts a design's material is not simulated: the status is ``START_INTERSECTING`` and the score
0, that of a finger that holds nothing (it cannot close around an object that is where its
material is); the grid reports how many designs that hit.

Design sets (the paper's list; sizes are arguments): a random sample of the 4-objective
front, the ``k`` best designs of the 4-objective run per objective (elites), a random sample
of each 2-objective front, and the best design of each 1-objective run. Samples are drawn
among distinct designs (clones count once) with a fixed seed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from fem_jax.newton import NewtonStatus
from pdns_jax.analysis.analyse import elites, feasible_population, nondominated
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.results import load, load_attrs
from pdns_jax.tasks import make_task
from pdns_jax.tasks.grasp import build_scenario

INTERSECTING = int(NewtonStatus.START_INTERSECTING)


def run_config(run_dir) -> config_lib.Config:
    """The configuration stored in a run folder's results."""
    path = Path(run_dir)
    attrs = load_attrs(path / "results.h5" if path.is_dir() else path)
    return config_lib.from_results_attrs(attrs)


def _last_feasible(run_dir):
    res = load(run_dir)
    if not res["generations"]:
        raise ValueError(f"{run_dir}: no generation logged yet")
    last = res["generations"][-1]
    ok = np.nonzero(feasible_population(last))[0]
    if ok.size == 0:
        raise ValueError(f"{run_dir}: the last logged generation holds no feasible design")
    return last, ok


def _distinct(f: np.ndarray, rows: np.ndarray) -> np.ndarray:
    return rows[np.sort(np.unique(f[rows], axis=0, return_index=True)[1])]


def _pick(last, rows, run: str, label: str) -> dict:
    return {"run": run, "label": label, "rows": [int(i) for i in rows],
            "nodes": np.asarray(last["nodes"])[rows], "alive": np.asarray(last["alive"])[rows],
            "objectives": np.asarray(last["objectives"])[rows]}


def extract_design_sets(runs: dict, *, random_4obj: int, elites_per_objective: int,
                        random_2obj: int, seed: int = 0) -> dict:
    """The design sets of the study from finished runs.

    ``runs``: ``{"4obj": dir, "1obj_f1": dir, ..., "2obj_f4_f1": dir, ...}`` (any subset).
    Returns ``{set_name: {"run", "label", "rows" (rows of the run's last logged generation),
    "nodes" [n, n_max, 4], "alive" [n, n_max], "objectives" [n, m]}}`` with names
    ``4obj_random``, ``4obj_elites_<f>``, ``2obj_<f>_<g>_random`` and ``1obj_<f>_best``.
    """
    rng = np.random.default_rng(seed)
    sets = {}
    for run, path in runs.items():
        last, ok = _last_feasible(path)
        f = np.asarray(last["objectives"], float)
        names = [s.name for s in run_config(path).scenario]
        front = _distinct(f, ok[nondominated(f[ok])])
        if run == "4obj":
            take = rng.choice(front, min(random_4obj, len(front)), replace=False)
            sets["4obj_random"] = _pick(last, np.sort(take), run, "4-obj front, random")
            for name, rows in zip(names, elites(f[ok], elites_per_objective), strict=True):
                sets[f"4obj_elites_{name}"] = _pick(last, ok[rows], run,
                                                    f"4-obj elites {name}")
        elif run.startswith("2obj"):
            take = rng.choice(front, min(random_2obj, len(front)), replace=False)
            sets[f"{run}_random"] = _pick(last, np.sort(take), run,
                                          f"2-obj {'+'.join(names)}, random")
        elif run.startswith("1obj"):
            best = ok[[int(np.argmin(f[ok, 0]))]]
            sets[f"{run}_best"] = _pick(last, best, run, f"1-obj {names[0]}, best")
        else:
            raise ValueError(f"unknown run kind {run!r} (4obj, 1obj_<f>, 2obj_<f>_<g>)")
    return sets


def design_densities(run_dir, nodes, alive) -> np.ndarray:
    """``[B, nely, nelx]`` densities of designs rasterised by their run's task."""
    return design_densities_for(make_task(run_config(run_dir)), nodes, alive)


def design_densities_for(task, nodes, alive) -> np.ndarray:
    """``[B, nely, nelx]`` densities of designs ``nodes [B, n_max, 4]``, ``alive [B, n_max]``
    rasterised by ``task``."""
    rho = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))(jnp.asarray(nodes),
                                                               jnp.asarray(alive))
    return np.asarray(rho)


def moved(spec, dx: float):
    """Scenario ``spec`` (:class:`pdns_jax.runtime.config.ScenarioConfig`) with its object moved by
    ``dx`` mm along x."""
    return dataclasses.replace(spec, object_x=spec.object_x + dx)


def polygon_scenario(base_spec, name: str, vertices, x: float, y: float):
    """A rigid polygon scenario on the set-up of ``base_spec`` (steps, pull stroke, friction,
    objective): ``vertices`` relative to ``(x, y)`` (mm)."""
    return dataclasses.replace(base_spec, name=name, object="polygon", soft=False,
                               vertices=[list(map(float, v)) for v in vertices],
                               object_x=float(x), object_y=float(y))


def evaluate(config, spec, rho: np.ndarray):
    """Objective ``[B]`` and status ``[B]`` of densities ``rho [B, nely, nelx]`` in scenario
    ``spec`` on the mesh and set-up of ``config`` (the 4-objective study's configuration)."""
    task = make_task(config)
    scene = task.scenarios[0].scene
    scenario = build_scenario(spec, config.grasp, task.mesh, scene.material,
                              scene.material_elements)
    value, status, _ = jax.jit(lambda r: task.simulate(r, scenario))(jnp.asarray(rho))
    return np.asarray(value), np.asarray(status)


def evaluate_sets(config, sets: dict, rho: dict, specs, offsets, progress=None) -> dict:
    """Every design of ``sets`` in each scenario of ``specs`` with its object moved by each of
    ``offsets`` (mm), one batched simulation per (scenario, offset) over the distinct designs.

    ``rho``: ``{set_name: [n, nely, nelx]}``. Returns ``{"offsets", "scenarios",
    "sets": {set_name: {"run", "label", "values" [n, S, P], "status" [n, S, P]}}}`` (lists).
    """
    names = list(sets)
    stacked = np.concatenate([rho[n] for n in names])
    unique, inverse = np.unique(stacked.reshape(len(stacked), -1), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    unique = unique.reshape(-1, *stacked.shape[1:])
    values = np.zeros((len(unique), len(specs), len(offsets)))
    status = np.zeros((len(unique), len(specs), len(offsets)), np.int32)
    for s, spec in enumerate(specs):
        for p, dx in enumerate(offsets):
            values[:, s, p], status[:, s, p] = evaluate(config, moved(spec, dx), unique)
            if progress:
                progress(spec.name, dx, values[:, s, p], status[:, s, p])
    out, start = {}, 0
    for n in names:
        rows = inverse[start:start + len(rho[n])]
        start += len(rho[n])
        out[n] = {"run": sets[n]["run"], "label": sets[n]["label"],
                  "values": values[rows].tolist(), "status": status[rows].tolist()}
    return {"offsets": [float(d) for d in offsets], "scenarios": [s.name for s in specs],
            "sets": out}


def summarise(values, status) -> dict:
    """Mean and standard deviation over designs (axis 0) of ``values [n, ...]``, and the number
    of intersecting starts."""
    v = np.asarray(values, float)
    st = np.asarray(status)
    return {"mean": v.mean(0).tolist(), "std": v.std(0).tolist(),
            "intersecting": (st == INTERSECTING).sum(0).tolist(),
            "failed": ((st != 0) & (st != INTERSECTING)).sum(0).tolist()}


# Unseen objects (the paper's "concave column" and "coral-like structure"), vertices in mm
# relative to their reference point on the symmetry plane (y = 0 is the plane).
CONCAVE_COLUMN = np.array([  # a 16 mm wide, 14 mm tall column, V-notch 5 mm deep at the top
    [-8.0, 0.0], [8.0, 0.0], [8.0, 14.0], [3.0, 14.0], [0.0, 9.0], [-3.0, 14.0], [-8.0, 14.0]])


def coral_outline(width: float = 2.4) -> np.ndarray:
    """A branching coral-like outline: a trunk from the plane forking into three branches,
    each ``width`` mm thick with rounded tips (a Shapely buffer of the skeleton), ``[n, 2]``."""
    skeleton = shapely.MultiLineString([
        [(0.0, 0.0), (0.0, 5.0)],
        [(0.0, 5.0), (-6.0, 10.0), (-8.0, 14.0)],
        [(-6.0, 10.0), (-3.0, 13.5)],
        [(0.0, 5.0), (1.0, 12.0)],
        [(0.0, 5.0), (6.0, 9.0), (8.5, 12.5)],
    ])
    shape = skeleton.buffer(0.5 * width, quad_segs=3).union(
        shapely.box(-3.0, 0.0, 3.0, 1.5))  # a foot on the plane
    shape = shape.intersection(shapely.box(-20.0, 0.0, 20.0, 20.0)).simplify(0.05)
    return np.asarray(shape.exterior.coords)[:-1]


UNSEEN = {"concave_column": CONCAVE_COLUMN, "coral": coral_outline()}


def save_sets(path, sets: dict) -> None:
    """Write design sets to an HDF5 file (one group per set)."""
    import h5py

    with h5py.File(path, "w") as f:
        for name, s in sets.items():
            g = f.create_group(name)
            g.attrs.update(run=s["run"], label=s["label"], rows=np.asarray(s["rows"], int))
            for k in ("nodes", "alive", "objectives"):
                g.create_dataset(k, data=np.asarray(s[k]))


def load_sets(path) -> dict:
    """Design sets written by :func:`save_sets`, in the order written."""
    import h5py

    with h5py.File(path, "r") as f:
        return {name: {"run": str(g.attrs["run"]), "label": str(g.attrs["label"]),
                       "rows": g.attrs["rows"].tolist(),
                       **{k: g[k][()] for k in ("nodes", "alive", "objectives")}}
                for name, g in f.items()}


def _columns(set_names, objective: str) -> list[tuple[str, str, str]]:
    """(set, line style, colour) of the grid column of training objective ``objective``: one
    colour per kind of set, and per 2-objective run."""
    two = sorted(n for n in set_names if n.startswith("2obj"))
    out = [(f"4obj_elites_{objective}", "-", "C0")]
    out += [(n, "--", f"C{1 + k}") for k, n in enumerate(two) if objective in n.split("_")]
    out += [(f"1obj_{objective}_best", ":", "C4")]
    return [line for line in out if line[0] in set_names]


def plot_grid(result: dict, path, objectives=("f1", "f2", "f3", "f4")) -> None:
    """The paper's Fig. "grid": rows = test scenario, columns = training objective; mean and
    standard deviation (shaded) of each design set against the object's offset; the random
    4-objective front sample in grey and, when present, the ``reference_finger`` set in black
    (dash-dotted) in every panel; solid / dashed / dotted: 4- / 2- / 1-objective sets; diagonal
    panels shaded; an x marks an offset at which some designs of the set start inside the
    moved object (scored 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.asarray(result["offsets"])
    tests = result["scenarios"]
    sets = result["sets"]
    fig, axes = plt.subplots(len(tests), len(objectives), figsize=(3.2 * len(objectives),
                             2.5 * len(tests)), sharex=True, squeeze=False)
    for r, test in enumerate(tests):
        for c, objective in enumerate(objectives):
            ax = axes[r, c]
            if test == objective:
                ax.set_facecolor("0.93")
            lines = [line for line in (("4obj_random", "-", "0.55"),
                                       ("reference_finger", "-.", "k")) if line[0] in sets]
            lines += _columns(sets, objective)
            for name, ls, color in lines:
                v = np.asarray(sets[name]["values"], float)[:, r, :]
                hit = (np.asarray(sets[name]["status"])[:, r, :] == INTERSECTING).any(0)
                mean, std = v.mean(0), v.std(0)
                label = name.replace("_", " ")
                ax.plot(x, mean, ls=ls, color=color, marker=".", label=label)
                ax.plot(x[hit], mean[hit], ls="none", marker="x", ms=7, color=color)
                ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.15, lw=0)
            if r == 0:
                ax.set_title(f"trained on {objective}")
            if c == 0:
                ax.set_ylabel(f"test {test}")
            if r == len(tests) - 1:
                ax.set_xlabel("object offset along x (mm)")
            ax.legend(fontsize=6, loc="best")
    fig.suptitle("robustness to object position (more negative is better; x: some designs of "
                 "the set start inside the moved object and score 0)", y=1.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def best_per_run(result: dict) -> dict:
    """Per run and test object, the design with the best position-invariant score (mean
    objective over the offsets, intersecting starts scoring 0) among that run's sets:
    ``{run: {test: {"set", "index", "score", "values", "intersecting"}}}``, ``intersecting``
    the number of offsets at which that design started inside the object. The pick is made on
    the test results themselves, as the paper's "best-performing individual within each set"."""
    out = {}
    for name, s in result["sets"].items():
        v = np.asarray(s["values"], float)  # [n, S, P]
        if v.size == 0:
            continue
        st = np.asarray(s["status"])
        score = v.mean(2)
        for t, test in enumerate(result["scenarios"]):
            i = int(np.argmin(score[:, t]))
            cur = out.setdefault(s["run"], {}).get(test)
            if cur is None or score[i, t] < cur["score"]:
                out[s["run"]][test] = {
                    "set": name, "index": i, "score": float(score[i, t]),
                    "values": v[i, t].tolist(),
                    "intersecting": int((st[i, t] == INTERSECTING).sum())}
    return out


def plot_unseen_scores(best: dict, path) -> None:
    """Bar chart: position-invariant score of the best design of each run on each unseen
    object."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(best)
    tests = list(next(iter(best.values())))
    fig, ax = plt.subplots(figsize=(1.0 + 1.1 * len(runs), 3.4))
    w = 0.8 / len(tests)
    for t, test in enumerate(tests):
        ax.bar(np.arange(len(runs)) + (t - (len(tests) - 1) / 2) * w,
               [best[r][test]["score"] for r in runs], w, label=test.replace("_", " "))
    ax.set_xticks(range(len(runs)), [r.replace("_", "\n") for r in runs], fontsize=8)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylabel("mean objective over offsets\n(-int F ds, N mm; lower is better)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_unseen_objects(task, specs, offsets, path) -> None:
    """The unseen objects in the scene at their nominal position (filled) and at the extreme
    offsets (outlines), over the admissible region of ``task``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pdns_jax.analysis.drawing import draw_region

    fig, axes = plt.subplots(1, len(specs), figsize=(4.6 * len(specs), 2.8), squeeze=False)
    mesh = task.mesh
    for ax, spec in zip(axes[0], specs, strict=True):
        draw_region(ax, task.region)
        v = np.asarray(spec.vertices)
        for dx in (min(offsets), max(offsets)):
            p = v + [spec.object_x + dx, spec.object_y]
            ax.fill(p[:, 0], p[:, 1], fill=False, ls="--", color="0.4", lw=0.8)
        p = v + [spec.object_x, spec.object_y]
        ax.fill(p[:, 0], p[:, 1], color="#c0504d", alpha=0.8)
        ax.set_xlim(mesh.x0, mesh.x0 + mesh.width)
        ax.set_ylim(mesh.y0, mesh.y0 + mesh.height)
        ax.set_aspect("equal")
        ax.set_title(f"{spec.name.replace('_', ' ')} ({len(v)} vertices; dashed: "
                     f"{min(offsets):+g} / {max(offsets):+g} mm)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)

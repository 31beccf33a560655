"""The paper's robustness study end to end (paper section "Robustness to perturbations").

    python benchmarks/studies.py runs   [--scale small|reach|paper] [--jobs 2]
    python benchmarks/studies.py summary [--scale ...]
    python benchmarks/studies.py sets   [--scale ...]
    python benchmarks/studies.py grid   [--scale ...]
    python benchmarks/studies.py unseen [--scale ...]
    python benchmarks/studies.py all    [--scale ...]

``runs`` launches the eight runs (one 4-objective, four 1-objective, three 2-objective pairing
f4 with f1, f2, f3) as ordinary ``pdns_jax.run`` run folders under ``runs/study_<scale>/``, from
``configs/grasp_*.toml``; a finished run is skipped, an interrupted one resumed. Every run
evolves in the 4-objective run's design region: runs without the large disc keep clear of it
(``grasp.keep_out``), so that no design starts inside an object it was not trained on.
``summary`` tabulates the finished runs' fronts (``runs.json``: sizes, best objectives, how
many front designs hold each object, the initial population's best). ``sets``
extracts the thirteen design sets (:func:`pdns_jax.analysis.studies.extract_design_sets`), ``grid``
evaluates them on the four scenarios with the object moved along x and draws the 4x4 figure,
``unseen`` evaluates every design of the sets on the concave column and the coral and keeps
the best of each run. Each step writes into ``runs/study_<scale>/`` and reuses what an earlier
step wrote; ``runs --generations G`` extends finished runs to G generations (a resume).

``--scale paper`` is the paper's set-up (N = 300, 200 generations, 0.5 mm mesh, 10 + 10..18
steps, sets of 30 / 8 / 20 / 1 designs, 9 offsets): weeks on a 2-core CPU, meant for a GPU.
``--scale small`` is the 1 mm mesh and step counts of ``configs/grasp_small.toml``, N = 16 for
8 generations, sets of 6 / 2 / 4 / 1 designs, 5 offsets: on a 2-core CPU about 40 min for the
runs (two at a time), 30 min for the grid and 11 min for the unseen objects
(``docs/studies.md``). ``--scale reach`` is the small scale with a quarter of each initial
population drawn as hooks, N = 32 for 10 generations and a seed per run: a budget at which
the searches hold the small disc and the pin; on a 2-core CPU 77 min for the runs (two at a
time), 30 min for the grid and 18 min for the unseen objects, side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNS = ("4obj", "1obj_f1", "1obj_f2", "1obj_f3", "1obj_f4", "2obj_f4_f1", "2obj_f4_f2",
        "2obj_f4_f3")
# The order the runs start in: the longest first (at ``reach`` the 1-objective runs take 5-20
# minutes end to end, the 4-objective run 51), so that parallel workers finish together.
_LAUNCH_ORDER = ("4obj", "2obj_f4_f1", "2obj_f4_f2", "2obj_f4_f3", "1obj_f3", "1obj_f4",
                 "1obj_f2", "1obj_f1")
# The large disc of f1 and f2 (x, y, diameter); it covers the small disc and the pin, so a
# region clear of it is the 4-objective run's region.
_LARGE_DISC = [[28.0, -18.0, 35.0]]
_SMALL_STEPS = {"f1": (4, 4), "f2": (4, 4), "f3": (4, 6), "f4": (4, 6)}
SCALES = {
    "paper": {"overrides": [], "steps": None,
              "sets": {"random_4obj": 30, "elites": 8, "random_2obj": 20}},
    "small": {"overrides": ["task.nelx=50", "task.nely=26", "grasp.soft_radial=6",
                            "algorithm.pop_size=16", "algorithm.n_offspring=16",
                            "budget.generations=8", "run.checkpoint_every=1"],
              "steps": _SMALL_STEPS,
              "sets": {"random_4obj": 6, "elites": 2, "random_2obj": 4}},
}
# ``reach``: the small scale's mesh and steps, a quarter of every initial population drawn as
# hooks (``genotype.hooks``, docs/studies.md) so that the searches meet the small disc and the
# pin, N = 32 for 10 generations, and a seed of its own per run.
SCALES["reach"] = {**SCALES["small"], "seeds": True,
                   "overrides": [o for o in SCALES["small"]["overrides"]
                                 if not o.startswith(("algorithm.", "budget."))]
                   + ["algorithm.pop_size=32", "algorithm.n_offspring=32",
                      "budget.generations=10", "genotype.hooks=0.25"]}


def study_dir(scale: str) -> Path:
    return ROOT / "runs" / f"study_{scale}"


def run_overrides(name: str, scale: str) -> list[str]:
    """``--set`` arguments of run ``name`` at ``scale``."""
    s = SCALES[scale]
    sets = list(s["overrides"])
    objectives = name.split("_")[1:] or ["f1", "f2", "f3", "f4"]
    if not {"f1", "f2"} & set(objectives):
        sets.append(f"grasp.keep_out={_LARGE_DISC}")  # one design region for every run
    if s.get("seeds"):
        sets.append(f"run.seed={RUNS.index(name)}")
    if s["steps"]:
        for f in objectives:
            close, pull = s["steps"][f]
            sets += [f"scenario.{f}.close_steps={close}", f"scenario.{f}.pull_steps={pull}"]
    return sets


def _launch(name: str, scale: str, generations: int | None) -> tuple[str, int, float]:
    out = study_dir(scale) / name
    sets = run_overrides(name, scale)
    if generations is not None:
        sets.append(f"budget.generations={generations}")
    if (out / "results.h5").exists():
        from pdns_jax.runtime import config as config_lib
        from pdns_jax.runtime.results import load

        res = load(out)
        wanted = config_lib.load(ROOT / "configs" / f"grasp_{name}.toml", sets)
        if res["front"] is not None and res["generations"][-1]["generation"] >= (
                wanted.budget.generations):
            return name, 0, 0.0
    resume = (out / "checkpoints").is_dir()
    cmd = [sys.executable, "-m", "pdns_jax.run", "--config",
           str(ROOT / "configs" / f"grasp_{name}.toml"), "--out", str(out)]
    cmd += [a for o in sets for a in ("--set", o)]
    cmd += ["--resume"] if resume else []
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(out.parent / f"{name}.log", "a", encoding="utf-8") as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    return name, rc, time.perf_counter() - t0


def launch_runs(scale: str, jobs: int, generations: int | None = None) -> None:
    """Run (or resume) the eight runs, ``jobs`` at a time, and exit with an error naming the
    runs that failed. With ``generations``, finished runs with fewer generations are extended
    to that budget."""
    failed = []
    with ThreadPoolExecutor(jobs) as pool:
        for name, rc, seconds in pool.map(lambda n: _launch(n, scale, generations),
                                              sorted(RUNS, key=_LAUNCH_ORDER.index)):
            print(f"{name:12s} exit {rc}  {seconds / 60:5.1f} min", flush=True)
            if rc != 0:
                failed.append(f"{name} (exit {rc}, see {study_dir(scale) / name}.log)")
    if failed:
        raise SystemExit("failed runs: " + ", ".join(failed))


def summarise_runs(scale: str) -> dict:
    """Per finished run: generations, evaluations, wall time from the first to the last logged
    generation, the final front's size (distinct designs), its best objectives, how many of its
    distinct designs hold each object (objective < 0) and all of them, and the best feasible
    objectives of the initial population. Writes ``runs.json`` and prints a table."""
    from pdns_jax.analysis.analyse import feasible_population
    from pdns_jax.runtime.results import load

    d = study_dir(scale)
    summary = {}
    for name in RUNS:
        res = load(d / name) if (d / name / "results.h5").exists() else {"front": None}
        if res["front"] is None:
            print(f"{name}: not finished, left out ({d / name})")
            continue
        gens = res["generations"]
        front = np.unique(np.asarray(res["front"]["objectives"], float), axis=0)
        g0 = np.asarray(gens[0]["objectives"], float)[feasible_population(gens[0])]
        summary[name] = {
            "generations": int(gens[-1]["generation"]), "evaluations": int(gens[-1]["n_evals"]),
            "minutes": (gens[-1]["time"] - gens[0]["time"]) / 60.0,
            "front": len(res["front"]["objectives"]), "front_distinct": len(front),
            "best": front.min(0).tolist(), "holds": (front < 0).sum(0).tolist(),
            "holds_all": int((front < 0).all(1).sum()),
            "best_generation_0": g0.min(0).tolist() if len(g0) else None}
    (d / "runs.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    print("| run | generations | evaluations | wall time (min) | front (distinct) | best "
          "objectives | distinct front designs holding each object (all) | best at "
          "generation 0 |\n|---|---|---|---|---|---|---|---|")
    for name, r in summary.items():
        g0 = ", ".join(f"{v:.3g}" for v in r["best_generation_0"] or [])
        print(f"| {name} | {r['generations']} | {r['evaluations']} | {r['minutes']:.1f} | "
              f"{r['front']} ({r['front_distinct']}) | "
              f"{', '.join(f'{v:.3g}' for v in r['best'])} | "
              f"{', '.join(map(str, r['holds']))} ({r['holds_all']}) | {g0} |")
    return summary


def _offsets(scale: str) -> list[float]:
    return list(np.linspace(-10.0, 10.0, 9 if scale == "paper" else 5))


def _reference_config(scale: str):
    """The 4-objective run's configuration at ``scale``: the test scenarios and mesh."""
    from pdns_jax.runtime import config as config_lib

    return config_lib.load(ROOT / "configs" / "grasp_4obj.toml", run_overrides("4obj", scale))


def extract_sets(scale: str) -> dict:
    from pdns_jax.analysis import studies

    d = study_dir(scale)
    sizes = SCALES[scale]["sets"]
    sets = studies.extract_design_sets(
        {name: d / name for name in RUNS}, random_4obj=sizes["random_4obj"],
        elites_per_objective=sizes["elites"], random_2obj=sizes["random_2obj"])
    sets["reference_finger"] = _reference_finger_set(d / "4obj")
    studies.save_sets(d / "design_sets.h5", sets)
    for name, s in sets.items():
        print(f"{name:22s} {len(s['rows']):3d} designs  ({s['label']})")
    return sets


def _reference_finger_set(run_4obj: Path) -> dict:
    """The hand-built fin-ray finger (``pdns_jax.tasks.grasp.reference_finger``) as a set of
    one, on the 4-objective run's task: a design that touches every object, for comparison."""
    from pdns_jax.analysis import studies
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import reference_finger

    finger = reference_finger(make_task(studies.run_config(run_4obj)))
    return {"run": "reference", "label": "reference finger", "rows": [0],
            "nodes": np.asarray(finger.nodes), "alive": np.asarray(finger.alive),
            "objectives": np.full((1, 4), np.nan)}  # not from a run


def _densities(scale: str, sets: dict) -> dict:
    from pdns_jax.analysis import studies

    d = study_dir(scale)
    return {name: studies.design_densities(d / ("4obj" if s["run"] == "reference" else s["run"]),
                                           s["nodes"], s["alive"])
            for name, s in sets.items()}


def _progress(t0):
    from pdns_jax.analysis import studies

    def report(name, dx, values, status):
        print(f"  {name:16s} offset {dx:+5.1f} mm: best {values.min():+9.3g}, "
              f"{int((status == studies.INTERSECTING).sum())} intersecting, "
              f"{int(((status != 0) & (status != studies.INTERSECTING)).sum())} failed  "
              f"[{(time.perf_counter() - t0) / 60:5.1f} min]", flush=True)

    return report


def robustness_grid(scale: str) -> dict:
    from pdns_jax.analysis import studies

    d = study_dir(scale)
    sets = studies.load_sets(d / "design_sets.h5")
    config = _reference_config(scale)
    n = sum(len(s["rows"]) for s in sets.values())
    print(f"robustness grid: {n} designs x {len(config.scenario)} scenarios x "
          f"{len(_offsets(scale))} offsets", flush=True)
    result = studies.evaluate_sets(config, sets, _densities(scale, sets), config.scenario,
                                   _offsets(scale), progress=_progress(time.perf_counter()))
    result["summary"] = {name: studies.summarise(s["values"], s["status"])
                         for name, s in result["sets"].items()}
    (d / "robustness.json").write_text(json.dumps(result), encoding="utf-8")
    studies.plot_grid(result, d / "robustness_grid.png")
    return result


def unseen_objects(scale: str) -> dict:
    from pdns_jax.analysis import studies
    from pdns_jax.tasks import make_task

    d = study_dir(scale)
    sets = studies.load_sets(d / "design_sets.h5")
    config = _reference_config(scale)
    f1 = next(s for s in config.scenario if s.name == "f1")
    base = dataclasses.replace(f1, objective="pull")
    specs = [studies.polygon_scenario(base, name, v, f1.object_x, f1.object_y)
             for name, v in studies.UNSEEN.items()]
    studies.plot_unseen_objects(make_task(config), specs, _offsets(scale),
                                d / "unseen_objects.png")
    result = studies.evaluate_sets(config, sets, _densities(scale, sets), specs,
                                   _offsets(scale), progress=_progress(time.perf_counter()))
    result["best"] = studies.best_per_run(result)
    result["summary"] = {name: studies.summarise(s["values"], s["status"])
                         for name, s in result["sets"].items()}
    (d / "unseen.json").write_text(json.dumps(result), encoding="utf-8")
    studies.plot_unseen_scores(result["best"], d / "unseen_scores.png")
    for run, tests in result["best"].items():
        print(f"{run:12s} " + "  ".join(
            f"{t}: {b['score']:+8.3g} ({b['set']}, {b['intersecting']} offsets intersecting)"
            for t, b in tests.items()))
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("step", choices=("runs", "summary", "sets", "grid", "unseen", "all"))
    parser.add_argument("--scale", choices=tuple(SCALES), default="small")
    parser.add_argument("--jobs", type=int, default=2, help="runs launched at once")
    parser.add_argument("--generations", type=int, help="extend the runs to this budget")
    args = parser.parse_args(argv)
    if args.step in ("runs", "all"):
        launch_runs(args.scale, args.jobs, args.generations)
    if args.step in ("summary", "all"):
        summarise_runs(args.scale)
    if args.step in ("sets", "all"):
        extract_sets(args.scale)
    if args.step in ("grid", "all"):
        robustness_grid(args.scale)
    if args.step in ("unseen", "all"):
        unseen_objects(args.scale)
    return 0


if __name__ == "__main__":
    sys.exit(main())

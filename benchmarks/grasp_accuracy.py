"""What accuracy costs in time for the grasp objectives f1-f4: each objective of a saved
population under one setting (load steps, adaptive stepping, Newton tolerance, friction
re-solves, mesh), then the error of every setting against a reference setting.

The population (``--make``): the designs of ``benchmarks/data/grasp_designs.npz`` (the
reference finger and random linked designs within the volume limit) followed by the feasible
designs of a real grasp run's final population (``--run DIR``: the last logged generation of
its ``results.h5``).

Usage::

    PYTHONPATH=. python benchmarks/grasp_accuracy.py --make benchmarks/data/grasp_accuracy.npz \\
        --run runs/grasp_small
    PYTHONPATH=. python benchmarks/grasp_accuracy.py --designs benchmarks/data/grasp_accuracy.npz \\
        --name x8 --steps 8 --out results/x8.json            # one setting
    PYTHONPATH=. python benchmarks/grasp_accuracy.py --table x8.json x1.json ...  # first = ref
    (``A.json+B.json``: B's designs replace A's, e.g. a re-run of some designs)

``--steps M`` multiplies every scenario's closure and pull steps of ``--config`` by M
(``--close M`` or ``--pull M`` only one phase); ``--set`` passes any other config change
(``scenario.f1.step_levels=3``, ``grasp.newton_rtol=1e-5``, ``task.nelx=100``, ...);
``--scenarios f1,f4`` simulates only those (a table leaves the others' cells empty). Each
design is simulated alone (jitted once per scenario; compile time reported apart).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from grasp_speed import simulated_densities, time_scenarios  # noqa: E402  (benchmarks/)
from scipy.stats import kendalltau  # noqa: E402

try:  # the layer subpackages
    from pdns_jax.runtime import config as config_lib
except ModuleNotFoundError:  # a checkout of the flat layout, run side by side with this one
    from pdns_jax import config as config_lib
from pdns_jax.tasks import make_task  # noqa: E402


def make_population(out, base, run_dir, n_run):
    """``base``'s designs followed by up to ``n_run`` feasible designs of the run's last logged
    generation (duplicates dropped)."""
    import h5py

    saved = np.load(base)
    nodes, alive = list(saved["nodes"]), list(saved["alive"])
    n_base = len(nodes)
    with h5py.File(os.path.join(run_dir, "results.h5"), "r", swmr=True) as f:
        g = f["generations"]
        last = int(np.asarray(g["generation"]).shape[0]) - 1
        pop_nodes, pop_alive = np.asarray(g["nodes"][last]), np.asarray(g["alive"][last])
        feasible = np.asarray(g["constraints"][last]) <= 0
    seen = set()
    for i in np.flatnonzero(feasible):
        key = (pop_nodes[i] * pop_alive[i][:, None]).round(9).tobytes()
        if key in seen or len(nodes) - n_base >= n_run:
            continue
        seen.add(key)
        nodes.append(pop_nodes[i])
        alive.append(pop_alive[i])
    kind = np.array(["reference"] + ["random"] * (n_base - 1) + ["run"] * (len(nodes) - n_base))
    np.savez_compressed(out, nodes=np.stack(nodes), alive=np.stack(alive), kind=kind)
    print(f"saved {len(nodes)} designs ({n_base} from {base}, {len(nodes) - n_base} from "
          f"{run_dir}) to {out}")


def step_overrides(config, close, pull):
    out = []
    for s in config.scenario:
        out += [f"scenario.{s.name}.close_steps={s.close_steps * close}",
                f"scenario.{s.name}.pull_steps={s.pull_steps * pull}"]
    return out


def measure(args):
    config = config_lib.load(args.config, args.set)
    close = args.close or args.steps
    pull = args.pull or args.steps
    config = config_lib.load(args.config, step_overrides(config, close, pull) + args.set)
    if args.scenarios:
        names = args.scenarios.split(",")
        unknown = set(names) - {s.name for s in config.scenario}
        if unknown:
            raise SystemExit(f"--scenarios: no scenario named {sorted(unknown)} in {args.config}")
        config.scenario = [s for s in config.scenario if s.name in names]
    task = make_task(config)
    saved = np.load(args.designs)
    ids = np.arange(saved["nodes"].shape[0])
    if ":" in args.select:
        ids = ids[slice(*(int(x) if x else None for x in args.select.split(":")))]
    else:
        ids = np.array([int(x) for x in args.select.split(",")])
    rho = simulated_densities(task, saved["nodes"][ids], saved["alive"][ids])
    out = {"name": args.name, "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "jax": jax.__version__, "config": args.config, "set": args.set, "close": close,
           "pull": pull, "ids": ids.tolist(), "load_start": os.getloadavg()[0]}
    out["scenarios"] = time_scenarios(task, rho, label=f"{args.name} ")
    out["load_end"] = os.getloadavg()[0]
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)


def paired(ref, other, name):
    """``[(ref design, other design)]`` of scenario ``name`` over the designs both files hold."""
    by_id = dict(zip(other["ids"], other["scenarios"][name]["designs"], strict=True))
    return [(d, by_id[i]) for i, d in zip(ref["ids"], ref["scenarios"][name]["designs"],
                                          strict=True) if i in by_id]


def errors(ref, other, floor):
    """Per scenario: relative errors ``|v - v_ref| / max(|v_ref|, floor)``, times, which
    designs hold the object in ``ref`` and which converged in both, over the designs both
    files hold (scenarios ``other`` did not simulate are left out); ``floor`` (per scenario)
    keeps designs that hold nothing from dividing by 0."""
    out = {}
    for name in ref["scenarios"]:
        if name not in other["scenarios"]:
            continue
        pairs = paired(ref, other, name)
        e = np.array([abs(b["value"] - a["value"]) / max(abs(a["value"]), floor[name])
                      for a, b in pairs])
        t = np.array([b["time"] for _, b in pairs])
        holding = np.array([abs(a["value"]) > floor[name] for a, _ in pairs])
        converged = np.array([a["status"] == 0 and b["status"] == 0 for a, b in pairs])
        out[name] = (e, t, holding, converged)
    return out


def merged(path):
    """A result file, or ``A+B``: the designs of B replacing (or joining) those of A."""
    parts = [json.load(open(p)) for p in path.split("+")]
    out = parts[0]
    for extra in parts[1:]:
        for name, s in out["scenarios"].items():
            by_id = dict(zip(out["ids"], s["designs"], strict=True))
            by_id.update(zip(extra["ids"], extra["scenarios"][name]["designs"], strict=True))
            s["designs"] = [by_id[i] for i in sorted(by_id)]
        out["ids"] = sorted(set(out["ids"]) | set(extra["ids"]))
    return out


def table(paths, floor_rel):
    files = [merged(p) for p in paths]
    ref = files[0]
    floor = {name: floor_rel * max(abs(d["value"]) for d in s["designs"])
             for name, s in ref["scenarios"].items()}
    print(f"# reference: {ref['name']} ({paths[0]}); error = |v - v_ref| / max(|v_ref|, "
          f"{floor_rel} max|v_ref|); {ref['machine']}, jax {ref['jax']}")
    names = list(ref["scenarios"])
    held = errors(ref, ref, floor)
    print("Designs that hold the object (|v_ref| above the floor, converged): " + ", ".join(
        f"{n} {int((held[n][2] & held[n][3]).sum())} of {held[n][2].size}" for n in names) +
        ". Error: median / p90 over those designs (p90 over all designs), over the designs "
        "that converge in both settings ([k failed]: designs left out); time: median s per "
        "design over all designs.")
    print()
    print("| setting | " + " | ".join(names) + " | mean s per design-scenario |")
    print("|---|" + "---:|" * (len(names) + 1))
    for f in files:
        err = errors(ref, f, floor)
        cells, times = [], []
        for n in names:
            if n not in err:
                cells.append("")
                continue
            e, t, hold, ok = err[n]
            failed = f" [{int((~ok).sum())} failed]" if not ok.all() else ""
            cells.append(f"{100 * np.median(e[hold & ok]):.1f} / "
                         f"{100 * np.percentile(e[hold & ok], 90):.1f} "
                         f"({100 * np.percentile(e[ok], 90):.1f}) %, {np.median(t):.2f} s"
                         + failed)
            times.append(t.mean())
        mean = f"{np.mean(times):.2f}" if times else ""
        print(f"| {f['name']} | " + " | ".join(cells) + f" | {mean} |")
    print()
    print("Order and bias against the reference: Kendall tau over the designs that hold the "
          "object in either setting and converge in both (status 0), and the median ratio "
          "v / v_ref over those that hold it in the reference.")
    print()
    print("| setting | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))
    for f in files[1:]:
        cells = [ranks(ref, f, n, floor[n]) for n in names]
        print(f"| {f['name']} | " + " | ".join(cells) + " |")


def ranks(ref, other, name, floor):
    """Scenario ``name``'s ``+0.84 (x1.46, 22)``: Kendall tau, median ratio, designs compared."""
    if name not in other["scenarios"]:
        return ""
    pairs = paired(ref, other, name)
    a = np.array([p[0]["value"] for p in pairs])
    b = np.array([p[1]["value"] for p in pairs])
    ok = np.array([p[0]["status"] == 0 and p[1]["status"] == 0 for p in pairs])
    held = np.abs(a) > floor
    use = ok & (held | (np.abs(b) > floor))
    tau = kendalltau(a[use], b[use]).statistic if use.sum() > 1 else float("nan")
    ratio = np.median(b[ok & held] / a[ok & held]) if (ok & held).any() else float("nan")
    return f"{tau:+.2f} (x{ratio:.2f}, {int(use.sum())})"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--make", help="write a population file here and stop")
    ap.add_argument("--base", default="benchmarks/data/grasp_designs.npz")
    ap.add_argument("--run", help="run folder whose last generation joins the population")
    ap.add_argument("--n-run", type=int, default=20)
    ap.add_argument("--designs", default="benchmarks/data/grasp_accuracy.npz")
    ap.add_argument("--select", default=":", help="designs a:b of the file, or ids i,j,k")
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--name", default="setting")
    ap.add_argument("--steps", type=int, default=1)
    ap.add_argument("--close", type=int, default=0)
    ap.add_argument("--pull", type=int, default=0)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--scenarios", help="comma-separated scenario names to simulate (all)")
    ap.add_argument("--out", default="grasp_accuracy.json")
    ap.add_argument("--table", nargs="+", metavar="JSON")
    ap.add_argument("--floor", type=float, default=0.01,
                    help="error floor relative to the largest |reference value|")
    args = ap.parse_args()
    if args.table:
        table(args.table, args.floor)
    elif args.make:
        make_population(args.make, args.base, args.run, args.n_run)
    else:
        measure(args)


if __name__ == "__main__":
    main()

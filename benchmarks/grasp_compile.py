"""What a grasp evaluation's program costs to build: per scenario, the jaxpr's equations, the
time to lower and to compile ``task.evaluate`` on the reference finger, and the time to run it
(median of ``--repeats``); run it under two versions of the code, one after the other.

Usage::

    PYTHONPATH=. python benchmarks/grasp_compile.py [--config configs/grasp_small.toml] \\
        [--set k=v ...] [--scenario f1 ...]
    PYTHONPATH=/path/to/old/checkout python benchmarks/grasp_compile.py ...  # the code before

Each scenario is built and compiled in a fresh process (``--one NAME`` is that process), so
no compile reuses another's work and the figures add up to what a run pays at start-up.
``--by-source N`` also prints the N functions of ``fem_jax``/``pdns_jax`` whose calls made the
most equations, each with the calls above it there (where a program's size comes from).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402


def leaf_equations(jaxpr):
    """The equations of a jaxpr, those of its sub-jaxprs (loop bodies, branches) in place of
    the equation that holds them."""
    from jax.extend import core

    for eqn in jaxpr.eqns:
        subs = [x.jaxpr if isinstance(x, core.ClosedJaxpr) else x
                for v in eqn.params.values() for x in (v if isinstance(v, (list, tuple)) else [v])
                if isinstance(x, (core.ClosedJaxpr, core.Jaxpr))]
        if subs:
            for sub in subs:
                yield from leaf_equations(sub)
        else:
            yield eqn


def by_source(jaxpr, n: int) -> list[tuple[int, str]]:
    """The ``n`` largest ``(equations, "function <- caller <- caller")`` over the package
    frames of each equation's traceback (innermost first, three deep)."""
    import collections

    counts = collections.Counter()
    for eqn in leaf_equations(jaxpr):
        tb = eqn.source_info.traceback
        frames = [f for f in (tb.frames if tb is not None else [])
                  if "/site-packages/" not in f.file_name
                  and ("/fem_jax/" in f.file_name or "/pdns_jax/" in f.file_name)]
        counts[" <- ".join(f.function_name for f in frames[:3]) or "(outside the packages)"] += 1
    return [(count, where) for where, count in counts.most_common(n)]


def measure(config_path: str, overrides: list[str], name: str, repeats: int,
            top: int = 0) -> dict:
    """The figures of one scenario, in this process."""
    import jax
    import numpy as np

    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import reference_finger

    config = config_lib.load(config_path, overrides)
    config.scenario = [s for s in config.scenario if s.name == name]
    if not config.scenario:
        raise SystemExit(f"no scenario {name!r} in {config_path}")
    task = make_task(config)
    finger = reference_finger(task)
    jaxpr = jax.make_jaxpr(task.evaluate)(finger).jaxpr
    equations = sum(1 for _ in leaf_equations(jaxpr))
    f = jax.jit(task.evaluate)
    t0 = time.perf_counter()
    lowered = f.lower(finger)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        ev = jax.block_until_ready(compiled(finger))
        runs.append(time.perf_counter() - t)
    return {"scenario": name, "equations": equations, "lower_s": t1 - t0, "compile_s": t2 - t1,
            "run_s": float(np.median(runs)), "objective": float(ev.objectives[0, 0]),
            "by_source": by_source(jaxpr, top)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--scenario", nargs="*", default=None, help="names (default: all)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--by-source", type=int, default=0, metavar="N")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(measure(args.config, args.set, args.one, args.repeats,
                                 args.by_source)))
        return 0
    names = args.scenario
    if not names:
        from pdns_jax.runtime import config as config_lib

        names = [s.name for s in config_lib.load(args.config, args.set).scenario]
    rows = []
    for name in names:
        cmd = [sys.executable, __file__, "--config", args.config, "--one", name,
               "--repeats", str(args.repeats), "--by-source", str(args.by_source),
               *(f"--set={s}" for s in args.set)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{name}: {r['equations']} equations, lower {r['lower_s']:.1f} s, compile "
              f"{r['compile_s']:.1f} s, run {r['run_s']:.3f} s, objective {r['objective']!r}",
              flush=True)
        for count, where in r["by_source"]:
            print(f"  {count:6d}  {where}")
    print(f"all: lower {sum(r['lower_s'] for r in rows):.1f} s, compile "
          f"{sum(r['compile_s'] for r in rows):.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

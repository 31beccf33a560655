"""Evaluations per second of the run's grasp evaluation spread over 1, 2, 4 ... local processes
(``jax.distributed``, one CPU device each, gloo between them), beside one process of as many
CPU devices: the figures of docs/distributed.md.

Each setting starts its processes on this host (a coordinator on 127.0.0.1), each process
joins, builds the task and evaluates the same population of saved designs with the run's own
evaluation (``pdns_jax.run.evaluator``: the batch dealt over every device by cost), once to
compile and ``--repeats`` times timed; process 0 reports the median.

Usage::

    PYTHONPATH=. python benchmarks/process_scaling.py --designs benchmarks/data/grasp_designs.npz \\
        --config configs/grasp_1obj_f1.toml --set task.nelx=50 --set task.nely=26 \\
        --set grasp.soft_radial=6 --n 21 --repeats 3 --processes 1 2 4 \\
        --out benchmarks/results/process_scaling.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def worker(args) -> None:
    """One process of a setting: join, evaluate, and (process 0) print one JSON line."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.common import timed_repeats
    from pdns_jax.design.genotype import Population
    from pdns_jax.run import evaluator
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime import processes
    from pdns_jax.runtime.parallel import use_cpu_devices
    from pdns_jax.tasks import make_task

    use_cpu_devices(args.devices)
    n_processes = processes.join()
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    saved = np.load(args.designs)
    pop = Population(jnp.asarray(saved["nodes"][: args.n]), jnp.asarray(saved["alive"][: args.n]))
    ev, first, times = timed_repeats(evaluator(task), pop, args.repeats)
    if processes.is_primary():
        median = float(np.median(times))
        print(json.dumps({
            "processes": n_processes, "devices": jax.device_count(), "designs": args.n,
            "scenarios": len(task.scenarios), "times": times, "median": median,
            "compile": first - median, "evals_per_s": args.n / median,
            "objectives": np.asarray(ev.objectives).tolist()}), flush=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def setting(args, n_processes: int, devices: int) -> dict:
    """Run one setting's processes to the end; process 0's figures."""
    cmd = [sys.executable, __file__, "--worker", "--devices", str(devices), "--designs",
           args.designs, "--config", args.config, "--n", str(args.n), "--repeats",
           str(args.repeats), *[f"--set={s}" for s in args.set]]
    port, procs = free_port(), []
    for index in range(n_processes):
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "NPROC")}
        if n_processes > 1:
            env.update(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                       JAX_NUM_PROCESSES=str(n_processes), JAX_PROCESS_ID=str(index))
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True))
    outputs = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise SystemExit(f"{n_processes} processes: exit codes {[p.returncode for p in procs]}")
    return json.loads(outputs[0].strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--designs", required=True)
    parser.add_argument("--config", required=True)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--n", type=int, default=16, help="designs in the population")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--out")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    rows = []
    settings = [(n, 1) for n in args.processes]
    settings += [(1, n) for n in args.processes if n > 1]  # in-process devices, for reference
    for n_processes, devices in settings:
        load = os.getloadavg()[0]
        row = setting(args, n_processes, devices)
        row["load"] = load
        rows.append(row)
        print(f"{n_processes} process(es) x {devices} device(s): {args.n} designs x "
              f"{row['scenarios']} scenarios in {row['median']:.1f} s (median of "
              f"{args.repeats}; compile {row['compile']:.0f} s): {row['evals_per_s']:.2f} "
              f"designs/s (load {load:.1f})", flush=True)
    import numpy as np

    base = np.asarray(rows[0]["objectives"])
    change = max(float(np.max(np.abs(np.asarray(r["objectives"]) - base)
                              / np.maximum(np.abs(base), 1e-12))) for r in rows)
    print(f"largest relative change of an objective against the first setting: {change:.1e}")
    if args.out:
        Path(args.out).write_text(json.dumps({
            "machine": f"{platform.machine()} {os.cpu_count()} cores",
            "date": time.strftime("%Y-%m-%d"), "config": args.config, "set": args.set,
            "rows": rows, "max_relative_change": change}, indent=1))


if __name__ == "__main__":
    main()

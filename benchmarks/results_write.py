"""Cost of logging a generation to ``results.h5`` as the run grows.

Writes ``--generations`` records of the paper-scale grasp run (N = 300 designs, n_max = 48
node slots, 4 objectives, 10 descriptors; random values, so compression does not flatter the
figures) through :class:`~pdns_jax.runtime.results.ResultsWriter` (append in place, SWMR), and,
as the baseline, through the previous write path (copy the file, append one group, fsync, rename),
and prints the median time per generation over the first and the last ten, and the file size.

Usage::

    PYTHONPATH=. python benchmarks/results_write.py [--generations 200] [--dir /tmp/x]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from pdns_jax.runtime.results import _FIELDS, ResultsWriter, load

N, N_MAX, M, D = 300, 48, 4, 10


def grasp_record(rng) -> dict:
    return {"nodes": rng.random((N, N_MAX, 4)), "alive": rng.random((N, N_MAX)) > 0.5,
            "objectives": rng.random((N, M)), "descriptors": rng.random((N, D)),
            "constraints": rng.random(N), "status": rng.integers(0, 4, N, np.int32),
            "overflow": np.zeros(N, np.int32), "fitness": rng.random(N)}


def append_in_place(path: Path, records) -> list[float]:
    attrs = {"config": "", "version": "", "task": "grasp", "n_objectives": M,
             "hv_reference": np.zeros(M), "config_changes": "[]"}
    writer = ResultsWriter(path, attrs=attrs, template=records[0])
    times = []
    for g, rec in enumerate(records):
        t = time.perf_counter()
        writer.append_generation(g, g * N, rec)
        times.append(time.perf_counter() - t)
    writer.close()
    assert len(load(path)["generations"]) == len(records)
    return times


def rewrite_whole_file(path: Path, records) -> list[float]:
    """The write path before append-in-place: every record rewrote a copy of the file."""
    times = []
    for g, rec in enumerate(records):
        t = time.perf_counter()
        tmp = path.with_name(path.name + ".tmp")
        if path.exists():
            shutil.copyfile(path, tmp)
        with h5py.File(tmp, "a") as f:
            group = f.create_group(f"generations/g{g:06d}")
            for name in _FIELDS:
                value = np.asarray(rec[name])
                kwargs = {"compression": "gzip", "compression_opts": 4} if value.size > 64 else {}
                group.create_dataset(name, data=value, **kwargs)
            f.flush()
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        times.append(time.perf_counter() - t)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--generations", type=int, default=200)
    parser.add_argument("--dir", help="folder for the files (default: a temporary one)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    records = [grasp_record(rng) for _ in range(args.generations)]
    folder = Path(args.dir or tempfile.mkdtemp())
    folder.mkdir(parents=True, exist_ok=True)
    print(f"# {datetime.date.today()}  {platform.machine()}  load {os.getloadavg()[0]:.1f}  "
          f"{args.generations} generations of N={N}, n_max={N_MAX}, m={M}, d={D}  in {folder}")
    print("| write path | first 10 (ms/gen, median) | last 10 (ms/gen, median) | total (s) "
          "| file (MB) |")
    print("|---|---:|---:|---:|---:|")
    for name, write in (("append in place (SWMR)", append_in_place),
                        ("rewrite a copy (before)", rewrite_whole_file)):
        path = folder / f"{write.__name__}.h5"
        if path.exists():
            path.unlink()
        times = np.array(write(path, records))
        print(f"| {name} | {1e3 * np.median(times[:10]):.1f} | {1e3 * np.median(times[-10:]):.1f} "
              f"| {times.sum():.1f} | {path.stat().st_size / 1e6:.1f} |")


if __name__ == "__main__":
    main()

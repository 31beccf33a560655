"""Figures of docs/scenes.md: the grasp scenes to scale, the reference finger, and frames of
its simulations in every scenario; prints the reference finger's objectives and histories.

Usage::

    PYTHONPATH=. python benchmarks/grasp_scenes.py [--config configs/grasp_4obj.toml] \
        [--set task.nelx=50 ...] [--out docs/img]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pdns_jax.analysis.plot import plot_design  # noqa: E402
from pdns_jax.analysis.scene_plot import grasp_frames, plot_scenes  # noqa: E402
from pdns_jax.runtime import config as config_lib  # noqa: E402
from pdns_jax.tasks import make_task  # noqa: E402
from pdns_jax.tasks.grasp import reference_finger  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/grasp_4obj.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default="docs/img")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    task = make_task(config_lib.load(args.config, args.set))
    plt.close(plot_scenes(task, out / "grasp_scenes.png"))
    ref = reference_finger(task)
    plt.close(plot_design(ref.nodes[0], ref.alive[0], task.space, task.rasteriser, task.region,
                          path=out / "reference_finger.png"))
    t = time.perf_counter()
    ev = jax.tree_util.tree_map(np.asarray, jax.jit(task.evaluate)(ref))
    print(f"evaluation (compile + run): {time.perf_counter() - t:.1f} s")
    print("objectives", dict(zip(task.objective_names, ev.objectives[0].round(4).tolist(),
                                 strict=True)), "constraint", float(ev.constraints[0]),
          "statuses", ev.extras["status"][0].tolist())
    for sc in task.scenarios:
        h = ev.extras["histories"][sc.name]
        print(f"{sc.name}: pull force (N) {h['pull_force'][0].round(3).tolist()}")
        print(f"    contact area (mm^2) {h['contact_area'][0].round(1).tolist()}")
        print(f"    object energy (N mm) {h['object_energy'][0].round(4).tolist()}")
        print(f"    Newton iterations {h['iterations'][0].tolist()}")
    plt.close(grasp_frames(task, ref.nodes[0], ref.alive[0], path=out / "reference_frames.png"))
    print(f"figures in {out}")


if __name__ == "__main__":
    main()

"""Flop rate of the elastic element kernels of a grasp scene, against dense matmul on one core.

For one design (default: the reference finger of ``--designs``) on the grasp mesh, each kernel
Newton calls per iteration is jitted alone at a deformed state (a homogeneous field: 2 %
stretch along x, 3 % shear, 1 % contraction along y): the element energies, the gradient, the
element Hessians. XLA's own cost analysis gives the floating-point operations of
each compiled kernel; the median of ``--repeats`` timed calls gives its rate. The reference is
a float64 ``--matmul`` x ``--matmul`` matmul in the same process and thread settings.

    PYTHONPATH=. taskset -c 1 python benchmarks/element_flops.py [--set task.nelx=100 \\
        --set task.nely=52]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import argparse  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import timed_repeats  # noqa: E402  (benchmarks/)

from fem_jax.hyperelastic import ElasticTerm  # noqa: E402
from pdns_jax.runtime import config as config_lib  # noqa: E402
from pdns_jax.tasks import make_task  # noqa: E402


def flops_of(jitted, args):
    cost = jitted.lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", np.nan))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--designs", default="benchmarks/data/grasp_accuracy.npz")
    ap.add_argument("--design", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--matmul", type=int, default=1000)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    saved = np.load(args.designs)
    rho = task.body(task.design(jnp.asarray(saved["nodes"][args.design]),
                                jnp.asarray(saved["alive"][args.design]))[1])
    scene = task.scenarios[0].scene
    mesh = scene.mesh
    elastic = ElasticTerm.create(mesh, scene.material, scene.void, scene.coords,
                                 material_elements=scene.material_elements)
    data = {"densities": rho}
    xy = jnp.asarray(mesh.coords)
    # 2 % stretch along x and 3 % shear: every Gauss point deformed, none inverted
    u = jnp.stack([0.02 * (xy[:, 0] - xy[:, 0].mean()) + 0.03 * (xy[:, 1] - xy[:, 1].mean()),
                   -0.01 * (xy[:, 1] - xy[:, 1].mean())], axis=1).ravel()
    n_m = mesh.n_elements if elastic.material_elements is None else elastic.material_elements.size
    material = int(jnp.sum(scene.void.is_material(rho)))
    print(f"mesh {mesh.nelx} x {mesh.nely} ({mesh.n_elements} elements; finite-strain part on "
          f"{n_m}; {material} hold material), devices {jax.devices()}")
    kernels = {
        "element energies": jax.jit(elastic.element_energies),
        "gradient": jax.jit(jax.grad(elastic.energy)),
        "element Hessians": jax.jit(elastic.element_hessians),
    }
    print("| kernel | MFLOP per call (XLA) | ms per call | GFLOP/s |\n|---|---:|---:|---:|")
    for name, fn in kernels.items():
        flops = flops_of(fn, (u, data))
        sec = float(np.median(timed_repeats(lambda a, f=fn: f(*a), (u, data), args.repeats)[2]))
        print(f"| {name} | {flops / 1e6:.2f} | {sec * 1e3:.3f} | {flops / sec / 1e9:.2f} |",
              flush=True)
    m = args.matmul
    a = jnp.asarray(np.random.default_rng(0).random((m, m)))
    mm = jax.jit(lambda x: x @ x)
    sec = float(np.median(timed_repeats(mm, a, max(3, args.repeats // 4))[2]))
    print(f"| dense matmul {m} x {m} (jax) | {2 * m**3 / 1e6:.0f} | {sec * 1e3:.1f} | "
          f"{2 * m**3 / sec / 1e9:.2f} |")


if __name__ == "__main__":
    main()

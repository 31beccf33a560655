"""Contact cost and a fin-ray finger grasping the large rigid disc.

The finger (SPEC "Grasping scenes": a top band in y in [0, 8], a tip pillar at x 46-49 down to
y = -17.5, a lower flank from S following the large disc, ribs between) on the 100 x 52 mesh of
the design domain [0, 50] x [-18, 8] (0.5 mm elements, 5200 elements), plane strain, E = 1.5 MPa,
nu = 0.45, 20 mm thick. Pads: F at (0, 8) fixed, S at (0, -6) closing by ``delta_y`` towards the
symmetry plane y = -18, then both pulled by ``delta_x`` along -x. Obstacles: the frictionless
symmetry wall and the disc (centre (28, -18), diameter 35, mu = 0.5), rigid or soft (E/3 on
its own mapped half-disc mesh, ``--radial`` elements across the radius). Case ``rigid+moving``
is the same grasp seen from the finger: after the closure the pads hold and the rigid disc
follows a prescribed motion of ``delta_x`` along +x (``ContactModel.moving``).

Prints per case: compile time, warm run time, Newton iterations, time per Newton iteration
(contact / no contact), contact force and pull force histories (to compare with SPEC's trial:
contact from delta_y ~ 1 mm, 1.4 N pressed at 5 mm, pull resistance 0.4 N rising to 0.9 N),
and batched throughput.

Usage::

    PYTHONPATH=. python benchmarks/contact_perf.py [--steps 10,10] [--batch 4] [--dhat 0.1] \
        [--cases none,rigid,soft,rigid+self,rigid+moving] [--radial 16]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import fem_jax  # noqa: E402, F401
from benchmarks.common import (  # noqa: E402
    DISC,
    DOMAIN,
    S_NODE,
    fin_ray_finger,
    grasp_scene,
    timed,
)
from fem_jax.contact import ContactModel, Disc, Wall  # noqa: E402
from fem_jax.materials import Material  # noqa: E402
from fem_jax.mesh import StructuredMesh  # noqa: E402
from fem_jax.simulate import make_simulator  # noqa: E402


def contact_scaling(mesh, rho, capacities, repeats=5):
    """Cost of the rigid contact term's per-iteration work (energy, gradient, element
    Hessians, step filter) against the number of contact segments (the capacity)."""
    from fem_jax.contact.layer import ContactLayer

    print("\n| segment capacity | energy + gradient (ms) | element Hessians (ms) "
          "| step filter (ms) |")
    print("|---:|---:|---:|---:|")
    du = jnp.asarray(np.random.default_rng(0).normal(0.0, 0.01, mesh.n_dofs))
    u = jnp.zeros(mesh.n_dofs)
    for cap in capacities:
        model = ContactModel((Wall((0.0, 1.0), DOMAIN[2]), Disc(DISC[:2], DISC[2], mu=0.5)),
                             capacity=cap)
        layer = ContactLayer.create(mesh, model, Material())
        data = jax.jit(lambda r, lay=layer: lay.init_data(r, u, jnp.float64)[0])(rho)
        term = layer.rigid
        fns = (jax.jit(jax.value_and_grad(term.energy)), jax.jit(term.element_hessians),
               jax.jit(term.max_step))
        times = []
        for fn, args in zip(fns, ((u, data), (u, data), (u, du, data)), strict=True):
            jax.block_until_ready(fn(*args))
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                jax.block_until_ready(fn(*args))
                ts.append(time.perf_counter() - t)
            times.append(np.median(ts) * 1e3)
        print(f"| {cap} | {times[0]:.1f} | {times[1]:.1f} | {times[2]:.1f} |", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", default="10,10", help="closure,pull load steps")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--dhat", type=float, default=0.1, help="dhat relative to the element size")
    ap.add_argument("--cases", default="none,rigid,soft",
                    help="comma-separated: none, rigid, soft, rigid+self, soft+self")
    ap.add_argument("--radial", type=int, default=16, help="soft disc: elements per radius")
    ap.add_argument("--scaling", default="", help="segment capacities to time, e.g. 400,800")
    args = ap.parse_args()
    steps = tuple(int(s) for s in args.steps.split(","))
    mesh = StructuredMesh(100, 52, 50.0, 26.0, 0.0, -18.0)
    rho = jnp.asarray(fin_ray_finger(mesh))
    print(f"# {datetime.date.today()} {platform.machine()} {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}; finger volume fraction {float(rho.mean()):.3f}, "
          f"steps {steps}, dhat_rel {args.dhat}")
    if args.scaling:
        contact_scaling(mesh, rho, [int(c) for c in args.scaling.split(",")])
    results = {}
    for contact in [c for c in args.cases.split(",") if c]:
        scene, path, poses = grasp_scene(mesh, steps, None if contact == "none" else contact,
                                         args.dhat, args.radial)
        simulate = make_simulator(scene)
        sim = jax.jit(lambda r, p, f=simulate, q=poses: f(r, p, pose_path=q))
        hist, t_first, t_warm = timed(sim, rho, path)
        iters = int(np.sum(hist.iterations))
        results[contact] = t_warm / iters
        print(f"contact={contact}: status {int(hist.status)} (failed step "
              f"{int(hist.failed_step)}), compile+run {t_first:.1f} s, run {t_warm:.2f} s, "
              f"{iters} Newton iterations ({t_warm / iters * 1e3:.1f} ms each), per step "
              f"{np.asarray(hist.iterations).tolist()}")
        if contact != "none":
            c = hist.contact
            print("  step  delta_y  delta_x  contact_N  pull_N  length_mm  min_dist  kappa  lag"
                  "  obj_energy_Nmm  self_pairs")
            for k in range(path.shape[0]):
                dy = -float(path[k, 2 * scene.mesh.nearest_node(S_NODE) + 1])
                dx = -float(path[k, 2 * scene.mesh.nearest_node(S_NODE)]) if poses is None \
                    else float(poses[k, 0, 0])
                fn = float(jnp.linalg.norm(c.force_normal[k]))
                pull = -float(jnp.sum(hist.reactions[k, :, 0]))
                print(f"  {k:4d} {dy:8.2f} {dx:8.2f} {fn:10.3f} {pull:7.3f} "
                      f"{float(c.length[k]):10.2f} {float(c.min_distance[k]):9.2e} "
                      f"{float(c.kappa[k]):6.0f} {int(c.friction_updates[k]):4d} "
                      f"{float(c.object_energy[k]):9.4f} {int(c.self_pairs[k]):5d}")
            if args.batch < 1:
                continue
            batch = jnp.stack([rho] * args.batch)
            vsim = jax.jit(jax.vmap(sim, (0, None)))
            hb, tb_first, tb_warm = timed(vsim, batch, path)
            print(f"  batch {args.batch}: compile+run {tb_first:.1f} s, run {tb_warm:.2f} s "
                  f"({tb_warm / args.batch:.2f} s per design), statuses "
                  f"{np.asarray(hb.status).tolist()}")
    for case in results:
        if case != "none" and "none" in results:
            print(f"time per Newton iteration, {case} / no contact: "
                  f"{results[case] / results['none']:.2f}")


if __name__ == "__main__":
    main()

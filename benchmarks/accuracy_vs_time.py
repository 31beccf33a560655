"""Finite-strain accuracy versus wall time: Cook's membrane, the elastica, a 100 x 50 solve.

* ``cook``: compressible Neo-Hookean Cook's membrane (plane strain, mu = 0.4225 MPa,
  nu = 0.3, 1 N vertical dead load on the right edge, 1 mm thick): tip (48, 60) vertical
  displacement against the Q4 / 2x2-Gauss reference values of two independent codes
  (13.0694 / 13.5770 / 13.7214 mm at 8 / 16 / 32 elements per side) and the code gallery's
  converged 14.33 mm; compile and warm wall time, Newton iterations.
* ``elastica``: L/h = 50 plane-stress cantilever under a dead tip load, tip deflection against
  Bisshopp & Drucker (1945) at alpha = P L^2 / (E I) = 1, 2, 5, 10, over mesh refinement.
* ``solve``: one Newton solve of a 100 x 50 Q4 plane-strain cantilever (small and large
  deflection): warm time and iterations, and the per-iteration linear solve of the assembled
  tangent with the block Cholesky against scipy ``spsolve`` (SuperLU).
* ``contact``: the fin-ray finger of ``benchmarks/contact_perf.py`` grasping the rigid disc
  (closure then pull): pressing force at the end of the closure and pull force at the end of
  the pull against a reference with small dhat and eps_v and many steps, for one setting
  changed at a time (dhat, kappa, eps_v, load steps, friction updates); warm wall time.

Usage::

    PYTHONPATH=. python benchmarks/accuracy_vs_time.py --cook 8,16,32,64 \
        --elastica 100x2,200x4,400x8,800x16 --solve
    PYTHONPATH=. python benchmarks/accuracy_vs_time.py --cook "" --elastica "" --contact \
        --contact-plot docs/img/contact_accuracy.png

OpenBLAS threads are pinned to 1 unless OPENBLAS_NUM_THREADS is set (small dense LAPACK
calls slow down badly with a thread pool on a shared machine).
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
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spl  # noqa: E402

import fem_jax  # noqa: E402, F401
from benchmarks.common import timed  # noqa: E402
from fem_jax.hyperelastic import ElasticTerm  # noqa: E402
from fem_jax.materials import Material  # noqa: E402
from fem_jax.mesh import StructuredMesh  # noqa: E402
from fem_jax.newton import NewtonConfig, newton_solve  # noqa: E402
from fem_jax.potential import IncrementalPotential, LoadTerm  # noqa: E402
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet  # noqa: E402
from fem_jax.solvers import solve_spd  # noqa: E402

COOK_REF = {8: 13.0694, 16: 13.5770, 32: 13.7214}
COOK_GALLERY = 14.33
ELASTICA = {1.0: 0.30172, 2.0: 0.49346, 5.0: 0.71379, 10.0: 0.81061}


def edge_load(mesh, total, edge="right"):
    """Consistent nodal forces ``[n_dofs]`` of a uniform vertical traction (total N)."""
    nodes = mesh.edge_nodes(edge)
    w = np.full(len(nodes), 1.0 / (len(nodes) - 1))
    w[[0, -1]] *= 0.5
    f = np.zeros(mesh.n_dofs)
    f[2 * nodes + 1] = total * w
    return f


def cook_mesh(n):
    """``n x n`` structured mapping of the trapezoid (0,0),(48,44),(48,60),(0,44) (mm)."""
    mesh = StructuredMesh(n, n)
    xi, eta = mesh.coords[:, 0], mesh.coords[:, 1]
    return mesh, np.stack([48.0 * xi, 44.0 * xi + eta * (44.0 - 28.0 * xi)], axis=1)


def bench_cook(sizes, n_steps, rtol):
    print(f"\n## Cook's membrane ({n_steps} load steps, Newton rtol {rtol:g})\n")
    print("| n x n | tip uy (mm) | reference | rel. diff | vs 14.33 | Newton its | "
          "compile+run (s) | warm (s) |")
    print("|---|---|---|---|---|---|---|---|")
    mu, nu = 0.4225, 0.3
    material = Material(E=2 * mu * (1 + nu), nu=nu, thickness=1.0)
    for n in sizes:
        mesh, coords = cook_mesh(n)
        tip = 2 * mesh.node_id(n, n) + 1
        dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                             np.zeros((n_steps, 1, 2)))
        scene = Scene(mesh, dirichlet, pad, 1, material, loads=True, coords=coords,
                      newton=NewtonConfig(rtol=rtol), record_dofs=np.array([tip]))
        loads = np.linspace(1, n_steps, n_steps)[:, None] / n_steps * edge_load(mesh, 1.0)[None]
        h, t_first, t_warm = timed(jax.jit(make_simulator(scene)), jnp.ones(mesh.shape),
                                    jnp.asarray(path), jnp.asarray(loads))
        uy = float(h.u[tip])
        ref = COOK_REF.get(n)
        rel = f"{uy / ref - 1:+.1e}" if ref else "-"
        print(f"| {n} | {uy:.4f} | {ref if ref else '-'} | {rel} | "
              f"{uy / COOK_GALLERY - 1:+.2%} | {int(np.sum(h.iterations))} | "
              f"{t_first:.2f} | {t_warm:.3f} |", flush=True)


def bench_elastica(sizes, n_steps):
    print(f"\n## Elastica (L/h = 50, plane stress, nu = 0.3, {n_steps} load steps to "
          f"alpha = 10)\n")
    print("| mesh | err a=1 | err a=2 | err a=5 | err a=10 | Newton its | compile+run (s) | "
          "warm (s) |")
    print("|---|---|---|---|---|---|---|---|")
    L, hgt, E = 50.0, 1.0, 1.0
    alphas = np.array(sorted(ELASTICA))
    lam = np.unique(np.concatenate([np.linspace(0, 10, n_steps + 1)[1:], alphas]))
    for nx, ny in sizes:
        mesh = StructuredMesh(nx, ny, L, hgt)
        right = mesh.edge_nodes("right")
        f = edge_load(mesh, -E * hgt ** 3 / 12 / L ** 2)
        dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                             np.zeros((len(lam), 1, 2)))
        scene = Scene(mesh, dirichlet, pad, 1,
                      Material(E=E, nu=0.3, plane="stress", thickness=1.0), loads=True,
                      record_dofs=2 * right + 1, newton=NewtonConfig(max_iters=60))
        h, t_first, t_warm = timed(jax.jit(make_simulator(scene)), jnp.ones(mesh.shape),
                                    jnp.asarray(path), jnp.asarray(lam[:, None] * f))
        v = -np.asarray(h.u_record).mean(axis=1) / L
        errs = [v[int(np.argmin(np.abs(lam - a)))] / ELASTICA[a] - 1 for a in alphas]
        print(f"| {nx}x{ny} | " + " | ".join(f"{e:+.2%}" for e in errs)
              + f" | {int(np.sum(h.iterations))} | {t_first:.2f} | {t_warm:.3f} |",
              flush=True)


def _assemble(mesh, ke, fixed):
    ed = mesh.element_dofs
    rows, cols = np.repeat(ed, 8, axis=1).ravel(), np.tile(ed, (1, 8)).ravel()
    k = sp.csr_matrix((np.asarray(ke).ravel(), (rows, cols)), shape=(mesh.n_dofs,) * 2)
    free = ~fixed
    return k[free][:, free].tocsc()


def bench_solve(repeats):
    print("\n## One Newton solve, 100 x 50 Q4 plane-strain cantilever (100 x 50 mm, E = 1 MPa,"
          " nu = 0.3)\n")
    print("| tip load (N) | tip uy (mm) | Newton its | compile+run (s) | warm (s) | "
          "block Cholesky / it (ms) | scipy spsolve / it (ms) |")
    print("|---|---|---|---|---|---|---|")
    mesh = StructuredMesh(100, 50, 100.0, 50.0)
    term = ElasticTerm.create(mesh, Material(E=1.0, nu=0.3, thickness=1.0))
    pot = IncrementalPotential((term, LoadTerm()))
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    rho = jnp.ones(mesh.shape)
    tip = 2 * mesh.node_id(100, 25) + 1

    @jax.jit
    def solve(f):
        data = {"densities": rho, "f_ext": f}
        return newton_solve(pot, mesh, solve_spd, data, jnp.zeros(mesh.n_dofs),
                            jnp.asarray(fixed), jnp.zeros(mesh.n_dofs),
                            force_scale=jnp.linalg.norm(f))

    lin = jax.jit(lambda ke, b: solve_spd(mesh, ke, jnp.asarray(fixed), b))
    for total in (-1e-3, -0.5):
        f = jnp.asarray(edge_load(mesh, total))
        r, t_first, t_warm = timed(solve, f)
        ke = term.element_hessians(r.u, {"densities": rho})
        b = jnp.where(jnp.asarray(fixed), 0.0, f)
        jax.block_until_ready(lin(ke, b))
        t = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(lin(ke, b))
        t_lin = (time.perf_counter() - t) / repeats
        ka = _assemble(mesh, ke, fixed)
        bf = np.asarray(b)[~fixed]
        t = time.perf_counter()
        for _ in range(repeats):
            spl.spsolve(ka, bf)
        t_sp = (time.perf_counter() - t) / repeats
        print(f"| {total:g} | {float(r.u[tip]):.4f} | {int(r.iterations)} | {t_first:.2f} | "
              f"{t_warm:.3f} | {1e3 * t_lin:.1f} | {1e3 * t_sp:.1f} |", flush=True)


def finger_densities(mesh, sub=4):
    """A Fin-Ray-like finger on a 60 x 30 mm domain: two 2 mm beams from the left edge meeting
    at the tip (59, 15), four 1.5 mm ribs; element densities = area fraction (``sub x sub``
    samples per element), ``[nely, nelx]``."""
    segs = [((1.0, 2.0), (59.0, 15.0), 1.0), ((1.0, 28.0), (59.0, 15.0), 1.0),
            ((0.0, 2.0), (0.0, 28.0), 1.5)]
    for x in (12.0, 24.0, 36.0, 48.0):
        y_lo = 2.0 + 13.0 * (x - 1.0) / 58.0
        segs.append(((x, y_lo), (x, 30.0 - y_lo), 0.75))
    o = (np.arange(sub) + 0.5) / sub
    gx = (np.arange(mesh.nelx)[:, None] + o[None]).reshape(-1) * mesh.hx
    gy = (np.arange(mesh.nely)[:, None] + o[None]).reshape(-1) * mesh.hy
    px, py = np.meshgrid(gx, gy)
    inside = np.zeros(px.shape, bool)
    for (ax, ay), (bx, by), r in segs:
        dx, dy = bx - ax, by - ay
        t = np.clip(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
        inside |= (px - ax - t * dx) ** 2 + (py - ay - t * dy) ** 2 <= r * r
    return inside.reshape(mesh.nely, sub, mesh.nelx, sub).mean(axis=(1, 3))


def finger_run(nelx, n_steps, rtol, dtype, stroke=6.0, batch=0):
    """Finger pushed by a pad on its lower beam: returns (tip uy, pad force y, its, first, warm).

    With ``batch > 0`` the simulation is vmapped over ``batch`` strokes in [0.9, 1.1] x stroke
    and ``(None, None, its, first, warm)`` is returned."""
    mesh = StructuredMesh(nelx, nelx // 2, 60.0, 30.0)
    rho = finger_densities(mesh)
    clamp = mesh.nodes_in_box(0.0, 1.5, 0.0, 30.0)
    push = mesh.nodes_near((30.0, 8.9), 1.5)
    push = push[~np.isin(push, clamp)]
    s = np.linspace(0, 1, n_steps + 1)[1:]
    tr = np.zeros((n_steps, 2, 2))
    tr[:, 1, 1] = stroke * s
    dirichlet, pad, path = pad_dirichlet(mesh, [clamp, push], tr)
    tip = mesh.nearest_node((59.0, 15.0))
    scene = Scene(mesh, dirichlet, pad, 2, Material(E=1.5, nu=0.45, thickness=20.0),
                  newton=NewtonConfig(rtol=rtol, max_iters=60),
                  record_dofs=np.array([2 * tip + 1]))
    sim = make_simulator(scene)
    rho_j = jnp.asarray(rho, dtype)
    if batch:
        paths = jnp.asarray(path[None] * np.linspace(0.9, 1.1, batch)[:, None, None], dtype)
        h, t_first, t_warm = timed(jax.jit(jax.vmap(sim, in_axes=(None, 0))), rho_j, paths)
        return None, None, int(np.max(np.sum(h.iterations, axis=1))), t_first, t_warm
    h, t_first, t_warm = timed(jax.jit(sim), rho_j, jnp.asarray(path, dtype))
    ok = int(h.status) == 0
    return (float(h.u_record[-1, 0]) if ok else np.nan,
            float(h.reactions[-1, 1, 1]) if ok else np.nan,
            int(np.sum(h.iterations)), t_first, t_warm)


def bench_finger(levels, ref_level, batch, plot):
    print("\n## Fin-Ray-like finger, 6 mm push on the lower beam (E = 1.5 MPa, nu = 0.45, "
          "20 mm deep, plane strain)\n")
    ref = finger_run(ref_level, 40, 1e-10, jnp.float64)
    print(f"reference: {ref_level}x{ref_level // 2} elements, 40 steps, rtol 1e-10: tip uy "
          f"{ref[0]:.5f} mm, pad force {ref[1]:.5f} N, {ref[2]} Newton its, warm {ref[4]:.2f} s\n")
    print("| mesh | steps | rtol | dtype | tip uy (mm) | err tip | pad force (N) | err force | "
          "Newton its | compile+run (s) | warm (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    mid = levels[len(levels) // 2]
    runs = [(n, 20, 1e-8, jnp.float64) for n in levels]
    runs += [(mid, 20, r, jnp.float64) for r in (1e-4, 1e-6)]
    runs += [(mid, k, 1e-8, jnp.float64) for k in (5, 10)]
    # float32: the gradient round-off floor is ~1e-4 to 1e-3 of the reactions (rtol 3e-4 stalls)
    runs += [(n, 20, 1e-3, jnp.float32) for n in (levels[0], mid, levels[-1])]
    rows = []
    for n, k, r, dt in runs:
        tip, force, its, t_first, t_warm = finger_run(n, k, r, dt)
        e_tip, e_f = abs(tip / ref[0] - 1), abs(force / ref[1] - 1)
        rows.append((n, k, r, dt, e_tip, e_f, t_warm))
        print(f"| {n}x{n // 2} | {k} | {r:g} | {jnp.dtype(dt).name} | {tip:.5f} | {e_tip:.2e} | "
              f"{force:.5f} | {e_f:.2e} | {its} | {t_first:.2f} | {t_warm:.3f} |", flush=True)
    if batch:
        n = levels[-1]
        _, _, its1, _, t1 = finger_run(n, 20, 1e-8, jnp.float64)
        _, _, its, t_first, t_warm = finger_run(n, 20, 1e-8, jnp.float64, batch=batch)
        print(f"\nbatch of {batch} strokes at {n}x{n // 2}: warm {t_warm:.2f} s "
              f"({t_warm / batch:.2f} s per design; single design {t1:.2f} s, {its1} its; "
              f"slowest member {its} its), compile+run {t_first:.2f} s")
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        groups = {"mesh (20 steps, rtol 1e-8)": [], "rtol (60x30)": [], "steps (60x30)": [],
                  "float32 (rtol 1e-3)": []}
        for i, (n, k, r, dt, _, e_f, t) in enumerate(rows):
            key = ("float32 (rtol 1e-3)" if dt == jnp.float32 else "mesh (20 steps, rtol 1e-8)"
                   if i < len(levels) else "rtol (60x30)" if k == 20 else "steps (60x30)")
            label = (f"{n}x{n // 2}" if key.startswith(("mesh", "float32"))
                     else f"{r:g}" if key.startswith("rtol") else f"{k} steps")
            groups[key].append((t, max(e_f, 1e-9), label))
        for (key, pts), marker in zip(groups.items(), "osD^", strict=True):
            if not pts:
                continue
            ts, es, labels = zip(*pts, strict=True)
            ax.loglog(ts, es, marker=marker, linestyle="-" if key.startswith("mesh") else "",
                      label=key)
            for t, e, lab in pts:
                ax.annotate(lab, (t, e), textcoords="offset points", xytext=(4, 4), fontsize=7)
        ax.legend(fontsize=8)
        ax.set_xlabel("warm wall time (s)")
        ax.set_ylabel("relative error of the pad force")
        ax.set_title("Finger under a 6 mm push: error against a converged reference")
        fig.tight_layout()
        fig.savefig(plot, dpi=120)
        print(f"\nplot written to {plot}")


CONTACT_DEFAULT = {"dhat_rel": 0.1, "kappa_pressure": 0.1, "eps_v_rel": 0.01, "steps": (10, 10),
                   "friction_iterations": 3}
CONTACT_REFERENCE = {"dhat_rel": 0.05, "kappa_pressure": 0.1, "eps_v_rel": 1e-3,
                     "steps": (20, 20), "friction_iterations": 5}
CONTACT_VARIANTS = [("default", {}), ("dhat_rel", {"dhat_rel": 0.2}),
                    ("dhat_rel", {"dhat_rel": 0.05}), ("kappa_pressure", {"kappa_pressure": 0.01}),
                    ("kappa_pressure", {"kappa_pressure": 1.0}), ("eps_v_rel", {"eps_v_rel": 0.1}),
                    ("eps_v_rel", {"eps_v_rel": 1e-3}), ("steps", {"steps": (5, 5)}),
                    ("steps", {"steps": (20, 20)}), ("friction_iterations",
                                                     {"friction_iterations": 1})]


def contact_run(settings):
    """``(pressing force, pull force, Newton iterations, first, warm seconds)`` of one grasp."""
    from benchmarks.common import fin_ray_finger, grasp_scene

    mesh = StructuredMesh(100, 52, 50.0, 26.0, 0.0, -18.0)
    rho = jnp.asarray(fin_ray_finger(mesh))
    opts = dict(settings)
    steps, dhat = opts.pop("steps"), opts.pop("dhat_rel")
    scene, path, _ = grasp_scene(mesh, steps, "rigid", dhat, **opts)
    hist, t_first, t_warm = timed(jax.jit(make_simulator(scene)), rho, path)
    assert int(hist.status) == 0, int(hist.status)
    press = float(jnp.linalg.norm(hist.contact.force_normal[steps[0] - 1]))
    pull = -float(jnp.sum(hist.reactions[-1, :, 0]))
    return press, pull, int(jnp.sum(hist.iterations)), t_first, t_warm


def bench_contact(plot):
    print("\n## Contact settings: fin-ray finger on the rigid disc (closure 5 mm, pull 10 mm)")
    ref = contact_run(CONTACT_REFERENCE)
    print(f"reference {CONTACT_REFERENCE}: pressing {ref[0]:.4f} N, pull {ref[1]:.4f} N, "
          f"{ref[2]} its, warm {ref[4]:.1f} s")
    print("| changed | value | pressing (N) | error | pull (N) | error | Newton its | warm (s) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    rows = []
    for name, change in CONTACT_VARIANTS:
        settings = dict(CONTACT_DEFAULT, **change)
        press, pull, its, _, t_warm = contact_run(settings)
        e_press, e_pull = abs(press / ref[0] - 1), abs(pull / ref[1] - 1)
        value = change.get(name, "") if change else ""
        rows.append((name, value, e_press, e_pull, t_warm))
        print(f"| {name} | {value} | {press:.4f} | {e_press:.2%} | {pull:.4f} | {e_pull:.2%} | "
              f"{its} | {t_warm:.1f} |", flush=True)
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        for name, value, e_press, e_pull, t in rows:
            ax.loglog(t, max(e_pull, 1e-5), "o", color="C0")
            ax.loglog(t, max(e_press, 1e-5), "s", color="C1")
            ax.annotate(f"{name} {value}", (t, max(e_pull, 1e-5)), textcoords="offset points",
                        xytext=(4, 4), fontsize=7)
        ax.plot([], [], "o", color="C0", label="pull force")
        ax.plot([], [], "s", color="C1", label="pressing force")
        ax.legend(fontsize=8)
        ax.set_xlabel("warm wall time (s)")
        ax.set_ylabel("relative error against the reference")
        ax.set_title("Fin-ray grasp: contact settings, error against time")
        fig.tight_layout()
        fig.savefig(plot, dpi=120)
        print(f"\nplot written to {plot}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cook", default="8,16,32", help="Cook mesh sizes n (n x n)")
    ap.add_argument("--cook-steps", type=int, default=2)
    ap.add_argument("--cook-rtol", type=float, default=1e-10)
    ap.add_argument("--elastica", default="100x2,200x4,400x8", help="meshes nx x ny")
    ap.add_argument("--elastica-steps", type=int, default=10)
    ap.add_argument("--solve", action="store_true", help="100 x 50 Newton solve timing")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--finger", default="", help="finger mesh levels nelx, e.g. 40,60,100")
    ap.add_argument("--finger-ref", type=int, default=140, help="reference mesh nelx")
    ap.add_argument("--batch", type=int, default=0, help="finger batch size at the finest level")
    ap.add_argument("--plot", default="", help="PNG path for the finger error-vs-time plot")
    ap.add_argument("--contact", action="store_true", help="contact settings on the grasp")
    ap.add_argument("--contact-plot", default="", help="PNG path for the contact plot")
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"# accuracy_vs_time  {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC"
          f"  {platform.processor() or platform.machine()}  {os.cpu_count()} cores  "
          f"load {load[0]:.1f}  jax {jax.__version__} {jax.default_backend()}")
    if args.cook:
        bench_cook([int(s) for s in args.cook.split(",")], args.cook_steps, args.cook_rtol)
    if args.elastica:
        sizes = [tuple(int(v) for v in s.split("x")) for s in args.elastica.split(",")]
        bench_elastica(sizes, args.elastica_steps)
    if args.solve:
        bench_solve(args.repeats)
    if args.finger:
        bench_finger([int(v) for v in args.finger.split(",")], args.finger_ref, args.batch,
                     args.plot)
    if args.contact:
        bench_contact(args.contact_plot)
    print(f"\nload at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

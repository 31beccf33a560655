"""What several benchmarks share: the hand-made fin-ray finger, its grasp scene on the large
rigid or soft disc, a timer that separates the first call (compile) from a warm one, and the
harness that runs two programs of one grasp task side by side on saved designs.

Used by ``contact_perf.py`` and ``accuracy_vs_time.py`` (the scene is described in
``contact_perf.py``'s docstring), ``elastic_subset.py`` and ``elastic_gradient.py``.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from fem_jax.contact import ContactModel, Disc, Wall
from fem_jax.contact.soft import SoftDisc
from fem_jax.materials import Material
from fem_jax.simulate import Scene, pad_dirichlet
from pdns_jax.design.geometry import rectangle_minus_discs
from pdns_jax.design.phenotype import admissible_fraction

DOMAIN = (0.0, 50.0, -18.0, 8.0)
DISC = (28.0, -18.0, 17.5)
F_NODE, S_NODE = (0.0, 8.0), (0.0, -6.0)


def fin_ray_finger(mesh):
    """Densities ``[52, 100]`` of a hand-made fin-ray finger (exact area fractions)."""
    cx, cy, r = DISC
    band = shapely.box(0.0, 5.5, 49.0, 8.0)
    pillar = shapely.box(46.0, -17.5, 49.0, 8.0)
    ang = np.radians(np.linspace(150.0, 20.0, 14))
    arc = [(cx + 19.6 * np.cos(a), cy + 19.6 * np.sin(a)) for a in ang]
    flank = shapely.LineString([S_NODE] + arc + [(47.0, -11.0)]).buffer(1.2)
    ribs = [shapely.LineString([p, (p[0] + 3.0, 6.0)]).buffer(0.7) for p in arc[2::3]]
    base = shapely.box(0.0, -7.5, 1.5, -4.5)
    shape = shapely.union_all([band, pillar, flank, base, *ribs])
    region = rectangle_minus_discs(DOMAIN, [DISC], clearance=0.5).intersection(
        shapely.box(0.0, -17.5, 50.0, 8.0))
    return admissible_fraction(mesh, shape.intersection(region))


def grasp_scene(mesh, steps, contact, dhat_rel, radial=16, delta_y=5.0, delta_x=10.0,
                **options):
    """``contact``: ``None``, ``"rigid"`` or ``"soft"``, with ``"+self"`` for self-contact, or
    ``"rigid+moving"``; ``options`` go to ContactModel. Returns ``(scene, path, pose_path)``,
    ``pose_path`` ``None`` unless the disc moves."""
    moving = contact == "rigid+moving"
    if moving:
        contact, options = "rigid", dict(options, moving=(1,))
    if contact is not None and contact.endswith("+self"):
        contact, options = contact[: -len("+self")], dict(options, self_contact=True)
    n_close, n_pull = steps
    n = n_close + n_pull
    tr = np.zeros((n, 2, 2))
    s = np.arange(1, n + 1)
    tr[:, 1, 1] = -delta_y * np.minimum(s / n_close, 1.0)
    pull = delta_x * np.clip((s - n_close) / max(n_pull, 1), 0.0, 1.0)
    poses = None
    if moving:  # the disc moves away instead of the finger
        poses = jnp.asarray(np.stack([pull, 0.0 * pull, 0.0 * pull], axis=1)[:, None])
    else:
        tr[:, :, 0] = -pull[:, None]
    pads = [mesh.nodes_near(F_NODE, 1.0), mesh.nodes_near(S_NODE, 1.0)]
    dirichlet, pad, path = pad_dirichlet(mesh, pads, tr)
    wall = Wall((0.0, 1.0), DOMAIN[2])
    model = None
    if contact == "rigid":
        model = ContactModel((wall, Disc(DISC[:2], DISC[2], mu=0.5)), dhat_rel=dhat_rel,
                             **options)
    elif contact == "soft":
        soft = SoftDisc(DISC[:2], DISC[2], Material(E=0.5), n_radial=radial, mu=0.5)
        model = ContactModel((wall,), dhat_rel=dhat_rel, soft=soft, **options)
    return Scene(mesh, dirichlet, pad, 2, Material(), contact=model), jnp.asarray(path), poses


def timed(fn, *args):
    """``(result, first-call seconds (compile + run), warm seconds)``."""
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    t1 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, t1 - t, time.perf_counter() - t1


def timed_repeats(fn, arg, repeats):
    """``(last result, first-call seconds (compile + run), [seconds of each of `repeats` warm
    calls])`` of ``fn(arg)``."""
    t = time.perf_counter()
    out = jax.block_until_ready(fn(arg))
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - t)
    return out, first, times


def side_by_side_parser(doc: str, n: int) -> argparse.ArgumentParser:
    """Options of a side-by-side grasp benchmark: config, overrides, saved designs, how many,
    repeats."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--designs", default="benchmarks/data/grasp_designs.npz")
    ap.add_argument("--n", type=int, default=n)
    ap.add_argument("--repeats", type=int, default=2)
    return ap


def saved_bodies(task, designs: str, n: int):
    """``[n, nely, nelx]`` simulated bodies of the first ``n`` designs saved in ``designs``."""
    saved = np.load(designs)
    nodes, alive = (jnp.asarray(saved[k][:n]) for k in ("nodes", "alive"))
    return jax.jit(jax.vmap(lambda nd, a: task.body(task.design(nd, a)[1])))(nodes, alive)


def side_by_side(runs, rho, repeats: int):
    """Each design of ``rho`` through every one-design program of ``runs`` (``r -> (values
    [1], status [1], history)``, as ``GraspTask.simulate`` of ``r[None]``), alternating per
    design, the fastest of ``repeats`` each. Compiles each program first. Returns seconds,
    objective values and Newton iterations, each ``[len(runs), n_designs]``."""
    for run in runs:
        jax.block_until_ready(run(rho[0]))
    times = np.full((len(runs), rho.shape[0]), np.inf)
    values = np.zeros((len(runs), rho.shape[0]))
    iterations = np.zeros((len(runs), rho.shape[0]), int)
    for i in range(rho.shape[0]):
        for _ in range(repeats):
            for k, run in enumerate(runs):
                t0 = time.perf_counter()
                value, _, hist = jax.block_until_ready(run(rho[i]))
                times[k, i] = min(times[k, i], time.perf_counter() - t0)
                values[k, i] = float(value[0])
                iterations[k, i] = int(np.sum(hist["iterations"]))
    return times, values, iterations

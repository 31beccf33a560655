"""Pictures of one design, as the paper's Fig. 1 A-C, plus its density field.

Host-side (matplotlib, Agg backend): nothing here is jitted.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402

from pdns_jax.geometry import topology  # noqa: E402
from pdns_jax.graph import decode_graph  # noqa: E402
from pdns_jax.phenotype import densities  # noqa: E402

_MATERIAL = "#4a6fa5"


def _frame(ax, space, title):
    xmin, xmax, ymin, ymax = space.bounds
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10, loc="left")
    ax.set_xlabel("x (mm)")


def _draw_region(ax, region):
    if region is None:
        return
    for ring in shapely.get_rings(region):
        xy = np.asarray(ring.coords)
        ax.plot(xy[:, 0], xy[:, 1], color="0.6", lw=0.8)


def _draw_polygon(ax, shape, color):
    polygons = getattr(shape, "geoms", [shape])
    for poly in polygons:
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        ext = np.asarray(poly.exterior.coords)
        ax.fill(ext[:, 0], ext[:, 1], color=color, lw=0)
        for hole in poly.interiors:
            xy = np.asarray(hole.coords)
            ax.fill(xy[:, 0], xy[:, 1], color="white", lw=0)


def plot_design(nodes, alive, space, rasteriser=None, region=None, path=None):
    """Draw one design: A genotype, B graph phenotype, C topology phenotype, D densities.

    Args:
      nodes: ``[n_max, 4]`` genes; alive: bool ``[n_max]``; space: its ``DesignSpace``.
      rasteriser: a ``Rasteriser`` for panel D (omitted when None).
      region: admissible region (Shapely) drawn as an outline and used to clip panel C.
      path: write the figure there (PNG/SVG/PDF by extension) when given.

    Returns the matplotlib ``Figure``.
    """
    nodes = np.asarray(nodes, dtype=float)
    alive = np.asarray(alive, dtype=bool)
    graph = decode_graph(nodes, alive, space)
    host = type(graph)(*(np.asarray(x) for x in graph))
    pos = host.positions
    fixed = np.asarray(space.fixed_mask)
    n_panels = 4 if rasteriser is not None else 3
    width, height = space.extent
    cols = 2 if n_panels == 4 else 3
    rows = n_panels // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.0 * cols, rows * (5.0 * height / width + 0.9)))
    axes = np.ravel(axes)

    ax = axes[0]
    _frame(ax, space, "A  genotype")
    _draw_region(ax, region)
    size = 10 + 80 * nodes[:, 2]
    sc = ax.scatter(pos[alive, 0], pos[alive, 1], s=size[alive], c=nodes[alive, 3],
                    cmap="viridis", vmin=0, vmax=1, edgecolors="k", linewidths=0.4)
    ax.scatter(pos[~alive, 0], pos[~alive, 1], s=size[~alive], facecolors="none",
               edgecolors="0.75", linewidths=0.5)
    ax.scatter(pos[fixed, 0], pos[fixed, 1], s=90, marker="s", facecolors="none",
               edgecolors="crimson", linewidths=1.2)
    fig.colorbar(sc, ax=ax, shrink=0.6, label="$w_{th}$ (size: $w_d$)")

    ax = axes[1]
    _frame(ax, space, "B  graph phenotype")
    _draw_region(ax, region)
    i, j = np.nonzero(np.triu(host.adjacency, 1))
    for a, b in zip(i, j, strict=True):
        ax.plot(pos[[a, b], 0], pos[[a, b], 1], color="k", lw=0.4 + 2.0 * host.thickness[a, b]
                / space.th_max)
    pruned = alive & ~host.kept
    ax.scatter(pos[host.kept, 0], pos[host.kept, 1], s=12, color="k", zorder=3)
    ax.scatter(pos[pruned, 0], pos[pruned, 1], s=12, color="0.7", zorder=3)
    ax.scatter(pos[fixed, 0], pos[fixed, 1], s=60, marker="s", color="crimson", zorder=4)

    ax = axes[2]
    _frame(ax, space, "C  topology phenotype")
    _draw_region(ax, region)
    shape = topology(host, region)
    _draw_polygon(ax, shape, _MATERIAL)
    ax.text(0.02, 0.02, f"area {shape.area:.1f} mm$^2$", transform=ax.transAxes, fontsize=8)

    if rasteriser is not None:
        ax = axes[3]
        _frame(ax, space, "D  element densities")
        mesh = rasteriser.mesh
        rho = np.asarray(densities(graph, rasteriser))
        im = ax.imshow(rho, origin="lower", cmap="Greys", vmin=0, vmax=1,
                       extent=(mesh.x0, mesh.x0 + mesh.width, mesh.y0, mesh.y0 + mesh.height))
        _draw_region(ax, region)
        fig.colorbar(im, ax=ax, shrink=0.6, label=r"$\rho$")
    for ax in axes[::cols]:
        ax.set_ylabel("y (mm)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig


def _front_of(rec) -> np.ndarray:
    return np.isinf(rec["fitness"]) & (rec["constraints"] <= 0) & np.isfinite(
        rec["objectives"]).all(1)


def plot_run(run_dir, *, gallery_size: int = 6, seed: int = 0) -> list:
    """Plots of a finished (or interrupted) run into ``RUN_DIR/plots``; returns the paths.

    ``progress.png``: hypervolume and front size over generations; ``front.png``: the final
    population's objectives (front highlighted; objective against volume fraction for one
    objective); ``gallery.png``: the best front design and a random sample of the others as
    topology phenotypes.
    """
    import tomllib
    from pathlib import Path

    from pdns_jax import config as config_lib
    from pdns_jax.metrics import hypervolume
    from pdns_jax.results import load
    from pdns_jax.tasks import make_task

    run_dir = Path(run_dir)
    res = load(run_dir)
    gens = res["generations"]
    if not gens:
        raise ValueError(f"{run_dir}: no generation logged yet")
    config = config_lib.from_dict(tomllib.loads(str(res["attrs"]["config"])))
    task = make_task(config)
    ref = np.asarray(res["attrs"]["hv_reference"])
    out = run_dir / "plots"
    out.mkdir(exist_ok=True)
    paths = []

    g = np.array([r["generation"] for r in gens])
    hv = [hypervolume(r["objectives"], ref, r["constraints"]) for r in gens]
    n_front = [int(_front_of(r).sum()) for r in gens]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    a1.plot(g, hv, marker=".")
    a1.set(xlabel="generation", ylabel="hypervolume", title="hypervolume (feasible)")
    a2.plot(g, n_front, marker=".", color="C1")
    a2.set(xlabel="generation", ylabel="designs", title="feasible non-dominated front")
    fig.tight_layout()
    paths.append(out / "progress.png")
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)

    last = gens[-1]
    f, front = last["objectives"], _front_of(last)
    import jax

    rho = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))(last["nodes"], last["alive"])
    volume = np.asarray(rho).mean(axis=(1, 2))
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    if f.shape[1] == 1:
        ax.scatter(volume[~front], f[~front, 0], s=10, color="0.6", label="population")
        ax.scatter(volume[front], f[front, 0], s=18, color="C3", label="front")
        ax.axvline(task.problem.volfrac, color="k", lw=0.6, ls="--", label="volume limit")
        ax.set(xlabel="volume fraction", ylabel=f"{task.problem.kind} objective")
        if (f[:, 0] > 0).all():
            ax.set_yscale("log")
    else:
        ax.scatter(f[~front, 0], f[~front, 1], s=10, color="0.6", label="population")
        ax.scatter(f[front, 0], f[front, 1], s=18, color="C3", label="front")
        ax.set(xlabel="objective 1", ylabel="objective 2")
    ax.set_title(f"{task.name}: generation {last['generation']}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "front.png")
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)

    chosen = np.nonzero(front)[0]
    chosen = chosen[np.unique(f[chosen], axis=0, return_index=True)[1]]  # one per clone group
    if chosen.size == 0:
        chosen = np.argsort(f[:, 0])[:1]
    best = chosen[np.argmin(f[chosen, 0])]
    rest = np.random.default_rng(seed).permutation(chosen[chosen != best])[: gallery_size - 1]
    picks = [best, *rest]
    cols = min(3, len(picks))
    rows = -(-len(picks) // cols)
    mesh = task.problem.mesh
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, rows * (4.2 * mesh.height
                                                                      / mesh.width + 0.6)))
    axes = np.atleast_1d(axes).ravel()
    for ax, i in zip(axes, picks, strict=False):
        graph = decode_graph(last["nodes"][i], last["alive"][i], task.space)
        shape = topology(type(graph)(*(np.asarray(x) for x in graph)),
                         shapely.box(mesh.x0, mesh.y0, mesh.x0 + mesh.width,
                                     mesh.y0 + mesh.height))
        _draw_polygon(ax, shape, _MATERIAL)
        ax.set_xlim(mesh.x0, mesh.x0 + mesh.width)
        ax.set_ylim(mesh.y0, mesh.y0 + mesh.height)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        tag = "best" if i == best else "front"
        ax.set_title(f"{tag}: f = {f[i, 0]:.4g}, V = {volume[i]:.2f}", fontsize=9)
    for ax in axes[len(picks):]:
        ax.axis("off")
    fig.tight_layout()
    paths.append(out / "gallery.png")
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)
    return paths


def main(argv=None) -> int:
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m pdns_jax.plot",
                                     description="Plots of a run folder into RUN_DIR/plots.")
    parser.add_argument("run_dir")
    args = parser.parse_args(argv)
    try:
        for path in plot_run(args.run_dir):
            print(path)
    except (FileNotFoundError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Pareto analysis of a run (paper section "Pareto-optimal solutions"):
``python -m pdns_jax.analyse RUN_DIR``.

Host code on the last logged generation of ``RUN_DIR/results.h5`` (the final population of a
finished run). The population is its feasible designs with finite objectives; the front is
their non-dominated subset; the elites are the ``k`` best designs per objective (``k = 8``, the
paper's "specialists"), distinct designs only. Clones (equal objectives) count in the front
size but once in the statistics of the front. Computed:

- the front size against the population size;
- PCA of the front's objectives, each standardised (zero mean, unit standard deviation; an
  objective constant on the front is only centred): explained variance of PC1 and of PC1 + PC2,
  the components' loadings (which objectives each separates), and the front and the elites
  projected on the first two components;
- Pearson correlation matrices of the objectives over the population and over the front (an
  entry is None where an objective is constant);

Writes ``RUN_DIR/analysis/analysis.json``, ``pca.png``, ``correlations.png`` and
``elites.png`` (each elite's exact topology), and prints the paper's figures beside ours.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from pdns_jax.analysis.fidelity import fidelity_by_generation, fidelity_lines, plot_fidelity
from pdns_jax.runtime.cli import ArgumentParser

# The paper's figures (section "Pareto-optimal solutions", 4-objective run, N = 300).
PAPER = {"front_size": 89, "population_size": 300, "pc1": 0.578, "pc12": 0.813,
         "population_correlation": 0.7, "front_correlation_with_f4": -0.5}


def feasible_population(record: dict) -> np.ndarray:
    """``[N]`` bool: feasible rows with finite objectives of a logged generation."""
    return (np.asarray(record["constraints"]) <= 0) & np.isfinite(
        np.asarray(record["objectives"])).all(1)


def nondominated(objectives: np.ndarray) -> np.ndarray:
    """``[N]`` bool: finite rows of ``objectives [N, m]`` (minimised) that no other row
    dominates; equal rows do not dominate each other
    (:func:`pdns_jax.search.metrics.nondominated_mask`
    on the host)."""
    from pdns_jax.search.metrics import nondominated_mask

    f = np.asarray(objectives, float)
    if f.shape[0] == 0:
        return np.zeros(0, bool)
    return np.asarray(nondominated_mask(f))


def elites(objectives: np.ndarray, k: int) -> list[np.ndarray]:
    """Per objective, the indices of the ``k`` best rows of ``objectives [N, m]`` among
    distinct rows (clones count once), best first."""
    f = np.asarray(objectives, float)
    distinct = np.sort(np.unique(f, axis=0, return_index=True)[1])
    return [distinct[np.argsort(f[distinct, j], kind="stable")[:k]] for j in range(f.shape[1])]


def pca(objectives: np.ndarray) -> dict:
    """PCA of standardised ``objectives [F, m]``: ``explained [min(F, m)]`` variance ratios
    (sorted), ``components`` (rows), ``mean``, ``scale`` (the transform: ``(f - mean) / scale
    @ components.T``). An objective constant up to round-off is only centred."""
    f = np.asarray(objectives, float)
    mean = f.mean(0)
    std = f.std(0)
    scale = np.where(std > 1e-12 * np.maximum(np.abs(f).max(0), 1e-300), std, 1.0)
    z = (f - mean) / scale
    _, s, vt = np.linalg.svd(z, full_matrices=False)
    var = s ** 2
    total = var.sum()
    explained = var / total if total > 0 else np.zeros_like(var)
    return {"explained": explained, "components": vt, "mean": mean, "scale": scale}


def correlations(objectives: np.ndarray) -> np.ndarray:
    """``[m, m]`` Pearson correlations of the columns of ``objectives [N, m]``; NaN where a
    column is constant (or N < 2)."""
    f = np.asarray(objectives, float)
    m = f.shape[1]
    if f.shape[0] < 2:
        return np.full((m, m), np.nan)
    c = f - f.mean(0)
    norm = np.sqrt((c ** 2).sum(0))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (c.T @ c) / np.outer(norm, norm)
    r[~np.isfinite(r)] = np.nan
    return np.clip(r, -1.0, 1.0)


def _json_matrix(r: np.ndarray) -> list:
    return [[None if np.isnan(v) else round(float(v), 6) for v in row] for row in r]


def analyse(res: dict, names, k: int = 8) -> dict:
    """The figures of the module docstring for a loaded results file ``res``
    (:func:`pdns_jax.runtime.results.load`); JSON-ready, plus ``_arrays`` for the plots."""
    last = res["generations"][-1]
    ok = np.nonzero(feasible_population(last))[0]
    f_pop = np.asarray(last["objectives"], float)[ok]
    front = ok[nondominated(f_pop)] if len(ok) else ok
    f_front = np.unique(np.asarray(last["objectives"], float)[front], axis=0)  # distinct
    elite_rows = [ok[e] for e in elites(f_pop, k)] if len(ok) else [ok for _ in names]
    out = {
        "generation": int(last["generation"]), "n_evals": int(last["n_evals"]),
        "objective_names": list(names),
        "population_size": int(len(last["objectives"])), "feasible": int(len(ok)),
        "front_size": int(len(front)),
        "distinct_front_size": int(len(f_front)),
        "front": [int(i) for i in front],
        "elites": {n: [int(i) for i in e] for n, e in zip(names, elite_rows, strict=True)},
        "population_correlation": _json_matrix(correlations(f_pop)),
        "front_correlation": _json_matrix(correlations(f_front)),
        "pc1": None, "pc12": None, "explained_variance": None, "components": None,
    }
    arrays = {"objectives": np.asarray(last["objectives"], float), "front": front,
              "elites": elite_rows}
    if len(f_front) >= 2 and len(names) >= 2:
        p = pca(f_front)
        ex = p["explained"]
        out.update(pc1=float(ex[0]), pc12=float(ex[:2].sum()),
                   explained_variance=[float(v) for v in ex],
                   components=_json_matrix(p["components"]))
        arrays["pca"] = p
    out["_arrays"] = arrays
    return out


def _matrix(rows) -> np.ndarray:
    return np.asarray([[np.nan if v is None else v for v in row] for row in rows], float)


def _percent(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f} %"


def _spread(values) -> str:
    if not values:
        return "n/a"
    return f"{np.mean(values):+.2f} (range {min(values):+.2f} .. {max(values):+.2f})"


def comparison_rows(a: dict) -> list[tuple[str, str, str]]:
    """(figure, paper, ours) rows of the printed table."""
    pop = _matrix(a["population_correlation"])
    pop = [float(v) for v in pop[~np.eye(len(pop), dtype=bool)] if np.isfinite(v)]
    fr = _matrix(a["front_correlation"])
    names = a["objective_names"]
    j = names.index("f4") if "f4" in names else len(names) - 1  # the paper's conflicting one
    last = [float(v) for i, v in enumerate(fr[j]) if i != j and np.isfinite(v)]
    return [
        ("non-dominated designs", f"{PAPER['front_size']} of {PAPER['population_size']}",
         f"{a['front_size']} of {a['population_size']} ({a['distinct_front_size']} distinct,"
         f" {a['feasible']} feasible)"),
        ("PC1 explained variance", _percent(PAPER["pc1"]), _percent(a["pc1"])),
        ("PC1 + PC2", _percent(PAPER["pc12"]), _percent(a["pc12"])),
        ("population correlations", f"about {PAPER['population_correlation']:+.1f}",
         _spread(pop)),
        (f"front correlations with {names[j]}",
         f"about {PAPER['front_correlation_with_f4']:+.1f}", _spread(last)),
    ]


def _plots(a: dict, task, last: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pdns_jax.analysis.scene_plot import draw_topology

    names, arr = a["objective_names"], a["_arrays"]
    if "pca" in arr:
        p = arr["pca"]

        def project(f):
            return ((f - p["mean"]) / p["scale"]) @ p["components"][:2].T

        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        z = project(arr["objectives"][arr["front"]])
        ax.scatter(z[:, 0], z[:, 1], s=14, c="0.6", label="front")
        for j, (name, rows) in enumerate(zip(names, arr["elites"], strict=True)):
            ze = project(arr["objectives"][rows])
            ax.scatter(ze[:, 0], ze[:, 1], s=30, marker="os^Dv"[j % 5], facecolors="none",
                       edgecolors=f"C{j}", label=f"top-{len(rows)} {name}")
        ex = a["explained_variance"]
        ax.set(xlabel=f"PC1 ({100 * ex[0]:.1f} %)", ylabel=f"PC2 ({100 * ex[1]:.1f} %)",
               title="front on the first two principal components")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "pca.png", dpi=130)
        plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, key, title in zip(axes, ("population_correlation", "front_correlation"),
                              ("population", "front"), strict=True):
        r = _matrix(a[key])
        im = ax.imshow(r, vmin=-1, vmax=1, cmap="RdBu_r")
        for (i, j), v in np.ndenumerate(r):
            ax.text(j, i, "n/a" if np.isnan(v) else f"{v:.2f}", ha="center", va="center",
                    fontsize=8)
        ax.set_xticks(range(len(names)), names)
        ax.set_yticks(range(len(names)), names)
        ax.set_title(f"Pearson r, {title}")
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.savefig(out / "correlations.png", dpi=130)
    plt.close(fig)

    rows = arr["elites"]
    k = max((len(r) for r in rows), default=0)
    if k:
        fig, axes = plt.subplots(len(names), k, figsize=(2.0 * k, 1.3 * len(names)),
                                 squeeze=False)
        for j, (name, idx) in enumerate(zip(names, rows, strict=True)):
            for c in range(k):
                ax = axes[j, c]
                if c < len(idx):
                    i = idx[c]
                    draw_topology(ax, task, last["nodes"][i], last["alive"][i],
                                  f"{name} #{c + 1}: {arr['objectives'][i, j]:.3g}")
                else:
                    ax.axis("off")
        fig.tight_layout()
        fig.savefig(out / "elites.png", dpi=110)
        plt.close(fig)


def write_analysis(run_dir, *, k: int = 8, plots: bool = True) -> dict:
    """Analyse ``RUN_DIR`` and write ``RUN_DIR/analysis/``; returns the analysis (JSON
    fields)."""
    from pdns_jax.analysis.run_folder import open_run

    run_dir = Path(run_dir)
    res, _, task = open_run(run_dir)
    names = [str(n) for n in task.objective_names]
    a = analyse(res, names, k)
    a["fidelity"] = fidelity_by_generation(res["fidelity"], names)
    out = run_dir / "analysis"
    out.mkdir(exist_ok=True)
    if plots:
        _plots(a, task, res["generations"][-1], out)
        if a["fidelity"]:
            plot_fidelity(res["fidelity"], names, out / "fidelity.png")
    a.pop("_arrays")
    a["paper"] = PAPER
    (out / "analysis.json").write_text(json.dumps(a, indent=1), encoding="utf-8")
    return a


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m pdns_jax.analyse",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", help="run folder holding results.h5")
    parser.add_argument("--elites", type=int, default=8, help="elites per objective (8)")
    args = parser.parse_args(argv)
    if args.elites < 1:
        print("error: --elites must be >= 1", file=sys.stderr)
        return 2
    try:
        a = write_analysis(args.run_dir, k=args.elites)
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    rows = comparison_rows(a)
    w = max(len(r[0]) for r in rows)
    print(f"{'figure':{w}s}  {'paper':22s}  ours (generation {a['generation']})")
    for name, paper, ours in rows:
        print(f"{name:{w}s}  {paper:22s}  {ours}")
    for line in fidelity_lines(a["fidelity"]):
        print(line)
    print(f"written: {Path(args.run_dir) / 'analysis'}")
    return 0

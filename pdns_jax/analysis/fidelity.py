"""How far the search mesh's objectives are from the fine mesh's, over re-evaluated designs.

A multi-fidelity run (``[fidelity]`` in the config, ``docs/results.md``) simulates its front
again on a finer mesh; :func:`fidelity_stats` compares the two values of each design:

* relative error per objective, ``|coarse - fine| / max(|fine|, 1e-3 max |fine|)`` (the floor
  keeps a design that holds nothing on one mesh, score 0, from dividing by zero; where every
  fine value is 0 the floor is 1 and the error the absolute difference): median and worst over
  the designs;
* Kendall's tau-b between the two meshes' values of each objective (1: the coarse mesh ranks
  the designs as the fine one does);
* front membership: the designs non-dominated among the re-evaluated ones on each mesh, and
  those on one front only.

Designs whose fine simulation did not converge are left out and counted: their score there is
the failure's treatment, not a value of the mesh.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import kendalltau

from pdns_jax.search.metrics import nondominated_mask

__all__ = ["fidelity_by_generation", "fidelity_lines", "fidelity_stats", "plot_fidelity",
           "relative_errors"]


def relative_errors(coarse: np.ndarray, fine: np.ndarray) -> np.ndarray:
    """``[n, m]`` relative error of each design's coarse objectives against its fine ones."""
    coarse, fine = np.asarray(coarse, float), np.asarray(fine, float)
    scale = np.abs(fine).max(axis=0, initial=0.0)
    floor = np.where(scale > 0, 1e-3 * scale, 1.0)
    return np.abs(coarse - fine) / np.maximum(np.abs(fine), floor)


def fidelity_stats(coarse: np.ndarray, fine: np.ndarray, names, fine_status=None) -> dict:
    """Coarse against fine values ``[n, m]`` of the same ``n`` designs. Left out: rows with a
    non-finite value, and with ``fine_status [n]`` given, those whose fine evaluation did not
    converge (status != 0: a failed simulation scores its failure treatment, not a value of
    the mesh), counted in ``"failed"``.

    Returns ``{"n": designs compared, "failed": rows left out for their status,
    "objectives": {name: {"median_error", "worst_error", "kendall_tau"}},
    "front_coarse": [i...], "front_fine": [i...], "left_front": [i...],
    "joined_front": [i...]}`` with indices into the given rows; ``kendall_tau`` is None where
    fewer than two designs or a constant column leave it undefined.
    """
    coarse, fine = np.asarray(coarse, float), np.asarray(fine, float)
    if coarse.shape != fine.shape or coarse.ndim != 2 or coarse.shape[1] != len(names):
        raise ValueError(f"fidelity_stats: coarse {coarse.shape} and fine {fine.shape} must "
                         f"both be [n, {len(names)}]")
    ok = np.all(np.isfinite(fine), axis=1) & np.all(np.isfinite(coarse), axis=1)
    failed = np.zeros(len(ok), bool) if fine_status is None else np.asarray(fine_status) != 0
    rows = np.flatnonzero(ok & ~failed)
    c, f = coarse[rows], fine[rows]
    err = relative_errors(c, f)
    per = {}
    for j, name in enumerate(names):
        tau = None
        if len(rows) >= 2 and np.ptp(c[:, j]) > 0 and np.ptp(f[:, j]) > 0:
            tau = float(kendalltau(c[:, j], f[:, j]).statistic)
        per[str(name)] = {
            "median_error": float(np.median(err[:, j])) if len(rows) else None,
            "worst_error": float(err[:, j].max()) if len(rows) else None,
            "kendall_tau": tau,
        }
    on_coarse = np.asarray(nondominated_mask(c)) if len(rows) else np.zeros(0, bool)
    on_fine = np.asarray(nondominated_mask(f)) if len(rows) else np.zeros(0, bool)
    return {
        "n": int(len(rows)),
        "failed": int(np.count_nonzero(failed)),
        "objectives": per,
        "front_coarse": rows[on_coarse].tolist(),
        "front_fine": rows[on_fine].tolist(),
        "left_front": rows[on_coarse & ~on_fine].tolist(),
        "joined_front": rows[on_fine & ~on_coarse].tolist(),
    }


def fidelity_by_generation(fidelity: dict, names) -> list[dict]:
    """:func:`fidelity_stats` of each re-evaluation in a results file's ``fidelity`` rows
    (:func:`pdns_jax.runtime.results.load`), oldest first, each with its ``generation`` and
    the population slots of its designs (``index``)."""
    out = []
    for gen in np.unique(fidelity["generation"]):
        rows = fidelity["generation"] == gen
        stats = fidelity_stats(fidelity["coarse"][rows], fidelity["fine"][rows], names,
                               fidelity["fine_status"][rows])
        index = fidelity["index"][rows]
        for key in ("front_coarse", "front_fine", "left_front", "joined_front"):
            stats[key] = [int(index[i]) for i in stats[key]]
        out.append({"generation": int(gen), "index": index.tolist(), **stats})
    return out


def plot_fidelity(fidelity: dict, names, path) -> None:
    """Coarse against fine value of each re-evaluated design at the last re-evaluation, one
    panel per objective (the diagonal: equal values), and each objective's Kendall tau over
    the re-evaluations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per = fidelity_by_generation(fidelity, names)
    last = fidelity["generation"] == per[-1]["generation"]
    coarse, fine = fidelity["coarse"][last], fidelity["fine"][last]
    m = len(names)
    fig, axes = plt.subplots(1, m + 1, figsize=(3.2 * (m + 1), 3.0), squeeze=False)
    for j, name in enumerate(names):
        ax = axes[0, j]
        ax.scatter(fine[:, j], coarse[:, j], s=12)
        finite = np.concatenate([fine[:, j], coarse[:, j]])
        finite = finite[np.isfinite(finite)]
        if finite.size:
            lo, hi = finite.min(), finite.max()
            ax.plot([lo, hi], [lo, hi], color="0.6", lw=0.8)
        ax.set(xlabel=f"{name}, fine mesh", ylabel=f"{name}, search mesh",
               title=f"generation {per[-1]['generation']}")
    ax = axes[0, m]
    gens = [p["generation"] for p in per]
    for name in names:
        tau = [p["objectives"][name]["kendall_tau"] for p in per]
        ax.plot(gens, [np.nan if t is None else t for t in tau], marker=".", label=name)
    ax.set(xlabel="generation", ylabel="Kendall tau", ylim=(-1.05, 1.05),
           title="rank agreement of the meshes")
    if all(p["objectives"][n]["kendall_tau"] is None for p in per for n in names):
        ax.text(0.5, 0.5, "undefined: fewer than two\ndistinct values", ha="center",
                transform=ax.transAxes)
    else:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fidelity_lines(per: list[dict]) -> list[str]:
    """Plain-text summary of the last re-evaluation in :func:`fidelity_by_generation`'s list
    (nothing for a run without a second fidelity)."""
    if not per:
        return []
    p = per[-1]
    lines = [f"fine mesh, generation {p['generation']}: {p['n'] + p['failed']} front designs "
             f"simulated again, {p['failed']} of them did not converge there (left out); of "
             f"the other {p['n']}, {len(p['left_front'])} leave the front and "
             f"{len(p['joined_front'])} join it"]
    for name, o in p["objectives"].items():
        tau = "undefined" if o["kendall_tau"] is None else f"{o['kendall_tau']:+.2f}"
        med = "-" if o["median_error"] is None else f"{100 * o['median_error']:.1f} %"
        worst = "-" if o["worst_error"] is None else f"{100 * o['worst_error']:.1f} %"
        lines.append(f"  {name}: relative error median {med}, worst {worst}; Kendall tau {tau}")
    return lines

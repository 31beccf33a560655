"""A run at a glance: ``python -m pdns_jax.report RUN_DIR`` writes ``RUN_DIR/report/index.html``.

Host code. One static HTML file plus its images in ``RUN_DIR/report/img/``, viewable offline:
the run's configuration; progress curves (hypervolume against the task's fixed reference,
front size, evaluations per second between logged generations); the front as pairwise
objective scatters (inline SVG: each point links to its design); a gallery of the front's
designs (exact topology and element densities, scores and the export command); for a run with
a second fidelity, the coarse against the fine objectives of the re-evaluated front; and for each
elite (the best design per objective) the frames of its grasps in every scenario (closure and
pull) with its time histories. Designs are those of the final front (``/front``), or of the
last logged generation while the run is unfinished; clones (equal objectives) appear once.
"""

from __future__ import annotations

import html
import io
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pdns_jax.analysis.fidelity import (  # noqa: E402
    fidelity_by_generation,
    fidelity_lines,
    plot_fidelity,
)
from pdns_jax.analysis.plot import front_of  # noqa: E402
from pdns_jax.analysis.run_folder import open_run  # noqa: E402
from pdns_jax.runtime import config as config_lib  # noqa: E402
from pdns_jax.runtime.cli import ArgumentParser  # noqa: E402
from pdns_jax.search.metrics import HypervolumeReference  # noqa: E402

_HISTORY_FIELDS = ("pull_force", "contact_area", "object_energy", "min_distance")


def _front_designs(res) -> tuple[dict, bool]:
    """Fields of the designs to show (``[F, ...]``) and whether they are the final front."""
    if res["front"] is not None:
        return res["front"], True
    last = res["generations"][-1]
    front = front_of(last)
    return {k: v[front] for k, v in last.items() if isinstance(v, np.ndarray)}, False


def _progress(res, reference: HypervolumeReference, path: Path) -> None:
    gens = res["generations"]
    g = np.array([r["generation"] for r in gens])
    hv = [reference(r["objectives"], r["constraints"]) for r in gens]
    n_front = [int(front_of(r).sum()) for r in gens]
    t = np.array([r["time"] for r in gens])
    evals = np.array([r["n_evals"] for r in gens], float)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.0))
    axes[0].plot(g, hv, marker=".")
    axes[0].set(xlabel="generation", title="hypervolume (fixed reference)")
    axes[1].plot(g, n_front, marker=".", color="C1")
    axes[1].set(xlabel="generation", title="feasible non-dominated designs")
    if len(g) > 1:
        rate = np.diff(evals) / np.maximum(np.diff(t), 1e-9)
        axes[2].plot(g[1:], rate, marker=".", color="C2")
    axes[2].set(xlabel="generation", title="evaluations / s (wall clock)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _front_svg(f_all, front_f, names, links) -> str:
    """Pairwise scatter of the population (grey) and the shown designs (red, linked)."""
    m = f_all.shape[1]
    pairs = [(0, 0)] if m == 1 else [(c, r) for r in range(1, m) for c in range(r)]
    cols = min(len(pairs), 3)
    rows = -(-len(pairs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
    for ax, (c, r) in zip(axes.ravel(), pairs, strict=False):
        if m == 1:
            ax.scatter(np.arange(len(f_all)), f_all[:, 0], s=8, color="0.7")
            points = ax.scatter(np.arange(len(front_f)), front_f[:, 0], s=22, color="C3")
            ax.set(xlabel="design", ylabel=names[0])
        else:
            ax.scatter(f_all[:, c], f_all[:, r], s=8, color="0.7")
            points = ax.scatter(front_f[:, c], front_f[:, r], s=22, color="C3")
            ax.set(xlabel=names[c], ylabel=names[r])
        points.set_urls(links)
    for ax in axes.ravel()[len(pairs):]:
        ax.axis("off")
    fig.tight_layout()
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg")
    plt.close(fig)
    text = buffer.getvalue()
    return text[text.index("<svg"):]


def _design_image(task, nodes, alive, path: Path) -> None:
    from pdns_jax.analysis.scene_plot import draw_topology

    _, rho = task.design(nodes, alive)
    mesh = task.mesh
    fig, (a, b) = plt.subplots(1, 2, figsize=(6.4, 1.7 * mesh.height / mesh.width * 2 + 0.4))
    draw_topology(a, task, nodes, alive, "topology")
    extent = (mesh.x0, mesh.x0 + mesh.width, mesh.y0, mesh.y0 + mesh.height)
    b.imshow(np.asarray(rho), origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1)
    b.set(xticks=[], yticks=[])
    b.set_title("element densities", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _histories_image(histories: dict, i: int, path: Path) -> None:
    names = list(histories)
    fig, axes = plt.subplots(1, len(_HISTORY_FIELDS), figsize=(3.0 * len(_HISTORY_FIELDS), 2.4))
    for ax, field in zip(axes, _HISTORY_FIELDS, strict=True):
        for name in names:
            y = np.asarray(histories[name][field][i])
            t = (np.asarray(histories[name]["t"][i]) if "t" in histories[name]
                 else np.arange(1, y.shape[0] + 1))  # runs written before adaptive stepping
            ax.plot(t, y, marker=".", label=name)
        ax.set(xlabel="load step", title=field.replace("_", " "))
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _table(names, values) -> str:
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    cells = "".join(f"<td>{v:.4g}</td>" for v in values)
    return f"<table><tr>{head}</tr><tr>{cells}</tr></table>"


def write_report(run_dir, *, max_designs: int = 48, frames: bool = True) -> Path:
    """Write ``RUN_DIR/report/index.html`` and its images; returns the HTML path.

    ``max_designs`` caps the gallery (the elites always appear); ``frames`` draws the grasp
    frames of the elites (one recorded simulation per scenario and elite, unless the run's
    plots already recorded it: ``RUN_DIR/frame_states``).
    """
    run_dir = Path(run_dir)
    res, config, task = open_run(run_dir)
    names = [str(n) for n in task.objective_names]
    reference = HypervolumeReference.from_attrs(res["attrs"])
    designs, final = _front_designs(res)
    f = designs["objectives"]
    distinct = np.sort(np.unique(f, axis=0, return_index=True)[1]) if len(f) else []
    best = {name: int(distinct[np.argmin(f[distinct, j])])
            for j, name in enumerate(names)} if len(f) else {}
    elites = list(dict.fromkeys(best.values()))
    shown = list(dict.fromkeys(elites + [int(i) for i in distinct]))
    shown = shown[:max(max_designs, len(elites))]

    out = run_dir / "report"
    img = out / "img"
    img.mkdir(parents=True, exist_ok=True)
    _progress(res, reference, img / "progress.png")
    last = res["generations"][-1]
    links = [f"#design-{i}" for i in range(len(f))]
    scatter = _front_svg(last["objectives"][np.isfinite(last["objectives"]).all(1)], f, names,
                         links) if len(f) else "<p>No feasible design yet.</p>"

    gallery = []
    for i in shown:
        _design_image(task, designs["nodes"][i], designs["alive"][i], img / f"design_{i}.png")
        tag = [name for name, j in best.items() if j == i]
        tag = f" (elite: best {', '.join(tag)})" if tag else ""
        export = (f"python -m pdns_jax.export {html.escape(str(run_dir))} --design {i} "
                  "--out parts/") if final else "(export needs the final front)"
        gallery.append(
            f'<div class="design" id="design-{i}"><h3>design {i}{html.escape(tag)}</h3>'
            f'<img src="img/design_{i}.png" alt="design {i}">'
            f"{_table(names, f[i])}<p>constraint {designs['constraints'][i]:.3g}, status "
            f"{int(designs['status'][i])}</p><code>{export}</code></div>")

    elite_parts = []
    extras = designs.get("extras", {}) if final else {}
    for i in elites:
        parts = [f'<h3><a href="#design-{i}">design {i}</a></h3>']
        if task.name == "grasp" and frames:
            from pdns_jax.analysis.scene_plot import FRAME_STATES, grasp_frames

            fig = grasp_frames(task, designs["nodes"][i], designs["alive"][i],
                               path=img / f"frames_{i}.png", cache=run_dir / FRAME_STATES)
            plt.close(fig)
            parts.append(f'<img src="img/frames_{i}.png" alt="grasp frames of design {i}">')
        if "histories" in extras:
            _histories_image(extras["histories"], i, img / f"histories_{i}.png")
            parts.append(f'<img src="img/histories_{i}.png" alt="histories of design {i}">')
        elite_parts.append("".join(parts))

    fidelity = ""
    if res["fidelity"]["generation"].size:
        plot_fidelity(res["fidelity"], names, img / "fidelity.png")
        lines = fidelity_lines(fidelity_by_generation(res["fidelity"], names))
        items = "".join(f"<li>{html.escape(t.strip())}</li>" for t in lines[1:])
        fidelity = (f"<section><h2>Second fidelity</h2><p>{html.escape(lines[0])}</p>"
                    f"<ul>{items}</ul><img src=\"img/fidelity.png\" alt=\"fidelity\">"
                    "</section>")

    changes = html.escape(str(res["attrs"].get("config_changes", "[]")))
    page = _PAGE.format(
        title=html.escape(f"pdns-jax run {run_dir.name}: {task.name}"),
        summary=html.escape(
            f"{task.name}, {len(res['generations'])} logged generations (last "
            f"{last['generation']}, {last['n_evals']} evaluations), "
            f"{'final front' if final else 'front of the last logged generation'}: "
            f"{len(f)} designs, {len(shown)} shown"),
        scatter=scatter, gallery="\n".join(gallery), fidelity=fidelity,
        elites="\n".join(elite_parts) or "<p>No elite.</p>",
        config=html.escape(str(res["attrs"]["config"])), changes=changes)
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; max-width: 1300px; }}
.gallery {{ display: flex; flex-wrap: wrap; gap: 1em; }}
.design {{ border: 1px solid #ccc; padding: 0.5em; width: 640px; }}
.design img {{ width: 100%; }}
table {{ border-collapse: collapse; font-size: 0.85em; }}
td, th {{ border: 1px solid #ddd; padding: 0.2em 0.5em; }}
code, pre {{ font-size: 0.8em; background: #f6f6f6; }}
section img {{ max-width: 100%; }}
</style></head><body>
<h1>{title}</h1>
<p>{summary}</p>
<section><h2>Progress</h2><img src="img/progress.png" alt="progress"></section>
<section><h2>Front</h2><p>Grey: last logged population; red: the designs below
(click one).</p>{scatter}</section>
{fidelity}
<section><h2>Elites (best design per objective)</h2>{elites}</section>
<section><h2>Designs</h2><div class="gallery">{gallery}</div></section>
<section><h2>Configuration</h2><pre>{config}</pre>
<p>Settings changed on resume: <code>{changes}</code></p></section>
<script>
window.addEventListener("load", function () {{
  var missing = Array.from(document.images).filter(function (im) {{
    return !im.complete || im.naturalWidth === 0; }});
  document.body.setAttribute("data-missing-images", String(missing.length));
}});
</script>
</body></html>
"""


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m pdns_jax.report",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", help="run folder holding results.h5")
    parser.add_argument("--max-designs", type=int, default=48, help="gallery size cap")
    parser.add_argument("--no-frames", action="store_true", help="skip the grasp frames")
    args = parser.parse_args(argv)
    try:
        path = write_report(args.run_dir, max_designs=args.max_designs,
                            frames=not args.no_frames)
    except (ValueError, config_lib.ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(path)
    return 0

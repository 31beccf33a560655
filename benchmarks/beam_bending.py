"""How the grasp finger's bending stiffness depends on the mesh: one rasterised beam.

A straight beam of thickness ``t`` (mm) and free length ``L`` at angle ``theta`` is rasterised
onto the background mesh exactly as a design's beams are (``beam_coverage`` on 2 x 2 sub-cells),
given the grasp's stiffness interpolation ``1e-9 + rho^p`` and the small-strain limit of its
solid (E = 1.5 MPa, nu = 0.45, plane strain, fully integrated Q4, as the simulator's Hessian at
rest), clamped behind its root and loaded by a force ``P`` normal to its axis spread over its
last 0.5 mm. The work-conjugate compliance ``f.u / P^2`` is compared across element sizes and
with Timoshenko's cantilever (``P L^3 / (3 E' I) + P L / (k G A)``, ``E' = E / (1 - nu^2)``,
``k = 5/6``). A finger that is too stiff at 1 mm presses harder for the same closure.

    python benchmarks/beam_bending.py [--out benchmarks/results/beam_bending.json]
    python benchmarks/beam_bending.py --table benchmarks/results/beam_bending.json
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fem_jax.hyperelastic import q4_geometry
from fem_jax.materials import Material, linear_tangent
from fem_jax.mesh import StructuredMesh
from pdns_jax.design.phenotype import beam_coverage

jax.config.update("jax_enable_x64", True)

LENGTH, ROOT, LOAD_ZONE, SUBSAMPLES = 20.0, 2.0, 0.5, 2
MATERIAL = Material()


def element_stiffness(h: float) -> np.ndarray:
    """``[8, 8]`` small-strain stiffness (N/mm) of one ``h x h`` element, unit thickness."""
    mesh = StructuredMesh(1, 1, h, h)
    grads, weights = q4_geometry(mesh)
    c = linear_tangent(MATERIAL.mu, MATERIAL.lam, "strain")
    # B[q, i, j, a, k]: dH_ij / du_ak = delta_ik dN_a/dX_j
    b = np.einsum("ik,qaj->qijak", np.eye(2), grads[0]).reshape(4, 2, 2, 8)
    return np.einsum("q,qija,ijkl,qklb->ab", weights[0], b, c, b)


def beam_compliance(h, thickness, angle, offset, penal):
    """Compliance (mm/N, unit out-of-plane thickness) of one rasterised beam."""
    axis = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-axis[1], axis[0]])
    start = -ROOT * axis
    end = LENGTH * axis
    ends = np.stack([start, end])
    lo = ends.min(0) - thickness - 1.0 + offset
    hi = ends.max(0) + thickness + 1.0 + offset
    nelx, nely = (int(np.ceil(v)) for v in (hi - lo) / h)
    mesh = StructuredMesh(nelx, nely, nelx * h, nely * h, lo[0], lo[1])
    sub = (np.arange(SUBSAMPLES) + 0.5) / SUBSAMPLES - 0.5
    ox, oy = np.meshgrid(sub * h, sub * h)
    offsets = np.stack([ox.ravel(), oy.ravel()], -1)
    points = mesh.centroids.reshape(-1, 1, 2) + offsets[None]  # [n_el, s*s, 2]
    cover = beam_coverage(points.reshape(-1, 2), start, end, 0.5 * thickness,
                          h / SUBSAMPLES, h / SUBSAMPLES)
    rho = np.asarray(cover).reshape(mesh.n_elements, -1).mean(axis=1)
    material = rho > 0.01
    scale = 1e-9 + np.where(material, rho, 0.0) ** penal
    ke = element_stiffness(h)
    edofs = mesh.element_dofs
    rows = np.repeat(edofs, 8, axis=1).ravel()
    cols = np.tile(edofs, (1, 8)).ravel()
    k = sp.csr_matrix((np.einsum("e,ab->eab", scale, ke).ravel(), (rows, cols)),
                      shape=(mesh.n_dofs, mesh.n_dofs))
    # nodes: clamped behind the root, eliminated where they touch no material
    along = mesh.coords @ axis
    touched = np.zeros(mesh.n_nodes, bool)
    touched[mesh.elements[material].ravel()] = True
    free_nodes = touched & (along > 0.0)
    # load: P = 1 normal to the axis on the last LOAD_ZONE mm, by each node's material area
    node_area = np.zeros(mesh.n_nodes)
    np.add.at(node_area, mesh.elements.ravel(), np.repeat(rho * h * h / 4, 4))
    zone = free_nodes & (along > LENGTH - LOAD_ZONE)
    share = np.where(zone, node_area, 0.0)
    share /= share.sum()
    f = np.zeros(mesh.n_dofs)
    f[0::2], f[1::2] = share * normal[0], share * normal[1]
    free = np.repeat(free_nodes, 2)
    u = spla.spsolve(k[free][:, free].tocsc(), f[free])
    return float(f[free] @ u), float(rho.sum() * h * h)


def timoshenko(thickness):
    e_plane = MATERIAL.E / (1 - MATERIAL.nu**2)
    inertia = thickness**3 / 12
    return LENGTH**3 / (3 * e_plane * inertia) + LENGTH / (5 / 6 * MATERIAL.mu * thickness)


def table(path):
    """Markdown: compliance over the finest mesh's, min / median / max over angles and offsets,
    per stiffness exponent, beam thickness and element size."""
    saved = json.load(open(path))
    sizes, rows = saved["sizes"], saved["rows"]
    finest = f"c_{min(sizes):g}"
    print("| p | t (mm) | " + " | ".join(f"h = {h:g} mm" for h in sizes[:-1])
          + f" | h = {min(sizes):g}: c / Timoshenko |")
    print("|---" * (len(sizes) + 2) + "|")
    for key in sorted({(r["penal"], r["thickness"]) for r in rows}, key=lambda k: (-k[0], k[1])):
        group = [r for r in rows if (r["penal"], r["thickness"]) == key]
        cells = []
        for h in sizes[:-1]:
            ratio = np.array([r[f"c_{h:g}"] / r[finest] for r in group])
            cells.append(f"{ratio.min():.2f} / {np.median(ratio):.2f} / {ratio.max():.2f}")
        limit = np.array([r[finest] / r["timoshenko"] for r in group])
        cells.append(f"{limit.min():.2f}-{limit.max():.2f}")
        print(f"| {key[0]:g} | {key[1]:g} | " + " | ".join(cells) + " |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/beam_bending.json")
    parser.add_argument("--sizes", default="1,0.5,0.25,0.125")
    parser.add_argument("--thickness", default="1,2,3")
    parser.add_argument("--angles", default="0,10,25,45")
    parser.add_argument("--offsets", type=int, default=3, help="random grid offsets per angle")
    parser.add_argument("--penal", default="3,1")
    parser.add_argument("--table", metavar="JSON", help="print the table of a saved study")
    args = parser.parse_args()
    if args.table:
        return table(args.table)
    sizes = [float(v) for v in args.sizes.split(",")]
    rng = np.random.default_rng(0)
    cases = [(t, a, tuple(rng.random(2))) for t in map(float, args.thickness.split(","))
             for a in map(float, args.angles.split(",")) for _ in range(args.offsets)]
    rows = []
    start = time.time()
    for penal in map(float, args.penal.split(",")):
        for t, a, off in cases:
            row = {"penal": penal, "thickness": t, "angle_deg": a, "offset": off,
                   "timoshenko": timoshenko(t)}
            for h in sizes:
                c, area = beam_compliance(h, t, np.radians(a), np.array(off) * h, penal)
                row[f"c_{h:g}"], row[f"area_{h:g}"] = c, area
            rows.append(row)
            ratios = "  ".join(f"{h:g}: {row[f'c_{h:g}'] / row['timoshenko']:.3f}" for h in sizes)
            print(f"p={penal:g} t={t:g} angle={a:g}  c / Timoshenko  {ratios}  "
                  f"({time.time() - start:.0f} s)", flush=True)
    with open(args.out, "w") as fh:
        json.dump({"sizes": sizes, "length": LENGTH, "rows": rows}, fh, indent=1)
    print("wrote", args.out)


if __name__ == "__main__":
    main()

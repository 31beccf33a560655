"""Genotype size of the thresholded-distance encoding against a direct adjacency encoding.

The paper's Fig. 1D. Ours: 4 genes per node ``[x, y, w_d, w_th]`` (edges are inferred), so ``4 n``.
A direct adjacency encoding stores the node positions and thicknesses (``3 n``) plus one gene per
node pair (``n (n - 1) / 2``). Prints a table and writes a log-log plot.

    python benchmarks/encoding_size.py --out docs/img/encoding_size.png
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def sizes(n: np.ndarray):
    """Genes per design for ``n`` nodes: (this encoding, direct adjacency encoding)."""
    return 4 * n, 3 * n + n * (n - 1) // 2


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/img/encoding_size.png")
    args = parser.parse_args(argv)
    n = np.array([2, 4, 8, 16, 32, 64, 128, 256, 512])
    ours, direct = sizes(n)
    print(f"{'n':>5} {'thresholded (4n)':>17} {'direct (3n + n(n-1)/2)':>24} {'ratio':>7}")
    for row in zip(n, ours, direct, strict=True):
        print(f"{row[0]:5d} {row[1]:17d} {row[2]:24d} {row[2] / row[1]:7.1f}")
    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    grid = np.arange(2, 513)
    a, b = sizes(grid)
    ax.loglog(grid, a, label="thresholded distance (ours): $4n$")
    ax.loglog(grid, b, label="direct adjacency: $3n + n(n-1)/2$")
    ax.set_xlabel("nodes $n$")
    ax.set_ylabel("genes per design")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=150)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

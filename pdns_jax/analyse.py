"""The command ``python -m pdns_jax.analyse``: the Pareto analysis of a run.

The code is in :mod:`pdns_jax.analysis.analyse`."""

import sys

from pdns_jax.analysis.analyse import main, write_analysis

__all__ = ["main", "write_analysis"]

if __name__ == "__main__":
    sys.exit(main())

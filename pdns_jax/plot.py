"""The command ``python -m pdns_jax.plot``: the plots of a run.

The code is in :mod:`pdns_jax.analysis.plot`."""

import sys

from pdns_jax.analysis.plot import main, plot_design, plot_run

__all__ = ["main", "plot_design", "plot_run"]

if __name__ == "__main__":
    sys.exit(main())

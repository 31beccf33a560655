"""The command ``python -m pdns_jax.report``: the HTML report of a run.

The code is in :mod:`pdns_jax.analysis.report`."""

import sys

from pdns_jax.analysis.report import main, write_report

__all__ = ["main", "write_report"]

if __name__ == "__main__":
    sys.exit(main())

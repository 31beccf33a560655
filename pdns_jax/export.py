"""The command ``python -m pdns_jax.export``: a front design as SVG, DXF, STL and JSON.

The code is in :mod:`pdns_jax.analysis.export`."""

import sys

from pdns_jax.analysis.export import export_design, main

__all__ = ["main", "export_design"]

if __name__ == "__main__":
    sys.exit(main())

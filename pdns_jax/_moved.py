"""The module paths of the flat layout, kept importable for one release.

``import pdns_jax.engine`` (and ``from pdns_jax.engine import PDNS``) gives the module now at
``pdns_jax.search.engine``, the same module object, with a ``DeprecationWarning`` that names
the new path. The old paths go in the next release.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

MOVED = {
    **{m: f"design.{m}" for m in ("genotype", "graph", "geometry", "phenotype", "descriptors",
                                  "parts")},
    **{m: f"search.{m}" for m in ("engine", "competition", "selection", "operators", "refine",
                                  "polish", "metrics", "benchmark_problems")},
    **{m: f"runtime.{m}" for m in ("config", "checkpoint", "results", "parallel")},
    **{m: f"analysis.{m}" for m in ("scene_plot", "studies")},
}


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``pdns_jax.<old>`` and loads it as the module at its new path."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.rpartition(".")
        if package != "pdns_jax" or name not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = f"pdns_jax.{MOVED[spec.name.rpartition('.')[2]]}"
        warnings.warn(f"{spec.name} has moved to {new}; the old path goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass  # the module at the new path is already executed


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.append(_Alias())

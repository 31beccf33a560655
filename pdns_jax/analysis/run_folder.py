"""A run folder opened for reading: its results, the configuration they hold, its task."""

from __future__ import annotations

from pathlib import Path

from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.results import load
from pdns_jax.tasks import make_task

__all__ = ["open_run"]


def open_run(run_dir):
    """``(results, config, task)`` of ``run_dir`` (``results`` as
    :func:`pdns_jax.runtime.results.load` gives them); ``ValueError`` when no generation has
    been logged yet."""
    run_dir = Path(run_dir)
    res = load(run_dir)
    if not res["generations"]:
        raise ValueError(f"{run_dir}: no generation logged yet")
    config = config_lib.from_results_attrs(res["attrs"])
    return res, config, make_task(config)

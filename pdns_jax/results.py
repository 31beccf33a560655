"""Run results in one HDF5 file: logged generations, the final front, and what re-evaluates it.

Schema (``docs/results.md``)::

    /                       attrs: config (TOML), version, task, n_objectives
    /generations/gNNNNNN    one group per logged generation (attrs: generation, n_evals)
        nodes [N, n_max, 4], alive [N, n_max], objectives [N, m], descriptors [N, d],
        constraints [N], status [N], overflow [N], fitness [N]
    /front                  the final feasible non-dominated designs (same datasets) plus
        densities [F, nely, nelx]; attrs: nelx, nely, element_width, element_height, x0, y0,
        row_order ("row 0 is the bottom row (smallest y)"), objective_names
    /front/extras/...       the task's per-design extras as nested groups (grasp:
        status [F, S] per scenario, histories/<scenario>/<field> [F, n_steps, ...])

Every write goes to a temporary copy that is flushed, synced and renamed over the file, so a run
killed at any moment leaves the last complete file behind.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import h5py
import numpy as np

_COMPRESS = {"compression": "gzip", "compression_opts": 4}
_FIELDS = ("nodes", "alive", "objectives", "descriptors", "constraints", "status", "overflow",
           "fitness")


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    if path.exists():
        shutil.copyfile(path, tmp)
    with h5py.File(tmp, "a") as f:
        write(f)
        f.flush()
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_fields(group, record: dict) -> None:
    for name, value in record.items():
        value = np.asarray(value)
        kwargs = _COMPRESS if value.size > 64 else {}
        group.create_dataset(name, data=value, **kwargs)


def _write_tree(group, tree: dict) -> None:
    for name, value in tree.items():
        if isinstance(value, dict):
            _write_tree(group.create_group(str(name)), value)
        else:
            _write_fields(group, {str(name): value})


def _read_tree(group) -> dict:
    return {k: _read_tree(v) if isinstance(v, h5py.Group) else v[()] for k, v in group.items()}


class ResultsWriter:
    """Appends records to ``path`` atomically."""

    def __init__(self, path, *, config_toml: str, version: str, task: str, n_objectives: int):
        self.path = Path(path)
        if not self.path.exists():
            def header(f):
                f.attrs.update(config=config_toml, version=version, task=task,
                               n_objectives=n_objectives)
                f.create_group("generations")
            _atomic(self.path, header)

    def set_attrs(self, **attrs) -> None:
        """Set root attributes (for instance the hypervolume reference point)."""
        def write(f):
            f.attrs.update({k: np.asarray(v) for k, v in attrs.items()})
        _atomic(self.path, write)

    def append_generation(self, generation: int, n_evals: int, record: dict) -> None:
        """Store one logged generation (``record`` holds the arrays of ``_FIELDS``)."""
        def write(f):
            name = f"generations/g{int(generation):06d}"
            if name in f:
                del f[name]
            group = f.create_group(name)
            group.attrs.update(generation=int(generation), n_evals=int(n_evals))
            _write_fields(group, {k: record[k] for k in _FIELDS})
        _atomic(self.path, write)

    def drop_after(self, generation: int) -> None:
        """Remove generations logged after ``generation`` (on resume from a checkpoint)."""
        def write(f):
            for name in list(f["generations"]):
                if f["generations"][name].attrs["generation"] > generation:
                    del f["generations"][name]
            if "front" in f:
                del f["front"]
        _atomic(self.path, write)

    def write_front(self, record: dict, densities: np.ndarray, mesh, *, extras=None,
                    objective_names=()) -> None:
        """Store the final front: its designs, their density fields with the mesh layout, and
        the task's ``extras`` (a nested dict of arrays with leading axis F)."""
        def write(f):
            if "front" in f:
                del f["front"]
            group = f.create_group("front")
            _write_fields(group, {k: record[k] for k in _FIELDS})
            group.create_dataset("densities", data=np.asarray(densities), **_COMPRESS)
            group.attrs.update(
                nelx=mesh.nelx, nely=mesh.nely, element_width=mesh.hx, element_height=mesh.hy,
                x0=mesh.x0, y0=mesh.y0, row_order="row 0 is the bottom row (smallest y)",
                objective_names=[str(n) for n in objective_names],
            )
            if extras:
                _write_tree(group.create_group("extras"), extras)
        _atomic(self.path, write)


def load(path) -> dict:
    """Read a results file (or a run folder holding ``results.h5``) into NumPy arrays.

    Returns ``{"attrs": {...}, "generations": [ {"generation", "n_evals", fields...}, ...],
    "front": {fields..., "densities", "mesh": {...}[, "extras": {...}]} or None}``,
    generations in order.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "results.h5"
    if not path.exists():
        raise FileNotFoundError(f"no results file at {path}")
    try:
        with h5py.File(path, "r") as f:
            out = {"attrs": dict(f.attrs), "generations": [], "front": None}
            for name in sorted(f["generations"]):
                g = f["generations"][name]
                rec = {k: g[k][()] for k in g}
                rec.update(generation=int(g.attrs["generation"]), n_evals=int(g.attrs["n_evals"]))
                out["generations"].append(rec)
            if "front" in f:
                front = _read_tree(f["front"])
                front["mesh"] = dict(f["front"].attrs)
                out["front"] = front
    except OSError as err:
        raise OSError(f"cannot read results file {path}: {err}") from err
    return out

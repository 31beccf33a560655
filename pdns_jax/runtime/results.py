"""Run results in one HDF5 file: logged generations, the final front, and what re-evaluates it.

Schema (``docs/results.md``)::

    /                       attrs: config (TOML), version, task, n_objectives, hv_reference,
                            config_changes (JSON list of settings changed on resume)
    /generations            one row per logged generation, appended:
        generation [G], n_evals [G], time [G]         (written last: the commit of a row)
        nodes [G, N, n_max, 4], alive [G, N, n_max], objectives [G, N, m],
        descriptors [G, N, d], constraints [G, N], status [G, N], overflow [G, N],
        fitness [G, N]
    /front                  the final feasible non-dominated designs (the same fields without
        the G axis) plus densities [F, nely, nelx]; attrs: nelx, nely, element_width,
        element_height, x0, y0, row_order ("row 0 is the bottom row (smallest y)"),
        objective_names
    /front/extras/...       the task's per-design extras as nested groups (grasp:
        status [F, S] per scenario, histories/<scenario>/<field> [F, n_steps, ...])
    /fidelity               front designs simulated again on the fine mesh, one row per design
        and re-evaluation, appended: index [R] (population slot), coarse [R, m], fine [R, m],
        fine_status [R], generation [R] (written last); empty in a run without one. With a
        second fidelity /front also holds objectives_fine [F, m] and fine_status [F] (NaN and
        -1 for front designs the last re-evaluation left out)

Write path: the file is created complete (header and empty datasets) in a temporary file that
is renamed into place, then opened in HDF5's single-writer/multiple-reader (SWMR) mode, in
which the library orders its writes so that the file is readable at every moment. A logged
generation extends each dataset by one row, flushes, then commits the row by extending
``generation``, ``n_evals`` and ``time`` and flushing again (and ``fsync``): its cost does not
depend on how many generations came before. A run killed at any moment leaves a file that holds
every committed generation; since a killed writer leaves its SWMR mark in the file, plain
readers refuse it and it is read with ``swmr=True`` (which :func:`load` falls back to). The
rare whole-file rewrites (a resume, the final front) go through a temporary copy that is synced
and renamed over the file.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import h5py
import numpy as np

_COMPRESS = {"compression": "gzip", "compression_opts": 4}
_FIELDS = ("nodes", "alive", "objectives", "descriptors", "constraints", "status", "overflow",
           "fitness")
_COMMIT = ("generation", "n_evals", "time")  # time: Unix time of the log (s)
_FIDELITY = ("index", "coarse", "fine", "fine_status")  # /fidelity, committed by "generation"


def _replace_atomically(path: Path, write, *, start_from: Path | None = None) -> None:
    """Build the new file in ``path.tmp`` (from a copy of ``start_from`` if given), sync it and
    rename it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    if start_from is not None:
        shutil.copyfile(start_from, tmp)
    with h5py.File(tmp, "a" if start_from is not None else "w", libver="latest") as f:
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


def _create_log(f, attrs: dict, template: dict, rows: dict | None = None,
                fidelity: dict | None = None) -> None:
    """Header ``attrs`` and the appendable ``/generations`` and ``/fidelity`` datasets, shaped
    like one ``template`` record (``rows``, ``fidelity``: the rows to start with, as
    :func:`load` reads them)."""
    f.attrs.update({k: v for k, v in attrs.items()})
    m = np.asarray(template["objectives"]).shape[-1]
    fid = f.create_group("fidelity")
    shapes = {"generation": ((), np.int64), "index": ((), np.int64),
              "coarse": ((m,), np.float64), "fine": ((m,), np.float64),
              "fine_status": ((), np.int32)}
    for name, (shape, dtype) in shapes.items():
        data = (np.zeros((0, *shape), dtype) if fidelity is None
                else np.asarray(fidelity[name], dtype).reshape(-1, *shape))
        fid.create_dataset(name, data=data, maxshape=(None, *shape), chunks=(256, *shape))
    group = f.create_group("generations")
    n_rows = 0 if rows is None else len(rows["generation"])
    for name in _COMMIT:
        dtype = np.float64 if name == "time" else np.int64
        data = np.zeros(0, dtype) if rows is None else np.asarray(rows[name], dtype)
        group.create_dataset(name, data=data, maxshape=(None,), chunks=(256,))
    for name in _FIELDS:
        value = np.asarray(template[name])
        data = (np.zeros((0, *value.shape), value.dtype) if rows is None
                else np.asarray(rows[name], value.dtype).reshape(n_rows, *value.shape))
        kwargs = _COMPRESS if value.size > 64 else {}
        group.create_dataset(name, data=data, maxshape=(None, *value.shape),
                             chunks=(1, *value.shape), **kwargs)


def _committed_rows(group) -> int:
    """Rows present in every dataset of ``/generations`` (a killed writer may have extended
    some datasets and not others; the commit datasets are extended last)."""
    return min(group[name].shape[0] for name in (*_COMMIT, *_FIELDS))


class ResultsWriter:
    """The open results file of a run: appends logged generations, writes the final front.

    ``ResultsWriter(path, attrs=..., template=record)`` starts a new file; with
    ``keep_through=g`` it reopens an existing one (a resume), keeping the generations logged up
    to ``g`` and the file's attributes updated with ``attrs``. ``last_generation`` is the
    generation of the last row (None when there is none). Close it with :meth:`close`.
    """

    def __init__(self, path, *, attrs: dict, template: dict, keep_through: int | None = None):
        self.path = Path(path)
        self.last_generation = None
        if keep_through is None:
            _replace_atomically(self.path, lambda f: _create_log(f, attrs, template))
        else:
            old = load(self.path)
            kept = [g for g in old["generations"] if g["generation"] <= keep_through]
            rows = {k: np.array([g[k] for g in kept]) for k in (*_COMMIT, *_FIELDS)}
            fid = old["fidelity"]
            keep = fid["generation"] <= keep_through
            fid = {k: v[keep] for k, v in fid.items()}
            merged = {**old["attrs"], **attrs}
            _replace_atomically(self.path, lambda f: _create_log(f, merged, template, rows, fid))
            if kept:
                self.last_generation = kept[-1]["generation"]
        self._open()

    def _open(self) -> None:
        self._file = h5py.File(self.path, "a", libver="latest")
        self._file.swmr_mode = True
        self._fd = os.open(self.path, os.O_RDONLY)

    def append_generation(self, generation: int, n_evals: int, record: dict) -> None:
        """Append one logged generation (``record`` holds the arrays of ``_FIELDS``), stamped
        with the current time."""
        group = self._file["generations"]
        row = group["generation"].shape[0]
        for name in _FIELDS:
            data = group[name]
            data.resize(row + 1, axis=0)
            data[row] = np.asarray(record[name])
        self._file.flush()
        for name, value in zip(_COMMIT, (int(generation), int(n_evals), time.time()),
                               strict=True):
            group[name].resize(row + 1, axis=0)
            group[name][row] = value
        self._file.flush()
        os.fsync(self._fd)
        self.last_generation = int(generation)

    @property
    def fidelity_generation(self) -> int | None:
        """Generation of the last re-evaluation on the fine mesh (None before the first)."""
        gen = self._file["fidelity"]["generation"]
        return int(gen[-1]) if gen.shape[0] else None

    def fidelity_rows(self) -> dict:
        """The rows of the last re-evaluation on the fine mesh."""
        rows = _fidelity_rows(self._file)
        last = rows["generation"] == self.fidelity_generation
        return {k: rows[k][last] for k in _FIDELITY}

    def append_fidelity(self, generation: int, rows: dict) -> None:
        """Append one re-evaluation on the fine mesh (``rows``: the arrays of ``_FIDELITY``,
        one row per design), committed by its ``generation`` column."""
        group = self._file["fidelity"]
        start = group["generation"].shape[0]
        k = len(rows["index"])
        for name in _FIDELITY:
            group[name].resize(start + k, axis=0)
            group[name][start:] = np.asarray(rows[name])
        self._file.flush()
        group["generation"].resize(start + k, axis=0)
        group["generation"][start:] = int(generation)
        self._file.flush()
        os.fsync(self._fd)

    def write_front(self, record: dict, densities: np.ndarray, mesh, *, extras=None,
                    objective_names=(), fine: dict | None = None) -> None:
        """Store the final front: its designs, their density fields with the mesh layout, and
        the task's ``extras`` (a nested dict of arrays with leading axis F); ``fine``:
        ``{"objectives_fine" [F, m], "fine_status" [F]}`` of a run with a second fidelity.
        Closes the log."""
        self.close()

        def write(f):
            if "front" in f:
                del f["front"]
            group = f.create_group("front")
            _write_fields(group, {k: record[k] for k in _FIELDS})
            if fine is not None:
                _write_fields(group, fine)
            group.create_dataset("densities", data=np.asarray(densities), **_COMPRESS)
            group.attrs.update(
                nelx=mesh.nelx, nely=mesh.nely, element_width=mesh.hx, element_height=mesh.hy,
                x0=mesh.x0, y0=mesh.y0, row_order="row 0 is the bottom row (smallest y)",
                objective_names=[str(n) for n in objective_names],
            )
            if extras:
                _write_tree(group.create_group("extras"), extras)

        _replace_atomically(self.path, write, start_from=self.path)

    def close(self) -> None:
        if getattr(self, "_file", None) is not None:
            self._file.close()
            os.close(self._fd)
            self._file = None


def load_attrs(path) -> dict:
    """The root attributes of a results file (config, reference, changes), without its data."""
    try:
        with _open_for_reading(Path(path)) as f:
            return dict(f.attrs)
    except OSError as err:
        raise OSError(f"cannot read results file {path}: {err}") from err


def config_changes(attrs: dict) -> list[dict]:
    """The settings changed on resume, ``[{"generation", "key", "old", "new"}, ...]``."""
    return json.loads(attrs.get("config_changes", "[]"))


def _open_for_reading(path: Path) -> h5py.File:
    """Open plainly, which rejects a truncated or damaged file at once; a file that a running
    or killed SWMR writer holds is refused that way and opened in SWMR read mode instead (SWMR
    reads retry damaged metadata for minutes, so they are never the first try)."""
    try:
        return h5py.File(path, "r")
    except OSError as err:
        if "already open for write" not in str(err):
            raise
        return h5py.File(path, "r", swmr=True)


def _fidelity_rows(f) -> dict:
    """The committed ``/fidelity`` rows (empty arrays for a file without the group)."""
    if "fidelity" not in f:
        m = int(f.attrs.get("n_objectives", 0))
        return {"generation": np.zeros(0, np.int64), "index": np.zeros(0, np.int64),
                "coarse": np.zeros((0, m)), "fine": np.zeros((0, m)),
                "fine_status": np.zeros(0, np.int32)}
    group = f["fidelity"]
    n = group["generation"].shape[0]
    return {k: group[k][:n] for k in ("generation", *_FIDELITY)}


def load(path) -> dict:
    """Read a results file (or a run folder holding ``results.h5``) into NumPy arrays; also a
    file that a running or killed run is writing (opened in SWMR read mode).

    Returns ``{"attrs": {...}, "generations": [ {"generation", "n_evals", fields...}, ...],
    "front": {fields..., "densities", "mesh": {...}[, "extras": {...}]} or None,
    "fidelity": {"generation" [R], "index" [R], "coarse" [R, m], "fine" [R, m],
    "fine_status" [R]}}``, generations in order.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "results.h5"
    if not path.exists():
        raise FileNotFoundError(f"no results file at {path}")
    try:
        with _open_for_reading(path) as f:
            out = {"attrs": dict(f.attrs), "generations": [], "front": None}
            group = f["generations"]
            if "generation" not in group:
                raise OSError("not a pdns_jax results file of this version (no "
                              "/generations/generation)")
            n = _committed_rows(group)
            columns = {k: group[k][:n] for k in (*_COMMIT, *_FIELDS)}
            for i in range(n):
                rec = {k: columns[k][i] for k in _FIELDS}
                rec.update(generation=int(columns["generation"][i]),
                           n_evals=int(columns["n_evals"][i]), time=float(columns["time"][i]))
                out["generations"].append(rec)
            if "front" in f:
                front = _read_tree(f["front"])
                front["mesh"] = dict(f["front"].attrs)
                out["front"] = front
            out["fidelity"] = _fidelity_rows(f)
    except (OSError, KeyError) as err:
        raise OSError(f"cannot read results file {path}: {err}") from err
    return out

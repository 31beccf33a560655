"""Checkpoints of the whole engine state (genotypes, objectives, random key, counters) via orbax.

Each save is atomic (orbax writes a temporary folder and renames it), so an interruption during
a save leaves the previous checkpoint intact. Each save also records the size and SHA-256 of
every file it wrote (``DIR/digests/N.json``); a restore checks them first, so a truncated or
altered checkpoint is reported by file name before orbax reads anything (a failed read in
orbax's concurrent restore leaves its other reads to fail noisily on a closed event loop).
Restoring needs a template state of the same structure (the state a fresh ``init`` gives); a
missing, empty or unreadable checkpoint raises :class:`CheckpointError`, never a silent restart.

In a run of several processes every process saves and restores together (orbax writes each
array once, from the process that holds it); process 0 alone writes the digests.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import jax
import orbax.checkpoint as ocp
from etils import epath
from jax.sharding import NamedSharding, PartitionSpec

from pdns_jax.runtime.parallel import design_mesh
from pdns_jax.runtime.processes import on_primary


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or cannot be read."""


def _files(folder: Path) -> dict[str, tuple[int, str]]:
    """``{relative path: (size in bytes, sha256 hex)}`` of the files under ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size,
                                         hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _orbax_reason(err: Exception) -> str:
    """The useful part of an orbax/TensorStore error: its first line without the spec dump."""
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    text = re.sub(r"\s*\[tensorstore_spec=.*$", "", text)
    local = re.findall(r'local file "([^"]+)": (.*?)(?=$| \[)', text)
    return f"{local[-1][0]}: {local[-1][1]}" if local else text


def _names(path) -> tuple[str, ...]:
    """A pytree key path as plain names (NamedTuple fields and dict keys alike)."""
    return tuple(str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k)))) for k in path)


class Checkpointer:
    """Numbered checkpoints (by generation) in ``directory``, keeping the ``max_to_keep`` latest."""

    def __init__(self, directory, max_to_keep: int = 3, describe=None):
        """``describe``: how a failure of process 0's digest write reads on the other
        processes of a run (:func:`~pdns_jax.runtime.processes.on_primary`)."""
        self.directory = Path(directory).absolute()
        self._describe = describe
        self.digests = self.directory / "digests"
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
        )

    def save(self, state, generation: int) -> None:
        """Save ``state`` as checkpoint ``generation`` (once; a second save of it is a no-op)."""
        generation = int(generation)
        if generation in self._manager.all_steps():
            return
        self._manager.save(generation, args=ocp.args.StandardSave(state), force=True)
        self._manager.wait_until_finished()
        kept = {str(s) for s in self._manager.all_steps()}

        def write_digest():  # one process writes it (all have saved their shards)
            self.digests.mkdir(exist_ok=True)
            digest = self.digests / f"{generation}.json"
            digest.with_suffix(".tmp").write_text(
                json.dumps(_files(self.directory / str(generation))), encoding="utf-8")
            digest.with_suffix(".tmp").replace(digest)
            for old in self.digests.glob("*.json"):
                if old.stem not in kept:
                    old.unlink()

        on_primary(write_digest, self._describe)

    def latest(self) -> int | None:
        return self._manager.latest_step()

    def _verify(self, generation: int) -> None:
        """Compare checkpoint ``generation``'s files with the digest written at its save (a
        checkpoint saved without one is left to orbax)."""
        digest = self.digests / f"{generation}.json"
        if not digest.exists():
            return
        where = f"checkpoint {generation} in {self.directory} is unreadable"
        try:
            expected = json.loads(digest.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise CheckpointError(f"{where}: its digest {digest} is damaged ({err})") from None
        folder = self.directory / str(generation)
        found = _files(folder)
        for name, (size, sha) in expected.items():
            if name not in found:
                raise CheckpointError(f"{where}: file {folder / name} is missing")
            if found[name][0] != size:
                raise CheckpointError(f"{where}: file {folder / name} has {found[name][0]} "
                                      f"bytes, {size} were written (truncated or replaced)")
            if found[name][1] != sha:
                raise CheckpointError(f"{where}: file {folder / name} differs from what was "
                                      "written (checksum mismatch)")

    def _check_shapes(self, generation: int, template) -> None:
        """Compare the array shapes recorded in checkpoint ``generation``'s metadata with
        ``template``'s, so a mismatch is one clear error and orbax never starts reading."""
        handler = ocp.StandardCheckpointHandler()
        try:
            tree = handler.metadata(epath.Path(self.directory / str(generation) / "default"))
        except Exception:  # no or unreadable metadata: orbax's restore reports it
            return
        finally:
            handler.close()
        stored = {_names(p): leaf for p, leaf in jax.tree_util.tree_leaves_with_path(tree)}
        for path, leaf in jax.tree_util.tree_leaves_with_path(template):
            name = _names(path)
            have = stored.get(name)
            shape = tuple(getattr(have, "shape", ()) or ())
            if have is not None and shape != tuple(leaf.shape):
                raise CheckpointError(
                    f"checkpoint {generation} in {self.directory} holds {'/'.join(name)} of "
                    f"shape {shape}, this run needs {tuple(leaf.shape)} (a different "
                    "population size or genotype than the run's config.toml?)")

    def restore(self, template, generation: int | None = None):
        """The saved state (latest unless ``generation`` is given), shaped like ``template``."""
        steps = self._manager.all_steps()
        if not steps:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        generation = max(steps) if generation is None else int(generation)
        if generation not in steps:
            raise CheckpointError(f"no checkpoint {generation} in {self.directory} (have {steps})")
        self._verify(generation)
        self._check_shapes(generation, template)
        # Restored replicated over every device (of every process), as the run places its
        # state, whatever the devices it was saved from: a run may resume with another
        # device or process count.
        device = NamedSharding(design_mesh(), PartitionSpec())

        def abstract_leaf(x):
            s = ocp.utils.to_shape_dtype_struct(x)
            if isinstance(s, jax.ShapeDtypeStruct):
                return jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=device)
            return s

        abstract = jax.tree_util.tree_map(abstract_leaf, template)
        try:
            return self._manager.restore(generation, args=ocp.args.StandardRestore(abstract))
        except Exception as err:  # orbax raises many types for damaged files
            raise CheckpointError(
                f"checkpoint {generation} in {self.directory} is unreadable: "
                f"{_orbax_reason(err)}"
            ) from err

    def close(self) -> None:
        self._manager.close()

"""Checkpoints of the whole engine state (genotypes, objectives, random key, counters) via orbax.

Each save is atomic (orbax writes a temporary folder and renames it), so an interruption during
a save leaves the previous checkpoint intact. Restoring needs a template state of the same
structure (the state a fresh ``init`` gives); a missing, empty or unreadable checkpoint folder
raises :class:`CheckpointError` — never a silent restart.
"""

from __future__ import annotations

from pathlib import Path

import jax
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or cannot be read."""


class Checkpointer:
    """Numbered checkpoints (by generation) in ``directory``, keeping the ``max_to_keep`` latest."""

    def __init__(self, directory, max_to_keep: int = 3):
        self.directory = Path(directory).absolute()
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
        )

    def save(self, state, generation: int) -> None:
        """Save ``state`` as checkpoint ``generation`` (overwriting one of the same number)."""
        generation = int(generation)
        if generation in self._manager.all_steps():
            return
        self._manager.save(generation, args=ocp.args.StandardSave(state), force=True)
        self._manager.wait_until_finished()

    def latest(self) -> int | None:
        return self._manager.latest_step()

    def restore(self, template, generation: int | None = None):
        """The saved state (latest unless ``generation`` is given), shaped like ``template``."""
        steps = self._manager.all_steps()
        if not steps:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        generation = max(steps) if generation is None else int(generation)
        if generation not in steps:
            raise CheckpointError(f"no checkpoint {generation} in {self.directory} (have {steps})")
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
        try:
            return self._manager.restore(generation, args=ocp.args.StandardRestore(abstract))
        except Exception as err:  # orbax raises many types for damaged files
            raise CheckpointError(
                f"checkpoint {generation} in {self.directory} is unreadable: "
                f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
            ) from err

    def close(self) -> None:
        self._manager.close()

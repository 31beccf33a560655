"""The processes of one run: one, or several joined with ``jax.distributed``.

A run started as several processes (on one host or many) joins them when the settings are in
the environment: ``JAX_COORDINATOR_ADDRESS`` (``host:port`` of process 0),
``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``, or a SLURM job step (``srun``) of more than one
task (``jax.distributed.initialize()`` reads SLURM's own variables). Every process then runs the
same program: ``jax.devices()`` spans all of them, each generation's evaluation is sharded
over every device, and the engine state is replicated, so each process holds the same state.

Only process 0 (the *primary*) touches the run folder's files other than checkpoints (orbax
saves and restores those from all processes together). What it does alone goes through
:func:`on_primary`, which hands every other process the outcome (a small value, or the
failure that ends the run), so all processes take the same path and exit with the same code.
With one process all of this is the plain call.
"""

from __future__ import annotations

import os

import jax
import numpy as np

__all__ = ["ProcessError", "RelayedFailure", "agreed", "any_process", "is_agreed",
           "is_primary", "join", "on_primary"]

SETTINGS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")

JOIN_TIMEOUT_S = 300  # how long a process waits for the others to join

_TEXT_BYTES = 2048  # a relayed failure's message, truncated to this many UTF-8 bytes


class ProcessError(RuntimeError):
    """The processes of a run cannot be joined, or one of them stopped during the run."""


class RelayedFailure(Exception):
    """What ended the run on the primary, seen by another process: the exit code and the
    line the primary printed."""

    def __init__(self, code: int, line: str):
        super().__init__(line)
        self.code, self.line = code, line


def agreed(err: BaseException) -> BaseException:
    """Mark ``err`` as ending every process alike (each raises it, or its relay, at the same
    point); returns it."""
    err.every_process = True
    return err


def is_agreed(err: BaseException) -> bool:
    """Whether every process ends with ``err`` (or its relay) at the same point, so that all
    of them are alive to pass JAX's shutdown barrier together."""
    return isinstance(err, RelayedFailure) or getattr(err, "every_process", False)


_SLURM = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_PROCID", "SLURM_LOCALID")


def _slurm_tasks(env) -> int:
    """The task count of the SLURM job step this runs in (1 outside ``srun``, which alone sets
    ``SLURM_STEP_NUM_TASKS``: a batch script's own step is one process)."""
    if not all(name in env for name in _SLURM):
        return 1
    tasks = env.get("SLURM_STEP_NUM_TASKS") or "1"
    try:
        return int(tasks)
    except ValueError:
        raise ProcessError(f"SLURM's task count must be an integer, got {tasks!r}") from None


def join(env=None) -> int:
    """Join the run's other processes when the environment names them (module docstring);
    returns the number of processes (1 when nothing is set: a single-process run). Call it
    before anything starts JAX's backends.

    Raises:
      ProcessError: settings that are incomplete or out of range, or processes that did not
        all join within :data:`JOIN_TIMEOUT_S`.
    """
    env = os.environ if env is None else env
    given = {name: env.get(name, "") for name in SETTINGS}
    if not any(given.values()) and _slurm_tasks(env) <= 1:
        return 1
    if any(given.values()) and not all(given.values()):
        missing = ", ".join(name for name, value in given.items() if not value)
        raise ProcessError(f"a multi-process run needs all of {', '.join(SETTINGS)}; "
                           f"{missing} not set")
    address = count = index = None
    if all(given.values()):
        address = given["JAX_COORDINATOR_ADDRESS"]
        try:
            count, index = int(given["JAX_NUM_PROCESSES"]), int(given["JAX_PROCESS_ID"])
        except ValueError:
            raise ProcessError("JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers, got "
                               f"{given['JAX_NUM_PROCESSES']!r} and "
                               f"{given['JAX_PROCESS_ID']!r}") from None
        if count < 1 or not 0 <= index < count:
            raise ProcessError(f"JAX_PROCESS_ID must be in [0, JAX_NUM_PROCESSES), got "
                               f"{index} of {count}")
        if ":" not in address:
            raise ProcessError(f"JAX_COORDINATOR_ADDRESS must be host:port, got {address!r}")
        if count == 1:
            return 1
    # CPU devices of different processes meet through gloo (XLA's in-process collectives
    # cannot cross a process); accelerators use their own (NCCL on GPUs).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(address, count, index,
                                   initialization_timeout=JOIN_TIMEOUT_S)
    except Exception as err:  # the runtime raises several types for a failed join
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ProcessError(f"could not join the run's processes at {address or 'SLURM'}: "
                           f"{first}") from None
    return jax.process_count()


def is_primary() -> bool:
    """Whether this is process 0, the one that writes the run folder."""
    return jax.process_index() == 0


def _gather(values: np.ndarray) -> np.ndarray:
    """``values`` of every process, stacked along a new leading axis (a collective)."""
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(values))


def any_process(flag: bool) -> bool:
    """Whether ``flag`` holds on any process (every process must call it)."""
    if jax.process_count() == 1:
        return bool(flag)
    return bool(_gather(np.asarray(bool(flag))).any())


def on_primary(fn, describe=None):
    """``fn()`` on the primary only; every process returns its result, which must be
    ``None``, a bool or an int of 64 bits (every process must call this at the same point).

    Should ``fn`` raise, the primary raises it again and every other process raises
    :class:`RelayedFailure` with ``describe(err)``, the ``(exit code, line)`` the primary's
    failure ends the run with (``describe`` returns ``None`` for a failure it does not know:
    code 1 and the exception's first line); both are :func:`agreed`.
    """
    if jax.process_count() == 1:
        return fn()
    result, failure = None, None
    if is_primary():
        try:
            result = fn()
            if not isinstance(result, (type(None), bool, int, np.integer, np.bool_)):
                raise TypeError(f"on_primary relays None, a bool or an int, got "
                                f"{type(result).__name__}")
            if not -2**63 <= int(result or 0) < 2**63:
                raise OverflowError(f"on_primary relays an int of 64 bits, got {result}")
        except BaseException as err:  # noqa: BLE001 - relayed, then raised again below
            failure = err
    message = np.zeros(3 + _TEXT_BYTES, np.int64)  # code, kind of result, value, the line
    try:
        code, line = 0, ""
        if failure is not None:
            first = str(failure).splitlines()[0] if str(failure) else ""
            code, line = (describe(failure) if describe is not None else None) or (
                1, f"error: {type(failure).__name__}: {first}")
            code = code or 1  # a failure never reads as success elsewhere
        kind = {type(None): 0, bool: 1, np.bool_: 1}.get(type(result), 2)
        raw = np.frombuffer(line.encode()[:_TEXT_BYTES], np.uint8)
        message[:3] = code, kind, int(result or 0)
        message[3:3 + raw.size] = raw
    except Exception as err:  # noqa: BLE001 - the primary's description failed: a failure
        message[:] = 0
        message[0] = 1
        failure = failure or err
    every = _gather(message)
    code, kind, value = (int(v) for v in every[0, :3])
    if failure is not None:
        raise agreed(failure)
    if code:
        line = bytes(every[0, 3:].astype(np.uint8)).rstrip(b"\0").decode(errors="replace")
        raise RelayedFailure(code, line)
    return (None, bool(value), value)[kind]

"""Evaluation of a batch of designs sharded over devices along the batch axis.

Inside ``jit``, the batch is padded to a multiple of the device count and split over a one-axis
device mesh (``"designs"``) with ``jax.shard_map``: each device evaluates its own rows with the
task's own batching (a ``lax.map`` of one design at a time on a CPU, ``vmap`` on an
accelerator), so a design's arithmetic is the same on any number of devices. On a CPU the
devices are host devices, one per core by default (:func:`use_cpu_devices`, the run's
``run.cpu_devices``). With ``jax.distributed.initialize()`` called first on every host,
``jax.devices()`` spans all hosts and the same code shards over them. With one device this is
the plain call.
"""

from __future__ import annotations

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

__all__ = ["design_mesh", "shard_batch", "use_cpu_devices"]


def design_mesh() -> Mesh:
    """A one-axis mesh ``("designs",)`` over all devices."""
    return Mesh(np.asarray(jax.devices()), ("designs",))


def shard_batch(fn, batch, cost=None):
    """``fn(batch)`` with the leading axis of every leaf of ``batch`` (and of the output)
    split over all devices, each device calling ``fn`` on its rows. Call inside ``jit``; ``fn``
    must be batch-wise (row ``i`` of the output depends on row ``i`` of the input only), so
    padding and reordering rows do not change the result.

    ``cost`` (optional, ``[B]``): each row's expected cost. The rows are then dealt to the
    devices in decreasing cost (the most expensive to device 0, the next to device 1, ...),
    so each device gets a like share of the work instead of a contiguous block (a device
    that holds the few designs that touch an object otherwise runs long after the others).
    """
    n_dev = jax.device_count()
    if n_dev == 1:
        return fn(batch)
    size = jax.tree_util.tree_leaves(batch)[0].shape[0]
    per = -(-size // n_dev)
    padded = per * n_dev
    rows = jnp.minimum(jnp.arange(padded), size - 1)  # padding repeats the last row
    if cost is not None:
        key = jnp.concatenate([-jnp.asarray(cost, jnp.float32), jnp.full(padded - size, jnp.inf)])
        ranked = jnp.argsort(key, stable=True)  # expensive first, padding last
        k = jnp.arange(padded)
        rows = jnp.zeros(padded, jnp.int32).at[(k % n_dev) * per + k // n_dev].set(
            jnp.minimum(ranked, size - 1).astype(jnp.int32))
        # a padding row stands for the last row: it is dealt last and its output dropped
        real = jnp.zeros(padded, bool).at[(k % n_dev) * per + k // n_dev].set(ranked < size)
    spec = PartitionSpec("designs")
    # check_vma=False: the simulators' while loops carry values that start as constants
    # (unvarying over the mesh) and become per-device; fn is batch-wise, so nothing crosses.
    sharded = jax.shard_map(fn, mesh=design_mesh(), in_specs=spec, out_specs=spec,
                            check_vma=False)
    out = sharded(jax.tree_util.tree_map(lambda x: x[rows], batch))
    if cost is None:
        return jax.tree_util.tree_map(lambda y: y[:size], out)
    # row i of the batch sits at the layout position where rows == i and the row is real
    where = jnp.zeros(size, jnp.int32).at[jnp.where(real, rows, size)].set(
        jnp.arange(padded, dtype=jnp.int32), mode="drop")
    return jax.tree_util.tree_map(lambda y: y[where], out)


_FORCED = re.compile(r"--xla_force_host_platform_device_count=(\d+)")

# XLA's CPU collectives abort the process (SIGABRT) when one device waits more than 40 s for
# another at a collective, and the gather of a batch's rows is one: a device whose designs
# are slower than the other's by that much would end the run. Between processes (gloo) a
# collective fails after 30 min by default: a process whose designs take that much longer
# than another's would end a run of several processes. Seconds, -1 for never.
COLLECTIVE_WAITS = {
    "xla_cpu_collective_call_terminate_timeout_seconds": -1,  # never abort a waiting device
    "xla_cpu_collective_call_warn_stuck_timeout_seconds": 3600,  # log a wait of an hour
    "xla_cpu_collective_timeout_seconds": 7 * 24 * 3600,  # gloo: a week
}


def use_cpu_devices(n: int = 0) -> int:
    """Ask for ``n`` CPU devices (``0``: one per core) before JAX starts its CPU client; returns
    the count asked for, or the one already set (``XLA_FLAGS``' forced host device count, or a
    client already started, which this cannot change).

    Also sizes the CPU client's thread pool (``NPROC``, read when the client starts): each
    device's computation holds a pool thread while the LAPACK solve of
    :mod:`fem_jax.banded` runs as a host callback, and the callback's argument copies need a
    free one, so with one device per core a pool of one thread per core deadlocks. And it
    sets XLA's collective waits (:data:`COLLECTIVE_WAITS`, where ``XLA_FLAGS`` does not name
    them): the devices meet at the end of each batch, one may wait there for the other's
    slower designs for minutes, and by default XLA aborts the process after 40 s.
    """
    from jax._src import xla_bridge

    if n < 0:
        raise ValueError(f"cpu devices must be >= 0 (0: one per core), got {n}")
    forced = _FORCED.search(os.environ.get("XLA_FLAGS", ""))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)  # the cores this process may use (a SLURM allocation, taskset)
    want = int(forced.group(1)) if forced else (n or cores)
    if xla_bridge.backends_are_initialized():
        return jax.local_device_count("cpu") if jax.default_backend() == "cpu" else want
    threads = max(cores, want) + want
    if int(os.environ.get("NPROC", "0") or 0) < threads:
        os.environ["NPROC"] = str(threads)
    flags = os.environ.get("XLA_FLAGS", "")
    waits = [f"--{name}={value}" for name, value in COLLECTIVE_WAITS.items()
             if f"--{name}=" not in flags]
    if waits:
        os.environ["XLA_FLAGS"] = " ".join([flags, *waits]).strip()
    if not forced:
        jax.config.update("jax_num_cpu_devices", want)
    return want

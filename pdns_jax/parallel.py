"""Evaluation of a batch of designs sharded over devices along the batch axis.

Inside ``jit``, the batch is padded to a multiple of the device count and constrained to a
``NamedSharding`` over a one-axis device mesh (``"designs"``), so XLA partitions the batched
evaluation across devices (GPUs, or CPU devices forced with
``XLA_FLAGS=--xla_force_host_platform_device_count=N``). With ``jax.distributed.initialize()``
called first on every host, ``jax.devices()`` spans all hosts and the same code shards over
them. With one device this is the plain call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def design_mesh() -> Mesh:
    """A one-axis mesh ``("designs",)`` over all devices."""
    return Mesh(np.asarray(jax.devices()), ("designs",))


def shard_batch(fn, batch):
    """``fn(batch)`` with the leading axis of every leaf of ``batch`` (and of the output)
    sharded over all devices. Call inside ``jit``; ``fn`` must be batch-wise (row ``i`` of the
    output depends on row ``i`` of the input only), so padding rows do not change the result."""
    n_dev = jax.device_count()
    if n_dev == 1:
        return fn(batch)
    size = jax.tree_util.tree_leaves(batch)[0].shape[0]
    padded = -(-size // n_dev) * n_dev
    sharding = NamedSharding(design_mesh(), PartitionSpec("designs"))

    def pad(x):
        extra = jnp.repeat(x[-1:], padded - size, axis=0)
        return jax.lax.with_sharding_constraint(jnp.concatenate([x, extra]), sharding)

    out = fn(jax.tree_util.tree_map(pad, batch))
    out = jax.tree_util.tree_map(lambda y: jax.lax.with_sharding_constraint(y, sharding), out)
    return jax.tree_util.tree_map(lambda y: y[:size], out)

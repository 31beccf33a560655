"""What a run needs around the search: its configuration, checkpoints, results file and
devices.

``config`` (the validated TOML configuration), ``checkpoint`` (orbax checkpoints with digests),
``results`` (the append-only HDF5 results file), ``parallel`` (devices and sharded
evaluation), ``processes`` (a run of several processes joined with ``jax.distributed``). It
may import the design space, nothing above it.
"""

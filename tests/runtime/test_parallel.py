"""Evaluation split over several CPU devices: the same objectives as one device, bit for bit,
for the grasp task, whose LAPACK solve is a host callback on every device (a pool of one
thread per core deadlocks there: ``use_cpu_devices`` sizes it)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pdns_jax.runtime.parallel import use_cpu_devices

ROOT = Path(__file__).parents[2]

SCRIPT = textwrap.dedent("""
    import jax
    from pdns_jax.runtime.parallel import shard_batch, use_cpu_devices
    assert use_cpu_devices(2) == 2
    jax.config.update("jax_enable_x64", True)
    import dataclasses
    import numpy as np
    import jax.numpy as jnp
    from fem_jax.newton import NewtonStatus
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.design.genotype import Population, random_population
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import reference_finger

    config = config_lib.from_dict({
        "task": {"name": "grasp", "nelx": 50, "nely": 26},
        "genotype": {"n_max": 48, "th_max": 3.0, "n_init": 30},
        "grasp": {"newton_rtol": 1e-6}})
    f1 = dataclasses.replace(config.scenario[0], close_steps=3, pull_steps=4)
    config.scenario = [f1]
    task = make_task(config)
    assert jax.device_count() == 2 and task.fem_batch == 1
    ref = reference_finger(task)
    pop = random_population(jax.random.key(3), task.space, 4, 30)
    # the reference finger on each device (rows 2 and 5 of 7, padded to 8), random designs
    designs = Population(*(jnp.concatenate([a[:2], b, a[2:], b, a[:1]])
                           for a, b in zip(pop, ref)))
    one = jax.jit(task.evaluate)(designs)
    # as the run evaluates a task with a cost: designs dealt to the devices by their cost
    # (the plain split without a cost is the structural tasks', tests/test_run.py)
    dealt = jax.jit(lambda p: shard_batch(task.evaluate, p, task.evaluation_cost(p)))(designs)
    cost = np.asarray(task.evaluation_cost(designs))
    skipped = (np.asarray(one.extras["status"]) == NewtonStatus.NOT_SIMULATED).all(1)
    assert np.array_equal(cost == 0, skipped) and skipped.any() and cost[2] == cost[5] > 0
    for a, b in ((one.extras["status"], dealt.extras["status"]),
                 (one.extras["histories"]["f1"]["t"], dealt.extras["histories"]["f1"]["t"])):
        assert np.array_equal(np.asarray(a), np.asarray(b)), (a, b)
    # values to rounding: the batch dealt by cost is another compiled program
    for a, b in ((one.objectives, dealt.objectives), (one.constraints, dealt.constraints)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    # dealing by cost is a permutation and its inverse, whatever the costs and the padding
    for size in (1, 2, 5, 8):
        x = jnp.arange(size * 3.0).reshape(size, 3)
        for c in (jnp.zeros(size), jnp.arange(size) % 3, -jnp.arange(size)):
            y = jax.jit(lambda x, c: shard_batch(lambda b: b * 2 + 1, x, c))(x, c)
            assert np.array_equal(np.asarray(y), np.asarray(x * 2 + 1)), (size, c)
    obj = np.asarray(one.objectives)
    assert obj[2, 0] < 0 and obj[2, 0] == obj[5, 0], obj  # the finger holds the disc
    print("ok", obj[:, 0].tolist())
""")


def test_two_cpu_devices_give_one_device_objectives():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("XLA_FLAGS", None)
    env.pop("NPROC", None)
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("ok")


def test_cpu_devices_are_checked():
    with pytest.raises(ValueError, match="cpu devices must be >= 0"):
        use_cpu_devices(-1)


# Two CPU devices meet at a psum, device 1 a few seconds late (it sleeps in a host callback);
# argv: the lateness (s), then "patched" to ask XLA to abort after 2 s of waiting.
LATE = textwrap.dedent("""
    import os, sys, time
    import numpy as np
    from pdns_jax.runtime import parallel
    if sys.argv[2] == "patched":
        parallel.COLLECTIVE_WAITS = {
            "xla_cpu_collective_call_terminate_timeout_seconds": 2,
            "xla_cpu_collective_call_warn_stuck_timeout_seconds": 1}
    parallel.use_cpu_devices(2)
    print(os.environ["XLA_FLAGS"], flush=True)
    import jax, jax.numpy as jnp
    from jax.sharding import Mesh, PartitionSpec as P

    def nap(i):
        time.sleep(float(sys.argv[1]) * float(i[0]))
        return i

    def body(i):
        i = jax.pure_callback(nap, jax.ShapeDtypeStruct(i.shape, i.dtype), i)
        return jax.lax.psum(i, "d")

    mesh = Mesh(np.array(jax.devices()), ("d",))
    f = jax.jit(jax.shard_map(body, mesh=mesh, in_specs=P("d"), out_specs=P("d")))
    print("sum", np.asarray(f(jnp.arange(2.0))).tolist(), flush=True)
""")


@pytest.mark.parametrize("setting", ["patched", "default"])
def test_a_device_may_wait_at_a_collective_without_the_run_being_aborted(setting):
    """XLA aborts a process whose device waits at a collective longer than its terminate
    timeout (40 s by default; 2 s patched here, so a device 5 s late aborts it, which shows the
    flags take effect when ``use_cpu_devices`` sets them). With the package's settings the wait
    never aborts: the 5 s late device's sum arrives, and XLA_FLAGS says -1."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("XLA_FLAGS", None)
    env.pop("NPROC", None)
    proc = subprocess.run([sys.executable, "-c", LATE, "5", setting], env=env,
                          capture_output=True, text=True, timeout=120)
    if setting == "patched":
        assert proc.returncode != 0 and "Termination timeout" in proc.stderr, proc.stderr[-2000:]
        assert "sum" not in proc.stdout
    else:
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "--xla_cpu_collective_call_terminate_timeout_seconds=-1" in proc.stdout
        assert "sum [1.0, 1.0]" in proc.stdout
        assert "may be stuck" not in proc.stderr  # the wait logs after an hour, not 20 s

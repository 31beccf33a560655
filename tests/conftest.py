"""Test-session settings. One BLAS thread, as the packages set it, but before any test module
imports numpy first (see ``pdns_jax/__init__.py``). One persistent XLA compilation cache for
the whole session: many tests compile the same program (the demo run, in-process and in the
command-line subprocesses, which inherit the setting), and a cache hit skips XLA. Programs
with a host callback (the CPU LAPACK solve) are never cached, so the grasp tests still compile
theirs. The cache lives in a fresh folder that the controlling process removes at the end."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import shutil  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the controller; xdist workers inherit it
    _SESSION_CACHE = tempfile.mkdtemp(prefix="pdns_jax_test_xla_")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _SESSION_CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
else:
    _SESSION_CACHE = None

import numpy as np  # noqa: E402
import pytest  # noqa: E402

ROOT = Path(__file__).parent.parent


def pytest_unconfigure(config):
    if _SESSION_CACHE is not None:
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture(scope="module")
def grasp_run(tmp_path_factory):
    """A grasp run folder (``configs/grasp_small.toml``) whose front holds the reference
    finger, a finger made of two pieces (one from F, one from S) and an empty design, with
    synthetic per-scenario histories, written as a run writes it (no simulation)."""
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime.results import ResultsWriter
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import chain_design, reference_finger

    config = config_lib.load(ROOT / "configs" / "grasp_small.toml")
    task = make_task(config)
    finger = reference_finger(task)
    (fx, fy), (sx, sy) = task.space.to_physical(task.space.fixed_array()[:, :2]).tolist()
    split = chain_design(task.space, [([(fx, fy), (fx + 20, fy)], 0.8),
                                      ([(sx, sy), (sx + 20, sy)], 0.8)], 2.0)
    empty = np.asarray(finger.nodes)
    nodes = np.concatenate([finger.nodes, split.nodes, empty])
    alive = np.concatenate([finger.alive, split.alive,
                            np.arange(task.space.n_max)[None] < task.space.n_fixed])
    n = nodes.shape[0]
    objectives = np.array([[-5.0, -4.0, -3.0, -2.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    rec = {"nodes": nodes, "alive": alive, "objectives": objectives,
           "descriptors": np.zeros((n, 10)), "constraints": -np.ones(n),
           "status": np.zeros(n, np.int32), "overflow": np.zeros(n, np.int32),
           "fitness": np.full(n, np.inf)}
    out = tmp_path_factory.mktemp("grasp") / "run"
    out.mkdir()
    attrs = {"config": config.to_toml(), "version": "0", "task": "grasp", "n_objectives": 4,
             "config_changes": "[]", **task.hv_reference.attrs()}
    writer = ResultsWriter(out / "results.h5", attrs=attrs, template=rec)
    writer.append_generation(0, n, rec)
    rho = np.stack([np.asarray(task.design(nodes[i], alive[i])[1]) for i in range(n)])
    steps = {sc.name: sc.n_steps for sc in task.scenarios}
    histories = {name: {field: np.linspace(0.0, 1.0, n * k).reshape(n, k)
                        for field in ("pull_force", "contact_area", "object_energy",
                                      "min_distance")} for name, k in steps.items()}
    writer.write_front(rec, rho, task.mesh,
                       extras={"status": np.zeros((n, 4), np.int32), "histories": histories},
                       objective_names=list(task.objective_names))
    return out, task, rec, rho

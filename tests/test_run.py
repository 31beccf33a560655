import gc
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdns_jax import config as config_lib
from pdns_jax.checkpoint import Checkpointer, CheckpointError
from pdns_jax.results import load
from pdns_jax.run import main, run

ROOT = Path(__file__).parent.parent
TINY = [
    "task.nelx=16", "task.nely=6", "genotype.n_max=10", "genotype.n_init=6",
    "genotype.d_max=0.5", "algorithm.pop_size=8", "algorithm.n_offspring=8",
    "budget.generations=10", "run.checkpoint_every=5", "run.progress=false",
]


def tiny_config(*extra):
    return config_lib.load(ROOT / "configs" / "demo.toml", [*TINY, *extra])


def final_state(out):
    ckpt = Checkpointer(out / "checkpoints")
    step = ckpt.latest()
    ckpt.close()
    return step, load(out)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight") / "run"
    run(tiny_config(), out)
    return out


def test_run_writes_results_checkpoints_and_plots(straight):
    res = load(straight)
    assert [g["generation"] for g in res["generations"]] == list(range(11))
    last = res["generations"][-1]
    assert last["nodes"].shape == (8, 10, 4) and last["objectives"].shape == (8, 1)
    assert last["descriptors"].shape == (8, 10) and last["status"].shape == (8,)
    front = res["front"]
    assert front is not None and front["densities"].shape[1:] == (6, 16)
    assert front["mesh"]["nelx"] == 16 and "bottom" in front["mesh"]["row_order"]
    assert np.isfinite(front["objectives"]).all() and (front["constraints"] <= 0).all()
    assert "[task]" in res["attrs"]["config"] and res["attrs"]["version"]
    for name in ("progress", "front", "gallery"):
        assert (straight / "plots" / f"{name}.png").stat().st_size > 5000


def test_five_plus_resume_plus_five_is_bit_identical(straight, tmp_path):
    out = tmp_path / "run"
    run(tiny_config(), out, stop_after=5)
    assert final_state(out)[0] == 5 and load(out)["front"] is None
    run(tiny_config(), out, resume=True)
    a, b = load(straight), load(out)
    assert len(a["generations"]) == len(b["generations"]) == 11
    for ga, gb in zip(a["generations"], b["generations"], strict=True):
        for key in ("nodes", "alive", "objectives", "descriptors", "fitness", "status"):
            np.testing.assert_array_equal(ga[key], gb[key])
    np.testing.assert_array_equal(a["front"]["densities"], b["front"]["densities"])


def start_long_run(out):
    args = ["--config", str(ROOT / "configs/demo.toml"), "--out", str(out)]
    long_run = ["budget.generations=100000", "run.checkpoint_every=1000"]
    args += [f"--set={s}" for s in TINY + long_run]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "pdns_jax.run", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def wait_for_generations(out, proc, count, timeout=300):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
        try:
            if len(load(out)["generations"]) >= count:
                return
        except (FileNotFoundError, OSError, KeyError):
            pass
    raise AssertionError(f"the run did not log {count} generations in {timeout} s")


def test_interrupt_saves_and_exits_cleanly(tmp_path):
    out = tmp_path / "run"
    proc = start_long_run(out)
    try:
        wait_for_generations(out, proc, 3)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err
    step, res = final_state(out)
    assert step is not None and step >= 2
    assert res["generations"][-1]["generation"] == step
    with h5py.File(out / "results.h5") as f:  # a complete, readable file
        assert "generations" in f


def test_refuses_existing_run_and_bad_resume(straight, tmp_path, capsys):
    base = ["--config", str(ROOT / "configs/demo.toml")] + [f"--set={s}" for s in TINY]
    assert main([*base, "--out", str(straight)]) == 2
    assert "holds another run" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "no checkpoints" in capsys.readouterr().err
    assert main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main([*base, "--set=budget.generations=0", "--out", str(tmp_path / "z")]) == 2
    assert "budget.generations" in capsys.readouterr().err
    assert main([*base, "--set=task.name=bridge", "--out", str(tmp_path / "z")]) == 2
    assert "task.name" in capsys.readouterr().err


def test_corrupt_checkpoint_is_an_error(tmp_path):
    out = tmp_path / "run"
    run(tiny_config("budget.generations=2", "run.checkpoint_every=1"), out, stop_after=1)
    for path in (out / "checkpoints").rglob("*"):
        if path.is_file() and path.stat().st_size > 0 and "metadata" not in path.name.lower():
            path.write_bytes(b"garbage")
    with pytest.raises(CheckpointError):
        run(tiny_config("budget.generations=2", "run.checkpoint_every=1"), out, resume=True)


def test_unwritable_folder_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    args = ["--config", str(ROOT / "configs/demo.toml"), "--out", str(blocker / "run")]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "pdns_jax.run", *args], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    err = proc.stderr
    assert err.startswith("error:") and len(err.strip().splitlines()) == 1


def test_two_devices_give_the_single_device_result(straight, tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    args = ["--config", str(ROOT / "configs/demo.toml"), "--out", str(out)]
    args += [f"--set={s}" for s in TINY + ["budget.generations=3"]]
    proc = subprocess.run([sys.executable, "-m", "pdns_jax.run", *args], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "devices: 2" in proc.stdout
    one, two = load(straight)["generations"][:4], load(out)["generations"]
    for ga, gb in zip(one, two, strict=True):
        np.testing.assert_array_equal(ga["nodes"], gb["nodes"])  # the same search
        ok = ga["constraints"] <= 0
        np.testing.assert_allclose(ga["objectives"][ok], gb["objectives"][ok], rtol=1e-9)
        # designs held by void material only (compliance ~1e10, condition ~1e9) agree to
        # round-off of their conditioning
        np.testing.assert_allclose(ga["objectives"], gb["objectives"], rtol=1e-3)


def test_killed_run_leaves_a_readable_results_file(tmp_path):
    out = tmp_path / "run"
    proc = start_long_run(out)
    try:
        wait_for_generations(out, proc, 3)
        time.sleep(1.5)
    finally:
        proc.kill()  # SIGKILL: no handler runs
        proc.wait()
    res = load(out)
    gens = [g["generation"] for g in res["generations"]]
    assert len(gens) >= 3 and gens == list(range(len(gens)))


def test_disk_full_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    import errno

    from pdns_jax import results

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "results.h5"))

    monkeypatch.setattr(results.ResultsWriter, "append_generation", full)
    gc.collect()  # let earlier tests' background objects report now, not into this capture
    capsys.readouterr()
    base = ["--config", str(ROOT / "configs/demo.toml")] + [f"--set={s}" for s in TINY]
    assert main([*base, "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: No space left on device") and len(err.splitlines()) == 1

import gc
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdns_jax.run import main, run
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.checkpoint import Checkpointer, CheckpointError
from pdns_jax.runtime.results import config_changes, load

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
    """One line on stderr and one exit code per class of failure (README)."""
    base = ["--config", str(ROOT / "configs/demo.toml")] + [f"--set={s}" for s in TINY]
    assert main([*base, "--out", str(straight)]) == 3
    assert "holds another run" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "none"), "--resume"]) == 3
    assert "nothing to resume" in capsys.readouterr().err
    assert main([*base, "--out", str(straight / "config.toml")]) == 3
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main([*base, "--set=budget.generations=0", "--out", str(tmp_path / "z")]) == 2
    assert "budget.generations" in capsys.readouterr().err
    assert main([*base, "--set=task.name=bridge", "--out", str(tmp_path / "z")]) == 2
    assert "task.name" in capsys.readouterr().err


def cli(*args, timeout=300):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pdns_jax.run", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_damaged_checkpoints_are_one_clean_line(tmp_path):
    """A truncated checkpoint file, and a checkpoint of another population size, each give one
    line naming what is wrong, on every try (orbax reads are never started on them)."""
    out = tmp_path / "run"
    run(tiny_config("budget.generations=2", "run.checkpoint_every=1"), out)
    config = tmp_path / "edited.toml"
    config.write_text((out / "config.toml").read_text())
    data = max((p for p in (out / "checkpoints" / "2").rglob("*") if p.is_file()),
               key=lambda p: p.stat().st_size)
    size = data.stat().st_size
    pristine = data.read_bytes()
    data.write_bytes(pristine[: size // 2])
    for _ in range(3):
        proc = cli("--config", str(config), "--out", str(out), "--resume")
        assert proc.returncode == 4
        assert proc.stderr.splitlines() == [proc.stderr.strip()], proc.stderr[-3000:]
        assert data.name in proc.stderr and f"{size // 2} bytes, {size} were written" in (
            proc.stderr)
    data.write_bytes(pristine)
    edited = (out / "config.toml").read_text().replace("pop_size = 8", "pop_size = 24")
    for path in (config, out / "config.toml"):  # as if the run folder's config were edited
        path.write_text(edited)
    for _ in range(3):
        proc = cli("--config", str(config), "--out", str(out), "--resume")
        assert proc.returncode == 4
        assert proc.stderr.splitlines() == [proc.stderr.strip()], proc.stderr[-3000:]
        assert "(8, 10, 4), this run needs (24, 10, 4)" in proc.stderr


def test_resume_refuses_a_changed_search_setting(tmp_path):
    """Editing the config file, or --set, on resume: a setting that defines the search is one
    error line with both values; nothing in the run folder changes."""
    out = tmp_path / "run"
    run(tiny_config(), out, stop_after=2)
    before = (out / "config.toml").read_text()
    edited = tmp_path / "edited.toml"
    edited.write_text(before.replace("seed = 0", "seed = 7"))
    proc = cli("--config", str(edited), "--out", str(out), "--resume")
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("error: --resume: run.seed is 0 in the run and 7 now; only "
                                   "budget.generations, run.log_every, run.checkpoint_every, "
                                   "run.progress, run.cpu_devices, fidelity.reevaluate_every, "
                                   "fidelity.max_designs may change on resume")
    proc = cli("--config", str(out / "config.toml"), "--out", str(out), "--resume",
               "--set=algorithm.p_add=0.9")
    assert proc.returncode == 2 and "algorithm.p_add is 0.1 in the run and 0.9 now" in (
        proc.stderr)
    assert (out / "config.toml").read_text() == before


def test_progress_shows_the_initial_population_and_the_final_plots(tmp_path, capsys):
    """The parts of a job outside the generations are shown too: a line when the initial
    population's evaluation (with the compile) starts and one when it ends, before the first
    generation's line; the same for the final front's plots; elapsed time from the start."""
    run(tiny_config("run.progress=true", "budget.generations=2"), tmp_path / "run")
    err = capsys.readouterr().err.splitlines()
    start = [line for line in err if line.startswith("initial population: evaluating 8")]
    assert len(start) == 2 and start[0].endswith("...") and "done in" in start[1]
    gens = [i for i, line in enumerate(err) if line.startswith("gen ")]
    plots = [i for i, line in enumerate(err) if line.startswith("final front of ")]
    assert err.index(start[1]) < gens[0] < gens[-1] < plots[0] < plots[1]
    assert "done in" in err[plots[1]] and "elapsed" in err[plots[1]]
    first_gen_elapsed = err[gens[0]].split("elapsed ")[1].split()[0]
    assert first_gen_elapsed >= start[1].split("elapsed ")[1]  # counted from the job's start


def test_resume_applies_records_and_prints_an_allowed_change(tmp_path, capsys):
    """A longer budget and a progress report on resume: applied, printed, stored in config.toml
    and in the results with the generation it took effect; progress lines (stderr is not a
    terminal here) report real throughput from the first one."""
    out = tmp_path / "run"
    run(tiny_config(), out, stop_after=5)
    args = ["--config", str(out / "config.toml"), "--out", str(out), "--resume",
            "--set=budget.generations=12", "--set=run.progress=true"]
    capsys.readouterr()
    assert main(args) == 0
    err = capsys.readouterr().err.splitlines()
    assert not any(line.startswith("initial population") for line in err)
    plots = [line for line in err if line.startswith("final front of ")]
    assert len(plots) == 2 and "done in" in plots[1] and "elapsed" in plots[1]
    assert "resume: budget.generations = 12 (was 10) from generation 5" in err
    assert "resume: run.progress = true (was false) from generation 5" in err
    lines = [line for line in err if line.startswith("gen ")]
    assert [int(line.split()[1].split("/")[0]) for line in lines] == list(range(6, 13))
    for line in lines:
        rate = float(line.split()[2])
        assert rate > 0 and "ETA" in line and "\r" not in line
    assert "generations = 12" in (out / "config.toml").read_text()
    res = load(out)
    assert "generations = 12" in res["attrs"]["config"]
    changes = config_changes(res["attrs"])
    assert {(c["generation"], c["key"], c["old"], c["new"]) for c in changes} == {
        (5, "budget.generations", 10, 12), (5, "run.progress", False, True)}
    assert [g["generation"] for g in res["generations"]] == list(range(13))
    assert res["front"] is not None
    assert "compile included" in lines[0] and "compile" not in lines[1]
    # a finished run takes a longer budget too
    assert main([*args[:5], "--set=budget.generations=14"]) == 0
    res = load(out)
    assert [g["generation"] for g in res["generations"]] == list(range(15))
    assert res["front"] is not None and len(config_changes(res["attrs"])) == 3


def test_hypervolume_reference_is_the_tasks_and_moves(straight):
    """The reference is the task's fixed point (recorded in the results); a run whose best
    compliance falls shows a growing hypervolume, by log10 of the factor it fell by."""
    from pdns_jax.search.metrics import HypervolumeReference
    from pdns_jax.tasks import make_task

    res = load(straight)
    reference = HypervolumeReference.from_attrs(res["attrs"])
    expected = make_task(tiny_config()).hv_reference
    for got, want in zip(vars(reference).values(), vars(expected).values(), strict=True):
        np.testing.assert_array_equal(got, want)
    gens = [g for g in res["generations"] if (g["constraints"] <= 0).any()]
    hv = np.array([reference(g["objectives"], g["constraints"]) for g in gens])
    best = np.array([g["objectives"][g["constraints"] <= 0].min() for g in gens])
    assert best[-1] < best[0] and hv[-1] > hv[0] > 0, (best, hv)
    np.testing.assert_allclose(hv[-1] - hv[0], np.log10(best[0] / best[-1]), rtol=1e-9)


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
    proc = cli("--config", str(ROOT / "configs/demo.toml"), "--out", str(blocker / "run"))
    assert proc.returncode == 3
    assert proc.stderr.strip() == (f"error: cannot create the run folder {blocker / 'run'}: "
                                   f"{blocker} is a file")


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
    # the killed run resumes (from checkpoint 0, the only one) to a shorter budget
    args = ["--config", str(out / "config.toml"), "--out", str(out), "--resume",
            "--set=budget.generations=2"]
    assert main(args) == 0
    res = load(out)
    assert [g["generation"] for g in res["generations"]] == [0, 1, 2] and res["front"] is not None


def test_resume_logs_a_checkpoint_generation_that_was_not_logged(tmp_path):
    """Logged every 2, checkpointed every 3; a kill after checkpoint 3 (simulated by removing
    checkpoint 4) resumes from 3 and logs it, then goes on."""
    import shutil

    out = tmp_path / "run"
    config = tiny_config("run.log_every=2", "run.checkpoint_every=3")
    run(config, out, stop_after=4)
    shutil.rmtree(out / "checkpoints" / "4")
    (out / "checkpoints" / "digests" / "4.json").unlink()
    run(config, out, resume=True, stop_after=6)
    assert [g["generation"] for g in load(out)["generations"]] == [0, 2, 3, 4, 6]


def test_a_start_killed_before_its_first_log_starts_again(tmp_path, capsys):
    """config.toml and an empty checkpoints folder, as a kill during the first evaluation
    leaves them: a fresh start goes ahead, a resume says there is nothing to resume."""
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "config.toml").write_text("[task]\n")
    base = ["--config", str(ROOT / "configs/demo.toml"), "--out", str(out)]
    base += [f"--set={s}" for s in TINY + ["budget.generations=1"]]
    assert main([*base, "--resume"]) == 3
    assert "holds no started run" in capsys.readouterr().err
    assert main(base) == 0
    assert [g["generation"] for g in load(out)["generations"]] == [0, 1]


def test_a_second_process_in_the_same_folder_is_refused(straight, capsys):
    from pdns_jax.run import _FolderLock

    args = ["--config", str(straight / "config.toml"), "--out", str(straight), "--resume"]
    with _FolderLock(straight):  # as a run in progress holds it
        assert main(args) == 3
    assert capsys.readouterr().err.strip() == f"error: another process is running in {straight}"


def test_disk_full_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    import errno

    from pdns_jax.runtime import results

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "results.h5"))

    monkeypatch.setattr(results.ResultsWriter, "append_generation", full)
    gc.collect()  # let earlier tests' background objects report now, not into this capture
    capsys.readouterr()
    base = ["--config", str(ROOT / "configs/demo.toml")] + [f"--set={s}" for s in TINY]
    assert main([*base, "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: No space left on device") and len(err.splitlines()) == 1
    fds = [os.readlink(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")
           if os.path.exists(f"/proc/self/fd/{fd}")]
    assert not any(path.endswith("run/results.h5") for path in fds), fds


class _Stream(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


def test_progress_is_a_bar_on_a_terminal_and_plain_lines_in_a_log():
    """A terminal gets one redrawn line; a log gets a line every total // 20 generations, each
    with throughput counted from the starting state (a resume: generation 40 here)."""
    from types import SimpleNamespace

    from pdns_jax.run import Progress
    from pdns_jax.search.metrics import HypervolumeReference

    reference = HypervolumeReference(np.array([1.0]), np.ones(1), np.zeros(1, bool))

    def state(g):
        return SimpleNamespace(generation=g, n_evals=10 * g, objectives=np.full((3, 1), 0.5),
                               constraints=np.zeros(3), fitness=np.array([np.inf, 1.0, 2.0]))

    for tty in (True, False):
        stream = _Stream(tty)
        progress = Progress(100, True, reference, state(40), stream=stream)
        for g in range(41, 101):
            progress.update(state(g))
        progress.close()
        text = stream.getvalue()
        if tty:
            assert text.count("\r") == 60 and text.endswith("\n") and text.count("\n") == 1
            assert "[########################] gen 100/100" in text
        else:
            lines = text.splitlines()
            assert [int(line.split()[1].split("/")[0]) for line in lines] == [41] + list(
                range(45, 101, 5))
            assert "(first generation, compile included)" in lines[0]
            assert not any("compile" in line for line in lines[1:])
            assert all(float(line.split()[2]) > 0 for line in lines)
            assert "front    1  HV 0.5  elapsed 0:00:00  ETA 0:00:00" in lines[-1]

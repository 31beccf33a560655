"""A run spread over several processes (``jax.distributed``, CPU devices meeting through gloo):
two local processes of one CPU device each give, bit for bit, what one process of two CPU
devices gives (the same mesh of two devices), for the MBB task (with a second fidelity) and for
a grasp run; a resume of a two-process run, by two processes or by one, continues it bit for
bit; failures end every process with the same code; ``on_primary`` relays values and
failures."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from pdns_jax.runtime import processes
from pdns_jax.runtime.results import load

ROOT = Path(__file__).parents[2]
TINY = ["task.nelx=16", "task.nely=6", "genotype.n_max=10", "genotype.n_init=6",
        "genotype.d_max=0.5", "algorithm.pop_size=8", "algorithm.n_offspring=8",
        "budget.generations=3", "run.checkpoint_every=1", "run.progress=false",
        # a second fidelity: re-evaluated at generation 2 and at the end (tests/runtime/
        # test_fidelity.py), so its rows and the end's choice pass between the processes
        "fidelity.final_nelx=32", "fidelity.final_nely=12", "fidelity.reevaluate_every=2",
        "fidelity.max_designs=3", "task.volume_objective=true"]
GRASP = """
[task]
name = "grasp"
nelx = 25
nely = 13
[grasp]
soft_radial = 4
[genotype]
n_max = 16
n_init = 10
th_max = 3.0
[algorithm]
pop_size = 4
n_offspring = 4
[budget]
generations = 1
[run]
progress = false
[[scenario]]
name = "f1"
close_steps = 2
pull_steps = 2
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def environment(**extra) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for name in ("XLA_FLAGS", "NPROC", *processes.SETTINGS):
        env.pop(name, None)
    return {**env, **extra}


def start(out, config, sets, n_processes, *, resume=False, devices=1):
    """``n_processes`` local processes of ``python -m pdns_jax.run`` (``devices`` CPU devices
    each) joined at a coordinator on 127.0.0.1; with ``n_processes == 1`` a plain run."""
    args = ["--config", str(config), "--out", str(out), *(["--resume"] if resume else [])]
    args += [f"--set={s}" for s in [*sets, f"run.cpu_devices={devices}"]]
    port = free_port()
    procs = []
    for index in range(n_processes):
        joined = {} if n_processes == 1 else {
            "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
            "JAX_NUM_PROCESSES": str(n_processes), "JAX_PROCESS_ID": str(index)}
        procs.append(subprocess.Popen([sys.executable, "-m", "pdns_jax.run", *args],
                                      env=environment(**joined), stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
    return procs


def finish(procs, timeout=900):
    """``[(exit code, stdout, stderr)]`` of every process, each bounded by ``timeout`` s."""
    done = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=timeout)
            done.append((proc.returncode, out, err))
    finally:
        for proc in procs:
            proc.kill()
    return done


def run_ok(*args, **kwargs):
    done = finish(start(*args, **kwargs))
    for code, _, err in done:
        assert code == 0, err[-3000:]
    return done


def assert_same_records(a, b):
    """Every array of two results files equal bit for bit (the wall-clock times aside)."""
    def walk(x, y, path):
        if isinstance(x, dict):
            assert set(x) == set(y), (path, set(x) ^ set(y))
            for key in x:
                if key not in ("time", "config", "config_changes"):
                    walk(x[key], y[key], f"{path}/{key}")
        elif isinstance(x, list):
            assert len(x) == len(y), path
            for i, (u, v) in enumerate(zip(x, y, strict=True)):
                walk(u, v, f"{path}[{i}]")
        elif isinstance(x, np.ndarray):
            assert x.shape == y.shape, path
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), path
        else:
            assert x == y, path

    walk(load(a), load(b), "")


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """The MBB run in one process of two CPU devices."""
    out = tmp_path_factory.mktemp("one") / "run"
    run_ok(out, ROOT / "configs/demo.toml", TINY, 1, devices=2)
    return out


def test_two_processes_give_the_one_process_run_bit_for_bit(one_process, tmp_path):
    out = tmp_path / "run"
    (code0, stdout0, _), (code1, stdout1, _) = run_ok(out, ROOT / "configs/demo.toml", TINY, 2)
    assert "devices: 2 x cpu in 2 processes" in stdout0 and f"done: {out}" in stdout0
    assert "run folder" not in stdout1 and "done" not in stdout1  # process 0 alone reports
    assert_same_records(one_process, out)
    res = load(out)
    assert len(res["generations"]) == 4 and res["front"] is not None
    assert sorted(set(res["fidelity"]["generation"].tolist())) == [2, 3]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "1", "2", "3", "digests"]
    assert (out / "plots" / "front.png").exists()


def test_a_resume_across_two_processes_is_bit_identical(one_process, tmp_path):
    """Two generations in two processes; the third by two processes, and from a copy of the
    same folder by one process of two devices: both equal the straight run."""
    out = tmp_path / "run"
    run_ok(out, ROOT / "configs/demo.toml", [*TINY, "budget.generations=2"], 2)
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    both = start(out, ROOT / "configs/demo.toml", TINY, 2, resume=True)
    alone = start(copy, ROOT / "configs/demo.toml", TINY, 1, resume=True, devices=2)
    for code, _, err in finish(both + alone):
        assert code == 0, err[-3000:]
    assert_same_records(one_process, out)
    assert_same_records(one_process, copy)
    assert "budget.generations" in load(out)["attrs"]["config_changes"]


def test_a_grasp_run_in_two_processes_equals_one_process(tmp_path):
    """A grasp generation (the LAPACK solve is a host callback on each process's device, the
    designs are dealt to the devices by cost): the same front, objectives, per-scenario
    histories and status as one process of two devices."""
    config = tmp_path / "grasp.toml"
    config.write_text(GRASP)
    one, two = tmp_path / "one", tmp_path / "two"
    run_ok(one, config, [], 1, devices=2)  # one after the other: each compiles for a minute
    run_ok(two, config, [], 2)
    assert_same_records(one, two)
    front = load(two)["front"]
    assert front["extras"]["histories"]["f1"]["t"].shape[0] == front["objectives"].shape[0]


def test_failures_end_every_process_alike(one_process, tmp_path):
    """A folder that holds another run: exit 3 and the same line on both processes. Ctrl-C on
    process 0 only: both stop after the same generation, saved, exit 130. A process killed
    mid-run: the other's next collective fails, and it ends with exit 5 and a line that says
    so, at once; a resume continues the run."""
    config = ROOT / "configs/demo.toml"
    refused = finish(start(one_process, config, TINY, 2))
    assert [code for code, _, _ in refused] == [3, 3]
    lines = [err.strip().splitlines()[-1] for _, _, err in refused]
    assert lines[0] == lines[1] and "holds another run" in lines[0], lines

    long_run = [*TINY, "budget.generations=100000", "run.checkpoint_every=1000"]
    for how in ("interrupt", "kill"):
        out = tmp_path / how
        procs = start(out, config, long_run, 2)
        try:
            deadline = time.time() + 300
            while time.time() < deadline and all(p.poll() is None for p in procs):
                time.sleep(0.5)
                try:
                    if len(load(out)["generations"]) >= 4:
                        break
                except (OSError, KeyError):
                    pass
            else:
                raise AssertionError([p.communicate(timeout=5)[1][-2000:] for p in procs])
            if how == "interrupt":
                procs[0].send_signal(signal.SIGINT)
                done = finish(procs, timeout=120)
                assert [code for code, _, _ in done] == [130, 130], done[0][2][-2000:]
                assert "interrupted: state of generation" in done[0][2]
                saved = int(done[0][2].split("state of generation ")[1].split()[0])
                assert load(out)["generations"][-1]["generation"] == saved
                assert (out / "checkpoints" / str(saved)).is_dir()
            else:
                procs[1].kill()
                procs[1].wait()
                t0 = time.time()
                code, _, err = finish(procs[:1], timeout=120)[0]
                assert code == 5 and "error: process 0 of 2: the run stopped" in err, err[-2000:]
                assert time.time() - t0 < 60  # at its next collective, not a timeout
        finally:
            for proc in procs:
                proc.kill()
    last = load(tmp_path / "kill")["generations"][-1]["generation"]
    run_ok(tmp_path / "kill", config, [*long_run, f"budget.generations={last + 2}"], 2,
           resume=True)
    assert load(tmp_path / "kill")["front"] is not None


@pytest.mark.parametrize("env, match", [
    ({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1234"}, "JAX_NUM_PROCESSES, JAX_PROCESS_ID not set"),
    ({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1234", "JAX_NUM_PROCESSES": "two",
      "JAX_PROCESS_ID": "0"}, "must be integers"),
    ({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1234", "JAX_NUM_PROCESSES": "2",
      "JAX_PROCESS_ID": "2"}, "must be in \\[0, JAX_NUM_PROCESSES\\), got 2 of 2"),
    ({"JAX_COORDINATOR_ADDRESS": "localhost", "JAX_NUM_PROCESSES": "2",
      "JAX_PROCESS_ID": "0"}, "must be host:port"),
])
def test_bad_process_settings_are_one_clear_error(env, match):
    with pytest.raises(processes.ProcessError, match=match):
        processes.join(env)


def test_one_process_needs_no_joining():
    assert processes.join({}) == 1
    slurm = {"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "node1", "SLURM_PROCID": "0",
             "SLURM_LOCALID": "0"}
    assert processes.join({**slurm, "SLURM_STEP_NUM_TASKS": "1", "SLURM_NTASKS": "4"}) == 1
    assert processes.join({**slurm, "SLURM_NTASKS": "4"}) == 1  # a batch step, not srun
    with pytest.raises(processes.ProcessError, match="task count must be an integer"):
        processes.join({**slurm, "SLURM_STEP_NUM_TASKS": "four"})
    assert processes.join({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1234",
                           "JAX_NUM_PROCESSES": "1", "JAX_PROCESS_ID": "0"}) == 1
    assert processes.on_primary(lambda: 7) == 7 and processes.any_process(True)


def test_a_bad_process_setting_is_exit_5_on_the_command_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "pdns_jax.run", "--config", str(ROOT / "configs/demo.toml"),
         "--out", str(tmp_path / "run")],
        env=environment(JAX_NUM_PROCESSES="2"), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 5
    assert proc.stderr.strip().splitlines()[-1] == (
        "error: a multi-process run needs all of JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, "
        "JAX_PROCESS_ID; JAX_COORDINATOR_ADDRESS, JAX_PROCESS_ID not set")


RELAY = textwrap.dedent("""
    import sys
    from pdns_jax.runtime import processes
    processes.join()
    import jax
    primary = processes.is_primary()
    values = [processes.on_primary(lambda v=v: v) for v in (None, True, False, 7, -2**40)]
    assert values == [None, True, False, 7, -2**40], values
    assert [type(v) for v in values[1:]] == [bool, bool, int, int]
    assert processes.any_process(not primary) and not processes.any_process(False)
    line = "error: é" + "x" * 3000  # longer than the relay holds, not ASCII

    def fail():
        raise OSError(line)

    try:
        processes.on_primary(fail, lambda err: (7, str(err)))
    except processes.RelayedFailure as err:
        assert not primary and err.code == 7 and processes.is_agreed(err)
        assert len(err.line.encode()) == 2048 and line.startswith(err.line), err.line[:20]
    except OSError as err:
        assert primary and processes.is_agreed(err)
    try:
        processes.on_primary(lambda: 1.5)  # not relayable: a failure on every process
    except processes.RelayedFailure as err:
        assert not primary and err.code == 1 and "TypeError" in err.line, err.line
    except TypeError:
        assert primary
    print("relayed", jax.process_index(), flush=True)
""")


def test_on_primary_relays_values_and_failures_between_two_processes():
    port = free_port()
    procs = [subprocess.Popen([sys.executable, "-c", RELAY], env=environment(
        JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES="2",
        JAX_PROCESS_ID=str(i)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)]
    for i, (code, out, err) in enumerate(finish(procs, timeout=180)):
        assert code == 0 and f"relayed {i}" in out, err[-3000:]

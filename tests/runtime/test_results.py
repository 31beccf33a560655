"""The results file: append-only generations that survive a kill, resume rewrites, the front."""

import os

import h5py
import numpy as np
import pytest

from pdns_jax.runtime.results import ResultsWriter, config_changes, load

N, N_MAX, M, D = 6, 5, 2, 3


def record(generation):
    rng = np.random.default_rng(generation)
    return {"nodes": rng.random((N, N_MAX, 4)), "alive": rng.random((N, N_MAX)) > 0.5,
            "objectives": rng.random((N, M)), "descriptors": rng.random((N, D)),
            "constraints": rng.random(N) - 0.5, "status": rng.integers(0, 3, N, np.int32),
            "overflow": np.zeros(N, np.int32), "fitness": rng.random(N)}


ATTRS = {"config": "[task]", "version": "0", "task": "t", "n_objectives": M,
         "hv_reference": np.zeros(M), "config_changes": "[]"}


def write_run(path, generations):
    writer = ResultsWriter(path, attrs=ATTRS, template=record(0))
    for g in generations:
        writer.append_generation(g, 10 * g, record(g))
    return writer


def assert_generations(res, generations):
    assert [g["generation"] for g in res["generations"]] == list(generations)
    times = [g["time"] for g in res["generations"]]
    assert times == sorted(times) and all(t > 1.7e9 for t in times)  # Unix times, in order
    for g in res["generations"]:
        expected = record(g["generation"])
        assert g["n_evals"] == 10 * g["generation"]
        for key, value in expected.items():
            np.testing.assert_array_equal(g[key], value)
            assert g[key].dtype == value.dtype


def test_appended_generations_read_back_while_and_after_writing(tmp_path):
    path = tmp_path / "results.h5"
    writer = write_run(path, range(4))
    assert_generations(load(path), range(4))  # the live file, as another reader sees it
    writer.append_generation(4, 40, record(4))
    writer.close()
    res = load(tmp_path)
    assert_generations(res, range(5))
    assert res["front"] is None and res["attrs"]["task"] == "t"
    with h5py.File(path) as f:  # a closed file opens without SWMR too
        assert f["generations/nodes"].shape == (5, N, N_MAX, 4)


def test_a_row_not_committed_is_not_read(tmp_path):
    """A writer killed between extending the data and committing the row (extending
    generation/n_evals last) leaves a file whose extra row is ignored."""
    path = tmp_path / "results.h5"
    write_run(path, range(3)).close()
    with h5py.File(path, "a", libver="latest") as f:
        for name in ("nodes", "objectives"):
            f["generations"][name].resize(4, axis=0)
    assert_generations(load(path), range(3))


def test_resume_keeps_the_generations_up_to_the_checkpoint_and_records_changes(tmp_path):
    path = tmp_path / "results.h5"
    write_run(path, range(6)).close()
    changes = '[{"generation": 3, "key": "budget.generations", "old": 5, "new": 9}]'
    writer = ResultsWriter(path, attrs={"config_changes": changes}, template=record(0),
                           keep_through=3)
    writer.append_generation(4, 40, record(4))
    writer.close()
    res = load(path)
    assert_generations(res, range(5))
    assert res["attrs"]["task"] == "t"  # the other attributes are kept
    assert config_changes(res["attrs"]) == [
        {"generation": 3, "key": "budget.generations", "old": 5, "new": 9}]


def test_write_cost_does_not_grow_with_the_file(tmp_path):
    """Appending writes in place (the same file, not a rewritten copy renamed over it) and the
    file grows by about one record's size."""
    path = tmp_path / "results.h5"
    writer = write_run(path, range(20))
    before = path.stat()
    writer.append_generation(20, 200, record(20))
    after = path.stat()
    assert after.st_ino == before.st_ino
    grown = after.st_size - before.st_size
    writer.close()
    one_record = sum(np.asarray(v).nbytes for v in record(0).values())
    assert 0 < grown < 4 * one_record + 8192, (grown, one_record)


def test_front_with_nested_extras(tmp_path):
    from fem_jax.mesh import StructuredMesh

    path = tmp_path / "results.h5"
    writer = write_run(path, range(2))
    front = {k: v[:2] for k, v in record(1).items()}
    extras = {"status": np.zeros((2, 3), np.int32),
              "histories": {"f1": {"pull_force": np.ones((2, 4))}}}
    mesh = StructuredMesh(4, 2)
    writer.write_front(front, np.ones((2, 2, 4)), mesh, extras=extras, objective_names=["a", "b"])
    res = load(path)
    assert_generations(res, range(2))
    np.testing.assert_array_equal(res["front"]["extras"]["histories"]["f1"]["pull_force"],
                                  np.ones((2, 4)))
    assert list(res["front"]["mesh"]["objective_names"]) == ["a", "b"]


def test_unreadable_file_is_an_error(tmp_path):
    path = tmp_path / "results.h5"
    path.write_bytes(b"not hdf5")
    with pytest.raises(OSError, match="cannot read results file"):
        load(path)


def test_a_truncated_file_is_an_error_at_once(tmp_path):
    """Read in another process with a time limit: SWMR reads of a damaged file retry for
    minutes, so load must not start with one."""
    import subprocess
    import sys

    path = tmp_path / "results.h5"
    write_run(path, range(30)).close()
    os.truncate(path, path.stat().st_size // 2)
    code = ("import sys; from pdns_jax.runtime.results import load\n"
            "try:\n    load(sys.argv[1])\nexcept OSError as err:\n    print(err); sys.exit(3)")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 3 and "cannot read results file" in proc.stdout, proc.stderr
    assert "truncated" in proc.stdout

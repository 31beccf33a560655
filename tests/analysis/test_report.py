"""The HTML report of a run: its content, and the page as a real browser loads it."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pdns_jax.analysis.report import main, write_report

ROOT = Path(__file__).parents[2]


def test_report_of_a_grasp_front(grasp_run):
    out, task, *_ = grasp_run
    path = write_report(out, frames=False)
    page = path.read_text()
    assert path == out / "report" / "index.html"
    images = re.findall(r'<img src="([^"]+)"', page)
    assert all((path.parent / src).is_file() for src in images) and len(images) == 4
    assert "img/histories_0.png" in images and "img/progress.png" in images
    for i in (0, 1):  # the clone of design 1 (design 2) appears once
        assert f'id="design-{i}"' in page and f'href="#design-{i}"' in page
    assert 'id="design-2"' not in page
    assert "design 0 (elite: best f1, f2, f3, f4)" in page
    assert "python -m pdns_jax.export" in page and "<svg" in page
    assert "[[scenario]]" in page  # the configuration


def test_report_of_an_unfinished_run_and_bad_folders(tmp_path, capsys):
    from pdns_jax.run import run
    from pdns_jax.runtime import config as config_lib

    tiny = ["task.nelx=16", "task.nely=6", "genotype.n_max=10", "genotype.n_init=6",
            "genotype.d_max=0.5", "algorithm.pop_size=8", "algorithm.n_offspring=8",
            "budget.generations=6", "run.progress=false"]
    out = tmp_path / "run"
    run(config_lib.load(ROOT / "configs" / "demo.toml", tiny), out, stop_after=3)
    page = write_report(out).read_text()
    assert "front of the last logged generation" in page
    assert "(export needs the final front)" in page
    assert main([str(tmp_path / "none")]) == 1
    assert "no results file" in capsys.readouterr().err


def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(_chromium() is None, reason="no Chromium on this machine (Debian package "
                    "'chromium'; .ci/run installs it where apt can)")
def test_report_loads_in_headless_chromium(grasp_run, tmp_path):
    """No console message, no image missing once loaded (the page's own check), and a
    screenshot."""
    out, *_ = grasp_run
    path = write_report(out, frames=False)
    browser = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               "--virtual-time-budget=10000"]
    proc = subprocess.run([*browser, "--enable-logging=stderr", "--v=0", "--dump-dom",
                           path.as_uri()], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    assert console == []
    assert 'data-missing-images="0"' in proc.stdout
    shot = tmp_path / "report.png"
    proc = subprocess.run([*browser, "--window-size=1300,1800", f"--screenshot={shot}",
                           path.as_uri()], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and shot.stat().st_size > 50_000, proc.stderr[-2000:]

"""Every benchmark and figure script of the crowd framework runs at tiny sizes (so that the
scripts cannot rot); their numbers are in the README, not asserted here."""
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run(script, *args, timeout=240):
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout


def test_crowd_pipeline_benchmark_runs():
    out = run("crowd_pipeline.py", "--res", "16", "--agents", "12", "--frames", "2",
              "--vpls", "100", "--scale-agents", "12", "--scale-res", "16",
              "--geometry-agents", "12")
    for title in ("## flicker", "## threshold map", "## accuracy", "## moving the agents",
                  "## scale"):
        assert title in out
    assert "nan" not in out.lower()


def test_crowd_figure_runs(tmp_path):
    out = run("crowd_figure.py", "--res", "24", "--agents", "12", "--frame", "1",
              "--out", str(tmp_path))
    assert (tmp_path / "crowd_frame.png").stat().st_size > 0
    assert "VPLs" in out

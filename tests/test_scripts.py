"""Every script in benchmarks/ runs at tiny sizes (so that the scripts cannot rot); their
numbers are in the README, not asserted here. The scene generators in scenes/ reproduce the
shipped files (make_many_lamps.py in test_many_lamps.py).

All the scripts run in one subprocess (the batch), one after the other, each as
``python SCRIPT ARGS`` would run it (``runpy`` with ``__name__ == "__main__"``, its argv, its
folder first on sys.path, its stdout captured, the modules it imported and what they cached
dropped after it); the tests then read each script's output. One subprocess instead of one per
script saves 3–5 s of imports and Dr.Jit start-up per script; a fresh process, not the test
process, because the test process slows down as the suite goes on (measured in a full run:
crowd_pipeline.py 93 s in the test process, 10 s in a fresh one, the other scripts 2–10×).
What the scripts print is the same; only their process-wide readings (batch_size.py's peak
RSS) describe the batch process, and they are not asserted. The batch starts when the
session's tests are collected (conftest.py), so it runs on the second core while the other
test files run (its ~35 s were the suite's largest wait); the ``batch`` fixture waits for it.
"""
import contextlib
import gc
import io
import json
import pathlib
import runpy
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY_CROWD = ("--res", "16", "--agents", "12", "--vpls", "100", "--scale-agents", "12",
              "--scale-res", "16", "--geometry-agents", "12")
#: name: (folder, script, command line); "{out}" is the job's own empty folder
JOBS = {
    # Flicker compares consecutive frames (two needed); the other sections run one frame (the
    # map section renders its 16-spp reference per frame and config: 60% of the time).
    "crowd_flicker": ("benchmarks", "crowd_pipeline.py",
                      ("--sections", "flicker", "--frames", "2", *TINY_CROWD)),
    "crowd_sections": ("benchmarks", "crowd_pipeline.py",
                       ("--sections", "map,accuracy,geometry,scale", "--frames", "1",
                        *TINY_CROWD)),
    "crowd_error_flicker": ("benchmarks", "crowd_pipeline.py",
                            ("--sections", "error_flicker", "--scenes", "box", "--ef-rows", "0,3",
                             "--frames", "2", "--path-spp", "4", *TINY_CROWD)),
    "crowd_figure": ("benchmarks", "crowd_figure.py",
                     ("--res", "24", "--agents", "12", "--frame", "1", "--out", "{out}")),
    "scaling": ("benchmarks", "scaling.py",
                ("--counts", "1k,2k", "--linear-max", "1k", "--res", "8", "--repeats", "1",
                 "--out", "{out}")),
    "refine_split": ("benchmarks", "refine_split.py",
                     ("--lights", "1k", "--res", "16", "--repeats", "1", "--out", "{out}")),
    "reconstruction": ("benchmarks", "reconstruction.py",
                       ("--scenes", "AL,GI", "--res", "12", "--repeats", "1", "--spacings",
                        "2,4", "--out", "{out}")),
    "time_to_error": ("benchmarks", "time_to_error.py",
                      ("--scale", "1", "--res", "8", "--ref-spp", "64", "--seeds", "1",
                       "--path-spp", "4,16", "--lc", "1:4/criterion=max", "--area-samples",
                       "1024", "--split", "--ref-check", "16", "--out", "{out}")),
    "tree_build": ("benchmarks", "tree_build.py",
                   ("--sizes", "1000", "--repeats", "1", "--greedy-sizes", "100", "--windows",
                    "4", "--window-lights", "200")),
    "extreme": ("benchmarks", "extreme.py",
                ("--res", "8", "--repeats", "1", "--lights", "1000", "--area-lights", "1000",
                 "--many-lights", "4000")),
    "batch_size": ("benchmarks", "batch_size.py",
                   ("--res", "16", "--spp", "1", "--sizes", "6,8", "--repeats", "1")),
    "readme_figures": ("benchmarks", "readme_figures.py",
                       ("--res", "16", "--spp", "1", "--out", "{out}")),
    "stochastic_cost": ("benchmarks", "stochastic_cost.py",
                        ("--res", "8", "--spp", "1", "--path-spp", "4", "--ref-spp", "16",
                         "--repeats", "1", "--cut-size", "4")),
    "gi_accuracy": ("benchmarks", "gi_accuracy.py",
                    ("--res", "8", "--vpls", "100", "--thresholds", "0.02,map",
                     "--representatives", "random", "--atten", "none", "--direct", "cornell_box",
                     "--direct-res", "8", "--cluster-points", "4")),
    "mlaa": ("benchmarks", "mlaa.py",
             ("--res", "24", "--ref-spp", "4", "--time-sizes", "32", "--repeats", "1")),
    "support_matrix": ("benchmarks", "support_matrix.py",
                       ("--only", "diffuse,homogeneous", "--res", "8",
                        "--ref-spp", "16", "--out", "{out}/matrix.md")),
    "power_sampling_error": ("benchmarks", "power_sampling_error.py", ("64",)),
    "tile_lanes": ("benchmarks", "tile_lanes.py",
                   ("--scenes", "cornell_box", "--res", "16", "--spp", "1", "--repeats", "1")),
    "make_assets": ("scenes", "make_assets.py", ("--out", "{out}")),
    "make_glossy_plates": ("scenes", "make_glossy_plates.py", ("--out", "{out}/plates.xml")),
}
_DRIVER = """
import json, sys, traceback
sys.path.insert(0, sys.argv[1])
import test_scripts
jobs = json.load(open(sys.argv[2]))
for name, (folder, script, args) in jobs.items():
    print("running", name, file=sys.stderr, flush=True)
    try:
        result = {"ok": True, "out": test_scripts.run(script, *args, folder=folder)}
    except BaseException:
        result = {"ok": False, "out": traceback.format_exc()}
    with open(sys.argv[3] + "/" + name + ".json", "w") as f:
        json.dump(result, f)
"""


class Batch:
    """Every job of JOBS in one subprocess, started at once, its outputs in ``base``."""

    def __init__(self, base: pathlib.Path):
        self.base = base
        self.folders = {name: base / name for name in JOBS}
        jobs = {}
        for name, (folder, script, args) in JOBS.items():
            self.folders[name].mkdir()
            jobs[name] = (folder, script, [a.replace("{out}", str(self.folders[name]))
                                           for a in args])
        (base / "jobs.json").write_text(json.dumps(jobs))
        # stderr to a file: a pipe nobody reads until the tests need the batch would fill up
        # and stall it
        with open(base / "stderr.txt", "w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _DRIVER, str(ROOT / "tests"), str(base / "jobs.json"),
                 str(base)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)

    def wait(self) -> str:
        """Waits for the batch (killed after 15 minutes); its stderr."""
        try:
            self.proc.wait(timeout=900)
        except subprocess.TimeoutExpired:
            self.stop()
        return (self.base / "stderr.txt").read_text()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def batch(request, tmp_path_factory):
    """``batch(name)`` → (what the script printed, its folder), from the batch conftest.py
    started (or one started here when this file runs alone). A script that failed fails its
    test with its traceback."""
    job = getattr(request.config, "script_batch", None) or \
        Batch(tmp_path_factory.mktemp("scripts"))
    stderr = job.wait()
    base, folders, proc = job.base, job.folders, job.proc

    def get(name):
        result = base / f"{name}.json"
        if not result.exists():
            pytest.fail(f"the batch stopped before {name} finished (exit {proc.returncode}): "
                        f"{stderr[-3000:]}")
        r = json.loads(result.read_text())
        if not r["ok"]:
            pytest.fail(f"{JOBS[name][1]} failed:\n{r['out']}")
        return r["out"], folders[name]
    return get


def run(script, *args, folder="benchmarks"):
    """Runs ``folder/script`` with ``args`` as its command line in this process; returns what
    it printed. A non-zero exit (``SystemExit``) or an exception fails the test."""
    path = ROOT / folder / script
    saved_argv, saved_path, saved_modules = sys.argv[:], sys.path[:], set(sys.modules)
    sys.argv = [str(path), *map(str, args)]
    sys.path.insert(0, str(path.parent))
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            try:
                runpy.run_path(str(path), run_name="__main__")
            except SystemExit as e:
                assert e.code in (None, 0), f"{script} exited with {e.code}: " \
                                            f"{out.getvalue()[-3000:]}"
    finally:
        sys.argv[:], sys.path[:] = saved_argv, saved_path
        # Sibling modules the script imported (refine_split.py imports scaling.py) go too,
        # with whatever they cached: while scaling.py's scene cache lived, extreme.py run
        # after it took 12.5 s instead of 1.4 s (measured; freed, it is back to 1.4 s).
        for name in set(sys.modules) - saved_modules:
            if str(getattr(sys.modules[name], "__file__", "") or "").startswith(str(path.parent)):
                del sys.modules[name]
        gc.collect()
    return out.getvalue()


def test_crowd_pipeline_benchmark_runs(batch):
    out = batch("crowd_flicker")[0] + batch("crowd_sections")[0]
    for title in ("## flicker", "## threshold map", "## accuracy", "## moving the agents",
                  "## scale"):
        assert title in out
    assert "nan" not in out.lower()


def test_crowd_error_flicker_benchmark_runs(batch):
    out = batch("crowd_error_flicker")[0]
    assert "## error flicker against per-frame path references" in out
    assert "references' own part" in out
    assert "nan" not in out.lower()


def test_crowd_figure_runs(batch):
    out, folder = batch("crowd_figure")
    assert (folder / "crowd_frame.png").stat().st_size > 0
    assert "VPLs" in out


def test_scaling_benchmark_runs(batch):
    out, folder = batch("scaling")
    assert "LC rays/px" in out and "rays lin/LC" in out
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("config "))
    table = lines[start + 2:lines.index("", start)]  # below the header and its dashes
    assert [row.split()[0] for row in table] == ["AL", "AL", "ALT", "ALT", "EM", "EM", "GI", "GI"]
    assert "skipped" in out  # the 2k rows, above --linear-max
    assert (folder / "scaling.csv").stat().st_size > 0
    assert "nan" not in out.lower()


def test_refine_split_benchmark_runs(batch):
    out, folder = batch("refine_split")
    for config in ("AL (many_lights.xml)", "ALT (textured_light.xml)", "EM (envmap.xml)"):
        assert config in out
    assert "lightcuts render, every ray traced 2x" in out and "'tracing dominates'" in out
    assert (folder / "refine_split.json").stat().st_size > 0
    assert "nan" not in out.lower()


def test_reconstruction_benchmark_runs(batch):
    out, folder = batch("reconstruction")
    assert "reconstruction spacing=4" in out and "within 2t" in out
    assert [line.split()[0] for line in out.splitlines()[-8:-1] if line[:2] in ("AL", "GI")] \
        == ["AL"] * 3 + ["GI"] * 3
    assert (folder / "reconstruction.csv").stat().st_size > 0
    assert "nan" not in out.lower()


def test_time_to_error_benchmark_runs(batch):
    out, folder = batch("time_to_error")
    assert "lightcuts spp=1 emission_spp=4 criterion=max" in out and "path s / s" in out
    assert "seen emission" in out and "the reference's own noise" in out
    for ext in ("txt", "csv", "json", "png"):
        assert (folder / f"time_to_error.{ext}").stat().st_size > 0
    assert "nan" not in out.lower()


def test_tree_build_benchmark_runs(batch):
    out, _ = batch("tree_build")
    for header in ("us/light/log2n", "greedy s", "mean cut"):
        assert header in out
    assert "nan" not in out.lower()


def test_extreme_benchmark_runs(batch):
    out, _ = batch("extreme")
    lines = out.splitlines()
    assert "err vs linear" in lines[0]
    assert len(lines) == 13  # the header and the twelve cases
    assert all(line.split()[-2] == "True" for line in lines[1:])  # the 'finite' column
    assert "nan" not in out.lower()


def test_batch_size_benchmark_runs(batch):
    out, _ = batch("batch_size")
    assert "Msamples/s" in out and "peak RSS MB" in out
    assert "nan" not in out.lower()


def test_readme_figures_runs(batch):
    out, folder = batch("readme_figures")
    assert (folder / "cornell_box_lightcuts.png").stat().st_size > 0
    assert "mean cut" in out
    assert "nan" not in out.lower()


def test_stochastic_cost_benchmark_runs(batch):
    out, _ = batch("stochastic_cost")
    lines = out.splitlines()
    assert "us/sample" in lines[0] and "relMSE" in lines[0]
    rows = [line.split()[:2] for line in lines[1:]]
    assert rows == [["matpreview", "slc"], ["matpreview", "path"], ["matpreview", "slc"],
                    ["cornell_box", "slc"], ["cornell_box", "path"]]
    assert "light_set" in lines[3]
    assert "nan" not in out.lower()


def test_gi_accuracy_benchmark_runs(batch):
    out, _ = batch("gi_accuracy")
    for label in ("max", "rms", "map", "Direct light", "Clusters"):
        assert label in out
    assert "nan" not in out.lower()


def test_mlaa_benchmark_runs(batch):
    out, _ = batch("mlaa")
    assert "cornell_box" in out and "32x32:" in out
    assert "nan" not in out.lower()


def test_support_matrix_runs(batch):
    """Every integrator renders the diffuse case; the light-set integrators refuse the medium
    with its one line (Mitsuba's volpath is the reference). A rendered row and a refused one
    are the script's two paths; the other plugins are each checked against a reference by
    every integrator elsewhere (instances: test_instances.py; the mask: test_material_scenes,
    the BSDF grids of test_stochastic_lightcuts and test_light_tree_path) — two more rows
    here cost 4.5 s CPU of the batch (measured 6.1–7.3 s vs 1.7 s)."""
    out, folder = batch("support_matrix")
    table = (folder / "matrix.md").read_text()
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in table.splitlines()
            if line.startswith("| `")}
    assert set(rows) == {"`diffuse`", "`homogeneous`"}
    assert rows["`diffuse`"][0].strip().startswith("mean ")
    assert all("relMSE" in cell for cell in rows["`diffuse`"][1:]), rows["`diffuse`"]
    assert all("participating medium" in cell for cell in rows["`homogeneous`"][1:])
    assert "nan" not in out.lower()


def test_power_sampling_error_runs(batch):
    out, _ = batch("power_sampling_error")
    line = out.strip().splitlines()[-1]
    assert line.startswith("64 ")
    errors = json.loads(line[3:])
    assert set(errors) == {"small", "smallest", "large", "point_rms", "point_max"}


def test_tile_lanes_benchmark_runs(batch):
    out, _ = batch("tile_lanes")
    row = next(line for line in out.splitlines() if line.startswith("| cornell_box | 1 |"))
    efficiencies = [float(v) for v in row.split("|")[-2].split("→")]
    assert all(0 < e <= 1 for e in efficiencies), row
    assert "nan" not in out.lower()


def test_scene_asset_generator_reproduces_the_shipped_assets(batch):
    """scenes/make_assets.py writes every texture and mesh the scenes use, bit for bit."""
    _, folder = batch("make_assets")
    written = sorted(f.relative_to(folder) for f in folder.rglob("*") if f.is_file())
    assert written, "nothing written"
    for rel in written:
        assert (folder / rel).read_bytes() == (ROOT / "scenes" / rel).read_bytes(), \
            f"{rel} differs: rerun python scenes/make_assets.py"


def test_glossy_plates_generator_writes_the_shipped_scene(batch):
    _, folder = batch("make_glossy_plates")
    shipped = (ROOT / "scenes" / "glossy_plates.xml").read_text()
    assert (folder / "plates.xml").read_text() == shipped, \
        "rerun python scenes/make_glossy_plates.py"

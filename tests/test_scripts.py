"""Every script in benchmarks/ runs at tiny sizes (so that the scripts cannot rot); their
numbers are in the README, not asserted here. gi_accuracy.py and mlaa.py have their smoke
tests beside their other tests (test_gi_accuracy.py, test_mlaa.py); the scene generators in
scenes/ reproduce the shipped files (make_many_lamps.py in test_many_lamps.py).

The scripts run in this process, as ``python SCRIPT ARGS`` would run them (``runpy`` with
``__name__ == "__main__"``, their argv, their folder first on sys.path, their stdout
captured), not as subprocesses: a subprocess paid 3–5 s of imports and Dr.Jit start-up per
script before measuring anything. What the scripts print is the same; only their process-wide
readings (batch_size.py's peak RSS) then describe the test process, and they are not asserted.
"""
import contextlib
import gc
import io
import pathlib
import runpy
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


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


def test_crowd_pipeline_benchmark_runs():
    """Flicker compares consecutive frames (two needed); the other sections run one frame
    (the map section renders its 16-spp reference per frame and config: 60% of the time)."""
    tiny = ("--res", "16", "--agents", "12", "--vpls", "100", "--scale-agents", "12",
            "--scale-res", "16", "--geometry-agents", "12")
    out = run("crowd_pipeline.py", "--sections", "flicker", "--frames", "2", *tiny) \
        + run("crowd_pipeline.py", "--sections", "map,accuracy,geometry,scale", "--frames", "1",
              *tiny)
    for title in ("## flicker", "## threshold map", "## accuracy", "## moving the agents",
                  "## scale"):
        assert title in out
    assert "nan" not in out.lower()


def test_crowd_figure_runs(tmp_path):
    out = run("crowd_figure.py", "--res", "24", "--agents", "12", "--frame", "1",
              "--out", tmp_path)
    assert (tmp_path / "crowd_frame.png").stat().st_size > 0
    assert "VPLs" in out


def test_scaling_benchmark_runs(tmp_path):
    out = run("scaling.py", "--counts", "1k,2k", "--linear-max", "1k", "--res", "16",
              "--repeats", "1", "--out", tmp_path)
    assert "LC rays/px" in out and "rays lin/LC" in out
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("config "))
    table = lines[start + 2:lines.index("", start)]  # below the header and its dashes
    assert [row.split()[0] for row in table] == ["AL", "AL", "ALT", "ALT", "EM", "EM", "GI", "GI"]
    assert "skipped" in out  # the 2k rows, above --linear-max
    assert (tmp_path / "scaling.csv").stat().st_size > 0
    assert "nan" not in out.lower()


def test_refine_split_benchmark_runs(tmp_path):
    out = run("refine_split.py", "--lights", "1k", "--res", "16", "--repeats", "1",
              "--out", tmp_path)
    for config in ("AL (many_lights.xml)", "ALT (textured_light.xml)", "EM (envmap.xml)"):
        assert config in out
    assert "lightcuts render, every ray traced 2x" in out and "'tracing dominates'" in out
    assert (tmp_path / "refine_split.json").stat().st_size > 0
    assert "nan" not in out.lower()


def test_reconstruction_benchmark_runs(tmp_path):
    out = run("reconstruction.py", "--scenes", "AL,GI", "--res", "12", "--repeats", "1",
              "--spacings", "2,4", "--out", tmp_path)
    assert "reconstruction spacing=4" in out and "within 2t" in out
    assert [line.split()[0] for line in out.splitlines()[-8:-1] if line[:2] in ("AL", "GI")] \
        == ["AL"] * 3 + ["GI"] * 3
    assert (tmp_path / "reconstruction.csv").stat().st_size > 0
    assert "nan" not in out.lower()


def test_time_to_error_benchmark_runs(tmp_path):
    out = run("time_to_error.py", "--scale", "1", "--res", "8", "--ref-spp", "64", "--seeds",
              "1", "--path-spp", "4,16", "--lc", "1:4", "--area-samples", "1024",
              "--out", tmp_path)
    assert "lightcuts spp=1 emission_spp=4" in out and "path s / s" in out
    for ext in ("txt", "csv", "json", "png"):
        assert (tmp_path / f"time_to_error.{ext}").stat().st_size > 0
    assert "nan" not in out.lower()


def test_tree_build_benchmark_runs():
    out = run("tree_build.py", "--sizes", "1000", "--repeats", "1", "--greedy-sizes", "300",
              "--windows", "1", "8", "--window-lights", "1000")
    for header in ("us/light/log2n", "greedy s", "mean cut"):
        assert header in out
    assert "nan" not in out.lower()


def test_extreme_benchmark_runs():
    out = run("extreme.py", "--res", "16", "--repeats", "1", "--lights", "1000",
              "--area-lights", "1000", "--many-lights", "4000")
    lines = out.splitlines()
    assert "err vs linear" in lines[0]
    assert len(lines) == 13  # the header and the twelve cases
    assert all(line.split()[-2] == "True" for line in lines[1:])  # the 'finite' column
    assert "nan" not in out.lower()


def test_batch_size_benchmark_runs():
    out = run("batch_size.py", "--res", "16", "--spp", "1", "--sizes", "6,8", "--repeats", "1")
    assert "Msamples/s" in out and "peak RSS MB" in out
    assert "nan" not in out.lower()


def test_readme_figures_runs(tmp_path):
    out = run("readme_figures.py", "--res", "16", "--spp", "1", "--out", tmp_path)
    assert (tmp_path / "cornell_box_lightcuts.png").stat().st_size > 0
    assert "mean cut" in out
    assert "nan" not in out.lower()


def test_scene_asset_generator_reproduces_the_shipped_assets(tmp_path):
    """scenes/make_assets.py writes every texture and mesh the scenes use, bit for bit."""
    run("make_assets.py", "--out", tmp_path, folder="scenes")
    written = sorted(f.relative_to(tmp_path) for f in tmp_path.rglob("*") if f.is_file())
    assert written, "nothing written"
    for rel in written:
        assert (tmp_path / rel).read_bytes() == (ROOT / "scenes" / rel).read_bytes(), \
            f"{rel} differs: rerun python scenes/make_assets.py"


def test_glossy_plates_generator_writes_the_shipped_scene(tmp_path):
    out = tmp_path / "plates.xml"
    run("make_glossy_plates.py", "--out", out, folder="scenes")
    assert out.read_text() == (ROOT / "scenes" / "glossy_plates.xml").read_text(), \
        "rerun python scenes/make_glossy_plates.py"

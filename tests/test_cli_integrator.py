"""`lightcuts render/compare SCENE.xml --integrator NAME -P key=value --sensor K` on an
unmodified downloaded-style scene: its own `<integrator type="path">` replaced, its sensors,
films and samplers kept; bad input is one clear line and exit status 2."""
import json
import pathlib
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

import lightcuts.tools.cli as cli
import lightcuts.tools.compare as compare
from scenes import assert_nontrivial

REPO = pathlib.Path(__file__).resolve().parents[1]

# As a scene downloaded from Mitsuba's gallery or written by an exporter reads: a path
# tracer with its own parameter, two sensors with different films.
SCENE = """<scene version="3.0.0">
    <integrator type="path">
        <integer name="max_depth" value="3"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, 3, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="24"/>
            <rfilter type="box"/></film>
    </sensor>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="2, 2, 0" target="0.5, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="12"/>
            <rfilter type="box"/></film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.6, 0.5"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.2"/><rotate x="1" angle="90"/>
            <translate x="0.3" y="1.2" z="0"/></transform>
        <emitter type="area"><rgb name="radiance" value="20, 20, 20"/></emitter>
    </shape>
</scene>
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("downloaded") / "scene.xml"
    path.write_text(SCENE)
    return str(path)


@pytest.fixture(scope="module")
def direct_reference(scene_file):
    """Mitsuba's own `direct` integrator (the exact area light) from sensor 1."""
    scene = mi.load_file(scene_file)
    ref = np.array(mi.render(scene, integrator=mi.load_dict({"type": "direct"}), sensor=1,
                             spp=1024))[..., :3]
    return assert_nontrivial(ref, "Mitsuba's direct", min_lit=ref[..., 0].size // 4)


def _lightcuts(*args):
    return subprocess.run([sys.executable, "-m", "lightcuts.tools.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def _rgb(path):
    return np.array(mi.Bitmap(str(path)))[..., :3]


def test_render_puts_lightcuts_in_place_of_the_scenes_path_tracer(scene_file, tmp_path,
                                                                 direct_reference, capsys):
    """(In this process, as the other CLI tests: test_bad_option_in_a_shell_has_no_traceback
    runs the command in a shell.)"""
    common = ["--integrator", "lightcuts", "-P", "threshold=0.05", "-P", "area_samples=256"]
    out = {}
    for sensor in ("1", "0"):
        assert cli.main(["render", scene_file, *common, "--sensor", sensor, "-o",
                         str(tmp_path / f"{sensor}.exr")]) == 0
        out[sensor] = capsys.readouterr().out
        # lightcuts' own statistics: the scene's path tracer did not render it
        assert "lights cosine 256" in out[sensor] and "cut mean" in out[sensor]
    img1, img0 = _rgb(tmp_path / "1.exr"), _rgb(tmp_path / "0.exr")
    assert img1.shape == (12, 16, 3) and img0.shape == (24, 24, 3)  # each sensor's own film
    assert "16x12" in out["1"] and "24x24" in out["0"]
    # the image of sensor 1, not of sensor 0 cropped: against Mitsuba's direct from sensor 1
    # (measured 0.2% off in the mean; per-pixel error within the threshold's few %)
    assert abs(img1.mean() / direct_reference.mean() - 1) < 0.02
    assert np.abs(img1 - direct_reference).max() < 0.05 * direct_reference.max()


@pytest.mark.parametrize("name,tolerance", [("linear", 0.01), ("ward", 0.03)])
def test_render_with_linear_and_ward(scene_file, tmp_path, direct_reference, name, tolerance,
                                     capsys):
    out = tmp_path / f"{name}.exr"
    assert cli.main(["render", scene_file, "--integrator", name, "-P", "area_samples=256",
                     "--sensor", "1", "--stats", "-o", str(out)]) == 0
    assert "shadow rays" in capsys.readouterr().out
    img = _rgb(out)
    assert abs(img.mean() / direct_reference.mean() - 1) < tolerance  # measured 0.01% / 0.9%


def test_without_integrator_the_scenes_own_renders(scene_file, tmp_path, capsys):
    assert cli.main(["render", scene_file, "--sensor", "1", "-o", str(tmp_path / "p.exr")]) == 0
    line = capsys.readouterr().out
    assert "16x12" in line and "shadow rays" not in line  # Mitsuba's path: no lightcuts stats


@pytest.mark.parametrize("args,message", [
    (["--integrator", "lightcuts", "-P", "threshold"], "-P expects key=value, got 'threshold'"),
    (["--integrator", "lightcuts", "-P", "threshold=-1"], "parameter 'threshold' = -1.0"),
    (["--integrator", "lightcuts", "-P", "threshhold=0.1"], "unknown parameter(s) threshhold"),
    (["--integrator", "lightcuts", "-P", "representative=best"], "random | brightest"),
    (["--integrator", "linear", "-P", "area_samples=1.5"], "'area_samples' = 1.5"),
    (["--integrator", "ward", "-P", "stats=1"], "'stats' = 1 is invalid; allowed: true or false"),
    (["-P", "threshold=0.1"], "-P sets the parameters of --integrator's plugin"),
    (["--sensor", "2"], "--sensor 2 is out of range: the scene has 2 sensors (0..1)"),
    (["--sensor", "-1"], "--sensor -1 is out of range"),
    (["-D", "res"], "-D expects key=value, got 'res'"),
])
def test_bad_render_options_are_one_clear_line(scene_file, tmp_path, capsys, args, message):
    assert cli.main(["render", scene_file, "-o", str(tmp_path / "x.exr"), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lightcuts: error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "x.exr").exists()


def test_bad_option_in_a_shell_has_no_traceback(scene_file, tmp_path):
    run = _lightcuts("render", scene_file, "--integrator", "lightcuts", "-P", "max_cut=0",
                     "-o", str(tmp_path / "x.exr"))
    assert run.returncode == 2
    assert run.stderr.splitlines() == [
        "lightcuts: error: lightcuts: parameter 'max_cut' = 0 is invalid; allowed: [1, 16384]"]


def test_unknown_integrator_is_refused_by_the_parser(scene_file, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["render", scene_file, "--integrator", "photon"])
    assert e.value.code == 2
    assert "invalid choice: 'photon'" in capsys.readouterr().err


def test_parameter_values_are_typed_as_the_plugins_read_them():
    assert cli.parse_params(["a=true", "b=False", "c=3", "d=0.05", "e=1e-2", "f=brightest"]) == {
        "a": True, "b": False, "c": 3, "d": 0.05, "e": 0.01, "f": "brightest"}
    assert type(cli.typed_value("3")) is int and type(cli.typed_value("3.0")) is float


def test_compare_parameters_reach_the_right_plugins():
    configs = list(compare.configurations(
        0, 64, 5, 2, path_spp=(1,), ward_thresholds=(0.02,), lc_thresholds=(0.02,), lc_spp=(),
        integrators=("linear", "lightcuts"),
        params={"max_depth": 4, "lightcuts.representative": "brightest"}))
    by_kind = {kind: d for kind, _, d, _ in configs}
    assert set(by_kind) == {"path", "linear", "lightcuts"}  # ward left out
    assert by_kind["path"] == {"type": "path", "max_depth": 2}  # the reference is untouched
    assert by_kind["linear"]["max_depth"] == 4 and "representative" not in by_kind["linear"]
    assert by_kind["lightcuts"]["representative"] == "brightest"
    assert by_kind["lightcuts"]["max_depth"] == 4 and by_kind["lightcuts"]["threshold"] == 0.02


def test_compare_from_another_sensor_with_parameters(scene_file, tmp_path):
    rows = compare.compare(scene_file, str(tmp_path), ref_spp=16, repeats=1, lights=64,
                           sensor=1, integrators=("lightcuts",),
                           params={"representative": "brightest"}, path_spp=(1,),
                           lc_thresholds=(0.02,), lc_spp=(), log=lambda s: None)
    assert [r.integrator for r in rows] == ["path", "lightcuts"]
    assert rows[1].mean_cut_size is not None and rows[1].mean_rel_error < 0.1
    ref = next(tmp_path.glob("reference_*.exr"))
    assert np.array(mi.Bitmap(str(ref))).shape[:2] == (12, 16)  # sensor 1's film
    assert json.loads(ref.with_suffix(".json").read_text())["sensor"] == 1


@pytest.mark.parametrize("args,message", [
    (["-P", "threshold=0.1"], "compare sets 'threshold' itself"),
    (["-P", "area_samples=8"], "--lights"),
    (["-P", "representative=brightest"], "linear: unknown parameter(s) representative"),
    (["--integrator", "lightcuts", "-P", "ward.threshold_x=1"], "ward is not compared"),
    (["-P", "photon.x=1"], "'photon' is not one of linear, ward, lightcuts"),
    (["-P", "lightcuts.max_cut=0"], "'max_cut' = 0"),
    (["--integrator", "lightcuts,photon"], "comma-separated subset of linear,ward,lightcuts"),
    (["--sensor", "2"], "sensor 2 is out of range"),
])
def test_bad_compare_options_fail_before_any_render(scene_file, tmp_path, capsys, args,
                                                    message):
    out = tmp_path / "cmp"
    assert cli.main(["compare", scene_file, "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lightcuts: error: ") and message in err
    assert not out.exists()  # nothing rendered, no reference cached


def test_flip_of_a_dim_image_is_its_flip_at_unit_scale():
    """HDR-FLIP aborted the whole process (C++ terminate) on a reference of tiny values;
    compare.flip_error scales both images by one factor, which leaves FLIP as it is."""
    rng = np.random.default_rng(1)
    ref = rng.random((8, 8, 3)).astype(np.float32) + 0.1
    img = ref * (1 + 0.1 * rng.random((8, 8, 3)).astype(np.float32))
    at_unit = compare.flip_error(img, ref)
    assert at_unit > 0.01
    assert compare.flip_error(img * 1e-10, ref * 1e-10) == pytest.approx(at_unit, rel=1e-4)
    with pytest.raises(ValueError, match="black"):
        compare.flip_error(img, ref * 0)


def test_compare_refuses_a_black_reference(tmp_path):
    scene = tmp_path / "dark.xml"
    scene.write_text(SCENE.replace('value="20, 20, 20"', 'value="0, 0, 0"'))
    with pytest.raises(ValueError, match="reference .* is black"):
        compare.compare(str(scene), str(tmp_path / "out"), ref_spp=4, repeats=1, lights=16,
                        integrators=("linear",), path_spp=(1,), log=lambda s: None)


def test_summary_of_an_environment_sampled_without_point_lights(tmp_path, capsys, monkeypatch):
    """Stochastic lightcuts on a scene lit by its sky alone has an empty light set: the
    summary says so instead of listing no kinds."""
    monkeypatch.chdir(REPO / "scenes")
    assert cli.main(["render", "matpreview.xml", "-D", "res=8", "-D", "spp=1", "--integrator",
                     "stochastic_lightcuts", "-o", str(tmp_path / "m.exr")]) == 0
    out = capsys.readouterr().out
    assert "lights none (environment sampled)" in out and "shadow rays" in out

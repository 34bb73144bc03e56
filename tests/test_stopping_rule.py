"""Where the ``rms`` stopping rule applies (lightcuts/cut/refine.py ``StoppingRule``; issue 20,
"The stopping rule where it is needed"): per lane, not per scene.

The scenes are a floor split at x = 0 into a diffuse half and a glossy (``roughplastic``) half,
seen straight down by an orthographic camera whose pixel edges fall on the split, so that every
pixel is wholly on one material: the independent answer to "which lanes are glossy" is the
pixel's column. A cube on each half, of that half's material, casts shadows. Each claim is an
identity between two runs over the same camera samples (exact, so one pixel suffices to fail
it), and the criterion against ``linear`` over the same lights (≥ 99% of the lit pixels
within 2·t: at 24² the 576 pixels allow 5 outside; the benchmark measured 99.4–100% at
1–8% on the shipped environment scenes).
"""
import pathlib

import mitsuba as mi
import numpy as np

import lightcuts
from lightcuts.cut import refine as refine_module
from scenes import area_rect, assert_nontrivial, diffuse, envmap, ortho_down, scene, \
    smooth_envmap

RES = 24
T = mi.ScalarTransform4f


def half_floor(x: float, bsdf):
    """The floor's half x·[0, 1.5] × [-1.5, 1.5] (``x`` = ±1)."""
    return {"type": "rectangle", "bsdf": bsdf,
            "to_world": T().translate([0.75 * x, 0, 0]).rotate([1, 0, 0], -90)
            .scale([0.75, 1.5, 1])}


def split_floor(integrator, **lights):
    glossy = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.15,
              "diffuse_reflectance": {"type": "rgb", "value": [0.3, 0.3, 0.35]}}
    cube = lambda x, bsdf: {"type": "cube", "bsdf": bsdf,
                            "to_world": T().translate([x, 0.4, 0.1]).scale(0.2)}
    return scene(integrator, ortho_down(RES, spp=1),
                 left=half_floor(-1, diffuse((0.6, 0.55, 0.5))), right=half_floor(1, glossy),
                 cube_l=cube(-0.5, diffuse((0.5, 0.5, 0.5))), cube_r=cube(0.5, glossy),
                 **lights)


def run(s, **params):
    integ = lightcuts.load_dict({"type": "lightcuts", "stats": True, **params})
    img = np.array(lightcuts.render(s, integrator=integ))
    return img[..., :3], img[..., 3]  # RGB, cut size


def test_glossy_lanes_alone_pay_for_the_rms_rule():
    """Planar area lights: the diffuse half's cuts are those of Walter's rule (``max``), pixel
    for pixel, though the scene has a glossy lobe; the glossy half's are longer."""
    s = lightcuts.load_dict(split_floor({"type": "lightcuts"},
                                        light=area_rect((0.0, 1.6, 0.0), 0.5)))
    rms, rms_cut = run(s, area_samples=1024)
    mx, max_cut = run(s, area_samples=1024, criterion="max")
    assert_nontrivial(mx, "max's image")
    left = np.s_[:, : RES // 2]
    right = np.s_[:, RES // 2:]
    np.testing.assert_array_equal(rms[left], mx[left])
    np.testing.assert_array_equal(rms_cut[left], max_cut[left])
    assert (rms_cut[right] >= max_cut[right]).all()
    assert rms_cut[right].sum() > 1.2 * max_cut[right].sum(), (rms_cut[right].sum(),
                                                                max_cut[right].sum())


def test_environment_directions_on_diffuse_lanes_take_the_scaled_per_cluster_rule(monkeypatch):
    """Under a sky: on the diffuse half ``rms`` is the per-cluster rule at ENV_SCALE × t
    (ENV_SCALE is a power of two, so both limits are the same floats); on the glossy half it
    is the root-sum-square rule over every cluster, as before issue 20 (ENV_SCALE = 0); the
    diffuse half then costs fewer rays than that rule, and the image meets the criterion."""
    t = 0.02
    s = lightcuts.load_dict(split_floor({"type": "lightcuts"}, sky=envmap(smooth_envmap())))
    common = {"env_samples": 4096}
    lin = lightcuts.load_dict({"type": "linear", "env_samples": 4096})
    ref = assert_nontrivial(np.array(lightcuts.render(s, integrator=lin))[..., :3])
    rms, rms_cut = run(s, threshold=t, **common)
    mx, max_cut = run(s, threshold=refine_module.ENV_SCALE * t, criterion="max", **common)
    monkeypatch.setattr(refine_module, "ENV_SCALE", 0.0)
    old, old_cut = run(s, threshold=t, **common)
    left, right = np.s_[:, : RES // 2], np.s_[:, RES // 2:]
    np.testing.assert_array_equal(rms[left], mx[left])
    np.testing.assert_array_equal(rms_cut[left], max_cut[left])
    np.testing.assert_array_equal(rms[right], old[right])
    np.testing.assert_array_equal(rms_cut[right], old_cut[right])
    assert rms_cut[left].sum() < 0.9 * old_cut[left].sum(), (rms_cut[left].sum(),
                                                              old_cut[left].sum())
    y = lambda a: a @ np.array([0.212671, 0.715160, 0.072169])
    lit = y(ref) > 0.01 * y(ref).mean()
    rel = np.abs(y(rms) - y(ref))[lit] / y(ref)[lit]
    assert (rel <= 2 * t).mean() >= 0.99, np.percentile(rel, 99)
    assert rel.mean() < t


def test_benchmark_runs(capsys, monkeypatch):
    """benchmarks/stopping_rules.py at its smoke size, in each of its three modes."""
    import importlib.util
    import sys
    monkeypatch.setattr(sys, "path", sys.path[:])  # --clusters adds tests/ and benchmarks/
    spec = importlib.util.spec_from_file_location(
        "stopping_rules", pathlib.Path(__file__).parents[1] / "benchmarks" / "stopping_rules.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--tiny"])
    bench.main(["--tiny", "--path", "--criteria", "rms"])
    bench.main(["--tiny", "--clusters", "4", "--representatives", "brightest"])
    out = capsys.readouterr().out
    assert len([l for l in out.splitlines() if l.startswith("| envmap.xml | rms |")]) == 2, out
    assert "| envmap.xml | lightcuts 2% rms | 1 |" in out, out
    assert len([l for l in out.splitlines() if l.startswith("| envmap.xml | brightest |")]) == 3

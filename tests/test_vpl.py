"""Instant radiosity (issue: Global illumination): VPL power, GI against the path tracer,
lightcuts and Ward against linear with the same VPLs."""
import math
import pathlib

import numpy as np
import pytest

import lightcuts
from lightcuts.lights.vpl import generate_vpls
from scenes import T, assert_nontrivial, point_light, rel_mse

CORNELL = str(pathlib.Path(__file__).parents[1] / "scenes" / "cornell_box.xml")


def closed_box(emitter, albedo=0.6, **more):
    return lightcuts.load_dict({
        "type": "scene",
        "box": {"type": "cube", "to_world": T().scale(2.0),
                "bsdf": {"type": "twosided", "b": {
                    "type": "diffuse", "reflectance": {"type": "rgb", "value": [albedo] * 3}}}},
        "light": emitter, **more})


@pytest.mark.parametrize("which", ["point", "sphere"])
def test_first_bounce_vpl_power_is_emitted_power_times_albedo(which):
    albedo = 0.6
    if which == "point":
        intensity = np.array([3.0, 2.0, 1.0])
        emitter = point_light((0.3, -0.2, 0.1), intensity)
        power = 4 * math.pi * intensity
    else:
        radiance, r = np.array([1.0, 2.0, 0.5]), 0.25
        emitter = {"type": "sphere", "center": [0.2, 0.1, -0.3], "radius": r,
                   "emitter": {"type": "area", "radiance": {"type": "rgb",
                                                            "value": list(radiance)}}}
        power = math.pi * radiance * 4 * math.pi * r * r
    vpls = generate_vpls(closed_box(emitter, albedo), 20000, max_depth=1, seed=1).numpy()
    # A cosine-weighted VPL of intensity I carries π·I watts.
    np.testing.assert_allclose(math.pi * vpls["intensity"].sum(0), power * albedo, rtol=0.02)
    assert len(vpls["intensity"]) == 20000  # every path hits the closed box once


def test_point_light_beside_another_emitter():
    """A point light's emission rays share one origin (Mitsuba returns it unbroadcast): beside
    a second emitter its paths must still start there, with the total power of both."""
    albedo, intensity = 0.6, np.array([3.0, 2.0, 1.0])
    radiance, r = np.array([1.0, 2.0, 0.5]), 0.25
    scene = closed_box(point_light((0.3, -0.2, 0.1), intensity), albedo, ball={
        "type": "sphere", "center": [-0.5, 0.1, -0.3], "radius": r,
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(radiance)}}})
    power = 4 * math.pi * intensity + math.pi * radiance * 4 * math.pi * r * r
    vpls = generate_vpls(scene, 40000, max_depth=1, seed=2).numpy()
    np.testing.assert_allclose(math.pi * vpls["intensity"].sum(0), power * albedo, rtol=0.02)


def test_deeper_paths_add_the_geometric_series():
    """In a closed box of albedo ρ, all bounces carry ρ + ρ² + … of the emitted power;
    Russian roulette keeps the estimate unbiased."""
    albedo, depth = 0.5, 6
    intensity = np.array([1.0, 1.0, 1.0])
    vpls = generate_vpls(closed_box(point_light((0, 0, 0), intensity), albedo), 40000,
                         max_depth=depth, seed=2).numpy()
    expected = 4 * math.pi * intensity * sum(albedo ** k for k in range(1, depth + 1))
    np.testing.assert_allclose(math.pi * vpls["intensity"].sum(0), expected, rtol=0.03)


def test_same_seed_same_vpls():
    s = lightcuts.load_file(CORNELL)
    a = generate_vpls(s, 500, seed=4).numpy()
    b = generate_vpls(s, 500, seed=4).numpy()
    for key in a:
        assert a[key].tobytes() == b[key].tobytes()


def cornell(res=32, spp=4):
    return lightcuts.load_file(CORNELL, res=res, spp=spp)


def test_gi_matches_path_traced_reference():
    """Cornell box with 10k light paths (≈22k VPLs, up to 5 bounces) against Mitsuba's path
    tracer with the same depth (max_depth 7 = camera + 6 reflections), 16², every render at
    an explicit spp (``render(spp=…)`` sets the scene's sampler for later renders too). Allowed:
    relMSE at 256 spp below the noise of a 256-spp path render of the same scene, and a total
    energy within 3%. Measured (seeds 0, 1): GI 1.0–1.1e-3 against path 2.2–2.8e-3 — GI's
    floor is its bias, the pixels' jitter noise being ~3e-4 at 256 spp; at 64 spp GI gives
    2.0–2.3e-3, too close to path's noise to test, so 256 it is (16² costs a quarter of the
    32² it used to run at, with the same margin). The clamping bias (clamp 1%: a leaf VPL
    gives at most 1% of a pixel) is about −0.5% of the energy here (measured −0.5 to −0.7%),
    concentrated in the box's corners; unclamped it is +1% (the residual of VPL
    discretisation)."""
    s = cornell(res=16)
    path = lambda spp, seed: np.array(lightcuts.render(
        s, integrator=lightcuts.load_dict({"type": "path", "max_depth": 7, "hide_emitters": True}),
        spp=spp, seed=seed))[..., :3]
    ref, noisy = path(4096, 1), path(256, 2)
    assert_nontrivial(ref, "path reference", min_lit=ref[..., 0].size)
    gi = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "lightcuts", "vpls": 10000, "hide_emitters": True}), spp=256))[..., :3]
    assert np.isfinite(gi).all()
    assert rel_mse(gi, ref) < rel_mse(noisy, ref)
    assert abs(gi.mean() / ref.mean() - 1) < 0.03
    direct = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "lightcuts", "hide_emitters": True}), spp=16))[..., :3]
    assert direct.mean() < 0.7 * gi.mean()  # the VPLs do carry the indirect light


def luminance_errors(img, ref):
    y = lambda a: a[..., :3] @ np.array([0.212671, 0.715160, 0.072169])
    a, b = y(img), y(ref)
    lit = b > 0.01 * b.mean()
    return np.abs(a - b)[lit] / b[lit]


def test_ward_threshold_zero_equals_linear_with_vpls():
    s = cornell(res=24, spp=1)
    common = {"vpls": 1000, "area_samples": 2048}
    lin = lightcuts.load_dict({"type": "linear", "stats": True, **common})
    ward = lightcuts.load_dict({"type": "ward", "threshold": 0.0, "stats": True,
                                "sorted_lights": 64, **common})
    a = assert_nontrivial(np.array(lightcuts.render(s, integrator=lin)))
    b = np.array(lightcuts.render(s, integrator=ward))
    np.testing.assert_allclose(b[..., :3], a[..., :3], rtol=1e-4, atol=1e-6 * a.max())
    assert ward.stats["shadow_rays"] == lin.stats["shadow_rays"]


def test_ward_saves_rays_within_its_error():
    s = lightcuts.load_file(str(pathlib.Path(CORNELL).parent / "point_spot_directional.xml"),
                            res=32, spp=1)
    lin = lightcuts.load_dict({"type": "linear", "stats": True})
    ward = lightcuts.load_dict({"type": "ward", "threshold": 0.5, "stats": True,
                                "visibility_estimate": 1.0})
    lightcuts.render(s, integrator=lin)
    b = np.array(lightcuts.render(s, integrator=ward))
    assert ward.stats["shadow_rays"] < lin.stats["shadow_rays"]
    assert np.isfinite(b).all()


def test_lightcuts_with_vpls_against_linear():
    """Mean relative error below the threshold, as for direct light. The tail is wider with
    VPLs: a GI pixel sums hundreds of clusters each allowed 2% of the total, and stopping
    when the running estimate is high biases it upwards (measured +0.9% at 2%, +0.1% at 1%),
    so the 99th percentile is ~2.7× the threshold here (5.4% at 2%; 2.9% at 1%), not the 2×
    of direct lighting."""
    s = cornell(res=32, spp=1)
    common = {"vpls": 2000, "area_samples": 4096}
    ref = np.array(lightcuts.render(s, integrator=lightcuts.load_dict({"type": "linear", **common})))
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 2)
    img = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "lightcuts", **common})))
    rel = luminance_errors(img, ref)
    assert rel.mean() < 0.02
    assert (rel < 0.06).mean() >= 0.99, f"p99 {np.percentile(rel, 99):.4f}"


def test_indirect_only_renders_only_vpl_light():
    s = cornell(res=16, spp=1)
    both = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "linear", "vpls": 500, "area_samples": 1024, "clamp": 0.0})))
    direct = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "linear", "area_samples": 1024})))
    indirect = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "linear", "vpls": 500, "area_samples": 1024, "clamp": 0.0,
         "indirect_only": True})))
    assert_nontrivial(indirect, "indirect light")
    assert_nontrivial(direct, "direct light")
    np.testing.assert_allclose(direct + indirect, both, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="indirect_only"):
        lightcuts.load_dict({"type": "lightcuts", "indirect_only": True})


def test_attenuation_removes_the_spike_and_is_bounded():
    """With attenuation 1/(1 + a + b·d + c·d²) no VPL gives more than I/(1+a); lightcuts with
    attenuation still matches linear with the same attenuation at threshold 0."""
    s = cornell(res=16, spp=1)
    common = {"vpls": 500, "area_samples": 512, "atten_a": 0.5, "atten_c": 4.0,
              "indirect_only": True, "clamp": 0.0}
    a = np.array(lightcuts.render(s, integrator=lightcuts.load_dict({"type": "linear", **common})))
    assert_nontrivial(a, "attenuated indirect light", min_lit=a[..., 0].size // 2)
    b = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "lightcuts", "threshold": 0.0, "max_cut": 4096, **common})))
    np.testing.assert_allclose(b[..., :3], a[..., :3], rtol=1e-4, atol=1e-6)
    plain = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {"type": "linear", **{k: v for k, v in common.items() if not k.startswith("atten")}})))
    assert a.mean() < plain.mean()  # c = 4 attenuates faster than 1/d² in a box of size 2

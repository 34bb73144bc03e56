"""The many-light integrators' render loop (lightcuts.integrators.base) on Mitsuba's semantics:
alpha, the film's sample border, samples_per_pass and timeout, the per-scene light cache, the
variants it runs in. Each test compares against Mitsuba's own integrators or an exact fact."""
from __future__ import annotations

import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.integrators import base, scene_cache
from scenes import (T, assert_nontrivial, diffuse, objects_on_floor, ortho_down, perspective,
                    point_light, scene)


def sensor(res=16, spp=4, rfilter="box", border=False, fmt="rgb", origin=(0, 1.5, 2.5)):
    s = perspective(res, origin=origin, spp=spp)
    s["film"] = {"type": "hdrfilm", "width": res, "height": res, "pixel_format": fmt,
                 "rfilter": {"type": rfilter}, "sample_border": border}
    return s


def render(integrator, sens, seed=1, **content):
    s = mi.load_dict(scene(integrator, sens, **content))
    return np.array(mi.render(s, seed=seed)), s


def lit_objects(**extra):
    """The floor, cube and ball under one point light: every integrator here (``linear``,
    ``lightcuts`` at threshold 0) and Mitsuba's ``direct`` compute the same deterministic
    value per camera ray (one delta light: ``direct``'s emitter sample is exact)."""
    return dict(pt=point_light(), **objects_on_floor(), **extra)


def raw_weights(s):
    """The film's accumulated filter weight per pixel (its last raw channel)."""
    return np.array(s.sensors()[0].film().bitmap(raw=True))[..., -1]


# -- alpha ---------------------------------------------------------------------------------

ENV = {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}


@pytest.mark.parametrize("lights, hide", [("point", False), ("env", False), ("env", True)])
def test_alpha_is_mitsubas_path_alpha(lights, hide):
    """A ball in an otherwise empty frame, rgba film: the alpha channel is Mitsuba's
    ``path``'s (src/integrators/path.cpp, ``valid_ray``): the fraction of a pixel's camera
    samples that hit a surface, and 1 everywhere when a visible environment shows. The
    camera samples are Mitsuba's (one batch), so the fractions agree sample for sample."""
    content = {"ball": {"type": "sphere", "radius": 0.5, "bsdf": diffuse()},
               **({"env": ENV} if lights == "env" else {"pt": point_light()})}
    sens = sensor(fmt="rgba", origin=(0, 1.0, 3.0))
    ref, _ = render({"type": "path", "hide_emitters": hide}, sens, **content)
    for integrator in ({"type": "linear", "env_samples": 64},
                       {"type": "lightcuts", "env_samples": 64}):
        img, _ = render({**integrator, "hide_emitters": hide}, sens, **content)
        np.testing.assert_allclose(img[..., 3], ref[..., 3], atol=1e-6)
    alpha = ref[..., 3]
    if lights == "env" and not hide:
        assert alpha.min() == 1.0
    else:  # empty pixels, covered pixels and the ball's silhouette in between
        assert alpha.min() == 0.0 and alpha.max() == 1.0 and ((alpha > 0) & (alpha < 1)).any()


def test_alpha_sees_through_null_surfaces():
    """A ``null``-BSDF sheet in front of the ball is crossed, not a hit (path.cpp: a null
    crossing is not a path vertex): the alpha is the ball's alone, as ``path``'s."""
    sheet = {"type": "rectangle", "bsdf": {"type": "null"},
             "to_world": T().translate([0, 0.2, 1.2]).rotate([1, 0, 0], -20).scale(3.0)}
    content = {"ball": {"type": "sphere", "radius": 0.5, "bsdf": diffuse()}, "sheet": sheet,
               "pt": point_light()}
    sens = sensor(fmt="rgba", origin=(0, 1.0, 3.0))
    ref, _ = render({"type": "path"}, sens, **content)
    img, _ = render({"type": "linear"}, sens, **content)
    assert_nontrivial(ref[..., 3], "path's alpha")
    np.testing.assert_allclose(img[..., 3], ref[..., 3], atol=1e-6)
    assert ref[..., 3].min() == 0.0


# -- the film's sample border -----------------------------------------------------------------

@pytest.mark.parametrize("integrator", [{"type": "linear"},
                                        {"type": "lightcuts", "threshold": 0.0}])
def test_sample_border_is_mitsubas(integrator):
    """Gaussian filter, ``sample_border``: Mitsuba renders a grid grown by the filter's
    border (2 pixels) whose samples splat their tails onto the edge pixels
    (src/render/integrator.cpp). Sample for sample the same as ``direct`` with and without
    the border; the border changes the image (the test can fail)."""
    refs = {}
    for border in (False, True):
        sens = sensor(rfilter="gaussian", border=border)
        refs[border], _ = render({"type": "direct"}, sens, **lit_objects())
        assert_nontrivial(refs[border], "Mitsuba's direct")
        img, _ = render(integrator, sens, **lit_objects())
        np.testing.assert_allclose(img, refs[border], rtol=1e-5, atol=1e-6)
    assert np.abs(refs[True] - refs[False]).max() > 0.01


def ramp_floor(emissive: bool):
    """A floor whose reflectance (or emitted radiance) rises linearly in x: u/1 along the
    rectangle's u, seen by ``ortho_down`` over x in [-1.5, 1.5] (u in [1/8, 7/8])."""
    w = 64
    ramp = np.tile(((np.arange(w) + 0.5) / w).astype(np.float32)[None, :, None], (4, 1, 3))
    texture = {"type": "bitmap", "bitmap": mi.Bitmap(ramp), "raw": True,
               "filter_type": "bilinear"}
    f = {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2.0)}
    if emissive:
        return {**f, "emitter": {"type": "area", "radiance": texture},
                "bsdf": diffuse((0, 0, 0))}
    return {**f, "bsdf": {"type": "diffuse", "reflectance": texture}}


@pytest.mark.parametrize("emissive, integrator", [
    (False, {"type": "linear", "batch_size": 16 * 37}),  # 8 batches of the grown grid
    (True, {"type": "linear", "emission_spp": 16, "area_samples": 64})])
def test_sample_border_keeps_a_linear_ramp_exact_at_the_edges(emissive, integrator):
    """An image that is linear in x (a ramp of reflectance under a vertical sun of
    irradiance π, or of emitted radiance seen by emission samples): with a symmetric filter
    each pixel's expectation is the ramp at its centre exactly — at the edges only if the
    border is sampled; without it the edge columns lean inwards (~5% here: the test can
    fail). In several batches, and with emission samples."""
    half, res = 1.5, 16
    x = -half + (np.arange(res) + 0.5) * 2 * half / res
    expected = (x + 2) / 4
    light = {} if emissive else {"sun": {"type": "directional", "direction": [0, -1, 0],
                                         "irradiance": {"type": "rgb", "value": [np.pi] * 3}}}
    errors = {}
    for border in (False, True):
        sens = ortho_down(res, half=half, spp=1 if emissive else 16)
        sens["film"].update(rfilter={"type": "gaussian"}, sample_border=border)
        img, _ = render(integrator, sens, seed=2, floor=ramp_floor(emissive), **light)
        errors[border] = img[..., 0].mean(0) / expected - 1  # per column
    assert np.abs(errors[True]).max() < 0.015, errors[True]
    assert errors[False][0] > 0.03, errors[False]


def test_reconstruction_with_a_sample_border():
    """Reconstruction cuts on a bordered film: the border's samples trace their own rays
    (their cell would be extrapolated); the image stays within lightcuts' error of
    ``direct``."""
    sens = sensor(rfilter="gaussian", border=True)
    ref, _ = render({"type": "direct"}, sens, **lit_objects())
    assert_nontrivial(ref, "Mitsuba's direct")
    img, s = render({"type": "lightcuts", "reconstruction": True, "stats": True}, sens,
                    **lit_objects())
    assert abs(img[..., :3].mean() / ref.mean() - 1) < 0.02
    assert s.integrator().stats["sparse_shadow_rays"] > 0


# -- samples_per_pass and timeout -------------------------------------------------------------

def test_samples_per_pass_accumulates_every_pass():
    """8 spp in passes of 2: every pixel's box-filter weight is the 8 samples (an exact
    count), four passes, and the image is ``direct``'s at 8 spp within noise."""
    sens = sensor(spp=8)
    ref, _ = render({"type": "direct"}, sens, **lit_objects())
    assert_nontrivial(ref, "Mitsuba's direct")
    img, s = render({"type": "linear", "samples_per_pass": 2}, sens, **lit_objects())
    np.testing.assert_array_equal(raw_weights(s), 8.0)
    assert s.integrator().stats["passes"] == 4 and s.integrator().stats["spp"] == 8
    assert abs(img.mean() / ref.mean() - 1) < 0.02
    # One pass (the default) is the same expectation.
    one, _ = render({"type": "linear"}, sens, seed=3, **lit_objects())
    assert abs(img.mean() / one.mean() - 1) < 0.02


def test_samples_per_pass_with_emission_samples():
    """Emission samples spread over the passes (5 per pixel over 2 passes): all of them
    traced, every shading sample counted, and the image of an emitting ramp (emission only)
    the ramp itself (box filter: a pixel's expectation is the ramp at its centre)."""
    half, res = 1.5, 16
    expected = (-half + (np.arange(res) + 0.5) * 2 * half / res + 2) / 4
    sens = ortho_down(res, half=half, spp=4)
    img, s = render({"type": "linear", "area_samples": 64, "emission_spp": 5,
                     "samples_per_pass": 2}, sens, floor=ramp_floor(True))
    assert s.integrator().stats["emission_rays"] == res * res * 5
    assert s.integrator().stats["passes"] == 2
    np.testing.assert_array_equal(raw_weights(s), 4.0)
    assert np.abs(img[..., 0].mean(0) / expected - 1).max() < 0.015


def test_samples_per_pass_must_divide_the_sample_count():
    """Mitsuba's rule (SamplingIntegrator::render): spp a multiple of samples_per_pass."""
    s = mi.load_dict(scene({"type": "linear", "samples_per_pass": 4}, sensor(spp=6),
                           **lit_objects()))
    with pytest.raises(ValueError, match="samples_per_pass"):
        lightcuts.render(s)
    with pytest.raises(Exception, match="samples_per_pass"):
        lightcuts.load_dict(scene({"type": "linear", "samples_per_pass": 0}, sensor(),
                                  **lit_objects()))


def test_timeout_stops_after_the_pass_that_exceeds_it():
    """A timeout already past after the first pass: one pass of 2 samples in every pixel
    (weights 2, not 8), and the image still correctly normalised — ``direct``'s at 8 spp
    within noise. A non-positive timeout is none (Mitsuba's default is -1)."""
    sens = sensor(spp=8)
    ref, _ = render({"type": "direct"}, sens, **lit_objects())
    assert_nontrivial(ref, "Mitsuba's direct")
    img, s = render({"type": "linear", "samples_per_pass": 2, "timeout": 1e-9}, sens,
                    **lit_objects())
    np.testing.assert_array_equal(raw_weights(s), 2.0)
    assert s.integrator().stats["passes"] == 1 and s.integrator().stats["spp"] == 2
    assert abs(img.mean() / ref.mean() - 1) < 0.03
    _, s = render({"type": "linear", "samples_per_pass": 2, "timeout": -1.0}, sens,
                  **lit_objects())
    np.testing.assert_array_equal(raw_weights(s), 8.0)


def test_reconstruction_records_its_grid_once_for_every_pass():
    """A one-batch render in passes reuses the batch's grid samples (deterministic: one ray
    through each grid pixel's centre): as many grid rays as a one-pass render."""
    sens = sensor(spp=4)
    integrator = {"type": "lightcuts", "reconstruction": True, "stats": True}
    _, one = render(integrator, sens, **lit_objects())
    _, two = render({**integrator, "samples_per_pass": 2}, sens, **lit_objects())
    assert two.integrator().stats["sparse_shadow_rays"] == \
        one.integrator().stats["sparse_shadow_rays"] > 0


# -- the per-scene light cache ----------------------------------------------------------------

def scene_dict(pos, rgb):
    return scene({"type": "linear"}, sensor(res=8, spp=1), pt=point_light(pos, rgb),
                 **objects_on_floor())


def two_scenes():
    def make(pos, rgb):
        return mi.load_dict(scene_dict(pos, rgb))
    return make, ((0.3, 2.0, 0.2), (4.0, 3.0, 2.0)), ((-0.8, 1.5, 0.4), (1.0, 2.0, 6.0))


def test_a_scene_at_a_recycled_address_gets_its_own_lights(monkeypatch):
    """Scene B, created after scene A was freed, at (simulated) the same address: B is
    rendered with its own light, not A's cached one — the image a fresh integrator gives."""
    make, a_light, b_light = two_scenes()
    integ = lightcuts.load_dict({"type": "linear"})
    # Every address the same, for the cache (and for an id-keyed cache in base.py).
    for module in (scene_cache, base):
        monkeypatch.setattr(module, "id", lambda obj: 42, raising=False)
    a = make(*a_light)
    mi.render(a, integrator=integ)
    del a
    b = make(*b_light)
    img = np.array(mi.render(b, integrator=integ))
    monkeypatch.undo()
    fresh = np.array(mi.render(make(*b_light), integrator=lightcuts.load_dict(
        {"type": "linear"})))
    assert_nontrivial(fresh, "a fresh integrator's image")
    np.testing.assert_array_equal(img, fresh)
    # A's light would light B differently (the test can fail).
    stale = lightcuts.load_dict({"type": "linear"})
    stale.use_lights(b, stale.light_set(make(*a_light)))
    assert np.abs(np.array(mi.render(b, integrator=stale)) - img).max() > 0.05


def test_a_real_recycled_address():
    """The same without simulation: render scene A, free it, load scene B; repeat until B
    takes A's address, then check that B got its own lights."""
    make, a_light, b_light = two_scenes()
    integ = lightcuts.load_dict({"type": "linear"})
    b_dict = scene_dict(*b_light)  # built before A is freed: fewer allocations between
    for _ in range(60):
        a = make(*a_light)
        integ.light_set(a)  # what a render caches
        address = id(a)
        del a
        b = mi.load_dict(b_dict)
        if id(b) == address:
            break
        del b
    else:
        pytest.skip("no scene took a freed scene's address in 60 loads")
    img = np.array(mi.render(b, integrator=integ))
    fresh = np.array(mi.render(make(*b_light), integrator=lightcuts.load_dict(
        {"type": "linear"})))
    assert_nontrivial(fresh, "a fresh integrator's image")
    np.testing.assert_array_equal(img, fresh)


def test_the_cache_keeps_a_scenes_lights():
    """The same scene twice: one light set, built once (the cache still hits)."""
    make, a_light, _ = two_scenes()
    integ = lightcuts.load_dict({"type": "linear"})
    a = make(*a_light)
    first = integ.light_set(a)
    mi.render(a, integrator=integ)
    assert integ.light_set(a) is first
    integ.invalidate()
    assert integ.light_set(a) is not first


# -- variants ---------------------------------------------------------------------------------

def test_other_variants_are_refused_at_construction():
    """Spectral and monochrome variants fail deep in a render today; the plugins refuse them
    when they are built, with one line naming the variant."""
    code = (
        "import lightcuts, mitsuba as mi\n"
        "for v in ('llvm_ad_spectral', 'llvm_ad_mono'):\n"
        "    lightcuts.set_variant(v)\n"
        "    for plugin in ('linear', 'lightcuts', 'ward', 'stochastic_lightcuts'):\n"
        "        try:\n"
        "            mi.load_dict({'type': plugin})\n"
        "            print('accepted', v, plugin)\n"
        "        except Exception as e:\n"
        "            print('refused', str(e).strip().splitlines()[-1])\n")
    env = dict(os.environ, LIGHTCUTS_VARIANT="llvm_ad_rgb")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    lines = [line for line in out.stdout.splitlines() if line.startswith(("accepted",
                                                                          "refused"))]
    assert len(lines) == 8, out.stdout + out.stderr
    for line in lines:
        assert line.startswith("refused") and "is not supported; use an *_rgb" in line, line
    assert any("variant llvm_ad_spectral" in line for line in lines)
    assert any("variant llvm_ad_mono" in line for line in lines)

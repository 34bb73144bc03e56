"""The many-lamps stress scene (``scenes/stress/many_lamps.xml``, written by
``scenes/make_many_lamps.py``):
what it promises (1,000+ emitters over 3+ decades of radiance, read back through Mitsuba, not
the generator), that the shipped file is the generator's output, and that Lightcuts on it
agrees with the exact linear sum over the same point lights (system.md §3–4)."""
import importlib.util
import pathlib

import mitsuba as mi
import numpy as np
import pytest

import lightcuts

SCENES = pathlib.Path(__file__).resolve().parents[1] / "scenes"
XML = SCENES / "stress" / "many_lamps.xml"


def render(integrator: dict, res: int, spp: int = 1):
    s = lightcuts.load_file(str(XML), res=res, spp=spp)
    integ = lightcuts.load_dict(integrator)
    return np.array(lightcuts.render(s, integrator=integ)), integ


def luminance(a):
    return a[..., :3] @ np.array([0.212671, 0.715160, 0.072169])


@pytest.fixture(scope="module")
def scene():
    return lightcuts.load_file(str(XML), res=8, spp=1)


def test_shipped_file_is_the_generators_output():
    spec = importlib.util.spec_from_file_location("make_many_lamps",
                                                  SCENES / "make_many_lamps.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.scene_xml() == XML.read_text(), "rerun python scenes/make_many_lamps.py"


def test_many_emitters_over_three_decades(scene):
    emitters = scene.emitters()
    assert len(emitters) >= 1000
    params = mi.traverse(scene)
    radiance = np.array([np.array(params[k]).ravel() for k in params.keys()
                         if k.endswith("emitter.radiance.value")])
    assert radiance.shape == (len(emitters), 3)
    y = luminance(radiance)
    assert (y > 0).all()
    assert np.log10(y.max() / y.min()) >= 3.0


def test_lightcuts_renders_finite():
    img, integ = render({"type": "lightcuts", "stats": True}, res=32)
    assert img.shape[:2] == (32, 32)
    assert np.isfinite(img).all() and (img[..., :3] >= 0).all()
    assert luminance(img).mean() > 0
    # Far fewer shadow rays than lights: the point of the scene.
    assert integ.stats["mean_shadow_rays"] < 0.1 * integ.stats["total_lights"]


def test_threshold_zero_equals_linear():
    common = {"area_samples": 2048, "seed": 5}
    ref, lin = render({"type": "linear", "stats": True, **common}, res=10)
    img, lc = render({"type": "lightcuts", "threshold": 0.0, "max_cut": 4096, "stats": True,
                      **common}, res=10)
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-4, atol=1e-5 * ref.max())
    assert lc.stats["shadow_rays"] == lin.stats["shadow_rays"]


def test_error_criterion_against_linear():
    """Lightcuts' 2 % criterion bounds each cut cluster's error against the pixel's estimate,
    not the pixel's total error: here, where boxes hide most lamps, many clusters sit near
    the bound and their errors add up. Measured (16², 4096 lights): mean 1.2 %, 97 % of pixels
    within twice the threshold, worst 7.8 % (48², 16384 lights: 88 % within 2x) -- below the
    >= 99 % within 2x that the shipped scenes meet (test_lightcuts.py), which is why this scene
    lives in scenes/stress/: the measured tail, asserted so that it cannot get worse unseen,
    until the criterion handles direct light with many occluded clusters too."""
    common = {"area_samples": 4096, "seed": 5}
    ref, _ = render({"type": "linear", **common}, res=16)
    img, lc = render({"type": "lightcuts", "threshold": 0.02, "stats": True, **common}, res=16)
    a, b = luminance(img), luminance(ref)
    lit = b > 0.01 * b.mean()
    rel = np.abs(a - b)[lit] / b[lit]
    assert lit.sum() > 100
    assert rel.mean() < 0.02
    assert (rel < 2 * 0.02).mean() >= 0.95, f"p95 = {np.percentile(rel, 95):.4f}"
    assert rel.max() < 5 * 0.02
    assert lc.stats["mean_cut_size"] < 0.25 * lc.stats["total_lights"]

"""The many-lamps stress scene (``scenes/stress/many_lamps.xml``, written by
``scenes/make_many_lamps.py``):
what it promises (1,000+ emitters over 3+ decades of radiance, read back through Mitsuba, not
the generator), that the shipped file is the generator's output, and that Lightcuts on it
agrees with the exact linear sum over the same point lights (thesis A.1–A.5)."""
import importlib.util
import pathlib

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from scenes import assert_nontrivial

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


def test_scaled_street_has_scale_times_the_lamps_and_length(tmp_path):
    """``--scale`` (the README's 10,000-lamp measurement): K times the lamps and boxes over a
    street K times as long, all lamps inside it."""
    spec = importlib.util.spec_from_file_location("make_many_lamps",
                                                  SCENES / "make_many_lamps.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    out = tmp_path / "lamps3.xml"
    gen.main(["--out", str(out), "--scale", "3"])
    s = lightcuts.load_file(str(out), res=8, spp=1)
    emitters = s.emitters()
    assert len(emitters) == 3 * gen.LAMPS
    z = np.array([e.get_shape().bbox().center().z for e in emitters])
    assert z.min() > -3 * 160 and z.max() < 6 and z.min() < -2 * 160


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


@pytest.fixture(scope="module")
def linear_16():
    """Linear's image (and statistics) of the street at 16², 4,096 lights, seed 5: the
    reference of both tests below, rendered once."""
    img, lin = render({"type": "linear", "stats": True, "area_samples": 4096, "seed": 5},
                      res=16)
    return assert_nontrivial(img, min_lit=10), lin.stats


def test_threshold_zero_equals_linear(linear_16):
    ref, lin_stats = linear_16
    img, lc = render({"type": "lightcuts", "threshold": 0.0, "max_cut": 8192, "stats": True,
                      "area_samples": 4096, "seed": 5}, res=16)
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-4, atol=1e-5 * ref.max())
    assert lc.stats["shadow_rays"] == lin_stats["shadow_rays"]


def test_error_criterion_against_linear(linear_16):
    """The Lightcuts error criterion (>= 99 % of the lit pixels within 2·t of linear, mean
    below t), met since the ``rms`` rule sums every cluster of a scene with sphere emitters
    (lights facing more than 90° apart in one cluster: lightcuts/cut/refine.py). Measured at 2 %:
    16², 4,096 lights: 100 % within 2·t, mean 0.55 %, worst 2.4 %, 83 shadow rays per pixel
    (48², 16,384: 99.94 %, mean 1.0 %, 184 rays); both representatives alike. Under the
    per-cluster rule alone it was 97 % (48²: 88 %), worst 7.8 %: many occluded clusters sit
    near their bound and their errors add up."""
    common = {"area_samples": 4096, "seed": 5}
    ref, _ = linear_16
    for rep in ("random", "brightest"):
        img, lc = render({"type": "lightcuts", "threshold": 0.02, "stats": True,
                          "representative": rep, **common}, res=16)
        a, b = luminance(img), luminance(ref)
        lit = b > 0.01 * b.mean()
        rel = np.abs(a - b)[lit] / b[lit]
        assert lit.sum() > 100
        assert rel.mean() < 0.02
        assert (rel < 2 * 0.02).mean() >= 0.99, f"p99 = {np.percentile(rel, 99):.4f}"
        assert lc.stats["mean_cut_size"] < 0.25 * lc.stats["total_lights"]

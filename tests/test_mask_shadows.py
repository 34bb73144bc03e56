"""Shadow rays pass where a ``mask``'s opacity is below 1 (lightcuts/lights/visibility.py).

A masked leaf (a checkerboard opacity of 0 and 0.6 on a rectangle, black behind it) hangs
between an area light and a floor; the camera, below the leaf, sees only the floor. Mitsuba's
``path`` at full depth is the reference: its light-sampled rays stop at the leaf, and it gets
the light that passes through a BSDF-sampled pass-through, one bounce deeper, which
``max_depth`` 8 counts. Before the fix the whole rectangle cast its shadow (the frame 0.34×
path's, the blocks under the leaf 0.03×).

Statistical power: path with 4096 spp over 16² pixels puts 65,536 samples in each 4×4 block
(measured: its block means move by ≤ 2.5% between seeds at 1024 spp, so ≤ ~1.5% here); linear
and lightcuts use 4096 area samples, whose discretisation moves a block by ≤ 2%. The 6% block
tolerance is far below the 60–97% deficit of an opaque leaf, and the 2% frame tolerance below
its 66%.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.lights.visibility import ShadowRays
from scenes import T, area_rect, assert_nontrivial, diffuse, floor, ortho_down, scene


def _mask(opacity, nested=None):
    return {"type": "mask", "opacity": opacity, "bsdf": nested or diffuse((0, 0, 0))}


def _leaf_scene(integrator, spp):
    checker = {"type": "checkerboard", "color0": 0.0, "color1": 0.6,
               "to_uv": mi.ScalarTransform4f().scale([3, 3, 1])}
    leaf = {"type": "rectangle", "bsdf": _mask(checker),
            "to_world": T().translate([0, 0.9, 0]).rotate([1, 0, 0], -90).scale(0.5)}
    return scene(integrator, ortho_down(16, height=0.5, spp=spp),
                 light=area_rect(center=(0, 1.6, 0), size=0.6, radiance=(4, 4, 4)),
                 floor=floor(2.0), leaf=leaf)


@pytest.fixture(scope="module")
def path_reference():
    img = np.array(mi.render(mi.load_dict(_leaf_scene({"type": "path", "max_depth": 8}, 4096))))
    return assert_nontrivial(img, "path reference")


def _blocks(img):
    return img[..., :3].mean(-1).reshape(4, 4, 4, 4).mean((1, 3))


@pytest.mark.parametrize("integrator", ["linear", "lightcuts"])
def test_masked_leaf_shadow_matches_path(integrator, path_reference):
    d = _leaf_scene({"type": integrator, "area_samples": 4096}, 4)
    img = np.array(lightcuts.render(lightcuts.load_dict(d)))
    assert abs(img.mean() / path_reference.mean() - 1) < 0.02
    ratio = _blocks(img) / _blocks(path_reference)
    assert np.abs(ratio - 1).max() < 0.06, np.round(ratio, 3)


def test_transmittance_is_the_product_over_crossings():
    """Analytic: stacked masks of opacity 0.3 and 0.5 pass 0.7 · 0.5; an opaque sheet 0; a
    third mask beyond ``max_crossings`` = 2 blocks."""
    sheet = lambda y, bsdf: {"type": "rectangle", "bsdf": bsdf,
                             "to_world": T().translate([0, y, 0]).rotate([1, 0, 0], -90)}
    s = mi.load_dict({"type": "scene", "a": sheet(1.0, _mask(0.3)), "b": sheet(2.0, _mask(0.5)),
                      "c": sheet(3.0, _mask(0.0)), "wall": sheet(4.0, diffuse())})
    shadow = ShadowRays(s, 2)
    assert shadow.fractional
    o = mi.Point3f([0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0])
    d = mi.Vector3f(0, 1, 0)
    ray = mi.Ray3f(o, d, mi.Float([2.5, 3.5, 4.5, 0.5]), 0.0, [])
    t = shadow(ray, mi.Bool(True))
    dr.eval(t)
    assert np.allclose(np.array(t.x), [0.35, 0.0, 0.0, 1.0], atol=1e-6)
    assert np.allclose(np.array(ShadowRays(s, 8)(ray, mi.Bool(True)).x),
                       [0.35, 0.35, 0.0, 1.0], atol=1e-6)


def test_without_pass_through_surfaces_visibility_stays_boolean():
    s = lightcuts.load_dict(_leaf_scene({"type": "linear"}, 1) | {"leaf": floor(0.1)})
    assert not ShadowRays(s, 8).fractional


def test_reconstruction_refused_with_masks():
    with pytest.raises(ValueError, match="reconstruction=true is not supported in a scene "
                       "with null/mask BSDFs"):
        lightcuts.load_dict(_leaf_scene({"type": "lightcuts", "reconstruction": True}, 1))

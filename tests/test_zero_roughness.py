"""Microfacet BSDFs whose textured roughness reaches 0 are followed as deltas there, per texel
(lightcuts/materials/bounds.py, "Sharp lobes").

A checkerboard ``alpha`` of 0 and 0.3 on an aluminium ``roughconductor`` floor, an area light
whose mirror image the camera sees in the floor, nothing else: Mitsuba's ``path`` at full depth
counts the same light as the light-set integrators (the floor cannot see itself). Before the
fix the zero-roughness texels were shaded by point lights, as if glossy: dark (frame mean 0.85×
path's with lightcuts, 0.48× with stochastic lightcuts) and relMSE 2.2× path's at equal spp.

Statistical power: the reference is path at 2048 spp over 32² pixels (its relMSE against a
second seed: 8e-4); at 4 spp path's relMSE is 0.10, the integrators' 0.03 (measured; their
error is on the pixels that straddle two texels), so the bound of half path's relMSE and 3% on
the frame mean separate the fix from the old behaviour by a factor of 4 or more.
"""
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.materials.bounds import SHARP_ALPHA, SharpLobes, describe
from scenes import T, area_rect, assert_nontrivial, diffuse, perspective, rel_mse, scene


def _checker(a0=0.0, a1=0.3):
    return {"type": "checkerboard", "color0": a0, "color1": a1,
            "to_uv": mi.ScalarTransform4f().scale([4, 4, 1])}


def _mirror_scene(integrator, spp):
    floor = {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2.0),
             "bsdf": {"type": "roughconductor", "material": "Al", "distribution": "ggx",
                      "alpha": _checker()}}
    return scene(integrator, perspective(32, origin=(0, 1.5, 2.0), target=(0, 0, -0.3), spp=spp),
                 light=area_rect(center=(0, 0.6, -0.8), size=0.4, radiance=(5, 5, 5)),
                 floor=floor)


@pytest.fixture(scope="module")
def path():
    full = {"type": "path", "max_depth": -1}
    ref = np.array(mi.render(mi.load_dict(_mirror_scene(full, 2048))))
    low = np.array(mi.render(mi.load_dict(_mirror_scene(full, 4)), seed=3))
    return assert_nontrivial(ref, "path reference"), rel_mse(low, ref)


@pytest.mark.parametrize("integrator", ["linear", "lightcuts", "stochastic_lightcuts"])
def test_zero_roughness_texels_mirror_the_light(integrator, path):
    ref, path_error = path
    img = np.array(lightcuts.render(lightcuts.load_dict(_mirror_scene({"type": integrator}, 4))))
    assert abs(img.mean() / ref.mean() - 1) < 0.03
    assert rel_mse(img, ref) < 0.5 * path_error, (rel_mse(img, ref), path_error)


def test_sharp_lanes_follow_the_texture():
    """Per texel: lanes on the 0-texels of a roughdielectric's checkerboard are deltas, the
    others not; a BSDF whose roughness stays above the cut-off has no entry."""
    sheet = lambda bsdf, y: {"type": "rectangle", "bsdf": bsdf,
                             "to_world": T().translate([0, y, 0]).rotate([1, 0, 0], -90)}
    s = mi.load_dict({"type": "scene",
                      "glass": sheet({"type": "roughdielectric", "alpha": _checker()}, 1.0),
                      "metal": sheet({"type": "roughconductor", "alpha": 0.2}, 0.0)})
    sharp = SharpLobes([shape.bsdf() for shape in s.shapes()])
    assert len(sharp.entries) == 1
    texture = mi.load_dict(_checker())
    x = mi.Float(np.linspace(-0.94, 0.94, 16))  # across 8 checks
    for y, glass in ((2.0, True), (0.5, False)):
        si = s.ray_intersect(mi.Ray3f(mi.Point3f(x, y, 0.03), mi.Vector3f(0, -1, 0)))
        hit = np.array(sharp.at(si, si.is_valid()))
        if glass:
            zero_texel = np.array(texture.eval_1(si)) < SHARP_ALPHA
            assert 0 < zero_texel.sum() < 16
            assert np.array_equal(hit, zero_texel)
        else:
            assert not hit.any()


def test_bound_needs_only_the_shaded_roughness():
    """Lanes below the cut-off are never shaded, so the lobe's range starts there, not at
    Mitsuba's 1e-4: the bound near the mirror direction is (1e-4 / SHARP_ALPHA)² = 1e-2 of
    what it would be."""
    info = describe(mi.load_dict({"type": "roughconductor", "alpha": _checker()}))
    assert info.lobes[0].alpha_u == (SHARP_ALPHA, pytest.approx(0.3))
    assert info.sharp is not None


@pytest.mark.parametrize("bsdf,match", [
    ({"type": "roughplastic", "alpha": 0.0}, "roughplastic with alpha < 0.001 is a mirror coat"),
    ({"type": "blendbsdf", "weight": 0.5, "a": diffuse(),
      "b": {"type": "roughconductor", "alpha": _checker()}},
     "roughconductor whose roughness reaches 0 < 0.001 .* inside a blendbsdf"),
])
def test_unsupported_sharp_lobes_are_refused(bsdf, match):
    d = scene({"type": "lightcuts"}, perspective(8), light=area_rect(),
              floor={"type": "rectangle", "bsdf": bsdf})
    with pytest.raises(ValueError, match=match):
        lightcuts.render(lightcuts.load_dict(d))

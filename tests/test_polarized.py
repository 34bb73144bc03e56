"""Mitsuba's polarizing BSDFs in RGB variants, which evaluate them unpolarized (Mitsuba 3.9):

- ``pplastic``: spec·F(wi·h)·D·G / (4 cos θi) + ρ (1 − F(θi)) (1 − F(θo)) cos θo / π, bounded
  as ``roughplastic`` (a Fresnel-weighted microfacet lobe and the measured diffuse term);
- ``polarizer``, ``circular`` (½ · transmittance) and ``retarder`` (the transmittance): pure
  pass-throughs, crossed by camera paths and shadow rays.

Statistical power: the references are Mitsuba's at 1024 spp (``direct``; ``path`` at full
depth for the pass-through, whose light it gets through a BSDF-sampled crossing) over 16²
pixels, 16,384 samples per 4×4 block: path's block means move by ≤ 2.5% at 1024 spp (measured
on the masked-leaf scene of test_mask_shadows.py); the integrators use 4096 area samples. A
polarizer rendered opaque (the old refusal aside) would be 0.34× path, an unbounded pplastic
lobe refused; the tolerances are 2% (frame) and 6% (blocks).
"""
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.lights.visibility import ShadowRays
from scenes import T, area_rect, assert_nontrivial, floor, ortho_down, perspective, scene


def _blocks(img):
    return img[..., :3].mean(-1).reshape(4, 4, 4, 4).mean((1, 3))


def _close(img, ref):
    assert abs(img.mean() / ref.mean() - 1) < 0.02, img.mean() / ref.mean()
    lit = _blocks(ref) > 0.02 * _blocks(ref).max()  # the sky above the floor's edge is black
    assert lit.sum() >= 12
    ratio = _blocks(img)[lit] / _blocks(ref)[lit]
    assert np.abs(ratio - 1).max() < 0.06, np.round(ratio, 3)


def _pplastic_scene(integrator, spp):
    bsdf = {"type": "pplastic", "alpha": 0.15, "diffuse_reflectance":
            {"type": "rgb", "value": [0.3, 0.1, 0.05]}}
    return scene(integrator, perspective(16, origin=(0, 1.2, 2.0), target=(0, 0, -0.2), spp=spp),
                 light=area_rect(center=(0, 0.8, -0.8), size=0.3, radiance=(6, 6, 6)),
                 floor=floor(2.0, bsdf))


def _polarizer_scene(integrator, spp):
    sheet = {"type": "rectangle", "bsdf": {"type": "polarizer", "transmittance": 0.8},
             "to_world": T().translate([0.3, 0.9, 0]).rotate([1, 0, 0], -90).scale(0.5)}
    return scene(integrator, ortho_down(16, height=0.5, spp=spp),
                 light=area_rect(center=(0, 1.6, 0), size=0.6, radiance=(4, 4, 4)),
                 floor=floor(2.0), sheet=sheet)


@pytest.mark.parametrize("integrator", ["linear", "lightcuts"])
def test_pplastic_matches_direct(integrator):
    # The lamp itself is hidden: at 4 spp its edge pixels' coverage would dominate the error.
    ref = np.array(mi.render(mi.load_dict(_pplastic_scene({"type": "direct",
                                                           "hide_emitters": True}, 1024))))
    assert_nontrivial(ref, "direct reference")
    d = _pplastic_scene({"type": integrator, "area_samples": 4096, "hide_emitters": True}, 4)
    _close(np.array(lightcuts.render(lightcuts.load_dict(d))), ref)


def test_polarizer_passes_half_the_light():
    ref = np.array(mi.render(mi.load_dict(_polarizer_scene({"type": "path", "max_depth": 8},
                                                           1024))))
    assert_nontrivial(ref, "path reference")
    for integrator in ("linear", "lightcuts"):
        d = _polarizer_scene({"type": integrator, "area_samples": 4096}, 4)
        _close(np.array(lightcuts.render(lightcuts.load_dict(d))), ref)


def test_pass_through_weights_are_mitsubas():
    """Shadow rays through a polarizer (0.8 → 0.4), a retarder (0.5) and a circular
    polarizer (0.6 → 0.3): 0.4 · 0.5 · 0.3, each the plugin's own eval_null_transmission."""
    sheet = lambda y, bsdf: {"type": "rectangle", "bsdf": bsdf,
                             "to_world": T().translate([0, y, 0]).rotate([1, 0, 0], -90)}
    s = mi.load_dict({"type": "scene",
                      "a": sheet(1.0, {"type": "polarizer", "transmittance": 0.8}),
                      "b": sheet(2.0, {"type": "retarder", "transmittance": 0.5}),
                      "c": sheet(3.0, {"type": "circular", "transmittance": 0.6})})
    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 1, 0), 4.0, 0.0, [])
    t = ShadowRays(s, 8)(ray, mi.Bool(True))
    assert np.allclose(np.array(t.x), [0.4 * 0.5 * 0.3], atol=1e-6)

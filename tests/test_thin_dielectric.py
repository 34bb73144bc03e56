"""Light paths through a ``thindielectric`` sheet: the VPLs behind it carry its transmission,
once, and none lands on it (benchmarks/support_matrix.py's ``thindielectric`` cell, where the
VPLs add nothing and the light-set integrators' difference is camera noise, rests on this)."""
import math

import numpy as np

import lightcuts
from lightcuts.lights.vpl import generate_vpls
from scenes import T, point_light

#: Mitsuba's thindielectric defaults: bk7 inside, air outside
ETA = 1.5046 / 1.000277
HEIGHT, PANE, HALF = 1.0, 0.5, 3.0  # light above a 6 × 6 floor, the pane half-way, as large


def _fresnel(cos_i, eta):
    """Unpolarized dielectric Fresnel reflectance from the outside (textbook formula)."""
    sin_t2 = (1 - cos_i ** 2) / eta ** 2
    cos_t = np.sqrt(1 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs ** 2 + rp ** 2)


def _transmitted_power(intensity, pane: bool):
    """∫ I·T(θ) dω over the floor as seen from the light (midpoint rule, 800² cells); T of a
    thin slab: 1 − R, R = r + t²r/(1 − r²) summing the inner reflections, t = 1 − r."""
    n = 800
    x = (np.arange(n) + 0.5) / n * 2 * HALF - HALF
    xx, zz = np.meshgrid(x, x)
    cos = HEIGHT / np.sqrt(xx ** 2 + zz ** 2 + HEIGHT ** 2)
    r = _fresnel(cos, ETA)
    t = 1 - (r + (1 - r) ** 2 * r / (1 - r ** 2)) if pane else 1.0
    solid_angle = cos ** 3 / HEIGHT ** 2 * (2 * HALF / n) ** 2
    return np.asarray(intensity) * float((t * solid_angle).sum())


def _scene(pane: bool):
    d = {"type": "scene",
         "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(HALF),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb",
                                                               "value": [0.5] * 3}}},
         "light": point_light((0, HEIGHT, 0), (2.0, 2.0, 2.0))}
    if pane:
        d["pane"] = {"type": "rectangle", "bsdf": {"type": "thindielectric"},
                     "to_world": T().translate([0, PANE, 0]).rotate([1, 0, 0], -90).scale(HALF)}
    return lightcuts.load_dict(d)


def test_vpls_behind_a_thin_sheet_carry_its_transmission_once():
    """20,000 paths, two hits each (the pane, then the floor). With and without the pane the
    same seed traces the same emission rays, so the ratio of the floor's VPL flux is noisy only
    by the pane's reflect-or-transmit choice (weight 1, probability R: ~0.5% sd over the ~7,000
    paths that reach the floor; measured −0.6…0.0% on seeds 3–5): within 2% of ∫ I·T dω over
    ∫ I dω, while T's 14.5% loss is 7× that away (a pane ignored, crossed twice or deposited on
    fails). Each flux alone also carries the binomial count of paths that reach the floor
    (~0.9% sd; measured −2.1…+0.8%): 4%."""
    intensity = np.array([2.0, 2.0, 2.0])
    expected = {True: _transmitted_power(intensity, pane=True),
                False: _transmitted_power(intensity, pane=False)}
    assert np.all(expected[False] - expected[True] > 7 * 0.02 * expected[True])
    flux = {}
    for pane in (True, False):
        vpls = generate_vpls(_scene(pane), 20000, max_depth=2 if pane else 1, seed=3).numpy()
        # the floor takes 4.5 of 4π sr: ~36% of the paths (with the pane ~31%)
        assert len(vpls["intensity"]) > 5000
        # every VPL on the floor (y = 0), none on the pane
        np.testing.assert_allclose(vpls["position"][:, 1], 0.0, atol=1e-4)
        # a diffuse VPL of intensity I = Φ·ρ/π: Φ = π·I/ρ
        flux[pane] = math.pi * vpls["intensity"].sum(0) / 0.5
        np.testing.assert_allclose(flux[pane], expected[pane], rtol=0.04)
    np.testing.assert_allclose(flux[True] / flux[False], expected[True] / expected[False],
                               rtol=0.02)

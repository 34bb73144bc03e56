"""Area-light samples shared by power (issue 19, item 5): three lamps of equal power and
areas 1 : 1/625 : 1/10,000 (Veach's small-and-large lamps). Shared by area, the smallest got
0.1 of 1,024 points — present in one light set in ten, then 10× too bright — and its region
was off by +126% rms over seeds (measured before the fix, the light set's irradiance against
the exact integral); shared by power with a floor, each gets a third and carries its flux
exactly.
"""
from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.lights.emitters import FLOOR_SHARE, allocate, light_set_from_scene
from lightcuts.lights.light_set import Kind
from scenes import assert_nontrivial, diffuse, ortho_down

T = mi.ScalarTransform4f
RES, HALF, HEIGHT = 16, 2.0, 0.35
#: x, half size, radiance of each lamp (equal power: radiance × (2 · half size)² = 4)
LAMPS = ((-1.0, 0.02, 2500.0), (1.0, 0.5, 4.0), (0.0, 0.005, 40000.0))


def lamp_scene(integrator, spp, lamps=LAMPS):
    d = {"type": "scene", "integrator": integrator, "sensor": ortho_down(RES, HALF, spp=spp),
         "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2),
                   "bsdf": diffuse((0.6, 0.6, 0.6))}}
    for k, (x, h, radiance) in enumerate(lamps):
        d[f"lamp{k}"] = {"type": "rectangle",
                         "to_world": T().translate([x, HEIGHT, 0]).rotate([1, 0, 0], 90).scale(h),
                         "emitter": {"type": "area", "radiance": {"type": "rgb",
                                                                  "value": [radiance] * 3}}}
    return d


def regions():
    """Per lamp, the pixels of the floor around it that the camera sees (the lamps, between
    it and the floor, hide their footprints)."""
    c = -HALF + (np.arange(RES) + 0.5) * 2 * HALF / RES
    x, z = np.meshgrid(c, c, indexing="xy")
    seen = np.ones((RES, RES), bool)
    for x0, h, _ in LAMPS:
        seen &= ~((np.abs(x - x0) < h + 0.15) & (np.abs(z) < h + 0.15))
    return [seen & (np.abs(x - x0) < 0.4) for x0, _, _ in LAMPS]


def test_equal_power_lamps_match_direct():
    """``linear`` (the exact sum over the light set) at 1,024 area samples against Mitsuba's
    ``direct``: each lamp's region within 3%. Statistical power: the reference has 1,024 spp
    (region means' relative error below 0.3%), ``linear`` 16 spp over ≥ 20 pixels a region;
    the light set's own error there is below 0.1% (8 seeds measured), where shared by area it
    was 30% (small lamp) and 126% (smallest) rms."""
    ref = np.array(lightcuts.render(lightcuts.load_dict(
        lamp_scene({"type": "direct"}, 1024))))[..., :3].mean(-1)
    assert_nontrivial(ref, "direct", min_lit=200)
    img = np.array(lightcuts.render(lightcuts.load_dict(
        lamp_scene({"type": "linear", "area_samples": 1024}, 16))))[..., :3].mean(-1)
    for k, where in enumerate(regions()):
        assert where.sum() >= 20
        assert img[where].mean() == pytest.approx(ref[where].mean(), rel=0.03), f"lamp {k}"


def test_shares_follow_power_with_a_floor():
    """Proportional to power above the floor, the floor (a quarter of an equal share, at
    least one point) below it, summing to the budget."""
    share = allocate(np.array([1.0, 1.0, 2.0]), 1000)
    np.testing.assert_allclose(share, [250, 250, 500])
    dim = allocate(np.array([1e-6, 1.0, 1.0]), 1000)
    floor = FLOOR_SHARE * 1000 / 3
    np.testing.assert_allclose(dim, [floor, (1000 - floor) / 2, (1000 - floor) / 2])
    np.testing.assert_allclose(allocate(np.array([1e-6, 1.0]), 2), [1.0, 1.0])  # one point each
    np.testing.assert_allclose(allocate(np.array([0.0, 0.0, 0.0, 0.0]), 2), [0.5] * 4)


def test_fewer_samples_than_lamps_is_exact_in_expectation():
    """With 2 samples for 3 lamps of unequal power (1 : 2 : 5) some lamp is absent from each
    set; the total flux is still right on average (300 seeds: its standard error is below 4%
    of the flux, the tolerance 4 standard errors), and the same seed gives the same set bit
    for bit."""
    lamps = ((-1.0, 0.02, 625.0), (1.0, 0.5, 2.0), (0.0, 0.005, 50000.0))
    scene = lightcuts.load_dict(lamp_scene({"type": "direct"}, 1, lamps))
    flux = sum(math.pi * r * (2 * h) ** 2 for _, h, r in lamps)
    totals = []
    for seed in range(300):
        g = light_set_from_scene(scene, area_samples=2, seed=seed).groups[Kind.COSINE]
        totals.append(math.pi * float(g.numpy()["intensity"][:, 0].astype(np.float64).sum()))
    totals = np.array(totals)
    assert totals.std() > 0.1 * flux  # sets differ: the check below has something to check
    assert abs(totals.mean() - flux) < 4 * totals.std() / math.sqrt(len(totals))
    a, b = (light_set_from_scene(scene, area_samples=2, seed=7).groups[Kind.COSINE].numpy()
            for _ in range(2))
    assert all(np.array_equal(a[k], b[k]) for k in a)

"""VPLs from environment and directional light (issue 19, item 2): light paths leave an
infinite emitter with a direction from the emitter's own importance and an origin on the
disk of the scene's bounding sphere perpendicular to it (:func:`lightcuts.lights.vpl.
emission_rays`). Mitsuba 3.9.1's ``envmap.sample_ray`` under a ``to_world`` with a rotation
puts the origins off that disk; the VPLs it gave were 1.41× too bright on the scene below
(measured before the fix; the untransformed map 0.98×).

The maps are generated here (a sky with a sun-like blob, so that a rotation moves the light)
and written with Mitsuba's ``Bitmap`` into the test's temporary folder.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.lights.vpl import generate_vpls
from scenes import assert_nontrivial, diffuse, perspective

T = mi.ScalarTransform4f
SUN = np.array([0.5, 0.7, 0.5]) / np.linalg.norm([0.5, 0.7, 0.5])
TRANSFORMS = {
    "untransformed": None,
    "rotated_translated": T().translate([3, 1, -2]).rotate([0, 1, 0], 60).rotate([1, 0, 0], 20),
}


def sky(h=32, w=64):
    v, u = (np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w
    th, ph = np.meshgrid(np.pi * v, 2 * np.pi * u, indexing="ij")
    d = np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], -1)
    sun = np.exp(40 * (d @ SUN - 1))
    return (0.3 + 0.2 * (d[..., 1:2] > 0) + 30 * sun[..., None] * [1.0, 0.9, 0.7]) \
        .astype(np.float32)


def envmap(xf, directory=None):
    """The sky as an ``envmap``: written to an EXR in ``directory`` (synchronously: an
    asynchronous write followed by a load hangs in Mitsuba 3.9.1) or handed over in memory."""
    if directory is None:
        env = {"type": "envmap", "bitmap": mi.Bitmap(sky())}
    else:
        path = directory / "sky.exr"
        mi.Bitmap(sky()).write(str(path))
        env = {"type": "envmap", "filename": str(path)}
    if xf is not None:
        env["to_world"] = xf
    return env


def room(integrator, spp, light):
    return {"type": "scene", "integrator": integrator,
            "sensor": perspective(16, origin=(0, 2.0, 3.5), target=(0, 0.3, 0), spp=spp),
            "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2),
                      "bsdf": diffuse((0.7, 0.7, 0.7))},
            "wall": {"type": "rectangle", "to_world": T().translate([0, 1, -1.5]).scale(2),
                     "bsdf": diffuse((0.6, 0.5, 0.4))},
            "ball": {"type": "sphere", "center": [0, 0.5, 0], "radius": 0.5,
                     "bsdf": diffuse((0.8, 0.8, 0.8))},
            "light": light}


def render(d, seed=0):
    return np.array(lightcuts.render(lightcuts.load_dict(d), seed=seed), np.float64)[..., :3]


def quadrants(img):
    h = img.shape[0] // 2
    return img.reshape(2, h, 2, h, 3).mean((1, 3, 4)).ravel()


@pytest.mark.parametrize("xf", list(TRANSFORMS), ids=list(TRANSFORMS))
def test_envmap_vpl_indirect_light_matches_path(xf, tmp_path):
    """One bounce of indirect light from VPLs (``vpl_max_depth`` 1, indirect only, no clamp)
    against Mitsuba's ``path``: max_depth 3 minus max_depth 2 with the same seed, which is
    the second bounce alone (the two share every random number up to it). Statistical
    power: 256 spp × 256 pixels for the reference (its frame mean's relative error measured
    below 1%), 20,000 light paths; the VPLs' frame mean within 5%, each quadrant within 15%
    (the lower ones, the floor around the ball's contact, are 5–11% dark for VPLs at any
    path count: 100,000 paths measured, transformed or not), where the bug gave +41%."""
    light = envmap(TRANSFORMS[xf], tmp_path)
    ref = render(room({"type": "path", "max_depth": 3}, 256, light)) - \
        render(room({"type": "path", "max_depth": 2}, 256, light))
    assert_nontrivial(ref, "path's second bounce", min_lit=200)
    vpl = render(room({"type": "linear", "vpls": 20000, "vpl_max_depth": 1, "clamp": 0.0,
                       "indirect_only": True, "env_samples": 1024}, 2, light))
    assert vpl.mean() == pytest.approx(ref.mean(), rel=0.05)
    np.testing.assert_allclose(quadrants(vpl), quadrants(ref), rtol=0.15)


def irradiance_up(light) -> np.ndarray:
    """E on an unoccluded upward-facing plane, ∫ L(ω) max(ω_y, 0) dω, from the emitter's own
    ``eval`` on a fine latitude-longitude grid of world directions (so it includes
    ``to_world``): the independent answer to the VPLs' power."""
    scene = lightcuts.load_dict({"type": "scene", "light": light})
    h, w = 512, 1024
    th, ph = np.meshgrid(np.pi * (np.arange(h) + 0.5) / h, 2 * np.pi * (np.arange(w) + 0.5) / w,
                         indexing="ij")
    d = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1)
    d = d.reshape(-1, 3)
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    si.wi = -mi.Vector3f(*(mi.Float(d[:, k].astype(np.float32)) for k in range(3)))
    L = np.array(scene.emitters()[0].eval(si), np.float64).reshape(3, -1).T
    dw = (np.pi / h) * (2 * np.pi / w) * np.sin(th).ravel()
    return (L * (np.maximum(d[:, 1], 0) * dw)[:, None]).sum(0)


@pytest.mark.parametrize("light", [
    envmap(TRANSFORMS["rotated_translated"]),
    {"type": "constant", "radiance": {"type": "rgb", "value": [0.8, 0.9, 1.0]}},
    {"type": "directional", "direction": [-0.4, -1, -0.3],
     "irradiance": {"type": "rgb", "value": [2.0, 1.8, 1.5]}},
], ids=["envmap_rotated_translated", "constant", "directional"])
def test_first_bounce_vpl_power_on_an_open_floor(light):
    """An unoccluded floor of area A and albedo ρ under an infinite emitter: the first-hit
    VPLs carry ρ·A·E (a cosine VPL of intensity I carries π·I). Statistical power: 40,000
    paths, of which the floor catches a fixed share (≥ 20%: its area over the bounding disk's,
    times the cosine); the relative error of the sum is below 1.5%."""
    albedo, size = 0.6, 1.0
    floor = {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(size),
             "bsdf": diffuse((albedo,) * 3)}
    scene = lightcuts.load_dict({"type": "scene", "floor": floor, "light": light})
    vpls = generate_vpls(scene, 40000, max_depth=1, seed=2).numpy()
    if light["type"] == "directional":
        d = -np.array(light["direction"]) / np.linalg.norm(light["direction"])
        e = np.array(light["irradiance"]["value"]) * d[1]
    else:
        e = irradiance_up(light)
    assert e.min() > 0
    np.testing.assert_allclose(math.pi * vpls["intensity"].sum(0), albedo * (2 * size) ** 2 * e,
                               rtol=0.04)

"""``projector`` and textured ``spot`` emitters in the light set (issue 19, item 7), refused
before ("textured spot lights are not supported", "Projector … is not supported").

Each is one SPOT light whose intensity per direction is Mitsuba's own (the emitter's
``sample_direction``: texture lookup, spot falloff, projector frustum), stored as its bound
over all directions, with a cone containing its beam (the projector's frustum's enclosing
cone): the tree bounds it as it bounds a spot, and the bound stays conservative because the
per-direction factor is at most 1 inside the cone and 0 outside it (checked directly below).
Textures are generated here (random RGB texels).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.lights.emitters import light_set_from_scene
from lightcuts.lights.light_set import Kind
from lightcuts.plugins import LIGHT_SET_INTEGRATORS
from scenes import T, assert_nontrivial, bitmap_texture, diffuse, floor, perspective

RES, BLOCK = 24, 4
TEX = np.random.default_rng(0).uniform(0.0, 2.0, (6, 8, 3)).astype(np.float32)


def projector(origin, target, fov=50, scale=0.5, filter_type="bilinear"):
    return {"type": "projector", "fov": fov, "scale": scale,
            "irradiance": bitmap_texture(TEX, filter_type),
            "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 0, 1])}


def textured_spot(origin, target, cutoff=35, beam=25):
    return {"type": "spot", "cutoff_angle": cutoff, "beam_width": beam,
            "texture": bitmap_texture(TEX), "intensity": {"type": "rgb", "value": [3, 2, 1.5]},
            "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 0, 1])}


def scene_dict(integrator, spp, **lights):
    return {"type": "scene", "integrator": integrator,
            "sensor": perspective(RES, origin=(0, 2.5, 3.0), spp=spp), "floor": floor(2.0),
            "ball": {"type": "sphere", "center": [0.2, 0.3, 0.1], "radius": 0.3,
                     "bsdf": diffuse((0.7, 0.6, 0.5))}, **lights}


LIGHTS = {"proj": projector((-0.5, 2, 0.5), (0, 0, 0)),
          "spot": textured_spot((0.8, 2, 0), (0, 0, 0))}


def blocks(img):
    b = RES // BLOCK
    return np.asarray(img, np.float64)[..., :3].reshape(b, BLOCK, b, BLOCK, 3).mean((1, 3))


@pytest.fixture(scope="module")
def reference():
    img = lightcuts.render(lightcuts.load_dict(scene_dict({"type": "direct"}, 512, **LIGHTS)))
    return assert_nontrivial(blocks(img), "direct", min_lit=20)  # of 36 blocks


@pytest.mark.parametrize("integrator", LIGHT_SET_INTEGRATORS)
def test_projector_and_textured_spot_match_direct(integrator, reference):
    """A projector (bilinear texture, 50° fov) and a textured spot over a floor and a ball,
    against Mitsuba's ``direct`` on 4 × 4-pixel blocks. Statistical power: point lights leave
    only the pixel-area noise, 16 × 16 spp per block here and 16 × 512 for the reference
    (block relative error below 2% where lit); the tolerance is 8% plus 1% of the brightest
    block, while a projector shaded as its untextured bound, or a texture mapped the wrong
    way, is off by tens of percent on the textured blocks."""
    img = lightcuts.render(lightcuts.load_dict(scene_dict({"type": integrator}, 16, **LIGHTS)))
    got = blocks(img)
    bad = np.abs(got - reference) > 0.08 * reference + 0.01 * reference.max()
    assert not bad.any(), f"{integrator}: {int(bad.any(-1).sum())} blocks off"


def test_the_bound_is_conservative():
    """For random points in front of each light: Mitsuba's I(ω) = value · d² never exceeds
    the stored intensity (per channel), and is 0 outside the stored cone — what the tree's
    spot bound assumes."""
    scene = lightcuts.load_dict(scene_dict({"type": "direct"}, 1, **LIGHTS))
    g = light_set_from_scene(scene).groups[Kind.SPOT]
    host = g.numpy()
    rng = np.random.default_rng(1)
    for k, emitter in enumerate(g.profiles):
        i = int(np.flatnonzero(np.array(g.profile) == k + 1)[0])
        p = rng.uniform(-3, 3, (20000, 3)) + host["position"][i]
        it = dr.zeros(mi.Interaction3f, len(p))
        it.p = mi.Point3f(*(mi.Float(p[:, c].astype(np.float32)) for c in range(3)))
        _, value = emitter.sample_direction(it, mi.Point2f(0.5))
        d2 = ((p - host["position"][i]) ** 2).sum(1)
        intensity = np.array(value, np.float64).reshape(3, -1).T * d2[:, None]
        assert (intensity > 0).any(axis=1).mean() > 0.02  # the check sees the beam
        assert (intensity <= host["intensity"][i] * (1 + 1e-4)).all()
        to_p = (p - host["position"][i]) / np.sqrt(d2)[:, None]
        outside = to_p @ host["axis"][i] < np.cos(host["cutoff"][i]) - 1e-5
        assert (intensity[outside] == 0).all()


def test_clusters_of_projectors_refine_to_linear():
    """Three projectors and three textured spots share one spot tree (clusters of them):
    lightcuts at threshold 0 is ``linear`` exactly, and at its default 2% within 2% of it on
    the frame and 5% on every block."""
    lights = {f"p{k}": projector((x, 2.0, z), (0.3 * x, 0, 0)) for k, (x, z) in
              enumerate(((-0.8, 0.4), (0.1, -0.6), (0.9, 0.5)))}
    lights.update({f"s{k}": textured_spot((x, 1.8, z), (0, 0, 0.2 * z)) for k, (x, z) in
                   enumerate(((-0.5, -0.5), (0.6, -0.2), (0.0, 0.8)))})
    imgs = {}
    for name, integ in (("linear", {"type": "linear"}),
                        ("exact", {"type": "lightcuts", "threshold": 0.0}),
                        ("lightcuts", {"type": "lightcuts"})):
        imgs[name] = np.array(lightcuts.render(lightcuts.load_dict(
            scene_dict(integ, 2, **lights)), seed=1))[..., :3]
    assert_nontrivial(imgs["linear"], "linear", min_lit=300)
    np.testing.assert_allclose(imgs["exact"], imgs["linear"], rtol=1e-4, atol=1e-6)
    assert imgs["lightcuts"].mean() == pytest.approx(imgs["linear"].mean(), rel=0.02)
    np.testing.assert_allclose(blocks(imgs["lightcuts"]), blocks(imgs["linear"]), rtol=0.05,
                               atol=0.01 * blocks(imgs["linear"]).max())

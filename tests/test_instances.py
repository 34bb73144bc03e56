"""Shapes inside a ``shapegroup`` drawn by ``instance`` s (issue 19, item 1), in the style of
Mitsuba's documentation: a group of a glossy sphere (``roughplastic``) and a small OBJ
tetrahedron (diffuse, written here), two instances with different transforms (rotation,
translation, scale), a diffuse floor and one rectangle area light, rendered by every
integrator of :data:`lightcuts.plugins.INTEGRATORS`.

Before: the area light's sampling called ``sample_position`` through every registered shape,
the instance included, and the light-set integrators failed at load; ``MaterialTable`` did not
know the group's BSDFs, so the instanced shapes had a zero material bound (lightcuts never
refined there: lit from one side, half black) and a zero importance for
``stochastic_lightcuts``; an unbounded BSDF inside a group escaped the refusal.

Reference: Mitsuba's ``direct`` (the light-set integrators without VPLs render direct light)
and ``path`` with ``max_depth`` 2 for ``light_tree_path``, both at 1024 spp. Statistical
power: the comparison is on 4 × 4-pixel block means of a 24² frame (16 pixels × spp samples
each, 16 spp for the point-light integrators, 128 for ``light_tree_path``); the reference's
relative standard error per block is below 1%, an integrator's below 3% on the lit blocks;
the tolerance, 12% of the block's value plus 2% of the frame's brightest block, is several
standard errors plus the light set's discretisation (4096 points on the lamp, 1024 for
``linear`` and ``ward``) and lightcuts' 2% threshold, and an instanced shape shaded with a
zero bound is off by 30–100% on its blocks (measured before the fix: see the module's commit).
"""
from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.plugins import INTEGRATORS
from scenes import assert_nontrivial, diffuse, floor, perspective

T = mi.ScalarTransform4f
RES, BLOCK = 24, 4
SPP = {"light_tree_path": 128}
LIGHTS = {"area_samples": 4096}
#: linear and ward evaluate every light at every sample: 1,024 points on the lamp for them
#: (measured: the worst block at 0.21 / 0.23 of its tolerance with 1,024 or 4,096 points, an
#: image scaled by 0.85 fails at 1.08 / 1.13 with either; 0.6 / 1.4 s -> 0.2 / 0.6 s CPU)
FEWER_LIGHTS = {"linear": {"area_samples": 1024}, "ward": {"area_samples": 1024}}


def write_tetrahedron(path):
    v = np.array([[0, 0.25, 0], [-0.2, -0.1, -0.15], [0.2, -0.1, -0.15], [0, -0.1, 0.22]])
    faces = [(1, 3, 2), (1, 2, 4), (2, 3, 4), (3, 1, 4)]  # wound outwards
    with open(path, "w") as out:
        out.writelines(f"v {x} {y} {z}\n" for x, y, z in v)
        out.writelines(f"f {a} {b} {c}\n" for a, b, c in faces)


def scene_dict(tmp_path, integrator, spp, ball_bsdf=None):
    obj = tmp_path / "tetra.obj"
    write_tetrahedron(obj)
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": perspective(RES, origin=(0, 1.6, 2.6), target=(0, 0.25, 0), spp=spp, fov=40),
        "floor": floor(2.0, diffuse((0.6, 0.6, 0.6))),
        "group": {"type": "shapegroup",
                  "ball": {"type": "sphere", "radius": 0.3,
                           "bsdf": ball_bsdf or {"type": "roughplastic", "alpha": 0.3,
                                                 "diffuse_reflectance": {
                                                     "type": "rgb", "value": [0.7, 0.3, 0.2]}}},
                  "tetra": {"type": "obj", "filename": str(obj),
                            "to_world": T().translate([0.45, -0.05, 0.1]),
                            "bsdf": diffuse((0.3, 0.6, 0.8))}},
        "left": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                 "to_world": T().translate([-0.55, 0.3, 0])},
        "right": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                  "to_world": T().translate([0.45, 0.24, 0.3]).rotate([0, 1, 0], 70)
                  .scale(0.8)},
        "lamp": {"type": "rectangle",
                 "to_world": T().translate([1.0, 1.6, 0.4]).rotate([1, 0, 0], 90).scale(0.35),
                 "emitter": {"type": "area",
                             "radiance": {"type": "rgb", "value": [12.0, 11.0, 10.0]}}},
    }


def block_means(img):
    b = RES // BLOCK
    return np.asarray(img, np.float64)[..., :3].reshape(b, BLOCK, b, BLOCK, 3).mean((1, 3))


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    d = tmp_path_factory.mktemp("instances")
    out = {}
    for name, integ in (("direct", {"type": "direct"}),
                        ("path", {"type": "path", "max_depth": 2})):
        scene = lightcuts.load_dict(scene_dict(d, integ, 1024))
        out[name] = assert_nontrivial(block_means(lightcuts.render(scene)),
                                      f"{name} reference", min_lit=30)
    return out


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_instanced_shapes_match_mitsuba(integrator, references, tmp_path):
    """Every integrator renders the instanced group's shapes (glossy sphere, OBJ) and the
    floor they shadow as Mitsuba does (tolerance: module doc)."""
    params = {"type": integrator} if integrator == "light_tree_path" else \
        {"type": integrator, **FEWER_LIGHTS.get(integrator, LIGHTS)}
    if integrator == "light_tree_path":
        params["max_depth"] = 2
    ref = references["path" if integrator == "light_tree_path" else "direct"]
    scene = lightcuts.load_dict(scene_dict(tmp_path, params, SPP.get(integrator, 16)))
    got = block_means(lightcuts.render(scene))
    tol = 0.12 * ref + 0.02 * ref.max()
    bad = np.abs(got - ref) > tol
    assert not bad.any(), (f"{integrator}: {int(bad.any(-1).sum())} of {bad.shape[0] ** 2} "
                           f"blocks off; worst relative "
                           f"{float(np.max(np.abs(got - ref) / (ref + 1e-3))):.2f}")


def test_instanced_glossy_shapes_refine_at_zero_threshold(tmp_path):
    """At threshold 0 lightcuts is the exact sum (``linear``): with the group's BSDFs in the
    material table the instanced shapes refine like any other."""
    imgs = []
    lights = {"area_samples": 1024}
    for integ in ({"type": "lightcuts", "threshold": 0.0, "max_cut": 1024, **lights},
                  {"type": "linear", **lights}):
        scene = lightcuts.load_dict(scene_dict(tmp_path, integ, 2))
        imgs.append(np.array(lightcuts.render(scene, seed=3))[..., :3])
    assert_nontrivial(imgs[1], "linear", min_lit=300)  # of 576 pixels
    np.testing.assert_allclose(imgs[0], imgs[1], rtol=2e-3, atol=1e-5)


def test_unbounded_bsdf_inside_a_shapegroup_is_refused(tmp_path):
    """Mitsuba's ``hair`` on the instanced sphere is refused like one on a plain shape."""
    scene = lightcuts.load_dict(scene_dict(tmp_path, {"type": "lightcuts", **LIGHTS}, 4,
                                           ball_bsdf={"type": "hair"}))
    with pytest.raises(ValueError, match=r"BSDF Hair has no lightcuts error bound "
                                         r"\(supported: diffuse, plastic"):
        lightcuts.render(scene)

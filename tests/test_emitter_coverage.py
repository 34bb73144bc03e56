"""The camera positions that may see an emitter (lightcuts/integrators/emitter_coverage.py), which
the emission samples alone visit: checked against brute force (every position some camera ray
of which hits emission must be listed) on awkward cameras, the fallbacks, and the images of both
integrators that use it (the expectation unchanged where emission rays skip most pixels)."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.integrators.base import SampleGrid, camera_ray
from lightcuts.integrators.emitter_coverage import emitter_boxes, emitter_positions
from scenes import T, assert_nontrivial, diffuse, perspective

RAYS = 256  # camera rays a position for the brute force


def _area(shape, rgb=(50.0, 40.0, 30.0)):
    return dict(shape, emitter={"type": "area", "radiance": {"type": "rgb", "value": list(rgb)}})


def lamps_scene(sensor, sky=False, k=1.0):
    """Sub-pixel sphere lamps, a lamp cut by the image's edge, a panel that reaches behind the
    camera through its near plane, a mesh (cube) emitter, a lamp behind the camera, a floor;
    the emitters scaled by ``k`` about the origin (the sensor is the caller's)."""
    sphere = lambda c, r: _area({"type": "sphere", "center": [k * x for x in c], "radius": k * r})
    d = {"type": "scene", "sensor": sensor,
         "floor": {"type": "rectangle", "to_world": T().scale(k).rotate([1, 0, 0], -90).scale(4),
                   "bsdf": diffuse()},
         "tiny_a": sphere([0.3, 0.8, 0], 0.012),
         "tiny_b": sphere([-0.5, 0.4, -0.8], 0.02),
         "edge": sphere([1.05, 0.5, 0.4], 0.1),
         "through": _area({"type": "rectangle", "to_world": T().scale(k).translate(
             [-0.6, 0.6, 2.5]).rotate([0, 1, 0], 90).scale([3, 0.05, 1])}),
         "cube": _area({"type": "cube", "to_world": T().scale(k).translate([0.2, 0.2, -0.4])
                        .scale(0.03)}),
         "behind": sphere([0, 1, 6], 0.3)}
    if sky:
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.1, 0.1]}}
    return d


def cameras(k=1.0):
    plain = perspective(24, origin=(0, k, 3 * k), target=(0, 0.5 * k, 0), fov=40)
    plain.update(near_clip=0.01 * k, far_clip=1e4 * k)
    odd = perspective(24, origin=(0, k, 3 * k), target=(0, 0.5 * k, 0), fov=40)
    # mirrored, off-centre, a crop window, a Gaussian film that samples its border
    odd["to_world"] = odd["to_world"] @ T().scale([-1, 1, 1])
    odd.update(principal_point_offset_x=0.1, principal_point_offset_y=-0.05, near_clip=0.05 * k,
               far_clip=1e4 * k)
    odd["film"].update(width=32, height=28, crop_offset_x=5, crop_offset_y=3, crop_width=22,
                       crop_height=20, sample_border=True, rfilter={"type": "gaussian"})
    return {"plain": plain, "odd": odd}


def listed(scene, dilate=0):
    sensor = scene.sensors()[0]
    return emitter_positions(emitter_boxes(scene), sensor, SampleGrid.of(sensor.film()), dilate)


def seen_positions(scene, sensor, grid):
    """Positions of ``grid`` one of whose RAYS camera rays hits emission."""
    n = grid.count * RAYS
    sampler = sensor.sampler().clone()
    sampler.set_sample_count(RAYS)
    sampler.set_samples_per_wavefront(RAYS)
    sampler.seed(11, n)
    index = dr.arange(mi.UInt32, n) // RAYS
    ray, _, _ = camera_ray(sensor, sampler, index, True, grid)
    si = scene.ray_intersect(ray)
    e = np.array(dr.max(si.emitter(scene).eval(si)))
    return np.unique(np.array(index)[e > 0])


@pytest.mark.parametrize("camera, k", [("plain", 1.0), ("odd", 1.0), ("plain", 1e-4),
                                       ("odd", 1e5)])
def test_every_position_that_sees_emission_is_listed(camera, k):
    """``k``: the whole scene scaled (tiny and huge scenes in float32)."""
    scene = mi.load_dict(lamps_scene(cameras(k)[camera], k=k))
    sensor = scene.sensors()[0]
    grid = SampleGrid.of(sensor.film())
    shown = listed(scene)
    seen = seen_positions(scene, sensor, grid)
    # the tiny lamps, the edge lamp, the cube, and the panel's strip: all in view
    assert len(seen) >= 20, len(seen)
    assert np.isin(seen, shown).all(), np.setdiff1d(seen, shown)
    # and not everything: the lamps are small, the one behind the camera is left out
    assert len(shown) < 0.5 * grid.count, (len(shown), grid.count)
    assert (np.diff(shown) > 0).all() and shown.max() < grid.count


def test_dilation_grows_the_set():
    scene = mi.load_dict(lamps_scene(cameras()["plain"]))
    a, b = (listed(scene, d) for d in (0, 2))
    assert np.isin(a, b).all() and len(b) > 2 * len(a)


@pytest.mark.parametrize("case", ["sky", "thinlens", "orthographic"])
def test_every_position_where_it_cannot_tell(case):
    sensor = perspective(8)
    if case == "thinlens":
        sensor.update(type="thinlens", aperture_radius=0.05, focus_distance=3.0)
    if case == "orthographic":
        sensor["type"] = "orthographic"
        del sensor["fov"]
    scene = mi.load_dict(lamps_scene(sensor, sky=case == "sky"))
    assert listed(scene) is None


def test_no_emitter_in_view_lists_nothing():
    """Only the lamp behind the camera is left."""
    d = lamps_scene(perspective(8, origin=(0, 1.0, 3.0), target=(0, 1.0, 0.0)))
    for key in ("tiny_a", "tiny_b", "edge", "through", "cube"):
        del d[key]
    assert len(listed(mi.load_dict(d))) == 0


def test_lightcuts_emission_rays_only_where_listed():
    """The stats count the rays traced: the listed positions' share of a full grid's."""
    scene = lightcuts.load_dict(lamps_scene(perspective(16, origin=(0, 1.0, 3.0),
                                                        target=(0, 0.5, 0), fov=40)))
    integ = lightcuts.load_dict({"type": "lightcuts", "emission_spp": 8, "area_samples": 64})
    img = np.array(lightcuts.render(scene, integrator=integ, spp=2))
    assert_nontrivial(img)
    assert integ.stats["emission_rays"] == 8 * len(listed(scene)) < 8 * 16 * 16 / 2


def test_light_tree_path_replays_a_moved_camera():
    """The listed positions are an input of the recorded frame: after the camera moves, a
    replay sees the lamps where they now are (the image a fresh integrator's unfrozen first
    frame gives)."""
    scene = mi.load_dict(lamps_scene(perspective(16, origin=(0, 1.0, 3.0), target=(0, 0.5, 0),
                                                 fov=40, spp=2)))
    integ = mi.load_dict({"type": "light_tree_path", "emission_spp": 16})
    for seed in (1, 2, 3):  # record, then replay
        mi.render(scene, integrator=integ, seed=seed)
    params = mi.traverse(scene.sensors()[0])
    params["to_world"] = T().look_at(origin=[0.4, 0.9, 2.5], target=[-0.2, 0.5, 0],
                                     up=[0, 1, 0])
    params.update()
    got = np.array(mi.render(scene, integrator=integ, seed=4))
    assert integ._frozen.n_recordings < 3  # a replay
    fresh = mi.load_dict({"type": "light_tree_path", "emission_spp": 16})
    want = np.array(mi.render(scene, integrator=fresh, seed=4))
    assert_nontrivial(want)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)

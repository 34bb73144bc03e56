"""Point-light sets built from Mitsuba emitters (issue: Foundation, "Point-light sets")."""
import math
import pathlib

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.lights.emitters import light_set_from_scene, ordered_emitters, sphere_directions
from lightcuts.lights.light_set import Kind
from scenes import (T, area_rect, bitmap_texture, diffuse, directional_light, envmap,
                    envmap_integral, point_light, smooth_envmap, spot_light)


def load(**content):
    return lightcuts.load_dict({"type": "scene", **content})


def test_delta_lights_map_directly():
    s = load(p=point_light((1, 2, 3), (1, 2, 3)),
             s=spot_light((0, 2, 0), (0, 0, 0), (4, 5, 6), cutoff=30, beam=20),
             d=directional_light((0, -1, 0), (2, 2, 2)))
    ls = light_set_from_scene(s)
    assert ls.counts() == {"omni": 1, "spot": 1, "directional": 1}
    omni = ls.groups[Kind.OMNI].numpy()
    np.testing.assert_allclose(omni["position"][0], [1, 2, 3])
    np.testing.assert_allclose(omni["intensity"][0], [1, 2, 3])
    spot = ls.groups[Kind.SPOT].numpy()
    np.testing.assert_allclose(spot["position"][0], [0, 2, 0], atol=1e-6)
    np.testing.assert_allclose(spot["axis"][0], [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(spot["cos_beam"][0], math.cos(math.radians(20)), rtol=1e-6)
    np.testing.assert_allclose(spot["cutoff"][0], math.radians(30), rtol=1e-6)
    d = ls.groups[Kind.DIRECTIONAL].numpy()
    np.testing.assert_allclose(d["position"][0], [0, 1, 0], atol=1e-6)  # towards the light
    np.testing.assert_allclose(d["intensity"][0], [2, 2, 2])


def area_scene():
    """Area emitters of every shape kind: rectangle, disk, sphere, mesh (cube)."""
    return load(
        rect=area_rect((0, 1.5, 0), 0.4, (5, 4, 3)),
        disk={"type": "disk", "to_world": T().translate([1, 1, 0]).scale(0.3),
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1, 2, 3]}}},
        ball={"type": "sphere", "center": [-1, 1, 0], "radius": 0.2,
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [2, 2, 2]}}},
        cube={"type": "cube", "to_world": T().translate([0, 0.5, 1]).scale([0.1, 0.2, 0.3]),
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [0.5, 1, 4]}}},
    )


def analytic_area_power(scene, emitters=None):
    """π · radiance · area summed over uniform area emitters (Lambertian emission)."""
    total = np.zeros(3)
    for e in emitters or scene.emitters():
        radiance = np.array(mi.traverse(e)["radiance.value"], np.float64).reshape(3)
        total += math.pi * radiance * float(e.get_shape().surface_area()[0])
    return total


@pytest.mark.parametrize("n", [1000, 16384])
def test_area_light_power_matches_emitters(n):
    s = area_scene()
    ls = light_set_from_scene(s, area_samples=n)
    g = ls.groups[Kind.COSINE].numpy()
    assert len(g["intensity"]) == n
    # A cosine-weighted point light of intensity I emits π·I watts.
    power = math.pi * g["intensity"].astype(np.float64).sum(0)
    np.testing.assert_allclose(power, analytic_area_power(s), rtol=0.01)
    # Samples are on the emitters and the axes are unit normals.
    np.testing.assert_allclose(np.linalg.norm(g["axis"], axis=1), 1.0, rtol=1e-5)
    # Each emitter's share follows its power, π · radiance · area (all four are above the
    # floor; systematic sampling gives the floor or the ceiling of its share), and its lights
    # carry its flux exactly.
    emitters = ordered_emitters(s)
    flux = np.array([analytic_area_power(s, [e]) for e in emitters])
    y = flux.mean(1)  # Mitsuba's Texture.mean: the mean over the colour channels
    share = n * y / y.sum()
    counts = np.bincount(g["emitter"], minlength=4)
    assert np.all(np.abs(counts - share) < 1.0)
    for k in range(4):
        np.testing.assert_allclose(math.pi * g["intensity"][g["emitter"] == k].sum(0), flux[k],
                                   rtol=1e-4)


def test_textured_area_light_keeps_its_texture():
    rng = np.random.default_rng(3)
    tex = rng.uniform(0.0, 10.0, (16, 16, 3)).astype(np.float32)
    s = load(light=area_rect((0, 1, 0), 0.5, texture=bitmap_texture(tex)))
    ls = light_set_from_scene(s, area_samples=20000)
    g = ls.groups[Kind.COSINE].numpy()
    area = 1.0  # a rectangle scaled by 0.5 spans 1 × 1
    expected = math.pi * area * tex.reshape(-1, 3).mean(0)
    np.testing.assert_allclose(math.pi * g["intensity"].sum(0), expected, rtol=0.01)
    # The per-light radiance varies like the texture (not a constant).
    per_light = g["intensity"] * 20000 / area
    assert per_light.std(0).min() > 1.0


def test_envmap_directions_integrate_the_map():
    data = smooth_envmap()
    s = load(env=envmap(data, scale=2.0))
    ls = light_set_from_scene(s, env_samples=16384)
    g = ls.groups[Kind.DIRECTIONAL].numpy()
    np.testing.assert_allclose(g["intensity"].astype(np.float64).sum(0),
                               envmap_integral(data, 2.0), rtol=0.01)
    np.testing.assert_allclose(np.linalg.norm(g["position"], axis=1), 1.0, rtol=1e-5)


def test_constant_environment_is_exact():
    s = load(env={"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 1.0, 2.0]}})
    g = light_set_from_scene(s, env_samples=1000).groups[Kind.DIRECTIONAL].numpy()
    np.testing.assert_allclose(g["intensity"].sum(0), 4 * math.pi * np.array([0.5, 1, 2]),
                               rtol=1e-4)


def test_sphere_directions_are_stratified():
    d = sphere_directions(4096, np.random.default_rng(0))
    # Equal-area strata: every octant holds 1/8 of the directions (±2%), unlike i.i.d.
    octant = (d[:, 0] > 0) * 4 + (d[:, 1] > 0) * 2 + (d[:, 2] > 0)
    np.testing.assert_allclose(np.bincount(octant, minlength=8), 512, rtol=0.02)
    np.testing.assert_allclose(d.mean(0), 0.0, atol=2e-3)


def test_same_seed_same_set_bit_for_bit():
    s = area_scene()
    a = light_set_from_scene(s, area_samples=500, seed=7).groups[Kind.COSINE].numpy()
    b = light_set_from_scene(s, area_samples=500, seed=7).groups[Kind.COSINE].numpy()
    c = light_set_from_scene(s, area_samples=500, seed=8).groups[Kind.COSINE].numpy()
    for key in a:
        assert a[key].tobytes() == b[key].tobytes()
    assert not np.array_equal(a["position"], c["position"])


def test_unknown_emitter_is_refused_by_name():
    s = load(lamp={"type": "rectangle", "emitter": {"type": "directionalarea"}})
    with pytest.raises(ValueError, match="DirectionalArea"):
        light_set_from_scene(s)


def test_scene_without_emitters_is_refused():
    s = load(floor={"type": "rectangle", "bsdf": diffuse()})
    with pytest.raises(ValueError, match="no emitters"):
        light_set_from_scene(s)


@pytest.mark.parametrize("key,value", [("area_samples", 0), ("area_samples", -5),
                                       ("env_samples", 0), ("env_samples", -1)])
def test_bad_counts_name_the_parameter(key, value):
    with pytest.raises(ValueError, match=key):
        lightcuts.load_dict({"type": "linear", key: value})
    with pytest.raises(ValueError, match=key):
        light_set_from_scene(area_scene(), **{key: value})


def test_light_set_is_the_same_in_another_process(tmp_path):
    """Reproducible across processes, not only within one (Mitsuba's emitter order is not):
    two fresh processes and this one (which loads the scene afresh too) give one hash."""
    import contextlib
    import io
    import subprocess
    import sys

    scene = str(pathlib.Path(__file__).parents[1] / "scenes" / "many_lights.xml")
    code = ("import hashlib, lightcuts, mitsuba as mi; from lightcuts.lights.emitters import "
            "light_set_from_scene; s = mi.load_file(%r); g = light_set_from_scene(s, 2000)"
            ".groups; print(hashlib.sha1(b''.join(v.tobytes() for k in g for v in "
            "g[k].numpy().values())).hexdigest())" % scene)
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True).stdout.strip() for _ in range(2)]
    here = io.StringIO()
    with contextlib.redirect_stdout(here):
        exec(code, {})
    runs.append(here.getvalue().strip())
    assert len(runs[0]) == 40 and len(set(runs)) == 1, runs


def test_every_area_light_lies_on_its_own_emitter_and_carries_its_radiance():
    """Each light of the set, sampled for all area emitters in one pass, against its source:
    a ray cast back along its axis from just in front of it hits that emitter's shape (and no
    other) at the light, with the light's axis as the normal, and its intensity × N / total
    area is that emitter's radiance × area / its count of lights (four shapes, four
    radiances)."""
    import drjit as dr

    s, n, delta = area_scene(), 4000, 1e-3
    g = light_set_from_scene(s, area_samples=n).groups[Kind.COSINE].numpy()
    emitters = ordered_emitters(s)
    area = np.array([float(e.get_shape().surface_area()[0]) for e in emitters])
    radiance = np.array([np.array(mi.traverse(e)["radiance.value"], np.float64).reshape(3)
                         for e in emitters])
    count = np.bincount(g["emitter"], minlength=len(emitters))
    np.testing.assert_allclose(g["intensity"] * (count / area)[g["emitter"], None],
                               radiance[g["emitter"]], rtol=1e-5)
    origin, direction = g["position"] + delta * g["axis"], -g["axis"]
    si = s.ray_intersect(mi.Ray3f(mi.Point3f(*origin.T), mi.Vector3f(*direction.T)))
    def shape_id(shape):
        return np.array(dr.reinterpret_array(mi.UInt32, shape))

    own = np.concatenate([shape_id(mi.ShapePtr(e.get_shape())) for e in emitters])
    np.testing.assert_array_equal(shape_id(si.shape), own[g["emitter"]])
    np.testing.assert_allclose(np.array(si.t), delta, atol=1e-5)
    np.testing.assert_allclose(np.array(si.n).T, g["axis"], atol=1e-4)

"""Numerical stability on stiff and extreme cases, and clear errors on bad input (issue:
Numerical stability). Every case: no NaN or Inf in any output channel, no crash, no hang, and
agreement with the linear integrator where that is defined."""
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts import memory
from lightcuts.cut.refine import Refiner, refine
from lightcuts.tree.forest import LightForest
from lightcuts.lights.light_set import Kind, LightSet, PointLights
from lightcuts.materials.bounds import MaterialTable
from scenes import T, area_rect, assert_nontrivial, diffuse, envmap, floor, objects_on_floor, \
    ortho_down, perspective, point_light, scene, smooth_envmap

ROOT = pathlib.Path(__file__).parents[1]


def lum_errors(img, ref):
    y = lambda a: a[..., :3] @ np.array([0.212671, 0.715160, 0.072169])
    a, b = y(img), y(ref)
    lit = b > 0.01 * max(b.mean(), 1e-30)
    return np.abs(a - b)[lit] / b[lit]


def render_both(d, lights=None, lc=None, lin=None, spp=None):
    """Renders the scene dict with linear and lightcuts (optionally with a given light set)."""
    s = lightcuts.load_dict(d)
    out = []
    for params in ({"type": "linear", "stats": True, **(lin or {})},
                   {"type": "lightcuts", "stats": True, **(lc or {})}):
        integ = lightcuts.load_dict(params)
        if lights is not None:
            integ.use_lights(s, lights)
        img = np.array(lightcuts.render(s, integrator=integ, spp=spp or 0))
        assert np.isfinite(img).all(), params["type"]
        out.append((img, integ))
    return out


def assert_criterion(img, ref, threshold=0.02, mean_factor=1.0, tail_factor=4.0,
                     min_lit=0.1):
    """Agreement with linear: mean relative error below the threshold, 99% of the pixels
    within 4× the threshold. (The per-cluster criterion bounds each cluster's error by
    threshold × total; where hundreds of comparable clusters form a cut — unstructured light
    clouds, VPLs — their errors add up to a 99th percentile of ~3× the threshold, measured.)
    The reference must be worth comparing with: lit and not constant, and the compared (lit)
    pixels at least ``min_lit`` of the image — an all-black or all-flat regression of both
    integrators fails here instead of passing on no pixels."""
    assert_nontrivial(ref, "linear reference")
    rel = lum_errors(img, ref)
    assert rel.size >= min_lit * ref[..., 0].size, \
        f"only {rel.size} of {ref[..., 0].size} pixels lit in the reference"
    assert rel.mean() < mean_factor * threshold, rel.mean()
    assert (rel < tail_factor * threshold).mean() >= 0.99, np.percentile(rel, 99)


def light_set(kind, pos, intensity, axis=None, **spot):
    g = PointLights.from_numpy(kind, pos, intensity, axis, **spot)
    return LightSet({kind: g}, ["test"], (np.full(3, -2.0), np.full(3, 2.0)))


def floor_scene(res=24, spp=1):
    return scene({"type": "linear"}, ortho_down(res, spp=spp), floor=floor(1.0))


# -- geometry and light extremes ----------------------------------------------------------

def test_shading_point_exactly_on_a_light():
    """Lights exactly at the shading points: G is taken as 0 there (no direction), the bound is
    infinite (refine), and nothing becomes NaN."""
    s = lightcuts.load_dict(floor_scene())
    pts = np.array([[0.1, 0.0, 0.2], [0.1, 0.0, 0.2], [-0.3, 0.0, 0.4]], np.float32)
    rng = np.random.default_rng(0)
    pos = np.concatenate([pts, rng.uniform(-1, 1, (61, 3)) * [1, 0, 1] + [0, 0.3, 0]])
    ls = light_set(Kind.OMNI, pos, np.ones((len(pos), 3)))
    forest = LightForest(ls)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.r_[pts[:, k], 0.5]) for k in range(3)]) +
                   mi.Vector3f(0, 1, 0), mi.Vector3f(0, -1, 0))
    si = s.ray_intersect(ray)
    si.p = mi.Point3f(*[mi.Float(np.r_[pts[:, k], 0.5]) for k in range(3)])
    active = si.is_valid()
    bsdf = si.bsdf()
    refiner = Refiner(s, forest, si, bsdf, MaterialTable(s).at(si, bsdf, active))
    res = refine(refiner, active, mi.Float(0.02), 1000)
    L = np.array(res.L)
    assert np.isfinite(L).all() and (L >= 0).all()
    assert np.isfinite(np.array(refiner.bound(dr.full(mi.UInt32, forest.roots[0], 4), active))
                       ).sum() < 4  # the root's box contains the points: infinite bound


def test_shading_points_inside_cluster_boxes_and_lights_behind():
    """Omni lights spread above and below the floor: the floor points lie inside the root's box
    (infinite bounds → refinement), half the lights are behind the one-sided surface."""
    rng = np.random.default_rng(1)
    pos = rng.uniform(-1, 1, (3000, 3)) * [1.2, 0.6, 1.2]
    ls = light_set(Kind.OMNI, pos, rng.uniform(0, 1e-3, (3000, 3)))
    (ref, _), (img, lc) = render_both(floor_scene(), ls)
    assert_criterion(img, ref)


def test_grazing_angles():
    d = scene({"type": "linear"}, perspective(24, origin=(0, 0.02, 3.0), target=(0, 0, 0)),
              floor=floor(3.0), light=point_light((0.0, 0.05, -1.0), (5, 5, 5)),
              area=area_rect((0.5, 0.03, 0.5), 0.3, (3, 3, 3)))
    (ref, _), (img, _) = render_both(d)
    assert_criterion(img, ref)


def test_coincident_lights_and_single_light():
    pos = np.tile([[0.2, 0.8, 0.1]], (500, 1))
    (ref, _), (img, lc) = render_both(floor_scene(), light_set(Kind.OMNI, pos, np.ones((500, 3))))
    assert_criterion(img, ref)
    assert lc.stats["mean_cut_size"] < 5  # one point: the root's estimate is exact
    (ref, _), (img, _) = render_both(floor_scene(), light_set(Kind.OMNI, pos[:1], [[1, 1, 1]]))
    assert_nontrivial(ref)
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-5)


@pytest.mark.parametrize("normals", ["equal", "opposite", "sphere"])
def test_cone_extremes(normals):
    rng = np.random.default_rng(2)
    n = 2000
    pos = rng.uniform(-1, 1, (n, 3)) * [1, 0.2, 1] + [0, 0.8, 0]
    if normals == "equal":
        axis = np.tile([0.0, -1.0, 0.0], (n, 1))
    elif normals == "opposite":
        axis = np.tile([0.0, -1.0, 0.0], (n, 1)) * np.where(rng.uniform(size=n) < 0.5, 1, -1)[:, None]
    else:
        axis = rng.normal(size=(n, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    (ref, _), (img, _) = render_both(floor_scene(), light_set(Kind.COSINE, pos,
                                                              np.full((n, 3), 1e-3), axis))
    if normals == "sphere":
        # The stiffest case for representative estimates: a cluster's lights face every way,
        # so its representative sees either nothing or the whole cluster's worth, and
        # stopping when the running estimate is high biases upwards (+2.3% at 2%, +0.6% at
        # 0.2%, +0.01% at 0.05%: it vanishes with the threshold). Measured: mean 3.3%,
        # 99th percentile 7.9%.
        assert_criterion(img, ref, mean_factor=2.0, tail_factor=5.0)
    else:
        assert_criterion(img, ref)


def test_two_million_lights():
    """2M area lights on the Cornell box (tiny image): builds, renders, agrees with linear.
    4² pixels: the tree build is the point (about 85% of the time at 4², 13 s on the 2-core
    machine under load); linear's 2M shadow rays a pixel are the rest (8² cost 8 s more).
    Lightcuts gets linear's light set (the same lights; sampling 2M of them costs 1.4 s)."""
    s = lightcuts.load_file(str(ROOT / "scenes" / "cornell_box.xml"), res=4, spp=1)
    params = {"area_samples": 2_000_000}
    lin = lightcuts.load_dict({"type": "linear", **params})
    lc = lightcuts.load_dict({"type": "lightcuts", "stats": True, **params})
    ref = np.array(lightcuts.render(s, integrator=lin))
    lc.use_lights(s, lin.light_set(s))
    img = np.array(lightcuts.render(s, integrator=lc))
    assert np.isfinite(img).all()
    assert lc.stats["total_lights"] == 2_000_000
    assert_nontrivial(ref)
    rel = lum_errors(img, ref)
    assert rel.size >= 0.5 * ref[..., 0].size  # the box's walls fill the image
    assert rel.mean() < 0.02


def scaled_scene(scale, integrator):
    t = T().scale(scale)
    return {"type": "scene", "integrator": integrator,
            "sensor": {"type": "perspective", "fov": 45, "near_clip": 1e-2 * scale,
                       "far_clip": 1e3 * scale,
                       "to_world": T().look_at(origin=[0, 2.5 * scale, 4.0 * scale],
                                               target=[0, 0, 0], up=[0, 1, 0]),
                       "sampler": {"type": "independent", "sample_count": 1},
                       "film": {"type": "hdrfilm", "width": 24, "height": 24,
                                "rfilter": {"type": "box"}}},
            "floor": {"type": "rectangle", "to_world": t @ T().rotate([1, 0, 0], -90).scale(2.0),
                      "bsdf": diffuse()},
            "cube": {"type": "cube", "to_world": t @ T().translate([-0.4, 0.3, 0]).scale(0.3),
                     "bsdf": diffuse((0.7, 0.3, 0.2))},
            "light": {"type": "rectangle", "to_world": t @ T().translate([0.2, 1.6, 0.1])
                      .rotate([1, 0, 0], 90).scale(0.4),
                      "emitter": {"type": "area", "radiance": {"type": "rgb",
                                                               "value": [6, 5, 4]}}}}


@pytest.mark.parametrize("scale", [1e-4, 1e4])
def test_scene_scale(scale):
    """Radiance is scale-invariant for area lights: the image at scale 1e±4 equals scale 1."""
    params = {"type": "lightcuts", "area_samples": 4096, "hide_emitters": True}
    one = assert_nontrivial(np.array(lightcuts.render(lightcuts.load_dict(
        scaled_scene(1.0, params)))), "the scale-1 image")
    other = np.array(lightcuts.render(lightcuts.load_dict(scaled_scene(scale, params))))
    assert np.isfinite(other).all()
    lin = np.array(lightcuts.render(lightcuts.load_dict(
        scaled_scene(scale, {**params, "type": "linear"}))))
    assert_criterion(other, lin)
    # Self-intersection offsets differ with scale; the shading agrees where geometry is flat.
    rel = lum_errors(other, one)
    assert np.median(rel) < 0.01 and rel.mean() < 0.05


def test_intensities_from_1e_minus8_to_1e8():
    rng = np.random.default_rng(3)
    n = 4000
    pos = rng.uniform(-1, 1, (n, 3)) * [1, 0.3, 1] + [0, 1.0, 0]
    inten = 10.0 ** rng.uniform(-8, 8, n)
    (ref, _), (img, _) = render_both(floor_scene(), light_set(Kind.OMNI, pos,
                                                              np.repeat(inten[:, None], 3, 1)))
    assert_criterion(img, ref)


@pytest.mark.parametrize("clamp", [0.0, 0.01])
def test_vpls_very_close_to_the_receiver(clamp):
    """VPLs 1e-6 above the floor facing it: 1/d² spikes of ~1e12, finite; lightcuts at
    threshold 0 equals linear; clamping bounds every leaf VPL to ``clamp`` × the total."""
    rng = np.random.default_rng(4)
    n = 500
    pos = np.column_stack([rng.uniform(-1, 1, n), np.full(n, 1e-6), rng.uniform(-1, 1, n)])
    axis = np.tile([0.0, -1.0, 0.0], (n, 1))
    ls = light_set(Kind.VPL, pos, np.full((n, 3), 1e-3), axis)
    exact = {"threshold": 0.0, "max_cut": 4096, "clamp": clamp}
    (ref, _), (img, _) = render_both(floor_scene(), ls, lc=exact, lin={"clamp": clamp})
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 2)
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=2e-4, atol=1e-6)
    (ref, _), (img, _) = render_both(floor_scene(), ls, lc={"clamp": clamp}, lin={"clamp": clamp})
    assert np.isfinite(img).all()


def test_fully_shadowed_region_stops_at_max_cut():
    """A floor under an opaque roof, the lights above it: nothing reaches the floor, the relative
    criterion can never be met, and refinement stops at max_cut with bounded cost."""
    d = scene({"type": "linear"}, ortho_down(16, height=0.5), floor=floor(1.0),
              roof={"type": "rectangle", "to_world": T().translate([0, 1.0, 0])
                    .rotate([1, 0, 0], 90).scale(3.0), "bsdf": diffuse()})
    rng = np.random.default_rng(5)
    pos = rng.uniform(-1, 1, (5000, 3)) * [1, 0.2, 1] + [0, 2.0, 0]
    ls = light_set(Kind.OMNI, pos, np.ones((5000, 3)))
    d["sensor"]["to_world"] = T().look_at(origin=[0, 0.5, 0], target=[0, 0, 0], up=[0, 0, -1])
    (ref, _), (img, lc) = render_both(d, ls, lc={"max_cut": 300})
    assert ref[..., :3].max() == 0 and img[..., :3].max() == 0
    # Black because refinement ran to the limit (the bound stays > 0 = the estimate), not
    # because nothing was evaluated: every floor pixel's cut reaches max_cut.
    assert lc.stats["max_cut_size"] == 300
    assert lc.stats["mean_shadow_rays"] <= 300


# -- data extremes ------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_bad_envmap_values_are_rejected(bad):
    data = smooth_envmap()
    data[5, 7, 1] = bad
    s = lightcuts.load_dict(scene({"type": "lightcuts"}, perspective(8), env=envmap(data),
                                  floor=floor()))
    with pytest.raises(ValueError, match="NaN, infinite or negative"):
        lightcuts.render(s)


def test_bad_emitter_texture_is_rejected():
    tex = np.ones((8, 8, 3), np.float32)
    tex[2, 3] = np.nan
    rad = {"type": "bitmap", "bitmap": mi.Bitmap(tex), "raw": True, "filter_type": "nearest"}
    s = lightcuts.load_dict(scene({"type": "lightcuts"}, perspective(8), floor=floor(),
                                  light=area_rect(texture=rad, size=1.0)))
    with pytest.raises(ValueError, match="NaN, infinite or negative"):
        lightcuts.render(s)


def test_zero_area_triangles_in_an_area_emitter():
    """A mesh emitter with a degenerate (all vertices equal) and a collinear triangle: area
    sampling never picks them (probability ∝ area), so no NaN normal enters the light set."""
    v = np.array([[-0.3, 1.5, -0.3], [0.3, 1.5, -0.3], [0.3, 1.5, 0.3],
                  [0.0, 1.5, 0.0], [0.05, 1.5, 0.05], [0.1, 1.5, 0.1]], np.float32)
    mesh = {"type": "obj", "filename": str(_write_obj(v, [[0, 1, 2], [3, 4, 5], [3, 3, 3]])),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 5, 5]}}}
    d = scene({"type": "linear"}, perspective(16), floor=floor(), light=mesh)
    (ref, _), (img, _) = render_both(d)
    assert_criterion(img, ref)


def _write_obj(v, faces):
    import tempfile

    path = pathlib.Path(tempfile.mkdtemp()) / "degenerate.obj"
    lines = [f"v {a} {b} {c}" for a, b, c in v] + [f"f {i + 1} {j + 1} {k + 1}"
                                                   for i, j, k in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("params", [{"threshold": 1.0}, {"threshold": 5.0}, {"max_cut": 1}])
def test_coarse_settings_stay_finite(params):
    d = scene({"type": "linear"}, perspective(16), light=area_rect(), **objects_on_floor())
    (ref, _), (img, lc) = render_both(d, lc=params)
    assert_nontrivial(ref)
    assert_nontrivial(img, "lightcuts image")
    # Coarse, not wrong: a cut of representatives keeps the image's brightness roughly.
    assert 0.5 < img[..., :3].mean() / ref[..., :3].mean() < 2.0
    if "max_cut" in params:
        assert lc.stats["max_cut_size"] == 1


def test_max_cut_smaller_than_the_number_of_trees():
    s = lightcuts.load_file(str(ROOT / "scenes" / "point_spot_directional.xml"), res=16, spp=1)
    lc = lightcuts.load_dict({"type": "lightcuts", "max_cut": 1, "stats": True})
    lin = lightcuts.load_dict({"type": "linear"})
    img = np.array(lightcuts.render(s, integrator=lc))
    ref = assert_nontrivial(np.array(lightcuts.render(s, integrator=lin)))
    assert lc.stats["max_cut_size"] == 3  # one root per kind: the cut cannot be smaller
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-5, atol=1e-6)


# -- resource extremes --------------------------------------------------------------------

def test_batch_shrinks_to_the_memory_available(monkeypatch):
    # As if a sample took 1/128 of the available memory: half of it holds 64 samples. The
    # available memory is fixed too: other processes change the machine's between two
    # readings.
    monkeypatch.setattr(memory, "available_bytes", lambda: 1 << 30)
    monkeypatch.setattr(memory, "BYTES_PER_SAMPLE", (1 << 30) // 128)
    d = scene({"type": "lightcuts", "batch_size": 1 << 20, "area_samples": 256},
              perspective(16, spp=4), light=area_rect(), **objects_on_floor())
    s = lightcuts.load_dict(d)
    img = np.array(lightcuts.render(s))
    assert 4 <= s.integrator().batch_used <= 64
    assert np.isfinite(img).all()


def test_light_set_too_large_is_refused_with_the_memory_it_needs(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 1 << 30)
    s = lightcuts.load_file(str(ROOT / "scenes" / "cornell_box.xml"), res=8)
    integ = lightcuts.load_dict({"type": "lightcuts", "area_samples": 50_000_000})
    with pytest.raises(MemoryError, match="GiB"):
        lightcuts.render(s, integrator=integ)


# -- parameters ---------------------------------------------------------------------------

BAD = [("threshold", -0.1), ("threshold", float("nan")), ("max_cut", 0), ("max_cut", 10**6),
       ("representative", "median"), ("clamp", 1.5), ("clamp", -0.1), ("vpls", -1),
       ("vpl_max_depth", 0), ("atten_a", -1.0), ("atten_c", float("inf")), ("batch_size", 0),
       ("area_samples", 0), ("env_samples", 1 << 30), ("seed", -1), ("max_depth", 0),
       ("threshold_map", "/no/such/map.exr"), ("hide_emitters", "yes"), ("stats", 2)]


@pytest.mark.parametrize("name,value", BAD, ids=[f"{n}={v}" for n, v in BAD])
def test_every_parameter_is_validated_at_load(name, value):
    with pytest.raises((ValueError, FileNotFoundError), match=name):
        lightcuts.load_dict({"type": "lightcuts", name: value})


@pytest.mark.parametrize("name,value", [("visibility_estimate", 1.5), ("sorted_lights", 0),
                                        ("threshold", -1.0)])
def test_ward_parameters_are_validated(name, value):
    with pytest.raises(ValueError, match=name):
        lightcuts.load_dict({"type": "ward", name: value})

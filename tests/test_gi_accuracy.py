"""Lightcuts with VPLs meets the Lightcuts error criterion against ``linear`` with the same
lights (issue: Lightcuts error criterion with VPLs): ≥ 99% of the lit pixels within
2 × threshold, mean relative error below the threshold, for both representatives, with and
without attenuation, two VPL kinds and per-pixel thresholds; the stopping rule itself against
a direct heapq implementation (docs/refinement.md)."""
import heapq
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.cut.refine import RMS_FACTOR, Refiner, refine
from lightcuts.tree.forest import LightForest
from lightcuts.lights.light_set import Kind, LightSet, PointLights
from lightcuts.materials.bounds import MaterialTable
from lightcuts.lights.evaluate import Attenuation, sample_any
from scenes import assert_nontrivial, floor, ortho_down, scene

ROOT = pathlib.Path(__file__).resolve().parents[1]
CORNELL = str(ROOT / "scenes" / "cornell_box.xml")
RES = 48
PATHS = 3000
ATTEN = {"none": {}, "a0.5c4": {"atten_a": 0.5, "atten_c": 4.0}}
Y = np.array([0.212671, 0.715160, 0.072169])


def lit_errors(img, ref, thresholds=None):
    """Relative luminance errors over the lit pixels (above 1% of the mean), and their
    thresholds when a per-pixel map is given; the reference must be lit and not constant,
    and the lit pixels at least half of the image (the box's walls fill it)."""
    assert_nontrivial(ref, "linear reference")
    a, b = img[..., :3] @ Y, ref[..., :3] @ Y
    lit = b > 0.01 * b.mean()
    assert lit.mean() >= 0.5, f"only {lit.mean():.1%} of the reference's pixels lit"
    rel = np.abs(a - b)[lit] / b[lit]
    return rel if thresholds is None else (rel, thresholds[lit])


@pytest.fixture(scope="module")
def cornell():
    return lightcuts.load_file(CORNELL, res=RES, spp=1)


@pytest.fixture(scope="module")
def references(cornell):
    """Per attenuation: the linear image and its light set (the same VPLs for every run)."""
    out = {}

    def get(atten):
        if atten not in out:
            lin = lightcuts.load_dict({"type": "linear", "vpls": PATHS, "indirect_only": True,
                                       **ATTEN[atten]})
            out[atten] = (np.array(lightcuts.render(cornell, integrator=lin)),
                          lin.light_set(cornell))
        return out[atten]
    return get


def lightcuts_image(scene, lights, tmap=None, **params):
    lc = lightcuts.load_dict({"type": "lightcuts", "vpls": PATHS, "indirect_only": True,
                              "stats": True, **params})
    lc.use_lights(scene, lights)
    if tmap is not None:
        lc.set_threshold_map(tmap)
    return np.array(lightcuts.render(scene, integrator=lc)), lc


def assert_criterion(rel, threshold):
    assert (rel <= 2 * threshold).mean() >= 0.99, f"p99 {np.percentile(rel, 99) / threshold:.2f} t"
    assert rel.mean() < threshold


@pytest.mark.parametrize("atten", list(ATTEN))
@pytest.mark.parametrize("representative", ["random", "brightest"])
def test_gi_meets_the_criterion_and_its_error_falls_with_the_threshold(
        cornell, references, representative, atten):
    ref, lights = references(atten)
    means = {}
    for t in (0.01, 0.02):
        img, _ = lightcuts_image(cornell, lights, threshold=t, representative=representative,
                                 **ATTEN[atten])
        rel = lit_errors(img, ref)
        assert_criterion(rel, t)
        means[t] = rel.mean()
    assert means[0.01] < means[0.02]


@pytest.mark.parametrize("representative", ["random", "brightest"])
def test_gi_meets_the_criterion_per_pixel_with_a_threshold_map(cornell, references,
                                                               representative):
    """The crowd framework's range: thresholds from 1% (left) to 6% (right), each pixel held
    to its own threshold."""
    ref, lights = references("a0.5c4")
    tmap = np.tile(np.linspace(0.01, 0.06, RES, dtype=np.float32), (RES, 1))
    img, _ = lightcuts_image(cornell, lights, tmap, representative=representative,
                             **ATTEN["a0.5c4"])
    rel, t = lit_errors(img, ref, tmap)
    assert (rel <= 2 * t).mean() >= 0.99
    assert (rel / t).mean() < 1.0


def test_per_cluster_rule_alone_misses_the_criterion_on_gi(cornell, references):
    """Why ``rms`` is the default: Walter et al.'s rule alone lets a GI pixel's error grow with
    its hundreds of clusters (measured here at 2%, brightest: 76% of the pixels within 2·t,
    with a third of rms's shadow rays)."""
    ref, lights = references("none")
    runs = {c: lightcuts_image(cornell, lights, threshold=0.02, representative="brightest",
                               criterion=c) for c in ("max", "rms")}
    rel = {c: lit_errors(img, ref) for c, (img, _) in runs.items()}
    assert (rel["max"] <= 0.04).mean() < 0.95
    assert (rel["rms"] <= 0.04).mean() >= 0.99
    rays = {c: lc.stats["mean_shadow_rays"] for c, (_, lc) in runs.items()}
    assert rays["max"] < rays["rms"] < 5 * rays["max"]


def split_vpls(lights):
    """The VPLs on the two boxes become VPL_DYNAMIC (the crowd's VPLs on moving geometry)."""
    v = lights.groups[Kind.VPL].numpy()
    p = v["position"]
    on_box = (np.abs(p) < 0.985).all(axis=1)
    groups = {kind: PointLights.from_numpy(kind, p[m], v["intensity"][m], v["axis"][m])
              for kind, m in ((Kind.VPL, ~on_box), (Kind.VPL_DYNAMIC, on_box))}
    assert 0.05 < on_box.mean() < 0.5
    return LightSet(groups, lights.emitters, lights.scene_bbox)


def test_gi_with_two_vpl_kinds_and_their_own_attenuations(cornell):
    params = {"atten_a": 0.5, "atten_c": 4.0, "atten_dynamic_a": 1.0, "atten_dynamic_b": 2.0,
              "clamp": 0.01}
    lin = lightcuts.load_dict({"type": "linear", "vpls": PATHS, "indirect_only": True,
                               **params})
    lights = split_vpls(lin.light_set(cornell))
    lin.use_lights(cornell, lights)
    ref = np.array(lightcuts.render(cornell, integrator=lin))
    img, _ = lightcuts_image(cornell, lights, threshold=0.02, representative="brightest",
                             **params)
    assert_criterion(lit_errors(img, ref), 0.02)


def test_direct_light_is_unchanged_and_threshold_zero_is_exact_with_vpls():
    """Without VPLs both criteria are the same rule (same image, same rays); with VPLs and
    area lights together (the VPL test then needs a gather of the kind) threshold 0 still
    gives the linear sum."""
    s = lightcuts.load_file(CORNELL, res=24, spp=1)
    runs = []
    for c in ("max", "rms"):
        lc = lightcuts.load_dict({"type": "lightcuts", "stats": True, "area_samples": 4096,
                                  "criterion": c})
        runs.append((np.array(lightcuts.render(s, integrator=lc)), lc.stats["shadow_rays"]))
    assert_nontrivial(runs[1][0], "the rms criterion's image")
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1] == runs[1][1]
    # No clamping: linear's clamping pass traces rays of its own.
    common = {"area_samples": 1024, "vpls": 300, "clamp": 0.0, "stats": True}
    lin = lightcuts.load_dict({"type": "linear", **common})
    ref = assert_nontrivial(np.array(lightcuts.render(s, integrator=lin)))
    lc = lightcuts.load_dict({"type": "lightcuts", "threshold": 0.0, "max_cut": 4096, **common})
    img = np.array(lightcuts.render(s, integrator=lc))
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-4, atol=1e-5 * ref.max())
    assert lc.stats["shadow_rays"] == lin.stats["shadow_rays"]


# -- the stopping rule against a direct implementation -----------------------------------

def shading_points(scene, n):
    rng = np.random.default_rng(3)
    u = rng.uniform(0.05, 0.95, (n, 2)).astype(np.float32)
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(*(mi.Float(u[:, k])
                                                                   for k in range(2))),
                                            mi.Point2f(0.5))
    return ray


def per_point_tables(scene, forest, lights, ray, n):
    """Host tables at each of the n shading points (lanes = points × nodes, points × lights):
    every node's error bound, and every light's M·G·V per unit intensity (RGB)."""
    mat = MaterialTable(scene)

    def lanes(k):
        idx = dr.arange(mi.UInt32, n * k)
        point = idx // k
        si = scene.ray_intersect(mi.Ray3f(dr.gather(mi.Point3f, ray.o, point),
                                          dr.gather(mi.Vector3f, ray.d, point)))
        bsdf = si.bsdf()
        active = si.is_valid()
        return idx % k, si, bsdf, active, Refiner(scene, forest, si, bsdf,
                                                  mat.at(si, bsdf, active))

    node, si, bsdf, active, refiner = lanes(forest.n_nodes)
    bounds = np.array(refiner.bound(node, active)).reshape(n, -1)
    light, si, bsdf, active, refiner = lanes(len(lights))
    s = sample_any(lights, light, si, active, Attenuation())
    mg = bsdf.eval(mi.BSDFContext(), si, si.to_local(s.wo), active) * s.g
    mg = dr.select(refiner.visible(s.ray, active & dr.any(mg * s.intensity > 0)), mg, 0.0)
    return bounds, np.array(mg).T.reshape(n, -1, 3)


def node_estimates(forest, mgv):
    """Each node's estimate at one point: the luminance of I_C × its representative's M·G·V
    (exact for leaves)."""
    return (forest.columns["intensity"] * mgv[forest.columns["rep"]]) @ Y


def heapq_refine(forest, bound, est, threshold, criterion, max_cut):
    """The refinement written plainly at one point, from one tree's root: a heapq on the
    bounds, the RMS of the bounds recomputed at every step. Returns the cut size and the
    clusters (nodes with a non-zero bound) left in the cut."""
    shared, other = forest.columns["shared"], forest.columns["other"]
    root = forest.roots[0]
    heap = [(-bound[root], root)] if bound[root] > 0 else []
    L, cut = est[root], 1
    while heap and cut < max_cut:
        limit = threshold * L
        rms = np.sqrt(sum(k * k for k, _ in heap))
        if not (-heap[0][0] > limit or (criterion == "rms" and rms > RMS_FACTOR * limit)):
            break
        _, node = heapq.heappop(heap)
        L += est[shared[node]] + est[other[node]] - est[node]
        cut += 1
        for child in (shared[node], other[node]):
            if bound[child] > 0:
                heapq.heappush(heap, (-bound[child], child))
    return cut, [node for _, node in heap]


def near_receiver_vpls():
    """20000 VPLs 1e-6 above a floor, facing it: bounds from 1e-17 to 1e11, where a running
    sum of squares that removed the large ones would be left with rounding noise only."""
    rng = np.random.default_rng(4)
    n = 20000
    pos = np.column_stack([rng.uniform(-1, 1, n), np.full(n, 1e-6), rng.uniform(-1, 1, n)])
    group = PointLights.from_numpy(Kind.VPL, pos, np.full((n, 3), 1e-4), [0.0, -1.0, 0.0])
    lights = LightSet({Kind.VPL: group}, ["test"], (np.full(3, -2.0), np.full(3, 2.0)))
    s = lightcuts.load_dict(scene({"type": "linear"}, ortho_down(32, spp=1), floor=floor(1.0)))
    return s, lights


@pytest.mark.parametrize("case", ["cornell", "near_receiver"])
@pytest.mark.parametrize("criterion", ["max", "rms"])
def test_cut_sizes_match_a_direct_implementation_of_the_rule(cornell, criterion, case):
    if case == "cornell":
        s = cornell
        lights = lightcuts.load_dict({"type": "linear", "vpls": 200, "indirect_only": True}
                                     ).light_set(s)
    else:
        s, lights = near_receiver_vpls()
    forest = LightForest(lights, "brightest")
    n = 48
    ray = shading_points(s, n)
    bounds, mgv = per_point_tables(s, forest, lights, ray, n)
    si = s.ray_intersect(ray)
    bsdf = si.bsdf()
    active = si.is_valid()
    refiner = Refiner(s, forest, si, bsdf, MaterialTable(s).at(si, bsdf, active))
    got = np.array(refine(refiner, active, mi.Float(0.02), 1000, criterion=criterion).cut_size)
    want = np.array([heapq_refine(forest, b, node_estimates(forest, unit), 0.02, criterion,
                                  1000)[0] for b, unit in zip(bounds, mgv)])
    valid = np.array(active)
    assert valid.sum() >= n - 2
    assert want[valid].max() > 1, "every cut is the root: nothing to compare"
    # float32 against float64 sums could move a stop by a step where a bound sits on the
    # limit (measured: every cut identical).
    assert (got == want)[valid].mean() >= 0.9, (got, want)
    assert np.abs(got - want)[valid].max() <= 2


def test_unknown_criterion_is_refused_by_name():
    with pytest.raises(ValueError, match="criterion"):
        lightcuts.load_dict({"type": "lightcuts", "criterion": "sum"})


"""Conservative bounds: for random clusters and shading points, every cluster's error bound is
at least every member light's M·G·I_cluster (the worst case of the representative estimate), per
light kind and per BSDF. The member values come from the same code ``linear`` uses
(Mitsuba's ``bsdf.eval`` and the per-kind geometric term), independent of the bound code."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.tree.geometric_bound import box_cos_bound
from lightcuts.cut.refine import Refiner
from lightcuts.tree.forest import LightForest, NodeRecord
from lightcuts.lights.light_set import Kind, LightSet, PointLights
from lightcuts.materials.bounds import MaterialTable
from lightcuts.lights.evaluate import material_geometric, sample_light

BSDFS = {
    "diffuse": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.5, 0.2]}},
    "roughplastic_ggx": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.15},
    "roughplastic_beckmann": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.3},
    "roughconductor_ggx": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.08},
    "roughconductor_beckmann_aniso": {"type": "roughconductor", "distribution": "beckmann",
                                      "alpha_u": 0.05, "alpha_v": 0.3},
    "phong": {"type": "phong", "diffuse_reflectance": {"type": "rgb", "value": [0.4, 0.4, 0.4]},
              "specular_reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}, "exponent": 40.0},
    "blend": {"type": "blendbsdf", "weight": 0.4,
              "a": {"type": "diffuse"},
              "b": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.2}},
    "twosided": {"type": "twosided", "a": {"type": "roughplastic", "alpha": 0.1}},
    "plastic": {"type": "plastic", "diffuse_reflectance": {"type": "rgb", "value": [0.7, 0.2, 0.1]}},
    "plastic_nonlinear": {"type": "plastic", "nonlinear": True, "int_ior": 1.9},
    "roughdielectric_ggx": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.1},
    "roughdielectric_beckmann": {"type": "roughdielectric", "distribution": "beckmann",
                                 "alpha": 0.35, "int_ior": 1.33},
    "roughdielectric_aniso": {"type": "roughdielectric", "distribution": "ggx", "alpha_u": 0.05,
                              "alpha_v": 0.4, "int_ior": 2.0},
    "thin_blend": {"type": "blendbsdf", "weight": 0.5, "a": {"type": "thindielectric"},
                   "b": {"type": "diffuse"}},
    "blend_two_lobes": {"type": "blendbsdf", "weight": 0.5,
                        "a": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.05},
                        "b": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.4}},
    "textured_roughness": {"type": "roughconductor", "distribution": "ggx",
                           "alpha": {"type": "checkerboard", "color0": 0.02, "color1": 0.4}},
    "textured_roughness_beckmann": {"type": "roughdielectric", "distribution": "beckmann",
                                    "alpha": {"type": "checkerboard", "color0": 0.05,
                                              "color1": 0.3}},
    "mask": {"type": "mask", "opacity": {"type": "checkerboard", "color0": 0.2, "color1": 0.9},
             "bsdf": {"type": "roughplastic", "alpha": 0.05}},
    "bumpmap": {"type": "bumpmap", "scale": 0.3,
                "arbitrary": {"type": "bitmap", "raw": True, "bitmap": "heights"},
                "bsdf": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.05}},
    "normalmap": {"type": "normalmap",
                  "normalmap": {"type": "bitmap", "raw": True, "bitmap": "normals"},
                  "bsdf": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.08}},
    "twosided_bumpmap": {"type": "twosided", "a": {
        "type": "bumpmap", "scale": 0.3,
        "arbitrary": {"type": "bitmap", "raw": True, "bitmap": "heights"},
        "bsdf": {"type": "roughplastic", "alpha": 0.1}}},
    "bumpmap_twosided": {"type": "bumpmap", "scale": 0.3,
                         "arbitrary": {"type": "bitmap", "raw": True, "bitmap": "heights"},
                         "bsdf": {"type": "twosided", "a": {"type": "roughplastic",
                                                              "alpha": 0.1}}},
    "bumpmap_roughdielectric": {"type": "bumpmap", "scale": 0.3,
                                "arbitrary": {"type": "bitmap", "raw": True, "bitmap": "heights"},
                                "bsdf": {"type": "roughdielectric", "alpha": 0.15}},
    "principled": {"type": "principled", "base_color": {"type": "rgb", "value": [0.8, 0.3, 0.2]},
                   "roughness": 0.3, "specular": 0.6},
    "principled_metal_textured": {"type": "principled", "roughness": 0.15,
                                  "metallic": {"type": "checkerboard", "color0": 0.0,
                                               "color1": 1.0},
                                  "spec_tint": 0.5, "anisotropic": 0.6},
    "principled_glass": {"type": "principled", "spec_trans": 0.9, "roughness": 0.2,
                         "eta": 1.45},
    "principled_coat_sheen": {"type": "principled", "clearcoat": 1.0, "clearcoat_gloss": 0.8,
                              "sheen": 1.0, "sheen_tint": 0.5, "flatness": 0.5,
                              "roughness": 0.6},
}

#: the BSDFs the light kinds other than omni and directional are checked with (the material
#: bound does not depend on the kind; the geometric box it receives does)
EVERY_KIND = ("diffuse", "roughplastic_ggx", "roughconductor_beckmann_aniso", "phong", "blend",
              "twosided", "roughdielectric_ggx", "bumpmap")
CASES = [(k, b) for b in BSDFS for k in (Kind.OMNI, Kind.COSINE, Kind.ORIENTED, Kind.SPOT,
                                         Kind.DIRECTIONAL)
         if b in EVERY_KIND or k in (Kind.OMNI, Kind.DIRECTIONAL)]


def _textures(d):
    """Replaces the placeholder bitmaps with generated ones: a random height field and a
    random normal map (tangent-space normals within 60° of +z)."""
    rng = np.random.default_rng(7)
    if isinstance(d, dict):
        out = {k: _textures(v) for k, v in d.items()}
        if out.get("bitmap") == "heights":
            out["bitmap"] = mi.Bitmap(rng.uniform(0, 1, (16, 16, 1)).astype(np.float32))
        elif out.get("bitmap") == "normals":
            n = rng.normal(size=(16, 16, 3))
            n[..., 2] = np.abs(n[..., 2]) + 0.6
            n /= np.linalg.norm(n, axis=2, keepdims=True)
            out["bitmap"] = mi.Bitmap(((n + 1) / 2).astype(np.float32))
        return out
    return d


def random_lights(kind: Kind, n: int, rng) -> PointLights:
    if kind == Kind.DIRECTIONAL:
        d = rng.normal(size=(n, 3)) + np.array([0.0, 1.5, 0.0]) * rng.uniform(0, 1)
        pos = d / np.linalg.norm(d, axis=1, keepdims=True)
        return PointLights.from_numpy(kind, pos, rng.uniform(0, 2, (n, 3)))
    centre = rng.uniform(-0.5, 0.5, 3) + np.array([0.0, rng.uniform(-0.2, 1.0), 0.0])
    pos = centre + rng.normal(scale=rng.uniform(0.05, 0.6), size=(n, 3))
    main = rng.normal(size=3)
    axis = main + rng.normal(scale=rng.uniform(0.05, 2.0), size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    extra = {}
    if kind == Kind.SPOT:
        cutoff = rng.uniform(0.2, 1.4, n)
        extra = {"cos_beam": np.cos(cutoff * rng.uniform(0.2, 1.0, n)), "cutoff": cutoff}
    return PointLights.from_numpy(kind, pos, rng.uniform(0, 2, (n, 3)), axis, **extra)


def plane_scene(bsdf):
    return lightcuts.load_dict({
        "type": "scene",
        "plane": {"type": "rectangle", "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90)
                  .scale(4.0), "bsdf": bsdf}})


def shading_points(scene, m: int, rng):
    """Random points on the plane y=0, seen from random directions (a few from below)."""
    target = np.column_stack([rng.uniform(-2, 2, m), np.zeros(m), rng.uniform(-2, 2, m)])
    d = rng.normal(size=(m, 3))
    from_above = rng.uniform(size=m) < 0.9
    d[:, 1] = np.where(from_above, -1.0, 1.0) * (np.abs(d[:, 1]) + 0.05)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origin = target - 3.0 * d
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(origin[:, k].astype(np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
    return ray


def member_pairs(tree):
    """(node, leaf) for every node and every light below it."""
    nodes, leaves = [], []
    n = tree.n_lights
    for leaf in range(n):
        node = leaf
        while node >= 0:
            nodes.append(node)
            leaves.append(leaf)
            node = tree.parent[node]
    return np.array(nodes, np.uint32), np.array(leaves, np.uint32)


@pytest.mark.parametrize("kind,bsdf", CASES, ids=[f"{k.label}-{b}" for k, b in CASES])
def test_bound_covers_every_member(kind, bsdf):
    rng = np.random.default_rng(hash((int(kind), bsdf)) % 2**32)
    scene = plane_scene(_textures(BSDFS[bsdf]))
    table = MaterialTable(scene)
    worst = 0.0
    for trial in range(3):
        lights = random_lights(kind, 48, rng)
        ls = LightSet({kind: lights}, ["test"], (np.full(3, -2.0), np.full(3, 2.0)))
        forest = LightForest(ls, seed=trial)
        nodes, leaves = member_pairs(forest.trees[kind])
        m = 128
        ray = shading_points(scene, m, rng)
        # lanes: every shading point × every (node, member) pair
        lane_pt = np.repeat(np.arange(m), len(nodes)).astype(np.uint32)
        lane_node = np.tile(nodes, m)
        lane_leaf = np.tile(leaves, m)
        ray_l = dr.gather(mi.Ray3f, ray, mi.UInt32(lane_pt))
        si = scene.ray_intersect(ray_l)
        active = si.is_valid()
        bsdf_ptr = si.bsdf()
        mat = table.at(si, bsdf_ptr, active)
        refiner = Refiner(scene, forest, si, bsdf_ptr, mat)
        node = mi.UInt32(lane_node)
        bound = np.array(refiner.bound(node, active))
        s = sample_light(lights, mi.UInt32(lane_leaf), si, active)
        mg = material_geometric(bsdf_ptr, mi.BSDFContext(), si, s, active)
        value = np.array(mi.luminance(mg * NodeRecord(forest, node, True).intensity))
        inner = forest.columns["other"][lane_node] != 0xFFFFFFFF
        assert np.isfinite(value).all() and not np.isnan(bound).any()
        ok = ~inner | (value <= bound * (1 + 1e-4) + 1e-7)
        assert ok.all(), (f"{(~ok).sum()} violations, e.g. value {value[~ok][:3]} > "
                          f"bound {bound[~ok][:3]}")
        worst = max(worst, float(np.max(np.where(inner & (bound > 0) & np.isfinite(bound),
                                                 value / np.maximum(bound, 1e-30), 0))))
    # The bounds are not vacuous: some member gets within a factor 20 of its cluster's bound.
    assert worst > 0.05


def test_box_cosine_bound_against_sampling():
    rng = np.random.default_rng(1)
    n = 4000
    lo = rng.uniform(-1, 1, (n, 3))
    hi = lo + rng.uniform(0, 1, (n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    v = lambda a: mi.Vector3f(*[mi.Float(a[:, k].astype(np.float32)) for k in range(3)])
    bound = np.array(box_cos_bound(v(axis), v(lo), v(hi)))
    for _ in range(20):
        p = lo + rng.uniform(size=(n, 3)) * (hi - lo)
        cos = (p * axis).sum(1) / np.linalg.norm(p, axis=1)
        assert np.all(cos <= bound + 1e-5)
    # Not vacuous: the best corner (a lower bound of the true maximum) is usually close.
    corners = np.stack([np.where(np.array([i >> k & 1 for k in range(3)]) == 1, hi, lo)
                        for i in range(8)])
    best = ((corners * axis).sum(2) / np.linalg.norm(corners, axis=2)).max(0)
    assert np.median(bound - best) < 0.1


def test_half_vector_angle_bound():
    """The microfacet bound's premise: angle(h, n) ≥ angle(wo, mirror(wi)) / 2."""
    rng = np.random.default_rng(2)
    n = np.array([0.0, 0.0, 1.0])
    wi = rng.normal(size=(20000, 3)); wi[:, 2] = np.abs(wi[:, 2])
    wo = rng.normal(size=(20000, 3)); wo[:, 2] = np.abs(wo[:, 2])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    h = wi + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    r = 2 * wi[:, 2:3] * n - wi
    theta_h = np.arccos(np.clip(h[:, 2], -1, 1))
    delta = np.arccos(np.clip((wo * r).sum(1), -1, 1))
    assert np.all(theta_h >= delta / 2 - 1e-6)


def test_a_parameter_texture_without_bound_is_refused_by_name():
    """A weight, roughness or opacity lightcuts must bound has to be a texture whose values
    it can read (constant, bitmap, checkerboard); a per-vertex attribute is refused, naming
    the parameter and the texture."""
    from lightcuts.materials.bounds import describe
    bsdf = mi.load_dict({"type": "blendbsdf",
                         "weight": {"type": "mesh_attribute", "name": "vertex_color"},
                         "a": {"type": "diffuse"}, "b": {"type": "roughconductor"}})
    with pytest.raises(ValueError, match="BlendBSDF.weight: texture MeshAttribute has no "
                                         "lightcuts bound"):
        describe(bsdf)


def test_packed_records_equal_the_field_arrays():
    """The forest's node records and the lights' records (read with packet gathers by the
    refinement kernel and by shading) hold the same bits as the host-side columns, for every
    kind at once (ids as float bits, INVALID included), masked lanes reading 0. (What
    shading computes from them is tested against Mitsuba's direct, tests/test_linear.py.)"""
    rng = np.random.default_rng(7)
    groups = {k: random_lights(k, 37 + int(k), rng) for k in (
        Kind.OMNI, Kind.ORIENTED, Kind.COSINE, Kind.SPOT, Kind.DIRECTIONAL, Kind.VPL)}
    ls = LightSet(groups, ["test"], (np.full(3, -2.0), np.full(3, 2.0)))
    f = LightForest(ls)
    node = dr.arange(mi.UInt32, f.n_nodes)
    m = node % 3 != 1
    r = NodeRecord(f, node, m)
    keep = np.array(m)
    for name, column in (("rep", "rep"), ("shared", "shared"), ("other", "other"),
                         ("intensity", "intensity"), ("bmin", "bmin"), ("bmax", "bmax"),
                         ("axis", "axis"), ("cone_cos", "cos")):
        got, want = np.array(getattr(r, name)), f.columns[column]
        want = want.T if want.ndim == 2 else want
        assert np.array_equal(got, np.where(keep, want, 0)), name
    for kind, g in groups.items():
        rec = np.array(g.record).reshape(len(g), g.record_width)
        host = g.numpy()
        assert np.array_equal(rec[:, :3], host["position"]), kind
        if kind.has_axis:
            assert np.array_equal(rec[:, 3:6], host["axis"]), kind
        if kind == Kind.SPOT:
            assert np.array_equal(rec[:, 6], host["cos_beam"]), kind
            assert np.array_equal(rec[:, 7], host["cutoff"]), kind

"""Multidimensional lightcuts (``gather_points``): the product graph's error bound covers every
member pair, the estimate meets the criterion against ``linear`` over the same gather points
(with VPLs too, clamped per gather point as ``linear`` clamps them), and ``gather_points=1``
renders today's images bit for bit."""

import subprocess
import sys
import zlib
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.cut import multidim as md
from lightcuts.cut.multidim import GatherRecord, GatherTree, ProductGraph
from lightcuts.cut.refine import StoppingRule
from lightcuts.cut.tiles import tile_order
from lightcuts.plugins import lightcuts as plugin
from lightcuts.lights.evaluate import material_geometric, sample_light
from lightcuts.lights.light_set import Kind, LightSet
from lightcuts.materials.bounds import MaterialTable
from lightcuts.tree.forest import LightForest, NodeRecord
from tests import scenes as S
from tests.scenes import LUMINANCE, assert_nontrivial
from tests.test_bounds import BSDFS, _textures, member_pairs, plane_scene, random_lights

ROOT = Path(__file__).resolve().parents[1]


def gather_points(scene, groups: int, G: int, rng):
    """``groups`` × ``G`` points on the plane y=0, each group's within a patch of random size,
    seen from near one eye (a few groups from below)."""
    centre = np.column_stack([rng.uniform(-1.5, 1.5, groups), np.zeros(groups),
                              rng.uniform(-1.5, 1.5, groups)])
    size = rng.uniform(0.01, 0.5, groups)
    target = np.repeat(centre, G, 0) + np.repeat(size, G)[:, None] * \
        np.column_stack([rng.uniform(-1, 1, groups * G), np.zeros(groups * G),
                         rng.uniform(-1, 1, groups * G)])
    eye = np.column_stack([rng.normal(size=groups), np.where(rng.uniform(size=groups) < 0.85,
                                                              2.5, -2.5),
                           rng.normal(size=groups)])
    origin = np.repeat(centre + eye, G, 0)
    d = target - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = lambda a: mi.Float(a.astype(np.float32))
    return mi.Ray3f(mi.Point3f(*[f(origin[:, k]) for k in range(3)]),
                    mi.Vector3f(*[f(d[:, k]) for k in range(3)]))


def gather_members(P: int, G: int):
    """(node k, leaf j) for every gather node and every leaf below it (heap order)."""
    nodes, leaves = [], []
    for j in range(G):
        k = P + j
        while k >= 1:
            nodes.append(k)
            leaves.append(j)
            k //= 2
    return np.array(nodes), np.array(leaves)


BOUND_CASES = [(Kind.OMNI, "diffuse"), (Kind.COSINE, "diffuse"), (Kind.SPOT, "diffuse"),
               (Kind.DIRECTIONAL, "diffuse"), (Kind.COSINE, "roughplastic_ggx"),
               (Kind.OMNI, "phong"), (Kind.COSINE, "roughconductor_beckmann_aniso"),
               (Kind.DIRECTIONAL, "roughplastic_ggx"), (Kind.OMNI, "twosided"),
               (Kind.COSINE, "bumpmap"), (Kind.VPL, "diffuse"), (Kind.VPL, "roughplastic_ggx")]


@pytest.mark.parametrize("kind,bsdf", BOUND_CASES, ids=[f"{k.label}-{b}" for k, b in BOUND_CASES])
def test_pair_bound_covers_every_member_pair(kind, bsdf):
    """Every pair (gather node, light node)'s bound ≥ W_gather · I_light · M·G of each of its
    member pairs (a gather point × a light), the worst case of the representative estimate;
    member values from ``linear``'s own code (Mitsuba's ``bsdf.eval``, the per-kind G)."""
    rng = np.random.default_rng(zlib.crc32(f"{kind.label}-{bsdf}".encode()))
    scene = plane_scene(_textures(BSDFS[bsdf]))
    table = MaterialTable(scene)
    groups, G = 6, 8
    lights = random_lights(kind, 24, rng)
    ls = LightSet({kind: lights}, ["test"], (np.full(3, -2.0), np.full(3, 2.0)))
    forest = LightForest(ls, seed=1)
    si = scene.ray_intersect(gather_points(scene, groups, G, rng))
    active = si.is_valid()
    mat = table.at(si, si.bsdf(), active)
    weight = mi.Color3f(*[mi.Float(rng.uniform(0.2, 1.0, groups * G).astype(np.float32))
                          for _ in range(3)])
    tree = GatherTree(si, mat, weight, active, G)
    graph = ProductGraph(scene, forest, tree)
    lnodes, lleaves = member_pairs(forest.trees[kind])
    gnodes, gleaves = gather_members(tree.P, G)
    # lanes: group × (gather node, member point) × (light node, member light)
    a = np.arange(groups)[:, None, None]
    b = np.arange(len(gnodes))[None, :, None]
    c = np.arange(len(lnodes))[None, None, :]
    a, b, c = (np.broadcast_to(x, (groups, len(gnodes), len(lnodes))).ravel() for x in (a, b, c))
    k, leaf_j = gnodes[b], gleaves[b]
    point = tree.perm[a, leaf_j].astype(np.uint32)
    gidx = mi.UInt32((a * tree.TP + k).astype(np.uint32))
    lnode, light = mi.UInt32(lnodes[c]), mi.UInt32(lleaves[c])
    on = mi.Bool(True)
    grec = GatherRecord(tree, gidx, on)
    lrec = NodeRecord(forest, lnode, on)
    leaf_g = mi.Bool(k >= tree.P)
    bound = np.array(graph.bound(grec, lnode, lrec, leaf_g, forest.is_leaf(lnode), on))
    sp = dr.gather(mi.SurfaceInteraction3f, si, mi.UInt32(point))
    act = dr.gather(mi.Bool, active, mi.UInt32(point))
    s = sample_light(lights, light, sp, act)
    mg = material_geometric(sp.bsdf(), mi.BSDFContext(), sp, s, act)
    value = np.array(mi.luminance(mg * lrec.intensity * grec.w))
    exact = (k >= tree.P) & (forest.columns["other"][lnodes[c]] == 0xFFFFFFFF)
    assert np.isfinite(value).all() and not np.isnan(bound).any()
    ok = exact | (value <= bound * (1 + 1e-4) + 1e-7)
    assert ok.all(), (f"{(~ok).sum()} of {ok.size} violations, e.g. value {value[~ok][:3]} > "
                      f"bound {bound[~ok][:3]} at gather nodes {k[~ok][:3]}")
    inner = ~exact & (bound > 0) & np.isfinite(bound)
    assert inner.any() and np.max(np.where(inner, value / np.maximum(bound, 1e-30), 0)) > 0.05


@pytest.mark.parametrize("bsdf", ["bumpmap", "roughplastic_ggx"])
def test_gather_cones_hold_every_member_direction(bsdf):
    """The device-built gather tree (heap order, G = 6 of P = 8 leaves: two empty) holds each
    member point in its node's box, and each member's normal, mirror and view direction in the
    node's cones: the float64 cosine to the axis ≥ the stored cosine, less 1e-7 for the float32
    directions themselves (the cones widen the bound's cosines; a cone that fell short would
    let a bound fall below a member pair's value)."""
    rng = np.random.default_rng(zlib.crc32(bsdf.encode()))
    scene = plane_scene(_textures(BSDFS[bsdf]))
    groups, G = 16, 6
    si = scene.ray_intersect(gather_points(scene, groups, G, rng))
    active = si.is_valid()
    mat = MaterialTable(scene).at(si, si.bsdf(), active)
    weight = mi.Color3f(*[mi.Float(rng.uniform(0.2, 1.0, groups * G).astype(np.float32))
                          for _ in range(3)])
    tree = GatherTree(si, mat, weight, active, G)
    rec = np.array(tree.record, np.float64).reshape(groups, tree.TP, -1)
    point = {"n": np.array(mat.n.n), "b": -np.array(mat.wi), "p": np.array(si.p)}
    # The cones the bound reads: mirror and view directions only for lobes that use them.
    if mat.r is not None:
        point["r"] = np.array(mat.r.n)
    if mat.back is None:
        del point["b"]
    nodes, leaves = gather_members(tree.P, G)
    lane = tree.perm[:, leaves]  # (groups, members)
    r = rec[:, nodes]
    flags = rec[:, tree.P + leaves, md.G_FLAGS].astype(np.float32).view(np.uint32)
    member = (flags & md.EMPTY) == 0  # empty leaves: points of no weight, in no cone
    p = point["p"][:, lane].transpose(1, 2, 0)
    assert member.mean() > 0.9
    assert np.all((p >= r[..., md.G_BMIN:md.G_BMIN + 3] - 1e-6)[member])
    assert np.all((p <= r[..., md.G_BMAX:md.G_BMAX + 3] + 1e-6)[member])
    checked, widths = 0, []
    for c, ax, cos in (("n", md.G_N, md.G_NCOS), ("r", md.G_R, md.G_RCOS),
                       ("b", md.G_B, md.G_BCOS)):
        if c not in point:
            continue
        d = point[c][:, lane].transpose(1, 2, 0)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        dot = np.sum(d * r[..., ax:ax + 3], -1)
        ok = (dot >= r[..., cos] - 1e-7) | ~member | (nodes >= tree.P)  # a leaf: the point
        assert ok.all(), (f"{c}: {(~ok).sum()} members outside their node's cone, by "
                          f"{np.min(dot - r[..., cos]):.3g} in cosine")
        checked += 1
        widths.append(np.mean(r[:, nodes < tree.P, cos] < 0.9999))
    assert checked == 1 + (mat.r is not None) + (mat.back is not None)
    assert max(widths) > 0.3  # cones not trivial (bumps turn the normals, a lobe the mirror)
    assert_nontrivial(np.array(tree.weight_y))


def test_draw_picks_each_point_by_its_weight():
    """A pair's representative point (:meth:`ProductGraph.draw`, one uniform number rescaled
    down the tree) is each point below the gather node with probability its weight's
    luminance over the node's: counts of 256 draws per group and node (root and both its
    children, 64 groups of 6 points, two empty leaves each) against the input weights, a
    chi-square over all cells within 5 standard deviations of its degrees of freedom (a
    descent that reused the number unscaled, or a share off by a level, is off by hundreds)."""
    rng = np.random.default_rng(7)
    scene = plane_scene(_textures(BSDFS["diffuse"]))
    groups, G, draws = 64, 6, 256
    si = scene.ray_intersect(gather_points(scene, groups, G, rng))
    active = si.is_valid()
    mat = MaterialTable(scene).at(si, si.bsdf(), active)
    w = rng.uniform(0.05, 1.0, (3, groups * G)).astype(np.float32)
    weight = mi.Color3f(*[mi.Float(c) for c in w])
    tree = GatherTree(si, mat, weight, active, G)
    lights = random_lights(Kind.OMNI, 4, rng)
    forest = LightForest(LightSet({Kind.OMNI: lights}, ["test"],
                                  (np.full(3, -2.0), np.full(3, 2.0))), seed=1)
    graph = ProductGraph(scene, forest, tree)
    y = np.where(np.array(active), LUMINANCE @ w, 0.0)[tree.perm]  # (groups, leaf)
    assert (y > 0).mean() > 0.9
    x2, dof = 0.0, 0
    for node, first, last in ((1, 0, G), (2, 0, 4), (3, 4, G)):
        k = dr.full(mi.UInt32, node, groups)
        counts = np.zeros((groups, G))
        for seed in range(draws):
            leaf = np.array(graph.draw(k, dr.opaque(mi.UInt32, 1000 * node + seed),
                                       dr.full(mi.Bool, True, groups)))
            assert np.all((leaf >= first) & (leaf < last))
            np.add.at(counts, (np.arange(groups), leaf), 1)
        p = y[:, first:last] / y[:, first:last].sum(1, keepdims=True)
        some = p > 0
        assert np.all(counts[:, first:last][~some] == 0)
        e = draws * p[some]
        x2 += np.sum((counts[:, first:last][some] - e) ** 2 / e)
        dof += some.sum() - groups
    assert abs(x2 - dof) < 5 * np.sqrt(2 * dof), (x2, dof)


def test_lanes_in_tiles_change_no_bit(monkeypatch):
    """The groups are refined in 4 × 4 pixel tiles (:func:`lightcuts.cut.tiles.tile_order`: a permutation whose
    runs of 16 lanes are tiles, where the width allows), and the image, its statistics
    included, is the same to the bit as with the groups in row order: each lane's work and
    its representative draws depend on its group only."""
    pixel = np.arange(8 * 6)
    order = np.array(tile_order(mi.UInt32(pixel.astype(np.uint32)), 8))
    assert sorted(order) == list(range(48))
    x, y = order % 8, order // 8
    for run in range(2):  # the two full tiles of the first four rows
        t = slice(16 * run, 16 * run + 16)
        assert set(x[t] // 4) == {run} and set(y[t] // 4) == {0}
    d = glossy_room(8, gather_points=4, stats=True)
    tiles = S.render(d)[0]
    lanes = []

    def rows(p, w, shape):
        lanes.append(dr.width(p))
        return dr.arange(mi.UInt32, dr.width(p))

    monkeypatch.setattr(plugin, "tile_order", rows)
    rows = S.render(d)[0]
    assert lanes and lanes[0] > 16  # the row order was the one used
    assert_nontrivial(rows[..., :3])
    assert np.array_equal(tiles, rows)


@pytest.mark.parametrize("case", ["room", "gi"])
def test_persistent_lanes_change_no_bit(monkeypatch, case):
    """Persistent lanes (fewer lanes than groups, each taking the next group from a counter
    when its cut is final) render the same image, statistics included, to the bit as one
    lane per group (``LANE_SHARE`` 1): a group's pairs, draws and sums do not depend on the
    lane nor on the groups refined before it in that lane. Two cases: the room (two light
    roots, so the roots' pushes are steps of the loop; glossy, so the ``rms`` rule sums every
    pair) and the GI box's VPLs unclamped (with clamping a lane keeps its group). A reset left
    out of a lane's next group (its heap's free slots, its squares) changes the image."""
    if case == "room":
        render = lambda: S.render(glossy_room(12, gather_points=4, stats=True))[0]
    else:
        scene = gi_box(8)
        render = lambda: render_gi(scene, "lightcuts", 1, threshold=T, gather_points=4,
                                   vpls=60, area_samples=16, clamp=0.0)
    lanes = []
    step = md._pair_step

    def counted(graph, store, rule, clamping, s, *args):
        lanes.append(dr.width(s.go))
        return step(graph, store, rule, clamping, s, *args)

    monkeypatch.setattr(md, "_pair_step", counted)
    monkeypatch.setattr(md, "MIN_LANES", 16)
    monkeypatch.setattr(md, "LANE_SHARE", {"llvm": 1 / 8, "cuda": 1 / 8})
    persistent = render()
    few = lanes[-1]
    monkeypatch.setattr(md, "LANE_SHARE", {"llvm": 1, "cuda": 1})
    one_each = render()
    assert 16 <= few < lanes[-1] // 2, (few, lanes[-1])  # several groups a lane
    assert_nontrivial(one_each[..., :3] if one_each.ndim == 3 else one_each)
    assert np.array_equal(persistent, one_each)


def glossy_room(res: int, spp: int = 1, **integrator):
    """A diffuse floor, a rough-plastic ball and a diffuse cube (shadows, a glossy lobe, edges
    between materials) under a tilted area light and a point light."""
    content = S.objects_on_floor()
    content["ball"]["bsdf"] = {"type": "roughplastic", "alpha": 0.15,
                               "diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.4, 0.7]}}
    return S.scene({"type": "lightcuts", **integrator},
                   S.perspective(res, origin=(0.3, 1.6, 2.6), spp=spp),
                   lamp=S.area_rect(center=(0.2, 1.4, 0.6), size=0.5, radiance=(6, 5, 4)),
                   bulb=S.point_light(pos=(-0.8, 1.2, 0.9), intensity=(1.0, 1.2, 1.5)),
                   **content)


def linear(scene_dict, spp: int, **params):
    d = dict(scene_dict, integrator={"type": "linear", **params})
    return S.render(d, spp=spp)[0]


def test_threshold_zero_is_linear_over_the_same_gather_points():
    """At threshold 0 every pair refines to single (point, light) pairs: the image is
    ``linear``'s at spp × G to float rounding, so the gather points are exactly the sampler's
    own samples, weighted 1/G, and every pair of the product is counted once."""
    G = 8
    d = glossy_room(10, threshold=0.0, gather_points=G, area_samples=16)
    img, _ = S.render(d)
    ref = assert_nontrivial(linear(d, G, area_samples=16))
    assert np.allclose(img[..., :3], ref[..., :3], rtol=2e-4, atol=1e-6)


T, G_ROOM = 0.02, 8


@pytest.fixture(scope="module")
def room():
    """The room at 20² with 8 gather points a pixel: lightcuts (both representatives, with
    statistics) and linear over the same gather points (spp 8)."""
    d = glossy_room(20, threshold=T, gather_points=G_ROOM, area_samples=2048, stats=True)
    out = {rep: S.render(dict(d, integrator=dict(d["integrator"], representative=rep)))
           for rep in ("random", "brightest")}
    out["linear"] = assert_nontrivial(linear(d, G_ROOM, area_samples=2048), min_lit=250)
    return out


@pytest.mark.parametrize("representative", ["random", "brightest"])
def test_estimate_meets_the_criterion_against_linear(room, representative):
    """≥ 99% of the lit pixels within 2 × threshold of ``linear`` over the same gather points
    (the pixel's average of the exact sums), 8 gather points a pixel, area and point light,
    diffuse and glossy. Of the 310 lit pixels at most 3 may fail (none does); defects fail
    many more (measured: representatives drawn from the whole gather tree instead of the
    pair's cluster 35, every bound × 0.3 34, the neighbouring point evaluated instead of the
    representative 9)."""
    img, ref = room[representative][0], room["linear"]
    y, r = img[..., :3] @ LUMINANCE, ref[..., :3] @ LUMINANCE
    lit = r > 1e-4 * r.max()
    within = np.abs(y - r)[lit] <= 2 * T * r[lit]
    assert within.mean() >= 0.99, f"{within.mean():.4f} of {lit.sum()} lit pixels within 2t"


def _luminances_against_linear(path: str, res: int, g: int, min_lit: int):
    """(lightcuts' luminance at 1 spp × ``g`` gather points, ``linear``'s over the same
    camera samples, non-trivial) for the scene file ``path`` at ``res``²."""
    scene = lightcuts.load_file(str(ROOT / path), res=res, spp=1)
    ref = lightcuts.render(scene, integrator=lightcuts.load_dict({"type": "linear"}), spp=g)
    ref = assert_nontrivial(np.array(ref), min_lit=min_lit)
    img = np.array(lightcuts.render(scene, integrator=lightcuts.load_dict(
        {"type": "lightcuts", "threshold": T, "gather_points": g}), spp=1))
    return img[..., :3] @ LUMINANCE, ref[..., :3] @ LUMINANCE


def test_gather_splits_do_not_hide_a_light_clusters_error():
    """The pairs of one light cluster with the gather clusters of a group share its
    representative light, so their errors add up; keys that carry each gather cluster's
    share keep the criterion where they do (the shipped lamp street: 1000 sphere lamps behind
    300 boxes, whose clusters err by most of their bound). 12², 16 gather points: of 119 lit
    pixels at most one may fail (none does); with the plain bounds as keys 15 failed, the
    error leaning positive."""
    y, r = _luminances_against_linear("scenes/stress/many_lamps.xml", 12, 16, min_lit=100)
    lit = r > 0
    within = np.abs(y - r)[lit] <= 2 * T * r[lit]
    assert (~within).sum() <= 1, f"{(~within).sum()} of {lit.sum()} lit pixels beyond 2t"


def test_points_pairs_count_in_the_root_sum_square():
    """The pairs of one light cluster with single gather points share its representative
    light, so their errors lean the same way; counted only as a single point's clusters are
    (by the largest bound, on the diffuse Cornell box), a few points' cuts drift. 24², 4
    gather points, against ``linear`` over the same points: of 434 lit pixels at most 4 may
    be beyond 2t (none is) and the mean relative error at most 0.005 (0.0035); counted by
    light kind 7 were beyond and the mean 0.0065."""
    y, r = _luminances_against_linear("scenes/cornell_box.xml", 24, 4, min_lit=400)
    lit = r > 0.01 * r.mean()
    rel = np.abs(y - r)[lit] / r[lit]
    assert (rel > 2 * T).sum() <= 4, f"{(rel > 2 * T).sum()} of {lit.sum()} lit pixels beyond 2t"
    assert rel.mean() <= 0.005, f"mean relative error {rel.mean():.4f}"


def test_sky_and_lamp_take_their_own_keys():
    """A diffuse room under a lamp and a sky: the sky's directions carry the gather share in
    their keys and the lamp's points do not (one kernel, the kind chosen per pair); ≥ 99% of
    the lit pixels within 2t of linear over the same gather points (of 144, at most one may
    fail; none does)."""
    d = S.scene({"type": "lightcuts", "threshold": T, "gather_points": 4, "env_samples": 1024,
                 "area_samples": 1024}, S.perspective(12, origin=(0.3, 1.6, 2.6), spp=1),
                lamp=S.area_rect(center=(0.2, 1.4, 0.6), size=0.5, radiance=(6, 5, 4)),
                sky=S.envmap(S.smooth_envmap(), 0.5), **S.objects_on_floor())
    img, scene = S.render(d)
    forest = scene.integrator().forest
    assert set(forest.kinds) == {Kind.COSINE, Kind.DIRECTIONAL}
    assert StoppingRule.kinds(forest, None, []) == [Kind.DIRECTIONAL]
    ref = assert_nontrivial(linear(d, 4, env_samples=1024, area_samples=1024), min_lit=100)
    y, r = img[..., :3] @ LUMINANCE, ref[..., :3] @ LUMINANCE
    lit = r > 1e-4 * r.max()
    within = np.abs(y - r)[lit] <= 2 * T * r[lit]
    assert (~within).sum() <= 1, f"{(~within).sum()} of {lit.sum()} lit pixels beyond 2t"


def gi_box(res: int):
    return lightcuts.load_file(str(ROOT / "scenes/cornell_box.xml"), res=res, spp=1)


def render_gi(scene, kind: str, spp: int, **params):
    integ = lightcuts.load_dict({"type": kind, **params})
    return np.array(lightcuts.render(scene, integrator=integ, spp=spp))[..., :3] @ LUMINANCE


@pytest.mark.parametrize("G", [4, 16])
def test_threshold_zero_with_vpls_is_linear_clamped_per_gather_point(G):
    """At threshold 0 the cut holds single (point, light) pairs, and each gather point's leaf
    VPLs are clamped against its own total: the GI box (60 light paths, 8²) is ``linear``'s
    image at G spp with the same clamp, to float rounding, clamped (0.01) and unclamped; the
    clamp matters there (it changes ``linear`` by more than 10% in 58–62% of the lit pixels),
    so no clamp would fail, and so did a clamp against the group's mean total instead of
    each point's (measured)."""
    scene = gi_box(8)
    p = dict(vpls=60, area_samples=16)
    out = {}
    for clamp in (0.0, 0.01):
        img = render_gi(scene, "lightcuts", 1, threshold=0.0, gather_points=G, clamp=clamp, **p)
        ref = assert_nontrivial(render_gi(scene, "linear", G, clamp=clamp, **p), min_lit=50)
        assert np.allclose(img, ref, rtol=2e-4, atol=1e-6), (clamp, np.abs(img - ref).max())
        out[clamp] = ref
    lit = out[0.0] > 0
    change = np.abs(out[0.01] - out[0.0])[lit] / out[0.0][lit]
    assert np.mean(change > 0.1) > 0.4, np.mean(change > 0.1)


@pytest.mark.parametrize("G", [4, 16])
def test_vpls_meet_the_criterion_against_linear(G):
    """The GI box at 16² with 1,000 light paths (clamp 0.01, the default) at 2%: ≥ 99% of the
    lit pixels within 2t of ``linear`` over the same gather points and VPLs with the same
    clamp (of 255–256 lit pixels at most 2 may fail; measured 1 at 4 points, 0 at 16, the
    1-spp cut 0 of 239). Without the VPLs' gather share in their keys 28 failed at 16
    points, the error +1.4%."""
    scene = gi_box(16)
    img = render_gi(scene, "lightcuts", 1, threshold=T, gather_points=G, vpls=1000)
    ref = assert_nontrivial(render_gi(scene, "linear", G, vpls=1000), min_lit=200)
    lit = ref > 1e-4 * ref.max()
    within = np.abs(img - ref)[lit] <= 2 * T * ref[lit]
    assert within.mean() >= 0.99, f"{within.mean():.4f} of {lit.sum()} lit pixels within 2t"


def test_statistics_aovs(room):
    """With ``stats=true`` each pixel reports its cut's pairs, its shadow rays and its gather
    points: at most G (fewer where some see the background), the shadow rays per pixel
    average to the integrator's mean, a pair costs at most one ray beyond the two roots, and
    a sample that shades no point costs nothing."""
    img, scene = room["random"]
    assert img.shape[-1] == 6  # RGB, cut_size, shadow_rays, gather_points
    cut, rays, points = img[..., 3], img[..., 4], img[..., 5]
    assert points.max() == G_ROOM and points.min() >= 0 and (points == G_ROOM).mean() > 0.5
    st = scene.integrator().stats
    assert np.isclose(rays.mean(), st["mean_shadow_rays"], rtol=1e-4)
    assert np.all(rays <= cut + 2) and rays.mean() > 2
    assert np.all(rays[points == 0] == 0)


def test_gather_points_one_renders_today_bit_for_bit():
    """``gather_points=1`` is the plain per-sample cut: the same image and statistics as a
    render that never names the parameter (the render loop's lanes, sampler and shading
    unchanged; the shipped scenes were compared too, docs)."""
    d = glossy_room(10, spp=2, stats=True)
    base = S.render(d)[0]
    one = S.render(dict(d, integrator=dict(d["integrator"], gather_points=1)))[0]
    assert base.shape[-1] == 5 and np.array_equal(base, one)


@pytest.mark.parametrize("params,needle", [
    ({"gather_points": 0}, "'gather_points' = 0"),
    ({"gather_points": 65}, "'gather_points' = 65"),
    ({"gather_points": 4, "reconstruction": True}, "reconstruction=true"),
])
def test_bad_gather_points_are_refused(params, needle):
    with pytest.raises(ValueError, match="lightcuts") as e:
        lightcuts.load_dict({"type": "lightcuts", **params})
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_non_box_filter_is_refused():
    d = glossy_room(8, gather_points=4)
    d["sensor"]["film"]["rfilter"] = {"type": "gaussian"}
    with pytest.raises(ValueError, match="box reconstruction filter"):
        S.render(d)


@pytest.mark.parametrize("mode", [[], ["--time-only"]], ids=["errors", "time-only"])
def test_benchmark_script_runs(mode):
    """benchmarks/multidim.py at a tiny size prints one table row per gather-point count."""
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "multidim.py"), "--tiny",
                          *mode], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [l for l in out.stdout.splitlines() if l.startswith("| cornell_box")]
    assert len(rows) == 2 and all(len(r.split("|")) == (9 if mode else 13) for r in rows), \
        out.stdout

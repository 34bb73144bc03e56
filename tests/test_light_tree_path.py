"""Light-tree path tracer (plugins/light_tree_path.py, lightcuts/tree/emitter_tree.py).

- The tree's emitter probabilities: the descent's probability equals the walk-up pmf of the
  chosen emitter, the pmf sums to one over the emitters, the empirical choice frequencies
  follow it (chi-square), ``mix = 1`` is the uniform choice, and with ``mix = 0`` the
  importance bound never excludes an emitter that reaches the point.
- The leaf powers equal the closed-form flux of each emitter kind; a frame traces its path
  loop (and so every emitter's sample_direction) once.
- Same expected image as Mitsuba's ``path``: block means of K independent renders of each
  integrator compared with Welch's t statistic and the measured variance of every block,
  Bonferroni-corrected so that a correct integrator fails with probability below 1e-3.
- Every BSDF Mitsuba ships renders finite, and matches ``path`` the same way.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
import lightcuts.tree.emitter_tree as light_sampler
from lightcuts.plugins.light_tree_path import no_collection
from lightcuts.tree.emitter_tree import LightTreeSampler
from scenes import assert_nontrivial, bsdf_grid_scene, diffuse, floor_wall_cube, perspective

T = mi.ScalarTransform4f
FAMILY_ALPHA = 1e-3  # probability that a correct integrator fails one comparison


def _area(rgb, shape):
    return dict(shape, emitter={"type": "area", "radiance": {"type": "rgb", "value": rgb}})


def many_kinds(res=32, spp=16):
    """Floor, back wall, a cube and a sphere lit by every kind of emitter the tree handles:
    two rectangles (one facing down, one sideways), a sphere light, a point and a spot light
    (in the tree), a directional light and an environment map (the infinite choice)."""
    return {
        "type": "scene",
        "sensor": perspective(res, origin=(0, 1.5, 4.0), target=(0, 0.5, 0), spp=spp),
        **floor_wall_cube(),
        "ball": {"type": "sphere", "center": [0.6, 0.4, 0.2], "radius": 0.4,
                 "bsdf": {"type": "roughconductor", "alpha": 0.3}},
        "down": _area([6, 6, 5], {"type": "rectangle", "to_world": T().translate([0, 2.4, 0])
                                  .rotate([1, 0, 0], 90).scale(0.4)}),
        "side": _area([2, 4, 8], {"type": "rectangle", "to_world": T().translate([-2.0, 0.8, 0.5])
                                  .rotate([0, 1, 0], 90).scale(0.3)}),
        "bulb": _area([20, 10, 4], {"type": "sphere", "center": [1.4, 1.2, -0.6],
                                    "radius": 0.08}),
        "point": {"type": "point", "position": [-1.0, 1.6, 1.0],
                  "intensity": {"type": "rgb", "value": [2, 2, 3]}},
        "spot": {"type": "spot", "to_world": T().look_at(origin=[1.5, 2.0, 1.5],
                                                         target=[0.3, 0, 0], up=[0, 1, 0]),
                 "intensity": {"type": "rgb", "value": [8, 6, 4]}, "cutoff_angle": 25},
        "sun": {"type": "directional", "direction": [-0.3, -1, -0.4],
                "irradiance": {"type": "rgb", "value": [0.5, 0.45, 0.4]}},
        "sky": {"type": "envmap", "filename": "scenes/textures/sky_soft.exr", "scale": 0.3},
    }


@pytest.fixture(scope="module")
def kinds_scene(repo, monkeypatch_module):
    monkeypatch_module.chdir(repo)
    return mi.load_dict(many_kinds())


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def _points(n, seed=1):
    """Random shading points in the scene's volume with random unit normals."""
    rng = np.random.default_rng(seed)
    x = rng.uniform([-2.5, 0.0, -1.4], [2.5, 2.5, 2.5], (n, 3)).astype(np.float32)
    nrm = rng.normal(size=(n, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    return mi.Point3f(*(mi.Float(x[:, k]) for k in range(3))), \
        mi.Vector3f(*(mi.Float(nrm[:, k]) for k in range(3)))


def _pmf_table(tree, x, n, n_points):
    """(n_points, n_emitters) pmf of every emitter at every point."""
    m = tree.n_emitters
    lane = dr.arange(mi.UInt32, n_points * m)
    point, index = lane // m, lane % m
    p = tree.pmf(dr.gather(mi.Point3f, x, point), dr.gather(mi.Vector3f, n, point), index)
    return np.array(p).reshape(n_points, m)


# -- the tree's probabilities -------------------------------------------------------------------
def test_pmf_sums_to_one_and_matches_descent(kinds_scene):
    tree = LightTreeSampler(kinds_scene, mix=0.01)
    assert tree.n_finite == 5 and tree.n_infinite == 2
    n_points = 4096
    x, n = _points(n_points)
    table = _pmf_table(tree, x, n, n_points)
    np.testing.assert_allclose(table.sum(1), 1.0, rtol=1e-5)
    u = mi.Float(np.random.default_rng(2).random(n_points).astype(np.float32))
    index, prob, _ = tree.sample(x, n, u)
    index = np.array(index)
    assert (index < tree.n_emitters).all()
    np.testing.assert_allclose(np.array(prob), table[np.arange(n_points), index], rtol=1e-5)


def omni_scene():
    """The room lit only by emitters that shine every way: three sphere lights and two
    point lights (the tree then leaves the cone term out of its importance)."""
    lamps = {f"lamp{i}": _area(rgb, {"type": "sphere", "center": c, "radius": 0.1})
             for i, (c, rgb) in enumerate((([-1.2, 1.0, 0.3], [9, 8, 6]),
                                           ([0.8, 0.4, 0.9], [2, 3, 9]),
                                           ([0.2, 2.0, -1.0], [12, 4, 2])))}
    points = {f"point{i}": {"type": "point", "position": pos,
                            "intensity": {"type": "rgb", "value": rgb}}
              for i, (pos, rgb) in enumerate((([1.6, 1.4, 0.0], [3, 3, 3]),
                                              ([-0.4, 0.3, 1.5], [1, 2, 1])))}
    return {"type": "scene", "sensor": perspective(8, origin=(0, 1.5, 4.0), target=(0, 0.5, 0)),
            **floor_wall_cube(), **lamps, **points}


def test_omnidirectional_tree_drops_the_cone_term_exactly():
    """A tree whose emitters all shine every way leaves the cone term out: its pmf equals the
    full importance's (the same tree with the cone term forced on) at every point, sums to one
    and equals the descent's probability."""
    scene = mi.load_dict(omni_scene())
    fast = LightTreeSampler(scene, mix=0.01)
    full = LightTreeSampler(scene, mix=0.01)
    assert not fast._cones and fast.n_finite == 5
    full._cones = True
    n_points = 4096
    x, n = _points(n_points, seed=8)
    table = _pmf_table(fast, x, n, n_points)
    assert table.std(0).min() > 0.01 and table.std(1).min() > 0.01  # steered, not uniform
    np.testing.assert_allclose(table, _pmf_table(full, x, n, n_points), rtol=1e-5)
    np.testing.assert_allclose(table.sum(1), 1.0, rtol=1e-5)
    u = mi.Float(np.random.default_rng(9).random(n_points).astype(np.float32))
    index, prob, _ = map(np.array, fast.sample(x, n, u))
    np.testing.assert_array_equal(index, np.array(full.sample(x, n, u)[0]))
    np.testing.assert_allclose(prob, table[np.arange(n_points), index], rtol=1e-5)
    # and a tree with a cone anywhere keeps the cone term
    assert LightTreeSampler(mi.load_dict(many_kinds(res=8)))._cones


def test_choice_frequencies_follow_pmf(kinds_scene):
    """200k choices at one point: chi-square against the pmf, 1e-3 false-alarm level."""
    tree = LightTreeSampler(kinds_scene, mix=0.01)
    x, n = mi.Point3f(0.3, 0.1, 0.5), mi.Vector3f(0, 1, 0)
    pmf = _pmf_table(tree, x, n, 1)[0]
    draws = 200_000
    u = mi.Float(np.random.default_rng(3).random(draws).astype(np.float32))
    index, _, _ = tree.sample(dr.gather(mi.Point3f, x, dr.zeros(mi.UInt32, draws)),
                           dr.gather(mi.Vector3f, n, dr.zeros(mi.UInt32, draws)), u)
    counts = np.bincount(np.array(index), minlength=tree.n_emitters)
    expected = pmf * draws
    assert expected.min() > 5  # every cell usable by the chi-square approximation
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # chi-square with 6 dof: P(chi2 > 22.46) = 1e-3
    assert chi2 < 22.46, (counts, expected)


def test_uniform_mix_is_uniform(kinds_scene):
    tree = LightTreeSampler(kinds_scene, mix=1.0)
    x, n = _points(64)
    table = _pmf_table(tree, x, n, 64)
    finite = np.array(tree._leaf_of) != 0xFFFFFFFF
    # pbrt's split: each infinite light 1/(n_inf + 1), the tree the rest, here uniform.
    np.testing.assert_allclose(table[:, ~finite], 1 / 3, rtol=1e-6)
    np.testing.assert_allclose(table[:, finite], (1 / 3) / 5, rtol=1e-5)


def test_bound_never_excludes_a_reaching_emitter(kinds_scene):
    """mix = 0: wherever an emitter sends light towards a point (Mitsuba's own
    sample_direction gives a nonzero weight), the tree's probability is > 0; and the
    side-facing rectangle, seen from behind, gets exactly 0."""
    tree = LightTreeSampler(kinds_scene, mix=0.0)
    n_points = 2048
    x, n = _points(n_points, seed=4)
    table = _pmf_table(tree, x, n, n_points)
    emitters = kinds_scene.emitters()
    rng = np.random.default_rng(5)
    for i, e in enumerate(emitters):
        it = dr.zeros(mi.Interaction3f, n_points)
        it.p = x
        u = rng.random((n_points, 2)).astype(np.float32)
        ds, w = e.sample_direction(it, mi.Point2f(u[:, 0], u[:, 1]))
        reaches = np.array(dr.max(w) > 0) & (np.abs(np.array(dr.dot(ds.d, n))) > 1e-3)
        assert (table[reaches, i] > 0).all(), e
    # Points 1 behind the side rectangle (it faces +x from x = -2): outside its cone.
    side = [i for i, e in enumerate(emitters)
            if e.get_shape() is not None and float(e.get_shape().bbox().min.x) < -1.9][0]
    yz = rng.uniform(-0.3, 0.3, (256, 2)).astype(np.float32)
    x = mi.Point3f(-3.0, mi.Float(0.8 + yz[:, 0]), mi.Float(0.5 + yz[:, 1]))
    assert (_pmf_table(tree, x, dr.gather(mi.Vector3f, n, dr.arange(mi.UInt32, 256)),
                       256)[:, side] == 0).all()


def test_one_sided_bound_keeps_front_emitters_and_drops_those_behind(kinds_scene):
    """one_sided (a BSDF without transmission), mix = 0: every emitter that sends light to
    the front of the surface (dot(d, n) > 0) keeps a probability > 0; the point light, where
    wholly behind, is chosen far less often than by the two-sided bound (not never: where
    both children of a node have zero importance the choice follows the counts)."""
    tree = LightTreeSampler(kinds_scene, mix=0.0)
    n_points = 2048
    x, n = _points(n_points, seed=4)
    m = tree.n_emitters
    lane = dr.arange(mi.UInt32, n_points * m)
    point, index = lane // m, lane % m
    table = np.array(tree.pmf(dr.gather(mi.Point3f, x, point), dr.gather(mi.Vector3f, n, point),
                              index, one_sided=True)).reshape(n_points, m)
    np.testing.assert_allclose(table.sum(1)[table.sum(1) > 0], 1.0, rtol=1e-5)
    rng = np.random.default_rng(5)
    nn = np.array(n).T.reshape(-1, 3)
    for i, e in enumerate(kinds_scene.emitters()):
        it = dr.zeros(mi.Interaction3f, n_points)
        it.p = x
        u = rng.random((n_points, 2)).astype(np.float32)
        ds, w = e.sample_direction(it, mi.Point2f(u[:, 0], u[:, 1]))
        d = np.array(ds.d).T.reshape(-1, 3)
        front = np.array(dr.max(w) > 0) & ((d * nn).sum(1) > 1e-3)
        assert (table[front, i] > 0).all(), e
        if e.class_name() == "PointLight":
            p = np.array(tuple(e.bbox().min))
            behind = ((p - np.array(x).T.reshape(-1, 3)) * nn).sum(1) < -1e-3
            two = _pmf_table(tree, x, n, n_points)
            assert behind.any() and table[behind, i].mean() < 0.5 * two[behind, i].mean()


def test_leaf_powers_are_the_emitted_flux(kinds_scene):
    """The powers that steer the tree against closed forms: a one-sided rectangle of area A
    and radiance L emits π A L, a sphere of radius r 4π² r² L, a point light 4π I (mean over
    RGB). Area lights take the uv-grid route, the point and spot light sample_ray's."""
    emitters = light_sampler._in_dr_order(kinds_scene, np.array(
        dr.reinterpret_array(mi.UInt32, kinds_scene.emitters_dr()), np.int64))
    finite = [i for i, e in enumerate(emitters)
              if not mi.has_flag(e.flags(), mi.EmitterFlags.Infinite)]
    power = light_sampler._powers(kinds_scene, emitters, finite)
    expected = {"down": math.pi * 0.8 ** 2 * 17 / 3, "side": math.pi * 0.6 ** 2 * 14 / 3,
                "bulb": 4 * math.pi ** 2 * 0.08 ** 2 * 34 / 3, "point": 4 * math.pi * 7 / 3}
    got = {}
    for k, i in enumerate(finite):
        e = emitters[i]
        if e.class_name() == "PointLight":
            got["point"] = power[k]
        elif e.get_shape() is not None:
            lo = np.array(e.get_shape().bbox().min)
            got["bulb" if e.get_shape().class_name() == "Sphere" else
                "side" if lo[0] < -1.9 else "down"] = power[k]
    for name, value in expected.items():
        # uv grid: exact for uniform radiance; sample_ray: 1,024 stratified samples
        assert got[name] == pytest.approx(value, rel=1e-3 if name == "point" else 1e-5), name


def test_render_traces_its_loop_once(kinds_scene):
    """Every emitter's sample_direction is traced once per frame (twice cost ~0.3 s a frame
    on scenes/stress/many_lamps.xml): no width-1 loop state makes Dr.Jit re-trace the loop."""
    calls = []
    original = LightTreeSampler.sample_emitter_direction

    def counted(self, *args):
        calls.append(1)
        return original(self, *args)

    mp = pytest.MonkeyPatch()
    mp.setattr(LightTreeSampler, "sample_emitter_direction", counted)
    try:
        mi.render(kinds_scene, integrator=mi.load_dict({"type": "light_tree_path"}), spp=1)
    finally:
        mp.undo()
    assert len(calls) == 1


@pytest.mark.parametrize("params", [{}, {"emission_spp": 8}])
def test_frozen_frames_replay_the_seed_they_are_given(kinds_scene, params):
    """Frames are recorded once (dr.freeze) and then replayed without tracing: every frame,
    recorded or replayed, is the image that an unfrozen render of its seed gives, and frames
    of other seeds differ (the emission rays' seed too)."""
    integ = mi.load_dict({"type": "light_tree_path", **params})
    seeds = (3, 4, 5, 6)
    with dr.scoped_set_flag(dr.JitFlag.KernelFreezing, False):
        want = [np.array(mi.render(kinds_scene, integrator=integ, spp=2, seed=k)) for k in seeds]
    assert integ._frozen.n_recordings == 0
    got = [np.array(mi.render(kinds_scene, integrator=integ, spp=2, seed=k)) for k in seeds]
    assert 1 <= integ._frozen.n_recordings < len(seeds)  # the last frames were replays
    assert_nontrivial(want[0])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    assert np.abs(want[0] - want[1]).max() > 1e-3


def test_bad_parameters():
    with pytest.raises(ValueError, match="'mix' = 1.5"):
        lightcuts.load_dict({"type": "light_tree_path", "mix": 1.5})
    with pytest.raises(ValueError, match="'max_depth' = -2"):
        lightcuts.load_dict({"type": "light_tree_path", "max_depth": -2})
    with pytest.raises(ValueError, match="unknown parameter"):
        lightcuts.load_dict({"type": "light_tree_path", "max_detph": 4})
    with pytest.raises(ValueError, match="'split' = 0.6"):
        lightcuts.load_dict({"type": "light_tree_path", "split": 0.6})
    with pytest.raises(ValueError, match="'emission_spp' = -1"):
        lightcuts.load_dict({"type": "light_tree_path", "emission_spp": -1})
    with pytest.raises(ValueError, match="'emission_spp' = 70000 .*65536"):
        lightcuts.load_dict({"type": "light_tree_path", "emission_spp": 70000})


# -- same expected image as Mitsuba's path ------------------------------------------------------
def _t_critical(alpha, dof):
    """Two-sided critical value of Student's t (numerical integration of its density)."""
    t = np.linspace(0.0, 60.0, 600_001)
    log_c = math.lgamma((dof + 1) / 2) - math.lgamma(dof / 2) - 0.5 * math.log(dof * math.pi)
    pdf = np.exp(log_c - (dof + 1) / 2 * np.log1p(t * t / dof))
    cdf = np.concatenate([[0.0], np.cumsum((pdf[1:] + pdf[:-1]) / 2 * (t[1] - t[0]))])
    tail = 2.0 * (0.5 - cdf)
    return float(t[np.argmax(tail < alpha)])


def _renders(scene, integrator, seeds):
    """One render per seed. ``path`` in ``dr.freeze`` (seed opaque: recorded once, then
    replayed), as light_tree_path freezes its own frames: re-tracing path's loop every frame
    was most of these tests' time."""
    if getattr(integrator, "PLUGIN", None) == "light_tree_path":
        return [mi.render(scene, integrator=integrator, seed=s) for s in seeds]

    @dr.freeze
    def render(seed):
        img = mi.render(scene, integrator=integrator, seed=seed)
        scene.sensors()[0].sampler().seed(0, 1)  # leave no lazy sampler state to evaluate
        return img
    with no_collection():
        return [render(dr.opaque(mi.UInt32, s)) for s in seeds]


def _block_means(scene, integrator, seeds, block):
    imgs = np.stack([np.array(img) for img in _renders(scene, integrator, seeds)])
    assert np.isfinite(imgs).all()
    k, h, w, c = imgs.shape
    return imgs.reshape(k, h // block, block, w // block, block, c).mean((2, 4)).reshape(k, -1)


def assert_same_expectation(scene, max_depth=6, seeds=16, block=8, ours_params=None, **params):
    """Welch's t on every block mean (and channel) of ``seeds`` renders per integrator; the
    critical value is Bonferroni-corrected over all blocks for FAMILY_ALPHA. ``params`` go
    to both integrators, ``ours_params`` to light_tree_path only."""
    ours = mi.load_dict({"type": "light_tree_path", "max_depth": max_depth, **params,
                         **(ours_params or {})})
    path = mi.load_dict({"type": "path", "max_depth": max_depth, **params})
    a = _block_means(scene, ours, range(seeds), block)
    b = _block_means(scene, path, range(1000, 1000 + seeds), block)
    se = np.sqrt(a.var(0, ddof=1) / seeds + b.var(0, ddof=1) / seeds)
    # Blocks with no variance in either beyond rounding (a sky seen directly, summed from
    # emission_spp rays) are exact in both: they must agree to rounding.
    live = se > 1e-6 * np.maximum(np.abs(a.mean(0)), np.abs(b.mean(0)))
    np.testing.assert_allclose(a.mean(0)[~live], b.mean(0)[~live], rtol=1e-5, atol=1e-7)
    t = np.abs(a.mean(0) - b.mean(0))[live] / se[live]
    crit = _t_critical(FAMILY_ALPHA / max(live.sum(), 1), 2 * seeds - 2)
    assert t.max() < crit, (t.max(), crit, int(np.argmax(t)))
    return t.max(), crit


def test_matches_path_cornell_box(repo):
    scene = mi.load_file(str(repo / "scenes/cornell_box.xml"), res=32, spp=16)
    assert_same_expectation(scene)


def test_matches_path_many_kinds(kinds_scene):
    assert_same_expectation(kinds_scene)


def test_splitting_matches_path_many_kinds(kinds_scene):
    assert_same_expectation(kinds_scene, ours_params={"split": 0.2})


@pytest.mark.parametrize("split", [0.05, 0.2, 0.5])
def test_split_probabilities_match_pmf(kinds_scene, split):
    """sample_split's two choices carry the pmf of their emitters (the walk that leaves the
    split node's factor out), the pmf then sums to the expected number of samples (1 to 2),
    and over many draws each emitter is chosen as often as its pmf says (so that weighting
    each sample by 1 / its probability is unbiased)."""
    tree = LightTreeSampler(kinds_scene, mix=0.01, split=split)
    n_points = 1024
    x, n = _points(n_points, seed=6)
    table = _pmf_table(tree, x, n, n_points)
    assert (table.sum(1) >= 1 - 1e-5).all() and (table.sum(1) <= 2 + 1e-5).all()
    rng = np.random.default_rng(7)
    draws = 200
    # every draw at every point in one launch: lane = draw · n_points + point
    lanes = np.tile(np.arange(n_points), draws)
    rep = mi.UInt32(lanes.astype(np.uint32))
    u = [mi.Float(rng.random(n_points * draws).astype(np.float32)) for _ in range(2)]
    ia, pa, _, ib, pb, _ = map(np.array, tree.sample_split(
        dr.gather(mi.Point3f, x, rep), dr.gather(mi.Vector3f, n, rep), *u))
    assert (pa > 0).all()
    np.testing.assert_allclose(pa, table[lanes, ia], rtol=1e-4)
    two = pb > 0
    assert (ia[two] != ib[two]).all()
    np.testing.assert_allclose(pb[two], table[lanes[two], ib[two]], rtol=1e-4)
    counts = np.zeros_like(table)
    np.add.at(counts, (lanes, ia), 1)
    np.add.at(counts, (lanes[two], ib[two]), 1)
    # binomial counts per (point, emitter): 6 sigma over all cells
    sigma = np.sqrt(draws * table * (1 - np.minimum(table, 1)) + 1e-12)
    assert (np.abs(counts - draws * table) <= 6 * sigma + 1).all()


# -- every BSDF Mitsuba ships ------------------------------------------------------------------
def test_every_bsdf_matches_path(repo, monkeypatch):
    monkeypatch.chdir(repo)
    scene = mi.load_dict(bsdf_grid_scene())
    assert_same_expectation(scene, block=6)


def test_hide_emitters_matches_path(kinds_scene):
    assert_same_expectation(kinds_scene, seeds=8, hide_emitters=True)


def tiny_lamps(res=16, spp=4, sky=True):
    """A floor under a dim rectangle light, seen with two bright sphere lamps that each cover
    a few percent of a pixel (the street's sub-pixel lamps) and a sky (emission the camera
    rays miss into; without it the emission rays visit only the positions near the lamps)."""
    d = {"type": "scene", "sensor": perspective(res, origin=(0, 1.0, 3.0), target=(0, 0.6, 0),
                                                   spp=spp, fov=40),
            "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(3),
                      "bsdf": diffuse()},
            "lamp_a": _area([400, 300, 200], {"type": "sphere", "center": [0.3, 0.8, 0],
                                              "radius": 0.015}),
            "lamp_b": _area([200, 300, 500], {"type": "sphere", "center": [-0.4, 0.5, -0.5],
                                              "radius": 0.02}),
            "panel": _area([1, 1, 1], {"type": "rectangle", "to_world": T().translate(
                [0, 2.5, 0]).rotate([1, 0, 0], 90).scale(0.5)}),
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.2, 0.3]}}}
    if not sky:
        del d["sky"]
    return d


@pytest.mark.parametrize("sky", [True, False])
def test_emission_spp_matches_path(sky):
    """With ``emission_spp`` the directly seen emission comes from the extra camera rays and
    the paths leave it out: the expected image is still path's (Welch's t per 4² block, as
    above; a scale error or emission counted twice moves the lamps' blocks by ≥ 100%, ~10
    standard errors at 8 seeds), and the lamp pixels' variance across seeds falls: 64
    emission rays against 4 paths a pixel should cut the coverage noise ~16×; asserted > 4×."""
    scene = mi.load_dict(tiny_lamps(sky=sky))
    ref, hidden = (np.array(mi.render(scene, integrator=mi.load_dict(
        {"type": "path", "hide_emitters": h}), spp=256)) for h in (False, True))
    scene.sensors()[0].sampler().set_sample_count(4)  # mi.render's spp stays in the sampler
    assert_nontrivial(ref)
    lamps = (ref - hidden).max(-1) > 5 * np.median(ref.max(-1))
    assert 1 <= lamps.sum() <= 8, lamps.sum()  # sub-pixel lamps, each in a pixel or two
    assert_same_expectation(scene, seeds=8, block=4, ours_params={"emission_spp": 64})
    variances = []
    for params in ({}, {"emission_spp": 64}):
        integ = mi.load_dict({"type": "light_tree_path", **params})
        imgs = np.stack([np.array(img) for img in _renders(scene, integ, range(16))])
        variances.append(imgs[:, lamps].var(0).sum())
    assert variances[1] < variances[0] / 4, variances


def test_emission_spp_off_with_hidden_emitters_and_undeveloped_frames(kinds_scene):
    """``hide_emitters`` leaves nothing for the emission rays (the image is the one without
    them, bit for bit), and a render that does not develop keeps the paths' own emission."""
    plain = mi.load_dict({"type": "light_tree_path", "hide_emitters": True})
    extra = mi.load_dict({"type": "light_tree_path", "hide_emitters": True, "emission_spp": 16})
    a, b = (np.array(mi.render(kinds_scene, integrator=i, spp=2, seed=3)) for i in (plain, extra))
    assert_nontrivial(a)
    np.testing.assert_array_equal(a, b)
    integ = mi.load_dict({"type": "light_tree_path", "emission_spp": 16})
    film = kinds_scene.sensors()[0].film()
    integ.render(kinds_scene, seed=3, spp=2, develop=False)
    mine = np.array(film.develop())
    ref = mi.load_dict({"type": "light_tree_path"})
    ref.render(kinds_scene, seed=3, spp=2, develop=False)
    np.testing.assert_array_equal(mine, np.array(film.develop()))


def test_projector_matches_path():
    """A ``projector`` (a textured perspective spot, no bounding box in Mitsuba) is a point
    leaf at its position, emitting every way; the image is path's."""
    tex = np.float32([[[1, .2, .2], [.2, 1, .2]], [[.2, .2, 1], [.7, .7, .7]]])
    d = {"type": "scene", "sensor": perspective(16, spp=8),
         "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2),
                   "bsdf": diffuse()},
         "cube": {"type": "cube", "to_world": T().translate([0, 0.3, 0]).scale(0.3),
                  "bsdf": diffuse((0.7, 0.5, 0.3))},
         "projector": {"type": "projector", "fov": 50, "scale": 16.0,
                       "to_world": T().look_at(origin=[0.8, 2.0, 0.5], target=[0, 0, 0],
                                               up=[0, 1, 0]),
                       "irradiance": {"type": "bitmap", "bitmap": mi.Bitmap(tex),
                                      "filter_type": "nearest"}},
         "point": {"type": "point", "position": [-1.0, 1.5, 1.0],
                   "intensity": {"type": "rgb", "value": [1, 1, 1]}}}
    scene = mi.load_dict(d)
    tree = LightTreeSampler(scene)
    lo = tree.node_bounds["lo"][:tree.n_finite]
    assert np.isclose(lo, [0.8, 2.0, 0.5], atol=1e-6).all(1).any()
    assert_nontrivial(np.array(mi.render(scene, integrator=mi.load_dict({"type": "path"}))))
    assert_same_expectation(scene, seeds=8, block=4)


def test_medium_is_refused_by_name():
    """No volumetric path here: a medium is refused (one line naming it) at load and at
    render, never rendered as vacuum."""
    fog = {"type": "homogeneous", "id": "fog", "sigma_t": 0.5, "albedo": 0.8}
    d = {"type": "scene", "integrator": {"type": "light_tree_path"},
         "sensor": perspective(8, spp=1),
         "ball": {"type": "sphere", "radius": 0.5, "interior": fog, "bsdf": {"type": "null"}},
         "lamp": {"type": "point", "position": [0, 2, 0]}}
    match = r"^light_tree_path: participating medium 'fog' \(homogeneous\) on the interior " \
        r"of shape 'ball' is not supported"
    with pytest.raises(ValueError, match=match):
        lightcuts.load_dict(d)
    scene = mi.load_dict(dict(d, integrator={"type": "path"}))
    with pytest.raises(ValueError, match=match):
        lightcuts.render(scene, integrator=lightcuts.load_dict({"type": "light_tree_path"}))


@pytest.mark.parametrize("lights", ["none", "envmap", "point"])
def test_degenerate_light_sets(repo, monkeypatch, lights):
    """No emitter renders black; a single emitter (infinite, or the tree's only leaf) is
    always chosen."""
    monkeypatch.chdir(repo)
    d = {"type": "scene", "sensor": perspective(8, spp=4),
         "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2),
                   "bsdf": diffuse()}}
    if lights == "envmap":
        d["sky"] = {"type": "envmap", "filename": "scenes/textures/sky_soft.exr"}
    elif lights == "point":
        d["lamp"] = {"type": "point", "position": [0, 1, 0]}
    scene = mi.load_dict(d)
    img = np.array(mi.render(scene, integrator=mi.load_dict({"type": "light_tree_path"})))
    assert np.isfinite(img).all()
    if lights == "none":
        assert (img == 0).all()
    else:
        assert img.max() > 0
        tree = LightTreeSampler(scene)
        x, n = _points(16)
        np.testing.assert_allclose(_pmf_table(tree, x, n, 16), 1.0, rtol=1e-6)


def test_tree_cache_is_per_scene_not_per_address():
    """Scenes loaded one after another, each freed before the next (so addresses get reused;
    how often depends on the allocator) with as many emitters, each get their own tree: the
    cache once keyed by id(scene) and the emitter count could serve a freed scene's tree.
    The next scene's description is built before the last scene is freed, so that few other
    objects take its address first (measured: 21 of 40 loads reused one, from the 7th on,
    where building it after the collection reused 12, from the 26th on); the loop stops at
    the third reuse (a collection a load is most of the test's time), and must see one."""
    import gc

    integ = mi.load_dict({"type": "light_tree_path"})
    addresses, reused, scene = set(), 0, None
    for k in range(40):
        x = 0.1 * k
        description = {"type": "scene", "floor": {"type": "rectangle"},
                       "lamp": {"type": "point", "position": [x, 1.0, 0.0]}}
        if scene is not None:
            del scene, tree
            gc.collect()
        scene = mi.load_dict(description)
        reused += id(scene) in addresses
        addresses.add(id(scene))
        tree = integ.light_tree(scene)
        assert float(tree.node_bounds["lo"][tree.root, 0]) == pytest.approx(x, abs=1e-6), reused
        assert integ.light_tree(scene) is tree  # and a hit while the scene lives
        if reused == 3:
            break
    assert reused > 0, "no scene reused a freed scene's address: the test saw nothing"
    del scene, tree
    integ.invalidate()


def test_benchmark_runs(tmp_path):
    """benchmarks/light_tree_path.py at tiny sizes (its numbers are in the report, not here)."""
    from test_scripts import run

    out = run("light_tree_path.py", "--quick", "--out", tmp_path)
    assert "## (a) Cornell box" in out and "## (b) many_lamps.xml" in out
    assert "nan" not in out.lower()


# -- the builder's leaf bounds (lightcuts/tree/builder.py: cone_angles, bounds) ----------------
def _angle(a, b):
    return np.arccos(np.clip((a * b).sum(-1) / np.linalg.norm(a, axis=-1)
                             / np.linalg.norm(b, axis=-1), -1, 1))


def test_builder_leaf_cones_and_boxes_are_bounded():
    """Leaves given boxes and cone half-angles: every node's box holds its children's (the
    leaves' the given boxes), every node's cone its children's (the leaves' the given)."""
    from lightcuts.tree.builder import build_tree

    rng = np.random.default_rng(7)
    n = 300
    lo = rng.uniform(-5, 5, (n, 3))
    hi = lo + rng.uniform(0, 0.5, (n, 3))
    ax = rng.normal(size=(n, 3))
    ang = np.where(rng.random(n) < 0.1, np.pi, rng.uniform(0, 1.2, n))
    tree = build_tree(0.5 * (lo + hi), rng.random((n, 3)), ax, scene_diagonal=10.0,
                      cone_angles=ang, bounds=(lo, hi))
    assert (tree.bbox_min[:n] <= lo).all() and (tree.bbox_max[:n] >= hi).all()
    cone = np.arccos(tree.cone_cos.astype(np.float64))
    axis = tree.cone_axis.astype(np.float64)
    assert (cone[:n] >= ang - 1e-12).all()
    for child in (tree.left[n:], tree.right[n:]):
        assert (tree.bbox_min[n:] <= tree.bbox_min[child]).all()
        assert (tree.bbox_max[n:] >= tree.bbox_max[child]).all()
        full = cone[n:] >= np.pi
        need = _angle(axis[n:], axis[child]) + cone[child]
        assert (full | (need <= cone[n:] + 1e-6)).all()


def test_builder_zero_cones_and_point_boxes_give_the_same_tree():
    from lightcuts.tree.builder import build_tree

    rng = np.random.default_rng(8)
    pos, rgb, ax = rng.normal(size=(500, 3)), rng.random((500, 3)), rng.normal(size=(500, 3))
    a = build_tree(pos, rgb, ax, scene_diagonal=3.0)
    b = build_tree(pos, rgb, ax, scene_diagonal=3.0, cone_angles=np.zeros(500),
                   bounds=(pos, pos))
    for k, v in a.__dict__.items():
        assert np.array_equal(v, b.__dict__[k]), k


def test_builder_orientation_steers_clustering():
    """Four lamps in a row facing up, down, up, down: with the cone term (a large scene, so
    c² (1 − cos β)² outweighs 0.1 of spacing) the same-facing ones pair up; without axes
    the neighbours do."""
    from lightcuts.tree.builder import build_tree

    pos = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])
    ax = np.array([[0.0, 1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0]])
    rgb = np.ones((4, 3))

    def pairs(tree):
        return {frozenset((int(tree.left[k]), int(tree.right[k]))) for k in range(4, 7)
                if tree.left[k] < 4 and tree.right[k] < 4}

    assert pairs(build_tree(pos, rgb, ax, scene_diagonal=16.0,
                            cone_angles=np.full(4, 0.1))) == {frozenset((0, 2)),
                                                              frozenset((1, 3))}
    assert pairs(build_tree(pos, rgb)) == {frozenset((0, 1)), frozenset((2, 3))}
    # pbrt-v4's factor (merging opposite faces costs ~4× merging alike ones) on a 0.1 × 0.12
    # rectangle: alike lamps 0.12 apart pair up, not the opposite ones 0.1 apart
    pos = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0, 0.12], [0.1, 0, 0.12]])
    ax = np.array([[0.0, 1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0]])
    assert pairs(build_tree(pos, rgb, ax, cone_angles=np.full(4, 0.1),
                            cost="pbrt")) == {frozenset((0, 2)), frozenset((1, 3))}
    assert pairs(build_tree(pos, rgb)) == {frozenset((0, 1)), frozenset((2, 3))}


def test_builder_pbrt_cost_of_omnidirectional_lights_is_spatial():
    """Sphere-covering cones make pbrt's factor 1: the same topology as without any axes
    (where the additive term would add 4c² to every merge and swamp the distances)."""
    from lightcuts.tree.builder import build_tree

    rng = np.random.default_rng(9)
    n = 400
    lo = rng.uniform(-20, 20, (n, 3))
    hi = lo + rng.uniform(0, 0.2, (n, 3))
    rgb = rng.random((n, 3))
    a = build_tree(0.5 * (lo + hi), rgb, rng.normal(size=(n, 3)), cone_angles=np.full(n, np.pi),
                   bounds=(lo, hi), cost="pbrt")
    b = build_tree(0.5 * (lo + hi), rgb, bounds=(lo, hi))
    np.testing.assert_array_equal(a.left, b.left)
    np.testing.assert_array_equal(a.right, b.right)
    assert (a.cone_cos == -1).all()


def test_builder_rejects_bad_leaf_bounds():
    from lightcuts.tree.builder import build_tree

    pos, rgb, ax = np.zeros((2, 3)), np.ones((2, 3)), np.ones((2, 3))
    with pytest.raises(ValueError, match="need axes"):
        build_tree(pos, rgb, cone_angles=[0.0, 0.0])
    with pytest.raises(ValueError, match="cone_angles must have shape"):
        build_tree(pos, rgb, ax, cone_angles=[0.0])
    with pytest.raises(ValueError, match=">= 0"):
        build_tree(pos, rgb, ax, cone_angles=[0.0, -1.0])
    with pytest.raises(ValueError, match="contain its position"):
        build_tree(pos, rgb, bounds=(np.ones((2, 3)), np.ones((2, 3))))
    with pytest.raises(ValueError, match="bounds must be"):
        build_tree(pos, rgb, bounds=(np.zeros((1, 3)), np.zeros((2, 3))))
    with pytest.raises(ValueError, match="unknown cost"):
        build_tree(pos, rgb, ax, cost="sah")
    with pytest.raises(ValueError, match="needs axes"):
        build_tree(pos, rgb, cost="pbrt")
    with pytest.raises(ValueError, match="falloff_angles"):
        build_tree(pos, rgb, ax, cost="pbrt", falloff_angles=[0.0])
    with pytest.raises(ValueError, match="for cost 'pbrt'"):
        build_tree(pos, rgb, ax, falloff_angles=[0.0, 0.0])


def test_tree_cache_survives_a_recycled_address(monkeypatch):
    """Every object at the same (simulated) address, as after a freed scene's memory is
    reused: a second scene with as many emitters still gets its own tree."""
    import sys

    from lightcuts.integrators import scene_cache

    integ = mi.load_dict({"type": "light_tree_path"})
    for module in (scene_cache, sys.modules[type(integ).__module__]):
        monkeypatch.setattr(module, "id", lambda obj: 42, raising=False)
    for x in (0.5, -0.7):
        scene = mi.load_dict({"type": "scene",
                              "lamp": {"type": "point", "position": [x, 1.0, 0.0]}})
        tree = integ.light_tree(scene)
        assert float(tree.node_bounds["lo"][tree.root, 0]) == pytest.approx(x, abs=1e-6)

"""Tests of the light-tree builder (lightcuts.tree.builder): structure, bounds, representatives,
determinism, quality against the exact greedy build, degenerate inputs and input checks."""
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lightcuts.tree.builder as lt
from greedy_tree import GREEDY_MAX_LIGHTS, build_tree_greedy, greedy

SD = math.sqrt(3.0)  # diagonal of the unit cube the random scenes live in


def scene(n, seed=0, axes=True, spread=1.0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, 1.0, (n, 3))
    rgb = np.exp(rng.normal(0.0, spread, (n, 1))) * rng.uniform(0.2, 1.0, (n, 3))
    ax = None
    if axes:
        ax = rng.normal(size=(n, 3))
        ax /= np.linalg.norm(ax, axis=1)[:, None]
    return pos, rgb, ax


def ancestors(tree, start):
    """Yields (member, ancestor) index arrays level by level: every start node paired with each
    of its proper ancestors."""
    member = np.asarray(start)
    cur = tree.parent[member].astype(np.int64)
    while True:
        live = cur >= 0
        if not live.any():
            return
        member, cur = member[live], cur[live]
        yield member, cur
        cur = tree.parent[cur].astype(np.int64)


def check_tree(tree, pos, rgb, axes=None):
    """Every structural and bounding invariant of a LightTree built from these inputs."""
    n = pos.shape[0]
    m = 2 * n - 1
    assert tree.n_lights == n
    for name, dtype, shape in [("left", np.int32, (m,)), ("right", np.int32, (m,)),
                               ("parent", np.int32, (m,)), ("rep", np.int32, (m,)),
                               ("rep_child", np.int8, (m,)), ("intensity", np.float32, (m, 3)),
                               ("scalar", np.float32, (m,)), ("bbox_min", np.float32, (m, 3)),
                               ("bbox_max", np.float32, (m, 3))]:
        arr = getattr(tree, name)
        assert arr.dtype == dtype and arr.shape == shape, name
    for arr in (tree.intensity, tree.scalar, tree.bbox_min, tree.bbox_max):
        assert np.isfinite(arr).all()
    assert tree.root == m - 1
    leaves, inner = np.arange(n), np.arange(n, m)

    # Leaves are the lights in input order; every node but the root is a child exactly once and
    # children precede parents, so following children from the root reaches each light once.
    assert (tree.left[:n] == -1).all() and (tree.right[:n] == -1).all()
    assert (tree.rep[:n] == leaves).all() and (tree.rep_child[:n] == -1).all()
    assert (tree.left[n:] < inner).all() and (tree.right[n:] < inner).all()
    assert (tree.left[n:] >= 0).all() and (tree.right[n:] >= 0).all()
    child_count = np.bincount(np.concatenate((tree.left[n:], tree.right[n:])), minlength=m)
    assert (child_count[:-1] == 1).all() and child_count[-1] == 0
    assert (tree.parent[tree.left[n:]] == inner).all()
    assert (tree.parent[tree.right[n:]] == inner).all()
    assert tree.parent[tree.root] == -1

    # Depth of every leaf by walking up; the deepest is the tree depth.
    depth = np.zeros(n, np.int64)
    for member, _ in ancestors(tree, leaves):
        depth[member] += 1
    assert tree.depth == (depth.max() if n > 1 else 0)

    # Intensities add up, pairwise and over the whole tree.
    np.testing.assert_allclose(tree.intensity[n:], tree.intensity[tree.left[n:]].astype(float)
                               + tree.intensity[tree.right[n:]], rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(tree.intensity[tree.root], rgb.sum(axis=0), rtol=1e-5)
    np.testing.assert_allclose(tree.intensity[:n], rgb, rtol=1e-6)
    np.testing.assert_allclose(tree.scalar, tree.intensity.astype(float).sum(axis=1),
                               rtol=1e-5, atol=1e-30)

    # Boxes: a parent box contains its children's exactly; every light lies in all its
    # ancestors' boxes (exact float64 position, no tolerance).
    for child in (tree.left[n:], tree.right[n:]):
        assert (tree.bbox_min[n:] <= tree.bbox_min[child]).all()
        assert (tree.bbox_max[n:] >= tree.bbox_max[child]).all()
    assert (tree.bbox_min[:n] <= pos).all() and (tree.bbox_max[:n] >= pos).all()
    for member, anc in ancestors(tree, leaves):
        assert (tree.bbox_min[anc] <= pos[member]).all()
        assert (tree.bbox_max[anc] >= pos[member]).all()

    # Representative: shared with exactly the child named by rep_child, and a member light.
    assert np.isin(tree.rep_child[n:], (0, 1)).all()
    shared = np.where(tree.rep_child[n:] == 0, tree.rep[tree.left[n:]],
                      tree.rep[tree.right[n:]])
    other = np.where(tree.rep_child[n:] == 0, tree.rep[tree.right[n:]],
                     tree.rep[tree.left[n:]])
    assert (tree.rep[n:] == shared).all() and (tree.rep[n:] != other).all()
    # Walk up from each inner node's representative light: the walk must meet the node.
    found = np.zeros(m, bool)
    found[:n] = True
    cur = tree.rep[n:].astype(np.int64)
    target = inner.copy()
    while cur.size:
        hit = cur == target
        found[target[hit]] = True
        cur, target = tree.parent[cur[~hit]].astype(np.int64), target[~hit]
        alive = cur >= 0
        cur, target = cur[alive], target[alive]
    assert found.all(), "representative outside its cluster"

    if axes is None:
        assert tree.cone_axis is None and tree.cone_cos is None
        return
    assert tree.cone_axis.dtype == np.float32 and tree.cone_axis.shape == (m, 3)
    assert tree.cone_cos.dtype == np.float32 and tree.cone_cos.shape == (m,)
    assert np.isfinite(tree.cone_axis).all() and np.isfinite(tree.cone_cos).all()
    np.testing.assert_allclose(np.linalg.norm(tree.cone_axis, axis=1), 1.0, atol=1e-6)
    assert (tree.cone_cos >= -1).all() and (tree.cone_cos <= 1).all()
    assert (tree.cone_cos[:n] == 1).all()
    ax = tree.cone_axis.astype(np.float64)
    cos = tree.cone_cos.astype(np.float64)
    unit = axes / np.linalg.norm(axes, axis=1)[:, None]
    np.testing.assert_allclose(ax[:n], unit, atol=1e-6)
    # Every member light's axis lies in all its ancestors' cones.
    for member, anc in ancestors(tree, leaves):
        assert (np.einsum("ij,ij->i", unit[member], ax[anc]) >= cos[anc] - 1e-5).all()
    # A parent cone contains its children's cones (atan2: arccos of a dot product is off by
    # ~1e-4 rad for nearly parallel axes).
    for child in (tree.left[n:], tree.right[n:]):
        gap = np.arctan2(np.linalg.norm(np.cross(ax[n:], ax[child]), axis=1),
                         np.einsum("ij,ij->i", ax[n:], ax[child]))
        reach = np.minimum(gap + np.arccos(cos[child]), np.pi)
        assert (np.cos(reach) >= cos[n:] - 1e-5).all()


# ----------------------------------------------------------------------------------------------
# Structure and bounds


@pytest.mark.parametrize("with_axes", [False, True])
@pytest.mark.parametrize("clustering", [None, greedy], ids=["ploc", "greedy"])
def test_invariants(with_axes, clustering):
    pos, rgb, ax = scene(700, seed=1, axes=with_axes)
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD, clustering=clustering)
    check_tree(tree, pos, rgb, ax)


def test_invariants_large():
    pos, rgb, ax = scene(30_000, seed=2)
    check_tree(lt.build_tree(pos, rgb, ax, scene_diagonal=SD), pos, rgb, ax)


def _small_inputs():
    # Coordinates from a small grid and intensities with zeros: many coincident lights and
    # exact metric ties, the cases where tie-breaking must still make progress.
    coord = st.sampled_from([0.0, 0.5, 1.0, 1e-7, -3.0])
    value = st.sampled_from([0.0, 0.0, 1e-8, 0.3, 1.0, 1e8])
    direction = st.sampled_from([(0, 0, 1), (0, 0, -1), (1, 0, 0), (0.6, 0.8, 0), (1, 1, 1)])

    @st.composite
    def build(draw):
        n = draw(st.integers(1, 40))
        pos = np.array(draw(st.lists(st.tuples(coord, coord, coord), min_size=n, max_size=n)))
        rgb = np.array(draw(st.lists(st.tuples(value, value, value), min_size=n, max_size=n)))
        ax = None
        if draw(st.booleans()):
            ax = np.array(draw(st.lists(direction, min_size=n, max_size=n)), float)
        return pos, rgb, ax, draw(st.sampled_from(["random", "brightest"]))

    return build()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_small_inputs())
def test_property_small(inputs):
    pos, rgb, ax, representative = inputs
    for clustering in (None, greedy):
        tree = lt.build_tree(pos, rgb, ax, scene_diagonal=2.0, representative=representative,
                             clustering=clustering)
        check_tree(tree, pos, rgb, ax)


def test_greedy_matches_brute_force():
    """The heap build merges exactly what an O(n³) scan over all pairs merges."""
    pos, rgb, _ = scene(25, seed=3, axes=False)
    members = [[i] for i in range(len(pos))]
    expected = 0.0
    while len(members) > 1:
        best = None
        for a in range(len(members)):
            for b in range(a + 1, len(members)):
                union = members[a] + members[b]
                ext = pos[union].max(axis=0) - pos[union].min(axis=0)
                d = rgb[union].sum() * float(ext @ ext)
                if best is None or d < best[0]:
                    best = (d, a, b)
        d, a, b = best
        expected += d
        members[a] += members.pop(b)
    got = lt.tree_quality(build_tree_greedy(pos, rgb), SD)
    assert got == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("with_axes", [False, True])
def test_ploc_with_full_window_is_greedy(monkeypatch, with_axes):
    """Mutual nearest neighbours over all clusters merge in the greedy order (Walter 2008)."""
    pos, rgb, ax = scene(300, seed=4, axes=with_axes)
    monkeypatch.setattr(lt, "WINDOW", 300)
    ploc = lt.tree_quality(lt.build_tree(pos, rgb, ax, scene_diagonal=SD), SD)
    greedy = lt.tree_quality(build_tree_greedy(pos, rgb, ax, scene_diagonal=SD), SD)
    assert ploc == pytest.approx(greedy, rel=1e-3)


@pytest.mark.parametrize("with_axes", [False, True])
def test_quality_vs_greedy(with_axes):
    """PLOC's tree quality within 5% of the exact greedy build's. 1,000 lights (the greedy
    build is quadratic: 2,000 cost 4× as much); measured PLOC / greedy 0.83–0.91 at 1,000
    and 0.84–0.90 at 2,000 lights (seeds 5–7, with and without axes)."""
    pos, rgb, ax = scene(1000, seed=5, axes=with_axes)
    ploc = lt.tree_quality(lt.build_tree(pos, rgb, ax, scene_diagonal=SD), SD)
    greedy = lt.tree_quality(build_tree_greedy(pos, rgb, ax, scene_diagonal=SD), SD)
    assert ploc <= 1.05 * greedy


# ----------------------------------------------------------------------------------------------
# Representatives and determinism


def test_same_seed_same_tree_other_seed_other_reps():
    pos, rgb, ax = scene(2000, seed=6)
    a = lt.build_tree(pos, rgb, ax, scene_diagonal=SD, seed=11)
    b = lt.build_tree(pos, rgb, ax, scene_diagonal=SD, seed=11)
    c = lt.build_tree(pos, rgb, ax, scene_diagonal=SD, seed=12)
    for name in ("left", "right", "parent", "rep", "rep_child", "intensity", "scalar",
                 "bbox_min", "bbox_max", "cone_axis", "cone_cos"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (a.root, a.depth) == (b.root, b.depth)
    # The seed only drives the representatives, not the structure.
    assert np.array_equal(a.left, c.left) and np.array_equal(a.right, c.right)
    assert not np.array_equal(a.rep, c.rep)


def test_brightest_picks_brighter_child():
    pos, rgb, ax = scene(1500, seed=7, spread=2.0)
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD, representative="brightest")
    n = tree.n_lights
    left_brighter = tree.scalar[tree.left[n:]] >= tree.scalar[tree.right[n:]]
    assert np.array_equal(tree.rep_child[n:] == 0, left_brighter)


def test_random_representative_probability():
    """Two lights of intensity 1 and 3: the dim one represents the pair a quarter of the time;
    with both dark, half the time."""
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    for rgb, expected in [(np.array([[1.0, 0, 0], [3.0, 0, 0]]), 0.25),
                          (np.zeros((2, 3)), 0.5)]:
        picks = [lt.build_tree(pos, rgb, seed=s).rep[2] == 0 for s in range(800)]
        assert abs(np.mean(picks) - expected) < 0.06


# ----------------------------------------------------------------------------------------------
# Degenerate inputs


def test_single_light():
    for ax in (None, np.array([[0.0, 0, 2.0]])):
        tree = lt.build_tree([[1.0, 2, 3]], [[1.0, 1, 1]], ax)
        assert tree.root == 0 and tree.depth == 0 and tree.parent[0] == -1
        check_tree(tree, np.array([[1.0, 2, 3]]), np.ones((1, 3)), ax)
        greedy = build_tree_greedy([[1.0, 2, 3]], [[1.0, 1, 1]], ax)
        assert greedy.root == 0


def test_two_lights():
    pos = np.array([[0.0, 0, 0], [1.0, 2, 3]])
    rgb = np.array([[1.0, 0, 0], [0.0, 2, 0]])
    tree = lt.build_tree(pos, rgb)
    check_tree(tree, pos, rgb)
    assert tree.root == 2 and tree.depth == 1
    np.testing.assert_array_equal(tree.bbox_min[2], [0, 0, 0])
    np.testing.assert_array_equal(tree.bbox_max[2], [1, 2, 3])


@pytest.mark.parametrize("with_axes", [False, True])
def test_all_lights_at_one_point_is_fast(with_axes):
    n = 50_000
    rng = np.random.default_rng(8)
    pos = np.full((n, 3), 0.3)
    rgb = rng.uniform(0, 1, (n, 3))
    ax = np.tile([0.0, 0.0, 1.0], (n, 1)) if with_axes else None
    start = time.process_time()
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD)
    assert time.process_time() - start < 5.0
    assert tree.depth < 100
    assert np.isfinite(tree.intensity).all()
    np.testing.assert_allclose(tree.intensity[tree.root], rgb.sum(axis=0), rtol=1e-5)
    if with_axes:
        assert (tree.cone_cos == 1).all()


def test_coincident_dark_lights_are_fast():
    n = 50_000
    start = time.process_time()
    tree = lt.build_tree(np.zeros((n, 3)), np.zeros((n, 3)))
    assert time.process_time() - start < 5.0
    assert tree.depth < 100 and (tree.intensity == 0).all()


def test_one_direction_gives_zero_width_cones():
    pos, rgb, _ = scene(500, seed=9, axes=False)
    ax = np.tile([0.0, 0.6, 0.8], (500, 1))
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD)
    check_tree(tree, pos, rgb, ax)
    assert (tree.cone_cos == 1).all()
    assert (tree.cone_axis == tree.cone_axis[0]).all()


def test_opposite_directions_cover_the_sphere():
    # Two opposite rays fit in a hemisphere (half-angle 90°, axis orthogonal to both) ...
    pos = np.array([[0.0, 0, 0], [0.1, 0, 0]])
    ax = np.array([[0.0, 0, 1], [0.0, 0, -1]])
    tree = lt.build_tree(pos, np.ones((2, 3)), ax)
    check_tree(tree, pos, np.ones((2, 3)), ax)
    assert -1e-6 < tree.cone_cos[2] <= 0
    assert abs(tree.cone_axis[2, 2]) < 1e-6
    # ... and many of them in nothing less than the whole sphere.
    pos, rgb, _ = scene(400, seed=10, axes=False)
    ax = np.where(np.arange(400)[:, None] % 2 == 0, [0.0, 0, 1], [0.0, 0, -1])
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD)
    check_tree(tree, pos, rgb, ax)
    assert tree.cone_cos[tree.root] == -1


def test_nearly_parallel_directions_stay_conservative():
    rng = np.random.default_rng(11)
    n = 600
    ax = np.array([0.0, 0, 1]) + 1e-6 * rng.normal(size=(n, 3))
    pos, rgb, _ = scene(n, seed=11, axes=False)
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD)
    check_tree(tree, pos, rgb, ax)


@pytest.mark.parametrize("with_axes", [False, True])
def test_zero_intensities(with_axes):
    pos, rgb, ax = scene(800, seed=12, axes=with_axes)
    rgb[::3] = 0.0
    check_tree(lt.build_tree(pos, rgb, ax, scene_diagonal=SD), pos, rgb, ax)
    dark = np.zeros_like(rgb)
    tree = lt.build_tree(pos, dark, ax, scene_diagonal=SD)
    check_tree(tree, pos, dark, ax)
    assert (tree.intensity == 0).all()


@pytest.mark.parametrize("clustering", [None, greedy], ids=["ploc", "greedy"])
def test_intensities_over_sixteen_decades(clustering):
    pos, _, ax = scene(1000, seed=13)
    rgb = 10.0 ** np.random.default_rng(13).uniform(-8, 8, (1000, 3))
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD, clustering=clustering)
    check_tree(tree, pos, rgb, ax)


def test_huge_and_tiny_coordinates():
    pos, rgb, ax = scene(500, seed=14)
    for scale in (1e-30, 1e30):
        check_tree(lt.build_tree(pos * scale, rgb, ax, scene_diagonal=SD * scale),
                   pos * scale, rgb, ax)


def test_directional_lights_as_points_on_the_sphere():
    _, rgb, ax = scene(1000, seed=15)
    tree = lt.build_tree(ax, rgb, None, scene_diagonal=2.0)
    check_tree(tree, ax, rgb)


# ----------------------------------------------------------------------------------------------
# reduce_up, metric, quality


def _naive_reduce(tree, values, op):
    out = list(values) + [None] * (tree.n_lights - 1)
    for node in range(tree.n_lights, 2 * tree.n_lights - 1):
        out[node] = op(out[tree.left[node]], out[tree.right[node]])
    return np.array(out)


@pytest.mark.parametrize("op", [np.minimum, np.maximum, np.add])
def test_reduce_up_matches_naive(op):
    pos, rgb, ax = scene(500, seed=16)
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD)
    values = np.random.default_rng(16).uniform(0, 1, (500, 2))
    np.testing.assert_array_equal(lt.reduce_up(tree, values, op), _naive_reduce(tree, values, op))
    spot = np.random.default_rng(17).uniform(0, 1, 500)
    np.testing.assert_array_equal(lt.reduce_up(tree, spot, op), _naive_reduce(tree, spot, op))


def test_reduce_up_counts_and_boxes():
    pos, rgb, ax = scene(3000, seed=18)
    tree = lt.build_tree(pos, rgb, ax, scene_diagonal=SD)
    assert lt.reduce_up(tree, np.ones(3000, np.int64), np.add)[tree.root] == 3000
    np.testing.assert_array_equal(lt.reduce_up(tree, tree.bbox_min[:3000], np.minimum),
                                  tree.bbox_min)
    assert lt.reduce_up(lt.build_tree([[0.0, 0, 0]], [[1.0, 1, 1]]), [7.0], np.add)[0] == 7.0
    with pytest.raises(ValueError):
        lt.reduce_up(tree, np.ones(10), np.add)


def test_reduce_up_on_a_chain_without_recursion():
    """A caterpillar of 20k lights (depth n - 1): no recursion, linear levels."""
    n = 20_000
    m = 2 * n - 1
    left = np.full(m, -1, np.int32)
    right = np.full(m, -1, np.int32)
    left[n] = 0
    left[n + 1:] = np.arange(n, m - 1)
    right[n:] = np.arange(1, n)
    parent = np.full(m, -1, np.int32)
    parent[left[n:]] = np.arange(n, m)
    parent[right[n:]] = np.arange(n, m)
    chain = lt.LightTree(n, left, right, parent, None, None, None, None, None, None, None, None,
                         m - 1, n - 1)
    counts = lt.reduce_up(chain, np.ones(n, np.int64), np.add)
    assert counts[m - 1] == n and counts[n] == 2
    np.testing.assert_array_equal(counts[n:], np.arange(2, n + 1))


def test_cluster_metric_and_quality():
    d = lt.cluster_metric(np.array([2.0, 1.0]), np.zeros((2, 3)),
                          np.array([[1.0, 2, 2], [0, 0, 0]]), np.array([1.0, -1.0]), 4.0)
    np.testing.assert_allclose(d, [2.0 * 9.0, 1.0 * 16.0 * 4.0])
    np.testing.assert_allclose(lt.cluster_metric([2.0], [[0.0, 0, 0]], [[1.0, 2, 2]], None, 4.0),
                               [18.0])
    pos = np.array([[0.0, 0, 0], [3.0, 4, 0]])
    tree = lt.build_tree(pos, np.ones((2, 3)))
    assert lt.tree_quality(tree, 1.0) == pytest.approx(6.0 * 25.0)
    ax = np.array([[0.0, 0, 1], [1.0, 0, 0]])  # the union cone has half-angle 45°
    tree = lt.build_tree(pos, np.ones((2, 3)), ax, scene_diagonal=16.0)
    assert tree.cone_cos[2] == pytest.approx(math.cos(math.pi / 4), abs=1e-6)
    assert lt.tree_quality(tree, 16.0) == pytest.approx(
        6.0 * (25.0 + (1 - math.cos(math.pi / 4)) ** 2), rel=1e-5)


# ----------------------------------------------------------------------------------------------
# Input checks


@pytest.mark.parametrize("kwargs, message", [
    (dict(positions=np.zeros((0, 3)), intensity=np.zeros((0, 3))), "n == 0"),
    (dict(positions=np.zeros((4, 2)), intensity=np.zeros((4, 3))), "positions must have shape"),
    (dict(positions=np.zeros(12), intensity=np.zeros((4, 3))), "positions must have shape"),
    (dict(positions=np.zeros((4, 3)), intensity=np.zeros((3, 3))), "intensity must have shape"),
    (dict(positions=np.zeros((4, 3)), intensity=np.zeros((4, 1))), "intensity must have shape"),
    (dict(positions=np.full((4, 3), np.nan), intensity=np.ones((4, 3))), "NaN or Inf"),
    (dict(positions=np.full((4, 3), np.inf), intensity=np.ones((4, 3))), "NaN or Inf"),
    (dict(positions=np.full((4, 3), 1e39), intensity=np.ones((4, 3))), "float32 range"),
    (dict(positions=np.zeros((4, 3)), intensity=-np.ones((4, 3))), ">= 0"),
    (dict(positions=np.zeros((4, 3)), intensity=np.full((4, 3), np.nan)), "NaN or Inf"),
    (dict(positions=np.zeros((4, 3)), intensity=np.ones((4, 3)), axes=np.ones((3, 3))),
     "axes must have shape"),
    (dict(positions=np.zeros((4, 3)), intensity=np.ones((4, 3)), axes=np.zeros((4, 3))),
     "nonzero"),
    (dict(positions=np.zeros((4, 3)), intensity=np.ones((4, 3)),
          axes=np.full((4, 3), np.nan)), "axes contain NaN"),
    (dict(positions=np.zeros((4, 3)), intensity=np.ones((4, 3)), representative="dimmest"),
     "unknown representative"),
    (dict(positions=np.zeros((4, 3)), intensity=np.ones((4, 3)), scene_diagonal=-1.0),
     "scene_diagonal"),
    (dict(positions=np.zeros((4, 3)), intensity=np.ones((4, 3)), scene_diagonal=np.nan),
     "scene_diagonal"),
])
def test_invalid_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        lt.build_tree(**kwargs)


def test_greedy_refuses_large_inputs():
    n = GREEDY_MAX_LIGHTS + 1
    with pytest.raises(ValueError, match="limit"):
        build_tree_greedy(np.zeros((n, 3)), np.ones((n, 3)))
    with pytest.raises(ValueError, match="unknown representative"):
        build_tree_greedy(np.zeros((3, 3)), np.ones((3, 3)), representative="x")


"""Tests of the crowd motion model (crowd/motion.py, thesis ch. 2) against brute-force answers."""
import math

import numpy as np
import pytest

from crowd import motion
from crowd.motion import MotionParams, Region, k_nearest, place_agents, simulate

TOL = motion.OVERLAP_TOLERANCE
BOX = Region(0.0, 10.0, -2.0, 8.0)
DENSE = Region(-2.0, 2.0, 0.0, 4.0)  # 200 agents of radius 0.1: exactly at the packing limit


def brute_min_distance(points):
    """Smallest centre distance over all pairs, by the full O(N²) distance matrix."""
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    d[np.diag_indices(len(points))] = np.inf
    return d.min()


def brute_knn(points, k):
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    d[np.diag_indices(len(points))] = np.inf
    return np.argsort(d, axis=1, kind="stable")[:, :k]


def polarisation(velocity):
    """|mean of the unit velocities| (1: all aligned; ~1/sqrt(N) for independent headings)."""
    u = velocity / np.linalg.norm(velocity, axis=-1, keepdims=True)
    return np.linalg.norm(u.mean(axis=0))


# --- k nearest neighbours ------------------------------------------------------------------

def clustered_points(rng):
    """A tight cluster, a loose one and sparse stragglers: several hash rounds are needed."""
    return np.concatenate([rng.normal(0.0, 0.01, (600, 2)), rng.normal(3.0, 0.5, (300, 2)),
                           rng.uniform(-20, 20, (40, 2))])


@pytest.mark.parametrize("k", [1, 6, 17])
@pytest.mark.parametrize("layout", ["uniform", "clustered", "line"])
def test_k_nearest_equals_brute_force(k, layout):
    rng = np.random.default_rng(k)
    points = {"uniform": lambda: rng.uniform(-5, 5, (1500, 2)),
              "clustered": lambda: clustered_points(rng),
              "line": lambda: np.stack([rng.uniform(0, 1, 500), np.zeros(500)], axis=1)}[layout]()
    np.testing.assert_array_equal(k_nearest(points, k), brute_knn(points, k))


@pytest.mark.parametrize("cell", [1e-4, 0.3, 1e3])
def test_k_nearest_exact_for_any_first_cell(cell):
    """Far too fine (many doubling rounds) or spanning everything at once: still exact."""
    points = clustered_points(np.random.default_rng(7))
    np.testing.assert_array_equal(k_nearest(points, 6, cell=cell), brute_knn(points, 6))


def test_k_nearest_small_and_bad_inputs():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    np.testing.assert_array_equal(k_nearest(pts, 2), [[1, 2], [0, 2], [1, 0]])
    with pytest.raises(ValueError, match="k = 3"):
        k_nearest(pts, 3)
    with pytest.raises(ValueError, match="k = 0"):
        k_nearest(pts, 0)
    with pytest.raises(ValueError, match="points"):
        k_nearest(np.array([[0.0, np.nan], [1.0, 0.0]]), 1)
    with pytest.raises(ValueError, match="cell = -1"):
        k_nearest(pts, 1, cell=-1.0)


# --- placement -----------------------------------------------------------------------------

@pytest.mark.parametrize("n, region, radius", [(200, DENSE, 0.1), (37, BOX, 0.3),
                                               (1, BOX, 3.5), (50, Region(0, 30, 0, 1), 0.2)])
def test_place_agents_inside_and_apart(n, region, radius):
    p = place_agents(n, region, radius, seed=3)
    assert p.shape == (n, 2)
    assert np.all(p[:, 0] >= region.x0 + radius) and np.all(p[:, 0] <= region.x1 - radius)
    assert np.all(p[:, 1] >= region.z0 + radius) and np.all(p[:, 1] <= region.z1 - radius)
    if n > 1:
        assert brute_min_distance(p) >= 2 * radius


def test_place_agents_no_room():
    # 201 agents of radius 0.1 cover 201·0.04 = 8.04 > 0.5 · 16
    with pytest.raises(ValueError, match=r"n = 201.*radius = 0\.1.*4 x 4"):
        place_agents(201, DENSE, 0.1, seed=0)
    # the area would do, but the strip is narrower than one agent
    with pytest.raises(ValueError, match=r"n = 2 agents of radius = 0\.1.*100 x 0\.15"):
        place_agents(2, Region(0, 100, 0, 0.15), 0.1, seed=0)


# --- the simulation: invariants at every frame ---------------------------------------------

@pytest.fixture(scope="module")
def runs():
    """(region, radius, trajectory) for a sparse and a dense crowd at several blend weights."""
    out = {}
    for name, region, radius in [("sparse", BOX, 0.1), ("dense", DENSE, 0.1)]:
        for w in (0.0, 0.3, 1.0):
            out[name, w] = region, radius, simulate(200, region, radius,
                                                    MotionParams(random_weight=w), 11, 120)
    return out


@pytest.mark.parametrize("name", ["sparse", "dense"])
@pytest.mark.parametrize("w", [0.0, 0.3, 1.0])
def test_agents_never_overlap(runs, name, w):
    _, radius, traj = runs[name, w]
    worst = min(brute_min_distance(p) for p in traj.position)
    assert worst >= 2 * radius * (1 - TOL), f"closest pair {worst / (2 * radius):.5f} · 2r"


@pytest.mark.parametrize("name", ["sparse", "dense"])
@pytest.mark.parametrize("w", [0.0, 0.3, 1.0])
def test_agents_stay_inside(runs, name, w):
    region, r, traj = runs[name, w]
    x, z = traj.position[..., 0], traj.position[..., 1]
    assert x.min() >= region.x0 + r and x.max() <= region.x1 - r
    assert z.min() >= region.z0 + r and z.max() <= region.z1 - r
    # the crowd does use the floor: agents come close to the walls
    assert x.min() < region.x0 + 2 * r and x.max() > region.x1 - 2 * r


def test_hard_clamp_holds_when_steering_is_too_weak():
    """A response time of 50 s barely steers: agents hit the walls and must stay inside."""
    region, r = Region(0, 4, 0, 4), 0.1
    traj = simulate(40, region, r, MotionParams(response_time=50.0, random_weight=0.0), 2, 120)
    lo, hi = region._centre_bounds(r)
    assert np.all(traj.position >= lo) and np.all(traj.position <= hi)
    at_wall = np.isclose(traj.position, lo) | np.isclose(traj.position, hi)
    assert at_wall.any(axis=-1).sum() > 20  # agent-frames pressed against a wall (61 measured)
    # after touching a wall, agents move away from it again (the outward velocity turned)
    assert np.any(at_wall[:-1] & ~at_wall[1:])


@pytest.mark.parametrize("name", ["sparse", "dense"])
@pytest.mark.parametrize("w", [0.0, 0.3, 1.0])
def test_speed_limits(runs, name, w):
    region, r, traj = runs[name, w]
    v_min, v_max = MotionParams().speed_limits(region, r)
    assert (v_min, v_max) == pytest.approx((0.2 * min(0.25 * min(region.size), 8 * r),
                                            min(0.25 * min(region.size), 8 * r)))
    speed = np.linalg.norm(traj.velocity, axis=-1)
    assert speed.min() >= v_min * (1 - 1e-12) and speed.max() <= v_max * (1 + 1e-12)
    # the velocity is the motion that happened (displacement / dt) wherever within the limits
    moved = np.linalg.norm(np.diff(traj.position, axis=0), axis=-1) / MotionParams().dt
    inside = (moved > v_min * 1.001) & (moved < v_max * 0.999)
    assert inside.mean() > 0.5
    np.testing.assert_allclose(speed[1:][inside], moved[inside], rtol=1e-9)


def test_heading_convention(runs):
    np.testing.assert_allclose(motion.heading(np.array([[0, 1], [1, 0], [0, -1], [-1, 0]])),
                               [0, math.pi / 2, math.pi, -math.pi / 2])
    traj = runs["sparse", 0.3][2]
    speed = np.linalg.norm(traj.velocity, axis=-1)
    direction = np.stack([np.sin(traj.heading), np.cos(traj.heading)], axis=-1)
    np.testing.assert_allclose(direction * speed[..., None], traj.velocity, atol=1e-12)


# --- flocking versus random motion ---------------------------------------------------------

def test_boids_aligns_random_walk_does_not():
    """Global polarisation after 100 frames, 12 agents on a 2 x 2 floor, mean over 8 seeds."""
    region = Region(-1, 1, -1, 1)
    pol = {w: np.mean([polarisation(simulate(12, region, 0.08, MotionParams(random_weight=w),
                                             s, 101).velocity[100]) for s in range(8)])
           for w in (0.0, 1.0)}
    # measured: 0.91 (Boids only) vs 0.21 (random only); independent headings give ~0.26
    assert pol[0.0] > 0.8
    assert pol[1.0] < 0.4
    assert pol[0.0] - pol[1.0] > 0.5


@pytest.mark.parametrize("name", ["sparse", "dense"])
def test_local_polarisation_orders_with_weight(runs, name):
    """Polarisation of each agent with its 6 nearest neighbours, after 100 frames: the flocks
    of a large crowd are aligned locally, and the order falls as the random weight grows."""
    def local(w):
        traj = runs[name, w][2]
        u = traj.velocity[100] / np.linalg.norm(traj.velocity[100], axis=-1, keepdims=True)
        nb = brute_knn(traj.position[100], 6)
        return np.linalg.norm((u[nb].sum(axis=1) + u) / 7, axis=-1).mean()
    order = [local(w) for w in (0.0, 0.3, 1.0)]
    assert order[0] > order[1] > order[2]
    assert order[0] - order[2] > 0.3  # measured ~0.5


# --- determinism ---------------------------------------------------------------------------

def test_same_seed_same_trajectory_different_seed_differs(runs):
    region, r, traj = runs["sparse", 0.3]
    again = simulate(200, region, r, MotionParams(random_weight=0.3), 11, 120)
    for field in ("position", "velocity", "heading"):
        np.testing.assert_array_equal(getattr(again, field), getattr(traj, field))
    other = simulate(200, region, r, MotionParams(random_weight=0.3), 12, 120)
    assert np.abs(other.position - traj.position).max() > 10 * r


@pytest.mark.parametrize("max_speed", [None, 3.0])  # 3 units/s needs 3 substeps per frame
def test_prefix_property(max_speed):
    params = MotionParams(max_speed=max_speed)
    long = simulate(60, BOX, 0.1, params, 5, 40)
    short = simulate(60, BOX, 0.1, params, 5, 17)
    for field in ("position", "velocity", "heading"):
        np.testing.assert_array_equal(getattr(short, field), getattr(long, field)[:17])


def test_fast_agents_take_substeps_and_still_never_overlap():
    params = MotionParams(max_speed=3.0, random_weight=0.5)
    assert params.substeps(BOX, 0.1) == 3
    traj = simulate(150, BOX, 0.1, params, 1, 60)
    assert min(brute_min_distance(p) for p in traj.position) >= 0.2 * (1 - TOL)
    assert np.linalg.norm(traj.velocity, axis=-1).max() <= 3.0 * (1 + 1e-12)


def test_single_agent():
    traj = simulate(1, BOX, 0.5, MotionParams(random_weight=0.0), 0, 30)
    assert traj.position.shape == (30, 1, 2) and np.all(np.isfinite(traj.position))


# --- contact resolution on its own -----------------------------------------------------------

def test_resolve_contacts_separates_heavy_overlaps():
    rng = np.random.default_rng(0)
    r = 0.1
    lo, hi = DENSE._centre_bounds(r)
    pos = rng.uniform(lo, lo + (hi - lo) * 0.6, (120, 2))  # 120 discs in a third of the floor
    pos[1] = pos[0]                                       # and two exactly coincident
    out = motion._resolve_contacts(pos, lo, hi, r)
    assert brute_min_distance(out) >= 2 * r * (1 - TOL)
    assert np.all(out >= lo) and np.all(out <= hi)


# --- bad input -----------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, name", [
    ({"random_weight": -0.1}, "random_weight"), ({"random_weight": 1.5}, "random_weight"),
    ({"random_weight": float("nan")}, "random_weight"), ({"separation": -1}, "separation"),
    ({"alignment": -0.5}, "alignment"), ({"cohesion": -2}, "cohesion"),
    ({"neighbours": 0}, "neighbours"), ({"neighbours": 2.5}, "neighbours"),
    ({"max_speed": 0.0}, "max_speed"), ({"max_speed": -1.0}, "max_speed"),
    ({"dt": 0.0}, "dt"), ({"response_time": float("inf")}, "response_time"),
    ({"min_speed_ratio": 0.0}, "min_speed_ratio"), ({"separation": "1"}, "separation"),
])
def test_bad_params(kwargs, name):
    with pytest.raises(ValueError, match=f"^{name} = "):
        MotionParams(**kwargs)


@pytest.mark.parametrize("args, name", [
    ((0, BOX, 0.1, MotionParams(), 0, 10), "n = 0"),
    ((10, BOX, 0.0, MotionParams(), 0, 10), "radius = 0"),
    ((10, BOX, 0.1, MotionParams(), -1, 10), "seed = -1"),
    ((10, BOX, 0.1, MotionParams(), 0, 0), "frames = 0"),
    ((10, (0, 1, 0, 1), 0.1, MotionParams(), 0, 10), "region"),
    ((10, BOX, 0.1, {"random_weight": 0.3}, 0, 10), "params"),
    ((3000, BOX, 0.1, MotionParams(), 0, 10), "n = 3000"),
    ((10, BOX, 0.1, MotionParams(max_speed=100.0), 0, 10), "max_speed = 100"),
])
def test_bad_simulate_arguments(args, name):
    with pytest.raises(ValueError, match=name):
        simulate(*args)


@pytest.mark.parametrize("bounds, name", [((1, 0, 0, 1), "x0"), ((0, 1, 2, 2), "z0"),
                                          ((0, float("nan"), 0, 1), "x1"),
                                          ((0, 1, 0, float("inf")), "z1")])
def test_bad_region(bounds, name):
    with pytest.raises(ValueError, match=name):
        Region(*bounds)


def test_walk_cycle_runs_at_each_agents_speed():
    """Two agents walking straight at speeds 1 and 2: the phase advances by the distance
    walked over STRIDE_RADII radii, so the faster one cycles twice as fast; the bob is 0 at a
    foot fall (phase 0, 1/2) and its full height mid-step (1/4)."""
    from crowd.motion import STRIDE_RADII, bob, walk_cycle

    t = np.arange(10)[:, None] * 0.1
    pos = np.stack([np.hstack([t, 2 * t]), np.zeros((10, 2))], axis=-1)
    phase = walk_cycle(pos, 0.5, seed=3)
    step = np.diff(phase, axis=0)
    assert np.allclose(step[:, 0], 0.1 / (STRIDE_RADII * 0.5))
    assert np.allclose(step[:, 1], 2 * step[:, 0])
    assert np.array_equal(walk_cycle(pos[:4], 0.5, seed=3), phase[:4])  # prefix property
    assert not np.allclose(phase[0, 0], phase[0, 1])  # each agent starts its own cycle
    assert np.allclose(bob(np.array([0.0, 0.25, 0.5, 0.75]), 0.2), [0, 0.2, 0, 0.2])
    # A 4-mesh walk cycle over 30 frames: the agents walk 3 and 6 units, one and two strides
    # of 6 radii, so their meshes change 4 and 8 times, one mesh forward each time.
    from crowd.agents import cycle_index
    t = np.arange(31)[:, None] * 0.1
    shown = cycle_index(walk_cycle(np.stack([np.hstack([t, 2 * t]), np.zeros((31, 2))], -1),
                                   0.5, seed=3), 4)
    step = np.diff(shown, axis=0) % 4
    assert set(np.unique(step)) == {0, 1}
    assert list(step.sum(0)) == [4, 8]


def test_facing_follows_the_direction_of_motion():
    """Facing = a causal smoothing of the heading: a straight walk faces its heading exactly,
    a 90° turn is followed geometrically (0.6^k of it left after k frames), the turn across
    ±180° takes the short way, and on a simulated crowd the facing changes less per frame than
    the raw heading while staying close to it (jitter: the mean change of the turn per frame;
    measured 0.32 of the raw heading's, lag 7.8° on average)."""
    from crowd.motion import facing

    h = np.concatenate([np.zeros(5), np.full(10, np.pi / 2)])[:, None]
    f = facing(h, 0.6)
    assert np.allclose(f[:5], 0)
    assert np.allclose(np.pi / 2 - f[5:, 0], np.pi / 2 * 0.6 ** np.arange(1, 11))
    across = facing(np.array([[np.radians(179)], [np.radians(-179)]]), 0.5)
    assert np.isclose(np.degrees(across[1, 0]), 180.0)
    traj = simulate(30, Region(-1, 1, -1, 1), 0.05, MotionParams(), 4, 40)
    raw = traj.heading
    smooth = facing(raw, 0.6)
    wrap = lambda a: np.remainder(a + np.pi, 2 * np.pi) - np.pi
    jitter = lambda a: np.abs(np.diff(wrap(np.diff(a, axis=0)), axis=0)).mean()
    assert jitter(smooth) < 0.5 * jitter(raw)
    assert np.degrees(np.abs(wrap(smooth - raw)).mean()) < 15
    assert np.array_equal(facing(raw[:7], 0.6), smooth[:7])  # prefix property

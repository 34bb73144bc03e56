"""Crowd motion: agents on a floor moving by a blend of random walk and Boids (system.md §1).

The crowd of the crowd framework is "many similar moving objects ... moving by a blend of
random motion and Boids flocking, weighted by a user parameter" (system.md §1). This module is
that motion model, in pure numpy (it never imports Mitsuba):

* N agents are discs of radius ``r`` whose centres move in the x-z plane of a rectangular
  floor :class:`Region`.
* Every frame each velocity changes by the blend ``w · (random walk) + (1 − w) · (Boids)``,
  ``w = MotionParams.random_weight``. The random walk is Brownian noise on the velocity
  (``max_speed · sqrt(dt / response_time)`` per axis and frame, so that its effect does not
  depend on the frame rate). Boids (Reynolds 1987) is separation + alignment + cohesion over
  the k *nearest* neighbours — the topological neighbourhood observed in real flocks
  (Ballerini et al. 2008), which keeps the neighbourhood size independent of density.
* Walls: an inward steering acceleration within a margin of each wall (not blended: it acts
  at every ``w``), then a hard clamp of the centre into the region that also turns the
  velocity's outward component inwards.
* The speed is limited to ``[min_speed_ratio · max_speed, max_speed]`` so that headings are
  always defined.
* Contacts: after the position step, overlapping pairs are pushed apart (vectorised Jacobi
  position projection over a spatial-hash pair list, a bounded number of iterations) until no
  pair is closer than ``2r · (1 − OVERLAP_TOLERANCE)``. Only positions are projected: the
  stored velocity is the steering velocity, which the separation term turns away from contact.

The k nearest neighbours come from a multi-resolution spatial hash (:func:`k_nearest`): exact,
memory bounded by chunking, O(N log N) per frame for N = 10,000 agents.

Randomness is ``np.random.default_rng(SeedSequence([seed, stream, ...]))`` with one stream for
the placement, one for the initial velocities and one per frame, so frame f depends only on
``(n, region, radius, params, seed, f)``: a longer simulation extends a shorter one exactly.

Heading convention: ``heading = atan2(vx, vz)``, the right-handed rotation about +y that takes
+z to the direction of motion (the angle a ``rotate y`` transform of an object modelled facing
+z needs).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Contacts are resolved until every pair is at least 2r·(1 − OVERLAP_TOLERANCE) apart.
OVERLAP_TOLERANCE = 1e-3
# Default max_speed when MotionParams.max_speed is None: this fraction of the region's shorter
# side per second (a default crowd crosses its floor in about four seconds, at any scale).
DEFAULT_SPEED_FRACTION = 0.25
# The placement rule: agents' discs (as squares of side 2r) may cover at most this fraction of
# the floor, so that the crowd has room to move.
MAX_PACKING = 0.5

_STREAM_PLACE, _STREAM_VELOCITY, _STREAM_STEP = 0, 1, 2
# Separation acts on neighbours closer than PERSONAL_SPACE radii (centre to centre).
_PERSONAL_SPACE = 4.0
_WALL_GAIN = 2.0
_PUSH_TARGET = 1.0 + OVERLAP_TOLERANCE  # project slightly past contact so Jacobi converges from above
_CONTACT_SKIN = 0.5                     # pair-list skin, in radii
_MAX_CONTACT_PASSES, _MAX_CONTACT_ITERATIONS = 8, 32
_CHUNK_PAIRS = 1 << 20                  # candidate pairs held at once by the spatial hash
_MAX_HASH_CELLS = 1 << 28               # per axis: keeps the int64 cell keys from overflowing


def _check_real(name: str, value, lo: float, hi: float = math.inf, *, lo_open: bool = False,
                hi_open: bool = False) -> float:
    """``value`` as a float, or a ValueError naming the parameter, its value and the range."""
    lo_s, hi_s = ("(" if lo_open else "["), (")" if hi_open or hi == math.inf else "]")
    allowed = f"{lo_s}{lo:g}, {hi:g}{hi_s}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} = {value!r}: expected a real number in {allowed}")
    v = float(value)
    if not (math.isfinite(v) and (v > lo if lo_open else v >= lo)
            and (v < hi if hi_open else v <= hi)):
        raise ValueError(f"{name} = {value!r}: allowed range is {allowed}")
    return v


def _check_int(name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r}: expected an integer >= {lo}")
    if value < lo:
        raise ValueError(f"{name} = {value!r}: allowed range is integers >= {lo}")
    return int(value)


@dataclass(frozen=True)
class Region:
    """Axis-aligned floor rectangle [x0, x1] × [z0, z1] at height ``y``."""

    x0: float
    x1: float
    z0: float
    z1: float
    y: float = 0.0

    def __post_init__(self):
        for name in ("x0", "x1", "z0", "z1", "y"):
            _check_real(f"Region.{name}", getattr(self, name), -math.inf, math.inf)
        if not self.x0 < self.x1:
            raise ValueError(f"Region.x0 = {self.x0!r}, x1 = {self.x1!r}: need x0 < x1")
        if not self.z0 < self.z1:
            raise ValueError(f"Region.z0 = {self.z0!r}, z1 = {self.z1!r}: need z0 < z1")

    @property
    def size(self) -> tuple[float, float]:
        return self.x1 - self.x0, self.z1 - self.z0

    def _centre_bounds(self, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Where a disc's centre may be: the region shrunk by the radius."""
        return (np.array([self.x0 + radius, self.z0 + radius]),
                np.array([self.x1 - radius, self.z1 - radius]))


@dataclass(frozen=True)
class MotionParams:
    """User parameters of the motion model (see the module docstring for the model).

    ``max_speed`` is in scene units per second; ``None`` means ``DEFAULT_SPEED_FRACTION`` × the
    region's shorter side per second (:meth:`speed_limits`). ``response_time`` (seconds) sets
    the steering strength: full steering changes the velocity by ``max_speed`` in that time.
    """

    random_weight: float = 0.3
    separation: float = 1.5
    alignment: float = 1.0
    cohesion: float = 0.5
    neighbours: int = 6
    max_speed: float | None = None
    min_speed_ratio: float = 0.2
    response_time: float = 0.5
    dt: float = 1 / 24

    def __post_init__(self):
        _check_real("random_weight", self.random_weight, 0.0, 1.0)
        for name in ("separation", "alignment", "cohesion"):
            _check_real(name, getattr(self, name), 0.0)
        _check_int("neighbours", self.neighbours, 1)
        if self.max_speed is not None:
            _check_real("max_speed", self.max_speed, 0.0, lo_open=True)
        _check_real("min_speed_ratio", self.min_speed_ratio, 0.0, 1.0, lo_open=True)
        _check_real("response_time", self.response_time, 0.0, lo_open=True)
        _check_real("dt", self.dt, 0.0, lo_open=True)

    def speed_limits(self, region: Region) -> tuple[float, float]:
        """(minimum, maximum) speed in units per second for agents on ``region``."""
        v_max = (DEFAULT_SPEED_FRACTION * min(region.size) if self.max_speed is None
                 else float(self.max_speed))
        return self.min_speed_ratio * v_max, v_max


@dataclass
class Trajectory:
    """The simulated crowd; frame 0 is the initial state.

    ``position`` (F, N, 2) and ``velocity`` (F, N, 2) are (x, z) in units and units per second;
    ``heading`` (F, N) is ``atan2(vx, vz)`` in radians (rotation about +y taking +z to the
    direction of motion).
    """

    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray

    @property
    def frames(self) -> int:
        return self.position.shape[0]

    @property
    def agents(self) -> int:
        return self.position.shape[1]


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, *stream]))


def _check_common(n, region, radius, seed) -> tuple[int, float, int]:
    n = _check_int("n", n, 1)
    if not isinstance(region, Region):
        raise ValueError(f"region = {region!r}: expected a crowd.motion.Region")
    radius = _check_real("radius", radius, 0.0, lo_open=True)
    seed = _check_int("seed", seed, 0)
    return n, radius, seed


def _placement_grid(n: int, region: Region, radius: float) -> tuple[int, int]:
    """(columns, rows) of the jittered grid with the largest cells, or a ValueError."""
    width, depth = region.size
    if n * (2 * radius) ** 2 > MAX_PACKING * width * depth:
        raise ValueError(
            f"no room for n = {n} agents of radius = {radius:g} in a {width:g} x {depth:g} "
            f"region: n·(2·radius)² = {n * (2 * radius) ** 2:g} exceeds {MAX_PACKING:g} × the "
            f"area {width * depth:g}")
    cols = np.arange(1, n + 1)
    rows = -(-n // cols)
    side = np.minimum(width / cols, depth / rows)
    best = int(np.argmax(side))
    if side[best] < 2 * radius:
        raise ValueError(
            f"no room for n = {n} agents of radius = {radius:g} in a {width:g} x {depth:g} "
            f"region: no grid of cells at least 2·radius = {2 * radius:g} wide holds them")
    return int(cols[best]), int(rows[best])


def place_agents(n: int, region: Region, radius: float, seed: int) -> np.ndarray:
    """(n, 2) non-overlapping disc centres inside ``region``: a jittered grid.

    The region is cut into the columns × rows grid with the largest cells that holds n cells;
    n cells are drawn at random and each centre jitters uniformly within its cell shrunk by the
    radius, so discs never overlap each other or the walls. Packing rule: ValueError when
    ``n · (2·radius)² > MAX_PACKING · area`` or when no such grid has cells ≥ 2·radius.
    """
    n, radius, seed = _check_common(n, region, radius, seed)
    cols, rows = _placement_grid(n, region, radius)
    cell = np.array(region.size) / (cols, rows)
    rng = _rng(seed, _STREAM_PLACE)
    chosen = rng.choice(cols * rows, size=n, replace=False)
    corner = np.stack([chosen % cols, chosen // cols], axis=1) * cell
    jitter = radius + rng.random((n, 2)) * (cell - 2 * radius)
    return np.array([region.x0, region.z0]) + corner + jitter


# --- spatial hash -------------------------------------------------------------------------

def _ragged_arange(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of arange(s, s + c) for every (s, c), without a Python loop."""
    ends = np.cumsum(counts)
    return np.arange(ends[-1] if len(ends) else 0) + np.repeat(starts - (ends - counts), counts)


class _Hash:
    """Points bucketed in square cells of side h; answers 3 × 3-cell stencil queries."""

    def __init__(self, points: np.ndarray, h: float):
        self.points = points
        self.origin = points.min(axis=0)
        extent = float(np.max(points.max(axis=0) - self.origin))
        self.h = max(h, extent / _MAX_HASH_CELLS, np.finfo(float).tiny)
        self.t = (points - self.origin) / self.h
        cell = np.floor(self.t).astype(np.int64) + 1  # >= 1, so stencil neighbours stay >= 0
        self.width = int(cell[:, 1].max()) + 2
        self.key = cell[:, 0] * self.width + cell[:, 1]
        self.order = np.argsort(self.key, kind="stable")
        self.sorted_key = self.key[self.order]
        d = np.arange(-1, 2)
        self.offsets = (d[:, None] * self.width + d[None, :]).ravel()

    def guard(self, rows: np.ndarray) -> np.ndarray:
        """Distance from each row's point within which its stencil holds every point."""
        t = self.t[rows]
        g = np.floor(t)
        return self.h * np.minimum(t - (g - 1), (g + 2) - t).min(axis=1)

    def stencil(self, rows: np.ndarray):
        """Yields (rows chunk, candidate matrix) over the rows' stencils in bounded chunks.

        The matrix is (len(chunk), C) point indices, padded with -1; C is the chunk's largest
        candidate count. Chunks keep len(chunk) · C under _CHUNK_PAIRS (or one row).
        """
        keys = self.key[rows][:, None] + self.offsets
        lo = np.searchsorted(self.sorted_key, keys, side="left")
        count = np.searchsorted(self.sorted_key, keys, side="right") - lo
        total = count.sum(axis=1)
        a = 0
        while a < len(rows):
            # the widest row so far bounds the chunk's width, so grow while rows · width fits
            width = np.maximum.accumulate(total[a:])
            b = a + max(1, int(np.searchsorted(width * np.arange(1, len(width) + 1),
                                               _CHUNK_PAIRS, side="right")))
            yield rows[a:b], self._gather(lo[a:b], count[a:b], total[a:b])
            a = b

    def _gather(self, lo, count, total) -> np.ndarray:
        flat = self.order[_ragged_arange(lo.ravel(), count.ravel())]
        rank = np.arange(len(flat)) - np.repeat(np.cumsum(total) - total, total)
        out = np.full((len(total), int(total.max())), -1, dtype=np.int64)
        out[np.repeat(np.arange(len(total)), total), rank] = flat
        return out


def _nearest_in_stencil(grid: _Hash, rows: np.ndarray, k: int):
    """k nearest other points among each row's stencil: (idx (R, k), ok (R,)).

    ``ok`` marks rows whose answer is exact: k candidates found and the k-th closer than the
    stencil guard (so no point outside the stencil can be closer).
    """
    idx = np.zeros((len(rows), k), dtype=np.int64)
    kth = np.full(len(rows), np.inf)
    a = 0
    for chunk, cand in grid.stencil(rows):
        b = a + len(chunk)
        d2 = np.sum((grid.points[cand] - grid.points[chunk][:, None, :]) ** 2, axis=-1)
        d2[(cand < 0) | (cand == chunk[:, None])] = np.inf
        if cand.shape[1] > k:
            near = np.argpartition(d2, k - 1, axis=1)[:, :k]
        else:
            near = np.argsort(d2, axis=1)[:, :k]
        order = np.argsort(np.take_along_axis(d2, near, axis=1), axis=1, kind="stable")
        near = np.take_along_axis(near, order, axis=1)
        if near.shape[1] == k:
            idx[a:b] = np.take_along_axis(cand, near, axis=1)
            kth[a:b] = np.sqrt(np.take_along_axis(d2, near[:, -1:], axis=1)[:, 0])
        a = b
    return idx, kth < grid.guard(rows) * (1 - 1e-9)


def k_nearest(points: np.ndarray, k: int, cell: float | None = None) -> np.ndarray:
    """(N, k) indices of each point's k nearest other points, nearest first (exact).

    A multi-resolution spatial hash: the 3 × 3-cell stencil around each point answers exactly
    when its k-th candidate is closer than the stencil's guard distance; the other points retry
    on a grid of twice the cell size, until the stencil spans every point (at most
    log2(extent / cell) + 1 rounds). Memory is bounded by chunking the candidate pairs.
    ``cell``: the first cell size (default: from the mean density, ~2k/π points per cell).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
        raise ValueError(f"points: expected finite (N, 2) coordinates, got shape {points.shape}")
    k = _check_int("k", k, 1)
    if k > len(points) - 1:
        raise ValueError(f"k = {k}: allowed range is [1, N - 1] = [1, {len(points) - 1}]")
    extent = points.max(axis=0) - points.min(axis=0)
    if cell is None:
        area = max(float(np.prod(extent)), float(np.max(extent)) ** 2 * 1e-6, 1e-300)
        cell = math.sqrt(2 * k * area / (math.pi * len(points)))
    result = np.empty((len(points), k), dtype=np.int64)
    pending = np.arange(len(points))
    h = float(cell)
    rounds = 2 + max(0, math.ceil(math.log2(max(float(np.max(extent)), 1e-300) / h)))
    for _ in range(rounds):
        grid = _Hash(points, h)
        idx, ok = _nearest_in_stencil(grid, pending, k)
        if grid.h >= float(np.max(extent)):
            ok[:] = True  # the stencil spans every point: the candidates are all points
        result[pending[ok]] = idx[ok]
        pending = pending[~ok]
        if not len(pending):
            return result
        h = grid.h * 2
    raise AssertionError("unreachable: the last round's stencil spans every point")


def _close_pairs(points: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i < j with centres closer than ``distance``."""
    grid = _Hash(points, distance)
    pairs = []
    for rows, cand in grid.stencil(np.arange(len(points))):
        i = np.broadcast_to(rows[:, None], cand.shape)
        keep = cand > i  # also drops the -1 padding
        i, j = i[keep], cand[keep]
        close = np.sum((points[j] - points[i]) ** 2, axis=1) < distance ** 2
        pairs.append((i[close], j[close]))
    return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])


# --- the motion model ----------------------------------------------------------------------

def _saturate(v: np.ndarray) -> np.ndarray:
    """Vectors longer than 1 scaled to length 1 (steering terms cannot grow without bound)."""
    return v / np.maximum(1.0, np.linalg.norm(v, axis=-1, keepdims=True))


def _boids(pos, vel, nbr, radius, v_max, params) -> np.ndarray:
    """Boids steering acceleration per agent, in units of max_speed / response_time."""
    diff = pos[:, None, :] - pos[nbr]
    d = np.maximum(np.linalg.norm(diff, axis=-1, keepdims=True), radius)
    push = np.maximum(_PERSONAL_SPACE * radius / d - 1.0, 0.0)
    separation = np.sum(diff / d * push, axis=1)
    alignment = (vel[nbr].mean(axis=1) - vel) / v_max
    cohesion = _saturate((pos[nbr].mean(axis=1) - pos) / (_PERSONAL_SPACE * radius))
    return (params.separation * separation + params.alignment * alignment
            + params.cohesion * cohesion)


def _walls(pos, lo, hi, margin) -> np.ndarray:
    """Inward steering within ``margin`` of a wall, in units of max_speed / response_time."""
    return _WALL_GAIN * (np.maximum(1 - (pos - lo) / margin, 0)
                         - np.maximum(1 - (hi - pos) / margin, 0))


def _limit_speed(vel, previous, v_min, v_max) -> np.ndarray:
    speed = np.linalg.norm(vel, axis=1, keepdims=True)
    # a velocity that cancelled to zero keeps the previous heading, so headings stay defined
    vel = np.where(speed > 0, vel, previous)
    speed = np.linalg.norm(vel, axis=1, keepdims=True)
    return vel * (np.clip(speed, v_min, v_max) / speed)


def _keep_inside(pos, vel, lo, hi):
    """Clamps centres into [lo, hi]; a clamped agent's outward velocity turns inwards."""
    vel = np.where(pos < lo, np.abs(vel), vel)
    vel = np.where(pos > hi, -np.abs(vel), vel)
    return np.clip(pos, lo, hi), vel


def _resolve_contacts(pos, lo, hi, radius) -> np.ndarray:
    """Pushes overlapping discs apart until none is closer than 2r·(1 − OVERLAP_TOLERANCE).

    Jacobi projection: each overlapping pair moves apart by half its overlap each, summed over
    an agent's contacts, then the region clamp. The pair list (centres within 2r + skin) stays
    valid while no agent has moved more than skin / 2 since it was built.
    """
    contact, skin = 2 * radius, _CONTACT_SKIN * radius
    n = len(pos)
    for _ in range(_MAX_CONTACT_PASSES):
        i, j = _close_pairs(pos, contact + skin)
        built = pos.copy()
        for _ in range(_MAX_CONTACT_ITERATIONS):
            diff = pos[j] - pos[i]
            d = np.linalg.norm(diff, axis=1)
            overlap = contact - d
            if not np.any(overlap > OVERLAP_TOLERANCE * contact):
                return pos
            active = overlap > 0
            u = np.where(d[:, None] > 0, diff / np.where(d > 0, d, 1.0)[:, None], [1.0, 0.0])
            push = (0.5 * (_PUSH_TARGET * contact - d) * active)[:, None] * u
            delta = np.stack([np.bincount(j, push[:, a], n) - np.bincount(i, push[:, a], n)
                              for a in range(2)], axis=1)
            pos = np.clip(pos + delta, lo, hi)
            if np.max(np.abs(pos - built)) > skin / 2:
                break
    return pos


def _step(pos, vel, rng, radius, lo, hi, params, v_min, v_max):
    """One frame: steer, limit the speed, move, keep inside, resolve contacts.

    The new velocity is the frame's actual displacement / dt (speed-limited), so agents
    stopped by a wall or a jam stop pushing into it.
    """
    tau, dt, w = params.response_time, params.dt, params.random_weight
    margin = min(v_max * tau + radius, 0.25 * float(np.min(hi - lo + 2 * radius)))
    steer = _walls(pos, lo, hi, margin)
    k = min(params.neighbours, len(pos) - 1)
    if k >= 1 and w < 1:
        nbr = k_nearest(pos, k, cell=radius * math.sqrt(k))
        steer = steer + (1 - w) * _boids(pos, vel, nbr, radius, v_max, params)
    kick = w * v_max * math.sqrt(dt / tau) * rng.standard_normal(pos.shape)
    wanted = _limit_speed(vel + dt * (v_max / tau) * steer + kick, vel, v_min, v_max)
    moved, wanted = _keep_inside(pos + dt * wanted, wanted, lo, hi)
    new_pos = _resolve_contacts(moved, lo, hi, radius)
    return new_pos, _limit_speed((new_pos - pos) / dt, wanted, v_min, v_max)


def heading(velocity: np.ndarray) -> np.ndarray:
    """atan2(vx, vz): the rotation about +y that takes +z to the direction of ``velocity``."""
    return np.arctan2(velocity[..., 0], velocity[..., 1])


def simulate(n: int, region: Region, radius: float, params: MotionParams, seed: int,
             frames: int) -> Trajectory:
    """Simulates ``frames`` frames of n agents (frame 0: :func:`place_agents`, random headings
    at the mean of the speed limits). Frame f depends only on the arguments and f."""
    n, radius, seed = _check_common(n, region, radius, seed)
    if not isinstance(params, MotionParams):
        raise ValueError(f"params = {params!r}: expected a crowd.motion.MotionParams")
    frames = _check_int("frames", frames, 1)
    v_min, v_max = params.speed_limits(region)
    lo, hi = region._centre_bounds(radius)
    pos = place_agents(n, region, radius, seed)
    angle = _rng(seed, _STREAM_VELOCITY).uniform(-math.pi, math.pi, n)
    vel = 0.5 * (v_min + v_max) * np.stack([np.sin(angle), np.cos(angle)], axis=1)
    position = np.empty((frames, n, 2))
    velocity = np.empty((frames, n, 2))
    position[0], velocity[0] = pos, vel
    for f in range(1, frames):
        pos, vel = _step(pos, vel, _rng(seed, _STREAM_STEP, f), radius, lo, hi, params,
                         v_min, v_max)
        position[f], velocity[f] = pos, vel
    return Trajectory(position, velocity, heading(velocity))

"""Crowd motion: agents on a floor moving by a blend of random walk and Boids (thesis ch. 2).

The crowd of the crowd framework is "many similar moving objects ... moving by a blend of
random motion and Boids flocking, weighted by a user parameter" (thesis ch. 2). This module is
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
  pair is closer than ``2r · (1 − OVERLAP_TOLERANCE)``. The stored velocity is then the
  step's actual displacement / dt (position-based dynamics, speed-limited again), so the
  velocity and heading a renderer sees are the motion that happened, and an agent stopped by a
  wall or a jam stops pushing into it.
* A frame is cut into substeps when ``max_speed · dt`` exceeds half a radius, so no agent
  tunnels through another.

The k nearest neighbours come from a multi-resolution spatial hash (:func:`k_nearest`): exact,
memory bounded by chunking, about N log N work per frame (no N² distance matrix).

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
# Default max_speed when MotionParams.max_speed is None: the smaller of DEFAULT_SPEED_FRACTION
# × the region's shorter side and DEFAULT_SPEED_RADII agent radii, per second (a small crowd
# crosses its floor in about four seconds; a large one moves at a few body lengths a second).
DEFAULT_SPEED_FRACTION = 0.25
DEFAULT_SPEED_RADII = 8.0
# The placement rule: agents' discs (as squares of side 2r) may cover at most this fraction of
# the floor, so that the crowd has room to move.
MAX_PACKING = 0.5

_STREAM_PLACE, _STREAM_VELOCITY, _STREAM_STEP, _STREAM_CYCLE = 0, 1, 2, 3
# One walk cycle (two steps) per this many agent radii walked: a stride of about one and a half
# body widths per step.
STRIDE_RADII = 6.0
# Separation acts on neighbours closer than PERSONAL_SPACE radii (centre to centre).
_PERSONAL_SPACE = 4.0
_WALL_GAIN = 2.0
_PUSH_TARGET = 1.0 + OVERLAP_TOLERANCE  # project a little past contact: converges from above
_CONTACT_SKIN = 0.5                     # pair-list skin, in radii
_MAX_CONTACT_PASSES, _MAX_CONTACT_ITERATIONS = 8, 32
_CHUNK_PAIRS = 1 << 20                  # candidate pairs held at once by the spatial hash
_MAX_HASH_CELLS = 1 << 28               # per axis: keeps the int64 cell keys from overflowing
_CELL_REFINEMENTS = 4                   # density estimates for the first k-NN cell size
# A frame is cut into substeps of at most half a radius of motion (no agent tunnels through
# another); more than _MAX_SUBSTEPS is refused as a max_speed out of range.
_SUBSTEP_RADII, _MAX_SUBSTEPS = 0.5, 16
# Obstacle projection and contact resolution alternate this many times, projection last.
_OBSTACLE_PASSES = 3


def _check_real(name: str, value, lo: float, hi: float = math.inf, *, lo_open: bool = False,
                hi_open: bool = False) -> float:
    """``value`` as a float, or a ValueError naming the parameter, its value and the range."""
    lo_s = "(" if lo_open or lo == -math.inf else "["
    hi_s = ")" if hi_open or hi == math.inf else "]"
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


#: the world directions of the ground frame's axes (x, y = up, z) per up axis: right-handed,
#: so that headings turn the same way seen from above whatever the scene's up axis
BASES = {"y": np.eye(3), "z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])}


@dataclass(frozen=True)
class Region:
    """Axis-aligned floor rectangle [x0, x1] × [z0, z1] at height ``y`` of the ground frame,
    whose up axis is the world's ``up`` (``BASES``: world = basis @ (x, y, z))."""

    x0: float
    x1: float
    z0: float
    z1: float
    y: float = 0.0
    up: str = "y"

    def __post_init__(self):
        for name in ("x0", "x1", "z0", "z1", "y"):
            _check_real(f"Region.{name}", getattr(self, name), -math.inf, math.inf)
        if not self.x0 < self.x1:
            raise ValueError(f"Region.x0 = {self.x0!r}, x1 = {self.x1!r}: need x0 < x1")
        if not self.z0 < self.z1:
            raise ValueError(f"Region.z0 = {self.z0!r}, z1 = {self.z1!r}: need z0 < z1")
        if self.up not in BASES:
            raise ValueError(f"Region.up = {self.up!r}: allowed: {', '.join(BASES)}")

    @property
    def basis(self) -> np.ndarray:
        return BASES[self.up]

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

    ``max_speed`` is in scene units per second; ``None`` means relative to the region and the
    agents: min(DEFAULT_SPEED_FRACTION × the region's shorter side, DEFAULT_SPEED_RADII ×
    radius) per second (:meth:`speed_limits`). ``response_time`` (seconds) sets the steering
    strength: full steering changes the velocity by ``max_speed`` in that time.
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

    def speed_limits(self, region: Region, radius: float) -> tuple[float, float]:
        """(minimum, maximum) speed in units per second for agents of ``radius`` on ``region``."""
        v_max = (min(DEFAULT_SPEED_FRACTION * min(region.size), DEFAULT_SPEED_RADII * radius)
                 if self.max_speed is None else float(self.max_speed))
        return self.min_speed_ratio * v_max, v_max

    def substeps(self, region: Region, radius: float) -> int:
        """Steps per frame, so that no agent moves more than half its radius per step."""
        v_max = self.speed_limits(region, radius)[1]
        steps = max(1, math.ceil(v_max * self.dt / (_SUBSTEP_RADII * radius)))
        if steps > _MAX_SUBSTEPS:
            limit = _MAX_SUBSTEPS * _SUBSTEP_RADII * radius / self.dt
            raise ValueError(
                f"max_speed = {v_max:g}: agents of radius {radius:g} may move at most "
                f"{_MAX_SUBSTEPS * _SUBSTEP_RADII:g} radii per frame of dt = {self.dt:g} s; "
                f"allowed range is (0, {limit:g}]")
        return steps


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
    if n * (2 * radius) ** 2 > MAX_PACKING * width * depth * (1 + 1e-12):  # rounding slack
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


def place_agents(n: int, region: Region, radius: float, seed: int,
                 walkable=None) -> np.ndarray:
    """(n, 2) non-overlapping disc centres inside ``region``: a jittered grid.

    The region is cut into the columns × rows grid with the largest cells that holds n cells;
    n cells are drawn at random and each centre jitters uniformly within its cell shrunk by the
    radius, so discs never overlap each other or the walls. Packing rule: ValueError when
    ``n · (2·radius)² > MAX_PACKING · area`` or when no such grid has cells ≥ 2·radius.
    """
    n, radius, seed = _check_common(n, region, radius, seed)
    if walkable is None:
        return _jittered_grid(n, n, region, radius, _rng(seed, _STREAM_PLACE))
    # With obstacles: a finer jittered grid over the whole region, of which n of the points in
    # allowed cells are kept (refined while too few fall there, up to the packing rule).
    cells = math.ceil(n / max(walkable.free_fraction, 1e-3))
    while True:
        try:
            points = _jittered_grid(cells, cells, region, radius, _rng(seed, _STREAM_PLACE))
        except ValueError:
            raise ValueError(
                f"no room for n = {n} agents of radius = {radius:g} on the free part of the "
                f"region ({walkable.free_fraction:.0%} of it is not blocked by obstacles)"
            ) from None
        ok = np.flatnonzero(walkable.is_allowed(points))
        if len(ok) >= n:
            return points[np.sort(_rng(seed, _STREAM_PLACE, 1).choice(ok, n, replace=False))]
        cells = math.ceil(cells * 1.25)


def _jittered_grid(n: int, m: int, region: Region, radius: float, rng) -> np.ndarray:
    """m points, one in each of m cells drawn from the grid that holds n cells."""
    cols, rows = _placement_grid(n, region, radius)
    cell = np.array(region.size) / (cols, rows)
    chosen = rng.choice(cols * rows, size=m, replace=False)
    corner = np.stack([chosen % cols, chosen // cols], axis=1) * cell
    jitter = radius + rng.random((m, 2)) * (cell - 2 * radius)
    return np.array([region.x0, region.z0]) + corner + jitter


# --- spatial hash -------------------------------------------------------------------------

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

    def occupancy(self) -> np.ndarray:
        """How many points share each point's cell."""
        return (np.searchsorted(self.sorted_key, self.key, side="right")
                - np.searchsorted(self.sorted_key, self.key, side="left"))

    def guard(self, rows: np.ndarray) -> np.ndarray:
        """Distance from each row's point within which its stencil holds every point."""
        t = self.t[rows]
        g = np.floor(t)
        return self.h * np.minimum(t - (g - 1), (g + 2) - t).min(axis=1)

    def stencil(self, rows: np.ndarray):
        """Yields (rows chunk, candidate matrix) covering the rows' stencils.

        The 3 cells of a stencil column have consecutive keys, so each row's candidates are 3
        ranges of the sorted points; the matrix is (len(chunk), 3·M) point indices padded with
        -1, M the chunk's longest range. Rows go in order of their longest range, so a chunk's
        rows waste little padding, and a chunk holds at most _CHUNK_PAIRS entries (or one row).
        """
        column = self.key[rows][:, None] + self.offsets[1::3]
        lo = np.searchsorted(self.sorted_key, column - 1, side="left")
        count = np.searchsorted(self.sorted_key, column + 1, side="right") - lo
        longest = count.max(axis=1)
        by_length = np.argsort(longest, kind="stable")
        longest = longest[by_length]
        window = _CHUNK_PAIRS // 3  # no chunk has more rows than this (every row has >= 1)
        a = 0
        while a < len(rows):
            ahead = longest[a:a + window]
            fits = 3 * ahead * np.arange(1, len(ahead) + 1) <= _CHUNK_PAIRS
            b = a + max(1, int(np.searchsorted(~fits, True)))
            sel = by_length[a:b]
            span = np.arange(longest[b - 1])
            at = lo[sel][:, :, None] + span
            cand = np.where(span < count[sel][:, :, None],
                            self.order[np.minimum(at, len(self.order) - 1)], -1)
            yield rows[sel], cand.reshape(len(sel), -1)
            a = b


def _squared_distances(points, rows, cand) -> np.ndarray:
    """|points[cand] − points[rows]|² for a (R, C) candidate matrix (per axis: fast gathers)."""
    x, z = points[:, 0], points[:, 1]
    return (x[cand] - x[rows][:, None]) ** 2 + (z[cand] - z[rows][:, None]) ** 2


def _nearest_in_stencil(grid: _Hash, rows: np.ndarray, k: int):
    """k nearest other points among each row's stencil: (rows, idx (R, k), ok (R,)).

    The rows come back reordered. ``ok`` marks rows whose answer is exact: k candidates found
    and the k-th closer than the stencil guard (so no point outside the stencil is closer).
    """
    out_rows, out_idx, out_ok = [], [], []
    for chunk, cand in grid.stencil(rows):
        d2 = _squared_distances(grid.points, chunk, cand)
        d2[(cand < 0) | (cand == chunk[:, None])] = np.inf
        if cand.shape[1] <= k:  # fewer than k others: retried on a coarser grid
            continue
        near = np.argpartition(d2, k - 1, axis=1)[:, :k]
        near_d2 = np.take_along_axis(d2, near, axis=1)
        order = np.argsort(near_d2, axis=1, kind="stable")
        near = np.take_along_axis(near, order, axis=1)
        kth = np.sqrt(np.take_along_axis(near_d2, order[:, -1:], axis=1)[:, 0])
        out_rows.append(chunk)
        out_idx.append(np.take_along_axis(cand, near, axis=1))
        out_ok.append(kth < grid.guard(chunk) * (1 - 1e-9))
    if not out_rows:
        return rows[:0], np.zeros((0, k), dtype=np.int64), np.zeros(0, dtype=bool)
    return np.concatenate(out_rows), np.concatenate(out_idx), np.concatenate(out_ok)


def _first_cell(points: np.ndarray, k: int, extent: np.ndarray) -> float:
    """A cell size holding ~2k/π points around a typical point (the stencil then holds ~6k).

    Sized from the mean density, then shrunk (a few times at most) by the density a typical
    point sees — the mean occupancy of the points' own cells — so a dense flock in a sparse
    region does not put thousands of candidates in every stencil; sparse stragglers then take a
    few doubling rounds.
    """
    target = 2 * k / math.pi
    area = max(float(np.prod(extent)), float(np.max(extent)) ** 2 * 1e-6, 1e-300)
    h = math.sqrt(target * area / len(points))
    for _ in range(_CELL_REFINEMENTS):
        seen = float(np.mean(_Hash(points, h).occupancy()))
        if seen < 4 * target:
            break
        h *= math.sqrt(target / seen)
    return h


def k_nearest(points: np.ndarray, k: int, cell: float | None = None) -> np.ndarray:
    """(N, k) indices of each point's k nearest other points, nearest first (exact).

    A multi-resolution spatial hash: the 3 × 3-cell stencil around each point answers exactly
    when its k-th candidate is closer than the stencil's guard distance; the other points retry
    on a grid of twice the cell size, until the stencil spans every point (at most
    log2(extent / cell) + 1 rounds). Memory is bounded by chunking the candidate pairs.
    ``cell``: the first cell size (default: :func:`_first_cell`).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
        raise ValueError(f"points: expected finite (N, 2) coordinates, got shape {points.shape}")
    k = _check_int("k", k, 1)
    if k > len(points) - 1:
        raise ValueError(f"k = {k}: allowed range is [1, N - 1] = [1, {len(points) - 1}]")
    extent = points.max(axis=0) - points.min(axis=0)
    cell = (_first_cell(points, k, extent) if cell is None
            else _check_real("cell", cell, 0.0, lo_open=True))
    result = np.empty((len(points), k), dtype=np.int64)
    pending = np.arange(len(points))
    h = float(cell)
    rounds = 2 + max(0, math.ceil(math.log2(max(float(np.max(extent)), 1e-300) / h)))
    for _ in range(rounds):
        grid = _Hash(points, h)
        rows, idx, ok = _nearest_in_stencil(grid, pending, k)
        if grid.h >= float(np.max(extent)):
            ok[:] = True  # the stencil spans every point: the candidates are all points
        result[rows[ok]] = idx[ok]
        done = np.zeros(len(points), dtype=bool)
        done[rows[ok]] = True
        pending = pending[~done[pending]]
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
        close = keep & (_squared_distances(points, rows, cand) < distance ** 2)
        pairs.append((i[close], cand[close]))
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


def _step(pos, vel, rng, radius, lo, hi, params, v_min, v_max, dt, walkable=None):
    """One (sub)step of ``dt``: steer, limit the speed, move, keep inside, resolve contacts,
    keep off obstacles (the hard constraint last: agents never enter an obstacle, and may
    overlap each other slightly where a jam presses them against one)."""
    tau, w = params.response_time, params.random_weight
    margin = min(v_max * tau + radius, 0.25 * float(np.min(hi - lo + 2 * radius)))
    steer = _walls(pos, lo, hi, margin)
    if walkable is not None:
        steer = steer + walkable.steer(pos, margin)
    k = min(params.neighbours, len(pos) - 1)
    if k >= 1 and w < 1:
        nbr = k_nearest(pos, k)
        steer = steer + (1 - w) * _boids(pos, vel, nbr, radius, v_max, params)
    kick = w * v_max * math.sqrt(dt / tau) * rng.standard_normal(pos.shape)
    wanted = _limit_speed(vel + dt * (v_max / tau) * steer + kick, vel, v_min, v_max)
    moved, wanted = _keep_inside(pos + dt * wanted, wanted, lo, hi)
    new_pos = _resolve_contacts(moved, lo, hi, radius)
    if walkable is not None:
        for k in range(_OBSTACLE_PASSES):
            if k:
                new_pos = _resolve_contacts(new_pos, lo, hi, radius)
            new_pos = walkable.project(new_pos)
    return new_pos, _limit_speed((new_pos - pos) / dt, wanted, v_min, v_max)


def walk_cycle(position: np.ndarray, radius: float, seed: int,
               stride_radii: float = STRIDE_RADII) -> np.ndarray:
    """(F, N) walk-cycle phase in cycles of two steps: a random start per agent plus the
    distance it has walked over ``stride_radii`` radii, so the cycle runs at the agent's own
    speed (and frame f still depends only on frames up to f)."""
    walked = np.concatenate([np.zeros((1, position.shape[1])),
                             np.cumsum(np.linalg.norm(np.diff(position, axis=0), axis=-1), 0)])
    start = _rng(seed, _STREAM_CYCLE).random(position.shape[1])
    return start + walked / (stride_radii * radius)


def bob(phase: np.ndarray, height: float) -> np.ndarray:
    """The body's rise over the walk cycle: 0 at each foot fall, ``height`` mid-step."""
    return 0.5 * height * (1.0 - np.cos(4 * np.pi * phase))


def facing(heading: np.ndarray, smoothing: float) -> np.ndarray:
    """(F, N) the way each agent faces: it keeps ``smoothing`` of its previous facing and
    turns the rest of the way (the shorter way round) towards its heading, so that the body
    follows its direction of motion without the velocity's frame-to-frame jitter; frame f
    still depends only on frames up to f."""
    out = np.empty_like(heading)
    out[0] = heading[0]
    for f in range(1, len(heading)):
        turn = np.remainder(heading[f] - out[f - 1] + np.pi, 2 * np.pi) - np.pi
        out[f] = out[f - 1] + (1.0 - smoothing) * turn
    return out


def heading(velocity: np.ndarray) -> np.ndarray:
    """atan2(vx, vz): the rotation about +y that takes +z to the direction of ``velocity``."""
    return np.arctan2(velocity[..., 0], velocity[..., 1])


def simulate(n: int, region: Region, radius: float, params: MotionParams, seed: int,
             frames: int, walkable=None) -> Trajectory:
    """Simulates ``frames`` frames of n agents (frame 0: :func:`place_agents`, random headings
    at the mean of the speed limits). Frame f depends only on the arguments and f.
    ``walkable``: a crowd.walkable.Walkable prepared for ``radius`` (obstacles avoided)."""
    n, radius, seed = _check_common(n, region, radius, seed)
    if not isinstance(params, MotionParams):
        raise ValueError(f"params = {params!r}: expected a crowd.motion.MotionParams")
    frames = _check_int("frames", frames, 1)
    v_min, v_max = params.speed_limits(region, radius)
    substeps = params.substeps(region, radius)
    lo, hi = region._centre_bounds(radius)
    pos = place_agents(n, region, radius, seed, walkable)
    angle = _rng(seed, _STREAM_VELOCITY).uniform(-math.pi, math.pi, n)
    vel = 0.5 * (v_min + v_max) * np.stack([np.sin(angle), np.cos(angle)], axis=1)
    position = np.empty((frames, n, 2))
    velocity = np.empty((frames, n, 2))
    position[0], velocity[0] = pos, vel
    for f in range(1, frames):
        rng = _rng(seed, _STREAM_STEP, f)
        for _ in range(substeps):
            pos, vel = _step(pos, vel, rng, radius, lo, hi, params, v_min, v_max,
                             params.dt / substeps, walkable)
        position[f], velocity[f] = pos, vel
    return Trajectory(position, velocity, heading(velocity))

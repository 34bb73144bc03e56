"""Light-tree build cost and quality (lightcuts.tree.builder): PLOC build time for 1k ... 1M lights,
time per light, tree quality (sum of the cluster metric over inner nodes), and the quality
ratio against the exact greedy build.

    python benchmarks/tree_build.py                              # 1k, 10k, 100k, 1M; 3 runs
    python benchmarks/tree_build.py --sizes 1000 100000 --repeats 5
    python benchmarks/tree_build.py --greedy-sizes 2000 5000     # ratio vs exact greedy
    python benchmarks/tree_build.py --sizes --greedy-sizes --windows 1 2 4 8 16
    python benchmarks/tree_build.py --sizes --greedy-sizes --windows 1 2 4 8 --window-scene room

Scenes: n lights uniformly in the unit cube with random RGB intensities (log-normal, sigma 1);
three kinds, one tree each: "omni" (no axes, c = 0), "oriented" (axes uniform on the sphere,
c = diagonal / 16) and "directional" (directions as points on the unit sphere, no axes).
Times are the median of --repeats builds (wall clock; CPU time of this process alongside, which
tells how much other load on the machine inflated the wall time).

--windows sweeps the PLOC window (tree.WINDOW) at --window-lights lights and also reports a
proxy of rendering cost: the mean lightcut size at 100 random shading points (diffuse
material, V = 1, 2% threshold, cosine-weighted lights for "oriented"; the geometric bounds of
thesis ch. 3–4.1 computed in plain Python), because a lower metric sum does not always mean
smaller cuts.  --window-scene room puts VPL-like lights (inward normals, intensities spread
e^±4) and the shading points on five walls of the unit cube instead.
"""
from __future__ import annotations

import argparse
import heapq
import math
import os
import statistics
import pathlib
import sys
import time

import numpy as np

import lightcuts.tree.builder as lt

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from greedy_tree import GREEDY_MAX_LIGHTS, build_tree_greedy  # noqa: E402  (the test reference)

KINDS = ("omni", "oriented", "directional")


def scene(n, kind, seed=0):
    """(positions, intensity, axes, scene_diagonal) of a random scene of one light kind."""
    rng = np.random.default_rng(seed)
    rgb = np.exp(rng.normal(0.0, 1.0, (n, 1))) * rng.uniform(0.2, 1.0, (n, 3))
    if kind == "directional":
        d = rng.normal(size=(n, 3))
        return d / np.linalg.norm(d, axis=1)[:, None], rgb, None, 2.0
    pos = rng.uniform(0.0, 1.0, (n, 3))
    axes = None
    if kind == "oriented":
        axes = rng.normal(size=(n, 3))
        axes /= np.linalg.norm(axes, axis=1)[:, None]
    return pos, rgb, axes, math.sqrt(3.0)


# The five walls of the unit-cube room used by --window-scene room: (axis, value, inward sign).
WALLS = ((2, 0.0, 1.0), (2, 1.0, -1.0), (0, 0.0, 1.0), (0, 1.0, -1.0), (1, 1.0, -1.0))


def on_walls(n, rng, inset=0.0, margin=0.0):
    """n points on the room's walls and their inward normals, `inset` off the wall."""
    wall = rng.integers(0, len(WALLS), n)
    uv = rng.uniform(margin, 1.0 - margin, (n, 2))
    pos, normal = np.empty((n, 3)), np.zeros((n, 3))
    for w, (axis, value, sign) in enumerate(WALLS):
        sel = wall == w
        u, v = [a for a in range(3) if a != axis]
        pos[sel, axis] = value + sign * inset
        pos[sel, u], pos[sel, v] = uv[sel, 0], uv[sel, 1]
        normal[sel, axis] = sign
    return pos, normal


def room_scene(n, kind, seed=0):
    """VPL-like lights on the walls of a room (normals inward, intensities spread e^±4)."""
    rng = np.random.default_rng(seed)
    pos, normal = on_walls(n, rng)
    rgb = np.exp(rng.normal(0.0, 2.0, (n, 1))) * rng.uniform(0.3, 1.0, (n, 3))
    return pos, rgb, normal if kind == "oriented" else None, math.sqrt(3.0)


def timed(build, repeats):
    """Median wall and CPU seconds of `repeats` calls, and the last result."""
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        result = build()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), result


def size_table(sizes, repeats):
    print(f"PLOC build (window {lt.WINDOW}), median of {repeats} run(s)")
    head = (f"{'lights':>9} {'kind':<12} {'runs':>4} {'wall s':>8} {'cpu s':>8} "
            f"{'us/light':>9} {'us/light/log2n':>15} {'quality':>12} {'depth':>6}")
    print(head)
    print("-" * len(head))
    for n in sizes:
        for kind in KINDS:
            pos, rgb, axes, sd = scene(n, kind)
            wall, cpu, tree = timed(lambda: lt.build_tree(pos, rgb, axes, scene_diagonal=sd),
                                    repeats)
            per = wall / n * 1e6
            print(f"{n:>9} {kind:<12} {repeats:>4} {wall:>8.3f} {cpu:>8.3f} {per:>9.3f} "
                  f"{per / math.log2(n):>15.4f} {lt.tree_quality(tree, sd):>12.5g} "
                  f"{tree.depth:>6}", flush=True)
    print()


def greedy_table(sizes):
    print("Quality (sum of the metric over inner nodes; lower is better) vs the exact greedy build")
    head = (f"{'lights':>7} {'kind':<12} {'PLOC':>12} {'greedy':>12} {'ratio':>7} "
            f"{'PLOC s':>8} {'greedy s':>9}")
    print(head)
    print("-" * len(head))
    for n in sizes:
        for kind in KINDS:
            pos, rgb, axes, sd = scene(n, kind, seed=1)
            tp, _, ploc = timed(lambda: lt.build_tree(pos, rgb, axes, scene_diagonal=sd), 1)
            tg, _, greedy = timed(lambda: build_tree_greedy(pos, rgb, axes, scene_diagonal=sd),
                                  1)
            qp, qg = lt.tree_quality(ploc, sd), lt.tree_quality(greedy, sd)
            print(f"{n:>7} {kind:<12} {qp:>12.5g} {qg:>12.5g} {qp / qg:>7.3f} {tp:>8.3f} "
                  f"{tg:>9.2f}", flush=True)
    print()


# ----------------------------------------------------------------------------------------------
# Lightcut-size proxy for the window sweep


def _bound(tree, node, x):
    """Upper bound of I·G over the cluster at x (diffuse M <= 1, V <= 1); inf if x is inside."""
    lo, hi = tree.bbox_min[node].astype(float), tree.bbox_max[node].astype(float)
    d = np.maximum(0.0, np.maximum(lo - x, x - hi))
    d2 = float(d @ d)
    if d2 == 0.0:
        return math.inf
    g = float(tree.scalar[node]) / d2
    if tree.cone_cos is not None and tree.cone_cos[node] > -1:
        # Directions from the box to x lie within gamma of the centre direction; the cone
        # axis is at most beta from every light axis.
        v = x - 0.5 * (lo + hi)
        dist = math.sqrt(float(v @ v))
        radius = 0.5 * math.sqrt(float((hi - lo) @ (hi - lo)))
        gamma = math.pi if radius >= dist else math.asin(radius / dist)
        axis = tree.cone_axis[node].astype(float)
        angle = math.acos(max(-1.0, min(1.0, float(axis @ v) / dist)))
        rest = angle - math.acos(float(tree.cone_cos[node])) - gamma
        g *= math.cos(max(0.0, rest)) if rest < math.pi / 2 else 0.0
    return g


def _estimate(tree, node, x, pos, axes):
    light = tree.rep[node]
    v = x - pos[light]
    d2 = float(v @ v)
    e = float(tree.scalar[node]) / d2
    if axes is not None:
        e *= max(0.0, float(axes[light] @ v) / math.sqrt(d2))
    return e


def cut_size(tree, x, pos, axes, threshold=0.02, max_cut=1000):
    total = _estimate(tree, tree.root, x, pos, axes)
    estimate = {tree.root: total}
    heap = [(-_bound(tree, tree.root, x), tree.root)]
    size = 1
    while heap and -heap[0][0] > threshold * total and size < max_cut:
        _, node = heapq.heappop(heap)
        total -= estimate.pop(node)
        size += 1
        for child in (int(tree.left[node]), int(tree.right[node])):
            estimate[child] = _estimate(tree, child, x, pos, axes)
            total += estimate[child]
            if child >= tree.n_lights:
                heapq.heappush(heap, (-_bound(tree, child, x), child))
    return size


def window_table(windows, n, greedy_max, where):
    rng = np.random.default_rng(7)
    points = rng.uniform(0.0, 1.0, (100, 3)) if where == "cube" else \
        on_walls(100, rng, inset=1e-3, margin=0.05)[0]
    make = scene if where == "cube" else room_scene
    print(f"Window sweep at {n} lights ({where}): quality, build time, mean lightcut size "
          f"(proxy, 100 points)")
    head = f"{'kind':<9} {'window':>7} {'quality':>12} {'build s':>8} {'mean cut':>9}"
    print(head)
    print("-" * len(head))
    saved = lt.WINDOW
    try:
        for kind in ("omni", "oriented"):
            pos, rgb, axes, sd = make(n, kind, seed=2)
            labels = (["greedy"] if n <= greedy_max else []) + list(windows)
            for label in labels:
                if label == "greedy":
                    def build():
                        return build_tree_greedy(pos, rgb, axes, scene_diagonal=sd)
                else:
                    lt.WINDOW = label

                    def build():
                        return lt.build_tree(pos, rgb, axes, scene_diagonal=sd)
                wall, _, tree = timed(build, 1)
                cut = statistics.mean(cut_size(tree, x, pos, axes) for x in points)
                print(f"{kind:<9} {label!s:>7} {lt.tree_quality(tree, sd):>12.5g} "
                      f"{wall:>8.3f} {cut:>9.1f}", flush=True)
    finally:
        lt.WINDOW = saved
    print()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--greedy-sizes", type=int, nargs="*", default=[2000, 10_000],
                    help=f"sizes for the ratio vs the exact greedy build (<= "
                         f"{GREEDY_MAX_LIGHTS}); none to skip")
    ap.add_argument("--windows", type=int, nargs="*", default=[],
                    help="PLOC windows to sweep (slow: Python lightcut proxy)")
    ap.add_argument("--window-lights", type=int, default=50_000)
    ap.add_argument("--window-scene", choices=("cube", "room"), default="cube",
                    help="lights in the unit cube (as above) or VPL-like on a room's walls")
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    if args.sizes:
        size_table(args.sizes, args.repeats)
    if args.greedy_sizes:
        greedy_table(args.greedy_sizes)
    if args.windows:
        window_table(args.windows, args.window_lights, GREEDY_MAX_LIGHTS, args.window_scene)


if __name__ == "__main__":
    main()

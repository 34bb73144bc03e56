"""The exact greedy light-tree build, the slow reference the PLOC builder is measured against.

It always merges the pair of clusters with the globally smallest metric (the order that
locally-ordered clustering reproduces, Walter et al. 2008): O(n²) time, O(n) memory. It plugs
into the engine's builder as its ``clustering`` (same nodes, bounds, representatives and
rounding), so a difference between the two trees is the merge order alone.
"""
from __future__ import annotations

import heapq

import numpy as np

from lightcuts.tree.builder import LightTree, _Nodes, _pair_hash, _pair_metric, build_tree

# O(n²) time: above this it takes minutes.
GREEDY_MAX_LIGHTS = 10_000


def build_tree_greedy(positions, intensity, axes=None, *, scene_diagonal=1.0,
                      representative="random", seed=0) -> LightTree:
    """Exact greedy agglomerative build: always merges the pair with the globally smallest
    metric.  O(n²) time, O(n) memory; refuses more than GREEDY_MAX_LIGHTS lights."""
    n = np.shape(positions)[0] if np.ndim(positions) == 2 else 0
    if n > GREEDY_MAX_LIGHTS:
        raise ValueError(f"build_tree_greedy is O(n^2): {n} lights exceed the limit "
                         f"of {GREEDY_MAX_LIGHTS}; use build_tree")
    return build_tree(positions, intensity, axes, scene_diagonal=scene_diagonal,
                      representative=representative, seed=seed, clustering=greedy)


def greedy(nodes: _Nodes, c2):
    """Exact greedy clustering with a heap of each cluster's nearest neighbour and lazy
    invalidation.  Exact because the metric only grows when a cluster grows: a cached best
    stays a lower bound, and it is recomputed when its partner has been merged away."""
    n = nodes.n
    node_of = np.arange(n)  # node id held by each slot; -1 once the slot is merged away
    cones = nodes.axis is not None and c2 > 0
    inten = nodes.scalar[:n].copy()
    lo = nodes.bmin[:n].T.astype(np.float64)
    hi = nodes.bmax[:n].T.astype(np.float64)
    ax = nodes.axis[:n].T.astype(np.float64) if cones else None
    ang = nodes.angle[:n].copy() if cones else None

    def nearest(x):
        cone = (ax[:, x:x + 1], ang[x], ax, ang) if cones else ()
        d = _pair_metric(inten[x], lo[:, x:x + 1], hi[:, x:x + 1], inten, lo, hi, c2, *cone)
        valid = node_of >= 0
        valid[x] = False
        d = np.where(valid, d, np.inf)
        cand = np.flatnonzero(valid & (d == d.min()))
        hashes = _pair_hash(np.full(cand.size, node_of[x]), node_of[cand])
        y = cand[np.argmin(hashes)]
        return float(d[y]), int(hashes.min()), int(node_of[x]), int(node_of[y]), x, int(y)

    heap = [nearest(x) for x in range(n)] if n > 1 else []
    heapq.heapify(heap)
    for step in range(n - 1):
        while True:
            _, _, nx, ny, x, y = heapq.heappop(heap)
            if node_of[x] != nx:
                continue  # x itself was merged into another cluster
            if node_of[y] == ny:
                break
            heapq.heappush(heap, nearest(x))
        new = nodes.merge(np.array([nx]), np.array([ny]))[0]
        node_of[x] = new
        node_of[y] = -1
        inten[x] = nodes.scalar[new]
        lo[:, x] = nodes.bmin[new]
        hi[:, x] = nodes.bmax[new]
        if cones:
            ax[:, x] = nodes.axis[new]
            ang[x] = nodes.angle[new]
        if step < n - 2:  # clusters other than the new one remain
            heapq.heappush(heap, nearest(x))

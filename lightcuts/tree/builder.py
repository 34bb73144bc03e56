"""Light tree builder for Lightcuts (host side, pure numpy).

Implements the light tree of thesis ch. 3–4.1 ("Light tree", "Building the tree"; thesis 4.1.2.2;
Walter et al. 2005, §4): a binary tree whose leaves are the point lights and whose inner nodes
are clusters with their total intensity, bounding box, bounding cone of the light directions and
a representative light shared with exactly one child.  The tree is built bottom-up by greedy
agglomerative clustering on the cluster size metric

    d(A, B) = I(A∪B) · (L(A∪B)² + c² · (1 − cos β(A∪B))²),

I the summed scalar intensity, L the bounding-box diagonal, β the half-angle of the bounding
cone, c = scene diagonal / 16 for lights with a direction and 0 otherwise.

``build_tree`` uses Parallel Locally-Ordered Clustering (PLOC; Meister & Bittner 2018): the
clusters stay sorted along a Morton curve, each one looks for its best partner within a window
of the sorted order, and mutual nearest neighbours merge; every step is vectorised over all
clusters.  The slow exact reference, which always merges the globally cheapest pair (the
order that locally-ordered clustering, Walter et al. 2008, reproduces), lives beside the tests
that use it (``tests/greedy_tree.py``) and plugs in through ``clustering``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "LightTree",
    "build_tree",
    "cluster_metric",
    "tree_quality",
    "reduce_up",
]

# Neighbours searched on each side in the Morton order, chosen by measurement
# (benchmarks/tree_build.py --windows, 50k lights): windows 2-4 give the lowest metric sum and
# the smallest lightcuts; wider windows cost more and drift towards the greedy order, whose
# metric sum is 10-25% higher; window 1 gave ~5% larger cuts with --window-scene room.
WINDOW = 4
# Absolute widening (radians) of every merged cone, covering the rounding of the angle arithmetic.
_ANGLE_SLACK = 1e-9
# Pairs per temporary array in the blocked window search (a few dozen such arrays fit L2).
_BLOCK = 1 << 15
_F32_MAX = float(np.finfo(np.float32).max)


@dataclass
class LightTree:
    """A light tree in flat arrays.

    Nodes ``0 .. n_lights-1`` are the leaves (node i is light i), inner nodes follow in creation
    order, so every child index is smaller than its parent's.  ``scalar`` is the sum of the RGB
    intensity: it ranks clusters in the metric and weights the random representative choice.
    """

    n_lights: int
    left: np.ndarray
    right: np.ndarray
    parent: np.ndarray
    rep: np.ndarray
    rep_child: np.ndarray
    intensity: np.ndarray
    scalar: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    cone_axis: np.ndarray | None
    cone_cos: np.ndarray | None
    root: int
    depth: int


# ----------------------------------------------------------------------------------------------
# Public API


def build_tree(positions, intensity, axes=None, *, scene_diagonal=1.0, representative="random",
               seed=0, clustering=None, cone_angles=None, bounds=None, cost="lightcuts",
               falloff_angles=None) -> LightTree:
    """Builds the light tree of one light kind.

    positions: (n, 3) light positions (directional lights: their directions, points on the unit
    sphere).  intensity: (n, 3) RGB intensity >= 0.  axes: (n, 3) light directions for oriented,
    cosine-weighted and spot lights (normalised here), None for omni and directional lights.
    scene_diagonal sets c = scene_diagonal / 16 in the metric when axes are given.
    representative: "random" (left child's with probability I_left / I_parent, reproducible for a
    given seed) or "brightest" (the child with the larger scalar intensity; between equal ones at
    random, reproducibly: area-light samples all carry the same intensity, and always taking one
    side put every cluster's representative at the same corner of its cluster, so that the
    errors of a cut's clusters all had one sign — measured on scenes/glossy_plates.xml, a
    −1.6% bias at threshold 2%, −1.0% still at 0.5%).
    clustering: the merge order, a function (nodes, c2) that merges every cluster of ``nodes``
    (a :class:`_Nodes`, leaves in Morton order) through ``nodes.merge``; None is PLOC.

    Leaves that are not points (the emitters of :mod:`lightcuts.tree.emitter_tree`):
    cone_angles: (n,) half-angles in [0, π] of each leaf's own cone around its axis (needs
    axes; None: 0, the cone of one direction), so that the metric's cone term sees the leaves'
    spread of directions from the first merge on; an angle ≥ π is the whole sphere.
    bounds: (lo, hi), each (n, 3), each leaf's own bounding box (containing its position, which
    still orders the Morton curve; None: the point itself), so that the metric's L sees the
    leaves' extent. Leaf boxes and cosines are rounded outwards to float32 like merged ones.
    With both None the tree is the one of points and directions, bit for bit.

    cost: "lightcuts" (the metric above) or "pbrt" (needs axes): the orientation enters as a
    factor instead of a term, d(A, B) = I · L² · M_Ω(θ_o, θ_e) / 4π with pbrt-v4's
    orientation measure M_Ω (its light BVH's split cost, there with the box's surface area:
    M_Ω = 2π(1 − cos θ_o) + π/2 · (2 θ_w sin θ_o − cos(θ_o − 2 θ_w) − 2 θ_o sin θ_o + cos θ_o),
    θ_w = min(θ_o + θ_e, π)), θ_o the union cone's half-angle, θ_e the largest of the
    clusters' ``falloff_angles`` (per leaf, in [0, π]; None: π/2, cosine emitters). The factor
    runs from π / 4π for one flat emitter's direction to 1 for a sphere's, so clusters of
    omnidirectional lights merge by I · L² alone (the additive term's 4c² would swamp their
    distances) and scene_diagonal plays no part.
    """
    pos, rgb, ax, c2 = _validate(positions, intensity, axes, scene_diagonal, representative)
    angles, box = _validate_leaf_bounds(pos, ax, cone_angles, bounds)
    falloff = None
    if cost not in ("lightcuts", "pbrt"):
        raise ValueError(f"unknown cost {cost!r}: expected 'lightcuts' or 'pbrt'")
    if cost == "pbrt":
        if ax is None:
            raise ValueError("cost 'pbrt' needs axes")
        falloff = np.full(pos.shape[0], np.pi / 2) if falloff_angles is None else \
            np.asarray(falloff_angles, np.float64)
        if falloff.shape != (pos.shape[0],) or not np.isfinite(falloff).all() \
                or (falloff < 0).any():
            raise ValueError(f"falloff_angles must be finite, >= 0, shape ({pos.shape[0]},)")
        falloff = np.minimum(falloff, np.pi)
        c2 = 0.0
    elif falloff_angles is not None:
        raise ValueError("falloff_angles are for cost 'pbrt'")
    nodes = _Nodes(pos, rgb, ax, representative, seed, order=_morton_order(pos),
                   cone_angles=angles, bounds=box, falloff=falloff)
    (clustering or _ploc)(nodes, c2)
    return nodes.finish()


def cluster_metric(intensity_scalar, bbox_min, bbox_max, cone_cos, c) -> np.ndarray:
    """Cluster size metric I · (L² + c² · (1 − cos β)²) per cluster, in float64.

    The thesis prints sin β; 1 − cos β is used because it keeps growing past 90°, where sin β
    shrinks again, so a cone covering the whole sphere ranks worst instead of like a flat one.
    cone_cos None means lights without a direction (no angular term).
    """
    ext = np.asarray(bbox_max, np.float64) - np.asarray(bbox_min, np.float64)
    size = np.einsum("...i,...i->...", ext, ext)
    if cone_cos is not None:
        size = size + float(c) ** 2 * (1.0 - np.asarray(cone_cos, np.float64)) ** 2
    return np.asarray(intensity_scalar, np.float64) * size


def tree_quality(tree: LightTree, scene_diagonal) -> float:
    """Sum of the cluster metric over all inner nodes (lower is better); c as in build_tree."""
    inner = slice(tree.n_lights, None)
    c = scene_diagonal / 16.0 if tree.cone_cos is not None else 0.0
    cos = None if tree.cone_cos is None else tree.cone_cos[inner]
    return float(np.sum(cluster_metric(tree.scalar[inner], tree.bbox_min[inner],
                                       tree.bbox_max[inner], cos, c)))


def reduce_up(tree: LightTree, leaf_values, op) -> np.ndarray:
    """Bottom-up reduction: value[leaf i] = leaf_values[i], value[node] = op(value[left],
    value[right]).  op is a binary ufunc such as np.minimum, np.maximum or np.add.  Vectorised
    per tree level (deepest first), so the Python loop runs depth + 1 times."""
    vals = np.asarray(leaf_values)
    if vals.ndim == 0 or vals.shape[0] != tree.n_lights:
        raise ValueError(f"leaf_values must have length n_lights = {tree.n_lights} along axis 0, "
                         f"got shape {vals.shape}")
    out = np.empty((2 * tree.n_lights - 1,) + vals.shape[1:], dtype=vals.dtype)
    out[: tree.n_lights] = vals
    for level in _levels(tree.parent, tree.n_lights):
        out[level] = op(out[tree.left[level]], out[tree.right[level]])
    return out


# ----------------------------------------------------------------------------------------------
# Input checks and node storage


def _validate(positions, intensity, axes, scene_diagonal, representative):
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {pos.shape}")
    n = pos.shape[0]
    if n == 0:
        raise ValueError("no lights: positions has n == 0 rows")
    if not np.isfinite(pos).all():
        raise ValueError("positions contain NaN or Inf")
    # Bounds are stored in float32; bounding inputs also keeps the float64 metric finite.
    if np.abs(pos).max() > _F32_MAX:
        raise ValueError("positions exceed the float32 range")
    rgb = np.asarray(intensity, dtype=np.float64)
    if rgb.shape != (n, 3):
        raise ValueError(f"intensity must have shape ({n}, 3) like positions, got {rgb.shape}")
    if not np.isfinite(rgb).all():
        raise ValueError("intensity contains NaN or Inf")
    if (rgb < 0).any():
        raise ValueError("intensity must be >= 0")
    if rgb.max() > _F32_MAX:
        raise ValueError("intensity exceeds the float32 range")
    ax = None
    if axes is not None:
        ax = np.asarray(axes, dtype=np.float64)
        if ax.shape != (n, 3):
            raise ValueError(f"axes must have shape ({n}, 3) like positions, got {ax.shape}")
        if not np.isfinite(ax).all():
            raise ValueError("axes contain NaN or Inf")
        norm = np.linalg.norm(ax, axis=1)
        if (norm < 1e-12).any():
            raise ValueError("axes must be nonzero (unit) vectors")
        ax = ax / norm[:, None]
    sd = float(scene_diagonal)
    if not (np.isfinite(sd) and 0.0 <= sd <= _F32_MAX):
        raise ValueError(f"scene_diagonal must be finite and >= 0, got {scene_diagonal!r}")
    if representative not in ("random", "brightest"):
        raise ValueError(f"unknown representative {representative!r}: "
                         f"expected 'random' or 'brightest'")
    c2 = (sd / 16.0) ** 2 if ax is not None else 0.0
    return pos, rgb, ax, c2


def _validate_leaf_bounds(pos, ax, cone_angles, bounds):
    n = pos.shape[0]
    angles = box = None
    if cone_angles is not None:
        if ax is None:
            raise ValueError("cone_angles need axes")
        angles = np.asarray(cone_angles, dtype=np.float64)
        if angles.shape != (n,):
            raise ValueError(f"cone_angles must have shape ({n},), got {angles.shape}")
        if not (np.isfinite(angles).all() and (angles >= 0).all()):
            raise ValueError("cone_angles must be finite and >= 0")
        angles = np.minimum(angles, np.pi)
    if bounds is not None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        if lo.shape != (n, 3) or hi.shape != (n, 3):
            raise ValueError(f"bounds must be two ({n}, 3) arrays, got {lo.shape}, {hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError("bounds contain NaN or Inf")
        if np.maximum(np.abs(lo), np.abs(hi)).max() > _F32_MAX:
            raise ValueError("bounds exceed the float32 range")
        if not ((lo <= pos).all() and (pos <= hi).all()):
            raise ValueError("every leaf's bounds must contain its position")
        box = (lo, hi)
    return angles, box


def _leaf_cos(angles):
    """float32 cosines of the leaves' cone half-angles, rounded down (the stored cone holds
    the given one), and the half-angles they stand for (float64, as merged nodes keep)."""
    target = np.cos(angles)
    cos = target.astype(np.float32)
    cos = np.where(cos > target, np.nextafter(cos, np.float32(-2)), cos)
    cos = np.where((angles > 0) & (cos == 1), np.nextafter(np.float32(1), np.float32(0)), cos)
    cos = np.where(angles >= np.pi, np.float32(-1), np.maximum(cos, np.float32(-1)))
    angle = np.where(angles >= np.pi, np.pi, np.arccos(cos.astype(np.float64)))
    return cos.astype(np.float32), angle


class _Nodes:
    """Node arrays during the build.  Boxes, axes and cosines are the float32 values that end up
    in the tree (merging computes in float64 and rounds conservatively), so later merges bound
    what is actually stored; intensities accumulate in float64.

    Internal leaf k is input light order[k] (PLOC passes the Morton order, so that its gathers
    walk memory nearly sequentially); finish() maps back to input order."""

    def __init__(self, pos, rgb, axes, representative, seed, order, cone_angles=None,
                 bounds=None, falloff=None):
        n = pos.shape[0]
        m = 2 * n - 1
        self.n = n
        self.order = order
        self.count = n
        # Leaf rows in input order, as they go into the tree.  Leaf boxes are the float32
        # position rounded outwards, so they contain the exact light.
        p32 = pos.astype(np.float32)
        self.leaf = {
            "rgb": rgb, "scalar": rgb.sum(axis=1),
            "bmin": np.where(p32 > pos, np.nextafter(p32, np.float32(-np.inf)), p32),
            "bmax": np.where(p32 < pos, np.nextafter(p32, np.float32(np.inf)), p32)}
        if bounds is not None:
            lo, hi = bounds
            lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
            self.leaf["bmin"] = np.where(lo32 > lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
            self.leaf["bmax"] = np.where(hi32 < hi, np.nextafter(hi32, np.float32(np.inf)), hi32)
        self.left = np.full(m, -1, np.int32)
        self.right = np.full(m, -1, np.int32)
        self.rep = np.full(m, -1, np.int32)
        self.rep[:n] = np.arange(n)
        self.rep_child = np.full(m, -1, np.int8)
        self.height = np.zeros(m, np.int32)
        self.rgb = np.empty((m, 3))
        self.scalar = np.empty(m)
        self.bmin = np.empty((m, 3), np.float32)
        self.bmax = np.empty((m, 3), np.float32)
        self.axis = self.angle = self.cos = None
        if axes is not None:
            self.leaf.update(axis=axes.astype(np.float32), cos=np.ones(n, np.float32))
            self.axis = np.empty((m, 3), np.float32)
            self.angle = np.zeros(m)
            self.cos = np.empty(m, np.float32)
            if cone_angles is not None:
                self.leaf["cos"], leaf_angle = _leaf_cos(cone_angles)
                self.angle[:n] = leaf_angle[order]
        for name, rows in self.leaf.items():
            getattr(self, name)[:n] = np.take(rows, order, axis=0)
        #: θ_e per node (largest below) for cost "pbrt", else None
        self.falloff = None
        if falloff is not None:
            self.falloff = np.zeros(m)
            self.falloff[:n] = falloff[order]
        self.brightest = representative == "brightest"
        # One draw per inner node in creation order: the same seed gives the same tree.
        self.u = np.random.default_rng(seed).random(max(n - 1, 0))

    def merge(self, a, b):
        """Creates one inner node per pair (a[k], b[k]) of node ids; returns the new ids."""
        k = a.size
        new = slice(self.count, self.count + k)
        self.count += k

        def pair(arr):
            return np.take(arr, a, axis=0), np.take(arr, b, axis=0)

        self.left[new] = a
        self.right[new] = b
        np.add(np.maximum(*pair(self.height)), 1, out=self.height[new])
        np.add(*pair(self.rgb), out=self.rgb[new])
        sa, sb = pair(self.scalar)
        total = np.add(sa, sb, out=self.scalar[new])
        np.minimum(*pair(self.bmin), out=self.bmin[new])
        np.maximum(*pair(self.bmax), out=self.bmax[new])
        if self.falloff is not None:
            np.maximum(*pair(self.falloff), out=self.falloff[new])
        if self.axis is not None:
            t1, t2 = pair(self.angle)
            # Scattered directions soon give sphere-covering cones; their union needs no math.
            open_ = np.flatnonzero((t1 < np.pi) & (t2 < np.pi))
            axis, angle, cos = np.take(self.axis, a, axis=0), np.full(k, np.pi), np.full(k, -1.0)
            axis[open_], angle[open_], cos[open_] = _cone_union(
                axis[open_].astype(np.float64), t1[open_],
                np.take(self.axis, b[open_], axis=0).astype(np.float64), t2[open_])
            self.axis[new], self.angle[new], self.cos[new] = axis, angle, cos
        u = self.u[new.start - self.n: new.stop - self.n]
        if self.brightest:
            # Equal within float64 rounding of the sums of equal intensities.
            tie = np.abs(sa - sb) <= 1e-9 * total
            take_left = np.where(tie, u < 0.5, sa > sb)
        else:
            p_left = np.divide(sa, total, out=np.full(k, 0.5), where=total > 0)
            take_left = u < p_left
        self.rep[new] = np.where(take_left, *pair(self.rep))
        self.rep_child[new] = np.where(take_left, 0, 1)
        return np.arange(new.start, new.stop)

    def finish(self) -> LightTree:
        n = self.n
        m = 2 * n - 1

        def node_rows(name):
            """float32 node array: the leaves in input order, then the inner nodes."""
            arr = getattr(self, name)
            if arr is None:
                return None
            out = np.empty(arr.shape, np.float32)
            out[:n] = self.leaf[name]
            out[n:] = arr[n:]
            return out

        node_id = np.concatenate((self.order, np.arange(n, m))).astype(np.int32)
        left = np.concatenate((self.left[:n], node_id[self.left[n:]]))
        right = np.concatenate((self.right[:n], node_id[self.right[n:]]))
        parent = np.full(m, -1, np.int32)
        parent[left[n:]] = np.arange(n, m)
        parent[right[n:]] = np.arange(n, m)
        return LightTree(
            n_lights=n,
            left=left,
            right=right,
            parent=parent,
            rep=np.concatenate((np.arange(n), node_id[self.rep[n:]])).astype(np.int32),
            rep_child=self.rep_child,
            intensity=node_rows("rgb"),
            scalar=node_rows("scalar"),
            bbox_min=node_rows("bmin"),
            bbox_max=node_rows("bmax"),
            cone_axis=node_rows("axis"),
            cone_cos=node_rows("cos"),
            root=m - 1,
            depth=int(self.height[m - 1]),
        )


# ----------------------------------------------------------------------------------------------
# Geometry


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2],
                     u[0] * v[1] - u[1] * v[0]])


def _angle(u, v):
    """Angle between the columns of u and v, (3, k), any lengths; atan2 stays accurate near 0
    and pi, where arccos of the dot product loses half the digits."""
    c = _cross(u, v)
    return np.arctan2(np.sqrt(_dot(c, c)), _dot(u, v))


def _cone_union(a1, t1, a2, t2):
    """Smallest cone containing the cones (a1, t1) and (a2, t2); axes (k, 3) float64.

    Returns the float32 axis, the half-angle matching the stored cosine, and the float32
    cosine, rounded so that the stored cone contains both inputs.
    """
    swap = t2 > t1
    stored = np.where(swap, a2.T, a1.T)
    narrow = np.where(swap, a1.T, a2.T)
    tw = np.maximum(t1, t2)
    tn = np.minimum(t1, t2)
    theta = _angle(stored, narrow)  # exactly 0 for equal axes, keeping parallel lights exact
    wide = stored / np.sqrt(_dot(stored, stored))
    half = 0.5 * (tw + tn + theta)
    # Otherwise the wide cone already holds the narrow one, or the union covers the sphere.
    rotate = (theta + tn > tw) & (half < np.pi)
    perp = narrow - _dot(wide, narrow) * wide
    pnorm = np.sqrt(_dot(perp, perp))
    # Opposite axes leave the rotation plane open: any direction orthogonal to `wide` will do.
    flat = np.flatnonzero(pnorm < 1e-12)
    if flat.size:
        w = wide[:, flat]
        e = np.eye(3)[:, np.argmin(np.abs(w), axis=0)]
        perp[:, flat] = _cross(w, e)
        pnorm[flat] = np.sqrt(_dot(perp[:, flat], perp[:, flat]))
    rot = half - tw
    axis = np.cos(rot) * wide + (np.sin(rot) / pnorm) * perp
    axis32 = np.where(rotate, axis / np.sqrt(_dot(axis, axis)), stored).astype(np.float32)
    axis = axis32.astype(np.float64)
    # Measured from the rounded axis, so the stored cone holds both inputs, not just the ideal.
    need = np.maximum(_angle(axis, stored) + tw, _angle(axis, narrow) + tn)
    full = need >= np.pi
    target = np.cos(need + _ANGLE_SLACK)
    cos = target.astype(np.float32)
    cos = np.where(cos > target, np.nextafter(cos, np.float32(-2)), cos)
    # float32 has no cosine within 6e-8 of 1: a tiny nonzero cone must not round to zero width.
    cos = np.where((need > 0) & (cos == 1), np.nextafter(np.float32(1), np.float32(0)), cos)
    cos = np.where(full, np.float32(-1), np.maximum(cos, np.float32(-1)))
    angle = np.where(full, np.pi, np.arccos(cos.astype(np.float64)))
    return axis32.T, angle, cos


def _pair_metric(i1, lo1, hi1, i2, lo2, hi2, c2, ax1=None, t1=None, ax2=None, t2=None,
                 spherical=False, te1=None, te2=None):
    """Metric of merging clusters 1 and 2, vectorised over broadcast 1-d arrays; boxes and axes
    are coordinate-first, (3, k).  The cone union here is the ideal one (no float32 rounding);
    spherical: all cones cover the sphere.  te1, te2 (the clusters' θ_e): cost "pbrt" (see
    build_tree), the cone's factor instead of the c² term.  Works in the inputs' precision, in
    place on temporaries (the window search is hot)."""
    e = np.maximum(hi1[0], hi2[0])
    e -= np.minimum(lo1[0], lo2[0])
    size = e * e
    for a in (1, 2):
        np.maximum(hi1[a], hi2[a], out=e)
        e -= np.minimum(lo1[a], lo2[a])
        e *= e
        size += e
    if te1 is not None:
        if ax1 is not None and not spherical:
            size *= _m_omega(_union_angle(ax1, t1, ax2, t2), np.maximum(te1, te2))
        size *= i1 + i2
        return size
    if ax1 is not None and c2 > 0:
        u = ax1[0] * ax2[0]
        u += ax1[1] * ax2[1]
        u += ax1[2] * ax2[2]
        np.clip(u, -1.0, 1.0, out=u)
        np.arccos(u, out=u)
        u += t1
        u += t2
        u *= 0.5
        np.minimum(u, np.pi, out=u)
        np.maximum(u, np.maximum(t1, t2), out=u)  # half-angle of the union cone
        u *= 0.5
        np.sin(u, out=u)
        u *= u
        u *= 2.0  # 1 - cos = 2 sin²(half / 2), no cancellation for narrow cones
        u *= u
        u *= c2
        size += u
    elif spherical:
        size += 4.0 * c2
    size *= i1 + i2
    return size


def _union_angle(ax1, t1, ax2, t2):
    """Half-angle of the (ideal) union of two cones, axes (3, k)."""
    u = ax1[0] * ax2[0] + ax1[1] * ax2[1] + ax1[2] * ax2[2]
    u = np.arccos(np.clip(u, -1.0, 1.0))
    u = np.minimum(0.5 * (u + t1 + t2), np.pi)
    return np.maximum(u, np.maximum(t1, t2))


def _m_omega(theta_o, theta_e):
    """pbrt-v4's orientation measure M_Ω(θ_o, θ_e) / 4π (see build_tree): 1 for a sphere."""
    tw = np.minimum(theta_o + theta_e, np.pi)
    so, co = np.sin(theta_o), np.cos(theta_o)
    m = 2.0 * np.pi * (1.0 - co) + 0.5 * np.pi * (2.0 * tw * so - np.cos(theta_o - 2.0 * tw)
                                                   - 2.0 * theta_o * so + co)
    return m * (0.25 / np.pi)


def _pair_hash(x, y):
    """Tie-break key of the unordered pair of node ids {x, y}: distinct pairs never collide
    (the splitmix64 finaliser is a bijection), and it is pseudo-random, so with all metrics tied
    (coincident lights with c = 0, zero intensities) a constant fraction of the clusters still
    finds a mutual partner.  Ordering ties by index instead would make every cluster pick the
    same lowest index and merge one pair per PLOC iteration."""
    lo = np.minimum(x, y).astype(np.uint64)
    hi = np.maximum(x, y).astype(np.uint64)
    z = (lo << np.uint64(32)) | hi
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _spread3(v):
    """Inserts two zero bits between the low 21 bits of v (uint64)."""
    v = v & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


def _morton_order(pos):
    """Light indices sorted by the 63-bit Morton code of their position.  One scale for all
    axes keeps the curve isotropic in flat scenes.  numpy's default sort is deterministic (not
    stable) and several times faster than the stable one on 64-bit keys."""
    lo = pos.min(axis=0)
    extent = float((pos.max(axis=0) - lo).max())
    scale = (2**21 - 1) / extent if extent > 0 else 0.0
    q = np.minimum((pos - lo) * scale, 2**21 - 1).astype(np.uint64)
    code = (_spread3(q[:, 0]) << np.uint64(2)) | (_spread3(q[:, 1]) << np.uint64(1)) \
        | _spread3(q[:, 2])
    return np.argsort(code)


# ----------------------------------------------------------------------------------------------
# Builders


def _offer(best_d, best_j, ids, start, offset, d, idx):
    """Offers partner i + offset with metric d[i - start] to the clusters i = start, ...; keeps
    the smaller (metric, pair hash), a strict total order over pairs."""
    s = slice(start, start + d.size)
    cur = best_d[s]
    better = d < cur
    tie = d == cur
    if tie.any():
        tie = np.flatnonzero(tie)
        i = tie + start
        better[tie] = _pair_hash(ids[i], ids[i + offset]) < _pair_hash(ids[i], ids[best_j[i]])
    np.copyto(cur, d, where=better)
    np.copyto(best_j[s], idx[start + offset: start + offset + d.size], where=better)


def _best_partners(inten, lo, hi, cone, c2, ids, r, falloff=None):
    """Position of every cluster's best partner within r positions on either side.  Each pair
    (i, i + k) is evaluated once and offered to both ends, so both see the same value and the
    smallest pair of the total order is always mutual.  Blocks of rows stay in cache."""
    m = ids.size
    best_d = np.full(m, np.inf, inten.dtype)
    best_j = np.full(m, -1, np.int32)
    idx = np.arange(m, dtype=np.int32)
    for s in range(0, m - 1, _BLOCK):
        t = min(m - 1, s + _BLOCK)
        # With every cone in reach covering the sphere, the angular term is the constant 4 c².
        spherical = bool(cone) and bool((cone[1][s:t + r] >= np.pi).all())
        for k in range(1, r + 1):
            a = slice(s, min(t, m - k))
            b = slice(a.start + k, a.stop + k)
            if a.stop <= a.start:
                break
            pair_cone = (cone[0][:, a], cone[1][a], cone[0][:, b], cone[1][b]) \
                if cone and not spherical else ()
            te = {} if falloff is None else {"te1": falloff[a], "te2": falloff[b]}
            d = _pair_metric(inten[a], lo[:, a], hi[:, a], inten[b], lo[:, b], hi[:, b], c2,
                             *pair_cone, spherical=spherical, **te)
            _offer(best_d, best_j, ids, a.start, k, d, idx)
            _offer(best_d, best_j, ids, b.start, -k, d, idx)
    return best_j


def _ploc(nodes: _Nodes, c2):
    """PLOC: repeatedly merges the mutual nearest neighbours within WINDOW positions in the
    Morton order; merged clusters take the lower position, so the order is preserved.

    The window search runs in float32 (4x the float64 throughput) on copies of the cluster
    data in Morton order, rescaled so the metric stays in float32 range (a global scale does
    not change which pair is smaller)."""
    n = nodes.n
    pbrt = nodes.falloff is not None
    cones = nodes.axis is not None and (c2 > 0 or pbrt)
    origin = nodes.bmin[:n].min(axis=0).astype(np.float64)
    length = max(float((nodes.bmax[:n].max(axis=0) - origin).max()), 2.0 * np.sqrt(c2))
    inv_len = 1.0 / length if length > 0 else 1.0
    peak = float(nodes.scalar[:n].max())
    inv_int = 1.0 / peak if peak > 0 else 1.0

    def scaled(ids):
        """Float32 search data of the nodes ids: intensity, box min and max, cone (3, k) each."""
        data = [(nodes.scalar[ids] * inv_int)[None],
                ((np.take(nodes.bmin, ids, axis=0) - origin) * inv_len).T,
                ((np.take(nodes.bmax, ids, axis=0) - origin) * inv_len).T]
        if cones:
            data += [np.take(nodes.axis, ids, axis=0).T, nodes.angle[ids][None]]
        if pbrt:
            data += [nodes.falloff[ids][None]]
        return np.concatenate(data).astype(np.float32)

    c2s = np.float32(c2 * inv_len * inv_len)
    ids = np.arange(n)  # the leaves are already in Morton order (see _Nodes)
    data = scaled(ids)
    while ids.size > 1:
        m = ids.size
        cone = (data[7:10], data[10]) if cones else ()
        partner = _best_partners(data[0], data[1:4], data[4:7], cone, c2s, ids,
                                 min(WINDOW, m - 1), data[11] if pbrt else None)
        pos = np.arange(m)
        first = np.flatnonzero((partner[partner] == pos) & (partner > pos))
        if first.size == 0:
            raise RuntimeError("PLOC iteration merged no pair (broken tie-breaking order)")
        second = partner[first]
        ids[first] = nodes.merge(ids[first], ids[second])
        data[:, first] = scaled(ids[first])
        keep = np.ones(m, bool)
        keep[second] = False
        ids = ids[keep]
        data = data[:, keep]


# ----------------------------------------------------------------------------------------------
# Tree traversal without recursion


def _node_depths(parent):
    """Depth of every node (root 0) by pointer jumping: O(n log depth), no recursion."""
    depth = (parent >= 0).astype(np.int32)
    anc = parent.astype(np.int32)
    while True:
        live = np.flatnonzero(anc >= 0)
        if live.size == 0:
            return depth
        up = anc[live]
        depth[live] += depth[up]
        anc[live] = anc[up]


def _levels(parent, n_lights):
    """Inner nodes grouped by depth, deepest first: every group only needs deeper groups."""
    inner = np.arange(n_lights, parent.size)
    depth = _node_depths(parent)[inner]
    order = np.argsort(-depth, kind="stable")
    cuts = np.flatnonzero(np.diff(depth[order])) + 1
    return np.split(inner[order], cuts)

"""Lightcuts cut refinement, batched in lock-step (system.md §2 "Cut refinement",
"Batched refinement"; thesis 3.3, 4.1.3, 4.2.4).

Every lane (a camera sample's shading point) keeps its cut in a max-heap on the clusters'
error bounds, held in per-lane local memory (``dr.alloc_local``), and the whole batch refines
inside one symbolic ``dr.while_loop``: each iteration every unfinished lane pops its
worst cluster, re-uses the representative's M·G·V for the child that shares it and traces one
shadow ray — all lanes' rays in one ``scene.ray_test`` — for the other child. A lane stops when
the stopping criterion holds, when its cut reaches ``max_cut``, or when no cluster with a
non-zero bound is left. Leaves are exact and clusters with a zero bound contribute nothing, so
neither enters the heap.

Stopping criteria (``criterion``):

- ``"max"`` — Walter et al.'s per-cluster rule: the largest bound is below ``threshold ×
  L_current`` (then every other cluster is below too).
- ``"rms"`` (default) — the same, and in addition the root-sum-square of the bounds of the
  cut's *VPL* clusters (of all its clusters in scenes with glossy lobes or wide cones, below)
  is below ``RMS_FACTOR × threshold × L_current``:
  ``sqrt(Σ_C E_C²) ≤ k·t·L``. A pixel's error is the sum of its clusters' errors; they
  partly cancel, so it grows like the square root of their number, and the per-cluster rule
  alone lets it grow with the cut. That matters for VPLs (indirect light). Measured on the
  Cornell box (benchmarks/gi_accuracy.py), under the per-cluster rule at 2%: a GI cut holds
  ~220 clusters, 165 of them with bounds of 0.3–1 × t·L, and a VPL cluster's actual error is
  8% of its bound on average (RMS 13%: VPLs on differently oriented walls, partly occluded,
  close to the receiver), against ~120 clusters and 2% (RMS 5%) for the area light. So the
  GI error's 99th percentile is 2.2–5.4 × t (worst at small thresholds, where cuts are
  largest) and only 67–98% of the pixels are within 2 × t; under ``"rms"`` the 99th
  percentile is below 1.8 × t at thresholds 1–6%. Clamping is not the cause (without it
  only 2–4% more of the pixels are within 2 × t). Direct-light clusters are left to the
  per-cluster rule, which already holds there: without VPLs both criteria are the same rule,
  at the same cost — except where a cluster's actual error can be most of its bound: glossy
  lobes (a cluster straddling the highlight) and lights facing more than 90° apart in one
  cluster (sphere emitters, whose samples behind the terminator give 0). There the rule
  applies to every cluster of the cut (:func:`_rms_kinds`). Measured on
  scenes/glossy_plates.xml (roughplastic α 0.005–0.1, five sphere lights, 64², 1 spp) under
  the per-cluster rule at 2%: 77% (random) and 82% (brightest) of the lit pixels within
  2 × t, mean error 2.5% / 2.4%; a failing pixel's final cut holds ~140 clusters whose
  estimates are each 0.5–0.7% of L too high (twice their true value). With the rule on all
  clusters: 99.9% / 99.8%, mean 0.5% / 0.4%, for 2–3× the shadow rays on that scene only
  (the shipped diffuse scenes with planar lights are unchanged, bit for bit). The rule also
  covers an environment map's directional clusters: on a diffuse ground under the sky (48²,
  16,384 directions) the per-cluster rule leaves 98.8–99.1% of the lit pixels within 2 × t
  (mean bias +0.2 to +0.5%: cuts stop on an upward fluctuation of the estimate); with the
  rule 99.96–100%, for 2.3–2.8× the shadow rays (55 → 155 per pixel on scenes/envmap.xml).

Kernels are specialised at trace time: only the light kinds of the scene's forest and the
glossy lobes of its materials are traced into them.
"""
from __future__ import annotations

import dataclasses
import functools

import drjit as dr
import mitsuba as mi

from .bounds import geometric_bound
from .forest import INVALID, LightForest
from .heap import Heap
from .lights import Kind
from .materials import MaterialBound
from .shading import Attenuation, clamp_excess, sample_any

#: heap key of a leaf VPL kept in the cut only so that it can be clamped at the end
CLAMP_KEY = -1.0

CRITERIA = ("max", "rms")
#: k of the ``"rms"`` criterion. Measured on the Cornell box's GI (benchmarks/gi_accuracy.py,
#: 64²–96², 4k–16k light paths, 4 seeds, both representatives, with and without attenuation,
#: thresholds 1–6%): with 3 at least 99.5% of the pixels are within 2 × threshold of linear;
#: 3.5 saves ~15% of the shadow rays but reaches 99.0% in one case, 4 fails at 2%.
RMS_FACTOR = 3.0


@dataclasses.dataclass
class CutResult:
    L: mi.Color3f
    cut_size: mi.UInt32
    shadow_rays: mi.UInt32


class Refiner:
    """Evaluation and bounds of the forest's nodes at a batch of shading points."""

    def __init__(self, scene, forest: LightForest, si, bsdf, mat: MaterialBound,
                 atten: Attenuation = Attenuation()):
        self.scene, self.forest, self.si, self.bsdf, self.mat = scene, forest, si, bsdf, mat
        self.atten = atten
        self.ctx = mi.BSDFContext()

    def evaluate(self, node, active):
        """M·G of the node's representative (unit intensity) and its shadow ray."""
        rep = dr.gather(mi.UInt32, self.forest.rep, node, active)
        s = sample_any(self.forest.lights, rep, self.si, active, self.atten)
        fval = self.bsdf.eval(self.ctx, self.si, self.si.to_local(s.wo), active)
        return dr.select(active, fval * s.g, 0.0), s.ray

    def bound(self, node, active):
        """Scalar (luminance) error bound of the node's cluster; 0 for leaves."""
        f = self.forest
        inner = active & (dr.gather(mi.UInt32, f.other, node, active) != INVALID)
        c = ClusterGeometry(f, self.si.p, node, inner, self.atten)
        y = mi.luminance(self.mat.bound(c.dmin, c.dmax) * c.intensity)
        # Lights that share one position and one axis have one M·G·V: the representative's
        # estimate of such a cluster is exact, its error bound 0 (spots may differ in angles).
        exact = dr.all(c.bmin == c.bmax)
        if c.cone is not None:
            exact &= c.cone >= 1.0
        if f.has_spot:
            exact &= c.kind != int(Kind.SPOT) if c.kind is not None else False
        # inf · 0 must read as 0 (nothing to refine), never NaN.
        return dr.select(inner & ~exact & (y > 0) & (c.g > 0), y * c.g, 0.0)

    def visible(self, ray, active):
        return active & ~self.scene.ray_test(ray, active)

    def visibility(self, node, est, ray, active):
        """(whether the node's representative is visible, whether a shadow ray was traced)
        where ``active``; ``est`` is its unoccluded estimate I·M·G. Reconstruction cuts
        (:mod:`lightcuts.reconstruction`) answer some queries without a ray."""
        return self.visible(ray, active), active


class ClusterGeometry:
    """What the bounds of a node's cluster need at each lane's point ``x``: its box, kind,
    cone and intensity, G^bound (per kind, selected per lane) and the box of light directions
    ``[dmin, dmax]`` the material bound takes (shared by lightcuts' error bound and the
    stochastic cut's importance)."""

    def __init__(self, f: LightForest, x, node, m, atten: Attenuation):
        self.bmin = dr.gather(mi.Point3f, f.bmin, node, m)
        self.bmax = dr.gather(mi.Point3f, f.bmax, node, m)
        self.kind = dr.gather(mi.UInt32, f.kind, node, m) if len(f.kinds) > 1 else None
        axis = self.cone = None
        if any(k.has_axis for k in f.kinds):
            axis = dr.gather(mi.Vector3f, f.axis, node, m)
            self.cone = dr.gather(mi.Float, f.cone_cos, node, m)
        beam = dr.gather(mi.Float, f.beam, node, m) if f.has_spot else None
        cutoff = dr.gather(mi.Float, f.cutoff, node, m) if f.has_spot else None
        self.g = self.dmin = self.dmax = None
        for k in f.kinds:
            gk, (lo, hi) = geometric_bound(k, x, self.bmin, self.bmax, axis, self.cone, beam,
                                           cutoff, atten)
            if self.g is None:
                self.g, self.dmin, self.dmax = gk, lo, hi
            else:
                s = self.kind == int(k)
                self.g = dr.select(s, gk, self.g)
                self.dmin, self.dmax = dr.select(s, lo, self.dmin), dr.select(s, hi, self.dmax)
        self.intensity = dr.gather(mi.Color3f, f.intensity, node, m)


def refine(refiner: Refiner, active, threshold, max_cut: int, base=None,
           clamp: float = 0.0, criterion: str = "rms") -> CutResult:
    """Refines every active lane's cut; ``threshold`` is per lane, ``base`` the radiance the
    lane already has (emission), which counts in the stopping criterion, ``criterion`` one of
    :data:`CRITERIA` (see the module doc). With ``clamp`` > 0, leaf VPLs stay in the heap
    (with a key below every bound, so never popped) and after refinement each one's
    contribution is capped at ``clamp`` × the lane's total.

    With clamping, the stopping criterion compares against the total *after* clamping the
    largest leaf VPL: a 1/d² spike would otherwise inflate ``L_current`` a hundredfold and let
    clusters through whose error is large against the clamped pixel."""
    if criterion not in CRITERIA:
        raise ValueError(f"refine: criterion {criterion!r} is invalid; allowed: "
                         f"{' | '.join(CRITERIA)}")
    f = refiner.forest
    vpl_kinds = [k for k in f.kinds if k.is_vpl]
    clamp_vpls = clamp > 0 and bool(vpl_kinds)
    rms_kinds = _rms_kinds(f, refiner.mat, vpl_kinds)
    rms = criterion == "rms" and bool(rms_kinds)
    is_vpl = functools.partial(_is_vpl, f, vpl_kinds)
    in_rms = functools.partial(_is_vpl, f, rms_kinds)

    def entry(node, b, c, inten, m, spike):
        """(key, whether to keep the node in the heap, updated largest leaf-VPL luminance)."""
        keep = m & (b > 0)
        k = b
        if clamp_vpls:
            leaf = dr.gather(mi.UInt32, f.other, node, m) == INVALID
            vpl = is_vpl(node, m)
            candidate = m & leaf & vpl & dr.any(c > 0)
            keep |= candidate
            k = dr.select(candidate, CLAMP_KEY, b)
            spike = dr.select(candidate, dr.maximum(spike, mi.luminance(inten * c)), spike)
        return k, keep, spike

    n = dr.width(active)
    # The cut's nodes by error bound; the payload is the representative's M·G·V.
    heap = Heap.alloc(max(max_cut, len(f.roots)), lambda k1, v1, k2, v2: k1 > k2)
    count = dr.zeros(mi.UInt32, n)
    L = dr.zeros(mi.Color3f, n)
    rays = dr.zeros(mi.UInt32, n)
    spike = dr.zeros(mi.Float, n)
    squares = _VplSquares.zeros(n) if rms else ()
    base_y = mi.Float(0.0) if base is None else mi.luminance(base)

    # The cut starts as the roots of all trees (forest.roots is in the order of forest.kinds).
    for root, kind in zip(f.roots, f.kinds):
        node = dr.full(mi.UInt32, root, n)
        mg, ray = refiner.evaluate(node, active)
        inten = dr.gather(mi.Color3f, f.intensity, node, active)
        trace = active & dr.any(mg * inten > 0)
        vis, traced = refiner.visibility(node, inten * mg, ray, trace)
        c = dr.select(vis, mg, 0.0)
        L += inten * c
        rays += dr.select(traced, 1, 0)
        b, keep, spike = entry(node, refiner.bound(node, active), c, inten, active, spike)
        if rms and kind in rms_kinds:
            squares = _VplSquares.add(squares, b, 1, keep)
        heap = heap.sift_up((b, node, c), count, keep)
        count = dr.select(keep, count + 1, count)
    cut = dr.select(active, len(f.roots), 0) + dr.zeros(mi.UInt32, n)
    zero = dr.zeros(mi.UInt32, n)

    def should_refine(key, count, cut, L, spike, squares):
        top = key.read(zero, count > 0)
        total = mi.luminance(L) + base_y
        if clamp_vpls:
            total -= dr.maximum(spike - clamp * total, 0.0)
        limit = threshold * total
        go = top > limit
        if rms:
            # top > 0: a cut of clamping leaves only has nothing left to refine.
            go |= (top > 0) & _VplSquares.exceeds(squares, RMS_FACTOR * limit)
        return active & (count > 0) & (cut < max_cut) & go

    def cond(key, val, pay, count, cut, L, rays, spike, squares, go):
        return go

    def body(key, val, pay, count, cut, L, rays, spike, squares, go):
        h = heap.with_locals(key, val, pay)
        popped = key.read(zero, go)
        node = val.read(zero, go)
        parent_mgv = pay.read(zero, go)
        shared = dr.gather(mi.UInt32, f.shared, node, go)
        other = dr.gather(mi.UInt32, f.other, node, go)
        i_parent = dr.gather(mi.Color3f, f.intensity, node, go)
        i_shared = dr.gather(mi.Color3f, f.intensity, shared, go)
        i_other = dr.gather(mi.Color3f, f.intensity, other, go)

        # The shared child keeps the parent's M·G·V; only the other child traces a ray.
        mg, ray = refiner.evaluate(other, go)
        trace = go & dr.any(mg * i_other > 0)
        vis, traced = refiner.visibility(other, i_other * mg, ray, trace)
        other_mgv = dr.select(vis, mg, 0.0)
        rays[traced] = rays + 1
        L[go] = L + i_shared * parent_mgv + i_other * other_mgv - i_parent * parent_mgv

        b_shared, push_s, spike = entry(shared, refiner.bound(shared, go), parent_mgv, i_shared,
                                        go, spike)
        b_other, push_o, spike = entry(other, refiner.bound(other, go), other_mgv, i_other, go,
                                       spike)
        if rms:
            # Both children belong to the parent's tree, hence to its kind.
            m = go & in_rms(node, go)
            squares = _VplSquares.add(squares, popped, -1, m)
            squares = _VplSquares.add(squares, b_shared, 1, m & push_s)
            squares = _VplSquares.add(squares, b_other, 1, m & push_o)
        # Pop the root and insert the children: the first child to insert takes the root's
        # place (one sift-down); a second one is pushed (one sift-up); with none, the last
        # entry takes the root's place.
        last = h.read(count - 1, go)
        none = go & ~push_s & ~push_o
        count[none] = count - 1
        first = tuple(dr.select(push_s, a, dr.select(push_o, b, z)) for a, b, z in
                      zip((b_shared, shared, parent_mgv), (b_other, other, other_mgv), last))
        h = h.sift_down(first, count, go & (count > 0))
        both = push_s & push_o
        h = h.sift_up((b_other, other, other_mgv), count, both)
        count[both] = count + 1
        cut[go] = cut + 1
        if rms:
            squares, h = _VplSquares.resum(squares, h, count, in_rms, go)
        return (*h.locals(), count, cut, L, rays, spike, squares,
                should_refine(h.key, count, cut, L, spike, squares))

    key, val, pay, count, cut, L, rays, _, _, _ = dr.while_loop(
        (*heap.locals(), count, cut, L, rays, spike, squares,
         should_refine(heap.key, count, cut, L, spike, squares)), cond, body,
        label="lightcuts_refine")
    if clamp_vpls:
        L = _clamp_leaves(f, key, val, pay, count, L, clamp, active, n)
    # Float rounding of the running sum may leave a tiny negative value.
    return CutResult(dr.maximum(L, 0.0), cut, rays)


def _rms_kinds(f: LightForest, mat: MaterialBound, vpl_kinds):
    """The light kinds whose clusters the ``"rms"`` rule sums: the VPLs, or every kind where
    a cluster's error can be most of its bound (glossy lobes, wide cones; see the module doc).
    Decided at trace time for the whole scene: the shipped diffuse scenes keep their kernels."""
    if f.wide_cones or mat.has_glossy:
        return list(f.kinds)
    # An environment map's hundreds of directional clusters add up like VPLs (module doc).
    return vpl_kinds + [k for k in f.kinds if k == Kind.DIRECTIONAL and
                        f.trees[k].n_lights > 1]


def _is_vpl(f: LightForest, vpl_kinds, node, m):
    """Whether each lane's node belongs to one of ``vpl_kinds``' trees (no gather when the
    kinds decide)."""
    if len(vpl_kinds) == len(f.kinds):
        return mi.Bool(True)
    kind = dr.gather(mi.UInt32, f.kind, node, m)
    vpl = kind == int(vpl_kinds[0])
    for other_kind in vpl_kinds[1:]:
        vpl |= kind == int(other_kind)
    return vpl


class _VplSquares:
    """Σ E_C² over the VPL clusters of each lane's cut, kept up to date as clusters enter and
    leave, as the tuple (Float64 sum of the finite squares, Float64 sum of the squares added
    since the last exact sum, Int32 number of infinite bounds).

    A float32 square is exact in float64, so the running sum only carries the rounding of its
    additions, below ~1e-11 × the squares added. Bounds can span 27 decades (VPLs 1e-6 above
    the receiver): once the large ones have left, that rounding could exceed the sum itself,
    so where the sum falls below RESUM × the squares added it is summed again over the heap."""

    RESUM = 1e-8

    @staticmethod
    def zeros(n):
        return dr.zeros(mi.Float64, n), dr.zeros(mi.Float64, n), dr.zeros(mi.Int32, n)

    @staticmethod
    def add(squares, key, sign: int, m):
        """Adds (sign 1) or removes (sign -1) the cluster of heap key ``key`` where ``m``;
        keys ≤ 0 (clamping leaves) are no clusters."""
        s2, added, n_inf = squares
        m = m & (key > 0)
        finite = m & dr.isfinite(key)
        k2 = dr.square(mi.Float64(dr.select(finite, key, 0.0)))
        s2 = dr.select(finite, s2 + sign * k2, s2)
        if sign > 0:
            added = dr.select(finite, added + k2, added)
        n_inf = dr.select(m & ~finite, n_inf + sign, n_inf)
        return s2, added, n_inf

    @staticmethod
    def resum(squares, heap: Heap, count, is_vpl, m):
        """(squares, heap): the sum made exact over the heap's VPL clusters where ``m`` and
        rounding may dominate it."""
        s2, added, n_inf = squares
        m = m & (s2 < _VplSquares.RESUM * added)

        def cond(key, val, pay, i, total):
            return m & (i < count)

        def body(key, val, pay, i, total):
            go = m & (i < count)
            k = key.read(i, go)
            go &= (k > 0) & dr.isfinite(k) & is_vpl(val.read(i, go), go)
            total[go] = total + dr.square(mi.Float64(k))
            return key, val, pay, i + 1, total

        key, val, pay, _, total = dr.while_loop(
            (*heap.locals(), dr.zeros(mi.UInt32, dr.width(m)), dr.zeros(mi.Float64, dr.width(m))),
            cond, body, label="lightcuts_resum")
        squares = dr.select(m, total, s2), dr.select(m, total, added), n_inf
        return squares, heap.with_locals(key, val, pay)

    @staticmethod
    def exceeds(squares, limit):
        """Whether sqrt(Σ E_C²) > ``limit`` (any infinite bound exceeds every limit)."""
        s2, _, n_inf = squares
        return (n_inf > 0) | (s2 > dr.square(mi.Float64(limit)))


def _clamp_leaves(f, key, val, mgv, count, L, clamp, active, n):
    # The excess is summed apart and subtracted once: every leaf is clamped against the same,
    # unclamped total.
    def cond(key, val, mgv, i, excess):
        return active & (i < count)

    def body(key, val, mgv, i, excess):
        m = active & (i < count)
        is_leaf = m & (key.read(i, m) == CLAMP_KEY)
        node = val.read(i, is_leaf)
        est = dr.gather(mi.Color3f, f.intensity, node, is_leaf) * mgv.read(i, is_leaf)
        excess[is_leaf] = excess + clamp_excess(est, L, clamp)
        return key, val, mgv, i + 1, excess

    key, val, mgv, _, excess = dr.while_loop(
        (key, val, mgv, dr.zeros(mi.UInt32, n), dr.zeros(mi.Color3f, n)), cond, body,
        label="lightcuts_clamp")
    return L - excess

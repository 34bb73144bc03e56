"""Multidimensional lightcuts (Walter, Arbree, Bala and Greenberg, SIGGRAPH 2006: gather points,
the gather tree, the product graph and its refinement): the G gather points of a camera sample
(its sub-samples over the pixel and the lens) share one cut through the product of a small
*gather tree* over them and the light trees. A cut node is a pair (gather cluster, light
cluster); its estimate is the gather cluster's weight × the light cluster's intensity × M·G·V of
the pair's representatives, its error bound the weight × the material bound over the gather
cluster (the largest BSDF term of its points, cones of their normals, mirror and view
directions) × G^bound between the two boxes × the intensity, V ≤ 1. Refinement pops the worst
pair and splits its gather or its light side (the paper's rule: the side that is larger against
their distance), in the per-lane heaps of :mod:`lightcuts.cut.refine` (pairs packed into heap
words) and persistent lanes (each takes the next group when its cut is final), with the same
stopping rules over pairs,
whose keys carry the gather cluster's share of the group where the light kind's errors can be
most of their bounds (:meth:`ProductGraph.key`), and VPL clamping per gather point
(:class:`_PairClamp`). A gather cluster whose points differ in BSDF
(or, with a transmission lobe, hold more than one point) has no bound here: it is split first,
so those points get cuts of their own (never a wrong image). The gather tree is a balanced
binary tree over the points sorted by BSDF and Morton code, built on the device once per
shading wave (the sort per group on the host); the lanes take the groups in 4 × 4 pixel tiles
(:func:`lightcuts.cut.tiles.tile_order`), whose shadow rays are more coherent than a row's.
"""
from __future__ import annotations

import copy
import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import uints
from lightcuts.cut.refine import CLAMP_KEY, CutResult, CutStore, StoppingRule, VplClamp, _State
from lightcuts.lights.evaluate import Attenuation, clamp_excess, sample_any
from lightcuts.lights.light_set import Kind
from lightcuts.lights.visibility import MAX_CROSSINGS, ShadowRays
from lightcuts.materials.bounds import TRANSMIT_BIT, MaterialBound, _LaneSlot
from lightcuts.tree.cluster import ClusterGeometry
from lightcuts.tree.forest import LightForest, NodeRecord
from lightcuts.tree.geometric_bound import widen

#: most gather points per camera sample (leaves of a gather tree: node ids in 7 bits)
MAX_GATHER = 64

#: most pairs in one cut: the per-lane heap's local memory (as refine's largest max_cut)
MAX_PAIRS = 16384

#: weight of the gather side's size in the choice of the side to split. Re-tuned once every
#: pair counted in the rms sum (cornell_box, many_lights, 32², 16 / 64 points, both
#: representatives): 1.5–8 take the same rays within 3%, the error falls towards the light-side
#: rule (mean relative error at 64 points 0.0141 at 1.5, 0.0162 at 3, 0.0209 at 8; 8 lost
#: many_lights at 64, 94.4% of the lit pixels within 2t); the lower error is what
#: :data:`PAIR_RMS_FACTOR` spends
GATHER_SIDE = 1.5
#: the same for pairs of the kinds whose keys carry the gather share (:meth:`ProductGraph.key`),
#: where a gather split lowers the key by less: light side first. At 16 / 64 gather points
#: (many_lamps, glossy_plates, cornell_box_gi, 32², keys' exponent 0.5) 0.01 took 3–9% fewer
#: rays than 0.03 and 0.1 4–39% more, all ≥ 99.2% within 2t; 0.003 lost glossy_plates at 16
#: (98.6%)
GATHER_SIDE_SHARED = 0.01

#: exponent of the gather share in the keys of those kinds (:meth:`ProductGraph.key`): 0.5
#: keeps the root-sum-square of n equal pairs of one light cluster at the one pair's bound, as
#: if their errors were equal; they are not quite (each pair draws its own representative
#: point), and 0.35 took 10–30% fewer rays at 64 points (32², both representatives: many_lamps
#: 2,547 → 1,794 rays, glossy_plates 2,048 → 1,673, cornell_box_gi 1,590 → 1,405) with ≥ 99.2%
#: of the lit pixels within 2t; 0.3 lost glossy_plates at 16 points (98.7%, brightest)
SHARE_EXPONENT = 0.35
#: the ``rms`` rule's k over pairs in scenes whose keys carry no gather share (the refine
#: module's 3 elsewhere): every pair there is counted, more of them than a point's clusters, and
#: the light-side-first split above leaves less error per pair. 3.5 took 15–23% fewer rays than 3
#: (cornell_box 470 → 394 at 16 points, 614 → 515 at 64; many_lights 377 → 290, 433 → 334;
#: 32²), ≥ 99.2% of the lit pixels within 2t at both representatives; 3.75 (another 8–10%
#: fewer) 99.1%, 4 lost cornell_box at 64 points (98.2%, brightest)
PAIR_RMS_FACTOR = 3.5

#: lanes launched per group of a batch, by backend; each lane takes the next group from a
#: global counter whenever its cut is final (:func:`refine_pairs`). 1: one lane per group, in
#: the order of :attr:`ProductGraph.order`, and a lock-step packet waits for its longest cut
#: (packet efficiency, 64², 16 and 64 points: 0.47–0.70 against 0.92–1.00 on cornell_box,
#: many_lights, many_lamps, glossy_plates). On the CPU a thread runs
#: one packet of lanes at a time and its first packet takes groups until none is left, so the
#: share matters little there; on a GPU every lane runs at once
LANE_SHARE = {"llvm": 1 / 8, "cuda": 1 / 4}
#: fewest lanes where the counter hands out groups (a packet for each thread of a machine)
MIN_LANES = 1024

#: floats per gather-node record and the offsets of its fields
G_RECORD = 32
G_BMIN, G_BMAX, G_W, G_N, G_NCOS, G_R, G_RCOS, G_B, G_BCOS, G_KD, G_COSI, G_REP, G_FLAGS, \
    G_SHARE = 0, 3, 6, 9, 12, 13, 16, 17, 20, 21, 24, 25, 26, 27
#: flag bits: the cluster has no bound (its points differ in BSDF); it has no points
MIXED, EMPTY = 1, 2


def _spread_bits(x):
    """10-bit integers with two zero bits between their bits (a Morton code's axis)."""
    x = x & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


def _merge_cones(a1, c1, e1, a2, c2, e2):
    """A cone (axis, cos of half-angle) around two cones (``e``: the side is empty), widened
    by a rounding slack so that it never falls short. Angles between axes by atan2 (an acos
    of a float32 dot product near 1 is off by up to 3e-4 rad); the stored cosine is lowered
    by a few float32 units near 1 (0.00069 rad at a point's own cone)."""
    s = dr.select(e1, 0.0, a1) + dr.select(e2, 0.0, a2)
    norm = dr.norm(s)
    some = norm > 1e-6
    axis = dr.select(some, s / dr.maximum(norm, 1e-30), mi.Vector3f(0, 0, 1))
    half = mi.Float(0.0)
    for a, c, e in ((a1, c1, e1), (a2, c2, e2)):
        off = dr.atan2(dr.norm(dr.cross(axis, a)), dr.dot(axis, a)) + \
            dr.acos(dr.clip(c, -1, 1))
        half = dr.select(e, half, dr.maximum(half, off))
    cos = dr.cos(dr.minimum(half * (1 + 1e-5) + 1e-6, dr.pi))
    cos = dr.select(some, dr.maximum(cos - 2.5e-7, -1.0), -1.0)
    # One side only: that side's cone as it is.
    return (dr.select(e1, a2, dr.select(e2, a1, axis)),
            dr.select(e1, c2, dr.select(e2, c1, cos)))


@dataclasses.dataclass
class _Nodes:
    """One level of a batch's gather trees, node ``g·m + j`` the j-th of group g's m."""

    bmin: mi.Point3f
    bmax: mi.Point3f
    w: mi.Color3f
    n: mi.Vector3f
    ncos: mi.Float
    r: mi.Vector3f
    rcos: mi.Float
    b: mi.Vector3f
    bcos: mi.Float
    kd: mi.Color3f
    cosi: mi.Float
    rep: mi.UInt32
    key: mi.UInt64
    tr: mi.Bool
    empty: mi.Bool
    mixed: mi.Bool

    def children(self):
        """The nodes' two halves: even and odd nodes (a parent's children)."""
        n = dr.width(self.empty) // 2
        i = dr.arange(mi.UInt32, n)
        return tuple(_Nodes(**{f.name: dr.gather(type(v), v, 2 * i + side)
                               for f in dataclasses.fields(self)
                               for v in (getattr(self, f.name),)}) for side in (0, 1))


#: a record's fields: (name in :class:`_Nodes`, offset, floats)
_FIELDS = (("bmin", G_BMIN, 3), ("bmax", G_BMAX, 3), ("w", G_W, 3), ("n", G_N, 3),
           ("ncos", G_NCOS, 1), ("r", G_R, 3), ("rcos", G_RCOS, 1), ("b", G_B, 3),
           ("bcos", G_BCOS, 1), ("kd", G_KD, 3), ("cosi", G_COSI, 1))


class GatherTree:
    """The gather trees of a batch: lanes ``[g·G, (g+1)·G)`` are the gather points of group
    ``g``; each group's tree has P = 2^⌈log2 G⌉ leaves (heap order: node k's children 2k and
    2k + 1, leaves P … 2P − 1, empty ones of weight 0) and one record of :data:`G_RECORD`
    floats per node (index ``g·2P + k``). ``mat`` is the lanes' :class:`MaterialBound`,
    ``weight`` each point's share of the sample (RGB). Built on the device, level by level;
    only the leaves' order (a sort per group by BSDF and Morton code) is found on the host
    (the host build of the whole tree was 35% of a 64-point render)."""

    def __init__(self, si, mat: MaterialBound, weight, active, G: int):
        n = dr.width(active)
        self.G, self.n_groups = G, n // G
        self.P = 1 << max(G - 1, 0).bit_length()
        self.TP, self.levels = 2 * self.P, max(G - 1, 0).bit_length()
        self.si, self.mat = si, mat
        w = dr.select(active, weight, 0.0)
        act = active & (dr.maximum(dr.maximum(w.x, w.y), w.z) > 0)
        key = mi.UInt64(dr.reinterpret_array(mi.UInt32, si.bsdf()))
        transmit = dr.zeros(mi.Bool, n)
        # Points of one BSDF may still differ in a lobe (one-sided seen from behind: no lobe)
        # or in the side's IOR: the key holds what the bound takes from the representative.
        for sl in mat.slots:
            key = key * 1000003 + mi.UInt64(sl.code) * 0x9E3779B1 + \
                mi.UInt64(dr.reinterpret_array(mi.UInt32, sl.eta))
            transmit |= (sl.code != 255) & ((sl.code & TRANSMIT_BIT) != 0)
        # Evaluated once: each gather below would evaluate its unevaluated source alone.
        dr.eval(si, mat.n, mat.kd, mat.r, mat.back, mat.cos_i, w, act, key, transmit,
                *[(sl.code, sl.eta) for sl in mat.slots])
        perm = self._order(si.p, act, key)
        # The cones the bound reads (ConeBound): mirror and view directions only for lobes
        # that use them; the others' inner axes are a point's.
        cones = ("n",) + ("r",) * (mat.r is not None) + ("b",) * (mat.back is not None)
        self._build(self._leaves(perm, si.p, w, act, mat, key, transmit), cones)
        self.perm = perm.reshape(self.n_groups, G).astype(np.int64)

    def _order(self, p, act, key) -> np.ndarray:
        """The lanes of each group's leaves 0 … G−1: its active points first, by key, then by
        Morton code within the group's box (a sort per group, on the host)."""
        G, ng = self.G, self.n_groups
        lo = [dr.block_reduce(dr.ReduceOp.Min, dr.select(act, c, dr.inf), G) for c in p]
        hi = [dr.block_reduce(dr.ReduceOp.Max, dr.select(act, c, -dr.inf), G) for c in p]
        group = dr.arange(mi.UInt32, ng * G) // G
        morton = mi.UInt32(0)
        for axis, (c, l, h) in enumerate(zip(p, lo, hi)):
            l, h = dr.gather(mi.Float, l, group), dr.gather(mi.Float, h, group)
            ext = dr.select(dr.isfinite(h - l), h - l, 0.0)
            q = dr.select(act, (c - dr.select(dr.isfinite(l), l, 0.0)) /
                          dr.maximum(ext, 1e-30) * 1023, 0.0)
            morton |= _spread_bits(mi.UInt32(dr.clip(q, 0, 1023))) << axis
        dr.eval(act, key, morton)
        a = np.array(act, bool).reshape(ng, G)
        order = np.lexsort((np.array(morton).reshape(ng, G), np.array(key).reshape(ng, G), ~a),
                           axis=-1)
        return (order + np.arange(ng)[:, None] * G).astype(np.uint32).ravel()

    def _leaves(self, perm, p, w, act, mat, key, transmit) -> _Nodes:
        G, P = self.G, self.P
        leaf = dr.arange(mi.UInt32, self.n_groups * P)
        j = leaf & (P - 1)
        real = j < G  # leaves G … P−1 of a group are empty, of weight 0
        lane = dr.gather(mi.UInt32, uints(perm), (leaf >> (P.bit_length() - 1)) * G + j,
                         real)
        take = lambda t, v: dr.gather(t, t(v), lane, real)
        pl, one = take(mi.Point3f, p), dr.full(mi.Float, 1.0, dr.width(leaf))
        return _Nodes(bmin=pl, bmax=pl, w=take(mi.Color3f, w), n=take(mi.Vector3f, mat.n.n),
                      ncos=one, r=take(mi.Vector3f, mat.r.n) if mat.r is not None else
                      mi.Vector3f(0.0), rcos=one, b=take(mi.Vector3f, -mat.wi), bcos=one,
                      kd=take(mi.Color3f, mat.kd),
                      cosi=dr.select(real, take(mi.Float, mat.cos_i), 1.0), rep=lane,
                      key=take(mi.UInt64, key), tr=take(mi.Bool, transmit),
                      empty=~take(mi.Bool, act), mixed=dr.zeros(mi.Bool, dr.width(leaf)))

    def _build(self, node: _Nodes, cones):
        ng, TP = self.n_groups, self.TP
        self.record = dr.zeros(mi.Float, ng * TP * G_RECORD)
        self.weight_y = dr.zeros(mi.Float, ng * TP)
        self.leaf_lane = dr.select(node.empty, 0, node.rep)
        m = self.P
        while True:
            self._write(node, m)
            dr.eval(node, self.record, self.weight_y, self.leaf_lane)
            if m == 1:
                break
            a, b = node.children()
            ea, eb = a.empty, b.empty
            both = ~ea & ~eb
            pick = lambda f, x, y: dr.select(both, f(x, y), dr.select(ea, y, x))
            up = dict(empty=ea & eb, bmin=pick(dr.minimum, a.bmin, b.bmin),
                      bmax=pick(dr.maximum, a.bmax, b.bmax), w=a.w + b.w,
                      kd=dr.maximum(a.kd, b.kd), cosi=pick(dr.minimum, a.cosi, b.cosi),
                      key=dr.select(ea, b.key, a.key), tr=a.tr | b.tr,
                      mixed=a.mixed | b.mixed | (both & ((a.key != b.key) | a.tr | b.tr)),
                      rep=dr.select(ea, b.rep, a.rep))
            for c in ("n", "r", "b"):
                if c in cones:
                    up[c], up[c + "cos"] = _merge_cones(getattr(a, c), getattr(a, c + "cos"),
                                                        ea, getattr(b, c),
                                                        getattr(b, c + "cos"), eb)
                else:
                    up[c], up[c + "cos"] = dr.select(ea, getattr(b, c), getattr(a, c)), \
                        getattr(a, c + "cos")
            node, m = _Nodes(**up), m // 2
        # Node 0 of a group is unused: empty.
        dr.scatter(self.record, dr.reinterpret_array(mi.Float, mi.UInt32(EMPTY)),
                   dr.arange(mi.UInt32, ng) * (TP * G_RECORD) + G_FLAGS)
        # Each inner node's left child's share of its weight: one read per level of a draw.
        k = dr.arange(mi.UInt32, ng * TP)
        inner = (k & (TP - 1)) < self.P
        y = dr.gather(mi.Float, self.weight_y, k, inner)
        left = dr.gather(mi.Float, self.weight_y, k + (k & (TP - 1)), inner)
        self.left_share = dr.select(inner & (y > 0), left / dr.maximum(y, 1e-30), 0.0)
        # The gather share of the keys (ProductGraph.key), once per node rather than per pair.
        y = dr.gather(mi.Float, self.weight_y, k)
        root = dr.gather(mi.Float, self.weight_y, k - (k & (TP - 1)) + 1)
        share = dr.select(y > 0, dr.power(root / dr.maximum(y, 1e-30), SHARE_EXPONENT), 1.0)
        dr.scatter(self.record, share, k * G_RECORD + G_SHARE)
        dr.eval(self.record, self.left_share)

    def _write(self, node: _Nodes, m: int):
        """Scatters a level's records (heap order: the level of m nodes at k ∈ [m, 2m)) as
        one packet per node (a scatter per field would be a kernel per field)."""
        i = dr.arange(mi.UInt32, dr.width(node.empty))
        at = (i // m) * self.TP + m + (i & (m - 1))
        zero = dr.zeros(mi.Float, dr.width(i))
        fields = [zero] * G_RECORD
        for name, off, k in _FIELDS:
            v = getattr(node, name)
            for c in range(k):
                fields[off + c] = mi.Float(v[c] if k > 1 else v)
        fields[G_REP] = dr.reinterpret_array(mi.Float, dr.select(node.empty, 0, node.rep))
        flags = dr.select(node.mixed, mi.UInt32(MIXED), 0) | \
            dr.select(node.empty, mi.UInt32(EMPTY), 0)
        fields[G_FLAGS] = dr.reinterpret_array(mi.Float, flags)
        dr.scatter(self.record, mi.ArrayXf(fields), at)
        dr.scatter(self.weight_y, mi.luminance(node.w), at)


class GatherRecord:
    """A gather node's record read per lane with one packet gather where ``m``."""

    def __init__(self, tree: GatherTree, index, m):
        v = dr.gather(mi.ArrayXf, tree.record, index, m, shape=(G_RECORD, dr.width(index)))
        p3 = lambda i, t=mi.Vector3f: t(v[i], v[i + 1], v[i + 2])
        self.bmin, self.bmax = p3(G_BMIN, mi.Point3f), p3(G_BMAX, mi.Point3f)
        self.w = p3(G_W, mi.Color3f)
        self.n, self.ncos = p3(G_N), v[G_NCOS]
        self.r, self.rcos = p3(G_R), v[G_RCOS]
        self.b, self.bcos = p3(G_B), v[G_BCOS]
        self.kd, self.cos_i = p3(G_KD, mi.Color3f), v[G_COSI]
        self.rep = dr.reinterpret_array(mi.UInt32, v[G_REP])
        self.share = v[G_SHARE]
        flags = dr.reinterpret_array(mi.UInt32, v[G_FLAGS])
        self.mixed = (flags & MIXED) != 0
        self.empty = (flags & EMPTY) != 0


class ConeBound(MaterialBound):
    """M^bound over a gather cluster: the lanes' BSDF lobes (its representative's: every
    point of a cluster with a bound has the same BSDF, lobes and IOR), the largest K_d, the
    smallest cos θi, and each cosine bound widened by the cone of the points' normals, mirror
    or view directions (:func:`widen`): every point's own bound is at most this one."""

    def __init__(self, rec: GatherRecord, mat: MaterialBound, m):
        rep = rec.rep
        slots = [_LaneSlot(s.kinds, dr.gather(mi.UInt32, s.code, rep, m),
                           dr.gather(mi.Color3f, s.ks, rep, m),
                           tuple(dr.gather(mi.Float, a, rep, m) for a in s.au),
                           tuple(dr.gather(mi.Float, a, rep, m) for a in s.av),
                           dr.gather(mi.Float, s.eta, rep, m)) for s in mat.slots]
        super().__init__(n=mi.Frame3f(rec.n), kd=rec.kd, wi=-rec.b,
                         r=mi.Frame3f(rec.r) if mat.r is not None else None,
                         cos_i=rec.cos_i, slots=slots,
                         back=mi.Frame3f(rec.b) if mat.back is not None else None)
        self.cones = ((self.n, rec.ncos), (self.r, rec.rcos), (self.back, rec.bcos))

    def cos_bound(self, frame, dmin, dmax):
        cos = super().cos_bound(frame, dmin, dmax)
        for f, c in self.cones:
            if f is frame:
                return widen(cos, c)
        return cos


class _Shifted:
    """A light node's record as :class:`ClusterGeometry` reads it, its box replaced by the
    Minkowski difference with a gather box (positions; directional clusters keep theirs):
    seen from the origin, it holds every vector from a gather point to a light, its distance
    is the boxes' distance."""

    def __init__(self, f: LightForest, lnode, rec, gmin, gmax):
        self.bmin, self.bmax = rec.bmin - gmax, rec.bmax - gmin
        if Kind.DIRECTIONAL in f.kinds:
            d = f.in_kinds(lnode, [Kind.DIRECTIONAL])
            self.bmin = dr.select(d, rec.bmin, self.bmin)
            self.bmax = dr.select(d, rec.bmax, self.bmax)
        self.axis, self.cone_cos, self.intensity = rec.axis, rec.cone_cos, rec.intensity


class ProductGraph:
    """Evaluation and bounds of pairs (gather node, light node) for a batch of groups."""

    def __init__(self, scene, forest: LightForest, tree: GatherTree,
                 atten: Attenuation = Attenuation(), shadow: ShadowRays | None = None,
                 order=None):
        self.scene, self.forest, self.tree, self.atten = scene, forest, tree, atten
        self.shadow = shadow or ShadowRays(scene, MAX_CROSSINGS)
        #: the group each lane refines (:func:`refine_pairs` takes and returns its arrays in
        #: group order): a lock-step packet of lanes waits for its longest cut, and groups
        #: of neighbouring pixels have cuts of similar length (:func:`lightcuts.cut.tiles.tile_order`)
        self.order = dr.arange(mi.UInt32, tree.n_groups) if order is None else order
        self.ctx = mi.BSDFContext()
        self.shift = (tree.TP - 1).bit_length()
        self.group = self.order * tree.TP
        self.root_y = dr.gather(mi.Float, tree.weight_y, self.group + 1)
        #: the light kinds whose pairs' keys carry the gather share: those whose clusters can
        #: err by most of their bound (the ``rms`` rule's own choice of what it sums: VPLs
        #: too). Without VPLs among them (cornell_box, 16², 16 points): 500 VPLs unclamped
        #: 94.5% of the lit pixels within 2t (99.2% with them); 1,000 VPLs, clamp 0.01, 89.1%,
        #: the error +1.4% on average (a VPL cluster left in the cut is not clamped: the
        #: pairs of one cluster err the same way, by the excess of members ``linear`` clamps;
        #: 100% with them, at 1.25× the rays)
        self.shared_kinds = StoppingRule.kinds(forest, tree.mat,
                                               [k for k in forest.kinds if k.is_vpl])

    def lanes(self, groups) -> "ProductGraph":
        """The graph as lanes see it that refine the groups ``groups`` (persistent lanes
        change groups as they go: :func:`refine_pairs`)."""
        view = copy.copy(self)
        view.order, view.group = groups, groups * self.tree.TP
        view.root_y = dr.gather(mi.Float, self.tree.weight_y, view.group + 1)
        return view

    def shared(self, lnode):
        """Whether each lane's light node is of :attr:`shared_kinds` (a Python bool where the
        answer is the same for every node)."""
        kinds = self.shared_kinds
        if len(kinds) in (0, len(self.forest.kinds)):
            return bool(kinds)
        return self.forest.in_kinds(lnode, kinds)

    def key(self, grec: GatherRecord, lnode, bound):
        """A pair's heap key, which both stopping rules read: its bound, × (W / w)^e for
        the light kinds of :attr:`shared_kinds` (W the group's weight, w the gather
        cluster's, e :data:`SHARE_EXPONENT`). The pairs of one light cluster with the gather
        clusters that partition a group share its representative light, so where a
        cluster's error can be most of its bound their errors lean the same way and add up:
        split into n equal gather clusters, their bounds fall to 1/n each, and so would the
        root-sum-square of their bounds and the largest, although nothing about the light was
        refined. With e = 0.5 the n pairs' root-sum-square stays the one pair's bound; 0.35
        lets it fall by n^-0.15 (measured without the factor: 80.7% of many_lamps' lit
        pixels within 2t at 16 points, 66.8% at 64, glossy_plates 81.8% / 68.1%, the error
        leaning positive)."""
        shared = self.shared(lnode)
        if shared is False:
            return bound
        return dr.select(shared, bound * grec.share, bound)

    def pair(self, lnode, k):
        return (lnode << self.shift) | k

    def split_id(self, pid):
        return pid >> self.shift, pid & (self.tree.TP - 1)

    def gather(self, k, m) -> GatherRecord:
        return GatherRecord(self.tree, self.group + k, m)

    def evaluate(self, leaf, light_rep, m):
        """M·G (unit intensity, unit weight) of the pair (gather leaf ``leaf``, light
        ``light_rep``), and its shadow ray."""
        lane = dr.gather(mi.UInt32, self.tree.leaf_lane, self.group // 2 + leaf, m)
        si = dr.gather(mi.SurfaceInteraction3f, self.tree.si, lane, m)
        s = sample_any(self.forest.lights, light_rep, si, m, self.atten)
        fval = si.bsdf().eval(self.ctx, si, si.to_local(s.wo), m)
        return dr.select(m, fval * s.g, 0.0), s.ray

    def draw(self, k, seed, m):
        """A leaf below each lane's gather node ``k``, drawn with probability its weight over
        the node's (a hash of the group and ``seed``): each pair gets a representative point
        of its own, so that the errors of the pairs of one gather cluster do not all lean the
        same way (one shared point would make them add up across its light clusters)."""
        P, share = self.tree.P, self.tree.left_share
        # One uniform number for the whole descent, rescaled at each level to the branch
        # taken (24 bits of it spent by at most 6 levels of a balanced tree); hashed from
        # the group, not the lane, so that the image does not depend on the lanes' order.
        u = mi.sample_tea_float32(self.order, seed, 4)
        node = k
        for _ in range(self.tree.levels):
            inner = m & (node < P)
            a = dr.gather(mi.Float, share, self.group + node, inner)
            left = u < a
            u = dr.select(left, u / dr.maximum(a, 1e-30), (u - a) / dr.maximum(1 - a, 1e-30))
            u = dr.minimum(u, 0.99999994)
            node = dr.select(inner, dr.select(left, 2 * node, 2 * node + 1), node)
        return node - P

    def child_towards(self, k, leaf):
        """The child of each lane's inner gather node ``k`` above leaf ``leaf``."""
        depth = mi.Int32(31 - dr.lzcnt(k))
        return (self.tree.P + leaf) >> mi.UInt32(dr.maximum(self.tree.levels - 1 - depth, 0))

    def bound(self, grec: GatherRecord, lnode, lrec, leaf_g, leaf_l, m):
        """Scalar (luminance) error bound of the pair: 0 for two leaves, inf where the gather
        cluster has no bound (split it first)."""
        f = self.forest
        inner = m & ~(leaf_g & leaf_l) & ~grec.empty
        shifted = _Shifted(f, lnode, lrec, grec.bmin, grec.bmax)
        c = ClusterGeometry(f, mi.Point3f(0.0), lnode, inner, self.atten, lrec.intensity,
                            shifted)
        mat = ConeBound(grec, self.tree.mat, inner)
        y = mi.luminance(grec.w * mat.bound(c.dmin, c.dmax) * c.intensity)
        exact = leaf_g & dr.all(lrec.bmin == lrec.bmax)
        if c.cone is not None:
            exact &= lrec.cone_cos >= 1.0
        if f.has_spot:
            exact &= c.kind != int(Kind.SPOT) if c.kind is not None else False
        no_bound = grec.mixed & ~leaf_g
        value = dr.select(no_bound, dr.inf, y * c.g)
        return dr.select(inner & ~exact & (c.g > 0) & (no_bound | (y > 0)), value, 0.0)

    def split_gather(self, grec: GatherRecord, lrec, lnode, leaf_g, leaf_l):
        """Whether to split the gather side (the paper's rule: the side whose box is larger
        against the distance between them; angular spread counts for the gather
        side, whose normals turn the material term; a gather cluster without a bound first)."""
        f = self.forest
        gd = dr.norm(grec.bmax - grec.bmin)
        ld = dr.norm(lrec.bmax - lrec.bmin)
        dist = dr.norm(0.5 * (lrec.bmin + lrec.bmax - grec.bmin - grec.bmax))
        g_size = gd / dr.maximum(dist, 1e-6) + dr.acos(dr.clip(grec.ncos, -1, 1))
        l_size = ld / dr.maximum(dist, 1e-6)
        if Kind.DIRECTIONAL in f.kinds:
            d = f.in_kinds(lnode, [Kind.DIRECTIONAL])
            g_size = dr.select(d, dr.acos(dr.clip(grec.ncos, -1, 1)), g_size)
            l_size = dr.select(d, ld, l_size)
        shared = self.shared(lnode)
        side = GATHER_SIDE_SHARED if shared is True else GATHER_SIDE if shared is False else \
            dr.select(shared, GATHER_SIDE_SHARED, GATHER_SIDE)
        return ~leaf_g & (leaf_l | grec.mixed | (side * g_size > l_size))


class _PairRule(StoppingRule):
    """:class:`StoppingRule` over pair ids, the ``rms`` rule summing every pair. A pair of a
    gather cluster often errs by most of its bound (its points see the light cluster from
    across its box), as glossy lobes do; and the pairs of one light cluster with single
    points share its representative light, so their errors lean the same way: under the
    largest-bound rule alone each of them may have ``threshold × L``, G of them G times that
    (measured, cornell_box 32²: points' pairs counted by their light kind, as a single
    point's clusters are, 98.5% of the lit pixels within 2t at 2 and 4 points; counted, 99.6–
    100% at 2–64, at 2.1× / 1.34× / 1.08× the rays at 4 / 16 / 64). Its k is
    :data:`PAIR_RMS_FACTOR` where no key carries the gather share."""

    def __init__(self, f: LightForest, mat: MaterialBound, criterion, *args):
        super().__init__(f, mat, criterion, *args)
        self.rms = criterion == "rms"
        # Where no key carries the gather share (:meth:`ProductGraph.key`).
        if not StoppingRule.kinds(f, mat, [k for k in f.kinds if k.is_vpl]):
            self.rms_factor = PAIR_RMS_FACTOR

    def should_refine(self, s: _State, active):
        # A cut that found no light in ``dark_cut`` pairs stops there, as a single point's
        # cut stops at max_cut (else a fully shadowed sample would cost G of those).
        lit = (mi.luminance(s.L) + self.base_y > 0) | (s.cut < self.dark_cut)
        return super().should_refine(s, active) & lit

    def counts(self, pid, m):
        return m


@dataclasses.dataclass
class _PairState(_State):
    """:class:`_State` and, per slot, the leaf of the pair's representative gather point; with
    VPL clamping (:class:`_PairClamp`) the spike's share of the group's weight and, per gather
    node, the unit-weight radiance its points' totals have beyond those of the node above, or
    ()."""

    leaf_of: dr.Local = None
    spike_share: mi.Float = None
    acc: dr.Local = ()
    #: the group the lane refines, whether it holds one, whether the counter may still give
    #: it one (:func:`refine_pairs`); the group's threshold and emission luminance, or ()
    #: where they are the same for every group
    group: mi.UInt32 = None
    holds: mi.Bool = None
    alive: mi.Bool = None
    threshold: mi.Float = ()
    base_y: mi.Float = ()


class _PairClamp(VplClamp):
    """VPL clamping (thesis 4.2.1) per gather point, as ``linear`` clamps each of them: once
    the cut is final, each leaf VPL's contribution at each gather point is capped at ``clamp``
    × that point's own total, its radiance from every pair of the cut that holds it (the
    pairs partition the product of points and lights, so these are the point's own cut).
    Each step adds the change it makes to the gather node whose points it changes
    (:meth:`add`), so a point's total is the sum over the nodes above its leaf. A pair (leaf
    point, leaf VPL) is exact and stays in the heap with :data:`CLAMP_KEY`; a pair (gather
    cluster, leaf VPL) keeps its bound as key and may still split on the gather side (a VPL's
    1/d² spike near a surface is where the points differ), and where it stays in the cut
    every point of the cluster is clamped with the representative's M·G·V. The stopping rule
    subtracts the largest leaf-VPL pair's excess over ``clamp`` × its gather cluster's weight
    share of the group's total (the per-point totals are known only at the end; where the
    spike's own point is brighter than the group's average, as where the spike dominates it,
    this excess is the larger one, so the rule refines more rather than less)."""

    def __init__(self, graph: "ProductGraph", clamp: float):
        super().__init__(graph.forest, clamp)
        self.graph = graph

    def pair_entry(self, s: _PairState, lnode, leaf_g, leaf_l, key, grec, mgv, intensity, m):
        """(heap key, whether the pair enters the heap) where ``m``; records the spike."""
        keep = m & (key > 0)
        if not self.on:
            return key, keep
        candidate = m & leaf_l & self.f.in_kinds(lnode, self.vpl_kinds) & dr.any(mgv > 0)
        w = mi.luminance(grec.w)
        y = w * mi.luminance(intensity * mgv)
        bigger = candidate & (y > s.spike)
        s.spike = dr.select(bigger, y, s.spike)
        s.spike_share = dr.select(bigger, w / dr.maximum(self.graph.root_y, 1e-30),
                                  s.spike_share)
        exact = candidate & leaf_g
        return dr.select(exact, CLAMP_KEY, key), keep | exact

    def total(self, s: _PairState, total):
        if not self.on:
            return total
        return total - dr.maximum(s.spike - self.clamp * s.spike_share * total, 0.0)

    def add(self, s: _PairState, k, radiance, m):
        """Adds the unit-weight ``radiance`` to the totals of gather node ``k``'s points."""
        if self.on:
            s.acc.write(s.acc.read(k, m) + radiance, k, m)

    def finish(self, store: CutStore, s: _PairState, active, n):
        """The group's estimate less every gather point's clamped excess (each point's leaf
        VPLs against its own, unclamped total)."""
        graph, f, clamp = self.graph, self.f, self.clamp
        tree = graph.tree
        TP, levels = tree.TP, tree.levels

        # A point's total: the sum over the nodes above its leaf (heap order: a parent's
        # index is below its children's, so one pass down the tree sums them all).
        def down(acc, k):
            m = active & (k < TP)
            acc.write(acc.read(k, m) + acc.read(k >> 1, m), k, m)
            return acc, k + 1

        acc, _ = dr.while_loop((s.acc, dr.zeros(mi.UInt32, n) + 2),
                               lambda acc, k: active & (k < TP), down,
                               label="multidim_totals")

        # The dimmest total below each node (leaves up): a pair whose VPL is below the cap of
        # that point clamps none of its points.
        def up(acc, low_y, k):
            m = active & (k > 0)
            leaf = m & (k >= tree.P)
            y = dr.select(leaf, mi.luminance(acc.read(k, leaf)),
                          dr.minimum(low_y.read(2 * k, m & ~leaf),
                                     low_y.read(2 * k + 1, m & ~leaf)))
            low_y.write(y, k, m)
            return acc, low_y, k - 1

        acc, low_y, _ = dr.while_loop(
            (acc, dr.alloc_local(mi.Float, TP), dr.zeros(mi.UInt32, n) + (TP - 1)),
            lambda acc, low_y, k: active & (k > 0), up, label="multidim_dimmest")

        def point(acc, j, c, m):
            """Gather leaf j's weighted excess of the unit-weight contribution ``c``."""
            w = mi.Color3f([dr.gather(mi.Float, tree.record,
                                      (graph.group + j) * G_RECORD + G_W + i, m)
                            for i in range(3)])
            return dr.select(m, w * clamp_excess(c, acc.read(j, m), clamp), 0.0)

        def visit(key, low, node_of, mgv_of, carry, m):
            excess, acc, low_y = carry
            lnode, k = graph.split_id(store.words.node(low, node_of, m))
            vpl = m & f.is_leaf(lnode) & f.in_kinds(lnode, self.vpl_kinds)
            c = NodeRecord(f, lnode, vpl).intensity * mgv_of.read(store.words.slot(low), vpl)
            # Pairs of one point (keys CLAMP_KEY) need no loop, nor do those of a cluster whose
            # dimmest point clamps nothing (a loop over every cluster's points cost a sixth
            # of a 16-point render).
            excess += point(acc, k, c, vpl & (k >= tree.P))
            cluster = vpl & (k < tree.P)
            cluster &= mi.luminance(c) > clamp * low_y.read(k, cluster)
            # The leaves below k (k is 0 on masked lanes: no shift past the word there).
            below = levels - dr.minimum(31 - dr.lzcnt(dr.maximum(k, 1)), levels)
            first = k << below

            def body(acc, j, excess):
                excess += point(acc, j, c, cluster & (j < first + (1 << below)))
                return acc, j + 1, excess

            acc, _, excess = dr.while_loop(
                (acc, first, excess), lambda acc, j, excess: cluster & (j < first + (1 << below)),
                body, label="multidim_clamp_points")
            return excess, acc, low_y

        excess, s.acc, _ = store.entries(s, "multidim_clamp", visit,
                                         (dr.zeros(mi.Color3f, n), acc, low_y), active)
        return s.L - excess


def refine_pairs(graph: ProductGraph, active, threshold, max_cut: int, base=None,
                 criterion: str = "rms", seed: int = 0, clamp: float = 0.0) -> CutResult:
    """Refines each active group's cut in the product graph up to ``max_cut`` × ⌈√G⌉ pairs
    (at most :data:`MAX_PAIRS`), or ``max_cut`` while it has found no light; ``base``: the
    group's weighted emission, which counts in the stopping criterion; ``clamp`` > 0: leaf
    VPLs clamped per gather point (:class:`_PairClamp`). The cap: groups of deep penumbra
    refine on (their total is tiny); at 16 points on cornell_box (24²) × 4 took 338 rays/px
    and 98.5% of the lit pixels within 2t, × 16 more rays for the criterion (99.4% at 32², 485
    rays, twice the time), × 1 266 rays and 97.8%. On many_lamps at 16 points the failing
    pixels stopped below the cap (× 4 more: 84.6% → 85.0% within 2t at 24²): what they lacked
    was the keys' gather share (:meth:`ProductGraph.key`).

    Persistent lanes (:data:`LANE_SHARE`): a lane takes the next group from a global counter
    (in the order of :attr:`ProductGraph.order`) whenever its cut is final, so that a packet
    of lanes no longer waits for its longest cut. A group's first steps push its roots: the
    same evaluation, shadow ray and bound as a split's other child, so that the code every
    lane runs each step holds one copy of them. A group's pairs are refined as they would be
    in a lane of their own (the draws are hashed by group): the image does not depend on
    which lane took which group, nor on their number. With VPL clamping each lane keeps its
    group, and the clamp's pass over the final cuts runs after the loop."""
    f, tree = graph.forest, graph.tree
    n = tree.n_groups
    roots = f.roots
    cap = max(min(max_cut * math.isqrt(tree.G - 1) + max_cut, MAX_PAIRS), len(roots))
    store = CutStore(f, cap, n_ids=f.n_nodes << graph.shift)
    res = CutResult(dr.zeros(mi.Color3f, n), dr.zeros(mi.UInt32, n), dr.zeros(mi.UInt32, n))
    # The groups with a cut to refine, in lane order (no compaction: its count would wait
    # for the kernels before it).
    lane_active = active if dr.width(active) == 1 else dr.gather(mi.Bool, active, graph.order)
    live = lane_active & ~graph.gather(dr.full(mi.UInt32, 1, n), lane_active).empty
    clamping = _PairClamp(graph, clamp)
    share = LANE_SHARE["cuda" if dr.backend_v(mi.Float) == dr.JitBackend.CUDA else "llvm"]
    # With VPL clamping a lane keeps its group: the clamp's pass over a final cut is a loop
    # over its pairs that a lane would run alone, its packet's other lanes waiting (GI box,
    # 128², 64 points: persistent lanes that finished together every 1,024 iterations took
    # 6.4 s, one lane per group 5.8–6.1 s).
    fetching = share < 1 and not clamping.on
    n_lanes = max(math.ceil(n * share), min(n, MIN_LANES)) if fetching else n

    per_group = lambda v: isinstance(v, (int, float)) or dr.width(v) == 1
    rule = _PairRule(f, tree.mat, criterion, clamping, threshold, cap, base)
    rule.dark_cut = max_cut
    s = _PairState(**vars(_State.start(store, rule, n_lanes)),
                   leaf_of=dr.alloc_local(mi.UInt32, store.cap),
                   spike_share=dr.zeros(mi.Float, n_lanes),
                   acc=dr.alloc_local(mi.Color3f, tree.TP, mi.Color3f(0.0))
                   if clamping.on else (),
                   group=dr.zeros(mi.UInt32, n_lanes) if fetching else graph.order,
                   holds=dr.zeros(mi.Bool, n_lanes) if fetching else live,
                   alive=dr.full(mi.Bool, True, n_lanes) if fetching else live,
                   threshold=() if per_group(threshold) else mi.Float(0.0),
                   base_y=() if base is None else mi.Float(0.0))
    counter = dr.zeros(mi.UInt32, 1)
    zero = dr.zeros(mi.UInt32, n_lanes)
    # A Local allocated without a value has width 1 until a full-width write; one that enters
    # the loop so is read there as one lane's (Dr.Jit 1.5, LLVM: every lane would use the
    # largest active lane's index). Entry 0 is written before it is read, in every Local.
    for local, t in ((s.heap.key, mi.UInt64), (s.node_of, mi.UInt32), (s.mgv_of, mi.Color3f),
                     (s.slots.stack, mi.UInt32), (s.leaf_of, mi.UInt32)) + \
            (((s.acc, mi.Color3f),) if clamping.on else ()):
        local.write(dr.zeros(t, n_lanes), zero)
    seed = dr.opaque(mi.UInt32, seed * 65536)

    def inputs(s: _PairState, m):
        """The per-group inputs of the groups in ``s.group`` where ``m``."""
        if not isinstance(s.threshold, tuple):
            s.threshold = dr.select(m, dr.gather(mi.Float, threshold, s.group, m), s.threshold)
        if not isinstance(s.base_y, tuple):
            s.base_y = dr.select(m, mi.luminance(dr.gather(mi.Color3f, base, s.group, m)),
                                 s.base_y)

    if not fetching:
        inputs(s, live)
    s.go = dr.zeros(mi.Bool, n_lanes) if fetching else live

    def body(s: _PairState):
        # One lane per group: the lanes' groups are the graph's own order.
        lanes = graph.lanes(s.group) if fetching else graph
        clamp_lanes = _PairClamp(lanes, clamp) if fetching else clamping
        # The rule reads the lanes' current groups' inputs.
        if not isinstance(s.threshold, tuple):
            rule.threshold = s.threshold
        if not isinstance(s.base_y, tuple):
            rule.base_y = s.base_y
        _pair_step(lanes, store, rule, clamp_lanes, s, seed, roots)
        s.go = s.holds & ((s.cut < len(roots)) | rule.should_refine(s, s.holds))
        turn = s.alive & ~s.go
        # The lanes' turn (a loop of one iteration: a packet none of whose lanes has a final
        # cut, or no cut yet, skips it): the final cut's results, the next group.
        s, _ = dr.while_loop((s, turn), lambda s, turn: turn, turn_body, label="multidim_turn")
        return (s,)

    def turn_body(s: _PairState, turn):
        s.alive = dr.select(turn, fetching, s.alive)
        if fetching:
            write(s, turn & s.holds)
            s.holds = dr.select(turn, False, s.holds)
            s.group, s.alive, s.holds, _ = dr.while_loop(
                (s.group, s.alive, s.holds, turn), lambda g, a, h, seek: seek, take,
                label="multidim_take")
            got = turn & s.holds
            inputs(s, got)
            _restart(s, got)
            s.go = dr.select(turn, got, s.go)
        return s, dr.zeros(mi.Bool, n_lanes)

    def write(s: _PairState, m):
        """The results of the lanes' cuts where ``m``."""
        L = clamping.finish(store, s, m, n_lanes) if clamping.on else s.L
        for out, v in ((res.L, dr.maximum(L, 0.0)), (res.cut_size, s.cut),
                       (res.shadow_rays, s.rays)):
            dr.scatter(out, v, s.group, m)

    def take(group, alive, holds, seek):
        """The counter's next group, past those without a cut to refine."""
        j = dr.scatter_inc(counter, zero, seek)
        some = seek & (j < n)
        ok = some & dr.gather(mi.Bool, live, j, some)
        return dr.select(ok, dr.gather(mi.UInt32, graph.order, j, ok), group), \
            dr.select(seek, some, alive), dr.select(seek, ok, holds), some & ~ok

    s, = dr.while_loop((s,), lambda s: s.alive, body, label="multidim_refine")
    if not fetching:
        write(s, live)
    # The caller gathers these per gather point, and a gather evaluates its source alone:
    # unevaluated, the loop would run once per array (five times: L's channels, cut, rays).
    dr.eval(res.L, res.cut_size, res.shadow_rays)
    return res


def _restart(s: _PairState, m):
    """An empty cut where ``m`` (a group's start: the heap's words and the side arrays by slot
    are written before they are read; no VPL clamping, whose spike and per-point totals a lane
    that changes groups would have to clear too)."""
    for name in ("count", "cut", "rays"):
        setattr(s, name, dr.select(m, 0, getattr(s, name)))
    s.slots.size = dr.select(m, 0, s.slots.size)
    s.L = dr.select(m, 0.0, s.L)
    s.squares = tuple(dr.select(m, 0, v) for v in s.squares)


def _pair_step(graph: ProductGraph, store: CutStore, rule: StoppingRule, clamping: _PairClamp,
               s: _PairState, seed, roots):
    """Pops each lane's worst pair and replaces it by the two pairs of the side it splits:
    the child that holds both representatives keeps the M·G·V, the other draws a gather
    point of its own (:meth:`ProductGraph.draw`) and traces one ray. A lane whose cut holds
    fewer than ``len(roots)`` steps pushes the next root instead (gather root × light root),
    through the other child's evaluation, ray and bound."""
    f, tree, go = graph.forest, graph.tree, s.go
    n_roots = len(roots)
    start = go & (s.cut < n_roots)
    go = go & ~start
    popped, slot, pid = store.top(s, go)
    lnode, k = graph.split_id(pid)
    parent_mgv = s.mgv_of.read(slot, go)
    leaf = s.leaf_of.read(slot, go)
    g = graph.gather(k, go)
    lrec = NodeRecord(f, lnode, go)
    leaf_g, leaf_l = k >= tree.P, f.is_leaf(lnode)
    split_g = go & graph.split_gather(g, lrec, lnode, leaf_g, leaf_l)
    towards = graph.child_towards(dr.select(split_g, k, 1), leaf)
    k_s = dr.select(split_g, towards, k)
    k_o = dr.select(start, 1, dr.select(split_g, towards ^ 1, k))
    l_s = dr.select(split_g, lnode, lrec.shared)
    root = roots[0] if n_roots == 1 else \
        dr.gather(mi.UInt32, mi.UInt32(roots), dr.minimum(s.cut, n_roots - 1), start)
    l_o = dr.select(start, root, dr.select(split_g, lnode, lrec.other))
    g_s, g_o = graph.gather(k_s, go), graph.gather(k_o, go | start)
    r_s, r_o = NodeRecord(f, l_s, go), NodeRecord(f, l_o, go | start)

    live = (go | start) & ~g_o.empty
    draw_seed = seed + dr.select(start, s.cut, s.cut + n_roots)
    leaf_o = graph.draw(k_o, draw_seed, live)
    mg, ray = graph.evaluate(leaf_o, r_o.rep, live)
    trace = live & dr.any(mg * r_o.intensity > 0)
    other_mgv = ShadowRays.apply(mg, graph.shadow(ray, trace))
    s.rays[trace] = s.rays + 1
    o_part = g_o.w * r_o.intensity * other_mgv
    s.L[go | start] = dr.select(
        start, s.L + o_part,
        s.L + g_s.w * r_s.intensity * parent_mgv + o_part - g.w * lrec.intensity * parent_mgv)
    # The points' totals change below k (a light split) or below the other child alone (a
    # gather split: the shared child's points keep the parent's value): one write.
    i_o = r_o.intensity * other_mgv
    i_step = i_o - lrec.intensity * parent_mgv
    clamping.add(s, dr.select(start | split_g, k_o, k),
                 dr.select(start, i_o, dr.select(split_g, i_step,
                                                 i_step + r_s.intensity * parent_mgv)),
                 go | start)

    gleaf_s, gleaf_o, lleaf_s, lleaf_o = k_s >= tree.P, k_o >= tree.P, f.is_leaf(l_s), \
        f.is_leaf(l_o)
    b_s, in_s = clamping.pair_entry(
        s, l_s, gleaf_s, lleaf_s,
        graph.key(g_s, l_s, graph.bound(g_s, l_s, r_s, gleaf_s, lleaf_s, go)), g_s,
        parent_mgv, r_s.intensity, go)
    b_o, in_o = clamping.pair_entry(
        s, l_o, gleaf_o, lleaf_o,
        graph.key(g_o, l_o, graph.bound(g_o, l_o, r_o, gleaf_o, lleaf_o, live)), g_o,
        other_mgv, r_o.intensity, live)
    p_s, p_o = graph.pair(l_s, k_s), graph.pair(l_o, k_o)
    if rule.rms:
        rule.leave(s, popped, rule.counts(pid, go))
        rule.enter(s, b_s, rule.counts(p_s, in_s))
        rule.enter(s, b_o, rule.counts(p_o, in_o))
    store.replace_top(s, slot, (p_s, b_s, in_s, None), (p_o, b_o, in_o, other_mgv),
                      reorder=not (rule.rms or clamping.on), m=go,
                      side=((s.leaf_of, leaf_o),))
    pushed = start & in_o
    s.leaf_of.write(leaf_o, s.count, pushed)
    store.push(s, p_o, b_o, other_mgv, pushed)
    s.cut[go | start] = s.cut + 1
    rule.settle(store, s, go)

"""Multidimensional lightcuts (Walter, Arbree, Bala and Greenberg, SIGGRAPH 2006: gather points,
the gather tree, the product graph and its refinement): the G gather points of a camera sample
(its sub-samples over the pixel and the lens) share one cut through the product of a small
*gather tree* over them and the light trees. A cut node is a pair (gather cluster, light
cluster); its estimate is the gather cluster's weight × the light cluster's intensity × M·G·V of
the pair's representatives, its error bound the weight × the material bound over the gather
cluster (the largest BSDF term of its points, cones of their normals, mirror and view
directions) × G^bound between the two boxes × the intensity, V ≤ 1. Refinement pops the worst
pair and splits its gather or its light side (the paper's rule: the side that is larger against
their distance), in the lock-step batches and per-lane heaps of :mod:`lightcuts.cut.refine` (one
lane per camera sample, pairs packed into heap words), with the same stopping rules over pairs,
whose keys carry the gather cluster's share of the group where the light kind's errors can be
most of their bounds (:meth:`ProductGraph.key`). A gather cluster whose points differ in BSDF
(or, with a transmission lobe, hold more than one point) has no bound here: it is split first,
so those points get cuts of their own (never a wrong image). The gather tree is a balanced
binary tree over the points sorted by BSDF and Morton code, built on the host once per shading
wave.
"""
from __future__ import annotations

import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats
from lightcuts.cut.refine import CutResult, CutStore, StoppingRule, VplClamp, _State
from lightcuts.lights.evaluate import Attenuation, sample_any
from lightcuts.lights.light_set import Kind
from lightcuts.lights.visibility import MAX_CROSSINGS, ShadowRays
from lightcuts.materials.bounds import MaterialBound, _LaneSlot
from lightcuts.tree.cluster import ClusterGeometry
from lightcuts.tree.forest import LightForest, NodeRecord
from lightcuts.tree.geometric_bound import widen

#: most gather points per camera sample (leaves of a gather tree: node ids in 7 bits)
MAX_GATHER = 64

#: most pairs in one cut: the per-lane heap's local memory (as refine's largest max_cut)
MAX_PAIRS = 16384

#: weight of the gather side's size in the choice of the side to split: 3 measured 25% fewer
#: shadow rays than 1 at 16 gather points (cornell_box, many_lights, 32²), ≥ 99.4% of the lit
#: pixels still within 2 × threshold of linear; 10 lost the criterion (94% on cornell_box)
GATHER_SIDE = 3.0
#: the same for pairs of the kinds whose keys carry the gather share (:meth:`ProductGraph.key`),
#: where a gather split lowers the key by less: light side first. At 16 / 64 gather points
#: (many_lamps, glossy_plates, 32²) 0.03 took 3.0–8.5× the 1-spp cut's rays and 0.3 4.8–12×,
#: ≥ 99.7% of the lit pixels within 2t; 0 lost glossy_plates (98.7% at 16); 1 (24²) 5.6–13×
#: and lost many_lamps at 64 (96.8%)
GATHER_SIDE_SHARED = 0.03

#: floats per gather-node record and the offsets of its fields
G_RECORD = 32
G_BMIN, G_BMAX, G_W, G_N, G_NCOS, G_R, G_RCOS, G_B, G_BCOS, G_KD, G_COSI, G_REP, G_FLAGS = \
    0, 3, 6, 9, 12, 13, 16, 17, 20, 21, 24, 25, 26
#: flag bits: the cluster has no bound (its points differ in BSDF); it has no points
MIXED, EMPTY = 1, 2
#: transmission bit of a lobe code (materials.bounds: kind + 16·transmit + 32·fresnel)
TRANSMIT_CODE = 16


def _host3(v) -> np.ndarray:
    return np.stack([np.array(v.x, np.float32), np.array(v.y, np.float32),
                     np.array(v.z, np.float32)], -1)


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """10-bit integers with two zero bits between their bits (a Morton code's axis)."""
    x = x.astype(np.uint64) & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


def _merge_cones(a1, c1, e1, a2, c2, e2):
    """A cone (axis, cos of half-angle) around two cones (``e``: the side is empty), widened
    by a rounding slack so that it never falls short."""
    s = np.where(e1[..., None], 0, a1) + np.where(e2[..., None], 0, a2)
    norm = np.linalg.norm(s, axis=-1, keepdims=True)
    axis = np.where(norm > 1e-6, s / np.maximum(norm, 1e-30), np.float32([0, 0, 1]))
    half = np.zeros(c1.shape, np.float64)
    for a, c, e in ((a1, c1, e1), (a2, c2, e2)):
        off = np.arccos(np.clip(np.sum(axis * a, -1), -1, 1)) + np.arccos(np.clip(c, -1, 1))
        half = np.where(e, half, np.maximum(half, off))
    cos = np.where(norm[..., 0] > 1e-6, np.cos(np.minimum(half * (1 + 1e-5) + 1e-6, np.pi)), -1)
    one = e1 | e2  # one side only: that side's cone as it is
    cos = np.where(one, np.where(e1, c2, c1), cos)
    axis = np.where(one[..., None], np.where(e1[..., None], a2, a1), axis)
    return axis.astype(np.float32), cos.astype(np.float32)


class GatherTree:
    """The gather trees of a batch: lanes ``[g·G, (g+1)·G)`` are the gather points of group
    ``g``; each group's tree has P = 2^⌈log2 G⌉ leaves (heap order: node k's children 2k and
    2k + 1, leaves P … 2P − 1, empty ones of weight 0) and one record of :data:`G_RECORD`
    floats per node (index ``g·2P + k``). ``mat`` is the lanes' :class:`MaterialBound`,
    ``weight`` each point's share of the sample (RGB)."""

    def __init__(self, si, mat: MaterialBound, weight, active, G: int):
        n = dr.width(active)
        self.G, self.n_groups = G, n // G
        self.P = 1 << max(G - 1, 0).bit_length()
        self.TP, self.levels = 2 * self.P, max(G - 1, 0).bit_length()
        self.si, self.mat = si, mat
        dr.eval(si, mat.n, mat.kd, mat.r, mat.back, mat.cos_i, weight, active,
                *[(s.code, s.eta) for s in mat.slots])
        act = np.array(active, bool)
        p = _host3(si.p)
        w = _host3(weight) * act[:, None]
        act &= w.max(-1) > 0
        kd = _host3(mat.kd)
        nrm = _host3(mat.n.n)
        r = _host3(mat.r.n) if mat.r is not None else np.tile(np.float32([0, 0, 1]), (n, 1))
        back = -_host3(mat.wi)
        cos_i = np.array(mat.cos_i, np.float32)
        bsdf = np.array(dr.reinterpret_array(mi.UInt32, si.bsdf()), np.uint64)
        key = bsdf.copy()
        transmit = np.zeros(n, bool)
        # Points of one BSDF may still differ in a lobe (one-sided seen from behind: no lobe)
        # or in the side's IOR: the key holds what the bound takes from the representative.
        for s in mat.slots:
            code = np.array(s.code, np.uint64)
            eta = np.array(s.eta, np.float32).view(np.uint32).astype(np.uint64)
            key = key * np.uint64(1000003) + code * np.uint64(0x9E3779B1) + eta
            transmit |= (code != 255) & ((code & TRANSMIT_CODE) != 0)
        # The cones the bound reads (ConeBound): mirror and view directions only for lobes
        # that use them; the others' inner axes are a point's (one third of the build each).
        cones = ("n",) + ("r",) * (mat.r is not None) + ("b",) * (mat.back is not None)
        self._build(p, w, act, kd, nrm, r, back, cos_i, key, transmit, cones)

    def _build(self, p, w, act, kd, nrm, r, back, cos_i, key, transmit, cones):
        G, P, ng = self.G, self.P, self.n_groups
        lane = np.arange(ng * G).reshape(ng, G)
        pa = p.reshape(ng, G, 3)
        aa = act.reshape(ng, G)
        lo = np.where(aa[..., None], pa, np.inf).min(1, keepdims=True)
        hi = np.where(aa[..., None], pa, -np.inf).max(1, keepdims=True)
        ext = np.where(np.isfinite(hi - lo), hi - lo, 0)
        q = np.where(aa[..., None], (pa - np.where(np.isfinite(lo), lo, 0)) /
                     np.maximum(ext, 1e-30) * 1023, 0).clip(0, 1023).astype(np.uint64)
        morton = _spread_bits(q[..., 0]) | (_spread_bits(q[..., 1]) << 1) | \
            (_spread_bits(q[..., 2]) << 2)
        order = np.lexsort((morton, key.reshape(ng, G), ~aa), axis=-1)
        perm = np.take_along_axis(lane, order, -1)  # (ng, G) lanes of leaves 0 … G−1

        def leaves(x, fill):
            out = np.full((ng, P) + x.shape[1:], fill, x.dtype)
            out[:, :G] = x[perm]
            return out

        empty = leaves(~act, True)
        node = dict(bmin=leaves(p, 0), bmax=leaves(p, 0), w=leaves(w, 0), n=leaves(nrm, 0),
                    ncos=np.ones((ng, P), np.float32), r=leaves(r, 0),
                    rcos=np.ones((ng, P), np.float32), b=leaves(back, 0),
                    bcos=np.ones((ng, P), np.float32), kd=leaves(kd, 0),
                    cosi=leaves(cos_i, 1), rep=leaves(np.arange(ng * G, dtype=np.uint32), 0),
                    key=leaves(key, 0), tr=leaves(transmit, False), empty=empty,
                    mixed=np.zeros((ng, P), bool))
        levels = [node]
        m = P
        while m > 1:
            a = {k: v[:, 0::2] for k, v in node.items()}
            b = {k: v[:, 1::2] for k, v in node.items()}
            ea, eb = a["empty"], b["empty"]
            both = ~ea & ~eb
            up = {}
            up["empty"] = ea & eb
            up["bmin"] = np.where(both[..., None], np.minimum(a["bmin"], b["bmin"]),
                                  np.where(ea[..., None], b["bmin"], a["bmin"]))
            up["bmax"] = np.where(both[..., None], np.maximum(a["bmax"], b["bmax"]),
                                  np.where(ea[..., None], b["bmax"], a["bmax"]))
            up["w"] = a["w"] + b["w"]
            up["kd"] = np.maximum(a["kd"], b["kd"])
            up["cosi"] = np.where(both, np.minimum(a["cosi"], b["cosi"]),
                                  np.where(ea, b["cosi"], a["cosi"]))
            for c in ("n", "r", "b"):
                if c in cones:
                    up[c], up[c + "cos"] = _merge_cones(a[c], a[c + "cos"], ea, b[c],
                                                        b[c + "cos"], eb)
                else:
                    up[c], up[c + "cos"] = np.where(ea[..., None], b[c], a[c]), a[c + "cos"]
            up["key"] = np.where(ea, b["key"], a["key"])
            up["tr"] = a["tr"] | b["tr"]
            up["mixed"] = a["mixed"] | b["mixed"] | \
                (both & ((a["key"] != b["key"]) | a["tr"] | b["tr"]))
            up["rep"] = np.where(ea, b["rep"], a["rep"])
            node = up
            levels.append(node)
            m //= 2
        # Heap order: level with m nodes at k ∈ [m, 2m); k = 0 unused.
        rec = np.zeros((ng, self.TP, G_RECORD), np.float32)
        for lvl in levels:
            m = lvl["empty"].shape[1]
            sl = rec[:, m:2 * m]
            sl[..., G_BMIN:G_BMIN + 3] = lvl["bmin"]
            sl[..., G_BMAX:G_BMAX + 3] = lvl["bmax"]
            sl[..., G_W:G_W + 3] = lvl["w"]
            sl[..., G_N:G_N + 3] = lvl["n"]
            sl[..., G_NCOS] = lvl["ncos"]
            sl[..., G_R:G_R + 3] = lvl["r"]
            sl[..., G_RCOS] = lvl["rcos"]
            sl[..., G_B:G_B + 3] = lvl["b"]
            sl[..., G_BCOS] = lvl["bcos"]
            sl[..., G_KD:G_KD + 3] = lvl["kd"]
            sl[..., G_COSI] = lvl["cosi"]
            rep = np.where(lvl["empty"], 0, lvl["rep"]).astype(np.uint32)
            sl[..., G_REP] = rep.view(np.float32)
            flags = (lvl["mixed"] * MIXED | lvl["empty"] * EMPTY).astype(np.uint32)
            sl[..., G_FLAGS] = flags.view(np.float32)
        rec[:, 0, G_FLAGS] = np.uint32(EMPTY).view(np.float32)
        self.record = floats(rec.reshape(-1, G_RECORD))
        #: each node's weight as luminance (representatives are drawn by it), each leaf's lane
        self.weight_y = floats((rec[..., G_W:G_W + 3] @ LUMA).reshape(-1))
        self.leaf_lane = mi.UInt32(np.where(levels[0]["empty"], 0,
                                            levels[0]["rep"]).astype(np.uint32).reshape(-1))
        self.perm = perm
        dr.eval(self.record, self.weight_y, self.leaf_lane)


LUMA = np.float32([0.212671, 0.715160, 0.072169])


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
                 atten: Attenuation = Attenuation(), shadow: ShadowRays | None = None):
        self.scene, self.forest, self.tree, self.atten = scene, forest, tree, atten
        self.shadow = shadow or ShadowRays(scene, MAX_CROSSINGS)
        self.ctx = mi.BSDFContext()
        self.shift = (tree.TP - 1).bit_length()
        self.group = dr.arange(mi.UInt32, tree.n_groups) * tree.TP
        self.root_y = dr.gather(mi.Float, tree.weight_y, self.group + 1)
        #: the light kinds whose pairs' keys carry the gather share: those whose clusters can
        #: err by most of their bound (the ``rms`` rule's own choice of what it sums)
        self.shared_kinds = StoppingRule.kinds(forest, tree.mat, [])

    def shared(self, lnode):
        """Whether each lane's light node is of :attr:`shared_kinds` (a Python bool where the
        answer is the same for every node)."""
        kinds = self.shared_kinds
        if len(kinds) in (0, len(self.forest.kinds)):
            return bool(kinds)
        return self.forest.in_kinds(lnode, kinds)

    def key(self, grec: GatherRecord, lnode, bound):
        """A pair's heap key, which both stopping rules read: its bound, × sqrt(W / w) for
        the light kinds of :attr:`shared_kinds` (W the group's weight, w the gather
        cluster's). The pairs of one light cluster with the gather clusters that partition a
        group share its representative light, so where a cluster's error can be most of its
        bound their errors lean the same way and add up: split into n equal gather clusters,
        their bounds fall to 1/n each, and so would the root-sum-square of their bounds and
        the largest, although nothing about the light was refined. With the factor the n
        pairs' root-sum-square stays the one pair's bound (measured without it: 80.7% of
        many_lamps' lit pixels within 2t at 16 points, 66.8% at 64, glossy_plates 81.8% /
        68.1%, the error leaning positive)."""
        shared = self.shared(lnode)
        if shared is False:
            return bound
        w = mi.luminance(grec.w)
        scaled = bound * dr.sqrt(self.root_y / dr.maximum(w, 1e-30))
        return dr.select((w > 0) & shared, scaled, bound)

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
        the node's (a hash of the lane and ``seed``): each pair gets a representative point
        of its own, so that the errors of the pairs of one gather cluster do not all lean the
        same way (one shared point would make them add up across its light clusters)."""
        P, y = self.tree.P, self.tree.weight_y
        lane = dr.arange(mi.UInt32, dr.width(self.group))
        node = k
        for level in range(self.tree.levels):
            inner = m & (node < P)
            a = 2 * node
            ya = dr.gather(mi.Float, y, self.group + a, inner)
            yb = dr.gather(mi.Float, y, self.group + a + 1, inner)
            u = mi.sample_tea_float32(lane, seed * 8 + level, 4)
            node = dr.select(inner, dr.select(u * (ya + yb) < ya, a, a + 1), node)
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
    """:class:`StoppingRule` over pair ids: a pair counts where its light node does."""

    def __init__(self, graph: ProductGraph, f: LightForest, mat: MaterialBound, criterion,
                 *args):
        super().__init__(f, mat, criterion, *args)
        self.graph = graph
        # A pair of a gather cluster often errs by most of its bound (its points see the light
        # cluster from across its box): those pairs count everywhere, as glossy lobes do.
        self.rms = criterion == "rms"

    def should_refine(self, s: _State, active):
        # A cut that found no light in ``dark_cut`` pairs stops there, as a single point's
        # cut stops at max_cut (else a fully shadowed sample would cost G of those).
        lit = (mi.luminance(s.L) + self.base_y > 0) | (s.cut < self.dark_cut)
        return super().should_refine(s, active) & lit

    def counts(self, pid, m):
        lnode, k = self.graph.split_id(pid)
        return m & ((k < self.graph.tree.P) | super().counts(lnode, m))


@dataclasses.dataclass
class _PairState(_State):
    """:class:`_State` and, per slot, the leaf of the pair's representative gather point."""

    leaf_of: dr.Local = None


def refine_pairs(graph: ProductGraph, active, threshold, max_cut: int, base=None,
                 criterion: str = "rms", seed: int = 0) -> CutResult:
    """Refines each active group's cut in the product graph (one lane per group) up to
    ``max_cut`` × ⌈√G⌉ pairs (at most :data:`MAX_PAIRS`), or ``max_cut`` while it has found
    no light; ``base``: the group's weighted emission, which counts in the stopping
    criterion. The cap: groups of deep penumbra refine on (their total is tiny) and a
    lock-step packet waits for its longest cut; at 16 points on cornell_box (24²) × 4
    took 338 rays/px and 98.5% of the lit pixels within 2t, × 16 more rays for the
    criterion (99.4% at 32², 485 rays, twice the time), × 1 266 rays and 97.8%. On
    many_lamps at 16 points the failing pixels stopped below the cap (× 4 more: 84.6% →
    85.0% within 2t at 24²): what they lacked was the keys' gather share
    (:meth:`ProductGraph.key`)."""
    f, tree = graph.forest, graph.tree
    n = tree.n_groups
    cap = max(min(max_cut * math.isqrt(tree.G - 1) + max_cut, MAX_PAIRS), len(f.roots))
    store = CutStore(f, cap, n_ids=f.n_nodes << graph.shift)
    clamping = VplClamp(f, 0.0)
    rule = _PairRule(graph, f, tree.mat, criterion, clamping, threshold, cap, base)
    rule.dark_cut = max_cut
    s = _PairState(**vars(_State.start(store, rule, n)),
                   leaf_of=dr.alloc_local(mi.UInt32, store.cap))
    seed = dr.opaque(mi.UInt32, seed * 65536)
    one = dr.full(mi.UInt32, 1, n)
    root = graph.gather(one, active)
    active = active & ~root.empty
    leaf_g = mi.Bool(tree.P == 1) | dr.zeros(mi.Bool, n)
    for r, lroot in enumerate(f.roots):
        lnode = dr.full(mi.UInt32, lroot, n)
        lrec = NodeRecord(f, lnode, active)
        leaf = graph.draw(one, seed + r, active)
        mg, ray = graph.evaluate(leaf, lrec.rep, active)
        trace = active & dr.any(mg * lrec.intensity > 0)
        c = ShadowRays.apply(mg, graph.shadow(ray, trace))
        s.L += root.w * lrec.intensity * c
        s.rays += dr.select(trace, 1, 0)
        b = graph.key(root, lnode, graph.bound(root, lnode, lrec, leaf_g, f.is_leaf(lnode),
                                               active))
        keep = active & (b > 0)
        rule.enter(s, b, rule.counts(graph.pair(lnode, one), keep))
        s.leaf_of.write(leaf, s.count, keep)
        store.push(s, graph.pair(lnode, one), b, c, keep)
    s.cut = dr.select(active, len(f.roots), 0) + dr.zeros(mi.UInt32, n)
    s.go = rule.should_refine(s, active)
    seed = seed + len(f.roots)

    def body(s: _PairState):
        _pair_step(graph, store, rule, s, seed)
        s.go = rule.should_refine(s, active)
        return (s,)

    s, = dr.while_loop((s,), lambda s: s.go, body, label="multidim_refine")
    res = CutResult(dr.maximum(s.L, 0.0), s.cut, s.rays)
    # The caller gathers these per gather point, and a gather evaluates its source alone:
    # unevaluated, the loop would run once per array (five times: L's channels, cut, rays).
    dr.eval(res.L, res.cut_size, res.shadow_rays)
    return res


def _pair_step(graph: ProductGraph, store: CutStore, rule: StoppingRule, s: _PairState, seed):
    """Pops each lane's worst pair and replaces it by the two pairs of the side it splits:
    the child that holds both representatives keeps the M·G·V, the other draws a gather
    point of its own (:meth:`ProductGraph.draw`) and traces one ray."""
    f, tree, go = graph.forest, graph.tree, s.go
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
    k_o = dr.select(split_g, towards ^ 1, k)
    l_s = dr.select(split_g, lnode, lrec.shared)
    l_o = dr.select(split_g, lnode, lrec.other)
    g_s, g_o = graph.gather(k_s, go), graph.gather(k_o, go)
    r_s, r_o = NodeRecord(f, l_s, go), NodeRecord(f, l_o, go)

    live = go & ~g_o.empty
    leaf_o = graph.draw(k_o, seed + s.cut, live)
    mg, ray = graph.evaluate(leaf_o, r_o.rep, live)
    trace = live & dr.any(mg * r_o.intensity > 0)
    other_mgv = ShadowRays.apply(mg, graph.shadow(ray, trace))
    s.rays[trace] = s.rays + 1
    s.L[go] = s.L + g_s.w * r_s.intensity * parent_mgv + g_o.w * r_o.intensity * other_mgv \
        - g.w * lrec.intensity * parent_mgv

    b_s = graph.key(g_s, l_s, graph.bound(g_s, l_s, r_s, k_s >= tree.P, f.is_leaf(l_s), go))
    b_o = graph.key(g_o, l_o, graph.bound(g_o, l_o, r_o, k_o >= tree.P, f.is_leaf(l_o), live))
    in_s, in_o = go & (b_s > 0), live & (b_o > 0)
    p_s, p_o = graph.pair(l_s, k_s), graph.pair(l_o, k_o)
    if rule.rms:
        rule.leave(s, popped, rule.counts(pid, go))
        rule.enter(s, b_s, rule.counts(p_s, in_s))
        rule.enter(s, b_o, rule.counts(p_o, in_o))
    store.replace_top(s, slot, (p_s, b_s, in_s, None), (p_o, b_o, in_o, other_mgv),
                      reorder=not rule.rms, m=go, side=((s.leaf_of, leaf_o),))
    s.cut[go] = s.cut + 1
    rule.settle(store, s, go)

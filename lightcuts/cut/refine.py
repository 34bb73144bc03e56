"""Lightcuts cut refinement, batched in lock-step (thesis ch. 3–4.1 "Cut refinement",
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

Heap layout (what a refinement step costs besides its shadow ray): a heap entry is one UInt64,
the bound's float bits made monotonic above a slot number (:func:`_pack`; equal bounds pop by
slot), in a 4-ary heap (:data:`HEAP_ARITY`): a sift level reads up to four words and writes
one, where the binary heap of (bound, node, M·G·V) it replaces read seven arrays and wrote five
per level, on twice the levels (render CPU time at 256², 100k lights: −6 to −19%, README "Where
refinement time goes"). The representative's M·G·V sits in a per-lane side array by slot,
written when the node enters the cut (slots are reused through a free-slot stack,
:class:`lightcuts.cut.heap.FreeSlots`); the node's id sits in the entry below the slot where both
fit in 32 bits (:class:`_Words`; forests of up to 2^22 nodes, about 2M lights, at the default
max_cut of 1000), else in a second side array: a Local read and up to two writes fewer a step
(AL 0.97, ALT 0.98, EM 0.93 × the render CPU time with the side array; the order of entries is
the same). Whether a child is a leaf follows from its id (:func:`_leaf_test`) and its
intensity, gathered for the running sum, is handed to its bound: two dependent gathers fewer
per step. Of a step's two children the larger takes the popped root's place (one sift-down) and
the smaller is pushed (one sift-up), which then rarely moves: counted on recorded refinements
(64², 100k lights), sift-up levels per lane 0.15 → 0.01 (AL), 0.12 → 0.02 (EM), the packets'
sift-up loop 1.7 → 1.1 iterations per step, the sift-down's 2.4 → 2.3 levels per lane: render
CPU AL 0.96, ALT 0.97, EM 1.00. Entries are unique, so the pops are the same in the same order,
but the layout differs, and with it the order in which the ``"rms"`` re-sum and the VPL
clamping sum over the heap (a VPL-clamped Cornell box, 64²: 32 of 4096 pixels off by up to 1e-6
relative, cuts equal): so it is done only where neither runs. The other child's M·G·V is
written once, into whichever slot it takes (about AL 0.98, ALT 0.97, EM 0.96, from two paired
runs). Images bit for bit the same. With the sift-down's literal first level and early end
(:mod:`lightcuts.cut.heap`), all of it: AL 0.88–0.89, ALT 0.87–0.94, EM 0.82–0.85 × the render CPU
time before (256², 100k lights, two runs of 21 paired rounds at load 1.4–3.2).

Not kept (the heap): a two-tier heap sending entries that cannot be popped soon (bound below
β × the stopping limit at the time) to an unsorted overflow: at β = ½ that is 9% of the
pushes on AL, at β = ⅛ 19% on EM, where the heap then holds 178 of its 225 entries (mean, at
a pop) and 22% of the 16-lane packets would need a refill (criterion ``"rms"`` pops far below
the limit); a sorted buffer of the K largest entries in registers in front of the heap: 16
of them still leave 30% (AL) and 64% (EM) of the pops to the heap (refinement pops across the
whole cut, not near its last pushes), 65–82% of the packets' steps; both counted on recorded
refinements, not built.

Node records: a step reads the popped node, its two children and the other child's
representative light each with one packet gather of a 64-, 32- or 16-byte record
(:class:`lightcuts.tree.forest.NodeRecord`, :attr:`lightcuts.lights.light_set.PointLights.record`) instead of
38 scalar gathers from per-field arrays (area lights); a node's kind comes from its id. Render
CPU time at 256², 100k lights: −14 to −21% (AL 0.79, ALT 0.81, EM 0.86 × the per-field
version; README "Where refinement time goes"). Not kept: each slot keeping its node's children
and intensity in local memory, so that a step need not read the popped node's record (one
dependent cache miss fewer, three Local reads and six writes more): +2 to +5%.

Kernels are specialised at trace time: only the light kinds of the scene's forest and the
glossy lobes of its materials are traced into them.
"""
from __future__ import annotations

import dataclasses
import functools

import drjit as dr
import mitsuba as mi

from lightcuts.tree.geometric_bound import geometric_bound
from lightcuts.tree.forest import INVALID, LightForest, NodeRecord
from lightcuts.cut.heap import FreeSlots, Heap
from lightcuts.lights.light_set import Kind
from lightcuts.materials.bounds import MaterialBound
from lightcuts.lights.evaluate import Attenuation, clamp_excess, sample_any

#: heap key of a leaf VPL kept in the cut only so that it can be clamped at the end
CLAMP_KEY = -1.0

#: Children per heap node: half the levels of a binary heap for twice the reads per level,
#: which pays where a level's fixed cost (index checks, the move) dominates. On
#: benchmarks/refine_split.py's scenes 2, 4 and 8 were within the noise of the shared 2-core
#: machine (±5%) of each other; 4 was ahead in the quieter runs. Re-measured with the literal
#: first level and the early end (lightcuts.cut.heap): 8 is 8–10% slower (AL, EM), 2 AL 0.99, EM 1.05.
HEAP_ARITY = 4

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

    def evaluate(self, node, active, rep=None):
        """M·G of the node's representative (unit intensity) and its shadow ray; ``rep``, the
        representative's light index, where the caller has it."""
        if rep is None:
            rep = dr.gather(mi.UInt32, self.forest.rep, node, active)
        s = sample_any(self.forest.lights, rep, self.si, active, self.atten)
        fval = self.bsdf.eval(self.ctx, self.si, self.si.to_local(s.wo), active)
        return dr.select(active, fval * s.g, 0.0), s.ray

    def bound(self, node, active):
        """Scalar (luminance) error bound of the node's cluster; 0 for leaves."""
        f = self.forest
        inner = active & (dr.gather(mi.UInt32, f.other, node, active) != INVALID)
        return self.inner_bound(node, inner, dr.gather(mi.Color3f, f.intensity, node, inner))

    def inner_bound(self, node, inner, intensity, record: NodeRecord | None = None):
        """:meth:`bound` for callers that know which lanes hold an inner node (``inner``; the
        bound is 0 elsewhere) and the node's intensity (and maybe its ``record``, read for other
        lanes too): refinement has them without a gather."""
        f = self.forest
        c = ClusterGeometry(f, self.si.p, node, inner, self.atten, intensity, record)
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
        (:mod:`lightcuts.cut.reconstruction`) answer some queries without a ray."""
        return self.visible(ray, active), active


class ClusterGeometry:
    """What the bounds of a node's cluster need at each lane's point ``x``: its box, kind,
    cone and intensity, G^bound (per kind, selected per lane) and the box of light directions
    ``[dmin, dmax]`` the material bound takes (shared by lightcuts' error bound and the
    stochastic cut's importance). Read from the node's record (``record``, or one gather of
    it where ``m``)."""

    def __init__(self, f: LightForest, x, node, m, atten: Attenuation, intensity=None,
                 record: NodeRecord | None = None):
        r = NodeRecord(f, node, m) if record is None else record
        self.bmin, self.bmax = r.bmin, r.bmax
        self.kind = _kind_of(f, node) if len(f.kinds) > 1 else None
        axis = self.cone = None
        if any(k.has_axis for k in f.kinds):
            axis, self.cone = r.axis, r.cone_cos
        beam = cutoff = None
        if f.has_spot:
            beam, cutoff = dr.gather(mi.Array2f, f.spot_angles, node, m)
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
        self.intensity = r.intensity if intensity is None else intensity


def _kind_of(f: LightForest, node):
    """The kind of each lane's node, from its id (the trees' node ranges): no gather."""
    kind = mi.UInt32(int(f.kind_ranges[0][0]))
    for k, lo, _ in f.kind_ranges[1:]:
        kind = dr.select(node >= lo, int(k), kind)
    return kind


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
    is_leaf = _leaf_test(f)

    def entry(node, leaf, b, c, inten, m, spike):
        """(key, whether to keep the node in the heap, updated largest leaf-VPL luminance)."""
        keep = m & (b > 0)
        k = b
        if clamp_vpls:
            vpl = is_vpl(node, m)
            candidate = m & leaf & vpl & dr.any(c > 0)
            keep |= candidate
            k = dr.select(candidate, CLAMP_KEY, b)
            spike = dr.select(candidate, dr.maximum(spike, mi.luminance(inten * c)), spike)
        return k, keep, spike

    n = dr.width(active)
    # The cut's clusters in a max-heap of single words (error bound, slot): see the module doc.
    cap = max(max_cut, len(f.roots))
    heap = Heap.alloc(cap, payload=None, arity=HEAP_ARITY, key=mi.UInt64, value=None)
    node_of, mgv_of = dr.alloc_local(mi.UInt32, cap), dr.alloc_local(mi.Color3f, cap)
    words = _Words(f.n_nodes, cap)
    slots = FreeSlots.alloc(cap, n)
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
        leaf = is_leaf(node)
        b, keep, spike = entry(node, leaf, refiner.inner_bound(node, active & ~leaf, inten), c,
                               inten, active, spike)
        if rms and kind in rms_kinds:
            squares = _VplSquares.add(squares, b, 1, keep)
        words.set_node(node_of, node, count, keep)
        mgv_of.write(c, count, keep)
        heap = heap.sift_up((_pack(b, words.low(count, node)),), count, keep)
        count = dr.select(keep, count + 1, count)
    cut = dr.select(active, len(f.roots), 0) + dr.zeros(mi.UInt32, n)

    def should_refine(key, count, cut, L, spike, squares):
        top, _ = _unpack(key.read(0, count > 0))
        top = dr.select(count > 0, top, 0.0)
        total = mi.luminance(L) + base_y
        if clamp_vpls:
            total -= dr.maximum(spike - clamp * total, 0.0)
        limit = threshold * total
        go = top > limit
        if rms:
            # top > 0: a cut of clamping leaves only has nothing left to refine.
            go |= (top > 0) & _VplSquares.exceeds(squares, RMS_FACTOR * limit)
        return active & (count > 0) & (cut < max_cut) & go

    def cond(*state):
        return state[-1]

    def body(key, node_of, mgv_of, free, n_free, count, cut, L, rays, spike, squares, go):
        h = heap.with_locals(key)
        slots = FreeSlots(free, n_free)
        popped, low = _unpack(key.read(0, go))
        s, node = words.slot(low), words.node(low, node_of, go)
        parent_mgv = mgv_of.read(s, go)
        parent = NodeRecord(f, node, go)
        shared, other, i_parent = parent.shared, parent.other, parent.intensity
        rec_s, rec_o = NodeRecord(f, shared, go), NodeRecord(f, other, go)
        i_shared, i_other = rec_s.intensity, rec_o.intensity

        # The shared child keeps the parent's M·G·V; only the other child traces a ray.
        mg, ray = refiner.evaluate(other, go, rec_o.rep)
        trace = go & dr.any(mg * i_other > 0)
        vis, traced = refiner.visibility(other, i_other * mg, ray, trace)
        other_mgv = dr.select(vis, mg, 0.0)
        rays[traced] = rays + 1
        L[go] = L + i_shared * parent_mgv + i_other * other_mgv - i_parent * parent_mgv

        leaf_s, leaf_o = is_leaf(shared), is_leaf(other)
        b_shared, push_s, spike = entry(
            shared, leaf_s, refiner.inner_bound(shared, go & ~leaf_s, i_shared, rec_s),
            parent_mgv, i_shared, go, spike)
        b_other, push_o, spike = entry(
            other, leaf_o, refiner.inner_bound(other, go & ~leaf_o, i_other, rec_o), other_mgv,
            i_other, go, spike)
        if rms:
            # Both children belong to the parent's tree, hence to its kind.
            m = go & in_rms(node, go)
            squares = _VplSquares.add(squares, popped, -1, m)
            squares = _VplSquares.add(squares, b_shared, 1, m & push_s)
            squares = _VplSquares.add(squares, b_other, 1, m & push_o)
        # Pop the root and insert the children: the first child to insert takes the root's
        # place and slot (one sift-down; the shared child's M·G·V is already there); a second
        # one is pushed (one sift-up) into a slot of its own; with none, the last entry takes
        # the root's place and the slot is freed.
        none = go & ~push_s & ~push_o
        last, = h.read(count - 1, none)
        first_node = dr.select(push_s, shared, other)
        words.set_node(node_of, first_node, s, go & (push_s | push_o))
        slots.give(s, none)
        count[none] = count - 1
        both = push_s & push_o
        s2 = slots.take(count, both)
        words.set_node(node_of, other, s2, both)
        # The other child's M·G·V goes to its slot: the root's (s) if it is the only child
        # pushed, else its own (one write for both cases).
        mgv_of.write(other_mgv, dr.select(push_s, s2, s), go & push_o)
        e1 = dr.select(none, last, _pack(dr.select(push_s, b_shared, b_other),
                                          words.low(s, first_node)))
        e2 = _pack(b_other, words.low(s2, other))
        if not (rms or clamp_vpls):
            # With two children the larger one takes the root's place (module doc). Not
            # where the re-sum or the clamping loop reads the heap in array order, which this
            # changes (float rounding of their sums).
            swap = both & (e2 > e1)
            e1, e2 = dr.select(swap, e2, e1), dr.select(swap, e1, e2)
        h = h.sift_down((e1,), count, go & (count > 0))
        h = h.sift_up((e2,), count, both)
        count[both] = count + 1
        cut[go] = cut + 1
        if rms:
            squares, h, node_of = _VplSquares.resum(squares, h, node_of, words, count, in_rms,
                                                    go)
        return (*h.locals(), node_of, mgv_of, *slots.locals(), count, cut, L, rays, spike,
                squares, should_refine(h.key, count, cut, L, spike, squares))

    key, node_of, mgv_of, _, _, count, cut, L, rays, _, _, _ = dr.while_loop(
        (*heap.locals(), node_of, mgv_of, *slots.locals(), count, cut, L, rays, spike, squares,
         should_refine(heap.key, count, cut, L, spike, squares)), cond, body,
        label="lightcuts_refine")
    if clamp_vpls:
        L = _clamp_leaves(f, key, node_of, words, mgv_of, count, L, clamp, active, n)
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


def _pack(key, slot):
    """A heap entry as one UInt64, ordered like (key, slot): the key's float bits mapped to a
    monotonic UInt32 (sign bit set for keys >= 0, all bits flipped below) above the slot (a
    32-bit word: the slot, or :meth:`_Words.low`'s slot and node). Sifts then move one word and
    compare it once; equal keys go by slot."""
    bits = dr.reinterpret_array(mi.UInt32, key)
    ordered = dr.select(key >= 0, bits | 0x80000000, ~bits)
    return (mi.UInt64(ordered) << 32) | mi.UInt64(slot)


class _Words:
    """The low word of a heap entry: the slot alone, or, where the slot's and the node's bits
    fit in 32, the slot above the node, so that a step reads its node from the entry instead
    of from ``node_of`` (one Local read and up to two writes fewer). Entries order by slot
    first either way (slots are unique): the same order."""

    def __init__(self, n_nodes: int, cap: int):
        self.bits = max(int(n_nodes) - 1, 1).bit_length()
        self.packed = self.bits + max(cap - 1, 1).bit_length() <= 32

    def low(self, slot, node):
        return (slot << self.bits) | node if self.packed else slot

    def slot(self, low):
        return low >> self.bits if self.packed else low

    def node(self, low, node_of, m):
        return low & ((1 << self.bits) - 1) if self.packed else node_of.read(low, m)

    def set_node(self, node_of, node, slot, m):
        if not self.packed:
            node_of.write(node, slot, m)


def _unpack(e):
    """(key, low word) of a :func:`_pack`ed entry: the low word is the slot (:class:`_Words`
    may hold the node there too)."""
    hi = mi.UInt32(e >> 32)
    bits = dr.select(hi >= 0x80000000, hi & 0x7FFFFFFF, ~hi)
    return dr.reinterpret_array(mi.Float, bits), mi.UInt32(e & 0xFFFFFFFF)


def _leaf_test(f: LightForest):
    """node -> whether it is a leaf, from its id alone: each tree's leaves are its first
    ``n_lights`` nodes (LightTree) and the forest concatenates the trees in kind order
    (``f.kind_ranges``). Saves refinement a gather of ``f.other`` per child, on which the
    child's bound would wait."""
    ranges = [(lo, lo + f.trees[k].n_lights) for k, lo, _ in f.kind_ranges]

    def is_leaf(node):
        leaf = mi.Bool(False)
        for lo, hi in ranges:
            leaf |= (node >= lo) & (node < hi)
        return leaf
    return is_leaf


def _is_vpl(f: LightForest, vpl_kinds, node, m):
    """Whether each lane's node belongs to one of ``vpl_kinds``' trees (where ``m``), from its
    id (the trees' node ranges): no gather."""
    if len(vpl_kinds) == len(f.kinds):
        return mi.Bool(True)
    vpl = mi.Bool(False)
    for k, lo, hi in f.kind_ranges:
        if k in vpl_kinds:
            vpl |= (node >= lo) & (node < hi)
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
    def resum(squares, heap: Heap, node_of, words, count, is_vpl, m):
        """(squares, heap, node_of): the sum made exact over the heap's VPL clusters (entries
        :func:`_pack`ed, the node of slot s ``node_of[s]``) where ``m`` and rounding may
        dominate it."""
        s2, added, n_inf = squares
        m = m & (s2 < _VplSquares.RESUM * added)

        def cond(key, node_of, i, total):
            return m & (i < count)

        def body(key, node_of, i, total):
            go = m & (i < count)
            k, low = _unpack(key.read(i, go))
            go &= (k > 0) & dr.isfinite(k)
            go &= is_vpl(words.node(low, node_of, go), go)
            total[go] = total + dr.square(mi.Float64(k))
            return key, node_of, i + 1, total

        key, node_of, _, total = dr.while_loop(
            (*heap.locals(), node_of, dr.zeros(mi.UInt32, dr.width(m)),
             dr.zeros(mi.Float64, dr.width(m))), cond, body, label="lightcuts_resum")
        squares = dr.select(m, total, s2), dr.select(m, total, added), n_inf
        return squares, heap.with_locals(key), node_of

    @staticmethod
    def exceeds(squares, limit):
        """Whether sqrt(Σ E_C²) > ``limit`` (any infinite bound exceeds every limit)."""
        s2, _, n_inf = squares
        return (n_inf > 0) | (s2 > dr.square(mi.Float64(limit)))


def _clamp_leaves(f, key, node_of, words, mgv_of, count, L, clamp, active, n):
    # The excess is summed apart and subtracted once: every leaf is clamped against the same,
    # unclamped total.
    def cond(key, node_of, mgv_of, i, excess):
        return active & (i < count)

    def body(key, node_of, mgv_of, i, excess):
        m = active & (i < count)
        k, low = _unpack(key.read(i, m))
        is_leaf = m & (k == CLAMP_KEY)
        s, node = words.slot(low), words.node(low, node_of, is_leaf)
        est = dr.gather(mi.Color3f, f.intensity, node, is_leaf) * mgv_of.read(s, is_leaf)
        excess[is_leaf] = excess + clamp_excess(est, L, clamp)
        return key, node_of, mgv_of, i + 1, excess

    key, node_of, mgv_of, _, excess = dr.while_loop(
        (key, node_of, mgv_of, dr.zeros(mi.UInt32, n), dr.zeros(mi.Color3f, n)), cond,
        body, label="lightcuts_clamp")
    return L - excess

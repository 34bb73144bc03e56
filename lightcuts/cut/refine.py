"""Lightcuts cut refinement, batched in lock-step (Walter et al. 2005 §4; thesis 3.3, 4.1.3,
4.2.4).

Every lane (a camera sample's shading point) keeps its cut in a max-heap on the clusters'
error bounds in per-lane local memory, and the whole batch refines inside one symbolic
``dr.while_loop``: each step every unfinished lane pops its worst cluster, re-uses the
representative's M·G·V for the child that shares it and traces one shadow ray — all lanes'
rays in one ``scene.ray_test`` — for the other child. The parts are named: :class:`CutStore`
(how the cut is stored: packed heap words, free slots, side arrays), :class:`StoppingRule`
(``max`` / ``rms``), :class:`VplClamp` (leaf VPLs capped once the cut is final) and
:func:`_step` (one refinement step), over a named loop state (:class:`_State`). Kernels are
specialised at trace time: only the light kinds of the scene's forest and the glossy lobes of
its materials are traced into them. Why the storage is laid out as it is, and what each
choice measured: docs/refinement.md.
"""
from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi

from lightcuts.tree.cluster import ClusterGeometry
from lightcuts.tree.forest import LightForest, NodeRecord
from lightcuts.cut.heap import FreeSlots, Heap, pack_entry, unpack_entry
from lightcuts.lights.light_set import Kind
from lightcuts.materials.bounds import MaterialBound
from lightcuts.lights.evaluate import Attenuation, clamp_excess, sample_any
from lightcuts.lights.visibility import MAX_CROSSINGS, ShadowRays

#: heap key of a leaf VPL kept in the cut only so that it can be clamped at the end
CLAMP_KEY = -1.0

#: Children per heap node: half the levels of a binary heap for twice the reads per level,
#: which pays where a level's fixed cost (index checks, the move) dominates (measured against
#: 2 and 8: docs/refinement.md).
HEAP_ARITY = 4

CRITERIA = ("max", "rms")
#: k of the ``"rms"`` criterion: the largest that keeps ≥ 99.5% of the Cornell box's GI pixels
#: within 2 × threshold of linear (benchmarks/gi_accuracy.py; docs/refinement.md).
RMS_FACTOR = 3.0
#: The ``"rms"`` criterion's per-cluster limit, as a share of ``threshold × L``, on the
#: non-glossy lanes of a scene with an environment map (and no VPLs, no wide cones): there the
#: per-cluster rule at half the threshold costs fewer rays than the root-sum-square rule for
#: less error, and keeps ≥ 99.4% of the lit pixels within 2 × threshold at 1–8%
#: (benchmarks/stopping_rules.py; docs/refinement.md).
ENV_SCALE = 0.5


@dataclasses.dataclass
class CutResult:
    L: mi.Color3f
    cut_size: mi.UInt32
    shadow_rays: mi.UInt32


class Refiner:
    """Evaluation and bounds of the forest's nodes at a batch of shading points."""

    def __init__(self, scene, forest: LightForest, si, bsdf, mat: MaterialBound,
                 atten: Attenuation = Attenuation(), shadow: ShadowRays | None = None):
        self.scene, self.forest, self.si, self.bsdf, self.mat = scene, forest, si, bsdf, mat
        self.atten = atten
        self.shadow = shadow or ShadowRays(scene, MAX_CROSSINGS)
        self.ctx = mi.BSDFContext()

    def evaluate(self, node, active, rep=None):
        """M·G of the node's representative (unit intensity) and its shadow ray; ``rep``, the
        representative's light index, where the caller has it."""
        if rep is None:
            rep = NodeRecord(self.forest, node, active).rep
        s = sample_any(self.forest.lights, rep, self.si, active, self.atten)
        fval = self.bsdf.eval(self.ctx, self.si, self.si.to_local(s.wo), active)
        return dr.select(active, fval * s.g, 0.0), s.ray

    def bound(self, node, active):
        """Scalar (luminance) error bound of the node's cluster; 0 for leaves."""
        inner = active & ~self.forest.is_leaf(node)
        return self.inner_bound(node, inner, NodeRecord(self.forest, node, inner).intensity)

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
        """V of the rays (:class:`ShadowRays`: a Bool, or a transmittance where the scene has
        pass-through surfaces)."""
        return self.shadow(ray, active)

    def visibility(self, node, est, ray, active):
        """(V of the node's representative, whether a shadow ray was traced) where
        ``active``; ``est`` is its unoccluded estimate I·M·G. Reconstruction cuts
        (:mod:`lightcuts.cut.reconstruction`) answer some queries without a ray. A fractional V
        (a mask) keeps the estimator's expectation (Σ I_j M_j G_j V_j over the cluster) and the
        error bound (V ≤ 1)."""
        return self.visible(ray, active), active


def refine(refiner: Refiner, active, threshold, max_cut: int, base=None,
           clamp: float = 0.0, criterion: str = "rms") -> CutResult:
    """Refines every active lane's cut; ``threshold`` is per lane, ``base`` the radiance the
    lane already has (emission), which counts in the stopping criterion, ``criterion`` one of
    :data:`CRITERIA`. With ``clamp`` > 0 the leaf VPLs' contributions are capped at ``clamp``
    × the lane's total once the cut is final (:class:`VplClamp`)."""
    if criterion not in CRITERIA:
        raise ValueError(f"refine: criterion {criterion!r} is invalid; allowed: "
                         f"{' | '.join(CRITERIA)}")
    f = refiner.forest
    n = dr.width(active)
    store = CutStore(f, max(max_cut, len(f.roots)))
    clamping = VplClamp(f, clamp)
    rule = StoppingRule(f, refiner.mat, criterion, clamping, threshold, max_cut, base,
                        per_lane=True)
    s = _State.start(store, rule, n)
    _start(refiner, store, rule, clamping, s, active)
    s.cut = dr.select(active, len(f.roots), 0) + dr.zeros(mi.UInt32, n)
    s.go = rule.should_refine(s, active)

    def body(s: _State):
        _step(refiner, store, rule, clamping, s, active)
        s.go = rule.should_refine(s, active)
        return (s,)

    s, = dr.while_loop((s,), lambda s: s.go, body, label="lightcuts_refine")
    L = clamping.finish(store, s, active, n) if clamping.on else s.L
    # Float rounding of the running sum may leave a tiny negative value.
    return CutResult(dr.maximum(L, 0.0), s.cut, s.rays)


# ----------------------------------------------------------------------------------------------
# The loop state


@dataclasses.dataclass
class _State:
    """Everything a lane carries through refinement (Dr.Jit loop state, by name)."""

    #: the cut: heap words, side arrays by slot, free slots, entries (:class:`CutStore`)
    heap: Heap = None
    node_of: dr.Local = None
    mgv_of: dr.Local = None
    slots: FreeSlots = None
    count: mi.UInt32 = None
    #: clusters in the cut, the running estimate, shadow rays traced
    cut: mi.UInt32 = None
    L: mi.Color3f = None
    rays: mi.UInt32 = None
    #: largest leaf-VPL luminance in the cut (:class:`VplClamp`)
    spike: mi.Float = None
    #: Σ E_C² of the cut's clusters that the ``rms`` rule sums (:class:`_Squares`), or ()
    squares: tuple = ()
    go: mi.Bool = None

    @classmethod
    def start(cls, store: "CutStore", rule: "StoppingRule", n: int) -> "_State":
        return cls(heap=store.heap(), node_of=dr.alloc_local(mi.UInt32, store.cap),
                   mgv_of=dr.alloc_local(mi.Color3f, store.cap),
                   slots=FreeSlots.alloc(store.cap, n), count=dr.zeros(mi.UInt32, n),
                   cut=dr.zeros(mi.UInt32, n), L=dr.zeros(mi.Color3f, n),
                   rays=dr.zeros(mi.UInt32, n), spike=dr.zeros(mi.Float, n),
                   squares=_Squares.zeros(n) if rule.rms else (), go=mi.Bool(False))


# ----------------------------------------------------------------------------------------------
# The parts


class CutStore:
    """How a lane's cut is stored: a max-heap of single UInt64 words (a cluster's error bound
    above a slot number, :func:`pack_entry`), the representative's M·G·V in a side array by slot,
    the node in the word's low bits where it fits (:class:`_Words`) or in a second side array,
    and a stack of free slots. The heap is :data:`HEAP_ARITY`-ary; entries are unique, so the
    pops come in one order whatever the layout (docs/refinement.md)."""

    def __init__(self, f: LightForest, cap: int, n_ids: int | None = None):
        """``n_ids``: how many ids an entry may name (the forest's nodes by default; the
        product graph's pairs in :mod:`lightcuts.cut.multidim`)."""
        self.cap = cap
        self.words = _Words(f.n_nodes if n_ids is None else n_ids, cap)

    def heap(self) -> Heap:
        return Heap.alloc(self.cap, payload=None, arity=HEAP_ARITY, key=mi.UInt64, value=None)

    def push(self, s: _State, node, key, mgv, m):
        """Adds the cluster ``node`` with heap key ``key`` and M·G·V ``mgv`` where ``m``."""
        self.words.set_node(s.node_of, node, s.count, m)
        s.mgv_of.write(mgv, s.count, m)
        s.heap = s.heap.sift_up((pack_entry(key, self.words.low(s.count, node)),), s.count, m)
        s.count = dr.select(m, s.count + 1, s.count)

    def top(self, s: _State, m):
        """(key, slot, node) of each lane's worst cluster where ``m``."""
        key, low = unpack_entry(s.heap.key.read(0, m))
        return key, self.words.slot(low), self.words.node(low, s.node_of, m)

    def replace_top(self, s: _State, slot, first, second, reorder: bool, m, side=()):
        """Pops the top entry (in ``slot``) and inserts up to two children in its place.
        ``first`` and ``second`` are (node, key, whether it enters, M·G·V or None where the
        slot already holds it). The first child to enter takes the root's place and slot (one
        sift-down); a second one is pushed (one sift-up) into a slot of its own; with none,
        the last entry takes the root's place and the slot is freed. ``reorder``: with two
        children the larger takes the root's place (it changes the array order, not the pops).
        ``side``: (Local, value) pairs of further per-slot data of the second child, written
        where its M·G·V goes."""
        (n1, k1, in1, mgv1), (n2, k2, in2, mgv2) = first, second
        w = self.words
        none = m & ~in1 & ~in2
        last, = s.heap.read(s.count - 1, none)
        first_node = dr.select(in1, n1, n2)
        w.set_node(s.node_of, first_node, slot, m & (in1 | in2))
        s.slots.give(slot, none)
        s.count[none] = s.count - 1
        both = in1 & in2
        slot2 = s.slots.take(s.count, both)
        w.set_node(s.node_of, n2, slot2, both)
        # The second child's M·G·V goes to its slot: the root's if it is the only child
        # pushed, else its own (one write for both cases).
        at2 = dr.select(in1, slot2, slot)
        s.mgv_of.write(mgv2, at2, m & in2)
        for local, value in side:
            local.write(value, at2, m & in2)
        e1 = dr.select(none, last, pack_entry(dr.select(in1, k1, k2), w.low(slot, first_node)))
        e2 = pack_entry(k2, w.low(slot2, n2))
        if reorder:
            swap = both & (e2 > e1)
            e1, e2 = dr.select(swap, e2, e1), dr.select(swap, e1, e2)
        s.heap = s.heap.sift_down((e1,), s.count, m & (s.count > 0))
        s.heap = s.heap.sift_up((e2,), s.count, both)
        s.count[both] = s.count + 1

    def entries(self, s: _State, label: str, visit, carry, m):
        """Runs ``carry = visit(key, low word, node_of, mgv_of, carry, mask)`` over each lane's
        heap entries in array order, where ``m`` (a bounded loop: at most ``count``
        iterations)."""
        n = dr.width(m)

        def body(heap, node_of, mgv_of, i, carry):
            mi_ = m & (i < s.count)
            key, low = unpack_entry(heap.key.read(i, mi_))
            carry = visit(key, low, node_of, mgv_of, carry, mi_)
            return heap, node_of, mgv_of, i + 1, carry

        heap, node_of, mgv_of, _, carry = dr.while_loop(
            (s.heap, s.node_of, s.mgv_of, dr.zeros(mi.UInt32, n), carry),
            lambda heap, node_of, mgv_of, i, carry: m & (i < s.count), body, label=label)
        s.heap, s.node_of, s.mgv_of = heap, node_of, mgv_of
        return carry


class VplClamp:
    """VPL clamping (thesis 4.2.1): leaf VPLs stay in the heap with a key below every bound
    (:data:`CLAMP_KEY`, so never popped) and, once the cut is final, each one's contribution
    is capped at ``clamp`` × the lane's total. The stopping rule compares against the total
    *after* clamping the largest leaf VPL (``spike``): a 1/d² spike would otherwise inflate
    the estimate a hundredfold and let clusters through whose error is large against the
    clamped pixel."""

    def __init__(self, f: LightForest, clamp: float):
        self.f, self.clamp = f, clamp
        self.vpl_kinds = [k for k in f.kinds if k.is_vpl]
        self.on = clamp > 0 and bool(self.vpl_kinds)

    def entry(self, s: _State, node, leaf, bound, mgv, intensity, m):
        """(heap key, whether the node enters the heap) where ``m``; records the spike."""
        keep = m & (bound > 0)
        if not self.on:
            return bound, keep
        candidate = m & leaf & self.f.in_kinds(node, self.vpl_kinds) & dr.any(mgv > 0)
        s.spike = dr.select(candidate, dr.maximum(s.spike, mi.luminance(intensity * mgv)),
                            s.spike)
        return dr.select(candidate, CLAMP_KEY, bound), keep | candidate

    def total(self, s: _State, total):
        """The lane's total luminance as the stopping rule sees it."""
        if not self.on:
            return total
        return total - dr.maximum(s.spike - self.clamp * total, 0.0)

    def finish(self, store: CutStore, s: _State, active, n):
        """The estimate with every leaf VPL clamped against the same, unclamped total (the
        excess summed apart and subtracted once)."""
        f, clamp, L = self.f, self.clamp, s.L

        def visit(key, low, node_of, mgv_of, excess, m):
            leaf = m & (key == CLAMP_KEY)
            slot, node = store.words.slot(low), store.words.node(low, node_of, leaf)
            est = NodeRecord(f, node, leaf).intensity * mgv_of.read(slot, leaf)
            excess[leaf] = excess + clamp_excess(est, L, clamp)
            return excess

        return L - store.entries(s, "lightcuts_clamp", visit, dr.zeros(mi.Color3f, n), active)


class StoppingRule:
    """When a lane's cut is good enough (``criterion``):

    - ``"max"``: Walter et al.'s per-cluster rule, the largest bound below ``threshold ×
      L_current`` (then every other cluster is below too);
    - ``"rms"`` (default): the same, and the root-sum-square of the bounds of the clusters
      the lane counts (:meth:`counts`) below :data:`RMS_FACTOR` × ``threshold × L_current``.
      A pixel's error is the sum of its clusters' errors; they partly cancel, so it grows like
      the square root of their number, and the per-cluster rule alone lets it grow with the
      cut (VPLs, environment maps, glossy lobes, lights facing apart: docs/refinement.md).
      Under an environment map (no VPLs, no wide cones) a non-glossy lane takes the largest
      bound below :data:`ENV_SCALE` × ``threshold × L_current`` instead (less error per ray).

    A lane also stops when its cut reaches ``max_cut`` or no cluster is left to refine.
    ``per_lane``: glossy lobes make a lane count every cluster only where its own BSDF has one
    (:meth:`MaterialBound.glossy`), and environment directions take the scaled rule; without
    it (the product graph, whose lanes are not the material's) glossy lobes anywhere in the
    scene make every lane count every cluster, and environment directions count."""

    def __init__(self, f: LightForest, mat: MaterialBound, criterion: str, clamping: VplClamp,
                 threshold, max_cut: int, base, per_lane: bool = False):
        self.f, self.clamping, self.threshold, self.max_cut = f, clamping, threshold, max_cut
        ask = per_lane and mat.has_glossy and not f.wide_cones
        # ENV_SCALE 0: the root-sum-square rule on them too (benchmarks/stopping_rules.py).
        scaled = criterion == "rms" and per_lane and bool(_environment(f)) and ENV_SCALE > 0 \
            and not clamping.vpl_kinds and not f.wide_cones
        self.rms_kinds = [] if scaled else self.kinds(f, None if ask else mat, clamping.vpl_kinds)
        #: per lane, whether it counts every cluster (its BSDF is glossy), or None
        self.glossy = mat.glossy() if ask else None
        self.rms = criterion == "rms" and (bool(self.rms_kinds) or self.glossy is not None)
        #: the per-cluster limit's share of threshold × L (per lane), or None for 1
        self.scale = None
        if scaled:
            self.scale = ENV_SCALE if self.glossy is None else \
                dr.select(self.glossy, 1.0, ENV_SCALE)
        self.base_y = mi.Float(0.0) if base is None else mi.luminance(base)
        #: k of the root-sum-square limit (the product graph's rule sets its own)
        self.rms_factor = RMS_FACTOR

    @staticmethod
    def kinds(f: LightForest, mat: MaterialBound | None, vpl_kinds):
        """The light kinds whose clusters the ``"rms"`` rule sums on every lane: the VPLs, or
        every kind where a cluster's error can be most of its bound (wide cones; glossy lobes
        of ``mat``'s scene, where no lane is asked). Decided at trace time: the shipped diffuse
        scenes keep their kernels."""
        if f.wide_cones or (mat is not None and mat.has_glossy):
            return list(f.kinds)
        # An environment map's hundreds of directional clusters add up like VPLs.
        return vpl_kinds + _environment(f)

    def counts(self, node, m):
        """Whether the rule sums each lane's node's cluster: of a counted kind, or anywhere on a
        glossy lane."""
        inside = self.f.in_kinds(node, self.rms_kinds)
        if self.glossy is not None:
            inside |= self.glossy
        return m & inside

    def enter(self, s: _State, key, m):
        if self.rms:
            s.squares = _Squares.add(s.squares, key, 1, m)

    def leave(self, s: _State, key, m):
        if self.rms:
            s.squares = _Squares.add(s.squares, key, -1, m)

    def settle(self, store: CutStore, s: _State, m):
        """After a step: the running Σ E_C² made exact again where rounding may dominate it."""
        if self.rms:
            s.squares = _Squares.resum(s.squares, store, s, self.counts, m)

    def should_refine(self, s: _State, active):
        top, _ = unpack_entry(s.heap.key.read(0, s.count > 0))
        top = dr.select(s.count > 0, top, 0.0)
        limit = self.threshold * self.clamping.total(s, mi.luminance(s.L) + self.base_y)
        go = top > (limit if self.scale is None else self.scale * limit)
        if self.rms:
            # top > 0: a cut of clamping leaves only has nothing left to refine.
            go |= (top > 0) & _Squares.exceeds(s.squares, self.rms_factor * limit)
        return active & (s.count > 0) & (s.cut < self.max_cut) & go


def _environment(f: LightForest) -> list:
    """The forest's environment map, as its kind: a directional tree of more than one light."""
    return [k for k in f.kinds if k == Kind.DIRECTIONAL and f.trees[k].n_lights > 1]


# ----------------------------------------------------------------------------------------------
# The refinement itself


def _start(refiner: Refiner, store: CutStore, rule: StoppingRule, clamping: VplClamp,
           s: _State, active):
    """The cut starts as the roots of all trees (``forest.roots`` in the order of
    ``forest.kinds``), each evaluated with its own shadow ray."""
    f = refiner.forest
    for root in f.roots:
        node = dr.full(mi.UInt32, root, dr.width(active))
        mg, ray = refiner.evaluate(node, active)
        inten = NodeRecord(f, node, active).intensity
        trace = active & dr.any(mg * inten > 0)
        vis, traced = refiner.visibility(node, inten * mg, ray, trace)
        c = ShadowRays.apply(mg, vis)
        s.L += inten * c
        s.rays += dr.select(traced, 1, 0)
        leaf = f.is_leaf(node)
        b, keep = clamping.entry(s, node, leaf, refiner.inner_bound(node, active & ~leaf, inten),
                                 c, inten, active)
        if rule.rms:
            rule.enter(s, b, rule.counts(node, keep))
        store.push(s, node, b, c, keep)


def _step(refiner: Refiner, store: CutStore, rule: StoppingRule, clamping: VplClamp,
          s: _State, active):
    """One refinement step where ``s.go``: pops the worst cluster and replaces it by its two
    children. The child that shares the representative keeps the parent's M·G·V; only the
    other child is evaluated, with one shadow ray."""
    f, go = refiner.forest, s.go
    popped, slot, node = store.top(s, go)
    parent_mgv = s.mgv_of.read(slot, go)
    parent = NodeRecord(f, node, go)
    shared, other = parent.shared, parent.other
    rec_s, rec_o = NodeRecord(f, shared, go), NodeRecord(f, other, go)
    i_shared, i_other = rec_s.intensity, rec_o.intensity

    mg, ray = refiner.evaluate(other, go, rec_o.rep)
    trace = go & dr.any(mg * i_other > 0)
    vis, traced = refiner.visibility(other, i_other * mg, ray, trace)
    other_mgv = ShadowRays.apply(mg, vis)
    s.rays[traced] = s.rays + 1
    s.L[go] = s.L + i_shared * parent_mgv + i_other * other_mgv - parent.intensity * parent_mgv

    leaf_s, leaf_o = f.is_leaf(shared), f.is_leaf(other)
    b_shared, in_s = clamping.entry(
        s, shared, leaf_s, refiner.inner_bound(shared, go & ~leaf_s, i_shared, rec_s),
        parent_mgv, i_shared, go)
    b_other, in_o = clamping.entry(
        s, other, leaf_o, refiner.inner_bound(other, go & ~leaf_o, i_other, rec_o), other_mgv,
        i_other, go)
    if rule.rms:
        # Both children belong to the parent's tree, hence to its kind.
        m = rule.counts(node, go)
        rule.leave(s, popped, m)
        rule.enter(s, b_shared, m & in_s)
        rule.enter(s, b_other, m & in_o)
    # The re-sum and the clamping read the heap in array order, which reordering changes
    # (float rounding of their sums): reorder only where neither runs.
    store.replace_top(s, slot, (shared, b_shared, in_s, None), (other, b_other, in_o, other_mgv),
                      reorder=not (rule.rms or clamping.on), m=go)
    s.cut[go] = s.cut + 1
    rule.settle(store, s, go)


# ----------------------------------------------------------------------------------------------
# Heap words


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


class _Squares:
    """Σ E_C² over the clusters the ``rms`` rule sums, kept up to date as clusters enter and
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
    def resum(squares, store: CutStore, s: _State, counts, m):
        """The sum made exact over the heap's counted clusters where ``m`` and rounding may
        dominate it."""
        s2, added, n_inf = squares
        m = m & (s2 < _Squares.RESUM * added)

        def visit(key, low, node_of, mgv_of, total, mi_):
            go = mi_ & (key > 0) & dr.isfinite(key)
            go &= counts(store.words.node(low, node_of, go), go)
            total[go] = total + dr.square(mi.Float64(key))
            return total

        total = store.entries(s, "lightcuts_resum", visit, dr.zeros(mi.Float64, dr.width(m)), m)
        return dr.select(m, total, s2), dr.select(m, total, added), n_inf

    @staticmethod
    def exceeds(squares, limit):
        """Whether sqrt(Σ E_C²) > ``limit`` (any infinite bound exceeds every limit)."""
        s2, _, n_inf = squares
        return (n_inf > 0) | (s2 > dr.square(mi.Float64(limit)))

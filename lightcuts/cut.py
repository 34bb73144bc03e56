"""Lightcuts cut refinement, batched in lock-step (system.md §2 "Cut refinement",
"Batched refinement"; thesis 3.3, 4.1.3, 4.2.4).

Every lane (a camera sample's shading point) keeps its cut in a max-heap on the clusters'
error bounds, held in per-lane local memory (``dr.alloc_local``), and the whole batch refines
inside one symbolic ``dr.while_loop``: each iteration every unfinished lane pops its
worst cluster, re-uses the representative's M·G·V for the child that shares it and traces one
shadow ray — all lanes' rays in one ``scene.ray_test`` — for the other child. A lane stops when
its largest bound is below ``threshold × L_current`` (then every other cluster is below too),
when its cut reaches ``max_cut``, or when no cluster with a non-zero bound is left. Leaves are
exact and clusters with a zero bound contribute nothing, so neither enters the heap.

Kernels are specialised at trace time: only the light kinds of the scene's forest and the
glossy lobes of its materials are traced into them.
"""
from __future__ import annotations

import dataclasses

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
        bmin = dr.gather(mi.Point3f, f.bmin, node, inner)
        bmax = dr.gather(mi.Point3f, f.bmax, node, inner)
        kind = dr.gather(mi.UInt32, f.kind, node, inner) if len(f.kinds) > 1 else None
        axis = cone = None
        if any(k.has_axis for k in f.kinds):
            axis = dr.gather(mi.Vector3f, f.axis, node, inner)
            cone = dr.gather(mi.Float, f.cone_cos, node, inner)
        beam = dr.gather(mi.Float, f.beam, node, inner) if f.has_spot else None
        cutoff = dr.gather(mi.Float, f.cutoff, node, inner) if f.has_spot else None
        g, dmin, dmax = None, None, None
        for k in f.kinds:
            gk, (lo, hi) = geometric_bound(k, self.si.p, bmin, bmax, axis, cone, beam, cutoff,
                                           self.atten)
            if g is None:
                g, dmin, dmax = gk, lo, hi
            else:
                m = kind == int(k)
                g, dmin, dmax = dr.select(m, gk, g), dr.select(m, lo, dmin), dr.select(m, hi, dmax)
        mi_ = self.mat.bound(dmin, dmax) * dr.gather(mi.Color3f, f.intensity, node, inner)
        y = mi.luminance(mi_)
        # Lights that share one position and one axis have one M·G·V: the representative's
        # estimate of such a cluster is exact, its error bound 0 (spots may differ in angles).
        exact = dr.all(bmin == bmax)
        if cone is not None:
            exact &= cone >= 1.0
        if f.has_spot:
            exact &= kind != int(Kind.SPOT) if kind is not None else False
        # inf · 0 must read as 0 (nothing to refine), never NaN.
        return dr.select(inner & ~exact & (y > 0) & (g > 0), y * g, 0.0)

    def visible(self, ray, active):
        return active & ~self.scene.ray_test(ray, active)


def refine(refiner: Refiner, active, threshold, max_cut: int, base=None,
           clamp: float = 0.0) -> CutResult:
    """Refines every active lane's cut; ``threshold`` is per lane, ``base`` the radiance the
    lane already has (emission), which counts in the stopping criterion. With ``clamp`` > 0,
    leaf VPLs stay in the heap (with a key below every bound, so never popped) and after
    refinement each one's contribution is capped at ``clamp`` × the lane's total.

    With clamping, the stopping criterion compares against the total *after* clamping the
    largest leaf VPL: a 1/d² spike would otherwise inflate ``L_current`` a hundredfold and let
    clusters through whose error is large against the clamped pixel."""
    f = refiner.forest
    vpl_kinds = [k for k in f.kinds if k.is_vpl]
    clamp_vpls = clamp > 0 and bool(vpl_kinds)

    def entry(node, b, c, inten, m, spike):
        """(key, whether to keep the node in the heap, updated largest leaf-VPL luminance)."""
        keep = m & (b > 0)
        k = b
        if clamp_vpls:
            leaf = dr.gather(mi.UInt32, f.other, node, m) == INVALID
            kind = dr.gather(mi.UInt32, f.kind, node, m)
            vpl = kind == int(vpl_kinds[0])
            for other_kind in vpl_kinds[1:]:
                vpl |= kind == int(other_kind)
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
    base_y = mi.Float(0.0) if base is None else mi.luminance(base)

    # The cut starts as the roots of all trees.
    for root in f.roots:
        node = dr.full(mi.UInt32, root, n)
        mg, ray = refiner.evaluate(node, active)
        inten = dr.gather(mi.Color3f, f.intensity, node, active)
        trace = active & dr.any(mg * inten > 0)
        c = dr.select(refiner.visible(ray, trace), mg, 0.0)
        L += inten * c
        rays += dr.select(trace, 1, 0)
        b, keep, spike = entry(node, refiner.bound(node, active), c, inten, active, spike)
        heap = heap.sift_up((b, node, c), count, keep)
        count = dr.select(keep, count + 1, count)
    cut = dr.select(active, len(f.roots), 0) + dr.zeros(mi.UInt32, n)
    zero = dr.zeros(mi.UInt32, n)

    def should_refine(key, count, cut, L, spike):
        top = key.read(zero, count > 0)
        total = mi.luminance(L) + base_y
        if clamp_vpls:
            total -= dr.maximum(spike - clamp * total, 0.0)
        return active & (count > 0) & (cut < max_cut) & (top > threshold * total)

    def cond(key, val, pay, count, cut, L, rays, spike, go):
        return go

    def body(key, val, pay, count, cut, L, rays, spike, go):
        h = heap.with_locals(key, val, pay)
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
        other_mgv = dr.select(refiner.visible(ray, trace), mg, 0.0)
        rays[trace] = rays + 1
        L[go] = L + i_shared * parent_mgv + i_other * other_mgv - i_parent * parent_mgv

        b_shared, push_s, spike = entry(shared, refiner.bound(shared, go), parent_mgv, i_shared,
                                        go, spike)
        b_other, push_o, spike = entry(other, refiner.bound(other, go), other_mgv, i_other, go,
                                       spike)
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
        return (*h.locals(), count, cut, L, rays, spike,
                should_refine(h.key, count, cut, L, spike))

    key, val, pay, count, cut, L, rays, _, _ = dr.while_loop(
        (*heap.locals(), count, cut, L, rays, spike,
         should_refine(heap.key, count, cut, L, spike)), cond, body, label="lightcuts_refine")
    if clamp_vpls:
        L = _clamp_leaves(f, key, val, pay, count, L, clamp, active, n)
    # Float rounding of the running sum may leave a tiny negative value.
    return CutResult(dr.maximum(L, 0.0), cut, rays)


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

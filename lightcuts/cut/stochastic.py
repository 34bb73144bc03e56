"""Stochastic lightcuts: an unbiased many-light estimator on the light trees (Yuksel 2019, HPG,
"Stochastic Lightcuts").

Per shading point (a lane):

1. **Cut.** Starting from the roots of the forest's trees, the cut node of largest
   *importance* is split into its children until the cut holds ``cut_size`` nodes or only
   leaves are left (at most ``SPLIT_STEPS_PER_NODE × cut_size`` splits). The cut lives in a
   per-lane max-heap in local memory (:class:`lightcuts.cut.heap.Heap`), all lanes of a batch in
   one symbolic loop, on the same storage as Lightcuts' refinement: one packed word a node
   (importance above node id, :func:`lightcuts.cut.heap.pack_entry`), leafness from the node id;
   a split reads both children's bounds with one gather of the node's child-pair record
   (:func:`lightcuts.tree.forest.children`), as every level of the descent does. With fewer
   ``cut_size`` slots than trees the cut is one virtual node above the roots.
2. **Sampling.** In every cut node one light is drawn by the descent shared with
   ``light_tree_path`` (:func:`lightcuts.tree.descent.descend`): at each inner node the child
   is chosen with probability :func:`lightcuts.tree.descent.choice_probabilities` of the
   children's importances, with one number of the render's sampler per cut node, rescaled at
   every level.
3. **Estimate.** ``Σ_cut M·G·V·I(light) / p(light)``, ``p`` the product of the branch
   probabilities: one shadow ray per cut node, so a pixel never traces more than
   ``cut_size`` rays per sample, lit or shadowed.

Importance (:class:`Importance`) is the cluster's conservative bound M^bound·G^bound·I of
Lightcuts (:mod:`lightcuts.tree.geometric_bound`, :mod:`lightcuts.materials.bounds`),
luminance, *without* Lightcuts' zeros for leaves and single-position clusters: there it is an error bound, here an
estimate of the contribution. Where the material bounds do not cover a BSDF (``hair``,
``measured``, a user's Python plugin; :func:`lightcuts.materials.bounds.describe` refuses it), the
importance is G^bound·I alone (M taken as a constant, 1): any Mitsuba BSDF renders, the
sampling is just less well steered there.

Unbiasedness: the estimate's expectation is Σ M·G·V·I over every light whose probability is
positive. Both bounds are conservative, so a child of zero importance holds no light with a
non-zero M·G·I and may get probability 0; every other child gets at least ``FLOOR / k`` of a
split among k (the floor goes to the children of positive importance alone:
:func:`lightcuts.tree.descent.positive_shares`), whatever the floating-point ratio of the
importances (an infinite importance —
the shading point inside a cluster's box — or a ratio that underflows), so the estimator is
unbiased for the light set: its mean is ``linear``'s sum (tests/test_stochastic_lightcuts.py).
VPL clamping is not: a cap relative to the pixel's total cannot be applied to a sample
without knowing that total, so the integrator refuses ``clamp`` > 0.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.cut.heap import Heap, pack_entry, unpack_entry
from lightcuts.cut.refine import HEAP_ARITY
from lightcuts.lights.evaluate import Attenuation, sample_any
from lightcuts.lights.visibility import ShadowRays
from lightcuts.materials.bounds import MaterialTable
from lightcuts.tree.cluster import ClusterGeometry
from lightcuts.tree.descent import choice_probabilities, descend
from lightcuts.tree.forest import LightForest, NodeRecord, children, representative

#: Share of every split handed out uniformly among the children of non-zero importance (the
#: rest ∝ importance). It keeps every probability of a child that can contribute ≥ FLOOR/2,
#: whatever the rounding of the importances. Measured (cut_size 16, 16², 4 spp, 16 seeds) on
#: the Cornell box and on a scene with point, spot, directional, area and envmap lights: the
#: summed per-pixel variance changes by ≤ 4% between 0.005 and 0.05; 0.2 costs 2.1× / 1.2×.
FLOOR = 0.02
#: Heap key of a leaf in the cut: below every inner node's importance, so never split.
LEAF_KEY = -1.0
#: Bound on the cut loop: a split that drops a child of zero importance does not grow the
#: cut, so splits can outnumber cut nodes; a lane whose cut stops there just has fewer nodes.
SPLIT_STEPS_PER_NODE = 4


class ImportanceTable:
    """What the importance needs of a scene and its light forest, found once: the material
    bounds of the BSDFs that Lightcuts can bound, and which BSDFs (by registry id) those are
    (the others get the geometric importance alone); the forest's :func:`shared_orientation`."""

    def __init__(self, scene, forest: LightForest | None = None):
        self.materials = MaterialTable(scene, skip_unbounded=True)
        self.orientation = shared_orientation(forest) if forest is not None else None

    def at(self, si, bsdf, active):
        """(MaterialBound or None, per-lane Bool: the lane's BSDF has a material bound)."""
        m = self.materials
        if not m.any_bounded:
            return None, mi.Bool(False)
        if m.all_bounded:
            return m.at(si, bsdf, active), mi.Bool(True)
        idx = dr.reinterpret_array(mi.UInt32, bsdf)
        known = active & dr.gather(mi.Bool, m.bounded, idx, active)
        return m.at(si, bsdf, known), known


def shared_orientation(forest: LightForest):
    """The one axis of every node of the forest's trees with a cone, where each of their cones
    is that single direction (cos 1: lights on one plane, or parallel ones), else None."""
    c = forest.columns
    rows = [slice(lo, hi) for k, lo, hi in forest.kind_ranges if k.has_axis]
    if not rows:
        return None
    axes = np.concatenate([c["axis"][r] for r in rows])
    cos = np.concatenate([c["cos"][r] for r in rows])
    if (cos != 1.0).any() or (axes != axes[0]).any():
        return None
    return tuple(float(a) for a in axes[0])


class Importance:
    """Luminance of M^bound·G^bound·I of a node's cluster at each lane's shading point: 0
    only where no light of the cluster can contribute, +inf where the point is inside the
    cluster's box. Where every cone of the forest is one direction
    (:func:`shared_orientation`), that constant stands for the records' cones: the same
    bound to the bit, without building each node's axis frame and widening by a zero angle
    (in the kernel the frame and the widening fold into constants)."""

    def __init__(self, forest: LightForest, table: ImportanceTable, si, bsdf, active,
                 atten: Attenuation):
        self.forest, self.si, self.atten = forest, si, atten
        self.mat, self.known = table.at(si, bsdf, active)
        axis = table.orientation
        self.cone = None if axis is None else (mi.Frame3f(mi.Vector3f(*axis)), mi.Float(1.0))

    def __call__(self, node, active, record=None):
        c = ClusterGeometry(self.forest, self.si.p, node, active, self.atten, record=record,
                            cone=self.cone)
        y = mi.luminance(c.intensity)
        if self.mat is not None:
            y = dr.select(self.known, mi.luminance(self.mat.bound(c.dmin, c.dmax) * c.intensity),
                          y)
        g = c.g
        # inf · 0 (a point inside a box that the material sees nothing of) must read as 0.
        return dr.select(active & (y > 0) & (g > 0), y * g, 0.0)


class StochasticCut:
    """One estimate of the reflected radiance per lane (module doc)."""

    def __init__(self, shadow: ShadowRays, forest: LightForest, table: ImportanceTable, si,
                 bsdf, active, sampler, atten: Attenuation = Attenuation()):
        self.shadow, self.forest, self.si, self.bsdf = shadow, forest, si, bsdf
        self.active, self.sampler, self.atten = active, sampler, atten
        self.importance = Importance(forest, table, si, bsdf, active, atten)
        self.ctx = mi.BSDFContext()

    def estimate(self, cut_size: int):
        """(L, cut nodes, shadow rays) per lane."""
        if cut_size < len(self.forest.roots):
            return self._estimate_over_roots()
        key, count = self.select_cut(cut_size)
        return self._estimate_cut(key, count)

    # -- cut selection ------------------------------------------------------------------------
    def select_cut(self, cut_size: int):
        """(heap words, count): each lane's cut as packed (importance, node) words, leaves
        keyed LEAF_KEY."""
        f, active, n = self.forest, self.active, dr.width(self.active)
        heap = Heap.alloc(cut_size, payload=None, arity=HEAP_ARITY, key=mi.UInt64, value=None)
        count = dr.zeros(mi.UInt32, n)
        for root in f.roots:
            node = dr.full(mi.UInt32, root, n)
            k, keep = self._entry(node, active, NodeRecord(f, node, active))
            heap = heap.sift_up((pack_entry(k, node),), count, keep)
            count = dr.select(keep, count + 1, count)
        max_steps = SPLIT_STEPS_PER_NODE * cut_size

        def should_split(key, count, steps):
            top, _ = unpack_entry(key.read(0, count > 0))
            return active & (count > 0) & (count < cut_size) & (steps < max_steps) & (top > 0)

        def body(key, count, steps, go):
            h = heap.with_locals(key)
            _, node = unpack_entry(key.read(0, go))
            ca, cb = children(f, node, go)
            a, b = ca.id, cb.id
            ka, push_a = self._entry(a, go, ca)
            kb, push_b = self._entry(b, go, cb)
            # As in lightcuts.cut.refine: the first child takes the root's place (sift-down),
            # a second one is pushed; with none, the last entry takes the root's place.
            none = go & ~push_a & ~push_b
            last, = h.read(count - 1, none)
            count[none] = count - 1
            first = dr.select(none, last, dr.select(push_a, pack_entry(ka, a), pack_entry(kb, b)))
            h = h.sift_down((first,), count, go & (count > 0))
            both = push_a & push_b
            h = h.sift_up((pack_entry(kb, b),), count, both)
            count[both] = count + 1
            steps = steps + 1
            return (*h.locals(), count, steps, should_split(h.key, count, steps))

        steps = dr.zeros(mi.UInt32, n)
        key, count, _, _ = dr.while_loop(
            (*heap.locals(), count, steps, should_split(heap.key, count, steps)),
            lambda *state: state[-1], body, label="stochastic_cut")
        return key, count

    def _entry(self, node, m, record):
        """(heap key, whether the node enters the cut): a node of zero importance holds no
        light that can contribute and is left out."""
        w = self.importance(node, m, record)
        return dr.select(self.forest.is_leaf(node), LEAF_KEY, w), m & (w > 0)

    # -- sampling -------------------------------------------------------------------------------
    def _estimate_cut(self, key, count):
        n = dr.width(self.active)

        def cond(sampler, key, i, L, rays):
            return self.active & (i < count)

        def body(sampler, key, i, L, rays):
            m = self.active & (i < count)
            _, node = unpack_entry(key.read(i, m))
            c, traced = self._sample_node(node, dr.full(mi.Float, 1.0, n), sampler.next_1d(m), m)
            L[m] = L + c
            rays[traced] = rays + 1
            return sampler, key, i + 1, L, rays

        _, _, _, L, rays = dr.while_loop(
            (self.sampler, key, dr.zeros(mi.UInt32, n), dr.zeros(mi.Color3f, n),
             dr.zeros(mi.UInt32, n)), cond, body, label="stochastic_sample")
        return L, dr.select(self.active, count, 0), rays

    def _estimate_over_roots(self):
        """The cut is one virtual node above the roots: a tree is drawn first, with the number
        that then descends it (rescaled within the tree's share)."""
        f, n = self.forest, dr.width(self.active)
        roots = [dr.full(mi.UInt32, r, n) for r in f.roots]
        probs = choice_probabilities([self.importance(r, self.active) for r in roots], FLOOR)
        u = self.sampler.next_1d(self.active)
        node, p, below = roots[-1], probs[-1], mi.Float(0.0)
        start, width = mi.Float(0.0), mi.Float(0.0)
        for r, q in zip(roots[:-1], probs[:-1]):
            pick = (u >= below) & (u < below + q)
            node, p = dr.select(pick, r, node), dr.select(pick, q, p)
            start, width = dr.select(pick, below, start), dr.select(pick, q, width)
            below += q
        # The last tree takes what rounding leaves above the cumulative sum.
        last = u >= below
        start, width = dr.select(last, below, start), dr.select(last, 1.0 - below, width)
        u = dr.clip((u - start) / width, 0.0, dr.one_minus_epsilon(mi.Float))
        c, traced = self._sample_node(node, p, u, self.active & (p > 0))
        return c, dr.select(self.active, 1, 0) + dr.zeros(mi.UInt32, n), \
            dr.select(traced, 1, 0) + dr.zeros(mi.UInt32, n)

    def _sample_node(self, node, p, u, m):
        """(M·G·V·I / p of one light drawn below ``node`` with the uniform number ``u``,
        whether a shadow ray was traced); ``p`` is the probability of having reached
        ``node``."""
        f = self.forest

        def step(node, g):
            ca, cb = children(f, node, g)
            pa, _ = choice_probabilities([self.importance(ca.id, g, ca),
                                          self.importance(cb.id, g, cb)], FLOOR)
            return ca.id, cb.id, pa

        leaf, q, _, _ = descend(node, u, m, step, lambda node: ~f.is_leaf(node))
        p = p * q
        light = representative(f, leaf, m)
        s = sample_any(f.lights, light, self.si, m, self.atten)
        fval = self.bsdf.eval(self.ctx, self.si, self.si.to_local(s.wo), m)
        c = dr.select(m & (p > 0), fval * s.g * s.intensity / p, 0.0)
        trace = m & dr.any(c > 0)
        return ShadowRays.apply(c, self.shadow(s.ray, trace)), trace

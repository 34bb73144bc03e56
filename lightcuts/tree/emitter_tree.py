"""A light tree over a scene's Mitsuba emitters, for next-event estimation in a path tracer.

Implements the light-tree NEE of light-tree next-event estimation (pbrt-v4's
BVHLightSampler, Cycles' light tree) on the engine's light-tree builder (:mod:`lightcuts.tree.builder`):

- **Leaves** are the scene's finite emitters themselves (one leaf per Mitsuba emitter: an
  emitter mesh is *not* split into triangles, because Mitsuba samples a mesh emitter as a whole
  and offers no per-triangle ``sample_direction``/``pdf_direction``). A leaf stores the
  emitter's bounding box, its power Φ (area lights: π · area · mean radiance on a uv grid;
  others: the mean weight of ``emitter.sample_ray``, whose expectation is the emitted flux;
  it only steers sampling, so it is chosen cheap to trace — see :func:`_powers`) and its
  emission cone (axis w, spread θ_o of the normals or
  spot axis, falloff θ_e beyond it: π/2 for area lights, the cutoff for spot lights).
- **Inner nodes** come from :func:`lightcuts.tree.builder.build_tree` (the engine's one
  builder, PLOC) fed with the very bounds sampling uses: each leaf's box, power, normal cone
  (axis, half-angle θ_o) and falloff θ_e, clustered by the builder's ``cost="pbrt"``
  metric Φ · L² · M_Ω(θ_o, θ_e) / 4π — extent times pbrt-v4's orientation measure (its split
  cost has the box's surface area where this has the squared diagonal) — which groups lamps
  that are near *and* face alike. (The additive Lightcuts term c² (1 − cos β)² with c = scene
  diagonal / 16 was measured 18% worse in relMSE on scenes/stress/many_lamps.xml, whose
  sphere lamps all add the constant 4c² that swamps their distances.) Node bounds are the
  builder's (boxes and cones rounded outwards to float32), Φ summed, θ_e the largest.
- **Node records**: per inner node one child-pair record of the engine's one node layout
  (:mod:`lightcuts.tree.node_record`, the forest's too): per child its box, cone (axis,
  cos θ_o, sin θ_o), power Φ, cos θ_e, id and share of the node's emitters (the ``mix``
  term), and the node's parent, read with one packet gather per level of the descent and of
  the walk up. As pbrt-v4 keeps a box and a cone per node and derives the bounding sphere in
  ``Importance``, the sphere (centre, radius) is derived from the box at every level. Where
  every emitter shines every way (point lights, spheres: θ_o = π, so cos θ' = 1) the cone
  term is left out.
- **Importance** of a node at a shading point x with normal n is pbrt-v4's
  ``LightBounds::Importance``: Φ · cos θ' · cos θ_i' / d², θ' = max(0, θ_w − θ_o − θ_b), zero
  beyond θ_e; d² is clamped below by the squared radius of the node's bounding sphere (so a
  point inside gets a finite value). |cos θ_i| where the BSDF transmits; for a BSDF without
  transmission (``one_sided``) the signed cos θ_i towards the side si.wi comes from, so that
  clusters wholly behind the surface get nothing.
- **Sampling** descends from the root by the descent stochastic lightcuts uses too
  (:mod:`lightcuts.tree.descent`), going left with probability
  p_L = (1 − mix) · I_L / (I_L + I_R) + mix · n_L / (n_L + n_R) (n: emitters below a child),
  re-using the one uniform number by rescaling. The ``mix`` term is a floor: every emitter has
  a nonzero probability wherever it could contribute, even where the importance (a bound built
  from approximate cones, e.g. of a curved mesh's shading normals) says zero; ``mix = 1`` is
  Mitsuba's uniform emitter choice. Where both children have zero importance the split follows
  the counts.
- **Infinite emitters** (``envmap``, ``constant``, ``directional``) are not in the tree: each
  is chosen with probability 1 / (n_infinite + 1) and the tree with the rest (pbrt-v4's split:
  the tree counts as one light).
- **The probability of a given emitter** (for MIS, when a BSDF sample hits an emitter) walks
  from the emitter's leaf up to the root through the pair records' parent ids, multiplying the
  same per-node p_L / 1 − p_L that sampling used (:meth:`LightTreeSampler.pmf`,
  :func:`lightcuts.tree.descent.path_probability`); the product
  is the same as the descent's up to float rounding (the factors come in the other order).
- **Adaptive splitting** (``split`` > 0; after Conty Estevez & Kulla 2018, simplified to one
  split): :meth:`LightTreeSampler.sample_split` stops the descent at the first node whose two
  children both have probability ≥ ``split`` and samples one emitter below each child; each
  sample's probability leaves that node's factor out (the walk up divides it out again), so
  each emitter is reached by at most one of the two and the sum of both estimates is
  unbiased. Off by default: on the many-lamps street it lowered relMSE by 10–25% at equal spp
  but cost as much or more in frame time (benchmarks/light_tree_path.py).

The selected emitter is sampled by Mitsuba itself (``emitter.sample_direction`` through an
``EmitterPtr`` gathered from ``scene.emitters_dr()``), so the estimate is unbiased for the
scene's emitters, not for a point-light approximation.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats, uints
from lightcuts.tree.builder import build_tree, reduce_up
from lightcuts.tree.descent import choice_probabilities, descend, path_probability
from lightcuts.tree.node_record import (AXIS, BMAX, BMIN, COS, COS_E, HALF, P_ID, PAIR, PHI,
                                        SHARE, SIN_O, UP, node_rows, pair_records)

#: Samples of ``emitter.sample_ray`` per non-area emitter for its power (only steers sampling).
RAY_SAMPLES = 1024
#: Side of the uv grid on which an area emitter's mean radiance is taken for its power.
UV_GRID = 8
#: Widening (radians) of a measured normal cone: covers float rounding of the normals.
_CONE_SLACK = 1e-4
_NONE = 0xFFFFFFFF
#: Cap of one node's importance: the sum of two stays far from float32's overflow.
_MAX_IMPORTANCE = 1e30
#: Floor of the squared distance in the importance (a point light's own position stays finite).
_MIN_DIST2 = 1e-30


class LightTreeSampler:
    """Emitter selection through a light tree at a shading point (see module doc).

    ``mix`` in [0, 1] is the share of the uniform choice mixed in at every node."""

    def __init__(self, scene: mi.Scene, mix: float = 0.01, split: float = 0.0):
        if not (0.0 <= mix <= 1.0):
            raise ValueError(f"light tree: mix = {mix!r} is invalid; allowed: [0, 1]")
        if not (0.0 <= split <= 0.5):
            raise ValueError(f"light tree: split = {split!r} is invalid; allowed: [0, 0.5]")
        self.mix = float(mix)
        self.split = float(split)
        ids = np.array(dr.reinterpret_array(mi.UInt32, scene.emitters_dr()), np.int64)
        emitters = _in_dr_order(scene, ids)
        self.n_emitters = len(emitters)
        infinite = [i for i, e in enumerate(emitters)
                    if mi.has_flag(e.flags(), mi.EmitterFlags.Infinite)]
        finite = [i for i in range(len(emitters)) if i not in set(infinite)]
        self.n_infinite, self.n_finite = len(infinite), len(finite)
        self.p_infinite = 0.0 if not infinite else \
            (1.0 if not finite else len(infinite) / (len(infinite) + 1.0))
        # Registry id of an EmitterPtr -> its index in scene.emitters_dr() (ids of hits).
        lut = np.full(int(ids.max(initial=0)) + 1, _NONE, np.uint32)
        lut[ids] = np.arange(len(ids), dtype=np.uint32)
        self._id_to_index = mi.UInt32(lut)
        self._infinite = mi.UInt32(np.array(infinite, np.uint32))
        leaf_of = np.full(len(emitters), _NONE, np.uint32)
        leaf_of[finite] = np.arange(len(finite), dtype=np.uint32)
        self._leaf_of = mi.UInt32(leaf_of)
        self._finite = mi.UInt32(np.array(finite, np.uint32))
        self.depth, self._cones = 0, True
        if finite:
            self._build(scene, emitters, finite)

    def device_state(self):
        """Everything of the tree that a traced kernel reads: its device arrays and the Python
        numbers baked into the kernels (a frozen render takes it as an input, so that a replay
        reads this tree's arrays and a tree with other numbers records anew)."""
        arrays = tuple(getattr(self, k) for k in ("_record", "_leaf_parent", "_id_to_index",
                                                  "_infinite", "_leaf_of", "_finite")
                       if hasattr(self, k) and dr.width(getattr(self, k)))  # none empty
        numbers = (self.n_emitters, self.n_infinite, self.n_finite, self.p_infinite,
                   self.mix, self.split, self._cones, getattr(self, "root", -1),
                   getattr(self, "_n_leaves", 0))
        return arrays, numbers

    # -- build (host) ---------------------------------------------------------------------
    def _build(self, scene, emitters, finite):
        leaves = [_leaf_bounds(emitters[i]) for i in finite]
        lo = np.array([b[0] for b in leaves])
        hi = np.array([b[1] for b in leaves])
        axis = np.array([b[2] for b in leaves])
        angle = np.array([b[3] for b in leaves])
        cos_e = np.array([b[4] for b in leaves])
        power = _powers(scene, emitters, finite)
        # One builder for the engine: the leaves enter with their own boxes, normal cones and
        # falloff angles, with the builder's pbrt-v4 cost I · L² · M_Ω(θ_o, θ_e) / 4π, so
        # that clusters are near *and* face alike, and omnidirectional lamps (spheres, points)
        # merge by I · L² alone. The node bounds are the builder's (rounded outwards).
        tree = build_tree(0.5 * (lo + hi), np.repeat(power[:, None] / 3.0, 3, 1), axis,
                          cone_angles=angle, bounds=(lo, hi), cost="pbrt",
                          falloff_angles=np.arccos(np.clip(cos_e, -1.0, 1.0)))
        self.tree = tree
        self.depth, self.root, n = tree.depth, int(tree.root), len(finite)
        self._n_leaves = n
        phi = reduce_up(tree, power, np.add)
        count = reduce_up(tree, np.ones(n), np.add)
        cos_e = reduce_up(tree, cos_e, np.minimum)
        #: host copies of every node's bounds (leaves, then inner nodes), for tests
        self.node_bounds = dict(lo=tree.bbox_min, hi=tree.bbox_max, axis=tree.cone_axis,
                                cos_o=tree.cone_cos, cos_e=cos_e, phi=phi, count=count)
        self._record = floats(pair_records(_node_rows(tree, phi, count, cos_e),
                                           tree.left[n:], tree.right[n:]))
        # θ_o = π everywhere: cos θ' = 1 and the θ_e test passes, the cone term is exactly 1
        self._cones = bool(np.any(tree.cone_cos > -1.0) or np.any(cos_e >= 1.0))
        parent = np.where(tree.parent[:n] < 0, self.root, tree.parent[:n])
        self._leaf_parent = uints(parent)
        dr.eval(self._record, self._leaf_parent)

    # -- per node (device) ------------------------------------------------------------------
    def _pair(self, node, active):
        """The child-pair record of inner ``node`` (one packet gather, see
        :func:`_node_rows`)."""
        return dr.gather(mi.ArrayXf, self._record, node - self._n_leaves, active,
                         shape=(PAIR, dr.width(node)))

    def _p_left(self, v, x, n):
        """Probability of going to the left child of the node whose pair record is v; n is a
        receiver (normal, one-sided flag), see :func:`_receiver`. The floor ``mix`` goes to
        every emitter below the node (:mod:`lightcuts.tree.descent`)."""
        share = v[SHARE]
        # importances are capped at _MAX_IMPORTANCE: their sum cannot overflow
        pl, _ = choice_probabilities([_importance(v, c, x, n, self._cones) for c in (0, HALF)],
                                     self.mix, [share, 1.0 - share], bounded=True)
        return pl

    # -- selection ---------------------------------------------------------------------------
    def _splits(self, pl):
        """Whether a node whose left-child probability is pl splits (see :meth:`sample_split`)."""
        return dr.minimum(pl, 1.0 - pl) >= self.split

    def _descend(self, x, n, u, active, start=None, to_split=False):
        """(leaf, its probability, u rescaled within the leaf's share) chosen by the shared
        descent (:func:`lightcuts.tree.descent.descend`) from ``start`` (default: the root)
        with the uniform number u: per level one packet gather of the node's pair record, the
        two children's importance. ``to_split``: stop instead at the first node that splits
        (returned with the probability of reaching it, and a flag)."""
        node = dr.full(mi.UInt32, self.root, dr.width(u)) if start is None else mi.UInt32(start)
        if self._n_leaves == 1:  # the root is the only leaf: no loop
            return node, dr.full(mi.Float, 1.0, dr.width(u)), u, dr.zeros(mi.Bool, dr.width(u))

        def step(node, m):
            v = self._pair(node, m)
            return (dr.reinterpret_array(mi.UInt32, v[P_ID]),
                    dr.reinterpret_array(mi.UInt32, v[HALF + P_ID]), self._p_left(v, x, n))

        return descend(node, u, active, step, lambda node: node >= self._n_leaves,
                       self._splits if to_split else None)

    def _leaf_pmf(self, leaf, x, n, active):
        """Probability that the descent at x ends in ``leaf``: the shared walk up to the root
        (:func:`lightcuts.tree.descent.path_probability`), one pair record per level (it holds
        the parent's own parent too); with splitting, the factor of the topmost ancestor that
        splits is left out, as sampling leaves it out (:meth:`sample_split`)."""
        valid = mi.Bool(active)
        if self._n_leaves == 1:  # the root is the only leaf: no loop
            return dr.select(valid, 1.0, 0.0)
        parent = dr.gather(mi.UInt32, self._leaf_parent, leaf, valid)

        def step_up(parent, m):
            v = self._pair(parent, m)
            return (dr.reinterpret_array(mi.UInt32, v[P_ID]), self._p_left(v, x, n),
                    dr.reinterpret_array(mi.UInt32, v[UP]))

        prob = path_probability(leaf, parent, self.root, valid, step_up,
                                self._splits if self.split > 0 else None)
        return dr.select(valid, prob, 0.0)

    def _pick_infinite(self, u, active, index, prob):
        """Where u falls in the infinite emitters' share, writes the one chosen (uniformly)
        into ``index`` and its probability into ``prob``; returns (the lanes left to the tree,
        u rescaled within its part: the chosen emitter's, or the tree's)."""
        if not self.n_infinite:
            return active, u
        pick = active & (u < self.p_infinite)
        scaled = u / self.p_infinite * self.n_infinite
        k = dr.minimum(mi.UInt32(scaled), self.n_infinite - 1)
        index[pick] = dr.gather(mi.UInt32, self._infinite, k, pick)
        prob[pick] = self.p_infinite / self.n_infinite
        tree_u = (u - self.p_infinite) / (1.0 - self.p_infinite) if self.n_finite else u
        u = dr.select(pick, scaled - mi.Float(k), tree_u)
        return active & ~pick, dr.clip(u, 0.0, dr.one_minus_epsilon(mi.Float))

    def sample(self, x, n, u, active=True, one_sided=False):
        """(index into ``scene.emitters_dr()`` chosen at x (normal n) with the uniform number
        u, the probability of that choice (0 where nothing was chosen), u rescaled within the
        choice: uniform again, for the emitter's own sample, as Mitsuba's
        ``Scene::sample_emitter`` re-uses its number). ``one_sided`` (per lane): the surface
        at x only reflects, on the side n points to, so emitters wholly behind it get no
        importance (else |cos| counts both sides)."""
        n = _receiver(n, one_sided)
        active, u = mi.Bool(active), mi.Float(u)  # a copy: the caller's u stays as it was
        index = dr.full(mi.UInt32, _NONE, dr.width(u))
        prob = dr.zeros(mi.Float, dr.width(u))
        active, u = self._pick_infinite(u, active, index, prob)
        if self.n_finite:
            leaf, p, u_leaf, _ = self._descend(x, n, u, active)
            index[active] = dr.gather(mi.UInt32, self._finite, leaf, active)
            prob[active] = (1.0 - self.p_infinite) * p
            u[active] = u_leaf
        return index, prob, u

    def sample_split(self, x, n, u, u_b, active=True, one_sided=False):
        """Adaptive tree splitting (after Conty Estevez & Kulla 2018), at most one split: the
        descent from the root with u stops at the first node whose two children both have
        probability ≥ ``split`` — where the choice between them is uncertain — and samples
        one emitter below *each* child (below the first with u, which the split node did not
        spend, below the second with u_b; no further splits), else goes on to a leaf as
        :meth:`sample` does. Returns (index_a, prob_a, u_a, index_b, prob_b, u_b), each u
        rescaled within its choice as in :meth:`sample`: the second choice has prob 0 where
        nothing split. Each probability leaves the split node's factor out, so that each
        sample weighted by 1 / its probability is unbiased and the two add up to the
        estimate; :meth:`pmf` gives the same probabilities."""
        def nothing():
            return dr.full(mi.UInt32, _NONE, dr.width(u)), dr.zeros(mi.Float, dr.width(u))
        if not (self.n_finite and self.split > 0):
            return (*self.sample(x, n, u, active, one_sided), *nothing(), u_b)
        n = _receiver(n, one_sided)
        active, u = mi.Bool(active), mi.Float(u)  # a copy: the caller's u stays as it was
        (index, prob), (index_b, prob_b) = nothing(), nothing()
        active, u = self._pick_infinite(u, active, index, prob)
        node, p, u, split = self._descend(x, n, u, active, to_split=True)
        split &= active
        v = self._pair(node, split)
        start_a = dr.select(split, dr.reinterpret_array(mi.UInt32, v[P_ID]), node)
        start_b = dr.reinterpret_array(mi.UInt32, v[HALF + P_ID])
        leaf_a, p_a, u_a, _ = self._descend(x, n, u, active, start_a)
        leaf_b, p_b, u_b, _ = self._descend(x, n, u_b, split, start_b)
        scale = (1.0 - self.p_infinite) * p
        index[active] = dr.gather(mi.UInt32, self._finite, leaf_a, active)
        prob[active] = scale * p_a
        u[active] = u_a
        index_b[split] = dr.gather(mi.UInt32, self._finite, leaf_b, split)
        prob_b[split] = scale * p_b
        return index, prob, u, index_b, prob_b, u_b

    def pmf(self, x, n, index, active=True, one_sided=False):
        """Probability that :meth:`sample` at x picks emitter ``index`` (0 for _NONE); with
        ``split`` > 0, that one of :meth:`sample_split`'s two choices is ``index`` (each
        emitter is reachable by only one of them)."""
        active = mi.Bool(active) & (index < self.n_emitters)
        prob = dr.zeros(mi.Float, dr.width(index))
        if self.n_infinite:
            inf = active & (dr.gather(mi.UInt32, self._leaf_of, index, active) == _NONE)
            prob[inf] = self.p_infinite / self.n_infinite
        if self.n_finite:
            leaf = dr.gather(mi.UInt32, self._leaf_of, index, active)
            fin = active & (leaf != _NONE)
            prob[fin] = (1.0 - self.p_infinite) * self._leaf_pmf(
                leaf, x, _receiver(n, one_sided), fin)
        return prob

    def emitter_index(self, emitter):
        """Index into ``scene.emitters_dr()`` of an ``EmitterPtr`` (_NONE for null)."""
        ids = dr.reinterpret_array(mi.UInt32, emitter)
        ok = ids < dr.width(self._id_to_index)
        return dr.select(ok, dr.gather(mi.UInt32, self._id_to_index, ids, ok), _NONE)

    # -- what the path tracer calls -------------------------------------------------------
    def sample_emitter_direction(self, scene, si, sample, active, one_sided=False):
        """Like ``scene.sample_emitter_direction(si, sample, True, active)`` with the emitter
        chosen through the tree by ``sample.x``, which, rescaled within the choice, then
        serves the emitter's sample, as Mitsuba re-uses it (one 2D sample dimension: a
        stratified sampler's strata cover the choice and the point on the emitter together):
        (DirectionSample3f with the pdf including the choice, emitter radiance / pdf,
        visibility tested). ``one_sided``: si's BSDF only reflects (no transmission), so only
        emitters on si.wi's side matter."""
        sample = mi.Point2f(sample)
        if not self.n_emitters:
            return dr.zeros(mi.DirectionSample3f, dr.width(sample.x)), \
                dr.zeros(mi.Spectrum, dr.width(sample.x))
        index, prob, sample.x = self.sample(si.p, facing_normal(si), sample.x, active,
                                            one_sided)
        return self.sample_emitter_direction_of(scene, si, index, prob, sample, active)

    def sample_emitter_direction_of(self, scene, si, index, prob, sample, active):
        """:meth:`sample_emitter_direction` for emitter ``index`` chosen with probability
        ``prob`` (nothing where prob is 0)."""
        if not self.n_emitters:
            return dr.zeros(mi.DirectionSample3f, dr.width(prob)), \
                dr.zeros(mi.Spectrum, dr.width(prob))
        active = active & (prob > 0)
        emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), index, active)
        ds, weight = emitter.sample_direction(si, sample, active)
        active &= ds.pdf != 0
        occluded = scene.ray_test(si.spawn_ray_to(ds.p), active)
        weight = dr.select(active & ~occluded, weight / prob, 0.0)
        ds.pdf = dr.select(active, ds.pdf * prob, 0.0)
        return ds, weight

    def pdf_emitter_direction(self, si, ds, active, one_sided=False):
        """Like ``scene.pdf_emitter_direction(si, ds, active)`` for the tree's choice at si
        (``one_sided`` as it was when sampling there)."""
        index = self.emitter_index(ds.emitter)
        prob = self.pmf(si.p, facing_normal(si), index, active, one_sided)
        return dr.select(prob > 0, prob * ds.emitter.pdf_direction(si, ds, active & (prob > 0)),
                         0.0)


def facing_normal(si):
    """si's shading normal turned to the side si.wi (local) comes from: the side a BSDF
    without transmission reflects on."""
    return dr.mulsign(si.sh_frame.n, si.wi.z)


def _in_dr_order(scene, ids):
    """The scene's emitter objects in the order of ``scene.emitters_dr()`` (the indices that
    ``sample`` returns), matched by their registry ids."""
    by_id = {int(dr.reinterpret_array(mi.UInt32, mi.EmitterPtr(e))[0]): e
             for e in scene.emitters()}
    return [by_id[int(i)] for i in ids]


def _node_rows(tree, phi, count, cos_e) -> np.ndarray:
    """Every node's half of a child-pair record (:func:`lightcuts.tree.node_record.node_rows`):
    its box and cone as the builder rounded them, Φ, sin θ_o, cos θ_e, its id, its share of
    its parent's emitters and its parent's parent (the root's parent counts as the root).
    Inner node n + k's record is then row k of the children's rows side by side."""
    n = tree.n_lights
    parent = np.where(tree.parent < 0, tree.root, tree.parent)
    cos_o = tree.cone_cos.astype(np.float64)
    columns = dict(bmin=tree.bbox_min, bmax=tree.bbox_max, axis=tree.cone_axis,
                   cos=tree.cone_cos)
    return node_rows(columns, HALF, {
        PHI: np.minimum(phi, np.finfo(np.float32).max), SHARE: count / count[parent],
        SIN_O: np.sqrt(np.maximum(1.0 - cos_o * cos_o, 0.0)), COS_E: cos_e,
        P_ID: np.arange(2 * n - 1, dtype=np.uint32), UP: parent[parent].astype(np.uint32)})


def _importance(v, base, x, n, cones=True):
    """pbrt-v4's LightBounds::Importance at point x with normal n of the child whose half of
    the pair record v starts at ``base`` (0 or HALF; see module doc). The bounding sphere is
    the box's (centre, half its diagonal), as pbrt-v4 derives it. The receiver's term
    cos(max(θ_i − θ_b, 0)) / d² is taken in lengths (|d| cos θ_b = √(d² − r²),
    sin² θ_b = r² / d²), so it costs two square roots and one division and no normalisation
    (the transcendental operations are most of a descent's time). Without ``cones`` (every
    emitter shines every way, θ_o = π) the cone term, exactly 1 then, is left out; with them
    it adds a reciprocal square root and two roots."""
    lo = mi.Point3f(v[base + BMIN], v[base + BMIN + 1], v[base + BMIN + 2])
    hi = mi.Point3f(v[base + BMAX], v[base + BMAX + 1], v[base + BMAX + 2])
    d = dr.fma(lo + hi, -0.5, x)
    dist2 = dr.squared_norm(d)
    r2 = 0.25 * dr.squared_norm(hi - lo)
    outside = dist2 > r2
    # 1 / max(d², r²): d is clamped below by the radius so that a point inside is finite
    inv2 = 1.0 / dr.maximum(dr.maximum(dist2, r2), _MIN_DIST2)
    sin2_b = r2 * inv2
    nrm, one_sided = n
    # d points from the light to x: a light in front of a one-sided surface has dot < 0
    dn = dr.dot(d, nrm)
    d_cos_i = dr.select(one_sided, -dn, dr.abs(dn))
    d_cos_b = dr.safe_sqrt(dist2 - r2)
    # θ_i within θ_b, or x inside the sphere (θ_b = π): the factor is 1; else
    # cos θ_i cos θ_b + sin θ_i sin θ_b, the sines in one root (no product exceeds |d|²)
    cos_ip = dr.select(~outside | (d_cos_i > d_cos_b), 1.0,
                       dr.fma(d_cos_i * d_cos_b, inv2,
                              dr.safe_sqrt(sin2_b * (dist2 - d_cos_i * d_cos_i) * inv2)))
    imp = v[base + PHI] * cos_ip * inv2
    if cones:
        inv = dr.rsqrt(dr.maximum(dist2, _MIN_DIST2))
        sin_b = dr.select(outside, dr.safe_sqrt(sin2_b), 0.0)
        cos_b = dr.select(outside, d_cos_b * inv, -1.0)
        axis = mi.Vector3f(v[base + AXIS], v[base + AXIS + 1], v[base + AXIS + 2])
        cos_w = dr.dot(axis, d) * inv
        cos_x, sin_x = _sub_clamped(cos_w, dr.safe_sqrt(1.0 - cos_w * cos_w), v[base + COS],
                                    v[base + SIN_O])
        cos_p, _ = _sub_clamped(cos_x, sin_x, cos_b, sin_b)
        imp = dr.select(cos_p > v[base + COS_E], imp * cos_p, 0.0)
    # Finite even at a point light's own position, so that I_L / (I_L + I_R) is no NaN.
    return dr.clip(imp, 0.0, _MAX_IMPORTANCE)


def _receiver(n, one_sided=False):
    """The shading point's receiver for :func:`_importance`: its normal and whether only the
    side the normal points to receives (cos θ_i = −ω·n, negative behind: a light sphere wholly
    behind gets cos θ_i' < 0, importance 0), else both sides (|ω·n|)."""
    return mi.Vector3f(n), mi.Bool(one_sided)


def _sub_clamped(cos_a, sin_a, cos_b, sin_b):
    """cos and sin of max(a − b, 0)."""
    inside = cos_a > cos_b
    return (dr.select(inside, 1.0, cos_a * cos_b + sin_a * sin_b),
            dr.select(inside, 0.0, sin_a * cos_b - cos_a * sin_b))


def _leaf_bounds(emitter):
    """(box min, box max, cone axis, cone half-angle θ_o, cos θ_e) of one finite emitter."""
    bb = emitter.bbox()
    # through a tuple: 1.6 µs instead of 6.9 µs for np.array of a ScalarPoint3f
    lo = np.array(tuple(bb.min), np.float64)
    hi = np.array(tuple(bb.max), np.float64)
    sphere = (np.array([0.0, 0.0, 1.0]), math.pi, 0.0)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
        position = _delta_position(emitter)
        if position is None:
            raise ValueError(f"light tree: emitter {emitter.class_name()} has no finite "
                             f"bounding box ({lo}, {hi})")
        # A point emitter without a box (``projector``: a textured perspective spot): its
        # position, emitting every way (its frustum left out: a looser bound, still sound).
        return (position, position) + sphere
    if emitter.class_name() == "SpotLight":
        params = mi.traverse(emitter)
        m = np.array(params["to_world"].matrix, np.float64).reshape(4, 4)
        axis = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
        cutoff = math.radians(float(params["cutoff_angle"][0]))
        return lo, hi, axis / np.linalg.norm(axis), 0.0, math.cos(cutoff)
    shape = emitter.get_shape()
    if shape is None:  # point lights and any other finite emitter: every direction
        return (lo, hi) + sphere
    normals = _shape_normals(shape)
    if normals is None:
        return (lo, hi) + sphere
    axis = normals.mean(0)
    norm = np.linalg.norm(axis)
    if norm < 1e-6:
        return (lo, hi) + sphere
    axis /= norm
    spread = float(np.arccos(np.clip(normals @ axis, -1.0, 1.0)).max()) + _CONE_SLACK
    # Area lights emit on the front side only: cosine falloff to zero at π/2 beyond the cone.
    return (lo, hi, axis, spread, 0.0) if spread < math.pi / 2 else (lo, hi) + sphere


def _delta_position(emitter):
    """The position of a point emitter (``DeltaPosition``) from its ``to_world``, or None."""
    if not mi.has_flag(emitter.flags(), mi.EmitterFlags.DeltaPosition):
        return None
    params = mi.traverse(emitter)
    if "to_world" not in params:
        return None
    m = np.array(params["to_world"].matrix, np.float64).reshape(4, 4)
    return m[:3, 3].copy() if np.isfinite(m).all() else None


def _shape_normals(shape):
    """Every normal an emitting shape can have (its faces' and vertices'), or None where they
    are not enumerable (spheres, cylinders: the tree then treats them as emitting everywhere).

    ``emitter.get_shape()`` returns a plain ``mi.Shape`` even for meshes (OBJ, PLY,
    ``serialized``): it has no ``has_vertex_normals``, so the mesh data come from
    ``mi.traverse`` (world-space positions; ``vertex_normals`` is empty when the mesh uses
    face normals). ``flip_normals`` negates every normal Mitsuba emits along (``ps.n`` of
    ``sample_position``) but not the stored vertex normals, so it is applied here."""
    # mi.traverse costs ~50 µs a shape (50 ms for 1,000 lamps): only where vertices can be.
    params = mi.traverse(shape) if shape.is_mesh() else {}
    if "vertex_positions" in params and "faces" in params:
        v = np.array(params["vertex_positions"], np.float64).reshape(-1, 3)
        f = np.array(params["faces"], np.int64).reshape(-1, 3)
        nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        length = np.linalg.norm(nrm, axis=1)
        nrm = nrm[length > 0] / length[length > 0, None]
        vn = np.array(params["vertex_normals"], np.float64).reshape(-1, 3) \
            if "vertex_normals" in params else np.zeros((0, 3))
        if len(vn) == len(v):  # per-vertex shading normals (none with face_normals)
            vlen = np.linalg.norm(vn, axis=1)
            nrm = np.concatenate([nrm, vn[vlen > 0] / vlen[vlen > 0, None]])
        if shape.has_flipped_normals():
            nrm = -nrm
        return nrm if len(nrm) else None
    if shape.class_name() in ("Rectangle", "Disk"):
        ps = shape.sample_position(0.0, mi.Point2f(0.5, 0.5))
        return np.array(ps.n, np.float64).reshape(1, 3)
    return None


def _powers(scene, emitters, finite) -> np.ndarray:
    """Emitted flux of each finite emitter (float64 host array; a floor keeps every leaf's
    power > 0). It only steers sampling, so it is cheap rather than exact: a Dr.Jit call over
    N emitters traces every one of them, and ``sample_ray`` traces ~6× slower than ``eval``
    (95 ms against 17 ms for the 1,000 lamps of scenes/stress/many_lamps.xml), so area
    emitters take π · area · their mean radiance on a uv grid (exact for uniform radiance) and
    only the others (point, spot, …) the mean ``sample_ray`` weight."""
    area = [k for k, i in enumerate(finite) if emitters[i].get_shape() is not None]
    other = sorted(set(range(len(finite))) - set(area))
    power = np.zeros(len(finite))
    if area:
        power[area] = _area_powers(scene, emitters, [finite[k] for k in area])
    if other:
        power[other] = _ray_powers(scene, [finite[k] for k in other])
    floor = 1e-6 * max(float(power.max()), 1e-30)
    return np.maximum(power, floor)


def _area_powers(scene, emitters, index) -> np.ndarray:
    """π · area · mean radiance over a UV_GRID² grid of each area emitter's surface."""
    g = UV_GRID
    uv = (np.stack(np.meshgrid(np.arange(g), np.arange(g)), -1).reshape(-1, 2) + 0.5) / g
    m = len(uv)
    si = dr.zeros(mi.SurfaceInteraction3f, m * len(index))
    si.uv = mi.Point2f(*(mi.Float(np.tile(uv[:, k], len(index)).astype(np.float32))
                         for k in range(2)))
    si.wi = mi.Vector3f(0.0, 0.0, 1.0)  # local frame: the emitting side
    ptr = dr.gather(mi.EmitterPtr, scene.emitters_dr(),
                    mi.UInt32(np.repeat(np.array(index, np.uint32), m)))
    radiance = _mean_per_emitter(ptr.eval(si), len(index), m)
    areas = np.array([float(emitters[i].get_shape().surface_area()[0]) for i in index])
    return math.pi * areas * radiance


def _ray_powers(scene, index) -> np.ndarray:
    """The mean ``sample_ray`` weight (its expectation is the flux) over a fixed stratified
    set of RAY_SAMPLES samples per emitter."""
    m = RAY_SAMPLES
    rng = np.random.default_rng(0x17E3)
    u = ((np.arange(m)[:, None] + rng.random((m, 5))) / m)
    u = np.stack([rng.permutation(u[:, k]) for k in range(5)], 1).astype(np.float32)
    u = np.tile(u, (len(index), 1))
    ptr = dr.gather(mi.EmitterPtr, scene.emitters_dr(),
                    mi.UInt32(np.repeat(np.array(index, np.uint32), m)))
    _, w = ptr.sample_ray(0.0, mi.Float(u[:, 0]), mi.Point2f(u[:, 1], u[:, 2]),
                          mi.Point2f(u[:, 3], u[:, 4]), True)
    return _mean_per_emitter(w, len(index), m)


def _mean_per_emitter(spectrum, n, m) -> np.ndarray:
    """Mean over channels and over each emitter's m consecutive lanes (non-finite → 0)."""
    w = np.array(spectrum, np.float64).reshape(3, -1).T
    return np.where(np.isfinite(w), w, 0.0).mean(1).reshape(n, m).mean(1)

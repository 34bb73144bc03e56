"""The one top-down descent of a binary light tree, and the probability of where it ends, shared
by stochastic lightcuts (a light drawn below each cut node, Yuksel 2019 §3) and
``light_tree_path``'s emitter tree (pbrt-v4's BVHLightSampler): at each inner node the left
child is taken with probability :func:`choice_probabilities` of the two children's importances,
with *one* uniform number for the whole descent, so that a stratified or low-discrepancy sample
stays stratified across the choice and, rescaled within the chosen light's share, can serve the
light's own position sample. pbrt-v4's light samplers rescale the number at every level; here
the part of [0, 1) that leads to the current node is tracked instead and the number rescaled
once, at the end — the same choices up to rounding, without a division per level. Float32
carries 24 bits and the whole descent spends log2(1/p) of them for a light chosen with
probability p, whatever the depth (the emitter trees of the 1,000- and 10,000-lamp streets are
15 and 19 levels deep): what is left is what Mitsuba's own emitter choice leaves (a uniform
choice among N spends log2 N). The two users differ only by parameters: the importance (read by
their ``step`` from their child-pair records) and the floor policy — the share of every choice
that does not follow the importance (``floor``, given as ``shares``):

- stochastic lightcuts' importance is Lightcuts' conservative bound, exactly 0 only for a
  cluster that cannot contribute, so its floor (:data:`lightcuts.cut.stochastic.FLOOR`) goes
  to the children of positive importance alone (:func:`positive_shares`): unbiased, and no
  sample wasted on a light that cannot contribute;
- the emitter tree's importance (pbrt-v4's) comes from approximate normal cones and may be 0
  for an emitter that does contribute, so its floor (``mix``) is spread over every emitter
  below the node (by count): every emitter keeps a positive probability, ``mix = 1`` being
  Mitsuba's uniform choice.
"""
from __future__ import annotations

import functools

import drjit as dr
import mitsuba as mi


def choice_probabilities(weights: list, floor: float, shares: list | None = None,
                         bounded: bool = False) -> list:
    """Probabilities of choosing among k options of importances ``weights`` (per-lane Floats,
    ≥ 0, +inf allowed): ``(1 − floor)·w_i/Σw + floor·share_i``, where all weights are 0
    ``share_i`` alone; infinite weights share the proportional part equally. ``shares`` (summing
    to 1) default to :func:`positive_shares`. ``bounded``: the weights are known finite and
    small enough that their sum cannot overflow (the same probabilities, fewer operations).
    They sum to 1."""
    if shares is None:
        shares = positive_shares(weights)
    if len(weights) == 2 and not bounded:
        return _two_probabilities(*weights, floor, shares)
    if bounded:
        total = sum(weights[1:], weights[0])
        return [(1.0 - floor) * dr.select(total > 0, w / total, share) + floor * share
                for w, share in zip(weights, shares)]
    infinite = [w == dr.inf for w in weights]
    any_inf = functools.reduce(lambda a, b: a | b, infinite)
    finite = [dr.select(any_inf, dr.select(i, 1.0, 0.0), w) for w, i in zip(weights, infinite)]
    # Scaled by the largest first, so that the sum of two huge importances cannot overflow.
    top = functools.reduce(dr.maximum, finite)
    scaled = [w / dr.select(top > 0, top, 1.0) for w in finite]
    total = sum(scaled[1:], scaled[0])
    return [(1.0 - floor) * dr.select(total > 0, s / total, share) + floor * share
            for s, share in zip(scaled, shares)]


def _two_probabilities(wa, wb, floor, shares) -> list:
    """:func:`choice_probabilities` of two options (every level of a descent) with one
    division and no minimum or maximum (each several instructions on x86): ``wa / (wa + wb)``,
    both halved where their sum overflows; equal weights (both 0 or both +inf included) split
    evenly, which is also what the shares give where both are 0, and an infinite weight
    against a finite one takes the whole proportional part."""
    total = wa + wb
    huge = total == dr.inf
    ratio = dr.select(huge, 0.5 * wa, wa) / dr.select(huge, 0.5 * wa + 0.5 * wb, total)
    pa = dr.select(wa == wb, 0.5, dr.select(wa == dr.inf, 1.0, ratio))
    return [(1.0 - floor) * pa + floor * shares[0],
            (1.0 - floor) * (1.0 - pa) + floor * shares[1]]


def positive_shares(weights: list) -> list:
    """Equal shares among the options of positive weight (all equal where none is)."""
    k = len(weights)
    if k == 2:  # selects alone, no division
        a, b = weights[0] > 0, weights[1] > 0
        return [dr.select(a, dr.select(b, 0.5, 1.0), dr.select(b, 0.0, 0.5)),
                dr.select(b, dr.select(a, 0.5, 1.0), dr.select(a, 0.0, 0.5))]
    positive = [dr.select(w > 0, 1.0, 0.0) for w in weights]
    n_positive = sum(positive[1:], positive[0])
    return [dr.select(n_positive > 0, nz / dr.maximum(n_positive, 1.0), 1.0 / k)
            for nz in positive]


@dr.syntax
def descend(node, u, active, step, inner, stop=None):
    """(node reached, probability of the path to it, u rescaled within the last choice, whether
    the descent stopped early) from ``node`` with the uniform number ``u``, through the inner
    nodes (``inner(node)``); ``step(node, m)`` gives each lane's (left child, right child,
    probability of the left) with one read of the node's child-pair record. ``stop(p_left)``:
    end at the first node where it holds (returned with the probability of reaching it).

    u itself is not rescaled at every level: the part of [0, 1) that leads to the current
    node, [lo, lo + prob), is tracked instead and split at ``lo + prob·p_left`` (no division
    in the loop, which a level's dependent chain waits on); u is rescaled once, at the end.
    Either way a choice resolves u to its float spacing within the node's part."""
    node = mi.UInt32(node)
    prob = dr.full(mi.Float, 1.0, dr.width(u))
    lo = dr.zeros(mi.Float, dr.width(u))
    stopped = dr.zeros(mi.Bool, dr.width(u))
    active = mi.Bool(active) & inner(node)
    while active:
        left, right, pl = step(node, active)
        if dr.hint(stop is not None, mode="scalar"):
            stopped = stop(pl)
        cut = dr.fma(prob, pl, lo)
        # pl = 1: the right child has probability 0, never taken, even where rounding left u
        # past the node's part (u >= lo always holds: a 0-probability left is never taken).
        go_left = (u < cut) | (pl == 1.0)
        lo = dr.select(stopped | go_left, lo, cut)
        prob = dr.select(stopped, prob, prob * dr.select(go_left, pl, 1.0 - pl))
        node = dr.select(stopped, node, dr.select(go_left, left, right))
        active &= ~stopped & inner(node)
    u = dr.clip((u - lo) / dr.select(prob > 0, prob, 1.0), 0.0,
                dr.one_minus_epsilon(mi.Float))
    return node, prob, u, stopped


@dr.syntax
def path_probability(node, parent, root, active, step_up, stop=None):
    """Probability that :func:`descend` from ``root`` ends in ``node`` (whose parent is
    ``parent``): the walk up, ``step_up(parent, m)`` giving each lane's (left child of parent,
    probability of the left, parent's own parent) from the same record and with the same
    probability as :func:`descend`'s step. ``stop`` as in :func:`descend`: the factor of the
    topmost ancestor where it holds is left out (the descent stopped there)."""
    node = mi.UInt32(node)
    parent = mi.UInt32(parent)
    prob = dr.full(mi.Float, 1.0, dr.width(node))
    top = dr.full(mi.Float, 1.0, dr.width(node))
    active = mi.Bool(active) & (node != root)
    while active:
        left, pl, grandparent = step_up(parent, active)
        factor = dr.select(left == node, pl, 1.0 - pl)
        prob *= factor
        if dr.hint(stop is not None, mode="scalar"):
            top = dr.select(stop(pl), factor, top)
        node = mi.UInt32(parent)
        parent = mi.UInt32(grandparent)
        active &= node != root
    return prob / top

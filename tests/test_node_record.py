"""The one device node layout (lightcuts/tree/node_record.py) and what the emitter tree reads
from it (lightcuts/tree/emitter_tree.py).

- The emitter tree's child-pair records are the forest's layout: read through the forest's
  own reader (:class:`lightcuts.tree.forest.ChildRecord`) they give each inner node's
  children's boxes, cones and ids as the tree's host columns hold them, and the emitter
  tree's own fields (Φ, share, sin θ_o, cos θ_e, the parent) at their named slots.
- The importance the descent computes from a record (the bounding sphere derived from the box
  on the device) equals pbrt-v4's ``LightBounds::Importance`` written independently in float64
  numpy with angles (arccos / cos, as pbrt-v4 states it) from the tree's float64 host bounds,
  for both children of every inner node at random points, with and without the cone term,
  both receiver sides.
"""
from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from lightcuts.tree import node_record as nr
from lightcuts.tree.emitter_tree import LightTreeSampler, _importance, _receiver
from lightcuts.tree.forest import ChildRecord
from scenes import assert_nontrivial
from test_light_tree_path import _points, many_kinds, omni_scene


@pytest.fixture(scope="module", params=["kinds", "omni"])
def tree(request, repo):
    cwd = os.getcwd()
    os.chdir(repo)  # the envmap's file is relative
    try:
        scene = mi.load_dict(many_kinds(res=8) if request.param == "kinds" else omni_scene())
        yield LightTreeSampler(scene, mix=0.01)
    finally:
        os.chdir(cwd)


def _inner(tree):
    """Every inner node's id, per lane, and the host ids of its children."""
    n = tree.n_finite
    t = tree.tree
    return dr.arange(mi.UInt32, n, 2 * n - 1), t.left[n:], t.right[n:]


def test_emitter_records_are_the_forests_layout(tree):
    node, left, right = _inner(tree)
    v = tree._pair(node, True)
    b = tree.node_bounds
    t = tree.tree
    parent = np.where(t.parent < 0, tree.root, t.parent)
    for base, ids in ((0, left), (nr.HALF, right)):
        c = ChildRecord(v, base)
        assert np.array_equal(np.array(c.id), ids)
        assert np.array_equal(np.array(c.bmin), b["lo"][ids].T)
        assert np.array_equal(np.array(c.bmax), b["hi"][ids].T)
        assert np.array_equal(np.array(c.axis), b["axis"][ids].T)
        assert np.array_equal(np.array(c.cone_cos), b["cos_o"][ids])
        np.testing.assert_allclose(np.array(v[base + nr.PHI]), b["phi"][ids], rtol=1e-6)
        np.testing.assert_allclose(np.array(v[base + nr.SHARE]),
                                   b["count"][ids] / b["count"][parent[ids]], rtol=1e-6)
        cos_o = b["cos_o"][ids].astype(np.float64)
        np.testing.assert_allclose(np.array(v[base + nr.SIN_O]), np.sqrt(1 - cos_o ** 2),
                                   rtol=1e-6, atol=1e-7)
        assert np.array_equal(np.array(v[base + nr.COS_E]), b["cos_e"][ids].astype(np.float32))
        up = np.array(dr.reinterpret_array(mi.UInt32, v[base + nr.UP]))
        assert np.array_equal(up, parent[parent[ids]])
    assert len(left) >= 2 and b["phi"][left].std() > 0  # several nodes, different powers


def _pbrt_importance(lo, hi, phi, axis, cos_o, cos_e, x, nrm, one_sided, cones):
    """pbrt-v4's LightBounds::Importance in float64 with angles: θ' = max(0, θ_w − θ_o − θ_b),
    zero unless cos θ' > cos θ_e; θ_i' = max(0, θ_i − θ_b); d² clamped below by r²."""
    pc = 0.5 * (lo + hi)
    r2 = 0.25 * ((hi - lo) ** 2).sum(-1)
    d = x - pc
    d2 = (d ** 2).sum(-1)
    dist = np.sqrt(d2)
    w = d / np.maximum(dist, 1e-300)[..., None]
    inside = d2 <= r2
    theta_b = np.where(inside, np.pi, np.arcsin(np.sqrt(np.clip(r2 / np.maximum(d2, 1e-300),
                                                                 0, 1))))
    cos_i = (w * nrm).sum(-1)
    cos_i = -cos_i if one_sided else np.abs(cos_i)
    theta_i = np.arccos(np.clip(cos_i, -1, 1))
    cos_ip = np.cos(np.maximum(theta_i - theta_b, 0.0))
    imp = phi * cos_ip / np.maximum(d2, r2)
    gap = np.full_like(imp, np.inf)
    if cones:
        theta_w = np.arccos(np.clip((w * axis).sum(-1), -1, 1))
        theta_p = np.maximum(theta_w - np.arccos(np.clip(cos_o, -1, 1)) - theta_b, 0.0)
        cos_p = np.cos(theta_p)
        gap = np.abs(cos_p - cos_e)  # the θ_e cut is a step: equal sides only away from it
        imp = np.where(cos_p > cos_e, imp * cos_p, 0.0)
    return np.clip(imp, 0.0, 1e30), gap, phi / np.maximum(d2, r2)


@pytest.mark.parametrize("one_sided", [False, True])
def test_importance_is_pbrts_formula(tree, one_sided):
    """8192 random (point, normal, inner node) triples, both children each: the device's
    float32 importance against the float64 formula to 1e-4 of each value plus 1e-6 of
    Φ / max(d², r²) (cos θ_i' is a sum of two products of float32 lengths, which cancel where
    it nears 0), away from the θ_e step (cos θ' within 1e-4 of cos θ_e: none or few)."""
    node, left, right = _inner(tree)
    m = 8192
    rng = np.random.default_rng(11)
    k = rng.integers(0, len(left), m)
    x, n = _points(m, seed=12)
    lane_node = dr.gather(mi.UInt32, node, mi.UInt32(k.astype(np.uint32)))
    v = tree._pair(lane_node, True)
    xs = np.array(x, np.float64).T
    ns = np.array(n, np.float64).T
    b = tree.node_bounds
    cones = tree._cones
    for base, ids in ((0, left), (nr.HALF, right)):
        got = np.array(_importance(v, base, x, _receiver(n, one_sided), cones), np.float64)
        c = ids[k]
        want, gap, scale = _pbrt_importance(
            b["lo"][c].astype(np.float64), b["hi"][c].astype(np.float64), b["phi"][c],
            b["axis"][c].astype(np.float64), b["cos_o"][c].astype(np.float64),
            b["cos_e"][c], xs, ns, one_sided, cones)
        assert_nontrivial(want, "float64 importance")
        assert (want > 0).mean() > 0.2
        if one_sided or cones:  # the zero branches are exercised too
            assert (want == 0).any()
        keep = gap > 1e-4
        assert keep.mean() > 0.99
        err = np.abs(got - want)[keep]
        assert (err <= 1e-4 * want[keep] + 1e-6 * scale[keep]).all(), err.max()

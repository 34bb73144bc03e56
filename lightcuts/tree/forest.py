"""The light trees of all kinds of a light set, as one flat node layout on the device (thesis
ch. 3–4.1; Walter et al. 2005 §4): one tree per light kind present (a kind the scene lacks
builds nothing), their nodes concatenated so that a node id is global.

A node is one record of 16 floats (64 bytes, one cache line, 64-byte aligned; read with
:class:`NodeRecord`; the layout, which the emitter tree shares, is
:mod:`lightcuts.tree.node_record`'s): the bounding box of its lights' positions (directions
for directional lights), the RGB intensity, the bounding cone (axis, cosine) and, as float bits, the
representative light (a global light index, see ``LightSet.offsets``), the child that shares
the representative and the other child (``INVALID`` for leaves). Dr.Jit reads a power-of-two
run of contiguous floats with packet loads, so a node costs one gather instead of up to 14
scalar ones into arrays of 200k nodes. Nothing else about a node needs a read: its kind,
whether it is a leaf and whether it is a VPL follow from its id, because each tree's leaves
are its first ``n_lights`` nodes and the trees are concatenated in kind order
(:meth:`LightForest.kind_of`, :meth:`LightForest.is_leaf`, :meth:`LightForest.in_kinds`).
Spot trees also carry the largest beam and cutoff angles below each node (``spot_angles``,
two floats a node), which their bound needs. The host-side trees (``trees``) and the
concatenated host columns (``columns``) stay for tests and benchmarks.
"""
from __future__ import annotations

import time

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats
from lightcuts.lights.light_set import Kind, LightSet
from lightcuts.tree.builder import build_tree, reduce_up
from lightcuts.tree.node_record import (AXIS, BMAX, BMIN, COS, HALF, INTENSITY, OTHER,
                                         P_BEAM, P_CUTOFF, P_ID, PAIR, RECORD, REP, SHARED,
                                         node_rows, pair_records)

INVALID = 0xFFFFFFFF


class NodeRecord:
    """A node's record read per lane with one packet gather where ``m`` (0 elsewhere; see the
    module doc): its box, intensity, cone and, as float bits, its representative and
    children."""

    def __init__(self, forest: "LightForest", node, m):
        v = dr.gather(mi.ArrayXf, forest.record, node, m, shape=(RECORD, dr.width(node)))
        self.bmin = mi.Point3f(v[BMIN], v[BMIN + 1], v[BMIN + 2])
        self.bmax = mi.Point3f(v[BMAX], v[BMAX + 1], v[BMAX + 2])
        self.intensity = mi.Color3f(v[INTENSITY], v[INTENSITY + 1], v[INTENSITY + 2])
        self.axis = mi.Vector3f(v[AXIS], v[AXIS + 1], v[AXIS + 2])
        self.cone_cos = v[COS]
        self.rep = dr.reinterpret_array(mi.UInt32, v[REP])
        self.shared = dr.reinterpret_array(mi.UInt32, v[SHARED])
        self.other = dr.reinterpret_array(mi.UInt32, v[OTHER])


def representative(forest: "LightForest", node, m):
    """Each lane's node's representative light (global index) where ``m``: one float of its
    record, for a walk that needs only that (a descent's leaf), not the whole 64 bytes."""
    return dr.reinterpret_array(mi.UInt32, dr.gather(mi.Float, forest.record,
                                                     node * RECORD + REP, m))


class ChildRecord:
    """One child of an inner node, read from the node's child-pair record: the fields a cluster
    bound needs (as in :class:`NodeRecord`), its node id and its spot angles."""

    def __init__(self, v, base: int):
        self.bmin = mi.Point3f(v[base + BMIN], v[base + BMIN + 1], v[base + BMIN + 2])
        self.bmax = mi.Point3f(v[base + BMAX], v[base + BMAX + 1], v[base + BMAX + 2])
        self.intensity = mi.Color3f(v[base + INTENSITY], v[base + INTENSITY + 1],
                                    v[base + INTENSITY + 2])
        self.axis = mi.Vector3f(v[base + AXIS], v[base + AXIS + 1], v[base + AXIS + 2])
        self.cone_cos = v[base + COS]
        self.id = dr.reinterpret_array(mi.UInt32, v[base + P_ID])
        self.spot = (v[base + P_BEAM], v[base + P_CUTOFF])


def children(forest: "LightForest", node, m):
    """(shared child, other child) of each lane's inner node ``node`` where ``m``, as
    :class:`ChildRecord` s read with one packet gather of its child-pair record: a top-down
    walk (the stochastic cut's splits and descents) needs both children's bounds at every
    level, and one 128-byte read replaces three 64-byte ones (parent, then each child)."""
    v = dr.gather(mi.ArrayXf, forest.pairs(), forest.inner_index(node), m,
                  shape=(PAIR, dr.width(node)))
    return ChildRecord(v, 0), ChildRecord(v, HALF)


class LightForest:
    def __init__(self, lights: LightSet, representative: str = "random", seed: int = 0,
                 clustering=None):
        t0 = time.perf_counter()
        self.lights = lights
        self.kinds = list(lights.groups)
        self.trees = {}
        self.roots: list[int] = []
        #: (kind, first node, end) of each tree in the concatenated node arrays
        self.kind_ranges: list[tuple[Kind, int, int]] = []
        cols = {k: [] for k in ("rep", "shared", "other", "intensity", "bmin", "bmax", "axis",
                                "cos", "beam", "cutoff")}
        offset = 0
        light_offsets = lights.offsets()
        for kind, group in lights.groups.items():
            host = group.numpy()
            axes = host["axis"] if kind.has_axis else None
            tree = build_tree(host["position"], host["intensity"], axes,
                              scene_diagonal=lights.scene_diagonal,
                              representative=representative, seed=seed,
                              clustering=clustering)
            self.trees[kind] = tree
            n = len(tree.left)
            leaf = tree.left < 0
            left = np.where(leaf, 0, tree.left).astype(np.int64)
            right = np.where(leaf, 0, tree.right).astype(np.int64)
            shared = np.where(tree.rep_child == 0, left, right) + offset
            other = np.where(tree.rep_child == 0, right, left) + offset
            cols["rep"].append((tree.rep + light_offsets[kind]).astype(np.uint32))
            cols["shared"].append(np.where(leaf, INVALID, shared).astype(np.uint32))
            cols["other"].append(np.where(leaf, INVALID, other).astype(np.uint32))
            cols["intensity"].append(tree.intensity)
            cols["bmin"].append(tree.bbox_min)
            cols["bmax"].append(tree.bbox_max)
            if tree.cone_axis is not None:
                cols["axis"].append(tree.cone_axis)
                cols["cos"].append(tree.cone_cos)
            else:
                cols["axis"].append(np.tile(np.float32([0, 0, 1]), (n, 1)))
                cols["cos"].append(np.ones(n, np.float32))
            if kind == Kind.SPOT:
                beam = np.arccos(np.clip(host["cos_beam"], -1, 1)).astype(np.float32)
                cols["beam"].append(reduce_up(tree, beam, np.maximum))
                cols["cutoff"].append(reduce_up(tree, host["cutoff"], np.maximum))
            else:
                cols["beam"].append(np.zeros(n, np.float32))
                cols["cutoff"].append(np.zeros(n, np.float32))
            self.roots.append(offset + tree.root)
            self.kind_ranges.append((kind, offset, offset + n))
            offset += n
        self.n_nodes = offset
        cat = {k: np.concatenate(v) for k, v in cols.items()}
        #: the nodes' fields as host (numpy) arrays, for tests and benchmarks
        self.columns = cat
        self.has_spot = Kind.SPOT in lights.groups
        #: some cluster of emitter samples faces directions more than 90° apart (sphere
        #: emitters): its M·G·V ranges from 0 (facing away) to its bound (VPLs, always wide,
        #: have their own rule)
        self.wide_cones = any(t.cone_cos is not None and bool((t.cone_cos < 0).any())
                              for k, t in self.trees.items() if not k.is_vpl)
        #: every node's bound data in one record of RECORD floats (see the module doc)
        self.record = floats(node_rows(cat, RECORD, {
            INTENSITY: cat["intensity"], REP: cat["rep"], SHARED: cat["shared"],
            OTHER: cat["other"]}))
        #: the spot trees' (beam, cutoff) per node, as a record of two floats
        self.spot_angles = floats(np.stack([cat["beam"], cat["cutoff"]], 1)) \
            if self.has_spot else None
        dr.eval(self.record, self.spot_angles)
        #: per tree (first node, first inner node, end, first inner node − its row in pairs)
        self._inner, rows = [], 0
        for k, lo, hi in self.kind_ranges:
            first = lo + self.trees[k].n_lights
            self._inner.append((lo, first, hi, first - rows))
            rows += hi - first
        self._pairs = None
        self.build_seconds = time.perf_counter() - t0

    # -- child-pair records, built on first use (lightcuts' refinement does not read them) -----
    def pairs(self):
        """Every inner node's two children in one record of PAIR floats (:func:`children`),
        indexed by :meth:`inner_index`; built once, on first use."""
        if self._pairs is None:
            c = self.columns
            rows = node_rows(c, HALF, {INTENSITY: c["intensity"],
                                       P_ID: np.arange(self.n_nodes, dtype=np.uint32),
                                       P_BEAM: c["beam"], P_CUTOFF: c["cutoff"]})
            inner = np.concatenate([np.arange(first, hi) for _, first, hi, _ in self._inner])
            self._pairs = floats(pair_records(rows, c["shared"][inner], c["other"][inner]))
            dr.eval(self._pairs)
        return self._pairs

    def inner_index(self, node):
        """Each lane's inner node's row in :meth:`pairs`: the inner nodes of each tree follow
        its leaves, so the row is the id less a per-tree offset (selected by the id)."""
        shift = mi.UInt32(self._inner[0][3])
        for lo, _, _, off in self._inner[1:]:
            shift = dr.select(node >= lo, off, shift)
        return node - shift

    # -- what a node id tells without a read (see the module doc) -----------------------------
    def kind_of(self, node):
        """The kind of each lane's node (a UInt32 of ``Kind``), from its id."""
        kind = mi.UInt32(int(self.kind_ranges[0][0]))
        for k, lo, _ in self.kind_ranges[1:]:
            kind = dr.select(node >= lo, int(k), kind)
        return kind

    def is_leaf(self, node):
        """Whether each lane's node is a leaf (a light), from its id."""
        leaf = mi.Bool(False)
        for k, lo, _ in self.kind_ranges:
            leaf |= (node >= lo) & (node < lo + self.trees[k].n_lights)
        return leaf

    def in_kinds(self, node, kinds):
        """Whether each lane's node belongs to the tree of one of ``kinds``, from its id."""
        if all(k in kinds for k in self.kinds):
            return mi.Bool(True)
        inside = mi.Bool(False)
        for k, lo, hi in self.kind_ranges:
            if k in kinds:
                inside |= (node >= lo) & (node < hi)
        return inside


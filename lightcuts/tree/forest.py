"""The light trees of all kinds of a light set, as flat Dr.Jit arrays (thesis ch. 3–4.1 "Light
tree"): one tree per light kind present (a kind the scene lacks builds nothing), their nodes
concatenated so that a node id is global and the refinement kernel needs one gather per node
(its record, below).

Per node: the representative light (a global light index, see ``LightSet.offsets``), the
child that shares the representative and the other child (``INVALID`` for leaves), the RGB
intensity, the bounding box of the positions (directions for directional lights) and, for
lights with an axis, the bounding cone; its kind follows from its id (``kind_ranges``). Spot
trees also carry the largest beam and cutoff angles below each node, which their bound needs.

Node records (``record``, read with :class:`NodeRecord`): the same data once more, per node in
one record of 16 floats (64 bytes, one cache line, 64-byte aligned): box, intensity, axis,
cone cosine and, as float bits, the representative and both children. Dr.Jit 1.5 reads a
power-of-two run of contiguous floats with packet loads (``JitFlag.PacketOps``; here two
8-float loads per lane and a transpose, ``@gather_8xf32`` in the IR), so a refinement step
reads each of the three nodes it touches with one gather instead of up to 14 scalar ones
(``vgatherdps`` into arrays of 200k nodes, each element a cache miss of its own; the kind
follows from the node id, ``kind_ranges``). Measured (render CPU time at 256², 100k lights,
paired interleaved renders against the per-field gathers, 7 rounds, load 2–2.3): −15% AL,
−20% ALT, −14% EM; the light records of :mod:`lightcuts.lights.light_set` a further −3 to −5%. Not
kept: the two halves read apart, the box half skipped for leaf children (+3 to +7%). The
per-field arrays stay for the other modules (stochastic lightcuts, tests); spot trees' beam
and cutoff sit in a two-float record of their own (``spot_angles``).
"""
from __future__ import annotations

import time

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats, uints, vec3
from lightcuts.lights.light_set import Kind, LightSet
from lightcuts.tree.builder import build_tree, reduce_up

INVALID = 0xFFFFFFFF

#: floats per node record (a 64-byte cache line) and the offsets of its fields
RECORD = 16
BMIN, BMAX, INTENSITY, AXIS, COS, REP, SHARED, OTHER = 0, 3, 6, 9, 12, 13, 14, 15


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
        self.rep = uints(cat["rep"])
        self.shared = uints(cat["shared"])
        self.other = uints(cat["other"])
        self.intensity = vec3(mi.Color3f, cat["intensity"])
        self.bmin = vec3(mi.Point3f, cat["bmin"])
        self.bmax = vec3(mi.Point3f, cat["bmax"])
        self.axis = vec3(mi.Vector3f, cat["axis"])
        self.cone_cos = floats(cat["cos"])
        self.has_spot = Kind.SPOT in lights.groups
        #: some cluster of emitter samples faces directions more than 90° apart (sphere
        #: emitters): its M·G·V ranges from 0 (facing away) to its bound (VPLs, always wide,
        #: have their own rule)
        self.wide_cones = any(t.cone_cos is not None and bool((t.cone_cos < 0).any())
                              for k, t in self.trees.items() if not k.is_vpl)
        #: every node's bound data in one record of RECORD floats (see the module doc)
        rec = np.zeros((offset, RECORD), np.float32)
        rec[:, BMIN:BMIN + 3] = cat["bmin"]
        rec[:, BMAX:BMAX + 3] = cat["bmax"]
        rec[:, INTENSITY:INTENSITY + 3] = cat["intensity"]
        rec[:, AXIS:AXIS + 3] = cat["axis"]
        rec[:, COS] = cat["cos"]
        for col, name in ((REP, "rep"), (SHARED, "shared"), (OTHER, "other")):
            rec[:, col] = cat[name].astype(np.uint32).view(np.float32)
        self.record = floats(rec)
        #: the spot trees' (beam, cutoff) per node, as a record of two floats
        self.spot_angles = floats(np.stack([cat["beam"], cat["cutoff"]], 1)) \
            if self.has_spot else None
        dr.eval(self.rep, self.shared, self.other, self.intensity, self.bmin, self.bmax,
                self.axis, self.cone_cos, self.record, self.spot_angles)
        self.build_seconds = time.perf_counter() - t0


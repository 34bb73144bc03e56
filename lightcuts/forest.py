"""The light trees of all kinds of a light set, as flat Dr.Jit arrays (system.md §2 "Light
tree"): one tree per light kind present (a kind the scene lacks builds nothing), their nodes
concatenated so that a node id is global and the refinement kernel needs one gather per field.

Per node: the kind, the representative light (a global light index, see
``LightSet.offsets``), the child that shares the representative and the
other child (``INVALID`` for leaves), the RGB intensity, the bounding box of the positions
(directions for directional lights) and, for lights with an axis, the bounding cone. Spot trees
also carry the largest beam and cutoff angles below each node, which their bound needs.
"""
from __future__ import annotations

import time

import drjit as dr
import mitsuba as mi
import numpy as np

from .arrays import floats, uints, vec3
from .lights import Kind, LightSet
from .tree import build_tree, reduce_up

INVALID = 0xFFFFFFFF


class LightForest:
    def __init__(self, lights: LightSet, representative: str = "random", seed: int = 0,
                 method: str = "ploc"):
        t0 = time.perf_counter()
        self.lights = lights
        self.kinds = list(lights.groups)
        self.trees = {}
        self.roots: list[int] = []
        cols = {k: [] for k in ("kind", "rep", "shared", "other", "intensity", "bmin", "bmax",
                                "axis", "cos", "beam", "cutoff")}
        offset = 0
        light_offsets = lights.offsets()
        for kind, group in lights.groups.items():
            host = group.numpy()
            axes = host["axis"] if kind.has_axis else None
            tree = build_tree(host["position"], host["intensity"], axes,
                              scene_diagonal=lights.scene_diagonal,
                              representative=representative, seed=seed, method=method)
            self.trees[kind] = tree
            n = len(tree.left)
            leaf = tree.left < 0
            left = np.where(leaf, 0, tree.left).astype(np.int64)
            right = np.where(leaf, 0, tree.right).astype(np.int64)
            shared = np.where(tree.rep_child == 0, left, right) + offset
            other = np.where(tree.rep_child == 0, right, left) + offset
            cols["kind"].append(np.full(n, int(kind), np.uint32))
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
            offset += n
        self.n_nodes = offset
        cat = {k: np.concatenate(v) for k, v in cols.items()}
        self.kind = uints(cat["kind"])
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
        self.beam = floats(cat["beam"])
        self.cutoff = floats(cat["cutoff"])
        dr.eval(self.kind, self.rep, self.shared, self.other, self.intensity, self.bmin,
                self.bmax, self.axis, self.cone_cos, self.beam, self.cutoff)
        self.build_seconds = time.perf_counter() - t0


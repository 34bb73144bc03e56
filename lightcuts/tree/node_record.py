"""The device layout of a light tree's nodes, one for every tree of the engine: the node record
(16 floats, one 64-byte line: a node's bounds and, as float bits, its representative and
children; read by Lightcuts' refinement) and the child-pair record (32 floats: per inner node
its two children's bounds in two 64-byte halves, read with one packet gather per level by
every top-down walk: stochastic lightcuts' splits and descents, the emitter tree's descent and
MIS walk). Both come from one writer over a tree's per-node columns (:func:`node_rows`,
:func:`pair_records`), and a node's bounds are what pbrt-v4's compact light bounds are: a box
and a cone, anything derived from them (a bounding sphere) derived where it is used.

A child's half, at the offsets below (base 0 or :data:`HALF`): box ``BMIN``, ``BMAX`` (3 floats
each), three emission floats at ``INTENSITY``, cone axis ``AXIS`` (3) and cos θ_o ``COS``, the
child's node id ``P_ID`` (float bits) and two falloff floats ``P_BEAM``, ``P_CUTOFF``. The
forest (:mod:`lightcuts.tree.forest`) keeps there the RGB intensity and a spot tree's largest
beam and cutoff angles below the child; the emitter tree (:mod:`lightcuts.tree.emitter_tree`),
which has one power and the cosine falloff of pbrt-v4's bounds, keeps the fields named
:data:`PHI` (power Φ), :data:`SHARE` (the child's share of its parent's emitters, the ``mix``
floor's weight), :data:`SIN_O` (sin θ_o), :data:`COS_E` (cos θ_e) and :data:`UP` (the parent of
the node whose pair it is, float bits: the child's grandparent, the next step of the MIS walk
up, which reads only pair records).
"""
from __future__ import annotations

import numpy as np

#: floats per node record (a 64-byte cache line) and the offsets of its fields
RECORD = 16
BMIN, BMAX, INTENSITY, AXIS, COS, REP, SHARED, OTHER = 0, 3, 6, 9, 12, 13, 14, 15

#: floats per child-pair record (two 64-byte lines), per child's half, and the offsets of a
#: child's fields in its half beyond the bounds above: its node id (float bits) and its falloff
PAIR, HALF = 32, 16
P_ID, P_BEAM, P_CUTOFF = 13, 14, 15
#: the emitter tree's fields of a child's half (see the module doc)
PHI, SHARE, SIN_O, UP, COS_E = INTENSITY, INTENSITY + 1, INTENSITY + 2, P_BEAM, P_CUTOFF


def node_rows(columns, width: int, fields: dict) -> np.ndarray:
    """float32 rows of ``width`` floats, one per node: its box and cone from ``columns``
    (``bmin``, ``bmax``, ``axis``, ``cos``) at BMIN, BMAX, AXIS, COS, and each of ``fields``
    (offset: per-node values, (n,) or (n, k); uint32 values as float bits), the rest 0."""
    rec = np.zeros((len(columns["bmin"]), width), np.float32)
    for offset, values in ((BMIN, columns["bmin"]), (BMAX, columns["bmax"]),
                           (AXIS, columns["axis"]), (COS, columns["cos"]), *fields.items()):
        values = np.asarray(values)
        if values.dtype == np.uint32:
            values = values.view(np.float32)
        k = 1 if values.ndim == 1 else values.shape[1]
        rec[:, offset:offset + k] = values.reshape(len(rec), k)
    return rec


def pair_records(rows: np.ndarray, first, second) -> np.ndarray:
    """float32 (max(k, 1), PAIR) child-pair records of k inner nodes from their children's
    ``rows`` (:func:`node_rows` of width HALF) and ids ``first``, ``second`` (a tree of one
    light has no inner node; a kernel still traces the gather, so one zero row then)."""
    pairs = np.concatenate([rows[first], rows[second]], 1)
    return pairs if len(pairs) else np.zeros((1, PAIR), np.float32)

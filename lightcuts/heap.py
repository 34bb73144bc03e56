"""Per-lane binary heaps in Dr.Jit local memory, for symbolic loops (system.md §2 "Cut
refinement": the cut kept in a max-heap on the error bound; also Ward's top-k selection).

A heap is three ``dr.Local`` arrays of one capacity: a Float key, a UInt32 value and a Color3f
payload. ``before(k1, v1, k2, v2)`` says whether entry 1 belongs nearer the root (``k1 > k2``
makes a max-heap). Locals must be loop state, so the functions take and return them; every
index starts from a full-width array (a width-1 literal index would trigger the Dr.Jit 1.5
Local-array bug: every lane would use the largest lane's index).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import drjit as dr
import mitsuba as mi


@dataclasses.dataclass
class Heap:
    key: dr.Local
    val: dr.Local
    pay: dr.Local
    before: Callable

    @classmethod
    def alloc(cls, capacity: int, before: Callable) -> "Heap":
        return cls(dr.alloc_local(mi.Float, capacity), dr.alloc_local(mi.UInt32, capacity),
                   dr.alloc_local(mi.Color3f, capacity), before)

    def locals(self):
        return self.key, self.val, self.pay

    def with_locals(self, key, val, pay) -> "Heap":
        return Heap(key, val, pay, self.before)

    def read(self, i, m):
        return self.key.read(i, m), self.val.read(i, m), self.pay.read(i, m)

    def write(self, entry, i, m):
        k, v, c = entry
        self.key.write(k, i, m)
        self.val.write(v, i, m)
        self.pay.write(c, i, m)

    def sift_up(self, entry, at, m) -> "Heap":
        """Inserts ``entry`` at position ``at`` (the current size) where ``m``."""
        k, v, _ = entry
        at = dr.select(m, at, 0)

        def cond(key, val, pay, at, go):
            return go

        def body(key, val, pay, at, go):
            h = self.with_locals(key, val, pay)
            parent = (at - 1) >> 1
            pk, pv = key.read(parent, go), val.read(parent, go)
            move = go & self.before(k, v, pk, pv)
            h.write((pk, pv, pay.read(parent, move)), at, move)
            at = dr.select(move, parent, at)
            return key, val, pay, at, move & (at > 0)

        key, val, pay, at, _ = dr.while_loop((*self.locals(), at, m & (at > 0)), cond, body,
                                             label="heap_sift_up")
        h = self.with_locals(key, val, pay)
        h.write(entry, at, m)
        return h

    def sift_down(self, entry, size, m) -> "Heap":
        """Places ``entry`` at the root (whose entry was removed) within [0, size)."""
        k, v, _ = entry
        at = dr.zeros(mi.UInt32, dr.width(m))

        def cond(key, val, pay, at, go):
            return go

        def body(key, val, pay, at, go):
            h = self.with_locals(key, val, pay)
            l = 2 * at + 1
            r = l + 1
            has_l = go & (l < size)
            has_r = go & (r < size)
            kl, vl = key.read(l, has_l), val.read(l, has_l)
            kr, vr = key.read(r, has_r), val.read(r, has_r)
            right = has_r & self.before(kr, vr, kl, vl)
            j = dr.select(right, r, l)
            kj, vj = dr.select(right, kr, kl), dr.select(right, vr, vl)
            move = has_l & self.before(kj, vj, k, v)
            h.write((kj, vj, pay.read(j, move)), at, move)
            at = dr.select(move, j, at)
            return key, val, pay, at, move

        key, val, pay, at, _ = dr.while_loop((*self.locals(), at, m), cond, body,
                                             label="heap_sift_down")
        h = self.with_locals(key, val, pay)
        h.write(entry, at, m)
        return h

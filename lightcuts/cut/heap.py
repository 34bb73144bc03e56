"""Per-lane d-ary heaps in Dr.Jit local memory, for symbolic loops (the cut kept in a max-heap
on the error bound, thesis 4.1.3; also Ward's top-k selection).

A heap is ``dr.Local`` arrays of one capacity: a key (Float by default), optionally a value
(UInt32) and optionally a payload (Color3f by default). ``before(k1, v1, k2, v2)`` says whether
entry 1 belongs nearer the root (``k1 > k2`` makes a max-heap); without it the heap is a
max-heap on the key alone and reads a value only where an entry moves. A sift level costs
less the fewer arrays an entry has, so refinement and the stochastic cut pack their whole
entry into one UInt64 key (:func:`pack_entry`: a Float key above a 32-bit word) and keep
their data in side arrays indexed by a slot number (:class:`FreeSlots`). In the LLVM
backend a Local access at an index *variable* first tests whether the packet's indices are
equal, so sift-down's first level — the root and its children, at fixed positions — is read
at literal (int) indices, and a hole without children ends the sift at once (measured:
docs/refinement.md). Locals must be loop state, so the functions take and return them; every
index variable starts from a full-width array (a width-1 index variable would trigger the
Dr.Jit 1.5 Local-array bug: every lane would use the largest lane's index); fixed positions
are Python ints.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import drjit as dr
import mitsuba as mi


@dataclasses.dataclass
class Heap:
    key: dr.Local
    val: dr.Local | None
    pay: dr.Local | None
    before: Callable | None
    arity: int = 2

    @classmethod
    def alloc(cls, capacity: int, before: Callable | None = None, payload=mi.Color3f,
              arity: int = 2, key=mi.Float, value=mi.UInt32) -> "Heap":
        """``payload`` or ``value`` None: entries without one (``before`` then gets None for
        the values)."""
        def local(t):
            return dr.alloc_local(t, capacity) if t is not None else None
        return cls(local(key), local(value), local(payload), before, arity)

    def locals(self):
        return tuple(a for a in (self.key, self.val, self.pay) if a is not None)

    def with_locals(self, *locals_) -> "Heap":
        it = iter(locals_)
        key, val, pay = (next(it) if a is not None else None
                         for a in (self.key, self.val, self.pay))
        return Heap(key, val, pay, self.before, self.arity)

    def read(self, i, m):
        return tuple(a.read(i, m) for a in self.locals())

    def write(self, entry, i, m):
        for a, x in zip(self.locals(), entry):
            a.write(x, i, m)

    def _move(self, src, k, v, dst, m):
        """Copies the entry at ``src`` to ``dst`` where ``m``; its key ``k`` (and value ``v``,
        unless None) already read."""
        self.key.write(k, dst, m)
        if self.val is not None:
            self.val.write(self.val.read(src, m) if v is None else v, dst, m)
        if self.pay is not None:
            self.pay.write(self.pay.read(src, m), dst, m)

    def _first(self, k1, v1, k2, v2):
        return k1 > k2 if self.before is None else self.before(k1, v1, k2, v2)

    def _order_value(self, i, m):
        """The value at ``i`` where the order needs it (None otherwise: not read)."""
        return self.val.read(i, m) if self.before is not None and self.val is not None else None

    def sift_up(self, entry, at, m) -> "Heap":
        """Inserts ``entry`` at position ``at`` (the current size) where ``m``."""
        k, v = entry[0], entry[1] if len(entry) > 1 else None
        at = dr.select(m, at, 0)

        def cond(*state):
            return state[-1]

        def body(*state):
            *locals_, at, go = state
            h = self.with_locals(*locals_)
            parent = (at - 1) // self.arity
            kp = h.key.read(parent, go)
            vp = h._order_value(parent, go)
            move = go & self._first(k, v, kp, vp)
            h._move(parent, kp, vp, at, move)
            at = dr.select(move, parent, at)
            return *h.locals(), at, move & (at > 0)

        *locals_, at, _ = dr.while_loop((*self.locals(), at, m & (at > 0)), cond, body,
                                        label="heap_sift_up")
        h = self.with_locals(*locals_)
        h.write(entry, at, m)
        return h

    def _best_child(self, at, size, go, zero):
        """(index, key, order value, whether any) of the first child of ``at`` in heap order
        (the first child wins ties); ``at`` the int 0 reads the root's children at literal
        indices."""
        lit = isinstance(at, int)
        j = self.arity * at + 1
        # Literal indices must lie within the capacity (children that cannot exist).
        last = self.arity if not lit else min(self.arity, len(self.key) - j)
        has = go & (j < size)
        kj = self.key.read(j, has)
        vj = self._order_value(j, has)
        if lit:
            j = zero + j
        for c in range(2, last + 1):
            i = self.arity * at + c
            has_i = go & (i < size)
            ki = self.key.read(i, has_i)
            vi = self._order_value(i, has_i)
            better = has_i & self._first(ki, vi, kj, vj)
            j, kj = dr.select(better, zero + i if lit else i, j), dr.select(better, ki, kj)
            vj = dr.select(better, vi, vj) if vj is not None else None
        return j, kj, vj, has

    def sift_down(self, entry, size, m) -> "Heap":
        """Places ``entry`` at the root (whose entry was removed) within [0, size). The first
        child wins ties, then the parent's entry: equal keys keep their order."""
        k, v = entry[0], entry[1] if len(entry) > 1 else None
        if len(self.key) < 2:
            self.write(entry, 0, m)
            return self
        zero = dr.zeros(mi.UInt32, dr.width(m))
        # The first level apart, at literal indices: plain vector reads and write (module doc).
        j, kj, vj, has = self._best_child(0, size, m, zero)
        move = has & self._first(kj, vj, k, v)
        self._move(j, kj, vj, 0, move)
        at = dr.select(move, j, zero)
        # A hole without children ends the sift (module doc).
        go = move & (self.arity * at + 1 < size)

        def cond(*state):
            return state[-1]

        def body(*state):
            *locals_, at, go = state
            h = self.with_locals(*locals_)
            j, kj, vj, has = h._best_child(at, size, go, zero)
            move = has & self._first(kj, vj, k, v)
            h._move(j, kj, vj, at, move)
            at = dr.select(move, j, at)
            return *h.locals(), at, move & (self.arity * at + 1 < size)

        *locals_, at, _ = dr.while_loop((*self.locals(), at, go), cond, body,
                                        label="heap_sift_down")
        h = self.with_locals(*locals_)
        h.write(entry, at, m)
        return h


@dataclasses.dataclass
class FreeSlots:
    """Slot numbers for a heap whose entries keep their data in per-lane side arrays (the heap
    holds (key, slot)): a heap of ``count`` entries uses ``count`` slots, so slots below the
    heap's capacity suffice when a freed one is reused first (a per-lane stack of them)."""
    stack: dr.Local
    size: mi.UInt32

    @classmethod
    def alloc(cls, capacity: int, n: int) -> "FreeSlots":
        return cls(dr.alloc_local(mi.UInt32, capacity), dr.zeros(mi.UInt32, n))

    def locals(self):
        return self.stack, self.size

    def take(self, count, m):
        """A free slot where ``m``, for a heap of ``count`` entries: every slot below
        ``count + size`` has been handed out, those not on the stack are in use."""
        reuse = m & (self.size > 0)
        slot = dr.select(reuse, self.stack.read(self.size - 1, reuse), count)
        self.size = dr.select(reuse, self.size - 1, self.size)
        return slot

    def give(self, slot, m):
        self.stack.write(slot, self.size, m)
        self.size = dr.select(m, self.size + 1, self.size)


def pack_entry(key, low):
    """A heap entry as one UInt64, ordered like (key, low): the Float key's bits mapped to a
    monotonic UInt32 (sign bit set for keys >= 0, all bits flipped below) above a 32-bit word
    (a slot, a node id, or both). Sifts then move one word and compare it once; equal keys go
    by the low word."""
    bits = dr.reinterpret_array(mi.UInt32, key)
    ordered = dr.select(key >= 0, bits | 0x80000000, ~bits)
    return (mi.UInt64(ordered) << 32) | mi.UInt64(low)


def unpack_entry(e):
    """(key, low word) of a :func:`pack_entry` word."""
    hi = mi.UInt32(e >> 32)
    bits = dr.select(hi >= 0x80000000, hi & 0x7FFFFFFF, ~hi)
    return dr.reinterpret_array(mi.Float, bits), mi.UInt32(e & 0xFFFFFFFF)

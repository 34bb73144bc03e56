"""lightcuts.cut.heap against Python's heapq: random push/pop sequences per lane inside one
symbolic loop, binary, 4- and 8-ary, Float keys with slot values and packed UInt64 keys
(lightcuts.cut.heap.pack_entry) alone, with free slots reused (FreeSlots)."""
import heapq

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts  # noqa: F401
from lightcuts.cut.refine import CLAMP_KEY
from lightcuts.cut.heap import FreeSlots, Heap, pack_entry, unpack_entry

LANES, STEPS, CAP = 64, 60, 64


def reference(keys, pops):
    """Per lane: the keys popped, in order (a max-heap; a pop of an empty heap pushes)."""
    out = []
    for lane in range(keys.shape[1]):
        h, popped = [], []
        for t in range(keys.shape[0]):
            if pops[t, lane] and h:
                popped.append(-heapq.heappop(h))
            else:
                heapq.heappush(h, -float(keys[t, lane]))
        out.append(popped)
    return out


@pytest.mark.parametrize("arity", [2, 4, 8])
@pytest.mark.parametrize("packed", [False, True])
def test_heap_pops_in_key_order(arity, packed):
    rng = np.random.default_rng(arity + 10 * packed)
    special = rng.choice(np.float32([0.5, 2.0, 3e-30, 1e30, np.inf, CLAMP_KEY]), (STEPS, LANES))
    keys = np.where(rng.random((STEPS, LANES)) < 0.5, rng.random((STEPS, LANES)) * 10,
                    special).astype(np.float32)
    pops = rng.random((STEPS, LANES)) < 0.4
    kf, pf = mi.Float(keys.ravel()), mi.Bool(pops.ravel())
    heap = (Heap.alloc(CAP, payload=None, arity=arity, key=mi.UInt64, value=None) if packed
            else Heap.alloc(CAP, payload=None, arity=arity))
    slots = FreeSlots.alloc(CAP, LANES)
    lane = dr.arange(mi.UInt32, LANES)
    zero = dr.zeros(mi.UInt32, LANES)
    got = dr.full(mi.Float, np.nan, LANES * STEPS)

    def body(*state):
        *locs, stack, size, count, n_out, t = state
        h, fs = heap.with_locals(*locs), FreeSlots(stack, size)
        k = dr.gather(mi.Float, kf, t * LANES + lane)
        pop = dr.gather(mi.Bool, pf, t * LANES + lane) & (count > 0)
        top = h.read(zero, pop)
        key, slot = unpack_entry(top[0]) if packed else top
        dr.scatter(got, key, lane * STEPS + n_out, pop)
        n_out = dr.select(pop, n_out + 1, n_out)
        fs.give(slot, pop)
        last = h.read(count - 1, pop)
        count = dr.select(pop, count - 1, count)
        h = h.sift_down(last, count, pop & (count > 0))
        push = ~pop
        s = fs.take(count, push)
        h = h.sift_up((pack_entry(k, s),) if packed else (k, s), count, push)
        count = dr.select(push, count + 1, count)
        return *h.locals(), *fs.locals(), count, n_out, t + 1

    dr.while_loop((*heap.locals(), *slots.locals(), zero, zero, zero),
                  lambda *s: s[-1] < STEPS, body)
    got = np.array(got).reshape(LANES, STEPS)
    for lane_i, want in enumerate(reference(keys, pops)):
        np.testing.assert_array_equal(got[lane_i, :len(want)], np.float32(want))
        assert np.isnan(got[lane_i, len(want):]).all()


def test_pack_orders_like_keys_then_slots():
    keys = mi.Float([CLAMP_KEY, 0.0, 3e-30, 1.0, 1.0, np.inf])
    slots = mi.UInt32([9, 3, 2, 1, 7, 0])
    e = np.array(pack_entry(keys, slots))
    assert (e[1:] > e[:-1]).all()
    k, s = unpack_entry(mi.UInt64(e))
    np.testing.assert_array_equal(np.array(k), np.array(keys))
    np.testing.assert_array_equal(np.array(s), np.array(slots))


@pytest.mark.parametrize("cap", [1, 2, 3, 5])
def test_small_capacities(cap):
    """sift_down reads the root's children at literal indices: only those within capacity."""
    rng = np.random.default_rng(cap)
    keys = (rng.random((STEPS, LANES)) * 10).astype(np.float32)
    pops = rng.random((STEPS, LANES)) < 0.5
    kf, pf = mi.Float(keys.ravel()), mi.Bool(pops.ravel())
    heap = Heap.alloc(cap, payload=None, arity=4)
    lane = dr.arange(mi.UInt32, LANES)
    zero = dr.zeros(mi.UInt32, LANES)
    got = dr.full(mi.Float, np.nan, LANES * STEPS)

    def body(key, val, count, n_out, t):
        h = heap.with_locals(key, val)
        k = dr.gather(mi.Float, kf, t * LANES + lane)
        pop = (dr.gather(mi.Bool, pf, t * LANES + lane) | (count == cap)) & (count > 0)
        top, _ = h.read(zero, pop)
        dr.scatter(got, top, lane * STEPS + n_out, pop)
        n_out = dr.select(pop, n_out + 1, n_out)
        last = h.read(count - 1, pop)
        count = dr.select(pop, count - 1, count)
        h = h.sift_down(last, count, pop & (count > 0))
        push = ~pop
        h = h.sift_up((k, t), count, push)
        count = dr.select(push, count + 1, count)
        return *h.locals(), count, n_out, t + 1

    dr.while_loop((*heap.locals(), zero, zero, zero), lambda *s: s[-1] < STEPS, body)
    got = np.array(got).reshape(LANES, STEPS)
    for lane_i in range(LANES):
        h, want = [], []
        for t in range(STEPS):
            if (pops[t, lane_i] or len(h) == cap) and h:
                want.append(-heapq.heappop(h))
            else:
                heapq.heappush(h, -float(keys[t, lane_i]))
        np.testing.assert_array_equal(got[lane_i, :len(want)], np.float32(want))

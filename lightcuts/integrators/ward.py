"""Ward's adaptive shadow testing (Ward 1994; thesis A.4), the second baseline.

Every light's potential contribution ``L*_i = M·G·I`` is computed; lights are tested for
visibility in decreasing order of potential until the untested potential is below
``threshold × L_current``; the untested part is then added scaled by ``visibility_estimate``.

Sorting all lights per shading point is not possible in a lane's memory, so each lane keeps
its ``sorted_lights`` largest potentials in a min-heap in local memory (one pass over all
lights), heap-sorts them into decreasing order and tests them in that order. Should the
criterion still be unmet after those, the remaining (smaller) lights are tested in index
order, with the same stopping rule. Ties are broken by light index, so with threshold 0 every
light with a positive potential is tested: Ward then equals ``linear`` exactly.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.integrators.linear import clamp_vpls
from lightcuts.cut.heap import Heap
from lightcuts.lights.light_set import LightSet
from lightcuts.lights.evaluate import Attenuation, sample_any, sample_light, unshadowed
from lightcuts.lights.visibility import ShadowRays


def _greater(p1, i1, p2, i2):
    """Heap order: larger potential first, then smaller light index."""
    return (p1 > p2) | ((p1 == p2) & (i1 < i2))


def ward(shadow: ShadowRays, si, bsdf, lights: LightSet, active, threshold: float,
         v_est: float, k: int, atten: Attenuation, clamp: float):
    """Ward's estimate at ``si`` with V by ``shadow`` (module doc); tested counts a light's
    whole potential, so a partly visible one (a mask) adds its fraction to ``L`` only."""
    ctx = mi.BSDFContext()
    n = dr.width(active)
    zero = dr.zeros(mi.UInt32, n)
    # A min-heap of the k largest potentials (key: luminance, value: light, payload: M·G·I).
    heap = Heap.alloc(k, lambda p1, i1, p2, i2: _greater(p2, i2, p1, i1))
    size = dr.zeros(mi.UInt32, n)
    total = dr.zeros(mi.Color3f, n)  # Σ L* over every light (colour)

    # Pass 1: potentials of every light; keep the k largest.
    offsets = lights.offsets()
    for kind, group in lights.groups.items():
        count, off = len(group), offsets[kind]

        def cond(key, val, pay, size, total, i):
            return active & (i < count)

        def body(key, val, pay, size, total, i):
            h = heap.with_locals(key, val, pay)
            m = active & (i < count)
            s = sample_light(group, i, si, m, atten)
            c = unshadowed(bsdf, ctx, si, s, m)
            p = mi.luminance(c)
            j = i + off
            total[m] = total + c
            positive = m & (p > 0)
            grow = positive & (size < k)
            h = h.sift_up((p, j, c), size, grow)
            size[grow] = size + 1
            replace = positive & ~grow & _greater(p, j, key.read(zero, positive & ~grow),
                                                  val.read(zero, positive & ~grow))
            h = h.sift_down((p, j, c), size, replace)
            return (*h.locals(), size, total, i + 1)

        *locals_, size, total, _ = dr.while_loop(
            (*heap.locals(), size, total, dr.zeros(mi.UInt32, n)), cond, body,
            label=f"ward_potentials_{kind.label}")
        heap = heap.with_locals(*locals_)

    # Heap-sort the kept entries into decreasing order: repeatedly move the minimum to the end.
    def sort_cond(key, val, pay, end):
        return active & (end > 0)

    def sort_body(key, val, pay, end):
        h = heap.with_locals(key, val, pay)
        m = active & (end > 0)
        last, smallest = h.read(end, m), h.read(zero, m)
        h.write(smallest, end, m)
        h = h.sift_down(last, end, m)
        return (*h.locals(), end - 1)

    *locals_, _ = dr.while_loop((*heap.locals(), dr.select(size > 0, size - 1, 0)),
                                sort_cond, sort_body, label="ward_sort")
    heap = heap.with_locals(*locals_)
    tail = dr.select(size > 0, size - 1, 0)
    smallest_p, smallest_i, _ = heap.read(tail, size > 0)
    overflow = size == k  # lights smaller than the kept ones may exist

    # Pass 2: test in decreasing order until the untested potential is below threshold × L.
    L = dr.zeros(mi.Color3f, n)
    tested = dr.zeros(mi.Color3f, n)
    rays = dr.zeros(mi.Float, n)

    def unmet(L, tested):
        return mi.luminance(total - tested) > threshold * mi.luminance(L)

    def t_cond(key, val, pay, L, tested, rays, j):
        return active & (j < size) & unmet(L, tested)

    def t_body(key, val, pay, L, tested, rays, j):
        m = active & (j < size) & unmet(L, tested)
        c = pay.read(j, m)
        s = sample_any(lights, val.read(j, m), si, m, atten)
        L[m] = L + shadow.apply(c, shadow(s.ray, m))
        tested[m] = tested + c
        rays[m] = rays + 1
        return key, val, pay, L, tested, rays, j + 1

    *_, L, tested, rays, _ = dr.while_loop(
        (*heap.locals(), L, tested, rays, dr.zeros(mi.UInt32, n)), t_cond, t_body,
        label="ward_test_sorted")

    # Pass 3 (rare): lights below the kept ones, in index order, same stopping rule.
    for kind, group in lights.groups.items():
        count, off = len(group), offsets[kind]

        def r_cond(L, tested, rays, i):
            return active & overflow & (i < count) & unmet(L, tested)

        def r_body(L, tested, rays, i):
            m = active & overflow & (i < count) & unmet(L, tested)
            s = sample_light(group, i, si, m, atten)
            c = unshadowed(bsdf, ctx, si, s, m)
            p = mi.luminance(c)
            rest = m & (p > 0) & _greater(smallest_p, smallest_i, p, i + off)
            L[rest] = L + shadow.apply(c, shadow(s.ray, rest))
            tested[rest] = tested + c
            rays[rest] = rays + 1
            return L, tested, rays, i + 1

        L, tested, rays, _ = dr.while_loop((L, tested, rays, dr.zeros(mi.UInt32, n)), r_cond,
                                           r_body, label=f"ward_test_rest_{kind.label}")

    L += v_est * dr.maximum(total - tested, 0.0)
    return clamp_vpls(shadow, si, bsdf, lights, active, L, rays, atten, clamp)

"""Ward's adaptive shadow testing (Ward 1994; system.md §4, thesis A.5), the second baseline.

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

from .exhaustive import clamp_vpls
from .lights import LightSet
from .shading import Attenuation, sample_any, sample_light, unshadowed


def _greater(p1, i1, p2, i2):
    """Heap order: larger potential first, then smaller light index."""
    return (p1 > p2) | ((p1 == p2) & (i1 < i2))


def ward(scene, si, bsdf, lights: LightSet, active, threshold: float, v_est: float, k: int,
         atten: Attenuation, clamp: float):
    ctx = mi.BSDFContext()
    n = dr.width(active)
    pot = dr.alloc_local(mi.Float, k)
    idx = dr.alloc_local(mi.UInt32, k)
    col = dr.alloc_local(mi.Color3f, k)
    size = dr.zeros(mi.UInt32, n)
    total = dr.zeros(mi.Color3f, n)  # Σ L* over every light (colour)

    def sift_down(pot, idx, col, p, j, c, limit, m):
        """Min-heap sift-down of (p, j, c) from the root within [0, limit)."""
        at = dr.zeros(mi.UInt32, n)

        def cond(pot, idx, col, at, go):
            return go

        def body(pot, idx, col, at, go):
            l = 2 * at + 1
            r = l + 1
            has_l = go & (l < limit)
            has_r = go & (r < limit)
            pl, il = pot.read(l, has_l), idx.read(l, has_l)
            pr, ir = pot.read(r, has_r), idx.read(r, has_r)
            right = has_r & _greater(pl, il, pr, ir)  # the smaller child is on the right
            cp, ci = dr.select(right, pr, pl), dr.select(right, ir, il)
            cj = dr.select(right, r, l)
            move = has_l & _greater(p, j, cp, ci)
            pot.write(cp, at, move)
            idx.write(ci, at, move)
            col.write(col.read(cj, move), at, move)
            at = dr.select(move, cj, at)
            return pot, idx, col, at, move

        pot, idx, col, at, _ = dr.while_loop((pot, idx, col, at, m), cond, body,
                                             label="ward_sift_down")
        pot.write(p, at, m)
        idx.write(j, at, m)
        col.write(c, at, m)
        return pot, idx, col

    def sift_up(pot, idx, col, p, j, c, size, m):
        at = dr.select(m, size, 0)

        def cond(pot, idx, col, at, go):
            return go

        def body(pot, idx, col, at, go):
            parent = (at - 1) >> 1
            pp, pi = pot.read(parent, go), idx.read(parent, go)
            move = go & _greater(pp, pi, p, j)
            pot.write(pp, at, move)
            idx.write(pi, at, move)
            col.write(col.read(parent, move), at, move)
            at = dr.select(move, parent, at)
            return pot, idx, col, at, move & (at > 0)

        pot, idx, col, at, _ = dr.while_loop((pot, idx, col, at, m & (at > 0)), cond, body,
                                             label="ward_sift_up")
        pot.write(p, at, m)
        idx.write(j, at, m)
        col.write(c, at, m)
        return pot, idx, col

    # Pass 1: potentials of every light; keep the k largest.
    offsets = lights.offsets()
    for kind, group in lights.groups.items():
        count, off = len(group), offsets[kind]

        def cond(pot, idx, col, size, total, i):
            return active & (i < count)

        def body(pot, idx, col, size, total, i):
            m = active & (i < count)
            s = sample_light(group, i, si, m, atten)
            c = unshadowed(bsdf, ctx, si, s, m)
            p = mi.luminance(c)
            j = i + off
            total[m] = total + c
            positive = m & (p > 0)
            grow = positive & (size < k)
            pot, idx, col = sift_up(pot, idx, col, p, j, c, size, grow)
            size[grow] = size + 1
            root_p = pot.read(dr.zeros(mi.UInt32, n), positive & ~grow)
            root_i = idx.read(dr.zeros(mi.UInt32, n), positive & ~grow)
            replace = positive & ~grow & _greater(p, j, root_p, root_i)
            pot, idx, col = sift_down(pot, idx, col, p, j, c, size, replace)
            return pot, idx, col, size, total, i + 1

        pot, idx, col, size, total, _ = dr.while_loop(
            (pot, idx, col, size, total, dr.zeros(mi.UInt32, n)), cond, body,
            label=f"ward_potentials_{kind.label}")

    # Heap-sort the kept entries into decreasing order: repeatedly move the minimum to the end.
    def sort_cond(pot, idx, col, end):
        return active & (end > 0)

    def sort_body(pot, idx, col, end):
        m = active & (end > 0)
        zero = dr.zeros(mi.UInt32, n)
        p_end, i_end, c_end = pot.read(end, m), idx.read(end, m), col.read(end, m)
        p0, i0, c0 = pot.read(zero, m), idx.read(zero, m), col.read(zero, m)
        pot.write(p0, end, m)
        idx.write(i0, end, m)
        col.write(c0, end, m)
        pot, idx, col = sift_down(pot, idx, col, p_end, i_end, c_end, end, m)
        return pot, idx, col, end - 1

    pot, idx, col, _ = dr.while_loop((pot, idx, col, dr.select(size > 0, size - 1, 0)),
                                     sort_cond, sort_body, label="ward_sort")
    smallest_p = pot.read(dr.select(size > 0, size - 1, 0), size > 0)
    smallest_i = idx.read(dr.select(size > 0, size - 1, 0), size > 0)
    overflow = size == k  # lights smaller than the kept ones may exist

    # Pass 2: test in decreasing order until the untested potential is below threshold × L.
    L = dr.zeros(mi.Color3f, n)
    tested = dr.zeros(mi.Color3f, n)
    rays = dr.zeros(mi.Float, n)

    def unmet(L, tested):
        return mi.luminance(total - tested) > threshold * mi.luminance(L)

    def t_cond(pot, idx, col, L, tested, rays, j):
        return active & (j < size) & unmet(L, tested)

    def t_body(pot, idx, col, L, tested, rays, j):
        m = active & (j < size) & unmet(L, tested)
        c = col.read(j, m)
        s = sample_any(lights, idx.read(j, m), si, m, atten)
        visible = m & ~scene.ray_test(s.ray, m)
        L[visible] = L + c
        tested[m] = tested + c
        rays[m] = rays + 1
        return pot, idx, col, L, tested, rays, j + 1

    pot, idx, col, L, tested, rays, _ = dr.while_loop(
        (pot, idx, col, L, tested, rays, dr.zeros(mi.UInt32, n)), t_cond, t_body,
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
            visible = rest & ~scene.ray_test(s.ray, rest)
            L[visible] = L + c
            tested[rest] = tested + c
            rays[rest] = rays + 1
            return L, tested, rays, i + 1

        L, tested, rays, _ = dr.while_loop((L, tested, rays, dr.zeros(mi.UInt32, n)), r_cond,
                                           r_body, label=f"ward_test_rest_{kind.label}")

    L += v_est * dr.maximum(total - tested, 0.0)
    return clamp_vpls(scene, si, bsdf, lights, active, L, rays, atten, clamp)

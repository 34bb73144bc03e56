"""Reconstruction cuts: shadow rays shared between neighbouring pixels (Walter et al. 2005 §5,
Walter et al. 2005 §5 "Reconstruction cuts"; the thesis' future work on spatial coherence).

Full lightcuts are computed at a sparse grid of image samples — one ray through the centre of
every ``spacing``-th pixel in each direction — and each sample records, for every node whose
representative it queried, whether that representative was visible and its unoccluded estimate
I·M·G. Every pixel then refines its own cut exactly as lightcuts does (its own bounds, its own
M·G, its own stopping criterion), but asks the four grid samples around it before tracing a
shadow ray: if all of them that lie on the pixel's surface (below) queried that node and

- all saw it **occluded**, it contributes nothing — no ray;
- all saw it **visible** and each one's estimate is within ``tolerance`` (relative) of the
  pixel's own, it is visible — no ray; a node dimmer than the threshold × a sample's total
  needs no agreement of values from that sample (a wrong verdict cannot break the criterion);

otherwise (a sample disagrees or did not reach that node) the pixel traces the ray itself. A
sample whose whole cut was occluded votes "occluded" on every node. Because the pixel's cut, M
and G are its own, the only error beyond lightcuts' is a visibility the samples agree on and
the pixel does not see: an occluder (or a hole in one) thinner than ``spacing`` pixels that
falls between grid samples. Shadow edges stay sharp: a straight edge through a cell separates
its corners, which then disagree. A camera sample uses the grid cell of its pixel: with several
samples per pixel, a shadow edge within half a pixel of a cell's border may be placed on the
cell's side.

The samples on the pixel's surface are those whose normal is within ``COS_NORMAL`` of the
pixel's and whose offset from it lies within ``PLANE_SLOPE`` of their tangent plane
(scale-free: a depth discontinuity is rejected whatever the scene's size). A pixel traces every
ray itself (plain lightcuts: silhouettes, creases, thin objects) unless all four are, or three
whose triangle holds it: shading is interpolated between samples, never extrapolated beyond
them — a surface's edge may hide a contact shadow there (measured: extrapolating from two or
three samples at edges put 1–3% of the pixels of the GI Cornell box outside 2·t).

Each sample keeps its queries in a direct-mapped table of ``SLOTS`` entries (node id,
visibility and the estimate's luminance in one 64-bit word; a node hashing onto a used slot
overwrites it: a lost entry only costs a ray), slot-major so that the four samples around a
pixel share cache lines. The queries run in the refinement's SIMD loop, where every lane
executes every instruction: one merged table per grid cell (a single load per query) measured
slower on the LLVM backend than these four loads, for the merging kernel over every cell and
slot (~0.2 s at 256²).

:class:`Reconstruction` is the strategy the lightcuts integrator owns: it records the grid
samples of each batch (with the integrator's refinement and delta-chain functions, passed in)
and hands out the refiners that borrow from them.
"""
from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi

from typing import Callable

from lightcuts import memory
from lightcuts.cut.refine import Refiner
from lightcuts.integrators.base import delta_bsdfs

#: table entries per grid sample (a power of two; 8 bytes each). GI cuts hold ~700 nodes: 2048
#: slots lost 16% of the reuse there to collisions
SLOTS = 4096
_SLOT_BITS = SLOTS.bit_length() - 1
_EMPTY = 0xFFFFFFFF
#: a grid sample is on the pixel's surface if their normals are within ~26°...
COS_NORMAL = 0.9
#: ... and the offset between them is within ~14° of the sample's tangent plane
PLANE_SLOPE = 0.25


def _slot(node):
    # Fibonacci hashing: consecutive node ids (siblings) land far apart.
    return (node * 0x9E3779B1) >> (32 - _SLOT_BITS)


@dataclasses.dataclass
class Grid:
    """The sparse samples' positions on the film: grid point (gx, gy) is pixel
    (min(gx·spacing, W − 1), min(gy·spacing, H − 1)), so that the last row and column are
    covered."""
    spacing: int
    width: int
    height: int

    @property
    def columns(self) -> int:
        return -(-(self.width - 1) // self.spacing) + 1

    @property
    def rows(self) -> int:
        return -(-(self.height - 1) // self.spacing) + 1

    def pixels(self, rows: range):
        """Film pixel index (row-major) of each sample of grid rows ``rows``."""
        i = dr.arange(mi.UInt32, len(rows) * self.columns)
        gx, gy = i % self.columns, i // self.columns + rows.start
        x = dr.minimum(gx * self.spacing, self.width - 1)
        y = dr.minimum(gy * self.spacing, self.height - 1)
        return y * self.width + x

    def rows_for(self, start: int, count: int) -> range:
        """Grid rows around the pixels [start, start + count) (row-major): at least two, the
        corners of the cells those pixels lie in."""
        r0, r1 = start // self.width, (start + count - 1) // self.width
        return range(min(r0 // self.spacing, self.rows - 2),
                     min(r1 // self.spacing + 1, self.rows - 1) + 1)


@dataclasses.dataclass
class SparseSamples:
    """The recorded grid samples of grid rows ``rows`` (row-major, ``grid.columns`` a row)."""
    grid: Grid
    rows: range
    p: mi.Point3f
    n: mi.Normal3f
    valid: mi.Bool
    total: mi.Float   # luminance of the sample's lightcut estimate (emission included)
    blind: mi.Bool    # it traced shadow rays and all were occluded (total 0)
    #: per slot and sample (slot-major: the four samples around a pixel share cache lines):
    #: the luminance of the node's unoccluded estimate I·M·G (float bits) << 32 | node · 2 +
    #: visible, or _EMPTY
    table: mi.UInt64

    @classmethod
    def alloc(cls, grid: Grid, rows: range, si, active):
        n = len(rows) * grid.columns
        return cls(grid, rows, si.p, si.n, mi.Bool(active), dr.zeros(mi.Float, n),
                   dr.zeros(mi.Bool, n), dr.full(mi.UInt64, _EMPTY, n * SLOTS))

    def at(self, sample, node):
        return _slot(node) * (len(self.rows) * self.grid.columns) + sample

    def neighbours(self, pixel, si, active):
        """(sample index, whether it is on the pixel's surface) for the four grid samples
        around each lane's pixel, and whether the pixel lies within those that are: all four,
        or three whose triangle holds the pixel (shading is interpolated between samples,
        never extrapolated beyond them: an edge of the surface may hide a shadow there)."""
        g = self.grid
        px, py = pixel % g.width, pixel // g.width
        gx0, gy0 = px // g.spacing, py // g.spacing
        # The pixel's position in its cell, from the samples' pixel positions (the last
        # column and row are narrower cells).
        x0, y0 = gx0 * g.spacing, gy0 * g.spacing
        fx = mi.Float(px - x0) / mi.Float(dr.maximum(dr.minimum(x0 + g.spacing, g.width - 1)
                                                     - x0, 1))
        fy = mi.Float(py - y0) / mi.Float(dr.maximum(dr.minimum(y0 + g.spacing, g.height - 1)
                                                     - y0, 1))
        out, count = [], dr.zeros(mi.UInt32, dr.width(pixel))
        inside = mi.Bool(True)
        for dy in (0, 1):
            for dx in (0, 1):
                gx = dr.minimum(gx0 + dx, g.columns - 1)
                gy = dr.clip(mi.Int32(gy0 + dy) - self.rows.start, 0, len(self.rows) - 1)
                idx = mi.UInt32(gy) * g.columns + gx
                ok = active & dr.gather(mi.Bool, self.valid, idx, active)
                ps = dr.gather(mi.Point3f, self.p, idx, ok)
                ns = dr.gather(mi.Normal3f, self.n, idx, ok)
                off = si.p - ps
                ok &= (dr.dot(ns, si.n) >= COS_NORMAL) & \
                    (dr.abs(dr.dot(off, ns)) <= PLANE_SLOPE * dr.norm(off))
                out.append((idx, ok))
                count += dr.select(ok, 1, 0)
                # Without this corner, the other three's triangle holds the points at least
                # as near the opposite corner as the diagonal between the two others.
                u = fx if dx == 0 else 1.0 - fx
                v = fy if dy == 0 else 1.0 - fy
                inside &= ok | (u + v >= 1.0)
        return out, (count == 4) | ((count == 3) & inside)


class RecordingRefiner(Refiner):
    """Refines a grid sample's cut, writing every visibility query into its table."""

    def __init__(self, samples: SparseSamples, *args, **kw):
        super().__init__(*args, **kw)
        self.samples = samples
        self.sample = dr.arange(mi.UInt32, dr.width(samples.valid))

    def visibility(self, node, est, ray, active):
        vis = self.visible(ray, active)
        value = mi.UInt64(dr.reinterpret_array(mi.UInt32, mi.luminance(est)))
        word = (value << 32) | mi.UInt64(node * 2 + dr.select(vis, 1, 0))
        dr.scatter(self.samples.table, word, self.samples.at(self.sample, node), active)
        return vis, active


class ReconstructingRefiner(Refiner):
    """Refines a pixel's cut, taking a representative's visibility from the grid samples
    around it where they agree (module doc)."""

    def __init__(self, samples: SparseSamples, pixel, active, threshold, tolerance: float,
                 *args, **kw):
        super().__init__(*args, **kw)
        self.samples, self.tolerance = samples, tolerance
        near, self.enough = samples.neighbours(pixel, self.si, active)
        self.near = [(idx, ok, threshold * dr.gather(mi.Float, samples.total, idx, ok),
                      dr.gather(mi.Bool, samples.blind, idx, ok)) for idx, ok in near]

    def visibility(self, node, est, ray, active):
        s = self.samples
        y = mi.luminance(est)
        # Whether every sample on the pixel's surface so far says 'visible' / 'occluded'; a
        # sample is asked only while one of the two holds (most failing queries fail early
        # and load nothing more).
        seen = occluded = active & self.enough
        for idx, ok, dim, blind in self.near:
            ask = ok & (seen | occluded)
            word = dr.gather(mi.UInt64, s.table, s.at(idx, node), ask)
            e = mi.UInt32(word & 0xFFFFFFFF)
            v = dr.reinterpret_array(mi.Float, mi.UInt32(word >> 32))
            stored = (e >> 1) == node
            lit = (e & 1) == 1
            # A cluster below the threshold of the sample's total (``dim``) cannot break the
            # criterion even if its verdict is wrong; a brighter one needs estimates that agree.
            close = (dr.abs(v - y) <= self.tolerance * dr.maximum(v, y)) | \
                (dr.maximum(v, y) <= dim)
            seen = seen & (~ok | (stored & lit & close))
            # A sample whose whole cut was occluded votes 'occluded' on every node, also
            # those it did not reach.
            occluded = occluded & (~ok | (stored & ~lit) | (~stored & blind))
        known = seen | occluded
        trace = active & ~known
        vis = dr.select(known, seen, self.visible(ray, trace))
        return active & vis, trace


class Reconstruction:
    """Reconstruction cuts as a strategy of the lightcuts integrator (module doc).

    ``refine(scene, si, bsdf, active, pixel, make_refiner)`` is the integrator's lightcut at
    shading points ``si`` (film pixels ``pixel``) with the refiner that
    ``make_refiner(threshold, scene, forest, si, bsdf, material, atten)`` builds: the
    CutResult and the emission there. ``follow_delta(scene, sampler, si, active)`` follows
    camera rays through purely delta surfaces as the render does: (si, active). Per batch of
    pixels, :meth:`prepare` records the grid samples around them; :meth:`make_refiner` then
    gives the factory for the batch's pixels (None: plain lightcuts)."""

    def __init__(self, spacing: int, tolerance: float, refine: Callable,
                 follow_delta: Callable):
        self.spacing, self.tolerance = spacing, tolerance
        self.refine, self.follow_delta = refine, follow_delta
        self.samples: SparseSamples | None = None
        #: shadow rays the grid samples traced since :meth:`reset`
        self.sparse_rays = 0
        self._span = None

    def reset(self) -> None:
        """Forget the grid samples and zero the ray count (before and after a render)."""
        self.samples, self.sparse_rays, self._span = None, 0, None

    def max_batch_pixels(self) -> int:
        """Most pixels per batch: a table of SLOTS 8-byte entries per grid sample, within a
        quarter of the memory budget (the rest is the batch's own state)."""
        per_pixel = SLOTS * 8 / self.spacing ** 2
        return max(1, int(memory.BUDGET * memory.available_bytes() / 4 / per_pixel))

    def prepare(self, scene, sensor, start: int, count: int) -> None:
        """Records the grid samples around the pixels [start, start + count) (row-major in
        the film's crop); the same span again (the next pass of a one-batch render) keeps
        them."""
        size = sensor.film().crop_size()
        grid = Grid(self.spacing, int(size[0]), int(size[1]))
        span = (grid, start, count)
        if span == self._span:
            return
        self._span = span
        # A film one pixel wide or high has no cells (plain lightcuts there).
        if grid.columns > 1 and grid.rows > 1:
            self.samples, rays = record_grid(scene, sensor, grid, grid.rows_for(start, count),
                                             self.refine, self.follow_delta)
            self.sparse_rays += rays
        else:
            self.samples = None

    def make_refiner(self, pixel, active):
        """The refiner factory for the lanes ``pixel`` (``active``: those that may borrow),
        or None where the batch has no grid samples."""
        samples = self.samples
        if samples is None:
            return None

        def make(threshold, *args):
            return ReconstructingRefiner(samples, pixel, active, threshold, self.tolerance,
                                         *args)
        return make


def record_grid(scene, sensor, grid: Grid, rows: range, refine: Callable,
                follow_delta: Callable):
    """Lightcuts at the grid samples of ``rows`` (one ray through each grid pixel's centre,
    followed through delta chains), their visibility queries recorded; with the shadow rays
    they traced. ``refine`` and ``follow_delta``: as for :class:`Reconstruction`."""
    pixel = grid.pixels(rows)
    n = dr.width(pixel)
    pos = mi.Vector2f(mi.Vector2u(pixel % grid.width, pixel // grid.width)) + 0.5
    scale = dr.rcp(mi.ScalarVector2f(sensor.film().crop_size()))
    ray, _ = sensor.sample_ray_differential(sensor.shutter_open(), 0.5, pos * scale,
                                            mi.Point2f(0.5))
    si = scene.ray_intersect(mi.Ray3f(ray))
    active = mi.Bool(si.is_valid())
    if delta_bsdfs(scene)[0]:
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0, n)
        si, active = follow_delta(scene, sampler, si, active)
    samples = SparseSamples.alloc(grid, rows, si, active)
    res, base = refine(scene, si, si.bsdf(), active, pixel,
                       lambda threshold, *args: RecordingRefiner(samples, *args))
    samples.total = mi.luminance(res.L + base)
    samples.blind = active & (res.shadow_rays > 0) & (samples.total <= 0.0)
    # One kernel: evaluating the rays apart would run the refinement (and its table writes) a
    # second time.
    dr.eval(samples.p, samples.n, samples.valid, samples.total, samples.blind, samples.table,
            res.shadow_rays)
    return samples, int(dr.sum(mi.UInt64(res.shadow_rays))[0])

"""Lanes in pixel tiles: the order in which lock-step refinement should see its lanes.

The backends run a kernel's lanes in packets (16 on the LLVM backend with AVX-512, a warp of
32 on CUDA), and in a symbolic loop a packet runs until its last lane is done: it waits for
its longest cut. Neighbouring pixels have cuts of similar length, and a compact tile of them
more so than a run of one row, so refining the lanes in tiles of one packet's worth of
samples wastes fewer steps (Walter et al. 2005's cuts are per pixel: any lane order gives the
same cuts). :func:`tile_order` is the permutation, :class:`TileOrder` applies it and its
inverse to a batch's values.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import uints

#: lanes of a packet: the LLVM backend's vector width on AVX-512 (8 with AVX2, where a 16-lane
#: tile is two packets), CUDA's warp
PACKET = {"llvm": 16, "cuda": 32}


def packet_lanes() -> int:
    """Lanes a packet of the current variant's backend runs in lock-step."""
    return PACKET["cuda" if mi.variant().startswith("cuda") else "llvm"]


def tile_shape(lanes_per_pixel: int = 1, packet: int | None = None) -> tuple[int, int]:
    """(width, height) in pixels of a tile that holds one packet's lanes when each pixel has
    ``lanes_per_pixel`` consecutive lanes: a power of two of pixels, at most twice as wide as
    high (16 lanes, 1 per pixel: 4 × 4; 4 per pixel: 2 × 2; CUDA's 32: 8 × 4)."""
    pixels = max(1, (packet or packet_lanes()) // max(1, lanes_per_pixel))
    k = pixels.bit_length() - 1
    return 1 << ((k + 1) // 2), 1 << (k // 2)


def tile_keys(pixel: np.ndarray, width: int, shape=(4, 4)) -> np.ndarray:
    """Each row-major pixel's rank key in tile order: tiles row-major over the image, pixels
    row-major within a tile."""
    tw, th = shape
    p = np.asarray(pixel, np.int64)
    x, y = p % width, p // width
    tiles_x = -(-width // tw)
    return ((y // th) * tiles_x + x // tw) * (tw * th) + (y % th) * tw + x % tw


def tile_order(pixel, width: int, shape=(4, 4)) -> mi.UInt32:
    """The permutation that lists the lanes (their row-major pixels ``pixel``, in an image
    ``width`` wide) in ``shape`` pixel tiles: lane i of the result is lane ``order[i]``. A
    stable sort on the host, so the lanes of one pixel keep their order and stay together."""
    return uints(_order(pixel, width, shape))


def _order(pixel, width: int, shape) -> np.ndarray:
    return np.argsort(tile_keys(np.array(pixel), width, shape), kind="stable").astype(np.uint32)


class TileOrder:
    """A batch's lanes in tile order (:func:`tile_order` for pixels ``pixel`` with
    ``lanes_per_pixel`` consecutive lanes each): :meth:`tiled` gathers values into that order,
    :meth:`back` returns results to the batch's own."""

    def __init__(self, pixel, width: int, lanes_per_pixel: int = 1):
        order = _order(pixel, width, tile_shape(lanes_per_pixel))
        back = np.empty_like(order)
        back[order] = np.arange(len(order), dtype=np.uint32)
        self.order, self.inverse = uints(order), uints(back)

    def tiled(self, value):
        """``value`` (any Dr.Jit type or struct, or None) with its lanes in tile order; a
        width-1 value is the same for every lane and stays as it is."""
        return _gather(value, self.order)

    def back(self, value):
        """The inverse of :meth:`tiled`."""
        return _gather(value, self.inverse)


def _gather(value, index):
    if value is None or isinstance(value, (bool, int, float)) or dr.width(value) == 1:
        return value
    return dr.gather(type(value), value, index)

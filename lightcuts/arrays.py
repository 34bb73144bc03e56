"""Host (numpy) arrays → Dr.Jit arrays that keep kernels cacheable.

Dr.Jit takes a numpy buffer as a kernel input as it is, and the generated code states the
buffer's alignment: the same kernel fed from a 16-byte-aligned buffer in one frame and a
64-byte-aligned one in the next hashes differently and is compiled again (measured: ~0.1–0.2 s
per kernel, a dozen kernels per crowd frame). Copying into 64-byte-aligned host memory first
makes every upload look alike.
"""
from __future__ import annotations

import mitsuba as mi
import numpy as np

ALIGN = 64


def aligned(a: np.ndarray, dtype) -> np.ndarray:
    """A C-contiguous copy of ``a`` as ``dtype`` whose data starts on an ALIGN-byte boundary."""
    a = np.asarray(a, dtype)
    raw = np.empty(a.nbytes + ALIGN, np.uint8)
    start = (-raw.ctypes.data) % ALIGN
    out = raw[start:start + a.nbytes].view(dtype).reshape(a.shape)
    out[...] = a
    return out


def floats(a) -> mi.Float:
    return mi.Float(aligned(np.ravel(a), np.float32))


def uints(a) -> mi.UInt32:
    return mi.UInt32(aligned(np.ravel(a), np.uint32))


def uint64s(a) -> mi.UInt64:
    return mi.UInt64(aligned(np.ravel(a), np.uint64))


def vec3(cls, a):
    """An (N, 3) array as a Dr.Jit 3-vector type (``mi.Point3f``, ``mi.Color3f``, ...)."""
    a = np.asarray(a).reshape(-1, 3)
    return cls(*(floats(a[:, i]) for i in range(3)))

"""Which camera sample positions can see an emitter directly: the pixels the emission samples
(``emission_spp``) need to visit at all. A camera ray sees emission only where it hits an area
emitter or escapes to the environment, so with a pinhole camera and no environment the positions
are those whose pixel square meets the screen projection of an emitter shape's bounding box
(clipped to the near plane). On a street of sub-pixel lamps that is a few percent of the
pixels, and the emission rays spent elsewhere would all return zero. The projection is fitted to
the sensor's own ``sample_ray`` (so crop windows and principal-point offsets are Mitsuba's, not
re-derived) and checked to be a pinhole one; any other sensor, or an environment emitter, gives
every position. The boxes are conservative and each rectangle is grown by :data:`SLACK` against
float rounding."""
from __future__ import annotations

import mitsuba as mi
import numpy as np

#: pixels each rectangle is grown by against rounding (the projection is evaluated in float64,
#: the rays in float32: ~1e-7 of the image's width)
SLACK = 0.01

#: the 12 edges of a box, as pairs of its corners numbered by bits (x, y, z)
_EDGES = np.array([(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit])


def emitter_boxes(scene) -> np.ndarray | None:
    """The boxes (n, 2, 3) of the emitters a camera ray can hit (the area emitters' shapes);
    None where a camera ray may see emission that no box bounds (an environment, an emitter
    of another kind, a box that is not finite). They depend on the scene alone, the positions
    on the camera too: a path tracer rendering frames of one scene keeps them (one loop over
    the emitters: ~50 ms for 10,000)."""
    if scene.environment() is not None:
        return None
    boxes = []
    for e in scene.emitters():
        flags = e.flags()
        if mi.has_flag(flags, mi.EmitterFlags.Delta):
            continue  # a point or a direction: no camera ray hits it
        if not mi.has_flag(flags, mi.EmitterFlags.Surface) or e.get_shape() is None:
            return None
        b = e.bbox()
        boxes.append(tuple(b.min) + tuple(b.max))
    boxes = np.array(boxes, np.float64).reshape(-1, 2, 3)
    return boxes if np.isfinite(boxes).all() else None


def emitter_positions(boxes, sensor, grid, dilate: int = 0) -> np.ndarray | None:
    """Sorted indices of the positions of ``grid`` (a :class:`~lightcuts.integrators.base.
    SampleGrid`: row-major, border included) whose pixel, grown by ``dilate`` pixels, may show
    one of the emitter ``boxes`` (:func:`emitter_boxes`) to a camera ray; None where every
    position may (``boxes`` None, a sensor that is not a pinhole camera)."""
    if boxes is None or sensor.class_name() != "PerspectiveCamera" \
            or sensor.needs_aperture_sample():
        return None
    project = _pinhole(sensor)
    if project is None:
        return None
    mask = np.zeros((grid.rows, grid.columns), bool)
    if len(boxes):
        lo, hi, seen = _screen_rects(boxes, *project)
        lo = np.floor(lo[seen] - SLACK).astype(np.int64) - dilate + grid.border
        hi = np.floor(hi[seen] + SLACK).astype(np.int64) + dilate + grid.border
        size = np.array([grid.columns, grid.rows])
        lo, hi = np.clip(lo, 0, size), np.clip(hi + 1, 0, size)  # hi: exclusive
        keep = (lo < hi).all(axis=1)
        _fill(mask, lo[keep], hi[keep])
    return np.flatnonzero(mask.ravel()).astype(np.uint32)


def _pinhole(sensor):
    """(world → camera 4×4 matrix, near clip, [A, B] per axis) with raster position
    (x/z − B) / A × crop size for a camera-space point (x, y, z), fitted to three of the sensor's
    rays; None if the rays do not share an origin or do not follow that map (not a pinhole)."""
    to_world = np.array(sensor.world_transform().matrix, np.float64).reshape(4, 4)
    to_camera = np.linalg.inv(to_world)
    u = mi.Point2f([0.0, 1.0, 0.3], [0.0, 1.0, 0.8])
    ray, _ = sensor.sample_ray(sensor.shutter_open(), 0.5, u, mi.Point2f(0.5))
    d = np.stack([np.array(c, np.float64) for c in ray.d], axis=1)
    o = np.stack([np.array(c, np.float64) for c in ray.o], axis=1)
    d = d @ to_camera[:3, :3].T
    o = np.c_[o, np.ones(3)] @ to_camera.T
    if np.any(d[:, 2] <= 0):
        return None
    t = d[:, :2] / d[:, 2:]
    scale = t[1] - t[0]
    if np.any(np.abs(scale) < 1e-12):
        return None
    # The rays start on the near plane, on the line from the camera's centre.
    back = o[:, :3] - d * (o[:, 2:3] / d[:, 2:3])
    pred = t[0] + scale * np.array([0.3, 0.8])
    if np.abs(back).max() > 1e-4 * (1 + np.abs(o[:, :3]).max()) or \
            np.abs(pred - t[2]).max() > 1e-4 * (np.abs(t).max() + 1e-3):
        return None
    size = np.array(sensor.film().crop_size(), np.float64)
    return to_camera, float(sensor.near_clip()), scale / size, t[0]


def _screen_rects(boxes, to_camera, near, a, b):
    """(raster min, raster max, visible) of each box (n, 2, 3) clipped to z ≥ near: the
    extremes of x/z and y/z over a convex polytope are at its vertices, the corners in front
    of the plane and the points where the edges cross it."""
    bits = np.arange(8)
    corners = np.stack([boxes[:, (bits >> k) & 1, k] for k in range(3)], axis=2)  # (n, 8, 3)
    cam = corners @ to_camera[:3, :3].T + to_camera[:3, 3]
    z_clip = near * (1 - 1e-3)
    p0, p1 = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    dz = p1[..., 2] - p0[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z_clip - p0[..., 2]) / dz
    crossing = (s >= 0) & (s <= 1) & (dz != 0)
    cross = p0 + np.where(crossing, s, 0)[..., None] * (p1 - p0)
    verts = np.concatenate([cam, cross], axis=1)
    valid = np.concatenate([cam[..., 2] >= z_clip, crossing], axis=1)
    z = np.maximum(verts[..., 2:3], z_clip)
    raster = (verts[..., :2] / z - b) / a
    lo = np.where(valid[..., None], raster, np.inf).min(axis=1)
    hi = np.where(valid[..., None], raster, -np.inf).max(axis=1)
    # a negative scale (a mirrored camera) swaps the ends
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    seen = valid.any(axis=1) & np.isfinite(lo).all(axis=1) & np.isfinite(hi).all(axis=1)
    return lo, hi, seen


def _fill(mask, lo, hi):
    """Sets mask[y0:y1, x0:x1] for each rectangle, by a 2-D difference array."""
    h, w = mask.shape
    acc = np.zeros((h + 1, w + 1), np.int32)
    for (x, y), sign in (((lo[:, 0], lo[:, 1]), 1), ((hi[:, 0], hi[:, 1]), 1),
                         ((hi[:, 0], lo[:, 1]), -1), ((lo[:, 0], hi[:, 1]), -1)):
        np.add.at(acc, (y, x), sign)
    mask |= acc.cumsum(0).cumsum(1)[:h, :w] > 0

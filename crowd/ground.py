"""The ground of any Mitsuba scene: its up axis, the shape the agents walk on, and its
furniture, found with rays so that a scene works as downloaded (no ids needed).

- Up axis: ``y`` or ``z``, given, or the one the camera's up vector points along most.
- Ground shape: named by id, by index in ``scene.shapes()`` (Mitsuba's order) or by mesh file
  name; by default the shape with id ``floor``, else the one with the largest upward-facing
  area seen by a grid of rays cast down through the scene's bounding box (every surface along
  each ray counts, so a ceiling above the floor does not hide it).
- Occupancy: a grid over the ground's box whose cells are blocked where a ray up from just
  above the ground hits anything within the agents' height or leaves a closed object through
  its top (furniture taller than the agents), or where a ray down does not meet the ground
  (crowd/walkable.py uses it).
"""
from __future__ import annotations

import re

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import vec3

from .motion import BASES, Region
from .walkable import Walkable

#: rays per axis of the automatic ground search
SEARCH_RAYS = 96
#: surfaces along one search ray that are looked at (the ray continues past each)
SEARCH_DEPTH = 8
#: a surface faces up when its normal is within ~37° of the up axis
UP_COSINE = 0.8
#: occupancy cells per agent radius, and at most this many cells along the region's longer side
CELLS_PER_RADIUS, MAX_CELLS = 4, 256


def detect_up(sensor) -> str:
    """``y`` or ``z``: the world axis closest to the camera's up vector."""
    up = np.array(sensor.world_transform().matrix).reshape(4, 4)[:3, 1]
    return "z" if abs(up[2]) > abs(up[1]) else "y"


def _mesh_name(shape) -> str:
    match = re.search(r'name = "([^"]*)"', str(shape))
    return match.group(1) if match else ""


def describe(scene) -> str:
    """The shapes as ``--region`` can name them."""
    parts = []
    for i, s in enumerate(scene.shapes()):
        name = s.id() or _mesh_name(s)
        parts.append(f"{i} ({name or s.class_name()})")
    return ", ".join(parts) or "none"


def ground_index(scene, spec: str | None, up: str, path: str) -> int:
    """Index in ``scene.shapes()`` of the ground shape (see module doc)."""
    shapes = scene.shapes()
    ids = [s.id() for s in shapes]
    if spec is None:
        return ids.index("floor") if "floor" in ids else _largest_upward(scene, up, path)
    if spec in ids:
        return ids.index(spec)
    if spec.isdigit() and int(spec) < len(shapes):
        return int(spec)
    names = [_mesh_name(s) for s in shapes]
    hits = [i for i, n in enumerate(names) if n and (n == spec or n.rsplit("/", 1)[-1] == spec)]
    if len(hits) == 1:
        return hits[0]
    why = "several shapes share that file name" if hits else "no shape has that id, index " \
        "or file name"
    raise ValueError(f"crowd: region {spec!r}: {why} in scene {path}; its shapes: "
                     f"{describe(scene)}")


def _largest_upward(scene, up: str, path: str) -> int:
    basis = BASES[up]
    box = scene.bbox()
    lo, hi = basis.T @ np.array(box.min), basis.T @ np.array(box.max)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    t = (np.arange(SEARCH_RAYS) + 0.5) / SEARCH_RAYS
    gx, gz = np.meshgrid(lo[0] + t * (hi[0] - lo[0]), lo[2] + t * (hi[2] - lo[2]))
    extent = float(np.max(hi - lo))
    local = np.stack([gx.ravel(), np.full(gx.size, hi[1] + 0.01 * extent), gz.ravel()], 1)
    origin = vec3(mi.Point3f, local @ basis.T)
    down = mi.Vector3f(*map(float, -basis[:, 1]))
    shapes = scene.shapes()
    area = np.zeros(len(shapes))
    active = dr.full(mi.Bool, True, gx.size)
    for _ in range(SEARCH_DEPTH):
        si = scene.ray_intersect(mi.Ray3f(origin, down), active)
        active = si.is_valid()
        if not dr.any(active):
            break
        facing = active & (dr.dot(si.n, -down) > UP_COSINE)
        for k, shape in enumerate(shapes):
            area[k] += dr.count(facing & (si.shape == mi.ShapePtr(shape)))[0]
        origin = si.p + down * (1e-4 * extent)
    emitting = np.array([s.emitter() is not None for s in shapes], bool)
    area[emitting] = 0
    if not area.max() > 0:
        raise ValueError(f"crowd: region: no upward-facing ({up}-up) surface found in scene "
                         f"{path}; name the ground with --region (shapes: {describe(scene)})"
                         " or give the up axis")
    return int(np.argmax(area))


def region_of(shape, up: str, name: str) -> Region:
    """The shape's bounding box in the ground frame; the floor height is its top."""
    basis = BASES[up]
    box = shape.bbox()
    a, b = basis.T @ np.array(box.min), basis.T @ np.array(box.max)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    if not (hi[0] > lo[0] and hi[2] > lo[2]):
        raise ValueError(f"crowd: region {name} has no extent on the ground ({up}-up)")
    return Region(float(lo[0]), float(hi[0]), float(lo[2]), float(hi[2]), float(hi[1]), up)


def occupancy(scene, region: Region, radius: float, height: float) -> Walkable:
    """The walkability grid of ``region`` (module doc) for agents of ``height``."""
    w, d = region.size
    cell = max(radius / CELLS_PER_RADIUS, max(w, d) / MAX_CELLS)
    nx, nz = max(1, int(np.ceil(w / cell))), max(1, int(np.ceil(d / cell)))
    grid = Walkable(region.x0, region.z0, cell, np.zeros((nz, nx), bool))
    c = grid.centres()
    eps = 1e-3 * max(w, d)
    basis = region.basis
    local = np.stack([c[:, 0], np.full(len(c), region.y + eps), c[:, 1]], 1)
    origin = vec3(mi.Point3f, local @ basis.T)
    up = mi.Vector3f(*map(float, basis[:, 1]))
    # Blocked: a surface within the agents' height, or, further up, one whose normal points
    # up, which the ray leaves through: the cell is inside something standing on the ground.
    hit = scene.ray_intersect(mi.Ray3f(origin, up))
    above = hit.is_valid() & ((hit.t <= height) | (dr.dot(hit.n, up) > 0))
    # (Ray3f's third positional argument is the time: maxt through the copy constructor)
    ground = scene.ray_test(mi.Ray3f(mi.Ray3f(origin, -up), 3 * eps))
    grid.blocked = (np.array(above) | ~np.array(ground)).reshape(nz, nx)
    return grid

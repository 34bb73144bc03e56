"""The perceptual threshold map from feeler rays (thesis ch. 2 "Feeler rays → threshold map",
thesis 2.2.3, 4.2.3).

From each pixel's primary hit, ``K`` feeler rays (13 by default) leave over the hemisphere of
the shading normal along fixed, stratified cosine-distributed directions. A ray counts only if
its first hit is an agent closer than ``d_max``; each agent counts once, at its nearest hit.
From the distinct agents a pixel sees (distance ``t_a``, weight ``w_a = 1 − t_a/d_max``):

- *depth in crowd* ``D = Σ_a w_a / K`` — how many neighbours, and how close;
- *motion disparity* ``M = Σ_a w_a·|v_a − v_0| / (2·v_max·Σ_a w_a)`` — how differently they move
  from the shaded surface itself (``v_0`` is the velocity of the pixel's own agent, 0 on static
  geometry); direction and speed both enter through the velocity difference;

``complexity = clip(w_depth·D + w_motion·M, 0, 1)`` and ``threshold = t_min + (t_max −
t_min)·complexity``: where the crowd is dense and moves incoherently, errors are hard to see
and the cut may be coarser. Pixels that see no surface get ``t_max`` (nothing is shaded there).

Rays are traced by Mitsuba (``ray_intersect_preliminary``: no surface interaction needed);
the per-pixel reduction over the K feelers is numpy on (pixels, K) arrays.
"""
from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import vec3


def feeler_directions(k: int) -> np.ndarray:
    """(K, 3) fixed local directions (z = normal): a cosine-weighted Fibonacci spiral, so that
    every pixel samples its hemisphere the same stratified way (no noise in the map)."""
    i = np.arange(k) + 0.5
    r = np.sqrt(i / k)  # cosine-weighted: uniform on the disc, projected up
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - r * r)], -1)


@dataclasses.dataclass
class ThresholdMap:
    threshold: np.ndarray  # (H, W) per-pixel Lightcuts threshold
    depth: np.ndarray  # (H, W) depth-in-crowd term D
    motion: np.ndarray  # (H, W) motion-disparity term M
    agents_seen: np.ndarray  # (H, W) distinct agents hit


def primary_hits(scene, sensor):
    """The surface seen through each pixel centre (row-major), for the map."""
    film = sensor.film()
    w, h = (int(v) for v in film.crop_size())
    idx = dr.arange(mi.UInt32, w * h)
    pos = (mi.Vector2f(mi.Vector2u(idx % w, idx // w)) + 0.5) / mi.ScalarVector2f(w, h)
    ray, _ = sensor.sample_ray(0.0, 0.0, pos, mi.Point2f(0.5))
    return scene.ray_intersect(ray), (h, w)


def threshold_map(scene, sensor, agents_shape, agent_of, velocity: np.ndarray,
                  max_speed: float, *, feelers: int = 13, d_max: float = 0.5,
                  w_depth: float = 1.0, w_motion: float = 1.0, t_min: float = 0.01,
                  t_max: float = 0.06) -> ThresholdMap:
    """The map for the crowd as posed in ``scene`` now (see module doc); ``velocity`` is the
    agents' (N, 2) velocity in the floor plane (x, z); ``agent_of`` maps triangles of the
    agents' mesh to agents (crowd.agents.Layout.agent_of)."""
    si, (h, w) = primary_hits(scene, sensor)
    agent_ptr = mi.ShapePtr(agents_shape)
    valid = si.is_valid()
    own = np.where(np.array(valid & (si.shape == agent_ptr)),
                   agent_of(np.array(si.prim_index, np.int64)), -1)
    # All feelers of all pixels in one launch: lane i is feeler i % K of pixel i // K.
    lane = dr.arange(mi.UInt32, h * w * feelers)
    pixel = lane // feelers
    hit_si = dr.gather(mi.SurfaceInteraction3f, si, pixel)
    d = vec3(mi.Vector3f, feeler_directions(feelers))
    local = dr.gather(mi.Vector3f, d, lane % feelers)
    # Feelers leave on the side the camera sees.
    local.z = dr.mulsign(local.z, mi.Frame3f.cos_theta(hit_si.wi))
    ray = hit_si.spawn_ray(hit_si.sh_frame.to_world(local))
    ray.maxt = d_max
    live = dr.gather(mi.Bool, valid, pixel)
    pi = scene.ray_intersect_preliminary(ray, active=live)
    hit = np.array(live & pi.is_valid() & (pi.shape == agent_ptr)).reshape(-1, feelers)
    agents = np.where(hit, agent_of(np.array(pi.prim_index, np.int64)).reshape(-1, feelers),
                      -1)
    dist = np.where(hit, np.array(pi.t).reshape(-1, feelers), np.inf)
    return reduce_feelers(agents, dist, own, velocity, max_speed, d_max, w_depth, w_motion,
                          t_min, t_max, np.array(valid), (h, w))


def reduce_feelers(agents, dist, own, velocity, max_speed, d_max, w_depth, w_motion, t_min,
                   t_max, valid, shape) -> ThresholdMap:
    """The map from each pixel's feeler hits (agents (P, K), -1 for none; distances (P, K))."""
    p, k = agents.shape
    # One hit per agent, the nearest: a feeler is dropped if another feeler of the pixel hit
    # the same agent nearer (ties: the lower feeler index wins).
    same = (agents[:, :, None] == agents[:, None, :]) & (agents[:, :, None] >= 0)
    nearer = (dist[:, None, :] < dist[:, :, None]) | \
        ((dist[:, None, :] == dist[:, :, None]) & (np.arange(k)[None, :] < np.arange(k)[:, None]))
    first = (agents >= 0) & ~np.any(same & nearer, axis=2)
    weight = np.where(first, 1.0 - np.minimum(dist, d_max) / d_max, 0.0)
    depth = weight.sum(1) / k
    v = velocity[np.maximum(agents, 0)]
    v0 = np.where((own >= 0)[:, None], velocity[np.maximum(own, 0)], 0.0)
    diff = np.linalg.norm(v - v0[:, None, :], axis=2)
    wsum = weight.sum(1)
    motion = np.where(wsum > 0, (weight * diff).sum(1) / np.maximum(wsum, 1e-30), 0.0) / \
        (2.0 * max_speed)
    complexity = np.clip(w_depth * depth + w_motion * motion, 0.0, 1.0)
    threshold = np.where(valid, t_min + (t_max - t_min) * complexity, t_max)
    as_image = lambda x: np.asarray(x, np.float32).reshape(shape)
    return ThresholdMap(as_image(threshold), as_image(depth), as_image(motion),
                        as_image(first.sum(1)))

"""Instant radiosity: virtual point lights by particle tracing (thesis ch. 2 "VPL generation",
thesis A.3, 2.2.2).

Light paths start at the scene's emitters: every emitter gets a stratified share of the
``vpls`` paths proportional to its power (estimated from a pilot batch of its emission rays,
whose weights are power estimates); the rays come from ``emitter.sample_ray``, for infinite
emitters from :func:`emission_rays`' own disk sampling (Mitsuba's is wrong under a rotated
``envmap``). A path carries flux Φ (the ray weight over the emitter's path count); at every
surface hit it deposits a VPL and continues by BSDF sampling (importance transport),
with Russian roulette after the second bounce, up to ``max_depth`` hits.

A VPL is a cosine-weighted point light: from a surface hit with flux Φ the reflected radiant
intensity towards ω is Φ·f·cos θ_ω, so a diffuse surface gives ``I = Φ·ρ/π``
(thesis A.3: "power = G·M·I of the previous vertex", the flux Φ being that G·M·I carried along).
Non-diffuse surfaces: the VPL keeps only the surface's *diffuse* component (measured through
Mitsuba with only diffuse lobes enabled, as the material bounds do); the glossy part of the
reflected light is dropped from the VPL (a bias: glossy-to-anything transport is missing),
while the path itself still continues through the full BSDF. Purely specular hits deposit
nothing and the path goes on, so caustic paths feed later VPLs. Measured (one-bounce indirect
light of a small room against Mitsuba's path tracer, 20k paths, no clamping): diffuse floor
−3% (discretisation), ``roughplastic`` floor −6% (its glossy coat dropped), fully glossy
``roughconductor`` floor −57% (no VPLs on it at all). The same ``seed`` gives the same VPLs.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats, uint64s
from lightcuts.lights.emitters import ordered_emitters
from lightcuts.lights.light_set import Kind, PointLights

PILOT = 4096
RR_DEPTH = 2  # bounces before Russian roulette starts


def _u(rng, n):
    return floats(rng.random(n, dtype=np.float32) * np.float32(1 - 2**-24))


def emission_rays(scene, emitter, n: int, rng):
    """``n`` emission rays of ``emitter`` and their weights (flux estimates). Infinite
    emitters (``envmap``, ``constant``, ``directional``) are sampled here: the direction by
    the emitter's own ``sample_direction`` (the map's importance; independent of the
    reference point), the origin uniform on the disk of the scene's bounding sphere
    perpendicular to it, weight L/pdf · πR². Mitsuba 3.9.1's ``envmap.sample_ray`` places
    the origins off that disk under a rotating ``to_world`` (VPLs 1.4× too bright,
    measured). Other emitters use their ``sample_ray``."""
    u = lambda: mi.Point2f(_u(rng, n), _u(rng, n))
    if not mi.has_flag(emitter.flags(), mi.EmitterFlags.Infinite):
        return emitter.sample_ray(0.0, _u(rng, n), u(), u())
    sphere = scene.bbox().bounding_sphere()
    centre, radius = mi.Point3f(sphere.center), max(float(sphere.radius), 1e-6)
    it = dr.zeros(mi.Interaction3f, n)
    it.p = centre
    ds, weight = emitter.sample_direction(it, u())
    towards = mi.Vector3f(ds.d)
    disk = mi.warp.square_to_uniform_disk_concentric(u())
    origin = centre + radius * (towards + mi.Frame3f(towards).to_world(
        mi.Vector3f(disk.x, disk.y, 0.0)))
    weight = dr.select(ds.pdf > 0, weight, 0.0) * (dr.pi * radius * radius)
    return mi.Ray3f(origin, -towards), mi.Color3f(weight)


def emitter_powers(scene, rng) -> np.ndarray:
    """Luminance of each emitter's total emitted power (pilot estimate)."""
    powers = []
    for e in ordered_emitters(scene):
        _, w = emission_rays(scene, e, PILOT, rng)
        powers.append(max(float(dr.mean(mi.luminance(mi.Color3f(w)))[0]), 0.0))
    return np.array(powers)


def generate_vpls(scene, n_paths: int, max_depth: int = 5, seed: int = 0) -> PointLights:
    """VPLs of ``n_paths`` light paths (see module doc); kind VPL."""
    return generate_vpl_groups(scene, n_paths, max_depth, seed)[Kind.VPL]


def generate_vpl_groups(scene, n_paths: int, max_depth: int = 5, seed: int = 0,
                        dynamic_shapes=(), skip_dynamic_first_hit: bool = False):
    """VPLs of ``n_paths`` light paths, split by where they landed: ``{Kind.VPL: on static
    geometry, Kind.VPL_DYNAMIC: on ``dynamic_shapes``}`` (thesis ch. 2: two trees). With
    ``skip_dynamic_first_hit``, a path whose first hit is a dynamic shape ends there without a
    VPL: the caller represents that light (direct light arriving on moving geometry) by
    VPLs of its own (the crowd framework's stable candidates)."""
    ray, phi, sampler = emission_paths(scene, n_paths, seed)
    return trace_paths(scene, ray, phi, sampler, max_depth, dynamic_shapes,
                       skip_dynamic_first_hit)


def emission_paths(scene, n_paths: int, seed: int):
    """The first rays of ``n_paths`` light paths, their flux and one random stream per path."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5E1]))
    emitters = ordered_emitters(scene)
    power = emitter_powers(scene, rng)
    if not power.sum() > 0:
        raise ValueError("vpls: the scene's emitters emit no power; no VPLs can be traced")
    cdf = np.cumsum(power) / power.sum()
    strata = (np.arange(n_paths) + rng.random(n_paths)) / n_paths
    counts = np.bincount(np.minimum(np.searchsorted(cdf, strata, side="right"), len(cdf) - 1),
                         minlength=len(cdf))
    origins, flux = [], []
    for e, count in zip(emitters, counts):
        if count == 0:
            continue
        ray, w = emission_rays(scene, e, int(count), rng)
        # A point light's origin and a uniform emitter's weight come back as single values:
        # widen them to the paths (concatenation does not broadcast).
        widen = dr.zeros(mi.Vector3f, int(count))
        origins.append(mi.Ray3f(ray.o + widen, ray.d + widen))
        flux.append(mi.Color3f(w) / float(count) + dr.zeros(mi.Color3f, int(count)))
    ray = _concat_rays(origins)
    phi = mi.Color3f(*(dr.concat([f[c] for f in flux]) if len(flux) > 1 else flux[0][c]
                       for c in range(3)))
    n = int(counts.sum())
    return ray, phi, path_streams(n, rng)


def path_streams(n: int, rng) -> mi.PCG32:
    """One random stream per path: a shared stream would make every path take the same
    decisions."""
    return mi.PCG32(n, initstate=uint64s(rng.integers(0, 2**63, dtype=np.uint64)),
                    initseq=dr.arange(mi.UInt64, n))


def trace_paths(scene, ray, phi, sampler, max_depth: int, dynamic_shapes=(),
                skip_dynamic_first_hit: bool = False, bounces_before: int = 0):
    """Follows light paths (rays ``ray`` carrying flux ``phi``) for up to ``max_depth`` hits,
    depositing a VPL at every hit with a diffuse component (see module doc). Returns
    ``{Kind.VPL: ..., Kind.VPL_DYNAMIC: ...}`` (the latter on ``dynamic_shapes``).
    ``bounces_before`` counts bounces a path already made elsewhere (Russian roulette)."""
    active = mi.Bool(True) & dr.any(phi > 0)
    diffuse_ctx = mi.BSDFContext(mi.TransportMode.Importance, mi.BSDFFlags.DiffuseReflection)
    ctx = mi.BSDFContext(mi.TransportMode.Importance)
    found = {Kind.VPL: ([], [], []), Kind.VPL_DYNAMIC: ([], [], [])}
    for depth in range(max_depth):
        si = scene.ray_intersect(ray, active)
        active &= si.is_valid()
        dynamic = mi.Bool(False)
        for shape in dynamic_shapes:
            dynamic |= si.shape == mi.ShapePtr(shape)
        if depth == 0 and skip_dynamic_first_hit:
            active &= ~dynamic
        bsdf = si.bsdf()
        cos_i = mi.Frame3f.cos_theta(si.wi)
        side = dr.select(cos_i < 0, -1.0, 1.0)
        kd = bsdf.eval(diffuse_ctx, si, mi.Vector3f(0, 0, side), active)
        deposit = active & dr.any(kd > 0)
        places = ((Kind.VPL, deposit & ~dynamic), (Kind.VPL_DYNAMIC, deposit & dynamic)) \
            if dynamic_shapes else ((Kind.VPL, deposit),)
        for kind, where in places:
            idx = dr.compress(where)
            if dr.width(idx):
                pos, axis, inten = found[kind]
                pos.append(dr.gather(mi.Point3f, si.p, idx))
                axis.append(dr.gather(mi.Vector3f, mi.Vector3f(si.sh_frame.n) * side, idx))
                inten.append(dr.gather(mi.Color3f, phi * kd, idx))
        bs, w = bsdf.sample(ctx, si, sampler.next_float32(),
                            mi.Point2f(sampler.next_float32(), sampler.next_float32()), active)
        phi = phi * w
        active &= dr.any(phi > 0) & dr.all(dr.isfinite(phi))
        if depth + bounces_before + 1 >= RR_DEPTH:
            q = dr.minimum(dr.max(w), 0.95)
            survive = sampler.next_float32() < q
            phi = dr.select(survive, phi / dr.maximum(q, 1e-6), 0.0)
            active &= survive
        ray = si.spawn_ray(si.to_world(bs.wo))
        dr.eval(phi, active, ray, sampler)
        if not dr.any(active)[0]:
            break
    return {kind: _lights(kind, *parts) for kind, parts in found.items()}


def _lights(kind, pos, axis, inten) -> PointLights:
    if not pos:
        return PointLights.empty(kind)
    host = lambda parts: np.concatenate([np.array(p, np.float32).reshape(3, -1).T for p in parts])
    return PointLights.from_numpy(kind, host(pos), host(inten), host(axis))


def _concat_rays(rays):
    if len(rays) == 1:
        return mi.Ray3f(rays[0].o, rays[0].d)
    cat = lambda get: type(get(rays[0]))(*(dr.concat([get(r)[c] for r in rays]) for c in range(3)))
    return mi.Ray3f(cat(lambda r: r.o), cat(lambda r: r.d))

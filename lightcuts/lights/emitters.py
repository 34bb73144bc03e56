"""Turning a Mitsuba scene's emitters into a point-light set (thesis A.1–A.3, thesis A.1–A.2).

- ``point`` → OMNI, ``spot`` → SPOT (Mitsuba's falloff), ``directional`` → DIRECTIONAL.
  A textured ``spot`` and a ``projector`` → one SPOT each whose intensity per direction is
  Mitsuba's own (``emitter.sample_direction``), stored as its bound over all directions,
  and whose cone contains its beam (the projector's frustum): the tree bounds them as spots.
- Every area emitter, whatever its shape → COSINE point lights. Emitters share the
  ``area_samples`` by power (radiant flux, with a floor per emitter: :func:`allocate`),
  turned into counts by systematic sampling; inside one emitter the samples follow a
  randomly shifted rank-1 lattice through the emitter's ``sample_position`` (uniform by area
  for a uniform radiance, triangles ∝ area for meshes; a textured radiance's own
  distribution otherwise). Each light carries radiance(sample) / pdf(sample) / (the
  emitter's count), so textures are kept and a uniform emitter's flux is exact. Shared by
  area instead, Veach's small lamp beside large ones of equal power got 16 of 16,384 points.
- ``envmap`` / ``constant`` → DIRECTIONAL lights on a stratified (jittered Fibonacci) sphere:
  every light covers 4π/N sr and carries radiance(direction) × 4π/N.

The same ``seed`` gives the same set bit for bit: all random numbers come from numpy's
seeded generator on the host.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.lights.light_set import Kind, LightSet, PointLights
from lightcuts.params import MAX_SAMPLES
from lightcuts.scene import children

SUPPORTED = ("PointLight", "SpotLight", "Projector", "DirectionalEmitter", "AreaLight",
             "EnvironmentMapEmitter", "ConstantBackgroundEmitter")

#: an area emitter's least share of the samples, as a fraction of an equal share (allocate)
FLOOR_SHARE = 0.25
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_PLASTIC = 1.324717957244746  # generalised golden ratio for the 2D R2 lattice
_R2 = (1.0 / _PLASTIC, 1.0 / _PLASTIC**2)


def _uniform_value(params, key: str, name: str) -> np.ndarray:
    if key not in params:
        raise ValueError(f"emitter {name}: only a constant '{key.split('.')[0]}' is supported "
                         "(textured delta lights are not)")
    return np.array(params[key], dtype=np.float64).reshape(-1)[:3] * np.ones(3)


def _to_world_vector(params, v) -> np.ndarray:
    t = params["to_world"]
    m = np.array(t.matrix, dtype=np.float64).reshape(4, 4)
    d = m[:3, :3] @ np.asarray(v, np.float64)
    norm = np.linalg.norm(d)
    if not (np.isfinite(norm) and norm > 0):
        raise ValueError(f"emitter transform is degenerate (to_world maps {v} to {d})")
    return d / norm


def _to_world_point(params) -> np.ndarray:
    m = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    return m[:3, 3].copy()


def _check_finite(name: str, values: np.ndarray) -> None:
    bad = ~np.isfinite(values) | (values < 0)
    if bad.any():
        raise ValueError(f"emitter {name}: {int(bad.any(axis=-1).sum())} samples have NaN, "
                         "infinite or negative radiance; fix the emitter's data")


def validate_counts(area_samples: int, env_samples: int) -> None:
    for key, v in (("area_samples", area_samples), ("env_samples", env_samples)):
        if not isinstance(v, (int, np.integer)) or v < 1 or v > MAX_SAMPLES:
            raise ValueError(f"{key}={v!r}: must be an integer in [1, {MAX_SAMPLES}]")


def ordered_emitters(scene: mi.Scene) -> list:
    """The scene's emitters in an order that depends on the scene only: Mitsuba's own order
    can change from one process to the next (parallel loading), and the sample allocation and
    random draws follow the order, so it is what makes a seed reproducible across runs.

    The key: the class name, then an area emitter's shape's box, another emitter's position
    or transform, rounded to 6 decimals. An area emitter's parameters hold no placement, and
    mi.traverse costs 30 µs an emitter; the boxes are rounded in one numpy call (Python's
    round on each coordinate cost 0.17 s for 10,000 lamps)."""
    emitters = scene.emitters()
    shapes = [e.get_shape() for e in emitters]
    boxes = np.zeros((len(emitters), 6))
    for i, shape in enumerate(shapes):
        if shape is not None:
            b = shape.bbox()
            boxes[i] = (b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z)
    boxes = np.round(boxes, 6).tolist()
    keys = []
    for e, shape, box in zip(emitters, shapes, boxes):
        parts = [e.class_name()]
        if shape is not None:
            parts += box
        else:
            params = mi.traverse(e)
            for name in ("position", "to_world"):
                if name in params:
                    v = params[name]
                    parts += [round(float(x), 6) for x in np.array(
                        v.matrix if hasattr(v, "matrix") else v, np.float64).ravel()]
        keys.append(tuple(parts))
    order = sorted(range(len(emitters)), key=keys.__getitem__)
    return [emitters[i] for i in order]


def light_set_from_scene(scene: mi.Scene, area_samples: int = 16384, env_samples: int = 16384,
                         seed: int = 0, environment: bool = True) -> LightSet:
    """The point-light set of ``scene`` (see module doc). ``environment`` False leaves an
    ``envmap``/``constant`` emitter out (an estimator that samples it itself:
    :mod:`lightcuts.lights.environment`); the random draws of the other lights stay the same."""
    validate_counts(area_samples, env_samples)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x1C]))
    emitters = ordered_emitters(scene)
    if not emitters:
        raise ValueError("the scene has no emitters: nothing to light it with")

    labels, parts = [], {}
    areas, env = [], None
    for index, e in enumerate(emitters):
        cls = e.class_name()
        label = f"{cls}[{index}]"
        labels.append(label)
        if cls not in SUPPORTED:
            raise ValueError(f"emitter {label} (Mitsuba class {cls}) is not supported by lightcuts; "
                             f"supported: point, spot, projector, directional, area, envmap, "
                             f"constant")
        params = mi.traverse(e) if cls != "AreaLight" else None  # see ordered_emitters
        if cls == "PointLight":
            i = _uniform_value(params, "intensity.value", label)
            p = np.array(params["position"], np.float64).reshape(-1)
            parts.setdefault(Kind.OMNI, []).append(
                PointLights.from_numpy(Kind.OMNI, p[None], i[None], emitter=[index]))
        elif cls == "SpotLight":
            i = _uniform_value(params, "intensity.value", label)
            cutoff = math.radians(float(params["cutoff_angle"][0]))
            beam = math.radians(float(params["beam_width"][0]))
            textured = "texture.data" in params
            if textured:  # I(ω) = intensity · texture(ω) · falloff(ω) ≤ intensity · max texel
                i = i * _texture_max(params, "texture", label)
            parts.setdefault(Kind.SPOT, []).append(PointLights.from_numpy(
                Kind.SPOT, _to_world_point(params)[None], i[None],
                _to_world_vector(params, [0, 0, 1])[None], [index],
                cos_beam=[math.cos(beam)], cutoff=[cutoff], profiles=(e,) if textured else (),
                profile=[1] if textured else None))
        elif cls == "Projector":
            parts.setdefault(Kind.SPOT, []).append(_projector(e, params, index, label))
        elif cls == "DirectionalEmitter":
            e_irr = _uniform_value(params, "irradiance.value", label)
            towards = -_to_world_vector(params, [0, 0, 1])
            parts.setdefault(Kind.DIRECTIONAL, []).append(
                PointLights.from_numpy(Kind.DIRECTIONAL, towards[None], e_irr[None],
                                       emitter=[index]))
        elif cls == "AreaLight":
            areas.append((index, e, float(e.get_shape().surface_area()[0])))
        else:
            env = (index, e)

    if areas:
        parts.setdefault(Kind.COSINE, []).append(
            _sample_area_lights(areas, area_samples, rng, labels))
    if env is not None and environment:
        parts.setdefault(Kind.DIRECTIONAL, []).append(
            _sample_environment(*env, env_samples, rng, labels[env[0]]))

    groups = {k: (v[0] if len(v) == 1 else PointLights.concat(v)) for k, v in sorted(parts.items())}
    return LightSet(groups, labels, _scene_bbox(scene, groups))


def _texture_max(params, name: str, label: str) -> np.ndarray:
    """Per channel, the largest value the emitter's texture ``name`` takes: its largest texel
    (bilinear and nearest lookups stay within the texels) or its constant value."""
    if f"{name}.data" in params:
        data = np.array(params[f"{name}.data"], np.float64)
        return data.reshape(-1, data.shape[-1]).max(0)[:3] * np.ones(3)
    if f"{name}.value" not in params:
        raise ValueError(f"emitter {label}: its '{name}' must be a bitmap or a constant "
                         "(lightcuts bounds the light by the largest value it takes)")
    return _uniform_value(params, f"{name}.value", label)


def _projector(e, params, index: int, label: str) -> PointLights:
    """A ``projector`` as one spot whose intensity per direction is Mitsuba's (a perspective
    frustum of irradiance E on the image plane at z = 1: I(ω) = π · scale · E(uv) / cos³θ).
    Its cone is the frustum's enclosing cone (half-angle to the image corner, no falloff)
    and its stored intensity the bound π · scale · max E / cos³ of that corner angle. The
    frustum's extent (``fov`` is not a traversable parameter) is read back through Mitsuba's
    own mapping: the uv of the local points (0, 0, 1), (1, 0, 1), (0, 1, 1)."""
    m = np.array(params["to_world"].matrix, np.float64).reshape(4, 4)
    local = np.array([[0, 0, 1, 1], [1, 0, 1, 1], [0, 1, 1, 1]], np.float64)
    world = (m @ local.T).T[:, :3]
    it = dr.zeros(mi.Interaction3f, 3)
    it.p = mi.Point3f(*(mi.Float(world[:, k].astype(np.float32)) for k in range(3)))
    ds, _ = e.sample_direction(it, mi.Point2f(0.5))
    uv = np.array(ds.uv, np.float64).reshape(2, -1).T
    slope = np.abs([uv[1, 0] - uv[0, 0], uv[2, 1] - uv[0, 1]])  # uv per unit of x/z, y/z
    if not (np.all(np.isfinite(slope)) and np.all(slope > 0)):
        raise ValueError(f"emitter {label}: projector has a degenerate frustum (uv slopes "
                         f"{slope.tolist()})")
    tan2 = float(np.sum((0.5 / slope) ** 2))  # tan² of the half-angle to the image corner
    scale = float(np.array(params["scale"], np.float64).reshape(-1)[0])
    bound = math.pi * scale * _texture_max(params, "irradiance", label) * (1.0 + tan2) ** 1.5
    cutoff = math.atan(math.sqrt(tan2))
    return PointLights.from_numpy(Kind.SPOT, _to_world_point(params)[None], bound[None],
                                  _to_world_vector(params, [0, 0, 1])[None], [index],
                                  cos_beam=[math.cos(cutoff)], cutoff=[cutoff], profiles=(e,),
                                  profile=[1])


def _host_colors(c, n: int) -> np.ndarray:
    """(n, 3) float64 copy of a 3-vector array (constants, e.g. a uniform emitter's radiance
    or a flat shape's normal, come back with width 1)."""
    return np.broadcast_to(np.array(c, dtype=np.float64).reshape(3, -1).T, (n, 3)).copy()


def _lattice(n: int, rng: np.random.Generator) -> np.ndarray:
    """n points of the R2 rank-1 lattice with a random (Cranley–Patterson) shift, in [0,1)²."""
    i = np.arange(n, dtype=np.float64)[:, None]
    u = np.mod(rng.random(2)[None, :] + i * np.array(_R2)[None, :], 1.0)
    return np.minimum(u, np.nextafter(1.0, 0.0)).astype(np.float32)


def area_light_powers(areas) -> np.ndarray:
    """Radiant flux of each area emitter, π · area · mean radiance (a texture's mean, over
    its texels: an estimate good enough to share samples by, the weights stay exact)."""
    def mean(e):
        tex = next(c for c in children(e) if isinstance(c, mi.Texture))
        value = float(tex.mean()[0])  # one value (np.mean on it: 15 µs)
        # a NaN or infinite radiance gets the floor: its samples then name the emitter
        return value if math.isfinite(value) and value > 0 else 0.0
    return np.array([math.pi * area * mean(e) for _, e, area in areas])


def allocate(power: np.ndarray, n: int) -> np.ndarray:
    """Expected sample counts (summing to ``n``) proportional to ``power``, raised to a floor
    per emitter of max(1, FLOOR_SHARE · n / M) (at most n / M; M emitters): proportional
    shares minimise the error summed over emitters weighted by their power, but a dim emitter
    can still light a place alone (a dim lamp against a wall), so it keeps a quarter of an
    equal share — which costs the others at most a quarter of the budget — and at least one
    point, so that it is in the set with its exact flux (see :func:`_sample_area_lights`)."""
    m = len(power)
    floor = min(max(1.0, FLOOR_SHARE * n / m), n / m)
    weight = power if power.sum() > 0 else np.ones(m)
    fixed = np.zeros(m, bool)
    while True:  # water-filling: raise the shares below the floor, rescale the rest
        free = weight[~fixed].sum()
        share = np.where(fixed, floor, (n - floor * fixed.sum()) * weight / max(free, 1e-300))
        low = ~fixed & (share < floor)
        if not low.any():
            return share
        fixed |= low


def _sample_area_lights(areas, n: int, rng, labels) -> PointLights:
    """All area emitters' samples in one pass: ``sample_position`` and ``eval`` as calls
    through an ``EmitterPtr`` array, evaluated once. One kernel pair and host copy per
    emitter cost 0.42 s for 1,000 sphere lamps (stress/many_lamps.xml). The call goes
    through the emitters, not their shapes: a symbolic call through ``ShapePtr`` traces every
    registered shape, and an ``instance`` has no ``sample_position`` (the load failed). The
    emitter's ``sample_position`` is its shape's (uniform by area) for a uniform radiance
    and follows a textured radiance's own distribution; its weight is 1/pdf.

    Counts: the expected shares of :func:`allocate` (by power) are turned into integers by
    systematic sampling (one random offset for all), so an emitter whose share s ≥ 1 gets
    ⌊s⌋ or ⌈s⌉ ≥ 1 points; its lights then carry radiance / pdf / count, the mean of its
    points: exact in expectation whatever the count, and a uniform emitter's flux exactly.
    An emitter with s < 1 (only with fewer samples than emitters) gets one point with
    probability s, weighted 1/s."""
    if not sum(a for _, _, a in areas) > 0:
        raise ValueError("area emitters have zero total surface area")
    share = allocate(area_light_powers(areas), n)
    ends = np.cumsum(share)
    ends[-1] = n
    # n draws, of which the first is the systematic offset: the random stream stays the one
    # of the area-proportional shares before, so that a scene with one area emitter keeps
    # its light set bit for bit (the lattice shifts come next)
    edges = np.ceil(np.concatenate([[0.0], ends]) - rng.random(n)[0])
    counts = np.diff(edges).astype(np.int64)
    scale = np.where(share >= 1, 1.0 / np.maximum(counts, 1), 1.0 / share)
    used = [(index, e, int(c), w) for (index, e, _), c, w in zip(areas, counts, scale) if c > 0]
    sizes = np.array([c for _, _, c, _ in used])
    u = np.concatenate([_lattice(c, rng) for _, _, c, _ in used])
    owner = mi.UInt32(np.repeat(np.arange(len(used), dtype=np.uint32), sizes))
    emitters = dr.gather(mi.EmitterPtr, mi.EmitterPtr([e for _, e, _, _ in used]), owner)
    ps, weight = emitters.sample_position(0.0, mi.Point2f(u[:, 0], u[:, 1]))
    si = dr.zeros(mi.SurfaceInteraction3f, len(u))
    si.p, si.n, si.uv = ps.p, ps.n, ps.uv
    si.sh_frame = mi.Frame3f(ps.n)
    si.wi = mi.Vector3f(0, 0, 1)
    value = emitters.eval(si)
    dr.eval(ps.p, ps.n, value, weight)
    radiance = _host_colors(value, len(u))
    src = np.repeat(np.array([index for index, _, _, _ in used], np.uint32), sizes)
    scale = np.array(weight, np.float64) * np.repeat([w for _, _, _, w in used], sizes)
    # A textured radiance with a NaN texel breaks its own sampling distribution: the points
    # and weights come out NaN, so they count as bad samples of that emitter too.
    positions = np.array(ps.p, np.float64).reshape(3, -1).T
    invalid = ~(np.isfinite(positions).all(axis=1) & np.isfinite(scale))
    _check_area_radiance(np.where(invalid[:, None], np.nan, radiance), src, labels)
    return PointLights.from_numpy(Kind.COSINE, positions.astype(np.float32),
                                  radiance * scale[:, None],
                                  _host_colors(ps.n, len(u)).astype(np.float32), src)


def _check_area_radiance(radiance: np.ndarray, src: np.ndarray, labels) -> None:
    """:func:`_check_finite` per emitter, naming the first one with a bad sample."""
    bad = (~np.isfinite(radiance) | (radiance < 0)).any(axis=1)
    if bad.any():
        first = int(src[np.argmax(bad)])
        _check_finite(labels[first], radiance[src == first])


def sphere_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """n unit vectors, each the centre of an equal-area (4π/n) stratum: jittered in z,
    golden-ratio spaced in φ with a random rotation."""
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - 2.0 * (i + rng.random(n)) / n
    phi = 2.0 * np.pi * np.mod(i * _GOLDEN + rng.random(), 1.0)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _sample_environment(index: int, e, n: int, rng, label: str) -> PointLights:
    d = sphere_directions(n, rng)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = -mi.Vector3f(*(mi.Float(d[:, k].astype(np.float32)) for k in range(3)))
    radiance = _host_colors(e.eval(si), n)
    _check_finite(label, radiance)
    return PointLights.from_numpy(Kind.DIRECTIONAL, d, radiance * (4.0 * np.pi / n),
                                  emitter=np.full(n, index, np.uint32))


def _scene_bbox(scene, groups) -> tuple[np.ndarray, np.ndarray]:
    bb = scene.bbox()
    lo, hi = np.array(bb.min, np.float64).reshape(3), np.array(bb.max, np.float64).reshape(3)
    if not np.all(np.isfinite(lo)) or not np.all(lo <= hi):
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for kind, g in groups.items():
        if kind != Kind.DIRECTIONAL:
            p = g.numpy()["position"]
            lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
    if not np.all(np.isfinite(lo)):
        lo, hi = -np.ones(3), np.ones(3)
    return lo, hi

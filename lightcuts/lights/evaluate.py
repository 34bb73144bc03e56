"""Evaluating point lights at shading points: the M·G·I term shared by every integrator.

``L_i(x, ω) = M_i(x, ω) · G_i(x) · V_i(x) · I_i`` (thesis ch. 3–4.1). This module computes the
unshadowed part M·G·I of one light per lane, and the shadow ray that decides V. The geometric
term is specialised per light kind at trace time (a Python branch on the kind), so a kernel
only holds the formulas of the kinds a scene has. The material term is Mitsuba's own
``bsdf.eval`` (cosine included), so any Mitsuba BSDF, textured or not, works.
"""
from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi

from lightcuts.lights.light_set import Kind, LightSet, PointLights


@dataclasses.dataclass
class Attenuation:
    """VPL distance attenuation of the crowd framework (thesis §4.2.1):
    ``G = cos φ / (1 + a + b·d + c·d²)`` when ``enabled``, else the physical ``cos φ / d²``.
    The constant 1 keeps the term finite at d = 0: no 1/d² spike next to a VPL."""

    a: float = 0.0
    b: float = 0.0
    c: float = 0.0
    enabled: bool = False
    #: the law of VPLs on moving geometry (Kind.VPL_DYNAMIC); None: the same as this one
    dynamic: "Attenuation | None" = None

    @property
    def is_inverse_square(self) -> bool:
        return not self.enabled

    def for_kind(self, kind: Kind) -> "Attenuation":
        """The attenuation lights of ``kind`` follow: this one for VPLs (``dynamic`` for VPLs
        on moving geometry), 1/d² for the rest."""
        if kind == Kind.VPL_DYNAMIC and self.dynamic is not None:
            return self.dynamic
        return self if kind.is_vpl else INVERSE_SQUARE

    def __call__(self, dist2, dist):
        """The distance term; +inf at d = 0 for the inverse square law."""
        if self.is_inverse_square:
            return dr.select(dist2 > 0, dr.rcp(dist2), dr.inf)
        return dr.rcp(1.0 + self.a + self.b * dist + self.c * dist2)


INVERSE_SQUARE = Attenuation()


def spot_falloff(cos_phi, cos_beam, cutoff):
    """Mitsuba's spot profile: 1 inside the beam, linear in angle to 0 at the cutoff."""
    angle = dr.acos(dr.clip(cos_phi, -1.0, 1.0))
    ramp = dr.clip((cutoff - angle) / dr.maximum(cutoff - dr.acos(cos_beam), 1e-7), 0.0, 1.0)
    return dr.select(cos_phi >= cos_beam, 1.0, ramp)


@dataclasses.dataclass
class LightSample:
    wo: mi.Vector3f  # unit direction from the shading point to the light (world)
    g: mi.Float  # geometric term G (a Color3f where textured spots are: per channel)
    intensity: mi.Color3f  # the light's I
    ray: mi.Ray3f  # shadow ray; occluded means V = 0


def geometric_term(kind: Kind, cos_light, dist2, dist, atten: Attenuation):
    """G_i for a light at squared distance ``dist2``; ``cos_light`` is the cosine between the
    light's axis and the direction from the light to the shading point."""
    inv = atten(dist2, dist)
    if kind == Kind.OMNI:
        return inv
    if kind == Kind.ORIENTED:
        return dr.select(cos_light > 0, inv, 0.0)
    if kind.is_cosine_weighted:
        return dr.maximum(cos_light, 0.0) * inv
    raise ValueError(f"no distance-based geometric term for {kind!r}")


def sample_light(lights: PointLights, index, si: mi.SurfaceInteraction3f, active,
                 atten: Attenuation = Attenuation()) -> LightSample:
    """M-less contribution and shadow ray of light ``index`` (per lane) at ``si``.
    ``atten`` applies to VPLs only; every other kind follows the inverse square law. Reads the
    light's record (one packet gather, :attr:`PointLights.record`)."""
    kind = lights.kind
    atten = atten.for_kind(kind)
    v = dr.gather(mi.ArrayXf, lights.record, index, active,
                  shape=(lights.record_width, dr.width(index)))
    p = mi.Point3f(v[0], v[1], v[2])
    if kind.has_axis:
        axis = mi.Vector3f(v[3], v[4], v[5])
    if kind == Kind.SPOT:
        cos_beam, cutoff = v[6], v[7]
    intensity = dr.gather(mi.Color3f, lights.intensity, index, active)
    if kind == Kind.DIRECTIONAL:
        wo = mi.Vector3f(p)
        return LightSample(wo, mi.Float(1.0), intensity,
                           shadow_ray(si, wo, None, lights.scene_scale))
    if not kind.has_axis:  # omni: its geometric term has no cosine
        axis = mi.Vector3f(0.0)
    d = p - si.p
    dist2 = dr.squared_norm(d)
    dist = dr.sqrt(dist2)
    wo = d / dr.maximum(dist, 1e-30)
    cos_light = -dr.dot(axis, wo)
    if kind == Kind.SPOT:
        g = spot_falloff(cos_light, cos_beam, cutoff) * atten(dist2, dist)
        if lights.profiles:
            g = profiled(lights, index, si, intensity, g, active)
    else:
        g = geometric_term(kind, cos_light, dist2, dist, atten)
    # A light exactly at the shading point has no defined direction: it contributes nothing
    # rather than an infinity.
    g = dr.select(dist2 > 0, g, 0.0)
    return LightSample(wo, g, intensity, shadow_ray(si, wo, p, lights.scene_scale))


def profiled(lights: PointLights, index, si, bound, g, active) -> mi.Color3f:
    """G of spots whose intensity varies per direction (textured ``spot``, ``projector``):
    Mitsuba's own ``sample_direction`` of the emitter gives I(ω)/d² at the shading point (its
    texture lookup, falloff and frustum), and G = that / the light's stored intensity, the
    bound ``bound`` of I(ω) over all directions: G·I is then exact for the light, and G stays
    below the plain spot's 1/d² inside the light's cone, which the tree's bounds assume. One
    direct call per such emitter (a scene has few), masked to its lights."""
    which = dr.gather(mi.UInt32, lights.profile, index, active)
    it = dr.zeros(mi.Interaction3f, dr.width(index))
    it.p, it.time, it.wavelengths = si.p, si.time, si.wavelengths
    out = mi.Color3f(g)
    for k, emitter in enumerate(lights.profiles, 1):
        m = active & (which == k)
        _, value = emitter.sample_direction(it, mi.Point2f(0.5), m)
        per = dr.select(bound > 0, mi.Color3f(value) / dr.maximum(bound, 1e-30), 0.0)
        out = dr.select(m, per, out)
    return out


def shadow_ray(si, wo, target, scene_scale: float) -> mi.Ray3f:
    """Shadow ray from ``si`` towards ``target`` (or along ``wo`` to infinity when None).

    Mitsuba's ``spawn_ray`` offsets the origin by ``RayEpsilon · (1 + max|p|)``: near the
    origin that is an absolute 1e-4, larger than a whole scene of size 1e-4, and shadow rays
    would start past the occluders. The offset here is ``RayEpsilon · (max|p| + min(1,
    scene size / 5))``: Mitsuba's for scenes of size ≥ 5, relative to the scene below."""
    floor = min(1.0, 0.2 * scene_scale)
    eps = mi.math.RayEpsilon * (dr.max(dr.abs(mi.Vector3f(si.p))) + floor)
    n = mi.Vector3f(si.n)
    o = si.p + n * dr.mulsign(eps, dr.dot(n, wo))
    if target is None:
        return mi.Ray3f(o, wo, dr.largest(mi.Float), si.time, si.wavelengths)
    return mi.Ray3f(o, target - o, 1.0 - mi.math.ShadowEpsilon, si.time, si.wavelengths)


def sample_any(lights: LightSet, index, si, active, atten: Attenuation = Attenuation()):
    """:func:`sample_light` for a *global* light index (see ``LightSet.offsets``): each lane
    evaluates its light's kind; only the kinds of the set are traced into the kernel."""
    offsets = lights.offsets()
    out = None
    for kind, group in lights.groups.items():
        m = active & (index >= offsets[kind]) & (index < offsets[kind] + len(group))
        s = sample_light(group, index - offsets[kind], si, m, atten)
        if out is None:
            out = s
            continue
        ray = mi.Ray3f(dr.select(m, s.ray.o, out.ray.o), dr.select(m, s.ray.d, out.ray.d),
                       dr.select(m, s.ray.maxt, out.ray.maxt), out.ray.time, out.ray.wavelengths)
        g, g_out = s.g, out.g
        if type(g) is not type(g_out):  # a textured spot's per-channel G beside a scalar one
            g, g_out = mi.Color3f(g), mi.Color3f(g_out)
        out = LightSample(dr.select(m, s.wo, out.wo), dr.select(m, g, g_out),
                          dr.select(m, s.intensity, out.intensity), ray)
    return out


def material_geometric(bsdf, ctx, si, sample: LightSample, active) -> mi.Color3f:
    """M·G: the contribution of a unit-intensity light at the sample's position."""
    f = bsdf.eval(ctx, si, si.to_local(sample.wo), active)
    return dr.select(active, f * sample.g, 0.0)


def unshadowed(bsdf, ctx, si, sample: LightSample, active) -> mi.Color3f:
    """M·G·I: the light's contribution if it is visible."""
    return material_geometric(bsdf, ctx, si, sample, active) * sample.intensity


def clamp_excess(contribution, total, clamp: float):
    """What VPL clamping removes from one VPL's ``contribution``: the part above
    ``clamp × total`` (thesis §4.1.4; luminance decides, the colour is kept). Clamping trades
    the 1/d² spikes of VPLs next to a receiver (noise) for a darkening bias where a few VPLs
    really dominate (corners, contact regions)."""
    y = mi.luminance(contribution)
    cap = clamp * mi.luminance(total)
    return dr.select(y > cap, contribution * (1.0 - cap / dr.maximum(y, 1e-30)), 0.0)

"""Material bounds M^bound over a cluster's directions (system.md §2 "Material bound").

At a shading point every supported BSDF is bounded by two lobes, each conservative:

- a *diffuse* lobe ``f·cosθo ≤ K_d(x) · cos θo``. ``K_d(x)`` is measured through Mitsuba
  itself: the BSDF evaluated with only its diffuse components enabled, at ``wo = n`` (so
  textures are honoured and no reflectance formula is duplicated here). For ``diffuse`` and
  ``phong`` this is exactly ρ/π; for ``roughplastic`` the diffuse term is
  ``ρ/π · t(θi) · t(θo) · const`` with the rough-interface transmittance ``t`` largest at normal
  incidence, so the value at ``wo = n`` bounds every other ``wo``.
- an optional *glossy* lobe, bounded with the cosine-to-a-box machinery of
  :mod:`lightcuts.bounds` around the mirror direction r:
  * Phong: ``k_s (e+2)/2π · cos^e α · cos θo``, with cos α bounded over the box;
  * microfacet (``roughconductor``, ``roughplastic``; GGX and Beckmann):
    ``f·cosθo = F·D·G / (4 cos θi) ≤ k_s · D(θh_min) / (4 cos θi)`` using F ≤ 1, G ≤ 1 and
    D decreasing in the half-vector angle θh, which is at least half the angle between the
    light direction and r. Anisotropic roughness uses the narrower width in D's shape and
    the true ``α_u α_v`` in its normalisation, which bounds the anisotropic D.

``twosided`` flips the frame for back faces; ``blendbsdf`` weights its children (the largest
weight of a texture). Delta BSDFs are followed by the specular chain before refinement. Any
other BSDF — or a combination this model cannot bound (two different glossy lobes, textured
roughness) — is refused by name when the light set is prepared, never silently mis-bounded.
"""
from __future__ import annotations

import dataclasses
import math
import re

import drjit as dr
import mitsuba as mi
import numpy as np

from .arrays import floats, uints, vec3
from .bounds import box_cos_bound

NONE, PHONG, GGX, BECKMANN = 0, 1, 2, 3

#: BSDF classes that end the specular chain's job (delta only); never shaded by lightcuts.
DELTA_CLASSES = {"SmoothConductor", "SmoothDielectric", "ThinDielectric"}
SUPPORTED = {"SmoothDiffuse", "RoughPlastic", "RoughConductor", "PhongBSDF", "BlendBSDF",
             "TwoSidedBRDF"} | DELTA_CLASSES


@dataclasses.dataclass
class Lobe:
    kind: int = NONE
    alpha_u: float = 1.0  # or the Phong exponent
    alpha_v: float = 1.0
    ks: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@dataclasses.dataclass
class BsdfInfo:
    name: str
    twosided: bool = False
    glossy: Lobe = dataclasses.field(default_factory=Lobe)


def _parse(text: str) -> dict:
    """A BSDF's to_string() as a tree of {"name", "attrs", "children"} (class names, nesting
    and scalar attributes such as the microfacet distribution, which traverse() omits)."""
    root = {"name": "", "attrs": {}, "children": []}
    stack = [root]
    for line in text.splitlines():
        line = line.strip().rstrip(",")
        opened = re.match(r"^(?:[\w\[\]]+\s*=\s*)?([A-Za-z_]\w*)\[$", line)
        if opened:
            node = {"name": opened.group(1), "attrs": {}, "children": []}
            stack[-1]["children"].append(node)
            stack.append(node)
        elif line.startswith("]"):
            if len(stack) > 1:
                stack.pop()
        else:
            kv = re.match(r"^(\w+)\s*=\s*(.*)$", line)
            if kv:
                stack[-1]["attrs"][kv.group(1)] = kv.group(2)
    return root["children"][0] if root["children"] else {"name": "", "attrs": {}, "children": []}


def _value(params, key: str, reduce=np.max):
    """A constant parameter, or ``reduce`` over a texture's texels; None when absent."""
    for k in (key + ".value", key):
        if k in params:
            return np.array(params[k], np.float64).reshape(-1) * np.ones(3)
    if key + ".data" in params:
        return reduce(np.array(params[key + ".data"], np.float64).reshape(-1, 3), axis=0)
    return None


def _ensure_uniform(params, key: str, what: str):
    if key + ".data" in params:
        raise ValueError(f"BSDF {what}: textured '{key}' is not supported by the lightcuts "
                         "bounds (the glossy lobe needs a constant roughness)")


def describe(bsdf) -> BsdfInfo:
    """How to bound ``bsdf`` (see module doc); ValueError for what cannot be bounded."""
    tree = _parse(str(bsdf))
    tree["name"] = bsdf.class_name()
    params = mi.traverse(bsdf)
    info = BsdfInfo(bsdf.class_name())
    info.glossy = _lobe(tree, params, "", np.ones(3), info)
    return info


def _lobe(node, params, prefix: str, weight: np.ndarray, info: BsdfInfo) -> Lobe:
    name, children = node["name"], node["children"]
    if name not in SUPPORTED:
        raise ValueError(f"BSDF {name} has no lightcuts error bound (supported: diffuse, phong, "
                         "roughplastic, roughconductor, blendbsdf, twosided, and delta BSDFs "
                         "followed as specular chains)")
    if name in ("SmoothDiffuse",) or name in DELTA_CLASSES:
        return Lobe()
    if name == "TwoSidedBRDF":
        info.twosided = True
        # The same BSDF on both sides is traversed once, as brdf_0.
        sides = 2 if any(k.startswith(f"{prefix}brdf_1.") for k in params.keys()) else 1
        lobes = [_lobe(c, params, f"{prefix}brdf_{i}.", weight, info)
                 for i, c in enumerate(children[:sides])]
        return _merge(lobes, info)
    if name == "BlendBSDF":
        w_hi = _value(params, prefix + "weight", np.max)
        w_lo = _value(params, prefix + "weight", np.min)
        w_hi = np.ones(3) if w_hi is None else np.clip(w_hi, 0, 1)
        w_lo = np.zeros(3) if w_lo is None else np.clip(w_lo, 0, 1)
        lobes = [_lobe(children[0], params, f"{prefix}bsdf_0.", weight * (1 - w_lo), info),
                 _lobe(children[1], params, f"{prefix}bsdf_1.", weight * w_hi, info)]
        return _merge(lobes, info)
    spec = _value(params, prefix + "specular_reflectance", np.max)
    spec = np.ones(3) if spec is None else spec
    if name == "PhongBSDF":
        _ensure_uniform(params, prefix + "exponent", name)
        e = float(_value(params, prefix + "exponent")[0])
        return Lobe(PHONG, e, e, weight * spec)
    dist = GGX if node["attrs"].get("distribution") == "ggx" else BECKMANN
    for key in ("alpha", "alpha_u", "alpha_v"):
        _ensure_uniform(params, prefix + key, name)
    a = _value(params, prefix + "alpha")
    au = a if a is not None else _value(params, prefix + "alpha_u")
    av = a if a is not None else _value(params, prefix + "alpha_v")
    au = 0.1 if au is None else float(au[0])
    av = au if av is None else float(av[0])
    return Lobe(dist, max(au, 1e-4), max(av, 1e-4), weight * spec)


def _merge(lobes: list[Lobe], info: BsdfInfo) -> Lobe:
    glossy = [l for l in lobes if l.kind != NONE]
    if not glossy:
        return Lobe()
    first = glossy[0]
    for other in glossy[1:]:
        if (other.kind, other.alpha_u, other.alpha_v) != (first.kind, first.alpha_u, first.alpha_v):
            raise ValueError(f"BSDF {info.name}: combines two different glossy lobes, which the "
                             "lightcuts bounds do not support")
        first = Lobe(first.kind, first.alpha_u, first.alpha_v, np.maximum(first.ks, other.ks))
    return first


def _registry_id(bsdf) -> int:
    return int(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(bsdf))[0])


class MaterialTable:
    """Per-BSDF bound parameters of a scene, indexed by the BSDF's registry id so that a lane
    finds its own with one gather."""

    def __init__(self, scene):
        infos = {}
        for shape in scene.shapes():
            bsdf = shape.bsdf()
            if bsdf is None:
                continue
            if bsdf.class_name() in ("SmoothPlastic", "Plastic"):
                raise ValueError(f"BSDF {bsdf.class_name()} (smooth plastic) has a delta coat "
                                 "over a diffuse base that lightcuts cannot split; use "
                                 "roughplastic")
            infos[_registry_id(bsdf)] = describe(bsdf)
        size = max(infos, default=0) + 1
        kind = np.zeros(size, np.uint32)
        au, av = np.ones(size, np.float32), np.ones(size, np.float32)
        ks = np.zeros((size, 3), np.float32)
        twosided = np.zeros(size, bool)
        for i, info in infos.items():
            kind[i], au[i], av[i] = info.glossy.kind, info.glossy.alpha_u, info.glossy.alpha_v
            ks[i], twosided[i] = info.glossy.ks, info.twosided
        self.kinds = {int(k) for k in kind[list(infos)]} if infos else set()
        self.kind = uints(kind)
        self.alpha_u, self.alpha_v = floats(au), floats(av)
        self.ks = vec3(mi.Color3f, ks)
        self.twosided = mi.Bool(twosided)

    def at(self, si, bsdf, active) -> "MaterialBound":
        """The bound parameters of the BSDF at each lane's shading point."""
        idx = dr.reinterpret_array(mi.UInt32, bsdf)
        idx = dr.select(active, idx, 0)
        cos_i = mi.Frame3f.cos_theta(si.wi)
        flip = (cos_i < 0) & dr.gather(mi.Bool, self.twosided, idx, active)
        # A one-sided BSDF seen from behind reflects nothing: a zero bound is exact.
        lit = active & ((cos_i > 0) | flip)
        sign = dr.select(flip, -1.0, 1.0)
        n = si.sh_frame.n * sign
        wi = si.to_world(si.wi)
        cos_i = dr.abs(cos_i)
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, mi.BSDFFlags.DiffuseReflection)
        kd = bsdf.eval(ctx, si, mi.Vector3f(0, 0, sign), lit)
        kind = dr.select(lit, dr.gather(mi.UInt32, self.kind, idx, active), NONE)
        r = 2.0 * dr.dot(n, wi) * n - wi
        return MaterialBound(
            n=mi.Frame3f(n), kd=dr.select(lit, kd, 0.0), kind=kind,
            ks=dr.gather(mi.Color3f, self.ks, idx, active),
            alpha_u=dr.gather(mi.Float, self.alpha_u, idx, active),
            alpha_v=dr.gather(mi.Float, self.alpha_v, idx, active),
            r=mi.Frame3f(r) if self.kinds - {NONE} else None, cos_i=dr.maximum(cos_i, 1e-4),
            kinds=self.kinds)


@dataclasses.dataclass
class MaterialBound:
    n: mi.Frame3f  # around the (side-corrected) shading normal, built once per lane
    kd: mi.Color3f
    kind: mi.UInt32
    ks: mi.Color3f
    alpha_u: mi.Float
    alpha_v: mi.Float
    r: mi.Frame3f | None  # around the mirror direction (scenes with glossy lobes)
    cos_i: mi.Float
    kinds: set  # glossy kinds present in the scene (trace-time specialisation)

    def bound(self, dmin, dmax) -> mi.Color3f:
        """M^bound for light directions in the box [dmin, dmax] (vectors from the shading
        point; unnormalised)."""
        cos_n = box_cos_bound(self.n, dmin, dmax)
        front = cos_n > 0
        cos_n = dr.maximum(cos_n, 0.0)
        m = self.kd * cos_n
        glossy = self.kinds - {NONE}
        if glossy:
            cos_r = box_cos_bound(self.r, dmin, dmax)
            lobe = mi.Float(0.0)
            if PHONG in glossy:
                e = self.alpha_u
                phong = (e + 2.0) * (0.5 / math.pi) * dr.power(dr.maximum(cos_r, 0.0), e) * cos_n
                lobe = dr.select(self.kind == PHONG, phong, lobe)
            if glossy & {GGX, BECKMANN}:
                # θh ≥ δ/2 with δ the angle to the mirror direction: cos θh ≤ cos(δ_min/2).
                c2 = dr.clip(0.5 * (1.0 + cos_r), 0.0, 1.0)  # cos²(δ_min / 2)
                s2 = 1.0 - c2
                a_max2 = dr.square(dr.maximum(self.alpha_u, self.alpha_v))
                norm = dr.rcp(math.pi * self.alpha_u * self.alpha_v)
                if GGX in glossy:
                    ggx = norm * dr.rcp(dr.square(s2 / a_max2 + c2))
                    lobe = dr.select(self.kind == GGX, ggx / (4.0 * self.cos_i), lobe)
                if BECKMANN in glossy:
                    tan2 = s2 / dr.maximum(c2, 1e-12)
                    beck = norm * dr.exp(-tan2 / a_max2) / dr.maximum(c2 * c2, 1e-24)
                    beck = dr.select(c2 > 0, beck, 0.0)
                    lobe = dr.select(self.kind == BECKMANN, beck / (4.0 * self.cos_i), lobe)
            m += self.ks * lobe
        return dr.select(front, m, 0.0)

"""Material bounds M^bound over a cluster's directions (thesis ch. 3–4.1 "Material bound").

At a shading point a supported BSDF's ``f·cosθo`` is bounded by a sum of *lobes*, each
conservative over a box of light directions (vectors from the shading point):

- the *measured diffuse* term ``K_d(x) · cos⁺θo``. ``K_d(x)`` is measured through Mitsuba
  itself: the BSDF evaluated with only its diffuse components enabled at ``wo = n`` (so
  textures, blend weights and masks are honoured and no reflectance formula is duplicated
  here). For ``diffuse`` and ``phong`` this is exactly ρ/π; for ``plastic`` and
  ``roughplastic`` the diffuse base is ``ρ/π · t(θi) · t(θo) · const`` with the interface
  transmittance ``t`` largest at normal incidence, so the value at ``wo = n`` bounds every
  other ``wo``.
- constant lobes (:class:`Lobe`, RGB weight ``ks``, the largest over a texture's texels):
  * ``DIFFUSE``: ``ks · cos⁺θo``; ``UNIFORM``: ``ks`` where some direction is in front;
  * ``PHONG``: ``ks (e+2)/2π · cos^e α · cos θo``, with cos α bounded over the box;
  * microfacet reflection (``GGX``, ``BECKMANN``, ``GTR1``):
    ``F·D·G / (4 cos θi) ≤ ks · D(θh_min) / (4 cos θi)`` using F ≤ 1, G ≤ 1 and D decreasing
    in the half-vector angle θh, which is at least half the angle between the light direction
    and the mirror direction r.
  * microfacet transmission (rough dielectrics, principled's ``spec_trans``): Mitsuba's
    ``(1−F)·D·G·|wi·m||wo·m| / (cos θi (wi·m + η wo·m)²)`` (Radiance mode) is at most
    ``ks · D(m) / (cos θi · |wi + η wo|²)``. The half vector ``m ∝ wi·|d| + η·d`` of every
    light vector d in the box lies in the box ``wi·[|d|min, |d|max] + η·box``, which bounds
    θm (:func:`box_cos_bound`) and ``|wi + η wo| ≥ max(|v|min / |d|max, |1 − η|)``.
  Roughness ranges (textured roughness): an isotropic D is largest over α ∈ [lo, hi] at
  ``α = clip(tan θh, lo, hi)`` (GGX and Beckmann alike); an anisotropic one is bounded with
  the normalisation ``1/(π αu_lo αv_lo)`` and the widest shape ``max(αu_hi, αv_hi)``.

Sharp lobes: Mitsuba clamps a microfacet roughness to α ≥ 1e-4, where the NDF peaks at
``1/(π α²)`` = 3·10⁷ — a bound that makes every cluster near the mirror direction refine to
its leaves, and a lobe whose reflected cone (half-angle ≈ 2α) holds at most one point light:
the light reaches it as rare spikes or not at all. Where a ``roughconductor``'s or
``roughdielectric``'s roughness (per texel: the texture at the hit, the larger of αu, αv) is
below :data:`SHARP_ALPHA` = 1e-3 the render follows the BSDF as a delta instead (sampled by
Mitsuba, the emission it reaches added, shading where the path lands, like a mirror:
:class:`SharpLobes`, used by :mod:`lightcuts.integrators.base`), so those lanes are never
shaded and the lobe's bound needs α ≥ 1e-3 only (NDF peak 100× lower). The cut-off is where
the cone stops resolving the light set: it spans ``4πα²`` = 1.3·10⁻⁵ sr, one point of the
default 16,384 of a lamp subtending 0.2 sr, and a mirror's reflection then blurs by less than
2α = 0.002 rad (a pixel of a 512², 40° view is 0.0014 rad). ``roughplastic`` (a constant α in
Mitsuba 3) below the cut-off is refused: its coat cannot be split from its base per lane
(``plastic`` is that BSDF); a sharp lobe inside a ``blendbsdf`` or ``mask`` is refused too.

The frame is the BSDF's own: ``bumpmap`` and ``normalmap`` perturb the shading normal, and the
bound is taken about the perturbed normal (computed here as those plugins compute it). A BSDF
lit from behind (``twosided``, dielectrics, masks: the ``BackSide`` flag) is bounded about the
normal flipped to the viewer's side, with the relative IOR inverted. ``blendbsdf`` weights its
children (the extremes of a texture weight), ``mask`` scales by the largest opacity. Delta
components (``plastic``'s coat, mirrors, glass, a mask's pass-through) are not shaded here:
the camera path follows them (:mod:`lightcuts.integrators.base`). Any other BSDF is refused by name when
the light set is prepared, never silently mis-bounded.
"""
from __future__ import annotations

import dataclasses
import math
import re

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats, uints, vec3
from lightcuts.scene import bsdfs as scene_bsdfs
from lightcuts.tree.geometric_bound import box_cos_bound, dist2_to_box

DIFFUSE, UNIFORM, PHONG, GGX, BECKMANN, GTR1 = range(6)
#: Mitsuba's floor on a microfacet roughness (MicrofacetDistribution clamps α to it)
MITSUBA_ALPHA = 1e-4
#: below this roughness a rough conductor's or dielectric's lobe is followed as a delta
#: (module doc, "Sharp lobes")
SHARP_ALPHA = 1e-3
MICROFACET = {GGX, BECKMANN, GTR1}
_NAMES = {"diffuse": DIFFUSE, "uniform": UNIFORM, "phong": PHONG, "ggx": GGX,
          "beckmann": BECKMANN, "gtr1": GTR1}

#: BSDF classes with only delta components: the camera path goes through them.
DELTA_CLASSES = {"SmoothConductor", "SmoothDielectric", "ThinDielectric", "Null"}
#: pure pass-throughs in RGB variants (Mitsuba 3.9: ``eval`` is 0, the light goes straight on
#: weighted by ``eval_null_transmission``: ½·transmittance for the linear and circular
#: polarizers, the transmittance for the retarder); shadow rays cross them
#: (:mod:`lightcuts.lights.visibility`), camera paths through the delta chain
DELTA_CLASSES |= {"LinearPolarizer", "CircularPolarizer", "LinearRetarder"}
#: what :func:`describe` bounds, for the refusal message
SUPPORTED_NAMES = ("diffuse, plastic, roughplastic, conductor, roughconductor, dielectric, "
                   "thindielectric, roughdielectric, phong, principled, blendbsdf, twosided, "
                   "mask, bumpmap, normalmap, null, pplastic, polarizer, retarder, circular")


@dataclasses.dataclass
class Lobe:
    """One constant term of a BSDF's bound (see the module docstring for each kind)."""

    kind: int
    ks: np.ndarray
    alpha_u: tuple[float, float] = (1.0, 1.0)  # roughness range; Phong: the exponent
    alpha_v: tuple[float, float] = (1.0, 1.0)
    transmit: bool = False
    eta: float = 1.0  # relative IOR (inside / outside) of a transmission lobe or a coat
    #: a dielectric reflection: F(wi·h, eta) is bounded over the box instead of F ≤ 1
    fresnel: bool = False
    #: seen from behind, the surface is the other side of the interface (eta inverted); not
    #: inside a twosided, whose back side is the front side mirrored
    flip_eta: bool = True

    def key(self):
        return (self.kind, self.alpha_u, self.alpha_v, self.transmit, self.eta, self.fresnel,
                self.flip_eta)


@dataclasses.dataclass
class Perturbation:
    """A ``bumpmap`` / ``normalmap`` inside a BSDF: how its shading normal is computed."""

    kind: str  # "bump" or "normal"
    texture: object
    scale: float = 1.0
    #: inside a ``twosided``: :meth:`normal` returns the back side's normal too (the
    #: perturbed normal mirrored through the unperturbed tangent plane)
    mirrored: bool = False

    def normal(self, si, active) -> mi.Vector3f:
        """The perturbed shading normal (world), as the plugin computes it (Mitsuba 3.9:
        ``flip_invalid_normals`` mirrors a normal that faces away from ``wi`` through the
        unperturbed normal; the shadow-terminator factor ≤ 1 is left out of the bound)."""
        if self.kind == "normal":
            local = mi.Vector3f(self.texture.eval_3(si, active)) * 2.0 - 1.0
        else:
            grad = self.texture.eval_1_grad(si, active) * self.scale
            n = si.sh_frame.n
            du = dr.fma(n, grad.x - dr.dot(n, si.dp_du), si.dp_du)
            dv = dr.fma(n, grad.y - dr.dot(n, si.dp_dv), si.dp_dv)
            p = dr.normalize(dr.cross(du, dv))
            local = si.to_local(dr.select(dr.dot(si.n, p) < 0, -p, p))
        # Inside a twosided, the back side sees wi (and the normal) mirrored in local z.
        back = self.mirrored & (mi.Frame3f.cos_theta(si.wi) < 0)
        wi = dr.select(back, mi.Vector3f(si.wi.x, si.wi.y, -si.wi.z), si.wi)
        flip = mi.Frame3f.cos_theta(wi) * dr.dot(wi, local) <= 0
        local = dr.select(flip, mi.Vector3f(-local.x, -local.y, local.z), local)
        local = dr.select(back, mi.Vector3f(local.x, local.y, -local.z), local)
        return si.to_world(dr.normalize(local))


@dataclasses.dataclass
class BsdfInfo:
    name: str
    lobes: list = dataclasses.field(default_factory=list)
    measured: bool = False  # has diffuse components whose K_d is measured through Mitsuba
    perturbation: Perturbation | None = None
    #: the microfacet BSDF whose roughness decides where this one is a delta (SharpLobes)
    sharp: object = None
    mixing: int = 0  # while walking: inside how many blendbsdf / mask


class _Children(mi.TraversalCallback):
    def __init__(self):
        super().__init__()
        self.objects = {}

    def put(self, name, value, *args):
        if isinstance(value, mi.Object):
            self.objects[name] = value


def _children(obj) -> dict:
    cb = _Children()
    obj.traverse(cb)
    return cb.objects


#: textures whose traversed values (texels, constants) bound everything they return
#: (bilinear filtering stays within the texels)
BOUNDED_TEXTURES = ("UniformSpectrum", "SRGBReflectanceSpectrum", "Checkerboard",
                    "BitmapTexture")


def _texture_range(tex, what: str):
    """(lo, hi) RGB over every value a texture can return (its texels or constants)."""
    if not tex.class_name().startswith(BOUNDED_TEXTURES):
        raise ValueError(f"{what}: texture {tex.class_name()} has no lightcuts bound (a "
                         "roughness, weight or reflectance lightcuts bounds must be a "
                         "constant, bitmap or checkerboard)")
    values = []
    for key, value in mi.traverse(tex).items():
        if key.endswith("to_uv"):
            continue
        a = np.array(value, np.float64)
        a = a.reshape(-1, a.shape[-1]) if a.ndim >= 2 else a.reshape(-1, 1)
        values.append(np.broadcast_to(a[:, :3], (a.shape[0], 3)) if a.shape[1] < 3 else a[:, :3])
    a = np.concatenate(values)
    return a.min(0), a.max(0)


def _range(obj, key: str, default: float):
    """(lo, hi) RGB of parameter ``key`` of ``obj`` (a texture or a scalar); the default
    when the BSDF does not have it."""
    child = _children(obj).get(key)
    if isinstance(child, mi.Texture):
        return _texture_range(child, f"{obj.class_name()}.{key}")
    params = mi.traverse(obj)
    if key in params:
        v = np.array(params[key], np.float64).reshape(-1)[:3] * np.ones(3)
        return v, v
    return np.full(3, default), np.full(3, default)


def _hi(obj, key, default=1.0):
    return _range(obj, key, default)[1]


def _roughness(obj, floor: float = MITSUBA_ALPHA):
    """(alpha_u, alpha_v) ranges of a microfacet BSDF, raised to ``floor`` (Mitsuba's own
    clamp, or :data:`SHARP_ALPHA` where smaller values are followed as deltas)."""
    a = _range(obj, "alpha", -1.0)
    if a[1][0] >= 0:
        au = av = a
    else:
        au, av = _range(obj, "alpha_u", 0.1), _range(obj, "alpha_v", 0.1)
    rng = lambda r: (max(float(r[0].min()), floor), max(float(r[1].max()), floor))
    return rng(au), rng(av)


def _alpha(obj, key: str, si, active):
    """A microfacet BSDF's roughness parameter ``key`` at ``si`` (texture or constant)."""
    child = _children(obj).get(key)
    if isinstance(child, mi.Texture):
        return child.eval_1(si, active)
    return mi.Float(float(np.array(mi.traverse(obj)[key]).reshape(-1)[0]))


def _sharp_lobe(obj, info: "BsdfInfo", name: str):
    """The roughness ranges of a rough conductor or dielectric; one whose roughness reaches
    below :data:`SHARP_ALPHA` is recorded in ``info.sharp`` (followed as a delta there, so
    its isotropic bound needs only α ≥ SHARP_ALPHA)."""
    au, av = _roughness(obj, 0.0)
    if max(au[0], av[0]) >= SHARP_ALPHA:
        return _roughness(obj)
    if info.mixing or info.sharp is not None:
        raise ValueError(f"BSDF {info.name}: a {name} whose roughness reaches "
                         f"{max(au[0], av[0]):g} < {SHARP_ALPHA:g} (a mirror there) inside a "
                         "blendbsdf, mask or two-sided pair has no lightcuts bound; use it "
                         "on its own (or in a twosided, bumpmap, normalmap)")
    info.sharp = obj
    return _roughness(obj, SHARP_ALPHA if au == av else MITSUBA_ALPHA)


def _distribution(obj) -> int:
    m = re.search(r"distribution\s*=\s*(\w+)", str(obj))
    return GGX if m and m.group(1) == "ggx" else BECKMANN


def describe(bsdf) -> BsdfInfo:
    """How to bound ``bsdf`` (see module doc); ValueError for what cannot be bounded."""
    info = BsdfInfo(bsdf.class_name())
    _walk(bsdf, np.ones(3), info, False)
    merged = {}
    for lobe in info.lobes:
        if lobe.key() in merged:
            merged[lobe.key()].ks = np.maximum(merged[lobe.key()].ks, lobe.ks)
        else:
            merged[lobe.key()] = dataclasses.replace(lobe, ks=np.array(lobe.ks, np.float64))
    info.lobes = [l for l in merged.values() if np.any(l.ks > 0)]
    return info


def _walk(obj, weight, info: BsdfInfo, in_twosided: bool) -> None:
    name = obj.class_name()
    kids = _children(obj)
    if name in DELTA_CLASSES:
        return
    if name in ("SmoothDiffuse", "SmoothPlastic"):
        info.measured = True
    elif name in ("RoughPlastic", "PolarizedPlastic"):
        # pplastic unpolarized (Mitsuba 3.9, RGB): spec·F(wi·h)·D·G / (4 cos θi) plus
        # ρ (1 − F(θi)) (1 − F(θo)) cos θo / π — roughplastic's two terms, the second measured.
        info.measured = True
        plugin = "roughplastic" if name == "RoughPlastic" else "pplastic"
        au, av = _roughness(obj, 0.0)
        if min(au[0], av[0]) < SHARP_ALPHA:
            raise ValueError(f"BSDF {info.name}: {plugin} with alpha < {SHARP_ALPHA:g} is a "
                             "mirror coat over its base, which lightcuts follows as a delta "
                             "only for plastic: use plastic")
        info.lobes.append(Lobe(_distribution(obj), weight * _hi(obj, "specular_reflectance"),
                               *_roughness(obj), eta=float(_hi(obj, "eta")[0]), fresnel=True,
                               flip_eta=not in_twosided))
    elif name == "RoughConductor":
        info.lobes.append(Lobe(_distribution(obj), weight * _hi(obj, "specular_reflectance"),
                               *_sharp_lobe(obj, info, "roughconductor")))
    elif name == "RoughDielectric":
        au, av = _sharp_lobe(obj, info, "roughdielectric")
        dist, eta = _distribution(obj), float(_hi(obj, "eta")[0])
        info.lobes.append(Lobe(dist, weight * _hi(obj, "specular_reflectance"), au, av,
                               eta=eta, fresnel=True, flip_eta=not in_twosided))
        info.lobes.append(Lobe(dist, weight * _hi(obj, "specular_transmittance"), au, av,
                               transmit=True, eta=eta, flip_eta=not in_twosided))
    elif name == "PhongBSDF":
        info.measured = True
        lo, hi = _range(obj, "exponent", 30.0)
        if lo[0] != hi[0]:
            raise ValueError(f"BSDF {name}: a textured 'exponent' is not supported by the "
                             "lightcuts bounds")
        info.lobes.append(Lobe(PHONG, weight * _hi(obj, "specular_reflectance", 0.2),
                               (float(hi[0]),) * 2, (float(hi[0]),) * 2))
    elif name == "Principled":
        from lightcuts.materials.principled import principled_lobes
        for d in principled_lobes(mi.traverse(obj), "", weight):
            info.lobes.append(Lobe(_NAMES[d["kind"]], np.asarray(d["ks"], np.float64),
                                   tuple(d["alpha_u"]), tuple(d["alpha_v"]),
                                   bool(d["transmit"]), float(d["eta"]),
                                   flip_eta=not in_twosided))
    elif name == "BlendBSDF":
        lo, hi = (np.clip(v, 0, 1) for v in _range(obj, "weight", 0.5))
        info.mixing += 1
        _walk(kids["bsdf_0"], weight * (1 - lo), info, in_twosided)
        _walk(kids["bsdf_1"], weight * hi, info, in_twosided)
        info.mixing -= 1
    elif name == "TwoSidedBRDF":
        sides = [kids["brdf_0"]]
        if kids["brdf_1"].ptr != kids["brdf_0"].ptr:
            sides.append(kids["brdf_1"])
        for side in sides:
            _walk(side, weight, info, True)
    elif name == "MaskBSDF":
        info.mixing += 1
        _walk(kids["nested_bsdf"], weight * np.clip(_hi(obj, "opacity", 0.5), 0, 1), info,
              in_twosided)
        info.mixing -= 1
    elif name in ("BumpMap", "NormalMap"):
        if info.perturbation is not None:
            raise ValueError(f"BSDF {info.name}: nests two bump/normal maps, which the "
                             "lightcuts bounds do not support")
        if name == "BumpMap":
            info.perturbation = Perturbation("bump", kids["nested_texture"],
                                             float(mi.traverse(obj)["scale"]), in_twosided)
        else:
            info.perturbation = Perturbation("normal", kids["normalmap"], 1.0, in_twosided)
        _walk(kids["nested_bsdf"], weight, info, in_twosided)
    else:
        # A Python plugin's class_name() is the base's: its own class names it better.
        shown = type(obj).__name__ if name == "BSDF" else name
        raise ValueError(f"BSDF {shown} has no lightcuts error bound (supported: "
                         f"{SUPPORTED_NAMES})")


class SharpLobes:
    """Where the rough conductors and dielectrics of a scene are sharper than
    :data:`SHARP_ALPHA` (module doc, "Sharp lobes"): :meth:`at` says per lane whether the hit's
    BSDF is a delta there; false (no lane) in a scene without such BSDFs."""

    def __init__(self, bsdfs):
        #: (registry id of the BSDF a hit carries, the microfacet BSDF whose α decides)
        self.entries = []
        for bsdf in bsdfs:
            try:
                info = describe(bsdf)
            except ValueError:  # refused (or left out) by the material table
                continue
            if info.sharp is not None:
                self.entries.append((registry_id(bsdf), info.sharp))

    def __bool__(self) -> bool:
        return bool(self.entries)

    def at(self, si, active) -> mi.Bool:
        idx = dr.reinterpret_array(mi.UInt32, si.bsdf())
        sharp = dr.zeros(mi.Bool, dr.width(active))
        for k, obj in self.entries:
            m = active & (idx == k)
            keys = ("alpha",) if "alpha" in _children(obj) else ("alpha_u", "alpha_v")
            alpha = _alpha(obj, keys[0], si, m)
            for key in keys[1:]:
                alpha = dr.maximum(alpha, _alpha(obj, key, si, m))
            sharp |= m & (alpha < SHARP_ALPHA)
        return sharp


def registry_id(bsdf) -> int:
    """The id by which a lane's ``BSDFPtr`` names ``bsdf``."""
    return int(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(bsdf))[0])


#: bits of a lobe's code above its kind (:func:`_lobe_code`)
TRANSMIT_BIT, FRESNEL_BIT = 16, 32


def _lobe_code(kind, transmit, fresnel):
    """A lobe's code in :attr:`_Slot.code` (scalars or numpy arrays alike)."""
    return kind + TRANSMIT_BIT * transmit + FRESNEL_BIT * fresnel


@dataclasses.dataclass
class _Slot:
    """The i-th lobe of every BSDF of a scene, as per-BSDF device arrays."""

    kinds: set  # (kind, transmit, fresnel) present in the scene
    code: mi.UInt32  # _lobe_code(kind, transmit, fresnel); 255: no lobe
    ks: mi.Color3f
    au: tuple
    av: tuple
    eta: mi.Float
    flip_eta: mi.Bool


class MaterialTable:
    """Per-BSDF bound parameters of a scene, indexed by the BSDF's registry id so that a lane
    finds its own with one gather per parameter.

    A BSDF without a bound is refused (ValueError), or with ``skip_unbounded`` left out of
    the table: ``bounded`` then says per registry id which BSDFs have one (the stochastic
    cut's importance, which works without M)."""

    def __init__(self, scene, skip_unbounded: bool = False):
        infos, ids = {}, set()
        for bsdf in scene_bsdfs(scene):  # with those inside shapegroups (instances' hits)
            if registry_id(bsdf) in ids:
                continue
            ids.add(registry_id(bsdf))
            try:
                infos[registry_id(bsdf)] = describe(bsdf)
            except ValueError:
                if not skip_unbounded:
                    raise
        size = max(ids, default=0) + 1
        bounded = np.zeros(size, bool)
        bounded[list(infos)] = True
        self.bounded = mi.Bool(bounded)
        self.any_bounded, self.all_bounded = bool(infos), len(infos) == len(ids)
        self.measured = floats(np.array([float(infos[i].measured) if i in infos else 0.0
                                         for i in range(size)]))
        self.perturbations = [i.perturbation for i in infos.values() if i.perturbation]
        pidx = np.zeros(size, np.uint32)
        for i, info in infos.items():
            if info.perturbation is not None:
                pidx[i] = 1 + self.perturbations.index(info.perturbation)
        self.perturbation = uints(pidx)
        n_slots = max((len(i.lobes) for i in infos.values()), default=0)
        self.slots = [self._slot(infos, size, s) for s in range(n_slots)]

    @staticmethod
    def _slot(infos, size: int, s: int) -> _Slot:
        kind = np.full(size, 255, np.uint32)  # 255: no lobe in this slot
        ks = np.zeros((size, 3), np.float32)
        au, av = np.ones((size, 2), np.float32), np.ones((size, 2), np.float32)
        eta = np.ones(size, np.float32)
        transmit, fresnel, flip_eta = (np.zeros(size, bool) for _ in range(3))
        for i, info in infos.items():
            if s < len(info.lobes):
                lobe = info.lobes[s]
                kind[i], ks[i], au[i], av[i] = lobe.kind, lobe.ks, lobe.alpha_u, lobe.alpha_v
                eta[i], transmit[i], fresnel[i] = lobe.eta, lobe.transmit, lobe.fresnel
                flip_eta[i] = lobe.flip_eta
        used = [i for i, info in infos.items() if s < len(info.lobes)]
        kinds = {(int(kind[i]), bool(transmit[i]), bool(fresnel[i])) for i in used}
        code = np.where(kind == 255, 255, _lobe_code(kind, transmit, fresnel))
        return _Slot(kinds, uints(code.astype(np.uint32)), vec3(mi.Color3f, ks),
                     (floats(au[:, 0]), floats(au[:, 1])), (floats(av[:, 0]), floats(av[:, 1])),
                     floats(eta), mi.Bool(flip_eta))

    def at(self, si, bsdf, active) -> "MaterialBound":
        """The bound parameters of the BSDF at each lane's shading point."""
        idx = dr.select(active, dr.reinterpret_array(mi.UInt32, bsdf), 0)
        wi = si.to_world(si.wi)
        n_sh = si.sh_frame.n
        n = mi.Vector3f(n_sh)
        if self.perturbations:
            p = dr.gather(mi.UInt32, self.perturbation, idx, active)
            for k, pert in enumerate(self.perturbations, 1):
                m = active & (p == k)
                n = dr.select(m, pert.normal(si, m), n)
        cos_n = dr.dot(wi, n)
        back_lit = mi.has_flag(bsdf.flags(), mi.BSDFFlags.BackSide)
        # A one-sided BSDF seen from behind reflects nothing: a zero bound is exact.
        lit = active & ((dr.dot(wi, n_sh) > 0) | (cos_n > 0) | back_lit)
        flip = back_lit & (cos_n < 0)
        n = dr.select(flip, -n, n)
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, mi.BSDFFlags.DiffuseReflection)
        n_local = si.to_local(n)
        kd = bsdf.eval(ctx, si, n_local, lit) * dr.gather(mi.Float, self.measured, idx, active)
        if self.perturbations:
            kd /= shadow_terminator(n_local, n_local)
        cos_i = dr.maximum(dr.abs(dr.dot(wi, n)), 1e-4)
        slots = []
        for s in self.slots:
            eta = dr.gather(mi.Float, s.eta, idx, active)
            inverted = flip & dr.gather(mi.Bool, s.flip_eta, idx, active)
            slots.append(_LaneSlot(
                s.kinds, dr.select(lit, dr.gather(mi.UInt32, s.code, idx, active), 255),
                dr.gather(mi.Color3f, s.ks, idx, active),
                tuple(dr.gather(mi.Float, a, idx, active) for a in s.au),
                tuple(dr.gather(mi.Float, a, idx, active) for a in s.av),
                dr.select(inverted, dr.rcp(eta), eta)))
        kinds = {k for s in self.slots for k in s.kinds}
        reflect = any(k in MICROFACET | {PHONG} and not t for k, t, _ in kinds)
        r = 2.0 * dr.dot(n, wi) * n - wi
        return MaterialBound(n=mi.Frame3f(n), kd=dr.select(lit, kd, 0.0), wi=wi,
                             r=mi.Frame3f(r) if reflect else None, cos_i=cos_i, slots=slots,
                             back=mi.Frame3f(-wi) if any(f for *_, f in kinds) else None)


def shadow_terminator(n_local, wo_local):
    """The bump-terminator factor (Estevez et al. 2019) that Mitsuba's bump and normal maps
    multiply into their BSDF, at most 1 (1 when unperturbed). K_d measured at wo = n' carries
    it and is divided by it, so that the measured term bounds every other wo."""
    tan2 = lambda v: (dr.square(v.x) + dr.square(v.y)) / dr.maximum(dr.square(v.z), 1e-30)
    a2 = dr.minimum(0.125 * tan2(n_local), 1.0)
    return 2.0 / (1.0 + dr.sqrt(1.0 + a2 * tan2(wo_local)))


@dataclasses.dataclass
class _LaneSlot:
    kinds: set  # (kind, transmit, fresnel) present in the scene (trace-time specialisation)
    code: mi.UInt32  # as _Slot.code
    ks: mi.Color3f
    au: tuple
    av: tuple
    eta: mi.Float  # relative IOR across the surface as seen from this side


def ndf_bound(kind: int, c2, s2, au, av):
    """Upper bound of the normalised NDF at half vectors with cos²θh ≤ ``c2`` (per lane;
    ``s2`` = 1 − c2, computed by the caller without cancellation), over the roughness ranges
    ``au = (lo, hi)``, ``av = (lo, hi)`` (see module doc)."""
    c2, s2 = dr.clip(c2, 0.0, 1.0), dr.clip(s2, 0.0, 1.0)
    if kind == GTR1:
        # 1 + (α² − 1) c² written as s² + α² c²: no cancellation at sharp peaks.
        a2 = dr.minimum(dr.square(au[0]), 0.9999)
        return (a2 - 1.0) / (math.pi * dr.log(a2) * (s2 + a2 * c2))
    iso = (au[0] == av[0]) & (au[1] == av[1])
    t2 = s2 / dr.maximum(c2, 1e-30)
    a2 = dr.clip(t2, dr.square(au[0]), dr.square(au[1]))
    norm2 = dr.select(iso, a2, au[0] * av[0])
    width2 = dr.select(iso, a2, dr.square(dr.maximum(au[1], av[1])))
    if kind == GGX:
        return dr.rcp(math.pi * norm2 * dr.square(s2 / width2 + c2))
    beck = dr.exp(-t2 / width2) / (math.pi * norm2 * dr.maximum(c2 * c2, 1e-24))
    return dr.select(c2 > 0, beck, 0.0)


@dataclasses.dataclass
class MaterialBound:
    n: mi.Frame3f  # around the BSDF's (perturbed, side-corrected) shading normal
    kd: mi.Color3f
    wi: mi.Vector3f
    r: mi.Frame3f | None  # around the mirror direction (scenes with reflection lobes)
    cos_i: mi.Float
    slots: list
    back: mi.Frame3f | None = None  # around −wi (scenes with dielectric reflection lobes)

    @property
    def has_glossy(self) -> bool:
        """Whether some lobe is sharper than a cosine (refinement's criterion uses it)."""
        return any(k not in (DIFFUSE, UNIFORM) for s in self.slots for k, *_ in s.kinds)

    def glossy(self) -> mi.Bool:
        """:attr:`has_glossy` per lane: whether the lane's own BSDF has such a lobe."""
        here = dr.zeros(mi.Bool, dr.width(self.cos_i))
        for s in self.slots:
            for kind, transmit, fresnel in s.kinds:
                if kind not in (DIFFUSE, UNIFORM):
                    here |= s.code == _lobe_code(kind, transmit, fresnel)
        return here

    def bound(self, dmin, dmax) -> mi.Color3f:
        """M^bound for light directions in the box [dmin, dmax] (vectors from the shading
        point; unnormalised)."""
        cos_n = self.cos_bound(self.n, dmin, dmax)
        front = cos_n > 0
        cos_n = dr.maximum(cos_n, 0.0)
        m = self.kd * cos_n
        cos_r = c2 = s2 = None
        if self.r is not None:
            cos_r = self.cos_bound(self.r, dmin, dmax)
            c2 = 0.5 * (1.0 + cos_r)  # cos²(δ_min / 2) ≥ cos²θh
            s2 = 0.5 * (1.0 - cos_r)
        transmit = cos_h = None
        for slot in self.slots:
            for kind, is_t, fresnel in sorted(slot.kinds):
                if is_t:
                    transmit = transmit or _Transmission(self, dmin, dmax)
                    value = transmit.bound(kind, slot)
                else:
                    value = self._reflection(kind, slot, cos_n, front, cos_r, c2, s2)
                if fresnel:
                    if cos_h is None:
                        # F(wi·h) grows as wi·h = sqrt((1 + wi·wo) / 2) falls: the smallest
                        # wi·wo over the box (minus the largest cosine to −wi) bounds it.
                        c = -self.cos_bound(self.back, dmin, dmax)
                        cos_h = dr.sqrt(dr.clip(0.5 * (1.0 + c), 0.0, 1.0))
                    value *= mi.fresnel(cos_h, slot.eta)[0]
                m += dr.select(slot.code == _lobe_code(kind, is_t, fresnel), slot.ks * value,
                               0.0)
        return m

    def cos_bound(self, frame, dmin, dmax):
        """The largest cosine between ``frame``'s axis (``n``, ``r`` or ``back``) and the box:
        a hook for bounds over many shading points (lightcuts.cut.multidim widens it)."""
        return box_cos_bound(frame, dmin, dmax)

    def _reflection(self, kind, slot, cos_n, front, cos_r, c2, s2):
        if kind == DIFFUSE:
            return cos_n
        if kind == UNIFORM:
            return dr.select(front, 1.0, 0.0)
        if kind == PHONG:
            e = slot.au[0]
            return (e + 2.0) * (0.5 / math.pi) * dr.power(dr.maximum(cos_r, 0.0), e) * cos_n
        d = ndf_bound(kind, c2, s2, slot.au, slot.av)
        return dr.select(front, dr.minimum(d / (4.0 * self.cos_i), 1e30), 0.0)


class _Transmission:
    """The geometric quantities of the transmission bound for one box (module doc)."""

    def __init__(self, mat: MaterialBound, dmin, dmax):
        self.mat, self.dmin, self.dmax = mat, dmin, dmax
        self.behind = box_cos_bound(mat.n, -dmax, -dmin) > 0
        self.r_hi = dr.sqrt(dr.squared_norm(dr.maximum(dr.abs(dmin), dr.abs(dmax))))
        self.r_lo = dr.sqrt(dist2_to_box(mi.Point3f(0.0), mi.Point3f(dmin), mi.Point3f(dmax)))

    def bound(self, kind, slot):
        wi = self.mat.wi
        a, b = wi * self.r_lo, wi * self.r_hi
        vlo = dr.minimum(a, b) + slot.eta * self.dmin
        vhi = dr.maximum(a, b) + slot.eta * self.dmax
        cos_m = dr.maximum(box_cos_bound(self.mat.n, vlo, vhi),
                           box_cos_bound(self.mat.n, -vhi, -vlo))
        cos_m = dr.clip(cos_m, 0.0, 1.0)
        d = ndf_bound(kind, dr.square(cos_m), (1.0 - cos_m) * (1.0 + cos_m), slot.au, slot.av)
        v_min2 = dist2_to_box(mi.Point3f(0.0), mi.Point3f(vlo), mi.Point3f(vhi))
        j2 = dr.maximum(v_min2 / dr.maximum(dr.square(self.r_hi), 1e-30),
                        dr.square(1.0 - slot.eta))
        value = d / (self.mat.cos_i * j2)
        return dr.select(self.behind, dr.minimum(value, 1e30), 0.0)

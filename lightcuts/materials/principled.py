"""Conservative lobe bounds for Mitsuba's ``principled`` BSDF (thesis ch. 3–4.1 "Material bound").

Lightcuts needs, per BSDF, an upper bound of ``f·cosθo`` over a box of light directions; the
kernel in :mod:`lightcuts.materials.bounds` evaluates sums of *lobes* (``diffuse``: ks·cos⁺θo,
``uniform``: ks, ``ggx``: ks·D(θh_min)/(4cosθi), ``gtr1``: the same with Berry's NDF, and
``ggx`` with ``transmit``: ks·D(h_t)/(cosθi|wi+η wo|²)). This module maps a
principled BSDF's parameters to such lobes. Each inequality below is over *every* shading
point and view direction (ks is per material), with textured parameters at their extreme
texel (bilinear and nearest filtering interpolate convexly, so texel extremes bound them).

Notation follows Mitsuba 3.9's ``principled.cpp`` / ``principledhelpers.h``, in the frame
where the camera is above (cosθi = c_i > 0): m metallic, s spec_trans, r roughness,
brdf = (1−m)(1−s) ≤ (1−m_lo)(1−s_lo), bsdf = (1−m)s ≤ (1−m_lo)s_hi, Schlick weights
F_x = (1−c_x)⁵ ∈ [0, 1], cosθd = wh·wo, ρ the base colour.

- **Diffuse + retro-reflection** (``ρ/π·brdf·c_o·g``). With R_r = 2r cos²θd ∈ [0, 2r],
  ``g = (1−F_i/2)(1−F_o/2) + R_r(F_o+F_i+F_oF_i(R_r−1)) = A + F_o·B`` with
  A = 1 − F_i/2 + R_r F_i ≤ max(1, ½+2r) and B = R_r(1+F_i(R_r−1)) − (1−F_i/2)/2 ≤
  max(0, 2r−½, 4r²−¼) (both linear in F_i, increasing in R_r). As c_o·F_o ≤ max c(1−c)⁵ =
  5⁵/6⁶: c_o g ≤ A_max·c_o (``diffuse``) + 5⁵/6⁶·B_max⁺ (``uniform``).
- **Fake subsurface** (``flatness``): c_o f_ss = 1.25(F_ss·h + c_o/2) with
  h = c_o/(c_o+c_i) − c_o/2 ∈ [0, 1 − c_o/2] and 0 ≤ F_ss ≤ max(1, r)² =: S, so
  c_o f_ss ≤ 1.25·S (``uniform``; S ≥ 1). lerp(g, f_ss, flatness) with g, f_ss ≥ 0 is at most
  (1−fl_lo)·g_max + fl_hi·f_ss,max.
- **Sheen** (``sheen(1−m)·F_d·c_sheen·c_o``): the angle between wi and wo is at most θo + π/2,
  so θd ≤ θo/2 + π/4 and F_d c_o ≤ max_θ cosθ(1−cos(θ/2+π/4))⁵ = 0.13213 (at θo ≈ 71°)
  (``uniform``). c_sheen = lerp(1, ρ/lum(ρ), sheen_tint), increasing in ρ/lum, which over a
  bilinear texture is at most its largest texel value (mediant inequality).
- **Specular reflection** (``F·D·G/(4c_i)``, GGX): F = (1−m)(1−t)F_diel + m·Schlick(ρ) +
  (1−m)t·Schlick(c_tint R0(η)), each Schlick(R) ∈ [R, 1] ≤ max(1, R), F_diel ≤ 1: a multilinear
  function of (m, t) maximised at the corners of [m_lo, m_hi]×[t_lo, t_hi]; G ≤ 1.
  α_x = max(10⁻³, r²/a), α_y = max(10⁻³, r²a), a = √(1−0.9·anisotropic): α_x is smallest at
  (r_lo, an_lo), largest at (r_hi, an_hi); α_y the other way round in anisotropic.
- **Clearcoat** (``0.25·cc·F_cc·D₁·G_cc·c_o``: Mitsuba omits the 1/(4 c_i c_o)): written as
  the ``gtr1`` form cc·D₁/(4c_i) times F_cc·G_cc·c_i·c_o, with G_cc ≤ 1 and, as the angle
  between wi and wo is 2θd ≤ θi + θo, c_i c_o ≤ (1 + cos(θi+θo))/2 ≤ cos²θd. For eta ≥ 1
  F_cc = 0.04 + 0.96(1−cosθd)⁵, and (0.04 + 0.96(1−x)⁵)x² ≤ 0.04 on [0, 1] (its maximum is at
  x = 1): ks = 0.04·cc (F_cc ≤ 1, ks = cc, for eta < 1). α = lerp(0.1, 0.001, gloss) ∈
  [α_lo, α_hi]; with u = α², D₁ = (1−u)/(π|ln u|(sin²θh + u cos²θh)) so
  D₁(u) ≤ D₁(u_lo)·ln α_lo / ln α_hi for u ∈ [u_lo, u_hi] (numerator falls, the denominator's
  second factor rises): one lobe at α_lo, ks scaled by that ratio (1 for a constant gloss).
  Float32 guard: Mitsuba evaluates D₁'s denominator as 1 + (α²−1)cos²θh in float32, which
  cancels near the peak (measured: up to 1.45× the exact D₁ at α = 10⁻³, 1.10× at 2·10⁻³,
  error ≈ 4.5·10⁻⁷/α²); ks is multiplied by 1 + 10⁻⁶/α_lo². (A kernel evaluating D₁ should use
  the cancellation-free sin²θh + α²cos²θh.)
- **Specular transmission** (Radiance mode): sqrt(ρ)·bsdf·(1−F)·D·G·|wi·h||wo·h|·η²·s/
  (c_i(wi·h+η wo·h)²) with η = η_path and Mitsuba's radiance scale s = 1/η², so η²s = 1 and,
  with (1−F), G ≤ 1, it is at most ks·D(h)·|wi·h||wo·h|/(c_i(wi·h+η wo·h)²) ≤
  ks·D(h)/(c_i|wi+η wo|²) (the ``transmit`` lobe of :mod:`lightcuts.materials.bounds`):
  ks = sqrt(ρ)_max·bsdf_max on both sides.
- **Camera inside** (c_i < 0; only with spec_trans): reflection is bsdf·F_diel·D·G/(4|c_i|)
  and transmission as above with η = 1/eta; diffuse, sheen and clearcoat are front-side only.
  The front lobes with the transmission η inverted therefore bound this side too (the front
  Fresnel bound is ≥ 1 ≥ bsdf); ``back=True`` gives the tighter set (reflection ks = bsdf_max,
  no diffuse, sheen or clearcoat).
"""
from __future__ import annotations

import math

import numpy as np

#: max_c c·(1−c)^5, the Schlick weight times a cosine.
SCHLICK_COS_MAX = 5.0 ** 5 / 6.0 ** 6
#: max_θ cosθ·(1 − cos(θ/2 + π/4))^5 (rounded up), the sheen factor F_d·cosθo.
SHEEN_COS_MAX = 0.13214
#: max over x = cosθd of Schlick(0.04, x)·x², the clearcoat's F_cc·cosθi·cosθo (eta ≥ 1).
CLEARCOAT_FCOS_MAX = 0.04
#: Mitsuba's float32 GTR1 overshoots the exact D by at most ≈ 4.5e-7/α² (relative); margin:
GTR1_FLOAT32_GUARD = 1e-6
#: Mitsuba's rgb luminance weights (mi.luminance in RGB variants).
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])

#: Parameters whose bound derivation assumes a value in [0, 1] (Mitsuba's documented range).
UNIT = ("metallic", "spec_trans", "flatness", "spec_tint", "sheen_tint", "anisotropic",
        "clearcoat_gloss")
NONNEGATIVE = ("roughness", "sheen", "clearcoat")


def _texels(params, key: str) -> np.ndarray:
    """All values a texture parameter can interpolate between, as (N, channels): a constant,
    a bitmap's texels, or both colours of a checkerboard."""
    if key + ".value" in params:
        return np.array(params[key + ".value"], np.float64).reshape(1, -1)
    if key + ".data" in params:
        data = np.array(params[key + ".data"], np.float64)
        return data.reshape(-1, data.shape[-1])
    if key + ".color0.value" in params or key + ".color0.data" in params:
        a, b = _texels(params, key + ".color0"), _texels(params, key + ".color1")
        return np.concatenate([np.broadcast_to(a, (a.shape[0], max(a.shape[1], b.shape[1]))),
                               np.broadcast_to(b, (b.shape[0], max(a.shape[1], b.shape[1])))])
    if any(k.startswith(key + ".") for k in params.keys()):
        raise ValueError(f"principled parameter '{key}': texture type not supported by the "
                         "lightcuts bounds (supported: constant, bitmap, checkerboard)")
    raise ValueError(f"principled parameter '{key}' is missing from the traversed parameters")


def _check_finite(key: str, values: np.ndarray, lo: float, hi: float):
    if not np.all(np.isfinite(values)) or values.min() < lo or values.max() > hi:
        raise ValueError(f"principled parameter '{key}' has values in "
                         f"[{values.min():g}, {values.max():g}]; the lightcuts bound needs "
                         f"finite values in [{lo:g}, {hi:g}]")


def _scalar_range(params, key: str, lo: float = 0.0, hi: float = 1.0) -> tuple[float, float]:
    """(min, max) of a float texture as Mitsuba's eval_1 reads it (luminance of RGB texels)."""
    t = _texels(params, key)
    v = t @ LUMINANCE if t.shape[1] == 3 else t[:, 0]
    _check_finite(key, v, lo, hi)
    return float(v.min()), float(v.max())


def _color(params, key: str) -> np.ndarray:
    """The base colour's texels as (N, 3)."""
    t = _texels(params, key)
    t = np.broadcast_to(t, (t.shape[0], 3)) if t.shape[1] == 1 else t
    _check_finite(key, t, 0.0, math.inf)
    return t


def _tint_max(base: np.ndarray) -> np.ndarray:
    """Per-channel maximum of Mitsuba's tint colour ρ/lum(ρ) (1 where lum = 0)."""
    lum = base @ LUMINANCE
    tint = np.where(lum[:, None] > 0, base / np.where(lum > 0, lum, 1.0)[:, None], 1.0)
    return tint.max(axis=0)


def _eta(params, prefix: str) -> float:
    """Mitsuba's m_eta: the ``eta`` parameter, or derived from ``specular``."""
    if prefix + "eta" in params:
        eta = float(np.array(params[prefix + "eta"]).reshape(-1)[0])
        if not (math.isfinite(eta) and eta > 0):
            raise ValueError(f"principled parameter '{prefix}eta' = {eta}; must be > 0")
        return 1.001 if eta == 1.0 else eta
    spec = float(np.array(params[prefix + "specular"]).reshape(-1)[0])
    _check_finite(prefix + "specular", np.array([spec]), 0.0, 1.0)
    spec = np.float32(1e-3 if spec == 0.0 else spec)
    return float(np.float32(2.0) / (np.float32(1.0) - np.sqrt(np.float32(0.08) * spec))
                 - np.float32(1.0))


def _alphas(r: tuple, an: tuple) -> tuple[tuple, tuple]:
    """(α_x range, α_y range) of the GGX lobe, in float32 as Mitsuba computes them."""
    f = np.float32
    aspect = [np.sqrt(f(1.0) - f(0.9) * f(a)) for a in an]  # aspect[0] ≥ aspect[1]
    r2 = [f(x) * f(x) for x in r]
    ax = (max(f(1e-3), r2[0] / aspect[0]), max(f(1e-3), r2[1] / aspect[1]))
    ay = (max(f(1e-3), r2[0] * aspect[1]), max(f(1e-3), r2[1] * aspect[0]))
    return tuple(map(float, ax)), tuple(map(float, ay))


def _lobe(kind: str, ks, alpha_u=(1.0, 1.0), alpha_v=(1.0, 1.0), transmit=False, eta=1.0):
    return {"kind": kind, "ks": np.asarray(ks, np.float64) * np.ones(3), "alpha_u": alpha_u,
            "alpha_v": alpha_v, "transmit": transmit, "eta": float(eta)}


def _diffuse_lobes(brdf_max, fl, r_hi, base_max, tint_max, sheen, sheen_tint, m_lo):
    a_max = max(1.0, 0.5 + 2.0 * r_hi)
    b_max = max(0.0, 2.0 * r_hi - 0.5, 4.0 * r_hi ** 2 - 0.25)
    ss_max = max(1.0, r_hi) ** 2
    kd = brdf_max * base_max / math.pi
    uniform = kd * ((1.0 - fl[0]) * SCHLICK_COS_MAX * b_max + fl[1] * 1.25 * ss_max)
    c_sheen = np.maximum(1.0 + sheen_tint[0] * (tint_max - 1.0),
                         1.0 + sheen_tint[1] * (tint_max - 1.0))
    uniform = uniform + sheen[1] * (1.0 - m_lo) * c_sheen * SHEEN_COS_MAX
    return [_lobe("diffuse", kd * (1.0 - fl[0]) * a_max), _lobe("uniform", uniform)]


def _fresnel_max(m, t, base_max, tint_max, eta) -> np.ndarray:
    """Upper bound of Mitsuba's principled_fresnel on the front side (per channel)."""
    r0 = ((eta - 1.0) / (eta + 1.0)) ** 2
    metal, tinted = np.maximum(1.0, base_max), np.maximum(1.0, tint_max * r0)
    corners = [(1 - mc) * (1 - tc) + mc * metal + (1 - mc) * tc * tinted
               for mc in m for tc in t]
    return np.max(corners, axis=0)


def principled_lobes(params, prefix: str, weight: np.ndarray, back: bool = False) -> list[dict]:
    """Lobes bounding ``f·cosθo`` of the principled BSDF whose parameters are ``params[prefix
    + name]`` (``params`` = mi.traverse of the top-level BSDF), each ks multiplied by the RGB
    ``weight``. ``back=False``: camera on the front side (cosθi > 0); ``back=True``: camera
    inside the material (cosθi < 0), in the frame flipped so that it is above. Lobes that are
    identically zero are left out. ValueError for parameters outside their documented range
    or textures other than constant / bitmap / checkerboard."""
    weight = np.asarray(weight, np.float64) * np.ones(3)
    rng = {k: _scalar_range(params, prefix + k) for k in UNIT}
    rng.update({k: _scalar_range(params, prefix + k, 0.0, math.inf) for k in NONNEGATIVE})
    base = _color(params, prefix + "base_color")
    base_max, tint_max = base.max(axis=0), _tint_max(base)
    eta = _eta(params, prefix)
    m, st = rng["metallic"], rng["spec_trans"]
    bsdf_max = (1.0 - m[0]) * st[1]
    au, av = _alphas(rng["roughness"], rng["anisotropic"])
    trans_ks = np.sqrt(base_max) * bsdf_max
    if back:
        lobes = [_lobe("ggx", np.full(3, bsdf_max), au, av),
                 _lobe("ggx", trans_ks, au, av, True, 1.0 / eta)]
    else:
        gloss = rng["clearcoat_gloss"]
        cc_alpha = (0.1 + (0.001 - 0.1) * gloss[1], 0.1 + (0.001 - 0.1) * gloss[0])
        f_cos = CLEARCOAT_FCOS_MAX if eta >= 1.0 else 1.0
        cc_ks = (rng["clearcoat"][1] * f_cos * math.log(cc_alpha[0]) / math.log(cc_alpha[1])
                 * (1.0 + GTR1_FLOAT32_GUARD / cc_alpha[0] ** 2))
        lobes = _diffuse_lobes((1.0 - m[0]) * (1.0 - st[0]), rng["flatness"],
                               rng["roughness"][1], base_max, tint_max, rng["sheen"],
                               rng["sheen_tint"], m[0])
        lobes += [_lobe("ggx", _fresnel_max(m, rng["spec_tint"], base_max, tint_max, eta),
                        au, av),
                  _lobe("gtr1", cc_ks, (cc_alpha[0], cc_alpha[1]), (cc_alpha[0], cc_alpha[1])),
                  _lobe("ggx", trans_ks, au, av, True, eta)]
    for lobe in lobes:
        lobe["ks"] = lobe["ks"] * weight
    return [lobe for lobe in lobes if np.any(lobe["ks"] > 0)]

"""Principled lobes (lightcuts/materials/principled.py) bound Mitsuba's own principled ``bsdf.eval``.

The lobes are evaluated here by an independent numpy reference of their semantics at a single
light direction (for one direction the box bounds are exact: θh_min is the half-vector's angle,
max cos⁺θo is cosθo), in float64, and compared with Mitsuba's f·cosθo for many random
(wi, wo) pairs — uniform on the sphere, around the mirror direction and around the refracted
direction — and many random parameter sets, extremes included."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts  # noqa: F401  (variant)
from lightcuts.materials.principled import SHEEN_COS_MAX, principled_lobes

RTOL, ATOL = 1e-2, 1e-6  # Mitsuba's float32 half vector: at α = 10⁻³, η ≈ 1 D moves 0.6%
TEXTURED = ("roughness", "anisotropic", "metallic", "spec_trans", "sheen", "sheen_tint",
            "flatness", "spec_tint", "clearcoat", "clearcoat_gloss")


# ---- numpy reference of the lobe semantics at one direction ---------------------------------

def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _ggx_bound(c, au, av):
    """The normalised GGX NDF bounded over the lobe's roughness ranges at cosθh = c."""
    c2 = np.clip(c * c, 0.0, 1.0)
    s2 = 1.0 - c2
    if au == av:  # isotropic: the largest D over α ∈ [lo, hi] is at α = clip(tanθh)
        a = np.clip(np.sqrt(s2 / np.maximum(c2, 1e-300)), au[0], au[1])
        return a * a / (math.pi * (a * a * c2 + s2) ** 2)
    a_max = max(au[1], av[1])
    return 1.0 / (math.pi * au[0] * av[0] * (c2 + s2 / a_max ** 2) ** 2)


def _gtr1(c, alpha):
    a2 = alpha * alpha
    return (a2 - 1.0) / (math.pi * math.log(a2) * (1.0 + (a2 - 1.0) * c * c))


def lobe_values(lobes, wi, wo):
    """Σ lobes at single directions: wi, wo (N, 3) in the side-corrected frame (wi_z > 0)."""
    ci, co = wi[:, 2], wo[:, 2]
    total = np.zeros((len(wi), 3))
    for lobe in lobes:
        kind, ks = lobe["kind"], lobe["ks"][None, :]
        if kind == "diffuse":
            v = np.maximum(co, 0.0)
        elif kind == "uniform":
            v = (co > 0).astype(float)
        elif not lobe["transmit"]:
            c = _unit(wi + wo)[:, 2]
            d = _gtr1(c, lobe["alpha_u"][0]) if kind == "gtr1" else \
                _ggx_bound(c, lobe["alpha_u"], lobe["alpha_v"])
            v = np.where(co > 0, d / (4.0 * ci), 0.0)
        else:
            eta = lobe["eta"]
            h = _unit(wi + eta * wo)
            h *= np.sign(h[:, 2:3])
            wih, woh = np.sum(wi * h, 1), np.sum(wo * h, 1)
            d = _ggx_bound(h[:, 2], lobe["alpha_u"], lobe["alpha_v"])
            # the form with |wi·h||wo·h| ≤ 1 kept: stricter than the kernel's D/(c_i|wi+ηwo|²)
            v = d * np.abs(wih * woh) / (ci * (wih + eta * woh) ** 2)
            v = np.where((co < 0) & (wih > 0) & (woh < 0), v, 0.0)
        total += ks * v[:, None]
    return total


# ---- Mitsuba side ------------------------------------------------------------------------------

def mitsuba_eval(bsdf, wi, wo, uv):
    n = len(wi)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.sh_frame = mi.Frame3f(mi.Normal3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    si.wi = mi.Vector3f(*wi.T.astype(np.float32))
    si.uv = mi.Point2f(*uv.T.astype(np.float32))
    value = bsdf.eval(mi.BSDFContext(mi.TransportMode.Radiance), si,
                      mi.Vector3f(*wo.T.astype(np.float32)))
    return np.array(value, np.float64).T


def _bitmap(values):
    """A K×1 nearest-filtered bitmap: texel k holds values[k] (K, C)."""
    data = np.asarray(values, np.float32).reshape(1, len(values), -1)
    return {"type": "bitmap", "data": mi.TensorXf(data), "raw": True, "filter_type": "nearest"}


def random_sets(rng, k):
    """k parameter sets: each value uniform in [0, 1], or (30%) one of the extremes 0 and 1."""
    sets = {name: rng.random(k) for name in TEXTURED}
    for name in TEXTURED:
        pick = rng.random(k) < 0.3
        sets[name][pick] = rng.integers(0, 2, pick.sum())
    sets["base_color"] = rng.random((k, 3))
    sets["base_color"][rng.random(k) < 0.2] = 1.0
    sets["base_color"][rng.random(k) < 0.1] = [0.0, 0.0, 1.0]  # large spec/sheen tints
    return sets


def set_params(params, k):
    """The constant parameters of texel k of a per-set principled, as a traverse()-like dict."""
    out = {f"{name}.value": np.array(params[f"{name}.data"])[0, k] if f"{name}.data" in params
           else params[f"{name}.value"] for name in TEXTURED + ("base_color",)}
    out.update({key: params[key] for key in ("eta", "specular") if key in params})
    return out


def directions(rng, n, alpha, eta, back=False):
    """(wi, wo) in Mitsuba's frame, a third each: wo uniform, reflected and refracted about a
    microfacet normal a few α from n (the peaks of the glossy lobes)."""
    wi = _unit(rng.normal(size=(n, 3)))
    wi[:, 2] = np.abs(wi[:, 2]) + 1e-3
    wi = _unit(wi)
    spread = alpha[:, None] * rng.exponential(2.0, (n, 1))
    h = _unit(np.concatenate([rng.normal(size=(n, 2)) * spread, np.ones((n, 1))], 1))
    cos = np.sum(wi * h, 1, keepdims=True)
    reflected = 2.0 * cos * h - wi
    e = 1.0 / eta if back else eta
    k = 1.0 - (1.0 - cos ** 2) / e ** 2
    refracted = -wi / e + (cos / e - np.sqrt(np.maximum(k, 0.0))) * h
    wo = _unit(rng.normal(size=(n, 3)))
    third = np.arange(n) % 3
    wo = np.where((third == 1)[:, None], reflected, wo)
    wo = np.where(((third == 2) & (k[:, 0] > 0) & (cos[:, 0] > 0))[:, None], refracted, wo)
    wo = _unit(wo)
    if back:
        wi[:, 2], wo[:, 2] = -wi[:, 2], -wo[:, 2]
    # what Mitsuba sees, in float32
    return wi.astype(np.float32).astype(np.float64), wo.astype(np.float32).astype(np.float64)


def check_bound(bound, value):
    assert value.max() > 0, "Mitsuba's values are all zero: nothing to bound"
    slack = bound * (1.0 + RTOL) + ATOL - value
    worst = np.unravel_index(np.argmin(slack), slack.shape)
    assert slack.min() >= 0, (f"eval {value[worst]:.6g} above bound {bound[worst]:.6g} "
                              f"at sample {worst}")


ETAS = [{"specular": 0.5}, {"eta": 1.33}, {"eta": 2.4}, {"specular": 0.0}]


@pytest.mark.parametrize("back", [False, True])
@pytest.mark.parametrize("ior", ETAS, ids=lambda d: "_".join(f"{k}{v}" for k, v in d.items()))
def test_random_parameter_sets_bound_mitsuba(ior, back):
    """For each of 160 parameter sets (one texel each of a per-set principled BSDF),
    Σ lobes ≥ Mitsuba's f·cosθo at 96 direction pairs, camera outside or inside (there with
    the ``back`` lobes and with the front lobes, transmission η inverted)."""
    rng = np.random.default_rng(7 + len(ior) + int(back))
    k, per = 160, 96
    sets = random_sets(rng, k)
    bsdf = mi.load_dict({"type": "principled", **ior,
                         **{name: _bitmap(sets[name]) for name in sets}})
    params = mi.traverse(bsdf)
    idx = np.repeat(np.arange(k), per)
    alpha = np.maximum(sets["roughness"][idx] ** 2, 1e-3)
    eta = 2.0 / (1.0 - math.sqrt(0.08 * max(ior.get("specular", 0.5), 1e-3))) - 1.0 \
        if "specular" in ior else ior["eta"]
    wi, wo = directions(rng, k * per, alpha, eta, back)
    uv = np.stack([(idx + 0.5) / k, np.full(k * per, 0.5)], 1)
    value = mitsuba_eval(bsdf, wi, wo, uv)
    flip = np.array([1.0, 1.0, -1.0 if back else 1.0])
    bound, bound_front = np.zeros_like(value), np.full_like(value, np.inf)
    for s in range(k):
        lanes = slice(s * per, (s + 1) * per)
        lobes = principled_lobes(set_params(params, s), "", np.ones(3), back=back)
        bound[lanes] = lobe_values(lobes, wi[lanes] * flip, wo[lanes] * flip)
        if back:  # materials.py's way: the front lobes with the transmission's η inverted
            front = [dict(l, eta=1.0 / l["eta"]) if l["transmit"] else l
                     for l in principled_lobes(set_params(params, s), "", np.ones(3))]
            bound_front[lanes] = lobe_values(front, wi[lanes] * flip, wo[lanes] * flip)
    assert np.count_nonzero(value.max(1) > 1e-3) > k * per / 10  # the test sees real values
    check_bound(bound, value)
    check_bound(bound_front, value)


def grazing_directions(rng, n):
    """Directions where the diffuse, retro-reflection, fake-subsurface and sheen terms peak:
    cosθi down to 10⁻³, wo uniform, retro (near wi) or opposite (near −wi mirrored in n)."""
    cos_i = np.where(rng.random(n) < 0.5, rng.random(n) ** 4, rng.random(n)) + 1e-3
    phi = rng.random(n) * 2 * math.pi
    sin_i = np.sqrt(np.maximum(1 - cos_i ** 2, 0))
    wi = _unit(np.stack([sin_i * np.cos(phi), sin_i * np.sin(phi), cos_i], 1))
    wo = _unit(rng.normal(size=(n, 3)))
    wo[:, 2] = np.abs(wo[:, 2])
    cos_o = rng.random(n)
    sin_o = np.sqrt(1 - cos_o ** 2)
    side = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]  # retro or forward
    aimed = np.stack([sin_o * np.cos(phi), sin_o * np.sin(phi), cos_o], 1) * [1, 1, 1]
    aimed[:, :2] *= side
    wo = np.where((np.arange(n) % 3 == 0)[:, None], wo, aimed)
    return wi.astype(np.float32).astype(np.float64), _unit(wo).astype(np.float32).astype(
        np.float64)


def per_set_bound(bsdf, k, wi, wo, kinds):
    """Σ of each lane's own set's lobes of the given kinds (lane i uses texel i // per)."""
    params, per = mi.traverse(bsdf), len(wi) // k
    bound = np.zeros((len(wi), 3))
    for s in range(k):
        lanes = slice(s * per, (s + 1) * per)
        lobes = [l for l in principled_lobes(set_params(params, s), "", np.ones(3))
                 if l["kind"] in kinds]
        bound[lanes] = lobe_values(lobes, wi[lanes], wo[lanes])
    return bound


def test_diffuse_retro_flatness_sheen_lobes_alone():
    """With eta = 1 (no dielectric Fresnel), metallic, spec_tint and clearcoat 0, Mitsuba's
    value is its diffuse, retro-reflection, fake-subsurface and sheen terms only: the
    ``diffuse`` and ``uniform`` lobes alone must bound it, at grazing cameras too."""
    rng = np.random.default_rng(11)
    k, per = 120, 150
    sets = random_sets(rng, k)
    for name in ("metallic", "spec_tint", "clearcoat"):
        sets[name][:] = 0.0
    del sets["spec_trans"]  # a spec_trans texture would move eta = 1 to 1.001
    sets["base_color"][rng.random(k) < 0.2] = 0.0  # sheen alone
    bsdf = mi.load_dict({"type": "principled", "eta": 1.0,
                         **{name: _bitmap(sets[name]) for name in sets}})
    wi, wo = grazing_directions(rng, k * per)
    idx = np.repeat(np.arange(k), per)
    value = mitsuba_eval(bsdf, wi, wo, np.stack([(idx + 0.5) / k, np.full(k * per, 0.5)], 1))
    check_bound(per_set_bound(bsdf, k, wi, wo, ("diffuse", "uniform")), value)


def test_clearcoat_lobe_alone():
    """A black base with eta = 1 leaves Mitsuba only the clearcoat: the ``gtr1`` lobe alone
    bounds it, for constant glosses and for a bilinear gloss texture spanning [0, 1]."""
    rng = np.random.default_rng(13)
    k, per = 64, 300
    sets = {name: np.zeros(k) for name in TEXTURED if name != "spec_trans"}
    sets["base_color"] = np.zeros((k, 3))
    sets["clearcoat"] = np.where(rng.random(k) < 0.5, 1.0, rng.random(k))
    sets["clearcoat_gloss"] = np.where(rng.random(k) < 0.3, 1.0, rng.random(k))
    bsdf = mi.load_dict({"type": "principled", "eta": 1.0,
                         **{name: _bitmap(sets[name]) for name in sets}})
    idx = np.repeat(np.arange(k), per)
    alpha = 0.1 + (0.001 - 0.1) * sets["clearcoat_gloss"][idx]
    wi, wo = directions(rng, k * per, alpha, 1.0)
    wi[::2] = _unit(wi[::2] * [0.1, 0.1, 1.0])  # near normal incidence, where F_cc·c_i·c_o peaks
    wo = np.where((np.arange(k * per) % 6 == 0)[:, None], wi * [-1, -1, 1], wo)
    value = mitsuba_eval(bsdf, wi, wo, np.stack([(idx + 0.5) / k, np.full(k * per, 0.5)], 1))
    check_bound(per_set_bound(bsdf, k, wi, wo, ("gtr1",)), value)
    # one bilinear gloss texture from 0 to 1: α takes every value in [0.001, 0.1]
    textured = mi.load_dict({"type": "principled", "eta": 1.0, "base_color": 0.0,
                             "clearcoat": 1.0, "clearcoat_gloss": {
                                 "type": "bitmap", "data": mi.TensorXf(np.array(
                                     [[[0.0], [1.0]]], np.float32))}})
    n = 40000
    uv = np.stack([rng.random(n) * 0.5 + 0.25, np.full(n, 0.5)], 1)  # the interpolated span
    alpha = 0.1 + (0.001 - 0.1) * np.clip((uv[:, 0] - 0.25) * 2, 0, 1)
    wi, wo = directions(rng, n, alpha, 1.0)
    wi = _unit(wi * [0.05, 0.05, 1.0])
    wo = np.where((np.arange(n) % 3 == 1)[:, None], wo, _unit(
        np.concatenate([rng.normal(size=(n, 2)) * alpha[:, None] * 3, np.ones((n, 1))], 1)))
    value = mitsuba_eval(textured, wi, wo, uv)
    lobes = [l for l in principled_lobes(mi.traverse(textured), "", np.ones(3))
             if l["kind"] == "gtr1"]
    check_bound(lobe_values(lobes, wi, wo), value)


def test_textured_parameters_use_extreme_texels():
    """Bilinear 5×4 textures on every parameter: one bound over the whole surface holds at
    random uv (values between texels included)."""
    rng = np.random.default_rng(3)
    maps = {name: {"type": "bitmap", "data": mi.TensorXf(rng.random((4, 5, 1), np.float32))}
            for name in TEXTURED}
    maps["base_color"] = {"type": "bitmap", "data": mi.TensorXf(rng.random((4, 5, 3),
                                                                           np.float32))}
    bsdf = mi.load_dict({"type": "principled", "eta": 1.5, **maps})
    n = 60000
    wi, wo = directions(rng, n, np.full(n, 0.05), 1.5)
    value = mitsuba_eval(bsdf, wi, wo, rng.random((n, 2)))
    bound = lobe_values(principled_lobes(mi.traverse(bsdf), "", np.ones(3)), wi, wo)
    check_bound(bound, value)


def test_nested_in_blend_with_weight():
    """The prefix of a nested principled and the blend weight are honoured: a blend with a
    black diffuse is (1 − w)·principled."""
    rng = np.random.default_rng(5)
    bsdf = mi.load_dict({"type": "blendbsdf", "weight": 0.3,
                         "a": {"type": "principled", "roughness": 0.2, "metallic": 0.6,
                               "clearcoat": 1.0, "clearcoat_gloss": 1.0, "sheen": 1.0},
                         "b": {"type": "diffuse", "reflectance": 0.0}})
    params = mi.traverse(bsdf)
    lobes = principled_lobes(params, "bsdf_0.", np.full(3, 0.7))
    n = 30000
    wi, wo = directions(rng, n, np.full(n, 0.04), 1.5)
    value = mitsuba_eval(bsdf, wi, wo, rng.random((n, 2)))
    check_bound(lobe_values(lobes, wi, wo), value)
    alone = principled_lobes(params, "bsdf_0.", np.ones(3))
    assert [l["kind"] for l in lobes] == [l["kind"] for l in alone]
    assert all(np.allclose(a["ks"] * 0.7, b["ks"]) for a, b in zip(alone, lobes))


def test_tight_at_the_peaks():
    """Not loose where it matters: a white metal's bound at the mirror direction is within
    the Smith G of Mitsuba's value, and a rough diffuse at normal incidence and exit within
    the retro-reflection allowance max(1, ½ + 2r) plus the sheen and Schlick uniforms."""
    wi = _unit(np.array([[math.sin(0.5), 0.0, math.cos(0.5)]]))
    mirror = wi * np.array([-1.0, -1.0, 1.0])
    metal = mi.load_dict({"type": "principled", "metallic": 1.0, "roughness": 0.3,
                          "base_color": {"type": "rgb", "value": [1.0, 1.0, 1.0]}})
    value = mitsuba_eval(metal, wi, mirror, np.zeros((1, 2)))
    bound = lobe_values(principled_lobes(mi.traverse(metal), "", np.ones(3)), wi, mirror)
    assert np.all(bound >= value) and np.all(bound <= 1.1 * value)
    # Diffuse only (spec_trans 0, no sheen): F ≤ 1 of the specular lobe is far from the peak.
    rough = mi.load_dict({"type": "principled", "roughness": 0.25, "specular": 0.0})
    n = np.array([[0.0, 0.0, 1.0]])
    wo = _unit(np.array([[0.3, 0.0, 1.0]]))
    value = mitsuba_eval(rough, n, wo, np.zeros((1, 2)))
    lobes = [l for l in principled_lobes(mi.traverse(rough), "", np.ones(3))
             if l["kind"] in ("diffuse", "uniform")]
    bound = lobe_values(lobes, n, wo)
    assert np.all(bound >= value) and np.all(bound <= 1.35 * value)


def test_sheen_constant_is_the_maximum():
    """SHEEN_COS_MAX bounds cosθo·F_d over every wi on the front side (dense grid)."""
    t_o = np.linspace(0.0, math.pi / 2, 801)[:, None]
    t_i = np.linspace(-math.pi / 2, math.pi / 2, 801)[None, :]  # wi in the plane of wo
    cos_d = np.cos(np.abs(t_o - t_i) / 2)
    value = np.cos(t_o) * (1.0 - cos_d) ** 5
    assert value.max() <= SHEEN_COS_MAX < value.max() * 1.001


def test_back_side_without_transmission_is_empty():
    bsdf = mi.load_dict({"type": "principled", "metallic": 0.5})
    assert principled_lobes(mi.traverse(bsdf), "", np.ones(3), back=True) == []


@pytest.mark.parametrize("key, value, message", [
    ("metallic.value", 1.5, "'metallic' has values in \\[1.5, 1.5\\]"),
    ("roughness.value", float("nan"), "'roughness'"),
    ("eta", -1.0, "'eta' = -1.0"),
])
def test_out_of_range_parameters_are_refused(key, value, message):
    params = dict(mi.traverse(mi.load_dict({"type": "principled", "eta": 1.5})).items())
    params[key] = value
    with pytest.raises(ValueError, match=message):
        principled_lobes(params, "", np.ones(3))


def test_unsupported_texture_is_refused():
    params = dict(mi.traverse(mi.load_dict({"type": "principled"})).items())
    del params["metallic.value"]
    params["metallic.attribute"] = "vertex_color"
    with pytest.raises(ValueError, match="'metallic': texture type not supported"):
        principled_lobes(params, "", np.ones(3))


def test_checkerboard_uses_both_colours():
    bsdf = mi.load_dict({"type": "principled", "clearcoat": {
        "type": "checkerboard", "color0": 0.2, "color1": 0.9}})
    lobes = principled_lobes(mi.traverse(bsdf), "", np.ones(3))
    (gtr1,) = [l for l in lobes if l["kind"] == "gtr1"]
    assert np.allclose(gtr1["ks"], 0.9 * 0.04 * (1 + 1e-6 / 0.1 ** 2))  # gloss 0: α = 0.1

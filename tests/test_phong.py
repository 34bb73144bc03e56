"""The ``phong`` BSDF: loading, the formula, reciprocity, energy, sampling, rendering, errors."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts  # noqa: F401  (variant + plugins)
from scenes import assert_nontrivial

T = mi.ScalarTransform4f
RNG_SEED = 1234


def load(**params):
    return mi.load_dict({"type": "phong", **params})


# ---------------------------------------------------------------- helpers
def random_dirs(rng, n, upper=False):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
    return v.astype(np.float32)


def dir_theta(theta, n=1):
    return np.tile([math.sin(theta), 0.0, math.cos(theta)], (n, 1)).astype(np.float32)


def make_si(wi):
    si = dr.zeros(mi.SurfaceInteraction3f, len(wi))
    si.wi = mi.Vector3f(wi.T)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    return si


def np_color(x):
    return np.array(x, dtype=np.float64).T.reshape(-1, 3)


def bsdf_eval(b, wi, wo):
    return np_color(b.eval(mi.BSDFContext(), make_si(wi), mi.Vector3f(wo.T)))


def bsdf_pdf(b, wi, wo):
    return np.array(b.pdf(mi.BSDFContext(), make_si(wi), mi.Vector3f(wo.T)), dtype=np.float64)


def reference(wi, wo, kd, ks, n):
    """Independent numpy version: (kd/π + ks (n+2)/(2π) max(0, r·wo)^n) cosθo, one-sided."""
    wi, wo = wi.astype(np.float64), wo.astype(np.float64)
    r = wi * np.array([-1.0, -1.0, 1.0])
    cos_a = np.clip(np.sum(r * wo, axis=1), 0.0, None)
    f = np.asarray(kd)[None] / np.pi + np.asarray(ks)[None] * ((n + 2) / (2 * np.pi)
                                                             * cos_a ** n)[:, None]
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    return np.where(ok[:, None], f * wo[:, 2:3], 0.0)


def hemisphere_grid(n_mu=600, n_phi=1200):
    """Midpoint quadrature over the upper hemisphere, uniform in (cosθ, φ): equal dω per node."""
    mu = (np.arange(n_mu) + 0.5) / n_mu
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2 * np.pi
    M, P = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - M ** 2)
    d = np.stack([s * np.cos(P), s * np.sin(P), M], -1).reshape(-1, 3).astype(np.float32)
    return d, 2 * np.pi / (n_mu * n_phi)


# ---------------------------------------------------------------- loading
def test_load_from_xml_and_dict(tmp_path):
    tex = np.linspace(0.1, 0.4, 4 * 4 * 3, dtype=np.float32).reshape(4, 4, 3)
    mi.Bitmap(tex).write(str(tmp_path / "kd.exr"))
    xmls = [
        '<rgb name="diffuse_reflectance" value="0.4, 0.3, 0.2"/>'
        '<float name="specular_reflectance" value="0.3"/><float name="exponent" value="50"/>',
        '<float name="diffuse_reflectance" value="0.6"/><integer name="exponent" value="8"/>',
        f'<texture type="bitmap" name="diffuse_reflectance">'
        f'<string name="filename" value="{tmp_path / "kd.exr"}"/></texture>'
        '<rgb name="specular_reflectance" value="0.5, 0.5, 0.5"/>',
        "",
    ]
    for body in xmls:
        b = mi.load_string(f'<bsdf version="3.0.0" type="phong">{body}</bsdf>')
        assert "PhongBSDF" in str(b) and b.class_name() == "PhongBSDF"
        keys = set(mi.traverse(b).keys())
        assert "exponent" in keys
        assert any(k.startswith("diffuse_reflectance.") for k in keys)
        assert any(k.startswith("specular_reflectance.") for k in keys)
        assert b.flags() == int(mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.GlossyReflection
                                | mi.BSDFFlags.FrontSide)
        assert b.component_count() == 2

    b = load(diffuse_reflectance={"type": "rgb", "value": [0.4, 0.3, 0.2]},
             specular_reflectance=0.25, exponent=12)
    assert b.exponent == 12.0
    si = make_si(dir_theta(0.3))
    np.testing.assert_allclose(np_color(b.eval_diffuse_reflectance(si)), [[0.4, 0.3, 0.2]],
                               rtol=1e-6)
    params = mi.traverse(b)
    assert params["exponent"][0] == 12.0
    np.testing.assert_allclose(np.array(params["diffuse_reflectance.value"]).ravel(),
                               [0.4, 0.3, 0.2], rtol=1e-6)
    params["exponent"] = 40.0
    params.update()
    assert b.exponent == 40.0

    d = load()  # defaults: kd 0.5, ks 0.2, n 30
    assert d.exponent == 30.0
    wi, wo = dir_theta(0.2), dir_theta(-0.2)  # mirror direction
    np.testing.assert_allclose(bsdf_eval(d, wi, wo), reference(wi, wo, [0.5] * 3, [0.2] * 3, 30),
                               rtol=1e-4)

    # a textured reflectance is evaluated at si.uv (the energy check is skipped for it)
    tb = load(diffuse_reflectance={"type": "bitmap", "bitmap": mi.Bitmap(tex),
                                   "filter_type": "nearest"}, specular_reflectance=0.9)
    si.uv = mi.Point2f(0.1, 0.1)
    np.testing.assert_allclose(np_color(tb.eval_diffuse_reflectance(si))[0], tex[0, 0],
                               rtol=1e-5)

    # Mitsuba's twosided adapter makes it two-sided
    two = mi.load_dict({"type": "twosided", "bsdf": {"type": "phong"}})
    below = -dir_theta(0.2)
    assert np.all(bsdf_eval(two, below, -dir_theta(-0.2)) > 0)
    assert np.all(bsdf_eval(d, below, -dir_theta(-0.2)) == 0)


def test_attributes_through_a_bsdf_pointer():
    """What an integrator sees: ``si.bsdf().eval_attribute*`` dispatches to the plugin."""
    s = mi.load_dict({
        "type": "scene",
        "a": {"type": "rectangle", "bsdf": {
            "type": "phong", "diffuse_reflectance": {"type": "rgb", "value": [0.4, 0.3, 0.2]},
            "specular_reflectance": 0.1, "exponent": 7}},
        "b": {"type": "rectangle", "to_world": T().translate([5, 0, 0]),
              "bsdf": {"type": "diffuse"}}})
    ray = mi.Ray3f(mi.Point3f([0, 5], [0, 0], [1, 1]), mi.Vector3f(0, 0, -1))
    si = s.ray_intersect(ray)
    bp, m = si.bsdf(), si.is_valid()
    assert np.array(bp.has_attribute("exponent", m)).tolist() == [True, False]
    np.testing.assert_allclose(np.array(bp.eval_attribute_1("exponent", si, m)), [7, 0])
    np.testing.assert_allclose(np_color(bp.eval_attribute("diffuse_reflectance", si, m))[0],
                               [0.4, 0.3, 0.2], rtol=1e-6)
    np.testing.assert_allclose(np_color(bp.eval_attribute_3("specular_reflectance", si, m))[0],
                               [0.1] * 3, rtol=1e-6)
    np.testing.assert_allclose(np_color(bp.eval_diffuse_reflectance(si, m))[0],
                               [0.4, 0.3, 0.2], rtol=1e-6)


# ---------------------------------------------------------------- the formula
@pytest.mark.parametrize("kd,ks,n", [
    ([0.5, 0.3, 0.1], [0.2, 0.4, 0.6], 30.0), ([0.0] * 3, [1.0] * 3, 1.0),
    ([0.7] * 3, [0.3] * 3, 100.0), ([0.2] * 3, [0.1] * 3, 0.5)])
def test_eval_matches_numpy(kd, ks, n):
    rng = np.random.default_rng(RNG_SEED)
    b = load(diffuse_reflectance={"type": "rgb", "value": kd},
             specular_reflectance={"type": "rgb", "value": ks}, exponent=n)
    N = 20000
    wi, wo = random_dirs(rng, N), random_dirs(rng, N)
    # half of the pairs near the mirror direction, where the lobe is large
    near = wi[: N // 2] * np.array([-1, -1, 1], np.float32) + 0.1 * random_dirs(rng, N // 2)
    wo[: N // 2] = near / np.linalg.norm(near, axis=1, keepdims=True)
    got, want = bsdf_eval(b, wi, wo), reference(wi, wo, kd, ks, n)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6 * want.max())
    assert np.all(got[(wi[:, 2] <= 0) | (wo[:, 2] <= 0)] == 0)  # one-sided
    # eval_pdf agrees with eval and pdf
    si = make_si(wi)
    v, p = b.eval_pdf(mi.BSDFContext(), si, mi.Vector3f(wo.T))
    np.testing.assert_allclose(np_color(v), got, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.array(p), bsdf_pdf(b, wi, wo), rtol=1e-6, atol=1e-12)


def test_reciprocity():
    rng = np.random.default_rng(RNG_SEED + 1)
    b = load(diffuse_reflectance={"type": "rgb", "value": [0.3, 0.2, 0.1]},
             specular_reflectance=0.6, exponent=20)
    wi, wo = random_dirs(rng, 20000, upper=True), random_dirs(rng, 20000, upper=True)
    f_io = bsdf_eval(b, wi, wo) / wo[:, 2:3]
    f_oi = bsdf_eval(b, wo, wi) / wi[:, 2:3]
    np.testing.assert_allclose(f_io, f_oi, rtol=1e-4, atol=1e-7)


# ---------------------------------------------------------------- energy
def albedo(b, theta, grid):
    d, dw = grid
    return bsdf_eval(b, dir_theta(theta, len(d)), d).sum(0) * dw


@pytest.mark.parametrize("n", [1.0, 30.0, 300.0])
def test_albedo_is_bounded_and_tight_near_normal_incidence(n):
    # sharp lobes need finer cosθ steps
    grid = hemisphere_grid(600, 1200) if n < 100 else hemisphere_grid(4000, 600)
    kd, ks = 0.45, 0.55
    b = load(diffuse_reflectance=kd, specular_reflectance=ks, exponent=n)
    glossy = load(diffuse_reflectance=0.0, specular_reflectance=1.0, exponent=n)
    for deg in (0, 5, 10, 30, 60, 80, 89):
        th = math.radians(deg)
        a = albedo(b, th, grid)
        assert np.all(a <= kd + ks + 2e-3), (deg, a)
        if deg <= 10:
            # Without clipping by the horizon the glossy albedo is exactly cos θi:
            # ∫ (n+2)/2π cos^n α cos θo dω = cos θr (n+2)/2π · 2π/(n+2).
            if n >= 30:
                np.testing.assert_allclose(albedo(glossy, th, grid), math.cos(th), rtol=3e-3)
            np.testing.assert_allclose(a, kd + ks, rtol=0.02 if n >= 30 else 0.2)
    if n >= 30:
        np.testing.assert_allclose(albedo(b, 0.0, grid), kd + ks, rtol=3e-3)


# ---------------------------------------------------------------- sampling
def sample(b, wi, rng):
    N = len(wi)
    s1 = mi.Float(rng.random(N, dtype=np.float32))
    s2 = mi.Point2f(rng.random((2, N), dtype=np.float32))
    bs, w = b.sample(mi.BSDFContext(), make_si(wi), s1, s2)
    return (np.array(bs.wo, dtype=np.float64).T, np.array(bs.pdf, dtype=np.float64),
            np_color(w), np.array(bs.sampled_component))


@pytest.mark.parametrize("deg", [0.0, 35.0, 75.0])
def test_sample_weight_is_eval_over_pdf(deg):
    rng = np.random.default_rng(RNG_SEED + 2)
    b = load(diffuse_reflectance={"type": "rgb", "value": [0.5, 0.3, 0.2]},
             specular_reflectance=0.4, exponent=25)
    N = 50000
    wi = dir_theta(math.radians(deg), N)
    wo, pdf, w, comp = sample(b, wi, rng)
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(pdf))
    ok = pdf > 0
    assert ok.mean() > 0.9
    assert np.all(w[~ok] == 0)
    np.testing.assert_allclose(np.linalg.norm(wo[ok], axis=1), 1.0, atol=1e-5)
    assert np.all(wo[ok, 2] > 0)
    wo32 = wo[ok].astype(np.float32)
    f, p = bsdf_eval(b, wi[ok], wo32), bsdf_pdf(b, wi[ok], wo32)
    np.testing.assert_allclose(pdf[ok], p, rtol=1e-4)
    np.testing.assert_allclose(w[ok], f / p[:, None], rtol=1e-4)
    # lobe choice follows the mean albedos: P(glossy) = 0.4 / (0.4 + mean(kd)) = 0.6
    np.testing.assert_allclose((comp == 1).mean(), 0.4 / (0.4 + 1 / 3), atol=0.01)
    # only one lobe enabled through the context
    ctx = mi.BSDFContext()
    ctx.component = 1
    bs, _ = b.sample(ctx, make_si(wi[:1000]), mi.Float(rng.random(1000, dtype=np.float32)),
                     mi.Point2f(rng.random((2, 1000), dtype=np.float32)))
    assert np.all(np.array(bs.sampled_component) == 1)


@pytest.mark.parametrize("deg,n", [(0.0, 30.0), (30.0, 30.0), (45.0, 5.0), (80.0, 30.0)])
def test_pdf_integrates_to_the_sampling_success_rate(deg, n):
    rng = np.random.default_rng(RNG_SEED + 3)
    b = load(diffuse_reflectance=0.3, specular_reflectance=0.5, exponent=n)
    N = 1 << 20
    wo = random_dirs(rng, N, upper=True)  # uniform on the hemisphere, density 1/2π
    wi = dir_theta(math.radians(deg), N)
    integral = bsdf_pdf(b, wi, wo).mean() * 2 * np.pi
    _, pdf, _, _ = sample(b, wi[: 1 << 18], rng)
    success = (pdf > 0).mean()  # glossy samples below the horizon are lost
    if deg <= 30:
        np.testing.assert_allclose(integral, 1.0, rtol=0.02)
        assert success > 0.99
    assert integral <= 1.02
    np.testing.assert_allclose(integral, success, rtol=0.02)


@pytest.mark.parametrize("deg,n", [(20.0, 30.0), (60.0, 8.0)])
def test_sampled_directions_follow_the_pdf(deg, n):
    """Chi-square-lite: histogram of samples over (cosθ, φ) bins vs. the pdf integrated per bin."""
    rng = np.random.default_rng(RNG_SEED + 4)
    b = load(diffuse_reflectance=0.4, specular_reflectance=0.4, exponent=n)
    N = 1 << 20
    wi = dir_theta(math.radians(deg), N)
    wo, pdf, _, _ = sample(b, wi, rng)
    wo = wo[pdf > 0]
    n_mu, n_phi, sub = 12, 24, 12
    mu_bin = np.minimum((wo[:, 2] * n_mu).astype(int), n_mu - 1)
    phi = np.mod(np.arctan2(wo[:, 1], wo[:, 0]), 2 * np.pi)
    phi_bin = np.minimum((phi / (2 * np.pi) * n_phi).astype(int), n_phi - 1)
    observed = np.bincount(mu_bin * n_phi + phi_bin, minlength=n_mu * n_phi).astype(float)
    d, dw = hemisphere_grid(n_mu * sub, n_phi * sub)  # nodes in bin-major order below
    p = bsdf_pdf(b, dir_theta(math.radians(deg), len(d)), d).reshape(n_mu, sub, n_phi, sub)
    # hemisphere_grid is (mu, phi)-major: index = i_mu * (n_phi*sub) + i_phi
    expected = p.sum(axis=(1, 3)).ravel() * dw * N
    mask = expected > 20
    assert mask.sum() > 40
    chi2 = np.sum((observed[mask] - expected[mask]) ** 2 / expected[mask])
    dof = mask.sum() - 1
    assert chi2 < dof + 6 * math.sqrt(2 * dof), (chi2, dof)
    # nothing lands where the pdf is (almost) zero
    assert observed[expected < 1e-3].sum() <= 5


# ---------------------------------------------------------------- rendering
def phong_scene(integrator, light, spp=64):
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at(origin=[0, 1.2, 2.0], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": 16, "height": 16,
                            "rfilter": {"type": "box"}}},
        "plane": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2.0),
                  "bsdf": {"type": "phong",
                           "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]},
                           "specular_reflectance": 0.4, "exponent": 20}},
        "light": light,
    }


POINT = {"type": "point", "position": [0.0, 1.0, -0.6],
         "intensity": {"type": "rgb", "value": [3.0, 3.0, 3.0]}}
AREA = {"type": "rectangle", "to_world": T().translate([0, 1.0, -0.6]).rotate([1, 0, 0], 90)
        .scale(0.3), "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8.0] * 3}}}


@pytest.mark.parametrize("light", [POINT, AREA], ids=["point", "area"])
def test_mitsuba_path_matches_direct(light):
    img = {}
    for name, integ in (("path", {"type": "path", "max_depth": 4}),
                        ("direct", {"type": "direct"})):
        s = mi.load_dict(phong_scene(integ, light))
        img[name] = np.array(mi.render(s, spp=64, seed=1), dtype=np.float64)
    for name, v in img.items():
        assert_nontrivial(v, name, min_lit=v[..., 0].size // 4)
    rel = abs(img["path"].mean() - img["direct"].mean()) / img["direct"].mean()
    assert rel < 0.02, rel
    # the glossy highlight is there: the brightest pixel is far above the median
    lum = img["direct"].mean(axis=2)
    assert lum.max() > 3 * np.median(lum)


def test_bsdf_sampling_alone_matches_emitter_sampling_alone():
    """``direct`` with only BSDF samples (our sample()) vs only emitter samples (our eval())."""
    mean = {}
    for name, integ in (("bsdf", {"type": "direct", "emitter_samples": 0, "bsdf_samples": 1}),
                        ("emitter", {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0})):
        img = np.array(mi.render(mi.load_dict(phong_scene(integ, AREA)), spp=4096, seed=3))
        assert_nontrivial(img, f"{name} samples alone", min_lit=img[..., 0].size // 4)
        mean[name] = img.mean()
    # measured: std of this difference 0.3-0.5 % over seeds, no bias within 0.1 %
    assert abs(mean["bsdf"] / mean["emitter"] - 1) < 0.03, mean


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize("params,name", [
    ({"exponent": -1.0}, "exponent"), ({"exponent": 0.0}, "exponent"),
    ({"exponent": float("nan")}, "exponent"), ({"exponent": 2e5}, "exponent"),
    ({"exponent": "shiny"}, "exponent"),
    ({"diffuse_reflectance": 0.8, "specular_reflectance": 0.3}, "diffuse_reflectance"),
    ({"diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.9, 0.2]}}, "specular_reflectance"),
    ({"exponant": 10.0}, "exponant"),
])
def test_bad_parameters_name_the_parameter(params, name):
    with pytest.raises(RuntimeError, match=name):
        load(**params)


def test_bad_parameters_through_xml():
    for body, name in (('<float name="exponent" value="-1"/>', "exponent"),
                       ('<integer name="exponent" value="0"/>', "exponent"),
                       ('<rgb name="diffuse_reflectance" value="0.9, 0.1, 0.1"/>'
                        '<float name="specular_reflectance" value="0.2"/>',
                        "specular_reflectance")):
        with pytest.raises(RuntimeError, match=name):
            mi.load_string(f'<bsdf version="3.0.0" type="phong">{body}</bsdf>')


def test_bad_update_is_refused_and_rolled_back():
    b = load(exponent=10)
    params = mi.traverse(b)
    params["exponent"] = -3.0
    with pytest.raises(ValueError, match="exponent"):
        params.update()
    assert b.exponent == 10.0 and params["exponent"][0] == 10.0

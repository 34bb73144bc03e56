"""Stochastic lightcuts (issue 12): unbiased for the light set (its mean over seeds is
``linear``'s image), less noisy than uniform light sampling at equal shadow rays, never more
than ``cut_size`` rays a sample, and any BSDF.

Statistics: render ``linear`` and ``stochastic_lightcuts`` with the same render seed, so both
see the same camera rays and the per-pixel difference is the light sampling's error alone.
Over n seeds, a block of pixels' mean difference is compared with its standard error, pooled
from the per-pixel sample variances (pixels are independent: ~16·(n−1) degrees of freedom, so
the normal quantile applies). Every block must be within Z_BLOCK (Bonferroni: family-wise false
alarm 1e-3 over 16 blocks → 4.0σ each) and the whole image within Z_IMAGE = 4σ (6e-5). The
test's power is checked on the same data: a bias of 2% (5% for the noisier one-light-a-sample
and few-seed cases) must be rejected. Luminance is tested; the colour channels follow the same
code.
"""
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.integrators.base import ManyLightIntegrator
from lightcuts.lights.evaluate import sample_any
from lightcuts.cut import stochastic
from scenes import (area_rect, assert_nontrivial, bsdf_grid_scene, diffuse, directional_light,
                    envmap, objects_on_floor, perspective, point_light, register_user_bsdf, scene,
                    smooth_envmap, spot_light)

SCENES = pathlib.Path(__file__).parents[1] / "scenes"
LIGHTS = {"area_samples": 1024, "env_samples": 1024}
#: stochastic lightcuts over the same light set as linear (the environment map as directional
#: lights: its default samples the map itself, tests/test_environment.py)
SLC = {"type": "stochastic_lightcuts", **LIGHTS, "env_sampling": "light_set"}
Z_BLOCK = 4.0
Z_IMAGE = 4.0
BLOCK = 4  # pixels a side: 16 blocks of a 16² image
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])


def cornell(res=16, spp=4):
    return lightcuts.load_file(str(SCENES / "cornell_box.xml"), res=res, spp=spp)


def all_kinds(res=16, spp=4, bsdf=None):
    """Point, spot, directional, area and an environment map: four light trees."""
    return lightcuts.load_dict(scene(
        {"type": "linear"}, perspective(res, spp=spp), point=point_light(), spot=spot_light(),
        sun=directional_light(irradiance=(0.5, 0.45, 0.4)), lamp=area_rect(center=(-0.4, 1.2, 0.3)),
        sky=envmap(smooth_envmap(), 0.3), **objects_on_floor(bsdf)))


def luminance(img):
    return np.asarray(img)[..., :3] @ LUMINANCE


def paired_differences(s, integrator: dict, seeds=16, reference=None):
    """(estimate − linear) and linear, per seed and pixel (luminance)."""
    ref = lightcuts.load_dict(reference or {"type": "linear", **LIGHTS})
    est = lightcuts.load_dict(integrator)
    d, r = [], []
    for seed in range(seeds):
        r.append(luminance(lightcuts.render(s, integrator=ref, seed=seed)))
        d.append(luminance(lightcuts.render(s, integrator=est, seed=seed)) - r[-1])
    return np.array(d), np.array(r)


def z_scores(d, ref):
    """(per-block z, whole-image z) of the mean difference. The standard error has a floor of
    1e-6 of the reference: where the estimate is exact (a cut of single lights) only float
    rounding is left, whose sample variance is ~0."""
    n, h, w = d.shape
    mean, var = d.mean(0), d.var(0, ddof=1) / n
    floor = (1e-6 * ref.mean(0)) ** 2

    def blocks(a):
        return a.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK).sum((1, 3)).ravel()

    z_blocks = blocks(mean) / np.sqrt(blocks(var) + blocks(floor) + 1e-30)
    z_image = mean.sum() / np.sqrt(var.sum() + floor.sum() + 1e-30)
    return z_blocks, z_image


def assert_unbiased(d, ref, detectable=0.02):
    """Unbiased within the stated confidence, and a bias of ``detectable`` (relative) in the
    same data would have been rejected (the test's power)."""
    z_blocks, z_image = z_scores(d, ref)
    assert np.abs(z_blocks).max() < Z_BLOCK, z_blocks
    assert abs(z_image) < Z_IMAGE, z_image
    _, z_biased = z_scores(d + detectable * (ref + d), ref)
    assert abs(z_biased) > Z_IMAGE, z_biased


@pytest.mark.parametrize("cut_size", [1, 16])
def test_mean_equals_linear_on_the_cornell_box(cut_size):
    d, ref = paired_differences(cornell(), {**SLC,
                                            "cut_size": cut_size})
    assert_unbiased(d, ref)


@pytest.mark.parametrize("cut_size, detectable", [(2, 0.05), (8, 0.02), (64, 0.02)])
def test_mean_equals_linear_with_every_light_kind(cut_size, detectable):
    """cut_size 2 is below the number of trees (4): the one-node cut above them, one light a
    sample, whose noise only resolves a 5% bias at this sample count."""
    d, ref = paired_differences(all_kinds(), {**SLC,
                                              "cut_size": cut_size})
    assert_unbiased(d, ref, detectable)


def test_mean_equals_linear_for_vpls():
    """Indirect light as VPLs (with linear's clamping off: clamping is biased). The bounded
    attenuation 1/(1 + 20·d²) keeps the variance finite; under the physical 1/d² a VPL next
    to the receiver gives the estimate an unbounded variance (unbiased, but no z-test holds)."""
    vpls = {**LIGHTS, "vpls": 256, "indirect_only": True, "clamp": 0.0, "atten_c": 20.0}
    d, ref = paired_differences(cornell(), {"type": "stochastic_lightcuts", **vpls,
                                            "cut_size": 32},
                                reference={"type": "linear", **vpls})
    assert_unbiased(d, ref)


def test_variance_falls_as_one_over_spp():
    """Samples are independent (each draws its own random numbers from the render's
    sampler): 4× the spp gives a quarter of the variance (16 seeds × 256 pixels: the ratio's
    own spread is ~±10%)."""
    variance = {}
    for spp in (1, 4):
        d, _ = paired_differences(cornell(spp=spp), {**SLC,
                                                     "cut_size": 4})
        variance[spp] = d.var(0, ddof=1).sum()
    assert 3.0 < variance[1] / variance[4] < 5.3, variance


class UniformLights(ManyLightIntegrator):
    """The comparison of issue 12: ``rays`` lights per shading point drawn uniformly (with
    replacement) from the same light set, each weighted N / rays — the same shadow-ray budget
    as a cut of ``rays`` nodes."""

    PLUGIN = "uniform_lights"

    def parse(self, p):
        super().parse(p)
        self.rays = p.int("rays", 16, 1)

    def radiance(self, scene, sampler, ray, pixel):
        self._sampler = sampler
        return super().radiance(scene, sampler, ray, pixel)

    def shade(self, scene, si, bsdf, active, pixel):
        lights = self.light_set(scene)
        n, ctx = len(lights), mi.BSDFContext()

        def body(sampler, i, L, rays):
            m = active & (i < self.rays)
            index = mi.UInt32(dr.minimum(sampler.next_1d(m) * n, n - 1))
            s = sample_any(lights, index, si, m, self.atten)
            c = bsdf.eval(ctx, si, si.to_local(s.wo), m) * s.g * s.intensity * (n / self.rays)
            trace = m & dr.any(c > 0)
            L[trace & ~scene.ray_test(s.ray, trace)] = L + c
            rays[trace] = rays + 1
            return sampler, i + 1, L, rays

        w = dr.width(active)
        _, _, L, rays = dr.while_loop(
            (self._sampler, dr.zeros(mi.UInt32, w), dr.zeros(mi.Color3f, w), dr.zeros(mi.Float, w)),
            lambda sampler, i, L, rays: active & (i < self.rays), body)
        return L, [rays]


@pytest.fixture(scope="module")
def uniform_lights():
    mi.register_integrator("uniform_lights", lambda props: UniformLights(props))


@pytest.mark.parametrize("make, factor", [(cornell, 4.0), (all_kinds, 100.0)],
                         ids=["cornell", "all_kinds"])
def test_variance_below_uniform_light_sampling_at_equal_rays(make, factor, uniform_lights):
    """Both trace at most 8 shadow rays a sample; the per-pixel variance (summed over the
    image) must be lower by ``factor`` (measured: 11.7× on the Cornell box's one area light,
    2000× with every kind, where a uniform choice mostly lands on dim sky directions)."""
    s = make()
    d_slc, _ = paired_differences(s, {**SLC, "cut_size": 8},
                                  seeds=8)
    d_uni, ref = paired_differences(s, {"type": "uniform_lights", **LIGHTS, "rays": 8},
                                    seeds=8)
    ratio = d_uni.var(0, ddof=1).sum() / d_slc.var(0, ddof=1).sum()
    assert ratio > factor, ratio


def test_uniform_comparison_is_unbiased_too(uniform_lights):
    """The comparison estimator is a fair one: its mean is linear's as well."""
    d, ref = paired_differences(cornell(), {"type": "uniform_lights", **LIGHTS, "rays": 8})
    assert_unbiased(d, ref, detectable=0.05)


def test_shadow_rays_never_exceed_the_cut_size():
    """No max_cut explosion in shadow: every sample traces at most cut_size rays, lit or
    occluded, and a lit Cornell-box pixel's cut is full (1024 lights, cut 12)."""
    s = cornell(res=32, spp=1)
    integ = lightcuts.load_dict({**SLC, "cut_size": 12,
                                 "stats": True})
    img = np.array(lightcuts.render(s, integrator=integ))
    cut, rays = img[..., 3], img[..., 4]
    assert rays.max() <= 12 and cut.max() == 12
    assert integ.stats["max_cut_size"] == 12
    hit = cut > 0
    assert np.median(cut[hit]) == 12 and (rays[hit] <= cut[hit]).all()


@pytest.mark.parametrize("bsdf", [{"type": "user_bsdf"}, {"type": "hair"},
                                  {"type": "blendbsdf", "weight": 0.5, "a": diffuse(),
                                   "b": {"type": "user_bsdf"}}],
                         ids=["user", "hair", "blend_with_user"])
def test_any_bsdf_renders_unbiased(bsdf):
    """BSDFs without a material bound (lightcuts refuses them, tests/test_lightcuts.py) get
    the geometric importance: finite, and still linear's mean."""
    register_user_bsdf()
    d, ref = paired_differences(all_kinds(bsdf=bsdf), {**SLC,
                                                        "cut_size": 16}, seeds=8)
    assert np.isfinite(d).all() and ref.max() > 0
    assert_unbiased(d, ref, detectable=0.05)


@pytest.mark.parametrize("params, match", [
    ({"cut_size": 0}, r"'cut_size' = 0 is invalid; allowed: \[1, 1024\]"),
    ({"cut_size": 1025}, r"'cut_size' = 1025 is invalid; allowed: \[1, 1024\]"),
    ({"cut_size": "many"}, r"'cut_size' = 'many' is invalid; allowed: an integer"),
    ({"clamp": 0.01}, r"'clamp' = 0.01 is invalid; allowed: 0 \(VPL clamping is biased"),
    ({"env_sampling": "both"}, r"'env_sampling' = 'both' is invalid; allowed: emitter \| light_set"),
    ({"env_rays": 0}, r"'env_rays' = 0 is invalid; allowed: \[1, 64\]"),
])
def test_bad_parameters_are_refused(params, match):
    with pytest.raises(ValueError, match=match):
        lightcuts.load_dict({"type": "stochastic_lightcuts", **params})


def test_every_bsdf_mitsuba_ships_renders_unbiased(monkeypatch):
    """One sphere per BSDF Mitsuba ships (tests/scenes.py; lightcuts refuses hair,
    principledthin, pplastic and null, which get the geometric importance here) under area,
    sphere, point and environment lights: finite, and linear's mean per 4 × 4 block (36
    blocks at 4σ; 16 seeds, since a highlight's pixel can dominate a block's variance and
    leave it few degrees of freedom: with 8 seeds a t-tail reached 4.3σ, measured max 2.5σ
    with 16). Its ~15 s CPU are those 32 renders' fixed cost (~0.45 s each, the kernels traced
    through every BSDF; a 4× smaller light set saves ~14%), so only fewer seeds would cut it."""
    monkeypatch.chdir(SCENES.parent)
    s = lightcuts.load_dict(bsdf_grid_scene(res=24, spp=2))
    d, ref = paired_differences(s, {**SLC, "cut_size": 16},
                                seeds=16)
    assert np.isfinite(d).all()
    assert_unbiased(d, ref, detectable=0.05)


def test_two_way_choice_probabilities_follow_the_formula():
    """The descent's two-option probabilities (lightcuts.tree.descent, every level of a
    descent) against (1 − FLOOR)·w/Σw + FLOOR·share in float64: equal, zero and infinite
    weights, ratios down to 1e-60, weights near the float32 maximum (whose float32 sum
    overflows); they sum to 1 and leave a positive weight at least FLOOR/2."""
    from lightcuts.cut.stochastic import FLOOR
    from lightcuts.tree.descent import choice_probabilities

    big, inf = 3.0e38, np.inf
    wa = np.array([1.0, 0.0, 0.0, 2.0, big, big, inf, inf, 1.0, 1e-30, 5.0, 2e-38, 0.0, 0.3])
    wb = np.array([1.0, 0.0, 3.0, 0.0, big, 1.0, inf, 7.0, 1e30, 1e30, 5.0, 6e-38, inf, 0.7])
    pa, pb = (np.array(p, np.float64)
              for p in choice_probabilities([mi.Float(wa), mi.Float(wb)], FLOOR))
    n_pos = (wa > 0) + 0.0 + (wb > 0)
    share = np.where(n_pos > 0, (wa > 0) / np.maximum(n_pos, 1), 0.5)
    n_inf = np.isinf(wa) + 0.0 + np.isinf(wb)
    with np.errstate(invalid="ignore"):
        prop = np.where(n_inf > 0, np.isinf(wa) / np.maximum(n_inf, 1),
                        np.where(wa + wb > 0, wa / (wa + wb), share))
    want = (1 - FLOOR) * prop + FLOOR * share
    assert np.unique(want).size > 5  # the cases differ
    np.testing.assert_allclose(pa, want, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(pa + pb, 1.0, rtol=1e-6)
    least = FLOOR / 2 * (1 - 1e-6)  # in float32
    assert (pa[wa > 0] >= least).all() and (pb[wb > 0] >= least).all()
    assert (pa[wa == 0] == 0).sum() == 2 and (pb[wb == 0] == 0).sum() == 1  # no light there


def test_one_orientation_gives_the_same_image_to_the_bit(monkeypatch):
    """Where every cone of the forest is one direction (the Cornell box's one area light), the
    importance takes it as a constant (lightcuts.cut.stochastic.shared_orientation): the same
    bound, so the same image, bit for bit, as with each node's cone read from its record; a
    scene whose lights face different ways (area and spot) keeps the records' cones."""
    s = cornell(res=16, spp=4)
    fast = lightcuts.load_dict({**SLC, "cut_size": 8})
    img = np.asarray(lightcuts.render(s, integrator=fast, seed=3))
    assert fast.table.orientation is not None
    monkeypatch.setattr(stochastic, "shared_orientation", lambda forest: None)
    slow = lightcuts.load_dict({**SLC, "cut_size": 8})
    ref = assert_nontrivial(np.asarray(lightcuts.render(s, integrator=slow, seed=3)))
    assert slow.table.orientation is None
    assert np.array_equal(img, ref)
    monkeypatch.undo()
    mixed = lightcuts.load_dict(SLC)
    lightcuts.render(all_kinds(res=4, spp=1), integrator=mixed)
    assert mixed.table.orientation is None

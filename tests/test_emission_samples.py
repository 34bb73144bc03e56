"""Emission samples (``emission_spp``, lightcuts/integrators/base.py): the emission the camera sees
directly, estimated from its own cheap camera rays, the shading samples leaving it out.

Statistics: ``emission_spp`` = 16 and 0 rendered with the same render seed see the same
shading samples (bit for bit), so their per-pixel difference is the two emission estimates'
difference alone, whose expectation is 0 when the emission samples are unbiased. Over n seeds a
block's mean difference is compared with its standard error, pooled from the per-pixel sample
variances (pixels are independent: 16·(n − 1) degrees of freedom, so the normal quantile
applies), Bonferroni-corrected over the blocks for a family-wise false alarm of FAMILY_ALPHA.
Blocks without variance (all background, all lamp) must agree to float rounding. The test's
power is checked on the same data: a 5% bias of the emission must be rejected.
"""
import statistics

import numpy as np
import pytest

import lightcuts
from scenes import area_rect, assert_nontrivial, diffuse, floor, perspective, scene

FAMILY_ALPHA = 1e-3
BLOCK = 4  # pixels a side: 16 blocks of a 16² image
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])
#: the light set is small, the batches tiny: several shading batches a frame
BASE = {"area_samples": 64, "env_samples": 64, "batch_size": 256}


def lamps(res=16, spp=4, rfilter="box", pixel_format="rgb", sky=True):
    """A floor and a ball under a sphere lamp and a panel, both in view (interiors and
    edges), in front of a dim constant sky (without it, only the pixels near the lamps trace
    emission samples: lightcuts/integrators/emitter_coverage.py)."""
    sensor = perspective(res, origin=(0, 1.0, 4.0), target=(0, 0.5, 0), spp=spp)
    sensor["film"].update(rfilter={"type": rfilter}, pixel_format=pixel_format)
    bulb = {"type": "sphere", "center": [-0.45, 0.75, 0], "radius": 0.3,
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8, 6, 4]}}}
    content = dict(floor=floor(), bulb=bulb, panel=area_rect((0.55, 0.9, -0.5), 0.35, (3, 4, 5)),
                   ball={"type": "sphere", "center": [0.1, 0.25, 0.3], "radius": 0.25,
                         "bsdf": diffuse()})
    if sky:
        content["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.15, 0.2]}}
    return lightcuts.load_dict(scene({"type": "linear"}, sensor, **content))


def render(s, seed=0, **params):
    integrator = lightcuts.load_dict({"type": "linear", **BASE, **params})
    img = np.array(lightcuts.render(s, integrator=integrator, seed=seed), np.float64)
    return img, integrator.stats


def luminance(img):
    return img[..., :3] @ LUMINANCE


def blocks(x):
    """(n, H, W) → (n, blocks, pixels of a block)."""
    n, h, w = x.shape
    return x.reshape(n, h // BLOCK, BLOCK, w // BLOCK, BLOCK).swapaxes(2, 3) \
        .reshape(n, (h // BLOCK) * (w // BLOCK), BLOCK * BLOCK)


def block_z(diff, scale):
    """|z| of every block's mean difference (pooled per-pixel variances) and the blocks
    without variance; ``scale`` is each block's mean level, for the rounding tolerance."""
    b = blocks(diff)
    n, pixels = b.shape[0], b.shape[2]
    se = np.sqrt(b.var(0, ddof=1).sum(-1) / (n * pixels ** 2))
    mean = b.mean((0, 2))
    live = se > 1e-6 * scale
    return np.abs(mean[live]) / se[live], mean[~live], scale[~live]


@pytest.mark.parametrize("sky, rfilter", [(True, "box"), (False, "gaussian")])
def test_expectation_unchanged_and_a_5_percent_bias_is_caught(sky, rfilter):
    """Without the sky the emission samples visit only the positions near the lamps, grown by
    twice the Gaussian's radius: a pixel one reaches has its whole footprint sampled. Fewer
    blocks see emission there; 40 seeds keep the power (24 gave z = 3.98 for the 5% bias
    against a critical 4.00)."""
    s, seeds = lamps(sky=sky, rfilter=rfilter), 24 if sky else 40
    with_e, without, emission = [], [], []
    for seed in range(seeds):
        a, _ = render(s, seed, emission_spp=16)
        b, _ = render(s, seed)
        hidden, _ = render(s, seed, emission_spp=16, hide_emitters=True)
        with_e.append(luminance(a))
        without.append(luminance(b))
        emission.append(luminance(a - hidden))  # the emission samples' estimate alone
    with_e, without, emission = map(np.array, (with_e, without, emission))
    scale = blocks(without).mean((0, 2))
    assert (blocks(emission).mean((0, 2)) > 0.2 * scale).sum() >= 5  # emission matters
    z, exact, exact_scale = block_z(with_e - without, scale)
    assert len(z) >= 8  # most blocks hold lamp edges or shading noise
    crit = statistics.NormalDist().inv_cdf(1 - FAMILY_ALPHA / (2 * (len(z) + len(exact))))
    assert z.max() < crit, (z.max(), crit)
    np.testing.assert_array_less(np.abs(exact), 1e-5 * exact_scale + 1e-7)
    # Power: the emission 5% too bright is rejected in the noisy blocks alone.
    z_biased, _, _ = block_z(with_e + 0.05 * emission - without, scale)
    assert z_biased.max() > crit, (z_biased.max(), crit)


def test_emitter_pixels_error_falls_and_shading_cost_is_unchanged():
    """On the pixels that see an emitter, 64 emission samples cut the squared error of the
    4-spp images against a reference (64 spp, 1,024 emission samples) by more than 4×.
    Measured: 0.115× (0.116× against a 256-spp reference, which cost 4× as much; the
    reference's noise is < 1% of the errors compared)."""
    s = lamps()
    params = {"type": "lightcuts", **BASE}
    ref = lightcuts.load_dict({**params, "emission_spp": 1024})
    reference = np.array(lightcuts.render(s, integrator=ref, spp=64, seed=99), np.float64)
    assert_nontrivial(reference, min_lit=reference[..., 0].size)
    hidden = np.array(lightcuts.render(s, integrator=lightcuts.load_dict(
        {**params, "hide_emitters": True}), spp=64, seed=99), np.float64)
    # Pixels with some emission seen directly, the lamps' edges among them.
    lit = luminance(reference - hidden) > 1e-3
    assert lit.sum() >= 20
    errors, rays = {}, {}
    for e_spp in (0, 64):
        sq, rays[e_spp] = [], []
        for seed in range(4):
            integ = lightcuts.load_dict({**params, "emission_spp": e_spp, "stats": True})
            img = np.array(lightcuts.render(s, integrator=integ, seed=seed), np.float64)
            sq.append(((img[..., :3] - reference[..., :3]) ** 2)[lit].mean())
            rays[e_spp].append(integ.stats["shadow_rays"])
            assert integ.stats["emission_rays"] == 16 * 16 * e_spp
        errors[e_spp] = np.mean(sq)
    assert errors[64] < 0.25 * errors[0], errors
    assert rays[64] == rays[0]  # the same shading samples, the same cuts


@pytest.mark.parametrize("params", [{"hide_emitters": True},
                                    {"indirect_only": True, "vpls": 64}])
def test_hidden_emitters_and_indirect_only_trace_no_emission(params):
    s = lamps()
    a, stats = render(s, 3, emission_spp=16, **params)
    b, _ = render(s, 3, **params)
    assert stats["emission_rays"] == 0
    assert_nontrivial(b, "the image without emission samples")
    np.testing.assert_array_equal(a, b)
    shown, _ = render(s, 3, emission_spp=16)
    assert luminance(shown).max() > 2 * luminance(a).max()  # the lamps are in view


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
@pytest.mark.parametrize("e_spp", [7, 2])
def test_any_filter_normalises_each_part_by_its_own_weights(rfilter, e_spp):
    """A constant sky seen everywhere is the sky's radiance in every pixel, exactly, whatever
    the filter: a Gaussian's emission weights differ from the shading samples' per pixel.
    The pixel's emission samples are spread over its 4 shading lanes (render.first_hits):
    7 gives lanes of 2, 2, 2 and 1, 2 leaves two lanes without any."""
    sensor = perspective(8, spp=4)
    sensor["film"].update(rfilter={"type": rfilter}, pixel_format="rgba")
    sky = [0.25, 0.5, 1.0]
    s = lightcuts.load_dict(scene({"type": "linear"}, sensor, sky={
        "type": "constant", "radiance": {"type": "rgb", "value": sky}}))
    img, _ = render(s, emission_spp=e_spp, stats=True)
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(sky, (8, 8, 3)), rtol=1e-5)
    np.testing.assert_array_equal(img[..., 3], 1.0)  # alpha: the shading samples'


def test_alpha_and_stats_channels_come_from_the_shading_samples():
    s = lamps(rfilter="gaussian", pixel_format="rgba")
    a, _ = render(s, 5, emission_spp=16, stats=True)
    b, _ = render(s, 5, stats=True)
    assert a.shape == b.shape == (16, 16, 5)  # RGB, alpha, shadow_rays
    # A Gaussian film's float atomics differ by ~1e-7 relative from run to run.
    np.testing.assert_allclose(a[..., 3:], b[..., 3:], rtol=1e-6)
    assert not np.array_equal(a[..., :3], b[..., :3])


@pytest.mark.parametrize("plugin", ["linear", "ward", "lightcuts", "stochastic_lightcuts"])
@pytest.mark.parametrize("value", [-1, 2.5, "many", True, 1 << 17])
def test_bad_values_name_the_parameter(plugin, value):
    with pytest.raises(ValueError, match="'emission_spp'"):
        lightcuts.load_dict({"type": plugin, "emission_spp": value})

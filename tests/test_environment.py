"""Stochastic lightcuts with the environment sampled by Mitsuba (lightcuts/lights/environment.py):
unbiased for the scene — its mean is Mitsuba's own direct light — with no discretisation floor,
where the environment as ``env_samples`` directional lights is unbiased only for that light set.

Statistics: both integrators render n seeds; a 4 × 4 block's mean difference is compared with
its standard error from the per-pixel sample variances of both (independent renders), at 4σ
(Bonferroni over 16 blocks: family-wise false alarm ~1e-3). Mitsuba's ``path`` at
``max_depth`` 2 is direct light only, as the light-set integrators without VPLs.
"""
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from scenes import (LUMINANCE, assert_nontrivial, diffuse, envmap, objects_on_floor, perspective,
                    point_light, scene, smooth_envmap)

BLOCK = 4
Z = 4.0


def sun_sky(h=32, w=64, sun=(10, 20)):
    """The smooth sky with a 2 × 2-texel sun 2,000× brighter: most of the light comes from
    0.2% of the sphere, which 64 directional lights resolve badly and Mitsuba's warp well."""
    sky = smooth_envmap(h, w)
    sky[sun[0]:sun[0] + 2, sun[1]:sun[1] + 2] = 2000.0
    return sky


def rotated(emitter, angle=37.0, offset=(0.4, -0.2, 0.3)):
    """The emitter turned about a tilted axis and moved (a translation must not matter)."""
    emitter["to_world"] = mi.ScalarTransform4f().translate(offset) @ \
        mi.ScalarTransform4f().rotate([0.3, 1.0, 0.2], angle)
    return emitter


def env_scene(res=16, spp=8, sky=None, extra=None):
    return lightcuts.load_dict(scene({"type": "path"}, perspective(res, spp=spp),
                                     sky=rotated(envmap(sky if sky is not None else sun_sky())),
                                     **(extra or {}), **objects_on_floor()))


def luminance(img):
    return np.asarray(img)[..., :3] @ LUMINANCE


def renders(s, integrator, seeds, offset=0):
    integ = lightcuts.load_dict(integrator)
    return np.array([luminance(lightcuts.render(s, integrator=integ, seed=offset + k))
                     for k in range(seeds)])


def block_z(a, b):
    """Per-block z of mean(a) − mean(b) (arrays seeds × h × w, independent)."""
    n, h, w = a.shape

    def blocks(x):
        return x.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK).sum((1, 3)).ravel()

    diff = blocks(a.mean(0) - b.mean(0))
    var = blocks(a.var(0, ddof=1) / a.shape[0] + b.var(0, ddof=1) / b.shape[0])
    return diff / np.sqrt(var + 1e-30), blocks(b.mean(0))


PATH = {"type": "path", "max_depth": 2}
SLC = {"type": "stochastic_lightcuts", "cut_size": 8}


def test_environment_sampled_by_mitsuba_is_unbiased_for_the_scene():
    """A rotated and translated sky with a sun: stochastic lightcuts' mean equals path's per
    block; the light-set estimate over 64 directions does not (the check has power)."""
    s = env_scene()
    ref = renders(s, PATH, 12, offset=100)
    assert_nontrivial(ref.mean(0))
    est = renders(s, SLC, 12)
    z, level = block_z(est, ref)
    assert np.abs(z).max() < Z, z
    assert abs(est.mean() / ref.mean() - 1) < 0.02
    coarse = renders(s, {**SLC, "env_sampling": "light_set", "env_samples": 64}, 12)
    z_coarse, _ = block_z(coarse, ref)
    assert np.abs(z_coarse).max() > 2 * Z, z_coarse


def test_the_floor_of_the_light_set_is_gone():
    """The light-set estimate's error against the scene stops falling with samples (its
    expectation is the 1,024 directions' sum); sampling the map keeps falling."""
    ref = renders(env_scene(spp=1024), PATH, 1, offset=7)[0]
    assert_nontrivial(ref)

    def rel_mse(spp, **params):
        s = env_scene(spp=spp)
        img = renders(s, {**SLC, **params}, 1, offset=3)[0]
        return float(np.mean((img - ref) ** 2) / np.mean(ref ** 2))

    light_set = {"env_sampling": "light_set", "env_samples": 1024}
    assert rel_mse(256, **light_set) > 0.5 * rel_mse(16, **light_set)
    assert rel_mse(256) < 0.25 * rel_mse(16)


def test_environment_with_other_lights_and_rays():
    """Environment samples add to the cut's point lights (a point light too): the mean still
    equals path's with several environment rays per shading point."""
    s = env_scene(sky=smooth_envmap(), extra={"point": point_light()})
    ref = renders(s, PATH, 12, offset=200)
    assert_nontrivial(ref.mean(0))
    est = renders(s, {**SLC, "env_rays": 4}, 12)
    z, _ = block_z(est, ref)
    assert np.abs(z).max() < Z, z


def test_an_environment_only_scene_has_no_trees():
    """Lit by the sky alone, the light set is empty: no trees, no cut, still the image; each
    of ``env_rays`` samples traces its own shadow ray (where the BSDF sees the direction)."""
    s = env_scene(sky=smooth_envmap())
    rays = {}
    for k in (1, 4):
        integ = lightcuts.load_dict({**SLC, "env_rays": k, "stats": True})
        img = luminance(lightcuts.render(s, integrator=integ, seed=0))
        assert integ.forest is None
        assert_nontrivial(img)
        assert integ.stats["mean_cut_size"] == 0
        rays[k] = integ.stats["shadow_rays"]
    assert 3.5 < rays[4] / rays[1] < 4.5, rays


@pytest.mark.parametrize("params", [{"env_sampling": "light_set"}, {}])
def test_constant_background(params):
    """A ``constant`` emitter: both ways give path's mean (it is smooth, 4096 directions)."""
    s = lightcuts.load_dict(scene({"type": "path"}, perspective(16, spp=8),
                                  sky={"type": "constant", "radiance": {"type": "rgb",
                                                                        "value": 0.8}},
                                  **objects_on_floor(diffuse((0.5, 0.6, 0.7)))))
    ref = renders(s, PATH, 8, offset=300)
    assert_nontrivial(ref.mean(0))
    est = renders(s, {**SLC, "env_samples": 4096, **params}, 8)
    z, _ = block_z(est, ref)
    assert np.abs(z).max() < Z, z

"""The linear integrator: exact for the light set (issue: Foundation, "The linear integrator").

Independent answers: Mitsuba's ``direct`` integrator (single delta lights: both are exact and
sample the same pixel positions), a closed form (a diffuse plane under three delta lights), and
Mitsuba's path tracer at ``max_depth=2`` (area and environment lights, where the point-light set
is a discretisation that must converge).
"""
import math

import numpy as np
import pytest

import lightcuts
from scenes import (area_rect, assert_nontrivial, bitmap_texture, directional_light, envmap,
                    floor, objects_on_floor, ortho_down, perspective, point_light, rel_mse,
                    render, scene, smooth_envmap, spot_light)


@pytest.mark.parametrize("light", [point_light(), spot_light(), directional_light()],
                         ids=["point", "spot", "directional"])
def test_single_delta_light_matches_mitsuba_direct(light):
    d = scene({"type": "linear"}, perspective(48, spp=64), light=light, **objects_on_floor())
    ours, _ = render(d)
    d["integrator"] = {"type": "direct"}
    ref, _ = render(d)
    assert_nontrivial(ref, "Mitsuba's direct")
    lit = ref.mean(2) > 0.01 * ref.mean()
    assert lit.mean() > 0.1  # the comparison covers a good part of the image
    rel = np.abs(ours - ref).max(2)[lit] / ref.mean(2)[lit]
    assert rel.max() < 0.005
    assert np.isfinite(ours).all()


def test_three_delta_lights_match_closed_form():
    res, rho = 64, 0.6
    p, ip = np.array([0.3, 2.0, 0.2]), np.array([4.0, 3.0, 2.0])
    so, si_ = np.array([-0.2, 1.5, 0.1]), np.array([6.0, 6.0, 5.0])
    cutoff, beam = math.radians(35.0), math.radians(20.0)
    dd, e = np.array([0.3, -1.0, -0.4]), np.array([1.0, 0.9, 0.8])
    d = scene({"type": "linear"}, ortho_down(res, spp=256),
              floor=floor(2.0, {"type": "diffuse", "reflectance": {"type": "rgb", "value": [rho] * 3}}),
              p=point_light(p, ip), s=spot_light(so, (-0.2, 0.0, 0.1), si_, 35.0, 20.0),
              d=directional_light(dd, e))
    img, _ = render(d)

    c = (np.arange(res) + 0.5) / res * 2 - 1
    zz, xx = np.meshgrid(c, c, indexing="ij")
    x = np.stack([xx, np.zeros_like(xx), zz], -1)

    def point_term(pos, intensity, falloff=None):
        v = pos - x
        d2 = (v ** 2).sum(-1)
        cos = v[..., 1] / np.sqrt(d2)
        f = 1.0 if falloff is None else falloff(-v / np.sqrt(d2)[..., None])
        return intensity * (f * cos / d2)[..., None]

    def spot_falloff(w):
        angle = np.arccos(np.clip(-w[..., 1], -1, 1))  # spot axis is straight down
        return np.where(angle <= beam, 1.0, np.clip((cutoff - angle) / (cutoff - beam), 0, 1))

    wd = -dd / np.linalg.norm(dd)
    expected = rho / math.pi * (point_term(p, ip) + point_term(so, si_, spot_falloff)
                                + e * max(wd[1], 0.0))
    assert_nontrivial(expected, "the closed form", min_lit=res * res)
    rel = np.abs(img - expected).max(2) / expected.mean(2)
    # Pixel averages of a smooth field: exact at the centre up to the curvature within a pixel
    # (the spot's kinks at beam and cutoff make the largest, still small, deviations).
    assert np.percentile(rel, 99) < 0.005
    assert rel.max() < 0.02


def _smooth_scene(kind, integrator, spp):
    rng = np.random.default_rng(3)
    tex = np.kron(rng.uniform(0.5, 8.0, (4, 4, 3)), np.ones((4, 4, 1))).astype(np.float32)
    light = {"area": dict(light=area_rect((0.2, 1.6, 0.1), 0.4, (6, 5, 4))),
             "textured": dict(light=area_rect((0.2, 1.6, 0.1), 0.5, texture=bitmap_texture(tex))),
             "envmap": dict(env=envmap(smooth_envmap()))}[kind]
    return scene({**integrator, "hide_emitters": True}, perspective(20, spp=spp),
                 **objects_on_floor(), **light)


@pytest.mark.parametrize("kind", ["area", "textured", "envmap"])
def test_converges_to_path_traced_direct_light(kind):
    """The point-light set discretises the emitter; its error must fall with the light count
    and, at 1024 lights, be below the noise of a path tracer at the same spp. Both are measured
    against a path-traced reference with 64× more samples; pixel-coverage noise at edges is the
    same for every 128-spp render, so the bound is "at least as good as path at equal spp"."""
    path = {"type": "path", "max_depth": 2}
    ref, _ = render(_smooth_scene(kind, path, 8192), seed=1)
    assert_nontrivial(ref, "path reference", min_lit=ref[..., 0].size // 2)
    noisy, _ = render(_smooth_scene(kind, path, 128), seed=2)
    key = "env_samples" if kind == "envmap" else "area_samples"
    err = {}
    for n in (16, 1024):
        img, _ = render(_smooth_scene(kind, {"type": "linear", key: n}, 128), seed=3)
        assert np.isfinite(img).all()
        err[n] = rel_mse(img, ref)
    assert err[1024] < rel_mse(noisy, ref)
    assert err[16] > 1.5 * err[1024]


def test_hide_emitters():
    d = scene({"type": "linear"}, perspective(16, origin=(0, 0.5, 3), target=(0, 1.5, 0)),
              light=area_rect((0, 1.5, -0.5), 0.8, (5, 4, 3)), floor=floor())
    d["light"]["to_world"] = lightcuts.mi.ScalarTransform4f().translate([0, 1.5, -0.5]).scale(0.8)
    shown, _ = render(d)
    d["integrator"]["hide_emitters"] = True
    hidden, _ = render(d)
    centre = shown[6:10, 6:10]
    np.testing.assert_allclose(centre, np.broadcast_to([5, 4, 3], centre.shape), rtol=1e-5)
    assert np.all(hidden[6:10, 6:10] < 1e-6)


def test_stats_and_shadow_ray_aov():
    d = scene({"type": "linear", "stats": True, "area_samples": 100}, perspective(16, spp=2),
              light=area_rect(), **objects_on_floor())
    img, s = render(d)
    assert img.shape == (16, 16, 4)  # RGB + shadow_rays
    stats = s.integrator().stats
    assert stats["lights"] == {"cosine": 100}
    assert stats["shadow_rays"] == pytest.approx(img[..., 3].sum() * 2, rel=1e-4)
    assert 0 < img[..., 3].max() <= 100
    assert stats["render_seconds"] > 0


def test_spp_averages_jittered_samples():
    d = scene({"type": "linear"}, perspective(16, spp=1), light=point_light(), **objects_on_floor())
    one, _ = render(d, seed=0)
    many, _ = render(d, spp=16, seed=0)
    other, _ = render(d, spp=16, seed=5)
    assert not np.allclose(one, many)
    # Jitter noise falls with spp: two 16-spp renders agree better than 1 spp with either.
    assert np.abs(many - other).mean() < np.abs(one - many).mean()


def test_mirror_chain_sees_lit_floor():
    """A delta BSDF is followed: a mirror shows the lit floor, and matches Mitsuba's direct
    integrator, which also follows the specular bounce."""
    d = scene({"type": "linear"}, perspective(24, origin=(0, 1.0, 3), target=(0, 0.5, 0), spp=16),
              light=point_light((0.0, 2.0, 1.0), (8, 8, 8)), floor=floor(),
              mirror={"type": "rectangle", "bsdf": {"type": "conductor"},
                      "to_world": lightcuts.mi.ScalarTransform4f().translate([0, 0.7, -0.6])
                      .rotate([1, 0, 0], 20).scale(0.6)})
    ours, _ = render(d)
    d["integrator"] = {"type": "path", "max_depth": 3}
    ref, _ = render(d, spp=64)
    assert_nontrivial(ref[2:10, 8:16], "path's mirror")
    mirror = ours[2:10, 8:16].mean()
    assert mirror > 0.01
    np.testing.assert_allclose(mirror, ref[2:10, 8:16].mean(), rtol=0.05)

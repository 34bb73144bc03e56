"""Reconstruction cuts (lightcuts ``reconstruction=true``; lightcuts/cut/reconstruction.py) against
the exact linear sum over the same lights and against plain lightcuts."""
import pathlib

import numpy as np
import pytest

import lightcuts
from lightcuts.cut.reconstruction import Grid
from scenes import T, assert_nontrivial, diffuse, floor, ortho_down, point_light, scene
from test_lightcuts import relative_errors

SCENES = pathlib.Path(__file__).parents[1] / "scenes"


def render(s, integrator: dict, spp=1):
    integ = lightcuts.load_dict({"progress": False, "stats": True, **integrator})
    img = np.array(lightcuts.render(s, integrator=integ, spp=spp))
    return img, integ.stats


def blocker_scene(light, res=64):
    """A floor seen from above, half shadowed by a square blocker turned 30° about the
    vertical: a straight shadow edge across the pixel grid."""
    blocker = {"type": "rectangle", "bsdf": diffuse(),
               "to_world": T().translate([0.6, 0.5, 0.0]).rotate([0, 1, 0], 30)
               .rotate([1, 0, 0], 90).scale(0.8)}
    return lightcuts.load_dict(scene({"type": "direct"}, ortho_down(res, spp=1),
                                     floor=floor(2.0), blocker=blocker, light=light))


def test_hard_shadow_edge_stays_sharp():
    """One point light: every pixel's cut is that light, so a borrowed visibility is either
    right or a visible error. The straight edge separates the corners of the grid cells it
    crosses; those cells' pixels trace their own ray, every other pixel borrows it."""
    s = blocker_scene(point_light((0.0, 2.0, 0.0), (4.0, 4.0, 4.0)))
    ref, _ = render(s, {"type": "linear"})
    assert_nontrivial(ref)
    img, st = render(s, {"type": "lightcuts", "reconstruction": True})
    shadowed = ref[..., 0] < 1e-6
    assert 0.2 < shadowed.mean() < 0.8  # the edge crosses the image
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-5, atol=1e-7)
    pixel_rays = img[..., 4]
    # Rays only near the edge (and the image border's incomplete cells).
    assert pixel_rays.mean() < 0.35
    edge = np.zeros_like(shadowed)
    edge[:-1] |= shadowed[:-1] != shadowed[1:]
    edge[:, :-1] |= shadowed[:, :-1] != shadowed[:, 1:]
    assert (pixel_rays[edge] == 1).all()


def test_penumbra_of_a_small_area_light_meets_the_criterion():
    """4,096 point lights on a small square light: a narrow penumbra where neighbouring
    pixels' representatives differ in visibility. Near the edge the pixels are within 2·t of
    linear as plain lightcuts' are."""
    light = {"type": "rectangle", "emitter": {"type": "area", "radiance":
                                                  {"type": "rgb", "value": [40.0] * 3}},
             "to_world": T().translate([0.0, 2.0, 0.0]).rotate([1, 0, 0], 90).scale(0.05)}
    s = blocker_scene(light, res=96)
    common = {"area_samples": 4096}
    ref, _ = render(s, {"type": "linear", **common})
    assert_nontrivial(ref)
    plain, st0 = render(s, {"type": "lightcuts", **common})
    img, st = render(s, {"type": "lightcuts", "reconstruction": True, **common})
    y = ref[..., :3] @ [0.2126, 0.7152, 0.0722]
    lit = y > 0.01 * y.max()
    penumbra = lit & (y < 0.95 * y.max())
    assert penumbra.sum() > 50
    for im in (plain, img):
        rel = np.abs(im[..., :3] @ [0.2126, 0.7152, 0.0722] - y)[penumbra] / y[penumbra]
        assert (rel < 2 * 0.02).mean() >= 0.99
    assert np.abs(img[..., :3] - ref[..., :3])[~lit].max() < 0.01 * y.max()
    assert st["mean_shadow_rays"] < 0.65 * st0["mean_shadow_rays"]


@pytest.mark.parametrize("name, params, ratio", [
    ("many_lights.xml", {}, 1.8),
    ("cornell_box.xml", {"vpls": 3000, "indirect_only": True}, 1.5),
])
def test_smooth_lighting_fewer_rays_same_criterion(name, params, ratio):
    """Large area lights and VPL indirect light at 128²: rays per pixel (the grid samples'
    included) fall by ``ratio`` (measured 2.0× and 1.6×) while the pixels stay within 2·t of
    linear about as often as plain lightcuts' do. At this size a third of the pixels lie in
    a grid cell that an edge crosses; 256² below."""
    s = lightcuts.load_file(str(SCENES / name), res=128, spp=1)
    ref, _ = render(s, {"type": "linear", **params})
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 2)
    plain, st0 = render(s, {"type": "lightcuts", **params})
    img, st = render(s, {"type": "lightcuts", "reconstruction": True, **params})
    assert np.isfinite(img).all()
    within = lambda im: (relative_errors(im, ref) < 2 * 0.02).mean()
    assert within(img) >= min(0.995, within(plain) - 0.003)
    assert st["mean_shadow_rays"] * ratio <= st0["mean_shadow_rays"]
    assert st["sparse_shadow_rays"] > 0


def test_three_times_fewer_rays_at_256():
    """Large area lights at 256²: the issue's target is 3× fewer shadow rays per pixel, the
    grid samples' included. What this measures is a ratio of ray counts at a fixed seed, so it
    is deterministic for the code (no statistical flakiness): measured 3.07× at seed 0, and
    3.072–3.078× over seeds 0–2 — the 2.5 % between it and the target is 25× the seed spread,
    and a change that costs it is a change that misses the issue's target (3.7× on the
    textured light). The rays saved must not cost the image: against plain lightcuts (the
    linear reference at 256² costs 40 s; the criterion against linear is checked at 128²
    above and in benchmarks/reconstruction.py) measured mean 0.014 %, 99.9 % within 2·t."""
    s = lightcuts.load_file(str(SCENES / "many_lights.xml"), res=256, spp=1)
    plain, st0 = render(s, {"type": "lightcuts"})
    img, st = render(s, {"type": "lightcuts", "reconstruction": True})
    assert 3.0 * st["mean_shadow_rays"] <= st0["mean_shadow_rays"], \
        st0["mean_shadow_rays"] / st["mean_shadow_rays"]
    assert_nontrivial(plain, "plain lightcuts", min_lit=plain[..., 0].size // 2)
    rel = relative_errors(img, plain)
    assert (rel < 2 * 0.02).mean() >= 0.995 and rel.mean() < 0.002, (rel.mean(),
                                                                     np.percentile(rel, 99))


def test_several_batches_and_samples_per_pixel():
    """Grid rows are recomputed per batch (5 batches of 9 rows here) and every camera sample
    of a pixel borrows from the same grid samples."""
    s = lightcuts.load_file(str(SCENES / "many_lights.xml"), res=40, spp=4)
    common = {"batch_size": 9 * 40 * 4}
    ref, _ = render(s, {"type": "linear", **common}, spp=4)
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 2)
    plain, st0 = render(s, {"type": "lightcuts", **common}, spp=4)
    img, st = render(s, {"type": "lightcuts", "reconstruction": True,
                         "reconstruction_spacing": 2, **common}, spp=4)
    rel = relative_errors(img, ref)
    assert (rel < 2 * 0.02).mean() >= 0.99
    assert st["mean_shadow_rays"] < 0.75 * st0["mean_shadow_rays"]


def test_delta_and_glossy_scene(linear_reference):
    """The room (bump-mapped floor, plastic, glass, mirror): the shading points behind delta
    chains find grid samples behind the same chains, or trace."""
    s = lightcuts.load_file(str(SCENES / "room.xml"), res=48, spp=1)
    ref = linear_reference("room.xml", 48)  # test_lightcuts' shipped-scene reference
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 2)
    img, st = render(s, {"type": "lightcuts", "reconstruction": True})
    rel = relative_errors(img, ref)
    assert (rel < 2 * 0.02).mean() >= 0.99 and rel.mean() < 0.02


def test_grid_covers_the_last_row_and_column():
    g = Grid(4, 10, 7)
    assert (g.columns, g.rows) == (4, 3)  # x = 0, 4, 8, 9 and y = 0, 4, 6
    px = np.array(g.pixels(range(0, 3)))
    assert sorted(set(px % 10)) == [0, 4, 8, 9] and sorted(set(px // 10)) == [0, 4, 6]
    assert g.rows_for(0, 10) == range(0, 2) and g.rows_for(50, 20) == range(1, 3)


def test_a_one_pixel_film_renders_as_plain_lightcuts():
    """No grid cell fits a 1×1 film: every pixel refines alone."""
    s = lightcuts.load_file(str(SCENES / "many_lights.xml"), res=1, spp=1)
    plain, _ = render(s, {"type": "lightcuts"})
    img, st = render(s, {"type": "lightcuts", "reconstruction": True})
    assert plain[0, 0, :3].sum() > 0  # one pixel: lit is all a reference can be
    np.testing.assert_array_equal(img, plain)
    assert st["sparse_shadow_rays"] == 0


@pytest.mark.parametrize("key, value", [("reconstruction_spacing", 0),
                                        ("reconstruction_spacing", 65),
                                        ("reconstruction_tolerance", -0.1),
                                        ("reconstruction", 1)])
def test_bad_parameters_are_named(key, value):
    with pytest.raises(ValueError, match=key):
        lightcuts.load_dict({"type": "lightcuts", key: value})

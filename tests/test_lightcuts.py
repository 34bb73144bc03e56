"""The Lightcuts integrator against the exact linear sum over the same light set (issue: The
Lightcuts integrator)."""
import pathlib

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from greedy_tree import greedy
from scenes import (area_rect, assert_nontrivial, objects_on_floor, perspective, point_light,
                    register_user_bsdf, render, scene)

SCENES = sorted(p.name for p in (pathlib.Path(__file__).parents[1] / "scenes").glob("*.xml"))


def render_file(name, integrator: dict, res=48, spp=1):
    s = lightcuts.load_file(str(pathlib.Path(__file__).parents[1] / "scenes" / name),
                            res=res, spp=spp)
    integ = lightcuts.load_dict(integrator)
    img = np.array(lightcuts.render(s, integrator=integ))
    return img, integ


def relative_errors(img, ref, min_lit=0.0):
    """|LC − linear| / linear on luminance, over pixels brighter than 1% of the image mean;
    the reference must be lit and not constant (tests/scenes.assert_nontrivial), with at
    least ``min_lit`` of its pixels compared."""
    assert_nontrivial(ref)
    y = lambda a: a[..., :3] @ np.array([0.212671, 0.715160, 0.072169])
    a, b = y(img), y(ref)
    lit = b > 0.01 * b.mean()
    assert lit.mean() >= min_lit, f"only {lit.mean():.1%} of the reference's pixels lit"
    return np.abs(a - b)[lit] / b[lit]


#: The shipped scenes' test resolution: 32² (linear's reference is most of the cost; measured
#: at 32² as at 48²: every scene ≥ 99.7 % within 2·t, means 0–0.7 %), but the room at 48²,
#: whose reference test_reconstruction shares (its reconstruction grid needs the 48² pixels).
SHIPPED_RES = {name: 48 if name == "room.xml" else 32 for name in SCENES}


@pytest.mark.parametrize("name", SCENES)
def test_error_criterion_on_shipped_scenes(name, linear_reference):
    res = SHIPPED_RES[name]
    ref = linear_reference(name, res)
    img, integ = render_file(name, {"type": "lightcuts", "threshold": 0.02, "stats": True},
                             res=res)
    assert np.isfinite(img).all()
    rel = relative_errors(img, ref, min_lit=0.2)
    assert (rel < 2 * 0.02).mean() >= 0.99, f"p99 = {np.percentile(rel, 99):.4f}"
    assert rel.mean() < 0.02
    stats = integ.stats
    total = stats["total_lights"]
    # Lightcuts is the point: far fewer shadow rays than lights.
    if total > 1000:
        assert stats["mean_shadow_rays"] < 0.1 * total
    assert 1 <= stats["mean_cut_size"] <= stats["max_cut_size"] <= 1000


@pytest.mark.parametrize("name", ["cornell_box.xml", "point_spot_directional.xml", "envmap.xml"])
def test_threshold_zero_equals_linear(name):
    common = {"area_samples": 1024, "env_samples": 1024}
    ref, lin = render_file(name, {"type": "linear", **common}, res=24)
    img, lc = render_file(name, {"type": "lightcuts", "threshold": 0.0, "max_cut": 4096, **common},
                          res=24)
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 4)
    np.testing.assert_allclose(img[..., :3], ref[..., :3], rtol=1e-4, atol=1e-5 * ref.max())
    assert lc.stats["shadow_rays"] == lin.stats["shadow_rays"]


def test_same_light_set_as_linear():
    s = lightcuts.load_file(str(pathlib.Path(__file__).parents[1] / "scenes" / "cornell_box.xml"))
    lin = lightcuts.load_dict({"type": "linear", "area_samples": 500, "seed": 3})
    lc = lightcuts.load_dict({"type": "lightcuts", "area_samples": 500, "seed": 3})
    a = lin.light_set(s).groups
    b = lc.light_set(s).groups
    for kind in a:
        for key, value in a[kind].numpy().items():
            assert value.tobytes() == b[kind].numpy()[key].tobytes()


def test_stats_channels():
    d = scene({"type": "lightcuts", "stats": True, "area_samples": 4096}, perspective(16, spp=2),
              light=area_rect(), **objects_on_floor())
    img, s = render(d)
    assert img.shape == (16, 16, 5)  # RGB, cut_size, shadow_rays
    stats = s.integrator().stats
    cut, rays = img[..., 3], img[..., 4]
    assert stats["mean_cut_size"] == pytest.approx(cut.mean(), rel=1e-4)
    assert stats["shadow_rays"] == pytest.approx(rays.sum() * 2, rel=1e-4)
    # Each refinement traces at most one ray: rays ≤ cut size (one root).
    assert np.all(rays <= cut + 1e-3)
    for key in ("lights", "mean_cut_size", "max_cut_size", "mean_shadow_rays", "shadow_rays",
                "build_seconds", "render_seconds"):
        assert key in stats


def test_threshold_map_gives_smaller_cuts_where_larger(tmp_path):
    res = 32
    tmap = np.full((res, res), 0.005, np.float32)
    tmap[:, res // 2:] = 0.05
    path = tmp_path / "tmap.exr"
    mi.Bitmap(tmap[..., None]).write(str(path))
    img, integ = render_file("cornell_box.xml", {"type": "lightcuts", "stats": True,
                                                 "threshold_map": str(path)}, res=res)
    cut = img[..., 3]
    left, right = cut[:, : res // 2].mean(), cut[:, res // 2:].mean()
    assert right < 0.6 * left, (left, right)
    # A map of the wrong size is refused.
    with pytest.raises(ValueError, match="threshold_map"):
        render_file("cornell_box.xml", {"type": "lightcuts", "threshold_map": str(path)}, res=16)


def test_max_cut_is_respected():
    img, integ = render_file("cornell_box.xml", {"type": "lightcuts", "stats": True,
                                                 "threshold": 0.0, "max_cut": 7})
    assert img[..., 3].max() <= 7
    assert integ.stats["max_cut_size"] == 7


def test_brightest_representative_meets_the_criterion(linear_reference):
    res = SHIPPED_RES["many_lights.xml"]
    ref = linear_reference("many_lights.xml", res)  # the shipped-scenes test's reference
    img, _ = render_file("many_lights.xml", {"type": "lightcuts", "representative": "brightest"},
                         res=res)
    rel = relative_errors(img, ref, min_lit=0.5)
    assert rel.mean() < 0.02


def test_unbounded_bsdf_is_refused_by_name():
    """A BSDF without a bound (Mitsuba's hair, a user's own plugin) is refused with its name
    and the list of what is supported, before anything renders."""
    register_user_bsdf()
    for bsdf, name in (({"type": "hair"}, "Hair"), ({"type": "user_bsdf"}, "UserBsdf"),
                       ({"type": "blendbsdf", "weight": 0.5, "a": {"type": "diffuse"},
                         "b": {"type": "hair"}},
                        "Hair")):
        d = scene({"type": "lightcuts"}, perspective(8), light=point_light(),
                  **objects_on_floor(bsdf))
        with pytest.raises(ValueError, match=rf"BSDF {name} has no lightcuts error bound "
                                             r"\(supported: diffuse, plastic"):
            lightcuts.render(lightcuts.load_dict(d))


def test_fast_tree_cuts_are_as_small_as_the_exact_greedy_trees():
    """The issue's tree-quality criterion on real cuts: PLOC trees give mean cut sizes within
    10% of the exact greedy build's (1,000 area lights, Cornell box: the greedy build is
    quadratic; measured +0.1 %, and +0.8 % at 2,000 lights)."""
    from lightcuts.tree.forest import LightForest

    s = lightcuts.load_file(str(pathlib.Path(__file__).parents[1] / "scenes" / "cornell_box.xml"),
                            res=32, spp=1)
    sizes = {}
    for method, clustering in (("ploc", None), ("greedy", greedy)):
        integ = lightcuts.load_dict({"type": "lightcuts", "area_samples": 1000, "stats": True})
        integ.forest = LightForest(integ.light_set(s), clustering=clustering)
        lightcuts.render(s, integrator=integ)
        sizes[method] = integ.stats["mean_cut_size"]
    assert sizes["greedy"] > 10, sizes  # real cuts, not the root alone
    assert abs(sizes["ploc"] / sizes["greedy"] - 1) < 0.10, sizes


def test_a_null_bsdf_surface_is_passed_through():
    """A ``null`` BSDF (an invisible boundary) between the camera and the scene, out of every
    shadow ray's way: all three integrators render what they render without it, up to the ray
    re-spawned at the veil (hit points move by ~1e-6, which flips a few point lights' shadow
    rays on shadow edges: measured ≤ 3e-4 relative but on 3% of the pixels, ≤ 0.6%)."""
    lights = {"area_samples": 256}
    veil = {"type": "rectangle", "bsdf": {"type": "null"},
            "to_world": mi.ScalarTransform4f().translate([0, 2.2, 3.5])}
    for kind, extra in (("linear", {}), ("lightcuts", {"threshold": 0.0, "max_cut": 4096}),
                        ("ward", {"threshold": 0.0})):
        integ = {"type": kind, **lights, **extra}
        content = dict(light=area_rect(), **objects_on_floor())
        bare, _ = render(scene(integ, perspective(16), **content))
        assert_nontrivial(bare, f"{kind} without the veil", min_lit=bare[..., 0].size // 2)
        veiled, s = render(scene(integ, perspective(16), veil=veil, **content))
        ray, _ = s.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.5), mi.Point2f(0.5))
        hit = s.ray_intersect(ray)
        flags = hit.bsdf().flags()  # the camera looks through the veil
        assert bool(mi.has_flag(flags, mi.BSDFFlags.Null)[0])
        rel = np.abs(veiled - bare) / np.maximum(bare, 1e-3 * bare.max())
        assert (rel < 1e-3).mean() > 0.95 and rel.max() < 0.02, (kind, rel.max())
        assert abs(veiled.mean() / bare.mean() - 1) < 1e-3, kind


@pytest.mark.parametrize("name, extra", [("envmap.xml", {"env_samples": 2048}),
                                         ("cornell_box.xml", {"vpls": 2000, "clamp": 0.05})])
def test_node_in_heap_word_or_in_slot_array_gives_the_same_image(name, extra, monkeypatch):
    """Refinement reads a popped cluster's node from its heap word where the slot's and the
    node's bits fit in 32 (lightcuts.cut.refine._Words), else from a per-slot array: same cut, same
    image, bit for bit (rms re-sums and VPL clamping read the node too)."""
    import lightcuts.cut.refine as cut
    params = {"type": "lightcuts", "threshold": 0.02, "stats": True, **extra}
    img, _ = render_file(name, params, res=24)
    init = cut._Words.__init__

    def unpacked(self, n_nodes, cap):
        init(self, n_nodes, cap)
        assert self.packed
        self.packed = False
    monkeypatch.setattr(cut._Words, "__init__", unpacked)
    ref, _ = render_file(name, params, res=24)
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 2)
    np.testing.assert_array_equal(img, ref)

"""The material scenes ``scenes/matpreview.xml`` (a preview ball under an HDR environment map,
its BSDF selected by ``bsdf=ID``) and ``scenes/room.xml`` (glass, a mirror, a plastic
teapot-like object, a bump-mapped floor, two area lights), issue 10 "Must show": every
material renders with ``lightcuts``, ``linear`` and ``ward``; lightcuts meets the Lightcuts
error criterion (thesis ch. 3–4.1 "Error bounds and stopping rule") against ``linear`` with the same
light set; ``linear`` converges to Mitsuba's own ``path`` where that reference is exact.

``linear`` is emission plus direct light from the point-light set at the first non-delta vertex
(and at every vertex of a delta chain whose BSDF also has a smooth part), the delta components
followed up to ``max_depth``. Mitsuba's ``path`` computes that only where nothing else can reach
the camera, so the comparisons are built where the reference is exact:

* BSDFs without delta components (``SMOOTH``): ``path`` with ``max_depth=2`` is exactly emission
  plus direct light at the first vertex, whatever the surroundings.
* BSDFs with delta components (``WITH_DELTA``: smooth plastic's coat, a mirror inside a blend,
  the mask's pass-through, glass): ``path`` with a long ``max_depth`` follows the same chains,
  and the scene is configured so that it holds nothing else: ``ground=black`` and
  ``stand=black`` leave a convex ball (a tessellated sphere) as the only reflecting surface,
  so there is no interreflection and no caustic onto a lit surface. The mask's nested diffuse
  is one-sided: light passing its holes only meets black or back faces, which is also why the
  shadow rays' treatment of the mask (opaque for ``scene.ray_test``) cannot matter.
* The room: ``path`` with ``max_depth=2`` over the pixels that see only BSDFs without delta
  components (floor, walls, lights): indirect light and caustics elsewhere cannot enter.

The relMSE bounds (``scenes.rel_mse``, on 2 × 2 pixel blocks, which averages away sub-pixel
aliasing and keeps any bias wider than a few pixels; 32², references at 1,024 spp with the
stratified sampler; measured on the 2-core x86-64 machine, llvm_ad_rgb):

* Under ``envmap=sky_soft`` (the sky without its 3°, radiance-1000 sun: at 4,096 env samples
  ~3 directional lights stand for the sun and leave a measured point-light error floor of
  1.0e-3; it needs ~10⁵ lights to fall below this test's noise) the point-light error is
  negligible: ``linear`` at 1,024 and 4,096 env samples gives the same relMSE (±1e-5 but for
  roughconductor, 1.2e-4 vs 9.1e-5). Two references differ by 0.7–8e-5.
* ``SMOOTH``: ``linear``'s only noise is pixel coverage. Measured 5.6–8.1e-4 at 4 spp,
  0.8–1.8e-4 at 16 spp, 1.8–5.3e-5 at 64 spp (falling as the noise does: no visible bias); the
  bound at 16 spp, 5e-4, is ≥ 2.8× the measured values, and a 3 % error over the whole image
  alone gives 6.5e-4 (measured with ``0.97 · linear``). 16 env samples give 0.95–3.2e-2.
* ``WITH_DELTA``: the delta chains are sampled as ``path`` samples them, so ``linear``'s noise
  is of the order of ``path``'s at equal spp; measured ``linear``/``path`` at 16 spp: plastic
  0.45, blendbsdf 1.5, mask 0.48, conductor 1.0, dielectric 1.2, thindielectric 0.83, and
  ``linear`` falls 3–7× from 16 to 64 spp (noise). The bound is 2.5 × the relMSE of ``path``
  at 16 spp against the same reference.
* The room, over its smooth 2 × 2 blocks (74 % of them): 3.8e-3 at 4 spp, 4.7e-4 at 16,
  1.0e-4 at 64 (1,024 and 4,096 area samples alike: 4.7e-4); references differ by 4.8e-5;
  ``0.97 · linear`` gives 1.2e-3. The bound at 16 spp is 1e-3.
"""
from __future__ import annotations

import pathlib

import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from scenes import assert_nontrivial, rel_mse

SCENES = pathlib.Path(__file__).resolve().parents[1] / "scenes"
MATPREVIEW, ROOM = SCENES / "matpreview.xml", SCENES / "room.xml"

SMOOTH = ["roughplastic", "roughdielectric", "principled", "bumpmap", "normalmap", "twosided",
          "roughconductor"]
WITH_DELTA = ["plastic", "blendbsdf", "mask", "conductor", "dielectric", "thindielectric"]
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])
THRESHOLD = 0.02


def preview_params(bsdf: str, reference: bool = False) -> dict:
    """matpreview.xml's parameters for ``bsdf``; ``reference``: the configuration in which
    Mitsuba's path tracer is exact for it (module doc)."""
    params = {"bsdf": bsdf, "flip": "true" if bsdf == "twosided" else "false"}
    if reference:
        params.update(envmap="sky_soft", sampler="stratified",
                      ground="plain" if bsdf in SMOOTH else "black",
                      stand="stand" if bsdf in SMOOTH else "black")
    return params


_SCENES: dict = {}


@pytest.fixture(scope="module", autouse=True)
def _scenes_of_this_module():
    """:func:`render` keeps the configuration it loaded last (loading matpreview, its sky and
    tessellated ball, costs as much as one of these small renders, and most tests render one
    configuration with several integrators or sample counts, one after the other) — only that
    one: every scene alive slows every later render, whose virtual calls trace every live BSDF,
    emitter and shape (threshold_zero[mask] 0.6 s CPU alone, 3.1 s with 13 other matpreview
    scenes alive; this module 80 s with all its configurations kept, 29 s with one; measured).
    Freed after the module."""
    yield
    _SCENES.clear()


def render(path: pathlib.Path, integrator: dict, res: int, spp: int, seed: int = 0,
           **params) -> np.ndarray:
    key = (path, res, tuple(sorted(params.items())))
    if key not in _SCENES:
        _SCENES.clear()  # one scene alive at a time (see _scenes_of_this_module)
        _SCENES[key] = lightcuts.load_file(str(path), res=res, spp=spp, **params)
    img = lightcuts.render(_SCENES[key], integrator=lightcuts.load_dict(integrator), spp=spp,
                           seed=seed)
    return np.array(img)[..., :3]


def blocks(img: np.ndarray, k: int = 2) -> np.ndarray:
    h, w, c = img.shape
    return img.reshape(h // k, k, w // k, k, c).mean((1, 3))


def path_depth(bsdf: str) -> int:
    return 2 if bsdf in SMOOTH else 16


CASES = [pytest.param(MATPREVIEW, preview_params(b), id=b) for b in SMOOTH + WITH_DELTA] \
    + [pytest.param(ROOM, {}, id="room")]


@pytest.mark.parametrize("scene, params", CASES)
def test_every_integrator_renders_it_and_lightcuts_meets_the_criterion(scene, params):
    """Finite, non-negative, and lit on every 2 × 2 block (4 samples: a single sample can
    rightly be black, e.g. in a bump-mapped groove facing away) where Mitsuba's path tracer at
    max_depth 2 finds light — direct light at the first vertex, a subset of linear's: indirect
    light would light pixels linear rightly leaves dark —, for all three integrators;
    lightcuts at 2 % within 2·threshold of linear with the same light set (4,096 area and
    4,096 env samples, seed 0) on ≥ 99 % of the lit pixels, mean error below the threshold;
    ward's adaptive shadow testing close to linear too."""
    res, lights = 24, {"area_samples": 4096, "env_samples": 4096}
    lit_ref = blocks(render(scene, {"type": "path", "max_depth": 2}, res, 64, **params)) \
        @ LUMINANCE
    assert_nontrivial(lit_ref, "path's direct light", min_lit=lit_ref.size // 4)
    lit = lit_ref > 0.01 * lit_ref.mean()
    images = {kind: render(scene, {"type": kind, **lights, **extra}, res, 1, **params)
              for kind, extra in (("linear", {}), ("lightcuts", {"threshold": THRESHOLD}),
                                  ("ward", {"threshold": THRESHOLD}))}
    for kind, img in images.items():
        assert np.isfinite(img).all() and (img >= 0).all(), kind
        black = (blocks(img) @ LUMINANCE)[lit] <= 0
        assert not black.any(), f"{kind} black on {black.sum()} blocks where path is lit"
    y_lin = assert_nontrivial(images["linear"] @ LUMINANCE, "linear")
    lit = y_lin > 0.01 * y_lin.mean()
    for kind, p99_bound in (("lightcuts", 2 * THRESHOLD), ("ward", 0.1)):
        rel = np.abs(images[kind] @ LUMINANCE - y_lin)[lit] / y_lin[lit]
        assert (rel < p99_bound).mean() >= 0.99, \
            f"{kind}: p99 = {np.percentile(rel, 99):.4f}, mean {rel.mean():.4f}"
        assert rel.mean() < THRESHOLD, f"{kind}: mean {rel.mean():.4f}"


@pytest.fixture(scope="module")
def preview_references():
    """Path-traced references of the exact configurations, 1,024 spp (stratified), 32²."""
    cache = {}

    def get(bsdf):
        if bsdf not in cache:
            cache[bsdf] = render(MATPREVIEW, {"type": "path", "max_depth": path_depth(bsdf)},
                                 32, 1024, seed=1, **preview_params(bsdf, reference=True))
        return cache[bsdf]
    return get


def _linear_preview(bsdf, env_samples=1024, spp=16):
    return render(MATPREVIEW, {"type": "linear", "env_samples": env_samples}, 32, spp, seed=4,
                  **preview_params(bsdf, reference=True))


@pytest.mark.parametrize("bsdf", SMOOTH)
def test_linear_converges_to_path_smooth_materials(bsdf, preview_references):
    """Direct light only (path, max_depth 2): relMSE below 5e-4 at 16 spp (module doc)."""
    ref = assert_nontrivial(blocks(preview_references(bsdf)))
    img = _linear_preview(bsdf)
    assert np.isfinite(img).all()
    err = rel_mse(blocks(img), ref)
    assert err < 5e-4, f"relMSE {err:.2e}"


def test_the_smooth_bound_detects_a_coarse_light_set(preview_references):
    """The same comparison with 16 directional lights for the whole sky fails it by far: the
    bound measures the point-light approximation, not only that something renders."""
    err = rel_mse(blocks(_linear_preview("roughplastic", env_samples=16)),
                  blocks(preview_references("roughplastic")))
    assert err > 4 * 5e-4, f"relMSE {err:.2e}"


@pytest.mark.parametrize("bsdf", WITH_DELTA)
def test_linear_converges_to_path_delta_materials(bsdf, preview_references):
    """Delta chains on a convex ball over a black ground (path, max_depth 16): relMSE at most
    2.5 × that of path at the same 16 spp (module doc). The sky as 256 directional lights,
    not 1,024: linear's noise here is the chains' and the camera's, and 256 gave every
    material the same relMSE ratio to path as 1,024 did (0.48, 1.55 vs 1.52, 0.47, 1.00,
    1.20, 0.83; measured), at 73% of the CPU time."""
    ref = assert_nontrivial(blocks(preview_references(bsdf)))
    img = _linear_preview(bsdf, env_samples=256)
    assert np.isfinite(img).all()
    noisy = render(MATPREVIEW, {"type": "path", "max_depth": 16}, 32, 16, seed=4,
                   **preview_params(bsdf, reference=True))
    err, path_err = rel_mse(blocks(img), ref), rel_mse(blocks(noisy), ref)
    assert err < 2.5 * path_err, f"relMSE {err:.2e}, path at equal spp {path_err:.2e}"


def smooth_pixels(scene_path: pathlib.Path, res: int, k: int = 4) -> np.ndarray:
    """(res, res) bool: every one of k × k rays through the pixel hits nothing or a surface
    whose BSDF has no delta component (so that path at max_depth 2 is exact there)."""
    scene = lightcuts.load_file(str(scene_path), res=res)
    c = (np.arange(res * k) + 0.5) / (res * k)
    x, y = np.meshgrid(c, c)
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(x.ravel(), y.ravel()),
                                           mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    delta = np.array(si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Delta))
    return ~delta.reshape(res, k, res, k).any((1, 3))


def test_room_linear_converges_to_path():
    """Over the room's pixels that see only non-delta BSDFs (floor, walls, lights; the glass,
    the mirror and the teapot's coat excluded, with the pixels they share), path at max_depth 2
    is exactly linear's quantity; relMSE below 1e-3 at 16 spp (module doc)."""
    res = 32
    ok = blocks(smooth_pixels(ROOM, res)[..., None].astype(float))[..., 0] == 1.0
    assert ok.mean() > 0.5  # the comparison covers most of the image
    ref = blocks(render(ROOM, {"type": "path", "max_depth": 2}, res, 1024, seed=1,
                        sampler="stratified"))
    assert_nontrivial(ref[ok] @ LUMINANCE, min_lit=ok.sum() // 2)
    img = blocks(render(ROOM, {"type": "linear", "area_samples": 1024}, res, 16, seed=4,
                        sampler="stratified"))
    assert np.isfinite(img).all()
    err = rel_mse(img[ok], ref[ok])
    assert err < 1e-3, f"relMSE {err:.2e}"


def _pane_scene(integrator: dict, res: int = 24) -> "mi.Scene":
    """A pane of rough glass (one interface, GGX α 0.25) facing the camera, an area light
    behind it facing the pane and tilted: all the light the camera sees is transmitted."""
    return lightcuts.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "stratified", "sample_count": 16}},
        "pane": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(1.5),
                 "bsdf": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.25}},
        "light": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().translate([0.3, 0.2, -1.0])
                  .rotate([1, 0, 0], 20).scale(0.5),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [4, 3, 2]}}}})


def test_rough_glass_transmits_the_lights_behind_it():
    """Lights behind a rough dielectric reach the camera through its transmission lobe: linear
    converges to path at max_depth 2 (direct light at the pane: NEE through the glass, and
    BSDF samples that hit the light, exactly what linear sums), and lightcuts meets the
    criterion against linear — its bound must cover the back hemisphere for that. Measured:
    relMSE 9.4e-5 (two path references differ by 1.2e-4; 16 area samples instead of 4,096
    give 0.21), lightcuts 100% within 2·t, mean 0.15%."""
    lights = {"area_samples": 4096}
    ref = np.array(lightcuts.render(_pane_scene({"type": "path", "max_depth": 2}), spp=1024,
                                    seed=1))[..., :3]
    lin = np.array(lightcuts.render(_pane_scene({"type": "linear", **lights}), seed=4))[..., :3]
    assert (ref @ LUMINANCE).mean() > 0.05  # the pane is visibly lit from behind
    assert_nontrivial(ref, min_lit=ref[..., 0].size // 4)
    err = rel_mse(blocks(lin), blocks(ref))
    assert err < 5e-4, f"relMSE {err:.2e}"
    lc = np.array(lightcuts.render(_pane_scene({"type": "lightcuts", "threshold": THRESHOLD,
                                                **lights}), seed=4))[..., :3]
    y_lin = assert_nontrivial(lin @ LUMINANCE, "linear")
    lit = y_lin > 0.01 * y_lin.mean()
    rel = np.abs(lc @ LUMINANCE - y_lin)[lit] / y_lin[lit]
    assert (rel < 2 * THRESHOLD).mean() >= 0.99, f"p99 {np.percentile(rel, 99):.4f}"


def test_a_blend_of_a_mirror_and_a_diffuse_is_linear_in_its_weight():
    """``blendbsdf`` is linear in its children, so linear's image of matpreview's blend (40%
    copper mirror, 60% diffuse) must be 0.4 × its image of the mirror + 0.6 × that of the
    diffuse — an answer independent of how the delta part is sampled (one child per sample,
    by weight). Mitsuba's own path tracer is not the reference here: on a convex ball under
    the soft sky, a 50/50 blend of a mirror and a diffuse rendered with it came out 3.8% darker
    than the mean of its renders of the two children (2,048 spp; linear: +0.02%). The identity
    holds for any light set shared by the three renders, so the sky is 64 directional lights
    (the noise is the camera samples' and the blend's choice of a child: 64 spp). Measured:
    relMSE 8.0e-5 (7.7e-5 with 1,024 lights); against the wrong weights 0.5 / 0.5 1.2e-3,
    0.45 / 0.55 3.6e-4."""
    mirror, diffuse, blend = (blocks(_linear_preview(b, env_samples=64, spp=64))
                              for b in ("blend_mirror", "blend_diffuse", "blendbsdf"))
    assert_nontrivial(mirror, "the mirror alone")
    assert_nontrivial(diffuse, "the diffuse alone")
    err = rel_mse(blend, 0.4 * mirror + 0.6 * diffuse)
    assert err < 1e-3, f"relMSE {err:.2e}"
    assert rel_mse(blend, 0.5 * mirror + 0.5 * diffuse) > 2 * err  # the weight is resolved


@pytest.mark.parametrize("scene, params", [
    pytest.param(MATPREVIEW, preview_params(b), id=b) for b in ("plastic", "mask", "blendbsdf",
                                                                "roughdielectric")]
    + [pytest.param(ROOM, {}, id="room")])
def test_threshold_zero_agrees_with_linear_through_delta_paths(scene, params):
    """The delta paths out of mixed BSDFs are the render loop's, shared by the three
    integrators: at threshold 0 (and a cut limit above the light count) lightcuts and ward
    are linear's sum at every shading point of every path."""
    lights = {"area_samples": 1024, "env_samples": 1024}
    lin = assert_nontrivial(render(scene, {"type": "linear", **lights}, 16, 2, **params))
    for kind, extra in (("lightcuts", {"max_cut": 4096}), ("ward", {"sorted_lights": 4096})):
        img = render(scene, {"type": kind, "threshold": 0.0, **lights, **extra}, 16, 2,
                     **params)
        np.testing.assert_allclose(img, lin, rtol=1e-4, atol=1e-5 * lin.max(), err_msg=kind)

"""Morphological antialiasing (lightcuts/image/mlaa.py) against exact pixel coverage, analytic blend
weights, rendered many-sample references, and its rules, input errors and CLI flag."""
import importlib.util
import pathlib
import time

import mitsuba as mi
import numpy as np
import pytest

import lightcuts.tools.cli as cli
from lightcuts.image.mlaa import blend_weights, detect_edges, mlaa
from scenes import assert_nontrivial

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _benchmark_module():
    spec = importlib.util.spec_from_file_location("bench_mlaa", ROOT / "benchmarks" / "mlaa.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- half-planes: aliased rasterisation against exact area coverage ------------------------

def _ramp(t):
    return 0.5 * np.maximum(t, 0.0) ** 2


def exact_coverage(a, b, c, res):
    """Exact area of {a·x + b·y <= c} inside every pixel [x, x+1]×[y, y+1] (x the column, y
    the row; a, b != 0): the CDF of |a|·U + |b|·V for independent uniforms U, V, a piecewise
    quadratic (inclusion-exclusion of the ramp t²/2)."""
    y, x = np.mgrid[0:res, 0:res].astype(float)
    t = c - a * x - b * y - min(a, 0.0) - min(b, 0.0)
    a, b = abs(a), abs(b)
    return (_ramp(t) - _ramp(t - a) - _ramp(t - b) + _ramp(t - a - b)) / (a * b)


def aliased(a, b, c, res):
    """The same half-plane sampled once at every pixel centre."""
    y, x = np.mgrid[0:res, 0:res].astype(float)
    return (a * (x + 0.5) + b * (y + 0.5) <= c).astype(float)


def half_plane(degrees, sx, sy, offset, res=128):
    """A line at ``degrees`` from the x axis through the image centre (shifted by ``offset``
    along its normal), in the quadrant given by the signs (sx, sy)."""
    t = np.radians(degrees)
    a, b = sx * np.sin(t), -sy * np.cos(t)
    c = (a + b) * res / 2 + offset
    return exact_coverage(a, b, c, res), aliased(a, b, c, res)


def test_exact_coverage_matches_supersampling():
    # The oracle itself, against 64×64 samples per pixel (whose own error is <= 1/64).
    a, b, c, res = 0.3, -0.8, -3.1, 16
    k = (np.arange(64) + 0.5) / 64
    y, x = np.mgrid[0:res, 0:res].astype(float)
    inside = a * (x[..., None, None] + k[None, None, :, None]) \
        + b * (y[..., None, None] + k[None, None, None, :]) <= c
    np.testing.assert_allclose(exact_coverage(a, b, c, res), inside.mean(axis=(2, 3)),
                               atol=1 / 64)
    assert 0 < exact_coverage(a, b, c, res).mean() < 1


# Measured error ratio aliased / MLAA (mean absolute error against exact coverage, summed over
# four line offsets, 128²), by the angle to the nearer axis: 3° 8.9, 8° 6.4, 15° 4.7,
# 22° 3.9, 30° 2.35, 37° 1.7, 42° 1.18 — identical in all four quadrants and for the steep
# line at 90° - angle (the vertical pass). Bounds a little below.
ERROR_RATIO = {3: 7.0, 8: 5.0, 15: 3.5, 22: 3.0, 30: 2.0, 37: 1.5, 42: 1.1}
OFFSETS = (0.0, 0.3, 0.5, 0.77)


@pytest.mark.parametrize("steep", [False, True], ids=["shallow", "steep"])
@pytest.mark.parametrize("angle", sorted(ERROR_RATIO))
def test_half_plane_error_against_exact_coverage(angle, steep):
    degrees = 90 - angle if steep else angle
    for sx, sy in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
        before = after = 0.0
        for offset in OFFSETS:
            exact, img = half_plane(degrees, sx, sy, offset)
            before += np.abs(img - exact).mean()
            after += np.abs(mlaa(img) - exact).mean()
        assert before / after >= ERROR_RATIO[angle], (degrees, sx, sy, before / after)


@pytest.mark.parametrize("radius, ratio", [(10.3, 1.35), (20.7, 1.4)])
def test_disc_error_against_supersampled_coverage(radius, ratio):
    """A curved silhouette: U shapes at its extremes, runs of every length. Coverage by 32×32
    samples per pixel (error <= 1/1024 per pixel, far below the aliasing error). Measured
    ratios 1.48 and 1.54."""
    res, k, centre = 64, 32, np.array([31.7, 32.2])
    y, x = (np.mgrid[0:res * k, 0:res * k] + 0.5) / k
    exact = ((x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= radius ** 2)
    exact = exact.reshape(res, k, res, k).mean(axis=(1, 3))
    y, x = np.mgrid[0:res, 0:res] + 0.5
    img = ((x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= radius ** 2).astype(float)
    assert np.abs(img - exact).mean() >= ratio * np.abs(mlaa(img) - exact).mean()


def test_45_degree_staircase_is_left_alone():
    # Every run has length 1 (module doc): nothing to reconstruct, nothing made worse.
    exact, img = half_plane(45, 1, 1, 0.3)
    np.testing.assert_array_equal(mlaa(img), img)


def test_hdr_values_blend_linearly():
    """Radiance 0.02 against 50: the edges are found on x/(1+x) and the blend is linear, so
    the result is the LDR result rescaled."""
    exact, img = half_plane(15, 1, -1, 0.3)
    lo, hi = 0.02, 50.0
    out = mlaa(lo + (hi - lo) * img)
    np.testing.assert_allclose(out, lo + (hi - lo) * mlaa(img), rtol=1e-12, atol=1e-12)
    lin_err = np.abs(out - (lo + (hi - lo) * exact)).mean()
    assert lin_err < np.abs(img - exact).mean() * (hi - lo) / ERROR_RATIO[15]


def test_colour_edge_of_equal_luminance_is_found():
    red, green = np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.5 * 0.2127 / 0.7152, 0.0])
    exact, img = half_plane(8, 1, 1, 0.3)
    rgb = img[..., None] * red + (1 - img[..., None]) * green
    ref = exact[..., None] * red + (1 - exact[..., None]) * green
    assert np.abs(mlaa(rgb) - ref).mean() * ERROR_RATIO[8] < np.abs(rgb - ref).mean()


# -- analytic blend weights of one Z pattern -------------------------------------------------

def z_pattern():
    """A step edge: 1 above, 0 below the boundary between rows 1 and 2 along columns 2..9
    (n = 8), one row lower to the left and one row higher to the right: a Z whose
    reconstructed line runs from (2, -½) to (10, +½) (offsets towards row 1)."""
    img = np.zeros((4, 12))
    img[:3, :2] = 1
    img[:2, 2:10] = 1
    img[:1, 10:] = 1
    return img


def test_z_pattern_weights_are_the_areas_under_the_line():
    img = z_pattern()
    weights = blend_weights(*detect_edges(img, 0.1))
    c = np.arange(2, 10)
    height = -0.5 + (c + 0.5 - 2) / 8  # the line at each pixel's centre = its mean height
    below = np.where(height < 0, -height, 0.0)  # row 2 takes this much of row 1
    above = np.where(height > 0, height, 0.0)  # row 1 takes this much of row 2
    np.testing.assert_allclose(weights[2, c, 1], below, atol=1e-12)
    np.testing.assert_allclose(weights[1, c, 0], above, atol=1e-12)
    out = mlaa(img)
    np.testing.assert_allclose(out[2, c], below, atol=1e-12)
    np.testing.assert_allclose(out[1, c], 1 - above, atol=1e-12)


def test_run_reaching_the_border_is_an_l_from_its_other_end():
    # Boundary between rows 1 and 2 along columns 0..5 (from the left border), one row higher
    # from column 6 on: a step at the run's right end only. The line runs from (6, +½) to
    # the run's middle (3, 0); the half at the border is not blended.
    img = np.zeros((4, 10))
    img[:2, :6] = 1
    img[:1, 6:] = 1
    weights = blend_weights(*detect_edges(img, 0.1))
    c = np.arange(6)
    expected = np.where(c >= 3, 0.5 * (c + 0.5 - 3) / 3, 0.0)
    np.testing.assert_allclose(weights[1, :6, 0], expected, atol=1e-12)
    assert not weights[2, :6].any()


def test_result_is_symmetric_under_flips_and_transposition():
    rng = np.random.default_rng(1)
    img = (rng.random((24, 24)) > 0.6).astype(float)
    img = np.kron(img, np.ones((3, 2)))[:40, :40] * 3.0
    out = mlaa(img)
    np.testing.assert_allclose(mlaa(img.T), out.T, atol=1e-12)
    np.testing.assert_allclose(mlaa(img[::-1]), out[::-1], atol=1e-12)
    np.testing.assert_allclose(mlaa(img[:, ::-1]), out[:, ::-1], atol=1e-12)


def test_max_search_limits_how_far_a_pixel_sees():
    # A Z run of length 40: with max_search 5 only pixels within 5 of an end are blended.
    img = np.zeros((4, 44))
    img[:3, :2], img[:2, 2:42], img[:1, 42:] = 1, 1, 1
    far = blend_weights(*detect_edges(img, 0.1), max_search=64)
    near = blend_weights(*detect_edges(img, 0.1), max_search=5)
    blended = (near[1:3, 2:42] > 0).any(axis=(0, 2))
    np.testing.assert_array_equal(np.flatnonzero(blended), list(range(6)) + list(range(34, 40)))
    assert (far[1:3, 2:42] > 0).any(axis=(0, 2)).all()


# -- what must not change ---------------------------------------------------------------------

def next_to_edges(img):
    """Pixels on either side of an edge found by detect_edges."""
    h, v = detect_edges(img, 0.1)
    near = np.zeros(img.shape[:2], bool)
    near[:-1] |= h
    near[1:] |= h
    near[:, :-1] |= v
    near[:, 1:] |= v
    return near


@pytest.mark.parametrize("shape", [(16, 16), (16, 20, 3), (9, 7, 4)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_constant_and_smooth_gradient_unchanged(shape, dtype):
    const = np.full(shape, 0.37, dtype)
    out = mlaa(const)
    assert out.dtype == dtype and out.shape == shape
    np.testing.assert_array_equal(out, const)
    y, x = np.mgrid[0:shape[0], 0:shape[1]]
    ramp = (0.5 * x / shape[1] + 0.3 * y / shape[0]).astype(dtype)  # steps < 0.1
    ramp = np.broadcast_to(ramp.reshape(ramp.shape + (1,) * (len(shape) - 2)), shape).copy()
    assert not any(e.any() for e in detect_edges(ramp, 0.1))
    np.testing.assert_array_equal(mlaa(ramp), ramp)


def test_only_pixels_next_to_edges_change():
    rng = np.random.default_rng(2)
    img = np.stack([half_plane(deg, 1, 1, 0.3, res=48)[1] for deg in (10, 50, 80)], -1) * 4.0
    img += rng.random(img.shape) * 0.01
    out = mlaa(img)
    changed = (out != img).any(axis=-1)
    assert changed.any() and not (changed & ~next_to_edges(img)).any()


def test_result_is_a_convex_combination_of_neighbours():
    # In binary noise some pixels have edges on several sides whose weights add up to > 1
    # (without the rescaling 8 of 200 such 64² images leave [0, 1], by up to 0.125).
    rng = np.random.default_rng(5)
    for _ in range(100):
        out = mlaa((rng.random((64, 64)) < rng.random()).astype(float))
        assert out.min() >= 0 and out.max() <= 1


def test_isolated_pixel_and_pixel_aligned_rectangle_are_kept():
    # Runs of length 1 and sides longer than one pixel are not steps (module doc).
    img = np.zeros((20, 20))
    img[4, 4] = 10.0
    img[10:13, 8:15] = 1.0
    np.testing.assert_array_equal(mlaa(img), img)


def test_edges_are_marked_on_x_over_1_plus_x():
    img = np.array([[0.0, 0.05, 0.2], [0.0, 10.0, 11.0]])
    h, v = detect_edges(img, 0.1)
    assert h.shape == (1, 3) and v.shape == (2, 2)
    # x/(1+x): 0, .048, .167 / 0, .909, .917
    np.testing.assert_array_equal(h, [[False, True, True]])
    np.testing.assert_array_equal(v, [[False, True], [True, False]])


def test_tiny_images():
    for shape in [(1, 1), (1, 9), (9, 1), (2, 2, 3), (0, 4), (3, 3, 0)]:
        img = np.random.default_rng(3).random(shape)
        out = mlaa(img)
        assert out.shape == shape and np.isfinite(out).all()


def test_run_time():
    img = np.kron((np.random.default_rng(4).random((32, 32, 3)) > 0.5) * 1.0,
                  np.ones((8, 8, 1))).astype(np.float32)
    mlaa(img)
    t = time.perf_counter()
    mlaa(img)
    assert time.perf_counter() - t < 1.0  # 256²: measured 0.02-0.03 s on 2 shared cores


# -- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize("image, threshold, max_search, match", [
    (np.full((4, 4), np.nan), 0.1, 32, r"image: 16 NaN and 0 infinite"),
    (np.array([[0.0, np.inf], [0.0, 0.0]]), 0.1, 32, r"image: 0 NaN and 1 infinite.*\(0, 1\)"),
    (np.zeros(5), 0.1, 32, r"image: expected a \(H, W\) or \(H, W, C\) array, got shape \(5,\)"),
    (np.zeros((2, 2, 2, 2)), 0.1, 32, r"image: .*shape \(2, 2, 2, 2\)"),
    (np.zeros((4, 4), np.uint8), 0.1, 32, r"image: expected a floating-point array.*uint8"),
    (np.zeros((4, 4)), 0.0, 32, r"threshold: expected a finite number > 0.*got 0.0"),
    (np.zeros((4, 4)), -1, 32, r"threshold: .*got -1"),
    (np.zeros((4, 4)), float("nan"), 32, r"threshold: .*got nan"),
    (np.zeros((4, 4)), float("inf"), 32, r"threshold: .*got inf"),
    (np.zeros((4, 4)), "0.1", 32, r"threshold: .*got '0.1'"),
    (np.zeros((4, 4)), 0.1, 0, r"max_search: expected an integer >= 1.*got 0"),
    (np.zeros((4, 4)), 0.1, 2.5, r"max_search: .*got 2.5"),
    (np.zeros((4, 4)), 0.1, True, r"max_search: .*got True"),
])
def test_bad_input_names_the_problem(image, threshold, max_search, match):
    with pytest.raises(ValueError, match=match):
        mlaa(image, threshold, max_search)


def test_detect_edges_validates_too():
    with pytest.raises(ValueError, match="image: 1 NaN"):
        detect_edges(np.array([[0.0, np.nan]]), 0.1)
    with pytest.raises(ValueError, match="threshold"):
        detect_edges(np.zeros((2, 2)), -0.5)


# -- rendered frames --------------------------------------------------------------------------

# Measured at 64², 64-spp reference: edge error (x/(1+x)) after/before MLAA 0.87 (envmap),
# 0.89 (point_spot_directional); FLIP 0.91 and 0.86. The Cornell box is not used: its
# silhouettes are pixel-aligned or at 45° (the room's corners), where MLAA has nothing to
# reconstruct, and its edge error moves by ~1% at 64² (-6% at 128², benchmarks/mlaa.py).
@pytest.mark.parametrize("name", ["envmap", "point_spot_directional"])
def test_rendered_frame_closer_to_many_sample_reference(name):
    bench = _benchmark_module()
    img, ref = bench.render_pair(ROOT / "scenes" / f"{name}.xml", 64, 64)
    assert_nontrivial(ref, f"{name}'s 64-spp reference", min_lit=ref[..., 0].size // 2)
    out = mlaa(img)
    mask = bench.edge_pixels(ref)
    assert mask.sum() > 200
    (t0, l0), (t1, l1) = bench.edge_errors(img, ref, mask), bench.edge_errors(out, ref, mask)
    assert t1 < 0.93 * t0 and l1 < 0.93 * l0
    assert bench.flip_error(out, ref) < 0.95 * bench.flip_error(img, ref)


# -- command line -----------------------------------------------------------------------------

def test_cli_render_with_mlaa(tmp_path):
    scene = str(ROOT / "scenes" / "cornell_box.xml")
    args = ["render", scene, "-D", "res=32", "--spp", "1", "--stats"]  # 1 spp: deterministic
    assert cli.main(args + ["-o", str(tmp_path / "x.exr"), "--mlaa", "--png"]) == 0
    assert cli.main(args + ["-o", str(tmp_path / "plain.exr")]) == 0
    assert (tmp_path / "x.exr").is_file() and (tmp_path / "x.png").is_file()
    with_mlaa = mi.Bitmap(str(tmp_path / "x.exr"))
    plain = mi.Bitmap(str(tmp_path / "plain.exr"))
    names = [f.name for f in with_mlaa.struct_()]
    assert names == [f.name for f in plain.struct_()] == ["R", "G", "B", "cut_size",
                                                          "shadow_rays"]
    a, b = np.array(with_mlaa), np.array(plain)
    assert_nontrivial(b, "the image without MLAA")
    np.testing.assert_array_equal(a[..., 3:], b[..., 3:])  # statistics channels untouched
    np.testing.assert_allclose(a[..., :3], mlaa(b[..., :3]), rtol=1e-6, atol=1e-7)
    changed = (a[..., :3] != b[..., :3]).any(axis=-1)
    assert changed.any() and not (changed & ~next_to_edges(b[..., :3])).any()


def test_cli_mlaa_threshold_is_validated_before_rendering(tmp_path, capsys):
    scene = str(ROOT / "scenes" / "cornell_box.xml")
    for bad in ("-1", "0", "nan", "inf", "x"):
        with pytest.raises(SystemExit) as e:
            cli.main(["render", scene, "-o", str(tmp_path / "x.exr"), "--mlaa-threshold", bad])
        assert e.value.code == 2 and "--mlaa-threshold" in capsys.readouterr().err
    assert not (tmp_path / "x.exr").exists()

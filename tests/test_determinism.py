"""Renders do not depend on Dr.Jit's thread count: the frames of the crowd pipeline (thesis
ch. 2) that Dask workers render with ``dr.set_thread_count(1)`` must equal, bit for bit, those of
a serial run with 2 threads (crowd.animate; tests/test_animate.py compares whole animations).

Dr.Jit's LLVM backend runs a kernel launch either on nanothread's pool, whose threads flush
subnormal floats to zero (FTZ/DAZ), or, when the launch is a single block (every launch with
one thread; a launch of one SIMD packet, 16 lanes with AVX-512, otherwise), inline on the
calling thread, which keeps IEEE subnormals (measured on the 2-core x86-64 machine). Code
that takes a decision on a subnormal value therefore gives one answer per thread count. The
case found: ``box_cos_bound`` (thesis ch. 3–4.1 "Bounding the cosine") of a flat cluster seen
from a shading point inside it, about an axis with a cos(π/2) = 6e-17 residue, squares a
~1e-20 coordinate; it returned 0.27 with subnormals and 1 without, the heap of that pixel's
cut ordered itself differently, and the clamped VPL sum, the cut size and the shadow-ray
count differed.

Each check runs in two fresh processes, one per thread count (the count is fixed when the
first kernel runs), and compares what they computed.
"""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

TESTS = pathlib.Path(__file__).resolve().parent
REPO = TESTS.parent
#: a frame whose indirect layer, cut sizes and shadow rays differed between 1 and 2 threads
FRAME = dict(frames=1, width=96, height=72, agents=4, area_samples=256, env_samples=256,
             vpls=64, feelers=4, seed=7)
COUNTS = ("vpls_static", "vpls_dynamic", "mean_cut_size", "shadow_rays_per_pixel")
#: axis residue that 90° rotations leave in float: cos(π/2) in double precision
RESIDUE = 6.123234e-17


def flat_boxes(n: int = 1 << 16, seed: int = 3):
    """Axes along ±x, ±y or ±z with a residue on another component, and boxes flat along the
    axis (lights on the receiver's plane) around or near the origin (the shading point)."""
    rng = np.random.default_rng(seed)
    rows = np.arange(n)
    k = rng.integers(0, 3, n)
    axis = np.zeros((n, 3), np.float32)
    axis[rows, k] = rng.choice([-1.0, 1.0], n)
    axis[rows, (k + 1) % 3] = np.float32(RESIDUE) * rng.choice([-3.0, -1.0, 1.0, 3.0], n)
    centre = rng.normal(size=(n, 3)) * rng.choice([1e-3, 0.1, 1.0], (n, 1))
    extent = np.abs(rng.normal(size=(n, 3))) * 0.1
    centre[rows, k] = 0.0
    extent[rows, k] = 0.0
    return axis, (centre - extent).astype(np.float32), (centre + extent).astype(np.float32)


def worker(threads: int, out: str) -> None:
    """Run in a fresh process: the subnormal mode of a large launch, ``box_cos_bound`` of
    :func:`flat_boxes` and a crowd frame with clamped VPLs, saved to ``out``."""
    import drjit as dr

    import lightcuts  # noqa: F401  (LLVM and variant first)

    dr.set_thread_count(threads)
    import mitsuba as mi

    from crowd.config import CrowdConfig
    from crowd.frame import FrameRenderer
    from lightcuts.tree.geometric_bound import box_cos_bound

    axis, lo, hi = flat_boxes()
    vec = lambda a: mi.Vector3f(*(mi.Float(a[:, i]) for i in range(3)))
    cos = box_cos_bound(vec(axis), vec(lo), vec(hi))
    # Evaluated in the same launch: 2^-70 squared is subnormal, 0 when flushed.
    probe = dr.opaque(mi.Float, 2.0 ** -70, len(axis)) ** 2
    dr.eval(cos, probe)
    res = FrameRenderer(CrowdConfig(**FRAME)).render(0)
    counts = {k: float(res.stats[k]) for k in COUNTS}
    np.savez(out, cos=np.array(cos), flushes=np.array(probe)[0] == 0, rgb=res.rgb,
             counts=json.dumps(counts), **{f"layer_{k}": v for k, v in res.layers.items()})


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The worker's results with 1 and 2 Dr.Jit threads."""
    out = {}
    for threads in (1, 2):
        path = tmp_path_factory.mktemp("determinism") / f"threads{threads}.npz"
        code = (f"import sys; sys.path.insert(0, {str(TESTS)!r}); import test_determinism; "
                f"test_determinism.worker({threads}, {str(path)!r})")
        proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[threads] = dict(np.load(path))
    if out[1]["flushes"] == out[2]["flushes"]:
        pytest.skip("both thread counts ran in the same subnormal mode here: nothing to compare")
    return out


def test_box_cos_bound_is_the_same_with_and_without_flush_to_zero(runs):
    axis, lo, hi = flat_boxes()
    contains_origin = np.all((lo <= 0) & (hi >= 0), axis=1)
    assert contains_origin.sum() > 1000
    for threads, run in runs.items():
        # The documented value: 1 when the box contains the origin.
        wrong = run["cos"][contains_origin] != 1.0
        assert not wrong.any(), (f"{threads} thread(s): {wrong.sum()} boxes containing the "
                                 f"origin get {run['cos'][contains_origin][wrong][:4]}, not 1")
    assert runs[1]["cos"].tobytes() == runs[2]["cos"].tobytes()


def test_crowd_frame_is_bit_identical_for_1_and_2_threads(runs):
    a, b = runs[1], runs[2]
    from scenes import assert_nontrivial  # here: the workers import this module before lightcuts
    assert_nontrivial(a["rgb"], "the 1-thread frame")
    images = [k for k in a if k == "rgb" or k.startswith("layer_")]
    differing = {k: int(np.sum(a[k] != b[k])) for k in images}
    assert not any(differing.values()), f"values that differ, by layer: {differing}"
    assert json.loads(str(a["counts"])) == json.loads(str(b["counts"]))

"""MLAA (lightcuts/image/mlaa.py) on rendered frames: error against a many-sample reference without
and with MLAA, and MLAA's run time.

    .venv/bin/python benchmarks/mlaa.py                      # Cornell box 128², 64-spp reference
    .venv/bin/python benchmarks/mlaa.py --scenes all --res 256
    .venv/bin/python benchmarks/mlaa.py --res 32 --ref-spp 4 --time-sizes 64 --repeats 1  # smoke

Per scene, two renders with the scene's own integrator (lightcuts, 2%) and the box filter:

* the **aliased frame**: one sample at every pixel centre (Mitsuba's ``stratified`` sampler
  without jitter at 1 spp). That is the image MLAA is made for; a jittered or independent
  1-spp frame also has per-pixel noise, which is not aliasing and which MLAA cannot remove;
* the **reference**: a jittered stratified sampler with ``--ref-spp`` samples (a square), i.e.
  each pixel's area average, which is what antialiasing approximates.

Reported, for the aliased frame and for MLAA applied to it: the mean absolute error on edge
pixels (where some channel of the reference's ``x/(1+x)`` differs from a 4-neighbour by more
than ``EDGE_CONTRAST``), on ``x/(1+x)``-mapped RGB (so that a visible lamp of radiance 17 does
not outweigh every other edge) and on linear RGB; and mean FLIP (HDR, ``flip-evaluator`` as in
``lightcuts/tools/compare.py``) over the whole frame. Then MLAA's wall time, the median of
``--repeats`` runs, on the first scene's aliased frame tiled to each of ``--time-sizes`` (the
same edge density as the rendered frame).
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import statistics
import time

import lightcuts
import mitsuba as mi
import numpy as np

from lightcuts.tools.compare import flip_error
from lightcuts.image.mlaa import mlaa

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = ("cornell_box", "envmap", "many_lights", "point_spot_directional", "textured_light")
EDGE_CONTRAST = 0.05


def sensor_like(scene, spp: int, jitter: bool):
    """The scene's perspective camera and film with a stratified sampler of ``spp`` samples
    (a square); without jitter at 1 spp it samples every pixel centre."""
    s = scene.sensors()[0]
    p = mi.traverse(s)
    size = s.film().crop_size()
    return lightcuts.load_dict({
        "type": "perspective", "fov_axis": "x", "fov": float(p["x_fov"][0]),
        "near_clip": float(p["near_clip"]), "far_clip": float(p["far_clip"]),
        "to_world": mi.ScalarTransform4f(s.world_transform().matrix.numpy()[..., 0]),
        "sampler": {"type": "stratified", "sample_count": spp, "jitter": jitter},
        "film": {"type": "hdrfilm", "width": int(size[0]), "height": int(size[1]),
                 "rfilter": {"type": "box"}}})


def render_pair(scene_path, res: int, ref_spp: int):
    """(aliased frame, reference) RGB of a scene file at ``res``² (see the module doc)."""
    scene = lightcuts.load_file(str(scene_path), res=res)
    frames = [np.array(lightcuts.render(scene, sensor=sensor_like(scene, spp, jitter)),
                       np.float32)[..., :3] for spp, jitter in ((1, False), (ref_spp, True))]
    return frames[0], frames[1]


def tonemap(img):
    return img / (1 + np.abs(img))


def edge_pixels(ref):
    """Pixels where some channel of ``x/(1+x)`` of ``ref`` differs from a 4-neighbour by more
    than EDGE_CONTRAST."""
    t = tonemap(ref)
    mask = np.zeros(ref.shape[:2], bool)
    rows = (np.abs(t[1:] - t[:-1]) > EDGE_CONTRAST).any(axis=-1)
    cols = (np.abs(t[:, 1:] - t[:, :-1]) > EDGE_CONTRAST).any(axis=-1)
    mask[1:] |= rows
    mask[:-1] |= rows
    mask[:, 1:] |= cols
    mask[:, :-1] |= cols
    return mask


def edge_errors(img, ref, mask):
    """(mean |Δ x/(1+x)|, mean |Δ x|) over the pixels of ``mask``."""
    return (float(np.abs(tonemap(img) - tonemap(ref))[mask].mean()),
            float(np.abs(img - ref)[mask].mean()))


def median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def tiled(img, size: int):
    reps = (math.ceil(size / img.shape[0]), math.ceil(size / img.shape[1]), 1)
    return np.ascontiguousarray(np.tile(img, reps)[:size, :size])


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="cornell_box",
                    help="comma-separated names in scenes/ (without .xml), or 'all' (shipped)")
    ap.add_argument("--res", type=int, default=128, help="frame width and height")
    ap.add_argument("--ref-spp", type=int, default=64, help="reference samples (a square)")
    ap.add_argument("--threshold", type=float, default=0.1, help="MLAA edge threshold")
    ap.add_argument("--time-sizes", type=int, nargs="*", default=[256, 1024])
    ap.add_argument("--repeats", type=int, default=5, help="timed MLAA runs per size")
    args = ap.parse_args(argv)
    if args.res < 2:
        ap.error(f"--res must be >= 2, got {args.res}")
    if args.ref_spp < 1 or math.isqrt(args.ref_spp) ** 2 != args.ref_spp:
        ap.error(f"--ref-spp must be a square >= 1 (stratified sampler), got {args.ref_spp}")
    if args.repeats < 1 or any(s < 1 for s in args.time_sizes):
        ap.error("--repeats and --time-sizes must be >= 1")
    args.scenes = list(SHIPPED) if args.scenes == "all" else args.scenes.split(",")
    for name in args.scenes:
        if not (ROOT / "scenes" / f"{name}.xml").is_file():
            ap.error(f"--scenes: no scenes/{name}.xml")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    print(f"MLAA threshold {args.threshold}; aliased: 1 sample at each pixel centre; "
          f"reference: {args.ref_spp} spp stratified; load average "
          f"{os.getloadavg()[0]:.2f}")
    header = (f"{'scene':<24} {'res':>5} {'edge px':>8} {'edge err x/(1+x)':>19} "
              f"{'edge err linear':>19} {'FLIP':>17} {'MLAA s':>7}")
    print(header)
    print("-" * len(header))
    first = None
    for name in args.scenes:
        al, ref = render_pair(ROOT / "scenes" / f"{name}.xml", args.res, args.ref_spp)
        first = al if first is None else first
        seconds = median_seconds(lambda: mlaa(al, args.threshold), args.repeats)
        out = mlaa(al, args.threshold)
        mask = edge_pixels(ref)
        (t0, l0), (t1, l1) = edge_errors(al, ref, mask), edge_errors(out, ref, mask)
        f0, f1 = flip_error(al, ref), flip_error(out, ref)
        print(f"{name:<24} {args.res:>5} {int(mask.sum()):>8} {t0:>8.5f} → {t1:<8.5f} "
              f"{l0:>8.5f} → {l1:<8.5f} {f0:>7.4f} → {f1:<7.4f} {seconds:>7.3f}")
    print(f"\nMLAA run time on the {args.scenes[0]} frame tiled (median of {args.repeats}):")
    for size in args.time_sizes:
        img = tiled(first, size)
        seconds = median_seconds(lambda: mlaa(img, args.threshold), args.repeats)
        print(f"  {size}x{size}: {seconds:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Multidimensional lightcuts: cost and error against the number of gather points per pixel.

    .venv/bin/python benchmarks/multidim.py [--scenes cornell_box,…] [--res 32]
                                            [--gather 1,4,16,64] [--criterion rms]
                                            [--threshold 0.02] [--repeats 3] [--ref-spp 1024]
                                            [--time-only]

For each shipped scene (and the GI Cornell box: 2,000 light paths to ``vpl_max_depth`` 5,
4,096 area-light points, clamp 0.01) and each gather-point count G (``lightcuts`` at 1 spp with
``gather_points=G``: one cut per pixel over G gather points; G = 1 is the plain 1-spp cut),
one markdown row: shadow rays per pixel and render CPU time (median of ``--repeats``; process
time, so other load on the machine counts less), both also as a ratio to G = 1; the error
against ``linear`` over the same gather points (``linear`` at G spp samples the very same
camera positions: the pixel's average of the exact sums) as the share of lit pixels within
2 × threshold (lit: every pixel > 0; and, as the tests count them, pixels brighter than 1%
of the image's mean, which leaves out the deep penumbra where a cut stops at ``max_cut``)
and the mean relative error; and the relMSE against a high-spp ``path``
reference (``max_depth=2``: emission and direct light, what the light set holds; 7 for the GI
box, whose VPLs carry up to five bounces), beside
linear's own (the floor that camera sampling leaves at G samples). ``--time-only``: rays
and CPU time alone, the G values interleaved in each repeat (load drifts hit all alike), and
CPU µs per shadow ray — the cost table at a resolution where the 1-spp cut's fixed cost (its
light trees, rebuilt per render) no longer hides its per-ray cost (128²). ``--tiny`` is the
smoke test's size.
"""
from __future__ import annotations

import argparse
import pathlib
import statistics
import time

import mitsuba as mi
import numpy as np

import lightcuts
from lightcuts.tools.compare import luminance, rel_mse

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: row name: (scene file, light-set parameters of lightcuts and linear, path's max_depth)
SCENES = {
    "cornell_box": ("scenes/cornell_box.xml", {}, 2),
    "many_lights": ("scenes/many_lights.xml", {}, 2),
    "many_lamps": ("scenes/stress/many_lamps.xml", {}, 2),
    "glossy_plates": ("scenes/glossy_plates.xml", {}, 2),
    "cornell_box_gi": ("scenes/cornell_box.xml",
                       {"vpls": 2000, "vpl_max_depth": 5, "area_samples": 4096}, 7),
}


def render(scene, integrator: dict, spp: int, seed: int = 0):
    integ = lightcuts.load_dict(integrator)
    t = time.process_time()
    img = np.array(lightcuts.render(scene, integrator=integ, spp=spp, seed=seed))
    return img, time.process_time() - t, integ


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help=f"of {', '.join(SCENES)}")
    ap.add_argument("--res", type=int, default=32)
    ap.add_argument("--gather", default="1,4,16,64")
    ap.add_argument("--threshold", type=float, default=0.02)
    ap.add_argument("--criterion", default="rms")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--time-only", action="store_true", help="rays and CPU time only")
    ap.add_argument("--tiny", action="store_true", help="smoke-test size")
    args = ap.parse_args()
    if args.tiny:
        args.scenes, args.res, args.gather = "cornell_box", 8, "1,4"
        args.repeats, args.ref_spp = 1, 16
    t = args.threshold
    unknown = [n for n in args.scenes.split(",") if n not in SCENES]
    if unknown:
        ap.error(f"--scenes: unknown {', '.join(unknown)}; allowed: {', '.join(SCENES)}")
    if args.time_only:
        return time_only(args)
    print(f"res {args.res}², 1 spp, threshold {t}, criterion {args.criterion}; CPU s: median "
          f"of {args.repeats} (process time); path reference {args.ref_spp} spp")
    print("| scene | G | rays/px | × G=1 | CPU s | × G=1 | within 2t of linear | "
          "same, pixels > 1% of the mean | mean rel. err. | relMSE vs path | "
          "linear's relMSE vs path |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenes.split(","):
        path, lights, depth = SCENES[name]
        scene = lightcuts.load_file(str(ROOT / path), res=args.res, spp=1)
        ref, _, _ = render(scene, {"type": "path", "max_depth": depth}, args.ref_spp, seed=7)
        base = None
        for g in (int(v) for v in args.gather.split(",")):
            params = {"type": "lightcuts", "threshold": t, "criterion": args.criterion,
                      "gather_points": g, "stats": True, **lights}
            runs = [render(scene, params, 1) for _ in range(args.repeats)]
            img, _, integ = runs[0]
            cpu = statistics.median(r[1] for r in runs)
            rays = integ.stats["mean_shadow_rays"]
            lin, _, _ = render(scene, {"type": "linear", **lights}, g)
            y, r = luminance(img), luminance(lin)
            lit = r > 0
            rel = np.abs(y - r)[lit] / r[lit]
            bright = r[lit] > 0.01 * r.mean()
            if base is None:
                base = (rays, cpu)
            print(f"| {name} | {g} | {rays:.1f} | {rays / base[0]:.2f} | {cpu:.2f} | "
                  f"{cpu / base[1]:.2f} | {100 * np.mean(rel <= 2 * t):.2f}% | "
                  f"{100 * np.mean(rel[bright] <= 2 * t):.2f}% | {rel.mean():.4f} | "
                  f"{rel_mse(img, ref):.3e} | {rel_mse(lin, ref):.3e} |", flush=True)


def time_only(args):
    gathers = [int(v) for v in args.gather.split(",")]
    print(f"res {args.res}², 1 spp, threshold {args.threshold}, criterion {args.criterion}; CPU "
          f"s: median of {args.repeats} (process time, G values interleaved)")
    print("| scene | G | rays/px | × G=1 | CPU s | × G=1 | CPU µs per ray |")
    print("|---|---|---|---|---|---|---|")
    for name in args.scenes.split(","):
        path, lights, _ = SCENES[name]
        scene = lightcuts.load_file(str(ROOT / path), res=args.res, spp=1)
        cpu, rays = {g: [] for g in gathers}, {}
        for _ in range(args.repeats):
            for g in gathers:
                params = {"type": "lightcuts", "threshold": args.threshold,
                          "criterion": args.criterion, "gather_points": g, **lights}
                _, seconds, integ = render(scene, params, 1)
                cpu[g].append(seconds)
                rays[g] = integ.stats["mean_shadow_rays"]
        g1 = gathers[0]
        base = statistics.median(cpu[g1])
        for g in gathers:
            c = statistics.median(cpu[g])
            print(f"| {name} | {g} | {rays[g]:.1f} | {rays[g] / rays[g1]:.2f} | "
                  f"{c:.3f} | {c / base:.2f} | {1e6 * c / (rays[g] * args.res ** 2):.3f} |",
                  flush=True)


if __name__ == "__main__":
    main()

"""Accuracy and cost of lightcuts' stopping criteria on indirect light (VPLs) and on direct light
(issue: Lightcuts error criterion with VPLs; docs/refinement.md).

    .venv/bin/python benchmarks/gi_accuracy.py [--res 64] [--vpls 4000]
    .venv/bin/python benchmarks/gi_accuracy.py --res 8 --vpls 100 --thresholds 0.02 \\
        --representatives random --atten none --direct cornell_box     # smoke run, seconds

GI part: the Cornell box (``scenes/cornell_box.xml``), indirect light only, ``--vpls`` light
paths; ``linear`` and ``lightcuts`` render the very same light set (``use_lights``). Per
attenuation, criterion, representative and threshold (``map``: a per-pixel threshold ramp
from 1% at the left to 6% at the right, set with ``set_threshold_map``): the mean relative
error against linear over the lit pixels (luminance, pixels above 1% of the mean), the
fraction within 2 × the pixel's threshold, the 99th percentile, shadow rays and cut size per
pixel and the warm render time. The issue's criterion — 99% within 2·t, mean below t —
is checked in the ``ok`` column (errors in units of the pixel's threshold for ``map``).

Direct part: the shipped direct-light scenes at ``--direct-res``, lightcuts at 2% with each
criterion against linear: shadow rays per pixel and the same error figures (with no VPLs
both criteria must give the same image and cost).

Cluster part (why the per-cluster rule fails on GI): at ``--cluster-points`` shading points
of the Cornell box, the cut of Walter et al.'s rule at 2% replayed in numpy
(tests/test_gi_accuracy.py's plain implementation) for the VPLs and for the area light; per
final cluster its actual error |estimate − exact subtree sum| against its bound: clusters per
point, how many have a bound above 0.3 × t·L, the mean and RMS error/bound ratio.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np

import lightcuts
from lightcuts.cut.refine import CRITERIA
from lightcuts.tree.forest import INVALID, LightForest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from test_gi_accuracy import heapq_refine, node_estimates, per_point_tables, \
    shading_points  # noqa: E402  (the tests' plain refinement)
ATTENUATIONS = {"none": {}, "a0.5c4": {"atten_a": 0.5, "atten_c": 4.0}}
MAP_RANGE = (0.01, 0.06)


def luminance(img):
    return img[..., :3] @ np.array([0.212671, 0.715160, 0.072169])


def errors(img, ref, thresholds):
    """Relative luminance errors over the lit pixels, and those pixels' thresholds."""
    a, b = luminance(img), luminance(ref)
    lit = b > 0.01 * b.mean()
    return np.abs(a - b)[lit] / b[lit], np.broadcast_to(thresholds, b.shape)[lit]


def ramp(res):
    """Per-pixel thresholds from MAP_RANGE[0] (left column) to MAP_RANGE[1] (right)."""
    row = np.linspace(*MAP_RANGE, res, dtype=np.float32)
    return np.tile(row, (res, 1))


def timed(scene, integ):
    lightcuts.render(scene, integrator=integ)  # warm-up: kernel compilation
    t0 = time.perf_counter()
    img = np.array(lightcuts.render(scene, integrator=integ))
    return img, time.perf_counter() - t0


def row(label, img, ref, thresholds, integ, seconds):
    rel, t = errors(img, ref, thresholds)
    scaled = rel / np.maximum(t, 1e-12)
    within = float((rel <= 2 * t).mean()) if rel.size else 1.0
    mean_ok = rel.mean() < t.mean() if np.ndim(thresholds) == 0 else scaled.mean() < 1.0
    ok = "yes" if within >= 0.99 and mean_ok else "NO"
    return (f"{label} {rel.mean():8.4f} {within:7.3f} {np.percentile(rel, 99):7.4f} "
            f"{scaled.mean():7.3f} {integ.stats['mean_shadow_rays']:8.1f} "
            f"{integ.stats['mean_cut_size']:7.1f} {seconds:7.2f}  {ok}")


HEADER = (f"{'mean':>8s} {'in 2t':>7s} {'p99':>7s} {'mean/t':>7s} {'rays/px':>8s} "
          f"{'cut':>7s} {'s':>7s}  ok")


def gi(args):
    scene = lightcuts.load_file(str(ROOT / "scenes" / "cornell_box.xml"), res=args.res, spp=1)
    common = {"vpls": args.vpls, "indirect_only": True, "clamp": args.clamp, "seed": args.seed}
    print(f"GI: Cornell box {args.res}², 1 spp, {args.vpls} light paths (seed {args.seed}), "
          f"indirect only, clamp {args.clamp}")
    for atten in args.atten:
        lin = lightcuts.load_dict({"type": "linear", "stats": True, **common,
                                   **ATTENUATIONS[atten]})
        lights = lin.light_set(scene)
        ref, seconds = timed(scene, lin)
        print(f"\nattenuation {atten}: {len(lights)} VPLs; linear "
              f"{lin.stats['mean_shadow_rays']:.0f} rays/px, {seconds:.2f} s")
        print(f"{'criterion':9s} {'representative':14s} {'t':>5s} " + HEADER)
        for crit in args.criteria:
            for rep in args.representatives:
                for t in args.thresholds:
                    lc = lightcuts.load_dict({"type": "lightcuts", "stats": True, **common,
                                              **ATTENUATIONS[atten], "criterion": crit,
                                              "representative": rep,
                                              "threshold": 0.02 if t == "map" else float(t)})
                    lc.use_lights(scene, lights)
                    thresholds = ramp(args.res) if t == "map" else float(t)
                    if t == "map":
                        lc.set_threshold_map(thresholds)
                    img, seconds = timed(scene, lc)
                    print(row(f"{crit:9s} {rep:14s} {t:>5s}", img, ref, thresholds, lc, seconds),
                          flush=True)


def direct(args):
    print(f"\nDirect light: {args.direct_res}², 1 spp, lightcuts at 2% against linear")
    print(f"{'scene':24s} {'criterion':9s} " + HEADER)
    for name in args.direct:
        scene = lightcuts.load_file(str(ROOT / "scenes" / f"{name}.xml"), res=args.direct_res,
                                    spp=1)
        ref, _ = timed(scene, lightcuts.load_dict({"type": "linear"}))
        for crit in args.criteria:
            lc = lightcuts.load_dict({"type": "lightcuts", "stats": True, "threshold": 0.02,
                                      "criterion": crit})
            img, seconds = timed(scene, lc)
            print(row(f"{name:24s} {crit:9s}", img, ref, 0.02, lc, seconds), flush=True)


def subtree_sums(forest, est):
    """Each node's exact contribution: the sum of its leaves' (children precede parents)."""
    exact = est.copy()
    other, shared = forest.columns["other"], forest.columns["shared"]
    for node in np.flatnonzero(other != INVALID):
        exact[node] = exact[shared[node]] + exact[other[node]]
    return exact


def cluster_errors(args):
    print(f"\nClusters of the per-cluster rule's cut at 2%, {args.cluster_points} shading "
          "points of the Cornell box (random representatives)")
    print(f"{'lights':28s} {'clusters':>8s} {'b>0.3tL':>8s} {'|err|/b':>8s} {'rms':>8s}")
    scene = lightcuts.load_file(str(ROOT / "scenes" / "cornell_box.xml"), res=args.res, spp=1)
    configs = (("VPLs (indirect only)", {"vpls": args.vpls, "indirect_only": True}),
               ("area light, 4096 lights", {"area_samples": 4096}))
    for label, params in configs:
        lights = lightcuts.load_dict({"type": "linear", **params}).light_set(scene)
        forest = LightForest(lights, "random")
        bounds, mgv = per_point_tables(scene, forest, lights,
                                       shading_points(scene, args.cluster_points),
                                       args.cluster_points)
        ratios, counts, big = [], [], []
        for b, unit in zip(bounds, mgv):
            est = node_estimates(forest, unit)
            exact = subtree_sums(forest, est)
            L = exact[forest.roots[0]]
            if not L > 0:
                continue
            _, cut = heapq_refine(forest, b, est, 0.02, "max", 1000)
            cut = np.array(cut, np.int64)
            counts.append(len(cut))
            big.append(int((b[cut] > 0.3 * 0.02 * L).sum()))
            ratios.append(np.abs(est[cut] - exact[cut]) / b[cut])
        r = np.concatenate(ratios) if ratios else np.zeros(1)
        print(f"{label:28s} {np.mean(counts):8.1f} {np.mean(big):8.1f} {r.mean():8.4f} "
              f"{np.sqrt((r * r).mean()):8.4f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--vpls", type=int, default=4000, help="light paths")
    ap.add_argument("--seed", type=int, default=0, help="seed of the VPLs and light tree")
    ap.add_argument("--clamp", type=float, default=0.01)
    ap.add_argument("--thresholds", default="0.01,0.02,0.04,0.06,map",
                    help="comma-separated thresholds; 'map' = per-pixel ramp 1%%..6%%")
    ap.add_argument("--representatives", default="random,brightest")
    ap.add_argument("--criteria", default=",".join(CRITERIA))
    ap.add_argument("--atten", default=",".join(ATTENUATIONS),
                    help=f"comma-separated, of {', '.join(ATTENUATIONS)}")
    ap.add_argument("--direct", default="cornell_box,many_lights,textured_light,envmap",
                    help="direct-light scenes ('' for none)")
    ap.add_argument("--direct-res", type=int, default=48)
    ap.add_argument("--cluster-points", type=int, default=64,
                    help="shading points of the cluster analysis (0: none)")
    args = ap.parse_args(argv)
    for name in ("thresholds", "representatives", "criteria", "atten", "direct"):
        setattr(args, name, [v for v in getattr(args, name).split(",") if v])
    bad = [a for a in args.atten if a not in ATTENUATIONS]
    if bad:
        ap.error(f"--atten {bad[0]!r} is invalid; allowed: {', '.join(ATTENUATIONS)}")
    print(f"load average {os.getloadavg()[0]:.2f}")
    gi(args)
    if args.direct:
        direct(args)
    if args.cluster_points:
        cluster_errors(args)


if __name__ == "__main__":
    main()

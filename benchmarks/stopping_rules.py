"""Error against shadow rays of lightcuts' stopping rules over thresholds (issue 20, "The stopping
rule where it is needed"; docs/refinement.md "Stopping rules").

    .venv/bin/python benchmarks/stopping_rules.py [--res 48] [--spp 1] [--repeats 3]
    .venv/bin/python benchmarks/stopping_rules.py --scenes matpreview.xml:bsdf=roughplastic
    .venv/bin/python benchmarks/stopping_rules.py --path --res 128 --ref-spp 4096
    .venv/bin/python benchmarks/stopping_rules.py --clusters 512
    .venv/bin/python benchmarks/stopping_rules.py --tiny [--path]  # smoke run, seconds

Per scene (``NAME.xml[:key=value,...]``, the XML's parameters), ``linear`` renders the
reference once and every ``lightcuts`` run uses its very light set (``use_lights``); per
criterion, representative and threshold one row: shadow rays per pixel (the statistics AOV's
mean), render CPU seconds (median of ``--repeats`` warm renders; process time), and the error
against linear over the lit pixels (luminance above 1% of the mean): relMSE, mean relative
error, 99th percentile in units of t, and the share within 2·t (the criterion: ≥ 99%).
``--path`` instead sets lightcuts at 2% (fresh integrator per frame: light set and trees
included; ``--lc-spp`` samples) against Mitsuba's ``path`` (``max_depth`` 2: direct light, what the
light set holds) at ``--path-spp``, every frame's relMSE against a ``--ref-spp`` path reference:
path's relMSE is fitted as c / spp and its CPU time as a + b·spp, and each lightcuts row gets
path's time at its relMSE; ``linear``'s relMSE is the light set's own floor.
``--clusters N`` instead replays cuts in numpy at N shading points per scene and
representative (the bounds and exact sums of tests/test_gi_accuracy.py's tables; one tree, the
environment's): per rule, the mean cut and the share of points within 2·t, and at the points
outside, the share of their clusters that err low and the mean error / bound — why no bound
rule within the ray budget holds ``brightest`` under a sky (docs/refinement.md).
``--env-scales`` also runs ``rms`` with other shares of the threshold for the per-cluster limit
on lanes of environment directions (:data:`lightcuts.cut.refine.ENV_SCALE`; ``0`` for the
root-sum-square rule there instead, as before issue 20): the curves the default was chosen
from.
"""
from __future__ import annotations

import argparse
import contextlib
import heapq
import os
import pathlib
import statistics
import sys
import time

import mitsuba as mi
import numpy as np

import lightcuts
from lightcuts.cut import refine
from lightcuts.tools.compare import luminance, rel_mse

ROOT = pathlib.Path(__file__).resolve().parents[1]


def parse_scene(spec: str):
    name, _, params = spec.partition(":")
    return name, dict(kv.split("=", 1) for kv in params.split(",") if kv)


def errors(img, ref):
    a, b = luminance(img), luminance(ref)
    lit = b > 0.01 * b.mean()
    return np.abs(a - b)[lit] / b[lit]


def timed(scene, integ, repeats):
    img = np.array(lightcuts.render(scene, integrator=integ))  # warm-up: kernel compilation
    cpu = []
    for _ in range(repeats):
        t = time.process_time()
        img = np.array(lightcuts.render(scene, integrator=integ))
        cpu.append(time.process_time() - t)
    return img, statistics.median(cpu)


def rules(args, split):
    """(criterion, ENV_SCALE or None for the default) of every row."""
    return [(c, None) for c in split(args.criteria)] + \
        [("rms", float(k)) for k in split(args.env_scales)]


@contextlib.contextmanager
def env_scale(factor):
    default = refine.ENV_SCALE
    refine.ENV_SCALE = default if factor is None else factor
    try:
        yield
    finally:
        refine.ENV_SCALE = default


def against_path(args, split):
    print(f"load average {os.getloadavg()[0]:.2f}; {args.res}²; CPU s: median of "
          f"{args.repeats} frames, each with a fresh integrator; path reference "
          f"{args.ref_spp} spp")
    print("| scene | integrator | spp | rays/px | CPU s | relMSE vs path ref. | "
          "path's CPU s at that relMSE | speed-up |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for spec in split(args.scenes):
        name, params = parse_scene(spec)
        scene = lightcuts.load_file(str(ROOT / "scenes" / name), res=args.res, **params)
        path = {"type": "path", "max_depth": 2}

        def frame(integrator: dict, spp: int, seed: int = 0):
            cpu, img, integ = [], None, None
            for r in range(args.repeats + 1):  # the first one compiles
                integ = lightcuts.load_dict(integrator)
                t = time.process_time()
                img = np.array(lightcuts.render(scene, integrator=integ, spp=spp,
                                                seed=seed + r))
                cpu.append(time.process_time() - t)
            return img, statistics.median(cpu[1:]), integ

        ref, _, _ = frame(path, args.ref_spp, seed=1000)
        rows = []
        for spp in map(int, split(args.path_spp)):
            img, cpu, _ = frame(path, spp)
            rows.append((spp, cpu, rel_mse(img, ref)))
        spp_, cpu_, err_ = (np.array(v, float) for v in zip(*rows))
        c = float(np.median(err_ * spp_))
        b, a = np.polyfit(spp_, cpu_, 1)
        b = max(b, 0.0)
        for spp, cpu, err in rows:
            print(f"| {spec} | path | {spp} | | {cpu:.3f} | {err:.2e} | | |")
        lin, _, _ = frame({"type": "linear"}, max(map(int, split(args.lc_spp))))
        print(f"| {spec} | linear (the light set's floor) | {max(map(int, split(args.lc_spp)))} | "
              f"| | {rel_mse(lin, ref):.2e} | | |")
        for crit, factor in rules(args, split):
            label = crit if factor is None else f"rms, env scale {factor:g}"
            for spp in map(int, split(args.lc_spp)):
                with env_scale(factor):
                    img, cpu, integ = frame({"type": "lightcuts", "stats": True,
                                             "threshold": 0.02, "criterion": crit}, spp)
                err = rel_mse(img, ref)
                at = a + b * c / err
                print(f"| {spec} | lightcuts 2% {label} | {spp} | "
                      f"{integ.stats['mean_shadow_rays']:.1f} | {cpu:.3f} | {err:.2e} | "
                      f"{at:.3f}{'*' if c / err > spp_.max() else ''} | {at / cpu:.2f} |",
                      flush=True)


def replay(shared, other, root, b, est, exact, stop):
    """The cut at one point under ``stop(top, Σ bounds, L)``: (cut size, L, the clusters)."""
    heap = [(-float(b[root]), root)] if b[root] > 0 else []
    L, cut, total = float(est[root]), 1, float(b[root])
    while heap and cut < 1000 and stop(-heap[0][0], total, L):
        top, node = heapq.heappop(heap)
        total += top
        L += float(est[shared[node]] + est[other[node]] - est[node])
        cut += 1
        for child in (shared[node], other[node]):
            if b[child] > 0:
                heapq.heappush(heap, (-float(b[child]), child))
                total += float(b[child])
    return cut, L, np.array([n for _, n in heap], np.int64)


def clusters(args, split):
    sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "benchmarks")]
    from test_gi_accuracy import node_estimates, per_point_tables  # noqa: E402
    from gi_accuracy import subtree_sums  # noqa: E402
    from lightcuts.tree.forest import LightForest

    t = 0.02
    rules = {"max": lambda top, total, L: top > t * L,
             "max at t/4": lambda top, total, L: top > t / 4 * L,
             "Σ bounds ≤ 10·t·L": lambda top, total, L: top > t * L or total > 10 * t * L}
    print(f"Cuts replayed at {args.clusters} shading points per scene (t = {t}); outside: the "
          "points beyond 2·t, their clusters' errors")
    print("| scene | representative | rule | cut | within 2t | outside: clusters erring low | "
          "mean error / bound |")
    print("|---|---|---|---:|---:|---:|---:|")
    rng = np.random.default_rng(0)
    for spec in split(args.scenes):
        name, params = parse_scene(spec)
        scene = lightcuts.load_file(str(ROOT / "scenes" / name), res=64, spp=1, **params)
        lights = lightcuts.load_dict({"type": "linear"}).light_set(scene)
        u = rng.uniform(0, 1, (args.clusters, 2)).astype(np.float32)
        for rep in split(args.representatives):
            forest = LightForest(lights, rep)
            if len(forest.roots) != 1:
                raise SystemExit(f"--clusters: {name} has {len(forest.roots)} trees; one only")
            shared, other = forest.columns["shared"], forest.columns["other"]
            tables = []
            for chunk in np.array_split(u, max(1, len(u) // 64)):  # 64 × the nodes per launch
                ray, _ = scene.sensors()[0].sample_ray(
                    0.0, 0.5, mi.Point2f(mi.Float(chunk[:, 0]), mi.Float(chunk[:, 1])),
                    mi.Point2f(0.5))
                bounds, mgv = per_point_tables(scene, forest, lights, ray, len(chunk))
                for b, unit in zip(bounds, mgv):
                    est = node_estimates(forest, unit)
                    exact = subtree_sums(forest, est)
                    if exact[forest.roots[0]] > 0:
                        tables.append((b, est, exact))
            for label, stop in rules.items():
                cuts, inside, low, ratio = [], [], [], []
                for b, est, exact in tables:
                    x = exact[forest.roots[0]]
                    cut, L, nodes = replay(shared, other, forest.roots[0], b, est, exact, stop)
                    cuts.append(cut)
                    inside.append(abs(L - x) <= 2 * t * x)
                    if not inside[-1] and nodes.size:
                        e = est[nodes] - exact[nodes]
                        low.append((e < 0).mean())
                        ratio.append((e / b[nodes]).mean())
                outside = (f"{np.mean(low):.0%} | {np.mean(ratio):+.3f}" if low else "– | –")
                print(f"| {spec} | {rep} | {label} | {np.mean(cuts):.0f} | {np.mean(inside):.2%} | "
                      f"{outside} |", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="envmap.xml,matpreview.xml")
    ap.add_argument("--res", type=int, default=48)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--thresholds", default="0.01,0.02,0.04,0.08")
    ap.add_argument("--criteria", default="max,rms")
    ap.add_argument("--representatives", default="random,brightest")
    ap.add_argument("--env-scales", default="", help="extra rms rows: comma-separated shares")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--path", action="store_true", help="time to error against path instead")
    ap.add_argument("--path-spp", default="1,2,4,8,16,32")
    ap.add_argument("--lc-spp", default="1,4")
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--clusters", type=int, default=0, help="replayed cuts at N points instead")
    ap.add_argument("--tiny", action="store_true", help="smoke-test size")
    args = ap.parse_args(argv)
    if args.tiny:
        args.scenes, args.res, args.thresholds, args.repeats = "envmap.xml", 8, "0.02", 1
        args.path_spp, args.lc_spp, args.ref_spp = "1,2", "1", 16
    split = lambda s: [v for v in s.split(",") if v]
    if args.path:
        return against_path(args, split)
    if args.clusters:
        return clusters(args, split)
    print(f"load average {os.getloadavg()[0]:.2f}; {args.res}², {args.spp} spp; CPU s: median "
          f"of {args.repeats} warm renders; default ENV_SCALE {refine.ENV_SCALE}")
    print("| scene | rule | representative | t | rays/px | CPU s | relMSE | mean err. | "
          "p99 / t | within 2t |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for spec in split(args.scenes):
        name, params = parse_scene(spec)
        scene = lightcuts.load_file(str(ROOT / "scenes" / name), res=args.res, spp=args.spp,
                                    **params)
        lin = lightcuts.load_dict({"type": "linear"})
        lights = lin.light_set(scene)
        ref = np.array(lightcuts.render(scene, integrator=lin))
        for crit, factor in rules(args, split):
            label = crit if factor is None else f"rms, env scale {factor:g}"
            for rep in split(args.representatives):
                for t in map(float, split(args.thresholds)):
                    with env_scale(factor):
                        lc = lightcuts.load_dict({"type": "lightcuts", "stats": True,
                                                  "criterion": crit, "representative": rep,
                                                  "threshold": t})
                        lc.use_lights(scene, lights)
                        img, cpu = timed(scene, lc, args.repeats)
                    rel = errors(img, ref)
                    print(f"| {spec} | {label} | {rep} | {t:g} | "
                          f"{lc.stats['mean_shadow_rays']:.1f} | {cpu:.3f} | "
                          f"{rel_mse(img, ref):.2e} | {rel.mean():.4f} | "
                          f"{np.percentile(rel, 99) / t:.2f} | {(rel <= 2 * t).mean():.2%} |",
                          flush=True)


if __name__ == "__main__":
    main()

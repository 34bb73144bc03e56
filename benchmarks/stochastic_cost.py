"""Time per camera sample of ``stochastic_lightcuts`` against Mitsuba's ``path`` on the same
scene, and the relMSE each reaches against a converged reference; stochastic lightcuts with
the environment sampled by Mitsuba (``env_sampling=emitter``, the default) and as
``env_samples`` directional lights (``light_set``), whose relMSE has the light set's floor.

    .venv/bin/python benchmarks/stochastic_cost.py                      # matpreview + Cornell box
    .venv/bin/python benchmarks/stochastic_cost.py --scenes matpreview --res 64 --repeats 5
    .venv/bin/python benchmarks/stochastic_cost.py --per-sample --res 128 --repeats 3

Per scene, each integrator renders once to warm up (kernels compiled, light set and trees
built), then ``--repeats`` rounds in which every integrator renders once, the order rotating
(the machine is shared: load drifts hit all alike); the table shows the median wall time per
render and per camera sample, and the ratio to ``path`` measured in the same rounds. ``path``
renders with ``max_depth`` 2 (direct light, like the light-set integrators without VPLs) so
the two estimate the same image; its relMSE and stochastic lightcuts' are against a
``--ref-spp`` ``path`` render.

``--per-sample``: stochastic lightcuts' marginal cost per camera sample on the shipped
area-light scenes instead, process CPU time (all threads) ``(t(16 spp) − t(4 spp)) / (12 ·
pixels)``, medians (and minima) of ``--repeats`` renders after a warm-up: what a sample costs
without the per-render fixed cost (tracing the kernels). ``--compare PYTHON …`` compares
versions of the code: each interpreter (a checkout's venv, whose ``lightcuts`` is that
checkout) runs ``--per-sample`` in a process of its own, one after the other, ``--rounds``
times with the order rotating, on this file's scenes; the table gives per scene and version
the median over rounds and its ratio to the first version's (a shared machine's load drifts
within a round: the ratio of the medians over rounds is what counts).

    .venv/bin/python benchmarks/stochastic_cost.py --per-sample --res 64 --repeats 5 \
        --compare OLD/.venv/bin/python .venv/bin/python --rounds 5
"""
from __future__ import annotations

import argparse
import pathlib
import statistics
import subprocess
import sys
import time

import lightcuts
import mitsuba as mi
import numpy as np

from lightcuts.tools.compare import rel_mse

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = {
    # a plastic ball under an HDR sky: 16,384 environment directions
    "matpreview": (ROOT / "scenes" / "matpreview.xml", {"env_samples": 16384}),
    # one area light, 16,384 points
    "cornell_box": (ROOT / "scenes" / "cornell_box.xml", {"area_samples": 16384}),
}
#: --per-sample's scenes: area lights of 16,384 points (textured, 32 lamps, glossy delta chains)
PER_SAMPLE = ("cornell_box", "many_lights", "textured_light", "room")


def marginal_cost(args):
    print(f"stochastic_lightcuts, cut_size {args.cut_size}, {args.res}², process CPU time, "
          f"{args.repeats} renders per spp; `uptime`: {open('/proc/loadavg').read().split()[0]}; "
          f"lightcuts from {pathlib.Path(lightcuts.__file__).parent}")
    print("| scene | µs per sample (median) | (min) |")
    print("|---|---:|---:|")
    for name in args.per_sample_scenes:
        scene = lightcuts.load_file(str(ROOT / "scenes" / f"{name}.xml"), res=args.res, spp=4)
        integ = lightcuts.load_dict({"type": "stochastic_lightcuts", "cut_size": args.cut_size})
        cpu = {}
        for spp in (4, 16):
            np.array(mi.render(scene, integrator=integ, spp=spp))  # warm-up
            times = []
            for r in range(args.repeats):
                t0 = time.process_time()
                np.array(mi.render(scene, integrator=integ, spp=spp, seed=1 + r))
                times.append(time.process_time() - t0)
            cpu[spp] = np.array([statistics.median(times), min(times)])
        us = (cpu[16] - cpu[4]) / (12 * args.res ** 2) * 1e6
        print(f"| {name} | {us[0]:.2f} | {us[1]:.2f} |", flush=True)


def compare(args):
    """--compare: --per-sample in one process per interpreter, alternating (module doc)."""
    runs = {py: {name: [] for name in args.per_sample_scenes} for py in args.compare}
    mins = {py: {name: [] for name in args.per_sample_scenes} for py in args.compare}
    loads = []
    for r in range(args.rounds):
        k = r % len(args.compare)
        for py in args.compare[k:] + args.compare[:k]:
            cmd = [py, __file__, "--per-sample", "--res", str(args.res), "--repeats",
                   str(args.repeats), "--cut-size", str(args.cut_size),
                   "--per-sample-scenes", *args.per_sample_scenes]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
            loads.append(float(out.split("`uptime`: ")[1].split(";")[0]))
            for line in out.splitlines():
                cells = [c.strip() for c in line.strip("|").split("|")]
                if cells[0] in runs[py]:
                    runs[py][cells[0]].append(float(cells[1]))
                    mins[py][cells[0]].append(float(cells[2]))
        print(f"round {r + 1}: " + "; ".join(
            f"{name} " + " / ".join(f"{runs[py][name][-1]:.2f}" for py in args.compare)
            for name in args.per_sample_scenes), flush=True)
    print(f"\nµs per sample, medians over {args.rounds} rounds ({args.res}², {args.repeats} "
          f"renders per spp; load {min(loads):.1f}–{max(loads):.1f}); ratio: the first "
          f"version's median over this one's (rounds' range); least: the smallest per-round "
          f"minimum and its ratio (the least disturbed renders)")
    print("| scene | " + " | ".join(args.compare) + " | least |")
    print("|---|" + "---:|" * (len(args.compare) + 1))
    for name in args.per_sample_scenes:
        base = runs[args.compare[0]][name]
        cells = []
        for py in args.compare:
            v = runs[py][name]
            ratios = [b / x for b, x in zip(base, v)]
            cells.append(f"{statistics.median(v):.2f}" + (
                "" if py == args.compare[0] else
                f" (**{statistics.median(base) / statistics.median(v):.2f}×**, "
                f"{min(ratios):.2f}–{max(ratios):.2f})"))
        least = [min(mins[py][name]) for py in args.compare]
        print(f"| {name} | " + " | ".join(cells) + " | " + " / ".join(
            f"{x:.2f}" + ("" if i == 0 else f" ({least[0] / x:.2f}×)")
            for i, x in enumerate(least)) + " |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--cut-size", type=int, default=16)
    ap.add_argument("--path-spp", type=int, default=256)
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--per-sample", action="store_true",
                    help="stochastic lightcuts' marginal CPU time per sample (module doc)")
    ap.add_argument("--per-sample-scenes", nargs="+", default=list(PER_SAMPLE),
                    choices=list(PER_SAMPLE))
    ap.add_argument("--compare", nargs="+", metavar="PYTHON",
                    help="with --per-sample: interpreters (checkouts' venvs) to alternate")
    ap.add_argument("--rounds", type=int, default=5, help="with --compare")
    args = ap.parse_args(argv)
    if args.per_sample and args.compare:
        return compare(args)
    if args.per_sample:
        return marginal_cost(args)
    print(f"{'scene':<12} {'integrator':<22} {'spp':>5} {'s/render':>9} {'us/sample':>10} "
          f"{'x path':>7} {'relMSE':>9}")
    for name in args.scenes:
        path, params = SCENES[name]
        scene = lightcuts.load_file(str(path), res=args.res, spp=args.spp)
        slc = {"type": "stochastic_lightcuts", "cut_size": args.cut_size, **params}
        runs = {
            "slc": (lightcuts.load_dict(slc), args.spp),
            "path": (lightcuts.load_dict({"type": "path", "max_depth": 2}), args.path_spp),
        }
        if "env_samples" in params:  # the environment as directional lights, for comparison
            runs["slc light_set"] = (lightcuts.load_dict({**slc, "env_sampling": "light_set"}),
                                     args.spp)
        ref = np.array(mi.render(scene, integrator=runs["path"][0], spp=args.ref_spp, seed=99))
        times = {k: [] for k in runs}
        images = {}
        for k, (integ, spp) in runs.items():
            images[k] = np.array(mi.render(scene, integrator=integ, spp=spp, seed=1))
        for r in range(args.repeats):
            order = list(runs)[r % len(runs):] + list(runs)[:r % len(runs)]
            for k in order:
                integ, spp = runs[k]
                t0 = time.perf_counter()
                # np.array: Mitsuba's own render returns an unevaluated image
                np.array(mi.render(scene, integrator=integ, spp=spp, seed=2 + r))
                times[k].append(time.perf_counter() - t0)
        pixels = args.res * args.res
        per_sample = {k: statistics.median(v) / (pixels * runs[k][1]) for k, v in times.items()}
        for k in runs:
            print(f"{name:<12} {k:<22} {runs[k][1]:>5} {statistics.median(times[k]):>9.3f} "
                  f"{per_sample[k] * 1e6:>10.3f} {per_sample[k] / per_sample['path']:>7.1f} "
                  f"{rel_mse(images[k], ref):>9.2e}")


if __name__ == "__main__":
    main()

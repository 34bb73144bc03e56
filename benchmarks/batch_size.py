"""Lightcuts render time and peak memory against ``batch_size`` (samples per kernel launch).

    .venv/bin/python benchmarks/batch_size.py [--scene scenes/cornell_box.xml] [--res 512]

Each batch is one megakernel launch with its own sampler seeding; smaller batches bound
memory, larger ones amortise the launch and the specular-chain / refinement loop set-up.
Prints the median of --repeats renders per batch size and the process's peak RSS growth.
"""
from __future__ import annotations

import argparse
import pathlib
import resource
import statistics
import time

import lightcuts

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "cornell_box.xml"))
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--sizes", default="16,18,20,22", help="log2 of the batch sizes")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    scene = lightcuts.load_file(args.scene, res=args.res, spp=args.spp)
    print(f"{args.scene}: {args.res}² × {args.spp} spp = {args.res**2 * args.spp:,} samples")
    print(f"{'batch':>10s} {'batches':>8s} {'median s':>9s} {'Msamples/s':>11s} {'peak RSS MB':>12s}")
    for log2 in (int(v) for v in args.sizes.split(",")):
        integ = lightcuts.load_dict({"type": "lightcuts", "batch_size": 1 << log2})
        lightcuts.render(scene, integrator=integ)  # warm-up: light set, tree, kernels
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            lightcuts.render(scene, integrator=integ)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        n = args.res ** 2 * args.spp
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{1 << log2:>10,d} {-(-n // (1 << log2)):>8d} {med:9.3f} {n / med / 1e6:11.2f} "
              f"{rss:12.0f}")


if __name__ == "__main__":
    main()

"""Lightcuts' lanes in Mitsuba's row order against pixel tiles (``TILE_LANES``): CPU per frame
and packet efficiency.

    .venv/bin/python benchmarks/tile_lanes.py [--scenes cornell_box,many_lamps] [--res 128] [--spp 1,4]

A lock-step packet of lanes refines until its longest cut ends; tiles of neighbouring pixels
have cuts of more similar length than a row's run (lightcuts/cut/tiles.py). Both orders give
the same image to the bit (tests/test_tile_order.py), so this measures time only: one
integrator per scene (its light trees built once), the two orders alternating, process CPU,
medians. Packet efficiency is the mean cut over the mean of each packet's longest cut, from
the cut sizes ``shade`` returns in the order it runs its lanes.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import time

import numpy as np

import lightcuts
from lightcuts.cut.tiles import packet_lanes

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = {"cornell_box": "cornell_box.xml", "many_lights": "many_lights.xml",
          "many_lamps": "stress/many_lamps.xml", "envmap": "envmap.xml",
          "glossy_plates": "glossy_plates.xml"}


def render(scene, integ, tiles: bool, cuts: list | None = None) -> float:
    """Process CPU seconds of one frame in the given lane order; ``cuts`` collects the cut
    sizes in the order ``shade`` ran its lanes."""
    integ.TILE_LANES = tiles
    integ.__dict__.pop("shade", None)
    if cuts is not None:
        shade = integ.shade

        def recording(*args):
            L, stats = shade(*args)
            cuts.append(np.array(stats[0]))
            return L, stats
        integ.shade = recording
    t = time.process_time()
    lightcuts.render(scene, integrator=integ)
    return time.process_time() - t


def efficiency(cuts: np.ndarray, width: int) -> float:
    n = len(cuts) // width * width
    return float(cuts.mean() / cuts[:n].reshape(-1, width).max(1).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help=f"of {', '.join(SCENES)}")
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", default="1,4")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    width = packet_lanes()
    print(f"{args.res}², lightcuts defaults, process CPU s (median of {args.repeats}), "
          f"packets of {width} lanes, load {os.getloadavg()[0]:.1f}")
    print("| scene | spp | row order s | tiles s | × | packet efficiency row → tiles |")
    print("|---|---|---:|---:|---:|---|")
    for name in args.scenes.split(","):
        for spp in (int(s) for s in args.spp.split(",")):
            scene = lightcuts.load_file(str(ROOT / "scenes" / SCENES[name]), res=args.res,
                                        spp=spp)
            integ = lightcuts.load_dict({"type": "lightcuts"})
            eff = {}
            for tiles in (False, True):
                cuts = []
                render(scene, integ, tiles, cuts)  # the cut sizes (read inside the frame)
                eff[tiles] = efficiency(np.concatenate(cuts), width)
                # Reading them splits the frame's kernel: the timed frames' own kernel
                # compiles here, not in the first timed frame.
                render(scene, integ, tiles)
            times = {False: [], True: []}
            for _ in range(args.repeats):
                for tiles in (False, True):
                    times[tiles].append(render(scene, integ, tiles))
            row, tile = (statistics.median(times[k]) for k in (False, True))
            print(f"| {name} | {spp} | {row:.3f} | {tile:.3f} | {tile / row:.2f} | "
                  f"{eff[False]:.2f} → {eff[True]:.2f} |", flush=True)
            del scene, integ  # one scene alive at a time


if __name__ == "__main__":
    main()

"""Reconstruction cuts against plain lightcuts: shadow rays, time and error against `linear`.

    .venv/bin/python benchmarks/reconstruction.py                     # the shipped scenes, 256²
    .venv/bin/python benchmarks/reconstruction.py --scenes AL,GI --res 128 --spacings 2,4,8

Per scene (the light set of the scene's defaults; GI = the Cornell box's indirect light from
10,000 light paths), at threshold 2%, 1 spp: `linear` once (the exact sum over the same lights),
then plain `lightcuts` and `lightcuts reconstruction=true` at each spacing, timed in interleaved
rounds after a warm-up (the machine is shared). Prints shadow rays per pixel (the grid samples'
included) and their ratio, wall-time medians and their ratio, and the error against linear
(relative, on luminance, over pixels brighter than 1% of the mean): mean, 99th percentile,
largest, and the share of pixels within 2 × threshold — the error criterion. Writes CSV and JSON.
"""
from __future__ import annotations

import argparse
import csv
import json
import pathlib
import statistics
import time

import lightcuts
import numpy as np

from lightcuts.tools.compare import luminance

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = {
    "CB": ("cornell_box.xml", {}),
    "GI": ("cornell_box.xml", {"vpls": 10000, "indirect_only": True}),
    "AL": ("many_lights.xml", {}),
    "ALT": ("textured_light.xml", {}),
    "EM": ("envmap.xml", {}),
    "ROOM": ("room.xml", {}),
    "LAMPS": ("stress/many_lamps.xml", {}),
}
THRESHOLD = 0.02


def errors(img, ref) -> dict:
    a, b = luminance(img), luminance(ref)
    lit = b > 0.01 * b.mean()
    rel = np.abs(a - b)[lit] / b[lit]
    return {"err_mean": float(rel.mean()), "err_p99": float(np.percentile(rel, 99)),
            "err_max": float(rel.max()), "within_2t": float((rel < 2 * THRESHOLD).mean())}


def run_scene(name, args) -> list[dict]:
    file, params = SCENES[name]
    scene = lightcuts.load_file(str(ROOT / "scenes" / file), res=args.res, spp=1)
    base = {"progress": False, "stats": True, **params}
    ref = np.array(lightcuts.render(scene, integrator=lightcuts.load_dict(
        {"type": "linear", **base}), spp=1))
    configs = {"lightcuts": {"type": "lightcuts", "threshold": THRESHOLD, **base}}
    for s in args.spacings:
        configs[f"reconstruction spacing={s}"] = {**configs["lightcuts"], "reconstruction": True,
                                                  "reconstruction_spacing": s}
    integrators = {k: lightcuts.load_dict(v) for k, v in configs.items()}
    images, times = {}, {k: [] for k in configs}
    for k, integ in integrators.items():  # warm-up: kernels compiled, light set built
        images[k] = np.array(lightcuts.render(scene, integrator=integ, spp=1))
    for r in range(args.repeats):
        for k in list(configs)[r % len(configs):] + list(configs)[:r % len(configs)]:
            t = time.perf_counter()
            lightcuts.render(scene, integrator=integrators[k], spp=1)
            times[k].append(time.perf_counter() - t)
    rows = []
    for k, integ in integrators.items():
        st = integ.stats
        rows.append({"scene": name, "file": file, "config": k, "res": args.res,
                     "rays_per_px": st["mean_shadow_rays"],
                     "sparse_rays_per_px": st.get("sparse_shadow_rays", 0) / args.res ** 2,
                     "seconds": statistics.median(times[k]), **errors(images[k], ref)})
    plain = rows[0]
    for row in rows:
        row["rays_ratio"] = plain["rays_per_px"] / row["rays_per_px"]
        row["time_ratio"] = plain["seconds"] / row["seconds"]
    return rows


def table(rows) -> str:
    head = (f"{'scene':6} {'configuration':28} {'rays/px':>8} {'(grid)':>7} {'rays ×':>7} "
            f"{'s':>7} {'time ×':>7} {'mean err':>9} {'p99':>7} {'max':>7} {'within 2t':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['scene']:6} {r['config']:28} {r['rays_per_px']:8.1f} "
                     f"{r['sparse_rays_per_px']:7.1f} {r['rays_ratio']:7.2f} {r['seconds']:7.3f} "
                     f"{r['time_ratio']:7.2f} {r['err_mean']:9.4f} {r['err_p99']:7.4f} "
                     f"{r['err_max']:7.3f} {100 * r['within_2t']:8.2f}%")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES),
                    help=f"comma-separated, of {','.join(SCENES)} (default: all)")
    ap.add_argument("--res", type=int, default=256, help="resolution (default: 256)")
    ap.add_argument("--spacings", default="4", type=lambda s: [int(x) for x in s.split(",")],
                    help="grid spacings, comma-separated (default: 4)")
    ap.add_argument("--repeats", type=int, default=3, help="timed rounds (default: 3)")
    ap.add_argument("--out", default="/tmp/bench_out/reconstruction", help="output folder")
    args = ap.parse_args(argv)
    names = [n.strip().upper() for n in args.scenes.split(",")]
    unknown = [n for n in names if n not in SCENES]
    if unknown:
        ap.error(f"--scenes: unknown {', '.join(unknown)}; known: {', '.join(SCENES)}")
    rows = []
    for name in names:
        rows += run_scene(name, args)
        print(table([r for r in rows if r["scene"] == name]).split("\n", 2)[-1], flush=True)
    text = table(rows)
    print("\n" + text)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reconstruction.txt").write_text(text + "\n")
    (out / "reconstruction.json").write_text(json.dumps(rows, indent=1))
    with open(out / "reconstruction.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out}/reconstruction.txt, .csv, .json")


if __name__ == "__main__":
    main()

"""Time to error against Mitsuba's `path` at equal relMSE: lightcuts (emission samples,
gather points) on the many-lamps street or a scene file (issue "time to error", part 3; issue
20's time-to-error rows).

    .venv/bin/python benchmarks/time_to_error.py                  # 10,000 lamps (--scale 10), 128²
    .venv/bin/python benchmarks/time_to_error.py --scale 1 --lc 4:1024,1:256:16
    .venv/bin/python benchmarks/time_to_error.py --scene scenes/cornell_box.xml --max-depth 7 \
        --lc 16:0 --lc-params vpls=10000,vpl_max_depth=5 --area-samples 16384

The scene is ``--scene``, or `scenes/make_many_lamps.py`'s street at ``--scale`` K (K × 1,000
lamps over K × 160 units; written to ``--out``). Direct light by default, as `lightcuts
compare` measures it: the reference is `light_tree_path` at ``--max-depth`` (2: unbiased, the
same expectation as `path`, tested in tests/test_light_tree_path.py, and far less noisy per
second here), ``--ref-spp`` samples in passes of 1,024, cached in ``--out`` per (scene,
resolution, spp, depth). Then, for each of ``--seeds`` render seeds, every configuration once
— `path` (``--max-depth``) at each ``--path-spp``, lightcuts with ``--area-samples`` point
lights at each ``--lc`` ``spp:emission_spp[:gather_points[:threshold]]`` (and
``--lc-params``) — with a fresh integrator per frame (light set and trees included, as compare
does), interleaved so that load drifts hit all alike; seconds are process CPU time by default
(``--clock``). Path's relMSE is fitted as c/spp and its frame time as a + b·spp (b ≥ 0); each
lightcuts row is set against path's time from those fits at the same relMSE (medians over
seeds; a '*' marks spp beyond the measured ones). ``--ref-check M`` renders a second,
independent reference of M spp: its relMSE against the first measures the reference's own
noise, a floor in every row's relMSE alike, which path's fit (c/spp + floor) and the rows then
take out, so that rows compare errors against the reference's expectation (the plain c/spp
speed-ups are printed beside them). ``--split`` splits each lightcuts row's relMSE into the
directly seen emission's and the shading's: the frame rendered again, untimed, with
``hide_emitters`` (the same shading samples, without the emission samples) against a `path`
``max_depth`` 1 image of the seen emission. ``--lc`` rows may carry their own parameters
(``1:256:16:0.05/criterion=max``). Prints the table; writes CSV, JSON and a log-log plot of
relMSE against seconds.
"""
from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import pathlib
import statistics
import time

import lightcuts
import mitsuba as mi
import numpy as np

from lightcuts.tools.compare import rel_mse

ROOT = pathlib.Path(__file__).resolve().parents[1]
PASS_SPP = 1024  # 128² × 1,024 lanes a pass: ~17 M, a few GB of loop state


def street(scale: int, out: pathlib.Path) -> pathlib.Path:
    spec = importlib.util.spec_from_file_location("make_many_lamps",
                                                  ROOT / "scenes" / "make_many_lamps.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    path = out / f"many_lamps_x{scale}.xml"
    text = gen.scene_xml(scale)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


def reference(scene, file: pathlib.Path, res: int, spp: int, out: pathlib.Path,
              max_depth: int = 2, kind: str = "light_tree_path", tag: str = "ref",
              seed: int = 1000) -> np.ndarray:
    """``kind`` at ``max_depth``, ``spp`` samples in passes of PASS_SPP seeded from ``seed``,
    cached in ``out`` under ``tag``."""
    cached = out / (f"{file.stem}_{tag}_{res}_{spp}" +
                    (f"_d{max_depth}" if max_depth != 2 else "") + ".exr")
    if cached.exists():
        return np.array(mi.Bitmap(str(cached)))[..., :3]
    passes = max(1, spp // PASS_SPP)
    acc = 0.0
    for k in range(passes):
        integ = lightcuts.load_dict({"type": kind, "max_depth": max_depth})
        acc = acc + np.array(lightcuts.render(scene, integrator=integ, spp=min(spp, PASS_SPP),
                                              seed=seed + k))[..., :3]
    ref = (acc / passes).astype(np.float32)
    mi.Bitmap(ref).write(str(cached))
    return ref


def configurations(args) -> dict:
    cfgs = {f"path spp={s}": ({"type": "path", "max_depth": args.max_depth}, s)
            for s in args.path_spp}
    for spp, emission, gather, threshold, extra in args.lc:
        name = f"lightcuts spp={spp} emission_spp={emission}" + \
            (f" gather_points={gather}" if gather > 1 else "") + \
            (f" threshold={threshold:g}" if threshold != 0.02 else "") + \
            "".join(f" {k}={v}" for k, v in extra.items())
        cfgs[name] = ({"type": "lightcuts", "threshold": threshold,
                       "area_samples": args.area_samples, "emission_spp": emission,
                       "gather_points": gather, "progress": False, **args.lc_params, **extra},
                      spp)
    return cfgs


def hidden(d: dict) -> dict:
    """A lightcuts row without the directly seen emission: the same shading samples."""
    return {**d, "hide_emitters": True, "emission_spp": 0}


def split_error(img, shading, ref, ref_emission) -> tuple[float, float]:
    """relMSE's two parts (over the same denominators as :func:`rel_mse`): the directly seen
    emission's (``img - shading`` against ``ref_emission``) and the shading's."""
    den = ref[..., :3] ** 2 + 1e-2
    e = img[..., :3] - shading[..., :3] - ref_emission
    s = shading[..., :3] - (ref[..., :3] - ref_emission)
    return float(np.mean(e ** 2 / den)), float(np.mean(s ** 2 / den))


def measure(scene, ref, cfgs: dict, seeds: range, clock: str = "cpu",
            ref_emission=None) -> dict:
    """Every configuration once per seed, interleaved; with ``ref_emission`` each lightcuts
    frame is rendered again, untimed, without the directly seen emission (:func:`split_error`)."""
    runs = {k: {"relmse": [], "seconds": [], "wall": [], "emission": [], "shading": []}
            for k in cfgs}
    for d, spp in cfgs.values():  # warm-up: kernels compiled once
        lightcuts.render(scene, integrator=lightcuts.load_dict(d), spp=spp)
    for seed in seeds:
        for k, (d, spp) in cfgs.items():
            integ = lightcuts.load_dict(d)
            t, c = time.perf_counter(), time.process_time()
            img = np.array(lightcuts.render(scene, integrator=integ, spp=spp, seed=seed))
            wall, cpu = time.perf_counter() - t, time.process_time() - c
            runs[k]["seconds"].append(cpu if clock == "cpu" else wall)
            runs[k]["wall"].append(wall)
            runs[k]["relmse"].append(rel_mse(img, ref))
            part = ""
            if ref_emission is not None and d["type"] == "lightcuts":
                shading = np.array(lightcuts.render(scene, integrator=lightcuts.load_dict(
                    hidden(d)), spp=spp, seed=seed))
                e, s = split_error(img, shading, ref, ref_emission)
                runs[k]["emission"].append(e)
                runs[k]["shading"].append(s)
                part = f", seen emission {e:.4g}, shading {s:.4g}"
            if d["type"] == "lightcuts":  # where the frame's time went (wall seconds)
                st = integ.stats
                part += (f", {st['mean_shadow_rays']:.0f} shadow rays/sample, light set and "
                         f"trees {st['build_seconds']:.2f} s, render {st['render_seconds']:.2f} s")
            print(f"  seed {seed} {k}: relMSE {runs[k]['relmse'][-1]:.4g}, "
                  f"CPU {cpu:.2f} s, wall {wall:.2f} s{part}", flush=True)
    return runs


def rows(cfgs: dict, runs: dict, floor: float = 0.0) -> tuple[list[dict], float, float, float]:
    """The table's rows and path's fits (c, a, b). ``floor``: the reference's own noise, the
    same in every image's relMSE; path's relMSE is then fitted as c/spp + floor and each
    lightcuts row set against path at the same relMSE, i.e. the same error against the
    reference's expectation (0: c/spp)."""
    med = {k: (statistics.median(v["relmse"]), statistics.median(v["seconds"]))
           for k, v in runs.items()}
    path = [(cfgs[k][1], *med[k]) for k in cfgs if k.startswith("path")]
    spp = np.array([p[0] for p in path], float)
    c = float(np.median([p[0] * (p[1] - floor) for p in path]))  # relMSE ≈ c / spp + floor
    seconds = [p[2] for p in path]
    b, a = np.polyfit(spp, seconds, 1) if len(path) > 1 else (0.0, seconds[0])
    if b < 0:  # noise at fixed-cost-bound spp: no per-sample cost measured, path's time flat
        b, a = 0.0, float(np.mean(seconds))
    out = []
    for k in cfgs:
        e, s = med[k]
        row = {"configuration": k, "relmse": e, "seconds": s, "relmse_runs": runs[k]["relmse"],
               "seconds_runs": runs[k]["seconds"], "wall_runs": runs[k]["wall"]}
        if runs[k]["emission"]:
            row["emission_relmse"] = statistics.median(runs[k]["emission"])
            row["shading_relmse"] = statistics.median(runs[k]["shading"])
        if not k.startswith("path"):
            # Below the floor no path spp matches: infinitely many, shown as inf.
            row["path_spp_equal"] = c / (e - floor) if e > floor else float("inf")
            # Outside the measured spp the fit extrapolates (marked in the table).
            row["extrapolated"] = not spp.min() <= row["path_spp_equal"] <= spp.max()
            row["path_seconds_equal"] = float(a + b * row["path_spp_equal"]) if b else a
            row["speedup"] = row["path_seconds_equal"] / s
        out.append(row)
    return out, c, float(a), float(b)


def table(rows: list[dict]) -> str:
    split = any("emission_relmse" in r for r in rows)
    raw = any("speedup_raw" in r for r in rows)
    lines = [f"{'configuration':58} {'relMSE':>9} {'s':>7} {'path spp same err':>18} "
             f"{'path s':>7} {'path s / s':>10}" + (f" {'(no floor)':>10}" if raw else "") +
             (f" {'seen emission':>13} {'shading':>9}" if split else "")]
    for r in rows:
        extra = (f"{r['path_spp_equal']:17,.0f}{'*' if r['extrapolated'] else ' '} "
                 f"{r['path_seconds_equal']:7.2f} {r['speedup']:10.2f}") if "speedup" in r else ""
        if "speedup_raw" in r:
            extra += f" {r['speedup_raw']:10.2f}"
        if "emission_relmse" in r:
            extra += f" {r['emission_relmse']:13.4g} {r['shading_relmse']:9.4g}"
        lines.append(f"{r['configuration']:58} {r['relmse']:9.4g} {r['seconds']:7.2f} {extra}")
    return "\n".join(lines)


def plot(rows: list[dict], path: pathlib.Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for kind, marker in (("path", "o-"), ("lightcuts", "s")):
        pts = [(r["seconds"], r["relmse"], r["configuration"]) for r in rows
               if r["configuration"].startswith(kind)]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker, label=kind)
        for x, y, name in pts:
            ax.annotate(name.split(" ", 1)[1], (x, y), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("seconds per frame (light set, trees and tracing included)")
    ax.set_ylabel("relMSE against the reference")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def parse_lc(text: str) -> list[tuple[int, int, int, float, dict]]:
    """``spp:emission_spp[:gather_points[:threshold]][/name=value…]``, comma-separated; the
    ``/name=value`` parameters are the row's own (``criterion``, ``max_cut``, …)."""
    out = []
    for tok in text.split(","):
        head, *extra = tok.split("/")
        f = head.split(":")
        if not 2 <= len(f) <= 4 or not all("=" in e for e in extra):
            raise argparse.ArgumentTypeError(
                f"--lc: {tok!r} is not spp:emission_spp[:gather_points[:threshold]]"
                "[/name=value…]")
        out.append((int(f[0]), int(f[1]), int(f[2]) if len(f) > 2 else 1,
                    float(f[3]) if len(f) > 3 else 0.02, parse_params(",".join(extra))))
    return out


def parse_params(text: str) -> dict:
    """``name=value,…`` lightcuts parameters (ints, floats or strings)."""
    out = {}
    for tok in filter(None, text.split(",")):
        name, _, value = tok.partition("=")
        for kind in (int, float, str):
            try:
                out[name] = kind(value)
                break
            except ValueError:
                pass
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=int, default=10, help="street × K (default: 10)")
    ap.add_argument("--res", type=int, default=128, help="resolution (default: 128)")
    ap.add_argument("--ref-spp", type=int, default=32768,
                    help="reference samples per pixel (default: 32768)")
    ap.add_argument("--seeds", type=int, default=5, help="render seeds (default: 5)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="the first render seed (default: 0; seeds first … first + seeds - 1)")
    ap.add_argument("--path-spp", default="1024,4096,16384",
                    type=lambda s: [int(x) for x in s.split(",")],
                    help="path's samples per pixel (default: 1024,4096,16384)")
    ap.add_argument("--lc", default="4:256,4:1024", type=parse_lc,
                    help="lightcuts spp:emission_spp[:gather_points[:threshold]]"
                         "[/name=value…] (default: 4:256,4:1024; gather_points 1, threshold "
                         "0.02; /name=value: that row's own parameters, e.g. /criterion=max)")
    ap.add_argument("--lc-params", default="", type=parse_params,
                    help="further lightcuts parameters for every --lc row, name=value,… "
                         "(e.g. vpls=10000,vpl_max_depth=5)")
    ap.add_argument("--scene", default="",
                    help="a scene file instead of the street (--scale is then ignored)")
    ap.add_argument("--max-depth", type=int, default=2,
                    help="path's and the reference's max_depth (default: 2, direct light)")
    ap.add_argument("--area-samples", type=int, default=163840,
                    help="lightcuts' point lights (default: 163840, ~16 per lamp at scale 10)")
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                    help="seconds as process CPU time (all threads; default: other jobs on the "
                         "machine count less) or wall time")
    ap.add_argument("--split", action="store_true",
                    help="split each lightcuts row's relMSE into the directly seen emission's "
                         "and the shading's (against `path` max_depth 1 at --ref-spp, cached; "
                         "each frame rendered again, untimed, with hide_emitters)")
    ap.add_argument("--ref-check", type=int, default=0,
                    help="spp of a second, independent reference render (cached): its relMSE "
                         "against the reference measures the reference's own noise, which is "
                         "then taken out of every row (default: 0, off)")
    ap.add_argument("--out", default="/tmp/bench_out/time_to_error", help="output folder")
    args = ap.parse_args(argv)
    if args.scale < 1 or args.seeds < 1 or args.ref_spp < 1 or min(args.ref_check,
                                                                   args.first_seed) < 0:
        ap.error("--scale, --seeds and --ref-spp must be >= 1, --ref-check and --first-seed "
                 ">= 0")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    file = pathlib.Path(args.scene).resolve() if args.scene else street(args.scale, out)
    scene = lightcuts.load_file(str(file), res=args.res, spp=4)
    ref = reference(scene, file, args.res, args.ref_spp, out, args.max_depth)
    floor = 0.0
    if args.ref_check:
        check = reference(scene, file, args.res, args.ref_check, out, args.max_depth,
                          tag="refcheck", seed=5000)
        # E relMSE(check, ref) = c/M + c/N for spp M and N: the reference's share is c/N.
        floor = rel_mse(check, ref) * args.ref_check / (args.ref_check + args.ref_spp)
    ref_emission = reference(scene, file, args.res, args.ref_spp, out, 1, kind="path",
                             tag="emission") if args.split else None
    cfgs = configurations(args)
    runs = measure(scene, ref, cfgs, range(args.first_seed, args.first_seed + args.seeds),
                   args.clock, ref_emission)
    result, c, a, b = rows(cfgs, runs, floor)
    if floor:  # the same rows without the reference's noise taken out, beside them
        for r, raw in zip(result, rows(cfgs, runs)[0]):
            if "speedup" in raw:
                r["speedup_raw"] = raw["speedup"]
    what = file.name if args.scene else \
        f"many-lamps street x{args.scale} ({1000 * args.scale:,} lamps)"
    text = (f"{what}, {args.res}², reference light_tree_path max_depth {args.max_depth} "
            f"{args.ref_spp} spp; medians over {args.seeds} seeds from {args.first_seed}; "
            f"seconds: {args.clock}\n"
            f"path: relMSE ≈ {c:.4g}/spp" + (f" + {floor:.3g} (the reference's own noise, "
                                              f"from --ref-check {args.ref_check})"
                                              if args.ref_check else "") +
            f", seconds ≈ {a:.3f} + {1000 * b:.4f} ms × spp\n"
            + table(result)
            + ("\n* path's spp at that relMSE lies outside the measured --path-spp: "
               "extrapolated from the fits" if any(r.get("extrapolated") for r in result)
               else ""))
    print(text)
    (out / "time_to_error.txt").write_text(text + "\n")
    (out / "time_to_error.json").write_text(json.dumps(result, indent=1))
    with open(out / "time_to_error.csv", "w", newline="") as f:
        keys = ["configuration", "relmse", "seconds", "path_spp_equal", "extrapolated",
                "path_seconds_equal", "speedup", "speedup_raw", "emission_relmse",
                "shading_relmse"]
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(result)
    plot(result, out / "time_to_error.png")
    print(f"wrote {out}/time_to_error.txt, .csv, .json, .png")


if __name__ == "__main__":
    main()

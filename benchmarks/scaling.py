"""Scaling of lightcuts against the exact linear sum as the light count grows (the analogue of
the thesis's figures 29-30): shadow rays per pixel, cut size and wall time for 1k ... 1M lights.

    .venv/bin/python benchmarks/scaling.py                      # AL, ALT, EM; 1k, 10k, 100k, 1M
    .venv/bin/python benchmarks/scaling.py --configs AL --counts 1000,100000 --repeats 5
    .venv/bin/python benchmarks/scaling.py --linear-max 100000  # linear skipped above 100k lights

Configurations (the light count is the integrators' ``area_samples`` / ``env_samples``):

- AL  -- area lights: scenes/many_lights.xml (32 small area emitters)
- ALT -- textured area light: scenes/textured_light.xml (one large textured emitter)
- EM  -- environment map: scenes/envmap.xml (HDR sky + sun)
- GI  -- indirect light only, from VPLs: scenes/cornell_box.xml; the count is the number of
         light paths (``vpls``; each deposits ~2.2 VPLs, so 100k paths ≈ 220k VPLs)

Method. Per configuration, count and integrator: one integrator instance, one warm-up render
(light set + light tree build + kernel tracing/compilation; reported as ``setup``), then
``--repeats`` timed renders of which the median wall time is reported. Lightcuts renders at
``--res``²; linear costs O(lights × pixels) (~10-20 Mrays/s on a 2-core box), so above
``--linear-pairs`` lights × pixels it renders at a lower resolution (the ``lin res`` column;
shadow rays per pixel are resolution-independent to first order) and its time is compared per
pixel. ``--linear-max`` skips linear above a count: printed as "skipped", nothing extrapolated.

Writes ``scaling.csv``, ``scaling.json`` and (if matplotlib is importable) ``scaling.png``
(log-log shadow rays per pixel vs lights) to ``--out``, and prints an aligned table plus the
acceptance checks: lightcuts shadow rays per pixel grow sublinearly (<= 3x from 10k to 1M
lights) and are >= 100x fewer than linear's at 100k lights.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import pathlib
import platform
import statistics
import sys
import time

if "--cold-kernel-cache" in sys.argv:  # must happen before Dr.Jit loads
    import atexit
    import shutil
    import tempfile

    os.environ["DRJIT_CACHE_DIR"] = tempfile.mkdtemp(prefix="drjit-cache-")
    atexit.register(shutil.rmtree, os.environ["DRJIT_CACHE_DIR"], ignore_errors=True)

import lightcuts  # noqa: E402,F401  (sets up LLVM, the variant and the plugins)
import drjit as dr
import mitsuba as mi

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"


@dataclasses.dataclass(frozen=True)
class Config:
    name: str
    scene: str  # file in scenes/
    count_param: str  # integrator parameter that sets the number of point lights
    description: str
    extra: tuple = ()  # further integrator parameters, as (name, value) pairs

    def integrator(self, kind: str, count: int, args) -> dict:
        d = {"type": kind, self.count_param: int(count), "stats": True, "progress": False,
             **dict(self.extra)}
        if kind == "lightcuts":
            d.update(threshold=args.threshold, max_cut=args.max_cut)
        return d


CONFIGS = {
    "AL": Config("AL", "many_lights.xml", "area_samples", "area lights (many_lights.xml)"),
    "ALT": Config("ALT", "textured_light.xml", "area_samples",
                  "textured area light (textured_light.xml)"),
    "EM": Config("EM", "envmap.xml", "env_samples", "environment map (envmap.xml)"),
    "GI": Config("GI", "cornell_box.xml", "vpls", "indirect light from VPLs (cornell_box.xml)",
                 extra=(("indirect_only", True),)),
}
DEFAULT_CONFIGS = "AL,ALT,EM,GI"


def parse_counts(s: str) -> list[int]:
    out = []
    for tok in s.split(","):
        tok = tok.strip().lower()
        mult = 1
        if tok.endswith("k"):
            tok, mult = tok[:-1], 1000
        elif tok.endswith("m"):
            tok, mult = tok[:-1], 1000000
        out.append(int(float(tok) * mult))
    return out


def linear_resolution(count: int, args) -> int:
    if args.linear_res:
        return args.linear_res
    return max(8, min(args.res, int(math.sqrt(args.linear_pairs / count))))


_scene_cache: dict = {}


def scene_for(cfg: Config, res: int, spp: int):
    key = (cfg.name, res, spp)
    if key not in _scene_cache:
        _scene_cache[key] = lightcuts.load_file(str(SCENES / cfg.scene), res=res, spp=spp)
    return _scene_cache[key]


def compile_seconds() -> float:
    """Kernel codegen + LLVM compile time since the last call (from Dr.Jit's kernel history,
    which records only while JitFlag.KernelHistory is set)."""
    total = 0.0
    for k in dr.kernel_history():
        if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit", 1):
            total += k.get("codegen_time", 0.0) + k.get("backend_time", 0.0)
    return total / 1000.0


def measure(cfg: Config, kind: str, count: int, res: int, repeats: int, args) -> dict:
    scene = scene_for(cfg, res, args.spp)
    integ = lightcuts.load_dict(cfg.integrator(kind, count, args))
    compile_seconds()  # clear the history
    dr.set_flag(dr.JitFlag.KernelHistory, True)  # only for the warm-up: it may add syncs
    try:
        t = time.perf_counter()
        lightcuts.render(scene, integrator=integ, spp=args.spp)
        dr.sync_thread()
        warm = time.perf_counter() - t
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    comp = compile_seconds()
    first = dict(integ.stats)
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        lightcuts.render(scene, integrator=integ, spp=args.spp)
        dr.sync_thread()  # the LLVM backend launches asynchronously
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    st = integ.stats
    if st["shadow_rays"] != first["shadow_rays"]:
        print(f"  warning: {cfg.name} {kind} {count}: shadow rays differ between renders "
              f"({first['shadow_rays']} vs {st['shadow_rays']})", file=sys.stderr)
    pixels = res * res
    wall = statistics.median(times)
    out = {
        "res": res, "pixels": pixels, "spp": args.spp, "total_lights": st["total_lights"],
        "shadow_rays": st["shadow_rays"], "rays_per_pixel": st["shadow_rays"] / pixels,
        "wall_s": wall, "wall_runs_s": times, "us_per_pixel": wall / pixels * 1e6,
        "cpu_s": statistics.median(cpu), "cpu_runs_s": cpu,
        "cpu_us_per_pixel": statistics.median(cpu) / pixels * 1e6,
        "mrays_per_s": st["shadow_rays"] / wall / 1e6,
        "warmup_s": warm, "setup_s": warm - wall, "compile_s": comp,
    }
    if kind == "lightcuts":
        out["mean_cut_size"] = st["mean_cut_size"]
        out["max_cut_size"] = st["max_cut_size"]
    return out


def fmt_table(rows: list[dict], args) -> str:
    head = ["config", "lights", "LC rays/px", "LC cut", "LC max", "LC ms", "LC 1st s",
            "LC jit s", "lin res", "lin rays/px", "lin ms", "lin 1st s", "rays lin/LC",
            "time/px lin/LC", "cpu/px lin/LC"]
    lines = []
    for r in rows:
        lc, ln = r["lightcuts"], r["linear"]
        cells = [r["config"], f"{r['lights']:,}", f"{lc['rays_per_pixel']:.1f}",
                 f"{lc['mean_cut_size']:.1f}", f"{lc['max_cut_size']}",
                 f"{lc['wall_s'] * 1e3:.0f}", f"{lc['warmup_s']:.1f}", f"{lc['compile_s']:.1f}"]
        if ln is None:
            cells += [f"{r['linear_res']}", "skipped", "skipped", "-", "skipped", "skipped",
                      "skipped"]
        else:
            cells += [f"{ln['res']}", f"{ln['rays_per_pixel']:,.0f}", f"{ln['wall_s'] * 1e3:.0f}",
                      f"{ln['warmup_s']:.1f}", f"{r['ratio_rays']:.0f}x", f"{r['ratio_time']:.1f}x",
                      f"{r['ratio_cpu']:.1f}x"]
        lines.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in lines)) if lines else len(h)
              for i, h in enumerate(head)]
    sep = "  "

    def join(cells):
        return sep.join(x.rjust(w) if i > 1 else x.ljust(w)
                        for i, (x, w) in enumerate(zip(cells, widths)))

    out = [join(head), sep.join("-" * w for w in widths)] + [join(c) for c in lines]
    return "\n".join(out)


def write_plot(rows: list[dict], path: pathlib.Path) -> bool:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception as e:  # noqa: BLE001
        print(f"(no plot: matplotlib not importable: {e})")
        return False
    fig, ax = plt.subplots(figsize=(6.5, 4.8), constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, cfg in enumerate(dict.fromkeys(r["config"] for r in rows)):
        sel = [r for r in rows if r["config"] == cfg]
        c = colors[i % len(colors)]
        ax.plot([r["lights"] for r in sel], [r["lightcuts"]["rays_per_pixel"] for r in sel],
                "o-", color=c, label=f"{cfg} lightcuts")
        lin = [r for r in sel if r["linear"] is not None]
        if lin:
            ax.plot([r["lights"] for r in lin], [r["linear"]["rays_per_pixel"] for r in lin],
                    "s--", color=c, label=f"{cfg} linear")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("point lights")
    ax.set_ylabel("shadow rays per pixel")
    ax.set_title("Shadow rays per pixel vs number of lights")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def checks(rows: list[dict]) -> list[str]:
    out = []
    by = {(r["config"], r["lights"]): r for r in rows}
    for cfg in dict.fromkeys(r["config"] for r in rows):
        a, b = by.get((cfg, 10000)), by.get((cfg, 1000000))
        if a and b:
            g = b["lightcuts"]["rays_per_pixel"] / a["lightcuts"]["rays_per_pixel"]
            out.append(f"{cfg}: LC rays/px 10k -> 1M grow {g:.2f}x (target <= 3x): "
                       f"{'PASS' if g <= 3 else 'FAIL'}")
        else:
            out.append(f"{cfg}: growth 10k -> 1M not checked (both counts needed)")
        c = by.get((cfg, 100000))
        if c and c["linear"] is not None:
            q = c["ratio_rays"]
            out.append(f"{cfg}: at 100k lights linear/LC shadow rays = {q:.0f}x (target >= 100x): "
                       f"{'PASS' if q >= 100 else 'FAIL'}")
        else:
            out.append(f"{cfg}: 100k-light ratio not checked (count or linear render missing)")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default=DEFAULT_CONFIGS,
                    help=f"comma-separated, of {','.join(CONFIGS)} (default: {DEFAULT_CONFIGS})")
    ap.add_argument("--counts", default="1k,10k,100k,1M", type=parse_counts,
                    help="light counts, e.g. 1000,10k,1M (default: 1k,10k,100k,1M)")
    ap.add_argument("--res", type=int, default=64, help="lightcuts resolution (default: 64)")
    ap.add_argument("--spp", type=int, default=1, help="camera samples per pixel (default: 1)")
    ap.add_argument("--repeats", type=int, default=5,
                    help="timed renders per measurement after one warm-up (default: 5)")
    ap.add_argument("--linear-repeats", type=int, default=None,
                    help="timed linear renders (default: --repeats up to 10k lights, at most 3 "
                         "up to 100k, 1 above)")
    ap.add_argument("--linear-res", type=int, default=0,
                    help="fixed linear resolution (default: automatic, see --linear-pairs)")
    ap.add_argument("--linear-pairs", type=float, default=2 ** 28,
                    help="automatic linear resolution: largest lights x pixels per render, "
                         "resolution at most --res (default: 2^28)")
    ap.add_argument("--linear-max", type=parse_counts, default=None,
                    help="skip linear above this many lights (default: never skip)")
    ap.add_argument("--threshold", type=float, default=0.02)
    ap.add_argument("--max-cut", type=int, default=1000)
    ap.add_argument("--out", default="/tmp/bench_out/scaling", help="output folder")
    ap.add_argument("--cold-kernel-cache", action="store_true",
                    help="use an empty Dr.Jit kernel cache folder, so that 'jit' shows the "
                         "real compile times (default: the usual on-disk cache)")
    args = ap.parse_args(argv)
    linear_max = args.linear_max[0] if args.linear_max else None

    t_start = time.perf_counter()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    configs = []
    for name in args.configs.split(","):
        name = name.strip().upper()
        if name not in CONFIGS:
            ap.error(f"unknown config {name!r} (known: {', '.join(CONFIGS)})")
        configs.append(CONFIGS[name])

    cpu = platform.processor() or platform.machine()
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {cpu}; "
          f"mitsuba {mi.__version__}, drjit {dr.__version__}, variant {mi.variant()}")
    print(f"lightcuts at {args.res}x{args.res}, {args.spp} spp, threshold {args.threshold}, "
          f"max_cut {args.max_cut}; {args.repeats} timed renders after 1 warm-up; load average "
          f"at start {os.getloadavg()[0]:.2f}\n", flush=True)

    rows = []
    for cfg in configs:
        for count in args.counts:
            t0 = time.perf_counter()
            lc = measure(cfg, "lightcuts", count, args.res, args.repeats, args)
            lres = linear_resolution(count, args)
            ln = None
            if linear_max is None or count <= linear_max:
                reps = args.linear_repeats
                if reps is None:
                    reps = args.repeats if count <= 10000 else (
                        min(args.repeats, 3) if count <= 100000 else 1)
                ln = measure(cfg, "linear", count, lres, max(1, reps), args)
            row = {"config": cfg.name, "scene": cfg.scene, "lights": lc["total_lights"],
                   "requested_lights": count, "lightcuts": lc, "linear": ln, "linear_res": lres}
            if ln is not None:
                row["ratio_rays"] = ln["rays_per_pixel"] / lc["rays_per_pixel"]
                row["ratio_time"] = ln["us_per_pixel"] / lc["us_per_pixel"]
                row["ratio_cpu"] = ln["cpu_us_per_pixel"] / lc["cpu_us_per_pixel"]
            rows.append(row)
            lin_txt = "linear skipped" if ln is None else (
                f"linear {ln['rays_per_pixel']:.0f} rays/px, {ln['wall_s']:.2f} s at {lres}^2 "
                f"({ln['mrays_per_s']:.1f} Mrays/s)")
            print(f"  {cfg.name:4s} {count:>9,}: LC {lc['rays_per_pixel']:.1f} rays/px, "
                  f"{lc['wall_s'] * 1e3:.0f} ms ({lc['mrays_per_s']:.1f} Mrays/s); {lin_txt}; "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)

    total = time.perf_counter() - t_start
    print()
    lin_reps = args.linear_repeats or "up to 3; 1 above 100k lights"
    header = "\n".join([
        f"Lightcuts (LC) at {args.res}x{args.res}, {args.spp} spp. LINEAR AT 'lin res' x 'lin res' "
        f"(lower for many lights); its time is compared per pixel.",
        f"Wall times ('ms'): median of {args.repeats} warm renders (linear: {lin_reps}). "
        f"'1st': the warm-up render (light set + tree build + kernel tracing + compile);",
        "'jit': its kernel compile time (0 on a Dr.Jit kernel-cache hit). rays/px: shadow rays / "
        "pixels. 'LC cut' is the mean cut size, 'LC max' the largest. 'cpu/px': the same ratio "
        "in process CPU time (less sensitive to other processes' load).",
    ])
    print(header)
    table = fmt_table(rows, args)
    print(table)
    print()
    check_lines = checks(rows)
    for line in check_lines:
        print(line)
    print(f"\ntotal run time: {total:.0f} s; load average at the end {os.getloadavg()[0]:.2f} "
          f"(1 min; {os.cpu_count()} cores: above that, other processes shared the CPUs)")

    meta = {"args": {k: v for k, v in vars(args).items()}, "machine": platform.node(),
            "cpu_count": os.cpu_count(), "mitsuba": mi.__version__, "drjit": dr.__version__,
            "variant": mi.variant(), "total_seconds": total, "checks": check_lines}
    with open(out / "scaling.json", "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1, default=str)
    with open(out / "scaling.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["config", "lights", "lc_res", "lc_rays_per_pixel", "lc_mean_cut",
                    "lc_max_cut", "lc_wall_s", "lc_cpu_s", "lc_warmup_s", "lc_compile_s",
                    "lin_res", "lin_rays_per_pixel", "lin_wall_s", "lin_cpu_s", "lin_warmup_s",
                    "lin_compile_s", "ratio_rays", "ratio_time_per_pixel",
                    "ratio_cpu_per_pixel"])
        for r in rows:
            lc, ln = r["lightcuts"], r["linear"]
            lin = ["skipped"] * 5 if ln is None else [
                ln["rays_per_pixel"], ln["wall_s"], ln["cpu_s"], ln["warmup_s"], ln["compile_s"]]
            w.writerow([r["config"], r["lights"], lc["res"], lc["rays_per_pixel"],
                        lc["mean_cut_size"], lc["max_cut_size"], lc["wall_s"], lc["cpu_s"],
                        lc["warmup_s"], lc["compile_s"], r["linear_res"], *lin,
                        r.get("ratio_rays", "skipped"), r.get("ratio_time", "skipped"),
                        r.get("ratio_cpu", "skipped")])
    (out / "scaling.txt").write_text(header + "\n" + table + "\n\n" + "\n".join(check_lines) + "\n")
    plotted = write_plot(rows, out / "scaling.png")
    print(f"wrote {out}/scaling.csv, scaling.json, scaling.txt"
          + (", scaling.png" if plotted else ""))


if __name__ == "__main__":
    main()

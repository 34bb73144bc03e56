"""How a lightcuts render's time splits between shadow rays and everything else.

    .venv/bin/python benchmarks/refine_split.py                  # AL, ALT, EM at 256², 100k lights
    .venv/bin/python benchmarks/refine_split.py --configs AL --res 256 --lights 1M

Per configuration (AL, ALT, EM: the scenes and light-count parameters of benchmarks/scaling.py;
not its GI, lit by VPLs that the rays-alone kernels' light set lacks), each timing the median
of ``--repeats`` warm renders/launches after one warm-up, the measurements interleaved round by
round (the machine is shared and its load drifts):

1. ``lightcuts``: a lightcuts render with stats (a first render's per-pixel ``shadow_rays``
   AOV gives every pixel's ray count k_p); also, from one extra render, the share of the
   kernels' execution time (Dr.Jit's kernel history) in its wall time, the rest being
   Python-side tracing, launches and host syncs.
2. ``lightcuts, 2x rays``: the same render with ``Refiner.visible`` patched (in this process
   only) to trace every shadow ray twice; identical cut and image, so the difference is the
   in-situ cost of the render's own shadow rays (median of the per-round differences; the
   second trace of a ray may find warmer caches: if anything an underestimate).
3. ``rays alone``: the render's first-hit points (same sampler seed, same pixel order, one
   lane per pixel, all lanes in one batch like the render), each tracing k_p shadow rays
   towards lights of the scene's light set inside one symbolic ``dr.while_loop`` with
   ``scene.ray_test`` (lanes stop at their own k_p, as in refinement). Two variants: a random
   light per lane and ray (incoherent) and one light per iteration for all lanes (coherent).
   Lightcuts' rays (neighbouring pixels share most of their cut) lie between the two.
4. ``primary only``: Mitsuba's ``depth`` integrator on the same scene (camera rays, one
   intersection, film), the primary-ray part of the render.

Prints wall and CPU times (the process's CPU time over all threads: on a shared machine other
processes' load stretches wall time far more than it does CPU time), the "tracing share"
(rays / lightcuts render) and the rest.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

import lightcuts  # noqa: F401
import drjit as dr
import mitsuba as mi
import numpy as np

import lightcuts.cut.refine as lc_cut
from lightcuts.lights.emitters import light_set_from_scene
from lightcuts.lights.evaluate import sample_light

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from scaling import CONFIGS, SCENES, parse_counts  # noqa: E402


def timed_interleaved(fns: dict, repeats: int) -> dict:
    """Times several callables on a shared, noisy machine: one warm-up each, one run each with
    Dr.Jit's kernel history on (for the kernels' own execution time), then ``repeats`` rounds
    in which every callable runs once (the order rotating), so that load drifts hit all of
    them alike. Returns per name: the wall-time runs and their median, the same for the
    process's CPU time (all threads: robust against other processes' load, which mostly
    stretches wall time), (kernel execution s, wall s) of the history run, warm-up s."""
    out = {}
    for name, fn in fns.items():
        t = time.perf_counter()
        fn()
        dr.sync_thread()
        out[name] = {"warmup": time.perf_counter() - t, "runs": [], "cpu_runs": []}
    for name, fn in fns.items():
        dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            t = time.perf_counter()
            fn()
            dr.sync_thread()
            wall = time.perf_counter() - t
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        execs = sum(k.get("execution_time", 0.0) for k in dr.kernel_history()
                    if k.get("type") == dr.KernelType.JIT) / 1000.0
        out[name]["exec"] = (execs, wall)
    names = list(fns)
    for r in range(repeats):
        for name in names[r % len(names):] + names[:r % len(names)]:
            t, c = time.perf_counter(), time.process_time()
            fns[name]()
            dr.sync_thread()  # the LLVM backend launches asynchronously
            out[name]["runs"].append(time.perf_counter() - t)
            out[name]["cpu_runs"].append(time.process_time() - c)
    for v in out.values():
        v["median"] = statistics.median(v["runs"])
        v["cpu"] = statistics.median(v["cpu_runs"])
    return out


class TwiceTraced:
    """Context manager: every lightcuts shadow ray is traced twice (same ray, same result)."""

    def __enter__(self):
        self.orig = lc_cut.Refiner.visible

        def visible(refiner, ray, active):
            occ1 = refiner.scene.ray_test(ray, active)
            ray2 = mi.Ray3f(ray.o, ray.d, ray.maxt * dr.opaque(mi.Float, 1.0), ray.time,
                            ray.wavelengths)
            occ2 = refiner.scene.ray_test(ray2, active)
            return active & ~(occ1 & occ2)

        lc_cut.Refiner.visible = visible
        return self

    def __exit__(self, *exc):
        lc_cut.Refiner.visible = self.orig


def first_hits(scene, spp: int):
    """The render's first-hit points: batch 0 of lightcuts.integrators.base seeds the sampler with 0 and
    orders lanes by pixel (row-major), spp consecutive lanes per pixel."""
    sensor = scene.sensors()[0]
    film = sensor.film()
    size = film.crop_size()
    n = int(size[0]) * int(size[1]) * spp
    sampler = sensor.sampler().clone()
    sampler.set_sample_count(spp)
    sampler.set_samples_per_wavefront(spp)
    sampler.seed(0, n)
    idx = dr.arange(mi.UInt32, n) // spp
    pos = mi.Vector2u(idx % size[0], idx // size[0])
    pos_f = mi.Vector2f(pos) + sampler.next_2d()
    ray, _ = sensor.sample_ray_differential(0.0, 0.0, pos_f / mi.ScalarVector2f(size),
                                            mi.Point2f(0.5))
    si = scene.ray_intersect(mi.Ray3f(ray))
    dr.eval(si)
    return si


def rays_alone(scene, si, k, group, coherent: bool):
    """k[lane] shadow rays per lane from si towards lights of ``group``; returns the per-lane
    count of occluded rays (evaluated)."""
    n = dr.width(si.p)
    n_lights = len(group)
    lane = dr.arange(mi.UInt32, n)
    active = si.is_valid()

    def cond(i, hits):
        return active & (i < k)

    def body(i, hits):
        m = active & (i < k)
        if coherent:
            j = mi.sample_tea_32(i, mi.UInt32(0x5EED))[0] % n_lights
        else:
            j = mi.sample_tea_32(lane, i)[0] % n_lights
        s = sample_light(group, j, si, m)
        occ = scene.ray_test(s.ray, m)
        hits[m & occ] = hits + 1
        return i + 1, hits

    i = dr.zeros(mi.UInt32, n)
    hits = dr.zeros(mi.UInt32, n)
    i, hits = dr.while_loop((i, hits), cond, body, label="rays_alone")
    dr.eval(hits)
    return hits


def run_config(cfg, args) -> dict:
    scene = lightcuts.load_file(str(SCENES / cfg.scene), res=args.res, spp=args.spp)
    params = {"type": "lightcuts", cfg.count_param: args.lights, "stats": True,
              "progress": False, "threshold": args.threshold}
    pixels = args.res * args.res
    res = {"config": cfg.name, "scene": cfg.scene, "res": args.res, "spp": args.spp}

    # One render first, for the per-pixel ray counts the rays-alone kernels need.
    integ = lightcuts.load_dict(params)
    img = np.array(lightcuts.render(scene, integrator=integ, spp=args.spp))
    st = dict(integ.stats)
    k_img = img[..., 4]  # R, G, B, cut_size, shadow_rays (hdrfilm without alpha)
    rays = int(st["shadow_rays"])
    k_sum = float(k_img.sum()) * args.spp
    if abs(k_sum - rays) > 1e-3 * max(rays, 1):
        print(f"  warning: AOV shadow rays {k_sum:.0f} != stats {rays}", file=sys.stderr)
    integ2 = lightcuts.load_dict(params)

    # Rays alone, from the same first hits, k_p rays per lane.
    lights = light_set_from_scene(scene, args.lights, args.lights, 0)
    group = max(lights.groups.values(), key=len)
    si = first_hits(scene, args.spp)
    k = mi.UInt32(np.repeat(np.rint(k_img.reshape(-1)).astype(np.uint32), args.spp))
    dr.eval(k)
    traced = int(dr.sum(mi.UInt64(dr.select(si.is_valid(), k, 0)))[0])
    hits = {}
    depth = mi.load_dict({"type": "depth"})

    def lc2x():
        with TwiceTraced():
            lightcuts.render(scene, integrator=integ2, spp=args.spp)

    fns = {
        "lc": lambda: lightcuts.render(scene, integrator=integ, spp=args.spp),
        "lc2x": lc2x,
        "rand": lambda: hits.__setitem__("rand", rays_alone(scene, si, k, group, False)),
        "coh": lambda: hits.__setitem__("coh", rays_alone(scene, si, k, group, True)),
        "primary": lambda: mi.render(scene, integrator=depth, spp=args.spp),
    }
    t = timed_interleaved(fns, args.repeats)
    if integ2.stats["shadow_rays"] != rays:
        print(f"  warning: 2x-traced render counted {integ2.stats['shadow_rays']} rays vs "
              f"{rays}", file=sys.stderr)
    paired = statistics.median(b - a for a, b in zip(t["lc"]["runs"], t["lc2x"]["runs"]))
    paired_cpu = statistics.median(b - a for a, b in zip(t["lc"]["cpu_runs"],
                                                           t["lc2x"]["cpu_runs"]))
    for name, v in t.items():
        res[f"{name}_cpu_s"] = v["cpu"]
        res[f"{name}_cpu_runs"] = v["cpu_runs"]
    res["insitu_rays_cpu_s"] = paired_cpu
    res.update(lights=st["total_lights"], shadow_rays=rays, rays_per_pixel=rays / pixels,
               mean_cut=st["mean_cut_size"], max_cut=st["max_cut_size"],
               lc_s=t["lc"]["median"], lc_runs=t["lc"]["runs"], lc_exec_s=t["lc"]["exec"],
               lc_warmup_s=t["lc"]["warmup"], lc2x_s=t["lc2x"]["median"],
               lc2x_runs=t["lc2x"]["runs"], insitu_rays_s=paired,
               primary_s=t["primary"]["median"], primary_runs=t["primary"]["runs"])
    for name in ("rand", "coh"):
        res[f"rays_{name}_s"] = t[name]["median"]
        res[f"rays_{name}_runs"] = t[name]["runs"]
        res[f"rays_{name}_traced"] = traced
        res[f"rays_{name}_occluded"] = float(dr.sum(mi.Float(hits[name]))[0]) / max(traced, 1)
    return res


def report(r) -> str:
    n = r["shadow_rays"]
    lc, lc_c = r["lc_s"], r["lc_cpu_s"]

    def line(label, t, c, rays=None, note=""):
        rate = f"{rays / t / 1e6:7.1f}" if rays and t > 0 else " " * 7
        return (f"  {label:<40s} {t * 1e3:8.1f} {100 * t / lc:6.1f} %  {c * 1e3:8.1f} "
                f"{100 * c / lc_c:6.1f} %  {rate}  {note}")

    out = [f"{r['config']} ({r['scene']}): {r['lights']:,} lights, {r['res']}x{r['res']}, "
           f"{r['spp']} spp; {n:,} shadow rays ({r['rays_per_pixel']:.1f}/px), mean cut "
           f"{r['mean_cut']:.1f}, max cut {r['max_cut']}",
           f"  {'':<40s} {'wall ms':>8s} {'of LC':>8s}  {'CPU ms':>8s} {'of LC':>8s}  "
           f"{'Mrays/s':>7s}  (Mrays/s from wall)"]
    out.append(line("lightcuts render", lc, lc_c, n, f"(warm-up {r['lc_warmup_s']:.2f} s)"))
    out.append(line("lightcuts render, every ray traced 2x", r["lc2x_s"], r["lc2x_cpu_s"]))
    out.append(line("=> in-situ ray cost (2x - 1x, paired)", r["insitu_rays_s"],
                    r["insitu_rays_cpu_s"], n))
    out.append(line("rays alone, random light per ray", r["rays_rand_s"], r["rand_cpu_s"],
                    r["rays_rand_traced"], f"(occluded {100 * r['rays_rand_occluded']:.0f} %)"))
    out.append(line("rays alone, one light per iteration", r["rays_coh_s"], r["coh_cpu_s"],
                    r["rays_coh_traced"], f"(occluded {100 * r['rays_coh_occluded']:.0f} %)"))
    out.append(line("primary only (Mitsuba 'depth')", r["primary_s"], r["primary_cpu_s"]))
    out.append(line("rest = LC - in-situ rays - primary",
                    lc - r["insitu_rays_s"] - r["primary_s"],
                    lc_c - r["insitu_rays_cpu_s"] - r["primary_cpu_s"]))
    out.append(line("rest = LC - rays alone (random) - primary",
                    lc - r["rays_rand_s"] - r["primary_s"],
                    lc_c - r["rand_cpu_s"] - r["primary_cpu_s"]))
    ex, exw = r["lc_exec_s"]
    out.append(f"  kernel execution: {100 * ex / exw:.0f} % of an extra render's wall time "
               f"({ex * 1e3:.1f} of {exw * 1e3:.1f} ms; the rest is Python tracing and launches)")
    out.append(f"  tracing share of the lightcuts render (CPU time): in-situ "
               f"{100 * r['insitu_rays_cpu_s'] / lc_c:.0f} %, rays alone "
               f"{100 * r['coh_cpu_s'] / lc_c:.0f}-{100 * r['rand_cpu_s'] / lc_c:.0f} % "
               f"(coherent-random); wall time: in-situ {100 * r['insitu_rays_s'] / lc:.0f} %, "
               f"rays alone {100 * r['rays_coh_s'] / lc:.0f}-{100 * r['rays_rand_s'] / lc:.0f} %")
    return "\n".join(out)


# The configurations whose light count is the scene's own emitters sampled into point lights:
# the rays-alone kernels rebuild that light set with light_set_from_scene. scaling.py's GI
# lights the scene with VPLs, which that light set does not contain.
SUPPORTED = ("AL", "ALT", "EM")


def parse_configs(ap, text: str) -> list[str]:
    names = [name.strip().upper() for name in text.split(",")]
    for name in names:
        if name not in SUPPORTED:
            ap.error(f"--configs: unknown or unsupported configuration {name!r} "
                     f"(supported: {', '.join(SUPPORTED)})")
    return names


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default=",".join(SUPPORTED),
                    help=f"comma-separated, of {', '.join(SUPPORTED)} (default: all)")
    ap.add_argument("--lights", type=lambda s: parse_counts(s)[0], default=100000,
                    help="point lights (area_samples / env_samples; default: 100k)")
    ap.add_argument("--res", type=int, default=256, help="resolution (default: 256)")
    ap.add_argument("--spp", type=int, default=1,
                    help="samples per pixel (default: 1; above 1, every sample of a pixel traces "
                         "the pixel's mean ray count in the rays-alone runs)")
    ap.add_argument("--repeats", type=int, default=7,
                    help="timed rounds, every measurement once per round (default: 7)")
    ap.add_argument("--threshold", type=float, default=0.02)
    ap.add_argument("--out", default="/tmp/bench_out/refine_split", help="output folder")
    args = ap.parse_args(argv)
    configs = [CONFIGS[name] for name in parse_configs(ap, args.configs)]
    t0 = time.perf_counter()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.node()}, {os.cpu_count()} cores; mitsuba {mi.__version__}, "
          f"drjit {dr.__version__}, {mi.variant()}; medians of {args.repeats} warm runs; "
          f"load average {os.getloadavg()[0]:.2f}\n", flush=True)
    results, texts = [], []
    for cfg in configs:
        r = run_config(cfg, args)
        results.append(r)
        texts.append(report(r))
        print(texts[-1] + "\n", flush=True)
    if results:
        shares = ", ".join(
            f"{r['config']} {100 * r['insitu_rays_cpu_s'] / r['lc_cpu_s']:.0f} % (rays alone "
            f"{100 * r['coh_cpu_s'] / r['lc_cpu_s']:.0f}-"
            f"{100 * r['rand_cpu_s'] / r['lc_cpu_s']:.0f} %)" for r in results)
        dominated = all(r["insitu_rays_cpu_s"] / r["lc_cpu_s"] > 0.5 for r in results)
        summary = (f"in-situ tracing share of the lightcuts render (CPU time): {shares}; "
                   f"'tracing dominates' (> 50 %): {'MET' if dominated else 'NOT MET'}")
        print(summary)
        texts.append(summary)
    total = time.perf_counter() - t0
    print(f"total run time: {total:.0f} s; load average at the end {os.getloadavg()[0]:.2f} "
          f"({os.cpu_count()} cores)")
    (out / "refine_split.txt").write_text("\n\n".join(texts) + "\n")
    with open(out / "refine_split.json", "w") as f:
        json.dump({"args": vars(args), "total_seconds": total, "results": results}, f, indent=1)
    print(f"wrote {out}/refine_split.txt, refine_split.json")


if __name__ == "__main__":
    main()

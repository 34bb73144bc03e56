"""light_tree_path against Mitsuba's `path`: time per camera sample on the one-lamp Cornell
box, and relMSE at equal time on the many-lamps street (issue 18, part 4).

    .venv/bin/python benchmarks/light_tree_path.py                 # 1,000 lamps, 64²
    .venv/bin/python benchmarks/light_tree_path.py --scale 10 --res 128
    .venv/bin/python benchmarks/light_tree_path.py --quick         # smoke test (tiny sizes)

(a) ``scenes/cornell_box.xml`` at ``--cb-res``² and ``--cb-spp``, each integrator warmed up
    once (kernels compiled), then ``--repeats`` frames of each, interleaved so that load
    drifts hit both alike; the median frame time over res² · spp camera samples. Both trace
    full paths (``max_depth`` -1, Russian roulette from depth 5, Mitsuba's defaults).
(b) The street of ``scenes/make_many_lamps.py`` at ``--scale`` K (K × 1,000 spherical lamps;
    K > 1 is written to ``--out``) at ``--res``², ``--max-depth`` as given to both (default
    -1: full paths); light_tree_path once per ``--split`` value (adaptive splitting), and
    with the first split value once per ``--emission-spp`` value (its emission rays a pixel);
    ``--hide-emitters`` gives both (and the reference) ``hide_emitters``: camera rays that
    hit sub-pixel lamps carry a pixel-coverage noise that both integrators share, that
    next-event estimation cannot lower and that a reference of a few times the frames' spp
    cannot resolve (a pixel whose reference is 0 catching one lamp hit dominates relMSE);
    ``--ref-emission-spp`` N resolves them instead: the reference is then the emitters-hidden
    one plus that directly seen emission from N camera rays a pixel (``path`` at
    ``max_depth`` 1: one ray cast a sample, ~7× cheaper than a full path on the street).
    Reference: `light_tree_path` (unbiased, the same expectation as `path`:
    tests/test_light_tree_path.py) at ``--ref-spp``, in passes of at most 1,024 spp with
    their own seeds, cached in ``--out``. Every spp of ``--spp`` renders once per seed of
    ``--seeds`` for each integrator (interleaved), frame time measured around ``mi.render``
    (the traced kernels' launch, so the per-frame tracing of the emitters' code counts too).
    Each (integrator, spp) first renders ``--warm`` frames untimed (default 2): the kernels compiled and, for
    light_tree_path, its frame recorded (it traces a configuration's first frame, records the
    second with dr.freeze and replays the later ones), as for a user rendering a loaded scene again; ``path``
    re-traces every frame (``--freeze-path`` wraps its ``mi.render`` in ``dr.freeze`` too, as
    a user could). Frame times are the process's CPU time (``--clock cpu``, all threads: on
    a loaded machine wall time measures the neighbours) or wall time (``--clock wall``).
    relMSE is ``lightcuts.tools.compare.rel_mse`` (mean of (x − ref)² / (ref² + 0.01)), the
    median over seeds. "path @ equal time": path's frame time fitted as a + b · spp, so a
    light_tree_path row's time t buys path (t − a) / b samples, at which path's relMSE is
    interpolated log-log between its measured spp (as c / spp beyond them, marked '*'); the
    ratio is that over light_tree_path's relMSE. "relMSE·s": the ratio of relMSE × frame time
    at the same spp (inverse efficiencies; equal time if relMSE ∝ 1 / time, i.e. without the
    per-frame cost of tracing the emitters' code, which favours neither).
"""
from __future__ import annotations

import argparse
import math
import pathlib
import statistics
import sys
import time

import drjit as dr
import lightcuts
import mitsuba as mi
import numpy as np

from lightcuts.plugins.light_tree_path import no_collection
from lightcuts.tools.compare import rel_mse

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import time_to_error  # noqa: E402  (the scaled street and its generator)

ROOT = pathlib.Path(__file__).resolve().parents[1]
PASS_SPP = 1024
CLOCK = {"cpu": time.process_time, "wall": time.perf_counter}
clock = time.process_time


def street(scale: int, out: pathlib.Path) -> pathlib.Path:
    if scale == 1:
        return ROOT / "scenes" / "stress" / "many_lamps.xml"
    return time_to_error.street(scale, out)


def integrator(name: str, max_depth: int, hide_emitters: bool = False):
    return mi.load_dict({"type": name, "max_depth": max_depth, "hide_emitters": hide_emitters})


def timed_render(scene, integ, spp, seed=0):
    t = clock()
    img = integ(scene, spp, seed) if callable(integ) else \
        mi.render(scene, integrator=integ, spp=spp, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    return np.array(img, np.float64), clock() - t


def frozen_path(integ):
    """``mi.render`` with ``integ`` in ``dr.freeze`` (the seed opaque): a user's frozen path."""
    @dr.freeze
    def render(scene, spp, seed):
        img = mi.render(scene, integrator=integ, spp=spp, seed=seed)
        # as light_tree_path does: the sampler's state left behind is a fresh one, not a
        # lazy function of the path loop that the frozen function would evaluate again
        scene.sensors()[0].sampler().seed(0, 1)
        return img

    def call(scene, spp, seed):
        with no_collection():
            return render(scene, spp, dr.opaque(mi.UInt32, seed))
    return call


def warm(scene, integs, spp, frames):
    for integ in integs:
        for k in range(frames):
            timed_render(scene, integ, spp, seed=100 + k)


def cornell(args):
    scene = mi.load_file(str(ROOT / "scenes" / "cornell_box.xml"), res=args.cb_res,
                         spp=args.cb_spp)
    names = ("path", "light_tree_path")
    integs = {n: integrator(n, -1) for n in names}
    times = {n: [] for n in names}
    warm(scene, integs.values(), args.cb_spp, args.warm)
    for r in range(args.repeats):
        for n in (names if r % 2 == 0 else names[::-1]):
            times[n].append(timed_render(scene, integs[n], args.cb_spp, seed=2 + r)[1])
    samples = args.cb_res ** 2 * args.cb_spp
    print(f"## (a) Cornell box, {args.cb_res}² × {args.cb_spp} spp, median of {args.repeats}, "
          f"{args.clock} time; "
          f"`uptime`: {load()}")
    print("| integrator | frame s | ns / camera sample | × path |")
    print("|---|---|---|---|")
    base = statistics.median(times["path"])
    for n in names:
        t = statistics.median(times[n])
        print(f"| {n} | {t:.3f} | {1e9 * t / samples:.1f} | {t / base:.2f} |")
    print()
    return base, statistics.median(times["light_tree_path"])


def accumulated(scene, integ, spp: int, seed0: int, cached: pathlib.Path) -> np.ndarray:
    """``integ``'s image at ``spp`` in passes of at most PASS_SPP with their own seeds, cached
    in ``cached``."""
    if cached.exists():
        return np.load(cached)
    acc = 0.0
    for k in range(max(1, math.ceil(spp / PASS_SPP))):
        n = min(PASS_SPP, spp - k * PASS_SPP)
        acc = acc + n * timed_render(scene, integ, n, seed=seed0 + k)[0]
    img = (acc / spp)[..., :3]
    np.save(cached, img)
    return img


def reference(scene, file, args):
    """(the street's reference (module doc), the pixels that see a lamp directly or None);
    with ``--ref-emission-spp`` N the directly seen emission apart: ``light_tree_path`` with
    ``hide_emitters`` at ``--ref-spp`` plus ``path`` at ``max_depth`` 1 (camera rays that only
    evaluate the emission they hit) at N spp."""
    stem = f"{file.stem}_ltp_ref_{args.res}_{args.ref_spp}_d{args.max_depth}"
    apart = args.ref_emission_spp > 0 and not args.hide_emitters
    hidden = args.hide_emitters or apart
    rest = accumulated(scene, integrator("light_tree_path", args.max_depth, hidden),
                       args.ref_spp, 10_000, args.out / f"{stem}{'_hidden' if hidden else ''}.npy")
    if not apart:
        return rest, None
    cached = args.out / f"{file.stem}_emission_ref_{args.res}_{args.ref_emission_spp}.npy"
    seen = accumulated(scene, integrator("path", 1), args.ref_emission_spp, 20_000, cached)
    return rest + seen, seen.max(-1) > 0


def path_at_time(spps, rows, t):
    """path's relMSE at frame time t: its frame time fitted as a + b · spp (least squares,
    b > 0), so t buys spp* = (t − a) / b samples; its relMSE at spp* interpolated log-log
    between the measured spp, as c / spp beyond them. (relMSE, extrapolated), or (None, _)
    where t is below path's fixed per-frame cost a."""
    x = np.array(spps, np.float64)
    y = np.array([r[0] for r in rows])
    b, a = np.polyfit(x, y, 1) if len(x) > 1 else (y[0] / x[0], 0.0)
    b = max(b, 1e-12)
    spp = (t - a) / b
    if spp <= 0:
        return None, True
    lx, le = np.log(x), np.log([r[1] for r in rows])
    ls = math.log(spp)
    if lx[0] <= ls <= lx[-1]:
        return float(np.exp(np.interp(ls, lx, le))), False
    k = 0 if ls < lx[0] else -1
    return float(np.exp(le[k] + lx[k] - ls)), True


def street_table(args):
    file = street(args.scale, args.out)
    scene = mi.load_file(str(file), res=args.res, spp=4)
    t0 = time.perf_counter()
    ref, seen = reference(scene, file, args)
    apart = f" + emission {args.ref_emission_spp} spp" if seen is not None else ""
    print(f"## (b) {file.name} (scale {args.scale}), {args.res}², max_depth {args.max_depth}"
          f"{', emitters hidden' if args.hide_emitters else ''}; "
          f"{args.clock} time{', path frozen' if args.freeze_path else ''}; "
          f"reference light_tree_path {args.ref_spp} spp{apart} "
          f"({time.perf_counter() - t0:.0f} s or cached); {len(args.seeds)} seed(s); "
          f"`uptime`: {load()}")
    # path, then light_tree_path with each --split value, then with each --emission-spp
    configs = [("path", {})] + [("light_tree_path", {"split": v}) for v in args.split] + \
        [("light_tree_path", {"split": args.split[0], "emission_spp": m})
         for m in args.emission_spp]
    integs = [mi.load_dict({"type": t, "max_depth": args.max_depth,
                            "hide_emitters": args.hide_emitters, **p}) for t, p in configs]
    if args.freeze_path:
        integs[0] = frozen_path(integs[0])
    res = [{} for _ in configs]
    for spp in args.spp:
        warm(scene, integs, spp, args.warm)
        for si, seed in enumerate(args.seeds):
            order = range(len(configs)) if si % 2 == 0 else reversed(range(len(configs)))
            for c in order:
                img, t = timed_render(scene, integs[c], spp, seed=seed * 7919 + spp)
                res[c].setdefault(spp, []).append((t, rel_mse(img[..., :3], ref),
                                                   seen_share(img, ref, seen)))
    rows = [[tuple(statistics.median(x) for x in zip(*v)) for spp, v in sorted(r.items())]
            for r in res]
    spps = sorted(res[0])
    print("| spp | integrator | frame s | relMSE | path/this @ equal spp | "
          "path relMSE @ this time | path/this @ equal time | path/this relMSE·s | "
          "relMSE share of lamp-seeing pixels |")
    print("|---|---|---|---|---|---|---|---|---|")
    ratios = {}
    for k, spp in enumerate(spps):
        p = rows[0][k]
        print(f"| {spp} | path | {p[0]:.2f} | {p[1]:.4g} | | | | | {share(p)} |")
        for c in range(1, len(configs)):
            q = rows[c][k]
            e, extra = path_at_time(spps, rows[0], q[0])
            label = " ".join(f"{k}={v}" for k, v in configs[c][1].items())
            ratios.setdefault(label, []).append(None if e is None else e / q[1])
            eq = "— (below path's per-frame cost) | —" if e is None else \
                f"{e:.4g}{'*' if extra else ''} | {e / q[1]:.1f}"
            print(f"| {spp} | light_tree_path {label} | {q[0]:.2f} | "
                  f"{q[1]:.4g} | {p[1] / q[1]:.1f} | {eq} | {p[0] * p[1] / (q[0] * q[1]):.1f} | "
                  f"{share(q)} |")
    # the lamp hits make relMSE heavy-tailed over seeds: the medians above hide how much
    print("\nrelMSE per seed (in --seeds order):")
    for c, (t, p) in enumerate(configs):
        label = " ".join(f"{k}={v}" for k, v in p.items())
        for spp in spps:
            print(f"- {t} {label} {spp} spp: " + ", ".join(f"{v[1]:.4g}" for v in res[c][spp]))
    print(f"\n`uptime` after: {load()}\n")
    return ratios


def seen_share(img, ref, seen):
    """The share of the frame's relMSE in the pixels that see a lamp directly (NaN without
    that mask)."""
    if seen is None or not seen.any():
        return math.nan
    return rel_mse(img[seen], ref[seen]) * seen.mean() / max(rel_mse(img, ref), 1e-30)


def share(row):
    return "—" if math.isnan(row[2]) else f"{100 * row[2]:.0f}%"


def load():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    ap.add_argument("--scale", type=int, default=1)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=lambda s: [int(v) for v in s.split(",")],
                    default=[16, 64, 256, 1024])
    ap.add_argument("--seeds", type=lambda s: [int(v) for v in s.split(",")], default=[1, 2])
    ap.add_argument("--ref-spp", type=int, default=16384)
    ap.add_argument("--ref-emission-spp", type=int, default=0,
                    help="the reference's directly seen emission apart, from this many camera "
                         "rays a pixel that evaluate emission only (0: in the reference's spp)")
    ap.add_argument("--max-depth", type=int, default=-1)
    ap.add_argument("--split", type=lambda s: [float(v) for v in s.split(",")],
                    default=[0.0, 0.25], help="light_tree_path split values to compare")
    ap.add_argument("--emission-spp", type=lambda s: [int(v) for v in s.split(",")],
                    default=[], help="light_tree_path emission_spp values to compare (with "
                                     "the first split value)")
    ap.add_argument("--cb-res", type=int, default=128)
    ap.add_argument("--cb-spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--clock", choices=tuple(CLOCK), default="cpu")
    ap.add_argument("--warm", type=int, default=2, help="untimed frames per integrator and spp")
    ap.add_argument("--freeze-path", action="store_true",
                    help="path's frames in dr.freeze too (recorded, then replayed)")
    ap.add_argument("--hide-emitters", action="store_true",
                    help="both integrators (and the reference) with hide_emitters: without the "
                         "camera rays that hit sub-pixel lamps, whose pixel-coverage noise both "
                         "share and next-event estimation cannot lower")
    ap.add_argument("--skip-cornell", action="store_true")
    ap.add_argument("--skip-street", action="store_true")
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("/tmp/bench_out/light_tree_path"))
    args = ap.parse_args(argv)
    global clock
    clock = CLOCK[args.clock]
    if args.quick:
        args.res, args.spp, args.seeds, args.ref_spp = 8, [4], [1], 16
        args.cb_res, args.cb_spp, args.repeats = 8, 4, 1
        args.split, args.warm, args.ref_emission_spp = [0.0], 0, 16
        args.emission_spp = [16]
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.skip_cornell:
        cornell(args)
    if not args.skip_street:
        street_table(args)


if __name__ == "__main__":
    main()

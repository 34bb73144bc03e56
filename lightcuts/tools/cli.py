"""Command line: ``lightcuts render SCENE.xml -o out.exr [--spp N] [-D key=value ...]
[--integrator NAME [-P key=value ...]] [--sensor K]``.

Renders with the scene's own integrator (the shipped scenes default to ``lightcuts``) or,
with ``--integrator``, with one of the registered integrators (:data:`lightcuts.plugins.INTEGRATORS`) built from the ``-P`` parameters in
its place — the scene file is not touched, so a downloaded scene with ``<integrator
type="path">`` renders as it is, with its own sensor, film and sampler. Writes the image (EXR
with every film channel; a PNG preview with ``--png`` or a ``.png`` output) and prints a
one-line summary.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from lightcuts.plugins import INTEGRATORS


def _parse_pairs(items: list[str], flag: str) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} expects key=value, got {item!r}")
        out[key] = value
    return out


def _parse_defines(items: list[str]) -> dict[str, str]:
    return _parse_pairs(items, "-D")


def typed_value(text: str) -> bool | int | float | str:
    """A ``-P`` value as the plugins' Params read it: true/false, an integer, a number, else
    the text (``lightcuts.params``: an integer is accepted where a number is expected)."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_params(items: list[str]) -> dict[str, bool | int | float | str]:
    return {k: typed_value(v) for k, v in _parse_pairs(items, "-P").items()}


def sensor_index(scene, index: int) -> int:
    """``index`` checked against the scene's sensors."""
    count = len(scene.sensors())
    if not 0 <= index < count:
        raise ValueError(f"--sensor {index} is out of range: the scene has {count} "
                         f"sensor{'s' if count != 1 else ''} (0..{count - 1})")
    return index


def _positive_threshold(text: str) -> float:
    value = float(text)
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def _antialiased(bitmap, threshold: float):
    """``bitmap`` with MLAA (lightcuts.image.mlaa) applied to its RGB; other channels as they are."""
    import mitsuba as mi
    import numpy as np

    from lightcuts.image.mlaa import mlaa

    arr = np.array(bitmap)
    arr[..., :3] = mlaa(arr[..., :3], threshold)
    return mi.Bitmap(arr, bitmap.pixel_format(), [f.name for f in bitmap.struct_()])


def write_outputs(film, out: str, png: bool, mlaa_threshold: float | None = None) -> list[str]:
    import mitsuba as mi

    bitmap = film.bitmap()
    if mlaa_threshold is not None:
        bitmap = _antialiased(bitmap, mlaa_threshold)
    written = []
    root, ext = os.path.splitext(out)
    if ext.lower() == ".png":
        png, out = True, None
    if out:
        bitmap.write(out)
        written.append(out)
    if png:
        import numpy as np

        rgb = mi.Bitmap(np.ascontiguousarray(np.array(bitmap)[..., :3]))
        preview = rgb.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
        preview.write(root + ".png")
        written.append(root + ".png")
    return written


def summary(sensor, integrator, seconds: float) -> str:
    size = sensor.film().crop_size()
    parts = [f"{size[0]}x{size[1]}"]
    stats = getattr(integrator, "stats", None) or {}
    if "lights" in stats:
        # An empty light set: stochastic lightcuts lit by an environment it samples itself.
        parts.append("lights " + (", ".join(f"{k} {v}" for k, v in stats["lights"].items())
                                  or "none (environment sampled)"))
        parts.append(f"shadow rays {stats['shadow_rays']:,} ({stats['mean_shadow_rays']:.1f}/sample)")
    if "mean_cut_size" in stats:
        parts.append(f"cut mean {stats['mean_cut_size']:.1f} max {stats['max_cut_size']}")
    if "build_seconds" in stats:
        parts.append(f"build {stats['build_seconds']:.2f} s")
    parts.append(f"{seconds:.2f} s")
    return ", ".join(parts)


def cmd_render(args) -> int:
    import lightcuts

    params = parse_params(args.param)
    if params and not args.integrator:
        raise ValueError("-P sets the parameters of --integrator's plugin; without "
                         "--integrator the scene's own integrator is used as written")
    scene = lightcuts.load_file(args.scene, **_parse_defines(args.define))
    sensor = scene.sensors()[sensor_index(scene, args.sensor)]
    # The plugin's own ValueError names a parameter it refuses (argparse checks the name).
    integrator = (lightcuts.load_dict({"type": args.integrator, **params}) if args.integrator
                  else scene.integrator())
    if args.stats:
        if not hasattr(integrator, "collect_stats"):
            raise ValueError("--stats needs a lightcuts integrator (linear, lightcuts, ...)")
        integrator.collect_stats = True
    t = time.perf_counter()
    lightcuts.render(scene, integrator=integrator, sensor=sensor, spp=args.spp or 0,
                     seed=args.seed)
    seconds = time.perf_counter() - t
    from lightcuts.image.mlaa import DEFAULT_THRESHOLD

    mlaa_threshold = args.mlaa_threshold or (DEFAULT_THRESHOLD if args.mlaa else None)
    written = write_outputs(sensor.film(), args.output, args.png, mlaa_threshold)
    mlaa_note = f", MLAA threshold {mlaa_threshold}" if mlaa_threshold else ""
    print(f"{', '.join(written)}: {summary(sensor, integrator, seconds)}{mlaa_note}")
    return 0


def cmd_compare(args) -> int:
    import lightcuts.tools.compare as compare

    if args.integrator is None:
        args.integrator = ",".join(INTEGRATORS)
    integrators = tuple(v for v in args.integrator.split(",") if v)
    unknown = [v for v in integrators if v not in INTEGRATORS]
    if unknown or not integrators:
        raise ValueError(f"--integrator {args.integrator!r}: expected a comma-separated "
                         f"subset of {','.join(INTEGRATORS)}")
    params = parse_params(args.param)
    started = []

    def log(line):  # the table's header once the options have passed compare's checks
        if not started:
            print(compare.header())
            started.append(True)
        print(line)

    compare.compare(args.scene, args.out, _parse_defines(args.define), vpls=args.vpls,
                    lights=args.lights, ref_spp=args.ref_spp, repeats=args.repeats,
                    spp=args.spp, lc_lights=[int(v) for v in args.lc_lights.split(",") if v],
                    sensor=args.sensor, integrators=integrators, params=params, log=log)
    print(f"written: {args.out}/results.csv, results.json, error_vs_time.png")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lightcuts", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a Mitsuba XML scene")
    r.add_argument("scene")
    r.add_argument("-o", "--output", default="out.exr", help="output EXR (or .png)")
    r.add_argument("--spp", type=int, default=0, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, default=0, help="sampler seed")
    r.add_argument("--png", action="store_true", help="also write a PNG preview")
    r.add_argument("--stats", action="store_true",
                   help="add per-pixel statistics channels (cut_size, shadow_rays) to the EXR")
    r.add_argument("--mlaa", action="store_true",
                   help="morphological antialiasing of the RGB before writing (lightcuts.image.mlaa)")
    r.add_argument("--mlaa-threshold", type=_positive_threshold, default=None, metavar="T",
                   help="MLAA edge contrast on x/(1+x) values (implies --mlaa; default 0.1)")
    r.add_argument("-D", dest="define", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter override, like mitsuba -D")
    r.add_argument("--integrator", choices=INTEGRATORS, default=None,
                   help="render with this plugin instead of the scene's own integrator")
    r.add_argument("-P", dest="param", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter of --integrator's plugin (true/false, number or text)")
    r.add_argument("--sensor", type=int, default=0, metavar="K",
                   help="render the scene's K-th sensor (default 0)")
    r.set_defaults(func=cmd_render)
    c = sub.add_parser("compare", help="error against run time: path and the many-light "
                                       "integrators")
    c.add_argument("scene")
    c.add_argument("--out", default="compare_out", help="output folder (reference cached there)")
    c.add_argument("--vpls", type=int, default=0, help="light paths for VPLs (0: direct only)")
    c.add_argument("--lights", type=int, default=16384, help="area_samples / env_samples")
    c.add_argument("--ref-spp", type=int, default=4096, help="reference path tracer spp")
    c.add_argument("--repeats", type=int, default=3, help="timed runs per configuration")
    c.add_argument("--spp", type=int, default=0, help="spp of linear/ward/lightcuts")
    c.add_argument("--lc-lights", default="", metavar="N,N,...",
                   help="also lightcuts at 2%% with these light counts")
    c.add_argument("-D", dest="define", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--integrator", default=None, metavar="NAME,...",
                   help="which of linear, ward, lightcuts, stochastic_lightcuts, light_tree_path "
                        "run besides path (default: all)")
    c.add_argument("-P", dest="param", action="append", default=[],
                   metavar="[PLUGIN.]KEY=VALUE",
                   help="a parameter of every compared light-set plugin (prefixed: of "
                        "PLUGIN's only)")
    c.add_argument("--sensor", type=int, default=0, metavar="K", help="the scene's K-th sensor")
    c.set_defaults(func=cmd_compare)
    # commands of layers built on the engine (e.g. `animate`), which the engine never imports
    from importlib.metadata import entry_points

    for ep in entry_points(group="lightcuts.commands"):
        try:
            ep.load()(sub)
        except Exception as e:  # a broken layer must not take `render` down with it
            print(f"lightcuts: warning: command '{ep.name}' ({ep.value}) not loaded: {e}",
                  file=sys.stderr)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"lightcuts: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``lightcuts animate``: a crowd animation (crowd/animate.py) from the command line.

The engine CLI loads this through the ``lightcuts.commands`` entry point (pyproject.toml) and
calls :func:`register` with its subparsers; the engine never imports ``crowd`` by name.
``-P key=value`` sets any CrowdConfig field without an option of its own, typed from the
dataclass field (int, float, bool, ``none`` for an optional, ``a,b,c`` for a tuple).
"""
from __future__ import annotations

import sys
import typing
import warnings

from . import camera, lights
from .config import LOW_FLICKER, CrowdConfig

#: CrowdConfig fields that have an option of their own (``--res`` sets width and height)
_OPTION_FIELDS = ("scene", "agents", "agent_mesh", "agent_up", "agent_height", "region", "up",
                  "frames", "spp", "seed", "mlaa", "threshold_map", "stable")
_BOOLS = {"true": True, "1": True, "yes": True, "on": True,
          "false": False, "0": False, "no": False, "off": False}


def register(sub) -> None:
    p = sub.add_parser("animate", help="render a crowd animation (frames, statistics, video)",
                       description="Render a crowd animation: frame_NNNN.exr/.png, frames.csv, "
                                   "frames.json and animation.mp4 in --out.")
    p.add_argument("scene", nargs="?", help="Mitsuba XML environment (default: a Cornell box)")
    p.add_argument("--agents", type=int, help="number of agents")
    p.add_argument("--agent-mesh", metavar="MESH[,MESH...]",
                   help="agent models, each an OBJ/PLY file or a walk cycle (a folder, or a "
                        "pattern like walk_%%02d.obj); each agent gets one (default: a cube)")
    p.add_argument("--agent-up", choices=("y", "z"), help="the agent mesh's up axis (y)")
    p.add_argument("--agent-height", type=float, metavar="H",
                   help="every agent this tall, in world units (default: automatic radius)")
    p.add_argument("--region", metavar="SHAPE",
                   help="ground shape: id, index or mesh file name (default: id 'floor', else "
                        "the largest upward-facing surface)")
    p.add_argument("--up", choices=("y", "z"), help="the scene's up axis (default: the camera's)")
    p.add_argument("--camera-path", metavar="F,OX,OY,OZ,TX,TY,TZ;...",
                   help="look-at keyframes at frames F, interpolated (default: the scene's)")
    p.add_argument("--light-path", dest="light_paths", action="append", metavar="E:F,X,Y,Z;...",
                   help="emitter E (id or index) moved to centre (X, Y, Z) at frame F, "
                        "interpolated; repeatable (default: lights stand still)")
    p.add_argument("--frames", type=int, help="number of frames")
    p.add_argument("--res", metavar="WxH", help="image size, e.g. 256x256")
    p.add_argument("--spp", type=int, help="samples per pixel")
    p.add_argument("--seed", type=int, help="seed of motion and lights")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--resume", action="store_true",
                   help="keep the complete frames in DIR and render the missing ones")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="local Dask worker processes (default: serial on up to 7 cores "
                            "or 15 frames, else one per 4 cores and 8 frames; 1: serial)")
    where.add_argument("--cluster", metavar="ADDRESS",
                       help="existing Dask scheduler (DIR must be shared with its workers)")
    p.add_argument("--no-mlaa", dest="mlaa", action="store_false", default=None,
                   help="no morphological antialiasing")
    p.add_argument("--no-map", dest="threshold_map", action="store_false", default=None,
                   help="no threshold map: the constant threshold everywhere")
    p.add_argument("--random-vpls", dest="stable", action="store_false", default=None,
                   help="no temporally stable VPLs (no candidates, random representatives)")
    p.add_argument("--low-flicker", action="store_true",
                   help="settings whose frames flicker ~3x less than a 1-spp frame's, at ~4x "
                        "the CPU of the defaults (2.5-2.9x): " + ", ".join(
                            f"{k}={v}" for k, v in LOW_FLICKER.items()) + "; -P overrides each")
    p.add_argument("-P", dest="params", action="append", default=[], metavar="KEY=VALUE",
                   help="any other CrowdConfig field, e.g. -P t_max=0.08 -P atten_dynamic=0,0,1")
    p.set_defaults(func=run)


def run(args) -> int:
    from .animate import CrowdWarning, animate

    def show(message, category, *rest):
        print(f"lightcuts: warning: {message}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.simplefilter("always", CrowdWarning)
        warnings.showwarning = show
        s = animate(config_from_args(args), args.out, workers=args.workers,
                    cluster=args.cluster, resume=args.resume)
    start = f" (Dask start-up {s['cluster_seconds']:.1f} s)" if s["cluster_seconds"] else ""
    print(f"{s['out_dir']}: {len(s['rendered'])} frames rendered, {len(s['skipped'])} kept, "
          f"{s['seconds']:.1f} s{start}; {s['video']}")
    return 0


def config_from_args(args) -> CrowdConfig:
    values = {name: getattr(args, name) for name in _OPTION_FIELDS
              if getattr(args, name) is not None}
    if args.res is not None:
        values["width"], values["height"] = _parse_res(args.res)
    if args.camera_path is not None:
        values["camera_path"] = camera.parse(args.camera_path)
    if args.light_paths:
        values["light_paths"] = lights.check([lights.parse(t) for t in args.light_paths])
    params = {}
    for item in args.params:
        key, value = _parse_param(item)
        if key in values:
            raise ValueError(f"-P {key}: already set by its own option")
        params[key] = value
    preset = LOW_FLICKER if args.low_flicker else {}
    return CrowdConfig(**{**preset, **values, **params})


def _parse_res(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit()):
        raise ValueError(f"--res {text!r}: expected WxH, e.g. 256x256")
    return int(w), int(h)


def _parse_param(item: str):
    hints = typing.get_type_hints(CrowdConfig)
    key, sep, text = item.partition("=")
    if not sep:
        raise ValueError(f"-P expects KEY=VALUE, got {item!r}")
    if key not in hints:
        raise ValueError(f"-P {key}: unknown parameter; valid: {', '.join(hints)}")
    return key, _typed(key, text, hints[key])


def _typed(name: str, text: str, hint):
    args = typing.get_args(hint)
    try:
        if type(None) in args:
            inner = next(a for a in args if a is not type(None))
            return None if text.lower() == "none" else _typed(name, text, inner)
        if typing.get_origin(hint) is tuple:
            parts = text.split(",")
            if len(parts) != len(args):
                raise ValueError(text)
            return tuple(_typed(name, part, a) for part, a in zip(parts, args))
        if hint is bool:
            return _BOOLS[text.lower()]
        return hint(text)
    except (ValueError, KeyError):
        kind = ("true or false" if hint is bool else
                hint.__name__ if typing.get_origin(hint) is None else str(hint))
        raise ValueError(f"-P {name}={text!r}: expected {kind}") from None

"""Renders the README's crowd figures: a frame of the default crowd with its direct and
indirect layers, the feeler-ray threshold map and the cut size per pixel; with ``--example``,
the README example's frame instead: a scene as a user downloads it (a Cornell box with two
boxes and no ids, written here as :data:`EXAMPLE_XML`), capsule agents (a PLY), a moving light.

    .venv/bin/python benchmarks/crowd_figure.py [--agents 36] [--res 256] [--out docs]
    .venv/bin/python benchmarks/crowd_figure.py --example [--res 256] [--out docs]

Writes <out>/crowd_frame.png (or crowd_example.png) and prints the frame's statistics.
"""
from __future__ import annotations

import argparse
import pathlib

import lightcuts  # noqa: F401  (LLVM and the variant first)
import matplotlib
import numpy as np

from crowd.config import CrowdConfig
from crowd.frame import FrameRenderer

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]

_WALL = '<shape type="rectangle"><transform name="to_world">{}</transform><bsdf type="diffuse">' \
    '<rgb name="reflectance" value="{}"/></bsdf>{}</shape>'
_WHITE = "0.725, 0.71, 0.68"
#: a Cornell box as downloaded scenes have it: no ids, two boxes on the floor, z-up
EXAMPLE_XML = "\n".join([
    '<scene version="3.0.0">',
    '<sensor type="perspective"><float name="fov" value="40"/><transform name="to_world">'
    '<lookat origin="0, -2.6, 0.9" target="0, 0, -0.55" up="0, 0, 1"/></transform>'
    '<film type="hdrfilm"><integer name="width" value="64"/><integer name="height" '
    'value="64"/></film></sensor>',
    _WALL.format('<translate z="-1"/>', _WHITE, ""),
    _WALL.format('<rotate x="1" angle="180"/><translate z="1"/>', _WHITE, ""),
    _WALL.format('<rotate x="1" angle="90"/><translate y="1"/>', _WHITE, ""),
    _WALL.format('<rotate y="1" angle="90"/><translate x="-1"/>', "0.63, 0.065, 0.05", ""),
    _WALL.format('<rotate y="1" angle="-90"/><translate x="1"/>', "0.14, 0.45, 0.091", ""),
    _WALL.format('<scale x="0.25" y="0.25"/><rotate x="1" angle="180"/><translate z="0.998"/>',
                 "0, 0, 0", '<emitter type="area"><rgb name="radiance" value="14, 10, 4"/>'
                 "</emitter>"),
    '<shape type="cube"><transform name="to_world"><scale x="0.25" y="0.25" z="0.3"/>'
    '<rotate z="1" angle="20"/><translate x="-0.45" y="0.3" z="-0.7"/></transform>'
    f'<bsdf type="diffuse"><rgb name="reflectance" value="{_WHITE}"/></bsdf></shape>',
    '<shape type="cube"><transform name="to_world"><scale x="0.2" y="0.2" z="0.6"/>'
    '<rotate z="1" angle="-15"/><translate x="0.5" y="0.45" z="-0.4"/></transform>'
    f'<bsdf type="diffuse"><rgb name="reflectance" value="{_WHITE}"/></bsdf></shape>',
    "</scene>"])
#: the README example's command line (its scene and mesh in the current folder)
EXAMPLE = ("cbox.xml --agent-mesh capsule.ply --agent-up z --agents 40 --frames 24"
           " --res {res}x{res} --light-path '0:0,-0.4,0,0.998;23,0.4,0,0.998' --out out/cbox")


def srgb(x):
    x = np.clip(x, 0, None)
    return np.clip(np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055),
                   0, 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", type=int, default=36)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--frame", type=int, default=12)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    ap.add_argument("--example", action="store_true", help="the README example's frame")
    a = ap.parse_args(argv)
    if a.example:
        return example(a.res, a.frame, pathlib.Path(a.out))
    config = CrowdConfig(agents=a.agents, width=a.res, height=a.res, frames=a.frame + 1)
    res = FrameRenderer(config).render(a.frame)
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.4), constrained_layout=True)
    # MLAA runs on one-sample frames only (crowd.frame)
    mlaa = config.mlaa and config.direct_spp * config.gather_points == 1
    for ax, (name, img) in zip(axes, (("frame (MLAA)" if mlaa else "frame", res.rgb),
                                      ("direct", res.layers["direct"]),
                                      ("indirect (VPLs)", res.layers["indirect"]))):
        ax.imshow(srgb(img))
        ax.set_title(name)
    im = axes[3].imshow(res.layers["threshold"], cmap="viridis",
                        vmin=config.t_min, vmax=config.t_max)
    axes[3].set_title("threshold map (indirect)")
    fig.colorbar(im, ax=axes[3], shrink=0.8)
    im = axes[4].imshow(res.layers["cut_size"], cmap="magma")
    axes[4].set_title(f"cut size, both passes (mean {res.stats['mean_cut_size']:.0f})")
    fig.colorbar(im, ax=axes[4], shrink=0.8)
    for ax in axes:
        ax.set_axis_off()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "crowd_frame.png", dpi=64)
    s = res.stats
    print(f"{out / 'crowd_frame.png'}: VPLs {s['vpls_static']:,} static / "
          f"{s['vpls_dynamic']:,} on agents, shadow rays/px {s['shadow_rays_per_pixel']:.0f}, "
          + ", ".join(f"{k} {s[k]:.2f} s" for k in ("direct", "vpls", "map", "indirect")))


def example(res: int, frame: int, out: pathlib.Path) -> None:
    """The README example (:data:`EXAMPLE`) run as the command line would, one frame saved."""
    import os
    import shlex
    import tempfile

    from crowd import cli
    from crowd_pipeline import capsule_ply

    with tempfile.TemporaryDirectory() as folder:
        pathlib.Path(folder, "cbox.xml").write_text(EXAMPLE_XML)
        # the capsule stored z-up, as many downloaded meshes are
        capsule_ply(os.path.join(folder, "capsule.ply"), 12, 24, z_up=True)
        parser = argparse.ArgumentParser()
        cli.register(parser.add_subparsers())
        here = os.getcwd()
        os.chdir(folder)
        try:
            args = parser.parse_args(["animate", *shlex.split(EXAMPLE.format(res=res))])
            r = FrameRenderer(cli.config_from_args(args))
            print("".join(f"{w}\n" for w in r.warnings), end="")
            res_ = r.render(frame)
        finally:
            os.chdir(here)
    out.mkdir(parents=True, exist_ok=True)
    plt.imsave(out / "crowd_example.png", srgb(res_.rgb))
    s = res_.stats
    print(f"{out / 'crowd_example.png'}: frame {frame}, {s['vpls_static']:,} static / "
          f"{s['vpls_dynamic']:,} agent VPLs, mean cut {s['mean_cut_size']:.0f}, "
          f"shadow rays/px {s['shadow_rays_per_pixel']:.0f}")


if __name__ == "__main__":
    main()

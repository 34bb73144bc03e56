"""Renders the README's figure: a lightcuts image with its per-pixel cut size and shadow rays.

    .venv/bin/python benchmarks/readme_figures.py [--scene scenes/cornell_box.xml] [--res 256]

Writes docs/<scene>_lightcuts.png and prints the render's statistics.
"""
from __future__ import annotations

import argparse
import pathlib

import numpy as np

import lightcuts
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "cornell_box.xml"))
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    args = ap.parse_args()
    scene = lightcuts.load_file(args.scene, res=args.res, spp=args.spp)
    integ = lightcuts.load_dict({"type": "lightcuts", "stats": True})
    img = np.array(lightcuts.render(scene, integrator=integ))
    st = integ.stats
    rgb = np.clip(img[..., :3], 0, None)
    srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), constrained_layout=True)
    axes[0].imshow(np.clip(srgb, 0, 1))
    axes[0].set_title(f"lightcuts, threshold 2%, {st['total_lights']:,} lights")
    for ax, ch, name in ((axes[1], 3, "cut size"), (axes[2], 4, "shadow rays")):
        im = ax.imshow(img[..., ch], cmap="magma", norm=matplotlib.colors.LogNorm(vmin=1))
        ax.set_title(f"{name} per pixel (mean {img[..., ch].mean():.0f})")
        fig.colorbar(im, ax=ax, shrink=0.8)
    for ax in axes:
        ax.set_axis_off()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / (pathlib.Path(args.scene).stem + "_lightcuts.png")
    fig.savefig(path, dpi=80)
    print(f"{path}: mean cut {st['mean_cut_size']:.1f}, max cut {st['max_cut_size']}, "
          f"shadow rays/sample {st['mean_shadow_rays']:.1f}, render {st['render_seconds']:.2f} s")


if __name__ == "__main__":
    main()

"""Generates the textures the example scenes read, deterministically (fixed seeds):

* ``light_pattern.exr`` -- 256x256 stained-glass pattern (Voronoi cells of saturated glass
  colours separated by dark lead lines, inside a dark frame), used as the ``radiance`` of the
  textured area light in ``textured_light.xml``. Raw linear radiance, no tone curve.
* ``sky.exr`` -- 256x128 lat-long HDR environment map for ``envmap.xml``: a sky gradient
  (blue zenith, brighter white-blue horizon), a dark brown ground below the horizon and a
  small, very bright sun disk (radiance ~1e3, angular radius 3 degrees, elevation 35 degrees)
  that casts clear shadows.

Envmap convention (Mitsuba 3, +Y up): pixel (u, v) <-> direction
(sin(theta) sin(phi), cos(theta), -sin(theta) cos(phi)) with phi = 2 pi u, theta = pi v.

Usage: ``python scenes/make_assets.py [--out DIR]`` (default: ``scenes/textures`` next to this
script). Both files are rewritten every time; the output is bitwise reproducible.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import lightcuts  # noqa: F401  (sets up LLVM and the Mitsuba variant before mitsuba is used)
import mitsuba as mi

HERE = Path(__file__).resolve().parent

#: glass colours (linear RGB, before the brightness scale): ruby, cobalt, emerald, amber,
#: violet, turquoise, orange, pale yellow, magenta, deep green
GLASS = np.array([
    [0.90, 0.06, 0.05], [0.06, 0.15, 0.95], [0.05, 0.75, 0.15], [0.95, 0.60, 0.05],
    [0.50, 0.10, 0.85], [0.05, 0.75, 0.80], [0.95, 0.30, 0.03], [0.95, 0.90, 0.45],
    [0.85, 0.08, 0.55], [0.15, 0.45, 0.08],
])

#: sun: elevation above the horizon, azimuth of the horizontal direction towards it
#: (x, z components; the camera in envmap.xml looks down -z, so the sun is to the left and
#: slightly behind the objects), angular radius, radiance
SUN_ELEVATION_DEG = 35.0
SUN_HORIZONTAL = (-0.8, -0.6)
SUN_RADIUS_DEG = 3.0
SUN_RADIANCE = np.array([1.0, 0.93, 0.82]) * 1000.0


def stained_glass(size: int = 256, cells: int = 36, brightness: float = 6.0,
                  seed: int = 7) -> np.ndarray:
    """(size, size, 3) float32 linear radiance: Voronoi glass cells, lead lines, frame."""
    rng = np.random.default_rng(seed)
    # Jittered-grid sites give evenly sized cells.
    g = int(round(math.sqrt(cells)))
    gy, gx = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
    sites = (np.stack([gx.ravel(), gy.ravel()], 1) + 0.15 + 0.7 * rng.random((g * g, 2))) / g
    colours = GLASS[rng.integers(0, len(GLASS), g * g)]
    # Per-cell brightness variation, as in hand-made glass.
    colours = colours * (0.75 + 0.5 * rng.random((g * g, 1)))

    c = (np.arange(size) + 0.5) / size
    py, px = np.meshgrid(c, c, indexing="ij")
    p = np.stack([px, py], -1)[:, :, None, :]                       # (H, W, 1, 2)
    d = np.sqrt(((p - sites[None, None]) ** 2).sum(-1))              # (H, W, cells)
    order = np.argsort(d, axis=-1)
    nearest = order[..., 0]
    d0 = np.take_along_axis(d, order[..., :1], -1)[..., 0]
    d1 = np.take_along_axis(d, order[..., 1:2], -1)[..., 0]
    img = colours[nearest]
    # Slight brightening towards each cell's centre.
    img = img * (1.0 - 0.35 * np.clip(d0 * g, 0.0, 1.0))[..., None]
    lead = (d1 - d0) < 0.012                                        # cell borders
    frame = np.minimum(np.minimum(px, 1 - px), np.minimum(py, 1 - py)) < 0.03
    img[lead | frame] = 0.02
    return (img * brightness).astype(np.float32)


def sky(width: int = 256, height: int = 128, supersample: int = 4) -> np.ndarray:
    """(height, width, 3) float32 lat-long environment map (see module doc)."""
    s = supersample
    u = (np.arange(width * s) + 0.5) / (width * s)
    v = (np.arange(height * s) + 0.5) / (height * s)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    phi, theta = 2 * np.pi * uu, np.pi * vv
    d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1)
    elev = np.pi / 2 - theta                                        # radians above the horizon

    zenith = np.array([0.10, 0.22, 0.55])
    horizon = np.array([0.60, 0.68, 0.80])
    ground = np.array([0.07, 0.055, 0.04])
    t = np.clip(elev / (np.pi / 2), 0.0, 1.0)[..., None] ** 0.5
    sky_c = horizon * (1 - t) + zenith * t
    # Blend sky and ground over ~2 degrees below the horizon.
    w = np.clip(-elev / math.radians(2.0), 0.0, 1.0)[..., None]
    img = sky_c * (1 - w) + ground * w

    cos_a = d @ sun_direction()
    # A soft glow around the sun, then the disk itself.
    ang = np.arccos(np.clip(cos_a, -1.0, 1.0))
    img = img + np.array([1.0, 0.85, 0.6]) * 0.6 * np.exp(-ang / math.radians(8.0))[..., None]
    disk = cos_a > math.cos(math.radians(SUN_RADIUS_DEG))
    img[disk] = SUN_RADIANCE

    img = img.reshape(height, s, width, s, 3).mean(axis=(1, 3))    # box-filter the supersamples
    return img.astype(np.float32)


def sun_direction() -> np.ndarray:
    """Unit world-space direction towards the sun's centre (before the envmap's to_world)."""
    e = math.radians(SUN_ELEVATION_DEG)
    hx, hz = SUN_HORIZONTAL
    n = math.hypot(hx, hz)
    return np.array([math.cos(e) * hx / n, math.sin(e), math.cos(e) * hz / n])


def write_exr(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # Synchronous write (mi.util.write_bitmap's async default can deadlock a later EXR load).
    mi.Bitmap(np.ascontiguousarray(img, dtype=np.float32)).write(str(path))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Regenerates scenes/textures/light_pattern.exr and "
                                 "sky.exr (deterministic).")
    ap.add_argument("--out", type=Path, default=HERE / "textures",
                    help="output folder (default: %(default)s)")
    args = ap.parse_args(argv)
    for name, img in (("light_pattern.exr", stained_glass()), ("sky.exr", sky())):
        path = args.out / name
        write_exr(path, img)
        print(f"wrote {path}  {img.shape[1]}x{img.shape[0]}  "
              f"mean {img.mean():.3g}  max {img.max():.3g}  {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()

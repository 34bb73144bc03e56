"""Generates the textures and meshes the example scenes read, deterministically (fixed seeds):

* ``light_pattern.exr`` -- 256x256 stained-glass pattern (Voronoi cells of saturated glass
  colours separated by dark lead lines, inside a dark frame), used as the ``radiance`` of the
  textured area light in ``textured_light.xml``. Raw linear radiance, no tone curve.
* ``sky.exr`` -- 256x128 lat-long HDR environment map for ``envmap.xml``: a sky gradient
  (blue zenith, brighter white-blue horizon), a dark brown ground below the horizon and a
  small, very bright sun disk (radiance ~1e3, angular radius 3 degrees, elevation 35 degrees)
  that casts clear shadows.
* ``sky_soft.exr`` -- the same sky without the sun's disk (its glow kept, peak radiance ~1):
  ``matpreview.xml``'s ``envmap=sky_soft``, under which a few thousand directional lights
  represent the map well and no tiny, 1000-times brighter disk is seen through glass.
* ``tiles_height.exr`` -- 256x256 single-channel height field of 4x4 square tiles with
  rounded grooves between them and a faint per-tile tilt, the ``bumpmap`` of the room's floor
  (``room.xml``) and of the preview ball (``matpreview.xml``). Tiles once over [0, 1]^2.
* ``dimples_normal.exr`` -- 128x128 tangent-space normal map (``n * 0.5 + 0.5``, raw) of a
  hexagonal pattern of spherical dimples, for ``normalmap`` in ``matpreview.xml``.
* ``roughness_stripes.exr`` -- 64x64 single-channel GGX alpha in 8 smooth stripes between 0.04
  and 0.4, the textured roughness of ``matpreview.xml``'s ``roughconductor``.
* ``mask_dots.exr`` -- 128x128 single-channel opacity: opaque except a grid of round holes
  (smooth 1-pixel edges), for ``mask`` in ``matpreview.xml``.

Meshes (binary PLY written by ``mi.Mesh.write_ply``; smooth vertex normals and UVs):

* ``preview_ball.ply`` -- unit-radius UV sphere (96 x 48), centre (0, 1.3, 0): the object
  whose BSDF ``matpreview.xml`` selects. u runs around the axis, v from pole to pole.
* ``preview_stand.ply`` -- a lathe pedestal below the ball (a flared foot, a waisted column, a
  cup whose rim meets the ball's lower part), creased at its edges.
* ``teapot.ply`` -- a teapot-like object (not the Utah teapot): a lathe body with a lid and a
  knob, a tapered spout swept along a curve, a handle swept along an arc (three overlapping
  parts of one mesh), for ``room.xml``.
* ``bottle.ply`` -- a closed solid lathe bottle (body, shoulder, neck, lip) for the room's
  glass.

Envmap convention (Mitsuba 3, +Y up): pixel (u, v) <-> direction
(sin(theta) sin(phi), cos(theta), -sin(theta) cos(phi)) with phi = 2 pi u, theta = pi v.

Usage: ``python scenes/make_assets.py [--out DIR]`` (default: ``scenes/`` next to this script;
textures go to ``DIR/textures``, meshes to ``DIR/meshes``). Every file is rewritten every time;
the output is bitwise reproducible.
"""
from __future__ import annotations

import argparse
import dataclasses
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


def sky(width: int = 256, height: int = 128, supersample: int = 4, sun: bool = True) -> np.ndarray:
    """(height, width, 3) float32 lat-long environment map (see module doc); without the sun's
    disk (its glow kept) when ``sun`` is false."""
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
    if sun:
        img[cos_a > math.cos(math.radians(SUN_RADIUS_DEG))] = SUN_RADIANCE

    img = img.reshape(height, s, width, s, 3).mean(axis=(1, 3))    # box-filter the supersamples
    return img.astype(np.float32)


def sun_direction() -> np.ndarray:
    """Unit world-space direction towards the sun's centre (before the envmap's to_world)."""
    e = math.radians(SUN_ELEVATION_DEG)
    hx, hz = SUN_HORIZONTAL
    n = math.hypot(hx, hz)
    return np.array([math.cos(e) * hx / n, math.sin(e), math.cos(e) * hz / n])


def tiles_height(size: int = 256, tiles: int = 4, groove: float = 0.06, seed: int = 11) -> np.ndarray:
    """(size, size) float32 height in [0, 1]: flat tiles (1) with rounded grooves (0) between
    them; each tile tilted by a random slope of at most 0.08 across it, so that the bump map
    also varies inside the tiles."""
    rng = np.random.default_rng(seed)
    c = (np.arange(size) + 0.5) / size * tiles
    y, x = np.meshgrid(c, c, indexing="ij")
    fx, fy = x - np.floor(x), y - np.floor(y)
    edge = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy))   # tile units
    # A smoothstep from the groove's bottom to the tile's top: C1, so the bump normals are
    # continuous.
    t = np.clip(edge / groove, 0.0, 1.0)
    h = t * t * (3 - 2 * t)
    slope = rng.uniform(-0.08, 0.08, (tiles, tiles, 2))
    ix, iy = np.floor(x).astype(int) % tiles, np.floor(y).astype(int) % tiles
    tilt = slope[iy, ix, 0] * (fx - 0.5) + slope[iy, ix, 1] * (fy - 0.5)
    return np.clip(h * (0.92 + tilt), 0.0, 1.0).astype(np.float32)


def dimples_normal(size: int = 128, cells: int = 6, radius: float = 0.38,
                   depth: float = 0.6) -> np.ndarray:
    """(size, size, 3) float32 tangent-space normal map encoded as n * 0.5 + 0.5: spherical
    dimples (radius in cell units, normal tilted by up to ``depth`` at the rim) on a
    hexagonal lattice (rows offset by half a cell)."""
    c = (np.arange(size) + 0.5) / size * cells
    y, x = np.meshgrid(c, c, indexing="ij")
    row = np.floor(y)
    x = x + 0.5 * (row % 2)
    dx, dy = x - np.floor(x) - 0.5, y - row - 0.5
    r = np.hypot(dx, dy) / radius
    inside = r < 1.0
    # Inside a dimple the surface is a spherical cap: its normal points towards the centre,
    # tilted in proportion to the distance from it.
    k = np.where(inside, depth / radius, 0.0)
    n = np.stack([dx * k, dy * k, np.ones_like(r)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return (n * 0.5 + 0.5).astype(np.float32)


def roughness_stripes(size: int = 64, stripes: int = 8, lo: float = 0.04,
                      hi: float = 0.4) -> np.ndarray:
    """(size, size) float32 GGX alpha varying smoothly (cosine) across ``stripes`` stripes
    along u (around the ball's axis), between ``lo`` and ``hi``."""
    u = (np.arange(size) + 0.5) / size
    a = lo + (hi - lo) * 0.5 * (1 - np.cos(2 * np.pi * stripes * u))
    return np.broadcast_to(a[None, :], (size, size)).astype(np.float32).copy()


def mask_dots(size: int = 128, cells: int = 8, radius: float = 0.3) -> np.ndarray:
    """(size, size) float32 opacity: 1 except round holes (0) of ``radius`` cell units on a
    square grid, with a one-pixel linear ramp at the holes' edges."""
    c = (np.arange(size) + 0.5) / size * cells
    y, x = np.meshgrid(c, c, indexing="ij")
    r = np.hypot(x - np.floor(x) - 0.5, y - np.floor(y) - 0.5)
    pixel = cells / size
    return np.clip((r - radius) / pixel + 0.5, 0.0, 1.0).astype(np.float32)


# ---- meshes ---------------------------------------------------------------------------------

@dataclasses.dataclass
class MeshData:
    """Triangle mesh arrays: positions (n, 3), normals (n, 3), uvs (n, 2), faces (m, 3)."""
    p: np.ndarray
    n: np.ndarray
    uv: np.ndarray
    f: np.ndarray

    def __add__(self, other: "MeshData") -> "MeshData":
        return MeshData(np.vstack([self.p, other.p]), np.vstack([self.n, other.n]),
                        np.vstack([self.uv, other.uv]),
                        np.vstack([self.f, other.f + len(self.p)]))


def _grid_faces(rows: int, cols: int, p: np.ndarray) -> np.ndarray:
    """Two triangles per cell of a (rows, cols) vertex grid (row-major), counter-clockwise
    seen from the normals' side for the parametrisations below; triangles with two coincident
    corners (at a lathe's axis) are dropped."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (i * cols + j).ravel()
    b, c, d = a + 1, a + cols + 1, a + cols
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    q = p[tris]
    area = np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    return tris[area > 1e-12].astype(np.uint32)


def lathe(strips: list[np.ndarray], segments: int) -> MeshData:
    """A surface of revolution around +y. Each strip is a (k, 2) polyline of (radius, y) from
    bottom to top, smooth inside (normals from the profile's tangent) and creased against
    its neighbours (its vertices are not shared). v is the arc length along all strips,
    normalised to [0, 1]; u = phi / 2 pi with a duplicated seam column."""
    lengths = [np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(s, axis=0), axis=1))] for s in strips]
    total = sum(l[-1] for l in lengths)
    phi = np.linspace(0.0, 2 * np.pi, segments + 1)
    cos_p, sin_p = np.cos(phi), np.sin(phi)
    out, offset = None, 0.0
    for s, l in zip(strips, lengths):
        tangent = np.gradient(s, axis=0)
        # The outward normal of a profile walked bottom to top is its tangent turned clockwise.
        n2 = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
        n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
        r, y = s[:, :1], s[:, 1:]
        shape = (len(s), segments + 1)
        p = np.stack([r * sin_p, np.broadcast_to(y, shape), r * cos_p], -1)
        n = np.stack([n2[:, :1] * sin_p, np.broadcast_to(n2[:, 1:], shape),
                      n2[:, :1] * cos_p], -1)
        u, v = np.meshgrid(phi / (2 * np.pi), (offset + l) / total)
        p, n = p.reshape(-1, 3), n.reshape(-1, 3)
        part = MeshData(p, n, np.stack([u.ravel(), v.ravel()], 1),
                        _grid_faces(len(s), segments + 1, p))
        out = part if out is None else out + part
        offset += l[-1]
    return out


def tube(centre: np.ndarray, radius: np.ndarray, sides: int) -> MeshData:
    """A tube swept along a polyline ``centre`` (k, 3) lying in the xy-plane, of per-point
    ``radius`` (k,); open ends. The ring frame is (in-plane normal, +z), exact for planar
    curves; normals ignore the taper (a few degrees for the shapes below)."""
    t = np.gradient(centre, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    side = np.cross(z, t)
    a = np.linspace(0.0, 2 * np.pi, sides + 1)
    ring = np.cos(a)[None, :, None] * side[:, None, :] + np.sin(a)[None, :, None] * z
    p = (centre[:, None, :] + radius[:, None, None] * ring).reshape(-1, 3)
    u, v = np.meshgrid(a / (2 * np.pi), np.linspace(0.0, 1.0, len(centre)))
    return MeshData(p, ring.reshape(-1, 3), np.stack([u.ravel(), v.ravel()], 1),
                    _grid_faces(len(centre), sides + 1, p))


def _arc(r: float, y: float, t0: float, t1: float, k: int, cx: float = 0.0) -> np.ndarray:
    """(k, 2) profile points on a circle of radius r around (cx, y), angles t0..t1 (radians,
    0 = +radius direction, pi/2 = up)."""
    t = np.linspace(t0, t1, k)
    return np.stack([cx + r * np.cos(t), y + r * np.sin(t)], 1)


def _line(a, b, k: int = 2) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), k)


#: the preview ball: centre height and radius (matpreview.xml places nothing else on it)
BALL_Y, BALL_R = 1.3, 1.0


def preview_ball(segments: int = 96, rings: int = 48) -> MeshData:
    m = lathe([_arc(BALL_R, 0.0, -np.pi / 2, np.pi / 2, rings + 1)], segments)
    m.p[:, 1] += BALL_Y
    return m


def preview_stand(segments: int = 64) -> MeshData:
    """Foot (flat disc, rounded edge), waisted column, a cup just touching the ball from
    below (its rim at radius 0.55, inside the ball's silhouette)."""
    rim_y = BALL_Y - math.sqrt(BALL_R ** 2 - 0.55 ** 2) + 0.02
    waist = np.linspace(0.0, 1.0, 12)
    column = np.stack([0.18 + 0.14 * (2 * waist - 1) ** 2, 0.12 + waist * (rim_y - 0.32)], 1)
    strips = [
        _line((0.0, 0.0), (0.75, 0.0)),                         # bottom
        _arc(0.06, 0.06, -np.pi / 2, np.pi / 2, 8, cx=0.75),   # rounded edge of the foot
        _line((0.75, 0.12), (column[0, 0], 0.12)),               # top of the foot
        column,
        np.stack([column[-1, 0] + (0.55 - column[-1, 0]) * np.sin(np.linspace(0, np.pi / 2, 8)),
                  np.linspace(column[-1, 1], rim_y, 8)], 1),     # the cup's outside
        _line((0.55, rim_y), (0.0, rim_y - 0.05)),               # its (hidden) top
    ]
    return lathe(strips, segments)


def teapot(segments: int = 64) -> MeshData:
    """Body (height ~1.1, radius ~0.75 at y = 0.45), lid and knob, spout on +x, handle on -x;
    base on y = 0."""
    t = np.linspace(0.0, 1.0, 24)
    body = np.stack([0.48 + 0.27 * np.sin(np.pi * (0.15 + 0.85 * t)) + 0.05 * t,
                     0.04 + 0.86 * t], 1)                          # bulging side
    strips = [
        _line((0.0, 0.0), (0.44, 0.0)),                             # bottom
        _arc(0.04, 0.04, -np.pi / 2, 0.0, 5, cx=0.44)[1:],          # rounded foot edge
        body,
        _line(body[-1], (0.5, 0.93), 3),                            # rim
        np.stack([0.5 * np.cos(np.linspace(0, np.pi / 2 - 0.45, 10)),
                  0.93 + 0.28 * np.sin(np.linspace(0, np.pi / 2 - 0.45, 10))], 1),  # lid dome
        np.stack([0.1 + 0.05 * np.sin(np.linspace(0, np.pi, 8)),
                  np.linspace(1.15, 1.27, 8)], 1),                  # knob's neck
        _arc(0.1, 1.27, 0.0, np.pi / 2, 6),                         # knob's top
    ]
    body_mesh = lathe(strips, segments)
    s = np.linspace(0.0, 1.0, 20)
    spout = np.stack([0.55 + 0.75 * s, 0.3 + 0.35 * s + 0.35 * s * s, np.zeros_like(s)], 1)
    a = np.linspace(-0.42 * np.pi, 0.42 * np.pi, 24)
    handle = np.stack([-0.72 - 0.3 * np.cos(a), 0.52 + 0.3 * np.sin(a), np.zeros_like(a)], 1)
    return (body_mesh + tube(spout, 0.15 - 0.08 * s, 24)
            + tube(handle, np.full(len(a), 0.055), 16))


def bottle(segments: int = 64) -> MeshData:
    """A solid glass bottle, 1.2 high: body radius 0.3, rounded shoulder, neck 0.11, lip."""
    strips = [
        _line((0.0, 0.0), (0.26, 0.0)),
        _arc(0.04, 0.04, -np.pi / 2, 0.0, 5, cx=0.26)[1:],
        np.stack([np.full(6, 0.3), np.linspace(0.04, 0.6, 6)], 1)[1:],
        _arc(0.19, 0.6, 0.0, np.pi / 2, 10, cx=0.11)[1:],          # shoulder, to the neck
        np.stack([np.full(5, 0.11), np.linspace(0.79, 1.12, 5)], 1)[1:],
        _arc(0.03, 1.15, -np.pi / 2, np.pi / 2, 7, cx=0.11)[1:],    # lip
        _line((0.11, 1.18), (0.0, 1.18), 3)[1:],
    ]
    return lathe([np.vstack(strips)], segments)


def write_ply(path: Path, m: MeshData) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = mi.Mesh(path.stem, len(m.p), len(m.f), has_vertex_normals=True,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(m.p.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(m.n.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(m.uv.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(m.f.astype(np.uint32).ravel())
    params.update()
    mesh.write_ply(str(path))


def write_exr(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # Synchronous write (mi.util.write_bitmap's async default can deadlock a later EXR load).
    mi.Bitmap(np.ascontiguousarray(img, dtype=np.float32)).write(str(path))


TEXTURES = {"light_pattern.exr": stained_glass, "sky.exr": sky,
            "sky_soft.exr": lambda: sky(sun=False), "tiles_height.exr": tiles_height,
            "dimples_normal.exr": dimples_normal, "roughness_stripes.exr": roughness_stripes,
            "mask_dots.exr": mask_dots}
MESHES = {"preview_ball.ply": preview_ball, "preview_stand.ply": preview_stand,
          "teapot.ply": teapot, "bottle.ply": bottle}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Regenerates the textures (DIR/textures/*.exr) and "
                                 "meshes (DIR/meshes/*.ply) of the example scenes "
                                 "(deterministic).")
    ap.add_argument("--out", type=Path, default=HERE,
                    help="output folder (default: %(default)s)")
    args = ap.parse_args(argv)
    for name, make in TEXTURES.items():
        path, img = args.out / "textures" / name, make()
        write_exr(path, img)
        print(f"wrote {path}  {img.shape[1]}x{img.shape[0]}  "
              f"mean {img.mean():.3g}  max {img.max():.3g}  {path.stat().st_size} bytes")
    for name, make in MESHES.items():
        path, m = args.out / "meshes" / name, make()
        write_ply(path, m)
        print(f"wrote {path}  {len(m.p)} vertices  {len(m.f)} triangles  "
              f"{path.stat().st_size} bytes")


if __name__ == "__main__":
    main()

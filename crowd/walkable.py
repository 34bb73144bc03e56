"""Where on the ground agents may stand: a grid over the region whose cells are blocked where
something stands on the ground within the agents' height (furniture) or where there is no
ground (a floor that is not a rectangle), and what the motion model needs from it.

Pure numpy (crowd/ground.py fills the grid with rays). A disc of radius r may stand in a cell
when the cell's centre is at least ``r + √2·cell`` from every blocked cell: half a diagonal for
where the centre lies in its cell, half a diagonal for how far an obstacle may reach into a free
cell whose centre it does not cover, so an agent allowed by the grid never intersects an
obstacle that the grid's rays see. Agents are steered away from obstacles within a margin of
their clearance (Boids-style avoidance) and, as a hard constraint, a centre in a forbidden cell
is moved to the nearest point of the nearest allowed cell.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

#: cells of the nearest-cell searches held at once (brute force over boundary cells)
_CHUNK = 1 << 22
_AVOID_GAIN = 3.0


def _nearest(points: np.ndarray, targets: np.ndarray, half: float):
    """For each point, the distance to the nearest target square (side 2·half, centres
    ``targets``) and that target's index."""
    dist = np.full(len(points), np.inf)
    index = np.zeros(len(points), np.int64)
    if len(targets) == 0:
        return dist, index
    step = max(1, _CHUNK // len(targets))
    for a in range(0, len(points), step):
        d = np.maximum(np.abs(points[a:a + step, None, :] - targets[None]) - half, 0.0)
        d = np.sqrt((d ** 2).sum(-1))
        index[a:a + step] = np.argmin(d, axis=1)
        dist[a:a + step] = d[np.arange(len(d)), index[a:a + step]]
    return dist, index


def _boundary(mask: np.ndarray) -> np.ndarray:
    """Cells of ``mask`` with a 4-neighbour outside it (the only ones a nearest search needs)."""
    p = np.pad(mask, 1, constant_values=False)
    inner = p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return mask & ~inner


@dataclasses.dataclass
class Walkable:
    """``blocked`` (rows along z, columns along x) over the rectangle [x0, x1] × [z0, z1]."""

    x0: float
    z0: float
    cell: float
    blocked: np.ndarray  # (nz, nx) bool

    def centres(self) -> np.ndarray:
        nz, nx = self.blocked.shape
        z, x = np.mgrid[0:nz, 0:nx]
        return np.stack([self.x0 + (x.ravel() + 0.5) * self.cell,
                         self.z0 + (z.ravel() + 0.5) * self.cell], axis=1)

    @property
    def free_fraction(self) -> float:
        return float(1.0 - self.blocked.mean())

    def prepare(self, radius: float) -> "Walkable":
        """Computes, for discs of ``radius``: the clearance field, the allowed cells, their
        gradient and the nearest allowed cell of every forbidden one."""
        c, shape = self.centres(), self.blocked.shape
        flat = self.blocked.ravel()
        edge = np.flatnonzero(_boundary(self.blocked).ravel())
        clearance, _ = _nearest(c, c[edge], 0.5 * self.cell)
        self.radius = radius
        self.clearance = clearance.reshape(shape)
        # also inside the region's walls, so that a projected centre needs no wall clamp
        x, z = c[:, 0].reshape(shape), c[:, 1].reshape(shape)
        nz, nx = shape
        wall = np.minimum(np.minimum(x - self.x0, self.x0 + nx * self.cell - x),
                          np.minimum(z - self.z0, self.z0 + nz * self.cell - z))
        self.allowed = ((self.clearance >= radius + math.sqrt(2) * self.cell)
                        & (wall >= radius + self.cell) & ~self.blocked)
        gz, gx = np.gradient(np.minimum(self.clearance, 1e3 * self.cell), self.cell)
        norm = np.maximum(np.hypot(gx, gz), 1e-12)
        self.gradient = np.stack([gx / norm, gz / norm], -1)
        self.nearest = np.arange(flat.size)
        forbidden = np.flatnonzero(~self.allowed.ravel())
        ok = np.flatnonzero(_boundary(self.allowed).ravel())
        if len(ok) and len(forbidden):
            _, k = _nearest(c[forbidden], c[ok], 0.5 * self.cell)
            self.nearest[forbidden] = ok[k]
        return self

    def _cells(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nz, nx = self.blocked.shape
        ix = np.clip(((pos[:, 0] - self.x0) / self.cell).astype(np.int64), 0, nx - 1)
        iz = np.clip(((pos[:, 1] - self.z0) / self.cell).astype(np.int64), 0, nz - 1)
        return iz, ix

    def is_allowed(self, pos: np.ndarray) -> np.ndarray:
        return self.allowed[self._cells(pos)]

    def project(self, pos: np.ndarray) -> np.ndarray:
        """Centres in forbidden cells moved to the nearest point of the nearest allowed cell."""
        iz, ix = self._cells(pos)
        bad = ~self.allowed[iz, ix]
        if not bad.any() or not self.allowed.any():
            return pos
        k = self.nearest[iz[bad] * self.blocked.shape[1] + ix[bad]]
        lo = np.stack([self.x0 + (k % self.blocked.shape[1]) * self.cell,
                       self.z0 + (k // self.blocked.shape[1]) * self.cell], axis=1)
        pos = pos.copy()
        pos[bad] = np.clip(pos[bad], lo, lo + self.cell)
        return pos

    def steer(self, pos: np.ndarray, margin: float) -> np.ndarray:
        """Away from obstacles within ``margin`` of the allowed clearance, in units of
        max_speed / response_time (as the walls' steering)."""
        iz, ix = self._cells(pos)
        slack = self.clearance[iz, ix] - self.radius - math.sqrt(2) * self.cell
        push = _AVOID_GAIN * np.clip(1.0 - slack / margin, 0.0, 1.0)
        return push[:, None] * self.gradient[iz, ix]

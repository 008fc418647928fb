"""Pedestrian crowds for the world: a social-force model (Helbing & Molnar 1995) with groups.

Each pedestrian walks toward a goal at its desired speed, is pushed away from the others (an
exponential repulsion, stronger for those in front of it) and from the map's obstacles (the
gradient of the map's distance field), and, walking in a group, is pulled toward the group's
centre. On reaching its goal it takes a new random one in the crowd's area, so the density
stays. The pedestrians do not see the rover: like recorded trajectories replayed, they walk
into a rover that stands in their way, which is what the navigation has to handle.

Pure and seeded: the world steps it with its physics step.
"""

from __future__ import annotations

import math

import numpy as np

from rovernav.maps import OccupancyGrid
from sitl.scenario import CrowdSpec

TAU_S = 0.5            # relaxation time toward the desired velocity
A_PED = 2.0            # m/s^2: pedestrian repulsion strength
B_PED = 0.3            # m: its range
LAMBDA = 0.35          # anisotropy: weight of what is behind
A_WALL = 4.0
B_WALL = 0.15
GROUP_K = 0.8          # 1/s^2: pull toward the group centre beyond its comfort radius
INTERACT_M = 3.0       # pedestrians farther apart than this ignore each other


class Pedestrian:
    """One agent as the world's obstacles are seen: an id, a radius and its state."""

    def __init__(self, crowd: "Crowd", i: int) -> None:
        self.crowd = crowd
        self.i = i
        self.id = f"ped{i}"
        self.radius = float(crowd.radius[i])

    def state(self, t: float) -> tuple[float, float, float, float]:
        p, v = self.crowd.pos[self.i], self.crowd.vel[self.i]
        return float(p[0]), float(p[1]), float(v[0]), float(v[1])


class Crowd:
    def __init__(self, spec: CrowdSpec, grid: OccupancyGrid, keep_clear: list[tuple[float, float, float]]) -> None:
        """``keep_clear``: discs (x, y, r) where no pedestrian starts (the rover's start)."""
        self.spec = spec
        self.rng = np.random.default_rng(spec.seed)
        self.grid = grid
        self.df = grid.distance_field.astype(np.float64)
        gy, gx = np.gradient(self.df, grid.resolution)
        self.grad = np.stack([gx, gy], -1)
        n = spec.n
        rng = self.rng
        self.radius = rng.uniform(spec.radius_min, spec.radius_max, n)
        self.v0 = rng.uniform(spec.speed_min, spec.speed_max, n)
        # groups of 2-4 walk together: same goal, same speed
        self.group = np.full(n, -1, np.int64)
        i, gid, n_grouped = 0, 0, int(round(spec.group_fraction * n))
        while i < n_grouped - 1:
            k = min(int(rng.integers(2, 5)), n_grouped - i)
            self.group[i:i + k] = gid
            self.v0[i:i + k] = self.v0[i]
            i += k
            gid += 1
        self.pos = np.zeros((n, 2))
        for j in range(n):
            self.pos[j] = self._free_point(self.radius[j] + 0.1, keep_clear, j,
                                           around=self._group_anchor(j) if self.group[j] >= 0 else None)
        self.goal = np.zeros((n, 2))
        for j in range(n):
            if self.group[j] >= 0 and j > 0 and self.group[j - 1] == self.group[j]:
                self.goal[j] = self.goal[j - 1]
            else:
                self.goal[j] = self._free_point(0.6, [], None)
        e = self.goal - self.pos
        e /= np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-9)[:, None]
        self.vel = e * self.v0[:, None] * 0.5
        self.agents = [Pedestrian(self, j) for j in range(n)]

    def _group_anchor(self, j: int):
        first = int(np.argmax(self.group == self.group[j]))
        return None if first == j else self.pos[first]

    def _free_point(self, clearance: float, keep_clear, j, around=None) -> np.ndarray:
        x0, y0, x1, y1 = self.spec.area
        for _ in range(500):
            if around is not None:
                p = around + self.rng.normal(0.0, 0.6, 2)
            else:
                p = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)])
            if self._dist(p) < clearance:
                continue
            if any(math.hypot(p[0] - x, p[1] - y) < r for x, y, r in keep_clear):
                continue
            if j is not None and j > 0:
                d = np.hypot(*(self.pos[:j] - p).T) - self.radius[:j] - self.radius[j]
                if (d < 0.05).any():
                    continue
            return p
        return np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)])

    def _cells(self, p: np.ndarray):
        g = self.grid
        c = np.clip(((p[..., 0] - g.origin[0]) / g.resolution).astype(np.int64), 0, g.width - 1)
        r = np.clip(((p[..., 1] - g.origin[1]) / g.resolution).astype(np.int64), 0, g.height - 1)
        return r, c

    def _dist(self, p: np.ndarray) -> float:
        r, c = self._cells(p)
        return float(self.df[r, c])

    def step(self, dt: float) -> None:
        n = len(self.pos)
        if n == 0:
            return
        pos, vel = self.pos, self.vel
        to_goal = self.goal - pos
        dg = np.hypot(to_goal[:, 0], to_goal[:, 1])
        e = to_goal / np.maximum(dg, 1e-9)[:, None]
        f = (self.v0[:, None] * e - vel) / TAU_S
        # pedestrians push each other apart (stronger for what is ahead)
        d = pos[:, None, :] - pos[None, :, :]
        dist = np.hypot(d[..., 0], d[..., 1])
        np.fill_diagonal(dist, np.inf)
        near = dist < INTERACT_M
        if near.any():
            nij = d / np.maximum(dist, 1e-9)[..., None]
            rij = self.radius[:, None] + self.radius[None, :]
            mag = np.where(near, A_PED * np.exp((rij - dist) / B_PED), 0.0)
            cosphi = -(nij * e[:, None, :]).sum(-1)
            w = LAMBDA + (1 - LAMBDA) * (1 + cosphi) / 2
            f += ((mag * w)[..., None] * nij).sum(1)
        # and are pushed off the map's obstacles
        r, c = self._cells(pos)
        dw = self.df[r, c]
        f += (A_WALL * np.exp((self.radius - dw) / B_WALL))[:, None] * self.grad[r, c]
        # groups keep together
        for gid in np.unique(self.group[self.group >= 0]):
            m = self.group == gid
            centre = pos[m].mean(0)
            off = centre - pos[m]
            od = np.hypot(off[:, 0], off[:, 1])
            comfort = 0.4 * m.sum()
            f[m] += GROUP_K * np.where(od > comfort, 1.0, 0.0)[:, None] * off
        vel += f * dt
        sp = np.hypot(vel[:, 0], vel[:, 1])
        cap = 1.3 * self.v0
        vel *= np.minimum(1.0, cap / np.maximum(sp, 1e-9))[:, None]
        pos += vel * dt
        # arrived: a new goal (a group follows its first member's)
        done = dg < 0.6
        if done.any():
            for j in np.nonzero(done)[0]:
                g = self.group[j]
                if g < 0:
                    self.goal[j] = self._free_point(0.6, [], None)
                else:
                    m = self.group == g
                    self.goal[m] = self._free_point(0.6, [], None)

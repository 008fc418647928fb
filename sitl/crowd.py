"""Pedestrian crowds for the world: a social-force model (Helbing & Molnar 1995) with groups.

Each pedestrian walks toward a goal at its desired speed, is pushed away from the others (an
exponential repulsion, stronger for those in front of it) and from the map's obstacles (the
gradient of the map's distance field), and, walking in a group, is pulled toward the group's
centre. On reaching its goal it takes a new random one in the crowd's area, so the density
stays. With ``see_rover`` the rover pushes them as another pedestrian would (people step
around a robot they see); without it they walk into a rover that stands in their way, as
recorded trajectories replayed do.

Pure and seeded: the world steps it with its physics step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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
K_BODY = 60.0          # 1/s^2: bodies in contact push apart in proportion to the overlap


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
        self.n_groups = int(self.group.max()) + 1 if n else 0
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

    def step(self, dt: float, rover: tuple[float, float, float] | None = None) -> None:
        """``rover``: (x, y, radius), pushed on the pedestrians when the spec lets them see it."""
        n = len(self.pos)
        if n == 0:
            return
        g = self.grid
        rx, ry, rr = rover if (rover is not None and self.spec.see_rover) else (0.0, 0.0, -1.0)
        dg = _step(self.pos, self.vel, self.goal, self.v0, self.radius, self.group, self.n_groups, self.df, self.grad,
                   float(g.origin[0]), float(g.origin[1]), float(g.resolution), dt, rx, ry, rr)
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


@njit(cache=True)
def _step(pos, vel, goal, v0, radius, group, n_groups, df, grad, ox, oy, res, dt, rx, ry, rr):
    """One explicit Euler step of the social forces, in place; returns each agent's distance to
    its goal before the step."""
    n = pos.shape[0]
    H, W = df.shape
    f = np.zeros((n, 2))
    dg = np.empty(n)
    ex = np.empty(n)
    ey = np.empty(n)
    for i in range(n):
        tx = goal[i, 0] - pos[i, 0]
        ty = goal[i, 1] - pos[i, 1]
        d = math.sqrt(tx * tx + ty * ty)
        dg[i] = d
        ex[i] = tx / max(d, 1e-9)
        ey[i] = ty / max(d, 1e-9)
        f[i, 0] = (v0[i] * ex[i] - vel[i, 0]) / TAU_S
        f[i, 1] = (v0[i] * ey[i] - vel[i, 1]) / TAU_S
    # pedestrians push each other apart (stronger for what is ahead)
    for i in range(n):
        for j in range(i + 1, n):
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            d = math.sqrt(dx * dx + dy * dy)
            if d >= INTERACT_M or d < 1e-9:
                continue
            nx = dx / d
            ny = dy / d
            mag = A_PED * math.exp((radius[i] + radius[j] - d) / B_PED)
            if d < radius[i] + radius[j]:
                mag += K_BODY * (radius[i] + radius[j] - d)
            wi = LAMBDA + (1 - LAMBDA) * (1 - (nx * ex[i] + ny * ey[i])) / 2
            wj = LAMBDA + (1 - LAMBDA) * (1 + (nx * ex[j] + ny * ey[j])) / 2
            f[i, 0] += mag * wi * nx
            f[i, 1] += mag * wi * ny
            f[j, 0] -= mag * wj * nx
            f[j, 1] -= mag * wj * ny
    # a rover they see pushes them as a pedestrian does (rr < 0: they do not see it)
    if rr > 0:
        for i in range(n):
            dx = pos[i, 0] - rx
            dy = pos[i, 1] - ry
            d = math.sqrt(dx * dx + dy * dy)
            if d >= INTERACT_M or d < 1e-9:
                continue
            nx = dx / d
            ny = dy / d
            wi = LAMBDA + (1 - LAMBDA) * (1 - (nx * ex[i] + ny * ey[i])) / 2
            mag = A_PED * math.exp((radius[i] + rr - d) / B_PED) * wi
            f[i, 0] += mag * nx
            f[i, 1] += mag * ny
    # and are pushed off the map's obstacles (the distance field's gradient)
    for i in range(n):
        c = min(max(int((pos[i, 0] - ox) / res), 0), W - 1)
        r = min(max(int((pos[i, 1] - oy) / res), 0), H - 1)
        k = A_WALL * math.exp((radius[i] - df[r, c]) / B_WALL)
        f[i, 0] += k * grad[r, c, 0]
        f[i, 1] += k * grad[r, c, 1]
    # groups keep together: a pull toward the centre beyond a comfort radius
    if n_groups > 0:
        cx = np.zeros(n_groups)
        cy = np.zeros(n_groups)
        cnt = np.zeros(n_groups)
        for i in range(n):
            if group[i] >= 0:
                cx[group[i]] += pos[i, 0]
                cy[group[i]] += pos[i, 1]
                cnt[group[i]] += 1
        for i in range(n):
            gi = group[i]
            if gi >= 0:
                ox_ = cx[gi] / cnt[gi] - pos[i, 0]
                oy_ = cy[gi] / cnt[gi] - pos[i, 1]
                if math.sqrt(ox_ * ox_ + oy_ * oy_) > 0.4 * cnt[gi]:
                    f[i, 0] += GROUP_K * ox_
                    f[i, 1] += GROUP_K * oy_
    for i in range(n):
        vel[i, 0] += f[i, 0] * dt
        vel[i, 1] += f[i, 1] * dt
        sp = math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2)
        cap = 1.3 * v0[i]
        if sp > cap:
            vel[i, 0] *= cap / sp
            vel[i, 1] *= cap / sp
        pos[i, 0] += vel[i, 0] * dt
        pos[i, 1] += vel[i, 1] * dt
    return dg

"""Dynamic Window Approach (paper 2.2 and 4.1), pure and vectorized.

One call of :func:`dwa_step` samples (v, w) in the dynamic window V_s ∩ V_d ∩ V_a (eq. 4-6),
rolls every sample out over the horizon at once (unicycle, constant (v, w), exact arcs), scores
each with independent critics normalized over the admissible set as eq. 16 does (f / sum f) and
weighted as eq. 17, and returns the best command, its trajectory and the per-critic scores.

Critic modes (``DWAConfig.mode``):
- ``classic``: heading, static clearance, velocity (eq. 7). Moving obstacles are seen only where
  they are now, as static discs.
- ``paper``: adds eq. 18, the distance at t_end from the trajectory end point to each obstacle's
  predicted position at t_end.
- ``full``: as ``paper``, but the dynamic term is the minimum over the whole horizon of the
  distance to each track's predicted position at the same time, less the robot and obstacle
  radii and ``sigma_k`` times the track's position uncertainty; a predicted contact anywhere on
  the horizon makes the trajectory inadmissible.

In every mode a trajectory whose footprint touches a static obstacle (distance field lookups at
every step), leaves the map, or cannot brake within the free distance along it (V_a) is
inadmissible. When nothing is admissible the result is a stop with a reason, never a guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rovernav.geometry import wrap_angle
from rovernav.maps.grid import OccupancyGrid

MODES = ("classic", "paper", "full")


@dataclass(frozen=True)
class RobotLimits:
    v_min: float = -0.3       # m/s (negative: reverse allowed)
    v_max: float = 1.0        # m/s
    w_max: float = 1.5        # rad/s
    acc_v: float = 1.0        # m/s^2
    dec_v: float = 1.5        # m/s^2
    acc_w: float = 3.0        # rad/s^2
    dec_w: float = 3.0        # rad/s^2
    radius: float = 0.3       # m

    def __post_init__(self) -> None:
        if not self.v_min <= 0 < self.v_max:
            raise ValueError("need v_min <= 0 < v_max")
        for k in ("w_max", "acc_v", "dec_v", "acc_w", "dec_w", "radius"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} must be > 0")


@dataclass(frozen=True)
class DWAConfig:
    mode: str = "full"
    control_dt: float = 0.1   # s, the period the command is applied for (window size)
    horizon_s: float = 3.0
    step_s: float = 0.1
    n_v: int = 25
    n_w: int = 41
    heading: float = 1.0      # alpha
    clearance: float = 0.6    # beta
    velocity: float = 0.4     # gamma
    dynamic: float = 0.8      # delta
    clearance_cap_m: float = 2.0
    dynamic_cap_m: float = 4.0
    sigma_k: float = 2.0
    goal_tolerance_m: float = 0.3
    slow_radius_m: float = 1.5

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.n_v < 2 or self.n_w < 3 or self.step_s <= 0 or self.horizon_s < self.step_s:
            raise ValueError("need n_v >= 2, n_w >= 3 and 0 < step_s <= horizon_s")


@dataclass
class RobotState:
    x: float
    y: float
    yaw: float
    v: float = 0.0
    w: float = 0.0


@dataclass
class DWAResult:
    v: float
    w: float
    reason: str
    trajectory: np.ndarray                      # (T+1, 3) x, y, yaw of the chosen sample
    scores: dict = field(default_factory=dict)  # per critic, normalized, of the chosen sample
    admissible: int = 0
    samples: int = 0


def rollout(state: RobotState, v: np.ndarray, w: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(S, T+1, 3) poses of constant-(v, w) unicycle arcs from ``state`` at ``times`` (incl. 0)."""
    v = v[:, None]
    w = w[:, None]
    t = times[None, :]
    yaw = state.yaw + w * t
    small = np.abs(w) < 1e-6
    ws = np.where(small, 1.0, w)
    x_arc = state.x + v / ws * (np.sin(yaw) - math.sin(state.yaw))
    y_arc = state.y - v / ws * (np.cos(yaw) - math.cos(state.yaw))
    x_lin = state.x + v * t * math.cos(state.yaw)
    y_lin = state.y + v * t * math.sin(state.yaw)
    x = np.where(small, x_lin, x_arc)
    y = np.where(small, y_lin, y_arc)
    return np.stack([x, y, yaw], axis=-1)


def dwa_step(state: RobotState, carrot: tuple[float, float], goal: tuple[float, float],
             grid: OccupancyGrid, limits: RobotLimits, cfg: DWAConfig,
             obstacles=None) -> DWAResult:
    """One DWA decision. ``obstacles``: an object with ``pos`` (K, 2), ``vel`` (K, 2),
    ``radius`` (K,) and ``pos_cov`` (K, 2, 2) at the current time (e.g. ``Tracker.predict``)."""
    stop = np.array([[state.x, state.y, state.yaw]])
    d_goal = math.hypot(goal[0] - state.x, goal[1] - state.y)
    if d_goal <= cfg.goal_tolerance_m:
        return DWAResult(0.0, 0.0, "arrived", stop)
    dt = cfg.control_dt
    # eq. 4 and 5; near the goal the top speed is what can still brake to the goal
    v_top = min(limits.v_max, math.sqrt(2 * limits.dec_v * max(d_goal - cfg.goal_tolerance_m, 0.0)) + 0.05) \
        if d_goal < cfg.slow_radius_m else limits.v_max
    v_lo = max(limits.v_min, state.v - limits.dec_v * dt)
    v_hi = min(v_top, state.v + limits.acc_v * dt)
    if v_hi < v_lo:       # coming in faster than the approach cap: brake as hard as allowed
        v_hi = v_lo
    w_lo = max(-limits.w_max, state.w - limits.dec_w * dt)
    w_hi = min(limits.w_max, state.w + limits.acc_w * dt)
    vs = np.linspace(v_lo, v_hi, cfg.n_v)
    ws = np.linspace(w_lo, w_hi, cfg.n_w)
    if w_lo < 0 < w_hi:
        ws = np.union1d(ws, [0.0])
    V, W = np.meshgrid(vs, ws, indexing="ij")
    V = V.ravel(); W = W.ravel()
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    times = np.arange(n_t + 1) * cfg.step_s
    traj = rollout(state, V, W, times)                                  # (S, T+1, 3)

    # static clearance along the whole trajectory (distance field at each step)
    df = grid.distance_field
    col = np.floor((traj[..., 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
    row = np.floor((traj[..., 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
    inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
    d_static = np.where(inside, df[np.clip(row, 0, grid.height - 1), np.clip(col, 0, grid.width - 1)], -1.0)
    d_static = d_static - limits.radius - 0.5 * grid.resolution   # to obstacle cell faces
    obst = obstacles if obstacles is not None and len(obstacles.pos) else None
    if obst is not None:
        pos0 = np.asarray(obst.pos, float)
        rad = np.asarray(obst.radius, float)
        if cfg.mode == "classic" or cfg.mode == "paper":
            # moving obstacles as static discs where they are now
            dd = np.linalg.norm(traj[:, :, None, :2] - pos0[None, None], axis=-1) - rad - limits.radius
            d_static = np.minimum(d_static, dd.min(axis=-1))
    # free distance along each trajectory up to its first contact (V_a, eq. 6)
    hit = d_static <= 0.0
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), n_t + 1)
    step_len = np.abs(V) * cfg.step_s
    free_dist = np.maximum(first - 1, 0) * step_len
    admissible = ~hit.any(axis=1)
    admissible &= V ** 2 <= 2 * limits.dec_v * np.where(hit.any(axis=1), free_dist, np.inf) + 1e-12
    clearance = np.minimum(d_static.min(axis=1), cfg.clearance_cap_m)

    dynamic = np.full(len(V), cfg.dynamic_cap_m)
    if obst is not None and cfg.mode != "classic":
        vel = np.asarray(obst.vel, float)
        pred = pos0[None] + times[:, None, None] * vel[None]            # (T+1, K, 2)
        if cfg.mode == "paper":
            d_end = np.linalg.norm(traj[:, -1, None, :2] - pred[-1][None], axis=-1)   # eq. 18
            dynamic = np.minimum(d_end.min(axis=1), cfg.dynamic_cap_m)
        else:
            cov = np.asarray(obst.pos_cov, float)
            sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
            gap = (np.linalg.norm(traj[:, :, None, :2] - pred[None], axis=-1)
                   - rad[None, None] - limits.radius - cfg.sigma_k * sigma[None, None])
            gmin = gap.min(axis=(1, 2))
            admissible &= gmin > 0.0
            dynamic = np.minimum(gmin, cfg.dynamic_cap_m)

    n_adm = int(admissible.sum())
    if n_adm == 0:
        reason = "no admissible trajectory: every sample collides or cannot brake in time"
        return DWAResult(0.0, 0.0, reason, stop, {}, 0, len(V))

    # heading toward the carrot from each end point (pi - |error|: higher is better)
    end = traj[:, -1]
    bearing = np.arctan2(carrot[1] - end[:, 1], carrot[0] - end[:, 0])
    err = np.abs(wrap_angle(bearing - end[:, 2]))
    heading = math.pi - err
    velocity = V - limits.v_min
    terms = {"heading": (cfg.heading, heading), "clearance": (cfg.clearance, np.maximum(clearance, 0.0)),
             "velocity": (cfg.velocity, velocity)}
    if cfg.mode != "classic":
        terms["dynamic"] = (cfg.dynamic, np.maximum(dynamic, 0.0))
    total = np.zeros(len(V))
    normed = {}
    for name, (weight, f) in terms.items():
        s = f[admissible].sum()
        nf = np.where(admissible, f / s if s > 0 else 0.0, 0.0)       # eq. 16
        normed[name] = nf
        total += weight * nf                                           # eq. 17
    total[~admissible] = -np.inf
    best = int(np.argmax(total))
    return DWAResult(float(V[best]), float(W[best]), "ok", traj[best],
                     {k: float(v[best]) for k, v in normed.items()}, n_adm, len(V))

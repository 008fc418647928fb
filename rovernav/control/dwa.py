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
  the horizon makes the trajectory inadmissible. The score also looks past the horizon: the rover
  stopped at the end point against each obstacle moving on for ``extend_s`` (the horizon alone
  rewards slowing down in front of an oncoming obstacle, because that pushes the contact past
  the horizon; standing in its way must score as badly as driving into it).

  In a crowd (``crowd_tracks`` moving tracks within ``crowd_radius_m``), or wherever no sample
  is contact-free, the decision is :func:`crowd_step` instead: constant-velocity predictions of
  a crowd cover every arc within the horizon, so "no contact anywhere" left nothing but
  standing, and pedestrians walked into the standing rover. There a sample is ruled out only
  where the rover itself moves toward a track within its braking time (the rover never drives
  into anyone, and can always brake before it would); the rest, with velocity targets beyond
  the window reached at the acceleration limits (speeding away, turning well aside), are ranked
  by RVO's penalty: how soon a contact is predicted, plus the deviation from the preferred
  velocity toward the carrot.

Beyond the paper, in every mode: ``path`` (weight ``DWAConfig.path``) rewards end points close to
the global path ahead (Nav2's path-distance critic); with a far carrot, heading alone cuts
corners into obstacles and stalls there. ``path=0`` gives the paper's exact eq. 17.

In every mode a trajectory whose footprint touches a static obstacle (distance field lookups at
every step) or leaves the map anywhere on the horizon is inadmissible. This is stricter than
the paper's V_a (eq. 6: v <= sqrt(2 * dist * dec)) and implies it: the horizon is required to
be at least the braking time |v|/(2 dec_v) of the fastest sample, so every admissible arc is
free over more than its own braking distance, and the rover can always stop on the arc it was
last given. When nothing is admissible the result is a stop with a reason, never a guess.

The evaluation is compiled (``_dwa_kernel``): see ``bench/dwa.py`` for its measured cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rovernav.control import _dwa_kernel as _k
from rovernav.control import _local_kernel as _lk
from rovernav.maps.grid import OccupancyGrid

MODES = ("classic", "paper", "full")
STEERING = ("skid", "car")
STAND_SPEED = 0.05   # m/s: a rover slower than this stands (the referee's and the arrival's rest)
_MODE = {"classic": _k.MODE_CLASSIC, "paper": _k.MODE_PAPER, "full": _k.MODE_FULL}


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
    steering: str = "skid"    # "skid": turns in place; "car": |w| <= |v| / min_turn_radius
    min_turn_radius: float = 0.9   # m, car only
    # s: how far beyond v^2 / (2 dec_v) the vehicle rolls after a stop, per m/s of speed (its speed
    # loop's lag; ArduPilot's car on rover.parm: 0.36 s beyond dec_v 1, tests/test_firmware.py). The
    # DWA's rollouts lag every slow-down by it (first order) and the goal approach slows earlier.
    # 0: it brakes at dec_v
    stop_lag_s: float = 0.0
    # m/s: the lowest speed the vehicle holds. A demand below it (other than 0) is not executed
    # as asked: ArduPilot's speed loop runs its PI on it and cuts the throttle below
    # ATC_STOP_SPEED only for a demand of 0, so its car, told +-0.01 m/s in turn with no net
    # distance, moved 0.19 m in 20 s. The local planner never chooses such a creep: a sample
    # below it becomes 0 unless it speeds the vehicle up (:func:`creeping`). 0: off
    min_speed: float = 0.0
    # s: the stop lag the separation rule (:func:`separation_speed`) counts at least: the one the
    # service measured on the vehicle (NavCore sets it; the rollouts keep stop_lag_s)
    separation_lag_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.v_min <= 0 < self.v_max:
            raise ValueError("need v_min <= 0 < v_max")
        if not (math.isfinite(self.stop_lag_s) and self.stop_lag_s >= 0):
            raise ValueError("stop_lag_s must be >= 0")
        if not (math.isfinite(self.separation_lag_s) and self.separation_lag_s >= 0):
            raise ValueError("separation_lag_s must be >= 0")
        if not (math.isfinite(self.min_speed) and 0 <= self.min_speed < self.v_max):
            raise ValueError("min_speed must be in [0, v_max)")
        for k in ("w_max", "acc_v", "dec_v", "acc_w", "dec_w", "radius"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} must be > 0")
        if self.steering not in STEERING:
            raise ValueError(f"steering must be one of {STEERING}, got {self.steering!r}")
        if self.steering == "car" and not self.min_turn_radius > 0:
            raise ValueError("a car needs min_turn_radius > 0")

    @property
    def is_car(self) -> bool:
        return self.steering == "car"

    def w_limit(self, v: float) -> float:
        """The largest yaw rate at speed v: w_max, and |v| / R_min for a car (no turn at v = 0)."""
        return min(self.w_max, abs(v) / self.min_turn_radius) if self.is_car else self.w_max


@dataclass(frozen=True)
class DWAConfig:
    mode: str = "full"
    control_dt: float = 0.1   # s, the period the command is applied for (window size)
    horizon_s: float = 3.0
    step_s: float = 0.1
    n_v: int = 25
    n_w: int = 41
    heading: float = 1.0      # alpha
    clearance: float = 0.2    # beta
    velocity: float = 0.4     # gamma
    dynamic: float = 0.8      # delta
    path: float = 0.3         # beyond the paper: closeness of the end point to the global path
    path_scale_m: float = 1.0
    clearance_cap_m: float = 0.3
    dynamic_cap_m: float = 4.0
    sigma_k: float = 2.0
    dynamic_offset_m: float = 1.0
    separation_time_s: float = 1.5   # full mode: speed <= gap to the nearest track / this
    # full mode: how late a track's turn toward the rover is seen (:func:`separation_speed`): the
    # tracker's velocity estimate of a walker that turns back changes sign 0.36 s after the turn
    # (10 Hz detections, 0.05 m noise)
    separation_reaction_s: float = 0.3
    # full mode, skid-steer: behind a track that walks away ahead on the rover's heading line,
    # the separation rule also leaves room for the rover to get out of its way should the
    # track turn back (:func:`separation_speed`'s ``follow``), where it walks alone (no other
    # moving track within crowd_radius_m: ``FOLLOW_MIN_SPEED``)
    follow_clear: bool = True
    # ... and toward a track that walks at the rover along its heading line (within 45 degrees
    # of the line from it to the rover), where it walks alone: the rover stops early enough to
    # get out of its way before it arrives, not only to stop (``separation_speed``'s ``oncoming``)
    oncoming_clear: bool = True
    extend_s: float = 4.0     # full mode: dynamic critic beyond the horizon (rover stopped at the end)
    # full mode, in a crowd (crowd_tracks moving tracks within crowd_radius_m) or when no sample
    # is contact-free over the horizon (constant-velocity predictions of a crowd cover every arc
    # within 3 s): the least bad sample (:func:`crowd_step`). A predicted contact rules a sample
    # out only where the rover itself moves toward the track (the cosine of its bearing above
    # fault_cos; the track's disc grown by contact_growth_mps per second of prediction) within
    # its braking time |v| / dec_v + control_dt + commit_slack_s; the rest are ranked by
    # contact_weight_m / (time to the first predicted contact) + the deviation from the
    # preferred velocity (RVO's penalty), over the window's samples and a grid of
    # n_v_targets x n_w_targets velocity targets beyond it; last period's target stays while
    # within crowd_hysteresis of the best
    crowd_tracks: int = 4
    crowd_radius_m: float = 4.0
    commit_slack_s: float = 1.0
    fault_cos: float = 0.0
    contact_growth_mps: float = 0.2
    contact_weight_m: float = 1.0
    n_v_targets: int = 7
    n_w_targets: int = 13
    crowd_hysteresis: float = 0.15
    # the separation time (see separation_time_s) in a crowd, where only it counts (None: the
    # same; 0: no separation limit there)
    crowd_separation_s: float | None = None
    # s: against the map (walls, the map's edge), a rollout keeps this many seconds of its own
    # speed clear beyond the radius, but no more than the way it has driven: a vehicle strays
    # from its predicted arc more the faster it goes (ArduPilot's car, at 1.1 m/s, passed 0.03 m
    # inside a post its rollout had clear)
    wall_margin_s: float = 0.1
    goal_tolerance_m: float = 0.3
    slow_radius_m: float = 1.5

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.n_v < 2 or self.n_w < 3 or self.step_s <= 0 or self.horizon_s < self.step_s:
            raise ValueError("need n_v >= 2, n_w >= 3 and 0 < step_s <= horizon_s")
        if self.n_v_targets < 2 or self.n_w_targets < 3:
            raise ValueError("need n_v_targets >= 2 and n_w_targets >= 3")
        for k in ("wall_margin_s", "commit_slack_s", "contact_growth_mps", "contact_weight_m", "crowd_hysteresis", "crowd_radius_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be finite and >= 0, got {v}")
        if self.crowd_separation_s is not None and not (math.isfinite(self.crowd_separation_s)
                                                         and self.crowd_separation_s >= 0):
            raise ValueError(f"crowd_separation_s must be None or finite and >= 0, got {self.crowd_separation_s}")
        if not -1.0 <= self.fault_cos <= 1.0:
            raise ValueError(f"fault_cos must be in [-1, 1], got {self.fault_cos}")


@dataclass
class RobotState:
    x: float
    y: float
    yaw: float
    v: float = 0.0
    w: float = 0.0
    # the yaw rate the rollouts' ramps start from where it is not ``w`` (None: w): a car held
    # at full lock by an autopilot demand beyond it (``TurnResponse.rollout_w``)
    w_ramp: float | None = None
    # the speed demand the vehicle follows: the last command sent (None: not known, ``v``).
    # Where a car's speed lags its demand (``RobotLimits.stop_lag_s`` > 0), the dynamic window
    # and the rollouts' ramps start from it (:func:`demand_speed`)
    v_demand: float | None = None

    @property
    def w0(self) -> float:
        """The yaw rate a rollout's ramp starts from."""
        return self.w if self.w_ramp is None else self.w_ramp


def demand_speed(state: RobotState, limits: "RobotLimits") -> float:
    """The speed demand the window's speeds are reached from and the rollouts' ramps start at.

    A vehicle whose speed follows its demand with a lag (``limits.stop_lag_s`` > 0: ArduPilot's
    car coasts, 0.7 s) is still faster than its demand while it slows down. A window around its
    measured speed then sends, every period, a demand one period's deceleration below that
    speed, and never lower: the demand followed the lagging speed down at a fraction of
    ``dec_v`` (0.3 m/s^2 where the rollouts assumed 1.5; the firmware-fitted car drove into a
    wall of the narrow world at 0.36 m/s that way, every braking rollout admissible). From the
    demand the window reaches what the autopilot is told, and the rollouts' ramp is the stop
    the vehicle makes. The same for a skid-steer rover told its lag: ArduPilot's skid frame
    (0.23 s measured) windowed from its measured speed braked at about 0.12 m/s^2 of its 1 (each period's
    demand 0.05 m/s below a speed 0.23 s behind the demands), and drove on toward a walker who
    had turned back (README, "Behind the walker"). (An earlier round had kept the skid on its
    measured speed: the stub's firmware-like skid windowed from the demand touched a mover
    while moving in 2 of 150 suite runs, then not understood; re-measured in this one, see
    the README.) Without a lag, or without a known demand, it is the measured speed, as eq. 5
    has it."""
    if limits.stop_lag_s > 0.0 and state.v_demand is not None:
        return float(state.v_demand)
    return float(state.v)


@dataclass
class DWAResult:
    v: float
    w: float
    reason: str
    trajectory: np.ndarray                      # (T+1, 3) x, y, yaw of the chosen sample
    scores: dict = field(default_factory=dict)  # per critic, normalized, of the chosen sample
    admissible: int = 0
    samples: int = 0
    gap_m: float = math.inf                     # chosen sample: smallest predicted gap to a track (full mode)
    ends: np.ndarray | None = None              # (S, 3) end poses of every sample, and which were
    admissible_mask: np.ndarray | None = None   # admissible (references, not copies: for the view)
    crowd: bool = False                         # chosen by :func:`crowd_step` (no contact-free sample)
    target: tuple | None = None                 # ... the (v, w) target it steers toward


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


@dataclass
class SampleEval:
    """Per-sample outputs of the compiled evaluation (values only meaningful where admissible)."""
    n_t: int
    admissible: np.ndarray   # (S,) bool
    clearance: np.ndarray    # (S,) m, static (and, in classic/paper, current-obstacle) clearance
    dynamic: np.ndarray      # (S,) m, eq. 18 end distance (paper) or horizon minimum gap (full)
    contact_s: np.ndarray    # (S,) s, with ``commit``: first predicted contact with a moving track (inf: none)
    goal_dist: np.ndarray    # (S,) m, closest approach to the goal along the trajectory
    end: np.ndarray          # (S, 3) end pose


def evaluate_kept(state: RobotState, V, W, goal, grid, limits: RobotLimits, cfg: DWAConfig, obstacles=None,
                  **kw) -> SampleEval:
    """:func:`evaluate_samples` with the speed margin to the map (``cfg.wall_margin_s``) kept
    where any sample keeps it; where none does, the samples are judged on the bare bound: an arc
    that keeps the radius clear beats the straight stop "no admissible trajectory" ends in,
    which need not keep it (the skid-steer firmware rover, at 0.85 m/s 0.41 m from a shelf,
    found no arc with the margin and braked straight to 0.05 m of it)."""
    ev = evaluate_samples(state, V, W, goal, grid, limits, cfg, obstacles, **kw)
    if cfg.wall_margin_s > 0.0 and not ev.admissible.any():
        ev = evaluate_samples(state, V, W, goal, grid, limits, cfg, obstacles, margin=False, **kw)
    return ev


def evaluate_samples(state: RobotState, V: np.ndarray, W: np.ndarray, goal, grid: OccupancyGrid,
                     limits: RobotLimits, cfg: DWAConfig, obstacles=None, commit: bool = False,
                     ramp: np.ndarray | None = None, margin: bool = True,
                     static_horizon_s: float | None = None) -> SampleEval:
    """Roll out and check every (V[i], W[i]) over the horizon (see ``_dwa_kernel``). With
    ``commit``, a predicted contact with a moving track rules a sample out only within its
    braking time (:func:`_commit`), not over the whole horizon. ``ramp`` (per sample): (V, W)
    is a target reached at the acceleration limits from the present velocities (see
    :func:`ramp_rollout`), not an arc held from the start. ``margin=False``: against the map
    the bare bound, without ``cfg.wall_margin_s``. ``static_horizon_s``: the map is checked over
    that much of the horizon only (the tracks over all of it)."""
    V = np.ascontiguousarray(V, float)
    W = np.ascontiguousarray(W, float)
    ramp = np.zeros(len(V), np.bool_) if ramp is None else np.ascontiguousarray(ramp, np.bool_)
    # the arc length static clearance is compared over: the window's fastest held arc
    clear_len = float(np.abs(V[~ramp]).max(initial=0.0)) * cfg.horizon_s
    if limits.stop_lag_s > 0:
        # a vehicle that coasts: no sample holds a lower speed from the start, every one is the
        # demand's ramp with the vehicle's speed lagging it while it slows down
        ramp = np.ones(len(V), np.bool_)
    vd = demand_speed(state, limits)
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    n_static = n_t if static_horizon_s is None else min(n_t, max(int(math.ceil(static_horizon_s / cfg.step_s - 1e-9)), 1))
    S = len(V)
    obst = obstacles if obstacles is not None and len(obstacles.pos) else None
    if obst is not None:
        opos = np.ascontiguousarray(obst.pos, float).reshape(-1, 2)
        ovel = np.ascontiguousarray(obst.vel, float).reshape(-1, 2)
        orad = np.ascontiguousarray(obst.radius, float).reshape(-1)
        osig = position_sigma(obst.pos_cov)
    else:
        opos = ovel = np.zeros((0, 2))
        orad = osig = np.zeros(0)
    adm = np.zeros(S, np.bool_)
    clear = np.zeros(S)
    dyn = np.full(S, np.inf)
    endx = np.zeros(S); endy = np.zeros(S); endyaw = np.zeros(S); goal_d = np.zeros(S)
    ttc = np.full(S, np.inf)
    _k.evaluate(state.x, state.y, state.yaw, V, W, n_t, cfg.step_s, grid.distance_field,
                float(grid.origin[0]), float(grid.origin[1]), float(grid.resolution), limits.radius,
                opos, ovel, orad, osig, _MODE[cfg.mode], cfg.sigma_k,
                max(cfg.clearance_cap_m, cfg.dynamic_cap_m), cfg.extend_s,
                clear_len, float(goal[0]), float(goal[1]),
                adm, clear, dyn, endx, endy, endyaw, goal_d,
                _commit(np.where(ramp, np.maximum(np.abs(V), max(abs(state.v), abs(vd))), V), limits, cfg) if commit
                else np.full(S, np.inf), float(cfg.clearance_cap_m), ttc,
                commit, float(cfg.fault_cos),
                ramp, float(state.v), vd, float(state.w0), limits.acc_v, limits.dec_v, limits.acc_w, limits.dec_w,
                limits.min_turn_radius if limits.is_car else 0.0, float(cfg.contact_growth_mps),
                float(limits.stop_lag_s), float(cfg.wall_margin_s) if margin else 0.0, n_static,
                not limits.is_car)
    return SampleEval(n_t, adm, clear, dyn, ttc, goal_d, np.stack([endx, endy, endyaw], axis=1))


def position_sigma(cov) -> np.ndarray:
    """The standard deviation along the major axis of each 2x2 position covariance (K, 2, 2):
    the square root of the larger eigenvalue, in closed form (LAPACK per 2x2 matrix cost more
    than the rest of the track bookkeeping)."""
    cov = np.asarray(cov, float).reshape(-1, 2, 2)
    a, d = cov[:, 0, 0], cov[:, 1, 1]
    b = 0.5 * (cov[:, 0, 1] + cov[:, 1, 0])
    half = 0.5 * (a - d)
    return np.sqrt(np.maximum(0.5 * (a + d) + np.sqrt(half * half + b * b), 0.0))


NO_ADMISSIBLE = "no admissible trajectory: every sample collides or cannot brake in time"


def crowd_step(state: RobotState, carrot, grid: OccupancyGrid, limits: RobotLimits, cfg: DWAConfig, obstacles,
               V: np.ndarray, W: np.ndarray, v_lo: float, v_hi: float, v_top: float, prefer=None) -> DWAResult:
    """The full DWA's decision in a crowd, or when no sample is contact-free over the horizon.

    Standing still is no safe choice there: a track predicted to walk into the rover does so
    whether it stands or not (pedestrians who do not see it walked into the standing rover).
    So the rule becomes the rover's own part only: no sample may move the rover toward a track
    it is predicted to touch (bearing cosine above ``fault_cos``; the track's disc grown by
    ``contact_growth_mps`` per second, its velocity being an estimate) within its braking time
    plus ``commit_slack_s``, nor touch the map or a parked track over the horizon. Of the rest,
    including velocity targets beyond the window reached at the acceleration limits (speeding
    away, turning well aside), the one with the least ``contact_weight_m / t_contact + |v - v_pref|`` (the penalty
    of RVO, van den Berg et al. 2008): t_contact is the first predicted contact with a moving
    track over the horizon and the extension (none: 0), v the sample's mean velocity over the
    horizon, v_pref ``v_top`` toward the carrot. A target chosen is commanded by the first step
    of its ramp. ``prefer``: the target chosen last period, kept while its penalty is within
    ``crowd_hysteresis`` of the best (without it the choice flipped between speeding up and
    backing off from one period to the next, and the rover crawled at the mean)."""
    Vx, Wx, ramp = _with_targets(state, limits, cfg, V, W, v_lo, v_hi, v_top)
    if prefer is not None:
        Vx = np.append(Vx, prefer[0])
        Wx = np.append(Wx, prefer[1])
        ramp = np.append(ramp, True)
    ev = evaluate_kept(state, Vx, Wx, carrot, grid, limits, cfg, obstacles, commit=True, ramp=ramp)
    stop = np.array([[state.x, state.y, state.yaw]])
    if not ev.admissible.any():
        return DWAResult(0.0, 0.0, NO_ADMISSIBLE, stop, {}, 0, len(Vx))
    T = cfg.horizon_s
    dx, dy = carrot[0] - state.x, carrot[1] - state.y
    L = math.hypot(dx, dy)
    reach = min(max(v_top, 0.0) * T, L)
    px = state.x + (dx / L * reach if L > 1e-9 else 0.0)
    py = state.y + (dy / L * reach if L > 1e-9 else 0.0)
    deviation = np.hypot(ev.end[:, 0] - px, ev.end[:, 1] - py) / T
    urgency = np.where(np.isfinite(ev.contact_s), cfg.contact_weight_m / np.maximum(ev.contact_s, cfg.step_s), 0.0)
    penalty = np.where(ev.admissible, urgency + deviation, np.inf)
    k = int(np.argmin(penalty))
    if prefer is not None and penalty[-1] <= penalty[k] + cfg.crowd_hysteresis:
        k = len(Vx) - 1
    n_t = ev.n_t
    if ramp[k]:
        traj = ramp_rollout(state, float(Vx[k]), float(Wx[k]), n_t, cfg.step_s, limits)
        v, w = ramp_step(as_stopped(demand_speed(state, limits), float(Vx[k]), limits), state.w, float(Vx[k]), float(Wx[k]), limits,
                         cfg.control_dt)
        if limits.is_car:
            w = min(max(w, -limits.w_limit(v)), limits.w_limit(v))
    else:
        traj = sample_trajectory(state, float(Vx[k]), float(Wx[k]), n_t, cfg.step_s, limits)
        v, w = float(Vx[k]), float(Wx[k])
    return DWAResult(v, w, "ok", traj, {"urgency": float(urgency[k]), "deviation": float(deviation[k])},
                     int(ev.admissible.sum()), len(Vx), float(ev.dynamic[k]), ev.end, ev.admissible, crowd=True,
                     target=(float(Vx[k]), float(Wx[k])))


def _with_targets(state: RobotState, limits: RobotLimits, cfg: DWAConfig, V, W, v_lo: float, v_hi: float,
                  v_top: float):
    """The window's samples plus a coarse grid of velocity targets outside it (speeds from
    v_min to ``v_top``, yaw rates over +-w_max), flagged as ramps."""
    w_lo, w_hi = _w_band(state, limits, cfg.control_dt)
    return _k.with_targets(np.ascontiguousarray(V, float), np.ascontiguousarray(W, float), float(v_lo), float(v_hi),
                           float(w_lo), float(w_hi), float(limits.v_min), float(v_top), float(limits.w_max),
                           int(cfg.n_v_targets), int(cfg.n_w_targets))


def ramp_step(v: float, w: float, v_t: float, w_t: float, limits: RobotLimits, dt: float) -> tuple[float, float]:
    """One step of dt toward the target (v_t, w_t) at the acceleration limits (speeding up at
    acc, slowing down or reversing at dec; a car's yaw rate is held to |v| / R_min by the
    caller). The same rule as the compiled ramp rollout (one compiled definition for both)."""
    v, w = _k.ramp_vw(float(v), float(w), float(v_t), float(w_t), float(limits.acc_v), float(limits.dec_v),
                      float(limits.acc_w), float(limits.dec_w), float(dt))
    return float(v), float(w)


def ramp_rollout(state: RobotState, v_t: float, w_t: float, n_t: int, step: float, limits: RobotLimits) -> np.ndarray:
    """(n_t + 1, 3) poses of a ramp toward (v_t, w_t): each step the velocities move toward the
    target at the limits (:func:`ramp_step`), then an exact arc at them. With the limits'
    ``stop_lag_s`` the ramped speed is the demand, and while slowing down the vehicle's speed
    lags it (first order; speeding up a car's is taken at the demand, the conservative side,
    a skid-steer rover's lags it too: its yaw rate turns it at the speed it has), the demand
    starting at :func:`demand_speed`."""
    return _k.ramp_rollout(float(state.x), float(state.y), float(state.yaw), float(state.v),
                           demand_speed(state, limits), float(state.w0),
                           float(v_t), float(w_t), int(n_t), float(step), float(limits.acc_v), float(limits.dec_v),
                           float(limits.acc_w), float(limits.dec_w), float(limits.w_max),
                           float(limits.min_turn_radius) if limits.is_car else 0.0, float(limits.stop_lag_s),
                           not limits.is_car)


def arc_step(x: float, y: float, yaw: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """The pose after ``dt`` on the exact arc of speed v and yaw rate w (a line when w is 0)."""
    if abs(w) < 1e-9:
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw
    return (x + v / w * (math.sin(yaw + w * dt) - math.sin(yaw)),
            y - v / w * (math.cos(yaw + w * dt) - math.cos(yaw)), yaw + w * dt)


def sample_trajectory(state: RobotState, v: float, w: float, n_t: int, step: float, limits: RobotLimits) -> np.ndarray:
    """The predicted poses of a window sample: its arc held from the start, or with a stop lag
    the ramp the kernel rolled out for it."""
    if limits.stop_lag_s > 0:
        return ramp_rollout(state, v, w, n_t, step, limits)
    return rollout(state, np.array([v]), np.array([w]), np.arange(n_t + 1) * step)[0]


def _commit(V: np.ndarray, limits: RobotLimits, cfg: DWAConfig) -> np.ndarray:
    """Per sample: how long a predicted contact with a moving track rules it out."""
    if cfg.mode != "full" or not math.isfinite(cfg.commit_slack_s):
        return np.full(len(V), np.inf)
    return np.abs(V) / limits.dec_v + limits.stop_lag_s + cfg.control_dt + cfg.commit_slack_s


def _polyline_distance(x: np.ndarray, y: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance from each point (x[i], y[i]) to a polyline (M, 2) (compiled)."""
    out = np.empty(len(x))
    _k.polyline_distance(np.ascontiguousarray(x, float), np.ascontiguousarray(y, float),
                         np.ascontiguousarray(path, float), out)
    return out


def _path_clearance(path: np.ndarray, grid: OccupancyGrid) -> float:
    """The smallest distance-field value along a polyline (sampled every half cell)."""
    path = np.ascontiguousarray(path, float).reshape(-1, 2)
    if len(path) < 2:
        return math.inf
    return float(_lk.path_min_field(path, grid.distance_field, float(grid.origin[0]), float(grid.origin[1]),
                                    float(grid.resolution)))


def _w_band(state: RobotState, limits: RobotLimits, dt: float) -> tuple[float, float]:
    """The yaw rates reachable within one period (eq. 5's window for w)."""
    return max(-limits.w_max, state.w - limits.dec_w * dt), min(limits.w_max, state.w + limits.acc_w * dt)


def stoppable_speed(dec_v: float, horizon_s: float) -> float:
    """The highest speed a braking at dec_v stops within horizon_s (the local planner's window
    must hold its braking time, |v| / (2 dec_v), within its horizon: eq. 5's V_a)."""
    return 2.0 * dec_v * horizon_s


def as_stopped(v_now: float, v_to: float, limits: RobotLimits) -> float:
    """The speed a reversal toward ``v_to`` starts from: 0 where the vehicle rolls the other
    way slower than ``limits.min_speed`` (the autopilot holds no demand there: ArduPilot's car,
    told to stop, rolled on at 0.06 m/s for 1.5 s; a window around that roll never held a
    reversing speed, and the car stood pinned where a walker walked into it), else ``v_now``."""
    if limits.min_speed > 0 and v_now * v_to < 0 and abs(v_now) < limits.min_speed:
        return 0.0
    return v_now


def speed_window(v_now: float, limits: RobotLimits, dt: float, v_top: float | None = None) -> tuple[float, float]:
    """[v_lo, v_hi]: the speeds reachable in one period dt (at most ``v_top``), a slow roll
    counting as a stop toward the other way (:func:`as_stopped`); a vehicle coming in faster
    than ``v_top`` brakes as hard as allowed (v_hi = v_lo)."""
    v_lo = max(limits.v_min, as_stopped(v_now, -1.0, limits) - limits.dec_v * dt)
    v_hi = min(limits.v_max if v_top is None else v_top, as_stopped(v_now, 1.0, limits) + limits.acc_v * dt)
    return v_lo, max(v_hi, v_lo)


def creeping(v, v_now: float, limits: RobotLimits, dt: float):
    """Where a speed demand ``v`` (scalar or array) is a creep the vehicle does not hold: 0 < |v| <
    ``limits.min_speed``, and not a speed-up through low speeds: one that changes the speed by
    at least three quarters of the period's acceleration (``acc_v`` dt) in its own direction,
    from rest, from a slow roll the other way (a car's cusp: the firmware's car coasted
    backwards at 0.05-0.02 m/s for 3 s after a reverse leg), or on the way up. Dithering
    between small demands either way (+0.01 after a roll at 0.02 m/s, -0.01 from it) stays a
    creep."""
    v = np.asarray(v, float)
    if limits.min_speed <= 0:
        return np.zeros(v.shape, bool)
    up = (v - v_now) * np.sign(v) >= 0.75 * limits.acc_v * dt - 1e-12
    return (np.abs(v) > 0) & (np.abs(v) < limits.min_speed) & ~up


def window_samples(state: RobotState, limits: RobotLimits, cfg: DWAConfig, v_lo: float, v_hi: float):
    """The (v, w) samples of the dynamic window: n_v speeds in [v_lo, v_hi] x n_w yaw rates in
    the reachable band around the present yaw rate (plus w = 0 where the band holds it). For a
    car each speed's band is cut to |w| <= |v| / R_min (Ackermann: constant-curvature arcs no
    tighter than the turning radius, no turn at v = 0); where the cut band is empty (the car
    slows down in a turn) the sample keeps the feasible rate nearest the present one."""
    w_lo, w_hi = _w_band(state, limits, cfg.control_dt)
    # (compiled: the same values in the same order as the numpy code it replaced, which
    # tests/test_local_kernels.py keeps as the reference)
    return _k.window_samples(float(v_lo), float(v_hi), int(cfg.n_v), float(w_lo), float(w_hi), int(cfg.n_w),
                             demand_speed(state, limits), float(state.w), float(limits.min_speed),
                             0.75 * limits.acc_v * cfg.control_dt - 1e-12,
                             float(limits.min_turn_radius) if limits.is_car else 0.0, float(limits.w_max))


def top_speed(state: RobotState, goal, limits: RobotLimits, cfg: DWAConfig, obstacles=None,
              stop_rule: bool = True) -> float:
    """The highest speed the window may reach this period: the goal slow-down (eq. 4 and 5 with
    the approach cap) and, in full mode, the speed and separation limit toward each track."""
    d_goal = math.hypot(goal[0] - state.x, goal[1] - state.y)
    # eq. 4 and 5; near the goal the top speed is what can still brake, at half the deceleration
    # limit (comfortable, and margin for the actuator lag), to the middle of the tolerance ring:
    # braking toward its outer edge left every stop on the edge, where any pose error or link
    # latency turns "arrived" into a miss
    # (v^2 / dec_v = d; with a stop lag, v^2 / dec_v + v stop_lag_s = d)
    room = max(d_goal - 0.5 * cfg.goal_tolerance_m, 0.0)
    lag = limits.stop_lag_s
    v_stop = 0.5 * limits.dec_v * (math.sqrt(lag * lag + 4.0 * room / limits.dec_v) - lag) if lag > 0 \
        else math.sqrt(limits.dec_v * room)
    # (a coasting vehicle starts slowing down where v_max's lagged stop needs it)
    slow = max(cfg.slow_radius_m, limits.v_max ** 2 / limits.dec_v + limits.v_max * lag + 0.5 * cfg.goal_tolerance_m) \
        if lag > 0 else cfg.slow_radius_m
    v_top = min(limits.v_max, v_stop + 0.05) if d_goal < slow else limits.v_max
    sep_s = cfg.separation_time_s if stop_rule or cfg.crowd_separation_s is None else cfg.crowd_separation_s
    if cfg.mode == "full" and sep_s > 0 and obstacles is not None and len(obstacles.pos):
        v_top = min(v_top, separation_speed(state.x, state.y, state.yaw, obstacles, limits, sep_s,
                                            reaction_s=cfg.separation_reaction_s, stop_rule=stop_rule,
                                            **_lone_rules(state, obstacles, limits, cfg)))
    return v_top


def separation_speed(x: float, y: float, yaw: float, obstacles, limits: RobotLimits, separation_time_s: float,
                     directional: bool = True, reaction_s: float = 0.0, stop_rule: bool = True,
                     follow: bool = False, oncoming: bool = False) -> float:
    """Speed and separation monitoring (after ISO/TS 15066's protective separation distance):
    the highest speed at which the rover, at (x, y, yaw), keeps its distance to every track.
    Predictions can be wrong (a pedestrian turns back), so two rules, the stricter one counts:
    - it never closes the present gap faster than in ``separation_time_s``;
    - it can stop before the gap closes even if the track turns straight at it now at its
      pace u (:func:`track_speed`: its present speed, or the speed it has been moving at if
      higher) and the rover sees that ``reaction_s`` late: the rover's distance
      c reaction_s + c^2 / (2 dec_v) + c stop_lag_s (its speed loop's coast) plus the track's
      u (reaction_s + 2 age + the time until the rover is slower than 0.05 m/s, the demand
      ramped down at dec_v and the speed following it with the stop lag's first-order lag) is
      at most the gap. ``age`` (``obstacles.age``, per track; 0 without it) is how long its
      position was predicted on from its last measurement: the service predicts the tracks to
      when the command takes effect (the link's latency, 0.4-0.5 s on the firmware car), and a
      track predicted on walking away may have turned back instead, 2 u age nearer (a car
      following a walker who walks away kept 0.3-0.5 m behind at 0.25 m/s on that predicted
      gap, and the walker turned back into it). The stop lag is the larger of ``limits.stop_lag_s`` and ``limits.separation_lag_s``
      (the measured one). Without a stop lag this seldom binds below 1 m/s; a car whose speed
      loop coasts (ArduPilot's: 0.7 s) it keeps two to three times as far.
    ``directional``: what counts is the rover's own speed toward each track, c = v cos(bearing):
    a track dead ahead caps the speed, one abeam does not (forward motion does not close that
    gap), one behind neither. (A cap on the speed from every track ahead kept the rover at half
    speed in a crowd, where tracks 1 m away abeam are the norm.) Otherwise every track counts as
    if dead ahead. A track already touching the rover's disc allows 0.05 m/s. +inf: no cap. The
    result carries 0.05 m/s of slack (a crawl is always allowed). ``stop_rule`` False: the
    separation time only (where stopping is no safe choice: :func:`crowd_step`).
    ``follow`` (with the stopping rule): behind a track ahead on its heading
    line (within the track's radius + the rover's + ``FOLLOW_MARGIN_M`` of it) that walks away
    from it (0.1 m/s or more), stopping is not enough: should it turn back, it walks into the
    standing rover (a blind walker does). So the track's walk also counts the time the rover
    then needs to get out of its way (:func:`clear_time`: a right-angle turn in place and the
    rest of that distance driven from rest). Without it the rover followed a walker 1 m behind
    at his pace, and when he turned back it could stop but not get out of his way: a stopped
    contact in every real-firmware skid drive of ``rovernav firmware --walker`` (6 of 6), and in
    8 of 12 seeds of the stub's (configs/scenarios/walker_depot_away.toml; 2 of 12 with it).
    (Judged on the track's own course line instead, whose direction is the tracker's jittering
    velocity, it held the rover back as far and left 6 of 8 of those seeds with the contact.)
    A car cannot turn in place: its time is :func:`clear_time_car` (the arc off the line at its
    tightest radius, and that arc's reach toward the track); a car that cannot reverse had no
    other way out (noreverse seeds 149 and 157 with the firmware's response: it stopped in a
    walker's way and he walked into it, 0.45-0.55 m deep).
    ``oncoming`` (with the stopping rule): the same time to get out of the
    way counts for a track on the heading line that walks at the rover (its velocity within 45
    degrees of the line from it to the rover, 0.1 m/s or more). Stopping alone is no answer to
    it either: it walks into the standing rover. (Behind the walker of the firmware drive, his
    turn makes him oncoming: the follow rule's room then holds through it. Measured gain so far:
    none with the skid told its stop lag, on the firmware or in the stub's drive,
    configs/scenarios/walker_depot_away.toml, seeds 1-12: 1 run of 12 with a contact either
    way; untold, in the stub, it took seed 5's contact away. README, "The skid frame behind the
    walker, told its lag".)"""
    pos = np.ascontiguousarray(obstacles.pos, float)
    if not len(pos):
        return math.inf
    age = getattr(obstacles, "age", None)
    age = np.zeros(len(pos)) if age is None else np.ascontiguousarray(age, float).reshape(-1)
    rad = np.ascontiguousarray(obstacles.radius, float).reshape(-1)
    if not stop_rule:     # the separation time only (a standing track, a vehicle that stops at once)
        return float(_k.separation_speed(float(x), float(y), float(yaw), pos.reshape(-1, 2), np.zeros(len(pos)),
                                         rad, age, np.zeros(len(pos)), float(limits.radius), float(separation_time_s), math.inf, 0.0,
                                         0.0, bool(directional), STAND_SPEED))
    extra = np.zeros(len(pos))
    pace = track_speed(obstacles)
    if follow or oncoming:
        vel = np.asarray(obstacles.vel, float).reshape(-1, 2)
        rx, ry = pos[:, 0] - x, pos[:, 1] - y                  # each track from the rover
        ch, sh = math.cos(yaw), math.sin(yaw)
        lateral = np.abs(ry * ch - rx * sh)                    # off the rover's heading line
        reach = rad + limits.radius + FOLLOW_MARGIN_M
        ahead = (rx * ch + ry * sh > 0.0) & (lateral < reach)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        along = vel[:, 0] * rx + vel[:, 1] * ry                # its speed away from the rover x distance
        walks = speed >= FOLLOW_MIN_SPEED
        away = follow & walks & (along > 0.0)
        toward = oncoming & walks & (-along >= ONCOMING_COS * speed * np.hypot(rx, ry))
        out = clear_time_car(limits, reach - lateral, pace) if limits.is_car else clear_time(limits, reach - lateral)
        extra = np.where(ahead & (away | toward), out, 0.0)
    return float(_k.separation_speed(float(x), float(y), float(yaw), pos.reshape(-1, 2), pace,
                                     rad, age, extra, float(limits.radius), float(separation_time_s), float(limits.dec_v),
                                     float(max(limits.stop_lag_s, limits.separation_lag_s)),
                                     float(reaction_s), bool(directional), STAND_SPEED))


ONCOMING_COS = math.cos(math.radians(45.0))   # the oncoming rule's cone around the line to the rover


def _lone_rules(state: RobotState, obstacles, limits: RobotLimits, cfg: DWAConfig) -> dict:
    """The follow and oncoming rules of :func:`separation_speed` for this state: only while at
    most one moving track (``FOLLOW_MIN_SPEED``) is within ``crowd_radius_m``."""
    if not (cfg.follow_clear or cfg.oncoming_clear) \
            or _moving_near(state, obstacles, cfg.crowd_radius_m, FOLLOW_MIN_SPEED) > 1:
        return {}
    return {"follow": cfg.follow_clear, "oncoming": cfg.oncoming_clear}


FOLLOW_MARGIN_M = 0.1   # how far beyond the contact distance the rover gets out of a followed track's line
# the follow rule: the least speed of a track that walks (the one followed; the others that make
# it not alone). It holds where at most one such track is within crowd_radius_m (the one
# followed): among several the way out it budgets for is not free to take, and held behind each
# walker ahead it cost the crowd worlds time (crowd_blind, 50 seeds, the same 41 arrivals: 2.24
# -> 2.41x the free-space time, stopped contacts 6.3 -> 6.6 per run; held to a walker on his
# own: 2.25x, 6.1)
FOLLOW_MIN_SPEED = 0.1


def _moving_near(state: RobotState, obstacles, radius: float, min_speed: float = 0.0) -> int:
    """How many tracks within ``radius`` of the rover move (faster than ``min_speed``; 0: any
    nonzero velocity)."""
    vel = np.asarray(obstacles.vel, float).reshape(-1, 2)
    rel = np.asarray(obstacles.pos, float).reshape(-1, 2) - (state.x, state.y)
    sp = np.hypot(vel[:, 0], vel[:, 1])
    moving = sp >= min_speed if min_speed > 0.0 else sp > 0.0
    return int(((np.hypot(rel[:, 0], rel[:, 1]) < radius) & moving).sum())


def clear_time(limits: RobotLimits, d) -> np.ndarray:
    """The time (s) a skid-steer rover standing on a line needs to be ``d`` m (per item) off it:
    a right-angle turn in place, its yaw rate ramped at ``acc_w`` up to ``w_max``, then ``d``
    driven from rest at ``acc_v`` (no time to slow the turn: the drive can start on its way).
    For the default limits and 0.7 m, 2.5 s; ArduPilot's skid frame (its turn-rate ramp,
    ATC_STR_ACC_MAX 120 deg/s^2) 2.6 s."""
    th = 0.5 * math.pi
    t1 = limits.w_max / limits.acc_w
    a1 = 0.5 * limits.w_max * t1
    turn = math.sqrt(2.0 * th / limits.acc_w) if a1 >= th else t1 + (th - a1) / limits.w_max
    return turn + np.sqrt(2.0 * np.maximum(np.asarray(d, float), 0.0) / limits.acc_v)


def clear_time_car(limits: RobotLimits, d, u) -> np.ndarray:
    """The time (s, per item) a car on a line needs to be ``d`` m off it, should a walker ahead
    on it turn back at speed ``u``: an arc at its tightest radius R, theta = acos(1 - d / R)
    (beyond R a quarter turn, then straight on), driven from rest at ``acc_v``; and the arc's
    reach along the line (R sin theta), which it drives toward him, counted as his walk at his
    speed. A car cannot turn in place: for R 0.9 m and 0.5 m, 1.4 s of arc and 2 s of his walk
    at 0.4 m/s."""
    R = max(limits.min_turn_radius, 1e-3)
    d = np.maximum(np.asarray(d, float), 0.0)
    th = np.arccos(np.clip(1.0 - d / R, 0.0, 1.0))
    arc = np.where(d < R, R * th, R * 0.5 * math.pi + (d - R))
    fwd = np.where(d < R, R * np.sin(th), R)
    return np.sqrt(2.0 * arc / limits.acc_v) + fwd / np.maximum(np.asarray(u, float), FOLLOW_MIN_SPEED)


def track_speed(obstacles) -> np.ndarray:
    """Per track the speed it may turn at the rover with: its present speed, or the speed it
    has been moving at (``obstacles.pace``, when given) if that is higher. During a walker's
    turn back its velocity estimate passes through zero; the walker still comes back at its
    pace (stopgo seed 84: the estimate read 0.07-0.28 m/s of a 0.43 m/s walker for 0.4 s after
    its turn, and the rover kept 0.4-0.55 m/s into it)."""
    vel = np.asarray(obstacles.vel, float).reshape(-1, 2)
    u = np.hypot(vel[:, 0], vel[:, 1])
    pace = getattr(obstacles, "pace", None)
    if pace is not None:
        u = np.maximum(u, np.asarray(pace, float).reshape(-1))
    return np.ascontiguousarray(u)


def in_crowd(state: RobotState, cfg: DWAConfig, obstacles) -> bool:
    """The full DWA's crowd: at least ``crowd_tracks`` moving tracks within ``crowd_radius_m``."""
    if not (cfg.mode == "full" and cfg.crowd_tracks > 0 and obstacles is not None and len(obstacles.pos)):
        return False
    return _moving_near(state, obstacles, cfg.crowd_radius_m) >= cfg.crowd_tracks


def dwa_step(state: RobotState, carrot: tuple[float, float], goal: tuple[float, float],
             grid: OccupancyGrid, limits: RobotLimits, cfg: DWAConfig,
             obstacles=None, path: np.ndarray | None = None, prefer=None) -> DWAResult:
    """One DWA decision. ``obstacles``: an object with ``pos`` (K, 2), ``vel`` (K, 2),
    ``radius`` (K,) and ``pos_cov`` (K, 2, 2) at the current time (e.g. ``Tracker.predict``)."""
    stop = np.array([[state.x, state.y, state.yaw]])
    d_goal = math.hypot(goal[0] - state.x, goal[1] - state.y)
    if d_goal <= cfg.goal_tolerance_m:
        return DWAResult(0.0, 0.0, "arrived", stop)
    dt = cfg.control_dt
    if max(limits.v_max, -limits.v_min) > stoppable_speed(limits.dec_v, cfg.horizon_s):
        raise ValueError("horizon_s is shorter than the braking time |v|/(2 dec_v): V_a would not hold")
    crowd = in_crowd(state, cfg, obstacles)
    # in a crowd standing is no safe choice (the tracks walk into a standing rover), so the
    # separation rule's distance to stop in is moot there and only its separation time counts
    v_top = top_speed(state, goal, limits, cfg, obstacles, stop_rule=not crowd)
    v_lo, v_hi = speed_window(demand_speed(state, limits), limits, dt, v_top)
    V, W = window_samples(state, limits, cfg, v_lo, v_hi)
    d_carrot = math.hypot(carrot[0] - state.x, carrot[1] - state.y)
    final = d_goal < cfg.slow_radius_m and math.hypot(carrot[0] - goal[0], carrot[1] - goal[1]) < 1e-6
    # a carrot within the reach of the fastest rollout (the path turns behind a corner, or
    # threads a passage): the heading at the end points flips for every rollout that passes it,
    # and standing still would score best; the progress toward it is scored instead (the
    # trajectories' closest approach to it, as on the final approach to the goal)
    near = not final and d_carrot < limits.v_max * cfg.horizon_s
    target = carrot if near else goal
    if crowd:
        return crowd_step(state, carrot, grid, limits, cfg, obstacles, V, W, v_lo, v_hi, v_top, prefer)
    ev = evaluate_kept(state, V, W, target, grid, limits, cfg, obstacles)
    if cfg.mode == "full" and obstacles is not None and len(obstacles.pos) and not ev.admissible.any():
        # in a crowd the constant-velocity predictions cover every arc somewhere within the
        # horizon: the rover froze, and stood where the tracks walked into it. There no
        # trajectory is contact-free, and the choice is the least bad one (:func:`crowd_step`)
        return crowd_step(state, carrot, grid, limits, cfg, obstacles, V, W, v_lo, v_hi, v_top, prefer)
    n_t = ev.n_t
    admissible, clear, dyn, goal_d = ev.admissible, ev.clearance, ev.dynamic, ev.goal_dist
    endx, endy, endyaw = ev.end[:, 0], ev.end[:, 1], ev.end[:, 2]
    S = len(V)
    n_adm = int(admissible.sum())
    if n_adm == 0:
        return DWAResult(0.0, 0.0, NO_ADMISSIBLE, stop, {}, 0, S)
    cap = cfg.clearance_cap_m
    if path is not None and len(path) >= 2:
        # where the path itself threads a passage with less clearance than the cap, trajectories
        # that keep the path's clearance are not worse than standing outside it: without this the
        # clearance critic keeps the rover in front of every passage just wider than it
        cap = min(cap, max(_path_clearance(path, grid) - limits.radius, 0.02))

    # heading: toward the carrot from each end point (pi - |error|: higher is better); on the
    # final approach (carrot at the goal, inside slow_radius) the progress made toward the goal
    # (closest approach along the trajectory), which has no reversal when an arc passes the goal.
    # clearance capped (see above); velocity V - v_min; dynamic: the predicted gap capped, in full
    # mode with an offset (under eq. 16's sum normalization a term whose values are all near zero,
    # an obstacle close to every sample, would otherwise outweigh every other term; paper: eq. 18
    # as printed); path: a smooth, never-zero shape of the end point's distance to the path (a
    # term that is zero for most samples would outweigh the others). Eq. 16-17 in the kernel
    names = ["heading", "clearance", "velocity"] + (["dynamic"] if cfg.mode in ("paper", "full") else [])
    path_term = np.zeros(0)
    if cfg.path > 0 and path is not None and len(path) >= 2:
        path_term = cfg.path_scale_m / (cfg.path_scale_m + _polyline_distance(endx, endy, path))
        names.append("path")
    normed = np.zeros(5)
    best = _k.score(admissible, np.ascontiguousarray(V, float), _k.HEADING_PROGRESS if (final or near) else
                    _k.HEADING_BEARING, d_goal if final else d_carrot, float(carrot[0]), float(carrot[1]),
                    endx, endy, endyaw, goal_d, clear, float(cap), dyn, float(cfg.dynamic_cap_m),
                    float(cfg.dynamic_offset_m), path_term,
                    np.array([cfg.heading, cfg.clearance, cfg.velocity, cfg.dynamic, cfg.path], float),
                    float(limits.v_min), _MODE[cfg.mode], normed)
    slot = {"heading": 0, "clearance": 1, "velocity": 2, "dynamic": 3, "path": 4}
    traj = sample_trajectory(state, float(V[best]), float(W[best]), n_t, cfg.step_s, limits)
    return DWAResult(float(V[best]), float(W[best]), "ok", traj,
                     {k: float(normed[slot[k]]) for k in names}, n_adm, len(V),
                     float(dyn[best]) if cfg.mode == "full" else math.inf, ev.end, admissible)

"""Closed-loop simulation in-process: the sitl world driven in lockstep by rovernav's stack.

Each control period: due sensor scans -> tracker (moving obstacles) and map updates (hidden
static obstacles) -> replan if the path ahead is blocked -> tracker prediction -> local
controller (DWA + recoveries) -> rover command -> world physics for one period. The world
referees collisions and clearances; rovernav never reads the world's ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rovernav.control import DWAConfig, LocalController, RecoveryConfig, RobotLimits, RobotState
from rovernav.control.kinematics import TurnResponse
from rovernav.control.local import RECOVERY_STATES
from rovernav.errors import PlanningError
from rovernav.navmap import NavMap
from rovernav.tracking import Detection, Tracker, TrackerConfig
from sitl.scenario import Scenario
from sitl.world import World

PLANNERS = ("classic", "improved")


@dataclass(frozen=True)
class SimConfig:
    planner: str = "improved"
    dwa_mode: str = "full"
    control_dt: float = 0.1
    plan_margin_m: float = 0.4       # extra inflation for the global plan beyond the radius
    replan_min_interval_s: float = 1.0
    max_map_replans: int = 20
    record: bool = True
    blind: bool = False              # ignore tracks (a check that a scenario is a real threat)
    dwa_overrides: tuple = ()        # (("field", value), ...) applied to DWAConfig
    recovery_overrides: tuple = ()   # (("field", value), ...) applied to RecoveryConfig

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {self.planner!r}")


@dataclass
class SimResult:
    scenario: str
    planner: str
    dwa: str
    success: bool
    final_state: str
    reason: str
    time_s: float
    path_length_m: float
    global_path_length_m: float
    collisions: int
    collisions_moving: int
    collisions_stopped: int
    collisions_static: int
    min_clearance_static: float
    min_clearance_dynamic: float
    replans: int
    recoveries: list = field(default_factory=list)
    contacts: list = field(default_factory=list)
    trace: dict = field(default_factory=dict)      # per control tick arrays (when recording)
    paths: list = field(default_factory=list)      # global paths (initial, then replans)

    def summary(self) -> dict:
        keys = ("scenario", "planner", "dwa", "success", "final_state", "reason", "time_s", "path_length_m",
                "global_path_length_m", "collisions", "collisions_moving", "collisions_stopped",
                "collisions_static", "min_clearance_static", "min_clearance_dynamic", "replans")
        out = {k: getattr(self, k) for k in keys}
        for k in ("time_s", "path_length_m", "global_path_length_m", "min_clearance_static", "min_clearance_dynamic"):
            out[k] = round(float(out[k]), 4) if math.isfinite(out[k]) else None
        out["path_ratio"] = round(self.path_length_m / self.global_path_length_m, 4) \
            if self.global_path_length_m > 0 else None
        out["recoveries"] = self.recoveries
        out["contacts"] = self.contacts
        return out


def limits_of(scn: Scenario) -> RobotLimits:
    r = scn.rover
    return RobotLimits(v_min=r.v_min, v_max=r.v_max, w_max=r.w_max, acc_v=r.acc_v, dec_v=r.dec_v,
                       acc_w=r.acc_w, dec_w=r.dec_w, radius=r.radius_m, steering=r.steering,
                       min_turn_radius=r.min_turn_radius_m)


def _polyline_length(p: np.ndarray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def run(scn: Scenario, cfg: SimConfig = SimConfig(), seed: int | None = None, probe=None) -> SimResult:
    """Run one scenario. ``probe(t, nav, ctl, cmd)`` (optional) is called every control tick."""
    world = World(scn, seed)
    lim = limits_of(scn)
    # the rover's map: the scenario map, without the hidden obstacles
    nav = NavMap(world.grid, scn.rover.radius_m, cfg.plan_margin_m, cfg.planner)
    dcfg = DWAConfig(mode=cfg.dwa_mode, control_dt=cfg.control_dt,
                     goal_tolerance_m=scn.goal_tolerance_m, **dict(cfg.dwa_overrides))
    ctl = LocalController(lim, dcfg, RecoveryConfig(**dict(cfg.recovery_overrides)))
    turn = TurnResponse(lim)
    sent = (0.0, 0.0)
    x0, x1, y0, y1 = world.grid.extent
    tracker = Tracker(TrackerConfig(bounds=(x0, x1, y0, y1), meas_std_m=max(scn.sensor.noise_m, 0.02)))
    start = (scn.rover.start[0], scn.rover.start[1])
    paths = []
    try:
        path = nav.plan(start, scn.goal)
    except PlanningError as e:
        return _result(scn, cfg, world, False, "failed", f"no initial plan: {e}", 0.0, 0.0, 0, ctl, {}, paths)
    paths.append(path)
    global_len = _polyline_length(path)
    ctl.set_path(path, 0.0, grid=nav.local_grid, pose=tuple(world.pose()[:3]))
    trace: dict[str, list] = {k: [] for k in ("t", "x", "y", "yaw", "v", "w", "cmd_v", "cmd_w", "sent_w", "state",
                                              "tracks", "admissible", "obstacles", "nudge")}
    replans = 0
    last_replan = -math.inf
    n_ticks = int(math.ceil(scn.duration_s / cfg.control_dt))
    t = 0.0
    for _ in range(n_ticks):
        t = world.t
        for ob in world.observations():
            dets = [Detection(d.x, d.y, d.vx, d.vy, d.radius, None, d.id) for d in ob.detections]
            tracker.update(ob.t_meas, dets)
            if nav.add_static_points(ob.static_points) and ctl.follower is not None \
                    and ctl.state not in ("arrived", "failed") and nav.blocked_ahead(ctl.follower, ctl.path_clearance) \
                    and t - last_replan >= cfg.replan_min_interval_s and replans < cfg.max_map_replans:
                x, y, *_ = world.pose()
                try:
                    path = nav.plan((x, y), scn.goal)
                    ctl.set_path(path, t, replanned=True, grid=nav.local_grid, pose=(x, y, world.pose()[2]))
                    ctl.history.append((t, "replan", "path blocked by a newly seen obstacle"))
                    paths.append(path)
                except PlanningError as e:
                    ctl.fail(t, f"path blocked and no new path: {e}")
                replans += 1
                last_replan = t
        x, y, yaw, v, w = world.pose()
        turn.observe(t, sent[0], sent[1], v, w)
        tracks = None if cfg.blind else tracker.predict(t)
        cmd = ctl.step(t, RobotState(x, y, yaw, v, w), nav.local_grid, tracks)
        if cmd.replan and t - last_replan >= cfg.replan_min_interval_s:
            try:
                path = nav.plan((x, y), scn.goal, ctl.parked_discs())
                ctl.set_path(path, t, replanned=True, grid=nav.local_grid, pose=(x, y, yaw))
                paths.append(path)
            except PlanningError as e:
                ctl.fail(t, f"replan found no path: {e}")
            replans += 1
            last_replan = t
        sent = (cmd.v, turn.command(cmd.v, cmd.w))
        world.command(*sent)
        if probe is not None:
            probe(t, nav, ctl, cmd)
        if cfg.record:
            for k, val in (("t", t), ("x", x), ("y", y), ("yaw", yaw), ("v", v), ("w", w), ("cmd_v", cmd.v),
                           ("cmd_w", cmd.w), ("sent_w", sent[1]), ("state", cmd.state), ("tracks", len(tracks) if tracks is not None else 0),
                           ("admissible", cmd.dwa.admissible if cmd.dwa else 0),
                           ("obstacles", [(o[1], o[2]) for o in world.obstacle_states()]),
                           ("nudge", ctl.nudge_m)):
                trace[k].append(val)
        if ctl.state in ("arrived", "failed"):
            break
        world.advance(cfg.control_dt)
    state = ctl.state
    tr = world.truth
    success = state == "arrived" and tr.collisions_moving == 0 and tr.collisions_static == 0
    reason = ctl.reason if state in ("arrived", "failed") else f"time limit {scn.duration_s:.0f} s reached ({state})"
    return _result(scn, cfg, world, success, state, reason, world.t, global_len, replans, ctl, trace, paths)


def _result(scn, cfg, world, success, state, reason, t, global_len, replans, ctl, trace, paths) -> SimResult:
    tr = world.truth
    rec = [(round(t_, 2), s, r) for t_, s, r in ctl.history if s in RECOVERY_STATES]
    if trace:
        trace = {k: (np.array(v) if k not in ("state", "obstacles") else v) for k, v in trace.items()}
    return SimResult(scn.name, cfg.planner, cfg.dwa_mode, bool(success), state, reason, float(t), tr.path_length_m,
                     global_len, tr.collisions, tr.collisions_moving, tr.collisions_stopped, tr.collisions_static,
                     tr.min_clearance_static, tr.min_clearance_dynamic, replans, rec, list(tr.contacts), trace,
                     paths)

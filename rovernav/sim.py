"""Closed-loop simulation in-process: the sitl world driven in lockstep by the navigation core
(:mod:`rovernav.core`, the same loop the service runs).

Each control period: the sensor scans due by now -> ``NavCore.observe``; the measured pose ->
``NavCore.step`` -> the rover's command; plan requests run in place -> world physics for one
period. The world referees collisions and clearances; rovernav never reads the world's ground
truth. This module holds no navigation logic of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rovernav.control import DWAConfig, RecoveryConfig, RobotLimits, RobotState
from rovernav.control.local import RECOVERY_STATES
from rovernav.core import CoreConfig, NavCore
from rovernav.perception import PerceptionConfig, scan_from_message
from rovernav.tracking import Detection, TrackerConfig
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
    replan_deviation_m: float = 2.0  # as the service's planner.replan_deviation_m
    record_inputs: bool = False
    response_time_s: float = 0.0     # as the service's vehicle.response_time_s: the core plans from the pose this far ahead

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {self.planner!r}")
        if not (math.isfinite(self.response_time_s) and 0.0 <= self.response_time_s <= 2.0):
            raise ValueError(f"response_time_s must be within 0-2 s (as vehicle.response_time_s), got {self.response_time_s}")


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
    collisions_in_motion: int
    min_clearance_static: float
    min_clearance_dynamic: float
    replans: int
    recoveries: list = field(default_factory=list)
    contacts: list = field(default_factory=list)
    trace: dict = field(default_factory=dict)      # per control tick arrays (when recording)
    paths: list = field(default_factory=list)      # global paths (initial, then replans)
    inputs: list = field(default_factory=list)     # with record_inputs: what the core got and sent
    sensor: str = "detections"
    ghost_cells: int = 0           # sensed map cells that stayed marked > GHOST_S where nothing stood
    ghost_max_s: float = 0.0       # the longest any cell stayed a ghost
    snapshots: list = field(default_factory=list)  # sensor scan, when recording: the perception once a second

    def summary(self) -> dict:
        keys = ("scenario", "planner", "dwa", "success", "final_state", "reason", "time_s", "path_length_m",
                "global_path_length_m", "collisions", "collisions_moving", "collisions_stopped",
                "collisions_static", "collisions_in_motion", "min_clearance_static", "min_clearance_dynamic",
                "replans", "sensor", "ghost_cells", "ghost_max_s")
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
    return RobotLimits(v_min=r.v_min, v_max=r.v_max, w_max=r.w_max, acc_v=r.acc_v,
                       dec_v=r.nav_dec_v or r.dec_v,
                       acc_w=r.acc_w, dec_w=r.dec_w, radius=r.radius_m, steering=r.steering,
                       min_turn_radius=r.min_turn_radius_m, stop_lag_s=r.nav_stop_lag_s,
                       min_speed=r.nav_min_speed)


def _polyline_length(p: np.ndarray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def core_config(scn: Scenario, cfg: SimConfig = SimConfig()) -> CoreConfig:
    """The navigation core's configuration for a scenario (what the service's config gives it)."""
    dcfg = DWAConfig(mode=cfg.dwa_mode, control_dt=cfg.control_dt,
                     goal_tolerance_m=scn.goal_tolerance_m, **dict(cfg.dwa_overrides))
    return CoreConfig(limits=limits_of(scn), dwa=dcfg, recovery=RecoveryConfig(**dict(cfg.recovery_overrides)),
                      tracker=TrackerConfig(meas_std_m=max(scn.sensor.noise_m, 0.02)), planner=cfg.planner,
                      perception=PerceptionConfig(mount=scn.sensor.mount,
                                                  point_std_m=max(scn.sensor.noise_m, 0.02)),
                      plan_margin_m=cfg.plan_margin_m, replan_min_interval_s=cfg.replan_min_interval_s,
                      max_map_replans=cfg.max_map_replans, replan_deviation_m=cfg.replan_deviation_m,
                      blind=cfg.blind)


def run(scn: Scenario, cfg: SimConfig = SimConfig(), seed: int | None = None, probe=None, view=None,
        pace: float = 0.0) -> SimResult:
    """Run one scenario: the world and the navigation core in lockstep. Each control period the
    scans due by now go to the core, then the measured pose; the core's command goes to the
    rover, its plan requests are run in place. ``probe(t, core, out)`` (optional) is called every
    control tick. With ``cfg.record_inputs`` the result keeps what the core was given and what it
    commanded (``SimResult.inputs``), to replay it through the service. ``view``: a
    :class:`rovernav.service.foxglove_view.FoxgloveView` fed every tick (``pace``: wall seconds
    per simulated second, 1.0 for a live view at real time; 0: as fast as it runs)."""
    world = World(scn, seed)
    # the rover's map: the scenario map, without the hidden obstacles
    core = NavCore(world.grid, core_config(scn, cfg))
    trace: dict[str, list] = {k: [] for k in ("t", "x", "y", "yaw", "v", "w", "cmd_v", "cmd_w", "sent_w", "state",
                                              "tracks", "admissible", "obstacles", "nudge")}
    inputs: list = []
    ghosts = _Ghosts()
    last_state = (None, None)
    wall0 = None
    snapshots: list = []
    next_snap = 0.0
    pose = world.pose()         # the first tick's pose: the plan starts from it
    x, y, yaw, _, _ = pose
    if cfg.record_inputs:
        inputs.append(("goal", 0.0, scn.goal))
    req = core.set_goal(0.0, scn.goal, (x, y, yaw))
    for ev in core.accept(core.plan(req), 0.0):
        if ev[1] == "refused":
            return _result(scn, cfg, world, False, "failed", f"no initial plan: {ev[2]}", 0.0, 0.0, core, {}, inputs)
    global_len = _polyline_length(core.path)
    n_ticks = int(math.ceil(scn.duration_s / cfg.control_dt))
    for tick in range(n_ticks):
        t = world.t
        for ob in world.observations():
            if ob.scan is not None:
                scan = scan_from_message(ob.scan)
                core.observe_scan(scan, t)
                if view is not None:
                    view.scan(scan.stamp, scan, scn.sensor.mount)
                    view.raw_in("/inputs/scan", t, ob.scan)
                if cfg.record_inputs:
                    inputs.append(("scan", t, ob.scan))
                if cfg.record and core.last_scan is not None and t >= next_snap:
                    next_snap = t + 1.0
                    snapshots.append(_snapshot(core, world, t))
                continue
            dets = [Detection(d.x, d.y, d.vx, d.vy, d.radius, None, d.id) for d in ob.detections]
            core.observe(ob.t_meas, dets, ob.static_points)
            if view is not None:
                view.raw_in("/inputs/detections", t, {"stamp": ob.t_meas, "frame": "map", "detections": [
                    {"x": d.x, "y": d.y, "radius": d.radius} for d in dets]})
            if cfg.record_inputs:
                inputs.append(("obs", t, ob.t_meas, dets, np.asarray(ob.static_points, float)))
        if core.perception is not None:
            ghosts.check(t, world, core)
        if tick:
            pose = world.pose()
        x, y, yaw, v, w = pose
        out = core.step(t, RobotState(x, y, yaw, v, w), cfg.response_time_s)
        if out.plan is not None:
            core.accept(core.plan(out.plan), t)
        world.command(out.v, out.sent_w)
        if cfg.record_inputs:
            inputs.append(("pose", t, (x, y, yaw, v, w), (out.v, out.sent_w)))
        if probe is not None:
            probe(t, core, out)
        if view is not None:
            if core.state != last_state[0] or core.reason != last_state[1]:
                last_state = (core.state, core.reason)
                view.status(t, *last_state)
            view.update(t, core, (x, y, yaw), out.control)
            view.raw_in("/inputs/pose", t, {"x": x, "y": y, "yaw": yaw, "v": v, "w": w})
            view.raw_in("/mavlink/setpoint", t, {"v": out.v, "w": out.w, "sent_w": out.sent_w, "state": out.state})
            if pace > 0:
                import time as _time
                wall0 = wall0 if wall0 is not None else _time.monotonic() - t * pace
                _time.sleep(max(0.0, wall0 + (t + cfg.control_dt) * pace - _time.monotonic()))
        if cfg.record:
            cmd = out.control
            tracks = out.tracks
            for k, val in (("t", t), ("x", x), ("y", y), ("yaw", yaw), ("v", v), ("w", w), ("cmd_v", out.v),
                           ("cmd_w", out.w), ("sent_w", out.sent_w), ("state", cmd.state if cmd else out.state),
                           ("tracks", len(tracks) if tracks is not None else 0),
                           ("admissible", cmd.dwa.admissible if cmd is not None and cmd.dwa else 0),
                           ("obstacles", [(o[1], o[2]) for o in world.obstacle_states()]),
                           ("nudge", core.ctl.nudge_m)):
                trace[k].append(val)
        if core.state in ("arrived", "failed"):
            break
        world.advance(cfg.control_dt)
    state = core.state
    tr = world.truth
    success = state == "arrived" and tr.collisions_moving == 0 and tr.collisions_static == 0
    reason = core.reason if state in ("arrived", "failed") else f"time limit {scn.duration_s:.0f} s reached ({state})"
    res = _result(scn, cfg, world, success, state, reason, world.t, global_len, core, trace, inputs)
    res.sensor = scn.sensor.kind
    res.ghost_cells = len(ghosts.over)
    res.ghost_max_s = round(ghosts.max_s, 2)
    res.snapshots = snapshots
    return res


def _snapshot(core, world, t: float) -> dict:
    """What the perception made of the last scan, beside the truth (for the plots)."""
    f = core.last_scan
    trk = core.tracker.predict(t)
    return {"t": t, "origin": f.origin, "points": f.points, "explained": f.explained,
            "clusters": [(c.centre[0], c.centre[1], c.radius, c.structure, c.standing) for c in f.clusters],
            "tracks": np.column_stack([trk.pos, trk.vel, trk.radius]) if len(trk) else np.zeros((0, 5)),
            "sensed": core.nav.base.cells_to_world(np.argwhere(core.nav.sensed)),
            "truth": [(o[1], o[2], o[5]) for o in world.obstacle_states(f.stamp)]}


GHOST_S = 2.0


class _Ghosts:
    """The referee's view of the rover's sensed map cells: a cell marked where no true obstacle
    (map, hidden shape, mover) comes within half a cell diagonal + 0.1 m of its centre is a
    ghost; one that stays a ghost for more than GHOST_S counts."""

    def __init__(self) -> None:
        self.since: dict[tuple[int, int], float] = {}
        self.over: set[tuple[int, int]] = set()
        self.max_s = 0.0

    def check(self, t: float, world, core) -> None:
        cells = np.argwhere(core.nav.sensed)
        if not len(cells) and not self.since:
            return
        g = core.nav.base
        tol = g.resolution * math.sqrt(0.5) + 0.1
        xy = g.cells_to_world(cells) if len(cells) else np.zeros((0, 2))
        movers = np.array([(o[1], o[2], o[5]) for o in world.obstacle_states()], float).reshape(-1, 3)
        now = {}
        for (r, c), (x, y) in zip(map(tuple, cells), xy):
            if len(movers) and (np.hypot(movers[:, 0] - x, movers[:, 1] - y) - movers[:, 2] <= tol).any():
                continue
            if world.static_distance(float(x), float(y)) <= tol:
                continue
            t0 = self.since.get((r, c), t)
            now[(r, c)] = t0
            self.max_s = max(self.max_s, t - t0)
            if t - t0 > GHOST_S:
                self.over.add((r, c))
        self.since = now


def _result(scn, cfg, world, success, state, reason, t, global_len, core, trace, inputs) -> SimResult:
    tr = world.truth
    rec = [(round(t_, 2), s, r) for t_, s, r in core.ctl.history if s in RECOVERY_STATES]
    if trace:
        trace = {k: (np.array(v) if k not in ("state", "obstacles") else v) for k, v in trace.items()}
    return SimResult(scn.name, cfg.planner, cfg.dwa_mode, bool(success), state, reason, float(t), tr.path_length_m,
                     global_len, tr.collisions, tr.collisions_moving, tr.collisions_stopped, tr.collisions_static,
                     tr.collisions_in_motion, tr.min_clearance_static, tr.min_clearance_dynamic, core.replans, rec, list(tr.contacts), trace,
                     list(core.paths), inputs)

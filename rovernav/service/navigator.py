"""The navigation service: one asyncio loop that owns every decision to command motion.

Inputs arrive on other threads (the MAVLink reader, Zenoh callbacks) and are posted into the loop.
A control step runs for every fresh pose (so its rate follows the vehicle's stream, and SITL
speed-up is honoured); global planning runs in an executor so the loop never stalls; a watchdog
task stops the rover when the pose goes stale.

States: waiting_vehicle, waiting_guided, idle, planning, driving, holding, arrived, fault. Every
transition carries a reason and is published on ``status``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import Counter

import numpy as np

from rovernav.control import DWAConfig, LocalController, RecoveryConfig, RobotLimits, RobotState
from rovernav.control.kinematics import AUTOPILOT_PARAMS, SPEED_LOOP_PARAMS, autopilot_limits
from rovernav.control.dwa import _with_targets, ramp_rollout, ramp_step, window_samples
from rovernav.core import CoreConfig, NavCore, PlanRequest, PlanResult
from rovernav.errors import PlanningError
from rovernav.maps import OccupancyGrid, load_map
from rovernav.maps.edt import add_obstacles
from rovernav.perception import (PerceptionConfig, ScanPerception, scan_from_distance_sensor,
                                 scan_from_obstacle_distance)
from rovernav.service.autopilot_plans import AutopilotPlans
from rovernav.service.config import ServiceConfig
from rovernav.service.inputs import PoseGate, Refused, parse_detections, parse_goal, parse_scan
from rovernav.service.mavlink_link import ARDUPILOT_GUIDED, MavlinkLink, Pose
from rovernav.service.state_file import StateFile
from rovernav.tracking import Detection, Tracker, TrackerConfig

log = logging.getLogger("rovernav.service")
# ArduPilot Rover's mode numbers (HEARTBEAT custom_mode), for the log
ARDUROVER_MODES = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE",
                   8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"}


def core_config(cfg: ServiceConfig) -> CoreConfig:
    """The navigation core's configuration from the service's."""
    lim = cfg.limits
    limits = RobotLimits(v_min=lim.v_min, v_max=lim.v_max, w_max=lim.w_max, acc_v=lim.acc_v,
                         dec_v=lim.dec_v, acc_w=lim.acc_w, dec_w=lim.dec_w, radius=cfg.map.robot_radius_m,
                         steering=cfg.vehicle.steering, min_turn_radius=cfg.vehicle.min_turn_radius_m,
                         stop_lag_s=lim.stop_lag_s, min_speed=lim.min_speed)
    dwa = DWAConfig(mode=cfg.dwa.mode, control_dt=1.0 / cfg.vehicle.control_rate_hz,
                    goal_tolerance_m=cfg.dwa.goal_tolerance_m, n_v=cfg.dwa.n_v, n_w=cfg.dwa.n_w,
                    separation_reaction_s=cfg.dwa.separation_reaction_s, wall_margin_s=cfg.dwa.wall_margin_s,
                    follow_clear=cfg.dwa.follow_clear, oncoming_clear=cfg.dwa.oncoming_clear)
    return CoreConfig(limits=limits, dwa=dwa, recovery=RecoveryConfig(),
                      tracker=TrackerConfig(meas_std_m=cfg.tracking.meas_std_m, max_coast_s=cfg.tracking.max_coast_s,
                                            pace_memory_s=cfg.tracking.pace_memory_s),
                      planner=cfg.planner.planner, plan_margin_m=cfg.map.plan_margin_m,
                      replan_min_interval_s=cfg.planner.replan_min_interval_s,
                      replan_deviation_m=cfg.planner.replan_deviation_m,
                      yaw_rate_compensation=cfg.vehicle.yaw_rate_compensation, adopt_stop_lag=cfg.limits.adopt_stop_lag,
                      creep_brake=cfg.limits.creep_brake,
                      perception_timeout_s=cfg.safety.detections_timeout_s, safe_speed=cfg.safety.safe_speed,
                      perception=PerceptionConfig(
                          mount=(cfg.perception.scan_mount_x_m, cfg.perception.scan_mount_y_m,
                                 cfg.perception.scan_mount_yaw_rad),
                          still_s=cfg.perception.still_s, memory_s=cfg.perception.memory_s))


def _map_to_latlon(link, origin, x: float, y: float) -> tuple[float, float]:
    """A map position to WGS84 through the EKF origin (lat, lon, alt) and the link's NED frame."""
    from rovernav.geometry import map_to_local_ned, ned_to_latlon
    n, e = map_to_local_ned(x, y, getattr(link, "n0", 0.0), getattr(link, "e0", 0.0), getattr(link, "map_yaw", 0.0))
    return ned_to_latlon(n, e, origin)


class Navigator:
    """``link``: a vehicle link to use instead of the one the config names (a test double);
    ``plan_inline``: run plans in the caller's thread (a replay that must be deterministic)."""

    def __init__(self, cfg: ServiceConfig, *, notify=None, clock=time.monotonic, link=None,
                 plan_inline: bool = False, view=None) -> None:
        self.cfg = cfg
        self.view = view                  # a FoxgloveView (live view and/or MCAP recording), or None
        self._last_view = -math.inf
        self.clock = clock
        self.notify = notify
        # no map file: a placeholder until the autopilot's fence gives the map (goals refused)
        self.map_ready = bool(cfg.map.file)
        self.autopilot_params: dict = {}      # the autopilot's own limits, as read at link-up
        self.state_file = StateFile(cfg.state.file) if cfg.state.file else None
        self._vehicle_known = False           # the basis of a kept stop response is known (and it was looked up)
        self._vehicle_counts = (0, 0)         # (stops, slow-downs) measured when last kept
        self._vehicle_saved = -math.inf
        # status: whether the measured stop response is kept, restored, and what was found
        self.vehicle_response = {"kept_in": cfg.state.file or None, "restored": False, "note": ""}
        # limits.unmeasured_stop_lag_s: assumed while nothing measured on this vehicle is kept
        lim = cfg.limits
        self._assume_lag = lim.unmeasured_stop_lag_s if lim.stop_lag_s == 0.0 and lim.unmeasured_stop_lag_s > 0 else None
        self._install_map(load_map(cfg.map.file) if cfg.map.file else
                          OccupancyGrid(np.ones((2, 2), bool), cfg.map.resolution_m, source="<no map yet>"))
        self.plan_inline = plan_inline
        self.state = "waiting_vehicle"
        self.reason = "no heartbeat yet"
        self.pose: Pose | None = None
        self.last_cmd = (0.0, 0.0)
        self.rejected = Counter()
        self.counters = Counter()
        self._pose_lock = threading.Lock()
        self._pending_pose: Pose | None = None
        self._pose_scheduled = False
        self._superseded = 0        # poses replaced by a newer one before the loop got to them
        self.loop_ms: list[float] = []
        self.latency_ms: list[float] = []
        self._last_cmd_pub = -1.0
        self._last_pose_pub = -1.0
        self._last_tracks_pub = -1.0
        self._last_status = 0.0
        self._last_cmd_state = ""
        self._pose_times: list[float] = []
        self._pose_locals: list[float] = []
        self.gate = PoseGate()
        self._last_goal_local: float | None = None
        self._last_mode_request = -1e9
        self.warn_state = ""
        self._last_pose_rx = 0.0          # local time a pose reached the adapter (any thread)
        self._last_control_done = 0.0     # local time the loop last finished handling a pose
        self._planning: asyncio.Task | None = None
        self._plan_t0 = clock()
        self._vehicle_seen: tuple = (False, -1, False)   # (connected, mode, armed) as last logged: not yet
        self._link_changes = 0
        self.plans = AutopilotPlans(self)     # the autopilot's fence and mission
        self._mission_asked = False
        self._rejected_logged: dict = {}
        self._warned: set = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        common = dict(ned_origin=(cfg.vehicle.ned_origin_north_m, cfg.vehicle.ned_origin_east_m),
                      map_yaw=cfg.vehicle.map_yaw_rad, clock=clock,
                      heartbeat_timeout_s=cfg.vehicle.heartbeat_timeout_s)
        if link is not None:
            self.link = link
        elif cfg.vehicle.autopilot == "px4":
            from rovernav.service.px4_link import Px4Link
            # MAVSDK callbacks run in this event loop already: no thread hop for poses
            self.link = Px4Link(cfg.vehicle.mavlink, on_pose=self._on_pose, allow_mode_change=cfg.vehicle.allow_mode_change,
                                allow_arm=cfg.vehicle.allow_arm, **common)
        else:
            key = None
            if cfg.vehicle.signing_key_file:
                from rovernav.signing import load_key
                key = load_key(cfg.vehicle.signing_key_file, cfg.vehicle.signing_key_format)
            self.link = MavlinkLink(cfg.vehicle.mavlink, source_system=cfg.vehicle.source_system,
                                    source_component=cfg.vehicle.source_component, on_pose=self._post_pose,
                                    pose_hz=cfg.vehicle.control_rate_hz, target_system=cfg.vehicle.target_system,
                                    signing_key=key, attitude_max_age_s=cfg.vehicle.pose_timeout_s,
                                    on_proximity=self._post_proximity if cfg.perception.proximity != "off" else None,
                                    on_fence=self._post_fence if cfg.map.fence else None,
                                    fence_poll_s=cfg.map.fence_poll_s, on_mission=self._post_mission,
                                    on_params=self._post_params,
                                    params=AUTOPILOT_PARAMS if cfg.vehicle.autopilot_limits else (),
                                    optional_params=SPEED_LOOP_PARAMS if cfg.vehicle.autopilot_limits else (),
                                    **common)
        self.zenoh = None
        self.first_setpoint_s: float | None = None
        self._t_start = clock()
        self._warm_up()

    def _install_map(self, grid: OccupancyGrid) -> None:
        """A (new) map: a new navigation core on it (the fence-made map arrives after start)."""
        self.grid = grid
        prev = getattr(self, "core", None)
        self.core = NavCore(grid, core_config(self.cfg))
        if self.autopilot_params:
            self.core.set_limits(autopilot_limits(self.core.limits, self.autopilot_params, self.core.cfg.dwa.horizon_s)[0])
        if self._assume_lag is not None:
            events = self.core.assume_stop_lag(prev.t if prev is not None and math.isfinite(prev.t) else 0.0,
                                               self._assume_lag, self._unmeasured_why())
            self._log_core_events(events)
        if prev is not None and (prev.stops.lags or prev.stops.slow_lags):
            # the vehicle is the same: what it was measured to do goes on (the fence-made map)
            self._log_core_events(self.core.restore_stop_response(prev.t if math.isfinite(prev.t) else 0.0,
                                                                  prev.stops.record(), "measured before the new map",
                                                                  adopt=prev.limits.stop_lag_s > self.core.limits.stop_lag_s))
        self.nav = self.core.nav
        self.limits = self.core.limits
        self.dwa = self.core.cfg.dwa

    # the core's parts, for status and tests
    @property
    def goal(self) -> tuple[float, float] | None:
        return self.core.goal

    @property
    def path(self) -> np.ndarray | None:
        return self.core.path

    @property
    def ctl(self) -> LocalController:
        return self.core.ctl

    @property
    def tracker(self):
        return self.core.tracker

    @property
    def turn(self):
        return self.core.turn

    def _warm_up(self) -> None:
        """Load (or compile) every numba kernel before the link comes up: a first call while
        driving would stall the control loop for up to a second."""
        from types import SimpleNamespace
        free = np.argwhere(~self.nav.pmap.blocked.astype(bool))
        if len(free) < 2:
            return
        a = self.grid.cell_to_world(*free[0])
        b = self.grid.cell_to_world(*free[-1])
        try:
            self.nav.plan(a, b)
        except PlanningError:
            pass
        obs = SimpleNamespace(ids=np.array([0]), pos=np.array([[a[0] + 1.0, a[1]]]), vel=np.array([[0.1, 0.0]]),
                              radius=np.array([0.3]), pos_cov=np.eye(2)[None] * 0.01)
        warm = LocalController(self.limits, self.dwa, RecoveryConfig())
        warm.set_path(np.array([a, b]), 0.0, grid=self.nav.local_grid, pose=(a[0], a[1], 0.0))
        st0 = RobotState(a[0], a[1], 0.0, 0.0, 0.0)
        warm.step(0.0, st0, self.nav.local_grid, obs)
        # the crowd decision's ramp and targets (a crowd is not set up here)
        ramp_rollout(st0, 0.1, 0.1, 3, self.dwa.step_s, self.limits)
        ramp_step(0.0, 0.0, 0.1, 0.1, self.limits, self.dwa.control_dt)
        _with_targets(st0, self.limits, self.dwa, *window_samples(st0, self.limits, self.dwa, 0.0, 0.1), 0.0, 0.1, 0.5)
        if self.limits.is_car:
            # the car's drivable path (Hybrid A*), on an open scratch field: left cold, the first
            # plan on a fresh install took 5.6 s more, and a walker met the car waiting for it
            res = self.nav.local_grid.resolution
            n = int(math.ceil(4.0 * self.limits.min_turn_radius / res)) + 20
            warm.drivable(np.array([(0.0, 0.0), (n * res / 4, 0.0)]), (-n * res / 4, 0.0, 0.0),
                          OccupancyGrid(np.zeros((n, n), bool), res, (-n * res / 2, -n * res / 2)))
        # the tracker's duplicate-merge kernel, on a scratch tracker: left cold, the first frame
        # of detections stalled the loop 0.7 s on a fresh install (bench.service --profile)
        # and its Kalman filter kernels (predict, both updates, gating)
        trk = Tracker(self.core.cfg.tracker)
        for k in range(3):
            trk.update(0.1 * k, [Detection(a[0] + 1.0, a[1]), Detection(a[0] + 1.05, a[1]),
                                 Detection(a[0] + 3.0, a[1], 0.1, 0.0)])
        trk.predict(0.3, near=(a[0], a[1], 2.0))
        # the exact distance update for a few new obstacle cells (sensed static points)
        add_obstacles(np.full((8, 8), np.inf, np.float32), np.array([[4, 4]]), 0.1, 1.0)
        # the perception kernels, on a scratch pipeline (the core's stays untouched)
        sp = ScanPerception(self.grid, self.core.cfg.perception)
        for k in range(3):
            scan = scan_from_obstacle_distance(0.4 * k, [300] * 72, 5.0, 0.0, 5, 800)
            sp.update_map(sp.process(scan, (a[0], a[1], 0.0)), np.array([[a[0] + 1.0, a[1], 0.3]]))

    # -- thread -> loop ---------------------------------------------------------------------
    def _post_pose(self, pose: Pose) -> None:
        """From the MAVLink reader thread. Only the newest pose is handled: when the loop falls
        behind (a busy companion computer, a SITL speed-up), the poses queued behind it are
        stale, and acting on them in turn would command from the past (counted as
        ``pose_superseded``)."""
        self._last_pose_rx = pose.t_local
        if self._loop is None:
            return
        with self._pose_lock:
            if self._pending_pose is not None:
                self._superseded += 1
            self._pending_pose = pose
            if self._pose_scheduled:
                return
            self._pose_scheduled = True
        self._loop.call_soon_threadsafe(self._drain_pose)

    def _drain_pose(self) -> None:
        with self._pose_lock:
            pose, self._pending_pose = self._pending_pose, None
            self._pose_scheduled = False
        if pose is not None:
            self._on_pose(pose)

    def _post_detections(self, payload: bytes) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._on_detections, payload, self.clock())

    def _post_scan(self, payload: bytes) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._on_scan, payload)

    def _post_proximity(self, kind: str, msg) -> None:
        """From the MAVLink reader thread: the autopilot's proximity sectors, as a scan."""
        if self._loop is None:
            return
        try:
            if kind == "OBSTACLE_DISTANCE" and self.cfg.perception.proximity == "obstacle_distance":
                if msg.frame not in (0, 12):            # MAV_FRAME_GLOBAL (legacy: body) or BODY_FRD
                    raise ValueError(f"frame {msg.frame}")
                inc = msg.increment_f if msg.increment_f > 0 else float(msg.increment)
                scan = scan_from_obstacle_distance(msg.time_usec / 1e6, msg.distances, inc, msg.angle_offset,
                                                   msg.min_distance, msg.max_distance)
            elif kind == "DISTANCE_SENSOR" and self.cfg.perception.proximity == "distance_sensor":
                scan = scan_from_distance_sensor(msg.time_boot_ms / 1000.0, msg.current_distance, msg.min_distance,
                                                 msg.max_distance, msg.orientation, msg.horizontal_fov)
                if scan is None:
                    return                              # up or down: not a 2D obstacle
            else:
                return
        except (ValueError, AttributeError):
            self._loop.call_soon_threadsafe(self.rejected.update, [f"{kind.lower()}_malformed"])
            return
        self._loop.call_soon_threadsafe(self._observe_scan, scan)

    def _limits_status(self) -> dict:
        lim = self.core.limits
        return {"v_max": lim.v_max, "v_min": lim.v_min, "w_max": round(lim.w_max, 4), "acc_v": lim.acc_v,
                "dec_v": lim.dec_v, "min_speed": lim.min_speed, "stop_lag_s": lim.stop_lag_s,
                "separation_lag_s": self.core.separation_lag_s,
                "autopilot": dict(self.autopilot_params) if self.autopilot_params else None}

    def _post_params(self, params: dict) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._on_params, params)

    def _on_params(self, params: dict) -> None:
        """The autopilot's own limits (read at link-up): the configured ones lowered to them."""
        self.autopilot_params = {k: v for k, v in params.items() if v is not None}
        missing = [k for k, v in params.items() if v is None and k not in SPEED_LOOP_PARAMS]
        base = core_config(self.cfg).limits
        limits, notes = autopilot_limits(base, self.autopilot_params, self.core.cfg.dwa.horizon_s)
        said = ", ".join(f"{k} {v:g}" for k, v in self.autopilot_params.items() if k not in SPEED_LOOP_PARAMS) or "none"
        if missing:
            log.warning("autopilot limits: no answer for %s (kept the configured limits for them)", ", ".join(missing),
                        extra={"key": ("ap_params_missing", tuple(missing))})
        if limits != self.core.limits:
            self.core.set_limits(limits)
            self.limits = limits
        if notes:
            log.warning("limits lowered to the autopilot's (%s): %s", said, "; ".join(notes),
                        extra={"key": ("ap_limits", tuple(notes)),
                               "fields": {"event": "autopilot_limits", "params": self.autopilot_params,
                                          "acc_v": limits.acc_v, "dec_v": limits.dec_v, "w_max": limits.w_max,
                                          "v_max": limits.v_max, "min_speed": limits.min_speed}})
        else:
            log.info("autopilot limits (%s): the configured limits are within them", said,
                     extra={"key": ("ap_limits_ok", tuple(sorted(self.autopilot_params.items())))})
        self._restore_vehicle()

    def _post_fence(self, items, error) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self.plans.on_fence, items, error)

    def _post_command(self, payload: bytes) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._on_command, payload)

    def _on_command(self, payload: bytes) -> None:
        """``{"cmd": "follow_mission"}``: download the autopilot's mission and drive it."""
        try:
            msg = json.loads(payload) if len(payload) <= 4096 else None
            cmd = msg.get("cmd") if isinstance(msg, dict) else None
        except ValueError:
            cmd = None
        if cmd == "follow_mission":
            self.follow_mission()
        else:
            self.rejected["command_malformed"] += 1

    def _post_goal(self, payload: bytes) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._on_goal, payload)

    # -- state ------------------------------------------------------------------------------
    def _go(self, state: str, reason: str) -> None:
        if state == self.state and reason == self.reason:
            return
        old = self.state
        self.state, self.reason = state, reason
        level = logging.ERROR if state == "fault" else logging.WARNING if (
            state == "holding" or " refused: " in reason) else logging.INFO
        if state != old:
            # every transition; a pair flapping faster than the rate limit is summarized
            log.log(level, "%s -> %s: %s", old, state, reason, extra={
                "key": ("state", old, state), "fields": {"event": "state", "from": old, "to": state, "reason": reason}})
        else:
            log.log(level, "%s: %s", state, reason, extra={
                "key": ("reason", state, reason[:24]), "fields": {"event": "reason", "state": state, "reason": reason}})
        if self.view is not None:
            self.view.status(self.pose.t_vehicle if self.pose else 0.0, state, reason)
        self.publish_status()

    def status(self) -> dict:
        ms = sorted(self.loop_ms[-200:])
        return {"stamp": self.pose.t_vehicle if self.pose else None, "frame": "map", "state": self.state,
                "reason": self.reason, "goal": list(self.goal) if self.goal else None,
                "vehicle": {"connected": self.link.state.connected, "mode": self.link.state.mode,
                            "armed": self.link.state.armed},
                "loop_ms": {"p50": ms[len(ms) // 2] if ms else None, "max": ms[-1] if ms else None},
                "latency_ms": self._pct(self.latency_ms[-400:]),
                "pose_rate_hz": self.pose_rate(),
                "rtt_ms": None if getattr(self.link, "rtt_s", None) is None else round(self.link.rtt_s * 1e3, 1),
                "latency_compensation_s": round(self.latency_s(), 3),
                "warnings": self.warnings(),
                "first_setpoint_s": self.first_setpoint_s,
                "tracks": len(self.tracker.predict(self.pose.t_vehicle)) if self.pose else 0,
                "perception": dict(self.core.perception.counters) if self.core.perception else None,
                "mission": self.plans.status(),
                "dropped": dict(self.rejected),
                "counters": dict(self.counters) | ({"pose_superseded": self._superseded} if self._superseded else {}),
                "mavlink": dict(self.link.state.counters), "signing": getattr(self.link, "signing_counts", {}),
                "controller": self.ctl.state, "kinematics": self.turn.status() | self.core.stops.status(),
                "limits": self._limits_status(), "vehicle_response": dict(self.vehicle_response, assumed_stop_lag_s=self.core.assumed_stop_lag_s)}

    @staticmethod
    def _pct(xs: list[float]) -> dict:
        if not xs:
            return {"p50": None, "p99": None}
        s = sorted(xs)
        return {"p50": round(s[len(s) // 2], 3), "p99": round(s[min(len(s) - 1, int(0.99 * len(s)))], 3)}

    def pose_rate(self) -> float | None:
        """Poses per second of vehicle time (the stream rate actually received)."""
        ts = self._pose_times
        return round((len(ts) - 1) / (ts[-1] - ts[0]), 2) if len(ts) > 5 and ts[-1] > ts[0] else None

    def latency_s(self) -> float:
        """The link's round trip (TIMESYNC) in vehicle seconds (vehicle time runs faster than
        ours under SITL speed-up), capped at vehicle.max_latency_compensation_s; 0 when unknown
        or switched off."""
        rtt = getattr(self.link, "rtt_s", None)
        cap = self.cfg.vehicle.max_latency_compensation_s
        if rtt is None or cap <= 0.0 or len(self._pose_times) < 10:
            return 0.0
        dl = self._pose_locals[-1] - self._pose_locals[0]
        ratio = (self._pose_times[-1] - self._pose_times[0]) / dl if dl > 0 else 1.0
        return min(max(rtt * min(max(ratio, 0.1), 20.0), 0.0), cap)

    def warnings(self) -> list[str]:
        w = []
        r = self.pose_rate()
        want = self.cfg.vehicle.control_rate_hz
        if r is not None and r < 0.5 * want:
            w.append(f"pose stream at {r} Hz of vehicle time, requested {want} Hz")
        if self.warn_state:
            w.append(self.warn_state)
        w.extend(self.turn.warnings())
        w.extend(self.core.stops.warnings())
        return w

    def publish_status(self) -> None:
        if self.zenoh:
            self.zenoh.publish("status", self.status())
        if self.notify:
            self.notify.status(f"{self.state}: {self.reason}")

    # -- inputs -----------------------------------------------------------------------------
    def _on_goal(self, payload: bytes) -> None:
        if self.view is not None:
            try:
                rec = json.loads(payload)
            except ValueError:
                rec = {"malformed": payload[:256].decode("utf-8", "replace")}
            self.view.raw_in("/inputs/goal", self.pose.t_vehicle if self.pose else 0.0,
                             rec if isinstance(rec, dict) else {"malformed": str(rec)[:256]})
        try:
            x, y = parse_goal(payload, self.link.state.ekf_origin, self.link.ned_to_map)
        except Refused as e:
            self.rejected[e.counter] += 1
            self._go(self.state, f"goal refused: {e}")
            return
        if self.pose is not None and math.hypot(x - self.pose.x, y - self.pose.y) > self.cfg.planner.max_goal_distance_m:
            self.rejected["goal_too_far"] += 1
            self._go(self.state, f"goal refused: farther than planner.max_goal_distance_m")
            return
        if self.goal == (x, y) and self.state in ("planning", "driving", "holding", "waiting_guided"):
            self.rejected["goal_duplicate"] += 1        # already on it: no replan
            return
        now = self.clock()
        if self._last_goal_local is not None and now - self._last_goal_local < self.cfg.planner.goal_min_interval_s:
            self.rejected["goal_rate_limited"] += 1
            self._go(self.state, f"goal refused: less than planner.goal_min_interval_s = "
                                 f"{self.cfg.planner.goal_min_interval_s} s after the previous goal")
            return
        self.plans.stop()
        self._set_goal(x, y)

    def _set_goal(self, x: float, y: float, what: str = "goal") -> bool:
        if not self.map_ready:
            self.rejected["goal_no_map"] += 1
            self._go(self.state, f"{what} refused: no map yet (map.file is empty and the autopilot's fence "
                                 f"has not come)")
            return False
        p = self.pose
        try:
            req = self.core.set_goal(p.t_vehicle if p else 0.0, (x, y), (p.x, p.y, p.yaw) if p else None)
        except PlanningError as e:
            self.rejected["goal_invalid"] += 1
            self._go(self.state, f"{what} refused: {e}")
            return False
        self._last_goal_local = self.clock()
        self.counters["goals"] += 1
        log.info("%s accepted: (%.2f, %.2f) in the map frame", what, x, y,
                 extra={"key": ("goal", x, y), "fields": {"event": "goal", "x": x, "y": y}})
        self._save_goal()
        if req is None:
            self._go("waiting_vehicle", "new goal: waiting for a pose to plan from")
        else:
            self._run_plan(req)
        return True

    # -- the autopilot's mission (service/autopilot_plans.py) ----------------------------------
    def follow_mission(self) -> None:
        self.plans.follow_mission()

    def _post_mission(self, items, error) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self.plans.on_mission, items, error)

    def _on_scan(self, payload: bytes) -> None:
        scan = parse_scan(payload, self.rejected)
        if self.view is not None and scan is not None:
            self.view.raw_in("/inputs/scan", self.pose.t_vehicle if self.pose else scan.stamp, json.loads(payload))
            self.view.scan(scan.stamp, scan, self.core.cfg.perception.mount)
        if scan is not None:
            self._observe_scan(scan)

    def _observe_scan(self, scan) -> None:
        rep = self.core.observe_scan(scan, t_now=self.pose.t_vehicle if self.pose else None)
        if rep is None:
            self.rejected[f"{scan.source}_no_pose_at_stamp"] += 1
            return
        self.counters[f"{scan.source}s"] += 1
        self._count_rejected(rep, f"{scan.source}_detection_")

    def _on_detections(self, payload: bytes, t_local: float) -> None:
        ob = parse_detections(payload, self.rejected)
        if ob is None:
            return
        if self.view is not None:
            self.view.raw_in("/inputs/detections", self.pose.t_vehicle if self.pose else ob.stamp, json.loads(payload))
        # (a newly seen obstacle on the path makes the core's next step ask for a plan)
        rep = self.core.observe(ob.stamp, ob.detections, ob.static_points,
                                t_now=self.pose.t_vehicle if self.pose else None)
        self._count_rejected(rep, "detection_")

    def _count_rejected(self, rep, prefix: str) -> None:
        """A tracker update's dropped detections (by reason, under ``prefix``) and tracks whose
        filter went bad, into the counters the log reports once a second."""
        for k, n in rep.rejected.items():
            self.rejected[prefix + k] += n
        if rep.diverged:
            self.rejected["track_diverged"] += rep.diverged

    # -- persisted goal ---------------------------------------------------------------------
    def _state_write(self, fn, *args) -> None:
        if self.state_file is None:
            return
        try:
            fn(*args)
        except OSError as e:
            self.counters["state_write_errors"] += 1
            self.warn_state = f"cannot write state.file: {e}"

    def _save_goal(self) -> None:
        """Write the active goal (or none) atomically to ``state.file``."""
        if self.state_file is not None:
            self._state_write(self.state_file.set_goal, self.goal)

    def resumable_goal(self) -> tuple[float, float] | None:
        """The goal a previous run was driving to, if it is recent enough (state.resume_max_age_s)."""
        return None if self.state_file is None else self.state_file.goal(self.cfg.state.resume_max_age_s)

    # -- the vehicle's measured response, kept in state.file ---------------------------------
    def vehicle_basis(self) -> dict:
        """What a stop lag measured on this vehicle belongs to (service/state_file.py): the
        autopilot, the steering, the deceleration it is read against, the speed loop's tuning
        (None: not read, vehicle.autopilot_limits off or PX4)."""
        loop = {k: self.autopilot_params[k] for k in SPEED_LOOP_PARAMS if k in self.autopilot_params}
        return {"autopilot": self.cfg.vehicle.autopilot, "steering": self.core.limits.steering,
                "dec_v": round(self.core.limits.dec_v, 4), "speed_loop": loop or None}

    def _unmeasured_why(self) -> str:
        kept = (f"unless one kept in {self.cfg.state.file} is read" if self.cfg.state.file
                else "no state.file to keep one in")
        return f"limits.stop_lag_s unset, {kept}; limits.unmeasured_stop_lag_s"

    def _restore_vehicle(self) -> None:
        """Once the basis is known (the autopilot's parameters read, or none to read): go on
        from the stop response kept for this vehicle, or say why not."""
        if self.state_file is None or self._vehicle_known:
            return
        self._vehicle_known = True
        basis = self.vehicle_basis()
        rec, said = self.state_file.vehicle(basis)
        loop = basis["speed_loop"]
        said += f" (speed loop: {', '.join(f'{k} {v:g}' for k, v in loop.items()) if loop else 'not read'})"
        self.vehicle_response["note"] = said
        if rec is None:
            log.info("vehicle response: %s: the stop lag is measured in this run%s", said,
                     "" if self._assume_lag is None else
                     f" ({self._assume_lag:.2f} s assumed meanwhile, limits.unmeasured_stop_lag_s; what is measured "
                     f"counts from the next start)",
                     extra={"key": ("vehicle_response", said[:40]), "fields": {"event": "vehicle_response", "restored": False}})
            return
        t = self.pose.t_vehicle if self.pose else 0.0
        try:
            events = self.core.restore_stop_response(t, rec, f"measured in an earlier run: {said}",
                                                     adopt=self.cfg.limits.adopt_kept_stop_lag, replaces_assumed=True)
            self._assume_lag = None
        except ValueError as e:
            self.rejected["state_vehicle_malformed"] += 1
            log.warning("vehicle response in %s not used: %s", self.state_file.path, e,
                        extra={"key": ("vehicle_response", "bad")})
            return
        self.counters["vehicle_response_restored"] += 1
        self.vehicle_response["restored"] = True
        self._vehicle_counts = (self.core.stops.stops, self.core.stops.slowdowns)
        lag = self.core.stops.stop_lag_s
        log.info("vehicle response restored from %s: stop lag %s over %d stops and %d slow-downs%s", said,
                 "unknown" if lag is None else f"{lag:.2f} s", len(self.core.stops.lags), len(self.core.stops.slow_lags),
                 "" if events else " (not above what is configured or covered: nothing changes)",
                 extra={"key": ("vehicle_response", "restored"),
                        "fields": {"event": "vehicle_response", "restored": True, "stop_lag_s": lag}})
        self._log_core_events(events)

    def _keep_vehicle(self, force: bool = False) -> None:
        """Write the stop response measured so far to state.file: when it changed, at most every
        5 s (and at the end of the run)."""
        if self.state_file is None or not self._vehicle_known:
            return
        counts = (self.core.stops.stops, self.core.stops.slowdowns)
        if counts == self._vehicle_counts or (not force and self.clock() - self._vehicle_saved < 5.0):
            return
        self._vehicle_counts, self._vehicle_saved = counts, self.clock()
        self._state_write(self.state_file.set_vehicle, self.vehicle_basis(), self.core.stops.record())

    def _resume_goal(self) -> None:
        g = self.resumable_goal()
        if g is not None and self.goal is None:
            self.counters["goal_resumed"] += 1
            self._on_goal(json.dumps({"x": g[0], "y": g[1]}).encode())
            if self.goal == g:
                self._go(self.state, f"{self.reason}; resumed from {self.cfg.state.file}")

    # -- planning ---------------------------------------------------------------------------
    def _start_plan(self, why: str) -> None:
        """A plan from the present pose (a vehicle that became ready, restarted or relocated)."""
        p = self.pose
        if p is None:
            self._go("waiting_vehicle", f"{why}: waiting for a pose to plan from")
            return
        req = self.core.request_plan(p.t_vehicle, (p.x, p.y, p.yaw), why)
        if req is not None:
            self._run_plan(req)

    def _run_plan(self, req: PlanRequest) -> None:
        """Run the core's plan request: off the loop (an executor), or in place when
        ``plan_inline``; the rover is held still meanwhile."""
        if self._planning is not None and not self._planning.done():
            self._planning.cancel()
        self._plan_t0 = self.clock()
        self._go("planning", req.why)
        if self.plan_inline or self._loop is None:
            p = self.pose
            self._accept(self.core.plan(req, (p.x, p.y, p.yaw) if p else None))
        else:
            self._planning = asyncio.ensure_future(self._plan(req))

    async def _plan(self, req: PlanRequest) -> None:
        loop = asyncio.get_running_loop()
        res = await loop.run_in_executor(None, self.core.plan_route, req)
        if res.path is not None and self.limits.is_car and self.pose is not None:
            # a car's drivable path starts at its pose now (it is held still while planning)
            p = self.pose
            res.drive = await loop.run_in_executor(None, self.core.plan_drive, res.path, (p.x, p.y, p.yaw),
                                                   req.keep_out)
            if res.drive is None:
                self.counters["car_path_fallback"] += 1
        self._accept(res)

    def _accept(self, res: PlanResult) -> None:
        t = self.pose.t_vehicle if self.pose else 0.0
        for _, kind, text in self.core.accept(res, t):
            if kind == "refused":
                self._save_goal()
                self.rejected["goal_unreachable"] += 1
                self._go("idle", text)
            elif kind == "failed":
                self._save_goal()
                self._stop_rover("fault", text)
            elif kind == "plan":
                self.counters["plans"] += 1
                drive = self.ctl.drive
                path = self.ctl.path
                length = float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0
                ms = (self.clock() - self._plan_t0) * 1e3
                log.info("plan: %.1f m, %d points, %.0f ms, %s A*%s (%s)", length, len(path), ms,
                         self.cfg.planner.planner, f", drivable with {drive.cusps} cusps" if drive is not None else "",
                         text, extra={"key": ("plan", text[:24]), "fields": {
                             "event": "plan", "length_m": round(length, 2), "ms": round(ms, 1), "why": text}})
                if self.zenoh:
                    self.zenoh.publish("path", {"stamp": t, "frame": "map", "points": self.ctl.path.tolist(),
                                                "reason": text, "cusps": drive.cusps if drive is not None else 0})
                self._go("driving", text)

    # -- control ----------------------------------------------------------------------------
    def _send(self, v: float, w: float, sent_w: float | None = None) -> None:
        """Send the planned (v, w) with ``sent_w``, the yaw rate the core scaled by a car's
        measured turn-rate shortfall; without it (a stop outside the core) ``w`` as it is.
        ``cmd`` on Zenoh shows the planned values."""
        if sent_w is None:
            sent_w = w
            self.core.note_sent(v, sent_w)
        self.link.send_velocity(v, sent_w)
        self.last_cmd = (v, w)
        if self.view is not None:
            self.view.raw_in("/mavlink/setpoint", self.pose.t_vehicle if self.pose else 0.0,
                             {"v": v, "w": w, "sent_w": sent_w, "state": self.state})
        if self.first_setpoint_s is None and (v != 0.0 or w != 0.0):
            self.first_setpoint_s = self.clock() - self._t_start
        t = self.pose.t_vehicle if self.pose else 0.0
        # every stop, every change of state, else at most 10 Hz of vehicle time
        if self.zenoh and (v == 0.0 or t - self._last_cmd_pub >= 0.1 or self.state != self._last_cmd_state):
            self._last_cmd_pub, self._last_cmd_state = t, self.state
            self.zenoh.publish("cmd", {"stamp": t, "frame": "base_link", "v": v, "w": w, "state": self.state,
                                       "reason": self.ctl.reason})

    def _log_core_events(self, events) -> None:
        for _, kind, text in events:
            if kind == "speed":
                self.counters["speed_limit_changes"] += 1
                log.warning("safety: %s", text, extra={"key": ("speed", text[:10]), "fields": {"event": "speed"}})
                self._go("driving", text)
            elif kind == "controller":
                log.info("controller %s", text, extra={"key": ("controller", text.split(":")[0]),
                                                      "fields": {"event": "controller", "what": text}})

    def _stop_rover(self, state: str, reason: str) -> None:
        was_moving = self.last_cmd != (0.0, 0.0)
        self._go(state, reason)
        if was_moving or state in ("arrived", "fault"):
            self._send(0.0, 0.0)

    def _on_pose(self, pose: Pose) -> None:
        """Every pose, in the loop. An exception in the control path stops the rover, is counted
        and leaves ``_last_control_done`` behind, so the systemd watchdog pings stop."""
        try:
            self._handle_pose(pose)
        except Exception as e:          # noqa: BLE001 - the vehicle must stop whatever broke
            self.counters["control_errors"] += 1
            log.exception("internal error in the control path: the rover is stopped", extra={"key": ("control_error",)})
            try:
                self._stop_rover("fault", f"internal error in the control path: {e!r}")
            finally:
                self.link.send_velocity(0.0, 0.0)
                self.core.note_sent(0.0, 0.0)
            return
        self._last_control_done = self.clock()

    def _handle_pose(self, pose: Pose) -> None:
        t0 = self.clock()
        prev = self.pose
        verdict = self.gate.check(prev, pose)
        if verdict in ("restarted", "relocated"):
            if verdict == "restarted":
                # the autopilot restarted: its clock (and the detections' stamps) start again
                self.counters["vehicle_time_reset"] += 1
                self.core.reset_tracks()
                why = "vehicle restarted"
            else:
                self.counters["pose_relocated"] += 1
                why = "the vehicle's position estimate jumped"
            prev = None
            if self.goal is not None and self.state in ("driving", "holding", "planning"):
                self.pose = pose
                self._start_plan(why)
        elif verdict != "ok":
            self.rejected[verdict] += 1
            return
        self.pose = pose
        self.core.note_pose(pose.t_vehicle, pose.x, pose.y, pose.yaw)
        self._pose_times = self._pose_times[-40:] + [pose.t_vehicle]
        self._pose_locals = self._pose_locals[-40:] + [pose.t_local]
        vs = self.link.state
        if self.zenoh and (prev is None or pose.t_vehicle - self._last_pose_pub >= 0.1):
            self._last_pose_pub = pose.t_vehicle
            self.zenoh.publish("pose", {"stamp": pose.t_vehicle, "frame": "map", "x": pose.x, "y": pose.y,
                                        "yaw": pose.yaw, "v": pose.v, "w": pose.w})
        if not vs.connected:
            return
        if not self.link.motion_allowed:
            hb_age = self.clock() - vs.last_heartbeat
            if hb_age > 2.0 * self.cfg.vehicle.heartbeat_timeout_s:
                self._stop_rover("holding", f"no HEARTBEAT for {hb_age:.1f} s: mode and armed state unknown")
                return
            if self.goal is not None and self.clock() - self._last_mode_request >= 1.0:
                self._last_mode_request = self.clock()
                if self.cfg.vehicle.allow_mode_change and vs.mode != ARDUPILOT_GUIDED:
                    self.link.set_mode(ARDUPILOT_GUIDED)
                if self.cfg.vehicle.allow_arm and not vs.armed:
                    self.link.arm()
            if self.state not in ("waiting_guided",):
                self._stop_rover("waiting_guided", f"vehicle mode {vs.mode}, armed {vs.armed}: motion only in GUIDED (PX4: OFFBOARD) and armed")
            return
        if self.state in ("waiting_vehicle", "waiting_guided", "holding"):
            if self.goal is None:
                self._go("idle", "no goal")
            elif self.path is None:
                self._start_plan("vehicle ready")
            else:
                self._go("driving", "fresh pose again" if self.state == "holding" else "vehicle ready")
        if self.state != "driving":
            # the stops sent outside driving (arrived, a replan, a hold) are measured too
            self._log_core_events(self.core.observe_motion(pose.t_vehicle, RobotState(pose.x, pose.y, pose.yaw,
                                                                                        pose.v, pose.w)))
            self._keep_vehicle()
        if self.state == "planning":
            # no path to follow yet: hold the rover still. Without a setpoint the autopilot keeps
            # executing the last one until GUID_TIMEOUT (3 s): on the real firmware a car kept
            # reversing at full lock through a slow replan and left the map
            self._send(0.0, 0.0)
            return
        if self.state != "driving":
            if self.state in ("arrived", "fault", "idle") and (abs(pose.v) > 0.05 or abs(pose.w) > 0.05):
                # still moving after the stop: that setpoint was lost (a lossy link), and the
                # autopilot keeps the last one until GUID_TIMEOUT. Stop again, every pose, until it stands
                self.counters["stop_repeated"] += 1
                self._send(0.0, 0.0)
            return
        # latency compensation: the pose is half a round trip old and the setpoint takes half a
        # round trip to act, so the core plans from where the rover will be then
        lat = self.latency_s() + self.cfg.vehicle.response_time_s
        out = self.core.step(pose.t_vehicle, RobotState(pose.x, pose.y, pose.yaw, pose.v, pose.w), lat)
        self._log_core_events(out.events)
        self._keep_vehicle()
        if self.core.speed_limited:
            self.counters["slow_no_detections"] += 1
        if out.plan is not None:
            self._run_plan(out.plan)
            self._send(0.0, 0.0)
        elif out.state in ("arrived", "failed"):
            # the goal is cleared on disk before the state is published: whoever sees
            # "arrived" (or a restart right after) must not find the goal still to resume
            self._save_goal()
            if out.state == "arrived":
                self._stop_rover("arrived", "within goal tolerance")
                self.plans.arrived()
            else:
                self._stop_rover("fault", out.reason)
        else:
            self._send(out.v, out.w, out.sent_w)
        tracks = out.tracks
        if self.view is not None and pose.t_vehicle - self._last_view >= 0.1:
            self._last_view = pose.t_vehicle
            self.view.update(pose.t_vehicle, self.core, (pose.x, pose.y, pose.yaw), out.control)
            self.view.raw_in("/inputs/pose", pose.t_vehicle, {"x": pose.x, "y": pose.y, "yaw": pose.yaw,
                                                               "v": pose.v, "w": pose.w})
            org = self.link.state.ekf_origin
            if org is not None:
                lat, lon = _map_to_latlon(self.link, org, pose.x, pose.y)
                self.view.gps(pose.t_vehicle, lat, lon, org[2], pose.yaw)
        if self.zenoh and tracks is not None and (pose.t_vehicle - self._last_tracks_pub >= 0.1):
            self._last_tracks_pub = pose.t_vehicle
            self.zenoh.publish("tracks", {"stamp": pose.t_vehicle, "frame": "map", "tracks": [
                {"id": int(i), "x": float(p[0]), "y": float(p[1]), "vx": float(v[0]), "vy": float(v[1]),
                 "radius": float(r)} for i, p, v, r in zip(tracks.ids, tracks.pos, tracks.vel, tracks.radius)]})
        done = self.clock()
        self.loop_ms.append((done - t0) * 1e3)
        self.latency_ms.append((done - pose.t_local) * 1e3)      # pose arrival -> setpoint sent
        if done - t0 > 1.0 / self.cfg.vehicle.control_rate_hz:
            self.counters["overruns"] += 1
        if len(self.loop_ms) > 2000:
            del self.loop_ms[:1000]
            del self.latency_ms[:1000]

    def healthy(self, now: float) -> bool:
        """What the systemd watchdog pings stand for: this loop runs (else no ping at all), the
        MAVLink reader thread is alive, and poses that reach the adapter are handled within a
        second (a control path that hangs or falls behind stops the pings). A silent vehicle is
        not a fault of the service: it keeps pinging and says why it holds, since a restart
        cannot bring the vehicle back."""
        th = getattr(self.link, "_thread", None)
        if th is not None and not th.is_alive():
            return False
        return not (self._last_pose_rx - self._last_control_done > 1.0 and now - self._last_pose_rx < 5.0)

    async def _watchdog(self) -> None:
        """Stale pose or lost link: stop and hold (wall clock), resume only on fresh data."""
        period = 0.1
        while True:
            await asyncio.sleep(period)
            now = self.clock()
            vs = self.link.state
            if self.state == "waiting_vehicle" and vs.connected and self.pose is not None:
                self._go("waiting_guided", "vehicle heartbeat and pose received")
            if self.state in ("driving", "planning"):
                if not vs.connected:
                    self._stop_rover("holding", f"MAVLink link lost: nothing from the vehicle for "
                                                f"{self.cfg.vehicle.heartbeat_timeout_s} s")
                elif self.pose is None or now - self.pose.t_local > self.cfg.vehicle.pose_timeout_s:
                    self._stop_rover("holding", f"pose older than {self.cfg.vehicle.pose_timeout_s} s")
            if self.notify and self.healthy(now):
                self.notify.watchdog()
            self._log_vehicle(vs)
            if self.cfg.mission.follow and not self._mission_asked and vs.connected and vs.ekf_origin is not None:
                self._mission_asked = True
                self.follow_mission()
            self.plans.retry_pending()
            if now - self._last_status >= 1.0:
                self._last_status = now
                self._log_inputs()
                self.publish_status()

    def _log_vehicle(self, vs) -> None:
        """Link up and lost, and the mode and armed changes the heartbeats show."""
        snap = (vs.connected, vs.mode, vs.armed)
        prev = self._vehicle_seen
        self._vehicle_seen = snap
        if snap == prev:
            return
        if snap[0] != prev[0]:
            self._link_changes += 1          # every change is logged: the heartbeat timeout paces them
            if snap[0]:
                tgt = getattr(self.link, "target", None)
                log.info("vehicle link up%s", f" (system {tgt[0]}, component {tgt[1]})" if tgt else "",
                         extra={"key": ("link", self._link_changes), "fields": {"event": "link", "up": True}})
            else:
                log.warning("vehicle link lost: nothing from the vehicle for %.1f s", self.cfg.vehicle.heartbeat_timeout_s,
                            extra={"key": ("link", self._link_changes), "fields": {"event": "link", "up": False}})
        if snap[0] and (snap[1] != prev[1] or snap[2] != prev[2]):
            name = ARDUROVER_MODES.get(snap[1], str(snap[1])) if self.cfg.vehicle.autopilot == "ardupilot" else str(snap[1])
            log.info("vehicle mode %s, %s", name, "armed" if snap[2] else "disarmed",
                     extra={"key": ("mode", snap[1], snap[2]), "fields": {"event": "mode", "mode": snap[1], "armed": snap[2]}})

    def _log_inputs(self) -> None:
        """Once a second: the inputs dropped since the last report (by reason), and new warnings."""
        diff = {k: n - self._rejected_logged.get(k, 0) for k, n in self.rejected.items() if n > self._rejected_logged.get(k, 0)}
        if diff:
            self._rejected_logged = dict(self.rejected)
            log.warning("dropped inputs: %s", ", ".join(f"{k} {n}" for k, n in sorted(diff.items())),
                        extra={"key": ("dropped",), "fields": {"event": "dropped", **diff}})
        warnings = self.warnings()
        for w in warnings:
            if w not in self._warned:
                log.warning("%s", w, extra={"key": ("warning", w[:32]), "fields": {"event": "warning"}})
        self._warned = set(warnings)

    # -- lifecycle --------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        from rovernav.service.zenoh_link import ZenohLink
        self._loop = asyncio.get_running_loop()
        self.zenoh = ZenohLink(self.cfg.zenoh, self.cfg.vehicle.name, on_detections=self._post_detections,
                               on_goal=self._post_goal, status_fn=self.status, config_fn=self.cfg.as_dict,
                               on_scan=self._post_scan if self.cfg.perception.scan else None,
                               on_command=self._post_command)
        if self.state_file is not None and self.state_file.problem:
            log.warning("state.file %s", self.state_file.problem, extra={"key": ("state_file",)})
        if self.cfg.vehicle.autopilot == "px4" or not self.cfg.vehicle.autopilot_limits:
            self._restore_vehicle()                 # no parameters to wait for
        self.link.start()
        self._loop.call_soon(self._resume_goal)     # after a goal given on the command line
        wd = asyncio.ensure_future(self._watchdog())
        ready_sent = False
        try:
            while not stop.is_set():
                if not ready_sent and self.link.state.connected and self.notify:
                    self.notify.ready()
                    ready_sent = True
                try:
                    await asyncio.wait_for(stop.wait(), 0.1)
                except asyncio.TimeoutError:
                    pass
        finally:
            wd.cancel()
            # a clean stop stops the rover first
            if self.link.state.connected and self.last_cmd != (0.0, 0.0):
                self._send(0.0, 0.0)
            self.link.send_velocity(0.0, 0.0)
            await asyncio.sleep(0.2)                 # let the zero setpoint leave (PX4: async send)
            self._go(self.state, "service stopping")
            self._keep_vehicle(force=True)
            self.link.stop()
            self.zenoh.close()

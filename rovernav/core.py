"""The navigation core: the one loop that turns poses, observations and goals into commands.

Pure: no sockets, no clocks, no threads. Time is an argument (vehicle seconds). ``rovernav sim``
drives it in lockstep with the simulated world; the service drives it from MAVLink poses and
Zenoh messages and keeps only I/O, its own state machine (link, mode, staleness) and publishing.

One control period (:meth:`NavCore.step`):

1. the pose is predicted ``latency_s`` ahead (the link round trip plus the vehicle's response
   time: the command takes effect then);
2. the tracks are predicted to that time; with no observation for
   ``perception_timeout_s`` of vehicle time the speed is limited to ``safe_speed``;
3. the local controller (DWA, car pursuit, recoveries) gives a command;
4. a plan is requested when the controller asks for one, when a newly seen obstacle blocks the
   path ahead, or when the rover strayed ``replan_deviation_m`` from the path; while a plan is
   outstanding the command is a stop;
5. a car's yaw-rate demand is scaled by its measured turn response.

Planning is split off (:meth:`plan` runs a :class:`PlanRequest`, :meth:`accept` takes its
result) so that the service can run it off its event loop; the simulation runs it in place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from rovernav.control import Command, DWAConfig, LocalController, RecoveryConfig, RobotLimits, RobotState
from rovernav.control.dwa import _path_clearance, creeping, demand_speed
from rovernav.control.kinematics import STOP_REF_S, StopResponse, TurnResponse
from rovernav.errors import PlanningError
from rovernav.maps import OccupancyGrid
from rovernav.navmap import NavMap
from rovernav.perception import PerceptionConfig, Scan, ScanFrame, ScanPerception
from rovernav.planning.hybrid import DrivePath
from rovernav.tracking import Detection, Tracker, TrackerConfig, UpdateReport

POSE_HISTORY_S = 2.0        # poses kept to place a scan at its stamp
STILL_V = 0.05              # m/s: a rover slower than this is at rest (the arrival judgement)
CREEP_BRAKE_V = 0.03        # m/s: a roll slower than this is not braked (the speed estimate's noise)
CREEP_BRAKE_RANGE_M = 1.5   # a track whose disc is this near ahead of the roll makes it braked
CREEP_BRAKE_ROOM_M = 0.25   # the way back the brake could roll the rover must be this clear
CREEP_TAIL_S = 1.6          # s: a roll below min_speed goes on about speed x this (the firmware
                            # car: 0.14-0.15 m from 0.1 m/s, python -m sitl.probe --stop-tail)
CREEP_WALL_CLEAR_M = 0.05   # a roll whose tail comes this near the map's obstacles is braked too


@dataclass(frozen=True)
class CoreConfig:
    limits: RobotLimits
    dwa: DWAConfig = DWAConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    tracker: TrackerConfig = TrackerConfig()     # bounds None: the map's extent
    planner: str = "improved"
    plan_margin_m: float = 0.4                   # extra clearance the global plan prefers
    replan_min_interval_s: float = 1.0
    max_map_replans: int = 20                    # replans for newly seen obstacles, per goal
    replan_deviation_m: float = 2.0              # cross-track error that makes a replan
    yaw_rate_compensation: bool = True
    # a band of the yaw-rate compensation not learned yet takes the learned bands' gain per m/s
    # (TurnResponse.pool); off: in the sim it fixed the car's narrow worlds with the firmware's
    # response, but on the firmware's walker drive 1 of 8 runs ended "goal blocked" (README)
    yaw_rate_pool: bool = False
    perception_timeout_s: float = 1.0            # no observation for this long: safe_speed
    safe_speed: float = 0.3
    blind: bool = False                          # ignore the tracks (a check that a world is a threat)
    perception: PerceptionConfig = PerceptionConfig()   # scans and proximity sectors
    near_tentative_m: float = 3.0                # tentative tracks this close count for the controller
    adopt_stop_lag: bool = False                 # the measured stop lag (once larger) becomes limits.stop_lag_s
    creep_brake: bool = True                     # brake a roll below limits.min_speed toward a track (see _creep_brake)


@dataclass(frozen=True)
class PlanRequest:
    seq: int
    pose: tuple[float, float, float]            # x, y, yaw the plan starts from
    goal: tuple[float, float]
    why: str
    keep_out: np.ndarray | None = None
    replanned: bool = False                     # answers a replan (the controller's budget runs on)
    map_version: int = 0                        # the map's version when it was asked for


@dataclass
class PlanResult:
    request: PlanRequest
    path: np.ndarray | None = None
    drive: DrivePath | None = None
    error: str | None = None


@dataclass
class Output:
    v: float                                     # the planned command
    w: float
    sent_w: float                                # the yaw rate to send (turn response applied)
    state: str                                   # idle | planning | driving | arrived | failed
    reason: str
    control: Command | None = None
    plan: PlanRequest | None = None              # run it, then hand the result to accept()
    tracks: object = None
    events: list = field(default_factory=list)   # (t, kind, text)


class NavCore:
    def __init__(self, grid: OccupancyGrid, cfg: CoreConfig) -> None:
        self.cfg = cfg
        self.limits = cfg.limits
        self.nav = NavMap(grid, cfg.limits.radius, cfg.plan_margin_m, cfg.planner)
        self.ctl = LocalController(cfg.limits, cfg.dwa, cfg.recovery)
        self.turn = TurnResponse(cfg.limits, compensate=cfg.yaw_rate_compensation, pool=cfg.yaw_rate_pool)
        self.stops = StopResponse(cfg.limits)
        self._stop_lag_told = cfg.limits.stop_lag_s == 0
        self._sep_limits: RobotLimits | None = None    # the limits with the measured stop lag in the separation rule
        self._adopted: float | None = None             # the measured stop lag adopted (adopt_stop_lag)
        self._assumed = False                          # ... or one assumed until measured (assume_stop_lag)
        self.tracker = self._new_tracker(grid)
        self.state = "idle"
        self.reason = "no goal"
        self.goal: tuple[float, float] | None = None
        self.path: np.ndarray | None = None
        self.t = -math.inf                       # the last step's time
        self.pending: PlanRequest | None = None
        self.paths: list[np.ndarray] = []        # every accepted global path of the goal
        self.replans = 0
        self._seq = 0
        self._last_replan = -math.inf
        self._map_replans = 0
        self._map_blocked = False
        self._arriving = False
        self._last_obs_t: float | None = None
        self._slow = False
        self._sent = (0.0, 0.0)
        self._braking = False
        self.perception: ScanPerception | None = None     # made at the first scan
        self._poses: list[tuple[float, float, float, float]] = []   # (t, x, y, yaw), oldest first
        self.scan_rejected: dict[str, int] = {}
        self.last_scan: ScanFrame | None = None

    def set_limits(self, limits: RobotLimits) -> None:
        """New vehicle limits (the autopilot's own, read at link-up), from the next step on: for
        the local planner, the stop and turn monitors and a car's drivable paths (the global
        plan depends only on the radius, which must not change)."""
        if limits.radius != self.limits.radius or limits.steering != self.limits.steering:
            raise ValueError("set_limits: the radius and the steering are fixed for a core")
        if self._adopted is not None and limits.stop_lag_s < self._adopted:
            limits = replace(limits, stop_lag_s=self._adopted)     # an adopted lag stays adopted
        self.limits = limits
        if self._sep_limits is not None:
            self._sep_limits = replace(limits, separation_lag_s=self._sep_limits.separation_lag_s)
        self.ctl.limits = self._sep_limits or limits
        self.stops.limits = limits
        self.turn.limits = limits

    def _new_tracker(self, grid: OccupancyGrid) -> Tracker:
        tc = self.cfg.tracker
        if tc.bounds is None:
            tc = replace(tc, bounds=grid.extent)
        return Tracker(tc)

    def reset_tracks(self) -> None:
        """The vehicle restarted (its clock, and the observations' stamps, start again)."""
        self.tracker = self._new_tracker(self.nav.base)
        self._last_obs_t = None
        self._poses = []

    # -- goals ------------------------------------------------------------------------------
    def set_goal(self, t: float, goal: tuple[float, float], pose) -> PlanRequest | None:
        """A new goal: raises PlanningError (with the reason) for a goal off the map; otherwise a
        plan request from ``pose`` (x, y, yaw), or None while no pose is known (then
        :meth:`request_plan` asks when one is)."""
        self.nav.reachable_goal(goal, self.cfg.dwa.goal_tolerance_m)
        self.goal = (float(goal[0]), float(goal[1]))
        self.path = None
        self.paths = []
        self._map_replans = 0
        self._map_blocked = False
        self._arriving = False
        self.pending = None
        self._set(t, "planning", "new goal")
        return self.request_plan(t, pose, "new goal", replanned=False) if pose is not None else None

    def request_plan(self, t: float, pose, why: str, keep_out=None, replanned: bool | None = None) -> PlanRequest | None:
        """A plan from ``pose`` to the goal. ``replanned`` (default: a path to the goal was
        accepted before) makes a failure end the goal as "failed"; otherwise it is refused."""
        if self.goal is None:
            return None
        if replanned is None:
            replanned = self.path is not None
        self._seq += 1
        x, y, yaw = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.pending = PlanRequest(self._seq, (x, y, yaw), self.goal, why,
                                   None if keep_out is None else np.asarray(keep_out, float), replanned,
                                   self.nav.version)
        self._last_replan = t
        self._set(t, "planning", why)
        return self.pending

    def plan(self, req: PlanRequest, pose=None) -> PlanResult:
        """Run a plan request (pure; the service runs it in an executor). A car's drivable path
        starts at ``pose`` when given (where it stands now: it is held still while planning),
        else at the request's pose."""
        res = self.plan_route(req)
        if res.path is not None:
            res.drive = self.plan_drive(res.path, req.pose if pose is None else pose, req.keep_out)
        return res

    def plan_route(self, req: PlanRequest) -> PlanResult:
        try:
            return PlanResult(req, self.nav.plan(req.pose[:2], req.goal, req.keep_out,
                                                 tolerance_m=self.cfg.dwa.goal_tolerance_m))
        except PlanningError as e:
            return PlanResult(req, error=str(e))

    def plan_drive(self, path: np.ndarray, pose, keep_out=None) -> DrivePath | None:
        return self.ctl.drivable(path, tuple(pose[:3]), self.nav.local_grid, keep_out) if self.limits.is_car else None

    def accept(self, res: PlanResult, t: float) -> list:
        """A plan's result; stale ones (a newer request or another goal) are ignored. Returns
        events: ("plan", why), ("refused", why) for a new goal without a path, ("failed", why)
        for a replan without one."""
        req = res.request
        if self.pending is None or req.seq != self.pending.seq or req.goal != self.goal:
            return []
        self.pending = None
        if res.error is not None:
            if not req.replanned:
                self.goal, self.path = None, None
                self._set(t, "idle", f"goal refused: {res.error}")
                return [(t, "refused", self.reason)]
            self.ctl.fail(t, f"{req.why} and no new path: {res.error}")
            self._set(t, "failed", self.ctl.reason)
            return [(t, "failed", self.reason)]
        self.path = res.path
        self.paths.append(res.path)
        if req.replanned:
            self.replans += 1
        # a path that ends short of the goal (the goal itself is too close to an obstacle): the
        # rover must reach its end closer, so that it is within the tolerance of the goal
        short = math.hypot(res.path[-1][0] - req.goal[0], res.path[-1][1] - req.goal[1])
        self.ctl.dwa = replace(self.cfg.dwa, goal_tolerance_m=self.cfg.dwa.goal_tolerance_m - short) \
            if short > 1e-6 else self.cfg.dwa
        self.ctl.set_path(res.path, t, replanned=req.replanned, grid=self.nav.local_grid,
                          pose=req.pose, drive=res.drive)
        if req.replanned:
            self.ctl.history.append((t, "replan", req.why))
        self._set(t, "driving", req.why)
        # obstacles the map gained while the plan was made (it read the map as it was): a new
        # path through them is blocked at once, and the next step asks for another
        late = self.nav.added_since(req.map_version)
        if len(late) and self.ctl.follower is not None \
                and self.nav.blocked_ahead(self.ctl.follower, self.ctl.path_clearance, cells=late):
            self._map_blocked = True
        return [(t, "plan", req.why)]

    # -- observations -----------------------------------------------------------------------
    def observe(self, t_meas: float, detections: list[Detection], static_points=None,
                t_now: float | None = None) -> UpdateReport:
        """One perception update: detections to the tracker, sensed static points to the map.
        When a new obstacle blocks the path ahead, the next step asks for a plan. ``t_now``: the
        vehicle time it arrived at (default: the last step's), for the staleness rule."""
        rep = self.tracker.update(t_meas, detections)
        self._last_obs_t = self.t if t_now is None else t_now
        pts = np.zeros((0, 2)) if static_points is None else static_points
        if self.nav.add_static_points(pts) and self.state == "driving" and self.ctl.follower is not None \
                and self.nav.blocked_ahead(self.ctl.follower, self.ctl.path_clearance):
            self._map_blocked = True
        return rep

    def note_pose(self, t: float, x: float, y: float, yaw: float) -> None:
        """A measured pose (vehicle time), kept for ``POSE_HISTORY_S`` to place scans at their
        stamps. :meth:`step` notes its pose itself; the service notes every pose it accepts."""
        if self._poses and t <= self._poses[-1][0]:
            if t < self._poses[-1][0] - 1.0:
                self._poses = []          # the clock went back: a restarted vehicle
            else:
                return
        self._poses.append((float(t), float(x), float(y), float(yaw)))
        while len(self._poses) > 2 and self._poses[0][0] < t - POSE_HISTORY_S:
            self._poses.pop(0)

    def pose_at(self, t: float):
        """The rover's pose (x, y, yaw) at vehicle time ``t``, interpolated between the noted
        poses (extrapolated at most 0.2 s past the newest); None when not known."""
        P = self._poses
        if not P or t < P[0][0] - 1e-6 or t > P[-1][0] + 0.2:
            return None
        if t >= P[-1][0] or len(P) == 1:
            return P[-1][1:]
        k = next(i for i in range(1, len(P)) if P[i][0] >= t)
        (ta, xa, ya, ha), (tb, xb, yb, hb) = P[k - 1], P[k]
        f = 0.0 if tb <= ta else (t - ta) / (tb - ta)
        dh = math.atan2(math.sin(hb - ha), math.cos(hb - ha))
        return xa + f * (xb - xa), ya + f * (yb - ya), ha + f * dh

    def observe_scan(self, scan: Scan, t_now: float | None = None) -> UpdateReport | None:
        """One range scan (or proximity sectors) through the perception pipeline
        (:mod:`rovernav.perception`): clusters to the tracker, standing ones and structure to
        the map, raytrace clearing. None (counted in ``scan_rejected``) when the rover's pose at
        the scan's stamp is not known."""
        pose = self.pose_at(scan.stamp)
        if pose is None:
            self.scan_rejected["no_pose_at_stamp"] = self.scan_rejected.get("no_pose_at_stamp", 0) + 1
            return None
        if self.perception is None:
            self.perception = ScanPerception(self.nav.base, self.cfg.perception)
        pc = self.cfg.perception
        trk = self.tracker.predict(scan.stamp)
        fast = np.hypot(trk.vel[:, 0], trk.vel[:, 1]) > pc.moving_speed
        frame = self.perception.process(scan, pose, np.column_stack([trk.pos[fast], trk.radius[fast]]))
        self.last_scan = frame
        rep = self.tracker.update(scan.stamp, frame.detections)
        self._last_obs_t = self.t if t_now is None else t_now
        # the tracker decides what stands: tracks still for still_s are in the map as their discs
        if self.perception.update_map(frame, self.tracker.standing_discs(scan.stamp, pc.still_s)):
            if self.nav.set_sensed_cells(self.perception.sensed_cells()) and self.state == "driving" \
                    and self.ctl.follower is not None \
                    and self.nav.blocked_ahead(self.ctl.follower, self.ctl.path_clearance):
                self._map_blocked = True
        return rep

    def set_fence(self, forbidden: np.ndarray) -> bool:
        """The autopilot's geofence as forbidden cells of the map; a path it now blocks is replanned."""
        changed = self.nav.set_fence(forbidden)
        if changed and self.state == "driving" and self.ctl.follower is not None \
                and self.nav.blocked_ahead(self.ctl.follower, self.ctl.path_clearance):
            self._map_blocked = True
        return changed

    # -- control ----------------------------------------------------------------------------
    def note_sent(self, v: float, w: float) -> None:
        """What the caller sent outside :meth:`step` (a stop while holding): the turn response
        estimate compares the vehicle's motion with what it was last told."""
        self._sent = (v, w)

    def observe_motion(self, t: float, st: RobotState) -> list:
        """A pose while the caller does not drive (arrived, holding, planning: the stops it sends
        are measured too); :meth:`step` does this itself. Returns the events."""
        self.t = t
        self.note_pose(t, st.x, st.y, st.yaw)
        ev: list = []
        # how the vehicle stops is measured in every state (a replan or a hold sends stops too)
        # (a creep brake belongs to the stop it finishes)
        if self.stops.observe(0.0 if self._braking else self._sent[0], st.v, st.x, st.y, t):
            self._stop_measured(t, ev)
        return ev

    def step(self, t: float, st: RobotState, latency_s: float = 0.0) -> Output:
        ev = self.observe_motion(t, st)
        if self.state != "driving":
            return self._out(0.0, 0.0, ev)
        lat = max(latency_s, 0.0)
        x, y, yaw = st.x, st.y, st.yaw
        if lat > 0.0:
            mid = yaw + 0.5 * st.w * lat
            x, y, yaw = x + st.v * lat * math.cos(mid), y + st.v * lat * math.sin(mid), yaw + st.w * lat
        t_ctl = t + lat
        # tentative tracks too within near_tentative_m: a mover that steps out from behind an
        # obstacle close by must not wait three scans for its confirmation
        tracks = self.tracker.predict(t_ctl, near=(x, y, self.cfg.near_tentative_m) if self.cfg.near_tentative_m > 0 else None)
        self.turn.observe(t, self._sent[0], self._sent[1], st.v, st.w)
        self._speed_rule(t, ev)
        ctl = self.ctl
        # (the speed demand is the last command sent: a vehicle whose speed lags it is windowed
        # and rolled out from it, :func:`rovernav.control.dwa.demand_speed`)
        now = RobotState(x, y, yaw, st.v, st.w, self.turn.rollout_w(st.v, st.w), self._sent[0])
        cmd = ctl.step(t_ctl, now, self.nav.local_grid,
                       None if self.cfg.blind else tracks)
        ev.extend((t_, "controller", f"{s}: {r}") for t_, s, r in cmd.events)
        pose = (x, y, yaw)
        can_replan = t - self._last_replan >= self.cfg.replan_min_interval_s
        if cmd.replan:
            if can_replan:
                # obstacles that stopped on the way are planned around, as static ones
                return self._out(0.0, 0.0, ev, cmd, tracks,
                                 self.request_plan(t, pose, f"local planner: {cmd.reason}", ctl.parked_discs()))
            return self._out(0.0, 0.0, ev, cmd, tracks)
        if cmd.state == "arrived" and lat > 0.0:
            # the controller judged the predicted pose: the rover is not there yet. Stop and
            # judge where it is: within the ring (while still rolling, or at rest) it has
            # arrived; at rest short of it, it drives on. (A mission moves on to its next
            # waypoint at once: judged on the prediction, the rover turned away before it was
            # ever within the ring)
            gx, gy = ctl.goal_xy
            d_meas = math.hypot(gx - st.x, gy - st.y)
            if d_meas > ctl.dwa.goal_tolerance_m:
                if abs(st.v) > STILL_V:
                    if not self._arriving:
                        self._arriving = True
                        ev.append((t, "controller", f"arriving: the predicted pose is within the goal tolerance, "
                                                    f"the rover {d_meas:.2f} m from the goal: stopping"))
                    return self._out(0.0, 0.0, ev, cmd, tracks)
                self._arriving = False
                ctl.resume(t, f"came to rest {d_meas:.2f} m from the goal, outside its tolerance: on again")
                ev.append((t, "controller", ctl.reason))
                return self._out(0.0, 0.0, ev, cmd, tracks)
        self._arriving = False
        if cmd.state in ("arrived", "failed"):
            self.goal = None
            self._set(t, cmd.state, cmd.reason if cmd.state == "failed" else "within goal tolerance")
            ev.append((t, cmd.state, self.reason))
            return self._out(0.0, 0.0, ev, cmd, tracks)
        if self._map_blocked and can_replan and self._map_replans < self.cfg.max_map_replans:
            self._map_blocked = False
            self._map_replans += 1
            return self._out(0.0, 0.0, ev, cmd, tracks,
                             self.request_plan(t, pose, "path blocked by a newly seen obstacle"))
        near_goal = self.goal is not None and self.limits.is_car and \
            math.hypot(self.goal[0] - x, self.goal[1] - y) < 4.0 * self.limits.min_turn_radius
        if cmd.follow is not None and cmd.follow.cross_track_m > self.cfg.replan_deviation_m \
                and not near_goal and cmd.state == "driving" and can_replan:
            # (not for a car near its goal: a path from where it is straight to the goal is one
            # it cannot drive, its recoveries turn it toward the goal instead; not during a
            # recovery manoeuvre, which leaves the path on purpose)
            return self._out(0.0, 0.0, ev, cmd, tracks,
                             self.request_plan(t, pose, f"deviated {cmd.follow.cross_track_m:.1f} m from the path"))
        v = cmd.v
        if v != 0.0 and creeping(v, demand_speed(now, ctl.limits), ctl.limits, ctl.dwa.control_dt):
            # a creep the vehicle does not hold (limits.min_speed; a recovery's or the car's own
            # low-speed command): a stop instead
            v = 0.0
        if v == 0.0 and self.cfg.creep_brake:
            v = self._creep_brake(t, st.v, (x, y, yaw), tracks, ev)
        else:
            self._braking = False
        return self._out(v, cmd.w, ev, cmd, tracks)

    def _creep_brake(self, t: float, v_now: float, pose, tracks, ev: list) -> float:
        """A stop the vehicle does not finish: an autopilot that holds no speed demand below
        ``limits.min_speed`` (ArduPilot's ATC_STOP_SPEED) lets a stopping rover roll on below
        it with its throttle at zero: ArduPilot's car rolled at 0.05-0.1 m/s for a second and
        more after each stop, and a walker coming back met it while it still rolled toward
        them (README, "With a walker"). Where the rover rolls that slowly toward a track whose
        disc is within ``CREEP_BRAKE_RANGE_M`` ahead, the stop is sent as a demand just above
        ``min_speed`` the other way, which the speed loop does act on (it ramps its demand at
        its own acceleration limit, so a period of it brakes rather than reverses), as long as
        the way back is clear of the map's obstacles and of tracks. 0 otherwise.

        The same for a roll toward the map's obstacles: the car, stopped 0.02 m short of a post
        with nothing admissible left, rolled its tail 0.1 m into it (a CI run beside two busy
        processes). Braked when the roll's tail (speed x ``CREEP_TAIL_S``) comes within
        ``CREEP_WALL_CLEAR_M`` of an obstacle (or the map's edge) and nearer than now."""
        lim = self.ctl.limits
        braking, self._braking = self._braking, False
        if lim.min_speed <= 0.0 or not (CREEP_BRAKE_V <= abs(v_now) < lim.min_speed + 0.02):
            return 0.0
        x, y, yaw = pose
        sgn = 1.0 if v_now > 0 else -1.0
        hx, hy = sgn * math.cos(yaw), sgn * math.sin(yaw)           # the way it rolls
        grid = self.nav.local_grid
        toward = ""
        tail = abs(v_now) * CREEP_TAIL_S
        wall = self._roll_clearance(grid, x, y, hx, hy, lim.radius, tail)
        if wall is not None:
            toward = f"a wall ({wall[0]:.2f} m clear now, {wall[1]:.2f} m after its {tail:.2f} m tail)"
        has_tracks = tracks is not None and len(tracks.pos)
        if has_tracks:
            rel = np.asarray(tracks.pos, float) - (x, y)
            dist = np.hypot(rel[:, 0], rel[:, 1])
            gap = dist - np.asarray(tracks.radius, float) - lim.radius
            ahead = (rel[:, 0] * hx + rel[:, 1] * hy) > 0.3 * dist
            if (ahead & (gap < CREEP_BRAKE_RANGE_M)).any():
                toward = f"a track {float(gap[ahead].min()):.2f} m ahead"
        if not toward:
            return 0.0
        # the way back: static clearance along it, and no track there
        bx, by = x - hx * CREEP_BRAKE_ROOM_M, y - hy * CREEP_BRAKE_ROOM_M
        if not grid.contains(bx, by):
            return 0.0
        r, c = grid.world_to_cell(bx, by)
        if grid.distance_field[r, c] - lim.radius - grid.resolution < 0.05:
            return 0.0
        if has_tracks and (((rel[:, 0] * hx + rel[:, 1] * hy) < 0.0) & (gap < 1.0)).any():
            return 0.0
        self._braking = True
        v_b = -sgn * (lim.min_speed + 0.02)        # just above it: a demand the speed loop holds
        if not braking:
            ev.append((t, "controller", f"braking a {abs(v_now):.2f} m/s roll toward {toward}: the autopilot "
                                        f"holds no demand below {lim.min_speed:g} m/s, the stop is sent as {v_b:g} m/s"))
        return v_b

    @staticmethod
    def _roll_clearance(grid, x: float, y: float, hx: float, hy: float, radius: float, length: float):
        """(clearance now, least clearance over the next ``length``) of a straight roll along
        (hx, hy), the disc to the map's obstacles (the distance field counts the map's edge),
        when that roll comes within CREEP_WALL_CLEAR_M and nearer than now; None otherwise."""
        r, c = grid.world_to_cell(x, y)
        now = float(grid.distance_field[min(max(r, 0), grid.height - 1), min(max(c, 0), grid.width - 1)]) - radius
        low = _path_clearance(np.array([[x, y], [x + hx * length, y + hy * length]]), grid) - radius
        if low < CREEP_WALL_CLEAR_M and low < now:
            return now, low
        return None

    def _speed_rule(self, t: float, ev: list) -> None:
        """Never drive fast on stale perception: with no observation for perception_timeout_s
        (vehicle time) the speed is limited to safe_speed until observations come again."""
        c = self.cfg
        silent = self._last_obs_t is None or t - self._last_obs_t > c.perception_timeout_s
        if silent != self._slow:
            self._slow = silent
            ev.append((t, "speed", f"no obstacle detections for {c.perception_timeout_s} s: speed limited "
                                   f"to {c.safe_speed} m/s" if silent else "obstacle detections again"))
        # a vehicle that rolls further after a stop (its configured stop lag): the local planner's
        # rollouts and goal approach model it (told once). The measured lag (self.stops) is
        # reported and warned about, counts in the separation rule (_stop_measured), and
        # reaches the rollouts only with adopt_stop_lag
        base = self._sep_limits or self.limits
        if not self._stop_lag_told:
            self._stop_lag_told = True
            ev.append((t, "controller", f"braking: the vehicle's stop lag is {base.stop_lag_s:.2f} s: every "
                                        f"slow-down predicted {base.stop_lag_s:.2f} s behind its demand"))
        if silent:
            v_max = max(min(c.safe_speed, base.v_max), 0.01)
            self.ctl.limits = replace(base, v_max=v_max, v_min=max(base.v_min, -c.safe_speed),
                                      min_speed=min(base.min_speed, 0.5 * v_max))
        else:
            self.ctl.limits = base

    def assume_stop_lag(self, t: float, lag_s: float, why: str) -> list:
        """Until this vehicle's stop lag is known: the rollouts, the goal approach and the
        separation rule assume ``lag_s`` (as if told, and kept when the autopilot's limits
        arrive) for the whole drive; :meth:`drop_assumed_stop_lag` undoes it. ``why`` goes into
        the event. Nothing changes when ``lag_s`` is not above the configured one."""
        if lag_s <= self.limits.stop_lag_s:
            return []
        self._adopted, self._assumed = round(lag_s, 2), True
        self.set_limits(replace(self.limits, stop_lag_s=self._adopted))
        self._stop_lag_told = True
        return [(t, "controller", f"braking, assumed: a stop lag of {self._adopted:.2f} s until one is measured on this "
                                  f"vehicle ({why}): every slow-down predicted that much behind its demand")]

    def drop_assumed_stop_lag(self) -> None:
        """The vehicle's stop lag is known after all (kept from an earlier run): back to the
        configured one, before :meth:`restore_stop_response`."""
        if self._assumed:
            self._adopted, self._assumed = None, False
            self.set_limits(replace(self.limits, stop_lag_s=self.cfg.limits.stop_lag_s))

    @property
    def assumed_stop_lag_s(self) -> float | None:
        """The stop lag assumed until measured (:meth:`assume_stop_lag`), or None."""
        return self._adopted if self._assumed else None

    def restore_stop_response(self, t: float, record: dict, source: str, adopt: bool = False,
                              replaces_assumed: bool = False) -> list:
        """Go on from the stop response measured on this vehicle in an earlier run
        (:meth:`StopResponse.record`, kept by the caller, e.g. the service's state file): its
        lag counts from now on as if measured in this run; with ``adopt`` (before a drive) it
        becomes limits.stop_lag_s as with adopt_stop_lag. ``source`` says where it came from,
        in the event ("measured in an earlier run: <file>"). Raises ValueError for a record that
        is not one (nothing changes)."""
        self.stops.restore(record)
        if replaces_assumed:            # (a record from this vehicle: nothing left to assume)
            self.drop_assumed_stop_lag()
        ev: list = []
        self._stop_measured(t, ev, f" ({source})", adopt)
        return ev

    def _stop_measured(self, t: float, ev: list, source: str = "", adopt: bool = False) -> None:
        """A stop was measured: the largest lag measured counts in the distance kept to tracks
        (the separation rule: it can only slow the rover down). The rollouts keep the configured
        stop_lag_s (see StopResponse.warnings), unless ``adopt`` or limits.adopt_stop_lag: then
        they take the measured lag without a stop that stands alone (StopResponse.lone_stop)."""
        lag = self.stops.stop_lag_s or 0.0
        # (below STOP_REF_S the separation rule's reaction time covers it: the stub's own rover
        # reads 0.05-0.08 s on its slow-downs, and counting that changed 448 of the skid suite's 1,000 runs)
        if lag <= self._lag_floor():
            return
        lone = ""
        if self.cfg.adopt_stop_lag or adopt:
            # the rollouts and the goal approach too (mid-drive: experimental, limits.adopt_stop_lag),
            # without a stop the other measurements do not bear out: adopted, one slip would have
            # the rover crawl through its next drives (it still counts in the separation rule)
            take = self.stops.adoptable_lag_s or 0.0
            if (ls := self.stops.lone_stop) is not None:
                lone = (f"; one stop's {ls[0]:.2f} s stands alone (the other measurements' median "
                        f"{ls[1]:.2f} s): not adopted")
            if take > self._lag_floor(self.limits.stop_lag_s):
                was = self.limits.stop_lag_s
                self._adopted, self._assumed = round(take, 2), False
                self.set_limits(replace(self.limits, stop_lag_s=self._adopted))
                self._stop_lag_told = True
                ev.append((t, "controller", f"braking: the vehicle's measured stop lag {take:.2f} s{source} (configured "
                                            f"{was:g} s) adopted: every slow-down predicted that much behind its "
                                            f"demand{lone}"))
                lone = ""
            if ls is None or lag <= self._lag_floor():
                return
        self._sep_limits = replace(self.limits, separation_lag_s=round(lag, 2))
        ev.append((t, "controller", f"separation: the vehicle's measured stop lag {lag:.2f} s{source} (configured "
                                    f"{self.limits.stop_lag_s:g} s) now counts in the distance kept to tracks{lone}"))

    def _lag_floor(self, counted: float | None = None) -> float:
        """A measured lag counts once it exceeds the one counted (the separation rule's, unless
        given) by 0.05 s, and STOP_REF_S."""
        return max((self.separation_lag_s if counted is None else counted) + 0.05, STOP_REF_S)

    @property
    def separation_lag_s(self) -> float:
        """The stop lag the separation rule counts: the configured one, or the measured one once
        it is larger."""
        return max(self.limits.stop_lag_s, self._sep_limits.separation_lag_s if self._sep_limits else 0.0)

    @property
    def speed_limited(self) -> bool:
        return self._slow

    def _out(self, v, w, ev, cmd=None, tracks=None, plan=None) -> Output:
        sent_w = self.turn.command(v, w)
        self._sent = (v, sent_w)
        return Output(v, w, sent_w, self.state, self.reason, cmd, plan, tracks, ev)

    def _set(self, t: float, state: str, reason: str) -> None:
        self.state, self.reason = state, reason

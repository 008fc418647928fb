"""Local controller: path following with DWA, goal handling and bounded recoveries (pure).

:meth:`LocalController.step` takes the time, the rover state, the grid used for collision
checks and the predicted tracks, and returns a :class:`Command`. The recovery ladder runs when
the rover is stuck, i.e. when no trajectory is admissible or when the path progress has not
grown by ``min_progress_m`` for ``stuck_after_s``:

1. ``wait``: stop. When the rover was blocked (nothing admissible) it drives on as soon as an
   admissible trajectory keeps ``restart_gap_m`` from every track; when only moving obstacles
   block it (the DWA without tracks finds a way) it yields for up to ``yield_patience_s``,
   since a replan cannot help against them; otherwise the ladder goes on after ``wait_s``.
2. ``rotate``: turn in place toward the carrot, only while rotating in place is admissible
   (dynamic obstacles included), for at most ``rotate_s``. A car cannot: its step is
   ``three_point``, a reverse-and-turn then alternating forward and reverse legs at full lock
   (each leg turns the nose toward the carrot), each leg only while admissible and for at most
   ``turn_leg_m``, until the heading is within ``turn_done_rad`` of the carrot, no leg is
   admissible any more, or ``turn_s`` ran out. Without reverse (``v_min = 0``) only forward legs.
   The same turn runs, outside the ladder, for a car whose goal (or path ahead) lies inside its
   turning circle; for the goal it aims at the goal, and ends facing it with the goal out of the
   circle. Then, where the straight line to the goal is clear of the map's obstacles, the car
   drives that line instead of the path's remainder (which can loop round the goal).
3. ``backup``: reverse straight for ``backup_m`` if reversing is allowed and admissible.
4. ``replan``: the command asks the caller for a new global plan from where the rover is.

After ``max_replans`` replans for one goal, the first of them at least ``giveup_s`` ago, the
controller gives up (state ``failed``) with the reason, and commands a stop until it gets a new
path. The budget starts over whenever the rover gets ``replan_reset_m`` nearer the goal than it
was at the budget's first replan (stuck is what it is for, not a long way with stops on it).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from rovernav.control.dwa import (DWAConfig, DWAResult, RobotLimits, RobotState, _path_clearance, crowd_step, dwa_step,
                                  arc_step, demand_speed, evaluate_kept, evaluate_samples, position_sigma, ramp_rollout, ramp_step,
                                  sample_trajectory, separation_speed, window_samples, _lone_rules)
from rovernav.control import _local_kernel as _lk
from rovernav.control.follow import FollowState, PathFollower, line_clear, round_corners
from rovernav.geometry import wrap_angle
from rovernav.maps.grid import OccupancyGrid
from rovernav.planning.hybrid import DrivePath, HybridConfig, hybrid_astar, with_discs

STOP_ROOM_M = 0.05        # m: a car's stop that comes closer to a wall tries other curvatures
STOP_STEER_SPEED = 0.05   # m/s: a car's stop from above this steers (LocalController._stop_steer)
STATES = ("idle", "driving", "maneuver", "wait", "rotate", "three_point", "backup", "replan", "arrived", "failed")
RECOVERY_STATES = ("wait", "rotate", "three_point", "backup", "replan", "failed")


@dataclass(frozen=True)
class RecoveryConfig:
    # a car's stop while it rolls steers its coast (_stop_steer). Off: on the real firmware the
    # car's wall drive failed with it in 1 of 2 runs (CI), where the last landed round passed
    stop_steer: bool = False
    # a car's stop while it rolls keeps the arc it is on (the yaw rate it turns at): a stop sent
    # with w = 0 straightened the wheels, and the car coasted straight out of its bend into the
    # wall (the narrow worlds with the firmware's response); the DWA's braking rollouts keep the
    # arc too
    stop_arc: bool = True
    stuck_after_s: float = 6.0
    min_progress_m: float = 0.25
    wait_s: float = 2.0
    rotate_s: float = 4.0
    rotate_w: float = 0.8          # rad/s
    backup_m: float = 0.5
    backup_v: float = 0.15         # m/s, magnitude
    max_replans: int = 5
    # ... and not before giveup_s since the first replan was asked for: a mover standing in the
    # way of a car's turn near the goal made every recovery fail at once, and five replans went
    # by in 5 s (car edge seed 140, which arrives when it keeps trying); a static blockage takes
    # longer than this for its five rounds of recoveries anyway. 0: the count alone
    giveup_s: float = 20.0
    # ... and the budget starts over once the rover is this much nearer the goal (its best
    # remaining distance, kept across replans) than when the budget's first replan was asked
    # for: the budget is for being stuck, not for a long way with stops on it. Without it a
    # crossing of a dense crowd (a few replans between gains of metres) gave up after its fifth
    # replan, at 86 s, while it was still getting on (crowd seed 0; it arrives at 119 s now).
    # 0: the budget holds for the whole goal
    replan_reset_m: float = 2.0
    # the final approach always ends: within approach_radius_m of the goal for approach_s (in all) without
    # reaching the tolerance (a mover parked beside the goal, a rover that cannot reverse
    # creeping around it), the controller stops with "goal blocked" and the closest approach
    approach_radius_m: float = 2.0
    approach_s: float = 45.0
    lookahead_m: float = 1.5
    yield_patience_s: float = 30.0  # how long to wait for moving obstacles before recovering
    # a track that stays within parked_radius_m of one spot for parked_after_s is parked: it is
    # predicted where it stands (a Kalman velocity estimate of a standing target jitters by a few
    # tenths of a m/s, which sweeps its predicted disc across the rover's way), it is not waited
    # for, and a replan goes around it as a static obstacle (see ``parked_discs``)
    parked_after_s: float = 2.0
    parked_radius_m: float = 0.4
    # ... and that, when it is first marked, moved at most parked_still_m over the last
    # parked_still_s (0: no such test). A pacer turning at the end of his beat stays within
    # parked_radius_m of a spot for up to (2 x 0.4 + 0.4) / speed seconds (3 s at 0.4 m/s), and
    # by then he walks back at his pace: on the real skid firmware he was marked parked 1.6 s
    # after his turn, walking at the rover, so the rover stood (a standing track cannot walk
    # into it, so no evasion) and he walked through it (0.64 m deep). Over one second a walker
    # moves speed x 1 s (0.4 m for that one); a standing track's filtered position, with the
    # stub's 5 cm detection noise, moved more than 0.3 m at 1 of 82 onsets in stopgo seeds 0-19
    # and 44 of 183 in two crowd_blind seeds (those are marked later, when it settles; at 0.2 m,
    # 17 and 84, and the crowds lost 3 of 100 seeds)
    parked_still_m: float = 0.3
    parked_still_s: float = 1.0
    parked_check_m: float = 8.0     # how far along the path a parked obstacle triggers a replan
    # a track that walked before it stopped goes on the way it went, as a person waiting in the
    # middle of a crossing does: the stretch it covers in parked_resume_s at its pace before it
    # stopped (at most 1.5 m/s), ahead of it along its heading then, is kept out as the track is
    # (``parked_discs``), while the trail still holds its walk (``patrol_window_s``; one that
    # has stood longer is no longer taken to be crossing). Without it the stub's car passed 1 m
    # in front of a walker who had stopped where he crossed its route, and he walked into it
    # when he went on (stopgo seed 130: the tracker showed his new velocity 0.6 s later, and the
    # car stops with a lag). 0: off
    parked_resume_s: float = 1.5
    # ... only where that way comes within this distance of the rover: farther off he will have
    # gone on by the time the rover is there, and a way kept out far ahead closed the only
    # opening of a narrow world's wall and sent the car round by another (narrow seed 42: 97 s
    # without the rule, the time limit with it kept out anywhere)
    parked_resume_near_m: float = 3.0
    restart_gap_m: float = 0.3     # predicted gap to tracks needed to drive on after a stop
    restart_cycles: int = 1        # ... or, in a crowd, this many admissible periods in a row (3 froze it longer: 11/12 vs 10/12 crowd seeds)
    narrow_clearance_m: float = 0.2   # skid: a path ahead closer than this to obstacles is a passage
    align_rad: float = 0.04           # ... where the rover first turns in place to point along it
    crowd_tracks: int = 4          # a crowd: at least this many tracks within crowd_radius_m
    crowd_radius_m: float = 3.0
    nudge: bool = True             # full DWA mode: shift the path aside for an obstacle predicted on it
    nudge_margin_m: float = 0.5
    nudge_max_m: float = 2.0
    # car (RobotLimits.steering = "car"): the three-point turn instead of rotating in place
    turn_s: float = 30.0
    turn_leg_m: float = 1.2
    turn_v: float = 0.3            # m/s, magnitude of each leg's speed
    turn_done_rad: float = 0.35
    turn_max_legs: int = 8
    car_line_margin_m: float = 0.3  # car: clearance of the line to the carrot beyond the radius
    # car: the global path is made drivable by a Hybrid A* from the rover's pose (see
    # ``drivable``); its pieces before the last cusp are driven as a maneuver (pure pursuit at
    # ``turn_v``, stopping at each cusp); the last piece is followed with the DWA
    hybrid: bool = True
    hybrid_radius_factor: float = 1.15   # planning radius / the car's minimum (steering lag)
    hybrid_margin_m: float = 0.15        # hard clearance of the planned footprint beyond the radius
    # ... where nothing is found with it, these in turn (a passage just wider than the car)
    hybrid_tight_margins_m: tuple = (0.05,)
    maneuver_lookahead_m: float = 0.6
    maneuver_horizon_s: float = 1.0      # admissibility horizon of a maneuver command
    # with ``pursuit_stop_horizon``, a car's pursuit command is checked against the map over the
    # time it takes to stop (the stop lag + |v| / dec_v) plus ``pursuit_stop_slack_s``, and over
    # ``pursuit_min_arc_m`` of its arc at least, not over the DWA's whole horizon (the tracks:
    # over all of it). On the real firmware it removes the depot drive's turn into the wrong
    # aisle (at 1 m/s every 3 s arc met a post or a shelf, the DWA took over and turned the car
    # away: 10 of 36 runs, 0 of 14 with it); in the firmware-like suite it cost 5 of 6 families
    # (stopgo's contacts while moving 4 -> 10, narrow's static ones 2 -> 4). Off until that is
    # understood (README, "The car's turn into the wrong aisle")
    pursuit_stop_horizon: bool = False
    pursuit_stop_slack_s: float = 0.3
    pursuit_min_arc_m: float = 1.5
    cusp_tolerance_m: float = 0.15
    presteer_s: float = 0.8              # at a cusp before a forward piece: steer while standing
    maneuver_deviation_m: float = 0.6    # cross-track error that makes a maneuver replan
    # the line to the carrot and a nudged path keep at least these beyond the radius, whatever
    # the collision grid's cell size (they were tuned as half a cell and a cell of 0.25 m maps)
    line_margin_m: float = 0.125
    nudge_clearance_m: float = 0.25
    evade: bool = True             # full DWA mode: step out of a track's way rather than stand in it
    # a mover that keeps coming back to the way (a person pacing, a cart shuttling: tracked for
    # patrol_min_s, walked patrol_min_walk_m or more within patrol_extent_m of one spot, and near
    # the rover now): after patrol_after_s without progress toward the goal (restarts and replans
    # do not count) while the rover is stuck or recovering, a replan goes around where it walks
    # (its trail of the last patrol_window_s as static discs; as for parked ones, a plan that
    # finds no way around them ignores them). Without it the firmware car yielded for 80 s beside
    # a walker pacing a 2.5 m line across its path, every restart between his turns cut short
    # when he came back (0: off)
    patrol_after_s: float = 12.0
    patrol_window_s: float = 30.0
    patrol_min_s: float = 10.0
    patrol_min_walk_m: float = 2.0
    patrol_extent_m: float = 3.0

    def __post_init__(self) -> None:
        for k in ("stuck_after_s", "min_progress_m", "wait_s", "rotate_s", "rotate_w", "backup_m",
                  "backup_v", "lookahead_m", "patrol_window_s", "patrol_min_s", "patrol_min_walk_m",
                  "patrol_extent_m", "parked_resume_near_m", "parked_still_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be > 0, got {v}")
        if self.max_replans < 0:
            raise ValueError("max_replans must be >= 0")
        for k in ("giveup_s", "patrol_after_s", "parked_resume_s", "replan_reset_m", "parked_still_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be finite and >= 0, got {v}")


@dataclass
class Command:
    v: float
    w: float
    state: str
    reason: str
    follow: FollowState | None = None
    dwa: DWAResult | None = None
    replan: bool = False
    events: list = field(default_factory=list)   # (t, state, reason) transitions in this step


class LocalController:
    def __init__(self, limits: RobotLimits, dwa: DWAConfig = DWAConfig(),
                 recovery: RecoveryConfig = RecoveryConfig()) -> None:
        self.limits = limits
        self.dwa = dwa
        self.rc = recovery
        self.follower: PathFollower | None = None
        self.state = "idle"
        self.reason = "no path"
        self.replans = 0
        self._first_replan_t: float | None = None    # when the first replan of the budget was asked for
        self._budget_from = math.inf          # ... and the rover's least path length to the goal then
        self.history: list[tuple[float, str, str]] = []
        self._since = 0.0
        self._best_remaining = math.inf
        self._best_t = 0.0
        self._backup_from: tuple[float, float] | None = None
        self._stuck_why = ""
        self._stuck_kind = ""
        self._turn_to_goal = False            # a goal turn (stuck kind "goal_turn") is for the goal itself
        self._wait_start = 0.0
        self.nudge_m = 0.0
        self._sides: dict = {}      # track id -> passing side (+1 left, -1 right), kept while it lasts
        self._nudged: list = [None]  # the track that set the last nudge (see ``nudge``)
        self._anchors: dict = {}    # track id -> (t, x, y): where and since when it stands
        self._recent: dict = {}     # track id -> deque [(t, x, y)] over the last parked_still_s (the still test)
        self.parked: np.ndarray = np.zeros(0, bool)     # per track of the last step
        self._parked_ids: set = set()                   # ... the ids parked in it
        self._parked_discs = np.zeros((0, 3))
        self._resume: dict = {}              # parked track id -> its way ahead as (x, y, radius) discs
        self._replanned_for: set = set()     # parked track ids a replan already went around
        self._trails: dict = {}              # track id -> [(t, x, y, radius)], every 0.5 s over patrol_window_s
        self._patrolled: set = set()         # track ids a replan went around as patrollers
        self._progress_t = 0.0               # when the rover last got nearer the goal (restarts and replans do not count)
        self._progress_best = math.inf       # ... its least path length to the goal since the goal was set
        self._leg = 0                        # three-point turn: +1 forward, -1 reverse
        self._leg_from: tuple[float, float] = (0.0, 0.0)
        self._legs = 0
        self._turns_done = 0                 # three-point turns since the last real progress
        self._faced_at: tuple[float, float] | None = None   # where a turn toward the path last ended facing it
        self.drive: DrivePath | None = None  # car: the drivable path being followed
        self.segments: list = []             # its pieces between cusps: (points, direction)
        self._seg = 0
        self._presteer: tuple[float, bool] | None = None
        # near the goal: (seconds spent within approach_radius_m, when last seen there or None
        # while out, closest distance)
        self._approach: tuple[float, float | None, float] | None = None
        self.path = np.zeros((0, 2))
        self.sharp_corners = 0
        self._ok_run = 0
        self._target = None                  # the DWA's crowd decision of the last period (its target)
        self._sent = (0.0, 0.0)              # the last command (v, w)
        self._stop_kappa = None              # a car's stop: the curvature it keeps (stop_arc)

    @property
    def lookahead_m(self) -> float:
        """The carrot must lie beyond the end of the fastest rollout: a carrot closer than the
        horizon's reach makes the heading critic prefer trajectories that stop short of it (the
        rover crawls or halts at corners)."""
        return max(self.rc.lookahead_m, self.limits.v_max * self.dwa.horizon_s + 0.5)

    # -- path management --------------------------------------------------------------------
    def drivable(self, path_xy: np.ndarray, pose, grid: OccupancyGrid, keep_out=None) -> DrivePath | None:
        """Car only: a Hybrid A* path from ``pose`` (x, y, yaw) to the end of ``path_xy`` on the
        collision grid (pure; the service runs it off its event loop). None for a skid-steer
        rover, or when the search finds nothing (the caller then follows the polyline with its
        corners rounded).

        ``keep_out``: the parked tracks (:meth:`parked_discs`) are obstacles of the search too,
        at their own size and uncertainty (the parked radius, a margin for the route, left
        out), each shrunk where it would take the goal's room: without them the search drove
        the car straight up to a mover parked beside the goal, where the local planner then
        stood, unable to turn away without the reverse leg the search never planned.

        Where the search finds nothing with ``hybrid_margin_m``, it is tried once more with
        each of ``hybrid_tight_margins_m`` in turn: a passage just wider than the car has no room
        for the full margin, and the corner-rounded polyline it fell back to left the car wedged
        at an angle in the passage's mouth (narrow seed 8: 0.05 m found it). Not 0 m: a path with
        no margin leaves a lagging car nothing (with the ladder going to 0 m a busy CI run's
        firmware car touched a shelf once; the cause was not established)."""
        if not (self.limits.is_car and self.rc.hybrid) or pose is None or grid is None:
            return None
        goal = np.asarray(path_xy, float).reshape(-1, 2)[-1]
        margins = [self.rc.hybrid_margin_m] + [m for m in self.rc.hybrid_tight_margins_m if m < self.rc.hybrid_margin_m]
        for margin in margins:
            df = grid.distance_field
            clearance = self.limits.radius + margin
            if keep_out is not None and len(keep_out):
                discs = np.array(keep_out, float).reshape(-1, 3)
                discs[:, 2] = np.minimum(discs[:, 2] - self.rc.parked_radius_m,
                                         np.hypot(discs[:, 0] - goal[0], discs[:, 1] - goal[1]) - clearance - 0.05)
                df = with_discs(df, grid.origin, grid.resolution, discs[discs[:, 2] > 0])
            cfg = HybridConfig(turn_radius=self.limits.min_turn_radius * self.rc.hybrid_radius_factor,
                               clearance=clearance, reverse=self.limits.v_min < 0,
                               min_clearance=self.limits.radius - 0.1,
                               goal_tolerance_m=min(0.2, 0.5 * self.dwa.goal_tolerance_m),
                               cell_m=max(0.2, grid.resolution), step_m=max(0.3, 1.5 * grid.resolution))
            drive = hybrid_astar(df, grid.origin, grid.resolution, pose, goal, cfg)
            if drive is not None:
                return drive
        return None

    def set_path(self, path_xy: np.ndarray, t: float, *, replanned: bool = False,
                 grid: OccupancyGrid | None = None, pose=None, drive: DrivePath | None = None) -> None:
        """A new global path. ``replanned``: it answers this controller's replan request, so the
        replan budget keeps counting; otherwise (a new goal) the budget is reset.

        A car drives a path it can drive: ``drive`` (from :meth:`drivable`, computed here from
        ``pose`` when not given), whose pieces between cusps it drives in turn; failing that,
        the polyline with its corners rounded to its turning radius (where the arcs keep the
        footprint off the obstacles of ``grid``): aiming at a corner point it cannot turn at
        would leave it facing a wall."""
        path_xy = np.asarray(path_xy, float).reshape(-1, 2)
        self.sharp_corners = 0
        self.drive = None
        self.segments = []
        self._seg = 0
        self._presteer = None
        if self.limits.is_car:
            if drive is None:
                drive = self.drivable(path_xy, pose, grid)
            if drive is not None:
                self.drive = drive
                self.segments = drive.segments()
                last, d = self.segments[-1]
                if d > 0:
                    # the last piece ends within the search's tolerance: end it on the goal
                    self.segments[-1] = (np.vstack([last, path_xy[-1:]]), d)
                else:
                    self.segments.append((np.vstack([last[-1:], path_xy[-1:]]), 1))
            else:
                kw = {}
                if grid is not None:
                    kw = dict(distance_field=grid.distance_field, origin=grid.origin, resolution=grid.resolution,
                              clearance=self.limits.radius + self.rc.car_line_margin_m + 0.5 * grid.resolution)
                path_xy, self.sharp_corners = round_corners(path_xy, self.limits.min_turn_radius * 1.1, **kw)
        if not replanned:
            self.replans = 0
            self._first_replan_t = None
            self._budget_from = math.inf
            self._approach = None
            self._patrolled.clear()
        self._best_remaining = math.inf
        self._best_t = t
        if not replanned:
            self._progress_t, self._progress_best = t, math.inf
        if self.segments:
            self.path = np.vstack([seg for seg, _ in self.segments])
            self._load_segment(0)
            if len(self.segments) > 1:
                self._go(t, "maneuver", f"{'replanned' if replanned else 'new'} path with "
                                        f"{len(self.segments) - 1} cusp(s): piece 1 {self._dir_name()}")
                return
        else:
            self.path = path_xy
            self.follower = PathFollower(path_xy, self.lookahead_m)
        self._go(t, "driving", "replanned path" if replanned else "new path")

    @property
    def path_clearance(self) -> float | None:
        """For a map update's blocked-path check: the clearance the followed path was planned
        with when it is a car's drivable path (None: the planning map's inflation applies)."""
        if self.drive is None:
            return None
        return self.limits.radius + 0.5 * (self.drive.clearance_m - self.limits.radius)

    @property
    def goal_xy(self) -> tuple[float, float]:
        """The goal of the path (the follower's goal is a cusp while a maneuver runs)."""
        if self.segments:
            p = self.segments[-1][0][-1]
            return float(p[0]), float(p[1])
        return self.follower.goal if self.follower is not None else (math.nan, math.nan)

    def _load_segment(self, i: int) -> None:
        self._seg = i
        pts, _ = self.segments[i]
        last = i == len(self.segments) - 1
        self.follower = PathFollower(pts, self.lookahead_m if last else self.rc.maneuver_lookahead_m)
        self._best_remaining = math.inf

    def _dir_name(self) -> str:
        return "forward" if self.segments[self._seg][1] > 0 else "reverse"

    def fail(self, t: float, reason: str) -> None:
        """The caller could not provide a path (e.g. the replan found none): stop for good."""
        self._go(t, "failed", reason)

    def resume(self, t: float, reason: str) -> None:
        """Drive on after an arrival the rover did not make good: "arrived" is judged on the
        pose the caller gives (latency-predicted in the service), and a rover that came to rest
        short of the tolerance ring goes on along the same path, its approach timer still
        running (so it ends "goal blocked" rather than creeping forever)."""
        if self.state == "arrived":
            self._go(t, "driving", reason)

    def _go(self, t: float, state: str, reason: str, events: list | None = None) -> None:
        if state != self.state or reason != self.reason:
            self.history.append((t, state, reason))
            if events is not None:
                events.append((t, state, reason))
        self.state, self.reason, self._since = state, reason, t

    # -- one control period -----------------------------------------------------------------
    def step(self, t: float, st: RobotState, grid: OccupancyGrid, obstacles=None) -> Command:
        cmd = self._step(t, st, grid, obstacles)
        if self.rc.evade and self.dwa.mode == "full" and abs(cmd.v) < 0.05 and obstacles is not None \
                and len(obstacles.pos) and cmd.state not in ("idle", "arrived", "failed"):
            cmd = self._evade(t, st, grid, obstacles, cmd)
        if self.limits.is_car and cmd.v == 0.0 and cmd.w == 0.0 and abs(st.v) > STOP_STEER_SPEED:
            w = 0.0
            if self.rc.stop_steer:
                w = self._stop_steer(st, grid)
            elif self.rc.stop_arc:
                if self._stop_kappa is None:
                    self._stop_kappa = self._stop_curvature(st, grid)
                w = self._stop_kappa * st.v    # the same curvature as the car slows
            if w != 0.0:
                cmd = replace(cmd, w=w)
        else:
            self._stop_kappa = None
        self._sent = (cmd.v, cmd.w)
        return cmd

    def _stop_curvature(self, st: RobotState, grid: OccupancyGrid) -> float:
        """The curvature a car's stop keeps (``stop_arc``): that of its last motion command (else
        the measured one), unless coasting straight (0) is the clearer stop by a centimetre,
        the clearance taken along each predicted roll (:func:`stop_rollout`): the arc of a bend
        can lead into the wall the bend goes round. Where both come within ``STOP_ROOM_M`` of a
        wall, the measured curvature and full and half lock either way are tried as well, and
        the clearest is kept (the last command can be a straightening one: narrow seed 3 with
        the firmware's response stopped after a (0.35, 0) command in a right bend, and coasted
        straight into the wall at 0.2 m/s)."""
        v0, w0 = self._sent if abs(self._sent[0]) > STOP_STEER_SPEED else (st.v, st.w)
        k_max = 1.0 / self.limits.min_turn_radius if self.limits.min_turn_radius > 0 else math.inf
        kappa = min(max(w0 / v0, -k_max), k_max)
        step = self.dwa.step_s
        arc = _path_clearance(stop_rollout(st, kappa, self.limits, step)[:, :2], grid)
        straight = _path_clearance(stop_rollout(st, None, self.limits, step)[:, :2], grid)
        pick, best = (kappa, arc) if arc + 0.01 >= straight else (0.0, straight)
        if best >= self.limits.radius + STOP_ROOM_M:
            return pick
        others = [st.w / st.v if abs(st.v) > STOP_STEER_SPEED else 0.0]
        if math.isfinite(k_max):
            others += [-k_max, -0.5 * k_max, 0.5 * k_max, k_max]
        for k in others:
            k = min(max(k, -k_max), k_max)
            c = _path_clearance(stop_rollout(st, k, self.limits, step)[:, :2], grid)
            if c > best + 0.01:
                pick, best = k, c
        return pick

    def _stop_steer(self, st: RobotState, grid: OccupancyGrid) -> float:
        """The yaw rate a car stops with while it still rolls: a stop commanded with w = 0
        straightens its wheels, and it rolls its braking distance (with the firmware's lagging
        speed loop half a metre) straight on, out of a bend and into its wall (the narrow
        worlds with the firmware's response). Of the stops (v -> 0 at the limits with the stop
        lag; yaw-rate targets over +-w_max, 0 and the present one), the one whose least static
        clearance (distance field less the radius, every step) is the largest; straight on
        unless another is clearer by a centimetre. A skid-steer rover brakes straight."""
        lim, cfg = self.limits, self.dwa
        n_t = int(round(cfg.horizon_s / cfg.step_s))
        clear = {float(w): _path_clearance(ramp_rollout(st, 0.0, float(w), n_t, cfg.step_s, lim)[:, :2], grid)
                 for w in np.union1d(np.linspace(-lim.w_max, lim.w_max, 9), [0.0, st.w])}
        best_w = max(clear, key=clear.get)
        straight, best = clear[0.0], clear[best_w]
        return best_w if best > straight + 0.01 else 0.0

    def _evade(self, t: float, st: RobotState, grid, obstacles, cmd: Command) -> Command:
        """Evade, don't freeze: a rover about to stand (a stop, a wait, a yield) where a track is
        predicted to walk into it moves out of the way instead: of the dynamic window's samples
        (reversing included where allowed), an admissible one with the largest predicted gap to
        the tracks, up to ``EVADE_GAP_M`` (of those that reach it, the one clearest of the map,
        then the slowest: see :func:`_evasion_pick`); when none is contact-free, the DWA's crowd decision (:func:`crowd_step`:
        never into a track, the latest contact, toward the carrot). Only when standing is itself
        inadmissible (a predicted contact over the horizon, with the rover at rest)."""
        obstacles = self._settle_view(obstacles)
        stand = evaluate_samples(st, np.zeros(1), np.zeros(1), self.goal_xy, grid, self.limits, self.dwa, obstacles)
        if stand.admissible[0]:
            return cmd
        lim, cfg = self.limits, self.dwa
        dt = cfg.control_dt
        v_d = demand_speed(st, lim)
        v_lo = max(lim.v_min, v_d - lim.dec_v * dt)
        v_hi = min(lim.v_max, v_d + lim.acc_v * dt)
        V, W = window_samples(st, lim, replace(cfg, n_v=9, n_w=15), v_lo, v_hi)
        ev_ = evaluate_kept(st, V, W, self.goal_xy, grid, lim, cfg, obstacles)
        if ev_.admissible.any():
            k = _evasion_pick(ev_, V)
            v, w = float(V[k]), float(W[k])
        elif cfg.mode == "full":
            carrot = cmd.follow.carrot if cmd.follow is not None else self.goal_xy
            res = crowd_step(st, carrot, grid, lim, cfg, obstacles, V, W, v_lo, v_hi, lim.v_max)
            if res.reason != "ok":
                return cmd
            v, w = res.v, res.w
        else:
            return cmd
        why = "evading: a track is predicted to walk into the standing rover"
        if self.reason != why:
            self.history.append((t, self.state, why))
            cmd.events.append((t, self.state, why))
            self.reason = why
        return replace(cmd, v=v, w=w, reason=why)

    def _settle_view(self, obstacles):
        """The tracks with the parked ones (as the last ``_settle`` marked them) standing."""
        if not len(self.parked) or len(self.parked) != len(obstacles.pos) or not self.parked.any():
            return obstacles
        vel = obstacles.vel.copy()
        vel[self.parked] = 0.0
        pace = getattr(obstacles, "pace", None)
        if pace is not None:
            pace = pace.copy()
            pace[self.parked] = 0.0
            return replace(obstacles, vel=vel, pace=pace)
        return replace(obstacles, vel=vel)

    def _step(self, t: float, st: RobotState, grid: OccupancyGrid, obstacles=None) -> Command:
        ev: list = []
        obstacles = self._settle(t, obstacles, st)
        if self.follower is None or self.state in ("idle", "failed", "arrived"):
            return Command(0.0, 0.0, self.state, self.reason, events=ev)
        fs = self.follower.update(st.x, st.y)
        gx, gy = self.goal_xy
        d_goal = math.hypot(gx - st.x, gy - st.y)
        if d_goal < self.rc.approach_radius_m and d_goal > self.dwa.goal_tolerance_m:
            # the clock runs while the rover is within approach_radius_m, and stands while it is
            # out (an evasion that took it away): counted from the first entry, a car driven off
            # 2-3.5 m by a walker near the goal on the firmware ended "goal blocked" 1.2 m from
            # it, the walker gone; in and out, it still ends
            spent, last, best = self._approach if self._approach is not None else (0.0, None, d_goal)
            if last is not None:
                spent += t - last
            self._approach = (spent, t, min(best, d_goal))
            if spent > self.rc.approach_s:
                self._go(t, "failed", f"goal blocked: closest approach {min(best, d_goal):.2f} m (tolerance "
                                      f"{self.dwa.goal_tolerance_m:.2f} m) after {self.rc.approach_s:.0f} s within "
                                      f"{self.rc.approach_radius_m:.1f} m of it", ev)
                return Command(0.0, 0.0, "failed", self.reason, fs, None, events=ev)
        elif self._approach is not None and d_goal >= self.rc.approach_radius_m:
            self._approach = (self._approach[0], None, self._approach[2])
        if self.state == "replan" and self.segments:
            # a car's replan was asked for (mid-maneuver): wait for it (the pieces' ends are
            # cusps, not the goal)
            gx, gy = self.goal_xy
            if math.hypot(gx - st.x, gy - st.y) < self.dwa.goal_tolerance_m and abs(st.v) < 0.05:
                self._go(t, "arrived", "within goal tolerance", ev)
                return Command(0.0, 0.0, "arrived", self.reason, fs, None, events=ev)
            return Command(0.0, 0.0, "replan", self.reason, fs, None, replan=True, events=ev)
        if self.state == "maneuver":
            cmd = self._maneuver(t, st, fs, grid, obstacles, ev)
            if cmd is not None:
                return cmd
            fs = self.follower.update(st.x, st.y)
        goal = self.follower.goal
        if fs.remaining_m < self._best_remaining - self.rc.min_progress_m or \
                math.hypot(goal[0] - st.x, goal[1] - st.y) < self.dwa.goal_tolerance_m:
            self._best_remaining = fs.remaining_m
            self._best_t = t
            self._turns_done = 0
        if fs.remaining_m < self._progress_best - self.rc.min_progress_m:
            # (kept across replans: a replan's new path is no progress, a restart neither)
            self._progress_best, self._progress_t = fs.remaining_m, t
            if self.replans and self.rc.replan_reset_m > 0 and \
                    self._progress_best < self._budget_from - self.rc.replan_reset_m:
                self.replans, self._first_replan_t, self._budget_from = 0, None, math.inf
        ahead = self.follower.window(fs.progress_m - 0.5, fs.progress_m + self.lookahead_m + 1.0)
        # a car aims along lines with a margin: one that grazes a wall leads it to a place
        # where it cannot turn away (a skid-steer rover turns in place out of it)
        carrot = visible_carrot(self.follower, fs, (st.x, st.y), grid,
                                self.limits.radius + (self.rc.car_line_margin_m if self.limits.is_car else 0.0)
                                + max(self.rc.line_margin_m - 0.5 * grid.resolution, 0.0),
                                self.lookahead_m)
        self.nudge_m = 0.0
        if self.rc.nudge and self.dwa.mode == "full" and obstacles is not None and len(obstacles.pos) and fs.remaining_m > self.lookahead_m:
            ahead, carrot, self.nudge_m = nudge(ahead, carrot, obstacles, grid, self.limits.radius,
                                                self.dwa.horizon_s + self.dwa.extend_s, self.dwa.sigma_k,
                                                self.rc.nudge_margin_m, self.rc.nudge_max_m, self._sides,
                                                (st.x, st.y), self.rc.nudge_clearance_m, self._nudged)
        if self._faced_at is not None and \
                math.hypot(st.x - self._faced_at[0], st.y - self._faced_at[1]) > 0.5 * self.limits.min_turn_radius:
            self._faced_at = None
        if self.state == "driving" and self.limits.is_car and self.drive is None:
            # a car cannot reach a goal (or a carrot) inside its turning circle, or just behind
            # it, by driving forward: it would orbit it. Turn toward it, three-point style (the
            # path ahead not again until it has driven half a radius from where the last turn
            # ended facing the path: the turn's aim and this carrot differ, and it re-entered the
            # turn every period, logging each)
            for what, target in (("goal", goal), ("path ahead", carrot)):
                if what == "path ahead" and self._faced_at is not None:
                    continue
                if self._goal_needs_turn(st, target):
                    self._leg, self._legs, self._stuck_kind = 0, 0, "goal_turn"
                    self._turn_to_goal = what == "goal"
                    self._go(t, "three_point", f"{what} inside the turning circle: turning toward it", ev)
                    break
        if self.state == "driving":
            who = self._parked_on_path(fs, obstacles)
            if who is not None:
                # an obstacle stopped on the way: plan around it now (as a static one) instead of
                # creeping up to it under the separation limit until the stuck timer fires
                self._replanned_for.add(who)
                self._go(t, "replan", f"path blocked by parked obstacle {who}", ev)
                return Command(0.0, 0.0, "replan", self.reason, fs, None, replan=True, events=ev)
        if self.drive is not None and self.state == "driving":
            res = self._pursuit(st, fs, grid, obstacles, ahead, carrot, goal)
        else:
            res = dwa_step(st, carrot, goal, grid, self.limits, self.dwa, obstacles, ahead, prefer=self._target)
        self._target = res.target
        if res.reason == "arrived":
            self._go(t, "arrived", "within goal tolerance", ev)
            return Command(0.0, 0.0, "arrived", self.reason, fs, res, events=ev)
        if self.state == "driving" and not self.limits.is_car and res.reason == "ok" and abs(res.v) < 0.05 \
                and abs(st.v) < 0.1:
            w_align = self._align(st, fs, grid, obstacles, ahead)
            if w_align is not None:
                return Command(0.0, w_align, "driving", self.reason, fs, res, events=ev)
        stuck = res.reason != "ok" or t - self._best_t > self.rc.stuck_after_s
        self._ok_run = self._ok_run + 1 if res.reason == "ok" else 0
        if self.rc.patrol_after_s > 0 and (stuck or self.state != "driving") and \
                t - self._progress_t >= self.rc.patrol_after_s:
            # movers keep the rover from getting on (restarts between them do not count as
            # progress): one that paces about one spot keeps coming back, so plan around where
            # it walks (a replan without such a mover cannot help, and waiting for it is endless)
            who = [i for i in self._patrollers(st) if i not in self._patrolled]
            if who:
                self._patrolled.update(who)
                self._progress_t = t
                return self._request_replan(
                    t, f"{len(who)} mover(s) pacing on the way, {self.rc.patrol_after_s:.0f} s without progress: "
                       f"planning around where they walk", fs, ev)
        if self.state == "driving":
            if not stuck:
                return Command(res.v, res.w, "driving", self.reason, fs, res, events=ev)
            why = res.reason if res.reason != "ok" else \
                f"no progress for {t - self._best_t:.1f} s"
            self._stuck_why = why
            self._stuck_kind = "blocked" if res.reason != "ok" else "no_progress"
            self._wait_start = t
            self._go(t, "wait", why, ev)
        if self.state in ("wait", "rotate", "three_point", "backup") and res.reason == "ok" and \
                self._stuck_kind == "blocked" and (res.gap_m >= self.rc.restart_gap_m or (
                    self._ok_run >= self.rc.restart_cycles and self._in_crowd(st, obstacles))):
            # blocked, now free again. Restarting from a stop needs a margin to the tracks, or
            # the way free for restart_cycles periods in a row, so that one admissible sample
            # between two inadmissible cycles does not make the rover twitch into a contact (in a
            # crowd the predicted gap to some track is always small: the margin alone froze it)
            self._best_t = t
            self._go(t, "driving", "way clear again", ev)
            return Command(res.v, res.w, "driving", self.reason, fs, res, events=ev)
        if self.state == "wait":
            if self._stuck_kind == "blocked" and self._moving_near(st, obstacles) and \
                    t - self._wait_start < self.rc.yield_patience_s and \
                    dwa_step(st, carrot, goal, grid, self.limits, self.dwa, None, ahead).reason == "ok":
                # only moving obstacles block the way: yield (a replan cannot help with them)
                self._go(t, "wait", "yielding to moving obstacles", ev)
                return Command(0.0, 0.0, "wait", self.reason, fs, res, events=ev)
            if t - self._since < self.rc.wait_s:
                return Command(0.0, 0.0, "wait", self.reason, fs, res, events=ev)
            if self.drive is not None:
                # a car on a drivable path: a new one from where it stands (with its reversing
                # and cusps) is the turn recovery, planned instead of improvised
                return self._request_replan(t, f"stuck: {self._stuck_why}", fs, ev)
            if self.limits.is_car:
                self._leg, self._legs = 0, 0
                self._go(t, "three_point", "wait did not clear the way: turning toward the path", ev)
            else:
                self._go(t, "rotate", "wait did not clear the way", ev)
        if self.state == "three_point":
            cmd = self._three_point(t, st, fs, grid, obstacles, res, ev)
            if cmd is not None:
                return cmd
            self._backup_from = (st.x, st.y)
        if self.state == "rotate":
            err = wrap_angle(math.atan2(fs.carrot[1] - st.y, fs.carrot[0] - st.x) - st.yaw)
            w = math.copysign(min(self.rc.rotate_w, self.limits.w_max), err)
            if abs(err) > 0.2 and t - self._since < self.rc.rotate_s and self._admissible(st, 0.0, w, grid, obstacles):
                return Command(0.0, w, "rotate", self.reason, fs, res, events=ev)
            self._go(t, "backup", "rotation done" if abs(err) <= 0.2 else "rotation unsafe or timed out", ev)
            self._backup_from = (st.x, st.y)
        if self.state == "backup":
            v = -min(self.rc.backup_v, -self.limits.v_min)
            moved = math.hypot(st.x - self._backup_from[0], st.y - self._backup_from[1])
            if self.limits.v_min < 0 and moved < self.rc.backup_m and \
                    t - self._since < self.rc.backup_m / self.rc.backup_v + 2.0 and \
                    self._admissible(st, v, 0.0, grid, obstacles):
                return Command(v, 0.0, "backup", self.reason, fs, res, events=ev)
            if self._give_up(t, self._stuck_why, ev):
                return Command(0.0, 0.0, "failed", self.reason, fs, res, events=ev)
            self._go(t, "replan", f"recoveries exhausted, {self._count_replan(t)}", ev)
        # state replan: keep asking (stopped) until the caller provides a path via set_path
        return Command(0.0, 0.0, "replan", self.reason, fs, res, replan=True, events=ev)

    def _maneuver(self, t: float, st: RobotState, fs: FollowState, grid, obstacles, ev) -> Command | None:
        """One step of driving a piece of the drivable path that ends at a cusp: pure pursuit
        in the piece's direction at up to ``turn_v``, slowing to stop at the cusp, each command
        only while admissible over ``maneuver_horizon_s`` (tracks included); then the next
        piece. None when the last piece starts (the caller follows it with the DWA)."""
        lim = self.limits
        if self._presteer is not None:
            t_end, final = self._presteer
            if t < t_end and abs(st.v) < 0.05:
                # at the cusp, standing: set the steering for the next piece before moving
                # (a car's servo turns at a standstill; starting with the wheels straight it
                # would drive the lag's distance before it turns)
                kappa = self._pp_kappa(st, fs, self.rc.maneuver_lookahead_m)
                kmax = 1.0 / lim.min_turn_radius
                w = math.copysign(lim.w_max, kappa) if abs(kappa) >= 0.5 * kmax else lim.w_max * kappa / kmax
                return Command(0.0, w, "maneuver", self.reason, fs, None, events=ev)
            self._presteer = None
            if final:
                self._go(t, "driving", f"cusp {self._seg}/{len(self.segments) - 1} reached: following the path forward", ev)
                return None
        pts, d = self.segments[self._seg]
        end = pts[-1]
        tang = pts[-1] - pts[max(len(pts) - 3, 0)]
        tang = tang / max(float(np.hypot(*tang)), 1e-9)
        past = float((np.array([st.x, st.y]) - end) @ tang) >= -0.05 and fs.remaining_m < 0.5
        if fs.remaining_m <= self.rc.cusp_tolerance_m or past:
            if abs(st.v) > 0.05:
                return Command(0.0, 0.0, "maneuver", self.reason, fs, None, events=ev)     # stop at the cusp
            self._load_segment(self._seg + 1)
            self._best_t = t
            n = len(self.segments)
            final = self._seg == n - 1
            if self.segments[self._seg][1] > 0 and self.rc.presteer_s > 0:
                self._presteer = (t + self.rc.presteer_s, final)
            elif final:
                self._go(t, "driving", f"cusp {self._seg}/{n - 1} reached: following the path forward", ev)
                return None
            self._go(t, "maneuver", f"cusp {self._seg}/{n - 1} reached: piece {self._seg + 1} {self._dir_name()}", ev)
            return Command(0.0, 0.0, "maneuver", self.reason, None, None, events=ev)
        if fs.remaining_m < self._best_remaining - 0.5 * self.rc.min_progress_m:
            self._best_remaining = fs.remaining_m
            self._best_t = t
        if fs.cross_track_m > self.rc.maneuver_deviation_m or t - self._best_t > self.rc.stuck_after_s:
            why = (f"{fs.cross_track_m:.2f} m off the maneuver" if fs.cross_track_m > self.rc.maneuver_deviation_m
                   else f"maneuver blocked for {t - self._best_t:.1f} s")
            return self._request_replan(t, why, fs, ev)
        kappa = self._pp_kappa(st, fs, self.rc.maneuver_lookahead_m)
        vmax = lim.v_max if d > 0 else -lim.v_min
        v = d * min(self.rc.turn_v, vmax, max(0.08, math.sqrt(lim.dec_v * max(fs.remaining_m - 0.05, 0.0))))
        w, w_sent = self._steer(v, kappa)
        if d * st.v < -0.05:
            return Command(0.0, 0.0, "maneuver", self.reason, fs, None, events=ev)        # still moving the other way
        # no speed margin to the map (wall_margin_s): the maneuver's footprint was planned with
        # its own (hybrid_margin_m) and it runs at turn_v (with it, 7 narrow car worlds of 200
        # ended "maneuver blocked")
        short = replace(self.dwa, horizon_s=max(self.rc.maneuver_horizon_s, abs(v) / (2 * lim.dec_v) + 0.2))
        w_now = min(max(st.w, -lim.w_limit(v)), lim.w_limit(v)) if abs(st.v) > 0.05 else 0.0
        ev_ = evaluate_samples(st, np.array([v, v]), np.array([w, w_now]), self.follower.goal, grid, lim, short,
                               obstacles, margin=False)
        if not ev_.admissible.all():
            self._go(t, "maneuver", f"piece {self._seg + 1} {self._dir_name()}: waiting, the way is not clear", ev)
            return Command(0.0, 0.0, "maneuver", self.reason, fs, None, events=ev)
        if self.reason.endswith("waiting, the way is not clear"):
            self._go(t, "maneuver", f"piece {self._seg + 1} {self._dir_name()}: way clear again", ev)
        return Command(v, w_sent, "maneuver", self.reason, fs, None, events=ev)

    def _pp_kappa(self, st: RobotState, fs: FollowState, Ld: float) -> float:
        """Pure pursuit: the curvature of the arc tangent to the heading through the path point
        ``Ld`` ahead (the same arc forward and in reverse: w = v * kappa either way)."""
        tx, ty = self.follower.point_at(fs.progress_m + Ld)
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        xb = (tx - st.x) * c + (ty - st.y) * s
        yb = -(tx - st.x) * s + (ty - st.y) * c
        L2 = xb * xb + yb * yb
        return 2.0 * yb / L2 if L2 > 1e-6 else 0.0

    def _steer(self, v: float, kappa: float) -> tuple[float, float]:
        """Car: the yaw rate of curvature ``kappa`` at speed v, clipped to the turning radius
        (what the admissibility check rolls out), and the yaw rate to send. Near full lock the
        demand sent saturates at w_max: ArduPilot's car maps a yaw-rate demand to steering
        mostly by feed-forward, unscaled below 1 m/s, so demanding exactly |v| / R_min at a
        walking pace gives a fraction of the lock (on the firmware: 0.21 rad/s for 0.4 at
        0.5 m/s); a saturating demand gives full lock, never more (the steering is limited)."""
        lim = self.limits
        kmax = 1.0 / lim.min_turn_radius
        k = min(max(kappa, -kmax), kmax)
        w = v * k
        if abs(kappa) >= 0.9 * kmax and v != 0.0:
            return w, math.copysign(lim.w_max, w)
        return w, w

    def _pursuit(self, st: RobotState, fs: FollowState, grid, obstacles, ahead, carrot, goal) -> DWAResult:
        """A car on its drivable path: regulated pure pursuit (Nav2's RPP: the arc through the
        point ``Ld`` ahead on the path, ``Ld`` growing with speed; slower in tight curves, near
        the goal and near tracks), within the dynamic window. The command is used only when it
        is admissible over the DWA's horizon (static and predicted tracks, as every DWA sample);
        otherwise the DWA decides (with its dynamic critic it steers around a mover where the
        path does not)."""
        lim, cfg = self.limits, self.dwa
        d_goal = math.hypot(goal[0] - st.x, goal[1] - st.y)
        if d_goal <= cfg.goal_tolerance_m:
            return DWAResult(0.0, 0.0, "arrived", np.array([[st.x, st.y, st.yaw]]))
        Ld = min(max(0.5 + 0.8 * abs(st.v), 0.6), 1.3)
        # the target on the (possibly nudged) path window: ``ahead`` starts 0.5 m behind
        tx, ty = _point_along(ahead, min(fs.progress_m, 0.5) + Ld) if len(ahead) >= 2 else \
            self.follower.point_at(fs.progress_m + Ld)
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        xb = (tx - st.x) * c + (ty - st.y) * s
        yb = -(tx - st.x) * s + (ty - st.y) * c
        L2 = xb * xb + yb * yb
        kappa = 2.0 * yb / L2 if L2 > 1e-6 else 0.0
        # regulated: a third of v_max at full lock, and slower close to obstacles (the lag of
        # a car's steering grows the error in a tight turn with the speed)
        v = lim.v_max * min(1.0, 1.0 / (3.0 * lim.min_turn_radius * max(abs(kappa), 1e-9)))
        col = int((st.x - grid.origin[0]) / grid.resolution)
        row = int((st.y - grid.origin[1]) / grid.resolution)
        if 0 <= row < grid.height and 0 <= col < grid.width:
            room = float(grid.distance_field[row, col]) - lim.radius
            v *= min(max((room - 0.1) / 0.8, 0.35), 1.0)
        v = max(v, min(0.25, lim.v_max))
        if d_goal < cfg.slow_radius_m:
            v = min(v, math.sqrt(lim.dec_v * max(d_goal - 0.5 * cfg.goal_tolerance_m, 0.0)) + 0.05)
        if cfg.mode == "full" and cfg.separation_time_s > 0 and obstacles is not None and len(obstacles.pos):
            v = min(v, separation_speed(st.x, st.y, st.yaw, obstacles, lim, cfg.separation_time_s, directional=False,
                                          reaction_s=cfg.separation_reaction_s, **_lone_rules(st, obstacles, lim, cfg)))
        dt = cfg.control_dt
        v_d = demand_speed(st, lim)       # the demand the window is reached from
        v = min(max(v, v_d - lim.dec_v * dt), v_d + lim.acc_v * dt, lim.v_max)
        v = max(v, 0.0) if st.v >= 0 else v
        # a car's steering lags: for a while it keeps the curvature it has. A command is used
        # only if the arc it asks for and the arc the car is on are both admissible (the car's
        # real path lies between the two); slower first (a slower arc brakes within less), and
        # the DWA only when the path's arc is not admissible at any of these speeds. With
        # ``pursuit_stop_horizon``, against the map an arc is checked over the time the car takes
        # to stop from it (the pursuit re-decides every period, and past the carrot it follows the
        # path, not the arc), and over ``pursuit_min_arc_m`` of it at least (so that it does not
        # lead into a corner)
        stop_lag = max(lim.stop_lag_s, lim.separation_lag_s)
        for f in (1.0, 0.6, 0.35):
            vf = max(v * f, min(0.08, v)) if f < 1.0 else v
            if f < 1.0 and vf < v_d - lim.dec_v * dt - 1e-9:
                break                                       # cannot slow down that much now
            w, w_sent = self._steer(vf, kappa)
            w_now = min(max(st.w, -lim.w_limit(vf)), lim.w_limit(vf)) if abs(st.v) > 0.05 else 0.0
            h_map = max(self.rc.maneuver_horizon_s, stop_lag + abs(vf) / lim.dec_v + self.rc.pursuit_stop_slack_s,
                        self.rc.pursuit_min_arc_m / max(abs(vf), 1e-3)) if self.rc.pursuit_stop_horizon else None
            ev_ = evaluate_samples(st, np.array([vf, vf]), np.array([w, w_now]), goal, grid, lim, cfg, obstacles,
                                   static_horizon_s=h_map)
            if ev_.admissible.all() and vf > 0.0:
                traj = sample_trajectory(st, vf, w, ev_.n_t, cfg.step_s, lim)
                return DWAResult(vf, w_sent, "ok", traj, {}, 1, 1,
                                 float(ev_.dynamic[0]) if cfg.mode == "full" else math.inf)
        return dwa_step(st, carrot, goal, grid, lim, cfg, obstacles, ahead)

    def _give_up(self, t: float, why: str, ev) -> bool:
        """The replan budget is spent: ``max_replans`` replans, the first ``giveup_s`` ago or
        more. Then the controller fails with the reason (and the caller stops the rover)."""
        if self._first_replan_t is None:
            self._first_replan_t = t        # the budget's time runs from the first request
            self._budget_from = self._progress_best
        if self.replans < self.rc.max_replans or t - self._first_replan_t < self.rc.giveup_s:
            return False
        self._go(t, "failed", f"gave up after {self.replans} replans in {t - self._first_replan_t:.0f} s; "
                              f"stuck because: {why}", ev)
        return True

    def _count_replan(self, t: float) -> str:
        """Count one more replan (after :meth:`_give_up` said no); its label for the state's
        reason."""
        self.replans += 1
        if self.replans <= self.rc.max_replans:
            return f"replan {self.replans}/{self.rc.max_replans}"
        return (f"replan {self.replans} (budget of {self.rc.max_replans} spent; "
                f"{self.rc.giveup_s - (t - self._first_replan_t):.0f} s left before giving up)")

    def _request_replan(self, t: float, why: str, fs, ev) -> Command:
        if self._give_up(t, why, ev):
            return Command(0.0, 0.0, "failed", self.reason, fs, None, events=ev)
        self._stuck_why = why
        self._go(t, "replan", f"{why}: {self._count_replan(t)}", ev)
        return Command(0.0, 0.0, "replan", self.reason, fs, None, replan=True, events=ev)

    def _goal_needs_turn(self, st: RobotState, goal) -> bool:
        """Car only: the goal (beyond the tolerance) lies inside one of the two circles the car
        drives at full lock, or close behind it, so no forward arc reaches it."""
        R = self.limits.min_turn_radius
        d = math.hypot(goal[0] - st.x, goal[1] - st.y)
        if d <= self.dwa.goal_tolerance_m or d > 3.0 * R:
            return False
        nx, ny = -math.sin(st.yaw), math.cos(st.yaw)
        inside = min(math.hypot(goal[0] - (st.x + s * R * nx), goal[1] - (st.y + s * R * ny)) for s in (1.0, -1.0))
        behind = abs(wrap_angle(math.atan2(goal[1] - st.y, goal[0] - st.x) - st.yaw)) > 1.75 and d < 2.0 * R
        return inside < R - 0.5 * self.dwa.goal_tolerance_m or behind

    def _three_point(self, t: float, st: RobotState, fs: FollowState, grid, obstacles, res, ev) -> Command | None:
        """One step of a car's turn toward the path (see the module docstring); None when the
        turn is over (the state has moved on to ``backup``, with the reason). The target is the
        path two turning radii ahead of the rover's projection, not the far carrot: a car stuck
        beside its path (it could not turn onto it in time) faces the carrot already, and must
        reverse and turn to get back onto the path."""
        goal_turn = self._stuck_kind == "goal_turn" and self._turn_to_goal
        # a turn for the goal aims at the goal: near its end a path can hook round it (a path
        # planned for a disc, approaching the goal from its far side), and a car facing the
        # hook's next leg still had the goal inside its circle (it re-entered the turn every
        # period and crept round the goal until the approach rule ended the run)
        aim = self.follower.goal if goal_turn else \
            self.follower.point_at(fs.progress_m + 2.0 * self.limits.min_turn_radius)
        err = wrap_angle(math.atan2(aim[1] - st.y, aim[0] - st.x) - st.yaw)
        lim = self.limits
        why = None
        if abs(err) <= self.rc.turn_done_rad and not (goal_turn and self._goal_needs_turn(st, aim)):
            why = "facing the goal" if goal_turn else "facing the path"
        elif t - self._since > self.rc.turn_s:
            why = f"three-point turn took longer than {self.rc.turn_s:.0f} s"
        elif self._legs > self.rc.turn_max_legs:
            why = f"three-point turn: {self.rc.turn_max_legs} legs without facing the path"
        if why is None:
            def leg_cmd(d: int) -> tuple[float, float]:
                v = d * min(self.rc.turn_v, lim.v_max if d > 0 else -lim.v_min)
                return v, math.copysign(lim.w_limit(v), err)
            dirs = [d for d in (-1, 1) if d > 0 or lim.v_min < 0]
            moved = math.hypot(st.x - self._leg_from[0], st.y - self._leg_from[1])
            def room(d: int) -> bool:
                # the full-lock arc and the straight line: a car's steering lags and falls
                # short at low speed, so its real path lies between the two
                v, w = leg_cmd(d)
                return self._admissible(st, v, w, grid, obstacles) and self._admissible(st, v, 0.0, grid, obstacles)

            if self._leg != 0 and moved < self.rc.turn_leg_m and room(self._leg):
                v, w = leg_cmd(self._leg)
                return Command(v, math.copysign(lim.w_max, w), "three_point", self.reason, fs, res, events=ev)
            # a new leg: the other direction first (the first leg reverses where it may), then
            # the same one again if only that one has room
            order = [d for d in ([-self._leg, self._leg] if self._leg else dirs) if d in dirs]
            for d in order:
                if abs(st.v) > 0.05 and d * st.v < 0:
                    return Command(0.0, 0.0, "three_point", self.reason, fs, res, events=ev)   # stop first
                if room(d):
                    self._leg, self._leg_from = d, (st.x, st.y)
                    self._legs += 1
                    self._go(t, "three_point", f"three-point turn: leg {self._legs} "
                                                f"{'forward' if d > 0 else 'reverse'}", ev)
                    v, w = leg_cmd(d)      # checked at full lock, sent as a saturating demand (see _steer)
                    return Command(v, math.copysign(lim.w_max, w), "three_point", self.reason, fs, res, events=ev)
            why = "no room for a turning leg"
        self._leg = 0
        if why in ("facing the path", "facing the goal") and (self._turns_done < 2 or self._stuck_kind == "goal_turn"):
            # the turn did its job: drive on (the stuck timer starts again); a third stuck
            # round in a row goes on down the ladder instead
            self._turns_done += self._stuck_kind != "goal_turn"
            self._best_t = t
            self._faced_at = (st.x, st.y)
            if goal_turn and self._straight_clear(st, aim, grid):
                # facing a goal inside reach: drive straight at it. The path's remainder can loop
                # round the goal (a corner rounded into a circle for a car, a hook planned for
                # a disc): following it turned the car away, the goal fell inside its circle
                # again, and it turned back, a cycle of 3 s until the approach rule ended it
                self.path = np.array([[st.x, st.y], [float(aim[0]), float(aim[1])]])
                self.follower = PathFollower(self.path, self.lookahead_m)
                fs = self.follower.update(st.x, st.y)
                why = "facing the goal: straight to it"
            self._go(t, "driving", why, ev)
            res = dwa_step(st, fs.carrot, self.follower.goal, grid, self.limits, self.dwa, obstacles,
                           self.follower.window(fs.progress_m - 0.5, fs.progress_m + self.lookahead_m + 1.0))
            return Command(res.v, res.w, "driving", self.reason, fs, res, events=ev)
        if self._stuck_kind == "goal_turn":
            # a turn entered for the goal or the path ahead, not for a stuck rover: the turn's
            # failure is why the recoveries go on (a give-up said "stuck because: " and nothing)
            self._stuck_why = f"three-point turn: {why}"
        self._go(t, "backup", why, ev)
        return None

    def _straight_clear(self, st: RobotState, xy, grid) -> bool:
        """The straight line from the rover to ``xy`` keeps the footprint, with a car's line
        margin, off the static obstacles of ``grid`` (the map's edge counts as one)."""
        if grid is None:
            return False
        return line_clear((st.x, st.y), xy, grid.distance_field, grid.origin, grid.resolution,
                          self.limits.radius + self.rc.car_line_margin_m + 0.5 * grid.resolution)

    def _settle(self, t: float, obstacles, st: RobotState):
        """Mark parked tracks (and predict them standing); forget anchors of vanished tracks;
        keep each track's trail (for :meth:`_patrollers`)."""
        self._trail(t, obstacles)
        if obstacles is None or not len(obstacles.pos):
            self._anchors.clear()
            self._recent.clear()
            self._parked_ids = set()
            self.parked = np.zeros(0, bool)
            self._parked_discs = np.zeros((0, 3))
            self._resume = {}
            return obstacles
        parked = np.zeros(len(obstacles.pos), bool)
        anchors, recent = {}, {}
        keep = t - self.rc.parked_still_s
        for k, (i, (px, py)) in enumerate(zip(obstacles.ids.tolist(), obstacles.pos.tolist())):
            a = self._anchors.get(i)
            if a is None or math.hypot(px - a[1], py - a[2]) > self.rc.parked_radius_m:
                a = (t, px, py)
            anchors[i] = a
            r = self._recent.get(i) or deque()
            r.append((t, px, py))
            while len(r) > 1 and r[1][0] <= keep:
                r.popleft()
            recent[i] = r
            parked[k] = t - a[0] >= self.rc.parked_after_s and (
                i in self._parked_ids or self.rc.parked_still_m <= 0
                or math.hypot(px - r[0][1], py - r[0][2]) <= self.rc.parked_still_m)
        self._anchors, self._recent = anchors, recent
        self._parked_ids = {i for i, p in zip(obstacles.ids.tolist(), parked) if p}
        self.parked = parked
        sel = parked
        sig = position_sigma(obstacles.pos_cov[sel]) if sel.any() else np.zeros(0)
        self._parked_discs = np.column_stack([obstacles.pos[sel], obstacles.radius[sel] + self.dwa.sigma_k * sig
                                              + self.rc.parked_radius_m])
        self._resume = {}
        if self.rc.parked_resume_s > 0 and sel.any():
            for k, disc in zip(np.flatnonzero(sel), self._parked_discs):
                i = int(obstacles.ids[k])
                way = self._way_ahead(i, self._anchors[i], disc)
                if way is not None and np.hypot(way[:, 0] - st.x, way[:, 1] - st.y).min() \
                        <= self.rc.parked_resume_near_m + way[0, 2]:
                    self._resume[i] = way
        return self._settle_view(obstacles)

    def _way_ahead(self, i: int, anchor, disc) -> np.ndarray | None:
        """(2, 3) discs along the way a parked track went before it stopped (its trail over the
        3 s before its anchor: 0.5 m or more in 0.5 s or more), ``parked_resume_s`` at that pace
        ahead of it, at the parked disc's radius; None where it did not walk."""
        t0, ax, ay = anchor
        pre = [p for p in self._trails.get(i, ()) if t0 - 3.0 <= p[0] <= t0]
        if not pre:
            return None
        dx, dy, dt = ax - pre[0][1], ay - pre[0][2], t0 - pre[0][0]
        dist = math.hypot(dx, dy)
        if dist < 0.5 or dt < 0.5:
            return None
        reach = min(dist / dt, 1.5) * self.rc.parked_resume_s
        ux, uy = dx / dist, dy / dist
        return np.array([(disc[0] + ux * f * reach, disc[1] + uy * f * reach, disc[2]) for f in (0.5, 1.0)])

    def parked_discs(self) -> np.ndarray:
        """The parked tracks of the last step as (x, y, radius) discs, for a replan to go around
        them as static obstacles (radius + 2 sigma + the parked radius), the way ahead of those that
        walked before they stopped (``parked_resume_s``), and the trails of the
        patrollers a replan went around (every 0.5 m, radius + the parked radius: the car's
        Hybrid A* takes the parked radius off again)."""
        live = [i for i in self._patrolled if i in self._trails]
        if not live and not self._resume:
            return self._parked_discs
        return np.vstack([self._parked_discs] + list(self._resume.values())
                         + [_trail_discs(self._trails[i], self.rc.parked_radius_m) for i in live])

    def _trail(self, t: float, obstacles) -> None:
        if self.rc.patrol_after_s <= 0 and self.rc.parked_resume_s <= 0:
            return
        keep = t - self.rc.patrol_window_s
        seen = set()
        if obstacles is not None and len(obstacles.pos):
            for i, (px, py), r in zip(obstacles.ids.tolist(), obstacles.pos.tolist(), np.asarray(obstacles.radius).tolist()):
                seen.add(i)
                tr = self._trails.setdefault(i, [])
                if not tr or t - tr[-1][0] >= 0.5:
                    tr.append((t, px, py, r))
                while tr and tr[0][0] < keep:
                    tr.pop(0)
        for i in [i for i in self._trails if i not in seen]:
            del self._trails[i]
        if self._patrolled:
            self._patrolled &= self._trails.keys()

    def _patrollers(self, st: RobotState) -> list:
        """Ids of tracks that pace about one spot near the rover: tracked for patrol_min_s or
        more over the window, walked patrol_min_walk_m or more, every trail point within
        patrol_extent_m of the trail's centre, and a point within patrol_extent_m plus the
        horizon's reach of the rover."""
        rc = self.rc
        reach = rc.patrol_extent_m + self.limits.v_max * self.dwa.horizon_s
        out = []
        for i, tr in self._trails.items():
            if len(tr) < 3 or tr[-1][0] - tr[0][0] < rc.patrol_min_s:
                continue
            xy = np.array([(x, y) for _, x, y, _ in tr])
            walked = float(np.hypot(*np.diff(xy, axis=0).T).sum())
            c = xy.mean(axis=0)
            if walked >= rc.patrol_min_walk_m and np.hypot(*(xy - c).T).max() <= rc.patrol_extent_m and \
                    np.hypot(xy[:, 0] - st.x, xy[:, 1] - st.y).min() <= reach:
                out.append(i)
        return out

    def _parked_on_path(self, fs: FollowState, obstacles) -> int | None:
        """Id of a parked track (not replanned for yet) whose disc touches the path within the
        next ``parked_check_m``, else None."""
        if obstacles is None or not self.parked.any():
            return None
        pts = self.follower.window(fs.progress_m, fs.progress_m + self.rc.parked_check_m)
        if len(pts) < 2:
            return None
        samples = _resample(pts, 0.1)
        for k in np.flatnonzero(self.parked):
            i = int(obstacles.ids[k])
            if i in self._replanned_for:
                continue
            touch = obstacles.radius[k] + self.limits.radius + self.rc.parked_radius_m
            # where it stands, and the way it will go on (``_way_ahead``)
            for x, y in [obstacles.pos[k]] + [d[:2] for d in self._resume.get(i, ())]:
                if np.hypot(samples[:, 0] - x, samples[:, 1] - y).min() < touch:
                    return i
        return None

    def _align(self, st: RobotState, fs: FollowState, grid, obstacles, ahead) -> float | None:
        """Skid-steer in a passage just wider than the rover, where the DWA stalls: every
        constant arc over its horizon drifts into a side unless the rover already points along
        the passage. The yaw rate that turns it in place toward the path 1 m ahead, when the
        path ahead is that narrow, the heading is off by more than ``align_rad`` and turning in
        place is admissible; None otherwise."""
        if len(ahead) < 2 or _path_clearance(ahead, grid) - self.limits.radius > self.rc.narrow_clearance_m:
            return None
        px, py = self.follower.point_at(fs.progress_m + 1.0)
        err = wrap_angle(math.atan2(py - st.y, px - st.x) - st.yaw)
        if abs(err) <= self.rc.align_rad:
            return None
        w = math.copysign(min(self.rc.rotate_w, self.limits.w_max, max(2.0 * abs(err), 0.2)), err)
        return w if self._admissible(st, 0.0, w, grid, obstacles) else None

    def _in_crowd(self, st: RobotState, obstacles) -> bool:
        if obstacles is None or len(obstacles.pos) < self.rc.crowd_tracks:
            return False
        d = np.hypot(obstacles.pos[:, 0] - st.x, obstacles.pos[:, 1] - st.y)
        return int((d < self.rc.crowd_radius_m).sum()) >= self.rc.crowd_tracks

    def _moving_near(self, st: RobotState, obstacles) -> bool:
        """A track that is not parked, near enough to block the horizon: worth yielding to."""
        if obstacles is None or not len(obstacles.pos) or self.parked.all():
            return False
        mv = ~self.parked
        reach = self.limits.v_max * (self.dwa.horizon_s + self.dwa.extend_s) + 2.0
        d = np.hypot(obstacles.pos[mv, 0] - st.x, obstacles.pos[mv, 1] - st.y)
        s = np.hypot(obstacles.vel[mv, 0], obstacles.vel[mv, 1])
        return bool((d < reach + s * self.dwa.horizon_s).any())

    def _admissible(self, st: RobotState, v: float, w: float, grid, obstacles) -> bool:
        """One recovery command (rotate, back up, a three-point leg: at most turn_v or backup_v)
        held over the horizon. No speed margin to the map (wall_margin_s): these slow legs are
        what gets a rover out of the tight spots where the margin would leave it nothing."""
        ev = evaluate_samples(st, np.array([v]), np.array([w]), self.follower.goal, grid, self.limits,
                              self.dwa, obstacles, margin=False)
        return bool(ev.admissible[0])


STOP_LAG_FLOOR_S = 0.4   # a stop's roll is predicted with at least this lag (the firmware car: 0.39 s)


def stop_rollout(st: RobotState, kappa: float | None, limits: RobotLimits, step: float, n_max: int = 100) -> np.ndarray:
    """(n, 3) poses of a car's stop from ``st`` until it is slower than 0.05 m/s: the demand
    ramps down at dec_v (from :func:`demand_speed`), the speed follows with the stop lag (at
    least ``STOP_LAG_FLOOR_S``).
    The yaw-rate demand ramps (acc_w / dec_w) from ``st.w0`` toward the curvature ``kappa``'s
    (kappa v), or toward 0 without it (the wheels straighten); the yaw rate is the demand
    within the lock at the speed (|v| / R_min): a demand beyond full lock (``st.w_ramp``)
    keeps the lock until it has come back down to it."""
    x, y, yaw, v = st.x, st.y, st.yaw, st.v
    wd = st.w0
    lag_a = step / (max(limits.stop_lag_s, STOP_LAG_FLOOR_S) + step)
    vd = demand_speed(st, limits)
    out = [(x, y, yaw)]
    for _ in range(n_max):
        if abs(v) < 0.05:
            break
        vd = math.copysign(max(abs(vd) - limits.dec_v * step, 0.0), vd)
        v = v + (vd - v) * lag_a
        _, wd = ramp_step(v, wd, v, kappa * v if kappa is not None else 0.0, limits, step)
        lock = abs(v) / limits.min_turn_radius
        w = min(max(wd, -lock), lock)
        x, y, yaw = arc_step(x, y, yaw, v, w, step)
        out.append((x, y, yaw))
    return np.array(out)


def visible_carrot(follower: PathFollower, fs: FollowState, xy, grid: OccupancyGrid, radius: float,
                   lookahead: float) -> tuple[float, float]:
    """The farthest point of the path within ``lookahead`` that the rover can see, i.e. whose
    straight line from the rover keeps the footprint ``radius`` off obstacles. A carrot behind an
    obstacle corner makes the heading critic steer into the corner and stall there.

    Where the path itself passes closer than that (a passage just wider than the rover, which
    the planner's cost allows), the line needs only the clearance the path has on its way to
    the point: otherwise every point beyond the passage is hidden, the carrot sits right in
    front of the rover, and the heading critic prefers standing still to overshooting it."""
    found, cx, cy = _lk.visible_carrot(follower.cum, follower.path, float(follower.length), float(fs.progress_m),
                                       float(lookahead), float(xy[0]), float(xy[1]), grid.distance_field,
                                       float(grid.origin[0]), float(grid.origin[1]), float(grid.resolution),
                                       float(radius + 0.5 * grid.resolution))
    if found:
        return float(cx), float(cy)
    return follower.point_at(fs.progress_m + min(lookahead, 1.0))


def _point_along(poly: np.ndarray, s: float) -> tuple[float, float]:
    """The point at arc length ``s`` along a polyline (clamped to its ends)."""
    seg = np.diff(poly, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    s = min(max(s, 0.0), float(cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    L = cum[i + 1] - cum[i]
    f = 0.0 if L <= 0 else (s - cum[i]) / L
    return float(poly[i, 0] + f * seg[i, 0]), float(poly[i, 1] + f * seg[i, 1])


EVADE_GAP_M = 0.5    # an evasion's predicted gap to the tracks beyond which a larger one is not sought


def _evasion_pick(ev, V: np.ndarray) -> int:
    """The evasion's sample: of the admissible ones, those whose predicted gap to the tracks is
    the largest, counted up to ``EVADE_GAP_M``; of those the clearest of the map (the capped
    static clearance), then the slowest. (The largest gap alone is the fastest flight: the
    firmware car fled a walker at 1 m/s toward the depot's post and brushed it.)"""
    adm = ev.admissible
    gap = np.where(adm, np.minimum(ev.dynamic, EVADE_GAP_M), -np.inf)
    top = adm & (gap >= gap.max() - 1e-6)
    clear = np.where(top, ev.clearance, -np.inf)
    top &= clear >= clear.max() - 1e-6
    return int(np.argmin(np.where(top, np.abs(V), np.inf)))


def _trail_discs(trail, extra: float = 0.0) -> np.ndarray:
    """(x, y, radius + ``extra``) discs along a track's trail [(t, x, y, radius)], one every 0.5 m."""
    out, last = [], None
    for _, x, y, r in trail:
        if last is None or math.hypot(x - last[0], y - last[1]) >= 0.5:
            out.append((x, y, r + extra))
            last = (x, y)
    return np.array(out, float).reshape(-1, 3)


def _resample(poly: np.ndarray, step: float) -> np.ndarray:
    """Points at most ``step`` apart along a polyline, its vertices kept (vectorized: a car's
    drivable path has a vertex every few centimetres)."""
    poly = np.ascontiguousarray(poly, float).reshape(-1, 2)
    if len(poly) < 2:
        return poly[:1].copy()
    return _lk.resample(poly, float(step))


def nudge(path: np.ndarray, carrot, obstacles, grid: OccupancyGrid, robot_r: float, look_s: float,
          sigma_k: float, margin: float, max_shift: float, sides: dict | None = None,
          rover_xy: tuple[float, float] | None = None, clearance: float | None = None,
          chosen: list | None = None):
    """Shift the followed path sideways when a track moving along the path (head-on or ahead of
    the rover, within 45 degrees of the path direction) is predicted, over the next ``look_s``
    seconds at constant velocity, to come within its inflated radius plus ``margin`` of it.
    The side: the one the rover is already on relative to the obstacle, else to the right
    (REP-103: -y in the path's frame). Crossing tracks are left to the DWA's dynamic critic (a
    sideways shift is the wrong answer to them). ``sides`` (track id -> side) keeps the side
    chosen for a track while the track exists, so that noise in a head-on track's lateral
    position cannot make the rover weave. Returns (path, carrot, signed shift in metres; 0 when
    not nudged).

    The shift holds along the track's predicted course (and ``TAPER_HOLD`` x the clearance it
    needs beyond) and tapers back to the path over ``TAPER_M`` metres, so that a wall further
    on does not close a shift that is only needed here. Where the full shift is not free in the
    distance field, a smaller one on the same side that still clears the bare contact distance;
    the other side only with the rover within ``OTHER_SIDE_M`` of the track's line toward the
    chosen one (see :func:`_nudge_candidates`).

    With several tracks along the path the shift is the one the track needing the most asks
    for; ``chosen`` (a one-item list, kept by the caller) holds the track that set the last
    shift, which keeps setting it while it needs one, unless another needs ``NUDGE_SWITCH_M``
    more: two tracks on opposite sides whose needs crossed back and forth made the shift flip
    sides from period to period.

    This is what makes the rover step out of an oncoming obstacle's lane early; the DWA alone
    only sees the horizon, and slowing down pushes a head-on contact past it.
    """
    pts = _resample(path, 0.25)
    seg, nrm = _lk.segments_and_normals(pts)
    sig = position_sigma(obstacles.pos_cov)
    shift = 0.0
    ids = list(getattr(obstacles, "ids", range(len(sig))))
    if sides is not None:
        for k in [k for k in sides if k not in ids]:
            del sides[k]
    P = np.ascontiguousarray(obstacles.pos, float).reshape(-1, 2)      # (the tracker's are column slices)
    Vv = np.ascontiguousarray(obstacles.vel, float).reshape(-1, 2)
    rad = np.asarray(obstacles.radius, float).reshape(-1)
    need_all = rad + robot_r + sigma_k * sig + margin
    D = np.ascontiguousarray(Vv * look_s)                             # (K, 2) predicted course
    # each course's closest approach to the path samples (compiled: all tracks x samples)
    dmin, imin, qx, qy = _lk.closest_on_courses(pts, P, D)
    conflict = dmin < need_all
    along, lateral, side_k, rel = _lk.course_sides(pts, seg, nrm, P, Vv, D, imin, qx, qy, conflict,
                                                   float(rover_xy[0]) if rover_xy is not None else 0.0,
                                                   float(rover_xy[1]) if rover_xy is not None else 0.0,
                                                   rover_xy is not None, float(look_s))
    who = -1
    wants = {}
    for k in np.flatnonzero(along):
        side = float(side_k[k])                # > 0: left; kept per track while it exists
        if sides is not None:
            side = sides.setdefault(ids[k], side)
        want = side * min(max(need_all[k] + side * float(lateral[k]), 0.0), max_shift)
        wants[int(k)] = want
        if abs(want) > abs(shift):
            shift, who = want, int(k)
    if chosen is not None:
        kept = next((k for k in wants if ids[k] == chosen[0]), None)
        if kept is not None and wants[kept] != 0.0 and abs(shift) < abs(wants[kept]) + NUDGE_SWITCH_M:
            shift, who = wants[kept], kept
        chosen[0] = ids[who] if shift != 0.0 else None
    if shift == 0.0:
        return path, carrot, 0.0
    df = grid.distance_field
    need = robot_r + max(grid.resolution, clearance or 0.0)
    profile = _nudge_profile(pts, P[who], D[who], float(need_all[who]))
    other = math.copysign(1.0, shift) * float(rel[who]) <= OTHER_SIDE_M
    for cand in _nudge_candidates(shift, float(lateral[who]), float(need_all[who]), float(rad[who]) + robot_r,
                                  max_shift, other=other):
        shifts = cand * profile
        if _lk.shifted_clear(pts, nrm, shifts, df, float(grid.origin[0]), float(grid.origin[1]),
                             float(grid.resolution), float(need)):
            moved = pts + shifts[:, None] * nrm
            j = int(np.argmin(np.hypot(*(pts - np.asarray(carrot)).T)))
            return moved, (float(moved[j, 0]), float(moved[j, 1])), float(cand)
    return path, carrot, 0.0


NUDGE_SWITCH_M = 0.3   # another track takes over the nudge when it needs this much more shift
# the other side is tried only with the rover at most this far toward the chosen one: a rover
# 0.2-0.37 m to the left of a stopping mover (course_sides' own threshold for a side: 0.3 m) flipped the shift
# between 0.6 m left and 1.3 m right from period to period (stopgo 130, the firmware-like car).
# (Keeping the other side as the track's side once taken fixed that too, but on the real
# firmware it took the car across the pacing walker's line: 3 of 3 runs failed)
OTHER_SIDE_M = 0.15
TAPER_HOLD = 1.0       # the shift holds this many times a track's needed clearance past its course
TAPER_M = 2.0          # ... then tapers back to the path over this length


def _nudge_profile(pts: np.ndarray, p, d, need: float) -> np.ndarray:
    """Per path sample, the fraction of the nudge's shift it takes: 1 up to the farther of the
    samples nearest the track's position and its predicted course's end, and ``TAPER_HOLD``
    ``need`` beyond, then down to 0 over ``TAPER_M`` (a car returns to its path in an S)."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    i_end = max(int(np.argmin(np.hypot(*(pts - p).T))), int(np.argmin(np.hypot(*(pts - (p + d)).T))))
    hold = cum[i_end] + TAPER_HOLD * need
    return np.clip(1.0 - (cum - hold) / TAPER_M, 0.0, 1.0)


def _nudge_candidates(shift: float, lateral: float, need: float, contact: float, max_shift: float,
                      step: float = 0.1, other: bool = True) -> list[float]:
    """The sideways shifts :func:`nudge` tries, in order, for a track whose course passes
    ``lateral`` metres from the path (+ left): on the chosen side (the sign of ``shift``) from
    the full shift down to the least that still clears the bare ``contact`` distance (radius
    plus radius: a smaller shift where the full one is not free, a wall on that side); then,
    with ``other``, the other side's own shifts, which pass the track on its other side. Not
    with the rover clearly on the chosen side: the other one is across the track's course, in
    front of it. (Mirroring the chosen shift put the rover onto the track's course: the
    firmware car beside a walker who comes back along its route, the left side closed by a post
    1 m off, nudged 1-1.7 m right, across the walker's line, and weaved as the shift came and
    went.)"""
    out: list[float] = []
    sgn = math.copysign(1.0, shift)
    sides = [(sgn, abs(shift))]
    if other:
        sides.append((-sgn, min(max(need - sgn * lateral, 0.0), max_shift)))
    for s, full in sides:
        least = contact + s * lateral          # the shift at which the rover just clears the track
        if full <= 0.0 or (s != sgn and least > max_shift):
            continue                           # (the other side only where it clears the track)
        vals, a = [], full
        while a >= max(least, step) - 1e-9:
            vals.append(a)
            a -= step
        if not vals:
            vals = [full]                      # the most there is, short of the contact distance
        elif 0.0 < least < vals[-1] - 1e-6:
            vals.append(least)
        out += [s * v for v in vals]
    return out

"""``rovernav run`` against the real ArduPilot Rover firmware (SITL), judged by the firmware.

For each frame (``car``: ``--model rover``, Ackermann; ``skid``: ``--model rover-skid``): the
firmware starts (:mod:`sitl.ardupilot`), a ground station on SERIAL0 arms it and sets GUIDED as
an operator would, and the service runs as its own process on SERIAL1 with the map of a real
map_server map (Nav2's depot). The map frame is ENU with its origin at the EKF origin (the map's
YAML origin is shifted so that the rover's start is map (0, 0)). An operator sends the drives'
goals over Zenoh one after the other; a perception node that sees nothing publishes empty
detections (otherwise the service rightly limits the speed to ``safety.safe_speed``).

Judged from where the simulated vehicle truly was (the firmware's SIMSTATE, read by the ground
station; its EKF's LOCAL_POSITION_NED where the firmware sends no SIMSTATE): the goal
reached (within the tolerance, the service in ``arrived``), the smallest clearance between the
rover's disc and the map's wall cells (exact squares; below 0 = a wall entered), the time taken
(vehicle seconds from the goal to arrival) and the path length driven.

    rovernav firmware [--steering car,skid] [--speedup 5] [--json]
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from rovernav.demo import ROOT, _wait_port, free_port, stop_processes, write_service_config
from rovernav.geometry import latlon_to_ned, yaw_ned_to_enu

DEPOT = ROOT.parent / "shared" / "maps" / "depot.yaml"
START_IN_DEPOT = (4.0, 8.0)          # depot map coordinates of the EKF origin (the rover's start)
# goals in the map frame (depot coordinates minus START_IN_DEPOT): past the post at depot
# (7.5, 11.5); a turn-around to the south; north around the first shelf column into the aisle
# between the shelves and the row of posts
DRIVES = (("north-east past a post", (8.5, 5.0)),
          ("turn around, south", (8.0, -6.0)),
          ("around the shelves into the aisle", (15.3, -1.0)))
ROBOT_RADIUS = 0.35
CAR_STOP_LAG_S = 0.4                 # the car's stop lag told to the service (limits.stop_lag_s)
SKID_STOP_LAG_S = 0.25               # ... and the skid frame's
TOLERANCE = 0.5
SENSOR_RANGE_M = 8.0
DETECTION_PERIOD_S = 0.1     # the perception node's period, in vehicle time (10 Hz)


@dataclass(frozen=True)
class Walker:
    """A pedestrian for the firmware drives (map frame): from ``a`` to ``b`` and back, over and
    over, at ``speed`` m/s from its drive's goal on; it never gives way. The perception node
    reports it (position and id, no velocity) at 10 Hz of vehicle time while it is within
    SENSOR_RANGE_M."""
    a: tuple
    b: tuple
    speed: float = 0.4
    radius: float = 0.3
    phase_s: float = 0.0               # it has walked this long already when the goal is sent

    def at(self, t: float) -> tuple[float, float]:
        """Where it is ``t`` vehicle seconds after the goal."""
        (ax, ay), (bx, by) = self.a, self.b
        L = math.hypot(bx - ax, by - ay)
        s = ((max(t, 0.0) + self.phase_s) * self.speed) % (2.0 * L)
        f = s / L if s <= L else 2.0 - s / L
        return ax + f * (bx - ax), ay + f * (by - ay)


# the first drive with a person walking ahead of the rover on its route, who turns back (the
# rover starts 1.4 m behind them): the case where a car that coasts to a stop drove into the
# pedestrian in the suite until the separation rule counted its stop
WALKER_DRIVES = ((DRIVES[0][0] + ", a walker ahead turning back", DRIVES[0][1]),)
WALKERS = (Walker((1.2, 0.68), (3.4, 1.92)),)


@dataclass
class Drive:
    frame: str
    name: str
    goal: tuple
    arrived: bool
    final_state: str
    reason: str
    time_s: float | None               # vehicle seconds from the goal to arrival
    path_length_m: float
    min_wall_clearance_m: float        # rover disc to wall squares (< 0: inside a wall)
    final_error_m: float
    plans: int = 0
    fence_violations: int = 0          # positions driven outside an inclusion or inside an exclusion fence
    recoveries: list = field(default_factory=list)
    walker_contacts_moving: int = 0    # the rover drove into a walker (its speed toward them > 0.05 m/s)
    walker_contacts_stopped: int = 0   # a walker walked into the standing (or retreating) rover
    min_walker_gap_m: float | None = None
    # the figures above are judged on the simulator's true positions (SIMSTATE) where the firmware
    # sends them, else on its EKF's (LOCAL_POSITION_NED); this is the EKF's largest distance from
    # the truth over the drive (None: no truth recorded)
    ekf_error_m: float | None = None

    @property
    def ok(self) -> bool:
        return self.arrived and self.min_wall_clearance_m > 0.0 and self.final_error_m <= TOLERANCE + 0.1 \
            and self.walker_contacts_moving == 0


class WallJudge:
    """Exact distance from a point to the nearest occupied cell square of a grid (and the map's
    border): the referee of the firmware drives, independent of the planners' inflation."""

    def __init__(self, grid) -> None:
        from scipy.spatial import cKDTree
        self.grid = grid
        occ = np.argwhere(grid.occupied)
        self.cells = grid.cells_to_world(occ)
        self.tree = cKDTree(self.cells)
        self.half = grid.resolution / 2

    def distance(self, x: float, y: float) -> float:
        x0, x1, y0, y1 = self.grid.extent
        d = min(x - x0, x1 - x, y - y0, y1 - y)
        dc, _ = self.tree.query((x, y))
        c = self.cells[self.tree.query_ball_point((x, y), dc + 2 * self.half)]
        dx = np.maximum(np.abs(c[:, 0] - x) - self.half, 0.0)
        dy = np.maximum(np.abs(c[:, 1] - y) - self.half, 0.0)
        return min(d, float(np.hypot(dx, dy).min()))


def shifted_map(work: Path, src: Path = DEPOT, start=START_IN_DEPOT) -> Path:
    """A copy of the map's YAML whose origin puts ``start`` at map (0, 0)."""
    import yaml
    doc = yaml.safe_load(src.read_text())
    ox, oy = float(doc["origin"][0]), float(doc["origin"][1])
    doc["origin"] = [ox - start[0], oy - start[1], 0.0]
    doc["image"] = str((src.parent / doc["image"]).resolve())
    out = work / f"{src.stem}_ekf_origin.yaml"
    out.write_text(yaml.safe_dump(doc))
    return out


class _Station(threading.Thread):
    """The ground station's one reader thread: keeps SERIAL0 drained, sends GCS heartbeats,
    records LOCAL_POSITION_NED (vehicle time, map-frame x = east, y = north) and, for the record
    beside it, the simulator's true pose (SIMSTATE, relative to ``origin``) with the EKF's yaw
    (ATTITUDE): (vehicle time, true x, true y, true yaw, EKF yaw), ENU, radians."""

    def __init__(self, gcs, origin=None) -> None:
        super().__init__(daemon=True, name="gcs")
        self.gcs = gcs
        self.origin = origin
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.track: list[tuple[float, float, float]] = []
        self.truth: list[tuple[float, float, float, float, float]] = []
        self._ekf_yaw = math.nan
        self.reached: list[int] = []          # MISSION_ITEM_REACHED seen (forwarded by the autopilot)
        self.new = threading.Condition(self.lock)

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_hb:
                self.gcs.heartbeat()
                next_hb = time.monotonic() + 1.0
            msg = self.gcs.recv(["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "ATTITUDE", "SIMSTATE"],
                                timeout=0.5)
            kind = msg.get_type() if msg is not None else None
            if kind == "ATTITUDE":
                self._ekf_yaw = yaw_ned_to_enu(msg.yaw)
            elif kind == "SIMSTATE" and self.origin is not None and self.track:
                north, east = latlon_to_ned(msg.lat / 1e7, msg.lng / 1e7, self.origin)
                with self.lock:
                    self.truth.append((self.track[-1][0], east, north, yaw_ned_to_enu(msg.yaw), self._ekf_yaw))
            elif kind == "MISSION_ITEM_REACHED":
                with self.lock:
                    self.reached.append(int(msg.seq))
            elif kind == "LOCAL_POSITION_NED":
                with self.new:
                    self.track.append((msg.time_boot_ms / 1000.0, msg.y, msg.x))
                    self.new.notify_all()

    def last(self):
        with self.lock:
            return self.track[-1] if self.track else None

    def truth_since(self, t: float):
        with self.lock:
            return [p for p in self.truth if p[0] >= t]

    def since(self, i: int):
        with self.lock:
            return list(self.track[i:])

    def wait_vehicle_time(self, t: float, timeout: float) -> bool:
        """Block until the vehicle's clock passes ``t`` (or ``timeout`` s of wall time)."""
        deadline = time.monotonic() + timeout
        with self.new:
            while not (self.track and self.track[-1][0] >= t):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.new.wait(left)
        return True


def run_frame(frame: str, *, drives=DRIVES, speedup: float = 5.0, workdir: Path | None = None,
              drive_limit_s: float = 150.0, progress=None, plot_dir: Path | None = None,
              vehicle: dict | None = None, fence=(), mission: bool = False, walkers=(),
              limits: dict | None = None, dwa: dict | None = None, state_file: Path | None = None) -> list[Drive]:
    """All drives of one frame in one firmware run; returns one :class:`Drive` per goal.
    ``fence``: ("inclusion" | "exclusion", polygon [(x, y), ...] or circle (x, y, r)) in the map
    frame, uploaded to the firmware by the ground station (mission protocol) before the drives:
    the service must read it from the autopilot and drive around it. ``mission``: the drives'
    goals are uploaded as a mission of NAV_WAYPOINTs instead, and the service is asked (Zenoh
    command) to follow it: each drive is then judged as the service drives to that waypoint.
    ``walkers``: :class:`Walker` s on every drive, their clock starting at its goal, judged
    against the firmware's positions (contacts while the rover moved toward them, and not).
    ``vehicle``, ``limits``, ``dwa``: overrides of those sections of the service config;
    ``state_file``: the service's state.file (kept from run to run: the vehicle's measured stop lag)."""
    import zenoh

    from rovernav.maps import load_map
    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    from sitl.ardupilot import Firmware, GroundStation

    work = Path(workdir or tempfile.mkdtemp(prefix=f"rovernav-firmware-{frame}-"))
    work.mkdir(parents=True, exist_ok=True)
    map_yaml = shifted_map(work)
    judge = WallJudge(load_map(map_yaml))
    zport = free_port()
    fw = Firmware(frame, speedup=speedup)
    svc = session = station = None
    results: list[Drive] = []
    statuses: list[dict] = []
    plans: list[dict] = []
    lock = threading.Lock()
    try:
        fw.start()
        gcs = GroundStation(fw.url(0))
        gcs.stream(32, 20.0)
        gcs.stream(30, 10.0)        # ATTITUDE and SIMSTATE: the EKF's yaw and the true pose, recorded
        gcs.stream(164, 20.0)       # (the judge reads every other sample, as it read the EKF's)
        gcs.arm_guided()
        origin = gcs.ekf_origin()
        if fence:
            gcs.upload_fence(_fence_items(fence, origin))
        if mission:
            gcs.upload_mission([_latlon(x, y, origin) for _, (x, y) in drives])
        station = _Station(gcs, origin)
        station.start()
        car = frame == "car"
        write_service_config(
            work / "service.toml", fw.url(1), zport, map_yaml,
            vehicle={"allow_mode_change": False, "allow_arm": False, "steering": frame, "min_turn_radius_m": 0.9,
                     "response_time_s": 0.4 if car else 0.25, **(vehicle or {})},
            map={"robot_radius_m": ROBOT_RADIUS, "plan_margin_m": 0.3},
            # the car is told its stop lag, 0.4 s (its stop measured at dec_v 1, tests/test_firmware.py),
            # as an operator does on the service's warning: its window and rollouts start from the
            # demand, and it keeps off the walls and out of the depot's wrong aisle (6 of 6 runs,
            # 2 of 2 slow untold); behind the walker it arrives since the nudge and pacing fixes
            # (12 of 12 with the last two rounds' code, 2 of 4 before; README, "Behind the walker, told the lag"). The skid is
            # told its 0.25 s (the stop monitor measures 0.23 s on it): its window too starts from the
            # demand, and it brakes at dec_v. From its measured speed, each period's demand one
            # period's deceleration below a speed that lags the demand by 0.23 s, it braked at a
            # fraction of it (0.12 m/s^2): behind the walker it drove on toward him for 1 s after his turn and
            # he walked into it as it backed aside (0.3-25 cm deep in 7 of 11 idle runs; told, 0 of
            # 12, 0.41-0.64 m clear). ``limits`` / --limits override it (stop_lag_s=0: not told, then
            # limits.unmeasured_stop_lag_s is assumed; with unmeasured_stop_lag_s=0 too: untold)
            # dec_v unset (1.5): the service lowers it to the firmware's ATC_ACCEL_MAX (1 m/s^2), read at link-up
            limits={"v_min": -0.5 if car else -0.3, "v_max": 1.0, "w_max": 1.5,
                    "stop_lag_s": CAR_STOP_LAG_S if car else SKID_STOP_LAG_S, **(limits or {})},
            dwa={"goal_tolerance_m": TOLERANCE, **(dwa or {})},
            **({"state": {"file": str(Path(state_file).resolve())}} if state_file else {}))
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(work / "service.toml")],
                               stdout=open(work / "service.log", "w"), stderr=subprocess.STDOUT, env=env)
        _wait_port(zport, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))

        status_log = open(work / "status.jsonl", "w")
        cmd_log = open(work / "cmd.jsonl", "w")

        def on_status(sample):
            with lock:
                statuses.append(json.loads(sample.payload.to_string()))
                status_log.write(sample.payload.to_string() + "\n")

        def on_cmd(sample):
            with lock:
                cmd_log.write(sample.payload.to_string() + "\n")

        track_log = open(work / "tracks.jsonl", "w")

        def on_tracks(sample):
            with lock:
                track_log.write(sample.payload.to_string() + "\n")

        path_log = open(work / "paths.jsonl", "w")

        def on_path(sample):
            with lock:
                plans.append(json.loads(sample.payload.to_string()))
                path_log.write(sample.payload.to_string() + "\n")

        subs = [session.declare_subscriber("rovernav/rover1/status", on_status),
                session.declare_subscriber("rovernav/rover1/cmd", on_cmd),
                session.declare_subscriber("rovernav/rover1/path", on_path),
                session.declare_subscriber("rovernav/rover1/tracks", on_tracks)]
        pub_det = session.declare_publisher("rovernav/rover1/obstacles/detections")

        def status():
            with lock:
                return statuses[-1] if statuses else None

        walk_t0 = [None]          # vehicle time of the present drive's goal: the walkers' clock
        walk_starts = []

        def perception():
            # a perception node at 10 Hz of vehicle time (its own thread: the loop below waits):
            # the walkers in range, or nothing. (It once waited 0.1 s of wall time: 2.5 Hz of
            # vehicle time at --speedup 4, a coarser track than a real 10 Hz sensor gives.)
            due = -math.inf
            while not station.stop.is_set():
                if not station.wait_vehicle_time(due, timeout=0.5):
                    continue
                last = station.last()
                if last is not None:
                    due = last[0] + DETECTION_PERIOD_S - 1e-3
                    dets = []
                    if walkers and walk_t0[0] is not None:
                        for j, w in enumerate(walkers):
                            wx, wy = w.at(last[0] - walk_t0[0])
                            if math.hypot(wx - last[1], wy - last[2]) < SENSOR_RANGE_M:
                                dets.append({"x": wx, "y": wy, "radius": w.radius, "id": f"walker{j}"})
                    pub_det.put(json.dumps({"stamp": last[0], "frame": "map", "detections": dets}))

        threading.Thread(target=perception, daemon=True, name="perception").start()


        # wait for the service to see the armed vehicle in GUIDED
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            st = status()
            if st and st["state"] in ("idle",) and st["vehicle"]["connected"]:
                break
            station.wait_vehicle_time((station.last() or (0.0,))[0] + 0.1, 1.0)
        if mission:
            session.put("rovernav/rover1/command", json.dumps({"cmd": "follow_mission"}))
        for k, (name, goal) in enumerate(drives):
            i0 = len(station.since(0))
            with lock:
                n_plans = len(plans)
            t_goal = None
            sent = -1e9
            final = None
            t0_wall = time.monotonic()
            while time.monotonic() - t0_wall < drive_limit_s / max(speedup, 1.0) * 3 + 60:
                st = status()
                now = time.monotonic()
                if walk_t0[0] is None:
                    walk_t0[0] = (station.last() or (0.0,))[0]
                if t_goal is None and now - sent > 2.0 and not mission:
                    session.put("rovernav/rover1/goal", json.dumps({"x": goal[0], "y": goal[1], "frame": "map"}))
                    sent = now
                if t_goal is None and st and st.get("goal") and math.dist(st["goal"], goal) < 0.05:
                    t_goal = st["stamp"]
                moved_on = st and (st.get("goal") is None or math.dist(st["goal"], goal) >= 0.05)
                if t_goal is not None and moved_on and (mission or st["state"] in ("arrived", "fault", "idle")):
                    final = st                          # (a mission goes on to its next waypoint at once)
                    break
                last = station.last()
                if t_goal is not None and last is not None and last[0] - t_goal > drive_limit_s:
                    final = st
                    break
                station.wait_vehicle_time((last or (0.0,))[0] + 0.1, 0.5)
            # let the rover come to rest, then judge everything driven since the goal
            if not mission:
                station.wait_vehicle_time((station.last() or (0.0,))[0] + 2.0, 10.0)
            # judged on where the simulated vehicle truly was (the EKF's estimate beside it)
            track = station.since(i0)
            truth = station.truth_since(track[0][0]) if track else []
            ekf_err = _ekf_error(track, truth) if len(truth) > 1 else None
            if len(truth) > 1:
                track = [(p[0], p[1], p[2]) for p in truth]
            xy = np.array([(p[1], p[2]) for p in track]) if track else np.zeros((0, 2))
            clear = min((judge.distance(x, y) for x, y in xy[::2]), default=math.inf) - ROBOT_RADIUS
            length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
            err = math.dist(xy[-1], goal) if len(xy) else math.inf
            if mission:
                err = min((math.dist(p, goal) for p in xy), default=math.inf)
            bad = _fence_violations(fence, xy[:, 0], xy[:, 1]) if len(xy) and fence else 0
            met = judge_walkers(track, walkers, walk_t0[0]) if walkers else (0, 0, None)
            walk_starts.append(walk_t0[0])
            walk_t0[0] = None
            state = final["state"] if final else "timeout"
            if mission and final is not None:
                with station.lock:
                    state = "arrived" if k + 1 in station.reached else state     # item 0 is home
            t_arr = final["stamp"] - t_goal if final and t_goal is not None and state == "arrived" else None
            with lock:
                n = len(plans) - n_plans
            results.append(Drive(frame, name, tuple(goal), state == "arrived", state,
                                 final["reason"] if final else "time limit", t_arr, round(length, 2),
                                 round(clear, 3), round(err, 3), n, bad, [], *met,
                                 None if ekf_err is None else round(ekf_err, 3)))
            if progress:
                progress(f"{frame}: {name}: {state} ({results[-1].reason}) time {t_arr} s, "
                         f"path {length:.1f} m, wall clearance {clear:.2f} m"
                         + (f", walker gap {met[2]:.2f} m, contacts moving {met[0]} stopped {met[1]}"
                            if walkers and met[2] is not None else ""))
            if state != "arrived":
                break
        for s in subs:
            s.undeclare()
        status_log.close()
        cmd_log.close()
        track_log.close()
        path_log.close()
        with open(work / "track.jsonl", "w") as f:
            for p in station.since(0):
                f.write(json.dumps(p) + "\n")
        with open(work / "truth.jsonl", "w") as f:
            with station.lock:
                for p in station.truth:
                    f.write(json.dumps(p) + "\n")
        if walkers:
            # to replay them beside the track: their clock starts at each drive's goal
            (work / "walkers.json").write_text(json.dumps({"walkers": [asdict(w) for w in walkers],
                                                           "goal_vehicle_t": walk_starts}))
        if plot_dir is not None:
            _plot(judge.grid, station.since(0), drives, frame, Path(plot_dir) / f"firmware_{frame}.png",
                  [p["points"] for p in plans])
    finally:
        if station is not None:
            station.stop.set()
            station.join(3)
        stop_processes([p for p in (svc,) if p is not None])
        if session is not None:
            session.close()
        fw.close()
    return results


def _ekf_error(track, truth) -> float:
    """The EKF's largest distance from the true position (each truth sample against the EKF
    position of the same vehicle time)."""
    t = np.array([p[0] for p in track])
    e = np.array([(p[1], p[2]) for p in track])
    worst = 0.0
    for p in truth:
        i = min(int(np.searchsorted(t, p[0])), len(t) - 1)
        worst = max(worst, math.dist(e[i], (p[1], p[2])))
    return worst


VELOCITY_BASE_S = 0.3   # the judge's rover velocity at a contact: over at least this long


def judge_walkers(track, walkers, t0: float) -> tuple[int, int, float | None]:
    """Contacts of the rover's disc (the firmware's positions: (vehicle t, x, y)) with the
    walkers, each counted once when it begins: "moving" when the rover's own velocity toward
    the walker exceeded 0.05 m/s (it drove into them), "stopped" otherwise (they walked into
    it). Also the smallest gap between the discs. The velocity is the mean over the last
    ``VELOCITY_BASE_S`` at least: the true positions (SIMSTATE) come in steps of 1e-7 degrees
    (1.1 cm), stamped with the last local position's time, so from one sample to the next a rover
    backing away from a walker at 0.1 m/s read 0.08 m/s toward him (a one-step jump, 0.15 m/s),
    and a 1 mm brush counted as driving into him (a real-firmware skid drive)."""
    moving = stopped = 0
    gap_min = math.inf
    touching = [False] * len(walkers)
    j = 0          # the sample the velocity is taken from (VELOCITY_BASE_S or more before)
    for i in range(1, len(track)):
        (t, x, y) = track[i][:3]
        if t < t0:
            continue
        while j + 1 < i and t - track[j + 1][0] >= VELOCITY_BASE_S:
            j += 1
        t_a, xa, ya = track[j][:3]
        if t <= t_a:
            continue
        vx, vy = (x - xa) / (t - t_a), (y - ya) / (t - t_a)
        for k, w in enumerate(walkers):
            wx, wy = w.at(t - t0)
            d = math.hypot(wx - x, wy - y)
            gap = d - ROBOT_RADIUS - w.radius
            gap_min = min(gap_min, gap)
            if gap < 0.0 and not touching[k]:
                toward = (vx * (wx - x) + vy * (wy - y)) / max(d, 1e-9)
                if toward > 0.05:
                    moving += 1
                else:
                    stopped += 1
            touching[k] = gap < 0.0
    return moving, stopped, (round(gap_min, 3) if math.isfinite(gap_min) else None)


def _latlon(x: float, y: float, origin) -> tuple[float, float]:
    """Map (east, north from the EKF origin) to WGS84, as the autopilot's flat-earth offsets."""
    from rovernav.geometry import ned_to_latlon
    return ned_to_latlon(y, x, origin)


def _fence_items(fence, origin) -> list:
    """Map-frame fence regions as MISSION_ITEM_INT fields (command, param1, lat, lon)."""
    from rovernav.fence import CIRCLE_EX, CIRCLE_IN, POLY_EX, POLY_IN

    def ll(x, y):
        return _latlon(x, y, origin)
    items = []
    for kind, shape in fence:
        inc = kind == "inclusion"
        if len(shape) == 3 and not hasattr(shape[0], "__len__"):
            items.append((CIRCLE_IN if inc else CIRCLE_EX, float(shape[2]), *ll(shape[0], shape[1])))
        else:
            items += [(POLY_IN if inc else POLY_EX, float(len(shape)), *ll(x, y)) for x, y in shape]
    return items


def _fence_violations(fence, x, y) -> int:
    from rovernav.fence import inside_polygon
    bad = np.zeros(len(x), bool)
    for kind, shape in fence:
        if len(shape) == 3 and not hasattr(shape[0], "__len__"):
            inside = np.hypot(x - shape[0], y - shape[1]) <= shape[2]
        else:
            inside = inside_polygon(x, y, np.asarray(shape, float))
        bad |= ~inside if kind == "inclusion" else inside
    return int(bad.sum())


def _plot(grid, track, drives, frame, out: Path, paths) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.parent.mkdir(parents=True, exist_ok=True)
    x0, x1, y0, y1 = grid.extent
    fig, ax = plt.subplots(figsize=(10, 5.5))
    ax.imshow(grid.occupied, origin="lower", extent=(x0, x1, y0, y1), cmap="gray_r", interpolation="nearest")
    for p in paths:
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], "--", color="tab:orange", lw=0.8)
    t = np.array([(p[1], p[2]) for p in track])
    if len(t):
        ax.plot(t[:, 0], t[:, 1], color="tab:blue", lw=1.5, label="rover (firmware LOCAL_POSITION_NED)")
    for name, g in drives:
        ax.plot(*g, "o", color="tab:red")
        ax.annotate(name, g, fontsize=7)
    ax.plot(0, 0, "^", color="tab:green", label="start (EKF origin)")
    ax.set_title(f"rovernav run on ArduPilot Rover SITL, {frame} frame, depot map")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def format_table(rows: list[Drive]) -> str:
    walk = any(d.min_walker_gap_m is not None for d in rows)
    hdr = f"{'frame':6s} {'drive':36s} {'result':9s} {'time s':>7s} {'path m':>7s} {'wall clear. m':>13s} {'plans':>5s} {'EKF err m':>9s}" \
        + (f" {'walker gap m':>12s} {'moving':>6s} {'stopped':>7s}" if walk else "")
    out = [hdr, "-" * len(hdr)]
    for d in rows:
        out.append(f"{d.frame:6s} {d.name[:36]:36s} {('ok' if d.ok else d.final_state):9s} "
                   f"{(f'{d.time_s:.1f}' if d.time_s is not None else '-'):>7s} {d.path_length_m:7.2f} "
                   f"{d.min_wall_clearance_m:13.2f} {d.plans:5d} "
                   f"{d.ekf_error_m if d.ekf_error_m is not None else math.nan:9.2f}"
                   + (f" {d.min_walker_gap_m if d.min_walker_gap_m is not None else math.nan:12.2f} "
                      f"{d.walker_contacts_moving:6d} {d.walker_contacts_stopped:7d}" if walk else ""))
    return "\n".join(out)


def _frame_file(path: Path, frame: str) -> Path:
    """state.json -> state.skid.json: each frame is its own vehicle."""
    return path.with_name(f"{path.stem}.{frame}{path.suffix}")


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="rovernav firmware", description=__doc__.splitlines()[0])
    ap.add_argument("--steering", default="car,skid", help="frames to drive: car, skid or car,skid")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--plot-dir", metavar="DIR", help="write the map with the driven track per frame here")
    ap.add_argument("--workdir", metavar="DIR", help="keep the service's config, log and the recorded "
                    "status, commands, tracks, paths, track and the simulator's true pose (jsonl) here, one "
                    "subdirectory per frame")
    ap.add_argument("--vehicle", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [vehicle] key of the service config (TOML value), e.g. response_time_s=0")
    ap.add_argument("--limits", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [limits] key of the service config (TOML value), e.g. stop_lag_s=0.7")
    ap.add_argument("--dwa", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [dwa] key of the service config (TOML value), e.g. oncoming_clear=false")
    ap.add_argument("--state", metavar="FILE", help="the service's state.file (the goal and the vehicle's measured "
                    "stop lag, kept from run to run; one file per frame: FILE gets the frame's name before its suffix)")
    ap.add_argument("--walker", action="store_true",
                    help="instead of the wall drives: the first drive with a walker ahead on the route who turns back")
    ap.add_argument("--walker-phase", type=float, default=0.0, metavar="S",
                    help="with --walker: the walker has walked S seconds already when the goal is sent (0: starts "
                         "at its first end; about 9 s: it is coming back toward the rover as it sets off)")
    args = ap.parse_args(argv)
    from sitl.ardupilot import firmware_dir
    if firmware_dir() is None:
        print("rovernav firmware: ardurover not found (../shared/ardupilot)", file=sys.stderr)
        return 2
    rows = []
    for frame in args.steering.split(","):
        import tomllib
        over, lims, dwas = ({k: tomllib.loads(f"v = {v}")["v"] for k, v in (kv.split("=", 1) for kv in pairs)}
                            for pairs in (args.vehicle, args.limits, args.dwa))
        more = {"drives": WALKER_DRIVES, "walkers": tuple(replace(w, phase_s=args.walker_phase) for w in WALKERS)} \
            if args.walker else {}
        rows += run_frame(frame.strip(), speedup=args.speedup, progress=None if args.json else print, **more,
                          plot_dir=Path(args.plot_dir) if args.plot_dir else None, vehicle=over, limits=lims, dwa=dwas,
                          workdir=Path(args.workdir) / frame.strip() if args.workdir else None,
                          state_file=_frame_file(Path(args.state), frame.strip()) if args.state else None)
    if args.json:
        print(json.dumps([asdict(r) | {"ok": r.ok} for r in rows]))
    else:
        print(format_table(rows))
    return 0 if rows and all(r.ok for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

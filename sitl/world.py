"""The world model: kinematic rover, scripted obstacles, simulated perception, ground truth.

Pure and deterministic by seed: no sockets, no clocks; the caller advances time with
:meth:`World.step`. This is the one model of the world: ``rovernav sim`` drives it in
lockstep, and the networked SITL stub wraps it in MAVLink and Zenoh endpoints.

It is the referee, so it checks collisions itself: the rover is a disc, map obstacles are the
exact squares of occupied cells (not cell centres, not an inflated map), hidden obstacles are
exact boxes and discs, moving obstacles are discs. A collision is counted once per contact
(rising edge). With a moving obstacle it is "moving" when the rover drove into it: its own
velocity toward the obstacle exceeded ``moving_speed``; otherwise "stopped": the rover stood, or
was getting out of the way, and the obstacle walked into it (the movers do not see the rover).
``collisions_in_motion`` counts, in addition, every contact while the rover moved faster than
``moving_speed`` in any direction (an evasion that was too slow), so that no contact hides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from rovernav.maps import load_map
from sitl.scenario import HiddenSpec, ObstacleSpec, RoverSpec, Scenario, SensorSpec


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Rover:
    """The vehicle: speed and yaw rate with acceleration limits and a first-order actuator lag
    toward the command (``steering = "skid"``: a unicycle that turns in place), or a kinematic
    bicycle (``steering = "car"``).

    The car is commanded as ArduPilot Rover's GUIDED mode is (speed + yaw rate), through the
    firmware's own structure (see :meth:`step`): a car does not turn at v = 0, its turn rate is
    at most |v| / R_min, and below that limit it undershoots at low speed, as the firmware's
    feed-forward-dominated steering loop does. Calibrated against the real firmware
    (``python -m sitl.probe``)."""

    def __init__(self, spec: RoverSpec) -> None:
        self.spec = spec
        self.x, self.y, self.yaw = (float(v) for v in spec.start)
        self.v = 0.0
        self.w = 0.0
        self.v_ref = 0.0          # speed demand after the acceleration limits (the actual speed lags it)
        self.speed_int = 0.0      # integrator of the speed loop (spec.speed_i)
        self.steer = 0.0          # car: steering in [-1, 1] (full lock = 1 / min_turn_radius_m)
        self.steer_cmd = 0.0
        self.steer_i = 0.0        # car: integrator of the turn-rate controller
        self.w_dem = 0.0          # car: the turn-rate demand after ATC_STR_ACC_MAX's ramp (spec.acc_w)
        self.cmd_v = 0.0
        self.cmd_w = 0.0

    def command(self, v: float, w: float) -> None:
        s = self.spec
        if not (math.isfinite(v) and math.isfinite(w)):
            v, w = 0.0, 0.0
        self.cmd_v = min(max(v, s.v_min), s.v_max)
        self.cmd_w = min(max(w, -s.w_max), s.w_max)

    @staticmethod
    def _ramp(cur: float, target: float, dt: float, acc: float, dec: float) -> float:
        dv = target - cur
        speeding_up = abs(target) > abs(cur) and target * cur >= 0
        lim = (acc if speeding_up else dec) * dt
        return cur + min(max(dv, -lim), lim)

    def step(self, dt: float) -> None:
        s = self.spec
        # speed: the demand ramps at the acceleration limits, the vehicle follows with a lag (as
        # ArduPilot's speed controller: ATC_ACCEL_MAX on the demand, then the throttle loop)
        self.v_ref = self._ramp(self.v_ref, self.cmd_v, dt, s.acc_v, s.dec_v)
        if s.speed_i > 0.0 and self.cmd_v != 0.0:
            # the throttle loop's integrator: it winds up while the vehicle lags the demand, so a
            # step in speed overshoots and settles (fitted on the firmware's speed traces)
            err = self.v_ref - self.v
            self.v += (self.v_ref + self.speed_int - self.v) * (1.0 - math.exp(-dt / s.lag_s))
            self.speed_int += s.speed_i * err * dt
        else:
            # a stop (and every change of speed without the integrator): the demand, lagged
            self.speed_int = 0.0
            brake = s.brake_lag_reverse_s if (s.brake_lag_reverse_s > 0 and self.v < 0) else s.brake_lag_s
            tau = brake if brake > 0 and abs(self.v_ref) < abs(self.v) else s.lag_s
            self.v += (self.v_ref - self.v) * (1.0 - math.exp(-dt / tau))
        if s.steering == "car":
            # ArduPilot Rover's turn-rate controller for a car (AR_AttitudeControl): steering =
            # feed-forward + PI on the yaw-rate error (ATC_STR_RAT_FF, _P, _I; the integrator held
            # while the steering is saturated, cleared at a standstill), in [-1, 1]; the servo
            # lags; the yaw rate is |v| x steering / R (full lock turns on min_turn_radius_m; the
            # firmware inverts the steering when reversing, so a demand keeps its sense). Below
            # 1 m/s the motor library does not scale the steering up, so at low speed the turn
            # rate falls short of the demand, as measured on the firmware
            # the demand itself ramps at ATC_STR_ACC_MAX (the stub's acc_w), both ways
            step = s.acc_w * dt
            self.w_dem += min(max(self.cmd_w - self.w_dem, -step), step)
            err = self.w_dem - self.w
            raw = s.steer_ff * self.w_dem + s.steer_p * err + self.steer_i
            if abs(self.v) < 0.05 and self.cmd_v == 0.0:
                self.steer_i = 0.0
            elif abs(raw) < 1.0 or raw * err < 0:
                self.steer_i = min(max(self.steer_i + s.steer_i * err * dt, -1.0), 1.0)
            self.steer_cmd = min(max(raw, -1.0), 1.0)
            self.steer += (self.steer_cmd - self.steer) * (1.0 - math.exp(-dt / s.steer_lag_s))
            self.w = min(max(abs(self.v) * self.steer / s.min_turn_radius_m, -s.w_max), s.w_max)
        else:
            self.w = self._toward(self.w, self.cmd_w, s.lag_s, dt, s.acc_w, s.dec_w)
        if abs(self.w) < 1e-9:
            self.x += self.v * dt * math.cos(self.yaw)
            self.y += self.v * dt * math.sin(self.yaw)
        else:
            y2 = self.yaw + self.w * dt
            self.x += self.v / self.w * (math.sin(y2) - math.sin(self.yaw))
            self.y -= self.v / self.w * (math.cos(y2) - math.cos(self.yaw))
        self.yaw = _wrap(self.yaw + self.w * dt)

    @staticmethod
    def _toward(cur: float, target: float, tau: float, dt: float, acc: float, dec: float) -> float:
        want = cur + (target - cur) * (1.0 - math.exp(-dt / tau))
        dv = want - cur
        speeding_up = abs(want) > abs(cur) and want * cur >= 0
        lim = (acc if speeding_up else dec) * dt
        return cur + min(max(dv, -lim), lim)


def stop_lag(spec: RoverSpec, dec_v: float, speeds=(0.3, 0.5, 0.7, 1.0), dt: float = 0.02,
             stand_speed: float = 0.03) -> float:
    """The vehicle's stop lag as the service's stop monitor measures it against a navigator's
    dec_v: the largest (distance - v^2 / (2 dec_v)) / v over stops from ``speeds`` (those the
    vehicle reaches), straight ahead, the distance counted until it stands (|v| <= stand_speed,
    the monitor's rule: the coast's last few centimetres below it are not counted)."""
    from dataclasses import replace
    worst = 0.0
    for v0 in speeds:
        if v0 > spec.v_max:
            continue
        r = Rover(replace(spec, start=(0.0, 0.0, 0.0)))
        r.command(v0, 0.0)
        for _ in range(int(round(10.0 / dt))):           # settled (the speed loop overshoots first)
            r.step(dt)
        x0, v = r.x, r.v
        r.command(0.0, 0.0)
        for _ in range(int(round(10.0 / dt))):
            r.step(dt)
            if abs(r.v) <= stand_speed:
                break
        worst = max(worst, (r.x - x0 - v * v / (2 * dec_v)) / v)
    return worst


class MovingObstacle:
    """A disc on a scripted path: waypoints with per-segment speeds (optionally looping) or a
    constant velocity; waits at its first point until ``start_delay_s``; stays at its last
    point when a non-looping path ends."""

    def __init__(self, spec: ObstacleSpec) -> None:
        self.spec = spec
        self.id = spec.id
        self.radius = spec.radius_m
        if spec.velocity is None:
            pts = spec.waypoints
            speeds = spec.speeds
            if spec.loop:
                pts = np.vstack([pts, pts[:1]])
            if spec.pauses is not None and spec.pauses.any():
                # a pause is a segment of zero length that lasts that long (stop and go)
                P, S, T = [pts[0]], [], []
                for i in range(1, len(pts)):
                    j = i % len(spec.waypoints) if spec.loop else i
                    P.append(pts[i]); S.append(speeds[i - 1]); T.append(None)
                    if spec.pauses[j] > 0 and (i < len(pts) - 1 or spec.loop):
                        P.append(pts[i]); S.append(1.0); T.append(float(spec.pauses[j]))
                pts, speeds = np.array(P), np.array(S)
                seg = np.diff(pts, axis=0)
                self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
                self.seg_t = np.array([L / sp if t is None else t for L, sp, t in zip(self.seg_len, speeds, T)])
            else:
                seg = np.diff(pts, axis=0)
                self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
                self.seg_t = self.seg_len / speeds
            self.pts = pts
            self.speeds = speeds
            self.cum_t = np.concatenate([[0.0], np.cumsum(self.seg_t)])

    def state(self, t: float) -> tuple[float, float, float, float]:
        """x, y, vx, vy at time t."""
        s = self.spec
        tau = t - s.start_delay_s
        if s.velocity is not None:
            p = s.waypoints[0]
            if tau <= 0:
                return float(p[0]), float(p[1]), 0.0, 0.0
            return (float(p[0] + s.velocity[0] * tau), float(p[1] + s.velocity[1] * tau),
                    float(s.velocity[0]), float(s.velocity[1]))
        if tau <= 0:
            return float(self.pts[0, 0]), float(self.pts[0, 1]), 0.0, 0.0
        total = self.cum_t[-1]
        if s.loop and total > 0:
            tau = tau % total
        elif tau >= total:
            return float(self.pts[-1, 0]), float(self.pts[-1, 1]), 0.0, 0.0
        i = int(min(np.searchsorted(self.cum_t, tau, side="right") - 1, len(self.seg_t) - 1))
        f = (tau - self.cum_t[i]) / self.seg_t[i] if self.seg_t[i] > 0 else 0.0
        a, b = self.pts[i], self.pts[i + 1]
        d = b - a
        sp = self.speeds[i] / self.seg_len[i] if self.seg_len[i] > 0 else 0.0
        return float(a[0] + f * d[0]), float(a[1] + f * d[1]), float(d[0] * sp), float(d[1] * sp)


@dataclass
class ObjectDetection:
    """What the simulated sensor reports for one object (map frame)."""
    x: float
    y: float
    radius: float
    id: str | None = None
    vx: float | None = None
    vy: float | None = None


@dataclass
class Observation:
    """One sensor scan: measured at ``t_meas``, delivered at ``t_meas + latency``."""
    t_meas: float
    detections: list[ObjectDetection]
    static_points: np.ndarray          # (N, 2) points on hidden static obstacles within range
    scan: dict | None = None           # sensor kind "scan": the LaserScan message (docs/messages.md)
    sectors: np.ndarray | None = None  # ... and 72 proximity sectors of 5 degrees (m, +inf: none)


@dataclass
class GroundTruth:
    collisions_moving: int = 0
    collisions_stopped: int = 0
    collisions_static: int = 0
    collisions_in_motion: int = 0     # contacts (any kind) while |v| > moving_speed
    min_clearance_static: float = math.inf
    min_clearance_dynamic: float = math.inf
    path_length_m: float = 0.0
    contacts: list = field(default_factory=list)     # (t, kind, what, rover_speed)

    @property
    def collisions(self) -> int:
        return self.collisions_moving + self.collisions_stopped + self.collisions_static


class World:
    moving_speed = 0.05   # m/s: below this the rover counts as stopped

    def __init__(self, scn: Scenario, seed: int | None = None) -> None:
        self.scn = scn
        self.rng = np.random.default_rng(scn.seed if seed is None else seed)
        self.grid = load_map(scn.map_file)          # the truth map (hidden obstacles are separate)
        self.t = 0.0
        self.rover = Rover(scn.rover)
        self.obstacles = [MovingObstacle(o) for o in scn.obstacles]
        self.crowd = None
        if scn.crowd is not None and scn.crowd.n > 0:
            from sitl.crowd import Crowd
            sx, sy = scn.rover.start[:2]
            self.crowd = Crowd(scn.crowd, self.grid, [(sx, sy, scn.rover.radius_m + 1.5)])
            self.obstacles += self.crowd.agents
        self.hidden = list(scn.hidden)
        self.truth = GroundTruth()
        occ = np.argwhere(self.grid.occupied)
        self._half = self.grid.resolution / 2
        self._cells = self.grid.cells_to_world(occ) if len(occ) else np.zeros((0, 2))
        self._tree = cKDTree(self._cells) if len(self._cells) else None
        self._hidden_pts = [self._outline(h, scn.sensor.static_spacing_m) for h in self.hidden]
        self._in_contact: set[str] = set()
        self._pending: list[Observation] = []
        self._next_scan = 0.0
        self.check(0.0)

    # -- geometry ---------------------------------------------------------------------------
    @staticmethod
    def _outline(h: HiddenSpec, spacing: float) -> np.ndarray:
        if h.kind == "disc":
            x, y, r = h.shape
            n = max(int(math.ceil(2 * math.pi * r / spacing)), 8)
            a = np.arange(n) * 2 * math.pi / n
            return np.stack([x + r * np.cos(a), y + r * np.sin(a)], 1)
        x0, y0, x1, y1 = h.shape
        pts = []
        for (ax, ay), (bx, by) in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)),
                                   ((x0, y1), (x0, y0))):
            n = max(int(math.ceil(math.hypot(bx - ax, by - ay) / spacing)), 1)
            f = np.arange(n) / n
            pts.append(np.stack([ax + f * (bx - ax), ay + f * (by - ay)], 1))
        return np.vstack(pts)

    @staticmethod
    def _hidden_distance(h: HiddenSpec, x: float, y: float) -> float:
        if h.kind == "disc":
            cx, cy, r = h.shape
            return math.hypot(x - cx, y - cy) - r
        x0, y0, x1, y1 = h.shape
        dx = max(x0 - x, 0.0, x - x1)
        dy = max(y0 - y, 0.0, y - y1)
        if dx == 0 and dy == 0:
            return -min(x - x0, x1 - x, y - y0, y1 - y)
        return math.hypot(dx, dy)

    def static_distance(self, x: float, y: float) -> float:
        """Exact distance from (x, y) to the nearest static obstacle: occupied cell squares,
        the map's border (outside the map counts as obstacle) and hidden shapes."""
        g = self.grid
        x0, x1, y0, y1 = g.extent
        d = min(x - x0, x1 - x, y - y0, y1 - y)
        if self._tree is not None:
            dc, _ = self._tree.query((x, y))
            idx = self._tree.query_ball_point((x, y), dc + 2 * self._half)
            c = self._cells[idx]
            ddx = np.maximum(np.abs(c[:, 0] - x) - self._half, 0.0)
            ddy = np.maximum(np.abs(c[:, 1] - y) - self._half, 0.0)
            d = min(d, float(np.hypot(ddx, ddy).min()))
        for h in self.hidden:
            d = min(d, self._hidden_distance(h, x, y))
        return d

    # -- time -------------------------------------------------------------------------------
    def command(self, v: float, w: float) -> None:
        self.rover.command(v, w)

    def step(self, dt: float | None = None) -> None:
        """Advance physics by ``dt`` (default the scenario's step), then referee and sense."""
        dt = self.scn.physics_dt_s if dt is None else dt
        x, y = self.rover.x, self.rover.y
        self.rover.step(dt)
        if self.crowd is not None:
            self.crowd.step(dt, (self.rover.x, self.rover.y, self.scn.rover.radius_m))
        self.t += dt
        self.truth.path_length_m += math.hypot(self.rover.x - x, self.rover.y - y)
        self.check(self.t)
        if self.t + 1e-9 >= self._next_scan:
            self._pending.append(self._scan(self.t))
            self._next_scan += 1.0 / self.scn.sensor.rate_hz

    def advance(self, duration: float) -> None:
        n = max(int(round(duration / self.scn.physics_dt_s)), 1)
        for _ in range(n):
            self.step()

    def obstacle_states(self, t: float | None = None) -> list[tuple[str, float, float, float, float, float]]:
        t = self.t if t is None else t
        return [(o.id, *o.state(t), o.radius) for o in self.obstacles]

    # -- ground truth -----------------------------------------------------------------------
    def check(self, t: float) -> None:
        r = self.rover
        R = self.scn.rover.radius_m
        tr = self.truth
        ds = self.static_distance(r.x, r.y) - R
        tr.min_clearance_static = min(tr.min_clearance_static, ds)
        now: set[str] = set()
        if ds < 0:
            now.add("static")
        where: dict[str, tuple[float, float]] = {}
        n_scripted = len(self.scn.obstacles)
        for o in self.obstacles[:n_scripted]:
            ox, oy, _, _ = o.state(t)
            dd = math.hypot(r.x - ox, r.y - oy) - R - o.radius
            tr.min_clearance_dynamic = min(tr.min_clearance_dynamic, dd)
            if dd < 0:
                now.add(o.id)
                where[o.id] = (ox, oy)
        if self.crowd is not None:
            c = self.crowd
            dd = np.hypot(c.pos[:, 0] - r.x, c.pos[:, 1] - r.y) - R - c.radius
            tr.min_clearance_dynamic = min(tr.min_clearance_dynamic, float(dd.min()))
            for i in np.nonzero(dd < 0)[0]:
                now.add(c.agents[i].id)
                where[c.agents[i].id] = (float(c.pos[i, 0]), float(c.pos[i, 1]))
        for what in now - self._in_contact:
            speed = abs(r.v)
            if speed > self.moving_speed:
                tr.collisions_in_motion += 1
            if what == "static":
                kind = "static"
                tr.collisions_static += 1
            else:
                ox, oy = where[what]
                d = math.hypot(ox - r.x, oy - r.y)
                closing = r.v * ((ox - r.x) * math.cos(r.yaw) + (oy - r.y) * math.sin(r.yaw)) / d if d > 1e-9 else speed
                if closing > self.moving_speed:
                    kind = "moving"
                    tr.collisions_moving += 1
                else:
                    kind = "stopped"
                    tr.collisions_stopped += 1
            tr.contacts.append((round(t, 3), kind, what, round(speed, 3)))
        self._in_contact = now

    # -- perception -------------------------------------------------------------------------
    def _lidar(self, t: float) -> Observation:
        """A ray-cast scan from the sensor's mount: the map's cells, the hidden shapes and the
        movers' discs; range noise and dropouts; plus the 72 proximity sectors."""
        from sitl.lidar import cast, sectors
        s: SensorSpec = self.scn.sensor
        r = self.rover
        c, sn = math.cos(r.yaw), math.sin(r.yaw)
        mx, my, myaw = s.mount
        sx, sy = r.x + c * mx - sn * my, r.y + sn * mx + c * my
        fov = math.radians(min(s.fov_deg, 360.0))
        if fov >= 2 * math.pi - 1e-9:
            a0, inc = -math.pi, 2 * math.pi / s.beams
        else:
            a0, inc = -fov / 2, fov / (s.beams - 1)
        body = a0 + inc * np.arange(s.beams)
        discs = np.array([(*o.state(t)[:2], o.radius) for o in self.obstacles]
                         + [h.shape for h in self.hidden if h.kind == "disc"], float).reshape(-1, 3)
        boxes = np.array([h.shape for h in self.hidden if h.kind == "box"], float).reshape(-1, 4)
        g = self.grid
        ranges = cast(g.occupied, g.origin[0], g.origin[1], g.resolution, sx, sy, body + r.yaw + myaw,
                      s.range_m, discs, boxes)
        hit = np.isfinite(ranges)
        if s.noise_m > 0:
            ranges[hit] = np.maximum(ranges[hit] + self.rng.normal(0.0, s.noise_m, int(hit.sum())), 0.06)
        # proximity sectors from the noisy returns, before dropouts (the autopilot filters those)
        sec = sectors(body + myaw, ranges, 72)
        if s.dropout > 0:
            ranges[self.rng.random(s.beams) < s.dropout] = 0.0     # no answer: below range_min
        msg = {"stamp": round(t, 4), "frame": "base_link", "angle_min": a0, "angle_increment": inc,
               "range_min": 0.05, "range_max": s.range_m,
               "ranges": [None if not math.isfinite(v) else round(float(v), 3) for v in ranges]}
        return Observation(t, [], np.zeros((0, 2)), msg, sec)

    def _scan(self, t: float) -> Observation:
        s: SensorSpec = self.scn.sensor
        r = self.rover
        if s.kind == "scan":
            return self._lidar(t)
        dets = []
        half_fov = math.radians(min(s.fov_deg, 360.0)) / 2
        for o in self.obstacles:
            ox, oy, vx, vy = o.state(t)
            if math.hypot(ox - r.x, oy - r.y) > s.range_m or self.rng.random() < s.miss_prob:
                continue
            if half_fov < math.pi and abs(_wrap(math.atan2(oy - r.y, ox - r.x) - r.yaw)) > half_fov:
                continue
            nx, ny = self.rng.normal(0.0, s.noise_m, 2) if s.noise_m > 0 else (0.0, 0.0)
            d = ObjectDetection(ox + nx, oy + ny, o.radius, o.id if s.report_ids else None)
            if s.report_velocity:
                d.vx, d.vy = vx + self.rng.normal(0, 0.1), vy + self.rng.normal(0, 0.1)
            dets.append(d)
        n_fp = self.rng.poisson(s.false_positives_per_scan) if s.false_positives_per_scan > 0 else 0
        for _ in range(n_fp):
            a = self.rng.uniform(-math.pi, math.pi)
            rr = s.range_m * math.sqrt(self.rng.uniform())
            if half_fov < math.pi:
                a = r.yaw + self.rng.uniform(-half_fov, half_fov)
            dets.append(ObjectDetection(r.x + rr * math.cos(a), r.y + rr * math.sin(a), 0.3, None))
        pts = [p[(np.hypot(p[:, 0] - r.x, p[:, 1] - r.y) <= s.range_m)
                 & ((half_fov >= math.pi) | (np.abs((np.arctan2(p[:, 1] - r.y, p[:, 0] - r.x) - r.yaw + math.pi)
                                                    % (2 * math.pi) - math.pi) <= half_fov))]
               for p in self._hidden_pts]
        pts = np.vstack(pts) if pts else np.zeros((0, 2))
        if len(pts) and s.noise_m > 0:
            pts = pts + self.rng.normal(0.0, s.noise_m / 2, pts.shape)
        return Observation(t, dets, pts)

    def observations(self) -> list[Observation]:
        """Scans whose latency has elapsed by now, oldest first (removed from the queue)."""
        lat = self.scn.sensor.latency_s
        due = [o for o in self._pending if o.t_meas + lat <= self.t + 1e-9]
        self._pending = [o for o in self._pending if o.t_meas + lat > self.t + 1e-9]
        return due

    def pose(self) -> tuple[float, float, float, float, float]:
        """The rover's measured x, y, yaw, v, w (with the scenario's pose noise)."""
        r = self.rover
        s = self.scn.rover
        nx = self.rng.normal(0, s.pose_noise_m, 2) if s.pose_noise_m > 0 else (0.0, 0.0)
        ny = self.rng.normal(0, s.yaw_noise_rad) if s.yaw_noise_rad > 0 else 0.0
        return r.x + nx[0], r.y + nx[1], _wrap(r.yaw + ny), r.v, r.w

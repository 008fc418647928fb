"""Scenario files (TOML): map, rover, goal, sensor model, moving obstacles, hidden static obstacles.

One format drives the in-process simulator (``rovernav sim``) and the networked SITL stub.
Coordinates are metres in the map frame (ENU, x east, y north), angles radians, speeds m/s.

    name = "cross"                       # optional: defaults to the file's stem
    description = "..."
    duration_s = 120.0                   # run time limit
    seed = 1
    physics_dt_s = 0.02

    [map]
    file = "../maps/scenario30.txt"      # relative to the scenario file; any rovernav map format

    [rover]                              # the vehicle model (and the limits the navigator assumes)
    start = [3.0, 5.0, 0.0]              # x, y, yaw
    radius_m = 0.3
    v_min = -0.3, v_max = 1.0, w_max = 1.5, acc_v = 1.0, dec_v = 1.5, acc_w = 3.0, dec_w = 3.0
    lag_s = 0.1                          # first-order actuator lag
    pose_noise_m = 0.0, yaw_noise_rad = 0.0
    steering = "skid"                    # "skid": turns in place; "car": kinematic bicycle (Ackermann)
    min_turn_radius_m = 0.9              # car: tightest turn (ArduPilot's TURN_RADIUS, 0.9 m by default)
    steer_lag_s = 0.1                    # car: steering servo lag
    steer_ff = 0.75, steer_p = 0.2, steer_i = 0.025  # car: the turn-rate loop (ATC_STR_RAT_FF/_P, fitted I)
    brake_lag_s = 0.0                    # lag while slowing down (0: lag_s)
    brake_lag_reverse_s = 0.0            # ... from reversing (0: brake_lag_s)
    speed_i = 0.0                        # integrator of the speed loop, 1/s (0: none; the firmware car overshoots)

    [goal]
    xy = [27.0, 20.0]
    tolerance_m = 0.3

    [sensor]
    range_m = 8.0, fov_deg = 360.0, rate_hz = 10.0, noise_m = 0.05, miss_prob = 0.05, latency_s = 0.05,
    false_positives_per_scan = 0.0, report_velocity = false, report_ids = false,
    static_spacing_m = 0.2
    kind = "detections"                  # or "scan": a ray-cast 2D lidar (and proximity sectors)
    beams = 720, dropout = 0.01, mount = [0.0, 0.0, 0.0]   # scan only: mount x, y (m), yaw (rad)

    [[obstacles]]                        # waypoint path ...
    id = "ped1"
    radius_m = 0.3
    waypoints = [[10.0, 2.0], [10.0, 20.0]]
    speed = 0.6                          # one speed, or `speeds` = one per segment
    loop = false                         # true: back to the first waypoint and around again
    start_delay_s = 4.0                  # waits at the first waypoint until then
    [[obstacles]]                        # ... or constant velocity
    start = [20.0, 5.0]
    velocity = [0.0, 0.5]

    [[hidden]]                           # static obstacles that are not in the rover's map
    box = [14.0, 8.0, 15.0, 12.0]        # x_min, y_min, x_max, y_max
    [[hidden]]
    disc = [20.0, 15.0, 0.5]             # x, y, radius

Every error names the key and the reason (:class:`ScenarioError`).
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np


class ScenarioError(ValueError):
    def __init__(self, path: Path | str, key: str, problem: str) -> None:
        self.path, self.key, self.problem = str(path), key, problem
        super().__init__(f"{path}: {key}: {problem}")


@dataclass(frozen=True)
class RoverSpec:
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.3
    v_min: float = -0.3
    v_max: float = 1.0
    w_max: float = 1.5
    acc_v: float = 1.0
    dec_v: float = 1.5                # the vehicle's demand ramp when slowing (ATC_DECEL_MAX)
    acc_w: float = 3.0
    dec_w: float = 3.0
    lag_s: float = 0.1
    # the deceleration the navigator is told (0: dec_v). It differs from dec_v where the vehicle
    # responds as the firmware does (``with_dynamics``): its stops are fitted as a fast ramp and
    # a coasting lag, while the navigator keeps the world's limit
    nav_dec_v: float = 0.0
    # the stop lag the navigator is told (its limits.stop_lag_s; ``with_dynamics``: what its stop
    # monitor measures on the fitted vehicle)
    nav_stop_lag_s: float = 0.0
    # the lowest nonzero speed demand the navigator sends (its limits.min_speed; the service raises
    # a car's to ArduPilot's ATC_STOP_SPEED, 0.1 m/s). The stub itself holds every demand
    nav_min_speed: float = 0.0
    pose_noise_m: float = 0.0
    yaw_noise_rad: float = 0.0
    brake_lag_s: float = 0.0          # lag while slowing down (0: lag_s); a car that coasts to a stop
    brake_lag_reverse_s: float = 0.0  # lag while slowing down from reversing (0: brake_lag_s)
    # integrator of the speed loop (1/s; 0: none, the speed follows the demand with lag_s). The
    # firmware's throttle loop overshoots a step in speed by 30 % (car) / 8 % (skid) and settles
    # over 2-3 s; an integrator on the speed error, added to the demand, reproduces that
    speed_i: float = 0.0
    steering: str = "skid"            # "skid" | "car"
    min_turn_radius_m: float = 0.9    # car only
    steer_lag_s: float = 0.1          # car only: steering servo lag
    steer_ff: float = 0.75            # car only: ArduPilot's ATC_STR_RAT_FF (rover.parm), _P, _I
    steer_p: float = 0.2
    # fitted on the firmware (its default gain 0.2 turns faster here): 0.05 fitted the probe's
    # steps at 0.3-1 m/s, but at walking speeds turned 10-20 % more than the firmware
    # (`python -m sitl.probe --gain`); 0.025 is within 7 % from 0.12 to 0.7 m/s and still fits them
    steer_i: float = 0.025

    @property
    def is_car(self) -> bool:
        return self.steering == "car"


STEERING = ("skid", "car")


@dataclass(frozen=True)
class SensorSpec:
    range_m: float = 8.0
    fov_deg: float = 360.0            # field of view, centred on the rover's heading
    rate_hz: float = 10.0
    noise_m: float = 0.05
    miss_prob: float = 0.05
    latency_s: float = 0.05
    false_positives_per_scan: float = 0.0
    report_velocity: bool = False
    report_ids: bool = False          # true: detections carry the obstacle's id (a tracking sensor)
    static_spacing_m: float = 0.2
    # kind "scan": a ray-cast 2D lidar instead of labelled detections (sitl.lidar): beams over
    # fov_deg, range_m, rate_hz, noise_m (range), dropout (a beam without an answer), the mount
    # (x, y forward/left of the rover's centre, yaw) it sits at; latency_s as for detections.
    # The world also gives the autopilot's proximity sectors from the same ray caster
    kind: str = "detections"
    beams: int = 720
    dropout: float = 0.01
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)


SENSOR_KINDS = ("detections", "scan")


@dataclass(frozen=True)
class ObstacleSpec:
    id: str
    radius_m: float
    waypoints: np.ndarray            # (N, 2); constant velocity: 1 point
    speeds: np.ndarray               # (N-1,) per segment (closing segment included when loop)
    loop: bool = False
    start_delay_s: float = 0.0
    velocity: tuple[float, float] | None = None
    pauses: np.ndarray | None = None  # (N,) seconds it stands at each waypoint (stop and go)


@dataclass(frozen=True)
class CrowdSpec:
    """Pedestrians that walk between random points of ``area`` and avoid each other and the
    map's obstacles (a social-force model, :mod:`sitl.crowd`); they do not see the rover, as
    recorded pedestrian trajectories replayed do not."""
    n: int = 0
    area: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)   # x0, y0, x1, y1
    group_fraction: float = 0.3       # share of the agents that walk in groups of 2-4
    speed_min: float = 0.5            # desired walking speed range (m/s)
    speed_max: float = 1.2
    radius_min: float = 0.2
    radius_max: float = 0.3
    seed: int = 0
    see_rover: bool = True            # the rover pushes them as a pedestrian would


@dataclass(frozen=True)
class HiddenSpec:
    kind: str                        # "box" | "disc"
    shape: tuple[float, ...]


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path | None
    map_file: Path
    rover: RoverSpec
    goal: tuple[float, float]
    goal_tolerance_m: float = 0.3
    sensor: SensorSpec = SensorSpec()
    obstacles: tuple[ObstacleSpec, ...] = ()
    hidden: tuple[HiddenSpec, ...] = ()
    # the autopilot's geofence (served with the mission protocol): ("inclusion" | "exclusion",
    # polygon ((x, y), ...) or circle (x, y, r)) in the map frame
    fence: tuple = ()
    crowd: CrowdSpec | None = None
    duration_s: float = 120.0
    seed: int = 0
    physics_dt_s: float = 0.02
    description: str = ""
    extra: dict = field(default_factory=dict)


# --- validation helpers ------------------------------------------------------------------------
def _num(src, key, v, *, lo=-math.inf, hi=math.inf, lo_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(src, key, f"must be a finite number, got {v!r}")
    v = float(v)
    if v < lo or v > hi or (lo_open and v == lo):
        rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
        raise ScenarioError(src, key, f"must be in {rng}, got {v}")
    return v


def _vec(src, key, v, n) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n:
        raise ScenarioError(src, key, f"must be a list of {n} numbers, got {v!r}")
    return tuple(_num(src, f"{key}[{i}]", x) for i, x in enumerate(v))


def _table(src, key, v) -> dict:
    if not isinstance(v, dict):
        raise ScenarioError(src, key, f"must be a table, got {type(v).__name__}")
    return v


def _unknown(src, prefix, d: dict, allowed) -> None:
    for k in d:
        if k not in allowed:
            raise ScenarioError(src, f"{prefix}{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")


_POSITIVE = {"fov_deg", "radius_m", "v_max", "w_max", "acc_v", "dec_v", "acc_w", "dec_w", "lag_s", "range_m",
             "rate_hz", "static_spacing_m", "min_turn_radius_m", "steer_lag_s"}


def _spec(src, prefix, cls, d: dict):
    allowed = {f.name for f in fields(cls)}
    _unknown(src, prefix, d, allowed)
    kw = {}
    for f in fields(cls):
        if f.name not in d:
            continue
        key, v = prefix + f.name, d[f.name]
        if f.name in ("start", "mount"):
            kw[f.name] = _vec(src, key, v, 3)
        elif f.name == "kind":
            if v not in SENSOR_KINDS:
                raise ScenarioError(src, key, f"must be one of {', '.join(SENSOR_KINDS)}, got {v!r}")
            kw[f.name] = v
        elif f.name == "beams":
            if isinstance(v, bool) or not isinstance(v, int) or not 8 <= v <= 8192:
                raise ScenarioError(src, key, f"must be an integer in [8, 8192], got {v!r}")
            kw[f.name] = v
        elif f.name == "steering":
            if v not in STEERING:
                raise ScenarioError(src, key, f"must be one of {', '.join(STEERING)}, got {v!r}")
            kw[f.name] = v
        elif f.type in ("bool",) or isinstance(f.default, bool):
            if not isinstance(v, bool):
                raise ScenarioError(src, key, f"must be true or false, got {v!r}")
            kw[f.name] = v
        elif f.name in ("miss_prob", "dropout"):
            kw[f.name] = _num(src, key, v, lo=0.0, hi=1.0)
        elif f.name == "v_min":
            kw[f.name] = _num(src, key, v, hi=0.0)
        elif f.name in _POSITIVE:
            kw[f.name] = _num(src, key, v, lo=0.0, lo_open=True)
        else:
            kw[f.name] = _num(src, key, v, lo=0.0)
    return cls(**kw)


def _obstacle(src, i, d) -> ObstacleSpec:
    pre = f"obstacles[{i}]."
    _unknown(src, pre, d, {"id", "radius_m", "waypoints", "speed", "speeds", "loop", "start_delay_s",
                           "start", "velocity", "pauses"})
    oid = d.get("id", f"obs{i}")
    if not isinstance(oid, str) or not oid:
        raise ScenarioError(src, pre + "id", f"must be a non-empty string, got {oid!r}")
    radius = _num(src, pre + "radius_m", d.get("radius_m", 0.3), lo=0.0, lo_open=True)
    delay = _num(src, pre + "start_delay_s", d.get("start_delay_s", 0.0), lo=0.0)
    loop = d.get("loop", False)
    if not isinstance(loop, bool):
        raise ScenarioError(src, pre + "loop", f"must be true or false, got {loop!r}")
    if "velocity" in d:
        if "waypoints" in d:
            raise ScenarioError(src, pre + "velocity", "give either waypoints or start + velocity")
        if "start" not in d:
            raise ScenarioError(src, pre + "start", "required with velocity")
        start = _vec(src, pre + "start", d["start"], 2)
        vel = _vec(src, pre + "velocity", d["velocity"], 2)
        return ObstacleSpec(oid, radius, np.array([start]), np.zeros(0), False, delay, vel)
    if "waypoints" not in d:
        raise ScenarioError(src, pre + "waypoints", "required (or start + velocity)")
    wps = d["waypoints"]
    if not isinstance(wps, list) or len(wps) < 2:
        raise ScenarioError(src, pre + "waypoints", "must be a list of at least 2 [x, y] points")
    pts = np.array([_vec(src, f"{pre}waypoints[{j}]", p, 2) for j, p in enumerate(wps)])
    nseg = len(pts) - 1 + (1 if loop else 0)
    if "speeds" in d:
        sp = d["speeds"]
        if not isinstance(sp, list) or len(sp) != nseg:
            raise ScenarioError(src, pre + "speeds", f"must be a list of {nseg} speeds (one per segment)")
        speeds = np.array([_num(src, f"{pre}speeds[{j}]", s, lo=0.0, lo_open=True) for j, s in enumerate(sp)])
    else:
        speeds = np.full(nseg, _num(src, pre + "speed", d.get("speed", 0.5), lo=0.0, lo_open=True))
    pauses = None
    if "pauses" in d:
        pz = d["pauses"]
        if not isinstance(pz, list) or len(pz) != len(pts):
            raise ScenarioError(src, pre + "pauses", f"must be a list of {len(pts)} durations (one per waypoint)")
        pauses = np.array([_num(src, f"{pre}pauses[{j}]", x, lo=0.0) for j, x in enumerate(pz)])
    return ObstacleSpec(oid, radius, pts, speeds, loop, delay, None, pauses)


def _crowd(src, d) -> CrowdSpec:
    pre = "crowd."
    _unknown(src, pre, d, {f.name for f in fields(CrowdSpec)})
    n = d.get("n", 0)
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 1000:
        raise ScenarioError(src, pre + "n", f"must be an integer in [0, 1000], got {n!r}")
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(src, pre + "seed", f"must be an integer >= 0, got {seed!r}")
    if "area" not in d:
        raise ScenarioError(src, pre + "area", "required: [x0, y0, x1, y1]")
    area = _vec(src, pre + "area", d["area"], 4)
    if not (area[0] < area[2] and area[1] < area[3]):
        raise ScenarioError(src, pre + "area", "needs x0 < x1 and y0 < y1")
    kw = {k: _num(src, pre + k, d[k], lo=0.0, lo_open=k != "group_fraction")
          for k in ("group_fraction", "speed_min", "speed_max", "radius_min", "radius_max") if k in d}
    see = d.get("see_rover", True)
    if not isinstance(see, bool):
        raise ScenarioError(src, pre + "see_rover", f"must be true or false, got {see!r}")
    c = CrowdSpec(n=n, area=area, seed=seed, see_rover=see, **kw)
    if c.group_fraction > 1 or c.speed_min > c.speed_max or c.radius_min > c.radius_max:
        raise ScenarioError(src, pre[:-1], "needs group_fraction <= 1, speed_min <= speed_max, radius_min <= radius_max")
    return c


def _hidden(src, i, d) -> HiddenSpec:
    pre = f"hidden[{i}]."
    _unknown(src, pre, d, {"box", "disc"})
    if len(d) != 1:
        raise ScenarioError(src, f"hidden[{i}]", "needs exactly one of box or disc")
    if "box" in d:
        b = _vec(src, pre + "box", d["box"], 4)
        if not (b[0] < b[2] and b[1] < b[3]):
            raise ScenarioError(src, pre + "box", "needs x_min < x_max and y_min < y_max")
        return HiddenSpec("box", b)
    c = _vec(src, pre + "disc", d["disc"], 3)
    if c[2] <= 0:
        raise ScenarioError(src, pre + "disc", "radius must be > 0")
    return HiddenSpec("disc", c)


def _fence(src, i, d) -> tuple:
    pre = f"fence[{i}]."
    keys = {"inclusion", "exclusion", "inclusion_circle", "exclusion_circle"}
    _unknown(src, pre, d, keys)
    if len(d) != 1:
        raise ScenarioError(src, f"fence[{i}]", f"needs exactly one of {', '.join(sorted(keys))}")
    (k, v), = d.items()
    kind = k.split("_")[0]
    if k.endswith("circle"):
        c = _vec(src, pre + k, v, 3)
        if c[2] <= 0:
            raise ScenarioError(src, pre + k, "radius must be > 0")
        return (kind, c)
    if not isinstance(v, list) or len(v) < 3:
        raise ScenarioError(src, pre + k, "a polygon needs at least 3 [x, y] vertices")
    return (kind, tuple(_vec(src, f"{pre}{k}[{j}]", p, 2) for j, p in enumerate(v)))


def parse_scenario(doc: dict, src: str | Path = "<scenario>", base: Path | None = None) -> Scenario:
    top = {"name", "description", "duration_s", "seed", "physics_dt_s", "map", "rover", "goal", "sensor",
           "obstacles", "hidden", "crowd", "extra", "fence"}
    _unknown(src, "", doc, top)
    base = base or Path.cwd()
    m = _table(src, "map", doc.get("map", None) if "map" in doc else _missing(src, "map"))
    _unknown(src, "map.", m, {"file"})
    if not isinstance(m.get("file"), str):
        raise ScenarioError(src, "map.file", "required: a map file path (relative to the scenario)")
    map_file = (base / m["file"]).resolve()
    if not map_file.is_file():
        raise ScenarioError(src, "map.file", f"no such map file: {map_file}")
    rover = _spec(src, "rover.", RoverSpec, _table(src, "rover", doc.get("rover", {})))
    if rover.v_max <= 0:
        raise ScenarioError(src, "rover.v_max", "must be > 0")
    g = _table(src, "goal", doc.get("goal") if "goal" in doc else _missing(src, "goal"))
    _unknown(src, "goal.", g, {"xy", "tolerance_m"})
    if "xy" not in g:
        raise ScenarioError(src, "goal.xy", "required: [x, y]")
    goal = _vec(src, "goal.xy", g["xy"], 2)
    tol = _num(src, "goal.tolerance_m", g.get("tolerance_m", 0.3), lo=0.0, lo_open=True)
    sensor = _spec(src, "sensor.", SensorSpec, _table(src, "sensor", doc.get("sensor", {})))
    obs = doc.get("obstacles", [])
    hid = doc.get("hidden", [])
    if not isinstance(obs, list):
        raise ScenarioError(src, "obstacles", "must be an array of tables ([[obstacles]])")
    if not isinstance(hid, list):
        raise ScenarioError(src, "hidden", "must be an array of tables ([[hidden]])")
    obstacles = tuple(_obstacle(src, i, _table(src, f"obstacles[{i}]", d)) for i, d in enumerate(obs))
    ids = [o.id for o in obstacles]
    if len(set(ids)) != len(ids):
        raise ScenarioError(src, "obstacles", f"duplicate ids in {ids}")
    hidden = tuple(_hidden(src, i, _table(src, f"hidden[{i}]", d)) for i, d in enumerate(hid))
    name = doc.get("name", Path(str(src)).stem)
    if not isinstance(name, str):
        raise ScenarioError(src, "name", "must be a string")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(src, "seed", f"must be an integer >= 0, got {seed!r}")
    return Scenario(
        name=name, path=Path(src) if isinstance(src, (str, Path)) and str(src) != "<scenario>" else None,
        map_file=map_file, rover=rover, goal=goal, goal_tolerance_m=tol, sensor=sensor,
        obstacles=obstacles, hidden=hidden,
        fence=tuple(_fence(src, i, _table(src, f"fence[{i}]", d)) for i, d in enumerate(doc.get("fence", []))),
        crowd=_crowd(src, _table(src, "crowd", doc["crowd"])) if "crowd" in doc else None,
        duration_s=_num(src, "duration_s", doc.get("duration_s", 120.0), lo=0.0, lo_open=True),
        seed=seed,
        physics_dt_s=_num(src, "physics_dt_s", doc.get("physics_dt_s", 0.02), lo=0.0, hi=0.1, lo_open=True),
        description=str(doc.get("description", "")), extra=dict(doc.get("extra", {})))


def _missing(src, key):
    raise ScenarioError(src, key, "required section is missing")


def with_sensor(scn: Scenario, kind: str) -> Scenario:
    """The scenario with another sensor kind ("detections" or "scan")."""
    if kind not in SENSOR_KINDS:
        raise ScenarioError(scn.path or "<scenario>", "sensor.kind", f"must be one of {', '.join(SENSOR_KINDS)}")
    from dataclasses import replace
    return replace(scn, sensor=replace(scn.sensor, kind=kind))


def with_steering(scn: Scenario, steering: str) -> Scenario:
    """The scenario with another vehicle kinematics ("skid" or "car")."""
    if steering not in STEERING:
        raise ScenarioError(scn.path or "<scenario>", "rover.steering", f"must be one of {', '.join(STEERING)}")
    from dataclasses import replace
    return replace(scn, rover=replace(scn.rover, steering=steering))


# ``with_dynamics``: "scenario" keeps the scenario's vehicle response; "firmware" gives its rover
# the response fitted on the real ArduPilot Rover firmware (configs/scenarios/probe_<steering>.toml:
# the speed loop's lag, overshoot and coasting stops, the steering loop and its demand ramp,
# ATC_STR_ACC_MAX, where it is below the scenario's acc_w / dec_w), keeping the scenario's
# limits (speeds, accelerations, radius, turning circle), which are also what the navigator is
# told. "firmware": the navigator is also told the stop lag its monitor measures on that vehicle
# (as the service's warning tells an operator to); "firmware-unset": limits.stop_lag_s left unset
DYNAMICS = ("scenario", "firmware", "firmware-unset")
ARDUPILOT_STOP_SPEED = 0.1     # m/s, ATC_STOP_SPEED's default (what the service reads from ardurover)
RESPONSE_FIELDS = ("dec_v", "lag_s", "speed_i", "brake_lag_s", "brake_lag_reverse_s", "steer_lag_s", "steer_ff",
                   "steer_p", "steer_i")


def probe_scenario(steering: str) -> Path:
    """The probe's scenario for a frame: the stub's response fitted on the firmware."""
    return Path(__file__).resolve().parents[1] / "configs" / "scenarios" / f"probe_{steering}.toml"


def with_dynamics(scn: Scenario, kind: str) -> Scenario:
    """The scenario with its rover's response ("scenario": unchanged) or the firmware's: the
    probe-fitted speed and steering loops and its stops (the demand ramp and the coasting lag
    together, ``RESPONSE_FIELDS``). What the navigator is told stays the world's (its dec_v
    becomes ``nav_dec_v``; a car's ``nav_min_speed`` is ArduPilot's ATC_STOP_SPEED, as the
    service reads it), and with "firmware" its stop lag is the one the service's stop monitor
    measures on the vehicle (:func:`sitl.world.stop_lag`, up to the next 0.05 s)."""
    if kind not in DYNAMICS:
        raise ScenarioError(scn.path or "<scenario>", "dynamics", f"must be one of {', '.join(DYNAMICS)}")
    if kind == "scenario":
        return scn
    from dataclasses import replace
    fitted = load_scenario(probe_scenario(scn.rover.steering)).rover
    r = scn.rover
    rover = replace(r, nav_dec_v=r.nav_dec_v or r.dec_v, **{k: getattr(fitted, k) for k in RESPONSE_FIELDS})
    # the firmware ramps its turn-rate demand at ATC_STR_ACC_MAX, and the service lowers the
    # navigator's acc_w and dec_w to it (read at link-up): the rover's and the navigator's alike
    rover = replace(rover, acc_w=min(r.acc_w, fitted.acc_w), dec_w=min(r.dec_w, fitted.dec_w))
    if r.steering == "car":
        # the service on ArduPilot's car raises its min_speed to ATC_STOP_SPEED (read at link-up)
        rover = replace(rover, nav_min_speed=max(r.nav_min_speed, ARDUPILOT_STOP_SPEED))
    if kind == "firmware":
        from sitl.world import stop_lag
        lag = stop_lag(rover, rover.nav_dec_v)
        rover = replace(rover, nav_stop_lag_s=round(math.ceil(lag / 0.05 - 1e-6) * 0.05, 2))
    return replace(scn, rover=rover)


def load_scenario(path: str | os.PathLike) -> Scenario:
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(p, "file", "no such scenario file")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(p, "file", f"not valid TOML: {e}") from None
    return parse_scenario(doc, p, p.parent)

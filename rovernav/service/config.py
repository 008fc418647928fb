"""Service configuration: TOML -> typed, validated dataclasses.

Every problem fails at start with the key path and the reason (:class:`ConfigError`): unknown
keys, wrong types, out-of-range values, missing required keys. Ranges live next to the fields
(``field(metadata={"min": ..., "max": ..., "choices": ...})``).
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path


class ConfigError(ValueError):
    def __init__(self, key: str, problem: str, path: str | None = None) -> None:
        self.key, self.problem = key, problem
        super().__init__(f"{path + ': ' if path else ''}{key}: {problem}")


def _f(default, **meta):
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class VehicleConfig:
    name: str = _f("rover1")
    autopilot: str = _f("ardupilot", choices=("ardupilot", "px4"))
    # kinematics: "skid" turns in place; "car" (Ackermann, ArduPilot's default frame) turns no
    # tighter than min_turn_radius_m (ArduPilot's TURN_RADIUS) and not at all standing still
    steering: str = _f("skid", choices=("skid", "car"))
    min_turn_radius_m: float = _f(0.9, min=0.05, max=50.0)
    # car: scale the yaw rate sent by the measured shortfall of the autopilot's turn-rate loop
    yaw_rate_compensation: bool = _f(True)
    mavlink: str = _f("udpin:0.0.0.0:14550")
    source_system: int = _f(1, min=1, max=255)           # our system id: the vehicle's, as companions do
    source_component: int = _f(191, min=1, max=255)      # MAV_COMP_ID_ONBOARD_COMPUTER
    control_rate_hz: float = _f(20.0, min=10.0, max=50.0)
    pose_timeout_s: float = _f(0.5, min=0.05, max=5.0)
    heartbeat_timeout_s: float = _f(3.0, min=0.5, max=30.0)
    # the controller plans from the pose predicted one link round trip (TIMESYNC) ahead; 0 = off
    max_latency_compensation_s: float = _f(0.5, min=0.0, max=2.0)
    # how long the vehicle keeps its present motion before a new setpoint takes effect (its speed
    # and steering loops' lag): the controller plans from the pose predicted that far ahead, on
    # top of the link latency (the firmware's car: about 0.4 s, see python -m sitl.probe)
    response_time_s: float = _f(0.0, min=0.0, max=2.0)
    # read the autopilot's own speed ramps and turn-rate cap (ArduPilot: ATC_ACCEL_MAX,
    # ATC_DECEL_MAX, ATC_STR_RAT_MAX) at every link-up and lower limits.acc_v, dec_v and w_max to
    # them where they are lower (logged): the vehicle cannot brake harder than its autopilot lets
    # it; and raise a car's limits.min_speed to its ATC_STOP_SPEED
    autopilot_limits: bool = _f(True)
    allow_mode_change: bool = _f(False)
    allow_arm: bool = _f(False)
    # the autopilot's system id; 0: the first autopilot heard (then kept: a second autopilot that
    # appears later is counted and ignored, never followed)
    target_system: int = _f(0, min=0, max=255)
    # MAVLink 2 signing (rovernav.signing): with a key, unsigned and wrongly signed messages are
    # rejected and counted, and everything sent is signed
    signing_key_file: str = _f("")
    signing_key_format: str = _f("passphrase", choices=("passphrase", "hex", "raw"))
    # map frame (ENU) vs the autopilot's local NED frame: map = R(map_yaw) (east - e0, north - n0)
    # (rovernav.geometry.local_ned_to_map)
    ned_origin_north_m: float = _f(0.0)
    ned_origin_east_m: float = _f(0.0)
    map_yaw_rad: float = _f(0.0, min=-math.pi, max=math.pi)


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = _f("peer", choices=("peer", "client"))
    connect: list = _f([])
    listen: list = _f([])
    multicast_scouting: bool = _f(False)
    config_file: str = _f("")                             # a zenoh json5 file (TLS, ACL); overrides the above


@dataclass(frozen=True)
class MapConfig:
    # the loaded map; "" with fence = true: the autopilot's fence alone gives the map (its
    # inclusion regions' bounding box plus fence_margin_m, at resolution_m; free inside the
    # fence, an obstacle outside)
    file: str = _f("")
    resolution_m: float = _f(0.1, min=0.01, max=5.0)
    fence_margin_m: float = _f(1.0, min=0.0, max=100.0)
    robot_radius_m: float = _f(0.3, min=0.01, max=5.0)
    plan_margin_m: float = _f(0.4, min=0.0, max=5.0)
    # the autopilot's geofence (downloaded at link up and every fence_poll_s): outside an
    # inclusion fence and inside an exclusion one are obstacles
    fence: bool = _f(True)
    fence_poll_s: float = _f(10.0, min=1.0, max=3600.0)


@dataclass(frozen=True)
class PlannerSection:
    planner: str = _f("improved", choices=("classic", "improved"))
    replan_deviation_m: float = _f(2.0, min=0.2, max=50.0)
    # replans (for a blocked path, a deviation, the local planner's request) at most this often
    replan_min_interval_s: float = _f(1.0, min=0.0, max=60.0)
    max_goal_distance_m: float = _f(500.0, min=1.0, max=1e5)
    # goals closer together in time are refused (counted): a flood must not keep the planner busy
    goal_min_interval_s: float = _f(1.0, min=0.0, max=3600.0)


@dataclass(frozen=True)
class LimitsConfig:
    v_min: float = _f(-0.3, min=-10.0, max=0.0)
    v_max: float = _f(1.0, min=0.01, max=20.0)
    w_max: float = _f(1.5, min=0.01, max=10.0)
    acc_v: float = _f(1.0, min=0.01, max=20.0)
    dec_v: float = _f(1.5, min=0.01, max=20.0)
    acc_w: float = _f(3.0, min=0.01, max=50.0)
    dec_w: float = _f(3.0, min=0.01, max=50.0)
    # how far beyond v^2 / (2 dec_v) the vehicle rolls after a stop, per m/s (s): its speed loop's
    # lag (ArduPilot Rover's car with rover.parm: 0.36 at dec_v 1). The local planner's rollouts
    # lag every slow-down by it, and a car's window and rollouts start from the speed demand last
    # sent (on the firmware's car 0.4 keeps it clear of walls and out of the depot's wrong aisle;
    # the firmware harness tells its car 0.4: README). The service measures it
    # on every stop (status kinematics.stop_lag_s) and warns when the vehicle stops later than
    # configured
    stop_lag_s: float = _f(0.0, min=0.0, max=5.0)
    # s: with stop_lag_s 0 (not known), the stop lag assumed until one measured on this vehicle is
    # kept (state.file; adopted from the next start, if higher than what is covered anyway). A
    # real vehicle stops late: ArduPilot's skid frame 0.24-0.31 s on its own SITL with its default
    # speed loop, its car 0.36-0.4 (set 0.4 for a car); untold, the skid's first runs behind a
    # walker who turned back touched him (README). 0: off (nothing assumed)
    unmeasured_stop_lag_s: float = _f(0.25, min=0.0, max=5.0)
    # the measured stop lag, once larger than stop_lag_s, becomes it (rollouts, goal approach and
    # the separation rule; logged). Off: the measured lag counts only in the separation rule
    adopt_stop_lag: bool = _f(False)
    # the stop lag measured on this vehicle in an earlier run (kept in state.file, against the
    # autopilot's speed-loop tuning), once larger than stop_lag_s, becomes it from the start, as
    # if told: no planner changes its model mid-drive. Off: it counts in the separation rule only
    adopt_kept_stop_lag: bool = _f(True)
    # m/s: the lowest nonzero speed demand the local planner sends (a slower one is a stop, unless
    # it is on the way up): ArduPilot's car does not hold a demand below ATC_STOP_SPEED (0.1 m/s),
    # told +-0.01 m/s in turn it crept 0.19 m in 20 s. vehicle.autopilot_limits raises a car's
    # to ATC_STOP_SPEED. 0: off
    min_speed: float = _f(0.0, min=0.0, max=1.0)
    # a stop the autopilot does not finish (the vehicle rolls on below min_speed, where it holds
    # no demand) is braked with a demand just above min_speed the other way, while it rolls
    # toward a track within 1.5 m and the way back is clear. Needs min_speed > 0
    creep_brake: bool = _f(True)


@dataclass(frozen=True)
class DwaSection:
    mode: str = _f("full", choices=("classic", "paper", "full"))
    goal_tolerance_m: float = _f(0.3, min=0.05, max=10.0)
    # samples of the dynamic window: at 20 Hz the window is only (acc + dec) / 20 wide, so 11 x 25
    # samples already space v by 0.0125 m/s and w by 0.025 rad/s
    n_v: int = _f(11, min=3, max=101)
    n_w: int = _f(25, min=3, max=201)
    # the separation rule (control.dwa.separation_speed): how late a track's turn toward the rover
    # is seen (DWAConfig's default). The rule also counts the configured and the measured stop lag
    separation_reaction_s: float = _f(0.3, min=0.0, max=2.0)
    # s: against the map, a rollout keeps this many seconds of its own speed clear beyond the
    # radius (a vehicle strays from its predicted arcs more the faster it goes; DWAConfig's default)
    wall_margin_s: float = _f(0.1, min=0.0, max=1.0)
    # behind a track walking away along the rover's heading, keep the room to get out
    # of its way should it turn back, not only to stop (a car: by an arc; DWAConfig.follow_clear)
    follow_clear: bool = _f(True)
    # ... and toward a lone track walking at the rover along its heading (DWAConfig.oncoming_clear)
    oncoming_clear: bool = _f(True)


@dataclass(frozen=True)
class TrackingSection:
    meas_std_m: float = _f(0.2, min=0.005, max=5.0)     # a detection's position std without a cov
    max_coast_s: float = _f(1.5, min=0.1, max=30.0)     # a track unseen this long is deleted
    # the time constant of a track's pace, the speed it may turn at the rover with (the separation rule)
    pace_memory_s: float = _f(2.0, min=0.1, max=60.0)


@dataclass(frozen=True)
class PerceptionSection:
    # range sensors (rovernav.perception): a 2D scan on Zenoh (rovernav/<vehicle>/scan) and the
    # autopilot's proximity over MAVLink. Proximity "off" by default: a lidar that feeds both the
    # autopilot and the scan topic would be seen twice
    scan: bool = _f(True)
    proximity: str = _f("off", choices=("off", "obstacle_distance", "distance_sensor"))
    scan_mount_x_m: float = _f(0.0, min=-10.0, max=10.0)          # the sensor on the rover: forward
    scan_mount_y_m: float = _f(0.0, min=-10.0, max=10.0)          # left
    scan_mount_yaw_rad: float = _f(0.0, min=-math.pi, max=math.pi)
    still_s: float = _f(2.0, min=0.2, max=60.0)        # a tracked object standing this long is in the map
    memory_s: float = _f(1.5, min=0.2, max=600.0)      # sensed cells not seen again for this long are forgotten


@dataclass(frozen=True)
class MissionSection:
    # drive the autopilot's mission (its NAV_WAYPOINT items, in order) once the link is up; a
    # Zenoh command {"cmd": "follow_mission"} on rovernav/<vehicle>/command does it on request
    follow: bool = _f(False)


@dataclass(frozen=True)
class SafetyConfig:
    # no obstacle observation for this long (vehicle seconds): speed limited to safe_speed
    detections_timeout_s: float = _f(1.0, min=0.1, max=30.0)
    safe_speed: float = _f(0.3, min=0.0, max=5.0)


@dataclass(frozen=True)
class StateConfig:
    # the active goal is kept here, so that a service restarted after a crash (systemd
    # Restart=on-failure) drives on to it without an operator, and the vehicle's stop lag as
    # measured (from the next run on it counts from the start, until the autopilot's speed loop
    # is retuned: service/state_file.py); "" keeps nothing
    file: str = _f("")
    resume_max_age_s: float = _f(600.0, min=0.0, max=86400.0)     # an older goal is not resumed


@dataclass(frozen=True)
class ServiceConfig:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    map: MapConfig = field(default_factory=MapConfig)
    planner: PlannerSection = field(default_factory=PlannerSection)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    dwa: DwaSection = field(default_factory=DwaSection)
    tracking: TrackingSection = field(default_factory=TrackingSection)
    perception: PerceptionSection = field(default_factory=PerceptionSection)
    mission: MissionSection = field(default_factory=MissionSection)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    state: StateConfig = field(default_factory=StateConfig)
    source: str = ""

    def as_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = {g.name: getattr(v, g.name) for g in fields(v)} if is_dataclass(v) else v
        return out


def _check(key: str, f, v, path):
    t = {"bool": bool, "int": int, "float": float, "str": str, "list": list}.get(f.type, f.type)
    meta = f.metadata
    if t is bool:
        if not isinstance(v, bool):
            raise ConfigError(key, f"must be true or false, got {v!r}", path)
    elif t is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(key, f"must be an integer, got {v!r}", path)
    elif t is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(key, f"must be a finite number, got {v!r}", path)
        v = float(v)
    elif t is str:
        if not isinstance(v, str):
            raise ConfigError(key, f"must be a string, got {v!r}", path)
    elif t is list:
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ConfigError(key, f"must be a list of strings, got {v!r}", path)
    if "min" in meta and v < meta["min"]:
        raise ConfigError(key, f"must be >= {meta['min']}, got {v}", path)
    if "max" in meta and v > meta["max"]:
        raise ConfigError(key, f"must be <= {meta['max']}, got {v}", path)
    if "choices" in meta and v not in meta["choices"]:
        raise ConfigError(key, f"must be one of {', '.join(meta['choices'])}, got {v!r}", path)
    return v


def parse_config(doc: dict, path: str | None = None, base: Path | None = None) -> ServiceConfig:
    sections = {f.name: f for f in fields(ServiceConfig) if f.name != "source"}
    for k in doc:
        if k not in sections:
            raise ConfigError(k, f"unknown section (allowed: {', '.join(sections)})", path)
    built = {}
    for name, sf in sections.items():
        cls = sf.default_factory().__class__
        sec = doc.get(name, {})
        if not isinstance(sec, dict):
            raise ConfigError(name, "must be a table", path)
        allowed = {f.name: f for f in fields(cls)}
        for k in sec:
            if k not in allowed:
                raise ConfigError(f"{name}.{k}", f"unknown key (allowed: {', '.join(allowed)})", path)
        kw = {}
        for k, f in allowed.items():
            if k in sec:
                kw[k] = _check(f"{name}.{k}", f, sec[k], path)
            elif f.metadata.get("required"):
                raise ConfigError(f"{name}.{k}", "required", path)
            elif f.default is MISSING and f.default_factory is MISSING:
                raise ConfigError(f"{name}.{k}", "required", path)
        built[name] = cls(**kw)
    cfg = ServiceConfig(**built, source=path or "")
    # cross-field checks and file references
    lim = cfg.limits
    from rovernav.control.dwa import DWAConfig, stoppable_speed
    if lim.v_max > stoppable_speed(lim.dec_v, DWAConfig().horizon_s):   # the DWA horizon must cover the braking time
        raise ConfigError("limits.dec_v", f"too small to brake from v_max={lim.v_max} within the 3 s horizon", path)
    if lim.min_speed >= lim.v_max:
        raise ConfigError("limits.min_speed", f"must be below v_max={lim.v_max}", path)
    if cfg.vehicle.autopilot == "px4":
        import importlib.util
        if importlib.util.find_spec("mavsdk") is None:
            raise ConfigError("vehicle.autopilot", "px4 needs the mavsdk package (pip install 'rovernav[px4]')", path)
    if cfg.safety.safe_speed > lim.v_max:
        raise ConfigError("safety.safe_speed", f"must be <= limits.v_max ({lim.v_max})", path)
    if cfg.map.file:
        _resolve_file(cfg.map, "file", "map.file", base, path, "no such map file")
    elif not cfg.map.fence:
        raise ConfigError("map.file", "required (or map.fence = true: the autopilot's fence then gives the map)", path)
    if cfg.vehicle.signing_key_file:
        from rovernav.signing import SigningKeyError, load_key
        if cfg.vehicle.autopilot != "ardupilot":
            raise ConfigError("vehicle.signing_key_file", "signing is supported with autopilot = ardupilot", path)
        _resolve_file(cfg.vehicle, "signing_key_file", "vehicle.signing_key_file", base, path, "no such key file")
        try:
            load_key(cfg.vehicle.signing_key_file, cfg.vehicle.signing_key_format)
        except SigningKeyError as e:
            raise ConfigError("vehicle.signing_key_file", str(e), path) from None
    if cfg.state.file:
        p = Path(cfg.state.file)
        if not p.is_absolute() and base is not None:
            p = (base / p).resolve()
        if not p.parent.is_dir():
            raise ConfigError("state.file", f"directory does not exist: {p.parent}", path)
        object.__setattr__(cfg.state, "file", str(p))
    if cfg.zenoh.config_file:
        _resolve_file(cfg.zenoh, "config_file", "zenoh.config_file", base, path, "no such file")
    for i, ep in enumerate(cfg.zenoh.connect + cfg.zenoh.listen):
        if "/" not in ep:
            raise ConfigError("zenoh.connect" if i < len(cfg.zenoh.connect) else "zenoh.listen",
                              f"endpoint {ep!r} must look like tcp/127.0.0.1:7447", path)
    return cfg


def _resolve_file(section, attr: str, key: str, base: Path | None, path, missing: str) -> None:
    """Make a file reference absolute (relative to the config file) and require it to exist."""
    p = Path(getattr(section, attr))
    if not p.is_absolute() and base is not None:
        p = (base / p).resolve()
    if not p.is_file():
        raise ConfigError(key, f"{missing}: {p}", path)
    object.__setattr__(section, attr, str(p))


def load_config(path: str | os.PathLike) -> ServiceConfig:
    p = Path(path)
    if not p.is_file():
        raise ConfigError("file", f"no such config file: {p}")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError("file", f"not valid TOML: {e}", str(p)) from None
    return parse_config(doc, str(p), p.parent)

"""The service's input checks, apart from its loop: Zenoh messages parsed into the core's types
(with every problem a counted reason), and the pose gate that tells motion from glitches.
Pure: no I/O, no clocks."""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from rovernav.geometry import latlon_to_ned
from rovernav.perception import Scan, scan_from_message
from rovernav.tracking import Detection

MAX_DETECTIONS = 512
MAX_PAYLOAD = 256 * 1024
MAX_GOAL_PAYLOAD = 4096


class Refused(ValueError):
    """A message that cannot be used: ``counter`` is what is counted, the text says why."""

    def __init__(self, counter: str, why: str) -> None:
        super().__init__(why)
        self.counter = counter


def parse_goal(payload: bytes, ekf_origin, ned_to_map) -> tuple[float, float]:
    """A goal message -> map (x, y). ``{"x", "y", "frame": "map"}`` or ``{"lat", "lon"}`` (through
    the vehicle's EKF origin ``(lat, lon)`` and ``ned_to_map(north, east, yaw)``)."""
    if len(payload) > MAX_GOAL_PAYLOAD:
        raise Refused("goal_malformed", f"payload larger than {MAX_GOAL_PAYLOAD} bytes")
    try:
        msg = json.loads(payload)
        if not isinstance(msg, dict):
            raise ValueError("goal must be a JSON object")
        if "lat" in msg or "lon" in msg:
            if ekf_origin is None:
                raise ValueError("lat/lon goal but the vehicle's EKF origin is not known yet")
            n, e = latlon_to_ned(float(msg["lat"]), float(msg["lon"]), ekf_origin)
            x, y, _ = ned_to_map(n, e, 0.0)
        else:
            if msg.get("frame", "map") != "map":
                raise ValueError(f"frame must be 'map', got {msg.get('frame')!r}")
            x, y = float(msg["x"]), float(msg["y"])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("goal coordinates must be finite")
    except (ValueError, KeyError, TypeError) as e:
        raise Refused("goal_malformed", str(e)) from None
    return x, y


@dataclass
class Observation:
    stamp: float
    detections: list[Detection]
    static_points: np.ndarray


def parse_detections(payload: bytes, rejected: Counter) -> Observation | None:
    """A ``obstacles/detections`` message; None (counted in ``rejected``) when unusable as a
    whole; a malformed detection or point list inside it is counted and dropped alone."""
    if len(payload) > MAX_PAYLOAD:
        rejected["detections_too_large"] += 1
        return None
    try:
        msg = json.loads(payload)
        stamp = float(msg["stamp"])
        if msg.get("frame") != "map":
            raise ValueError("frame")
        dets_in = msg["detections"]
        if not isinstance(dets_in, list) or not math.isfinite(stamp):
            raise ValueError("detections")
    except (ValueError, KeyError, TypeError):
        rejected["detections_malformed"] += 1
        return None
    dets = []
    for d in dets_in[:MAX_DETECTIONS]:
        try:
            cov = d.get("cov")
            dets.append(Detection(float(d["x"]), float(d["y"]), d.get("vx"), d.get("vy"), d.get("radius"),
                                  tuple(map(tuple, cov)) if cov is not None else None,
                                  str(d["id"]) if d.get("id") is not None else None))
        except (KeyError, TypeError, ValueError, AttributeError):
            rejected["detection_malformed"] += 1
    if len(dets_in) > MAX_DETECTIONS:
        rejected["too_many"] += len(dets_in) - MAX_DETECTIONS
    pts = msg.get("static_points") or []
    try:
        pts = np.asarray(pts, float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
    except (ValueError, TypeError):
        rejected["static_points_malformed"] += 1
        pts = np.zeros((0, 2))
    return Observation(stamp, dets, pts)


def parse_scan(payload: bytes, rejected: Counter) -> Scan | None:
    """A ``scan`` message (docs/messages.md); None, counted in ``rejected``, when unusable."""
    if len(payload) > MAX_PAYLOAD:
        rejected["scan_too_large"] += 1
        return None
    try:
        return scan_from_message(json.loads(payload))
    except (ValueError, TypeError):
        rejected["scan_malformed"] += 1
        return None


class PoseGate:
    """Tells motion from glitches in the pose stream. :meth:`check` returns ``"ok"``, a counter
    name for a pose to drop (``pose_out_of_order``, ``pose_time_backwards``, ``pose_jump``), or
    ``"restarted"`` / ``"relocated"`` when a run of poses agrees on a new clock or place.

    A pose that moved more than JUMP_SLACK_M + JUMP_SPEED * min(dt, JUMP_DT_CAP) since the last
    accepted one is a jump, not motion (the cap keeps a run of jumped poses from becoming
    "consistent" just because the accepted pose ages; after a long gap the run rule takes over)."""

    JUMP_SLACK_M = 1.0
    JUMP_SPEED = 10.0           # m/s: far above any rover, far below a glitch
    JUMP_DT_CAP = 0.2
    RELOCATE_AFTER = 10         # consistent poses at the new place before it is believed

    def __init__(self) -> None:
        self._run: list = []

    @classmethod
    def consistent(cls, a, b) -> bool:
        dt = b.t_vehicle - a.t_vehicle
        return dt > 0 and math.hypot(b.x - a.x, b.y - a.y) <= cls.JUMP_SLACK_M + cls.JUMP_SPEED * min(dt, cls.JUMP_DT_CAP)

    def check(self, prev, pose) -> str:
        if prev is None:
            self._run.clear()
            return "ok"
        if prev.t_vehicle - 1.0 <= pose.t_vehicle <= prev.t_vehicle:
            return "pose_out_of_order"          # late, duplicated or reordered on the link
        back = pose.t_vehicle < prev.t_vehicle
        if not back and self.consistent(prev, pose):
            self._run.clear()
            return "ok"
        # a clock far behind or a position far away: one such frame is dropped; a run of them
        # that agree with each other is the autopilot restarting (clock behind) or resetting its
        # position estimate (EKF reset, GPS glitch recovered): believe it then, rather than hold
        if self._run and not self.consistent(self._run[-1], pose):
            self._run.clear()
        self._run.append(pose)
        if len(self._run) < self.RELOCATE_AFTER:
            return "pose_time_backwards" if back else "pose_jump"
        self._run.clear()
        return "restarted" if back else "relocated"

"""ArduPilot Rover on the wire: the MAVLink protocol logic of the SITL stub (no sockets).

:class:`ArduRover` consumes decoded MAVLink messages (:meth:`handle`) and produces the messages
the vehicle sends (:meth:`handle` replies, :meth:`periodic` streams); :meth:`control` turns the
active GUIDED target into a (v, w) command for the world's rover. Time is an argument (the
simulation time, so ``time_boot_ms`` stays consistent at any speed-up).

Semantics follow ArduPilot Rover's ``GCS_MAVLink_Rover.cpp`` and ``mode_guided.cpp`` as
observed on real Rover SITL: system 1 / component 1, Rover mode numbers, SET_POSITION_TARGET_LOCAL_NED
only in GUIDED, acceleration bits must be set to ignore, speed clipped to WP_SPEED, and the
guided velocity target times out after GUID_TIMEOUT (3 s) with the STATUSTEXT
"target not received last 3secs, stopping".

Frames: the world is ENU (x east, y north, yaw CCW from east); MAVLink local frames are NED with
the EKF origin at the map origin. The conversion happens here, at the link boundary.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
         "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15, "INITIALISING": 16}
MODE_NAMES = {v: k for k, v in MODES.items()}
EARTH_R = 6378137.0

# streamed messages and their default rates (Hz); 0 = off until requested
STREAMS = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.1,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.1,
}
# REQUEST_DATA_STREAM groups (ArduPilot's mapping, reduced to what the stub sends)
DATA_STREAMS = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT),
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (mav.MAVLINK_MSG_ID_SYSTEM_TIME,),
}
DATA_STREAMS[mav.MAV_DATA_STREAM_ALL] = tuple(m for g in DATA_STREAMS.values() for m in g)

PARAMS = {  # name: (default, MAV_PARAM_TYPE)
    "SYSID_THISMAV": (1.0, mav.MAV_PARAM_TYPE_INT16),
    "WP_SPEED": (2.0, mav.MAV_PARAM_TYPE_REAL32),
    "CRUISE_SPEED": (2.0, mav.MAV_PARAM_TYPE_REAL32),
    "GUID_TIMEOUT": (3.0, mav.MAV_PARAM_TYPE_REAL32),
    "ARMING_CHECK": (1.0, mav.MAV_PARAM_TYPE_INT32),
    "WP_RADIUS": (2.0, mav.MAV_PARAM_TYPE_REAL32),
    "ATC_STR_RAT_MAX": (120.0, mav.MAV_PARAM_TYPE_REAL32),
    # deg/s^2: the turn-rate demand's ramp, both ways (its spec's acc_w and dec_w: the smaller)
    "ATC_STR_ACC_MAX": (120.0, mav.MAV_PARAM_TYPE_REAL32),
    "ATC_ACCEL_MAX": (1.0, mav.MAV_PARAM_TYPE_REAL32),     # the rover's demand ramps (its spec's
    "ATC_DECEL_MAX": (0.0, mav.MAV_PARAM_TYPE_REAL32),     # acc_v and dec_v; 0: as ATC_ACCEL_MAX)
    # 0: the stub holds every speed demand it is given (ArduPilot's 0.1 m/s is where its speed
    # loop stops holding one; the stub does not model that)
    "ATC_STOP_SPEED": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "TURN_RADIUS": (0.9, mav.MAV_PARAM_TYPE_REAL32),
    # the speed loop's tuning, as ardurover (car and skid) reports it. Only reported: the stub's
    # speed response is its spec's (lag_s, speed_i, ...); the service keeps a measured stop lag
    # against these, and a change to one makes it measure the lag again
    "ATC_SPEED_P": (0.1, mav.MAV_PARAM_TYPE_REAL32),
    "ATC_SPEED_I": (0.2, mav.MAV_PARAM_TYPE_REAL32),
    "ATC_SPEED_D": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "ATC_SPEED_FF": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "ATC_BRAKE": (1.0, mav.MAV_PARAM_TYPE_INT8),
}

ACC_IGNORE = (mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
              | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
POS_IGNORE = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
              | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VEL_IGNORE = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
              | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class GuidedTarget:
    kind: str                 # "rate" (speed + turn rate), "heading" (speed + heading), "position"
    speed: float = 0.0        # m/s, signed (negative: reverse)
    turn_rate: float = 0.0    # rad/s, NED (positive clockwise seen from above)
    yaw_ned: float = 0.0      # rad
    north: float = 0.0        # m, target position in the local NED frame
    east: float = 0.0
    t: float = 0.0


@dataclass
class Counters:
    received: Counter = field(default_factory=Counter)
    other_system: int = 0
    bad_data: int = 0
    unknown: int = 0


class ArduRover:
    """The vehicle as a MAVLink peer. ``rover`` is the world's rover (x, y, yaw, v, w in ENU)."""

    def __init__(self, rover, *, home=(47.397742, 8.545594, 488.0), sysid: int = 1, compid: int = 1,
                 v_max: float = 1.0, w_max: float = 1.5, pose_fn=None) -> None:
        self.rover = rover
        self.pose_fn = pose_fn          # () -> (x, y, yaw, v, w), e.g. the world's noisy pose
        self.home = home
        self.sysid, self.compid = sysid, compid
        self.v_max, self.w_max = v_max, w_max
        self.mode = MODES["HOLD"]
        self.armed = False
        self.params = {k: v for k, (v, _) in PARAMS.items()}
        self.params["SYSID_THISMAV"] = float(sysid)
        spec = getattr(rover, "spec", None)
        if spec is not None and getattr(spec, "steering", "skid") == "car":
            self.params["TURN_RADIUS"] = float(spec.min_turn_radius_m)
        if spec is not None and hasattr(spec, "acc_v"):
            self.params["ATC_ACCEL_MAX"] = float(spec.acc_v)
            self.params["ATC_DECEL_MAX"] = 0.0 if spec.dec_v == spec.acc_v else float(spec.dec_v)
        if spec is not None and hasattr(spec, "acc_w"):
            self.params["ATC_STR_ACC_MAX"] = math.degrees(min(spec.acc_w, spec.dec_w))
        self.intervals = {m: (1.0 / r if r > 0 else 0.0) for m, r in STREAMS.items()}
        self._next = {m: 0.0 for m in STREAMS}
        self.target: GuidedTarget | None = None
        self._timeout_reported = False
        self.counters = Counters()
        self.gcs_heartbeat_t: float | None = None
        # the fence, as ArduPilot stores it: MISSION_ITEM_INT fields (command, param1, lat e7,
        # lon e7) served and replaced with the mission protocol (MAV_MISSION_TYPE_FENCE)
        # ... and the mission (MAV_MISSION_TYPE_MISSION; item 0 is home, as in ArduPilot)
        self.plans: dict[int, list[tuple[int, float, int, int]]] = {mav.MAV_MISSION_TYPE_MISSION: [],
                                                                     mav.MAV_MISSION_TYPE_FENCE: []}
        self._upload: dict | None = None

    @property
    def fence(self) -> list:
        return self.plans[mav.MAV_MISSION_TYPE_FENCE]

    def set_fence_map(self, regions) -> None:
        """Load a fence given in the map frame: ("inclusion" | "exclusion", [(x, y), ...]) for a
        polygon, or (kind, (x, y, r)) for a circle (map ENU at the EKF origin, the map origin)."""
        items = []
        for kind, shape in regions:
            inc = kind == "inclusion"
            if len(shape) == 3 and not hasattr(shape[0], "__len__"):
                x, y, r = shape
                lat, lon = self.latlon(y, x)
                items.append((5003 if inc else 5004, float(r), int(round(lat * 1e7)), int(round(lon * 1e7))))
            else:
                for x, y in shape:
                    lat, lon = self.latlon(y, x)
                    items.append((5001 if inc else 5002, float(len(shape)), int(round(lat * 1e7)), int(round(lon * 1e7))))
        self.plans[mav.MAV_MISSION_TYPE_FENCE] = items
    # -- helpers ----------------------------------------------------------------------------
    @staticmethod
    def _ms(t: float) -> int:
        return int(t * 1000) & 0xFFFFFFFF

    def _ack(self, cmd: int, result: int):
        return mav.MAVLink_command_ack_message(cmd, result, 0, 0, 0, 0)

    def _text(self, text: str, severity=mav.MAV_SEVERITY_INFO):
        """STATUSTEXT, chunked like ArduPilot when longer than the 50-byte field (MAVLink 2 id and
        chunk_seq; the last chunk is shorter than 50 bytes or padded with a NUL)."""
        raw = text.encode()
        if len(raw) <= 50:
            return [mav.MAVLink_statustext_message(severity, raw, 0, 0)]
        self._text_id = getattr(self, "_text_id", 0) % 65535 + 1
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")
        return [mav.MAVLink_statustext_message(severity, c, self._text_id, k) for k, c in enumerate(chunks)]

    def _param_msg(self, name: str):
        names = list(self.params)
        return mav.MAVLink_param_value_message(name.encode(), float(self.params[name]), PARAMS[name][1],
                                               len(names), names.index(name))

    def ned(self) -> tuple[float, float, float, float, float, float]:
        """north, east, yaw_ned, vn, ve, yaw rate (NED) of the rover (as measured when a
        ``pose_fn`` is given: the scenario's pose noise)."""
        r = self.rover
        x, y, yaw, v, w = self.pose_fn() if self.pose_fn else (r.x, r.y, r.yaw, r.v, r.w)
        yaw_ned = _wrap(math.pi / 2 - yaw)
        return y, x, yaw_ned, v * math.sin(yaw), v * math.cos(yaw), -w

    def latlon(self, north: float, east: float) -> tuple[float, float]:
        lat0, lon0, _ = self.home
        lat = lat0 + math.degrees(north / EARTH_R)
        lon = lon0 + math.degrees(east / (EARTH_R * math.cos(math.radians(lat0))))
        return lat, lon

    def heartbeat(self):
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode == MODES["GUIDED"] or self.mode == MODES["AUTO"]:
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        state = mav.MAV_STATE_STANDBY if self.mode == MODES["HOLD"] or not self.armed else mav.MAV_STATE_ACTIVE
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                             self.mode, state, 3)

    def message(self, msg_id: int, t: float):
        """Build one message by id, or None if the stub does not provide it."""
        n, e, yaw, vn, ve, yr = self.ned()
        lat, lon = self.latlon(n, e)
        ms = self._ms(t)
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if msg_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.MAVLink_local_position_ned_message(ms, n, e, 0.0, vn, ve, 0.0)
        if msg_id == mav.MAVLINK_MSG_ID_ATTITUDE:
            return mav.MAVLink_attitude_message(ms, 0.0, 0.0, yaw, 0.0, 0.0, yr)
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            hdg = int(round(math.degrees(yaw) % 360 * 100)) % 36000
            return mav.MAVLink_global_position_int_message(ms, int(lat * 1e7), int(lon * 1e7),
                                                           int(self.home[2] * 1000), 0, int(vn * 100),
                                                           int(ve * 100), 0, hdg)
        if msg_id == mav.MAVLINK_MSG_ID_VFR_HUD:
            return mav.MAVLink_vfr_hud_message(abs(self.rover.v), abs(self.rover.v), int(math.degrees(yaw) % 360),
                                               0, self.home[2], 0.0)
        if msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_AHRS)
            return mav.MAVLink_sys_status_message(sensors, sensors, sensors, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0)
        if msg_id == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            return mav.MAVLink_system_time_message(int(t * 1e6), ms)
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            return mav.MAVLink_gps_raw_int_message(int(t * 1e6), 3, int(lat * 1e7), int(lon * 1e7),
                                                   int(self.home[2] * 1000), 80, 120, int(abs(self.rover.v) * 100),
                                                   int(math.degrees(yaw) % 360 * 100), 12)
        if msg_id == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return mav.MAVLink_gps_global_origin_message(int(self.home[0] * 1e7), int(self.home[1] * 1e7),
                                                         int(self.home[2] * 1000), int(t * 1e6))
        if msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return mav.MAVLink_home_position_message(int(self.home[0] * 1e7), int(self.home[1] * 1e7),
                                                     int(self.home[2] * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0,
                                                     int(t * 1e6))
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
            return mav.MAVLink_autopilot_version_message(caps, 0x04060000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                         0, 0, 0x524F5645, [0] * 18)
        return None

    # -- inbound ----------------------------------------------------------------------------
    def handle(self, msg, t: float) -> list:
        """Apply one decoded message; return the replies."""
        name = msg.get_type()
        if name == "BAD_DATA":
            self.counters.bad_data += 1
            return []
        tgt = getattr(msg, "target_system", None)
        if tgt is not None and tgt not in (0, self.sysid):
            self.counters.other_system += 1
            return []
        self.counters.received[name] += 1
        h = getattr(self, "_on_" + name.lower(), None)
        if h is None:
            self.counters.unknown += 1
            return []
        return h(msg, t) or []

    def _on_timesync(self, msg, t):
        """As ArduPilot: a request (tc1 == 0) is answered with our clock (ns since boot of
        simulated time) in tc1 and the request's ts1 echoed, so the sender can measure the
        round trip."""
        if msg.tc1 == 0:
            return [mav.MAVLink_timesync_message(int(t * 1e9) + 1, msg.ts1)]
        return []

    def _on_heartbeat(self, msg, t):
        if msg.type == mav.MAV_TYPE_GCS or msg.type == mav.MAV_TYPE_ONBOARD_CONTROLLER:
            self.gcs_heartbeat_t = t

    def _set_mode(self, custom: int) -> bool:
        if custom not in MODE_NAMES or custom == MODES["INITIALISING"]:
            return False
        if custom != self.mode:
            self.target = None          # a new mode starts without a stale guided target
        self.mode = custom
        return True

    def _on_set_mode(self, msg, t):
        ok = bool(msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self._set_mode(int(msg.custom_mode))
        return [self._ack(mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED)]

    def _on_command_int(self, msg, t):
        return self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4,
                                           float(msg.x), float(msg.y), msg.z], t)

    def _on_command_long(self, msg, t):
        return self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                           msg.param6, msg.param7], t)

    def _command(self, cmd: int, p: list, t: float) -> list:
        A, D, F, U = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_FAILED, mav.MAV_RESULT_UNSUPPORTED
        # unused parameters may be NaN (MAVSDK sends them so); used ones must be finite
        used = {mav.MAV_CMD_DO_SET_MODE: 2, mav.MAV_CMD_SET_MESSAGE_INTERVAL: 2, mav.MAV_CMD_GET_MESSAGE_INTERVAL: 1,
                mav.MAV_CMD_REQUEST_MESSAGE: 1, mav.MAV_CMD_COMPONENT_ARM_DISARM: 1}.get(cmd, 0)
        if not all(math.isfinite(x) for x in p[:used]):
            return [self._ack(cmd, D)]
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                if self.mode == MODES["INITIALISING"]:
                    return [self._ack(cmd, F)]
                self.armed = True
                return [self._ack(cmd, A), *self._text("Arming motors")]
            if p[0] == 0.0:
                self.armed = False
                self.target = None
                return [self._ack(cmd, A), *self._text("Disarming motors")]
            return [self._ack(cmd, D)]
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [self._ack(cmd, D)]
            return [self._ack(cmd, A if self._set_mode(int(p[1])) else D)]
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(p[0]), p[1]
            if mid not in STREAMS or not math.isfinite(us):
                return [self._ack(cmd, D)]
            if us < 0:
                self.intervals[mid] = 0.0
            elif us == 0:
                r = STREAMS[mid]
                self.intervals[mid] = 1.0 / r if r > 0 else 0.0
            else:
                self.intervals[mid] = us / 1e6
            self._next[mid] = t
            return [self._ack(cmd, A)]
        if cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if mid not in STREAMS:
                return [self._ack(cmd, D)]
            iv = self.intervals[mid]
            return [self._ack(cmd, A), mav.MAVLink_message_interval_message(mid, int(iv * 1e6) if iv > 0 else -1)]
        if cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES \
                else int(p[0]) if math.isfinite(p[0]) else -1
            m = self.message(mid, t)
            if m is None:
                return [self._ack(cmd, D)]
            return [self._ack(cmd, A), m]
        return [self._ack(cmd, U)]

    def _on_request_data_stream(self, msg, t):
        ids = DATA_STREAMS.get(msg.req_stream_id)
        if ids is None:
            return []
        for mid in ids:
            self.intervals[mid] = (1.0 / msg.req_message_rate) if msg.start_stop and msg.req_message_rate > 0 else 0.0
            self._next[mid] = t
        return []

    def _on_param_request_list(self, msg, t):
        return [self._param_msg(n) for n in self.params]

    def _on_param_request_read(self, msg, t):
        names = list(self.params)
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return []
            name = names[msg.param_index]
        return [self._param_msg(name)] if name in self.params else []

    def _on_param_set(self, msg, t):
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name not in self.params or not math.isfinite(msg.param_value):
            return []
        v = float(msg.param_value)
        if name in ("WP_SPEED", "CRUISE_SPEED", "GUID_TIMEOUT", "ATC_ACCEL_MAX", "ATC_DECEL_MAX",
                    "ATC_STR_ACC_MAX") and v < 0:
            return [self._param_msg(name)]             # refused: echo the unchanged value
        self.params[name] = v
        spec = getattr(self.rover, "spec", None)
        if name in ("ATC_ACCEL_MAX", "ATC_DECEL_MAX") and spec is not None and hasattr(spec, "acc_v"):
            # the rover's demand ramps follow (0: no limit, as the firmware)
            from dataclasses import replace
            acc = self.params["ATC_ACCEL_MAX"] or 1e3
            self.rover.spec = replace(spec, acc_v=acc, dec_v=self.params["ATC_DECEL_MAX"] or acc)
        if name == "ATC_STR_ACC_MAX" and spec is not None and hasattr(spec, "acc_w"):
            from dataclasses import replace
            acc = math.radians(v) if v > 0 else 1e3
            self.rover.spec = replace(spec, acc_w=acc, dec_w=acc)
        return [self._param_msg(name)]

    def _on_mission_request_list(self, msg, t):
        kind = getattr(msg, "mission_type", 0)
        n = len(self.plans.get(kind, []))
        return [mav.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), n, kind)]

    def _fence_item(self, msg):
        seq, kind = msg.seq, getattr(msg, "mission_type", 0)
        items = self.plans.get(kind)
        if items is None or not 0 <= seq < len(items):
            return [mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                    mav.MAV_MISSION_INVALID_SEQUENCE, kind)]
        cmd, p1, lat, lon = items[seq]
        frame = mav.MAV_FRAME_GLOBAL if kind == mav.MAV_MISSION_TYPE_FENCE else mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        return [mav.MAVLink_mission_item_int_message(msg.get_srcSystem(), msg.get_srcComponent(), seq, frame, cmd,
                                                     0, 1, p1, 0, 0, 0, lat, lon, 0.0, kind)]

    def _on_mission_request_int(self, msg, t):
        return self._fence_item(msg)

    def _on_mission_request(self, msg, t):
        return self._fence_item(msg)

    def _on_mission_count(self, msg, t):
        """A ground station uploads a fence or a mission: ask for each item in turn (as
        ArduPilot does), ACK when all are in."""
        kind = getattr(msg, "mission_type", 0)
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind not in self.plans:
            return [mav.MAVLink_mission_ack_message(*peer, mav.MAV_MISSION_UNSUPPORTED, kind)]
        if msg.count == 0:
            self.plans[kind] = []
            return [mav.MAVLink_mission_ack_message(*peer, mav.MAV_MISSION_ACCEPTED, kind)]
        self._upload = {"type": kind, "count": msg.count, "items": {}, "peer": peer}
        return [mav.MAVLink_mission_request_int_message(*peer, 0, kind)]

    def _on_mission_item_int(self, msg, t):
        up = self._upload
        if up is None or getattr(msg, "mission_type", 0) != up["type"]:
            return []
        up["items"][msg.seq] = (msg.command, float(msg.param1), int(msg.x), int(msg.y))
        missing = [k for k in range(up["count"]) if k not in up["items"]]
        if missing:
            return [mav.MAVLink_mission_request_int_message(*up["peer"], missing[0], up["type"])]
        self.plans[up["type"]] = [up["items"][k] for k in range(up["count"])]
        self._upload = None
        return [mav.MAVLink_mission_ack_message(*up["peer"], mav.MAV_MISSION_ACCEPTED, up["type"])]

    def _on_mission_ack(self, msg, t):
        return []

    def _on_set_position_target_local_ned(self, msg, t):
        if self.mode != MODES["GUIDED"]:
            return []
        frame = msg.coordinate_frame
        if frame not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                         mav.MAV_FRAME_BODY_OFFSET_NED):
            return []
        m = msg.type_mask
        pos_ign = bool(m & mav.POSITION_TARGET_TYPEMASK_X_IGNORE)
        vel_ign = bool(m & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE)
        acc_ign = bool(m & mav.POSITION_TARGET_TYPEMASK_AX_IGNORE)
        yaw_ign = bool(m & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
        rate_ign = bool(m & mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        vals = (msg.x, msg.y, msg.vx, msg.vy, msg.yaw, msg.yaw_rate)
        if not all(math.isfinite(v) for v in vals):
            return []
        n, e, yaw_now, _, _, _ = self.ned()
        body = frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
        if not acc_ign:
            return self._text("Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask")
        if not pos_ign:
            if body:
                tn = n + msg.x * math.cos(yaw_now) - msg.y * math.sin(yaw_now)
                te = e + msg.x * math.sin(yaw_now) + msg.y * math.cos(yaw_now)
            elif frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
                tn, te = n + msg.x, e + msg.y
            else:
                tn, te = msg.x, msg.y
            self.target = GuidedTarget("position", north=tn, east=te, t=t)
            return []
        wp_speed = self.params["WP_SPEED"]
        speed, yaw_t = 0.0, 0.0
        if not vel_ign:
            speed = min(math.hypot(msg.vx, msg.vy), wp_speed)
            yaw_t = math.atan2(msg.vy, msg.vx) + (yaw_now if body else 0.0)
        if not yaw_ign:
            yaw_t = msg.yaw + (yaw_now if body else 0.0)
        direction = -1.0 if (not vel_ign and (not yaw_ign or not rate_ign) and msg.vx < 0) else 1.0
        if not vel_ign and rate_ign:
            self.target = GuidedTarget("heading", speed=direction * speed, yaw_ned=_wrap(yaw_t), t=t)
        elif not vel_ign and yaw_ign and not rate_ign:
            self.target = GuidedTarget("rate", speed=direction * speed, turn_rate=msg.yaw_rate, t=t)
        elif vel_ign and not yaw_ign and rate_ign:
            self.target = GuidedTarget("heading", speed=0.0, yaw_ned=_wrap(yaw_t), t=t)
        elif vel_ign and yaw_ign and not rate_ign:
            self.target = GuidedTarget("rate", speed=0.0, turn_rate=msg.yaw_rate, t=t)
        self._timeout_reported = False
        return []

    # -- outbound ---------------------------------------------------------------------------
    def periodic(self, t: float) -> list:
        out = []
        for mid, iv in self.intervals.items():
            if iv <= 0 or t + 1e-9 < self._next[mid]:
                continue
            m = self.message(mid, t)
            if m is not None:
                out.append(m)
            self._next[mid] = max(self._next[mid] + iv, t - iv)   # keep the rate, never burst
        return out

    def control(self, t: float) -> tuple[tuple[float, float], list]:
        """(v, w) in ENU for the rover now, and any STATUSTEXT to send."""
        msgs = []
        if not self.armed or self.mode != MODES["GUIDED"] or self.target is None:
            return (0.0, 0.0), msgs
        tg = self.target
        if tg.kind in ("rate", "heading") and t - tg.t > self.params["GUID_TIMEOUT"]:
            if not self._timeout_reported:
                msgs += self._text(f"target not received last {self.params['GUID_TIMEOUT']:.0f}secs, stopping")
                self._timeout_reported = True
            return (0.0, 0.0), msgs
        n, e, yaw_now, _, _, _ = self.ned()
        if tg.kind == "rate":
            return (tg.speed, -tg.turn_rate), msgs
        if tg.kind == "heading":
            err = _wrap(tg.yaw_ned - yaw_now)
            w_ned = max(-self.w_max, min(self.w_max, 2.0 * err))
            return (tg.speed * max(0.0, math.cos(err)), -w_ned), msgs
        dn, de = tg.north - n, tg.east - e
        dist = math.hypot(dn, de)
        if dist < 0.3:
            return (0.0, 0.0), msgs
        err = _wrap(math.atan2(de, dn) - yaw_now)
        w_ned = max(-self.w_max, min(self.w_max, 2.0 * err))
        v = min(self.params["WP_SPEED"], self.v_max, math.sqrt(dist)) * max(0.0, math.cos(err))
        return (v, -w_ned), msgs

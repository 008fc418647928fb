"""MAVLink adapter (pymavlink): the one place where NED meets the map frame.

A reader thread receives messages and hands typed events to a callback (the service posts them
into its event loop); senders are thread-safe. The adapter keeps the vehicle's state (mode, armed,
system status, EKF origin, last heartbeat) and builds map-frame poses from LOCAL_POSITION_NED +
ATTITUDE, stamped with the vehicle's ``time_boot_ms`` (so SITL speed-up works) and with the local
monotonic arrival time (for staleness watchdogs).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from pymavlink import mavutil

from rovernav.geometry import local_ned_to_map

ARDUPILOT_GUIDED = 15
VEL_YAWRATE_MASK = 1511        # BODY_NED: use vx and yaw_rate; ignore position, vy/vz, accelerations, yaw
# LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS; streams the service does not read
# (VFR_HUD 74, GPS_RAW_INT 24) are switched off (-1) to save the parsing
STREAMS = {32: 20.0, 30: 20.0, 33: 2.0, 1: 1.0, 74: -1, 24: -1}


@dataclass
class Pose:
    x: float
    y: float
    yaw: float
    v: float
    w: float
    t_vehicle: float           # s, vehicle time (time_boot_ms)
    t_local: float             # s, local monotonic arrival time


@dataclass
class VehicleState:
    connected: bool = False
    last_heartbeat: float = 0.0          # local monotonic
    mode: int = -1
    armed: bool = False
    system_status: int = 0
    autopilot: int = -1
    ekf_origin: tuple | None = None
    counters: dict = field(default_factory=lambda: {"bad_data": 0, "other_system": 0, "insane": 0})


class MavlinkLink:
    def __init__(self, url: str, *, source_system: int = 1, source_component: int = 191,
                 ned_origin=(0.0, 0.0), map_yaw: float = 0.0, on_pose=None, on_text=None, clock=time.monotonic,
                 pose_hz: float = 20.0, heartbeat_timeout_s: float = 3.0):
        self.url = url
        self.src = (source_system, source_component)
        self.n0, self.e0 = ned_origin
        self.map_yaw = map_yaw
        self.on_pose = on_pose
        self.on_text = on_text
        self.clock = clock
        self.state = VehicleState()
        self.target = (1, 1)
        self._att = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._conn = None
        self._thread: threading.Thread | None = None
        self.streams = {**STREAMS, 32: pose_hz, 30: pose_hz}
        self.heartbeat_timeout = heartbeat_timeout_s

    # -- frames -----------------------------------------------------------------------------
    def ned_to_map(self, north: float, east: float, yaw_ned: float) -> tuple[float, float, float]:
        return local_ned_to_map(north, east, yaw_ned, self.n0, self.e0, self.map_yaw)

    @property
    def motion_allowed(self) -> bool:
        st = self.state
        return st.connected and st.armed and st.mode == ARDUPILOT_GUIDED

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="mavlink", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(3)
        self._close()

    def _open(self):
        # one connection attempt, no pymavlink-internal reconnects (they block the thread with
        # sleeps and can leave a closed port behind): this loop reconnects with backoff instead
        conn = mavutil.mavlink_connection(self.url, source_system=self.src[0], source_component=self.src[1],
                                          autoreconnect=False, retries=0, dialect="ardupilotmega")
        conn.mav.robust_parsing = True
        return conn

    def _run(self) -> None:
        backoff = 0.2
        next_hb = 0.0
        opened_at = self.clock()
        while not self._stop.is_set():
            if self._conn is None:
                try:
                    conn = self._open()
                    with self._lock:
                        self._conn = conn
                    opened_at = self.clock()
                    backoff = 0.2
                except (OSError, ValueError):
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, 5.0)
                    continue
            now = self.clock()
            if now >= next_hb:
                self._send(lambda m: m.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                      mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      mavutil.mavlink.MAV_STATE_ACTIVE))
                next_hb = now + 1.0
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                self._close()
                self.state.connected = False
                continue
            if msg is not None:
                self._handle(msg)
            if self.clock() - max(self.state.last_heartbeat, opened_at) > self.heartbeat_timeout:
                # nothing from the vehicle (peer gone, TCP EOF, port closed): reopen
                self.state.connected = False
                self._close()

    def _close(self) -> None:
        with self._lock:
            if self._conn is not None:
                try:
                    self._conn.close()
                except Exception:
                    pass
                self._conn = None

    def _send(self, fn) -> bool:
        with self._lock:
            if self._conn is None:
                return False
            try:
                fn(self._conn.mav)
                return True
            except OSError:
                return False

    # -- inbound ----------------------------------------------------------------------------
    def _handle(self, msg) -> None:
        t = msg.get_type()
        st = self.state
        if t == "BAD_DATA":
            st.counters["bad_data"] += 1
            return
        if msg.get_srcSystem() != self.target[0] or msg.get_srcComponent() != self.target[1]:
            if t == "HEARTBEAT" and msg.type != mavutil.mavlink.MAV_TYPE_GCS and not st.connected \
                    and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                self.target = (msg.get_srcSystem(), msg.get_srcComponent())
            else:
                st.counters["other_system"] += 1
                return
        if t == "HEARTBEAT":
            first = not st.connected
            st.connected = True
            st.last_heartbeat = self.clock()
            st.mode, st.system_status, st.autopilot = msg.custom_mode, msg.system_status, msg.autopilot
            st.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if first:
                self.request_streams()
        elif t == "ATTITUDE":
            if all(map(math.isfinite, (msg.yaw, msg.yawspeed))):
                self._att = (msg.yaw, msg.yawspeed)
            else:
                st.counters["insane"] += 1
        elif t == "LOCAL_POSITION_NED":
            vals = (msg.x, msg.y, msg.vx, msg.vy)
            if self._att is None or not all(map(math.isfinite, vals)) or max(map(abs, vals)) > 1e6:
                st.counters["insane"] += 1
                return
            yaw_ned, yawspeed = self._att
            x, y, yaw = self.ned_to_map(msg.x, msg.y, yaw_ned)
            # signed forward speed: the velocity projected on the heading
            v = msg.vx * math.cos(yaw_ned) + msg.vy * math.sin(yaw_ned)
            pose = Pose(x, y, yaw, v, -yawspeed, msg.time_boot_ms / 1000.0, self.clock())
            if self.on_pose:
                self.on_pose(pose)
        elif t == "GPS_GLOBAL_ORIGIN":
            st.ekf_origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif t == "COMMAND_ACK" and msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            pass
        elif t == "STATUSTEXT" and self.on_text:
            self.on_text(msg.text)

    # -- outbound ---------------------------------------------------------------------------
    def request_streams(self) -> None:
        for mid, hz in self.streams.items():
            self._send(lambda m, mid=mid, hz=hz: m.command_long_send(
                self.target[0], self.target[1], mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mid, int(1e6 / hz) if hz > 0 else -1, 0, 0, 0, 0, 0))
        self._send(lambda m: m.command_long_send(self.target[0], self.target[1],
                                                 mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 49, 0, 0, 0, 0, 0, 0))

    def send_velocity(self, v: float, w: float) -> bool:
        """Body-frame forward speed v (m/s, signed) and yaw rate w (rad/s, ENU: CCW positive)."""
        if not (math.isfinite(v) and math.isfinite(w)):
            v, w = 0.0, 0.0
        return self._send(lambda m: m.set_position_target_local_ned_send(
            0, self.target[0], self.target[1], mavutil.mavlink.MAV_FRAME_BODY_NED, VEL_YAWRATE_MASK,
            0, 0, 0, v, 0, 0, 0, 0, 0, 0, -w))

    def set_mode(self, mode: int) -> bool:
        return self._send(lambda m: m.command_long_send(self.target[0], self.target[1],
                                                        mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                        mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
                                                        0, 0, 0, 0, 0))

    def arm(self) -> bool:
        return self._send(lambda m: m.command_long_send(self.target[0], self.target[1],
                                                        mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                        0, 0, 0, 0, 0, 0))

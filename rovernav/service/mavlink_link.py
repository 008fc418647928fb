"""MAVLink adapter (pymavlink): the one place where NED meets the map frame.

A reader thread receives messages and hands typed events to a callback (the service posts them
into its event loop); senders are thread-safe. The adapter keeps the vehicle's state (mode, armed,
system status, EKF origin, last heartbeat) and builds map-frame poses from LOCAL_POSITION_NED +
ATTITUDE, stamped with the vehicle's ``time_boot_ms`` (so SITL speed-up works) and with the local
monotonic arrival time (for staleness watchdogs).
"""

from __future__ import annotations

import math
import os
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
    last_rx: float = 0.0                 # local monotonic: any message from the vehicle
    mode: int = -1
    armed: bool = False
    system_status: int = 0
    autopilot: int = -1
    ekf_origin: tuple | None = None
    counters: dict = field(default_factory=lambda: {"bad_data": 0, "before_heartbeat": 0, "other_system": 0,
                                                    "other_autopilot": 0,
                                                    "insane": 0, "attitude_stale": 0, "signature_rejected": 0})


# accepted unsigned even with signing on, as ArduPilot and MAVProxy do: SiK radios cannot sign
UNSIGNED_OK = {109, 166}      # RADIO_STATUS, RADIO


class MavlinkLink:
    """``heartbeat_timeout_s``: with nothing at all from the vehicle for that long the link is
    lost and reopened. Mode and armed state come only from HEARTBEAT; they are trusted for twice
    that long while other messages keep the link alive (at 20 % loss, three heartbeats in a row
    go missing every few minutes: that is no reason to stop a rover whose pose is fresh)."""

    def __init__(self, url: str, *, source_system: int = 1, source_component: int = 191,
                 ned_origin=(0.0, 0.0), map_yaw: float = 0.0, on_pose=None, on_text=None, clock=time.monotonic,
                 pose_hz: float = 20.0, heartbeat_timeout_s: float = 3.0, target_system: int = 0,
                 signing_key: bytes | None = None, attitude_max_age_s: float = 0.5, on_proximity=None,
                 on_fence=None, fence_poll_s: float = 10.0, on_mission=None, on_params=None,
                 params: tuple = (), optional_params: tuple = ()):
        self.url = url
        self.src = (source_system, source_component)
        self.n0, self.e0 = ned_origin
        self.map_yaw = map_yaw
        self.on_pose = on_pose
        self.on_text = on_text
        self.on_proximity = on_proximity          # (msg type, message): OBSTACLE_DISTANCE, DISTANCE_SENSOR
        self.on_fence = on_fence                  # (items | None, error | None): the fence, downloaded
        self.on_mission = on_mission              # (items | None, error | None): the mission, downloaded
        self.on_params = on_params                # ({name: value or None}): ``params`` read from the autopilot
        self.param_names = tuple(params) + tuple(p for p in optional_params if p not in params)
        # asked for with the others, but not waited for: an autopilot without them must not hold up the rest
        self.optional_params = frozenset(optional_params) - frozenset(params)
        self.params: dict = {}                    # name -> value, as the autopilot last said
        self._param_ask: dict | None = None       # {"names": still unanswered, "at": asked, "tries": n}
        self._dl: dict | None = None              # the download in progress
        self._dl_queue: set = set()               # mission types asked for meanwhile
        self._fence_id: int | None = None         # MISSION_CURRENT.fence_id last seen
        self.fence_poll_s = fence_poll_s          # re-read the fence this often (pymavlink's MISSION_CURRENT
        self._fence_asked = -math.inf             # may lack fence_id, the change notification)
        self.clock = clock
        self.state = VehicleState()
        self.target_system = target_system
        self.target: tuple[int, int] | None = None       # locked on the first autopilot heartbeat
        self.signing_key = signing_key
        self.attitude_max_age = attitude_max_age_s
        self._att = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._conn = None
        self._thread: threading.Thread | None = None
        self.streams = {**STREAMS, 32: pose_hz, 30: pose_hz}
        self._ts_sent: dict[int, float] = {}      # TIMESYNC ts1 (ns) -> local send time
        self.rtt_samples: list[float] = []        # local seconds, the last 15 round trips
        self.heartbeat_timeout = heartbeat_timeout_s

    # -- frames -----------------------------------------------------------------------------
    def ned_to_map(self, north: float, east: float, yaw_ned: float) -> tuple[float, float, float]:
        return local_ned_to_map(north, east, yaw_ned, self.n0, self.e0, self.map_yaw)

    @property
    def motion_allowed(self) -> bool:
        st = self.state
        return st.connected and st.armed and st.mode == ARDUPILOT_GUIDED and \
            self.clock() - st.last_heartbeat <= 2.0 * self.heartbeat_timeout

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
        # MAVLink 2 from the first byte: pymavlink otherwise starts with MAVLink 1 and, on the
        # first MAVLink 2 frame, replaces its parser, silently dropping the signing set up below
        # (pymavlink does set this variable itself at that moment, process-wide)
        os.environ["MAVLINK20"] = "1"
        conn = mavutil.mavlink_connection(self.url, source_system=self.src[0], source_component=self.src[1],
                                          autoreconnect=False, retries=0, dialect="ardupilotmega")
        conn.mav.robust_parsing = True
        if isinstance(conn, mavutil.mavtcp):
            # pymavlink only reports a closed TCP peer by returning no data, again and again (a
            # busy loop until the silence timeout): raise instead, so the link reopens at once
            def closed():
                raise ConnectionResetError("the vehicle closed the TCP connection")
            conn.handle_eof = conn.handle_disconnect = closed
        if self.signing_key is not None:
            if conn.WIRE_PROTOCOL_VERSION != "2.0":
                conn.close()
                raise ValueError("MAVLink 2 is needed for signing")
            from rovernav.signing import timestamp_now
            conn.setup_signing(self.signing_key, sign_outgoing=True, link_id=1,
                               allow_unsigned_callback=lambda _mav, msg_id: msg_id in UNSIGNED_OK,
                               initial_timestamp=timestamp_now(time.time()))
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
                self._bump_signing_clock()
                self._timesync_request(now)
                self._send(lambda m: m.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                      mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      mavutil.mavlink.MAV_STATE_ACTIVE), needs_target=False)
                next_hb = now + 1.0
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                self._close()
                self.state.connected = False
                continue
            if msg is not None:
                self._handle(msg)
            self._fence_timeouts()
            self._param_timeouts()
            if self.clock() - max(self.state.last_rx, opened_at) > self.heartbeat_timeout:
                # nothing from the vehicle (peer gone, TCP EOF, port closed): reopen
                self.state.connected = False
                self._close()

    def _timesync_request(self, now: float) -> None:
        """TIMESYNC (tc1 = 0, ts1 = our clock): the autopilot's answer gives the link's round trip."""
        ts1 = int(now * 1e9)
        self._ts_sent = {k: v for k, v in self._ts_sent.items() if now - v < 5.0}
        self._ts_sent[ts1] = now
        self._send(lambda m: m.timesync_send(0, ts1))

    @property
    def rtt_s(self) -> float | None:
        """Median round trip of the last TIMESYNC exchanges (local seconds), None before any."""
        xs = sorted(self.rtt_samples)
        return xs[len(xs) // 2] if xs else None

    def _bump_signing_clock(self) -> None:
        """Keep the signing timestamp at wall-clock time (pymavlink only adds one per message
        sent; a peer that restarts would reject a clock that fell behind as a replay)."""
        if self.signing_key is None:
            return
        from rovernav.signing import timestamp_now
        with self._lock:
            if self._conn is not None:
                sg = self._conn.mav.signing
                sg.timestamp = max(sg.timestamp, timestamp_now(time.time()))

    def _close(self) -> None:
        with self._lock:
            if self._conn is not None:
                try:
                    self._conn.close()
                except Exception:
                    pass
                self._conn = None

    def _send(self, fn, needs_target: bool = True) -> bool:
        with self._lock:
            if self._conn is None or (needs_target and self.target is None):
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
            if "signature" in str(getattr(msg, "reason", "")).lower():
                st.counters["signature_rejected"] += 1
            else:
                st.counters["bad_data"] += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.target is None and t == "HEARTBEAT" and msg.type != mavutil.mavlink.MAV_TYPE_GCS \
                and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID \
                and self.target_system in (0, src[0]):
            self.target = src
        if self.target is None:
            st.counters["before_heartbeat"] += 1      # nothing is trusted before the autopilot is known
            return
        if src != self.target:
            st.counters["other_system"] += 1
            if t == "HEARTBEAT" and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID \
                    and msg.type != mavutil.mavlink.MAV_TYPE_GCS:
                st.counters["other_autopilot"] += 1
            return
        now = self.clock()
        st.last_rx = now
        if t == "HEARTBEAT":
            first = not st.connected
            st.connected = True
            st.last_heartbeat = now
            st.mode, st.system_status, st.autopilot = msg.custom_mode, msg.system_status, msg.autopilot
            st.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if first:
                self.request_streams()
                self.request_fence()
                self.request_params()
        elif t == "ATTITUDE":
            if all(map(math.isfinite, (msg.yaw, msg.yawspeed))) and abs(msg.yawspeed) < 100.0:
                self._att = (msg.yaw, msg.yawspeed, msg.time_boot_ms / 1000.0)
            else:
                st.counters["insane"] += 1
        elif t == "LOCAL_POSITION_NED":
            vals = (msg.x, msg.y, msg.vx, msg.vy)
            if not all(map(math.isfinite, vals)) or max(map(abs, vals)) > 1e6:
                st.counters["insane"] += 1
                return
            t_vehicle = msg.time_boot_ms / 1000.0
            if self._att is None or abs(t_vehicle - self._att[2]) > self.attitude_max_age:
                st.counters["attitude_stale"] += 1      # no heading to go with this position
                return
            yaw_ned, yawspeed, _ = self._att
            x, y, yaw = self.ned_to_map(msg.x, msg.y, yaw_ned)
            # signed forward speed: the velocity projected on the heading
            v = msg.vx * math.cos(yaw_ned) + msg.vy * math.sin(yaw_ned)
            pose = Pose(x, y, yaw, v, -yawspeed, t_vehicle, now)
            if self.on_pose:
                self.on_pose(pose)
        elif t == "TIMESYNC":
            sent = self._ts_sent.pop(msg.ts1, None) if msg.tc1 != 0 else None
            if sent is not None:
                self.rtt_samples = self.rtt_samples[-14:] + [now - sent]
        elif t == "PARAM_VALUE":
            self._param_value(msg)
        elif t == "GPS_GLOBAL_ORIGIN":
            st.ekf_origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif t in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_CURRENT", "MISSION_ACK"):
            self._mission(t, msg)
        elif t in ("OBSTACLE_DISTANCE", "DISTANCE_SENSOR") and self.on_proximity:
            self.on_proximity(t, msg)
        elif t == "STATUSTEXT" and self.on_text:
            self.on_text(msg.text)

    # -- parameters (PARAM_REQUEST_READ by name) ----------------------------------------------
    PARAM_RETRY_S = 2.0
    PARAM_TRIES = 4

    def request_params(self) -> None:
        """Read ``params`` from the autopilot (again at every new link: they may have changed);
        ``on_params`` gets them all at once, the unanswered ones None after ``PARAM_TRIES``
        requests ``PARAM_RETRY_S`` apart (a name the autopilot does not have is not answered)."""
        if not self.param_names or self.on_params is None:
            return
        self._param_ask = {"names": set(self.param_names), "at": self.clock(), "tries": 1}
        self.params = {}
        self._ask_params(self.param_names)

    def _ask_params(self, names) -> None:
        # the optional ones first: their answers come in before the last one waited for
        for n in sorted(names, key=lambda n: (n not in self.optional_params, n)):
            self._send(lambda m, n=n: m.param_request_read_send(self.target[0], self.target[1], n.encode(), -1))

    def _param_value(self, msg) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name not in self.param_names:
            return
        if not math.isfinite(msg.param_value):
            self.state.counters["insane"] += 1
            return
        self.params[name] = float(msg.param_value)
        ask = self._param_ask
        if ask is not None:
            ask["names"].discard(name)
            if not ask["names"] - self.optional_params:
                self._params_done()

    def _param_timeouts(self) -> None:
        ask = self._param_ask
        if ask is None or self.clock() - ask["at"] < self.PARAM_RETRY_S:
            return
        if ask["tries"] >= self.PARAM_TRIES:
            self._params_done()
            return
        ask["tries"] += 1
        ask["at"] = self.clock()
        self._ask_params(ask["names"])     # (the optional ones too: they ride along)

    def _params_done(self) -> None:
        self._param_ask = None
        if self.on_params is not None:
            self.on_params({n: self.params.get(n) for n in self.param_names})

    # -- the fence and the mission (mission protocol) -----------------------------------------
    def request_fence(self) -> None:
        """Download the autopilot's fence; ``on_fence`` gets the items (or the error)."""
        if self.on_fence is not None:
            self._fence_asked = self.clock()
            self._download(mavutil.mavlink.MAV_MISSION_TYPE_FENCE)

    def request_mission(self) -> None:
        """Download the autopilot's mission; ``on_mission`` gets the items (or the error)."""
        if self.on_mission is not None:
            self._download(mavutil.mavlink.MAV_MISSION_TYPE_MISSION)

    def _download(self, kind: int) -> None:
        """One download at a time; a second request waits for the first (queued by type)."""
        if self._dl is not None:
            self._dl_queue.add(kind)
            return
        self._dl = {"type": kind, "count": None, "items": {}, "t": self.clock(), "tries": 0}
        self._send(lambda m: m.mission_request_list_send(self.target[0], self.target[1], kind))

    def _done(self, items, error) -> None:
        kind = self._dl["type"]
        self._dl = None
        cb = self.on_fence if kind == mavutil.mavlink.MAV_MISSION_TYPE_FENCE else self.on_mission
        cb(items, error)
        if self._dl_queue:
            self._download(self._dl_queue.pop())

    def _mission(self, t: str, msg) -> None:
        if t == "MISSION_CURRENT":
            fid = getattr(msg, "fence_id", 0) or 0
            if self._fence_id is not None and fid != self._fence_id:
                self.request_fence()             # the autopilot's fence changed
            self._fence_id = fid
            return
        dl = self._dl
        if dl is None or getattr(msg, "mission_type", 0) != dl["type"]:
            return
        if t == "MISSION_COUNT":
            dl.update(count=int(msg.count), t=self.clock(), tries=0)
            self._next_item()
        elif t == "MISSION_ITEM_INT" and dl["count"] is not None and msg.seq not in dl["items"]:
            dl["items"][msg.seq] = msg
            dl.update(t=self.clock(), tries=0)
            self._next_item()
        elif t == "MISSION_ACK" and msg.type != mavutil.mavlink.MAV_MISSION_ACCEPTED:
            self._done(None, f"the autopilot refused the download (MISSION_ACK {msg.type})")

    def _next_item(self) -> None:
        dl = self._dl
        kind = dl["type"]
        missing = [k for k in range(dl["count"]) if k not in dl["items"]]
        if missing:
            self._send(lambda m: m.mission_request_int_send(self.target[0], self.target[1], missing[0], kind))
            return
        self._send(lambda m: m.mission_ack_send(self.target[0], self.target[1],
                                                mavutil.mavlink.MAV_MISSION_ACCEPTED, kind))
        self._done([dl["items"][k] for k in range(dl["count"])], None)

    def _fence_timeouts(self) -> None:
        """A download that stalls is asked again (1 s), and given up after 5 tries; the fence is
        re-read every fence_poll_s."""
        dl = self._dl
        if dl is None:
            if self.on_fence is not None and self.target is not None and self.state.connected \
                    and self.clock() - self._fence_asked >= self.fence_poll_s:
                self.request_fence()
            return
        if self.clock() - dl["t"] < 1.0:
            return
        if dl["tries"] >= 5:
            self._done(None, "download timed out (no answer to 5 requests)")
            return
        dl.update(t=self.clock(), tries=dl["tries"] + 1)
        if dl["count"] is None:
            self._send(lambda m: m.mission_request_list_send(self.target[0], self.target[1], dl["type"]))
        else:
            self._next_item()

    def send_mission_progress(self, current: int, total: int, reached: int | None = None) -> None:
        """What ArduPilot tells a ground station while it flies a mission: MISSION_ITEM_REACHED
        for a waypoint reached, MISSION_CURRENT for the one being driven to."""
        if reached is not None:
            self._send(lambda m: m.mission_item_reached_send(reached))
        self._send(lambda m: m.mission_current_send(current, total))

    @property
    def signing_counts(self) -> dict:
        """pymavlink's own signing counters of the open connection (good, bad, rejected)."""
        with self._lock:
            sg = self._conn.mav.signing if self._conn is not None else None
        if sg is None or sg.secret_key is None:
            return {}
        return {"good": sg.goodsig_count, "bad": sg.badsig_count, "rejected": sg.reject_count}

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

"""The networked SITL stub: the world model behind ArduPilot-Rover-compatible MAVLink endpoints,
with detections and ground truth published on Zenoh.

One thread, one loop: physics at the scenario's fixed step, paced to ``speedup`` x real time;
sockets polled between steps; streams sent at their intervals of *simulation* time, so a client
sees consistent ``time_boot_ms`` at any speed-up.

Links (``--mavlink``, repeatable):
- ``tcp:HOST:PORT`` (also ``tcpin:``): a TCP server, like ArduPilot SITL's ``tcp:127.0.0.1:5760``;
  several clients at once;
- ``udpout:HOST:PORT``: send to HOST:PORT, take replies on the same socket;
- ``udpin:HOST:PORT`` (also ``udp:``): bind HOST:PORT, send to whoever sent last.
"""

from __future__ import annotations

import json
import math
import selectors
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.scenario import Scenario

ROUTED = ("MISSION_ITEM_REACHED", "MISSION_CURRENT")     # forwarded from one link to the others
from sitl.vehicle import ArduRover
from sitl.world import World


class LinkError(ValueError):
    pass


def parse_url(url: str) -> tuple[str, str, int]:
    try:
        kind, host, port = url.split(":")
        port = int(port)
    except ValueError:
        raise LinkError(f"bad MAVLink URL {url!r}: use tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT") from None
    kind = {"tcpin": "tcp", "udp": "udpin"}.get(kind, kind)
    if kind not in ("tcp", "udpin", "udpout") or not 0 <= port < 65536:
        raise LinkError(f"bad MAVLink URL {url!r}: use tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT")
    return kind, host, port


@dataclass
class _Peer:
    sock: socket.socket
    parser: mav.MAVLink
    addr: tuple | None = None      # UDP: where to send
    kind: str = "tcp"


@dataclass
class Stats:
    rx_bytes: int = 0
    tx_bytes: int = 0
    steps: int = 0
    late_steps: int = 0
    clients: int = 0
    dropped_tx: int = 0
    extra: dict = field(default_factory=dict)


def _parser() -> mav.MAVLink:
    p = mav.MAVLink(None)
    p.robust_parsing = True
    return p


class Server:
    def __init__(self, scn: Scenario, urls: list[str], *, speedup: float = 1.0, seed: int | None = None,
                 log: str | Path | None = None, zenoh: list[str] | None = None, vehicle: str = "rover1",
                 home=(47.397742, 8.545594, 488.0), autopilot: str = "ardupilot", truth_hz: float = 1.0,
                 detection_stalls: list | None = None, signing_key: bytes | None = None) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.scn = scn
        self.world = World(scn, seed)
        r = scn.rover
        if autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"autopilot must be ardupilot or px4, got {autopilot!r}")
        from sitl.px4 import Px4Rover
        cls = Px4Rover if autopilot == "px4" else ArduRover
        noisy = r.pose_noise_m > 0 or r.yaw_noise_rad > 0
        self.vehicle = cls(self.world.rover, home=home, v_max=r.v_max, w_max=r.w_max,
                           pose_fn=self.world.pose if noisy else None)
        if scn.fence and hasattr(self.vehicle, "set_fence_map"):
            self.vehicle.set_fence_map(scn.fence)
        self.speedup = speedup
        if not (math.isfinite(truth_hz) and truth_hz > 0):
            raise ValueError(f"truth rate must be > 0 Hz, got {truth_hz}")
        self.truth_period = 1.0 / truth_hz
        self.detection_stalls = list(detection_stalls or [])      # [(start_s, duration_s)] of sim time
        self.stalled_scans = 0
        self.enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.signing_key: bytes | None = None
        self.signature_rejected = 0
        self.sel = selectors.DefaultSelector()
        self.listeners: list[socket.socket] = []
        self.peers: list[_Peer] = []
        self.stats = Stats()
        self.stop_requested = False
        self.name = vehicle
        self.bound: list[tuple[str, str, int]] = []
        for u in urls:
            self._open(*parse_url(u))
        self._set_signing(signing_key)
        self._log = open(log, "a", encoding="utf-8") if log else None
        self._zs = None
        self._pubs = {}
        if zenoh:
            self._open_zenoh(zenoh)

    # -- sockets ----------------------------------------------------------------------------
    def _open(self, kind: str, host: str, port: int) -> None:
        if kind == "tcp":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
            s.listen(8)
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ, ("accept", None))
            self.listeners.append(s)
            self.bound.append((kind, host, s.getsockname()[1]))
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        peer = _Peer(s, _parser(), kind=kind)
        if kind == "udpin":
            s.bind((host, port))
            self.bound.append((kind, host, s.getsockname()[1]))
        else:
            peer.addr = (host, port)
            self.bound.append((kind, host, port))
        self.peers.append(peer)
        self.sel.register(s, selectors.EVENT_READ, ("udp", peer))

    # -- MAVLink 2 signing (as ArduPilot: a key from SETUP_SIGNING or the command line) ----------
    def _set_signing(self, key: bytes | None) -> None:
        """With a key: sign everything sent, reject unsigned or wrongly signed input (counted;
        RADIO_STATUS may come unsigned, as from a SiK radio). An all-zero key turns signing off,
        as ArduPilot's SETUP_SIGNING does."""
        if key is not None and not any(key):
            key = None
        self.signing_key = key
        sg = self.enc.signing
        sg.secret_key, sg.sign_outgoing, sg.link_id = key, key is not None, 0
        self._bump_signing_clock()
        for p in self.peers:
            self._sign_parser(p.parser)

    def _bump_signing_clock(self) -> None:
        """pymavlink only counts the timestamp up by one per message sent: keep it at wall-clock
        time (ArduPilot does so from its RTC), or after a long run a peer that restarts with a
        fresh clock rejects every message as a replay more than a minute old."""
        from rovernav.signing import timestamp_now
        if self.signing_key is not None:
            self.enc.signing.timestamp = max(self.enc.signing.timestamp, timestamp_now(time.time()))

    def _sign_parser(self, parser: mav.MAVLink) -> None:
        parser.signing.secret_key = self.signing_key
        parser.signing.allow_unsigned_callback = (lambda _m, msg_id: msg_id == 109) if self.signing_key else None

    def _accept(self, ls: socket.socket) -> None:
        try:
            c, _ = ls.accept()
        except OSError:
            return
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = _Peer(c, _parser())
        self._sign_parser(peer.parser)
        self.peers.append(peer)
        self.sel.register(c, selectors.EVENT_READ, ("tcp", peer))
        self.stats.clients += 1

    def _drop(self, peer: _Peer) -> None:
        try:
            self.sel.unregister(peer.sock)
        except (KeyError, ValueError):
            pass
        peer.sock.close()
        if peer in self.peers:
            self.peers.remove(peer)

    def _poll(self, timeout: float) -> None:
        for key, _ in self.sel.select(timeout):
            kind, peer = key.data
            if kind == "accept":
                self._accept(key.fileobj)
                continue
            try:
                if kind == "tcp":
                    data = peer.sock.recv(65536)
                    if not data:
                        self._drop(peer)
                        continue
                else:
                    data, addr = peer.sock.recvfrom(65536)
                    if peer.kind == "udpin":
                        peer.addr = addr
            except BlockingIOError:
                continue
            except OSError:
                if kind == "tcp":
                    self._drop(peer)
                continue
            self.stats.rx_bytes += len(data)
            self._receive(data, peer)

    def _receive(self, data: bytes, peer: _Peer) -> None:
        try:
            msgs = peer.parser.parse_buffer(data) or []
        except Exception:       # pymavlink raises on some malformed frames even when robust
            self.vehicle.counters.bad_data += 1
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA" and "signature" in str(getattr(m, "reason", "")).lower():
                self.signature_rejected += 1
                continue
            if m.get_type() == "SETUP_SIGNING" and m.target_system in (0, self.enc.srcSystem):
                self._set_signing(bytes(m.secret_key))
                self.enc.signing.timestamp = max(self.enc.signing.timestamp, m.initial_timestamp)
                continue
            if m.get_type() in ROUTED:
                self._forward(m.get_msgbuf(), peer)
            for reply in self.vehicle.handle(m, self.world.t):
                self._send(reply)

    def _forward(self, buf: bytes, src: _Peer) -> None:
        """Broadcast messages of a companion (its mission progress) to the other links, as
        ArduPilot's MAVLink router forwards them to the ground station."""
        for p in list(self.peers):
            if p is src:
                continue
            try:
                if p.sock.type == socket.SOCK_STREAM:
                    p.sock.send(buf)
                elif p.addr is not None:
                    p.sock.sendto(buf, p.addr)
            except OSError:
                self.stats.dropped_tx += 1

    def _send(self, msg) -> None:
        try:
            buf = msg.pack(self.enc)
        except Exception:
            self.stats.dropped_tx += 1
            return
        for p in list(self.peers):
            try:
                if p.sock.type == socket.SOCK_STREAM:
                    p.sock.send(buf)
                elif p.addr is not None:
                    p.sock.sendto(buf, p.addr)
                else:
                    continue
                self.stats.tx_bytes += len(buf)
            except BlockingIOError:
                self.stats.dropped_tx += 1          # a slow client loses messages, never stalls the loop
            except OSError:
                if p.sock.type == socket.SOCK_STREAM:
                    self._drop(p)

    # -- zenoh ------------------------------------------------------------------------------
    def _open_zenoh(self, endpoints: list[str]) -> None:
        import zenoh
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
        conf.insert_json5("listen/endpoints", json.dumps([]))
        self._zs = zenoh.open(conf)
        self._pubs["detections"] = self._zs.declare_publisher(f"rovernav/{self.name}/obstacles/detections")
        self._pubs["scan"] = self._zs.declare_publisher(f"rovernav/{self.name}/scan")
        self._pubs["truth"] = self._zs.declare_publisher(f"sitl/{self.name}/truth")

    def _publish(self, key: str, obj: dict) -> None:
        if key in self._pubs:
            self._pubs[key].put(json.dumps(obj))

    # -- truth and logs ---------------------------------------------------------------------
    def truth(self) -> dict:
        tr = self.world.truth
        r = self.world.rover
        g = self.scn.goal
        f = lambda v: round(v, 4) if math.isfinite(v) else None  # noqa: E731
        return {"t": round(self.world.t, 3), "x": round(r.x, 4), "y": round(r.y, 4), "yaw": round(r.yaw, 4),
                "v": round(r.v, 4), "w": round(r.w, 4),
                "goal_reached": math.hypot(r.x - g[0], r.y - g[1]) <= self.scn.goal_tolerance_m,
                "collisions_moving": tr.collisions_moving, "collisions_stopped": tr.collisions_stopped,
                "collisions_static": tr.collisions_static, "min_clearance_static": f(tr.min_clearance_static),
                "min_clearance_dynamic": f(tr.min_clearance_dynamic), "path_length_m": round(tr.path_length_m, 3),
                "mode": self.vehicle.mode, "armed": self.vehicle.armed,
                "obstacles": [[round(o[1], 3), round(o[2], 3)] for o in self.world.obstacle_states()],
                "mavlink": {"received": sum(self.vehicle.counters.received.values()),
                            "bad_data": self.vehicle.counters.bad_data,
                            "other_system": self.vehicle.counters.other_system,
                            "unknown": self.vehicle.counters.unknown, "late_steps": self.stats.late_steps,
                            "signed": self.signing_key is not None, "signature_rejected": self.signature_rejected}}

    def _emit_truth(self) -> None:
        rec = self.truth()
        if self._log:
            self._log.write(json.dumps(rec) + "\n")
            self._log.flush()
        self._publish("truth", rec)

    # -- the loop ---------------------------------------------------------------------------
    def step(self) -> None:
        """One physics step: vehicle control, world, streams, perception."""
        (v, w), texts = self.vehicle.control(self.world.t)
        for m in texts:
            self._send(m)
        self.world.command(v, w)
        self.world.step()
        self.stats.steps += 1
        if self.signing_key is not None and self.stats.steps % 50 == 0:
            self._bump_signing_clock()
        for m in self.vehicle.periodic(self.world.t):
            self._send(m)
        var = max(self.scn.sensor.noise_m, 0.01) ** 2
        for ob in self.world.observations():
            if any(a <= ob.t_meas < a + d for a, d in self.detection_stalls):
                self.stalled_scans += 1          # an injected stall of the detection feed
                continue
            if ob.scan is not None:
                # schema: docs/messages.md ("scan"); and the autopilot's proximity sectors
                self._publish("scan", ob.scan)
                for m in self._proximity(ob):
                    self._send(m)
                continue
            # schema: docs/messages.md ("obstacle detections")
            self._publish("detections", {
                "stamp": round(ob.t_meas, 4), "frame": "map",
                "detections": [{k: v for k, v in (("id", d.id), ("x", round(d.x, 4)), ("y", round(d.y, 4)),
                                                  ("vx", d.vx), ("vy", d.vy), ("radius", d.radius),
                                                  ("cov", [[var, 0.0], [0.0, var]])) if v is not None}
                               for d in ob.detections],
                "static_points": [[round(float(a), 3), round(float(b), 3)] for a, b in ob.static_points]})

    def _proximity(self, ob) -> list:
        """OBSTACLE_DISTANCE (72 sectors of 5 degrees, body FRD, clockwise from the front) and
        one DISTANCE_SENSOR per 45-degree sector (orientation 0-7), as ArduPilot's proximity
        library reports a 360-degree lidar; max_distance + 1 (resp. max_distance) where a
        sector sees nothing."""
        s = self.scn.sensor
        lo, hi = 5, int(round(s.range_m * 100))
        d = np.where(np.isfinite(ob.sectors), np.clip(np.round(ob.sectors * 100), lo, hi), hi + 1).astype(int)
        out = [mav.MAVLink_obstacle_distance_message(int(ob.t_meas * 1e6), mav.MAV_DISTANCE_SENSOR_LASER,
                                                     [int(v) for v in d], 5, lo, hi, 5.0, 0.0,
                                                     mav.MAV_FRAME_BODY_FRD)]
        for k in range(8):
            near = d[[(9 * k + j) % 72 for j in range(-4, 5)]].min()
            out.append(mav.MAVLink_distance_sensor_message(
                int(ob.t_meas * 1000), lo, hi, int(min(near, hi)), mav.MAV_DISTANCE_SENSOR_LASER, 1 + k, k, 0,
                math.radians(45.0), 0.0, [0.0, 0.0, 0.0, 0.0], 0))
        return out

    def run(self, duration_s: float | None = None) -> None:
        """Run until ``stop_requested`` (or ``duration_s`` of simulation time)."""
        dt = self.scn.physics_dt_s
        t0 = time.monotonic()
        sim0 = self.world.t
        next_truth = self.world.t
        try:
            while not self.stop_requested and (duration_s is None or self.world.t - sim0 < duration_s):
                due = t0 + (self.world.t - sim0 + dt) / self.speedup
                now = time.monotonic()
                self._poll(max(0.0, due - now))
                while time.monotonic() < due and not self.stop_requested:
                    self._poll(max(0.0, due - time.monotonic()))
                if time.monotonic() - due > dt / self.speedup:
                    self.stats.late_steps += 1
                self.step()
                if self.world.t >= next_truth:
                    self._emit_truth()
                    next_truth += self.truth_period
        finally:
            self._emit_truth()

    def close(self) -> None:
        for p in list(self.peers):
            self._drop(p)
        for s in self.listeners:
            try:
                self.sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        if self._log:
            self._log.close()
            self._log = None
        if self._zs is not None:
            self._zs.close()
            self._zs = None

"""Bad MAVLink input over the wire: the real service (``rovernav run``) against a scripted vehicle
on loopback UDP that drives a kinematic rover from the service's setpoints and, while the service
drives, mixes garbage into its stream: random bytes, truncated frames, broken checksums, NaN poses,
kilometre jumps, clocks going backwards, other system ids and a second autopilot. The service must
stay up, keep driving from the good data only, and count every kind of rejection."""

import json
import math
import random
import socket
import subprocess
import sys
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from rovernav.demo import _wait_port, free_port, write_service_config


class ScriptedRover:
    """A minimal ArduPilot-Rover-like vehicle: GUIDED and armed, unicycle kinematics from the
    service's body-frame velocity setpoints, poses at 20 Hz; ``faults`` adds garbage to each tick."""

    def __init__(self, port: int, start=(3.0, 4.0, 0.0)) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.dst = ("127.0.0.1", port)
        self.enc = {s: mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2, 3)}
        self.x, self.y, self.yaw = start           # map frame (ENU)
        self.v = self.w = 0.0
        self.t0 = time.monotonic()
        self.truth: list[tuple[float, float, float]] = []   # (t_boot, x, y)
        self.setpoints = 0
        self.faults = False
        self.jump = (0.0, 0.0)                      # an estimate reset: added to every reported pose
        self.rng = random.Random(7)
        self.injected: dict[str, int] = {}
        self.stop = False

    def send(self, msg, sysid: int = 1) -> bytes:
        buf = msg.pack(self.enc[sysid])
        self.sock.sendto(buf, self.dst)
        return buf

    def pose_msgs(self, t_ms: int, x: float, y: float, yaw: float):
        yaw_ned = math.pi / 2 - yaw
        return (mav.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw_ned, 0.0, 0.0, -self.w),
                mav.MAVLink_local_position_ned_message(t_ms, y, x, 0.0, self.v * math.sin(yaw),
                                                       self.v * math.cos(yaw), 0.0))

    def inject(self, t_ms: int) -> None:
        kind = self.rng.choice(["random_bytes", "truncated", "bad_crc", "nan_pose", "km_jump", "time_back",
                                "other_system", "second_autopilot", "nan_attitude"])
        self.injected[kind] = self.injected.get(kind, 0) + 1
        att, pos = self.pose_msgs(t_ms, self.x, self.y, self.yaw)
        if kind == "random_bytes":
            self.sock.sendto(bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 300))), self.dst)
        elif kind in ("truncated", "bad_crc"):
            buf = bytearray(pos.pack(self.enc[1]))
            if kind == "truncated":
                buf = buf[: self.rng.randrange(3, len(buf) - 1)]
            else:
                buf[12] ^= 0x5A
            self.sock.sendto(bytes(buf), self.dst)
        elif kind == "nan_pose":
            self.send(mav.MAVLink_local_position_ned_message(t_ms, float("nan"), self.x, 0, 0, 0, 0))
        elif kind == "km_jump":
            # 1 ms after the good pose of this tick: a jump of kilometres in no time
            self.send(mav.MAVLink_local_position_ned_message(t_ms + 1, self.y + 3000.0, self.x - 2000.0, 0, 0, 0, 0))
        elif kind == "time_back":
            for m in self.pose_msgs(max(t_ms - 30000, 0), self.x + 1.0, self.y, self.yaw):
                self.send(m)
        elif kind == "nan_attitude":
            self.send(mav.MAVLink_attitude_message(t_ms, 0.0, 0.0, float("nan"), 0.0, 0.0, 0.0))
        else:
            sysid = 2 if kind == "other_system" else 3
            self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                    mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                                    | mav.MAV_MODE_FLAG_SAFETY_ARMED, 15, mav.MAV_STATE_ACTIVE, 3),
                      sysid)
            for m in self.pose_msgs(t_ms, 20.0, 5.0, 2.0):
                self.send(m, sysid)

    def run(self) -> None:
        dt, next_tick, next_hb = 0.05, time.monotonic(), 0.0
        while not self.stop:
            try:
                data = self.sock.recv(4096)
                for m in self.enc[1].parse_buffer(data) or []:
                    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.coordinate_frame == 8:
                        self.v, self.w = max(-0.3, min(1.0, m.vx)), -m.yaw_rate
                        self.setpoints += 1
            except (socket.timeout, OSError):
                pass
            now = time.monotonic()
            if now < next_tick:
                continue
            next_tick += dt
            self.x += self.v * math.cos(self.yaw) * dt
            self.y += self.v * math.sin(self.yaw) * dt
            self.yaw += self.w * dt
            t_ms = int((now - self.t0) * 1000)
            self.truth.append((t_ms / 1000.0, self.x + self.jump[0], self.y + self.jump[1]))
            if now >= next_hb:
                next_hb = now + 1.0
                self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                                        | mav.MAV_MODE_FLAG_SAFETY_ARMED, 15,
                                                        mav.MAV_STATE_ACTIVE, 3))
            for m in self.pose_msgs(t_ms, self.x + self.jump[0], self.y + self.jump[1], self.yaw):
                self.send(m)
            if self.faults:
                for _ in range(self.rng.randrange(1, 4)):
                    self.inject(t_ms)


def test_garbage_on_the_mavlink_link_is_counted_and_never_steers(tmp_path):
    import zenoh

    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    port = free_port(socket.SOCK_DGRAM)
    z = free_port()
    write_service_config(tmp_path / "svc.toml", f"udpin:127.0.0.1:{port}", z,
                         vehicle={"allow_mode_change": False, "allow_arm": False})
    rover = ScriptedRover(port)
    poses, statuses, paths, cmds, lock = [], [], [], [], threading.Lock()
    svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(tmp_path / "svc.toml"),
                            "--goal", "26,23"], stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT)
    th = threading.Thread(target=rover.run, daemon=True)
    session = None
    try:
        _wait_port(z, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{z}"])))

        def on(sample):
            topic = str(sample.key_expr).rsplit("/", 1)[1]
            with lock:
                {"pose": poses, "status": statuses, "path": paths, "cmd": cmds}[topic].append(
                    json.loads(sample.payload.to_string()))

        subs = [session.declare_subscriber(f"rovernav/rover1/{k}", on) for k in ("pose", "status", "path", "cmd")]
        th.start()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30 and rover.setpoints < 40:
            time.sleep(0.1)
        assert rover.setpoints >= 40, "the service never drove the scripted rover"
        moved_before = math.hypot(rover.x - 3.0, rover.y - 4.0)
        rover.faults = True
        time.sleep(8.0)
        rover.faults = False
        time.sleep(1.0)
        assert svc.poll() is None, "the service died on bad MAVLink input"
        # an estimate reset: every pose from now on is 5 m off; believed after a run of them
        rover.jump = (0.0, 5.0)
        time.sleep(2.5)
        with lock:
            last = statuses[-1]
        for s in subs:
            s.undeclare()
    finally:
        rover.stop = True
        if session is not None:
            session.close()
        svc.terminate()
        svc.wait(10)
    assert svc.returncode == 0
    assert sum(rover.injected.values()) > 150 and len(rover.injected) == 9, rover.injected
    # every published pose is one the scripted rover really reported (good data only)
    truth = rover.truth
    for p in poses:
        assert math.isfinite(p["x"]) and math.isfinite(p["y"])
        near = min(abs(p["stamp"] - t) for t, _, _ in truth)
        match = min(math.hypot(p["x"] - x, p["y"] - y) for t, x, y in truth if abs(t - p["stamp"]) < 0.06)
        assert near < 0.06 and match < 0.05, (p, near, match)
    # it kept driving through the garbage: the rover moved on from where it was
    assert math.hypot(rover.x - 3.0, rover.y - 4.0) > moved_before + 2.0
    assert all(abs(c["v"]) <= 1.0 + 1e-9 and abs(c["w"]) <= 1.5 + 1e-9 for c in cmds)
    ml, dropped = last["mavlink"], last["dropped"]
    assert ml["bad_data"] > 10, ml                      # random bytes, truncated frames, broken CRCs
    assert ml["insane"] > 10, ml                        # NaN positions and attitudes
    assert ml["other_system"] > 10 and ml["other_autopilot"] > 5, ml
    assert dropped.get("pose_jump", 0) > 5 and dropped.get("pose_time_backwards", 0) > 5, dropped
    assert last["vehicle"]["connected"] and last["state"] in ("driving", "planning"), last
    # the estimate reset was believed once, with a replan that says why
    assert last["counters"].get("pose_relocated") == 1, last["counters"]
    assert any(p["reason"] == "the vehicle's position estimate jumped" for p in paths), [p["reason"] for p in paths]

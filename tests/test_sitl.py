"""The SITL stub as a MAVLink vehicle, driven by pymavlink over loopback TCP and UDP."""

import math
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from rovernav.demo import free_port

SCN = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "cross.toml"
SPEEDUP = 4.0


@pytest.fixture
def sitl():
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0",
                          "--speedup", str(SPEEDUP)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline().strip()
        assert line.startswith("rovernav-sitl: tcp:127.0.0.1:"), (line, p.stderr.read() if p.poll() else "")
        started = time.monotonic() - t0
        port = int(line.rsplit(":", 1)[1])
        m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
        m.started_s = started
        m.proc = p
        yield m
        m.close()
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def recv(m, kind, timeout=3.0, cond=lambda msg: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type=kind, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if msg is not None and cond(msg):
            return msg
    return None


def ack(m, command, timeout=3.0):
    return recv(m, "COMMAND_ACK", timeout, lambda a: a.command == command)


def guided_armed(m):
    assert m.wait_heartbeat(timeout=5) is not None
    m.set_mode(15)
    assert ack(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE).result == 0
    m.arducopter_arm()
    assert ack(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == 0


def stream(m, mask, vx, yaw_rate, seconds, frame=mavutil.mavlink.MAV_FRAME_BODY_NED, vy=0.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, 0, 0, 0, vx, vy, 0, 0, 0, 0, 0, yaw_rate)
        time.sleep(0.05)


def latest(m, kind, timeout=2.0):
    """Drain the queue and return the newest message of a kind."""
    last = None
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type=kind, blocking=last is None, timeout=0.2)
        if msg is None:
            if last is not None:
                return last
            continue
        last = msg
    return last


def test_heartbeat_modes_and_commands(sitl):
    m = sitl
    hb = m.wait_heartbeat(timeout=5)
    # (how fast the stub starts is not asserted here: a wall-clock bound fails on a busy machine,
    # 3.16 s beside two xdist workers; sitl.started_s is kept for a reader of a failure)
    assert hb.type == mavutil.mavlink.MAV_TYPE_GROUND_ROVER
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 4 and not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    guided_armed(m)
    hb = recv(m, "HEARTBEAT", 3, lambda h: h.custom_mode == 15)
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # an unsupported command and a bad mode
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10)
    assert ack(m, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF).result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 99, 0, 0, 0, 0, 0)
    assert ack(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE).result == mavutil.mavlink.MAV_RESULT_DENIED
    # AUTOPILOT_VERSION on request
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    assert ack(m, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE).result == 0
    assert recv(m, "AUTOPILOT_VERSION") is not None
    # a command for another system gets no answer; garbage bytes do not break the link
    m.mav.command_long_send(7, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    m.write(b"\xfd\x09\x00garbage\xfe\x00\x01\x02" + random.Random(7).randbytes(64))   # seeded: the same bytes every run
    assert ack(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, timeout=1.0) is None
    # (a garbage "frame" may swallow the bytes after it until its declared length, at most
    # 255 + 25 bytes; a COMMAND_LONG is 45 bytes, so 12 tries always get one through: retry, like a GCS)
    for _ in range(12):
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        a = ack(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, timeout=0.5)
        if a is not None:
            break
    assert a is not None and a.result == 0


def test_velocity_and_yaw_rate_drive_the_rover(sitl):
    m = sitl
    guided_armed(m)
    stream(m, 1511, 0.8, 0.2, 3.0)                      # body frame: forward 0.8 m/s, turn 0.2 rad/s (NED: right)
    lp = latest(m, "LOCAL_POSITION_NED")
    att = latest(m, "ATTITUDE")
    assert abs(math.hypot(lp.vx, lp.vy) - 0.8) < 0.05
    assert abs(att.yawspeed - 0.2) < 0.03
    # the velocity points along the heading (forward driving)
    assert abs(math.atan2(lp.vy, lp.vx) - att.yaw) < 0.1
    # reverse: negative body vx drives backwards
    stream(m, 1511, -0.3, 0.0, 2.5)
    lp = latest(m, "LOCAL_POSITION_NED")
    att = latest(m, "ATTITUDE")
    assert abs(math.hypot(lp.vx, lp.vy) - 0.3) < 0.05
    assert abs(abs(math.atan2(lp.vy, lp.vx) - att.yaw) - math.pi) < 0.15


def test_guided_timeout_stops_with_statustext(sitl):
    m = sitl
    guided_armed(m)
    stream(m, 1511, 0.8, 0.0, 1.0)
    t_stop = time.monotonic()
    txt = recv(m, "STATUSTEXT", 3.0 / SPEEDUP + 3.0, lambda s: "target not received" in s.text)
    assert txt is not None and txt.text.startswith("target not received last 3secs, stopping")
    assert time.monotonic() - t_stop >= 3.0 / SPEEDUP - 0.2
    time.sleep(1.0)
    lp = latest(m, "LOCAL_POSITION_NED")
    assert math.hypot(lp.vx, lp.vy) < 0.05


def test_masks_frames_and_wp_speed(sitl):
    m = sitl
    guided_armed(m)
    # acceleration bits not set: refused with ArduPilot's text (chunked over two STATUSTEXTs)
    m.mav.set_position_target_local_ned_send(0, 1, 1, 8, 3079, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    t1 = recv(m, "STATUSTEXT", 3, lambda s: s.text.startswith("Ignoring"))
    t2 = recv(m, "STATUSTEXT", 3, lambda s: s.id == t1.id and s.chunk_seq == 1)
    assert t1.text + t2.text == "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask"
    # WP_SPEED clips the speed
    m.param_set_send("WP_SPEED", 0.5)
    pv = recv(m, "PARAM_VALUE", 3, lambda p: p.param_id == "WP_SPEED")
    assert abs(pv.param_value - 0.5) < 1e-6
    stream(m, 1511, 2.0, 0.0, 2.5)
    lp = latest(m, "LOCAL_POSITION_NED")
    assert abs(math.hypot(lp.vx, lp.vy) - 0.5) < 0.05
    # velocity only (3559) in LOCAL_NED: drives forward toward the velocity vector (here: east)
    stream(m, 3559, 0.0, 0.0, 2.5, frame=mavutil.mavlink.MAV_FRAME_LOCAL_NED, vy=0.4)
    att = latest(m, "ATTITUDE")
    lp = latest(m, "LOCAL_POSITION_NED")
    assert abs(att.yaw - math.pi / 2) < 0.1              # heading east (NED yaw)
    assert abs(math.atan2(lp.vy, lp.vx) - att.yaw) < 0.2 and math.hypot(lp.vx, lp.vy) > 0.3
    # outside GUIDED the setpoints are ignored
    m.set_mode(4)
    assert ack(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE).result == 0
    stream(m, 1511, 0.5, 0.0, 1.5)
    lp = latest(m, "LOCAL_POSITION_NED")
    assert math.hypot(lp.vx, lp.vy) < 0.05


def test_message_interval_and_params(sitl):
    m = sitl
    assert m.wait_heartbeat(timeout=5)
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50_000, 0, 0, 0, 0, 0)
    assert ack(m, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == 0
    stamps = []
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        lp = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
        if lp is not None:
            stamps.append(lp.time_boot_ms)
    gaps = [b - a for a, b in zip(stamps[5:], stamps[6:])]
    # 20 Hz in simulation time (sent on the 50 Hz physics steps, so single gaps are 40 or 60 ms)
    assert len(gaps) > 10 and abs(sum(gaps) / len(gaps) - 50) <= 2 and max(gaps) <= 60
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 99999, 1000, 0, 0, 0, 0, 0)
    assert ack(m, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavutil.mavlink.MAV_RESULT_DENIED
    m.mav.param_request_list_send(1, 1)
    names = set()
    end = time.monotonic() + 3
    while time.monotonic() < end and len(names) < 5:
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None:
            names.add(p.param_id)
    assert {"WP_SPEED", "GUID_TIMEOUT", "CRUISE_SPEED", "ARMING_CHECK", "SYSID_THISMAV"} <= names
    m.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    assert recv(m, "PARAM_VALUE", 3, lambda p: p.param_id == "GUID_TIMEOUT").param_value == 3.0


def test_sigterm_stops_cleanly(sitl):
    assert sitl.wait_heartbeat(timeout=5)
    sitl.proc.send_signal(signal.SIGTERM)
    assert sitl.proc.wait(5) == 0


def test_udpout_link_and_log(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    log = tmp_path / "truth.jsonl"
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink",
                          f"udpout:127.0.0.1:{port}", "--speedup", "5", "--log", str(log)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert m.wait_heartbeat(timeout=5) is not None
        m.set_mode(15)
        assert ack(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE).result == 0   # replies come back over UDP
        # counted, not applied: a command for system 9, a malformed datagram, an unknown message
        m.mav.command_long_send(9, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        m.write(b"\xfd\x05\x00\x00\x00\xff\xbe\x00\x00\x00junk!\x00\x00")
        m.mav.named_value_float_send(0, b"hello", 1.0)
        time.sleep(0.5)
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(10) == 0
        m.close()
    import json
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    assert rows and {"collisions_moving", "min_clearance_static", "goal_reached"} <= set(rows[-1])
    c = rows[-1]["mavlink"]
    assert c["other_system"] >= 1 and c["bad_data"] >= 1 and c["unknown"] >= 1
    assert rows[-1]["armed"] is False                     # the command for system 9 was not applied


def test_bad_arguments_fail_with_a_reason(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "serial:/dev/x"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "bad MAVLink URL" in r.stderr
    r = subprocess.run([sys.executable, "-m", "sitl", "--scenario", str(tmp_path / "none.toml")],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "no such scenario file" in r.stderr


def test_mavproxy_accepts_the_stub_sets_guided_and_arms(tmp_path):
    """MAVProxy (an independent client) connects non-interactively, sees the vehicle, sets GUIDED
    and arms it. Its terrain module (which downloads tiles) is left out."""
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    assert mavproxy.exists(), "MAVProxy is installed by the Makefile"
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mp = None
    try:
        port = int(p.stdout.readline().strip().rsplit(":", 1)[1])
        mp = subprocess.Popen([sys.executable, str(mavproxy), f"--master=tcp:127.0.0.1:{port}", "--daemon",
                               "--non-interactive", "--default-modules=param,mode,arm,cmdlong",
                               f"--state-basedir={tmp_path}", "--cmd=mode GUIDED; arm throttle"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=254)
        ok = recv(m, "HEARTBEAT", 20, lambda h: h.get_srcSystem() == 1 and h.custom_mode == 15
                  and h.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        m.close()
        assert ok is not None
    finally:
        for proc in (mp, p):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)
    out = mp.stdout.read()
    assert "DO_SET_MODE: ACCEPTED" in out and "COMPONENT_ARM_DISARM: ACCEPTED" in out
    assert "terrain" not in out.lower()


def test_mavsdk_discovers_the_system_and_reads_telemetry():
    """MAVSDK (4.x native binding, an independent client) discovers the autopilot and reads
    position and heading; the values agree with the scenario's start pose (map origin = home)."""
    import asyncio

    from mavsdk import ComponentType, Configuration
    from mavsdk.asyncio import Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def first(gen, ok):
        async for v in gen:
            if ok(v):
                return v

    async def main(port):
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"tcpout://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None
            tel = TelemetryAsync(system)
            pos = await asyncio.wait_for(first(tel.subscribe_position(), lambda q: math.isfinite(q.latitude_deg)), 15)
            hdg = await asyncio.wait_for(first(tel.subscribe_heading(), lambda h: math.isfinite(h.heading_deg)), 15)
            return pos, hdg

    try:
        port = int(p.stdout.readline().strip().rsplit(":", 1)[1])
        pos, hdg = asyncio.run(main(port))
    finally:
        p.terminate()
        p.wait(10)
    # cross.toml starts at x=3 (east), y=4 (north), yaw 0 (facing east): NED heading 90 degrees
    north = math.radians(pos.latitude_deg - 47.397742) * 6378137.0
    east = math.radians(pos.longitude_deg - 8.545594) * 6378137.0 * math.cos(math.radians(47.397742))
    assert abs(north - 4.0) < 0.05 and abs(east - 3.0) < 0.05
    assert abs(hdg.heading_deg - 90.0) < 0.5


def _zenoh_session(listen_port):
    import json as _json

    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", _json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", _json.dumps([f"tcp/127.0.0.1:{listen_port}"]))
    conf.insert_json5("connect/endpoints", "[]")
    return zenoh.open(conf)


def test_detections_and_truth_arrive_on_zenoh(tmp_path):
    """A scenario run where the obstacle moves and its detections reach a Zenoh subscriber in the
    test (peer mode on loopback, multicast scouting off)."""
    import json as _json
    import threading

    zport = free_port()
    session = _zenoh_session(zport)
    got, truth, lock = [], [], threading.Lock()

    def on_det(sample):
        with lock:
            got.append(_json.loads(sample.payload.to_string()))

    def on_truth(sample):
        with lock:
            truth.append(_json.loads(sample.payload.to_string()))

    subs = [session.declare_subscriber("rovernav/rover1/obstacles/detections", on_det),
            session.declare_subscriber("sitl/rover1/truth", on_truth)]
    # an obstacle walking past the parked rover, inside sensor range
    scn = tmp_path / "walker.toml"
    scn.write_text(SCN.read_text().replace('file = "../maps/field30.txt"',
                                           f'file = "{(SCN.parents[1] / "maps" / "field30.txt").as_posix()}"')
                   .split("[[obstacles]]")[0]
                   + '[[obstacles]]\nid = "walker"\nwaypoints = [[6.0, 1.5], [6.0, 9.0]]\nspeed = 0.5\nloop = true\n')
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(scn), "--mavlink", "tcp:127.0.0.1:0",
                          "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup", "10", "--duration", "40"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.wait(60) == 0, p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
        time.sleep(0.3)
        for s in subs:
            s.undeclare()
        session.close()
    with lock:
        dets = [d for msg in got for d in msg["detections"]]
        stamps = [msg["stamp"] for msg in got]
    assert len(got) > 100 and stamps == sorted(stamps)           # 10 Hz scans, in order
    assert all(msg["frame"] == "map" for msg in got)
    ys = [d["y"] for d in dets]
    assert len(dets) > 20 and max(ys) - min(ys) > 3.0              # the obstacle walked north
    assert truth and {"collisions_moving", "min_clearance_dynamic", "x", "y"} <= set(truth[-1])


@pytest.fixture
def px4():
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0",
                          "--autopilot", "px4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = int(p.stdout.readline().strip().rsplit(":", 1)[1])
        yield port
    finally:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def test_px4_offboard_rules(px4):
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{px4}", source_system=255)
    hb = m.wait_heartbeat(timeout=5)
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavutil.mavlink.MAV_TYPE_GROUND_ROVER
    assert (hb.custom_mode >> 16) & 0xFF == 4 and (hb.custom_mode >> 24) & 0xFF == 3     # AUTO.LOITER (hold)
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == 0
    # OFFBOARD without a setpoint stream is refused
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    assert ack(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE).result == mavutil.mavlink.MAV_RESULT_DENIED
    # with setpoints streaming at 20 Hz it is accepted and the rover drives along the velocity
    for _ in range(5):
        m.mav.set_position_target_local_ned_send(0, 1, 1, 8, 3527, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.05)
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    stream(m, 3527, 0.5, 0.0, 2.0)
    # right after the stream stops the vehicle is still in OFFBOARD (asked for a heartbeat now)
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0)
    hb = recv(m, "HEARTBEAT", 0.5, lambda h: h.get_srcSystem() == 1 and ack is not None)
    assert hb is not None and (hb.custom_mode >> 16) & 0xFF == 6
    lp = latest(m, "LOCAL_POSITION_NED", timeout=0.3)
    assert abs(math.hypot(lp.vx, lp.vy) - 0.5) < 0.05
    # setpoints stopped: after COM_OF_LOSS_T (1 s) the vehicle holds and says so
    txt = recv(m, "STATUSTEXT", 5, lambda s: "Offboard lost" in s.text)
    assert txt is not None
    hb = recv(m, "HEARTBEAT", 3, lambda h: (h.custom_mode >> 16) & 0xFF == 4)
    assert hb is not None
    time.sleep(1.0)
    assert math.hypot(latest(m, "LOCAL_POSITION_NED").vx, latest(m, "LOCAL_POSITION_NED").vy) < 0.05
    m.close()


def test_mavsdk_offboard_drives_the_px4_flavour(px4):
    """MAVSDK's offboard plugin starts OFFBOARD (after its first setpoint) and drives the rover
    with body velocity setpoints."""
    import asyncio

    from mavsdk import ComponentType, Configuration
    from mavsdk.asyncio import Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def pos(tel):
        async for pv in tel.subscribe_position_velocity_ned():
            return pv

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"tcpout://127.0.0.1:{px4}")
            system = await m.first_autopilot(timeout_s=10.0)
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await act.arm()
            await off.set_velocity_body(VelocityBodyYawspeed(0.6, 0.0, 0.0, 0.0))
            await off.start()
            a = await asyncio.wait_for(pos(tel), 5)
            await asyncio.sleep(3.0)
            b = await asyncio.wait_for(pos(tel), 5)
            await off.stop()
            return a, b

    a, b = asyncio.run(main())
    moved = math.hypot(b.position.north_m - a.position.north_m, b.position.east_m - a.position.east_m)
    assert 1.2 < moved < 2.2                                        # ~0.6 m/s for ~3 s
    assert abs(b.position.east_m - a.position.east_m) > 0.9 * moved  # straight ahead: east (yaw 0 in ENU)


def test_request_data_stream_and_set_mode_message(sitl):
    m = sitl
    assert m.wait_heartbeat(timeout=5)
    # stop the position group, then ask for it at 10 Hz
    m.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_POSITION, 0, 0)
    time.sleep(0.5)
    m.recv_match(type="LOCAL_POSITION_NED", blocking=False)
    while m.recv_match(type="LOCAL_POSITION_NED", blocking=False) is not None:
        pass
    assert recv(m, "LOCAL_POSITION_NED", 1.0) is None
    m.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_POSITION, 10, 1)
    stamps = []
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        lp = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.3)
        if lp is not None:
            stamps.append(lp.time_boot_ms)
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert len(gaps) > 5 and abs(sum(gaps) / len(gaps) - 100) <= 3
    # the SET_MODE message (not the command) also changes the mode
    m.mav.set_mode_send(1, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
    assert recv(m, "HEARTBEAT", 3, lambda h: h.get_srcSystem() == 1 and h.custom_mode == 15) is not None


def test_position_and_yaw_targets(sitl):
    m = sitl
    guided_armed(m)
    n0 = latest(m, "LOCAL_POSITION_NED")
    # position in LOCAL_OFFSET_NED: 2 m north of here (mask 3580: position only)
    m.mav.set_position_target_local_ned_send(0, 1, 1, 7, 3580, 2.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    time.sleep(12.0 / SPEEDUP)
    lp = latest(m, "LOCAL_POSITION_NED")
    assert math.hypot(lp.x - (n0.x + 2.0), lp.y - n0.y) < 0.4 and math.hypot(lp.vx, lp.vy) < 0.1
    # yaw only (mask 2559: yaw used, rate ignored) turns in place to the heading (NED 180 deg: south)
    end = time.monotonic() + 8.0 / SPEEDUP
    while time.monotonic() < end:
        m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2559, 0, 0, 0, 0, 0, 0, 0, 0, 0, math.pi, 0)
        time.sleep(0.05)
    att = latest(m, "ATTITUDE")
    assert abs((att.yaw - math.pi + math.pi) % (2 * math.pi) - math.pi) < 0.1

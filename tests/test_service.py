"""The service: config validation, the systemd unit and notify protocol, and end-to-end runs
against the SITL stub (separate processes on loopback, judged by the SITL's ground truth)."""

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rovernav.demo import free_port, run_demo, write_service_config
from rovernav.service.config import ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[1]
SCN = ROOT / "configs" / "scenarios"
MAP = str(ROOT / "configs" / "maps" / "field30.txt")


def test_shipped_configs_load():
    for name in ("sitl.toml", "rover.toml"):
        cfg = load_config(ROOT / "configs" / name)
        assert cfg.vehicle.autopilot == "ardupilot" and Path(cfg.map.file).is_file()
    assert load_config(ROOT / "configs" / "rover.toml").vehicle.allow_arm is False


@pytest.mark.parametrize("doc, key, why", [
    ({"vehicle": {"colour": "red"}}, "vehicle.colour", "unknown key"),
    ({"radio": {}}, "radio", "unknown section"),
    ({"vehicle": {"control_rate_hz": "fast"}}, "vehicle.control_rate_hz", "finite number"),
    ({"vehicle": {"control_rate_hz": 2.0}}, "vehicle.control_rate_hz", ">= 10"),
    ({"vehicle": {"autopilot": "inav"}}, "vehicle.autopilot", "one of ardupilot, px4"),
    ({"vehicle": {"allow_arm": 1}}, "vehicle.allow_arm", "true or false"),
    ({"limits": {"v_max": float("nan")}}, "limits.v_max", "finite"),
    ({"safety": {"safe_speed": 3.0}}, "safety.safe_speed", "<= limits.v_max"),
    ({"zenoh": {"connect": ["127.0.0.1:7447"]}}, "zenoh.connect", "tcp/127.0.0.1:7447"),
    ({"map": {"file": "nope.txt"}}, "map.file", "no such map file"),
    ({"vehicle": {"steering": "tank"}}, "vehicle.steering", "one of skid, car"),
    ({"vehicle": {"min_turn_radius_m": 0.0}}, "vehicle.min_turn_radius_m", ">= 0.05"),
    ({"vehicle": {"response_time_s": -1.0}}, "vehicle.response_time_s", ">= 0.0"),
    ({"map": {"file": "", "fence": False}}, "map.file", "the autopilot's fence then gives the map"),
    ({"perception": {"proximity": "sonar"}}, "perception.proximity", "one of off, obstacle_distance"),
    ({"limits": {"min_speed": 1.0, "v_max": 1.0}}, "limits.min_speed", "below v_max"),
    ({"vehicle": {"autopilot_limits": "yes"}}, "vehicle.autopilot_limits", "true or false"),
])
def test_bad_config_names_the_key(doc, key, why):
    doc.setdefault("map", {}).setdefault("file", MAP)
    with pytest.raises(ConfigError) as e:
        parse_config(doc, "test.toml", ROOT)
    assert e.value.key == key and why in str(e.value)


def test_bad_config_fails_the_command_at_start(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[map]\nfile = "{MAP}"\n[vehicle]\ncontrol_rate_hz = 500\n')
    r = subprocess.run([sys.executable, "-m", "rovernav", "run", "--config", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "vehicle.control_rate_hz: must be <= 50" in r.stderr


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_unit_verifies(tmp_path):
    unit = (ROOT / "systemd" / "rovernav.service").read_text()
    exe = Path(sys.executable).with_name("rovernav")
    assert "Type=notify" in unit and "WatchdogSec=" in unit and "Restart=on-failure" in unit
    for k in ("NoNewPrivileges=yes", "ProtectSystem=strict", "ProtectHome=yes", "PrivateTmp=yes", "DevicePolicy=closed"):
        assert k in unit
    local = tmp_path / "rovernav.service"
    local.write_text(unit.replace("/opt/rovernav/.venv/bin/rovernav", str(exe)))
    r = subprocess.run(["systemd-analyze", "verify", str(local)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if "rovernav.service" in ln]
    assert not problems, problems


def test_car_u_turn_end_to_end_against_the_stub(tmp_path):
    """The service as a car (vehicle.steering from the scenario) through the U-turn scenario of
    the stub's car, judged by the stub's ground truth."""
    rep = run_demo(SCN / "uturn_car.toml", speedup=4.0, progress=None, workdir=tmp_path)
    assert rep["service_state"] == "arrived" and rep["success"], rep
    assert rep["collisions_static"] == 0 and rep["collisions_moving"] == 0 and rep["min_clearance_static"] > 0


@pytest.mark.parametrize("name", ["cross", "oblique", "head_on"])
def test_paper_scenarios_end_to_end(name, tmp_path):
    """SITL stub and service as separate processes (MAVLink TCP, Zenoh peer-to-peer on loopback);
    the goal goes over Zenoh; success and collisions come from the SITL's ground truth."""
    rep = run_demo(SCN / f"{name}.toml", speedup=4.0, progress=None, workdir=tmp_path)
    assert rep["service_state"] == "arrived", rep
    assert rep["success"], rep
    assert rep["collisions_moving"] == 0 and rep["collisions_stopped"] == 0 and rep["collisions_static"] == 0
    assert rep["min_clearance_dynamic"] > 0 and rep["min_clearance_static"] > 0
    assert rep["exit_codes"] == {"service": 0, "sitl": 0}
    # the service said what it did, one line per event, in order
    text = (tmp_path / "service.log").read_text()
    events = ["rovernav.service: rovernav", "starting", "vehicle link up", "goal accepted: (26.00, 23.00)",
              "vehicle mode GUIDED, armed", "plan: ", "-> driving", "driving -> arrived: within goal tolerance",
              "stopped (state arrived"]
    where = [text.find(e) for e in events]
    assert all(i >= 0 for i in where), [e for e, i in zip(events, where) if i < 0]
    assert len(text.splitlines()) < 60                          # no per-cycle lines
    # the stub's demand ramps, read as ArduPilot's parameters (the scenario's 1.5 m/s^2 way down)
    # (ATC_STR_ACC_MAX: the scenario's acc_w, 3 rad/s^2, in deg/s^2)
    assert "autopilot limits (ATC_ACCEL_MAX 1, ATC_DECEL_MAX 1.5, ATC_STR_RAT_MAX 120, ATC_STR_ACC_MAX 171.887, " \
           "ATC_STOP_SPEED 0): the " \
           "configured limits " \
           "are within them" in text


@pytest.mark.parametrize("proximity", ["off", "obstacle_distance"])
def test_service_fed_only_range_sensors_end_to_end(proximity, tmp_path):
    """``python -m sitl --sensor scan`` with ``rovernav run``: the stub publishes no detections,
    only lidar scans on Zenoh (proximity off) or only its proximity sectors over MAVLink
    (OBSTACLE_DISTANCE; the scan topic unread). The service's own perception must find the
    crossing mover; the stub's ground truth judges."""
    rep = run_demo(SCN / "cross.toml", speedup=4.0, progress=None, workdir=tmp_path, sensor="scan",
                   proximity=proximity)
    assert rep["service_state"] == "arrived" and rep["success"], rep
    assert rep["collisions_moving"] == 0 and rep["collisions_stopped"] == 0 and rep["collisions_static"] == 0
    last = json.loads((tmp_path / "status.jsonl").read_text().splitlines()[-1])
    source = "scans" if proximity == "off" else "obstacle_distances"
    assert last["counters"].get(source, 0) > 100, last["counters"]
    assert last["perception"]["clusters"] > 10                    # it saw the mover by itself
    assert not any(k.startswith("detection") for k in last["dropped"]), last["dropped"]


@pytest.fixture
def stack(tmp_path):
    """SITL + service + an independent Zenoh peer of the test; yields (session, recorder, procs)."""
    import zenoh

    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    mport, zport = free_port(), free_port()
    write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{mport}", zport, MAP)
    notify = tmp_path / "notify.sock"
    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ns.bind(str(notify))
    ns.settimeout(0.2)
    env = dict(os.environ, NOTIFY_SOCKET=str(notify))
    svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(tmp_path / "svc.toml")],
                           stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT, env=env)
    from rovernav.demo import _wait_port
    _wait_port(zport, svc)
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN / "cross.toml"), "--mavlink",
                             f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup", "4",
                             "--log", str(tmp_path / "truth.jsonl")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))
    got: dict[str, list] = {}
    lock = threading.Lock()

    def rec(sample):
        topic = str(sample.key_expr).rsplit("/", 1)[1]
        with lock:
            got.setdefault(topic, []).append(json.loads(sample.payload.to_string()))

    sub = session.declare_subscriber("rovernav/rover1/*", rec)
    notes: list[str] = []

    def read_notify():
        while svc.poll() is None:
            try:
                notes.append(ns.recv(4096).decode())
            except (socket.timeout, OSError):
                pass

    th = threading.Thread(target=read_notify, daemon=True)
    th.start()
    yield session, got, lock, notes, svc, sitl, zport
    sub.undeclare()
    for p in (svc, sitl):
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    session.close()
    th.join(2)
    ns.close()


def _wait(cond, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return False


def test_zenoh_topics_goals_and_notify(stack, request):
    session, got, lock, notes, svc, sitl, zport = stack
    status = lambda: got.get("status", [{}])[-1]  # noqa: E731
    assert _wait(lambda: "status" in got and status().get("state") in ("waiting_guided", "idle"), 30)
    # a goal inside an obstacle is refused with a reason (block box(13, 11, 16, 15) of field30)
    session.put("rovernav/rover1/goal", json.dumps({"x": 14.5, "y": 13.0}))
    assert _wait(lambda: "goal refused" in status().get("reason", ""), 10)
    assert "obstacle" in status()["reason"]
    session.put("rovernav/rover1/goal", "not json")
    assert _wait(lambda: status().get("dropped", {}).get("goal_malformed", 0) >= 1, 10)
    # an operator follows the transitions with rovernav status --watch (a process of its own)
    watch = subprocess.Popen([sys.executable, "-m", "rovernav", "status", "--connect", f"tcp/127.0.0.1:{zport}",
                              "--watch"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(watch.stdout.readline, "")), daemon=True)
    reader.start()
    request.addfinalizer(lambda: watch.poll() is None and watch.kill())  # even when an assertion below fails
    assert _wait(lambda: any(ln.startswith("state ") for ln in lines), 30), (lines, watch.poll())
    # a valid goal is followed
    session.put("rovernav/rover1/goal", json.dumps({"x": 10.0, "y": 7.0, "frame": "map"}))
    assert _wait(lambda: status().get("state") == "arrived", 60), status()
    assert _wait(lambda: any("  arrived: within goal tolerance" in ln for ln in lines), 10), lines
    watch.terminate()
    watch.wait(10)
    reader.join(5)
    assert any("  driving: " in ln for ln in lines), lines            # one line per transition
    with lock:
        for topic in ("pose", "path", "tracks", "cmd", "status"):
            assert got.get(topic), topic
            for m in got[topic][-5:]:
                assert "stamp" in m and "frame" in m
        p = got["pose"][-1]
        assert {"x", "y", "yaw", "v", "w"} <= set(p) and abs(p["x"] - 10.0) < 0.5 and abs(p["y"] - 7.0) < 0.5
        assert got["path"][-1]["points"][-1] == [10.0, 7.0]
        assert {"v", "w", "state", "reason"} <= set(got["cmd"][-1]) and got["cmd"][-1]["v"] == 0.0    # stopped explicitly
        assert all(isinstance(c["reason"], str) and c["reason"] for c in got["cmd"])     # why each command
    # rovernav status: the queryable, as an operator reads it
    out = subprocess.run([sys.executable, "-m", "rovernav", "status", "--connect", f"tcp/127.0.0.1:{zport}", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["state"] == "arrived"
    out = subprocess.run([sys.executable, "-m", "rovernav", "status", "--connect", f"tcp/127.0.0.1:{zport}"],
                         capture_output=True, text=True, timeout=60)
    assert out.stdout.startswith("state     arrived: within goal tolerance") and "vehicle   connected" in out.stdout
    # the queryables answer
    replies = list(session.get("rovernav/rover1/config"))
    cfg = json.loads(replies[0].ok.payload.to_string())
    assert cfg["vehicle"]["name"] == "rover1"
    # systemd notify: READY after the link, STATUS lines, WATCHDOG pings
    assert any(n == "READY=1" for n in notes)
    assert any(n.startswith("STATUS=") for n in notes) and notes.count("WATCHDOG=1") > 5
    svc.terminate()
    assert svc.wait(10) == 0


def test_sitl_killed_and_restarted_mid_run(stack, tmp_path):
    """Kill the SITL while driving: the service holds and says why, sends nothing computed from
    stale data; the SITL comes back on the same port (a fresh vehicle at the start, disarmed):
    the service reconnects, sets it up again as its config allows, replans and reaches the goal."""
    session, got, lock, notes, svc, sitl, zport = stack
    status = lambda: got.get("status", [{}])[-1]  # noqa: E731
    assert _wait(lambda: status().get("state") in ("waiting_guided", "idle"), 30)
    session.put("rovernav/rover1/goal", json.dumps({"x": 12.0, "y": 7.0}))
    assert _wait(lambda: status().get("state") == "driving" and got.get("cmd") and got["cmd"][-1]["v"] > 0.3, 30)
    sitl.kill()
    sitl.wait(5)
    t_kill = time.monotonic()
    assert _wait(lambda: status().get("state") == "holding", 5), status()
    assert "pose older than" in status()["reason"] or "link lost" in status()["reason"]
    with lock:
        n_cmd = len(got["cmd"])
    time.sleep(1.5)
    with lock:
        later = got["cmd"][n_cmd:]
    assert all(c["v"] == 0.0 and c["w"] == 0.0 for c in later)       # only stops while the vehicle is gone
    # restart the SITL on the same MAVLink port
    mport = _svc_mavlink_port(tmp_path)
    zport = _svc_zenoh_port(tmp_path)
    sitl2 = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN / "cross.toml"), "--mavlink",
                              f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup", "4",
                              "--log", str(tmp_path / "truth2.jsonl")],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait(lambda: status().get("state") == "arrived", 90), status()
        rows = [json.loads(x) for x in (tmp_path / "truth2.jsonl").read_text().splitlines()]
        assert rows[-1]["collisions_moving"] == 0 and abs(rows[-1]["x"] - 12.0) < 0.5
        assert time.monotonic() - t_kill > 1.0
    finally:
        sitl2.terminate()
        sitl2.wait(10)
    # the fault and the recovery are in the log, with their reasons, in order
    text = (tmp_path / "svc.log").read_text()
    at = 0
    for line in ("-> driving", "WARNING rovernav.service: driving -> holding: ", "vehicle link lost",
                 "vehicle link up", "-> arrived: within goal tolerance"):
        i = text.find(line, at)
        assert i >= 0, (line, text[at:at + 3000])
        at = i


def _svc_cfg(tmp_path):
    import tomllib
    return tomllib.loads((tmp_path / "svc.toml").read_text())


def _svc_mavlink_port(tmp_path):
    return int(_svc_cfg(tmp_path)["vehicle"]["mavlink"].rsplit(":", 1)[1])


def _svc_zenoh_port(tmp_path):
    return int(_svc_cfg(tmp_path)["zenoh"]["listen"][0].rsplit(":", 1)[1])


def test_px4_offboard_end_to_end(tmp_path):
    """The service drives the stub's PX4 flavour through MAVSDK's offboard plugin (real time:
    MAVSDK's telemetry has no vehicle timestamps)."""
    import zenoh

    from rovernav.demo import _wait_port
    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    mport, zport = free_port(), free_port()
    write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{mport}", zport, MAP, vehicle={"autopilot": "px4"})
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN / "cross.toml"), "--mavlink",
                             f"tcp:127.0.0.1:{mport}", "--autopilot", "px4", "--log", str(tmp_path / "truth.jsonl")],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    sitl.stdout.readline()
    svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(tmp_path / "svc.toml"),
                            "--goal", "10,7"], stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT)
    got = []
    try:
        _wait_port(zport, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))
        sub = session.declare_subscriber("rovernav/rover1/status", lambda s: got.append(json.loads(s.payload.to_string())))
        assert _wait(lambda: got and got[-1]["state"] == "arrived", 60), got[-1] if got else None
        sub.undeclare()
        session.close()
    finally:
        for p in (svc, sitl):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    rows = [json.loads(x) for x in (tmp_path / "truth.jsonl").read_text().splitlines()]
    assert abs(rows[-1]["x"] - 10.0) < 0.6 and abs(rows[-1]["y"] - 7.0) < 0.6
    assert rows[-1]["collisions_moving"] == 0 and rows[-1]["collisions_static"] == 0


def test_px4_without_mavsdk_fails_at_start_naming_the_extra(monkeypatch):
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mavsdk" else real(name, *a))
    with pytest.raises(ConfigError, match=r"vehicle.autopilot: px4 needs the mavsdk package \(pip install 'rovernav\[px4\]'\)"):
        parse_config({"vehicle": {"autopilot": "px4"}, "map": {"file": MAP}}, None, ROOT)


def test_published_json_writes_non_finite_numbers_as_null_and_the_rest_as_json_does():
    from rovernav.service.zenoh_link import to_json
    msg = {"v": 0.5, "ttc": float("inf"), "gap": [1.0, float("nan"), (2, -float("inf"))],
           "nested": {"a": {"b": float("nan")}}, "ok": [1, "x", None, True]}
    assert json.loads(to_json(msg)) == {"v": 0.5, "ttc": None, "gap": [1.0, None, [2, None]],
                                        "nested": {"a": {"b": None}}, "ok": [1, "x", None, True]}
    finite = {"stamp": 12.5, "tracks": [{"id": 3, "x": -1.25, "v": [0.1, 0.2]}], "state": "driving"}
    assert to_json(finite) == json.dumps(finite)

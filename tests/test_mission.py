"""Mission following: a ground station uploads a mission (mission protocol) to the autopilot,
the service is asked over Zenoh to follow it, drives the waypoints in order with full
avoidance, and reports progress as ArduPilot does (MISSION_ITEM_REACHED, MISSION_CURRENT, which
the autopilot forwards to the ground station). Against the stub here; tests/test_firmware.py
does it on the real firmware."""

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from rovernav.demo import _wait_port, free_port, stop_processes, write_service_config
from rovernav.geometry import ned_to_latlon
from rovernav.service.config import ZenohConfig
from rovernav.service.zenoh_link import make_config
from sitl.ardupilot import GroundStation

ROOT = Path(__file__).resolve().parents[1]
HOME = (47.397742, 8.545594)


def _ll(x, y):
    return ned_to_latlon(y, x, HOME)


def test_a_mission_uploaded_to_the_stub_is_driven_in_order(tmp_path):
    wps = [(8.0, 6.0), (16.0, 6.5), (20.0, 17.0)]
    m_svc, m_gcs, zport = free_port(), free_port(), free_port()
    write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{m_svc}", zport,
                         ROOT / "configs" / "maps" / "field30.txt")
    procs = []
    session = gcs = None
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(tmp_path / "svc.toml")],
                                      stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT))
        _wait_port(zport, procs[0])
        procs.append(subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(ROOT / "configs" / "scenarios" / "cross.toml"),
                                       "--mavlink", f"tcp:127.0.0.1:{m_svc}", "--mavlink", f"tcp:127.0.0.1:{m_gcs}",
                                       "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup", "4",
                                       "--log", str(tmp_path / "truth.jsonl"), "--truth-hz", "10"],
                                      stdout=open(tmp_path / "sitl.log", "w"), stderr=subprocess.STDOUT))
        gcs = GroundStation(f"tcp:127.0.0.1:{m_gcs}", timeout_s=30)
        gcs.upload_mission([_ll(*p) for p in wps])
        gcs.arm_guided(timeout_s=30)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))
        statuses = []
        sub = session.declare_subscriber("rovernav/rover1/status", lambda s: statuses.append(json.loads(s.payload.to_string())))
        end = time.monotonic() + 30
        while time.monotonic() < end and not (statuses and statuses[-1]["vehicle"]["armed"]):
            time.sleep(0.1)
        session.put("rovernav/rover1/command", json.dumps({"cmd": "follow_mission"}))
        reached, current = [], []
        end = time.monotonic() + 120
        while time.monotonic() < end and not (len(reached) >= 3 and current and current[-1] == 4):
            msg = gcs.recv(["MISSION_ITEM_REACHED", "MISSION_CURRENT"], timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ITEM_REACHED" and msg.get_srcComponent() == 191:
                reached.append(msg.seq)
            elif msg.get_type() == "MISSION_CURRENT" and msg.get_srcComponent() == 191:
                current.append(msg.seq)
        sub.undeclare()
    finally:
        if gcs is not None:
            gcs.close()
        stop_processes(procs)
        if session is not None:
            session.close()
    assert reached == [1, 2, 3], (reached, (tmp_path / "svc.log").read_text()[-3000:])
    assert current[:1] == [1] and current[-1] == 4                  # then the mission's end
    rows = [json.loads(x) for x in (tmp_path / "truth.jsonl").read_text().splitlines()]
    visits = [min(range(len(rows)), key=lambda i: math.dist((rows[i]["x"], rows[i]["y"]), p)) for p in wps]
    assert visits == sorted(visits)                                  # in order
    assert all(math.dist((rows[i]["x"], rows[i]["y"]), p) < 0.5 for i, p in zip(visits, wps))
    assert rows[-1]["collisions_moving"] == 0 and rows[-1]["collisions_static"] == 0
    log = (tmp_path / "svc.log").read_text()
    assert "mission: 3 waypoints (of 4 items)" in log and "mission complete" in log

"""Fault injection on the MAVLink link between the service and the SITL (real processes,
loopback UDP through sitl.faultproxy), judged by the SITL's ground truth."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path


import pytest

from rovernav.demo import _wait_port, free_port, stop_processes, write_service_config
from rovernav.faults import PROFILES, run_faulted

ROOT = Path(__file__).resolve().parents[1]
SCN = ROOT / "configs" / "scenarios"


def timeline(statuses) -> list:
    """(vehicle time, state, reason, controller state) at every change: what a failure shows."""
    out, prev = [], None
    for _, s in statuses:
        k = (s["state"], s["reason"], s.get("controller"))
        if k != prev:
            out.append((s.get("stamp"),) + k)
            prev = k
    return out


def test_lossy_delayed_link_still_reaches_the_goal(tmp_path):
    """20 % loss and 100 +- 50 ms delay each way on the MAVLink link (UDP), in real time: goal
    reached, no collision (ground truth)."""
    r = run_faulted(tmp_path, "head_on", PROFILES["lossy"])
    assert r.final_state == "arrived", (timeline(r.statuses), r.truth[-1], r.proxy)
    assert r.success, r.row()
    assert int(r.proxy.split("dropped ")[1].split(",")[0]) > 50          # faults happened


def test_outage_stops_the_rover_then_it_resumes(tmp_path):
    """A 2 s MAVLink outage while driving: the service sees the stale pose within its 0.5 s
    threshold and holds; nothing but zero is commanded while the pose is stale; after the link
    returns it drives on to the goal."""
    r = run_faulted(tmp_path, "head_on", PROFILES["outage"])
    states = [(t, s["state"], s["reason"]) for t, s in r.statuses]
    hold = [t for t, st, why in states if st == "holding"]
    assert hold, states[-10:]
    assert any("pose older than" in why or "link lost" in why for _, st, why in states if st == "holding")
    t_hold = hold[0]
    resumed = [t for t, st, _ in states if st == "driving" and t > t_hold]
    assert resumed and r.final_state == "arrived", timeline(r.statuses)
    # between entering holding and resuming, every published command is a stop
    during = [c for t, c in r.cmds if t_hold < t < resumed[0]]
    assert all(c["v"] == 0.0 and c["w"] == 0.0 for c in during)
    assert r.success, r.row()
    assert int(r.proxy.split("outage_dropped ")[1].split(",")[0]) > 10


def test_tcp_link_with_latency_and_a_cut_connection(tmp_path):
    """The MAVLink link over TCP through the proxy: 100 +- 50 ms delay, a fifth of the chunks one
    retransmission timeout late, and the connection cut 20 s in (real time). The service reconnects (the
    cut is seen as a lost link: it holds and sends nothing meanwhile) and arrives."""
    r = run_faulted(tmp_path, "cross", PROFILES["tcp"])       # head-on under it: `rovernav faults`
    assert r.final_state == "arrived", (timeline(r.statuses), r.truth[-1], r.proxy)
    assert r.success, r.row()
    st = dict(kv.rsplit(" ", 1) for kv in r.proxy.split(": ", 1)[1].strip().split(", "))
    assert int(st["resets"]) == 1 and int(st["connections"]) >= 2 and int(st["rto_delayed"]) > 20, st
    assert r.holds >= 1, timeline(r.statuses)
    # TIMESYNC measured the round trip through the proxy (>= 2 x 50 ms) and the controller
    # planned from the pose predicted that far ahead (without it the rover overshot the goal)
    rtts = [s["rtt_ms"] for _, s in r.statuses if s.get("rtt_ms") is not None]
    assert rtts and max(rtts) >= 100.0 and any(s.get("latency_compensation_s", 0) > 0.05 for _, s in r.statuses)


def test_detection_feed_stall_slows_to_the_safe_speed(tmp_path):
    """The detection feed stalls for 3 s while the oncoming obstacle approaches: the service
    limits the speed to safety.safe_speed and says why, then drives on when detections return."""
    import zenoh

    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    m, z = free_port(), free_port()
    write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{m}", z)
    statuses, procs = [], []
    try:
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(tmp_path / "svc.toml"),
                                "--goal", "26,23"], stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT)
        procs.append(svc)
        _wait_port(z, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{z}"])))
        sub = session.declare_subscriber("rovernav/rover1/status",
                                         lambda s: statuses.append(json.loads(s.payload.to_string())))
        sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN / "head_on.toml"), "--mavlink",
                                 f"tcp:127.0.0.1:{m}", "--zenoh", f"tcp/127.0.0.1:{z}", "--speedup", "2",
                                 "--log", str(tmp_path / "truth.jsonl"), "--truth-hz", "10",
                                 "--stall-detections", "18:3"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sitl)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 90 and not (statuses and statuses[-1]["state"] in ("arrived", "fault")):
            time.sleep(0.2)
        sub.undeclare()
        session.close()
    finally:
        for pr in reversed(procs):
            if pr.poll() is None:
                pr.terminate()
                pr.wait(10)
    reasons = [s["reason"] for s in statuses]
    slow = [r for r in reasons if r.startswith("no obstacle detections")]
    assert slow and "speed limited to 0.3 m/s" in slow[0]
    assert "obstacle detections again" in reasons
    assert statuses[-1]["state"] == "arrived"
    rows = [json.loads(x) for x in (tmp_path / "truth.jsonl").read_text().splitlines()]
    # from the timeout (1 s of vehicle time after the last scan) plus braking (1 m/s to 0.3 m/s
    # takes about 1.2 s) to the stall's end
    during = [r for r in rows if 18.0 + 1.0 + 1.5 <= r["t"] < 21.0]
    assert len(during) >= 5
    assert all(abs(r["v"]) <= 0.3 + 0.05 for r in during), [(r["t"], round(r["v"], 3)) for r in during]
    assert rows[-1]["collisions_moving"] == 0


def _start_sitl(tmp_path, mport, zport, log="truth.jsonl", speedup=2.0, scenario="head_on"):
    return subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN / f"{scenario}.toml"), "--mavlink",
                             f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup", str(speedup),
                             "--log", str(tmp_path / log), "--truth-hz", "10"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


class StatusWatch:
    """A Zenoh peer of the test that records the service's status messages."""

    def __init__(self, zport: int) -> None:
        import zenoh

        from rovernav.service.config import ZenohConfig
        from rovernav.service.zenoh_link import make_config
        self.items, self.lock = [], threading.Lock()
        self.session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))
        self.sub = self.session.declare_subscriber(
            "rovernav/rover1/status", lambda s: self._add(json.loads(s.payload.to_string())))

    def _add(self, st) -> None:
        with self.lock:
            self.items.append(st)

    def last(self) -> dict:
        with self.lock:
            return self.items[-1] if self.items else {}

    def wait(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond(self.last()):
                return True
            time.sleep(0.1)
        return False

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _truth(tmp_path, log="truth.jsonl"):
    p = tmp_path / log
    return [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else []


def test_service_killed_and_restarted_drives_on_to_the_goal(tmp_path):
    """SIGKILL the service while it drives: the autopilot's own GUID_TIMEOUT stops the rover
    (nothing else can); started again by hand as systemd would, the service finds the goal in
    its state file, resumes it without an operator and arrives, without collision."""
    mport, zport = free_port(), free_port()
    cfg = write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{mport}", zport,
                               state={"file": str(tmp_path / "state.json")})
    procs, watch = [], None
    try:
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg), "--goal", "26,23"],
                               stdout=open(tmp_path / "svc1.log", "w"), stderr=subprocess.STDOUT)
        procs.append(svc)
        _wait_port(zport, svc)
        procs.append(_start_sitl(tmp_path, mport, zport))
        end = time.monotonic() + 60
        while time.monotonic() < end and not any(r["v"] > 0.5 for r in _truth(tmp_path)):
            time.sleep(0.2)
        assert any(r["v"] > 0.5 for r in _truth(tmp_path)), "the rover never drove"
        assert json.loads((tmp_path / "state.json").read_text())["goal"] == [26.0, 23.0]
        svc.kill()
        svc.wait(5)
        t_kill = _truth(tmp_path)[-1]["t"]
        time.sleep(3.0)                       # > GUID_TIMEOUT (3 s of simulated time at 2x)
        rows = _truth(tmp_path)
        after = [r for r in rows if r["t"] > t_kill + 3.0 + 1.0]      # timeout, then braking
        assert after and all(abs(r["v"]) < 0.02 for r in after), [(r["t"], r["v"]) for r in rows[-20:]]
        assert not rows[-1]["goal_reached"]
        svc2 = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg)],
                                stdout=open(tmp_path / "svc2.log", "w"), stderr=subprocess.STDOUT)
        procs.append(svc2)
        _wait_port(zport, svc2)
        watch = StatusWatch(zport)
        assert watch.wait(lambda st: st.get("state") == "arrived", 90), watch.last()
        assert watch.last()["counters"].get("goal_resumed") == 1
        assert any("resumed from" in st.get("reason", "") for st in watch.items) or \
            watch.items[0].get("counters", {}).get("goal_resumed") == 1
        assert json.loads((tmp_path / "state.json").read_text())["goal"] is None     # done: nothing to resume
    finally:
        if watch is not None:
            watch.close()
        stop_processes(procs)
    last = _truth(tmp_path)[-1]
    assert last["goal_reached"] and last["collisions_moving"] == 0 and last["collisions_static"] == 0


def test_systemd_watchdog_pings_stop_only_when_the_service_stalls(tmp_path):
    """With a real NOTIFY_SOCKET: WATCHDOG=1 pings flow while the service runs; a stalled
    process (SIGSTOP for 3 s, longer than WatchdogSec=2) sends none, so systemd would restart
    it; after SIGCONT they resume. A vehicle that goes away is not a stall: the service keeps
    pinging (a restart cannot bring the vehicle back) and holds, saying why."""
    import signal
    import socket
    mport, zport = free_port(), free_port()
    cfg = write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{mport}", zport)
    sock_path = tmp_path / "notify.sock"
    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ns.bind(str(sock_path))
    ns.settimeout(0.1)
    notes, stop = [], threading.Event()

    def reader():
        while not stop.is_set():
            try:
                notes.append((time.monotonic(), ns.recv(4096).decode()))
            except (socket.timeout, OSError):
                pass

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    procs = []
    pings = lambda a, b: [t for t, n in notes if n == "WATCHDOG=1" and a <= t < b]  # noqa: E731
    try:
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg), "--goal", "26,23"],
                               stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT,
                               env=dict(os.environ, NOTIFY_SOCKET=str(sock_path)))
        procs.append(svc)
        _wait_port(zport, svc)
        sitl = _start_sitl(tmp_path, mport, zport)
        procs.append(sitl)
        end = time.monotonic() + 30
        while time.monotonic() < end and not any(n == "READY=1" for _, n in notes):
            time.sleep(0.1)
        time.sleep(2.0)
        t0 = time.monotonic()
        assert len(pings(t0 - 2.0, t0)) >= 10, notes[-5:]
        svc.send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        time.sleep(3.0)
        t_cont = time.monotonic()
        svc.send_signal(signal.SIGCONT)
        time.sleep(2.0)
        # a ping sent just before the stop may arrive a few ms into it
        assert pings(t_stop + 0.05, t_cont) == [], "pings while the process was stopped"
        assert len(pings(t_cont, t_cont + 2.0)) >= 5, "no pings after SIGCONT"
        sitl.kill()
        sitl.wait(5)
        t_gone = time.monotonic()
        time.sleep(4.0)
        assert len(pings(t_gone + 1.0, t_gone + 4.0)) >= 10, "the service stopped pinging without a vehicle"
        assert svc.poll() is None
    finally:
        stop.set()
        stop_processes(procs)
        th.join(2)
        ns.close()
    assert any(n.startswith("STATUS=holding") for _, n in notes if _ > t_gone), [n for _, n in notes][-5:]


LATE_SKID = """name = "late_skid"
description = "A skid-steer rover that slows down late: the firmware-fitted skid's speed loop (probe_skid), its lag doubled."
duration_s = 600.0
seed = 0
physics_dt_s = 0.02

[map]
file = "{map}"

[rover]
start = [3.0, 4.0, 0.0]
radius_m = 0.3
v_min = -0.3
v_max = 1.0
w_max = 1.5
acc_v = 1.0
dec_v = 1.0
acc_w = 2.094
dec_w = 2.094
lag_s = 0.45
speed_i = 0.58
brake_lag_s = 0.45
steering = "skid"
steer_lag_s = 0.1

[goal]
xy = [13.0, 2.0]
tolerance_m = 0.3

[sensor]
range_m = 8.0
rate_hz = 10.0
noise_m = 0.05
"""


def test_a_restarted_service_counts_the_stop_lag_it_measured_on_the_vehicle(tmp_path):
    """A rover whose speed lags its demand: the service measures the lag on its stops and
    slow-downs (the stops after arriving too) and keeps it in its state file, with the
    autopilot's speed-loop tuning. Started again (as systemd does), it takes that lag as told
    from the start, before this run measured anything. Once
    the kept record says the speed loop was tuned otherwise (ATC_SPEED_P), the lag is measured
    again, and the log says why."""
    from rovernav.control import RobotLimits
    from rovernav.control.kinematics import StopResponse
    scn = tmp_path / "late_skid.toml"
    scn.write_text(LATE_SKID.format(map=ROOT / "configs" / "maps" / "field30.txt"))
    mport, zport = free_port(), free_port()
    state = tmp_path / "state.json"
    cfg = write_service_config(tmp_path / "svc.toml", f"tcp:127.0.0.1:{mport}", zport, vehicle={"steering": "skid"},
                               state={"file": str(state)})
    procs, watch = [], None

    def start(n):
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg)],
                               stdout=open(tmp_path / f"svc{n}.log", "w"), stderr=subprocess.STDOUT)
        procs.append(svc)
        _wait_port(zport, svc)
        return svc, StatusWatch(zport)

    def log_says(n, text, timeout=60.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in (tmp_path / f"svc{n}.log").read_text():
                return True
            time.sleep(0.1)
        return False

    try:
        svc, watch = start(1)
        procs.append(subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(scn), "--mavlink",
                                       f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup", "2",
                                       "--log", str(tmp_path / "truth.jsonl"), "--truth-hz", "10"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        assert log_says(1, "vehicle response: no vehicle response kept yet"), (tmp_path / "svc1.log").read_text()[-3000:]
        # nothing known of this vehicle: limits.unmeasured_stop_lag_s (0.25 s) is assumed meanwhile
        assert log_says(1, "braking, assumed: a stop lag of 0.25 s until one is measured on this vehicle")
        assert watch.wait(lambda st: st.get("limits", {}).get("stop_lag_s") == 0.25
                          and st["vehicle_response"]["assumed_stop_lag_s"] == 0.25, 30), watch.last()
        for goal in ((13.0, 2.0), (4.0, 9.0), (13.0, 2.0), (4.0, 9.0)):
            watch.session.put("rovernav/rover1/goal", json.dumps({"x": goal[0], "y": goal[1]}))
            assert watch.wait(lambda st: st.get("goal") == list(goal) and st.get("state") == "driving", 30), \
                timeline([(0, s) for s in watch.items])[-10:]
            assert watch.wait(lambda st: st.get("state") == "arrived", 90), timeline([(0, s) for s in watch.items])[-10:]
            if watch.last()["kinematics"]["slowdowns_measured"] >= 3:
                break
        st = watch.last()
        measured = st["kinematics"]
        assert measured["slowdowns_measured"] >= 3 and measured["stop_lag_s"] > 0.2, measured
        assert st["limits"]["separation_lag_s"] > 0.2           # (the largest counted so far)
        svc.terminate()
        svc.wait(15)
        watch.close()
        kept = json.loads(state.read_text())
        assert kept["vehicle"]["stop_response"]["slowdowns"] >= measured["slowdowns_measured"]
        assert kept["vehicle"]["basis"]["speed_loop"]["ATC_SPEED_P"] == pytest.approx(0.1)
        assert len(kept["vehicle"]["stop_response"]["slowdown_lags_s"]) >= 3
        # started again: the kept lag counts before anything was measured in this run
        svc, watch = start(2)
        assert watch.wait(lambda st: st.get("counters", {}).get("vehicle_response_restored") == 1, 60), watch.last()
        st = watch.last()
        mon = StopResponse(RobotLimits())
        mon.restore(kept["vehicle"]["stop_response"])
        lag = round(mon.stop_lag_s, 3)
        assert st["kinematics"]["stop_lag_s"] == lag, (st["kinematics"], kept)
        # (limits.adopt_kept_stop_lag, on by default: the rollouts predict it too, as if told)
        assert st["limits"]["stop_lag_s"] == st["limits"]["separation_lag_s"] == pytest.approx(lag, abs=0.006)
        assert log_says(2, "vehicle response restored from") and log_says(2, "measured in an earlier run")
        assert log_says(2, "adopted")
        from rovernav.status import summary             # what `rovernav status` shows
        assert st["vehicle_response"]["restored"] and "braking   stop lag measured" in summary(st)
        assert st["vehicle_response"]["assumed_stop_lag_s"] is None and "assumed" not in summary(st)
        assert "restored from " + str(state) in summary(st), summary(st)
        svc.terminate()
        svc.wait(15)
        watch.close()
        # the record says the speed loop was tuned otherwise: measured again
        kept = json.loads(state.read_text())
        kept["vehicle"]["basis"]["speed_loop"]["ATC_SPEED_P"] = 0.3
        state.write_text(json.dumps(kept))
        svc, watch = start(3)
        assert log_says(3, "speed_loop.ATC_SPEED_P 0.3 -> 0.1"), (tmp_path / "svc3.log").read_text()[-3000:]
        assert watch.wait(lambda st: "not restored: kept for another vehicle set-up" in summary(st), 30), watch.last()
        # (measured again: assumed meanwhile)
        assert watch.last()["kinematics"]["stop_lag_s"] is None and watch.last()["limits"]["separation_lag_s"] == 0.25
        assert watch.last()["limits"]["stop_lag_s"] == 0.25 and "0.25 s assumed until measured" in summary(watch.last())
        assert not watch.last()["counters"].get("vehicle_response_restored")
    finally:
        if watch is not None:
            watch.close()
        stop_processes(procs)
    last = _truth(tmp_path)[-1]
    assert last["collisions_moving"] == 0 and last["collisions_static"] == 0

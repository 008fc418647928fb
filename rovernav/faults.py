"""Fault runs: the service and the SITL stub as real processes on loopback, with the MAVLink link
through ``sitl.faultproxy`` (UDP or TCP) and/or the detection feed stalled, judged by the SITL's
ground truth. ``rovernav faults`` runs the paper's scenarios under each fault profile and prints
a table; the tests use :func:`run_faulted` for single cases.

    rovernav faults [--scenarios cross,oblique,head_on] [--profiles lossy,outage,tcp,stall] [--json]
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rovernav.demo import ROOT, _wait_port, free_port, stop_processes, write_service_config

SCENARIOS = ROOT / "configs" / "scenarios"


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    proxy: tuple = ()                 # faultproxy arguments; () = no proxy
    transport: str = "udp"            # of the MAVLink link: udp | tcp
    sitl: tuple = ()                  # extra SITL arguments (e.g. --stall-detections)
    speedup: float = 2.0
    timeout_s: float = 120.0


PROFILES = {
    "lossy": Profile("lossy", "UDP, 20 % loss each way, 100 +- 50 ms delay, real time",
                     ("--loss", "0.2", "--delay-ms", "100", "--jitter-ms", "50", "--seed", "3"), speedup=1.0,
                     timeout_s=180.0),
    "outage": Profile("outage", "UDP, a 2 s outage of the whole link 12 s into the run, 2x",
                      ("--outage", "12:2", "--seed", "1")),
    "tcp": Profile("tcp", "TCP, 100 +- 50 ms delay, 20 % of chunks one RTO (200 ms) late, connection cut at 20 s, "
                   "real time", ("--tcp", "--loss", "0.2", "--delay-ms", "100", "--jitter-ms", "50", "--reset", "20",
                                 "--seed", "2"), transport="tcp", speedup=1.0, timeout_s=180.0),
    "stall": Profile("stall", "detections stalled for 3 s from 18 s of simulated time, 2x",
                     sitl=("--stall-detections", "18:3")),
}


@dataclass
class FaultRun:
    scenario: str
    profile: str
    arrived: bool
    final_state: str
    collisions_moving: int
    collisions_stopped: int
    collisions_static: int
    sim_time_s: float
    min_clearance_dynamic: float | None
    holds: int                         # transitions into "holding"
    proxy: str = ""
    statuses: list = field(default_factory=list, repr=False)   # (monotonic, status) as received
    cmds: list = field(default_factory=list, repr=False)       # (monotonic, cmd)
    truth: list = field(default_factory=list, repr=False)

    @property
    def success(self) -> bool:
        return self.arrived and self.collisions_moving == 0 and self.collisions_static == 0

    def row(self) -> dict:
        return {"scenario": self.scenario, "profile": self.profile, "success": self.success,
                "final_state": self.final_state, "collisions_moving": self.collisions_moving,
                "collisions_stopped": self.collisions_stopped, "collisions_static": self.collisions_static,
                "sim_time_s": self.sim_time_s, "min_clearance_dynamic": self.min_clearance_dynamic,
                "holds": self.holds, "proxy": self.proxy.strip()}


def run_faulted(workdir: str | Path, scenario: str, profile: Profile, goal=(26.0, 23.0)) -> FaultRun:
    """One run: the service first (it listens on Zenoh), then the SITL, then the proxy between
    them; ends on "arrived"/"fault" or after ``profile.timeout_s``."""
    import zenoh

    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    z = free_port()
    tcp = profile.transport == "tcp"
    if profile.proxy:
        q, p = (free_port(), free_port()) if tcp else (free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM))
        svc_url = f"tcp:127.0.0.1:{p}" if tcp else f"udpout:127.0.0.1:{p}"
        sitl_url = f"tcp:127.0.0.1:{q}" if tcp else f"udpin:127.0.0.1:{q}"
    else:
        q = free_port()
        svc_url = sitl_url = f"tcp:127.0.0.1:{q}"
    write_service_config(work / "svc.toml", svc_url, z)
    procs, statuses, cmds, lock = [], [], [], threading.Lock()
    proxy = None
    session = None
    truth_log = work / "truth.jsonl"
    truth_log.unlink(missing_ok=True)
    try:
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(work / "svc.toml"),
                                "--goal", f"{goal[0]},{goal[1]}"], stdout=open(work / "svc.log", "w"),
                               stderr=subprocess.STDOUT)
        procs.append(svc)
        _wait_port(z, svc)
        sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCENARIOS / f"{scenario}.toml"),
                                 "--mavlink", sitl_url, "--zenoh", f"tcp/127.0.0.1:{z}", "--speedup",
                                 str(profile.speedup), "--log", str(truth_log), "--truth-hz", "10", *profile.sitl],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(sitl)
        sitl.stdout.readline()
        if profile.proxy:
            proxy = subprocess.Popen([sys.executable, "-m", "sitl.faultproxy", "--listen", f"127.0.0.1:{p}",
                                      "--upstream", f"127.0.0.1:{q}", *profile.proxy],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            procs.append(proxy)
            proxy.stdout.readline()
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{z}"])))

        def on(sample):
            topic = str(sample.key_expr).rsplit("/", 1)[1]
            with lock:
                (statuses if topic == "status" else cmds).append((time.monotonic(), json.loads(sample.payload.to_string())))

        subs = [session.declare_subscriber("rovernav/rover1/status", on),
                session.declare_subscriber("rovernav/rover1/cmd", on)]
        t0 = time.monotonic()
        while time.monotonic() - t0 < profile.timeout_s:
            time.sleep(0.2)
            with lock:
                if statuses and statuses[-1][1]["state"] in ("arrived", "fault"):
                    break
        time.sleep(2.0)          # the rover comes to rest: the truth's last record is where it stopped
        for s in subs:
            s.undeclare()
    finally:
        if session is not None:
            session.close()
        stop_processes(procs)
    rows = [json.loads(x) for x in truth_log.read_text().splitlines()] if truth_log.exists() else [{}]
    last = rows[-1]
    states = [s["state"] for _, s in statuses]
    holds = sum(1 for a, b in zip(states, states[1:]) if b == "holding" and a != "holding")
    return FaultRun(scenario, profile.name, bool(last.get("goal_reached")), states[-1] if states else "none",
                    int(last.get("collisions_moving", 0)), int(last.get("collisions_stopped", 0)),
                    int(last.get("collisions_static", 0)), float(last.get("t", 0.0)),
                    last.get("min_clearance_dynamic"), holds, proxy.stdout.read() if proxy else "",
                    statuses, cmds, rows)


def format_table(runs: list[FaultRun]) -> str:
    head = f"{'scenario':10s} {'profile':8s} {'success':>7s} {'final':>8s} {'coll. moving':>12s} " \
           f"{'coll. stopped':>13s} {'coll. static':>12s} {'sim time s':>10s} {'min dyn. m':>10s} {'holds':>5s}"
    lines = [head, "-" * len(head)]
    for r in runs:
        md = "-" if r.min_clearance_dynamic is None else f"{r.min_clearance_dynamic:.2f}"
        lines.append(f"{r.scenario:10s} {r.profile:8s} {'yes' if r.success else 'no':>7s} {r.final_state:>8s} "
                     f"{r.collisions_moving:12d} {r.collisions_stopped:13d} {r.collisions_static:12d} "
                     f"{r.sim_time_s:10.1f} {md:>10s} {r.holds:5d}")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    import tempfile
    ap = argparse.ArgumentParser(prog="rovernav faults", description="the paper's scenarios under injected faults "
                                 "(real processes on loopback)")
    ap.add_argument("--scenarios", default="cross,oblique,head_on")
    ap.add_argument("--profiles", default=",".join(PROFILES), help=f"comma list of {', '.join(PROFILES)}")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    names = [p for p in a.profiles.split(",") if p]
    bad = [p for p in names if p not in PROFILES]
    if bad:
        print(f"rovernav faults: unknown profile(s) {', '.join(bad)} (known: {', '.join(PROFILES)})", file=sys.stderr)
        return 2
    runs = []
    with tempfile.TemporaryDirectory(prefix="rovernav-faults-") as tmp:
        for prof in names:
            for scn in a.scenarios.split(","):
                r = run_faulted(Path(tmp) / f"{scn}-{prof}", scn, PROFILES[prof])
                runs.append(r)
                if a.json:
                    print(json.dumps(r.row()), flush=True)
                else:
                    print(f"{scn} / {prof}: {'ok' if r.success else 'FAILED'} ({r.final_state}, "
                          f"{r.sim_time_s:.1f} s)", file=sys.stderr, flush=True)
    if not a.json:
        for prof in names:
            print(f"{prof}: {PROFILES[prof].description}")
        print(format_table(runs))
    return 0 if all(r.success for r in runs) else 1

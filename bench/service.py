"""Service benchmark: pose-to-setpoint latency, CPU, and time to the first setpoint.

    python -m bench.service [--seconds 30] [--tracks 20]

Runs the SITL stub (real time, speed-up 1) with a yard of N obstacles walking loops around the
rover's route within sensor range, and the service at 20 Hz with configs/sitl.toml on free ports;
a goal is sent over Zenoh. After a warm-up it samples the service's own status (queryable
``rovernav/<vehicle>/status``): latency from a pose message arriving (MAVLink reader thread) to
the setpoint leaving, p50 and p99, and the number of confirmed tracks; the service process's CPU
time comes from /proc. Targets (performance issue): p99 <= 5 ms, CPU <= 6 % of one core at 20 Hz
with 20 tracks; the ratios printed are against those targets. ``--profile OUT.prof`` runs the
service under cProfile (slower: for where the time goes, not for the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import zenoh

from rovernav.demo import _wait_port, free_port, write_service_config
from rovernav.service.config import ZenohConfig
from rovernav.service.zenoh_link import make_config

ROOT = Path(__file__).resolve().parents[1]


def _cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def scenario(tmp: Path, n: int) -> Path:
    text = (ROOT / "configs" / "scenarios" / "cross.toml").read_text().split("[[obstacles]]")[0]
    text = text.replace('file = "../maps/field30.txt"', f'file = "{(ROOT / "configs" / "maps" / "field30.txt").as_posix()}"')
    text = text.replace("duration_s = 90.0", "duration_s = 600.0").replace("range_m = 8.0", "range_m = 12.0")
    for i in range(n):
        # walkers on short loops beside the first leg of the route, all within sensor range
        x = 3.0 + (i % 5) * 1.6
        y = 1.2 + (i // 5) * 0.8 + (6.0 if i % 2 else 0.0)
        text += (f'\n[[obstacles]]\nid = "w{i}"\nradius_m = 0.25\nwaypoints = [[{x:.2f}, {y:.2f}], '
                 f'[{x + 1.0:.2f}, {y:.2f}]]\nspeed = 0.3\nloop = true\n')
    p = tmp / "bench.toml"
    p.write_text(text)
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--tracks", type=int, default=20)
    ap.add_argument("--profile", metavar="OUT.prof", help="run the service under cProfile, write its stats here")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="rovernav-bench-"))
    mport, zport = free_port(), free_port()
    write_service_config(tmp / "svc.toml", f"tcp:127.0.0.1:{mport}", zport)
    rate = tomllib.loads((tmp / "svc.toml").read_text())["vehicle"]["control_rate_hz"]
    prof = ["-m", "cProfile", "-o", str(Path(args.profile).resolve())] if args.profile else []
    svc = subprocess.Popen([sys.executable, *prof, "-m", "rovernav", "run", "--config", str(tmp / "svc.toml")],
                           stdout=open(tmp / "svc.log", "w"), stderr=subprocess.STDOUT)
    sitl = None
    session = None
    try:
        _wait_port(zport, svc)
        sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(scenario(tmp, args.tracks)),
                                 "--mavlink", f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))

        def status():
            for r in session.get("rovernav/rover1/status", timeout=2.0):
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_string())
            return {}

        st = {}
        end = time.monotonic() + 30
        while time.monotonic() < end and st.get("state") not in ("waiting_guided", "idle"):
            time.sleep(0.2)
            st = status()
        session.put("rovernav/rover1/goal", json.dumps({"x": 26.0, "y": 23.0}))
        time.sleep(5.0)                                  # warm-up: plan, tracks confirmed
        c0, w0 = _cpu(svc.pid), time.monotonic()
        samples = []
        while time.monotonic() - w0 < args.seconds:
            time.sleep(1.0)
            samples.append(status())
        cpu = (_cpu(svc.pid) - c0) / (time.monotonic() - w0)
        last = samples[-1]
        lat = [s["latency_ms"] for s in samples if s.get("latency_ms", {}).get("p99") is not None]
        p50 = sorted(x["p50"] for x in lat)[len(lat) // 2] if lat else float("nan")
        p99 = max(x["p99"] for x in lat) if lat else float("nan")
        tracks = sorted(s.get("tracks", 0) for s in samples)
        print(f"service at {rate:g} Hz, {args.seconds:g} s sampled, confirmed tracks "
              f"median {tracks[len(tracks) // 2]} (min {tracks[0]}, max {tracks[-1]}), pose stream {last.get('pose_rate_hz')} Hz")
        print(f"pose -> setpoint latency: p50 {p50:.2f} ms, worst per-second p99 {p99:.2f} ms "
              f"-> p99 / 5 ms target {p99 / 5:.2f}")
        print(f"service CPU: {100 * cpu:.1f} % of one core -> / 6 % target {cpu / 0.06:.2f}")
        print(f"start to first setpoint: {last.get('first_setpoint_s')} s after the service started "
              f"(the SITL starts once the service listens; the goal is sent when the service sees the vehicle)")
        print(f"overruns: {last.get('counters', {}).get('overruns', 0)}, state {last.get('state')} ({last.get('reason')})")
    finally:
        if session is not None:
            session.close()
        for p in (svc, sitl):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""SITL stub benchmark: does the physics keep its schedule at a speed-up, and do streams keep
their requested rates?

    python -m bench.sitl [--speedup 10] [--seconds 60]

Starts the stub as a subprocess (TCP on a free loopback port, the head_on scenario), connects a
pymavlink client that sets GUIDED, arms, requests LOCAL_POSITION_NED and ATTITUDE at 20 Hz and
streams velocity + yaw-rate setpoints at 20 Hz of simulation time, then prints the achieved
real-time factor (simulation seconds per wall second, from the vehicle's time_boot_ms), the
received stream rates in simulation time, and the stub's CPU use. The peer is the requested
figure itself (speed-up, 20 Hz): ratios are printed against it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

SCN = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "head_on.toml"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulation seconds to run")
    args = ap.parse_args(argv)
    t_start = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0",
                          "--speedup", str(args.speedup)], stdout=subprocess.PIPE, text=True)
    try:
        port = int(p.stdout.readline().strip().rsplit(":", 1)[1])
        t_listen = time.monotonic() - t_start
        m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
        m.wait_heartbeat(timeout=10)
        print(f"process start to listening {t_listen:.3f} s, to first heartbeat {time.monotonic() - t_start:.3f} s")
        for mid in (32, 30):
            m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 50_000, 0, 0, 0, 0, 0)
        m.set_mode(15)
        m.arducopter_arm()
        counts = {"LOCAL_POSITION_NED": [], "ATTITUDE": []}
        first = last = None
        wall0 = time.monotonic()
        next_send = wall0
        cpu0 = _cpu(p.pid)
        while True:
            now = time.monotonic()
            if now >= next_send:
                m.mav.set_position_target_local_ned_send(0, 1, 1, 8, 1511, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.1)
                next_send += 0.05 / args.speedup
            msg = m.recv_match(type=list(counts), blocking=True, timeout=0.01)
            if msg is None:
                continue
            counts[msg.get_type()].append(msg.time_boot_ms)
            if first is None:
                first = (msg.time_boot_ms, now)
            last = (msg.time_boot_ms, now)
            if (last[0] - first[0]) / 1000.0 >= args.seconds:
                break
        wall = last[1] - first[1]
        sim = (last[0] - first[0]) / 1000.0
        cpu = _cpu(p.pid) - cpu0
        factor = sim / wall
        print(f"requested speed-up {args.speedup:g}: achieved {factor:.2f}x real time "
              f"({sim:.1f} s simulated in {wall:.2f} s) -> achieved/requested {factor / args.speedup:.3f}")
        for k, ts in counts.items():
            ts = [t for t in ts if t >= first[0] + 2000]
            rate = (len(ts) - 1) / ((ts[-1] - ts[0]) / 1000.0) if len(ts) > 2 else 0.0
            print(f"{k:20s}: {rate:.2f} Hz in simulation time (requested 20 Hz) -> {rate / 20:.3f}")
        print(f"stub CPU: {cpu:.2f} s for {wall:.2f} s wall ({100 * cpu / wall:.0f} % of one core)")
        m.close()
    finally:
        p.terminate()
        p.wait(10)
    return 0


def _cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


if __name__ == "__main__":
    raise SystemExit(main())

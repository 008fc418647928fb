"""Soak bench: the service and the SITL stub (real processes, loopback) driving back and forth
across field30 among looping obstacles for a long stretch of simulated time.

    python -m bench.soak [--sim-minutes 30] [--speedup 5] [--warmup-minutes 5] [--json]

Every few seconds of wall time it samples the service's resident memory (VmRSS, /proc) and its
status (state, loop overruns, loop and latency figures); a new goal (the other corner) is sent
on every arrival. It reports the RSS growth after the warm-up, the overrun rate in the first and
the second half, arrivals, stuck episodes (no arrival within ``--stuck-after`` simulated
seconds: the goal is sent again) and the SITL's collision counts. Not a CI test: it runs
``sim-minutes / speedup`` minutes of wall time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORNERS = ((26.0, 23.0), (3.0, 4.0))


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.split("\n")[0])
    ap.add_argument("--sim-minutes", type=float, default=30.0)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--warmup-minutes", type=float, default=5.0)
    ap.add_argument("--stuck-after", type=float, default=180.0, help="simulated s without an arrival")
    ap.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    import zenoh

    from rovernav.demo import _wait_port, free_port, stop_processes, write_service_config
    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config

    work = Path(tempfile.mkdtemp(prefix="rovernav-soak-"))
    mport, zport = free_port(), free_port()
    cfg = write_service_config(work / "svc.toml", f"tcp:127.0.0.1:{mport}", zport)
    procs = []
    lock = threading.Lock()
    last: dict = {}
    samples = []          # (sim_t, wall_t, rss_kb, overruns, state)
    arrivals, stuck, faults = [], 0, 0
    try:
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg)],
                               stdout=open(work / "svc.log", "w"), stderr=subprocess.STDOUT)
        procs.append(svc)
        _wait_port(zport, svc)
        sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(ROOT / "configs/scenarios/soak.toml"),
                                 "--mavlink", f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}",
                                 "--speedup", str(a.speedup), "--log", str(work / "truth.jsonl"), "--truth-hz", "0.2"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sitl)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))

        def on_status(sample):
            with lock:
                last.clear()
                last.update(json.loads(sample.payload.to_string()))

        sub = session.declare_subscriber("rovernav/rover1/status", on_status)
        goal_i, goal_sent_t, prev_state = 0, None, ""
        t_wall0 = time.monotonic()
        next_sample = t_wall0
        end_sim = a.sim_minutes * 60.0
        wall_limit = end_sim / a.speedup * 1.5 + 120.0
        while time.monotonic() - t_wall0 < wall_limit:
            time.sleep(0.2)
            with lock:
                st = dict(last)
            t = st.get("stamp")
            if t is None:
                continue
            state = st.get("state")
            if state in ("arrived", "idle", "waiting_guided") and goal_sent_t is None or \
                    (state == "arrived" and prev_state != "arrived"):
                if state == "arrived" and goal_sent_t is not None:
                    arrivals.append(t - goal_sent_t)
                goal = CORNERS[goal_i % 2]
                goal_i += 1
                session.put("rovernav/rover1/goal", json.dumps({"x": goal[0], "y": goal[1]}))
                goal_sent_t = t
            elif state == "fault" and prev_state != "fault":
                faults += 1
                goal_sent_t = None            # send the next goal
            elif goal_sent_t is not None and t - goal_sent_t > a.stuck_after:
                stuck += 1
                goal = CORNERS[(goal_i - 1) % 2]
                session.put("rovernav/rover1/goal", json.dumps({"x": goal[0] + 0.01, "y": goal[1]}))
                goal_sent_t = t
            prev_state = state
            now = time.monotonic()
            if now >= next_sample:
                next_sample = now + a.sample_s
                samples.append((t, now - t_wall0, rss_kb(svc.pid), st.get("counters", {}).get("overruns", 0), state,
                                st.get("loop_ms", {}).get("max"), st.get("latency_ms", {}).get("p99")))
            if t >= end_sim:
                break
        sub.undeclare()
        session.close()
    finally:
        stop_processes(procs)
    truth = [json.loads(x) for x in (work / "truth.jsonl").read_text().splitlines()]
    warm = [s for s in samples if s[0] >= a.warmup_minutes * 60.0 and s[2] is not None]
    sim_end = samples[-1][0] if samples else 0.0
    half = (a.warmup_minutes * 60.0 + sim_end) / 2
    first = [s for s in warm if s[0] < half]
    second = [s for s in warm if s[0] >= half]

    def rate(xs):      # overruns per simulated minute over a span
        return (xs[-1][3] - xs[0][3]) / max((xs[-1][0] - xs[0][0]) / 60.0, 1e-9) if len(xs) >= 2 else None

    res = {
        "sim_minutes": round(sim_end / 60.0, 1), "wall_minutes": round(samples[-1][1] / 60.0, 1) if samples else 0,
        "speedup": a.speedup, "samples": len(samples),
        "rss_mb_after_warmup": round(warm[0][2] / 1024, 1) if warm else None,
        "rss_mb_end": round(warm[-1][2] / 1024, 1) if warm else None,
        "rss_growth_mb": round((warm[-1][2] - warm[0][2]) / 1024, 2) if warm else None,
        "rss_mb_max": round(max(s[2] for s in warm) / 1024, 1) if warm else None,
        "overruns_per_min_first_half": None if rate(first) is None else round(rate(first), 2),
        "overruns_per_min_second_half": None if rate(second) is None else round(rate(second), 2),
        "overruns_total": samples[-1][3] if samples else None,
        "arrivals": len(arrivals), "mean_leg_s": round(sum(arrivals) / len(arrivals), 1) if arrivals else None,
        "stuck_episodes": stuck, "faults": faults,
        "collisions_moving": truth[-1]["collisions_moving"], "collisions_stopped": truth[-1]["collisions_stopped"],
        "collisions_static": truth[-1]["collisions_static"],
        "loop_ms_max_seen": max((s[5] for s in samples if s[5] is not None), default=None),
        "latency_p99_ms_max_seen": max((s[6] for s in samples if s[6] is not None), default=None),
        "states_seen": sorted({s[4] for s in samples if s[4]}),
    }
    if a.json:
        print(json.dumps(res))
    else:
        print(f"soak: {res['sim_minutes']} simulated minutes in {res['wall_minutes']} wall minutes "
              f"(speed-up {a.speedup}), {res['samples']} samples, warm-up {a.warmup_minutes} min")
        for k, v in res.items():
            if k not in ("sim_minutes", "wall_minutes", "speedup", "samples"):
                print(f"  {k:32s} {v}")
    ok = res["rss_growth_mb"] is not None and res["rss_growth_mb"] < 5.0 and stuck == 0 and faults == 0
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

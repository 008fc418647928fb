"""Control-loop benchmark without the network: the navigation core's CPU time per control tick.

    python -m bench.core [--repeat 3] [--scenario configs/scenarios/crowd.toml ...]

``bench.service`` measures the real service in real time, and its walkers meet the rover
differently in every run, so two of its runs differ by more than most changes to the loop.
This bench replays what the service's loop computes on inputs that are the same every run:
each scenario is run through ``rovernav.sim`` (the same :class:`rovernav.core.NavCore` the
service drives) at the service's control rate (``--rate``, 20 Hz), and the thread CPU time of every ``NavCore.observe`` and ``NavCore.step``
call is recorded (plans are not counted: the service runs them off the loop). Prints, per
scenario, the median and p99 of the per-tick CPU time (a tick: its step plus the observations
handled before it) and that as a share of one core at the scenario's control rate; over
``--repeat`` runs, the median of each run's figures. The sim's world (kinematics, the crowd's
social force) is not counted. There is no peer: the figure is for comparing two versions of
this code, run in turns in one sitting (two checkouts), where ``bench.service``'s noise hides
the difference.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from rovernav import core as core_mod
from rovernav.sim import SimConfig, run
from sitl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ("crowd", "head_on", "cross", "unmapped")


def _timed(scn, dt: float) -> dict:
    """Run one scenario with NavCore.observe / step timed (thread CPU time)."""
    ticks: list[float] = []
    pending = [0.0]
    orig_step, orig_obs, orig_scan = core_mod.NavCore.step, core_mod.NavCore.observe, core_mod.NavCore.observe_scan

    def pending_time(fn):
        """``fn`` with its thread CPU time added to the next tick's."""
        def timed(self, *a, **k):
            t = time.thread_time_ns()
            try:
                return fn(self, *a, **k)
            finally:
                pending[0] += (time.thread_time_ns() - t) * 1e-9
        return timed

    obs, scan = pending_time(orig_obs), pending_time(orig_scan)

    def step(self, *a, **k):
        t = time.thread_time_ns()
        try:
            return orig_step(self, *a, **k)
        finally:
            ticks.append(pending[0] + (time.thread_time_ns() - t) * 1e-9)
            pending[0] = 0.0

    core_mod.NavCore.step, core_mod.NavCore.observe, core_mod.NavCore.observe_scan = step, obs, scan
    try:
        res = run(scn, SimConfig(record=False, control_dt=dt))
    finally:
        core_mod.NavCore.step, core_mod.NavCore.observe, core_mod.NavCore.observe_scan = orig_step, orig_obs, orig_scan
    a = np.array(ticks)
    return {"ticks": len(a), "median_ms": 1e3 * float(np.median(a)), "p99_ms": 1e3 * float(np.percentile(a, 99)),
            "mean_ms": 1e3 * float(a.mean()), "state": res.final_state, "time_s": res.time_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rate", type=float, default=20.0, help="control rate, Hz (the service's default: 20)")
    ap.add_argument("--scenario", action="append", help="scenario TOML (repeatable; default: "
                    + ", ".join(DEFAULT) + ")")
    args = ap.parse_args(argv)
    paths = args.scenario or [str(ROOT / "configs" / "scenarios" / f"{n}.toml") for n in DEFAULT]
    dt = 1.0 / args.rate
    print(f"NavCore observe + step per control tick, thread CPU time, {1 / dt:.0f} Hz; "
          f"medians of {args.repeat} runs")
    print(f"{'scenario':12} {'ticks':>6} {'median ms':>10} {'p99 ms':>8} {'mean ms':>8} {'% of a core':>12}  result")
    for p in paths:
        scn = load_scenario(p)
        _timed(scn, dt)                      # warm-up: kernels loaded, caches hot
        runs = [_timed(scn, dt) for _ in range(args.repeat)]
        med = {k: statistics.median(r[k] for r in runs) for k in ("median_ms", "p99_ms", "mean_ms")}
        r0 = runs[0]
        print(f"{Path(p).stem:12} {r0['ticks']:6d} {med['median_ms']:10.3f} {med['p99_ms']:8.3f} "
              f"{med['mean_ms']:8.3f} {100 * med['mean_ms'] * 1e-3 / dt:11.1f}%  {r0['state']} at {r0['time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

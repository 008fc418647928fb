"""Cold start benchmark: ``rovernav plan`` run once, as a user runs it, beside a cold pyastar2d.

    python -m bench.coldstart [--repeat N]

A seeded 1000 x 1000 warehouse saved as .npy; every run is a new process, interpreter start
included (the numba kernels come from their on-disk cache, which the first, unmeasured, run
fills). Printed: median wall time of

- ``python -c pass`` (the interpreter alone),
- ``python -c "import rovernav.cli"`` (the CLI's own imports),
- ``rovernav plan --map M.npy --start ... --goal ... --json`` (improved A*, polyline),
- a cold process that loads the same .npy and plans with pyastar2d (the peer),

and where the plan's own process spends its time (``-X importtime`` top entries).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rovernav.maps.generate import warehouse


def _wall(cmd: list[str], repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, timeout=120)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    py = sys.executable
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "warehouse1000.npy"
        np.save(path, warehouse(1000, seed=1000)[::-1])      # image orientation: row 0 at the top
        plan = [py, "-m", "rovernav", "plan", "--map", str(path), "--start", "0.5,0.5",
                "--goal", "999.5,999.5", "--json"]
        peer = [py, "-c", "import sys, numpy as np, pyastar2d; o = np.load(sys.argv[1])[::-1]; "
                "w = np.where(o, np.inf, 1.0).astype(np.float32); "
                "p = pyastar2d.astar_path(w, (0, 0), (999, 999), allow_diagonal=True); print(len(p))",
                str(path)]
        subprocess.run(plan, check=True, capture_output=True, timeout=300)     # fills the kernel cache
        subprocess.run(peer, check=True, capture_output=True, timeout=300)
        rows = [("python -c pass", _wall([py, "-c", "pass"], args.repeat)),
                ("import rovernav.cli", _wall([py, "-c", "import rovernav.cli"], args.repeat)),
                ("rovernav plan, 1000x1000 .npy", _wall(plan, args.repeat)),
                ("pyastar2d, same map, cold process", _wall(peer, args.repeat))]
        imp = subprocess.run([py, "-X", "importtime", *plan[1:]], capture_output=True, text=True, timeout=120)
    ref = rows[3][1]
    print(f"cold start, median of {args.repeat} new processes each (wall time, interpreter start included):")
    for name, t in rows:
        print(f"  {name:36} {1e3 * t:8.0f} ms   {t / ref:5.2f} x the cold pyastar2d process")
    print(f"target: rovernav plan under 1500 ms: {'met' if rows[2][1] < 1.5 else 'MISSED'}")
    top = []
    for line in imp.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit():
            top.append((int(parts[1]), parts[2].rstrip()))
    print("largest cumulative imports of the plan's process (ms):")
    for us, name in sorted(top, reverse=True)[:6]:
        print(f"  {us / 1e3:7.0f}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

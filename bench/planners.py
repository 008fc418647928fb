"""Global planner benchmark: rovernav classic / improved A* against established peers, same run.

    python -m bench.planners [--quick] [--repeat N]

Maps (seeded): random rectangles at ~25 % density 100^2, 500^2, 1000^2, 2000^2 and a 1000^2 maze;
start (0, 0), goal (n-1, n-1). For each planner: median wall time of N runs (map preparation is
done once per map and reported apart, as pyastar2d's weight array is built once), ratio to
pyastar2d in this run, visited (expanded) nodes where the planner reports them, path length
(cells) and turns. Pure-Python peers run only on the small maps (their time grows past minutes).
A subprocess measures peak RSS of the improved planner on the 2000^2 map.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from rovernav.maps import OccupancyGrid
from rovernav.maps.generate import maze, random_rectangles
from rovernav.planning import PlannerConfig, PlanningMap, plan, turning
from rovernav.planning.metrics import path_length

PURE_PYTHON_MAX = 500      # pathfinding / networkx only up to this side length


def maps(quick: bool):
    sizes = (100, 500, 1000) if quick else (100, 500, 1000, 2000)
    for n in sizes:
        yield f"rect{n}", random_rectangles(n, 0.25, seed=n)
    yield "maze1000", maze(1000, corridor=9, wall=2, seed=1)


def _median_time(fn, repeat):
    out = fn()   # warm-up (and result)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def _metrics(cells):
    if cells is None or len(cells) == 0:
        return None, None
    xy = np.asarray(cells, float)[:, ::-1]
    return path_length(xy), turning(xy)[1]


def rovernav_runs(occ, repeat):
    n = occ.shape[0]
    grid = OccupancyGrid(occ, 1.0)
    t = time.perf_counter()
    pm = PlanningMap(grid)
    prep = time.perf_counter() - t
    s, g = (0.5, 0.5), (n - 0.5, n - 0.5)
    rows = []
    for name, cfg in (("rovernav classic A*", PlannerConfig(planner="classic", smooth=False)),
                      ("rovernav improved A*", PlannerConfig(planner="improved", smooth=False)),
                      ("rovernav improved A* + polyline", PlannerConfig(planner="improved"))):
        med, res = _median_time(lambda: plan(pm, s, g, cfg), repeat)
        pts = res.waypoints_xy - 0.5
        rows.append({"planner": name, "time_s": med, "visited": res.stats["expanded_nodes"],
                     "length": path_length(pts), "turns": turning(pts)[1],
                     "fallback": res.stats["vertex_fallback"]})
    return prep, rows


def peer_runs(occ, repeat):
    n = occ.shape[0]
    rows = []
    import pyastar2d
    w = np.where(occ, np.inf, 1.0).astype(np.float32)
    med, path = _median_time(lambda: pyastar2d.astar_path(w, (0, 0), (n - 1, n - 1), allow_diagonal=True), repeat)
    L, T = _metrics(path)
    rows.append({"planner": "pyastar2d (C++)", "time_s": med, "visited": None, "length": L, "turns": T})

    from skimage.graph import MCP_Geometric
    costs = np.where(occ, -1.0, 1.0)   # negative = impassable

    def mcp():
        m = MCP_Geometric(costs, fully_connected=True)
        m.find_costs([(0, 0)], [(n - 1, n - 1)])
        return m.traceback((n - 1, n - 1))
    med, path = _median_time(mcp, max(1, repeat // 2))
    L, T = _metrics(path)
    rows.append({"planner": "scikit-image MCP_Geometric", "time_s": med, "visited": None, "length": L, "turns": T})

    if n <= PURE_PYTHON_MAX:
        from pathfinding.core.diagonal_movement import DiagonalMovement
        from pathfinding.core.grid import Grid
        from pathfinding.finder.a_star import AStarFinder
        matrix = (~occ).astype(int).tolist()

        def pf():
            grid = Grid(matrix=matrix)
            finder = AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)
            path, runs = finder.find_path(grid.node(0, 0), grid.node(n - 1, n - 1), grid)
            return [(p.y, p.x) for p in path], runs
        reps = 1 if n > 100 else repeat
        med, (path, _) = _median_time(pf, reps)
        L, T = _metrics(path)
        rows.append({"planner": "pathfinding (pure Python)", "time_s": med, "visited": None, "length": L, "turns": T})

        import networkx as nx
        G = nx.grid_2d_graph(n, n)
        G.remove_nodes_from([tuple(c) for c in np.argwhere(occ)])
        for r, c in list(G.nodes):
            for dr, dc in ((1, 1), (1, -1)):
                a, b = (r + dr, c + dc), None
                if a in G and (r + dr, c) in G and (r, c + dc) in G:
                    G.add_edge((r, c), a, weight=math.sqrt(2))
        nx.set_edge_attributes(G, {e: 1.0 for e in G.edges if "weight" not in G.edges[e]}, "weight")

        def h(a, b):
            return math.hypot(a[0] - b[0], a[1] - b[1])
        med, path = _median_time(lambda: nx.astar_path(G, (0, 0), (n - 1, n - 1), h, weight="weight"),
                                 1 if n > 100 else repeat)
        L, T = _metrics(path)
        rows.append({"planner": "networkx astar_path", "time_s": med, "visited": None, "length": L, "turns": T})
    else:
        for name in ("pathfinding (pure Python)", "networkx astar_path"):
            rows.append({"planner": name, "time_s": None, "visited": None, "length": None, "turns": None,
                         "skipped": f"pure Python, only run up to {PURE_PYTHON_MAX}^2"})
    return rows


def memory_probe() -> None:
    """Child process: peak RSS of improved A* (+ polyline) on the 2000^2 map."""
    occ = random_rectangles(2000, 0.25, seed=2000)
    plan(PlanningMap(OccupancyGrid(np.zeros((8, 8), bool), 1.0)), (0.5, 0.5), (7.5, 7.5))  # load kernels
    base = _vm_hwm_mb()
    pm = PlanningMap(OccupancyGrid(occ, 1.0))
    plan(pm, (0.5, 0.5), (1999.5, 1999.5), PlannerConfig(planner="improved"))
    print(json.dumps({"baseline_mb": base, "peak_mb": _vm_hwm_mb()}))


def _vm_hwm_mb() -> float:
    """Peak RSS of this process (VmHWM; unlike ru_maxrss it does not inherit the parent's peak)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the 2000^2 map")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--memory-probe", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.memory_probe:
        memory_probe()
        return 0
    report = {}
    for name, occ in maps(args.quick):
        repeat = args.repeat if occ.shape[0] < 2000 else max(3, args.repeat // 2)
        prep, rows = rovernav_runs(occ, repeat)
        rows += peer_runs(occ, repeat)
        ref = next(r["time_s"] for r in rows if r["planner"].startswith("pyastar2d"))
        print(f"\n== {name}: {occ.shape[1]}x{occ.shape[0]} cells, {100 * occ.mean():.1f} % occupied; "
              f"rovernav map preparation (inflation, summed-area table, vertex mask, EDT) {1e3 * prep:.1f} ms, once per map")
        print(f"{'planner':34} {'median ms':>10} {'x pyastar2d':>11} {'visited':>9} {'length':>9} {'turns':>6}")
        for r in rows:
            if r["time_s"] is None:
                print(f"{r['planner']:34} {'skipped: ' + r['skipped']}")
                continue
            vis = "-" if r["visited"] is None else str(r["visited"])
            L = "-" if r["length"] is None else f"{r['length']:.1f}"
            T = "-" if r["turns"] is None else str(r["turns"])
            print(f"{r['planner']:34} {1e3 * r['time_s']:10.2f} {r['time_s'] / ref:11.2f} {vis:>9} {L:>9} {T:>6}"
                  + (f"  (vertex fallback: {r['fallback']})" if r.get("fallback") else ""))
        by = {r["planner"]: r for r in rows}
        vis_ratio = by["rovernav improved A*"]["visited"] / by["rovernav classic A*"]["visited"]
        print(f"visited nodes, improved / classic: {vis_ratio:.3f}")
        report[name] = {"prep_s": prep, "rows": rows, "visited_ratio": vis_ratio}

    # paper-size maps: visited-node ratio over seeded random 20^2 and 30^2 maps
    for n in (20, 30):
        ratios = []
        for seed in range(50):
            occ = random_rectangles(n, 0.2, seed=seed, max_side=4, clear=2, tries=500)
            pm = PlanningMap(OccupancyGrid(occ, 1.0))
            c = plan(pm, (0.5, 0.5), (n - 0.5, n - 0.5), PlannerConfig(planner="classic", smooth=False))
            i = plan(pm, (0.5, 0.5), (n - 0.5, n - 0.5), PlannerConfig(planner="improved", smooth=False))
            ratios.append(i.stats["expanded_nodes"] / c.stats["expanded_nodes"])
        print(f"\npaper-size random maps {n}x{n} (50 seeds, 20 % rectangles): visited improved/classic "
              f"median {statistics.median(ratios):.3f}, worst {max(ratios):.3f}")
        report[f"paper{n}_visited_ratio_median"] = statistics.median(ratios)

    if not args.quick:
        out = subprocess.run([sys.executable, "-m", "bench.planners", "--memory-probe"],
                             capture_output=True, text=True, timeout=600, check=True)
        mem = json.loads(out.stdout)
        print(f"\npeak RSS, improved A* + polyline on 2000x2000 (whole process): {mem['peak_mb']:.0f} MB "
              f""
              f"(before the planner: {mem['baseline_mb']:.0f} MB, so the planner's own peak is "
              f"{mem['peak_mb'] - mem['baseline_mb']:.0f} MB)")
        report["memory"] = mem
    if args.json:
        print(json.dumps(report, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

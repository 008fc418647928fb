"""Reproduction of the paper's Table 1 (classic vs improved A*) on the shipped paper-size maps."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from rovernav.maps import load_map
from rovernav.planning import PlannerConfig, PlanningMap, path_metrics, plan

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
PAPER_MAPS = ("paper20", "paper30")

# Table 1 of the paper: (time s, total turning deg, turns, length m, visited nodes)
PAPER_TABLE1 = {
    ("paper20", "classic"): (0.025, 315, 7, 29, 207),
    ("paper20", "improved"): (0.02, 263, 4, 30, 85),
    ("paper30", "classic"): (0.009, 405, 9, 42, 251),
    ("paper30", "improved"): (0.008, 72, 5, 41, 134),
}
_KEYS = ("planning_time_s", "total_turning_angle_deg", "turns", "path_length_m", "visited_nodes")

# The paper's improved A* row includes the polyline optimization (its turning angle, 263 deg, is no
# multiple of 45 deg, so its path is no raw cell path) but no curve smoothing. Both improved rows
# are printed: without (eq. 8-12 + eq. 15 only) and with the multi-round polyline optimization.
# All rows use the paper's Euclidean heuristic (eq. 3); the product default is the octile one.
VARIANTS = (
    ("classic", "classic A*", dict(planner="classic", smooth=False, heuristic="euclidean")),
    ("improved-raw", "improved A*, no polyline opt.", dict(planner="improved", smooth=False, heuristic="euclidean")),
    ("improved", "improved A* + polyline opt.", dict(planner="improved", smooth=True, heuristic="euclidean")),
)


def run_table1(args=None, plot_dir: Path | None = None, repeat: int | None = None) -> list[dict]:
    repeat = repeat or getattr(args, "repeat", 20) or 20
    rows = []
    for name in PAPER_MAPS:
        grid = load_map(CONFIG_DIR / "maps" / f"{name}.txt")
        pmap = PlanningMap(grid, 0.0)
        start, goal = grid.meta["start"], grid.meta["goal"]
        results = {}
        for key, label, kw in VARIANTS:
            if args is not None and getattr(args, "p", None) is not None:
                kw = {**kw, "obstacle_weight_p": args.p}
            if args is not None and getattr(args, "no_vertex_avoidance", False):
                kw = {**kw, "vertex_avoidance": False}
            if args is not None and getattr(args, "safety_distance", None) is not None:
                kw = {**kw, "safety_distance_m": args.safety_distance}
            cfg = PlannerConfig(**kw)
            plan(pmap, start, goal, cfg)            # warm-up (compiled kernels, caches)
            times = []
            for _ in range(repeat):
                res = plan(pmap, start, goal, cfg, clock=time.perf_counter)
                times.append(res.stats["planning_time_s"])
            m = path_metrics(grid, res.waypoints_xy, visited_nodes=res.stats["expanded_nodes"],
                             planning_time_s=statistics.median(times))
            results[key] = res
            rows.append({"map": name, "size": f"{grid.width}x{grid.height}", "variant": key,
                         "label": label, "vertex_fallback": res.stats["vertex_fallback"], **m})
        if plot_dir is not None:
            from rovernav.plotting import plot_paths
            n = grid.width
            fig = {"paper20": (2, 3), "paper30": (4, 5)}[name]
            plot_paths(plot_dir / f"fig{fig[0]}_{name}_classic.png", grid,
                       [("classic A*", results["classic"].path_xy, "-b")], start, goal,
                       f"Classic A* on a {n}x{n} map (cf. Figure {fig[0]})")
            plot_paths(plot_dir / f"fig{fig[1]}_{name}_improved.png", grid,
                       [("improved A* (cells)", results["improved-raw"].path_xy, ":b"),
                        ("improved A* + polyline opt.", results["improved"].waypoints_xy, "-or")],
                       start, goal, f"Improved A* on a {n}x{n} map (cf. Figure {fig[1]})")
    return rows


def _pct(new: float, old: float) -> str:
    return "n/a" if not old else f"{100.0 * (new - old) / old:+.1f}%"


def format_table1(rows: list[dict]) -> str:
    head = (f"{'map':8} {'planner':30} {'time (s)':>9} {'turning':>8} {'turns':>5} "
            f"{'length':>7} {'visited':>7} {'clear.':>6}")
    out = ["Table 1 analogue (rovernav, this machine):", head, "-" * len(head)]
    for r in rows:
        clr = "-" if r["min_clearance_m"] is None else f"{r['min_clearance_m']:.2f}"
        out.append(f"{r['map']:8} {r['label']:30} {r['planning_time_s']:9.5f} "
                   f"{r['total_turning_angle_deg']:8.1f} {r['turns']:5d} {r['path_length_m']:7.2f} "
                   f"{r['visited_nodes']:7d} {clr:>6}")
        if r["vertex_fallback"]:
            out[-1] += f"  (vertex fallback: {r['vertex_fallback']})"
    out += ["", "Relative change, classic A* -> improved A* + polyline opt. (paper's reported change)",
            f"{'map':8} {'time':>16} {'turning':>16} {'turns':>16} {'length':>16} {'visited':>16}"]
    by = {(r["map"], r["variant"]): r for r in rows}
    for name in PAPER_MAPS:
        c, i = by[(name, "classic")], by[(name, "improved")]
        pc, pi = PAPER_TABLE1[(name, "classic")], PAPER_TABLE1[(name, "improved")]
        cells = []
        for k, key in enumerate(_KEYS):
            cells.append(f"{_pct(i[key], c[key]):>7} ({_pct(pi[k], pc[k]):>6})")
        out.append(f"{name:8} " + " ".join(f"{x:>16}" for x in cells))
    out.append("Maps: configs/maps/paper20.txt and paper30.txt (the paper's exact maps are not "
               "published). Time is the median of repeated runs; clearance is to obstacle cell "
               "centres.")
    return "\n".join(out)

"""Command line: ``rovernav plan | paper-table1 | sim | suite | run | demo``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from rovernav.errors import RovernavError


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"expected finite X,Y, got {text!r}")
    return x, y


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _planner_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--p", dest="p", type=_nonneg, default=None,
                   help="obstacle-probability weight p of eq. 12 (default 2)")
    p.add_argument("--safety-distance", type=_nonneg, default=None, metavar="M",
                   help="safety distance D of eq. 14 in metres (default: one cell)")
    p.add_argument("--no-vertex-avoidance", action="store_true", help="improved A* without eq. 15")


def _config(args, planner: str, smooth: bool):
    from rovernav.planning import PlannerConfig
    kw = {"planner": planner, "smooth": smooth}
    if args.p is not None:
        kw["obstacle_weight_p"] = args.p
    if args.safety_distance is not None:
        kw["safety_distance_m"] = args.safety_distance
    if args.no_vertex_avoidance:
        kw["vertex_avoidance"] = False
    return PlannerConfig(**kw)


def cmd_plan(args) -> int:
    from rovernav.maps import load_map
    from rovernav.planning import PlanningMap, path_metrics, plan

    grid = load_map(args.map)
    pmap = PlanningMap(grid, args.radius)
    cfg = _config(args, args.planner, not args.no_smooth)
    result = plan(pmap, args.start, args.goal, cfg, clock=time.perf_counter)
    metrics = path_metrics(grid, result.waypoints_xy, visited_nodes=result.stats["expanded_nodes"],
                           planning_time_s=result.stats["planning_time_s"])
    if args.plot:
        from rovernav.plotting import plot_paths
        paths = [("A* cells", result.path_xy, "-"), ]
        if cfg.smooth:
            paths = [("A* cells", result.path_xy, ":"), ("optimized", result.waypoints_xy, "-o")]
        plot_paths(args.plot, grid, paths, args.start, args.goal,
                   f"{args.planner} A*: {metrics['path_length_m']:.2f} m, {metrics['turns']} turns",
                   inflated=pmap.inflated)
    if args.json:
        out = {"path": result.path_xy.round(4).tolist(),
               "waypoints": result.waypoints_xy.round(4).tolist(),
               "metrics": metrics,
               "stats": result.stats}
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_metrics(args.planner, metrics, result.stats)
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


def _print_metrics(name: str, m: dict, stats: dict) -> None:
    clr = "n/a" if m["min_clearance_m"] is None else f"{m['min_clearance_m']:.3f}"
    print(f"planner              {name}")
    print(f"planning time (s)    {m['planning_time_s']:.4f}")
    print(f"total turning (deg)  {m['total_turning_angle_deg']:.1f}")
    print(f"turns                {m['turns']}")
    print(f"path length (m)      {m['path_length_m']:.3f}")
    print(f"visited nodes        {m['visited_nodes']}")
    print(f"min clearance (m)    {clr}")
    if stats.get("vertex_fallback"):
        print(f"note: vertex avoidance disconnected start and goal; fallback "
              f"'{stats['vertex_fallback']}' was used")


def cmd_paper_table1(args) -> int:
    from rovernav.paper import format_table1, run_table1
    rows = run_table1(args, plot_dir=Path(args.plot_dir) if args.plot_dir else None)
    if args.json:
        json.dump(rows, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_table1(rows))
        if args.plot_dir:
            print(f"\nplots (Figures 2-5 analogues): {args.plot_dir}/")
    return 0


def _jsonable(o):
    import numpy as np
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(type(o).__name__)


def cmd_sim(args) -> int:
    from rovernav.sim import SimConfig, run
    from sitl.scenario import load_scenario
    scn = load_scenario(args.scenario)
    if args.steering:
        from sitl.scenario import with_steering
        scn = with_steering(scn, args.steering)
    if args.dynamics != "scenario":
        from sitl.scenario import with_dynamics
        scn = with_dynamics(scn, args.dynamics)
    if args.sensor:
        from sitl.scenario import with_sensor
        scn = with_sensor(scn, args.sensor)
    view = None
    if args.foxglove is not None or args.record:
        from rovernav.service.foxglove_view import FoxgloveView
        view = FoxgloveView(args.foxglove, args.record)
        if view.port is not None:
            print(f"Foxglove live view on ws://127.0.0.1:{view.port} (real time)", file=sys.stderr, flush=True)
    try:
        res = run(scn, SimConfig(planner=args.planner, dwa_mode=args.dwa, response_time_s=args.response_time),
                  seed=args.seed, view=view,
                  pace=1.0 if args.foxglove is not None else 0.0)
    finally:
        if view is not None:
            view.close()
    free = None
    if args.free_space:
        from sitl.random_scenario import free_space
        free = run(free_space(scn), SimConfig(planner=args.planner, dwa_mode=args.dwa, record=False,
                                              response_time_s=args.response_time), seed=args.seed)
    if args.trace:
        keys = ("t", "x", "y", "yaw", "v", "w", "cmd_v", "cmd_w", "sent_w", "state")
        with open(args.trace, "w") as f:
            for row in zip(*(res.trace[k] for k in keys)):
                f.write(json.dumps({k: (round(float(v), 5) if k != "state" else v) for k, v in zip(keys, row)}) + "\n")
    if args.plot:
        from rovernav.plotting import plot_sim
        from rovernav.maps import load_map
        files = plot_sim(res, load_map(scn.map_file), Path(args.plot), scn)
    out = res.summary()
    if free is not None:
        out["time_free_s"] = round(free.time_s, 4) if free.success else None
        out["time_ratio"] = round(res.time_s / free.time_s, 4) if free.success and res.success else None
    if args.json:
        print(json.dumps(out, default=_jsonable))
    else:
        f = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        print(f"scenario {out['scenario']}: {'SUCCESS' if out['success'] else 'FAILURE'} ({out['final_state']}: {out['reason']})")
        print(f"  planner {out['planner']}, DWA {out['dwa']}: time {f(out['time_s'])} s, path {f(out['path_length_m'])} m "
              f"(global path {f(out['global_path_length_m'])} m, ratio {f(out['path_ratio'])}), replans {out['replans']}")
        print(f"  collisions: moving {out['collisions_moving']}, stopped {out['collisions_stopped']}, "
              f"static {out['collisions_static']} (in motion {out['collisions_in_motion']}); min clearance static "
              f"{f(out['min_clearance_static'])} m, dynamic {f(out['min_clearance_dynamic'])} m")
        if out["sensor"] == "scan":
            print(f"  sensor scan: ghost cells (marked > 2 s where nothing stood) {out['ghost_cells']}, "
                  f"longest ghost {f(out['ghost_max_s'])} s")
        if free is not None:
            print(f"  free space (the same world without movers): {f(out['time_free_s'])} s, "
                  f"time ratio {f(out['time_ratio'])}")
        for t, state, why in out["recoveries"]:
            print(f"  t={t:6.1f} s {state}: {why}")
        if args.plot:
            print("  plots: " + ", ".join(str(p) for p in files))
    return 0


DYNAMICS = ("scenario", "firmware", "firmware-unset")     # sitl.scenario.DYNAMICS (not imported at start)
DYNAMICS_HELP = ("the rover's response: the scenario's, or the one fitted on the real ArduPilot Rover firmware "
                 "(python -m sitl.probe: a lagging speed loop that overshoots 30 %% on the car, coasting stops), "
                 "keeping the scenario's limits; with 'firmware' the navigator is told the stop lag its monitor "
                 "measures on that vehicle (limits.stop_lag_s), with 'firmware-unset' it is not")


def _dwa_overrides(items) -> tuple:
    """``--dwa KEY=VALUE`` items as ((field, value), ...) of ``DWAConfig``, each value of its
    field's type; an unknown key, a bad value or a value the config refuses exits with why."""
    import dataclasses
    from rovernav.control import DWAConfig
    # (the mode is --config's, the period and the goal tolerance the run's own)
    fields = {f.name: f for f in dataclasses.fields(DWAConfig)
              if f.name not in ("mode", "control_dt", "goal_tolerance_m")}
    out = []
    for item in items or ():
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise SystemExit(f"rovernav suite: --dwa {item!r}: expected KEY=VALUE with KEY one of "
                             f"{', '.join(sorted(fields))}")
        default = fields[key].default
        text = text.strip()
        try:
            if text.lower() == "none" and default is None:
                value = None
            elif isinstance(default, bool):
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError("expected true or false")
                value = text.lower() in ("true", "1")
            elif isinstance(default, int):
                value = int(text)
            else:
                value = float(text)
        except ValueError as e:
            raise SystemExit(f"rovernav suite: --dwa {key}: {text!r} is not a valid value ({e})") from None
        out.append((key, value))
    try:
        DWAConfig(**dict(out))
    except (TypeError, ValueError) as e:
        raise SystemExit(f"rovernav suite: --dwa: {e}") from None
    return tuple(out)


def cmd_suite(args) -> int:
    from rovernav.suite import ABLATION, FREEZE, format_table, run_suite
    from sitl.random_scenario import FAMILIES, SHARED_MAPS
    configs = {"all": ABLATION, "freeze": (FREEZE,), "evade": (ABLATION[-1], FREEZE)}.get(args.config) or \
        [c for c in ABLATION if c[1:3] == ("improved", args.config)]
    families = FAMILIES if args.family == "all" else tuple(args.family.split(","))
    for f in families:
        if f not in FAMILIES:
            raise SystemExit(f"rovernav suite: --family {f!r}: not one of {', '.join(FAMILIES)} (or all)")
    if "realmap" in families and not (SHARED_MAPS / "depot.yaml").is_file():
        if args.family != "all":
            raise SystemExit(f"rovernav suite: --family realmap needs the real maps: {SHARED_MAPS / 'depot.yaml'} is absent")
        families = tuple(f for f in families if f != "realmap")
        print(f"(realmap skipped: {SHARED_MAPS / 'depot.yaml'} is absent)", file=sys.stderr)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    steering = ("skid", "car") if args.steering == "both" else (args.steering,)
    overrides = _dwa_overrides(args.dwa)
    rows = run_suite(seeds, configs, jobs=args.jobs, progress=not args.json and sys.stderr.isatty() or args.progress,
                     steering=steering, families=families, sensors=tuple(args.sensor.split(",")),
                     dynamics=args.dynamics, dwa_overrides=overrides)
    if args.json:
        for r in rows:
            print(json.dumps(r, default=_jsonable))
    else:
        print(f"random suite, seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}), same seeds for every configuration")
        print(format_table(rows))
    return 0


def cmd_run(args) -> int:
    from rovernav.service.run import main as run_main
    return run_main(args.config, args.goal, args.log_level, args.log_format, args.foxglove, args.record)


def _view_args(p) -> None:
    p.add_argument("--foxglove", metavar="[HOST:]PORT", nargs="?", const="8765", default=None,
                   help="serve a Foxglove live view (WebSocket, loopback unless HOST is given; docs/foxglove.md)")
    p.add_argument("--record", metavar="FILE.mcap", help="record the same channels, the setpoints and the inputs to MCAP")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rovernav", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("plan", help="plan a global path on a map and print Table 1 metrics")
    p.add_argument("--map", required=True, help="map file (.yaml map_server, .npy, .txt)")
    p.add_argument("--start", required=True, type=_xy, metavar="X,Y")
    p.add_argument("--goal", required=True, type=_xy, metavar="X,Y")
    p.add_argument("--planner", choices=("classic", "improved"), default="improved")
    p.add_argument("--radius", type=_nonneg, default=0.0, metavar="M",
                   help="robot radius for footprint inflation (m)")
    p.add_argument("--no-smooth", action="store_true", help="skip the polyline optimization")
    p.add_argument("--plot", metavar="OUT.png")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _planner_args(p)
    p.set_defaults(func=cmd_plan)

    t = sub.add_parser("paper-table1", help="reproduce the paper's Table 1 comparison")
    t.add_argument("--plot-dir", metavar="DIR", help="write Figures 2-5 analogues here")
    t.add_argument("--json", action="store_true")
    t.add_argument("--repeat", type=int, default=20, help="timing repetitions (median reported)")
    _planner_args(t)
    t.set_defaults(func=cmd_paper_table1)

    m = sub.add_parser("sim", help="run one scenario in the in-process closed-loop simulator")
    m.add_argument("scenario", help="scenario file (TOML, see configs/scenarios/)")
    m.add_argument("--planner", choices=("classic", "improved"), default="improved")
    m.add_argument("--dwa", choices=("classic", "paper", "full"), default="full")
    m.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    m.add_argument("--steering", choices=("skid", "car"), default=None,
                   help="vehicle kinematics, overriding the scenario's [rover] steering")
    m.add_argument("--sensor", choices=("scan", "detections"), default=None,
                   help="perception input, overriding the scenario's [sensor] kind: a ray-cast 2D lidar "
                        "scan, or labelled detections")
    m.add_argument("--dynamics", choices=DYNAMICS, default="scenario", help=DYNAMICS_HELP)
    m.add_argument("--plot", metavar="DIR", help="write the Figure 6-8 analogues here")
    m.add_argument("--trace", metavar="OUT.jsonl",
                   help="one JSON object per control tick: t, x, y, yaw, v, w (true pose and motion, map "
                        "frame), cmd_v, cmd_w (the controller's command), sent_w (after yaw-rate "
                        "compensation), state")
    m.add_argument("--response-time", type=float, default=0.0, metavar="S",
                   help="as the service's vehicle.response_time_s: the navigator plans from the pose predicted this "
                        "far ahead (the firmware harness gives a car 0.4 s)")
    m.add_argument("--free-space", action="store_true",
                   help="also run the world without its movers and crowd, and report the time ratio")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    _view_args(m)
    m.set_defaults(func=cmd_sim)

    u = sub.add_parser("suite", help="seeded random suite with the ablation side by side")
    u.add_argument("--seeds", type=int, default=200)
    u.add_argument("--first-seed", type=int, default=0)
    u.add_argument("--jobs", type=int, default=None, help="worker processes (default: CPUs, at most 4)")
    u.add_argument("--config", choices=("all", "classic", "paper", "full", "freeze", "evade"), default="all",
                   help="all: the four ablation rows; classic, paper, full: only the improved A* row with "
                        "that DWA; freeze: the full DWA without evasion; evade: full and freeze side by side")
    u.add_argument("--family", default="yard", metavar="F[,F...]|all",
                   help="world generators (sitl.random_scenario): yard, narrow, edge, noreverse, stopgo, crowd, crowd_blind, realmap (Nav2's depot map: needs ../shared/maps)")
    u.add_argument("--steering", choices=("skid", "car", "both"), default="skid",
                   help="vehicle kinematics: skid-steer, car (Ackermann) or both (a row per kind)")
    u.add_argument("--sensor", default="detections", metavar="scan|detections[,...]",
                   help="perception input: ray-cast 2D lidar scans or labelled detections (both: a row each)")
    u.add_argument("--dynamics", choices=DYNAMICS, default="scenario", help=DYNAMICS_HELP)
    u.add_argument("--dwa", action="append", metavar="KEY=VALUE",
                   help="set a local planner parameter (a DWAConfig field) on every run, e.g. "
                        "--dwa crowd_separation_s=0 (repeatable): for measuring variants")
    u.add_argument("--json", action="store_true", help="one JSON object per configuration")
    u.add_argument("--progress", action="store_true", help="progress bar even when not on a terminal")
    u.set_defaults(func=cmd_suite)

    r = sub.add_parser("run", help="run the navigation service (MAVLink + Zenoh)")
    r.add_argument("--config", required=True, help="service config (TOML, configs/rover.toml or configs/sitl.toml)")
    r.add_argument("--goal", type=_xy, default=None, metavar="X,Y", help="an initial goal in the map frame")
    r.add_argument("--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"), default="INFO", type=str.upper)
    r.add_argument("--log-format", choices=("text", "json"), default="text",
                   help="text (with journald priority prefixes under systemd) or one JSON object per line")
    _view_args(r)
    r.set_defaults(func=cmd_run)

    f = sub.add_parser("faults", help="the paper's scenarios under injected link and feed faults", add_help=False)
    f.add_argument("rest", nargs=argparse.REMAINDER)
    f.set_defaults(func=lambda a: __import__("rovernav.faults", fromlist=["main"]).main(a.rest))

    st = sub.add_parser("status", help="a running service's state over Zenoh (--watch follows it)", add_help=False)
    st.add_argument("rest", nargs=argparse.REMAINDER)
    st.set_defaults(func=lambda a: __import__("rovernav.status", fromlist=["main"]).main(a.rest))

    fw = sub.add_parser("firmware", help="the service driving the real ArduPilot Rover SITL firmware (car, skid)",
                        add_help=False)
    fw.add_argument("rest", nargs=argparse.REMAINDER)
    fw.set_defaults(func=lambda a: __import__("rovernav.firmware", fromlist=["main"]).main(a.rest))

    d = sub.add_parser("demo", help="the SITL stub and the service end to end on a scenario", add_help=False)
    d.add_argument("rest", nargs=argparse.REMAINDER)
    d.set_defaults(func=lambda a: __import__("rovernav.demo", fromlist=["main"]).main(a.rest))
    return ap


_XY_OPTIONS = ("--start", "--goal")


def _glue_coordinates(argv: list[str]) -> list[str]:
    """``--start -3.5,2`` -> ``--start=-3.5,2``: argparse takes a value that starts with '-'
    (and is not a plain number) for an option, and every map whose origin is negative has such
    coordinates."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in _XY_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and "," in argv[i + 1]:
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("demo", "faults", "firmware", "status"):
        # their own parsers take every option (argparse's REMAINDER drops leading ones)
        mod = __import__(f"rovernav.{argv[0]}", fromlist=["main"])
        try:
            return mod.main(argv[1:])
        except KeyboardInterrupt:
            return 130
    args = build_parser().parse_args(_glue_coordinates(argv))
    try:
        return args.func(args)
    except (RovernavError, ValueError) as e:
        print(f"rovernav {args.cmd}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130

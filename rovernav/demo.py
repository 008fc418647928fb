"""The end-to-end demo (``make demo``, ``rovernav demo``): the SITL stub, the service and an
operator on loopback, judged by the SITL's ground truth.

Starts ``python -m sitl`` (MAVLink TCP server, detections on Zenoh, truth log) and
``rovernav run`` (the service, with configs/sitl.toml on free ports) as separate processes,
sends the scenario's goal over Zenoh like an operator would, shows progress, and ends with a
report from ground truth and the Figure 6-8 plots. It stops every process it started, by PID.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free loopback port (TCP by default; ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def write_toml(doc: dict, path: Path) -> None:
    lines = []
    for sec, table in doc.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        lines.append("")
    path.write_text("\n".join(lines))


def write_service_config(path: Path, mavlink: str, zenoh_port: int, map_file: str | Path | None = None,
                         base: str | Path | None = None, vehicle: dict | None = None, **sections) -> Path:
    """configs/sitl.toml (or ``base``) with the MAVLink URL, a Zenoh listener on
    tcp/127.0.0.1:``zenoh_port`` (the meeting point of the run), an absolute map path and the
    given overrides, written to ``path``."""
    doc = tomllib.loads(Path(base or ROOT / "configs" / "sitl.toml").read_text())
    doc["vehicle"].update({"mavlink": mavlink, **(vehicle or {})})
    doc["zenoh"].update({"connect": [], "listen": [f"tcp/127.0.0.1:{zenoh_port}"], "multicast_scouting": False})
    doc["map"]["file"] = str(ROOT / "configs" / "maps" / "field30.txt") if map_file is None else str(map_file)
    for sec, over in sections.items():
        doc.setdefault(sec, {}).update(over)
    write_toml(doc, path)
    return path


def stop_processes(procs) -> None:
    """Stop processes we started, newest first (SIGTERM, then SIGKILL after 10 s)."""
    for p in reversed(list(procs)):
        _stop(p)


def _stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> int | None:
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def run_demo(scenario: str | Path, *, speedup: float = 4.0, config: str | Path | None = None,
             plot_dir: str | Path | None = None, progress=print, workdir: str | Path | None = None,
             goal: tuple[float, float] | None = None, timeout_s: float | None = None,
             sensor: str | None = None, proximity: str = "off", foxglove: str | None = None,
             record: str | None = None, service_map: str | None = None) -> dict:
    """The stub and the service as separate processes through ``scenario``, judged by the
    stub's ground truth. ``sensor``: what the stub publishes (scan or detections; default: the
    scenario's). ``proximity``: the MAVLink proximity stream the service reads instead of the
    scan topic ("off": the scan topic). ``service_map``: the service's map file instead of the
    scenario's ("": none, the autopilot's fence gives it)."""
    from sitl.scenario import load_scenario
    import zenoh

    from rovernav.service.zenoh_link import make_config
    from rovernav.service.config import ZenohConfig

    scn = load_scenario(scenario)
    goal = goal or scn.goal
    work = Path(workdir or tempfile.mkdtemp(prefix="rovernav-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    mport, zport = free_port(), free_port()
    write_service_config(work / "service.toml", f"tcp:127.0.0.1:{mport}", zport,
                         scn.map_file if service_map is None else service_map, config,
                         vehicle={"steering": scn.rover.steering, "min_turn_radius_m": scn.rover.min_turn_radius_m},
                         limits={"v_min": scn.rover.v_min, "v_max": scn.rover.v_max, "w_max": scn.rover.w_max},
                         map={"robot_radius_m": scn.rover.radius_m},
                         perception={"proximity": proximity, "scan": proximity == "off",
                                     "scan_mount_x_m": scn.sensor.mount[0], "scan_mount_y_m": scn.sensor.mount[1],
                                     "scan_mount_yaw_rad": scn.sensor.mount[2]})
    truth_log = work / "truth.jsonl"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sitl = svc = None
    session = None
    statuses: list[dict] = []
    paths: list = []
    lock = threading.Lock()
    t_wall0 = time.monotonic()
    try:
        view = (["--foxglove", foxglove] if foxglove else []) + (["--record", record] if record else [])
        svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(work / "service.toml")] + view,
                               stdout=open(work / "service.log", "w"), stderr=subprocess.STDOUT, env=env)
        _wait_port(zport, svc)          # the service's Zenoh listener is the meeting point
        sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(scn.path), "--mavlink",
                                 f"tcp:127.0.0.1:{mport}", "--zenoh", f"tcp/127.0.0.1:{zport}", "--speedup",
                                 str(speedup), "--log", str(truth_log), "--truth-hz", "10"]
                                + (["--sensor", sensor] if sensor else []),
                                stdout=open(work / "sitl.log", "w"), stderr=subprocess.STDOUT, env=env)
        _wait_port(zport, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{zport}"])))

        # what the service said, as it said it: status, paths and setpoints (jsonl in the workdir)
        record = {k: open(work / f"{k}.jsonl", "w") for k in ("status", "path", "cmd")}

        def on_status(sample):
            with lock:
                statuses.append(json.loads(sample.payload.to_string()))
                record["status"].write(sample.payload.to_string() + "\n")

        def on_path(sample):
            with lock:
                paths.append(json.loads(sample.payload.to_string())["points"])
                record["path"].write(sample.payload.to_string() + "\n")

        def on_cmd(sample):
            with lock:
                record["cmd"].write(sample.payload.to_string() + "\n")

        sub = session.declare_subscriber("rovernav/rover1/status", on_status)
        sub_path = session.declare_subscriber("rovernav/rover1/path", on_path)
        sub_cmd = session.declare_subscriber("rovernav/rover1/cmd", on_cmd)
        # the operator: send the goal once the service reports a vehicle, re-send until it plans
        # (from here: the service's start, its kernels compiled on a fresh clone, is not the run's;
        # it took 43 s beside another compiling test worker)
        deadline = time.monotonic() + (timeout_s or (scn.duration_s / speedup + 30.0))
        sent = 0.0
        last_print = 0.0
        result = None
        while time.monotonic() < deadline:
            time.sleep(0.1)
            for p, name in ((svc, "service"), (sitl, "sitl")):
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode}; see {work}/{name}.log")
            with lock:
                st = statuses[-1] if statuses else None
            if st and st.get("goal") is None and st["state"] in ("waiting_guided", "idle", "waiting_vehicle") \
                    and time.monotonic() - sent > 2.0 and result is None:
                session.put("rovernav/rover1/goal", json.dumps({"x": goal[0], "y": goal[1], "frame": "map"}))
                sent = time.monotonic()
            rows = _read_truth(truth_log)
            if rows and time.monotonic() - last_print > 1.0 and progress:
                r = rows[-1]
                last_print = time.monotonic()
                progress(f"  t={r['t']:6.1f} s  rover ({r['x']:5.1f}, {r['y']:5.1f})  v={r['v']:4.2f} m/s  "
                         f"to goal {math.hypot(goal[0] - r['x'], goal[1] - r['y']):5.1f} m  "
                         f"service: {st['state'] if st else '-'} ({st['reason'] if st else ''})")
            if rows and st and st["state"] in ("arrived", "fault"):
                result = st["state"]
                time.sleep(0.3)
                break
        sub.undeclare()
        sub_path.undeclare()
        sub_cmd.undeclare()
        with lock:
            for f in record.values():
                f.close()
    finally:
        rc_svc = _stop(svc)
        rc_sitl = _stop(sitl)
        if session is not None:
            session.close()
    rows = _read_truth(truth_log)
    last = rows[-1] if rows else {}
    t_goal = next((r["t"] for r in rows if r["goal_reached"]), None)
    report = {
        "scenario": scn.name, "success": bool(last.get("goal_reached")) and last.get("collisions_moving", 1) == 0
        and last.get("collisions_static", 1) == 0, "service_state": result or "timeout",
        "time_s": t_goal, "path_length_m": last.get("path_length_m"),
        "collisions_moving": last.get("collisions_moving"), "collisions_stopped": last.get("collisions_stopped"),
        "collisions_static": last.get("collisions_static"), "min_clearance_static": last.get("min_clearance_static"),
        "min_clearance_dynamic": last.get("min_clearance_dynamic"), "wall_s": round(time.monotonic() - t_wall0, 1),
        "exit_codes": {"service": rc_svc, "sitl": rc_sitl}, "workdir": str(work),
        "statuses": [s["state"] for s in statuses][-1:] if statuses else [],
        "plans": len(paths),
    }
    if plot_dir and rows:
        report["plots"] = [str(p) for p in plot_truth(rows, scn, Path(plot_dir), paths)]
    return report


# s: how long a started process may take to listen. Generous on purpose (a bound, not a
# wait: the caller goes on as soon as it listens): a fresh clone's first service compiles its
# kernels (numba, cached afterwards), and beside another compiling test worker that took over
# 30 s in a CI run
START_TIMEOUT_S = 120.0


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = START_TIMEOUT_S) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"service exited with {proc.returncode} before listening")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


def _read_truth(path: Path) -> list[dict]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    rows = []
    for line in text.splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            pass          # a line being written
    return rows


def plot_truth(rows: list[dict], scn, out_dir: Path, paths: list | None = None) -> list[Path]:
    """Figures 6-8 from the SITL's ground truth (not from the service's own view)."""
    import numpy as np

    from rovernav.maps import load_map
    from rovernav.plotting import plot_sim

    class _Res:  # the fields plot_sim reads
        pass

    res = _Res()
    res.scenario = f"{scn.name}_sitl"
    res.planner, res.dwa = "improved", "full (service)"
    res.success = bool(rows[-1]["goal_reached"]) and rows[-1]["collisions_moving"] == 0
    res.time_s = next((r["t"] for r in rows if r["goal_reached"]), rows[-1]["t"])
    res.path_length_m = rows[-1]["path_length_m"]
    # the service's global paths as it published them (first plan, then replans)
    res.paths = [np.asarray(p, float) for p in (paths or [])] or [np.array([[rows[0]["x"], rows[0]["y"]], list(scn.goal)])]
    res.trace = {"t": np.array([r["t"] for r in rows]), "x": np.array([r["x"] for r in rows]),
                 "y": np.array([r["y"] for r in rows]), "v": np.array([r["v"] for r in rows]),
                 "w": np.array([r["w"] for r in rows]), "yaw": np.array([r["yaw"] for r in rows]),
                 "obstacles": [r.get("obstacles", []) for r in rows]}
    return plot_sim(res, load_map(scn.map_file), out_dir, scn)


def main(argv: list[str] | None = None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="rovernav demo", description=__doc__.split("\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "configs" / "scenarios" / "head_on.toml"))
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--plot-dir", default="out/demo")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--sensor", choices=("scan", "detections"), default=None,
                    help="what the stub publishes (default: the scenario's [sensor] kind)")
    ap.add_argument("--foxglove", metavar="[HOST:]PORT", nargs="?", const="8765", default=None,
                    help="the service serves a Foxglove live view (docs/foxglove.md)")
    ap.add_argument("--record", metavar="FILE.mcap", help="the service records its channels and inputs to MCAP")
    args = ap.parse_args(argv)
    print(f"rovernav demo: {args.scenario} at {args.speedup:g}x real time (SITL stub + service on loopback)")
    rep = run_demo(args.scenario, speedup=args.speedup, plot_dir=args.plot_dir,
                   progress=None if args.json else print, sensor=args.sensor, foxglove=args.foxglove,
                   record=str(Path(args.record).resolve()) if args.record else None)
    if args.json:
        print(json.dumps(rep))
        return 0 if rep["success"] else 1
    f = lambda v, u="": "-" if v is None else f"{v:.2f}{u}"  # noqa: E731
    print(f"\nreport (from the SITL's ground truth): {'SUCCESS' if rep['success'] else 'FAILURE'}")
    print(f"  service ended in: {rep['service_state']}")
    print(f"  time to goal {f(rep['time_s'], ' s')}, path length {f(rep['path_length_m'], ' m')}")
    print(f"  collisions: moving {rep['collisions_moving']}, stopped {rep['collisions_stopped']}, "
          f"static {rep['collisions_static']}")
    print(f"  min clearance: static {f(rep['min_clearance_static'], ' m')}, dynamic {f(rep['min_clearance_dynamic'], ' m')}")
    if rep.get("plots"):
        print("  plots: " + ", ".join(rep["plots"]))
    print(f"  logs: {rep['workdir']}")
    return 0 if rep["success"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

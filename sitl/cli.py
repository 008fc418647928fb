"""Command line of the SITL stub: ``rovernav-sitl`` / ``python -m sitl``."""

from __future__ import annotations

import argparse
import signal
import sys

from sitl.scenario import ScenarioError, load_scenario, with_sensor, with_steering


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rovernav-sitl", description="ArduPilot-Rover-compatible MAVLink SITL "
                                 "stub with a world of moving obstacles")
    ap.add_argument("--scenario", required=True, help="scenario file (TOML, configs/scenarios/)")
    ap.add_argument("--mavlink", action="append", default=None, metavar="URL",
                    help="tcp:HOST:PORT (server), udpin:HOST:PORT or udpout:HOST:PORT; repeatable "
                         "(default tcp:127.0.0.1:5760)")
    ap.add_argument("--zenoh", action="append", default=None, metavar="ENDPOINT",
                    help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (multicast scouting is off)")
    ap.add_argument("--speedup", type=float, default=1.0, help="simulation speed relative to real time")
    ap.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    ap.add_argument("--log", metavar="FILE", help="append ground truth as JSON Lines (1 Hz and at exit)")
    ap.add_argument("--truth-hz", type=float, default=1.0, help="ground-truth record rate (log and Zenoh)")
    ap.add_argument("--stall-detections", action="append", default=[], metavar="START:DURATION",
                    type=lambda v: tuple(float(x) for x in v.split(":")),
                    help="publish no detections during this window of simulation time (repeatable)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this much simulated time (s)")
    ap.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                    help="which autopilot to behave like on the wire")
    ap.add_argument("--steering", choices=("skid", "car"), default=None,
                    help="vehicle kinematics, overriding the scenario's [rover] steering")
    ap.add_argument("--sensor", choices=("scan", "detections"), default=None,
                    help="what the world publishes on Zenoh, overriding the scenario's [sensor] kind: 2D lidar "
                         "scans (and proximity over MAVLink) or labelled detections")
    ap.add_argument("--name", default="rover1", help="vehicle name in Zenoh keys sitl/<name>/...")
    ap.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (see rovernav.signing); "
                    "a GCS can also set one with SETUP_SIGNING, e.g. MAVProxy's 'signing setup'")
    ap.add_argument("--signing-key-format", choices=("passphrase", "hex", "raw"), default="passphrase")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from sitl.server import LinkError, Server
    try:
        key = None
        if args.signing_key:
            from rovernav.signing import load_key
            key = load_key(args.signing_key, args.signing_key_format)
        scn = load_scenario(args.scenario)
        if args.steering:
            scn = with_steering(scn, args.steering)
        if args.sensor:
            scn = with_sensor(scn, args.sensor)
        srv = Server(scn, args.mavlink or ["tcp:127.0.0.1:5760"], speedup=args.speedup, seed=args.seed,
                     log=args.log, zenoh=args.zenoh, vehicle=args.name, autopilot=args.autopilot, truth_hz=args.truth_hz,
                     detection_stalls=args.stall_detections, signing_key=key)
    except (ScenarioError, LinkError, ValueError, OSError) as e:
        print(f"rovernav-sitl: {e}", file=sys.stderr)
        return 2

    def stop(signum, frame):
        srv.stop_requested = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    for kind, host, port in srv.bound:
        print(f"rovernav-sitl: {kind}:{host}:{port}", flush=True)
    try:
        srv.run(args.duration)
    finally:
        srv.close()
    return 0

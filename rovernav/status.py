"""``rovernav status``: ask a running service for its state over Zenoh and print it readably.

    rovernav status [--vehicle NAME] [--connect tcp/127.0.0.1:7447 | --config FILE] [--watch] [--json]

It queries the service's ``rovernav/<vehicle>/status`` queryable (peer mode, multicast scouting
off, the endpoint given or the one the service's config listens on). ``--watch`` then follows
the ``status`` topic and prints a line on every change of state or reason, until interrupted.
Exit status: 0 answered, 1 no answer within ``--timeout``, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys


def summary(st: dict) -> str:
    """The status object (docs/messages.md) as a few readable lines."""
    veh = st.get("vehicle") or {}
    lines = [f"state     {st.get('state')}: {st.get('reason')}"]
    g = st.get("goal")
    lines.append(f"goal      {'none' if not g else f'({g[0]:.2f}, {g[1]:.2f}) map frame'}")
    lines.append(f"vehicle   {'connected' if veh.get('connected') else 'not connected'}, mode {veh.get('mode')}, "
                 f"{'armed' if veh.get('armed') else 'disarmed'}; controller {st.get('controller')}")
    lat = st.get("latency_ms") or {}
    lines.append(f"timing    pose to setpoint p50 {lat.get('p50')} ms, p99 {lat.get('p99')} ms; poses "
                 f"{st.get('pose_rate_hz')} Hz; link round trip {st.get('rtt_ms')} ms")
    per = st.get("perception")
    lines.append(f"tracks    {st.get('tracks')}" + (f"; scans {per.get('scans')}, clusters {per.get('clusters')}"
                                                     if per else ""))
    kin, lim = st.get("kinematics") or {}, st.get("limits") or {}
    if kin or lim:
        lag = kin.get("stop_lag_s")
        kept = st.get("vehicle_response") or {}
        lines.append(f"braking   stop lag measured {'-' if lag is None else f'{lag:.2f} s'} "
                     f"({kin.get('stops_measured', 0)} stops, {kin.get('slowdowns_measured', 0)} slow-downs); "
                     f"predicted {lim.get('stop_lag_s', 0.0):g} s, kept from tracks {lim.get('separation_lag_s', 0.0):g} s"
                     + (f"; {'restored from' if kept.get('restored') else 'not restored:'} {kept.get('note')}"
                        if kept.get("note") else "")
                     + (f"; {kept['assumed_stop_lag_s']:g} s assumed until measured"
                        if kept.get("assumed_stop_lag_s") else ""))
    for w in st.get("warnings") or []:
        lines.append(f"warning   {w}")
    dropped = st.get("dropped") or {}
    if dropped:
        lines.append("dropped   " + ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())))
    return "\n".join(lines)


def _endpoint(args) -> str:
    if args.connect:
        return args.connect
    if args.config:
        from rovernav.service.config import load_config
        z = load_config(args.config).zenoh
        eps = [e.replace("0.0.0.0", "127.0.0.1") for e in z.listen + z.connect]
        if eps:
            return eps[0]
    return "tcp/127.0.0.1:7447"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rovernav status", description=__doc__.split("\n")[0])
    ap.add_argument("--vehicle", default=None, help="vehicle name (default: the config's, else rover1)")
    ap.add_argument("--connect", metavar="ENDPOINT", help="Zenoh endpoint of the service, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--config", metavar="FILE", help="the service's config: its Zenoh listener and vehicle name")
    ap.add_argument("--watch", action="store_true", help="then follow the transitions until interrupted")
    ap.add_argument("--json", action="store_true", help="print the status object(s) as JSON lines")
    ap.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for an answer")
    args = ap.parse_args(argv)
    import zenoh

    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    vehicle = args.vehicle
    if vehicle is None and args.config:
        from rovernav.service.config import load_config
        vehicle = load_config(args.config).vehicle.name
    vehicle = vehicle or "rover1"
    key = f"rovernav/{vehicle}/status"
    session = zenoh.open(make_config(ZenohConfig(connect=[_endpoint(args)])))
    try:
        st = None
        import time
        end = time.monotonic() + args.timeout
        while st is None and time.monotonic() < end:
            for reply in session.get(key, timeout=min(1.0, max(end - time.monotonic(), 0.1))):
                if reply.ok is not None:
                    st = json.loads(reply.ok.payload.to_string())
                    break
            if st is None:
                time.sleep(0.2)                 # the session may still be connecting
        if st is None:
            print(f"rovernav status: no answer from {key} within {args.timeout:.0f} s", file=sys.stderr)
            return 1
        print(json.dumps(st) if args.json else summary(st), flush=True)
        if not args.watch:
            return 0
        q: queue.Queue = queue.Queue()
        sub = session.declare_subscriber(key, lambda s: q.put(json.loads(s.payload.to_string())))
        last = (st.get("state"), st.get("reason"))
        try:
            while True:
                s = q.get()
                now = (s.get("state"), s.get("reason"))
                if now != last:
                    last = now
                    print(json.dumps(s) if args.json else f"{s.get('stamp')}  {now[0]}: {now[1]}", flush=True)
        except KeyboardInterrupt:
            return 0
        finally:
            sub.undeclare()
    finally:
        session.close()


if __name__ == "__main__":
    raise SystemExit(main())

"""Kinematics probe: the same GUIDED command sequence against the real ArduPilot Rover firmware
and against the SITL stub, and the figures side by side (``python -m sitl.probe``).

Each step holds one body-frame command, speed + yaw rate (SET_POSITION_TARGET_LOCAL_NED,
BODY_NED, type_mask 1479), sent on every ATTITUDE message, for a duration of *vehicle* time
(time_boot_ms), followed by a stop. Measured per step from the vehicle's own LOCAL_POSITION_NED
and ATTITUDE: the mean forward speed and yaw rate over the last ``settle_s`` of the step, the
distance over the step, and the distance rolled after the stop command (from the newest
position read when it is sent: the telemetry queued meanwhile is drained first). So the figures
depend little on the machine's speed: a loaded machine slows the firmware's clock, and only the
stop's own delivery lag remains in vehicle time.

Commands and figures are in the map convention (ENU: yaw rate positive counter-clockwise);
NED is converted here, at the link.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from sitl.ardupilot import Firmware, FirmwareError, GroundStation, firmware_dir
from sitl.scenario import load_scenario, probe_scenario

MASK = 1479            # use vx, vy, vz and yaw rate; ignore position, accelerations, yaw
# (v m/s, w rad/s ENU, seconds of vehicle time): the table, plus reversing in a turn
SEQUENCE = ((0.0, 0.6, 4.0), (1.0, 1.5, 6.0), (0.3, 1.5, 6.0), (-0.5, 0.0, 4.0), (1.0, 0.0, 6.0),
            (0.5, 0.4, 5.0), (-0.5, 0.4, 5.0), (-1.0, 1.0, 5.0))
STOP_S = 3.0
# ``--speed-fit``: the speed loop's step response (starts, stops and changes while moving), to which
# the stub's ``lag_s`` and ``speed_i`` are fitted
SPEED_SEQUENCE = SEQUENCE + ((1.0, 0.0, 5.0, False), (0.4, 0.0, 5.0, False), (0.8, 0.0, 5.0))
# ``--gain``: a car's yaw-rate response at walking speeds (what the service's yaw-rate
# compensation models: below 1 m/s the gain, achieved / demanded, goes with the speed)
# ``--steer``: the turn-rate response to steps and reversals while moving (ArduPilot ramps its
# turn-rate demand at ATC_STR_ACC_MAX, which the stub's acc_w / dec_w model)
STEER_SEQUENCE = ((0.8, 0.0, 3.0), (0.8, 0.9, 2.0), (0.8, -0.9, 2.0), (0.8, 0.0, 2.0), (0.4, 0.45, 2.0),
                  (0.4, -0.45, 2.0), (0.0, 0.0, 2.0))
GAIN_SEQUENCE = ((0.12, 0.3, 8.0), (0.2, 0.3, 8.0), (0.35, 0.3, 6.0), (0.5, 0.3, 6.0), (0.7, 0.3, 5.0),
                 (0.2, 0.15, 8.0))


@dataclass
class StepFigures:
    v_cmd: float
    w_cmd: float
    duration_s: float
    speed: float           # m/s, signed along the heading, mean over the settled part
    yaw_rate: float        # rad/s ENU, mean over the settled part
    distance_m: float      # distance driven during the step (along the positions)
    stop_m: float          # distance rolled after the stop command

    @property
    def radius_m(self) -> float | None:
        return abs(self.speed / self.yaw_rate) if abs(self.yaw_rate) > 0.05 else None


def _send(gcs: GroundStation, v: float, w: float) -> None:
    gcs.m.mav.set_position_target_local_ned_send(0, gcs.sys, gcs.comp, 8, MASK, 0, 0, 0, v, 0, 0, 0, 0, 0, 0, -w)


class ProbeStalled(FirmwareError):
    """The probe's own process fell behind the firmware: the trace no longer shows the response
    to the commands it is labelled with (a machine too loaded for this run, not the vehicle)."""


# ArduPilot Rover's GUIDED stops a vehicle whose velocity target is older than 3 s of its time
TARGET_TIMEOUT_TEXT = "target not received"
# the largest step in vehicle time between two samples the traces accept (they stream at 20-25 Hz)
MAX_SAMPLE_GAP_S = 0.3


def _hold(gcs: GroundStation, v: float, w: float, duration: float, settle: float):
    """Command (v, w) for ``duration`` s of vehicle time; return the samples.

    Raises :class:`ProbeStalled` when the firmware says it stopped for want of a target, or when
    the telemetry skips more than ``MAX_SAMPLE_GAP_S`` of vehicle time (dropped while unread)."""
    att = []     # (t, yaw_ned, yaw_rate_enu)
    pos = []     # (t, n, e, vn, ve)
    last = {}
    types = ["ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT"]

    def take(msg) -> float | None:
        if msg.get_type() == "STATUSTEXT":
            if TARGET_TIMEOUT_TEXT in msg.text:
                raise ProbeStalled(f"the firmware stopped the probe's vehicle: {msg.text!r} (the probe's "
                                   f"commands came late: its process was starved)")
            return None
        t = msg.time_boot_ms / 1000.0
        gap = t - last.get(msg.get_type(), t)
        last[msg.get_type()] = t
        if gap > MAX_SAMPLE_GAP_S:
            raise ProbeStalled(f"{msg.get_type()} skipped {gap:.2f} s of vehicle time at t {t:.2f} s "
                               f"(telemetry dropped while the probe did not read it)")
        if msg.get_type() == "ATTITUDE":
            att.append((t, msg.yaw, -msg.yawspeed))
        else:
            pos.append((t, msg.x, msg.y, msg.vx, msg.vy))
        return t

    t0 = None
    while True:
        _send(gcs, v, w)
        msg = gcs.recv(types, timeout=3.0)
        if msg is None:
            raise FirmwareError("the vehicle stopped streaming during the probe")
        if (t := take(msg)) is None:
            continue
        t0 = t if t0 is None else t0
        if t - t0 >= duration and pos and att:
            # what queued up meanwhile (a loaded machine reads the telemetry late): the next
            # step's command, a stop above all, is measured from the newest position, not from
            # one the vehicle has long driven past
            while (msg := gcs.m.recv_match(type=types, blocking=False)) is not None:
                take(msg)
            return att, pos


def _forward(pos, att) -> list[float]:
    out = []
    for p in pos:
        yaw = min(att, key=lambda a: abs(a[0] - p[0]))[1]
        out.append(p[3] * math.cos(yaw) + p[4] * math.sin(yaw))
    return out


def run_probe(gcs: GroundStation, sequence=SEQUENCE, settle_s: float = 2.0) -> list[StepFigures]:
    """Run the sequence on an armed vehicle in GUIDED (see :meth:`GroundStation.arm_guided`)."""
    gcs.stream(30, 20.0)
    gcs.stream(32, 20.0)
    _hold(gcs, 0.0, 0.0, 1.0, 0.0)
    out = []
    for v, w, dur in sequence:
        att, pos = _hold(gcs, v, w, dur, settle_s)
        # the step's figures over its duration in vehicle time (the samples drained after it
        # are where the stop is measured from, not part of the step)
        t_end = min(att[0][0], pos[0][0]) + dur
        late_a = [a for a in att if t_end - settle_s <= a[0] <= t_end]
        late_p = [p for p in pos if t_end - settle_s <= p[0] <= t_end]
        fwd = _forward(late_p, att)
        inside = [p for p in pos if p[0] <= t_end]
        disp = sum(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(inside, inside[1:]))
        _, spos = _hold(gcs, 0.0, 0.0, STOP_S, 0.0)
        stop = sum(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip([pos[-1]] + spos, spos))
        out.append(StepFigures(v, w, dur, sum(fwd) / len(fwd), sum(a[2] for a in late_a) / len(late_a),
                               disp, stop))
    return out


def speed_trace(gcs: GroundStation, sequence=SPEED_SEQUENCE) -> list[tuple[float, float, float]]:
    """(vehicle time s, commanded speed, forward speed) over the sequence; a step with a fourth
    element False goes straight on to the next (a change of speed while moving), else a stop."""
    gcs.stream(30, 20.0)
    gcs.stream(32, 20.0)
    _hold(gcs, 0.0, 0.0, 1.0, 0.0)
    out = []
    for v, w, dur, *stop in sequence:
        legs = [(v, w, dur)] + ([(0.0, 0.0, STOP_S)] if not stop or stop[0] else [])
        for lv, lw, ld in legs:
            att, pos = _hold(gcs, lv, lw, ld, 0.0)
            out += [(p[0], lv, f) for p, f in zip(pos, _forward(pos, att))]
    out.sort()
    return out


def steer_trace(gcs: GroundStation, sequence=STEER_SEQUENCE) -> list[tuple[float, float, float, float]]:
    """(vehicle time s, commanded speed, commanded yaw rate, yaw rate) over the sequence, one leg
    straight after the other (ENU yaw rates)."""
    gcs.stream(30, 25.0)
    gcs.stream(32, 25.0)
    _hold(gcs, 0.0, 0.0, 1.0, 0.0)
    out = []
    for v, w, dur in sequence:
        att, _ = _hold(gcs, v, w, dur, 0.0)
        out += [(a[0], v, w, a[2]) for a in att]
    out.sort()
    return out


def yaw_rate_legs(spec, trace, dt: float = 0.02, late: dict | None = None) -> list[tuple[float, int]]:
    """(sum of squared yaw-rate errors, samples) of each leg (a run of one command) of a
    :func:`steer_trace`, against the stub (``sitl.world.Rover`` on ``spec``) driven by the same
    commands in the same vehicle time; ``late`` ({leg: s}) has the stub take those legs'
    commands that much later (:func:`late_legs`)."""
    from sitl.world import Rover
    r = Rover(spec)
    t = trace[0][0]
    legs: list[list] = []      # [(v, w), squared error, samples, start time]
    prev = None                # the previous leg's command
    for tk, v, w, yr in trace:
        if not legs or legs[-1][0] != (v, w):
            prev = legs[-1][0] if legs else (v, w)
            legs.append([(v, w), 0.0, 0, t])
        delay = (late or {}).get(len(legs) - 1, 0.0)
        while t + dt <= tk:
            cv, cw = prev if t < legs[-1][3] + delay else (v, w)
            r.command(cv, cw)
            r.step(dt)
            t += dt
        legs[-1][1] += (r.w - yr) ** 2
        legs[-1][2] += 1
    return [(sq, n) for _, sq, n, _ in legs]


def yaw_rate_rms(spec, trace, dt: float = 0.02, late: dict | None = None) -> float:
    """RMS error (rad/s) of the stub's yaw rate against a :func:`steer_trace` (see
    :func:`yaw_rate_legs`)."""
    legs = yaw_rate_legs(spec, trace, dt, late)
    return math.sqrt(sum(sq for sq, _ in legs) / max(sum(n for _, n in legs), 1))


def late_legs(spec, trace, factor: float = 3.0, floor: float = 0.01, max_s: float = 0.5) -> dict:
    """{leg: s} of the legs whose command reached the firmware late: a leg the stub on ``spec``
    follows more than ``factor`` times worse than its median leg (or than ``floor`` rad/s, the
    telemetry's own noise, if that is more), and as well as the others once the stub takes its
    command up to ``max_s`` later. A probe (or firmware) process starved for a moment too short
    to show in the telemetry sends a leg's command late. A suite run read 0.113 rad/s over a whole
    car trace (not kept), against 0.023-0.026 in 24 runs beside two and five CPU-bound
    processes, where no leg read more than 1.7 times the median leg (car 0.025, skid 0.06 rad/s);
    the stub's own trace with one command 0.3 s late reads 0.098. A ramp the model does not
    have is not a delay: its legs stay out of line and are not listed."""
    def leg_rms(late):
        return [math.sqrt(sq / n) for sq, n in yaw_rate_legs(spec, trace, late=late)]
    rms = leg_rms(None)
    bar = factor * max(sorted(rms)[len(rms) // 2], floor)
    out = {}
    for i, x in enumerate(rms):
        if x <= bar:
            continue
        best = min((leg_rms({i: d})[i], d) for d in [0.02 * k for k in range(1, round(max_s / 0.02) + 1)])
        if best[0] <= bar:
            out[i] = round(best[1], 2)
    return out


def speed_rms(spec, trace, dt: float = 0.02) -> float:
    """RMS error (m/s) of the stub's speed (``sitl.world.Rover`` on ``spec``) against a trace,
    over the samples where a speed is commanded (the stops have constants of their own)."""
    from sitl.world import Rover
    r = Rover(spec)
    t, err, n = trace[0][0], 0.0, 0
    for tk, cmd, v in trace:
        while t + dt <= tk:
            r.command(cmd, 0.0)
            r.step(dt)
            t += dt
        if cmd != 0.0:
            err, n = err + (r.v - v) ** 2, n + 1
    return math.sqrt(err / max(n, 1))


def fit_speed_loop(spec, trace) -> tuple[float, float, float]:
    """(lag_s, speed_i, RMS m/s) of the stub's speed loop fitted to a trace (least squares)."""
    from scipy.optimize import minimize
    cost = lambda q: speed_rms(replace(spec, lag_s=max(q[0], 0.02), speed_i=max(q[1], 0.0)), trace)  # noqa: E731
    best = minimize(cost, [max(spec.lag_s, 0.1), max(spec.speed_i, 0.5)], method="Nelder-Mead",
                    options={"xatol": 1e-3, "fatol": 1e-5, "maxiter": 400})
    return max(best.x[0], 0.02), max(best.x[1], 0.0), float(best.fun)


# a figure agrees when within REL of the larger magnitude, or within ABS (near zero a ratio says nothing)
REL = 0.15
ABS = {"speed": 0.05, "yaw_rate": 0.05, "distance_m": 0.1, "stop_m": 0.1}
COMPARED = ("speed", "yaw_rate", "distance_m", "stop_m")


def compare(a: list[StepFigures], b: list[StepFigures], figures=COMPARED) -> list[dict]:
    rows = []
    for x, y in zip(a, b):
        for f in figures:
            va, vb = getattr(x, f), getattr(y, f)
            diff = abs(va - vb)
            rel = diff / max(abs(va), abs(vb)) if max(abs(va), abs(vb)) > 0 else 0.0
            rows.append({"v_cmd": x.v_cmd, "w_cmd": x.w_cmd, "figure": f, "firmware": round(va, 3),
                         "stub": round(vb, 3), "rel": round(rel, 3), "ok": diff <= ABS[f] or rel <= REL})
    return rows


# ``--creep``: what the firmware does with demands below ATC_STOP_SPEED: (name, speeds cycled
# one per period of ``CREEP_PERIOD_S`` of vehicle time, seconds)
CREEP_PERIOD_S = 0.05
CREEP_SEQUENCE = (("zero", (0.0,), 20.0), ("+0.01, -0.01, 0, 0", (0.01, -0.01, 0.0, 0.0), 20.0),
                  ("0.02", (0.02,), 10.0), ("zero after 0.02", (0.0,), 10.0))


def creep_probe(gcs: GroundStation, sequence=CREEP_SEQUENCE) -> list[dict]:
    """Each pattern held for its vehicle time, one after the other, on an armed vehicle in GUIDED
    that stands: the distance it moved (LOCAL_POSITION_NED) against the distance the demands
    sum to."""
    gcs.stream(30, 20.0)
    gcs.stream(32, 20.0)
    _hold(gcs, 0.0, 0.0, 2.0, 0.0)
    out = []
    for name, speeds, dur in sequence:
        pos, asked, k, t0, last = [], 0.0, 0, None, None
        while True:
            msg = gcs.recv(["LOCAL_POSITION_NED"], timeout=3.0)
            if msg is None:
                raise FirmwareError("the vehicle stopped streaming during the probe")
            t = msg.time_boot_ms / 1000.0
            if last is None or t - last >= CREEP_PERIOD_S:
                v = speeds[k % len(speeds)]
                k += 1
                _send(gcs, v, 0.0)
                asked += v * (CREEP_PERIOD_S if last is None else t - last)
                last = t
            t0 = t if t0 is None else t0
            pos.append((msg.x, msg.y))
            if t - t0 >= dur:
                break
        moved = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pos, pos[1:]))
        out.append({"pattern": name, "seconds": dur, "moved_m": round(moved, 3),
                    "net_m": round(math.hypot(pos[-1][0] - pos[0][0], pos[-1][1] - pos[0][1]), 3),
                    "asked_m": round(asked, 3)})
    return out


def stop_tail_probe(gcs: GroundStation, brake_v: float = 0.0, v0: float = 0.5, drive_s: float = 3.0,
                    after_s: float = 4.0, lo: float = 0.03, hi: float = 0.12) -> dict:
    """A stop from ``v0`` on an armed vehicle in GUIDED, and what follows it for ``after_s`` of
    vehicle time: every pose a demand of 0, or, with ``brake_v`` > 0, of -``brake_v`` while the
    forward speed is within [lo, hi) (a roll below the autopilot's stop speed, braked as the
    navigation core's creep brake does). Returns the distance rolled from the first pose slower
    than 0.1 m/s on (the tail: path length, and signed along the heading as ``roll_m``), how long
    until slower than 0.02 m/s from then, and the most negative forward speed (a brake that
    reverses the vehicle)."""
    gcs.stream(30, 20.0)
    gcs.stream(32, 20.0)
    _hold(gcs, 0.0, 0.0, 1.0, 0.0)
    _hold(gcs, v0, 0.0, drive_s, 0.0)
    yaw, t0, tail_t, last, tail, roll, t_still, v_min, braked = None, None, None, None, 0.0, 0.0, None, 0.0, 0
    while True:
        msg = gcs.recv(["ATTITUDE", "LOCAL_POSITION_NED"], timeout=3.0)
        if msg is None:
            raise FirmwareError("the vehicle stopped streaming during the probe")
        if msg.get_type() == "ATTITUDE":
            yaw = msg.yaw
            continue
        t = msg.time_boot_ms / 1000.0
        t0 = t if t0 is None else t0
        fwd = msg.vx * math.cos(yaw or 0.0) + msg.vy * math.sin(yaw or 0.0)
        v_min = min(v_min, fwd)
        cmd = -brake_v if brake_v > 0 and lo <= fwd < hi else 0.0
        braked += cmd != 0.0
        _send(gcs, cmd, 0.0)
        if tail_t is None and abs(fwd) < 0.1:
            tail_t = t
        if tail_t is not None:
            if last is not None:
                dx, dy = msg.x - last[0], msg.y - last[1]
                tail += math.hypot(dx, dy)
                roll += dx * math.cos(yaw or 0.0) + dy * math.sin(yaw or 0.0)
            last = (msg.x, msg.y)
            if t_still is None and abs(fwd) < 0.02:
                t_still = t - tail_t
        if t - t0 >= after_s:
            break
    return {"tail_m": round(tail, 3), "roll_m": round(roll, 3), "still_after_s": None if t_still is None else round(t_still, 2),
            "min_fwd_mps": round(v_min, 3), "brake_demands": braked}


def on_firmware(steering: str, speedup: float, fn, retry_stalled: bool = True):
    """``fn(gcs)`` on a fresh ``ardurover`` of that frame, armed and in GUIDED.

    A probe that stalls (:class:`ProbeStalled`: this process was starved long enough for the
    firmware to time out its target) measured the machine, not the vehicle: it runs once more, on
    a fresh firmware at half the speedup (a stall then spans half the vehicle time), and says so."""
    try:
        with Firmware(steering, speedup=speedup) as fw:
            gcs = GroundStation(fw.url(0))
            try:
                gcs.arm_guided()
                return fn(gcs)
            finally:
                gcs.close()
    except ProbeStalled as e:
        if not retry_stalled:
            raise
        print(f"probe on {steering} at speedup {speedup:g} stalled ({e}); once more at {speedup / 2:g}",
              file=sys.stderr)
        return on_firmware(steering, speedup / 2, fn, retry_stalled=False)


def probe_firmware(steering: str, speedup: float = 5.0, sequence=SEQUENCE) -> list[StepFigures]:
    return on_firmware(steering, speedup, lambda gcs: run_probe(gcs, sequence))


def probe_stub(steering: str, speedup: float = 5.0, scenario: Path | None = None,
               sequence=SEQUENCE) -> list[StepFigures]:
    scenario = scenario or probe_scenario(steering)
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(scenario), "--steering", steering,
                             "--mavlink", f"tcp:127.0.0.1:{port}", "--speedup", f"{speedup:g}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        gcs = GroundStation(f"tcp:127.0.0.1:{port}", timeout_s=30.0)
        try:
            gcs.arm_guided(timeout_s=30.0)
            return run_probe(gcs, sequence)
        finally:
            gcs.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def format_rows(steering: str, fw: list[StepFigures], st: list[StepFigures]) -> str:
    lines = [f"{steering}: command -> firmware | stub   (speed m/s, yaw rate rad/s, distance m, stop m)"]
    for a, b in zip(fw, st):
        lines.append(f"  v {a.v_cmd:+.1f} w {a.w_cmd:+.1f} {a.duration_s:.0f} s: "
                     f"{a.speed:+.2f} {a.yaw_rate:+.2f} {a.distance_m:.2f} {a.stop_m:.2f} | "
                     f"{b.speed:+.2f} {b.yaw_rate:+.2f} {b.distance_m:.2f} {b.stop_m:.2f}")
    bad = [r for r in compare(fw, st) if not r["ok"]]
    lines.append(f"  {'all figures agree' if not bad else f'{len(bad)} figures disagree'} "
                 f"(within {REL:.0%} or {ABS['speed']} absolute)")
    for r in bad:
        lines.append(f"    v {r['v_cmd']:+.1f} w {r['w_cmd']:+.1f} {r['figure']}: firmware {r['firmware']}, "
                     f"stub {r['stub']} ({r['rel']:.0%})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.probe", description=__doc__.splitlines()[0])
    ap.add_argument("--steering", choices=("car", "skid", "both"), default="both")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--gain", action="store_true",
                    help="a car's yaw-rate gain at walking speeds instead (yaw rate / demand / speed)")
    ap.add_argument("--speed-fit", action="store_true",
                    help="fit the stub's speed loop (lag_s, speed_i) to the firmware's speed traces instead")
    ap.add_argument("--creep", action="store_true",
                    help="what the firmware does with speed demands below ATC_STOP_SPEED (0.01-0.02 m/s) instead")
    ap.add_argument("--steer", action="store_true",
                    help="the turn-rate response to steps and reversals while moving, the stub's against it, instead")
    ap.add_argument("--stop-tail", action="store_true",
                    help="the roll after a stop from 0.5 m/s, coasting and with the creep brake's reverse demand, instead")
    args = ap.parse_args(argv)
    if firmware_dir() is None:
        print("python -m sitl.probe: ardurover not found (../shared/ardupilot)", file=sys.stderr)
        return 2
    kinds = ("car", "skid") if args.steering == "both" else (args.steering,)
    if args.gain:
        print("car: command -> yaw rate rad/s, gain = yaw rate / demand, gain / speed (1/m): firmware | stub")
        fw, st = probe_firmware("car", args.speedup, GAIN_SEQUENCE), probe_stub("car", args.speedup, sequence=GAIN_SEQUENCE)
        for a, b in zip(fw, st):
            print(f"  v {a.v_cmd:.2f} w {a.w_cmd:.2f}: " + " | ".join(
                f"{f.yaw_rate:+.3f} {f.yaw_rate / f.w_cmd:.3f} {f.yaw_rate / f.w_cmd / max(abs(f.speed), 1e-3):.2f}"
                for f in (a, b)))
        return 0
    if args.creep:
        for k in kinds:
            for r in on_firmware(k, args.speedup, creep_probe):
                print(f"{k}: {r['pattern']:20s} {r['seconds']:4.0f} s: moved {r['moved_m']:.3f} m "
                      f"(net {r['net_m']:.3f} m), the demands sum to {r['asked_m']:+.3f} m", flush=True)
        return 0
    if args.stop_tail:
        for k in kinds:
            for name, r in zip(("coast", "brake -0.12"), on_firmware(
                    k, args.speedup, lambda gcs: [stop_tail_probe(gcs, b) for b in (0.0, 0.12)])):
                print(f"{k}: {name:11s} tail {r['tail_m']:.3f} m (net forward {r['roll_m']:+.3f} m), "
                      f"still after {r['still_after_s']} s, slowest forward {r['min_fwd_mps']:+.3f} m/s, "
                      f"{r['brake_demands']} brake demands", flush=True)
        return 0
    if args.steer:
        for k in kinds:
            trace = on_firmware(k, args.speedup, steer_trace)
            spec = load_scenario(probe_scenario(k)).rover
            rows = [(f"probe_{k}.toml's acc_w {spec.acc_w:g}", spec)] + [
                (f"acc_w {a:g}", replace(spec, acc_w=a, dec_w=a)) for a in (3.0, 1e3)]
            late = late_legs(spec, trace)
            print(f"{k}: yaw-rate RMS against the firmware over {len(trace)} samples"
                  + (f" (a command came late, leg: s {late})" if late else "") + ": " + "; ".join(
                      f"{name} {yaw_rate_rms(sp, trace, late=late):.3f} rad/s" for name, sp in rows), flush=True)
        return 0
    if args.speed_fit:
        for k in kinds:
            trace = on_firmware(k, args.speedup, speed_trace)
            spec = load_scenario(probe_scenario(k)).rover
            lag, ki, rms = fit_speed_loop(spec, trace)
            print(f"{k}: speed RMS with probe_{k}.toml's lag_s {spec.lag_s:g} s, speed_i {spec.speed_i:g} /s: "
                  f"{speed_rms(spec, trace):.3f} m/s; without speed_i: {speed_rms(replace(spec, speed_i=0.0), trace):.3f}; "
                  f"fitted: lag_s {lag:.2f} s, speed_i {ki:.2f} /s, {rms:.3f} m/s", flush=True)
        return 0
    result, ok = {}, True
    for k in kinds:
        t0 = time.monotonic()
        fw = probe_firmware(k, args.speedup)
        st = probe_stub(k, args.speedup)
        rows = compare(fw, st)
        ok &= all(r["ok"] for r in rows)
        result[k] = {"firmware": [asdict(f) for f in fw], "stub": [asdict(f) for f in st], "compare": rows,
                     "wall_s": round(time.monotonic() - t0, 1)}
        if not args.json:
            print(format_rows(k, fw, st), flush=True)
    if args.json:
        print(json.dumps(result, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

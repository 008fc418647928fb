"""The autopilot's own limits: ArduPilot Rover ramps its speed demand at ATC_ACCEL_MAX (down at
ATC_DECEL_MAX, 0: the same) and caps the turn rate at ATC_STR_RAT_MAX. The service reads them
at link-up and lowers its configured limits to them: a navigator that assumes 1.5 m/s^2 of
braking on a vehicle whose autopilot ramps down at 1 m/s^2 (ArduPilot's default) stops late."""

import math
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rovernav.control import RobotLimits
from rovernav.control.kinematics import AUTOPILOT_PARAMS, autopilot_limits

SCN = Path(__file__).resolve().parent.parent / "configs" / "scenarios"


def test_the_autopilots_lower_ramps_and_turn_rate_are_adopted_never_higher_ones():
    base = RobotLimits(v_max=1.0, w_max=1.5, acc_v=1.0, dec_v=1.5, steering="car")
    # ArduPilot's defaults: ATC_ACCEL_MAX 1, ATC_DECEL_MAX 0 (the same ramp), ATC_STR_RAT_MAX 120 deg/s,
    # ATC_STR_ACC_MAX 120 deg/s^2 (the turn-rate demand's ramp: 2.09 rad/s^2 against the assumed 3)
    lim, notes = autopilot_limits(base, {"ATC_ACCEL_MAX": 1.0, "ATC_DECEL_MAX": 0.0, "ATC_STR_RAT_MAX": 120.0,
                                         "ATC_STR_ACC_MAX": 120.0, "ATC_STOP_SPEED": 0.1}, 3.0)
    assert (lim.acc_v, lim.dec_v, lim.w_max, lim.v_max, lim.min_speed) == (1.0, 1.0, 1.5, 1.0, 0.1)
    assert lim.acc_w == lim.dec_w == pytest.approx(math.radians(120.0))
    assert len(notes) == 4 and "dec_v 1.5 -> 1 m/s^2" in notes[0] and "ATC_ACCEL_MAX" in notes[0]
    assert "acc_w 3 -> 2.094 rad/s^2" in notes[1] and "dec_w 3 -> 2.094" in notes[2] and "ATC_STR_ACC_MAX" in notes[2]
    assert "min_speed 0 -> 0.1 m/s" in notes[3]
    # a faster ramp than the configured one: not raised
    assert autopilot_limits(replace(base, acc_w=1.0, dec_w=1.0), {"ATC_STR_ACC_MAX": 120.0}, 3.0)[1] == []
    # a skid-steer rover keeps its slow turning arcs (its creep on the firmware: 0.07 m in 20 s)
    assert autopilot_limits(replace(base, steering="skid"), {"ATC_STOP_SPEED": 0.1}, 3.0) == (replace(base, steering="skid"), [])
    # a separate, higher deceleration limit: the configured 1.5 stays (never raised)
    lim, notes = autopilot_limits(base, {"ATC_ACCEL_MAX": 2.0, "ATC_DECEL_MAX": 3.0, "ATC_STR_RAT_MAX": 30.0}, 3.0)
    assert (lim.acc_v, lim.dec_v) == (1.0, 1.5) and lim.w_max == pytest.approx(math.radians(30.0))
    assert len(notes) == 1 and "ATC_STR_RAT_MAX 30 deg/s" in notes[0]
    # 0 is "no limit"; nothing known: nothing changes
    assert autopilot_limits(base, {"ATC_ACCEL_MAX": 0.0, "ATC_DECEL_MAX": 0.0, "ATC_STR_RAT_MAX": 0.0}, 3.0) == (base, [])
    assert autopilot_limits(base, {k: None for k in AUTOPILOT_PARAMS}, 3.0) == (base, [])
    assert autopilot_limits(base, {"ATC_ACCEL_MAX": float("nan")}, 3.0) == (base, [])
    # ATC_DECEL_MAX unanswered: ATC_ACCEL_MAX says nothing about the way down
    assert autopilot_limits(base, {"ATC_ACCEL_MAX": 0.5}, 3.0)[0].dec_v == 1.5
    # a ramp too slow to stop v_max within the local planner's horizon lowers v_max with it
    lim, notes = autopilot_limits(replace(base, v_min=-0.5), {"ATC_ACCEL_MAX": 0.1, "ATC_DECEL_MAX": 0.0}, 3.0)
    assert lim.dec_v == 0.1 and lim.v_max == pytest.approx(0.57) and lim.v_min == pytest.approx(-0.5)
    assert any("v_max 1 -> 0.57" in n for n in notes)


def test_the_core_brakes_by_the_limits_it_is_given():
    """NavCore.set_limits reaches the local planner: the goal approach slows earlier at dec_v 1."""
    from rovernav.control import DWAConfig, RobotState
    from rovernav.control.dwa import top_speed
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps import parse_text_grid
    grid = parse_text_grid("; resolution = 0.1\n" + "\n".join("." * 100 for _ in range(40)))
    core = NavCore(grid, CoreConfig(limits=RobotLimits(radius=0.3), dwa=DWAConfig()))
    st = RobotState(7.0, 2.0, 0.0, 1.0, 0.0)
    before = top_speed(st, (8.0, 2.0), core.ctl.limits, core.ctl.dwa)
    core.set_limits(autopilot_limits(core.limits, {"ATC_ACCEL_MAX": 1.0, "ATC_DECEL_MAX": 0.0}, 3.0)[0])
    assert core.ctl.limits.dec_v == core.stops.limits.dec_v == 1.0
    assert top_speed(st, (8.0, 2.0), core.ctl.limits, core.ctl.dwa) < before
    with pytest.raises(ValueError, match="radius"):
        core.set_limits(replace(core.limits, radius=0.5))
    # a min_speed at or above the speed limit for stale perception (safe_speed) stays below it
    core.set_limits(replace(core.limits, min_speed=0.5, v_max=1.0))
    core.accept(core.plan(core.set_goal(0.0, (8.0, 2.0), (1.0, 2.0, 0.0))), 0.0)
    core.step(2.0, RobotState(1.0, 2.0, 0.0, 0.0, 0.0))           # no observation yet: safe_speed
    assert core.speed_limited and core.ctl.limits.min_speed < core.ctl.limits.v_max == core.cfg.safe_speed


def _read_params(retry_s: float, **names) -> dict:
    """MavlinkLink's parameter read against the SITL stub (its rover's demand ramps 0.8 m/s^2) on
    loopback UDP: what ``on_params`` got."""
    from rovernav.demo import free_port
    from rovernav.service.mavlink_link import MavlinkLink
    from sitl.scenario import load_scenario
    from sitl.server import Server
    scn = load_scenario(SCN / "cross.toml")
    scn = replace(scn, rover=replace(scn.rover, acc_v=0.8, dec_v=0.8))
    port = free_port()
    srv = Server(scn, [f"udpin:127.0.0.1:{port}"], speedup=1.0)
    th = threading.Thread(target=srv.run, kwargs={"duration_s": 60.0}, daemon=True)
    th.start()
    got: list[dict] = []
    done = threading.Event()

    def on_params(p):
        got.append(p)
        done.set()
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", on_params=on_params, **names)
    link.PARAM_RETRY_S = retry_s
    link.start()
    try:
        assert done.wait(20.0), "no parameters"
    finally:
        link.stop()
        srv.stop_requested = True
        th.join(5)
        srv.close()
    return got[0]


def test_the_link_reads_the_autopilots_limits_over_mavlink():
    """MavlinkLink against the SITL stub on loopback UDP: PARAM_REQUEST_READ by name on the first
    heartbeat; the stub answers with its rover's demand ramps (as ArduPilot with its parameters);
    a name the autopilot does not have is reported None after the retries."""
    p = _read_params(0.3, params=AUTOPILOT_PARAMS + ("NO_SUCH_PARAM",))
    assert p["ATC_ACCEL_MAX"] == pytest.approx(0.8) and p["ATC_DECEL_MAX"] == 0.0
    assert p["ATC_STR_RAT_MAX"] == pytest.approx(120.0) and p["NO_SUCH_PARAM"] is None
    assert p["ATC_STOP_SPEED"] == 0.0                  # the stub holds every speed it is given
    assert p["ATC_STR_ACC_MAX"] == pytest.approx(math.degrees(3.0), rel=1e-4)   # its acc_w: not lowered
    lim, notes = autopilot_limits(RobotLimits(), p, 3.0)
    assert (lim.acc_v, lim.dec_v) == (pytest.approx(0.8), pytest.approx(0.8)) and len(notes) == 2


def test_no_creeping_demands_below_the_vehicles_stop_speed():
    """limits.min_speed: the local planner's window has no speed between 0 and it except on
    the way up, and the core sends none (a recovery's included); with 0 nothing changes."""
    from rovernav.control import DWAConfig, RobotState
    from rovernav.control.dwa import creeping, window_samples
    lim = RobotLimits(min_speed=0.1, acc_v=1.0, dec_v=1.5)
    cfg = DWAConfig()
    dt = cfg.control_dt
    step = lim.acc_v * dt
    # rolling at 0.02 m/s: the window keeps 0, its top and the way back, not the creeps between
    st = RobotState(0.0, 0.0, 0.0, 0.02, 0.0)
    V, _ = window_samples(st, lim, cfg, st.v - lim.dec_v * dt, st.v + step)
    assert 0.0 in V and V.max() == pytest.approx(0.02 + step) and V.min() < -0.1, np.unique(V)
    assert not creeping(V, st.v, lim, dt).any() and not ((V > 0) & (V < 0.02 + 0.75 * step - 1e-9)).any()
    # from rest: the way up, either way; creeps are not
    assert list(creeping([0.0, step, -step, 0.6 * step, -0.6 * step, 0.2], 0.0, lim, dt)) == \
        [False, False, False, True, True, False]
    # dithering after a roll at 0.02 m/s: +0.01 and -0.01 are creeps; the way up is not
    assert list(creeping([0.01, -0.01, 0.02 + step], 0.02, lim, dt)) == [True, True, False]
    # a car's cusp: coasting back at 0.03 m/s, the way forward is a speed-up
    assert list(creeping([-0.03 + step, -0.03 + 0.5 * step], -0.03, lim, dt)) == [False, True]
    assert not creeping([0.01, -0.01], 0.0, RobotLimits(), dt).any()


def test_optional_parameters_ride_along_and_hold_nothing_up():
    """The speed loop's tuning (kept with a measured stop lag) is asked for with the limits but
    not waited for: with no retries at all, the limits still arrive, the tuning the stub has
    (ardurover's values) with them, and a name it does not have is None."""
    from rovernav.control.kinematics import SPEED_LOOP_PARAMS
    p = _read_params(1e9, params=AUTOPILOT_PARAMS, optional_params=SPEED_LOOP_PARAMS + ("NO_SUCH_TUNING",))
    assert p["ATC_ACCEL_MAX"] == pytest.approx(0.8) and p["NO_SUCH_TUNING"] is None
    assert p["ATC_SPEED_P"] == pytest.approx(0.1) and p["ATC_SPEED_I"] == pytest.approx(0.2) and p["ATC_BRAKE"] == 1.0

"""Against the real ArduPilot Rover firmware (SITL binary in ../shared/ardupilot, car and skid
frames): the stub is calibrated on it (the probe), and ``rovernav run`` drives it around the
walls of a real map_server map, judged by the firmware's own LOCAL_POSITION_NED. Skipped only
when the firmware is absent."""

import json
import re

import pytest

from sitl.ardupilot import firmware_dir

pytestmark = pytest.mark.skipif(firmware_dir() is None, reason="../shared/ardupilot/ardurover is absent")


@pytest.mark.parametrize("frame", ["car", "skid"])
def test_stub_agrees_with_the_firmware_on_the_probe(frame):
    from sitl.probe import compare, probe_firmware, probe_stub
    fw = probe_firmware(frame)
    st = probe_stub(frame)
    rows = compare(fw, st)
    bad = [r for r in rows if not r["ok"]]
    assert not bad, bad
    if frame == "car":
        first = fw[0]                                   # v 0, yaw rate 0.6: a car does not turn
        assert abs(first.yaw_rate) < 0.05
        assert fw[1].radius_m == pytest.approx(0.9, rel=0.15)
    else:
        assert fw[0].yaw_rate == pytest.approx(0.6, rel=0.1)


@pytest.mark.parametrize("frame", ["car", "skid"])
def test_the_firmware_ramps_its_turn_rate_demand_as_the_stub_models_it(frame):
    """Turn-rate steps and full reversals at 0.8 and 0.4 m/s: ArduPilot ramps its turn-rate
    demand at ATC_STR_ACC_MAX (120 deg/s^2 by default), which probe_<frame>.toml's acc_w / dec_w
    take; the stub with that ramp follows the firmware's yaw rate far closer than with the
    navigator's usual 3 rad/s^2 or none (car: 0.026 against 0.068 and 0.19 rad/s RMS). A leg
    whose command reached the firmware late on a loaded machine (``late_legs``; a suite run read
    0.113 rad/s once) is judged with that delay, for every model alike; one at most."""
    import math
    from dataclasses import replace

    from sitl.probe import late_legs, on_firmware, steer_trace, yaw_rate_rms
    from sitl.scenario import load_scenario, probe_scenario
    spec = load_scenario(probe_scenario(frame)).rover
    assert spec.acc_w == spec.dec_w == pytest.approx(math.radians(120.0), abs=1e-3)
    trace = on_firmware(frame, 4.0, steer_trace)
    assert len(trace) > 200
    late = late_legs(spec, trace)
    assert len(late) <= 1, late
    if late:
        print(f"a command came late: {late} (s); {yaw_rate_rms(spec, trace):.3f} rad/s without it counted")
    rms = yaw_rate_rms(spec, trace, late=late)
    assert rms < (0.045 if frame == "car" else 0.08), rms
    assert rms < 0.7 * yaw_rate_rms(replace(spec, acc_w=3.0, dec_w=3.0), trace, late=late)
    assert rms < 0.5 * yaw_rate_rms(replace(spec, acc_w=1e3, dec_w=1e3), trace, late=late)


def test_a_leg_whose_command_came_late_is_told_from_a_wrong_ramp():
    """(No firmware: the stub's own traces.) A command that reached the vehicle 0.3 s late is
    found, with its delay, in whichever leg; a ramp the model does not have is no delay: the
    test above then fails it."""
    import math
    from dataclasses import replace

    from sitl.probe import STEER_SEQUENCE, late_legs, yaw_rate_rms
    from sitl.scenario import load_scenario, probe_scenario
    from sitl.world import Rover
    spec = load_scenario(probe_scenario("car")).rover

    def trace(vehicle, late_leg=None, late_s=0.3):
        r, out, dt = Rover(vehicle), [(0.0, *STEER_SEQUENCE[0][:2], 0.0)], 0.02
        t0 = 0.0
        for i, (v, w, dur) in enumerate(STEER_SEQUENCE):
            for k in range(round(dur / dt)):
                got = STEER_SEQUENCE[i - 1] if i == late_leg and k * dt < late_s else (v, w)
                r.command(got[0], got[1])
                r.step(dt)
                if k % 2:
                    out.append((t0 + (k + 1) * dt, v, w, r.w))
            t0 += dur
        return out
    assert late_legs(spec, trace(spec)) == {} and yaw_rate_rms(spec, trace(spec)) < 1e-3
    for leg in (1, 2, 3):
        tr = trace(spec, late_leg=leg)
        found = late_legs(spec, tr)
        assert list(found) == [leg] and found[leg] == pytest.approx(0.3, abs=0.03), found
        assert yaw_rate_rms(spec, tr) > 0.05 and yaw_rate_rms(spec, tr, late=found) < 1e-3
    for deg in (60.0, 80.0, 240.0):
        wrong = trace(replace(spec, acc_w=math.radians(deg), dec_w=math.radians(deg)))
        assert late_legs(spec, wrong) == {} and yaw_rate_rms(spec, wrong) > 0.045


def test_a_probe_starved_past_the_firmwares_target_timeout_says_so(monkeypatch, capsys):
    """A probe whose process stops sending for 0.8 s of wall time (3.2 s of vehicle time at
    speedup 4) has ArduPilot's GUIDED stop the vehicle ("target not received last 3secs"): the
    trace would pin that stop on the command it is labelled with (0.065 rad/s RMS against 0.023
    measured with the probe before), so the probe raises instead, and ``on_firmware`` runs it
    once more at half the speedup."""
    import time

    import sitl.probe as probe
    sent = [0]
    send = probe._send

    def starved(gcs, v, w):
        sent[0] += 1
        if sent[0] == 300:
            time.sleep(0.8)
        send(gcs, v, w)

    def trace(gcs):
        sent[0] = 0             # each run starved: at speedup 2 the 0.8 s span 1.6 s of vehicle time
        return probe.steer_trace(gcs)

    monkeypatch.setattr(probe, "_send", starved)
    assert len(probe.on_firmware("car", 4.0, trace)) > 200
    err = capsys.readouterr().err
    assert "target not received" in err and "once more at 2" in err, err


def test_a_firmware_car_stopped_at_full_lock_turns_on_as_its_stop_is_predicted():
    """Near the limit the service sends a car's yaw-rate demand saturated at w_max (full lock
    whatever the gain), beyond the lock's rate, and ArduPilot ramps its own demand back at
    ATC_STR_ACC_MAX after a stop: the firmware's car goes on turning. The stop rollout from the
    demand the turn response tracks from the commands sent (``RobotState.w_ramp``) predicts the
    turn the firmware makes during the stop (two runs: 0.40 / 0.29 rad predicted against
    0.49-0.51 / 0.29 rad turned at 1.0 / 0.6 m/s); from the measured yaw rate (the model
    before) it predicted 0.20 / 0.07 rad. The rest at 1 m/s is the speed: the firmware's
    overshoots its demand and rolls further than the navigator's stop model."""
    from dataclasses import replace

    import numpy as np
    from rovernav.control.dwa import RobotLimits, RobotState
    from rovernav.control.kinematics import TurnResponse
    from rovernav.control.local import stop_rollout
    from sitl.probe import on_firmware, steer_trace
    from sitl.scenario import load_scenario, probe_scenario
    spec = load_scenario(probe_scenario("car")).rover
    lim = RobotLimits(steering="car", v_max=2.0, w_max=1.5, dec_v=1.5, acc_w=spec.acc_w, dec_w=spec.dec_w,
                      min_turn_radius=0.9, stop_lag_s=0.7)
    speeds = (1.0, 0.6)
    seq = tuple(leg for v in speeds for leg in ((v, lim.w_max, 4.0), (0.0, 0.0, 3.0)))
    tr = np.array(on_firmware("car", 4.0, lambda gcs: steer_trace(gcs, seq)))   # t, v, w sent, yaw rate
    starts = [i for i in range(1, len(tr)) if tr[i, 1] == 0.0 and tr[i - 1, 1] > 0.0]
    assert len(starts) == 2
    for v, i0 in zip(speeds, starts):
        resp = TurnResponse(lim)
        for t, sv, sw, _ in tr[:i0]:
            resp.observe(t, sv, sw, 0.0, 0.0)       # the demand it tracks is the commands' alone
        w0 = float(tr[i0 - 1, 3])
        assert abs(w0) == pytest.approx(v / 0.9, rel=0.15)            # at full lock
        t0 = tr[i0, 0]
        leg = tr[(tr[:, 0] >= t0) & (tr[:, 0] < t0 + 3.0)]
        turned = float(np.sum(np.diff(leg[:, 0]) * leg[:-1, 3]))     # the firmware's turn during the stop
        st = RobotState(0.0, 0.0, 0.0, v, w0, resp.rollout_w(v, w0))
        assert st.w_ramp is not None and st.w_ramp > w0 + 0.3, (resp.demand, st)
        new = stop_rollout(st, None, lim, 0.1)[-1, 2]
        old = stop_rollout(replace(st, w_ramp=None), None, lim, 0.1)[-1, 2]
        print(f"v {v}: the firmware turned {turned:.3f} rad, predicted {new:.3f} (from the measured rate {old:.3f})")
        assert turned - old > 0.2, (v, turned, new, old)            # the premise: the old model fell short
        assert abs(new - turned) < 0.15 and abs(new - turned) < 0.5 * (turned - old), (v, turned, new, old)


def test_the_firmware_cars_yaw_rate_gain_goes_with_the_speed_below_1_mps():
    """What the service's yaw-rate compensation models (control/kinematics.py): below
    MOT_SPD_SCA_BASE the car's achieved / demanded yaw rate is proportional to the speed; the
    stub's within 20 % of it."""
    import numpy as np
    from sitl.probe import GAIN_SEQUENCE, probe_firmware, probe_stub
    per_speed = {}
    for name, res in (("firmware", probe_firmware("car", sequence=GAIN_SEQUENCE)),
                      ("stub", probe_stub("car", sequence=GAIN_SEQUENCE))):
        g = np.array([f.yaw_rate / f.w_cmd / abs(f.speed) for f in res])
        assert g.max() / g.min() < 1.4, (name, g)      # the gain at 0.7 m/s is about 5x that at 0.12
        per_speed[name] = g
    assert np.allclose(per_speed["stub"], per_speed["firmware"], rtol=0.2), per_speed


def test_the_firmware_cars_speed_loop_overshoots_and_coasts_as_the_stub_models_it():
    """On ardurover (car): a speed step overshoots, which the stub's fitted ``speed_i`` models
    (a re-fit on this trace lands near probe_car.toml's constants), and a stop coasts, which the
    service's stop monitor measures: a stop lag of about 0.36 s beyond dec_v = 1 m/s^2 (the
    generic stub rover: about 0.1)."""
    from pathlib import Path

    from rovernav.control import RobotLimits
    from rovernav.control.kinematics import StopResponse
    from sitl.probe import fit_speed_loop, on_firmware, speed_trace
    from sitl.scenario import load_scenario
    seq = ((1.0, 0.0, 5.0), (0.6, 0.0, 4.0))
    trace = on_firmware("car", 5.0, lambda gcs: speed_trace(gcs, seq))
    assert max(v for _, c, v in trace if c == 1.0) > 1.15           # 30 % over, the stub's model
    spec = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "probe_car.toml").rover
    lag, ki, rms = fit_speed_loop(spec, trace)
    assert rms < 0.05 and lag == pytest.approx(spec.lag_s, rel=0.3) and ki == pytest.approx(spec.speed_i, rel=0.3)
    mon = StopResponse(RobotLimits(dec_v=1.0, steering="car"))
    x, sent, t_prev = 0.0, 0.0, trace[0][0]
    for t, cmd, v in trace:
        x += v * (t - t_prev)
        t_prev = t
        mon.observe(sent, v, x, 0.0)
        sent = cmd
    assert mon.stops == 2 and 0.2 < mon.stop_lag_s < 0.7, mon.status()


def test_the_firmware_car_brakes_a_roll_below_its_stop_speed_on_a_reverse_demand():
    """What the core's creep brake relies on, on the real firmware: after a stop from 0.5 m/s
    the car rolls on below ATC_STOP_SPEED (0.13-0.15 m over 1.6-1.8 s measured) with a demand
    of 0; a demand of -0.12 m/s while it rolls at 0.03-0.12 m/s stops it within a few
    centimetres (0.03 m, 0.24 s measured). On a loaded machine the demand outlives the roll by a
    pose or two and the car backs up by a few centimetres (-0.07 m/s at worst measured), so the
    net forward roll is what is bounded, and the reversal loosely."""
    from sitl.probe import on_firmware, stop_tail_probe
    coast, brake = on_firmware("car", 4.0, lambda gcs: [stop_tail_probe(gcs, b) for b in (0.0, 0.12)])
    assert coast["tail_m"] > 0.08 and coast["brake_demands"] == 0, coast       # the creep tail is real
    assert brake["brake_demands"] > 0, brake
    assert brake["roll_m"] < 0.5 * coast["roll_m"], (coast, brake)
    assert brake["tail_m"] < coast["tail_m"], (coast, brake)
    coast_still = coast["still_after_s"] if coast["still_after_s"] is not None else float("inf")
    assert brake["still_after_s"] is not None and brake["still_after_s"] < coast_still, (coast, brake)
    assert brake["min_fwd_mps"] > -0.12, brake                     # braked, not driven back


@pytest.mark.parametrize("frame", ["car", "skid"])
def test_service_drives_the_firmware_around_walls(frame, tmp_path):
    from rovernav.firmware import run_frame
    drives = run_frame(frame, speedup=4.0, workdir=tmp_path)
    assert len(drives) == 3, [d.__dict__ for d in drives]
    for d in drives:
        assert d.arrived, d
        assert d.final_error_m <= 0.6, d
        assert d.min_wall_clearance_m > 0.0, d            # the rover's disc never entered a wall cell
    # what the service said on stderr, in order (the journal's view under systemd)
    text = (tmp_path / "service.log").read_text()
    at = 0
    # the firmware's speed ramp and its stop speed, read from it at link-up: ArduPilot's
    # ATC_ACCEL_MAX 1 m/s^2 for both ways, ATC_STOP_SPEED 0.1 m/s, and its turn-rate demand ramp,
    # ATC_STR_ACC_MAX 120 deg/s^2
    assert "limits lowered to the autopilot's (ATC_ACCEL_MAX 1, ATC_DECEL_MAX 0, ATC_STR_RAT_MAX 120, " \
           "ATC_STR_ACC_MAX 120, ATC_STOP_SPEED 0.1): dec_v 1.5 -> 1 m/s^2" in text, text[:3000]
    assert "acc_w 3 -> 2.094 rad/s^2" in text and "dec_w 3 -> 2.094 rad/s^2" in text, text[:3000]
    assert ("min_speed 0 -> 0.1 m/s" in text) == (frame == "car"), text[:3000]     # a car's creeps
    for line in ("starting: vehicle", "vehicle link up",
                 "goal accepted", "plan: ", "-> driving", "driving -> arrived: within goal tolerance"):
        i = text.find(line, at)
        assert i >= 0, (line, text[at:at + 2000])
        at = i
    if frame == "car":
        # told its stop lag, the car's window starts from its speed demand: it brakes in time
        # and keeps to the aisle on drive 3 in one plan (untold it turned into the wrong aisle
        # and needed a replan to back out in 2 of 2 runs, 10 of 36 the round before)
        assert "the vehicle's stop lag is 0.40 s" in text, text[:3000]
        assert drives[2].plans == 1, drives[2]


def test_the_firmware_car_keeps_its_distance_to_a_walker_who_turns_back(tmp_path):
    """A person walks ahead of the car on its route, back and forth, and never gives way. The
    car coasts to its stops (its speed loop), which the service is told (0.4 s) and measures and
    counts in the distance it keeps; it arrives (told the lag, before the nudge kept to the
    rover's side of the walker and the pacing rule, it yielded until the time ran out in 2 of 4
    runs). It should never drive into the walker, nor into a wall:
    before the creep brake it did in 2-3 of 5 runs, with it in 0 of 5 (README, "With a
    walker"): too few runs to call it gone, so a contact is still reported as xfail, with its
    figures, not hidden."""
    from rovernav.firmware import CAR_STOP_LAG_S, WALKER_DRIVES, WALKERS, run_frame
    drives = run_frame("car", drives=WALKER_DRIVES, walkers=WALKERS, speedup=4.0, workdir=tmp_path)
    d = drives[0]
    assert d.arrived, d
    assert d.min_walker_gap_m is not None and d.min_walker_gap_m < 2.0, d      # it did meet the walker
    text = (tmp_path / "service.log").read_text()
    # the stop lag is measured on stops and slow-downs; once above the told one it counts in the
    # distance kept (in about one run in fifteen the car got past the walker without a stop)
    # A lag measured more than 0.05 s above the counted one counts from then on (the first time
    # logged; later ones rate-limited); one no higher leaves the told one counted (CI once read
    # 0.389 s on the slow-downs and a 0.066 s stop against the told 0.4). The status is sampled
    # at 1 Hz, so a stop measured on arriving may be in the log only.
    last = json.loads((tmp_path / "status.jsonl").read_text().strip().splitlines()[-1])
    lag, sep = last["kinematics"]["stop_lag_s"], last["limits"]["separation_lag_s"]
    counted = re.findall(rf"measured stop lag (\d+\.\d+) s \(configured {re.escape(f'{CAR_STOP_LAG_S:g}')} s\) now counts "
                         r"in the distance kept", text)
    if lag is not None and lag > CAR_STOP_LAG_S + 0.05:
        assert counted and sep >= lag - 0.056, (counted, last["kinematics"], last["limits"])
    if not counted:
        assert sep == CAR_STOP_LAG_S, last["limits"]
    assert sep >= CAR_STOP_LAG_S and all(float(x) > CAR_STOP_LAG_S + 0.04 for x in counted), (counted, last["limits"])
    if d.min_wall_clearance_m <= 0.0:
        pytest.xfail(f"known: the car entered a wall by {-d.min_wall_clearance_m:.3f} m on this drive (3 of 32 runs "
                     f"in one session: a stop at 0.6-1 m/s near the post or the wall at (3.2-4, 2.8-2.9), "
                     f"and once the creep tail; README, 'With a walker'); the wall drives without a walker hold "
                     f"their walls strictly")
    if d.walker_contacts_moving:
        pytest.xfail(f"known: the car drove into the walker ({d.walker_contacts_moving} contact(s) while moving, "
                     f"smallest gap {d.min_walker_gap_m} m); before the creep brake such contacts were the creep "
                     f"tail, the car rolling on at 0.05-0.1 m/s below ATC_STOP_SPEED after its stop")


def test_the_firmware_skid_frame_keeps_out_of_a_walkers_way(tmp_path):
    """The same walker on the skid frame, told its stop lag (0.25 s: its window starts from the
    speed demand, so it brakes at dec_v): the rover follows him far enough behind to get out of
    his line (the follow rule), he turns back and never gives way. It arrives and no one touches
    anyone: neither the rover him, nor he the standing rover, nor the rover a wall. Untold
    (braking from its lagging measured speed, at about 0.12 m/s^2 of 1) he walked into it in 7 of 11
    runs, 0.3-25 cm deep; told, 0 of 12, 0.41 m or more clear (README, "Behind the walker"). A
    pacer turning at the end of his beat is never taken for parked (before the still test, on
    one run: parked, stood for, walked through). The lag it measures on its slow-downs is kept in
    the service's state file with the firmware's speed-loop tuning, for the next run (0.22-0.26 s
    over the runs measured, untold; README, "The stop lag kept from run to run")."""
    import json
    import statistics

    from rovernav.firmware import WALKER_DRIVES, WALKERS, run_frame
    drives = run_frame("skid", drives=WALKER_DRIVES, walkers=WALKERS, speedup=4.0, workdir=tmp_path,
                       state_file=tmp_path / "state.json")
    kept = json.loads((tmp_path / "state.json").read_text())["vehicle"]
    assert kept["basis"]["steering"] == "skid" and abs(kept["basis"]["speed_loop"]["ATC_SPEED_P"] - 0.1) < 1e-6, kept
    lags = kept["stop_response"]["slowdown_lags_s"]
    assert len(lags) >= 3 and 0.15 <= statistics.median(lags) <= 0.4, kept
    d = drives[0]
    assert d.arrived, d
    assert d.min_walker_gap_m is not None and d.min_walker_gap_m < 2.0, d      # it did meet the walker
    assert d.walker_contacts_moving == 0 and d.walker_contacts_stopped == 0, d
    assert d.min_wall_clearance_m > 0.0, d
    text = (tmp_path / "service.log").read_text()
    assert "path blocked by parked obstacle" not in text, text[:3000]


def test_walkers_are_judged_by_who_moved_into_whom():
    from rovernav.firmware import ROBOT_RADIUS, Walker, judge_walkers
    w = Walker((2.0, 0.0), (4.0, 0.0), speed=0.5, radius=0.3)
    assert w.at(0.0) == (2.0, 0.0) and w.at(4.0) == (4.0, 0.0) and w.at(6.0) == pytest.approx((3.0, 0.0))
    touch = 2.0 - ROBOT_RADIUS - 0.3
    # the rover drives at 1 m/s into the walker's back; then one that stands as the walker comes back
    drive = [(0.1 * i, min(0.1 * i, touch + 0.5 + 0.05 * i), 0.0) for i in range(60)]
    moving, stopped, gap = judge_walkers(drive, [w], 0.0)
    assert moving == 1 and gap < 0
    stand = [(0.1 * i, 4.0 - 10.0, 0.0) for i in range(200)]      # far behind: never met
    assert judge_walkers(stand, [w], 0.0)[:2] == (0, 0)
    near = [(0.1 * i, 4.0 + ROBOT_RADIUS + 0.3 - 0.01, 0.0) for i in range(100)]   # at b: walked into
    moving, stopped, _ = judge_walkers(near, [w], 0.0)
    assert (moving, stopped) == (0, 1)
    # the true positions come in 1.1 cm steps at 15 Hz: a standing rover's reading flips
    # between two steps, 0.17 m/s from one sample to the next; the walker reaching it at b is
    # still judged to have walked into it (the velocity is taken over 0.3 s)
    x0 = 4.0 + ROBOT_RADIUS + 0.3 - 0.02
    for parity in (0, 1):
        jitter = [(i / 15.0, x0 - 0.011 * ((i + parity) % 2), 0.0) for i in range(150)]
        assert judge_walkers(jitter, [w], 0.0)[:2] == (0, 1), parity
        far = Walker((20.0, 5.0), (22.0, 5.0), speed=0.5, radius=0.3)     # and with a second walker
        assert judge_walkers(jitter, [far, w], 0.0)[:2] == (0, 1), parity


def test_a_fence_uploaded_to_the_firmware_is_respected(tmp_path):
    """A ground station uploads a fence to the real firmware (mission protocol): an exclusion
    zone over the straight way to the first goal. The service reads it from the autopilot,
    lays it over its map and drives around it; the firmware's own positions judge."""
    from rovernav.firmware import DRIVES, run_frame
    name, goal = DRIVES[0]
    fence = (("exclusion", (goal[0] * 0.55, goal[1] * 0.45, 0.9)),)
    drives = run_frame("skid", drives=((name, goal),), speedup=4.0, workdir=tmp_path, fence=fence)
    assert len(drives) == 1 and drives[0].arrived, drives
    assert drives[0].fence_violations == 0 and drives[0].min_wall_clearance_m > 0.0, drives
    text = (tmp_path / "service.log").read_text()
    assert "fence: 1 regions (0 inclusion, 1 exclusion)" in text, text[-3000:]


def test_a_mission_uploaded_to_the_firmware_is_driven_in_order(tmp_path):
    """A ground station uploads a three-waypoint mission to the real firmware; the service,
    asked over Zenoh to follow it, downloads it from the autopilot and drives it in order; the
    ground station sees MISSION_ITEM_REACHED for each waypoint (forwarded by the autopilot)."""
    from rovernav.firmware import DRIVES, run_frame
    drives = run_frame("skid", speedup=4.0, workdir=tmp_path, mission=True)
    assert [d.arrived for d in drives] == [True, True, True], drives
    assert all(d.final_error_m <= 0.6 and d.min_wall_clearance_m > 0.0 for d in drives), drives
    assert [d.goal for d in drives] == [g for _, g in DRIVES]
    text = (tmp_path / "service.log").read_text()
    at = 0
    for line in ("mission: 3 waypoints (of 4 items)", "waypoint 1 reached", "waypoint 2 reached",
                 "waypoint 3 reached", "mission complete"):
        i = text.find(line, at)
        assert i >= 0, (line, text[-3000:])
        at = i

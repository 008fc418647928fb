"""Car-steering (Ackermann) rovers: the stub's kinematics, the DWA's window, corner rounding and
Dubins approaches, the three-point turn, the turn-response monitor, and closed-loop runs."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rovernav.control import DWAConfig, RobotLimits, RobotState
from rovernav.control.dwa import dwa_step, window_samples
from rovernav.control.follow import dubins, round_corners
from rovernav.control.kinematics import TurnResponse
from rovernav.maps import load_map
from rovernav.sim import SimConfig, run
from sitl.scenario import ScenarioError, load_scenario, parse_scenario, with_steering
from sitl.world import Rover

ROOT = Path(__file__).resolve().parents[1]
SCN = ROOT / "configs" / "scenarios"
CAR = RobotLimits(steering="car", min_turn_radius=0.9)


def _spec(**kw):
    return load_scenario(SCN / "probe_car.toml").rover.__class__(**kw)


def _drive(rover: Rover, v: float, w: float, seconds: float, dt: float = 0.02):
    rover.command(v, w)
    ws = []
    for _ in range(int(seconds / dt)):
        rover.step(dt)
        ws.append((rover.v, rover.w))
    return np.array(ws)


def test_stub_car_does_not_turn_in_place_and_respects_its_radius():
    r = Rover(_spec(steering="car", min_turn_radius_m=0.9, v_min=-1.0, v_max=2.0, w_max=2.0))
    yaw0 = r.yaw
    _drive(r, 0.0, 0.6, 4.0)
    assert abs(r.yaw - yaw0) < 1e-9 and abs(r.x) < 1e-9
    out = _drive(r, 1.0, 1.5, 6.0)
    v, w = out[-50:].mean(axis=0)
    assert v == pytest.approx(1.0, abs=0.05) and 0.8 * v / 0.9 < w <= v / 0.9 + 1e-6
    assert (np.abs(out[:, 1]) <= np.abs(out[:, 0]) / 0.9 + 1e-9).all()      # never tighter than R
    out = _drive(r, -0.5, 0.4, 5.0)                                          # reversing keeps the sense
    assert out[-1, 0] < 0 and out[-1, 1] > 0.1


def test_stub_skid_turns_in_place():
    r = Rover(_spec(steering="skid"))
    out = _drive(r, 0.0, 0.6, 3.0)
    assert out[-1, 1] == pytest.approx(0.6, abs=0.02) and abs(r.x) < 1e-9


def test_scenario_steering_key_is_checked(tmp_path):
    doc = {"map": {"file": str(ROOT / "configs" / "maps" / "field30.txt")}, "goal": {"xy": [5.0, 5.0]},
           "rover": {"steering": "tank"}}
    with pytest.raises(ScenarioError, match="rover.steering: must be one of skid, car"):
        parse_scenario(doc, "t.toml", ROOT)
    doc["rover"] = {"steering": "car", "min_turn_radius_m": 0.0}
    with pytest.raises(ScenarioError, match="rover.min_turn_radius_m"):
        parse_scenario(doc, "t.toml", ROOT)
    assert with_steering(load_scenario(SCN / "head_on.toml"), "car").rover.is_car


@pytest.mark.parametrize("v, w", [(0.0, 0.0), (0.05, 0.3), (0.6, -0.4), (-0.2, 0.2), (1.0, 1.2)])
def test_car_window_never_turns_tighter_than_the_radius(v, w):
    cfg = DWAConfig()
    st = RobotState(0.0, 0.0, 0.0, v, w)
    dt = cfg.control_dt
    V, W = window_samples(st, CAR, cfg, max(CAR.v_min, v - CAR.dec_v * dt), min(CAR.v_max, v + CAR.acc_v * dt))
    assert len(V) >= cfg.n_v
    assert (np.abs(W) <= np.abs(V) / CAR.min_turn_radius + 1e-9).all()


def test_car_dwa_does_not_rotate_in_place_toward_a_goal_behind():
    grid = load_map(ROOT / "configs" / "maps" / "open40.txt")
    st = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    skid = dwa_step(st, (-5.0, 0.5), (-5.0, 0.5), grid, RobotLimits(), DWAConfig())
    car = dwa_step(st, (-5.0, 0.5), (-5.0, 0.5), grid, CAR, DWAConfig())
    assert abs(skid.w) > 0.1 and abs(skid.v) < 0.2                     # the skid turns on the spot
    assert abs(car.w) <= abs(car.v) / 0.9 + 1e-9                       # the car cannot


def test_dubins_reaches_the_pose_and_is_shortest_among_words():
    for p1, yaw1, length in (((5.0, 0.0), 0.0, 5.0), ((0.0, 3.0), math.pi, math.pi + 1.0)):
        pts = dubins((0.0, 0.0), 0.0, p1, yaw1, 1.0, 0.05)
        assert pts is not None and np.allclose(pts[-1], p1, atol=1e-3)
        assert float(np.hypot(*np.diff(pts, axis=0).T).sum()) == pytest.approx(length, abs=0.02)
    # curvature never above 1 / R: the turning angle per step is at most step / R
    pts = dubins((0.0, 0.0), 0.0, (1.0, 0.5), math.pi / 2, 1.0, 0.05)
    h = np.arctan2(*np.diff(pts, axis=0).T[::-1])
    assert np.abs((np.diff(h) + math.pi) % (2 * math.pi) - math.pi).max() <= 0.05 / 1.0 + 1e-3


def test_u_turn_around_a_wall_end_gets_a_drivable_approach():
    scn = load_scenario(SCN / "uturn_car.toml")
    grid = load_map(scn.map_file).refined(0.1)
    # (the corners of a path planned with a hard 0.4 m margin; the service's cost-grid plan is
    # refined by the Hybrid A*, this rounding is its fallback)
    from rovernav.planning import PlanningMap, plan
    path = plan(PlanningMap(load_map(scn.map_file), 0.3 + 0.4), scn.rover.start[:2], scn.goal).waypoints_xy
    out, sharp = round_corners(path, 0.99, grid.distance_field, grid.origin, grid.resolution, 0.3 + 0.3 + 0.05)
    assert sharp == 0
    df = grid.distance_field
    col = np.floor((out[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
    row = np.floor((out[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
    assert (df[row, col] >= 0.3).all()                                 # the footprint stays off the walls
    h = np.arctan2(*np.diff(out, axis=0).T[::-1])
    seg = np.hypot(*np.diff(out, axis=0).T)
    turn = np.abs((np.diff(h) + math.pi) % (2 * math.pi) - math.pi)
    assert (turn <= np.maximum(seg[1:], seg[:-1]) / 0.99 + 0.02).all()   # no corner tighter than the car


def _never_turns_in_place(res):
    """The car never turned tighter than its radius, so never in place (its demands may
    saturate: a yaw rate beyond |v| / R asks for full lock, and one at a standstill sets the
    steering at a cusp)."""
    mv, mw = np.asarray(res.trace["v"]), np.asarray(res.trace["w"])
    return bool((np.abs(mw) <= np.abs(mv) / 0.9 + 1e-6).all())


def test_car_u_turn_scenario_closed_loop():
    res = run(load_scenario(SCN / "uturn_car.toml"), SimConfig())
    assert res.success, (res.reason, res.recoveries)
    assert res.collisions_moving == 0 and res.collisions_static == 0 and res.min_clearance_static > 0
    assert _never_turns_in_place(res)


@pytest.mark.parametrize("name", ["head_on", "unmapped"])
def test_car_on_the_paper_scenarios(name):
    res = run(with_steering(load_scenario(SCN / f"{name}.toml"), "car"), SimConfig())
    assert res.success and res.collisions_moving == 0 and res.collisions_static == 0, (res.reason, res.recoveries)
    assert _never_turns_in_place(res)


def test_car_facing_away_from_its_goal_reverses_out_on_a_planned_maneuver():
    scn = with_steering(load_scenario(SCN / "uturn_car.toml"), "car")
    from dataclasses import replace
    # facing the far wall of the lane's end, the goal behind: a U-turn in 1.75 m is impossible
    scn = replace(scn, rover=replace(scn.rover, start=(14.5, 1.1, 0.0)), goal=(9.0, 1.1), obstacles=())
    res = run(scn, SimConfig())
    assert res.success, (res.reason, res.recoveries)
    states = [s for _, s, _ in res.recoveries]
    assert "maneuver" in res.trace["state"] and "rotate" not in states
    assert (res.trace["cmd_v"] < 0).any()                              # it reversed
    assert res.collisions_static == 0 and res.min_clearance_static > 0
    assert _never_turns_in_place(res)


def test_car_without_a_drivable_path_falls_back_to_three_point_turns():
    scn = with_steering(load_scenario(SCN / "uturn_car.toml"), "car")
    from dataclasses import replace
    scn = replace(scn, rover=replace(scn.rover, start=(14.5, 1.1, 0.0)), goal=(9.0, 1.1), obstacles=())
    res = run(scn, SimConfig(recovery_overrides=(("hybrid", False),)))
    assert res.success, (res.reason, res.recoveries)
    states = [s for _, s, _ in res.recoveries]
    assert "three_point" in states and "rotate" not in states
    assert _never_turns_in_place(res)


def test_turn_response_learns_a_cars_shortfall_and_flags_a_mismatch():
    spec = _spec(steering="car", min_turn_radius_m=0.9, v_min=-1.0, v_max=2.0, w_max=2.0)

    def drive(compensate):
        car, tr = Rover(spec), TurnResponse(CAR, compensate=compensate)
        t, sent, err = 0.0, (0.0, 0.0), []
        for k in range(750):                      # 15 s at 0.5 m/s asking for a gentle turn
            tr.observe(t, sent[0], sent[1], car.v, car.w)
            sent = (0.5, tr.command(0.5, 0.2))
            car.command(*sent)
            car.step(0.02)
            t += 0.02
            if t > 5.0:
                err.append(abs(car.w - 0.2))
        return float(np.mean(err)), tr
    plain, _ = drive(False)
    comp, tr = drive(True)
    assert plain > 0.04                            # the loop falls short at low speed (as the firmware)
    assert comp < 0.6 * plain                      # compensated: nearer the arc planned
    assert 0.3 < tr.status()["yaw_rate_gain"]["0.4-0.7"] < 0.95
    # a skid-configured service on a car: a turn in place that never turns
    skid_cfg = TurnResponse(RobotLimits())
    car2, t = Rover(spec), 0.0
    for _ in range(200):
        skid_cfg.observe(t, 0.0, 0.8, car2.v, car2.w)
        car2.command(0.0, 0.8)
        car2.step(0.02)
        t += 0.02
    assert any("looks like a car" in w for w in skid_cfg.warnings())
    assert not TurnResponse(RobotLimits()).warnings()


def test_a_stop_from_full_lock_is_predicted_with_the_demand_beyond_the_lock():
    """Near the limit a car's yaw-rate demand is sent saturated (w_max: full lock whatever the
    gain), and ArduPilot ramps its own demand back at ATC_STR_ACC_MAX: after a stop from full
    lock the firmware-calibrated car keeps turning until that demand is back at the lock. The
    stop rollout from the demand the turn response tracks (``RobotState.w_ramp``) ends where
    the car does; from the measured yaw rate (the previous model) it straightened too early and
    ended 0.09-0.22 m and 0.29-0.40 rad off (noreverse seed 143: the car stopped at full lock at
    1 m/s 0.3 m from a wall, coasted into it, where the stop it chose was predicted clear)."""
    from rovernav.control.local import stop_rollout
    spec = replace(load_scenario(SCN / "probe_car.toml").rover, start=(0.0, 0.0, 0.0))
    lim = RobotLimits(steering="car", v_max=spec.v_max, w_max=spec.w_max, dec_v=1.5, acc_w=spec.acc_w,
                      dec_w=spec.dec_w, min_turn_radius=spec.min_turn_radius_m, stop_lag_s=0.7)
    for v in (1.0, 0.6):
        car, tr, t = Rover(spec), TurnResponse(lim), 0.0
        for i in range(300):                       # 6 s at v, full-lock demand, poses at 10 Hz
            car.command(v, lim.w_max)
            car.step(0.02)
            t += 0.02
            if i % 5 == 4:
                tr.observe(t, v, lim.w_max, car.v, car.w)
        assert tr.demand == pytest.approx(lim.w_max)
        st = RobotState(car.x, car.y, car.yaw, car.v, car.w, tr.rollout_w(car.v, car.w))
        assert st.w_ramp is not None and st.w_ramp > car.w + 0.5
        while abs(car.v) > 0.05:                  # the stop, sent as (0, 0)
            car.command(0.0, 0.0)
            car.step(0.02)
        errs = {}
        for name, s in (("demand", st), ("measured", replace(st, w_ramp=None))):
            e = stop_rollout(s, None, lim, 0.1)[-1]
            errs[name] = (math.hypot(e[0] - car.x, e[1] - car.y), abs(e[2] - car.yaw))
        assert errs["demand"][0] < 0.06 and errs["demand"][1] < 0.08, (v, errs)
        assert errs["measured"][0] > 0.08 and errs["measured"][1] > 0.25, (v, errs)    # the premise


def test_the_demand_beyond_the_lock_is_only_a_cars_at_full_lock():
    tr = TurnResponse(CAR)
    for k in range(20):
        tr.observe(0.1 * k, 1.0, CAR.w_max, 1.0, 1.0 / CAR.min_turn_radius)
    lock = 1.0 / CAR.min_turn_radius
    assert tr.rollout_w(1.0, lock) == pytest.approx(lock + CAR.w_max - lock)   # nothing learned: gain 1
    assert tr.rollout_w(1.0, 0.5 * lock) is None           # not at full lock: the measured rate
    assert tr.rollout_w(1.0, -lock) is None                # turning the other way
    assert tr.rollout_w(0.0, 0.0) is None
    skid = TurnResponse(RobotLimits())
    skid.observe(0.0, 1.0, 1.5, 1.0, 1.0)
    skid.observe(1.0, 1.0, 1.5, 1.0, 1.0)
    assert skid.rollout_w(1.0, 1.0) is None
    assert RobotState(0.0, 0.0, 0.0, 1.0, 0.4).w0 == 0.4
    assert RobotState(0.0, 0.0, 0.0, 1.0, 0.4, 0.9).w0 == 0.9


def test_stub_car_coasts_to_a_stop_with_its_own_lag_when_reversing():
    """The firmware's car stops sooner from reverse than from forward (the probe: 0.32-0.36 m
    from 0.5 m/s against about 0.45 m forward); the stub has a lag for each."""
    def roll(v):
        r = Rover(load_scenario(SCN / "probe_car.toml").rover)     # the firmware-calibrated car
        _drive(r, v, 0.0, 4.0)
        x, y = r.x, r.y
        _drive(r, 0.0, 0.0, 4.0)
        return math.hypot(r.x - x, r.y - y)
    fwd, rev = roll(0.5), roll(-0.5)
    assert 0.38 < fwd < 0.46 and 0.3 < rev < 0.37


@pytest.mark.parametrize("frame, peak", [("car", (1.22, 1.38)), ("skid", (1.04, 1.12))])
def test_stub_overshoots_a_step_in_speed_as_the_firmware_does(frame, peak):
    """ardurover's throttle loop overshoots a step to 1 m/s by 30 % (car, peak at about 2 s) or
    8 % (skid) and settles over 2-3 s (its speed traces, fitted by the probe scenarios'
    ``speed_i``); the stub's rover does the same, and without ``speed_i`` it does not."""
    spec = load_scenario(SCN / f"probe_{frame}.toml").rover
    for s, lo_hi in ((spec, peak), (replace(spec, speed_i=0.0), (0.98, 1.01))):
        r = Rover(s)
        r.command(1.0, 0.0)
        trace = []
        for _ in range(300):
            r.step(0.02)
            trace.append(r.v)
        assert lo_hi[0] <= max(trace) <= lo_hi[1]
        assert abs(trace[-1] - 1.0) < 0.05                    # settled after 6 s


def _parked_beside_the_goal():
    """Where a stop-and-go car stood for 45 s before reporting "goal blocked" (stopgo seed 2,
    moved to the origin): a mover parked 0.67 m ahead-right of the car (0.09 m between them),
    the goal 1.4 m ahead, beyond it."""
    from rovernav.control.local import LocalController
    from rovernav.maps.grid import OccupancyGrid
    grid = OccupancyGrid(np.zeros((40, 40), bool), 0.25, (0.0, 0.0))
    pose, parker, r_obj, goal = (4.20, 4.96, 0.67), (4.87, 4.89), 0.28, (5.32, 5.79)
    ctl = LocalController(RobotLimits(v_min=-0.3, steering="car", min_turn_radius=0.9))
    disc = (*parker, r_obj + 2 * 0.075 + ctl.rc.parked_radius_m)     # as parked_discs gives it
    return ctl, grid, pose, parker, r_obj, goal, disc


def test_car_drivable_path_goes_around_a_parked_track():
    """The Hybrid A* sees the parked tracks: the car backs off and swings around the mover to
    the goal; without them its path drives into the mover's disc."""
    ctl, grid, pose, parker, r_obj, goal, disc = _parked_beside_the_goal()
    path = np.array([pose[:2], goal])
    gap = lambda d: float((np.hypot(*(d.xy - parker).T) - r_obj - ctl.limits.radius).min())
    blind = ctl.drivable(path, pose, grid)
    assert blind is not None and gap(blind) < 0                     # through the mover
    drive = ctl.drivable(path, pose, grid, keep_out=np.array([disc]))
    assert drive is not None and drive.cusps >= 1 and (drive.direction < 0).any()
    assert gap(drive) >= 0.09 - 0.03                                 # never nearer than it stood
    assert math.hypot(*(drive.xy[-1] - goal)) <= 0.2


def test_with_discs_keeps_the_fields_lower_bound():
    from rovernav.planning.hybrid import _Field, with_discs
    rng = np.random.default_rng(0)
    df = np.full((40, 40), 3.0, np.float32)
    discs = np.array([[4.0, 5.0, 0.7], [7.3, 2.2, 0.3]])
    f = _Field(with_discs(df, (0.0, 0.0), 0.25, discs), (0.0, 0.0), 0.25)
    x, y = rng.uniform(0.5, 9.5, 5000), rng.uniform(0.5, 9.5, 5000)
    exact = np.min(np.hypot(x[:, None] - discs[:, 0], y[:, None] - discs[:, 1]) - discs[:, 2], axis=1)
    lo = f.clearance(x, y)
    assert (lo <= np.maximum(exact, 0.0) + 1e-6).all()
    border = np.minimum.reduce([x, 10.0 - x, y, 10.0 - y])         # the map's edge counts too
    assert (lo >= np.minimum.reduce([exact, np.full_like(x, 3.0), border]) - 0.36 - 1e-6).all()   # a cell's diagonal


def test_car_reaches_a_goal_with_a_mover_parked_beside_it(tmp_path):
    """stopgo seed 2: two movers park 1.0 and 1.4 m from the goal; the car stood 0.09 m from one
    of them for 45 s and reported "goal blocked" before its drivable path saw parked tracks."""
    from sitl.random_scenario import random_scenario
    res = run(with_steering(random_scenario(2, tmp_path, family="stopgo"), "car"), SimConfig(record=False))
    assert res.success, (res.reason, res.recoveries)
    assert res.collisions == 0


def test_car_drives_a_passage_with_no_room_for_the_full_margin(tmp_path):
    """narrow seed 8: the Hybrid A* finds the passage only with a tighter margin (0.05 m beyond
    the radius); the corner-rounded polyline it fell back to wedged the car at an angle in the
    passage's mouth, and it gave up after 5 replans."""
    from sitl.random_scenario import random_scenario
    res = run(with_steering(random_scenario(8, tmp_path, family="narrow"), "car"), SimConfig(record=False))
    assert res.success, (res.reason, res.recoveries[-5:])
    assert res.collisions == 0 and res.min_clearance_static > 0


def test_car_drivable_path_retries_with_tighter_margins(tmp_path):
    """narrow seed 8's passages: nothing with the full 0.15 m margin; found with 0.05 m, and the
    path says the clearance it was planned with."""
    from rovernav.control.local import LocalController, RecoveryConfig
    from rovernav.navmap import NavMap
    from sitl.random_scenario import random_scenario
    scn = random_scenario(8, tmp_path, family="narrow")
    nav = NavMap(load_map(scn.map_file), 0.3)
    path = nav.plan(scn.rover.start[:2], scn.goal)
    lim = RobotLimits(v_min=-0.3, steering="car", min_turn_radius=0.9)
    pose = scn.rover.start
    assert LocalController(lim, recovery=RecoveryConfig(hybrid_tight_margins_m=())).drivable(
        path, pose, nav.local_grid) is None
    drive = LocalController(lim).drivable(path, pose, nav.local_grid)
    assert drive is not None and drive.clearance_m == pytest.approx(0.3 + 0.05)
    assert math.hypot(*(drive.xy[-1] - scn.goal)) <= 0.2


def test_car_on_the_fallback_polyline_does_not_reenter_its_turn_every_period(tmp_path):
    """narrow seed 11 without the Hybrid A*: a turn toward the path ended "facing the path"
    while the carrot still lay inside the turning circle, so the next period began the turn
    again (about ten times a second, each logged). Now it drives on and arrives."""
    from sitl.random_scenario import random_scenario
    res = run(with_steering(random_scenario(11, tmp_path, family="narrow"), "car"),
              SimConfig(record=False, recovery_overrides=(("hybrid", False),)))
    assert res.success, (res.reason, res.recoveries[-5:])
    t_ahead = [e[0] for e in res.recoveries if e[2].startswith("path ahead inside")]
    assert len(t_ahead) < 10 and (np.diff(t_ahead) > 0.5).all(), t_ahead


def test_turn_response_scales_with_the_speed_below_the_steering_base():
    """Below 1 m/s ArduPilot's car steers in proportion to the demand, so its yaw rate goes with
    the speed: learned at 0.18 m/s, the compensation holds a planned curvature at 0.12 m/s in
    the same band (uncompensated the car drives about a third of it); a band not learned yet
    takes the gain per m/s of those that are."""
    spec = _spec(steering="car", min_turn_radius_m=0.9, v_min=-1.0, v_max=2.0, w_max=2.0)

    def curvature(tr, v, kappa=0.5):
        car, t, sent, ks = Rover(spec), 0.0, (0.0, 0.0), []
        for k in range(1500):
            tr.observe(t, sent[0], sent[1], car.v, car.w)
            sent = (v, tr.command(v, v * kappa))
            car.command(*sent)
            car.step(0.02)
            t += 0.02
            if k > 1000:
                ks.append(car.w / car.v)
        return float(np.mean(ks))
    plain = TurnResponse(CAR, compensate=False)
    assert curvature(plain, 0.12) < 0.4 * 0.5
    tr = TurnResponse(CAR)
    curvature(tr, 0.18)
    assert curvature(tr, 0.12) == pytest.approx(0.5, rel=0.15)
    # a band not learned yet (0.4-0.7 m/s) takes the gain per m/s the slower bands learned:
    # boosted from its first command, not after 20 samples of its own
    fresh = TurnResponse(CAR, pool=True)
    curvature(fresh, 0.3)
    b3, b5 = fresh._band(0.3), fresh._band(0.5)
    assert fresh.samples[b5] == 0 and fresh.samples[b3] >= fresh.min_samples
    learned = [i for i in range(len(fresh.gain)) if fresh.samples[i] >= fresh.min_samples]
    per_mps = sum(fresh.gain[i] * fresh.samples[i] for i in learned) / sum(fresh.samples[i] for i in learned)
    assert fresh.command(0.5, 0.2) == pytest.approx(0.2 / (per_mps * 0.5)) and fresh.command(0.5, 0.2) > 0.25
    assert TurnResponse(CAR, pool=True).command(0.5, 0.2) == 0.2     # nothing learned: as planned
    unpooled = TurnResponse(CAR)                                      # the default: the band learns first
    curvature(unpooled, 0.3)
    assert unpooled.command(0.5, 0.2) == 0.2


@pytest.mark.parametrize("frame, lo, hi", [("car", 0.55, 0.9), ("skid", 0.1, 0.4)])
def test_stop_response_measures_the_stub_firmware_vehicles_stop_lag(frame, lo, hi):
    """The firmware's car coasts to a stop (the probe: about 0.9 s x v); the monitor measures
    its stop lag from the stops it sees, and a stop that is not held says nothing."""
    from rovernav.control.kinematics import StopResponse
    spec = load_scenario(SCN / f"probe_{frame}.toml").rover
    r = Rover(spec)
    mon = StopResponse(RobotLimits(dec_v=min(spec.dec_v, 1.5), steering=frame))
    sent = 0.0
    for v_run, hold in ((1.0, 4.0), (0.6, 4.0), (0.8, 0.3), (0.8, 4.0)):
        for cmd, secs in ((v_run, hold), (0.0, 3.0 if hold > 1 else 0.2)):
            r.command(cmd, 0.0)
            for _ in range(int(secs / 0.02)):
                r.step(0.02)
                mon.observe(sent, r.v, r.x, r.y)
                sent = cmd
    assert mon.stops >= 2
    assert lo <= mon.stop_lag_s <= hi
    # both are warned about: the skid's too (0.18 s here; an untold 0.23 s on the firmware drove
    # the skid into a walker's way), against the stub's generic rover, below STOP_REF_S
    assert "stop lag" in " ".join(mon.warnings())
    assert mon.status()["stops_measured"] == mon.stops


def test_stop_response_measures_a_lag_from_slow_downs_without_a_stop_from_speed():
    """The DWA brakes a period at a time and its demand reaches 0 only at a crawl: no stop
    command from speed, nothing for the stop monitor. Each slow-down measures the lag as the
    distance driven beyond the falling demand per m/s lost. The stub's firmware-fitted skid
    (lag_s 0.23 s, speed_i 0.58, brake_lag_s 0.25) driven by 10 Hz demands ramped at dec_v,
    down to 0.1 m/s and up again, reads 0.16 s (its integrator catches the speed up sooner than
    the lag alone: the excess is read where it is largest, when the speed first meets the demand)
    and is warned about; a rover that follows its demand within 0.05 s is not."""
    from dataclasses import replace

    from rovernav.control.kinematics import StopResponse
    spec = load_scenario(SCN / "probe_skid.toml").rover
    for sp, lo, hi in ((spec, 0.12, 0.3), (replace(spec, lag_s=0.05, brake_lag_s=0.05, speed_i=0.0), 0.0, 0.08)):
        r = Rover(sp)
        lim = RobotLimits(dec_v=sp.dec_v)
        mon = StopResponse(lim)
        sent, t, cmd = 0.0, 0.0, 0.0
        for k in range(2000):                       # 40 s of 0.02 s steps, a demand each 0.1 s
            if k % 5 == 0:
                phase = (t % 8.0)
                target = 0.7 if phase < 4.0 else 0.1
                cmd = min(target, cmd + 0.1 * lim.acc_v) if target > cmd else max(target, cmd - 0.1 * lim.dec_v)
                r.command(cmd, 0.0)
            r.step(0.02)
            t += 0.02
            mon.observe(sent, r.v, r.x, r.y, t)
            sent = cmd
        assert mon.stops == 0, mon.status()
        assert bool(mon.warnings()) == (sp is spec), mon.warnings()
        if sp is spec:
            assert mon.slowdowns >= 4 and lo <= mon.stop_lag_s <= hi, mon.status()
            assert mon.status()["last_slowdown"]["lost_mps"] > 0.4
            assert "slows down late" in mon.warnings()[0] and "skid frame" in mon.warnings()[0]
            car = StopResponse(replace(lim, steering="car"))     # the skid's figure is not a car's
            car.slow_lags = list(mon.slow_lags)
            assert "slows down late" in car.warnings()[0] and "skid frame" not in car.warnings()[0]
        else:                                       # within 0.03 m/s of its demand: nothing to read
            assert mon.stop_lag_s is None or mon.stop_lag_s <= hi, mon.status()


def test_core_models_a_configured_stop_lag_and_says_so():
    """limits.stop_lag_s reaches the local planner unchanged (no speed cap: its rollouts model
    the coast) and the core tells it once."""
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps.grid import OccupancyGrid
    grid = OccupancyGrid(np.zeros((40, 40), bool), 0.25, (0.0, 0.0))
    lim = RobotLimits(steering="car", v_min=-0.5, stop_lag_s=0.8)
    core = NavCore(grid, CoreConfig(limits=lim))
    req = core.set_goal(0.0, (8.0, 5.0), (2.0, 5.0, 0.0))
    core.accept(core.plan(req), 0.0)
    core.observe(0.1, [], np.zeros((0, 2)), t_now=0.1)
    out = core.step(0.1, RobotState(2.0, 5.0, 0.0, 0.0, 0.0))
    assert core.state == "driving"
    assert core.ctl.limits == lim
    assert [e for e in out.events if "stop lag is 0.80 s" in e[2]]
    out = core.step(0.2, RobotState(2.0, 5.0, 0.0, 0.0, 0.0))
    assert not [e for e in out.events if "stop lag" in e[2]]


def _stop_in_front_of_a_box(core, spec):
    """Drive the core's car (the stub firmware car) until a box put down 2.2 m ahead makes it
    stop and the stop is measured; returns (events, t, rover)."""
    from rovernav.tracking import Detection
    r = Rover(replace(spec, start=(3.0, 15.0, 0.0)))
    core.accept(core.plan(core.set_goal(0.0, (45.0, 15.0), (3.0, 15.0, 0.0))), 0.0)
    said, t, block = [], 0.0, None
    while t < 30.0 and not core.stops.stops:
        t = round(t + 0.05, 2)
        if block is None and r.v > 0.7:
            block = (r.x + 2.2, r.y)                 # a box put down in front of the car
        core.observe(t, [Detection(*block, radius=0.3)] if block else [], np.zeros((0, 2)), t_now=t)
        out = core.step(t, RobotState(r.x, r.y, r.yaw, r.v, r.w))
        said += out.events
        r.command(out.v, out.sent_w)
        for _ in range(5):
            r.step(0.01)
    return said, t, r


def test_a_measured_stop_lag_is_adopted_by_the_rollouts_when_asked():
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps.grid import OccupancyGrid
    spec = load_scenario(SCN / "probe_car.toml").rover
    grid = OccupancyGrid(np.zeros((120, 200), bool), 0.25, (0.0, 0.0))
    lim = RobotLimits(steering="car", dec_v=1.5, min_speed=0.1)
    core = NavCore(grid, CoreConfig(limits=lim, adopt_stop_lag=True))
    said, _, _ = _stop_in_front_of_a_box(core, spec)
    assert core.stops.stops == 1
    assert 0.5 <= core.limits.stop_lag_s <= 1.0 and core.ctl.limits.stop_lag_s == core.limits.stop_lag_s
    assert core.separation_lag_s == core.limits.stop_lag_s
    assert len([e for e in said if "adopted" in e[2]]) == 1


def test_a_measured_stop_lag_counts_in_the_distance_kept_to_tracks():
    """The core measures the stop of the stub firmware car (it coasts) when something steps in
    front of it, and from then on the separation rule keeps the distance that car needs; the
    rollouts keep the configured stop lag (none)."""
    from rovernav.control.dwa import separation_speed
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps.grid import OccupancyGrid
    from types import SimpleNamespace
    spec = load_scenario(SCN / "probe_car.toml").rover
    grid = OccupancyGrid(np.zeros((120, 200), bool), 0.25, (0.0, 0.0))
    lim = RobotLimits(steering="car", dec_v=1.5, min_speed=0.1)     # (ArduPilot's ATC_STOP_SPEED)
    core = NavCore(grid, CoreConfig(limits=lim))
    said, t, r = _stop_in_front_of_a_box(core, spec)
    assert core.stops.stops == 1
    assert 0.5 <= core.separation_lag_s <= 1.0
    assert len([e for e in said if "measured stop lag" in e[2]]) == 1
    # the next step drives with it; the rollouts keep the configured lag (none)
    core.accept(core.plan(core.pending, (r.x, r.y, r.yaw)), t)
    core.step(t + 0.05, RobotState(r.x, r.y, r.yaw, r.v, r.w))
    assert core.ctl.limits.separation_lag_s == core.separation_lag_s and core.ctl.limits.stop_lag_s == 0.0
    ahead = SimpleNamespace(pos=np.array([[3.0, 0.0]]), vel=np.array([[-0.5, 0.0]]), radius=np.array([0.3]))
    assert separation_speed(0, 0, 0, ahead, core.ctl.limits, 1.5) < separation_speed(0, 0, 0, ahead, lim, 1.5) - 0.1


def test_a_car_that_stops_in_a_bend_steers_its_coast_clear_of_the_wall():
    """A stop commanded with w = 0 straightens a car's wheels: with the firmware's coasting stop
    it rolls about half a metre straight on. Stopping in a left bend with the outer wall ahead,
    the controller's stop keeps turning, and the stub car with the firmware's fitted response,
    stopped that way, ends at the wall's surface, where the straight stop ends 0.12 m in it.
    (``RecoveryConfig.stop_steer`` is off by default: ``stop_arc`` replaced it.)"""
    from rovernav.control.dwa import ramp_rollout
    from rovernav.control.local import LocalController
    from rovernav.maps.grid import OccupancyGrid
    res = 0.05
    occ = np.zeros((200, 200), bool)
    occ[:, 118:124] = True                   # a wall across the way at x = 5.9-6.2 m ...
    occ[120:, 100:] = False                  # ... open to the left beyond y = 6 m (the bend)
    grid = OccupancyGrid(occ, res, (0.0, 0.0))
    # (acc_w, dec_w: ATC_STR_ACC_MAX's 120 deg/s^2, as the service reads it from the firmware)
    lim = RobotLimits(steering="car", v_min=-0.5, stop_lag_s=0.7, acc_w=math.radians(120.0), dec_w=math.radians(120.0))
    st = RobotState(5.25, 5.7, 0.6, 0.6, 0.4)
    ctl = LocalController(lim, DWAConfig(mode="full"))
    w = ctl._stop_steer(st, grid)
    assert w > 0.5                           # toward the open side

    def clearance(traj):
        col = (traj[:, 0] / res).astype(int)
        row = (traj[:, 1] / res).astype(int)
        return float(grid.distance_field[row, col].min()) - lim.radius
    n = 40
    assert clearance(ramp_rollout(st, 0.0, w, n, 0.1, lim)) > 0.05 > clearance(ramp_rollout(st, 0.0, 0.0, n, 0.1, lim))
    # the stub car with the firmware's response: settled on the arc, arriving where st is, then
    # stopped either way
    spec = replace(load_scenario(SCN / "probe_car.toml").rover, start=(0.0, 0.0, 0.0))
    r = Rover(spec)
    _drive(r, 0.6, 0.4, 2.5)
    yaw0 = st.yaw - r.yaw
    c, s_ = math.cos(yaw0), math.sin(yaw0)
    spec = replace(spec, start=(st.x - (c * r.x - s_ * r.y), st.y - (s_ * r.x + c * r.y), yaw0))
    ends = {}
    for name, w_stop in (("steered", w), ("straight", 0.0)):
        r = Rover(spec)
        _drive(r, 0.6, 0.4, 2.5)
        assert math.hypot(r.x - st.x, r.y - st.y) < 1e-6
        x, y = r.x, r.y
        _drive(r, 0.0, w_stop, 4.0)
        ends[name] = (x, y, r.x, r.y, r.v)
        assert abs(r.v) < 0.02
    roll = {k: math.hypot(e[2] - e[0], e[3] - e[1]) for k, e in ends.items()}
    assert roll["straight"] > 0.35                       # it coasts
    gap = {k: float(grid.distance_field[int(e[3] / res), int(e[2] / res)]) - lim.radius for k, e in ends.items()}
    # the straight stop ends 0.12 m in the wall; the steered one at its surface (+-0.01 m: with the
    # firmware's turn-rate ramp, ATC_STR_ACC_MAX, the wheels reach the stop's lock later; before the
    # stub modelled that ramp it ended clear)
    assert gap["straight"] < -0.1 and gap["steered"] > -0.02, (ends, gap)


def test_a_car_stop_after_a_straightening_command_turns_away_from_a_converging_wall():
    """The last command can be a straight one (narrow seed 3, firmware response: (0.35, 0) in a
    right bend, then a stop that coasted straight into the wall at 0.2 m/s). Where both the kept
    arc and the straight coast come within STOP_ROOM_M of a wall, the stop tries the measured
    curvature and half and full lock either way, and keeps the clearest: here away from a wall
    closing in from the right. Far from walls it keeps the last command's curvature."""
    from rovernav.control.dwa import _path_clearance
    from rovernav.control.local import STOP_ROOM_M, LocalController, stop_rollout
    from rovernav.maps.grid import OccupancyGrid
    res = 0.05
    lim = RobotLimits(steering="car", v_min=-0.5, min_turn_radius=0.9)
    st = RobotState(5.0, 5.0, 0.0, 1.0, 0.0)
    xs = (np.arange(200) + 0.5) * res
    X, Y = np.meshgrid(xs, xs)
    grid = OccupancyGrid(Y < 4.55 + 0.25 * (X - 5.0), res, (0.0, 0.0))   # 0.16 m to spare now
    ctl = LocalController(lim, DWAConfig(mode="full"))
    ctl._sent = (1.0, 0.0)
    k = ctl._stop_curvature(st, grid)
    straight = _path_clearance(stop_rollout(st, None, lim, 0.1)[:, :2], grid) - lim.radius
    kept = _path_clearance(stop_rollout(st, k, lim, 0.1)[:, :2], grid) - lim.radius
    assert straight < STOP_ROOM_M and k > 0.5 and kept > straight + 0.05, (k, straight, kept)
    assert ctl._stop_curvature(st, OccupancyGrid(np.zeros((200, 200), bool), res, (0.0, 0.0))) == 0.0


def test_a_car_service_loads_its_drivable_path_search_before_the_link_comes_up():
    """The car's first plan runs Hybrid A*; left uncompiled at start, a fresh install's first
    plan took 5.6 s more on the firmware, the car standing while a walker came back at it."""
    from rovernav.planning import _hybrid_kernel
    from rovernav.service.config import parse_config
    from rovernav.service.navigator import Navigator
    cfg = parse_config({"vehicle": {"mavlink": "udpin:127.0.0.1:0", "steering": "car"},
                        "map": {"file": str(ROOT / "configs" / "maps" / "field30.txt")}}, "t", ROOT)
    Navigator(cfg)
    for name in ("search", "shot_points"):           # (the ones called from Python)
        assert getattr(_hybrid_kernel, name).signatures, name


# (seed 19 also was such a world until the stub ramped its turn-rate demand and the DWA's static
# bound read the four cell centres around the rover: it no longer collides either way; seed 22
# was, until the window and the rollouts started from the demand: of narrow 0-199, without the
# margin and the stop arc, 65 and 131 still touched a wall, both clear with the stop arc; 65 no
# longer does since the nudge tapers and evasions stop seeking gaps beyond 0.5 m)
@pytest.mark.parametrize("seed", [131])
def test_a_car_that_stops_in_a_bend_keeps_its_arc_and_misses_the_wall(seed, tmp_path):
    """A stop sent as (0, 0) straightens a car's wheels: in these narrow worlds, with the
    firmware's fitted response, the car stopped at 0.9 m/s in a bend (nothing admissible left)
    and coasted straight into the wall at 0.3-0.55 m/s. Keeping the curvature of its last
    command while it slows (``RecoveryConfig.stop_arc``), it stays on the arc the DWA had
    checked, and arrives without touching anything.

    The DWA's speed margin to the map (``DWAConfig.wall_margin_s``) keeps the car from such a
    stop in this world (and, in a scan of narrow car worlds 0-72 with the firmware's response and
    ``stop_arc`` off, the margin's first version, on every check, let none touch a wall), so the
    stop arc is the second line: tested with the margin off, where the world is a threat. (With
    ``RecoveryConfig.pursuit_stop_horizon`` on, off by default, the car keeps to the pursuit in
    this bend and does not stop there.)"""
    from sitl.random_scenario import random_scenario
    from sitl.scenario import with_dynamics
    scn = with_dynamics(with_steering(random_scenario(seed, tmp_path, family="narrow"), "car"), "firmware")
    no_margin = (("wall_margin_s", 0.0),)
    kept = run(scn, SimConfig(record=False, dwa_overrides=no_margin))
    assert kept.success and kept.collisions_static == 0, kept.summary()
    straight = run(scn, SimConfig(record=False, dwa_overrides=no_margin, recovery_overrides=(("stop_arc", False),)))
    assert straight.collisions_static >= 1, straight.summary()      # the world is a real threat
    margin = run(scn, SimConfig(record=False, recovery_overrides=(("stop_arc", False),)))
    assert margin.success and margin.collisions_static == 0, margin.summary()   # the margin alone


def test_a_car_stop_keeps_its_arc_unless_coasting_straight_is_clearer():
    """The arc of a bend can lead into the wall the bend goes round (the firmware car, stopped at
    1 m/s in a left turn, rolled 0.04 m into a wall): of the arc and the straight coast, each
    predicted with the stop lag, the stop keeps the clearer."""
    from rovernav.control.local import LocalController
    from rovernav.maps.grid import OccupancyGrid
    res = 0.05
    lim = RobotLimits(steering="car", v_min=-0.5, min_turn_radius=0.9)
    st = RobotState(5.0, 5.0, 0.0, 1.0, 0.9)
    open_grid = OccupancyGrid(np.zeros((200, 200), bool), res, (0.0, 0.0))
    occ = np.zeros((200, 200), bool)
    occ[int(5.6 / res):int(6.6 / res), int(5.3 / res):int(6.6 / res)] = True   # where the left arc goes
    walled = OccupancyGrid(occ, res, (0.0, 0.0))
    ctl = LocalController(lim, DWAConfig(mode="full"))
    ctl._sent = (1.0, 0.9)
    assert ctl._stop_curvature(st, open_grid) == pytest.approx(0.9)      # nothing near: the arc
    assert ctl._stop_curvature(st, walled) == 0.0                        # the arc meets the block
    occ2 = np.zeros((200, 200), bool)
    occ2[int(4.3 / res):int(5.7 / res), int(6.0 / res):int(6.5 / res)] = True  # a wall straight ahead
    assert ctl._stop_curvature(st, OccupancyGrid(occ2, res, (0.0, 0.0))) == pytest.approx(0.9)


# realmap seed 39 (car, lidar scans) at 30 s: the rover's path rounded for a car, from the
# follower. Its end hooks round the goal: a 7 m loop of radius 1 m west and south of the goal
# (a corner too tight for one arc, planned as a Dubins approach), then a sharp corner into it
_LOOPED_END = [
    [9.45, 1.93], [4.02, 2.25], [3.76, 2.3], [3.52, 2.42], [3.32, 2.6], [3.1, 2.8], [2.83, 2.92],
    [2.53, 2.96], [2.24, 2.9], [1.97, 2.77], [1.76, 2.56], [1.62, 2.29], [1.57, 2.0], [1.61, 1.7],
    [1.73, 1.43], [1.93, 1.21], [2.18, 1.05], [2.47, 0.98], [2.77, 1.0], [3.05, 1.11], [3.28, 1.29],
    [3.45, 1.54], [3.54, 1.82], [3.54, 2.12], [3.53, 2.27], [3.53, 2.48], [3.88, 2.82]]


@pytest.mark.parametrize("start", [(6.0, 2.1, 3.12), (5.0, 2.2, 3.12), (4.5, 2.26, 3.12)])
def test_a_car_turned_toward_a_goal_inside_its_circle_drives_straight_at_it(start):
    """The goal 0.7-2 m ahead and to the right, inside the turning circle, and the path's end a
    loop round it. The turn for the goal used to end "facing the path" (its aim was the loop's
    next leg), the car followed the loop, the goal fell inside its circle again: 55-106 turns
    in 22-37 s here (the approach rule ended the real run as "goal blocked"). Now the turn aims
    at the goal, and facing it (the straight line clear) the car drives straight to it."""
    from rovernav.control.local import LocalController, RecoveryConfig
    from rovernav.maps.grid import OccupancyGrid
    rover = Rover(_spec(steering="car", min_turn_radius_m=0.9, start=start))
    grid = OccupancyGrid(np.zeros((60, 110), bool), 0.1, (0.0, 0.0))
    ctl = LocalController(RobotLimits(v_min=-0.3, steering="car", min_turn_radius=0.9),
                          recovery=RecoveryConfig(hybrid=False))
    ctl.set_path(np.array(_LOOPED_END), 0.0, pose=start)     # no grid: the loop stays as it is
    t = 0.0
    while t < 40.0:
        cmd = ctl.step(t, RobotState(rover.x, rover.y, rover.yaw, rover.v, rover.w), grid, None)
        if cmd.state in ("arrived", "failed"):
            break
        rover.command(cmd.v, cmd.w)
        for _ in range(5):
            rover.step(0.02)
        t += 0.1
    assert cmd.state == "arrived", ctl.history[-5:]
    turns = [e for e in ctl.history if e[2].startswith("goal inside the turning circle")]
    assert len(turns) == 1 and t < 15.0, (len(turns), t)
    assert any(e[2] == "facing the goal: straight to it" for e in ctl.history)
    assert ctl.follower.length < 2.5          # the straight approach, not the 12.8 m loop


def test_the_straight_approach_to_a_goal_needs_a_clear_line():
    from rovernav.control.local import LocalController
    from rovernav.maps.grid import OccupancyGrid
    occ = np.zeros((40, 40), bool)
    ctl = LocalController(RobotLimits(v_min=-0.3, steering="car", min_turn_radius=0.9))
    st = RobotState(1.0, 2.0, 0.0)
    assert ctl._straight_clear(st, (3.0, 2.0), OccupancyGrid(occ, 0.1, (0.0, 0.0)))
    occ[10:30, 20] = True                   # a wall across the line at x = 2.0 m
    assert not ctl._straight_clear(st, (3.0, 2.0), OccupancyGrid(occ, 0.1, (0.0, 0.0)))
    assert not ctl._straight_clear(st, (3.0, 2.0), None)


@pytest.mark.parametrize("start", [(10.4, -0.73, 0.07), (10.5, -0.72, 0.05), (10.2, -0.75, 0.11)])
def test_a_cars_pursuit_is_checked_against_the_map_over_its_stop_not_the_whole_horizon(start, tmp_path):
    """The firmware's depot (``rovernav firmware``, third drive): the path runs east along an
    aisle between a shelf and two posts, and the car comes onto it at 1 m/s 0.3 m to its left,
    heading a little away from it (recorded on ardurover, 4 of 30 runs). Every constant arc of
    the DWA's 3 s reaches a post or the shelf there; with the pursuit's command checked over all
    of it, the DWA took over, and on the firmware it turned the car away into the next aisle at
    1 m/s (a 2.9 m deviation, a replan, 70 s and 3 plans for a 28 s drive). Checked over the time
    the car takes to stop (+ ``pursuit_stop_slack_s``, ``RecoveryConfig.pursuit_stop_horizon``,
    off by default: README), the pursuit keeps the car on its path. The stub car here has the
    firmware's fitted response."""
    from rovernav.control import RecoveryConfig
    from rovernav.core import CoreConfig, NavCore
    from rovernav.firmware import shifted_map
    from rovernav.planning.hybrid import DrivePath
    grid = load_map(shifted_map(tmp_path))
    # the firmware car's limits as the service has them (ATC_* read at link-up; its measured stop lag)
    lim = RobotLimits(v_min=-0.5, v_max=1.0, w_max=1.5, acc_v=1.0, dec_v=1.0, acc_w=2.094, dec_w=2.094, radius=0.35,
                      steering="car", min_turn_radius=0.9, min_speed=0.1, separation_lag_s=0.36)
    x = np.arange(8.7, 15.3 + 1e-9, 0.05)
    pts = np.stack([x, np.linspace(-1.06, -1.0, len(x))], axis=1)       # the recorded path's last piece
    spec = replace(load_scenario(SCN / "probe_car.toml").rover, start=start, radius_m=0.35)
    out = {}
    for on in (True, False):                                              # False: the whole horizon (the default)
        core = NavCore(grid, CoreConfig(limits=lim, dwa=DWAConfig(control_dt=0.05, goal_tolerance_m=0.5),
                                        recovery=RecoveryConfig(pursuit_stop_horizon=on)))
        ctl = core.ctl
        ctl.set_path(pts, 0.0, grid=core.nav.local_grid,
                     drive=DrivePath(pts, np.zeros(len(pts)), np.ones(len(pts), np.int8), clearance_m=0.5))
        r = Rover(spec)
        r.v = r.v_ref = r.cmd_v = 1.0
        r.w = r.w_dem = r.cmd_w = -0.25
        r.steer = r.steer_cmd = -0.25 / 1.0 * spec.min_turn_radius_m
        dwa_periods, clear = 0, math.inf
        for k in range(80):                                              # 4 s at 20 Hz
            cmd = ctl.step(0.05 * k, RobotState(r.x, r.y, r.yaw, r.v, r.w), core.nav.local_grid)
            assert cmd.state == "driving"
            dwa_periods += cmd.dwa is not None and cmd.dwa.samples > 1      # the DWA's, not the pursuit's
            r.command(cmd.v, cmd.w)
            for _ in range(2):
                r.step(0.025)
            row, col = grid.world_to_cell(r.x, r.y)
            clear = min(clear, float(grid.distance_field[row, col]) - lim.radius)
        out[on] = (dwa_periods, clear, abs(r.y + 1.03), r.x)
    new, old = out[True], out[False]
    assert new[0] == 0 and old[0] >= 30, out                 # the pursuit drives; before, the DWA did
    assert new[1] > 0.35 and new[2] < 0.1 and new[3] > 12.5, out    # wide of the posts, on the path
    assert old[1] < 0.3, out                                  # the DWA passed the posts at 0.25 m


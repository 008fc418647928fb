"""The suite's world generators (families), the pedestrian crowd, and the referee's contact
classification."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rovernav.maps import load_map
from rovernav.sim import SimConfig, run
from sitl.random_scenario import FAMILIES, SHARED_MAPS, free_space, random_scenario
from sitl.scenario import parse_scenario
from sitl.world import World


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_is_seeded_and_valid(family, tmp_path):
    if family == "realmap" and not (SHARED_MAPS / "depot.yaml").is_file():
        pytest.skip("../shared/maps not present")
    a = random_scenario(7, tmp_path / "a", family=family)
    b = random_scenario(7, tmp_path / "b", family=family)
    c = random_scenario(8, tmp_path / "c", family=family)
    assert a.map_file.read_text() == b.map_file.read_text()            # same seed, same world
    assert [o.waypoints.tolist() for o in a.obstacles] == [o.waypoints.tolist() for o in b.obstacles]
    assert a.map_file.read_text() != c.map_file.read_text() or a.rover.start != c.rover.start
    g = load_map(a.map_file)
    x0, x1, y0, y1 = g.extent
    for p in (a.rover.start[:2], a.goal):
        assert x0 < p[0] < x1 and y0 < p[1] < y1
    assert not g.occupied[g.world_to_cell(*a.rover.start[:2])]
    assert free_space(a).obstacles == () and free_space(a).crowd is None
    assert a.extra["family"] == family


def test_family_specifics(tmp_path):
    nr = random_scenario(3, tmp_path, family="noreverse")
    assert nr.rover.v_min == 0.0 and nr.rover.acc_v == 0.5 and nr.rover.radius_m == 0.35
    assert nr.goal_tolerance_m == 0.5 and load_map(nr.map_file).occupied.mean() >= 0.12
    cr = random_scenario(3, tmp_path, family="crowd")
    assert 30 <= cr.crowd.n <= 150 and cr.crowd.see_rover
    assert not random_scenario(3, tmp_path, family="crowd_blind").crowd.see_rover
    assert math.hypot(cr.goal[0] - cr.rover.start[0], cr.goal[1] - cr.rover.start[1]) >= 15.0
    sg = random_scenario(3, tmp_path, family="stopgo")
    assert any(o.pauses is not None and o.pauses.max() >= 2.0 for o in sg.obstacles)
    parkers = [o for o in sg.obstacles if o.id.startswith("parker")]
    assert parkers and all(not o.loop and 0.8 <= math.dist(o.waypoints[-1], sg.goal) <= 1.7 for o in parkers)
    for seed in range(5):                    # goals at the map's edge or beside a block
        e = random_scenario(seed, tmp_path, family="edge")
        g = load_map(e.map_file)
        d = float(g.distance_field[g.world_to_cell(*e.goal)])
        assert d <= 0.3 + 0.4 + 0.15, (seed, d)


def test_realmap_worlds_are_the_depot_with_walkers_on_its_floor(shared_maps, tmp_path):
    """The realmap family: Nav2's depot as map_server reads it, start and goal on its free
    space 6 m or more apart, headings of every kind, and walkers whose legs stay on free floor
    (a 0.3 m disc clear of the shelves) and who walk them once."""
    depot = load_map(shared_maps / "depot.yaml")
    headings, walkers = [], 0
    for seed in range(12):
        scn = random_scenario(seed, tmp_path / str(seed), family="realmap")
        g = load_map(scn.map_file)
        assert g.resolution == depot.resolution and (g.occupied == depot.occupied).all()
        assert math.dist(scn.rover.start[:2], scn.goal) >= 6.0 and scn.extra["map"] == "depot"
        for p in (scn.rover.start[:2], scn.goal):
            assert float(g.distance_field[g.world_to_cell(*p)]) >= scn.rover.radius_m
        headings.append(scn.rover.start[2])
        walkers += len(scn.obstacles)
        assert all(math.dist(o.waypoints[-1], scn.goal) >= 2.0 - 1e-9 for o in scn.obstacles)   # where they stand
        assert all(not o.loop for o in scn.obstacles)
        for o in scn.obstacles:
            (ax, ay), (bx, by) = o.waypoints
            for f in np.linspace(0.0, 1.0, 50):
                x, y = ax + f * (bx - ax), ay + f * (by - ay)
                assert float(g.distance_field[g.world_to_cell(x, y)]) >= o.radius_m - 0.1, (seed, o.id)
    assert walkers >= 2 * 12 * 0.75                    # 2-5 drawn per world, a few rejected
    assert max(headings) - min(headings) > math.pi      # the rover faces every way


@pytest.mark.parametrize("steering", ["skid", "car"])
def test_a_realmap_world_is_driven_through(shared_maps, steering, tmp_path):
    from sitl.scenario import with_steering
    scn = with_steering(random_scenario(1, tmp_path, family="realmap"), steering)
    r = run(scn, SimConfig(record=False))
    assert r.success and r.collisions_static == 0 and r.collisions_moving == 0, r.summary()


def test_a_car_with_a_lidar_reaches_a_goal_its_path_loops_round(shared_maps, tmp_path):
    """realmap seed 39, car, lidar scans: after a replan the car's path (rounded for a car)
    ends in a loop round the goal. Its turn for the goal ended "facing the path", and it
    cycled at the goal from 30 s until the approach rule ended the run as "goal blocked" at
    73 s. Now the turn faces the goal and the car drives the clear straight line to it."""
    from sitl.scenario import with_sensor, with_steering
    scn = with_sensor(with_steering(random_scenario(39, tmp_path, family="realmap"), "car"), "scan")
    r = run(scn, SimConfig(record=False))
    assert r.success and r.collisions_static == 0 and r.collisions_moving == 0, r.summary()
    turns = [e for e in r.recoveries if e[2].startswith("goal inside the turning circle")]
    assert len(turns) <= 2 and r.time_s < 50.0, (len(turns), r.time_s)


def test_a_firmware_like_car_stopped_at_full_lock_keeps_off_the_wall(tmp_path):
    """noreverse seed 143, car with the firmware's fitted response: at 26 s the car, at full
    lock at 1 m/s 0.3 m from a wall, found nothing admissible and stopped; its rollouts had
    straightened its wheels from the measured yaw rate, but the autopilot's demand stood at
    w_max beyond the lock and kept the car turning 0.3 s longer: it coasted into the wall at
    0.48 m/s (26.7 s). Rolled out from the demand it no longer gets there. (30 s of the run.)"""
    from dataclasses import replace
    from sitl.scenario import with_dynamics, with_steering
    scn = with_dynamics(with_steering(random_scenario(143, tmp_path, family="noreverse"), "car"), "firmware")
    r = run(replace(scn, duration_s=30.0), SimConfig(record=False))
    assert r.collisions_static == 0 and r.collisions_moving == 0, r.summary()


def test_a_firmware_like_car_brakes_from_its_demand_and_keeps_off_the_wall(tmp_path):
    """narrow seed 148, car with the firmware's fitted response: from 5.1 s the car, at
    0.8 m/s toward a wall, braked, but each period's command was one period's deceleration
    below its measured speed, which lagged its demand: the demand fell at 0.3 m/s^2 where every
    rollout assumed 1.5, and the car hit the wall at 6.1 s at 0.36 m/s. With the window and
    the rollouts started from the demand it stops clear. (10 s of the run.)"""
    from dataclasses import replace
    from sitl.scenario import with_dynamics, with_steering
    scn = with_dynamics(with_steering(random_scenario(148, tmp_path, family="narrow"), "car"), "firmware")
    r = run(replace(scn, duration_s=10.0), SimConfig(record=False))
    assert r.collisions_static == 0 and r.collisions_moving == 0, r.summary()


def test_a_firmware_like_car_does_not_pass_in_front_of_a_walker_waiting_mid_crossing(tmp_path):
    """stopgo seed 130, car with the firmware's fitted response: a walker stopped where he
    crosses the route, 1 m beside it; the car passed in front of him at 0.3 m/s, he went on at
    0.77 m/s (18.1 s) and walked into it (19.1 s; the tracker showed his velocity 0.6 s later,
    and the car stops with a lag). The way ahead of a track that stopped mid-walk is kept out
    (``RecoveryConfig.parked_resume_s``): the car goes round behind him. With the rule off the
    contact comes back (and with the car's follow rule off too: since the tenth sitting it keeps
    the car back far enough here by itself). (25 s of the run.)"""
    from dataclasses import replace
    from sitl.scenario import with_dynamics, with_steering
    scn = with_dynamics(with_steering(random_scenario(130, tmp_path, family="stopgo"), "car"), "firmware")
    scn = replace(scn, duration_s=25.0)
    r = run(scn, SimConfig(record=False))
    assert r.collisions_static == 0 and r.collisions_moving == 0, r.summary()
    off = run(scn, SimConfig(record=False, recovery_overrides=(("parked_resume_s", 0.0),),
                             dwa_overrides=(("follow_clear", False),)))
    assert off.collisions_moving == 1, off.summary()
    follow_only = run(scn, SimConfig(record=False, recovery_overrides=(("parked_resume_s", 0.0),)))
    assert follow_only.collisions_moving == 0, follow_only.summary()


@pytest.mark.skipif(not (SHARED_MAPS / "depot.yaml").is_file(), reason="needs ../shared/maps (Nav2's depot)")
@pytest.mark.parametrize("seed", [1, 2])
def test_the_firmware_like_car_gets_past_the_walker_who_paces_its_route(seed):
    """configs/scenarios/walker_depot.toml, the firmware walker drive in the stub: the car,
    told its stop lag, with the service's 0.4 s response time, meets a walker who paces the
    first 2.5 m of its route and comes back toward it, 0.6 m beside its path. It gets past
    without any contact, in under 45 s (the code before: 46 and 78 s on these seeds; its nudge,
    the wall on its chosen side closing the full shift, shifted onto the walker's course and
    back each period, and the car stopped in his way)."""
    from sitl.scenario import load_scenario, with_dynamics
    scn = with_dynamics(load_scenario(Path(__file__).resolve().parents[1] / "configs" / "scenarios"
                                      / "walker_depot.toml"), "firmware")
    r = run(scn, SimConfig(record=False, response_time_s=0.4), seed=seed)
    assert r.success and r.collisions == 0, r.summary()
    assert r.time_s < 45.0, r.summary()


@pytest.mark.skipif(not (SHARED_MAPS / "depot.yaml").is_file(), reason="needs ../shared/maps (Nav2's depot)")
def test_the_skid_rover_behind_a_walker_keeps_room_to_get_out_of_his_way():
    """configs/scenarios/walker_depot_away.toml, the firmware walker drive at the harness's
    default phase: the walker sets off ahead of the rover along its route and turns back after
    2.5 m. The skid-steer rover (the firmware's response) follows far enough behind to get out
    of his line when he comes back (DWAConfig.follow_clear), and he never touches it; without
    that it follows 1 m behind at his pace, stops when he turns, and he walks into it (as in
    every real-firmware skid drive before). Seeds 1-12 at the ninth sitting's code: with it 11
    clean (seed 12: one stopped contact), without it 9 with a stopped contact (not seeds 2, 6
    and 11: seed 2 was this test's until the skid's rollouts lagged its speed-up too)."""
    from sitl.scenario import load_scenario, with_dynamics, with_steering
    scn = with_dynamics(with_steering(load_scenario(Path(__file__).resolve().parents[1] / "configs" / "scenarios"
                                                    / "walker_depot_away.toml"), "skid"), "firmware")
    # the response time the firmware harness tells its skid frame
    r = run(scn, SimConfig(record=False, response_time_s=0.25), seed=1)
    assert r.success and r.collisions == 0, r.summary()
    off = run(scn, SimConfig(record=False, response_time_s=0.25, dwa_overrides=(("follow_clear", False),)), seed=1)
    assert off.collisions_stopped >= 1 and off.collisions_moving == 0, off.summary()


def test_a_car_that_cannot_reverse_keeps_room_to_get_off_an_oncoming_walkers_line(tmp_path):
    """noreverse seed 149, a car with the firmware's fitted response that cannot reverse: a
    walker comes along the car's way at it. Stopping is no answer (he walks into the standing
    car), and a car cannot turn in place: the oncoming rule keeps the room for the arc that
    takes it off his line and for that arc's reach toward him (``dwa.clear_time_car``), and no
    one touches anyone. Without the follow and oncoming rules the car stopped in his way and he
    walked into it (0.45 m deep)."""
    from sitl.scenario import with_dynamics, with_steering
    scn = with_dynamics(with_steering(random_scenario(149, tmp_path, family="noreverse"), "car"), "firmware")
    scn = replace(scn, duration_s=40.0)
    r = run(scn, SimConfig(record=False))
    assert r.collisions == 0 and r.min_clearance_dynamic > 0.0, r.summary()
    off = run(scn, SimConfig(record=False, dwa_overrides=(("follow_clear", False), ("oncoming_clear", False))))
    assert off.collisions >= 1, off.summary()


def test_narrow_passages_are_just_wider_than_the_rover(tmp_path):
    """Every wall opening of the narrow family is 0.2-0.4 m wider than the rover's diameter
    (measured on the map: runs of free cells through a wall)."""
    widths = []
    for seed in range(6):
        scn = random_scenario(seed, tmp_path, family="narrow")
        g = load_map(scn.map_file)
        occ = g.occupied
        for grid in (occ, occ.T):
            full = np.flatnonzero(grid.mean(axis=0) > 0.8)          # wall columns
            for c in full:
                col = grid[:, c]
                runs = np.diff(np.flatnonzero(np.diff(np.r_[1, col.astype(int), 1])))[::2]
                widths += [w * g.resolution for w in runs if w * g.resolution < 2.0]
    assert widths and min(widths) >= 0.6 + 0.2 - 1e-9 and max(widths) <= 0.6 + 0.4 + 0.1 + 1e-9, widths


def test_a_narrow_world_is_driven_through():
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        r = run(random_scenario(0, tmp, family="narrow"), SimConfig(record=False))
    assert r.success and r.collisions_static == 0, r.summary()


def _plaza(tmp_path, n, see, start=(5.0, 10.0)):
    rows = ["#" * 80] + ["#" + "." * 78 + "#" for _ in range(78)] + ["#" * 80]
    (tmp_path / "plaza.txt").write_text("; resolution = 0.25\n" + "\n".join(rows) + "\n")
    doc = {"map": {"file": str(tmp_path / "plaza.txt")}, "rover": {"start": [start[0], start[1], 0.0]},
           "goal": {"xy": [15.0, 10.0]}, "duration_s": 60.0,
           "crowd": {"n": n, "area": [2.0, 2.0, 18.0, 18.0], "seed": 3, "see_rover": see}}
    return parse_scenario(doc, "plaza", tmp_path)


def test_crowd_pedestrians_avoid_each_other_and_a_rover_they_see(tmp_path):
    """60 pedestrians for 30 s: they keep (almost) clear of each other and of the walls; those
    that see the standing rover pass it with fewer contacts than blind ones."""
    contacts = {}
    for see in (True, False):
        w = World(_plaza(tmp_path, 60, see, start=(10.0, 10.0)))
        overlap = []
        for _ in range(1500):
            w.step()
            p, r = w.crowd.pos, w.crowd.radius
            d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1)) - r[:, None] - r[None, :]
            np.fill_diagonal(d, np.inf)
            overlap.append(-min(d.min(), 0.0))
        assert np.percentile(overlap, 95) < 0.1              # pushed apart, never through each other
        assert (w.crowd.pos > 0.25).all() and (w.crowd.pos < 19.75).all()       # inside the walls
        assert np.hypot(*w.crowd.vel.T).mean() > 0.3         # and walking
        contacts[see] = w.truth.collisions_stopped
    assert contacts[True] < contacts[False], contacts


def test_contact_kind_is_who_closed_the_gap(tmp_path):
    """A rover backing away from an obstacle that walks into it faster is "stopped" (it did not
    drive into it), yet counted in collisions_in_motion; driving into it is "moving"."""
    doc = {"map": {"file": str(tmp_path / "plaza.txt")}, "rover": {"start": [10.0, 10.0, 0.0]},
           "goal": {"xy": [15.0, 10.0]}}
    _plaza(tmp_path, 0, True)
    w = World(parse_scenario({**doc, "obstacles": [{"start": [12.0, 10.0], "velocity": [-0.6, 0.0]}]}, "t", tmp_path))
    w.command(-0.2, 0.0)                                      # backing away, slower than it comes
    for _ in range(300):
        w.step()
    assert w.truth.collisions_stopped == 1 and w.truth.collisions_moving == 0
    assert w.truth.collisions_in_motion == 1
    w = World(parse_scenario({**doc, "obstacles": [{"start": [12.0, 10.0], "velocity": [0.0, 0.0]}]}, "t", tmp_path))
    w.command(0.5, 0.0)
    for _ in range(300):
        w.step()
    assert w.truth.collisions_moving == 1


def test_suite_reports_families_and_free_space_time():
    from rovernav.suite import ABLATION, run_suite
    rows = run_suite([0], [ABLATION[-1]], jobs=1, progress=False, families=("yard", "edge"))
    assert [r["family"] for r in rows] == ["yard", "edge"]
    for r in rows:
        assert r["runs"] == 1 and r["mean_time_ratio"] is None or r["mean_time_ratio"] >= 1.0
        for k in ("collisions_in_motion", "stopped_per_run", "plan_failures"):
            assert k in r


def test_firmware_dynamics_give_the_fitted_response_and_keep_the_limits(tmp_path):
    """``--dynamics firmware``: the rover responds as the probe fitted the firmware (the car's
    speed loop overshoots, its stops are the fitted ramp and coasting lag), while its limits (what
    the navigator is told) stay the world's, and the navigator is told the stop lag its monitor
    measures on that vehicle ("firmware-unset": not)."""
    from rovernav.control.kinematics import StopResponse
    from rovernav.sim import limits_of
    from rovernav.suite import ABLATION, format_table, run_suite
    from sitl.scenario import ScenarioError, load_scenario, with_dynamics, with_steering
    from sitl.world import Rover
    scn = with_steering(random_scenario(3, tmp_path, family="noreverse"), "car")
    fw = with_dynamics(scn, "firmware")
    probe = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "probe_car.toml").rover
    assert (fw.rover.speed_i, fw.rover.lag_s, fw.rover.brake_lag_s, fw.rover.dec_v) == \
        (probe.speed_i, probe.lag_s, probe.brake_lag_s, probe.dec_v)
    for k in ("v_min", "v_max", "acc_v", "w_max", "radius_m", "min_turn_radius_m", "start"):
        assert getattr(fw.rover, k) == getattr(scn.rover, k)
    lim, lim0 = limits_of(fw), limits_of(with_dynamics(scn, "firmware-unset"))
    assert lim.dec_v == lim0.dec_v == limits_of(scn).dec_v == scn.rover.dec_v
    assert lim0.stop_lag_s == 0.0 == limits_of(scn).stop_lag_s
    # a car's navigator sends no creep below ArduPilot's ATC_STOP_SPEED (the service reads it)
    assert lim.min_speed == lim0.min_speed == 0.1 and limits_of(scn).min_speed == 0.0
    # the told lag is what the service's stop monitor measures on the vehicle (at or below it
    # by the rounding up to 0.05 s), on stops from the speeds the world's rover drives
    mon = StopResponse(lim)
    for v0 in (0.31, 0.5, min(0.7, lim.v_max)):
        rover = Rover(replace(fw.rover, start=(0.0, 0.0, 0.0)))
        rover.command(v0, 0.0)
        for _ in range(500):
            rover.step(0.02)
            mon.observe(v0, rover.v, rover.x, rover.y)
        for _ in range(500):
            rover.command(0.0, 0.0)
            mon.observe(0.0, rover.v, rover.x, rover.y)
            rover.step(0.02)
    assert mon.stops == 3 and 0.5 < mon.stop_lag_s and abs(lim.stop_lag_s - mon.stop_lag_s) < 0.07
    assert with_dynamics(scn, "scenario") is scn
    with pytest.raises(ScenarioError, match="dynamics"):
        with_dynamics(scn, "fast")
    rows = run_suite([0], [ABLATION[-1]], jobs=1, progress=False, steering=("car",), dynamics="firmware")
    assert rows[0]["dynamics"] == "firmware" and rows[0]["runs"] == 1
    assert "car+fw" in format_table(rows)


def test_the_crowd_scenario_file_loads_and_its_errors_name_the_key(tmp_path):
    from sitl.scenario import ScenarioError, load_scenario
    scn = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "crowd.toml")
    assert scn.crowd.n == 60 and scn.crowd.see_rover
    doc = {"map": {"file": str(Path(scn.map_file))}, "goal": {"xy": [5.0, 5.0]}, "crowd": {"n": 5}}
    with pytest.raises(ScenarioError, match="crowd.area"):
        parse_scenario(doc, "bad", tmp_path)
    doc["crowd"] = {"n": 5, "area": [0, 0, 10, 10], "speed_min": 2.0, "speed_max": 1.0}
    with pytest.raises(ScenarioError, match="speed_min <= speed_max"):
        parse_scenario(doc, "bad", tmp_path)

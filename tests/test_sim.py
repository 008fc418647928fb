"""Closed-loop scenarios (the paper's three interactions and an unmapped wall), the world model
and the scenario format."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rovernav.cli import main
from rovernav.sim import SimConfig, run
from sitl.scenario import ScenarioError, load_scenario, parse_scenario
from sitl.world import MovingObstacle, Rover, World

SCN = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
PAPER = ("cross", "oblique", "head_on")


@pytest.mark.parametrize("name", PAPER + ("unmapped",))
def test_scenarios_pass_closed_loop(name):
    scn = load_scenario(SCN / f"{name}.toml")
    r = run(scn, SimConfig(record=False))
    assert r.success, r.summary()
    assert r.collisions == 0
    assert r.min_clearance_static > 0 and (r.min_clearance_dynamic > 0 or not scn.obstacles)
    assert r.path_length_m <= 1.10 * r.global_path_length_m        # within 10 % of the global path
    if name == "unmapped":
        assert r.replans >= 1                                       # the hidden wall forced a replan


@pytest.mark.parametrize("name", PAPER + ("unmapped", "parked"))
def test_scenarios_pass_on_lidar_scans_alone(name):
    """``--sensor scan``: the world publishes only ray-cast scans (no labels, no static points);
    the core's perception finds the movers, the hidden wall and the parked obstacle, and leaves
    no ghost cell behind."""
    from sitl.scenario import with_sensor
    r = run(with_sensor(load_scenario(SCN / f"{name}.toml"), "scan"), SimConfig(record=False))
    assert r.success, r.summary()
    assert r.collisions == 0 and r.min_clearance_static > 0
    assert r.sensor == "scan" and r.ghost_cells == 0 and r.ghost_max_s <= 2.0


@pytest.mark.parametrize("name", PAPER)
def test_paper_scenarios_are_real_threats(name):
    """The same rover with its obstacle input cut off hits the moving obstacle: the scenarios
    test avoidance, not luck."""
    r = run(load_scenario(SCN / f"{name}.toml"), SimConfig(record=False, blind=True))
    assert r.collisions_moving >= 1


def test_deterministic_by_seed():
    scn = load_scenario(SCN / "cross.toml")
    a, b = run(scn, SimConfig()), run(scn, SimConfig())
    assert a.summary() == b.summary()
    assert np.array_equal(a.trace["x"], b.trace["x"])


def test_cli_sim_json_and_plots(tmp_path, capsys):
    assert main(["sim", str(SCN / "head_on.toml"), "--json", "--plot", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("success", "collisions", "min_clearance_static", "min_clearance_dynamic", "time_s", "path_length_m"):
        assert k in out
    assert out["success"] is True and out["collisions"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "head_on_fig6_trajectories.png", "head_on_fig7_velocity.png", "head_on_fig8_heading.png"]


def test_cli_sim_trace_is_one_object_per_tick(tmp_path, capsys):
    out = tmp_path / "trace.jsonl"
    assert main(["sim", str(SCN / "head_on.toml"), "--json", "--trace", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) > 100
    assert set(rows[0]) == {"t", "x", "y", "yaw", "v", "w", "cmd_v", "cmd_w", "sent_w", "state"}
    t = np.array([r["t"] for r in rows])
    assert np.allclose(np.diff(t), 0.1, atol=1e-3)                 # one row per control tick
    assert rows[0]["x"] == pytest.approx(3.0) and rows[-1]["state"] == "arrived"
    # an independent referee: the path length from the trace matches the simulator's
    xy = np.array([(r["x"], r["y"]) for r in rows])
    assert np.hypot(*np.diff(xy, axis=0).T).sum() == pytest.approx(summary["path_length_m"], rel=0.02)


def test_cli_suite_small(capsys):
    assert main(["suite", "--seeds", "2", "--jobs", "1", "--config", "full", "--json"]) == 0
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(rows) == 1 and rows[0]["runs"] == 2
    for k in ("success_rate", "collisions_moving", "collisions_stopped", "mean_time_s", "mean_path_length_m"):
        assert k in rows[0]


def test_cli_suite_sets_local_planner_parameters_and_refuses_unknown_ones(capsys):
    """``--dwa KEY=VALUE`` reaches every run's DWAConfig (a 20 s separation time makes the rover
    crawl near the movers, and the row says what was set); a key the planner does not have, a bad value and one the
    planner refuses exit at start with the key and why."""
    args = ["suite", "--seeds", "1", "--jobs", "1", "--config", "full", "--json"]
    assert main(args) == 0
    base = json.loads(capsys.readouterr().out.splitlines()[0])
    assert main(args + ["--dwa", "separation_time_s=20", "--dwa", "crowd_separation_s=0"]) == 0
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    assert row["dwa_overrides"] == {"separation_time_s": 20.0, "crowd_separation_s": 0.0}
    assert row["mean_time_s"] > base["mean_time_s"] + 1.0
    for bad, why in (("no_such_key=1", "no_such_key"), ("slow_radius_m", "KEY=VALUE"), ("control_dt=0.2", "control_dt"),
                     ("n_v=fast", "'fast' is not a valid value"), ("crowd_hysteresis=-1", "crowd_hysteresis")):
        with pytest.raises(SystemExit) as e:
            main(args + ["--dwa", bad])
        assert why in str(e.value)


# --- the world model -------------------------------------------------------------------------
def _scn(**over):
    doc = {"map": {"file": str(SCN.parent / "maps" / "field30.txt")}, "rover": {"start": [3.0, 4.0, 0.0]},
           "goal": {"xy": [26.0, 23.0]}}
    doc.update(over)
    return parse_scenario(doc, "test", SCN)


def test_rover_respects_acceleration_and_lag():
    scn = _scn()
    r = Rover(scn.rover)
    r.command(5.0, 9.0)                            # clipped to the limits
    assert r.cmd_v == scn.rover.v_max and r.cmd_w == scn.rover.w_max
    prev = 0.0
    for _ in range(100):
        r.step(0.02)
        assert r.v - prev <= scn.rover.acc_v * 0.02 + 1e-12
        prev = r.v
    assert abs(r.v - scn.rover.v_max) < 0.01
    r.command(float("nan"), 0.0)                   # a bad command stops, never drives
    assert r.cmd_v == 0.0 and r.cmd_w == 0.0


def test_scripted_obstacle_path_delay_and_loop():
    scn = _scn(obstacles=[{"waypoints": [[0, 0], [4, 0]], "speed": 2.0, "start_delay_s": 1.0, "loop": True}])
    o = MovingObstacle(scn.obstacles[0])
    assert o.state(0.5) == (0.0, 0.0, 0.0, 0.0)
    x, y, vx, vy = o.state(2.0)
    assert (x, y, vx, vy) == (2.0, 0.0, 2.0, 0.0)
    x, y, vx, _ = o.state(1.0 + 2.0 + 1.0)         # on the way back
    assert abs(x - 2.0) < 1e-9 and vx == -2.0
    assert abs(o.state(1.0 + 4.0 + 0.5)[0] - 1.0) < 1e-9


def test_collisions_counted_moving_and_stopped():
    # an obstacle drives through the parked rover: a "stopped" contact, counted once
    scn = _scn(obstacles=[{"start": [8.0, 4.0], "velocity": [-1.0, 0.0]}])
    w = World(scn)
    for _ in range(400):
        w.step()
    assert w.truth.collisions_stopped == 1 and w.truth.collisions_moving == 0
    assert w.truth.min_clearance_dynamic < 0
    # the rover driving into a parked obstacle: "moving"
    scn = _scn(obstacles=[{"start": [6.0, 4.0], "velocity": [0.0, 0.0]}])
    w = World(scn)
    w.command(1.0, 0.0)
    for _ in range(300):
        w.step()
    assert w.truth.collisions_moving == 1


def test_static_distance_is_exact_to_cell_faces():
    w = World(_scn())
    # field30: the border cells occupy y in [0, 0.25]
    assert abs(w.static_distance(15.0, 1.25) - 1.0) < 1e-9
    # block box(13, 11, 16, 15): its corner (16, 11); a point diagonal from it
    assert abs(w.static_distance(17.0, 10.0) - math.sqrt(2)) < 1e-9


def test_perception_latency_misses_and_range():
    scn = _scn(obstacles=[{"start": [5.0, 4.0], "velocity": [0.0, 0.0]},
                          {"start": [25.0, 25.0], "velocity": [0.0, 0.0]}],
               sensor={"latency_s": 0.2, "miss_prob": 0.5, "noise_m": 0.0, "range_m": 8.0})
    w = World(scn, seed=3)
    got = []
    for _ in range(500):
        w.step()
        for ob in w.observations():
            assert w.t - ob.t_meas >= 0.2 - 1e-9            # delivered after the latency
            got.append(ob)
    dets = [d for ob in got for d in ob.detections]
    assert all(d.x == 5.0 for d in dets)                     # the far one is out of range
    assert 0.3 < len(dets) / len(got) < 0.7                  # about half missed


def test_scenario_errors_name_the_key(tmp_path):
    with pytest.raises(ScenarioError, match="rover.v_max: must be in"):
        _scn(rover={"v_max": -1.0})
    with pytest.raises(ScenarioError, match=r"obstacles\[0\].speeds: must be a list of 1"):
        _scn(obstacles=[{"waypoints": [[0, 0], [1, 1]], "speeds": [1.0, 2.0]}])
    with pytest.raises(ScenarioError, match="unknown key"):
        _scn(colour="red")
    with pytest.raises(ScenarioError, match="sensor.miss_prob"):
        _scn(sensor={"miss_prob": 1.5})
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="map.file: no such map file"):
        parse_scenario({"map": {"file": "nope.txt"}, "goal": {"xy": [1, 1]}}, "t", tmp_path)


def test_sitl_never_imports_the_navigation_stack():
    import subprocess
    import sys
    code = ("import sys, sitl.world, sitl.scenario, sitl.random_scenario; "
            "bad = [m for m in sys.modules if m.startswith(('rovernav.planning', 'rovernav.control', "
            "'rovernav.tracking', 'rovernav.sim', 'rovernav.perception'))]; print(bad); sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60).returncode == 0


def test_perception_field_of_view_and_false_positives():
    # an obstacle behind the rover (which faces east) is outside a 120-degree field of view
    scn = _scn(obstacles=[{"start": [1.5, 4.0], "velocity": [0.0, 0.0]}, {"start": [6.0, 4.0], "velocity": [0.0, 0.0]}],
               sensor={"fov_deg": 120.0, "miss_prob": 0.0, "noise_m": 0.0, "latency_s": 0.0,
                       "false_positives_per_scan": 1.0, "report_ids": True})
    w = World(scn, seed=1)
    dets = []
    for _ in range(100):
        w.step()
        dets += [d for ob in w.observations() for d in ob.detections]
    real = [d for d in dets if d.id is not None]
    fps = [d for d in dets if d.id is None]
    assert real and {d.id for d in real} == {"obs1"}            # only the one in front
    assert len(fps) > 5                                          # about one false positive per scan
    for d in fps:                                                # ... also inside the field of view
        assert abs(math.atan2(d.y - 4.0, d.x - 3.0)) <= math.radians(60) + 1e-9


def test_pose_noise_reaches_the_mavlink_position():
    from sitl.vehicle import ArduRover
    w = World(_scn(rover={"start": [3.0, 4.0, 0.0], "pose_noise_m": 0.1}), seed=2)
    v = ArduRover(w.rover, pose_fn=w.pose)
    ne = np.array([v.ned()[:2] for _ in range(2000)])
    assert np.allclose(ne.mean(axis=0), [4.0, 3.0], atol=0.01)          # north = y, east = x
    assert np.allclose(ne.std(axis=0), 0.1, atol=0.01)


def test_an_obstacle_parked_on_the_path_is_driven_around():
    """The oncoming obstacle parks on the path's corner before the rover arrives: the rover
    neither waits for it nor creeps up to it; it replans around it at once and arrives."""
    r = run(load_scenario(SCN / "parked.toml"), SimConfig(record=False))
    assert r.success and r.collisions == 0, r.summary()
    assert any(why.startswith("path blocked by parked obstacle") for _, _, why in r.recoveries), r.recoveries
    assert not any(st in ("rotate", "backup") for _, st, _ in r.recoveries), r.recoveries
    assert r.time_s < 60.0, r.summary()


@pytest.mark.parametrize("yaw", [0.9, 2.0, 3.5])
def test_rover_next_to_a_parked_obstacle_gets_away(yaw):
    """The rover starts 0.23 m from an obstacle that stands still (as after a restart next to
    one): its estimate's jitter soon puts the rover inside the inflated disc, where every
    trajectory would 'collide'. The rule inside is 'get no closer', and a parked track counts as
    static clearance, so the rover backs off or turns away and arrives, without contact."""
    scn = _scn(rover={"start": [18.07, 11.02, yaw]},
               obstacles=[{"id": "parked", "radius_m": 0.35, "waypoints": [[17.62, 11.78], [17.62, 11.781]],
                           "speed": 0.001}], duration_s=60.0)
    r = run(scn, SimConfig(record=False))
    assert r.success and r.collisions == 0, r.summary()


def test_cli_sim_reports_contacts_of_every_kind_and_the_free_space_time(capsys):
    assert main(["sim", str(SCN / "head_on.toml"), "--json", "--free-space"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("collisions_moving", "collisions_stopped", "collisions_static", "collisions_in_motion"):
        assert out[k] == 0
    assert out["time_free_s"] > 0 and out["time_ratio"] >= 1.0


def test_a_walker_pacing_in_the_only_lane_is_planned_around_not_waited_for():
    """configs/scenarios/pace.toml: a walker paces up and down the 2 m lane on the rover's way
    and never gives way; there is no room to pass him in it. With no progress for
    ``patrol_after_s`` while he keeps it from getting on, the controller plans around where he
    walks (his trail as keep-out discs: the 2 m way round north), says so, and arrives; waiting
    for him (the rule off) takes the recoveries' replans through the lane again and longer."""
    scn = load_scenario(SCN / "pace.toml")
    r = run(scn, SimConfig(record=False))
    assert r.success and r.collisions_moving == 0 and r.collisions_static == 0, r.summary()
    why = [w for _, _, w in r.recoveries if "pacing on the way" in w]
    assert why and "planning around where they walk" in why[0], r.recoveries
    off = run(scn, SimConfig(record=False, recovery_overrides=(("patrol_after_s", 0.0),)))
    assert not any("pacing" in w for _, _, w in off.recoveries)
    assert off.time_s > r.time_s + 10.0, (r.summary(), off.summary())

"""One navigation core: the service, fed a recorded ``rovernav sim`` run's inputs through test
doubles of its adapters, sends the same commands the simulation gave its rover."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rovernav.service.config import parse_config
from rovernav.service.mavlink_link import ARDUPILOT_GUIDED, Pose, VehicleState
from rovernav.service.navigator import Navigator
from rovernav.sim import SimConfig, run
from sitl.scenario import load_scenario, with_steering

SCN = Path(__file__).resolve().parent.parent / "configs" / "scenarios"


class Clock:
    """Local time of the replay: it follows the recorded vehicle time."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class LinkDouble:
    """The MAVLink adapter's test double: a connected, armed vehicle in GUIDED that records the
    setpoints it is given."""

    rtt_s = None
    motion_allowed = True

    def __init__(self, clock: Clock) -> None:
        self.state = VehicleState(connected=True, mode=ARDUPILOT_GUIDED, armed=True)
        self.clock = clock
        self.sent: list[tuple[float, float]] = []

    def send_velocity(self, v: float, w: float) -> None:
        self.sent.append((v, w))

    def ned_to_map(self, north: float, east: float, yaw: float):
        return east, north, yaw

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass


def _service_config(scn, tmp_path):
    r = scn.rover
    doc = {
        "vehicle": {"steering": r.steering, "min_turn_radius_m": r.min_turn_radius_m, "control_rate_hz": 10.0},
        "map": {"file": str(scn.map_file), "robot_radius_m": r.radius_m, "plan_margin_m": 0.4},
        "planner": {"planner": "improved", "goal_min_interval_s": 0.0},
        "limits": {"v_min": r.v_min, "v_max": r.v_max, "w_max": r.w_max, "acc_v": r.acc_v, "dec_v": r.dec_v,
                   "acc_w": r.acc_w, "dec_w": r.dec_w,
                   # the sim tells its core the scenario's stop lag (0 here) and assumes none
                   "stop_lag_s": r.nav_stop_lag_s, "unmeasured_stop_lag_s": 0.0},
        "dwa": {"mode": "full", "goal_tolerance_m": scn.goal_tolerance_m, "n_v": 25, "n_w": 41},
        "tracking": {"meas_std_m": max(scn.sensor.noise_m, 0.02)},
    }
    return parse_config(doc, str(tmp_path / "replay.toml"), tmp_path)


def _detections_msg(t_meas, dets, pts) -> bytes:
    out = []
    for d in dets:
        m = {"x": d.x, "y": d.y, "radius": d.radius}
        if d.vx is not None:
            m["vx"], m["vy"] = d.vx, d.vy
        if d.id is not None:
            m["id"] = d.id
        out.append(m)
    return json.dumps({"stamp": t_meas, "frame": "map", "detections": out,
                       "static_points": pts.tolist()}).encode()


@pytest.mark.parametrize("name,steering", [("head_on", "skid"), ("parked", "skid"), ("unmapped", "skid"), ("cross", "car")])
def test_service_fed_a_sim_runs_inputs_sends_the_same_commands(name, steering, tmp_path):
    scn = with_steering(load_scenario(SCN / f"{name}.toml"), steering)
    sim = run(scn, SimConfig(record=False, record_inputs=True))
    assert sim.final_state == "arrived", sim.reason
    clock = Clock()
    link = LinkDouble(clock)
    nav = Navigator(_service_config(scn, tmp_path), clock=clock, link=link, plan_inline=True)
    compared = 0
    for item in sim.inputs:
        kind, t = item[0], item[1]
        clock.t = t
        if kind == "goal":
            nav._on_goal(json.dumps({"x": item[2][0], "y": item[2][1]}).encode())
        elif kind == "obs":
            nav._on_detections(_detections_msg(item[2], item[3], item[4]), t)
        else:
            (x, y, yaw, v, w), want = item[2], item[3]
            n = len(link.sent)
            nav._on_pose(Pose(x, y, yaw, v, w, t, t))
            assert len(link.sent) > n, f"t={t}: the service sent nothing ({nav.state}: {nav.reason})"
            got = link.sent[-1]
            assert got == pytest.approx(want, abs=1e-9), f"t={t}: service {got}, sim {want} ({nav.state}: {nav.reason})"
            compared += 1
    assert nav.state == "arrived", nav.reason
    assert compared > 100
    assert sum(1 for c in link.sent if c[0] != 0.0) > 50          # it drove, not only stood
    assert nav.counters["plans"] == len(sim.paths)


def test_arrival_is_judged_where_the_rover_is_not_where_it_is_predicted():
    """The service steps the core on a latency-predicted pose. The controller's "arrived" on
    that prediction makes the core stop, not arrive: it arrives once the measured pose is within
    the tolerance, and a rover that came to rest short of it drives on (a mission moved on to its
    next waypoint at once, and the rover never came within the tolerance of the one reached)."""
    import math

    from rovernav.control import DWAConfig, RobotLimits, RobotState
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps import parse_text_grid
    grid = parse_text_grid("; resolution = 0.1\n" + "\n".join("." * 100 for _ in range(40)))
    core = NavCore(grid, CoreConfig(limits=RobotLimits(radius=0.3), dwa=DWAConfig(goal_tolerance_m=0.5)))
    goal = (8.0, 2.0)
    core.accept(core.plan(core.set_goal(0.0, goal, (1.0, 2.0, 0.0))), 0.0)
    core.observe(0.0, [])
    # 0.7 m short, at 1 m/s: predicted 0.4 s ahead, the pose is 0.3 m short, inside the ring
    t = 0.1
    out = core.step(t, RobotState(goal[0] - 0.7, 2.0, 0.0, 1.0, 0.0), latency_s=0.4)
    assert (out.v, out.w) == (0.0, 0.0) and core.state == "driving", (out, core.reason)
    assert any("arriving" in e[2] for e in out.events), out.events
    # still rolling, still outside: stopping
    out = core.step(t + 0.1, RobotState(goal[0] - 0.6, 2.0, 0.0, 0.6, 0.0), latency_s=0.4)
    assert (out.v, out.w) == (0.0, 0.0) and core.state == "driving"
    # at rest 0.55 m short: on again (the controller drives the last bit)
    core.observe(t + 0.2, [])
    out = core.step(t + 0.2, RobotState(goal[0] - 0.55, 2.0, 0.0, 0.0, 0.0), latency_s=0.4)
    assert core.state == "driving" and core.ctl.state == "driving", core.ctl.reason
    assert "on again" in core.ctl.reason
    out = core.step(t + 0.3, RobotState(goal[0] - 0.55, 2.0, 0.0, 0.0, 0.0), latency_s=0.4)
    assert out.v > 0.0, out
    # within the ring on the measured pose: arrived, rolling or not
    out = core.step(t + 0.4, RobotState(goal[0] - 0.45, 2.0, 0.0, 0.2, 0.0), latency_s=0.4)
    assert core.state == "arrived" and (out.v, out.w) == (0.0, 0.0), core.reason
    assert math.dist(core.ctl.goal_xy, goal) < 0.2


def _car_core(rows):
    from rovernav.control import DWAConfig, RobotLimits
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps import parse_text_grid
    grid = parse_text_grid("; resolution = 0.1\n" + "\n".join(rows))
    car = RobotLimits(steering="car", min_turn_radius=0.9, radius=0.35, v_min=-0.5, v_max=1.0, acc_v=1.0,
                      dec_v=1.0, min_speed=0.1)
    core = NavCore(grid, CoreConfig(limits=car, dwa=DWAConfig(goal_tolerance_m=0.3)))
    core.accept(core.plan(core.set_goal(0.0, (8.0, 2.0), (2.0, 2.0, 0.0))), 0.0)
    return core


def _walker_coming(core, x0, t_end, vx=-0.4):
    """A walker seen at 10 Hz walking along the row at vx; the last sighting at t_end."""
    from rovernav.tracking import Detection
    for i in range(11):
        t = t_end - 1.0 + 0.1 * i
        core.observe(t, [Detection(x0 + vx * (t - t_end), 2.0)])


def test_a_stop_the_autopilot_does_not_finish_is_braked_toward_a_track():
    """ArduPilot holds no speed demand below ATC_STOP_SPEED (limits.min_speed): a car told to
    stop rolled on at 0.05-0.1 m/s, and a walker coming back met it while it rolled toward them.
    Such a roll toward a track is braked with a demand just above min_speed the other way;
    rolling away from the track, too slowly to matter, or with no room behind, it is a plain
    stop. (On the firmware walker drive: README, "With a walker".)"""
    open_rows = ["." * 100 for _ in range(40)]

    def brake(rows, x, v, walker_x=3.4):
        core = _car_core(rows)
        _walker_coming(core, walker_x, 1.0)
        tracks = core.tracker.predict(1.0, near=(x, 2.0, 3.0))
        assert len(tracks.pos) == 1
        ev = []
        return core._creep_brake(1.0, v, (x, 2.0, 0.0), tracks, ev), ev
    v, ev = brake(open_rows, 2.0, 0.08)
    assert v == pytest.approx(-0.12) and "braking a 0.08 m/s roll toward a track" in ev[0][2], (v, ev)
    assert brake(open_rows, 2.0, -0.08)[0] == 0.0          # rolling away from the walker
    assert brake(open_rows, 2.0, 0.02)[0] == 0.0           # as good as at rest
    assert brake(open_rows, 2.0, 0.08, walker_x=6.0)[0] == 0.0   # the walker is far
    walled = [r[:19] + "#" + r[20:] for r in open_rows]    # a wall 0.55 m behind the car's centre
    assert brake(walled, 2.5, 0.08)[0] == 0.0
    assert brake(walled, 2.9, 0.08)[0] == pytest.approx(-0.12)   # further from it: room enough



def test_a_stop_rolling_its_tail_into_a_wall_is_braked():
    """The firmware car, stopped 0.02 m short of a post with nothing admissible left, rolled its
    creep tail (0.15 m from 0.1 m/s, sitl.probe --stop-tail) 0.1 m into it. A roll whose tail
    (speed x 1.6 s) comes within 0.05 m of the map's obstacles is braked as toward a track;
    one that ends clear, runs along the wall or rolls away is a plain stop."""
    open_rows = ["." * 100 for _ in range(40)]
    walled = [r[:60] + "#" + r[61:] for r in open_rows]     # a wall across the row at x = 6.0-6.1 m

    def brake(x, v, yaw=0.0, rows=walled):
        core = _car_core(rows)
        ev = []
        return core._creep_brake(1.0, v, (x, 2.0, yaw), None, ev), ev
    v, ev = brake(5.6, 0.06)                  # 0.1 m clear, a 0.1 m tail
    assert v == pytest.approx(-0.12) and "roll toward a wall" in ev[0][2], (v, ev)
    assert brake(5.55, 0.1)[0] == pytest.approx(-0.12)
    assert brake(5.3, 0.1)[0] == 0.0          # 0.4 m clear: the tail ends clear
    assert brake(5.55, 0.06)[0] == 0.0        # a slower roll: a shorter tail, clear
    assert brake(5.6, 0.06, yaw=1.5708)[0] == 0.0   # along the wall
    assert brake(5.6, -0.06)[0] == 0.0        # rolling away from it
    assert brake(5.6, 0.06, rows=open_rows)[0] == 0.0


_WARM_CHECK = r"""
import json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import tests.test_core as tc
from rovernav.service.navigator import Navigator
from rovernav.sim import SimConfig, run
from sitl.scenario import load_scenario, with_steering

def kernels():
    from numba.core.registry import CPUDispatcher
    out = {}
    for name, mod in list(sys.modules.items()):
        if name.startswith("rovernav") and mod is not None:
            for k, f in vars(mod).items():
                if isinstance(f, CPUDispatcher) and f.__module__ == name:
                    out[f"{name}.{k}"] = len(f.signatures)
    return out

scns = [with_steering(load_scenario(tc.SCN / f"{n}.toml"), sys.argv[3]) for n in ("crowd", "unmapped")]
Navigator(tc._service_config(scns[0], Path(sys.argv[2])), clock=tc.Clock(), link=tc.LinkDouble(tc.Clock()),
          plan_inline=True)
before = kernels()
states = [run(s, SimConfig(record=False)).final_state for s in scns]
after = kernels()
print(json.dumps({"states": states, "new": sorted(k for k, n in after.items() if n > before.get(k, 0))}))
"""


@pytest.mark.parametrize("steering", ["skid", "car"])
def test_the_service_loads_every_kernel_its_loop_calls_before_the_link_comes_up(steering, tmp_path):
    """A numba kernel first called inside the control loop compiles there (or loads from the
    cache): the tracker's duplicate merge, left cold, stalled the loop 0.7 s at the first frame
    of detections on a fresh install. In a fresh process, after the service's start-up, two
    runs of the same core, through a crowd of sixty and past unmapped obstacles, compile nothing
    more."""
    import subprocess
    import sys
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", _WARM_CHECK, str(root), str(tmp_path), steering], capture_output=True,
                         text=True, timeout=600, cwd=root)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["states"][1] == "arrived", res
    assert res["new"] == [], res

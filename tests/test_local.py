"""Path following, recoveries and the U-shaped trap, closed loop on the sitl rover model."""

import math
from dataclasses import replace

import numpy as np
import pytest

from rovernav.control import LocalController, PathFollower, RecoveryConfig, RobotLimits, RobotState
from rovernav.maps import parse_text_grid
from rovernav.planning import PlannerConfig, PlanningMap, plan
from sitl.scenario import RoverSpec
from sitl.world import Rover

LIM = RobotLimits()


def u_trap_grid():
    """A U open toward the start (west), the goal behind its closed end (east)."""
    n = 64
    rows = [["."] * n for _ in range(n)]
    for i in range(n):
        rows[0][i] = rows[-1][i] = rows[i][0] = rows[i][-1] = "#"
    for r in range(20, 44):              # closed end of the U at column 40
        rows[r][40] = "#"
    for c in range(24, 41):              # the two arms
        rows[20][c] = rows[43][c] = "#"
    text = "; resolution = 0.25\n" + "\n".join("".join(r) for r in rows)
    return parse_text_grid(text)


def drive(ctl, grid, start, t_end=90.0, dt=0.1, replan=None):
    rover = Rover(RoverSpec(start=start, radius_m=LIM.radius, v_min=LIM.v_min, v_max=LIM.v_max))
    t, states, min_d = 0.0, [], math.inf
    while t < t_end:
        st = RobotState(rover.x, rover.y, rover.yaw, rover.v, rover.w)
        cmd = ctl.step(t, st, grid)
        states.append(cmd.state)
        r, c = grid.world_to_cell(rover.x, rover.y)
        min_d = min(min_d, float(grid.distance_field[r, c]))
        if cmd.replan and replan is not None:
            ctl.set_path(replan((rover.x, rover.y)), t, replanned=True)
        elif cmd.state in ("arrived", "failed", "replan"):
            break
        rover.command(cmd.v, cmd.w)
        for _ in range(5):
            rover.step(dt / 5)
        t += dt
    return cmd, states, (rover.x, rover.y), min_d


def test_u_trap_with_global_path_reaches_goal():
    grid = u_trap_grid()
    start, goal = (3.0, 8.0, 0.0), (13.0, 8.0)
    pmap = PlanningMap(grid, LIM.radius + 0.4)
    path = plan(pmap, start[:2], goal, PlannerConfig()).waypoints_xy
    ctl = LocalController(LIM)
    ctl.set_path(path, 0.0)
    cmd, states, pos, min_d = drive(ctl, grid, start,
                                    replan=lambda xy: plan(pmap, xy, goal, PlannerConfig()).waypoints_xy)
    assert cmd.state == "arrived", (cmd.state, cmd.reason, pos)
    assert ctl.replans <= 2
    assert min_d > LIM.radius                      # never touched the U


def test_u_trap_without_global_path_is_detected_and_reported():
    """Pure goal-seeking (a straight path into the U): the classic DWA trap. The controller
    must not oscillate forever: it detects no progress, runs its bounded recoveries and asks
    for a replan, without touching the walls."""
    grid = u_trap_grid()
    start, goal = (3.0, 8.0, 0.0), (13.0, 8.0)
    ctl = LocalController(LIM, recovery=RecoveryConfig(stuck_after_s=4.0, wait_s=1.0, rotate_s=2.0))
    ctl.set_path(np.array([start[:2], goal]), 0.0)
    cmd, states, pos, min_d = drive(ctl, grid, start)
    assert cmd.state == "replan" and cmd.replan
    assert "wait" in states and "backup" in states or "rotate" in states
    assert min_d > LIM.radius
    assert [s for _, s, _ in ctl.history][:2] == ["driving", "wait"]


def _drive_into_trap(rc: RecoveryConfig):
    """The rover parked in front of the U's closed end, replanned onto the same path each time:
    (the last command, the time of the first replan, the time it ended, the replans asked for)."""
    grid = u_trap_grid()
    ctl = LocalController(LIM, recovery=rc)
    straight = np.array([[3.0, 8.0], [13.0, 8.0]])
    ctl.set_path(straight, 0.0)
    t, st = 0.0, RobotState(9.0, 8.0, 0.0)
    first, asked = None, 0
    for _ in range(3000):
        cmd = ctl.step(t, st, grid)
        if cmd.replan:
            first = t if first is None else first
            asked += 1
            ctl.set_path(straight, t, replanned=True)
        if cmd.state == "failed":
            break
        t += 0.1
    return cmd, first, t, asked


def test_gives_up_after_the_replan_budget():
    fast = RecoveryConfig(stuck_after_s=2.0, wait_s=0.5, rotate_s=0.5, max_replans=2, giveup_s=0.0)
    cmd, first, t_end, asked = _drive_into_trap(fast)
    assert cmd.state == "failed" and "gave up after 2 replans" in cmd.reason
    assert cmd.v == 0.0 and cmd.w == 0.0
    spent = t_end - first
    assert asked == 2 and spent < 20.0
    # the budget is also a time: the controller keeps trying until giveup_s since the first
    # replan have passed
    cmd, first, t_end, asked = _drive_into_trap(replace(fast, giveup_s=spent + 15.0))
    assert cmd.state == "failed" and "gave up after" in cmd.reason and "stuck because" in cmd.reason
    assert spent + 15.0 <= t_end - first < spent + 30.0 and asked > 2
    # no replans allowed and no time: the first request is the give-up
    cmd, first, t_end, asked = _drive_into_trap(replace(fast, max_replans=0))
    assert cmd.state == "failed" and "gave up after 0 replans in 0 s" in cmd.reason and asked == 0


def _two_walls_grid():
    """Two walls across the way east (columns 40 and 52, x = 10 and 13 m), the goal behind both."""
    n = 64
    rows = [["."] * n for _ in range(n)]
    for i in range(n):
        rows[0][i] = rows[-1][i] = rows[i][0] = rows[i][-1] = "#"
        rows[i][40] = rows[i][52] = "#"
    return parse_text_grid("; resolution = 0.25\n" + "\n".join("".join(r) for r in rows))


def _replans_until_given_up(rc: RecoveryConfig):
    """The rover stuck at the first wall; its first replan puts it past it (as a way round
    would), 3 m nearer the goal, where the second wall stops it again. The replans asked for
    until the controller gave up, and its last command."""
    grid = _two_walls_grid()
    ctl = LocalController(LIM, recovery=rc)
    goal = np.array([15.0, 8.0])
    ctl.set_path(np.array([[6.0, 8.0], goal]), 0.0)
    t, st, asked = 0.0, RobotState(9.0, 8.0, 0.0), 0
    for _ in range(4000):
        cmd = ctl.step(t, st, grid)
        if cmd.replan:
            asked += 1
            if asked == 1:
                st = RobotState(12.0, 8.0, 0.0)
            ctl.set_path(np.array([[st.x, st.y], goal]), t, replanned=True)
        if cmd.state == "failed":
            break
        t += 0.1
    return asked, cmd


def test_the_replan_budget_starts_over_after_progress():
    """The budget is for being stuck: once the rover is replan_reset_m nearer the goal than at
    the budget's first replan, it starts over (a long crowd crossing gave up while it still got
    on); stuck again without progress, it is spent as before."""
    fast = RecoveryConfig(stuck_after_s=2.0, wait_s=0.5, rotate_s=0.5, max_replans=2, giveup_s=0.0)
    asked, cmd = _replans_until_given_up(replace(fast, replan_reset_m=0.0))
    assert cmd.state == "failed" and "gave up after 2 replans" in cmd.reason and asked == 2
    asked, cmd = _replans_until_given_up(fast)            # replan_reset_m = 2 m: 3 m gained
    assert cmd.state == "failed" and "gave up after 2 replans" in cmd.reason and asked == 3
    asked, cmd = _replans_until_given_up(replace(fast, replan_reset_m=4.0))   # 3 m is not enough
    assert cmd.state == "failed" and asked == 2
    with pytest.raises(ValueError, match="replan_reset_m"):
        RecoveryConfig(replan_reset_m=-1.0)


def test_recovery_config_rejects_a_bad_giveup_time():
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="giveup_s"):
            RecoveryConfig(giveup_s=bad)
        with pytest.raises(ValueError, match="patrol_after_s"):
            RecoveryConfig(patrol_after_s=bad)
    for k in ("patrol_window_s", "patrol_min_s", "patrol_min_walk_m", "patrol_extent_m"):
        with pytest.raises(ValueError, match=k):
            RecoveryConfig(**{k: 0.0})
    RecoveryConfig(patrol_after_s=0.0)             # 0: the pacing rule off


def test_follower_progress_is_monotone_and_carrot_ahead():
    f = PathFollower(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), lookahead_m=2.0)
    s1 = f.update(3.0, 0.5)
    assert abs(s1.progress_m - 3.0) < 1e-9 and abs(s1.cross_track_m - 0.5) < 1e-9
    assert s1.carrot == (5.0, 0.0)
    s2 = f.update(1.0, 0.0)                        # drifting back does not undo progress
    assert s2.progress_m == s1.progress_m
    f.update(10.0, 3.0)                            # the projection searches search_m ahead
    s3 = f.update(10.2, 9.0)
    assert abs(s3.progress_m - 19.0) < 1e-6 and s3.carrot == (10.0, 10.0)
    assert f.window(2.0, 12.0).tolist() == [[2.0, 0.0], [10.0, 0.0], [10.0, 2.0]]


def test_goal_approach_slows_and_stays():
    """Final approach: the rover brakes into the goal tolerance and does not oscillate there."""
    n = 60
    occ = np.zeros((n, n), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    from rovernav.maps import OccupancyGrid
    grid = OccupancyGrid(occ, 0.25)
    goal = (12.0, 7.5)
    ctl = LocalController(LIM)
    ctl.set_path(np.array([[2.0, 7.5], goal]), 0.0)
    rover = Rover(RoverSpec(start=(2.0, 7.5, 0.0), radius_m=LIM.radius))
    t, arrived_at, speeds = 0.0, None, []
    while t < 40.0:
        cmd = ctl.step(t, RobotState(rover.x, rover.y, rover.yaw, rover.v, rover.w), grid)
        if cmd.state == "arrived" and arrived_at is None:
            arrived_at = t
            speeds.append(rover.v)
        rover.command(cmd.v, cmd.w)
        for _ in range(5):
            rover.step(0.02)
        t += 0.1
        if arrived_at is not None and t > arrived_at + 3.0:
            break
    assert arrived_at is not None and arrived_at < 20.0
    assert speeds[0] < 0.6                          # slowed on the final approach (from 1 m/s)
    # it comes to rest inside the 0.3 m tolerance, not on its edge (braking aims at mid-ring)
    assert math.hypot(rover.x - goal[0], rover.y - goal[1]) < 0.25
    assert abs(rover.v) < 1e-3 and ctl.step(t, RobotState(rover.x, rover.y, rover.yaw), grid).v == 0.0


def test_the_goal_approach_clock_runs_only_while_the_rover_is_near_the_goal():
    """"Goal blocked" ends an approach after approach_s spent within approach_radius_m of the goal
    in all: time the rover spends farther out (an evasion took it away) does not count, and
    going in and out does not restart the clock."""
    n = 64
    text = "; resolution = 0.25\n" + "\n".join("#" * n if r in (0, n - 1) else "#" + "." * (n - 2) + "#"
                                               for r in range(n))
    grid = parse_text_grid(text)
    goal = (10.0, 8.0)
    ctl = LocalController(LIM, recovery=RecoveryConfig(approach_s=20.0, approach_radius_m=2.0, max_replans=1000))
    ctl.set_path(np.array([[3.0, 8.0], goal]), 0.0)
    near, far = RobotState(9.0, 8.0, math.pi, 0.0, 0.0), RobotState(6.0, 8.0, 0.0, 0.0, 0.0)
    t, dt = 0.0, 0.1

    def hold(state, seconds):
        nonlocal t
        end = t + seconds
        while t < end - 1e-9:
            cmd = ctl.step(t, state, grid)
            if cmd.replan:
                ctl.set_path(np.array([[state.x, state.y], goal]), t, replanned=True)
            if cmd.state == "failed":
                return cmd
            t += dt
        return cmd

    assert hold(near, 12.0).state != "failed"
    assert hold(far, 30.0).state != "failed"           # 42 s since the first entry, 12 s near it
    assert hold(near, 6.0).state != "failed"           # 18 s near it
    cmd = hold(near, 4.0)
    assert cmd.state == "failed" and cmd.reason.startswith("goal blocked: closest approach 1.00 m"), cmd.reason
    assert 49.5 <= t <= 50.5                            # 20 s near it (a period lost per entry)


def test_a_goal_blocked_by_a_parked_obstacle_ends_with_the_reason():
    """A mover parked on the goal: the rover cannot reach the tolerance ring. It must not creep
    around it until the time limit: it stops and says "goal blocked" with the closest approach."""
    from rovernav.tracking import Tracks
    n = 64
    text = "; resolution = 0.25\n" + "\n".join("#" * n if r in (0, n - 1) else "#" + "." * (n - 2) + "#"
                                               for r in range(n))
    grid = parse_text_grid(text)
    goal = (10.0, 8.0)
    parked = Tracks(ids=np.array([7]), pos=np.array([goal]), vel=np.zeros((1, 2)), pos_cov=np.eye(2)[None] * 0.01,
                    radius=np.array([0.4]), t=0.0)
    ctl = LocalController(LIM, recovery=RecoveryConfig(approach_s=20.0))
    ctl.set_path(np.array([[3.0, 8.0], goal]), 0.0)
    rover = Rover(RoverSpec(start=(3.0, 8.0, 0.0), radius_m=LIM.radius, v_min=LIM.v_min, v_max=LIM.v_max))
    t = 0.0
    while t < 200.0:
        cmd = ctl.step(t, RobotState(rover.x, rover.y, rover.yaw, rover.v, rover.w), grid, parked)
        if cmd.replan:
            ctl.set_path(np.array([[rover.x, rover.y], goal]), t, replanned=True)
        if cmd.state == "failed":
            break
        rover.command(cmd.v, cmd.w)
        for _ in range(5):
            rover.step(0.02)
        t += 0.1
    assert cmd.state == "failed" and cmd.reason.startswith("goal blocked: closest approach"), cmd.reason
    assert t < 2.0 * 20.0 + 30.0                                  # bounded: the watchdog, not the time limit
    closest = float(cmd.reason.split("approach ")[1].split(" m")[0])
    assert 0.5 < closest < 2.0
    d = math.hypot(rover.x - goal[0], rover.y - goal[1])
    assert d > 0.4 + LIM.radius                                   # never touched the parked obstacle


# -- the speed window of a car that rolls below the autopilot's stop speed ----------------------
def test_a_slow_roll_is_a_stop_to_reverse_from():
    """ArduPilot's car, told to stop, rolled on at 0.06 m/s for seconds (below ATC_STOP_SPEED it
    holds no demand): the window around that roll must hold reversing speeds, or a car that
    needs to back off never can. A skid-steer rover (no min_speed) keeps its plain window."""
    from rovernav.control.dwa import as_stopped, speed_window
    car = RobotLimits(steering="car", min_turn_radius=0.9, v_min=-0.5, dec_v=0.5, min_speed=0.1)
    skid = RobotLimits(v_min=-0.5, dec_v=0.5)
    assert speed_window(0.08, car, 0.1)[0] == pytest.approx(-0.05)
    assert speed_window(0.08, skid, 0.1)[0] == pytest.approx(0.03)
    assert speed_window(-0.08, car, 0.1)[1] == pytest.approx(0.1)
    assert speed_window(0.3, car, 0.1) == pytest.approx((0.25, 0.4))        # a real roll: unchanged
    assert as_stopped(0.06, -0.5, car) == 0.0 and as_stopped(0.06, 0.5, car) == 0.06


def test_a_nudge_closed_on_its_side_shifts_less_and_never_onto_the_track_course():
    """A walker comes head-on along the path, its course 0.6 m right of it; a wall 1.2 m left of
    the path leaves room for only part of the full left shift. The nudge shifts left as far as the
    wall allows along the walker's course, and back to the path beyond: the rover passes clear of
    the walker's disc. (It used to mirror the full
    left shift to the right when the left was not free, 1 m right: onto the walker's course, which
    made the firmware car weave and stop in the walker's way.)"""
    from types import SimpleNamespace

    from rovernav.control.local import _nudge_candidates, nudge
    from rovernav.maps import OccupancyGrid
    res = 0.05
    occ = np.zeros((200, 400), bool)
    occ[int(6.2 / res):, :] = True                      # the wall: 1.2 m left of the path (y = 5)
    grid = OccupancyGrid(occ, res)
    path = np.array([[1.0, 5.0], [19.0, 5.0]])
    walker = SimpleNamespace(ids=np.array([7]), pos=np.array([[8.0, 4.4]]), vel=np.array([[-0.4, 0.0]]),
                             radius=np.array([0.3]), pos_cov=np.eye(2)[None] * 0.01)
    r, margin = 0.35, 0.5
    sides: dict = {}
    moved, carrot, shift = nudge(path, (3.0, 5.0), walker, grid, r, 7.0, 2.0, margin, 2.0, sides, (2.0, 5.0), 0.25)
    full = 0.3 + r + 2.0 * 0.1 + margin - 0.6           # the shift that clears the walker by the margin
    assert sides == {7: 1.0}                            # the rover is left of the walker: it passes on the left
    assert 0.0 < shift < full                           # left, less than in the open (the wall)
    course = (moved[:, 0] >= 8.0 - 0.4 * 7.0) & (moved[:, 0] <= 8.0)
    assert np.all(moved[course, 1] > 4.4 + 0.3 + r)     # clear of the walker's course: no contact
    assert moved[-1, 1] == pytest.approx(5.0)           # and back on the path past it (the taper)
    assert grid.distance_field[grid.world_to_cell(*carrot)] > r
    # the same walker in the open: the full shift
    _, _, open_shift = nudge(path, (3.0, 5.0), walker, OccupancyGrid(np.zeros_like(occ), res), r, 7.0, 2.0, margin,
                             2.0, {}, (2.0, 5.0), 0.25)
    assert open_shift == pytest.approx(full)
    # the other side is tried with its own shift, past the far side of the course, never a
    # mirrored one that ends on it
    cands = _nudge_candidates(full, -0.6, full + 0.6, 0.3 + r, 2.0)
    assert all(c > 0.0 or c <= -(0.6 + 0.3 + r) + 1e-9 for c in cands)


def test_an_evasion_takes_a_gap_that_is_enough_with_the_most_room_not_the_fastest_flight():
    """Of the admissible samples, the evasion wants the largest predicted gap to the tracks, but
    only up to EVADE_GAP_M: beyond it the one clearest of the map wins, then the slowest. (The
    largest gap alone was the fastest flight: 1 m/s toward a post on the firmware.)"""
    from types import SimpleNamespace

    from rovernav.control.local import EVADE_GAP_M, _evasion_pick
    V = np.array([1.0, 0.3, -0.2, 0.5, 0.0])
    ev = SimpleNamespace(admissible=np.array([True, True, True, True, False]),
                         dynamic=np.array([1.4, EVADE_GAP_M + 0.1, EVADE_GAP_M, 0.9, 3.0]),
                         clearance=np.array([0.05, 0.3, 0.3, 0.3, 0.3]))
    assert _evasion_pick(ev, V) == 2        # enough gap, the most room, the slowest (not the inadmissible 4)
    ev.dynamic = np.array([0.2, 0.35, 0.3, 0.1, 3.0])
    assert _evasion_pick(ev, V) == 1        # none gets enough: the largest gap


def _walk_then_stand(ctl, grid, path, stand_s=3.0):
    """A walker crosses at 0.8 m/s for 3 s toward +x, then stands at (7.4, 10); the rover, 4 m
    away, holds still beside ``path``. Returns the commands of each 0.1 s period."""
    from rovernav.tracking import Tracks
    ctl.set_path(np.asarray(path, float), 0.0)
    st = RobotState(path[0][0], path[0][1], -math.pi / 2, 0.0, 0.0)
    cmds = []
    for i in range(int((3.0 + stand_s) / 0.1)):
        t = i * 0.1
        x = 5.0 + 0.8 * min(t, 3.0)
        v = 0.8 if t < 3.0 else 0.0
        tr = Tracks(ids=np.array([7]), pos=np.array([[x, 10.0]]), vel=np.array([[v, 0.0]]),
                    pos_cov=np.eye(2)[None] * 0.01, radius=np.array([0.3]), t=t)
        cmds.append(ctl.step(t, st, grid, tr))
    return cmds


def test_a_walker_who_stopped_mid_crossing_keeps_the_way_ahead_of_him():
    """A track that walked and stopped (parked) goes on the way it went, as a person waiting in
    the middle of a crossing does: the stretch ahead of it it covers in ``parked_resume_s`` at its
    pace before is kept out like the track itself, near the rover. A path in front of him is
    replanned around (the discs ahead are in ``parked_discs``), a path behind him is not, nor one
    in front of him 7 m from the rover; with the rule off the path in front is not either (stopgo seed 130 in the firmware-like car suite: he walked into
    the car that passed 1 m in front of him when he went on)."""
    n = 80
    text = "; resolution = 0.25\n" + "\n".join("#" * n if r in (0, n - 1) else "#" + "." * (n - 2) + "#"
                                               for r in range(n))
    grid = parse_text_grid(text)
    front = [(9.0, 12.0), (9.0, 6.0)]          # 1.6 m east of where he stands: on his way
    behind = [(5.8, 12.0), (5.8, 6.0)]         # 1.6 m west: where he came from
    far = [(9.0, 17.0), (9.0, 6.0)]            # on his way, but the rover still 7 m from it
    ctl = LocalController(LIM)
    cmds = _walk_then_stand(ctl, grid, front)
    discs = ctl.parked_discs()
    assert len(discs) == 3                     # the track and two discs along his way
    ahead = discs[1:]
    assert np.allclose(ahead[:, 1], 10.0) and np.all(ahead[:, 0] > 7.4)
    assert ahead[:, 0].max() == pytest.approx(7.4 + 0.8 * 1.5, abs=0.15)
    assert any(c.replan and "parked obstacle 7" in c.reason for c in cmds)
    cmds = _walk_then_stand(LocalController(LIM), grid, behind)
    assert not any(c.replan and "parked obstacle" in c.reason for c in cmds)
    off = LocalController(LIM, recovery=RecoveryConfig(parked_resume_s=0.0))
    cmds = _walk_then_stand(off, grid, front)
    assert len(off.parked_discs()) == 1
    assert not any(c.replan and "parked obstacle" in c.reason for c in cmds)
    # farther than parked_resume_near_m from the rover he will have gone on by the time it is there
    ctl = LocalController(LIM)
    cmds = _walk_then_stand(ctl, grid, far)
    assert len(ctl.parked_discs()) == 1
    assert not any(c.replan and "parked obstacle" in c.reason for c in cmds)
    for k, bad in (("parked_resume_s", -1.0), ("parked_resume_near_m", 0.0)):
        with pytest.raises(ValueError, match=k):
            RecoveryConfig(**{k: bad})


def _pace(ctl, grid, speed=0.4, beat=2.5, secs=30.0, stand_from=None):
    """A walker paces a ``beat`` m line at ``speed`` (0.1 s periods, turning on the spot at each
    end); from ``stand_from`` s on he stands where he is, his filtered position jittering by
    1 cm. The rover holds still 3 m off his line. Returns, per period, whether he was parked."""
    from rovernav.tracking import Tracks
    ctl.set_path(np.array([(5.0, 13.0), (12.0, 13.0)]), 0.0)
    st = RobotState(5.0, 13.0, 0.0, 0.0, 0.0)
    rng = np.random.default_rng(3)
    out, x = [], 5.0
    for i in range(int(secs / 0.1)):
        t = i * 0.1
        if stand_from is None or t < stand_from:
            s = (speed * t) % (2 * beat)
            x = 5.0 + (s if s <= beat else 2 * beat - s)
            v = speed if s <= beat else -speed
        else:
            v = 0.0
        jx, jy = rng.normal(0.0, 0.01, 2)
        tr = Tracks(ids=np.array([4]), pos=np.array([[x + jx, 10.0 + jy]]), vel=np.array([[v, 0.0]]),
                    pos_cov=np.eye(2)[None] * 0.01, radius=np.array([0.3]), t=t)
        ctl.step(t, st, grid, tr)
        out.append(bool(ctl.parked.any()))
    return out


def test_a_pacer_turning_at_the_end_of_his_beat_is_not_parked():
    """A walker who turns at the end of his beat stays within parked_radius_m of one spot for up
    to 3 s at 0.4 m/s, and is then walking back at his pace: he must not be marked parked
    (predicted standing, so never evaded; on the real skid firmware he walked through the
    standing rover, 0.64 m deep). Without the still test he is (at some turn: the anchor's
    place before the turn varies with the beat); a walker who really stops is marked no later
    than parked_after_s after he stopped, and stays marked."""
    n = 80
    text = "; resolution = 0.25\n" + "\n".join("#" * n if r in (0, n - 1) else "#" + "." * (n - 2) + "#"
                                               for r in range(n))
    grid = parse_text_grid(text)
    for beat in (2.5, 2.53, 2.62):
        assert not any(_pace(LocalController(LIM), grid, beat=beat))
    assert any(any(_pace(LocalController(LIM, recovery=RecoveryConfig(parked_still_m=0.0)), grid, beat=b))
               for b in (2.5, 2.53, 2.62))
    marks = _pace(LocalController(LIM), grid, secs=12.0, stand_from=8.5)    # mid-beat, walking
    first = marks.index(True) * 0.1
    assert 8.5 + 1.0 <= first <= 8.5 + 2.0 + 0.15
    assert all(marks[int(round(first / 0.1)):])
    with pytest.raises(ValueError, match="parked_still_m"):
        RecoveryConfig(parked_still_m=-0.1)
    with pytest.raises(ValueError, match="parked_still_s"):
        RecoveryConfig(parked_still_s=0.0)

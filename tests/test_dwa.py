import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rovernav.control import DWAConfig, RobotLimits, RobotState, dwa_step
from rovernav.maps import OccupancyGrid, parse_text_grid

LIM = RobotLimits()


def open_map(n=40, res=0.25):
    occ = np.zeros((n, n), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return OccupancyGrid(occ, res)


def obstacles(pos, vel, radius=0.3, sigma=0.05):
    pos = np.atleast_2d(np.asarray(pos, float))
    return SimpleNamespace(pos=pos, vel=np.atleast_2d(np.asarray(vel, float)),
                           radius=np.full(len(pos), radius), pos_cov=np.tile(np.eye(2) * sigma ** 2, (len(pos), 1, 1)))


def static_clear(grid, traj):
    r = np.floor((traj[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
    c = np.floor((traj[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
    return grid.distance_field[r, c] - LIM.radius - grid.resolution / 2


@settings(max_examples=40, deadline=None)
@given(st.floats(2.5, 7.5), st.floats(2.5, 7.5), st.floats(-math.pi, math.pi),
       st.floats(LIM.v_min, LIM.v_max), st.floats(-LIM.w_max, LIM.w_max),
       st.sampled_from(["classic", "paper", "full"]))
def test_window_and_admissibility(x, y, yaw, v, w, mode):
    grid = open_map()
    cfg = DWAConfig(mode=mode, n_v=9, n_w=15)
    obs = obstacles([[5.0, 5.0]], [[0.3, -0.2]])
    res = dwa_step(RobotState(x, y, yaw, v, w), (9.0, 9.0), (9.0, 9.0), grid, LIM, cfg, obs)
    if res.reason.startswith("no admissible"):
        assert res.v == 0.0 and res.w == 0.0
        return
    assert LIM.v_min - 1e-9 <= res.v <= LIM.v_max + 1e-9
    # slowing down brakes at dec_v, either way (a reverse that slows toward 0 too: the crowd
    # decision's ramps do, as the kernel's rollouts; found by this test, x = y = 5, v = -0.25)
    up = (LIM.dec_v if v < 0 else LIM.acc_v) * cfg.control_dt
    assert res.v >= v - LIM.dec_v * cfg.control_dt - 1e-9 and res.v <= v + up + 1e-9
    assert abs(res.w - w) <= max(LIM.acc_w, LIM.dec_w) * cfg.control_dt + 1e-9
    assert (static_clear(grid, res.trajectory) > 0).all()
    if mode == "full" and not res.crowd:
        t = np.arange(len(res.trajectory)) * cfg.step_s
        pred = obs.pos[0] + t[:, None] * obs.vel[0]
        gap = np.hypot(*(res.trajectory[:, :2] - pred).T) - 0.3 - LIM.radius - cfg.sigma_k * 0.05
        gap0 = math.hypot(x - 5.0, y - 5.0) - 0.3 - LIM.radius - cfg.sigma_k * 0.05
        if gap0 > 0:
            assert (gap > 0).all()
        else:       # started inside the inflated disc: no step closer than the start
            assert (gap >= gap0 - 1e-3 - 1e-9).all()


def test_stops_when_boxed_in():
    grid = parse_text_grid("; resolution = 0.25\n" + "\n".join(["#######"] + ["#.....#"] * 3 + ["#######"]))
    res = dwa_step(RobotState(0.875, 0.625, 0.0, 0.5, 0.0), (5.0, 0.6), (5.0, 0.6), grid, LIM, DWAConfig())
    assert res.v == 0.0 and res.w == 0.0 and res.reason.startswith("no admissible")


def test_head_on_yields_or_swerves():
    grid = open_map(80, 0.25)
    state = RobotState(3.0, 10.0, 0.0, 0.8, 0.0)
    obs = obstacles([[7.0, 10.0]], [[-0.8, 0.0]])
    full = dwa_step(state, (17.0, 10.0), (17.0, 10.0), grid, LIM, DWAConfig(mode="full"), obs)
    assert full.reason == "ok"
    t = np.arange(len(full.trajectory)) * 0.1
    pred = obs.pos[0] + t[:, None] * obs.vel[0]
    assert (np.hypot(*(full.trajectory[:, :2] - pred).T) > 0.6).all()
    assert abs(full.w) > 0.05 or full.v < state.v     # swerves or slows
    # without the obstacle it drives straight at full speed
    free = dwa_step(state, (17.0, 10.0), (17.0, 10.0), grid, LIM, DWAConfig(mode="full"))
    assert free.v > state.v - 1e-9 and abs(free.w) < 0.05


def test_arrival_and_slowing():
    grid = open_map()
    res = dwa_step(RobotState(5.0, 5.0, 0.0, 0.1, 0.0), (5.1, 5.0), (5.1, 5.0), grid, LIM, DWAConfig())
    assert res.reason == "arrived" and res.v == 0.0
    near = dwa_step(RobotState(5.0, 5.0, 0.0, 1.0, 0.0), (5.6, 5.0), (5.6, 5.0), grid, LIM, DWAConfig())
    assert near.v < 1.0


def test_bad_config():
    with pytest.raises(ValueError, match="mode"):
        DWAConfig(mode="fancy")
    with pytest.raises(ValueError):
        RobotLimits(v_min=0.5)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_compiled_evaluation_equals_numpy_reference(seed):
    """The compiled rollout check classifies every sample as the plain numpy tensor version does."""
    from bench.dwa import numpy_admissible, scene
    from rovernav.control.dwa import evaluate_samples

    grid, obs = scene(seed % 7)
    rng = np.random.default_rng(seed)
    state = RobotState(15 + rng.normal(0, 1), 15 + rng.normal(0, 1), rng.uniform(-3, 3), rng.uniform(0, 1), 0.0)
    if seed % 2:
        # a crowd: 8 tracks within 0.8-3.5 m (where the kernel leaves out the tracks that cannot
        # come nearer than the nearest one is now)
        ang = rng.uniform(-math.pi, math.pi, 8)
        obs.pos[:8] = np.column_stack([state.x + rng.uniform(0.8, 3.5, 8) * np.cos(ang),
                                       state.y + rng.uniform(0.8, 3.5, 8) * np.sin(ang)])
    V = rng.uniform(LIM.v_min, LIM.v_max, 300)
    W = rng.uniform(-LIM.w_max, LIM.w_max, 300)
    cfg = DWAConfig(mode="full", extend_s=0.0)     # the reference covers the horizon only
    ev = evaluate_samples(state, V, W, (27.0, 27.0), grid, LIM, cfg, obs)
    ref, gap = numpy_admissible(state, V, W, grid, obs, cfg, LIM)
    assert (ev.admissible == ref).all()
    both = ev.admissible & (gap < cfg.dynamic_cap_m)
    assert np.allclose(ev.dynamic[both], gap[both], atol=1e-6)


def exact_clearance(grid, pts):
    """Exact distance from each point to the nearest occupied cell square, minus the robot radius
    (brute force over every occupied cell: the referee's geometry)."""
    rr, cc = np.nonzero(grid.occupied)
    x0 = grid.origin[0] + cc * grid.resolution
    y0 = grid.origin[1] + rr * grid.resolution
    dx = np.maximum(np.maximum(x0[None] - pts[:, :1], pts[:, :1] - (x0[None] + grid.resolution)), 0.0)
    dy = np.maximum(np.maximum(y0[None] - pts[:, 1:2], pts[:, 1:2] - (y0[None] + grid.resolution)), 0.0)
    return np.hypot(dx, dy).min(axis=1) - LIM.radius


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000))
def test_admissible_means_no_contact_anywhere_on_the_arc(seed):
    """Every trajectory the kernel admits keeps the robot's disc off every obstacle square along
    the whole continuous arc (sampled 20 times finer than the kernel), whatever the rover's
    offset inside its cell: the check is a lower bound, not an estimate."""
    from rovernav.control.dwa import evaluate_samples
    rng = np.random.default_rng(seed)
    occ = np.zeros((40, 40), bool)
    for _ in range(12):
        r, c = rng.integers(0, 36, 2)
        occ[r:r + rng.integers(1, 5), c:c + rng.integers(1, 5)] = True
    grid = OccupancyGrid(occ, 0.25, (0.0, 0.0))
    free = np.argwhere(grid.distance_field > LIM.radius + 0.5)
    r, c = free[rng.integers(len(free))]
    x = (c + rng.uniform()) * 0.25
    y = (r + rng.uniform()) * 0.25
    state = RobotState(x, y, rng.uniform(-math.pi, math.pi), rng.uniform(0, 1), 0.0)
    V = rng.uniform(LIM.v_min, LIM.v_max, 200)
    W = rng.uniform(-LIM.w_max, LIM.w_max, 200)
    cfg = DWAConfig(mode="classic")
    ev = evaluate_samples(state, V, W, (9.0, 9.0), grid, LIM, cfg, None)
    t = np.linspace(0.0, cfg.horizon_s, int(round(cfg.horizon_s / cfg.step_s)) * 20 + 1)
    for v, w in zip(V[ev.admissible], W[ev.admissible]):
        th = state.yaw + w * t
        if abs(w) < 1e-9:
            px, py = x + v * t * math.cos(state.yaw), y + v * t * math.sin(state.yaw)
        else:
            px = x + v / w * (np.sin(th) - math.sin(state.yaw))
            py = y - v / w * (np.cos(th) - math.cos(state.yaw))
        assert exact_clearance(grid, np.column_stack([px, py])).min() > 0.0, (v, w)


def test_the_static_bound_reads_the_cell_centres_around_the_rover_not_only_its_own():
    """A passage 0.9 m wide at 0.1 m cells, the rover 0.6 m across, 0.05 m off the centre line
    (on a cell edge): 0.1 m to spare on the near side. From its own cell's centre alone the bound
    lost up to a half diagonal more (0.14 m in all) and saw no room at all: a car, which cannot
    shift sideways, stood in front of such passages (narrow worlds, car). With the best of the
    four centres around it the straight run through is admissible; an arc into the wall is not.
    (The speed margin is off here: the bound is what is tested.)"""
    from rovernav.control.dwa import evaluate_samples
    occ = np.zeros((100, 100), bool)
    occ[40:60, 40:45] = True                 # walls x 4.0-4.5 and 5.4-5.9, y 4-6 m
    occ[40:60, 54:59] = True
    grid = OccupancyGrid(occ, 0.1, (0.0, 0.0))
    lim = RobotLimits(radius=0.3)
    st_ = RobotState(5.0, 3.5, math.pi / 2, 0.5, 0.0)
    V = np.full(2, 0.5)
    W = np.array([0.0, -0.3])                # straight through; a right turn into the wall
    ev = evaluate_samples(st_, V, W, (5.0, 9.0), grid, lim, DWAConfig(mode="classic", wall_margin_s=0.0))
    assert list(ev.admissible) == [True, False]
    assert 0.0 < ev.clearance[0] <= 0.1 + 1e-9


def test_a_rollout_keeps_a_margin_to_the_map_that_grows_with_its_speed():
    """A wall 0.15 m beyond the radius alongside a straight run (the bound, less half a cell's
    diagonal and half a step, 0.05-0.07 m): at 1 m/s the 0.1 s margin (0.1 m once 0.1 m is
    driven) rules the run out, at 0.2 m/s (0.02 m) it is admissible; without the margin both
    are. Where the rover is already short of the margin its speed asks for, no step may lack
    more. The clearance critic reads the bound without the margin. A start within the bound
    keeps the rule "no closer than now"."""
    from rovernav.control.dwa import evaluate_samples
    occ = np.zeros((100, 100), bool)
    occ[:, 54:60] = True                     # a wall from x = 5.4 m
    grid = OccupancyGrid(occ, 0.1, (0.0, 0.0))
    lim = RobotLimits(radius=0.3, v_max=1.0, dec_v=1.0)
    st_ = RobotState(4.95, 1.0, math.pi / 2, 0.0, 0.0)   # 0.15 m beyond the radius from the wall
    V = np.array([1.0, 0.2])
    W = np.zeros(2)
    on = evaluate_samples(st_, V, W, (5.0, 9.0), grid, lim, DWAConfig(mode="classic"))
    off = evaluate_samples(st_, V, W, (5.0, 9.0), grid, lim, DWAConfig(mode="classic", wall_margin_s=0.0))
    assert list(off.admissible) == [True, True]
    assert list(on.admissible) == [False, True]
    bare = evaluate_samples(st_, V, W, (5.0, 9.0), grid, lim, DWAConfig(mode="classic"), margin=False)
    assert list(bare.admissible) == [True, True]
    assert on.clearance[1] == pytest.approx(off.clearance[1])
    # already at 1 m/s there (short of its margin): no step may lack more. Slowing to a stop or
    # holding along the wall are admissible, speeding up or turning toward the wall are not
    lim2 = RobotLimits(radius=0.3, v_max=1.5, dec_v=1.0, acc_v=1.0, w_max=1.0)
    ramp = evaluate_samples(replace(st_, v=1.0), np.array([0.0, 1.0, 1.5, 1.0]), np.array([0.0, 0.0, 0.0, -0.3]),
                            (5.0, 9.0), grid, lim2, DWAConfig(mode="classic"), ramp=np.ones(4, bool))
    assert list(ramp.admissible) == [True, True, False, False]
    # within the bound already (0.02 m beyond the radius): along the wall is "no closer", admissible
    tight = evaluate_samples(RobotState(5.08, 1.0, math.pi / 2, 0.0, 0.0), V, W, (5.0, 9.0), grid, lim,
                             DWAConfig(mode="classic"))
    assert list(tight.admissible) == [True, True]
    # the decisions keep the margin where any sample keeps it, and judge on the bare bound where
    # none does (an arc clear of the radius beats the straight stop of "no admissible")
    from rovernav.control.dwa import evaluate_kept
    assert list(evaluate_kept(st_, V, W, (5.0, 9.0), grid, lim, DWAConfig(mode="classic")).admissible) == [False, True]
    fast = evaluate_kept(st_, V[:1], W[:1], (5.0, 9.0), grid, lim, DWAConfig(mode="classic"))
    assert list(fast.admissible) == [True]
    with pytest.raises(ValueError, match="wall_margin_s"):
        DWAConfig(wall_margin_s=-0.1)


def test_the_maps_edge_is_an_obstacle_for_the_local_planner_and_the_planner():
    from rovernav.control.dwa import evaluate_samples
    from rovernav.errors import InObstacle
    from rovernav.planning import PlanningMap, PlannerConfig, plan
    grid = OccupancyGrid(np.zeros((40, 40), bool), 0.25)          # 10 m, no walls drawn
    df = grid.distance_field
    assert np.isfinite(df).all() and df[0, 20] == pytest.approx(0.25) and df[20, 20] == pytest.approx(5.0)
    # driving along the edge 0.1 m inside it: every arc that keeps the disc in the map is
    # admissible, none that lets it cross the edge
    fine = OccupancyGrid(np.zeros((200, 200), bool), 0.05)
    st_ = RobotState(5.0, LIM.radius + 0.2, 0.0, 0.5, 0.0)
    V = np.full(3, 0.5)
    W = np.array([0.3, 0.0, -0.3])                                  # away, along, toward the edge
    ev = evaluate_samples(st_, V, W, (9.0, 1.0), fine, LIM, DWAConfig())
    assert list(ev.admissible) == [True, True, False]
    with pytest.raises(InObstacle):                                 # the disc would cross the edge
        plan(PlanningMap(grid, LIM.radius), (5.0, 5.0), (5.0, 0.1), PlannerConfig())
    path = plan(PlanningMap(grid, LIM.radius), (1.0, 1.0), (9.0, 1.0), PlannerConfig()).waypoints_xy
    assert (np.asarray(path)[:, 1] >= LIM.radius).all()


def test_a_carrot_within_reach_is_approached_not_stood_before():
    """A carrot 0.9 m ahead, just short of a block's corner (the path turns behind it): every
    fast rollout passes the carrot, and with the end-point heading critic standing still scored
    best (v = 0.004 before). The progress toward it is scored instead: the rover drives on."""
    rows = [["."] * 80 for _ in range(80)]
    for r in range(45, 80):
        for c in range(36, 44):
            rows[r][c] = "#"
    grid = parse_text_grid("; resolution = 0.1\n" + "\n".join("".join(r) for r in rows[::-1]))
    for st_, carrot in ((RobotState(3.0, 4.0, 0.3, 0.0, 0.0), (3.9, 4.25)),
                        (RobotState(3.0, 4.2, 0.0, 0.0, 0.0), (3.8, 4.1))):
        res = dwa_step(st_, carrot, (8.0, 4.0), grid, LIM, DWAConfig(mode="full"))
        assert res.reason == "ok" and res.v > 0.05, res


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["skid", "car"]), st.sampled_from([0.0, 0.36, 0.8]))
def test_ramp_rollouts_are_the_reference_ramps(seed, steering, stop_lag):
    """A target sample's compiled rollout ends where :func:`ramp_rollout` does: velocities
    moving toward the target at the acceleration limits, a car's yaw rate held to |v| / R, and
    with a stop lag the speed lagging that demand."""
    from rovernav.control.dwa import evaluate_samples, ramp_rollout
    rng = np.random.default_rng(seed)
    lim = RobotLimits(steering=steering, stop_lag_s=stop_lag)
    grid = open_map(160)
    state = RobotState(20 + rng.normal(), 20 + rng.normal(), rng.uniform(-3, 3), rng.uniform(lim.v_min, lim.v_max),
                       rng.uniform(-lim.w_max, lim.w_max))
    if lim.is_car:
        state.w = float(np.clip(state.w, -lim.w_limit(state.v), lim.w_limit(state.v)))
    V = rng.uniform(lim.v_min, lim.v_max, 50)
    W = rng.uniform(-lim.w_max, lim.w_max, 50)
    cfg = DWAConfig(mode="full")
    ev = evaluate_samples(state, V, W, (30.0, 30.0), grid, lim, cfg, None, ramp=np.ones(50, bool))
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    for k in range(50):
        ref = ramp_rollout(state, V[k], W[k], n_t, cfg.step_s, lim)[-1]
        assert np.allclose(ev.end[k, :2], ref[:2], atol=1e-9)
        assert abs(math.remainder(ev.end[k, 2] - ref[2], 2 * math.pi)) < 1e-9


def test_a_skid_rovers_rollout_lags_its_demand_speeding_up_too():
    """A skid-steer rover's yaw rate turns it at the speed it has: speeding up behind its
    demand (ArduPilot's skid frame, 0.23 s) it turns tighter than the arc at the demand. Its
    rollout, told the lag, lags speeding up too, and follows the stub's firmware-fitted skid
    (integrator off: a first-order lag) from rest into a turn closer than taking the speed at
    the demand (a car's rule: its steering sets the curvature at any speed): 0.14 against 0.23 m
    at worst over 3 s. (The rest is the yaw rate's own lag, which no rollout models.)"""
    from pathlib import Path

    from rovernav.control import _dwa_kernel as K
    from rovernav.control.dwa import ramp_rollout
    from sitl.scenario import load_scenario
    from sitl.world import Rover
    spec = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "probe_skid.toml").rover
    spec = replace(spec, speed_i=0.0, brake_lag_s=0.0, start=(0.0, 0.0, 0.0))
    lim = RobotLimits(steering="skid", v_max=1.0, w_max=1.0, acc_v=spec.acc_v, dec_v=spec.dec_v,
                      acc_w=spec.acc_w, dec_w=spec.dec_w, stop_lag_s=spec.lag_s)
    r = Rover(spec)
    r.command(0.8, 0.8)
    truth = []
    for _ in range(150):                            # 3 s in 0.02 s steps
        r.step(0.02)
        truth.append((r.x, r.y))
    truth = np.array(truth[9::10])                   # at 0.2 s, 0.4 s, ...
    st0 = RobotState(0.0, 0.0, 0.0, 0.0, 0.0, None, 0.0)
    told = ramp_rollout(st0, 0.8, 0.8, 15, 0.2, lim)[1:, :2]
    as_car = K.ramp_rollout(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8, 0.8, 15, 0.2, lim.acc_v, lim.dec_v,
                            lim.acc_w, lim.dec_w, lim.w_max, 0.0, lim.stop_lag_s, False)[1:, :2]
    e_told = np.hypot(*(told - truth).T).max()
    e_car = np.hypot(*(as_car - truth).T).max()
    print(f"largest error over 3 s: lagging {e_told:.3f} m, at the demand {e_car:.3f} m")
    assert e_told < 0.65 * e_car, (e_told, e_car)


@pytest.mark.parametrize("steering", ["skid", "car"])
def test_with_a_stop_lag_every_rollout_coasts_as_the_vehicle_does(steering):
    """A vehicle that coasts after a stop (limits.stop_lag_s): the rollouts' stop rolls
    v^2 / (2 dec_v) + v lag (within the steps' discretization), and the window's samples are
    such ramps too (none holds a new speed from the start)."""
    from rovernav.control.dwa import evaluate_samples, ramp_rollout
    lag = 0.8
    lim = RobotLimits(steering=steering, stop_lag_s=lag)
    st_ = RobotState(10.0, 10.0, 0.0, 1.0, 0.0)
    cfg = DWAConfig(mode="full")
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    rolled = ramp_rollout(st_, 0.0, 0.0, 100, cfg.step_s, lim)[-1, 0] - st_.x      # until it stands
    free = ramp_rollout(st_, 0.0, 0.0, 100, cfg.step_s, RobotLimits(steering=steering))[-1, 0] - st_.x
    assert rolled - free == pytest.approx(lag * st_.v, abs=0.02)
    assert free == pytest.approx(1.0 / (2 * lim.dec_v), abs=0.06)
    # a held arc at the slowest speed of the window against the lagged ramp to it
    grid = open_map(160)
    v_lo = st_.v - lim.dec_v * cfg.control_dt
    ev = evaluate_samples(st_, np.array([v_lo]), np.array([0.0]), (30.0, 10.0), grid, lim, cfg, None)
    ev0 = evaluate_samples(st_, np.array([v_lo]), np.array([0.0]), (30.0, 10.0), grid,
                           RobotLimits(steering=steering), cfg, None)
    ref = ramp_rollout(st_, v_lo, 0.0, n_t, cfg.step_s, lim)[-1]
    assert np.allclose(ev.end[0, :2], ref[:2], atol=1e-9)
    assert ev.end[0, 0] > ev0.end[0, 0]              # the lagged speed stays above v_lo longer


def test_a_lagging_vehicle_brakes_from_its_demand_not_from_its_speed():
    """With a stop lag the vehicle is faster than its demand while it slows down. The window's
    speeds are reached from the demand (the last command sent), and the rollouts' ramp starts
    at it: a window around the measured speed sent, every period, one period's deceleration
    below the lagging speed, and the demand never fell faster than the speed did (the
    firmware-fitted car into a wall of the narrow world; the firmware's skid frame, 0.23 s
    behind, braked at about 0.12 of its 1 m/s^2 and drove on toward a walker who had turned back).
    Without a lag the demand is not used (eq. 5's window around the measured speed)."""
    from rovernav.control.dwa import demand_speed, evaluate_samples, ramp_rollout, speed_window
    steering = "car"
    lim = RobotLimits(steering=steering, stop_lag_s=0.7)
    cfg = DWAConfig(mode="full")
    slowing = RobotState(10.0, 10.0, 0.0, 0.74, 0.0, v_demand=0.45)
    assert demand_speed(slowing, lim) == 0.45
    assert demand_speed(slowing, RobotLimits(steering=steering)) == 0.74
    assert demand_speed(slowing, RobotLimits(steering="skid", stop_lag_s=0.25)) == 0.45
    assert demand_speed(slowing, RobotLimits(steering="skid")) == 0.74
    assert demand_speed(RobotState(10.0, 10.0, 0.0, 0.74, 0.0), lim) == 0.74     # no demand known
    v_lo, _ = speed_window(demand_speed(slowing, lim), lim, cfg.control_dt)
    assert v_lo == pytest.approx(0.45 - lim.dec_v * cfg.control_dt)
    # the stop rolled out from the demand: the speed still lags, from 0.74 m/s, but the demand
    # ramps down from 0.45 m/s, so it stops shorter than from a demand at the measured speed
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    stop = ramp_rollout(slowing, 0.0, 0.0, n_t, cfg.step_s, lim)
    late = ramp_rollout(replace(slowing, v_demand=None), 0.0, 0.0, n_t, cfg.step_s, lim)
    assert stop[1, 0] - slowing.x == pytest.approx(late[1, 0] - slowing.x, abs=0.03)   # the same speed now
    assert late[-1, 0] - stop[-1, 0] > 0.05
    # the kernel rolls the window's samples out the same way
    ev = evaluate_samples(slowing, np.array([0.0]), np.array([0.0]), (30.0, 10.0), open_map(160), lim, cfg, None)
    assert np.allclose(ev.end[0, :2], stop[-1, :2], atol=1e-9)
    # dwa_step: the command is within one period of the demand (0.45-0.7 m/s), where the
    # window around the measured speed held 0.75-1.0 m/s
    occ = np.zeros((40, 160), bool)
    occ[:, 150:] = True
    st_ = RobotState(10.0, 2.0, 0.0, 0.9, 0.0, v_demand=0.6)
    res = dwa_step(st_, (14.0, 2.0), (14.0, 2.0), OccupancyGrid(occ, 0.1), lim, cfg)
    assert res.reason == "ok" and 0.45 - 1e-9 <= res.v <= 0.7 + 1e-9, res


def test_with_a_stop_lag_the_goal_approach_slows_down_earlier():
    from rovernav.control.dwa import top_speed
    cfg = DWAConfig(mode="full")
    st_ = RobotState(0.0, 0.0, 0.0, 1.0, 0.0)
    for d in (0.5, 1.0, 1.2):
        plain = top_speed(st_, (d, 0.0), RobotLimits(), cfg)
        lagged = top_speed(st_, (d, 0.0), RobotLimits(stop_lag_s=0.6), cfg)
        assert lagged < plain
        v = lagged - 0.05                                  # the stop from it ends in the ring's middle
        assert v * v / RobotLimits().dec_v + 0.6 * v == pytest.approx(d - 0.5 * cfg.goal_tolerance_m, abs=1e-9)


def _crowd(rng, n, state, speed=1.0):
    ang = rng.uniform(-math.pi, math.pi, n)
    dist = rng.uniform(0.8, 3.5, n)
    pos = np.column_stack([state.x + dist * np.cos(ang), state.y + dist * np.sin(ang)])
    head = rng.uniform(-math.pi, math.pi, n)
    vel = speed * rng.uniform(0.3, 1.0, n)[:, None] * np.column_stack([np.cos(head), np.sin(head)])
    return obstacles(pos, vel, radius=0.25, sigma=0.05)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000))
def test_in_a_crowd_the_rover_never_moves_toward_a_track_it_is_predicted_to_touch(seed):
    """The crowd decision may accept a track walking into the rover later, never the rover
    moving toward one it is predicted to touch within its braking time and slack (the track's
    disc grown with the prediction's age)."""
    from rovernav.control.dwa import ramp_rollout, ramp_step, rollout
    rng = np.random.default_rng(seed)
    grid = open_map(160)
    state = RobotState(20.0, 20.0, rng.uniform(-3, 3), rng.uniform(0.0, LIM.v_max), rng.uniform(-0.5, 0.5))
    obs = _crowd(rng, int(rng.integers(4, 12)), state)
    cfg = DWAConfig(mode="full", n_v=9, n_w=15)
    res = dwa_step(state, (30.0, 30.0), (30.0, 30.0), grid, LIM, cfg, obs)
    if not res.crowd:
        return
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    t = np.arange(n_t + 1) * cfg.step_s
    vt, wt = res.target
    # a window sample holds its arc from the start (braking time |v| / dec); a target beyond the
    # window (its command is the ramp's first step, not the target) ramps toward it and brakes
    # from the faster of the two
    window = (res.v, res.w) == (vt, wt)
    if window:
        traj = rollout(state, np.array([vt]), np.array([wt]), t)[0]
        v_at = np.full(n_t + 1, vt)
    else:
        traj = ramp_rollout(state, vt, wt, n_t, cfg.step_s, LIM)
        v_at = np.empty(n_t + 1)
        v, w = state.v, state.w
        for i in range(1, n_t + 1):
            v, w = ramp_step(v, w, vt, wt, LIM, cfg.step_s)
            v_at[i] = v
    heading = np.column_stack([np.cos(traj[:, 2]), np.sin(traj[:, 2])])
    commit = (abs(vt) if window else max(abs(vt), abs(state.v))) / LIM.dec_v + cfg.control_dt + cfg.commit_slack_s
    R = obs.radius + LIM.radius + cfg.sigma_k * 0.05
    for i in range(1, n_t + 1):
        if t[i] > commit:
            break
        pred = obs.pos + obs.vel * t[i]
        to = pred - traj[i, :2]
        d = np.hypot(to[:, 0], to[:, 1])
        touch = d <= R + cfg.contact_growth_mps * t[i]
        toward = v_at[i] * (to @ heading[i]) > cfg.fault_cos * abs(v_at[i]) * d + 1e-9
        assert not (touch & toward).any(), (i, t[i])


def test_a_rover_in_a_crowd_steps_out_of_a_walkers_way_instead_of_standing():
    """Pedestrians around the standing rover, one walking at it from behind: standing is not the
    answer (it walked into the standing rover); the rover moves off, forward."""
    grid = open_map(160)
    state = RobotState(20.0, 20.0, 0.0, 0.0, 0.0)
    pos = [[18.3, 20.0], [22.5, 23.0], [22.5, 17.0], [17.0, 23.5], [17.0, 16.5]]
    vel = [[1.0, 0.0], [0.0, 0.4], [0.0, -0.4], [-0.4, 0.0], [-0.4, 0.0]]
    res = dwa_step(state, (30.0, 20.0), (30.0, 20.0), grid, LIM, DWAConfig(mode="full"), obstacles(pos, vel, 0.25))
    assert res.crowd and res.reason == "ok"
    assert res.v > 0.05


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.sampled_from(["classic", "paper", "full"]), st.booleans(), st.booleans())
def test_score_kernel_equals_eq_16_17_in_numpy(seed, mode, bearing, with_path):
    """The compiled eq. 16-17 (each critic normalized by its sum over the admissible samples,
    weighted, summed, argmax) against the same in numpy, as dwa_step computed it before."""
    from rovernav.control import _dwa_kernel as K
    rng = np.random.default_rng(seed)
    S = int(rng.integers(1, 400))
    adm = rng.random(S) < rng.uniform(0.05, 1.0)
    V = rng.uniform(-0.3, 1.0, S)
    endx, endy, endyaw = rng.uniform(0, 10, S), rng.uniform(0, 10, S), rng.uniform(-4, 4, S)
    goal_d, clear, dyn = rng.uniform(0, 5, S), rng.uniform(-0.1, 1.0, S), rng.uniform(-0.5, 6.0, S)
    dyn[rng.random(S) < 0.2] = np.inf
    cx, cy, d_ref, cap = 5.0, 6.0, float(rng.uniform(0, 5)), float(rng.uniform(0.02, 0.3))
    cfg = DWAConfig(mode=mode)
    path_term = rng.uniform(0.1, 1.0, S) if with_path else np.zeros(0)
    w = np.array([cfg.heading, cfg.clearance, cfg.velocity, cfg.dynamic, cfg.path if with_path else 0.0])
    normed = np.zeros(5)
    best = K.score(adm, V, K.HEADING_BEARING if bearing else K.HEADING_PROGRESS, d_ref, cx, cy, endx, endy, endyaw,
                   goal_d, clear, cap, dyn, cfg.dynamic_cap_m, cfg.dynamic_offset_m, path_term, w, -0.3,
                   {"classic": K.MODE_CLASSIC, "paper": K.MODE_PAPER, "full": K.MODE_FULL}[mode], normed)
    if bearing:
        e = (np.arctan2(cy - endy, cx - endx) - endyaw + math.pi) % (2 * math.pi) - math.pi
        heading = math.pi - np.abs(e)
    else:
        heading = np.maximum(d_ref - goal_d, 0.0)
    terms = [heading, np.maximum(np.minimum(clear, cap), 0.0), V + 0.3]
    if mode != "classic":
        g = np.maximum(np.minimum(dyn, cfg.dynamic_cap_m), 0.0)
        terms.append(g + cfg.dynamic_offset_m if mode == "full" else g)
    else:
        terms.append(np.zeros(S))
    terms.append(path_term if with_path else np.zeros(S))
    total = np.zeros(S)
    ref = []
    for k, f in enumerate(terms):
        s = f[adm].sum()
        nf = np.where(adm, f / s if s > 0 else 0.0, 0.0)
        ref.append(nf)
        total += w[k] * nf
    total[~adm] = -np.inf
    if not adm.any():
        assert best == -1
        return
    assert total[best] == pytest.approx(total.max(), rel=1e-12, abs=1e-15)
    for k in range(5):
        assert normed[k] == pytest.approx(ref[k][best], rel=1e-9, abs=1e-15)


def _worst_case_gap(c, u, gap, dec, lag, reaction, dt=1e-3):
    """The gap left when the rover, closing at c, sees the track turn straight at it (speed u)
    ``reaction`` s late, then ramps its speed demand down at dec while its speed follows the
    demand with a first-order lag of ``lag`` s; the track walks on at u until the rover stands
    (slower than 0.05 m/s: after that a contact is the track's doing)."""
    t, demand, v, left = 0.0, c, c, gap
    while v > 0.05:
        if t >= reaction:
            demand = max(demand - dec * dt, 0.0)
        v = v + (demand - v) * (dt / lag) if lag > 0 else demand
        left -= (v + u) * dt
        t += dt
    return left


@pytest.mark.parametrize("lag,reaction", [(0.0, 0.0), (0.7, 0.0), (0.7, 0.3), (0.36, 0.1)])
@pytest.mark.parametrize("u", [0.0, 0.5, 1.2])
@pytest.mark.parametrize("gap", [0.4, 1.0, 2.5])
def test_separation_speed_lets_the_rover_stop_before_a_track_that_turns_at_it(lag, reaction, u, gap):
    """At the separation speed (its 0.05 m/s slack off) the rover, braking as its vehicle does
    (the stop lag), stops before a track dead ahead that walks straight at it from now on, and
    the limit is tight where the stopping rule binds; it never closes the gap faster than in
    separation_time_s."""
    from rovernav.control.dwa import separation_speed
    lim = RobotLimits(stop_lag_s=lag, v_max=3.0)
    r = 0.3
    obs = obstacles([[lim.radius + r + gap, 0.0]], [[-u, 0.0]], radius=r)
    c = separation_speed(0.0, 0.0, 0.0, obs, lim, 1.5, reaction_s=reaction) - 0.05
    assert 0.0 <= c <= gap / 1.5 + 1e-12
    left = _worst_case_gap(c, u, gap, lim.dec_v, lag, reaction)
    assert left > -0.01
    if 0.05 < c < gap / 1.5 - 1e-9:   # the stop binds, not the separation time: tight (the rover's
        assert left < 0.01 + 0.05 * lag        # distance counts its roll below 0.05 m/s too)


def test_separation_speed_counts_the_speed_toward_each_track_and_the_stop_lag():
    from rovernav.control.dwa import separation_speed
    r = 0.3
    ahead = obstacles([[2.0, 0.0]], [[-0.5, 0.0]], radius=r)
    abeam = obstacles([[0.0, 2.0]], [[0.0, -0.5]], radius=r)
    behind = obstacles([[-2.0, 0.0]], [[0.5, 0.0]], radius=r)
    oblique = obstacles([[2.0 * math.cos(1.0), 2.0 * math.sin(1.0)]], [[0.0, 0.0]], radius=r)
    skid, car = RobotLimits(), RobotLimits(stop_lag_s=0.7)
    assert separation_speed(0, 0, 0, abeam, skid, 1.5) == math.inf
    assert separation_speed(0, 0, 0, behind, skid, 1.5) == math.inf
    # all of them count when not directional (the car's path follower)
    assert separation_speed(0, 0, 0, abeam, skid, 1.5, directional=False) < math.inf
    # a standing track at 60 degrees: the speed along the heading is capped at gap / T / cos(b)
    gap = 2.0 - r - skid.radius
    assert separation_speed(0, 0, 0, oblique, skid, 1.5) == pytest.approx(gap / 1.5 / math.cos(1.0) + 0.05)
    # a coasting vehicle keeps further away; a later look at the track further still
    assert separation_speed(0, 0, 0, ahead, car, 1.5) < separation_speed(0, 0, 0, ahead, skid, 1.5)
    assert separation_speed(0, 0, 0, ahead, car, 1.5, reaction_s=0.3) < separation_speed(0, 0, 0, ahead, car, 1.5)
    # without the stopping rule (the crowd decision's): the separation time alone
    assert separation_speed(0, 0, 0, ahead, car, 1.5, reaction_s=0.3, stop_rule=False) == \
        pytest.approx((2.0 - r - car.radius) / 1.5 + 0.05)
    # touching: a crawl
    touching = obstacles([[0.5, 0.0]], [[0.0, 0.0]], radius=r)
    assert separation_speed(0, 0, math.pi, touching, skid, 1.5) == pytest.approx(0.05)
    # the service's default is the local planner's
    from rovernav.service.config import DwaSection
    assert DwaSection().separation_reaction_s == DWAConfig().separation_reaction_s
    assert DwaSection().wall_margin_s == DWAConfig().wall_margin_s
    assert DwaSection().follow_clear == DWAConfig().follow_clear
    assert DwaSection().oncoming_clear == DWAConfig().oncoming_clear


def _leaves_room(capped: float, u: float, gap: float, offset: float, lim, r: float) -> None:
    """At the ``capped`` separation speed toward a track ``gap`` m ahead of the rover's disc,
    ``offset`` m off its heading line, walking at ``u``: the worst-case stop leaves the track's
    walk over clear_time (a right-angle turn in place and the rest of the contact distance plus
    FOLLOW_MARGIN_M) between them, tightly (or the rover stands where no speed leaves it)."""
    from rovernav.control.dwa import FOLLOW_MARGIN_M, clear_time, clear_time_car
    reach = r + lim.radius + FOLLOW_MARGIN_M
    room = u * float((clear_time_car(lim, [reach - offset], [u]) if lim.is_car else clear_time(lim, [reach - offset]))[0])
    px = lim.radius + r + gap
    d = math.hypot(px, offset)
    g, cb = d - r - lim.radius, px / d
    c = (capped - 0.05) * cb                  # the speed toward the track (the cap is along the heading)
    if g < u * 0.3 + room:
        assert c == pytest.approx(0.0, abs=1e-9)     # no room for it at any speed: the rover stands
    else:
        left = _worst_case_gap(c, u, g, lim.dec_v, 0.0, 0.3)
        assert room - 0.01 < left < room + 0.01 + 0.05 * 0.3     # tight: the stop binds here


def _rule_idle(obs, lim, **rule) -> bool:
    """The rule (follow= or oncoming=) leaves the separation speed as the stopping rule alone has it."""
    from rovernav.control.dwa import separation_speed
    return separation_speed(0.0, 0.0, 0.0, obs, lim, 1.5, reaction_s=0.3, **rule) == \
        separation_speed(0.0, 0.0, 0.0, obs, lim, 1.5, reaction_s=0.3)


def _lone_only(lim, r: float, u_walk: float, rule: str) -> None:
    """The DWA's top speed holds the rule for a walker on his own (2.5 m ahead at ``u_walk``
    along the heading): with another one walking nearby (a crowd's beginnings) the stopping
    rule alone."""
    from rovernav.control.dwa import RobotState, top_speed
    cfg, st = DWAConfig(), RobotState(0.0, 0.0, 0.0)
    lone = obstacles([[lim.radius + r + 2.5, 0.0]], [[u_walk, 0.0]], radius=r)
    two = obstacles([[lim.radius + r + 2.5, 0.0], [0.0, 2.5]], [[u_walk, 0.0], [0.0, 0.4]], radius=r)
    off = replace(cfg, **{rule: False})
    assert top_speed(st, (20.0, 0.0), lim, cfg, lone) < top_speed(st, (20.0, 0.0), lim, off, lone)
    assert top_speed(st, (20.0, 0.0), lim, cfg, two) == top_speed(st, (20.0, 0.0), lim, off, two)


@pytest.mark.parametrize("u", [0.4, 1.0])
@pytest.mark.parametrize("gap", [1.0, 2.0, 4.0])
@pytest.mark.parametrize("offset", [0.0, 0.4])
def test_separation_speed_behind_a_walker_leaves_room_to_get_out_of_his_way(u, gap, offset):
    """A skid-steer rover behind a track that walks away along its heading line: at the
    separation speed it can stop should the track turn back, and still has the track's walk over
    the time it needs to get out of its way (:func:`_leaves_room`). A track off that line, one
    walking toward the rover: the stopping rule alone; and only for a lone walker. A car (which
    cannot turn in place) leaves room for the arc that takes it off his line and the arc's reach
    toward him (:func:`clear_time_car`)."""
    from rovernav.control.dwa import FOLLOW_MARGIN_M, clear_time, clear_time_car, separation_speed
    lim, r = RobotLimits(v_max=3.0), 0.3
    ahead = obstacles([[lim.radius + r + gap, offset]], [[u, 0.0]], radius=r)
    plain = separation_speed(0.0, 0.0, 0.0, ahead, lim, 1.5, reaction_s=0.3)
    follow = separation_speed(0.0, 0.0, 0.0, ahead, lim, 1.5, reaction_s=0.3, follow=True)
    assert follow < plain
    _leaves_room(follow, u, gap, offset, lim, r)
    reach = r + lim.radius + FOLLOW_MARGIN_M
    aside = obstacles([[lim.radius + r + gap, reach + 0.05]], [[u, 0.0]], radius=r)
    toward = obstacles([[lim.radius + r + gap, offset]], [[-u, 0.0]], radius=r)
    assert _rule_idle(aside, lim, follow=True) and _rule_idle(toward, lim, follow=True)
    car = RobotLimits(v_max=3.0, steering="car")
    car_follow = separation_speed(0.0, 0.0, 0.0, ahead, car, 1.5, reaction_s=0.3, follow=True)
    assert car_follow < separation_speed(0.0, 0.0, 0.0, ahead, car, 1.5, reaction_s=0.3)
    _leaves_room(car_follow, u, gap, offset, car, r)
    assert _rule_idle(aside, car, follow=True) and _rule_idle(toward, car, follow=True)
    _lone_only(lim, r, 0.4, "follow_clear")
    _lone_only(car, r, 0.4, "follow_clear")
    # a car's arc: R (1 - cos theta) = d; beyond R a quarter turn and then straight on
    R = car.min_turn_radius
    th = math.acos(1.0 - 0.5 / R)
    assert float(clear_time_car(car, [0.5], [0.4])[0]) == pytest.approx(math.sqrt(2 * R * th / car.acc_v) + R * math.sin(th) / 0.4)
    assert float(clear_time_car(car, [R + 0.2], [0.4])[0]) == pytest.approx(
        math.sqrt(2 * (R * math.pi / 2 + 0.2) / car.acc_v) + R / 0.4)
    # the turn: ramped at acc_w up to w_max, then at w_max (a slower ramp takes longer)
    assert float(clear_time(RobotLimits(), [0.0])[0]) == pytest.approx(0.5 + (math.pi / 2 - 0.375) / 1.5)
    assert clear_time(RobotLimits(acc_w=1.0, dec_w=1.0), [0.5])[0] > clear_time(RobotLimits(), [0.5])[0]


@pytest.mark.parametrize("u", [0.4, 1.0])
@pytest.mark.parametrize("gap", [1.0, 2.0, 4.0])
@pytest.mark.parametrize("offset", [0.0, 0.4])
def test_separation_speed_toward_an_oncoming_walker_leaves_room_to_get_out_of_his_way(u, gap, offset):
    """A skid-steer rover with a track walking at it along its heading line (within 45 degrees of
    the line from the track to the rover): at the separation speed it can stop and still has the
    track's walk over clear_time between them, as behind a walker who turns back. A track that
    crosses the line and one coming at 60 degrees: the stopping rule alone; and only for a lone
    walker. A car: the arc off his line and its reach toward him (:func:`clear_time_car`)."""
    from rovernav.control.dwa import separation_speed
    lim, r = RobotLimits(v_max=3.0), 0.3
    px = lim.radius + r + gap
    head_on = obstacles([[px, offset]], [[-u, 0.0]], radius=r)
    plain = separation_speed(0.0, 0.0, 0.0, head_on, lim, 1.5, reaction_s=0.3)
    onc = separation_speed(0.0, 0.0, 0.0, head_on, lim, 1.5, reaction_s=0.3, oncoming=True)
    assert onc < plain
    assert _rule_idle(head_on, lim, follow=True)
    _leaves_room(onc, u, gap, offset, lim, r)
    a60 = math.radians(60.0)
    for vel in ([0.0, u], [-u * math.cos(a60), u * math.sin(a60)]):      # crossing; 60 degrees off
        assert _rule_idle(obstacles([[px, 0.0]], [vel], radius=r), lim, oncoming=True)
    car = RobotLimits(v_max=3.0, steering="car")
    car_onc = separation_speed(0.0, 0.0, 0.0, head_on, car, 1.5, reaction_s=0.3, oncoming=True)
    assert car_onc < separation_speed(0.0, 0.0, 0.0, head_on, car, 1.5, reaction_s=0.3)
    _leaves_room(car_onc, u, gap, offset, car, r)
    for vel in ([0.0, u], [-u * math.cos(a60), u * math.sin(a60)]):
        assert _rule_idle(obstacles([[px, 0.0]], [vel], radius=r), car, oncoming=True)
    _lone_only(lim, r, -0.4, "oncoming_clear")
    _lone_only(car, r, -0.4, "oncoming_clear")


@pytest.mark.parametrize("age", [0.1, 0.45])
@pytest.mark.parametrize("u", [0.4, 1.0])
@pytest.mark.parametrize("gap", [0.6, 1.5, 3.0])
def test_separation_speed_counts_how_far_a_track_is_predicted_on(age, u, gap):
    """A track predicted ``age`` s on from its last measurement, walking away (the service
    predicts the tracks to when its command takes effect), may have turned back at the rover
    instead: 2 u age nearer than predicted. At the separation speed the rover still stops before
    it. (On the predicted gap alone, a car followed a walker 0.3-0.5 m behind, at 0.25 m/s, and
    met them as they turned back.) Without ``age`` the track counts as just measured."""
    from rovernav.control.dwa import separation_speed
    lim = RobotLimits(stop_lag_s=0.5, v_max=3.0)
    r = 0.3
    walking_away = obstacles([[lim.radius + r + gap, 0.0]], [[u, 0.0]], radius=r)
    fresh = separation_speed(0.0, 0.0, 0.0, walking_away, lim, 1.5, reaction_s=0.3)
    walking_away.age = np.array([age])
    c = separation_speed(0.0, 0.0, 0.0, walking_away, lim, 1.5, reaction_s=0.3) - 0.05
    assert c + 0.05 < fresh
    walking_away.age = np.zeros(1)
    assert separation_speed(0.0, 0.0, 0.0, walking_away, lim, 1.5, reaction_s=0.3) == fresh
    if gap - 2 * u * age > 0:
        assert _worst_case_gap(max(c, 0.0), u, gap - 2 * u * age, lim.dec_v, 0.5, 0.3) > -0.01


def test_tracks_say_how_far_they_are_predicted_on():
    from rovernav.tracking import Detection, Tracker
    tr = Tracker()
    for k in range(6):
        tr.update(0.1 * k, [Detection(0.04 * k, 0.0, id="w")])
    assert tr.predict(0.95).age == pytest.approx([0.45])


def test_the_crowd_separation_time_is_its_own_parameter():
    """In a crowd only the separation time counts (the stopping rule is left out there); it is
    separation_time_s unless crowd_separation_s sets its own (0: none), and only in a crowd."""
    from rovernav.control.dwa import top_speed
    state = RobotState(0.0, 0.0, 0.0, 0.5, 0.0)
    ahead = obstacles([[1.5, 0.0]], [[0.0, 0.0]], radius=0.3)
    gap = 1.5 - 0.3 - LIM.radius
    far = (30.0, 0.0)
    same = top_speed(state, far, LIM, DWAConfig(mode="full"), ahead, stop_rule=False)
    assert same == pytest.approx(gap / 1.5 + 0.05)
    assert top_speed(state, far, LIM, DWAConfig(mode="full", crowd_separation_s=3.0), ahead,
                     stop_rule=False) == pytest.approx(gap / 3.0 + 0.05)
    assert top_speed(state, far, LIM, DWAConfig(mode="full", crowd_separation_s=0.0), ahead,
                     stop_rule=False) == LIM.v_max
    # outside a crowd the stopping rule and separation_time_s, as before
    assert top_speed(state, far, LIM, DWAConfig(mode="full", crowd_separation_s=0.0), ahead) == \
        top_speed(state, far, LIM, DWAConfig(mode="full"), ahead)
    with pytest.raises(ValueError, match="crowd_separation_s"):
        DWAConfig(crowd_separation_s=-1.0)


def _follow_a_walker_who_turns_back(seed: int, pace: bool, u: float = 0.43, lag: float = 0.0) -> tuple[float, float]:
    """A rover follows a walker down a line under the separation rule alone, its tracks from the
    real tracker (10 Hz detections, 0.05 m noise, 5 % missed); after 8 s the walker turns back
    at the rover at the same speed. Returns the gap when the rover stood (at a crawl, 0.05 m/s; -inf
    when the walker reached a rover still moving) and the rover's top following speed."""
    from rovernav.control.dwa import separation_speed
    from rovernav.tracking import Detection, Tracker, TrackerConfig
    rng = np.random.default_rng(seed)
    lim = RobotLimits(stop_lag_s=lag)
    tr = Tracker(TrackerConfig(meas_std_m=0.05))
    r, dt, turn = 0.3, 0.05, 8.0
    x_r, v, x_w, t = 0.0, 0.0, 2.0, 0.0
    demand, ramp, v_follow = 0.0, 0.0, 0.0
    while t < 20.0:
        vw = u if t < turn else -u
        if abs(round(t / 0.1) * 0.1 - t) < 1e-6 and rng.random() > 0.05:      # 10 Hz detections
            tr.update(t, [Detection(x_w + rng.normal(0, 0.05), rng.normal(0, 0.05), radius=r)])
        trk = tr.predict(t)
        if len(trk):
            if not pace:
                trk.pace = None
            demand = min(lim.v_max, separation_speed(x_r, 0.0, 0.0, trk, lim, DWAConfig().separation_time_s,
                                                     reaction_s=DWAConfig().separation_reaction_s))
        else:
            demand = min(lim.v_max, demand + lim.acc_v * dt)
        ramp = max(min(demand, ramp + lim.acc_v * dt), ramp - lim.dec_v * dt)    # the ramped demand
        v = v + (ramp - v) * (dt / lag) if lag > 0 else ramp                      # the speed loop's lag
        if t < turn:
            v_follow = max(v_follow, v)
        gap = x_w - x_r - r - lim.radius
        if t >= turn and v <= 0.06:      # the rule allows a 0.05 m/s crawl (a lag nears it from above)
            return gap, v_follow
        if gap <= 0.0:
            return -math.inf, v_follow
        x_r += v * dt
        x_w += vw * dt
        t += dt
    return math.inf, v_follow


def test_a_rover_following_a_walker_stops_before_the_walker_turns_back_into_it():
    """The separation rule counts a track's pace, not only its present velocity estimate. The
    estimate of a walker who turns back passes through zero for 0.3-0.5 s. On it alone the rule
    let the rover keep its speed into the returning walker (stopgo seed 84: a skid rover
    following at 0.55 m met the walker it followed; here seeds 25, 39 and 57 of 100 per speed
    met it without the pace, none of 300 with it). With the pace the rover stands before the gap
    closes while it still follows at a useful speed. (The rule alone, as here, is a speed cap:
    for a vehicle with a speed-loop lag it is the rollouts' stop that brakes, not this.)"""
    runs = [(0.43, s) for s in range(40)] + [(u, s) for u in (0.3, 0.8) for s in (25, 39, 57)]
    gaps = [_follow_a_walker_who_turns_back(s, pace=True, u=u) for u, s in runs]
    assert min(g for g, _ in gaps) > 0.0
    assert min(v for _, v in gaps) > 0.3            # it follows, not crawls
    assert _follow_a_walker_who_turns_back(39, pace=False, u=0.43)[0] < 0.0      # the premise
    assert _follow_a_walker_who_turns_back(25, pace=False, u=0.8)[0] < 0.0


def test_the_track_sigma_is_the_square_root_of_the_covariances_larger_eigenvalue():
    from rovernav.control.dwa import position_sigma
    rng = np.random.default_rng(3)
    A = rng.normal(size=(500, 2, 2)) * rng.uniform(0.01, 2.0, (500, 1, 1))
    cov = A @ A.transpose(0, 2, 1)
    cov[:50] = np.eye(2) * rng.uniform(0, 1, (50, 1, 1))          # isotropic ones, and a zero one
    cov[0] = 0.0
    ref = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
    assert np.allclose(position_sigma(cov), ref, rtol=1e-12, atol=1e-12)
    assert position_sigma(np.zeros((0, 2, 2))).shape == (0,)

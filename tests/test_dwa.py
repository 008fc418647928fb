import math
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
    assert res.v >= v - LIM.dec_v * cfg.control_dt - 1e-9 and res.v <= max(v + LIM.acc_v * cfg.control_dt, v - LIM.dec_v * cfg.control_dt) + 1e-9
    assert abs(res.w - w) <= max(LIM.acc_w, LIM.dec_w) * cfg.control_dt + 1e-9
    assert (static_clear(grid, res.trajectory) > 0).all()
    if mode == "full":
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

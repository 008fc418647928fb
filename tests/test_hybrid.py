"""Hybrid A* for cars: the paths it returns are drivable and collision-free, checked here
independently of the planner's own bounds (exact squares, integrated curvature)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rovernav.maps.grid import OccupancyGrid
from rovernav.planning.hybrid import HybridConfig, hybrid_astar

R = 0.9
RADIUS = 0.3


def _grid(occ: np.ndarray, res: float = 0.1) -> OccupancyGrid:
    return OccupancyGrid(occ, res, (0.0, 0.0))


def _exact_clearance(grid: OccupancyGrid, xy: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest occupied square or the map's border (brute force)."""
    occ = np.argwhere(grid.occupied)
    c = grid.cells_to_world(occ)
    h = grid.resolution / 2
    out = []
    x0, x1, y0, y1 = grid.extent
    for x, y in xy:
        dx = np.maximum(np.abs(c[:, 0] - x) - h, 0.0)
        dy = np.maximum(np.abs(c[:, 1] - y) - h, 0.0)
        out.append(min(float(np.hypot(dx, dy).min()) if len(c) else math.inf, x - x0, x1 - x, y - y0, y1 - y))
    return np.array(out)


def _check_drivable(p, start, goal, radius_of_curvature: float, tol: float) -> None:
    assert np.allclose(p.xy[0], start[:2]) and math.isclose(p.yaw[0], start[2])
    assert math.dist(p.xy[-1], goal) <= tol + 1e-9
    d = np.diff(p.xy, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    assert (seg < 0.2).all()                                  # densely sampled
    dyaw = np.abs((np.diff(p.yaw) + math.pi) % (2 * math.pi) - math.pi)
    assert (dyaw <= 1.001 * seg / radius_of_curvature + 1e-6).all()   # never tighter than the radius (chords)
    # the heading agrees with the direction of travel (forward along yaw, reverse against it)
    moving = seg > 1e-6
    travel = np.arctan2(d[:, 1], d[:, 0])
    along = np.where(p.direction[1:] > 0, p.yaw[1:], p.yaw[1:] + math.pi)
    err = np.abs((travel - along + math.pi) % (2 * math.pi) - math.pi)
    assert (err[moving] < 0.2).all()


def test_open_ground_goal_behind_a_car_gets_a_smooth_forward_turn():
    g = _grid(np.zeros((100, 100), bool))
    start, goal = (5.0, 5.0, math.pi / 2), (5.0, 2.0)
    cfg = HybridConfig(turn_radius=R, clearance=RADIUS + 0.1, reverse=False)
    p = hybrid_astar(g.distance_field, g.origin, g.resolution, start, goal, cfg)
    assert p is not None and p.cusps == 0 and (p.direction > 0).all()
    _check_drivable(p, start, goal, R, cfg.goal_tolerance_m)
    assert p.length_m < 3.0 + 2 * math.pi * R                # a loop, not a wander


def test_dead_end_lane_needs_reversing_and_is_refused_without_it():
    occ = np.zeros((40, 160), bool)
    occ[:12, :] = True                                       # a lane 1.6 m wide, closed at the east end
    occ[28:, :] = True
    occ[:, 150:] = True
    g = _grid(occ)
    start, goal = (14.0, 2.0, 0.0), (8.0, 2.0)               # facing the end wall, goal behind
    cfg = HybridConfig(turn_radius=R, clearance=RADIUS + 0.05, reverse=True)
    p = hybrid_astar(g.distance_field, g.origin, g.resolution, start, goal, cfg)
    assert p is not None and p.cusps >= 1 and (p.direction < 0).any()
    _check_drivable(p, start, goal, R, cfg.goal_tolerance_m)
    assert (_exact_clearance(g, p.xy) >= RADIUS).all()
    segs = p.segments()
    assert len(segs) == p.cusps + 1 and all(len(s) >= 2 for s, _ in segs)
    assert np.allclose(np.vstack([s[1:] for s, _ in segs]), p.xy[1:])
    no_rev = HybridConfig(turn_radius=R, clearance=RADIUS + 0.05, reverse=False, max_expansions=20000)
    assert hybrid_astar(g.distance_field, g.origin, g.resolution, start, goal, no_rev) is None


def test_goal_without_room_for_the_footprint_is_refused():
    occ = np.zeros((50, 50), bool)
    occ[20:30, 20:30] = True
    g = _grid(occ)
    cfg = HybridConfig(turn_radius=R, clearance=RADIUS + 0.1)
    assert hybrid_astar(g.distance_field, g.origin, g.resolution, (1.0, 1.0, 0.0), (2.5, 2.5), cfg) is None


def test_a_rover_stopped_close_to_a_wall_can_still_leave():
    occ = np.zeros((60, 100), bool)
    occ[:10, :] = True                                       # wall along y = 1 m
    g = _grid(occ)
    start = (3.0, 1.0 + RADIUS + 0.04, 0.0)                  # inside the 0.1 m margin
    # the planner's clearance is a lower bound (about a cell loose): near the start it may
    # accept less than the radius in its own terms, the footprint must still stay clear
    cfg = HybridConfig(turn_radius=R, clearance=RADIUS + 0.1, min_clearance=RADIUS - 0.1)
    p = hybrid_astar(g.distance_field, g.origin, g.resolution, start, (8.0, 4.0), cfg)
    assert p is not None
    assert (_exact_clearance(g, p.xy) >= RADIUS).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_random_yards_paths_are_drivable_and_clear(seed):
    rng = np.random.default_rng(seed)
    occ = np.zeros((120, 120), bool)
    for _ in range(8):
        r, c = rng.integers(0, 110, 2)
        h, w = rng.integers(3, 25, 2)
        occ[r:r + h, c:c + w] = True
    g = _grid(occ)
    room = g.distance_field.copy()
    room[:6], room[-6:], room[:, :6], room[:, -6:] = 0, 0, 0, 0          # and off the map's border
    free = np.argwhere(room > 0.6)
    a, b = free[rng.integers(len(free))], free[rng.integers(len(free))]
    start = (*g.cell_to_world(*a)[::1], float(rng.uniform(-math.pi, math.pi)))
    goal = g.cell_to_world(*b)
    cfg = HybridConfig(turn_radius=R, clearance=RADIUS + 0.1, reverse=bool(rng.integers(2)), max_expansions=30000)
    p = hybrid_astar(g.distance_field, g.origin, g.resolution, start, goal, cfg)
    if p is None:
        return
    _check_drivable(p, start, goal, R, cfg.goal_tolerance_m)
    assert (_exact_clearance(g, p.xy) >= RADIUS + 0.1 - 1e-6).all()
    if not cfg.reverse:
        assert (p.direction > 0).all()

"""Local map updates equal a full rebuild: the distance fields, the planner's layers, the
local planner's refined grid."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from scipy import ndimage

from rovernav.errors import PlanningError
from rovernav.maps import OccupancyGrid
from rovernav.maps import edt
from rovernav.maps.generate import warehouse
from rovernav.navmap import NavMap
from rovernav.planning import PlannerConfig, PlanningMap, plan

LAYERS = ("blocked", "cost", "vertices", "excluded", "edt", "sat", "cls", "cost_flat")


def test_the_transform_equals_scipys_and_the_cap_only_clips():
    rng = np.random.default_rng(3)
    for shape, p in (((1, 1), 0.0), ((7, 40), 0.2), ((64, 33), 0.02), ((120, 90), 0.4)):
        occ = rng.random(shape) < p
        ref = (ndimage.distance_transform_edt(~np.pad(occ, 1, constant_values=True))[1:-1, 1:-1] * 0.05
               ).astype(np.float32)
        assert np.array_equal(edt.distance_field(occ, 0.05), ref)
        assert np.array_equal(edt.distance_field(occ, 0.05, 0.4), np.minimum(ref, np.float32(0.4)))
        free = edt.distance_field(occ, 1.0, math.inf, edge=False)
        if occ.any():
            assert np.array_equal(free, ndimage.distance_transform_edt(~occ).astype(np.float32))
        else:
            assert np.isinf(free).all()


@st.composite
def toggles(draw):
    h, w = draw(st.integers(3, 40)), draw(st.integers(3, 40))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    occ = rng.random((h, w)) < draw(st.floats(0.0, 0.3))
    steps = []
    for _ in range(draw(st.integers(1, 4))):
        k = draw(st.integers(1, 12))
        steps.append((rng.integers(0, h, k), rng.integers(0, w, k), bool(rng.random() < 0.6)))
    return occ, steps, draw(st.sampled_from([0.05, 0.1, 0.25])), draw(st.floats(0.0, 0.5)), \
        draw(st.sampled_from([0.0, 0.05, 0.3, 0.8]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(toggles())
def test_updated_layers_equal_a_rebuild(case):
    occ, steps, res, radius, margin = case
    cap = radius + margin + 0.5 * res + 0.3
    grid = OccupancyGrid(occ.copy(), res, (-1.0, 2.0), distance_cap_m=cap)
    pm = PlanningMap(grid, radius, margin)
    for rows, cols, value in steps:
        pm.update(grid.set_cells(rows, cols, value))
        ref_grid = OccupancyGrid(grid.occupied.copy(), res, (-1.0, 2.0), distance_cap_m=cap)
        ref = PlanningMap(ref_grid, radius, margin)
        assert np.array_equal(grid.distance_field, ref_grid.distance_field)
        pm._refresh_sat()
        for name in LAYERS:
            assert np.array_equal(getattr(pm, name), getattr(ref, name)), name


def test_a_navmap_updated_by_scans_equals_one_built_from_its_layers():
    """Sensed cells come and go, points are marked, a fence is laid: the map, the planning map
    and the refined local grid equal those built from scratch, and so do their plans."""
    base = OccupancyGrid(warehouse(120, seed=4), 0.1)
    nav = NavMap(base, 0.3, 0.3)
    rng = np.random.default_rng(0)
    for step in range(6):
        sensed = np.zeros(base.shape, bool)
        r, c = rng.integers(10, 110, 2)
        sensed[r:r + 3, c:c + 4] = True
        nav.set_sensed(sensed)
        if step == 2:
            nav.add_static_points(np.array([[5.05, 5.05], [5.15, 5.05]]))
        if step == 4:
            fence = np.zeros(base.shape, bool)
            fence[:, 100:] = True
            nav.set_fence(fence)
        comp = base.occupied | nav.points_marked | nav.sensed | nav.fence
        assert np.array_equal(nav.occ, comp)
        ref = NavMap(OccupancyGrid(comp, 0.1), 0.3, 0.3)
        assert np.array_equal(nav.grid.distance_field, ref.grid.distance_field)
        assert np.array_equal(nav.local_grid.occupied, ref.local_grid.occupied)
        assert np.array_equal(nav.local_grid.distance_field, ref.local_grid.distance_field)
        nav.pmap._refresh_sat()
        for name in LAYERS:
            assert np.array_equal(getattr(nav.pmap, name), getattr(ref.pmap, name)), name
        lab, _ = ndimage.label(ref.pmap.blocked == 0)
        cells = np.argwhere(lab == np.argmax(np.bincount(lab.ravel())[1:]) + 1)
        start, goal = (tuple(base.cells_to_world(cells[[i]])[0]) for i in (0, -1))
        out = _outcome(nav, start, goal)
        assert out == _outcome(ref, start, goal) and not isinstance(out, str)
    assert nav.version > 0 and len(nav.added_since(0))


def _outcome(nav, start, goal):
    try:
        return nav.plan(start, goal).round(9).tolist()
    except PlanningError as e:
        return str(e)


def test_a_safety_distance_beyond_the_kept_distances_is_still_exact():
    occ = warehouse(200, seed=2)
    pm = PlanningMap(OccupancyGrid(occ, 0.05))
    far = plan(pm, (0.1, 0.1), (9.9, 9.9), PlannerConfig(safety_distance_m=4.0))   # 80 cells
    near = plan(pm, (0.1, 0.1), (9.9, 9.9), PlannerConfig())
    assert len(far.waypoints_xy) >= len(near.waypoints_xy)
    with pytest.raises(ValueError, match="distance cap"):
        PlanningMap(OccupancyGrid(occ, 0.05, distance_cap_m=0.2), 0.3)


def test_the_excluded_count_is_kept_with_the_updates():
    grid = OccupancyGrid(warehouse(80, seed=1), 0.1, distance_cap_m=1.5)
    pm = PlanningMap(grid, 0.2, 0.3)
    rng = np.random.default_rng(2)
    for k in range(8):
        pm.update(grid.set_cells(rng.integers(0, 80, 6), rng.integers(0, 80, 6), k % 3 != 2))
        assert pm._n_excluded == int(pm.excluded.sum()) <= len(pm._deferred)


def test_a_plan_around_keep_out_discs_uses_a_derived_map_equal_to_a_rebuild():
    base = OccupancyGrid(warehouse(150, seed=6), 0.1)
    nav = NavMap(base, 0.3, 0.3)
    occ = nav.occ.copy()
    occ[40:46, 60:70] = True
    occ[12, 12] = False
    grid, pm = nav._variant(occ)
    ref = PlanningMap(OccupancyGrid(occ, 0.1, distance_cap_m=nav.distance_cap_m), 0.3, nav.cost_band_m)
    pm._refresh_sat()
    for name in LAYERS:
        assert np.array_equal(getattr(pm, name), getattr(ref, name)), name
    assert np.array_equal(grid.distance_field, ref.grid.distance_field)
    assert np.array_equal(nav.occ, base.occupied)          # the working map is untouched

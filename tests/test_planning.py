import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from rovernav.errors import InObstacle, NoPath, OutOfMap
from rovernav.maps import OccupancyGrid, load_map, parse_text_grid
from rovernav.maps.generate import random_rectangles
from rovernav.paper import CONFIG_DIR, run_table1
from rovernav.planning import (PlannerConfig, PlanningMap, min_clearance, obstacle_vertices,
                               path_metrics, plan, turning)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def grid_and_endpoints(draw):
    h = draw(st.integers(4, 24))
    w = draw(st.integers(4, 24))
    seed = draw(st.integers(0, 2**31 - 1))
    density = draw(st.floats(0.0, 0.4))
    rng = np.random.default_rng(seed)
    occ = rng.random((h, w)) < density
    free = np.argwhere(~occ)
    assume(len(free) >= 2)
    i, j = rng.choice(len(free), 2, replace=False)
    return OccupancyGrid(occ, 0.5, (-1.0, 2.0)), tuple(free[i]), tuple(free[j])


def dijkstra_cost(blocked: np.ndarray, s, g, diagonal: float = math.sqrt(2), corners: bool = False) -> float:
    """Independent optimum: scipy's Dijkstra on the same 8-connected, no-corner-cutting graph
    (``corners``: diagonal steps may pass between two blocked cells, as pyastar2d's do)."""
    H, W = blocked.shape
    rows, cols, wts = [], [], []
    for r in range(H):
        for c in range(W):
            if blocked[r, c]:
                continue
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    nr, nc = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= nr < H and 0 <= nc < W) or blocked[nr, nc]:
                        continue
                    if dr and dc and not corners and (blocked[r + dr, c] or blocked[r, c + dc]):
                        continue
                    rows.append(r * W + c); cols.append(nr * W + nc)
                    wts.append(diagonal if dr and dc else 1.0)
    m = coo_matrix((wts, (rows, cols)), shape=(H * W, H * W)).tocsr()
    return float(dijkstra(m, indices=s[0] * W + s[1])[g[0] * W + g[1]])


def assert_valid_cell_path(path, blocked, s, g):
    assert tuple(path[0]) == tuple(s) and tuple(path[-1]) == tuple(g)
    for (r0, c0), (r1, c1) in zip(path[:-1], path[1:]):
        dr, dc = r1 - r0, c1 - c0
        assert max(abs(dr), abs(dc)) == 1, "not 8-connected"
        assert not blocked[r1, c1], "enters a blocked cell"
        if dr and dc:
            assert not blocked[r0 + dr, c0] and not blocked[r0, c0 + dc], "cuts a corner"
    assert not blocked[tuple(s)]


def brute_clearance(blocked, a, b):
    """min distance (cells) from segment a-b ((row, col)) to blocked cell centres, brute force."""
    obst = np.argwhere(blocked).astype(float)
    if not len(obst):
        return math.inf
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    L2 = d @ d
    t = np.clip(((obst - a) @ d) / L2, 0, 1) if L2 > 0 else np.zeros(len(obst))
    return float(np.hypot(*(a + t[:, None] * d - obst).T).min())


@SETTINGS
@given(grid_and_endpoints(), st.sampled_from(["octile", "euclidean"]))
def test_classic_is_optimal_and_valid(case, heuristic):
    grid, s, g = case
    pm = PlanningMap(grid)
    cfg = PlannerConfig(planner="classic", smooth=False, heuristic=heuristic)
    opt = dijkstra_cost(pm.blocked.astype(bool), s, g)
    sxy, gxy = grid.cell_to_world(*s), grid.cell_to_world(*g)
    if math.isinf(opt):
        with pytest.raises(NoPath):
            plan(pm, sxy, gxy, cfg)
        return
    r = plan(pm, sxy, gxy, cfg)
    assert_valid_cell_path(r.cells, pm.blocked, s, g)
    steps = np.abs(np.diff(r.cells, axis=0)).sum(1)
    cost = float(np.where(steps == 2, math.sqrt(2), 1.0).sum())
    # the search is optimal up to its tie-break on h (relative 1e-7) and key rounding (4e-9)
    assert cost == pytest.approx(opt, rel=2e-7, abs=1e-9)
    assert r.stats["cost_cells"] == pytest.approx(cost, abs=1e-9)


@SETTINGS
@given(grid_and_endpoints())
def test_the_kernel_on_pyastar2d_rules_is_optimal_too(case):
    """The bench's same-problem comparison (diagonals cost 1 and cut corners) solves that
    problem: its cost is the independent optimum."""
    from rovernav.planning import _kernels as K
    grid, s, g = case
    pm = PlanningMap(grid)
    opt = dijkstra_cost(pm.blocked.astype(bool), s, g, diagonal=1.0, corners=True)
    with pm._lock:
        cells, info = pm.search(s, g, K.HEUR_CHEBYSHEV, False, 0.0, False, False, 0.0, False, 0.0,
                                diagonal=1.0, corner_cutting=True)
    if math.isinf(opt):
        assert not len(cells)
        return
    assert info["cost"] == pytest.approx(opt, rel=2e-7) and len(cells) - 1 == round(opt)


def _plain_heap_astar(pm, s, g, weighted, p_weight):
    """The kernel's search written plainly: every successor pushed on a heapq of the same
    integer keys (f's bits with the cell index in the low bits), popped in key order; octile h
    scaled by 1 + TIE, weighted by eq. 12 (the rectangle's obstacle count summed directly)."""
    import heapq
    import struct
    from rovernav.planning import _kernels as K
    Wp, cls = pm.Wp, pm.cls
    blocked = pm.blocked.astype(bool)
    bits = pm._key_bits
    def key(f, node):
        b = struct.unpack("<q", struct.pack("<d", f))[0]
        return ((b >> bits) << bits) | node
    gr, gc = g
    def h(r, c):
        ar, ac = abs(r - gr), abs(c - gc)
        v = ar + (math.sqrt(2.0) - 1.0) * ac if ar > ac else ac + (math.sqrt(2.0) - 1.0) * ar
        if weighted:
            count = int(blocked[min(r, gr):max(r, gr) + 1, min(c, gc):max(c, gc) + 1].sum())
            v *= 1.0 + math.exp(-p_weight * (count / ((ar + 1) * (ac + 1))))
        return v
    start, goal = (s[0] + 1) * Wp + s[1] + 1, (gr + 1) * Wp + gc + 1
    gv, parent, closed = {start: 0.0}, {start: -1}, set()
    heap, expanded = [start], 0
    steps = [1.0] * 4 + [math.sqrt(2.0)] * 4
    while heap:
        n = heapq.heappop(heap) & ((1 << bits) - 1)
        if n in closed:
            continue
        closed.add(n)
        expanded += 1
        if n == goal:
            break
        r, c = n // Wp - 1, n % Wp - 1
        for k in range(8):
            m = n + K._DR[k] * Wp + K._DC[k]
            if cls[m] & K.CLS_BLOCKED or m in closed:
                continue
            if k >= 4 and (cls[n + K._DR[k] * Wp] & K.CLS_BLOCKED or cls[n + K._DC[k]] & K.CLS_BLOCKED):
                continue
            ng = gv[n] + steps[k]
            if m in gv and ng >= gv[m]:
                continue
            gv[m], parent[m] = ng, n
            heapq.heappush(heap, key(ng + h(r + K._DR[k], c + K._DC[k]) * (1.0 + K.TIE), m))
    if goal not in closed:
        return None, expanded
    path, m = [], goal
    while m != -1:
        path.append((m // Wp - 1, m % Wp - 1))
        m = parent[m]
    return np.array(path[::-1]), expanded


@pytest.mark.parametrize("seed", range(12))
def test_the_search_expands_in_the_order_of_a_plain_heap_a_star(seed):
    """The kernel's bookkeeping (the 4-ary heap, stamps, the successor held out of the heap,
    the weighted search's entries moved up in place)
    must not change the search: on random maps it expands exactly the nodes of a plain heapq
    A* on the same keys, in number, and returns the same path (classic, and eq. 12 weighted)."""
    from rovernav.planning import _kernels as K
    n = (30, 60, 90)[seed % 3]
    occ = random_rectangles(n, 0.2, seed=seed, max_side=n // 15 + 2, clear=2, tries=500)
    pm = PlanningMap(OccupancyGrid(occ, 1.0))
    s, g = (0, 0), (n - 1, n - 1)
    for weighted in (False, True):
        ref, ref_expanded = _plain_heap_astar(pm, s, g, weighted, 2.0)
        with pm._lock:
            pm._refresh_sat()
            cells, info = pm.search(s, g, K.HEUR_OCTILE, weighted, 2.0, False, False, 0.0, False, 0.0)
        assert info["expanded"] == ref_expanded
        if ref is None:
            assert not len(cells)
        else:
            assert np.array_equal(cells, ref)


def test_a_search_that_outgrows_its_heap_resumes_where_it_stopped():
    occ = random_rectangles(200, 0.25, seed=5)
    grid = OccupancyGrid(occ, 1.0)
    big, small = PlanningMap(grid), PlanningMap(grid)
    small._heap = np.empty(16, np.int64)
    for cfg in (PlannerConfig(planner="classic", smooth=False), PlannerConfig(smooth=False)):
        a = plan(big, (0.5, 0.5), (199.5, 199.5), cfg)
        b = plan(small, (0.5, 0.5), (199.5, 199.5), cfg)
        assert np.array_equal(a.cells, b.cells)
        assert a.stats["expanded_nodes"] == b.stats["expanded_nodes"]
    assert len(small._heap) > 16


@SETTINGS
@given(grid_and_endpoints(), st.floats(0.0, 10.0), st.sampled_from(["soft", "off", "none"]))
def test_improved_valid_and_respects_vertex_rule(case, p, fallback):
    grid, s, g = case
    pm = PlanningMap(grid)
    reachable = not math.isinf(dijkstra_cost(pm.blocked.astype(bool), s, g))
    cfg = PlannerConfig(planner="improved", smooth=False, obstacle_weight_p=p, vertex_fallback=fallback)
    sxy, gxy = grid.cell_to_world(*s), grid.cell_to_world(*g)
    try:
        r = plan(pm, sxy, gxy, cfg)
    except NoPath:
        assert not reachable or fallback == "none"
        return
    assert reachable
    assert_valid_cell_path(r.cells, pm.blocked, s, g)
    inner = r.cells[1:-1]
    through_excluded = bool(pm.excluded[inner[:, 0], inner[:, 1]].any()) if len(inner) else False
    if r.stats["vertex_fallback"] is None:
        assert not through_excluded
    else:
        assert r.stats["vertex_fallback"] == fallback


@SETTINGS
@given(grid_and_endpoints(), st.sampled_from([None, 0.5, 0.8, 1.5]), st.sampled_from(["classic", "improved"]))
def test_polyline_segments_are_safe(case, d_m, planner):
    grid, s, g = case
    pm = PlanningMap(grid)
    cfg = PlannerConfig(planner=planner, smooth=True, safety_distance_m=d_m)
    try:
        r = plan(pm, grid.cell_to_world(*s), grid.cell_to_world(*g), cfg)
    except NoPath:
        return
    d_cells = r.stats["safety_distance_m"] / grid.resolution
    wp = r.waypoints_xy
    assert np.allclose(wp[0], grid.cell_to_world(*s)) and np.allclose(wp[-1], grid.cell_to_world(*g))
    cells = np.column_stack([(wp[:, 1] - grid.origin[1]) / grid.resolution - 0.5,
                             (wp[:, 0] - grid.origin[0]) / grid.resolution - 0.5])
    assert len(r.shortcut) == len(wp) - 1
    for k in range(len(cells) - 1):
        clr = brute_clearance(pm.blocked, cells[k], cells[k + 1])
        assert clr > math.sqrt(0.5), "segment touches a blocked cell"
        if r.shortcut[k]:
            assert clr > d_cells - 1e-9, f"shortcut segment {k} is {clr:.3f} < D={d_cells:.3f} cells"
    assert path_metrics(grid, wp)["path_length_m"] <= path_metrics(grid, r.path_xy)["path_length_m"] + 1e-9


@SETTINGS
@given(grid_and_endpoints())
def test_min_clearance_is_exact(case):
    grid, s, g = case
    assume(grid.occupied.any())
    rng = np.random.default_rng(0)
    pts = np.array([grid.cell_to_world(*s), grid.cell_to_world(*g),
                    grid.cell_to_world(rng.uniform(0, grid.height - 1), rng.uniform(0, grid.width - 1))])
    cells = np.column_stack([(pts[:, 1] - grid.origin[1]) / grid.resolution - 0.5,
                             (pts[:, 0] - grid.origin[0]) / grid.resolution - 0.5])
    brute = min(brute_clearance(grid.occupied, cells[k], cells[k + 1]) for k in range(2))
    assert min_clearance(grid, pts) == pytest.approx(brute * grid.resolution, abs=1e-9)


def test_narrow_passage_fallback_is_reported():
    grid = parse_text_grid("\n".join([
        "#######",
        "#.....#",
        "###.###",
        "#.....#",
        "#######"]))
    pm = PlanningMap(grid)
    s, g = grid.cell_to_world(3, 1), grid.cell_to_world(1, 5)
    r = plan(pm, s, g, PlannerConfig(planner="improved"))
    assert r.stats["vertex_fallback"] == "soft"
    r = plan(pm, s, g, PlannerConfig(planner="improved", vertex_fallback="off"))
    assert r.stats["vertex_fallback"] == "off"
    with pytest.raises(NoPath, match="no collision-free path"):
        plan(pm, s, g, PlannerConfig(planner="improved", vertex_fallback="none"))
    assert plan(pm, s, g, PlannerConfig(planner="classic")).stats["vertex_fallback"] is None


def test_vertices_are_region_corners():
    grid = parse_text_grid("......\n.###..\n.###..\n......\n")
    v = np.flipud(obstacle_vertices(grid.occupied))
    assert np.argwhere(v).tolist() == [[1, 1], [1, 3], [2, 1], [2, 3]]


def test_endpoint_errors():
    grid = parse_text_grid("; resolution = 0.5\n" + "\n".join(["." * 9] * 3 + ["...#....."] + ["." * 9] * 3) + "\n")
    pm = PlanningMap(grid, robot_radius_m=0.3)
    assert len(plan(pm, (0.75, 0.75), (3.75, 0.75)).waypoints_xy) >= 2
    with pytest.raises(OutOfMap, match=r"goal \(9.00, 0.75\) m is outside the map"):
        plan(pm, (0.75, 0.75), (9.0, 0.75))
    with pytest.raises(InObstacle, match="inside an obstacle"):
        plan(pm, (1.75, 1.75), (3.75, 0.75))
    with pytest.raises(InObstacle, match="closer than the robot radius 0.30 m"):
        plan(pm, (2.25, 1.75), (3.75, 0.75))
    with pytest.raises(InObstacle, match="closer than the robot radius 0.30 m"):
        plan(pm, (0.75, 0.75), (4.25, 0.25))             # the map's edge is an obstacle
    with pytest.raises(OutOfMap, match="not a finite"):
        plan(pm, (math.nan, 0.75), (3.75, 0.75))


def test_turning_metric():
    pts = np.array([[0, 0], [1, 0], [2, 1], [2, 3], [2, 4]], float)
    angle, turns = turning(pts)
    assert angle == pytest.approx(90.0) and turns == 2


def test_paper_maps_visited_nodes_and_turns():
    rows = {(r["map"], r["variant"]): r for r in run_table1(repeat=1)}
    for m in ("paper20", "paper30"):
        c, i = rows[(m, "classic")], rows[(m, "improved")]
        assert i["visited_nodes"] <= 0.5 * c["visited_nodes"]
        assert i["turns"] < c["turns"]
        assert i["total_turning_angle_deg"] < c["total_turning_angle_deg"]
        assert i["vertex_fallback"] is None


def test_real_map_with_inflation(shared_maps):
    grid = load_map(shared_maps / "tb3_sandbox.yaml")
    pm = PlanningMap(grid, robot_radius_m=0.15)
    r = plan(pm, (-2.0, -0.5), (1.5, 0.5), PlannerConfig())
    assert_valid_cell_path(r.cells, pm.blocked, r.cells[0], r.cells[-1])
    m = path_metrics(grid, r.waypoints_xy)
    assert m["min_clearance_m"] >= 0.15


def test_large_random_map_improved_beats_classic_on_visits():
    occ = random_rectangles(300, 0.25, seed=3)
    grid = OccupancyGrid(occ, 1.0)
    pm = PlanningMap(grid)
    c = plan(pm, (0.5, 0.5), (299.5, 299.5), PlannerConfig(planner="classic"))
    i = plan(pm, (0.5, 0.5), (299.5, 299.5), PlannerConfig(planner="improved"))
    assert i.stats["expanded_nodes"] <= 0.5 * c.stats["expanded_nodes"]


# --- CLI -----------------------------------------------------------------------------------------
def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "rovernav", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_plan_json_and_plot(tmp_path):
    out = tmp_path / "p.png"
    p = run_cli("plan", "--map", str(CONFIG_DIR / "maps" / "paper20.txt"), "--start", "1.5,1.5",
                "--goal", "18.5,18.5", "--json", "--plot", str(out))
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["path"][0] == [1.5, 1.5] and doc["waypoints"][-1] == [18.5, 18.5]
    for k in ("planning_time_s", "total_turning_angle_deg", "turns", "path_length_m",
              "visited_nodes", "min_clearance_m"):
        assert k in doc["metrics"]
    assert out.stat().st_size > 10_000
    p = run_cli("plan", "--map", str(CONFIG_DIR / "maps" / "paper20.txt"), "--start", "1.5,1.5",
                "--goal", "18.5,18.5", "--planner", "classic", "--no-smooth")
    assert p.returncode == 0 and "visited nodes" in p.stdout


@pytest.mark.parametrize("goal, needle", [("4.5,16.5", "inside an obstacle"),
                                          ("40,4", "outside the map")])
def test_cli_bad_goal_one_line(goal, needle):
    p = run_cli("plan", "--map", str(CONFIG_DIR / "maps" / "paper20.txt"), "--start", "1.5,1.5",
                "--goal", goal)
    assert p.returncode == 2
    assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "Traceback" not in p.stderr


def test_cli_missing_map_one_line(tmp_path):
    p = run_cli("plan", "--map", str(tmp_path / "x.yaml"), "--start", "0,0", "--goal", "1,1")
    assert p.returncode == 2 and "no such map file" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_cli_paper_table1(tmp_path):
    p = run_cli("paper-table1", "--plot-dir", str(tmp_path), "--repeat", "2")
    assert p.returncode == 0, p.stderr
    assert "-58.9%" in p.stdout and "paper30" in p.stdout
    assert len(list(tmp_path.glob("fig*.png"))) == 4


def test_navmap_takes_a_passage_the_radius_fits_and_the_margin_does_not():
    """A 1.25 m gap: a 0.35 m rover fits (0.7 m), a hard 0.4 m planning margin would close it
    (1.5 m). On the cost grid the margin is a cost, not a wall: the plan goes through the gap. A
    goal really unreachable for the bare radius is still refused with the reason."""
    from rovernav.errors import PlanningError
    from rovernav.navmap import NavMap
    rows = ["#" * 40] + ["#" + "." * 38 + "#" for _ in range(18)] + ["#" * 40]
    rows = [list(r) for r in rows]
    for r in range(1, 19):
        if not 8 <= r <= 12:                         # a wall across, with a 5-cell (1.25 m) gap
            rows[r][20] = "#"
    grid = parse_text_grid("; resolution = 0.25\n" + "\n".join("".join(r) for r in rows))
    with pytest.raises(NoPath):
        plan(PlanningMap(grid, 0.35 + 0.4), (2.0, 2.5), (8.0, 2.5))   # a hard margin closes it
    nav = NavMap(grid, 0.35, 0.4)
    path = nav.plan((2.0, 2.5), (8.0, 2.5))
    assert path[0] == pytest.approx((2.0, 2.5)) and path[-1] == pytest.approx((8.0, 2.5))
    assert _clearance(grid, path)[0] >= 0.35
    for r in range(8, 13):
        rows[r][20] = "#"                                 # closed
    closed = NavMap(parse_text_grid("; resolution = 0.25\n" + "\n".join("".join(r) for r in rows)), 0.35, 0.4)
    with pytest.raises(PlanningError, match="no collision-free path"):
        closed.plan((2.0, 2.5), (8.0, 2.5))


def _clearance(grid, path, step=0.02):
    """(the smallest distance field value along the polyline, its length)."""
    pts = [a + np.linspace(0.0, 1.0, int(np.ceil(np.hypot(*(b - a)) / step)) + 1)[:, None] * (b - a)
           for a, b in zip(path[:-1], path[1:])]
    p = np.vstack(pts)
    r = np.floor((p[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
    c = np.floor((p[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
    return float(grid.distance_field[r, c].min()), float(np.hypot(*np.diff(path, axis=0).T).sum())


@pytest.mark.parametrize("planner", ["classic", "improved"])
def test_the_inflation_cost_keeps_clearance_where_there_is_room(planner):
    """Around a block in an open yard, the planner on the cost grid keeps about the margin off
    it (the cost-free search hugs its corner at the bare radius); the polyline optimization
    keeps that clearance: its shortcuts may not cut through the high-cost band for free."""
    rows = [["."] * 80 for _ in range(80)]
    for r in range(25, 55):
        for c in range(30, 50):
            rows[r][c] = "#"
    grid = parse_text_grid("; resolution = 0.1\n" + "\n".join("".join(r) for r in rows[::-1]))
    cfg = PlannerConfig(planner=planner)
    with_cost = plan(PlanningMap(grid, 0.3, 0.4), (1.0, 4.0), (7.0, 3.9), cfg)
    without = plan(PlanningMap(grid, 0.3), (1.0, 4.0), (7.0, 3.9), cfg)
    c_cost, len_cost = _clearance(grid, with_cost.waypoints_xy)
    c_free, len_free = _clearance(grid, without.waypoints_xy)
    assert c_free <= 0.45 and c_cost >= 0.55, (c_free, c_cost)
    assert len_cost <= 1.1 * len_free                 # a little longer, not a detour


def test_a_shortcut_may_not_cross_the_high_cost_band_for_free():
    """The connectivity check on a cost grid: a chord that is shorter but runs along the
    lethal boundary costs more than the path around it, so it is refused; without costs (the
    paper's rule) the same chord is taken."""
    from rovernav.planning import _kernels as K
    H, W = 30, 30
    blocked = np.zeros((H, W), np.uint8)
    edt = np.full((H, W), 99.0, np.float32)
    cost = np.zeros((H, W), np.float32)
    cost[10:12, 0:W] = 1.0                            # a high-cost band along rows 10-11
    pts = np.array([[10.5, 2.0], [20.0, 15.0], [10.5, 28.0]])    # (row, col): around, via row 20
    flags = np.zeros(2, np.bool_)
    out_free, _, ch_free = K.shortcut_pass(pts.copy(), flags.copy(), blocked, edt, 0.8, 4, cost, 0.0)
    out_cost, _, ch_cost = K.shortcut_pass(pts.copy(), flags.copy(), blocked, edt, 0.8, 4, cost, 20.0)
    assert ch_free and len(out_free) == 2              # the chord along the band
    assert not ch_cost and len(out_cost) == 3          # kept around it
    assert K.segment_cost(pts[0], pts[2], cost, 20.0) > K.segment_cost(pts[0], pts[1], cost, 20.0) + \
        K.segment_cost(pts[1], pts[2], cost, 20.0)


def test_cli_plan_takes_negative_coordinates(shared_maps, tmp_path):
    """A map_server map with a negative origin (Nav2's depot, its origin moved to (-4, -8) as
    when the map frame starts where the rover does): a start with a negative coordinate after
    --start is a value, not an option."""
    (tmp_path / "depot.yaml").write_text((shared_maps / "depot.yaml").read_text()
                                         .replace("image: depot.pgm", f"image: {shared_maps / 'depot.pgm'}")
                                         .replace("origin: [0.0, 0.0, 0]", "origin: [-4.0, -8.0, 0]"))
    p = run_cli("plan", "--map", str(tmp_path / "depot.yaml"), "--start", "-2.0,-6.0", "--goal", "4.5,-1.0",
                "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["path"][0] == pytest.approx([-2.0, -6.0], abs=0.05)       # its cell's centre
    assert doc["path"][-1] == pytest.approx([4.5, -1.0], abs=0.05)


def test_a_goal_beside_a_wall_is_reached_through_the_nearest_point_the_rover_can_stand_on():
    """A goal 0.2 m from a wall (the 0.3 m rover cannot stand on it): the plan ends at the
    nearest standable point within the tolerance, and the core asks the controller to reach it
    closer, so that arriving there is within the tolerance of the goal itself. A goal inside the
    wall, or one whose tolerance disc has no such point, is refused with the reason."""
    from rovernav.control import DWAConfig, RobotLimits
    from rovernav.core import CoreConfig, NavCore
    from rovernav.errors import InObstacle
    from rovernav.navmap import NavMap
    rows = ["." * 40 for _ in range(20)]
    rows = [r[:30] + "#" * 10 for r in rows]               # a wall from x = 3.0 m (0.1 m cells)
    grid = parse_text_grid("; resolution = 0.1\n" + "\n".join(rows))
    nav = NavMap(grid, 0.3, 0.4)
    goal = (2.8, 1.0)                                       # 0.2 m from the wall's face
    path = nav.plan((0.5, 1.0), goal, tolerance_m=0.3)
    end = path[-1]
    assert math.dist(end, goal) <= 0.25 and end[0] < goal[0]
    with pytest.raises(InObstacle, match="no point within its tolerance"):
        nav.plan((0.5, 1.0), goal, tolerance_m=0.1)
    with pytest.raises(InObstacle, match="inside an obstacle"):
        nav.plan((0.5, 1.0), (3.5, 1.0), tolerance_m=0.5)
    core = NavCore(grid, CoreConfig(limits=RobotLimits(radius=0.3), dwa=DWAConfig(goal_tolerance_m=0.3)))
    req = core.set_goal(0.0, goal, (0.5, 1.0, 0.0))
    core.accept(core.plan(req), 0.0)
    assert core.state == "driving"
    short = math.dist(core.path[-1], goal)
    assert core.ctl.dwa.goal_tolerance_m == pytest.approx(0.3 - short)

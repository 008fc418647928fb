"""Seeded random scenarios for the suite, in families (:data:`FAMILIES`):

- ``yard``: a yard with random blocks, a start and a goal across it, and 3-8 moving obstacles
  that cross, meet head-on or are overtaken on the start-goal line. Each is timed to reach its
  conflict point on the line when a rover at 80 % of its top speed would, then walks back and
  forth along its course.
- ``narrow``: walls across the yard whose passages are just wider than the rover.
- ``edge``: goals at the map's edge or right next to a block.
- ``noreverse``: another generator's yards (0.1 m cells, ~12 % rectangles, opposite corners), a
  0.35 m rover that cannot reverse and accelerates at 0.5 m/s^2, a 0.5 m goal tolerance, and
  movers that cross, cut obliquely, come head-on or are overtaken.
- ``stopgo``: movers that stop and start on the route, and movers that walk to a spot near
  the goal and park there.
- ``crowd``: an open plaza with 30-150 pedestrians that avoid each other and the rover (social
  force, groups; :mod:`sitl.crowd`), crossed over about 20 m.
- ``crowd_blind``: the same plazas and crowds, but the pedestrians do not see the rover (as
  recorded trajectories replayed do not).
- ``realmap``: a map made by a real robot's SLAM, not by us: Nav2's ``depot`` (30 x 15 m at
  0.05 m, ``../shared/maps``, map_server format), a start and a goal drawn from its free space
  at least 6 m apart, the rover facing any way, and 2-5 people who walk
  an aisle once, across, against or ahead of its route, and then stand.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from sitl.scenario import Scenario, parse_scenario

PATTERNS = ("crossing", "head_on", "overtaking")


def _free_connected(occ: np.ndarray, res: float, r: float, a_rc, b_rc) -> bool:
    """Start and goal cells connected in the free space eroded by the rover radius (beyond the
    map's edge counts as free here: the generators draw their own border walls)."""
    free = _eroded(occ, res, r, edge=False)
    if not (free[a_rc] and free[b_rc]):
        return False
    lab, _ = ndimage.label(free, structure=np.ones((3, 3)))
    return lab[a_rc] == lab[b_rc] != 0


FAMILIES = ("yard", "narrow", "edge", "noreverse", "stopgo", "crowd", "crowd_blind", "realmap")
# the real maps of the realmap family (Nav2's, unchanged), beside the checkout. Not
# tb3_sandbox: its arena, made for a 0.1 m robot, has about 1 m^2 where this rover (0.3 m) stands
# with room around it
SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps"
REAL_MAPS = ("depot",)


def random_scenario(seed: int, out_dir: str | Path, *, family: str = "yard", size_m: float = 30.0,
                    res: float = 0.25, v_max: float = 1.0, n_obstacles: tuple[int, int] = (3, 8)) -> Scenario:
    """The scenario of ``family`` for ``seed`` (the same seed gives the same world). ``yard`` is
    the original suite; the other families draw from their own seeded streams."""
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if family == "yard":
        return _yard(seed, out_dir, size_m, res, v_max, n_obstacles)
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    if family == "crowd_blind":
        return _crowd(seed, np.random.default_rng([seed, FAMILIES.index("crowd")]), out_dir, see_rover=False)
    return {"narrow": _narrow, "edge": _edge, "noreverse": _noreverse, "stopgo": _stopgo,
            "crowd": _crowd, "realmap": _realmap}[family](seed, rng, out_dir)


def _yard(seed, out_dir, size_m, res, v_max, n_obstacles) -> Scenario:
    rng = np.random.default_rng(seed)
    n = int(round(size_m / res))
    for attempt in range(100):
        occ = np.zeros((n, n), bool)
        occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
        a = np.array([rng.uniform(2.0, 6.0), rng.uniform(2.0, 6.0)])
        b = np.array([rng.uniform(size_m - 6.0, size_m - 2.0), rng.uniform(size_m - 6.0, size_m - 2.0)])
        if rng.random() < 0.5:                    # other diagonal half of the time
            a[1], b[1] = size_m - a[1], size_m - b[1]
        for _ in range(rng.integers(5, 11)):
            w, h = rng.uniform(1.0, 4.0, 2)
            x, y = rng.uniform(1.0, size_m - 1.0 - w), rng.uniform(1.0, size_m - 1.0 - h)
            cx, cy = x + w / 2, y + h / 2
            if min(np.hypot(cx - a[0], cy - a[1]), np.hypot(cx - b[0], cy - b[1])) < 3.5:
                continue
            occ[int(y / res):int((y + h) / res), int(x / res):int((x + w) / res)] = True
        a_rc = (int(a[1] / res), int(a[0] / res))
        b_rc = (int(b[1] / res), int(b[0] / res))
        if _free_connected(occ, res, 0.5, a_rc, b_rc):
            break
    else:
        raise RuntimeError(f"seed {seed}: no connected random map in 100 attempts")
    map_path = _write_map(occ, res, out_dir / f"suite_{seed}.txt", f"random suite map, seed {seed}")
    obstacles = _movers(rng, a, b, size_m, v_max, n_obstacles)
    return _scenario(f"suite_{seed}", seed, out_dir, map_path, a, b, obstacles)


def _write_map(occ: np.ndarray, res: float, path: Path, title: str) -> Path:
    lines = [f"; {title}", f"; resolution = {res}", "; origin = 0.0, 0.0"]
    lines += ["".join("#" if c else "." for c in row) for row in occ[::-1]]
    path.write_text("\n".join(lines) + "\n")
    return path


def _scenario(name, seed, out_dir, map_path, a, b, obstacles, *, rover=None, tolerance=0.3, duration=120.0,
              crowd=None, family="yard", heading=None, extra=None) -> Scenario:
    if heading is None:
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
    doc = {
        "name": name, "duration_s": duration, "seed": int(seed),
        "map": {"file": str(map_path)},
        "rover": {"start": [float(a[0]), float(a[1]), heading], "radius_m": 0.3, "v_max": 1.0, **(rover or {})},
        "goal": {"xy": [float(b[0]), float(b[1])], "tolerance_m": tolerance},
        "sensor": {"range_m": 8.0, "rate_hz": 10.0, "noise_m": 0.05, "miss_prob": 0.05, "latency_s": 0.05},
        "obstacles": obstacles, "extra": {"family": family, **(extra or {})},
    }
    if crowd is not None:
        doc["crowd"] = crowd
    return parse_scenario(doc, name, out_dir)


def _movers(rng, a, b, size_m, v_max, n_obstacles, patterns=PATTERNS, rover_speed=0.8) -> list[dict]:
    """Movers timed to meet the rover on the start-goal line (see the module doc)."""
    line = b - a
    L = float(np.hypot(*line))
    u = line / L
    heading = math.atan2(u[1], u[0])
    obstacles = []
    for i in range(int(rng.integers(n_obstacles[0], n_obstacles[1] + 1))):
        pattern = patterns[int(rng.integers(0, len(patterns)))]
        f = rng.uniform(0.3, 0.8)
        P = a + f * line
        t_p = f * L / (rover_speed * v_max)
        if pattern == "crossing":
            ang = heading + rng.choice([-1, 1]) * rng.uniform(math.radians(60), math.radians(120))
            speed = rng.uniform(0.2, 0.8) * v_max
        elif pattern == "oblique":
            ang = heading + rng.choice([-1, 1]) * rng.uniform(math.radians(20), math.radians(50)) + math.pi
            speed = rng.uniform(0.2, 0.8) * v_max
        elif pattern == "head_on":
            ang = heading + math.pi + rng.uniform(-math.radians(15), math.radians(15))
            speed = rng.uniform(0.2, 0.8) * v_max
        else:
            ang = heading + rng.uniform(-math.radians(10), math.radians(10))
            speed = rng.uniform(0.2, 0.5) * v_max
        d = np.array([math.cos(ang), math.sin(ang)])
        if pattern == "overtaking":
            # ahead of the rover on the line, slower: the rover reaches it near P
            lead = speed * t_p
            A = P - d * min(lead, f * L - 3.0) if f * L - 3.0 > 0 else P
            delay = 0.0
        else:
            back = speed * t_p
            # keep the start inside the yard: shorten the run-up and delay the start instead
            lim = _inside_len(P, -d, size_m, 1.0)
            run_up = min(back, lim)
            A = P - d * run_up
            delay = t_p - run_up / speed
        B = P + d * min(_inside_len(P, d, size_m, 1.0), 8.0)
        if np.hypot(*(A - a)) < 2.5 or np.hypot(*(B - A)) < 1.0:
            continue
        obstacles.append({"id": f"{pattern}{i}", "radius_m": float(rng.uniform(0.25, 0.4)),
                          "waypoints": [A.tolist(), B.tolist()], "speed": float(speed), "loop": True,
                          "start_delay_s": float(max(delay, 0.0))})
    return obstacles


def _blocks(rng, occ, res, size_m, n, keep, wh=(1.0, 4.0), keep_m=3.5) -> None:
    """``n`` random rectangles, none with its centre within keep_m of a point of ``keep``."""
    for _ in range(n):
        w, h = rng.uniform(*wh, 2)
        x, y = rng.uniform(1.0, size_m - 1.0 - w), rng.uniform(1.0, size_m - 1.0 - h)
        cx, cy = x + w / 2, y + h / 2
        if min(np.hypot(cx - p[0], cy - p[1]) for p in keep) < keep_m:
            continue
        occ[int(y / res):int((y + h) / res), int(x / res):int((x + w) / res)] = True


def _corners(rng, size_m, lo=2.0, hi=6.0):
    a = np.array([rng.uniform(lo, hi), rng.uniform(lo, hi)])
    b = np.array([rng.uniform(size_m - hi, size_m - lo), rng.uniform(size_m - hi, size_m - lo)])
    if rng.random() < 0.5:
        a[1], b[1] = size_m - a[1], size_m - b[1]
    return a, b


def _rc(p, res):
    return int(p[1] / res), int(p[0] / res)


def _narrow(seed, rng, out_dir) -> Scenario:
    """Walls across the yard (perpendicular to the start-goal direction) whose one or two
    passages are 0.2-0.4 m wider than the rover's diameter; a few blocks between them."""
    size_m, res, r = 30.0, 0.1, 0.3
    n = int(round(size_m / res))
    for _ in range(100):
        occ = np.zeros((n, n), bool)
        a, b = _corners(rng, size_m)
        walls = np.sort(rng.uniform(8.0, 22.0, int(rng.integers(2, 4))))
        if (np.diff(walls) < 2.5).any():
            continue                              # walls close together make a corridor, not a passage
        for k, xw in enumerate(walls):
            t = int(round(0.3 / res))
            c0 = int(xw / res)
            occ[:, c0:c0 + t] = True
            for _g in range(int(rng.integers(1, 3))):
                gap = 2 * r + rng.uniform(0.2, 0.4)
                y0 = rng.uniform(2.0, size_m - 2.0 - gap)
                g0 = int(y0 / res)                # whole cells: the opening is at least gap wide
                occ[g0:g0 + int(np.ceil(gap / res - 1e-9)), c0:c0 + t] = False
        if rng.random() < 0.5:
            occ = occ.T.copy()                    # walls across y instead of x
        _blocks(rng, occ, res, size_m, int(rng.integers(2, 6)), [a, b], (0.8, 2.5))
        # connected for a disc that keeps half a cell off the cell faces, as a planner must
        if _free_connected(occ, res, r + 0.5 * res + 0.01, _rc(a, res), _rc(b, res)):
            break
    else:
        raise RuntimeError(f"narrow seed {seed}: no connected map in 100 attempts")
    mp = _write_map(occ, res, out_dir / f"narrow_{seed}.txt", f"narrow passages, seed {seed}")
    return _scenario(f"narrow_{seed}", seed, out_dir, mp, a, b, _movers(rng, a, b, size_m, 1.0, (1, 4)),
                     duration=150.0, family="narrow")


def _edge(seed, rng, out_dir) -> Scenario:
    """The goal at the map's edge (no wall: the edge itself) or right beside a block, its
    clearance 0.02-0.4 m more than the rover's radius (sometimes inside the planner's lethal
    zone: part of its tolerance disc is reachable)."""
    size_m, res, r = 30.0, 0.1, 0.3
    n = int(round(size_m / res))
    for _ in range(100):
        occ = np.zeros((n, n), bool)
        a, b = _corners(rng, size_m)
        _blocks(rng, occ, res, size_m, int(rng.integers(5, 11)), [a, b])
        gap = r + rng.uniform(0.02, 0.4)
        side = int(rng.integers(0, 4))
        along = rng.uniform(4.0, size_m - 4.0)
        if rng.random() < 0.5:                    # at the edge of the map
            b = [np.array([gap, along]), np.array([size_m - gap, along]),
                 np.array([along, gap]), np.array([along, size_m - gap])][side]
        else:                                     # beside a block's face
            w, h = rng.uniform(1.0, 3.0, 2)
            b = np.array([rng.uniform(size_m - 8.0, size_m - 4.0), rng.uniform(size_m - 8.0, size_m - 4.0)])
            if a[1] > size_m / 2:
                b[1] = size_m - b[1]
            x0 = [b[0] + gap, b[0] - gap - w, b[0] - w / 2, b[0] - w / 2][side]
            y0 = [b[1] - h / 2, b[1] - h / 2, b[1] + gap, b[1] - gap - h][side]
            occ[max(int(round(y0 / res)), 0):int(round((y0 + h) / res)),
                max(int(round(x0 / res)), 0):int(round((x0 + w) / res))] = True
        if np.hypot(*(b - a)) > 12.0 and _free_connected(occ, res, r + 0.01, _rc(a, res), _nearest_ok(occ, res, r, b)):
            break
    else:
        raise RuntimeError(f"edge seed {seed}: no connected map in 100 attempts")
    mp = _write_map(occ, res, out_dir / f"edge_{seed}.txt", f"goal at an edge, seed {seed}")
    return _scenario(f"edge_{seed}", seed, out_dir, mp, a, b, _movers(rng, a, b, size_m, 1.0, (2, 6)),
                     family="edge")


def _nearest_ok(occ, res, r, b):
    """The cell of the goal, or when the rover cannot stand on it the nearest cell within 0.3 m
    where it can (the goal's tolerance disc)."""
    free = _eroded(occ, res, r)
    rc = _rc(b, res)
    if free[rc]:
        return rc
    m = int(math.ceil(0.3 / res))
    best = None
    for dr in range(-m, m + 1):
        for dc in range(-m, m + 1):
            rr, cc = rc[0] + dr, rc[1] + dc
            if 0 <= rr < occ.shape[0] and 0 <= cc < occ.shape[1] and free[rr, cc] and dr * dr + dc * dc <= m * m:
                if best is None or dr * dr + dc * dc < best[0]:
                    best = (dr * dr + dc * dc, (rr, cc))
    return best[1] if best else rc


def _noreverse(seed, rng, out_dir) -> Scenario:
    """Another generator's yards, as tried by a new user: 0.1 m cells, about 12 % of the area in
    rectangles, start and goal at opposite corners, a 0.35 m rover without reverse accelerating
    at 0.5 m/s^2, a 0.5 m goal tolerance, 3-8 movers crossing, cutting obliquely, head-on or
    overtaken."""
    size_m, res, r = 30.0, 0.1, 0.35
    n = int(round(size_m / res))
    for _ in range(100):
        occ = np.zeros((n, n), bool)
        a, b = _corners(rng, size_m, 1.5, 3.0)
        tries = 0
        while occ.mean() < 0.12 and tries < 200:
            tries += 1
            _blocks(rng, occ, res, size_m, 1, [a, b], (0.8, 3.5), keep_m=2.5)
        if _free_connected(occ, res, r + 0.01, _rc(a, res), _rc(b, res)):
            break
    else:
        raise RuntimeError(f"noreverse seed {seed}: no connected map in 100 attempts")
    mp = _write_map(occ, res, out_dir / f"noreverse_{seed}.txt", f"no-reverse yard, seed {seed}")
    movers = _movers(rng, a, b, size_m, 1.0, (3, 8), ("crossing", "oblique", "head_on", "overtaking"), rover_speed=0.6)
    return _scenario(f"noreverse_{seed}", seed, out_dir, mp, a, b, movers, tolerance=0.5, duration=150.0,
                     rover={"radius_m": r, "v_min": 0.0, "acc_v": 0.5}, family="noreverse")


def _stopgo(seed, rng, out_dir) -> Scenario:
    """Movers that stop for 2-6 s where they cross the route and go on, and one or two that walk
    to a spot 0.9-1.6 m from the goal and park there."""
    size_m, res = 30.0, 0.25
    n = int(round(size_m / res))
    for _ in range(100):
        occ = np.zeros((n, n), bool)
        occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
        a, b = _corners(rng, size_m)
        _blocks(rng, occ, res, size_m, int(rng.integers(5, 11)), [a, b])
        if _free_connected(occ, res, 0.5, _rc(a, res), _rc(b, res)):
            break
    else:
        raise RuntimeError(f"stopgo seed {seed}: no connected map in 100 attempts")
    mp = _write_map(occ, res, out_dir / f"stopgo_{seed}.txt", f"stop-and-go movers, seed {seed}")
    movers = _movers(rng, a, b, size_m, 1.0, (2, 5))
    for m in movers:                               # they stop where they cross the route
        A, B = np.array(m["waypoints"][0]), np.array(m["waypoints"][1])
        P = A + rng.uniform(0.3, 0.7) * (B - A)
        m["waypoints"] = [A.tolist(), P.tolist(), B.tolist(), P.tolist()]
        m["pauses"] = [0.0, float(rng.uniform(2.0, 6.0)), 0.0, float(rng.uniform(0.0, 3.0))]
    L = float(np.hypot(*(b - a)))
    for i in range(int(rng.integers(1, 3))):
        ang = rng.uniform(-math.pi, math.pi)
        park = b + rng.uniform(0.9, 1.6) * np.array([math.cos(ang), math.sin(ang)])
        A = park + rng.uniform(4.0, 8.0) * np.array([math.cos(ang + rng.uniform(-1, 1)), math.sin(ang + rng.uniform(-1, 1))])
        A = np.clip(A, 1.0, size_m - 1.0)
        speed = float(rng.uniform(0.3, 0.7))
        delay = max(L / 0.8 - np.hypot(*(park - A)) / speed - rng.uniform(0.0, 10.0), 0.0)
        movers.append({"id": f"parker{i}", "radius_m": float(rng.uniform(0.25, 0.4)),
                       "waypoints": [A.tolist(), park.tolist()], "speed": speed, "loop": False,
                       "start_delay_s": float(delay)})
    return _scenario(f"stopgo_{seed}", seed, out_dir, mp, a, b, movers, family="stopgo")


def _crowd(seed, rng, out_dir, see_rover: bool = True) -> Scenario:
    """An open plaza (a few pillars) with 30-150 pedestrians; the rover crosses it over ~20 m.
    ``crowd`` pedestrians see the rover and step around it as around one another;
    ``crowd_blind`` ones (the same plazas and crowds) do not, as replayed recordings."""
    size_m, res = 30.0, 0.25
    n = int(round(size_m / res))
    occ = np.zeros((n, n), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    y0 = rng.uniform(6.0, 24.0)
    a = np.array([5.0, y0])
    ang = rng.uniform(-0.4, 0.4)
    b = a + 20.0 * np.array([math.cos(ang), math.sin(ang)])
    b = np.clip(b, 3.0, size_m - 3.0)
    _blocks(rng, occ, res, size_m, int(rng.integers(2, 6)), [a, b], (0.5, 1.5), keep_m=3.0)
    mp = _write_map(occ, res, out_dir / f"crowd_{seed}.txt", f"pedestrian plaza, seed {seed}")
    crowd = {"n": int(rng.integers(30, 151)), "area": [1.0, 1.0, size_m - 1.0, size_m - 1.0],
             "group_fraction": float(rng.uniform(0.2, 0.5)), "seed": int(seed), "see_rover": see_rover}
    fam = "crowd" if see_rover else "crowd_blind"
    return _scenario(f"{fam}_{seed}", seed, out_dir, mp, a, b, [], crowd=crowd, family=fam)


def free_space(scn: Scenario) -> Scenario:
    """The same world without its movers and crowd: the reference time of a run."""
    from dataclasses import replace
    return replace(scn, obstacles=(), crowd=None, name=f"{scn.name}_free")


def _inside_len(p: np.ndarray, d: np.ndarray, size: float, margin: float) -> float:
    """How far from p along unit d before leaving [margin, size - margin]^2."""
    t = math.inf
    for k in range(2):
        if d[k] > 1e-9:
            t = min(t, (size - margin - p[k]) / d[k])
        elif d[k] < -1e-9:
            t = min(t, (margin - p[k]) / d[k])
    return max(t, 0.0)


def _eroded(occ: np.ndarray, res: float, r: float, edge: bool = True) -> np.ndarray:
    """Cells where a disc of radius r stands clear of every occupied cell (and, with ``edge``,
    of the map's edge)."""
    k = int(math.ceil(r / res))
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    disk = (xx ** 2 + yy ** 2) * res * res <= r * r
    if not edge:
        return ~ndimage.binary_dilation(occ, structure=disk)
    return ~ndimage.binary_dilation(np.pad(occ, k, constant_values=True), structure=disk)[k:-k, k:-k]


def _route(free: np.ndarray, a_rc, b_rc) -> np.ndarray:
    """An 8-connected shortest route (in steps) from a_rc to b_rc over ``free`` ((K, 2) cells):
    a breadth-first wave grown by dilation, then the way back down it. Empty: not connected."""
    dist = np.full(free.shape, -1, np.int64)
    front = np.zeros(free.shape, bool)
    front[a_rc] = True
    seen = front.copy()
    d = 0
    while front.any() and not seen[b_rc]:
        dist[front] = d
        d += 1
        grown = ndimage.binary_dilation(front, structure=np.ones((3, 3), bool)) & free & ~seen
        seen |= grown
        front = grown
    if not seen[b_rc]:
        return np.zeros((0, 2), np.int64)
    dist[front] = d
    path = [b_rc]
    r, c = b_rc
    H, W = free.shape
    while dist[r, c] > 0:
        best = None
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if 0 <= rr < H and 0 <= cc < W and dist[rr, cc] == dist[r, c] - 1:
                    best = (rr, cc) if best is None or (dr == 0 or dc == 0) else best
        r, c = best
        path.append((r, c))
    return np.array(path[::-1], np.int64)


def _walk_len(free: np.ndarray, res: float, p: np.ndarray, d: np.ndarray, cap: float) -> float:
    """How far from p (metres) along unit d a walker stays on ``free`` cells, up to ``cap``."""
    t = 0.0
    step = 0.5 * res
    H, W = free.shape
    while t + step <= cap:
        q = p + (t + step) * d
        r, c = int(q[1] / res), int(q[0] / res)
        if not (0 <= r < H and 0 <= c < W and free[r, c]):
            break
        t += step
    return t


def _realmap(seed, rng, out_dir) -> Scenario:
    """A real SLAM map (see the module doc): start and goal on its free space, connected for the
    rover, the rover's heading random; walkers on straight legs through points of the rover's
    shortest route, each leg on free floor, timed to meet the rover there."""
    from rovernav.maps import load_map
    name = REAL_MAPS[int(rng.integers(0, len(REAL_MAPS)))]
    path = SHARED_MAPS / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"realmap family: {path} is absent (the real maps live in ../shared/maps)")
    g = load_map(path)
    occ, res, r = g.occupied, g.resolution, 0.3
    stand = _eroded(occ, res, r + 0.15)              # start and goal with some room around
    lab, n = ndimage.label(stand, structure=np.ones((3, 3)))
    big = int(np.argmax(np.bincount(lab.ravel())[1:])) + 1
    cells = np.argwhere(lab == big)
    for _ in range(200):
        a_rc, b_rc = (tuple(int(v) for v in cells[i]) for i in rng.integers(0, len(cells), 2))
        a = (np.array([a_rc[1], a_rc[0]]) + 0.5) * res
        b = (np.array([b_rc[1], b_rc[0]]) + 0.5) * res
        if np.hypot(*(b - a)) < 6.0:
            continue
        route = _route(_eroded(occ, res, r + 0.5 * res + 0.01), a_rc, b_rc)
        if len(route):
            break
    else:
        raise RuntimeError(f"realmap seed {seed}: no start and goal in 200 attempts")
    pts = (route[:, ::-1] + 0.5) * res                # (x, y) metres along the route
    seg = np.hypot(*np.diff(pts, axis=0).T)
    along = np.r_[0.0, np.cumsum(seg)]
    walk = _eroded(occ, res, 0.3)
    movers = []
    for i in range(int(rng.integers(2, 6))):
        pattern = PATTERNS[int(rng.integers(0, len(PATTERNS)))]
        k = int(np.searchsorted(along, rng.uniform(0.3, 0.8) * along[-1]))
        P = pts[k]
        u = pts[min(k + 3, len(pts) - 1)] - pts[max(k - 3, 0)]
        heading = math.atan2(u[1], u[0])
        if pattern == "crossing":
            ang = heading + rng.choice([-1, 1]) * rng.uniform(math.radians(60), math.radians(120))
            speed = rng.uniform(0.3, 0.8)
        elif pattern == "head_on":
            ang = heading + math.pi + rng.uniform(-math.radians(15), math.radians(15))
            speed = rng.uniform(0.3, 0.8)
        else:
            ang = heading + rng.uniform(-math.radians(10), math.radians(10))
            speed = rng.uniform(0.2, 0.5)
        d = np.array([math.cos(ang), math.sin(ang)])
        t_p = along[k] / 0.8
        back = _walk_len(walk, res, P, -d, speed * t_p if pattern != "overtaking" else 1.5)
        ahead = _walk_len(walk, res, P, d, 8.0)
        while ahead > 0.0 and np.hypot(*(P + ahead * d - b)) < 2.0:
            ahead = max(ahead - 0.1, 0.0)              # nobody stands on the goal (an overtaken
                                                       # walker's leg along the route ended there)
        A, B = P - back * d, P + ahead * d
        if back + ahead < 1.5 or np.hypot(*(A - a)) < 2.0:
            continue                                   # no room to walk there, or on the start
        delay = max(t_p - back / speed, 0.0) if pattern != "overtaking" else 0.0
        # one walk, then the walker stands at its end as a person at a shelf does (walking the
        # aisle to and fro for good, a walker who never gives way walked through a car that had
        # no room to get out of its aisle, every lap)
        movers.append({"id": f"{pattern}{i}", "radius_m": float(rng.uniform(0.25, 0.35)),
                       "waypoints": [A.tolist(), B.tolist()], "speed": float(speed), "loop": False,
                       "start_delay_s": float(delay)})
    mp = _write_map(occ, res, out_dir / f"realmap_{seed}.txt", f"{name} (Nav2, map_server), seed {seed}")
    return _scenario(f"realmap_{seed}", seed, out_dir, mp, a, b, movers, family="realmap",
                     heading=float(rng.uniform(-math.pi, math.pi)), extra={"map": name})

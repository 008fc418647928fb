"""Seeded random scenarios for the suite: a yard with random blocks, a start and a goal across
it, and 3-8 moving obstacles that cross, meet head-on or are overtaken on the start-goal line.

Each obstacle is timed to reach its conflict point on the line when a rover at 80 % of its top
speed would, then walks back and forth along its course (so no obstacle parks on the route).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from sitl.scenario import Scenario, parse_scenario

PATTERNS = ("crossing", "head_on", "overtaking")


def _free_connected(occ: np.ndarray, res: float, r: float, a_rc, b_rc) -> bool:
    """Start and goal cells connected in the free space eroded by the rover radius."""
    k = int(math.ceil(r / res))
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    disk = (xx ** 2 + yy ** 2) * res * res <= r * r
    free = ~ndimage.binary_dilation(occ, structure=disk)
    if not (free[a_rc] and free[b_rc]):
        return False
    lab, _ = ndimage.label(free, structure=np.ones((3, 3)))
    return lab[a_rc] == lab[b_rc] != 0


def random_scenario(seed: int, out_dir: str | Path, *, size_m: float = 30.0, res: float = 0.25,
                    v_max: float = 1.0, n_obstacles: tuple[int, int] = (3, 8)) -> Scenario:
    rng = np.random.default_rng(seed)
    n = int(round(size_m / res))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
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
    lines = [f"; random suite map, seed {seed}", f"; resolution = {res}", "; origin = 0.0, 0.0"]
    lines += ["".join("#" if c else "." for c in row) for row in occ[::-1]]
    map_path = out_dir / f"suite_{seed}.txt"
    map_path.write_text("\n".join(lines) + "\n")

    line = b - a
    L = float(np.hypot(*line))
    u = line / L
    heading = math.atan2(u[1], u[0])
    obstacles = []
    for i in range(int(rng.integers(n_obstacles[0], n_obstacles[1] + 1))):
        pattern = PATTERNS[int(rng.integers(0, 3))]
        f = rng.uniform(0.3, 0.8)
        P = a + f * line
        t_p = f * L / (0.8 * v_max)
        if pattern == "crossing":
            ang = heading + rng.choice([-1, 1]) * rng.uniform(math.radians(60), math.radians(120))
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
    doc = {
        "name": f"suite_{seed}", "duration_s": 120.0, "seed": int(seed),
        "map": {"file": str(map_path)},
        "rover": {"start": [float(a[0]), float(a[1]), heading], "radius_m": 0.3, "v_max": v_max},
        "goal": {"xy": [float(b[0]), float(b[1])], "tolerance_m": 0.3},
        "sensor": {"range_m": 8.0, "rate_hz": 10.0, "noise_m": 0.05, "miss_prob": 0.05, "latency_s": 0.05},
        "obstacles": obstacles,
    }
    return parse_scenario(doc, f"suite_{seed}", out_dir)


def _inside_len(p: np.ndarray, d: np.ndarray, size: float, margin: float) -> float:
    """How far from p along unit d before leaving [margin, size - margin]^2."""
    t = math.inf
    for k in range(2):
        if d[k] > 1e-9:
            t = min(t, (size - margin - p[k]) / d[k])
        elif d[k] < -1e-9:
            t = min(t, (margin - p[k]) / d[k])
    return max(t, 0.0)

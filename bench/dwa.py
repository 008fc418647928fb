"""DWA benchmark: one decision with 2,000 (v, w) samples, 3 s horizon at 0.1 s, 20 tracks.

    python -m bench.dwa

Scene: a 30 m x 30 m map at 0.1 m with random blocks, the rover in the middle at speed, 20
tracks 1.5-12 m away moving at up to 0.8 m/s. Prints median and p99 of ``dwa_step`` (mode
full and paper) over 3 x 300 calls with jittered states, as wall time and as the thread's CPU
time (the difference is the machine preempting the process), the cost per rollout, and two peers
measured in the same run on the same scene:
- ``numpy``: a plain numpy evaluation of the same rollouts (a (samples, steps, tracks)
  tensor), which is also checked to give the same admissible set;
- ``python loop``: one Python rollout per sample, as PythonRobotics' DWA does, timed on 240
  samples and reported per rollout.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np

from rovernav.control import DWAConfig, RobotLimits, RobotState, dwa_step
from rovernav.control.dwa import evaluate_samples, rollout
from rovernav.maps import OccupancyGrid
from rovernav.maps.generate import random_rectangles

LIM = RobotLimits(v_min=-0.3, v_max=1.0, w_max=1.5)
CFG = DWAConfig(mode="full", n_v=40, n_w=50, horizon_s=3.0, step_s=0.1)


class Obstacles:
    def __init__(self, pos, vel, radius, sigma):
        self.pos, self.vel, self.radius = pos, vel, radius
        self.pos_cov = np.eye(2)[None] * (sigma ** 2)[:, None, None]


def scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    occ = random_rectangles(300, 0.06, seed=seed, max_side=25)
    occ[130:170, 130:170] = False
    grid = OccupancyGrid(occ, 0.1)
    ang = rng.uniform(-math.pi, math.pi, 20)
    rad = rng.uniform(1.5, 12.0, 20)
    pos = np.stack([15 + rad * np.cos(ang), 15 + rad * np.sin(ang)], 1)
    sp = rng.uniform(0, 0.8, 20)
    hd = rng.uniform(-math.pi, math.pi, 20)
    vel = np.stack([sp * np.cos(hd), sp * np.sin(hd)], 1)
    return grid, Obstacles(pos, vel, np.full(20, 0.3), rng.uniform(0.05, 0.3, 20))


def numpy_admissible(state, V, W, grid, obs, cfg, lim):
    """The same admissibility as the kernel in plain numpy (mode full)."""
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    times = np.arange(n_t + 1) * cfg.step_s
    traj = rollout(state, V, W, times)
    col = np.floor((traj[..., 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
    row = np.floor((traj[..., 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
    inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
    res = grid.resolution
    # the field's bound: the best of the four cell centres around each point (df there less the
    # distance to it), less half a cell's diagonal
    fx = (traj[..., 0] - grid.origin[0]) / res - 0.5
    fy = (traj[..., 1] - grid.origin[1]) / res - 0.5
    c0, r0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    d = np.full(traj.shape[:-1], -np.inf)
    for dr in (0, 1):
        for dc in (0, 1):
            r, c = r0 + dr, c0 + dc
            on = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width)
            dist = np.hypot(traj[..., 0] - grid.origin[0] - (c + 0.5) * res, traj[..., 1] - grid.origin[1] - (r + 0.5) * res)
            b = grid.distance_field[np.clip(r, 0, grid.height - 1), np.clip(c, 0, grid.width - 1)] - dist
            d = np.where(on, np.maximum(d, b), d)
    d = np.where(inside, d, -1.0)
    slack = res / math.sqrt(2.0) + 0.5 * np.abs(V)[:, None] * cfg.step_s
    bound = d - lim.radius - slack
    floor = np.minimum(0.0, bound[:, :1] - 1e-3)          # already <= 0: no step closer than now
    # the speed margin, at most the way driven, where the start is clear of the bound; a start
    # short of the margin its speed asks for: no step shorter
    clear0 = floor >= 0.0
    bound = bound - np.where(clear0, np.minimum(cfg.wall_margin_s, times[None, :]) * np.abs(V)[:, None], 0.0)
    floor = np.where(clear0, np.minimum(0.0, bound[:, :1] - cfg.wall_margin_s * abs(state.v) - 1e-3), floor)
    # (or, there, no lower than at the start in the field interpolated at the rover's position)
    fx = (traj[..., 0] - grid.origin[0]) / res - 0.5
    fy = (traj[..., 1] - grid.origin[1]) / res - 0.5
    c0, r0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    tx, ty = fx - c0, fy - r0
    df = grid.distance_field

    def at(r, c):
        return df[np.clip(r, 0, grid.height - 1), np.clip(c, 0, grid.width - 1)]
    e = (1 - ty) * ((1 - tx) * at(r0, c0) + tx * at(r0, c0 + 1)) + ty * ((1 - tx) * at(r0 + 1, c0) + tx * at(r0 + 1, c0 + 1))
    # (the field escape holds only where the start itself is within the bound, not where it only
    # lacks the speed margin: there a step may lack no more than the start)
    step_ok = (bound > floor) | (~clear0 & (e >= e[:, :1] - 1e-6) & inside)
    ok = np.cumprod(step_ok, axis=1).astype(bool).all(axis=1)
    sigma = np.sqrt(np.linalg.eigvalsh(obs.pos_cov)[:, -1])
    pred = obs.pos[None] + times[:, None, None] * obs.vel[None]
    R = obs.radius + lim.radius + cfg.sigma_k * sigma
    d0 = np.hypot(obs.pos[:, 0] - state.x, obs.pos[:, 1] - state.y)
    R = np.where(d0 < R, np.maximum(d0 - 1e-3, 0.0), R)      # inside already: get no closer
    gap = np.linalg.norm(traj[:, :, None, :2] - pred[None], axis=-1) - R
    return ok & (gap.min(axis=(1, 2)) > 0), gap.min(axis=(1, 2))


def python_loop(state, V, W, grid, obs, cfg, lim):
    """PythonRobotics-style: one Python rollout per sample, min distance per step."""
    n_t = int(round(cfg.horizon_s / cfg.step_s))
    best = -1.0
    for v, w in zip(V, W):
        x, y, th = state.x, state.y, state.yaw
        dmin = 1e9
        for i in range(1, n_t + 1):
            th += w * cfg.step_s
            x += v * math.cos(th) * cfg.step_s
            y += v * math.sin(th) * cfg.step_s
            t = i * cfg.step_s
            for (px, py), (vx, vy) in zip(obs.pos, obs.vel):
                dmin = min(dmin, math.hypot(x - px - vx * t, y - py - vy * t))
        best = max(best, dmin)
    return best


def window(state):
    dt = CFG.control_dt
    vs = np.linspace(max(LIM.v_min, state.v - LIM.dec_v * dt), min(LIM.v_max, state.v + LIM.acc_v * dt), CFG.n_v)
    ws = np.linspace(max(-LIM.w_max, state.w - LIM.dec_w * dt), min(LIM.w_max, state.w + LIM.acc_w * dt), CFG.n_w)
    V, W = np.meshgrid(vs, ws, indexing="ij")
    return V.ravel(), W.ravel()


def main() -> int:
    grid, obs = scene()
    _ = grid.distance_field
    rng = np.random.default_rng(1)
    goal = (27.0, 27.0)
    states = [RobotState(15 + rng.normal(0, 0.3), 15 + rng.normal(0, 0.3), rng.uniform(-math.pi, math.pi),
                         rng.uniform(0.3, 0.9), rng.uniform(-0.5, 0.5)) for _ in range(300)]
    dwa_step(states[0], goal, goal, grid, LIM, CFG, obs)          # compile / load the cache
    samples = 0
    out = {}
    variants = {"full": {"mode": "full"}, "full, no speed limit near tracks": {"mode": "full", "separation_time_s": 0.0},
                "paper": {"mode": "paper"}}
    for mode, over in variants.items():
        cfg = DWAConfig(**{**CFG.__dict__, **over})
        for st in states[:20]:
            dwa_step(st, goal, goal, grid, LIM, cfg, obs)
        ts, cpu = [], []
        for _ in range(3):
            for st in states:
                s, c = time.perf_counter(), time.thread_time()
                r = dwa_step(st, goal, goal, grid, LIM, cfg, obs)
                ts.append(time.perf_counter() - s)
                cpu.append(time.thread_time() - c)
                samples = r.samples
        out[mode] = (np.array(ts) * 1e3, np.array(cpu) * 1e3, samples)
    # the crowd decision (crowd_step): 8 of the 20 tracks moved to within 1.2-3.5 m of the rover
    crowd = SimpleNamespace(**obs.__dict__)
    crowd.pos = obs.pos.copy()
    ang = rng.uniform(-math.pi, math.pi, 8)
    crowd.pos[:8] = np.column_stack([15 + rng.uniform(1.2, 3.5, 8) * np.cos(ang), 15 + rng.uniform(1.2, 3.5, 8) * np.sin(ang)])
    for st in states[:20]:
        dwa_step(st, goal, goal, grid, LIM, CFG, crowd)
    ts, cpu, n_crowd, n_s = [], [], 0, []
    for st in states:
        s, c = time.perf_counter(), time.thread_time()
        r = dwa_step(st, goal, goal, grid, LIM, CFG, crowd)
        ts.append(time.perf_counter() - s)
        cpu.append(time.thread_time() - c)
        n_crowd += r.crowd
        n_s.append(r.samples)
    out[f"full, in a crowd ({n_crowd} of {len(states)} crowd decisions)"] = (np.array(ts) * 1e3, np.array(cpu) * 1e3,
                                                                             float(np.median(n_s)))
    n_t = int(round(CFG.horizon_s / CFG.step_s))
    # numpy peer, and the admissible sets compared
    tn, mismatch = [], 0
    for st in states[:60]:
        V, W = window(st)
        s = time.perf_counter()
        adm_np, _ = numpy_admissible(st, V, W, grid, obs, CFG, LIM)
        tn.append(time.perf_counter() - s)
        ev = evaluate_samples(st, V, W, goal, grid, LIM, CFG, obs)
        mismatch += int((ev.admissible != adm_np).sum())
    tn = np.array(tn) * 1e3
    st = states[0]
    V, W = window(st)
    idx = np.linspace(0, len(V) - 1, 240).astype(int)
    s = time.perf_counter()
    python_loop(st, V[idx], W[idx], grid, obs, CFG, LIM)
    tp = (time.perf_counter() - s) * 1e3
    med = float(np.median(out["full"][0]))
    print(f"scene: {grid.width}x{grid.height} cells at {grid.resolution} m, {len(obs.pos)} tracks, "
          f"{samples} samples x {n_t} steps")
    for mode, (ts, cpu, n_s) in out.items():
        print(f"dwa_step {mode:33s}: wall median {np.median(ts):.3f} ms, p99 {np.percentile(ts, 99):.3f} ms; "
              f"thread CPU median {np.median(cpu):.3f} ms, p99 {np.percentile(cpu, 99):.3f} ms; "
              f"{np.median(ts) * 1e3 / n_s:.3f} us per rollout ({n_s:.0f} samples)")
    print(f"numpy tensor evaluation (admissibility only): median {np.median(tn):.3f} ms "
          f"-> dwa_step/numpy {med / np.median(tn):.2f}; samples classified differently: {mismatch} of {60 * len(V)}")
    print(f"python loop (PythonRobotics style), 240 rollouts: {tp:.1f} ms, {tp * 1e3 / 240:.1f} us per rollout "
          f"-> dwa_step per rollout / python {med / samples / (tp / 240):.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The compiled loops of the local controller against the numpy code they replaced (kept here
as the reference): the same results, bit for bit, on seeded random inputs."""

import math

import numpy as np

from rovernav.control import _local_kernel as lk
from rovernav.control.dwa import RobotLimits, RobotState, arc_step, ramp_rollout
from rovernav.control.follow import PathFollower
from rovernav.control.local import _nudge_candidates, _nudge_profile, _resample, nudge, visible_carrot
from rovernav.maps.grid import OccupancyGrid


def _ref_visible_carrot(follower, progress, xy, grid, radius, lookahead):
    df = grid.distance_field
    need = radius + 0.5 * grid.resolution
    s = np.arange(progress + lookahead, progress, -0.25)
    if len(s):
        s = np.minimum(s, follower.length)
        cx = np.interp(s, follower.cum, follower.path[:, 0])
        cy = np.interp(s, follower.cum, follower.path[:, 1])
        along = np.arange(progress, s[0] + 1e-9, 0.5 * grid.resolution)
        ax = np.interp(along, follower.cum, follower.path[:, 0])
        ay = np.interp(along, follower.cum, follower.path[:, 1])
        acol = np.clip(np.floor((ax - grid.origin[0]) / grid.resolution).astype(np.int64), 0, grid.width - 1)
        arow = np.clip(np.floor((ay - grid.origin[1]) / grid.resolution).astype(np.int64), 0, grid.height - 1)
        run_min = np.minimum.accumulate(df[arow, acol])
        k = np.clip(np.searchsorted(along, s, side="right") - 1, 0, len(along) - 1)
        need_i = np.minimum(need, np.maximum(run_min[k] - 0.5 * grid.resolution, 0.0))
        n = max(int(math.ceil(float(np.hypot(cx - xy[0], cy - xy[1]).max()) / (0.5 * grid.resolution))), 1)
        f = np.linspace(0.0, 1.0, n + 1)[None, :]
        col = np.floor((xy[0] + f * (cx[:, None] - xy[0]) - grid.origin[0]) / grid.resolution).astype(np.int64)
        row = np.floor((xy[1] + f * (cy[:, None] - xy[1]) - grid.origin[1]) / grid.resolution).astype(np.int64)
        inside = ((row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)).all(axis=1)
        clear = np.zeros(len(s), bool)
        if inside.any():
            clear[inside] = (df[row[inside], col[inside]] > need_i[inside, None]).all(axis=1)
        ok = np.flatnonzero(clear)
        if len(ok):
            return float(cx[ok[0]]), float(cy[ok[0]])
    return follower.point_at(progress + min(lookahead, 1.0))


def _ref_resample(poly, step):
    seg = np.diff(poly, axis=0)
    L = np.hypot(seg[:, 0], seg[:, 1])
    n = np.maximum(np.ceil(L / step).astype(np.int64), 1)
    k = np.repeat(np.arange(len(L)), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    j = np.arange(int(n.sum())) - np.repeat(first, n) + 1
    return np.vstack([poly[:1], poly[k] + (j / np.repeat(n, n))[:, None] * seg[k]])


def _ref_course_points(pts, P, D):
    """(K, n) distances from each track's course (P + f D, f in [0, 1]) to each path point, and
    the course's closest points (K, n, 2)."""
    L2 = (D ** 2).sum(axis=1)
    F = np.clip(np.einsum("knc,kc->kn", pts[None] - P[:, None], D) / np.maximum(L2, 1e-9)[:, None], 0.0, 1.0)
    F[L2 <= 1e-9] = 0.0
    Q = P[:, None] + F[..., None] * D[:, None]
    return np.hypot(pts[None, :, 0] - Q[..., 0], pts[None, :, 1] - Q[..., 1]), Q


def _ref_courses(pts, P, D):
    dist, Q = _ref_course_points(pts, P, D)
    imin = dist.argmin(axis=1)
    return dist[np.arange(len(P)), imin], imin, Q[np.arange(len(P)), imin]


def _ref_project(fo, lo, hi, x, y):
    a = fo.path[lo:hi]
    d = fo.path[lo + 1:hi + 1] - a
    L2 = np.maximum((d ** 2).sum(axis=1), 1e-18)
    f = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / L2, 0.0, 1.0)
    dist = np.hypot(a[:, 0] + f * d[:, 0] - x, a[:, 1] + f * d[:, 1] - y)
    j = int(np.argmin(dist))
    return float(fo.cum[lo + j] + f[j] * fo.seg_len[lo + j]), float(dist[j])


def _ref_ramp_rollout(state, v_t, w_t, n_t, step, limits):
    out = np.empty((n_t + 1, 3))
    x, y, yaw, v, w = state.x, state.y, state.yaw, state.v, state.w
    out[0] = x, y, yaw
    vr = v
    lag_a = step / (limits.stop_lag_s + step)
    for i in range(1, n_t + 1):
        m = (limits.acc_v if (vr * v_t >= 0.0 and abs(v_t) > abs(vr)) else limits.dec_v) * step
        vr = vr + min(max(v_t - vr, -m), m)
        m = (limits.acc_w if (w * w_t >= 0.0 and abs(w_t) > abs(w)) else limits.dec_w) * step
        w = w + min(max(w_t - w, -m), m)
        lags = limits.stop_lag_s > 0 and (not limits.is_car or (abs(vr) < abs(v) and vr * v >= 0.0))
        v = v + (vr - v) * lag_a if lags else vr     # (a skid-steer rover's speed lags speeding up too)
        we = min(max(w, -limits.w_limit(v)), limits.w_limit(v)) if limits.is_car else w
        x, y, yaw = arc_step(x, y, yaw, v, we, step)
        out[i] = x, y, yaw
    return out


def _ref_nudge(path: np.ndarray, carrot, obstacles, grid: OccupancyGrid, robot_r: float, look_s: float,
               sigma_k: float, margin: float, max_shift: float, sides: dict | None = None,
               rover_xy: tuple[float, float] | None = None, clearance: float | None = None):
    pts = _ref_resample(np.asarray(path, float), 0.25)
    seg = np.diff(pts, axis=0)
    seg = np.vstack([seg, seg[-1:]])
    nrm = np.stack([-seg[:, 1], seg[:, 0]], 1) / np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-9)[:, None]
    cov = np.asarray(obstacles.pos_cov, float).reshape(-1, 2, 2)
    sig = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
    shift = 0.0
    ids = list(getattr(obstacles, "ids", range(len(sig))))
    if sides is not None:
        for k in [k for k in sides if k not in ids]:
            del sides[k]
    P = np.asarray(obstacles.pos, float).reshape(-1, 2)
    Vv = np.asarray(obstacles.vel, float).reshape(-1, 2)
    rad = np.asarray(obstacles.radius, float).reshape(-1)
    need_all = rad + robot_r + sigma_k * sig + margin
    D = Vv * look_s                                                   # (K, 2) predicted course
    L2all = (D ** 2).sum(axis=1)
    # all tracks at once: closest point of each course to each path sample (K, n)
    dist_all, Q = _ref_course_points(pts, P, D)
    imin = dist_all.argmin(axis=1)
    conflict = dist_all[np.arange(len(P)), imin] < need_all
    for k in np.flatnonzero(conflict):
        tid, p, v, need, d, L2 = ids[k], P[k], Vv[k], need_all[k], D[k], float(L2all[k])
        i = int(imin[k])
        q = Q[k]
        sp = math.sqrt(L2) / look_s
        tangent = seg[i] / max(math.hypot(*seg[i]), 1e-9)
        if sp < 0.1 or abs(float(v @ tangent)) < 0.7 * sp:
            continue
        lateral = float((q[i] - pts[i]) @ nrm[i])     # > 0: the obstacle's course is left of the path
        j = int(np.argmin(np.hypot(*(pts - p).T)))
        obs_lat = float((p - pts[j]) @ nrm[j])
        rov_lat = 0.0 if rover_xy is None else float((np.asarray(rover_xy) - pts[0]) @ nrm[0])
        side = 1.0 if rov_lat - obs_lat > 0.3 else -1.0
        if sides is not None:
            side = sides.setdefault(tid, side)
        want = side * min(max(need + side * lateral, 0.0), max_shift)
        if abs(want) > abs(shift):
            shift, of, rel, who = want, (lateral, need, float(rad[k]) + robot_r), rov_lat - obs_lat, k
    if shift == 0.0:
        return path, carrot, 0.0
    df = grid.distance_field
    profile = _nudge_profile(pts, P[who], D[who], float(need_all[who]))
    for cand in _nudge_candidates(shift, *of, max_shift, other=math.copysign(1.0, shift) * rel <= 0.15):
        moved = pts + (cand * profile)[:, None] * nrm
        col = np.floor((moved[:, 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
        row = np.floor((moved[:, 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
        ok = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
        if ok.all() and (df[row, col] > robot_r + max(grid.resolution, clearance or 0.0)).all():
            j = int(np.argmin(np.hypot(*(pts - np.asarray(carrot)).T)))
            return moved, (float(moved[j, 0]), float(moved[j, 1])), float(cand)
    return path, carrot, 0.0


def test_the_local_kernels_equal_the_numpy_code_they_replaced():
    rng = np.random.default_rng(0)
    found = 0
    for _ in range(400):
        H, W = (int(v) for v in rng.integers(20, 70, 2))
        grid = OccupancyGrid(rng.random((H, W)) < rng.uniform(0.0, 0.12), float(rng.choice([0.05, 0.1, 0.2])),
                             (float(rng.uniform(-30, 30)), float(rng.uniform(-30, 30))))
        x0, x1, y0, y1 = grid.extent
        k = int(rng.integers(2, 9))
        pts = np.column_stack([rng.uniform(x0, x1, k), rng.uniform(y0, y1, k)])
        if k > 2 and rng.random() < 0.3:
            pts[1] = pts[2]                       # a zero-length segment
        fo = PathFollower(pts, search_m=float(rng.uniform(1.0, 8.0)))
        prog = float(rng.uniform(0.0, fo.length))
        xy = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        r, la = float(rng.uniform(0.1, 0.5)), float(rng.uniform(0.0, 4.0))

        class FS:
            progress_m = prog
        ref = _ref_visible_carrot(fo, prog, xy, grid, r, la)
        assert visible_carrot(fo, FS, xy, grid, r, la) == ref
        found += ref != fo.point_at(prog + min(la, 1.0))
        step = float(rng.choice([0.05, 0.25, rng.uniform(0.01, 3.0)]))
        assert np.array_equal(_resample(pts, step), _ref_resample(pts, step))
        K = int(rng.integers(1, 20))
        P = np.column_stack([rng.uniform(x0, x1, K), rng.uniform(y0, y1, K)])
        D = rng.normal(0.0, 2.0, (K, 2)) * (rng.random((K, 1)) > 0.1)   # some standing
        dm, im, qx, qy = lk.closest_on_courses(pts, P, D)
        rd, ri, rq = _ref_courses(pts, P, D)
        assert np.array_equal(dm, rd) and np.array_equal(im, ri) and np.array_equal(np.column_stack([qx, qy]), rq)
        lo = int(rng.integers(0, len(fo.seg_len)))
        hi = int(rng.integers(lo + 1, len(fo.seg_len) + 1))
        qx_, qy_ = float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))
        assert lk.project(fo.path, fo.cum, fo.seg_len, lo, hi, qx_, qy_) == _ref_project(fo, lo, hi, qx_, qy_)
        lim = RobotLimits(steering=str(rng.choice(["skid", "car"])), stop_lag_s=float(rng.choice([0.0, 0.3, 0.7])))
        st = RobotState(xy[0], xy[1], float(rng.uniform(-4, 4)), float(rng.uniform(-0.3, 1.0)),
                        float(rng.choice([0.0, rng.uniform(-1.5, 1.5)])))
        vt, wt = float(rng.uniform(-0.3, 1.0)), float(rng.choice([0.0, rng.uniform(-1.5, 1.5)]))
        n_t = int(rng.integers(1, 40))
        assert np.array_equal(ramp_rollout(st, vt, wt, n_t, 0.1, lim), _ref_ramp_rollout(st, vt, wt, n_t, 0.1, lim))
    assert found > 100          # the line-of-sight search found its carrot in many of them


def test_the_compiled_nudge_equals_the_numpy_nudge():
    """Head-on, overtaking and crossing tracks on and beside random paths, some near obstacles:
    the shifted path, its carrot, the shift and the sides kept per track all equal."""
    from types import SimpleNamespace
    rng = np.random.default_rng(1)
    nudged = 0
    for _ in range(500):
        H, W = (int(v) for v in rng.integers(40, 90, 2))
        grid = OccupancyGrid(rng.random((H, W)) < rng.uniform(0.0, 0.02), 0.1, (0.0, 0.0))
        k = int(rng.integers(2, 6))
        path = np.column_stack([np.sort(rng.uniform(0.5, W * 0.1 - 0.5, k)), rng.uniform(0.5, H * 0.1 - 0.5, k)])
        K = int(rng.integers(1, 12))
        seg = rng.integers(0, k - 1, K)
        along = path[seg + 1] - path[seg]
        unit = along / np.maximum(np.hypot(along[:, 0], along[:, 1]), 1e-9)[:, None]
        pos = path[seg] + rng.uniform(0, 1, (K, 1)) * along + rng.normal(0, 0.2, (K, 2))
        vel = unit * rng.choice([-1.0, 1.0], (K, 1)) * rng.uniform(0.1, 1.2, (K, 1)) + rng.normal(0, 0.1, (K, 2))
        obs = SimpleNamespace(ids=np.arange(K) + 10, pos=pos, vel=vel, radius=rng.uniform(0.2, 0.4, K),
                              pos_cov=np.tile(np.eye(2), (K, 1, 1)) * rng.uniform(0.001, 0.05, (K, 1, 1)))
        rover = tuple(path[0] + rng.normal(0, 0.2, 2)) if rng.random() < 0.8 else None
        clearance = float(rng.choice([0.0, 0.1, 0.25]))
        args = (path, tuple(path[1]), obs, grid, 0.3, 5.0, 2.0, 0.3, 0.8)
        s_new, s_ref = {3: 1.0, 10: -1.0}, {3: 1.0, 10: -1.0}     # a gone track's side, a kept one
        new = nudge(*args, s_new, rover, clearance)
        ref = _ref_nudge(*args, s_ref, rover, clearance)
        assert np.array_equal(np.asarray(new[0]), np.asarray(ref[0])) and new[1:] == ref[1:] and s_new == s_ref
        nudged += new[2] != 0.0
    assert nudged > 30          # (most shifts are refused by an obstacle or not needed)


def test_the_path_window_and_point_at_equal_the_numpy_ones():
    rng = np.random.default_rng(9)
    for _ in range(500):
        k = int(rng.integers(1, 15))
        p = rng.uniform(-10, 10, (k, 2))
        if k > 2 and rng.random() < 0.3:
            p[1] = p[2]                       # a zero-length segment: equal arc lengths
        fo = PathFollower(p)
        s0, s1 = float(rng.uniform(-1, fo.length + 1)), float(rng.uniform(-1, fo.length + 1))
        if rng.random() < 0.2:
            s0 = float(fo.cum[min(1, len(fo.cum) - 1)])     # exactly on a vertex
        a, b = max(s0, 0.0), min(s1, fo.length)
        inner = fo.path[(fo.cum > a) & (fo.cum < b)]
        assert np.array_equal(fo.window(s0, s1), np.vstack([fo.point_at(a), inner, fo.point_at(max(b, a))]))
        s = min(max(s0, 0.0), fo.length)
        i = int(np.clip(np.searchsorted(fo.cum, s, side="right") - 1, 0, len(fo.seg_len) - 1))
        f = 0.0 if fo.seg_len[i] == 0 else (s - fo.cum[i]) / fo.seg_len[i]
        assert fo.point_at(s0) == (float(fo.path[i, 0] + f * (fo.path[i + 1, 0] - fo.path[i, 0])),
                                   float(fo.path[i, 1] + f * (fo.path[i + 1, 1] - fo.path[i, 1])))


def test_the_kernels_arange_is_numpys():
    """numba's np.arange steps by the step itself; numpy's by the difference of its first two
    values: they differ in the last bits (a car's carrot moved 0.25 m on it, edge seed 3)."""
    rng = np.random.default_rng(0)
    for _ in range(20000):
        a = float(rng.uniform(-50, 50))
        step = float(rng.choice([0.025, 0.05, -0.25, rng.uniform(0.001, 1.0), -rng.uniform(0.001, 1.0)]))
        b = a + float(rng.uniform(-3, 3))
        assert np.array_equal(lk.np_arange(a, b, step), np.arange(a, b, step))


def _ref_path_clearance(path, grid):
    seg = np.diff(path, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    if cum[-1] <= 0:
        return math.inf
    s = np.arange(0.0, cum[-1] + 1e-9, 0.5 * grid.resolution)
    x = np.interp(s, cum, path[:, 0])
    y = np.interp(s, cum, path[:, 1])
    col = np.clip(np.floor((x - grid.origin[0]) / grid.resolution).astype(np.int64), 0, grid.width - 1)
    row = np.clip(np.floor((y - grid.origin[1]) / grid.resolution).astype(np.int64), 0, grid.height - 1)
    return float(grid.distance_field[row, col].min())


def test_the_path_clearance_equals_the_numpy_one():
    from rovernav.control.dwa import _path_clearance
    rng = np.random.default_rng(4)
    for _ in range(500):
        H, W = (int(v) for v in rng.integers(20, 70, 2))
        grid = OccupancyGrid(rng.random((H, W)) < rng.uniform(0.0, 0.12), float(rng.choice([0.05, 0.1])),
                             (float(rng.uniform(-30, 30)), float(rng.uniform(-30, 30))))
        x0, x1, y0, y1 = grid.extent
        k = int(rng.integers(1, 9))
        path = np.column_stack([rng.uniform(x0 - 1, x1 + 1, k), rng.uniform(y0 - 1, y1 + 1, k)])
        if k > 2 and rng.random() < 0.3:
            path[1] = path[2]
        assert _path_clearance(path, grid) == _ref_path_clearance(path, grid)


def _ref_window_samples(state, limits, cfg, v_lo, v_hi):
    from rovernav.control.dwa import _w_band, creeping
    w_lo, w_hi = _w_band(state, limits, cfg.control_dt)
    vs = np.linspace(v_lo, v_hi, cfg.n_v)
    crawl = creeping(vs, state.v, limits, cfg.control_dt)
    if crawl.any():
        vs = np.unique(np.where(crawl, 0.0, vs))
    if not limits.is_car:
        ws = np.linspace(w_lo, w_hi, cfg.n_w)
        if w_lo < 0 < w_hi:
            ws = np.union1d(ws, [0.0])
        V, W = np.meshgrid(vs, ws, indexing="ij")
        return V.ravel(), W.ravel()
    lim = np.minimum(np.abs(vs) / limits.min_turn_radius, limits.w_max)
    lo = np.maximum(w_lo, -lim)
    hi = np.minimum(w_hi, lim)
    empty = lo > hi
    near = np.clip(state.w, -lim, lim)
    lo = np.where(empty, near, lo)
    hi = np.where(empty, near, hi)
    f = np.linspace(0.0, 1.0, cfg.n_w)
    W = lo[:, None] + f[None, :] * (hi - lo)[:, None]
    V = np.repeat(vs[:, None], cfg.n_w, axis=1)
    zero = (lo < 0) & (hi > 0)
    return np.concatenate([V.ravel(), vs[zero]]), np.concatenate([W.ravel(), np.zeros(int(zero.sum()))])


def _ref_with_targets(state, limits, cfg, V, W, v_lo, v_hi, v_top):
    from rovernav.control.dwa import _w_band
    w_lo, w_hi = _w_band(state, limits, cfg.control_dt)
    vt, wt = np.meshgrid(np.linspace(limits.v_min, max(v_top, limits.v_min), cfg.n_v_targets),
                         np.linspace(-limits.w_max, limits.w_max, cfg.n_w_targets), indexing="ij")
    vt, wt = vt.ravel(), wt.ravel()
    far = (vt < v_lo - 1e-9) | (vt > v_hi + 1e-9) | (wt < w_lo - 1e-9) | (wt > w_hi + 1e-9)
    vt, wt = vt[far], wt[far]
    ramp = np.concatenate([np.zeros(len(V), np.bool_), np.ones(len(vt), np.bool_)])
    return np.concatenate([V, vt]), np.concatenate([W, wt]), ramp


def test_the_window_samples_and_targets_equal_the_numpy_ones():
    """The dynamic window (skid and car, with and without creeps) and the crowd decision's
    targets beyond it, sample for sample."""
    from rovernav.control.dwa import DWAConfig, _with_targets, creeping, speed_window, window_samples
    rng = np.random.default_rng(6)
    crept = 0
    for _ in range(3000):
        car = bool(rng.random() < 0.5)
        lim = RobotLimits(steering="car" if car else "skid", min_speed=float(rng.choice([0.0, 0.1, 0.2])),
                          min_turn_radius=float(rng.uniform(0.5, 2.0)), w_max=float(rng.uniform(0.5, 2.0)))
        cfg = DWAConfig(n_v=int(rng.integers(2, 15)), n_w=int(rng.integers(3, 30)))
        st = RobotState(0.0, 0.0, 0.0, float(rng.choice([0.0, 0.02, -0.05, rng.uniform(-0.3, 1.0)])),
                        float(rng.choice([0.0, rng.uniform(-lim.w_max, lim.w_max)])))
        v_top = float(rng.uniform(0.0, 1.0))
        v_lo, v_hi = speed_window(st.v, lim, cfg.control_dt, v_top)
        V, W = window_samples(st, lim, cfg, v_lo, v_hi)
        rV, rW = _ref_window_samples(st, lim, cfg, v_lo, v_hi)
        assert np.array_equal(V, rV) and np.array_equal(W, rW)
        crept += bool(creeping(np.linspace(v_lo, v_hi, cfg.n_v), st.v, lim, cfg.control_dt).any())
        got = _with_targets(st, lim, cfg, V, W, v_lo, v_hi, v_top)
        ref = _ref_with_targets(st, lim, cfg, rV, rW, v_lo, v_hi, v_top)
        assert all(np.array_equal(a, b) for a, b in zip(got, ref)) and got[2].dtype == np.bool_
    assert crept > 100             # creeps turned into stops (fewer samples) in many of them

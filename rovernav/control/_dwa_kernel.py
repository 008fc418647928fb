"""Compiled DWA evaluation: every (v, w) sample rolled out and checked in one pass.

No (samples x steps x obstacles) tensor is built: each sample's arc is stepped with a rotation
recurrence (no trigonometry per step), the distance field is read at every step, and moving
obstacles are compared in squared distance, with a per-obstacle bound that skips obstacles
which cannot come within the critic's cap during the horizon. A sample stops being evaluated
as soon as it is inadmissible.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MODE_CLASSIC = 0   # moving obstacles as static discs at their current positions
MODE_PAPER = 1     # as classic for admissibility, plus eq. 18 at t_end
MODE_FULL = 2      # predicted positions at every step, inflated by radius and uncertainty
HALF_DIAG = 0.7071067811865476
SQRT2 = 1.4142135623730951
TIGHT_M = 0.1      # m: the static bound reads the four centres around the rover below this (field_bound)


@njit(cache=True, nogil=True)
def interp_field(df, x, y, ox, oy, res):
    """The distance field at (x, y), bilinear between the cell centres (clamped at the edge)."""
    H, Wd = df.shape
    fx = (x - ox) / res - 0.5
    fy = (y - oy) / res - 0.5
    c = int(math.floor(fx))
    r = int(math.floor(fy))
    tx = fx - c
    ty = fy - r
    c0 = min(max(c, 0), Wd - 1)
    c1 = min(max(c + 1, 0), Wd - 1)
    r0 = min(max(r, 0), H - 1)
    r1 = min(max(r + 1, 0), H - 1)
    return ((1.0 - ty) * ((1.0 - tx) * df[r0, c0] + tx * df[r0, c1])
            + ty * ((1.0 - tx) * df[r1, c0] + tx * df[r1, c1]))


@njit(cache=True, nogil=True, inline="always")
def field_bound(df, x, y, ox, oy, res, row, col, enough):
    """A lower bound of the distance from (x, y), in cell (row, col) of the grid, to the nearest
    obstacle cell's square. df holds centre-to-centre distances (the distance to the obstacle
    centres, which is 1-Lipschitz, read at the cell centres): each of the four cell centres c
    around the point gives df(c) - |p - c|, the largest of them holds, and a square reaches
    res / sqrt(2) closer than its centre. (The point's own cell alone loses up to res / sqrt(2)
    more: at 0.1 m cells a car with 0.15 m to spare on each side of a passage saw none.) A
    centre whose df is no larger than the best so far cannot beat it; centres off the grid are
    left out. Where the own cell's bound is above ``enough`` already (no check or critic tells
    larger values apart), the other centres are not read."""
    H, Wd = df.shape
    qx = x - ox - (col + 0.5) * res
    qy = y - oy - (row + 0.5) * res
    best = df[row, col] - math.sqrt(qx * qx + qy * qy)
    if best - HALF_DIAG * res > enough:
        return best - HALF_DIAG * res
    # the other three centres around the point: toward the side of the cell it is on
    dc = 1 if qx >= 0.0 else -1
    dr = 1 if qy >= 0.0 else -1
    for k in range(3):
        r = row + (dr if k != 1 else 0)
        c = col + (dc if k != 0 else 0)
        if r < 0 or r >= H or c < 0 or c >= Wd:
            continue
        f = df[r, c]
        if f <= best:
            continue
        ex = qx - (c - col) * res
        ey = qy - (r - row) * res
        b = f - math.sqrt(ex * ex + ey * ey)
        if b > best:
            best = b
    return best - HALF_DIAG * res


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "nsz", "arcp"})
def evaluate(x0, y0, yaw0, V, W, n_t, step, df, ox, oy, res, robot_r,
             opos, ovel, orad, osig, mode, sigma_k, cap, extend_s, clear_len, gx, gy,
             adm, clear, dyn, endx, endy, endyaw, goal_d, commit, static_cap, ttc, fault, fault_cos,
             ramp, v0, vd0, w0, acc_v, dec_v, acc_w, dec_w, car_r, growth, lag, wall_margin, n_static,
             lag_up=False):
    """Fill the per-sample outputs.

    ``cap``: distances beyond it are not told apart by the critics, so an obstacle that cannot
    come within ``cap`` of a sample during the horizon is not examined for it. ``dyn`` receives the eq. 18 end distance (paper) or the minimum
    gap over the horizon (full); +inf when no obstacle is near enough to matter.
    ``extend_s`` (full mode): the dynamic term also covers the time after the horizon, with
    the rover stopped at the end point and obstacles moving on for ``extend_s``.
    ``clear_len``: the arc length over which static clearance is compared (see below).
    ``goal_d``: the closest approach of the trajectory to (gx, gy).
    ``static_cap``: ``clear`` is exact below it; above it, it is only known to be above (steps
    whose clearance bound is sure to stay above it are not read from the field).
    ``commit`` (per sample): a predicted contact with a moving obstacle makes the sample
    inadmissible only up to this time (the rover can still brake after it, and re-decides every
    period); later ones count in the dynamic critic only. Static obstacles, and tracks with zero
    velocity, are checked over the whole horizon.
    ``fault`` (with ``commit``): within the commit time a contact with a moving obstacle rules a
    sample out only where the rover itself moves toward it or across its way: unless the
    obstacle is behind the moving rover's beam by more than ``fault_cos`` (the cosine of
    the bearing below -fault_cos), or the rover stands; the obstacle's disc grows by
    ``growth`` per second of prediction there (its velocity is an estimate).
    ``ramp`` (per sample): (V, W) is a target the rover reaches at its acceleration limits
    (``acc_v``/``dec_v``, ``acc_w``/``dec_w``) from its present (``v0``, ``w0``; the speed
    demand from ``vd0``, the demand it follows, which is ``v0`` without a lag), each step an
    exact arc at the step's velocities (a car's yaw rate held to |v| / ``car_r``); otherwise the
    arc is held from the start (the dynamic window's samples). ``lag`` > 0 (s): in a ramp the
    limited velocity is the speed demand, and while it slows down the vehicle's speed follows it
    with that first-order lag (a car whose speed loop coasts: its stop from v rolls v lag further
    than v^2 / (2 dec_v)); speeding up, the speed is the demand (the conservative side: lagging
    there too made fast samples look slow, and in the narrow worlds the car sped up into bends it
    could then not stop in), unless ``lag_up``: a skid-steer rover, whose yaw-rate demand is
    turned at the speed it has, so a speed that lags the demand turns tighter than the arc at
    the demand (a car's steering sets the curvature whatever its speed).
    ``wall_margin`` (s): against the map, each step keeps ``wall_margin |v|`` clear beyond the
    radius and the half step (v its own speed), but no more than the way driven since the start
    (the real firmware's car followed a rollout judged clear at 1.1 m/s 0.03 m into a post; a
    margin growing with v^2 instead, the same at 1 m/s, let it pass the post at 0.08-0.09 m in 3
    of 4 runs against 0.16-0.20 m in 13 of 13 with this one). Where the start lacks the margin
    its speed (``v0``) asks for, no step may lack more; where it is within the bound already, the
    rule is "no closer than now" without a margin. The clearance critic (``clear``) is the bound
    without it.
    ``n_static``: the map is checked over the first ``n_static`` steps only (``n_t``: all of
    them); the tracks over all ``n_t``.
    ``ttc`` (full mode): the first time a moving obstacle's inflated disc is predicted to reach
    the rover, over the horizon and the extension (+inf: never); the critic scores a later
    contact better than an earlier one.
    """
    S = V.shape[0]
    K = opos.shape[0]
    H, Wd = df.shape
    # the four-centre bound where the own cell's is within TIGHT_M of contact (where it decides
    # admissibility; above, the clearance critic reads the own cell's, as the cost of the other
    # centres on every step near obstacles was 8-14 % of a DWA step in bench.dwa)
    enough = robot_r + TIGHT_M
    c0 = math.cos(yaw0)
    s0 = math.sin(yaw0)
    horizon = n_t * step
    lag_a = step / (lag + step)     # a discrete first-order lag whose delay sums to exactly lag
    moving = 1.0 if mode == MODE_FULL else 0.0
    # per-obstacle inflated radius and how far it can move during the horizon
    R = np.empty(K)
    travel = np.zeros(K)
    for k in range(K):
        if mode == MODE_FULL:
            R[k] = orad[k] + robot_r + sigma_k * osig[k]
            travel[k] = math.hypot(ovel[k, 0], ovel[k, 1]) * horizon
        else:
            R[k] = orad[k] + robot_r
        # already inside the inflated disc (its estimate jittered toward the rover, or it came
        # closer while the rover stood): every trajectory would "collide" and the rover would be
        # stuck for good. Then the rule is "get no closer than now", which lets it back off or
        # turn away, and still forbids closing in
        d0 = math.hypot(opos[k, 0] - x0, opos[k, 1] - y0)
        if d0 < R[k]:
            R[k] = max(d0 - 1e-3, 0.0)
    # the obstacles' distance from the start less how far they and their discs reach: with the
    # sample's own reach it tells whether one can matter (the same for every sample)
    reach0 = np.empty(K)
    stands = np.empty(K, np.bool_)
    for k in range(K):
        reach0[k] = math.hypot(opos[k, 0] - x0, opos[k, 1] - y0) - travel[k] - R[k]
        stands[k] = mode != MODE_FULL or (ovel[k, 0] == 0.0 and ovel[k, 1] == 0.0)
    order = np.argsort(~stands, kind="mergesort")      # standing first, each group in index order
    # every sample starts where the rover is, so the dynamic critic's value (the smallest gap to
    # a moving track over the horizon) is at most the nearest moving track's gap now: a moving
    # track whose gap cannot fall below that (nor to a contact, its disc grown by growth over
    # the horizon) changes no sample's value or admissibility and is not examined
    cap_mov = cap
    thr = growth * horizon + 1e-9
    for k in range(K):
        if not stands[k]:
            cap_mov = min(cap_mov, max(math.hypot(opos[k, 0] - x0, opos[k, 1] - y0) - R[k], thr))
    n_standing = int(stands.sum())
    # the extension's segments (each moving obstacle's path over extend_s after the horizon), and
    # their distance from the start less the disc: a sample whose end point is nearer to its start
    # than this less the cap cannot score a gap below the cap against it (nor touch it)
    ext_ax = np.empty(K)
    ext_ay = np.empty(K)
    ext_d0 = np.full(K, math.inf)
    for k in range(K):
        ext_ax[k] = opos[k, 0] + ovel[k, 0] * horizon
        ext_ay[k] = opos[k, 1] + ovel[k, 1] * horizon
        ddx = ovel[k, 0] * extend_s
        ddy = ovel[k, 1] * extend_s
        L2 = ddx * ddx + ddy * ddy
        f = 0.0
        if L2 > 1e-12:
            f = min(max(((x0 - ext_ax[k]) * ddx + (y0 - ext_ay[k]) * ddy) / L2, 0.0), 1.0)
        ext_d0[k] = math.hypot(x0 - ext_ax[k] - f * ddx, y0 - ext_ay[k] - f * ddy) - R[k]
    # per-sample compacted copies of the obstacles that can matter (reused buffers)
    bx = np.empty(K)
    by = np.empty(K)
    bvx = np.empty(K)
    bvy = np.empty(K)
    bR2 = np.empty(K)
    bR = np.empty(K)
    dmin2 = np.empty(K)
    for s in range(S):
        v = V[s]
        w = W[s]
        rs = ramp[s]
        ca = math.cos(w * step)
        sa = math.sin(w * step)
        straight = abs(w) < 1e-9
        vbound = max(abs(v), abs(v0), abs(vd0)) if rs else abs(v)    # the speed is between v0, vd0 and v
        reach_s = vbound * horizon
        half_step = 0.5 * vbound * step
        floor = 0.0
        e0 = 0.0
        skip_to = 0
        step_len = vbound * step
        cv = v0
        cr = vd0          # the speed demand (= cv without a lag)
        cw = w0
        we = 0.0
        pw = 1e30
        yaw_acc = 0.0
        trav = 0.0
        # the ones that stand (zero velocity as examined) first: they count at every step, the
        # moving ones only while the sample is committed, so the loops below need no test per
        # obstacle
        n = 0
        for q in range(K):
            k = order[q]
            if reach0[k] - reach_s <= (cap if stands[k] else cap_mov):   # can come within the cap: examine
                bx[n] = opos[k, 0]
                by[n] = opos[k, 1]
                bvx[n] = ovel[k, 0] * moving
                bvy[n] = ovel[k, 1] * moving
                bR[n] = R[k]
                bR2[n] = R[k] * R[k]
                dmin2[n] = 1e30
                n += 1
            if q == n_standing - 1:
                n_stand = n
        dmin_static = 1e30
        first = math.inf
        ok = True
        gd2 = (gx - x0) ** 2 + (gy - y0) ** 2
        c = c0
        sn = s0
        x = x0
        y = y0
        for i in range(n_t + 1):
            t = i * step
            if i > 0 and rs:
                # toward the target at the limits (speeding up: acc, slowing or reversing: dec)
                m = (acc_v if (cr * v >= 0.0 and abs(v) > abs(cr)) else dec_v) * step
                cr += min(max(v - cr, -m), m)
                if lag > 0.0 and (lag_up or (abs(cr) < abs(cv) and cr * cv >= 0.0)):
                    cv += (cr - cv) * lag_a
                else:
                    cv = cr
                m = (acc_w if (cw * w >= 0.0 and abs(w) > abs(cw)) else dec_w) * step
                cw += min(max(w - cw, -m), m)
                we = cw
                if car_r > 0.0:
                    we = min(max(cw, -abs(cv) / car_r), abs(cv) / car_r)
                if we != pw:
                    ca = math.cos(we * step)
                    sa = math.sin(we * step)
                    pw = we
                cn = c * ca - sn * sa
                sn2 = sn * ca + c * sa
                if abs(we) < 1e-9:
                    x += cv * step * c
                    y += cv * step * sn
                else:
                    x += cv / we * (sn2 - sn)
                    y -= cv / we * (cn - c)
                c = cn
                sn = sn2
                yaw_acc += we * step
                trav += abs(cv) * step
            elif i > 0:
                cn = c * ca - sn * sa
                sn = sn * ca + c * sa
                c = cn
                if straight:
                    x = x0 + v * t * c0
                    y = y0 + v * t * s0
                else:
                    x = x0 + v / w * (sn - s0)
                    y = y0 - v / w * (c - c0)
            if i >= skip_to and i <= n_static:
                col = int(math.floor((x - ox) / res))
                row = int(math.floor((y - oy) / res))
                if row < 0 or row >= H or col < 0 or col >= Wd:
                    ok = False
                    break
                # a lower bound of the true clearance from the rover's disc to the obstacle
                # cells' squares (:func:`field_bound`); between two steps the rover moves
                # |v| step (half of it to the nearer end)
                # the speed margin, no more than the way driven from the start (where the
                # rover is known to be); none where the start is within the bound already
                mg = 0.0
                if floor >= 0.0:
                    mg = min(wall_margin * abs(cv), trav) if rs else min(wall_margin, t) * abs(v)
                d = field_bound(df, x, y, ox, oy, res, row, col, enough + half_step + mg) - robot_r - half_step
                if i == 0:
                    # where the bound is already <= 0 (no contact: it is conservative), the rule
                    # is "no step closer than now", so the rover can turn or back away instead
                    # of being stuck for good; elsewhere every step must keep the bound above 0
                    floor = min(0.0, d - 1e-3)
                    mfloor = floor
                    if floor < 0.0:
                        e0 = interp_field(df, x, y, ox, oy, res)
                    else:
                        # the margin the present speed asks for: where the start lacks it, no
                        # step may lack more (slowing down and turning away stay admissible)
                        mfloor = min(0.0, d - wall_margin * abs(v0) - 1e-3)
                if d - mg <= mfloor:
                    # the bound is not monotone in the true clearance (it jumps with the
                    # offset in the cell: a rover backing straight out of a wall it touched saw
                    # it fall 2.6 cm over the first 3 cm and stood for good, the unmapped world
                    # on scans): in that case the step passes where the field interpolated
                    # between cell centres at the rover's own position is no lower than at
                    # the start (the true distance, 1-Lipschitz, moves with it)
                    if floor >= 0.0 or interp_field(df, x, y, ox, oy, res) < e0 - 1e-6:
                        ok = False
                        break
                if d < dmin_static:
                    dmin_static = d
                # the bound falls by at most |v| step per step plus sqrt(2) res (the offset in
                # the cell, at both ends): the next steps whose bound is sure to stay above the
                # static cap (no critic tells such values apart) need not read the field
                room = d - max(static_cap, 1e-6) - SQRT2 * res - wall_margin * vbound
                if room > 0.0 and step_len > 0.0:
                    skip_to = i + 1 + int(room / step_len)
                elif room > 0.0:
                    skip_to = n_t + 1
            g2 = (gx - x) ** 2 + (gy - y) ** 2
            if g2 < gd2:
                gd2 = g2
            upto = n if t <= commit[s] else n_stand     # obstacles a contact with rules out
            hit = False
            # with ``fault`` the moving ones within the commit time rule a sample out only where
            # the rover moves toward them; the standing ones (and, without it, all) always do
            hard = n_stand if (fault and upto > n_stand) else upto
            for j in range(hard):
                dx = x - bx[j] - bvx[j] * t
                dy = y - by[j] - bvy[j] * t
                d2 = dx * dx + dy * dy
                dmin2[j] = min(dmin2[j], d2)
                hit |= d2 <= bR2[j]
            for j in range(hard, upto):
                dx = x - bx[j] - bvx[j] * t
                dy = y - by[j] - bvy[j] * t
                d2 = dx * dx + dy * dy
                dmin2[j] = min(dmin2[j], d2)
                rg = bR[j] + growth * t
                if d2 <= rg * rg:
                    # the rover's own speed toward the track: it must not be the one that
                    # drives into it; a track walking into a rover that moves away or
                    # across is scored (by when), not ruled out
                    vr = cv if rs else v
                    if vr * (c * dx + sn * dy) < fault_cos * abs(vr) * math.sqrt(d2):
                        hit = True
                    elif t < first:
                        first = t
            for j in range(upto, n):
                dx = x - bx[j] - bvx[j] * t
                dy = y - by[j] - bvy[j] * t
                d2 = dx * dx + dy * dy
                dmin2[j] = min(dmin2[j], d2)
                if d2 <= bR2[j] and t < first:
                    first = t
            if hit:
                ok = False
                break
        adm[s] = ok
        if not ok:
            continue
        # clearance compared over the same distance for every sample: a slow sample's arc is
        # continued geometrically (same curvature, closed form, in steps of half a cell or one
        # time step of travel) up to clear_len, so that slowing down near an obstacle does not
        # look like gaining clearance (a crawling sample would otherwise see only the spot it
        # stands on: a car, which cannot turn away in place, crawled along walls for good)
        # (a ramp continues from its end pose at its final velocities)
        if rs:
            px0, py0, pyaw, pv, pwr, base = x, y, yaw0 + yaw_acc, cv, we, trav
        else:
            px0, py0, pyaw, pv, pwr, base = x0, y0, yaw0, v, w, 0.0
        pc = math.cos(pyaw)
        ps = math.sin(pyaw)
        travelled = trav if rs else abs(v) * horizon
        if abs(pv) > 1e-6 and travelled < clear_len:
            ds = max(abs(pv) * step, 0.5 * res)
            while travelled < clear_len:
                travelled = min(travelled + ds, clear_len)
                tt = (travelled - base) / abs(pv)
                if abs(pwr) < 1e-9:
                    ex = px0 + pv * tt * pc
                    ey = py0 + pv * tt * ps
                else:
                    ex = px0 + pv / pwr * (math.sin(pyaw + pwr * tt) - ps)
                    ey = py0 - pv / pwr * (math.cos(pyaw + pwr * tt) - pc)
                col = int(math.floor((ex - ox) / res))
                row = int(math.floor((ey - oy) / res))
                if row < 0 or row >= H or col < 0 or col >= Wd:
                    dmin_static = min(dmin_static, 0.0)
                    break
                d = field_bound(df, ex, ey, ox, oy, res, row, col, enough + 0.5 * ds) - robot_r - 0.5 * ds
                if d < dmin_static:
                    dmin_static = max(d, 0.0)
        dyn_s = math.inf
        stat_s = dmin_static
        for j in range(n):
            gap = math.sqrt(dmin2[j]) - bR[j]
            if mode == MODE_FULL and (bvx[j] != 0.0 or bvy[j] != 0.0):
                if gap < dyn_s:
                    dyn_s = gap
            elif gap < stat_s:
                # classic / paper: current obstacle discs count as clearance; full: so do tracks
                # with exactly zero velocity (parked ones, see LocalController), which are static
                stat_s = gap
        if mode == MODE_FULL and extend_s > 0.0:
            # beyond the horizon the rover is assumed stopped at the end point (it can always
            # brake on its arc) while each obstacle keeps its velocity for extend_s more
            # seconds: ending up standing in an obstacle's way scores as badly as meeting it
            for k in range(K):
                if ovel[k, 0] == 0.0 and ovel[k, 1] == 0.0:
                    continue          # parked: counted as static clearance above
                if ext_d0[k] - reach_s > cap_mov:
                    continue          # beyond the cap from every end point this sample reaches
                ax = ext_ax[k]
                ay = ext_ay[k]
                dx = ovel[k, 0] * extend_s
                dy = ovel[k, 1] * extend_s
                L2 = dx * dx + dy * dy
                f = 0.0
                if L2 > 1e-12:
                    f = min(max(((x - ax) * dx + (y - ay) * dy) / L2, 0.0), 1.0)
                gap = math.hypot(x - ax - f * dx, y - ay - f * dy) - R[k]
                if gap < dyn_s:
                    dyn_s = gap
                if gap <= 0.0 and first > horizon:
                    # when: the first root of |p - a - u tau| = R over the extension
                    px = x - ax
                    py = y - ay
                    b = (px * ovel[k, 0] + py * ovel[k, 1])
                    u2 = ovel[k, 0] * ovel[k, 0] + ovel[k, 1] * ovel[k, 1]
                    c = px * px + py * py - R[k] * R[k]
                    tau = 0.0
                    if c > 0.0:
                        tau = (b - math.sqrt(max(b * b - u2 * c, 0.0))) / u2
                    first = min(first, horizon + max(tau, 0.0))
        if mode == MODE_PAPER:
            for k in range(K):       # eq. 18: end point to the predicted position at t_end
                px = opos[k, 0] + ovel[k, 0] * horizon
                py = opos[k, 1] + ovel[k, 1] * horizon
                de = math.hypot(x - px, y - py)
                if de < dyn_s:
                    dyn_s = de
        clear[s] = stat_s
        dyn[s] = dyn_s
        ttc[s] = first
        endx[s] = x
        endy[s] = y
        endyaw[s] = yaw0 + (yaw_acc if rs else w * horizon)
        goal_d[s] = math.sqrt(gd2)


@njit(cache=True, nogil=True)
def polyline_distance(x, y, path, out):
    """out[i] = distance from (x[i], y[i]) to the polyline ``path`` (M, 2)."""
    M = path.shape[0]
    for i in range(x.shape[0]):
        best = 1e30
        for j in range(M - 1):
            ax = path[j, 0]
            ay = path[j, 1]
            dx = path[j + 1, 0] - ax
            dy = path[j + 1, 1] - ay
            L2 = dx * dx + dy * dy
            f = 0.0
            if L2 > 1e-18:
                f = ((x[i] - ax) * dx + (y[i] - ay) * dy) / L2
                f = min(max(f, 0.0), 1.0)
            ex = x[i] - ax - f * dx
            ey = y[i] - ay - f * dy
            d2 = ex * ex + ey * ey
            if d2 < best:
                best = d2
        out[i] = math.sqrt(best)



HEADING_PROGRESS = 0   # progress toward a point: max(d_ref - closest approach, 0)
HEADING_BEARING = 1    # pi - |bearing error| from the end pose to the carrot


@njit(cache=True, nogil=True)
def score(adm, V, heading_kind, d_ref, cx, cy, endx, endy, endyaw, goal_d, clear, cap, dyn, dyn_cap,
          dyn_offset, path_d, weights, v_min, mode, normed):
    """Eq. 16-17 over the admissible samples in one pass: each critic normalized by its sum over
    them, weighted, summed; returns the best sample (-1: none admissible) and writes its
    normalized critics to ``normed`` (heading, clearance, velocity, dynamic, path).
    ``weights``: the five weights; ``path_d``: the path critic's values per sample (empty: no
    path critic); ``mode``: MODE_PAPER scores the dynamic
    gap as printed, MODE_FULL with ``dyn_offset`` added, MODE_CLASSIC not at all."""
    S = V.shape[0]
    f = np.zeros((5, S))
    sums = np.zeros(5)
    use = np.zeros(5, np.bool_)
    use[0] = True
    use[1] = True
    use[2] = True
    use[3] = mode != MODE_CLASSIC
    use[4] = weights[4] > 0.0 and path_d.shape[0] == S
    for s in range(S):
        if not adm[s]:
            continue
        if heading_kind == HEADING_PROGRESS:
            h = max(d_ref - goal_d[s], 0.0)
        else:
            e = math.atan2(cy - endy[s], cx - endx[s]) - endyaw[s]
            e = (e + math.pi) % (2.0 * math.pi) - math.pi
            h = math.pi - abs(e)
        f[0, s] = h
        f[1, s] = max(min(clear[s], cap), 0.0)
        f[2, s] = V[s] - v_min
        if use[3]:
            g = max(min(dyn[s], dyn_cap), 0.0)
            f[3, s] = g + dyn_offset if mode == MODE_FULL else g
        if use[4]:
            f[4, s] = path_d[s]
        for k in range(5):
            sums[k] += f[k, s]
    best = -1
    top = -math.inf
    for s in range(S):
        if not adm[s]:
            continue
        tot = 0.0
        for k in range(5):
            if use[k] and sums[k] > 0.0:
                tot += weights[k] * (f[k, s] / sums[k])
        if tot > top:
            top = tot
            best = s
    for k in range(5):
        normed[k] = f[k, best] / sums[k] if best >= 0 and use[k] and sums[k] > 0.0 else 0.0
    return best


@njit(cache=True, nogil=True)
def _stand_time(c, dec, lag, v_stand):
    """When a vehicle closing at c, its speed demand ramped down at dec from now and its speed
    following the demand with a first-order lag (time constant ``lag``), is slower than
    ``v_stand``. (Within the ramp the ramp's end is taken: an upper bound.)"""
    t1 = c / dec
    if lag <= 0.0:
        return max(c - v_stand, 0.0) / dec
    # the lag's response to the ramp: v(t) = c - dec t + dec lag (1 - exp(-t / lag))
    v1 = dec * lag * (1.0 - math.exp(-t1 / lag))
    if v1 <= v_stand:
        return t1
    return t1 + lag * math.log(v1 / v_stand)


@njit(cache=True, nogil=True)
def separation_speed(x, y, yaw, pos, speed, rad, age, extra, robot_r, sep_time, dec, lag, reaction, directional, v_stand):
    """See :func:`rovernav.control.dwa.separation_speed` (the speed along the heading; +inf:
    no cap). Per track the stopping rule is solved for the closing speed by bisection: the rover's
    reaction + stopping distance plus the track's walk until the rover stands is at most the gap
    (both increase with the closing speed). ``age``: per track, how far (s) its position is
    predicted on from its last measurement; ``speed``: per track, the speed it may turn at the
    rover with; ``extra``: per track, more seconds of its walk the rover must leave room for."""
    K = pos.shape[0]
    ch = math.cos(yaw)
    sh = math.sin(yaw)
    best = math.inf
    for k in range(K):
        rx = pos[k, 0] - x
        ry = pos[k, 1] - y
        d = math.hypot(rx, ry)
        gap = d - rad[k] - robot_r
        if gap <= 0.0:
            return 0.05
        cb = 1.0
        if directional:
            cb = (rx * ch + ry * sh) / max(d, 1e-9)
            if cb <= 0.05:
                continue
        u = speed[k]
        walk = reaction + 2.0 * age[k] + extra[k]
        hi = gap / sep_time
        lo = 0.0
        if hi * reaction + hi * hi / (2.0 * dec) + hi * lag + u * (walk + _stand_time(hi, dec, lag, v_stand)) > gap:
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                need = mid * reaction + mid * mid / (2.0 * dec) + mid * lag + \
                    u * (walk + _stand_time(mid, dec, lag, v_stand))
                if need > gap:
                    hi = mid
                else:
                    lo = mid
            c = lo
        else:
            c = hi
        cap = c / cb
        if cap < best:
            best = cap
    return best + 0.05 if best < math.inf else best


@njit(cache=True)
def ramp_vw(v, w, v_t, w_t, acc_v, dec_v, acc_w, dec_w, dt):
    """One step of dt toward the target (v_t, w_t) at the acceleration limits: speeding up at
    acc, slowing down or reversing at dec (:func:`rovernav.control.dwa.ramp_step`)."""
    m = (acc_v if (v * v_t >= 0.0 and abs(v_t) > abs(v)) else dec_v) * dt
    v = v + min(max(v_t - v, -m), m)
    m = (acc_w if (w * w_t >= 0.0 and abs(w_t) > abs(w)) else dec_w) * dt
    w = w + min(max(w_t - w, -m), m)
    return v, w


@njit(cache=True, nogil=True)
def ramp_rollout(x, y, yaw, v, vd, w, v_t, w_t, n_t, step, acc_v, dec_v, acc_w, dec_w, w_max, car_r, lag,
                 lag_up=False):
    """See :func:`rovernav.control.dwa.ramp_rollout` (the same operations in the same order;
    ``car_r`` > 0: a car's turning radius; ``lag_up``: as :func:`evaluate`)."""
    out = np.empty((n_t + 1, 3))
    out[0, 0] = x
    out[0, 1] = y
    out[0, 2] = yaw
    vr = vd
    lag_a = step / (lag + step)
    for i in range(1, n_t + 1):
        vr, w = ramp_vw(vr, w, v_t, w_t, acc_v, dec_v, acc_w, dec_w, step)
        if lag > 0.0 and (lag_up or (abs(vr) < abs(v) and vr * v >= 0.0)):
            v = v + (vr - v) * lag_a
        else:
            v = vr
        we = w
        if car_r > 0.0:
            wl = min(w_max, abs(v) / car_r)
            we = min(max(w, -wl), wl)
        if abs(we) < 1e-9:
            x, y = x + v * step * math.cos(yaw), y + v * step * math.sin(yaw)
        else:
            x, y, yaw = (x + v / we * (math.sin(yaw + we * step) - math.sin(yaw)),
                         y - v / we * (math.cos(yaw + we * step) - math.cos(yaw)), yaw + we * step)
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = yaw
    return out


@njit(cache=True, inline="always")
def np_linspace(start, stop, num):
    """``np.linspace(start, stop, num)`` value for value: i * ((stop - start) / (num - 1)) +
    start, the last one ``stop`` itself."""
    out = np.empty(num)
    if num == 1:
        out[0] = start
        return out
    step = (stop - start) / (num - 1)
    for i in range(num):
        out[i] = i * step + start
    out[num - 1] = stop
    return out


@njit(cache=True, nogil=True)
def _sorted_unique(a):
    b = np.sort(a)
    n = 0
    out = np.empty(b.shape[0])
    for i in range(b.shape[0]):
        if i == 0 or b[i] != out[n - 1]:
            out[n] = b[i]
            n += 1
    return out[:n]


@njit(cache=True, nogil=True)
def window_samples(v_lo, v_hi, n_v, w_lo, w_hi, n_w, v_now, w_now, min_speed, creep_up, car_r, w_max):
    """See :func:`rovernav.control.dwa.window_samples` (the same values in the same order).
    ``creep_up``: the speed change that makes a low demand a speed-up, not a creep
    (0.75 acc_v dt - 1e-12); ``car_r`` > 0: a car's turning radius."""
    vs = np_linspace(v_lo, v_hi, n_v)
    if min_speed > 0.0:
        crawl = False
        for i in range(n_v):
            v = vs[i]
            up = (v - v_now) * np.sign(v) >= creep_up
            if abs(v) > 0.0 and abs(v) < min_speed and not up:
                vs[i] = 0.0
                crawl = True
        if crawl:
            vs = _sorted_unique(vs)
    nv = vs.shape[0]
    if car_r <= 0.0:
        ws = np_linspace(w_lo, w_hi, n_w)
        if w_lo < 0.0 < w_hi:
            ws = _sorted_unique(np.append(ws, 0.0))
        nw = ws.shape[0]
        V = np.empty(nv * nw)
        W = np.empty(nv * nw)
        for i in range(nv):
            for j in range(nw):
                V[i * nw + j] = vs[i]
                W[i * nw + j] = ws[j]
        return V, W
    f = np_linspace(0.0, 1.0, n_w)
    lo = np.empty(nv)
    hi = np.empty(nv)
    nz = 0
    for i in range(nv):
        lim = min(abs(vs[i]) / car_r, w_max)
        a = max(w_lo, -lim)
        b = min(w_hi, lim)
        if a > b:
            a = min(max(w_now, -lim), lim)
            b = a
        lo[i] = a
        hi[i] = b
        if a < 0.0 and b > 0.0:
            nz += 1
    V = np.empty(nv * n_w + nz)
    W = np.empty(nv * n_w + nz)
    for i in range(nv):
        for j in range(n_w):
            V[i * n_w + j] = vs[i]
            W[i * n_w + j] = lo[i] + f[j] * (hi[i] - lo[i])
    o = nv * n_w
    for i in range(nv):
        if lo[i] < 0.0 and hi[i] > 0.0:
            V[o] = vs[i]
            W[o] = 0.0
            o += 1
    return V, W


@njit(cache=True, nogil=True)
def with_targets(V, W, v_lo, v_hi, w_lo, w_hi, v_min, v_top, w_max, n_vt, n_wt):
    """See :func:`rovernav.control.dwa._with_targets`: the window's samples, then the coarse
    targets outside it (speeds from v_min to v_top, yaw rates over +-w_max), and the ramp flags."""
    vt = np_linspace(v_min, max(v_top, v_min), n_vt)
    wt = np_linspace(-w_max, w_max, n_wt)
    S = V.shape[0]
    n = 0
    for i in range(n_vt):
        for j in range(n_wt):
            if vt[i] < v_lo - 1e-9 or vt[i] > v_hi + 1e-9 or wt[j] < w_lo - 1e-9 or wt[j] > w_hi + 1e-9:
                n += 1
    Vx = np.empty(S + n)
    Wx = np.empty(S + n)
    ramp = np.zeros(S + n, np.bool_)
    Vx[:S] = V
    Wx[:S] = W
    o = S
    for i in range(n_vt):
        for j in range(n_wt):
            if vt[i] < v_lo - 1e-9 or vt[i] > v_hi + 1e-9 or wt[j] < w_lo - 1e-9 or wt[j] > w_hi + 1e-9:
                Vx[o] = vt[i]
                Wx[o] = wt[j]
                ramp[o] = True
                o += 1
    return Vx, Wx, ramp

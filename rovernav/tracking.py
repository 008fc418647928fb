"""Multi-obstacle tracker: one constant-velocity Kalman filter per obstacle.

Pure and deterministic: time is an argument of :meth:`Tracker.update` and :meth:`Tracker.predict`.

Per track the state is (x, y, vx, vy) in the map frame with white-acceleration process noise
(``Q = q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per axis). The filter equations are exactly those of
filterpy's ``KalmanFilter`` (``predict``: x = F x, P = F P F' + Q; ``update`` with the optimal
gain K = P H' S^-1; filterpy writes the covariance in Joseph form, here ``P - K H P``, which is
algebraically the same for the optimal gain); the tests step filterpy's ``KalmanFilter`` beside
this tracker and require equal states and covariances. The states of all tracks live in stacked
arrays (x: (K, 4), P: (K, 4, 4)); the predict, both updates and the gating distances are
compiled loops over them written for the constant-velocity model (:mod:`rovernav._tracking_kernel`;
see bench.tracker for the measured cost).

Association: Mahalanobis gating (chi-square, 2 dof), global nearest neighbour with
``scipy.optimize.linear_sum_assignment``; a detection that carries a sensor id is associated with
the track holding that id. Tracks are tentative until M of their last N updates had a detection,
coast (prediction only) while missed, and are deleted after ``max_coast_s`` without a detection
(tentative tracks also when they can no longer reach M of N).

Duplicates: a track whose velocity estimate runs off (a standing object's reads 0.25 m/s median at
q = 1) can lose its object's detection to the gate; a second track is born on it, and the two then
share the detections and both live on. Two tracks are merged when their discs overlap by more
than half (centres closer than half the sum of the radii, which two solid objects cannot be) and
their positions agree within the gate (Mahalanobis over the summed covariances). The older track
(more updates) keeps its id, anchor and history; it takes the other's state where that one is
the more certain.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from rovernav import _tracking_kernel as _tk

REJECT_REASONS = ("stale", "not_finite", "out_of_bounds", "bad_covariance", "bad_radius",
                  "duplicate", "too_many")


@dataclass(frozen=True)
class TrackerConfig:
    accel_noise: float = 1.0            # white-acceleration spectral density q (m^2/s^3)
    meas_std_m: float = 0.2             # default detection position std (m)
    vel_meas_std: float = 0.5           # default std of a reported velocity (m/s)
    init_vel_std: float = 2.0           # initial velocity std of a new track (m/s)
    gate_prob: float = 0.997            # chi-square gate probability, 2 dof
    confirm_m: int = 3
    confirm_n: int = 5
    max_coast_s: float = 1.5
    default_radius_m: float = 0.3
    bounds: tuple[float, float, float, float] | None = None   # x_min, x_max, y_min, y_max (m)
    bounds_margin_m: float = 5.0
    max_tracks: int = 256
    max_detections: int = 512           # per update; more are dropped and counted
    # a track whose estimate stays within still_radius_m of one spot is standing (since then):
    # the displacement over seconds, not the velocity estimate, which for a standing object
    # reads 0.28-0.48 m/s for a standing object at q = 1 (one run, 10 Hz, 0.05 m position noise)
    still_radius_m: float = 0.4
    # the speed a track has been moving at (``Tracks.pace``): |velocity| after each update,
    # smoothed with this time constant. A walker who turns back passes through zero speed in its
    # estimate for 0.3-0.5 s; the pace remembers how fast it walks, and the separation rule
    # counts that it can come back at it (:func:`rovernav.control.dwa.separation_speed`)
    pace_memory_s: float = 2.0

    def __post_init__(self) -> None:
        if not (0 < self.confirm_m <= self.confirm_n <= 32):
            raise ValueError("need 0 < confirm_m <= confirm_n <= 32")
        for name in ("accel_noise", "meas_std_m", "vel_meas_std", "init_vel_std", "max_coast_s",
                     "default_radius_m", "pace_memory_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        if not 0 < self.gate_prob < 1:
            raise ValueError(f"gate_prob must be in (0, 1), got {self.gate_prob}")

    @property
    def gate(self) -> float:
        return float(chi2.ppf(self.gate_prob, 2))


@dataclass
class Detection:
    x: float
    y: float
    vx: float | None = None
    vy: float | None = None
    radius: float | None = None
    cov: tuple[tuple[float, float], tuple[float, float]] | None = None   # 2x2 position covariance
    id: str | None = None


@dataclass
class Tracks:
    """Confirmed tracks predicted to one time: arrays of K rows."""
    ids: np.ndarray          # (K,) int
    pos: np.ndarray          # (K, 2)
    vel: np.ndarray          # (K, 2)
    pos_cov: np.ndarray      # (K, 2, 2)
    radius: np.ndarray       # (K,)
    t: float
    age: np.ndarray | None = None   # (K,) s: how far each is predicted on from its last measurement
    pace: np.ndarray | None = None  # (K,) m/s: the speed each has been moving at (TrackerConfig.pace_memory_s)

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class UpdateReport:
    accepted: int = 0
    associated: int = 0
    new_tracks: int = 0
    deleted: int = 0
    merged: int = 0         # duplicate tracks absorbed (see the module doc)
    diverged: int = 0       # tracks dropped for a numerically bad filter (among ``deleted``)
    rejected: Counter = field(default_factory=Counter)


def cv_matrices(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity F and white-acceleration Q for state (x, y, vx, vy)."""
    F, Q = cv_matrices_batch(np.array([dt]), q)
    return F[0], Q[0]


def cv_matrices_batch(dt: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Stacked :func:`cv_matrices` for an array of time steps: (K, 4, 4) each."""
    dt = np.asarray(dt, float)
    k = len(dt)
    F = np.broadcast_to(np.eye(4), (k, 4, 4)).copy()
    F[:, 0, 2] = F[:, 1, 3] = dt
    Q = np.zeros((k, 4, 4))
    q11, q12, q22 = q * dt ** 3 / 3.0, q * dt ** 2 / 2.0, q * dt
    Q[:, 0, 0] = Q[:, 1, 1] = q11
    Q[:, 2, 2] = Q[:, 3, 3] = q22
    Q[:, 0, 2] = Q[:, 2, 0] = Q[:, 1, 3] = Q[:, 3, 1] = q12
    return F, Q


def _propagate(x: np.ndarray, P: np.ndarray, dt: np.ndarray, q: float):
    """(F x, F P F' + Q) of each track over its dt (new arrays; :func:`_tk.propagate`)."""
    xo = np.empty((len(x), 4))
    Po = np.empty((len(x), 4, 4))
    _tk.propagate(np.ascontiguousarray(x, float), np.ascontiguousarray(P, float),
                  np.ascontiguousarray(dt, float), float(q), xo, Po)
    return xo, Po


@njit(cache=True)
def _overlapping(x, y, r):
    """Index pairs i < j of discs whose centres are closer than half the sum of their radii."""
    K = x.shape[0]
    ii = []
    jj = []
    for i in range(K):
        for j in range(i + 1, K):
            lim = 0.5 * (r[i] + r[j])
            dx = x[i] - x[j]
            dy = y[i] - y[j]
            if dx * dx + dy * dy < lim * lim:
                ii.append(i)
                jj.append(j)
    return np.array(ii, np.int64), np.array(jj, np.int64)


def _popcount(h: np.ndarray, nbits: int) -> np.ndarray:
    """Set bits among the lowest ``nbits`` of each (non-negative) history."""
    return np.bitwise_count(h & ((1 << nbits) - 1)).astype(np.int64)


class Tracker:
    def __init__(self, cfg: TrackerConfig = TrackerConfig()) -> None:
        self.cfg = cfg
        self._gate = cfg.gate
        self.x = np.zeros((0, 4))
        self.P = np.zeros((0, 4, 4))
        self.t_state = np.zeros(0)          # time of each track's state
        self.t_seen = np.zeros(0)           # last detection time
        self.hist = np.zeros(0, np.int64)   # bit history of hits, newest in bit 0
        self.n_updates = np.zeros(0, np.int64)
        self.confirmed = np.zeros(0, bool)
        self.radius = np.zeros(0)
        self.ids = np.zeros(0, np.int64)
        self.anchor = np.zeros((0, 2))      # where each track has stood since anchor_t
        self.anchor_t = np.zeros(0)
        self.pace = np.zeros(0)             # smoothed |velocity| (TrackerConfig.pace_memory_s)
        self.sensor_ids: list[str | None] = []
        self._next_id = 1
        self.last_t: float | None = None
        self.rejected: Counter = Counter()
        self.diverged = 0                   # tracks dropped for a numerically bad filter (_prune)

    # --- public ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.ids)

    def update(self, t: float, detections: list[Detection]) -> UpdateReport:
        """Fuse one frame of detections stamped ``t`` (seconds, any monotonic time base)."""
        rep = UpdateReport()
        cfg = self.cfg
        if not math.isfinite(t) or (self.last_t is not None and t < self.last_t):
            rep.rejected["stale"] += len(detections)
            self.rejected.update(rep.rejected)
            return rep
        if len(detections) > cfg.max_detections:
            rep.rejected["too_many"] += len(detections) - cfg.max_detections
            detections = detections[:cfg.max_detections]
        z, R, radius, sid, zv = self._validate(detections, rep)
        self.last_t = t
        self._predict_to(t)
        n_trk, n_det = len(self.ids), len(z)
        assigned_trk = np.full(n_det, -1)
        # detections with a sensor id: keep the track that owns the id
        free_det = []
        for j in range(n_det):
            if sid[j] is not None and sid[j] in self.sensor_ids:
                assigned_trk[j] = self.sensor_ids.index(sid[j])
            else:
                free_det.append(j)
        taken = set(int(i) for i in assigned_trk if i >= 0)
        free_trk = [i for i in range(n_trk) if i not in taken and self.sensor_ids[i] is None]
        if free_det and free_trk:
            fd = np.array(free_det)
            ft = np.array(free_trk)
            d2 = self._mahalanobis(ft, z[fd], R[fd])
            big = 1e9
            cost = np.where(d2 <= self._gate, d2, big)
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols):
                if cost[r, c] < big:
                    assigned_trk[fd[c]] = ft[r]
        hit = np.zeros(n_trk, bool)
        seen_before = self.t_seen.copy()
        pos_only, with_vel = [], []
        for j in range(n_det):
            i = assigned_trk[j]
            if i >= 0:
                (pos_only if zv[j] is None else with_vel).append(j)
                self.t_seen[i] = t
                self.radius[i] = radius[j]
                hit[i] = True
                rep.associated += 1
        if pos_only:
            self._kf_update_pos_batch(assigned_trk[pos_only], z[pos_only], R[pos_only])
        if with_vel:
            self._kf_update_vel_batch(assigned_trk[with_vel], z[with_vel], R[with_vel],
                                      np.array([zv[j] for j in with_vel], float))
        if hit.any():
            a = 1.0 - np.exp(-(t - seen_before[hit]) / cfg.pace_memory_s)
            self.pace[hit] += a * (np.hypot(self.x[hit, 2], self.x[hit, 3]) - self.pace[hit])
        upd = assigned_trk[assigned_trk >= 0]
        moved = upd[np.hypot(self.x[upd, 0] - self.anchor[upd, 0], self.x[upd, 1] - self.anchor[upd, 1])
                    > cfg.still_radius_m]
        self.anchor[moved] = self.x[moved, :2]
        self.anchor_t[moved] = t
        # hit history and confirmation
        self.hist = ((self.hist << 1) | hit) & ((1 << cfg.confirm_n) - 1)
        self.n_updates += 1
        self.confirmed |= _popcount(self.hist, cfg.confirm_n) >= cfg.confirm_m
        # births
        for j in range(n_det):
            if assigned_trk[j] < 0:
                if len(self.ids) >= cfg.max_tracks:
                    rep.rejected["too_many"] += 1
                    continue
                self._birth(t, z[j], R[j], zv[j], radius[j], sid[j])
                rep.new_tracks += 1
        rep.merged = self._merge()
        before = self.diverged
        rep.deleted = self._prune(t)
        rep.diverged = self.diverged - before
        rep.accepted = n_det
        self.rejected.update(rep.rejected)
        return rep

    def predict(self, t: float, include_tentative: bool = False, near=None) -> Tracks:
        """Confirmed tracks propagated to time ``t`` (the tracker itself is not changed).
        ``near`` = (x, y, r): also the tentative tracks with two hits or more within r of
        (x, y) (something just seen close by is an obstacle before it is confirmed)."""
        sel = np.ones(len(self.ids), bool) if include_tentative else self.confirmed.copy()
        if near is not None and not include_tentative and len(self.ids):
            x, y, r = near
            close = np.hypot(self.x[:, 0] - x, self.x[:, 1] - y) <= r
            sel |= close & (_popcount(self.hist, self.cfg.confirm_n) >= 2)
        idx = np.flatnonzero(sel)
        dt = np.maximum(0.0, t - self.t_state[idx])
        x, P = _propagate(self.x[idx], self.P[idx], dt, self.cfg.accel_noise)
        return Tracks(self.ids[idx].copy(), x[:, :2], x[:, 2:], P[:, :2, :2].copy(),
                      self.radius[idx].copy(), t, np.maximum(0.0, t - self.t_seen[idx]), self.pace[idx].copy())

    def standing_discs(self, t: float, min_s: float) -> np.ndarray:
        """(x, y, radius) of the confirmed tracks that have stood within ``still_radius_m`` of
        one spot for ``min_s`` by time ``t``, at their last estimate (not predicted on: a
        standing thing does not walk off on its velocity noise)."""
        sel = self.confirmed & (t - self.anchor_t >= min_s)
        return np.column_stack([self.x[sel, :2], self.radius[sel]]) if sel.any() else np.zeros((0, 3))

    # --- internals -------------------------------------------------------------------------------
    def _validate(self, dets, rep):
        cfg = self.cfg
        z, R, rad, sid, zv = [], [], [], [], []
        seen_pos: set[tuple[float, float]] = set()
        seen_ids: set[str] = set()
        default_cov = ((cfg.meas_std_m ** 2, 0.0), (0.0, cfg.meas_std_m ** 2))
        for d in dets:
            try:
                x, y = float(d.x), float(d.y)
                v = None if d.vx is None or d.vy is None else (float(d.vx), float(d.vy))
            except (TypeError, ValueError):
                rep.rejected["not_finite"] += 1
                continue
            if not (math.isfinite(x) and math.isfinite(y)) or (v is not None and not all(map(math.isfinite, v))):
                rep.rejected["not_finite"] += 1
                continue
            if cfg.bounds is not None:
                x0, x1, y0, y1 = cfg.bounds
                m = cfg.bounds_margin_m
                if not (x0 - m <= x <= x1 + m and y0 - m <= y <= y1 + m):
                    rep.rejected["out_of_bounds"] += 1
                    continue
            if d.cov is not None:
                try:
                    (a, b), (b2, c) = d.cov             # the wire's 2x2 nested form
                    a, b, b2, c = float(a), float(b), float(b2), float(c)
                except (TypeError, ValueError):
                    try:                                # anything else of four numbers
                        a, b, b2, c = (float(e) for e in np.array(d.cov, float).reshape(4))
                    except (TypeError, ValueError):
                        rep.rejected["bad_covariance"] += 1
                        continue
                if (not all(map(math.isfinite, (a, b, b2, c))) or abs(b - b2) > 1e-9 * (1 + max(abs(a), abs(b), abs(b2), abs(c)))
                        or a <= 0 or a * c - b * b2 <= 0):
                    rep.rejected["bad_covariance"] += 1
                    continue
                C = ((a, b), (b2, c))
            else:
                C = default_cov
            r = cfg.default_radius_m if d.radius is None else d.radius
            try:
                r = float(r)
            except (TypeError, ValueError):
                r = math.nan
            if not (math.isfinite(r) and 0 < r < 100):
                rep.rejected["bad_radius"] += 1
                continue
            key = (round(x, 6), round(y, 6))
            if key in seen_pos or (d.id is not None and d.id in seen_ids):
                rep.rejected["duplicate"] += 1
                continue
            seen_pos.add(key)
            if d.id is not None:
                seen_ids.add(d.id)
            z.append((x, y)); R.append(C); rad.append(r); sid.append(d.id); zv.append(v)
        return (np.array(z, float).reshape(-1, 2), np.array(R, float).reshape(-1, 2, 2),
                np.array(rad, float), sid, zv)

    def _predict_to(self, t: float) -> None:
        m = self.t_state < t
        if m.any():
            self.x[m], self.P[m] = _propagate(self.x[m], self.P[m], t - self.t_state[m],
                                              self.cfg.accel_noise)
            self.t_state[m] = t

    def _mahalanobis(self, trk: np.ndarray, z: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(len(trk), len(z)) squared Mahalanobis distances of detections to predicted tracks."""
        out = np.empty((len(trk), len(z)))
        _tk.mahalanobis(self.x, self.P, np.ascontiguousarray(trk, np.int64), np.ascontiguousarray(z, float),
                        np.ascontiguousarray(R, float), out)
        return out

    def _kf_update_vel_batch(self, trk: np.ndarray, z: np.ndarray, R: np.ndarray, v: np.ndarray) -> None:
        """Position and velocity update of tracks ``trk`` (H = I), in place (:func:`_tk.update_full`)."""
        _tk.update_full(self.x, self.P, np.ascontiguousarray(trk, np.int64),
                        np.ascontiguousarray(np.hstack([z, v]), float), np.ascontiguousarray(R, float),
                        float(self.cfg.vel_meas_std ** 2))

    def _kf_update_pos_batch(self, trk: np.ndarray, z: np.ndarray, R: np.ndarray) -> None:
        """Position-only update of tracks ``trk`` (H = [I 0]), in place (:func:`_tk.update_pos`)."""
        _tk.update_pos(self.x, self.P, np.ascontiguousarray(trk, np.int64), np.ascontiguousarray(z, float),
                       np.ascontiguousarray(R, float))

    def _birth(self, t, z, R, v, r, sid) -> None:
        x = np.array([z[0], z[1], 0.0, 0.0])
        P = np.zeros((4, 4)); P[:2, :2] = R
        P[2, 2] = P[3, 3] = self.cfg.init_vel_std ** 2
        if v is not None:
            x[2:] = v
            P[2, 2] = P[3, 3] = self.cfg.vel_meas_std ** 2
        self.x = np.vstack([self.x, x])
        self.P = np.concatenate([self.P, P[None]])
        self.t_state = np.append(self.t_state, t)
        self.t_seen = np.append(self.t_seen, t)
        self.hist = np.append(self.hist, 1)
        self.n_updates = np.append(self.n_updates, 1)
        self.confirmed = np.append(self.confirmed, self.cfg.confirm_m <= 1)
        self.radius = np.append(self.radius, r)
        self.ids = np.append(self.ids, self._next_id)
        self.anchor = np.vstack([self.anchor, z[None, :2]])
        self.anchor_t = np.append(self.anchor_t, t)
        self.pace = np.append(self.pace, math.hypot(x[2], x[3]))
        self.sensor_ids.append(sid)
        self._next_id += 1

    def _merge(self) -> int:
        """Absorb duplicate tracks (see the module doc); returns how many were removed."""
        K = len(self.ids)
        if K < 2:
            return 0
        ii, jj = _overlapping(np.ascontiguousarray(self.x[:, 0]), np.ascontiguousarray(self.x[:, 1]),
                              np.ascontiguousarray(self.radius, float))
        if not len(ii):
            return 0
        # the positions agree within the gate (2x2 Mahalanobis over the summed covariances)
        S = self.P[ii, :2, :2] + self.P[jj, :2, :2]
        y = self.x[ii, :2] - self.x[jj, :2]
        a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        m2 = (c * y[:, 0] ** 2 - 2 * b * y[:, 0] * y[:, 1] + a * y[:, 1] ** 2) / (a * c - b * b)
        drop = np.zeros(K, bool)
        for i, j in zip(ii[m2 <= self._gate].tolist(), jj[m2 <= self._gate].tolist()):
            if drop[i] or drop[j] or None not in (self.sensor_ids[i], self.sensor_ids[j]):
                continue            # two sensor ids are two objects
            keep, gone = (i, j) if (self.n_updates[i], -self.ids[i]) >= (self.n_updates[j], -self.ids[j]) else (j, i)
            if np.trace(self.P[gone, :2, :2]) < np.trace(self.P[keep, :2, :2]):
                self.x[keep], self.P[keep] = self.x[gone], self.P[gone]
            self.t_seen[keep] = max(self.t_seen[keep], self.t_seen[gone])
            self.pace[keep] = max(self.pace[keep], self.pace[gone])
            self.hist[keep] |= self.hist[gone]
            self.confirmed[keep] |= self.confirmed[gone]
            if self.sensor_ids[keep] is None:
                self.sensor_ids[keep] = self.sensor_ids[gone]
            drop[gone] = True
        if drop.any():
            self._keep(~drop)
        return int(drop.sum())

    def _keep(self, keep: np.ndarray) -> None:
        for name in ("x", "P", "t_state", "t_seen", "hist", "n_updates", "confirmed", "radius", "ids",
                     "anchor", "anchor_t", "pace"):
            setattr(self, name, getattr(self, name)[keep])
        self.sensor_ids = [s for s, k in zip(self.sensor_ids, keep) if k]

    def _prune(self, t: float) -> int:
        cfg = self.cfg
        hits = _popcount(self.hist, cfg.confirm_n)
        window = np.minimum(self.n_updates, cfg.confirm_n)
        can_confirm = hits + (cfg.confirm_n - window) >= cfg.confirm_m
        keep = (t - self.t_seen <= cfg.max_coast_s) & (self.confirmed | can_confirm)
        # a filter gone numerically bad (a non-finite state or covariance, or a position
        # variance that is not positive) says nothing: its track is dropped and counted
        sane = (np.isfinite(self.x).all(axis=1) & np.isfinite(self.P).all(axis=(1, 2))
                & (self.P[:, 0, 0] > 0) & (self.P[:, 1, 1] > 0))
        self.diverged += int((keep & ~sane).sum())
        keep &= sane
        n_del = int((~keep).sum())
        if n_del:
            self._keep(keep)
        return n_del

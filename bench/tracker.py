"""Tracker benchmark: one update with 50 detections against 50 tracks, and predict().

    python -m bench.tracker

Prints the median and p99 wall time of Tracker.update over 500 frames of 50 constant-velocity
targets (0.1 m noise, 10 Hz), after 20 warm-up frames, and the cost of predict() for the DWA.
Also steps filterpy's KalmanFilter once per target per frame, the peer the tracker's maths must
equal, so the per-track object cost is measured in the same run. Twice: position-only
detections, then detections that carry a velocity too.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from filterpy.kalman import KalmanFilter

from rovernav.tracking import Detection, Tracker, TrackerConfig, cv_matrices


def _run(with_velocity: bool) -> None:
    """One bench pass: 500 timed frames; with ``with_velocity`` the detections carry a measured
    velocity too (a tracking sensor; H = I), and filterpy's filters measure all four states."""
    rng = np.random.default_rng(0)
    n, frames = 50, 520
    pos = rng.uniform(0, 60, (n, 2))
    vel = rng.uniform(-1, 1, (n, 2))
    tr = Tracker(TrackerConfig())
    vstd2 = tr.cfg.vel_meas_std ** 2
    kfs = []
    for p in pos:
        kf = KalmanFilter(dim_x=4, dim_z=4 if with_velocity else 2)
        kf.x = np.array([p[0], p[1], 0, 0.0])
        if with_velocity:
            kf.H = np.eye(4)
            kf.R = np.diag([0.04, 0.04, vstd2, vstd2])
        else:
            kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
            kf.R = np.eye(2) * 0.04
        kf.F, kf.Q = cv_matrices(0.1, 1.0)
        kfs.append(kf)
    t_upd, t_pred, t_fp = [], [], []
    for k in range(frames):
        t = 0.1 * k
        zs = pos + vel * t + rng.normal(0, 0.1, (n, 2))
        vs = vel + rng.normal(0, 0.1, (n, 2))
        if with_velocity:
            dets = [Detection(float(a), float(b), float(u), float(w)) for (a, b), (u, w) in zip(zs, vs)]
            meas = np.hstack([zs, vs])
        else:
            dets = [Detection(float(a), float(b)) for a, b in zs]
            meas = zs
        s = time.perf_counter(); tr.update(t, dets); e = time.perf_counter()
        s2 = time.perf_counter(); tr.predict(t + 0.05); e2 = time.perf_counter()
        s3 = time.perf_counter()
        for kf, z in zip(kfs, meas):
            kf.predict(); kf.update(z)
        e3 = time.perf_counter()
        if k >= 20:
            t_upd.append(e - s); t_pred.append(e2 - s2); t_fp.append(e3 - s3)
    q = lambda a, p: float(np.percentile(a, p)) * 1e3  # noqa: E731
    what = "positions and velocities" if with_velocity else "positions"
    print(f"[{what}] tracks: {len(tr)} (confirmed {int(tr.confirmed.sum())}), detections per frame: {n}")
    print(f"Tracker.update (gating + GNN + KF, 50x50): median {q(t_upd, 50):.3f} ms, p99 {q(t_upd, 99):.3f} ms")
    print(f"Tracker.predict (50 tracks):              median {q(t_pred, 50):.3f} ms")
    print(f"filterpy KalmanFilter predict+update x50 (no association): median {q(t_fp, 50):.3f} ms "
          f"-> tracker/filterpy {statistics.median(t_upd) / statistics.median(t_fp):.2f}")


def main() -> int:
    _run(False)
    _run(True)
    return 0

if __name__ == "__main__":
    raise SystemExit(main())

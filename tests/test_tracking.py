import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from rovernav.tracking import Detection, Tracker, TrackerConfig, cv_matrices


def run_targets(tracker, truths, t_end, dt=0.1, noise=0.1, seed=0, miss=None):
    """truths: list of (p0, v) constant-velocity targets; returns the last update time."""
    rng = np.random.default_rng(seed)
    t = 0.0
    while t <= t_end + 1e-9:
        dets = []
        for k, (p0, v) in enumerate(truths):
            if miss is not None and miss(k, t):
                continue
            p = np.asarray(p0) + np.asarray(v) * t + rng.normal(0, noise, 2)
            dets.append(Detection(float(p[0]), float(p[1])))
        tracker.update(t, dets)
        t = round(t + dt, 10)
    return t - dt


def test_matches_filterpy_kalman_filter():
    cfg = TrackerConfig(accel_noise=0.7, meas_std_m=0.3)
    tr = Tracker(cfg)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    kf.R = np.eye(2) * 0.09
    rng = np.random.default_rng(1)
    t = 0.0
    for step in range(40):
        z = np.array([1.0 + 0.5 * t, -2.0 + 0.2 * t]) + rng.normal(0, 0.3, 2)
        if step == 0:
            kf.x = np.array([z[0], z[1], 0.0, 0.0])
            kf.P = np.diag([0.09, 0.09, cfg.init_vel_std ** 2, cfg.init_vel_std ** 2])
        else:
            dt = 0.1 + 0.05 * (step % 3)
            t += dt
            kf.F, kf.Q = cv_matrices(dt, cfg.accel_noise)
            kf.predict()
            z = np.array([1.0 + 0.5 * t, -2.0 + 0.2 * t]) + rng.normal(0, 0.3, 2)
            kf.update(z)
        tr.update(t, [Detection(*z)])
        assert len(tr) == 1
        assert np.allclose(tr.x[0], kf.x.ravel(), atol=1e-9)
        assert np.allclose(tr.P[0], kf.P, atol=1e-9)


def test_matches_filterpy_with_velocity_measurements_and_given_covariances():
    """Detections that carry a velocity (H = I) and their own position covariance, two tracks
    updated in one batch: each equals filterpy's filter step by step."""
    cfg = TrackerConfig(accel_noise=0.7, meas_std_m=0.3)
    tr = Tracker(cfg)
    Rz = np.array([[0.04, 0.01], [0.01, 0.09]])
    vstd2 = cfg.vel_meas_std ** 2
    kfs = []
    rng = np.random.default_rng(2)
    t = 0.0
    truth = [((1.0, -2.0), (0.5, 0.2)), ((8.0, 6.0), (-0.3, 0.4))]
    for step in range(30):
        if step:
            dt = 0.1 + 0.05 * (step % 3)
            t += dt
        zs = [np.array([p[0] + v[0] * t, p[1] + v[1] * t, v[0], v[1]]) + rng.normal(0, [0.2, 0.2, 0.1, 0.1])
              for p, v in truth]
        for k, z in enumerate(zs):
            if step == 0:
                kf = KalmanFilter(dim_x=4, dim_z=4)
                kf.H = np.eye(4)
                kf.R = np.zeros((4, 4)); kf.R[:2, :2] = Rz; kf.R[2, 2] = kf.R[3, 3] = vstd2
                kf.x = z.copy()
                kf.P = np.zeros((4, 4)); kf.P[:2, :2] = Rz; kf.P[2, 2] = kf.P[3, 3] = vstd2
                kfs.append(kf)
            else:
                kf = kfs[k]
                kf.F, kf.Q = cv_matrices(dt, cfg.accel_noise)
                kf.predict()
                kf.update(z)
        tr.update(t, [Detection(*z, cov=tuple(map(tuple, Rz))) for z in zs])
        assert len(tr) == 2
        for k in range(2):
            assert np.allclose(tr.x[k], kfs[k].x.ravel(), atol=1e-9)
            assert np.allclose(tr.P[k], kfs[k].P, atol=1e-9)


def test_velocity_converges():
    tr = Tracker(TrackerConfig(meas_std_m=0.1, accel_noise=0.01))
    t = run_targets(tr, [((0, 0), (1.0, -0.5)), ((10, 5), (-0.8, 0.0))], 10.0)
    out = tr.predict(t)
    assert len(out) == 2
    truth = np.array([[1.0 * t, -0.5 * t], [10 - 0.8 * t, 5.0]])
    order = [int(np.argmin(np.hypot(*(out.pos - p).T))) for p in truth]
    assert sorted(order) == [0, 1]
    for i, v in zip(order, ((1.0, -0.5), (-0.8, 0.0))):
        assert np.allclose(out.vel[i], v, atol=0.12)
        sigma_v = np.sqrt(np.diag(tr.P[i])[2:])
        assert np.all(np.abs(out.vel[i] - v) <= 3 * sigma_v)   # error consistent with the filter
    # the predicted covariance is consistent: position error well inside 4 sigma
    for k, i in enumerate(order):
        e = out.pos[i] - truth[k]
        assert e @ np.linalg.solve(out.pos_cov[i], e) < 16


def test_crossing_targets_keep_ids():
    tr = Tracker(TrackerConfig(meas_std_m=0.05))
    truths = [((0, 0), (1.0, 1.0)), ((0, 10), (1.0, -1.0))]   # cross at t = 5 s
    run_targets(tr, truths, 3.0, noise=0.05)
    before = tr.predict(3.0)
    id_low = int(before.ids[np.argmin(before.pos[:, 1])])      # the one starting at y = 0
    t = 3.1
    rng = np.random.default_rng(5)
    while t <= 9.0:
        dets = [Detection(*(np.asarray(p) + np.asarray(v) * t + rng.normal(0, 0.05, 2))) for p, v in truths]
        tr.update(t, dets)
        t = round(t + 0.1, 10)
    after = tr.predict(9.0)
    assert len(after) == 2
    # after the crossing the target that started at y = 0 is at y = 9, and it still has its id
    assert int(after.ids[np.argmax(after.pos[:, 1])]) == id_low


def test_missed_detections_coast_then_expire():
    cfg = TrackerConfig(max_coast_s=1.0)
    tr = Tracker(cfg)
    run_targets(tr, [((0, 0), (1.0, 0.0))], 2.0)
    assert len(tr.predict(2.0)) == 1
    for t in (2.2, 2.4, 2.8):                       # coasting: still predicted forward
        tr.update(t, [])
        out = tr.predict(t)
        assert len(out) == 1 and out.pos[0, 0] == pytest.approx(t, abs=0.3)
    tr.update(3.1, [])
    assert len(tr.predict(3.1)) == 0                 # deleted after 1 s without detections


def test_false_positive_not_confirmed():
    tr = Tracker(TrackerConfig(confirm_m=3, confirm_n=5))
    tr.update(0.0, [Detection(5.0, 5.0)])
    for k in range(1, 6):
        tr.update(0.1 * k, [])
    assert len(tr.predict(0.5)) == 0 and len(tr) == 0


def test_bad_detections_rejected_and_counted():
    tr = Tracker(TrackerConfig(bounds=(0, 30, 0, 30), bounds_margin_m=5))
    rep = tr.update(1.0, [Detection(math.nan, 1.0), Detection(1.0, math.inf), Detection(1e6, 2.0),
                          Detection(2.0, 2.0), Detection(2.0, 2.0),
                          Detection(3.0, 3.0, cov=((1, 0), (0, -1))), Detection(4.0, 4.0, radius=-1),
                          Detection(6.0, 6.0, id="a"), Detection(7.0, 7.0, id="a")])
    assert rep.rejected == {"not_finite": 2, "out_of_bounds": 1, "duplicate": 2,
                            "bad_covariance": 1, "bad_radius": 1}
    assert rep.accepted == 2 and len(tr) == 2
    rep = tr.update(0.5, [Detection(2.0, 2.0)])      # older than the last update
    assert rep.rejected == {"stale": 1} and len(tr) == 2
    assert tr.rejected["stale"] == 1 and tr.rejected["duplicate"] == 2


def test_sensor_ids_are_used():
    tr = Tracker(TrackerConfig(confirm_m=1, confirm_n=1))
    tr.update(0.0, [Detection(0.0, 0.0, id="ped"), Detection(1.0, 0.0, id="cart")])
    ids0 = {sid: int(i) for sid, i in zip(tr.sensor_ids, tr.ids)}
    # positions swap: without ids GNN would swap the tracks; with ids they follow the sensor
    tr.update(0.1, [Detection(1.0, 0.0, id="ped"), Detection(0.0, 0.0, id="cart")])
    ids1 = {sid: int(i) for sid, i in zip(tr.sensor_ids, tr.ids)}
    assert ids0 == ids1
    k = tr.sensor_ids.index("ped")
    assert tr.x[k, 0] > 0.5


def test_track_and_detection_caps():
    tr = Tracker(TrackerConfig(max_tracks=5, max_detections=8))
    rep = tr.update(0.0, [Detection(float(i), 0.0) for i in range(20)])
    assert len(tr) == 5 and rep.rejected["too_many"] == 12 + 3


def test_a_standing_object_keeps_one_track():
    """A standing object's velocity estimate jitters (0.25 m/s median at q = 1); when it runs
    off, the detection falls outside the gate and a second track is born on the object. The two
    are merged: at the end one track, and two confirmed at once only briefly."""
    rng = np.random.default_rng(0)
    tr = Tracker(TrackerConfig(meas_std_m=0.05))
    births = merged = two = 0
    for k in range(6000):                          # 10 min at 10 Hz, 5 % misses
        dets = [] if rng.random() < 0.05 else [Detection(rng.normal(0, 0.05), rng.normal(0, 0.05), radius=0.3)]
        rep = tr.update(k * 0.1, dets)
        births += rep.new_tracks
        merged += rep.merged
        two += int(tr.confirmed.sum()) > 1
    assert births > 1 and merged == births - 1     # every duplicate was absorbed
    assert len(tr.ids) == 1 and tr.ids[0] == 1     # the first track kept its id
    assert two <= 20                               # at most 2 s in all with a duplicate confirmed


@pytest.mark.parametrize("gap", [0.56, 0.7])
def test_objects_side_by_side_are_not_merged(gap):
    """Two walkers shoulder to shoulder (discs touching or nearly) keep their two tracks and
    ids throughout; a duplicate born on one of them (its velocity ran off) is absorbed into
    that one's track, not the neighbour's."""
    rng = np.random.default_rng(3)
    tr = Tracker(TrackerConfig(meas_std_m=0.05))
    ids = None
    for k in range(600):
        t = k * 0.1
        truth = [(0.8 * t, y) for y in (0.0, gap)]
        tr.update(t, [Detection(x + rng.normal(0, 0.05), y + rng.normal(0, 0.05), radius=0.28)
                      for x, y in truth if rng.random() > 0.05])
        if k < 20:
            continue
        out = tr.predict(t)
        if ids is None:
            ids = [int(out.ids[np.argmin(np.hypot(*(out.pos - p).T))]) for p in truth]
            assert len(set(ids)) == 2
        for p, i in zip(truth, ids):
            assert i in out.ids.tolist()
            assert math.hypot(*(out.pos[out.ids.tolist().index(i)] - p)) < 0.3


def test_tracks_with_two_sensor_ids_are_never_merged():
    tr = Tracker(TrackerConfig(meas_std_m=0.05))
    for k in range(30):
        tr.update(k * 0.1, [Detection(0.0, 0.0, radius=0.3, id="a"), Detection(0.05, 0.0, radius=0.3, id="b")])
    assert sorted(tr.sensor_ids) == ["a", "b"]


def test_a_walker_who_turns_back_keeps_its_pace():
    """Through a walker's turn back the velocity estimate passes through zero; the track's pace
    (its smoothed speed) stays near the walking speed, and it fades once the walker stands."""
    rng = np.random.default_rng(3)
    tr = Tracker(TrackerConfig(meas_std_m=0.05, pace_memory_s=2.0))
    u, t = 0.43, 0.0
    dip, pace_in_turn, late = [], [], []
    while t < 30.0:
        x = u * t if t < 5.0 else (u * 5.0 - u * (t - 5.0) if t < 7.0 else u * 3.0)   # turns at 5 s, stands at 7 s
        tr.update(t, [Detection(x + rng.normal(0, 0.05), rng.normal(0, 0.05), radius=0.3)])
        p = tr.predict(t)
        if t >= 1.0:
            assert len(p) == 1 and p.pace is not None and p.pace.shape == (1,)
        if 5.0 <= t <= 5.6:
            dip.append(float(np.hypot(*p.vel[0])))
            pace_in_turn.append(float(p.pace[0]))
        if t >= 25.0:
            late.append(float(p.pace[0]))
        t = round(t + 0.1, 6)
    assert min(dip) < 0.2                         # the estimate dips through the turn
    assert min(pace_in_turn) > 0.3                # the pace does not
    # standing: the pace fades to the estimate's noise (q = 1 reads 0.2-0.3 m/s for a standing object)
    assert np.mean(late) < 0.35 and np.mean(late) < np.mean(pace_in_turn)
    with pytest.raises(ValueError, match="pace_memory_s"):
        TrackerConfig(pace_memory_s=0.0)
    from rovernav.service.config import TrackingSection       # the service's default is the tracker's
    assert TrackingSection().pace_memory_s == TrackerConfig().pace_memory_s


def _spd(rng, n, k=4):
    A = rng.normal(size=(n, k, k)) * rng.uniform(0.01, 1.0, (n, 1, 1))
    return A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(k)


def test_the_filter_kernels_equal_the_matrix_equations_on_random_states():
    """The compiled predict and updates against the textbook matrix forms (numpy), on random
    covariances, steps and measurements; covariances come out exactly symmetric."""
    from rovernav import _tracking_kernel as tk
    from rovernav.tracking import cv_matrices_batch
    rng = np.random.default_rng(11)
    n = 300
    x = rng.normal(size=(n, 4)) * 5
    P = _spd(rng, n)
    dt = rng.uniform(0.0, 2.0, n)
    F, Q = cv_matrices_batch(dt, 0.7)
    xo, Po = np.empty_like(x), np.empty_like(P)
    tk.propagate(x, P, dt, 0.7, xo, Po)
    assert np.allclose(xo, np.einsum("kij,kj->ki", F, x), rtol=1e-12, atol=1e-12)
    assert np.allclose(Po, F @ P @ F.transpose(0, 2, 1) + Q, rtol=1e-10, atol=1e-12)
    assert np.array_equal(Po, Po.transpose(0, 2, 1))
    trk = rng.permutation(n)[:200].astype(np.int64)
    R = _spd(rng, 200, 2)
    z = rng.normal(size=(200, 2)) * 5
    # position only: H = [I 0]
    xa, Pa = x.copy(), P.copy()
    tk.update_pos(xa, Pa, trk, z, R)
    Pt, xt = P[trk], x[trk]
    K = Pt[:, :, :2] @ np.linalg.inv(Pt[:, :2, :2] + R)
    assert np.allclose(xa[trk], xt + np.einsum("kij,kj->ki", K, z - xt[:, :2]), rtol=1e-9, atol=1e-9)
    assert np.allclose(Pa[trk], Pt - K @ Pt[:, :2, :], rtol=1e-9, atol=1e-9)
    assert np.array_equal(Pa, Pa.transpose(0, 2, 1))
    rest = np.setdiff1d(np.arange(n), trk)
    assert np.array_equal(xa[rest], x[rest]) and np.array_equal(Pa[rest], P[rest])
    # position and velocity: H = I
    zv = np.hstack([z, rng.normal(size=(200, 2))])
    xb, Pb = x.copy(), P.copy()
    tk.update_full(xb, Pb, trk, zv, R, 0.09)
    RR = np.zeros((200, 4, 4))
    RR[:, :2, :2] = R
    RR[:, 2, 2] = RR[:, 3, 3] = 0.09
    K = Pt @ np.linalg.inv(Pt + RR)
    assert np.allclose(xb[trk], xt + np.einsum("kij,kj->ki", K, zv - xt), rtol=1e-9, atol=1e-9)
    assert np.allclose(Pb[trk], Pt - K @ Pt, rtol=1e-9, atol=1e-9)
    assert np.array_equal(Pb, Pb.transpose(0, 2, 1))
    # the gating distances
    d2 = np.empty((200, 50))
    tk.mahalanobis(x, P, trk, z[:50], R[:50], d2)
    y = z[None, :50] - x[trk][:, None, :2]
    S = P[trk][:, None, :2, :2] + R[None, :50]
    ref = np.einsum("abi,abij,abj->ab", y, np.linalg.inv(S), y)
    assert np.allclose(d2, ref, rtol=1e-9, atol=1e-9)


def test_a_track_whose_filter_goes_bad_is_dropped_and_counted():
    tr = Tracker(TrackerConfig())
    for k in range(5):
        tr.update(0.1 * k, [Detection(0.0, 0.0), Detection(5.0, 0.0)])
    assert len(tr) == 2 and tr.confirmed.all()
    bad = int(np.argmin(tr.x[:, 0]))
    tr.P[bad, 2, 2] = np.nan                     # a numerical fault in one filter
    rep = tr.update(0.5, [Detection(0.0, 0.0), Detection(5.0, 0.0)])
    assert tr.diverged == 1 and rep.diverged == 1 and rep.deleted == 1
    out = tr.predict(0.6)
    assert len(out.ids) == 1 and abs(out.pos[0, 0] - 5.0) < 0.2       # the sound one goes on
    assert np.isfinite(out.pos).all() and np.isfinite(out.pos_cov).all()
    # the object is seen again: a new track is born and the tracker goes on
    for k in range(6, 11):
        tr.update(0.1 * k, [Detection(0.0, 0.0), Detection(5.0, 0.0)])
    assert len(tr) == 2 and np.isfinite(tr.x).all()

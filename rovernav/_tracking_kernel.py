"""Compiled per-frame numerics of the tracker (numba, cached on disk).

The constant-velocity Kalman filter's predict and its two updates, for a stack of tracks at
once, written out for the model's structure (F = [[I, dt I], [0, I]], H = [I 0] or I) instead
of as general matrix products: a frame of 20 tracks was some forty small numpy calls. The
equations are filterpy's (see :mod:`rovernav.tracking`). Each covariance is computed on its
upper triangle and mirrored, so it stays exactly symmetric.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def propagate(x, P, dt, q, xo, Po):
    """x' = F x, P' = F P F' + Q for each track k over dt[k] >= 0 (white acceleration ``q``:
    Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]] per axis). Writes xo (K, 4), Po (K, 4, 4); they may
    be x and P themselves."""
    for k in range(x.shape[0]):
        d = dt[k]
        x0, x1, x2, x3 = x[k, 0], x[k, 1], x[k, 2], x[k, 3]
        xo[k, 0] = x0 + d * x2
        xo[k, 1] = x1 + d * x3
        xo[k, 2] = x2
        xo[k, 3] = x3
        # A = F P: rows 0 and 1 take d times rows 2 and 3
        a00 = P[k, 0, 0] + d * P[k, 2, 0]
        a01 = P[k, 0, 1] + d * P[k, 2, 1]
        a02 = P[k, 0, 2] + d * P[k, 2, 2]
        a03 = P[k, 0, 3] + d * P[k, 2, 3]
        a11 = P[k, 1, 1] + d * P[k, 3, 1]
        a12 = P[k, 1, 2] + d * P[k, 3, 2]
        a13 = P[k, 1, 3] + d * P[k, 3, 3]
        p22, p23, p33 = P[k, 2, 2], P[k, 2, 3], P[k, 3, 3]
        # F P F' = A F': columns 0 and 1 take d times columns 2 and 3 (upper triangle)
        d2 = d * d
        b00 = a00 + d * a02 + q * d2 * d / 3.0
        b01 = a01 + d * a03
        b02 = a02 + q * d2 / 2.0
        b03 = a03
        b11 = a11 + d * a13 + q * d2 * d / 3.0
        b12 = a12
        b13 = a13 + q * d2 / 2.0
        b22 = p22 + q * d
        b23 = p23
        b33 = p33 + q * d
        Po[k, 0, 0] = b00
        Po[k, 0, 1] = Po[k, 1, 0] = b01
        Po[k, 0, 2] = Po[k, 2, 0] = b02
        Po[k, 0, 3] = Po[k, 3, 0] = b03
        Po[k, 1, 1] = b11
        Po[k, 1, 2] = Po[k, 2, 1] = b12
        Po[k, 1, 3] = Po[k, 3, 1] = b13
        Po[k, 2, 2] = b22
        Po[k, 2, 3] = Po[k, 3, 2] = b23
        Po[k, 3, 3] = b33


@njit(cache=True, nogil=True)
def update_pos(x, P, trk, z, R):
    """Position-only update (H = [I 0]) of tracks ``trk`` with measurements z (n, 2) of
    covariance R (n, 2, 2), in place: K = P H' S^-1, x += K (z - H x), P -= K H P."""
    K = np.empty((4, 2))
    Pk = np.empty((4, 4))
    for j in range(trk.shape[0]):
        k = trk[j]
        for r in range(4):
            for c in range(4):
                Pk[r, c] = P[k, r, c]
        s00 = Pk[0, 0] + R[j, 0, 0]
        s01 = 0.5 * (Pk[0, 1] + Pk[1, 0] + R[j, 0, 1] + R[j, 1, 0])
        s11 = Pk[1, 1] + R[j, 1, 1]
        det = s00 * s11 - s01 * s01
        i00 = s11 / det
        i01 = -s01 / det
        i11 = s00 / det
        y0 = z[j, 0] - x[k, 0]
        y1 = z[j, 1] - x[k, 1]
        for r in range(4):           # K (4 x 2) = P[:, :2] S^-1
            K[r, 0] = Pk[r, 0] * i00 + Pk[r, 1] * i01
            K[r, 1] = Pk[r, 0] * i01 + Pk[r, 1] * i11
        for r in range(4):
            x[k, r] += K[r, 0] * y0 + K[r, 1] * y1
        for r in range(4):           # P -= K P[:2, :] (upper triangle, mirrored)
            for c in range(r, 4):
                v = Pk[r, c] - (K[r, 0] * Pk[0, c] + K[r, 1] * Pk[1, c])
                P[k, r, c] = v
                P[k, c, r] = v


@njit(cache=True, nogil=True)
def update_full(x, P, trk, z, R, vel_var):
    """Position and velocity update (H = I) of tracks ``trk`` with z (n, 4) = (x, y, vx, vy),
    the position covariance R (n, 2, 2) and velocity variance ``vel_var``, in place:
    K = P S^-1 with S = P + diag(R, vel_var I) (by Cholesky: S is symmetric positive
    definite), x += K (z - x), P -= K P."""
    S = np.empty((4, 4))
    L = np.zeros((4, 4))
    Kt = np.empty((4, 4))
    Pk = np.empty((4, 4))
    y = np.empty(4)
    for j in range(trk.shape[0]):
        k = trk[j]
        for r in range(4):
            y[r] = z[j, r] - x[k, r]
            for c in range(4):
                Pk[r, c] = P[k, r, c]
        for r in range(4):
            for c in range(4):
                S[r, c] = 0.5 * (Pk[r, c] + Pk[c, r])
        S[0, 0] += R[j, 0, 0]
        S[0, 1] += 0.5 * (R[j, 0, 1] + R[j, 1, 0])
        S[1, 0] = S[0, 1]
        S[1, 1] += R[j, 1, 1]
        S[2, 2] += vel_var
        S[3, 3] += vel_var
        for r in range(4):           # S = L L'
            for c in range(r + 1):
                acc = S[r, c]
                for m in range(c):
                    acc -= L[r, m] * L[c, m]
                if r == c:
                    L[r, r] = np.sqrt(acc)
                else:
                    L[r, c] = acc / L[c, c]
        for c in range(4):           # K' = S^-1 P (both symmetric): L L' K' = P, column by column
            for r in range(4):
                acc = Pk[r, c]
                for m in range(r):
                    acc -= L[r, m] * Kt[m, c]
                Kt[r, c] = acc / L[r, r]
            for r in range(3, -1, -1):
                acc = Kt[r, c]
                for m in range(r + 1, 4):
                    acc -= L[m, r] * Kt[m, c]
                Kt[r, c] = acc / L[r, r]
        for r in range(4):           # x += K y, K = Kt'
            acc = 0.0
            for m in range(4):
                acc += Kt[m, r] * y[m]
            x[k, r] += acc
        for r in range(4):           # P -= K P (upper triangle, mirrored)
            for c in range(r, 4):
                acc = 0.0
                for m in range(4):
                    acc += Kt[m, r] * Pk[m, c]
                v = Pk[r, c] - acc
                P[k, r, c] = v
                P[k, c, r] = v


@njit(cache=True, nogil=True)
def mahalanobis(x, P, trk, z, R, out):
    """out[a, b]: the squared Mahalanobis distance of detection b (z (n, 2), covariance R
    (n, 2, 2)) to the predicted position of track trk[a], over S = P[:2, :2] + R."""
    for a in range(trk.shape[0]):
        k = trk[a]
        px, py = x[k, 0], x[k, 1]
        p00, p01, p11 = P[k, 0, 0], P[k, 0, 1], P[k, 1, 1]
        for b in range(z.shape[0]):
            s00 = p00 + R[b, 0, 0]
            s01 = p01 + R[b, 0, 1]
            s11 = p11 + R[b, 1, 1]
            y0 = z[b, 0] - px
            y1 = z[b, 1] - py
            out[a, b] = (s11 * y0 * y0 - 2.0 * s01 * y0 * y1 + s00 * y1 * y1) / (s00 * s11 - s01 * s01)

"""``vlp.spectrum.envelope_timing_offsets``' rounds as one loop kernel (session 9, issue 6 replay
speed): plain scalar loops that numba compiles (``vlp.jit.compile_kernel``;
``vlp.spectrum._jit_envelope``) and that also run as Python."""
from __future__ import annotations

import math

import numpy as np

def _envelope_kernel(x, t, w, rounds, o, max_offset_s, prior_sigma_s, rcond):
    """``envelope_timing_offsets``' rounds as loops: (status, delta), status -1 where the numpy
    path must decide (rank, Cholesky).  Matrices are kept transposed (``AT``: the design's
    columns as rows) so that the inner loops run along contiguous rows (numba vectorises them)."""
    n, P = x.shape
    k = w.shape[0]
    m = o + 4 * k
    delta = np.zeros(n)
    RT, VT, QT = np.empty((m, n)), np.zeros((m, n)), np.empty((m, n))
    scl = np.empty(m)
    Qx, coef, res, d, dT = np.empty((m, P)), np.empty((m, P)), np.empty((n, P)), np.empty((n, P)), np.empty((P, n))
    G, H, U, Lt = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.zeros((n, n))
    rhs, y, step = np.empty(n), np.empty(n), np.empty(n)
    CS = np.empty((n, 2 * k))  # cos, sin of the design

    def reflect(j, XT):  # Householder reflector j (VT[j], scl[j]) applied to the rows j.. of XT
        for col in range(j, m):
            dot = 0.0
            for i in range(j, n):
                dot += VT[j, i] * XT[col, i]
            dot *= scl[j]
            for i in range(j, n):
                XT[col, i] -= dot * VT[j, i]

    for _ in range(max(rounds, 1)):
        tau = t + delta
        span = max(tau.max() - tau.min(), 1e-9)
        s = (tau - np.sum(tau) / n) / span
        for i in range(n):  # the design A (n, m) = [s^j, cos, sin, s cos, s sin], stored as RT = A^T
            for j in range(o):
                RT[j, i] = s[i] ** j
            for q in range(k):
                ph = tau[i] * w[q]
                cq, sq = math.cos(ph), math.sin(ph)
                CS[i, q], CS[i, k + q] = cq, sq
                RT[o + q, i] = cq
                RT[o + k + q, i] = sq
                RT[o + 2 * k + q, i] = s[i] * cq
                RT[o + 3 * k + q, i] = s[i] * sq
        # reduced QR by Householder reflections (Golub & Van Loan 2013, 5.2; LAPACK dgeqrf's
        # reflectors, Q accumulated backwards as dorgqr); R = RT^T's upper triangle afterwards
        for j in range(m):
            nrm = 0.0
            for i in range(j, n):
                nrm += RT[j, i] * RT[j, i]
            nrm = math.sqrt(nrm)
            beta = -nrm if RT[j, j] >= 0 else nrm
            for i in range(j, n):
                VT[j, i] = RT[j, i]
            VT[j, j] -= beta
            vv = 0.0
            for i in range(j, n):
                vv += VT[j, i] * VT[j, i]
            scl[j] = 2.0 / vv if vv > 0 else 0.0
            reflect(j, RT)
        for j in range(m):
            for i in range(n):
                QT[j, i] = 1.0 if i == j else 0.0
        for j in range(m - 1, -1, -1):
            reflect(j, QT)
        rmax, rmin = 0.0, np.inf
        for j in range(m):
            rmax = max(rmax, abs(RT[j, j]))
            rmin = min(rmin, abs(RT[j, j]))
        if not rmin > rcond * rmax:
            return -1, delta
        for j in range(m):  # Qx = Q^T x
            for p in range(P):
                Qx[j, p] = 0.0
            for i in range(n):
                qji = QT[j, i]
                for p in range(P):
                    Qx[j, p] += qji * x[i, p]
        for j in range(m - 1, -1, -1):  # R coef = Qx, back substitution (dtrtrs); R[j, l] = RT[l, j]
            for p in range(P):
                acc = Qx[j, p]
                for l in range(j + 1, m):
                    acc -= RT[l, j] * coef[l, p]
                coef[j, p] = acc / RT[j, j]
        for i in range(n):  # res = x - Q Q^T x
            for p in range(P):
                res[i, p] = x[i, p]
            for j in range(m):
                qji = QT[j, i]
                for p in range(P):
                    res[i, p] -= qji * Qx[j, p]
        for i in range(n):
            si = s[i]
            for p in range(P):
                acc = 0.0
                for q in range(k):
                    cq, sq = CS[i, q], CS[i, k + q]
                    wq = w[q]
                    acc += (-(sq * (wq * coef[o + q, p]) + (si * sq) * (wq * coef[o + 2 * k + q, p]))
                            + (cq * (wq * coef[o + k + q, p]) + (si * cq) * (wq * coef[o + 3 * k + q, p])))
                d[i, p] = acc
                dT[p, i] = acc
        for i in range(n):  # G = d d^T and H = Q Q^T, row by row (sums in the same order as dots)
            for l in range(n):
                G[i, l] = 0.0
                H[i, l] = 0.0
            for p in range(P):
                dip = d[i, p]
                for l in range(n):
                    G[i, l] += dip * dT[p, l]
            for j in range(m):
                qji = QT[j, i]
                for l in range(n):
                    H[i, l] += qji * QT[j, l]
        for i in range(n):  # M = G o (I - H) (in U), right side sum_p d o res
            for l in range(n):
                U[i, l] = -(G[i, l] * H[i, l])
            U[i, i] += G[i, i]
            acc = 0.0
            for p in range(P):
                acc += d[i, p] * res[i, p]
            rhs[i] = acc
        if prior_sigma_s < 0:
            trace = 0.0
            for i in range(n):
                trace += U[i, i]
            for i in range(n):
                for l in range(n):
                    U[i, l] += trace / n ** 2
            for i in range(n):
                U[i, i] += 1e-9 * trace / n + 1e-300
            for i in range(n):
                y[i] = rhs[i]
        else:
            var_r = np.sum(res * res) / max(res.size - m * P - n, 1)
            lam = var_r / prior_sigma_s ** 2
            for i in range(n):
                U[i, i] += lam
                y[i] = rhs[i] - lam * delta[i]
        # Cholesky M = L L^T (dposv's dpotrf) right-looking on the upper triangle (Lt = L^T; each
        # entry's updates in the same order as the dot-product form), then the two triangular solves
        for j in range(n):
            piv = U[j, j]
            if not piv > 0:
                return -1, delta
            ljj = math.sqrt(piv)
            Lt[j, j] = ljj
            for i in range(j + 1, n):
                Lt[j, i] = U[j, i] / ljj
            for kk in range(j + 1, n):
                ljk = Lt[j, kk]
                for i in range(kk, n):
                    U[kk, i] -= Lt[j, i] * ljk
        for l in range(n):  # L z = y (forward, column by column)
            step[l] = y[l] / Lt[l, l]
            for i in range(l + 1, n):
                y[i] -= Lt[l, i] * step[l]
        for i in range(n - 1, -1, -1):  # L^T step = z
            acc = step[i]
            for l in range(i + 1, n):
                acc -= Lt[i, l] * step[l]
            step[i] = acc / Lt[i, i]
        delta = delta + step
        delta -= np.sum(delta) / n
        for i in range(n):
            delta[i] = min(max(delta[i], -max_offset_s), max_offset_s)
    return 1, delta

"""The warm floor-point fit of ``vlp.floorpoint.solve_floor_points`` as one loop kernel (session 9,
issue 3 latency): plain scalar loops that numba compiles (``vlp.jit.compile_kernel``;
``vlp.floorpoint._jit_warm``) and that also run as Python."""
from __future__ import annotations

import math

import numpy as np

def _warm_kernel(a, sig, min_snr, xy0, led_xy, c, half_m3, h2, iterations, out_theta, out_cov, out_res, out_cost,
                 out_valid):
    """``solve_floor_points``' warm path (the written-out Lambertian law, ``xy_init``) as plain
    loops, for numba (``_jit_warm``): ``amplitude_weights``, the log-amplitudes, the warm-start
    test at the closed-form gain, ``_lm`` row by row (the rows are independent: the same
    iterates as the batched form, which only gathers them) and ``_finish``'s covariance.  The
    same operations as the numpy path, summed in another order (rounding only).  Returns 0 with
    the outputs written (theta (P, 3), cov_xy (P, 2, 2), residuals (P, K) NaN where unused,
    cost (P,), valid (P,)); 3 when the warm start is rejected (the grid path follows); 1 when
    an input or result is not finite or a 3 x 3 system is singular (the numpy path decides)."""
    P, K = a.shape
    amax = 0.0
    for i in range(P):
        for k in range(K):
            if not (math.isfinite(a[i, k]) and math.isfinite(sig[i, k])):
                return 1
            amax = max(amax, abs(a[i, k]))
    floor_s = 1e-12 * amax + 1e-300
    w = np.empty((P, K))
    y = np.empty((P, K))
    M = np.empty((K, 4))
    M2 = np.empty((K, 4))
    N = np.empty((4, 4))
    N2 = np.empty((4, 4))
    Areg = np.empty((3, 3))
    th = np.empty(3)
    tr = np.empty(3)
    for i in range(P):
        for k in range(K):
            s = max(sig[i, k], floor_s)
            w[i, k] = a[i, k] / s if (a[i, k] > 0 and a[i, k] >= min_snr * s) else 0.0
            y[i, k] = math.log(max(a[i, k], 1e-300))

    def stacked(i, x, yy, lg, M):  # [J | r] of row i at (x, yy, log g), ``_stacked_lambertian``
        for k in range(K):
            dx = x - led_xy[k, 0]
            dy = yy - led_xy[k, 1]
            q = dx * dx + dy * dy + h2[k]
            f = c[k] - half_m3[k] * math.log(q)
            wk = w[i, k]
            t = wk * (2.0 * half_m3[k]) / q
            M[k, 0] = t * dx
            M[k, 1] = t * dy
            M[k, 2] = -wk
            M[k, 3] = wk * ((y[i, k] - lg) - f)

    def product(M, N):
        for u in range(4):
            for v in range(u, 4):
                t = 0.0
                for k in range(K):
                    t += M[k, u] * M[k, v]
                N[u, v] = t
                N[v, u] = t

    def solve3(Am, b, out):  # Gaussian elimination with partial pivoting; False when singular
        m = Am.copy()
        rhs = b.copy()
        for col in range(3):
            piv = col
            for rr in range(col + 1, 3):
                if abs(m[rr, col]) > abs(m[piv, col]):
                    piv = rr
            if not (m[piv, col] != 0.0):
                return False
            if piv != col:
                for cc in range(3):
                    m[col, cc], m[piv, cc] = m[piv, cc], m[col, cc]
                rhs[col], rhs[piv] = rhs[piv], rhs[col]
            for rr in range(col + 1, 3):
                fac = m[rr, col] / m[col, col]
                for cc in range(col, 3):
                    m[rr, cc] -= fac * m[col, cc]
                rhs[rr] -= fac * rhs[col]
        for rr in range(2, -1, -1):
            t = rhs[rr]
            for cc in range(rr + 1, 3):
                t -= m[rr, cc] * out[cc]
            out[rr] = t / m[rr, rr]
        return True

    # the warm-start test: every row within ~3 sigma per used amplitude at its closed-form gain
    lg0 = np.empty(P)
    for i in range(P):
        sw = 0.0
        swe = 0.0
        n_used = 0
        for k in range(K):
            dx = xy0[i, 0] - led_xy[k, 0]
            dy = xy0[i, 1] - led_xy[k, 1]
            q = dx * dx + dy * dy + h2[k]
            w2 = w[i, k] * w[i, k]
            sw += w2
            swe += w2 * (y[i, k] - (c[k] - half_m3[k] * math.log(q)))
            if w[i, k] > 0:
                n_used += 1
        lg0[i] = swe / max(sw, 1e-300)
        stacked(i, xy0[i, 0], xy0[i, 1], lg0[i], M)
        cost0 = 0.0
        for k in range(K):
            cost0 += M[k, 3] * M[k, 3]
        if not cost0 <= 9.0 * max(n_used, 1):
            return 3
        out_valid[i] = n_used >= 3
    g = np.empty(3)
    for i in range(P):
        th[0], th[1], th[2] = xy0[i, 0], xy0[i, 1], lg0[i]
        stacked(i, th[0], th[1], th[2], M)
        product(M, N)
        lam = 1e-3
        for _ in range(iterations):
            dmax = max(N[0, 0], max(N[1, 1], N[2, 2]))
            for u in range(3):
                for v in range(3):
                    Areg[u, v] = N[u, v]
                Areg[u, u] += lam * N[u, u] + 1e-12 * (dmax + 1.0)
                g[u] = N[u, 3]
            if not solve3(Areg, g, tr):
                return 1
            for u in range(3):
                tr[u] = th[u] - tr[u]
            stacked(i, tr[0], tr[1], tr[2], M2)
            product(M2, N2)
            cost, cost2 = N[3, 3], N2[3, 3]
            if not math.isfinite(cost2):
                return 1
            better = cost2 <= cost
            stop = abs(cost - cost2) <= 1e-3 + 1e-9 * cost
            if better:
                th[:] = tr
                M, M2 = M2, M
                N, N2 = N2, N
            if stop:
                break
            lam *= 0.2 if better else 10.0
        out_theta[i, 0], out_theta[i, 1], out_theta[i, 2] = th[0], th[1], th[2]
        out_cost[i] = N[3, 3]
        for k in range(K):
            out_res[i, k] = M[k, 3] if w[i, k] > 0 else np.nan
        # cov_xy: the (x, y) block of (J^T J)^-1 by the adjugate
        a00, a01, a02, a11, a12, a22 = N[0, 0], N[0, 1], N[0, 2], N[1, 1], N[1, 2], N[2, 2]
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        if not (det != 0.0 and math.isfinite(det)):
            return 1
        out_cov[i, 0, 0] = c00 / det
        out_cov[i, 0, 1] = c01 / det
        out_cov[i, 1, 0] = c01 / det
        out_cov[i, 1, 1] = (a00 * a22 - a02 * a02) / det
        for u in range(2):
            for v in range(2):
                if not math.isfinite(out_cov[i, u, v]):
                    return 1
    return 0

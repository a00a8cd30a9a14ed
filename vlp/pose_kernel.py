"""The PnP refinement of ``vlp.pose.solve_pnp`` as one loop kernel (session 9, issue 3 latency).

Plain scalar loops that numba compiles (``vlp.jit.compile_kernel``; ``vlp.pose._jit_refine``), and
that also run as Python (the tests compare them with the numpy path when numba is absent)."""
from __future__ import annotations

import math

import numpy as np

def _refine_kernel(Pw, uv, covF, s2, fx, fy, cx, cy, R_cb, c, A, p, iterations, out_p, out_A, out_cov, out_r):
    """``_refine_cam`` from the start (R_cw = ``A``, ``p``) as plain loops, for numba (``_jit_refine``).

    ``uv`` (2P,) undistorted pixels, ``covF`` (P, 2, 2) floor covariances or (0, 2, 2) for none,
    s2 = sigma_px^2, K's fx, fy, cx, cy, ``pr.R_cb``, ``pr.c_m``.  The same iterates as the numpy
    ``_refine_cam`` (sums in another order: rounding only): the projection and cv2's Jacobian
    written out (d pi / d X_c, and d X_c / d psi = -[Y'']_x at psi = 0), ``_inv2``'s weights with
    its zero-weight rule, the regularised normal equations by Cholesky.  Returns 0 with
    out_p, out_A (R_cw), out_cov (body [dp, dtheta]) and out_r (2P residuals) written; 2 when the
    start's residuals are not finite (``solve_pnp`` then tries its other candidates); 1 when a
    Cholesky factorisation fails or a value is not finite (the numpy path solves it, with its
    LU fallbacks)."""
    n = Pw.shape[0]
    m = 2 * n
    J = np.empty((m, 6)); r = np.empty(m)
    J2 = np.empty((m, 6)); r2 = np.empty(m)
    W = np.empty((n, 4))
    H = np.empty((6, 6)); g = np.empty(6)
    H2 = np.empty((6, 6)); g2 = np.empty(6)
    L = np.empty((6, 6)); x = np.empty(6); step = np.empty(6)
    A2 = np.empty((3, 3)); p2 = np.empty(3)

    def product6(X, transpose_x, Y, out):  # out = X Y or X^T Y, (6, 6)
        for i in range(6):
            for j in range(6):
                t = 0.0
                for k in range(6):
                    t += (X[k, i] if transpose_x else X[i, k]) * Y[k, j]
                out[i, j] = t

    def evaluate(A, p, J, r):
        for i in range(n):
            d0 = Pw[i, 0] - p[0]; d1 = Pw[i, 1] - p[1]; d2 = Pw[i, 2] - p[2]
            Y0 = A[0, 0] * d0 + A[0, 1] * d1 + A[0, 2] * d2
            Y1 = A[1, 0] * d0 + A[1, 1] * d1 + A[1, 2] * d2
            Y2 = A[2, 0] * d0 + A[2, 1] * d1 + A[2, 2] * d2
            X0 = Y0 - c[0]; X1 = Y1 - c[1]; X2 = Y2 - c[2]
            iz = 1.0 / X2
            xn = X0 * iz; yn = X1 * iz
            r[2 * i] = fx * xn + cx - uv[2 * i]
            r[2 * i + 1] = fy * yn + cy - uv[2 * i + 1]
            a = fx * iz; b = fy * iz
            # d r / d psi = d pi / d X (-[Y]_x), d r / d t = d pi / d X
            J[2 * i, 0] = -a * xn * Y1
            J[2 * i, 1] = a * (Y2 + xn * Y0)
            J[2 * i, 2] = -a * Y1
            J[2 * i, 3] = a
            J[2 * i, 4] = 0.0
            J[2 * i, 5] = -a * xn
            J[2 * i + 1, 0] = -b * (Y2 + yn * Y1)
            J[2 * i + 1, 1] = b * yn * Y0
            J[2 * i + 1, 2] = b * Y0
            J[2 * i + 1, 3] = 0.0
            J[2 * i + 1, 4] = b
            J[2 * i + 1, 5] = -b * yn

    def weights(J, A):
        for i in range(n):
            # J_F = (d r / d t) A[:, :2]  (2 x 2)
            f00 = J[2 * i, 3] * A[0, 0] + J[2 * i, 4] * A[1, 0] + J[2 * i, 5] * A[2, 0]
            f01 = J[2 * i, 3] * A[0, 1] + J[2 * i, 4] * A[1, 1] + J[2 * i, 5] * A[2, 1]
            f10 = J[2 * i + 1, 3] * A[0, 0] + J[2 * i + 1, 4] * A[1, 0] + J[2 * i + 1, 5] * A[2, 0]
            f11 = J[2 * i + 1, 3] * A[0, 1] + J[2 * i + 1, 4] * A[1, 1] + J[2 * i + 1, 5] * A[2, 1]
            if covF.shape[0] > 0:
                s00, s01, s10, s11 = covF[i, 0, 0], covF[i, 0, 1], covF[i, 1, 0], covF[i, 1, 1]
                t00 = f00 * s00 + f01 * s10; t01 = f00 * s01 + f01 * s11
                t10 = f10 * s00 + f11 * s10; t11 = f10 * s01 + f11 * s11
                S00 = t00 * f00 + t01 * f01 + s2; S01 = t00 * f10 + t01 * f11
                S10 = t10 * f00 + t11 * f01; S11 = t10 * f10 + t11 * f11 + s2
            else:
                S00 = s2; S01 = 0.0; S10 = 0.0; S11 = s2
            ac = S00 * S11
            det = ac - S01 * S01
            if det > 1e-12 * ac:
                W[i, 0] = S11 / det; W[i, 1] = -S10 / det; W[i, 2] = -S01 / det; W[i, 3] = S00 / det
            else:
                W[i, 0] = 0.0; W[i, 1] = 0.0; W[i, 2] = 0.0; W[i, 3] = 0.0

    def normal(J, r, H, g):
        for a in range(6):
            g[a] = 0.0
            for b in range(6):
                H[a, b] = 0.0
        chi2 = 0.0
        for i in range(n):
            w00, w01, w10, w11 = W[i, 0], W[i, 1], W[i, 2], W[i, 3]
            u = 2 * i; v = u + 1
            ru = w00 * r[u] + w01 * r[v]; rv = w10 * r[u] + w11 * r[v]
            chi2 += r[u] * ru + r[v] * rv
            for a in range(6):
                wa_u = w00 * J[u, a] + w01 * J[v, a]  # (W J)[u, a]
                wa_v = w10 * J[u, a] + w11 * J[v, a]
                g[a] += J[u, a] * ru + J[v, a] * rv
                for b in range(6):
                    H[b, a] += J[u, b] * wa_u + J[v, b] * wa_v
        return chi2

    def cholesky(M):  # L L^T = M; False when not positive definite / not finite
        for j in range(6):
            s = M[j, j]
            for k in range(j):
                s -= L[j, k] * L[j, k]
            if not (s > 0.0) or not math.isfinite(s):
                return False
            d = math.sqrt(s)
            L[j, j] = d
            for i in range(j + 1, 6):
                t = M[i, j]
                for k in range(j):
                    t -= L[i, k] * L[j, k]
                L[i, j] = t / d
        return True

    def chol_solve(b, out):
        for i in range(6):
            t = b[i]
            for k in range(i):
                t -= L[i, k] * out[k]
            out[i] = t / L[i, i]
        for i in range(5, -1, -1):
            t = out[i]
            for k in range(i + 1, 6):
                t -= L[k, i] * out[k]
            out[i] = t / L[i, i]

    A = A.copy()
    p = p.copy()
    evaluate(A, p, J, r)
    ss = 0.0
    for i in range(m):
        ss += r[i] * r[i]
    if not math.isfinite(ss):
        return 2
    weights(J, A)
    chi2 = normal(J, r, H, g)
    if not math.isfinite(chi2):
        return 1
    Hr = np.empty((6, 6))
    for _ in range(iterations):
        tr = H[0, 0] + H[1, 1] + H[2, 2] + H[3, 3] + H[4, 4] + H[5, 5]
        reg = 1e-9 * (tr / 6.0 + 1e-12)
        for a in range(6):
            for b in range(6):
                Hr[a, b] = H[a, b]
            Hr[a, a] += reg
        if not cholesky(Hr):
            return 1
        chol_solve(g, x)
        for a in range(6):
            step[a] = -x[a]
        tol = 1e-2 + 1e-6 * chi2
        chi2_2 = np.nan
        for _halving in range(6):
            # A2 = Exp(dpsi) A, p2 = p - A^T dt
            wx, wy, wz = step[0], step[1], step[2]
            t2 = wx * wx + wy * wy + wz * wz
            th = math.sqrt(t2)
            if th < 1e-8:
                ca, cb = 1.0, 0.5
            else:
                ca, cb = math.sin(th) / th, (1.0 - math.cos(th)) / t2
            E00 = 1.0 - cb * (wy * wy + wz * wz); E01 = cb * wx * wy - ca * wz; E02 = cb * wx * wz + ca * wy
            E10 = cb * wx * wy + ca * wz; E11 = 1.0 - cb * (wx * wx + wz * wz); E12 = cb * wy * wz - ca * wx
            E20 = cb * wx * wz - ca * wy; E21 = cb * wy * wz + ca * wx; E22 = 1.0 - cb * (wx * wx + wy * wy)
            for k in range(3):
                A2[0, k] = E00 * A[0, k] + E01 * A[1, k] + E02 * A[2, k]
                A2[1, k] = E10 * A[0, k] + E11 * A[1, k] + E12 * A[2, k]
                A2[2, k] = E20 * A[0, k] + E21 * A[1, k] + E22 * A[2, k]
                p2[k] = p[k] - (A[0, k] * step[3] + A[1, k] * step[4] + A[2, k] * step[5])
            evaluate(A2, p2, J2, r2)
            chi2_2 = normal(J2, r2, H2, g2)
            if chi2_2 <= chi2:
                break
            for a in range(6):
                step[a] *= 0.5
        if not chi2_2 <= chi2:
            break
        done = chi2 - chi2_2 <= tol
        A, A2 = A2, A
        p, p2 = p2, p
        J, J2 = J2, J
        r, r2 = r2, r
        H, H2 = H2, H
        g, g2 = g2, g
        chi2 = chi2_2
        if done:
            break
    weights(J, A)
    normal(J, r, H, g)
    if not cholesky(H):
        return 1
    # C' = H'^-1 column by column
    C = np.empty((6, 6)); e = np.zeros(6); col = np.empty(6)
    for j in range(6):
        e[:] = 0.0
        e[j] = 1.0
        chol_solve(e, col)
        for i in range(6):
            C[i, j] = col[i]
    # cov = T^T C T, T = [[0, -R_cb], [-A, 0]]
    T = np.zeros((6, 6))
    for i in range(3):
        for k in range(3):
            T[i, 3 + k] = -R_cb[i, k]
            T[3 + i, k] = -A[i, k]
    TC = np.zeros((6, 6))
    cov = np.zeros((6, 6))
    product6(T, True, C, TC)
    product6(TC, False, T, cov)
    for i in range(6):
        for j in range(6):
            out_cov[i, j] = 0.5 * (cov[i, j] + cov[j, i])
            if not math.isfinite(out_cov[i, j]):
                return 1
    for k in range(3):
        out_p[k] = p[k]
        for i in range(3):
            out_A[i, k] = A[i, k]
    for i in range(m):
        out_r[i] = r[i]
    return 0

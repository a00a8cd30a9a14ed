"""``vlp.joint_fast.solve_pose`` as one loop kernel (session 9, issue 6 replay speed): the same
residuals, Jacobian, trust-region rules and tests as ``_Problem.residuals`` / ``_tr_step`` /
``solve_pose``, written as scalar loops that numba compiles (``vlp.jit.compile_kernel``;
``vlp.joint_fast._jit_solve``) and that also run as Python."""
from __future__ import annotations

import math

import numpy as np

_EPS = float(np.finfo(float).eps)

def _bspline_s(t: float) -> float:
    """``vlp.multipath._bspline`` at one point."""
    a = abs(t)
    if a < 1.0:
        return 2.0 / 3.0 - a * a + 0.5 * a ** 3
    if a < 2.0:
        return (2.0 - a) ** 3 / 6.0
    return 0.0


def _bspline_ds(t: float) -> float:
    """``vlp.multipath._bspline_d`` at one point."""
    a = abs(t)
    if a < 1.0:
        return -2.0 * t + 1.5 * t * a
    if a < 2.0:
        return -0.5 * (1.0 if t > 0 else (-1.0 if t < 0 else 0.0)) * (2.0 - a) ** 2
    return 0.0


def _solve_kernel(y, w, w2n, b, t_bc, led_x, led_y, c0, hm3, h2, exact_d, corr, corr_o, corr_step,
                  up, up_sigma, penalty, p0, R0, z_lo, z_hi, loss_code, C2, max_nfev, xtol, ftol, gtol,
                  out_p, out_R, out_J):
    """``solve_pose`` from (p0, R0) as plain loops: returns (status, n_eval, cost), status -1 for
    a non-finite start (``solve_pose`` returns None), else 1 converged / 0 not; the pose in
    ``out_p`` / ``out_R``, the raw Jacobian at it in ``out_J``.  ``exact_d``: the model's general
    Lambertian law (distance d = sqrt(d^2) first, ``log_model``) instead of the written-out
    ``lambertian_terms``; ``corr`` (K, ny, nx) the multipath coefficients (ny = 0: none);
    ``up`` of size 0: no gravity prior."""
    P, K = y.shape
    nr = P * K
    has_up = up.shape[0] == 3
    n_res = nr + (3 if has_up else 0)
    has_corr = corr.shape[1] > 0
    ny, nx = corr.shape[1], corr.shape[2]
    fb = np.zeros((2, n_res))
    jsv, r1f = np.zeros(n_res), np.zeros(n_res)
    Jb = np.zeros((2, n_res, 6))
    G = np.zeros((6, K))
    bxv, byv, dbx, dby = np.zeros(nx), np.zeros(ny), np.zeros(nx), np.zeros(ny)
    f_c, g_c = np.zeros(K), np.zeros((K, 2))
    e = np.zeros(K)
    v = np.zeros(3)
    c = np.zeros(3)
    p = p0.copy()
    p[2] = min(max(p[2], z_lo + 1e-6), z_hi - 1e-6)
    R = R0.copy()
    p_try, R_try = p.copy(), R.copy()
    cur = 0
    n_eval = 0
    converged = False
    first = True
    cost = 0.0
    delta = 1.0
    scale_inv = np.zeros(6)
    d6 = np.zeros(6)
    gs = np.zeros(6)
    As = np.zeros((6, 6))
    A = np.zeros((6, 6))
    ss = np.zeros(6)
    dxv = np.zeros(6)
    qg = np.zeros(6)
    sv = np.zeros(6)
    lam, Q, W = np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6))
    step_norm = 0.0
    while True:
        # ---- evaluate residuals and Jacobian at (p_try, R_try) into buffer nxt (_Problem.residuals)
        nxt = 1 - cur if not first else cur
        f = fb[nxt]
        J = Jb[nxt]
        for i in range(3):
            c[i] = p_try[i] + (R_try[i, 0] * t_bc[0] + R_try[i, 1] * t_bc[1] + R_try[i, 2] * t_bc[2])
        for ip in range(P):
            for i in range(3):
                v[i] = b[ip, 0] * R_try[i, 0] + b[ip, 1] * R_try[i, 1] + b[ip, 2] * R_try[i, 2]
            vz = v[2]
            hit = vz < -1e-9 and c[2] > 0
            vzs = vz if hit else -1.0
            s = -c[2] / vzs
            fx, fy = c[0] + s * v[0], c[1] + s * v[1]
            if has_corr:
                qx = (fx - led_x[0]) + led_x[0]
                qy = (fy - led_y[0]) + led_y[0]
                u = (qx - corr_o[0]) / corr_step
                vv = (qy - corr_o[1]) / corr_step
                uc = min(max(u, 1.0), nx - 2.0)
                vc = min(max(vv, 1.0), ny - 2.0)
                su = 1.0 / corr_step if u == uc else 0.0
                sv_ = 1.0 / corr_step if vv == vc else 0.0
                for i in range(nx):
                    bxv[i] = _bspline_s(uc - i)
                    dbx[i] = _bspline_ds(uc - i) * su
                for i in range(ny):
                    byv[i] = _bspline_s(vc - i)
                    dby[i] = _bspline_ds(vc - i) * sv_
                for k in range(K):
                    t0 = 0.0
                    tx = 0.0
                    ty = 0.0
                    for i in range(ny):
                        rowb, rowdx = 0.0, 0.0
                        for j in range(nx):
                            rowb += corr[k, i, j] * bxv[j]
                            rowdx += corr[k, i, j] * dbx[j]
                        t0 += byv[i] * rowb
                        tx += byv[i] * rowdx
                        ty += dby[i] * rowb
                    f_c[k] = t0
                    g_c[k, 0] = tx
                    g_c[k, 1] = ty
            se = 0.0
            for k in range(K):
                dx = fx - led_x[k]
                dy = fy - led_y[k]
                d2 = dx * dx + dy * dy
                if exact_d:
                    d = math.sqrt(d2)
                    D2 = d * d + h2[k]
                else:
                    D2 = d2 + h2[k]
                fk = c0[k] - hm3[k] * math.log(D2)
                kk = (-2.0 * hm3[k]) / D2
                gx, gy = kk * dx, kk * dy
                if has_corr:
                    fk += f_c[k]
                    gx += g_c[k, 0]
                    gy += g_c[k, 1]
                e[k] = y[ip, k] - fk
                se += w2n[ip, k] * e[k]
                G[0, k], G[1, k] = gx, gy
            for k in range(K):
                f[ip * K + k] = w[ip, k] * (e[k] - se) if hit else penalty * w[ip, k]
            if not hit:
                for k in range(K):
                    for j in range(6):
                        J[ip * K + k, j] = 0.0
                continue
            rvx, rvy = v[0] / vzs, v[1] / vzs
            a0 = t_bc[0] + s * b[ip, 0]
            a1 = t_bc[1] + s * b[ip, 1]
            a2 = t_bc[2] + s * b[ip, 2]
            for k in range(K):
                G[2, k] = -(G[0, k] * rvx + G[1, k] * rvy)
                h0 = R_try[0, 0] * G[0, k] + R_try[1, 0] * G[1, k] + R_try[2, 0] * G[2, k]
                h1 = R_try[0, 1] * G[0, k] + R_try[1, 1] * G[1, k] + R_try[2, 1] * G[2, k]
                h2_ = R_try[0, 2] * G[0, k] + R_try[1, 2] * G[1, k] + R_try[2, 2] * G[2, k]
                G[3, k] = a1 * h2_ - a2 * h1
                G[4, k] = a2 * h0 - a0 * h2_
                G[5, k] = a0 * h1 - a1 * h0
            for j in range(6):
                sg = 0.0
                for k in range(K):
                    sg += G[j, k] * w2n[ip, k]
                for k in range(K):
                    J[ip * K + k, j] = (G[j, k] - sg) * (-w[ip, k])
        if has_up:
            for i in range(3):
                f[nr + i] = (R_try[2, i] - up[i]) / up_sigma
            z0, z1, z2 = R_try[2, 0], R_try[2, 1], R_try[2, 2]
            for i in range(3):
                for j in range(3):
                    J[nr + i, j] = 0.0
            J[nr + 0, 3], J[nr + 0, 4], J[nr + 0, 5] = 0.0, -z2 / up_sigma, z1 / up_sigma
            J[nr + 1, 3], J[nr + 1, 4], J[nr + 1, 5] = z2 / up_sigma, 0.0, -z0 / up_sigma
            J[nr + 2, 3], J[nr + 2, 4], J[nr + 2, 5] = -z1 / up_sigma, z0 / up_sigma, 0.0
        n_eval += 1
        # ---- cost (scipy's robust loss on z = (f / C)^2)
        cost_new = 0.0
        for i in range(n_res):
            z = f[i] * f[i] / C2
            if loss_code == 0:
                r0 = z
            elif loss_code == 1:
                r0 = 2.0 * (math.sqrt(1.0 + z) - 1.0)
            elif loss_code == 2:
                r0 = z if z <= 1.0 else 2.0 * math.sqrt(z) - 1.0
            elif loss_code == 3:
                r0 = math.log1p(z)
            else:
                r0 = math.atan(z)
            cost_new += r0
        cost_new = 0.5 * C2 * cost_new
        do_outer = False
        if first:
            first = False
            for i in range(n_res):
                if not math.isfinite(f[i]):
                    return -1, n_eval, 0.0
                for j in range(6):
                    if not math.isfinite(J[i, j]):
                        return -1, n_eval, 0.0
            cost = cost_new
            for j in range(6):
                acc = 0.0
                for i in range(n_res):
                    jsq = _js(loss_code, f[i], C2)
                    t = J[i, j] * math.sqrt(jsq)
                    acc += t * t
                scale_inv[j] = math.sqrt(acc) if acc > 0 else 1.0
            xn = 0.0
            for j in range(3):
                xn += (p[j] * scale_inv[j]) ** 2
            xn = math.sqrt(xn)
            delta = xn if xn > 0 else 1.0
            do_outer = True
        else:
            if not math.isfinite(cost_new):
                delta = 0.25 * step_norm
                if n_eval >= max_nfev:
                    break
            else:
                pred = 0.0
                for i in range(6):
                    q = 0.0
                    for j in range(6):
                        q += As[i, j] * ss[j]
                    pred += -gs[i] * ss[i] - 0.5 * ss[i] * q
                actual = cost - cost_new
                ratio = actual / pred if pred > 0 else (1.0 if pred == actual == 0 else 0.0)
                if ratio < 0.25:
                    delta = 0.25 * step_norm
                elif ratio > 0.75 and step_norm > 0.95 * delta:
                    delta *= 2.0
                if actual > 0:
                    dxn = math.sqrt(dxv[0] ** 2 + dxv[1] ** 2 + dxv[2] ** 2 + dxv[3] ** 2 + dxv[4] ** 2 + dxv[5] ** 2)
                    small_f = actual < ftol * cost_new and ratio > 0.25
                    small_x = dxn < xtol * (xtol + math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]))
                    p[:] = p_try
                    R[:, :] = R_try
                    cur = nxt
                    cost = cost_new
                    if small_f or small_x:
                        converged = True
                        break
                    do_outer = True
                elif n_eval >= max_nfev:
                    break
        f = fb[cur]
        J = Jb[cur]
        if do_outer:
            if n_eval >= max_nfev:
                break
            for r_ in range(n_res):  # per residual: the Gauss-Newton weight and rho' f
                jsv[r_] = _js(loss_code, f[r_], C2)
                r1f[r_] = _rho1(loss_code, f[r_], C2) * f[r_]
            for i in range(6):
                for j in range(i, 6):
                    acc = 0.0
                    for r_ in range(n_res):
                        acc += J[r_, i] * J[r_, j] * jsv[r_]
                    A[i, j] = acc
                    A[j, i] = acc
            gmax = 0.0
            fix_z = False
            for j in range(6):
                acc = 0.0
                for r_ in range(n_res):
                    acc += J[r_, j] * r1f[r_]
                gs[j] = acc
            for j in range(6):
                scale_inv[j] = max(scale_inv[j], math.sqrt(A[j, j]))
                d6[j] = 1.0 / scale_inv[j]
            fix_z = (p[2] <= z_lo + 1e-9 and gs[2] > 0) or (p[2] >= z_hi - 1e-9 and gs[2] < 0)
            for j in range(6):
                gs[j] = gs[j] * d6[j]
            if fix_z:
                gs[2] = 0.0
            for j in range(6):
                gmax = max(gmax, abs(gs[j]))
            if gmax < gtol:
                converged = True
                break
            for i in range(6):
                for j in range(6):
                    As[i, j] = A[i, j] * (d6[i] * d6[j])
            if fix_z:
                for j in range(6):
                    As[2, j] = 0.0
                    As[j, 2] = 0.0
                As[2, 2] = 1.0
        # ---- the trust-region step (_tr_step) and the trial pose
        _jacobi_eigh(As, lam, Q, W)
        lmax = 0.0
        for i in range(6):
            lmax = max(lmax, lam[i])
        lmax = max(lmax, 1e-300)
        for i in range(6):
            lam[i] = max(lam[i], 1e-14 * lmax)
            acc = 0.0
            for j in range(6):
                acc += Q[j, i] * gs[j]
            qg[i] = acc
        n2 = 0.0
        for i in range(6):
            sv[i] = -qg[i] / lam[i]
            n2 += sv[i] * sv[i]
        if math.sqrt(n2) > delta:
            alpha = 0.0
            for _ in range(30):
                n2 = 0.0
                n3 = 0.0
                for i in range(6):
                    dd = lam[i] + alpha
                    n2 += qg[i] * qg[i] / (dd * dd)
                    n3 += qg[i] * qg[i] / (dd * dd * dd)
                nn = math.sqrt(n2)
                phi = 1.0 / delta - 1.0 / nn
                dn = -n3 / nn
                alpha = max(alpha - phi * n2 / dn, 0.0)
                if abs(nn - delta) < 1e-3 * delta:
                    break
            for i in range(6):
                sv[i] = -qg[i] / (lam[i] + alpha)
        for i in range(6):
            acc = 0.0
            for j in range(6):
                acc += Q[i, j] * sv[j]
            dxv[i] = acc * d6[i]
        for i in range(3):
            p_try[i] = p[i] + dxv[i]
        p_try[2] = min(max(p_try[2], z_lo), z_hi)
        dxv[2] = p_try[2] - p[2]
        sn = 0.0
        for i in range(6):
            ss[i] = dxv[i] * scale_inv[i]
            sn += ss[i] * ss[i]
        step_norm = math.sqrt(sn)
        E = _exp_s(dxv[3], dxv[4], dxv[5])
        for i in range(3):
            for j in range(3):
                R_try[i, j] = R[i, 0] * E[0, j] + R[i, 1] * E[1, j] + R[i, 2] * E[2, j]
    out_p[:] = p
    out_R[:, :] = R
    out_J[:, :] = Jb[cur]
    return (1 if converged else 0), n_eval, cost


def _jacobi_eigh(A, lam, Q, W):
    """Eigen-decomposition of the symmetric 6 x 6 ``A`` by cyclic Jacobi rotations (Golub & Van
    Loan 2013, 8.5; Rutishauser's updates as Numerical Recipes' ``jacobi``), for the kernel:
    ``lam`` the eigenvalues, ``Q`` the eigenvectors as columns (A = Q diag(lam) Q^T), ``W`` a
    work copy.  Sweeps until the off-diagonal part is zero to rounding (at most 50)."""
    n = 6
    for i in range(n):
        for j in range(n):
            W[i, j] = A[i, j]
            Q[i, j] = 1.0 if i == j else 0.0
    for _ in range(50):
        off = 0.0
        diag = 0.0
        for i in range(n):
            diag += W[i, i] * W[i, i]
            for j in range(i + 1, n):
                off += W[i, j] * W[i, j]
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = W[p, q]
                if apq == 0.0:
                    continue
                theta = (W[q, q] - W[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # W <- J^T W J with J the rotation in the (p, q) plane
                    wkp, wkq = W[k, p], W[k, q]
                    W[k, p] = c * wkp - s * wkq
                    W[k, q] = s * wkp + c * wkq
                for k in range(n):
                    wpk, wqk = W[p, k], W[q, k]
                    W[p, k] = c * wpk - s * wqk
                    W[q, k] = s * wpk + c * wqk
                W[p, q] = 0.0
                W[q, p] = 0.0
                for k in range(n):
                    qkp, qkq = Q[k, p], Q[k, q]
                    Q[k, p] = c * qkp - s * qkq
                    Q[k, q] = s * qkp + c * qkq
    for i in range(n):
        lam[i] = W[i, i]


def _rho1(loss_code, f, C2):
    """rho'(z) at z = (f / C)^2 (``_loss_rho``)."""
    z = f * f / C2
    if loss_code == 0:
        return 1.0
    if loss_code == 1:
        return 1.0 / math.sqrt(1.0 + z)
    if loss_code == 2:
        return 1.0 if z <= 1.0 else 1.0 / math.sqrt(z)
    if loss_code == 3:
        return 1.0 / (1.0 + z)
    return 1.0 / (1.0 + z * z)


def _js(loss_code, f, C2):
    """max(rho' + 2 rho'' f^2 / C^2, eps): the Gauss-Newton weight of a residual (``solve_pose``)."""
    z = f * f / C2
    if loss_code == 0:
        r1, r2 = 1.0, 0.0
    elif loss_code == 1:
        t = 1.0 + z
        sq = math.sqrt(t)
        r1, r2 = 1.0 / sq, -0.5 / (t * sq)
    elif loss_code == 2:
        if z <= 1.0:
            r1, r2 = 1.0, 0.0
        else:
            sq = math.sqrt(z)
            r1, r2 = 1.0 / sq, -0.5 / (sq * sq * sq)
    elif loss_code == 3:
        t = 1.0 + z
        r1, r2 = 1.0 / t, -1.0 / (t * t)
    else:
        t = 1.0 + z * z
        r1, r2 = 1.0 / t, -2.0 * z / (t * t)
    return max(r1 + (2.0 / C2) * r2 * f * f, _EPS)


def _exp_s(x, y, z):
    """``_exp`` from three scalars."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-16:
        s, c = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        a = math.sqrt(a2)
        s, c = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    E = np.empty((3, 3))
    E[0, 0], E[0, 1], E[0, 2] = 1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y
    E[1, 0], E[1, 1], E[1, 2] = c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x
    E[2, 0], E[2, 1], E[2, 2] = c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)
    return E

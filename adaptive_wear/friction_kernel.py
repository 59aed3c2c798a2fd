"""Compiled friction of held contact pressures: the model of ``CycleSolver._friction_start``.

``friction(x, n, pa, rot, org, rot0, org0, mu, eps_mm, gen, k)`` writes into ``gen`` (6,)
the regularised Coulomb friction force and moment (about the femoral origin) on the femur
at pose (rot, org), slipping from (rot0, org0), of nodes at x (m, 3) with normals n (m, 3)
carrying pressure x area pa (m,) N, and into ``k`` (6, 6) its derivative with respect to a
rigid motion of the femur (translation, rotation about the origin), tibial frame: the sums
of ``simulator._friction_slips`` and ``simulator._friction_stiffness`` plus the moment's
lever term [F]x, node by node in one loop. The numpy form (``CycleSolver._friction``'s
reference path) cost about 1 ms a call at 400 nodes in contact, nearly all of it numpy's
per-call overhead; this is the same arithmetic (sums in another order: rounding).
Compiled with ``contact_kernel``'s settings (cached on disk; plain Python without numba).
"""

from __future__ import annotations

import math

import numpy as np

from adaptive_wear.contact_kernel import _njit, _pose, _project
from adaptive_wear.solver_kernel import SOLVED, _applied, _free_solve


@_njit
def friction(x, n, pa, rot, org, rot0, org0, mu, eps_mm, gen, k):  # pragma: no cover - compiled
    # the turn from this pose back to the previous one, A = R0 R^T
    a = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            a[i, j] = rot0[i, 0] * rot[j, 0] + rot0[i, 1] * rot[j, 1] + rot0[i, 2] * rot[j, 2]
    for i in range(6):
        gen[i] = 0.0
        for j in range(6):
            k[i, j] = 0.0
    r = np.empty(3)
    rp = np.empty(3)
    v = np.empty(3)
    u = np.empty(3)
    d = np.empty((3, 3))
    p = np.empty((3, 3))
    for m in range(x.shape[0]):
        for i in range(3):
            r[i] = x[m, i] - org[i]
        for i in range(3):
            rp[i] = a[i, 0] * r[0] + a[i, 1] * r[1] + a[i, 2] * r[2]
        for i in range(3):
            v[i] = x[m, i] - (rp[i] + org0[i])
        vn = v[0] * n[m, 0] + v[1] * n[m, 1] + v[2] * n[m, 2]
        for i in range(3):
            v[i] -= vn * n[m, i]
        size = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + eps_mm * eps_mm)
        c = -mu * pa[m] / size
        lx, ly, lz = c * v[0], c * v[1], c * v[2]
        gen[0] += lx
        gen[1] += ly
        gen[2] += lz
        gen[3] += r[1] * lz - r[2] * ly
        gen[4] += r[2] * lx - r[0] * lz
        gen[5] += r[0] * ly - r[1] * lx
        # c D, D = I - n n^T - u u^T with u = v / size (the same quotients, three of them)
        for i in range(3):
            u[i] = v[i] / size
        for i in range(3):
            for j in range(3):
                eye = 1.0 if i == j else 0.0
                d[i, j] = c * (eye - n[m, i] * n[m, j] - u[i] * u[j])
        # [r]x c D
        for j in range(3):
            p[0, j] = r[1] * d[2, j] - r[2] * d[1, j]
            p[1, j] = r[2] * d[0, j] - r[0] * d[2, j]
            p[2, j] = r[0] * d[1, j] - r[1] * d[0, j]
        # [c D; [r]x c D] [I, -[r']x]: a row w times [r']x is (w1 r'2 - w2 r'1,
        # w2 r'0 - w0 r'2, w0 r'1 - w1 r'0)
        for i in range(3):
            for j in range(3):
                k[i, j] += d[i, j]
                k[3 + i, j] += p[i, j]
            w0, w1, w2 = d[i, 0], d[i, 1], d[i, 2]
            k[i, 3] -= w1 * rp[2] - w2 * rp[1]
            k[i, 4] -= w2 * rp[0] - w0 * rp[2]
            k[i, 5] -= w0 * rp[1] - w1 * rp[0]
            w0, w1, w2 = p[i, 0], p[i, 1], p[i, 2]
            k[3 + i, 3] -= w1 * rp[2] - w2 * rp[1]
            k[3 + i, 4] -= w2 * rp[0] - w0 * rp[2]
            k[3 + i, 5] -= w0 * rp[1] - w1 * rp[0]
    # the columns times A (the slip of the point now at x is turned back by A)
    t = np.empty(3)
    for i in range(6):
        for blk in range(0, 6, 3):
            for j in range(3):
                t[j] = k[i, blk] * a[0, j] + k[i, blk + 1] * a[1, j] + k[i, blk + 2] * a[2, j]
            for j in range(3):
                k[i, blk + j] = t[j]
    # the moment is about the femoral origin: translating it moves every lever ([F]x)
    k[3, 1] -= gen[2]
    k[3, 2] += gen[1]
    k[4, 0] += gen[2]
    k[4, 2] -= gen[0]
    k[5, 0] -= gen[1]
    k[5, 1] += gen[0]


@_njit
def force(x, n, pa, rot, org, rot0, org0, mu, eps_mm, gen):  # pragma: no cover - compiled
    """:func:`friction`'s ``gen`` alone (no stiffness): the same operations in the same
    order, so the same values bit for bit, at about a quarter of the work per node (the
    line search of :func:`start` needs the stiffness only where it accepts a step)."""
    a = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            a[i, j] = rot0[i, 0] * rot[j, 0] + rot0[i, 1] * rot[j, 1] + rot0[i, 2] * rot[j, 2]
    for i in range(6):
        gen[i] = 0.0
    r = np.empty(3)
    rp = np.empty(3)
    v = np.empty(3)
    for m in range(x.shape[0]):
        for i in range(3):
            r[i] = x[m, i] - org[i]
        for i in range(3):
            rp[i] = a[i, 0] * r[0] + a[i, 1] * r[1] + a[i, 2] * r[2]
        for i in range(3):
            v[i] = x[m, i] - (rp[i] + org0[i])
        vn = v[0] * n[m, 0] + v[1] * n[m, 1] + v[2] * n[m, 2]
        for i in range(3):
            v[i] -= vn * n[m, i]
        size = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + eps_mm * eps_mm)
        c = -mu * pa[m] / size
        lx, ly, lz = c * v[0], c * v[1], c * v[2]
        gen[0] += lx
        gen[1] += ly
        gen[2] += lz
        gen[3] += r[1] * lz - r[2] * ly
        gen[4] += r[2] * lx - r[0] * lz
        gen[5] += r[0] * ly - r[1] * lx


@_njit
def _solve_small(h, g, out):  # pragma: no cover - compiled
    """out = -h^-1 g for a small (k, k) h (``solver_kernel._free_solve`` over all of its
    rows); False when h is singular or not finite, or the solution is not (then out is
    undefined)."""
    if _free_solve(h, g, np.arange(h.shape[0]), out) != SOLVED:
        return False
    for j in range(len(out)):
        if not math.isfinite(out[j]):
            return False
    return True


@_njit
def _model(qf, q, free, x, n, pa, origin, ms, rot0, org0, mu, eps, bf, kff, g0f, q1f, g, h, full):
    # pragma: no cover - compiled
    """The model's residual g (k,) and, when ``full``, stiffness h (k, k) over the free
    coordinates at qf (g is the same either way)."""
    for i in range(free.shape[0]):
        q[free[i]] = qf[i]
    rot, org, basis = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    _pose(q, origin, ms, rot, org, basis)
    gen, k = np.empty(6), np.empty((6, 6))
    m = free.shape[0]
    if not full:
        force(x, n, pa, rot, org, rot0, org0, mu, eps, gen)
        for i in range(m):
            s = g0f[i]
            for j in range(m):
                s += kff[i, j] * (qf[j] - q1f[j])
            for l in range(6):
                s += bf[l, i] * gen[l]
            g[i] = s
        return
    friction(x, n, pa, rot, org, rot0, org0, mu, eps, gen, k)
    kb = np.empty((6, m))
    for i in range(6):
        for j in range(m):
            s = 0.0
            for l in range(6):
                s += k[i, l] * bf[l, j]
            kb[i, j] = s
    for i in range(m):
        s = g0f[i]
        for j in range(m):
            s += kff[i, j] * (qf[j] - q1f[j])
        for l in range(6):
            s += bf[l, i] * gen[l]
        g[i] = s
        for j in range(m):
            s = kff[i, j]
            for l in range(6):
                s += bf[l, i] * kb[l, j]
            h[i, j] = s


@_njit
def start(
    qf,
    q,
    free,
    x,
    n,
    pa,
    origin,
    ms,
    rot0,
    org0,
    mu,
    eps,
    bf,
    kff,
    g0f,
    q1f,
    limit,
    scale,
    tol,
    iterations,
):  # pragma: no cover - compiled
    """Newton's method with backtracking on the model (``CycleSolver._friction_start``'s
    loop): qf (k,) in place from the start; the residual's largest scaled entry below
    ``tol`` (N) ends it. Returns False when a Newton step was not finite."""
    m = free.shape[0]
    g, h = np.empty(m), np.empty((m, m))
    g_try, h_try = np.empty(m), np.empty((m, m))
    dq, trial = np.empty(m), np.empty(m)
    _model(qf, q, free, x, n, pa, origin, ms, rot0, org0, mu, eps, bf, kff, g0f, q1f, g, h, True)
    have_h = True  # h is the stiffness at qf (the line search forms only residuals)
    f = 0.0
    for i in range(m):
        f += (g[i] * scale[i]) ** 2
    for _ in range(iterations):
        worst = 0.0
        for i in range(m):
            worst = max(worst, abs(g[i]) * scale[i])
        if worst < tol:
            break
        if not have_h:
            # the accepted trial's stiffness (its residual again, the same values)
            _model(
                qf,
                q,
                free,
                x,
                n,
                pa,
                origin,
                ms,
                rot0,
                org0,
                mu,
                eps,
                bf,
                kff,
                g0f,
                q1f,
                g,
                h,
                True,
            )
            have_h = True
        if not _solve_small(h, g, dq):
            return False
        ratio = 0.0
        for i in range(m):
            ratio = max(ratio, abs(dq[i]) / limit[i])
        if ratio > 1.0:
            for i in range(m):
                dq[i] /= ratio
        alpha = 1.0
        accepted = False
        f_try = f
        for _ls in range(8):
            for i in range(m):
                trial[i] = qf[i] + alpha * dq[i]
            _model(
                trial,
                q,
                free,
                x,
                n,
                pa,
                origin,
                ms,
                rot0,
                org0,
                mu,
                eps,
                bf,
                kff,
                g0f,
                q1f,
                g_try,
                h_try,
                False,
            )
            f_try = 0.0
            for i in range(m):
                f_try += (g_try[i] * scale[i]) ** 2
            if f_try < f:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            break
        for i in range(m):
            qf[i] = trial[i]
            g[i] = g_try[i]
        have_h = False
        f = f_try
    return True


@_njit
def start_step(
    out,
    guess,
    q1,
    q_from1,
    q_from,
    k1,
    free,
    x,
    n,
    pa,
    pa_new,
    origin,
    ms,
    mu,
    eps0,
    eps,
    dg,
    dg_mode,
    par,
    loads_now,
    loads_before,
    limit,
    scale,
    tol,
    iterations,
):  # pragma: no cover - compiled
    """``CycleSolver._friction_start`` after its checks, in one call: the model about the
    last accepted solve (pose q1 (6,), its friction slipping from q_from1 (6,), its full
    stiffness k1 (6, 6), its contact x, n (m, 3), pa (m,) N) for a step slipping from
    q_from (6,), pressures pa_new (m,) N (pa, or pa scaled by the load ratio), friction
    regularisations eps0 (the last solve's) and eps mm, the applied loads' change dg (6,)
    between the two steps at q1 (zeros for the same step; with ``dg_mode`` 1 it is formed
    here, ``solver_kernel._applied`` at q1 of the loads_now minus of the loads_before
    (3,), par its parameters: the setups without ligaments), then :func:`start` from
    ``guess`` (6,). out (6,): guess with its free coordinates refined. Returns False when
    a Newton step was not finite (out is then undefined).

    The products the numpy form takes from BLAS (B^T K B, K d) are sequential sums here,
    so the start differs from it in the last bits (the equilibrium solved from it is the
    same to the solver's tolerance)."""
    if dg_mode == 1:
        ag, ak = np.empty(6), np.empty((6, 6))
        _applied(q1, par, loads_now[0], loads_now[1], loads_now[2], ag, ak)
        ga = ag.copy()
        _applied(q1, par, loads_before[0], loads_before[1], loads_before[2], ag, ak)
        for i in range(6):
            dg[i] = ga[i] - ag[i]
    rot1, org1, b = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    _pose(q1, origin, ms, rot1, org1, b)
    rot01, org01, scratch = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    _pose(q_from1, origin, ms, rot01, org01, scratch)
    old, k_old = np.empty(6), np.empty((6, 6))
    friction(x, n, pa, rot1, org1, rot01, org01, mu, eps0, old, k_old)
    rot0, org0 = np.empty((3, 3)), np.empty(3)
    _pose(q_from, origin, ms, rot0, org0, scratch)
    # k_n = K1 - B^T K_friction B: the last solve's stiffness without its friction part
    b_old, bkb = np.empty(6), np.empty((6, 6))
    _project(b, old, k_old, b_old, bkb)
    m = free.shape[0]
    is_free = np.zeros(6, dtype=np.bool_)
    for i in range(m):
        is_free[free[i]] = True
    # g0 = k_n (guess - q1, free entries 0) - B^T F1 + dg
    g0 = np.empty(6)
    for i in range(6):
        acc = 0.0
        for j in range(6):
            if not is_free[j]:
                acc += (k1[i, j] - bkb[i, j]) * (guess[j] - q1[j])
        g0[i] = acc - b_old[i] + dg[i]
    kff, bf = np.empty((m, m)), np.empty((6, m))
    g0f, q1f, qf = np.empty(m), np.empty(m), np.empty(m)
    for i in range(m):
        fi = free[i]
        g0f[i] = g0[fi]
        q1f[i] = q1[fi]
        qf[i] = guess[fi]
        for j in range(m):
            kff[i, j] = k1[fi, free[j]] - bkb[fi, free[j]]
    for a in range(6):
        for j in range(m):
            bf[a, j] = b[a, free[j]]
    q = guess.copy()
    ok = start(
        qf,
        q,
        free,
        x,
        n,
        pa_new,
        origin,
        ms,
        rot0,
        org0,
        mu,
        eps,
        bf,
        kff,
        g0f,
        q1f,
        limit,
        scale,
        tol,
        iterations,
    )
    for i in range(6):
        out[i] = guess[i]
    for i in range(m):
        out[free[i]] = qf[i]
    return ok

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
    # per node in scalars (the 3 x 3 blocks as locals, not small arrays: LLVM keeps them
    # in registers), the operations and their order as in the loops they unroll
    a00, a01, a02 = a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
    o0, o1, o2 = org[0], org[1], org[2]
    b0, b1, b2 = org0[0], org0[1], org0[2]  # the previous origin
    # the 6 + 36 running sums in locals (registers), each formed as before: 0.0, then one
    # term per node in node order (k's entries as array stores cost a load and a store a
    # term: about half of the loop's time)
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    k00 = k01 = k02 = k03 = k04 = k05 = 0.0
    k10 = k11 = k12 = k13 = k14 = k15 = 0.0
    k20 = k21 = k22 = k23 = k24 = k25 = 0.0
    k30 = k31 = k32 = k33 = k34 = k35 = 0.0
    k40 = k41 = k42 = k43 = k44 = k45 = 0.0
    k50 = k51 = k52 = k53 = k54 = k55 = 0.0
    for m in range(x.shape[0]):
        x0, x1, x2 = x[m, 0], x[m, 1], x[m, 2]
        n0, n1, n2 = n[m, 0], n[m, 1], n[m, 2]
        r0, r1, r2 = x0 - o0, x1 - o1, x2 - o2
        rp0 = a00 * r0 + a01 * r1 + a02 * r2
        rp1 = a10 * r0 + a11 * r1 + a12 * r2
        rp2 = a20 * r0 + a21 * r1 + a22 * r2
        v0 = x0 - (rp0 + b0)
        v1 = x1 - (rp1 + b1)
        v2 = x2 - (rp2 + b2)
        vn = v0 * n0 + v1 * n1 + v2 * n2
        v0 -= vn * n0
        v1 -= vn * n1
        v2 -= vn * n2
        size = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + eps_mm * eps_mm)
        c = -mu * pa[m] / size
        lx, ly, lz = c * v0, c * v1, c * v2
        g0 += lx
        g1 += ly
        g2 += lz
        g3 += r1 * lz - r2 * ly
        g4 += r2 * lx - r0 * lz
        g5 += r0 * ly - r1 * lx
        # c D, D = I - n n^T - u u^T with u = v / size (the same quotients, three of them)
        u0, u1, u2 = v0 / size, v1 / size, v2 / size
        # then [r]x c D, and [c D; [r]x c D] [I, -[r']x]: a row w times [r']x is
        # (w1 r'2 - w2 r'1, w2 r'0 - w0 r'2, w0 r'1 - w1 r'0)
        d00 = c * (1.0 - n0 * n0 - u0 * u0)
        d01 = c * (0.0 - n0 * n1 - u0 * u1)
        d02 = c * (0.0 - n0 * n2 - u0 * u2)
        d10 = c * (0.0 - n1 * n0 - u1 * u0)
        d11 = c * (1.0 - n1 * n1 - u1 * u1)
        d12 = c * (0.0 - n1 * n2 - u1 * u2)
        d20 = c * (0.0 - n2 * n0 - u2 * u0)
        d21 = c * (0.0 - n2 * n1 - u2 * u1)
        d22 = c * (1.0 - n2 * n2 - u2 * u2)
        p00 = r1 * d20 - r2 * d10
        p10 = r2 * d00 - r0 * d20
        p20 = r0 * d10 - r1 * d00
        p01 = r1 * d21 - r2 * d11
        p11 = r2 * d01 - r0 * d21
        p21 = r0 * d11 - r1 * d01
        p02 = r1 * d22 - r2 * d12
        p12 = r2 * d02 - r0 * d22
        p22 = r0 * d12 - r1 * d02
        k00 += d00
        k30 += p00
        k01 += d01
        k31 += p01
        k02 += d02
        k32 += p02
        k03 -= d01 * rp2 - d02 * rp1
        k04 -= d02 * rp0 - d00 * rp2
        k05 -= d00 * rp1 - d01 * rp0
        k33 -= p01 * rp2 - p02 * rp1
        k34 -= p02 * rp0 - p00 * rp2
        k35 -= p00 * rp1 - p01 * rp0
        k10 += d10
        k40 += p10
        k11 += d11
        k41 += p11
        k12 += d12
        k42 += p12
        k13 -= d11 * rp2 - d12 * rp1
        k14 -= d12 * rp0 - d10 * rp2
        k15 -= d10 * rp1 - d11 * rp0
        k43 -= p11 * rp2 - p12 * rp1
        k44 -= p12 * rp0 - p10 * rp2
        k45 -= p10 * rp1 - p11 * rp0
        k20 += d20
        k50 += p20
        k21 += d21
        k51 += p21
        k22 += d22
        k52 += p22
        k23 -= d21 * rp2 - d22 * rp1
        k24 -= d22 * rp0 - d20 * rp2
        k25 -= d20 * rp1 - d21 * rp0
        k53 -= p21 * rp2 - p22 * rp1
        k54 -= p22 * rp0 - p20 * rp2
        k55 -= p20 * rp1 - p21 * rp0
    gen[0] = g0
    gen[1] = g1
    gen[2] = g2
    gen[3] = g3
    gen[4] = g4
    gen[5] = g5
    k[0, 0] = k00
    k[0, 1] = k01
    k[0, 2] = k02
    k[0, 3] = k03
    k[0, 4] = k04
    k[0, 5] = k05
    k[1, 0] = k10
    k[1, 1] = k11
    k[1, 2] = k12
    k[1, 3] = k13
    k[1, 4] = k14
    k[1, 5] = k15
    k[2, 0] = k20
    k[2, 1] = k21
    k[2, 2] = k22
    k[2, 3] = k23
    k[2, 4] = k24
    k[2, 5] = k25
    k[3, 0] = k30
    k[3, 1] = k31
    k[3, 2] = k32
    k[3, 3] = k33
    k[3, 4] = k34
    k[3, 5] = k35
    k[4, 0] = k40
    k[4, 1] = k41
    k[4, 2] = k42
    k[4, 3] = k43
    k[4, 4] = k44
    k[4, 5] = k45
    k[5, 0] = k50
    k[5, 1] = k51
    k[5, 2] = k52
    k[5, 3] = k53
    k[5, 4] = k54
    k[5, 5] = k55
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
    a00, a01, a02 = a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
    o0, o1, o2 = org[0], org[1], org[2]
    b0, b1, b2 = org0[0], org0[1], org0[2]
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0  # the running sums in registers, as in friction
    for m in range(x.shape[0]):
        x0, x1, x2 = x[m, 0], x[m, 1], x[m, 2]
        n0, n1, n2 = n[m, 0], n[m, 1], n[m, 2]
        r0, r1, r2 = x0 - o0, x1 - o1, x2 - o2
        rp0 = a00 * r0 + a01 * r1 + a02 * r2
        rp1 = a10 * r0 + a11 * r1 + a12 * r2
        rp2 = a20 * r0 + a21 * r1 + a22 * r2
        v0 = x0 - (rp0 + b0)
        v1 = x1 - (rp1 + b1)
        v2 = x2 - (rp2 + b2)
        vn = v0 * n0 + v1 * n1 + v2 * n2
        v0 -= vn * n0
        v1 -= vn * n1
        v2 -= vn * n2
        size = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + eps_mm * eps_mm)
        c = -mu * pa[m] / size
        lx, ly, lz = c * v0, c * v1, c * v2
        g0 += lx
        g1 += ly
        g2 += lz
        g3 += r1 * lz - r2 * ly
        g4 += r2 * lx - r0 * lz
        g5 += r0 * ly - r1 * lx
    gen[0] = g0
    gen[1] = g1
    gen[2] = g2
    gen[3] = g3
    gen[4] = g4
    gen[5] = g5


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

"""Compiled start of a force-control step from a model of its contact (issue 15).

``CycleSolver._contact_start`` evaluates the contact once at the step's start (the
linearised and friction start) over the band of the step before, and keeps of it each band
node's depth d_s (mm) and the femoral surface normal nu (tibial frame) below it. The model
holds the depths linear in the femur's rigid motion from that start,
d = d_s + J (du, dw) with J = [nu, (c - o) x nu] / (-nu . n) (``Foundation.state``'s jac,
c = x - d_s n), and keeps everything else exact: the pressure law node by node (so nodes
enter and leave contact as the pose moves), the regularised friction of the model's
pressures slipping from the previous pose (``friction_kernel.friction``), the motion basis
and its curvature, the applied loads (``solver_kernel._finish_applied``). At the start the
model's residual is the evaluation's. Its equilibrium, found by Newton's method with
backtracking and the solver's step limits, is the start of the step's Newton solve.

Why: the smooth predictors (linearised, friction start, extrapolations) miss by the
contact set's change over a step, which shows as kinks on the scale of a node and costs a
Newton iteration or two in force control, where AP and IE are soft (docs/speed.md,
sessions 5-8). The model follows those kinks to first order in the geometry.

The femoral normals are read from the contact kernel's scratch right after its
evaluation (:func:`kernel_normals`: the last Newton pass's field gradient, femoral frame);
tests/test_contact_model.py checks them against ``Foundation.penetration``'s.
"""

from __future__ import annotations

import math

import numpy as np

from adaptive_wear.contact_kernel import _njit, _pose
from adaptive_wear.friction_kernel import _solve_small, friction
from adaptive_wear.solver_kernel import _finish_applied


def kernel_normals(foundation, rotation: np.ndarray, k: int) -> np.ndarray | None:
    """(k, 3) femoral surface normals (tibial frame) at the k band nodes of the contact
    kernel's last evaluation on ``foundation`` at ``rotation`` (its scratch: the last
    Newton pass's gradient of the gap, femoral frame), or None when the scratch is not
    there. Call it right after ``contact_kernel.loads``; NaN rows where the kernel had
    none (off the field, edge walls)."""
    work = getattr(foundation, "_kernel_work", None)
    if work is None or work[0] != k:
        return None
    grad = work[1][1][3:6]  # (3, k), femoral frame
    return (rotation @ grad).T


@_njit
def jacobian(pos, nrm, depth, nu, org, jac):  # pragma: no cover - compiled
    """jac (k, 6) out: d(depth)/d(rigid motion of the femur) of each node, as
    ``Foundation.state``'s (the contact point c = x - d n, lever c - org); zero where the
    normal is not finite (the model then holds that node's depth)."""
    for i in range(pos.shape[0]):
        v0, v1, v2 = nu[i, 0], nu[i, 1], nu[i, 2]
        if not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2)):
            for j in range(6):
                jac[i, j] = 0.0
            continue
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        nn = v0 * n0 + v1 * n1 + v2 * n2
        if not nn < -0.2:
            nn = -1.0
        d = depth[i]
        c0 = pos[i, 0] - d * n0 - org[0]
        c1 = pos[i, 1] - d * n1 - org[1]
        c2 = pos[i, 2] - d * n2 - org[2]
        s = -1.0 / nn
        jac[i, 0] = v0 * s
        jac[i, 1] = v1 * s
        jac[i, 2] = v2 * s
        jac[i, 3] = (c1 * v2 - c2 * v1) * s
        jac[i, 4] = (c2 * v0 - c0 * v2) * s
        jac[i, 5] = (c0 * v1 - c1 * v0) * s


@_njit
def _residual(
    q, free, pos, nrm, area, thick, depth, jac, modulus, log_law, rot_s, org_s, rot0, org0,
    origin, ms, mu, eps, par, loads, xs, ns, pas, g, h,
):  # fmt: skip  # pragma: no cover - compiled
    """The model's residual g (m,) and stiffness h (m, m) over the free coordinates at q."""
    rot, org, b = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    _pose(q, origin, ms, rot, org, b)
    du0, du1, du2 = org[0] - org_s[0], org[1] - org_s[1], org[2] - org_s[2]
    a = rot @ rot_s.T  # the turn since the start: its small-angle rotation vector
    dw0 = 0.5 * (a[2, 1] - a[1, 2])
    dw1 = 0.5 * (a[0, 2] - a[2, 0])
    dw2 = 0.5 * (a[1, 0] - a[0, 1])
    t = rot0 @ rot.T  # A = R0 R^T: the friction's slip back to the previous pose
    gen, kc = np.zeros(6), np.zeros((6, 6))
    s0 = 0.9  # foundation.LOG_LAW_LINEAR_FROM
    m = 0
    for i in range(pos.shape[0]):
        d = depth[i] + (
            jac[i, 0] * du0 + jac[i, 1] * du1 + jac[i, 2] * du2
            + jac[i, 3] * dw0 + jac[i, 4] * dw1 + jac[i, 5] * dw2
        )  # fmt: skip
        if not d > 0.0:
            continue
        hh = thick[i]
        if log_law:
            s = d / hh
            sm = min(s, s0)
            p_in = -modulus * math.log1p(-sm)
            dp = modulus / (hh * (1.0 - sm))
            p = p_in if s < s0 else p_in + dp * (d - s0 * hh)
        else:
            p = modulus * d / hh
            dp = modulus / hh
        pa, dpa = p * area[i], dp * area[i]
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        r0, r1, r2 = x0 - org[0], x1 - org[1], x2 - org[2]
        # the normal load and its moment (the friction's below, with the pressures held)
        gen[0] += pa * n0
        gen[1] += pa * n1
        gen[2] += pa * n2
        gen[3] += pa * (r1 * n2 - r2 * n1)
        gen[4] += pa * (r2 * n0 - r0 * n2)
        gen[5] += pa * (r0 * n1 - r1 * n0)
        # the load's direction n - mu s_hat changes in size with the pressure: dpa terms
        v0 = x0 - (t[0, 0] * r0 + t[0, 1] * r1 + t[0, 2] * r2 + org0[0])
        v1 = x1 - (t[1, 0] * r0 + t[1, 1] * r1 + t[1, 2] * r2 + org0[1])
        v2 = x2 - (t[2, 0] * r0 + t[2, 1] * r1 + t[2, 2] * r2 + org0[2])
        vn = v0 * n0 + v1 * n1 + v2 * n2
        v0, v1, v2 = v0 - vn * n0, v1 - vn * n1, v2 - vn * n2
        size = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + eps * eps)
        w0 = dpa * (n0 - mu * v0 / size)
        w1 = dpa * (n1 - mu * v1 / size)
        w2 = dpa * (n2 - mu * v2 / size)
        m0, m1, m2 = r1 * w2 - r2 * w1, r2 * w0 - r0 * w2, r0 * w1 - r1 * w0
        for j in range(6):
            jj = jac[i, j]
            kc[0, j] += w0 * jj
            kc[1, j] += w1 * jj
            kc[2, j] += w2 * jj
            kc[3, j] += m0 * jj
            kc[4, j] += m1 * jj
            kc[5, j] += m2 * jj
        for c in range(3):
            xs[m, c] = pos[i, c]
            ns[m, c] = nrm[i, c]
        pas[m] = pa
        m += 1
    # the moment arm shortens as the origin translates: d(M)/d(du) = [F]x (normal part;
    # friction() adds its own)
    kc[3, 1] -= gen[2]
    kc[3, 2] += gen[1]
    kc[4, 0] += gen[2]
    kc[4, 2] -= gen[0]
    kc[5, 0] -= gen[1]
    kc[5, 1] += gen[0]
    gf, kf = np.empty(6), np.empty((6, 6))
    friction(xs[:m], ns[:m], pas[:m], rot, org, rot0, org0, mu, eps, gf, kf)
    for i in range(6):
        gen[i] += gf[i]
        for j in range(6):
            kc[i, j] += kf[i, j]
    ag, ak, g6, k6 = np.empty(6), np.empty((6, 6)), np.empty(6), np.empty((6, 6))
    _finish_applied(b, gen, kc, q, par, loads[0], loads[1], loads[2], ag, ak, g6, k6)
    for i in range(free.shape[0]):
        g[i] = g6[free[i]]
        for j in range(free.shape[0]):
            h[i, j] = k6[free[i], free[j]]
    return m


@_njit
def solve(
    q, free, pos, nrm, area, thick, depth, jac, modulus, log_law, rot_s, org_s, rot0, org0,
    origin, ms, mu, eps, par, loads, limit, scale, tol, iterations,
):  # fmt: skip  # pragma: no cover - compiled
    """The model's equilibrium from q (6,), in place (its free coordinates): Newton's
    method, the steps cut to ``limit`` (m,), backtracking by halves on the scaled
    residual's norm, until its largest scaled entry is below ``tol`` (N) or after
    ``iterations``. Returns 0 when converged, 1 when not (q is then the best iterate),
    2 when a step was not finite (q is then undefined)."""
    k = pos.shape[0]
    m = free.shape[0]
    xs, ns, pas = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
    g, h = np.empty(m), np.empty((m, m))
    g_try, h_try = np.empty(m), np.empty((m, m))
    dq, trial = np.empty(m), np.empty(6)
    _residual(
        q, free, pos, nrm, area, thick, depth, jac, modulus, log_law, rot_s, org_s, rot0,
        org0, origin, ms, mu, eps, par, loads, xs, ns, pas, g, h,
    )  # fmt: skip
    f = 0.0
    for i in range(m):
        f += (g[i] * scale[i]) ** 2
    for _ in range(iterations):
        worst = 0.0
        for i in range(m):
            worst = max(worst, abs(g[i]) * scale[i])
        if worst < tol:
            return 0
        if not _solve_small(h, g, dq):
            return 2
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
            for i in range(6):
                trial[i] = q[i]
            for i in range(m):
                trial[free[i]] = q[free[i]] + alpha * dq[i]
            _residual(
                trial, free, pos, nrm, area, thick, depth, jac, modulus, log_law, rot_s,
                org_s, rot0, org0, origin, ms, mu, eps, par, loads, xs, ns, pas, g_try, h_try,
            )  # fmt: skip
            f_try = 0.0
            for i in range(m):
                f_try += (g_try[i] * scale[i]) ** 2
            if f_try < f:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            return 1
        for i in range(6):
            q[i] = trial[i]
        for i in range(m):
            g[i] = g_try[i]
            for j in range(m):
                h[i, j] = h_try[i, j]
        f = f_try
    worst = 0.0
    for i in range(m):
        worst = max(worst, abs(g[i]) * scale[i])
    return 0 if worst < tol else 1

"""Compiled small-matrix work of the cycle solver (``simulator.CycleSolver``).

An evaluation of the solver's residual is one compiled contact pass
(``contact_kernel.loads``) plus a few dozen operations on 6-vectors and 6 x 6 matrices:
the projection onto the pose coordinates, the turning basis' curvature, the applied loads
and springs, the merit of the residual, and the Newton direction over the free
coordinates. In numpy each of those is a call costing a few microseconds, and together
they were about a fifth of a 10k-node cycle (issue 15, docs/speed.md). Here they are
loops over at most 36 entries, written so that every sum is formed in the order of the
numpy/Python code they replace (same values bit for bit; ``tests/test_solver_kernel.py``),
except the linear solve: LU with partial pivoting as LAPACK's ``dgesv``, whose blocked
and vectorised arithmetic rounds differently (within a few ulps times the condition
number; same tests).

Without numba (``contact_kernel.AVAILABLE`` False) the functions still run as plain
Python, but the solver then takes its numpy reference path and does not call them.
"""

from __future__ import annotations

import math

import numpy as np

from adaptive_wear.contact_kernel import _njit, _project

#: Offsets into the applied-load parameters (``applied_parameters``).
P_MS, P_OFFSET, P_FORCE, P_AP_K, P_AP_DZ, P_AP_TOE = range(6)
P_IE_K, P_IE_DZ, P_IE_TOE, P_TRAY, P_HAS_SLIP, P_SLIP = range(6, 12)
N_PARAMETERS = 12

#: Half-width of the dead-zone blend (``simulator.DEAD_ZONE_BLEND``, repeated here so that
#: the kernel needs no import of the simulator; a test checks they agree).
DEAD_ZONE_BLEND = 0.02

SOLVED, SINGULAR, NOT_FINITE = 0, 1, 2
#: False: the solver's Newton directions by numpy's LAPACK solve (as on the reference
#: path) instead of :func:`_free_solve` (comparisons, tests).
COMPILED_SOLVE = True


def applied_parameters(
    *,
    medial_sign: int,
    load_offset_ml_mm: float,
    force_control: bool,
    restraint,
    tray_offset_rad: float,
    slip_torque_Nmm: float | None,
) -> np.ndarray:
    """(N_PARAMETERS,) float64: the constants of :func:`_applied` for one solver state.

    ``restraint`` is a ``simulator.Restraint``; its IE rate per rad and the dead zone and
    toe in rad are converted here as ``simulator.CycleSolver._applied`` converts them.
    """
    r = restraint
    p = np.zeros(N_PARAMETERS)
    p[P_MS] = medial_sign
    p[P_OFFSET] = load_offset_ml_mm
    p[P_FORCE] = 1.0 if force_control else 0.0
    p[P_AP_K] = r.ap_stiffness_N_per_mm
    p[P_AP_DZ] = r.ap_dead_zone_mm
    p[P_AP_TOE] = r.ap_toe_mm
    p[P_IE_K] = r.ie_stiffness_Nmm_per_deg * 180.0 / math.pi
    p[P_IE_DZ] = math.radians(r.ie_dead_zone_deg)
    p[P_IE_TOE] = math.radians(r.ie_toe_deg)
    p[P_TRAY] = tray_offset_rad
    p[P_HAS_SLIP] = 0.0 if slip_torque_Nmm is None else 1.0
    p[P_SLIP] = 0.0 if slip_torque_Nmm is None else slip_torque_Nmm
    return p


@_njit
def _dead_zone(value, width):
    """``simulator._dead_zone``: (stretch, derivative)."""
    if width <= 0:
        return value, 1.0
    a = abs(value)
    blend = DEAD_ZONE_BLEND * width
    if a <= width - blend:
        return 0.0, 0.0
    if a >= width + blend:
        return value - math.copysign(1.0, value) * width, 1.0
    t = a - width + blend
    return math.copysign(1.0, value) * t * t / (4.0 * blend), t / (2.0 * blend)


@_njit
def _toe_linear(x, k, toe):
    """(tension, d tension / dx) of the toe-then-linear law at a stretch x beyond slack:
    0 at x <= 0, k x^2 / (2 toe) over the toe (0 < x < toe), k (x - toe / 2) beyond
    (Blankevoort et al. 1991's ligament form). The one scalar form of the law: the
    restraint springs (:func:`_spring`, k = 1: the products by 1 are exact, so the values
    are those of the stretch alone) and the virtual ligaments' bundles
    (``ligaments._loads_kernel``, k their stiffness, x their strain, toe the transition
    strain) call it; ``ligaments.blankevoort_force`` is the vectorised numpy form (equal
    bit for bit: ``tests/test_solver_compiled_steps.py``)."""
    if x <= 0.0:
        return 0.0, 0.0
    if x < toe:
        return k * x * x / (2.0 * toe), k * x / toe
    return k * (x - 0.5 * toe), k


@_njit
def _spring(value, width, toe):
    """``simulator._spring``: (stretch, derivative) of the ligament-like spring."""
    if toe <= 0:
        return _dead_zone(value, width)
    x = abs(value) - width
    if x <= 0:
        return 0.0, 0.0
    # value != 0 here (x > 0): np.sign's value; times +-1 is exact, so sign * (x x / 2t)
    # is (sign x) x / 2t
    sign = math.copysign(1.0, value)
    stretch, slope = _toe_linear(x, 1.0, toe)
    return sign * stretch, slope


@_njit
def _applied(q, par, w, ap_force, ie_torque, g, k):
    """``simulator.CycleSolver._applied`` without the ligaments, into g (6,) and k (6, 6).

    q : (6,) pose; par : :func:`applied_parameters`; w, ap_force, ie_torque : the step's
    axial force N, AP force N and IE torque N m. The same operations in the same order.
    """
    g[:] = 0.0
    k[:, :] = 0.0
    ms = par[P_MS]
    m_y = ms * par[P_OFFSET] * w
    a = ms * q[2]
    ci, si = math.cos(a), math.sin(a)
    cv, sv = math.cos(q[1]), math.sin(q[1])
    g[0] = si * cv * m_y
    g[1] = ci * m_y
    g[5] = -w
    k[0, 1] = -si * sv * m_y
    k[0, 2] = ms * cv * ci * m_y
    k[1, 2] = -ms * si * m_y
    g_ie = 0.0
    if par[P_FORCE] != 0.0:
        stretch, slope = _spring(q[4], par[P_AP_DZ], par[P_AP_TOE])
        g[4] = -ap_force - par[P_AP_K] * stretch
        k[4, 4] = -(par[P_AP_K] * slope)
        if par[P_HAS_SLIP] == 0.0:
            k_ie = par[P_IE_K]
            stretch, slope = _spring(q[2] + par[P_TRAY], par[P_IE_DZ], par[P_IE_TOE])
            g_ie = ie_torque * 1000.0 - k_ie * stretch
            k[2, 2] = -(k_ie * slope)
    if par[P_HAS_SLIP] != 0.0:
        g_ie += par[P_SLIP]
    g[2] = g_ie


@_njit
def _finish(basis, gen, kc, q, medial_sign, applied_g, applied_k, out_g, out_k):
    """out_g = B^T gen + applied_g, out_k = B^T kc B + curvature + applied_k.

    ``contact_kernel._project`` (the projection), then
    ``simulator._add_basis_curvature``'s three entries, then the applied loads: the
    sequence of ``CycleSolver._evaluate``'s kernel path, value for value.
    """
    _project(basis, gen, kc, out_g, out_k)
    a = medial_sign * q[2]
    ci, si = math.cos(a), math.sin(a)
    cv, sv = math.cos(q[1]), math.sin(q[1])
    m0, m1, m2 = gen[3], gen[4], gen[5]
    out_k[0, 1] += -ci * sv * m0 - si * sv * m1 - cv * m2
    out_k[0, 2] += medial_sign * cv * (-si * m0 + ci * m1)
    out_k[1, 2] += -medial_sign * (ci * m0 + si * m1)
    for i in range(6):
        out_g[i] += applied_g[i]
    for i in range(6):
        for j in range(6):
            out_k[i, j] += applied_k[i, j]


@_njit
def _finish_applied(basis, gen, kc, q, par, w, ap_force, ie_torque, ag, ak, out_g, out_k):
    """:func:`_applied` into (ag, ak), then :func:`_finish` with them: one call."""
    _applied(q, par, w, ap_force, ie_torque, ag, ak)
    _finish(basis, gen, kc, q, par[P_MS], ag, ak, out_g, out_k)


@_njit
def _scaled_max(residual, free, scale):
    """max_i |residual[free_i]| scale_i (NaN when any is NaN, as ndarray.max)."""
    m = abs(residual[free[0]]) * scale[0]
    for i in range(1, len(free)):
        v = abs(residual[free[i]]) * scale[i]
        if v != v:
            return v
        if v > m:
            m = v
    return m


@_njit
def _free_solve(kmat, res, free, out):
    """out = -h^-1 res[free], h = kmat[free][:, free] (k x k, k <= 6), by LU with partial
    pivoting (the largest |entry| of the column, the first of equals, as LAPACK's idamax).

    Returns SOLVED, SINGULAR (an exact zero pivot: LAPACK's info > 0, out undefined) or
    NOT_FINITE (h has a NaN or inf entry: out NaN).
    """
    n = len(free)
    a = np.empty((n, n))
    b = np.empty(n)
    for i in range(n):
        b[i] = -res[free[i]]
        for j in range(n):
            v = kmat[free[i], free[j]]
            if not math.isfinite(v):
                out[:] = np.nan
                return NOT_FINITE
            a[i, j] = v
    for c in range(n):
        p = c
        big = abs(a[c, c])
        for r in range(c + 1, n):
            v = abs(a[r, c])
            if v > big:
                big, p = v, r
        if big == 0.0:
            return SINGULAR
        if p != c:
            for j in range(n):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            b[c], b[p] = b[p], b[c]
        piv = a[c, c]
        for r in range(c + 1, n):
            f = a[r, c] / piv
            a[r, c] = f
            for j in range(c + 1, n):
                a[r, j] -= f * a[c, j]
            b[r] -= f * b[c]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= a[i, j] * out[j]
        out[i] = acc / a[i, i]
    return SOLVED


@_njit
def _newton_trial(kmat, res, q, free, limit, radius, scale, dq, q_try):
    """One Newton iteration's direction and first trial (``CycleSolver.solve_step``).

    dq (k,) = :func:`_free_solve` of kmat (6, 6), res (6,) over ``free``, shortened to at
    most ``radius`` times the step limits ``limit`` (k,); q_try (6,) = q with dq added to
    its free coordinates. Returns (status, |res| over the free coordinates scaled by
    ``scale``, max |dq| / limit): status SOLVED, SINGULAR (dq undefined: the caller takes
    the least-squares step) or NOT_FINITE (h or dq not finite). The same operations as the
    numpy lines they replace, except the norm's sum (sequential here, BLAS's ddot there).
    """
    status = _free_solve(kmat, res, free, dq)
    if status != SOLVED:
        return status, 0.0, 0.0
    n = len(free)
    for i in range(n):
        if not math.isfinite(dq[i]):
            return NOT_FINITE, 0.0, 0.0
    return _trial_from(res, q, free, limit, radius, scale, dq, q_try)


@_njit
def _trial_from(res, q, free, limit, radius, scale, dq, q_try):
    """:func:`_newton_trial` after its solve: dq (k,) given (finite), shortened in place."""
    n = len(free)
    ratio = abs(dq[0]) / (limit[0] * radius)
    for i in range(1, n):
        v = abs(dq[i]) / (limit[i] * radius)
        if v > ratio:
            ratio = v
    if ratio > 1.0:
        for i in range(n):
            dq[i] /= ratio
    acc = 0.0
    for i in range(n):
        x = res[free[i]] * scale[i]
        acc += x * x
    taken = abs(dq[0]) / limit[0]
    for i in range(1, n):
        v = abs(dq[i]) / limit[i]
        if v > taken:
            taken = v
    for i in range(6):
        q_try[i] = q[i]
    for i in range(n):
        q_try[free[i]] += dq[i]
    return SOLVED, math.sqrt(acc), taken


@_njit
def _merits(residual, free, scale):
    """(:func:`_scaled_max`, the scaled Euclidean norm) of a residual (6,) over ``free``."""
    acc = 0.0
    for i in range(len(free)):
        x = residual[free[i]] * scale[i]
        acc += x * x
    return _scaled_max(residual, free, scale), math.sqrt(acc)


@_njit
def _any_positive(values):
    """True when any entry is > 0 (``(values > 0).any()``)."""
    for i in range(len(values)):
        if values[i] > 0:
            return True
    return False


@_njit
def _gather_contact(pressure, positions, normals, areas, x, n, pa):
    """The nodes with pressure > 0 (in order) into x, n (k, 3) and pa = pressure x area
    (k,), k >= their count; returns the count (``CycleSolver._remember_contact``)."""
    m = 0
    for i in range(len(pressure)):
        p = pressure[i]
        if p > 0:
            for j in range(3):
                x[m, j] = positions[i, j]
                n[m, j] = normals[i, j]
            pa[m] = p * areas[i]
            m += 1
    return m


@_njit
def _tangent(k1, q1, target, before, free, par, loads_now, loads_before, ag, ak, rhs, step):
    """``CycleSolver._tangent_guess``'s linearised step without ligaments, in one call.

    rhs (6,) = k1 (q_target - q_before, free entries 0) + the applied loads' change at q1
    (loads_now, loads_before: (axial N, AP N, IE N m) of the two steps); step (k,) =
    :func:`_free_solve` of (k1, rhs). ag, ak: scratch of :func:`_applied`. Returns the
    solve's status (rhs is formed either way, for the least-squares fallback)."""
    _applied(q1, par, loads_now[0], loads_now[1], loads_now[2], ag, ak)
    ga = ag.copy()
    _applied(q1, par, loads_before[0], loads_before[1], loads_before[2], ag, ak)
    is_free = np.zeros(6, dtype=np.bool_)
    for i in range(len(free)):
        is_free[free[i]] = True
    for i in range(6):
        acc = 0.0
        for j in range(6):
            if not is_free[j]:
                acc += k1[i, j] * (target[j] - before[j])
        rhs[i] = acc + (ga[i] - ag[i])
    return _free_solve(k1, rhs, free, step)

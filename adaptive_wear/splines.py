"""The two cubic interpolants of the gait profiles, without importing ``scipy.interpolate``.

``scipy.interpolate``'s package import pulls in ``scipy.optimize``, ``scipy.fft`` and
``numpy.f2py`` (0.29-0.36 s of CPU time on this 2-core machine, issue 15), and every
command paid it before its first cycle for two small fits: the profiles' periodic cubic
spline (:func:`periodic_cubic`, ``CubicSpline(bc_type="periodic")``) and the built-in
profiles' PCHIP (:func:`pchip`, ``PchipInterpolator``). This module repeats scipy 1.17's
arithmetic for them, operation for operation on arrays of the same shapes (scipy's
``_cubic.py``, BSD-3-Clause, the SciPy developers), so the values are the same bits:

- the slopes of ``CubicSpline``'s periodic branch (n > 3 points), with the same banded
  solves (``scipy.linalg.solve_banded``: ``scipy.linalg`` is loaded anyway by
  ``scipy.spatial``, which every geometry build imports);
- PCHIP's derivatives (``PchipInterpolator._find_derivatives`` and ``_edge_case``);
- ``CubicHermiteSpline``'s coefficients and ``PPoly``'s evaluation (its compiled
  ``evaluate_poly1``: ``res = res + c[k] * z * 1.0``, ``z *= s``, from the highest index
  down; the interval ``x[i] <= x < x[i + 1]``, the last one closed, extrapolated from the
  end intervals; periodic extrapolation ``x0 + (x - x0) % period`` first).

``tests/test_splines.py`` compares them with scipy's classes bit for bit on random and
on the shipped profiles. Anything outside those two uses (two or three points, complex
values) goes to scipy itself.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CubicPieces", "periodic_cubic", "pchip"]


class CubicPieces:
    """Piecewise cubic ``c[0] s^3 + c[1] s^2 + c[2] s + c[3]``, ``s = x - x[i]`` on
    ``[x[i], x[i + 1])``: scipy's ``PPoly`` for a 1-D ``y`` (``c`` of shape (4, m)).

    periodic : evaluate at ``x0 + (x - x0) % (x[-1] - x0)``; else the end intervals extend.
    """

    def __init__(self, c: np.ndarray, x: np.ndarray, *, periodic: bool):
        self.c = np.ascontiguousarray(c, dtype=np.float64)
        self.x = np.ascontiguousarray(x, dtype=np.float64)
        self.periodic = periodic

    def __call__(self, xq) -> np.ndarray:
        xq = np.asarray(xq)
        shape = xq.shape
        xq = np.ascontiguousarray(xq.ravel(), dtype=np.float64)
        x = self.x
        if self.periodic:
            xq = x[0] + (xq - x[0]) % (x[-1] - x[0])
        # scipy's find_interval: x[i] <= xq < x[i + 1], xq == x[-1] in the last interval,
        # and with extrapolation the end intervals beyond the ends (the periodic map lands
        # inside [x0, x[-1]]); NaN propagates through s
        i = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, len(x) - 2)
        s = xq - x[i]
        res = np.zeros(len(xq))
        z = np.ones(len(xq))
        k = self.c.shape[0]
        for kp in range(k):
            res = res + self.c[k - kp - 1, i] * z * 1.0
            if kp < k - 1:
                z = z * s
        if self.periodic:
            # out of [x0, x[-1]] after the map (only NaN or inf inputs): scipy gives NaN
            res[~((x[0] <= xq) & (xq <= x[-1]))] = np.nan
        return res.reshape(shape)


def _check(x, y):
    """scipy's prepare_input for a 1-D real y: float64 arrays, and its refusals."""
    x = np.asarray(x).astype(np.float64)
    y = np.asarray(y).astype(np.float64, copy=False)
    if x.ndim != 1:
        raise ValueError("`x` must be 1-dimensional.")
    if x.shape[0] < 2:
        raise ValueError("`x` must contain at least 2 elements.")
    if x.shape[0] != y.shape[0]:
        raise ValueError("The length of `y` along `axis`=0 doesn't match the length of `x`")
    if not np.all(np.isfinite(x)):
        raise ValueError("`x` must contain only finite values.")
    if not np.all(np.isfinite(y)):
        raise ValueError("`y` must contain only finite values.")
    dx = np.diff(x)
    if np.any(dx <= 0):
        raise ValueError("`x` must be strictly increasing sequence.")
    return x, dx, y


def _hermite(x, dx, y, dydx) -> np.ndarray:
    """CubicHermiteSpline's coefficients (4, m) from values and slopes at the points."""
    slope = np.diff(y, axis=0) / dx
    t = (dydx[:-1] + dydx[1:] - 2 * slope) / dx
    return np.stack((t / dx, (slope - dydx[:-1]) / dx - t, dydx[:-1], y[:-1]))


def _scipy_fallback(kind: str, x, y) -> CubicPieces | None:
    """scipy's own class for the inputs this module does not repeat (1-D real y only)."""
    y = np.asarray(y)
    if y.ndim == 1 and not np.iscomplexobj(y) and len(y) > 3:
        return None
    from scipy.interpolate import CubicSpline, PchipInterpolator

    if kind == "periodic":
        return CubicSpline(x, y, bc_type="periodic")
    return PchipInterpolator(x, y)


def periodic_cubic(x, y) -> CubicPieces:
    """``scipy.interpolate.CubicSpline(x, y, bc_type="periodic")``, the same values.

    x : (n,) strictly increasing; y : (n,) with ``y[0] == y[-1]`` (within 1e-15).
    """
    fallback = _scipy_fallback("periodic", x, y)
    if fallback is not None:
        return fallback
    x, dx, y = _check(x, y)
    n = len(x)
    if not np.allclose(y[0], y[-1], rtol=1e-15, atol=1e-15):
        raise ValueError(
            "The first and last `y` point along axis 0 must be identical (within machine "
            "precision) when bc_type='periodic'."
        )
    from scipy.linalg import solve_banded

    dxr = dx
    slope = np.diff(y, axis=0) / dxr
    A = np.zeros((3, n))  # banded: upper, diagonal, lower
    b = np.empty((n,), dtype=y.dtype)
    A[1, 1:-1] = 2 * (dx[:-1] + dx[1:])
    A[0, 2:] = dx[:-1]
    A[-1, :-2] = dx[1:]
    b[1:-1] = 3 * (dxr[1:] * slope[:-1] + dxr[:-1] * slope[1:])
    # periodic: n - 1 unknowns, condensed to n - 2 (scipy's comments and reference)
    A = A[:, 0:-1]
    A[1, 0] = 2 * (dx[-1] + dx[0])
    A[0, 1] = dx[-1]
    b = b[:-1]
    a_m1_0 = dx[-2]
    a_m1_m2 = dx[-1]
    a_m1_m1 = 2 * (dx[-1] + dx[-2])
    a_m2_m1 = dx[-3]
    a_0_m1 = dx[0]
    b[0] = 3 * (dxr[0] * slope[-1] + dxr[-1] * slope[0])
    b[-1] = 3 * (dxr[-1] * slope[-2] + dxr[-2] * slope[-1])
    Ac = A[:, :-1]
    b1 = b[:-1]
    b2 = np.zeros_like(b1)
    b2[0] = -a_0_m1
    b2[-1] = -a_m2_m1
    m = b1.shape[0]
    s1 = solve_banded(
        (1, 1), Ac, b1.reshape(m, -1), overwrite_ab=False, overwrite_b=False, check_finite=False
    ).reshape(b1.shape)
    s2 = solve_banded(
        (1, 1), Ac, b2.reshape(m, -1), overwrite_ab=False, overwrite_b=False, check_finite=False
    ).reshape(b2.shape)
    s_m1 = (b[-1] - a_m1_0 * s1[0] - a_m1_m2 * s1[-1]) / (
        a_m1_m1 + a_m1_0 * s2[0] + a_m1_m2 * s2[-1]
    )
    s = np.empty((n,), dtype=y.dtype)
    s[:-2] = s1 + s_m1 * s2
    s[-2] = s_m1
    s[-1] = s[0]
    return CubicPieces(_hermite(x, dx, y, s), x, periodic=True)


def _edge_case(h0, h1, m0, m1):
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    mask = np.sign(d) != np.sign(m0)
    mask2 = (np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3.0 * np.abs(m0))
    mmm = (~mask) & mask2
    d[mask] = 0.0
    d[mmm] = 3.0 * m0[mmm]
    return d


def pchip(x, y) -> CubicPieces:
    """``scipy.interpolate.PchipInterpolator(x, y)`` (extrapolating), the same values."""
    fallback = _scipy_fallback("pchip", x, y)
    if fallback is not None:
        return fallback
    x, dx, y = _check(x, y)
    xv = x[:, None]
    yv = y[:, None]
    hk = xv[1:] - xv[:-1]
    mk = (yv[1:] - yv[:-1]) / hk
    smk = np.sign(mk)
    condition = (smk[1:] != smk[:-1]) | (mk[1:] == 0) | (mk[:-1] == 0)
    w1 = 2 * hk[1:] + hk[:-1]
    w2 = hk[1:] + 2 * hk[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        whmean = (w1 / mk[:-1] + w2 / mk[1:]) / (w1 + w2)
    dk = np.zeros_like(yv)
    dk[1:-1][condition] = 0.0
    dk[1:-1][~condition] = 1.0 / whmean[~condition]
    dk[0] = _edge_case(hk[0], hk[1], mk[0], mk[1])
    dk[-1] = _edge_case(hk[-1], hk[-2], mk[-1], mk[-2])
    return CubicPieces(_hermite(x, dx, y, dk.reshape(y.shape)), x, periodic=False)

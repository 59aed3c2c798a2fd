"""Compiled contact kernel: one evaluation of the foundation over the contact band.

The reference path (``Foundation.state`` and the numpy sums of ``CycleSolver._evaluate``)
costs about a hundred small numpy calls per evaluation, whatever the number of nodes: at
the 1-2k nodes of a contact band the time is call overhead, not arithmetic. This module
does the same arithmetic node by node in compiled loops; ``loads`` (one evaluation) runs,
in one compiled call (``_evaluate``),

``_to_femoral`` and ``_newton`` (twice)
    the two Newton iterations along each insert normal on the bilinear radius field (the
    arithmetic of ``FemoralField.evaluate`` and ``Foundation.penetration``), with numpy's
    own float64 arctan2 loop between the passes (called from compiled code through
    ``numpy_atan2``, so its bits are numpy's), and a flag for nodes whose cell touches an edge
    wall. Those few nodes are redone by ``Foundation.penetration`` (its safeguarded root
    search; compiled in ``wall_kernel``, bit-identical to the numpy reference), so they
    are identical. The band's positions and normals in
    the femoral frame and the Newton state are rows of k values (structure of arrays), and
    each pass is three loops (``_cells``, ``_gather``, ``_newton_step``) so that LLVM
    vectorises the two without gathers, four nodes an instruction, with numba's numpy
    error model (no exception branch); each node's arithmetic is unchanged.
``_contact``
    the femoral normals, pressures, the resultant force and moment on the femur
    (normal plus regularised Coulomb friction) and their 6 x 6 derivative with respect to a
    rigid motion of the femur (translation, rotation about the femoral origin), in the
    tibial frame: the sums of ``CycleSolver._evaluate`` and ``simulator._friction_stiffness``
    (with the femur's turn since the previous step) accumulated per node, in node order:
    a scalar pass per node (``_select``), then the loaded nodes' terms vectorised
    (``_terms``) and summed chunk by chunk.
``band``
    ``Foundation.candidates``: the nodes whose gap is below a margin, searched over a
    spatial index of the nodes (``band_index``: leaves and blocks with bounding balls,
    culled by bounds of the gap from a max pyramid of the radius field), so that the nodes
    visited follow the band, not the mesh (docs/speed.md, "Band search and memory").
    Opt-in (``BAND_CACHE``): answered from a super-band kept on the foundation while the
    pose stays in a window about the pose it was found at (``_BandCache``; the same bands,
    slower on the shipped cycles: docs/speed.md, "Band search from a super-band").

The results equal the reference path's to rounding (sums in another order: about 1e-13
relative; tests/test_speed.py compares both). numba is optional: without it, or with the
environment variable ``ADAPTIVE_WEAR_NUMBA=0``, ``AVAILABLE`` is False and the solver uses
the numpy reference path. Compiled code is cached on disk (``cache=True``), so a new
process loads it instead of compiling (compiling takes a few seconds once).
"""

from __future__ import annotations

import math
import os

import numpy as np

from adaptive_wear import kernel_cache, numpy_atan2

try:  # pragma: no cover - depends on the environment
    if os.environ.get("ADAPTIVE_WEAR_NUMBA", "1") == "0":
        raise ImportError("disabled by ADAPTIVE_WEAR_NUMBA=0")
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover
    numba = None
    AVAILABLE = False


def _njit(fn):
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, nogil=True)(fn)


def _njit_inline(fn):
    """``_njit``, inlined into its callers by numba (``_range_bounds``, once per ball of the
    band search: passing its arrays to a call would cost more than its arithmetic)."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, nogil=True, inline="always")(fn)


def _njit_vec(fn):
    """``_njit`` with numpy's error model: a float division by zero gives inf or NaN (IEEE)
    instead of a Python exception, so that a loop has no exception branch and LLVM can
    vectorise it. The loops it compiles divide only by values kept away from zero (or
    NaN), so their results are the same under either model."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")(fn)


def _cache_probe():  # pragma: no cover - never called: its dispatcher names the cache folder
    return 0


if numba is not None:
    # before any kernel of the package loads from numba's cache: a cached caller whose
    # callee's file changed would run the old callee (kernel_cache)
    kernel_cache.check(_njit(_cache_probe))


if numba is not None:
    from llvmlite import ir
    from numba.core import types
    from numba.core.extending import intrinsic

    @intrinsic
    def _fma(typingctx, a, b, c):
        """a * b + c rounded once (LLVM's fma: the instruction, or libm's fma without it)."""
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            f64 = ir.DoubleType()
            fn = builder.module.declare_intrinsic(
                "llvm.fma", [f64], ir.FunctionType(f64, [f64] * 3)
            )
            return builder.call(fn, args)

        return sig, codegen

else:  # pragma: no cover - the numpy reference path runs without numba

    def _fma(a, b, c):
        return a * b + c


@_njit
def _slip_map(rot, rot0, out):
    """out (3, 3) = rot @ rot0.T as numpy's product of two 3 x 3 arrays rounds it here
    (OpenBLAS's dgemm: each entry fma(a2, b2, fma(a1, b1, a0 b0)), the order of
    ``wall_kernel._rows_times``; it matched all of 20,000 random pairs of rotations, the
    plain sums 516). ``_slip_ok`` checks it against numpy once per process before
    ``loads`` uses it."""
    for i in range(3):
        for j in range(3):
            out[i, j] = _fma(
                rot[i, 2], rot0[j, 2], _fma(rot[i, 1], rot0[j, 1], rot[i, 0] * rot0[j, 0])
            )


_SLIP_OK: list = []


def _slip_ok() -> bool:
    """True when ``_slip_map`` gives numpy's ``rot @ rot0.T`` bit for bit on 800 pairs of
    random rotations and 200 of random matrices (checked once per process, 10-25 ms);
    else ``loads`` keeps numpy's product."""
    if not _SLIP_OK:
        rng = np.random.default_rng(2027)
        ok = numba is not None
        out = np.empty((3, 3))
        mats = rng.normal(size=(2000, 3, 3))
        mats[:1600] = np.linalg.qr(mats[:1600])[0]
        for n in range(0, 2000, 2):
            a, b = mats[n], mats[n + 1]
            _slip_map(a, b, out)
            ok = ok and np.array_equal(out, a @ b.T)
            if not ok:
                break
        _SLIP_OK.append(bool(ok))
    return _SLIP_OK[0]


@_njit_vec
def _cells(pose_T, state, grid, nx, nt, lay, cell, base):
    """The field cell of each Newton point p - d m (vectorised: no gathers, no branches).

    pose_T : (6, k) rows x, y, z of p and of m (femoral frame, mm and unit); state : (6, k)
    row 0 the depths d (mm), row 1 the points' angles theta (rad). Out: cell (3, k) rows
    the fractional grid coordinates fx, ft (0 off the grid) and 1.0 where the point is on
    the (padded) grid, else 0.0; base (k,) int the flat index of the cell's first corner.
    """
    x0, sx, t0, st = grid[0], grid[1], grid[2], grid[3]
    row = nt + 2 * lay
    hx = nx - 1 + lay
    ht = nt - 1 + lay
    for i in range(state.shape[1]):
        qx = pose_T[0, i] - state[0, i] * pose_T[3, i]
        fx = (qx - x0) * sx
        ft = (state[1, i] - t0) * st
        inside = (fx >= -lay) & (fx < hx) & (ft >= -lay) & (ft < ht)
        fx = fx if inside else 0.0
        ft = ft if inside else 0.0
        cell[0, i] = fx
        cell[1, i] = ft
        cell[2, i] = 1.0 if inside else 0.0
        base[i] = (math.floor(fx) + lay) * row + (math.floor(ft) + lay)


@_njit
def _gather(base, cell, flat, wall_cell, row, corners, walled):
    """corners (4, k) out: r00, r01, r10, r11 of each cell; walled (k,) or-ed with the
    edge-wall flag of the cells of points on the grid. The only gathers of a Newton pass,
    in a loop of their own (LLVM does not vectorise a loop with gathers and stores)."""
    # unsigned indices (the cells' are never negative: ``_cells``) skip numba's wraparound
    # code for negative ones, and the flag is or-ed without a branch: 9 ns a node, not 19
    r1, r2 = np.uint64(row), np.uint64(row + 1)
    for i in range(base.shape[0]):
        b = np.uint64(base[i])
        corners[0, i] = flat[b]
        corners[1, i] = flat[b + np.uint64(1)]
        corners[2, i] = flat[b + r1]
        corners[3, i] = flat[b + r2]
        walled[i] |= (cell[2, i] != 0.0) & wall_cell[b]


@_njit_vec
def _newton_step(pose_T, state, cell, corners, grid, out):
    """One Newton iteration along the normals on the bilinear radius field (vectorised).

    pose_T (6, k), state (6, k) (rows d, theta), cell (3, k), corners (4, k): see
    ``_cells`` and ``_gather``. out (6, k): rows d + g / (grad g . m) (the next depths),
    -y and -z of the next points p - d m (the arguments of the next arctan2; row 1 becomes
    the next state's angle), and grad g (3 rows) at the points p - d m of this iteration.
    The arithmetic is FemoralField.evaluate's and Foundation.penetration's, node by node.
    """
    dx, dt = grid[4], grid[5]
    for i in range(state.shape[1]):
        di = state[0, i]
        qy = pose_T[1, i] - di * pose_T[4, i]
        qz = pose_T[2, i] - di * pose_T[5, i]
        rho = math.sqrt(qy * qy + qz * qz)
        fx = cell[0, i]
        ft = cell[1, i]
        r00 = corners[0, i]
        r01 = corners[1, i]
        r10 = corners[2, i]
        r11 = corners[3, i]
        u = fx - np.floor(fx)
        w = ft - np.floor(ft)
        a = r00 + u * (r10 - r00)
        b = r01 + u * (r11 - r01)
        g = rho - (a + w * (b - a)) if cell[2, i] != 0.0 else np.nan
        drdx = ((r10 - r00) + w * ((r11 - r01) - (r10 - r00))) / dx
        coef_t = (b - a) / (dt * max(rho, 1e-9))
        # sin and cos of th = atan2(-qy, -qz) without trigonometric calls
        inv = 1.0 / max(rho, 1e-300)
        sn = -qy * inv
        cs = -qz * inv
        g0 = -drdx
        g1 = coef_t * cs - sn
        g2 = -cs - coef_t * sn
        slope = g0 * pose_T[3, i] + g1 * pose_T[4, i] + g2 * pose_T[5, i]
        slope = slope if slope < -0.2 else np.nan
        di = di + g / slope
        out[0, i] = di
        out[1, i] = -(pose_T[1, i] - di * pose_T[4, i])
        out[2, i] = -(pose_T[2, i] - di * pose_T[5, i])
        out[3, i] = g0
        out[4, i] = g1
        out[5, i] = g2


@_njit_vec
def _to_femoral(pos, nrm, rot, org, pose_T, state, walled):
    """pose_T (6, k) out: rows x, y, z of p = R^T (x - o) and of m = R^T n (pos, nrm (k, 3)
    tibial frame); state (6, k) out: row 0 the Newton start d = 0, rows 1 and 2 -y and -z
    of p (the first arctan2's arguments); walled (k,) bool out: False (the start of the
    edge-wall flags), so that the caller makes no numpy call for them."""
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    o0, o1, o2 = org[0], org[1], org[2]
    for i in range(pos.shape[0]):
        a0 = pos[i, 0] - o0
        a1 = pos[i, 1] - o1
        a2 = pos[i, 2] - o2
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        p1 = a0 * r01 + a1 * r11 + a2 * r21
        p2 = a0 * r02 + a1 * r12 + a2 * r22
        pose_T[0, i] = a0 * r00 + a1 * r10 + a2 * r20
        pose_T[1, i] = p1
        pose_T[2, i] = p2
        pose_T[3, i] = n0 * r00 + n1 * r10 + n2 * r20
        pose_T[4, i] = n0 * r01 + n1 * r11 + n2 * r21
        pose_T[5, i] = n0 * r02 + n1 * r12 + n2 * r22
        state[0, i] = 0.0
        state[1, i] = -p1
        state[2, i] = -p2
        walled[i] = False


@_njit
def _newton(pose_T, state, out, cell, base, corners, walled, flat, wall_cell, grid, nx, nt, lay):
    """One Newton iteration along the normals on the bilinear radius field: the cells of
    the points (``_cells``), their corners (``_gather``), the step (``_newton_step``).

    pose_T (6, k), state (6, k) rows d and theta (the caller's numpy arctan2: numba's
    scalar atan2 costs five times numpy's vectorised one), out (6, k) (``_newton_step``);
    cell (3, k), base (k,) int, corners (4, k): scratch; walled (k,) bool, or-ed with the
    edge-wall flag of the points' cells. Split in three loops so that the two without
    gathers are vectorised (4 nodes an instruction): the arithmetic per node is the same.
    """
    _cells(pose_T, state, grid, nx, nt, lay, cell, base)
    _gather(base, cell, flat, wall_cell, nt + 2 * lay, corners, walled)
    _newton_step(pose_T, state, cell, corners, grid, out)


#: Cells per side of the tiles whose largest radius bounds the gap in ``_band``.
TILE = 8
#: Bound on the error of ``_atan2_rough`` (rad); its largest error is 2.03e-4, at 45 deg
#: (tests/test_speed.py), so the bound leaves a factor of 5.
ROUGH_ATAN2_ERROR_RAD = 1e-3


@_njit
def _atan2_rough(y, x):
    """atan2(y, x) within 2.1e-4 rad, without the libm call (the band's cheap rejection)."""
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    if hi == 0.0:
        return 0.0
    z = min(ax, ay) / hi
    s = z * z
    r = ((-0.0464964749 * s + 0.15931422) * s - 0.327622764) * s * z + z
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    if y < 0.0:
        r = -r
    return r


#: The loaded nodes' table of ``_contact``, flat: first one work chunk of CHUNK_ROWS rows
#: of CHUNK_NODES values, then the inputs of every chunk of CHUNK_NODES loaded nodes
#: (CHUNK_IN_ROWS rows each; ``_select`` writes them). A chunk's inputs are copied into
#: the work chunk's first rows, ``_terms`` writes its terms in the other rows and the sums
#: read them while they are in the cache (a table of every chunk's terms, 0.6 MB at 40k
#: nodes, made the passes memory-bound). Every access of the work chunk is at a constant
#: offset from one pointer, so that LLVM vectorises ``_terms`` (rows of separate arrays
#: need more runtime alias checks than it makes). Rows 0-12 the inputs: depth, p A,
#: dp/dd A, the femoral normal's source (grad g, or the fixed normal), its flag (1.0
#: fixed), the node's normal and position; rows 13-63 the terms (``_terms``).
CHUNK_NODES = 64
CHUNK_ROWS = 64
CHUNK_IN_ROWS = 13
CHUNK = CHUNK_NODES * CHUNK_ROWS
CHUNK_IN = CHUNK_NODES * CHUNK_IN_ROWS


def _table_size(k: int) -> int:
    """Length of the table for up to k loaded nodes."""
    return CHUNK + -(-k // CHUNK_NODES) * CHUNK_IN


@_njit
def _select(
    newton, walled_n, pos, nrm, area, thick, modulus, log_law, fixed, fixed_d, fixed_nu,
    depth, pressure, dp_dd, walled, t,
):  # fmt: skip
    """The per-node pass of ``_contact`` (scalar: branches and the log law's log1p): depth,
    edge-wall list, pressure and dp/dd of every node, and the inputs of the loaded nodes
    (p > 0), in node order, into the table t (``_table``). Returns
    (nw, nc): the walled nodes and the loaded nodes."""
    k = pos.shape[0]
    has_fixed = fixed.shape[0] > 0
    nw = 0
    nc = 0
    s0 = 0.9  # foundation.LOG_LAW_LINEAR_FROM
    CN = CHUNK_NODES
    for i in range(k):
        pressure[i] = 0.0
        dp_dd[i] = 0.0
        fix = has_fixed and fixed[i] >= 0
        d = fixed_d[fixed[i]] if fix else newton[0, i]
        if not np.isfinite(d):
            d = -1.0  # off the field: out of contact, as in Foundation.state
        depth[i] = d
        if not fix and walled_n[i]:
            walled[nw] = i
            nw += 1
            continue
        if d <= 0.0:
            continue  # about half of a band
        h = thick[i]
        if log_law:
            s = d / h
            sm = min(s, s0)
            p_in = -modulus * math.log1p(-sm)
            dp = modulus / (h * (1.0 - sm))
            pr = p_in if s < s0 else p_in + dp * (d - s0 * h)
        else:
            pr = modulus * d / h
            dp = modulus / h
        pressure[i] = pr
        dp_dd[i] = dp
        if not pr > 0.0:
            continue
        o = CHUNK + (nc // CN) * CHUNK_IN + nc % CN  # node nc's column of the inputs
        t[o] = d
        t[o + 1 * CN] = pr * area[i]
        t[o + 2 * CN] = dp * area[i]
        if fix:
            t[o + 3 * CN] = fixed_nu[fixed[i], 0]
            t[o + 4 * CN] = fixed_nu[fixed[i], 1]
            t[o + 5 * CN] = fixed_nu[fixed[i], 2]
            t[o + 6 * CN] = 1.0
        else:
            t[o + 3 * CN] = newton[3, i]
            t[o + 4 * CN] = newton[4, i]
            t[o + 5 * CN] = newton[5, i]
            t[o + 6 * CN] = 0.0
        for c in range(3):
            t[o + (7 + c) * CN] = nrm[i, c]
            t[o + (10 + c) * CN] = pos[i, c]
        nc += 1
    return nw, nc


@_njit_vec
def _terms(t, m, rot, org, slip_map, org0, mu, eps):
    """The terms of the sums of m <= CHUNK_NODES loaded nodes (vectorised: no branches but
    selects): t the work chunk (``_table_size``) with their inputs, out rows (13 + r) 0-5
    force and moment
    (N, N mm), 6-11 w = dp A e (and its moment), 12-17
    the penetration Jacobian j (the normal stiffness is sum w j^T), 18-50 the friction
    stiffness's entries before diag(A, A) (``_contact``), when mu > 0. Each node's
    arithmetic is the one of the scalar pass it replaces, operation for operation. Divides
    by |grad g| (> 0 where a depth was found), by -(nu . n) (kept <= -0.2), by the slip's
    size (>= eps > 0): the numpy error model changes nothing."""
    R00, R01, R02 = rot[0, 0], rot[0, 1], rot[0, 2]
    R10, R11, R12 = rot[1, 0], rot[1, 1], rot[1, 2]
    R20, R21, R22 = rot[2, 0], rot[2, 1], rot[2, 2]
    o0, o1, o2 = org[0], org[1], org[2]
    S00, S01, S02 = slip_map[0, 0], slip_map[0, 1], slip_map[0, 2]
    S10, S11, S12 = slip_map[1, 0], slip_map[1, 1], slip_map[1, 2]
    S20, S21, S22 = slip_map[2, 0], slip_map[2, 1], slip_map[2, 2]
    p0, p1, p2 = org0[0], org0[1], org0[2]
    friction = mu > 0.0
    CN = CHUNK_NODES
    # indices from 0 that LLVM sees are never negative (numba's wraparound of negative
    # indices would make the addresses unanalysable)
    for o in range(m):
        d = t[o]
        pa = t[o + 1 * CN]
        qa = t[o + 2 * CN]
        g0, g1, g2 = t[o + 3 * CN], t[o + 4 * CN], t[o + 5 * CN]
        # the femoral surface's unit normal in T (R grad g / |grad g|), or the fixed one
        gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        h0 = g0 / gn
        h1 = g1 / gn
        h2 = g2 / gn
        fix = t[o + 6 * CN] != 0.0
        v0 = g0 if fix else R00 * h0 + R01 * h1 + R02 * h2
        v1 = g1 if fix else R10 * h0 + R11 * h1 + R12 * h2
        v2 = g2 if fix else R20 * h0 + R21 * h1 + R22 * h2
        n0, n1, n2 = t[o + 7 * CN], t[o + 8 * CN], t[o + 9 * CN]
        x0, x1, x2 = t[o + 10 * CN], t[o + 11 * CN], t[o + 12 * CN]
        r0, r1, r2 = x0 - o0, x1 - o1, x2 - o2
        # penetration Jacobian (6,): [nu, (c - o) x nu] / -(nu . n), c the contact point
        c0, c1, c2 = x0 - d * n0 - o0, x1 - d * n1 - o1, x2 - d * n2 - o2
        nun = v0 * n0 + v1 * n1 + v2 * n2
        nun = nun if nun < -0.2 else -1.0
        sc = -1.0 / nun
        t[o + 25 * CN] = v0 * sc
        t[o + 26 * CN] = v1 * sc
        t[o + 27 * CN] = v2 * sc
        t[o + 28 * CN] = (c1 * v2 - c2 * v1) * sc
        t[o + 29 * CN] = (c2 * v0 - c0 * v2) * sc
        t[o + 30 * CN] = (c0 * v1 - c1 * v0) * sc
        e0, e1, e2 = n0, n1, n2
        if friction:
            # the previous-step lever r' = A r and the tangential slip x - (r' + o0)
            q0 = r0 * S00 + r1 * S10 + r2 * S20
            q1 = r0 * S01 + r1 * S11 + r2 * S21
            q2 = r0 * S02 + r1 * S12 + r2 * S22
            y0 = x0 - (q0 + p0)
            y1 = x1 - (q1 + p1)
            y2 = x2 - (q2 + p2)
            yn = y0 * n0 + y1 * n1 + y2 * n2
            y0 = y0 - yn * n0
            y1 = y1 - yn * n1
            y2 = y2 - yn * n2
            size = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2 + eps * eps)
            u0, u1, u2 = y0 / size, y1 / size, y2 / size
            e0 = e0 - mu * u0
            e1 = e1 - mu * u1
            e2 = e2 - mu * u2
            c = -mu * pa / size
            # rows of M = [D; [r]x D], D = I - n n^T - u u^T, ([r]x D)[a, b] = (r x D[:, b])_a
            d00 = 1.0 - n0 * n0 - u0 * u0
            d11 = 1.0 - n1 * n1 - u1 * u1
            d22 = 1.0 - n2 * n2 - u2 * u2
            d01 = -n0 * n1 - u0 * u1
            d02 = -n0 * n2 - u0 * u2
            d12 = -n1 * n2 - u1 * u2
            m30, m31, m32 = r1 * d02 - r2 * d01, r1 * d12 - r2 * d11, r1 * d22 - r2 * d12
            m40, m41, m42 = r2 * d00 - r0 * d02, r2 * d01 - r0 * d12, r2 * d02 - r0 * d22
            m50, m51, m52 = r0 * d01 - r1 * d00, r0 * d11 - r1 * d01, r0 * d12 - r1 * d02
            # row a of M [I, -[r']x] is [M_a, r' x M_a]; D's block is symmetric, so
            # entries (1, 0), (2, 0), (2, 1) are (0, 1), (0, 2), (1, 2): not stored
            t[o + 31 * CN] = c * d00
            t[o + 32 * CN] = c * d01
            t[o + 33 * CN] = c * d02
            t[o + 34 * CN] = c * (q1 * d02 - q2 * d01)
            t[o + 35 * CN] = c * (q2 * d00 - q0 * d02)
            t[o + 36 * CN] = c * (q0 * d01 - q1 * d00)
            t[o + 37 * CN] = c * d11
            t[o + 38 * CN] = c * d12
            t[o + 39 * CN] = c * (q1 * d12 - q2 * d11)
            t[o + 40 * CN] = c * (q2 * d01 - q0 * d12)
            t[o + 41 * CN] = c * (q0 * d11 - q1 * d01)
            t[o + 42 * CN] = c * d22
            t[o + 43 * CN] = c * (q1 * d22 - q2 * d12)
            t[o + 44 * CN] = c * (q2 * d02 - q0 * d22)
            t[o + 45 * CN] = c * (q0 * d12 - q1 * d02)
            t[o + 46 * CN] = c * m30
            t[o + 47 * CN] = c * m31
            t[o + 48 * CN] = c * m32
            t[o + 49 * CN] = c * (q1 * m32 - q2 * m31)
            t[o + 50 * CN] = c * (q2 * m30 - q0 * m32)
            t[o + 51 * CN] = c * (q0 * m31 - q1 * m30)
            t[o + 52 * CN] = c * m40
            t[o + 53 * CN] = c * m41
            t[o + 54 * CN] = c * m42
            t[o + 55 * CN] = c * (q1 * m42 - q2 * m41)
            t[o + 56 * CN] = c * (q2 * m40 - q0 * m42)
            t[o + 57 * CN] = c * (q0 * m41 - q1 * m40)
            t[o + 58 * CN] = c * m50
            t[o + 59 * CN] = c * m51
            t[o + 60 * CN] = c * m52
            t[o + 61 * CN] = c * (q1 * m52 - q2 * m51)
            t[o + 62 * CN] = c * (q2 * m50 - q0 * m52)
            t[o + 63 * CN] = c * (q0 * m51 - q1 * m50)
        l0, l1, l2 = pa * e0, pa * e1, pa * e2
        t[o + 13 * CN] = l0
        t[o + 14 * CN] = l1
        t[o + 15 * CN] = l2
        t[o + 16 * CN] = r1 * l2 - r2 * l1
        t[o + 17 * CN] = r2 * l0 - r0 * l2
        t[o + 18 * CN] = r0 * l1 - r1 * l0
        w0, w1, w2 = qa * e0, qa * e1, qa * e2
        t[o + 19 * CN] = w0
        t[o + 20 * CN] = w1
        t[o + 21 * CN] = w2
        t[o + 22 * CN] = r1 * w2 - r2 * w1
        t[o + 23 * CN] = r2 * w0 - r0 * w2
        t[o + 24 * CN] = r0 * w1 - r1 * w0


@_njit
def _sum_rows(work, m, r, out, o):
    """out[o + j] += the work chunk's out row r + j over its m nodes, in node order, j < 6
    (six independent running sums: the adds overlap, each sum's order is the node order;
    the chunks in turn continue the sums)."""
    a0, a1, a2, a3, a4, a5 = out[o], out[o + 1], out[o + 2], out[o + 3], out[o + 4], out[o + 5]
    CN = CHUNK_NODES
    t = work[(13 + r) * CN : (19 + r) * CN]
    for i in range(m):
        a0 += t[i]
        a1 += t[i + CN]
        a2 += t[i + 2 * CN]
        a3 += t[i + 3 * CN]
        a4 += t[i + 4 * CN]
        a5 += t[i + 5 * CN]
    out[o] = a0
    out[o + 1] = a1
    out[o + 2] = a2
    out[o + 3] = a3
    out[o + 4] = a4
    out[o + 5] = a5


@_njit
def _sum_rows2(work, m, r1, r2, out1, o1, out2, o2):
    """``_sum_rows`` of the out rows r1.. into out1[o1..] and of r2.. into out2[o2..] in one
    loop (twelve independent running sums: fewer loops, more adds in flight)."""
    a0, a1, a2 = out1[o1], out1[o1 + 1], out1[o1 + 2]
    a3, a4, a5 = out1[o1 + 3], out1[o1 + 4], out1[o1 + 5]
    b0, b1, b2 = out2[o2], out2[o2 + 1], out2[o2 + 2]
    b3, b4, b5 = out2[o2 + 3], out2[o2 + 4], out2[o2 + 5]
    CN = CHUNK_NODES
    t = work[(13 + r1) * CN : (19 + r1) * CN]
    u = work[(13 + r2) * CN : (19 + r2) * CN]
    for i in range(m):
        a0 += t[i]
        a1 += t[i + CN]
        a2 += t[i + 2 * CN]
        a3 += t[i + 3 * CN]
        a4 += t[i + 4 * CN]
        a5 += t[i + 5 * CN]
        b0 += u[i]
        b1 += u[i + CN]
        b2 += u[i + 2 * CN]
        b3 += u[i + 3 * CN]
        b4 += u[i + 4 * CN]
        b5 += u[i + 5 * CN]
    out1[o1], out1[o1 + 1], out1[o1 + 2] = a0, a1, a2
    out1[o1 + 3], out1[o1 + 4], out1[o1 + 5] = a3, a4, a5
    out2[o2], out2[o2 + 1], out2[o2 + 2] = b0, b1, b2
    out2[o2 + 3], out2[o2 + 4], out2[o2 + 5] = b3, b4, b5


@_njit
def _sum_products2(work, m, a, out, o):
    """out[o + b] and out[o + 6 + b] += the sums over the work chunk's m nodes, in node
    order, of w_a j_b and w_(a+1) j_b (out rows 6 + a, 7 + a and 12 + b), b < 6: rows a
    and a + 1 of the normal stiffness (twelve independent running sums)."""
    a0, a1, a2 = out[o], out[o + 1], out[o + 2]
    a3, a4, a5 = out[o + 3], out[o + 4], out[o + 5]
    b0, b1, b2 = out[o + 6], out[o + 7], out[o + 8]
    b3, b4, b5 = out[o + 9], out[o + 10], out[o + 11]
    CN = CHUNK_NODES
    t = work[25 * CN : 31 * CN]
    w_a = work[(19 + a) * CN : (21 + a) * CN]
    for i in range(m):
        w = w_a[i]
        v = w_a[i + CN]
        j0, j1, j2 = t[i], t[i + CN], t[i + 2 * CN]
        j3, j4, j5 = t[i + 3 * CN], t[i + 4 * CN], t[i + 5 * CN]
        a0 += w * j0
        a1 += w * j1
        a2 += w * j2
        a3 += w * j3
        a4 += w * j4
        a5 += w * j5
        b0 += v * j0
        b1 += v * j1
        b2 += v * j2
        b3 += v * j3
        b4 += v * j4
        b5 += v * j5
    out[o], out[o + 1], out[o + 2], out[o + 3], out[o + 4], out[o + 5] = a0, a1, a2, a3, a4, a5
    out[o + 6], out[o + 7], out[o + 8] = b0, b1, b2
    out[o + 9], out[o + 10], out[o + 11] = b3, b4, b5


@_njit
def _sums(table, nc, rot, org, slip_map, org0, mu, eps, gen, kc):
    """gen (6,) and kc (6, 6) out: the loads of ``_contact`` from the nc loaded nodes whose
    inputs ``_select`` wrote into the table: the terms and sums chunk
    by chunk in node order (``_terms``, ``_sum_rows*``, ``_sum_products2``), the moment-arm
    term and the friction stiffness's diag(A, A)."""
    s = np.zeros(33)  # with friction, s[j]: the sum of the terms' row 18 + j
    tail = np.zeros(6)
    kn = np.zeros(36)
    gen[:] = 0.0
    work = table[:CHUNK]
    CN = CHUNK_NODES
    for ch in range(0, nc, CN):
        m = min(CN, nc - ch)
        src = table[CHUNK + (ch // CN) * CHUNK_IN : CHUNK + (ch // CN + 1) * CHUNK_IN]
        for j in range(CHUNK_IN):
            work[j] = src[j]
        _terms(work, m, rot, org, slip_map, org0, mu, eps)
        if mu > 0.0:
            _sum_rows2(work, m, 0, 18, gen, 0, s, 0)
            _sum_rows2(work, m, 24, 30, s, 6, s, 12)
            _sum_rows2(work, m, 36, 42, s, 18, s, 24)
            _sum_rows(work, m, 45, tail, 0)  # rows 45-50: 48-50 are s[30:33]
        else:
            _sum_rows(work, m, 0, gen, 0)
        for a in range(0, 6, 2):
            _sum_products2(work, m, a, kn, 6 * a)
    for a in range(6):
        for b in range(6):
            kc[a, b] = kn[6 * a + b]
    # moment arm shortens as the femoral origin translates: d(M)/d(du) = [F]x
    f0, f1, f2 = gen[0], gen[1], gen[2]
    kc[3, 1] += -f2
    kc[3, 2] += f1
    kc[4, 0] += f2
    kc[4, 2] += -f0
    kc[5, 0] += -f1
    kc[5, 1] += f0
    if mu > 0.0:
        # kf (the friction stiffness before diag(A, A)) from its 33 distinct sums
        s[30], s[31], s[32] = tail[3], tail[4], tail[5]
        kf = np.empty((6, 6))
        for b in range(6):
            kf[0, b] = s[b]
        kf[1, 0] = s[1]
        for b in range(1, 6):
            kf[1, b] = s[5 + b]
        kf[2, 0] = s[2]
        kf[2, 1] = s[7]
        for b in range(2, 6):
            kf[2, b] = s[9 + b]
        for a in range(3, 6):
            for b in range(6):
                kf[a, b] = s[15 + 6 * (a - 3) + b]
        # kf diag(A, A), A[c, b] = slip_map[b, c]
        for a in range(6):
            for h in range(2):
                for b in range(3):
                    kc[a, 3 * h + b] += (
                        kf[a, 3 * h] * slip_map[b, 0]
                        + kf[a, 3 * h + 1] * slip_map[b, 1]
                        + kf[a, 3 * h + 2] * slip_map[b, 2]
                    )


@_njit
def _contact(
    newton, walled_n, pos, nrm, area, thick, rot, org, slip_map, org0, modulus, log_law,
    mu, eps, fixed, fixed_d, fixed_nu, depth, pressure, dp_dd, walled, gen, kc, table,
):  # fmt: skip
    """The femoral normals, pressures and loads of every node.

    newton : (6, k) the last Newton pass's out (``_newton_step``): row 0 the depths (mm),
    rows 3-5 grad g at the last iteration's points (femoral frame); walled_n : (k,) their
    edge-wall flags.
    pos, nrm : (k, 3) tibial-frame node positions mm and unit
    normals, area (k,) mm^2, thick (k,) mm; rot, org : the femur's pose; slip_map : R R0^T
    and org0 : the previous step's origin (friction slip: the previous position of the
    femoral point at x is (x - o) R R0^T + o0, row vectors); log_law : True for the log
    law (continued linearly beyond 0.9 h), else linear. fixed : (k,) int, or (0,) for none:
    where >= 0, the row of fixed_d (w,) and fixed_nu (w, 3) that replaces the node's depth
    and unit femoral normal (the reference root search of the nodes under an edge wall).
    table (``_table_size(k)``,): scratch.

    Out (arrays returned by a numba function cost a microsecond each to box): depth (k,) mm
    (-1 off the field), pressure (k,) MPa, dp/dd (k,) MPa/mm, walled (k,) int whose first
    w entries (w returned) are the nodes whose cells touch an edge wall (their loads are
    left out when ``fixed`` is empty), gen (6,) force and moment on the femur, kc (6, 6)
    their derivative with respect to
    a rigid motion of the femur (translation, rotation about the femoral origin), tibial
    frame: the normal part with the penetration Jacobian, the moment-arm term [F]x, and the
    friction part of ``simulator._friction_stiffness`` with the femur's turn A = R0 R^T
    since the previous step, K = sum c [D; [r]x D] [I, -[r']x] diag(A, A), r' = A r.

    Three passes (docs/speed.md, "One compiled call per evaluation"): ``_select`` (per
    node, scalar), ``_terms`` (the loaded nodes' terms, vectorised four nodes an
    instruction) and the sums, each in node order as in a single pass, so that every sum
    has the same terms added in the same order: the results are those of one scalar pass.
    """
    nw, nc = _select(
        newton, walled_n, pos, nrm, area, thick, modulus, log_law, fixed, fixed_d, fixed_nu,
        depth, pressure, dp_dd, walled, table,
    )  # fmt: skip
    _sums(table, nc, rot, org, slip_map, org0, mu, eps, gen, kc)
    return nw


@_njit
def _evaluate(
    pos,
    nrm,
    area,
    thick,
    rot,
    org,
    slip_map,
    rot0,
    slip_in_kernel,
    org0,
    modulus,
    log_law,
    mu,
    eps,
    flat,
    wall_cell,
    grid,
    nx,
    nt,
    lay,
    atan2_fn,
    atan2_data,
    pose_T,
    s0,
    s1,
    cell,
    base,
    corners,
    walled_n,
    ptrs,
    table,
    depth,
    pressure,
    dp_dd,
    walled,
    gen,
    kc,
):
    """One evaluation in one compiled call: ``_to_femoral``, the two Newton passes with
    numpy's own arctan2 loop between them (``numpy_atan2``: at address atan2_fn, numpy's
    bits), and ``_contact``; the same operations as ``loads``' separate calls, without the
    returns to Python between them. Arguments: those of the pieces (``loads``); ptrs (7,)
    int64 scratch of the arctan2 call, table ``_contact``'s.
    slip_map (3, 3): R R0^T, computed here from rot0 (``_slip_map``, numpy's rounding) when
    slip_in_kernel, else given. Returns ``_contact``'s count of walled nodes.

    An entry point for compiled callers: all of ``loads`` but its edge-wall pass (needed
    when the count returned is not 0), with the arguments ``loads`` passes (``field_grid``,
    ``numpy_atan2.loop()``, ``_work``); outputs depth, pressure, dp_dd, walled, gen, kc.
    ``wall_kernel.evaluate`` takes the same arguments plus two (the root search's
    parameters ``wall_kernel._tables(field, 2)[2]`` and ``_work(...)[12]``) and does the
    edge-wall pass too (returns 0 then): what ``loads`` calls (session 8; this signature
    is unchanged)."""

    if slip_in_kernel:
        _slip_map(rot, rot0, slip_map)
    _to_femoral(pos, nrm, rot, org, pose_T, s0, walled_n)
    numpy_atan2.arctan2_into(atan2_fn, atan2_data, s0[1], s0[2], s0[1], ptrs)
    _newton(pose_T, s0, s1, cell, base, corners, walled_n, flat, wall_cell, grid, nx, nt, lay)
    numpy_atan2.arctan2_into(atan2_fn, atan2_data, s1[1], s1[2], s1[1], ptrs)
    _newton(pose_T, s1, s0, cell, base, corners, walled_n, flat, wall_cell, grid, nx, nt, lay)
    no_index = np.empty(0, dtype=np.int64)
    no_depth = np.empty(0)
    no_normal = np.empty((0, 3))
    args = (s0, walled_n, pos, nrm, area, thick, rot, org, slip_map, org0, modulus, log_law)
    return _contact(
        *args, mu, eps, no_index, no_depth, no_normal, depth, pressure, dp_dd, walled, gen, kc,
        table,
    )  # fmt: skip


#: Nodes per leaf of the band search's spatial index (about: a leaf is a cube of side
#: sqrt(LEAF_NODES) node spacings) and leaves per side of a block (a cube of leaves).
LEAF_NODES = 16
BLOCK_LEAVES = 4
#: Slack (mm) added to the bounding-ball radii and to the gap bounds of ``_balls_in_reach``,
#: far above the rounding of the transforms (1e-13 mm) and far below any node spacing.
BALL_SLACK_MM = 1e-7


@_njit_inline
def _range_bounds(pyramid, offsets, shapes, a0, a1, b0, b1):
    """Bounds over the padded cells [a0, a1] x [b0, b1] (inclusive) of the radius field.

    Returns (largest corner radius mm, largest |dr/dx|, largest |dr/dtheta| mm/rad); the
    slopes are +inf where a cell has a missing corner. pyramid : (m, 3) the levels of
    ``_pyramid`` packed flat; level l holds the maxima over blocks of 2^l x 2^l cells, and
    the level used is the finest at which the range spans at most 4 x 4 blocks.
    """
    top = shapes.shape[0] - 1
    lvl = 0
    while lvl < top and ((a1 >> lvl) - (a0 >> lvl) > 3 or (b1 >> lvl) - (b0 >> lvl) > 3):
        lvl += 1
    cols = shapes[lvl, 1]
    off = offsets[lvl]
    rmax = -np.inf
    sx = 0.0
    st = 0.0
    for a in range(a0 >> lvl, (a1 >> lvl) + 1):
        for b in range(b0 >> lvl, (b1 >> lvl) + 1):
            k = off + a * cols + b
            rmax = max(rmax, pyramid[k, 0])
            sx = max(sx, pyramid[k, 1])
            st = max(st, pyramid[k, 2])
    return rmax, sx, st


@_njit
def _balls_in_reach(
    balls,
    lo,
    hi,
    rot,
    org,
    margin,
    flat,
    colmax,
    grid,
    nx,
    nt,
    lay,
    pyramid,
    offsets,
    shapes,
    keep,
    cap,
    local,
    grow,
    turn_lo,
    turn_hi,
):
    """keep[j] = False for the balls j in [lo, hi) that hold no point with a gap below margin.

    balls : (m, 4) centre c (tibial frame, mm) and radius (mm); keep : (m,) bool, out;
    cap : (m,) out, an upper bound of the field radius over the ball's reach (mm; +inf
    where none was found), so that a point of the ball with rho - cap >= margin is out;
    local : (m, 5) out, (r(x_c, theta'), |dr/dx|max, |dr/dtheta|max, x_c, theta') of the
    third bound below (NaN where it does not hold), for the same bound node by node.
    In the femoral frame a ball's points have x within the radius of the centre's, a
    distance rho from the flexion axis within the radius of the centre's and (when rho_c >
    radius) a sagittal angle within asin(radius / rho_c) <= tan(asin(radius / rho_c)) of it,
    widened to H by ROUGH_ATAN2_ERROR_RAD about the rough angle theta' of the centre (no
    libm call). Lower bounds of the gap g = rho - r(x, theta) over the ball:

    - (rho_c - radius) - (largest radius of the field columns the x range covers);
    - (rho_c - radius) - (largest radius of the cells the x and angle ranges cover);
    - rho_c - radius - r(x_c, theta') - |dr/dx|max radius - |dr/dtheta|max H, the bilinear
      field being continuous with those slopes over the cells (none with a missing corner).

    Points off the padded grid have no gap (NaN, never in the band), so the ranges are
    clipped to it. Conservative by BALL_SLACK_MM on the radius and on the bounds.

    grow (mm) widens every radius and [-turn_lo, turn_hi] (rad) every angle range: the
    reach of the balls' points when the femur may also have moved by up to grow in the
    frame without its flexion and turned by that much about its flexion axis
    (``_BandCache``); 0 for a plain search.
    """
    x0, sx, t0, st = grid[0], grid[1], grid[2], grid[3]
    tol = margin + BALL_SLACK_MM
    row = nt + 2 * lay
    for j in range(lo, hi):
        keep[j] = False
        cap[j] = np.inf
        local[j, 0] = np.nan
        a0 = balls[j, 0] - org[0]
        a1 = balls[j, 1] - org[1]
        a2 = balls[j, 2] - org[2]
        px = a0 * rot[0, 0] + a1 * rot[1, 0] + a2 * rot[2, 0]
        py = a0 * rot[0, 1] + a1 * rot[1, 1] + a2 * rot[2, 1]
        pz = a0 * rot[0, 2] + a1 * rot[1, 2] + a2 * rot[2, 2]
        r = balls[j, 3] + grow + BALL_SLACK_MM
        fx = (px - x0) * sx
        ix0 = max(int(math.floor(fx - r * sx)), -lay)
        ix1 = min(int(math.floor(fx + r * sx)), nx - 2 + lay)
        if ix0 > ix1:
            continue
        rho = math.sqrt(py * py + pz * pz)
        cmax = -np.inf
        for ix in range(ix0 + lay, ix1 + lay + 1):
            cmax = max(cmax, colmax[ix])
        low_rho = max(rho - r, 0.0)
        if low_rho - cmax >= tol:
            continue
        cap[j] = cmax
        ratio = r / rho if rho > 0.0 else 1.0
        keep[j] = True
        if ratio > 0.9:  # the ball nearly holds the axis: no useful angle range
            continue
        half = ratio / math.sqrt(1.0 - ratio * ratio) + ROUGH_ATAN2_ERROR_RAD
        th = _atan2_rough(-py, -pz)
        if not (th - half - turn_lo > -math.pi and th + half + turn_hi < math.pi):
            continue  # a range across atan2's cut at +-pi
        ft = (th - t0) * st
        it0 = max(int(math.floor(ft - (half + turn_lo) * st)), -lay)
        it1 = min(int(math.floor(ft + (half + turn_hi) * st)), nt - 2 + lay)
        if it0 > it1:
            keep[j] = False
            continue
        rmax, slope_x, slope_t = _range_bounds(
            pyramid, offsets, shapes, ix0 + lay, ix1 + lay, it0 + lay, it1 + lay
        )
        if low_rho - rmax >= tol:
            keep[j] = False
            continue
        cap[j] = rmax
        inside = (fx >= -lay) and (fx < nx - 1 + lay) and (ft >= -lay) and (ft < nt - 1 + lay)
        if not (inside and slope_x < np.inf and slope_t < np.inf):
            continue
        ix = math.floor(fx)
        it = math.floor(ft)
        base = (int(ix) + lay) * row + (int(it) + lay)
        u = fx - ix
        w = ft - it
        ra = flat[base] + u * (flat[base + row] - flat[base])
        rb = flat[base + 1] + u * (flat[base + row + 1] - flat[base + 1])
        r_c = ra + w * (rb - ra)
        keep[j] = rho - r - r_c - slope_x * r - slope_t * (half + max(turn_lo, turn_hi)) < tol
        local[j, 0] = r_c
        local[j, 1] = slope_x
        local[j, 2] = slope_t
        local[j, 3] = px
        local[j, 4] = th


#: Bits of the digits of ``_radix_sort`` (256 buckets a pass).
RADIX_BITS = 8


@_njit
def _radix_sort(a, n):
    """Sort a (k,) int64, values in [0, n), in place: least-significant-digit radix sort,
    ceil(log2(n) / RADIX_BITS) stable counting passes of O(k + 256) each.

    ``_band`` fills its output leaf by leaf (the index's spatial order), not in node order:
    numba's quicksort took 41 µs of a 10k search (824 nodes) and 263 µs at 40k (3,300).
    """
    k = a.shape[0]
    if k < 2:
        return
    buckets = 1 << RADIX_BITS
    mask = buckets - 1
    tmp = np.empty(k, dtype=np.int64)
    count = np.empty(buckets, dtype=np.int64)
    src, dst = a, tmp
    shift = 0
    passes = 0
    while (n - 1) >> shift > 0 or passes == 0:
        count[:] = 0
        for i in range(k):
            count[(src[i] >> shift) & mask] += 1
        total = 0
        for b in range(buckets):
            c = count[b]
            count[b] = total
            total += c
        for i in range(k):
            d = (src[i] >> shift) & mask
            dst[count[d]] = src[i]
            count[d] += 1
        src, dst = dst, src
        shift += RADIX_BITS
        passes += 1
    if passes % 2 == 1:  # the sorted values are in tmp
        a[:] = tmp


#: Nodes queued by ``_band`` for the gap at the rough angle, their field corners fetched
#: ahead (``_prefetch``), before ``_drain`` reads them.
QUEUE_NODES = 64


if numba is not None:
    from llvmlite import ir as _ir
    from numba.core import cgutils as _cgutils
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _prefetch(typingctx, arr, idx):
        """Hint the cache to fetch arr[idx] (LLVM's prefetch: read, keep, data); no effect
        on any value."""
        sig = numba.types.void(arr, idx)

        def codegen(context, builder, signature, args):
            aryty = signature.args[0]
            ary = context.make_array(aryty)(context, builder, args[0])
            ptr = _cgutils.get_item_pointer(
                context, builder, aryty, ary, [args[1]], wraparound=False
            )
            i8p = _ir.IntType(8).as_pointer()
            i32 = _ir.IntType(32)
            fnty = _ir.FunctionType(_ir.VoidType(), [i8p, i32, i32, i32])
            fn = _cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
            builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
            return context.get_dummy_value()

        return sig, codegen

else:  # pragma: no cover

    def _prefetch(arr, idx):
        return None


@_njit_inline
def _exact_below(py, pz, fx, ix, rho, flat, row, lay, t0, st, nt, margin):
    """The exact test of ``_band``: is the bilinear gap at the node (libm's atan2) below
    margin? (False off the padded grid in theta.)"""
    th = math.atan2(-py, -pz)
    ft = (th - t0) * st
    if not ((ft >= -lay) and (ft < nt - 1 + lay)):
        return False
    it = math.floor(ft)
    base = (ix + lay) * row + (int(it) + lay)
    r00 = flat[base]
    r01 = flat[base + 1]
    r10 = flat[base + row]
    r11 = flat[base + row + 1]
    u = fx - ix
    w = ft - it
    a = r00 + u * (r10 - r00)
    b = r01 + u * (r11 - r01)
    return rho - (a + w * (b - a)) < margin


@_njit
def _drain(q_int, q_flt, queued, flat, row, lay, t0, st, nt, margin, order, out, count):
    """The queued nodes of ``_band``: accepted or rejected by the gap at the rough angle
    within its spread (none: spread < 0), else the exact test. Returns (count, exact
    tests). q_int (QUEUE_NODES, 3): node position in the index, the rough angle's cell
    (flat index), ix; q_flt (QUEUE_NODES, 7): the cell fractions u, w at the rough angle,
    rho, the spread, py, pz, fx."""
    exact = 0
    for k in range(queued):
        base = q_int[k, 1]
        u = q_flt[k, 0]
        w = q_flt[k, 1]
        rho = q_flt[k, 2]
        spread = q_flt[k, 3]
        if spread >= 0.0:
            a = flat[base] + u * (flat[base + row] - flat[base])
            b = flat[base + 1] + u * (flat[base + row + 1] - flat[base + 1])
            g_rough = rho - (a + w * (b - a))
            if g_rough - spread >= margin:
                continue
            if g_rough + spread < margin:
                out[count] = order[q_int[k, 0]]
                count += 1
                continue
        exact += 1
        fx = q_flt[k, 6]
        if _exact_below(
            q_flt[k, 4], q_flt[k, 5], fx, q_int[k, 2], rho, flat, row, lay, t0, st, nt, margin
        ):
            out[count] = order[q_int[k, 0]]
            count += 1
    return count, exact


@_njit
def _band(
    spos,
    order,
    leaf_start,
    leaf_ball,
    block_start,
    block_ball,
    rot,
    org,
    margin,
    flat,
    colmax,
    tilemax,
    pyramid,
    offsets,
    shapes,
    grid,
    nx,
    nt,
    lay,
    out,
    counts,
):
    """Sorted indices of the nodes whose gap g is below ``margin``: ``Foundation.candidates``.

    spos : (n, 3) tibial-frame node positions in the index's order, order : (n,) their
    node indices; leaves (ranges leaf_start of spos) and blocks (ranges block_start of
    leaves) with bounding balls (m, 4: centre mm, radius mm), from ``band_index``. Blocks,
    then the leaves of the blocks kept, whose ball holds no gap below margin
    (``_balls_in_reach``) are skipped. The nodes of the leaves kept are rejected by g >= rho
    - (the leaf's cap on the field radius, or the largest radius of their field column),
    then by the 8 x 8-cell tiles a rough angle (within ROUGH_ATAN2_ERROR_RAD) can fall in,
    then, in leaves over a continuous stretch of field, accepted or rejected by the gap at
    the rough angle widened by the leaf's largest |dr/dtheta| times that error, none
    needing a libm arctan2; the rest get the exact bilinear gap. out : (n,) int64
    scratch; counts (4,) out: nodes visited (those of the leaves kept), leaves tested,
    blocks tested, exact tests. Returns the sorted filled head of out.
    """
    x0, sx, t0, st = grid[0], grid[1], grid[2], grid[3]
    row = nt + 2 * lay
    err = ROUGH_ATAN2_ERROR_RAD * st
    n_blocks = block_ball.shape[0]
    keep_block = np.empty(n_blocks, dtype=np.bool_)
    cap_block = np.empty(n_blocks)
    local_block = np.empty((n_blocks, 5))
    keep_leaf = np.zeros(leaf_ball.shape[0], dtype=np.bool_)
    cap_leaf = np.empty(leaf_ball.shape[0])
    local_leaf = np.empty((leaf_ball.shape[0], 5))
    args = (rot, org, margin, flat, colmax, grid, nx, nt, lay, pyramid, offsets, shapes)
    _balls_in_reach(
        block_ball, 0, n_blocks, *args, keep_block, cap_block, local_block, 0.0, 0.0, 0.0
    )
    leaves = 0
    for b in range(n_blocks):
        if keep_block[b]:
            lo, hi = block_start[b], block_start[b + 1]
            _balls_in_reach(
                leaf_ball, lo, hi, *args, keep_leaf, cap_leaf, local_leaf, 0.0, 0.0, 0.0
            )
            leaves += block_start[b + 1] - block_start[b]
    count = 0
    visited = 0
    exact = 0
    q_int = np.empty((QUEUE_NODES, 3), dtype=np.int64)
    q_flt = np.empty((QUEUE_NODES, 7))
    queued = 0
    for leaf in range(leaf_ball.shape[0]):
        if not keep_leaf[leaf]:
            continue
        visited += leaf_start[leaf + 1] - leaf_start[leaf]
        cap = cap_leaf[leaf]
        r_c, slope_x, slope_t = local_leaf[leaf, 0], local_leaf[leaf, 1], local_leaf[leaf, 2]
        x_c, th_c = local_leaf[leaf, 3], local_leaf[leaf, 4]
        sloped = not np.isnan(r_c)
        spread = slope_t * ROUGH_ATAN2_ERROR_RAD + BALL_SLACK_MM if sloped else -1.0
        for s in range(leaf_start[leaf], leaf_start[leaf + 1]):
            a0 = spos[s, 0] - org[0]
            a1 = spos[s, 1] - org[1]
            a2 = spos[s, 2] - org[2]
            px = a0 * rot[0, 0] + a1 * rot[1, 0] + a2 * rot[2, 0]
            py = a0 * rot[0, 1] + a1 * rot[1, 1] + a2 * rot[2, 1]
            pz = a0 * rot[0, 2] + a1 * rot[1, 2] + a2 * rot[2, 2]
            fx = (px - x0) * sx
            if not ((fx >= -lay) and (fx < nx - 1 + lay)):
                continue
            ix = int(math.floor(fx))
            rho = math.sqrt(py * py + pz * pz)
            if rho - cap >= margin or rho - colmax[ix + lay] >= margin:
                continue
            th_rough = _atan2_rough(-py, -pz)
            if sloped:
                # the leaf's slope bound at this node (``_balls_in_reach``, third bound)
                dth = abs(th_rough - th_c) + ROUGH_ATAN2_ERROR_RAD
                g_low = rho - r_c - slope_x * abs(px - x_c) - slope_t * dth
                if g_low >= margin + BALL_SLACK_MM:
                    continue
            ft_rough = (th_rough - t0) * st
            lo = int(math.floor(ft_rough - err))
            hi = int(math.floor(ft_rough + err))
            if lo >= -lay and hi < nt - 1 + lay:
                tx = (ix + lay) // TILE
                bound = max(tilemax[tx, (lo + lay) // TILE], tilemax[tx, (hi + lay) // TILE])
                if rho - bound >= margin:
                    continue
                # The node is queued for the field's reads (``_drain``), its corners at the
                # rough angle fetched ahead (the exact angle's cell is the same or next
                # one): in the cycle the field is out of the cache (the evaluations run in
                # between) and a queue of independent reads overlaps the misses, where a
                # read per node behind its branches did not (0.3-0.4 ms of a 1 ms search
                # at 10k nodes). In leaves over a continuous stretch of field the gap at
                # the rough angle is within slope_t ROUGH_ATAN2_ERROR_RAD of the exact one
                # (the field is continuous over the leaf's reach, which holds both
                # angles): only nodes that close to the margin need atan2; elsewhere
                # (spread -1) every node does.
                it = math.floor(ft_rough)
                base = (ix + lay) * row + (int(it) + lay)
                _prefetch(flat, base)
                _prefetch(flat, base + row)
                q_int[queued, 0] = s
                q_int[queued, 1] = base
                q_int[queued, 2] = ix
                q_flt[queued, 0] = fx - ix
                q_flt[queued, 1] = ft_rough - it
                q_flt[queued, 2] = rho
                q_flt[queued, 3] = spread
                q_flt[queued, 4] = py
                q_flt[queued, 5] = pz
                q_flt[queued, 6] = fx
                queued += 1
                if queued == QUEUE_NODES:
                    count, extra = _drain(
                        q_int, q_flt, queued, flat, row, lay, t0, st, nt, margin, order, out,
                        count,
                    )  # fmt: skip
                    exact += extra
                    queued = 0
                continue
            exact += 1
            if _exact_below(py, pz, fx, ix, rho, flat, row, lay, t0, st, nt, margin):
                out[count] = order[s]
                count += 1
    if queued:
        count, extra = _drain(
            q_int, q_flt, queued, flat, row, lay, t0, st, nt, margin, order, out, count
        )
        exact += extra
    counts[0] = visited
    counts[1] = leaves
    counts[2] = n_blocks
    counts[3] = exact
    found = out[:count]
    _radix_sort(found, spos.shape[0])
    return found


#: Rounding allowances of the super-band's validity check (``_frame``, ``_cached_band``):
#: on 3 - trace(A0^T A) (whose square root bounds ||A - A0||), on the distance (mm) and on
#: the flexion turn (rad). The arithmetic they cover rounds at 1e-15 relative.
FRAME_TRACE_SLACK = 1e-12
FRAME_SLACK_MM = 1e-9
FRAME_SLACK_RAD = 1e-12


@_njit
def _frame(rot, org, centre, out):
    """The pose R, o split as R = A Rx(f): out (13,) = A (3 x 3 row-major), t = A^T (c - o), f.

    f = atan2(R[2, 1], R[2, 2]), so that A has no flexion part for the simulator's poses
    (R = Rz Ry Rx(flexion)), though the split holds for any rotation. A node x lies at p =
    R^T (x - o) = Rx(f)^T q, q = A^T (x - o), in the femoral frame, and Rx(f)^T turns q
    about the flexion axis by f: x and rho of p are those of q and its sagittal angle is
    q's plus f. centre c (3,) is the centre of the nodes' bounding ball.
    """
    h = math.sqrt(rot[2, 1] * rot[2, 1] + rot[2, 2] * rot[2, 2])
    if h > 0.0:
        cf, sf = rot[2, 2] / h, rot[2, 1] / h
    else:
        cf, sf = 1.0, 0.0
    f = math.atan2(sf, cf)
    for r in range(3):
        out[3 * r] = rot[r, 0]
        out[3 * r + 1] = cf * rot[r, 1] - sf * rot[r, 2]
        out[3 * r + 2] = sf * rot[r, 1] + cf * rot[r, 2]
    d0, d1, d2 = centre[0] - org[0], centre[1] - org[1], centre[2] - org[2]
    for j in range(3):
        out[9 + j] = d0 * out[j] + d1 * out[3 + j] + d2 * out[6 + j]
    out[12] = f


@_njit
def _super_band(
    spos,
    order,
    leaf_start,
    leaf_ball,
    block_start,
    block_ball,
    rot,
    org,
    margin,
    grow,
    turn_lo,
    turn_hi,
    flat,
    colmax,
    grid,
    nx,
    nt,
    lay,
    pyramid,
    offsets,
    shapes,
    out_idx,
    out_coef,
    counts,
):
    """The super-band at pose (rot, org): every node that can have a gap below ``margin``
    at any pose whose flexion-free frame moved its nodes by at most ``grow`` (mm) and whose
    flexion turned by -turn_lo to turn_hi (rad) since (``_frame``).

    A node's reach at such poses is the ball of radius grow about its position at this
    pose, its angle range widened by the turn; a leaf's reach (its ball grown by grow,
    widened so) holds its nodes' reaches. Blocks and leaves are culled by
    ``_balls_in_reach`` on their reaches; a node of a leaf kept is out when its distance
    from the axis less grow is at least the margin above the leaf's cap on the field
    radius, or when the lower bound of its gap over its reach is at least the margin:
    where the field is continuous over the leaf's reach, with |dr/dx| <= s_x and
    |dr/dtheta| <= s_t there, a node at distance rho from the axis whose gap at the rough
    angle is g' (or, off the grid, the leaf's centre bound of ``_band``) has, at a pose
    moved by D <= grow and turned by |df|,

        g >= g' - s_t ROUGH_ATAN2_ERROR_RAD - (1 + s_x + s_t / (rho sqrt(1 - (grow / rho)^2))) D
             - s_t |df|

    (x and rho move by at most D, the angle by asin(D / rho) + |df|). Writes the kept
    nodes' indices (in index order) to out_idx (n,) and out_coef (n, 4): (g0, a, b, s_t)
    of that bound, g >= g0 - a D - b |df|; g0 = -inf and s_t = +inf where the field is not
    continuous over the leaf's reach (those nodes get the exact test every query).
    counts (2,) out: nodes tested, leaves tested. Returns the number of nodes kept.
    """
    x0, sx, t0, st = grid[0], grid[1], grid[2], grid[3]
    row = nt + 2 * lay
    n_blocks = block_ball.shape[0]
    n_leaves = leaf_ball.shape[0]
    keep_block = np.empty(n_blocks, dtype=np.bool_)
    cap_block = np.empty(n_blocks)
    local_block = np.empty((n_blocks, 5))
    keep_leaf = np.zeros(n_leaves, dtype=np.bool_)
    cap_leaf = np.empty(n_leaves)
    local_leaf = np.empty((n_leaves, 5))
    args = (rot, org, margin, flat, colmax, grid, nx, nt, lay, pyramid, offsets, shapes)
    window = (grow, turn_lo, turn_hi)
    _balls_in_reach(block_ball, 0, n_blocks, *args, keep_block, cap_block, local_block, *window)
    leaves = 0
    for b in range(n_blocks):
        if keep_block[b]:
            lo, hi = block_start[b], block_start[b + 1]
            _balls_in_reach(leaf_ball, lo, hi, *args, keep_leaf, cap_leaf, local_leaf, *window)
            leaves += hi - lo
    tol = margin + BALL_SLACK_MM
    r = grow + BALL_SLACK_MM
    turn = max(turn_lo, turn_hi)
    count = 0
    tested = 0
    for leaf in range(n_leaves):
        if not keep_leaf[leaf]:
            continue
        tested += leaf_start[leaf + 1] - leaf_start[leaf]
        cap = cap_leaf[leaf]
        r_c, slope_x, slope_t = local_leaf[leaf, 0], local_leaf[leaf, 1], local_leaf[leaf, 2]
        x_c, th_c = local_leaf[leaf, 3], local_leaf[leaf, 4]
        sloped = not np.isnan(r_c)
        for s in range(leaf_start[leaf], leaf_start[leaf + 1]):
            a0 = spos[s, 0] - org[0]
            a1 = spos[s, 1] - org[1]
            a2 = spos[s, 2] - org[2]
            px = a0 * rot[0, 0] + a1 * rot[1, 0] + a2 * rot[2, 0]
            py = a0 * rot[0, 1] + a1 * rot[1, 1] + a2 * rot[2, 1]
            pz = a0 * rot[0, 2] + a1 * rot[1, 2] + a2 * rot[2, 2]
            rho = math.sqrt(py * py + pz * pz)
            if rho - r - cap >= tol:
                continue
            g0 = -np.inf
            a = 0.0
            if sloped:
                th_rough = _atan2_rough(-py, -pz)
                fx = (px - x0) * sx
                ft = (th_rough - t0) * st
                if (fx >= -lay) and (fx < nx - 1 + lay) and (ft >= -lay) and (ft < nt - 1 + lay):
                    ix = math.floor(fx)
                    it = math.floor(ft)
                    base = (int(ix) + lay) * row + (int(it) + lay)
                    u = fx - ix
                    w = ft - it
                    ra = flat[base] + u * (flat[base + row] - flat[base])
                    rb = flat[base + 1] + u * (flat[base + row + 1] - flat[base + 1])
                    g0 = rho - (ra + w * (rb - ra)) - slope_t * ROUGH_ATAN2_ERROR_RAD
                else:
                    dth = abs(th_rough - th_c) + ROUGH_ATAN2_ERROR_RAD
                    g0 = rho - r_c - slope_x * abs(px - x_c) - slope_t * dth
                g0 -= BALL_SLACK_MM
                ratio = r / rho
                a = 1.0 + slope_x + slope_t / (rho * math.sqrt(1.0 - ratio * ratio))
                if g0 - a * r - slope_t * turn >= tol:
                    continue
            out_idx[count] = order[s]
            out_coef[count, 0] = g0
            out_coef[count, 1] = a
            out_coef[count, 2] = slope_t if sloped else 0.0
            out_coef[count, 3] = slope_t if sloped else np.inf
            count += 1
    counts[0] = tested
    counts[1] = leaves
    return count


@_njit
def _motion(state, rot, org):
    """(D mm, df rad): a bound on how far pose (rot, org) moved every node since the pose
    of a super-band's ``state`` (``_cached_band``) in the frame without the flexion, and
    the flexion's turn since. q_i - q0_i = (A - A0)^T (x_i - c) + (t - t0), and ||A - A0||
    (spectral norm) = 2 sin(phi / 2) = sqrt(3 - trace(A0^T A)) for the rotation A0^T A by
    phi; the slacks cover the rounding.
    """
    fr = np.empty(13)
    _frame(rot, org, state[13:16], fr)
    trace = 0.0
    for k in range(9):
        trace += state[k] * fr[k]
    dt0, dt1, dt2 = fr[9] - state[9], fr[10] - state[10], fr[11] - state[11]
    moved = (
        math.sqrt(max(3.0 - trace, 0.0) + FRAME_TRACE_SLACK) * state[16]
        + math.sqrt(dt0 * dt0 + dt1 * dt1 + dt2 * dt2)
        + FRAME_SLACK_MM
    )
    return moved, fr[12] - state[12]


@_njit
def _cached_band(
    idx, pts, coef, state, rot, org, margin, flat, colmax, grid, nx, nt, lay, out, counts
):
    """``_band`` from a super-band (``_super_band``) when the pose is within its window.

    idx (k,) the super-band's node indices (sorted), pts (k, 3) their positions, coef
    (k, 4) their bounds; state (20,): the super-band pose's ``_frame`` (13), the nodes'
    bounding-ball centre (3) and radius (mm), grow (mm), turn_lo, turn_hi (rad). The
    flexion-free frame moved every node by at most D = ||A - A0|| radius + |t - t0| and
    the flexion turned by f - f0: outside [-turn_lo, turn_hi] or D > grow, returns -1 (no
    answer). Otherwise a node whose bound g0 - a D - b |df| is at least the margin is out
    (every node off the super-band is, by construction); the others get ``_band``'s
    per-node test (rough angle within the slope bound of the reach, else the exact
    bilinear gap), so the band is ``_band``'s node for node. out (k,) int64: the band,
    sorted; counts (2,) out: nodes tested (past the bound), exact tests. Returns the count.
    """
    moved, turned = _motion(state, rot, org)
    if not (
        moved <= state[17]
        and turned >= -state[18] + FRAME_SLACK_RAD
        and turned <= state[19] - FRAME_SLACK_RAD
    ):
        return -1
    turned = abs(turned) + FRAME_SLACK_RAD
    x0, sx, t0, st = grid[0], grid[1], grid[2], grid[3]
    row = nt + 2 * lay
    err = ROUGH_ATAN2_ERROR_RAD * st
    tol = margin + BALL_SLACK_MM
    count = 0
    tested = 0
    exact = 0
    for j in range(idx.shape[0]):
        if coef[j, 0] - coef[j, 1] * moved - coef[j, 2] * turned >= tol:
            continue
        tested += 1
        a0 = pts[j, 0] - org[0]
        a1 = pts[j, 1] - org[1]
        a2 = pts[j, 2] - org[2]
        px = a0 * rot[0, 0] + a1 * rot[1, 0] + a2 * rot[2, 0]
        py = a0 * rot[0, 1] + a1 * rot[1, 1] + a2 * rot[2, 1]
        pz = a0 * rot[0, 2] + a1 * rot[1, 2] + a2 * rot[2, 2]
        fx = (px - x0) * sx
        if not ((fx >= -lay) and (fx < nx - 1 + lay)):
            continue
        ix = int(math.floor(fx))
        rho = math.sqrt(py * py + pz * pz)
        if rho - colmax[ix + lay] >= margin:
            continue
        slope_t = coef[j, 3]
        if slope_t < np.inf:
            # as in ``_band``: the rough and the exact angle both lie in the reach, over
            # which the field is continuous with |dr/dtheta| <= slope_t
            th_rough = _atan2_rough(-py, -pz)
            ft_rough = (th_rough - t0) * st
            lo = int(math.floor(ft_rough - err))
            hi = int(math.floor(ft_rough + err))
            if lo >= -lay and hi < nt - 1 + lay:
                it = math.floor(ft_rough)
                base = (ix + lay) * row + (int(it) + lay)
                u = fx - ix
                w = ft_rough - it
                a = flat[base] + u * (flat[base + row] - flat[base])
                b = flat[base + 1] + u * (flat[base + row + 1] - flat[base + 1])
                g_rough = rho - (a + w * (b - a))
                spread = slope_t * ROUGH_ATAN2_ERROR_RAD + BALL_SLACK_MM
                if g_rough - spread >= margin:
                    continue
                if g_rough + spread < margin:
                    out[count] = idx[j]
                    count += 1
                    continue
        exact += 1
        if _exact_below(py, pz, fx, ix, rho, flat, row, lay, t0, st, nt, margin):
            out[count] = idx[j]
            count += 1
    counts[0] = tested
    counts[1] = exact
    return count


@_njit
def _pose(q, origin, medial_sign, rot, org, basis):
    """``simulator.pose_transform`` and ``simulator._motion_basis`` of pose q, in place.

    q : (6,) flexion, vv, ie (rad), ml, ap, si (mm); rot = Rz(s ie) Ry(vv) Rx(flexion),
    org = origin + (ml, ap, si); basis (6, 6): column j the rigid motion per unit q_j.
    """
    cf, sf = math.cos(q[0]), math.sin(q[0])
    cv, sv = math.cos(q[1]), math.sin(q[1])
    a = medial_sign * q[2]
    ci, si = math.cos(a), math.sin(a)
    # Rz Ry
    zy = np.empty((3, 3))
    zy[0, 0], zy[0, 1], zy[0, 2] = ci * cv, -si, ci * sv
    zy[1, 0], zy[1, 1], zy[1, 2] = si * cv, ci, si * sv
    zy[2, 0], zy[2, 1], zy[2, 2] = -sv, 0.0, cv
    for r in range(3):
        rot[r, 0] = zy[r, 0]
        rot[r, 1] = zy[r, 1] * cf + zy[r, 2] * sf
        rot[r, 2] = -zy[r, 1] * sf + zy[r, 2] * cf
    org[0] = origin[0] + q[3]
    org[1] = origin[1] + q[4]
    org[2] = origin[2] + q[5]
    basis[:, :] = 0.0
    for r in range(3):
        basis[3 + r, 0] = zy[r, 0]
    basis[3, 1], basis[4, 1], basis[5, 1] = -si, ci, 0.0
    basis[5, 2] = medial_sign
    basis[0, 3] = basis[1, 4] = basis[2, 5] = 1.0


@_njit
def _project(basis, gen, kc, out_g, out_k):
    """out_g = B^T gen (6,), out_k = B^T kc B (6, 6): the loads on the pose coordinates."""
    for i in range(6):
        acc = 0.0
        for a in range(6):
            acc += basis[a, i] * gen[a]
        out_g[i] = acc
    tmp = np.zeros((6, 6))
    for a in range(6):
        for j in range(6):
            acc = 0.0
            for c in range(6):
                acc += kc[a, c] * basis[c, j]
            tmp[a, j] = acc
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for a in range(6):
                acc += basis[a, i] * tmp[a, j]
            out_k[i, j] = acc


def field_grid(field) -> tuple:
    """The FemoralField's grid constants as the kernels take them (cached on the field)."""
    cached = getattr(field, "_kernel_grid", None)
    if cached is not None:
        return cached
    nx, nt = field.radius.shape
    grid = np.array(
        [
            field.x[0],
            (nx - 1) / (field.x[-1] - field.x[0]),
            field.theta[0],
            (nt - 1) / (field.theta[-1] - field.theta[0]),
            field.x[1] - field.x[0],
            field.theta[1] - field.theta[0],
        ]
    )
    from adaptive_wear.foundation import EDGE_LAYERS

    lay = int(EDGE_LAYERS)
    padded = field._flat.reshape(nx + 2 * lay, nt + 2 * lay)
    filled = np.where(np.isnan(padded), -np.inf, padded)
    # largest corner radius of every cell (indexed by its first corner)
    cellmax = np.full(padded.shape, -np.inf)
    cellmax[:-1, :-1] = np.maximum(
        np.maximum(filled[:-1, :-1], filled[1:, :-1]), np.maximum(filled[:-1, 1:], filled[1:, 1:])
    )
    colmax = cellmax.max(axis=1)
    rows, cols = -(-padded.shape[0] // TILE), -(-padded.shape[1] // TILE)
    tiles = np.full((rows * TILE, cols * TILE), -np.inf)
    tiles[: padded.shape[0], : padded.shape[1]] = cellmax
    tilemax = tiles.reshape(rows, TILE, cols, TILE).max(axis=(1, 3))
    # per cell: largest corner radius, largest |dr/dx| and |dr/dtheta| of the bilinear
    # patch (its edges' differences; +inf with a missing corner: no continuity to use)
    r00, r10, r01, r11 = padded[:-1, :-1], padded[1:, :-1], padded[:-1, 1:], padded[1:, 1:]
    cells = np.full(padded.shape + (3,), -np.inf)
    cells[..., 1:] = np.inf
    cells[..., 0] = cellmax
    with np.errstate(invalid="ignore"):
        sx = np.maximum(np.abs(r10 - r00), np.abs(r11 - r01)) / abs(grid[4])
        st = np.maximum(np.abs(r01 - r00), np.abs(r11 - r10)) / abs(grid[5])
    cells[:-1, :-1, 1] = np.where(np.isnan(sx), np.inf, sx)
    cells[:-1, :-1, 2] = np.where(np.isnan(st), np.inf, st)
    bounds = (colmax, tilemax, *_pyramid(cells))
    cached = (field._flat, field._wall_cell, grid, int(nx), int(nt), lay, bounds)
    object.__setattr__(field, "_kernel_grid", cached)
    return cached


def _subset(nodes, w):
    """The NodeSet of the positions w within ``nodes``."""
    return type(nodes)(
        index=nodes.index[w],
        positions=nodes.positions[w],
        normals=nodes.normals[w],
        areas=nodes.areas[w],
        thickness=nodes.thickness[w],
    )


def _pyramid(cells: np.ndarray):
    """Max pyramid of (P, Q, 3) per-cell bounds: level l (2^l x 2^l cells a block), to 1 x 1.

    Returns (values (m, 3) float32 packed flat, rounded up, offsets (levels,) int64, shapes
    (levels, 2) int64).
    """
    levels = [cells]
    while levels[-1].shape[:2] != (1, 1):
        a = levels[-1]
        rows, cols = -(-a.shape[0] // 2), -(-a.shape[1] // 2)
        even = np.full((2 * rows, 2 * cols, 3), -np.inf)
        even[: a.shape[0], : a.shape[1]] = a
        levels.append(even.reshape(rows, 2, cols, 2, 3).max(axis=(1, 3)))
    shapes = np.array([a.shape[:2] for a in levels], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(shapes.prod(axis=1))[:-1]]).astype(np.int64)
    exact = np.concatenate([a.reshape(-1, 3) for a in levels])
    # float32 (half the memory: 9 MB for the 40k demo's field), rounded up: still bounds
    low = exact.astype(np.float32)
    low = np.where(low < exact, np.nextafter(low, np.float32(np.inf)), low)
    return np.ascontiguousarray(low), offsets, shapes


@_njit
def _balls_of(spos, starts, out):
    """out (m, 4): centre (mm) and radius (mm) of a ball around each range of spos (n, 3).

    starts : (m + 1,) range boundaries. The centre is the middle of the range's bounding
    box, the radius the largest distance of its points from it (numpy's arithmetic of
    ``_balls``: the same bits).
    """
    for j in range(starts.shape[0] - 1):
        lo, hi = starts[j], starts[j + 1]
        for a in range(3):
            mn = spos[lo, a]
            mx = spos[lo, a]
            for s in range(lo + 1, hi):
                mn = min(mn, spos[s, a])
                mx = max(mx, spos[s, a])
            out[j, a] = 0.5 * (mn + mx)
        rad = 0.0
        for s in range(lo, hi):
            d0 = spos[s, 0] - out[j, 0]
            d1 = spos[s, 1] - out[j, 1]
            d2 = spos[s, 2] - out[j, 2]
            rad = max(rad, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
        out[j, 3] = rad


def _balls(spos: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """(m, 4) centre (mm) and radius (mm) of a ball around each range of spos (n, 3).

    starts : (m + 1,) range boundaries. The centre is the middle of the range's bounding
    box, the radius the largest distance of its points from it.
    """
    if AVAILABLE:
        out = np.empty((len(starts) - 1, 4))
        _balls_of(np.ascontiguousarray(spos, dtype=float), np.asarray(starts, np.int64), out)
        return out
    heads = starts[:-1]
    centre = 0.5 * (
        np.minimum.reduceat(spos, heads, axis=0) + np.maximum.reduceat(spos, heads, axis=0)
    )
    dist = np.sqrt(((spos - np.repeat(centre, np.diff(starts), axis=0)) ** 2).sum(axis=1))
    return np.ascontiguousarray(np.column_stack([centre, np.maximum.reduceat(dist, heads)]))


def _index_order_numpy(pos, side):
    """(order (n,), leaf_start, block_start) of ``band_index``: nodes sorted by block (x,
    y, z), then leaf (x, y, z) within it, ties in node order (``_index_order``'s order)."""
    n = len(pos)
    cell = np.floor(pos / side).astype(np.int64)
    block = cell // BLOCK_LEAVES
    # np.lexsort sorts by its last key first: blocks, then the leaves within a block
    order = np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0], block[:, 2], block[:, 1], block[:, 0]))
    sc, sb = cell[order], block[order]
    first = np.ones(n, dtype=bool)
    first[1:] = (sc[1:] != sc[:-1]).any(axis=1)
    leaf_start = np.append(np.flatnonzero(first), n).astype(np.int64)
    lb = sb[leaf_start[:-1]]
    first_leaf = np.ones(len(lb), dtype=bool)
    first_leaf[1:] = (lb[1:] != lb[:-1]).any(axis=1)
    block_start = np.append(np.flatnonzero(first_leaf), len(lb)).astype(np.int64)
    return order.astype(np.int64), leaf_start, block_start


@_njit
def _index_order(pos, side):
    """``_index_order_numpy`` compiled: one stable sort of a packed (block, leaf) key
    (the order of its six-key lexsort) and the range boundaries in one pass. Returns
    (False, ...) when the packed keys would not fit an int64."""
    n = pos.shape[0]
    cell = np.empty((n, 3), dtype=np.int64)
    lo = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            c = np.int64(math.floor(pos[i, a] / side))
            cell[i, a] = c
            b = c // BLOCK_LEAVES
            lo[a] = min(lo[a], b)
            hi[a] = max(hi[a], b)
    per = BLOCK_LEAVES * BLOCK_LEAVES * BLOCK_LEAVES
    # key x n + node must fit an int64 (nodes metres apart would not): else the caller
    # falls back to the lexsort build
    room = float(per) * float(n)
    for a in range(3):
        room *= float(hi[a] - lo[a] + 1)
    if not room < 2.0**62:
        empty = np.zeros(0, dtype=np.int64)
        return False, empty, empty, empty
    key = np.empty(n, dtype=np.int64)
    for i in range(n):
        k = 0
        for a in range(3):
            k = k * (hi[a] - lo[a] + 1) + (cell[i, a] // BLOCK_LEAVES - lo[a])
        sub = 0
        for a in range(3):
            sub = sub * BLOCK_LEAVES + (cell[i, a] - BLOCK_LEAVES * (cell[i, a] // BLOCK_LEAVES))
        key[i] = k * per + sub
    # a stable argsort as one radix sort of key * n + node (distinct values, so ties in
    # node order): a few counting passes instead of numba's mergesort (1-2 ms at 10k)
    top = 0
    for i in range(n):
        key[i] = key[i] * n + i
        top = max(top, key[i])
    _radix_sort(key, top + 1)
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        order[i] = key[i] % n
        key[i] //= n
    leaf_start = np.empty(n + 1, dtype=np.int64)
    block_start = np.empty(n + 1, dtype=np.int64)
    leaves = 0
    blocks = 0
    for s in range(n):
        k = key[s]
        if s == 0 or k != key[s - 1]:
            if s == 0 or k // per != key[s - 1] // per:
                block_start[blocks] = leaves
                blocks += 1
            leaf_start[leaves] = s
            leaves += 1
    leaf_start[leaves] = n
    block_start[blocks] = leaves
    return True, order, leaf_start[: leaves + 1].copy(), block_start[: blocks + 1].copy()


@_njit
def _take_rows(a, rows, out):
    """out[i] = a[rows[i]] for (n, 3) a (numpy's fancy indexing of rows: 40-50 µs for 1k
    rows, a hundred times the copy)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        out[i, 0] = a[r, 0]
        out[i, 1] = a[r, 1]
        out[i, 2] = a[r, 2]


def band_index(foundation) -> tuple:
    """The band search's spatial index of the foundation's nodes (built once, cached).

    Nodes are binned in cubes ("leaves") of side sqrt(LEAF_NODES) node spacings (the
    spacing is the root of the median node area), and leaves in cubes of BLOCK_LEAVES^3
    leaves ("blocks"); both carry a bounding ball. Returns (spos (n, 3) positions in index
    order, order (n,) their node indices, leaf_start (leaves + 1,), leaf_ball (leaves, 4),
    block_start (blocks + 1,) ranges of leaves, block_ball (blocks, 4)).

    A cycle makes a new Foundation (``CycleModel.foundation``), so this runs once a cycle:
    one stable argsort of a packed (block, leaf) key instead of a six-key lexsort (the same
    order), and the balls in a compiled pass (5-8 ms -> about 1 ms at 10k nodes).
    """
    cached = getattr(foundation, "_band_index", None)
    pos = foundation.positions
    if cached is not None and cached[0] is pos:
        return cached[1]
    n = len(pos)
    areas = np.asarray(foundation.areas, float)
    spacing = float(np.sqrt(np.median(areas))) if n else 1.0
    side = spacing * np.sqrt(LEAF_NODES) if spacing > 0 else 1.0
    # cells on a grid anchored at the origin: the leaves of a node do not depend on others
    fits = False
    if AVAILABLE and n:
        cpos = np.ascontiguousarray(pos, dtype=float)
        fits, order, leaf_start, block_start = _index_order(cpos, side)
    if fits:
        spos = np.empty((n, 3))
        _take_rows(cpos, order, spos)
    else:
        order, leaf_start, block_start = _index_order_numpy(pos, side)
        spos = np.ascontiguousarray(pos[order])
    if n:
        leaf_ball = _balls(spos, leaf_start)
        block_ball = _balls(spos, leaf_start[block_start])
    else:
        leaf_ball = block_ball = np.zeros((0, 4))
    index = (spos, order.astype(np.int64), leaf_start, leaf_ball, block_start, block_ball)
    foundation._band_index = (pos, index)
    return index


def gap_lipschitz(field) -> float:
    """Largest |grad g| of the gap g = rho - r(x, theta) where g >= 0 (cached on the field).

    |grad g|^2 = 1 + (dr/dx)^2 + (dr/dtheta / rho)^2 (e_rho, e_x, e_theta orthonormal). On
    a bilinear cell |dr/dx| and |dr/dtheta| are at most its largest edge differences over
    the cell size, and g >= 0 means rho >= r >= the cell's smallest corner radius, so
    sqrt(1 + s_x^2 + (s_t / r_min)^2) bounds |grad g| there; the largest over the cells
    with four corners (the surface and its edge walls, ``foundation.EDGE_WALL_SLOPE``) is
    returned, rounded up by 1e-9 relative (+inf if a cell's smallest corner radius is not
    positive). A point whose gap drops from at least m to below 0 along a path through
    those cells travels at least m / (this) on it: ``CycleSolver._complete``'s skip rule.
    The demo's surface cells give 2.76 and its wall cells 3.73 (a wall corner falls along
    both x and theta, 2.5 a cell each).
    """
    cached = getattr(field, "_gap_lipschitz", None)
    if cached is not None:
        return cached
    from adaptive_wear.foundation import EDGE_LAYERS

    nx, nt = field.radius.shape
    lay = int(EDGE_LAYERS)
    padded = field._flat.reshape(nx + 2 * lay, nt + 2 * lay)
    r00, r10, r01, r11 = padded[:-1, :-1], padded[1:, :-1], padded[:-1, 1:], padded[1:, 1:]
    dx = abs(float(field.x[1] - field.x[0])) if nx > 1 else 1.0
    dt = abs(float(field.theta[1] - field.theta[0])) if nt > 1 else 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        sx = np.maximum(np.abs(r10 - r00), np.abs(r11 - r01)) / dx
        st = np.maximum(np.abs(r01 - r00), np.abs(r11 - r10)) / dt
        rmin = np.minimum(np.minimum(r00, r01), np.minimum(r10, r11))
        turn = np.where(rmin > 0.0, st / rmin, np.inf)
        lip = np.sqrt(1.0 + sx * sx + turn * turn)
    lip = lip[np.isfinite(sx) & np.isfinite(st)]
    value = float(lip.max(initial=1.0)) * (1.0 + 1e-9)
    object.__setattr__(field, "_gap_lipschitz", value)
    return value


#: False: every ``band`` call is a fresh ``band_search`` (no super-band kept).
BAND_CACHE = False
#: The window of a super-band (``_BandCache``): how far its pose's flexion-free frame may
#: move the nodes (mm) and its flexion turn (rad, ahead in the direction the flexion last
#: moved, and back) before a query needs a new one. Speed only: every answer is exact.
SUPER_BAND_GROW_MM = 0.05
SUPER_BAND_TURN_AHEAD_RAD = math.radians(0.3)
SUPER_BAND_TURN_BACK_RAD = math.radians(0.1)


class _BandCache:
    """The super-band of a foundation: the nodes that can come within the margin while the
    pose stays in a window about the pose it was found at (``_super_band``), so that a
    query in the window tests only them (``_cached_band``) and gets the band a fresh
    search gives. Kept on the foundation; refreshed at the query's pose when the query
    leaves the window or asks for a larger margin. ``refreshes`` and ``answers`` count
    the super-bands found and the queries answered from one.
    """

    def __init__(self, foundation):
        self.positions = foundation.positions
        self.field = foundation.field
        self.index = band_index(foundation)
        spos = self.index[0]
        n = len(spos)
        self.out_idx = np.empty(n, dtype=np.int64)
        self.out_coef = np.empty((n, 4))
        self.out = np.empty(n, dtype=np.int64)
        pos = np.asarray(foundation.positions, float)
        if n:
            self.centre = 0.5 * (pos.min(axis=0) + pos.max(axis=0))
            reach = float(np.sqrt(((pos - self.centre) ** 2).sum(axis=1)).max())
        else:
            self.centre, reach = np.zeros(3), 0.0
        # rounding of the distances, far below any window
        self.radius = reach * (1.0 + 1e-12) + FRAME_SLACK_MM
        self.margin = -np.inf
        self.state = None
        self.idx = self.pts = self.coef = None
        self.last_turn = 0.0
        self.last_flexion = None
        self.refreshes = 0
        self.answers = 0
        self.tally = np.zeros(2, dtype=np.int64)

    def valid_for(self, foundation) -> bool:
        return self.positions is foundation.positions and self.field is foundation.field

    def query(self, rot, org, margin):
        """The band from the super-band, or None when the pose is outside its window."""
        if self.state is None or not margin <= self.margin:
            return None
        flat, _, grid, nx, nt, lay, (colmax, *_) = field_grid(self.field)
        k = _cached_band(
            self.idx,
            self.pts,
            self.coef,
            self.state,
            rot,
            org,
            margin,
            flat,
            colmax,
            grid,
            nx,
            nt,
            lay,
            self.out,
            self.tally,
        )
        if k < 0:
            return None
        self.answers += 1
        return self.out[:k].copy()

    def refresh(self, rot, org, margin):
        """A new super-band about pose (rot, org), for margins up to the largest asked."""
        self.margin = max(self.margin, margin)
        frame = np.empty(13)
        _frame(rot, org, self.centre, frame)
        if self.last_flexion is not None:
            self.last_turn = frame[12] - self.last_flexion
        self.last_flexion = frame[12]
        # the window's turn reaches further in the direction the flexion last moved
        ahead, back = SUPER_BAND_TURN_AHEAD_RAD, SUPER_BAND_TURN_BACK_RAD
        turn_lo, turn_hi = (back, ahead) if self.last_turn >= 0.0 else (ahead, back)
        # a window at least the checks' rounding allowances wide holds its own pose
        grow = max(SUPER_BAND_GROW_MM, 1e5 * FRAME_SLACK_MM)
        turn_lo, turn_hi = max(turn_lo, 1e3 * FRAME_SLACK_RAD), max(turn_hi, 1e3 * FRAME_SLACK_RAD)
        flat, _, grid, nx, nt, lay, (colmax, _, pyramid, offsets, shapes) = field_grid(self.field)
        spos, order, leaf_start, leaf_ball, block_start, block_ball = self.index
        counts = np.zeros(2, dtype=np.int64)
        k = _super_band(
            spos,
            order,
            leaf_start,
            leaf_ball,
            block_start,
            block_ball,
            rot,
            org,
            float(self.margin),
            grow,
            turn_lo,
            turn_hi,
            flat,
            colmax,
            grid,
            nx,
            nt,
            lay,
            pyramid,
            offsets,
            shapes,
            self.out_idx,
            self.out_coef,
            counts,
        )
        by_node = np.argsort(self.out_idx[:k], kind="stable")
        self.idx = np.ascontiguousarray(self.out_idx[:k][by_node])
        self.coef = np.ascontiguousarray(self.out_coef[:k][by_node])
        self.pts = np.ascontiguousarray(np.asarray(self.positions, float)[self.idx])
        self.state = np.concatenate(
            [frame, self.centre, [self.radius, grow, turn_lo, turn_hi]]
        ).astype(float)
        self.refreshes += 1


def band_cache(foundation) -> _BandCache:
    """The foundation's ``_BandCache`` (made on first use, remade if its nodes changed)."""
    cache = getattr(foundation, "_band_cache", None)
    if cache is None or not cache.valid_for(foundation):
        cache = _BandCache(foundation)
        foundation._band_cache = cache
    return cache


def band(foundation, rotation, origin, margin_mm: float, *, counts: dict | None = None):
    """(k,) sorted indices of the nodes with a gap below ``margin_mm``: ``Foundation.candidates``.

    Answered from the foundation's super-band (``_BandCache``) when the pose is within its
    window, else by a new super-band at this pose; the band is ``band_search``'s node for
    node either way. With ``counts`` (or BAND_CACHE False) a fresh ``band_search``.
    """
    if counts is not None or not BAND_CACHE:
        return band_search(foundation, rotation, origin, margin_mm, counts=counts)
    rot = np.ascontiguousarray(rotation, dtype=float)
    org = np.ascontiguousarray(origin, dtype=float)
    margin = float(margin_mm)
    cache = band_cache(foundation)
    found = cache.query(rot, org, margin)
    if found is None:
        cache.refresh(rot, org, margin)
        found = cache.query(rot, org, margin)
    if found is None:  # pragma: no cover - a window always holds its own pose
        found = band_search(foundation, rot, org, margin)
    return found


def band_search(foundation, rotation, origin, margin_mm: float, *, counts: dict | None = None):
    """(k,) sorted indices of the nodes with a gap below ``margin_mm``, a fresh search.

    counts : if a dict, filled with ``nodes_visited`` (nodes that got the per-node test),
    ``leaves_tested`` and ``blocks_tested`` (bounding balls tested) and ``exact_tests``
    (nodes that needed the exact angle, libm's atan2) of this search.
    """
    flat, _, grid, nx, nt, lay, (colmax, tilemax, pyramid, offsets, shapes) = field_grid(
        foundation.field
    )
    spos, order, leaf_start, leaf_ball, block_start, block_ball = band_index(foundation)
    scratch = getattr(foundation, "_band_scratch", None)
    if scratch is None or len(scratch) != len(spos):
        scratch = np.empty(len(spos), dtype=np.int64)
        foundation._band_scratch = scratch
    tally = np.zeros(4, dtype=np.int64)
    found = _band(
        spos,
        order,
        leaf_start,
        leaf_ball,
        block_start,
        block_ball,
        np.ascontiguousarray(rotation, dtype=float),
        np.ascontiguousarray(origin, dtype=float),
        float(margin_mm),
        flat,
        colmax,
        tilemax,
        pyramid,
        offsets,
        shapes,
        grid,
        nx,
        nt,
        lay,
        scratch,
        tally,
    ).copy()
    if counts is not None:
        counts.update(
            nodes_visited=int(tally[0]),
            leaves_tested=int(tally[1]),
            blocks_tested=int(tally[2]),
            exact_tests=int(tally[3]),
        )
    return found


@_njit
def _gather_nodes(index, positions, normals, areas, thickness, pos, nrm, area, thick):
    for i in range(index.shape[0]):
        j = index[i]
        for a in range(3):
            pos[i, a] = positions[j, a]
            nrm[i, a] = normals[j, a]
        area[i] = areas[j]
        thick[i] = thickness[j]


def gather(foundation, index) -> tuple:
    """(positions (k, 3) mm, normals (k, 3), areas (k,) mm^2, thickness (k,) mm) of the
    nodes ``index`` (k,): ``Foundation.nodes``' arrays in one compiled pass (numpy's fancy
    indexing of (n, 3) rows took 40-50 µs for a 1k-node band, the copy a few)."""
    index = np.ascontiguousarray(index, dtype=np.int64)
    k = len(index)
    out = (np.empty((k, 3)), np.empty((k, 3)), np.empty(k), np.empty(k))
    _gather_nodes(
        index,
        np.ascontiguousarray(foundation.positions, dtype=float),
        np.ascontiguousarray(foundation.normals, dtype=float),
        np.ascontiguousarray(foundation.areas, dtype=float),
        np.ascontiguousarray(foundation.thickness, dtype=float),
        *out,
    )
    return out


def pose(q, origin, medial_sign):
    """(rotation (3, 3), origin (3,), motion basis (6, 6)) of pose q: see ``_pose``."""
    rot, org, basis = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    _pose(np.asarray(q, float), np.asarray(origin, float), float(medial_sign), rot, org, basis)
    return rot, org, basis


def project(basis, gen, kc):
    """(B^T gen (6,), B^T kc B (6, 6))."""
    out_g, out_k = np.empty(6), np.empty((6, 6))
    _project(basis, gen, kc, out_g, out_k)
    return out_g, out_k


#: ``_work`` allocates room for this many times the band's nodes, so that the next bands,
#: of about the same size, reuse the memory (fresh pages fault on first touch).
BAND_ROOM = 1.5


def _work(foundation, k: int) -> tuple:
    """Scratch arrays of ``loads`` for k nodes, kept on the foundation between evaluations
    (a step's evaluations share the band): pose_T, the two Newton states (6, k), cell
    (3, k), corners (4, k), base (k,) int, walled flags (k,) bool, walled nodes (k,) int,
    the rows of the states that arctan2 takes and writes (y, z of state 0, of state 1) and
    the (7,) int64 scratch of ``numpy_atan2.arctan2_into``, ``_contact``'s tables
    (``_table_size``), the (3, 3) slip map R R0^T, and the (k,) int scratch of the
    walled nodes' rows (``wall_kernel.evaluate``).

    Rows of k values (structure of arrays), each block contiguous: the Newton loops run
    along contiguous rows, which LLVM vectorises.
    """
    work = getattr(foundation, "_kernel_work", None)
    if work is not None and work[0] == k:
        return work[1]
    room = getattr(foundation, "_kernel_work_room", None)
    if room is None or room[0] < k:
        n = max(int(k * BAND_ROOM), 16)
        room = (n, np.empty(25 * n), np.empty(3 * n, dtype=np.int64), np.empty(n, np.bool_))
        room += (np.empty(_table_size(n)),)
        foundation._kernel_work_room = room
    _, flt, ints, flags, _ = room
    blocks, start = [], 0
    for rows in (6, 6, 6, 3, 4):
        blocks.append(flt[start : start + rows * k].reshape(rows, k))
        start += rows * k
    pose_T, s0, s1, cell, corners = blocks
    atan = (s0[1], s0[2], s1[1], s1[2])
    ptrs = np.zeros(7, dtype=np.int64)
    work = (pose_T, s0, s1, cell, corners, ints[:k], flags[:k], ints[k : 2 * k], atan, ptrs)
    work += (room[4], np.empty((3, 3)), ints[2 * k : 3 * k])
    foundation._kernel_work = (k, work)
    return work


_NO_INDEX = np.zeros(0, dtype=np.int64)
_NO_DEPTH = np.zeros(0)
_NO_NORMAL = np.zeros((0, 3))


def loads(foundation, rotation, origin, nodes, prev, mu: float, eps_mm: float):
    """(pressure (k,), dp_dd (k,), depth (k,), gen (6,), stiffness (6, 6)) at a pose.

    gen is (force N, moment N mm about the femoral origin) on the femur, tibial frame;
    prev : (rotation, origin) of the femur at the previous step (friction slip). The
    stiffness is d(gen)/d(rigid motion of the femur), the friction's with the femur's turn
    since the previous step (``simulator._friction_stiffness`` with ``turn``). One compiled
    call (``_evaluate``; the pieces with numpy's arctan2 from Python between them when
    ``numpy_atan2.loop()`` is None); nodes under an edge wall get the reference root
    search. The five arrays are views of one new buffer (one allocation a call).
    """
    flat, wall_cell, grid, nx, nt, lay, _ = field_grid(foundation.field)
    # plain arguments, no numpy call that is not needed: each costs about a microsecond,
    # and an evaluation is a few hundred (the poses come from ``pose``: float arrays)
    rot, org = rotation, origin
    rot0, org0 = prev
    modulus, log_law = float(foundation.modulus), foundation.law == "log"
    k = len(nodes.positions)
    work = _work(foundation, k)
    pose_T, s0, s1, cell, corners, base, walled_n, walled, atan, ptrs, table = work[:11]
    y0, z0, y1, z1 = atan
    atan2 = (_ATAN2[0] if _ATAN2 else _atan2_loop()) if USE_NUMPY_LOOP else None
    slip_in_kernel = atan2 is not None and (_SLIP_OK[0] if _SLIP_OK else _slip_ok())
    # numpy's product, the reference path's rounding (or the kernel's: the same bits)
    slip_map = work[11] if slip_in_kernel else rot @ rot0.T
    buf = np.empty(3 * k + 42)
    d, pressure, dp = buf[:k], buf[k : 2 * k], buf[2 * k : 3 * k]
    gen, kc = buf[3 * k : 3 * k + 6], buf[3 * k + 6 :].reshape(6, 6)
    pos, nrm = nodes.positions, nodes.normals
    walls = None
    if atan2 is not None and USE_WALLS_IN_KERNEL:
        walls = _WALLS[0] if _WALLS else _walls()
    if walls is not None:
        # the walled nodes' root search inside the same compiled call (the same outputs)
        nw = walls.evaluate(
            pos, nrm, nodes.areas, nodes.thickness, rot, org, slip_map, rot0, slip_in_kernel,
            org0, modulus, log_law, float(mu), float(eps_mm), flat, wall_cell, grid, nx, nt,
            lay, *atan2,
            pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table, d, pressure, dp,
            walled, gen, kc, walls._tables(foundation.field, 2)[2], work[12],
        )  # fmt: skip
    elif atan2 is not None:
        nw = _evaluate(
            pos, nrm, nodes.areas, nodes.thickness, rot, org, slip_map, rot0, slip_in_kernel,
            org0, modulus, log_law, float(mu), float(eps_mm), flat, wall_cell, grid, nx, nt,
            lay, *atan2,
            pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table, d, pressure, dp,
            walled, gen, kc,
        )  # fmt: skip
    else:
        field = (flat, wall_cell, grid, nx, nt, lay)
        _to_femoral(pos, nrm, rot, org, pose_T, s0, walled_n)
        # numpy's vectorised arctan2 between the compiled passes; a state's row 1 holds -y
        # on the way in and the angle on the way out
        np.arctan2(y0, z0, out=y0)
        _newton(pose_T, s0, s1, cell, base, corners, walled_n, *field)
        np.arctan2(y1, z1, out=y1)
        _newton(pose_T, s1, s0, cell, base, corners, walled_n, *field)
        args = (s0, walled_n, pos, nrm, nodes.areas, nodes.thickness, rot, org, slip_map)
        args += (org0, modulus, log_law, float(mu), float(eps_mm))
        out = (d, pressure, dp, walled, gen, kc, table)
        nw = _contact(*args, _NO_INDEX, _NO_DEPTH, _NO_NORMAL, *out)
    if nw:
        # again with the reference root search's depths and normals at those nodes
        w = walled[:nw].copy()
        dw, nuw = foundation.penetration(rotation, origin, _subset(nodes, w))
        fixed = np.full(k, -1, dtype=np.int64)
        fixed[w] = np.arange(nw)
        args = (s0, walled_n, pos, nrm, nodes.areas, nodes.thickness, rot, org, slip_map)
        args += (org0, modulus, log_law, float(mu), float(eps_mm))
        out = (d, pressure, dp, walled, gen, kc, table)
        _contact(*args, fixed, dw, np.ascontiguousarray(nuw), *out)
    return pressure, dp, d, gen, kc


#: ``wall_kernel`` when its fused frame changes hold (``_fused_ok``): ``loads`` then calls
#: ``wall_kernel.evaluate`` (the walled nodes' root search in the same compiled call);
#: USE_WALLS_IN_KERNEL False keeps ``_evaluate`` and the fallback from Python (tests).
#: The compiled step loop (``CycleSolver``, ``step_kernel``) reads the same three names.
_WALLS: list = []
USE_WALLS_IN_KERNEL = True


def _walls():
    from adaptive_wear import wall_kernel

    found = wall_kernel if wall_kernel._fused_ok() else None
    _WALLS.append(found)
    return found


#: numpy's arctan2 loop for ``_evaluate`` (``numpy_atan2.loop()``), found on first use;
#: USE_NUMPY_LOOP False keeps the separate calls with np.arctan2 from Python (tests).
_ATAN2: list = []
USE_NUMPY_LOOP = True


def _atan2_loop():
    found = numpy_atan2.loop()
    _ATAN2.append(found)
    return found


#: False routes every evaluation through the numpy reference path (tests, benchmarks).
ENABLED = True


def enabled() -> bool:
    """True when the solver uses the compiled kernel and the contact-band culling."""
    return AVAILABLE and ENABLED


class reference_path:
    """Context manager: the numpy reference path (no kernel, no band culling) inside it."""

    def __enter__(self):
        global ENABLED
        self._was = ENABLED
        ENABLED = False
        return self

    def __exit__(self, *exc):
        global ENABLED
        ENABLED = self._was
        return False

"""Compiled ``Foundation.penetration``: the plain Newton iterations and the root search near
the femoral field's edge walls.

The numpy reference (``Foundation.penetration`` and ``Foundation._to_root``) does two plain
Newton iterations along the insert normals, then, for nodes whose field cell touches an
edge wall, a bracketed, safeguarded Newton search of the exit from the femur, up to
``EDGE_ITERATIONS`` evaluations of the field. ``contact_kernel.loads`` calls it for the
one to four nodes of an evaluation that are under a wall, where its cost (about a dozen
numpy calls per evaluation of the field, 1-2 ms a call) was call overhead only.

This module does the same arithmetic in the same order, node by node, in one compiled
function driven as a small state machine (``_stage``): each call consumes the sagittal
angles of the points it asked for at its previous call and writes the next points. The
angles themselves come from numpy's vectorised ``arctan2``, called between the stages on
exactly the points the reference evaluates: on this machine it rounds differently from
libm's ``atan2`` (what numba calls) in about 7 % of the points (1 ulp), while numpy's
``sin``, ``cos``, ``hypot`` and ``sqrt`` equal libm's. With it, the depths and femoral
normals are bit-identical to the reference's (tests/test_wall_kernel.py). Everything else
follows the reference's order of operations: the points ``p - d m``, the bilinear
interpolation of ``FemoralField._cell`` / ``evaluate`` / ``gap``, the slopes as
left-to-right sums of three products (numpy's order for a reduction over 3 entries), the
iteration of every bracketed node until all of them have converged (a node that converged
early keeps iterating, as in the reference's vectorised loop), and the frame changes as
numpy's matrix products round them: OpenBLAS's kernels fuse the multiply-adds, in an
order that ``_rows_times`` repeats with LLVM's fma. That is checked once per process
against numpy's products (``_fused_ok``); where it does not hold (another BLAS), or the
pose is not a C-ordered float array, numpy's products run around the kernel instead.
Compiled with ``error_model="numpy"`` so that a zero slope gives inf or NaN as numpy
does, instead of raising.

Cost (docs/speed.md, "Walled-node root search compiled"): a call is one compiled set-up
and one compiled stage per evaluation of the field, each after one numpy arctan2, instead
of a dozen numpy calls per evaluation.

``evaluate`` is ``contact_kernel._evaluate`` with this root search inside the same compiled
call (``_walled_fixed``: the same stages, with numpy's own arctan2 loop called from compiled
code on the same points and lengths), so that an evaluation with nodes under a wall needs
neither the return to Python nor a second load pass (docs/speed.md, "Walled nodes inside
the compiled evaluation (issue 15, session 8)").
"""

from __future__ import annotations

import math
import threading

import numpy as np

from adaptive_wear import contact_kernel

numba = contact_kernel.numba

# stages of ``_stage`` (istate[0])
_START = 0
_PLAIN = 1
_BRACKET = 2
_SEARCH = 3
_FINAL = 4
_DONE = 5

# layout of the int work array: state, then four lists of k entries
_HEAD = 8
#: Calls with at most this many nodes ask for the angles of the bracket's points of every
#: node with the first plain iteration's (``_stage``): 8 angles a node, about the cost of
#: one round trip at this size; ``contact_kernel.loads`` passes one to four nodes.
SPECULATE_NODES = 32


def _njit(fn):
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")(fn)


def _njit_inline(fn):
    """``_njit``, inlined by numba into its callers: a call that passes the field's arrays
    costs their reference counts, more than the arithmetic (measured 600 against 230 ns a
    point)."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")(
        fn
    )


#: a * b + c rounded once (contact_kernel's LLVM fma intrinsic; a plain sum without numba)
_fma = contact_kernel._fma


@_njit_inline
def _rows_times(a0, a1, a2, r, transpose, one_row):
    """(a0, a1, a2) @ r, or @ r.T, as numpy's matrix product of a (k, 3) array by a (3, 3)
    one rounds it here (OpenBLAS): each entry fma(a2, r2j, fma(a1, r1j, a0 r0j)), except
    @ r.T of a single row (k = 1: numpy calls gemv), fma(a2, r2j, fma(a0, r0j, a1 r1j)).
    ``_fused_ok`` checks both against numpy's products before they are used."""
    if transpose:
        b00, b01, b02 = r[0, 0], r[1, 0], r[2, 0]
        b10, b11, b12 = r[0, 1], r[1, 1], r[2, 1]
        b20, b21, b22 = r[0, 2], r[1, 2], r[2, 2]
    else:
        b00, b01, b02 = r[0, 0], r[0, 1], r[0, 2]
        b10, b11, b12 = r[1, 0], r[1, 1], r[1, 2]
        b20, b21, b22 = r[2, 0], r[2, 1], r[2, 2]
    if transpose and one_row:
        return (
            _fma(a2, b20, _fma(a0, b00, a1 * b10)),
            _fma(a2, b21, _fma(a0, b01, a1 * b11)),
            _fma(a2, b22, _fma(a0, b02, a1 * b12)),
        )
    return (
        _fma(a2, b20, _fma(a1, b10, a0 * b00)),
        _fma(a2, b21, _fma(a1, b11, a0 * b01)),
        _fma(a2, b22, _fma(a1, b12, a0 * b02)),
    )


@_njit_inline
def _field_at(qx, qy, qz, th, flat, wall_cell, grid, nx, nt, lay):
    """g, grad g (femoral frame) and the edge-wall flag at one point.

    FemoralField._cell and FemoralField.evaluate for one point q with sagittal angle th
    (numpy's arctan2(-qy, -qz)). Returns (g (NaN off the grid), grad x, y, z, wall).
    """
    x0, sx, t0, st, dx, dt = grid[0], grid[1], grid[2], grid[3], grid[4], grid[5]
    row = nt + 2 * lay
    rho = math.hypot(qy, qz)
    fx = (qx - x0) * sx
    ft = (th - t0) * st
    inside = (fx >= -lay) and (fx < nx - 1 + lay) and (ft >= -lay) and (ft < nt - 1 + lay)
    if not inside:
        fx = 0.0
        ft = 0.0
    ix = math.floor(fx)
    it = math.floor(ft)
    base = (int(ix) + lay) * row + (int(it) + lay)
    r00 = flat[base]
    r01 = flat[base + 1]
    r10 = flat[base + row]
    r11 = flat[base + row + 1]
    u = fx - ix
    w = ft - it
    a = r00 + u * (r10 - r00)
    b = r01 + u * (r11 - r01)
    g = rho - (a + w * (b - a)) if inside else np.nan
    drdx = ((r10 - r00) + w * ((r11 - r01) - (r10 - r00))) / dx
    # np.maximum propagates NaN; max() need not, and a NaN rho gives a NaN sin anyway
    coef_t = (b - a) / (dt * (rho if (rho > 1e-9 or rho != rho) else 1e-9))
    sn = math.sin(th)
    cs = math.cos(th)
    return g, -drdx, coef_t * cs - sn, -cs - coef_t * sn, inside and wall_cell[base]


@_njit
def _start(pos, nrm, rot, org, fused, work, pts, istate, params):
    """Set up a penetration of k nodes; returns the number of points whose angles it needs.

    pos, nrm : (k, 3) tibial-frame node positions and normals, turned here into the femoral
    frame, p = (x - o) R and m = n R, with numpy's rounding (``_rows_times``) when fused;
    else they are p and m already (numpy's products, made by the caller). rot (3, 3),
    org (3,) : the pose. work, pts, istate, params : see ``_stage``. Returns -1, and does
    nothing, when fused and the rotation or the normals are not C-ordered float64 (numpy's
    products would take another BLAS path, or none).
    """
    k = pos.shape[0]
    if fused:
        c_rot = rot.strides[0] == 24 and rot.strides[1] == 8
        c_nrm = nrm.strides[1] == 8 and (nrm.strides[0] == 24 or k == 1)
        if not (c_rot and c_nrm):
            return -1
    p = work[: 3 * k].reshape((k, 3))
    m = work[3 * k : 6 * k].reshape((k, 3))
    for i in range(k):
        if fused:
            a = _rows_times(
                pos[i, 0] - org[0], pos[i, 1] - org[1], pos[i, 2] - org[2], rot, False, False
            )
            b = _rows_times(nrm[i, 0], nrm[i, 1], nrm[i, 2], rot, False, False)
            p[i, 0], p[i, 1], p[i, 2] = a[0], a[1], a[2]
            m[i, 0], m[i, 1], m[i, 2] = b[0], b[1], b[2]
        else:
            for j in range(3):
                p[i, j] = pos[i, j]
                m[i, j] = nrm[i, j]
    r = work[13 * k : 13 * k + 9]
    for a in range(3):
        for b in range(3):
            r[3 * a + b] = rot[a, b]
    istate[0] = _START
    istate[6] = k
    istate[7] = 1 if fused else 0
    return _stage(work, pts, istate, np.empty(0), np.empty(0, dtype=np.bool_), params)


@_njit
def _stage(work, pts, istate, flat, wall_cell, params):
    """One stage of the penetration; returns the number of points whose angles it needs next.

    work : (13 k + 9,) float, views of p, m (k, 3) femoral-frame node positions and normals;
    d (k,) out, depths mm; grad (k, 3) out, grad g at the nodes' final points, turned into
    the femoral unit normals in T at the end; lo, hi, di (k,) of the bracketed nodes; the
    rotation (9,). pts : (3, npts), npts = (ntrial + 2) k: the -y, -z and sagittal angle of
    the points asked for (the first two rows written here, the angles by the caller's
    numpy arctan2 over the first n entries at least, n the value returned). istate :
    (8 + 4 k,) int: stage, iteration, walled count, bracketed count, plain iterations
    left, speculative bracket (see below), k, fused products, then the walled nodes, the
    bracketed nodes, their found flags and the per-node walled flags. flat, wall_cell :
    the padded radius field and its wall-cell flags (``field_grid``); params : ``_tables``.
    Returns 0 when done.

    With at most ``SPECULATE_NODES`` nodes, the bracket's points (the node and its trial
    depths, which do not depend on the plain iterations) are asked for with the first
    iteration's, for every node: a round trip fewer for the walled ones (arctan2 is a
    function of its arguments only, so the angles are the same).
    """
    k = istate[6]
    grid = params[:6]
    nx, nt, lay = int(params[6]), int(params[7]), int(params[8])
    max_it = int(params[10])
    tol = params[11]
    ntrial = params.shape[0] - 12
    trial = params[12:]
    nt1 = ntrial + 1
    p = work[: 3 * k].reshape((k, 3))
    m = work[3 * k : 6 * k].reshape((k, 3))
    d = work[6 * k : 7 * k]
    grad = work[7 * k : 10 * k].reshape((k, 3))
    lo = work[10 * k : 11 * k]
    hi = work[11 * k : 12 * k]
    di = work[12 * k : 13 * k]
    rot = work[13 * k : 13 * k + 9].reshape((3, 3))
    wl = istate[_HEAD : _HEAD + k]  # walled nodes
    il = istate[_HEAD + k : _HEAD + 2 * k]  # bracketed nodes
    fl = istate[_HEAD + 2 * k : _HEAD + 3 * k]  # found flags of the bracketed nodes
    wf = istate[_HEAD + 3 * k : _HEAD + 4 * k]  # walled flag per node
    while True:
        stage = istate[0]
        if stage == _START:
            for i in range(k):
                d[i] = 0.0
                wf[i] = 0
                pts[0, i] = -(p[i, 1] - 0.0 * m[i, 1])
                pts[1, i] = -(p[i, 2] - 0.0 * m[i, 2])
            istate[0] = _PLAIN
            istate[4] = int(params[9])
            spec = k <= SPECULATE_NODES
            istate[5] = 1 if spec else 0
            if not spec:
                return k
            for i in range(k):
                _bracket_points(p, m, i, k + i * nt1, trial, pts)
            return k + nt1 * k
        if stage == _PLAIN:
            # Foundation.penetration's plain iteration at the points p - d m
            more = istate[4] > 1
            for i in range(k):
                di_ = d[i]
                ev = _field_at(
                    p[i, 0] - di_ * m[i, 0],
                    p[i, 1] - di_ * m[i, 1],
                    p[i, 2] - di_ * m[i, 2],
                    pts[2, i],
                    flat,
                    wall_cell,
                    grid,
                    nx,
                    nt,
                    lay,
                )
                grad[i, 0] = ev[1]
                grad[i, 1] = ev[2]
                grad[i, 2] = ev[3]
                if ev[4]:
                    wf[i] = 1
                slope = ev[1] * m[i, 0] + ev[2] * m[i, 1] + ev[3] * m[i, 2]
                if not slope < -0.2:
                    slope = np.nan
                di_ = di_ + ev[0] / slope
                d[i] = di_
                if more:
                    pts[0, i] = -(p[i, 1] - di_ * m[i, 1])
                    pts[1, i] = -(p[i, 2] - di_ * m[i, 2])
            istate[4] -= 1
            if more:
                return k
            nw = 0
            for i in range(k):
                if wf[i]:
                    wl[nw] = i
                    nw += 1
            istate[2] = nw
            if nw == 0:
                _finish(grad, rot, istate[7] != 0)
                istate[0] = _DONE
                return 0
            istate[0] = _BRACKET
            if istate[5]:
                continue  # the bracket's angles came with the first iteration's
            # Foundation._to_root: the gap at the node, then at the bracket's trial depths
            for j in range(nw):
                _bracket_points(p, m, wl[j], j * nt1, trial, pts)
            return nw * nt1
        if stage == _BRACKET:
            nw = istate[2]
            spec = istate[5] != 0
            nin = 0
            for j in range(nw):
                i = wl[j]
                b = k + i * nt1 if spec else j * nt1
                ev = _field_at(
                    p[i, 0], p[i, 1], p[i, 2], pts[2, b], flat, wall_cell, grid, nx, nt, lay
                )
                if not ev[0] < 0.0:
                    continue  # outside the femur at d = 0 (or off the field): the plain result
                hi_ = np.nan
                found = 0
                for t in range(ntrial):
                    tr = trial[t]
                    ev = _field_at(
                        p[i, 0] - tr * m[i, 0],
                        p[i, 1] - tr * m[i, 1],
                        p[i, 2] - tr * m[i, 2],
                        pts[2, b + 1 + t],
                        flat,
                        wall_cell,
                        grid,
                        nx,
                        nt,
                        lay,
                    )
                    if not ev[0] < 0.0:  # NaN: beyond the wall, outside
                        hi_ = tr
                        found = 1
                        break
                il[nin] = i
                fl[nin] = found
                lo[nin] = 0.0
                hi[nin] = hi_
                x = d[i]
                if not (np.isfinite(x) and x > 0.0 and x < hi_):
                    x = 0.5 * (0.0 + hi_)
                di[nin] = x
                nin += 1
            istate[3] = nin
            if nin == 0:
                _finish(grad, rot, istate[7] != 0)
                istate[0] = _DONE
                return 0
            istate[0] = _SEARCH
            istate[1] = 0
            _search_points(p, m, il, di, nin, pts)
            return nin
        nin = istate[3]
        if stage == _SEARCH:
            # Foundation._to_root's safeguarded Newton step, every bracketed node at once
            finished = True
            for j in range(nin):
                i = il[j]
                x = di[j]
                ev = _field_at(
                    p[i, 0] - x * m[i, 0],
                    p[i, 1] - x * m[i, 1],
                    p[i, 2] - x * m[i, 2],
                    pts[2, j],
                    flat,
                    wall_cell,
                    grid,
                    nx,
                    nt,
                    lay,
                )
                g = ev[0]
                if not np.isfinite(g):
                    g = 1.0
                if g < 0.0:
                    lo[j] = x
                else:
                    hi[j] = x
                slope = ev[1] * m[i, 0] + ev[2] * m[i, 1] + ev[3] * m[i, 2]
                newton = x + g / slope
                if np.isfinite(newton) and newton > lo[j] and newton < hi[j]:
                    nxt = newton
                else:
                    nxt = 0.5 * (lo[j] + hi[j])
                done = abs(nxt - x) < tol
                di[j] = nxt
                if not (done or fl[j] == 0):
                    finished = False
            istate[1] += 1
            if finished or istate[1] >= max_it:
                istate[0] = _FINAL
            _search_points(p, m, il, di, nin, pts)
            return nin
        if stage == _FINAL:
            for j in range(nin):
                i = il[j]
                x = di[j]
                ev = _field_at(
                    p[i, 0] - x * m[i, 0],
                    p[i, 1] - x * m[i, 1],
                    p[i, 2] - x * m[i, 2],
                    pts[2, j],
                    flat,
                    wall_cell,
                    grid,
                    nx,
                    nt,
                    lay,
                )
                d[i] = x if fl[j] else np.nan
                grad[i, 0] = ev[1]
                grad[i, 1] = ev[2]
                grad[i, 2] = ev[3]
            _finish(grad, rot, istate[7] != 0)
            istate[0] = _DONE
        return 0


@_njit
def _bracket_points(p, m, i, b, trial, pts):
    """-y and -z of node i's point p (the gap at d = 0) and of its trial depths p - t m,
    at entries b, b + 1, ... of pts (Foundation._to_root's bracket)."""
    pts[0, b] = -p[i, 1]
    pts[1, b] = -p[i, 2]
    for t in range(trial.shape[0]):
        tr = trial[t]
        pts[0, b + 1 + t] = -(p[i, 1] - tr * m[i, 1])
        pts[1, b + 1 + t] = -(p[i, 2] - tr * m[i, 2])


@_njit
def _search_points(p, m, il, di, nin, pts):
    """-y and -z of the bracketed nodes' points p - di m (the next arctan2's arguments)."""
    for j in range(nin):
        i = il[j]
        x = di[j]
        pts[0, j] = -(p[i, 1] - x * m[i, 1])
        pts[1, j] = -(p[i, 2] - x * m[i, 2])


@_njit
def _finish(grad, rot, fused):
    """grad / |grad| row-wise, in place (the norm as numpy's sum of three squares), then
    turned to the tibial frame (@ R^T) when fused (else the caller does it with numpy)."""
    for i in range(grad.shape[0]):
        g0, g1, g2 = grad[i, 0], grad[i, 1], grad[i, 2]
        gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        g0 = g0 / gn
        g1 = g1 / gn
        g2 = g2 / gn
        if fused:
            g0, g1, g2 = _rows_times(g0, g1, g2, rot, True, grad.shape[0] == 1)
        grad[i, 0] = g0
        grad[i, 1] = g1
        grad[i, 2] = g2


def _tables(field, iterations: int) -> tuple:
    """(flat, wall_cell) of ``field_grid`` and the float parameters of ``_stage``: grid (6,),
    nx, nt, EDGE_LAYERS, iterations, EDGE_ITERATIONS, EDGE_GAP_TOLERANCE_MM,
    EDGE_BRACKET_MM (7,); cached on the field."""
    cache = getattr(field, "_wall_kernel_tables", None)
    if cache is None:
        cache = {}
        object.__setattr__(field, "_wall_kernel_tables", cache)
    tables = cache.get(iterations)
    if tables is None:
        from adaptive_wear import foundation as fd

        flat, wall_cell, grid, nx, nt, lay, _ = contact_kernel.field_grid(field)
        head = [nx, nt, lay, iterations, fd.EDGE_ITERATIONS, fd.EDGE_GAP_TOLERANCE_MM]
        params = np.array([*grid, *map(float, head), *map(float, fd.EDGE_BRACKET_MM)])
        tables = cache[iterations] = (flat, wall_cell, params)
    return tables


@_njit
def _products(pos, nrm, rot, org, p, m, nu):
    """``_rows_times`` over rows (the check of ``_fused_ok``): p = (pos - org) R, m = nrm R,
    nu = m R^T, all (k, 3) out."""
    for i in range(pos.shape[0]):
        a = _rows_times(
            pos[i, 0] - org[0], pos[i, 1] - org[1], pos[i, 2] - org[2], rot, False, False
        )
        b = _rows_times(nrm[i, 0], nrm[i, 1], nrm[i, 2], rot, False, False)
        c = _rows_times(b[0], b[1], b[2], rot, True, pos.shape[0] == 1)
        for j in range(3):
            p[i, j] = a[j]
            m[i, j] = b[j]
            nu[i, j] = c[j]


_FUSED: list = []


def _fused_ok() -> bool:
    """True when ``_rows_times`` rounds as numpy's matrix products of this process do
    (checked once, on random rows of 1 to 50,000 nodes and random rotations): then the frame
    changes run in the kernel, else with numpy around it. Either way the results are the
    reference's."""
    if not _FUSED:
        rng = np.random.default_rng(2026)
        ok = True
        for k in (1, 1, 1, 1, 2, 3, 4, 5, 7, 8, 9, 16, 31, 64, 257, 1000, 10000, 50000):
            pos = rng.normal(size=(k, 3)) * 40.0
            nrm = rng.normal(size=(k, 3))
            nrm /= np.linalg.norm(nrm, axis=1)[:, None]
            org = rng.normal(size=3) * 10.0
            rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            p, m, nu = np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3))
            _products(pos, nrm, rot, org, p, m, nu)
            ok &= np.array_equal(p, (pos - org) @ rot)
            ok &= np.array_equal(m, nrm @ rot)
            ok &= np.array_equal(nu, m @ rot.T)
        _FUSED.append(bool(ok))
    return _FUSED[0]


_ZERO3 = np.zeros(3)
_EYE3 = np.eye(3)
#: Calls of at most this many nodes keep their scratch arrays on the field between calls
#: (``_buffers``): in a cycle each call finds the caches cold, and every numpy call it
#: saves was measured at several microseconds there.
BUFFERED_NODES = 64


def _buffers(field, k: int, npts: int) -> tuple:
    """work (13 k + 9,), pts (3, npts), istate (8 + 4 k,) and their views (the rows of
    pts, the depths and the normals in work) for k nodes; kept on the field for small k,
    one set per thread: a field is shared by every cycle of a process on the same femur
    (``cycle.femoral_field``), and two cycles on two threads (a Dask worker's threads) must
    not write each other's buffers (sweep results then moved by about 1e-13-1e-9)."""
    caches = getattr(field, "_wall_kernel_buffers", None)
    if caches is None:
        caches = {}
        object.__setattr__(field, "_wall_kernel_buffers", caches)
    cache = caches.get(threading.get_ident())
    if cache is None:
        cache = caches.setdefault(threading.get_ident(), {})
    buf = cache.get(k)
    if buf is None or buf[1].shape[1] != npts:
        work = np.empty(13 * k + 9)
        pts = np.zeros((3, npts))
        istate = np.empty(_HEAD + 4 * k, dtype=np.int64)
        ny, nz, th = pts
        buf = (
            work,
            pts,
            istate,
            ny,
            nz,
            th,
            work[6 * k : 7 * k],
            work[7 * k : 10 * k].reshape(k, 3),
        )
        if k <= BUFFERED_NODES:
            cache[k] = buf
    return buf


def penetration(field, rotation, origin, positions, normals, *, iterations: int = 2):
    """``Foundation.penetration`` compiled: depth (k,) mm (NaN off the field, or inside the
    femur with no exit bracketed) and the femoral unit normal in T (k, 3).

    field : the FemoralField; rotation (3, 3), origin (3,) : the femur's pose; positions,
    normals : (k, 3) tibial-frame node positions mm and unit normals; iterations >= 1 : the
    plain Newton iterations before the root search of the walled nodes.
    """
    if iterations < 1:
        raise ValueError(f"iterations must be at least 1, got {iterations}")
    flat, wall_cell, params = _tables(field, iterations)
    k = len(positions)
    if k == 0:
        return np.empty(0), np.empty((0, 3))
    if type(rotation) is not np.ndarray or type(origin) is not np.ndarray:
        rotation, origin = np.asarray(rotation, dtype=float), np.asarray(origin, dtype=float)
    npts = (len(params) - 10) * k
    work, pts, istate, ny, nz, th, d, nu = _buffers(field, k, npts)
    fused = _FUSED[0] if _FUSED else _fused_ok()
    n = (
        _start(positions, normals, rotation, origin, True, work, pts, istate, params)
        if fused
        else -1
    )
    if n < 0:
        # numpy's products, the reference's own rounding whatever the layout or the BLAS
        fused = False
        p, m = (positions - origin) @ rotation, normals @ rotation
        n = _start(p, m, _EYE3, _ZERO3, fused, work, pts, istate, params)
    full = k <= SPECULATE_NODES
    views = {}
    while n:
        # numpy's vectorised arctan2, the reference's rounding (not libm's atan2); a small
        # call takes the whole rows (angles are a function of their point only), a large
        # one the n points asked for (two or three distinct n a call: their views are kept)
        if full:
            np.arctan2(ny, nz, th)
        else:
            v = views.get(n)
            if v is None:
                v = views[n] = (ny[:n], nz[:n], th[:n])
            np.arctan2(v[0], v[1], v[2])
        n = _stage(work, pts, istate, flat, wall_cell, params)
    if k > BUFFERED_NODES:
        return d, (nu if fused else nu @ rotation.T)
    return d.copy(), (nu.copy() if fused else nu @ rotation.T)


# the pieces of ``contact_kernel._evaluate`` (module globals: numba resolves them when it
# compiles ``evaluate``)
_njit_plain = contact_kernel._njit
_slip_map = contact_kernel._slip_map
_to_femoral = contact_kernel._to_femoral
_newton = contact_kernel._newton
_contact = contact_kernel._contact
_arctan2_into = getattr(contact_kernel.numpy_atan2, "arctan2_into", None)


@_njit_plain
def _walled_fixed(
    walled_n, pos, nrm, rot, org, flat, wall_cell, params, atan2_fn, atan2_data, ptrs,
    fixed,
):  # fmt: skip
    """``Foundation.penetration`` of the band nodes flagged in walled_n (k,) bool, compiled
    with its arctan2 calls (numpy's loop, ``numpy_atan2``): the same stages and arctan2
    calls, on the same points and lengths, as ``penetration`` with iterations 2 and the
    fused frame changes. fixed (k,) int out: -1, or the node's row of the depths and normals
    returned. Returns (nw, depths (nw,), normals (nw, 3)), nw -1 when ``_start`` declines
    (a layout numpy's products would treat otherwise: the caller's own fallback then)."""
    k = walled_n.shape[0]
    nw = 0
    for i in range(k):
        fixed[i] = -1
        if walled_n[i]:
            fixed[i] = nw
            nw += 1
    pw = np.empty((nw, 3))
    mw = np.empty((nw, 3))
    for i in range(k):
        j = fixed[i]
        if j >= 0:
            for c in range(3):
                pw[j, c] = pos[i, c]
                mw[j, c] = nrm[i, c]
    npts = (params.shape[0] - 10) * nw
    work = np.empty(13 * nw + 9)
    pts = np.zeros((3, npts))
    istate = np.empty(_HEAD + 4 * nw, dtype=np.int64)
    n = _start(pw, mw, rot, org, True, work, pts, istate, params)
    if n < 0:
        return -1, work[:0], pw
    ny, nz, th = pts[0], pts[1], pts[2]
    full = nw <= SPECULATE_NODES
    while n:
        if full:
            _arctan2_into(atan2_fn, atan2_data, ny, nz, th, ptrs)
        else:
            _arctan2_into(atan2_fn, atan2_data, ny[:n], nz[:n], th[:n], ptrs)
        n = _stage(work, pts, istate, flat, wall_cell, params)
    return nw, work[6 * nw : 7 * nw], work[7 * nw : 10 * nw].reshape((nw, 3))


@_njit_plain
def evaluate(
    pos, nrm, area, thick, rot, org, slip_map, rot0, slip_in_kernel, org0, modulus, log_law,
    mu, eps, flat, wall_cell, grid, nx, nt, lay, atan2_fn, atan2_data, pose_T, s0, s1, cell,
    base, corners, walled_n, ptrs, table, depth, pressure, dp_dd, walled, gen, kc, params,
    fixed,
):  # fmt: skip
    """``contact_kernel._evaluate`` with the walled nodes' root search in the same call.

    The arguments of ``_evaluate``, then params (``_tables(field, 2)``'s) and fixed (k,)
    int64 scratch. Where the Newton passes flag nodes under an edge wall, their depths and
    normals come from the compiled ``Foundation.penetration`` (``_walled_fixed``) and
    ``_contact`` runs once, with them, instead of once without and again with them after
    a return to Python (``loads``' fallback): the same arithmetic, the same outputs. Call
    it only when ``_fused_ok()`` holds (the fused frame changes of ``penetration``).
    Returns the walled nodes left to the caller's fallback: 0, or ``_contact``'s count
    when ``_start`` declined (then the outputs are ``_evaluate``'s).
    """
    if slip_in_kernel:
        _slip_map(rot, rot0, slip_map)
    _to_femoral(pos, nrm, rot, org, pose_T, s0, walled_n)
    _arctan2_into(atan2_fn, atan2_data, s0[1], s0[2], s0[1], ptrs)
    _newton(pose_T, s0, s1, cell, base, corners, walled_n, flat, wall_cell, grid, nx, nt, lay)
    _arctan2_into(atan2_fn, atan2_data, s1[1], s1[2], s1[1], ptrs)
    _newton(pose_T, s1, s0, cell, base, corners, walled_n, flat, wall_cell, grid, nx, nt, lay)
    any_walled = False
    for i in range(walled_n.shape[0]):
        any_walled = any_walled or walled_n[i]
    args = (s0, walled_n, pos, nrm, area, thick, rot, org, slip_map, org0, modulus, log_law)
    if any_walled:
        nw, dw, nuw = _walled_fixed(
            walled_n, pos, nrm, rot, org, flat, wall_cell, params, atan2_fn, atan2_data,
            ptrs, fixed,
        )  # fmt: skip
        if nw >= 0:
            _contact(
                *args, mu, eps, fixed, dw, nuw, depth, pressure, dp_dd, walled, gen, kc,
                table,
            )  # fmt: skip
            return 0
    no_index = np.empty(0, dtype=np.int64)
    no_depth = np.empty(0)
    no_normal = np.empty((0, 3))
    return _contact(
        *args, mu, eps, no_index, no_depth, no_normal, depth, pressure, dp_dd, walled, gen, kc,
        table,
    )  # fmt: skip

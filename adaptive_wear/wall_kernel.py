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
early keeps iterating, as in the reference's vectorised loop), and numpy's own matrix
products for the frame changes. Compiled with ``error_model="numpy"`` so that a zero slope
gives inf or NaN as numpy does, instead of raising.
"""

from __future__ import annotations

import math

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
def _stage(p, m, work, istate, flat, wall_cell, params):
    """One stage of the penetration; returns the number of points whose angles it needs next.

    p, m : (k, 3) femoral-frame node positions and normals. work : (7 k + 3 npts,) float,
    views of d (k,) out, depths mm; grad (k, 3) out, grad g at the nodes' final points,
    turned into unit normals (femoral frame) at the end; lo, hi, di (k,) of the bracketed
    nodes; and the -y, -z and sagittal angle (3 rows of npts = (ntrial + 2) k) of the
    points asked for (the first two rows written here, the angles by the caller's numpy
    arctan2 over the first n entries, n the value returned). istate : (8 + 4 k,) int:
    stage, iteration, walled count, bracketed count, plain iterations left, speculative
    bracket (see below), then the walled nodes, the bracketed nodes, their found flags and
    the per-node walled flags. flat, wall_cell : the padded radius field and its wall-cell
    flags (``field_grid``); params : ``_tables``. Returns 0 when done.

    With at most ``SPECULATE_NODES`` nodes, the bracket's points (the node and its trial
    depths, which do not depend on the plain iterations) are asked for with the first
    iteration's, for every node: a round trip fewer for the walled ones (arctan2 is a
    function of its arguments only, so the angles are the same).
    """
    k = p.shape[0]
    grid = params[:6]
    nx, nt, lay = int(params[6]), int(params[7]), int(params[8])
    max_it = int(params[10])
    tol = params[11]
    ntrial = params.shape[0] - 12
    trial = params[12:]
    nt1 = ntrial + 1
    npts = (ntrial + 2) * k
    d = work[:k]
    grad = work[k : 4 * k].reshape((k, 3))
    lo = work[4 * k : 5 * k]
    hi = work[5 * k : 6 * k]
    di = work[6 * k : 7 * k]
    pts = work[7 * k : 7 * k + 3 * npts].reshape((3, npts))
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
                _unit(grad)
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
                _unit(grad)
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
            _unit(grad)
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
def _unit(grad):
    """grad / |grad| row-wise, in place (the norm as numpy's sum of three squares)."""
    for i in range(grad.shape[0]):
        g0, g1, g2 = grad[i, 0], grad[i, 1], grad[i, 2]
        gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        grad[i, 0] = g0 / gn
        grad[i, 1] = g1 / gn
        grad[i, 2] = g2 / gn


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
    # numpy's products, the reference's rounding (BLAS kernels may fuse multiply-adds)
    p = (positions - origin) @ rotation
    m = normals @ rotation
    k = len(p)
    if k == 0:
        return np.empty(0), np.empty((0, 3))
    npts = (len(params) - 10) * k
    work = np.empty(7 * k + 3 * npts)
    istate = np.zeros(_HEAD + 4 * k, dtype=np.int64)
    pts = work[7 * k :]
    views = {}
    n = _stage(p, m, work, istate, flat, wall_cell, params)
    while n:
        # numpy's vectorised arctan2, the reference's rounding (not libm's atan2); the
        # point counts take two or three values a call, so their views are kept
        v = views.get(n)
        if v is None:
            v = views[n] = (pts[:n], pts[npts : npts + n], pts[2 * npts : 2 * npts + n])
        np.arctan2(v[0], v[1], v[2])
        n = _stage(p, m, work, istate, flat, wall_cell, params)
    return work[:k], work[k : 4 * k].reshape(k, 3) @ rotation.T

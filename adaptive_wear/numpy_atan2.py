"""numpy's own float64 ``arctan2`` loop, callable from compiled (numba) code.

The contact kernel's two Newton passes need the angle of every band point between them.
numpy's vectorised ``arctan2`` (on x86-64 with AVX-512 it runs Intel's SVML ``atan2``)
and the C library's ``atan2`` (which numba's ``math.atan2`` calls) differ by 1 ulp in
about 7 % of points (docs/speed.md), so a kernel that called libm would not reproduce the
numpy reference path bit for bit, and the kernel had to return to Python between its
passes to call ``np.arctan2``.

This module finds the C inner loop that numpy itself runs for ``np.arctan2`` on float64
arrays (the ``dd->d`` entry of the ufunc's loop table, ``PyUFuncObject.functions``) and
calls it from numba (``arctan2_into``) with numpy's own calling convention (``args``,
``dimensions``, ``steps``, ``data``). The result is numpy's, whatever numpy picked at
import for this CPU (SVML, its own SIMD code or libm), because it is numpy's code.

``loop()`` returns the loop's address only when every check passes: the ufunc object's
header fields read back as ``np.arctan2``'s (nin, nout, nargs, ntypes, name, type table),
and the loop, called through ``arctan2_into``, gives ``np.arctan2``'s bits on a set of
random and special values (signed zeros, infinities, NaN, subnormals, quadrant
boundaries, lengths 1 to 19). Otherwise it returns None and callers use ``np.arctan2``
from Python as before.
"""

from __future__ import annotations

import ctypes
import sys

import numpy as np

try:  # pragma: no cover - depends on the environment
    import numba
    from llvmlite import ir
    from numba import types
    from numba.core.extending import intrinsic
except ImportError:  # pragma: no cover
    numba = None

#: Byte offsets of PyUFuncObject's fields after PyObject_HEAD (numpy/ufuncobject.h, the
#: layout of numpy 1.x and 2.x on 64-bit CPython): nin, nout, nargs, identity (int),
#: functions, data (pointers), ntypes (int), reserved1 (int), name, types (pointers).
_HEAD = 2 * ctypes.sizeof(ctypes.c_void_p)
_OFF_NIN = _HEAD
_OFF_FUNCTIONS = _HEAD + 16
_OFF_DATA = _HEAD + 24
_OFF_NTYPES = _HEAD + 32
_OFF_NAME = _HEAD + 40
_OFF_TYPES = _HEAD + 48

if numba is not None:

    @intrinsic
    def _call_loop(typingctx, fn, args, dims, steps, data):
        """Call the ufunc inner loop at address ``fn``:
        ``void loop(char **args, npy_intp const *dims, npy_intp const *steps, void *data)``;
        every argument an integer address (so that the compiled caller stays cacheable:
        the address is a runtime value, not a constant baked into the code)."""
        sig = types.void(types.intp, types.intp, types.intp, types.intp, types.intp)

        def codegen(context, builder, signature, ll):
            i8p = ir.IntType(8).as_pointer()
            ip = ir.IntType(64).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [i8p.as_pointer(), ip, ip, i8p])
            f = builder.inttoptr(ll[0], fnty.as_pointer())
            builder.call(
                f,
                [
                    builder.inttoptr(ll[1], i8p.as_pointer()),
                    builder.inttoptr(ll[2], ip),
                    builder.inttoptr(ll[3], ip),
                    builder.inttoptr(ll[4], i8p),
                ],
            )
            return context.get_dummy_value()

        return sig, codegen

    @numba.njit(cache=True, nogil=True)
    def arctan2_into(fn, data, y, x, out, ptrs):
        """out = np.arctan2(y, x) through numpy's loop at address fn (``loop()``).

        y, x, out : (k,) contiguous float64 (out may be y or x: numpy's in-place call);
        ptrs : (7,) int64 scratch (the loop's args, dimensions and steps)."""
        ptrs[0] = y.ctypes.data
        ptrs[1] = x.ctypes.data
        ptrs[2] = out.ctypes.data
        ptrs[3] = y.shape[0]
        ptrs[4] = 8
        ptrs[5] = 8
        ptrs[6] = 8
        p = ptrs.ctypes.data
        _call_loop(fn, p, p + 24, p + 32, data)


def _read(address: int, ctype):
    return ctype.from_address(address).value


def _find_loop(dtype=np.float64) -> tuple[int, int] | None:
    """(address, data) of np.arctan2's loop for (dtype, dtype) -> dtype, or None."""
    uf = np.arctan2
    if numba is None or sys.implementation.name != "cpython" or ctypes.sizeof(ctypes.c_void_p) != 8:
        return None
    base = id(uf)
    ints = [_read(base + _OFF_NIN + 4 * i, ctypes.c_int) for i in range(3)]
    if ints != [uf.nin, uf.nout, uf.nargs] or _read(base + _OFF_NTYPES, ctypes.c_int) != uf.ntypes:
        return None
    name = _read(base + _OFF_NAME, ctypes.c_void_p)
    table = _read(base + _OFF_TYPES, ctypes.c_void_p)
    functions = _read(base + _OFF_FUNCTIONS, ctypes.c_void_p)
    if not (name and table and functions) or ctypes.string_at(name) != b"arctan2":
        return None
    nargs, ntypes = uf.nargs, uf.ntypes
    codes = ctypes.string_at(table, nargs * ntypes)
    want = bytes([np.dtype(dtype).num] * 3)
    for j in range(ntypes):
        if codes[j * nargs : (j + 1) * nargs] == want:
            data = _read(base + _OFF_DATA, ctypes.c_void_p)
            entry = _read(data + 8 * j, ctypes.c_void_p) if data else None
            return int(_read(functions + 8 * j, ctypes.c_void_p)), int(entry or 0)
    return None


def check_values() -> tuple[np.ndarray, np.ndarray]:
    """(y, x) float64: random values over many scales and every pair of special values
    (signed zeros, infinities, NaN, the smallest subnormal and normal, +-1, the largest)."""
    rng = np.random.default_rng(20261216)
    special = [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 2.2250738585072014e-308]
    big = 1.7976931348623157e308
    special += [-2.2250738585072014e-308, 1.0, -1.0, big, -big, 1e-320, np.pi]
    sy, sx = (a.ravel() for a in np.meshgrid(special, special))
    ry = rng.standard_normal(5000) * 10.0 ** rng.uniform(-300, 300, 5000)
    rx = rng.standard_normal(5000) * 10.0 ** rng.uniform(-300, 300, 5000)
    # the kernel's own range: points a few mm to tens of mm from the flexion axis
    ky, kx = rng.uniform(-60.0, 60.0, (2, 5000))
    return np.concatenate([sy, ry, ky]), np.concatenate([sx, rx, kx])


def _same(fn: int, data: int) -> bool:
    y, x = check_values()
    ptrs = np.zeros(7, dtype=np.int64)
    out = np.empty_like(y)
    arctan2_into(fn, data, y, x, out, ptrs)
    if not np.array_equal(out.view(np.int64), np.arctan2(y, x).view(np.int64)):
        return False
    for m in range(1, 20):  # the SIMD loops' remainders
        a, b = y[:m].copy(), x[100 : 100 + m].copy()
        arctan2_into(fn, data, a, b, a, ptrs)  # in place, as the kernel calls it
        if not np.array_equal(a.view(np.int64), np.arctan2(y[:m], x[100 : 100 + m]).view(np.int64)):
            return False
    return True


_LOOP: list = []


def loop() -> tuple[int, int] | None:
    """(address, data) of numpy's float64 arctan2 loop for ``arctan2_into``, or None when
    it cannot be found or does not reproduce ``np.arctan2`` (checked once per process)."""
    if not _LOOP:
        found = _find_loop()
        _LOOP.append(found if found is not None and _same(*found) else None)
    return _LOOP[0]

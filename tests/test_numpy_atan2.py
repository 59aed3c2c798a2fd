"""numpy's float64 arctan2 loop called from compiled code (``numpy_atan2``) and the one-call
evaluation that uses it (``contact_kernel._evaluate``).

- ``arctan2_into`` gives ``np.arctan2``'s bits on a million random points over every
  scale, on every pair of special values (signed zeros, infinities, NaN, subnormals, the
  largest finite values), on the quadrant boundaries (y or x a signed zero, |y| = |x|),
  in place and out of place, at every length 1-40 and at unaligned starts (the SIMD
  loops' remainders and peels);
- the guard works: a loop that is not numpy's float64 one (its float32 loop, which reads
  the doubles as pairs of floats) fails ``_same`` and would not be used;
- ``loads`` in one compiled call equals ``loads`` with numpy's arctan2 called from Python
  between the passes (the path before, ``USE_NUMPY_LOOP`` False) bit for bit, on the
  demo and on a jittered insert, at poses in the dish and under the edge walls.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model, contact_probes, jittered_foundation

from adaptive_wear import contact_kernel, numpy_atan2
from adaptive_wear.simulator import CycleSolver

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


def _bits(a):
    return np.ascontiguousarray(a).view(np.int64)


def _check(y, x):
    fn, data = numpy_atan2.loop()
    out = np.empty_like(y)
    numpy_atan2.arctan2_into(fn, data, y, x, out, np.zeros(7, dtype=np.int64))
    ref = np.arctan2(y, x)
    bad = np.flatnonzero(_bits(out) != _bits(ref))
    assert bad.size == 0, (y[bad[:5]], x[bad[:5]], out[bad[:5]], ref[bad[:5]])


def test_loop_found():
    assert numpy_atan2.loop() is not None


def test_random_points_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 1_000_000
    y = rng.standard_normal(n) * 10.0 ** rng.uniform(-300, 300, n)
    x = rng.standard_normal(n) * 10.0 ** rng.uniform(-300, 300, n)
    _check(y, x)
    # the kernel's range: points within tens of mm of the flexion axis, all quadrants
    y, x = rng.uniform(-60.0, 60.0, (2, n))
    _check(y, x)


def test_special_values_and_quadrant_boundaries():
    tiny = np.nextafter(0.0, 1.0)
    special = [0.0, -0.0, np.inf, -np.inf, np.nan, tiny, -tiny, 1e-310, -1e-310]
    special += [2.2250738585072014e-308, -2.2250738585072014e-308, 1.0, -1.0, 3.0, -3.0]
    special += [1.7976931348623157e308, -1.7976931348623157e308, np.pi, -np.pi]
    y, x = (a.ravel().copy() for a in np.meshgrid(special, special))
    _check(y, x)
    rng = np.random.default_rng(4)
    v = rng.uniform(1e-3, 1e3, 5000)
    zeros = np.where(rng.random(5000) < 0.5, 0.0, -0.0)
    signs = np.where(rng.random((2, 5000)) < 0.5, -1.0, 1.0)
    _check(
        np.concatenate([zeros, v * signs[0], v * signs[0]]),
        np.concatenate([v * signs[1], zeros, v * signs[1]]),
    )
    # either side of the diagonals |y| = |x| by an ulp
    w = np.nextafter(v, np.inf)
    _check(np.concatenate([w, -w, v]), np.concatenate([v, v, -w]))


def test_lengths_offsets_in_place():
    rng = np.random.default_rng(5)
    fn, data = numpy_atan2.loop()
    ptrs = np.zeros(7, dtype=np.int64)
    buf = rng.standard_normal((2, 64))
    for m in range(1, 41):
        for start in (0, 1, 3):
            y, x = buf[0, start : start + m].copy(), buf[1, start : start + m]
            ref = np.arctan2(y, x)
            out = np.empty(64)[start : start + m]  # an unaligned start
            numpy_atan2.arctan2_into(fn, data, y, x, out, ptrs)
            assert np.array_equal(_bits(out), _bits(ref))
            numpy_atan2.arctan2_into(fn, data, y, x, y, ptrs)  # in place, as the kernel
            assert np.array_equal(_bits(y), _bits(ref))


def test_guard_rejects_another_loop():
    wrong = numpy_atan2._find_loop(np.float32)
    assert wrong is not None and wrong[0] != numpy_atan2.loop()[0]
    assert not numpy_atan2._same(*wrong)


def _solvers():
    model, fd = coarse_model(DEMO)
    moved = jittered_foundation(fd, seed=11)
    plain = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    return plain, CycleSolver(moved, origin_T=model.origin_T, setup=model.setup)


@pytest.mark.parametrize("which", [0, 1], ids=["demo", "jittered"])
def test_one_call_equals_separate_calls(which, monkeypatch):
    solver = _solvers()[which]
    rng = np.random.default_rng(6)
    walled = 0
    flexion_ml = ((5.0, 0.3), (30.0, 7.5), (55.0, -8.0), (20.0, -0.5), (70.0, 8.5))
    for rot, org, prev, nodes in contact_probes(solver, rng, flexion_ml, (0.1, 0.5, 1.5)):
        for mu in (0.0, 0.04):
            args = (solver.foundation, rot, org, nodes, prev, mu, 1e-3)
            one = [a.copy() for a in contact_kernel.loads(*args)]
            monkeypatch.setattr(contact_kernel, "USE_NUMPY_LOOP", False)
            sep = contact_kernel.loads(*args)
            monkeypatch.setattr(contact_kernel, "USE_NUMPY_LOOP", True)
            for a, b in zip(one, sep, strict=True):
                assert np.array_equal(a, b)
            assert (one[1] > 0).sum() > 0  # nodes in contact
            fd = solver.foundation
            walled += int(
                fd.field._wall_cell.any()
                and contact_kernel._work(fd, len(nodes.positions))[6].any()
            )
    assert walled > 0  # the edge-wall branch was exercised

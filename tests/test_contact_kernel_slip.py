"""``contact_kernel._slip_map``: the friction slip's map R R0^T in compiled code, with numpy's
rounding.

``loads`` needs R R0^T (the femur's turn since the previous step). numpy's product of two
3 x 3 arrays runs OpenBLAS's dgemm, whose multiply-adds are fused; ``_slip_map`` repeats
its order (each entry fma(a2, b2, fma(a1, b1, a0 b0))), so that the product costs no numpy
call per evaluation and the evaluation is one compiled call from the pose on. Checked:

- against numpy's ``rot @ rot0.T`` bit for bit on 20,000 pairs of the solver's own poses
  (``pose_transform`` of random poses over the gait's range) and on random matrices; the
  plain unfused sums differ from numpy's on most of them, so the check can fail;
- ``loads`` with the compiled product equals ``loads`` with numpy's (``_SLIP_OK`` False),
  bit for bit, with friction, on the demo at probe poses.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model, contact_probes

from adaptive_wear import contact_kernel
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


@pytest.fixture(scope="module")
def solver():
    model, fd = coarse_model(DEMO)
    return CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


def test_slip_map_equals_numpy_product(solver):
    rng = np.random.default_rng(41)
    out = np.empty((3, 3))
    same = plain_same = 0
    n = 20000
    for i in range(n):
        if i < n // 2:
            q = rng.uniform([-0.2, -0.1, -0.3, -10, -10, -5], [1.3, 0.1, 0.3, 10, 10, 5])
            dq = rng.normal(scale=[0.02, 0.002, 0.01, 0.1, 0.3, 0.05])
            rot = pose_transform(q, solver.origin_T, solver.setup.medial_sign)[0]
            rot0 = pose_transform(q + dq, solver.origin_T, solver.setup.medial_sign)[0]
        else:
            rot, rot0 = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)) * 10.0
        ref = rot @ rot0.T
        contact_kernel._slip_map(rot, rot0, out)
        same += np.array_equal(out, ref)
        plain_same += np.array_equal(np.einsum("ik,jk->ij", rot, rot0), ref)
    assert same == n
    assert plain_same < n // 2  # numpy's product is fused: a plain sum would be caught
    assert contact_kernel._slip_ok()


def test_loads_with_kernel_product_equals_numpy_product(solver, monkeypatch):
    rng = np.random.default_rng(43)
    flexion_ml = ((5.0, 0.3), (30.0, 7.5), (55.0, -8.0))
    assert contact_kernel._slip_ok()
    for rot, org, prev, nodes in contact_probes(solver, rng, flexion_ml, (0.3, 1.5)):
        args = (solver.foundation, rot, org, nodes, prev, 0.04, 1e-3)
        kernel = [a.copy() for a in contact_kernel.loads(*args)]
        with monkeypatch.context() as mp:
            mp.setattr(contact_kernel, "_SLIP_OK", [False])
            numpy_product = contact_kernel.loads(*args)
        for a, b in zip(kernel, numpy_product, strict=True):
            assert np.array_equal(a, b)

"""The compiled evaluation (``contact_kernel.loads``) and band search against independent checks.

- the stiffness the kernel returns is the derivative of its force and moment: central
  differences of a rigid motion of the femur (translation, rotation about the femoral
  origin), with friction and a femoral turn since the previous step, so that the turn factor
  diag(A, A) of the friction stiffness (accumulated in the same pass as the loads) is
  checked; the test shows it would fail without that factor;
- the band search's rough-angle decision (nodes of continuous leaves accepted or rejected
  by the gap at a polynomial angle widened by the leaf's largest |dr/dtheta| times the
  angle's error bound) is exact: margins placed 1e-9 mm either side of nodes' own gaps, far
  inside that widening (about 1e-3 mm), still give the numpy reference's band node for node,
  and only a small share of the visited nodes needs libm's atan2.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, coarse_model

from adaptive_wear import contact_kernel
from adaptive_wear.foundation import rotation_matrix
from adaptive_wear.simulator import (
    FRICTION_SLIP_REGULARISATION_MM,
    CycleSolver,
    _friction_slips,
    _friction_stiffness,
    pose_transform,
)

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


def _solver(path):
    model, fd = coarse_model(path)
    return CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


@pytest.fixture(scope="module")
def demo():
    return _solver(DEMO)


def _pose_in_contact(solver, flex_deg, ml, ap, depth_mm):
    q = np.array([np.radians(flex_deg), 0.0, 0.02, ml, ap, 0.0])
    with contact_kernel.reference_path():
        q = solver._approach(q)
    q[5] -= depth_mm
    return q


def _moved(rot, org, motion):
    """The pose moved by a rigid motion (du mm, dw rad about the femoral origin), tibial frame."""
    du, dw = motion[:3], motion[3:]
    angle = np.linalg.norm(dw)
    turn = np.eye(3)
    if angle > 0:
        k = dw / angle
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        turn = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    return turn @ rot, org + du


@pytest.mark.parametrize("case", ["demo", "demo_force"])
def test_stiffness_is_the_derivative_of_the_loads(case, demo):
    solver = demo if case == "demo" else _solver(DEMO_FORCE)
    fd = solver.foundation
    mu = solver.setup.friction
    assert mu > 0
    eps = FRICTION_SLIP_REGULARISATION_MM * 1.0
    q = _pose_in_contact(solver, 25.0, 0.5, 1.0, 0.4)
    rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
    # the previous step: flexion 3 deg less, origin 0.2 mm behind (slips of ~1 mm, saturated)
    prev = (rot @ rotation_matrix(0, np.radians(-3.0)), org + np.array([0.05, -0.2, 0.01]))
    nodes = solver._candidates(q)
    p, _, d, gen, kc = contact_kernel.loads(fd, rot, org, nodes, prev, mu, eps)
    assert (p > 0).sum() > 50
    h = np.array([1e-6, 1e-6, 1e-6, 1e-7, 1e-7, 1e-7])
    diff = np.empty((6, 6))
    for j in range(6):
        step = np.zeros(6)
        step[j] = h[j]
        plus = contact_kernel.loads(fd, *_moved(rot, org, step), nodes, prev, mu, eps)[3]
        minus = contact_kernel.loads(fd, *_moved(rot, org, -step), nodes, prev, mu, eps)[3]
        diff[:, j] = (plus - minus) / (2 * h[j])
    scale = np.abs(kc).max()
    err = np.abs(kc - diff).max() / scale
    assert err < 1e-6, err  # central differences of h ~ 1e-6: rounding ~ 1e-10
    # without the turn factor (A = I) the friction stiffness differs far beyond that
    c = np.flatnonzero(p > 0)
    x, n = nodes.positions[c], nodes.normals[c]
    slip, size, lever, lever_prev, turn = _friction_slips(x, n, org, rot, prev, eps)
    coef = -mu * p[c] * nodes.areas[c] / size
    exact = _friction_stiffness(coef, slip / size[:, None], n, lever, lever_prev, turn)
    unturned = _friction_stiffness(coef, slip / size[:, None], n, lever)
    assert np.abs(exact - unturned).max() / scale > 100 * err


def test_band_is_exact_at_margins_next_to_the_nodes_gaps(demo):
    fd = demo.foundation
    rng = np.random.default_rng(5)
    exact = visited = 0
    for flex in (0.0, 30.0):
        q = _pose_in_contact(demo, flex, 0.3, -0.5, 0.3)
        rot, org = pose_transform(q, demo.origin_T, demo.setup.medial_sign)
        gap = fd.field.gap((fd.positions - org) @ rot)
        near = np.flatnonzero(np.isfinite(gap) & (np.abs(gap) < 1.0))
        for i in rng.choice(near, 12, replace=False):
            for margin in (gap[i] - 1e-9, gap[i] + 1e-9):
                counts = {}
                found = contact_kernel.band(fd, rot, org, margin, counts=counts)
                with contact_kernel.reference_path():
                    ref = fd.candidates(rot, org, margin)
                np.testing.assert_array_equal(found, ref)
                assert (i in found) == (margin > gap[i])
                exact += counts["exact_tests"]
                visited += counts["nodes_visited"]
    # the rough angle decides most nodes, the exact angle is left for those near the margin
    # or in leaves over an edge of the field (measured 0.25 on this coarse mesh, whose leaves
    # are large against the field's cells; 0.05 a search on the 10k-node demo cycle)
    assert exact < 0.35 * visited, (exact, visited)

"""Newton's stiffness is the exact derivative of the residual, so force control converges
quadratically (issue 15).

The analytic stiffness of ``CycleSolver._evaluate`` is compared with central differences of
the residual at converged poses of the coarse demo_force cycle, on both the compiled kernel
and the numpy reference path, in the soft force-control directions (AP and IE) as well as
the stiff ones. Two terms were missing before: the derivative of the motion basis (the VV
axis turns with IE) and the turn of the femur since the previous step in the friction
stiffness; without them the entries agreed to 1e-3 and the iterations converged linearly
by a factor of about 100. Then the iterations themselves: near the solution each residual is
at most a constant times the square of the one before.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import DEMO_FORCE, coarse_model

from adaptive_wear import contact_kernel, simulator
from adaptive_wear.simulator import AP, FLEX, IE, STEP_LIMIT, CycleSolver, pose_transform

#: steps of the 50-step coarse cycle: heel strike, loading, mid-stance, toe-off, swing
STEPS = (3, 8, 20, 31, 40)


@pytest.fixture(scope="module")
def force_cycle():
    model, fd = coarse_model(DEMO_FORCE)
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    result = solver.run(model.inputs)
    poses = result.pose.copy()
    poses[:, :3] = np.radians(poses[:, :3])
    return model, solver, poses


def _central_difference(solver, q, prev, nodes, inputs, step) -> np.ndarray:
    """(6, 6) dG/dq by central differences of h = 1e-5 of the step limit (1e-5 mm in AP)."""
    h = np.empty((6, 6))
    for j in range(6):
        dq = 1e-5 * STEP_LIMIT[j]
        up, down = q.copy(), q.copy()
        up[j] += dq
        down[j] -= dq
        g_up = solver._evaluate(up, prev, nodes, inputs, step)[0]
        g_down = solver._evaluate(down, prev, nodes, inputs, step)[0]
        h[:, j] = (g_up - g_down) / (2 * dq)
    return h


@pytest.mark.parametrize("path", ["kernel", "reference"])
def test_stiffness_equals_the_difference_quotient_in_the_soft_directions(force_cycle, path):
    if path == "kernel" and not contact_kernel.AVAILABLE:
        pytest.skip("numba not installed")
    model, solver, poses = force_cycle
    free = list(solver.free)
    assert {IE, AP} <= set(free)
    worst = worst_entry = 0.0
    for step in STEPS:
        q = poses[step]
        prev = pose_transform(poses[step - 1], solver.origin_T, solver.setup.medial_sign)
        # the femur turns between steps (flexion): the friction stiffness needs that turn
        assert abs(q[FLEX] - poses[step - 1][FLEX]) > np.radians(0.1) or step == 20
        with contact_kernel.reference_path() if path == "reference" else _nothing():
            nodes = solver._candidates(q)
            k = solver._evaluate(q, prev, nodes, model.inputs, step)[1]
            h = _central_difference(solver, q, prev, nodes, model.inputs, step)
        # in common units: residuals as forces (moments over MOMENT_LEVER_MM), per step-limit
        # of each coordinate (1 mm AP, 2 deg IE, ...), so rows and columns compare
        units = solver._residual_scale[:, None] * STEP_LIMIT[free][None, :]
        k, h = k[np.ix_(free, free)] * units, h[np.ix_(free, free)] * units
        # the soft rows and columns, each relative to its largest entry, and every entry of
        # them relative to itself (entries below 1e-2 of their line's largest against that)
        for dof in (IE, AP):
            i = free.index(dof)
            for line_k, line_h in ((k[i], h[i]), (k[:, i], h[:, i])):
                top = np.abs(line_h).max()
                worst = max(worst, float(np.abs(line_k - line_h).max() / top))
                rel = np.abs(line_k - line_h) / np.maximum(np.abs(line_h), 1e-2 * top)
                worst_entry = max(worst_entry, float(rel.max()))
        # and the whole matrix against its largest entry
        assert np.abs(k - h).max() <= 1e-7 * np.abs(h).max()
    assert worst <= 1e-6, worst
    assert worst_entry <= 1e-5, worst_entry


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_force_control_newton_converges_quadratically(force_cycle, monkeypatch):
    model, solver, poses = force_cycle
    inputs = model.inputs
    history = []
    evaluate = CycleSolver._evaluate

    def recorded(self, q, prev, nodes, inputs, step):
        out = evaluate(self, q, prev, nodes, inputs, step)
        load = max(float(inputs.axial_force_N[step]), 1.0)
        history.append((self._scaled(out[0], load), self._norm(out[0])))
        return out

    monkeypatch.setattr(CycleSolver, "_evaluate", recorded)
    # iterate past the solver's tolerance (1e-7) towards round-off, to see the order
    setup = replace(solver.setup, tolerance=1e-12)
    solver = CycleSolver(solver.foundation, origin_T=solver.origin_T, setup=setup)
    pairs = 0
    for step in STEPS:
        # a start off the solution by about the step-to-step change of the pose
        guess = 2.0 * poses[step - 1] - poses[step - 2]
        guess[FLEX] = poses[step][FLEX]
        history.clear()
        q = solver.solve_step(guess, poses[step - 1], inputs, step)[0]
        np.testing.assert_allclose(q, poses[step], rtol=0, atol=1e-4)
        # the iterates: the line search accepts a trial whose norm is below the last one's
        r, last = [], np.inf
        for merit, norm in history:
            if norm < last:
                r.append(merit)
                last = norm
        for a, b in zip(r[:-1], r[1:], strict=False):
            if 1e-11 < a < 1e-5:  # near the solution, above round-off
                pairs += 1
                # measured: b / a^2 up to about 200 (step 8); the stiffness before converged
                # linearly by 1e2-1e3 per iteration, b / a^2 of 1e4 and more there
                assert b <= 1e3 * a * a + 1e-12, (step, r)
    assert pairs >= 3


def test_basis_curvature_is_the_derivative_of_the_projection():
    """d(B(q)^T g)/dq at a fixed load g, by differences of the motion basis itself."""
    rng = np.random.default_rng(5)
    for medial_sign in (1, -1):
        q = np.array([0.7, 0.05, -0.2, 0.3, -1.0, 0.1])
        gen = rng.normal(size=6) * np.array([1e3, 1e3, 1e3, 2e4, 2e4, 2e4])
        k = simulator._basis_curvature(q, medial_sign, gen)
        h = np.empty((6, 6))
        for j in range(6):
            up, down = q.copy(), q.copy()
            up[j] += 1e-6
            down[j] -= 1e-6
            b_up = simulator._motion_basis(up, medial_sign)
            b_down = simulator._motion_basis(down, medial_sign)
            h[:, j] = (b_up.T @ gen - b_down.T @ gen) / 2e-6
        np.testing.assert_allclose(k, h, rtol=0, atol=1e-8 * np.abs(gen).max())

"""The solver's per-step caches (issue 15, session 7): the prescribed poses kept per inputs
object and step (``CycleSolver._prescribed_row``) and an evaluation's per-step constants
(friction regularisation, loads, applied-load parameters) checked inline in ``_evaluate``.
Both must give what the uncached calls give, bit for bit, whatever the order of the
requests (a rotating platform alternates between two inputs objects, stuck and slipping,
and its platform state)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, coarse_case

from adaptive_wear import contact_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver, _prescribed_pose, pose_transform


def _solver(path):
    case = coarse_case(path)
    g = build_geometry(case)
    model = CycleModel(case, g)
    fd = model.foundation(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    return model, lambda: CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


@pytest.mark.parametrize("path", [DEMO, DEMO_FORCE])
def test_prescribed_rows_equal_the_prescribed_poses_in_any_order(path):
    model, make = _solver(path)
    solver = make()
    inputs = model.inputs
    # a second inputs object (as a rotating platform's stuck copy) with other poses
    stuck = replace(inputs, flexion_deg=np.asarray(inputs.flexion_deg, float) + 1.5)
    rng = np.random.default_rng(3)
    handed = []
    for _ in range(400):
        which = inputs if rng.random() < 0.5 else stuck
        step = int(rng.integers(0, inputs.n_steps))
        row = solver._prescribed_row(which, step)
        np.testing.assert_array_equal(row, _prescribed_pose(which, step))
        handed.append((row, which, step))
    solver.run(inputs)  # the cycle's callers copy the rows before changing them
    for row, which, step in handed:
        np.testing.assert_array_equal(row, _prescribed_pose(which, step))


@pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")
def test_evaluation_constants_follow_the_step_and_the_platform_state():
    """Evaluations after other steps, inputs and platform states equal a fresh solver's."""
    model, make = _solver(DEMO_FORCE)
    inputs = model.inputs
    other = replace(inputs, axial_force_N=np.asarray(inputs.axial_force_N, float) * 1.3)
    used = make()
    q = _prescribed_pose(inputs, 10)
    with contact_kernel.reference_path():
        q = used._approach(q)
    q[5] -= 0.15
    prev = pose_transform(q - 0.002, used.origin_T, used.setup.medial_sign)
    nodes = used._candidates(q)
    plan = [
        (inputs, 10, None, 0.0),
        (inputs, 11, None, 0.0),
        (other, 11, None, 0.0),
        (other, 11, 250.0, 0.0),
        (other, 11, -250.0, 0.0),
        (other, 11, None, 0.01),
        (inputs, 10, None, 0.0),
    ]
    for which, step, torque, beta in plan * 2:
        out = []
        for solver in (used, make()):
            if torque is None:
                solver._stick(beta)
            else:
                solver._slip(torque)
            out.append(solver._evaluate(q, prev, nodes, which, step))
        np.testing.assert_array_equal(out[0][0], out[1][0])
        np.testing.assert_array_equal(out[0][1], out[1][1])
        np.testing.assert_array_equal(out[0][2].pressure, out[1][2].pressure)

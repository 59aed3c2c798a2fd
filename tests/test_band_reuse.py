"""The solver's contact band stays complete while it is reused (issue 15).

``CycleSolver`` searches the nodes whose gap is below ``margin`` (the band) at the start of
each step and reuses that band during the Newton iterations; ``_moved`` bounds how far any
insert node has moved in the femur's frame since, and ``_complete`` runs the exact check
when that bound is not small against the margin. Two checks that can fail:

- ``_moved`` (translation plus the largest lever times the sum of the turns) is an upper
  bound of every node's femoral-frame displacement, compared with the displacement of
  every node for random pose changes of the size of a step and of a Newton correction;
- at every converged step of a coarse demo and demo_force cycle, every node in contact
  over the whole insert (the foundation evaluated at all nodes) is in the band the step
  returned, with the same pressure there.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, coarse_model

from adaptive_wear.simulator import CycleSolver, pose_transform


def _solver(path):
    model, fd = coarse_model(path)
    return model, CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


@pytest.fixture(scope="module")
def force_solver():
    return _solver(DEMO_FORCE)


def _node_displacement(solver, q, q_c) -> float:
    """Largest |R^T (x - o) - R_c^T (x - o_c)| over the insert nodes x, mm."""
    ms = solver.setup.medial_sign
    rot, org = pose_transform(q, solver.origin_T, ms)
    rot_c, org_c = pose_transform(q_c, solver.origin_T, ms)
    x = solver.foundation.positions
    return float(np.linalg.norm((x - org) @ rot - (x - org_c) @ rot_c, axis=1).max())


def test_moved_bounds_the_displacement_of_every_node(force_solver):
    _, solver = force_solver
    rng = np.random.default_rng(15)
    # pose changes of the size of one step and of one Newton correction (rad, mm)
    ratios = []
    for scale in (1.0, 0.05):
        for _ in range(200):
            q_c = np.concatenate(
                [rng.uniform(-0.3, 1.2, 1), rng.normal(0, 0.05, 2), rng.normal(0, 2, 3)]
            )
            dq = scale * np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.5, 3)])
            q = q_c + dq
            solver._candidates(q_c)
            bound = solver._moved(q)
            exact = _node_displacement(solver, q, q_c)
            assert exact <= bound * (1 + 1e-12) + 1e-12
            ratios.append(exact / bound)
    # not loose either (a loose bound costs band searches): 0.63 measured, worst 0.89
    assert np.median(ratios) > 0.5, np.median(ratios)


@pytest.mark.parametrize("path", [DEMO, DEMO_FORCE], ids=["displacement", "force"])
def test_every_node_in_contact_is_in_the_band(path, monkeypatch):
    model, solver = _solver(path)
    fd = solver.foundation
    everything = fd.nodes()
    solve_step = CycleSolver.solve_step
    checked = []

    def checked_step(self, q0, q_prev, inputs, step, **kw):
        out = solve_step(self, q0, q_prev, inputs, step, **kw)
        q, st, nodes = out[0], out[3], out[6]
        rot, org = pose_transform(q, self.origin_T, self.setup.medial_sign)
        full = fd.state(rot, org, everything)
        touching = np.flatnonzero(full.pressure > 0)
        assert np.isin(touching, nodes.index).all(), (step, np.setdiff1d(touching, nodes.index))
        # the compiled kernel and the numpy path round differently (2e-12 measured)
        np.testing.assert_allclose(st.pressure, full.pressure[nodes.index], rtol=1e-9, atol=0)
        checked.append(len(touching))
        return out

    monkeypatch.setattr(CycleSolver, "solve_step", checked_step)
    result = solver.run(model.inputs)
    assert len(checked) >= model.inputs.n_steps
    assert min(checked) > 0
    assert np.all(result.residual < model.setup.tolerance)

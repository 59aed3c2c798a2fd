"""Force control's contact start and seated first settle (issue 15, session 8).

``CycleSolver._contact_start`` moves each force-control step's start to the equilibrium of
``contact_model``'s model: the contact evaluated once at the start, each band node's depth
linear in the femur's motion from there, the pressure law, friction and applied loads exact.
``CycleSolver._seated_start`` seats step 0's first settle with AP and IE held before the
friction start releases them. Both change only where Newton's method starts, so a cycle
with them must reach the same poses and rates (both meet the tolerance of 1e-7 of the
load), in fewer evaluations. The model is checked against full evaluations: equal at its
start, its error second order in the motion away from it, its stiffness the evaluation's.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO_FORCE, ROOT, coarse_case, coarse_model, contact_probes

from adaptive_wear import contact_kernel, contact_model, simulator
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import STEP_LIMIT, CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

FC_PS = ROOT / "cases" / "library" / "family_fc_ps.toml"


def _unseated(self, q, q_prev, inputs):
    return q


def _cycle(case, monkeypatch, *, new: bool):
    """(outcome, contact evaluations of the cycle, steps) with or without the two starts."""
    count = [0]
    evaluate = CycleSolver._evaluate
    run = CycleSolver.run

    def counting(self, *args):
        count[0] += 1
        return evaluate(self, *args)

    def counted_run(self, *args, **kwargs):
        out = run(self, *args, **kwargs)
        count[0] += self.contact_start_evaluations
        return out

    with monkeypatch.context() as m:
        m.setattr(CycleSolver, "_evaluate", counting)
        m.setattr(CycleSolver, "run", counted_run)
        if not new:
            m.setattr(simulator, "CONTACT_START", False)
            m.setattr(CycleSolver, "_seated_start", _unseated)
        geometry = build_geometry(case)
        model = CycleModel(case, geometry)
        out = model.run(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
    return out, count[0], model.inputs.n_steps


def _same_cycle(old, new):
    # deg and mm: both solutions meet the tolerance of 1e-7 of the load from other starts
    assert np.abs(new.result.pose - old.result.pose).max() < 1e-5
    for law, rates in old.rates.items():
        a, b = rates["volume_mm3_per_Mc"], new.rates[law]["volume_mm3_per_Mc"]
        assert abs(b - a) <= 1e-6 * abs(a), law


@pytest.mark.parametrize(
    "path, bound",
    # measured 2026-12-17 (1.5 mm inserts, 50 steps): demo_force 277 evaluations without
    # the two starts, 236 with them (49 of them the contact starts'); family_fc_ps 262, 206
    [(DEMO_FORCE, 250), (FC_PS, 225)],
)
def test_fewer_evaluations_same_cycle(monkeypatch, path, bound):
    case = coarse_case(path, {"geometry.insert.edge_length_mm": 1.5})
    old, n_old, steps = _cycle(case, monkeypatch, new=False)
    new, n_new, _ = _cycle(case, monkeypatch, new=True)
    _same_cycle(old, new)
    assert n_new >= 2 * steps  # every step evaluated at least at its start and its end
    assert n_old > bound >= n_new, (n_old, n_new)


@pytest.fixture(scope="module")
def solved():
    model, fd = coarse_model(DEMO_FORCE)
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    result = solver.run(model.inputs)
    poses = result.pose.copy()
    poses[:, :3] = np.radians(poses[:, :3])
    return model, fd, solver, poses


def test_kernel_normals_are_the_reference_normals(solved):
    """The femoral normals read from the kernel's scratch are ``Foundation.penetration``'s."""
    model, fd, solver, _ = solved
    rng = np.random.default_rng(3)
    eps = 0.01
    worst, compared = 0.0, 0
    for rot, org, prev, nodes in contact_probes(solver, rng, [(5, 0.0), (40, 1.0)], [0.05]):
        d = contact_kernel.loads(fd, rot, org, nodes, prev, model.setup.friction, eps)[2]
        nu = contact_model.kernel_normals(fd, rot, len(d))
        with contact_kernel.reference_path():
            d_ref, nu_ref = fd.penetration(rot, org, nodes)
        near = np.isfinite(d_ref) & (d_ref > -1.0) & np.isfinite(nu).all(axis=1)
        assert near.sum() > 50
        # the kernel's gradient is not of unit length (the model's jac does not need it)
        unit = nu[near] / np.linalg.norm(nu[near], axis=1)[:, None]
        unit_ref = nu_ref[near] / np.linalg.norm(nu_ref[near], axis=1)[:, None]
        worst = max(worst, float(np.abs(unit - unit_ref).max()))
        compared += int(near.sum())
    # measured: 1.3e-14 at 768 band nodes (the same root, the gradient at the kernel's
    # last Newton iterate, 1e-14 mm from it)
    assert worst < 1e-9, worst
    assert compared > 200


def _model_and_evaluation(model, fd, solver, q_s, q_prev, step, dq):
    """(model residual, evaluation residual) over the free coordinates at q_s + dq, the
    model linearised at q_s over the band at q_s."""
    s = model.setup
    ms = s.medial_sign
    inputs = model.inputs
    rot, org = pose_transform(q_s, solver.origin_T, ms)
    prev = pose_transform(q_prev, solver.origin_T, ms)
    nodes = solver._candidates(q_s)
    eps = solver._step_constants(inputs, step)[0]
    d = contact_kernel.loads(fd, rot, org, nodes, prev, s.friction, eps)[2].copy()
    nu = contact_model.kernel_normals(fd, rot, len(d))
    jac = np.empty((len(d), 6))
    contact_model.jacobian(nodes.positions, nodes.normals, d, nu, org, jac)
    q = q_s + dq
    free = solver._free_i64
    g, h = np.empty(len(free)), np.empty((len(free), len(free)))
    k = len(d)
    contact_model._residual(
        q, free, nodes.positions, nodes.normals, nodes.areas, nodes.thickness, d, jac,
        float(fd.modulus), fd.law == "log", rot, org, prev[0], prev[1], solver.origin_T,
        float(ms), float(s.friction), eps, solver._applied_parameters(),
        solver._loads_row(inputs, step), np.empty((k, 3)), np.empty((k, 3)), np.empty(k),
        g, h,
    )  # fmt: skip
    res, kmat = solver._evaluate(q, prev, nodes, inputs, step)[:2]
    return g, h, res[solver.free], kmat[np.ix_(solver.free, solver.free)]


@pytest.mark.parametrize("step", [5, 17, 30, 44])
def test_model_is_the_evaluation_to_second_order(solved, step):
    model, fd, solver, poses = solved
    rng = np.random.default_rng(step)
    free = solver.free
    # a start off the converged pose by a predictor's typical miss (a few microns and
    # hundredths of a degree), then moves away from it of 1e-3 and 2e-3 of the step limits
    q_s = poses[step].copy()
    q_s[free] += rng.uniform(-1, 1, len(free)) * STEP_LIMIT[free] * 2e-3
    g0, h0, r0, k0 = _model_and_evaluation(model, fd, solver, q_s, poses[step - 1], step, 0.0)
    load = float(model.inputs.axial_force_N[step])
    # at its start the model is the evaluation (sums in another order)
    assert np.abs(g0 - r0).max() <= 1e-9 * load
    # and so is its stiffness (the kernel's normals at its last iterate: 1e-6 of the largest)
    assert np.abs(h0 - k0).max() <= 1e-6 * np.abs(k0).max()
    direction = np.zeros(6)
    direction[free] = rng.uniform(-1, 1, len(free)) * STEP_LIMIT[free]
    errors, changes = [], []
    for size in (2e-3, 1e-3):
        g, _, r, _ = _model_and_evaluation(
            model, fd, solver, q_s, poses[step - 1], step, size * direction
        )
        errors.append(np.abs(g - r).max())
        changes.append(np.abs(r - r0).max())
    # the model follows the residual's change to about 1 % over 1e-3 of the step limits
    assert errors[1] <= 2e-2 * changes[1], (errors, changes)
    # and its error is of second order: halving the move quarters it (a node entering or
    # leaving contact in one but not the other adds a little: at least 2.5 times)
    assert errors[1] <= errors[0] / 2.5 + 1e-9 * load, errors


def test_contact_start_lands_near_the_equilibrium(solved, monkeypatch):
    """From a start a predictor's miss away, the model's equilibrium is far closer to the
    step's converged pose than the start was."""
    model, fd, solver, poses = solved
    rng = np.random.default_rng(11)
    free = solver.free
    gains = []
    for step in (8, 20, 33, 45):
        q_s = poses[step].copy()
        q_s[free] += rng.uniform(-1, 1, len(free)) * STEP_LIMIT[free] * 5e-3
        # the band of the converged pose: the model's own accuracy. The cycle gives it the
        # band of the step before, which on this coarse 50-step cycle misses a few nodes
        # of some swing steps' contact (4 at step 33: the model's root is then 0.15 deg
        # off in IE and Newton's solve pays for it; the cycle test covers that)
        solver._last_band = (step - 1, solver._candidates(poses[step]))
        out = solver._contact_start(q_s, model.inputs, step, poses[step - 1])
        scale = STEP_LIMIT[free]
        before = np.abs((q_s - poses[step])[free] / scale).max()
        after = np.abs((out - poses[step])[free] / scale).max()
        gains.append(before / max(after, 1e-12))
    assert min(gains) > 5, gains

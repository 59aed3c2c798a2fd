"""Force control's friction start (issue 15): fewer evaluations, the same equilibria.

``CycleSolver._friction_start`` refines each force-control step's linearised start on a
model whose contact pressures are those of the step before and whose friction is exact
node by node. It changes only where Newton's method starts, so a cycle solved with it must
reach the poses and wear rates of a cycle solved without it (both meet the unchanged
tolerance of 1e-7 of the load), in fewer evaluations, most of all where the prescribed
flexion reverses and the friction turns over. The model's friction is checked against the
friction part of a full evaluation (the residual with friction minus the one without).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import DEMO_FORCE, ROOT, coarse_case

from adaptive_wear import contact_kernel, simulator
from adaptive_wear.case import load_case, with_overrides
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import FRICTION_SLIP_REGULARISATION_MM, CycleSolver, pose_transform

ROTATING = ROOT / "cases" / "library" / "haider2008_rotating.toml"


def _unrefined(self, guess, *args):
    return guess


def _cycle(case, monkeypatch, *, refined: bool):
    """(outcome, evaluations per step (n,)) of one cycle of ``case``."""
    counts: dict[int, int] = {}
    evaluate = CycleSolver._evaluate

    def counting(self, q, prev, nodes, inputs, step):
        counts[step] = counts.get(step, 0) + 1
        return evaluate(self, q, prev, nodes, inputs, step)

    with monkeypatch.context() as m:
        m.setattr(CycleSolver, "_evaluate", counting)
        if not refined:
            m.setattr(CycleSolver, "_friction_start", _unrefined)
        geometry = build_geometry(case)
        model = CycleModel(case, geometry)
        out = model.run(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
    n = model.inputs.n_steps
    return out, model, np.array([counts.get(s, 0) for s in range(n)])


@pytest.fixture(scope="module")
def demo_force_pair():
    with pytest.MonkeyPatch.context() as mp:
        case = coarse_case(DEMO_FORCE)
        return _cycle(case, mp, refined=False), _cycle(case, mp, refined=True)


def _same_cycle(old, new):
    pose_old, pose_new = old.result.pose, new.result.pose
    # deg and mm: both solutions meet the tolerance of 1e-7 of the load from other starts
    assert np.abs(pose_new - pose_old).max() < 1e-5
    for law, rates in old.rates.items():
        a, b = rates["volume_mm3_per_Mc"], new.rates[law]["volume_mm3_per_Mc"]
        assert abs(b - a) <= 1e-6 * abs(a), law


def test_same_poses_and_rates_as_without_the_friction_start(demo_force_pair):
    (old, _, _), (new, _, _) = demo_force_pair
    _same_cycle(old, new)


def test_fewer_evaluations_where_the_flexion_reverses(demo_force_pair):
    (_, model, old), (_, _, new) = demo_force_pair
    flexion = np.asarray(model.inputs.flexion_deg, float)
    rate = np.diff(flexion, prepend=flexion[-1])  # step j: from j - 1 (periodic)
    reversal = np.flatnonzero(rate * np.roll(rate, 1) < 0)
    reversal = reversal[reversal > 1]  # steps 0 and 1 also settle the cycle's start
    assert len(reversal) >= 3, reversal
    hard = np.unique(np.concatenate([reversal, reversal + 1]) % len(flexion))
    # measured on this coarse cycle (reversals at steps 9, 21, 37): 63 against 24
    # evaluations in those steps and the ones after, 366 against 277 over the cycle (the
    # shipped cycle at 10k nodes: 517 against 409)
    assert new[hard].sum() <= 0.5 * old[hard].sum(), (old[hard], new[hard])
    assert new.sum() <= 0.85 * old.sum(), (old.sum(), new.sum())
    # no step got much worse anywhere
    assert (new <= old + 3).all(), np.flatnonzero(new > old + 3)


@pytest.mark.slow
def test_rotating_platform_same_poses_and_rates(monkeypatch):
    case = with_overrides(load_case(ROTATING), {"simulator.steps_per_cycle": 50})
    old, _, n_old = _cycle(case, monkeypatch, refined=False)
    new, _, n_new = _cycle(case, monkeypatch, refined=True)
    _same_cycle(old, new)
    assert n_new.sum() < n_old.sum()


@pytest.mark.parametrize("path", ["kernel", "reference"])
def test_model_friction_is_the_evaluations_friction(demo_force_pair, path):
    """With the pressures of the evaluation held, ``_friction`` is its friction part."""
    if path == "kernel" and not contact_kernel.AVAILABLE:
        pytest.skip("numba not installed")
    (_, model, _), _ = demo_force_pair
    case = coarse_case(DEMO_FORCE)
    geometry = build_geometry(case)
    fd = model.foundation(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    result = solver.run(model.inputs)
    poses = result.pose.copy()
    poses[:, :3] = np.radians(poses[:, :3])
    smooth = CycleSolver(fd, origin_T=model.origin_T, setup=replace(model.setup, friction=0.0))
    ms = model.setup.medial_sign
    for step in (5, 17, 30):
        q, q_from = poses[step], poses[step - 1]
        prev = pose_transform(q_from, solver.origin_T, ms)
        with contact_kernel.reference_path() if path == "reference" else _nothing():
            nodes = solver._candidates(q)
            with_mu = solver._evaluate(q, prev, nodes, model.inputs, step)
            without = smooth._evaluate(q, prev, nodes, model.inputs, step)
        st = with_mu[2]
        c = st.pressure > 0
        contact = (nodes.positions[c], nodes.normals[c], st.pressure[c] * nodes.areas[c])
        eps = FRICTION_SLIP_REGULARISATION_MM * simulator._step_pct(model.inputs, step)
        with contact_kernel.reference_path() if path == "reference" else _nothing():
            gen, k = solver._friction(q, prev, contact, eps)
        # the frictionless evaluation has the same pressures (friction does not move them)
        assert np.array_equal(without[2].pressure, st.pressure)
        total = np.concatenate([with_mu[3], with_mu[4]]) - np.concatenate([without[3], without[4]])
        assert np.abs(gen - total).max() <= 1e-9 * np.abs(gen).max() + 1e-12
        # its stiffness is the derivative of that friction (central differences, 1e-6 rad
        # or mm against the regularisation's 0.02 mm: truncation error about 1e-7 relative)
        b = simulator._motion_basis(q, ms)
        kb = k @ b
        for j in range(6):
            up, down = q.copy(), q.copy()
            up[j] += 1e-6
            down[j] -= 1e-6
            with contact_kernel.reference_path() if path == "reference" else _nothing():
                g_up = solver._friction(up, prev, contact, eps)[0]
                g_down = solver._friction(down, prev, contact, eps)[0]
            column = (g_up - g_down) / 2e-6
            assert np.abs(column - kb[:, j]).max() <= 1e-6 * np.abs(kb).max(), j
        # and the compiled and numpy forms agree to rounding
        if path == "kernel":
            with contact_kernel.reference_path():
                gen_ref, k_ref = solver._friction(q, prev, contact, eps)
            assert np.abs(gen - gen_ref).max() <= 1e-12 * np.abs(gen_ref).max()
            assert np.abs(k - k_ref).max() <= 1e-12 * np.abs(k_ref).max()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_compiled_start_is_the_numpy_start(monkeypatch):
    """Every step's friction start on the compiled path equals the numpy path's (the same
    iterations; sums in another order)."""
    if not contact_kernel.AVAILABLE:
        pytest.skip("numba not installed")
    start = CycleSolver._friction_start
    worst, refined = [0.0], [0]

    def both(self, guess, *args):
        out = start(self, guess, *args)
        with contact_kernel.reference_path():
            ref = start(self, guess, *args)
        worst[0] = max(worst[0], float(np.abs(out - ref).max()))
        refined[0] += int(not np.array_equal(out, guess))
        return out

    monkeypatch.setattr(CycleSolver, "_friction_start", both)
    case = coarse_case(DEMO_FORCE, {"simulator.steps_per_cycle": 25})
    geometry = build_geometry(case)
    CycleModel(case, geometry).run(
        geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm
    )
    assert refined[0] >= 20  # the start was refined at (nearly) every step
    assert worst[0] < 1e-9  # rad and mm

"""The solver's per-iteration and per-step Python compiled (issue 15, session 6) against the
numpy lines it replaces.

``solver_kernel._newton_trial`` (direction, step limit, norm, first trial pose),
``_merits``, ``_any_positive``, ``_gather_contact`` (``CycleSolver._remember_contact``),
``_tangent`` (``CycleSolver._tangent_guess``) and ``friction_kernel.force`` /
``start_step`` (``CycleSolver._friction_start``). Copies, products and comparisons are the
same operations as numpy's, so those are asked to be equal bit for bit; the two sums that
numpy hands to BLAS (a norm's dot product, K dq) are sequential here and are held to a few
ulps. Whole cycles, on the demo and on a jittered CAD-like insert in force control, with
the compiled Newton iteration against the numpy lines: the same iterations, poses within
1e-12.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, coarse_case, jittered_foundation

from adaptive_wear import contact_kernel, friction_kernel, simulator, solver_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import STEP_LIMIT, CycleSolver, Restraint, SimulatorSetup

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

EPS = np.finfo(float).eps


class _Solver(CycleSolver):
    """A CycleSolver with only what the small pieces read."""

    def __init__(self, setup, free):
        self.setup = setup
        self._tray_offset = 0.0
        self._slip_torque = None
        self._applied_cache = None
        self._step_cache = None
        self._loads_cache = {}
        self._prescribed_cache = {}
        self._applied_scratch = (np.empty(6), np.empty((6, 6)))
        self._set_free(free)


def _free_sets():
    return [
        (simulator.VV, simulator.SI),
        (simulator.VV, simulator.IE, simulator.AP, simulator.SI),
        (simulator.VV, simulator.IE, simulator.ML, simulator.AP, simulator.SI),
    ]


@pytest.mark.parametrize("free", _free_sets())
def test_newton_trial_equals_the_numpy_lines(free):
    """Direction (the same compiled solve as ``_direction``), its limit, the trial pose and
    the step size bit for bit; the norm within 2 ulps of numpy's ``sqrt(x . x)``."""
    rng = np.random.default_rng(len(free))
    s = _Solver(SimulatorSetup(control="force"), free)
    limit_free = STEP_LIMIT[s.free]
    for i in range(500):
        kmat = rng.normal(size=(6, 6)) * 1e3 + np.diag(rng.uniform(1e3, 1e5, 6))
        res = rng.normal(size=6) * 10.0 ** rng.uniform(-6, 3)
        q = rng.normal(size=6)
        radius = [1.0, 0.3, 0.05][i % 3]
        dq_ref = s._direction(kmat, res)
        ratio = float((np.abs(dq_ref) / (limit_free * radius)).max())
        if ratio > 1.0:
            dq_ref /= ratio
        q_ref = q.copy()
        q_ref[s.free] += 1.0 * dq_ref
        n_ref = s._norm(res)
        taken_ref = float((np.abs(dq_ref) / limit_free).max())
        dq, q_try = np.empty(len(free)), np.empty(6)
        status, n_res, taken = solver_kernel._newton_trial(
            kmat, res, q, s._free_i64, limit_free, radius, s._residual_scale, dq, q_try
        )
        assert status == solver_kernel.SOLVED
        np.testing.assert_array_equal(dq, dq_ref)
        np.testing.assert_array_equal(q_try, q_ref)
        assert taken == taken_ref
        assert abs(n_res - n_ref) <= 2 * EPS * n_ref
        m, n = solver_kernel._merits(res, s._free_i64, s._residual_scale)
        assert m == solver_kernel._scaled_max(res, s._free_i64, s._residual_scale)
        assert abs(n - n_ref) <= 2 * EPS * n_ref


def test_newton_trial_flags_what_the_numpy_lines_route_elsewhere():
    free = (simulator.VV, simulator.SI)
    s = _Solver(SimulatorSetup(), free)
    args = (STEP_LIMIT[s.free], 1.0, s._residual_scale, np.empty(2), np.empty(6))
    singular = np.eye(6)
    singular[np.ix_(free, free)] = [[1.0, 2.0], [2.0, 4.0]]
    res, q = np.arange(6.0), np.zeros(6)
    status = solver_kernel._newton_trial(singular, res, q, s._free_i64, *args)[0]
    assert status == solver_kernel.SINGULAR  # solve_step then takes the least squares
    poisoned = np.eye(6)
    poisoned[simulator.SI, simulator.VV] = np.nan
    status = solver_kernel._newton_trial(poisoned, res, q, s._free_i64, *args)[0]
    assert status == solver_kernel.NOT_FINITE  # the difference stiffness then
    tiny = np.eye(6) * 1e-310  # finite, but its inverse overflows: dq not finite
    status = solver_kernel._newton_trial(tiny, res * 1e10, q, s._free_i64, *args)[0]
    assert status == solver_kernel.NOT_FINITE
    # the fallback: least squares where singular, as _direction
    lsq = s._fallback_direction(singular, res, solver_kernel.SINGULAR, q, None, None, None, 0)
    np.testing.assert_array_equal(lsq, s._direction(singular, res))


def test_any_positive_and_gather_equal_the_masks():
    rng = np.random.default_rng(11)
    assert not solver_kernel._any_positive(np.zeros(5))
    assert not solver_kernel._any_positive(np.array([-1.0, np.nan, -0.0]))
    for k in (1, 7, 300, 1500):
        p = np.where(rng.random(k) < 0.4, rng.uniform(0, 30, k), 0.0)
        p[rng.random(k) < 0.1] = -0.0
        x, n, a = rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.uniform(0.05, 0.5, k)
        assert solver_kernel._any_positive(p) == bool((p > 0).any())
        bx, bn, bpa = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
        m = solver_kernel._gather_contact(p, x, n, a, bx, bn, bpa)
        c = p > 0
        assert m == int(c.sum())
        np.testing.assert_array_equal(bx[:m], x[c])
        np.testing.assert_array_equal(bn[:m], n[c])
        np.testing.assert_array_equal(bpa[:m], p[c] * a[c])


@pytest.mark.parametrize("control", ["displacement", "force"])
def test_tangent_equals_the_numpy_linearisation(control):
    """``_tangent`` against ``_tangent_guess``'s numpy lines (COMPILED_SOLVE off): the
    right-hand side within a few ulps of its largest term (K dq is a sequential sum here),
    the start within 1e-12 relative of its step."""
    rng = np.random.default_rng(5)
    setup = SimulatorSetup(
        control=control,
        load_offset_ml_mm=2.0,
        restraint=Restraint(ap_stiffness_N_per_mm=20.0, ie_stiffness_Nmm_per_deg=300.0),
    )
    s = _Solver(setup, setup.free_dofs())
    n = 30
    from test_solver_kernel import _inputs

    inputs = _inputs(n, rng)
    if control == "force":
        inputs = simulator.replace(inputs, ap_mm=None, ie_deg=None)
    for step in range(1, n):
        k1 = rng.normal(size=(6, 6)) * 1e3 + np.diag(rng.uniform(1e4, 1e5, 6))
        q1 = simulator._prescribed_pose(inputs, step - 1)
        q1[s.free] = rng.normal(size=len(s.free)) * 0.1
        poses = np.zeros((n, 6))
        poses[step - 1] = q1
        s._converged = (q1, k1, inputs, step - 1)
        fast = s._tangent_guess(inputs, step, poses)
        solver_kernel.COMPILED_SOLVE = False
        try:
            ref = s._tangent_guess(inputs, step, poses)
        finally:
            solver_kernel.COMPILED_SOLVE = True
        change = np.abs(ref - q1).max()
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * change)


def _contact(rng, m):
    x = rng.normal(size=(m, 3)) * [15.0, 12.0, 1.0] + [0.0, 0.0, -20.0]
    nrm = rng.normal(size=(m, 3)) * 0.1 + [0.0, 0.0, 1.0]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return x, nrm, rng.uniform(0.0, 3.0, m)


def test_friction_force_is_the_friction_kernels_force_bit_for_bit():
    rng = np.random.default_rng(2)
    origin = np.array([0.0, 0.0, 25.0])
    for m in (1, 40, 600):
        x, nrm, pa = _contact(rng, m)
        for _ in range(20):
            q = rng.normal(size=6) * [0.3, 0.02, 0.05, 0.3, 1.0, 0.2]
            q0 = q + rng.normal(size=6) * [0.01, 1e-3, 3e-3, 0.01, 0.05, 0.005]
            rot, org, _ = contact_kernel.pose(q, origin, 1.0)
            rot0, org0, _ = contact_kernel.pose(q0, origin, 1.0)
            gen, k, only = np.empty(6), np.empty((6, 6)), np.empty(6)
            friction_kernel.friction(x, nrm, pa, rot, org, rot0, org0, 0.04, 0.01, gen, k)
            friction_kernel.force(x, nrm, pa, rot, org, rot0, org0, 0.04, 0.01, only)
            np.testing.assert_array_equal(only, gen)


def _irregular_force_solver():
    """demo_force's coarse insert with its nodes jittered like an irregular CAD mesh
    (tests/test_speed.py's ``irregular``: positions by up to 0.3 of the spacing, normals
    tilted by up to 5 deg, areas by 0.5-1.5)."""
    case = coarse_case(DEMO_FORCE, {"simulator.steps_per_cycle": 30})
    g = build_geometry(case)
    model = CycleModel(case, g)
    fd = model.foundation(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    jittered = jittered_foundation(fd, seed=7, normals_first=False)
    return model, CycleSolver(jittered, origin_T=model.origin_T, setup=model.setup)


def _run(solver_or_model, inputs, args, compiled):
    was = solver_kernel.COMPILED_SOLVE
    solver_kernel.COMPILED_SOLVE = compiled
    try:
        if inputs is None:
            return solver_or_model.run(*args).result
        return solver_or_model.run(inputs)
    finally:
        solver_kernel.COMPILED_SOLVE = was


@pytest.mark.parametrize("which", ["demo", "irregular_force"])
def test_cycle_with_the_compiled_iteration_equals_the_numpy_lines(which, monkeypatch):
    """Whole cycles: the compiled Newton iteration and tangent against the numpy lines
    (COMPILED_SOLVE off: numpy's LAPACK solve too), every step's iterations identical,
    poses within 1e-12; and on the CAD-like insert every force-control step's compiled
    friction start within 1e-12 (rad, mm) of its numpy form."""
    if which == "demo":
        case = coarse_case(DEMO)
        g = build_geometry(case)
        target, inputs = CycleModel(case, g), None
        args = (g.insert.mesh, g.articular_nodes, g.thickness_mm)
    else:
        model, target = _irregular_force_solver()
        inputs, args = model.inputs, ()
        start = CycleSolver._friction_start
        worst, refined = [0.0], [0]

        def both(self, guess, *a):
            out = start(self, guess, *a)
            with contact_kernel.reference_path():
                ref = start(self, guess, *a)
            worst[0] = max(worst[0], float(np.abs(out - ref).max()))
            refined[0] += int(not np.array_equal(out, guess))
            return out

        monkeypatch.setattr(CycleSolver, "_friction_start", both)
    fast = _run(target, inputs, args, True)
    ref = _run(target, inputs, args, False)
    np.testing.assert_array_equal(fast.iterations, ref.iterations)
    np.testing.assert_allclose(fast.pose, ref.pose, rtol=0, atol=1e-12)
    assert math.isfinite(float(fast.residual.max()))
    if which != "demo":
        assert refined[0] >= 20
        assert worst[0] < 1e-12


def _spring_before(value, width, toe):
    """``simulator._spring`` as it was written before it called the compiled one (session
    5), kept here as the reference (its dead zone inlined)."""
    if toe <= 0:
        if width <= 0:
            return float(value), 1.0
        a = abs(value)
        blend = simulator.DEAD_ZONE_BLEND * width
        if a <= width - blend:
            return 0.0, 0.0
        if a >= width + blend:
            return value - math.copysign(1.0, value) * width, 1.0
        t = a - width + blend
        return math.copysign(1.0, value) * t * t / (4.0 * blend), t / (2.0 * blend)
    x = abs(value) - width
    if x <= 0:
        return 0.0, 0.0
    sign = math.copysign(1.0, value)
    if x < toe:
        return sign * x * x / (2.0 * toe), x / toe
    return sign * (x - 0.5 * toe), 1.0


def test_one_toe_linear_law_serves_springs_and_ligaments_bit_for_bit():
    """The restraint spring through ``_toe_linear`` (k = 1) equals its former Python form,
    and ``_toe_linear`` with a bundle's stiffness equals the numpy ``blankevoort_force``,
    bit for bit, across slack, toe, the toe's end and the linear region."""
    from adaptive_wear import ligaments

    rng = np.random.default_rng(9)
    values = np.concatenate([np.linspace(-5.0, 5.0, 20001), rng.normal(size=2000) * 3])
    for width, toe in ((0.0, 0.0), (2.0, 0.0), (1.0, 1.5), (0.0, 0.7), (0.3, 1e-3)):
        for v in values:
            v = float(v)
            expected = _spring_before(v, width, toe)
            assert solver_kernel._spring(v, width, toe) == expected
            assert simulator._spring(v, width, toe) == expected
            # the toe's end exactly
            assert solver_kernel._spring(width + toe, width, toe) == _spring_before(
                width + toe, width, toe
            )
    et = ligaments.TRANSITION_STRAIN
    strain = np.concatenate(
        [np.linspace(-0.05, 0.2, 5001), [0.0, -0.0, et, np.nextafter(et, 0), 1e-300]]
    )
    stiff = rng.uniform(100.0, 9000.0, len(strain))
    tension, slope = ligaments.blankevoort_force(strain, stiffness_N=stiff, transition_strain=et)
    for e, k, t_ref, s_ref in zip(strain, stiff, tension, slope, strict=True):
        t, s = solver_kernel._toe_linear(float(e), float(k), et)
        assert (t, s) == (t_ref, s_ref), e

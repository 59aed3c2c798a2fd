"""The solver's compiled small-matrix work (``solver_kernel``) against the numpy/Python
code it replaces.

Everything but the linear solve is written to give the same values bit for bit (the same
operations in the same order), so those tests ask for equality. The Newton solve is LU
with partial pivoting like LAPACK's ``dgesv``, whose arithmetic rounds differently; it is
held to the bound of backward-stable elimination (a few ulps times the condition number)
and, on whole cycles, to identical iteration counts and rates within 1e-12 relative.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, coarse_case

from adaptive_wear import contact_kernel, simulator, solver_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.ligaments import lenhart2015
from adaptive_wear.simulator import CycleSolver, Restraint, SimulatorSetup, StepInputs

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

EPS = np.finfo(float).eps


def _embedded(rng, k, h):
    """A 6 x 6 matrix holding h (k x k) at a random free set, other entries random."""
    free = np.sort(rng.choice(6, size=k, replace=False)).astype(np.int64)
    full = rng.normal(size=(6, 6)) * 1e3
    full[np.ix_(free, free)] = h
    return full, free


@pytest.mark.parametrize("k", range(1, 7))
def test_free_solve_equals_lapack_on_well_conditioned_systems(k):
    rng = np.random.default_rng(k)
    worst = 0.0
    for _ in range(300):
        h = rng.normal(size=(k, k)) + 3.0 * np.eye(k)
        h *= 10.0 ** rng.uniform(-3, 6)  # the scales of N/mm and N mm/rad
        full, free = _embedded(rng, k, h)
        res = rng.normal(size=6) * 10.0 ** rng.uniform(-8, 3)
        out = np.empty(k)
        assert solver_kernel._free_solve(full, res, free, out) == solver_kernel.SOLVED
        ref = np.linalg.solve(h, -res[free])
        cond = np.linalg.cond(h)
        err = np.abs(out - ref).max() / np.abs(ref).max()
        worst = max(worst, err / (cond * EPS))
    # both solves are backward stable: forward errors of order cond * eps each
    assert worst < 10.0


@pytest.mark.parametrize("k", range(2, 7))
def test_free_solve_on_ill_conditioned_systems(k):
    rng = np.random.default_rng(100 + k)
    for decades in (6, 10, 13):
        # singular values from 1 down to 10^-decades: cond = 10^decades
        u, _ = np.linalg.qr(rng.normal(size=(k, k)))
        v, _ = np.linalg.qr(rng.normal(size=(k, k)))
        h = u @ np.diag(np.logspace(0, -decades, k)) @ v.T
        full, free = _embedded(rng, k, h)
        res = rng.normal(size=6)
        out = np.empty(k)
        assert solver_kernel._free_solve(full, res, free, out) == solver_kernel.SOLVED
        ref = np.linalg.solve(h, -res[free])
        cond = np.linalg.cond(h)
        # the residual of each is small relative to |h| |x| (backward stability) ...
        for x in (out, ref):
            r = h @ x + res[free]
            assert np.abs(r).max() <= 100 * k * EPS * np.abs(h).max() * np.abs(x).max()
        # ... and the two agree to the conditioning
        assert np.abs(out - ref).max() <= 100 * cond * EPS * np.abs(ref).max()


def test_free_solve_flags_singular_and_non_finite_matrices():
    free = np.array([1, 2, 5], dtype=np.int64)
    full = np.eye(6)
    full[np.ix_(free, free)] = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]]
    res = np.ones(6)
    out = np.empty(3)
    assert solver_kernel._free_solve(full, res, free, out) == solver_kernel.SINGULAR
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(full[np.ix_(free, free)], -res[free])
    bad = np.eye(6)
    bad[2, 5] = np.nan
    assert solver_kernel._free_solve(bad, res, free, out) == solver_kernel.NOT_FINITE
    assert np.isnan(out).all()
    bad[2, 5] = np.inf
    out[:] = 0.0
    assert solver_kernel._free_solve(bad, res, free, out) == solver_kernel.NOT_FINITE
    assert np.isnan(out).all()
    # an entry outside the free rows and columns does not matter
    bad = np.eye(6)
    bad[0, 0] = np.nan
    assert solver_kernel._free_solve(bad, res, free, out) == solver_kernel.SOLVED
    np.testing.assert_array_equal(out, -res[free])


class _Solver(CycleSolver):
    """A CycleSolver with only what ``_direction``, ``_applied`` and ``_scaled`` read."""

    def __init__(self, setup, free):
        self.setup = setup
        self._tray_offset = 0.0
        self._slip_torque = None
        self._applied_cache = None
        self._step_cache = None
        self._set_free(free)


def test_direction_falls_back_to_least_squares_when_singular():
    free = [simulator.VV, simulator.SI]
    s = _Solver(SimulatorSetup(), free)
    k = np.eye(6)
    k[np.ix_(free, free)] = [[1.0, 2.0], [2.0, 4.0]]
    res = np.arange(6.0)
    h = k[np.ix_(free, free)]
    expected = np.linalg.lstsq(h, -res[free], rcond=None)[0]
    np.testing.assert_array_equal(s._direction(k, res), expected)
    np.testing.assert_array_equal(simulator._newton_direction(h, res[free]), expected)


SETUPS = {
    "displacement": SimulatorSetup(load_offset_ml_mm=3.5),
    "displacement_lateral": SimulatorSetup(load_offset_ml_mm=-2.0, medial_sign=-1),
    "force_linear": SimulatorSetup(
        control="force",
        restraint=Restraint(ap_stiffness_N_per_mm=9.3, ie_stiffness_Nmm_per_deg=370),
    ),
    "force_dead_zone": SimulatorSetup(
        control="force",
        load_offset_ml_mm=1.0,
        restraint=Restraint(
            ap_stiffness_N_per_mm=20.0,
            ie_stiffness_Nmm_per_deg=600.0,
            ap_dead_zone_mm=2.5,
            ie_dead_zone_deg=6.0,
        ),
    ),
    "force_toe": SimulatorSetup(
        control="force",
        medial_sign=-1,
        restraint=Restraint(
            ap_stiffness_N_per_mm=20.0,
            ie_stiffness_Nmm_per_deg=600.0,
            ap_dead_zone_mm=1.0,
            ie_dead_zone_deg=2.0,
            ap_toe_mm=1.5,
            ie_toe_deg=3.0,
        ),
    ),
    # the virtual ligaments are added in Python between the kernel's applied loads and
    # the finish (CycleSolver._evaluate); here through _applied
    "force_ligaments": SimulatorSetup(
        control="force",
        restraint=Restraint(ap_stiffness_N_per_mm=5.0, ie_stiffness_Nmm_per_deg=100.0),
        ligaments=lenhart2015(),
    ),
}


def _inputs(n, rng):
    return StepInputs(
        time_pct=np.linspace(0, 99, n),
        flexion_deg=rng.uniform(0, 60, n),
        axial_force_N=rng.uniform(100, 2600, n),
        ap_mm=rng.uniform(-5, 5, n),
        ie_deg=rng.uniform(-8, 8, n),
        ap_force_N=rng.uniform(-250, 150, n),
        ie_torque_Nm=rng.uniform(-5, 5, n),
    )


@pytest.mark.parametrize("name", list(SETUPS))
def test_applied_and_finish_equal_the_python_sequence(name):
    """``_applied`` (compiled) and ``_finish_applied`` against the Python ``_applied`` of
    the reference path plus ``contact_kernel.project`` and ``_add_basis_curvature``: equal
    bit for bit, over poses that cross every branch of the springs (dead zone, blend, toe,
    linear), stuck and slipping platform states."""
    setup = SETUPS[name]
    rng = np.random.default_rng(len(name))
    s = _Solver(setup, setup.free_dofs())
    inputs = _inputs(40, rng)
    ms = setup.medial_sign
    for step in range(40):
        q = rng.normal(size=6) * [0.5, 0.05, 0.12, 1.0, 3.0, 0.5]
        s._tray_offset = [0.0, 0.03, -0.07][step % 3]
        s._slip_torque = None if step % 4 else float(rng.normal() * 1e3)
        with contact_kernel.reference_path():
            # the Python _applied; the ligaments (compiled themselves when the kernels
            # are enabled) added as it adds them, outside the reference path
            plain = _Solver(replace(setup, ligaments=None), setup.free_dofs())
            plain._tray_offset, plain._slip_torque = s._tray_offset, s._slip_torque
            g_ref, k_ref = plain._applied(q, inputs, step)
        if setup.ligaments is not None:
            simulator._add_ligament_loads(g_ref, k_ref, q, setup)
        g, k = s._applied(q, inputs, step)
        np.testing.assert_array_equal(g, g_ref)
        np.testing.assert_array_equal(k, k_ref)
        rot, org, b = contact_kernel.pose(q, np.array([0.0, 1.0, 20.0]), ms)
        gen = rng.normal(size=6) * [300, 300, 2000, 5e3, 5e3, 5e3]
        kc = rng.normal(size=(6, 6)) * 1e4
        g_q, k_q = contact_kernel.project(b, gen, kc)
        simulator._add_basis_curvature(k_q, q, ms, gen)
        g_q += g_ref
        k_q += k_ref
        out_g, out_k = np.empty(6), np.empty((6, 6))
        par = s._applied_parameters()
        if setup.ligaments is None:
            w, ap, ie = s._step_loads(inputs, step)
            ag, ak = np.empty(6), np.empty((6, 6))
            solver_kernel._finish_applied(b, gen, kc, q, par, w, ap, ie, ag, ak, out_g, out_k)
        else:
            solver_kernel._finish(b, gen, kc, q, par[0], g, k, out_g, out_k)
        np.testing.assert_array_equal(out_g, g_q)
        np.testing.assert_array_equal(out_k, k_q)


def test_spring_kernel_equals_the_python_spring():
    assert solver_kernel.DEAD_ZONE_BLEND == simulator.DEAD_ZONE_BLEND
    values = np.linspace(-5.0, 5.0, 20001)
    for width, toe in ((0.0, 0.0), (2.0, 0.0), (1.0, 1.5), (0.0, 0.7)):
        for v in values:
            assert solver_kernel._spring(v, width, toe) == simulator._spring(float(v), width, toe)


def test_scaled_max_equals_numpy_and_propagates_nan():
    rng = np.random.default_rng(7)
    free = np.array([1, 2, 4, 5], dtype=np.int64)
    scale = np.array([0.05, 0.05, 1.0, 1.0])
    for _ in range(200):
        res = rng.normal(size=6) * 10.0 ** rng.uniform(-9, 3, size=6)
        expected = float((np.abs(res[free]) * scale).max())
        assert solver_kernel._scaled_max(res, free, scale) == expected
    for i in free:
        res = np.ones(6)
        res[i] = np.nan
        assert math.isnan(solver_kernel._scaled_max(res, free, scale))


def test_pose_transform_equals_the_product_of_the_three_rotations():
    rng = np.random.default_rng(3)
    origin = np.array([1.0, -2.0, 30.0])
    for i in range(3000):
        q = rng.normal(size=6) * [1.0, 0.1, 0.3, 1.0, 3.0, 1.0]
        q[1 + i % 3] = 0.0 if i % 2 else q[1 + i % 3]
        ms = 1 if i % 2 else -1
        rot, org = simulator.pose_transform(q, origin, ms)
        rz = simulator.rotation_matrix(2, ms * q[2])
        ry = simulator.rotation_matrix(1, q[1])
        rx = simulator.rotation_matrix(0, q[0])
        np.testing.assert_array_equal(rot, rz @ ry @ rx)
        np.testing.assert_array_equal(org, origin + q[3:])


def _outcome(path, compiled: bool):
    case = coarse_case(path)
    g = build_geometry(case)
    was = solver_kernel.COMPILED_SOLVE
    solver_kernel.COMPILED_SOLVE = compiled
    try:
        return CycleModel(case, g).run(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    finally:
        solver_kernel.COMPILED_SOLVE = was


@pytest.mark.parametrize("path", [DEMO, DEMO_FORCE], ids=["demo", "demo_force"])
def test_cycle_with_compiled_solve_matches_lapack(path):
    """The compiled Newton solve changes only the rounding: the same iterations in every
    step, poses within 1e-12, every law's rate within 1e-12 relative."""
    new, old = _outcome(path, True), _outcome(path, False)
    np.testing.assert_array_equal(new.result.iterations, old.result.iterations)
    np.testing.assert_allclose(new.result.pose, old.result.pose, rtol=0, atol=1e-12)
    for law, rates in old.rates.items():
        for key, value in rates.items():
            if isinstance(value, float):
                np.testing.assert_allclose(new.rates[law][key], value, rtol=1e-12, err_msg=key)

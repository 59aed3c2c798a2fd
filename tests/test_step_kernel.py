"""The compiled Newton step loop (``step_kernel``) against the Python loop it replaces.

``CycleSolver.solve_step`` runs its Newton loop in one compiled call and returns to Python
only for its rare branches; with ``step_kernel.ENABLED`` off it runs the Python loop (the
compiled pieces called one by one, as before). Every comparison here is exact: the same
evaluations in the same order give the same bits, so poses, residuals, iterations, the
pressures and every law's rate must be equal, not close. The cases cover both controls, a
jittered CAD-like insert whose edge walls engage (the walled-node branch), a rotating
platform (two inputs objects, stuck and slipping) and virtual ligaments (force control: the
Python loop), and the branches are counted so that each test shows the path it covers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, ROOT, coarse_case, jittered_foundation

from adaptive_wear import contact_kernel, step_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.errors import ConvergenceError
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import SI, CycleSolver

LIBRARY = ROOT / "cases" / "library"


@pytest.fixture
def statuses(monkeypatch):
    """Counts of the statuses ``step_kernel._run`` returns (its calls from the solver)."""
    counts: dict[int, int] = {}
    run = step_kernel._run

    def counting(*args):
        code = run(*args)
        counts[code] = counts.get(code, 0) + 1
        return code

    monkeypatch.setattr(step_kernel, "_run", counting)
    return counts


def _both(monkeypatch, statuses, fn):
    """(Python loop's result, compiled loop's result, the compiled loop's statuses)."""
    with monkeypatch.context() as m:
        m.setattr(step_kernel, "ENABLED", False)
        ref = fn()
    assert not statuses  # the Python loop never enters the kernel
    fast = fn()
    return ref, fast, dict(statuses)


def _same_outcome(ref, fast):
    a, b = ref.result, fast.result
    names = ("pose", "residual", "iterations", "pressure_MPa", "contact_force_N")
    for name in (*names, "contact_moment_Nmm", "backside_deg", "slides_mm"):
        x, y = getattr(a, name, None), getattr(b, name, None)
        if x is None:
            continue
        np.testing.assert_array_equal(np.asarray(y), np.asarray(x), err_msg=name)
    assert ref.rates.keys() == fast.rates.keys()
    for law, rates in ref.rates.items():
        for key, value in rates.items():
            if isinstance(value, float):
                assert fast.rates[law][key] == value or (
                    math.isnan(value) and math.isnan(fast.rates[law][key])
                ), (law, key)


def _model_run(case):
    geometry = build_geometry(case)

    def run():
        model = CycleModel(case, geometry)
        return model.run(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)

    return run


@pytest.mark.parametrize("path", [DEMO, DEMO_FORCE], ids=["displacement", "force"])
def test_cycle_equals_the_python_loop_bit_for_bit(path, monkeypatch, statuses):
    ref, fast, codes = _both(monkeypatch, statuses, _model_run(coarse_case(path)))
    _same_outcome(ref, fast)
    steps = len(ref.result.iterations)
    # every solve converges through the kernel: one CONVERGED_CHECK per solve at least
    assert codes.get(step_kernel.CONVERGED_CHECK, 0) >= steps
    if path == DEMO_FORCE:
        # the line search shortened (Python's pow) and the band was replaced mid-step
        assert codes.get(step_kernel.SHORTEN, 0) > 0
        assert codes.get(step_kernel.REBAND, 0) > 0
        # the first settle starts with no node in contact
        assert codes.get(step_kernel.APPROACH, 0) > 0


@pytest.mark.parametrize("walls_in_kernel", [True, False], ids=["walls-compiled", "walls-python"])
def test_jittered_insert_with_walled_nodes_equals_the_python_loop(
    walls_in_kernel, monkeypatch, statuses
):
    """demo_force's coarse insert jittered like a CAD mesh (seed 7, positions first: the
    draw tests/test_solver_compiled_steps.py runs), 30 steps: nodes under the edge walls
    take their root search in the compiled evaluation (``wall_kernel.evaluate``) or, with
    that off, in Python in the middle of the compiled loop (WALLED)."""
    monkeypatch.setattr(contact_kernel, "USE_WALLS_IN_KERNEL", walls_in_kernel)
    case = coarse_case(DEMO_FORCE, {"simulator.steps_per_cycle": 30})
    g = build_geometry(case)
    model = CycleModel(case, g)
    fd = model.foundation(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    jittered = jittered_foundation(fd, seed=7, normals_first=False)

    def run():
        solver = CycleSolver(jittered, origin_T=model.origin_T, setup=model.setup)
        return solver.run(model.inputs)

    ref, fast, codes = _both(monkeypatch, statuses, run)
    for name in ("pose", "residual", "iterations", "pressure_MPa"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    if not walls_in_kernel:
        assert codes.get(step_kernel.WALLED, 0) > 0


def test_rotating_platform_equals_the_python_loop(monkeypatch, statuses):
    """A rotating platform in displacement control (stuck: IE prescribed through the tray,
    slipping: IE free against the backside torque), coarse."""
    case = coarse_case(LIBRARY / "family_dc_rotating.toml", {"simulator.steps_per_cycle": 40})
    ref, fast, codes = _both(monkeypatch, statuses, _model_run(case))
    _same_outcome(ref, fast)
    assert codes.get(step_kernel.CONVERGED_CHECK, 0) >= 40


def test_ligaments_in_force_control_keep_the_python_loop(monkeypatch, statuses):
    """Virtual ligaments add their loads in Python between the applied loads and the
    projection: such steps run the Python loop (the kernel is never entered), unchanged."""
    case = coarse_case(LIBRARY / "reinders2014_stable.toml", {"simulator.steps_per_cycle": 30})
    ref, fast, codes = _both(monkeypatch, statuses, _model_run(case))
    _same_outcome(ref, fast)
    assert codes == {}


def _demo_solver():
    case = coarse_case(DEMO_FORCE, {"simulator.steps_per_cycle": 30})
    g = build_geometry(case)
    model = CycleModel(case, g)
    fd = model.foundation(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    return model, fd


def _step_both(monkeypatch, solve):
    """solve() with the Python loop, then compiled: each its result or ConvergenceError."""
    out = []
    for flag in (False, True):
        with monkeypatch.context() as m:
            m.setattr(step_kernel, "ENABLED", flag)
            try:
                out.append(solve())
            except ConvergenceError as e:
                out.append(e)
    return out


def _same_step(a, b):
    if isinstance(a, ConvergenceError):
        assert isinstance(b, ConvergenceError)
        assert (str(a), a.residual, a.step) == (str(b), b.residual, b.step)
        return
    q, merit, its, st, force, moment, nodes = a
    np.testing.assert_array_equal(b[0], q)
    assert (b[1], b[2]) == (merit, its)
    np.testing.assert_array_equal(b[3].pressure, st.pressure)
    np.testing.assert_array_equal(b[4], force)
    np.testing.assert_array_equal(b[5], moment)
    np.testing.assert_array_equal(b[6].index, nodes.index)


def test_rare_exits_equal_the_python_loop(monkeypatch, statuses):
    """The rare exits one step at a time, each the same result or the same error either way:
    a start turned far off (the cycle's angles in degrees read as radians, tens of degrees)
    and lifted 3 mm (singular and non-finite stiffnesses: the fallback directions and the
    difference stiffness; no convergence within the iterations: END), a start 20 mm above
    the insert (an empty band: the approach), patience used up at a tolerance below
    round-off (BREAK) and an iteration limit of 1 (END)."""
    from dataclasses import replace

    model, fd = _demo_solver()
    inputs = model.inputs
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    degrees = solver.run(inputs).pose
    poses = degrees.copy()
    poses[:, :3] = np.radians(degrees[:, :3])
    statuses.clear()
    step = 12

    def fresh(setup=model.setup):
        return CycleSolver(fd, origin_T=model.origin_T, setup=setup)

    def both(start, setup=model.setup, patience=None):
        def solve():
            return fresh(setup).solve_step(start, poses[step - 1], inputs, step, patience=patience)

        a, b = _step_both(monkeypatch, solve)
        _same_step(a, b)
        return a

    turned = degrees[step].copy()
    turned[SI] += 3.0
    assert isinstance(both(turned), ConvergenceError)
    for code in (step_kernel.FALLBACK, step_kernel.END):
        assert statuses.get(code, 0) > 0, code
    statuses.clear()
    off = poses[step].copy()
    off[SI] += 20.0
    assert len(fresh()._candidates(off).index) == 0
    both(off)
    assert statuses.get(step_kernel.APPROACH, 0) > 0
    statuses.clear()
    guess = 2.0 * poses[step - 1] - poses[step - 2]
    assert isinstance(both(guess, replace(model.setup, tolerance=1e-300), 2), ConvergenceError)
    assert statuses.get(step_kernel.BREAK, 0) == 1
    statuses.clear()
    both(guess, replace(model.setup, max_iterations=1))
    assert statuses.get(step_kernel.END, 0) == 1


def test_moved_equals_the_solvers_bit_for_bit():
    model, fd = _demo_solver()
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    rng = np.random.default_rng(3)
    for _ in range(2000):
        q_c = rng.normal(size=6) * rng.choice([1e-6, 1e-2, 1.0], size=6)
        q = q_c + rng.normal(size=6) * rng.choice([0.0, 1e-9, 1e-3, 0.3], size=6)
        solver._candidates_pose = tuple(q_c.tolist())
        assert step_kernel._moved(q, q_c, solver._lever_mm) == solver._moved(q)

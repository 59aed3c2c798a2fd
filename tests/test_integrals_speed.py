"""The compiled wear post-processing (``integrals_kernel``) against the numpy reference path.

Every cycle here is solved once; its history then goes through ``cycle.sliding_integrals``
both ways (``contact_kernel.reference_path()`` switches the compiled loops off). The two
sum the same terms in another order, so every integral agrees to rounding: asked here
within 1e-12 of the array's largest value, node by node (measured about 1e-14, the largest
being sigma*, a square root, near nodes of almost pure reciprocation), and every law's rate
within 1e-9 relative (the issue asks 1e-6). The analytic checks (rectangle, circle, ellipse
paths) of tests/test_integrals.py and tests/test_cross_shear.py run on the compiled path,
since ``cycle_integrals`` uses it whenever numba is there; the numpy path alone is run by
tests/test_speed.py's ADAPTIVE_WEAR_NUMBA=0 subprocess.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, ROOT, coarse_case, jittered_foundation

from adaptive_wear import contact_kernel, integrals_kernel
from adaptive_wear.cycle import CycleModel, _rates, sliding_integrals
from adaptive_wear.geometry import build_geometry
from adaptive_wear.integrals import CROSS_SHEAR_KEYS, cycle_integrals
from adaptive_wear.simulator import CycleResult, CycleSolver
from adaptive_wear.wear_laws import law_names, rates_from_depths, wear_depths

pytestmark = pytest.mark.skipif(not integrals_kernel.enabled(), reason="numba not installed")

INTEGRAL_TOL = 1e-12  # of the largest |value| of each array
RATE_RTOL = 1e-9


def _fields(integrals):
    """(name, array) of every per-node array of a CycleIntegrals."""
    for f in dataclasses.fields(integrals):
        value = getattr(integrals, f.name)
        if isinstance(value, dict):
            for key, a in value.items():
                yield f"{f.name}.{key}", a
        elif isinstance(value, np.ndarray):
            yield f.name, value


def assert_same_integrals(fast, ref):
    assert fast.n_steps == ref.n_steps
    assert list(fast.cross_shear) == list(ref.cross_shear)  # the same column order
    assert set(fast.cross_shear) == set(CROSS_SHEAR_KEYS)
    assert (fast.contact_time_s is None) == (ref.contact_time_s is None)
    expected = dict(_fields(ref))
    got = dict(_fields(fast))
    assert set(got) == set(expected)
    for name, b in expected.items():
        a = got[name]
        assert a.shape == b.shape, name
        scale = np.abs(b).max(initial=0.0)
        np.testing.assert_allclose(a, b, rtol=0, atol=INTEGRAL_TOL * scale, err_msg=name)


def _rates_both(model, integrals_fast, integrals_ref, areas):
    known = {*law_names(), *(law.name for law in model.extra_laws)}
    kwargs = dict(constant_set=model.constant_set, extra_laws=model.extra_laws)
    constants = {k: v for k, v in model.constants.items() if k in known}
    fast = _rates(
        wear_depths(integrals_fast, constants=constants, **kwargs),
        areas,
        density_mg_per_mm3=model.density,
    )
    ref = rates_from_depths(
        wear_depths(integrals_ref, constants=constants, **kwargs),
        areas,
        density_mg_per_mm3=model.density,
    )
    return fast, ref


@functools.cache
def _model(path, overrides=None):
    case = coarse_case(path, overrides)
    geometry = build_geometry(case)
    model = CycleModel(case, geometry)
    return model, (geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)


def _jittered(model, mesh, nodes, thickness):
    """The insert's nodes jittered like an irregular CAD mesh (as in tests/test_speed.py):
    positions by up to 0.3 of the spacing, normals by up to 5 deg, areas by +-50 %."""
    fd = model.foundation(mesh, nodes, thickness)
    return jittered_foundation(fd, seed=11)


CASES = {
    "demo": (DEMO, None),
    "demo_force": (DEMO_FORCE, None),
    "rotating": (ROOT / "cases" / "library" / "family_dc_rotating.toml", None),
    "irregular": (DEMO, None),
}


@pytest.fixture(scope="module", params=list(CASES))
def cycle(request):
    path, overrides = CASES[request.param]
    model, args = _model(path, overrides)
    if request.param == "irregular":
        fd = _jittered(model, *args)
        solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
        return request.param, model, solver.run(model.inputs), fd.areas
    outcome = model.run(*args)
    return request.param, model, outcome.result, outcome.node_areas_mm2


def test_sliding_integrals_equal_the_reference_path(cycle):
    name, model, result, areas = cycle
    fast = sliding_integrals(result, period_s=model.period_s)
    with contact_kernel.reference_path():
        ref = sliding_integrals(result, period_s=model.period_s)
    assert_same_integrals(fast, ref)
    touched = (result.pressure_MPa > 0).any(axis=0)
    # a real test: a patch of tens of nodes (coarse meshes: 57 to 277), most of the insert
    # never touched
    assert 50 < touched.sum() < 0.5 * touched.size, name
    assert np.all(fast.sliding_distance_mm[~touched] == 0)
    assert np.all(fast.cross_shear["aab_maxabs"][~touched] == 0)
    assert fast.cross_shear["aab"] is fast.cross_shear["projection"]
    # every measure takes values away from 0 somewhere, so each comparison means something
    for key, value in fast.cross_shear.items():
        assert value.max() > 1e-3, (name, key)

    fast_rates, ref_rates = _rates_both(model, fast, ref, areas)
    assert set(fast_rates) == set(ref_rates)
    for law, rates in ref_rates.items():
        for key, value in rates.items():
            assert fast_rates[law][key] == pytest.approx(value, rel=RATE_RTOL, abs=1e-15), (
                name,
                law,
                key,
            )


def _synthetic(rng, n_steps=60, k=300):
    """Histories with the awkward cases: nodes never in contact, single steps, exact
    reciprocation along an axis, zero-length steps in contact, slides out of contact,
    signed zeros, repeated directions (ties in the |cos| search's sort)."""
    p = rng.uniform(0.0, 20.0, (n_steps, k)) * (rng.random((n_steps, k)) < 0.3)
    ds = rng.normal(0.0, 0.5, (n_steps, k, 2))
    p[:, :40] = 0.0  # never in contact
    p[:, 40:50] = 0.0
    p[7, 40:50] = 3.0  # a single step
    ds[:, 50:60, 1] = 0.0  # reciprocation along ML
    ds[::2, 50:60, 0] = 0.2
    ds[1::2, 50:60, 0] = -0.2
    p[:, 50:60] = 5.0
    ds[::3, 60:70] = 0.0  # zero steps in contact
    ds[:, 70:80] = -0.0
    ds[:, 80:90] = np.array([0.3, -0.1])  # one direction repeated, both signs
    ds[::2, 80:90] *= -1.0
    p[:, 80:90] = np.linspace(1.0, 2.0, n_steps)[:, None]
    return p, ds


def test_cycle_integrals_equal_the_reference_on_awkward_histories():
    rng = np.random.default_rng(2)
    p, ds = _synthetic(rng)
    for period in (1.0, None):
        fast = cycle_integrals(p, ds, period_s=period)
        with contact_kernel.reference_path():
            ref = cycle_integrals(p, ds, period_s=period)
        assert_same_integrals(fast, ref)
    # nodes with equal (folded) directions: the exact tie order of the stable sort matters
    np.testing.assert_array_equal(fast.cross_shear["ml_ap"][50:60], 1.0)
    np.testing.assert_array_equal(fast.cross_shear["aab_maxabs"][50:60], 0.0)
    np.testing.assert_array_equal(fast.cross_shear["projection"][50:60], 0.0)
    assert np.all(fast.pressure_max_MPa[:40] == 0) and np.all(fast.tensor_work[:40] == 0)


def _history(p, ds) -> CycleResult:
    """A CycleResult carrying only a pressure and sliding history (the rest zeros)."""
    n = len(p)
    zeros = np.zeros(n)
    return CycleResult(
        time_pct=np.linspace(0, 100, n, endpoint=False),
        pose=np.zeros((n, 6)),
        axial_force_N=zeros,
        contact_force_N=np.zeros((n, 3)),
        contact_moment_Nmm=np.zeros((n, 3)),
        medial_force_N=zeros,
        lateral_force_N=zeros,
        medial_area_mm2=zeros,
        lateral_area_mm2=zeros,
        peak_pressure_MPa=zeros,
        residual=zeros,
        iterations=zeros,
        pressure_MPa=p,
        slides_mm=ds,
    )


def test_sliding_integrals_on_awkward_histories():
    """The trapezoidal weights of sliding_integrals on the synthetic histories."""
    rng = np.random.default_rng(4)
    result = _history(*_synthetic(rng))
    fast = sliding_integrals(result, period_s=0.8)
    with contact_kernel.reference_path():
        ref = sliding_integrals(result, period_s=0.8)
    assert_same_integrals(fast, ref)


@pytest.mark.parametrize(
    "where", ["pressure_nan", "pressure_negative", "slides_nan", "slides_nan_untouched"]
)
def test_bad_histories_raise_the_reference_path_errors(where):
    """sliding_integrals checks its weights and increments inside the compiled loop: the
    same ValueError as the reference path, or none where it raises none (an untouched node's
    increments are never looked at)."""
    rng = np.random.default_rng(6)
    p, ds = _synthetic(rng, n_steps=20, k=100)
    if where == "pressure_nan":
        p[3, 95] = np.nan
        p[2, 95] = 1.0  # the node is touched
    elif where == "pressure_negative":
        p[3, 95], p[4, 95] = -1.0, 0.0
        p[2, 95] = 0.5  # a trapezoid weight (0.5 - 1) / 1 < 0
    elif where == "slides_nan":
        ds[5, 97, 0] = np.nan
        p[:, 97] = 0.0
        p[9, 97] = 1.0  # out of contact at step 5: NaN x 0 is still NaN
    else:
        ds[5, 3, 1] = np.nan  # node 3 is never in contact
    result = _history(p, ds)
    outcomes = []
    for reference in (False, True):
        try:
            if reference:
                with contact_kernel.reference_path():
                    sliding_integrals(result, period_s=1.0)
            else:
                sliding_integrals(result, period_s=1.0)
            outcomes.append(None)
        except ValueError as err:
            outcomes.append(str(err))
    assert outcomes[0] == outcomes[1]
    assert (outcomes[0] is None) == (where == "slides_nan_untouched")


EDGE_CASES = {
    "no_nodes": (np.zeros((5, 0)), np.zeros((5, 0, 2))),
    "one_step": (np.array([[1.0, 0.0, 2.0]]), np.array([[[0.1, 0.2], [0.3, 0.0], [0.0, -0.4]]])),
    "never_in_contact": (np.zeros((4, 3)), np.ones((4, 3, 2))),
    "integers": (np.array([[1, 0], [2, 3]]), np.array([[[1, 0], [0, 1]], [[1, 1], [0, 2]]])),
    "float32": (np.ones((3, 2), np.float32), np.ones((3, 2, 2), np.float32)),
}


@pytest.mark.parametrize("name", list(EDGE_CASES))
def test_edge_cases_equal_the_reference(name):
    p, ds = EDGE_CASES[name]
    fast = cycle_integrals(p, ds)
    fast_sliding = sliding_integrals(_history(p.astype(float), ds.astype(float)), period_s=1.0)
    with contact_kernel.reference_path():
        ref = cycle_integrals(p, ds)
        ref_sliding = sliding_integrals(_history(p.astype(float), ds.astype(float)), period_s=1.0)
    assert_same_integrals(fast, ref)
    assert_same_integrals(fast_sliding, ref_sliding)

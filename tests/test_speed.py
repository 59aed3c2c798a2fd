"""The fast contact path (compiled kernel, band culling) against the numpy reference path.

``contact_kernel.reference_path()`` routes every evaluation through the numpy code that the
kernel replaces (``Foundation.state``, ``Foundation.candidates`` and the sums of
``CycleSolver._evaluate``), so each test runs the same problem both ways. The kernel sums
the same terms node by node instead of in numpy's pairwise order: the two agree to
rounding (measured 1e-14 relative on the rates), far inside the 1e-9 asked here; the issue
asks for 1e-6.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import DEMO, DEMO_FORCE, ROOT, coarse_case, jittered_foundation

from adaptive_wear import contact_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

RTOL = 1e-9


def _model(path, overrides=None):
    case = coarse_case(path, overrides)
    geometry = build_geometry(case)
    model = CycleModel(case, geometry)
    return model, (geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)


CASES = {
    "demo": (DEMO, None),
    "demo_force": (DEMO_FORCE, None),
    # log pressure law, lateral +x (medial sign -1), friction off: the other branches
    "log_mirrored_frictionless": (
        DEMO,
        {"material.contact_law": "log", "geometry.medial": "-x", "simulator.friction": 0.0},
    ),
    "rotating": (ROOT / "cases" / "library" / "family_dc_rotating.toml", None),
}


@pytest.mark.parametrize("name", list(CASES))
def test_cycle_rates_equal_the_reference_path(name):
    path, overrides = CASES[name]
    model, args = _model(path, overrides)
    fast = model.run(*args)
    with contact_kernel.reference_path():
        ref = model.run(*args)
    np.testing.assert_array_equal(fast.result.iterations, ref.result.iterations)
    np.testing.assert_allclose(fast.result.pose, ref.result.pose, rtol=0, atol=1e-9)
    scale = ref.result.pressure_MPa.max()
    np.testing.assert_allclose(fast.result.pressure_MPa, ref.result.pressure_MPa, atol=RTOL * scale)
    for law, rates in ref.rates.items():
        for key, value in rates.items():
            assert fast.rates[law][key] == pytest.approx(value, rel=RTOL, abs=1e-12), (law, key)


@pytest.fixture(scope="module")
def irregular():
    """The coarse demo with its insert nodes jittered like an irregular CAD mesh.

    Node positions move by up to 0.3 of the spacing and the normals tilt by up to 5 deg,
    node by node, so that nothing in the kernel can rely on the parametric grid.
    """
    model, (mesh, nodes, thickness) = _model(DEMO)
    fd = model.foundation(mesh, nodes, thickness)
    jittered = jittered_foundation(fd, seed=7, normals_first=False)
    solver = CycleSolver(jittered, origin_T=model.origin_T, setup=model.setup)
    return model, solver


def _poses(solver):
    """Poses over the flexion range, lowered into contact; some put nodes under the walls."""
    rng = np.random.default_rng(3)
    out = []
    for flex in np.radians([0.0, 15.0, 35.0, 60.0]):
        # ML shifts of 6-9 mm bring the intercondylar notch or an outer side over the dish
        for ml in (rng.uniform(-1.0, 1.0), rng.uniform(6.0, 9.0), -rng.uniform(6.0, 9.0)):
            q = np.array([flex, rng.uniform(-0.02, 0.02), rng.uniform(-0.1, 0.1), 0.0, 0.0, 0.0])
            q[3] = ml
            q[4] = rng.uniform(-2.0, 2.0)
            with contact_kernel.reference_path():
                q = solver._approach(q)
            q[5] -= rng.uniform(0.3, 0.8)
            out.append(q)
    return out


def test_evaluation_equals_the_reference_on_an_irregular_mesh(irregular):
    model, solver = irregular
    inputs = model.inputs
    walled = in_contact = 0
    for j, q in enumerate(_poses(solver)):
        q_prev = q + np.array([-0.02, 0.001, 0.01, 0.05, 0.3, -0.01])
        prev = pose_transform(q_prev, solver.origin_T, solver.setup.medial_sign)
        with contact_kernel.reference_path():
            nodes = solver._candidates(q)
            res0, k0, st0, f0, m0 = solver._evaluate(q, prev, nodes, inputs, j)
        res1, k1, st1, f1, m1 = solver._evaluate(q, prev, nodes, inputs, j)
        in_contact += st0.contact.size
        np.testing.assert_array_equal(st1.contact, st0.contact)
        np.testing.assert_allclose(st1.pressure, st0.pressure, rtol=1e-12, atol=1e-12)
        scale = np.abs(res0).max()
        np.testing.assert_allclose(res1, res0, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(k1, k0, rtol=0, atol=1e-12 * np.abs(k0).max())
        np.testing.assert_allclose(np.concatenate([f1, m1]), np.concatenate([f0, m0]), atol=1e-9)
        rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
        _, _, wall = solver.foundation.field.evaluate((nodes.positions - org) @ rot, with_wall=True)
        walled += int(wall.sum())
    assert in_contact > 200
    assert walled > 0  # the edge-wall branch was exercised


def test_band_equals_the_reference_candidates(irregular):
    _, solver = irregular
    fd = solver.foundation
    for q in _poses(solver):
        rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
        for margin in (0.0, 0.1, 2.0):
            with contact_kernel.reference_path():
                ref = fd.candidates(rot, org, margin)
            np.testing.assert_array_equal(fd.candidates(rot, org, margin), ref)


def test_rough_arctan2_error_is_within_its_bound():
    rng = np.random.default_rng(0)
    y, x = rng.standard_normal((2, 20000))
    t = np.linspace(-np.pi, np.pi, 20001)
    y = np.concatenate([y, np.sin(t), [0.0, 1.0, -1.0]])
    x = np.concatenate([x, np.cos(t), [1.0, 0.0, 0.0]])
    rough = np.array([contact_kernel._atan2_rough(a, b) for a, b in zip(y, x, strict=True)])
    err = np.abs(np.angle(np.exp(1j * (rough - np.arctan2(y, x)))))
    assert err.max() < 2.1e-4  # measured 2.03e-4, at 45 deg
    assert err.max() < contact_kernel.ROUGH_ATAN2_ERROR_RAD / 4


FALLBACK = r"""
import json
from adaptive_wear import contact_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from conftest import coarse_case, DEMO

assert not contact_kernel.AVAILABLE and not contact_kernel.enabled()
case = coarse_case(DEMO)
geometry = build_geometry(case)
outcome = CycleModel(case, geometry).run(
    geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm
)
print(json.dumps({k: v["volume_mm3_per_Mc"] for k, v in outcome.rates.items()}))
"""


def test_without_numba_the_numpy_path_gives_the_same_rates():
    """ADAPTIVE_WEAR_NUMBA=0 stands for a machine without numba: the numpy path runs."""
    env = dict(os.environ, ADAPTIVE_WEAR_NUMBA="0", PYTHONPATH=str(ROOT / "tests"))
    out = subprocess.run(
        [sys.executable, "-c", FALLBACK], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    numpy_rates = json.loads(out.stdout.strip().splitlines()[-1])
    model, args = _model(DEMO)
    fast = model.run(*args)
    for law, value in numpy_rates.items():
        assert fast.rates[law]["volume_mm3_per_Mc"] == pytest.approx(value, rel=RTOL), law


def test_sliding_increments_follow_the_material_point(irregular):
    """Each increment is where the femoral material point over node i at step j is at j + 1.

    The point is X = R_j^T (x_i - o_j) in the femoral frame; at step j + 1 it is at
    R_j+1 X + o_j+1 (periodic), and the increment is that minus x_i, in (e_ml, e_ap).
    """
    _, solver = irregular
    rng = np.random.default_rng(5)
    n = 7
    poses = np.column_stack(
        [
            rng.uniform(0.0, 1.0, n),
            rng.uniform(-0.05, 0.05, n),
            rng.uniform(-0.1, 0.1, n),
            rng.uniform(-1.0, 1.0, n),
            rng.uniform(-5.0, 5.0, n),
            rng.uniform(-0.5, 0.5, n),
        ]
    )
    nodes = np.arange(0, len(solver.foundation.positions), 3)
    got = solver.sliding_increments(poses, nodes)
    x = solver.foundation.positions[nodes]
    for j in range(n):
        rot, org = pose_transform(poses[j], solver.origin_T, solver.setup.medial_sign)
        rot1, org1 = pose_transform(poses[(j + 1) % n], solver.origin_T, solver.setup.medial_sign)
        ds = ((x - org) @ rot) @ rot1.T + org1 - x
        expected = np.column_stack(
            [(ds * solver.e_ml[nodes]).sum(axis=1), (ds * solver.e_ap[nodes]).sum(axis=1)]
        )
        np.testing.assert_allclose(got[j], expected, rtol=0, atol=1e-12)

"""The compiled friction of held pressures (``friction_kernel.friction`` and ``force``) keeps
its 42 running sums in registers (issue 15, session 7): each sum must still get the same
terms in the same order, without contraction into fused multiply-adds.

The compiled functions are compared bit for bit with themselves run as plain Python
(``py_func``: Python floats are IEEE doubles, one rounding an operation, in the written
order), on random contact sets and on the contact of the coarse demo_force insert and of
its jittered CAD-like copy (``conftest.jittered_foundation``) at probe poses."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO_FORCE, coarse_case, contact_probes, jittered_foundation

from adaptive_wear import contact_kernel, friction_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


def _both(x, n, pa, rot, org, rot0, org0, mu, eps):
    """(gen, k, force's gen) compiled and as plain Python."""
    out = []
    for fr, fo in (
        (friction_kernel.friction, friction_kernel.force),
        (friction_kernel.friction.py_func, friction_kernel.force.py_func),
    ):
        gen, k, only = np.full(6, np.nan), np.full((6, 6), np.nan), np.full(6, np.nan)
        fr(x, n, pa, rot, org, rot0, org0, mu, eps, gen, k)
        fo(x, n, pa, rot, org, rot0, org0, mu, eps, only)
        out.append((gen, k, only))
    return out


def _assert_same(compiled, plain):
    for a, b in zip(compiled, plain, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(compiled[2], compiled[0])  # force = friction's gen


def test_friction_sums_equal_plain_python_on_random_contacts():
    rng = np.random.default_rng(31)
    origin = np.array([0.0, 0.0, 25.0])
    for m in (0, 1, 2, 7, 64, 300):
        x = rng.normal(size=(m, 3)) * [12.0, 10.0, 1.0]
        n = rng.normal(size=(m, 3)) * 0.1 + [0.0, 0.0, 1.0]
        n /= np.linalg.norm(n, axis=1)[:, None]
        pa = rng.uniform(0.0, 3.0, m)
        for _ in range(6):
            q = rng.normal(size=6) * [0.3, 0.02, 0.05, 0.3, 1.0, 0.2]
            # slips from far beyond the regularisation down to well inside it
            q0 = q + rng.normal(size=6) * [0.01, 1e-3, 3e-3, 0.01, 0.05, 0.005] * rng.choice(
                [1.0, 1e-3, 1e-6]
            )
            rot, org, _ = contact_kernel.pose(q, origin, 1.0)
            rot0, org0, _ = contact_kernel.pose(q0, origin, 1.0)
            eps = float(rng.choice([0.01, 1e-3]))
            _assert_same(*_both(x, n, pa, rot, org, rot0, org0, 0.04, eps))


@pytest.mark.parametrize("insert", ["demo_force", "jittered"])
def test_friction_sums_equal_plain_python_on_the_inserts_contact(insert):
    case = coarse_case(DEMO_FORCE)
    g = build_geometry(case)
    model = CycleModel(case, g)
    fd = model.foundation(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    if insert == "jittered":
        fd = jittered_foundation(fd, seed=23)
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    rng = np.random.default_rng(5)
    seen = 0
    for rot, org, prev, nodes in contact_probes(
        solver, rng, [(5.0, 0.0), (20.0, -1.0), (40.0, 1.0)], (0.1, 0.4)
    ):
        with contact_kernel.reference_path():
            st = fd.state(rot, org, nodes)
        c = st.pressure > 0
        x, n = nodes.positions[c], nodes.normals[c]
        pa = st.pressure[c] * nodes.areas[c]
        seen += len(pa)
        _assert_same(*_both(x, n, pa, rot, org, prev[0], prev[1], 0.04, 0.01))
    assert seen > 60  # the probes did press the femur in

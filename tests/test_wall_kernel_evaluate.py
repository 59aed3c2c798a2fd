"""The walled nodes' root search inside the compiled evaluation (``wall_kernel.evaluate``).

``contact_kernel.loads`` used to run ``_evaluate`` (whose load pass leaves out the nodes under
an edge wall), return to Python, run ``Foundation.penetration`` on those nodes and the load
pass again with their depths and normals. ``wall_kernel.evaluate`` does the same in one
compiled call: the same stages and arctan2 calls of the root search, then one load pass.
Every array ``loads`` returns must be the same, bit for bit, as the Python fallback's, on a
jittered, CAD-like insert (``conftest.jittered_foundation``) at poses with 0 to many walled
nodes, with and without friction, linear and log law, and in bands whose walled nodes are
more than ``wall_kernel.SPECULATE_NODES`` (the root search's other arctan2 branch).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model, foundation_copy, jittered_foundation

from adaptive_wear import contact_kernel, wall_kernel
from adaptive_wear.foundation import Foundation
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


@pytest.fixture(scope="module")
def jittered():
    model, fd = coarse_model(DEMO)
    moved = jittered_foundation(fd, seed=23)
    return CycleSolver(moved, origin_T=model.origin_T, setup=model.setup)


def _poses(solver, rng, n, deepest_mm=1.5):
    """(rotation, origin, previous pose) at n random poses pressed 0.1 mm to deepest_mm into
    the insert, many with the femur shifted medially or laterally so that nodes lie under the
    walls."""
    out = []
    for _ in range(n):
        q = np.array(
            [
                np.radians(rng.uniform(0.0, 70.0)),
                rng.uniform(-0.05, 0.05),
                rng.uniform(-0.1, 0.1),
                rng.choice([rng.uniform(-1.0, 1.0), rng.uniform(-10.0, 10.0)]),
                rng.uniform(-4.0, 4.0),
                0.0,
            ]
        )
        with contact_kernel.reference_path():
            q = solver._approach(q)
        q[5] -= rng.uniform(0.1, deepest_mm)
        rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
        step = rng.normal(size=6) * np.array([0.01, 0.002, 0.005, 0.05, 0.2, 0.02])
        prev = pose_transform(q + step, solver.origin_T, solver.setup.medial_sign)
        out.append((rot, org, prev))
    return out


def _walled_count(fd, rot, org, nodes):
    _, _, wall = fd.field.evaluate((nodes.positions - org) @ rot, with_wall=True)
    return int(wall.sum())


def _both(fd, rot, org, nodes, prev, mu, eps, monkeypatch):
    got = contact_kernel.loads(fd, rot, org, nodes, prev, mu, eps)
    got = [a.copy() for a in got]
    with monkeypatch.context() as m:
        m.setattr(contact_kernel, "USE_WALLS_IN_KERNEL", False)
        want = contact_kernel.loads(fd, rot, org, nodes, prev, mu, eps)
    return got, want


@pytest.mark.parametrize("law", ["log", "linear"])
def test_in_kernel_walls_equal_the_python_fallback(jittered, law, monkeypatch):
    if not wall_kernel._fused_ok():  # pragma: no cover - another BLAS
        pytest.skip("numpy's products are not the fused ones here: the kernel path is off")
    fd = jittered.foundation
    if law != fd.law:
        src = fd
        fd = Foundation(
            positions=src.positions, normals=src.normals, areas=src.areas,
            thickness=src.thickness, modulus_MPa=src.modulus, law=law, field=src.field,
        )  # fmt: skip
    rng = np.random.default_rng(7 if law == "log" else 8)
    walled_total, walled_evals, contact_total = 0, 0, 0
    for rot, org, prev in _poses(jittered, rng, 24):
        nodes = fd.nodes(contact_kernel.band(fd, rot, org, 1.0))
        nw = _walled_count(fd, rot, org, nodes)
        walled_total += nw
        walled_evals += nw > 0
        for mu in (0.0, 0.04):
            got, want = _both(fd, rot, org, nodes, prev, mu, 1e-3, monkeypatch)
            for a, b in zip(got, want, strict=True):
                np.testing.assert_array_equal(a, b)
            contact_total += int((got[0] > 0).sum())
    # the comparison covers the walled branch (many walled evaluations) and real contact
    assert walled_evals >= 6
    assert walled_total >= 30
    assert contact_total > 500


def test_more_walled_nodes_than_the_speculative_bracket(jittered, monkeypatch):
    """A band whose walled nodes outnumber SPECULATE_NODES: the root search's arctan2 over
    the points asked for only (the other branch of the loop)."""
    if not wall_kernel._fused_ok():  # pragma: no cover
        pytest.skip("numpy's products are not the fused ones here")
    fd = jittered.foundation
    rng = np.random.default_rng(31)
    best = None
    for rot, org, prev in _poses(jittered, rng, 40, deepest_mm=3.0):
        nodes = fd.nodes(contact_kernel.band(fd, rot, org, 3.0))
        nw = _walled_count(fd, rot, org, nodes)
        if best is None or nw > best[0]:
            best = (nw, rot, org, prev, nodes)
    nw, rot, org, prev, nodes = best
    assert nw > wall_kernel.SPECULATE_NODES
    got, want = _both(fd, rot, org, nodes, prev, 0.04, 1e-3, monkeypatch)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_walled_nodes_depths_are_the_reference_root_search(jittered):
    """``_walled_fixed`` gives ``Foundation.penetration``'s depths and normals at the walled
    nodes, in band order, and -1 rows elsewhere."""
    if not wall_kernel._fused_ok():  # pragma: no cover
        pytest.skip("numpy's products are not the fused ones here")
    fd = jittered.foundation
    rng = np.random.default_rng(3)
    checked = 0
    for rot, org, _ in _poses(jittered, rng, 16):
        nodes = fd.nodes(contact_kernel.band(fd, rot, org, 1.0))
        _, _, wall = fd.field.evaluate((nodes.positions - org) @ rot, with_wall=True)
        k = len(nodes.index)
        # the Newton passes' flags: the cells of both iterations' points, a superset of the
        # nodes' own cells; taken from the kernel itself
        work = contact_kernel._work(fd, k)
        contact_kernel.loads(fd, rot, org, nodes, (rot, org), 0.0, 1e-3)
        walled_n = work[6].copy()
        assert walled_n[wall].all()
        if not walled_n.any():
            continue
        flat, wall_cell, params = wall_kernel._tables(fd.field, 2)
        atan2 = contact_kernel._atan2_loop()
        fixed = np.empty(k, dtype=np.int64)
        nw, dw, nuw = wall_kernel._walled_fixed(
            walled_n, nodes.positions, nodes.normals, rot, org, flat, wall_cell, params,
            *atan2, np.zeros(7, dtype=np.int64), fixed,
        )  # fmt: skip
        w = np.flatnonzero(walled_n)
        assert nw == len(w)
        np.testing.assert_array_equal(fixed[w], np.arange(nw))
        assert (np.delete(fixed, w) == -1).all()
        d_ref, nu_ref = foundation_copy(fd).penetration(rot, org, contact_kernel._subset(nodes, w))
        np.testing.assert_array_equal(dw, d_ref)
        np.testing.assert_array_equal(nuw, nu_ref)
        checked += nw
    assert checked >= 10

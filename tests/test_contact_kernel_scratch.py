"""The compiled evaluation's scratch and node order: ``contact_kernel.loads`` node by node.

``loads`` keeps its Newton state on the foundation between evaluations, in rows carved from
one buffer with room for bands larger than the current one (``_work``), and its Newton
passes run in three loops per iteration, two of them vectorised (``_newton``). Nothing a
node gets may depend on the other nodes of the band, on the order of the band, or on the
bands evaluated before:

- a sequence of bands of different sizes (smaller, larger than the room, the first again)
  gives, at every call, the arrays a fresh foundation gives (bit for bit);
- the band shuffled gives each node's depth, pressure and dp/dd bit for bit, and the force,
  moment and stiffness (sums in another order) within 1e-13 of their largest entry;
- a band cut to a single node, to five nodes (a vectorised loop's four lanes and a
  remainder), to every third node, gives those nodes' values of the whole band.

On a jittered insert (nodes moved by up to 0.3 spacings, normals tilted by up to 5 deg,
areas scaled by 0.5-1.5) so that nothing relies on the parametric grid, at poses that put
nodes under the edge walls (the reference root-search branch) as well as in the dish.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model, foundation_copy, jittered_foundation

from adaptive_wear import contact_kernel
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

MU, EPS_MM = 0.04, 1e-3


@pytest.fixture(scope="module")
def jittered():
    model, fd = coarse_model(DEMO)
    moved = jittered_foundation(fd, seed=11)
    return CycleSolver(moved, origin_T=model.origin_T, setup=model.setup)


@pytest.fixture(scope="module")
def cases(jittered):
    """(rotation, origin, previous pose, band NodeSet) at poses in the dish and at the walls."""
    solver = jittered
    rng = np.random.default_rng(5)
    out = []
    for flex_deg, ml in ((5.0, 0.3), (30.0, 7.5), (55.0, -8.0), (20.0, -0.5)):
        q = np.array([np.radians(flex_deg), 0.01, 0.03, ml, rng.uniform(-1.5, 1.5), 0.0])
        with contact_kernel.reference_path():
            q = solver._approach(q)
        q[5] -= 0.5
        rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
        q_prev = q + np.array([-0.03, 0.001, 0.01, 0.05, 0.3, -0.01])
        prev = pose_transform(q_prev, solver.origin_T, solver.setup.medial_sign)
        index = contact_kernel.band(solver.foundation, rot, org, 1.0)
        out.append((rot, org, prev, solver.foundation.nodes(index)))
    return out


def _fresh(fd, rot, org, nodes, prev):
    """loads on a copy of the foundation that has never evaluated (no scratch kept)."""
    copy = foundation_copy(fd)
    return contact_kernel.loads(copy, rot, org, nodes, prev, MU, EPS_MM)


def _walled(fd, rot, org, nodes):
    _, _, wall = fd.field.evaluate((nodes.positions - org) @ rot, with_wall=True)
    return int(wall.sum())


def test_scratch_of_earlier_bands_changes_nothing(jittered, cases):
    fd = jittered.foundation
    sizes = [len(c[3].index) for c in cases]
    assert max(sizes) > contact_kernel.BAND_ROOM * min(sizes)  # the room is outgrown
    assert sum(_walled(fd, *c[:2], c[3]) for c in cases) > 0
    in_contact = 0
    for rot, org, prev, nodes in cases + cases[:1]:
        got = contact_kernel.loads(fd, rot, org, nodes, prev, MU, EPS_MM)
        want = _fresh(fd, rot, org, nodes, prev)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        in_contact += int((got[0] > 0).sum())
    assert in_contact > 100


def test_band_order_changes_no_node_and_the_sums_by_rounding_only(jittered, cases):
    fd = jittered.foundation
    rng = np.random.default_rng(2)
    for rot, org, prev, nodes in cases:
        p, dp, d, gen, kc = contact_kernel.loads(fd, rot, org, nodes, prev, MU, EPS_MM)
        perm = rng.permutation(len(nodes.index))
        shuffled = contact_kernel._subset(nodes, perm)
        p2, dp2, d2, gen2, kc2 = contact_kernel.loads(fd, rot, org, shuffled, prev, MU, EPS_MM)
        np.testing.assert_array_equal(p2, p[perm])
        np.testing.assert_array_equal(dp2, dp[perm])
        np.testing.assert_array_equal(d2, d[perm])
        np.testing.assert_allclose(gen2, gen, rtol=0, atol=1e-13 * np.abs(gen).max())
        np.testing.assert_allclose(kc2, kc, rtol=0, atol=1e-13 * np.abs(kc).max())


def test_a_node_gets_the_same_values_in_any_band(jittered, cases):
    fd = jittered.foundation
    rot, org, prev, nodes = cases[0]
    p, dp, d, _, _ = contact_kernel.loads(fd, rot, org, nodes, prev, MU, EPS_MM)
    loaded = np.flatnonzero(p > 0)
    assert loaded.size > 20
    k = len(nodes.index)
    # one node; five (a vectorised loop's 4 lanes plus a remainder); every third node
    for w in (loaded[:1], np.arange(5), np.arange(0, k, 3), loaded):
        sub = contact_kernel._subset(nodes, w)
        p1, dp1, d1, _, _ = contact_kernel.loads(fd, rot, org, sub, prev, MU, EPS_MM)
        np.testing.assert_array_equal(p1, p[w])
        np.testing.assert_array_equal(dp1, dp[w])
        np.testing.assert_array_equal(d1, d[w])

"""The band search's work around the search itself, and its queued field reads (issue 15,
session 7).

- ``band_index`` is built once a cycle (``CycleModel`` makes a new Foundation each
  cycle): the compiled build (one radix sort of a packed key, compiled balls) gives the
  index of the numpy build (six-key lexsort, reduceat balls) array for array, also for
  nodes at negative coordinates (floor division of negative cells) and with many nodes in
  one leaf (ties kept in node order); nodes kilometres apart (packed keys beyond int64)
  get the lexsort build.
- ``contact_kernel.gather`` gives ``Foundation.nodes``' arrays value for value, and
  ``CycleSolver._candidates`` the same NodeSet on the compiled and the reference path.
- ``_band`` queues the nodes that need the field (``_drain``, ``QUEUE_NODES`` at a time,
  their cells fetched ahead): over random pose sequences (small steps, jumps, flexion 0-90
  deg, the femur shifted over the edge walls and off the field) on the demo insert and on
  a CAD-like jittered copy, every band equals the numpy reference for margins 0 to 2 mm,
  including bands of many times QUEUE_NODES nodes (several full queues and a partial last
  one) and of fewer.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DEMO, coarse_model, foundation_copy, jittered_foundation

from adaptive_wear import contact_kernel
from adaptive_wear.foundation import Foundation
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


@pytest.fixture(scope="module")
def demo():
    model, fd = coarse_model(DEMO)
    return CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


@pytest.fixture(scope="module")
def irregular(demo):
    fd = jittered_foundation(demo.foundation, seed=7)
    return CycleSolver(fd, origin_T=demo.origin_T, setup=demo.setup)


def _copy(fd, positions=None) -> Foundation:
    """A Foundation with fd's data (its own caches), at ``positions`` if given."""
    at = fd.positions if positions is None else positions
    return foundation_copy(fd, positions=np.array(at, float))


def _numpy_index(fd):
    """``band_index`` as built before session 7 (lexsort and reduceat), for comparison."""
    pos = fd.positions
    spacing = float(np.sqrt(np.median(fd.areas)))
    side = spacing * np.sqrt(contact_kernel.LEAF_NODES)
    order, leaf_start, block_start = contact_kernel._index_order_numpy(pos, side)
    spos = np.ascontiguousarray(pos[order])
    heads = leaf_start[:-1]

    def balls(starts):
        heads = starts[:-1]
        lo = np.minimum.reduceat(spos, heads, axis=0)
        hi = np.maximum.reduceat(spos, heads, axis=0)
        centre = 0.5 * (lo + hi)
        d = np.sqrt(((spos - np.repeat(centre, np.diff(starts), axis=0)) ** 2).sum(axis=1))
        return np.column_stack([centre, np.maximum.reduceat(d, heads)])

    assert len(heads) == len(leaf_start) - 1
    return spos, order, leaf_start, balls(leaf_start), block_start, balls(leaf_start[block_start])


@pytest.mark.parametrize("which", ["demo", "irregular"])
@pytest.mark.parametrize("shift_mm", [0.0, -1000.0, 333.3])
def test_compiled_index_equals_the_numpy_build(request, which, shift_mm):
    fd = request.getfixturevalue(which).foundation
    moved = _copy(fd, fd.positions + np.array([shift_mm, -0.5 * shift_mm, shift_mm]))
    built = contact_kernel.band_index(moved)
    expected = _numpy_index(moved)
    for got, want in zip(built, expected, strict=True):
        assert got.dtype == want.dtype or got.dtype.kind == want.dtype.kind == "i"
        np.testing.assert_array_equal(got, want)
    # every node once, and every node inside its leaf's ball
    spos, order, leaf_start, leaf_ball = built[:4]
    np.testing.assert_array_equal(np.sort(order), np.arange(len(fd.positions)))
    leaf_of = np.repeat(np.arange(len(leaf_ball)), np.diff(leaf_start))
    dist = np.linalg.norm(spos - leaf_ball[leaf_of, :3], axis=1)
    assert (dist <= leaf_ball[leaf_of, 3]).all()


def test_index_of_nodes_far_apart_falls_back_to_the_lexsort_build(demo):
    """Nodes kilometres apart: the packed keys would overflow an int64, so the compiled
    build declines and the lexsort build gives the index (the same arrays as it)."""
    fd = demo.foundation
    pos = fd.positions.copy()
    pos[:3] += np.array([[3e6, 0.0, 0.0], [0.0, -3e6, 0.0], [0.0, 0.0, 3e6]])
    far = _copy(fd, pos)
    spacing = float(np.sqrt(np.median(far.areas)))
    side = spacing * np.sqrt(contact_kernel.LEAF_NODES)
    assert not contact_kernel._index_order(far.positions, side)[0]
    built = contact_kernel.band_index(far)
    for got, want in zip(built, _numpy_index(far), strict=True):
        np.testing.assert_array_equal(got, want)
    # the compiled build is used where the keys fit
    assert contact_kernel._index_order(fd.positions, side)[0]


def test_index_keeps_ties_in_node_order(demo):
    """Nodes sharing a leaf (here: the same node repeated) stay in node order."""
    fd = demo.foundation
    pos = np.repeat(fd.positions[:50], 5, axis=0)
    tied = Foundation(
        positions=pos,
        normals=np.repeat(fd.normals[:50], 5, axis=0),
        areas=np.repeat(fd.areas[:50], 5),
        thickness=np.repeat(fd.thickness[:50], 5),
        modulus_MPa=fd.modulus,
        law=fd.law,
        field=fd.field,
    )
    built = contact_kernel.band_index(tied)
    for got, want in zip(built, _numpy_index(tied), strict=True):
        np.testing.assert_array_equal(got, want)
    order, leaf_start = built[1], built[2]
    for lo, hi in zip(leaf_start[:-1], leaf_start[1:], strict=True):
        assert (np.diff(order[lo:hi]) > 0).all()


@pytest.mark.parametrize("which", ["demo", "irregular"])
def test_gather_equals_foundation_nodes(request, which):
    solver = request.getfixturevalue(which)
    fd = solver.foundation
    rng = np.random.default_rng(3)
    for index in (np.zeros(0, dtype=np.int64), np.sort(rng.choice(len(fd.positions), 300))):
        want = fd.nodes(index)
        got = contact_kernel.gather(fd, index)
        arrays = (want.positions, want.normals, want.areas, want.thickness)
        for g, w in zip(got, arrays, strict=True):
            assert g.dtype == w.dtype and g.shape == w.shape
            np.testing.assert_array_equal(g, w)
    q = np.array([math.radians(20.0), 0.0, 0.0, 0.0, 0.0, -0.3])
    q = _touching(solver, q)
    compiled = solver._candidates(q)
    with contact_kernel.reference_path():
        reference = solver._candidates(q)
    assert len(compiled.index) > 0
    for name in ("index", "positions", "normals", "areas", "thickness"):
        np.testing.assert_array_equal(getattr(compiled, name), getattr(reference, name))


def _touching(solver, q):
    with contact_kernel.reference_path():
        return solver._approach(np.asarray(q, float))


def _walk(solver, seed):
    """(pose, margin) sequences like a cycle's and harder: small steps, jumps, flexion
    0-90 deg, the femur pushed in, shifted over the outer edges and 40 mm aside."""
    rng = np.random.default_rng(seed)
    out = []
    for flex in rng.uniform(0.0, 90.0, 5):
        ml = rng.choice([rng.uniform(-1.0, 1.0), rng.uniform(6.0, 9.0), -rng.uniform(6.0, 9.0)])
        q = _touching(solver, [math.radians(flex), 0.0, rng.uniform(-0.1, 0.1), ml, 0.0, 0.0])
        q[5] -= rng.uniform(0.2, 0.8)
        for _ in range(10):
            step = rng.uniform(-1.0, 1.0, 6) * [0.005, 0.001, 0.002, 0.05, 0.1, 0.02]
            q = q + step * rng.choice([0.0, 0.2, 1.0, 3.0, 20.0])
            out.append((q.copy(), float(rng.choice([0.1, 0.1, 0.0, 0.5, 2.0]))))
        far = q.copy()
        far[3] += 40.0 * rng.choice([-1.0, 1.0])
        out.append((far, 0.1))
    return out


@pytest.mark.parametrize("which", ["demo", "irregular"])
def test_queued_bands_equal_the_reference(request, which):
    solver = request.getfixturevalue(which)
    fd = _copy(solver.foundation)
    sizes, exact = [], 0
    for seed in (11, 12):
        for q, margin in _walk(solver, seed):
            rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
            with contact_kernel.reference_path():
                ref = fd.candidates(rot, org, margin)
            counts = {}
            got = contact_kernel.band_search(fd, rot, org, margin, counts=counts)
            np.testing.assert_array_equal(got, ref)
            np.testing.assert_array_equal(fd.candidates(rot, org, margin), ref)
            sizes.append(len(ref))
            exact += counts["exact_tests"]
    sizes = np.array(sizes)
    queue = contact_kernel.QUEUE_NODES
    # bands of several full queues, of a partial one and empty ones were all compared
    assert sizes.max() > 2 * queue
    assert ((sizes > 0) & (sizes < queue)).any()
    assert (sizes == 0).any()
    assert exact > 0  # some nodes needed the exact angle (libm's atan2)

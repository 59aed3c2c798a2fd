"""The compiled penetration (``wall_kernel.penetration``) against the numpy reference.

``Foundation.penetration`` runs the compiled root search when the kernels are enabled and
the numpy code (two plain Newton iterations, then ``Foundation._to_root`` for the nodes
under an edge wall) inside ``contact_kernel.reference_path()``. Both are run here on poses
that put many nodes under the femoral field's edge walls, on the coarse demo insert with
its nodes jittered like an irregular CAD mesh and its normals tilted node by node, so that
every branch of the root search is met; the test counts them from the field itself
(independently of either implementation) and asks for each:

- nodes under a wall that are inside the femur at d = 0 and whose exit is bracketed;
- nodes under a wall inside the femur with no exit within the largest trial depth (NaN);
- nodes under a wall outside the femur at d = 0 (they keep the plain iterations' depth);
- grazing normals, whose slope trips the plain iteration's guard (NaN there);
- bracket trials beyond the wall, where the gap is NaN (counted as outside).

Asked: the same NaN pattern, depths within 1e-12 mm and normal components within 1e-12
(the kernel repeats the reference's operations in the same order and uses numpy's own
arctan2 and matrix products, so they were bit-identical when written), and, independently
of the reference, that the bracketed depths are roots of the gap along the normal.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model

from adaptive_wear import contact_kernel, foundation, wall_kernel
from adaptive_wear.foundation import Foundation, rotation_matrix
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

ATOL_MM = 1e-12
ATOL_NORMAL = 1e-12


@pytest.fixture(scope="module")
def jittered():
    """The coarse demo's foundation with nodes jittered and normals tilted, and a solver."""
    model, fd = coarse_model(DEMO)
    rng = np.random.default_rng(11)
    spacing = float(np.sqrt(np.median(fd.areas)))
    pos = fd.positions + rng.uniform(-0.3, 0.3, fd.positions.shape) * spacing
    # most normals tilted by up to 5 deg, one node in ten by up to about 70 deg (grazing)
    tilt = np.where(rng.random(len(pos)) < 0.1, 2.8, 0.09)[:, None]
    nrm = fd.normals + rng.uniform(-1.0, 1.0, fd.normals.shape) * tilt
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    jit = Foundation(
        positions=pos,
        normals=nrm,
        areas=fd.areas,
        thickness=fd.thickness,
        modulus_MPa=fd.modulus,
        law=fd.law,
        field=fd.field,
    )
    return CycleSolver(jit, origin_T=model.origin_T, setup=model.setup)


def _poses(solver):
    """(rotation, origin) of poses over the flexion range with the notch or an outer side
    over the dish, lowered to just touching and then by 0.3 to 4.5 mm (deeper than the
    largest bracket trial, 3.2 mm, so that some walled nodes have no bracketed exit)."""
    rng = np.random.default_rng(5)
    out = []
    for flex in np.radians([0.0, 20.0, 45.0, 70.0]):
        for ml in (rng.uniform(-1.0, 1.0), rng.uniform(6.0, 9.0), -rng.uniform(6.0, 9.0)):
            q = np.array([flex, rng.uniform(-0.02, 0.02), rng.uniform(-0.1, 0.1), ml, 0.0, 0.0])
            q[4] = rng.uniform(-2.0, 2.0)
            with contact_kernel.reference_path():
                q = solver._approach(q)
            for depth in (0.3, 1.0, 4.5):
                qd = q.copy()
                qd[5] -= depth
                out.append(pose_transform(qd, solver.origin_T, solver.setup.medial_sign))
    return out


def _branches(fd, rot, org):
    """Counts of the root search's branches at a pose, from the field itself."""
    field = fd.field
    p = (fd.positions - org) @ rot
    m = fd.normals @ rot
    d = np.zeros(len(p))
    walled = np.zeros(len(p), dtype=bool)
    grazing = 0
    for _ in range(2):
        g, grad, wall = field.evaluate(p - d[:, None] * m, with_wall=True)
        walled |= wall
        slope = (grad * m).sum(axis=1)
        grazing += int(np.count_nonzero(np.isfinite(g) & ~(slope < -0.2)))
        d = d + g / np.where(slope < -0.2, slope, np.nan)
    pw, mw = p[walled], m[walled]
    g0 = field.gap(pw)
    inside = g0 < 0
    trial = np.asarray(foundation.EDGE_BRACKET_MM)
    gt = field.gap((pw[:, None, :] - trial[None, :, None] * mw[:, None, :]).reshape(-1, 3))
    gt = gt.reshape(len(pw), -1)
    out = ~(gt < 0)
    first = np.argmax(out, axis=1)
    bracketed = inside & out.any(axis=1)
    # a bracket closed by a NaN gap (a trial point beyond the wall)
    nan_hi = bracketed & np.isnan(gt[np.arange(len(gt)), first])
    return {
        "walled": int(walled.sum()),
        "bracketed": int(bracketed.sum()),
        "no_bracket": int((inside & ~out.any(axis=1)).sum()),
        "outside_at_0": int((~inside).sum()),
        "grazing": grazing,
        "nan_beyond_wall": int(nan_hi.sum()),
    }


def _compare(fd, rot, org, nodes=None, iterations=2):
    d1, nu1 = fd.penetration(rot, org, nodes, iterations)
    with contact_kernel.reference_path():
        d0, nu0 = fd.penetration(rot, org, nodes, iterations)
    np.testing.assert_array_equal(np.isnan(d1), np.isnan(d0))
    np.testing.assert_allclose(d1, d0, rtol=0, atol=ATOL_MM)
    np.testing.assert_array_equal(np.isnan(nu1), np.isnan(nu0))
    np.testing.assert_allclose(nu1, nu0, rtol=0, atol=ATOL_NORMAL)
    return d0, nu0


def test_compiled_penetration_equals_the_reference_under_the_edge_walls(jittered):
    fd = jittered.foundation
    totals: dict = {}
    for rot, org in _poses(jittered):
        for key, n in _branches(fd, rot, org).items():
            totals[key] = totals.get(key, 0) + n
        # all nodes (CycleSolver._approach), and the walled nodes alone, as
        # contact_kernel.loads passes them (the search's shared iteration count differs)
        _compare(fd, rot, org)
        _, _, wall = fd.field.evaluate((fd.positions - org) @ rot, with_wall=True)
        w = np.flatnonzero(wall)
        if len(w):
            _compare(fd, rot, org, fd.nodes(w))
            _compare(fd, rot, org, fd.nodes(w[:1]))
    # every branch of the root search was met, many times
    assert totals["walled"] > 500, totals
    assert totals["bracketed"] > 100, totals
    assert totals["no_bracket"] > 10, totals
    assert totals["outside_at_0"] > 100, totals
    assert totals["grazing"] > 50, totals
    assert totals["nan_beyond_wall"] > 10, totals


def test_bracketed_depths_are_exits_from_the_femur(jittered):
    """Independent of the reference: where the search bracketed an exit, the line p - d m
    is inside the femur (g < 0) 1e-8 mm before the returned depth and outside (g >= 0, or
    NaN beyond the wall) 1e-8 mm after it: the search stops at steps below 1e-10 mm inside
    a bracket that keeps the sign change. Where the gap is continuous there, it is zero to
    that tolerance times the slope; the exit can also be the far edge of the wall, where
    the field ends with the line still inside (g jumps to NaN). The returned normal is
    grad g / |grad g| at the depth, turned to the tibial frame."""
    fd = jittered.foundation
    field = fd.field
    checked = continuous = 0
    for rot, org in _poses(jittered):
        p = (fd.positions - org) @ rot
        m = fd.normals @ rot
        _, _, wall = field.evaluate(p, with_wall=True)
        w = np.flatnonzero(wall & (field.gap(p) < 0))
        if not len(w):
            continue
        d, nu = fd.penetration(rot, org, fd.nodes(w))
        ok = np.isfinite(d)
        pw, mw, dw = p[w][ok], m[w][ok], d[ok, None]
        assert np.all(field.gap(pw - (dw - 1e-8) * mw) < 0)
        assert not np.any(field.gap(pw - (dw + 1e-8) * mw) < 0)
        g, grad = field.evaluate(pw - dw * mw)
        slope = np.abs((grad * mw).sum(axis=1))
        smooth = np.isfinite(field.gap(pw - (dw + 1e-8) * mw))
        assert np.all(np.abs(g[smooth]) <= 2 * foundation.EDGE_GAP_TOLERANCE_MM * slope[smooth])
        expected = (grad / np.linalg.norm(grad, axis=1)[:, None]) @ rot.T
        np.testing.assert_allclose(nu[ok], expected, rtol=0, atol=1e-15)
        checked += int(ok.sum())
        continuous += int(smooth.sum())
    assert checked > 100 and continuous > 50, (checked, continuous)


def test_other_iteration_counts_and_empty_sets(jittered):
    fd = jittered.foundation
    rot, org = _poses(jittered)[4]
    for iterations in (1, 3):
        _compare(fd, rot, org, iterations=iterations)
    d, nu = fd.penetration(rot, org, fd.nodes(np.zeros(0, dtype=np.int64)))
    assert d.shape == (0,) and nu.shape == (0, 3)
    with pytest.raises(ValueError):
        wall_kernel.penetration(fd.field, rot, org, fd.positions, fd.normals, iterations=0)


def test_far_from_the_field_every_depth_is_nan(jittered):
    """A femur turned half a turn about the insert normal direction: the nodes fall off the
    field (NaN), as in the reference."""
    fd = jittered.foundation
    rot, org = _poses(jittered)[0]
    turned = rotation_matrix(0, np.pi) @ rot
    d, nu = _compare(fd, turned, org + np.array([0.0, 0.0, 500.0]))
    assert np.all(np.isnan(d))


def test_frame_changes_by_numpy_give_the_same_values(jittered, monkeypatch):
    """Where the kernel does not reproduce numpy's matrix products (another BLAS: checked
    once per process by ``wall_kernel._fused_ok``), or the pose is not a C-ordered float
    array, the products are numpy's around the kernel: the same values either way."""
    fd = jittered.foundation
    poses = _poses(jittered)[1::4]
    for rot, org in poses:
        _compare(fd, np.asfortranarray(rot), org)
    monkeypatch.setattr(wall_kernel, "_FUSED", [False])
    for rot, org in poses:
        _compare(fd, rot, org)
        _, _, wall = fd.field.evaluate((fd.positions - org) @ rot, with_wall=True)
        w = np.flatnonzero(wall)
        if len(w):
            _compare(fd, rot, org, fd.nodes(w[:1]))


def test_results_stay_valid_after_the_next_call(jittered):
    """Small calls reuse their scratch arrays (``wall_kernel._buffers``): the depths and
    normals a call returned are not overwritten by the next call of the same size."""
    fd = jittered.foundation
    (rot0, org0), (rot1, org1) = _poses(jittered)[1:3]
    nodes = fd.nodes(np.arange(3))
    d0, nu0 = fd.penetration(rot0, org0, nodes)
    kept = d0.copy(), nu0.copy()
    d1, nu1 = fd.penetration(rot1, org1, nodes)
    assert not np.array_equal(d1, kept[0], equal_nan=True)
    np.testing.assert_array_equal(d0, kept[0])
    np.testing.assert_array_equal(nu0, kept[1])


def test_buffers_are_per_thread_on_a_shared_field():
    # one field object serves every cycle of a process on the same femur
    # (cycle.femoral_field); two threads must never be handed the same scratch arrays
    import threading

    class Field:  # any object the kernel can keep attributes on
        pass

    field = Field()
    mine = wall_kernel._buffers(field, 8, 5)
    assert wall_kernel._buffers(field, 8, 5)[0] is mine[0]  # kept within a thread
    theirs = []
    t = threading.Thread(target=lambda: theirs.append(wall_kernel._buffers(field, 8, 5)))
    t.start()
    t.join()
    for a, b in zip(mine[:3], theirs[0][:3], strict=True):
        assert a is not b and not np.shares_memory(a, b)
    assert wall_kernel._buffers(field, 8, 5)[0] is mine[0]

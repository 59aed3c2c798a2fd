"""The band search's super-band (``contact_kernel._BandCache``, opt-in ``BAND_CACHE``).

A super-band holds every node that can come within the margin while the pose stays in a
window about the pose it was found at (its flexion-free frame moving the nodes by at most
``SUPER_BAND_GROW_MM``, its flexion turning by a few degrees); a query in the window tests
only those nodes. These tests check, on the coarse demo and on a jittered, CAD-like copy:

- every answer equals the numpy reference (every node's bilinear gap) over random pose
  sequences: small steps, large jumps, flexion 0-90 deg, poses that bring the notch or an
  outer side (the edge walls) over the dish and poses that put nodes off the field;
- the lower bound of a node's gap over the window holds at poses anywhere in it, and the
  nodes left out of the super-band stay out of the band there;
- the split of a pose into a flexion-free frame and the flexion (``_frame``) and the
  motion bound (``_motion``) against numpy;
- the window check matters: a super-band used outside its window gives a wrong band;
- the super-band is reused for most queries when the steps are small against the window.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DEMO, coarse_case, coarse_model, jittered_foundation
from test_band_search import _refined

from adaptive_wear import contact_kernel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


@pytest.fixture(scope="module")
def demo():
    model, fd = coarse_model(DEMO)
    return model, CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


@pytest.fixture(scope="module")
def irregular(demo):
    """The coarse demo with its nodes jittered by up to 0.3 spacings (as tests/test_speed.py)."""
    model, solver = demo
    fd = solver.foundation
    jittered = jittered_foundation(fd, seed=7)
    return model, CycleSolver(jittered, origin_T=model.origin_T, setup=model.setup)


@pytest.fixture
def cached(monkeypatch):
    monkeypatch.setattr(contact_kernel, "BAND_CACHE", True)


def _fresh(fd):
    """The foundation without a kept super-band (each test starts from none)."""
    fd._band_cache = None
    return fd


def _touching(solver, q):
    q = np.array(q, float)
    with contact_kernel.reference_path():
        q = solver._approach(q)
    return q


def _walk(solver, seed):
    """(q, margin) of a pose sequence: small steps between touching poses 0.2-0.6 mm into
    the insert, large jumps between them, flexion 0-90 deg, ML shifts of 6-9 mm that bring
    the notch or an outer side over the dish, and a few poses 40 mm aside (nodes off the
    field)."""
    rng = np.random.default_rng(seed)
    out = []
    for flex in (0.0, 12.0, 30.0, 55.0, 90.0):
        ml = rng.choice([rng.uniform(-1.0, 1.0), rng.uniform(6.0, 9.0), -rng.uniform(6.0, 9.0)])
        q = _touching(solver, [math.radians(flex), 0.0, rng.uniform(-0.1, 0.1), ml, 0.0, 0.0])
        q[5] -= rng.uniform(0.2, 0.6)
        for _ in range(14):
            # steps like a cycle's (0.01-0.3 deg, 0.005-0.1 mm), sometimes none
            step = rng.uniform(-1.0, 1.0, 6) * [0.005, 0.001, 0.002, 0.05, 0.1, 0.02]
            q = q + step * rng.choice([0.0, 0.2, 1.0, 3.0])
            out.append((q.copy(), float(rng.choice([0.1, 0.1, 0.0, 0.5]))))
        far = q.copy()
        far[3] += 40.0 * rng.choice([-1.0, 1.0])
        out.append((far, 0.1))
    return out


def _reference(fd, rot, org, margin):
    with contact_kernel.reference_path():
        return fd.candidates(rot, org, margin)


@pytest.mark.parametrize("which", ["demo", "irregular"])
def test_cached_bands_equal_the_reference(request, cached, which):
    _, solver = request.getfixturevalue(which)
    fd = _fresh(solver.foundation)
    walled = off_field = queries = 0
    for seed in (1, 2):
        for q, margin in _walk(solver, seed):
            rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
            ref = _reference(fd, rot, org, margin)
            np.testing.assert_array_equal(fd.candidates(rot, org, margin), ref)
            np.testing.assert_array_equal(contact_kernel.band_search(fd, rot, org, margin), ref)
            p = (fd.positions - org) @ rot
            _, _, wall = fd.field.evaluate(p[ref], with_wall=True)
            walled += int(wall.sum())
            off_field += int(np.isnan(fd.field.gap(p)).sum())
            queries += 1
    cache = fd._band_cache
    # both paths ran: answers from a kept super-band and new super-bands
    assert cache.refreshes > 10
    assert cache.answers - cache.refreshes > 0.3 * queries
    assert walled > 0  # nodes under the edge walls were in bands
    assert off_field > 0  # and nodes off the field at some poses


def _window_poses(solver, q0, rng, n, grow_mm, turn_rad):
    """Poses about q0 whose motion (``_motion``) is inside a window (grow_mm, +-turn_rad)."""
    out = []
    while len(out) < n:
        dq = rng.uniform(-1.0, 1.0, 6)
        dq[0] *= turn_rad
        dq[1:3] *= grow_mm / 150.0
        dq[3:] *= 0.5 * grow_mm
        out.append(q0 + dq * rng.uniform(0.0, 1.0))
    return out


@pytest.mark.parametrize("which", ["demo", "irregular"])
def test_gap_bound_holds_over_the_window(request, which):
    """At poses anywhere in the window a super-band node's gap is above its bound
    g0 - a D - b |df|, and a node left out of it has a gap at or above the margin."""
    _, solver = request.getfixturevalue(which)
    fd = _fresh(solver.foundation)
    rng = np.random.default_rng(5)
    cache = contact_kernel.band_cache(fd)
    checked = close = 0
    for flex, ml in ((0.0, 0.0), (25.0, 7.5), (50.0, -7.0)):
        q0 = _touching(solver, [math.radians(flex), 0.0, 0.05, ml, 0.5, 0.0])
        q0[5] -= 0.4
        rot0, org0 = pose_transform(q0, solver.origin_T, solver.setup.medial_sign)
        cache.margin = 0.1
        cache.refresh(rot0, org0, 0.1)
        grow, turn_lo, turn_hi = cache.state[17:20]
        member = np.zeros(len(fd.positions), dtype=bool)
        member[cache.idx] = True
        for q in _window_poses(solver, q0, rng, 40, grow, min(turn_lo, turn_hi)):
            rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
            moved, turned = contact_kernel._motion(cache.state, rot, org)
            if not (moved <= grow and -turn_lo <= turned <= turn_hi):
                continue
            gap = fd.field.gap((fd.positions - org) @ rot)
            g0, a, b = cache.coef[:, 0], cache.coef[:, 1], cache.coef[:, 2]
            bound = g0 - a * moved - b * abs(turned)
            inside = gap[cache.idx]
            ok = np.isnan(inside) | (inside >= bound)
            assert ok.all(), (inside - bound)[~ok]
            outside = gap[~member]
            assert not (outside < 0.1).any()
            checked += 1
            close += int(np.sum(np.isfinite(bound) & (inside - bound < 0.05)))
    assert checked > 60
    assert close > 0  # the bound is approached, not only far below the gaps


def test_frame_splits_off_the_flexion():
    """R = A Rx(f) with A[2, 1] = 0, p = Rx(f)^T A^T (x - o) turns q's sagittal angle by
    f, ||A - A0|| = sqrt(3 - trace(A0^T A)) (the spectral norm numpy computes), and
    ``_motion`` bounds every node's shift in the flexion-free frame."""
    rng = np.random.default_rng(2)
    centre = np.array([0.0, 1.0, 14.0])
    x = rng.uniform(-30.0, 30.0, (50, 3))
    reach = float(np.linalg.norm(x - centre, axis=1).max())
    prev = None
    for _ in range(30):
        flex, vv, ie = rng.uniform(-0.2, 1.6), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)
        q = np.array([flex, vv, ie, *rng.uniform(-3.0, 3.0, 3)])
        rot, org = pose_transform(q, np.array([0.0, -6.0, 30.0]), 1.0)
        fr = np.empty(13)
        contact_kernel._frame(rot, org, centre, fr)
        a, f = fr[:9].reshape(3, 3), fr[12]
        assert f == pytest.approx(flex, abs=1e-12)
        assert abs(a[2, 1]) < 1e-15
        qq = (x - org) @ a
        p = (x - org) @ rot
        np.testing.assert_allclose(p[:, 0], qq[:, 0], atol=1e-12)
        th_p, th_q = np.arctan2(-p[:, 1], -p[:, 2]), np.arctan2(-qq[:, 1], -qq[:, 2])
        np.testing.assert_allclose(np.angle(np.exp(1j * (th_p - th_q - f))), 0.0, atol=1e-12)
        np.testing.assert_allclose(fr[9:12], (centre - org) @ a, atol=1e-12)
        if prev is not None:
            fr0, org0 = prev
            a0 = fr0[:9].reshape(3, 3)
            norm = np.linalg.norm(a - a0, 2)
            assert math.sqrt(max(3.0 - np.sum(a0 * a), 0.0)) == pytest.approx(norm, abs=1e-7)
            state = np.concatenate([fr0, centre, [reach, 1.0, 1.0, 1.0]])
            moved, turned = contact_kernel._motion(state, rot, org)
            shift = np.linalg.norm((x - org) @ a - (x - org0) @ a0, axis=1)
            assert (shift <= moved).all()
            assert moved <= shift.max() + 2.0 * reach * norm + 1e-5  # and not much more
            assert turned == pytest.approx(f - fr0[12], abs=1e-12)
        prev = (fr.copy(), org)


def test_the_window_check_matters(demo, cached):
    """A super-band used at a pose far outside its window gives a wrong band; ``band``
    finds a new one there and is right."""
    _, solver = demo
    fd = _fresh(solver.foundation)
    q0 = _touching(solver, [math.radians(10.0), 0.0, 0.0, 0.0, 0.0, 0.0])
    q0[5] -= 0.3
    rot0, org0 = pose_transform(q0, solver.origin_T, solver.setup.medial_sign)
    fd.candidates(rot0, org0, 0.1)
    cache = fd._band_cache
    q1 = q0 + np.array([0.0, 0.0, 0.0, 0.0, 3.0, -1.0])
    rot1, org1 = pose_transform(q1, solver.origin_T, solver.setup.medial_sign)
    ref = _reference(fd, rot1, org1, 0.1)
    assert cache.query(rot1, org1, 0.1) is None  # outside the window
    stale = cache.state.copy()
    stale[17:20] = (1e6, 10.0, 10.0)  # a window that claims to hold every pose
    out = np.empty(len(fd.positions), dtype=np.int64)
    flat, _, grid, nx, nt, lay, (colmax, *_) = contact_kernel.field_grid(fd.field)
    args = (cache.idx, cache.pts, cache.coef, stale, rot1, org1, 0.1, flat, colmax, grid)
    k = contact_kernel._cached_band(*args, nx, nt, lay, out, np.zeros(2, dtype=np.int64))
    assert not np.array_equal(out[:k], ref)
    assert len(np.setdiff1d(ref, out[:k])) > 10
    refreshes = cache.refreshes
    np.testing.assert_array_equal(fd.candidates(rot1, org1, 0.1), ref)
    assert cache.refreshes == refreshes + 1


def test_super_band_is_reused_over_small_steps(demo, cached):
    """Steps of 0.01 mm and 0.02 deg (a cycle of ~1000 steps near stance) on a 7.5k-node
    insert (the coarse demo's triangles subdivided 3 x 3): most queries are answered from
    a kept super-band, which holds a few times the band, not the insert."""
    model, solver = demo
    geometry = build_geometry(coarse_case(DEMO))
    mesh, nodes = geometry.insert.mesh, geometry.articular_nodes
    fd = _refined(model, mesh, nodes, 3)
    assert len(fd.positions) > 7000
    q = _touching(solver, [math.radians(5.0), 0.0, 0.0, 0.0, 0.0, 0.0])
    q[5] -= 0.3
    sizes, bands = [], []
    for _ in range(120):
        q = q + np.array([math.radians(0.02), 0.0, 0.0, 0.002, 0.01, -0.001])
        rot, org = pose_transform(q, solver.origin_T, solver.setup.medial_sign)
        found = fd.candidates(rot, org, 0.1)
        np.testing.assert_array_equal(found, _reference(fd, rot, org, 0.1))
        sizes.append(len(fd._band_cache.idx))
        bands.append(len(found))
    cache = fd._band_cache
    assert cache.refreshes <= 0.25 * cache.answers
    assert np.mean(sizes) < 0.5 * len(fd.positions)
    assert np.mean(sizes) < 4.0 * np.mean(bands)

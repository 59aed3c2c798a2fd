"""The skip rule of ``CycleSolver._complete`` (issue 15, session 6).

``_complete`` decides whether a node outside the candidate band (gap >= margin at the
candidates' pose) can be in contact now. It skips the full margin-0 search while
L x (every node's femoral-frame displacement) < margin, L the largest |grad g| of the
field where g >= 0 (``contact_kernel.gap_lipschitz``). Checks that can fail:

- L bounds |grad g| (the field's own gradient, ``FemoralField.evaluate``) at random points
  of the surface and of its edge walls, and is approached there (so it is not loose);
- the old rule (3 x ``_moved`` < margin) misses a node under an edge-wall corner: a node
  0.102 mm from the femur moved 0.032 mm (3 x 0.032 < 0.1) along the gap's steepest
  descent ends inside the femur; the new rule runs the full check there and says False;
- ``_shift`` bounds every node's displacement for random pose changes, also with the
  femoral origin far from the insert (where ``_moved``, without that offset, does not).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model

from adaptive_wear import contact_kernel
from adaptive_wear.foundation import EDGE_LAYERS, Foundation
from adaptive_wear.simulator import CycleSolver, pose_transform


@pytest.fixture(scope="module")
def demo():
    model, fd = coarse_model(DEMO)
    return model, fd


def _point(field, fx, ft, gap_mm):
    """Femoral-frame point (3,) at fractional padded-grid coordinates (fx, ft) (cells from
    the first surface sample) whose gap is gap_mm."""
    nx, nt = field.radius.shape
    x = field.x[0] + fx * (field.x[-1] - field.x[0]) / (nx - 1)
    th = field.theta[0] + ft * (field.theta[-1] - field.theta[0]) / (nt - 1)
    probe = np.array([[x, -np.sin(th), -np.cos(th)]])
    rho = gap_mm - field.gap(probe)[0] + 1.0  # g = rho - r: the probe has rho 1
    return np.array([x, -rho * np.sin(th), -rho * np.cos(th)])


def _cell_lipschitz(field):
    """(padded cells) |grad g| bound of each cell, as gap_lipschitz computes it."""
    nx, nt = field.radius.shape
    p = field._flat.reshape(nx + 2 * EDGE_LAYERS, nt + 2 * EDGE_LAYERS)
    r00, r10, r01, r11 = p[:-1, :-1], p[1:, :-1], p[:-1, 1:], p[1:, 1:]
    sx = np.maximum(abs(r10 - r00), abs(r11 - r01)) / abs(field.x[1] - field.x[0])
    st = np.maximum(abs(r01 - r00), abs(r11 - r10)) / abs(field.theta[1] - field.theta[0])
    rmin = np.minimum(np.minimum(r00, r01), np.minimum(r10, r11))
    return np.sqrt(1 + sx**2 + (st / rmin) ** 2)


def test_lipschitz_bounds_the_gradient_where_the_gap_is_positive(demo):
    _, fd = demo
    field = fd.field
    big = contact_kernel.gap_lipschitz(field)
    cells = _cell_lipschitz(field)
    rng = np.random.default_rng(6)
    lay = EDGE_LAYERS
    worst = 0.0
    for pick in (np.isfinite(cells), cells > 3.0):  # anywhere, and under the wall corners
        ia, ib = np.nonzero(pick)
        k = rng.integers(0, len(ia), 4000)
        fx = ia[k] - lay + rng.uniform(0.01, 0.99, k.size)
        ft = ib[k] - lay + rng.uniform(0.01, 0.99, k.size)
        gap = rng.uniform(0.0, 0.3, k.size)
        pts = np.array([_point(field, a, b, g) for a, b, g in zip(fx, ft, gap, strict=True)])
        g, grad = field.evaluate(pts)
        np.testing.assert_allclose(g, gap, atol=1e-9)
        norm = np.linalg.norm(grad, axis=1)
        assert (norm <= big).all(), norm.max()
        worst = max(worst, float(norm.max()))
    # the walls make it steeper than the old rule's 3, and the bound is nearly reached
    assert big > 3.3, big
    assert worst > 0.9 * big, (worst, big)  # 0.945 measured


def test_old_rule_misses_a_node_under_a_wall_corner_the_new_one_does_not(demo):
    model, fd = demo
    field = fd.field
    cells = _cell_lipschitz(field)
    margin = 0.1
    a, b = np.unravel_index(np.nanargmax(np.where(np.isfinite(cells), cells, -1)), cells.shape)
    assert cells[a, b] > 3.3
    lay = EDGE_LAYERS
    p0 = _point(field, a - lay + 0.5, b - lay + 0.5, margin + 0.002)
    _, grad = field.evaluate(p0[None])
    step = 0.032  # 3 x 0.032 < margin: the old rule skips the full check
    p1 = p0 - step * grad[0] / np.linalg.norm(grad[0])
    g0, g1 = field.gap(np.array([p0, p1]))
    assert g0 >= margin and g1 < 0.0, (g0, g1)
    # a foundation of that node plus one well inside the band, at the pose q_c = 0
    # (R = I, o = origin_T: the node's femoral point is x - origin_T)
    origin = np.asarray(model.origin_T, float)
    inside = _point(field, a - lay + 0.5, b - lay + 0.5, 0.0) - 0.05 * grad[0]
    pos = np.array([p0, inside]) + origin
    small = Foundation(
        positions=pos,
        normals=np.tile([0.0, 0.0, 1.0], (2, 1)),
        areas=np.ones(2),
        thickness=np.full(2, 8.0),
        modulus_MPa=fd.modulus,
        law=fd.law,
        field=field,
    )
    solver = CycleSolver(small, origin_T=origin, setup=model.setup, candidate_margin_mm=margin)
    q_c = np.zeros(6)
    band = solver._candidates(q_c).index
    assert list(band) == [1]
    # move the femur so that the node's femoral point goes p0 -> p1: p = x - (origin + t)
    q = q_c.copy()
    q[3:] = -(p1 - p0)
    rot, org = pose_transform(q, origin, model.setup.medial_sign)
    assert 0 in small.candidates(rot, org, 0.0)  # the node is in contact at q
    assert 3.0 * solver._moved(q) < margin  # the old rule would have skipped the check
    assert solver._shift(q) * contact_kernel.gap_lipschitz(field) >= margin
    assert not solver._complete(q, band)


def test_shift_bounds_every_node_displacement(demo):
    model, fd = demo
    rng = np.random.default_rng(61)
    lever = float(np.linalg.norm(fd.positions - model.origin_T, axis=1).max())
    ratios, missed = [], 0
    for offset in (0.0, 3.0 * lever):  # the femoral origin near and far from the insert
        origin = np.asarray(model.origin_T, float)
        solver = CycleSolver(fd, origin_T=origin, setup=model.setup)
        for _ in range(200):
            q_c = np.concatenate(
                [rng.uniform(-0.3, 1.2, 1), rng.normal(0, 0.05, 2), rng.normal(0, 2, 3)]
            )
            q_c[3:] += offset * rng.normal(size=3) / np.sqrt(3)
            q = q_c + np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.5, 3)])
            solver._candidates_pose = tuple(q_c.tolist())
            ms = model.setup.medial_sign
            rot, org = pose_transform(q, origin, ms)
            rot_c, org_c = pose_transform(q_c, origin, ms)
            x = fd.positions
            exact = np.linalg.norm((x - org) @ rot - (x - org_c) @ rot_c, axis=1).max()
            assert exact <= solver._shift(q)
            ratios.append(exact / solver._shift(q))
            missed += exact > solver._moved(q)
    assert np.median(ratios) > 0.3, np.median(ratios)
    assert missed > 0  # _moved, without the origin's offset, is not a bound there

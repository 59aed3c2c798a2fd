"""The band search's spatial index (``contact_kernel.band``): exact, and work that follows the band.

``Foundation.candidates`` (the nodes whose gap to the femoral field is below a margin) is
found by testing bounding balls of blocks and leaves of nodes before the nodes themselves.
These tests check, on inserts of up to 40k nodes built by subdividing the coarse demo's
articular triangles (the same surface, m^2 times the nodes):

- the band equals the numpy reference (every node's bilinear gap), node for node;
- the nodes visited scale with the band, not with the mesh: their ratio to the band does
  not grow from 7.5k to 40k nodes, and nodes far from the femur add no visited node.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_case

from adaptive_wear import contact_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.foundation import Foundation
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver, pose_transform

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")


@pytest.fixture(scope="module")
def coarse():
    case = coarse_case(DEMO)
    geometry = build_geometry(case)
    model = CycleModel(case, geometry)
    mesh, nodes = geometry.insert.mesh, geometry.articular_nodes
    fd = model.foundation(mesh, nodes, geometry.thickness_mm)
    solver = CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)
    return model, solver, mesh, nodes


def _refined(model, mesh, nodes, m: int) -> Foundation:
    """Nodes at the barycentric points i/m of every articular triangle (shared ones once)."""
    art = np.zeros(mesh.n_vertices, dtype=bool)
    art[nodes] = True
    faces = mesh.faces[art[mesh.faces].all(axis=1)]
    bary = np.array([(i, j, m - i - j) for i in range(m + 1) for j in range(m + 1 - i)]) / m
    pts = np.einsum("pk,fkd->fpd", bary, mesh.vertices[faces]).reshape(-1, 3)
    nrm = np.einsum("pk,fkd->fpd", bary, mesh.vertex_normals[faces]).reshape(-1, 3)
    _, first = np.unique(np.round(pts, 6), axis=0, return_index=True)
    pts, nrm = pts[np.sort(first)], nrm[np.sort(first)]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    area = mesh.face_areas[art[mesh.faces].all(axis=1)].sum() / len(pts)
    return Foundation(
        positions=pts,
        normals=nrm,
        areas=np.full(len(pts), area),
        thickness=np.full(len(pts), 8.0),
        modulus_MPa=model.modulus_MPa,
        law="linear",
        field=model.field,
    )


def _poses(solver):
    """(rotation, origin) of poses over the flexion range, 0.2-0.6 mm into the insert."""
    out = []
    rng = np.random.default_rng(11)
    for flex in np.radians([0.0, 20.0, 45.0]):
        for ml, ap in ((0.0, 0.0), (1.5, -2.0), (-1.0, 3.0)):
            q = np.array([flex, 0.0, rng.uniform(-0.05, 0.05), ml, ap, 0.0])
            with contact_kernel.reference_path():
                q = solver._approach(q)
            q[5] -= rng.uniform(0.2, 0.6)
            out.append(pose_transform(q, solver.origin_T, solver.setup.medial_sign))
    return out


def _search(fd, poses, margin):
    """Bands of every pose (checked against the numpy reference) and the nodes visited."""
    band = visited = 0
    for rot, org in poses:
        counts = {}
        found = contact_kernel.band(fd, rot, org, margin, counts=counts)
        with contact_kernel.reference_path():
            ref = fd.candidates(rot, org, margin)
        np.testing.assert_array_equal(found, ref)
        band += len(ref)
        visited += counts["nodes_visited"]
    return band, visited


@pytest.mark.parametrize("margin", [0.0, 0.1, 2.0])
def test_band_equals_the_reference_on_a_40k_node_insert(coarse, margin):
    model, solver, mesh, nodes = coarse
    fd = _refined(model, mesh, nodes, 7)
    assert len(fd.positions) > 38000
    band, _ = _search(fd, _poses(solver), margin)
    assert band > 0


def test_nodes_visited_follow_the_band_not_the_mesh(coarse):
    model, solver, mesh, nodes = coarse
    poses = _poses(solver)
    rows = {}
    for m in (3, 7):
        fd = _refined(model, mesh, nodes, m)
        band, visited = _search(fd, poses, 0.1)
        rows[m] = (len(fd.positions), band, visited)
    (_, b3, v3), (n7, b7, v7) = rows[3], rows[7]
    # the band grows with the node density (about 5.4 times the nodes)
    assert 4.0 < b7 / b3 < 7.0
    # the visited nodes grow no faster than the band (leaves shrink with the spacing)
    assert v7 / b7 <= 1.05 * v3 / b3
    # and are a minority of the 40k nodes
    assert v7 / len(poses) < 0.5 * n7


def test_nodes_far_from_the_femur_add_no_work(coarse):
    model, solver, mesh, nodes = coarse
    poses = _poses(solver)
    fd = _refined(model, mesh, nodes, 5)
    n = len(fd.positions)
    # a second copy of the surface 40 mm below: the same band, and no more nodes visited
    doubled = Foundation(
        positions=np.vstack([fd.positions, fd.positions - [0.0, 0.0, 40.0]]),
        normals=np.vstack([fd.normals, fd.normals]),
        areas=np.concatenate([fd.areas, fd.areas]),
        thickness=np.concatenate([fd.thickness, fd.thickness]),
        modulus_MPa=fd.modulus,
        law=fd.law,
        field=fd.field,
    )
    for rot, org in poses:
        c1, c2 = {}, {}
        a = contact_kernel.band(fd, rot, org, 0.1, counts=c1)
        b = contact_kernel.band(doubled, rot, org, 0.1, counts=c2)
        np.testing.assert_array_equal(a, b)
        assert np.all(b < n)
        assert c2["nodes_visited"] == c1["nodes_visited"]


def test_radix_sort_sorts_like_numpy():
    # _band's output is sorted by _radix_sort (LSD, 8-bit digits): every pass count from 1
    # to 3, bucket edges, duplicates, already sorted and reversed inputs
    rng = np.random.default_rng(8)
    for n in (1, 2, 255, 256, 257, 65_536, 65_537, 3_000_000):
        for k in (0, 1, 2, 17, 1000):
            cases = [
                rng.integers(0, n, k),
                np.arange(min(k, n))[::-1],
                np.sort(rng.integers(0, n, k)),
            ]
            cases.append(np.full(k, n - 1))
            for a in cases:
                a = np.ascontiguousarray(a, dtype=np.int64)
                got = a.copy()
                contact_kernel._radix_sort(got, n)
                np.testing.assert_array_equal(got, np.sort(a))

"""Faster forms of mesh bookkeeping give exactly what the definitions they replace gave
(issue 15, session 6): the old code is written out here as the reference.

Inputs: random soups of triangles (non-manifold, repeated and isolated vertices: every edge
multiplicity) and the demo's generated insert.
"""

from __future__ import annotations

import numpy as np
import pytest

from meshing import parametric
from meshing.surface import TriMesh


def _edges_unique_reference(mesh: TriMesh) -> np.ndarray:
    e = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0)


def _face_components_reference(mesh: TriMesh):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = mesh.n_faces
    e = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    fid = np.repeat(np.arange(m), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, fid = e[order], fid[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    a, b = fid[:-1][same], fid[1:][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    n, labels = connected_components(graph, directed=False)
    return int(n), labels


def _soups():
    rng = np.random.default_rng(11)
    out = []
    for _ in range(25):
        nv = int(rng.integers(4, 120))
        f = rng.integers(0, nv, (int(rng.integers(1, 250)), 3))
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        if len(f):
            out.append(TriMesh(vertices=rng.random((nv, 3)), faces=f))
    ins = parametric.flat_insert(edge_length_mm=3.0).mesh
    out.append(ins)
    out.append(TriMesh.concatenate([ins, ins]))  # two components
    return out


@pytest.mark.parametrize("mesh", _soups())
def test_edges_unique_and_face_components_equal_the_row_unique_definitions(mesh):
    ref = _edges_unique_reference(mesh)
    got = mesh.edges_unique
    assert got.dtype == ref.dtype and np.array_equal(got, ref)
    n_ref, lab_ref = _face_components_reference(mesh)
    n_got, lab_got = mesh.face_components
    assert n_got == n_ref and np.array_equal(lab_got, lab_ref)


def _footprint_reference(ml, ap, h):
    """meshing.parametric._footprint_points before session 6 (unbounded kd-tree query)."""
    import math

    from scipy.spatial import cKDTree

    a, b, n = ml / 2.0, ap / 2.0, parametric.FOOTPRINT_EXPONENT
    m = max(4000, int(200 * (a + b) / h))
    t = np.linspace(0.0, 2.0 * np.pi, m + 1)
    dense = parametric._superellipse(t, a, b, n)
    dy = h * math.sqrt(3.0) / 2.0
    ny, nx = int(math.floor(b / dy)), int(math.ceil(a / h)) + 1
    r, c = np.meshgrid(np.arange(-ny, ny + 1), np.arange(-nx, nx + 1), indexing="ij")
    lattice = np.column_stack([((c + 0.5 * (np.abs(r) % 2)) * h).ravel(), (r * dy).ravel()])
    lattice = lattice[parametric.footprint_inside(*lattice.T, ml_size_mm=ml, ap_size_mm=ap)]
    dist, _ = cKDTree(dense).query(lattice)
    return lattice[dist > 0.6 * h]


@pytest.mark.parametrize("ml, ap, h", [(70.0, 48.0, 1.0), (30.0, 45.0, 0.7), (64.0, 41.0, 2.3)])
def test_footprint_interior_equals_the_unbounded_query(ml, ap, h):
    _, interior = parametric._footprint_points(ml, ap, h)
    ref = _footprint_reference(ml, ap, h)
    assert interior.shape == ref.shape and np.array_equal(interior, ref)
    assert len(ref) > 100

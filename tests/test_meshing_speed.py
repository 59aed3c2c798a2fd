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


# ---- session 7 ---------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.int64, np.int32])
def test_unique_ints_is_np_unique(dtype):
    from meshing.surface import unique_ints

    rng = np.random.default_rng(7)
    for size in (0, 1, 2, 5, 1000, 70000):
        a = rng.integers(-50, rng.integers(1, 100000), size=size).astype(dtype)
        for arr in (a, a.reshape(-1, 1) if size else a, np.sort(a)):
            ref = np.unique(arr)
            got = unique_ints(arr)
            assert got.dtype == ref.dtype and np.array_equal(got, ref)
    faces = np.asarray(parametric.flat_insert(edge_length_mm=1.5).mesh.faces)
    assert np.array_equal(unique_ints(faces[::3]), np.unique(faces[::3]))


def test_median_edge_is_the_old_spacing_formula():
    for mesh in [parametric.flat_insert(edge_length_mm=1.5).mesh, *_soups()[:5]]:
        e = _edges_unique_reference(mesh)
        ref = np.median(np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1))
        assert mesh.median_edge_mm.tobytes() == ref.tobytes()


def test_single_hit_locations_with_rays_parallel_to_faces():
    """The cast's fast path (no ray nearly parallel to its face: nothing selected) and the
    selecting path give trimesh's planes_lines arithmetic: the reference written out."""
    from meshing.raycast import _PARALLEL, EmbreeIntersector, _diagonal_dot, _unitize

    mesh = parametric.flat_insert(edge_length_mm=1.5).mesh
    caster = EmbreeIntersector(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(3)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    origins = rng.uniform(lo - 5.0, hi + 5.0, size=(4000, 3))
    directions = rng.normal(size=(4000, 3))
    # grazing rays along faces' planes from their centroids: some hit with |d.n| tiny
    c = mesh.face_centroids[:500]
    n = mesh.face_normals[:500]
    along = np.cross(n, rng.normal(size=(500, 3)))
    origins = np.vstack([origins, c - 3.0 * along])
    directions = np.vstack([directions, along + 1e-7 * n])
    for o, d in ((origins[:4000], directions[:4000]), (origins, directions)):
        tri, ray, loc = caster.intersects_id(o, d, multiple_hits=False, return_locations=True)
        q = caster._run(o, _unitize(d))
        hit_rays = np.flatnonzero(q != -1)
        hit_tris = q[hit_rays]
        po, pn = caster._plane_data()
        du = _unitize(d)[hit_rays]
        pdir = _diagonal_dot(du, pn[hit_tris])
        valid = np.abs(pdir) > _PARALLEL
        dist = np.divide(
            _diagonal_dot(po[hit_tris] - o[hit_rays], pn[hit_tris])[valid], pdir[valid]
        )
        ref = du[valid] * dist.reshape((-1, 1))
        ref += o[hit_rays][valid]
        assert np.array_equal(tri, hit_tris[valid]) and np.array_equal(ray, hit_rays[valid])
        assert loc.tobytes() == ref.tobytes()

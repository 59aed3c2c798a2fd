"""meshing.raycast: the embree caster without trimesh gives trimesh's answers bit for bit.

The geometry build and the femoral field cast every ray through
``meshing.raycast.EmbreeIntersector`` (issue 15: no trimesh import, no Trimesh copies).
Every number downstream (placement, thickness, articular nodes, the field) depends on which
triangle each ray hits and on the double-precision hit point, so both are compared here
with trimesh's own embree intersector, byte for byte, on a generated insert and femur and
on CAD-like meshes in metres with permuted axes (tiny coordinates, another scale factor).
"""

from __future__ import annotations

import numpy as np
import pytest

from meshing import parametric, raycast
from meshing.surface import TriMesh
from meshing.thickness import _INTERSECTORS, first_hits, ray_intersector

trimesh = pytest.importorskip("trimesh")
pytestmark = pytest.mark.skipif(not raycast.available(), reason="embreex not installed")


def _meshes():
    fem = parametric.femoral_component(edge_length_mm=2.0)
    ins = parametric.curved_insert(femoral=fem, edge_length_mm=2.0)
    from tests.cad_femur import box_cut_femur
    from tests.cad_insert import ps_insert

    ps = ps_insert(spacing_mm=2.0)
    # a CAD export in metres with y up: (x, y, z)_T mm -> (x, z, -y) m, faces kept
    v = ps.vertices * 1e-3
    cad_insert_m = TriMesh(vertices=np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]), faces=ps.faces)
    box = box_cut_femur(step_deg=3.0)
    w = box.vertices * 1e-3 + [0.01, -0.02, 0.03]
    cad_femur_m = TriMesh(vertices=w[:, [2, 0, 1]], faces=box.faces)
    return {
        "generated insert": ins.mesh,
        "generated femur": fem.mesh,
        "CAD insert, m, y up": cad_insert_m,
        "CAD femur, m, permuted": cad_femur_m,
    }


MESHES = _meshes()


def _rays(mesh: TriMesh, n: int, seed: int):
    """Rays from a sphere around the mesh towards random points inside its box (most hit,
    some miss), plus axis-aligned rays (the build's vertical probes: ties on shared edges)."""
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    c, r = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    d = rng.normal(size=(n, 3))
    origins = c + r * d / np.linalg.norm(d, axis=1, keepdims=True)
    targets = lo + rng.random((n, 3)) * (hi - lo) * 1.2 - 0.1 * (hi - lo)
    directions = targets - origins  # not unit: both casters unitise
    vertical = mesh.vertices[:: max(1, mesh.n_vertices // 300)] + [0.0, 0.0, 2.0 * r]
    origins = np.vstack([origins, vertical])
    directions = np.vstack([directions, np.tile([0.0, 0.0, -1.0], (len(vertical), 1))])
    return origins, directions


def _bytes_equal(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("name", list(MESHES))
def test_hits_and_locations_equal_trimesh_embree_bit_for_bit(name):
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh = MESHES[name]
    ref = RayMeshIntersector(mesh.to_trimesh(), scale_to_box=True)
    new = raycast.EmbreeIntersector(mesh.vertices, mesh.faces)
    o, d = _rays(mesh, 3000, seed=len(name))

    tri_r, ray_r = ref.intersects_id(o, d, multiple_hits=False)
    tri_n, ray_n = new.intersects_id(o, d, multiple_hits=False)
    assert len(ray_r) > 0.3 * len(o)  # the comparison sees many hits (and some misses)
    assert len(ray_r) < len(o)
    assert _bytes_equal(tri_r, tri_n) and _bytes_equal(ray_r, ray_n)

    loc_r, iray_r, itri_r = ref.intersects_location(o, d, multiple_hits=False)
    loc_n, iray_n, itri_n = new.intersects_location(o, d, multiple_hits=False)
    assert _bytes_equal(loc_r, loc_n)
    assert _bytes_equal(iray_r, iray_n) and _bytes_equal(itri_r, itri_n)

    # every crossing along each ray (the layer thickness probe)
    many_r = ref.intersects_id(o, d, multiple_hits=True, return_locations=True)
    many_n = new.intersects_id(o, d, multiple_hits=True, return_locations=True)
    assert len(many_r[0]) > len(tri_r)  # rays through a closed solid cross it twice
    for a, b in zip(many_r, many_n, strict=True):
        assert _bytes_equal(a, b)

    assert _bytes_equal(ref.intersects_any(o, d), new.intersects_any(o, d))


def test_scaled_copy_is_not_a_different_answer():
    """The caster scales into a box of diagonal 100: the same insert in mm and in m hits the
    same triangles along the same rays (a check that the scaling is applied to the rays too,
    not only to the scene)."""
    mm = MESHES["generated insert"]
    m = TriMesh(vertices=mm.vertices * 1e-3, faces=mm.faces)
    o, d = _rays(mm, 2000, seed=7)
    t_mm, r_mm = raycast.EmbreeIntersector(mm.vertices, mm.faces).intersects_id(
        o, d, multiple_hits=False
    )
    t_m, r_m = raycast.EmbreeIntersector(m.vertices, m.faces).intersects_id(
        o * 1e-3, d, multiple_hits=False
    )
    same = np.intersect1d(r_mm, r_m)
    assert len(same) > 0.98 * max(len(r_mm), len(r_m))  # single-precision ties may differ
    pos_mm = np.searchsorted(r_mm, same)
    pos_m = np.searchsorted(r_m, same)
    assert np.mean(t_mm[pos_mm] == t_m[pos_m]) > 0.98


def test_the_cached_scene_is_reused_and_gives_the_same_hits():
    mesh = MESHES["generated femur"]
    _INTERSECTORS.pop(mesh, None)
    one_off = ray_intersector(mesh, cache=False)
    assert mesh not in _INTERSECTORS
    cached = ray_intersector(mesh)
    assert ray_intersector(mesh) is cached and cached is not one_off
    o, d = _rays(mesh, 1000, seed=3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    f1, t1 = first_hits(mesh, o, d)
    f2, t2 = first_hits(mesh, o, d)  # the second cast on the cached scene
    assert (f1 >= 0).sum() > 300
    assert _bytes_equal(f1, f2) and _bytes_equal(
        t1,
        t2,
    )
    tri, ray = one_off.intersects_id(o, d, multiple_hits=False)
    assert _bytes_equal(f1[ray], tri)
    _INTERSECTORS.pop(mesh, None)


def test_raycast_does_not_import_adaptive_wear_or_trimesh():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from meshing import raycast; "
        "e = raycast.EmbreeIntersector(np.eye(3), np.array([[0, 1, 2]])); "
        "print(e.intersects_any([[0.2, 0.2, 1.0]], [[0.0, 0.0, -1.0]])[0], "
        "'trimesh' in sys.modules, any(m.startswith('adaptive_wear') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False", "False"]

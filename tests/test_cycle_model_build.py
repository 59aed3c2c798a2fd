"""CycleModel's construction reuses what it already computed (issue 15, session 6).

The femoral field is cast once per femur content and grid in a process
(``cycle.femoral_field``); the footprint triangulation of a generated insert once per size
and edge length. Reuse must give exactly what a fresh computation gives.
"""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_wear import cycle
from adaptive_wear.foundation import FemoralField
from meshing import parametric
from meshing.surface import TriMesh


@pytest.fixture(scope="module")
def femur():
    return parametric.femoral_component(edge_length_mm=2.5).mesh


def test_same_femur_content_reuses_the_field_bit_for_bit(femur):
    cycle._FIELDS.clear()
    kw = {"spacing_mm": 0.5, "theta_range_deg": (-40.0, 100.0)}
    first = cycle.femoral_field(femur, **kw)
    again = cycle.femoral_field(TriMesh(vertices=femur.vertices.copy(), faces=femur.faces), **kw)
    assert again is first  # a regenerated, equal femur: the same cast
    fresh = FemoralField.from_mesh(femur, **kw)
    for name in ("x", "theta", "radius"):
        a, b = getattr(first, name), getattr(fresh, name)
        assert a.shape == b.shape and a.tobytes() == b.tobytes()
    assert np.isfinite(first.radius).mean() > 0.3


def test_other_content_or_grid_casts_again(femur):
    cycle._FIELDS.clear()
    kw = {"spacing_mm": 0.5, "theta_range_deg": (-40.0, 100.0)}
    first = cycle.femoral_field(femur, **kw)
    assert cycle.femoral_field(femur, spacing_mm=0.6, theta_range_deg=(-40.0, 100.0)) is not first
    assert cycle.femoral_field(femur, spacing_mm=0.5, theta_range_deg=(-40.0, 101.0)) is not first
    moved = TriMesh(vertices=femur.vertices + [0.0, 0.0, 1e-9], faces=femur.faces)
    other = cycle.femoral_field(moved, **kw)
    assert other is not first
    assert np.nanmax(np.abs(other.radius - first.radius)) < 1e-6


def test_field_cache_keeps_the_latest_few(femur):
    cycle._FIELDS.clear()
    for k in range(cycle.FIELD_CACHE_SIZE + 2):
        cycle.femoral_field(femur, spacing_mm=1.0 + 0.1 * k, theta_range_deg=(-20.0, 20.0))
    assert len(cycle._FIELDS) == cycle.FIELD_CACHE_SIZE
    cycle._FIELDS.clear()


def test_footprint_triangulation_is_cached_read_only_and_equal_to_a_fresh_one():
    parametric._footprint_triangulation.cache_clear()
    a = parametric._footprint_triangulation(70.0, 48.0, 2.0)
    b = parametric._footprint_triangulation(70.0, 48.0, 2.0)
    assert a is b
    fresh = parametric._footprint_triangulation_uncached(70.0, 48.0, 2.0)
    for x, y in zip(a, fresh, strict=True):
        assert np.array_equal(x, y)
    with pytest.raises(ValueError):
        a[0][0, 0] = 1.0
    # two inserts of one footprint are independent meshes
    i1 = parametric.flat_insert(edge_length_mm=2.0).mesh
    i2 = parametric.flat_insert(edge_length_mm=2.0, thickness_mm=9.0).mesh
    n_top = len(a[1])  # the top surface is the footprint's triangles (walls differ)
    assert np.array_equal(i1.faces[:n_top], i2.faces[:n_top])
    assert i2.vertices[:, 2].max() == pytest.approx(9.0)
    assert i1.vertices[:, 2].max() == pytest.approx(8.0)


def test_footprint_radius_reads_the_tray_faces_centroids_only():
    """footprint_radius_mm averages the tray side's centroids computed for those faces
    alone: the same bits as TriMesh.face_centroids' rows (the old code), on a dished and a
    unicompartmental insert about two axes."""
    inserts = [
        parametric.flat_insert(edge_length_mm=1.5).mesh,
        parametric.unicompartmental_insert(edge_length_mm=2.0).mesh,
    ]
    for mesh in inserts:
        for axis in ([0.0, 0.0], [3.7, -12.25]):
            fresh = TriMesh(vertices=mesh.vertices, faces=mesh.faces)
            down = fresh.face_normals[:, 2] < cycle.TRAY_SIDE_NORMAL_Z
            assert down.any()
            area = fresh.face_areas[down]
            r = np.linalg.norm(fresh.face_centroids[down, :2] - np.asarray(axis), axis=1)
            ref = float((area * r).sum() / area.sum())
            got = cycle.footprint_radius_mm(
                TriMesh(vertices=mesh.vertices, faces=mesh.faces), axis_xy_mm=axis
            )
            assert np.float64(got).tobytes() == np.float64(ref).tobytes()


def test_field_spacing_kept_on_the_meshes(femur):
    """field_spacing_mm reads TriMesh.median_edge_mm: computed once per mesh object, equal
    to the old formula over edges_unique."""
    insert = parametric.flat_insert(edge_length_mm=1.5).mesh
    ref = []
    for m in (femur, insert):
        e = m.edges_unique
        ref.append(np.median(np.linalg.norm(m.vertices[e[:, 0]] - m.vertices[e[:, 1]], axis=1)))
    expected = float(np.clip(min(ref) / 4.0, 0.1, 0.5))
    assert cycle.field_spacing_mm(femur, insert) == expected
    assert "median_edge_mm" in vars(femur) and "median_edge_mm" in vars(insert)

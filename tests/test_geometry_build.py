"""build_geometry's deferred reports and the cost cuts of issue 15 (session 6).

The orientation told from the shape of a generated pair (nothing to refuse: generated
meshes define T) and the femur's manifold report (never gates the build) are computed at
their first read. They must then be exactly what the eager build computed, survive
pickling unread, and leave every checked path (an imported mesh) eager.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from adaptive_wear import geometry as G
from adaptive_wear.geometry import build_geometry
from meshing.manifold_check import check_solid
from meshing.orientation import detect_orientation
from tests.conftest import coarse_case


@pytest.fixture(scope="module")
def coarse_geometry():
    return build_geometry(coarse_case())


def _eager_orientation(geometry):
    return detect_orientation(femur=G._femur_in_T(geometry.femoral), insert=geometry.insert.mesh)


def test_generated_pair_defers_orientation_and_femoral_report():
    g = build_geometry(coarse_case())
    assert isinstance(g.__dict__["_lazy_orientation"], G._Deferred)
    assert isinstance(g.__dict__["_lazy_femoral_report"], G._Deferred)
    o = g.orientation
    assert o is not None and repr(o) == repr(_eager_orientation(g))
    assert g.orientation is o  # computed once
    assert o.superior.vector @ [0.0, 0.0, 1.0] > 0.99  # the generated pair is superior +z
    assert repr(g.femoral_report) == repr(check_solid(g.femoral.mesh, min_quality=0.0))
    assert g.femoral_report.ok
    # the detection's ray scene on the insert is dropped, as after the build
    from meshing.thickness import _INTERSECTORS

    assert g.insert.mesh not in _INTERSECTORS


def test_unread_deferred_fields_pickle_and_give_the_same_values(coarse_geometry):
    fresh = build_geometry(coarse_case())
    copy = pickle.loads(pickle.dumps(fresh))
    assert repr(copy.orientation) == repr(coarse_geometry.orientation)
    assert repr(copy.femoral_report) == repr(coarse_geometry.femoral_report)
    assert np.array_equal(copy.thickness_mm, coarse_geometry.thickness_mm)


def test_geometry_report_reads_the_deferred_orientation(coarse_geometry):
    rep = G.geometry_report(coarse_geometry)
    assert rep["orientation"]["superior"]["axis"] == "+z"
    assert "manifold: closed 2-manifold" in G.summarize(coarse_geometry)


def test_explicit_values_are_kept():
    g = build_geometry(coarse_case())
    import dataclasses

    h = dataclasses.replace(g, orientation=None, femoral_report="given")
    assert h.orientation is None and h.femoral_report == "given"
    bare = G.Geometry(insert=g.insert, femoral=g.femoral, medial_sign=1, thickness_mm=[1.0])
    assert bare.orientation is None and bare.femoral_report is None


def _seating_on_a_T_copy(geometry):
    """neutral_seating as it was before session 6: the rays cast on a copy of the femur
    moved into T (a new mesh, and a new scene, per call)."""
    from meshing.thickness import first_hits

    m = geometry.insert.mesh
    x = m.vertices[geometry.articular_nodes]
    drop = float(np.ptp(m.vertices[:, 2])) + 10.0
    up = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    _, t = first_hits(G._femur_in_T(geometry.femoral), x - [0.0, 0.0, drop], up)
    return t - drop


@pytest.mark.parametrize("shift", [(0.0, 0.0, 0.0), (153.0, -87.0, 412.0)])
def test_seating_cast_in_F_equals_the_cast_on_a_T_copy(coarse_geometry, shift):
    """The femur placed far from T's origin (as an imported pair in scanner coordinates
    can be) still gives the same gaps: only rounding differs."""
    import dataclasses

    from meshing.surface import TriMesh

    g = coarse_geometry
    if any(shift):
        ins = g.insert
        moved = TriMesh(vertices=ins.mesh.vertices + shift, faces=ins.mesh.faces)
        fem = dataclasses.replace(g.femoral, origin_T=np.asarray(g.femoral.origin_T) + shift)
        g = dataclasses.replace(
            g, insert=dataclasses.replace(ins, mesh=moved), femoral=fem, orientation=None
        )
    ref = _seating_on_a_T_copy(g)
    s = G.neutral_seating(g)
    x = g.insert.mesh.vertices[g.articular_nodes]
    cx = 0.5 * (x[:, 0].min() + x[:, 0].max())
    for name, sign in (("medial", g.medial_sign), ("lateral", -g.medial_sign)):
        side = ((x[:, 0] - cx) * sign > 0) & np.isfinite(ref)
        assert s[name]["nodes_under_femur"] == int(side.sum()) > 50
        assert s[name]["min_gap_mm"] == pytest.approx(float(ref[side].min()), abs=1e-9)
    assert s["medial"]["penetration_mm"] < 0.01

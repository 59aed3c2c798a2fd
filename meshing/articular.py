"""Detection of the articular (bearing) surface of an imported tibial insert."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from meshing.surface import TriMesh, unique_ints
from meshing.thickness import ray_intersector

MIN_COMPONENT_FRACTION = 0.10


def _face_labels(faces: np.ndarray, n_faces_total: int, sel: np.ndarray) -> np.ndarray:
    """Component labels of the selected faces (sharing an edge), -1 for unselected faces."""
    idx = np.flatnonzero(sel)
    f = faces[idx]
    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    fid = np.repeat(np.arange(len(idx)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, fid = e[order], fid[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    g = coo_matrix(
        (np.ones(int(same.sum())), (fid[:-1][same], fid[1:][same])), shape=(len(idx), len(idx))
    )
    _, lab = connected_components(g, directed=False)
    out = np.full(n_faces_total, -1, dtype=np.int64)
    out[idx] = lab
    return out


def find_articular_nodes(
    mesh: TriMesh,
    *,
    up=(0.0, 0.0, 1.0),
    max_angle_deg: float = 60.0,
    femoral_footprint=None,
    exclude_rim: bool = True,
) -> np.ndarray:
    """Vertex ids of the bearing surface of an insert (in T, superior = ``up``).

    A face is a candidate when (1) its normal is within ``max_angle_deg`` of ``up``, (2) it is
    on the superior side: a ray cast along ``up`` from just above its centroid does not hit
    the insert again, and (3) when ``femoral_footprint`` is given, its centroid lies inside
    that xy box. Candidate faces are grouped into edge-connected regions and every region with
    at least 10 % of the area of the largest one is kept (both dishes of an insert whose
    eminence is steep, for example).

    Parameters
    ----------
    mesh : TriMesh
        Closed insert in T, mm.
    up : (3,) float
        Superior direction.
    max_angle_deg : float
        Largest angle between a face normal and ``up``, degrees.
    femoral_footprint : (2, 2) float, optional
        ``[[xmin, ymin], [xmax, ymax]]`` in mm: keep only faces under the femoral condyles.
    exclude_rim : bool
        When True (default) vertices that also touch a face steeper than ``max_angle_deg``
        (rim vertices shared with the side wall) are dropped, because their vertex normals
        mix in the wall. This matches ``articular_nodes`` of the parametric generators.

    Returns
    -------
    (k,) int
        Sorted vertex ids.
    """
    up = np.asarray(up, dtype=float)
    up = up / np.linalg.norm(up)
    if mesh.n_faces == 0:
        return np.zeros(0, dtype=np.int64)
    n = mesh.face_normals
    cos_max = np.cos(np.radians(max_angle_deg))
    facing = n @ up >= cos_max
    cand = facing.copy()
    if femoral_footprint is not None:
        box = np.asarray(femoral_footprint, dtype=float).reshape(2, 2)
        c = mesh.face_centroids
        cand &= (
            (c[:, 0] >= box[0, 0])
            & (c[:, 0] <= box[1, 0])
            & (c[:, 1] >= box[0, 1])
            & (c[:, 1] <= box[1, 1])
        )
    if cand.any():
        idx = np.flatnonzero(cand)
        diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0))) or 1.0
        origins = mesh.face_centroids[idx] + 1e-4 * diag * up
        hit = ray_intersector(mesh).intersects_any(origins, np.tile(up, (len(idx), 1)))
        cand[idx[np.asarray(hit, dtype=bool)]] = False
    if not cand.any():
        return np.zeros(0, dtype=np.int64)
    labels = _face_labels(mesh.faces, mesh.n_faces, cand)
    area = np.bincount(labels[cand], weights=mesh.face_areas[cand])
    keep_lab = np.flatnonzero(area >= MIN_COMPONENT_FRACTION * area.max())
    keep = cand & np.isin(labels, keep_lab)
    nodes = unique_ints(mesh.faces[keep])
    if exclude_rim:
        steep = unique_ints(mesh.faces[~facing])
        nodes = np.setdiff1d(nodes, steep, assume_unique=True)
    return nodes

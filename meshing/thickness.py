"""Local thickness of a closed solid by ray casting, and the shared ray-casting helper.

Ray casting goes through embree (``embreex``, driven by :mod:`meshing.raycast` with trimesh's
arithmetic but without importing trimesh) when it is installed, which is orders of magnitude
faster than trimesh's pure-numpy fallback; the fallback is used otherwise.
Embree works in single precision, so it is used only to find *which* triangle a ray hits; the
hit distance is then recomputed in double precision against that triangle's plane.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from meshing.surface import TriMesh

_INTERSECTORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def ray_intersector(mesh: TriMesh, *, cache: bool = True):
    """A ray intersector for ``mesh``, built once per ``TriMesh`` object and cached.

    Returns ``meshing.raycast.EmbreeIntersector`` when embree is available (trimesh's
    embree intersector's arithmetic on the TriMesh's arrays, bit-identical to it, without
    importing trimesh), else ``trimesh.ray.ray_triangle.RayMeshIntersector``. Both offer
    ``intersects_id``, ``intersects_location`` and ``intersects_any``.

    cache : False for a one-off caster that should not keep its scene for as long as the
        mesh lives (a cached one is reused, not stored otherwise).
    """
    hit = _INTERSECTORS.get(mesh)
    if hit is not None:
        return hit
    from meshing import raycast

    if raycast.available():
        inter = raycast.EmbreeIntersector(mesh.vertices, mesh.faces)
    else:  # pragma: no cover - embree missing
        from trimesh.ray.ray_triangle import RayMeshIntersector

        inter = RayMeshIntersector(mesh.to_trimesh())
    if cache:
        _INTERSECTORS[mesh] = inter
    return inter


def release_ray_scene(mesh: TriMesh) -> None:
    """Drop the cached ray intersector of ``mesh`` (a later cast builds it again)."""
    _INTERSECTORS.pop(mesh, None)


def first_hits(
    mesh: TriMesh, origins: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """First triangle hit by each ray and the exact (double precision) hit distance.

    Parameters
    ----------
    mesh : TriMesh
    origins : (k, 3) float, mm
    directions : (k, 3) float, unit vectors

    Returns
    -------
    face : (k,) int, index of the first face hit, -1 where the ray misses
    distance : (k,) float, mm, distance along the ray to that face's plane (NaN on a miss)
    """
    origins = np.ascontiguousarray(origins, dtype=float).reshape(-1, 3)
    directions = np.ascontiguousarray(directions, dtype=float).reshape(-1, 3)
    k = len(origins)
    face = np.full(k, -1, dtype=np.int64)
    dist = np.full(k, np.nan)
    if k == 0 or mesh.n_faces == 0:
        return face, dist
    inter = ray_intersector(mesh)
    tri, ray = inter.intersects_id(origins, directions, multiple_hits=False)[:2]
    tri = np.asarray(tri, dtype=np.int64)
    ray = np.asarray(ray, dtype=np.int64)
    if len(ray):
        n = mesh.face_normals[tri]
        v0 = mesh.vertices[mesh.faces[tri, 0]]
        denom = np.einsum("ij,ij->i", directions[ray], n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("ij,ij->i", v0 - origins[ray], n) / denom
        good = np.isfinite(t) & (np.abs(denom) > 1e-12)
        face[ray[good]] = tri[good]
        dist[ray[good]] = t[good]
    return face, dist


def thickness_along(
    mesh: TriMesh, nodes: np.ndarray, directions: np.ndarray | None = None
) -> np.ndarray:
    """Thickness of a closed solid at surface nodes, measured through the solid.

    From each node the ray runs along ``-direction`` (into the solid), starting a tiny
    epsilon inside the surface, to the first surface it meets (the opposite side).

    Parameters
    ----------
    mesh : TriMesh
        Closed, outward-oriented solid, mm.
    nodes : (k,) int
        Vertex ids.
    directions : (k, 3) or (3,) float, optional
        Outward directions at the nodes (need not be unit length). Default: the vertex
        normals of ``mesh``.

    Returns
    -------
    (k,) float, mm
        Distance from each node to the opposite side along ``-direction``; NaN where the ray
        leaves the solid without a hit (open mesh, or a direction pointing outwards). Rays
        that graze a wall are retried from slightly deeper inside; a retried ray only counts
        when it finds more than 2e-4 of the mesh diagonal.
    """
    nodes = np.asarray(nodes, dtype=np.int64).ravel()
    if directions is None:
        d = mesh.vertex_normals[nodes]
    else:
        d = np.broadcast_to(np.asarray(directions, dtype=float), (len(nodes), 3))
    norm = np.linalg.norm(d, axis=1)
    out = np.full(len(nodes), np.nan)
    ok = norm > 0
    if not ok.any():
        return out
    d = d[ok] / norm[ok, None]
    x = mesh.vertices[nodes[ok]]
    diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0))) or 1.0
    eps = 1e-5 * diag
    origin = x - eps * d
    face, t = first_hits(mesh, origin, -d)
    miss = face < 0
    if miss.any():
        # rays that graze an edge or run along a side wall (rim nodes): retry from a point
        # pushed slightly further into the solid along the inward vertex normal
        nv = mesh.vertex_normals[nodes[ok][miss]]
        origin[miss] = origin[miss] - 10 * eps * nv
        face[miss], t[miss] = first_hits(mesh, origin[miss], -d[miss])
    hit_point = origin - t[:, None] * d
    res = np.where(face >= 0, np.einsum("ij,ij->i", x - hit_point, d), np.nan)
    res[~(res > 0)] = np.nan
    if miss.any():
        # a retried ray may re-enter through the node's own faces: only accept real depths
        res[miss & ~(res > 20 * eps)] = np.nan
    out[ok] = res
    return out


#: A first layer (down to the first exit, with the solid entered again below it) thinner than
#: this is a fold of the surface, not a design feature of a polyethylene insert, mm.
FOLD_LAYER_MM = 0.2
#: Thickness flags: absolute floor, mm, and fraction of the neighbourhood median.
THIN_MM = 1.0
THIN_FRACTION = 0.3
NEIGHBOURS = 24


@dataclass(frozen=True)
class Layer:
    """The layer under articular nodes along a vertical probe (see :func:`layer_thickness`).

    to_tray_mm : (k,) distance to the last exit of the solid (the tray-side face), mm; NaN
        where the probe never leaves the solid
    first_exit_mm : (k,) distance to the first exit, mm (equal to ``to_tray_mm`` when the
        probe crosses the solid once)
    reentries : (k,) int, how often the probe enters the solid again below the first exit
        (overhangs, undercuts, folds)
    thin : (k,) bool, ``to_tray_mm`` below ``THIN_MM`` or below ``THIN_FRACTION`` of the
        median of its ``NEIGHBOURS`` nearest articular nodes
    fold : (k,) bool, a first layer thinner than ``FOLD_LAYER_MM`` above a re-entry
    """

    to_tray_mm: np.ndarray
    first_exit_mm: np.ndarray
    reentries: np.ndarray
    fold: np.ndarray
    #: (k, 3) the probed nodes, mm (for ``thin``)
    points_mm: np.ndarray = field(repr=False, default=None)

    @cached_property
    def thin(self) -> np.ndarray:
        """(k,) bool, :func:`thin_flags` of ``to_tray_mm`` (computed when read: the build
        does not read it, its warning calls thin_flags itself; a kd-tree query of 24
        neighbours, 0.03 s on the demo)."""
        return thin_flags(self.points_mm, self.to_tray_mm)


def _crossings(mesh: TriMesh, origins: np.ndarray, d: np.ndarray):
    """All crossings of rays (origins, unit d): ray ids, distances (double precision), and
    +1 for exits (normal along d) / -1 for entries."""
    inter = ray_intersector(mesh)
    tri, ray = inter.intersects_id(origins, d, multiple_hits=True)[:2]
    tri = np.asarray(tri, dtype=np.int64)
    ray = np.asarray(ray, dtype=np.int64)
    n = mesh.face_normals[tri]
    v0 = mesh.vertices[mesh.faces[tri, 0]]
    denom = np.einsum("ij,ij->i", d[ray], n)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("ij,ij->i", v0 - origins[ray], n) / denom
    good = np.isfinite(t) & (np.abs(denom) > 1e-12) & (t > 0)
    return ray[good], t[good], np.sign(denom[good]).astype(int)


def thin_flags(points_mm: np.ndarray, thickness_mm: np.ndarray) -> np.ndarray:
    """(k,) bool: thickness below ``THIN_MM`` or below ``THIN_FRACTION`` x the median of the
    ``NEIGHBOURS`` nearest points (k, 3) - a layer much thinner than its surroundings is a
    mesh defect more often than a design. NaN thicknesses are not flagged."""
    from scipy.spatial import cKDTree

    h = np.asarray(thickness_mm, dtype=float)
    thin = np.zeros(h.shape, dtype=bool)
    idx = np.flatnonzero(np.isfinite(h))
    if idx.size > 1:
        kk = min(NEIGHBOURS, idx.size)
        _, nb = cKDTree(points_mm[idx]).query(points_mm[idx], k=kk)
        med = np.median(h[idx][np.asarray(nb).reshape(idx.size, kk)], axis=1)
        thin[idx] = (h[idx] < THIN_MM) | (h[idx] < THIN_FRACTION * med)
    return thin


def layer_thickness(mesh: TriMesh, nodes, *, up=(0.0, 0.0, 1.0)) -> Layer:
    """Layer under each node along ``-up`` to the tray-side exit, ignoring re-entries.

    A vertical first-hit probe stops at the first surface below the node; under an overhang
    or a fold that is the underside of a lip a fraction of a millimetre down, not the tray.
    Here every crossing along the probe is found (embree, multiple hits; exact distances in
    double precision): the layer is measured to the *last* exit, the re-entries are counted
    and a first layer thinner than ``FOLD_LAYER_MM`` above a re-entry is marked a fold.

    Parameters
    ----------
    mesh : TriMesh
        Closed, outward-oriented insert, mm.
    nodes : (k,) int
        Articular vertex ids.
    up : (3,) float
        Superior direction (the probe runs along -up).

    Returns
    -------
    Layer
    """
    nodes = np.asarray(nodes, dtype=np.int64).ravel()
    k = nodes.size
    up = np.asarray(up, float) / np.linalg.norm(up)
    x = mesh.vertices[nodes]
    diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0))) or 1.0
    eps = 1e-5 * diag
    d = np.tile(-up, (k, 1))
    last = np.full(k, np.nan)
    first = np.full(k, np.nan)
    reent = np.zeros(k, dtype=np.int64)
    todo = np.arange(k)
    # rays exactly through a vertex or edge of the far side may be missed by single-precision
    # embree: those are cast again from a point nudged sideways (a fixed irrational offset)
    side = np.cross(up, [0.6180339887, 0.3819660113, 0.7236067977])
    side /= np.linalg.norm(side)
    for attempt in range(3):
        if todo.size == 0:
            break
        o = x[todo] - eps * up + attempt * 7.3e-5 * diag * side
        ray, t, sgn = _crossings(mesh, o, d[todo])
        ex = sgn > 0
        lo = np.full(todo.size, np.inf)
        hi = np.full(todo.size, -np.inf)
        np.minimum.at(lo, ray[ex], t[ex])
        np.maximum.at(hi, ray[ex], t[ex])
        ok = np.isfinite(hi)
        ent = (~ex) & (t > lo[ray] + eps) & (t < hi[ray] - eps)
        cnt = np.bincount(ray[ent], minlength=todo.size)
        got = todo[ok]
        last[got] = hi[ok] + eps
        first[got] = lo[ok] + eps
        reent[got] = cnt[ok]
        todo = todo[~ok]
    fold = (reent > 0) & (first < FOLD_LAYER_MM)
    return Layer(to_tray_mm=last, first_exit_mm=first, reentries=reent, fold=fold, points_mm=x)

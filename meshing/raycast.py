"""Ray casting on a :class:`~meshing.surface.TriMesh` through embree, without trimesh.

``trimesh.ray.ray_pyembree.RayMeshIntersector`` (trimesh 4-5) wraps the same embree binding
(``embreex``), but using it costs the import of trimesh (with networkx, scipy.ndimage and
meshio: about 0.7 s of CPU time, the largest part of the first geometry build of a process)
and a ``trimesh.Trimesh`` copy of every mesh with its hashed, cached properties.
:class:`EmbreeIntersector` does the same arithmetic on the TriMesh's own arrays: the
vertices scaled into a box of diagonal 100 about their minimum corner and rounded to single
precision for the scene, each query's origins scaled the same way, its directions unitised
in double precision as trimesh does, and first-hit locations from trimesh's plane-line
formula against the hit triangle's plane (first vertex, unit normal from the cross product
of its edges). The same inputs reach embree, so the hits are the same triangles, and the
double-precision arithmetic after it is the same operations on arrays of the same shapes,
so the results are bit-identical to trimesh's (``tests/test_raycast.py`` compares them on a
generated insert and femur and on a CAD-like pair in metres with permuted axes). The
multiple-hit loop follows trimesh 5.2's ``intersects_id`` (MIT licence, Michael Dawson-Haggerty).

meshing never imports adaptive_wear; this module imports only numpy and embreex.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EmbreeIntersector", "available"]

#: trimesh's ``tol.zero`` / ``util.TOL_ZERO``: norms at or below it are not unitised
_TOL_ZERO = float(np.finfo(np.float64).resolution * 100)
#: trimesh's offsets for stepping a ray past a hit face (multiple hits)
_RAY_OFFSET_FACTOR = 1e-6
_RAY_OFFSET_FLOOR = 1e-8
#: planes_lines: a ray this close to parallel to the hit face's plane gives no location
_PARALLEL = 1e-5


def available() -> bool:
    """True when embreex imports (x86_64 wheels); otherwise callers fall back to trimesh."""
    try:
        import embreex.mesh_construction  # noqa: F401
        import embreex.rtcore_scene  # noqa: F401
    except Exception:  # pragma: no cover - no embree on this platform
        return False
    return True


def _unitize(vectors: np.ndarray) -> np.ndarray:
    """trimesh.util.unitize of (n, 3) rows: zero rows are returned unchanged."""
    norm = np.sqrt(np.dot(vectors * vectors, [1.0] * vectors.shape[1]))
    valid = norm > _TOL_ZERO
    norm[valid] **= -1
    return vectors * norm.reshape((-1, 1))


def _diagonal_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """trimesh.util.diagonal_dot: row-wise dot products."""
    return np.dot(a * b, [1.0] * a.shape[1])


class EmbreeIntersector:
    """Embree scene of one mesh, built at the first query, and trimesh's query methods.

    vertices : (n, 3) float, faces : (m, 3) int (the arrays are not copied; they must not
    change while the intersector lives, as for the TriMesh they come from).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self._vertices = np.asarray(vertices, dtype=np.float64)
        self._faces = np.asarray(faces)
        self._scene = None
        self._planes = None
        # trimesh.Trimesh.scale: the diagonal of the bounds of the referenced vertices
        referenced = np.zeros(len(self._vertices), dtype=bool)
        referenced[self._faces] = True
        used = self._vertices[referenced]
        if len(used) == 0:
            diagonal = 1.0
        else:
            extents = np.ptp(np.array([used.min(axis=0), used.max(axis=0)]), axis=0)
            diagonal = float((extents**2).sum() ** 0.5)
            if diagonal < _TOL_ZERO:
                diagonal = 1.0
        self.mesh_scale = diagonal
        self._scale = float(100.0 / diagonal)
        self._origin = self._vertices.min(axis=0)

    # -- the scene and the planes, built once --------------------------------------------
    def _embree(self):
        if self._scene is None:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            scaled = (np.array(self._vertices, dtype=np.float64) - self._origin) * self._scale
            scene = rtcore_scene.EmbreeScene()
            TriangleMesh(
                scene=scene,
                vertices=scaled.astype(np.float32),
                indices=self._faces.view(np.ndarray).astype(np.int32),
            )
            self._scene = scene
        return self._scene

    def _run(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        # the subtraction makes the new array (no copy of the origins first)
        scaled = (np.asarray(origins, dtype=np.float64) - self._origin) * self._scale
        return self._embree().run(scaled.astype(np.float32), directions.astype(np.float32))

    def _plane_data(self):
        """First vertex and unit normal (trimesh's face_normals: zero when degenerate) of
        every face, (m, 3) each."""
        if self._planes is None:
            tri = self._vertices[self._faces]
            vectors = tri[:, 1:, :] - tri[:, :2, :]
            crosses = np.cross(vectors[:, 0], vectors[:, 1])
            norm = np.sqrt(np.dot(crosses * crosses, [1.0] * 3))
            valid = norm > _TOL_ZERO
            norm[valid] **= -1
            unit = (crosses * norm.reshape((-1, 1)))[valid]
            if valid.all():
                normals = unit
            else:
                normals = np.zeros((len(tri), 3), dtype=np.float64)
                normals[valid] = unit
            self._planes = (tri[:, 0, :], normals)
        return self._planes

    # -- queries ---------------------------------------------------------------------------
    def intersects_id(
        self,
        ray_origins,
        ray_directions,
        multiple_hits: bool = True,
        max_hits: int = 100,
        return_locations: bool = False,
    ):
        """Triangles hit by rays (k, 3) and the rays' indices, as trimesh's method.

        Returns (index_tri (h,), index_ray (h,)) and, with ``return_locations``,
        locations (h, 3) on the hit triangles' planes.
        """
        # copied only when the multiple-hit loop moves the origins; _unitize makes new
        # directions (the caller's arrays are never written)
        copy = np.array if multiple_hits else np.asarray
        ray_origins = copy(ray_origins, dtype=np.float64)
        ray_directions = np.asarray(ray_directions, dtype=np.float64)
        if ray_origins.shape != ray_directions.shape:
            raise ValueError("Ray origin and direction don't match!")
        ray_directions = _unitize(ray_directions)

        result_triangle = [np.zeros(0, dtype=np.int64)]
        result_ray_idx = [np.zeros(0, dtype=np.int64)]
        result_locations = [np.zeros((0, 3), dtype=np.float64)]
        if multiple_hits or return_locations:
            plane_origins, plane_normals = self._plane_data()
        if multiple_hits:  # the first pass needs no offsets
            base_offset = max(_RAY_OFFSET_FLOOR, self.mesh_scale * _RAY_OFFSET_FACTOR)
            ray_offsets = ray_directions * base_offset
        last_hit = np.full(len(ray_origins), -1, dtype=np.int64)
        live = np.arange(len(ray_origins))
        for depth in range(max_hits):
            if depth == 0:  # every ray: live is arange, no gathered copies
                query = self._run(ray_origins, ray_directions)
            else:
                query = self._run(ray_origins[live], ray_directions[live])
            hit = query != -1
            if not hit.any():
                break
            hit_rays = np.flatnonzero(hit) if depth == 0 else live[hit]
            hit_tris = query[hit]
            if not multiple_hits and not return_locations:
                result_triangle.append(hit_tris)
                result_ray_idx.append(hit_rays)
                break
            if not multiple_hits:
                # first hits with locations: no ray was stepped off a face yet, so none is
                # stuck (trimesh's duplicate test is all False here)
                # np.take: the same rows as fancy indexing, without its generic path
                new_origins, valid = _planes_lines(
                    np.take(plane_origins, hit_tris, axis=0),
                    np.take(plane_normals, hit_tris, axis=0),
                    np.take(ray_origins, hit_rays, axis=0),
                    np.take(ray_directions, hit_rays, axis=0),
                )
                result_locations.append(new_origins)
                if valid is None:
                    result_triangle.append(hit_tris)
                    result_ray_idx.append(hit_rays)
                else:
                    result_triangle.append(hit_tris[valid])
                    result_ray_idx.append(hit_rays[valid])
                break
            # a ray reported on the face it was stepped off is stuck there (precision)
            dupe = last_hit[hit_rays] == hit_tris
            last_hit[hit_rays] = hit_tris
            ok_rays = hit_rays[~dupe]
            ok_tris = hit_tris[~dupe]
            dupe_rays = hit_rays[dupe]
            new_origins, valid = _planes_lines(
                plane_origins[ok_tris],
                plane_normals[ok_tris],
                ray_origins[ok_rays],
                ray_directions[ok_rays],
            )
            if valid is not None:
                ok_rays, ok_tris = ok_rays[valid], ok_tris[valid]
            result_locations.append(new_origins)
            result_triangle.append(ok_tris)
            result_ray_idx.append(ok_rays)
            ray_origins[ok_rays] = new_origins + ray_offsets[ok_rays]
            ray_offsets[ok_rays] = ray_directions[ok_rays] * base_offset
            ray_offsets[dupe_rays] *= 2.0
            ray_origins[dupe_rays] += ray_offsets[dupe_rays]
            live = np.concatenate([ok_rays, dupe_rays])

        index_tri = np.concatenate(result_triangle)
        index_ray = np.concatenate(result_ray_idx)
        if return_locations:
            return index_tri, index_ray, np.concatenate(result_locations)
        return index_tri, index_ray

    def intersects_location(self, ray_origins, ray_directions, multiple_hits: bool = True):
        """(locations (h, 3), index_ray (h,), index_tri (h,)), as trimesh's method."""
        index_tri, index_ray, locations = self.intersects_id(
            ray_origins, ray_directions, multiple_hits=multiple_hits, return_locations=True
        )
        return locations, index_ray, index_tri

    def intersects_first(self, ray_origins, ray_directions) -> np.ndarray:
        """(k,) index of the first triangle each ray hits, -1 on a miss (single precision
        origins and directions, as trimesh's method)."""
        ray_origins = np.array(ray_origins, dtype=np.float32)
        ray_directions = np.array(ray_directions, dtype=np.float32)
        if ray_origins.shape != ray_directions.shape:
            raise ValueError("Ray origin and direction don't match!")
        ray_directions = _unitize(ray_directions)
        return self._run(ray_origins, ray_directions)

    def intersects_any(self, ray_origins, ray_directions) -> np.ndarray:
        """(k,) bool: does each ray hit the mesh."""
        return self.intersects_first(ray_origins, ray_directions) != -1


def _planes_lines(plane_origins, plane_normals, line_origins, line_directions):
    """trimesh.intersections.planes_lines: each line's point on its plane, and which lines
    are not (nearly) parallel to their plane (None: all of them, nothing selected)."""
    origin_vectors = plane_origins - line_origins
    projection_ori = _diagonal_dot(origin_vectors, plane_normals)
    projection_dir = _diagonal_dot(line_directions, plane_normals)
    valid = np.abs(projection_dir) > _PARALLEL
    if valid.all():  # the usual case: the same arithmetic on the unselected arrays
        distance = np.divide(projection_ori, projection_dir)
        on_plane = line_directions * distance.reshape((-1, 1))
        on_plane += line_origins
        return on_plane, None
    distance = np.divide(projection_ori[valid], projection_dir[valid])
    on_plane = line_directions[valid] * distance.reshape((-1, 1))
    on_plane += line_origins[valid]
    return on_plane, valid

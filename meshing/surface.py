"""The immutable triangle-surface value the whole project passes around.

``TriMesh`` holds vertices and faces and derives everything else (face normals, vertex
normals, tributary areas, volume) on demand. Methods return new objects; nothing mutates.
Vertex ids are the project's node ids: they never change inside a ``TriMesh`` and
``with_vertices`` keeps them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: cached properties that depend on the faces only (shared by ``with_vertices``)
TOPOLOGY_ONLY = ("edges_unique", "is_watertight_oriented", "face_components")


def unique_ints(a: np.ndarray) -> np.ndarray:
    """``np.unique(a)`` of an integer array (flattened, sorted, each value once), by a sort
    and a mask: numpy 2.4's ``np.unique`` hashes first and sorts the result, 8-10 times
    slower on the 40-70k edge keys of a mesh (17 against 2 ms, issue 15)."""
    s = np.sort(np.asarray(a).ravel())
    if s.size == 0:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


@dataclass(frozen=True, eq=False)
class TriMesh:
    """A triangle surface in millimetres.

    vertices : (n, 3) float, mm
    faces : (m, 3) int, counter-clockwise seen from outside (outward normals)
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (m, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("faces refer to vertices that do not exist")
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    # ---- derived geometry -------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def face_area_vectors(self) -> np.ndarray:
        """(m, 3) float, mm^2: half the cross product, i.e. area times unit normal."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        return 0.5 * np.cross(b - a, c - a)

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) float, mm^2."""
        return np.linalg.norm(self.face_area_vectors, axis=1)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(m, 3) float: unit outward normals (zero for degenerate faces)."""
        area = self.face_areas
        out = np.zeros_like(self.face_area_vectors)
        ok = area > 0
        out[ok] = self.face_area_vectors[ok] / area[ok, None]
        return out

    @cached_property
    def face_centroids(self) -> np.ndarray:
        """(m, 3) float, mm."""
        return self.vertices[self.faces].mean(axis=1)

    @cached_property
    def vertex_area_vectors(self) -> np.ndarray:
        """(n, 3) float, mm^2: one third of the sum of adjacent face area vectors.

        Moving vertex i by ``delta`` along its unit normal changes the enclosed volume by
        ``delta * |vertex_area_vectors[i]|`` to first order, which is why wear volumes use it.
        """
        out = np.zeros((self.n_vertices, 3))
        for k in range(3):
            np.add.at(out, self.faces[:, k], self.face_area_vectors / 3.0)
        return out

    @cached_property
    def vertex_areas(self) -> np.ndarray:
        """(n,) float, mm^2: tributary area, one third of the adjacent triangle areas."""
        return np.bincount(
            self.faces.ravel(),
            weights=np.repeat(self.face_areas / 3.0, 3),
            minlength=self.n_vertices,
        )

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(n, 3) float: unit area-weighted vertex normals (zero for isolated vertices)."""
        vec = self.vertex_area_vectors
        norm = np.linalg.norm(vec, axis=1)
        out = np.zeros_like(vec)
        ok = norm > 0
        out[ok] = vec[ok] / norm[ok, None]
        return out

    @cached_property
    def volume(self) -> float:
        """Enclosed volume, mm^3 (divergence theorem; meaningful for closed surfaces)."""
        a = self.vertices[self.faces[:, 0]]
        return float(np.einsum("ij,ij->", a, self.face_area_vectors) / 3.0)

    @cached_property
    def area(self) -> float:
        """Total surface area, mm^2."""
        return float(self.face_areas.sum())

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) float, mm: minimum and maximum corner."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @cached_property
    def edges_unique(self) -> np.ndarray:
        """(e, 2) int: each undirected edge once, sorted vertex ids."""
        e = self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        # one int64 key per edge, (low id) * n + high id: its numeric order is the rows'
        # lexicographic order, so this is np.unique(sorted pairs, axis=0) (same rows, same
        # order) at a 1-D sort's cost (axis=0 sorts structured rows: 4x slower)
        n = np.int64(max(self.n_vertices, 1))
        key = unique_ints(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
        return np.column_stack([key // n, key % n]).astype(self.faces.dtype, copy=False)

    @cached_property
    def median_edge_mm(self) -> np.float64:
        """Median length of the unique edges, mm (the femoral field's spacing reads it)."""
        e = self.edges_unique
        return np.median(np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1))

    @cached_property
    def is_watertight_oriented(self) -> bool:
        """Every directed edge appears exactly once and its reverse exactly once."""
        directed = self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        n = max(self.n_vertices, 1)
        key = np.sort(directed[:, 0] * n + directed[:, 1])
        if np.any(key[1:] == key[:-1]):
            return False
        # the reversed edges must be exactly the same set
        rev = np.sort(directed[:, 1] * n + directed[:, 0])
        return bool(np.array_equal(key, rev))

    @cached_property
    def face_components(self) -> tuple[int, np.ndarray]:
        """Connected components of faces sharing an edge: (count, (m,) int labels)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        m = self.n_faces
        if m == 0:
            return 0, np.zeros(0, dtype=np.int64)
        e = self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        fid = np.repeat(np.arange(m), 3)
        # undirected edge as one int64 key: a stable argsort of it is the order of
        # np.lexsort((high, low)) (same pairs a, b below, at a 1-D sort's cost)
        n = np.int64(max(self.n_vertices, 1))
        key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
        order = np.argsort(key, kind="stable")
        key, fid = key[order], fid[order]
        same = key[1:] == key[:-1]
        a, b = fid[:-1][same], fid[1:][same]
        graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
        n, labels = connected_components(graph, directed=False)
        return int(n), labels

    # ---- new objects ------------------------------------------------------------------
    def with_vertices(self, vertices: np.ndarray) -> TriMesh:
        """Same connectivity and node ids, new positions.

        Values that depend on the connectivity alone are carried over, not recomputed.
        """
        out = TriMesh(vertices=vertices, faces=self.faces)
        if out.n_vertices == self.n_vertices:
            for name in TOPOLOGY_ONLY:
                if name in self.__dict__:
                    out.__dict__[name] = self.__dict__[name]
        return out

    def transformed(self, matrix: np.ndarray) -> TriMesh:
        """Apply a (4, 4) homogeneous transform; faces are flipped if it mirrors."""
        m = np.asarray(matrix, dtype=float)
        v = self.vertices @ m[:3, :3].T + m[:3, 3]
        faces = self.faces if np.linalg.det(m[:3, :3]) > 0 else self.faces[:, ::-1]
        return TriMesh(vertices=v, faces=faces)

    def submesh_faces(self, face_mask: np.ndarray) -> TriMesh:
        """Faces selected by a boolean mask, vertices kept (ids unchanged)."""
        return TriMesh(vertices=self.vertices, faces=self.faces[np.asarray(face_mask)])

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` view (no processing, so vertex ids are kept)."""
        import trimesh

        return trimesh.Trimesh(
            vertices=np.array(self.vertices), faces=np.array(self.faces), process=False
        )

    @classmethod
    def concatenate(cls, meshes: list[TriMesh]) -> TriMesh:
        """Disjoint union; vertex ids of later meshes are shifted by the earlier counts."""
        offsets = np.cumsum([0] + [m.n_vertices for m in meshes[:-1]])
        return cls(
            vertices=np.vstack([m.vertices for m in meshes]),
            faces=np.vstack([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
        )


def plane_section(mesh: TriMesh, *, axis: int, value: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the plane ``x[axis] = value`` cuts the surface: one segment per crossing face.

    Returns
    -------
    ends : (m, 2, 3) float, mm - both ends of each segment (they lie on mesh edges)
    faces : (m,) int - the face each segment crosses
    """
    v, f = mesh.vertices, mesh.faces
    s = v[:, axis] - value
    tiny = 1e-9 * max(1.0, float(np.ptp(v[:, axis])))
    s = np.where(np.abs(s) < tiny, tiny, s)  # no vertex exactly on the plane
    sf = s[f]
    fi = np.flatnonzero((sf.min(axis=1) < 0) & (sf.max(axis=1) > 0))
    ends = np.zeros((len(fi), 2, 3))
    count = np.zeros(len(fi), dtype=np.int64)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        sa, sb = sf[fi, a], sf[fi, b]
        hit = sa * sb < 0
        t = np.where(hit, sa / np.where(hit, sa - sb, 1.0), 0.0)
        p = v[f[fi, a]] + t[:, None] * (v[f[fi, b]] - v[f[fi, a]])
        rows = np.flatnonzero(hit)
        ends[rows, np.minimum(count, 1)[rows]] = p[rows]
        count += hit
    return ends, fi

"""VTK XML PolyData (``.vtp``) for one stage: the insert surface with its point fields.

Built with pyvista, written by VTK's XML writer (zlib-compressed binary arrays, level
:data:`ZLIB_LEVEL`), atomically: the file goes to a
temporary ``.vtp`` name in the same folder and is moved onto the target when complete.
Vertex order is kept, so VTK point ids are the project's node ids.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from adaptive_wear.writers.atomic import atomic_path

if TYPE_CHECKING:  # imported where a mesh is read: meshing imports numba and scipy, and
    # ``adaptive_wear.writers`` imports this module (issue 15: corroborate's figure helper
    # imports the writers before anything of the cycle's)
    from meshing.surface import TriMesh

__all__ = ["write_vtp", "read_vtp", "save_xml"]


def _polydata(mesh: TriMesh):
    import pyvista as pv

    return pv.PolyData.from_regular_faces(np.array(mesh.vertices), np.array(mesh.faces))


def _field_value(name: str, value: Any) -> np.ndarray:
    if isinstance(value, str):
        return np.array([value])
    arr = np.asarray(value)
    if arr.dtype == object:
        raise TypeError(f"field data {name!r}: cannot store objects of type {type(value)}")
    return arr.reshape(1) if arr.ndim == 0 else arr


def add_arrays(
    grid,
    *,
    mesh: TriMesh,
    point_data: Mapping[str, Any] | None,
    field_data: Mapping[str, Any] | None,
) -> None:
    """Attach point and field arrays to a pyvista dataset built from ``mesh`` (shared by
    the ``.vtp`` and ``.vtu`` writers; booleans become uint8, strings one-element string
    arrays)."""
    for name, values in (point_data or {}).items():
        arr = np.asarray(values)
        if arr.ndim not in (1, 2) or arr.shape[0] != mesh.n_vertices:
            raise ValueError(
                f"point data {name!r}: expected shape ({mesh.n_vertices},) or "
                f"({mesh.n_vertices}, k), got {arr.shape}"
            )
        if arr.dtype == bool:
            arr = arr.astype(np.uint8)
        grid.point_data[name] = np.ascontiguousarray(arr)
    for name, value in (field_data or {}).items():
        grid.field_data[name] = _field_value(name, value)


def write_vtp(
    path: str | os.PathLike,
    *,
    mesh: TriMesh,
    point_data: Mapping[str, Any] | None = None,
    field_data: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``mesh`` with per-vertex arrays to a VTK XML PolyData file.

    path : target, must end in ``.vtp``
    mesh : the surface (vertex ids become VTK point ids)
    point_data : name -> (n,) or (n, k) array, n = mesh.n_vertices
    field_data : name -> scalar, string or array (for example ``cycles``)

    Returns the target path.
    """
    path = Path(path)
    if path.suffix.lower() != ".vtp":
        raise ValueError(f"{path}: a VTK PolyData file must end in .vtp")
    poly = _polydata(mesh)
    add_arrays(poly, mesh=mesh, point_data=point_data, field_data=field_data)
    with atomic_path(path, keep_suffix=True) as tmp:
        save_xml(poly, tmp)
    return path


#: zlib level of the VTK XML files. VTK's default, 5, took 0.10-0.12 s CPU for a 12k-node
#: stage, level 1 0.04 s for 9 % more bytes (issue 15: two such files per corroborate case
#: and per stage of a run); any zlib reader reads either.
ZLIB_LEVEL = 1


def save_xml(dataset, path) -> None:
    """Write a pyvista PolyData or UnstructuredGrid as VTK XML: binary, zlib at
    :data:`ZLIB_LEVEL` (the bytes pyvista's ``save(binary=True)`` writes at level 5)."""
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter, vtkXMLUnstructuredGridWriter

    cls = vtkXMLPolyDataWriter if isinstance(dataset, pv.PolyData) else vtkXMLUnstructuredGridWriter
    writer = cls()
    writer.SetFileName(str(path))
    writer.SetInputData(dataset)
    writer.SetDataModeToBinary()
    writer.SetCompressorTypeToZLib()
    writer.SetCompressionLevel(ZLIB_LEVEL)
    if writer.Write() != 1:
        raise OSError(f"{path}: VTK could not write the file")


def read_vtp(path: str | os.PathLike) -> tuple[TriMesh, dict[str, np.ndarray], dict[str, Any]]:
    """Read a triangle surface written by :func:`write_vtp`.

    Returns ``(mesh, point_data, field_data)``. Field arrays of one element come back as
    scalars (a float, int or str), longer ones as numpy arrays.
    """
    import pyvista as pv

    path = Path(path)
    poly = pv.read(path)
    if not isinstance(poly, pv.PolyData):
        raise ValueError(f"{path}: not a PolyData file ({type(poly).__name__})")
    if poly.n_cells and not poly.is_all_triangles:
        raise ValueError(f"{path}: the surface has cells that are not triangles")
    faces = poly.regular_faces if poly.n_cells else np.zeros((0, 3), dtype=np.int64)
    from meshing.surface import TriMesh

    mesh = TriMesh(vertices=np.array(poly.points, dtype=np.float64), faces=np.array(faces))
    point_data = {name: np.array(poly.point_data[name]) for name in poly.point_data.keys()}
    field_data: dict[str, Any] = {}
    for name in poly.field_data.keys():
        arr = np.array(poly.field_data[name])
        field_data[name] = arr.reshape(-1)[0].item() if arr.size == 1 else arr
    return mesh, point_data, field_data

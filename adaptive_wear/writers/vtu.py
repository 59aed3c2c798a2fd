"""VTK XML UnstructuredGrid (``.vtu``) for one stage: the copy that meshio reads.

meshio (5.3) has no ``.vtp`` reader, so every stage is also written as a ``.vtu`` of
triangle cells with the same points (same order: VTK point ids are the project's node ids),
the same point arrays and the same numeric field data as the ``.vtp``. Written through
pyvista (zlib-compressed binary arrays, like the ``.vtp``), atomically.

meshio's ``.vtu`` reader cannot parse VTK ``String`` arrays (it refuses the whole file), so
a string field value ``name = "text"`` is stored as ``name_utf8``, the UTF-8 bytes as a
uint8 array: ``bytes(mesh.field_data["case_utf8"]).decode()`` gives the case name back;
:func:`read_vtu` does it for you.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from adaptive_wear.writers.atomic import atomic_path
from adaptive_wear.writers.vtp import add_arrays, save_xml

if TYPE_CHECKING:  # imported where a mesh is read (as in vtp.py: meshing imports numba
    # and scipy, and ``adaptive_wear.writers`` imports this module)
    from meshing.surface import TriMesh

__all__ = ["write_vtu", "read_vtu", "UTF8_SUFFIX"]

#: suffix of a field-data array holding a string as UTF-8 bytes
UTF8_SUFFIX = "_utf8"


def _numeric_field_data(field_data: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in field_data.items():
        if isinstance(value, str):
            out[name + UTF8_SUFFIX] = np.frombuffer(value.encode("utf-8"), dtype=np.uint8)
        else:
            out[name] = value
    return out


def write_vtu(
    path: str | os.PathLike,
    *,
    mesh: TriMesh,
    point_data: Mapping[str, Any] | None = None,
    field_data: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``mesh`` (triangle cells) with per-vertex arrays to a VTK XML UnstructuredGrid.

    path : target, must end in ``.vtu``
    mesh : the surface (vertex ids become VTK point ids)
    point_data : name -> (n,) or (n, k) array, n = mesh.n_vertices
    field_data : name -> scalar, string or numeric array; a string is stored as
        ``<name>_utf8`` (uint8 UTF-8 bytes) so that meshio can read the file

    Returns the target path.
    """
    import pyvista as pv

    path = Path(path)
    if path.suffix.lower() != ".vtu":
        raise ValueError(f"{path}: a VTK UnstructuredGrid file must end in .vtu")
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    grid = pv.UnstructuredGrid({pv.CellType.TRIANGLE: faces}, np.array(mesh.vertices, float))
    add_arrays(
        grid,
        mesh=mesh,
        point_data=point_data,
        field_data=_numeric_field_data(field_data or {}),
    )
    with atomic_path(path, keep_suffix=True) as tmp:
        save_xml(grid, tmp)
    return path


def read_vtu(path: str | os.PathLike) -> tuple[TriMesh, dict[str, np.ndarray], dict[str, Any]]:
    """Read a triangle surface written by :func:`write_vtu`, through meshio.

    Returns ``(mesh, point_data, field_data)`` like :func:`adaptive_wear.writers.read_vtp`:
    field arrays of one element come back as scalars, ``<name>_utf8`` arrays as the string
    ``name``.
    """
    import meshio

    path = Path(path)
    m = meshio.read(path)
    kinds = {block.type for block in m.cells}
    if kinds - {"triangle"}:
        raise ValueError(f"{path}: the surface has cells that are not triangles: {sorted(kinds)}")
    tri = [block.data for block in m.cells if block.type == "triangle"]
    faces = np.concatenate(tri) if tri else np.zeros((0, 3), dtype=np.int64)
    from meshing.surface import TriMesh

    mesh = TriMesh(vertices=np.array(m.points, dtype=np.float64), faces=np.array(faces))
    point_data = {name: np.array(v) for name, v in m.point_data.items()}
    field_data: dict[str, Any] = {}
    for name, v in m.field_data.items():
        arr = np.asarray(v)
        if name.endswith(UTF8_SUFFIX) and arr.dtype == np.uint8:
            field_data[name[: -len(UTF8_SUFFIX)]] = arr.tobytes().decode("utf-8")
        else:
            field_data[name] = arr.reshape(-1)[0].item() if arr.size == 1 else arr
    return mesh, point_data, field_data

"""The geometry of a case: insert and femoral component in the tibial frame T.

:func:`build_geometry` runs the parametric generators of :mod:`meshing.parametric` or loads
mesh files (mapping units and axes into T), positions the femur, finds the articular nodes
of the insert and the thickness under each of them, and refuses geometry the simulation
cannot use (open or non-manifold inserts, implausible sizes - usually wrong units - no
articular surface, unmeasurable thickness) with an :class:`~adaptive_wear.errors.InputError`
naming the file and the case key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adaptive_wear import heap
from adaptive_wear.errors import InputError

__all__ = [
    "Geometry",
    "build_geometry",
    "summarize",
    "geometry_report",
    "neutral_seating",
    "MIN_SIZE_MM",
    "MAX_SIZE_MM",
]

MIN_SIZE_MM = 5.0
MAX_SIZE_MM = 300.0


class _Deferred:
    """A Geometry fact computed at its first read: ``fn(*args)``.

    For reports no step of the build depends on and no input can fail (the orientation
    told from the shape of a generated pair, the femur's manifold report): the build
    skips their cost (0.2 s of a 0.7 s demo build, issue 15) and ``check``, the geometry
    report and the summary still get the same values. Picklable when ``fn`` and ``args`` are.
    """

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __call__(self):
        return self.fn(*self.args)


class _LazyField:
    """Data descriptor of a dataclass field that may hold a :class:`_Deferred`: the first
    read computes it and keeps the value."""

    def __set_name__(self, owner, name):
        self.slot = "_lazy_" + name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return None
        value = obj.__dict__.get(self.slot)
        if isinstance(value, _Deferred):
            value = value()
            obj.__dict__[self.slot] = value
        return value

    def __set__(self, obj, value):
        # the dataclass passes the descriptor itself as the field's default
        obj.__dict__[self.slot] = None if value is self else value


@dataclass(frozen=True, eq=False)
class Geometry:
    """Insert and femoral component of a case, in T (mm).

    insert : meshing.parametric.InsertGeometry (mesh, articular_nodes, dwell_points, name)
    femoral : meshing.parametric.FemoralGeometry (mesh in F, origin_T, lowest_point_F, name)
    medial_sign : +1 when medial is +x, -1 when medial is -x
    thickness_mm : (k,) layer thickness under each articular node (measured through the
        solid along -z, towards the tray, or ``material.thickness_mm`` of the case)
    thickness_measured : True when measured, False when set by the case
    insert_report, femoral_report : meshing.manifold_check.ManifoldReport of each mesh
    orientation : meshing.orientation.Orientation told from the shape, in T (None: not run)
    flexion_axis : meshing.femoral_axis.FlexionAxisFit of an imported femur (None for
        generators, or when the fit could not run on a femur with a given axis)
    input_axes : {"insert": (3, 3), "femoral": (3, 3)} file-to-T matrices of imported meshes
    """

    insert: object
    femoral: object
    medial_sign: int
    thickness_mm: np.ndarray
    thickness_measured: bool = True
    insert_report: object = field(default=None, repr=False)
    femoral_report: object = field(default=_LazyField(), repr=False)
    orientation: object = field(default=_LazyField(), repr=False)
    flexion_axis: object = field(default=None, repr=False)
    input_axes: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        h = np.array(self.thickness_mm, dtype=float)
        h.setflags(write=False)
        object.__setattr__(self, "thickness_mm", h)

    @property
    def articular_nodes(self) -> np.ndarray:
        return np.asarray(self.insert.articular_nodes)

    @property
    def articular_area_mm2(self) -> float:
        return float(self.insert.mesh.vertex_areas[self.articular_nodes].sum())


# ---------------------------------------------------------------------------------------
def build_geometry(case) -> Geometry:
    """Build (generators) or load (files) the insert and femur of ``case`` and check them.

    Order: the femoral component first (a curved generator insert conforms to it: radii and
    condylar spacing from the J-curve design, or from a local fit of an imported femur),
    then the insert; a generator femur is then placed on the insert (``place_femur``: just
    touching at the neutral pose) and shifted by ``geometry.femoral.offset_mm``.
    """
    # before the first large arrays, with ADAPTIVE_WEAR_MALLOPT=1: freed temporaries of the
    # build and the cycles are then returned to the system (adaptive_wear.heap)
    heap.fix_mmap_threshold()
    geo = case.section("geometry")
    medial_sign = 1 if geo["medial"] == "+x" else -1
    ins_spec, fem_spec = geo["insert"], geo["femoral"]

    # An imported femur is loaded in T first; its frame F (the flexion axis) is set up after
    # the orientation check, which uses the insert when that is imported too. A generated
    # insert conforms to the femur, so then the femur is checked alone and set up first.
    femoral = _build_femoral(case, fem_spec)
    femoral_mesh_T = femoral if "file" in fem_spec else None
    _check_size(
        femoral_mesh_T if femoral_mesh_T is not None else femoral.mesh,
        case,
        "geometry.femoral",
        fem_spec,
        "femoral component",
    )
    orientation, axis_fit = None, None
    if femoral_mesh_T is not None and "generator" in ins_spec:
        orientation = _check_orientation(case, geo, None, femoral_mesh_T)
        femoral, axis_fit = _femoral_frame(case, fem_spec, femoral_mesh_T)
        femoral_mesh_T = None  # done

    conform = "file" in fem_spec or fem_spec["generator"] == "jcurve"
    insert = _build_insert(case, ins_spec, femoral if conform else None)
    ins_key = _source_key("geometry.insert", ins_spec)
    _check_size(insert.mesh, case, "geometry.insert", ins_spec, "insert")
    report = _check_closed(insert.mesh, case, ins_key, ins_spec)
    # orientation before anything that assumes it (articular side, thickness direction)
    if femoral_mesh_T is not None:
        orientation = _check_orientation(case, geo, insert, femoral_mesh_T)
        femoral, axis_fit = _femoral_frame(case, fem_spec, femoral_mesh_T)
    elif "generator" in fem_spec:
        femoral = _place(case, fem_spec, femoral, insert)
        if "file" in ins_spec:
            orientation = _check_orientation(case, geo, insert, _femur_in_T(femoral))
        else:  # a generated pair defines T: nothing to judge, the report waits for a reader
            orientation = _Deferred(_reported_orientation, femoral, insert.mesh, None)
    else:  # an imported femur checked alone before its generated insert: report with both
        orientation = _Deferred(_reported_orientation, femoral, insert.mesh, orientation)

    if "file" in fem_spec and fem_spec.get("seat", "as-given") == "touch":
        femoral = _touch(case, fem_spec, femoral, insert)

    nodes = np.asarray(insert.articular_nodes, dtype=np.int64).ravel()
    if nodes.size == 0:
        raise InputError(
            "no articular nodes found on the insert (is its articular surface facing +z in T? "
            "check geometry.insert.axes)",
            file=_file_of(case, ins_spec),
            key="geometry.insert.articular_nodes" if "articular_nodes" in ins_spec else ins_key,
        )
    thickness, measured = _thickness(case, insert, nodes, ins_key, ins_spec)

    from meshing.mesh_io import axes_matrix

    input_axes = {
        name: axes_matrix(spec.get("axes"))
        for name, spec in (("insert", ins_spec), ("femoral", fem_spec))
        if "file" in spec
    }
    geometry = Geometry(
        insert=insert,
        femoral=femoral,
        medial_sign=medial_sign,
        thickness_mm=thickness,
        thickness_measured=measured,
        insert_report=report,
        # a report only (nothing refuses a femur on it): computed when read
        femoral_report=_Deferred(_femoral_report, femoral.mesh),
        orientation=orientation,
        flexion_axis=axis_fit,
        input_axes=input_axes,
    )
    _refuse_deep_seating(case, fem_spec, geometry)
    # the femur's own scene (F) stays for the femoral field, which casts on the same mesh
    # and drops it (FemoralField.from_mesh); the seating reports reuse it until then
    _release_ray_scenes(insert.mesh)
    return geometry


def _reported_orientation(femoral, insert_mesh, fallback):
    """The orientation told from the shapes, for the report only (no input to refuse: a
    generated pair, or an imported femur already judged alone); ``fallback`` when the
    detection cannot run. Drops the insert's ray scene afterwards, as the build does."""
    from meshing.orientation import detect_orientation

    try:
        return detect_orientation(femur=_femur_in_T(femoral), insert=insert_mesh)
    except (ValueError, IndexError):
        return fallback
    finally:
        _release_ray_scenes(insert_mesh)


def _femoral_report(mesh):
    """The femur's manifold report (topology; triangle quality reported, not gated)."""
    from meshing.manifold_check import check_solid

    return check_solid(mesh, min_quality=0.0)


def _release_ray_scenes(*meshes) -> None:
    """Drop the embree scenes the build cast rays with (memory, issue 15).

    meshing.thickness caches one ray intersector per mesh for as long as the mesh lives, and
    the Geometry keeps the insert mesh: at 40k articular nodes (138k vertices) its scene held
    57 MB of the process through every cycle, and nothing after the build casts rays on it
    (a later cast rebuilds it).
    """
    from meshing import thickness

    for mesh in meshes:
        thickness._INTERSECTORS.pop(mesh, None)


def _source_key(prefix: str, spec: dict) -> str:
    return f"{prefix}.file" if "file" in spec else f"{prefix}.generator"


def _file_of(case, spec: dict):
    return spec["file"] if "file" in spec else case.path


def _gen_params(spec: dict) -> dict:
    """The generator parameters the case gives (the generator's defaults apply otherwise)."""
    skip = {"generator", "offset_mm"}
    return {k: v for k, v in spec.items() if k not in skip}


def _load(case, spec: dict, key_prefix: str):
    from meshing.mesh_io import MeshFileError, load_mesh

    path = spec["file"]
    try:
        return load_mesh(
            path,
            units=spec.get("units", "mm"),
            axes=spec.get("axes"),
            offset_mm=tuple(spec.get("offset_mm", (0.0, 0.0, 0.0))),
        )
    except MeshFileError as e:
        msg = str(e)
        if msg.startswith(f"{path}: "):
            msg = msg[len(f"{path}: ") :]
        raise InputError(f"cannot load mesh: {msg}", file=path, key=f"{key_prefix}.file") from None
    except (OSError, ValueError) as e:
        raise InputError(f"cannot load mesh: {e}", file=path, key=f"{key_prefix}.file") from None


def _side_x(case, side: str) -> str:
    """The T x half ("+x"/"-x") of the "medial" or "lateral" compartment of ``case``."""
    if side == "both":
        return side
    medial = case.section("geometry")["medial"]
    return medial if side == "medial" else {"+x": "-x", "-x": "+x"}[medial]


def _generator_error(case, key: str, e: Exception):
    return InputError(f"generator failed: {e}", file=case.path, key=key)


def _build_insert(case, spec: dict, femoral):
    from meshing import parametric

    if "generator" in spec:
        params = _gen_params(spec)
        try:
            if spec["generator"] == "curved":
                # conform to the femur of the case (None: the generator's default radii)
                insert = parametric.curved_insert(femoral=femoral, **params)
            elif spec["generator"] == "unicompartmental":
                params["compartment"] = _side_x(case, params["compartment"])
                bearing = case.section("simulator")["bearing"]
                params["bearing"] = "mobile" if bearing == "rotating" else "fixed"
                insert = parametric.unicompartmental_insert(femoral=femoral, **params)
            else:
                insert = parametric.flat_insert(**params)
        except (ValueError, TypeError) as e:
            raise _generator_error(case, "geometry.insert.generator", e) from None
        return insert  # a generated insert defines T: no offset (schema)

    from meshing.articular import find_articular_nodes

    mesh = _load(case, spec, "geometry.insert")
    path = Path(spec["file"])
    # refuse what cannot be remeshed or used before any work on it
    _check_size(mesh, case, "geometry.insert", spec, "insert")
    _check_closed(mesh, case, "geometry.insert.file", spec)
    if "articular_nodes" in spec:
        nodes = _read_ids(spec["articular_nodes"], mesh.n_vertices)
    else:
        nodes = np.asarray(find_articular_nodes(mesh, up=(0.0, 0.0, 1.0)), dtype=np.int64)
    if nodes.size and case.section("material").get("thickness_mm") is None:
        from meshing.thickness import layer_thickness

        _refuse_folds(case, spec, mesh, nodes, layer_thickness(mesh, nodes), "geometry.insert.file")
    if nodes.size:
        mesh, nodes = _remesh_insert(case, spec, mesh, nodes)
    dwell = _dwell_points(mesh, nodes)
    return parametric.InsertGeometry(
        mesh=mesh, articular_nodes=nodes, dwell_points=dwell, name=path.stem
    )


#: Volume change allowed by the import remeshing (relative).
REMESH_VOLUME_RTOL = 5e-4
#: why an imported insert mesh (by id) was not remeshed, for the warnings
_REMESH_NOTES: dict = {}


def _remesh_insert(case, spec: dict, mesh, nodes: np.ndarray):
    """The imported insert with its articular region remeshed uniformly (meshing.remesh).

    The region is the faces whose corners are all articular (automatic detection: including
    the rim, so the patch reaches the side walls). It is left as it is when it is already
    uniform at the target: smallest quality 0.5 or more and median edge within 25 % of it.
    Returns (mesh, articular node ids of the new mesh).
    """
    from meshing.articular import find_articular_nodes
    from meshing.manifold_check import check_solid, triangle_quality
    from meshing.remesh import remesh_region

    _REMESH_NOTES.clear()
    h = float(spec.get("edge_length_mm", 1.0))
    given = "articular_nodes" in spec
    key = "geometry.insert.edge_length_mm"
    region_nodes = nodes if given else find_articular_nodes(mesh, exclude_rim=False)
    inr = np.zeros(mesh.n_vertices, dtype=bool)
    inr[region_nodes] = True
    region = inr[mesh.faces].all(axis=1)
    if not region.any():
        return mesh, nodes
    e = np.sort(mesh.faces[region][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    med = float(np.median(np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)))
    if triangle_quality(mesh)[region].min() >= 0.5 and abs(med / h - 1.0) <= 0.25:
        return mesh, nodes
    try:
        res = remesh_region(mesh, region, edge_length_mm=h)
        report = check_solid(res.mesh, min_quality=0.0)
        if not report.ok or abs(res.volume_change_rel) > REMESH_VOLUME_RTOL:
            raise ValueError(
                f"{report.message}, volume change {100 * res.volume_change_rel:+.3f} % "
                f"(allowed {100 * REMESH_VOLUME_RTOL:g} %)"
            )
    except (ValueError, RuntimeError) as exc:
        # the input mesh is a valid solid: use it as it is, and say so
        _REMESH_NOTES[id(mesh)] = (
            f"the articular surface was not remeshed at {h:g} mm ({exc}); the input "
            f"triangles are used (set {key} to try another length)"
        )
        return mesh, nodes
    # remesh_region checked the patch for folds and self-intersections; the caller's
    # _check_closed reuses this report
    _CHECKED.clear()
    _CHECKED[id(res.mesh)] = (res.mesh, report)
    if given:
        kept = res.old_to_new[nodes]
        new_nodes = np.union1d(kept[kept >= 0], res.region_vertices)
    else:
        new_nodes = find_articular_nodes(res.mesh, up=(0.0, 0.0, 1.0))
    return res.mesh, np.asarray(new_nodes, dtype=np.int64)


def _read_ids(path: Path, n_vertices: int) -> np.ndarray:
    key = "geometry.insert.articular_nodes"
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read node ids: {e}", file=path, key=key) from None
    ids = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.split("#", 1)[0].replace(",", " ").split()
        for tok in s:
            try:
                ids.append(int(tok))
            except ValueError:
                raise InputError(
                    f"line {lineno}: not a vertex id: {tok!r}", file=path, key=key
                ) from None
    a = np.unique(np.asarray(ids, dtype=np.int64))
    if a.size == 0:
        raise InputError("no vertex ids in the file", file=path, key=key)
    if a.min() < 0 or a.max() >= n_vertices:
        bad = a[(a < 0) | (a >= n_vertices)][0]
        raise InputError(
            f"vertex id {bad} does not exist (the insert mesh has {n_vertices} vertices, "
            "ids count from 0)",
            file=path,
            key=key,
        )
    return a


#: band above the lowest articular height of a compartment whose centroid is the dwell point
DWELL_BAND_MM = 0.05


def _dwell_points(mesh, nodes: np.ndarray, *, band_mm: float = DWELL_BAND_MM) -> np.ndarray:
    """Lowest point of each compartment (x >= mid first, then x < mid), mm in T.

    The area-weighted centroid of the articular nodes within ``band_mm`` of the
    compartment's lowest height, not the single lowest node: on a flat trough whose edge
    dips by a few hundredths of a millimetre the lowest node sits at the edge, while the
    femur rests on the whole flat. ``mid`` is the middle of the articular x-range.

    Returns
    -------
    (2, 3) float, mm
    """
    if nodes.size == 0:
        return np.zeros((2, 3))
    x = mesh.vertices[nodes]
    a = mesh.vertex_areas[nodes]
    cx = 0.5 * (x[:, 0].min() + x[:, 0].max())
    out = []
    for side in (x[:, 0] >= cx, x[:, 0] < cx):
        pts, w = (x[side], a[side]) if side.any() else (x, a)
        low = pts[:, 2] <= pts[:, 2].min() + band_mm
        wl = w[low] if w[low].sum() > 0 else np.ones(int(low.sum()))
        out.append((pts[low] * wl[:, None]).sum(axis=0) / wl.sum())
    return np.array(out)


def _build_femoral(case, spec: dict):
    """A generator's FemoralGeometry (in F), or an imported femur's mesh in T (TriMesh)."""
    from meshing import parametric

    if "generator" in spec:
        params = _gen_params(spec)
        try:
            if spec["generator"] == "jcurve":
                if params.get("condyles", "both") != "both":  # one condyle (UKA)
                    params["condyles"] = _side_x(case, params["condyles"])
                return parametric.femoral_component(**params)
            return parametric.sphere_indenter(**params)
        except (ValueError, TypeError) as e:
            raise _generator_error(case, "geometry.femoral.generator", e) from None
    return _load(case, spec, "geometry.femoral")


def _femoral_frame(case, spec: dict, mesh_T):
    """The frame F of an imported femur (at its input placement) and the axis fit.

    Without ``flexion_axis`` the axis is estimated (meshing.femoral_axis.fit_flexion_axis)
    and must pass its gate; F is then T translated to the axis point (never rotated about an
    estimated tilt). A given ``flexion_axis`` is used as given; the fit is still reported.
    """
    from meshing.femoral_axis import femoral_from_mesh, fit_flexion_axis

    axis = spec.get("flexion_axis")
    file = spec["file"]
    try:
        fit = fit_flexion_axis(mesh_T)
        fit_error = None
    except ValueError as e:
        fit, fit_error = None, str(e)
    if axis is None:
        if fit is None or not fit.ok:
            why = fit_error if fit is None else f"the estimate fails the gate: {fit.message}"
            raise InputError(
                f"cannot estimate the flexion axis from the mesh ({why}); give "
                "geometry.femoral.flexion_axis = { point_mm = [x, y, z], direction = [1, 0, 0] } "
                "in T, mm",
                file=file,
                key="geometry.femoral.flexion_axis",
            )
        point, direction = fit.point_mm, np.array([1.0, 0.0, 0.0])
    else:
        point = np.asarray(axis["point_mm"], dtype=float)
        direction = np.asarray(axis["direction"], dtype=float)
    try:
        fem = femoral_from_mesh(
            mesh_T, axis_point=point, axis_direction=direction, name=Path(file).stem
        )
    except ValueError as e:
        raise InputError(
            f"cannot set up the femoral frame: {e} (give geometry.femoral.flexion_axis)",
            file=file,
            key="geometry.femoral.flexion_axis" if axis else "geometry.femoral.file",
        ) from None
    return fem, fit


def _femur_in_T(femoral):
    from meshing.surface import TriMesh

    m = femoral.mesh
    return TriMesh(vertices=m.vertices + np.asarray(femoral.origin_T, float), faces=m.faces)


def _axes_suggestion(a_old: np.ndarray, sup_T: np.ndarray, ant_T: np.ndarray) -> str:
    """The ``axes`` table mapping the shape's superior and anterior onto T's +z and +y,
    with the ML axis the remaining file axis (keeping the handedness of the old mapping)."""
    from meshing.orientation import axis_label

    sup_f = a_old.T @ sup_T
    ant_f = a_old.T @ ant_T
    ml_f = np.cross(ant_f, sup_f)  # right-handed: x = y cross z
    if np.linalg.det(a_old) < 0:
        ml_f = -ml_f
    labels = (axis_label(ml_f), axis_label(ant_f), axis_label(sup_f))
    return '{{ ml = "{}", ap = "{}", si = "{}" }}'.format(*labels)


def _check_orientation(case, geo: dict, insert, femur_T):
    """Refuse an ``axes`` mapping of an imported mesh that its shape contradicts.

    ``femur_T``: the femoral component at its neutral placement in T. Each imported file is
    judged by its own cues (meshing.orientation): the femur by its superior (above the
    insert) and anterior (flange, posterior arcs), the insert by its base and posterior
    notch. A direction told with confidence >= 0.5 that is not +z (superior) or +y
    (anterior) in T is refused, naming the ``axes`` value that would fit. Generated meshes
    define T and are not judged.

    Returns
    -------
    meshing.orientation.Orientation (None when the detection could not run)
    """
    from meshing.mesh_io import axes_matrix
    from meshing.orientation import DirectionEstimate, axis_label, detect_orientation

    try:
        o = detect_orientation(femur=femur_T, insert=None if insert is None else insert.mesh)
    except (ValueError, IndexError):
        return None
    z, y = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    none = DirectionEstimate(None, 0.0)

    def wrong(est, expected) -> bool:
        return (
            est is not None
            and est.vector is not None
            and est.confidence >= 0.5
            and (est.vector @ expected < 0.5)
        )

    ins_sup = o.insert_superior if o.insert_superior is not None else none
    cues = {
        "femoral": (o.superior, o.femoral_anterior or none),
        "insert": (
            ins_sup if ins_sup.vector is not None else o.superior,
            o.insert_anterior or none,
        ),
    }
    for name in ("femoral", "insert"):
        spec = geo[name]
        if "file" not in spec or (name == "insert" and insert is None):
            continue
        sup, ant = cues[name]
        bad_sup, bad_ant = wrong(sup, z), wrong(ant, y)
        if not (bad_sup or bad_ant):
            continue
        sup_T = sup.vector if sup.vector is not None and sup.confidence >= 0.5 else z
        ant_T = ant.vector if ant.vector is not None and ant.confidence >= 0.5 else y
        if abs(ant_T @ sup_T) > 0.5:  # the anterior cue ran in a frame with another superior
            ant_T = y if abs(y @ sup_T) < 0.5 else np.cross(sup_T, [1.0, 0.0, 0.0])
        a_old = axes_matrix(spec.get("axes"))
        what, ev = [], []
        if bad_sup:
            what.append(f"superior is {axis_label(a_old.T @ sup_T)} of the input file")
            ev += list(sup.evidence)
        if bad_ant:
            what.append(f"anterior is {axis_label(a_old.T @ ant_T)} of the input file")
            ev += list(ant.evidence)
        other = "insert" if name == "femoral" else "femoral"
        also = ""
        if "file" in geo[other] and geo[other].get("axes") == spec.get("axes"):
            also = f" (geometry.{other}.axes is the same: check it too)"
        raise InputError(
            f"the shape says {' and '.join(what)}, which axes = {_axes_literal(spec.get('axes'))}"
            f" contradicts (in T as mapped: {'; '.join(ev)}); axes = "
            f"{_axes_suggestion(a_old, sup_T, ant_T)} would fit{also}",
            file=spec["file"],
            key=f"geometry.{name}.axes",
        )
    return o


def _axes_literal(axes) -> str:
    if not axes:
        return '{ ml = "+x", ap = "+y", si = "+z" } (the default)'
    return "{ " + ", ".join(f'{k} = "{axes[k]}"' for k in ("ml", "ap", "si")) + " }"


def _place(case, spec: dict, femoral, insert):
    """A generator femur just touching the insert at the neutral pose, plus offset_mm."""
    from meshing import parametric

    try:
        fem = parametric.place_femur(femoral, insert)
    except ValueError as e:
        raise InputError(
            f"cannot place the femoral component on the insert: {e}",
            file=case.path,
            key="geometry.femoral.offset_mm",
        ) from None
    off = np.asarray(spec.get("offset_mm", (0, 0, 0)), dtype=float)
    if np.any(off):
        fem = dataclasses.replace(fem, origin_T=np.asarray(fem.origin_T, dtype=float) + off)
    return fem


def _touch(case, spec: dict, femoral, insert):
    """An imported femur moved along T's z only (x, y and orientation as placed) until it
    just touches the insert at the neutral pose (``geometry.femoral.seat = "touch"``).

    The femur is first lifted clear of the insert, then lowered by the smallest vertical
    gap, measured both from its vertices down to the insert and from the insert's articular
    nodes up to it (as ``meshing.parametric.place_femur`` does for generators)."""
    from meshing.surface import TriMesh
    from meshing.thickness import first_hits

    fem = _femur_in_T(femoral)
    ins = insert.mesh
    lift = float(ins.bounds[1, 2] - fem.bounds[0, 2]) + 1.0
    fem_v = fem.vertices + [0.0, 0.0, lift]
    _, g1 = first_hits(ins, fem_v, np.tile([0.0, 0.0, -1.0], (len(fem_v), 1)))
    nodes = np.asarray(insert.articular_nodes, dtype=np.int64)
    if nodes.size == 0:
        nodes = np.arange(ins.n_vertices)
    up = np.tile([0.0, 0.0, 1.0], (len(nodes), 1))
    _, g2 = first_hits(TriMesh(vertices=fem_v, faces=fem.faces), ins.vertices[nodes], up)
    gaps = np.concatenate([g1[np.isfinite(g1)], g2[np.isfinite(g2)]])
    if gaps.size == 0:
        raise InputError(
            "cannot seat the femur: it does not lie over the insert (no vertical ray hits); "
            "check geometry.femoral.offset_mm and axes",
            file=case.path,
            key="geometry.femoral.seat",
        )
    dz = lift - float(gaps.min())
    return dataclasses.replace(femoral, origin_T=np.asarray(femoral.origin_T, float) + [0, 0, dz])


#: neutral penetration (mm) refused before any cycle: the linear foundation would put
#: K d / h = 2141 x 1 / 9 = 238 MPa on a 9 mm layer at rest, four times the 60 MPa bound of
#: the cycle plausibility (and about 4 x the 0.26 mm the CAD-like pair sinks under the
#: 2600 N ISO peak); a femur that deep sits in the insert, it is not resting on it
NEUTRAL_PENETRATION_REFUSE_MM = 1.0


def _refuse_deep_seating(case, fem_spec: dict, geometry) -> None:
    """InputError naming the placement keys when the femur penetrates the insert by more
    than NEUTRAL_PENETRATION_REFUSE_MM at the neutral pose (check, cycle and run all build
    the geometry first, so none of them starts on such a seating)."""
    seating = neutral_seating(geometry)
    deep = {
        k: v["penetration_mm"]
        for k, v in seating.items()
        if np.isfinite(v["penetration_mm"]) and v["penetration_mm"] > NEUTRAL_PENETRATION_REFUSE_MM
    }
    if not deep:
        return
    name = max(deep, key=deep.get)
    depth = deep[name]
    off = np.asarray(fem_spec.get("offset_mm", (0.0, 0.0, 0.0)), dtype=float)
    lifted = f"[{off[0]:g}, {off[1]:g}, {off[2] + depth:.2f}]"
    fix = f"geometry.femoral.offset_mm = {lifted}"
    if "file" in fem_spec:
        fix += ' or geometry.femoral.seat = "touch"'
    raise InputError(
        f"the femur penetrates the {name} compartment by {depth:.2f} mm at the neutral pose "
        f"(more than {NEUTRAL_PENETRATION_REFUSE_MM:g} mm: it sits in the insert instead of on "
        f"it); {fix} would seat it",
        file=case.path,
        key="geometry.femoral.offset_mm",
    )


def _check_size(mesh, case, prefix: str, spec: dict, what: str) -> None:
    key = f"{prefix}.units" if "file" in spec else f"{prefix}.generator"
    file = _file_of(case, spec)
    if mesh.n_vertices == 0 or mesh.n_faces == 0:
        raise InputError(f"the {what} mesh is empty", file=file, key=key)
    ext = np.ptp(mesh.vertices, axis=0)
    units = spec.get("units", "mm")
    small, large = float(ext.min()), float(ext.max())
    if small < MIN_SIZE_MM:
        hint = ""
        if "file" in spec:
            guess = {"mm": "metres", "in": "metres", "m": "micrometres"}.get(units, "different")
            hint = f": are the units {guess}? set {prefix}.units (now {units!r})"
        raise InputError(
            f"{what} mesh is {small:.3g} mm wide in its smallest direction "
            f"(plausible: {MIN_SIZE_MM:g} to {MAX_SIZE_MM:g} mm){hint}",
            file=file,
            key=key,
        )
    if large > MAX_SIZE_MM:
        hint = ""
        if "file" in spec:
            guess = {"m": "millimetres", "in": "millimetres", "mm": "micrometres"}[units]
            hint = f": are the units {guess}? set {prefix}.units (now {units!r})"
        raise InputError(
            f"{what} mesh is {large:.4g} mm wide (plausible: {MIN_SIZE_MM:g} to "
            f"{MAX_SIZE_MM:g} mm){hint}",
            file=file,
            key=key,
        )
    if prefix == "geometry.insert" and "file" in spec and ext[2] >= max(ext[0], ext[1]):
        # an insert is a plate: thinnest superior-inferior. A y-up export read without
        # axes has its thickness along T's y and its AP depth along z.
        from meshing.mesh_io import axes_matrix

        axes = spec.get("axes")
        a = axes_matrix(axes)
        thin = int(np.argmin(ext))
        names = ("ml", "ap", "si")
        cur = dict(zip(names, (_file_axis_label(a[i]) for i in range(3)), strict=True))
        new = dict(cur)
        new["si"], new[names[thin]] = cur[names[thin]], cur["si"]
        raise InputError(
            f"insert is {ext[2]:.3g} mm tall (superior-inferior) but {ext[0]:.3g} x "
            f"{ext[1]:.3g} mm across: its thinnest direction should be superior-inferior; "
            f"check geometry.insert.axes (now {_axes_literal(axes)}), e.g. axes = "
            + "{ "
            + ", ".join(f'{k} = "{new[k]}"' for k in names)
            + " }",
            file=file,
            key="geometry.insert.axes",
        )


def _file_axis_label(row: np.ndarray) -> str:
    """'+x'..'-z': the file axis a row of the file-to-T matrix takes (one entry is +-1)."""
    i = int(np.argmax(np.abs(row)))
    return ("+" if row[i] > 0 else "-") + "xyz"[i]


_CHECKED: dict = {}


def _check_closed(mesh, case, key: str, spec: dict):
    """The insert is one closed, oriented solid that does not pass through itself.

    Multi-body meshes (several face components) and, for files, self-intersecting ones
    (meshing.validity: two bodies overlapping, a folded decimation) are refused: manifold3d
    accepts both and its volume then counts the overlap twice. The report of a mesh already
    checked (the import checks before remeshing, the caller after) is reused.
    """
    from meshing.manifold_check import check_solid

    hit = _CHECKED.get(id(mesh))
    if hit is not None and hit[0] is mesh:
        return hit[1]
    # topology only: triangle quality is reported (summary) but does not refuse a mesh here
    report = check_solid(mesh, min_quality=0.0)
    if not report.ok:
        raise InputError(
            f"insert is not a closed manifold: {report.message}",
            file=_file_of(case, spec),
            key=key,
        )
    if report.n_components > 1:
        overlap = ""
        if "file" in spec:
            from meshing.validity import self_intersections

            if len(self_intersections(mesh)):
                overlap = (
                    f" that overlap (its volume {report.volume_mm3:.0f} mm^3 counts the "
                    "overlap twice)"
                )
        raise InputError(
            f"insert mesh holds {report.n_components} separate bodies{overlap} (one is "
            "expected); export the insert alone",
            file=_file_of(case, spec),
            key=key,
        )
    if "file" in spec:
        from meshing.validity import self_intersections

        pairs = self_intersections(mesh)
        if len(pairs):
            c = mesh.face_centroids[pairs[0, 0]]
            raise InputError(
                f"insert surface intersects itself ({len(pairs)} crossing triangle pairs, "
                f"first near ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm in T): overlapping "
                "bodies or a fold; repair the mesh (e.g. a boolean union in the CAD tool)",
                file=_file_of(case, spec),
                key=key,
            )
    _CHECKED.clear()  # keep one entry: the mesh being built
    _CHECKED[id(mesh)] = (mesh, report)
    return report


def _thickness(case, insert, nodes, key, spec):
    """Layer under each articular node to the tray-side exit (meshing.thickness).

    Measured vertically, towards the tibial tray the insert sits on (along a steep rim
    normal a ray would leave through the side wall), to the *last* exit of the solid so that
    undercuts and overhangs do not read as a thin layer. A fold - a first layer under
    ``FOLD_LAYER_MM`` above a re-entry - is refused; thin nodes (below 1 mm or 0.3 x the
    neighbourhood median) are warned about (``_thin_warning``, in ``geometry_warnings``).
    """
    given = case.section("material").get("thickness_mm")
    if given is not None:
        return np.full(nodes.shape, float(given)), False
    from meshing.thickness import layer_thickness

    mesh = insert.mesh
    layer = layer_thickness(mesh, nodes, up=(0.0, 0.0, 1.0))
    h = np.asarray(layer.to_tray_mm, dtype=float)
    bad = ~np.isfinite(h) | (h <= 0)
    if bad.any():
        raise InputError(
            f"the thickness under {int(bad.sum())} of {nodes.size} articular nodes could not "
            f"be measured through the solid (first: node {int(nodes[bad][0])}); check the "
            "mesh, or set material.thickness_mm",
            file=_file_of(case, spec),
            key=key,
        )
    _refuse_folds(case, spec, mesh, nodes, layer, key)
    return h, True


def _refuse_folds(case, spec, mesh, nodes, layer, key):
    """InputError when the surface folds under articular nodes (meshing.thickness.Layer).

    No automatic repair: the maintained MeshFix wrapper (pymeshfix 0.18) is AGPL-3.0, which
    this MIT package cannot take as a dependency, and a repair would reshape the articular
    surface (the flap is on it) without saying how."""
    from meshing.thickness import FOLD_LAYER_MM

    if not layer.fold.any():
        return
    i = int(np.flatnonzero(layer.fold)[0])
    p = mesh.vertices[nodes[i]]
    raise InputError(
        f"the insert surface folds under {int(layer.fold.sum())} articular node(s): a "
        f"layer of {layer.first_exit_mm[i]:.3g} mm (under {FOLD_LAYER_MM:g} mm) over a "
        f"gap, first at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm in T; repair the mesh (fill "
        "the gap under the flap or cut the flap off), or give the layer with "
        "material.thickness_mm",
        file=_file_of(case, spec),
        key=key,
    )


def _insert_warnings(geometry) -> list[str]:
    """The insert's lines for the warnings: not remeshed at import; thin articular nodes."""
    out = []
    note = _REMESH_NOTES.get(id(geometry.insert.mesh))
    if note is not None:
        out.append(note)
    if (w := _thin_warning(geometry)) is not None:
        out.append(w)
    return out


def _thin_warning(geometry) -> str | None:
    """One line on articular nodes thinner than 1 mm or 0.3 x their neighbourhood median."""
    if not geometry.thickness_measured:
        return None
    from meshing.thickness import thin_flags

    x = geometry.insert.mesh.vertices[geometry.articular_nodes]
    thin = thin_flags(x, geometry.thickness_mm)
    if not thin.any():
        return None
    return (
        f"{int(thin.sum())} articular node(s) thinner than 1 mm or 0.3 x their neighbourhood "
        f"median (thinnest {float(geometry.thickness_mm[thin].min()):.3g} mm)"
    )


# ---------------------------------------------------------------------------------------
def _bbox(mesh) -> str:
    lo, hi = mesh.bounds
    ext = hi - lo
    return (
        f"x {lo[0]:.2f}..{hi[0]:.2f}, y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f} "
        f"(size {ext[0]:.2f} x {ext[1]:.2f} x {ext[2]:.2f})"
    )


def _status(report) -> str:
    if report is None:
        return "not checked"
    s = f"{report.status}"
    if report.ok:
        s = f"closed 2-manifold ({report.status}), genus {report.genus}"
        s += f", {report.n_components} component(s), min triangle quality"
        s += f" {report.min_quality:.3f}"
    elif report.message:
        s = f"{report.status}: {report.message}"
    return s


def _femoral_articular(mesh) -> np.ndarray:
    """Nodes of the femoral surface facing the insert (-z in F) at zero flexion."""
    from meshing.articular import find_articular_nodes

    try:
        return np.asarray(find_articular_nodes(mesh, up=(0.0, 0.0, -1.0)), dtype=np.int64)
    except ValueError:
        return np.zeros(0, dtype=np.int64)


def summarize(geometry: Geometry) -> str:
    """Multi-line summary of the geometry (used by ``adaptive-wear check``)."""
    ins, fem = geometry.insert, geometry.femoral
    m = ins.mesh
    nodes = geometry.articular_nodes
    h = geometry.thickness_mm
    how = "measured through the solid" if geometry.thickness_measured else "material.thickness_mm"
    lines = [
        f"insert {ins.name!r}",
        f"  nodes {m.n_vertices}, faces {m.n_faces}",
        f"  bounding box (mm, T) {_bbox(m)}",
        f"  volume {m.volume:.1f} mm^3, surface area {m.area:.1f} mm^2",
        f"  articular surface {nodes.size} nodes, {geometry.articular_area_mm2:.1f} mm^2",
        f"  thickness under it {h.min():.2f}..{h.max():.2f} mm ({how})",
        f"  manifold: {_status(geometry.insert_report)}",
    ]
    dw = np.asarray(ins.dwell_points)
    lines.append(
        "  dwell points (mm) "
        + "; ".join(f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f})" for p in dw.reshape(-1, 3))
    )
    fm = fem.mesh
    o = np.asarray(fem.origin_T, dtype=float)
    fnodes = _femoral_articular(fm)
    lines += [
        f"femoral component {fem.name!r}",
        f"  nodes {fm.n_vertices}, faces {fm.n_faces}",
        f"  bounding box (mm, F) {_bbox(fm)}",
        f"  volume {fm.volume:.1f} mm^3, surface area {fm.area:.1f} mm^2",
        f"  articular (distal-facing) surface {fnodes.size} nodes, "
        f"{float(fm.vertex_areas[fnodes].sum()):.1f} mm^2",
        f"  origin in T (mm) ({o[0]:.2f}, {o[1]:.2f}, {o[2]:.2f})",
        f"  manifold: {_status(geometry.femoral_report)}",
        f"medial side: {'+x' if geometry.medial_sign > 0 else '-x'}",
    ]
    lines += _seating_lines(geometry)
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# orientation, flexion axis and neutral seating (issue 11)
# ---------------------------------------------------------------------------------------
#: neutral-pose penetration (mm) above which check warns: the femur sits in the insert
NEUTRAL_PENETRATION_WARN_MM = 0.1
#: neutral gap (mm) above both compartments beyond which check warns: the condyles hang
#: (a femur resting on the spine, or placed too high)
NEUTRAL_GAP_WARN_MM = 0.5
#: a given flexion axis this far (mm) from the estimate is worth a warning
AXIS_DISAGREEMENT_WARN_MM = 1.5


def neutral_seating(geometry: Geometry) -> dict:
    """Gap between femur and insert at the neutral pose, per compartment.

    Vertical rays from below each articular node up to the femoral surface (placed at
    ``origin_T``, F parallel to T): gap = femoral height - node height, mm; negative is
    penetration. Medial is the ``geometry.medial`` side of the middle of the articular
    x-range.

    Returns
    -------
    {"medial": {"penetration_mm", "min_gap_mm", "nodes_under_femur"}, "lateral": {...}}
    (penetration_mm = max(0, -min_gap_mm); NaN entries where no node lies under the femur)
    """
    from meshing.thickness import first_hits

    m = geometry.insert.mesh
    nodes = geometry.articular_nodes
    x = m.vertices[nodes]
    drop = float(np.ptp(m.vertices[:, 2])) + 10.0  # start every ray below the insert
    up = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    # cast in F (parallel to T, shifted by origin_T) on the femoral mesh itself: its scene
    # is the one the femoral field casts on, built once, not a T copy's per call (0.05 s
    # each); the gaps differ from a cast on the T copy by rounding only (tests/
    # test_geometry_build.py)
    origin = np.asarray(geometry.femoral.origin_T, dtype=float)
    _, t = first_hits(geometry.femoral.mesh, x - [0.0, 0.0, drop] - origin, up)
    gap = t - drop
    cx = 0.5 * (x[:, 0].min() + x[:, 0].max()) if len(x) else 0.0
    out = {}
    for name, sign in (("medial", geometry.medial_sign), ("lateral", -geometry.medial_sign)):
        side = (x[:, 0] - cx) * sign > 0
        g = gap[side & np.isfinite(gap)]
        lo = float(g.min()) if g.size else float("nan")
        out[name] = {
            "penetration_mm": max(0.0, -lo) if g.size else float("nan"),
            "min_gap_mm": lo,
            "nodes_under_femur": int(g.size),
        }
    return out


def geometry_warnings(geometry: Geometry, seating: dict | None = None) -> list[str]:
    """One line per implausible or untold geometry fact (check prints them)."""
    seating = neutral_seating(geometry) if seating is None else seating
    warn = _insert_warnings(geometry)
    o = geometry.orientation
    if geometry.input_axes and o is not None and o.anterior.vector is None:
        warn.append(
            "anterior is not told by the shape (no flange, posterior arcs or notch found): "
            "the axes mapping is trusted"
        )
    for name, s in seating.items():
        if s["nodes_under_femur"] == 0:
            warn.append(f"no {name} articular node lies under the femur at the neutral pose")
        elif s["penetration_mm"] > NEUTRAL_PENETRATION_WARN_MM:
            warn.append(
                f"the femur penetrates the {name} compartment by {s['penetration_mm']:.2f} mm "
                "at the neutral pose (seating or offset_mm?)"
            )
    gaps = [s["min_gap_mm"] for s in seating.values() if s["nodes_under_femur"]]
    if len(gaps) == 2 and min(gaps) > NEUTRAL_GAP_WARN_MM:
        warn.append(
            f"the femur is {min(gaps):.2f} mm or more above both compartments at the neutral "
            "pose: it rests on something else (the spine or eminence against the femoral box "
            'or trochlea?) or sits too high (offset_mm, or geometry.femoral.seat = "touch" '
            "for an imported femur)"
        )
    if len(gaps) == 2 and abs(gaps[0] - gaps[1]) > 0.5:
        warn.append(
            f"the two compartments are seated {abs(gaps[0] - gaps[1]):.2f} mm apart in height "
            "at the neutral pose (a tilted femur or insert?)"
        )
    fit = geometry.flexion_axis
    if fit is not None:
        origin = np.asarray(geometry.femoral.origin_T, float)
        rel = fit.point_mm - origin
        off = float(np.linalg.norm(rel - (rel @ [1.0, 0.0, 0.0]) * np.array([1.0, 0.0, 0.0])))
        if not fit.ok:
            warn.append(
                f"the flexion axis estimate fails its gate ({fit.message}); given axis used"
            )
        elif off > AXIS_DISAGREEMENT_WARN_MM:
            warn.append(
                f"the given flexion axis is {off:.1f} mm from the one fitted to the condyles"
            )
    return warn


def _direction_dict(est, a_in) -> dict:
    d = est.as_dict()
    if est.vector is not None and a_in is not None:
        from meshing.orientation import axis_label

        d["input_axis"] = axis_label(a_in.T @ est.vector)
    else:
        d["input_axis"] = d["axis"]
    return d


def geometry_report(geometry: Geometry) -> dict:
    """Machine-readable geometry facts (``adaptive-wear check --json``), plain JSON types.

    Directions of ``orientation`` are unit vectors in T with their axis label (``axis``) and
    the axis of the input file they correspond to (``input_axis``: the femur's file when the
    femur is imported, else the insert's; T for generated meshes).
    """
    ins, fem = geometry.insert, geometry.femoral
    m = ins.mesh
    h = geometry.thickness_mm
    seating = neutral_seating(geometry)
    fit = geometry.flexion_axis
    origin = np.asarray(fem.origin_T, float)
    if fit is not None:
        axis = fit.as_dict()
    else:
        axis = {
            "point_mm": [float(v) for v in origin],
            "direction": [1.0, 0.0, 0.0],
            "rms_mm": None,
            "radius_mm": fem.design.get("posterior_radius_mm"),
            "source": "generator",
        }
    axis["used_point_mm"] = [float(v) for v in origin]
    o = geometry.orientation
    a_in = geometry.input_axes.get("femoral", geometry.input_axes.get("insert"))
    orientation = None
    if o is not None:
        orientation = {
            "frame": "T",
            "anterior": _direction_dict(o.anterior, a_in),
            "superior": _direction_dict(o.superior, a_in),
            "medial": {
                "direction": None,
                "axis": None,
                "input_axis": None,
                "confidence": 0.0,
                "evidence": list(o.medial.evidence),
                "geometry_medial": "+x" if geometry.medial_sign > 0 else "-x",
            },
            "notes": list(o.notes),
        }
    dwell = np.asarray(ins.dwell_points, float).reshape(-1, 3)
    names = ("medial", "lateral") if geometry.medial_sign > 0 else ("lateral", "medial")
    return _plain(
        {
            "insert": {
                "name": ins.name,
                "volume_mm3": float(m.volume),
                "area_mm2": float(m.area),
                "articular_area_mm2": geometry.articular_area_mm2,
                "node_count": int(m.n_vertices),
                "face_count": int(m.n_faces),
                "articular_node_count": int(geometry.articular_nodes.size),
                "min_thickness_mm": float(h.min()),
                "thickness_measured": bool(geometry.thickness_measured),
            },
            "femoral": {
                "name": fem.name,
                "volume_mm3": float(fem.mesh.volume),
                "node_count": int(fem.mesh.n_vertices),
                "origin_T_mm": [float(v) for v in origin],
                "flexion_axis": axis,
            },
            "orientation": orientation,
            "dwell_points_mm": {
                n: [float(v) for v in p] for n, p in zip(names, dwell, strict=True)
            },
            "neutral_penetration_mm": {k: v["penetration_mm"] for k, v in seating.items()},
            "neutral_min_gap_mm": {k: v["min_gap_mm"] for k, v in seating.items()},
            "warnings": geometry_warnings(geometry, seating),
        }
    )


def _plain(obj):
    """JSON-ready copy: numpy scalars to Python, NaN and infinities to None."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _seating_lines(geometry: Geometry) -> list[str]:
    """Summary lines: orientation, flexion axis, dwell points and neutral seating."""
    lines = []
    o = geometry.orientation
    if o is not None:
        for what, est in (("anterior", o.anterior), ("superior", o.superior)):
            if est.vector is None:
                lines.append(f"orientation: {what} not told by the shape")
            else:
                lines.append(
                    f"orientation: {what} {est.label} in T (confidence {est.confidence:.2f}: "
                    + "; ".join(est.evidence[:2])
                    + ")"
                )
        lines.append("orientation: " + o.medial.evidence[-1])
    fit = geometry.flexion_axis
    if fit is not None:
        p, d = fit.point_mm, fit.direction
        radii = ", ".join(f"{c.radius_mm:.2f}" for c in fit.condyles)
        lines.append(
            f"flexion axis (fitted, T): point ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm, direction "
            f"({d[0]:.4f}, {d[1]:.4f}, {d[2]:.4f}), radii {radii} mm, rms {fit.rms_mm:.3f} mm, "
            f"centres {fit.centre_distance_mm:.2f} mm apart, gate {'ok' if fit.ok else 'FAILED'}"
        )
    seating = neutral_seating(geometry)
    for name, s in seating.items():
        lines.append(
            f"neutral pose, {name}: penetration {s['penetration_mm']:.3f} mm (min gap "
            f"{s['min_gap_mm']:.3f} mm over {s['nodes_under_femur']} nodes)"
        )
    lines += [f"warning: {w}" for w in geometry_warnings(geometry, seating)]
    return lines

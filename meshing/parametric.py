"""Parametric knee-implant geometry: femoral component, tibial inserts and analytic test bodies.

Frames (see ``docs/CONVENTIONS.md``): the insert lives in the tibial frame T (x medial-lateral,
y anterior-posterior with +y anterior, z inferior-superior with +z superior; the insert's
flat base is the plane z = 0). The femoral component lives in the femoral frame F (flexion
axis = x axis through the origin, origin midway between the condyles); at the neutral pose F
is parallel to T with its origin at ``FemoralGeometry.origin_T``.

All meshes are closed, outward-oriented solids in mm (``TriMesh``).

Node ordering of the generated inserts (stable for the same parameters):

1. top-surface interior nodes, row by row of the lattice (increasing y, then x);
2. top-surface rim loop (counter-clockwise seen from above, starting at +x, y = 0);
3. bottom nodes (z = 0) in the same order as 1 and 2;
4. intermediate rings of the side wall, top to bottom, each in rim-loop order.

``articular_nodes`` are the top interior nodes whose height-field normal is within 60 degrees
of +z; the rim loop is excluded because its vertex normals are polluted by the side wall.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from meshing.surface import TriMesh, unique_ints
from meshing.thickness import first_hits

FOOTPRINT_EXPONENT = 4.0
"""Exponent n of the insert footprint |2x/ml|^n + |2y/ap|^n = 1 (a strictly convex rounded
rectangle; strict convexity keeps the Delaunay triangulation of the boundary points exact)."""

ARTICULAR_MAX_ANGLE_DEG = 60.0


# ---------------------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class InsertGeometry:
    """A tibial insert in the tibial frame T.

    mesh : TriMesh
        Closed, outward-oriented solid, mm.
    articular_nodes : (k,) int
        Sorted vertex ids of the bearing surface.
    dwell_points : (2, 3) float, mm
        Lowest point of each dish; row 0 the +x compartment, row 1 the -x compartment. For
        flat inserts the compartment centres on the top surface.
    name : str
    top_height : callable or None
        ``z = top_height(x, y)`` (arrays, mm) of the top surface for generated inserts (exact
        analytic surface the mesh interpolates); None for imported meshes. Picklable.
    design : dict
        The generator parameters actually used (mm, degrees), for records.
    """

    mesh: TriMesh
    articular_nodes: np.ndarray
    dwell_points: np.ndarray
    name: str = ""
    top_height: Callable | None = None
    design: dict = field(default_factory=dict)

    def __post_init__(self):
        nodes = unique_ints(np.asarray(self.articular_nodes, dtype=np.int64))
        if nodes.size and (nodes[0] < 0 or nodes[-1] >= self.mesh.n_vertices):
            raise ValueError("articular_nodes refer to vertices that do not exist")
        dwell = np.array(self.dwell_points, dtype=float).reshape(2, 3)
        nodes.setflags(write=False)
        dwell.setflags(write=False)
        object.__setattr__(self, "articular_nodes", nodes)
        object.__setattr__(self, "dwell_points", dwell)


@dataclass(frozen=True, eq=False)
class FemoralGeometry:
    """A femoral component in the femoral frame F.

    mesh : TriMesh
        Closed, outward-oriented solid(s) in F, mm (flexion axis = x axis through the origin).
    origin_T : (3,) float, mm
        Position of the F origin in T at the neutral pose.
    lowest_point_F : (2, 3) float, mm
        Lowest point of each condyle at zero flexion, in F; row 0 the +x condyle.
    name : str
    design : dict
        Generator parameters (mm, degrees) when generated, else empty; ``curved_insert`` reads
        ``distal_radius_mm``, ``coronal_radius_mm`` and ``condylar_spacing_mm`` from it.
    """

    mesh: TriMesh
    origin_T: np.ndarray
    lowest_point_F: np.ndarray
    name: str = ""
    design: dict = field(default_factory=dict)

    def __post_init__(self):
        o = np.array(self.origin_T, dtype=float).reshape(3)
        low = np.array(self.lowest_point_F, dtype=float).reshape(2, 3)
        o.setflags(write=False)
        low.setflags(write=False)
        object.__setattr__(self, "origin_T", o)
        object.__setattr__(self, "lowest_point_F", low)


# ---------------------------------------------------------------------------------------
# helpers shared by the generators
# ---------------------------------------------------------------------------------------
def _stitch(loop_a: np.ndarray, loop_b: np.ndarray) -> np.ndarray:
    """Wall triangles between two closed loops of vertex ids.

    ``loop_a`` is directed as the boundary of surface A (A contains edges a[i] -> a[i+1]);
    surface B is oriented oppositely (B contains b[i+1] -> b[i]). The wall contains the
    reverse of both, so A + B + wall is closed and consistently oriented.
    """
    a = np.asarray(loop_a)
    b = np.asarray(loop_b)
    a1 = np.roll(a, -1)
    b1 = np.roll(b, -1)
    return np.vstack([np.column_stack([a1, a, b]), np.column_stack([a1, b, b1])])


def _grid_faces(ni: int, nj: int, ids: np.ndarray) -> np.ndarray:
    """Triangles of an (ni, nj) grid of vertex ids: quad (i,j),(i+1,j),(i+1,j+1),(i,j+1)."""
    a = ids[:-1, :-1].ravel()
    b = ids[1:, :-1].ravel()
    c = ids[1:, 1:].ravel()
    d = ids[:-1, 1:].ravel()
    return np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def _grid_loop(ids: np.ndarray) -> np.ndarray:
    """Boundary loop of an id grid, directed as the boundary of :func:`_grid_faces`."""
    ni, nj = ids.shape
    return np.concatenate(
        [
            ids[: ni - 1, 0],  # j = 0, i increasing
            ids[ni - 1, : nj - 1],  # i = ni-1, j increasing
            ids[ni - 1 : 0 : -1, nj - 1],  # j = nj-1, i decreasing
            ids[0, nj - 1 : 0 : -1],  # i = 0, j decreasing
        ]
    )


def _oriented_outward(vertices: np.ndarray, faces: np.ndarray) -> TriMesh:
    mesh = TriMesh(vertices=vertices, faces=faces)
    if mesh.volume < 0:
        mesh = TriMesh(vertices=vertices, faces=faces[:, ::-1])
    return mesh


def _height_field_solid(
    pts2: np.ndarray, tri: np.ndarray, loop: np.ndarray, z_top: np.ndarray, wall_edge: float
) -> TriMesh:
    """Closed solid between z = 0 and a height field over a 2D triangulation.

    Vertex ids: 0..N-1 the top nodes (same order as ``pts2``), N..2N-1 the bottom nodes, then
    the intermediate rings of the side wall (top to bottom, each in loop order), so that wall
    triangles are no taller than about ``wall_edge``. ``tri`` must be counter-clockwise seen
    from +z and ``loop`` counter-clockwise.
    """
    n = len(pts2)
    top = np.column_stack([pts2, z_top])
    bottom = np.column_stack([pts2, np.zeros(n)])
    z_rim = z_top[loop]
    layers = max(1, int(math.ceil(float(z_rim.max()) / wall_edge - 1e-9)))
    rings = [loop]
    extra = []
    for k in range(1, layers):
        extra.append(np.column_stack([pts2[loop], z_rim * (1.0 - k / layers)]))
        rings.append(2 * n + (k - 1) * len(loop) + np.arange(len(loop)))
    rings.append(loop + n)
    walls = [_stitch(a, b) for a, b in zip(rings[:-1], rings[1:], strict=True)]
    faces = np.vstack([tri, tri[:, ::-1] + n, *walls])
    return TriMesh(vertices=np.vstack([top, bottom, *extra]), faces=faces)


def _superellipse(t: np.ndarray, a: float, b: float, n: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.column_stack(
        [a * np.sign(c) * np.abs(c) ** (2.0 / n), b * np.sign(s) * np.abs(s) ** (2.0 / n)]
    )


def footprint_inside(x, y, *, ml_size_mm: float, ap_size_mm: float) -> np.ndarray:
    """Boolean mask: points (x, y) strictly inside the insert footprint (mm)."""
    a, b, n = ml_size_mm / 2.0, ap_size_mm / 2.0, FOOTPRINT_EXPONENT
    return np.abs(np.asarray(x) / a) ** n + np.abs(np.asarray(y) / b) ** n < 1.0


def _require_positive(**values: float) -> None:
    """ValueError naming the first parameter that is not a positive finite number."""
    for key, val in values.items():
        if not (val > 0 and math.isfinite(val)):
            raise ValueError(f"{key} must be a positive number, got {val!r}")


def _require_inside(points: np.ndarray, ml_size_mm: float, ap_size_mm: float, what: str):
    """ValueError when any of ``points`` (k, 2+) lies outside the insert footprint."""
    inside = footprint_inside(
        points[:, 0], points[:, 1], ml_size_mm=ml_size_mm, ap_size_mm=ap_size_mm
    )
    if not inside.all():
        raise ValueError(f"{what} lie outside the insert footprint")


def footprint_half_width_y(x, *, ml_size_mm: float, ap_size_mm: float) -> np.ndarray:
    """Half extent in y of the footprint at abscissa x (mm): y in [-w, w]."""
    a, b, n = ml_size_mm / 2.0, ap_size_mm / 2.0, FOOTPRINT_EXPONENT
    u = np.clip(1.0 - np.abs(np.asarray(x, dtype=float) / a) ** n, 0.0, None)
    return b * u ** (1.0 / n)


def _footprint_points(ml: float, ap: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Boundary loop (ccw, spacing ~h, exactly on the curve) and interior lattice points."""
    a, b, n = ml / 2.0, ap / 2.0, FOOTPRINT_EXPONENT
    m = max(4000, int(200 * (a + b) / h))
    t = np.linspace(0.0, 2.0 * np.pi, m + 1)
    dense = _superellipse(t, a, b, n)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    nb = max(16, int(round(s[-1] / h)))
    tb = np.interp(np.arange(nb) * s[-1] / nb, s, t)
    boundary = _superellipse(tb, a, b, n)
    # equilateral-triangle lattice, rows along x
    dy = h * math.sqrt(3.0) / 2.0
    ny = int(math.floor(b / dy))
    nx = int(math.ceil(a / h)) + 1
    rows = np.arange(-ny, ny + 1)
    cols = np.arange(-nx, nx + 1)
    r, c = np.meshgrid(rows, cols, indexing="ij")
    x = (c + 0.5 * (np.abs(r) % 2)) * h
    y = r * dy
    lattice = np.column_stack([x.ravel(), y.ravel()])
    inside = footprint_inside(lattice[:, 0], lattice[:, 1], ml_size_mm=ml, ap_size_mm=ap)
    lattice = lattice[inside]
    # only "closer than 0.6 h to the curve or not" matters: a bounded query prunes the
    # kd-tree search (an interior point's nearest curve point among thousands at nearly the
    # same distance visited most of the tree: 0.1 s at h = 1 mm, 5.6 s at 0.29 mm, against
    # 0.01 and 0.1 s). Beyond the bound the distance is inf (kept, as it is > 0.6 h); the
    # bound is a hair above 0.6 h so a distance of exactly 0.6 h is still computed and dropped.
    near = 0.6 * h
    dist, _ = cKDTree(dense).query(lattice, distance_upper_bound=near * (1.0 + 1e-9))
    interior = lattice[dist > near]
    return boundary, interior


@functools.lru_cache(maxsize=8)
def _footprint_triangulation(ml: float, ap: float, h: float):
    """2D points (interior first, then the ccw boundary loop), ccw triangles, loop ids.

    A pure function of the footprint's size and edge length, kept for the 8 latest (a
    sweep of dish or thickness parameters, or library cases of one insert size, rebuild the
    same footprint: 0.1 s of a 0.35 s demo build, most of it Qhull's Delaunay); the arrays
    are returned read-only, so no caller can change the cached ones.
    """
    out = _footprint_triangulation_uncached(float(ml), float(ap), float(h))
    for a in out[:3]:
        a.setflags(write=False)
    return out


def _footprint_triangulation_uncached(ml: float, ap: float, h: float):
    boundary, interior = _footprint_points(ml, ap, h)
    pts = np.vstack([interior, boundary])
    tri = Delaunay(pts).simplices.astype(np.int64)
    p = pts[tri]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    tri[cross < 0] = tri[cross < 0][:, ::-1]
    loop = len(interior) + np.arange(len(boundary))
    # the boundary of the triangulation must be exactly the loop
    # edges as one int64 each (i * n + j): 1-D unique instead of the slower row-unique
    e = tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n_pts = np.int64(len(pts))
    key = e.min(axis=1) * n_pts + e.max(axis=1)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    bnd = e[cnt[inv] == 1]
    expected = np.column_stack([loop, np.roll(loop, -1)])
    if len(bnd) != len(expected) or not np.array_equal(
        np.unique(bnd[:, 0] * n_pts + bnd[:, 1]), np.unique(expected[:, 0] * n_pts + expected[:, 1])
    ):
        raise RuntimeError("footprint triangulation does not match its boundary loop")
    if np.any(np.abs(cross) < 1e-12 * h * h):
        raise RuntimeError("footprint triangulation has degenerate triangles")
    return pts, tri, loop, len(interior)


def _height_gradient(height: Callable, x: np.ndarray, y: np.ndarray, step: float = 1e-5):
    gx = (height(x + step, y) - height(x - step, y)) / (2 * step)
    gy = (height(x, y + step) - height(x, y - step)) / (2 * step)
    return gx, gy


def _insert_from_height(
    height: Callable,
    *,
    ml: float,
    ap: float,
    h: float,
    dwell: np.ndarray,
    name: str,
    design: dict,
    centre_x: float = 0.0,
) -> InsertGeometry:
    pts, tri, loop, n_int = _footprint_triangulation(ml, ap, h)
    # a unicompartmental footprint sits over its compartment: shifting the 2D points keeps
    # the triangulation (and its orientation) exact
    pts = pts + np.array([centre_x, 0.0])
    z = height(pts[:, 0], pts[:, 1])
    if np.any(z <= 0):
        raise ValueError("the top surface reaches the base plane z = 0; increase thickness_mm")
    mesh = _height_field_solid(pts, tri, loop, z, h)
    gx, gy = _height_gradient(height, pts[:n_int, 0], pts[:n_int, 1])
    cos_angle = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    articular = np.flatnonzero(cos_angle >= math.cos(math.radians(ARTICULAR_MAX_ANGLE_DEG)))
    return InsertGeometry(
        mesh=mesh,
        articular_nodes=articular,
        dwell_points=dwell,
        name=name,
        top_height=height,
        design=design,
    )


# ---------------------------------------------------------------------------------------
# femoral component
# ---------------------------------------------------------------------------------------
def _n_s(theta: np.ndarray) -> np.ndarray:
    """Unit sagittal normal (0, -sin theta, -cos theta), shape (k, 3)."""
    theta = np.asarray(theta, dtype=float)
    return np.column_stack([np.zeros_like(theta), -np.sin(theta), -np.cos(theta)])


def j_curve(
    theta: np.ndarray,
    *,
    distal_radius_mm: float,
    posterior_radius_mm: float,
    transition_angle_deg: float,
) -> np.ndarray:
    """Sagittal J-curve of the femoral condyle in F (x = 0 plane).

    Parameters
    ----------
    theta : (k,) float, radians
        Angle from -z towards -y (posterior).

    Returns
    -------
    (k, 3) float, mm
        ``R_p n_s(theta)`` for theta >= theta_t (centred on the flexion axis) and
        ``C_d + R_d n_s(theta)`` with ``C_d = (R_p - R_d) n_s(theta_t)`` below theta_t.
    """
    theta = np.asarray(theta, dtype=float).ravel()
    rd, rp = distal_radius_mm, posterior_radius_mm
    tt = math.radians(transition_angle_deg)
    ns = _n_s(theta)
    cd = (rp - rd) * _n_s(np.array([tt]))[0]
    return np.where((theta >= tt)[:, None], rp * ns, cd + rd * ns)


def _condyle(xc, rd, rp, rc, tt, t_ant, t_post, phi_max, shell, h) -> TriMesh:
    # theta grid at spacing ~h along the J-curve; theta = 0 (lowest point) and theta_t are
    # grid lines so that the lowest point is a vertex and the transition is exact
    knots = np.unique(np.clip([-t_ant, 0.0, tt, t_post], -t_ant, t_post))
    parts = []
    for lo, hi in zip(knots[:-1], knots[1:], strict=True):
        radius = rd if hi <= tt else rp
        n_seg = max(1, int(math.ceil(radius * (hi - lo) / h)))
        parts.append(np.linspace(lo, hi, n_seg + 1)[(1 if parts else 0) :])
    theta = np.concatenate(parts)
    nphi = max(2, int(math.ceil(2 * rc * phi_max / h)))
    nphi += nphi % 2  # even number of intervals: phi = 0 is a grid line
    phi = np.linspace(-phi_max, phi_max, nphi + 1)
    p = j_curve(
        theta, distal_radius_mm=rd, posterior_radius_mm=rp, transition_angle_deg=math.degrees(tt)
    )
    ns = _n_s(theta)
    ex = np.array([1.0, 0.0, 0.0])
    normal = np.sin(phi)[None, :, None] * ex + np.cos(phi)[None, :, None] * ns[:, None, :]
    centre = (p - rc * ns)[:, None, :] + xc * ex
    outer = centre + rc * normal
    inner = centre + (rc - shell) * normal
    nt, npf = len(theta), len(phi)
    ids = np.arange(nt * npf).reshape(nt, npf)
    f_out = _grid_faces(nt, npf, ids)
    f_in = f_out[:, ::-1] + nt * npf
    loop = _grid_loop(ids)
    faces = np.vstack([f_out, f_in, _stitch(loop, loop + nt * npf)])
    verts = np.vstack([outer.reshape(-1, 3), inner.reshape(-1, 3)])
    return _oriented_outward(verts, faces)


def femoral_component(
    *,
    distal_radius_mm: float = 44.0,
    posterior_radius_mm: float = 21.0,
    transition_angle_deg: float = 15.0,
    coronal_radius_mm: float = 20.0,
    condylar_spacing_mm: float = 44.0,
    condyle_width_mm: float = 22.0,
    anterior_angle_deg: float = 20.0,
    posterior_angle_deg: float = 120.0,
    shell_thickness_mm: float = 4.0,
    edge_length_mm: float = 1.0,
    condyles: str = "both",
    name: str = "parametric femoral component",
) -> FemoralGeometry:
    """Two-condyle femoral component (J-curve sagittal profile, circular coronal section).

    Each condyle, centred at ``x = xc = +-condylar_spacing/2``, is a closed thick shell: the
    outer articular surface

        S(theta, phi) = P(theta) - R_c n_s(theta) + R_c [sin(phi) e_x + cos(phi) n_s(theta)]
                        + xc e_x,

    with ``n_s(theta) = (0, -sin theta, -cos theta)`` (theta from -z towards -y), the J-curve
    ``P`` of :func:`j_curve`, ``theta`` in [-anterior_angle, +posterior_angle] and
    ``|phi| <= asin(condyle_width / 2 / R_c)``; the inner surface is the outer one offset by
    ``shell_thickness`` along the inward normal, stitched to it along the four borders. The
    two bodies are disjoint; each is a closed, outward-oriented genus-0 solid. The posterior
    part (theta >= theta_t) is a surface of revolution about the flexion axis (the F x axis).

    Defaults describe a typical medium cruciate-retaining (CR) component; they are typical
    values, not those of a named commercial design:

    - ``distal_radius_mm = 44``: distal sagittal radii of medium CR components are about
      40-48 mm (multi-radius "J-curve" designs, e.g. as tabulated in implant-geometry
      comparisons of PFC Sigma / Genesis II / NexGen class components).
    - ``posterior_radius_mm = 21``: posterior sagittal radii are typically 18-22 mm.
    - ``transition_angle_deg = 15``: the distal-to-posterior radius change of J-curve designs
      lies between about 10 and 30 degrees of flexion; 15 deg is a mid value.
    - ``coronal_radius_mm = 20``: coronal (frontal) condylar radii of 20-25 mm are common;
      it must not exceed the posterior radius here (the posterior torus would self-intersect).
    - ``condylar_spacing_mm = 44``: centre-to-centre distance of the condyles of a medium
      component (overall ML width about 62-70 mm).
    - ``condyle_width_mm = 22``: ML width of each bearing surface (intercondylar gap 22 mm).
    - ``anterior_angle_deg = 20``, ``posterior_angle_deg = 120``: extent of the modelled
      bearing surface (enough for 0-90+ deg of flexion); the patellar flange is not modelled.
    - ``shell_thickness_mm = 4``: not a design value (real CoCr condyles sit on box cuts);
      it only closes the solid. Contact uses the outer surface.
    - ``edge_length_mm = 1.0``: grid spacing on the articular surface.
    - ``condyles = "both"``: ``"+x"`` or ``"-x"`` keeps only that condyle (a unicondylar
      femoral component for :func:`unicompartmental_insert`); F and the condyle's position
      stay those of the two-condyle component, so the flexion axis and the origin (the knee
      centre, midway between where the condyles would be) do not change.

    Parameters
    ----------
    All lengths in mm, angles in degrees.

    Returns
    -------
    FemoralGeometry
        Mesh in F; ``origin_T`` = (0, 0, 0) until :func:`place_femur` sets it;
        ``lowest_point_F`` = the theta = 0, phi = 0 point of each condyle (with one condyle,
        both rows hold its lowest point).

    Raises
    ------
    ValueError
        Non-positive sizes, ``R_c > R_p``, ``R_d < R_p``, a condyle wider than ``2 R_c``,
        overlapping condyles, a shell thicker than the surface allows, or angles that do not
        bracket zero / the transition.
    """
    rd, rp, rc = float(distal_radius_mm), float(posterior_radius_mm), float(coronal_radius_mm)
    w, s, shell, h = (
        float(condyle_width_mm),
        float(condylar_spacing_mm),
        float(shell_thickness_mm),
        float(edge_length_mm),
    )
    _require_positive(
        distal_radius_mm=rd,
        posterior_radius_mm=rp,
        coronal_radius_mm=rc,
        condyle_width_mm=w,
        condylar_spacing_mm=s,
        shell_thickness_mm=shell,
        edge_length_mm=h,
    )
    if rc > rp:
        raise ValueError(
            f"coronal_radius_mm ({rc}) must not exceed posterior_radius_mm ({rp}): the "
            "posterior surface of revolution would intersect itself"
        )
    if rd < rp:
        raise ValueError(f"distal_radius_mm ({rd}) must be >= posterior_radius_mm ({rp})")
    if w / 2 > rc:
        raise ValueError(
            f"condyle_width_mm ({w}) does not fit the coronal circle: width/2 must be <= "
            f"coronal_radius_mm ({rc})"
        )
    if w >= s:
        raise ValueError(
            f"condyle_width_mm ({w}) must be smaller than condylar_spacing_mm ({s}) so that the "
            "two condyles do not overlap"
        )
    t_ant, t_post = math.radians(anterior_angle_deg), math.radians(posterior_angle_deg)
    tt = math.radians(transition_angle_deg)
    if not (t_ant > 0 and t_post > 0 and t_ant + t_post < 2 * math.pi):
        raise ValueError(
            "anterior_angle_deg and posterior_angle_deg must be positive and "
            "their sum below 360 deg"
        )
    if not (-t_ant <= tt <= t_post):
        raise ValueError(
            "transition_angle_deg must lie between -anterior_angle_deg and posterior_angle_deg"
        )
    phi_max = math.asin(w / 2 / rc)
    inner_sagittal = (rp - rc) + (rc - shell) * math.cos(phi_max)
    if shell >= rc or inner_sagittal <= 0.1 * shell:
        raise ValueError(
            f"shell_thickness_mm ({shell}) is too large for the coronal radius ({rc}) and "
            f"condyle width ({w}): the inner surface would intersect itself"
        )
    if condyles not in ("both", "+x", "-x"):
        raise ValueError(f"condyles must be 'both', '+x' or '-x', got {condyles!r}")
    centres = {"both": (s / 2, -s / 2), "+x": (s / 2,), "-x": (-s / 2,)}[condyles]
    bodies = [_condyle(xc, rd, rp, rc, tt, t_ant, t_post, phi_max, shell, h) for xc in centres]
    mesh = TriMesh.concatenate(bodies) if len(bodies) > 1 else bodies[0]
    p0 = j_curve(
        np.array([0.0]),
        distal_radius_mm=rd,
        posterior_radius_mm=rp,
        transition_angle_deg=transition_angle_deg,
    )[0]
    lowest = np.array([p0 + [s / 2, 0, 0], p0 - [s / 2, 0, 0]])
    if condyles != "both":
        lowest = np.array([p0 + [centres[0], 0, 0]] * 2)
    design = dict(
        condyles=condyles,
        distal_radius_mm=rd,
        posterior_radius_mm=rp,
        transition_angle_deg=float(transition_angle_deg),
        coronal_radius_mm=rc,
        condylar_spacing_mm=s,
        condyle_width_mm=w,
        anterior_angle_deg=float(anterior_angle_deg),
        posterior_angle_deg=float(posterior_angle_deg),
        shell_thickness_mm=shell,
        edge_length_mm=h,
    )
    return FemoralGeometry(
        mesh=mesh, origin_T=np.zeros(3), lowest_point_F=lowest, name=name, design=design
    )


# ---------------------------------------------------------------------------------------
# inserts
# ---------------------------------------------------------------------------------------
def _circle_line(d: np.ndarray, radius: float, max_slope_rad: float) -> np.ndarray:
    """Depth of a circular dish of the given radius, continued by its tangent beyond the
    slope angle ``max_slope_rad`` (C1): R - sqrt(R^2 - d^2) for |d| <= R sin(alpha)."""
    ad = np.abs(d)
    d0 = radius * math.sin(max_slope_rad)
    inner = radius - np.sqrt(np.clip(radius * radius - np.minimum(ad, d0) ** 2, 0.0, None))
    outer = radius * (1 - math.cos(max_slope_rad)) + (ad - d0) * math.tan(max_slope_rad)
    return np.where(ad <= d0, inner, outer)


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (C1); equals min(a, b) where |a - b| >= k."""
    hh = np.clip(k - np.abs(a - b), 0.0, None) / k
    return np.minimum(a, b) - hh * hh * k / 4.0


def dished_height(
    x,
    y,
    *,
    thickness_mm: float,
    condylar_spacing_mm: float,
    sagittal_radius_mm: float,
    coronal_radius_mm: float,
    posterior_slope_deg: float,
    dwell_ap_mm: float,
    max_dish_slope_deg: float,
    blend_mm: float,
) -> np.ndarray:
    """Top surface z = f(x, y) (mm) of :func:`curved_insert` (vectorised, exact surface).

    For each compartment k (x_k = +-spacing/2) the depth is the sum of a sagittal and a
    coronal circular profile (radii R_s, R_c of the insert), each continued by its tangent
    beyond ``max_dish_slope_deg``; the two compartments are combined with a C1 polynomial
    smooth minimum of width ``blend_mm`` (no crease on the central eminence), and the
    posterior slope ``s`` adds ``tan(s) (y - dwell_ap)``. The sagittal circle centre is shifted
    anteriorly by ``R_s sin(s)`` so that the lowest point stays at y = dwell_ap, and the
    constant ``R_s (1 - cos s)`` is removed so that it sits at z = thickness.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    s = math.radians(posterior_slope_deg)
    alpha = math.radians(max_dish_slope_deg)
    rs, rc = sagittal_radius_mm, coronal_radius_mm
    yc = dwell_ap_mm + rs * math.sin(s)
    sag = _circle_line(y - yc, rs, alpha)
    xc = condylar_spacing_mm / 2.0
    d_pos = sag + _circle_line(x - xc, rc, alpha)
    d_neg = sag + _circle_line(x + xc, rc, alpha)
    depth = _smooth_min(d_pos, d_neg, blend_mm)
    return thickness_mm + depth + math.tan(s) * (y - dwell_ap_mm) - rs * (1 - math.cos(s))


def constant_height(x, y, *, thickness_mm: float) -> np.ndarray:
    """Flat top z = thickness (mm), broadcast to the shape of x and y."""
    return np.full(np.broadcast(np.asarray(x), np.asarray(y)).shape, float(thickness_mm))


def _local_radii(femoral: FemoralGeometry) -> tuple[float, float, float]:
    """Sagittal and coronal radii at the lowest points and the condylar spacing of a femur
    without design data: polynomial fit z = c + a dx^2 + b dy^2 + (cubic and quartic terms)
    around each lowest point (vertices within 6 mm with downward normals); R = 1 / (2a)."""
    mesh = femoral.mesh
    v, n = mesh.vertices, mesh.vertex_normals
    rs, rc = [], []
    for low in femoral.lowest_point_F:
        d = v - low
        sel = (np.hypot(d[:, 0], d[:, 1]) < 6.0) & (n[:, 2] < -0.8) & (d[:, 2] < 3.0)
        if sel.sum() < 10:
            raise ValueError("cannot estimate the femoral radii near the lowest points")
        dx, dy, dz = d[sel].T
        a = np.column_stack(
            [
                np.ones_like(dx),
                dx,
                dy,
                dx * dx,
                dy * dy,
                dx * dy,
                dx**3,
                dy**3,
                dx**4,
                dy**4,
                dx * dx * dy * dy,
            ]
        )
        c = np.linalg.lstsq(a, dz, rcond=None)[0]
        rc.append(1.0 / (2.0 * c[3]))
        rs.append(1.0 / (2.0 * c[4]))
    spacing = float(femoral.lowest_point_F[0, 0] - femoral.lowest_point_F[1, 0])
    return float(np.mean(rs)), float(np.mean(rc)), spacing


def _check_dish(
    *, sagittal_conformity, coronal_conformity, max_dish_slope_deg, posterior_slope_deg
) -> None:
    """The dish parameters shared by the bicondylar and the unicompartmental insert."""
    for key, val in dict(
        sagittal_conformity=sagittal_conformity, coronal_conformity=coronal_conformity
    ).items():
        if not (0 < val <= 1):
            raise ValueError(f"{key} must be in (0, 1], got {val!r}")
    if not (0 < max_dish_slope_deg < 80):
        raise ValueError("max_dish_slope_deg must be in (0, 80)")
    if abs(posterior_slope_deg) >= max_dish_slope_deg:
        raise ValueError(
            f"|posterior_slope_deg| must be below max_dish_slope_deg "
            f"({max_dish_slope_deg}), got {posterior_slope_deg}"
        )


def _dish_design(
    *,
    sagittal_conformity,
    coronal_conformity,
    thickness_mm,
    ap_size_mm,
    ml_size_mm,
    posterior_slope_deg,
    dwell_ap_mm,
    spacing,
    r_d,
    r_c,
    edge_length_mm,
    max_dish_slope_deg,
) -> dict:
    """The design record that the dished inserts share (radii in mm, the insert's from the
    femur's over the conformity)."""
    return dict(
        sagittal_conformity=float(sagittal_conformity),
        coronal_conformity=float(coronal_conformity),
        thickness_mm=float(thickness_mm),
        ap_size_mm=float(ap_size_mm),
        ml_size_mm=float(ml_size_mm),
        posterior_slope_deg=float(posterior_slope_deg),
        dwell_ap_mm=float(dwell_ap_mm),
        condylar_spacing_mm=float(spacing),
        distal_radius_mm=float(r_d),
        coronal_radius_mm=float(r_c),
        sagittal_radius_insert_mm=float(r_d / sagittal_conformity),
        coronal_radius_insert_mm=float(r_c / coronal_conformity),
        edge_length_mm=float(edge_length_mm),
        max_dish_slope_deg=float(max_dish_slope_deg),
    )


def curved_insert(
    *,
    femoral: FemoralGeometry | None = None,
    sagittal_conformity: float = 0.75,
    coronal_conformity: float = 0.90,
    thickness_mm: float = 8.0,
    ap_size_mm: float = 48.0,
    ml_size_mm: float = 70.0,
    posterior_slope_deg: float = 0.0,
    dwell_ap_mm: float = 0.0,
    condylar_spacing_mm: float | None = None,
    distal_radius_mm: float | None = None,
    coronal_radius_mm: float | None = None,
    edge_length_mm: float = 1.0,
    max_dish_slope_deg: float = 30.0,
    blend_mm: float = 4.0,
    name: str = "parametric curved insert",
) -> InsertGeometry:
    """Dished (curved) tibial insert: flat base z = 0, height-field top z = f(x, y).

    The footprint is the strictly convex rounded rectangle |2x/ml|^4 + |2y/ap|^4 = 1 centred
    on the T origin. The top is :func:`dished_height`: under each condyle a dish of sagittal
    radius ``distal_radius / sagittal_conformity`` and coronal radius
    ``coronal_radius / coronal_conformity``, with its lowest point (dwell point) at
    (+-spacing/2, dwell_ap, thickness).

    Triangulation: an equilateral lattice of spacing ``edge_length`` inside the footprint plus
    boundary points at the same spacing, Delaunay in 2D -> top; the same triangulation
    reversed at z = 0 -> bottom; vertical side wall between the two rim loops.

    Defaults (typical values, not a named design):

    - ``sagittal_conformity = 0.75``, ``coronal_conformity = 0.90``: femoral/insert radius
      ratios; CR inserts are usually much less conforming sagittally (0.5-0.9) than coronally
      (0.85-0.97).
    - ``thickness_mm = 8``: polyethylene thickness at the dwell point; at least 6-8 mm is the
      classic recommendation (Bartel et al., J Bone Joint Surg Am 1986;68:1041-51).
    - ``ap_size_mm = 48``, ``ml_size_mm = 70``: a medium tibial insert (typical ranges 42-52 mm
      AP and 64-78 mm ML).
    - ``posterior_slope_deg = 0``, ``dwell_ap_mm = 0``: dwell points under the footprint centre.
    - spacing and radii: from ``femoral`` (its design data, or a local fit of its surface near
      the lowest points) or else the :func:`femoral_component` defaults (44, 44, 20 mm).
      Explicit values override ``femoral``.
    - ``max_dish_slope_deg = 30``: the circular dish profiles continue along their tangent
      beyond this slope (keeps the eminence and the rim at plausible heights, ~8 and ~4-5 mm).
    - ``blend_mm = 4``: width of the smooth minimum that rounds the central eminence.

    Returns
    -------
    InsertGeometry
        See the module docstring for node ordering; ``articular_nodes`` = top interior nodes
        with height-field normal within 60 deg of +z.

    Raises
    ------
    ValueError
        Non-positive sizes, conformity outside (0, 1], slope not below ``max_dish_slope_deg``,
        dwell points outside the footprint, or a top surface reaching z = 0.
    """
    design_f = femoral.design if femoral is not None else {}
    if femoral is not None and not {
        "distal_radius_mm",
        "coronal_radius_mm",
        "condylar_spacing_mm",
    } <= set(design_f):
        rs_f, rc_f, sp_f = _local_radii(femoral)
        design_f = dict(distal_radius_mm=rs_f, coronal_radius_mm=rc_f, condylar_spacing_mm=sp_f)
    spacing = (
        condylar_spacing_mm
        if condylar_spacing_mm is not None
        else design_f.get("condylar_spacing_mm", 44.0)
    )
    r_d = (
        distal_radius_mm if distal_radius_mm is not None else design_f.get("distal_radius_mm", 44.0)
    )
    r_c = (
        coronal_radius_mm
        if coronal_radius_mm is not None
        else design_f.get("coronal_radius_mm", 20.0)
    )
    if femoral is not None and condylar_spacing_mm is None and not spacing > 0:
        raise ValueError(
            "curved_insert needs two condyles, but the femoral component's lowest points are "
            "not separated in x (a sphere?); give condylar_spacing_mm"
        )
    _require_positive(
        thickness_mm=thickness_mm,
        ap_size_mm=ap_size_mm,
        ml_size_mm=ml_size_mm,
        condylar_spacing_mm=spacing,
        distal_radius_mm=r_d,
        coronal_radius_mm=r_c,
        edge_length_mm=edge_length_mm,
        blend_mm=blend_mm,
    )
    _check_dish(
        sagittal_conformity=sagittal_conformity,
        coronal_conformity=coronal_conformity,
        max_dish_slope_deg=max_dish_slope_deg,
        posterior_slope_deg=posterior_slope_deg,
    )
    dwell = np.array(
        [[spacing / 2, dwell_ap_mm, thickness_mm], [-spacing / 2, dwell_ap_mm, thickness_mm]],
        dtype=float,
    )
    _require_inside(
        dwell, ml_size_mm, ap_size_mm, "the dwell points (+-condylar_spacing/2, dwell_ap_mm)"
    )
    design = dict(
        kind="curved",
        **_dish_design(
            sagittal_conformity=sagittal_conformity,
            coronal_conformity=coronal_conformity,
            thickness_mm=thickness_mm,
            ap_size_mm=ap_size_mm,
            ml_size_mm=ml_size_mm,
            posterior_slope_deg=posterior_slope_deg,
            dwell_ap_mm=dwell_ap_mm,
            spacing=spacing,
            r_d=r_d,
            r_c=r_c,
            edge_length_mm=edge_length_mm,
            max_dish_slope_deg=max_dish_slope_deg,
        ),
        blend_mm=float(blend_mm),
        footprint_exponent=FOOTPRINT_EXPONENT,
    )
    height = partial(
        dished_height,
        thickness_mm=float(thickness_mm),
        condylar_spacing_mm=float(spacing),
        sagittal_radius_mm=float(r_d / sagittal_conformity),
        coronal_radius_mm=float(r_c / coronal_conformity),
        posterior_slope_deg=float(posterior_slope_deg),
        dwell_ap_mm=float(dwell_ap_mm),
        max_dish_slope_deg=float(max_dish_slope_deg),
        blend_mm=float(blend_mm),
    )
    return _insert_from_height(
        height,
        ml=float(ml_size_mm),
        ap=float(ap_size_mm),
        h=float(edge_length_mm),
        dwell=dwell,
        name=name,
        design=design,
    )


def unicompartmental_height(
    x,
    y,
    *,
    thickness_mm: float,
    centres_x_mm: tuple[float, ...],
    sagittal_radius_mm: float,
    coronal_radius_mm: float,
    posterior_slope_deg: float,
    dwell_ap_mm: float,
    max_dish_slope_deg: float,
) -> np.ndarray:
    """Top surface z = f(x, y) (mm) of :func:`unicompartmental_insert`: one dish per UKA.

    The unicompartmental version of :func:`dished_height` (no eminence, no blend): the sum
    of a sagittal and a coronal circular profile (insert radii R_s, R_c) about the dwell
    point (x_c, dwell_ap, thickness) of the compartment nearest in x (``centres_x_mm``: one
    or two x_c), each continued by its tangent beyond ``max_dish_slope_deg``, plus the
    posterior slope as in :func:`dished_height`.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    s = math.radians(posterior_slope_deg)
    alpha = math.radians(max_dish_slope_deg)
    rs = sagittal_radius_mm
    yc = dwell_ap_mm + rs * math.sin(s)
    # the coronal depth grows with |x - x_c|: the smallest is that of the nearest dish
    coronal = np.min([_circle_line(x - c, coronal_radius_mm, alpha) for c in centres_x_mm], axis=0)
    depth = _circle_line(y - yc, rs, alpha) + coronal
    return thickness_mm + depth + math.tan(s) * (y - dwell_ap_mm) - rs * (1 - math.cos(s))


def unicompartmental_insert(
    *,
    femoral: FemoralGeometry | None = None,
    compartment: str = "+x",
    bearing: str = "fixed",
    sagittal_conformity: float = 0.75,
    coronal_conformity: float = 0.90,
    thickness_mm: float = 8.0,
    ap_size_mm: float = 46.0,
    ml_size_mm: float = 26.0,
    posterior_slope_deg: float = 0.0,
    dwell_ap_mm: float = 0.0,
    condylar_spacing_mm: float | None = None,
    distal_radius_mm: float | None = None,
    coronal_radius_mm: float | None = None,
    edge_length_mm: float = 1.0,
    max_dish_slope_deg: float = 30.0,
    name: str = "parametric unicompartmental insert",
) -> InsertGeometry:
    """Unicompartmental (UKA) tibial insert: one dish on one compartment, or a pair.

    ``compartment = "+x"`` or ``"-x"``: one UKA. Its footprint is the rounded rectangle
    |2(x - x_c)/ml|^4 + |2y/ap|^4 = 1 centred on the compartment, x_c = +-spacing/2, so that
    the T origin stays the knee centre (the IE axis and the load reference of the
    simulator). The top is :func:`unicompartmental_height`: one dish of sagittal radius
    ``distal_radius / sagittal_conformity`` and coronal radius ``coronal_radius /
    coronal_conformity`` with its dwell point at (x_c, dwell_ap, thickness). Meshed as
    :func:`curved_insert` (lattice + boundary, Delaunay, flat base, vertical wall).

    ``compartment = "both"``: two such UKAs, at +spacing/2 and -spacing/2, as a simulator
    mounts a medial and a lateral one on one tibial fixture. They are meshed as one solid
    (footprint ``spacing + ml`` wide, each half the dish of its compartment): the femoral
    condyles never reach the region between the two components, and the articular nodes
    are only those inside either UKA's own footprint, so contact and wear see two separate
    bearing surfaces while the insert stays one closed body.

    ``bearing`` ("fixed" or "mobile") is recorded in ``design``: the articular geometry is
    the same; a mobile bearing's motion on its tray is the simulator's business
    (``simulator.bearing = "rotating"``).

    Defaults (typical values, not a named design): ``ml_size_mm = 26`` and ``ap_size_mm =
    46`` (the ML width and AP length of one UKA; an assumption of about the size of a medium
    unicondylar tibial component); the other defaults and the radii taken from ``femoral``
    are those of :func:`curved_insert`.

    Returns
    -------
    InsertGeometry
        Node ordering as in the module docstring. One UKA: both rows of ``dwell_points``
        hold its dwell point (so :func:`place_femur` puts a one-condyle femur of the same
        spacing with its condyle over the dish and F's origin over the T origin); a pair:
        row 0 the +x dwell point, row 1 the -x one.

    Raises
    ------
    ValueError
        Non-positive sizes, conformity outside (0, 1], an unknown compartment or bearing, a
        slope not below ``max_dish_slope_deg``, a dwell point outside the footprint, two
        UKAs that overlap (``ml_size_mm >= spacing``), or a top surface reaching z = 0.
    """
    if compartment not in ("+x", "-x", "both"):
        raise ValueError(f"compartment must be '+x', '-x' or 'both', got {compartment!r}")
    if bearing not in ("fixed", "mobile"):
        raise ValueError(f"bearing must be 'fixed' or 'mobile', got {bearing!r}")
    design_f = femoral.design if femoral is not None else {}
    spacing = (
        condylar_spacing_mm
        if condylar_spacing_mm is not None
        else design_f.get("condylar_spacing_mm", 44.0)
    )
    r_d = (
        distal_radius_mm if distal_radius_mm is not None else design_f.get("distal_radius_mm", 44.0)
    )
    r_c = (
        coronal_radius_mm
        if coronal_radius_mm is not None
        else design_f.get("coronal_radius_mm", 20.0)
    )
    _require_positive(
        thickness_mm=thickness_mm,
        ap_size_mm=ap_size_mm,
        ml_size_mm=ml_size_mm,
        condylar_spacing_mm=spacing,
        distal_radius_mm=r_d,
        coronal_radius_mm=r_c,
        edge_length_mm=edge_length_mm,
    )
    _check_dish(
        sagittal_conformity=sagittal_conformity,
        coronal_conformity=coronal_conformity,
        max_dish_slope_deg=max_dish_slope_deg,
        posterior_slope_deg=posterior_slope_deg,
    )
    if compartment == "both" and ml_size_mm >= spacing:
        raise ValueError(
            f"two UKAs of ml_size_mm {ml_size_mm} overlap at condylar_spacing_mm {spacing}"
        )
    half = float(spacing) / 2.0
    centres = {"+x": (half,), "-x": (-half,), "both": (half, -half)}[compartment]
    dwell = np.array([[c, dwell_ap_mm, thickness_mm] for c in (centres * 2)[:2]], dtype=float)
    _require_inside(
        dwell[:1] - np.array([centres[0], 0.0, 0.0]), ml_size_mm, ap_size_mm, "the dwell point"
    )
    design = dict(
        kind="unicompartmental",
        compartment=compartment,
        bearing=bearing,
        centres_x_mm=list(centres),
        **_dish_design(
            sagittal_conformity=sagittal_conformity,
            coronal_conformity=coronal_conformity,
            thickness_mm=thickness_mm,
            ap_size_mm=ap_size_mm,
            ml_size_mm=ml_size_mm,
            posterior_slope_deg=posterior_slope_deg,
            dwell_ap_mm=dwell_ap_mm,
            spacing=spacing,
            r_d=r_d,
            r_c=r_c,
            edge_length_mm=edge_length_mm,
            max_dish_slope_deg=max_dish_slope_deg,
        ),
        footprint_exponent=FOOTPRINT_EXPONENT,
    )
    height = partial(
        unicompartmental_height,
        thickness_mm=float(thickness_mm),
        centres_x_mm=centres,
        sagittal_radius_mm=float(r_d / sagittal_conformity),
        coronal_radius_mm=float(r_c / coronal_conformity),
        posterior_slope_deg=float(posterior_slope_deg),
        dwell_ap_mm=float(dwell_ap_mm),
        max_dish_slope_deg=float(max_dish_slope_deg),
    )
    pair = compartment == "both"
    insert = _insert_from_height(
        height,
        ml=float(ml_size_mm) + (2.0 * half if pair else 0.0),
        ap=float(ap_size_mm),
        h=float(edge_length_mm),
        dwell=dwell,
        name=name,
        design=design,
        centre_x=0.0 if pair else centres[0],
    )
    if not pair:
        return insert
    # the bearing surfaces are the two UKA footprints, not the bridge between them
    v = insert.mesh.vertices[insert.articular_nodes]
    on_uka = np.zeros(len(v), dtype=bool)
    for c in centres:
        on_uka |= footprint_inside(
            v[:, 0] - c, v[:, 1], ml_size_mm=ml_size_mm, ap_size_mm=ap_size_mm
        )
    return replace(insert, articular_nodes=insert.articular_nodes[on_uka])


def flat_insert(
    *,
    thickness_mm: float = 8.0,
    ap_size_mm: float = 48.0,
    ml_size_mm: float = 70.0,
    condylar_spacing_mm: float = 44.0,
    edge_length_mm: float = 1.0,
    name: str = "parametric flat insert",
) -> InsertGeometry:
    """Flat tibial insert: the :func:`curved_insert` construction with f(x, y) = thickness.

    Defaults as for :func:`curved_insert`. ``dwell_points`` are the compartment centres on the
    top surface, (+-spacing/2, 0, thickness).
    """
    _require_positive(
        thickness_mm=thickness_mm,
        ap_size_mm=ap_size_mm,
        ml_size_mm=ml_size_mm,
        condylar_spacing_mm=condylar_spacing_mm,
        edge_length_mm=edge_length_mm,
    )
    dwell = np.array(
        [
            [condylar_spacing_mm / 2, 0.0, thickness_mm],
            [-condylar_spacing_mm / 2, 0.0, thickness_mm],
        ],
        dtype=float,
    )
    _require_inside(
        dwell, ml_size_mm, ap_size_mm, "the compartment centres (+-condylar_spacing/2, 0)"
    )
    design = dict(
        kind="flat",
        thickness_mm=float(thickness_mm),
        ap_size_mm=float(ap_size_mm),
        ml_size_mm=float(ml_size_mm),
        condylar_spacing_mm=float(condylar_spacing_mm),
        edge_length_mm=float(edge_length_mm),
        footprint_exponent=FOOTPRINT_EXPONENT,
    )
    height = partial(constant_height, thickness_mm=float(thickness_mm))
    return _insert_from_height(
        height,
        ml=float(ml_size_mm),
        ap=float(ap_size_mm),
        h=float(edge_length_mm),
        dwell=dwell,
        name=name,
        design=design,
    )


# ---------------------------------------------------------------------------------------
# positioning and analytic test bodies
# ---------------------------------------------------------------------------------------
def place_femur(femoral: FemoralGeometry, insert: InsertGeometry) -> FemoralGeometry:
    """Copy of ``femoral`` with ``origin_T`` set for a touching neutral pose.

    In x and y the mean of the two lowest points is put over the mean of the two dwell
    points; in z the femur is lowered until it just touches the insert (zero penetration),
    measured with vertical rays both from the femoral vertices down to the insert and from
    the insert's articular nodes up to the femur.

    Returns
    -------
    FemoralGeometry with the new ``origin_T`` (3,), mm.
    """
    xy = insert.dwell_points[:, :2].mean(axis=0) - femoral.lowest_point_F[:, :2].mean(axis=0)
    ins = insert.mesh
    z_start = ins.bounds[1, 2] - femoral.mesh.bounds[0, 2] + 1.0
    origin = np.array([xy[0], xy[1], z_start])
    fem_v = femoral.mesh.vertices + origin
    down = np.tile([0.0, 0.0, -1.0], (len(fem_v), 1))
    _, g1 = first_hits(ins, fem_v, down)
    nodes = insert.articular_nodes if insert.articular_nodes.size else np.arange(ins.n_vertices)
    moved = TriMesh(vertices=fem_v, faces=femoral.mesh.faces)
    up = np.tile([0.0, 0.0, 1.0], (len(nodes), 1))
    _, g2 = first_hits(moved, ins.vertices[nodes], up)
    gaps = np.concatenate([g1[np.isfinite(g1)], g2[np.isfinite(g2)]])
    if gaps.size == 0:
        raise ValueError("the femur does not lie over the insert: no vertical ray hits")
    origin[2] -= gaps.min()
    return replace(femoral, origin_T=origin)


def _geodesic_sphere(frequency: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit class-I geodesic sphere: each icosahedron face split into frequency^2 triangles."""
    from meshing.mesh_io import weld_vertices

    g = (1 + math.sqrt(5)) / 2
    v = np.array(
        [
            [-1, g, 0],
            [1, g, 0],
            [-1, -g, 0],
            [1, -g, 0],
            [0, -1, g],
            [0, 1, g],
            [0, -1, -g],
            [0, 1, -g],
            [g, 0, -1],
            [g, 0, 1],
            [-g, 0, -1],
            [-g, 0, 1],
        ],
        dtype=float,
    )
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    n = int(frequency)
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = ii + jj <= n
    ii, jj = ii[keep], jj[keep]
    local = -np.ones((n + 1, n + 1), dtype=np.int64)
    local[ii, jj] = np.arange(len(ii))
    # local triangles (i, j) -> (i+1, j) -> (i, j+1) and (i+1, j) -> (i+1, j+1) -> (i, j+1)
    ui, uj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = ui + uj <= n - 1
    t_up = np.column_stack(
        [local[ui[up], uj[up]], local[ui[up] + 1, uj[up]], local[ui[up], uj[up] + 1]]
    )
    dn = ui + uj <= n - 2
    t_dn = np.column_stack(
        [local[ui[dn] + 1, uj[dn]], local[ui[dn] + 1, uj[dn] + 1], local[ui[dn], uj[dn] + 1]]
    )
    t_loc = np.vstack([t_up, t_dn])
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    pts = (
        a[:, None]
        + (b - a)[:, None] * (ii / n)[None, :, None]
        + (c - a)[:, None] * (jj / n)[None, :, None]
    )
    npts = len(ii)
    faces = (t_loc[None] + (np.arange(20) * npts)[:, None, None]).reshape(-1, 3)
    pts = pts.reshape(-1, 3)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    pts, faces = weld_vertices(pts, faces, 1e-9)
    return pts, faces


def sphere_indenter(
    *, radius_mm: float, edge_length_mm: float, name: str = "sphere indenter"
) -> FemoralGeometry:
    """Closed sphere of radius ``radius_mm`` centred at the F origin (analytic contact tests).

    A class-I geodesic sphere (icosahedron faces subdivided ``ceil(1.2 R / edge)`` times and
    projected), so the edges are about ``edge_length_mm`` (within roughly -20 %/+10 %).

    Returns
    -------
    FemoralGeometry
        ``origin_T`` = (0, 0, 0) (use :func:`place_femur` or ``dataclasses.replace``);
        ``lowest_point_F`` = (0, 0, -R) in both rows.
    """
    if not (radius_mm > 0 and edge_length_mm > 0):
        raise ValueError("radius_mm and edge_length_mm must be positive")
    freq = max(1, int(math.ceil(1.2 * radius_mm / edge_length_mm)))
    pts, faces = _geodesic_sphere(freq)
    mesh = _oriented_outward(pts * radius_mm, faces)
    low = np.array([[0.0, 0.0, -radius_mm]] * 2)
    return FemoralGeometry(
        mesh=mesh,
        origin_T=np.zeros(3),
        lowest_point_F=low,
        name=name,
        design=dict(
            kind="sphere", radius_mm=float(radius_mm), edge_length_mm=float(edge_length_mm)
        ),
    )


def flat_slab(
    *,
    size_x_mm: float,
    size_y_mm: float,
    thickness_mm: float,
    edge_length_mm: float,
    name: str = "flat slab",
) -> InsertGeometry:
    """Rectangular slab [-sx/2, sx/2] x [-sy/2, sy/2] x [0, thickness] (analytic tests).

    Structured grid of ``ceil(size/edge)`` squares per side, each split into two triangles.
    Node ids: top grid row by row (x fastest), then the bottom grid, then the side-wall
    rings. ``articular_nodes`` = all top nodes; ``dwell_points`` = the top centre
    (0, 0, thickness) in both rows.
    """
    _require_positive(
        size_x_mm=size_x_mm,
        size_y_mm=size_y_mm,
        thickness_mm=thickness_mm,
        edge_length_mm=edge_length_mm,
    )
    nx = max(1, int(math.ceil(size_x_mm / edge_length_mm - 1e-9)))
    ny = max(1, int(math.ceil(size_y_mm / edge_length_mm - 1e-9)))
    x = np.linspace(-size_x_mm / 2, size_x_mm / 2, nx + 1)
    y = np.linspace(-size_y_mm / 2, size_y_mm / 2, ny + 1)
    xx, yy = np.meshgrid(x, y)  # (ny+1, nx+1), x fastest
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    ids = np.arange(len(pts)).reshape(ny + 1, nx + 1).T  # ids[ix, iy]
    tri = _grid_faces(nx + 1, ny + 1, ids)
    loop = _grid_loop(ids)
    mesh = _height_field_solid(
        pts, tri, loop, np.full(len(pts), float(thickness_mm)), float(edge_length_mm)
    )
    height = partial(constant_height, thickness_mm=float(thickness_mm))
    dwell = np.array([[0.0, 0.0, thickness_mm]] * 2)
    return InsertGeometry(
        mesh=mesh,
        articular_nodes=np.arange(len(pts)),
        dwell_points=dwell,
        name=name,
        top_height=height,
        design=dict(
            kind="slab",
            size_x_mm=float(size_x_mm),
            size_y_mm=float(size_y_mm),
            thickness_mm=float(thickness_mm),
            edge_length_mm=float(edge_length_mm),
        ),
    )

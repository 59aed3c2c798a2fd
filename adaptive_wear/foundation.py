"""Elastic-foundation ("bed of springs") contact between the femoral component and the insert.

Two pieces, both precomputed once per geometry:

``FemoralField``
    The femoral articular surface as a radius field r(x, theta) about the flexion axis, in
    the femoral frame F: the surface point at ML position x and sagittal angle theta is
    ``(x, 0, 0) + r * n_s(theta)`` with ``n_s(theta) = (0, -sin theta, -cos theta)`` (theta
    from -z towards -y, so theta = flexion angle of the contact). It is sampled once by
    casting rays from outside towards the axis (embree, meshing.raycast), so the first hit is
    the outer articular surface whether the femur is a closed solid, an open patch or several
    bodies. The signed function g(p) = rho(p) - r(x(p), theta(p)) is negative inside the
    femur; it and its gradient come from bilinear interpolation, fully vectorised. Free
    edges of the surface (the intercondylar notch, the sides, the ends of the sampled arc)
    are closed by a steep wall a few cells wide (``EDGE_WALL_SLOPE``), so a node's
    penetration falls continuously to zero as an edge passes over it instead of jumping.

``Foundation``
    The insert's articular nodes (positions, normals, tributary areas, layer thickness) and
    the pressure law (linear or logarithmic, Bei & Fregly 2004). ``evaluate`` takes a pose
    and returns penetrations, pressures and the resultant force and moment on the femur with
    their analytic derivatives with respect to a rigid motion of the femur.

The femoral component is the rigid body; the insert is the foundation. Penetration d_i is
measured along the insert normal n_i: the femoral surface crosses the line x_i - d n_i at
d = d_i (d_i > 0 in contact).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adaptive_wear import contact_kernel, wall_kernel
from meshing.surface import TriMesh

#: Fraction of the layer thickness beyond which the log law continues linearly, so the
#: force stays finite as d -> h.
LOG_LAW_LINEAR_FROM = 0.9

#: Field cells beyond a free edge of the femoral surface (the intercondylar notch, the
#: outer sides, the ends of the sampled arc) that are closed by a steep wall, so that the
#: gap stays continuous when an edge passes over an insert node. Without the wall the
#: penetration of a node under the edge dropped from its full value to "no contact" as the
#: projection left the surface: an 8 N jump of one node's force that made Newton cycle on
#: the worn demo (step 44 at 3.5 Mc, aab_nocp).
EDGE_LAYERS = 3
#: Fall of the wall's radius per mm beyond the edge: a wall at atan(1 / 2.5) = 22 deg to
#: the radial direction. The gap along a node's normal stays continuous while the normal
#: leans less than that back over the surface (an insert's dish leans its normals the
#: other way, away from the contact, at both the notch and the outer sides). The real
#: component's edge is rounded; its radius is not modelled (an assumption: the wall only
#: carries load within (depth / 2.5) of the edge, the edge contact of a sharp corner).
EDGE_WALL_SLOPE = 2.5
#: Safeguarded Newton iterations along the normal for nodes whose projection meets the
#: wall, and the step at which they stop (mm): the piecewise-bilinear wall needs more than
#: the two iterations that are exact on the smooth surface.
EDGE_ITERATIONS = 40
EDGE_GAP_TOLERANCE_MM = 1e-10
#: Depths (mm) tried along the normal to bracket the exit from the femur near a wall.
EDGE_BRACKET_MM = (0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2)
#: Rays per call when the femoral field is sampled (``FemoralField.from_mesh``): the ray
#: caster's temporaries grow with the rays of one call, the time per ray does not.
RAYS_PER_CAST = 32768


def dilatational_modulus(elastic_modulus_MPa: float, poisson_ratio: float) -> float:
    """K = E (1 - nu) / ((1 + nu) (1 - 2 nu)), MPa (the foundation's spring constant times h)."""
    e, nu = elastic_modulus_MPa, poisson_ratio
    return e * (1.0 - nu) / ((1.0 + nu) * (1.0 - 2.0 * nu))


def pressure_law(
    depth_mm: np.ndarray, thickness_mm: np.ndarray, modulus_MPa: float, law: str
) -> tuple[np.ndarray, np.ndarray]:
    """Pressure and its derivative for penetration ``depth_mm`` (negative means no contact).

    linear : p = K d / h
    log : p = -K ln(1 - d/h), continued linearly beyond d = 0.9 h (Bei & Fregly 2004)

    Returns (p, dp/dd) in MPa and MPa/mm, both zero where d <= 0.
    """
    d = np.maximum(depth_mm, 0.0)
    h = thickness_mm
    k = modulus_MPa
    if law == "linear":
        p = k * d / h
        dp = np.where(depth_mm > 0, k / h, 0.0)
        return p, dp
    if law == "log":
        s = d / h
        s0 = LOG_LAW_LINEAR_FROM
        inner = s < s0
        p_in = -k * np.log1p(-np.minimum(s, s0))
        dp_in = k / (h * (1.0 - np.minimum(s, s0)))
        p = np.where(inner, p_in, p_in + dp_in * (d - s0 * h))
        dp = np.where(depth_mm > 0, dp_in, 0.0)
        return p, dp
    raise ValueError(f"contact law must be 'linear' or 'log', got {law!r}")


def rotation_matrix(axis: int, angle_rad) -> np.ndarray:
    """Right-handed rotation about coordinate axis 0, 1 or 2; angle may be an array (..., )."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    a = np.asarray(angle_rad)
    r = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


@dataclass(frozen=True, eq=False)
class FemoralField:
    """Radius field r(x, theta) of the femoral articular surface, femoral frame, mm.

    x : (nx,) mm, theta : (nt,) rad, radius : (nx, nt) mm (NaN where no surface).
    """

    x: np.ndarray
    theta: np.ndarray
    radius: np.ndarray

    @classmethod
    def from_mesh(
        cls,
        mesh: TriMesh,
        *,
        spacing_mm: float = 0.25,
        theta_range_deg: tuple[float, float] = (-90.0, 180.0),
        rays_per_cast: int = RAYS_PER_CAST,
    ) -> FemoralField:
        """Sample the outer surface of ``mesh`` (femoral frame) by radial ray casting.

        spacing_mm : grid spacing along x and along the arc at the largest radius.
        rays_per_cast : rays per call of the ray caster. Each ray's hit does not depend on
            the others, so any value gives the same field; it bounds the caster's
            temporaries (about 0.25 kB a ray: 130 MB for the 537k rays of the 40k demo's
            field in one call).
        """
        if rays_per_cast < 1:
            raise ValueError(f"rays_per_cast must be at least 1, got {rays_per_cast}")
        from meshing.thickness import ray_intersector, release_ray_scene

        # the build's scene of this mesh when it left one (geometry.neutral_seating casts
        # on it), else a one-off; dropped after the cast either way, so that no scene lives
        # as long as the femoral mesh
        caster = ray_intersector(mesh, cache=False)
        release_ray_scene(mesh)
        v = mesh.vertices
        rho_far = float(np.sqrt(v[:, 1] ** 2 + v[:, 2] ** 2).max()) + 1.0
        x0, x1 = v[:, 0].min(), v[:, 0].max()
        nx = int(np.ceil((x1 - x0) / spacing_mm)) + 1
        xs = np.linspace(x0, x1, nx)
        t0, t1 = np.radians(theta_range_deg)
        nt = int(np.ceil((t1 - t0) * rho_far / spacing_mm)) + 1
        ts = np.linspace(t0, t1, nt)
        # ray k (row-major over the (nx, nt) grid) starts at x = xs[k // nt] outside the
        # femur and points at the flexion axis along -n_s(ts[k % nt])
        sin_t, cos_t = np.sin(ts), np.cos(ts)
        radius = np.full(nx * nt, np.nan)
        for start in range(0, nx * nt, rays_per_cast):
            k = np.arange(start, min(start + rays_per_cast, nx * nt))
            j = k % nt
            ns = np.column_stack([np.zeros(len(k)), -sin_t[j], -cos_t[j]])
            zero = np.zeros(len(k))
            origins = np.column_stack([xs[k // nt], zero, zero]) + rho_far * ns
            locations, index_ray, _ = caster.intersects_location(origins, -ns, multiple_hits=False)
            radius[start + index_ray] = np.einsum("ij,ij->i", locations, ns[index_ray])
        radius = radius.reshape(nx, nt)
        radius[radius <= 0] = np.nan
        return cls(x=xs, theta=ts, radius=radius)

    def __post_init__(self):
        padded, wall = _walled(self.radius, self.x, self.theta)
        object.__setattr__(self, "_flat", np.ascontiguousarray(padded.ravel()))
        # per cell (indexed by its first corner): True when any corner is a wall value
        cell = np.zeros_like(wall)
        cell[:-1, :-1] = wall[:-1, :-1] | wall[1:, :-1] | wall[:-1, 1:] | wall[1:, 1:]
        object.__setattr__(self, "_wall_cell", np.ascontiguousarray(cell.ravel()))

    def _cell(self, points: np.ndarray):
        """Cylindrical coordinates and bilinear cell data of points (k, 3)."""
        px, py, pz = points[:, 0], points[:, 1], points[:, 2]
        rho = np.hypot(py, pz)
        th = np.arctan2(-py, -pz)
        nx, nt = self.radius.shape
        fx = (px - self.x[0]) * ((nx - 1) / (self.x[-1] - self.x[0]))
        ft = (th - self.theta[0]) * ((nt - 1) / (self.theta[-1] - self.theta[0]))
        # the grid is padded by EDGE_LAYERS wall cells on every side;
        # NaN coordinates fall outside the grid: comparisons with NaN are False
        lay = EDGE_LAYERS
        inside = (fx >= -lay) & (fx < nx - 1 + lay) & (ft >= -lay) & (ft < nt - 1 + lay)
        fx = np.where(inside, fx, 0.0)
        ft = np.where(inside, ft, 0.0)
        # floor, not truncation, in the padding (the same for the surface's own cells)
        ix = np.floor(fx).astype(np.int64)
        it = np.floor(ft).astype(np.int64)
        row = nt + 2 * lay
        base = (ix + lay) * row + (it + lay)
        r00 = self._flat[base]
        r01 = self._flat[base + 1]
        r10 = self._flat[base + row]
        r11 = self._flat[base + row + 1]
        return rho, th, inside, fx - ix, ft - it, r00, r01, r10, r11, base

    def gap(self, points: np.ndarray) -> np.ndarray:
        """g = rho - r(x, theta) at femoral-frame points (k, 3), mm; NaN off the surface."""
        rho, _, inside, u, w, r00, r01, r10, r11, _ = self._cell(points)
        a = r00 + u * (r10 - r00)
        b = r01 + u * (r11 - r01)
        return np.where(inside, rho - (a + w * (b - a)), np.nan)

    def evaluate(self, points: np.ndarray, *, with_wall: bool = False):
        """g and grad g at femoral-frame points (k, 3); g < 0 inside the femur, NaN outside.

        g = rho - r(x, theta); grad g is returned in Cartesian F components, (k, 3).
        with_wall : also return (k,) bool, True where the point's cell touches an edge wall.
        """
        rho, th, inside, u, w, r00, r01, r10, r11, base = self._cell(points)
        a = r00 + u * (r10 - r00)
        b = r01 + u * (r11 - r01)
        g = np.where(inside, rho - (a + w * (b - a)), np.nan)
        dx = self.x[1] - self.x[0]
        dt = self.theta[1] - self.theta[0]
        drdx = ((r10 - r00) + w * ((r11 - r01) - (r10 - r00))) / dx
        coef_t = (b - a) / (dt * np.maximum(rho, 1e-9))
        st, ct = np.sin(th), np.cos(th)
        # grad g = e_rho - r_x e_x - (r_theta / rho) e_theta, with
        # e_rho = (0, -sin, -cos) and e_theta = (0, -cos, sin)
        grad = np.empty_like(points)
        grad[:, 0] = -drdx
        grad[:, 1] = coef_t * ct - st
        grad[:, 2] = -ct - coef_t * st
        if with_wall:
            return g, grad, inside & self._wall_cell[base]
        return g, grad


def _shifted(a: np.ndarray, axis: int, k: int) -> np.ndarray:
    """a moved by k = +-1 cells along axis (out[i] = a[i - k]), NaN where nothing moved in."""
    out = np.full_like(a, np.nan)
    if axis == 0:
        if k > 0:
            out[1:] = a[:-1]
        else:
            out[:-1] = a[1:]
    elif k > 0:
        out[:, 1:] = a[:, :-1]
    else:
        out[:, :-1] = a[:, 1:]
    return out


def _walled(radius: np.ndarray, x: np.ndarray, theta: np.ndarray):
    """The radius grid padded by EDGE_LAYERS cells, its free edges closed by a steep wall.

    radius : (nx, nt) mm, NaN where the rays missed the surface.
    Returns the padded radii (nx + 2 L, nt + 2 L), mm (NaN further than L cells from the
    surface), and a bool mask of the same shape marking the wall values. The surface's own
    values are untouched, so every cell with four surface corners interpolates as before.
    Each wall layer falls by EDGE_WALL_SLOPE times the cell size (dx along x, the arc
    r dtheta along theta) below its highest neighbour.
    """
    lay = EDGE_LAYERS
    nx, nt = radius.shape
    r = np.full((nx + 2 * lay, nt + 2 * lay), np.nan)
    r[lay : lay + nx, lay : lay + nt] = radius
    wall = np.zeros(r.shape, dtype=bool)
    dx = abs(float(x[1] - x[0])) if nx > 1 else 1.0
    dt = abs(float(theta[1] - theta[0])) if nt > 1 else 1.0
    for _ in range(lay):
        best = np.full(r.shape, -np.inf)
        for axis in (0, 1):
            for k in (1, -1):
                nb = _shifted(r, axis, k)
                step = dx if axis == 0 else dt * nb
                best = np.fmax(best, nb - EDGE_WALL_SLOPE * step)
        new = np.isnan(r) & np.isfinite(best)
        r[new] = np.maximum(best[new], 0.0)
        wall |= new
    return r, wall


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays (numpy.cross is slow for this shape)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


@dataclass(frozen=True, eq=False)
class NodeSet:
    """The foundation's node data gathered for a set of candidate nodes ``index`` (k,)."""

    index: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    thickness: np.ndarray


@dataclass(frozen=True)
class ContactState:
    """Contact at one pose over a NodeSet (k candidate nodes).

    depth : (k,) mm (negative out of contact), pressure : (k,) MPa, dp_dd : (k,) MPa/mm
    contact : (m,) positions within the set where pressure > 0
    jac : (m, 6) d(depth)/d(rigid motion of the femur: translation mm, rotation rad about
        the femoral origin), tibial frame, for the contact nodes only
    """

    depth: np.ndarray
    pressure: np.ndarray
    dp_dd: np.ndarray
    contact: np.ndarray
    jac: np.ndarray


class Foundation:
    """The insert's articular nodes and the pressure law.

    positions : (n, 3) mm, normals : (n, 3) unit outward, areas : (n,) mm^2,
    thickness : (n,) mm, all in the tibial frame, for the articular nodes only.
    """

    def __init__(
        self,
        *,
        positions: np.ndarray,
        normals: np.ndarray,
        areas: np.ndarray,
        thickness: np.ndarray,
        modulus_MPa: float,
        law: str,
        field: FemoralField,
    ):
        if law not in ("linear", "log"):
            raise ValueError(f"contact law must be 'linear' or 'log', got {law!r}")
        # contiguous: the compiled kernels (contact_kernel) read them row by row
        self.positions = np.ascontiguousarray(positions, dtype=float)
        self.normals = np.ascontiguousarray(normals, dtype=float)
        self.areas = np.ascontiguousarray(areas, dtype=float)
        self.thickness = np.ascontiguousarray(thickness, dtype=float)
        self.modulus = float(modulus_MPa)
        self.law = law
        self.field = field

    def nodes(self, index=None) -> NodeSet:
        """Gather the node data of ``index`` (default all nodes)."""
        if index is None:
            index = np.arange(len(self.positions))
        return NodeSet(
            index=index,
            positions=self.positions[index],
            normals=self.normals[index],
            areas=self.areas[index],
            thickness=self.thickness[index],
        )

    def penetration(self, rotation, origin, nodes: NodeSet | None = None, iterations=2):
        """Penetration of the femur posed by (rotation (3,3), origin (3,)) at ``nodes``.

        Returns depth (k,) mm (NaN off the field) and the femoral unit normal in T (k, 3).
        Newton iterations along the insert normal from d = 0; two are exact to second order
        in the surface curvature, far below the facet error of the meshes. Nodes whose
        field cell touches an edge wall then get the root search of ``_to_root``.

        With the compiled kernels (``contact_kernel.enabled()``) the same arithmetic runs
        in ``wall_kernel.penetration``, bit-identical to the numpy code below (the
        reference path: ``contact_kernel.reference_path()``, ``ADAPTIVE_WEAR_NUMBA=0``).
        """
        nodes = self.nodes() if nodes is None else nodes
        if iterations >= 1 and contact_kernel.enabled():
            return wall_kernel.penetration(
                self.field, rotation, origin, nodes.positions, nodes.normals, iterations=iterations
            )
        p = (nodes.positions - origin) @ rotation  # R^T (x - o) row-wise
        m = nodes.normals @ rotation
        d = np.zeros(len(p))
        walled = np.zeros(len(p), dtype=bool)
        for _ in range(iterations):
            g, grad, wall = self.field.evaluate(p - d[:, None] * m, with_wall=True)
            walled |= wall
            slope = (grad * m).sum(axis=1)
            # slope < 0 for a femoral surface facing the insert; guard grazing rays
            slope = np.where(slope < -0.2, slope, np.nan)
            d = d + g / slope
        if walled.any():
            # near an edge wall the gap along the normal has a kink: iterate to the root so
            # that the penetration is a continuous function of the pose
            w = np.flatnonzero(walled)
            d[w], grad[w] = self._to_root(p[w], m[w], d[w], grad[w])
        gnorm = np.sqrt((grad * grad).sum(axis=1))
        nu = (grad / gnorm[:, None]) @ rotation.T
        return d, nu

    def _to_root(self, p, m, d, grad):
        """Depth of the first exit of the line p - d m from the femur, for nodes inside it.

        p, m : (k, 3) femoral-frame node positions and normals; d, grad : the two plain
        Newton iterations' result. Safeguarded Newton in a bracket [0, hi] with g(0) < 0 <
        g(hi) (beyond the wall counts as outside), so that the slope guard of the plain
        iteration, which a shallow stretch of wall can trip, does not drop the node. Nodes
        outside the femur at d = 0 keep the plain result (negative: out of contact).
        """
        g0 = self.field.gap(p)
        inside = np.flatnonzero(g0 < 0)
        if len(inside) == 0:
            return d, grad
        pi, mi = p[inside], m[inside]
        trial = np.asarray(EDGE_BRACKET_MM)
        g_trial = self.field.gap(
            (pi[:, None, :] - trial[None, :, None] * mi[:, None, :]).reshape(-1, 3)
        )
        outside = ~(g_trial.reshape(len(inside), -1) < 0)  # NaN: beyond the wall, outside
        found = outside.any(axis=1)
        hi = np.where(found, trial[np.argmax(outside, axis=1)], np.nan)
        lo = np.zeros(len(inside))
        di = d[inside]
        di = np.where(np.isfinite(di) & (di > lo) & (di < hi), di, 0.5 * (lo + hi))
        for _ in range(EDGE_ITERATIONS):
            g, gr = self.field.evaluate(pi - di[:, None] * mi)
            g = np.where(np.isfinite(g), g, 1.0)
            lo = np.where(g < 0, di, lo)
            hi = np.where(g < 0, hi, di)
            slope = (gr * mi).sum(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                newton = di + g / slope
            ok = np.isfinite(newton) & (newton > lo) & (newton < hi)
            nxt = np.where(ok, newton, 0.5 * (lo + hi))
            done = np.abs(nxt - di) < EDGE_GAP_TOLERANCE_MM
            di = nxt
            if np.all(done | ~found):
                break
        g, gr = self.field.evaluate(pi - di[:, None] * mi)
        d = d.copy()
        grad = grad.copy()
        d[inside] = np.where(found, di, np.nan)
        grad[inside] = gr
        return d, grad

    def candidates(self, rotation, origin, margin_mm: float) -> np.ndarray:
        """Node positions whose signed gap (g at the node) is below ``margin_mm``."""
        if contact_kernel.enabled():
            return contact_kernel.band(self, rotation, origin, margin_mm)
        g = self.field.gap((self.positions - origin) @ rotation)
        return np.flatnonzero(g < margin_mm)

    def state(self, rotation, origin, nodes: NodeSet) -> ContactState:
        """Contact at a pose over the candidate ``nodes``."""
        d, nu = self.penetration(rotation, origin, nodes)
        d = np.where(np.isfinite(d), d, -1.0)
        pressure, dp = pressure_law(d, nodes.thickness, self.modulus, self.law)
        contact = np.flatnonzero(pressure > 0)
        nu = nu[contact]
        n = nodes.normals[contact]
        c = nodes.positions[contact] - d[contact, None] * n
        nu_n = (nu * n).sum(axis=1)
        nu_n = np.where(nu_n < -0.2, nu_n, -1.0)
        jac = np.empty((len(contact), 6))
        jac[:, :3] = nu
        jac[:, 3:] = cross(c - origin, nu)
        jac /= -nu_n[:, None]
        return ContactState(depth=d, pressure=pressure, dp_dd=dp, contact=contact, jac=jac)

"""Quasi-static knee-simulator control: one gait cycle of the rigid-body model.

At every time step the free degrees of freedom of the femoral pose are solved so that the
contact force of the elastic foundation balances the applied loads:

- displacement control (ISO 14243-3 style): flexion, AP and IE prescribed; the axial force
  acts at a point offset medially by ``load_offset_ml_mm``; SI and VV solved (ML too when
  free);
- force control (ISO 14243-1 style): flexion prescribed; axial force, AP force and IE
  torque applied; AP and IE restrained by soft-tissue springs (with an optional dead zone);
  AP, IE, SI and VV solved (ML too when free).

Newton's method with the analytic stiffness of the foundation (the derivative of every
node's penetration with respect to a rigid motion of the femur, the friction's with the
femur's turn since the previous step, and the turning of the pose coordinates' axes:
exact, so that force control converges quadratically too), started from the equilibrium
linearised at the previous step (in force control refined for the friction on a model
with the previous step's contact pressures held: ``CycleSolver._friction_start``), with a
step-length limit, a trust radius and a backtracking line search. A step that fails from
that start is restarted from the previous step's pose; if that fails too it is solved by
continuation: the step's prescribed inputs are subdivided between the previous step and
this one (2, 4, 8 sub-steps), and the step is then solved from the last sub-step's pose
(the first step, which has no converged predecessor, ramps its loads up instead). The
recovery only runs where the plain solve fails, so a step that converges directly gives
the same result as without it. The tolerance is never relaxed: a step that still fails
raises ``ConvergenceError`` with its ``step``, ``residual`` (relative to the load) and
``nodes_in_contact``.

Sign conventions are in docs/CONVENTIONS.md. Pose vectors inside this module are
``(flexion, vv, ie, ml, ap, si)`` in rad and mm; results report degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from adaptive_wear import contact_kernel, contact_model, friction_kernel, solver_kernel, step_kernel
from adaptive_wear import ligaments as _ligaments
from adaptive_wear.errors import ConvergenceError
from adaptive_wear.foundation import (
    Foundation,
    NodeSet,
    cross,
    rotation_matrix,
)

DOF_NAMES = ("flexion", "vv", "ie", "ml", "ap", "si")
FLEX, VV, IE, ML, AP, SI = range(6)
ROTATIONAL = (FLEX, VV, IE)

#: Largest change of a free coordinate in one Newton iteration (rad for rotations, mm).
STEP_LIMIT = np.array([np.radians(2.0), np.radians(1.0), np.radians(2.0), 0.5, 1.0, 0.25])
#: After a full Newton step the next one may be this many times as long (up to STEP_LIMIT);
#: after a shortened one (line search), the next is at most as long as the one taken. The
#: regularised friction saturates within a few hundredths of a mm of slip, so in force
#: control a step that overshot once tends to overshoot again at full length.
TRUST_GROWTH = 2.0
#: Share of the previous step's predictor miss (converged minus predicted free
#: coordinates) added to this step's linearised start (empirical: 0.5 needed fewer
#: evaluations on demo and demo_force than 0 or 1).
MISS_CARRIED = 0.5
#: During the Newton iterations of a step the contact band is searched again once the femur
#: may have moved this many margins over the insert since it was found (``_moved``); the
#: exact check of ``CycleSolver._complete`` guards convergence either way. With 1, most
#: Newton corrections in force control searched again; with 3 the iterates of demo,
#: demo_force and four library cases stayed bit-identical with 13-14 % fewer band searches
#: in force control (none fewer in displacement control; issue 15, docs/speed.md).
REBAND_MARGINS = 3.0
#: Relative equilibrium tolerance (forces over the applied load, moments over load x lever).
DEFAULT_TOLERANCE = 1e-7
#: Lever arm used to express moment residuals as forces, mm.
MOMENT_LEVER_MM = 20.0
#: Slip below this length per 1 % of the cycle fades friction out smoothly (a slip-rate
#: regularisation: per step it scales with the step's share of the cycle).
FRICTION_SLIP_REGULARISATION_MM = 0.01
#: Recovery of a step that fails from both warm starts: the step's prescribed inputs are
#: interpolated from the previous step in this many sub-steps (each a continuation start
#: for the next), then the step itself is solved from the last sub-step's pose.
SUBDIVISIONS = (2, 4, 8)
#: Load continuation of the first step (no converged previous step): fractions of its loads.
LOAD_FRACTIONS = (0.25, 0.5, 0.75)
#: Force control starts each step from the equilibrium of a model with the previous step's
#: contact pressures frozen and the friction exact (``CycleSolver._friction_start``): at
#: most this many Newton iterations on it, stopping once its residual is below
#: FRICTION_START_TOLERANCE of the load (it is a start, not the solution).
FRICTION_START_ITERATIONS = 8
FRICTION_START_TOLERANCE = 1e-4
#: When the axial load differs from the last solve's by more than this share, the model's
#: held pressures are scaled by the load ratio (heel strike, 3.7 times at step 1: 18 -> 5
#: evaluations there at the shipped mesh). Empirical: scaling at every step cost more
#: (demo_force at 10k nodes 428 against 414 evaluations), so do small changes not at all.
FRICTION_START_LOAD_CHANGE = 0.3
#: A recovery attempt gives up after this many iterations without a better residual (the
#: first attempt of a step always runs the full max_iterations, as before).
PATIENCE = 12
#: Force control starts each step (but the first) from the equilibrium of a model of the
#: contact at the linearised and friction start (``CycleSolver._contact_start``, one
#: contact evaluation on the last step's band, no band search): at most this many Newton
#: iterations on it, stopping once its residual is below CONTACT_START_TOLERANCE of the
#: load (a start, not the solution; 1e-4 and 1e-6 gave the same counts within 1 %).
CONTACT_START = True
CONTACT_START_ITERATIONS = 8
CONTACT_START_TOLERANCE = 1e-5


@dataclass(frozen=True)
class Restraint:
    """Soft-tissue springs between tibia and femur (force control).

    ap_stiffness_N_per_mm, ie_stiffness_Nmm_per_deg : spring rates (of the linear region)
    ap_dead_zone_mm, ie_dead_zone_deg : free play either side of neutral
    ap_toe_mm, ie_toe_deg : ligament-like toe region beyond the free play, over which the
        rate rises linearly from 0 to the full rate (force k x^2 / (2 toe) at a stretch x
        below the toe, k (x - toe / 2) beyond: the ligament form of Blankevoort et al.
        1991). 0: the spring engages at the edge of the free play (smoothed over +-2 %).
    """

    ap_stiffness_N_per_mm: float = 0.0
    ie_stiffness_Nmm_per_deg: float = 0.0
    ap_dead_zone_mm: float = 0.0
    ie_dead_zone_deg: float = 0.0
    ap_toe_mm: float = 0.0
    ie_toe_deg: float = 0.0

    def ap_stretch(self, ap_mm: float) -> tuple[float, float]:
        """Effective AP spring stretch (mm) and its derivative at the femoral AP ``ap_mm``."""
        return _spring(ap_mm, self.ap_dead_zone_mm, self.ap_toe_mm)

    def ie_stretch(self, ie_rad: float) -> tuple[float, float]:
        """Effective IE spring stretch (rad) and its derivative at ``ie_rad``."""
        # math.radians: np.radians's product x * (pi / 180), without the ufunc call
        return _spring(ie_rad, math.radians(self.ie_dead_zone_deg), math.radians(self.ie_toe_deg))

    def ie_angle(self, stretch_rad: float, *, near: float) -> float:
        """IE angle (rad) at which the spring has the stretch ``stretch_rad``."""
        dz, toe = np.radians(self.ie_dead_zone_deg), np.radians(self.ie_toe_deg)
        return _spring_inverse(stretch_rad, dz, toe, near=near)


@dataclass(frozen=True)
class SimulatorSetup:
    """Everything about the simulator except the profile and the geometry.

    control : "displacement" or "force"
    friction : Coulomb coefficient
    load_offset_ml_mm : medial offset of the axial load line from the femoral origin
    medial_sign : +1 when +x of the tibial frame is medial, else -1
    free : extra free coordinates, e.g. ("ml",); ``fixed`` removes defaults (e.g. ("vv",))
    bearing : "fixed" or "rotating". A rotating platform turns on its tray about the tibial
        axis against backside friction (stick-slip, see :meth:`CycleSolver.run`): the
        insert stays stuck to the tray while the articular IE torque is at most the backside
        friction torque ``backside_friction * axial force * backside_radius_mm`` and slips
        otherwise, so that the articular torque equals the friction torque. ``ie`` in the
        results is the femur-insert (top) rotation; ``CycleResult.backside_deg`` the
        insert-tray (bottom) rotation. Only the top interface wears (backside wear is not
        modelled).
    backside_friction : insert-tray friction coefficient (rotating bearing; 0 = free rotation
        as before, ``np.inf`` = stuck = a fixed bearing)
    backside_radius_mm : effective radius of the backside friction torque, mm (the mean
        distance of the tray contact from the rotation axis under uniform pressure)
    """

    control: str = "displacement"
    friction: float = 0.04
    load_offset_ml_mm: float = 0.0
    medial_sign: int = 1
    free: tuple[str, ...] = ()
    fixed: tuple[str, ...] = ()
    bearing: str = "fixed"
    backside_friction: float = 0.0
    backside_radius_mm: float = 0.0
    restraint: Restraint = field(default_factory=Restraint)
    #: virtual ligaments (force control; :mod:`adaptive_wear.ligaments`): their generalised
    #: forces on AP and IE are added to the applied loads, as a simulator's AP and IE
    #: actuators apply them (None: none; the restraint springs then act alone)
    ligaments: _ligaments.Bundles | None = None
    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = 60

    def free_dofs(self) -> tuple[int, ...]:
        if self.control == "displacement":
            base = {VV, SI}
            if self.bearing == "rotating":
                base.add(IE)
        elif self.control == "force":
            base = {VV, IE, AP, SI}
        else:
            raise ValueError(f"control must be 'displacement' or 'force', got {self.control!r}")
        base |= {DOF_NAMES.index(n) for n in self.free}
        base -= {DOF_NAMES.index(n) for n in self.fixed}
        return tuple(sorted(base))


@dataclass(frozen=True)
class StepInputs:
    """Per-step simulator inputs, resampled to the steps of one cycle.

    flexion_deg, axial_force_N : (n,)
    ap_mm, ie_deg : (n,) prescribed tibial AP and IE (displacement control)
    ap_force_N, ie_torque_Nm : (n,) applied to the tibia (force control)
    axis_ml_mm, axis_ap_mm : (n,) translation of the femoral origin (tibial frame) that the
        prescribed IE adds when the tibia turns about an axis away from the femoral origin
        (displacement control; :func:`tibial_axis_offsets`); None: the axis through it
    """

    time_pct: np.ndarray
    flexion_deg: np.ndarray
    axial_force_N: np.ndarray
    ap_mm: np.ndarray | None = None
    ie_deg: np.ndarray | None = None
    ap_force_N: np.ndarray | None = None
    ie_torque_Nm: np.ndarray | None = None
    axis_ml_mm: np.ndarray | None = None
    axis_ap_mm: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        return len(self.time_pct)


@dataclass(frozen=True, eq=False)
class TouchedSlides:
    """Sliding increments of some articular nodes of a cycle; the other nodes' are zeros.

    nodes : (t,) int64, sorted distinct articular node indices
    values_mm : (n, t, 2) mm, the increments of those nodes (as ``CycleResult.slides_mm``)
    n_nodes : k, the articular node count of the dense (n, k, 2) form
    """

    nodes: np.ndarray
    values_mm: np.ndarray
    n_nodes: int

    def dense(self) -> np.ndarray:
        """(n, k, 2) mm, zeros outside ``nodes`` (a new array)."""
        out = np.zeros((self.values_mm.shape[0], self.n_nodes, 2))
        out[:, self.nodes] = self.values_mm
        return out


class _SlidesField:
    """The ``slides_mm`` field of :class:`CycleResult`: given either dense, (n, k, 2), or as
    :class:`TouchedSlides` (what the solver gives: at 40k nodes the dense form is 68 MB, all
    but the touched fifth of it zeros), and read dense in both cases (built on each read
    from a TouchedSlides: the package's own consumers read ``touched_slides`` instead)."""

    def __get__(self, obj, objtype=None):
        if obj is None:
            # dataclasses ask the class for a default: none, the field is required
            raise AttributeError("slides_mm")
        stored = obj.__dict__["_slides"]
        return stored.dense() if isinstance(stored, TouchedSlides) else stored

    def __set__(self, obj, value):
        # the frozen dataclass's __init__ sets its fields with object.__setattr__, which
        # calls this; a later plain assignment still raises FrozenInstanceError
        obj.__dict__["_slides"] = value


@dataclass(frozen=True, eq=False)
class CycleResult:
    """One gait cycle. Per step arrays have n rows; per node arrays cover the articular nodes.

    pose : (n, 6) flexion, vv, ie (deg), ml, ap, si (mm) of the femur relative to the tibia
    contact_force_N : (n, 3) on the femur, tibial frame; contact_moment_Nmm (n, 3) about the
        femoral origin
    medial_force_N, lateral_force_N, medial_area_mm2, lateral_area_mm2, peak_pressure_MPa,
    residual, iterations : (n,)
    pressure_MPa : (n, k) at each step and articular node
    slides_mm : (n, k, 2) sliding increment of the femur over the node from step j to j + 1,
        in the node's (e_ml, e_ap) tangent basis (zero at nodes never in contact). Stored
        for the touched nodes only when the solver made it: reading it builds the dense
        array; ``touched_slides`` gives the stored columns
    backside_deg : (n,) rotating platform only (else None): insert-tray (bottom) rotation, deg,
        in the sense of ``ie`` (the tray's IE relative to the femur is ``ie + backside_deg``);
        NaN where the tray angle is undetermined (force control, slipping, no IE spring)
    backside_slip : (n,) bool, the insert slips on the tray at that step (rotating only)
    backside_limit_Nmm : (n,) backside friction torque mu_b * axial force * radius, N.mm
    backside_drift_deg : bottom rotation at the last step minus the one the cycle started
        from (0 for a periodic stick-slip cycle)
    """

    time_pct: np.ndarray
    pose: np.ndarray
    axial_force_N: np.ndarray
    contact_force_N: np.ndarray
    contact_moment_Nmm: np.ndarray
    medial_force_N: np.ndarray
    lateral_force_N: np.ndarray
    medial_area_mm2: np.ndarray
    lateral_area_mm2: np.ndarray
    peak_pressure_MPa: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    pressure_MPa: np.ndarray
    slides_mm: np.ndarray = _SlidesField()
    backside_deg: np.ndarray | None = None
    backside_slip: np.ndarray | None = None
    backside_limit_Nmm: np.ndarray | None = None
    backside_drift_deg: float = 0.0

    @property
    def touched_slides(self) -> TouchedSlides:
        """The sliding increments as stored: the touched nodes' columns from the solver, every
        node's when the result was given a dense ``slides_mm`` (no copy either way)."""
        stored = self.__dict__["_slides"]
        if isinstance(stored, TouchedSlides):
            return stored
        dense = np.asarray(stored)
        return TouchedSlides(
            nodes=np.arange(dense.shape[1], dtype=np.int64), values_mm=dense, n_nodes=dense.shape[1]
        )

    def step_table(self) -> dict[str, np.ndarray]:
        """Columns of ``cycle_NNN.csv``."""
        pose = self.pose
        return {
            "step": np.arange(len(self.time_pct)),
            "time_pct": self.time_pct,
            "flexion_deg": pose[:, FLEX],
            "vv_deg": pose[:, VV],
            "ie_deg": pose[:, IE],
            "ml_mm": pose[:, ML],
            "ap_mm": pose[:, AP],
            "si_mm": pose[:, SI],
            "axial_force_N": self.axial_force_N,
            "contact_force_x_N": self.contact_force_N[:, 0],
            "contact_force_y_N": self.contact_force_N[:, 1],
            "contact_force_z_N": self.contact_force_N[:, 2],
            "contact_moment_x_Nmm": self.contact_moment_Nmm[:, 0],
            "contact_moment_y_Nmm": self.contact_moment_Nmm[:, 1],
            "contact_moment_z_Nmm": self.contact_moment_Nmm[:, 2],
            "medial_force_N": self.medial_force_N,
            "lateral_force_N": self.lateral_force_N,
            "medial_area_mm2": self.medial_area_mm2,
            "lateral_area_mm2": self.lateral_area_mm2,
            "peak_pressure_MPa": self.peak_pressure_MPa,
            "equilibrium_residual": self.residual,
            "iterations": self.iterations,
            **self._backside_columns(),
        }

    def _backside_columns(self) -> dict[str, np.ndarray]:
        """Top and bottom rotation of a rotating platform (nothing for a fixed bearing)."""
        if self.backside_deg is None:
            return {}
        top = self.pose[:, IE]
        return {
            "ie_femur_insert_deg": top,
            "ie_insert_tray_deg": self.backside_deg,
            "ie_femur_tray_deg": top + self.backside_deg,
            "backside_slip": self.backside_slip.astype(int),
            "backside_torque_limit_Nm": self.backside_limit_Nmm / 1000.0,
        }

    def interface_rotations(self) -> dict[str, float] | None:
        """IE ranges of a rotating platform: top (femur-insert) and bottom (insert-tray), deg."""
        if self.backside_deg is None:
            return None
        top = self.pose[:, IE]
        bottom = self.backside_deg
        ok = np.isfinite(bottom)
        return {
            "top_range_deg": float(np.ptp(top)),
            "bottom_range_deg": float(np.ptp(bottom[ok])) if ok.any() else float("nan"),
            "slip_fraction": float(np.mean(self.backside_slip)),
            "drift_deg": float(self.backside_drift_deg),
        }


def pose_transform(q: np.ndarray, origin_T: np.ndarray, medial_sign: int):
    """Rotation (3, 3) and femoral origin (3,) in T for internal pose q (rad, mm)."""
    # rotation_matrix(2, ms ie) @ rotation_matrix(1, vv) @ rotation_matrix(0, flex), the
    # factors written out from math.cos/sin (numpy's per-call cost of building them was
    # 30 us, several hundred times a cycle; the same entries, the same products)
    flex, vv, ie = float(q[FLEX]), float(q[VV]), medial_sign * float(q[IE])
    cz, sz = math.cos(ie), math.sin(ie)
    cy, sy = math.cos(vv), math.sin(vv)
    cx, sx = math.cos(flex), math.sin(flex)
    # Rz Ry written out: each of its entries is one product or a plain value, so it is
    # numpy's rz @ ry exactly (up to the sign of zeros); the product with Rx stays numpy's
    # (its two-term sums round as BLAS rounds them, which the compiled kernels do not)
    # (from flat tuples: half the cost of nested lists)
    zy = np.array((cz * cy, -sz, cz * sy, sz * cy, cz, sz * sy, -sy, 0.0, cy)).reshape(3, 3)
    rx = np.array((1.0, 0.0, 0.0, 0.0, cx, -sx, 0.0, sx, cx)).reshape(3, 3)
    return zy @ rx, origin_T + q[3:]  # q[3:] = q[[ML, AP, SI]], a view


def _motion_basis(q: np.ndarray, medial_sign: int) -> np.ndarray:
    """(6, 6): column j is the rigid motion (du, dw) of the femur per unit change of q_j."""
    rz = rotation_matrix(2, medial_sign * q[IE])
    ry = rotation_matrix(1, q[VV])
    b = np.zeros((6, 6))
    b[3:, FLEX] = rz @ ry @ np.array([1.0, 0.0, 0.0])
    b[3:, VV] = rz @ np.array([0.0, 1.0, 0.0])
    b[3:, IE] = [0.0, 0.0, float(medial_sign)]
    b[0, ML] = b[1, AP] = b[2, SI] = 1.0
    return b


def _basis_curvature(q: np.ndarray, medial_sign: int, gen: np.ndarray) -> np.ndarray:
    """(6, 6) d(B(q)^T gen)/dq at a fixed generalised load ``gen`` (6,) (N, N mm).

    The pose coordinates' loads are B(q)^T gen, and the rotational columns of the motion
    basis B turn with the pose (the flexion axis with VV and IE, the VV axis with IE), so
    the Jacobian has this term besides B^T (d gen / d motion) B. Without it Newton
    converged linearly in force control (IE and VV free): the missing entry
    d(b_vv . M)/d(ie) is a few tenths of a per cent of the VV-IE coupling, but the soft
    IE direction is the Schur complement of the stiff VV one, so that error is a
    contraction factor of about 1e-2 per iteration. Nonzero entries: (flexion, vv),
    (flexion, ie), (vv, ie); the moment ``gen[3:]`` is about the femoral origin.
    """
    return _add_basis_curvature(np.zeros((6, 6)), q, medial_sign, gen)


def _add_basis_curvature(k: np.ndarray, q, medial_sign: int, gen) -> np.ndarray:
    """``k`` (6, 6) += :func:`_basis_curvature` (its three entries only, in place)."""
    a = medial_sign * float(q[IE])
    ci, si = math.cos(a), math.sin(a)
    cv, sv = math.cos(float(q[VV])), math.sin(float(q[VV]))
    m0, m1, m2 = float(gen[3]), float(gen[4]), float(gen[5])
    # b_flex = Rz(a) Ry(vv) e_x = (ci cv, si cv, -sv); b_vv = Rz(a) e_y = (-si, ci, 0)
    k[FLEX, VV] += -ci * sv * m0 - si * sv * m1 - cv * m2
    k[FLEX, IE] += medial_sign * cv * (-si * m0 + ci * m1)
    k[VV, IE] += -medial_sign * (ci * m0 + si * m1)
    return k


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the matrix of the cross product v x ."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _friction_stiffness(coef, unit_slip, normals, lever, lever_prev=None, turn=None):
    """(6, 6) derivative of the friction forces and moments with respect to a rigid motion.

    Node i carries coef_i * s_i with s_i = v_i / sqrt(|v_i|^2 + eps^2) and v_i the tangential
    slip v_i = P_i (x_i - A r_i - o0) of the femoral material point now at x_i since the
    previous step (r_i = x_i - o the lever, A = R0 R^T the turn from this pose back to the
    previous one, ``turn``). A rigid motion (du, dw) moves it by dv_i = P_i A (du + dw x r_i),
    P_i the tangent projector, so ds_i = D_i A (du - [r_i]x dw) / size_i with
    D_i = I - n_i n_i^T - u_i u_i^T (u_i = v_i / size_i), ``coef`` already holding the
    1/size_i factor. With A [r]x = [A r]x A this is
    K = sum_i coef_i [D_i; [r_i]x D_i] [I, -[r'_i]x] diag(A, A), r'_i = A r_i
    (``lever_prev``); the blocks are sums of weighted outer products (expanding [r]x D,
    D [r']x and [r]x D [r']x), which keeps the work at a few (m, 3) products.
    ``turn`` None: A = I (r' = r). The compiled kernel (``contact_kernel._contact``)
    accumulates the same K node by node, with the turn.
    """
    n, u, r = normals, unit_slip, lever
    rp = r if lever_prev is None else lever_prev
    rn = cross(r, n)
    ru = cross(r, u)
    rpn = cross(rp, n)
    rpu = cross(rp, u)

    def outer(a, b):
        return (a * coef[:, None]).T @ b

    total = coef.sum()
    cr = coef @ r
    crp = coef @ rp
    k = np.empty((6, 6))
    k[:3, :3] = total * np.eye(3) - outer(n, n) - outer(u, u)
    k[:3, 3:] = -(_skew(crp) + outer(n, rpn) + outer(u, rpu))
    k[3:, :3] = _skew(cr) - outer(rn, n) - outer(ru, u)
    # [r]x [r']x = r' r^T - (r . r') I
    k[3:, 3:] = -(outer(rp, r) - (coef @ (r * rp).sum(axis=1)) * np.eye(3))
    k[3:, 3:] -= outer(rn, rpn) + outer(ru, rpu)
    if turn is not None:
        k[:, :3] = k[:, :3] @ turn
        k[:, 3:] = k[:, 3:] @ turn
    return k


def _friction_slips(x, n, org, rot, prev, eps_mm):
    """Tangential slips (m, 3) mm of the femoral points now at x (m, 3) since the previous
    pose ``prev`` = (R0, o0), their regularised sizes (m,), levers x - o (m, 3), the
    previous-step levers A (x - o) (m, 3) and the turn A = R0 R^T (3, 3)."""
    rot0, org0 = prev
    turn = rot0 @ rot.T
    lever = x - org
    lever_prev = lever @ turn.T
    slip = x - (lever_prev + org0)
    slip -= (slip * n).sum(axis=1)[:, None] * n
    size = np.sqrt((slip * slip).sum(axis=1) + eps_mm**2)
    return slip, size, lever, lever_prev, turn


def _step_pct(inputs: StepInputs, step: int) -> float:
    """Share of the cycle, in %, from the previous step to ``step`` (periodic)."""
    t = inputs.time_pct
    dt = t[step] - t[step - 1] if step > 0 else t[0] - t[-1] + 100.0
    return float(dt) if dt > 0 else 100.0 / len(t)


#: A stick-slip cycle is periodic when its bottom rotation ends within this of its start, rad.
BACKSIDE_PERIODIC_RAD = 1e-6

#: Half-width of the quadratic blend at the edges of a restraint dead zone, as a fraction of
#: the dead zone: the spring engages over +-2 % instead of with a kink, so Newton's stiffness
#: is continuous (the force differs from the kinked spring only inside the blend).
DEAD_ZONE_BLEND = 0.02


def _slack_and_toe(width: float, toe: float) -> tuple[float, float]:
    """A dead zone without a toe is the ligament spring with a toe of +-DEAD_ZONE_BLEND."""
    if toe > 0:
        return width, toe
    blend = DEAD_ZONE_BLEND * width
    return width - blend, 2.0 * blend


def _spring(value: float, width: float, toe: float) -> tuple[float, float]:
    """Stretch of a symmetric ligament-like spring and its derivative.

    No stretch within the free play ``width``; beyond it x^2 / (2 toe) over the toe region
    and x - toe / 2 after it (x: the distance beyond the free play). With toe = 0 the
    spring engages at the edge of the free play, the kink smoothed over
    +-DEAD_ZONE_BLEND of it (a linear spring without free play). One implementation for
    both paths: ``solver_kernel._spring`` (compiled, or plain Python without numba), whose
    toe-then-linear law the virtual ligaments share (``solver_kernel._toe_linear``).
    """
    return solver_kernel._spring(float(value), float(width), float(toe))


def _spring_inverse(stretch: float, width: float, toe: float, *, near: float) -> float:
    """The value whose :func:`_spring` stretch is ``stretch`` (``near`` clipped into the free
    play when the stretch is zero, where every value inside it has that stretch)."""
    slack, toe = _slack_and_toe(width, toe)
    if stretch == 0:
        return float(np.clip(near, -slack, slack))
    a = abs(stretch)
    x = a + 0.5 * toe if a >= 0.5 * toe else np.sqrt(2.0 * toe * a)
    return float(np.sign(stretch) * (slack + x))


#: Pose coordinates a simulator's virtual soft tissue drives: its AP and IE actuators apply
#: the ligaments' generalised forces there; VV, SI (and a free ML) stay passive, so the
#: ligaments neither compress the joint nor hold VV (docs/simulator.md). These are the rows
#: :func:`_add_ligament_loads` fills.
LIGAMENT_ACTUATED = (IE, AP)


def _add_ligament_loads(g: np.ndarray, k: np.ndarray, q, setup) -> None:
    """``g`` (6,), ``k`` (6, 6) += the virtual ligaments' generalised forces on the actuated
    coordinates and their exact stiffness (rows of B^T K B), in place.

    The AP and IE columns of the motion basis B are constant (a translation along y, a
    rotation about z), so their rows of B^T (F, M) are F_y and medial_sign M_z, those of
    B^T K B are K[1] B and medial_sign K[5] B, and the turning basis adds nothing to them."""
    # the bundles' tibial points are relative to the femoral origin at neutral (origin_T)
    ms = setup.medial_sign
    rot, org = pose_transform(q, np.zeros(3), ms)
    gen, kw = _ligaments.loads(setup.ligaments, rotation=rot, origin_mm=org)
    b = _motion_basis(q, ms)
    g[AP] += gen[1]
    g[IE] += ms * gen[5]
    k[AP] += kw[1] @ b
    k[IE] += ms * (kw[5] @ b)


def _prescribed_pose(inputs: StepInputs, step: int) -> np.ndarray:
    q = np.zeros(6)
    q[FLEX] = np.radians(inputs.flexion_deg[step])
    if inputs.ap_mm is not None:
        q[AP] = -inputs.ap_mm[step]  # tibial AP -> femoral AP
    if inputs.ie_deg is not None:
        q[IE] = np.radians(inputs.ie_deg[step])
    if inputs.axis_ml_mm is not None:
        q[ML] += inputs.axis_ml_mm[step]
        q[AP] += inputs.axis_ap_mm[step]
    return q


def tibial_axis_offsets(
    ie_deg: np.ndarray, *, axis_medial_mm: float, axis_anterior_mm: float, medial_sign: int
) -> tuple[np.ndarray, np.ndarray]:
    """(ML, AP) translation of the femoral origin, mm, when the tibia turns by ``ie_deg``
    (n,) about a vertical axis fixed in the tibia, ``axis_medial_mm`` medial and
    ``axis_anterior_mm`` anterior of the femoral origin at neutral.

    The femur turns by psi = medial_sign * ie about +z through the axis point c, so its
    origin o moves by (Rz(psi) - I)(o - c); the AP displacement is applied in the tibial
    frame on top of that (the femoral point above the axis moves by the AP displacement
    alone).
    """
    psi = medial_sign * np.radians(np.asarray(ie_deg, float))
    dx, dy = medial_sign * axis_medial_mm, axis_anterior_mm  # c - o in T
    c, s = np.cos(psi), np.sin(psi)
    return -(c - 1.0) * dx + s * dy, -s * dx - (c - 1.0) * dy


_INPUT_COLUMNS = (
    "flexion_deg",
    "axial_force_N",
    "ap_mm",
    "ie_deg",
    "ap_force_N",
    "ie_torque_Nm",
    "axis_ml_mm",
    "axis_ap_mm",
)
_LOAD_COLUMNS = ("axial_force_N", "ap_force_N", "ie_torque_Nm")


def _sub_steps(inputs: StepInputs, step: int, parts: int) -> StepInputs:
    """Inputs of ``parts`` sub-steps from step - 1 to ``step`` (row 0 = step - 1, periodic).

    Every column is interpolated linearly, time included, so a sub-step's friction
    regularisation scales with its share of the cycle.
    """
    before = step - 1 if step > 0 else inputs.n_steps - 1
    t0 = inputs.time_pct[before] - (100.0 if step == 0 else 0.0)
    s = np.linspace(0.0, 1.0, parts + 1)
    cols = {}
    for name in _INPUT_COLUMNS:
        col = getattr(inputs, name)
        if col is not None:
            cols[name] = col[before] + s * (col[step] - col[before])
    return StepInputs(time_pct=t0 + s * (inputs.time_pct[step] - t0), **cols)


def _scaled_loads(inputs: StepInputs, step: int, fraction: float) -> StepInputs:
    """The inputs with the loads of ``step`` scaled by ``fraction`` (continuation in load)."""
    cols = {}
    for name in _LOAD_COLUMNS:
        col = getattr(inputs, name)
        if col is not None:
            col = np.array(col, dtype=float)
            col[step] *= fraction
            cols[name] = col
    return replace(inputs, **cols)


def _newton_direction(h: np.ndarray, res: np.ndarray) -> np.ndarray:
    """Newton step -h^-1 res (least squares when h is singular); NaN when h is not finite."""
    if not np.isfinite(h).all():
        return np.full(len(res), np.nan)
    try:
        return np.linalg.solve(h, -res)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(h, -res, rcond=None)[0]


class _KernelState:
    """The ``ContactState`` of a compiled evaluation (no ``jac``): ``contact`` is formed
    when first read (the solver reads only ``pressure``; a flatnonzero per evaluation
    cost several microseconds)."""

    __slots__ = ("depth", "pressure", "dp_dd", "_contact")
    jac = None

    def __init__(self, depth: np.ndarray, pressure: np.ndarray, dp_dd: np.ndarray):
        self.depth = depth
        self.pressure = pressure
        self.dp_dd = dp_dd
        self._contact = None

    @property
    def contact(self) -> np.ndarray:
        if self._contact is None:
            self._contact = np.flatnonzero(self.pressure > 0)
        return self._contact


def _after_recovery(first: ConvergenceError, how: str) -> ConvergenceError:
    """The first attempt's error, its message saying which recovery also failed."""
    return ConvergenceError(
        f"{first.message} (also from the previous pose {how})",
        step=first.step,
        residual=first.residual,
        nodes_in_contact=first.nodes_in_contact,
    )


class CycleSolver:
    """Solves the quasi-static equilibrium of every step of a cycle."""

    def __init__(
        self,
        foundation: Foundation,
        *,
        origin_T: np.ndarray,
        setup: SimulatorSetup,
        compartment_x_mm: float = 0.0,
        candidate_margin_mm: float = 0.1,
    ):
        self.foundation = foundation
        self.origin_T = np.asarray(origin_T, float)
        self.setup = setup
        # a rotating platform switches per step between stuck (the insert turns with the
        # tray: in displacement control its IE is prescribed) and slipping (IE free against
        # the backside friction torque); see run
        self._slip_free = np.array(setup.free_dofs())
        held = setup.bearing == "rotating" and setup.control == "displacement"
        held = held and "ie" not in setup.free
        self._stick_free = np.array([d for d in self._slip_free if not (held and d == IE)], int)
        self._tray_offset = 0.0  # bottom rotation while stuck, rad (force control springs)
        self._slip_torque = None  # applied generalised IE torque while slipping, N.mm
        self._stuck_cache = None  # (beta, inputs, stuck inputs): see _stuck_inputs
        self._applied_cache = None  # (setup, tray offset, slip torque, parameters)
        self._step_cache = None  # (inputs, step, slipping, _step_constants)
        self._loads_cache = {}  # (id(inputs), slipping) -> (inputs, (n, 3) table): _loads_row
        self._prescribed_cache = {}  # id(inputs) -> (inputs, {step: pose}): _prescribed_row
        self._applied_scratch = (np.empty(6), np.empty((6, 6)))  # of _evaluate
        # _evaluate's pose, origin and motion basis (read within the call only) and its
        # per-step constants: (inputs, step, setup, tray offset, slip torque, constants)
        self._pose_scratch = (np.empty((3, 3)), np.empty(3), np.empty((6, 6)))
        self._evaluation_cache = None
        self.free = self._slip_free if setup.bearing == "rotating" else self._stick_free
        self.margin = candidate_margin_mm
        # moment residuals are expressed as forces at a lever of MOMENT_LEVER_MM
        self._set_free(self.free)
        self._candidates_pose = None
        self._converged = None  # the last step solve_step returned (see _tangent_guess)
        self._tangent_miss = None
        self._last_band = None
        self.contact_start_evaluations = 0  # contact evaluations made by _contact_start
        # every contact evaluation of this solver: _evaluate's, the compiled step loop's
        # (step_kernel counts its own) and the contact starts' (benchmarks read it: an
        # instrumented _evaluate would switch the compiled loop off)
        self.evaluations = 0
        self._loop_state = None  # the compiled loop's integer state of its last call
        self._lever_mm = float(
            np.linalg.norm(foundation.positions - self.origin_T, axis=1).max(initial=0.0)
        )
        n = foundation.normals
        ex = np.array([1.0, 0.0, 0.0])
        e_ml = ex - (n @ ex)[:, None] * n
        e_ml /= np.linalg.norm(e_ml, axis=1)[:, None]
        self.e_ml = e_ml
        self.e_ap = np.cross(n, e_ml)
        side = setup.medial_sign * (foundation.positions[:, 0] - compartment_x_mm)
        self.medial = side > 0

    def _set_free(self, free) -> None:
        self.free = np.asarray(free, dtype=int)
        self._free_i64 = self.free.astype(np.int64)
        # moment residuals are expressed as forces at a lever of MOMENT_LEVER_MM
        self._residual_scale = np.where(np.isin(self.free, ROTATIONAL), 1.0 / MOMENT_LEVER_MM, 1.0)

    def _stick(self, beta: float) -> None:
        """Rotating platform stuck to its tray at bottom rotation ``beta`` (rad)."""
        self._set_free(self._stick_free)
        self._tray_offset = float(beta)
        self._slip_torque = None

    def _slip(self, torque_Nmm: float) -> None:
        """Rotating platform slipping: the backside applies ``torque_Nmm`` on the IE coordinate."""
        self._set_free(self._slip_free)
        self._slip_torque = float(torque_Nmm)

    # ---- one evaluation -------------------------------------------------------------
    def _evaluate(self, q, prev, nodes: NodeSet, inputs: StepInputs, step: int):
        """Generalised residual G (6,), stiffness dG/dq (6, 6) and the contact state.

        prev : (rotation, origin) of the femur at the previous step. Friction is implicit:
        its direction is the femur's slip over each node from the previous pose to q,
        regularised below ``FRICTION_SLIP_REGULARISATION_MM`` so that it is smooth (a slip
        that small carries proportionally less than full friction), and its derivative
        with respect to the pose is part of the stiffness.
        """
        self.evaluations += 1
        mu = self.setup.friction
        if contact_kernel.enabled():
            # the same sums node by node in compiled loops (contact_kernel); the pose, its
            # motion basis, the projection, the basis curvature and the applied loads in
            # compiled calls too (solver_kernel): numpy's per-call cost dominated them
            s = self.setup
            rot, org, b = self._pose_scratch
            contact_kernel._pose(q, self.origin_T, float(s.medial_sign), rot, org, b)
            eps, w, ap_force, ie_torque, par = self._evaluation_constants(inputs, step)
            p, dp, d, gen, kc = contact_kernel.loads(
                self.foundation, rot, org, nodes, prev, mu, eps
            )
            g_q, k_q = np.empty(6), np.empty((6, 6))
            ag, ak = self._applied_scratch  # the applied loads, added into g_q and k_q
            if s.ligaments is not None and s.control == "force":
                solver_kernel._applied(q, par, w, ap_force, ie_torque, ag, ak)
                _add_ligament_loads(ag, ak, q, s)
                solver_kernel._finish(b, gen, kc, q, par[0], ag, ak, g_q, k_q)
            else:
                solver_kernel._finish_applied(
                    b, gen, kc, q, par, w, ap_force, ie_torque, ag, ak, g_q, k_q
                )
            return g_q, k_q, _KernelState(d, p, dp), gen[:3], gen[3:]
        rot, org = pose_transform(q, self.origin_T, self.setup.medial_sign)
        st = self.foundation.state(rot, org, nodes)
        c = st.contact
        n = nodes.normals[c]
        x = nodes.positions[c]
        lever = x - org
        area = nodes.areas[c]
        pa = st.pressure[c] * area
        direction = n
        if mu > 0:
            eps = FRICTION_SLIP_REGULARISATION_MM * _step_pct(inputs, step)
            slip, size, _, lever_prev, turn = _friction_slips(x, n, org, rot, prev, eps)
            s_hat = slip / size[:, None]
            direction = n - mu * s_hat
        load = pa[:, None] * direction
        force = load.sum(axis=0)
        moment = cross(lever, load).sum(axis=0)
        gen = np.concatenate([force, moment])
        w = (st.dp_dd[c] * area)[:, None] * direction
        kc = np.zeros((6, 6))
        kc[:3] = w.T @ st.jac
        kc[3:] = cross(lever, w).T @ st.jac
        # moment arm shortens as the femoral origin translates: d(M)/d(du) = [F]x
        kc[3:, :3] += _skew(force)
        if mu > 0:
            kc += _friction_stiffness(-mu * pa / size, s_hat, n, lever, lever_prev, turn)
        b = _motion_basis(q, self.setup.medial_sign)
        applied, applied_k = self._applied(q, inputs, step)
        residual = b.T @ gen + applied
        stiffness = b.T @ kc @ b + _basis_curvature(q, self.setup.medial_sign, gen) + applied_k
        return residual, stiffness, st, force, moment

    def _evaluation_constants(self, inputs: StepInputs, step: int) -> tuple:
        """(friction regularisation mm, axial N, AP N, IE N m, applied-load parameters) of
        the step's evaluations, kept while (inputs, step, setup, tray offset, slip torque)
        stay the same (checked inline: two cached calls cost more an evaluation)."""
        s = self.setup
        c = self._evaluation_cache
        if (
            c is None
            or c[0] is not inputs
            or c[1] != step
            or c[2] is not s
            or c[3] != self._tray_offset
            or c[4] != self._slip_torque
        ):
            constants = (*self._step_constants(inputs, step), self._applied_parameters())
            c = (inputs, step, s, self._tray_offset, self._slip_torque, constants)
            self._evaluation_cache = c
        return c[5]

    def _step_loads(self, inputs: StepInputs, step: int) -> tuple[float, float, float]:
        """The step's axial force N, AP force N and IE torque N m as the compiled
        ``solver_kernel._applied`` takes them (0 where the control does not read them)."""
        w = float(inputs.axial_force_N[step])
        if self.setup.control != "force":
            return w, 0.0, 0.0
        ap = float(inputs.ap_force_N[step])
        ie = float(inputs.ie_torque_Nm[step]) if self._slip_torque is None else 0.0
        return w, ap, ie

    def _loads_row(self, inputs: StepInputs, step: int) -> np.ndarray:
        """(3,) :meth:`_step_loads` as an array (rows of a table kept per inputs object and
        platform state: the compiled start and tangent take them every step)."""
        key = (id(inputs), self._slip_torque is not None)
        c = self._loads_cache.get(key)
        if c is None or c[0] is not inputs:
            if len(self._loads_cache) > 8:
                self._loads_cache.clear()  # sub-step inputs of recoveries: new each time
            table = np.array([self._step_loads(inputs, j) for j in range(inputs.n_steps)])
            # (a rotating platform alternates between two inputs objects, stuck and not)
            c = self._loads_cache[key] = (inputs, table.reshape(-1, 3))
        return c[1][step]

    def _prescribed_row(self, inputs: StepInputs, step: int) -> np.ndarray:
        """(6,) :func:`_prescribed_pose` of ``step``, kept per inputs object (a rotating
        platform alternates between two, stuck and slipping) and step; do not change it
        (copy it first). Three calls a step cost about as much as a Newton iteration's
        compiled calls."""
        c = self._prescribed_cache.get(id(inputs))
        if c is None or c[0] is not inputs:
            if len(self._prescribed_cache) > 8:
                self._prescribed_cache.clear()  # sub-step and stuck inputs: new objects
            c = self._prescribed_cache[id(inputs)] = (inputs, {})
        row = c[1].get(step)
        if row is None:
            row = c[1][step] = _prescribed_pose(inputs, step)
        return row

    def _step_constants(self, inputs: StepInputs, step: int) -> tuple[float, ...]:
        """(friction regularisation mm, *:meth:`_step_loads`) of the step, kept for the
        step's evaluations (the same inputs object, step and platform state)."""
        c = self._step_cache
        slipping = self._slip_torque is not None
        if c is not None and c[0] is inputs and c[1] == step and c[2] == slipping:
            return c[3]
        eps = FRICTION_SLIP_REGULARISATION_MM * _step_pct(inputs, step)
        out = (eps, *self._step_loads(inputs, step))
        self._step_cache = (inputs, step, slipping, out)
        return out

    def _applied_parameters(self) -> np.ndarray:
        """``solver_kernel.applied_parameters`` of the current setup and platform state
        (kept while they stay the same: several hundred evaluations a cycle)."""
        cached = self._applied_cache
        if (
            cached is not None
            and cached[0] is self.setup
            and cached[1] == self._tray_offset
            and cached[2] == self._slip_torque
        ):
            return cached[3]
        s = self.setup
        par = solver_kernel.applied_parameters(
            medial_sign=s.medial_sign,
            load_offset_ml_mm=s.load_offset_ml_mm,
            force_control=s.control == "force",
            restraint=s.restraint,
            tray_offset_rad=self._tray_offset,
            slip_torque_Nmm=self._slip_torque,
        )
        self._applied_cache = (s, self._tray_offset, self._slip_torque, par)
        return par

    def _applied(self, q, inputs: StepInputs, step: int):
        """Applied generalised forces on the femur's pose coordinates and their stiffness."""
        s = self.setup
        if contact_kernel.enabled():
            g, k = np.empty(6), np.empty((6, 6))
            w, ap_force, ie_torque = self._step_loads(inputs, step)
            solver_kernel._applied(q, self._applied_parameters(), w, ap_force, ie_torque, g, k)
            if s.ligaments is not None and s.control == "force":
                _add_ligament_loads(g, k, q, s)
            return g, k
        g = np.zeros(6)
        k = np.zeros((6, 6))
        w = float(inputs.axial_force_N[step])
        # the axial load (0, 0, -w) at (medial offset, 0, 0): moment (0, offset w, 0); its
        # B(q)^T projection and _basis_curvature written out (numpy's small-array calls
        # cost 0.2 ms here, once per evaluation)
        ms = s.medial_sign
        m_y = ms * s.load_offset_ml_mm * w
        q_ie, q_vv, q_ap = float(q[IE]), float(q[VV]), float(q[AP])
        a = ms * q_ie
        ci, si = math.cos(a), math.sin(a)
        cv, sv = math.cos(q_vv), math.sin(q_vv)
        g[FLEX] = si * cv * m_y
        g[VV] = ci * m_y
        g[SI] = -w
        k[FLEX, VV] = -si * sv * m_y
        k[FLEX, IE] = ms * cv * ci * m_y
        k[VV, IE] = -ms * si * m_y
        # the AP and IE entries as plain floats, accumulated in the order they were when
        # written into g and k (0 + a - b = a - b): numpy scalar updates cost more here
        g_ie = 0.0
        if s.control == "force":
            r = s.restraint
            stretch, slope = r.ap_stretch(q_ap)
            g[AP] = -float(inputs.ap_force_N[step]) - r.ap_stiffness_N_per_mm * stretch
            k[AP, AP] = -(r.ap_stiffness_N_per_mm * slope)
            # the IE torque and springs act on the tray; a rotating platform stuck to it
            # turns with it (the springs stretched by top + bottom rotation), a slipping one
            # feels only the backside friction torque (below)
            if self._slip_torque is None:
                k_ie = r.ie_stiffness_Nmm_per_deg * 180.0 / math.pi
                stretch, slope = r.ie_stretch(q_ie + self._tray_offset)
                g_ie = float(inputs.ie_torque_Nm[step]) * 1000.0 - k_ie * stretch
                k[IE, IE] = -(k_ie * slope)
        if self._slip_torque is not None:
            g_ie += self._slip_torque
        g[IE] = g_ie
        if s.ligaments is not None and s.control == "force":
            _add_ligament_loads(g, k, q, s)
        return g, k

    def _direction(self, kmat: np.ndarray, res: np.ndarray) -> np.ndarray:
        """Newton step over the free coordinates (k,) from the full stiffness (6, 6) and
        residual (6,): :func:`_newton_direction` of their free rows and columns.

        Compiled (``solver_kernel._free_solve``: no submatrix, no LAPACK call) except on
        the reference path, with ``solver_kernel.COMPILED_SOLVE`` off, and when the
        submatrix is singular (the least-squares step, as before)."""
        free = self.free
        if contact_kernel.enabled() and solver_kernel.COMPILED_SOLVE:
            out = np.empty(len(free))
            if solver_kernel._free_solve(kmat, res, free, out) != solver_kernel.SINGULAR:
                return out
        return _newton_direction(kmat[np.ix_(free, free)], res[free])

    def _norm(self, residual: np.ndarray) -> float:
        # np.linalg.norm's arithmetic (sqrt of x . x) without its per-call dispatch
        x = residual[self.free] * self._residual_scale
        return math.sqrt(x.dot(x))

    def _scaled(self, residual: np.ndarray, load: float) -> float:
        if contact_kernel.enabled():
            # the same products and maximum (NaN propagates) in one compiled call
            return solver_kernel._scaled_max(residual, self.free, self._residual_scale) / load
        # ndarray.max, not np.max: the same reduction (NaN propagates) without the dispatch
        return float((np.abs(residual[self.free]) * self._residual_scale).max()) / load

    # ---- one step -------------------------------------------------------------------
    def solve_step(
        self,
        q0: np.ndarray,
        q_prev: np.ndarray,
        inputs: StepInputs,
        step: int,
        *,
        patience: int | None = None,
    ):
        """Equilibrium at ``step`` from guess q0: (q, residual, iterations, state, F, M, nodes).

        q_prev : (6,) converged pose of the previous step (friction slips from it).
        patience : give up after this many iterations without a new best residual (None:
            run all ``max_iterations``).
        Raises ConvergenceError (with ``step``, ``residual``, ``nodes_in_contact``).
        """
        free = self.free
        # per-step constants of the Newton loop (free set and its step limits)
        limit_free = STEP_LIMIT[free]
        # the Newton iteration's small arithmetic compiled (solver_kernel); the numpy lines
        # remain the reference path and the path with COMPILED_SOLVE off
        compiled = contact_kernel.enabled() and solver_kernel.COMPILED_SOLVE
        free_i64, scale = self._free_i64, self._residual_scale
        best, since_best = np.inf, 0
        load = max(float(inputs.axial_force_N[step]), 1.0)
        q = q0.copy()
        prev = pose_transform(q_prev, self.origin_T, self.setup.medial_sign)
        nodes = self._candidates(q)
        if compiled and self._loop_ready():
            # the whole loop compiled (step_kernel), back here only for its rare branches
            try:
                done, out = self._compiled_loop(q, prev, nodes, inputs, step, load, patience)
            finally:
                if self._loop_state is not None:
                    self.evaluations += int(self._loop_state[step_kernel.I_EVALS])
                    self._loop_state = None
            if done:
                return out
            return self._step_end(prev, inputs, step, load, *out)
        res, kmat, st, force, moment = self._evaluate(q, prev, nodes, inputs, step)
        merit = self._scaled(res, load)
        stale = False  # res was evaluated on a candidate set that has since been refreshed
        radius = 1.0
        it = 0
        for it in range(1, self.setup.max_iterations + 1):
            if merit < self.setup.tolerance:
                if stale:
                    res, kmat, st, force, moment = self._evaluate(q, prev, nodes, inputs, step)
                    merit = self._scaled(res, load)
                    stale = False
                    continue
                if self._complete(q, nodes.index):
                    self._converged = (q.copy(), kmat, inputs, step)
                    return q, merit, it - 1, st, force, moment, nodes
                # a node outside the candidate band came into contact: widen and go on
                nodes = self._candidates(q)
                res, kmat, st, force, moment = self._evaluate(q, prev, nodes, inputs, step)
                merit = self._scaled(res, load)
                continue
            if compiled:
                # the direction, its limit, the norm and the first trial pose in one
                # compiled call (about ten numpy calls a Newton iteration before)
                if not solver_kernel._any_positive(st.pressure):
                    q = self._approach(q)
                    nodes = self._candidates(q)
                    res, kmat, st, force, moment = self._evaluate(q, prev, nodes, inputs, step)
                    merit = self._scaled(res, load)
                    continue
                dq_free, q_try = np.empty(len(free)), np.empty(6)
                status, n_res, size = solver_kernel._newton_trial(
                    kmat, res, q, free_i64, limit_free, radius, scale, dq_free, q_try
                )
                if status != solver_kernel.SOLVED:
                    dq_free = self._fallback_direction(
                        kmat, res, status, q, prev, nodes, inputs, step
                    )
                    if dq_free is None:
                        break
                    status, n_res, size = solver_kernel._trial_from(
                        res, q, free_i64, limit_free, radius, scale, dq_free, q_try
                    )
            else:
                if not (st.pressure > 0).any():
                    q = self._approach(q)
                    nodes = self._candidates(q)
                    res, kmat, st, force, moment = self._evaluate(q, prev, nodes, inputs, step)
                    merit = self._scaled(res, load)
                    continue
                dq_free = self._direction(kmat, res)
                if not np.isfinite(dq_free).all():
                    # a node whose femoral normal is undefined (the field's edge, e.g. the
                    # trochlear bridge resting on a PS spine) poisons the analytic stiffness
                    # with NaN; its residual is still finite, so difference it instead
                    h = self._difference_stiffness(q, prev, nodes, inputs, step)
                    dq_free = _newton_direction(h, res[free])
                    if not np.all(np.isfinite(dq_free)):
                        break
                ratio = float((np.abs(dq_free) / (limit_free * radius)).max())
                if ratio > 1.0:
                    dq_free /= ratio
                n_res = self._norm(res)  # res is fixed during the line search
                q_try = None
            alpha = 1.0
            for trial_number in range(8):
                if trial_number > 0 or q_try is None:
                    q_try = q.copy()
                    q_try[free] += alpha * dq_free
                trial = self._evaluate(q_try, prev, nodes, inputs, step)
                # accept on the Euclidean norm (smooth, so Newton's direction descends on it);
                # convergence is still judged on the largest component
                if compiled:
                    m_try, n_try = solver_kernel._merits(trial[0], free_i64, scale)
                    m_try /= load
                else:
                    m_try = self._scaled(trial[0], load)
                    n_try = self._norm(trial[0])
                if n_try < n_res or alpha < 0.02:
                    break
                if math.isfinite(n_try):
                    # shorten by the minimum of the quadratic through f(0), f'(0) = -2 f(0)
                    # (Newton's direction) and f(1) of f = |res|^2, safeguarded to [0.1, 0.5]
                    # (halving alone took 2-3 trials after a large overshoot)
                    f0, f1 = n_res**2, n_try**2
                    alpha *= min(max(f0 / (f0 + f1), 0.1), 0.5)  # np.clip's value
                else:
                    alpha *= 0.5
            if not math.isfinite(m_try):
                break  # never step onto a pose where the contact is undefined
            # trust radius, in units of STEP_LIMIT (see TRUST_GROWTH); a line search that
            # ended at its floor without a descent says nothing about the length: reset
            if compiled:
                taken = alpha * size
            else:
                taken = alpha * float((np.abs(dq_free) / limit_free).max())
            if alpha == 1.0:
                radius = min(1.0, max(radius, TRUST_GROWTH * taken))
            else:
                radius = taken if n_try < n_res else 1.0
            q = q_try
            res, kmat, st, force, moment = trial
            merit = m_try
            stale = False
            if merit < best:
                best, since_best = merit, 0
            else:
                since_best += 1
                if patience is not None and since_best >= patience:
                    break
            if self._moved(q) >= REBAND_MARGINS * self.margin:
                # the femur has left the band the candidates were chosen for: the next trial
                # uses the new band (the exact check of _complete still guards convergence)
                nodes = self._candidates(q)
                stale = True
        return self._step_end(
            prev, inputs, step, load, q, res, kmat, st, force, moment, merit, it, stale, nodes
        )

    def _step_end(
        self, prev, inputs, step, load, q, res, kmat, st, force, moment, merit, it, stale, nodes
    ):
        """``solve_step``'s lines after its Newton loop: the last state's re-evaluation when
        stale, the convergence check, else the ConvergenceError."""
        if stale:
            res, kmat, st, force, moment = self._evaluate(q, prev, nodes, inputs, step)
            merit = self._scaled(res, load)
        if merit < self.setup.tolerance and self._complete(q, nodes.index):
            self._converged = (q.copy(), kmat, inputs, step)
            return q, merit, it, st, force, moment, nodes
        in_contact = int(np.count_nonzero(st.pressure > 0))
        # the mesh is the cause only when a few nodes carry the load on a coarse mesh; with
        # none in contact the femur does not reach the insert (placement, axes, lift-off)
        spacing_mm = float(np.sqrt(np.median(self.foundation.areas)))
        hint = ""
        if in_contact == 0:
            hint = " (the femur does not reach the insert: check its placement and axes)"
        elif in_contact < 30 and spacing_mm > 0.75:
            hint = f" (refine the insert mesh: nodes {spacing_mm:.2g} mm apart)"
        raise ConvergenceError(
            f"step {step} ({inputs.time_pct[step]:.1f} % of the cycle) did not reach "
            f"equilibrium: residual {merit:.3g} of the applied load after "
            f"{it} iterations, {in_contact} nodes in contact{hint}",
            step=step,
            residual=merit,
            nodes_in_contact=in_contact,
        )

    def _loop_ready(self) -> bool:
        """True when ``solve_step`` may run its compiled loop (``step_kernel``): enabled,
        numpy's arctan2 loop and the compiled slip map available (``loads``' own
        conditions for its one-call evaluation), no virtual ligaments in force control
        (their loads are added in Python), and ``_evaluate`` not replaced (instrumented
        tests and subclasses see every evaluation of the Python loop)."""
        if not step_kernel.ENABLED or not contact_kernel.USE_NUMPY_LOOP:
            return False
        s = self.setup
        if s.ligaments is not None and s.control == "force":
            return False
        if type(self)._evaluate is not _EVALUATE or "_evaluate" in self.__dict__:
            return False
        ck = contact_kernel
        atan2 = ck._ATAN2[0] if ck._ATAN2 else ck._atan2_loop()
        return atan2 is not None and (ck._SLIP_OK[0] if ck._SLIP_OK else ck._slip_ok())

    def _compiled_loop(self, q, prev, nodes, inputs, step, load, patience):
        """``solve_step``'s Newton loop through ``step_kernel._run``, resumed after each of
        its returns to Python as the Python loop would go on. Returns (True, solve_step's
        result) on convergence, else (False, the state after the loop: q, res, kmat, st,
        force, moment, merit, it, stale, nodes) for ``_step_end``."""
        sk = step_kernel
        s = self.setup
        free, scale = self._free_i64, self._residual_scale
        limit = STEP_LIMIT[free]
        ist = self._loop_state = np.zeros(sk.N_INT, dtype=np.int64)
        fst = np.zeros(sk.N_FLOAT)
        ist[sk.I_PATIENCE] = -1 if patience is None else patience
        ist[sk.I_MAX] = s.max_iterations
        fst[sk.F_RADIUS], fst[sk.F_BEST], fst[sk.F_LOAD] = 1.0, np.inf, load
        fst[sk.F_TOL], fst[sk.F_REBAND] = s.tolerance, REBAND_MARGINS * self.margin
        fst[sk.F_LEVER], fst[sk.F_GROWTH] = self._lever_mm, TRUST_GROWTH
        # the two slots (current, trial); their per-node outputs are new for every band, so
        # that the state returned stays the caller's
        g, kk = np.empty((2, 6)), np.empty((2, 6, 6))
        gen, kc = np.empty((2, 6)), np.empty((2, 6, 6))
        q_try, dq = np.empty(6), np.empty(len(free))
        eps, w, ap_force, ie_torque, par = self._evaluation_constants(inputs, step)
        rot, org, basis = self._pose_scratch
        ag, ak = self._applied_scratch
        f = self.foundation
        flat, wall_cell, grid, nx, nt, lay, _ = contact_kernel.field_grid(f.field)
        atan2 = contact_kernel._ATAN2[0]
        modulus, log_law, mu = float(f.modulus), f.law == "log", float(s.friction)
        rot0, org0 = prev
        origin, ms = self.origin_T, float(s.medial_sign)
        # the walled nodes' root search in the kernel when loads would run it there
        ck = contact_kernel
        walls = (ck._WALLS[0] if ck._WALLS else ck._walls()) if ck.USE_WALLS_IN_KERNEL else None
        params = walls._tables(f.field, 2)[2] if walls is not None else _NO_PARAMS
        walls = walls is not None
        band = None
        phase = sk.EVAL_CURRENT
        while True:
            if band is not nodes:
                band = nodes
                n = len(nodes.positions)
                out = np.empty((3, 2, n))
                work = contact_kernel._work(f, n)
                q_c = np.array(self._candidates_pose)
            pose_T, s0, s1, cell, corners, base, walled_n, walled, _, ptrs, table = work[:11]
            slip_map = work[11]
            fixed = work[12] if walls else _NO_FIXED
            code = sk._run(
                phase, ist, fst, q, q_try, dq, q_c, free, limit, scale,
                origin, ms, rot, org, basis, par, w, ap_force, ie_torque, ag, ak,
                g, kk, gen, kc, out[0], out[1], out[2],
                nodes.positions, nodes.normals, nodes.areas, nodes.thickness, slip_map, rot0,
                org0, modulus, log_law, mu, eps, flat, wall_cell, grid, nx, nt, lay, *atan2,
                pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table, walled, walls,
                params, fixed,
            )  # fmt: skip
            c = int(ist[sk.I_CUR])
            if code == sk.WALLED:
                # loads' reference root search at the walled nodes, then the applied loads
                slot = 1 - c if ist[sk.I_RESUME] == sk.AFTER_TRIAL else c
                x = q_try if ist[sk.I_RESUME] == sk.AFTER_TRIAL else q
                nw = int(ist[sk.I_NW])
                wi = walled[:nw].copy()
                dw, nuw = f.penetration(rot, org, contact_kernel._subset(nodes, wi))
                fixed = np.full(n, -1, dtype=np.int64)
                fixed[wi] = np.arange(nw)
                contact_kernel._contact(
                    s0, walled_n, nodes.positions, nodes.normals, nodes.areas, nodes.thickness,
                    rot, org, slip_map, org0, modulus, log_law, mu, float(eps), fixed, dw,
                    np.ascontiguousarray(nuw), out[0, slot], out[1, slot], out[2, slot],
                    walled, gen[slot], kc[slot], table,
                )  # fmt: skip
                solver_kernel._finish_applied(
                    basis, gen[slot], kc[slot], x, par, w, ap_force, ie_torque, ag, ak,
                    g[slot], kk[slot],
                )  # fmt: skip
                phase = int(ist[sk.I_RESUME])
                continue
            if code == sk.SHORTEN:
                # the Python loop's arithmetic (``**`` is libm's pow, not x * x)
                n_res, n_try = float(fst[sk.F_NRES]), float(fst[sk.F_NTRY])
                alpha = float(fst[sk.F_ALPHA])
                if math.isfinite(n_try):
                    f0, f1 = n_res**2, n_try**2
                    alpha *= min(max(f0 / (f0 + f1), 0.1), 0.5)
                else:
                    alpha *= 0.5
                fst[sk.F_ALPHA] = alpha
                ist[sk.I_TRIAL] += 1
                phase = sk.TRIAL if ist[sk.I_TRIAL] < 8 else sk.ACCEPT
                continue
            it = int(ist[sk.I_IT])
            if code == sk.REBAND:
                nodes = self._candidates(q)
                ist[sk.I_STALE] = 1
                phase = sk.TOP
                continue
            if code == sk.CONVERGED_CHECK:
                if self._complete(q, nodes.index):
                    self._converged = (q.copy(), kk[c], inputs, step)
                    st = _KernelState(out[0, c], out[1, c], out[2, c])
                    merit = float(fst[sk.F_MERIT])
                    return True, (q, merit, it - 1, st, gen[c, :3], gen[c, 3:], nodes)
                # a node outside the candidate band came into contact: widen and go on
                nodes = self._candidates(q)
                phase = sk.EVAL_CURRENT
                continue
            if code == sk.APPROACH:
                q[:] = self._approach(q)
                nodes = self._candidates(q)
                phase = sk.EVAL_CURRENT
                continue
            if code == sk.FALLBACK:
                status = int(ist[sk.I_STATUS])
                dq_free = self._fallback_direction(
                    kk[c], g[c], status, q, prev, nodes, inputs, step
                )
                if dq_free is not None:
                    dq[:] = dq_free
                    phase = sk.TRIAL_FROM
                    continue
            elif code not in (sk.BREAK, sk.END):  # pragma: no cover - a kernel defect
                raise RuntimeError(f"step_kernel._run returned {code}")
            stale = bool(ist[sk.I_STALE])
            st = _KernelState(out[0, c], out[1, c], out[2, c])
            merit = float(fst[sk.F_MERIT])
            return False, (q, g[c], kk[c], st, gen[c, :3], gen[c, 3:], merit, it, stale, nodes)

    def _fallback_direction(self, kmat, res, status, q, prev, nodes, inputs, step):
        """Newton step (k,) where the compiled solve gave none (``status`` SINGULAR or
        NOT_FINITE): the least-squares step of a singular stiffness, else (or when that is
        not finite) the step on the difference stiffness, as ``solve_step``'s numpy lines;
        None when neither is finite."""
        free = self.free
        if status == solver_kernel.SINGULAR:
            dq = _newton_direction(kmat[np.ix_(free, free)], res[free])
            if np.isfinite(dq).all():
                return dq
        # a node whose femoral normal is undefined (the field's edge, e.g. the trochlear
        # bridge resting on a PS spine) poisons the analytic stiffness with NaN; its
        # residual is still finite, so difference it instead
        h = self._difference_stiffness(q, prev, nodes, inputs, step)
        dq = _newton_direction(h, res[free])
        return dq if np.all(np.isfinite(dq)) else None

    def _difference_stiffness(self, q, prev, nodes, inputs, step) -> np.ndarray:
        """dG/dq over the free coordinates (k, k) by forward differences of the residual.

        Used only when the analytic stiffness is not finite. Steps of 1e-6 of the step
        limit (1e-6 mm in AP, 2e-8 rad in flexion): far below the contact's length scales,
        far above the residual's round-off relative to the load. The base residual is
        evaluated here, on ``nodes`` (the solver's may be on a since-refreshed band).
        """
        free = self.free
        res = self._evaluate(q, prev, nodes, inputs, step)[0]
        h = np.empty((len(free), len(free)))
        for j, dof in enumerate(free):  # at most 6 evaluations, only on this fallback
            dq = 1e-6 * STEP_LIMIT[dof]
            q_h = q.copy()
            q_h[dof] += dq
            h[:, j] = (self._evaluate(q_h, prev, nodes, inputs, step)[0][free] - res[free]) / dq
        return h

    def _complete(self, q, index) -> bool:
        """True when every node in contact at q is among the candidates ``index``.

        The candidates had a gap above ``margin`` at the pose they were chosen at. A node's
        gap falls from the margin to 0 only over a femoral-frame path of at least margin /
        L, L the largest |grad g| of the field where g >= 0 (``contact_kernel.gap_lipschitz``:
        2.8 on the demo's surface, 3.7 under its edge walls). While every node has moved
        less than that since (``_shift``), the full check is skipped. (Until session 6 the
        rule was 3 x ``_moved`` < margin: L <= 3, which the edge walls exceed, and ``_moved``
        leaves out the femoral origin's offset from the lever; tests/test_band_complete.py.)
        Not covered: a node whose gap was undefined (off the field and its walls) at the
        candidates' pose; the walls keep the surface's edge 3 cells inside that region.
        """
        lipschitz = contact_kernel.gap_lipschitz(self.foundation.field)
        if lipschitz * self._shift(q) < self.margin:
            return True
        rot, org = pose_transform(q, self.origin_T, self.setup.medial_sign)
        touching = self.foundation.candidates(rot, org, 0.0)
        member = np.zeros(len(self.foundation.positions), dtype=bool)
        member[index] = True
        return bool(member[touching].all())

    def _shift(self, q) -> float:
        """Upper bound (mm) of every insert node's femoral-frame displacement since the
        candidates' pose q_c: p = R^T (x - o) moves by (R - R_c)^T (x - o_c) - R^T (o - o_c),
        with ||R - R_c|| <= the sum of the three turns (R = Rz Ry Rx) and |x - o_c| <= lever
        + |o_c - origin_T| (``_moved`` omits the second term: it only times re-searches)."""
        q_c = self._candidates_pose
        if q_c is None:
            return np.inf
        xc, yc, zc = q_c[3:]
        shift = self._moved(q, extra_lever_mm=math.sqrt(xc * xc + yc * yc + zc * zc))
        return shift * (1.0 + 1e-12) + 1e-12

    def _moved(self, q, *, extra_lever_mm: float = 0.0) -> float:
        """Bound on how far the femur moved anywhere over the insert since the candidates
        (over a lever longer by ``extra_lever_mm``: ``_shift``)."""
        q_c = self._candidates_pose
        if q_c is None:
            return np.inf
        # plain floats: twice per Newton iteration, and numpy's fancy indexing and norm of
        # 3-vectors cost more than the arithmetic (the same sums in the same order)
        f, v, i, x, y, z = q.tolist()
        fc, vc, ic, xc, yc, zc = q_c
        dx, dy, dz = x - xc, y - yc, z - zc
        turn = (abs(f - fc) + abs(v - vc)) + abs(i - ic)
        lever = self._lever_mm + extra_lever_mm
        return math.sqrt(dx * dx + dy * dy + dz * dz) + lever * turn

    def _candidates(self, q) -> NodeSet:
        self._candidates_pose = tuple(np.asarray(q, float).tolist())
        rot, org = pose_transform(q, self.origin_T, self.setup.medial_sign)
        index = self.foundation.candidates(rot, org, self.margin)
        if contact_kernel.enabled():
            # Foundation.nodes' gathers in one compiled pass (numpy's row indexing cost
            # 100-200 µs a call in the cycle at 10k nodes; the same values)
            return NodeSet(index, *contact_kernel.gather(self.foundation, index))
        return self.foundation.nodes(index)

    def _approach(self, q) -> np.ndarray:
        """Lower the femur until it just touches (no node in contact yet)."""
        rot, org = pose_transform(q, self.origin_T, self.setup.medial_sign)
        d, _ = self.foundation.penetration(rot, org)
        q = q.copy()
        if np.any(np.isfinite(d)):
            q[SI] += np.nanmax(d) - 0.02
        else:
            q[SI] -= 0.5
        return q

    # ---- one cycle ------------------------------------------------------------------
    def run(self, inputs: StepInputs, *, initial: np.ndarray | None = None) -> CycleResult:
        """Solve every step of the cycle; returns the per-step and per-node results.

        A rotating platform is solved as a return map on its bottom rotation beta (insert on
        tray) at every step: stuck (beta as at the previous step) first; when the articular IE
        torque then exceeds the backside friction torque mu_b * axial force * radius, the
        step is solved again slipping, with the articular torque equal to the friction torque
        (same sign), and beta follows (displacement control: prescribed tray IE minus the
        top rotation; force control: the tray angle at which the IE springs and the applied
        torque balance the friction torque). The cycle starts from beta = 0; when its last
        step ends elsewhere, it is solved once more from there (stick-slip memory is erased
        by the first slip, so the second pass rejoins the first and is copied from there).
        """
        if self.setup.bearing != "rotating":
            passed = self._pass(inputs, initial)
            return self._result(inputs, *passed[:6])
        first = self._pass(inputs, initial, beta0=0.0)
        result = first
        beta0 = 0.0
        if self._needs_second_pass(first, beta0):
            beta0 = first[6][-1]
            result = self._pass(inputs, first[0][-1], beta0=beta0, q_prev=first[0][-1], ref=first)
        poses, pressure, forces, moments, residual, iterations, beta, slip, limit = result
        out = self._result(inputs, poses, pressure, forces, moments, residual, iterations)
        shown = np.degrees(beta)
        if self.setup.control == "force" and self.setup.restraint.ie_stiffness_Nmm_per_deg == 0:
            shown = np.where(slip, np.nan, shown)  # the tray has nothing to hold it
        return replace(
            out,
            slides_mm=out.touched_slides,  # as stored (reading slides_mm builds it dense)
            backside_deg=shown,
            backside_slip=slip,
            backside_limit_Nmm=limit,
            # with no friction at all beta never feeds back: nothing can drift
            backside_drift_deg=float(np.degrees(beta[-1] - beta0)) if self._feedback() else 0.0,
        )

    def _feedback(self) -> bool:
        """False when the insert always slips at zero torque: beta then never feeds back."""
        return self.setup.backside_friction != 0 and self.setup.backside_radius_mm != 0

    def _needs_second_pass(self, passed, beta0: float) -> bool:
        return self._feedback() and abs(passed[6][-1] - beta0) > BACKSIDE_PERIODIC_RAD

    def _pass(self, inputs, initial, *, beta0=None, q_prev=None, ref=None):
        """One pass over the steps; rotating platforms also return beta, slip and the limit."""
        n = inputs.n_steps
        k = len(self.foundation.positions)
        poses = np.zeros((n, 6))
        pressure = np.zeros((n, k))
        forces = np.zeros((n, 3))
        moments = np.zeros((n, 3))
        residual = np.zeros(n)
        iterations = np.zeros(n, dtype=int)
        rotating = beta0 is not None
        self._last_contact = None  # the last accepted solve's contact: _remember_contact
        self._last_band = None  # (step, NodeSet) of the last accepted solve: _contact_start
        beta = np.zeros(n)
        slip = np.zeros(n, dtype=bool)
        limit = self._backside_limits(inputs)
        if rotating:
            self._backside_mode(limit[0], beta0)
        step_inputs = self._stuck_inputs(inputs, beta0) if rotating else inputs
        free = self.free
        q = _prescribed_pose(step_inputs, 0)
        if initial is not None:
            q[free] = np.asarray(initial)[free]
        if q_prev is None:
            q_prev = _prescribed_pose(step_inputs, n - 1)
            q_prev[free] = q[free]
            # settle the first step twice so its friction sees the converged previous pose
            for settle in range(2):
                if settle == 0:
                    q = self._seated_start(q, q_prev, step_inputs)
                else:
                    q = self._friction_start(q, step_inputs, 0, q_prev)
                try:
                    q, _, _, st, _, _, nodes = self.solve_step(q, q_prev, step_inputs, 0)
                    self._remember_contact(0, q, q_prev, st, nodes)
                except ConvergenceError as first:
                    q = self._load_continuation(q, q_prev, step_inputs, first)
                    self._last_contact = None
                q_last = _prescribed_pose(step_inputs, n - 1)
                q_last[free] = q[free]
                q_prev = q_last
        else:
            q_prev = np.array(q_prev, dtype=float)
        b_prev = beta0
        for step in range(n):
            prev = poses[step - 1] if step > 0 else q_prev
            if rotating:
                if ref is not None and step > 0 and self._rejoined(ref, step - 1, b_prev, slip):
                    # same stuck state as the first pass from here on: the same steps follow
                    for arr, old in zip(
                        (poses, pressure, forces, moments, residual, iterations, beta, slip),
                        ref[:8],
                        strict=True,
                    ):
                        arr[step:] = old[step:]
                    break
                solved, b_prev, slip[step] = self._backside_step(
                    inputs, step, poses, q, prev, b_prev, limit[step]
                )
                beta[step] = b_prev
            else:
                solved = self._solve(inputs, step, poses, q, prev)
            q, res, its, st, force, moment, nodes = solved
            self._remember_contact(step, q, prev, st, nodes)
            poses[step] = q
            pressure[step, nodes.index] = st.pressure
            forces[step] = force
            moments[step] = moment
            residual[step] = res
            iterations[step] = its
        if rotating:
            self._stick(0.0)
        return poses, pressure, forces, moments, residual, iterations, beta, slip, limit

    @staticmethod
    def _rejoined(ref, step: int, b: float, slip) -> bool:
        return bool(abs(ref[6][step] - b) <= BACKSIDE_PERIODIC_RAD and ref[7][step] == slip[step])

    def _solve(self, inputs, step, poses, q, prev):
        """Equilibrium of one step with the current free coordinates, recovering on failure."""
        free = self.free
        guess = self._prescribed_row(inputs, step).copy()
        guess[free] = q[free]
        # the linearised start plus half the last one's miss (issue 15: about 5 % fewer
        # evaluations in displacement control and 12 % in force control than the quadratic
        # extrapolation, which remains for the steps without a linearisation)
        tangent = self._tangent_guess(inputs, step, poses)
        if tangent is not None:
            tangent = self._friction_start(tangent, inputs, step, prev)
            guess = tangent.copy()
            miss = self._tangent_miss
            if miss is not None and miss[0] == step - 1 and miss[2] is inputs:
                guess[free] += MISS_CARRIED * miss[1][free]
            guess = self._contact_start(guess, inputs, step, prev)
        elif step >= 3:
            # quadratic extrapolation of the free coordinates
            guess[free] = (
                3 * poses[step - 1, free] - 3 * poses[step - 2, free] + poses[step - 3, free]
            )
        elif step == 2:
            guess[free] = 2 * poses[step - 1, free] - poses[step - 2, free]
        elif step == 0:
            guess = self._friction_start(guess, inputs, step, prev)
        try:
            solved = self.solve_step(guess, prev, inputs, step)
            self._tangent_miss = None if tangent is None else (step, solved[0] - tangent, inputs)
            return solved
        except ConvergenceError as first:
            self._tangent_miss = None
            # an extrapolated start can overshoot where the contact changes abruptly:
            # start again from the previous step's free coordinates
            restart = self._prescribed_row(inputs, step).copy()
            restart[free] = q[free]
            try:
                return self.solve_step(restart, prev, inputs, step)
            except ConvergenceError:
                return self._subdivided(prev, inputs, step, first)

    def _seated_start(self, q, q_prev, inputs):
        """Start of step 0's first settle (force control with friction): the femur seated
        with AP and IE held at ``q``'s, then :meth:`_friction_start` about that seat.

        The first settle starts with no contact: from the approach (``_approach``) the
        first Newton step of the full problem went to the AP step limit (its stiffness is
        that of a few touching nodes) and the iterates wandered in AP for about 13
        evaluations (issue 15, session 7: 17-18 of the step's 26 at 10k nodes). Seated
        first (a displacement-control-like solve of the stiff coordinates, 5-6
        evaluations), the seat's contact is known; the friction start then models the
        released AP and IE about it (its pressures held, the friction exact, plus the
        seat's residual in the released coordinates) and the settle takes 3. The settle
        solved afterwards is the same problem with the same tolerance: only its start
        changes. Returns ``q`` when there is nothing to seat or the seat fails."""
        s = self.setup
        free = self.free
        held = [d for d in free if d not in (AP, IE)]
        if s.friction == 0 or s.control != "force" or len(held) == len(free):
            return q
        converged = self._converged
        self._set_free(held)
        try:
            seat, _, _, st, force, moment, nodes = self.solve_step(q, q_prev, inputs, 0)
        except ConvergenceError:
            return q
        finally:
            self._set_free(free)
        self._remember_contact(0, seat, q_prev, st, nodes)
        # the seat's residual (unbalanced in AP and IE), from its contact force and moment
        b = _motion_basis(seat, s.medial_sign)
        offset = b.T @ np.concatenate([force, moment]) + self._applied(seat, inputs, 0)[0]
        out = self._friction_start(seat, inputs, 0, q_prev, offset)
        self._last_contact, self._converged = None, converged
        return out

    def _contact_start(self, guess, inputs, step, q_from):
        """Refine the start ``guess`` of ``step`` (force control) for the contact's change.

        The contact is evaluated once at ``guess`` over the band of the step before (kept
        by ``_remember_contact``: no band search), and the step's start moved to the
        equilibrium of ``contact_model``'s model of it: each band node's depth linear in
        the femur's motion from ``guess``, the pressure law, friction (slipping from
        ``q_from``), motion basis and applied loads exact. The smooth predictors miss by
        the contact set's change over the step, which the model follows node by node
        (issue 15, session 8: with it a 10k demo_force cycle took about as many
        evaluations as demo's). On the numpy reference path the depths and normals are
        ``Foundation.penetration``'s (the kernel's agree to 1e-14), the model the same
        compiled one, so that both paths take the same iterations. Returns ``guess`` where
        it does not apply (displacement control, no friction, ligaments, numba not
        installed, no band of the step before) or the model's step was not finite. The
        equilibrium solved afterwards is the same; only its start changes."""
        s = self.setup
        band = self._last_band
        if (
            not CONTACT_START
            or band is None
            or band[0] != step - 1
            or s.friction == 0
            or s.control != "force"
            or s.ligaments is not None
            or not contact_kernel.AVAILABLE
        ):
            return guess
        nodes = band[1]
        fd = self.foundation
        ms = s.medial_sign
        rot, org = pose_transform(guess, self.origin_T, ms)
        prev = pose_transform(q_from, self.origin_T, ms)
        eps = self._step_constants(inputs, step)[0]
        self.contact_start_evaluations += 1
        self.evaluations += 1
        if contact_kernel.enabled():
            d = contact_kernel.loads(fd, rot, org, nodes, prev, s.friction, eps)[2]
            nu = contact_model.kernel_normals(fd, rot, len(d))
            if nu is None:
                return guess
        else:
            d, nu = fd.penetration(rot, org, nodes)
            d = np.where(np.isfinite(d), d, -1.0)  # off the field: out of contact
        jac = np.empty((len(d), 6))
        contact_model.jacobian(nodes.positions, nodes.normals, d, nu, org, jac)
        q = np.array(guess, dtype=float)
        load = max(float(inputs.axial_force_N[step]), 1.0)
        status = contact_model.solve(
            q,
            self._free_i64,
            nodes.positions,
            nodes.normals,
            nodes.areas,
            nodes.thickness,
            d,
            jac,
            float(fd.modulus),
            fd.law == "log",
            rot,
            org,
            prev[0],
            prev[1],
            self.origin_T,
            float(ms),
            float(s.friction),
            eps,
            self._applied_parameters(),
            self._loads_row(inputs, step),
            STEP_LIMIT[self.free],
            self._residual_scale,
            CONTACT_START_TOLERANCE * load,
            CONTACT_START_ITERATIONS,
        )
        return guess if status == 2 else q

    def _remember_contact(self, step, q, q_from, st, nodes) -> None:
        """Keep the contact of the accepted ``step`` (pose q, friction from ``q_from``) for
        the next step's friction start: positions, normals (m, 3) and pressure x area (m,)
        of its m nodes in contact."""
        if self.setup.friction == 0 or self.setup.control != "force":
            return  # _friction_start does not use it (displacement control: 10-15 ms a cycle)
        self._last_band = (step, nodes)  # _contact_start's band
        if contact_kernel.enabled():
            # one compiled gather (the same copies and products as the masks below)
            k = len(st.pressure)
            x, n, pa = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
            m = solver_kernel._gather_contact(
                st.pressure, nodes.positions, nodes.normals, nodes.areas, x, n, pa
            )
            self._last_contact = (step, q.copy(), np.array(q_from, float), x[:m], n[:m], pa[:m])
            return
        c = st.pressure > 0
        pa = st.pressure[c] * nodes.areas[c]
        self._last_contact = (
            step,
            q.copy(),
            np.array(q_from, float),
            nodes.positions[c],
            nodes.normals[c],
            pa,
        )

    def _friction(self, q, prev, contact, eps_mm, *, stiffness=True):
        """Generalised friction force (6,) on the femur at pose q, slipping from ``prev`` =
        (rotation, origin) of the previous pose, with the pressures ``contact`` = (positions,
        normals, pressure x area) held fixed, and its derivative (6, 6) with respect to a
        rigid motion (as ``_evaluate``'s numpy path; None when not ``stiffness``). Compiled
        (``friction_kernel``) when the contact kernel is enabled."""
        x, n, pa = contact
        rot, org = pose_transform(q, self.origin_T, self.setup.medial_sign)
        if contact_kernel.enabled():
            gen, k = np.empty(6), np.empty((6, 6))
            friction_kernel.friction(
                x, n, pa, rot, org, prev[0], prev[1], float(self.setup.friction), eps_mm, gen, k
            )
            return gen, k
        slip, size, lever, lever_prev, turn = _friction_slips(x, n, org, rot, prev, eps_mm)
        coef = -self.setup.friction * pa / size
        load = coef[:, None] * slip
        gen = np.concatenate([load.sum(axis=0), cross(lever, load).sum(axis=0)])
        if not stiffness:
            return gen, None
        s_hat = slip / size[:, None]
        k = _friction_stiffness(coef, s_hat, n, lever, lever_prev, turn)
        # the moment is about the femoral origin: it moves its levers (as in _evaluate)
        k[3:, :3] += _skew(gen[:3])
        return gen, k

    def _friction_start(self, guess, inputs, step, q_from, offset=None):
        """Refine the start ``guess`` of ``step`` (force control) for the friction.

        The linearised start carries the friction of the step before, whose direction is
        that of the slip from the step before it; where the motion reverses (flexion, or AP
        and IE under their loads) the friction turns over and the start is tenths of a degree
        off, on the saturated side of the regularisation, where Newton's method overshoots
        (issue 15: 9-16 evaluations in those steps). Here the residual is modelled about the
        last accepted solve (pose q1, ``_remember_contact``) as
        K_n (q - q1) + the applied loads' change + B^T (F(q) - F1), K_n its stiffness without
        its friction part and F the friction of its contact pressures (held fixed) slipping
        from ``q_from`` to q, exact node by node, and solved by Newton's method with a
        backtracking line search (the pressures scaled by the axial load's ratio where that
        changed by more than ``FRICTION_START_LOAD_CHANGE``). The last solve is the step
        before (q_from = q1), or this step solved against another previous pose (step 0
        settling against the end of the cycle). It costs no contact evaluation: one pass
        over the nodes in contact per model iteration (compiled: ``friction_kernel``). The
        equilibrium solved afterwards is the same; only its start changes. ``offset`` (6,):
        the last solve's residual where it was not an equilibrium of these free coordinates
        (``_seated_start``: AP and IE were held), added to the model's (None: zero).
        """
        ref = self._last_contact
        conv = self._converged
        if self.setup.friction == 0 or self.setup.control != "force" or ref is None:
            return guess
        r_step, q1, q_from1, x, n, pa = ref
        if conv is None or len(pa) == 0 or conv[2] is not inputs or conv[3] != r_step:
            return guess
        # (a == b).all(): np.array_equal's answer for these (6,) poses, without its checks
        if not (conv[0] == q1).all():
            return guess
        if r_step == step - 1:
            if not (q1 == q_from).all():
                return guess
        elif r_step != step:
            return guess
        free = self.free
        ms = self.setup.medial_sign
        eps0 = FRICTION_SLIP_REGULARISATION_MM * _step_pct(inputs, r_step)
        eps = FRICTION_SLIP_REGULARISATION_MM * _step_pct(inputs, step)
        # the new step's friction follows its axial load where that changed a lot
        ratio = max(float(inputs.axial_force_N[step]), 1.0)
        ratio /= max(float(inputs.axial_force_N[r_step]), 1.0)
        pa_new = pa * ratio if abs(ratio - 1.0) > FRICTION_START_LOAD_CHANGE else pa
        load = max(float(inputs.axial_force_N[step]), 1.0)
        if contact_kernel.enabled():
            # the whole model compiled: its set-up (the last solve's friction, B^T K B,
            # the start residual) and its Newton loop, one call (issue 15, session 6:
            # the set-up's numpy calls cost about as much as the compiled loop)
            dg, dg_mode = np.zeros(6), 0
            if r_step != step:
                if self.setup.ligaments is None:
                    dg_mode = 1  # formed in the kernel from the two steps' loads
                else:
                    a_now, a_before = (
                        self._applied(q1, inputs, step),
                        self._applied(q1, inputs, r_step),
                    )
                    dg = a_now[0] - a_before[0]
            if offset is not None:
                dg = dg + offset
            out = np.empty(6)
            ok = friction_kernel.start_step(
                out,
                guess,
                q1,
                q_from1,
                np.asarray(q_from, float),
                conv[1],
                self._free_i64,
                x,
                n,
                pa,
                pa_new,
                self.origin_T,
                float(ms),
                float(self.setup.friction),
                eps0,
                eps,
                dg,
                dg_mode,
                self._applied_parameters(),
                self._loads_row(inputs, step),
                self._loads_row(inputs, r_step),
                STEP_LIMIT[free],
                self._residual_scale,
                FRICTION_START_TOLERANCE * load,
                FRICTION_START_ITERATIONS,
            )
            return out if ok else guess
        contact = (x, n, pa)
        b = _motion_basis(q1, ms)
        old, k_old = self._friction(q1, pose_transform(q_from1, self.origin_T, ms), contact, eps0)
        prev = pose_transform(q_from, self.origin_T, ms)
        k_n = conv[1] - b.T @ k_old @ b
        contact_new = (x, n, pa_new)
        q = guess.copy()
        d = q - q1
        d[free] = 0.0
        g0 = k_n @ d - b.T @ old
        if r_step != step:
            g0 += self._applied(q1, inputs, step)[0] - self._applied(q1, inputs, r_step)[0]
        if offset is not None:
            g0 += offset
        k_ff = k_n[np.ix_(free, free)]
        g0_f, q1_f, b_f = g0[free], q1[free], b[:, free]
        limit = STEP_LIMIT[free]

        def model(qf):
            # the model's residual and stiffness over the free coordinates
            q[free] = qf
            gen, kf = self._friction(q, prev, contact_new, eps)
            return g0_f + k_ff @ (qf - q1_f) + b_f.T @ gen, k_ff + b_f.T @ kf @ b_f

        qf = guess[free].copy()
        g, h = model(qf)
        f = self._norm_free(g)
        for _ in range(FRICTION_START_ITERATIONS):
            if self._max_free(g) < FRICTION_START_TOLERANCE * load:
                break
            dq = _newton_direction(h, g)
            if not np.isfinite(dq).all():
                return guess
            ratio = float((np.abs(dq) / limit).max())
            if ratio > 1.0:
                dq /= ratio
            alpha = 1.0
            for _ in range(8):
                g_try, h_try = model(qf + alpha * dq)
                f_try = self._norm_free(g_try)
                if f_try < f:
                    break
                alpha *= 0.5
            else:
                break
            qf = qf + alpha * dq
            g, h, f = g_try, h_try, f_try
        out = guess.copy()
        out[free] = qf
        return out

    def _norm_free(self, g_free) -> float:
        x = g_free * self._residual_scale
        return math.sqrt(x.dot(x))

    def _max_free(self, g_free) -> float:
        return float((np.abs(g_free) * self._residual_scale).max())

    def _tangent_guess(self, inputs, step, poses):
        """Start of ``step`` from the equilibrium linearised at the step before (or None).

        The residual G(q_j, inputs_j) = 0 linearised about the converged step j - 1:
        K (q_j - q_j-1) + G_applied(q_j-1, inputs_j) - G_applied(q_j-1, inputs_j-1) = 0, with
        K the full stiffness there (its prescribed coordinates' columns times their change:
        flexion, and AP and IE in displacement control), solved for the free coordinates.
        It costs no contact evaluation (K is the last Newton iteration's). The friction's
        dependence on the previous pose (the slips) is left out: with it, demo_force took
        608 evaluations instead of 607; the previous step's miss (``MISS_CARRIED``) does
        better. None when step j - 1 was not the last solve_step with these inputs. Step 1
        is linearised about step 0 as well (it started from step 0's pose before: 32 fewer
        evaluations over 13 shipped cases, 0.5 %, most of them in step 1; issue 15).
        """
        conv = self._converged
        if conv is None or step < 1:
            return None
        q1, k1, inputs1, step1 = conv
        if step1 != step - 1 or inputs1 is not inputs or not (q1 == poses[step - 1]).all():
            return None
        free = self.free
        target = self._prescribed_row(inputs, step).copy()
        s = self.setup
        if (
            contact_kernel.enabled()
            and solver_kernel.COMPILED_SOLVE
            and (s.ligaments is None or s.control != "force")
        ):
            # the same linearised step in one compiled call (rhs with the applied loads'
            # change, the free solve); K dq as a sequential sum instead of BLAS's
            before = self._prescribed_row(inputs, step - 1)  # read only
            rhs, step_free = np.empty(6), np.empty(len(free))
            ag, ak = self._applied_scratch
            status = solver_kernel._tangent(
                k1,
                q1,
                target,
                before,
                self._free_i64,
                self._applied_parameters(),
                self._loads_row(inputs, step),
                self._loads_row(inputs, step - 1),
                ag,
                ak,
                rhs,
                step_free,
            )
            if status == solver_kernel.SINGULAR:
                step_free = _newton_direction(k1[np.ix_(free, free)], rhs[free])
            if status == solver_kernel.NOT_FINITE or not np.isfinite(step_free).all():
                return None
            target[free] = q1[free] + step_free
            return target
        dq = target - _prescribed_pose(inputs, step - 1)
        dq[free] = 0.0
        rhs = k1 @ dq
        rhs += self._applied(q1, inputs, step)[0] - self._applied(q1, inputs, step - 1)[0]
        step_free = self._direction(k1, rhs)
        if not np.isfinite(step_free).all():
            return None
        target[free] = q1[free] + step_free
        return target

    # ---- rotating platform: backside stick-slip ------------------------------------
    def _backside_limits(self, inputs: StepInputs) -> np.ndarray:
        """(n,) backside friction torque mu_b * W * r_eff of every step, N.mm (inf when mu_b
        is, and for a fixed bearing)."""
        mu = self.setup.backside_friction
        w = np.asarray(inputs.axial_force_N, float)
        if self.setup.bearing != "rotating" or np.isinf(mu):
            return np.full(len(w), np.inf)
        return mu * w * self.setup.backside_radius_mm

    def _backside_mode(self, limit: float, beta: float) -> None:
        """Stuck at ``beta``, or slipping at zero torque when there is no friction at all."""
        if limit > 0:
            self._stick(beta)
        else:
            self._slip(0.0)

    def _stuck_inputs(self, inputs: StepInputs, beta: float) -> StepInputs:
        """Inputs of a stuck platform: in displacement control the top rotation is prescribed
        (tray IE minus the bottom rotation ``beta``, rad)."""
        if self.setup.control != "displacement" or beta == 0.0:
            return inputs
        # the same object for the same beta and inputs: _tangent_guess linearises about the
        # step before only when its inputs are these (a new copy every step disabled it)
        cached = self._stuck_cache
        if cached is not None and cached[0] == beta and cached[1] is inputs:
            return cached[2]
        stuck = replace(inputs, ie_deg=np.asarray(inputs.ie_deg, float) - np.degrees(beta))
        self._stuck_cache = (beta, inputs, stuck)
        return stuck

    def _backside_step(self, inputs, step, poses, q, prev, beta, limit):
        """(solved, beta, slipping) of one step by the stick-slip return map."""
        ms = self.setup.medial_sign
        sign = 0.0
        if limit > 0:
            # the slip solve below starts from the step before, as if this stuck attempt had
            # not been made (its linearisation and miss), not from the quadratic extrapolation
            before = self._converged, self._tangent_miss
            self._stick(beta)
            solved = self._solve(self._stuck_inputs(inputs, beta), step, poses, q, prev)
            # generalised articular IE torque on the femur (the axial load has no IE moment)
            torque = ms * solved[5][2]
            if abs(torque) <= limit:
                return solved, beta, False
            sign = float(np.sign(torque))
            self._converged, self._tangent_miss = before
        self._slip(-sign * limit)
        solved = self._solve(inputs, step, poses, q, prev)
        top = solved[0][IE]
        if self.setup.control == "displacement":
            return solved, float(np.radians(inputs.ie_deg[step]) - top), True
        tray = self._tray_angle(inputs, step, -sign * limit, stuck=top + beta)
        return solved, tray - top, True

    def _tray_angle(self, inputs, step, transmitted_Nmm: float, *, stuck: float) -> float:
        """Tray IE (rad) where applied torque minus spring equals the transmitted torque.

        Force control: the tray carries the applied IE torque and the IE springs and passes
        ``transmitted_Nmm`` to the insert through the backside. Inside the dead zone (no
        spring torque needed) and without a spring the angle is not determined: the tray
        stays where it was (``stuck``), clipped into the dead zone.
        """
        r = self.setup.restraint
        k_ie = r.ie_stiffness_Nmm_per_deg * 180.0 / np.pi
        if k_ie == 0:
            return stuck
        stretch = (inputs.ie_torque_Nm[step] * 1000.0 - transmitted_Nmm) / k_ie
        return r.ie_angle(stretch, near=stuck)

    # ---- recovery of a failed step --------------------------------------------------
    def _subdivided(self, prev: np.ndarray, inputs: StepInputs, step: int, first):
        """Solve ``step`` by continuation from the converged previous pose ``prev``.

        The prescribed inputs are interpolated linearly from the previous step to this one
        in 2, 4 then 8 sub-steps, each solved from the last (its friction slipping from the
        sub-step before); the step itself is then solved from the last sub-step's pose with
        the real previous pose, so the equilibrium is the one of the undivided step. Raises
        ``first`` (the error of the first attempt) with the recovery named when all fail.
        """
        free = self.free
        for parts in SUBDIVISIONS:
            sub = _sub_steps(inputs, step, parts)
            q = prev.copy()
            q_from = prev
            try:
                for j in range(1, parts + 1):
                    guess = _prescribed_pose(sub, j)
                    guess[free] = q[free]
                    q = self.solve_step(guess, q_from, sub, j, patience=PATIENCE)[0]
                    q_from = q
                guess = _prescribed_pose(inputs, step)
                guess[free] = q[free]
                return self.solve_step(guess, prev, inputs, step, patience=PATIENCE)
            except ConvergenceError:
                continue
        raise _after_recovery(first, f"and in {SUBDIVISIONS[-1]} sub-steps from the previous step")

    def _load_continuation(self, q: np.ndarray, q_prev: np.ndarray, inputs: StepInputs, first):
        """The first step solved with its loads ramped up (LOAD_FRACTIONS, then in full)."""
        free = self.free
        try:
            for fraction in LOAD_FRACTIONS:
                q = self.solve_step(q, q_prev, _scaled_loads(inputs, 0, fraction), 0)[0]
            guess = _prescribed_pose(inputs, 0)
            guess[free] = q[free]
            return self.solve_step(guess, q_prev, inputs, 0, patience=PATIENCE)[0]
        except ConvergenceError:
            raise _after_recovery(first, "and with the loads ramped up") from None

    def sliding_increments(self, poses: np.ndarray, nodes=None) -> np.ndarray:
        """(n, k, 2) mm: the femoral material point at each node from step j to j + 1.

        Forward differences, periodic (the last step slides into the first). ``nodes``
        restricts the computation to some articular nodes (default all).
        """
        ms = self.setup.medial_sign
        poses = np.asarray(poses, float)
        # pose_transform of every step at once (a loop of 3 x 3 products cost 5 ms a cycle)
        rots = (
            rotation_matrix(2, ms * poses[:, IE])
            @ rotation_matrix(1, poses[:, VV])
            @ rotation_matrix(0, poses[:, FLEX])
        )
        orgs = self.origin_T + poses[:, 3:]
        nxt = np.roll(np.arange(len(poses)), -1)
        sel = slice(None) if nodes is None else nodes
        x = self.foundation.positions[sel]
        # relative motion T_{j+1} T_j^{-1}: x -> R_rel (x - o_j) + o_{j+1}
        rel_t = np.matmul(rots, rots[nxt].transpose(0, 2, 1))  # R_rel^T
        # ds_ji . e_i = x_i A_j e_i + (o_{j+1} - o_j A_j) . e_i - x_i . e_i with A_j = R_rel^T,
        # as products of (n, 9) and (9, k) tables: no (n, k, 3) temporaries (memory at 40k)
        shift = orgs[nxt] - np.einsum("ja,jab->jb", orgs, rel_t)
        out = np.empty((len(poses), len(x), 2))
        for c, e in enumerate((self.e_ml[sel], self.e_ap[sel])):
            xe = (x[:, :, None] * e[:, None, :]).reshape(len(x), 9)
            out[..., c] = rel_t.reshape(-1, 9) @ xe.T + shift @ e.T - (x * e).sum(axis=1)[None, :]
        return out

    def _result(self, inputs, poses, pressure, forces, moments, residual, iterations):
        fd = self.foundation
        touched = np.flatnonzero((pressure > 0).any(axis=0))
        # per-step sums over the touched nodes only, as products with per-node weights
        p_t = pressure[:, touched]
        area_t = fd.areas[touched]
        med = self.medial[touched].astype(float)
        lat = 1.0 - med
        vertical = area_t * fd.normals[touched, 2]
        chi_t = (p_t > 0).astype(float)
        # the touched nodes' increments only: the other columns would be zeros (68 MB at 40k)
        slides = TouchedSlides(
            nodes=touched.astype(np.int64),
            values_mm=self.sliding_increments(poses, touched),
            n_nodes=pressure.shape[1],
        )
        pose_out = poses.copy()
        pose_out[:, list(ROTATIONAL)] = np.degrees(poses[:, list(ROTATIONAL)])
        pose_out[:, AP] = poses[:, AP]
        return CycleResult(
            time_pct=np.asarray(inputs.time_pct, float),
            pose=pose_out,
            axial_force_N=np.asarray(inputs.axial_force_N, float),
            contact_force_N=forces,
            contact_moment_Nmm=moments,
            medial_force_N=p_t @ (vertical * med),
            lateral_force_N=p_t @ (vertical * lat),
            medial_area_mm2=chi_t @ (area_t * med),
            lateral_area_mm2=chi_t @ (area_t * lat),
            peak_pressure_MPa=p_t.max(axis=1, initial=0.0),
            residual=residual,
            iterations=iterations,
            pressure_MPa=pressure,
            slides_mm=slides,
        )


#: The solver's own evaluation (``CycleSolver._loop_ready``: a replaced one runs the Python loop).
_EVALUATE = CycleSolver._evaluate
#: ``step_kernel._run``'s wall arguments when the walled nodes go back to Python.
_NO_PARAMS = np.zeros(0)
_NO_FIXED = np.zeros(0, dtype=np.int64)

"""One gait cycle of a case on a given insert surface: contact, kinematics, wear per node.

This is the step ``case -> geometry -> cycle -> wear`` of the pipeline. ``CycleModel`` holds
what does not change while the insert wears (the femoral radius field, the simulator set-up,
the resampled inputs, the wear-law choice); ``CycleModel.run`` takes the current insert mesh
and returns a ``CycleOutcome``.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import ThreadpoolController

from adaptive_wear import integrals_kernel, ligaments
from adaptive_wear.foundation import FemoralField, Foundation, dilatational_modulus
from adaptive_wear.integrals import (
    CycleIntegrals,
    cycle_integrals,
    integrals_from_sums,
    scatter_nodes,
)
from adaptive_wear.profiles import BUILTIN, get_profile, resample, scaled
from adaptive_wear.simulator import (
    CycleResult,
    CycleSolver,
    Restraint,
    SimulatorSetup,
    StepInputs,
    tibial_axis_offsets,
)
from adaptive_wear.wear_laws import (
    contact_area_law,
    get_law,
    law_names,
    rates_from_depths,
    table_law,
    wear_depths,
)
from meshing.surface import TriMesh

#: Angular margin of the femoral radius field around the flexion range, deg.
FIELD_THETA_MARGIN_DEG = 50.0


@dataclass(frozen=True, eq=False)
class CycleOutcome:
    """One cycle on one insert surface.

    result : per-step kinematics and per-node pressure and sliding (simulator.CycleResult)
    integrals : per-node cycle sums and cross-shear (integrals.CycleIntegrals)
    nodes : (k,) articular vertex ids of the insert mesh the arrays refer to
    node_areas_mm2 : (k,) tributary areas
    depths_mm_per_cycle : {law: (k,)} wear depth per cycle of every law
    rates : {law: {"volume_mm3_per_Mc", "mass_mg_per_Mc", "max_depth_mm_per_Mc"}}
    law : the case's law
    """

    result: CycleResult
    integrals: CycleIntegrals
    nodes: np.ndarray
    node_areas_mm2: np.ndarray
    depths_mm_per_cycle: dict
    rates: dict
    law: str

    @property
    def depth_per_cycle_mm(self) -> np.ndarray:
        """(k,) wear depth per cycle of the case's law, mm."""
        return self.depths_mm_per_cycle[self.law]

    @property
    def rate_mm3_per_Mc(self) -> float:
        return self.rates[self.law]["volume_mm3_per_Mc"]


def sliding_integrals(result: CycleResult, *, period_s: float) -> CycleIntegrals:
    """Per-node cycle integrals by the trapezoidal rule over each sliding increment.

    The increment from step j to j + 1 counts with the mean of its end values: contact
    chi = (chi_j + chi_j+1) / 2 for the distances (S, ML, AP, the distance tensor) and
    p = (p_j + p_j+1) / 2 for the pressure-weighted ones (pS, the work tensor), so a node
    entering or leaving contact counts half of that step. This is second order in the time
    step (the one-sided rule underestimated the demo's A/(A+B) wear by 7 % at 100 steps).
    Peak and mean pressure and the contact fraction are those of the steps themselves.
    """
    n_steps = len(result.pressure_MPa)
    if n_steps and integrals_kernel.enabled():
        # the same sums node by node, compiled (integrals_kernel), over the touched nodes
        slides = result.touched_slides  # not the dense slides_mm: mostly zeros, 68 MB at 40k
        touched, sums = integrals_kernel.node_sums(
            result.pressure_MPa, slides.values_mm, trapezoid=True, slide_nodes=slides.nodes
        )
        return integrals_from_sums(touched, sums, n_steps=n_steps, period_s=period_s)
    # only nodes touched during the cycle carry anything; the rest are zeros
    touched = (result.pressure_MPa > 0).any(axis=0)
    p = result.pressure_MPa[:, touched]
    chi = (p > 0).astype(float)
    chi_mid = 0.5 * (chi + np.roll(chi, -1, axis=0))
    p_mid = 0.5 * (p + np.roll(p, -1, axis=0))
    # cycle_integrals weights |ds| by the pressure it is given: feed it chi * ds and p / chi
    scaled_p = np.divide(p_mid, chi_mid, out=np.zeros_like(p_mid), where=chi_mid > 0)
    slides = result.slides_mm[:, touched] * chi_mid[..., None]
    integrals = cycle_integrals(scaled_p, slides, period_s=period_s)
    n_contact = chi.sum(axis=0)
    fraction = n_contact / len(p)
    touched_only = replace(
        integrals,
        pressure_max_MPa=p.max(axis=0),
        pressure_mean_MPa=p.sum(axis=0) / n_contact,
        contact_fraction=fraction,
        contact_time_s=None if period_s is None else fraction * period_s,
    )
    return scatter_nodes(touched_only, touched)


#: Resampled inputs this process computed (:func:`step_inputs`), by everything they are a
#: function of; most recent last, at most STEP_INPUTS_CACHE_SIZE. A sweep of friction or
#: load offset resamples the same profile for every sample otherwise (10.8 ms, issue 15).
STEP_INPUTS_CACHE_SIZE = 16
_STEP_INPUTS: dict = {}
_STEP_INPUTS_LOCK = threading.Lock()


def step_inputs(case) -> StepInputs:
    """The case's profile, scaled and resampled periodically to ``steps_per_cycle``.

    A pure function of :func:`_step_inputs_key` (the profile, by name or by the CSV file's
    content, the control, the load and kinematics scales, the step count, the IE axis
    offsets and ``geometry.medial``), so a process computes it once per key and hands out
    copies (:func:`_step_inputs_of` computes it from those values alone).
    """
    key = _step_inputs_key(case)
    if key is None:  # an unreadable profile file: raise its error as before
        return _step_inputs_of(*_step_inputs_args(case))
    with _STEP_INPUTS_LOCK:
        hit = _STEP_INPUTS.pop(key, None)
        if hit is not None:
            _STEP_INPUTS[key] = hit
    if hit is None:
        hit = _step_inputs_of(*_step_inputs_args(case))
        with _STEP_INPUTS_LOCK:
            _STEP_INPUTS[key] = hit
            while len(_STEP_INPUTS) > STEP_INPUTS_CACHE_SIZE:
                _STEP_INPUTS.pop(next(iter(_STEP_INPUTS)))
    # copies: a caller that writes into its arrays cannot change another's
    return replace(hit, **{k: None if v is None else v.copy() for k, v in vars(hit).items()})


def step_inputs_cache() -> list:
    """This process's cached :func:`step_inputs` values, (key, value) oldest first: what a
    forked child that built a sweep's first sample sends back (sweep._prepare)."""
    with _STEP_INPUTS_LOCK:
        return list(_STEP_INPUTS.items())


def add_step_inputs_cache(items) -> None:
    """Add :func:`step_inputs_cache`'s entries of another process to this one's cache
    (exact values of the same pure function of their keys); existing entries are kept."""
    with _STEP_INPUTS_LOCK:
        for key, value in items:
            _STEP_INPUTS.setdefault(key, value)
        while len(_STEP_INPUTS) > STEP_INPUTS_CACHE_SIZE:
            _STEP_INPUTS.pop(next(iter(_STEP_INPUTS)))


def _step_inputs_args(case) -> tuple:
    """Everything :func:`step_inputs` reads of a case, in :func:`_step_inputs_of`'s order."""
    sim = case.section("simulator")
    return (
        sim["profile"],
        sim["control"],
        sim["load_scale"],
        sim["kinematics_scale"],
        sim["steps_per_cycle"],
        sim["ie_axis_medial_mm"],
        sim["ie_axis_anterior_mm"],
        case.get("geometry.medial"),
    )


def _step_inputs_key(case):
    """The cache key of :func:`step_inputs`: its arguments, floats by their exact repr (so
    -0.0 and 0.0 differ), a profile file by its path and a digest of its bytes (an edited
    file is a new key). None when the file cannot be read."""
    import hashlib
    from pathlib import Path

    profile, *rest = _step_inputs_args(case)
    if isinstance(profile, str) and profile in BUILTIN:
        pkey = ("built-in", profile, None)
    else:
        try:
            path = Path(profile).resolve()
            pkey = ("file", str(path), hashlib.blake2b(path.read_bytes()).hexdigest())
        except (OSError, TypeError, ValueError):
            return None
    return (pkey, *(repr(float(x)) if isinstance(x, float) else repr(x) for x in rest))


def _step_inputs_of(
    profile_name, control, load_scale, kinematics_scale, steps, medial, anterior, medial_side
) -> StepInputs:
    """:func:`step_inputs` from the values it reads (no cache)."""
    profile = get_profile(profile_name, control)
    profile = scaled(profile, load=load_scale, kinematics=kinematics_scale)
    profile = resample(profile, steps)
    c = profile.columns
    axis_ml = axis_ap = None
    if c.get("ie_deg") is not None and (medial or anterior):
        # the tibia turns about an axis fixed in it, away from the femoral origin
        axis_ml, axis_ap = tibial_axis_offsets(
            c["ie_deg"],
            axis_medial_mm=medial,
            axis_anterior_mm=anterior,
            medial_sign=1 if medial_side == "+x" else -1,
        )
    return StepInputs(
        time_pct=np.asarray(profile.time_pct),
        flexion_deg=c["flexion_deg"],
        axial_force_N=c["axial_force_N"],
        ap_mm=c.get("ap_mm"),
        ie_deg=c.get("ie_deg"),
        ap_force_N=c.get("ap_force_N"),
        ie_torque_Nm=c.get("ie_torque_Nm"),
        axis_ml_mm=axis_ml,
        axis_ap_mm=axis_ap,
    )


#: Faces of the insert whose outward normal points down more steeply than this (cosine)
#: form the tray side that carries the backside friction of a rotating platform.
TRAY_SIDE_NORMAL_Z = -0.7


def footprint_radius_mm(mesh: TriMesh, *, axis_xy_mm) -> float:
    """Effective radius of the backside friction torque of an insert, mm.

    Under a uniform pressure on the tray side (faces facing down), a friction coefficient
    mu_b and an axial load W give the torque mu_b W r_eff about a vertical axis through
    ``axis_xy_mm`` (2,), with r_eff the area-weighted mean distance of the tray side from that
    axis (2/3 of the radius for a disc). Uniform pressure is an assumption: the condylar
    loads make it larger under the condyles.
    """
    down = mesh.face_normals[:, 2] < TRAY_SIDE_NORMAL_Z
    if not down.any():
        return 0.0
    area = mesh.face_areas[down]
    # the centroids of the tray side's faces only (TriMesh.face_centroids' row means), not
    # all faces': nothing else reads the insert's centroids before the first cycle
    centroids = mesh.vertices[mesh.faces[down]].mean(axis=1)
    r = np.linalg.norm(centroids[:, :2] - np.asarray(axis_xy_mm, float), axis=1)
    return float((area * r).sum() / area.sum())


def simulator_setup(
    case, medial_sign: int, *, backside_radius_mm: float | None = None
) -> SimulatorSetup:
    """The case's simulator set-up.

    backside_radius_mm : the insert's backside friction radius (:func:`footprint_radius_mm`),
        used unless the case sets ``simulator.backside_radius_mm``
    """
    sim = case.section("simulator")
    r = sim["restraint"]
    radius = sim.get("backside_radius_mm", backside_radius_mm)
    return SimulatorSetup(
        control=sim["control"],
        friction=sim["friction"],
        load_offset_ml_mm=sim["load_offset_ml_mm"],
        medial_sign=medial_sign,
        free=("ml",) if sim["ml"] == "free" else (),
        bearing=sim["bearing"],
        backside_friction=sim["backside_friction"],
        backside_radius_mm=float(radius or 0.0),
        restraint=Restraint(
            ap_stiffness_N_per_mm=r["ap_stiffness_N_per_mm"],
            ie_stiffness_Nmm_per_deg=r["ie_stiffness_Nmm_per_deg"],
            ap_dead_zone_mm=r["ap_dead_zone_mm"],
            ie_dead_zone_deg=r["ie_dead_zone_deg"],
            ap_toe_mm=r["ap_toe_mm"],
            ie_toe_deg=r["ie_toe_deg"],
        ),
        # virtual ligaments (restraint preset "ligaments"; docs/simulator.md)
        ligaments=ligaments.lenhart2015(medial_sign=medial_sign, **sim["ligaments"])
        if "ligaments" in sim
        else None,
    )


def case_law(case):
    """The case's wear law (a WearLaw) and the parametrised laws it defines."""
    wear = case.section("wear")
    extra = []
    if wear.get("contact_area"):
        t = wear["contact_area"]
        extra.append(contact_area_law(list(zip(t["cs"], t["c"], strict=True))))
    if wear.get("table"):
        t = wear["table"]
        extra.append(table_law(t["cs"], t["p_MPa"], t["k"]))
    by_name = {law.name: law for law in extra}
    name = wear["law"]
    law = by_name[name] if name in by_name else get_law(name)
    return law, extra


def field_spacing_mm(femoral_mesh: TriMesh, insert_mesh: TriMesh) -> float:
    """Radius-field spacing: a quarter of the finer mesh's median edge, 0.1..0.5 mm."""
    # TriMesh.median_edge_mm is kept on the mesh: the models of one geometry's cases read it
    edges = [m.median_edge_mm for m in (femoral_mesh, insert_mesh)]
    return float(np.clip(min(edges) / 4.0, 0.1, 0.5))


#: Femoral fields this process cast, by the femur's content and the grid (FIELD_CACHE_SIZE
#: most recent): geometries that differ in the insert only (a sweep of insert parameters,
#: library cases on one femur design) regenerate the same femur, and its field is the same
#: ray cast (0.15-0.2 s of each CycleModel on the demo). Two: a sweep that varies the femur
#: gains nothing from more, and each held field is up to ~10 MB at 40k nodes.
FIELD_CACHE_SIZE = 2
_FIELDS: dict = {}


def femoral_field(
    mesh: TriMesh, *, spacing_mm: float, theta_range_deg: tuple[float, float]
) -> FemoralField:
    """``FemoralField.from_mesh(mesh, ...)``, reused when this process already cast it on a
    femur with the same vertices and faces (bytes, dtypes and shapes) and the same grid.

    The field is a pure function of those inputs, so a hit is the same field bit for bit;
    the object is shared (as ``sweep.shared_parts`` shares it between the cases of a
    geometry), which the field's users treat as read-only.
    """
    import hashlib

    v = np.ascontiguousarray(mesh.vertices)
    f = np.ascontiguousarray(mesh.faces)
    h = hashlib.blake2b(digest_size=20)
    for a in (v, f):
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
    key = (h.hexdigest(), float(spacing_mm), tuple(float(t) for t in theta_range_deg))
    hit = _FIELDS.pop(key, None)
    if hit is None:
        hit = FemoralField.from_mesh(mesh, spacing_mm=spacing_mm, theta_range_deg=theta_range_deg)
    _FIELDS[key] = hit  # most recent last
    while len(_FIELDS) > FIELD_CACHE_SIZE:
        _FIELDS.pop(next(iter(_FIELDS)))
    return hit


def _rates(depths: dict, node_areas_mm2: np.ndarray, *, density_mg_per_mm3: float) -> dict:
    """``wear_laws.rates_from_depths`` over the nodes where some law wears.

    The other nodes add exactly zero to every volume and their zeros do not change the
    maximum depth (taken with initial 0), so the rates are the same up to the summation
    order. Why: ``np.dot`` of more than 10,000 entries goes to OpenBLAS's threaded kernel,
    which costs 50-300 us a call on a loaded 2-core machine (measured 0.08 s CPU for the
    laws of one 10k-node cycle), against a few us single-threaded on the worn nodes.
    """
    worn = np.zeros(node_areas_mm2.shape, dtype=bool)
    for depth in depths.values():
        worn |= depth != 0
    return rates_from_depths(
        {law: depth[worn] for law, depth in depths.items()},
        node_areas_mm2[worn],
        density_mg_per_mm3=density_mg_per_mm3,
    )


#: (number of modules imported when it was made, ThreadpoolController) of this process
_POOLS: list = [-1, None]


def _blas_single_threaded():
    """``threadpoolctl.threadpool_limits(limits=1, user_api="blas")`` without its scan of
    the loaded libraries at every call (1.4-5 ms a cycle, issue 15): one controller is
    kept and made again whenever a module was imported since, since a library (scipy's
    own OpenBLAS, say) is loaded by an import. The limit itself (set to one thread on
    entry, the previous counts restored on exit) is the same."""
    n = len(sys.modules)
    if _POOLS[1] is None or _POOLS[0] != n:
        _POOLS[:] = [n, ThreadpoolController()]
    return _POOLS[1].limit(limits=1, user_api="blas")


class CycleModel:
    """What stays fixed while the insert wears: femur field, simulator set-up, inputs, law."""

    def __init__(self, case, geometry, *, field: FemoralField | None = None):
        self.case = case
        self.geometry = geometry
        self.inputs = step_inputs(case)
        self.setup = simulator_setup(
            case,
            geometry.medial_sign,
            backside_radius_mm=footprint_radius_mm(
                geometry.insert.mesh, axis_xy_mm=np.asarray(geometry.femoral.origin_T)[:2]
            ),
        )
        mat = case.section("material")
        self.modulus_MPa = dilatational_modulus(mat["elastic_modulus_MPa"], mat["poisson_ratio"])
        self.contact_law = mat["contact_law"]
        self.law, self.extra_laws = case_law(case)
        wear = case.section("wear")
        self.constants = dict(wear.get("constants") or {})
        self.constant_set = wear["constant_set"]
        self.density = wear["density_mg_per_mm3"]
        self.period_s = case.section("simulator")["cycle_period_s"]
        if field is None:
            flex = self.inputs.flexion_deg
            lo = max(float(flex.min()) - FIELD_THETA_MARGIN_DEG, -150.0)
            hi = min(float(flex.max()) + FIELD_THETA_MARGIN_DEG, 210.0)
            field = femoral_field(
                geometry.femoral.mesh,
                spacing_mm=field_spacing_mm(geometry.femoral.mesh, geometry.insert.mesh),
                theta_range_deg=(lo, hi),
            )
        self.field = field
        self.origin_T = np.asarray(geometry.femoral.origin_T, float)
        # wear.compartment (issue 13): a UKA tested beside a partner UKA is weighed alone;
        # the partner carries load but its wear is not counted (+1/-1: the worn x side)
        side = case.section("wear").get("compartment")
        ms = geometry.medial_sign
        self.worn_sign = 0 if side is None else (ms if side == "medial" else -ms)

    def foundation(self, mesh: TriMesh, nodes: np.ndarray, thickness_mm: np.ndarray):
        return Foundation(
            positions=mesh.vertices[nodes],
            normals=mesh.vertex_normals[nodes],
            areas=mesh.vertex_areas[nodes],
            thickness=thickness_mm,
            modulus_MPa=self.modulus_MPa,
            law=self.contact_law,
            field=self.field,
        )

    def run(
        self,
        mesh: TriMesh,
        nodes: np.ndarray,
        thickness_mm: np.ndarray,
        *,
        initial_pose: np.ndarray | None = None,
    ) -> CycleOutcome:
        """Simulate one cycle on the insert surface ``mesh`` (articular ``nodes``)."""
        with _blas_single_threaded():
            return self._run(mesh, nodes, thickness_mm, initial_pose=initial_pose)

    def _run(self, mesh, nodes, thickness_mm, *, initial_pose) -> CycleOutcome:
        fd = self.foundation(mesh, nodes, thickness_mm)
        solver = CycleSolver(
            fd,
            origin_T=self.origin_T,
            setup=self.setup,
            compartment_x_mm=float(self.origin_T[0]),
        )
        result = solver.run(self.inputs, initial=initial_pose)
        integrals = sliding_integrals(result, period_s=self.period_s)
        known = {*law_names(), *(law.name for law in self.extra_laws)}
        depths = wear_depths(
            integrals,
            constants={k: v for k, v in self.constants.items() if k in known},
            constant_set=self.constant_set,
            extra_laws=self.extra_laws,
        )
        if self.worn_sign:
            keep = self.worn_sign * (mesh.vertices[nodes, 0] - self.origin_T[0]) > 0
            depths = {k: np.where(keep, v, 0.0) for k, v in depths.items()}
        return CycleOutcome(
            result=result,
            integrals=integrals,
            nodes=np.asarray(nodes),
            node_areas_mm2=fd.areas,
            depths_mm_per_cycle=depths,
            rates=_rates(depths, fd.areas, density_mg_per_mm3=self.density),
            law=self.law.name,
        )

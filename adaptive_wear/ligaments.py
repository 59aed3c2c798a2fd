"""Virtual ligaments: bundles between the femur and the tibia with the Blankevoort 1991 law.

What a knee simulator's "virtual soft tissue" computes: a set of ligament bundles, each a
nonlinear spring between an insertion point on the femur and one on the tibia, whose
forces the machine's AP and IE actuators then apply (docs/simulator.md, "Virtual
ligaments").

The law (Blankevoort & Huiskes, J Biomech Eng 1991;113:263-9, as OpenSim JAM's
``Blankevoort1991Ligament`` cites it; read in its implementation,
src/Blankevoort1991Ligament.cpp of clnsmith/opensim-jam, not in the paper), with strain
e = L / L_slack - 1, stiffness k (N per unit strain) and transition strain
e_t = 2 eps_l = 0.06::

    f = 0                          e <= 0      (slack)
    f = k e^2 / (2 e_t)            0 < e < e_t (toe: the rate rises linearly to k)
    f = k (e - e_t / 2)            e >= e_t    (linear)

The slack length follows from the reference strain e_ref at the reference pose:
L_slack = L_ref / (1 + e_ref).

Bundles (:data:`LENHART2015`): the tibiofemoral bundles of the OpenSim knee model of
Lenhart et al. 2015 (Ann Biomed Eng 43(11):2675-85, as the model file cites it; the paper
was not read), ``models/lenhart2015/lenhart2015.osim``
of clnsmith/opensim-jam: insertion points (femur_distal_r and tibia_proximal_r frames),
``linear_stiffness`` as given, and the reference strain at the model's default pose (all
knee coordinates 0) computed from the file's ``slack_length`` and the straight line
between the two points (most come out as the round values the model was built with,
e.g. LCL 0.06, PCLal1 0.03, ACLam1 -0.14). The patellofemoral bundles (patellar tendon,
PFLs), the ITB and the wrapping surfaces of the MCL and the capsule are left out: paths are
straight lines (an assumption).

Mapping to this project's frames (CONVENTIONS.md; assumptions, docs/simulator.md): the
OpenSim knee frames (X anterior, Y superior, Z lateral of a right knee; m) are placed with
their common origin at the femoral origin at neutral, 0 deg flexion, axes parallel, no
scaling: x = medial_sign * (-Z), y = X, z = Y, in mm. A femoral point is then fixed in F
and a tibial point in T; tibial points are stored relative to the femoral origin at
neutral (T's axes, origin at ``femoral.origin_T``), so a pose enters as the rotation and
the femoral origin's displacement q[ML, AP, SI] from neutral. That model's tibial cartilage lies
about 20-24 mm below its knee origin (lenhart2015-R-tibia-cartilage.stl: medial surface
median -23.6 mm, lateral -21.8 mm), the library's J-curve femoral origin 21.8 mm above its
lowest point, so the two knees' joint lines roughly coincide.

Arrays: n bundles; points (n, 3) mm; stiffness (n,) N per unit strain; forces N; moments
N.mm about the femoral origin (the solver's reference point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adaptive_wear import contact_kernel
from adaptive_wear.solver_kernel import _toe_linear

#: Strain at the end of the toe region, 2 eps_l (Blankevoort 1991; OpenSim's default
#: ``transition_strain``, also the value of every bundle of lenhart2015.osim).
TRANSITION_STRAIN = 0.06

#: Ligament groups a case can remove or scale (``simulator.ligaments``): the bundle name
#: prefixes of lenhart2015.osim, MCL = its MCLs, MCLd and MCLp bundles, CAP = pCAP.
LIGAMENT_GROUPS = ("ACL", "PCL", "MCL", "LCL", "PFL", "CAP")

#: (name, group, femoral point, tibial point (OpenSim X ant, Y sup, Z lat of a right knee,
#: mm), linear stiffness N per unit strain, reference strain at the default pose), read from
#: lenhart2015.osim (clnsmith/opensim-jam, models/lenhart2015; commit fb77705).
LENHART2015 = (
    ("MCLd1", "MCL", (-1.7455, -0.4574, -37.2690), (-0.2152, -31.8530, -31.3790), 500.0, 0.0400),
    ("MCLd2", "MCL", (2.8899, -0.6742, -38.0350), (4.9463, -31.2620, -31.3790), 500.0, -0.0400),
    ("MCLd3", "MCL", (3.8775, 3.6824, -39.0330), (5.4198, -32.6270, -31.4670), 500.0, 0.0000),
    ("MCLd4", "MCL", (0.9618, 1.4429, -38.2360), (2.6082, -32.4140, -31.4270), 500.0, 0.0400),
    ("MCLd5", "MCL", (-1.0825, 4.6882, -38.6690), (-0.0929, -33.3870, -31.4240), 500.0, 0.0400),
    ("MCLs1", "MCL", (5.3709, 8.3394, -40.6500), (14.3230, -61.1310, -15.4660), 500.0, 0.0292),
    ("MCLs2", "MCL", (5.6326, 15.2750, -40.5950), (19.2340, -71.4380, -10.9420), 500.0, 0.0317),
    ("MCLs3", "MCL", (-0.4051, 16.5410, -38.8780), (1.1834, -55.4700, -21.5420), 500.0, 0.0382),
    ("MCLs4", "MCL", (-1.1507, 8.0931, -39.4820), (6.5168, -74.8290, -17.3410), 500.0, 0.0474),
    ("MCLs5", "MCL", (2.5007, 11.5340, -40.6240), (11.9190, -65.7620, -16.4440), 500.0, 0.0435),
    ("MCLs6", "MCL", (0.9205, 13.4230, -40.2660), (7.1679, -60.7500, -19.4810), 500.0, 0.0428),
    ("ACLpl1", "ACL", (-3.8361, -0.0309, 7.0808), (10.1360, -20.4820, -0.3619), 820.0, 0.0300),
    ("ACLpl2", "ACL", (-3.8641, -3.0479, 7.2371), (10.0710, -21.3220, 3.9158), 820.0, 0.0100),
    ("ACLpl3", "ACL", (-1.2585, -0.6144, 5.7780), (14.1230, -21.7930, 1.4326), 820.0, -0.0500),
    ("ACLpl4", "ACL", (-0.4973, -4.8442, 6.1921), (14.3110, -21.4650, 4.8355), 820.0, -0.1200),
    ("ACLpl5", "ACL", (-1.5255, -2.1886, 6.2745), (12.2010, -21.3040, 1.7124), 820.0, -0.0200),
    ("ACLpl6", "ACL", (-2.7392, -3.1662, 6.8024), (12.5310, -21.9760, 4.3276), 820.0, -0.0300),
    ("ACLam1", "ACL", (1.1685, 3.1897, 2.6160), (16.4370, -20.6660, -5.2185), 820.0, -0.1400),
    ("ACLam2", "ACL", (-1.1691, 1.0628, 5.2107), (14.9720, -21.6420, -0.5709), 820.0, -0.0500),
    ("ACLam3", "ACL", (-0.9364, 3.6972, 4.1682), (11.9390, -19.6220, -3.8468), 820.0, -0.0800),
    ("ACLam4", "ACL", (0.8490, 1.0256, 4.0526), (18.5170, -22.1580, -1.8540), 820.0, -0.1400),
    ("ACLam5", "ACL", (0.5646, 2.5467, 3.5650), (16.1320, -20.9300, -3.6845), 820.0, -0.1400),
    ("ACLam6", "ACL", (-0.5733, 1.7233, 4.6087), (16.3870, -21.7400, -1.3455), 820.0, -0.1200),
    ("PCLal1", "PCL", (1.0633, -2.6457, -10.7090), (-14.0490, -31.3900, 2.9368), 900.0, 0.0300),
    ("PCLal2", "PCL", (7.1112, -4.7300, -4.6475), (-10.0990, -25.6600, 2.8800), 900.0, -0.1000),
    ("PCLal3", "PCL", (4.6634, -0.8876, -7.0401), (-12.0550, -28.1370, 3.0545), 900.0, 0.0300),
    ("PCLal4", "PCL", (4.8125, -4.5282, -8.1500), (-12.6950, -30.7860, -2.2615), 900.0, -0.0400),
    ("PCLal5", "PCL", (5.0176, -3.4313, -7.5544), (-12.4100, -29.8080, 0.8955), 900.0, -0.0200),
    ("PCLpm1", "PCL", (4.5535, -5.4955, -9.0256), (-13.9170, -31.7750, -3.3347), 300.0, -0.0500),
    ("PCLpm2", "PCL", (2.2125, -8.2660, -10.6510), (-17.0520, -32.7780, -6.5962), 300.0, -0.1200),
    ("PCLpm3", "PCL", (1.8148, -6.1646, -10.7340), (-13.2280, -29.6160, -6.6956), 300.0, -0.0800),
    ("PCLpm4", "PCL", (6.5082, -7.8452, -8.0514), (-16.2620, -33.4430, -1.4326), 300.0, -0.1200),
    ("PCLpm5", "PCL", (4.8766, -7.8242, -9.7349), (-14.7840, -32.0470, -4.7864), 300.0, -0.1000),
    ("LCL1", "LCL", (-2.1714, 2.0776, 35.4650), (-13.2170, -48.2690, 43.1570), 600.0, 0.0600),
    ("LCL2", "LCL", (-2.1909, 6.0450, 35.6420), (-14.8420, -50.7710, 45.5640), 600.0, 0.0600),
    ("LCL3", "LCL", (-0.3760, 3.9832, 36.5230), (-11.8810, -50.6050, 45.4330), 600.0, 0.0600),
    ("LCL4", "LCL", (-0.0305, 6.5622, 36.4880), (-11.7050, -53.1760, 46.3000), 600.0, 0.0600),
    ("MCLp1", "MCL", (-8.0573, -7.1292, -34.7630), (-16.9500, -34.7520, -24.7230), 500.0, 0.0500),
    ("MCLp2", "MCL", (-5.5986, -6.3413, -35.4200), (-15.4000, -34.9260, -26.8400), 500.0, 0.0500),
    ("MCLp3", "MCL", (-7.2934, -9.7238, -34.1570), (-15.1440, -37.3350, -24.7470), 500.0, 0.0188),
    ("MCLp4", "MCL", (-4.6077, -9.5908, -34.7890), (-12.9300, -37.1910, -26.7700), 500.0, -0.0200),
    ("MCLp5", "MCL", (-6.3085, -8.3706, -34.7880), (-15.1990, -36.1500, -25.6920), 500.0, 0.0500),
    ("PFL1", "PFL", (-1.7516, -1.1259, 34.8320), (-23.7070, -39.4860, 36.0770), 440.0, 0.0100),
    ("PFL2", "PFL", (-0.9411, -6.4366, 33.9450), (-21.4280, -39.5280, 34.6150), 440.0, -0.1200),
    ("PFL3", "PFL", (4.3500, -2.7203, 36.7740), (-23.2920, -41.4850, 38.8650), 440.0, -0.0300),
    ("PFL4", "PFL", (3.5000, -7.1510, 34.5170), (-21.2610, -41.6710, 38.7330), 440.0, -0.1400),
    ("PFL5", "PFL", (1.7000, -4.8477, 34.4400), (-22.3840, -39.6330, 36.7340), 440.0, -0.1000),
    ("pCAP1", "CAP", (-9.6500, 16.8970, -24.0090), (-19.1730, -33.1680, -17.3950), 500.0, -0.0296),
    ("pCAP2", "CAP", (-9.8390, 16.5830, 24.1130), (-17.4850, -35.6900, 21.4120), 500.0, -0.0304),
    ("pCAP3", "CAP", (-9.6500, 16.8970, -23.0090), (-17.4760, -35.6940, 20.4130), 500.0, -0.0067),
    ("pCAP4", "CAP", (-9.8390, 16.5830, 23.1130), (-19.1800, -33.1640, -16.3950), 500.0, -0.0128),
    ("pCAP5", "CAP", (-9.6500, 16.8970, -20.0090), (-19.2060, -33.1520, -13.3960), 500.0, -0.0289),
    ("pCAP6", "CAP", (-9.8390, 16.5830, 20.1130), (-17.4530, -35.7050, 17.4130), 500.0, -0.0311),
    ("pCAP7", "CAP", (-9.6500, 16.8970, -16.0090), (-19.2370, -33.1360, -9.3957), 500.0, -0.0282),
    ("pCAP8", "CAP", (-9.8390, 16.5830, 16.1130), (-17.4200, -35.7210, 13.4130), 500.0, -0.0318),
)


@dataclass(frozen=True, eq=False)
class Bundles:
    """A set of ligament bundles placed in this project's frames (compared and hashed by
    identity: its fields are arrays, and a SimulatorSetup holding it stays hashable).

    names, groups : (n,) str
    femoral_F_mm : (n, 3) insertion on the femur, in F, mm
    tibial_mm : (n, 3) insertion on the tibia, fixed in T, relative to the femoral origin at
        neutral (T's axes), mm
    stiffness_N : (n,) linear stiffness, N per unit strain
    reference_strain : (n,) strain at the reference pose (neutral, 0 deg flexion)
    slack_mm : (n,) slack length, mm
    """

    names: tuple[str, ...]
    groups: tuple[str, ...]
    femoral_F_mm: np.ndarray
    tibial_mm: np.ndarray
    stiffness_N: np.ndarray
    reference_strain: np.ndarray
    slack_mm: np.ndarray

    def __len__(self) -> int:
        return len(self.names)


def osim_to_project(points_mm: np.ndarray, *, medial_sign: int) -> np.ndarray:
    """(n, 3) OpenSim knee axes (X ant, Y sup, Z lateral of a right knee) -> (x, y, z) here."""
    p = np.asarray(points_mm, float).reshape(-1, 3)
    return np.column_stack([-medial_sign * p[:, 2], p[:, 0], p[:, 1]])


def lenhart2015(
    *,
    medial_sign: int = 1,
    remove: tuple[str, ...] | list[str] = (),
    scale: dict[str, float] | None = None,
) -> Bundles:
    """The tibiofemoral bundles of Lenhart et al. 2015 in this project's frames.

    medial_sign : +1 when +x of T is medial (CONVENTIONS.md)
    remove : groups of :data:`LIGAMENT_GROUPS` left out (e.g. ("ACL",): ACL sacrificed)
    scale : group -> factor on the stiffness of its bundles (e.g. {"MCL": 0.5})
    """
    scale = dict(scale or {})
    bad = [g for g in (*remove, *scale) if g not in LIGAMENT_GROUPS]
    if bad:
        raise ValueError(f"unknown ligament group {bad[0]!r} (allowed: {LIGAMENT_GROUPS})")
    rows = [r for r in LENHART2015 if r[1] not in remove]
    fem = osim_to_project(np.array([r[2] for r in rows]).reshape(-1, 3), medial_sign=medial_sign)
    tib = osim_to_project(np.array([r[3] for r in rows]).reshape(-1, 3), medial_sign=medial_sign)
    k = np.array([r[4] * scale.get(r[1], 1.0) for r in rows], float)
    e_ref = np.array([r[5] for r in rows], float)
    # reference pose: F parallel to T with its origin at origin_T, so the reference
    # length is the distance of the mapped points, as in the OpenSim model at its default
    length = np.linalg.norm(fem - tib, axis=1)
    return Bundles(
        names=tuple(r[0] for r in rows),
        groups=tuple(r[1] for r in rows),
        femoral_F_mm=fem,
        tibial_mm=tib,
        stiffness_N=k,
        reference_strain=e_ref,
        slack_mm=length / (1.0 + e_ref),
    )


def blankevoort_force(
    strain: np.ndarray, *, stiffness_N: np.ndarray, transition_strain: float = TRANSITION_STRAIN
) -> tuple[np.ndarray, np.ndarray]:
    """Tension (N) and its slope d(tension)/d(strain) (N) of each bundle, (n,) each.

    The vectorised numpy form of ``solver_kernel._toe_linear`` (the compiled bundle sums
    call that; equal bit for bit, ``tests/test_solver_compiled_steps.py``), kept as the
    numpy path's independent reference."""
    e = np.asarray(strain, float)
    k = np.asarray(stiffness_N, float)
    et = float(transition_strain)
    toe = (e > 0) & (e < et)
    lin = e >= et
    force = np.where(lin, k * (e - 0.5 * et), np.where(toe, k * e * e / (2.0 * et), 0.0))
    slope = np.where(lin, k, np.where(toe, k * e / et, 0.0))
    return force, slope


def blankevoort_energy(
    strain: np.ndarray,
    *,
    stiffness_N: np.ndarray,
    slack_mm: np.ndarray,
    transition_strain: float = TRANSITION_STRAIN,
) -> np.ndarray:
    """Strain energy of each bundle, N.mm (n,): the integral of the tension over the length
    (OpenSim's computePotentialEnergy, in mm)."""
    e = np.asarray(strain, float)
    k, l0, et = np.asarray(stiffness_N, float), np.asarray(slack_mm, float), transition_strain
    toe = k * l0 * e**3 / (6.0 * et)
    lin = k * l0 * (et * et / 6.0 + 0.5 * e * (e - et))
    return np.where(e >= et, lin, np.where(e > 0, toe, 0.0))


@dataclass(frozen=True)
class LigamentState:
    """Bundle state at one pose.

    femoral_T_mm : (n, 3) femoral insertions (T axes, relative to the neutral origin), mm
    length_mm (mm), strain, tension_N (N), slope_N (d tension / d strain, N) : (n,)
    unit : (n, 3) unit vector from the femoral towards the tibial insertion (the direction
        of each bundle's force on the femur)
    force_N, moment_Nmm : (3,) resultant on the femur, moment about the femoral origin
    """

    femoral_T_mm: np.ndarray
    length_mm: np.ndarray
    strain: np.ndarray
    tension_N: np.ndarray
    slope_N: np.ndarray
    unit: np.ndarray
    force_N: np.ndarray
    moment_Nmm: np.ndarray


def state(bundles: Bundles, *, rotation: np.ndarray, origin_mm: np.ndarray) -> LigamentState:
    """Bundles at a femoral pose: rotation (3, 3) F -> T and the femoral origin (3,), mm,
    relative to its neutral position (the pose's q[ML, AP, SI]). Positions in the result are
    relative to that neutral position too."""
    org = np.asarray(origin_mm, float)
    lever = bundles.femoral_F_mm @ np.asarray(rotation, float).T
    xf = lever + org
    d = bundles.tibial_mm - xf
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    unit = d / length[:, None]
    strain = length / bundles.slack_mm - 1.0
    tension, slope = blankevoort_force(strain, stiffness_N=bundles.stiffness_N)
    f = tension[:, None] * unit
    return LigamentState(
        femoral_T_mm=xf,
        length_mm=length,
        strain=strain,
        tension_N=tension,
        slope_N=slope,
        unit=unit,
        force_N=f.sum(axis=0),
        moment_Nmm=np.cross(lever, f).sum(axis=0),
    )


def energy(bundles: Bundles, *, rotation: np.ndarray, origin_mm: np.ndarray) -> float:
    """Total strain energy of the bundles at a pose, N.mm."""
    st = state(bundles, rotation=rotation, origin_mm=origin_mm)
    e = blankevoort_energy(st.strain, stiffness_N=bundles.stiffness_N, slack_mm=bundles.slack_mm)
    return float(e.sum())


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices of (..., 3) vectors: skew(a) @ b = a x b."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def wrench_stiffness(bundles: Bundles, st: LigamentState, *, origin_mm: np.ndarray) -> np.ndarray:
    """(6, 6) d(force, moment)/d(du, dw): the wrench's change under a rigid motion of the
    femur (translation du of its origin, small rotation dw), moment about the moving origin.

    Per bundle, with lever r (femoral insertion minus origin), unit u towards the tibia,
    tension T and A = (dT/dL) u u^T + (T / L) (I - u u^T) (dF/dx of the femoral point is -A):
    dF/du = -A, dF/dw = A [r]x, dM/du = -[r]x A, dM/dw = [r]x A [r]x + [F]x [r]x.
    """
    lever = st.femoral_T_mm - np.asarray(origin_mm, float)
    u = st.unit
    dtdl = st.slope_N / bundles.slack_mm
    t_over_l = st.tension_N / st.length_mm
    uu = u[:, :, None] * u[:, None, :]
    a = dtdl[:, None, None] * uu + t_over_l[:, None, None] * (np.eye(3) - uu)
    rx = _skew(lever)
    fx = _skew(st.tension_N[:, None] * u)
    k = np.zeros((6, 6))
    k[:3, :3] = -a.sum(axis=0)
    k[:3, 3:] = np.einsum("nij,njk->ik", a, rx)
    k[3:, :3] = -np.einsum("nij,njk->ik", rx, a)
    k[3:, 3:] = np.einsum("nij,njk,nkl->il", rx, a, rx) + np.einsum("nij,njk->ik", fx, rx)
    return k


@contact_kernel._njit
def _loads_kernel(fem, tib, slack, stiff, et, rot, org, gen, k):  # pragma: no cover - numba
    """``gen`` (6,) = wrench (force, moment about ``org``) and ``k`` (6, 6) = its derivative
    under a rigid motion, the sums of :func:`state` and :func:`wrench_stiffness` bundle by
    bundle (compiled: numpy's per-call cost dominated them at a few dozen bundles)."""
    gen[:] = 0.0
    k[:, :] = 0.0
    a = np.empty((3, 3))
    rx = np.empty((3, 3))
    ar = np.empty((3, 3))
    for i in range(fem.shape[0]):
        r0 = rot[0, 0] * fem[i, 0] + rot[0, 1] * fem[i, 1] + rot[0, 2] * fem[i, 2]
        r1 = rot[1, 0] * fem[i, 0] + rot[1, 1] * fem[i, 1] + rot[1, 2] * fem[i, 2]
        r2 = rot[2, 0] * fem[i, 0] + rot[2, 1] * fem[i, 1] + rot[2, 2] * fem[i, 2]
        d0 = tib[i, 0] - org[0] - r0
        d1 = tib[i, 1] - org[1] - r1
        d2 = tib[i, 2] - org[2] - r2
        length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        e = length / slack[i] - 1.0
        if e <= 0.0:
            continue  # slack: no force, no stiffness
        # the toe-then-linear law, the scalar form the restraint springs use too
        t, slope = _toe_linear(e, stiff[i], et)
        u = (d0 / length, d1 / length, d2 / length)
        f = (t * u[0], t * u[1], t * u[2])
        gen[0] += f[0]
        gen[1] += f[1]
        gen[2] += f[2]
        gen[3] += r1 * f[2] - r2 * f[1]
        gen[4] += r2 * f[0] - r0 * f[2]
        gen[5] += r0 * f[1] - r1 * f[0]
        dtdl = slope / slack[i]
        tol = t / length
        for p in range(3):
            for q in range(3):
                uu = u[p] * u[q]
                a[p, q] = dtdl * uu + tol * ((1.0 if p == q else 0.0) - uu)
        rx[0, 0], rx[0, 1], rx[0, 2] = 0.0, -r2, r1
        rx[1, 0], rx[1, 1], rx[1, 2] = r2, 0.0, -r0
        rx[2, 0], rx[2, 1], rx[2, 2] = -r1, r0, 0.0
        for p in range(3):
            for q in range(3):
                ar[p, q] = a[p, 0] * rx[0, q] + a[p, 1] * rx[1, q] + a[p, 2] * rx[2, q]
        fx = ((0.0, -f[2], f[1]), (f[2], 0.0, -f[0]), (-f[1], f[0], 0.0))
        for p in range(3):
            for q in range(3):
                k[p, q] -= a[p, q]
                k[p, 3 + q] += ar[p, q]
                ra = rx[p, 0] * a[0, q] + rx[p, 1] * a[1, q] + rx[p, 2] * a[2, q]
                k[3 + p, q] -= ra
                rar = rx[p, 0] * ar[0, q] + rx[p, 1] * ar[1, q] + rx[p, 2] * ar[2, q]
                fr = fx[p][0] * rx[0, q] + fx[p][1] * rx[1, q] + fx[p][2] * rx[2, q]
                k[3 + p, 3 + q] += rar + fr


def loads(
    bundles: Bundles, *, rotation: np.ndarray, origin_mm: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Wrench (6,) on the femur (force N, moment N.mm about the femoral origin) and its
    derivative (6, 6) under a rigid motion of the femur (:func:`wrench_stiffness`).

    Compiled when :func:`adaptive_wear.contact_kernel.enabled` (the same sums bundle by
    bundle), else from :func:`state` and :func:`wrench_stiffness`."""
    if contact_kernel.enabled():
        gen, k = np.empty(6), np.empty((6, 6))
        _loads_kernel(
            bundles.femoral_F_mm,
            bundles.tibial_mm,
            bundles.slack_mm,
            bundles.stiffness_N,
            TRANSITION_STRAIN,
            np.ascontiguousarray(rotation, dtype=float),
            np.asarray(origin_mm, dtype=float),
            gen,
            k,
        )
        return gen, k
    st = state(bundles, rotation=rotation, origin_mm=origin_mm)
    gen = np.concatenate([st.force_N, st.moment_Nmm])
    return gen, wrench_stiffness(bundles, st, origin_mm=origin_mm)


__all__ = [
    "LENHART2015",
    "LIGAMENT_GROUPS",
    "TRANSITION_STRAIN",
    "Bundles",
    "LigamentState",
    "blankevoort_energy",
    "blankevoort_force",
    "energy",
    "lenhart2015",
    "loads",
    "osim_to_project",
    "state",
    "wrench_stiffness",
]

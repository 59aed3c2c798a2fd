"""The registry of wear laws: the one place a wear law is added (DESIGN.md 4.5).

Every law gives the wear depth per cycle H (mm) at each articular node from the cycle's
``CycleIntegrals``. Each law is ``H = K x D`` where D is the law's driver in the
integrals' own units (lengths in mm) and K its constant. The published constants
(Strickland & Taylor, J Biomech 2009;42:1469, Table 2) take the sliding distance in METRES,
pressure in MPa and give depth in mm, so every driver, being linear in sliding length, is
converted mm -> m by the single factor ``MM_TO_M`` in ``WearLaw.depth``:

    archard          H = K p S              K in mm^3/(N m)   (MPa x m x mm^3/(N m) = mm)
    sliding          H = K S                K in mm/m
    ml_ap            H = K CS_mlap p S      K in mm^3/(N m)
    aab              H = K CS_proj p S      K in mm^3/(N m)
    sigma_star       H = K sigma*^2         K in mm^3/(N m)   (sigma*^2 in MPa.mm -> MPa.m)
    ml_ap_nocp       H = K CS_mlap S        K in mm/m
    aab_nocp         H = K CS_proj S        K in mm/m
    aab_tensor       H = K CS_tensor p S    K in mm^3/(N m)   (K derived, see below)
    aab_nocp_tensor  H = K CS_tensor S      K in mm/m         (K derived, see below)
    cs_floor         H = k(CS_proj) p S     k = K f(CS), K = k_sat in mm^3/(N m)
    cs_floor_area    H = C(CS_proj) S       C = K f(CS), K = C_sat in mm/m

``p S`` is always the per-step sum ``sum p |ds|`` (never mean p times S). CS_mlap is the
ML/(ML+AP) ratio of sliding distances, sigma* the crossing intensity
(``cross_shear.crossing_intensity`` with weights p|ds|).

A cross-shear constant is only meaningful with the measure it was fitted with
(docs/cross_shear.md):

- CS_proj is the frictional-work weighted ``"projection"`` A/(A+B) (|sin| / |cos|
  projections across / along the PMO; ``integrals.cross_shear["projection"]``). Its
  cycle-average on knee paths (0.03-0.08, demo 0.058) is the level that the seed's
  revised constants imply (Archard / aab = 2.0e-7 / 3.3e-6 = 0.061; sliding / aab_nocp =
  1e-6 / 1.8e-5 = 0.056), so ``aab`` and ``aab_nocp`` keep the published constants.
- CS_tensor is the ``"work_tensor"`` eigenvalue ratio l2/(l1+l2) (the "aab" measure before
  issue 12). It sits 2.6-84x below CS_proj on knee paths (it goes like the square of small
  angles), so its laws carry the published constants times ``TENSOR_SCALE_PRESSURE`` /
  ``TENSOR_SCALE_DISTANCE``: the least-squares (through the origin) factor that makes the
  tensor law reproduce the projection law's rates over the demo family and the library
  cases, computed by ``examples/derive_cross_shear_constants.py``.

The floor laws (``cs_floor``, ``cs_floor_area``) have a wear factor that does not vanish
without cross-shear and saturates: ``f(CS) = r0 + (1 - r0)(1 - exp(-CS / CS0))``
(``floor_shape``), the shape of the pin wear data of Kang et al. 2008; ``r0`` and
``CS0`` are assumptions (docs/cross_shear.md says why and what could not be verified).
Their scale is fixed so that at the seed's implied mean cross-shear they give the seed's
plain-law constants: ``k(0.061) = 2.0e-7`` (Archard) and ``C(0.056) = 1e-6`` (sliding).
``cs_floor`` is the default law of a case (``wear.law``) since issue 12, replacing ``aab``:
it corroborates at least as well on the case library and gives the simulators' IE trend
(docs/cross_shear.md section 6).

Parametrised laws built from case input: ``contact_area_law`` (Abdelgaied et al. 2011) and
``table_law`` (wear factor from a table k(CS, p)).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from adaptive_wear.integrals import CROSS_SHEAR_KEYS, CycleIntegrals

__all__ = [
    "CONSTANT_SETS",
    "FLOOR_CS0",
    "FLOOR_RATIO",
    "MM_TO_M",
    "TENSOR_SCALE_DISTANCE",
    "TENSOR_SCALE_PRESSURE",
    "WearLaw",
    "contact_area_law",
    "floor_shape",
    "get_law",
    "law_names",
    "table_law",
    "wear_depth",
    "wear_rates",
]

#: The one mm -> m conversion of sliding length used by every law.
MM_TO_M = 1e-3
CYCLES_PER_MC = 1e6
CONSTANT_SETS = ("revised", "legacy")

UNITS_PRESSURE = "mm^3/(N m)"
UNITS_DISTANCE = "mm/m"


@dataclass(frozen=True)
class WearLaw:
    """One wear law: ``H = constant x driver(integrals) x MM_TO_M`` (mm per cycle).

    name, description, reference : identification (reference: the published source).
    units : units of the constant K (sliding distance in metres).
    legacy_constant : the constant used before Strickland & Taylor's refit, or None.
    revised_constant : the constant fitted on their 22 cases (the default).
    r2_revised : R^2 the revised constant gave in that corroboration, or None.
    uses_pressure : whether H depends on contact pressure.
    uses_cross_shear : the key of ``CycleIntegrals.cross_shear`` used, or None.
    driver : integrals -> (k,) driver D in mm-based units (e.g. pS in MPa.mm).
    """

    name: str
    description: str
    reference: str
    units: str
    legacy_constant: float | None
    revised_constant: float
    r2_revised: float | None
    uses_pressure: bool
    uses_cross_shear: str | None
    driver: Callable[[CycleIntegrals], np.ndarray] = field(repr=False, compare=False)

    def constant_for(self, constant_set: str = "revised") -> float:
        """The constant of a set: "revised", or "legacy" (falls back to revised where the
        law has no legacy value)."""
        if constant_set not in CONSTANT_SETS:
            raise ValueError(
                f"unknown constant set {constant_set!r}; allowed: "
                + ", ".join(repr(c) for c in CONSTANT_SETS)
            )
        if constant_set == "legacy" and self.legacy_constant is not None:
            return self.legacy_constant
        return self.revised_constant

    def depth(self, integrals: CycleIntegrals, constant: float | None = None) -> np.ndarray:
        """Wear depth per cycle (k,) in mm; ``constant`` defaults to ``revised_constant``."""
        k = self.revised_constant if constant is None else float(constant)
        return k * np.asarray(self.driver(integrals), dtype=float) * MM_TO_M


def _cs(integrals: CycleIntegrals, key: str) -> np.ndarray:
    try:
        return integrals.cross_shear[key]
    except KeyError:
        raise ValueError(f"integrals carry no cross-shear {key!r}") from None


_ST2009 = "Strickland MA, Taylor M. J Biomech 2009;42:1469-74"

#: Factors from the published "aab" / "aab_nocp" constants (fitted, in this model, at the level
#: of the "projection" measure) to constants for the "work_tensor" measure: least squares
#: through the origin of the projection law's rates on the tensor law's rates over the demo
#: family and library cases at their own mesh and steps (19 cases;
#: examples/derive_cross_shear_constants.py; docs/cross_shear.md).
TENSOR_SCALE_PRESSURE = 3.75
TENSOR_SCALE_DISTANCE = 4.23

#: Floor law shape (assumptions, docs/cross_shear.md): the wear factor without cross-shear
#: is FLOOR_RATIO of its saturation value, and it rises to 1 - 1/e of the way at FLOOR_CS0.
FLOOR_RATIO = 0.1
FLOOR_CS0 = 0.05
#: Mean cross-shear that the seed's constants imply (pressure laws, distance laws).
SEED_CS_PRESSURE = 2.0e-7 / 3.3e-6
SEED_CS_DISTANCE = 1e-6 / 1.8e-5


def floor_shape(cs, *, ratio: float = FLOOR_RATIO, cs0: float = FLOOR_CS0) -> np.ndarray:
    """``f(CS) = ratio + (1 - ratio)(1 - exp(-CS / cs0))``: 1 at saturation, ``ratio`` at 0.

    cs : array of cross-shear values (dimensionless); returns an array of the same shape.
    """
    if not 0.0 <= ratio <= 1.0 or not cs0 > 0.0:
        raise ValueError(f"floor_shape needs 0 <= ratio <= 1 and cs0 > 0; got {ratio}, {cs0}")
    x = np.asarray(cs, dtype=float)
    return ratio + (1.0 - ratio) * -np.expm1(-x / cs0)


#: Saturation wear factor (mm^3/(N m)) and coefficient (mm/m) of the floor laws: the seed's
#: Archard / sliding constants (the mean wear factors of its 22 tests) at the seed's mean CS.
FLOOR_K_SAT = 2.0e-7 / float(floor_shape(SEED_CS_PRESSURE))
FLOOR_C_SAT = 1e-6 / float(floor_shape(SEED_CS_DISTANCE))

_FLOOR_REFERENCE = (
    "shape after Kang L et al. J Biomech 2008;41:340-6 (multidirectional pin tests, conventional "
    "UHMWPE: wear at zero cross-shear, rising and saturating; r0, CS0 assumed); scale from "
    f"{_ST2009}"
)

_LAWS = (
    WearLaw(
        name="archard",
        description="Archard: H = K p S (pressure x sliding distance)",
        reference=f"Archard JF. J Appl Phys 1953;24:981-8; {_ST2009}",
        units=UNITS_PRESSURE,
        legacy_constant=2.64e-7,
        revised_constant=2.0e-7,
        r2_revised=0.12,
        uses_pressure=True,
        uses_cross_shear=None,
        driver=lambda g: g.pressure_sliding_MPa_mm,
    ),
    WearLaw(
        name="sliding",
        description="Sliding distance: H = K S",
        reference=_ST2009,
        units=UNITS_DISTANCE,
        legacy_constant=None,
        revised_constant=1e-6,
        r2_revised=0.04,
        uses_pressure=False,
        uses_cross_shear=None,
        driver=lambda g: g.sliding_distance_mm,
    ),
    WearLaw(
        name="ml_ap",
        description="Cross-shear ML/(ML+AP) with pressure: H = K CS_mlap p S",
        reference=f"{_ST2009}; Hamilton MA et al. J Tribol 2005;127:280-6",
        units=UNITS_PRESSURE,
        legacy_constant=3e-6,
        revised_constant=2.7e-6,
        r2_revised=0.58,
        uses_pressure=True,
        uses_cross_shear="ml_ap",
        driver=lambda g: _cs(g, "ml_ap") * g.pressure_sliding_MPa_mm,
    ),
    WearLaw(
        name="aab",
        description=(
            "Cross-shear A/(A+B), |sin| projection across the frictional-work PMO, with "
            "pressure: H = K CS_proj p S"
        ),
        reference=(
            "Turell M, Wang A, Bellare A. Wear 2003;255:1034-9; "
            "Kang L et al. J Biomech 2008;41:340-6"
        ),
        units=UNITS_PRESSURE,
        legacy_constant=3e-6,
        revised_constant=3.3e-6,
        r2_revised=0.60,
        uses_pressure=True,
        uses_cross_shear="projection",
        driver=lambda g: _cs(g, "projection") * g.pressure_sliding_MPa_mm,
    ),
    WearLaw(
        name="sigma_star",
        description="Crossing intensity: H = K sigma*^2 (sigma*^2 = p|ds| work across the PMO)",
        reference="Hamilton MA et al. J Tribol 2005;127:280-6",
        units=UNITS_PRESSURE,
        legacy_constant=None,
        revised_constant=1.1e-5,
        r2_revised=0.29,
        uses_pressure=True,
        uses_cross_shear="sigma_star",
        driver=lambda g: _cs(g, "sigma_star") ** 2,
    ),
    WearLaw(
        name="ml_ap_nocp",
        description="Cross-shear ML/(ML+AP) without pressure: H = K CS_mlap S",
        reference=_ST2009,
        units=UNITS_DISTANCE,
        legacy_constant=None,
        revised_constant=1.43e-5,
        r2_revised=0.54,
        uses_pressure=False,
        uses_cross_shear="ml_ap",
        driver=lambda g: _cs(g, "ml_ap") * g.sliding_distance_mm,
    ),
    WearLaw(
        name="aab_nocp",
        description="Cross-shear A/(A+B) (|sin| projection) without pressure: H = K CS_proj S",
        reference=_ST2009,
        units=UNITS_DISTANCE,
        legacy_constant=None,
        revised_constant=1.8e-5,
        r2_revised=0.49,
        uses_pressure=False,
        uses_cross_shear="projection",
        driver=lambda g: _cs(g, "projection") * g.sliding_distance_mm,
    ),
    WearLaw(
        name="aab_tensor",
        description=(
            "Cross-shear A/(A+B) as the work-tensor eigenvalue ratio l2/(l1+l2), with "
            "pressure: H = K CS_tensor p S (K derived for this measure)"
        ),
        reference=(
            f"{_ST2009} (constant x TENSOR_SCALE_PRESSURE, docs/cross_shear.md); "
            "Kang L et al. J Biomech 2008;41:340-6"
        ),
        units=UNITS_PRESSURE,
        legacy_constant=3e-6 * TENSOR_SCALE_PRESSURE,
        revised_constant=3.3e-6 * TENSOR_SCALE_PRESSURE,
        r2_revised=None,
        uses_pressure=True,
        uses_cross_shear="work_tensor",
        driver=lambda g: _cs(g, "work_tensor") * g.pressure_sliding_MPa_mm,
    ),
    WearLaw(
        name="aab_nocp_tensor",
        description=(
            "Cross-shear A/(A+B) as the work-tensor eigenvalue ratio, without pressure: "
            "H = K CS_tensor S (K derived for this measure)"
        ),
        reference=f"{_ST2009} (constant x TENSOR_SCALE_DISTANCE, docs/cross_shear.md)",
        units=UNITS_DISTANCE,
        legacy_constant=None,
        revised_constant=1.8e-5 * TENSOR_SCALE_DISTANCE,
        r2_revised=None,
        uses_pressure=False,
        uses_cross_shear="work_tensor",
        driver=lambda g: _cs(g, "work_tensor") * g.sliding_distance_mm,
    ),
    WearLaw(
        name="cs_floor",
        description=(
            "Wear factor with a floor, saturating in cross-shear: H = k(CS_proj) p S, "
            "k = k_sat (r0 + (1 - r0)(1 - exp(-CS/CS0))); the constant is k_sat"
        ),
        reference=_FLOOR_REFERENCE,
        units=UNITS_PRESSURE,
        legacy_constant=None,
        revised_constant=FLOOR_K_SAT,
        r2_revised=None,
        uses_pressure=True,
        uses_cross_shear="projection",
        driver=lambda g: floor_shape(_cs(g, "projection")) * g.pressure_sliding_MPa_mm,
    ),
    WearLaw(
        name="cs_floor_area",
        description=(
            "Contact-area law with a floor (Leeds form V = C(CS) A S): H = C(CS_proj) S, "
            "C = C_sat (r0 + (1 - r0)(1 - exp(-CS/CS0))); the constant is C_sat"
        ),
        reference=f"Abdelgaied A et al. J Biomech 2011;44:1108-16; {_FLOOR_REFERENCE}",
        units=UNITS_DISTANCE,
        legacy_constant=None,
        revised_constant=FLOOR_C_SAT,
        r2_revised=None,
        uses_pressure=False,
        uses_cross_shear="projection",
        driver=lambda g: floor_shape(_cs(g, "projection")) * g.sliding_distance_mm,
    ),
)

#: name -> WearLaw, read-only. Add a new built-in law to ``_LAWS`` above.
LAWS: Mapping[str, WearLaw] = MappingProxyType({law.name: law for law in _LAWS})


def law_names() -> tuple[str, ...]:
    """Names of the built-in laws, in table order."""
    return tuple(LAWS)


def get_law(name: str | WearLaw) -> WearLaw:
    """The built-in law called ``name`` (a WearLaw is returned as is)."""
    if isinstance(name, WearLaw):
        return name
    try:
        return LAWS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown wear law {name!r}; allowed: " + ", ".join(law_names())) from None


def wear_depth(
    name: str | WearLaw,
    integrals: CycleIntegrals,
    *,
    constant: float | None = None,
    constant_set: str = "revised",
) -> np.ndarray:
    """Wear depth per cycle (k,) mm of law ``name``.

    ``constant`` overrides the law's constant; otherwise the ``constant_set`` is used:
    "revised" (default) or "legacy", which falls back to the revised value for laws that
    had no legacy constant (sliding, sigma_star, the nocp laws).
    """
    law = get_law(name)
    k = law.constant_for(constant_set) if constant is None else constant
    return law.depth(integrals, k)


def wear_depths(
    integrals: CycleIntegrals,
    *,
    constants: Mapping[str, float] | None = None,
    constant_set: str = "revised",
    extra_laws: Sequence[WearLaw] = (),
) -> dict[str, np.ndarray]:
    """Wear depth per cycle (k,) mm of every built-in law and of ``extra_laws``.

    ``constants`` maps law names to overriding constants; the others come from
    ``constant_set`` ("revised" or "legacy").
    """
    constants = dict(constants or {})
    laws = [*LAWS.values(), *extra_laws]
    unknown = set(constants) - {law.name for law in laws}
    if unknown:
        raise ValueError(
            f"constants given for unknown laws {sorted(unknown)}; allowed: "
            + ", ".join(law.name for law in laws)
        )
    # a loop over the handful of laws; each law is vectorised over nodes
    return {
        law.name: wear_depth(
            law, integrals, constant=constants.get(law.name), constant_set=constant_set
        )
        for law in laws
    }


def rates_from_depths(
    depths: Mapping[str, np.ndarray], node_areas_mm2, *, density_mg_per_mm3: float = 0.93
) -> dict[str, dict[str, float]]:
    """``{law: {"volume_mm3_per_Mc", "mass_mg_per_Mc", "max_depth_mm_per_Mc"}}`` from depths
    per cycle: V per cycle = sum_i H_i A_i (A_i tributary areas, mm^2), scaled by 1e6;
    mass = volume x density."""
    areas = np.asarray(node_areas_mm2, dtype=float)
    if density_mg_per_mm3 <= 0:
        raise ValueError(f"density_mg_per_mm3 must be > 0; got {density_mg_per_mm3}")
    out: dict[str, dict[str, float]] = {}
    for name, H in depths.items():
        if H.shape != areas.shape:
            raise ValueError(f"node_areas_mm2 must have shape {H.shape}; got {areas.shape}")
        volume = float(np.dot(H, areas)) * CYCLES_PER_MC
        out[name] = {
            "volume_mm3_per_Mc": volume,
            "mass_mg_per_Mc": volume * density_mg_per_mm3,
            "max_depth_mm_per_Mc": float(H.max(initial=0.0)) * CYCLES_PER_MC,
        }
    return out


def wear_rates(
    integrals: CycleIntegrals,
    node_areas_mm2,
    *,
    density_mg_per_mm3: float = 0.93,
    constants: Mapping[str, float] | None = None,
    constant_set: str = "revised",
    extra_laws: Sequence[WearLaw] = (),
) -> dict[str, dict[str, float]]:
    """Wear rate of every built-in law (and of ``extra_laws``), per million cycles.

    Returns ``{law: {"volume_mm3_per_Mc", "mass_mg_per_Mc", "max_depth_mm_per_Mc"}}`` with
    V per cycle = sum_i H_i A_i (A_i the tributary node areas, mm^2), scaled by 1e6;
    mass = volume x density. ``constants`` maps law names to overriding constants.
    """
    areas = np.asarray(node_areas_mm2, dtype=float)
    if areas.shape != (integrals.n_nodes,):
        raise ValueError(
            f"node_areas_mm2 must have shape ({integrals.n_nodes},); got {areas.shape}"
        )
    depths = wear_depths(
        integrals, constants=constants, constant_set=constant_set, extra_laws=extra_laws
    )
    return rates_from_depths(depths, areas, density_mg_per_mm3=density_mg_per_mm3)


def _check_cs_key(cross_shear: str) -> None:
    if cross_shear not in CROSS_SHEAR_KEYS or cross_shear == "sigma_star":
        allowed = [k for k in CROSS_SHEAR_KEYS if k != "sigma_star"]
        raise ValueError(
            f"unknown cross-shear measure {cross_shear!r}; allowed: " + ", ".join(allowed)
        )


def _table_1d(points) -> Callable[[np.ndarray], np.ndarray]:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
        raise ValueError("C(CS) table must be a sequence of (CS, C) pairs")
    order = np.argsort(pts[:, 0])
    cs, c = pts[order, 0], pts[order, 1]
    if np.any(np.diff(cs) <= 0):
        raise ValueError("C(CS) table: CS values must be distinct")
    return lambda x: np.interp(x, cs, c)


def contact_area_law(
    c_of_cs,
    *,
    cross_shear: str = "aab",
    name: str = "contact_area",
    reference: str = "Abdelgaied A et al. J Biomech 2011;44:1108-16",
) -> WearLaw:
    """Contact-area law of the Leeds group: per node ``H = C(CS) S``.

    Abdelgaied et al. write ``V = C A S`` (wear volume proportional to contact area and
    sliding distance) with a wear coefficient C depending on cross-shear only; per node
    this is ``H = C(CS) S``, independent of pressure.

    c_of_cs : a callable CS -> C (vectorised over numpy arrays), or a table of (CS, C) pairs
        interpolated linearly (constant beyond the end points, ``numpy.interp``).
        C is in mm/m (depth in mm per metre of sliding), like the other constants of the
        registry; a dimensionless C (consistent units, as published) is multiplied by 1e3.
    cross_shear : key of ``CycleIntegrals.cross_shear`` giving CS (default "aab", the
        default frictional-work A/(A+B), i.e. "projection"; "work_tensor" for the
        eigenvalue ratio; "aab_distance" for a purely kinematic CS). Give C(CS) for the
        measure it was fitted with (docs/cross_shear.md).

    The law's constant is a dimensionless scale factor on C (revised_constant = 1).
    """
    _check_cs_key(cross_shear)
    fn = c_of_cs if callable(c_of_cs) else _table_1d(c_of_cs)

    def driver(g: CycleIntegrals) -> np.ndarray:
        cs = _cs(g, cross_shear)
        return np.asarray(fn(cs), dtype=float) * g.sliding_distance_mm

    return WearLaw(
        name=name,
        description=f"Contact-area law: H = C(CS) S, CS = {cross_shear}, C in mm/m",
        reference=reference,
        units="dimensionless scale on C(CS) [mm/m]",
        legacy_constant=None,
        revised_constant=1.0,
        r2_revised=None,
        uses_pressure=False,
        uses_cross_shear=cross_shear,
        driver=driver,
    )


def table_law(
    cs_values,
    p_values,
    k_table,
    *,
    cross_shear: str = "aab",
    name: str = "table",
    reference: str = "user-given wear factor table k(CS, p)",
) -> WearLaw:
    """Law with a wear factor from a table: per node ``H = k(CS, p_mean) pS``.

    cs_values : (m,) increasing CS grid; p_values : (q,) increasing pressure grid, MPa;
    k_table : (m, q) wear factors, mm^3/(N m). k is interpolated bilinearly at the node's
    cross-shear (``cross_shear`` key, default "aab") and its cycle-mean contact pressure
    (``pressure_mean_MPa``, the mean over the steps in contact); queries outside the grid
    are clamped to its edges (constant extrapolation). The factor multiplies the per-step
    sum pS = sum p |ds| (not p_mean x S). Because the integrals keep no per-step pressure,
    k is evaluated once per node, not per step: for strongly varying pressure this differs
    from sum_j k(CS, p_j) p_j |ds_j|.

    The law's constant is a dimensionless scale factor on the table (revised_constant = 1).
    """
    _check_cs_key(cross_shear)
    cs_grid = np.asarray(cs_values, dtype=float)
    p_grid = np.asarray(p_values, dtype=float)
    table = np.asarray(k_table, dtype=float)
    if cs_grid.ndim != 1 or p_grid.ndim != 1 or table.shape != (cs_grid.size, p_grid.size):
        raise ValueError(
            "table_law: k_table must have shape (len(cs_values), len(p_values)); "
            f"got {table.shape} for {cs_grid.shape} x {p_grid.shape}"
        )
    if cs_grid.size < 2 or p_grid.size < 2:
        raise ValueError("table_law: need at least 2 CS values and 2 pressure values")
    if np.any(np.diff(cs_grid) <= 0) or np.any(np.diff(p_grid) <= 0):
        raise ValueError("table_law: cs_values and p_values must be strictly increasing")
    # imported here: scipy.interpolate costs every command 0.3 s of imports (issue 15)
    from scipy.interpolate import RegularGridInterpolator

    interp = RegularGridInterpolator((cs_grid, p_grid), table, method="linear")

    def driver(g: CycleIntegrals) -> np.ndarray:
        cs = np.clip(_cs(g, cross_shear), cs_grid[0], cs_grid[-1])
        pm = np.clip(g.pressure_mean_MPa, p_grid[0], p_grid[-1])
        k = interp(np.stack([cs, pm], axis=-1))
        return k * g.pressure_sliding_MPa_mm

    return WearLaw(
        name=name,
        description=f"Tabulated wear factor: H = k(CS, p_mean) p S, CS = {cross_shear}",
        reference=reference,
        units="dimensionless scale on k(CS, p) [mm^3/(N m)]",
        legacy_constant=None,
        revised_constant=1.0,
        r2_revised=None,
        uses_pressure=True,
        uses_cross_shear=cross_shear,
        driver=driver,
    )

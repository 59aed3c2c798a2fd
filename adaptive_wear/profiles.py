"""Gait profiles: the simulator inputs over one periodic cycle.

A :class:`Profile` holds named columns sampled at ``time_pct`` (percent of the cycle). Two
kinds exist (``control``):

- ``"displacement"`` (ISO 14243-3 style): ``flexion_deg``, ``axial_force_N``, ``ap_mm``
  (AP displacement of the tibia relative to the femur, + anterior), ``ie_deg`` (tibial
  internal rotation, + internal);
- ``"force"`` (ISO 14243-1 style): ``flexion_deg``, ``axial_force_N``, ``ap_force_N``
  (force on the tibia, + anterior), ``ie_torque_Nm`` (torque on the tibia, + internal).

Signs and frames are those of ``docs/CONVENTIONS.md``. Angles in degrees, forces in N,
displacements in mm, torques in N.m (the unit of the standard and of most published tables;
the contact code works in N.mm).

The cycle is periodic: the value at 100 % is the value at 0 %. A profile stores distinct
points of one cycle; a CSV may list both 0 % and 100 % (they must then agree, and the 100 %
row is dropped). :func:`resample` interpolates with a periodic cubic spline (C2, exact at the
given points) onto ``n`` equally spaced points ``t_k = 100 k / n``, k = 0..n-1; the step
after the last one is the first step of the next cycle.

Built-in profiles (``iso14243-3-walking``, ``iso14243-1-walking``) are APPROXIMATIONS: the
tables of ISO 14243 are not public. They are smooth periodic curves built from a few knot
points shaped after the key values published in the literature (see :data:`BUILTIN_NOTES`),
interpolated with a shape-preserving periodic (C1, no overshoot) Hermite interpolant so that
the peaks are exactly the knot values. Users who hold the standard, or any other input,
load their own CSV with :func:`load_profile_csv`.
"""

from __future__ import annotations

import csv
import functools
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adaptive_wear.errors import InputError

__all__ = [
    "Profile",
    "COLUMNS",
    "BUILTIN",
    "resample",
    "scaled",
    "load_profile_csv",
    "get_profile",
    "builtin_profile",
]

COLUMNS = {
    "displacement": ("flexion_deg", "axial_force_N", "ap_mm", "ie_deg"),
    "force": ("flexion_deg", "axial_force_N", "ap_force_N", "ie_torque_Nm"),
}
UNITS = {
    "time_pct": "% cycle",
    "flexion_deg": "deg",
    "axial_force_N": "N",
    "ap_mm": "mm",
    "ie_deg": "deg",
    "ap_force_N": "N",
    "ie_torque_Nm": "N.m",
}
# Columns multiplied by `load` and `kinematics` in `scaled`.
LOAD_COLUMNS = ("axial_force_N", "ap_force_N", "ie_torque_Nm")
KINEMATIC_COLUMNS = ("ap_mm", "ie_deg")
PERIODIC_TOL = 1e-3  # relative (to the column's range) mismatch allowed between 0 % and 100 %
#: Largest step between two points of a CSV profile (the wrap from the last point to 100 %
#: plus the first included), % of the cycle: a table must sample the whole cycle.
MAX_TIME_GAP_PCT = 25.0
#: Plausibility bounds of a CSV profile's columns (inclusive). Wide limits of what a knee
#: simulator or a gait measurement applies, meant to catch unit and sign-convention slips,
#: not to judge a test: ISO 14243 walking spans flexion 0..58 deg, AP -5.2..0 mm, IE
#: -1.9..+5.7 deg, AP force -265..+110 N and IE torque -1..+6 N.m (the approximations of this
#: module); deep flexion activities reach about 120-130 deg. The limits themselves are this
#: project's assumption.
COLUMN_BOUNDS = {
    "flexion_deg": (-15.0, 130.0),
    "axial_force_N": (0.0, 10000.0),
    "ap_mm": (-25.0, 25.0),
    "ie_deg": (-30.0, 30.0),
    "ap_force_N": (-1000.0, 1000.0),
    "ie_torque_Nm": (-50.0, 50.0),
}
#: A peak axial force below this reads as a table in kN (ISO walking peaks at 2600 N).
MIN_PEAK_AXIAL_FORCE_N = 100.0


@dataclass(frozen=True, eq=False)
class Profile:
    """One periodic cycle of simulator inputs.

    name : built-in name or the CSV path
    control : "displacement" or "force"
    time_pct : (n,) strictly increasing, in [0, 100), percent of the cycle
    columns : column name -> (n,) values (see :data:`COLUMNS`)
    approximate : True for the built-in approximations of the ISO curves
    description : where the data come from (and that they are approximate, if so)
    """

    name: str
    control: str
    time_pct: np.ndarray
    columns: dict[str, np.ndarray]
    approximate: bool = False
    description: str = ""
    source: str = field(default="", compare=False)

    def __post_init__(self):
        t = np.array(self.time_pct, dtype=float)
        t.setflags(write=False)
        object.__setattr__(self, "time_pct", t)
        cols = {}
        for k, v in self.columns.items():
            a = np.array(v, dtype=float)
            if a.shape != t.shape:
                raise ValueError(f"column {k} has shape {a.shape}, time_pct {t.shape}")
            a.setflags(write=False)
            cols[k] = a
        object.__setattr__(self, "columns", cols)

    @property
    def n(self) -> int:
        return len(self.time_pct)

    def __getitem__(self, column: str) -> np.ndarray:
        return self.columns[column]

    def time_s(self, period_s: float = 1.0) -> np.ndarray:
        return self.time_pct / 100.0 * period_s

    def at(self, t_pct) -> dict[str, np.ndarray]:
        """Column values at arbitrary times (periodic cubic spline), percent of the cycle."""
        t = np.mod(np.asarray(t_pct, dtype=float), 100.0)
        return {k: _periodic_spline(self.time_pct, v)(t) for k, v in self.columns.items()}

    def summary(self) -> str:
        parts = [f"{self.name} ({self.control} control, {self.n} points)"]
        for k, v in self.columns.items():
            parts.append(f"{k} {v.min():.4g}..{v.max():.4g} {UNITS.get(k, '')}".rstrip())
        if self.approximate:
            parts.append("APPROXIMATION of the ISO curve")
        return "; ".join(parts)


# ---------------------------------------------------------------------------------------
# Resampling and scaling
# ---------------------------------------------------------------------------------------
def _periodic_spline(t: np.ndarray, y: np.ndarray):
    """Periodic cubic spline through (t, y), period 100 (t distinct, in [0, 100))."""
    # imported on use: scipy.interpolate (with scipy.optimize) is 0.3 s of imports that a
    # command which never resamples a profile (check, help, report) need not pay
    from scipy.interpolate import CubicSpline

    tt = np.append(t, t[0] + 100.0)
    yy = np.append(y, y[0])
    return CubicSpline(tt, yy, bc_type="periodic")


def resample(profile: Profile, n_steps: int) -> Profile:
    """The profile at ``n_steps`` equally spaced points ``100 k / n_steps`` (k < n_steps).

    Periodic cubic spline through the profile's points: exact at those points, C2 and
    periodic (no jump between the end of one cycle and the start of the next).
    """
    n = int(n_steps)
    if n < 4 or n != n_steps:
        raise ValueError(f"n_steps must be an integer >= 4, got {n_steps!r}")
    t_new = 100.0 * np.arange(n) / n
    cols = {k: _periodic_spline(profile.time_pct, v)(t_new) for k, v in profile.columns.items()}
    return Profile(
        name=profile.name,
        control=profile.control,
        time_pct=t_new,
        columns=cols,
        approximate=profile.approximate,
        description=profile.description,
        source=profile.source,
    )


def scaled(profile: Profile, *, load: float = 1.0, kinematics: float = 1.0) -> Profile:
    """Multiply the loads (axial force; AP force and IE torque) and the kinematics (AP, IE).

    ``load`` scales ``axial_force_N`` and, for force control, ``ap_force_N`` and
    ``ie_torque_Nm``; ``kinematics`` scales ``ap_mm`` and ``ie_deg`` of displacement
    profiles. Flexion is never scaled.
    """
    cols = {}
    for k, v in profile.columns.items():
        if k in LOAD_COLUMNS:
            cols[k] = v * float(load)
        elif k in KINEMATIC_COLUMNS:
            cols[k] = v * float(kinematics)
        else:
            cols[k] = v
    desc = profile.description
    if load != 1.0 or kinematics != 1.0:
        desc = f"{desc} [scaled: load x{load:g}, kinematics x{kinematics:g}]"
    return Profile(
        name=profile.name,
        control=profile.control,
        time_pct=profile.time_pct,
        columns=cols,
        approximate=profile.approximate,
        description=desc,
        source=profile.source,
    )


# ---------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------
def load_profile_csv(path, control: str) -> Profile:
    """Read a profile CSV.

    Columns (header row, any order, extra columns ignored), for ``control``:

    - displacement: ``time_pct, flexion_deg, axial_force_N, ap_mm, ie_deg``
    - force: ``time_pct, flexion_deg, axial_force_N, ap_force_N, ie_torque_Nm``

    ``time_pct`` is percent of the cycle, strictly increasing, within [0, 100]; if both 0 and
    100 are present their rows must agree (periodic) and the 100 % row is dropped. At least
    4 rows, no step longer than :data:`MAX_TIME_GAP_PCT` (the wrap round 100 % included), so
    the table covers the whole cycle. Lines starting with ``#`` are comments. Values must be
    finite numbers within :data:`COLUMN_BOUNDS`; the axial force (compressive) must be >= 0
    and peak at :data:`MIN_PEAK_AXIAL_FORCE_N` or more (a lower peak reads as kN). Every
    problem raises InputError naming the file and the column (and row: the line number in
    the file).
    """
    p = Path(path)
    if control not in COLUMNS:
        raise InputError(f"unknown control {control!r} (allowed: {', '.join(COLUMNS)})", file=p)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("profile file not found", file=p) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read profile: {e}", file=p) from None

    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(io.StringIO(text), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        rows.append((lineno, next(csv.reader([s]))))
    if not rows:
        raise InputError("profile has no header row and no data", file=p)
    header = [h.strip() for h in rows[0][1]]
    need = ("time_pct", *COLUMNS[control])
    missing = [c for c in need if c not in header]
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(missing)} for {control} control "
            f"(need {', '.join(need)}; found {', '.join(header)})",
            file=p,
            key=missing[0],
        )
    index = {c: header.index(c) for c in need}
    data = {c: [] for c in need}
    for lineno, r in rows[1:]:
        for c in need:
            j = index[c]
            if j >= len(r) or not r[j].strip():
                raise InputError(f"line {lineno}: missing value", file=p, key=c)
            try:
                x = float(r[j])
            except ValueError:
                raise InputError(
                    f"line {lineno}: not a number: {r[j].strip()!r}", file=p, key=c
                ) from None
            if not math.isfinite(x):
                raise InputError(f"line {lineno}: value is not finite ({x})", file=p, key=c)
            data[c].append(x)
    linenos = [ln for ln, _ in rows[1:]]
    t = np.array(data["time_pct"])
    if len(t) < 4:
        raise InputError(f"needs at least 4 rows, got {len(t)}", file=p, key="time_pct")
    if t[0] < 0 or t[-1] > 100:
        bad = int(np.argmax((t < 0) | (t > 100)))
        raise InputError(
            f"line {linenos[bad]}: time {t[bad]:g} % is outside [0, 100]", file=p, key="time_pct"
        )
    d = np.diff(t)
    if np.any(d <= 0):
        bad = int(np.argmax(d <= 0)) + 1
        raise InputError(
            f"line {linenos[bad]}: time must increase strictly ({t[bad - 1]:g} then {t[bad]:g})",
            file=p,
            key="time_pct",
        )
    f = np.array(data["axial_force_N"])
    if np.any(f < 0):
        bad = int(np.argmax(f < 0))
        raise InputError(
            f"line {linenos[bad]}: negative axial force {f[bad]:g} N (compressive force is >= 0)",
            file=p,
            key="axial_force_N",
        )
    _check_coverage(t, linenos, p)
    cols = {c: np.array(data[c]) for c in COLUMNS[control]}
    _check_bounds(cols, linenos, p)
    if t[-1] == 100.0:
        if t[0] == 0.0:
            for c, v in cols.items():
                span = max(float(np.ptp(v)), 1e-12)
                if abs(v[-1] - v[0]) > PERIODIC_TOL * span + 1e-9:
                    raise InputError(
                        f"line {linenos[-1]}: the cycle is periodic but the value at 100 % "
                        f"({v[-1]:g}) differs from the value at 0 % ({v[0]:g})",
                        file=p,
                        key=c,
                    )
            t = t[:-1]
            cols = {c: v[:-1] for c, v in cols.items()}
        else:
            t = t.copy()
            t[-1] = 0.0
            order = np.argsort(t)
            t = t[order]
            cols = {c: v[order] for c, v in cols.items()}
    if len(t) < 4:
        raise InputError(f"needs at least 4 distinct points of the cycle, got {len(t)}", file=p)
    return Profile(
        name=str(p),
        control=control,
        time_pct=t,
        columns=cols,
        approximate=False,
        description=f"user profile from {p}",
        source=str(p),
    )


def _check_coverage(t: np.ndarray, linenos: list[int], p: Path) -> None:
    """The times (n,) sample the whole cycle: no step above MAX_TIME_GAP_PCT, the wrap from
    the last point round to the first included."""
    gaps = np.append(np.diff(t), 100.0 - t[-1] + t[0])
    worst = int(np.argmax(gaps))
    if gaps[worst] <= MAX_TIME_GAP_PCT:
        return
    if t[-1] <= 1.0:
        hint = "; time_pct looks like a fraction of the cycle: give percent (0 to 100)"
    else:
        hint = ""
    if worst == len(t) - 1:
        where = f"the table covers only {t[0]:g} to {t[-1]:g} % of the cycle"
    else:
        where = f"line {linenos[worst + 1]}: a gap from {t[worst]:g} to {t[worst + 1]:g} %"
    raise InputError(
        f"{where}: time must cover the whole cycle (0 to 100 %) with steps of at most "
        f"{MAX_TIME_GAP_PCT:g} %{hint}",
        file=p,
        key="time_pct",
    )


def _check_bounds(cols: dict[str, np.ndarray], linenos: list[int], p: Path) -> None:
    """Units and plausibility of the columns (see COLUMN_BOUNDS); the axial force in N."""
    f = cols["axial_force_N"]
    peak = float(f.max())
    if peak == 0.0:
        raise InputError(
            "the axial force is zero throughout the cycle", file=p, key="axial_force_N"
        )
    if peak < MIN_PEAK_AXIAL_FORCE_N:
        raise InputError(
            f"peak axial force {peak:g} N is below {MIN_PEAK_AXIAL_FORCE_N:g} N: the table looks "
            f"like kN (give newtons: {peak * 1000:g} N?)",
            file=p,
            key="axial_force_N",
        )
    for c, v in cols.items():
        lo, hi = COLUMN_BOUNDS[c]
        out = (v < lo) | (v > hi)
        if not out.any():
            continue
        bad = int(np.argmax(out))
        hint = ""
        if c == "ie_torque_Nm" and abs(v[bad]) <= 1000.0 * hi:
            hint = " (the table looks like N.mm: give N.m)"
        raise InputError(
            f"line {linenos[bad]}: {v[bad]:g} {UNITS[c]} is outside the plausible range "
            f"{lo:g} to {hi:g} {UNITS[c]}{hint}",
            file=p,
            key=c,
        )


# ---------------------------------------------------------------------------------------
# Built-in approximations of the ISO 14243 walking cycles
# ---------------------------------------------------------------------------------------
# Knot points (time %, value). The last knot is < 100; the curve closes periodically.
# Shaped after the key values quoted for ISO 14243-1/-3 walking (flexion 0 to ~58 deg with a
# ~16 deg stance bump at ~15 %; axial force double hump, 2600 N peaks at 13 % and 47 %, swing
# baseline 168 N, a heel-strike transient near 3 %; tibial AP displacement 0 to -5.2 mm;
# tibial IE -1.9 to +5.7 deg). Not the standard's tables.
_FLEXION = [
    (0, 0.0), (3, 1.5), (7, 7.2), (10, 12.0), (12, 14.5), (15.5, 16.0), (20, 14.8),
    (27, 10.5), (34, 7.0), (40, 5.5), (44, 6.5), (50, 12.0), (55, 21.0), (60, 34.0),
    (65, 47.0), (69, 55.5), (72, 58.0), (76, 56.0), (82, 45.0), (88, 27.0), (93, 11.0),
    (97, 2.5),
]  # fmt: skip
_AXIAL = [
    (0, 168.0), (1.5, 950.0), (3, 1880.0), (5, 1520.0), (7, 1180.0), (9, 1540.0),
    (11, 2240.0), (13, 2600.0), (17, 2200.0), (23, 1550.0), (30, 1200.0), (35, 1260.0),
    (40, 1700.0), (44, 2300.0), (47, 2600.0), (51, 2150.0), (55, 1300.0), (58, 600.0),
    (61, 230.0), (63, 168.0), (75, 168.0), (88, 168.0),
]  # fmt: skip
_AP_MM = [
    (0, 0.0), (3, -0.5), (7, -2.2), (10, -3.35), (14, -4.3), (20, -4.85), (30, -5.1),
    (40, -5.2), (47, -4.9), (53, -4.0), (58, -2.7), (63, -1.4), (68, -0.55), (74, -0.1),
    (80, 0.0), (90, 0.0),
]  # fmt: skip
_IE_DEG = [
    (0, -1.6), (2, -1.9), (6, -0.3), (10, 0.7), (14, 1.15), (20, 1.9), (28, 3.1),
    (36, 4.5), (42, 5.4), (45, 5.7), (50, 5.1), (55, 3.3), (60, 0.8), (64, -1.0),
    (69, -1.9), (76, -1.8), (85, -1.6), (93, -1.6),
]  # fmt: skip
# ISO 14243-1 force control (approximation): force / torque on the tibia.
_AP_FORCE_N = [
    (0, 0.0), (4, -90.0), (8, -200.0), (12, -265.0), (17, -200.0), (24, -90.0),
    (32, 0.0), (40, 70.0), (47, 110.0), (53, 70.0), (58, 0.0), (63, -40.0), (70, -30.0),
    (80, -10.0), (90, 0.0),
]  # fmt: skip
_IE_TORQUE_NM = [
    (0, 0.0), (4, -0.6), (9, -1.0), (14, -0.4), (20, 0.9), (28, 2.8), (36, 4.6),
    (43, 5.7), (47, 6.0), (52, 4.8), (57, 2.2), (62, 0.3), (68, -0.2), (78, 0.0),
    (90, 0.0),
]  # fmt: skip

BUILTIN_NOTES = {
    "iso14243-3-walking": (
        "APPROXIMATION of the ISO 14243-3 displacement-controlled walking cycle: smooth "
        "periodic curves through knot points shaped after published key values (flexion "
        "0..58 deg with a 16 deg stance peak at 15.5 %; axial force 168 N swing baseline and "
        "2600 N peaks at 13 % and 47 %; tibial AP displacement 0..-5.2 mm; tibial internal "
        "rotation -1.9..+5.7 deg). The standard's tables are not public; load the real table "
        "as a CSV when it matters."
    ),
    "iso14243-1-walking": (
        "APPROXIMATION of the ISO 14243-1 force-controlled walking cycle: flexion and axial "
        "force as for iso14243-3-walking; AP force on the tibia -265..+110 N and IE torque "
        "on the tibia -1..+6 N.m shaped after key values quoted in the literature (timing "
        "and shape uncertain). The standard's tables are not public; load the real table "
        "as a CSV when it matters."
    ),
}
BUILTIN = {"iso14243-3-walking": "displacement", "iso14243-1-walking": "force"}
_BUILTIN_POINTS = 200  # 0.5 % spacing


def periodic_pchip(knots):
    """Shape-preserving periodic interpolant (period 100) through (t, y) knots.

    The knots are repeated one period on each side, so the curve and its slope are
    continuous across 100 % -> 0 % and extrema sit exactly at knot values.
    """
    k = np.asarray(knots, dtype=float)
    t, y = k[:, 0], k[:, 1]
    if t[0] != 0 or np.any(np.diff(t) <= 0) or t[-1] >= 100:
        raise ValueError("knots must start at 0, increase, and stay below 100")
    tt = np.concatenate([t - 100, t, t + 100, [t[0] + 200]])
    yy = np.concatenate([y, y, y, [y[0]]])
    from scipy.interpolate import PchipInterpolator  # on use, as in _periodic_spline

    return PchipInterpolator(tt, yy)


@functools.cache
def _builtin_samples(name: str) -> tuple[np.ndarray, tuple]:
    """The built-in profile's times and (column, values) pairs, computed once per process
    (four scipy PCHIP fits, 12 ms of every CycleModel; read-only arrays, and each
    :func:`builtin_profile` call copies them into its own Profile)."""
    t = 100.0 * np.arange(_BUILTIN_POINTS) / _BUILTIN_POINTS
    knots = {"flexion_deg": _FLEXION, "axial_force_N": _AXIAL}
    if BUILTIN[name] == "displacement":
        knots |= {"ap_mm": _AP_MM, "ie_deg": _IE_DEG}
    else:
        knots |= {"ap_force_N": _AP_FORCE_N, "ie_torque_Nm": _IE_TORQUE_NM}
    cols = tuple((c, periodic_pchip(k)(t)) for c, k in knots.items())
    for _, v in cols:
        v.setflags(write=False)
    t.setflags(write=False)
    return t, cols


def builtin_profile(name: str) -> Profile:
    """A built-in approximation (see :data:`BUILTIN_NOTES`), sampled every 0.5 %."""
    if name not in BUILTIN:
        raise KeyError(name)
    t, cols = _builtin_samples(name)
    return Profile(
        name=name,
        control=BUILTIN[name],
        time_pct=t,
        columns=dict(cols),
        approximate=True,
        description=BUILTIN_NOTES[name],
        source="built-in",
    )


def get_profile(name_or_path, control: str) -> Profile:
    """A built-in profile by name, or a CSV profile by path; its control must match."""
    if isinstance(name_or_path, str) and name_or_path in BUILTIN:
        if BUILTIN[name_or_path] != control:
            raise InputError(
                f"built-in profile {name_or_path!r} is for {BUILTIN[name_or_path]} control, "
                f"not {control}",
                key="simulator.profile",
            )
        return builtin_profile(name_or_path)
    p = Path(name_or_path)
    if not p.exists() and isinstance(name_or_path, str) and p.suffix == "":
        raise InputError(
            f"unknown built-in profile {name_or_path!r} (built-in: {', '.join(BUILTIN)})",
            key="simulator.profile",
        )
    return load_profile_csv(p, control)

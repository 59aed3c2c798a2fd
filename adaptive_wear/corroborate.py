"""Corroboration: the predictive power of every wear law over a library of cases (DESIGN.md 8).

``adaptive-wear corroborate CASES... [--out D] [--law NAME ...]`` runs every case (one cycle
by default; a long-term run per law on request) in parallel on local processes and compares
the predicted wear rate of every law with the measured rate in the case's ``[experiment]``
section.

For each law with constant K_used, the prediction of case i per unit constant is
u_i = predicted_i / K_used,i (every law is linear in its constant), and

- ``constant_fitted`` K_fit = sum(u m) / sum(u u): least squares through the origin of the
  measured rates m on u (:func:`fit_through_origin`);
- ``r2`` = 1 - SS_res / SS_tot with the fitted constant, SS_res = sum (m - K_fit u)^2 and
  SS_tot = sum (m - mean(m))^2 (:func:`r_squared`); it can be negative (a line through the
  origin may fit worse than the mean);
- ``loo_r2``: leave-one-out; for each case i the constant is refitted without i, case i is
  predicted with it, and R^2 of those predictions is computed as above, against the mean
  of all measured rates (:func:`leave_one_out_r2`);
- ``rank``: 1 for the highest r2.

Cases without a measured rate (families that span conditions) are run and reported but
left out of the fit. A failure does not stop the study and belongs to what failed: a case
whose one cycle fails (or that cannot be built) fails for every law; in long-term runs
(``--run``) a law whose run fails or stops early for the solver fails for that law only,
and the case still counts for the other laws. Failures are in the ``status`` column of
``corroboration.csv`` and in the last lines printed, and the command then exits 1. One
progress line per case is printed (flushed) as the cases finish, on a terminal or not.

Outputs (in ``--out``, default ``outputs/corroboration``): ``corroboration.csv``,
``laws.csv``, ``predicted_vs_measured_<law>.png``, ``measured_vs_pressure.png``,
``corroboration.json`` (everything, plus runtimes) and each case's own outputs under
``cases/<case name>/`` (cycle CSV, summary, report; its stage files ``stage_000.vtp`` and
``.vtu`` only with ``--case-meshes`` / ``run_study(case_meshes=True)``, its cycle plots only
with ``run_study(case_plots=True)``; ``--run`` writes every stage of its runs).

Reruns (issue 15): every case's result is cached in ``.cache/cases/`` of the output folder,
keyed by the SHA-256 of the validated case, the files it refers to, the laws, the mode and
the code (:func:`case_cache_key`), and the study's figures are drawn only when their inputs
changed (:func:`draw_once`); a rerun with nothing changed takes seconds and writes the same
tables. Cases that share a geometry share it within each worker (``sweep.shared_parts``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adaptive_wear.errors import InputError

__all__ = [
    "CaseResult",
    "Study",
    "discover_cases",
    "fit_through_origin",
    "leave_one_out_r2",
    "law_statistics",
    "r_squared",
    "run_study",
]

DEFAULT_OUT = Path("outputs") / "corroboration"
CORROBORATION_COLUMNS = (
    "case",
    "law",
    "predicted_mm3_per_Mc",
    "measured_mm3_per_Mc",
    "sd_mm3_per_Mc",
    "mean_contact_pressure_MPa",
    "constant_used",
    "in_fit",
    "status",
    "material",
    "holdout",
    "loo_predicted_mm3_per_Mc",
)
LAWS_COLUMNS = (
    "material",
    "law",
    "n_cases",
    "loo_r2",
    "loo_r2_ci_low",
    "loo_r2_ci_high",
    "r2",
    "r2_ci_low",
    "r2_ci_high",
    "constant_used",
    "constant_fitted",
    "constant_ci_low",
    "constant_ci_high",
    "rms_log_error",
    "rms_log_error_ci_low",
    "rms_log_error_ci_high",
    "loo_rms_log_error",
    "constant_log_fit",
    "rank",
    "p_best",
    "n_ranking",
    "ranking_note",
    "r2_ceiling",
    "r2_constant_used",
    "units",
    "r2_published",
)


# ---------------------------------------------------------------------------------------
# Pure statistics
# ---------------------------------------------------------------------------------------
def fit_through_origin(x: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope k of y = k x through the origin: sum(x y) / sum(x x).

    NaN when there is no point or every x is zero.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.shape != y.shape:
        raise ValueError(f"x and y differ in shape: {x.shape} vs {y.shape}")
    sxx = float(np.dot(x, x))
    if x.size == 0 or sxx == 0.0:
        return math.nan
    return float(np.dot(x, y)) / sxx


def r_squared(measured: Sequence[float], predicted: Sequence[float]) -> float:
    """R^2 = 1 - SS_res / SS_tot about the mean of ``measured``; NaN if SS_tot = 0 or n < 2."""
    m = np.asarray(measured, float)
    p = np.asarray(predicted, float)
    if m.shape != p.shape:
        raise ValueError(f"measured and predicted differ in shape: {m.shape} vs {p.shape}")
    if m.size < 2:
        return math.nan
    ss_tot = float(np.sum((m - m.mean()) ** 2))
    if ss_tot == 0.0 or not np.all(np.isfinite(p)):
        return math.nan
    return 1.0 - float(np.sum((m - p) ** 2)) / ss_tot


def leave_one_out_r2(x: Sequence[float], y: Sequence[float]) -> float:
    """R^2 of leave-one-out predictions: y_i is predicted by k_(-i) x_i, k_(-i) fitted
    through the origin without point i. NaN for fewer than 3 points (a refit on one point
    is exact and tells nothing) or when a refit is undefined."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = len(x)
    if n < 3:
        return math.nan
    pred = np.empty(n)
    for i in range(n):
        keep = np.arange(n) != i
        pred[i] = fit_through_origin(x[keep], y[keep]) * x[i]
    return r_squared(y, pred)


def law_statistics(per_unit: Sequence[float], measured: Sequence[float]) -> dict[str, float]:
    """Fitted constant, R^2 with it and leave-one-out R^2 of one law.

    per_unit : (n,) predicted rate per unit wear constant of each case
    measured : (n,) measured rate of each case
    """
    k = fit_through_origin(per_unit, measured)
    r2 = r_squared(measured, k * np.asarray(per_unit, float)) if math.isfinite(k) else math.nan
    return {"constant_fitted": k, "r2": r2, "loo_r2": leave_one_out_r2(per_unit, measured)}


def ranks(values: Sequence[float]) -> list[int]:
    """1 for the largest value; NaN values rank last (in their given order)."""
    v = [(-x if math.isfinite(x) else math.inf, i) for i, x in enumerate(values)]
    out = [0] * len(v)
    for r, (_, i) in enumerate(sorted(v), start=1):
        out[i] = r
    return out


# ---------------------------------------------------------------------------------------
# Statistics with uncertainty (bootstrap over cases)
# ---------------------------------------------------------------------------------------
DEFAULT_RESAMPLES = 2000
DEFAULT_SEED = 13
# Below this many cases a ranking of laws is not reported as significant: with n = 6 the
# bootstrap 95 % interval of R^2 spans most of [0, 1] (issue 13).
MIN_CASES_FOR_RANKING = 10
DEFAULT_MATERIAL = "conventional"
# where a case names its polyethylene family (conventional / cross-linked / vitamin-e)
MATERIAL_KEYS = ("material.family",)


def weighted_statistics(
    per_unit: Sequence[float], measured: Sequence[float], weights
) -> dict[str, np.ndarray]:
    """Statistics of the proportional model m = K u under case weights, vectorised.

    per_unit : (n,) u, the predicted rate per unit wear constant of each case
    measured : (n,) m, the measured rate of each case (mm^3/Mc)
    weights : (n,) or (b, n) non-negative multiplicity of each case (a bootstrap
        resample's counts; ones for the data as observed)

    Returns, with shape (b,) (or () for 1-D weights):

    - ``constant`` K = sum w u m / sum w u^2 (least squares through the origin);
    - ``r2`` = 1 - sum w (m - K u)^2 / sum w (m - mbar)^2, mbar the weighted mean;
    - ``loo_r2``: the same with m_j predicted by K_(-j) u_j, K_(-j) fitted without every
      copy of case j (leaving out one copy of a resampled duplicate would let the case
      predict itself), SS_tot as in ``r2``;
    - ``constant_log`` = exp(weighted mean of log(m / u)): the constant minimising the
      RMS log-error; ``rms_log_error`` = sqrt(weighted mean of (log(m / u) - log K_log)^2),
      a ratio error independent of the constant; ``loo_rms_log_error``: each case against
      the log fit without it;
    - ``constant_loo`` (b, n): K_(-j), NaN where case j is not in the resample.

    NaN where undefined: R^2 with fewer than 2 distinct cases or no spread in m, LOO R^2
    with fewer than 3 distinct cases; the log-errors are inf when a case with m > 0 is
    predicted zero.
    """
    u = np.asarray(per_unit, float)
    m = np.asarray(measured, float)
    if u.shape != m.shape or u.ndim != 1:
        raise ValueError(f"per_unit and measured must be equal 1-D arrays: {u.shape}, {m.shape}")
    w_in = np.asarray(weights, float)
    w = np.atleast_2d(w_in)
    if w.shape[1] != u.size:
        raise ValueError(f"weights: expected {u.size} columns, got {w.shape[1]}")
    present = w > 0
    distinct = present.sum(axis=1)
    sw = w.sum(axis=1)
    nan = np.full(len(w), math.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        sxy = w @ (u * m)
        sxx = w @ (u * u)
        k = np.where(sxx > 0, sxy / sxx, math.nan)
        mbar = (w @ m) / sw
        ss_tot = np.sum(w * (m - mbar[:, None]) ** 2, axis=1)
        ss_res = np.sum(w * (m - k[:, None] * u) ** 2, axis=1)
        ok = (distinct >= 2) & (ss_tot > 0) & np.isfinite(k)
        r2 = np.where(ok, 1.0 - ss_res / ss_tot, nan)

        sxy_j = sxy[:, None] - w * (u * m)
        sxx_j = sxx[:, None] - w * (u * u)
        k_loo = np.where(present & (sxx_j > 0), sxy_j / sxx_j, math.nan)
        loo_res = np.where(present, w * (m - k_loo * u) ** 2, 0.0)
        loo_ok = ok & (distinct >= 3) & np.all(np.isfinite(k_loo) | ~present, axis=1)
        loo_r2 = np.where(loo_ok, 1.0 - loo_res.sum(axis=1) / ss_tot, nan)

        pos = (u > 0) & (m > 0)
        r = np.log(np.where(pos, m / np.where(pos, u, 1.0), 1.0))
        mean_r = (w @ r) / sw
        rms = np.sqrt(np.sum(w * (r - mean_r[:, None]) ** 2, axis=1) / sw)
        mean_r_j = ((w @ r)[:, None] - w * r) / (sw[:, None] - w)
        loo_dev = np.where(present, w * (r - mean_r_j) ** 2, 0.0)
        loo_rms = np.where(distinct >= 2, np.sqrt(loo_dev.sum(axis=1) / sw), nan)
        zero_pred = np.any(present & (u <= 0) & (m > 0), axis=1)
        bad = np.any(present & (m <= 0), axis=1)
        k_log = np.where(zero_pred | bad, math.nan, np.exp(mean_r))
        rms = np.where(bad, math.nan, np.where(zero_pred, math.inf, rms))
        loo_rms = np.where(bad, math.nan, np.where(zero_pred, math.inf, loo_rms))
    out = {
        "constant": k,
        "r2": r2,
        "loo_r2": loo_r2,
        "constant_log": k_log,
        "rms_log_error": rms,
        "loo_rms_log_error": loo_rms,
        "constant_loo": k_loo,
    }
    if w_in.ndim == 1:
        out = {key: (v[0] if key == "constant_loo" else v[0].item()) for key, v in out.items()}
    return out


def bootstrap_indices(n: int, *, resamples: int, seed: int) -> np.ndarray:
    """(resamples, n) case indices drawn with replacement by ``numpy.random.default_rng(seed)``.

    The same (n, resamples, seed) always gives the same draws, so laws fitted on the same
    cases are resampled in pairs (their ranking compares like with like).
    """
    if n < 1 or resamples < 1:
        return np.zeros((max(resamples, 0), max(n, 0)), dtype=np.int64)
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def resample_weights(indices: np.ndarray, n: int) -> np.ndarray:
    """(b, n) multiplicity of every case in each row of ``indices`` (b, k)."""
    idx = np.asarray(indices, dtype=np.int64)
    w = np.zeros((idx.shape[0], n))
    np.add.at(w, (np.arange(idx.shape[0])[:, None], idx), 1.0)
    return w


def percentile_interval(values, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the finite values (NaN, NaN when none is finite)."""
    v = np.asarray(values, float).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    tail = 50.0 * (1.0 - level)
    lo, hi = np.percentile(v, [tail, 100.0 - tail])
    return float(lo), float(hi)


def fit_law(
    per_unit: Sequence[float],
    measured: Sequence[float],
    *,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> dict:
    """Point statistics of one law (:func:`weighted_statistics` with unit weights) and
    their bootstrap 95 % percentile intervals (``<name>_ci``, cases resampled with
    replacement); ``boot`` holds the resampled arrays (b,) and ``indices`` the draws."""
    u = np.asarray(per_unit, float)
    m = np.asarray(measured, float)
    point = weighted_statistics(u, m, np.ones(u.size))
    idx = bootstrap_indices(u.size, resamples=resamples, seed=seed)
    boot = weighted_statistics(u, m, resample_weights(idx, u.size)) if u.size else {}
    out = dict(point)
    for key in ("constant", "r2", "loo_r2", "rms_log_error"):
        out[f"{key}_ci"] = percentile_interval(boot[key]) if boot else (math.nan, math.nan)
    out["boot"] = boot
    out["indices"] = idx
    out["n"] = int(u.size)
    return out


def influence(per_unit: Sequence[float], measured: Sequence[float]) -> dict[str, np.ndarray]:
    """What leaving each case out does (n,) arrays: ``constant_without`` K_(-i),
    ``r2_without`` (R^2 of the other n - 1 cases with K_(-i)), ``loo_r2_without``, and
    ``variance_share`` (m_i - mbar)^2 / SS_tot, the case's share of the variance R^2 must
    explain."""
    u = np.asarray(per_unit, float)
    m = np.asarray(measured, float)
    n = u.size
    if n == 0:
        z = np.zeros(0)
        return {"constant_without": z, "r2_without": z, "loo_r2_without": z, "variance_share": z}
    s = weighted_statistics(u, m, 1.0 - np.eye(n))
    dev = (m - m.mean()) ** 2
    share = dev / dev.sum() if dev.sum() > 0 else np.full(n, math.nan)
    return {
        "constant_without": s["constant"],
        "r2_without": s["r2"],
        "loo_r2_without": s["loo_r2"],
        "variance_share": share,
    }


def probability_best(scores: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Fraction of resamples in which each law has the highest score (b,) (NaN never wins;
    resamples where every score is NaN are not counted; ties go to the first law)."""
    names = list(scores)
    if not names:
        return {}
    s = np.vstack([np.asarray(scores[k], float) for k in names])
    valid = np.isfinite(s).any(axis=0)
    if not valid.any():
        return dict.fromkeys(names, math.nan)
    best = np.argmax(np.where(np.isfinite(s), s, -np.inf)[:, valid], axis=0)
    counts = np.bincount(best, minlength=len(names))
    return {k: float(c) / float(valid.sum()) for k, c in zip(names, counts, strict=True)}


def prediction_interval(
    fit: Mapping, per_unit_new: float, per_unit: Sequence[float], measured: Sequence[float]
) -> tuple[float, float]:
    """95 % bootstrap prediction interval of a new case's rate (mm^3/Mc).

    Each resample b predicts K_b u_new times the leave-one-out ratio m_j / (K_(-j),b u_j)
    of one case j drawn from it: the constant's uncertainty and the case-to-case scatter
    out of sample, both multiplicative as rates spanning 1-25 mm^3/Mc are.
    """
    boot = fit.get("boot") or {}
    if not boot:
        return math.nan, math.nan
    u = np.asarray(per_unit, float)
    m = np.asarray(measured, float)
    j = np.asarray(fit["indices"])[:, 0]
    rows = np.arange(len(j))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = m[j] / (boot["constant_loo"][rows, j] * u[j])
        pred = boot["constant"] * float(per_unit_new) * ratio
    return percentile_interval(pred)


def r2_ceiling(
    per_unit: Sequence[float], measured: Sequence[float], *, rtol: float = 1e-9
) -> float:
    """The highest R^2 any constant could reach: 1 - SS_within / SS_tot, SS_within the
    scatter of the measured rates about their mean within each set of cases that the law
    predicts alike (per-unit predictions equal within ``rtol``). Measured tests that map to
    one model (a design difference the library does not represent) cap R^2 below 1 for
    every law; NaN with fewer than 2 cases or no spread."""
    u = np.asarray(per_unit, float)
    m = np.asarray(measured, float)
    if u.size < 2:
        return math.nan
    ss_tot = float(np.sum((m - m.mean()) ** 2))
    if ss_tot == 0.0:
        return math.nan
    scale = float(np.max(np.abs(u))) or 1.0
    order = np.argsort(u, kind="stable")
    # consecutive sorted predictions closer than rtol x the largest start no new set
    breaks = np.r_[True, np.diff(u[order]) > rtol * scale]
    group = np.empty(u.size, dtype=np.int64)
    group[order] = np.cumsum(breaks) - 1
    n_g = np.bincount(group)
    mean_g = np.bincount(group, weights=m) / n_g
    return 1.0 - float(np.sum((m - mean_g[group]) ** 2)) / ss_tot


def ranking_note(n: int, p_best: float) -> str:
    """What the ranking of laws may be taken to mean, for ``laws.csv`` and the plots."""
    if n < MIN_CASES_FOR_RANKING:
        return f"ranking not significant (n = {n} < {MIN_CASES_FOR_RANKING})"
    if not (math.isfinite(p_best) and p_best >= 0.95):
        return "ranking not significant (no law is best in 95 % of resamples)"
    return "best law in at least 95 % of resamples"


# ---------------------------------------------------------------------------------------
# Input
# ---------------------------------------------------------------------------------------
def discover_cases(paths: Iterable[os.PathLike | str]) -> list[Path]:
    """Case files from files and folders (folders: every ``*.toml`` within, recursively).

    Missing paths, non-TOML files and folders without cases are InputError. The order is
    the given order, folders sorted; a file named twice is kept once.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    given = list(paths)
    if not given:
        raise InputError("corroborate: give at least one case file or folder")
    for raw in given:
        p = Path(raw).expanduser()
        if p.is_dir():
            found = sorted(f for f in p.rglob("*.toml") if f.is_file())
            if not found:
                raise InputError("folder holds no case files (*.toml)", file=p)
        elif p.is_file():
            if p.suffix.lower() != ".toml":
                raise InputError("not a case file (expected a .toml file)", file=p)
            found = [p]
        else:
            raise InputError("case file or folder not found", file=p)
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def material_of(case) -> str:
    """The polyethylene family of a case (``material.family``: conventional /
    cross-linked / vitamin-e); "conventional" when the case has none."""
    for dotted in MATERIAL_KEYS:
        value = case.get(dotted)
        if isinstance(value, str) and value.strip():
            return value.strip()
    return DEFAULT_MATERIAL


def _constants_used(case) -> dict[str, float]:
    from adaptive_wear.wear_laws import LAWS

    wear = case.section("wear")
    given = wear.get("constants") or {}
    return {
        name: float(given.get(name, law.constant_for(wear["constant_set"])))
        for name, law in LAWS.items()
    }


# ---------------------------------------------------------------------------------------
# Running the cases
# ---------------------------------------------------------------------------------------
@dataclass
class CaseResult:
    """One case of the study (a plain value; it crosses process boundaries).

    rates : {law: predicted mm^3/Mc}; constants : {law: constant used}
    status : "ok" or "failed: <error>" for the case as a whole (loading, geometry, the
        one cycle): then every law failed
    law_status : {law: "failed: <error>"} for the laws whose own run failed (long-term
        runs); a law not in it ran
    material : polyethylene family (:func:`material_of`); each family is fitted alone
    """

    case: str
    path: str
    status: str
    measured: float | None = None
    sd: float | None = None
    mean_pressure_MPa: float | None = None
    rates: dict[str, float] = field(default_factory=dict)
    constants: dict[str, float] = field(default_factory=dict)
    runtime_s: float = 0.0
    kinematics: dict[str, float] = field(default_factory=dict)
    law_status: dict[str, str] = field(default_factory=dict)
    material: str = DEFAULT_MATERIAL
    cached: bool = False  # taken from the result cache of the output folder (issue 15)

    @property
    def ok(self) -> bool:
        """The case itself ran (its one cycle); some laws may still have failed."""
        return self.status == "ok"

    def status_of(self, law: str) -> str:
        """ "ok" or "failed: ..." for one law of this case."""
        if not self.ok:
            return self.status
        return self.law_status.get(law, "ok")

    def law_ok(self, law: str) -> bool:
        return self.status_of(law) == "ok" and math.isfinite(self.rates.get(law, math.nan))

    @property
    def failed_laws(self) -> list[str]:
        return [law for law, st in self.law_status.items() if st != "ok"]

    @property
    def all_ok(self) -> bool:
        return self.ok and not self.failed_laws


def run_case(
    path: str,
    out: str,
    laws: Sequence[str],
    long_term: bool,
    case_plots: bool = False,
    case_meshes: bool = False,
) -> CaseResult:
    """Run one case (in a worker process); never raises: failures go into ``status``.

    case_plots : draw the case's own cycle plots (kinematics, forces, contact paths) in
        ``cases/<name>/``; off by default: they took two thirds of a case's time and the
        study does not use them (the case's ``output.plots`` is set false, issue 15)
    case_meshes : write the case's ``stage_000.vtp`` and ``stage_000.vtu`` (one-cycle mode);
        off by default: the study reads neither, and they cost 0.13 s of CPU a case, a
        third of its time besides the cycle (issue 15). Long-term runs (``--run``) always
        write their stages.
    """
    from adaptive_wear.case import load_case, with_overrides
    from adaptive_wear.run import measured_rate, run_cycle_job, run_job

    t0 = time.perf_counter()
    name = Path(path).stem
    result = CaseResult(case=name, path=path, status="ok")
    try:
        case = load_case(path)
        result.case = case.name
        result.measured, result.sd = measured_rate(case)
        result.material = material_of(case)
        result.constants = {k: v for k, v in _constants_used(case).items() if k in laws}
        folder = Path(out) / "cases" / case.name
        from adaptive_wear.sweep import shared_parts

        # cases that differ only in simulator, wear or experiment keys share the geometry,
        # its initial stage and (same flexion range) the femoral field of this process
        cycle_case = case if case_plots else with_overrides(case, {"output.plots": False})
        summary = run_cycle_job(
            cycle_case, out=folder, prebuilt=shared_parts(case), stage_meshes=case_meshes
        )
        result.mean_pressure_MPa = summary["cycle"]["mean_contact_pressure_MPa"]
        result.kinematics = summary["cycle"]["kinematics"]
        if not long_term:
            result.rates = {
                law: float(summary["wear_rates"][law]["volume_mm3_per_Mc"]) for law in laws
            }
        else:
            # every law evolves its own geometry: one adaptive run per law; the predicted
            # rate is the mean rate over the run (volume loss / cycles). A law that fails
            # fails alone: the others keep their runs.
            for law in laws:
                try:
                    s = run_job(with_overrides(case, {"wear.law": law}), out=folder / law)
                except Exception as e:  # noqa: BLE001 - reported per law
                    result.law_status[law] = _failed(e)
                    continue
                if not s.get("complete", True) or not s.get("totals"):
                    # the run stopped early for the solver: its mean rate covers only part
                    # of the cycles asked for, so it is not a prediction of the case
                    result.law_status[law] = f"failed: {s.get('stop_reason') or 'incomplete run'}"
                    continue
                cycles_mc = s["totals"]["cycles"] / 1e6
                result.rates[law] = float(s["totals"]["volume_loss_mm3"]) / cycles_mc
    except Exception as e:  # noqa: BLE001 - a failed case is reported, the study goes on
        result.status = _failed(e)
    result.runtime_s = time.perf_counter() - t0
    return result


def _failed(e: BaseException) -> str:
    msg = str(e).splitlines()[0] if str(e) else ""
    if os.environ.get("ADAPTIVE_WEAR_DEBUG"):
        traceback.print_exception(e)
    return f"failed: {type(e).__name__}: {msg}"


# ---------------------------------------------------------------------------------------
# Result cache (issue 15): a rerun with unchanged cases, files and code takes seconds
# ---------------------------------------------------------------------------------------
#: where the cached case results live, inside the study's output folder
CACHE_FOLDER = Path(".cache") / "cases"
#: bump when what a cache entry holds changes meaning
CACHE_VERSION = 1
#: the distributions whose version can change a result (the code itself is hashed)
_DEPENDENCIES = ("numpy", "scipy", "numba", "trimesh")


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """SHA-256 of the source of ``adaptive_wear`` and ``meshing`` (every ``.py``, ``.toml``,
    ``.csv`` and ``.json`` file, by relative path and content) and of the versions of the
    numerical dependencies: any edit of the code invalidates every cached result."""
    from importlib import metadata
    from importlib.util import find_spec

    h = hashlib.sha256()
    for name in ("adaptive_wear", "meshing"):
        # the package's folder without importing it: meshing's import (numba, scipy) took
        # a second in corroborate's figure helper, forked before anything imported it
        root = Path(find_spec(name).origin).resolve().parent
        files = sorted(
            f
            for f in root.rglob("*")
            if f.suffix in (".py", ".toml", ".csv", ".json")
            and "__pycache__" not in f.parts
            and f.is_file()
        )
        for f in files:
            h.update(f"{name}/{f.relative_to(root).as_posix()}\0".encode())
            h.update(hashlib.sha256(f.read_bytes()).digest())
    for dist in _DEPENDENCIES:
        try:
            version = metadata.version(dist)
        except metadata.PackageNotFoundError:
            version = ""
        h.update(f"{dist}={version}\0".encode())
    return h.hexdigest()


def _files_in(node) -> list[Path]:
    """Every existing file a validated case refers to (meshes, profile CSVs, ...)."""
    if isinstance(node, Mapping):
        return [f for v in node.values() for f in _files_in(v)]
    if isinstance(node, list | tuple):
        return [f for v in node for f in _files_in(v)]
    if isinstance(node, Path) and node.is_file():
        return [node]
    return []


def case_cache_key(case, *, laws: Sequence[str], long_term: bool) -> str:
    """SHA-256 of what decides a case's result: the validated case (defaults filled in),
    the contents of every file it refers to, the laws, the mode, the code version
    (:func:`code_version`) and the numba switch (its path agrees with numpy's to 1e-14,
    not bit for bit)."""
    files = {
        str(f): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(set(_files_in(case.data)))
    }
    text = json.dumps(
        {
            "version": CACHE_VERSION,
            "case": case.data,
            "files": files,
            "laws": list(laws),
            "long_term": bool(long_term),
            "code": code_version(),
            "numba": os.environ.get("ADAPTIVE_WEAR_NUMBA", ""),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _cache_path(folder: Path, key: str) -> Path:
    return Path(folder) / CACHE_FOLDER / f"{key}.json"


def cached_result(
    folder: Path, key: str, path: str, *, needs: Sequence[str] = ()
) -> CaseResult | None:
    """The cached result of the case with ``key`` (its file now given as ``path``), or None
    when there is none, it cannot be read, or the case's own output folder is gone or lacks
    one of the files ``needs`` (names in it: a study asking for the stage meshes reruns a
    case cached by a study that did not write them)."""
    entry = _cache_path(folder, key)
    try:
        data = json.loads(entry.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("key") != key:
        return None
    try:
        result = CaseResult(**{**data["result"], "path": path, "cached": True})
    except (KeyError, TypeError):
        return None
    own = Path(folder) / "cases" / result.case
    if not own.is_dir() or not all((own / name).is_file() for name in needs):
        return None
    return result


def store_result(folder: Path, key: str, result: CaseResult) -> None:
    """Cache a result that ran for every law; failures are not cached (they may be
    transient, and a failing case is quick to fail again)."""
    if not result.all_ok:
        return
    from dataclasses import asdict

    from adaptive_wear.writers.atomic import write_text_atomic

    record = {k: v for k, v in asdict(result).items() if k not in ("path", "cached")}
    # allow_nan: a NaN rate must come back as NaN (the JSON writers turn it into null)
    text = json.dumps({"key": key, "result": record}, allow_nan=True, sort_keys=True)
    entry = _cache_path(folder, key)
    entry.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(entry, text + "\n")


@dataclass
class Study:
    """Results of a corroboration study."""

    cases: list[CaseResult]
    laws: list[str]
    table: list[dict]  # rows of laws.csv
    rows: list[dict]  # rows of corroboration.csv
    out: Path
    runtime_s: float
    workers: int
    influence: list[dict] = field(default_factory=list)  # rows of influence.csv
    holdout: list[dict] = field(default_factory=list)  # rows of holdout.csv
    holdout_names: list[str] = field(default_factory=list)
    points: dict = field(default_factory=dict)  # Analysis.points, for the plots
    resamples: int = DEFAULT_RESAMPLES
    seed: int = DEFAULT_SEED


def _check_laws(laws: Sequence[str] | None) -> list[str]:
    from adaptive_wear.wear_laws import law_names

    names = list(law_names())
    if not laws:
        return names
    out = []
    for law in laws:
        if law not in names:
            raise InputError(
                f"corroborate: --law: unknown wear law {law!r} (allowed: {', '.join(names)})"
            )
        if law not in out:
            out.append(law)
    return out


def run_study(
    paths: Iterable[os.PathLike | str],
    *,
    out: os.PathLike | str | None = None,
    laws: Sequence[str] | None = None,
    workers: int | None = None,
    long_term: bool = False,
    progress: bool = False,
    holdout: Sequence[str] = (),
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
    cache: bool = True,
    case_plots: bool = False,
    case_meshes: bool = False,
) -> Study:
    """Run the cases in parallel, fit every law, write the tables and plots.

    holdout : names of cases (``case.name`` or the file's stem) left out of every fit and
        predicted by the constant fitted on the rest (``holdout.csv``)
    resamples, seed : the bootstrap over cases (reproducible for a given seed)
    cache : reuse the result of a case whose validated data, files, laws, mode and code
        are unchanged since an earlier study in the same ``out`` folder
        (``out/.cache/cases/<sha256>.json``, :func:`case_cache_key`); False runs every case
    case_plots : also draw each case's own cycle plots (:func:`run_case`)
    case_meshes : also write each case's stage_000.vtp and .vtu (:func:`run_case`)
    """
    from adaptive_wear.case import load_case

    t0 = time.perf_counter()
    laws = _check_laws(laws)
    files = discover_cases(paths)
    # validate every case up front: bad input stops the study before any work (exit 2)
    names: dict[str, Path] = {}
    loaded = []
    for f in files:
        case = load_case(f)
        if case.name in names:
            raise InputError(
                f"case name {case.name!r} is also used by {names[case.name]} (case names "
                "must be unique within a study)",
                file=f,
                key="case.name",
            )
        names[case.name] = f
        loaded.append(case)
    held = _check_holdout(holdout, names)
    if int(resamples) < 1:
        raise InputError(f"corroborate: resamples must be >= 1, got {resamples}")
    folder = Path(out) if out is not None else DEFAULT_OUT
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [
        (str(f), str(folder), tuple(laws), bool(long_term), bool(case_plots), bool(case_meshes))
        for f in files
    ]
    needs = ("stage_000.vtp", "stage_000.vtu") if case_meshes and not long_term else ()
    results: list[CaseResult | None] = [None] * len(jobs)
    keys = [case_cache_key(c, laws=laws, long_term=long_term) if cache else "" for c in loaded]
    done = 0
    todo = []
    for i, job in enumerate(jobs):
        hit = cached_result(folder, keys[i], job[0], needs=needs) if cache else None
        if hit is None:
            todo.append(i)
            continue
        results[i] = hit
        done += 1
        _progress(progress, done, len(jobs), hit)
    # longest first (the pool then ends with short cases on both workers), ties in order
    todo.sort(key=lambda i: -_expected_cost(loaded[i], long_term))
    n_workers = max(1, min(int(workers or os.cpu_count() or 1), len(todo)))

    def finished(i: int, result: CaseResult) -> None:
        nonlocal done
        results[i] = result
        if cache:
            store_result(folder, keys[i], result)
        done += 1
        _progress(progress, done, len(jobs), result)

    warm = None
    if n_workers == 1:
        for i in todo:
            finished(i, run_case(*jobs[i]))
    else:
        from adaptive_wear.sweep import geometry_key

        geometry = {i: geometry_key(loaded[i]) for i in todo}
        cost = {i: _expected_cost(loaded[i], long_term) for i in todo}
        warm = _run_pinned(jobs, todo, geometry, n_workers, finished, cost=cost)
    if warm is not None:
        warm.join()
    cases = [r for r in results if r is not None]
    analysis = analyse(cases, laws, holdout=held, resamples=int(resamples), seed=int(seed))
    rows = corroboration_rows(cases, laws, holdout=held, loo=analysis.loo)
    study = Study(
        cases=cases,
        laws=laws,
        table=analysis.table,
        rows=rows,
        out=folder,
        runtime_s=time.perf_counter() - t0,
        workers=n_workers,
        influence=analysis.influence,
        holdout=analysis.holdout,
        holdout_names=held,
        points=analysis.points,
        resamples=int(resamples),
        seed=int(seed),
    )
    write_outputs(study)
    return study


def next_case(
    remaining: Sequence[int], geometry: Mapping[int, str], held: Iterable[str], others
) -> int:
    """The case a free worker runs next (issue 15): the first of ``remaining`` (longest
    first) whose geometry the worker holds, else the first whose geometry no other worker
    holds (``others``), else the first. Cases of one geometry then stay on one worker,
    which builds the geometry and the femoral field once, until the end of the study
    evens the load."""
    held, others = set(held), set(others)
    for i in remaining:
        if geometry[i] in held:
            return i
    for i in remaining:
        if geometry[i] not in others:
            return i
    return remaining[0]


def worth_sharing(
    i: int,
    remaining: Sequence[int],
    geometry: Mapping[int, str],
    holders: int,
    cost: Mapping[int, float],
    done: Sequence[tuple[float, float, bool]],
) -> bool:
    """Whether a free worker should build the geometry other workers hold to run case ``i``
    (issue 15): only when the build and the case take it less time than the ``holders``
    need for the cases of that geometry still waiting (``remaining``). At the end of a
    study a second build of a geometry (0.7-1.4 s) for its last short cases (0.3-0.5 s
    each) made the study end later than leaving them to the worker that holds it.

    cost : {case: relative cost} (:func:`_expected_cost`); done : (cost, seconds, whether
    it built its geometry) of the finished cases, from which the seconds per unit of cost
    (median over cases that built nothing) and a build's seconds (median excess of the
    cases that built) are estimated. Without both estimates: True (share, as before).
    """
    plain = [t / c for c, t, built in done if not built and c > 0]
    if not plain or not any(built for _, _, built in done):
        return True
    rate = float(np.median(plain))
    build_s = float(np.median([max(0.0, t - rate * c) for c, t, built in done if built]))
    queue_s = rate * sum(cost[j] for j in remaining if geometry[j] == geometry[i])
    return build_s + rate * cost[i] < queue_s / max(1, holders)


def _worker_loop(conn) -> None:
    """A corroborate worker: run the jobs received on ``conn`` until None or EOF."""
    try:
        while True:
            job = conn.recv()
            if job is None:
                return
            conn.send(run_case(*job))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        return


def _start_worker(ctx):
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_worker_loop, args=(child,), daemon=True)
    proc.start()
    child.close()  # the parent's copy: a worker that dies then reads as EOF
    return proc, parent


def _run_pinned(jobs, todo, geometry, n_workers, finished, cost=None):
    """Run the cases ``todo`` on ``n_workers`` processes, one case in flight per worker,
    each worker given its next case by :func:`next_case` (a shared pool cannot say which
    worker takes a case: both workers built most of the library's 4 geometries). Plain
    processes and pipes: every worker is forked before the parent starts any thread.
    cost : {case: relative cost}; given, a free worker first takes the longest case of a
    geometry nobody holds (the builds come first, the study ends with short cases), and
    builds a geometry another worker holds only when :func:`worth_sharing` says it ends
    the study sooner, else it waits (and gets a case when every worker is free again).
    Returns the thread importing the figures' modules (started once the workers exist)."""
    import multiprocessing
    from multiprocessing.connection import wait

    # imported before the workers fork: they inherit the modules instead of each
    # importing them again. numba's cached kernels are not loaded here (measured: 1.5 CPU s
    # in this process before the fork, on one core, against 0.9 s saved in each worker's
    # first cycle, in parallel on two)
    import adaptive_wear.run  # noqa: F401
    from adaptive_wear.sweep import CACHE_SIZE, START_METHOD, _warm_imports

    ctx = multiprocessing.get_context(START_METHOD)
    remaining = list(todo)
    workers = [_start_worker(ctx) for _ in range(n_workers)]
    held: list[list[str]] = [[] for _ in range(n_workers)]  # each worker's cache, oldest first
    running: dict[int, int] = {}  # worker -> case index
    built: dict[int, bool] = {}  # case -> its worker built the geometry for it
    done: list[tuple[float, float, bool]] = []  # (cost, seconds, built) of finished cases
    # workers yet to finish a case: a worker's first case also pays the process's one-time
    # costs (numba's kernels loaded, modules imported: 1-3 s at load 8), which made the
    # build estimate two to three times a build and left one core idle for the last 8
    # cases of a held geometry (issue 15). The first cases (first_done) count only until
    # a later case has built a geometry
    fresh = set(range(n_workers))
    first_done: list[tuple[float, float, bool]] = []

    def estimates() -> list[tuple[float, float, bool]]:
        return done if any(b for _, _, b in done) else done + first_done

    def give(w: int) -> None:
        if not remaining:
            return
        others = {g for v in range(n_workers) if v != w for g in held[v]}
        i = next_case(remaining, geometry, held[w], others)
        if cost is not None:
            # builds first: a geometry nobody holds is built now, not at the end, where
            # its build (0.7-1.4 s) would be the study's last seconds on one core
            new = [j for j in remaining if geometry[j] not in others | set(held[w])]
            i = new[0] if new else i
        holders = sum(geometry[i] in held[v] for v in range(n_workers) if v != w)
        if (
            cost is not None
            and running  # else every worker is free: this one takes it
            and geometry[i] not in held[w]
            and holders
            and not worth_sharing(i, remaining, geometry, holders, cost, estimates())
        ):
            return  # left to the workers holding its geometry: this one waits
        remaining.remove(i)
        built[i] = geometry[i] not in held[w]
        if geometry[i] in held[w]:
            held[w].remove(geometry[i])
        held[w].append(geometry[i])
        del held[w][:-CACHE_SIZE]
        workers[w][1].send(jobs[i])
        running[w] = i

    warm = None
    try:
        for w in range(n_workers):
            give(w)
        warm = _warm_imports(True)  # matplotlib for the figures while the workers compute
        while running:
            ready = wait([workers[w][1] for w in running])
            for w in [v for v in running if workers[v][1] in ready]:
                i = running.pop(w)
                try:
                    result = workers[w][1].recv()
                except (EOFError, OSError) as e:  # the worker died (killed, out of memory)
                    result = CaseResult(
                        case=Path(jobs[i][0]).stem,
                        path=jobs[i][0],
                        status=f"failed: the worker process died ({type(e).__name__})",
                    )
                    workers[w][1].close()
                    workers[w] = _start_worker(ctx)
                    held[w] = []
                    fresh.add(w)
                else:
                    first = w in fresh
                    fresh.discard(w)
                    if cost is not None and result.ok and not result.cached:
                        entry = (cost[i], result.runtime_s, built[i])
                        (first_done if first else done).append(entry)
                finished(i, result)
                give(w)
            for v in range(n_workers):  # the waiting workers: is sharing now worth it?
                if v not in running:
                    give(v)
    except BaseException:
        for proc, _ in workers:
            proc.terminate()
        raise
    finally:
        for _proc, conn in workers:
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
        for proc, _ in workers:
            proc.join(timeout=5)
    return warm


def _check_holdout(holdout: Sequence[str], names: Mapping[str, Path]) -> list[str]:
    """Case names of ``--holdout`` (a case's name or its file's stem); unknown is bad input."""
    by_stem = {f.stem: name for name, f in names.items()}
    out: list[str] = []
    for raw in holdout or ():
        key = Path(str(raw)).stem if str(raw).endswith(".toml") else str(raw)
        name = key if key in names else by_stem.get(key)
        if name is None:
            raise InputError(
                f"corroborate: --holdout: no case named {raw!r} among the cases given "
                f"(names: {', '.join(sorted(names))})"
            )
        if name not in out:
            out.append(name)
    if out and len(out) == len(names):
        raise InputError("corroborate: --holdout names every case: nothing is left to fit")
    return out


def _progress(enabled: bool, done: int, total: int, r: CaseResult) -> None:
    """One line per finished case on stderr, flushed (a log file sees it at once)."""
    if not enabled:
        return
    status = r.status
    if r.ok and r.failed_laws:
        status = f"failed for {len(r.failed_laws)} law(s): {', '.join(r.failed_laws)}"
    took = "cached" if r.cached else f"{r.runtime_s:.1f} s"
    print(f"[{done}/{total}] {r.case}: {status} ({took})", file=sys.stderr, flush=True)


def _expected_cost(case, long_term: bool) -> float:
    """A rough relative cost of a case for ordering the pool's work (not a time): steps x
    articular nodes (~ 1 / edge^2) x 2 in force control (about twice the Newton
    evaluations); long-term runs x their cycles over the block size."""
    sim = case.section("simulator")
    edge = case.get("geometry.insert.edge_length_mm") or 1.0
    cost = float(sim["steps_per_cycle"]) / float(edge) ** 2
    cost *= 2.0 if sim["control"] == "force" else 1.0
    if long_term:
        a = case.section("adaptive")
        cost *= max(1.0, float(a["cycles"]) / float(a.get("block") or 0.5e6))
    return cost


def failure_lines(study: Study) -> list[str]:
    """One line per failed case and law ("case: law: status"), in the cases' order."""
    lines = []
    for c in study.cases:
        if not c.ok:
            lines.append(f"{c.case}: all laws: {c.status}")
            continue
        for law in study.laws:
            if c.status_of(law) != "ok":
                lines.append(f"{c.case}: {law}: {c.status_of(law)}")
    return lines


# ---------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------
@dataclass
class Analysis:
    """The statistics of a study, per material family and law.

    table : rows of ``laws.csv``; influence : rows of ``influence.csv``; holdout : rows of
    ``holdout.csv``; points : {(material, law): {"cases", "measured", "sd", "fitted",
    "fitted_low", "fitted_high", "loo"} lists over the fitted cases (mm^3/Mc), plus
    "holdout_*" lists over the held-out cases} for the plots; loo : {(case, law): the
    leave-one-out prediction mm^3/Mc}
    """

    table: list[dict]
    influence: list[dict]
    holdout: list[dict]
    points: dict
    loo: dict


def _fit_set(
    cases: Sequence[CaseResult], law: str, material: str | None = None, holdout=()
) -> list[CaseResult]:
    return [
        c
        for c in cases
        if c.law_ok(law)
        and c.measured is not None
        and c.case not in holdout
        and (material is None or c.material == material)
    ]


def _per_unit(cases: Sequence[CaseResult], law: str) -> np.ndarray:
    return np.array([c.rates[law] / c.constants[law] for c in cases], float)


def materials_of(cases: Sequence[CaseResult]) -> list[str]:
    """Material families with at least one measured case, the default one first."""
    found = {c.material for c in cases if c.measured is not None}
    return sorted(found, key=lambda g: (g != DEFAULT_MATERIAL, g))


def analyse(
    cases: Sequence[CaseResult],
    laws: Sequence[str],
    *,
    holdout: Iterable[str] = (),
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> Analysis:
    """Fit every law separately for every material family (rows of different materials
    never share a constant), on the measured cases that ran for that law and are not held
    out; predict the held-out cases with the constant of their family."""
    from adaptive_wear.wear_laws import LAWS

    held = set(holdout)
    table: list[dict] = []
    infl: list[dict] = []
    hold: list[dict] = []
    points: dict = {}
    loo: dict = {}
    for material in materials_of(cases):
        fits = {}
        for law in laws:
            fit_cases = _fit_set(cases, law, material, held)
            u = _per_unit(fit_cases, law)
            m = np.array([c.measured for c in fit_cases], float)
            fits[law] = (fit_cases, u, m, fit_law(u, m, resamples=resamples, seed=seed))
        # ranking: the cases every law ran for, resampled once for all laws (paired)
        names = {law: {c.case for c in fits[law][0]} for law in laws}
        common = [c for c in fits[laws[0]][0] if all(c.case in names[law] for law in laws)]
        idx = bootstrap_indices(len(common), resamples=resamples, seed=seed)
        w = resample_weights(idx, len(common))
        m_common = np.array([c.measured for c in common], float)
        scores = {
            law: (
                weighted_statistics(_per_unit(common, law), m_common, w)["loo_r2"]
                if common
                else np.zeros(0)
            )
            for law in laws
        }
        p_best = probability_best(scores)
        group_rows = []
        for law in laws:
            fit_cases, u, m, f = fits[law]
            used = sorted({c.constants[law] for c in fit_cases})
            predicted = u * np.array([c.constants[law] for c in fit_cases], float)
            k = f["constant"]
            k_lo, k_hi = f["constant_ci"]
            row = {
                "material": material,
                "law": law,
                "n_cases": f["n"],
                # the library normally uses one constant per law; NaN if they differ
                "constant_used": used[0] if len(used) == 1 else math.nan,
                "constant_fitted": k,
                "constant_ci_low": k_lo,
                "constant_ci_high": k_hi,
                "loo_r2": f["loo_r2"],
                "loo_r2_ci_low": f["loo_r2_ci"][0],
                "loo_r2_ci_high": f["loo_r2_ci"][1],
                "r2": f["r2"],
                "r2_ci_low": f["r2_ci"][0],
                "r2_ci_high": f["r2_ci"][1],
                "rms_log_error": f["rms_log_error"],
                "rms_log_error_ci_low": f["rms_log_error_ci"][0],
                "rms_log_error_ci_high": f["rms_log_error_ci"][1],
                "loo_rms_log_error": f["loo_rms_log_error"],
                "constant_log_fit": f["constant_log"],
                "rank": 0,
                "p_best": p_best.get(law, math.nan),
                "n_ranking": len(common),
                "ranking_note": "",
                "r2_ceiling": r2_ceiling(u, m),
                "r2_constant_used": r_squared(m, predicted) if len(m) else math.nan,
                "units": LAWS[law].units,
                "r2_published": (
                    math.nan if LAWS[law].r2_revised is None else LAWS[law].r2_revised
                ),
            }
            group_rows.append(row)
            k_loo = f["constant_loo"] if f["n"] else np.zeros(0)
            for c, uj, kj in zip(fit_cases, u, k_loo, strict=True):
                loo[(c.case, law)] = float(kj * uj)
            points[(material, law)] = {
                "cases": [c.case for c in fit_cases],
                "measured": m.tolist(),
                "sd": [math.nan if c.sd is None else c.sd for c in fit_cases],
                "fitted": (k * u).tolist(),
                "fitted_low": (k_lo * u).tolist(),
                "fitted_high": (k_hi * u).tolist(),
                "loo": (k_loo * u).tolist(),
                "holdout_cases": [],
                "holdout_measured": [],
                "holdout_sd": [],
                "holdout_predicted": [],
                "holdout_low": [],
                "holdout_high": [],
            }
            if f["n"]:
                s = influence(u, m)
                for i, c in enumerate(fit_cases):
                    infl.append(
                        {
                            "material": material,
                            "law": law,
                            "case": c.case,
                            "measured_mm3_per_Mc": c.measured,
                            "variance_share": s["variance_share"][i],
                            "constant_without": s["constant_without"][i],
                            "constant_change_pct": 100.0 * (s["constant_without"][i] / k - 1.0),
                            "r2_without": s["r2_without"][i],
                            "r2_change": s["r2_without"][i] - f["r2"],
                            "loo_r2_without": s["loo_r2_without"][i],
                            "loo_r2_change": s["loo_r2_without"][i] - f["loo_r2"],
                        }
                    )
            for c in cases:
                if c.case not in held or c.material != material or not c.law_ok(law):
                    continue
                uh = c.rates[law] / c.constants[law]
                lo, hi = prediction_interval(f, uh, u, m)
                pred = k * uh
                measured = math.nan if c.measured is None else float(c.measured)
                hold.append(
                    {
                        "material": material,
                        "law": law,
                        "case": c.case,
                        "measured_mm3_per_Mc": measured,
                        "sd_mm3_per_Mc": math.nan if c.sd is None else c.sd,
                        "predicted_mm3_per_Mc": pred,
                        "constant_interval_low_mm3_per_Mc": k_lo * uh,
                        "constant_interval_high_mm3_per_Mc": k_hi * uh,
                        "prediction_interval_low_mm3_per_Mc": lo,
                        "prediction_interval_high_mm3_per_Mc": hi,
                        "ratio_predicted_to_measured": pred / measured
                        if measured and math.isfinite(measured)
                        else math.nan,
                        "measured_in_interval": int(lo <= measured <= hi)
                        if math.isfinite(measured) and math.isfinite(lo)
                        else "",
                        "n_fit": f["n"],
                    }
                )
                p = points[(material, law)]
                p["holdout_cases"].append(c.case)
                p["holdout_measured"].append(measured)
                p["holdout_sd"].append(math.nan if c.sd is None else c.sd)
                p["holdout_predicted"].append(pred)
                p["holdout_low"].append(lo)
                p["holdout_high"].append(hi)
        top = max((p for p in p_best.values() if math.isfinite(p)), default=math.nan)
        for row, r in zip(group_rows, ranks([row["loo_r2"] for row in group_rows]), strict=True):
            row["rank"] = r
            row["ranking_note"] = ranking_note(len(common), top)
        table.extend(group_rows)
    return Analysis(table=table, influence=infl, holdout=hold, points=points, loo=loo)


def laws_table(
    cases: Sequence[CaseResult],
    laws: Sequence[str],
    *,
    holdout: Iterable[str] = (),
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> list[dict]:
    """Rows of ``laws.csv``: one per material family and law (:func:`analyse`)."""
    return analyse(cases, laws, holdout=holdout, resamples=resamples, seed=seed).table


def corroboration_rows(
    cases: Sequence[CaseResult],
    laws: Sequence[str],
    *,
    holdout: Iterable[str] = (),
    loo: Mapping | None = None,
) -> list[dict]:
    held = set(holdout)
    loo = loo or {}
    rows = []
    for c in cases:
        for law in laws:
            in_fit = c.law_ok(law) and c.measured is not None and c.case not in held
            rows.append(
                {
                    "case": c.case,
                    "law": law,
                    "predicted_mm3_per_Mc": c.rates.get(law, math.nan),
                    "measured_mm3_per_Mc": math.nan if c.measured is None else c.measured,
                    "sd_mm3_per_Mc": math.nan if c.sd is None else c.sd,
                    "mean_contact_pressure_MPa": (
                        math.nan if c.mean_pressure_MPa is None else c.mean_pressure_MPa
                    ),
                    "constant_used": c.constants.get(law, math.nan),
                    "in_fit": int(in_fit),
                    "status": c.status_of(law),
                    "material": c.material,
                    "holdout": int(c.case in held),
                    "loo_predicted_mm3_per_Mc": loo.get((c.case, law), math.nan),
                }
            )
    return rows


def format_table(study: Study) -> str:
    """The laws of every material family, leave-one-out R^2 (the headline) first."""

    def num(x, fmt):
        if x is not None and math.isfinite(x):
            return format(x, fmt)
        width = fmt.lstrip("<>").split(".")[0]
        return format("n/a", f">{width}") if width else "n/a"

    def ci(lo, hi, fmt):
        return f"[{num(lo, fmt)}, {num(hi, fmt)}]"

    lines = []
    w = max([12] + [len(r["law"]) + 2 for r in study.table])
    for material in dict.fromkeys(r["material"] for r in study.table):
        rows = sorted(
            (r for r in study.table if r["material"] == material), key=lambda r: r["rank"]
        )
        lines.append(
            f"material {material}: n = {rows[0]['n_cases'] if rows else 0}, "
            "95 % bootstrap intervals; " + (rows[0]["ranking_note"] if rows else "")
        )
        lines.append(
            f"{'law':<{w}}{'LOO R^2':>8} {'[95 %]':<16}{'R^2':>7} {'[95 %]':<16}"
            f"{'K fitted':>10} {'[95 %]':<20}{'RMS log':>8}{'P(best)':>8}{'rank':>5}{'n':>4}"
        )
        for r in rows:
            lines.append(
                f"{r['law']:<{w}}{num(r['loo_r2'], '>8.2f')} "
                f"{ci(r['loo_r2_ci_low'], r['loo_r2_ci_high'], '.2f'):<16}"
                f"{num(r['r2'], '>7.2f')} {ci(r['r2_ci_low'], r['r2_ci_high'], '.2f'):<16}"
                f"{num(r['constant_fitted'], '>10.3g')} "
                f"{ci(r['constant_ci_low'], r['constant_ci_high'], '.3g'):<20}"
                f"{num(r['rms_log_error'], '>8.2f')}{num(r['p_best'], '>8.2f')}"
                f"{r['rank']:>5d}{r['n_cases']:>4d}"
            )
    return "\n".join(lines)


def format_holdout(study: Study) -> str:
    """Held-out cases: predicted (fit on the rest) against measured, with the interval."""

    def num(x, fmt=".3g"):
        return format(x, fmt) if x is not None and math.isfinite(x) else "n/a"

    w = max([12] + [len(r["law"]) + 2 for r in study.holdout])
    lines = [
        f"held out (fitted on the rest): {', '.join(study.holdout_names)}",
        f"{'case':<26}{'law':<{w}}{'measured':>9}{'predicted':>10} {'[95 % prediction]':<20}"
        f"{'ratio':>7}",
    ]
    for r in study.holdout:
        lo, hi = r["prediction_interval_low_mm3_per_Mc"], r["prediction_interval_high_mm3_per_Mc"]
        lines.append(
            f"{r['case']:<26}{r['law']:<{w}}{num(r['measured_mm3_per_Mc']):>9}"
            f"{num(r['predicted_mm3_per_Mc']):>10} {'[' + num(lo) + ', ' + num(hi) + ']':<20}"
            f"{num(r['ratio_predicted_to_measured'], '.2f'):>7}"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------
INFLUENCE_COLUMNS = (
    "material",
    "law",
    "case",
    "measured_mm3_per_Mc",
    "variance_share",
    "constant_without",
    "constant_change_pct",
    "r2_without",
    "r2_change",
    "loo_r2_without",
    "loo_r2_change",
)
HOLDOUT_COLUMNS = (
    "material",
    "law",
    "case",
    "measured_mm3_per_Mc",
    "sd_mm3_per_Mc",
    "predicted_mm3_per_Mc",
    "prediction_interval_low_mm3_per_Mc",
    "prediction_interval_high_mm3_per_Mc",
    "constant_interval_low_mm3_per_Mc",
    "constant_interval_high_mm3_per_Mc",
    "ratio_predicted_to_measured",
    "measured_in_interval",
    "n_fit",
)


def _suffix(material: str) -> str:
    """File-name suffix of a material family: none for the default one."""
    if material == DEFAULT_MATERIAL:
        return ""
    return "_" + "".join(ch if ch.isalnum() else "_" for ch in material.lower()).strip("_")


def write_outputs(study: Study) -> None:
    from adaptive_wear.writers import write_csv, write_json_atomic

    folder = study.out
    write_csv(folder / "corroboration.csv", study.rows, columns=CORROBORATION_COLUMNS)
    write_csv(folder / "laws.csv", study.table, columns=LAWS_COLUMNS)
    write_csv(folder / "influence.csv", study.influence, columns=INFLUENCE_COLUMNS)
    if study.holdout_names:
        write_csv(folder / "holdout.csv", study.holdout, columns=HOLDOUT_COLUMNS)
    figures: list[tuple[Path, str, dict]] = []  # (path, plotter, draw_once's keywords)
    for material in dict.fromkeys(r["material"] for r in study.table):
        rows = [r for r in study.table if r["material"] == material]
        panels = []
        for r in sorted(rows, key=lambda r: r["rank"]):
            p = study.points[(material, r["law"])]
            if not p["cases"] and not p["holdout_cases"]:
                continue
            panels.append(
                {
                    "law": f"{r['law']} (rank {r['rank']}, P(best) {_num(r['p_best'], '.2f')})",
                    "measured": p["measured"],
                    "predicted": p["fitted"],
                    "low": p["fitted_low"],
                    "high": p["fitted_high"],
                    "sd": p["sd"],
                    "labels": p["cases"],
                    "subtitle": (
                        f"LOO R\u00b2 {_num(r['loo_r2'], '.2f')} "
                        f"[{_num(r['loo_r2_ci_low'], '.2f')}, "
                        f"{_num(r['loo_r2_ci_high'], '.2f')}], "
                        f"R\u00b2 {_num(r['r2'], '.2f')}\nK = {_num(r['constant_fitted'], '.3g')} "
                        f"[{_num(r['constant_ci_low'], '.3g')}, "
                        f"{_num(r['constant_ci_high'], '.3g')}], n = {r['n_cases']}"
                    ),
                    "holdout": {
                        "measured": p["holdout_measured"],
                        "predicted": p["holdout_predicted"],
                        "low": p["holdout_low"],
                        "high": p["holdout_high"],
                        "sd": p["holdout_sd"],
                        "labels": p["holdout_cases"],
                    },
                }
            )
        note = rows[0]["ranking_note"] if rows else ""
        head = (
            f"{material} polyethylene: fitted constant per law, bars: measured SD and the "
            f"95 % interval of the constant; {note}"
        )
        if panels:
            figures.append(
                (
                    folder / f"predicted_vs_measured{_suffix(material)}.png",
                    "plot_predicted_vs_measured_panels",
                    {"panels": panels, "title": head},
                )
            )
        infl = [i for i in study.influence if i["material"] == material]
        names = list(dict.fromkeys(i["case"] for i in infl))
        if names:
            laws = [r["law"] for r in rows]
            dk = np.full((len(laws), len(names)), math.nan)
            dr = np.full((len(laws), len(names)), math.nan)
            share = np.full(len(names), math.nan)
            for i in infl:
                li, ci = laws.index(i["law"]), names.index(i["case"])
                dk[li, ci] = i["constant_change_pct"]
                dr[li, ci] = i["loo_r2_change"]
                share[ci] = i["variance_share"]
            figures.append(
                (
                    folder / f"influence{_suffix(material)}.png",
                    "plot_influence",
                    {
                        "cases": names,
                        "laws": laws,
                        "constant_change_pct": dk,
                        "loo_r2_change": dr,
                        "variance_share": share,
                        "title": f"{material} polyethylene: each case left out of the fit",
                    },
                )
            )
    pressure_points = [
        [c.case, c.ok, c.measured, c.sd, c.mean_pressure_MPa] for c in study.cases
    ]  # what plot_measured_vs_pressure draws, for draw_once's digest
    figures.append(
        (
            folder / "measured_vs_pressure.png",
            "plot_measured_vs_pressure",
            {"digest_of": {"points": pressure_points}, "cases": study.cases},
        )
    )
    draw_figures(figures)
    write_json_atomic(
        folder / "corroboration.json",
        {
            "laws": study.table,
            "influence": study.influence,
            "holdout": study.holdout,
            "holdout_cases": study.holdout_names,
            "bootstrap": {"resamples": study.resamples, "seed": study.seed, "level": 0.95},
            "cases": [
                {
                    "case": c.case,
                    "path": c.path,
                    "status": c.status,
                    "material": c.material,
                    "law_status": {law: c.status_of(law) for law in study.laws},
                    "measured_mm3_per_Mc": c.measured,
                    "sd_mm3_per_Mc": c.sd,
                    "mean_contact_pressure_MPa": c.mean_pressure_MPa,
                    "predicted_mm3_per_Mc": c.rates,
                    "constants_used": c.constants,
                    "kinematics": c.kinematics,
                    "runtime_s": c.runtime_s,
                }
                for c in study.cases
            ],
            "workers": study.workers,
            "runtime_s": study.runtime_s,
        },
    )
    from adaptive_wear.writers.report import write_report  # issue 14: report.html

    write_report(folder, job="corroborate", inputs=[c.path for c in study.cases])


def _draw_list(figures, *, split: bool = False) -> None:
    """split : draw the panel figures in two processes (``plots`` ``split=True``)."""
    for path, plotter, kw in figures:
        options = {"split": True} if split and plotter == _PANELS else None
        draw_once(path, plotter, options=options, **kw)


_PANELS = "plot_predicted_vs_measured_panels"


def draw_figures(figures: Sequence[tuple[Path, str, Mapping]]) -> None:
    """Draw the study's figures (:func:`draw_once` each), the predicted-against-measured
    panels in this process and the others in a forked child at the same time (issue 15:
    drawing is a cold study's last few seconds, on one core while the other idled). Where
    fork is unavailable, or the child fails, they are drawn here, in order, so that an
    error is raised where it can be reported."""
    from adaptive_wear.sweep import START_METHOD

    mine = [f for f in figures if f[1] == _PANELS]
    rest = [f for f in figures if f[1] != _PANELS]
    if START_METHOD != "fork" or (os.cpu_count() or 1) < 2 or not mine or not rest:
        _draw_list(figures)
        return
    import multiprocessing

    child = multiprocessing.get_context("fork").Process(target=_draw_list, args=(rest,))
    child.start()
    try:
        # the panels, the longest figure, are drawn in two halves (a second child) while
        # the first child draws the rest: three processes for the two cores' last seconds
        _draw_list(mine, split=True)
    finally:
        child.join()
    if child.exitcode != 0:
        _draw_list(rest)
        return
    from adaptive_wear.writers.atomic import notify_written

    # the child's atomic writes were seen by the child's observers only (the manifest)
    for path, _, _ in rest:
        path = Path(path)
        for written in (path, path.parent / PLOT_STAMPS / f"{path.name}.json"):
            if written.exists():
                notify_written(written)


#: digests of the figures drawn into a study folder (draw_once)
PLOT_STAMPS = Path(".cache") / "plots"


def _plain(x):
    """JSON form of plot inputs: arrays as lists (NaN kept: json writes it as NaN)."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def draw_once(
    path: Path,
    plotter: str,
    *,
    digest_of: Mapping | None = None,
    options: Mapping | None = None,
    **inputs,
) -> Path:
    """Draw a figure unless ``path`` holds the one these inputs give (issue 15).

    plotter : name of the function (``adaptive_wear.writers.plots`` or this module's
        ``plot_measured_vs_pressure``) called as ``plotter(path, **inputs)``
    digest_of : what the figure shows, when ``inputs`` hold objects (defaults to inputs)
    options : more keywords of the plotter that do not change the file (``split``), left
        out of the digest

    The SHA-256 of the inputs, the code version and matplotlib's version is stamped in
    ``.cache/plots/<file>.json`` with the SHA-256 of the file written; a later study whose
    figure would be drawn from the same inputs keeps the file (drawing took most of a
    rerun's time: about 5 s for the library's panels on a quiet machine, matplotlib's
    import included). The figure is drawn by the same code from the same numbers, so the
    kept file is the one drawing it again would give.
    """
    from importlib import metadata

    path = Path(path)
    text = json.dumps(
        {
            "plotter": plotter,
            "inputs": inputs if digest_of is None else digest_of,
            "code": code_version(),
            "matplotlib": metadata.version("matplotlib"),
        },
        sort_keys=True,
        default=_plain,
    )
    digest = hashlib.sha256(text.encode()).hexdigest()
    stamp = path.parent / PLOT_STAMPS / f"{path.name}.json"
    try:
        old = json.loads(stamp.read_text(encoding="utf-8"))
        if (
            old.get("inputs") == digest
            and old.get("file") == hashlib.sha256(path.read_bytes()).hexdigest()
        ):
            return path
    except (OSError, ValueError, AttributeError):
        pass
    if plotter == "plot_measured_vs_pressure":
        draw = plot_measured_vs_pressure
    else:
        from adaptive_wear.writers import plots

        draw = getattr(plots, plotter)
    draw(path, **inputs, **(options or {}))
    from adaptive_wear.writers.atomic import write_text_atomic

    stamp.parent.mkdir(parents=True, exist_ok=True)
    file_digest = hashlib.sha256(path.read_bytes()).hexdigest()
    write_text_atomic(stamp, json.dumps({"inputs": digest, "file": file_digest}) + "\n")
    return path


def _num(x, fmt: str) -> str:
    return format(x, fmt) if x is not None and math.isfinite(x) else "n/a"


def plot_measured_vs_pressure(path: Path, cases: Sequence[CaseResult]) -> Path | None:
    """Measured wear rate against the cycle-averaged contact pressure of each case."""
    from adaptive_wear.writers.plots import DEFAULT_DPI, RATE_UNITS, _figure, _save

    pts = [c for c in cases if c.ok and c.measured is not None and c.mean_pressure_MPa is not None]
    fig = _figure(figsize=(5.6, 4.4))
    ax = fig.add_subplot()
    if pts:
        x = np.array([c.mean_pressure_MPa for c in pts])
        y = np.array([c.measured for c in pts])
        sd = np.array([math.nan if c.sd is None else c.sd for c in pts])
        ax.errorbar(x, y, yerr=sd, fmt="o", color="C1", ecolor="0.6", capsize=2, ls="none")
        for xi, yi, c in zip(x, y, pts, strict=True):
            ax.annotate(c.case, (xi, yi), xytext=(3, 3), textcoords="offset points", fontsize=6)
        ax.set_xlim(left=0.0)
        ax.set_ylim(bottom=0.0)
    else:
        ax.text(0.5, 0.5, "no case with a measured rate", ha="center", transform=ax.transAxes)
    ax.set_xlabel("cycle-averaged contact pressure (MPa)")
    ax.set_ylabel(f"measured wear rate ({RATE_UNITS})")
    ax.set_title(f"measured wear against contact pressure (n = {len(pts)})")
    ax.grid(True, alpha=0.3)
    return _save(fig, path, DEFAULT_DPI)


# ---------------------------------------------------------------------------------------
# Command
# ---------------------------------------------------------------------------------------
def print_study(study: Study, *, long_term: bool) -> int:
    """Print a finished study (the command's summary lines, the table of laws, the held-out
    cases, then the failures last) and return the exit code: 0 when every case ran for
    every law, 1 when any case or law failed (the study still wrote everything)."""
    n_ok = sum(c.ok for c in study.cases)
    n_fit = sum(c.ok and c.measured is not None for c in study.cases)
    print(
        f"corroborate: {len(study.cases)} cases ({n_ok} ran, {n_fit} with a measured rate "
        f"in the fit), {'long-term runs' if long_term else 'one cycle each'}, "
        f"{study.workers} workers, {study.runtime_s:.1f} s"
    )
    print(
        "leave-one-out R^2 (each measured case predicted by the constant fitted without "
        f"it) is the headline; {study.resamples} bootstrap resamples of the cases, seed "
        f"{study.seed}"
    )
    print(format_table(study))
    if study.holdout_names:
        print(format_holdout(study))
    print(f"wrote {study.out}")
    failures = failure_lines(study)
    if failures:
        n_cases = sum(not c.all_ok for c in study.cases)
        print(
            f"FAILED: {n_cases} of {len(study.cases)} cases ({len(failures)} case-law "
            "failures, left out of the fits; status in corroboration.csv):"
        )
        for line in failures:
            print(f"  {line}")
    sys.stdout.flush()
    return 1 if failures else 0

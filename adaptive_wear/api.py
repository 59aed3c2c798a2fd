"""The Python API: the study from a script or a notebook, results as objects.

``import adaptive_wear as aw``::

    case = aw.load_case("cases/demo.toml", **{"simulator.friction": 0.05})
    aw.check(case)                      # CheckResult: geometry report, warnings
    c = aw.cycle(case, out="out/cycle")  # CycleResult: .rates, .stage(0), .plot_wear_map()
    r = aw.run(case, out="out/run", cycles=2e6, block=1e6)  # RunResult: .history, .mesh
    aw.corroborate(["cases/library"], out="out/corr")       # CorroborationResult: .laws
    aw.corroborate(["cases/library"], out="out/ho", holdout=["dreyer2023_iso"])  # .holdout
    aw.sweep(case, vary={"simulator.friction": "uniform(0.02,0.06)"}, samples=4, workers=1)

Every function wraps the job the CLI runs (``adaptive_wear.run.run_cycle_job``,
``run_job``, ``adaptive_wear.corroborate.run_study``, ``adaptive_wear.sweep.run_sweep``)
and writes the same folder; the result objects read their tables and meshes back from that
folder, so a result describes what is on disk. Nothing exits: bad input raises
:class:`~adaptive_wear.errors.InputError`, a run the solver stopped raises
:class:`~adaptive_wear.errors.ConvergenceError` (its ``.result`` holds the completed
stages) unless ``raise_on_failure=False``.

Point-array names are read from the files, never assumed (they carry their units, e.g.
``wear_depth_mm``). Units of the tables: ``rates`` in mm^3/Mc (volume), mg/Mc (mass),
mm/Mc (max depth); ``history`` as in ``history.csv`` (units in the column names).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from adaptive_wear.errors import ConvergenceError, InputError

if TYPE_CHECKING:  # pragma: no cover - imports for the annotations only
    import pandas as pd
    import pyvista as pv
    from matplotlib.figure import Figure

    from adaptive_wear.case import Case

__all__ = [
    "load_case",
    "check",
    "cycle",
    "run",
    "corroborate",
    "sweep",
    "CheckResult",
    "CycleResult",
    "RunResult",
    "CorroborationResult",
    "SweepResult",
]


# ---------------------------------------------------------------------------------------
# cases
# ---------------------------------------------------------------------------------------
def load_case(path, overrides: Mapping[str, Any] | None = None, **dotted: Any) -> Case:
    """A validated case from a TOML file (or a :class:`Case`), with dotted keys replaced.

    ``aw.load_case(p, **{"simulator.friction": 0.05})`` and
    ``aw.load_case(p, overrides={"simulator.friction": 0.05})`` are the same; a key given
    both ways takes the keyword's value. A value of None removes the key (its default
    applies). Unknown keys and bad values raise :class:`InputError`.
    """
    from adaptive_wear.case import Case, with_overrides
    from adaptive_wear.case import load_case as _load

    case = path if isinstance(path, Case) else _load(path)
    merged = {**dict(overrides or {}), **dotted}
    return with_overrides(case, merged) if merged else case


def _as_case(case) -> Case:
    from adaptive_wear.case import Case

    if isinstance(case, Case):
        return case
    if isinstance(case, str | os.PathLike):
        return load_case(case)
    raise InputError(f"expected a case (aw.load_case) or a case file, got {type(case).__name__}")


# ---------------------------------------------------------------------------------------
# reading a job folder back
# ---------------------------------------------------------------------------------------
def _read_table(path: Path) -> pd.DataFrame:
    import pandas as pd

    if not path.is_file():
        return pd.DataFrame()
    return pd.read_csv(path)


def _rates_frame(rates: Mapping[str, Mapping[str, float]] | None) -> pd.DataFrame:
    """One row per law, the columns of the job's rates (``volume_mm3_per_Mc``, ...)."""
    import pandas as pd

    frame = pd.DataFrame.from_dict(dict(rates or {}), orient="index")
    frame.index.name = "law"
    return frame


def _stage_files(folder: Path) -> list[Path]:
    """The stage surfaces in stage order: from ``wear.pvd`` when written, else on disk."""
    pvd = folder / "wear.pvd"
    if pvd.is_file():
        from adaptive_wear.writers import read_pvd

        return [p for _, p in read_pvd(pvd)]
    return sorted(folder.glob("stage_[0-9][0-9][0-9].vtp"))


def _array_name(names: Iterable[str], base: str) -> str | None:
    """The array ``base`` under its present name: bare, or with a unit suffix."""
    names = list(names)
    for suffix in ("", "_mm", "_mm_per_Mc", "_MPa", "_mm2"):
        if base + suffix in names:
            return base + suffix
    return None


def _units_label(name: str) -> str:
    for suffix, unit in (("_mm_per_Mc", "mm/Mc"), ("_MPa", "MPa"), ("_mm", "mm")):
        if name.endswith(suffix):
            return f"{name.removesuffix(suffix).replace('_', ' ')} ({unit})"
    return name.replace("_", " ")


@dataclass(frozen=True)
class _JobResult:
    """What every job result has: its folder, its summary and the case it ran."""

    folder: Path
    summary: dict = field(repr=False)
    case: Case | None = field(default=None, repr=False)

    @property
    def report(self) -> Path:
        """``report.html`` of the job (issue 14): one self-contained page of the study."""
        return self.folder / "report.html"

    @property
    def rates(self) -> pd.DataFrame:
        """Wear rate of every law (index ``law``): ``volume_mm3_per_Mc``,
        ``mass_mg_per_Mc``, ``max_depth_mm_per_Mc`` (first cycle of the job)."""
        return _rates_frame(self.summary.get("wear_rates"))

    @property
    def stage_files(self) -> list[Path]:
        return _stage_files(self.folder)

    @property
    def n_stages(self) -> int:
        return len(self.stage_files)

    def stage(self, i: int) -> pv.PolyData:
        """Stage ``i`` (negative counts from the last) as written: the insert surface with
        its point fields (names with units, as in the file) and field data (``cycles``)."""
        import pyvista as pv

        files = self.stage_files
        if not files:
            raise FileNotFoundError(f"{self.folder}: no stage file")
        try:
            path = files[i]
        except IndexError:
            raise IndexError(f"stage {i} of {len(files)} (0..{len(files) - 1})") from None
        return pv.read(path)

    @property
    def mesh(self) -> pv.PolyData:
        """The last stage (the worn insert of a run, the unworn one of a cycle)."""
        return self.stage(-1)

    def _medial_sign(self) -> int:
        medial = self.case.get("geometry.medial") if self.case is not None else None
        return -1 if medial == "-x" else 1

    def plot_wear_map(self, *, stage: int = -1, field: str | None = None) -> Figure:
        """The articular surface seen from above, coloured by ``field`` (default: the wear
        depth of a run, the wear rate of the chosen law for a cycle); a matplotlib Figure."""
        from adaptive_wear.writers import read_vtp
        from adaptive_wear.writers.plots import plot_wear_map

        files = self.stage_files
        if not files:
            raise FileNotFoundError(f"{self.folder}: no stage file")
        mesh, point_data, field_data = read_vtp(files[stage])
        name = field if field is not None else self._default_map_field(point_data)
        if name not in point_data:
            raise KeyError(f"no point array {name!r} (arrays: {', '.join(point_data)})")
        mask_name = _array_name(point_data, "articular")
        articular = point_data[mask_name] > 0 if mask_name else point_data[name] != 0
        import numpy as np

        from adaptive_wear.writers.plots import scar_level_mm

        nodes = np.flatnonzero(articular)
        cycles = field_data.get("cycles", 0.0)
        values = np.asarray(point_data[name], float)[nodes]
        # a depth field gets the scar outline, as the run's wear_map.png
        scar = scar_level_mm(values) if name.startswith("wear_depth") else None
        return plot_wear_map(
            None,
            mesh=mesh,
            nodes=nodes,
            values=values,
            title=f"{self.summary.get('case', '')}: {_units_label(name).split(' (')[0]} "
            f"after {float(cycles) / 1e6:.3g} Mc",
            units_label=_units_label(name),
            medial_sign=self._medial_sign(),
            scar_level=scar,
        )

    def _stage_index(self, stage: int) -> int:
        """The stage number NNN of ``stage_files[stage]`` (its ``cycle_NNN.csv``)."""
        files = self.stage_files
        if not files:
            raise FileNotFoundError(f"{self.folder}: no stage file")
        try:
            name = files[stage].stem
        except IndexError:
            raise IndexError(f"stage {stage} of {len(files)} (0..{len(files) - 1})") from None
        return int(name.rsplit("_", 1)[1])

    def cycle_steps(self, stage: int = -1) -> pd.DataFrame:
        """Per-step table of the cycle simulated on stage ``stage`` (``cycle_NNN.csv``: pose,
        forces, condyle loads and contact centres; units in the column names)."""
        return _read_table(self.folder / f"cycle_{self._stage_index(stage):03d}.csv")

    def _when(self, stage: int) -> str:
        from adaptive_wear.writers import read_vtp

        cycles = float(read_vtp(self.stage_files[stage])[2].get("cycles", 0.0))
        return "unworn insert" if cycles <= 0 else f"after {cycles / 1e6:.3g} Mc"

    def plot_kinematics(self, *, stage: int = -1) -> Figure:
        """Flexion, AP, IE, SI, VV and ML of the cycle on stage ``stage`` against % cycle."""
        from adaptive_wear.writers.cycle_plots import plot_kinematics

        title = f"{self.summary.get('case', '')}: kinematics ({self._when(stage)})"
        return plot_kinematics(None, steps=self.cycle_steps(stage), title=title)

    def plot_forces(self, *, stage: int = -1) -> Figure:
        """Axial force, AP force, IE torque and the medial/lateral split against % cycle."""
        from adaptive_wear.writers.cycle_plots import plot_forces

        title = f"{self.summary.get('case', '')}: loads ({self._when(stage)})"
        return plot_forces(None, steps=self.cycle_steps(stage), title=title)

    def plot_contact_paths(self, *, stage: int = -1) -> Figure:
        """Each condyle's centre of pressure over the cycle on the insert outline."""
        from adaptive_wear.writers import read_vtp
        from adaptive_wear.writers.cycle_plots import plot_contact_paths

        steps = self.cycle_steps(stage)
        mesh = read_vtp(self.stage_files[stage])[0]
        return plot_contact_paths(
            None,
            steps=steps,
            mesh=mesh,
            medial_sign=self._medial_sign(),
            title=f"{self.summary.get('case', '')}: contact-centre paths ({self._when(stage)})",
        )

    def _default_map_field(self, point_data) -> str:
        law = self.summary.get("law")
        name = _array_name(point_data, f"wear_rate_{law}") or _array_name(point_data, "wear_rate")
        if name is None:
            raise KeyError(f"no wear-rate array (arrays: {', '.join(point_data)})")
        return name


@dataclass(frozen=True)
class CheckResult:
    """A validated case and its geometry: ``summary`` is the report of ``check --json``
    (geometry, orientation, flexion axis, seating, warnings)."""

    case: Case = field(repr=False)
    geometry: Any = field(repr=False)
    summary: dict = field(repr=False)

    @property
    def warnings(self) -> list[str]:
        return list(self.summary.get("warnings", []))

    @property
    def mesh(self) -> pv.PolyData:
        """The insert surface with ``articular`` (1 on the articular nodes, dimensionless)."""
        import numpy as np
        import pyvista as pv

        m = self.geometry.insert.mesh
        poly = pv.PolyData.from_regular_faces(np.array(m.vertices), np.array(m.faces))
        mask = np.zeros(m.n_vertices, dtype=np.uint8)
        mask[self.geometry.articular_nodes] = 1
        poly.point_data["articular"] = mask
        return poly


@dataclass(frozen=True)
class CycleResult(_JobResult):
    """One gait cycle (``aw.cycle``): ``.rates``, ``.steps`` (cycle_000.csv), ``.stage(0)``."""

    @property
    def steps(self) -> pd.DataFrame:
        """Per-step table of the cycle (``cycle_000.csv``: pose, forces, contact)."""
        return _read_table(self.folder / "cycle_000.csv")

    @property
    def plausibility(self) -> dict:
        return dict(self.summary.get("plausibility") or {})


@dataclass(frozen=True)
class RunResult(_JobResult):
    """A long-term run (``aw.run``): ``.history``, ``.comparison``, ``.stage(i)``, ``.mesh``."""

    @property
    def history(self) -> pd.DataFrame:
        """One row per stage (``history.csv``): cycles, volume_loss_mm3, mass_loss_mg,
        max_wear_depth_mm, ..."""
        return _read_table(self.folder / "history.csv")

    @property
    def comparison(self) -> pd.DataFrame:
        """Predicted against measured volume (``comparison.csv``); empty when the case has
        no ``[experiment]`` data within the run's cycles."""
        return _read_table(self.folder / "comparison.csv")

    @property
    def complete(self) -> bool:
        return bool(self.summary.get("complete"))

    @property
    def totals(self) -> dict:
        return dict(self.summary.get("totals") or {})

    def _default_map_field(self, point_data) -> str:
        name = _array_name(point_data, "wear_depth")
        return name if name is not None else super()._default_map_field(point_data)

    def plot_wear_curves(self) -> Figure:
        """Max linear wear (mm) and wear volume (mm^3) against cycles (a matplotlib Figure)."""
        from adaptive_wear.writers.cycle_plots import plot_wear_curves

        h = self.history
        name = self.summary.get("case", "")
        return plot_wear_curves(
            None,
            cycles_Mc=h["cycles"].to_numpy() / 1e6,
            max_depth_mm=h["max_wear_depth_mm"].to_numpy(),
            volume_mm3=h["volume_loss_mm3"].to_numpy(),
            label=f"{name} ({self.summary.get('law', '')})",
            title=f"{name}: linear wear and volume against cycles",
        )

    def plot_history(self) -> Figure:
        """Wear volume against cycles with the measured points (a matplotlib Figure)."""
        from adaptive_wear.run import measured_curve
        from adaptive_wear.writers.plots import plot_history

        h = self.history
        density = None
        measured = None
        if self.case is not None:
            density = self.case.section("wear")["density_mg_per_mm3"]
            m = measured_curve(self.case, density)
            if m is not None:
                label = self.case.section("experiment").get("source") or "measured"
                measured = {**m, "label": label}
        return plot_history(
            None,
            cycles_Mc=h["cycles"].to_numpy() / 1e6,
            volume_mm3=h["volume_loss_mm3"].to_numpy(),
            label=f"{self.summary.get('case', '')} ({self.summary.get('law', '')})",
            measured=measured,
            density=density,
        )


@dataclass(frozen=True)
class CorroborationResult:
    """A corroboration study (``aw.corroborate``).

    laws : one row per law (``laws.csv``: fitted constant, R^2, ...)
    cases : one row per case and law (``corroboration.csv``)
    rates : predicted mm^3/Mc, one row per case, one column per law
    influence : one row per fitted case and law (``influence.csv``): the fit without it
    holdout : one row per held-out case and law (``holdout.csv``; empty without ``holdout``)
    study : the :class:`adaptive_wear.corroborate.Study` that wrote the folder (None for a
        result built from a folder alone)
    """

    folder: Path
    summary: dict = field(repr=False)
    study: Any = field(default=None, repr=False, compare=False)

    @property
    def report(self) -> Path:
        """``report.html`` of the job (issue 14): one self-contained page of the study."""
        return self.folder / "report.html"

    @property
    def laws(self) -> pd.DataFrame:
        return _read_table(self.folder / "laws.csv")

    @property
    def cases(self) -> pd.DataFrame:
        return _read_table(self.folder / "corroboration.csv")

    @property
    def influence(self) -> pd.DataFrame:
        """Each fitted case left out in turn (``influence.csv``): ``variance_share``,
        ``constant_change_pct``, ``r2_change``, ``loo_r2_change`` per material and law."""
        return _read_table(self.folder / "influence.csv")

    @property
    def holdout(self) -> pd.DataFrame:
        """Held-out cases predicted by the constant fitted on the rest (``holdout.csv``:
        predicted and measured mm^3/Mc, the 95 % prediction interval, the ratio); no rows
        when the study held nothing out."""
        import pandas as pd

        from adaptive_wear.corroborate import HOLDOUT_COLUMNS

        # the summary says whether this study held cases out: a holdout.csv of an earlier
        # study in the same folder is not this study's
        if not self.summary.get("holdout_cases"):
            return pd.DataFrame(columns=list(HOLDOUT_COLUMNS))
        return _read_table(self.folder / "holdout.csv")

    @property
    def rates(self) -> pd.DataFrame:
        import pandas as pd

        rows = {c["case"]: c.get("predicted_mm3_per_Mc") or {} for c in self.summary["cases"]}
        frame = pd.DataFrame.from_dict(rows, orient="index")
        frame.index.name = "case"
        return frame.add_suffix("_mm3_per_Mc")


@dataclass(frozen=True)
class SweepResult:
    """A sweep (``aw.sweep``): ``samples`` (sweep.csv), ``statistics`` (summary.csv),
    ``sensitivity`` (sensitivity.csv, Spearman rank correlations); ``rates`` the
    ``<law>_mm3_per_Mc`` columns of the samples."""

    folder: Path
    summary: dict = field(repr=False)

    @property
    def report(self) -> Path:
        """``report.html`` of the job (issue 14): one self-contained page of the study."""
        return self.folder / "report.html"

    @property
    def samples(self) -> pd.DataFrame:
        return _read_table(self.folder / "sweep.csv")

    @property
    def statistics(self) -> pd.DataFrame:
        return _read_table(self.folder / "summary.csv")

    @property
    def sensitivity(self) -> pd.DataFrame:
        return _read_table(self.folder / "sensitivity.csv")

    @property
    def rates(self) -> pd.DataFrame:
        s = self.samples
        return s[["sample", *[c for c in s.columns if c.endswith("_mm3_per_Mc")]]]

    def _law(self, law: str | None) -> str:
        law = law if law is not None else self.summary.get("law")
        if f"{law}_mm3_per_Mc" not in self.samples.columns:
            raise KeyError(f"no {law!r} rates in {self.folder / 'sweep.csv'}")
        return law

    def plot_histogram(self, *, law: str | None = None) -> Figure:
        """Distribution of the law's wear rate over the successful samples (integer counts)."""
        from adaptive_wear.sweep import RATE_UNITS
        from adaptive_wear.writers.plots import plot_histogram

        law = self._law(law)
        s = self.samples
        ok = s[s["status"] == "ok"] if "status" in s.columns else s
        return plot_histogram(
            None,
            values=ok[f"{law}_mm3_per_Mc"].to_numpy(float),
            label=f"{law} wear rate ({RATE_UNITS})",
            title=f"{self.summary.get('case', '')}: {law} wear rate",
        )

    def plot_tornado(self, *, law: str | None = None) -> Figure:
        """Spearman rank correlation of each varied input with the law's wear rate."""
        from adaptive_wear.writers.plots import plot_tornado

        law = self._law(law)
        sens = self.sensitivity
        return plot_tornado(
            None,
            names=sens["input"].astype(str).tolist(),
            correlations=sens[law].to_numpy(float),
            title=f"{self.summary.get('case', '')}: inputs vs {law} wear rate (Spearman)",
        )


# ---------------------------------------------------------------------------------------
# the jobs
# ---------------------------------------------------------------------------------------
def check(case) -> CheckResult:
    """Validate a case, its profile and its geometry (``adaptive-wear check``)."""
    from adaptive_wear.geometry import build_geometry, geometry_report
    from adaptive_wear.profiles import get_profile

    case = _as_case(case)
    sim = case.section("simulator")
    try:
        get_profile(sim["profile"], sim["control"])
    except InputError as e:
        if e.file is None:
            raise InputError(e.message, file=case.path, key=e.key or "simulator.profile") from None
        raise
    geometry = build_geometry(case)
    summary = {"case": case.name, "case_file": str(case.path), **geometry_report(geometry)}
    return CheckResult(case=case, geometry=geometry, summary=summary)


def cycle(case, *, out=None, force: bool = False) -> CycleResult:
    """One gait cycle (``adaptive-wear cycle``); ``out`` defaults as on the command line."""
    from adaptive_wear.run import run_cycle_job

    case = _as_case(case)
    summary = run_cycle_job(case, out=out, force=force)
    return CycleResult(folder=Path(summary["output_folder"]), summary=summary, case=case)


def run(
    case,
    *,
    out=None,
    cycles: float | None = None,
    block: float | None = None,
    law: str | None = None,
    resume: bool = False,
    force: bool = False,
    raise_on_failure: bool = True,
) -> RunResult:
    """The adaptive long-term run (``adaptive-wear run``).

    cycles, block : total cycles and cycles per block (default: the case's ``adaptive``)
    law : the wear law (default: the case's ``wear.law``)
    resume : continue from the folder's checkpoint
    raise_on_failure : a run the solver stopped raises ConvergenceError (``.result`` holds
        the completed stages); False returns the result with ``complete`` False
    """
    from adaptive_wear.run import run_job

    case = _as_case(case)
    if law is not None:
        case = load_case(case, **{"wear.law": law})
    summary = run_job(case, out=out, cycles=cycles, block=block, resume=resume, force=force)
    result = RunResult(folder=Path(summary["output_folder"]), summary=summary, case=case)
    failure = summary.get("failure")
    if failure and raise_on_failure:
        error = ConvergenceError(
            summary.get("stop_reason") or failure.get("message") or "solver failure",
            step=failure.get("step"),
            residual=failure.get("residual"),
            nodes_in_contact=failure.get("nodes_in_contact"),
        )
        error.result = result
        raise error
    return result


def _case_file(case, folder: Path) -> Path:
    """A file for a corroboration worker: the case's own file when it is the case as read,
    else the case as given (with its overrides) written to ``folder/inputs``."""
    from adaptive_wear.case import Case
    from adaptive_wear.case import load_case as _load

    if not isinstance(case, Case):
        return Path(case)
    from adaptive_wear.outdir import case_toml

    if _load(case.path).data == case.data:
        return case.path
    (folder / "inputs").mkdir(parents=True, exist_ok=True)
    path = folder / "inputs" / f"{case.name}.toml"
    path.write_text(case_toml(case.data, name=case.name), encoding="utf-8")
    return path


def corroborate(
    cases,
    *,
    out=None,
    laws: Iterable[str] | None = None,
    workers: int | None = None,
    long_term: bool = False,
    holdout: Iterable[str] = (),
    force: bool = False,
    progress: bool = False,
    case_meshes: bool = False,
) -> CorroborationResult:
    """Predictive power of every law over many cases (``adaptive-wear corroborate``).

    cases : case files, folders of case files, or cases (a case with overrides is written
        to ``<out>/inputs/<name>.toml`` for the workers)
    laws : the laws to fit (default: every law); workers : local processes (default: the
        CPUs); long_term : one adaptive run per case and law instead of one cycle
    holdout : case names (or file stems) left out of every fit and predicted by the
        constant fitted on the rest (``.holdout``); an unknown name, or every case, raises
        InputError before anything runs
    progress : one line per finished case on stderr (as the command line prints)
    case_meshes : also write each case's ``stage_000.vtp`` and ``.vtu`` under
        ``cases/<name>/`` (one-cycle mode; not written by default since issue 15)
    """
    from adaptive_wear.case import Case
    from adaptive_wear.corroborate import DEFAULT_OUT, run_study
    from adaptive_wear.outdir import job_folder

    folder = Path(out) if out is not None else Path(DEFAULT_OUT)
    if isinstance(cases, Case | str | os.PathLike):
        cases = [cases]
    if workers is not None and int(workers) < 1:
        raise InputError(f"corroborate: workers must be >= 1, got {workers}", key="workers")
    with job_folder(folder, job="corroborate", force=force, clean=False):
        paths = [_case_file(c, folder) for c in cases]
        study = run_study(
            paths,
            out=folder,
            laws=list(laws) if laws is not None else None,
            workers=workers,
            long_term=long_term,
            progress=progress,
            holdout=[holdout] if isinstance(holdout, str) else list(holdout or ()),
            case_meshes=bool(case_meshes),
        )
    summary = json.loads((study.out / "corroboration.json").read_text(encoding="utf-8"))
    return CorroborationResult(folder=Path(study.out), summary=summary, study=study)


def _dist_text(value) -> str:
    """A ``--vary`` expression: text as given, levels from a list, a number as one level."""
    if isinstance(value, str):
        return value
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_number_text(v) for v in value) + "]"
    return _number_text(value)


def _number_text(v) -> str:
    # integers stay integers (integer case keys such as simulator.steps_per_cycle)
    return str(int(v)) if isinstance(v, int) and not isinstance(v, bool) else repr(float(v))


def sweep(
    case,
    *,
    out=None,
    vary: Mapping[str, str] | Iterable[tuple[str, str]] = (),
    samples: int | None = None,
    seed: int | None = None,
    mode: str | None = None,
    workers: int | None = None,
    scheduler=None,
    law: str | None = None,
    resume: bool = False,
    retry_failed: bool = False,
    force: bool = False,
) -> SweepResult:
    """A probabilistic / design-of-experiment study of one case (``adaptive-wear sweep``).

    vary : ``{"simulator.friction": "uniform(0.02,0.06)"}`` (adds to the case's
        ``sweep.vary``; a list of numbers is a list of levels, ``[0.8, 1.2]``); samples,
        seed, mode : default the case's ``[sweep]``
    workers : local processes (1 runs in this process); scheduler : a Dask address
    law : the law of the histogram and tornado plot (default: the case's ``wear.law``)
    """
    from adaptive_wear.case import WEAR_LAWS
    from adaptive_wear.outdir import job_folder
    from adaptive_wear.sweep import build_plan, check_scheduler_address, default_out, run_sweep

    case = _as_case(case)
    if retry_failed and not resume:
        raise InputError("retry_failed needs resume", key="retry_failed")
    if isinstance(scheduler, str):
        check_scheduler_address(scheduler)
    if law is not None and law not in WEAR_LAWS:
        raise InputError(f"unknown law {law!r} (allowed: {', '.join(WEAR_LAWS)})", key="law")
    pairs = [(k, _dist_text(v)) for k, v in (vary.items() if isinstance(vary, Mapping) else vary)]
    plan = build_plan(case, vary=pairs, samples=samples, seed=seed, mode=mode)
    folder = Path(out) if out is not None else default_out(case)
    with job_folder(folder, job="sweep", case=case, resume=resume, force=force, clean=False):
        summary = run_sweep(
            plan,
            folder,
            workers=workers,
            scheduler=scheduler,
            resume=resume,
            retry_failed=retry_failed,
            law=law,
        )
    return SweepResult(folder=folder, summary=summary)

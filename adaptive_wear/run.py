"""Drivers of the two main jobs: one cycle (``cycle``) and the adaptive run (``run``).

Every file goes through the atomic writers, and every job opens its folder through
:func:`adaptive_wear.outdir.job_folder` (lock, manifest of the files it wrote, refusal of
another job's folder, ``case.toml`` and ``versions.json``).

The run keeps a checkpoint after each complete stage: one file, ``checkpoint.npz``, holding
the stage's arrays *and* its state (stage index, cycles, history rows, the run's identity)
as a JSON string, written by one atomic rename, so a kill at any moment leaves either the
old or the new checkpoint, never a newer mesh with an older stage index. An interrupted run
resumes from the last complete stage and ends with the same ``history.csv`` and stage files
as an uninterrupted one.

Resume identity (:func:`run_identity`): every case value that changes the wear history,
compared exactly (no rounding), plus the SHA-256 of the *contents* of every file the case
names (meshes, ``articular_nodes``, profile CSV), plus the effective block size or
schedule. A difference is refused naming each differing key. The total number of cycles
is not part of it: ``--resume --cycles 10e6`` carries a finished 5 Mc run on to 10 Mc.
Not part of it either: ``[output]``, ``[experiment]``, ``[sweep]`` and the description
(they change no stage); ``comparison.csv`` and the plots are redrawn when the run ends.

A solver failure (``ConvergenceError``) during a stage stops the run cleanly: the
completed stages and the checkpoint stay, ``summary.json`` has ``complete = false`` and a
``stop_reason`` naming the stage, the step and the residual (``failure`` holds them as
numbers), and the command exits 1. The failure is not stored in the checkpoint: ``--resume``
tries the failed stage again (after a solver or case change).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adaptive_wear.creep import creep_law, cycle_mean_pressure_MPa
from adaptive_wear.cycle import CycleModel, CycleOutcome
from adaptive_wear.errors import ConvergenceError, InputError
from adaptive_wear.fields import stage_field_data, stage_point_data
from adaptive_wear.geometry import build_geometry
from adaptive_wear.outdir import check_folder, job_folder, software_versions
from adaptive_wear.stage import Stage, advance, choose_block, initial_stage, volume_check
from adaptive_wear.writers import (
    write_csv,
    write_json_atomic,
    write_vtp,
    write_vtu,
)
from adaptive_wear.writers.atomic import atomic_path
from meshing.surface import TriMesh

__all__ = [
    "run_cycle_job",
    "run_job",
    "run_identity",
    "output_dir",
    "cycle_output_dir",
    "software_versions",
]

#: 3: creep depth, creep volume and the cycle-mean pressure that drives the next block's creep
CHECKPOINT_VERSION = 3
CHECKPOINT_NAME = "checkpoint.npz"
#: case keys that change no stage of a run (left out of the resume identity)
_NOT_IDENTITY = ("output", "experiment", "sweep", "case.description", "case.references")
#: set from the effective settings (command line or case), not from the case data
_FROM_SETTINGS = ("adaptive.cycles", "adaptive.block", "adaptive.blocks")


def _given_out(out) -> Path:
    # Path("") is "." (the current folder): an empty name is a mistake, not a folder
    if not os.fspath(out).strip():
        raise InputError("the output folder is empty (give a folder name)", key="--out")
    return Path(out)


def output_dir(case, out) -> Path:
    """Folder of ``run``: ``out``, else ``output.directory`` of the case, else
    ``outputs/<case name>``."""
    if out is not None:
        return _given_out(out)
    configured = case.section("output").get("directory")
    if configured:
        return Path(configured)
    return Path("outputs") / case.name


def cycle_output_dir(case, out) -> Path:
    """Folder of ``cycle``: ``out``, else ``cycle/`` inside the run's default folder (so a
    cycle never mixes its stage_000.vtp and summary.json into a run's results)."""
    if out is not None:
        return _given_out(out)
    return output_dir(case, None) / "cycle"


def _out_key(case, out) -> tuple[str, Path | None]:
    """What an error about the output folder names: ``--out`` or the case key."""
    if out is None and case.section("output").get("directory"):
        return "output.directory", case.path
    return "--out", None


def _print_notes(jf) -> None:
    for note in jf.notes:
        print(f"note: {jf.path}: {note}", file=sys.stderr)


# ---------------------------------------------------------------------------------------
# rows of the per-stage tables
# ---------------------------------------------------------------------------------------
def kinematic_ranges(outcome: CycleOutcome) -> dict[str, float]:
    pose = outcome.result.pose
    names = ("flexion_deg", "vv_deg", "ie_deg", "ml_mm", "ap_mm", "si_mm")
    row = {}
    for j, name in enumerate(names):
        base, unit = name.rsplit("_", 1)
        row[f"{base}_min_{unit}"] = float(pose[:, j].min())
        row[f"{base}_max_{unit}"] = float(pose[:, j].max())
    return row


def history_row(stage: Stage, outcome: CycleOutcome, initial_volume: float, density: float):
    """One row of history.csv.

    Volumes: the solid (manifold3d) lost ``geometric_volume_mm3`` = what a geometric (CMM)
    measurement sees; ``creep_volume_mm3`` is the creep part of it (sum of creep depth
    increments x area), ``wear_volume_mm3`` = geometric - creep is what a gravimetric
    measurement sees. ``volume_loss_mm3`` (= wear_volume_mm3) and ``mass_loss_mg``
    (wear volume x density: creep moves material, it loses no mass) keep their meaning.
    """
    solid, summed, rel = volume_check(stage, initial_volume)
    creep = float(stage.creep_volume_mm3)
    wear = solid - creep
    res = outcome.result
    area = res.medial_area_mm2 + res.lateral_area_mm2
    row = {
        "stage": stage.index,
        "cycles": stage.cycles,
        "volume_loss_mm3": wear,
        "mass_loss_mg": wear * density,
        "wear_volume_mm3": wear,
        "creep_volume_mm3": creep,
        "geometric_volume_mm3": solid,
        "wear_rate_mm3_per_Mc": outcome.rate_mm3_per_Mc,
        "max_wear_depth_mm": float(stage.wear_depth_mm.max()),
        "max_creep_depth_mm": float(stage.creep_depth.max(initial=0.0)),
        "peak_pressure_MPa": float(res.peak_pressure_MPa.max()),
        "contact_area_mm2": float(area.max()),
        "volume_check_rel_error": rel,
        "volume_loss_from_depth_mm3": summed,
        # over the nodes in contact during the cycle: the rim is thin but never loaded
        "min_thickness_mm": float(
            stage.thickness_mm[outcome.integrals.contact_fraction > 0].min(initial=np.inf)
        ),
        "min_quality": stage.min_quality,
        "remeshed": int(stage.remeshed),
    }
    row.update(kinematic_ranges(outcome))
    return row


def rates_table(rates: dict) -> str:
    lines = [f"{'law':<14}{'mm^3/Mc':>12}{'mg/Mc':>12}{'max mm/Mc':>12}"]
    for name, r in rates.items():
        lines.append(
            f"{name:<14}{r['volume_mm3_per_Mc']:>12.4g}{r['mass_mg_per_Mc']:>12.4g}"
            f"{r['max_depth_mm_per_Mc']:>12.4g}"
        )
    return "\n".join(lines)


def write_stage_files(
    out: Path, stage: Stage, outcome: CycleOutcome, model: CycleModel, *, meshes: bool = True
):
    """The stage's VTP and VTU (``meshes``) and its cycle CSV."""
    writers = ((write_vtp, "vtp"), (write_vtu, "vtu")) if meshes else ()  # .vtu: for meshio
    if meshes:
        point_data = stage_point_data(stage, outcome, model)
        field_data = stage_field_data(stage, model)
    for write, suffix in writers:
        write(
            out / f"stage_{stage.index:03d}.{suffix}",
            mesh=stage.mesh,
            point_data=point_data,
            field_data=field_data,
        )
    from adaptive_wear.contact_paths import contact_centre_columns  # issue 14: contact paths

    centres = contact_centre_columns(
        outcome,
        stage.mesh,
        medial_sign=model.setup.medial_sign,
        compartment_x_mm=float(model.origin_T[0]),
    )
    write_csv(out / f"cycle_{stage.index:03d}.csv", {**outcome.result.step_table(), **centres})


def cycle_summary(outcome: CycleOutcome) -> dict:
    res = outcome.result
    area = res.medial_area_mm2 + res.lateral_area_mm2
    medial = res.medial_force_N.sum()
    total = medial + res.lateral_force_N.sum()
    return {
        "peak_pressure_MPa": float(res.peak_pressure_MPa.max()),
        "max_contact_area_mm2": float(area.max()),
        "medial_load_share": float(medial / total) if total > 0 else None,
        "max_equilibrium_residual": float(res.residual.max()),
        "mean_iterations": float(res.iterations.mean()),
        "kinematics": kinematic_ranges(outcome),
        "mean_contact_pressure_MPa": _mean_pressure(outcome),
    }


def _mean_pressure(outcome: CycleOutcome) -> float:
    """Cycle-averaged contact pressure: total normal load over total contact area."""
    p = outcome.result.pressure_MPa
    a = outcome.node_areas_mm2
    area = ((p > 0) * a).sum()
    return float((p * a).sum() / area) if area > 0 else 0.0


def _summary_header(case, job: str, model: CycleModel, stage: Stage) -> dict:
    """What every summary.json starts with: the case, the job, the law, the software."""
    return {
        "case": case.name,
        "case_file": str(case.path),
        "description": case.section("case").get("description", ""),
        "job": job,
        "law": model.law.name,
        "software": software_versions(),
        "nodes": {"insert": stage.mesh.n_vertices, "articular": int(len(stage.nodes))},
    }


# ---------------------------------------------------------------------------------------
# cycle
# ---------------------------------------------------------------------------------------
def run_cycle_job(
    case, *, out=None, force: bool = False, prebuilt=None, stage_meshes: bool = True
) -> dict:
    """One cycle: writes stage_000.vtp, cycle_000.csv, summary.json (plus case.toml,
    versions.json, manifest.json) into ``cycle_output_dir(case, out)``; returns the summary.

    force : accept a folder holding another job's results (they are deleted first).
    prebuilt : (geometry, initial stage, femoral field) already built for this case's
        geometry and flexion range (``sweep.shared_parts``: corroborate reuses them)
    stage_meshes : write stage_000.vtp and stage_000.vtu (corroborate leaves them out
        unless asked: a third of a case's time besides the cycle, issue 15)
    """
    t0 = time.perf_counter()
    folder = cycle_output_dir(case, out)
    key, file = _out_key(case, out)
    check_folder(folder, job="cycle", case=case, force=force, key=key, file=file)
    if prebuilt is not None:
        geometry, stage, fld = prebuilt
        model = CycleModel(case, geometry, field=fld)
    else:
        geometry = build_geometry(case)
        model = CycleModel(case, geometry)
        stage = initial_stage(
            geometry.insert.mesh,
            geometry.articular_nodes,
            geometry.thickness_mm,
            report=geometry.insert_report,
        )
    with job_folder(folder, job="cycle", case=case, force=force, key=key, file=file) as jf:
        _print_notes(jf)
        names = _stage_names(0) if stage_meshes else ["cycle_000.csv"]
        jf.expect([*names, "summary.json"])
        outcome = model.run(stage.mesh, stage.nodes, stage.thickness_mm)
        write_stage_files(folder, stage, outcome, model, meshes=stage_meshes)
        if case.section("output")["plots"]:  # issue 14: kinematics, forces, contact paths
            from adaptive_wear.writers.cycle_plots import write_cycle_plots

            write_cycle_plots(
                folder, stage=stage, case_name=case.name, medial_sign=geometry.medial_sign
            )
        summary = {
            **_summary_header(case, "cycle", model, stage),
            "output_folder": str(folder),
            "wear_rates": outcome.rates,
            "cycle": cycle_summary(outcome),
            "runtime_s": time.perf_counter() - t0,
        }
        from adaptive_wear.plausibility import cycle_plausibility  # issue 11

        summary["plausibility"] = cycle_plausibility(
            outcome, geometry=geometry, control=case.get("simulator.control")
        )
        from adaptive_wear.writers.report import write_report  # issue 14: report.html

        write_report(folder, job="cycle", summary=summary, case=case, geometry=geometry)
        write_json_atomic(folder / "summary.json", summary)
    return summary


# ---------------------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------------------
@dataclass
class RunSettings:
    total_cycles: float
    block: float
    schedule: list[float] | None
    max_depth_increment_mm: float | None
    min_thickness_mm: float
    move_direction: str
    min_quality: float

    @classmethod
    def from_case(cls, case, *, cycles=None, block=None) -> RunSettings:
        a = case.section("adaptive")
        schedule = a.get("blocks")
        if block is not None:
            schedule = None
        if cycles is not None or block is not None:
            # the case's own schedule was checked with the case; options change it
            from adaptive_wear.case import check_schedule

            check_schedule(
                cycles=float(cycles if cycles is not None else a["cycles"]),
                block=float(block if block is not None else a.get("block", 0.5e6)),
                schedule=schedule,
                key="--block" if block is not None else "--cycles",
            )
        return cls(
            total_cycles=float(cycles if cycles is not None else a["cycles"]),
            block=float(block if block is not None else a.get("block", 0.5e6)),
            schedule=list(schedule) if schedule else None,
            max_depth_increment_mm=a.get("max_depth_increment_mm"),
            min_thickness_mm=a["min_thickness_mm"],
            move_direction=a["move_direction"],
            min_quality=a["min_quality"],
        )


# ---------------------------------------------------------------------------------------
# resume identity
# ---------------------------------------------------------------------------------------
def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        dotted = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and k != "axes":
            yield from _flatten(v, dotted)
        else:
            yield dotted, v


def _plain(v):
    """JSON-plain form of a case value, exactly (floats keep every digit)."""
    if isinstance(v, Path):
        if v.is_file():
            return {"path": str(v), "sha256": _file_sha256(v)}
        return {"path": str(v), "sha256": None}
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, str):
        return v.item()
    return v


def run_identity(case, settings: RunSettings) -> dict:
    """Dotted key -> exact value of everything that shapes the run's stages.

    File values become ``{"path", "sha256"}`` of their contents; the block (or schedule)
    is the effective one; the total number of cycles is left out (a run can be extended).
    """
    out = {}
    for dotted, value in _flatten(case.data):
        if dotted in _FROM_SETTINGS or any(
            dotted == k or dotted.startswith(k + ".") for k in _NOT_IDENTITY
        ):
            continue
        out[dotted] = _plain(value)
    if settings.schedule:
        out["adaptive.blocks"] = [float(b) for b in settings.schedule]
    else:
        out["adaptive.block"] = float(settings.block)
    # through JSON once so that a fresh identity compares like one read from a checkpoint
    return json.loads(json.dumps(out))


def _comparable(v):
    if isinstance(v, dict) and "sha256" in v:
        return ("file", v["sha256"])
    return v


def _fmt(v) -> str:
    if v is _MISSING:
        return "absent"
    if isinstance(v, float):
        return repr(v)
    return json.dumps(v)


_MISSING = object()


def identity_changes(old: dict, new: dict) -> list[tuple[str, str]]:
    """(key, what changed) for every key whose value differs between two identities."""
    changes = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, _MISSING), new.get(key, _MISSING)
        if _comparable(a) == _comparable(b):
            continue
        if isinstance(a, dict) and "sha256" in a and isinstance(b, dict) and "sha256" in b:
            what = f"the contents of {b['path']} changed since the checkpoint"
            if a["path"] != b["path"]:
                what = f"{b['path']} differs from {a['path']} of the checkpoint"
        else:
            if isinstance(a, dict) and "sha256" in a:
                a = a["path"]
            if isinstance(b, dict) and "sha256" in b:
                b = b["path"]
            what = f"{_fmt(a)} in the checkpoint, {_fmt(b)} now"
            if key == "adaptive.block" and a is not _MISSING:
                what += f" (give --block {a!r} to continue that run)"
            elif key in ("adaptive.block", "adaptive.blocks"):
                what += " (the block schedule differs)"
        changes.append((key, what))
    return changes


# ---------------------------------------------------------------------------------------
# checkpoint: one atomic file
# ---------------------------------------------------------------------------------------
def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} in the checkpoint state")


def _save_checkpoint(
    folder: Path, stage: Stage, depth_per_cycle, rows, meta: dict, creep_pressure=None
):
    """The stage's arrays and the run's state in one .npz, moved into place by one rename.

    creep_pressure : (k,) cycle-mean pressure of the stage's cycle, MPa (drives the creep of
        the next block; zeros when not given)
    """
    if creep_pressure is None:
        creep_pressure = np.zeros(len(stage.nodes))
    state = dict(meta)
    state.update(
        {
            "version": CHECKPOINT_VERSION,
            "index": stage.index,
            "cycles": stage.cycles,
            "volume_mm3": stage.volume_mm3,
            "volume_from_depth_mm3": stage.volume_from_depth_mm3,
            "creep_volume_mm3": stage.creep_volume_mm3,
            "remeshed": stage.remeshed,
            "min_quality": stage.min_quality,
            "rows": rows,
        }
    )
    # Python's JSON keeps every float digit (repr) and writes inf/nan, so the rows read
    # back are the rows written
    text = json.dumps(state, default=_json_default, allow_nan=True)
    with atomic_path(folder / CHECKPOINT_NAME) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                state=np.array(text),
                vertices=stage.mesh.vertices,
                faces=stage.mesh.faces,
                nodes=stage.nodes,
                wear_depth=stage.wear_depth_mm,
                thickness=stage.thickness_mm,
                depth_per_cycle=depth_per_cycle,
                creep_depth=stage.creep_depth,
                creep_pressure=np.asarray(creep_pressure, float),
                # a remeshed stage's per-face reference (stage.Stage.OPTIONAL_ARRAYS)
                **stage.optional_arrays(),
            )


def _read_checkpoint(folder: Path, *, arrays: bool):
    """(state, arrays or None) of the folder's checkpoint, or None when there is none."""
    path = folder / CHECKPOINT_NAME
    if not path.exists():
        if (folder / "checkpoint.json").exists():
            raise InputError(
                "this checkpoint was written by an older version (checkpoint.npz plus "
                "checkpoint.json) and cannot be resumed safely; run without --resume",
                file=folder / "checkpoint.json",
            )
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            state = json.loads(str(z["state"]))
            data = {k: z[k] for k in z.files if k != "state"} if arrays else None
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"unreadable checkpoint ({e}); run without --resume", file=path) from None
    if state.get("version") != CHECKPOINT_VERSION:
        raise InputError(
            f"checkpoint format {state.get('version')} is not {CHECKPOINT_VERSION}; "
            "run without --resume",
            file=path,
        )
    if int(state["index"]) != len(state["rows"]) - 1:
        raise InputError("checkpoint is inconsistent (stage count)", file=path)
    return state, data


def _check_resumable(folder: Path, state: dict, identity: dict, settings: RunSettings):
    """InputError naming every setting that differs from the checkpoint's run."""
    path = folder / CHECKPOINT_NAME
    changes = identity_changes(state["identity"], identity)
    if changes:
        raise InputError(
            "cannot resume: the case or settings differ from the run of this checkpoint: "
            + "; ".join(f"{k}: {w}" for k, w in changes)
            + ". Run without --resume to start again, or use another --out",
            file=path,
            key=changes[0][0],
        )
    if float(state["cycles"]) > settings.total_cycles * (1 + 1e-12):
        raise InputError(
            f"cannot resume: the checkpoint is already at {state['cycles']:.10g} cycles, "
            f"beyond the {settings.total_cycles:.10g} cycles asked",
            file=path,
            key="adaptive.cycles",
        )


def _stage_from_checkpoint(state: dict, arrays: dict) -> Stage:
    return Stage(
        index=int(state["index"]),
        cycles=float(state["cycles"]),
        mesh=TriMesh(arrays["vertices"], arrays["faces"]),
        nodes=arrays["nodes"],
        wear_depth_mm=arrays["wear_depth"],
        thickness_mm=arrays["thickness"],
        volume_mm3=float(state["volume_mm3"]),
        volume_from_depth_mm3=float(state["volume_from_depth_mm3"]),
        remeshed=bool(state["remeshed"]),
        min_quality=float(state["min_quality"]),
        creep_depth_mm=arrays["creep_depth"],
        creep_volume_mm3=float(state["creep_volume_mm3"]),
        **{k: arrays[k] for k in Stage.OPTIONAL_ARRAYS if k in arrays},
    )


def _progress(total: float, initial: float):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(
        total=total / 1e6,
        initial=initial / 1e6,
        unit="Mc",
        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} Mc [{elapsed}<{remaining}]",
        file=sys.stderr,
    )


def _failure(e: ConvergenceError, stage: Stage) -> dict:
    """The solver failure as numbers (attributes when the solver gives them, else parsed
    from its message) and one line for ``stop_reason``."""
    msg = str(e).splitlines()[0] if str(e) else type(e).__name__
    step = getattr(e, "step", None)
    residual = getattr(e, "residual", None)
    if step is None and (m := re.search(r"\bstep (\d+)", msg)):
        step = int(m.group(1))
    if residual is None and (m := re.search(r"residual ([-+0-9.eE]+)", msg)):
        try:
            residual = float(m.group(1))
        except ValueError:
            residual = None
    where = f"stage {stage.index} ({stage.cycles:.4g} cycles)"
    detail = "" if step is None else f" at step {step}"
    if residual is not None:
        detail += f", residual {float(residual):.3g}"
    return {
        "stage": stage.index,
        "cycles": stage.cycles,
        "step": None if step is None else int(step),
        "residual": None if residual is None else float(residual),
        "nodes_in_contact": getattr(e, "nodes_in_contact", None),
        "message": msg,
        "stop_reason": f"solver failure in {where}{detail}: {msg}",
    }


def _effective_case_data(case, settings: RunSettings) -> dict:
    """The case data as this run uses it (command-line cycles and block applied)."""
    data = copy.deepcopy(case.data)
    a = data["adaptive"]
    a["cycles"] = settings.total_cycles
    if settings.schedule:
        a["blocks"] = list(settings.schedule)
        a.pop("block", None)
    else:
        a["block"] = settings.block
        a.pop("blocks", None)
    return data


def run_job(
    case,
    *,
    out=None,
    cycles=None,
    block=None,
    resume: bool = False,
    force: bool = False,
    stop_after_stages: int | None = None,
) -> dict:
    """The adaptive long-term run of ``case``; returns the summary written to summary.json.

    resume : continue from the folder's checkpoint (refused, naming the keys, when the case,
        an input file's contents or the block settings differ); ``cycles`` may exceed the
        checkpoint's run (extension)
    force : accept a folder holding another job's results (they are deleted first)
    stop_after_stages : stop (as if interrupted) after this many new stages; for tests.
    """
    t0 = time.perf_counter()
    settings = RunSettings.from_case(case, cycles=cycles, block=block)
    folder = output_dir(case, out)
    key, file = _out_key(case, out)
    identity = run_identity(case, settings)
    # everything that can refuse the run is checked before the geometry is built
    check_folder(folder, job="run", case=case, resume=resume, force=force, key=key, file=file)
    if resume and folder.is_dir():
        found = _read_checkpoint(folder, arrays=False)
        if found is not None:
            _check_resumable(folder, found[0], identity, settings)
    geometry = build_geometry(case)
    model = CycleModel(case, geometry)
    with job_folder(
        folder,
        job="run",
        case=case,
        case_data=_effective_case_data(case, settings),
        resume=resume,
        force=force,
        key=key,
        file=file,
    ) as jf:
        _print_notes(jf)
        loaded = _read_checkpoint(folder, arrays=True) if resume else None
        if loaded is not None:
            _check_resumable(folder, loaded[0], identity, settings)
        return _run_stages(
            case, folder, settings, identity, geometry, model, loaded, t0, stop_after_stages, jf
        )


def _stage_names(index: int) -> list[str]:
    return [f"stage_{index:03d}.vtp", f"stage_{index:03d}.vtu", f"cycle_{index:03d}.csv"]


def _run_stages(case, folder, settings, identity, geometry, model, loaded, t0, stop_after, jf):
    reference = geometry.insert.mesh
    density = model.density
    creep = creep_law(case)
    failure = None
    if loaded is None:
        stage = initial_stage(
            reference,
            geometry.articular_nodes,
            geometry.thickness_mm,
            report=geometry.insert_report,
        )
        initial_volume = stage.volume_mm3
        # listed in the manifest in one update before they appear (fewer writes)
        jf.expect(_stage_names(0) + ["history.csv", "wear.pvd", CHECKPOINT_NAME, "summary.json"])
        try:
            outcome = model.run(stage.mesh, stage.nodes, stage.thickness_mm)
        except ConvergenceError as e:
            failure = _failure(e, stage)
            return _stopped_summary(case, folder, model, stage, [], failure, t0)
        rows = [history_row(stage, outcome, initial_volume, density)]
        write_stage_files(folder, stage, outcome, model)
        depth_per_cycle = outcome.depth_per_cycle_mm
        creep_pressure = cycle_mean_pressure_MPa(outcome.integrals)
        first_rates = outcome.rates
        meta = {
            "identity": identity,
            "total_cycles": settings.total_cycles,
            "initial_volume_mm3": initial_volume,
            "first_rates": first_rates,
            "stop_reason": None,
        }
        _write_tables(folder, rows)
        _save_checkpoint(folder, stage, depth_per_cycle, rows, meta, creep_pressure)
    else:
        state, arrays = loaded
        stage = _stage_from_checkpoint(state, arrays)
        depth_per_cycle = arrays["depth_per_cycle"]
        creep_pressure = arrays["creep_pressure"]
        meta = {k: v for k, v in state.items() if k != "rows"}
        meta["identity"] = identity  # same values; file paths as given now
        meta["total_cycles"] = settings.total_cycles
        rows = state["rows"]
        initial_volume = meta["initial_volume_mm3"]
        first_rates = meta["first_rates"]
    stop_reason = meta.get("stop_reason")
    bar = _progress(settings.total_cycles, stage.cycles)
    new_stages = 0
    try:
        while stop_reason is None and stage.cycles < settings.total_cycles * (1 - 1e-12):
            if stop_after is not None and new_stages >= stop_after:
                break
            size = choose_block(
                cycles_done=stage.cycles,
                total_cycles=settings.total_cycles,
                schedule=settings.schedule,
                block=settings.block,
                stage_index=stage.index,
                max_depth_per_cycle_mm=float(np.max(depth_per_cycle, initial=0.0)),
                max_depth_increment_mm=settings.max_depth_increment_mm,
            )
            size, through = _limit_to_wear_through(stage, depth_per_cycle, size, settings)
            if through and size <= 0:
                worn = np.asarray(depth_per_cycle) > 0
                thinnest = float(stage.thickness_mm[worn].min())
                stop_reason = (
                    f"wear-through: a wearing node is already {thinnest:.3g} mm thick, at or "
                    f"below adaptive.min_thickness_mm = {settings.min_thickness_mm:g}, "
                    f"after {stage.cycles:.4g} cycles"
                )
                meta["stop_reason"] = stop_reason
                _save_checkpoint(folder, stage, depth_per_cycle, rows, meta, creep_pressure)
                break
            candidate = advance(
                stage,
                depth_per_cycle,
                size,
                reference=reference,
                move_direction=settings.move_direction,
                min_quality=settings.min_quality,
                creep=creep,
                creep_pressure_MPa=creep_pressure,
                cycle_period_s=model.period_s,
            )
            try:
                outcome = model.run(candidate.mesh, candidate.nodes, candidate.thickness_mm)
            except ConvergenceError as e:
                # the stages so far stay valid; the checkpoint keeps the last complete one
                failure = _failure(e, candidate)
                stop_reason = failure["stop_reason"]
                break
            stage = candidate
            jf.expect(_stage_names(stage.index))
            rows.append(history_row(stage, outcome, initial_volume, density))
            write_stage_files(folder, stage, outcome, model)
            depth_per_cycle = outcome.depth_per_cycle_mm
            creep_pressure = cycle_mean_pressure_MPa(outcome.integrals)
            if through:
                stop_reason = (
                    f"wear-through: remaining thickness reached {settings.min_thickness_mm:g} mm "
                    f"after {stage.cycles:.4g} cycles"
                )
                meta["stop_reason"] = stop_reason
            _write_tables(folder, rows)
            _save_checkpoint(folder, stage, depth_per_cycle, rows, meta, creep_pressure)
            new_stages += 1
            if bar is not None:
                bar.update(size / 1e6)
    finally:
        if bar is not None:
            bar.close()
    if failure is not None:
        return _stopped_summary(case, folder, model, stage, rows, failure, t0, first_rates)
    complete = stop_reason is not None or stage.cycles >= settings.total_cycles * (1 - 1e-12)
    summary = {
        **_summary_header(case, "run", model, stage),
        "output_folder": str(folder),
        "wear_rates": first_rates,
        "complete": bool(complete),
        "stop_reason": stop_reason,
        "stages": len(rows),
        "totals": _totals(stage, rows),
        "runtime_s": time.perf_counter() - t0,
    }
    if complete:
        _finish(folder, case, rows, stage, density, geometry.medial_sign, summary)
    from adaptive_wear.writers.paraview import write_paraview_script  # issue 14: ParaView

    write_paraview_script(folder, medial_sign=geometry.medial_sign)
    from adaptive_wear.writers.report import write_report  # issue 14: report.html

    write_report(folder, job="run", summary=summary, case=case, identity=identity,
                 geometry=geometry)  # fmt: skip
    write_json_atomic(folder / "summary.json", summary)
    return summary


def _totals(stage: Stage, rows: list[dict]) -> dict:
    return {
        "cycles": stage.cycles,
        "volume_loss_mm3": rows[-1]["volume_loss_mm3"],
        "mass_loss_mg": rows[-1]["mass_loss_mg"],
        "wear_volume_mm3": rows[-1]["wear_volume_mm3"],
        "creep_volume_mm3": rows[-1]["creep_volume_mm3"],
        "geometric_volume_mm3": rows[-1]["geometric_volume_mm3"],
        "max_wear_depth_mm": rows[-1]["max_wear_depth_mm"],
        "max_creep_depth_mm": rows[-1]["max_creep_depth_mm"],
        "max_volume_check_rel_error": max(r["volume_check_rel_error"] for r in rows),
    }


def _stopped_summary(case, folder, model, stage, rows, failure, t0, first_rates=None) -> dict:
    """summary.json of a run the solver stopped: what was completed, and where it failed."""
    summary = {
        **_summary_header(case, "run", model, stage),
        "output_folder": str(folder),
        "wear_rates": first_rates,
        "complete": False,
        "stop_reason": failure["stop_reason"],
        "failure": {k: v for k, v in failure.items() if k != "stop_reason"},
        "stages": len(rows),
        "totals": _totals(stage, rows) if rows else None,
        "runtime_s": time.perf_counter() - t0,
    }
    from adaptive_wear.writers.report import write_report  # issue 14: a stopped run's too

    write_report(folder, job="run", summary=summary, case=case)
    write_json_atomic(folder / "summary.json", summary)
    return summary


def _limit_to_wear_through(stage: Stage, depth_per_cycle, size: float, settings: RunSettings):
    """Shorten the block so the remaining thickness just reaches the limit, if it would."""
    rate = np.asarray(depth_per_cycle)
    margin = stage.thickness_mm - settings.min_thickness_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        allowed = np.where(rate > 0, margin / rate, np.inf)
    limit = float(np.min(allowed, initial=np.inf))
    if limit < size:
        return max(limit, 0.0), True
    return size, False


def _write_tables(folder: Path, rows: list[dict]):
    from adaptive_wear.writers import write_pvd  # its XML modules only where a .pvd is written

    write_csv(folder / "history.csv", rows)
    write_pvd(
        folder / "wear.pvd",
        datasets=[(float(r["cycles"]), f"stage_{int(r['stage']):03d}.vtp") for r in rows],
    )


def measured_rate(case) -> tuple[float | None, float | None]:
    """(rate, sd) in mm^3/Mc from ``[experiment]`` (mass converted with the case density)."""
    ex = case.section("experiment")
    density = case.section("wear")["density_mg_per_mm3"]
    rate = ex.get("wear_rate_mm3_per_Mc")
    sd = ex.get("wear_rate_sd_mm3_per_Mc")
    if rate is None and ex.get("wear_rate_mg_per_Mc") is not None:
        rate = ex["wear_rate_mg_per_Mc"] / density
        if ex.get("wear_rate_sd_mg_per_Mc") is not None:
            sd = ex["wear_rate_sd_mg_per_Mc"] / density
    return rate, sd


def measured_curve(case, density: float):
    """The case's measured long-term points as {"cycles_Mc", "volume_mm3", "sd_mm3"}."""
    exp = case.section("experiment")
    if not exp:
        return None
    if exp.get("curve_cycles_Mc"):
        c = np.asarray(exp["curve_cycles_Mc"], float)
        if exp.get("curve_volume_mm3"):
            v = np.asarray(exp["curve_volume_mm3"], float)
        else:
            v = np.asarray(exp["curve_mass_mg"], float) / density
        return {"cycles_Mc": c, "volume_mm3": v, "sd_mm3": None, "kind": "curve"}
    rate, sd = measured_rate(case)
    if rate is None:
        return None
    span = exp.get("cycles_Mc") or 5.0
    c = np.arange(1.0, np.floor(span) + 1.0)
    return {
        "cycles_Mc": c,
        "volume_mm3": rate * c,
        "sd_mm3": None if sd is None else sd * c,
        "kind": "rate",
        "rate_mm3_per_Mc": rate,
        "sd_mm3_per_Mc": sd,
    }


def _finish(folder, case, rows, stage, density, medial_sign, summary):
    cycles_Mc = np.array([r["cycles"] for r in rows]) / 1e6
    volume = np.array([r["volume_loss_mm3"] for r in rows])
    measured = measured_curve(case, density)
    if measured is not None:
        # what the measurement saw: mass (wear only) or geometry (wear + creep)
        measure = case.section("experiment").get("measure") or "gravimetric"
        column = "geometric_volume_mm3" if measure == "geometric" else "wear_volume_mm3"
        compared = np.array([r[column] for r in rows])
        predicted = np.interp(measured["cycles_Mc"], cycles_Mc, compared)
        inside = measured["cycles_Mc"] <= cycles_Mc[-1] * (1 + 1e-9)
        table = {
            "measure": [measure] * int(inside.sum()),
            "predicted_column": [column] * int(inside.sum()),
            "cycles_Mc": measured["cycles_Mc"][inside],
            "measured_volume_mm3": measured["volume_mm3"][inside],
            "predicted_volume_mm3": predicted[inside],
        }
        with np.errstate(divide="ignore", invalid="ignore"):
            table["relative_error"] = (
                table["predicted_volume_mm3"] / table["measured_volume_mm3"] - 1.0
            )
        if measured["sd_mm3"] is not None:
            table["measured_sd_mm3"] = np.asarray(measured["sd_mm3"])[inside]
        write_csv(folder / "comparison.csv", table)
        summary["comparison"] = {
            "measure": measure,
            "predicted_column": column,
            "points": int(inside.sum()),
            "mean_relative_error": float(np.nanmean(table["relative_error"]))
            if inside.any()
            else None,
        }
    if not case.section("output")["plots"]:
        return
    from adaptive_wear.writers import plot_history, plot_wear_map
    from adaptive_wear.writers.plots import scar_level_mm

    plot_history(
        folder / "history.png",
        cycles_Mc=cycles_Mc,
        volume_mm3=volume,
        label=f"{case.name} ({summary['law']})",
        measured=None
        if measured is None
        else {
            "cycles_Mc": measured["cycles_Mc"],
            "volume_mm3": measured["volume_mm3"],
            "sd_mm3": measured["sd_mm3"],
            # a measured rate is drawn as a line with its SD band (plot_history)
            "rate_mm3_per_Mc": measured.get("rate_mm3_per_Mc"),
            "sd_mm3_per_Mc": measured.get("sd_mm3_per_Mc"),
            "label": case.section("experiment").get("source") or "measured",
        },
        density=density,
    )
    plot_wear_map(
        folder / "wear_map.png",
        mesh=stage.mesh,
        nodes=stage.nodes,
        values=stage.wear_depth_mm[stage.nodes],
        title=f"{case.name}: wear depth after {stage.cycles / 1e6:.3g} Mc",
        medial_sign=medial_sign,
        scar_level=scar_level_mm(stage.wear_depth_mm[stage.nodes]),
    )
    from adaptive_wear.writers.cycle_plots import write_cycle_plots, write_run_plots  # issue 14

    write_run_plots(folder, rows=rows, label=f"{case.name} ({summary['law']})", case_name=case.name)
    write_cycle_plots(folder, stage=stage, case_name=case.name, medial_sign=medial_sign)

"""Probabilistic and design-of-experiment studies of one case (``adaptive-wear sweep``).

A study varies numeric case keys (``simulator.friction``, ``simulator.load_offset_ml_mm``,
``geometry.femoral.offset_mm[1]``, ``wear.constants.aab``, ...) by the distributions of
:mod:`adaptive_wear.distributions`, runs every sample (one gait cycle by default, or a
long-term run with ``mode = "run"``) and reports the distribution of the wear rate and the
rank correlation of each input with it.

Pipeline
--------
1. :func:`build_plan`: the ``[sweep]`` table of the case, extended or overridden by
   ``--vary``/``--samples``/``--seed``/``--mode``; every key and expression is checked
   (unknown key, non-numeric key, malformed distribution, bad parameters, a key the case
   cannot take at the distribution's central value) and refused with an
   :class:`~adaptive_wear.errors.InputError` naming the ``--vary`` expression or the
   ``sweep.vary`` key.
2. :meth:`SweepPlan.inputs`: sample ``i``'s inputs depend only on (seed, i) (see
   :mod:`adaptive_wear.distributions`), so the rows do not depend on where or in which order
   samples run.
3. :func:`run_sample` (runs on a worker): ``with_overrides(case, inputs)`` re-validates the
   case (a value outside the schema's range fails that sample), then one cycle or a run.
   Geometry, initial stage and femoral radius field are cached per worker process, keyed on
   the geometry section (plus ``material.thickness_mm`` and, for the field, the flexion
   range), so a study that does not vary geometry builds them once per worker.
4. :func:`run_sweep`: local processes (``--workers``, default ``os.cpu_count()``; one
   worker runs in-process) or a Dask cluster (``--scheduler ADDRESS``). Before a
   one-cycle study's first sample a forked child builds its geometry, stage and field and
   sends them back while this process loads numba's cached kernels (:func:`_prepare`); on
   Linux it then forks a figure process (:class:`_Figures`: matplotlib imported there while
   the samples run, the histogram and tornado plot drawn there at the end) and
   ``workers - 1`` children, which inherit the imports, the geometry and the kernels, and
   computes samples itself beside them (:func:`_run_shared`). Each thread of a process
   gets its own copy of a cached field (the kernels keep scratch arrays on it), so a
   sample's rows do not depend on what ran before or beside it. Every finished
   sample is appended to ``sweep_samples.jsonl`` (one JSON record per line, flushed and
   fsynced), so ``--resume`` skips finished samples. A sample that raises is recorded with
   status ``failed`` and its error; the study goes on. A sample lost to the infrastructure
   (a worker process that died) is reported as failed but not journaled, so ``--resume``
   retries it; ``--retry-failed`` also reruns journaled failures.
5. Outputs in the study folder (default ``outputs/<case>/sweep``): ``sweep.csv``,
   ``summary.csv`` and ``sweep_summary.json``, ``sensitivity.csv``, ``histogram.png``,
   ``tornado.png`` and, in run mode, ``samples/sample_NNNNNN/`` (the run's own outputs).
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import os
import re
import sys
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adaptive_wear.case import (
    MAX_SAMPLES,
    SCHEMA,
    Case,
    Key,
    Table,
    known_keys,
    with_overrides,
)
from adaptive_wear.distributions import Distribution, parse_distribution, sample_rng
from adaptive_wear.errors import InputError

__all__ = [
    "VaryInput",
    "SweepPlan",
    "build_plan",
    "run_sample",
    "run_sweep",
    "JOURNAL",
    "clear_worker_cache",
]

JOURNAL = "sweep_samples.jsonl"
JOURNAL_VERSION = 1
#: Wear-rate units of the histogram's axis: a Unicode superscript instead of mathtext's
#: ``mm$^3$``, the same text without matplotlib's mathtext parser, which parses it again at
#: every draw (0.1 of the histogram's 0.5-0.6 CPU s, the study's last serial seconds; as
#: writers.plots.RATE_UNITS does for the corroboration figures, issue 15)
RATE_UNITS = "mm\u00b3/Mc"
#: sections whose keys cannot be varied (they do not describe the physics)
FORBIDDEN_SECTIONS = ("case", "sweep", "output")
NUMERIC_KINDS = ("float", "int")
INDEXABLE_KINDS = ("vec3", "list[float]")
#: distinct geometries kept per worker process
CACHE_SIZE = 4

_INDEX_RE = re.compile(r"^(?P<base>[^\[\]]+)\[(?P<index>\d+)\]$")


# ---------------------------------------------------------------------------------------
# the plan: varied inputs, their distributions, the design
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VaryInput:
    """One varied input.

    key : as given (``simulator.friction`` or ``geometry.femoral.offset_mm[1]``); the column
        name in ``sweep.csv``
    base : the case key (``geometry.femoral.offset_mm``)
    index : the component of a vector key, or None
    integer : the case key is an integer
    dist : the distribution
    where : (file, key) that names the expression in error messages
    """

    key: str
    base: str
    index: int | None
    integer: bool
    dist: Distribution
    where: tuple = (None, None)


@dataclass(frozen=True)
class SweepPlan:
    """A validated study: the case, the inputs, the sample count, the seed and the mode.

    design : "random" (no lists), "factorial" (all lists: one sample per combination) or
        "mixed" (sample i takes grid point i mod G and random draws for the rest)
    grid : the full-factorial combinations of the list inputs (one empty tuple if none)
    """

    case: Case
    inputs_spec: tuple[VaryInput, ...]
    samples: int
    seed: int
    mode: str
    design: str
    grid: tuple[tuple, ...] = field(repr=False)
    notes: tuple[str, ...] = ()

    @property
    def keys(self) -> list[str]:
        return [v.key for v in self.inputs_spec]

    def inputs(self, i: int) -> dict[str, Any]:
        """The inputs of sample ``i``: a function of (seed, i) only."""
        levels = [v for v in self.inputs_spec if v.dist.is_levels]
        point = dict(zip((v.key for v in levels), self.grid[i % len(self.grid)], strict=True))
        out = {}
        for v in self.inputs_spec:
            if v.dist.is_levels:
                out[v.key] = point[v.key]
            else:
                out[v.key] = v.dist.draw(sample_rng(self.seed, i, v.key))
        return out

    def overrides(self, inputs: dict[str, Any]) -> dict[str, Any]:
        return overrides_for(self.case, self.inputs_spec, inputs)

    def fingerprint(self) -> str:
        """Everything that decides the rows, apart from the sample count."""
        data = {k: v for k, v in self.case.data.items() if k not in ("sweep", "output")}
        text = json.dumps(
            {
                "case": data,
                "seed": self.seed,
                "mode": self.mode,
                "vary": [(v.key, v.dist.kind, list(v.dist.params)) for v in self.inputs_spec],
            },
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def overrides_for(case: Case, specs, inputs: dict[str, Any]) -> dict[str, Any]:
    """``with_overrides`` keys for the given inputs (vector components merged into vectors)."""
    out: dict[str, Any] = {}
    for v in specs:
        if v.key not in inputs:
            continue
        value = inputs[v.key]
        if v.index is None:
            out[v.base] = value
            continue
        if v.base not in out:
            current = case.get(v.base)
            out[v.base] = list(current) if isinstance(current, list) else []
        vec = out[v.base]
        if v.index >= len(vec):  # pragma: no cover - refused when the plan is built
            raise InputError(f"{v.key}: index out of range", file=case.path, key=v.key)
        vec[v.index] = value
    return out


def _schema_spec(parts: list[str]):
    spec: Key | Table = SCHEMA
    for part in parts:
        if not isinstance(spec, Table):
            return None
        if spec.any_key is not None:
            if spec.key_choices is not None and part not in spec.key_choices:
                return None
            spec = spec.any_key
            continue
        if part not in spec.keys:
            return None
        spec = spec.keys[part]
    return spec


def _all_numeric_keys() -> list[str]:
    out = []
    for k in known_keys():
        spec = _schema_spec(k.split("."))
        if isinstance(spec, Table) and spec.any_key is not None:
            if spec.any_key.kind in NUMERIC_KINDS:
                out.extend(f"{k}.{c}" for c in spec.key_choices or ())
        elif isinstance(spec, Key) and (spec.kind in NUMERIC_KINDS or spec.kind in INDEXABLE_KINDS):
            out.append(k)
    return out


def resolve_key(case: Case, key: str) -> tuple[str, int | None, bool]:
    """(base key, index, integer) of a variable key; raises InputError (no location)."""
    key = key.strip()
    m = _INDEX_RE.match(key)
    base, index = (m.group("base"), int(m.group("index"))) if m else (key, None)
    parts = base.split(".")
    if not base or not all(parts) or "[" in base or "]" in base:
        raise InputError(f"bad key {key!r} (give a dotted case key such as simulator.friction)")
    if parts[0] in FORBIDDEN_SECTIONS:
        raise InputError(f"keys of [{parts[0]}] cannot be varied")
    spec = _schema_spec(parts)
    if spec is None:
        close = difflib.get_close_matches(base, _all_numeric_keys(), n=3, cutoff=0.6)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise InputError(f"unknown case key {base!r}{hint}")
    if isinstance(spec, Table):
        raise InputError(f"{base!r} is a table, not a value: vary one of its numeric keys")
    if index is None:
        if spec.kind in INDEXABLE_KINDS:
            raise InputError(f"{base!r} is a list of numbers: vary one component, e.g. {base}[0]")
        if spec.kind not in NUMERIC_KINDS:
            raise InputError(
                f"{base!r} is not numeric (a {spec.kind} key): only numeric keys can be varied"
            )
        return base, None, spec.kind == "int"
    if spec.kind not in INDEXABLE_KINDS:
        raise InputError(f"{base!r} is not a list of numbers: it takes no index [{index}]")
    current = case.get(base)
    size = 3 if spec.kind == "vec3" else (len(current) if isinstance(current, list) else 0)
    if index >= size:
        raise InputError(
            f"index [{index}] out of range: the case's {base} has {size} components"
            + ("" if size else " (set the list in the case first)")
        )
    return base, index, False


def _vary_entry(case: Case, key: str, text: str, where: tuple) -> VaryInput:
    file, label = where
    try:
        base, index, integer = resolve_key(case, key)
        dist = parse_distribution(text)
    except InputError as e:
        raise InputError(e.message, file=file, key=label) from None
    if integer and not dist.integer_valued:
        raise InputError(
            f"{base} is an integer key: give integer levels [a, b, ...] or choice(a, b, ...)",
            file=file,
            key=label,
        )
    spec = VaryInput(key.strip(), base, index, integer, dist, where)
    # the case must take the distribution's central value (catches keys that do not apply
    # to this case, e.g. a sphere radius on a J-curve femur, and hopeless ranges)
    probe = dist.central()
    try:
        with_overrides(case, overrides_for(case, [spec], {spec.key: probe}))
    except InputError as e:
        raise InputError(
            f"the case does not accept {spec.key} = {probe:g} (the distribution's central "
            f"value): {e.key + ': ' if e.key else ''}{e.message}",
            file=file,
            key=label,
        ) from None
    return spec


def build_plan(
    case: Case,
    *,
    vary: list[tuple[str, str]] = (),
    samples: int | None = None,
    seed: int | None = None,
    mode: str | None = None,
) -> SweepPlan:
    """The validated study of ``case``: its ``[sweep]`` table, then the command-line options.

    vary : (key, distribution) pairs from ``--vary``; they add to the case's ``sweep.vary``
        and replace its entry for the same key
    samples, seed, mode : from the command line; None takes the case's ``[sweep]`` values
    """
    sw = case.section("sweep")
    entries: dict[str, tuple[str, tuple]] = {}
    for k, text in sw["vary"].items():
        entries[k.strip()] = (text, (case.path, f"sweep.vary.{k}"))
    given: dict[str, str] = {}
    for k, text in vary:
        if k.strip() in given:
            raise InputError(
                f"{k.strip()} is given twice (--vary {k.strip()}={given[k.strip()]} and "
                f"--vary {k}={text}): give each key once",
                key=f"--vary {k}={text}",
            )
        given[k.strip()] = text
        entries[k.strip()] = (text, (None, f"--vary {k}={text}"))
    if not entries:
        raise InputError(
            "nothing to vary: give --vary KEY=DIST (e.g. simulator.friction=uniform(0.02,0.06)) "
            "or a [sweep] vary table in the case",
            file=case.path,
            key="sweep.vary",
        )
    specs = [_vary_entry(case, k, text, where) for k, (text, where) in entries.items()]
    bases = {}
    for s in specs:
        tag = (s.base, s.index)
        if tag in bases:
            raise InputError(f"{s.key} is varied twice", file=s.where[0], key=s.where[1])
        bases[tag] = s
    # all central values together
    try:
        with_overrides(case, overrides_for(case, specs, {s.key: s.dist.central() for s in specs}))
    except InputError as e:
        raise InputError(
            f"the case does not accept the central values of the varied inputs together: "
            f"{e.key + ': ' if e.key else ''}{e.message}",
            file=case.path,
            key="sweep.vary",
        ) from None

    levels = [s for s in specs if s.dist.is_levels]
    grid = tuple(itertools.product(*(s.dist.params for s in levels))) if levels else ((),)
    notes = []
    if levels and len(levels) == len(specs):
        design = "factorial"
        if samples is not None and samples != len(grid):
            notes.append(
                f"full-factorial design of {len(grid)} combinations: --samples {samples} "
                f"replaced by {len(grid)}"
            )
        n = len(grid)
    else:
        design = "mixed" if levels else "random"
        n = samples if samples is not None else sw["samples"]
    if samples is not None and not 1 <= samples <= MAX_SAMPLES:
        raise InputError(f"must be from 1 to {MAX_SAMPLES}, got {samples}", key="--samples")
    if n > MAX_SAMPLES:
        raise InputError(
            f"the full-factorial design has {n} combinations, more than {MAX_SAMPLES} samples: "
            "give fewer levels",
            file=case.path if any(s.where[0] for s in levels) else None,
            key="sweep.vary" if any(s.where[0] for s in levels) else "--vary",
        )
        if design == "mixed" and n % len(grid):
            notes.append(
                f"{n} samples over a {len(grid)}-point grid of list inputs: the design is "
                f"unbalanced (use a multiple of {len(grid)})"
            )
    seed = sw["seed"] if seed is None else int(seed)
    if seed < 0:
        raise InputError(f"--seed must be >= 0, got {seed}", key="--seed")
    mode = mode or sw["mode"]
    if mode not in ("cycle", "run"):
        raise InputError(f"unknown mode {mode!r} (allowed: 'cycle', 'run')", key="--mode")
    return SweepPlan(
        case=case,
        inputs_spec=tuple(specs),
        samples=int(n),
        seed=seed,
        mode=mode,
        design=design,
        grid=grid,
        notes=tuple(notes),
    )


# ---------------------------------------------------------------------------------------
# one sample (runs on a worker)
# ---------------------------------------------------------------------------------------
_CACHE_LOCK = threading.Lock()
_GEOMETRY_CACHE: OrderedDict = OrderedDict()  # key -> (geometry, initial stage)
_FIELD_CACHE: OrderedDict = OrderedDict()  # (geometry key, flexion min, max) -> field
_FLEXION_CACHE: OrderedDict = OrderedDict()  # simulator section -> (flexion min, max)
CACHE_STATS = {"geometry_builds": 0, "field_builds": 0}
#: this thread's copies of the cached fields: {field key: (cached field, the copy)}
_THREAD_FIELDS = threading.local()


def clear_worker_cache() -> None:
    """Forget the cached geometries and fields of this process (tests, benchmarks)."""
    with _CACHE_LOCK:
        _GEOMETRY_CACHE.clear()
        _FIELD_CACHE.clear()
        _FLEXION_CACHE.clear()
        CACHE_STATS.update(geometry_builds=0, field_builds=0)
    _THREAD_FIELDS.__dict__.clear()


def _thread_field(fkey, fld):
    """This thread's own copy of the cached field ``fld``.

    The compiled kernels keep scratch arrays and lazily built tables on the field between
    calls (``wall_kernel._buffers`` keeps one set per thread, since the same object also
    serves every ``CycleModel`` of this femur through ``cycle.femoral_field``); a copy per
    thread keeps anything else written on it apart too, for two samples on two threads of
    one process (a Dask worker's threads; a ``processes=False`` cluster). A shallow copy
    shares the radius table and the other arrays, which nothing writes, and gets its own
    attributes (but the same ``_wall_kernel_buffers`` dict, hence its per-thread sets: the
    cached field may have run cycles as another model's field). Within one thread the copy
    is kept, so its lazily built tables (``contact_kernel.field_grid``) are built once per
    thread.
    """
    import copy

    mine = _THREAD_FIELDS.__dict__.setdefault("fields", OrderedDict())
    hit = mine.get(fkey)
    if hit is None or hit[0] is not fld:
        hit = (fld, copy.copy(fld))
    _lru_put(mine, fkey, hit)
    return hit[1]


def geometry_key(case: Case) -> str:
    """What the geometry (and the layer thickness) of a case depends on."""
    text = json.dumps(
        {
            "geometry": case.section("geometry"),
            "thickness": case.section("material").get("thickness_mm"),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _lru_put(cache: OrderedDict, key, value) -> None:
    cache[key] = value
    cache.move_to_end(key)
    while len(cache) > CACHE_SIZE:
        cache.popitem(last=False)


def shared_parts(case: Case):
    """(geometry, initial stage, femoral field) of a case from this process's cache.

    The geometry and stage are shared by every case with the same :func:`geometry_key`, the
    field also needs the same flexion range; they are built on a miss. Corroborate's workers
    use it too: 16 of the library's 24 cases share one geometry (issue 15).
    """
    from adaptive_wear.cycle import CycleModel
    from adaptive_wear.geometry import build_geometry
    from adaptive_wear.stage import initial_stage

    gkey = geometry_key(case)
    # the whole lookup-or-build is under the lock: threads of one worker (dask with several
    # threads, or processes=False) then build each geometry once
    with _CACHE_LOCK:
        hit = _GEOMETRY_CACHE.get(gkey)
        if hit is None:
            geometry = build_geometry(case)
            stage = initial_stage(
                geometry.insert.mesh,
                geometry.articular_nodes,
                geometry.thickness_mm,
                report=geometry.insert_report,
            )
            hit = (geometry, stage)
            CACHE_STATS["geometry_builds"] += 1
        _lru_put(_GEOMETRY_CACHE, gkey, hit)
        geometry, stage = hit
        fkey = (gkey, *_flexion_range(case))
        fld = _FIELD_CACHE.get(fkey)
        if fld is None:
            fld = CycleModel(case, geometry).field
            CACHE_STATS["field_builds"] += 1
        _lru_put(_FIELD_CACHE, fkey, fld)
    return geometry, stage, _thread_field(fkey, fld)


#: Simulator keys that do not move the flexion of the resampled profile: the set-up the
#: solver reads (cycle.simulator_setup) and the scales of loads and AP/IE motion (flexion
#: is never scaled, profiles.scaled). Left out of the flexion range's cache key, so a
#: study varying the friction or the load offset resamples the profile once, not once a
#: sample (issue 15; tests/test_throughput_scheduling.py checks the range against
#: step_inputs).
_NOT_FLEXION = frozenset(
    {
        "friction",
        "load_offset_ml_mm",
        "ml",
        "bearing",
        "backside_friction",
        "backside_radius_mm",
        "restraint",
        "load_scale",
        "kinematics_scale",
    }
)


def _flexion_range(case: Case) -> tuple[float, float]:
    """(min, max) flexion of the case's resampled profile, deg; cached on the simulator
    keys that can move it (not on :data:`_NOT_FLEXION`)."""
    from adaptive_wear.cycle import step_inputs

    sim = {k: v for k, v in case.section("simulator").items() if k not in _NOT_FLEXION}
    key = json.dumps([sim, case.get("geometry.medial")], sort_keys=True, default=str)
    hit = _FLEXION_CACHE.get(key)
    if hit is None:
        flex = step_inputs(case).flexion_deg
        hit = (float(np.min(flex)), float(np.max(flex)))
        _FLEXION_CACHE[key] = hit
        while len(_FLEXION_CACHE) > 64:
            _FLEXION_CACHE.popitem(last=False)
    return hit


def _model_for(case: Case):
    """(CycleModel, initial stage) of a case, with geometry and femoral field cached."""
    from adaptive_wear.cycle import CycleModel

    geometry, stage, fld = shared_parts(case)
    return CycleModel(case, geometry, field=fld), stage


def _cycle_outputs(case: Case) -> dict[str, Any]:
    from adaptive_wear.run import cycle_summary

    model, stage = _model_for(case)
    outcome = model.run(stage.mesh, stage.nodes, stage.thickness_mm)
    out = {f"{law}_mm3_per_Mc": float(r["volume_mm3_per_Mc"]) for law, r in outcome.rates.items()}
    s = cycle_summary(outcome)
    out.update(
        {
            "peak_pressure_MPa": s["peak_pressure_MPa"],
            "contact_area_mm2": s["max_contact_area_mm2"],
            "mean_contact_pressure_MPa": s["mean_contact_pressure_MPa"],
            "medial_load_share": s["medial_load_share"],
            "max_equilibrium_residual": s["max_equilibrium_residual"],
        }
    )
    out.update(s["kinematics"])
    return out


def _run_outputs(case: Case, folder: Path, resume: bool) -> dict[str, Any]:
    from adaptive_wear.run import run_job
    from adaptive_wear.writers import read_csv

    summary = run_job(case, out=folder, resume=resume)
    if summary.get("failure"):  # the solver stopped the run part-way: the sample failed
        from adaptive_wear.errors import ConvergenceError

        f = summary["failure"]
        raise ConvergenceError(summary["stop_reason"], step=f["step"], residual=f["residual"])
    out = {
        f"{law}_mm3_per_Mc": float(r["volume_mm3_per_Mc"])
        for law, r in summary["wear_rates"].items()
    }
    first = read_csv(folder / "history.csv").iloc[0].to_dict()
    out["peak_pressure_MPa"] = float(first["peak_pressure_MPa"])
    out["contact_area_mm2"] = float(first["contact_area_mm2"])
    for k, v in first.items():
        if k.endswith(("_min_deg", "_max_deg", "_min_mm", "_max_mm")):
            out[k] = float(v)
    t = summary["totals"]
    out.update(
        {
            "cycles": float(t["cycles"]),
            "volume_loss_mm3": float(t["volume_loss_mm3"]),
            "mass_loss_mg": float(t["mass_loss_mg"]),
            "max_wear_depth_mm": float(t["max_wear_depth_mm"]),
            "stages": int(summary["stages"]),
            "stop_reason": summary["stop_reason"] or "",
        }
    )
    return out


def _error_text(e: BaseException) -> str:
    if isinstance(e, InputError):
        text = f"{e.key}: {e.message}" if e.key else e.message
    else:
        first = str(e).splitlines()[0] if str(e) else ""
        text = f"{type(e).__name__}: {first}" if first else type(e).__name__
    return text


def sample_folder(out: Path, i: int) -> Path:
    return Path(out) / "samples" / f"sample_{i:06d}"


def run_sample(task: dict, case: Case) -> dict:
    """Run one sample; never raises for a failure of the sample itself.

    task : {"sample", "inputs", "overrides", "mode", "folder" (run mode), "resume"}
    Returns the journal record: sample, inputs, status ("ok"/"failed"), error, outputs,
    runtime_s, worker.
    """
    t0 = time.perf_counter()
    rec = {"sample": int(task["sample"]), "inputs": task["inputs"]}
    try:
        sample_case = with_overrides(case, task["overrides"])
        if task["mode"] == "run":
            outputs = _run_outputs(sample_case, Path(task["folder"]), bool(task.get("resume")))
        else:
            outputs = _cycle_outputs(sample_case)
        rec.update(status="ok", error="", outputs=outputs)
    except Exception as e:  # noqa: BLE001 - a failed sample is a result
        rec.update(status="failed", error=_error_text(e), outputs={})
    rec["runtime_s"] = time.perf_counter() - t0
    rec["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return rec


# ---------------------------------------------------------------------------------------
# execution
# ---------------------------------------------------------------------------------------
def _run_inprocess(tasks, case, on_record):
    for task in tasks:
        on_record(run_sample(task, case))


def _lost(task, e: BaseException) -> dict:
    return {
        "sample": int(task["sample"]),
        "inputs": task["inputs"],
        "status": "failed",
        "error": f"not finished: {_error_text(e)}",
        "outputs": {},
        "lost": True,
    }


#: Start method of the local pool: fork where it is safe (Linux; the parent forks before
#: it starts any thread), so that workers inherit the imported modules and the geometry the
#: parent built instead of importing and building them again (issue 15).
START_METHOD = "fork" if sys.platform.startswith("linux") else "spawn"


#: A one-cycle study on a forking pool of N workers: N - 1 forked children and this
#: process compute (:func:`_run_shared`); False: N children, this process waits.
PARENT_COMPUTES = True
#: Fork the children straight after :func:`_prepare` (True: the first sample's 0.2-0.3 s
#: run beside the children instead of before them), or after this process ran the first
#: sample (False, session 6's order). Measured in session 7 (48 demo samples on 2 workers,
#: five alternating rounds at load 2.5-2.9): True took 9.7-14.2 s and 9.9-14.4 CPU s,
#: False 9.1-13.1 s and 9.5-13.7 CPU s, slower in four rounds of five; the gain is not
#: shown, so the default stays session 6's order (issue 15, docs/speed.md).
FORK_BEFORE_FIRST_SAMPLE = False


def preload_kernels() -> int:
    """Load the compiled kernels of this package that numba's disk cache holds for this
    machine and source, every signature its index lists, and return how many were loaded.

    Without it each kernel is loaded from the cache the first time a cycle calls it
    (0.5-1.4 s of a process's first cycle, issue 15). Run in a thread while this process
    builds the geometry (:func:`_prepare`), most of it overlaps that build: the loading
    is mostly LLVM's linking, which runs without the GIL. Only what the cache holds under
    the very key the first call would look up is loaded (nothing is compiled), so the
    kernels are the ones the first call would have loaded. Without numba, or if numba's
    cache layout is not the one expected, nothing is done.
    """
    try:
        from numba.core.registry import CPUDispatcher
    except Exception:  # noqa: BLE001 - no numba: the numpy path needs nothing loaded
        return 0
    modules = [
        m
        for name, m in list(sys.modules.items())
        if m is not None and name.startswith(("adaptive_wear", "meshing"))
    ]
    called = _names_called_from_python(modules, CPUDispatcher)
    loaded, seen = 0, set()
    for module in modules:
        for key, obj in list(vars(module).items()):
            if not isinstance(obj, CPUDispatcher) or id(obj) in seen or key not in called:
                continue
            seen.add(id(obj))
            try:
                cache = obj._cache
                codegen = obj.targetctx.codegen()
                for key in list(cache._cache_file._load_index()):
                    sig = key[0]
                    if sig in obj.overloads or key != cache._index_key(sig, codegen):
                        continue
                    obj.compile(sig)  # found in the cache under this key: a load
                    loaded += 1
            except Exception:  # noqa: BLE001 - the first call loads it as before
                continue
    return loaded


def _names_called_from_python(modules, dispatcher_type) -> set[str]:
    """Names the Python code of ``modules`` refers to (the names of its functions' and
    methods' code objects, nested ones included). A kernel called only from other
    kernels is compiled into them and loaded with them, never on its own: its name
    appears only in kernel code, so :func:`preload_kernels` leaves it alone."""
    import types

    names: set[str] = set()
    stack = []
    for module in modules:
        for obj in list(vars(module).values()):
            if isinstance(obj, dispatcher_type):
                continue
            if isinstance(obj, type) and obj.__module__ == module.__name__:
                stack.extend(v for v in vars(obj).values() if not isinstance(v, dispatcher_type))
            else:
                stack.append(obj)
    while stack:
        obj = stack.pop()
        if isinstance(obj, (staticmethod, classmethod)):
            obj = obj.__func__
        elif isinstance(obj, property):
            stack.extend(f for f in (obj.fget, obj.fset, obj.fdel) if f is not None)
            continue
        code = getattr(obj, "__code__", None) if not isinstance(obj, types.CodeType) else obj
        if not isinstance(code, types.CodeType):
            continue
        names.update(code.co_names)
        stack.extend(c for c in code.co_consts if isinstance(c, types.CodeType))
    return names


def _prepare(case: Case, task: dict | None) -> None:
    """Before the pool forks: the first sample's geometry, stage and femoral field, and
    numba's kernels loaded beside them, so that the forked workers inherit both (issue 15).

    The parts are built in a forked child (:func:`_build_in_child`) while this process
    loads the kernels: both are mostly Python under the GIL, and as two threads of one
    process they took as long as one after the other. Where the child cannot be forked
    (no fork, one CPU, another thread running) a loader thread runs beside the build here,
    as before. Nothing is left running when this returns. A first sample the case does not
    accept fails later, in :func:`run_sample`."""
    # every module with kernels a cycle calls, imported before the loader looks for them
    import adaptive_wear.cycle  # noqa: F401
    import adaptive_wear.run  # noqa: F401

    sample_case = None
    if task is not None:
        try:
            sample_case = with_overrides(case, task["overrides"])
        except Exception:  # noqa: BLE001 - the sample records its own error
            sample_case = None
    # only a first build is forked: parts this process holds already may have been used by
    # cycles, whose scratch on the field (wall_kernel's buffers and their views) would not
    # survive a pickle as views
    fresh = sample_case is not None and geometry_key(sample_case) not in _GEOMETRY_CACHE
    child = _build_in_child(sample_case) if fresh else None
    if child is not None:
        try:
            preload_kernels()
        except BaseException:  # Ctrl-C: no child left behind
            child[1].close()
            child[0].terminate()
            child[0].join()
            raise
        if _receive_parts(sample_case, *child):
            return
        # the child sent nothing (it failed or died): build here, as below
    loader = threading.Thread(target=preload_kernels, name="sweep-preload", daemon=True)
    loader.start()
    try:
        if sample_case is not None:
            _, _, fld = shared_parts(sample_case)
            _kernel_tables(fld)
    except Exception:  # noqa: BLE001 - the sample records its own error
        pass
    finally:
        loader.join()


#: :func:`_prepare` builds the first sample's parts in a forked child while this process
#: loads the kernels (True), or here beside a loader thread (False, session 6's way).
BUILD_IN_CHILD = True


def _kernels_loaded() -> bool:
    """True when this process has loaded the cycle's kernels already (an earlier study or
    cycle in it): a child's build would have nothing to overlap and only cost its fork."""
    from adaptive_wear import contact_kernel

    return bool(getattr(contact_kernel._pose, "signatures", ()))


def _build_in_child(sample_case: Case):
    """Fork a child that builds ``sample_case``'s geometry, stage and field (and the
    kernels' field tables) and sends them back pickled (arrays exactly, shared references
    kept); returns (process, read end of the pipe), or None where it cannot fork (as
    :func:`_fork`)."""
    if (
        not BUILD_IN_CHILD
        or _kernels_loaded()
        or START_METHOD != "fork"
        or (os.cpu_count() or 1) < 2
        or threading.active_count() > 1
    ):
        return None
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def work() -> None:
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
        recv.close()
        payload = b""
        try:
            # a new field, not one this process's cycles used (cycle.femoral_field keeps the
            # femurs it cast): the same values, without the cycles' scratch on it
            import adaptive_wear.cycle as cycle

            cycle._FIELDS.clear()
            clear_worker_cache()
            geometry, stage, fld = shared_parts(sample_case)
            _kernel_tables(fld)
            # the insert's vertex normals and areas every cycle's foundation reads (cached
            # properties of the mesh, np.add.at sums): here beside the kernel load rather
            # than in the first sample
            stage.mesh.vertex_normals, stage.mesh.vertex_areas  # noqa: B018
            cached = _FIELD_CACHE[(geometry_key(sample_case), *_flexion_range(sample_case))]
            # and the resampled profile (which imports scipy.interpolate to fit it, 0.3 s
            # CPU) with the flexion range read from it: the parent's first sample's too
            from adaptive_wear.cycle import step_inputs_cache

            caches = (list(_FLEXION_CACHE.items()), step_inputs_cache())
            payload = _dumps_keeping_read_only((geometry, stage, cached, fld, caches))
        except BaseException:  # noqa: BLE001 - the parent builds them itself
            payload = b""
        finally:
            try:
                send.send_bytes(payload)
                send.close()
            except OSError:  # the parent stopped waiting
                pass

    try:
        child = ctx.Process(target=work, name="sweep-first-build", daemon=True)
        child.start()
    except Exception:  # noqa: BLE001 - build here instead
        recv.close()
        send.close()
        return None
    send.close()
    return child, recv


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _dumps_keeping_read_only(obj) -> bytes:
    """``pickle.dumps(obj)`` with every read-only array coming back read-only (a plain
    pickle gives writeable copies). The flag is part of what the compiled kernels are
    specialised on (numba types a read-only array apart), so the parts must come back as
    they were built: with writeable copies a first cycle compiled new specialisations and
    its rows moved in the last digits."""
    import io
    import pickle

    class Pickler(pickle.Pickler):
        def reducer_override(self, o):
            if type(o) is np.ndarray and not o.flags.writeable:
                return _read_only, (np.array(o, order="K"),)
            return NotImplemented

    buf = io.BytesIO()
    Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def _receive_parts(sample_case: Case, child, recv) -> bool:
    """Put what :func:`_build_in_child`'s child sent into this process's caches, as if
    :func:`shared_parts` had built it here (this thread's field copy with its kernel
    tables included); False if the child sent nothing (it failed or died)."""
    import pickle

    try:
        payload = recv.recv_bytes()
    except (EOFError, OSError):
        payload = b""
    finally:
        recv.close()
        child.join()
    if not payload:
        return False
    geometry, stage, cached, fld, (flexion, steps) = pickle.loads(payload)
    from adaptive_wear.cycle import add_step_inputs_cache

    add_step_inputs_cache(steps)
    with _CACHE_LOCK:
        for key, value in flexion:
            _FLEXION_CACHE.setdefault(key, value)
    gkey = geometry_key(sample_case)
    fkey = (gkey, *_flexion_range(sample_case))
    with _CACHE_LOCK:
        _lru_put(_GEOMETRY_CACHE, gkey, (geometry, stage))
        _lru_put(_FIELD_CACHE, fkey, cached)
        CACHE_STATS["geometry_builds"] += 1
        CACHE_STATS["field_builds"] += 1
    mine = _THREAD_FIELDS.__dict__.setdefault("fields", OrderedDict())
    _lru_put(mine, fkey, (cached, fld))
    return True


def _kernel_tables(fld) -> None:
    """Build the tables the compiled kernels hang on a femoral field at their first call
    (``contact_kernel.field_grid``: the padded radius table's bounds, several MB), here
    before the pool forks, so that every process reads one inherited copy instead of
    building its own (each building its own cost 10 % a sample, measured in session 6).
    A pure function of the field, so the rows are the same; without the compiled kernels
    nothing is built."""
    try:
        from adaptive_wear import contact_kernel
    except Exception:  # noqa: BLE001 - no numba: the numpy path builds no tables
        return
    grid = getattr(contact_kernel, "field_grid", None)
    if grid is not None and getattr(fld, "_flat", None) is not None:
        grid(fld)


def _warm_imports(plots: bool) -> threading.Thread | None:
    """Import the writers of the final outputs in a thread while the workers compute:
    matplotlib's import took as long as several samples, then on one core."""
    if not plots:
        return None

    def work() -> None:
        try:
            import adaptive_wear.writers.plots  # noqa: F401
            import adaptive_wear.writers.report  # noqa: F401
        except Exception:  # noqa: BLE001 - the outputs import it again and report
            pass

    thread = threading.Thread(target=work, name="sweep-warm-imports", daemon=True)
    thread.start()
    return thread


#: A one-cycle study draws its histogram and tornado plot in a process forked before its
#: samples (:class:`_Figures`: True), or imports the writers in a thread beside the
#: samples and draws them here at the end (False, session 7's way).
FIGURES_IN_CHILD = True


class _Figures:
    """A process forked before a study's samples start that imports the figure writers
    (matplotlib: 1-2 CPU s) while the samples run, then draws the study's histogram and,
    in a child of its own, its tornado plot at the end (issue 15, session 8).

    An import thread in this process ran under this process's GIL, beside the samples'
    Python between their compiled calls; its own process takes that off the samples. The
    figures' files are announced to this process's write observers (the job manifest)
    before they are drawn; the inherited observers are dropped in the child, which would
    write the manifest as it was at the fork. If the child fails, :meth:`draw` says so and
    the caller draws them itself.
    """

    def __init__(self, process, conn):
        self.process, self.conn = process, conn

    @classmethod
    def start(cls, plots: bool) -> _Figures | None:
        """The figure process, or None (no plots, no fork, one CPU, another thread)."""
        if (
            not plots
            or not FIGURES_IN_CHILD
            or START_METHOD != "fork"
            or (os.cpu_count() or 1) < 2
            or threading.active_count() > 1
        ):
            return None
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        mine, theirs = ctx.Pipe()
        try:
            process = ctx.Process(
                target=_serve_figures, args=(theirs, mine), name="sweep-figures", daemon=True
            )
            process.start()
        except Exception:  # noqa: BLE001 - draw here at the end instead
            mine.close()
            theirs.close()
            return None
        theirs.close()
        return cls(process, mine)

    def draw(self, histogram: tuple, tornado: tuple) -> bool:
        """Draw ``plot_histogram(*histogram)`` and ``plot_tornado(*tornado)`` (each a path
        and a dict of keywords) in the figure process; True once both are written."""
        from adaptive_wear.writers.atomic import notify_written

        for path, _ in (histogram, tornado):
            notify_written(Path(path))  # listed before it appears, as an atomic write does
        try:
            self.conn.send((histogram, tornado))
            ok = self.conn.recv() == "ok"
        except (EOFError, OSError):
            ok = False
        self.close()
        return ok

    def close(self) -> None:
        """End the figure process (it exits when its pipe closes)."""
        try:
            self.conn.close()
        except OSError:
            pass
        self.process.join(timeout=10.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()


def _serve_figures(conn, parent_end) -> None:
    """The figure process of :class:`_Figures`."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it ends us
    parent_end.close()
    from adaptive_wear.writers import atomic

    for fn in list(atomic._observers):
        atomic.remove_write_observer(fn)
    try:
        from adaptive_wear.writers import plot_histogram, plot_tornado
    except Exception:  # noqa: BLE001 - the parent draws them (EOF on its pipe)
        return
    try:
        job = conn.recv()
    except (EOFError, OSError):
        return
    (h_path, h_kw), (t_path, t_kw) = job
    try:
        pid = os.fork()  # the two figures at once: the study's last serial seconds
        if pid == 0:
            code = 1
            try:
                plot_tornado(t_path, **t_kw)
                code = 0
            finally:
                os._exit(code)
        plot_histogram(h_path, **h_kw)
        _, status = os.waitpid(pid, 0)
        if os.waitstatus_to_exitcode(status) != 0:
            plot_tornado(t_path, **t_kw)
        conn.send("ok")
    except Exception as e:  # noqa: BLE001 - the parent draws them itself
        try:
            conn.send(("error", _error_text(e)))
        except OSError:  # the parent stopped waiting
            pass


def _run_pool(tasks, case, workers: int, on_record, started=None):
    """started : called once the worker processes exist (threads may start after it)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context(START_METHOD)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futures = {pool.submit(run_sample, t, case): t for t in tasks}
        if started is not None:
            started()
        for fut in as_completed(futures):
            try:
                rec = fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. BrokenProcessPool
                rec = _lost(futures[fut], e)
            on_record(rec)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_shared(tasks, case, workers: int, on_record, started=None):
    """One-cycle samples on ``workers`` processes of which this is one: ``workers - 1``
    forked children and this process, all taking the next sample from one queue.

    This process would otherwise wait for results while the children compute (issue 15):
    computing here too needs one fork fewer for the same number of busy processes. A
    feeder thread hands each child its next sample as soon as it returns one (two in hand
    while the queue is long, one near its end, so that no process waits long for the last
    samples) and records the children's samples; this process records its own. If the
    pool breaks (a child died), its samples in flight are reported lost, as with
    :func:`_run_pool`, and this process runs the rest.

    started : called once the children exist (threads may start after it).
    """
    import multiprocessing
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    queue = deque(tasks)
    lock = threading.Lock()  # the queue, and on_record (journal, progress, done)
    children = workers - 1
    inflight: dict = {}
    broken = threading.Event()
    stop = threading.Event()
    errors: list = []
    pool = ProcessPoolExecutor(max_workers=children, mp_context=multiprocessing.get_context("fork"))

    def take():
        with lock:
            return queue.popleft() if queue else None

    def record(rec):
        with lock:
            on_record(rec)

    def top_up():
        while not broken.is_set():
            with lock:
                depth = 2 if len(queue) > 2 * workers else 1
                if len(inflight) >= depth * children or not queue:
                    return
                task = queue.popleft()
            try:
                inflight[pool.submit(run_sample, task, case)] = task
            except Exception:  # noqa: BLE001 - a broken pool: this process runs it
                broken.set()
                with lock:
                    queue.appendleft(task)

    def feed():
        try:
            _feed()
        except BaseException as e:  # noqa: BLE001 - raised again in this process's thread
            errors.append(e)

    def _feed():
        while inflight and not stop.is_set():
            finished, _ = wait(list(inflight), timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in finished:
                task = inflight.pop(fut)
                try:
                    rec = fut.result()
                except Exception as e:  # noqa: BLE001 - e.g. BrokenProcessPool
                    broken.set()
                    rec = _lost(task, e)
                record(rec)
            top_up()

    feeder = None
    try:
        top_up()  # the first submit forks the children, before any thread of ours starts
        if started is not None:
            started()
        feeder = threading.Thread(target=feed, name="sweep-feeder", daemon=True)
        feeder.start()
        while True:
            task = None if errors else take()
            if task is None:
                feeder.join()
                if errors:
                    raise errors[0]
                task = take()  # put back by a broken pool
                if task is None:
                    break
            record(run_sample(task, case))
    except BaseException:
        stop.set()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


#: How long a study waits for the first worker of a Dask cluster, seconds.
WORKER_WAIT_S = 60.0


#: A Dask scheduler address: ``[scheme://]host:port`` (``tcp``, ``tls``, ``ws``, ``wss``,
#: ``ucx``; host a name, an IPv4 address or a bracketed IPv6 address), or ``inproc://...``.
_ADDRESS_RE = re.compile(
    r"^(?:(?:tcp|tls|ws|wss|ucx)://)?"
    r"(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]{0,251}[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})$"
)


def check_scheduler_address(address: str) -> str:
    """The address, stripped, if it reads as a Dask scheduler URL; else InputError."""
    text = str(address).strip()
    if text.startswith("inproc://") and len(text) > len("inproc://"):
        return text
    m = _ADDRESS_RE.match(text)
    if m is None or not 1 <= int(m.group("port")) <= 65535:
        raise InputError(
            f"{address!r} is not a scheduler address: give tcp://HOST:PORT or HOST:PORT "
            "(e.g. tcp://10.0.0.5:8786)",
            key="--scheduler",
        )
    return text


def _connect(address: str):
    """A client of the scheduler at ``address`` that has at least one worker."""
    client = _dask_client(check_scheduler_address(address))
    try:
        # scatter would wait for ever on a scheduler without workers
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        client.close()
        raise InputError(
            f"the Dask scheduler has no workers after {WORKER_WAIT_S:g} s: start one with "
            f"`dask worker {client.scheduler.address}`",
            key="--scheduler",
        ) from None
    except BaseException:
        client.close()
        raise
    return client


def _dask_client(address: str):
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError(
            "--scheduler needs dask.distributed: pip install 'dask[distributed]' "
            "(or the project's 'dask' extra)",
            key="--scheduler",
        ) from None
    try:
        return Client(address, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(
            f"cannot connect to the Dask scheduler at {address!r}: {e}", key="--scheduler"
        ) from None


def _run_dask(tasks, case, address_or_client, on_record):
    from dask.distributed import as_completed

    own = isinstance(address_or_client, str)
    client = _connect(address_or_client) if own else address_or_client
    try:
        if not own:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise InputError(
                    f"the Dask scheduler has no workers after {WORKER_WAIT_S:g} s",
                    key="--scheduler",
                ) from None
        case_future = client.scatter(case, broadcast=True)
        token = uuid.uuid4().hex[:8]
        futures = {}
        for t in tasks:
            f = client.submit(
                run_sample, t, case_future, key=f"sweep-sample-{t['sample']}-{token}", pure=False
            )
            futures[f.key] = (f, t)
        for fut in as_completed([f for f, _ in futures.values()], loop=client.loop):
            task = futures[fut.key][1]
            try:
                rec = fut.result()
            except Exception as e:  # noqa: BLE001 - a lost worker, a cancelled task
                rec = _lost(task, e)
            fut.release()
            on_record(rec)
    finally:
        if own:
            client.close()


# ---------------------------------------------------------------------------------------
# journal
# ---------------------------------------------------------------------------------------
def _read_journal(path: Path, fingerprint: str) -> dict[int, dict]:
    """Finished samples of an earlier run of the same study; a torn last line is ignored."""
    records: dict[int, dict] = {}
    lines = path.read_text(encoding="utf-8").split("\n")
    if not lines or not lines[0].strip():
        return records
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        raise InputError("not a sweep journal (bad header line)", file=path) from None
    if header.get("type") != "header" or header.get("version") != JOURNAL_VERSION:
        raise InputError("not a sweep journal of this version", file=path)
    if header.get("fingerprint") != fingerprint:
        raise InputError(
            "this journal belongs to a different study (case, seed, mode or varied inputs "
            "changed); use another --out or run without --resume",
            file=path,
        )
    for line in lines[1:]:
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line torn by an interruption: that sample runs again
        if rec.get("type") == "sample":
            records[int(rec["sample"])] = rec
    return records


#: Longest time between two fsyncs of the journal, s. Every line is flushed at once (a
#: killed study loses nothing); fsync, which only matters when the machine itself goes
#: down, was one per sample (3-10 ms of a 0.3 s sample in-process, issue 15). Resume
#: reruns the samples whose lines were lost, and a torn last line is dropped.
JOURNAL_FSYNC_S = 1.0


class _Journal:
    def __init__(self, path: Path, header: dict | None):
        self.path = path
        self.synced = time.monotonic()
        if header is not None:  # a new journal
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(json.dumps(header) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        else:  # append: drop a torn last line first
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                with open(path, "r+b") as fh:
                    fh.truncate(data.rfind(b"\n") + 1)
        self.fh = open(path, "a", encoding="utf-8")
        self.lock = threading.Lock()

    def append(self, rec: dict) -> None:
        line = json.dumps({"type": "sample", **rec}, allow_nan=True)
        with self.lock:
            self.fh.write(line + "\n")
            self.fh.flush()
            now = time.monotonic()
            if now - self.synced >= JOURNAL_FSYNC_S:
                os.fsync(self.fh.fileno())
                self.synced = now

    def close(self) -> None:
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self.fh.close()


# ---------------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------------
def _progress(total: int, initial: int):
    if not sys.stderr.isatty() or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="sample", file=sys.stderr, smoothing=0.1)


def run_sweep(
    plan: SweepPlan,
    out,
    *,
    workers: int | None = None,
    scheduler=None,
    resume: bool = False,
    retry_failed: bool = False,
    law: str | None = None,
) -> dict:
    """Run the study into ``out``; returns the summary (also in ``sweep_summary.json``).

    workers : local processes (default os.cpu_count(); 1 runs in this process)
    scheduler : a Dask scheduler address, or a ``dask.distributed.Client``
    resume : skip samples finished in ``out/sweep_samples.jsonl`` by an earlier run
    retry_failed : with resume, rerun samples recorded as failed
    law : the law of the histogram and tornado plot (default: the case's ``wear.law``)
    """
    t0 = time.perf_counter()
    out = Path(out)
    if retry_failed and not resume:
        raise InputError("--retry-failed needs --resume", key="--retry-failed")
    # connect before anything is written: a bad or unreachable scheduler leaves no folder
    client = _connect(scheduler) if isinstance(scheduler, str) else None
    try:
        return _run_sweep(plan, out, client or scheduler, scheduler, t0, workers=workers,
                          resume=resume, retry_failed=retry_failed, law=law)  # fmt: skip
    finally:
        if client is not None:
            client.close()


def _run_sweep(plan, out, executor, scheduler, t0, *, workers, resume, retry_failed, law):
    case = plan.case
    out.mkdir(parents=True, exist_ok=True)
    law = law or case.section("wear")["law"]
    journal_path = out / JOURNAL
    fingerprint = plan.fingerprint()
    inputs = [plan.inputs(i) for i in range(plan.samples)]

    done: dict[int, dict] = {}
    if resume and journal_path.exists():
        for i, rec in _read_journal(journal_path, fingerprint).items():
            if i >= plan.samples or rec.get("inputs") != inputs[i]:
                continue
            if retry_failed and rec.get("status") != "ok":
                continue
            done[i] = rec
        journal = _Journal(journal_path, None)
    else:
        header = {
            "type": "header",
            "version": JOURNAL_VERSION,
            "fingerprint": fingerprint,
            "case": case.name,
            "case_file": str(case.path),
            "seed": plan.seed,
            "mode": plan.mode,
            "design": plan.design,
            "vary": {v.key: v.dist.text for v in plan.inputs_spec},
        }
        journal = _Journal(journal_path, header)
    skipped = len(done)
    tasks = []
    for i in range(plan.samples):
        if i in done:
            continue
        task = {
            "sample": i,
            "inputs": inputs[i],
            "overrides": plan.overrides(inputs[i]),
            "mode": plan.mode,
            "resume": resume,
        }
        if plan.mode == "run":
            task["folder"] = str(sample_folder(out, i))
        tasks.append(task)

    # with a forking pool the bar (tqdm starts a monitor thread) and the import thread are
    # started once the workers exist
    pool = scheduler is None and min(int(workers or os.cpu_count() or 1), len(tasks)) > 1
    # an in-process one-cycle study starts its bar (tqdm's monitor thread) after _prepare,
    # which forks the first build only while no other thread runs
    late_bar = not pool and scheduler is None and plan.mode == "cycle" and bool(tasks)
    bar = None if pool or late_bar else _progress(plan.samples, skipped)
    warm: list = []
    plots = bool(case.section("output")["plots"])
    figures: list = []  # the figure process of a one-cycle study (_Figures), if any

    def started() -> None:
        nonlocal bar
        bar = _progress(plan.samples, len(done))
        if not figures:
            warm.append(_warm_imports(plots))

    failed_now = [0]

    def on_record(rec: dict) -> None:
        done[rec["sample"]] = rec
        if not rec.get("lost"):
            journal.append(rec)
        if rec["status"] != "ok":
            failed_now[0] += 1
        if bar is not None:
            bar.update(1)
            if failed_now[0]:
                bar.set_postfix(failed=failed_now[0])

    n_workers = int(workers or os.cpu_count() or 1)
    try:
        if scheduler is not None:
            backend = f"dask {scheduler if isinstance(scheduler, str) else 'client'}"
            if tasks:
                _run_dask(tasks, case, executor, on_record)
        else:
            n_workers = max(1, min(n_workers, len(tasks) or 1))
            backend = f"{n_workers} local process" + ("es" if n_workers > 1 else " (in-process)")
            shared = plan.mode == "cycle" and START_METHOD == "fork"
            if tasks and plan.mode == "cycle" and (n_workers == 1 or shared):
                _prepare(case, tasks[0])
            if n_workers == 1:
                if tasks and plan.mode == "cycle" and (os.cpu_count() or 1) > 1:
                    # the writers' imports beside the samples, on the core this study
                    # leaves idle: in a figure process (before the bar's thread starts),
                    # else in a thread (the compiled kernels run without the GIL); not in
                    # run mode, whose samples import the writers themselves
                    figures.append(_Figures.start(plots))
                    if figures[-1] is None:
                        figures.clear()
                        warm.append(_warm_imports(plots))
                if late_bar:
                    bar = _progress(plan.samples, skipped)
                _run_inprocess(tasks, case, on_record)
            elif tasks and shared:
                # the tables the kernels build on the field at their first call were built
                # by _prepare, so the children inherit them (one copy in memory for all
                # processes) whether they fork before or after this process's first sample
                first = 0 if FORK_BEFORE_FIRST_SAMPLE else 1
                _run_inprocess(tasks[:first], case, on_record)
                rest = tasks[first:]
                if rest and PARENT_COMPUTES:
                    # forked before the pool's children: no thread of ours runs yet
                    figures.extend(f for f in [_Figures.start(plots)] if f is not None)
                    _run_shared(rest, case, min(n_workers, len(rest) + 1), on_record,
                                started=started)  # fmt: skip
                elif rest:
                    _run_pool(rest, case, min(n_workers, len(rest)), on_record, started=started)
            elif tasks:
                _run_pool(tasks, case, n_workers, on_record, started=started)
    except BaseException:
        for f in figures:
            f.close()
        raise
    finally:
        journal.close()
        if bar is not None:
            bar.close()

    for thread in warm:
        if thread is not None:
            thread.join()  # concurrent first imports of one module can deadlock
    records = [done[i] for i in range(plan.samples)]
    rows = sweep_rows(plan, records)
    try:
        summary = write_outputs(plan, rows, out, law=law, figures=figures[0] if figures else None)
    finally:
        for f in figures:
            f.close()  # ended already unless write_outputs raised
    summary.update(
        {
            "backend": backend,
            "computed": len(tasks),
            "skipped": skipped,
            "runtime_s": time.perf_counter() - t0,
        }
    )
    from adaptive_wear.writers import write_json_atomic
    from adaptive_wear.writers.report import write_report  # issue 14: report.html

    write_report(out, job="sweep", summary=summary, case=case)
    write_json_atomic(out / "sweep_summary.json", summary)
    return summary


def sweep_rows(plan: SweepPlan, records: list[dict]) -> list[dict]:
    """One row per sample, sorted by sample id: sample, inputs, outputs, status, error."""
    out_keys: list[str] = []
    seen = set()
    for rec in sorted(records, key=lambda r: r["sample"]):
        for k in rec.get("outputs") or {}:
            if k not in seen:
                seen.add(k)
                out_keys.append(k)
    rows = []
    for rec in sorted(records, key=lambda r: r["sample"]):
        row = {"sample": rec["sample"]}
        for k in plan.keys:
            row[k] = rec["inputs"][k]
        outputs = rec.get("outputs") or {}
        for k in out_keys:
            row[k] = outputs.get(k)
        row["status"] = rec["status"]
        row["error"] = rec.get("error") or ""
        rows.append(row)
    return rows


def _law_columns(rows: list[dict]) -> list[str]:
    if not rows:
        return []
    return [k for k in rows[0] if k.endswith("_mm3_per_Mc")]


def _stats(values: np.ndarray) -> dict[str, float | int | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"n": 0, "mean": None, "sd": None, "p05": None, "p50": None, "p95": None}
    p05, p50, p95 = np.percentile(v, [5, 50, 95])
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "sd": float(v.std(ddof=1)) if v.size > 1 else None,
        "p05": float(p05),
        "p50": float(p50),
        "p95": float(p95),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def spearman(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Spearman's rho and its p-value; NaN for a constant input or output or n < 3.

    The p-value is never below what n supports (issue 14): under the null every ordering of
    the n ranks is equally likely, so no two-sided p can be smaller than 2/n! (the observed
    ordering and its reverse); scipy's t approximation gives 6.6e-64 at n = 10 for rho = 1.
    """
    # scipy.stats.spearmanr's arithmetic step for step (average ranks, np.corrcoef, the t
    # statistic, Student's t from scipy.special): the same bits without importing
    # scipy.stats, which took as long as several samples (issue 15)
    from scipy.special import stdtr

    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan, math.nan
    rho = np.corrcoef(np.vstack((average_ranks(x), average_ranks(y))))[1, 0]  # np.float64
    dof = x.size - 2
    with np.errstate(divide="ignore"):
        t = rho * np.sqrt(np.clip(dof / ((rho + 1.0) * (1.0 - rho)), 0.0, None))
    p = float(2.0 * stdtr(dof, -np.abs(t)))
    return float(rho), max(p, min_p_value(x.size))


def average_ranks(a: np.ndarray) -> np.ndarray:
    """Ranks 1..n of a 1-D array, ties given their mean rank (scipy's rankdata 'average')."""
    a = np.asarray(a).ravel()
    sorter = np.argsort(a, kind="mergesort")
    inv = np.empty(sorter.size, dtype=np.intp)
    inv[sorter] = np.arange(sorter.size, dtype=np.intp)
    s = a[sorter]
    first = np.r_[True, s[1:] != s[:-1]]
    dense = first.cumsum()[inv]
    count = np.r_[np.nonzero(first)[0], first.size]
    return 0.5 * (count[dense] + count[dense - 1] + 1)


def min_p_value(n: int) -> float:
    """The smallest two-sided rank-correlation p-value n samples can support: 2 / n!."""
    return 2.0 / math.factorial(n) if n < 171 else 0.0  # 171! overflows a float


def _column(rows, key) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows], float)


def write_outputs(
    plan: SweepPlan, rows: list[dict], out: Path, *, law: str, figures: _Figures | None = None
) -> dict:
    """sweep.csv, summary.csv, sensitivity.csv and the plots; returns the summary dict.

    figures : a :class:`_Figures` process to draw the plots in (else, or if it fails,
        they are drawn here, the tornado plot in a forked child); it is ended either way
    """
    from adaptive_wear.writers import write_csv

    write_csv(out / "sweep.csv", rows)
    ok_rows = [r for r in rows if r["status"] == "ok"]
    laws = _law_columns(ok_rows)
    quantities = laws + [
        q
        for q in ("peak_pressure_MPa", "contact_area_mm2", "volume_loss_mm3")
        if ok_rows and q in ok_rows[0]
    ]
    stats = {q: _stats(_column(ok_rows, q)) for q in quantities}
    write_csv(
        out / "summary.csv",
        [{"quantity": q, **s} for q, s in stats.items()] or [{"quantity": None, "n": 0}],
    )
    sens_rows = []
    sens: dict[str, dict[str, float]] = {}
    for key in plan.keys:
        x = _column(ok_rows, key)
        row = {"input": key, "n": int(np.isfinite(x).sum())}
        pvals = {}
        for col in laws:
            rho, p = spearman(x, _column(ok_rows, col))
            name = col.removesuffix("_mm3_per_Mc")
            row[name] = rho
            pvals[f"{name}_p_value"] = p
            sens.setdefault(name, {})[key] = rho
        row.update(pvals)
        sens_rows.append(row)
    write_csv(out / "sensitivity.csv", sens_rows)

    law_col = f"{law}_mm3_per_Mc"
    plots = []
    if plan.case.section("output")["plots"] and ok_rows and law_col in ok_rows[0]:
        histogram = (
            out / "histogram.png",
            {
                "values": _column(ok_rows, law_col),
                "label": f"{law} wear rate ({RATE_UNITS})",
                "title": f"{plan.case.name}: {law} wear rate",
            },
        )
        tornado_args = (
            out / "tornado.png",
            {
                "names": plan.keys,
                "correlations": [sens[law][k] for k in plan.keys],
                "title": f"{plan.case.name}: inputs vs {law} wear rate (Spearman)",
            },
        )
        drawn, figures = figures is not None and figures.draw(histogram, tornado_args), None
        if not drawn:
            from adaptive_wear.writers import plot_histogram, plot_tornado

            def tornado() -> None:
                plot_tornado(tornado_args[0], **tornado_args[1])

            child = _fork(tornado)  # the two plots at once: the study's last serial seconds
            plot_histogram(histogram[0], **histogram[1])
            _join(child, tornado, [out / "tornado.png"])
        plots = ["histogram.png", "tornado.png"]
    if figures is not None:
        figures.close()
    failed = [r for r in rows if r["status"] != "ok"]
    return {
        "case": plan.case.name,
        "case_file": str(plan.case.path),
        "job": "sweep",
        "mode": plan.mode,
        "design": plan.design,
        "seed": plan.seed,
        "samples": plan.samples,
        "ok": len(ok_rows),
        "failed": len(failed),
        "first_errors": [{"sample": r["sample"], "error": r["error"]} for r in failed[:5]],
        "vary": {v.key: v.dist.text for v in plan.inputs_spec},
        "law": law,
        "statistics": stats,
        "sensitivity": sens,
        "plots": plots,
        "notes": list(plan.notes),
    }


def _fork(work):
    """A forked child process running ``work()``, or None where fork is unavailable, there
    is one CPU or this process runs another thread (a Dask client's, tqdm's monitor: a
    lock one of them holds would stay locked in the child); the caller then runs it itself
    in :func:`_join`."""
    if START_METHOD != "fork" or (os.cpu_count() or 1) < 2 or threading.active_count() > 1:
        return None
    import multiprocessing

    child = multiprocessing.get_context("fork").Process(target=work)
    child.start()
    return child


def _join(child, work, written: list[Path]) -> None:
    """Wait for :func:`_fork`'s child; run ``work()`` here if there was none or it failed
    (an error is then raised here), else announce the files it wrote to this process's
    write observers (the job manifest sees the child's atomic writes only through it)."""
    if child is not None:
        child.join()
    if child is None or child.exitcode != 0:
        work()
        return
    from adaptive_wear.writers.atomic import notify_written

    for path in written:
        if Path(path).exists():
            notify_written(Path(path))


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------
def default_out(case: Case) -> Path:
    from adaptive_wear.run import output_dir

    return output_dir(case, None) / "sweep"

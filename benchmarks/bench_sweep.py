"""Sweep throughput: single-cycle samples of a case per minute against the worker count.

    python benchmarks/bench_sweep.py [--case cases/demo.toml] [--samples 16] [--workers 1 2]
                                     [--scheduler tcp://127.0.0.1:8786]

Each worker count runs a fresh study (same seed, friction and load offset varied) in a
temporary folder and reports the wall time including the start of the worker processes and
the one-off build of the geometry and the femoral field on each worker, and the
steady-state rate (each worker's samples after its first, at their mean time from the
journal, summed over the workers; the in-process row's worker is this process), and the
CPU seconds of the study (this process and its finished children: the workers, the forked
plot). With ``--scheduler`` one more row is measured on that Dask cluster (its workers'
CPU is not counted). The rows of every run are checked to be identical to the first run's.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adaptive_wear import sweep  # noqa: E402
from adaptive_wear.case import load_case  # noqa: E402

VARY = [
    ("simulator.friction", "uniform(0.02, 0.08)"),
    ("simulator.load_offset_ml_mm", "normal(4.4, 0.5)"),
]


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have been waited for."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def one(plan, *, workers=None, scheduler=None) -> dict:
    sweep.clear_worker_cache()
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), _cpu_s()
        s = sweep.run_sweep(plan, tmp, workers=workers, scheduler=scheduler)
        wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
        rows = (Path(tmp) / "sweep.csv").read_text()
        recs = [json.loads(x) for x in (Path(tmp) / sweep.JOURNAL).read_text().splitlines()[1:]]
    busy = sum(r["runtime_s"] for r in recs)
    # steady state: each worker's samples after its first (which builds the geometry and
    # loads the kernel), at the mean time of those; workers summed
    by_worker: dict[str, list[float]] = {}
    for r in recs:
        by_worker.setdefault(r["worker"], []).append(r["runtime_s"])
    steady = sum(len(t) - 1 for t in by_worker.values()) and sum(
        60.0 * (len(t) - 1) / sum(t[1:]) for t in by_worker.values() if len(t) > 1
    )
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "per_min": 60.0 * plan.samples / wall,
        "steady_per_min": steady,
        "cpu_s_per_sample": busy / len(recs),
        "ok": s["ok"],
        "rows": rows,
        "backend": s["backend"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(ROOT / "cases" / "demo.toml"))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--scheduler", default=None)
    args = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    case = load_case(args.case)
    plan = sweep.build_plan(case, vary=VARY, samples=args.samples, seed=0)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"case {case.name} ({args.case}), {plan.samples} single-cycle samples, "
        f"{os.cpu_count()} CPUs, load average before: {load}"
    )
    print(
        f"{'backend':<28}{'wall s':>9}{'CPU s':>8}{'samples/min':>13}{'steady/min':>12}"
        f"{'s/sample (worker)':>19}{'ok':>5}"
    )
    first = None
    runs = [{"workers": w} for w in args.workers]
    if args.scheduler:
        runs.append({"scheduler": args.scheduler})
    for kw in runs:
        r = one(plan, **kw)
        same = (
            "" if first is None else ("  rows identical" if r["rows"] == first else "  ROWS DIFFER")
        )
        first = first or r["rows"]
        print(
            f"{r['backend']:<28}{r['wall_s']:>9.1f}{r['cpu_s']:>8.1f}{r['per_min']:>13.1f}"
            f"{r['steady_per_min']:>12.1f}{r['cpu_s_per_sample']:>19.2f}{r['ok']:>5}{same}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

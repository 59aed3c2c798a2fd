"""Issue 15's table in one run: seconds per cycle, old code against new, side by side.

The machine is shared and noisy, so every figure that is compared is measured in the same
run, old and new alternating (each in a fresh process, median of ``--repeats``):

- ``old``: the code of the commit before issue 15 (``BASELINE``), extracted with
  ``git archive`` into a temporary folder and run from there (its own cases too);
- ``numpy``: today's code on its numpy reference path (``ADAPTIVE_WEAR_NUMBA=0``);
- ``new``: today's code (compiled contact kernel, band culling).

Per articular node count and control mode: the cycle time (``CycleModel.run``: solver plus
the wear integrals of every law), the solver's share of it (``CycleSolver.run``), iterations
per step, contact evaluations per cycle and the peak memory (max RSS) of the process. Then
the sweep throughput (single-cycle samples per minute of ``sweep`` on 2 workers, old and
new) and the wall time of ``adaptive-wear corroborate cases/library`` (new only; ``--skip-
corroborate`` leaves it out).

    python benchmarks/bench_speed.py                  # 2.5k, 10k, 40k nodes
    python benchmarks/bench_speed.py --quick          # 2.5k and 10k, no 40k
    python benchmarks/bench_speed.py --sizes 10k --repeats 5 --skip-sweep

The first ``new`` run of a fresh checkout compiles the kernel (a few seconds, cached on disk
afterwards): a warm-up child runs first and is not counted.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The last commit before issue 15's changes (the "old" code of the table).
BASELINE = "61dffc7"
#: insert edge length (mm) -> about 2.5k, 10k and 40k articular nodes on the demo insert
EDGES = {"2.5k": 1.18, "10k": 0.58, "40k": 0.29}
CASES = {"displacement": "cases/demo.toml", "force": "cases/demo_force.toml"}

#: Issue 15's own measurement of the old code (``bench_cycle.py --quick``, seconds per
#: cycle; ``bench_sweep.py``'s 2-process row, samples per minute) and its targets. The
#: issue asks to compare ratios measured in one run because the machine is noisy; its
#: targets are therefore checked as ratios: new <= target on the issue's machine when
#: old / new (this run) >= the issue's old figure / target.
ISSUE_OLD_S = {("displacement", "10k"): 0.61, ("force", "10k"): 1.15}
ISSUE_OLD_SWEEP_PER_MIN = 270.0
TARGET_S = {
    ("displacement", "10k"): 0.15,
    ("force", "10k"): 0.25,
    ("displacement", "40k"): 0.6,
    ("force", "40k"): 0.6,
}
TARGET_SWEEP_PER_MIN = 600.0
TARGET_CORROBORATE_S = 10.0

CHILD = r"""
import json, resource, sys, time
import numpy as np
from adaptive_wear import simulator
from adaptive_wear.case import load_case, with_overrides
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry

solver_s = []
solver_cpu_s = []
evaluations = [0]
run, evaluate = simulator.CycleSolver.run, simulator.CycleSolver._evaluate

# a tree with the compiled step loop counts its own evaluations (CycleSolver.evaluations:
# the loop's, _evaluate's and the contact starts'); an instrumented _evaluate would switch
# that loop off, so only older trees count through it
own_count = hasattr(simulator.CycleSolver, "_loop_ready")

def timed_run(self, *a, **k):
    t, c = time.perf_counter(), time.process_time()
    before = self.evaluations if own_count else 0
    out = run(self, *a, **k)
    solver_s.append(time.perf_counter() - t)
    solver_cpu_s.append(time.process_time() - c)
    if own_count:
        evaluations[0] += self.evaluations - before
    return out

def counted(self, *a, **k):
    evaluations[0] += 1
    return evaluate(self, *a, **k)

simulator.CycleSolver.run = timed_run
if not own_count:
    simulator.CycleSolver._evaluate = counted
edge = {"geometry.insert.edge_length_mm": float(sys.argv[2])}
case = with_overrides(load_case(sys.argv[1]), edge)
geometry = build_geometry(case)
model = CycleModel(case, geometry)
args = (geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
outcome = model.run(*args)  # warm-up (first call: compiled code loaded, caches filled)
solver_s.clear()
solver_cpu_s.clear()
evaluations[0] = 0
times, cpu = [], []
for _ in range(int(sys.argv[3])):
    t, c = time.perf_counter(), time.process_time()
    outcome = model.run(*args)
    times.append(time.perf_counter() - t)
    cpu.append(time.process_time() - c)
print(json.dumps({
    "articular_nodes": int(len(geometry.articular_nodes)),
    "steps": int(model.inputs.n_steps),
    "cycle_s": float(np.median(times)),
    "solver_s": float(np.median(solver_s)),
    "cycle_cpu_s": float(np.median(cpu)),
    "solver_cpu_s": float(np.median(solver_cpu_s)),
    "iterations_per_step": float(outcome.result.iterations.mean()),
    "evaluations": evaluations[0] / len(times),
    "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    "rates": {k: v["volume_mm3_per_Mc"] for k, v in outcome.rates.items()},
}))
"""


def extract_baseline(commit: str, folder: Path) -> Path:
    """The package, meshing, cases and benchmarks of ``commit`` under ``folder``."""
    archive = subprocess.run(
        ["git", "archive", commit, "adaptive_wear", "meshing", "cases", "benchmarks"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def child_env(tree: Path, *, numba: bool = True) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    if not numba:
        env["ADAPTIVE_WEAR_NUMBA"] = "0"
    return env


def measure(tree: Path, case: str, edge: float, repeats: int, *, numba: bool = True) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(tree / case), str(edge), str(repeats)],
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
        env=child_env(tree, numba=numba),
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def sweep_rate(tree: Path, samples: int) -> dict:
    """``tree``'s own bench_sweep.py as the README ran it when the issue was filed (1 and
    then 2 workers): the 2-worker row's whole-study samples per minute (start-up and
    outputs included) and, where that version reports it, the steady state (each worker's
    samples after its first). Columns are read by their headings: the old script has no
    CPU or steady-state column."""
    out = subprocess.run(
        [sys.executable, str(tree / "benchmarks" / "bench_sweep.py"), "--samples", str(samples)],
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
        env=child_env(tree),
    )
    return sweep_row(out.stdout)


def sweep_row(stdout: str) -> dict:
    """The last row of a bench_sweep.py table, read by its headings (columns are separated
    by at least two spaces; the old script's have no CPU or steady-state column)."""
    lines = [x for x in stdout.splitlines() if x.strip()]
    heading = re.split(r"\s{2,}", next(x for x in lines if x.startswith("backend")).strip())
    row = re.split(r"\s{2,}", lines[-1].strip())
    values = dict(zip(heading, row, strict=False))  # a row may end in "rows identical"
    steady = values.get("steady/min")
    return {
        "per_min": float(values["samples/min"]),
        "steady_per_min": None if steady is None else float(steady),
    }


def corroborate_s(tree: Path) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "adaptive_wear", "corroborate", "cases/library", "--out", tmp],
            capture_output=True,
            cwd=tree,
            env=child_env(tree),
        )
        return time.perf_counter() - t


def worst_rate_difference(a: dict, b: dict) -> float:
    return max(abs(a[k] - b[k]) / abs(b[k]) for k in b if k in a and b[k])


def target_rows(rows: dict, sweep, corroborate_wall_s, *, sweep_samples: int) -> list[dict]:
    """Issue 15's targets against this run, as ratios to the old code measured beside.

    The issue measured the old code at ``ISSUE_OLD_S`` (10k nodes only). A target t is met
    when old / new in this run is at least issue_old / t: the new code would then take at
    most t where the old code took the issue's figure. The 40k targets use the 10k row's
    machine factor of the same control mode (old s now / the issue's old s): assumed, not
    measured by the issue, that the machine is as much slower at 40k as at 10k. The
    verdict takes the smaller of the wall and the CPU ratio."""
    out = []
    for (mode, size), target in TARGET_S.items():
        if (mode, size) not in rows or (mode, "10k") not in rows:
            continue
        r_old, r_new = rows[mode, size]
        issue_old_10k = ISSUE_OLD_S[mode, "10k"]
        factor = rows[mode, "10k"][0]["cycle_s"] / issue_old_10k  # this machine / the issue's
        issue_old = r_old["cycle_s"] / factor
        wall = r_old["cycle_s"] / r_new["cycle_s"]
        cpu = r_old["cycle_cpu_s"] / r_new["cycle_cpu_s"]
        out.append(
            {
                "target": f"{size} {mode} <= {target:g} s",
                "issue_old": f"{issue_old:.2f} s" + ("" if size == "10k" else " (est.)"),
                "needed": issue_old / target,
                "wall": wall,
                "cpu": cpu,
                "now": f"{r_new['cycle_s']:.3f} s",
                "scaled": f"{r_new['cycle_s'] / factor:.3f} s",
                "met": min(wall, cpu) >= issue_old / target,
            }
        )
    if sweep is not None:
        s_old, s_new = sweep
        factor = ISSUE_OLD_SWEEP_PER_MIN / s_old["per_min"]
        ratio = s_new["per_min"] / s_old["per_min"]
        needed = TARGET_SWEEP_PER_MIN / ISSUE_OLD_SWEEP_PER_MIN
        out.append(
            {
                "target": f"sweep ({sweep_samples} samples) >= {TARGET_SWEEP_PER_MIN:g}/min",
                "issue_old": f"{ISSUE_OLD_SWEEP_PER_MIN:g}/min",
                "needed": needed,
                "wall": ratio,
                "cpu": None,
                "now": f"{s_new['per_min']:.0f}/min",
                "scaled": f"{s_new['per_min'] * factor:.0f}/min",
                "met": ratio >= needed,
            }
        )
    if corroborate_wall_s is not None:
        # the issue gives no old figure: here against 10 s, and on the issue's machine
        # through the displacement 10k row's machine factor (estimated, as at 40k)
        key = ("displacement", "10k")
        factor = rows[key][0]["cycle_s"] / ISSUE_OLD_S[key] if key in rows else None
        scaled = None if factor is None else corroborate_wall_s / factor
        out.append(
            {
                "target": f"cold corroborate <= {TARGET_CORROBORATE_S:g} s",
                "issue_old": "-",
                "needed": None,
                "wall": None,
                "cpu": None,
                "now": f"{corroborate_wall_s:.1f} s",
                "scaled": "-" if scaled is None else f"{scaled:.1f} s (est.)",
                "met": corroborate_wall_s <= TARGET_CORROBORATE_S,
                "met_scaled": None if scaled is None else scaled <= TARGET_CORROBORATE_S,
            }
        )
    return out


def _verdict(row: dict) -> str:
    here = "yes" if row["met"] else "no"
    if row.get("met_scaled") is None:
        return here
    return f"{'yes' if row['met_scaled'] else 'no'} (est.); here {here}"


def print_targets(rows: dict, sweep, corroborate_wall_s, *, sweep_samples: int) -> None:
    table = target_rows(rows, sweep, corroborate_wall_s, sweep_samples=sweep_samples)
    if not table:
        return
    print()
    print(
        "| target | old, issue's machine | old/new needed | old/new wall | old/new CPU "
        "| new here | new on the issue's machine | met |"
    )
    print("|---|---|---|---|---|---|---|---|")

    def ratio(x):
        return "-" if x is None else f"{x:.2f}"

    for r in table:
        print(
            f"| {r['target']} | {r['issue_old']} | {ratio(r['needed'])} | {ratio(r['wall'])} "
            f"| {ratio(r['cpu'])} | {r['now']} | {r['scaled']} | {_verdict(r)} |"
        )
    print(
        "old/new needed: the issue's old figure over the target; new on the issue's machine: "
        "new x (the issue's old figure / old here)"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 40k mesh")
    ap.add_argument("--sizes", nargs="+", choices=list(EDGES), default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE, help="commit of the old code")
    ap.add_argument("--no-numpy", action="store_true", help="skip the numpy reference rows")
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--skip-corroborate", action="store_true")
    ap.add_argument("--sweep-samples", type=int, default=16)
    args = ap.parse_args(argv)
    sizes = args.sizes or [k for k in EDGES if not (args.quick and k == "40k")]
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"old = {args.baseline}, {os.cpu_count()} CPUs, load average before: {load}")
    with tempfile.TemporaryDirectory() as tmp:
        old = extract_baseline(args.baseline, Path(tmp))
        measure(ROOT, CASES["displacement"], EDGES["2.5k"], 1)  # compile / load the kernel
        print(
            "| control | nodes | old s | numpy s | new s | old/new | old/new CPU "
            "| new solver s | it/step old/new | evals old/new | peak MB old/new | rates |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        rows: dict[tuple[str, str], tuple[dict, dict]] = {}
        for mode, case in CASES.items():
            for size in sizes:
                edge = EDGES[size]
                r_old = measure(old, case, edge, args.repeats)
                r_new = measure(ROOT, case, edge, args.repeats)
                rows[mode, size] = (r_old, r_new)
                r_np = None
                if not args.no_numpy:
                    r_np = measure(ROOT, case, edge, args.repeats, numba=False)
                diff = worst_rate_difference(r_new["rates"], r_old["rates"])
                np_s = "-" if r_np is None else f"{r_np['cycle_s']:.3f}"
                print(
                    f"| {mode} | {r_new['articular_nodes']} | {r_old['cycle_s']:.3f} | {np_s} "
                    f"| {r_new['cycle_s']:.3f} | {r_old['cycle_s'] / r_new['cycle_s']:.2f} "
                    f"| {r_old['cycle_cpu_s'] / r_new['cycle_cpu_s']:.2f} "
                    f"| {r_new['solver_s']:.3f} "
                    f"| {r_old['iterations_per_step']:.2f}/{r_new['iterations_per_step']:.2f} "
                    f"| {r_old['evaluations']:.0f}/{r_new['evaluations']:.0f} "
                    f"| {r_old['peak_rss_MB']:.0f}/{r_new['peak_rss_MB']:.0f} "
                    f"| {diff:.1e} |",
                    flush=True,
                )
        print(
            "s: wall seconds per cycle (median); CPU: the ratio of process CPU times, less "
            "sensitive to a loaded machine; rates: largest relative difference of any law's "
            "rate, new against old"
        )
        sweep = corroborate = None
        if not args.skip_sweep:
            sweep = (sweep_rate(old, args.sweep_samples), sweep_rate(ROOT, args.sweep_samples))
            s_old, s_new = sweep
            steady = (
                ""
                if s_old["steady_per_min"] is None
                else f"old {s_old['steady_per_min']:.0f}/min, "
            )
            print(
                f"sweep, demo, {args.sweep_samples} single-cycle samples, 2 workers (after a "
                f"1-worker run, as bench_sweep.py runs by default), whole study (start-up and "
                f"outputs included): old {s_old['per_min']:.0f}/min, new "
                f"{s_new['per_min']:.0f}/min; steady state: {steady}new "
                f"{s_new['steady_per_min']:.0f}/min",
                flush=True,
            )
        if not args.skip_corroborate:
            corroborate = corroborate_s(ROOT)
            print(f"corroborate cases/library (new): {corroborate:.1f} s wall")
        print_targets(rows, sweep, corroborate, sweep_samples=args.sweep_samples)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"load average after: {load}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

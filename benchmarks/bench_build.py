"""``build_geometry`` and ``CycleModel`` construction, before and after, side by side.

    python benchmarks/bench_build.py [--baseline 7822100] [--commit HEAD] [--rounds 2]
                                     [case.toml ...]

Two trees are extracted with ``git archive``: ``new`` is ``--commit``, ``old`` the same
commit with the files of the geometry and model-construction work (``BUILD_FILES``, issue
15 sessions 6 and 7) taken from ``--baseline``, so the comparison isolates that work. Per tree and
round one fresh process (alternating old, new) imports the package, then per case: the
first build and model of the process; three fresh builds and models with the session's
caches cleared (cold: the femoral field and footprint cast again); two with them (warm).
Wall and CPU seconds (``time.process_time``: the process's threads, embree's included),
minimum over the repetitions and rounds. The machine is shared: compare CPU times.
Default cases: the demo and four library cases (curved, UKA, conforming, flat).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD_FILES = [
    "meshing/thickness.py",
    "meshing/parametric.py",
    "meshing/surface.py",
    "meshing/raycast.py",  # session 7: the cast's copies
    "meshing/articular.py",  # session 7: unique_ints
    "adaptive_wear/splines.py",  # session 7: the profiles' interpolants (absent before)
    "adaptive_wear/geometry.py",
    "adaptive_wear/foundation.py",
    "adaptive_wear/cycle.py",
    "adaptive_wear/profiles.py",
]
CASES = [
    "cases/demo.toml",
    "cases/library/dreyer2023_iso.toml",
    "cases/library/kretzer2011_uka_fixed_lateral.toml",
    "cases/library/reinders2014_stable.toml",
    "cases/library/family_dc_flat.toml",
]

CHILD = r"""
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from adaptive_wear.case import load_case
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear import cycle
from meshing import parametric
out = {"import": [time.perf_counter() - t0, time.process_time() - c0]}

def clear():
    getattr(cycle, "_FIELDS", {}).clear()
    getattr(cycle, "_STEP_INPUTS", {}).clear()
    getattr(parametric._footprint_triangulation, "cache_clear", lambda: None)()

def one(case):
    w0, c0 = time.perf_counter(), time.process_time()
    g = build_geometry(case)
    w1, c1 = time.perf_counter(), time.process_time()
    CycleModel(case, g)
    w2, c2 = time.perf_counter(), time.process_time()
    return [w1 - w0, c1 - c0, w2 - w1, c2 - c1]

for path in sys.argv[1:]:
    case = load_case(path)
    clear()
    first = one(case)
    cold = []
    for _ in range(3):
        clear()
        cold.append(one(case))
    warm = [one(case) for _ in range(2)]
    out[path] = {"first": first, "cold": cold, "warm": warm}
print(json.dumps(out))
"""


def extract(commit: str, dest: Path, baseline: str | None) -> None:
    dest.mkdir(parents=True)
    tar = subprocess.run(["git", "archive", commit], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar.stdout, check=True)
    if baseline:
        for f in BUILD_FILES:
            old = subprocess.run(["git", "show", f"{baseline}:{f}"], cwd=ROOT, capture_output=True)
            if old.returncode:  # a file the baseline did not have
                (dest / f).unlink(missing_ok=True)
            else:
                (dest / f).write_bytes(old.stdout)


def run_tree(tree: Path, cases: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    paths = [str(tree / c) if not Path(c).is_absolute() else c for c in cases]
    out = subprocess.run(
        [sys.executable, "-c", CHILD, *paths], cwd=tree, env=env, capture_output=True, text=True
    )
    if out.returncode:
        raise RuntimeError(out.stderr)
    data = json.loads(out.stdout)
    return {Path(k).name if k != "import" else k: v for k, v in data.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=CASES)
    ap.add_argument("--baseline", default="7822100")
    ap.add_argument("--commit", default="HEAD")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old, new = Path(tmp) / "old", Path(tmp) / "new"
        extract(args.commit, old, args.baseline)
        extract(args.commit, new, None)
        runs = {"old": [], "new": []}
        for _ in range(args.rounds):
            for name, tree in (("old", old), ("new", new)):
                runs[name].append(run_tree(tree, args.cases))
    print(f"load average {os.getloadavg()[0]:.1f}; seconds, minimum over repetitions and rounds")
    print(
        "| case | build wall old / new | build CPU old / new | CycleModel wall old / new "
        "| CycleModel CPU old / new | warm build / CycleModel CPU new | first build CPU old / new |"
    )
    print("|---|---|---|---|---|---|---|")
    for case in runs["old"][0]:
        if case == "import":
            continue

        def best(name, kind, k, case=case):
            rows = [r[case][kind] for r in runs[name]]
            rows = [x for r in rows for x in (r if kind != "first" else [r])]
            return min(x[k] for x in rows)

        cells = [f"{best('old', 'cold', k):.3f} / {best('new', 'cold', k):.3f}" for k in range(4)]
        cells.append(f"{best('new', 'warm', 1):.3f} / {best('new', 'warm', 3):.3f}")
        cells.append(f"{best('old', 'first', 1):.3f} / {best('new', 'first', 1):.3f}")
        print(f"| {case.removesuffix('.toml')} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

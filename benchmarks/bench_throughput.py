"""Throughput of ``sweep`` and ``corroborate`` before and after issue 15, side by side.

    python benchmarks/bench_throughput.py [--samples 48] [--skip-corroborate]
                                          [--baseline 8a9f35d] [--commit HEAD]

Two trees are extracted with ``git archive``: ``new`` is ``--commit``; ``old`` is the same
commit with the files of the throughput work (``THROUGHPUT_FILES``) taken from
``--baseline``, so the comparison isolates this work from the cycle's own speed-ups
(``8a9f35d``: before the second throughput session; ``d99eda1``: before the first, which
knows only sweep.py, corroborate.py and run.py: give ``--files 3``; ``ddc6cac``: before
the third; ``7822100``: before the fourth, session 6; ``aed8a9d``: before the fifth,
session 7). Each tree first runs a 2-sample
sweep and a one-case corroborate of a virtual-ligament case that compile its numba
kernels into the tree's cache (not timed). Then, one fresh process per figure:

- ``sweep`` of the demo, ``--samples`` single-cycle samples (friction and load offset
  varied, seed 0), 1 and 2 workers: wall time of the whole command (interpreter start,
  worker start, geometry builds, outputs and plots) and the CPU time of the process and its
  workers; samples/min = samples / wall;
- ``corroborate cases/library`` cold (fresh output folder) and warm (the same folder
  again: with the result cache every case comes from it; the old code reruns them).

Every ``sweep.csv`` is compared byte for byte with the first one, every
``corroboration.csv`` with the old cold one. The machine is shared: the load average is
printed, and the CPU-time ratio is the steadier figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THROUGHPUT_FILES = (
    "adaptive_wear/sweep.py",
    "adaptive_wear/corroborate.py",
    "adaptive_wear/run.py",
    # second session: the panel figure, report.html's geometry warnings, software versions,
    # the VTK files' zlib level
    "adaptive_wear/writers/plots.py",
    "adaptive_wear/writers/report.py",
    "adaptive_wear/outdir.py",
    "adaptive_wear/writers/vtp.py",
    "adaptive_wear/writers/vtu.py",
    # third session: --case-meshes
    "adaptive_wear/cli.py",
    "adaptive_wear/commands.py",
    "adaptive_wear/api.py",
    # fourth (issue 15, session 6): CSVs without pandas
    "adaptive_wear/writers/tables.py",
    # fifth (issue 15, session 7): one fsync per atomic write (plots.py: the text renderer)
    "adaptive_wear/writers/atomic.py",
)
VARY = [
    "--vary",
    "simulator.friction=uniform(0.02, 0.08)",
    "--vary",
    "simulator.load_offset_ml_mm=normal(4.4, 0.5)",
]


def extract(commit: str, folder: Path, *, baseline: str | None = None, files=None) -> Path:
    folder.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "archive", commit, "adaptive_wear", "meshing", "cases"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    for name in (files or THROUGHPUT_FILES) if baseline else ():
        text = subprocess.run(
            ["git", "show", f"{baseline}:{name}"], cwd=ROOT, check=True, capture_output=True
        ).stdout
        (folder / name).write_bytes(text)
    return folder


def timed(tree: Path, args: list[str]) -> dict:
    """Run ``python -m adaptive_wear ARGS`` from ``tree``: wall s, CPU s (with workers)."""
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "adaptive_wear", *args],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    # exit 1 is a study with a failed case; a traceback is the command itself failing
    if p.returncode not in (0, 1) or "Traceback" in p.stderr:
        raise RuntimeError(f"{args} in {tree} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": cpu}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=48)
    ap.add_argument("--baseline", default="8a9f35d")
    ap.add_argument(
        "--files", type=int, default=len(THROUGHPUT_FILES),
        help="take the first N of THROUGHPUT_FILES from the baseline",
    )  # fmt: skip
    ap.add_argument("--commit", default="HEAD")
    ap.add_argument("--skip-corroborate", action="store_true")
    ap.add_argument("--keep", default=None, help="work in this folder and keep it")
    ap.add_argument("--trees", nargs="+", default=["old", "new"], choices=["old", "new"])
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument(
        "--old-warm",
        action="store_true",
        help="also rerun the old corroborate (it has no cache: the same work as cold)",
    )
    args = ap.parse_args(argv)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"{os.cpu_count()} CPUs, load average before: {load}")
    with tempfile.TemporaryDirectory(prefix="bench_throughput_") as scratch:
        tmp = Path(args.keep) if args.keep else Path(scratch)
        trees = {}
        for name in args.trees:
            folder = tmp / name
            if not (folder / "adaptive_wear").is_dir():  # --keep: reuse a tree (its numba cache)
                extract(
                    args.commit,
                    folder,
                    baseline=args.baseline if name == "old" else None,
                    files=THROUGHPUT_FILES[: args.files],
                )
            trees[name] = folder
        for name, tree in trees.items():  # numba compiles into the tree's cache: not timed
            timed(tree, ["sweep", "cases/demo.toml", *VARY, "--samples", "2", "--workers",
                         "1", "--out", str(tmp / f"warmup_{name}")])  # fmt: skip
            # the ligament kernels too: else the first cold corroborate compiles them
            timed(tree, ["corroborate", "cases/library/reinders2014_stable.toml", "--workers",
                         "1", "--out", str(tmp / f"warmup_corr_{name}")])  # fmt: skip
        rows = []
        first_csv = None
        for workers in () if args.skip_sweep else (1, 2):
            for name, tree in trees.items():
                out = tmp / f"sweep_{name}_{workers}"
                r = timed(tree, ["sweep", "cases/demo.toml", *VARY, "--samples",
                                 str(args.samples), "--seed", "0", "--workers", str(workers),
                                 "--out", str(out)])  # fmt: skip
                text = (out / "sweep.csv").read_text()
                first_csv = first_csv or text
                r["steady"] = steady_rate(out / "sweep_samples.jsonl")
                r.update(
                    what=f"sweep {args.samples} samples, {workers} worker(s)",
                    tree=name,
                    rate=60.0 * args.samples / r["wall_s"],
                    same="identical" if text == first_csv else "DIFFERS",
                )
                rows.append(r)
                print_row(r)
        if not args.skip_corroborate:
            ref = None
            for name, tree in trees.items():
                out = tmp / f"corr_{name}"
                if out.exists():
                    shutil.rmtree(out)
                for run in ("cold", "warm") if name == "new" or args.old_warm else ("cold",):
                    r = timed(tree, ["corroborate", "cases/library", "--out", str(out)])
                    text = (out / "corroboration.csv").read_text()
                    ref = ref or text
                    r.update(
                        what=f"corroborate cases/library, {run}",
                        tree=name,
                        rate=None,
                        same="identical" if text == ref else "DIFFERS",
                    )
                    rows.append(r)
                    print_row(r)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"load average after: {load}")
    return 0


def steady_rate(journal: Path) -> float:
    """Samples per minute once the workers run: each worker's samples after its first (at
    their mean time from the journal), summed over the workers."""
    by_worker: dict[str, list[float]] = {}
    for line in journal.read_text().splitlines()[1:]:
        rec = json.loads(line)
        by_worker.setdefault(rec["worker"], []).append(rec["runtime_s"])
    return sum(60.0 * (len(t) - 1) / sum(t[1:]) for t in by_worker.values() if len(t) > 1)


def print_row(r: dict) -> None:
    rate = "" if r["rate"] is None else f"{r['rate']:8.1f}/min"
    if r.get("steady"):
        rate += f" (steady {r['steady']:.0f}/min)"
    print(
        f"{r['what']:<40}{r['tree']:>4}{r['wall_s']:>9.1f} s wall{r['cpu_s']:>9.1f} s CPU"
        f"{rate:>32}  {r['same']}",
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())

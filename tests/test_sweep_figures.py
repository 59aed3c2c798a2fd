"""A one-cycle study's figures drawn in a process forked before its samples (issue 15,
session 8): the study's own process never imports matplotlib, the figures are the ones it
would have drawn itself (byte for byte), they are in the job manifest and the report, a
figure process that fails leaves the drawing to the study, and none outlives a study
that stops."""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SWEEP_VARY, coarse_demo_file, no_other_threads

from adaptive_wear import cli, sweep
from adaptive_wear.case import load_case

pytestmark = pytest.mark.skipif(
    sweep.START_METHOD != "fork" or (os.cpu_count() or 1) < 2,
    reason="the figure process is forked only where fork is used and there are 2 CPUs",
)

FIGURES = ("histogram.png", "tornado.png")


@pytest.fixture(scope="module")
def case_file(tmp_path_factory):
    return coarse_demo_file(tmp_path_factory.mktemp("case"), steps=40)


def _args(case_file, out, workers):
    vary = [x for key, dist in SWEEP_VARY for x in ("--vary", f"{key}={dist}")]
    return ["sweep", str(case_file), "--samples", "4", "--seed", "2", "--workers",
            str(workers), *vary, "--out", str(out)]  # fmt: skip


def _here(case_file, out, workers, monkeypatch, capsys, **flags):
    for name, value in flags.items():
        monkeypatch.setattr(sweep, name, value)
    sweep.clear_worker_cache()
    assert cli.main(_args(case_file, out, workers)) == 0
    capsys.readouterr()
    return {n: (Path(out) / n).read_bytes() for n in (*FIGURES, "sweep.csv")}


@pytest.fixture(scope="module")
def drawn_here(case_file, tmp_path_factory):
    """The figures of the study drawn in its own process (session 7's way)."""
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(sweep, "FIGURES_IN_CHILD", False)
        out = tmp_path_factory.mktemp("here")
        sweep.clear_worker_cache()
        assert cli.main(_args(case_file, out, 2)) == 0
    finally:
        mp.undo()
    return {n: (out / n).read_bytes() for n in (*FIGURES, "sweep.csv")}


@pytest.mark.parametrize("workers", [1, 2])
def test_figures_drawn_in_their_own_process(case_file, drawn_here, tmp_path, workers):
    """In a fresh process: the study draws its figures without importing matplotlib, they
    are byte for byte the ones drawn in the study's process, listed in the manifest and
    embedded in the report."""
    out = tmp_path / "out"
    script = (
        "import sys, json\n"
        "from adaptive_wear import cli\n"
        f"code = cli.main({_args(case_file, out, workers)!r})\n"
        "print(json.dumps({'code': code, 'mpl': 'matplotlib' in sys.modules}))\n"
    )
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got == {"code": 0, "mpl": False}
    for name in (*FIGURES, "sweep.csv"):
        assert (out / name).read_bytes() == drawn_here[name], name
    files = json.loads((out / "manifest.json").read_text())["files"]
    assert all(n in files for n in FIGURES)
    report = (out / "report.html").read_text()
    assert all(f'alt="{n}"' in report for n in FIGURES)


def test_a_figure_process_that_fails_leaves_the_drawing_to_the_study(
    case_file, drawn_here, tmp_path, monkeypatch, capsys
):
    no_other_threads()
    started = []
    real = sweep._Figures.start
    monkeypatch.setattr(
        sweep._Figures,
        "start",
        staticmethod(lambda plots: started.append(real(plots)) or started[-1]),
    )
    monkeypatch.setattr(sweep, "_serve_figures", lambda conn, parent_end: os._exit(3))
    got = _here(case_file, tmp_path / "a", 2, monkeypatch, capsys)
    assert got == drawn_here
    assert not multiprocessing.active_children()

    def raises(conn, parent_end):
        parent_end.close()
        conn.recv()
        conn.send(("error", "RuntimeError: drawing failed"))

    monkeypatch.setattr(sweep, "_serve_figures", raises)
    assert _here(case_file, tmp_path / "b", 2, monkeypatch, capsys) == drawn_here
    assert not multiprocessing.active_children()
    assert len(started) == 2 and all(f is not None for f in started)  # both were forked


def test_no_figure_process_outlives_a_study_that_stops(case_file, tmp_path, monkeypatch):
    no_other_threads()
    started = []
    real = sweep._Figures.start

    def spy(plots):
        started.append(real(plots))
        return started[-1]

    def stops(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep._Figures, "start", staticmethod(spy))
    monkeypatch.setattr(sweep, "_run_shared", stops)
    plan = sweep.build_plan(load_case(case_file), vary=SWEEP_VARY, samples=3, seed=1)
    sweep.clear_worker_cache()
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(plan, tmp_path / "x", workers=2)
    assert len(started) == 1 and started[0] is not None
    assert not started[0].process.is_alive()
    assert not multiprocessing.active_children()
    assert not any((tmp_path / "x" / n).exists() for n in FIGURES)

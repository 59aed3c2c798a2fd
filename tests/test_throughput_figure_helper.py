"""The figure helper of a parallel corroborate (issue 15, session 8).

``corroborate.FigureHelper``: a process forked before the parent imports the cycle's
modules, which imports matplotlib meanwhile and draws the study's figures at the end. What
must hold: the figures it draws are the bytes this process draws; the parent's write
observers (the job manifest) list every figure before the helper writes it, and the
helper's copies of those observers write nothing; a helper that fails or is gone leaves
the drawing to the parent (the same files, errors raised here); and a study run with it
writes the same tables and figures as one drawn in the parent.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from adaptive_wear import corroborate as co
from adaptive_wear.writers import atomic

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the helper is forked (Linux only)"
)


def _figures(folder: Path):
    m = [1.0, 3.0, 10.0]
    panel = {"law": "aab", "measured": m, "predicted": m, "low": m, "high": m,
             "sd": [0.1] * 3, "labels": ["a", "b", "c"], "subtitle": "LOO R\u00b2 0.5"}  # fmt: skip
    influence = {
        "cases": ["a", "b", "c"],
        "laws": ["aab"],
        "constant_change_pct": np.array([[1.0, -2.0, 3.0]]),
        "loo_r2_change": np.array([[0.1, -0.2, np.nan]]),
        "variance_share": np.array([0.2, 0.3, 0.5]),
        "title": "influence",
    }
    return [
        (folder / "pvm.png", "plot_predicted_vs_measured_panels",
         {"panels": [panel] * 5, "title": "t"}),  # two rows: drawn in two halves
        (folder / "influence.png", "plot_influence", influence),
    ]  # fmt: skip


@pytest.fixture
def observed():
    """The paths this process's write observers are told of, in order, each with whether
    it existed at that moment."""
    seen: list[tuple[str, bool]] = []

    def fn(path):
        seen.append((Path(path).name, Path(path).exists()))

    atomic.add_write_observer(fn)
    yield seen
    atomic.remove_write_observer(fn)


def test_the_helper_draws_the_figures_this_process_draws(tmp_path, observed):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    helper = co.FigureHelper.start()
    assert helper is not None
    try:
        assert helper.submit(_figures(tmp_path / "a"))
        assert helper.wait()
    finally:
        helper.close()
    assert not helper.proc.is_alive()
    assert helper.proc.exitcode == 0
    co._draw_list(_figures(tmp_path / "b"))
    for name in ("pvm.png", "influence.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    # the parent's observers heard of each figure before it existed (as an atomic write of
    # its own would have told them), and not again from the helper's copies
    mine = [s for s in observed if s[0] in ("pvm.png", "influence.png")]
    assert mine[:2] == [("pvm.png", False), ("influence.png", False)]


def test_an_early_list_is_drawn_beside_the_next_and_answered_with_it(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    pvm, influence = _figures(tmp_path / "a")
    helper = co.FigureHelper.start()
    try:
        assert helper.submit([influence], early=True)  # in a child of the helper, at once
        assert helper.submit([pvm])
        assert helper.pending == 2
        assert helper.wait()
        assert helper.pending == 0
    finally:
        helper.close()
    assert helper.proc.exitcode == 0
    co._draw_list(_figures(tmp_path / "b"))
    for name in ("pvm.png", "influence.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_a_failing_early_list_is_answered_as_failed(tmp_path, monkeypatch):
    from adaptive_wear.writers import plots

    def broken(path, **kw):
        raise ValueError("influence: broken on purpose")

    monkeypatch.setattr(plots, "plot_influence", broken)
    pvm, influence = _figures(tmp_path)
    helper = co.FigureHelper.start()
    try:
        assert helper.submit([influence], early=True)
        assert helper.submit([pvm])
        assert not helper.wait()  # the early list failed (in the child, then in the helper)
    finally:
        helper.close()
    assert (tmp_path / "pvm.png").stat().st_size > 5000  # the other list was drawn
    # a helper closed with an early list unanswered ends (its child joined)
    helper = co.FigureHelper.start()
    assert helper.submit([pvm], early=True)
    helper.close()
    assert not helper.proc.is_alive()


def test_the_helper_writes_no_manifest_of_its_own(tmp_path, monkeypatch):
    # an observer that writes a file for every write it hears of: run in the helper (a
    # copy of the parent's state at the fork), it would leave its trace files
    marks = tmp_path / "marks"
    marks.mkdir()

    def writer(path):
        (marks / f"{Path(path).name}.{__import__('os').getpid()}").write_text("x")

    atomic.add_write_observer(writer)
    try:
        helper = co.FigureHelper.start()
        try:
            assert helper.submit(_figures(tmp_path))
            assert helper.wait()
        finally:
            helper.close()
    finally:
        atomic.remove_write_observer(writer)
    pid = __import__("os").getpid()
    names = sorted(p.name for p in marks.iterdir())
    # only this process's observer ran: once per figure and stamp, before the drawing
    assert names and all(n.endswith(f".{pid}") for n in names)
    assert {"pvm.png." + str(pid), "influence.png." + str(pid)} <= set(names)


def test_a_helper_that_fails_leaves_the_drawing_here(tmp_path, monkeypatch):
    from adaptive_wear.writers import plots

    calls = []
    real = plots.plot_influence

    def broken(path, **kw):
        calls.append(path)
        if len(calls) == 1:  # in the helper's child: the helper reports a failure
            raise ValueError("influence: broken on purpose")
        return real(path, **kw)

    monkeypatch.setattr(plots, "plot_influence", broken)
    helper = co.FigureHelper.start()
    try:
        assert helper.submit(_figures(tmp_path))
        assert not helper.wait()  # the child raised: the helper says so
    finally:
        helper.close()
    # this process never called it: the failure happened in the helper's child
    assert calls == []


def test_a_dead_helper_is_refused_and_the_study_draws_itself(tmp_path):
    helper = co.FigureHelper.start()
    helper.proc.kill()
    helper.proc.join()
    assert not helper.submit(_figures(tmp_path))
    helper.close()
    # a helper killed while drawing (it is still importing matplotlib): wait says False
    # (EOF), the parent draws
    helper = co.FigureHelper.start()
    assert helper.submit(_figures(tmp_path))
    helper.proc.kill()
    helper.proc.join()
    assert not helper.wait()
    helper.close()
    assert helper.wait()  # nothing left to wait for


def test_write_outputs_with_a_failing_helper_draws_every_figure(tmp_path, monkeypatch):
    """write_outputs: a helper whose answer is a failure (or EOF) -> draw_figures here."""
    drawn = []
    monkeypatch.setattr(co, "draw_figures", lambda figures: drawn.append(list(figures)))

    class Gone:
        def submit(self, figures):
            return True

        def wait(self):
            return False

    class Refuses(Gone):
        def submit(self, figures):
            return False

    study = _tiny_study(tmp_path)
    co.write_outputs(study, helper=Gone())
    assert len(drawn) == 1 and {Path(p).name for p, _, _ in drawn[0]} >= {
        "measured_vs_pressure.png"
    }
    co.write_outputs(study, helper=Refuses())
    assert len(drawn) == 2


def _tiny_study(folder: Path):
    cases = [
        co.CaseResult(case=f"c{i}", path=f"c{i}.toml", status="ok", measured=m,
                      mean_pressure_MPa=10.0 + i, rates={"aab": 2.0 * m},
                      constants={"aab": 1.0})
        for i, m in enumerate([1.0, 2.0, 4.0, 3.0])
    ]  # fmt: skip
    analysis = co.analyse(cases, ["aab"], resamples=20, seed=0)
    return co.Study(
        cases=cases, laws=["aab"], table=analysis.table,
        rows=co.corroboration_rows(cases, ["aab"], loo=analysis.loo), out=folder,
        runtime_s=0.0, workers=2, influence=analysis.influence, points=analysis.points,
    )  # fmt: skip


def _fake_case(path, out, laws, long_term, case_plots=False, case_meshes=False):
    """A library case's result without its cycle: its measured rate and material, and
    predicted rates and a pressure that follow from its name (the same in every process)."""
    import zlib

    from adaptive_wear.case import load_case
    from adaptive_wear.run import measured_rate

    case = load_case(path)
    measured, sd = measured_rate(case)
    k = 0.5 + (zlib.crc32(case.name.encode()) % 100) / 50.0
    return co.CaseResult(
        case=case.name, path=path, status="ok", measured=measured, sd=sd,
        mean_pressure_MPa=5.0 + 3.0 * k, material=co.material_of(case),
        rates={law: (measured or 1.0) * k * (1.0 + 0.1 * j) for j, law in enumerate(laws)},
        constants={law: 1.0 for law in laws}, runtime_s=0.0,
    )  # fmt: skip


def test_a_study_drawn_by_the_helper_writes_what_one_drawn_here_writes(tmp_path, monkeypatch):
    """The library's cases (fake cycles) on 2 workers, the figures drawn by the helper (the
    pressure figure sent before the statistics), against 1 worker, drawn in this process:
    the same tables and figure bytes; the API's manifest lists every file."""
    from adaptive_wear import api

    library = Path(__file__).resolve().parents[1] / "cases" / "library"
    monkeypatch.setattr(co, "run_case", _fake_case)
    started = []
    real_start = co.FigureHelper.start.__func__

    def start(cls):
        helper = real_start(cls)
        started.append(helper)
        return helper

    monkeypatch.setattr(co.FigureHelper, "start", classmethod(start))
    laws = ["archard", "aab"]
    here = co.run_study([library], out=tmp_path / "here", workers=1, laws=laws, cache=False)
    assert started == []  # one worker: no helper
    result = api.corroborate([library], out=tmp_path / "helper", workers=2, laws=laws)
    assert len(started) == 1 and started[0] is not None
    assert not started[0].proc.is_alive() and started[0].proc.exitcode == 0
    names = ["corroboration.csv", "laws.csv", "influence.csv", "predicted_vs_measured.png",
             "influence.png", "measured_vs_pressure.png"]  # fmt: skip
    for name in names:
        assert (here.out / name).read_bytes() == (result.folder / name).read_bytes(), name
    manifest = __import__("json").loads((result.folder / "manifest.json").read_text())
    assert set(names) | {"corroboration.json", "report.html"} <= set(manifest["files"])
    # the report embeds the three figures the helper drew
    report = (result.folder / "report.html").read_text()
    assert report.count("data:image/png;base64,") == 3


def test_the_command_line_forks_the_helper_before_the_case_schema_and_ends_it(tmp_path):
    """``adaptive-wear corroborate``: the helper is forked before the parser imports the
    case schema (a fresh interpreter: the schema is not imported when it forks), taken by
    a study on two workers, and ended on bad input and on a one-worker study (no process
    left behind, the command exits)."""
    import subprocess
    import textwrap

    library = Path(__file__).resolve().parents[1] / "cases" / "library"
    script = textwrap.dedent(f"""
        import multiprocessing, sys
        from adaptive_wear import cli, corroborate as co
        seen = []
        real = co.FigureHelper.start.__func__
        def start(cls):
            seen.append("adaptive_wear.case" in sys.modules)
            return real(cls)
        co.FigureHelper.start = classmethod(start)
        co.run_case = lambda *a, **k: co.CaseResult(case="x", path=a[0], status="failed: fake")
        rc_bad = cli.main(["corroborate", {str(tmp_path / "missing")!r}])
        left_bad = len(multiprocessing.active_children())
        rc_one = cli.main(["corroborate", {str(library)!r}, "--out", {str(tmp_path / "one")!r},
                           "--workers", "1", "--law", "aab"])
        left_one = len(multiprocessing.active_children())
        print(rc_bad, left_bad, rc_one, left_one, seen, co._EARLY_HELPER)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300, check=True).stdout.split("\n")[-2]  # fmt: skip
    # bad input: exit 2, the helper forked before the schema's import (the first command
    # of the interpreter) and ended; one worker: the command line's helper discarded by the
    # study (every fake case failed: exit 1); no helper left over either time
    assert out == "2 0 1 0 [False, True] []"


def test_no_early_helper_for_a_folder_with_cached_results(tmp_path):
    (tmp_path / ".cache" / "cases").mkdir(parents=True)
    co.start_figure_helper(tmp_path)  # an empty cache: a first study, forked
    assert len(co._EARLY_HELPER) == 1
    co.discard_figure_helper()
    assert co._EARLY_HELPER == []
    (tmp_path / ".cache" / "cases" / "0123.json").write_text("{}")
    co.start_figure_helper(tmp_path)  # a rerun: its imports would be spent for nothing
    assert co._EARLY_HELPER == []

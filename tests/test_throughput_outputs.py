"""What corroborate and sweep write besides the cycle (issue 15, session 5).

- a case of a corroborate study writes its cycle CSV, summary and report, and its stage
  meshes (VTP, VTU) only when asked (``--case-meshes``); a study asking for them does not
  take a case from the cache of a study that did not write them; the tables do not change;
- the meshes a study writes hold the point data a plain ``cycle`` job writes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import no_other_threads

from adaptive_wear import cli
from adaptive_wear import corroborate as co

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "cases" / "demo.toml"
LAWS = ["aab", "archard"]
MESHES = ("stage_000.vtp", "stage_000.vtu")


def _tiny(name: str, rate: float, *, friction: float = 0.04) -> str:
    """The demo made coarse (2 mm meshes, 64 steps per cycle) under a new name."""
    text = DEMO.read_text()
    text = text.replace('name = "demo"', f'name = "{name}"')
    text = text.replace("edge_length_mm = 1.0", "edge_length_mm = 2.0")
    text = text.replace("steps_per_cycle = 100", "steps_per_cycle = 64")
    assert f'name = "{name}"' in text and "edge_length_mm = 2.0" in text
    assert "friction = 0.04" in text
    text = text.replace("friction = 0.04", f"friction = {friction}", 1)
    return text + f"\n[experiment]\nwear_rate_mm3_per_Mc = {rate}\n"


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("lib_outputs")
    (folder / "a.toml").write_text(_tiny("to_a", 2.0))
    (folder / "b.toml").write_text(_tiny("to_b", 5.0, friction=0.07))
    return folder


def _tables(out: Path) -> tuple[str, str]:
    return (out / "corroboration.csv").read_text(), (out / "laws.csv").read_text()


def test_case_meshes_are_opt_in_and_the_cache_knows_it(library, tmp_path):
    out = tmp_path / "study"
    plain = co.run_study([library], out=out, laws=LAWS, workers=1, resamples=100)
    tables = _tables(out)
    for name in ("to_a", "to_b"):
        own = out / "cases" / name
        for f in ("cycle_000.csv", "summary.json", "report.html"):
            assert (own / f).is_file(), f
        assert not any((own / m).exists() for m in MESHES)
        manifest = json.loads((own / "manifest.json").read_text())
        assert "stage_000.vtp" not in json.dumps(manifest)
        assert "cycle_000.csv" in json.dumps(manifest)
    # asking for the meshes: the cached results lack them, so the cases run again
    meshed = co.run_study([library], out=out, laws=LAWS, workers=1, resamples=100, case_meshes=True)
    assert [c.cached for c in meshed.cases] == [False, False]
    assert [c.rates for c in meshed.cases] == [c.rates for c in plain.cases]
    for name in ("to_a", "to_b"):
        assert all((out / "cases" / name / m).is_file() for m in MESHES)
    assert _tables(out) == tables
    # now they are there: a study with or without them takes the cache
    again = co.run_study([library], out=out, laws=LAWS, workers=1, resamples=100, case_meshes=True)
    assert [c.cached for c in again.cases] == [True, True]
    without = co.run_study([library], out=out, laws=LAWS, workers=1, resamples=100)
    assert [c.cached for c in without.cases] == [True, True]
    assert _tables(out) == tables


def test_case_meshes_equal_the_cycle_jobs(library, tmp_path, capsys):
    from adaptive_wear.writers import read_vtp

    out = tmp_path / "study"
    code = cli.main(["corroborate", str(library / "a.toml"), "--out", str(out), "--law",
                     "aab", "--workers", "1", "--case-meshes"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    job = tmp_path / "job"
    assert cli.main(["cycle", str(library / "a.toml"), "--out", str(job)]) == 0
    capsys.readouterr()
    mesh_s, point_s, field_s = read_vtp(out / "cases" / "to_a" / "stage_000.vtp")
    mesh_j, point_j, field_j = read_vtp(job / "stage_000.vtp")
    np.testing.assert_array_equal(mesh_s.vertices, mesh_j.vertices)
    assert sorted(point_s) == sorted(point_j) and len(point_s) >= 8
    for k in point_j:
        np.testing.assert_array_equal(point_s[k], point_j[k], err_msg=k)
    assert (out / "cases" / "to_a" / "stage_000.vtu").stat().st_size > 1000


def test_sweep_journal_flushes_every_line_and_fsyncs_at_most_once_a_second(tmp_path, monkeypatch):
    from adaptive_wear import sweep

    clock = [100.0]
    synced = []
    monkeypatch.setattr(sweep.time, "monotonic", lambda: clock[0])
    real_fsync = sweep.os.fsync
    monkeypatch.setattr(sweep.os, "fsync", lambda fd: (synced.append(clock[0]), real_fsync(fd)))
    path = tmp_path / sweep.JOURNAL
    journal = sweep._Journal(path, {"type": "header"})
    assert synced == [100.0]  # the header is on disk before any sample runs
    for i in range(25):  # a sample every 0.1 s for 2.5 s
        clock[0] += 0.1
        journal.append({"sample": i, "status": "ok"})
        # flushed at once: another process (or a resume after a kill) reads every line
        lines = path.read_text().splitlines()
        assert len(lines) == i + 2 and json.loads(lines[-1])["sample"] == i
    assert len(synced) == 1 + 2  # at 1.0 s and 2.0 s after the header, not 25 times
    assert (np.diff(synced) >= sweep.JOURNAL_FSYNC_S - 1e-9).all()
    journal.close()
    assert len(synced) == 4  # and once at the end
    assert [json.loads(x)["sample"] for x in path.read_text().splitlines()[1:]] == list(range(25))


def _panels(n: int, seed: int = 3) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        m = rng.uniform(1.0, 30.0, 9)
        pr = m * rng.uniform(0.4, 2.5, 9)
        out.append(
            {
                "law": f"law{k} (rank {k + 1}, P(best) 0.{k:02d})",
                "measured": m,
                "predicted": pr,
                "low": 0.8 * pr,
                "high": 1.25 * pr,
                "sd": 0.2 * m,
                "labels": [f"case_number_{j}_with_a_long_name" for j in range(9)],
                "subtitle": f"LOO R$^2$ -0.{k} [-1.2, 0.3], R$^2$ 0.{k}\nK = 1e-7, n = 9",
            }
        )
    return out


@pytest.mark.parametrize("n", [6, 11])
def test_panel_figure_drawn_in_two_processes_is_the_same_png(tmp_path, monkeypatch, n):
    from adaptive_wear.writers import plots

    title = "conventional polyethylene: fitted constant per law, " * 3
    whole = plots.plot_predicted_vs_measured_panels(
        tmp_path / "whole.png", panels=_panels(n), title=title
    )
    saved = []
    real_save = plots._save
    monkeypatch.setattr(plots, "_save", lambda *a, **k: (saved.append(a), real_save(*a, **k)))
    split = plots.plot_predicted_vs_measured_panels(
        tmp_path / "split.png", panels=_panels(n), title=title, split=True
    )
    assert split.read_bytes() == whole.read_bytes()
    assert saved == []  # joined from the two parts, not drawn whole as a fallback


def test_panel_figure_split_falls_back_to_drawing_it_whole(tmp_path, monkeypatch):
    from adaptive_wear.writers import plots

    whole = plots.plot_predicted_vs_measured_panels(
        tmp_path / "whole.png", panels=_panels(8), title="t"
    )
    # parts that would overlap (ownership of the cells swapped): every pixel is checked
    real_mask = plots._part_mask
    monkeypatch.setattr(plots, "_part_mask", lambda *a: ~real_mask(*a))
    again = plots.plot_predicted_vs_measured_panels(
        tmp_path / "a.png", panels=_panels(8), title="t", split=True
    )
    assert again.read_bytes() == whole.read_bytes()
    # a child that fails: drawn whole here
    monkeypatch.setattr(plots, "_part_mask", real_mask)
    monkeypatch.setattr(plots, "_child_part", lambda conn, *a: (conn.send(None), conn.close()))
    again = plots.plot_predicted_vs_measured_panels(
        tmp_path / "b.png", panels=_panels(8), title="t", split=True
    )
    assert again.read_bytes() == whole.read_bytes()


def test_sweep_plots_drawn_at_once_are_the_serial_ones_and_in_the_manifest(
    library, tmp_path, monkeypatch, capsys
):

    from adaptive_wear import sweep

    no_other_threads()  # sweep._fork refuses to fork while other threads run
    # the figures drawn by this process (the tornado plot in _fork's child), not in the
    # figure process forked before the samples (tests/test_sweep_figures.py)
    monkeypatch.setattr(sweep, "FIGURES_IN_CHILD", False)
    forked = []
    real_fork = sweep._fork
    monkeypatch.setattr(sweep, "_fork", lambda work: forked.append(real_fork(work)) or forked[-1])
    args = ["sweep", str(library / "a.toml"), "--samples", "3", "--seed", "1", "--workers", "1",
            "--vary", "simulator.friction=uniform(0.02, 0.08)"]  # fmt: skip
    assert cli.main([*args, "--out", str(tmp_path / "two")]) == 0
    assert len(forked) == 1 and forked[0] is not None and forked[0].exitcode == 0
    monkeypatch.setattr(sweep, "_fork", lambda work: None)  # drawn one after the other
    assert cli.main([*args, "--out", str(tmp_path / "one")]) == 0
    capsys.readouterr()
    for name in ("tornado.png", "histogram.png", "sweep.csv"):
        assert (tmp_path / "two" / name).read_bytes() == (tmp_path / "one" / name).read_bytes()
    files = json.loads((tmp_path / "two" / "manifest.json").read_text())["files"]
    assert "tornado.png" in files and "histogram.png" in files

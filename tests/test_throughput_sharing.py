"""A free corroborate worker builds a geometry another worker holds only when that ends the
study sooner (issue 15, ``corroborate.worth_sharing``), and the pinned workers still run
every case once with the rule on (no case lost or run twice, none waiting for ever).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from adaptive_wear import corroborate as co
from adaptive_wear import sweep

# finished cases (cost, seconds, built its geometry): 0.004 s per unit of cost, and the
# case that built took 1.0 s more than its cost says
DONE = [(100.0, 0.4, False), (200.0, 0.8, False), (100.0, 1.4, True)]


def test_sharing_pays_only_when_the_holders_queue_outlasts_a_build():
    geometry = dict(enumerate("AAAAAAB"))
    cost = dict.fromkeys(geometry, 100.0)
    # case 1 and two more A cases wait: 1.2 s for the holder; building A here and running
    # case 1 takes 1.0 + 0.4 s: the holder ends sooner alone
    assert not co.worth_sharing(1, [1, 2, 3], geometry, 1, cost, DONE)
    # six A cases wait (2.4 s): sharing ends the study sooner
    assert co.worth_sharing(1, [1, 2, 3, 4, 5, 6], geometry, 1, cost, DONE)
    # the same queue held by two workers (1.2 s each): not worth a third build
    assert not co.worth_sharing(1, [1, 2, 3, 4, 5, 6], geometry, 2, cost, DONE)
    # B's cases do not count in A's queue
    assert not co.worth_sharing(1, [1, 2, 3, 6], geometry, 1, cost, DONE)


def test_without_estimates_a_worker_shares_as_before():
    geometry = dict(enumerate("AAA"))
    cost = dict.fromkeys(geometry, 100.0)
    assert co.worth_sharing(1, [1, 2], geometry, 1, cost, [])
    assert co.worth_sharing(1, [1, 2], geometry, 1, cost, [(100.0, 0.4, False)])  # no build
    assert co.worth_sharing(1, [1, 2], geometry, 1, cost, [(100.0, 1.4, True)])  # no rate


def _fake_run_case(path, out, laws, long_term, case_plots=False, case_meshes=False):
    """A case that takes 0.02 s, plus 0.2 s when its geometry is new to this worker (the
    geometry is the first letter of its name), reporting those seconds."""
    name = Path(path).stem
    seen = Path(out, f"held_{os.getpid()}_{name[0]}")
    seconds = 0.02 if seen.exists() else 0.22
    seen.write_text("")
    if name == "dies" and not Path(out, "died").exists():
        Path(out, "died").write_text("once")
        os._exit(3)
    time.sleep(seconds)
    # the worker's pid where the test can read it (a fake result: no material is fitted)
    return co.CaseResult(
        case=name, path=path, status="ok", runtime_s=seconds, material=str(os.getpid())
    )


@pytest.mark.skipif(sweep.START_METHOD != "fork", reason="the fake workers need fork")
@pytest.mark.parametrize("names", [["a0", "a1", "a2", "a3", "b0", "b1", "c0", "a4"],
                                   ["a0", "dies", "a1", "b0", "a2", "a3", "a4", "a5"]])  # fmt: skip
def test_every_case_runs_once_with_the_rule(monkeypatch, tmp_path, names):
    monkeypatch.setattr(co, "run_case", _fake_run_case)
    jobs = [(str(tmp_path / f"{n}.toml"), str(tmp_path), ("aab",), False, False) for n in names]
    geometry = {i: n[0] for i, n in enumerate(names)}
    cost = dict.fromkeys(geometry, 100.0)
    got: dict[int, co.CaseResult] = {}

    def finished(i, result):
        assert i not in got, "a case reported twice"
        got[i] = result

    warm = co._run_pinned(jobs, list(range(len(jobs))), geometry, 2, finished, cost=cost)
    if warm is not None:
        warm.join()
    assert sorted(got) == list(range(len(names)))
    for i, n in enumerate(names):
        assert got[i].ok == (n != "dies"), (n, got[i].status)
    if "dies" not in names:
        # builds first (a, b, c), then A's four short cases stay with its worker: a second
        # build of A (0.2 s) would take longer than they do (0.08 s)
        builds = {(got[i].material, geometry[i]) for i in got}
        assert sorted(g for _, g in builds) == ["a", "b", "c"], builds

"""A corroborate worker's first case is left out of the scheduler's estimates (issue 15):
it pays the process's one-time costs (numba's kernels, imports), and counted as a build
it made a second build of a long queue look dearer than the queue, leaving a core idle."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from adaptive_wear import corroborate as co
from adaptive_wear import sweep

CASE_S, BUILD_S, FIRST_S = 0.02, 0.2, 0.6


def _fake_run_case(path, out, laws, long_term, case_plots=False, case_meshes=False):
    """CASE_S a case, BUILD_S more when its geometry (first letter of the name) is new to
    this worker, FIRST_S more for the worker's first case (its one-time costs)."""
    name = Path(path).stem
    me = os.getpid()
    first = not Path(out, f"started_{me}").exists()
    Path(out, f"started_{me}").write_text("")
    seen = Path(out, f"held_{me}_{name[0]}")
    seconds = CASE_S + (0.0 if seen.exists() else BUILD_S) + (FIRST_S if first else 0.0)
    seen.write_text("")
    time.sleep(seconds)
    return co.CaseResult(case=name, path=path, status="ok", runtime_s=seconds, material=str(me))


def _study(monkeypatch, tmp_path, names):
    monkeypatch.setattr(co, "run_case", _fake_run_case)
    jobs = [(str(tmp_path / f"{n}.toml"), str(tmp_path), ("aab",), False, False) for n in names]
    geometry = {i: n[0] for i, n in enumerate(names)}
    cost = dict.fromkeys(geometry, 100.0)
    got: dict[int, co.CaseResult] = {}

    def finished(i, result):
        assert i not in got
        got[i] = result

    warm = co._run_pinned(jobs, list(range(len(jobs))), geometry, 2, finished, cost=cost)
    if warm is not None:
        warm.join()
    assert sorted(got) == list(range(len(names)))
    return {(got[i].material, geometry[i]) for i in got}


@pytest.mark.skipif(sweep.START_METHOD != "fork", reason="the fake workers need fork")
def test_a_long_queue_is_shared_although_the_first_cases_were_slow(monkeypatch, tmp_path):
    # a0 and b0 start both workers (each a build and the one-time costs: 0.82 s), c0 is a
    # later build (0.22 s), b1 ends B; 40 A cases (0.8 s) are left to A's worker: a build
    # here (0.2 s) and half of them end the study sooner. The free worker decides once c0
    # is built, after A ran the cases that fit in that time and the processes' latency
    # (about 11 on a loaded machine: CI at 6185347 saw 9 of 20 left and no share), so about
    # 29 are left: sharing pays above 11 (0.22 s against 0.02 s a case), and counting the
    # first cases as builds (median 0.8 s) it would pay only above 41: the worker would
    # wait and idle
    names = ["a0", "b0", "c0", "b1"] + [f"a{k}" for k in range(1, 41)]
    builds = _study(monkeypatch, tmp_path, names)
    assert sorted(g for _, g in builds) == ["a", "a", "b", "c"], builds


@pytest.mark.skipif(sweep.START_METHOD != "fork", reason="the fake workers need fork")
def test_a_short_queue_stays_with_its_worker(monkeypatch, tmp_path):
    # 4 A cases left (0.08 s): a second build of A would end the study later; with only
    # the first cases' builds to go by (0.8 s, one-time costs and all) it is not tried
    names = ["a0", "b0", "b1", "b2", "b3", "b4", "b5"] + [f"a{k}" for k in range(1, 5)]
    builds = _study(monkeypatch, tmp_path, names)
    assert sorted(g for _, g in builds) == ["a", "b"], builds

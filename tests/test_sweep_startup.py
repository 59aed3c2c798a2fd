"""A sweep's start and end around its samples (issue 15, session 7): the pool forks
straight after the first geometry and the kernels' field tables are built (the parent
computes while its children start), the writers are imported beside an in-process
study's samples; the rows are the same as before either way."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest
from conftest import SWEEP_VARY, coarse_demo_file

from adaptive_wear import sweep
from adaptive_wear.case import load_case

VARY = SWEEP_VARY


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    p = coarse_demo_file(tmp_path_factory.mktemp("case"), steps=40)
    return sweep.build_plan(load_case(p), vary=VARY, samples=5, seed=3)


def _rows(plan, out, **kw) -> str:
    sweep.clear_worker_cache()
    s = sweep.run_sweep(plan, out, **kw)
    assert s["ok"] == plan.samples
    return (Path(out) / "sweep.csv").read_text()


@pytest.mark.skipif(sweep.START_METHOD != "fork", reason="the shared pool forks")
def test_fork_before_or_after_the_first_sample_gives_the_same_rows(plan, tmp_path, monkeypatch):
    one = _rows(plan, tmp_path / "one", workers=1)
    monkeypatch.setattr(sweep, "FORK_BEFORE_FIRST_SAMPLE", False)
    after = _rows(plan, tmp_path / "after", workers=2)
    monkeypatch.setattr(sweep, "FORK_BEFORE_FIRST_SAMPLE", True)
    before = _rows(plan, tmp_path / "before", workers=2)
    assert before == after == one
    # and the parent computed samples itself beside its child
    import json

    lines = (tmp_path / "before" / sweep.JOURNAL).read_text().splitlines()[1:]
    workers = {json.loads(x)["worker"] for x in lines}
    assert len(workers) == 2


def test_prepare_builds_the_kernels_field_tables(plan):
    """The tables the kernels would build at their first call are on this thread's field
    copy before any sample ran (so forked children inherit them), and equal to the ones a
    first call builds on a fresh copy."""
    contact_kernel = pytest.importorskip("adaptive_wear.contact_kernel")
    import copy

    import numpy as np

    sweep.clear_worker_cache()
    inputs = plan.inputs(0)
    sweep._prepare(plan.case, {"overrides": plan.overrides(inputs)})
    from adaptive_wear.case import with_overrides

    _, _, fld = sweep.shared_parts(with_overrides(plan.case, plan.overrides(inputs)))
    built = getattr(fld, "_kernel_grid", None)
    assert built is not None
    other = copy.copy(fld)
    object.__setattr__(other, "_kernel_grid", None)
    again = contact_kernel.field_grid(other)

    def flat(t):
        for x in t:
            if isinstance(x, tuple | list):
                yield from flat(x)
            else:
                yield x

    for a, b in zip(flat(built), flat(again), strict=True):
        if isinstance(a, np.ndarray):
            assert a.tobytes() == b.tobytes()
        else:
            assert a == b
    sweep.clear_worker_cache()


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one CPU: nothing runs beside")
def test_in_process_cycle_study_imports_the_writers_beside_its_samples(plan, tmp_path, monkeypatch):
    # the import thread, where the figures are not drawn in a process of their own
    # (session 8's figure process: tests/test_sweep_figures.py)
    monkeypatch.setattr(sweep, "FIGURES_IN_CHILD", False)
    calls = []
    real = sweep._warm_imports

    def spy(plots):
        calls.append((plots, threading.current_thread() is threading.main_thread()))
        return real(plots)

    monkeypatch.setattr(sweep, "_warm_imports", spy)
    _rows(plan, tmp_path / "a", workers=1)
    assert calls == [(True, True)]

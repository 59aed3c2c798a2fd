"""The first sample's geometry, stage and field built in a forked child while the parent
loads the kernels (issue 15, session 8): the parent's caches then hold exactly what it
would have built itself, a child that dies leaves the parent to build them, and the rows
are the same either way."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from conftest import SWEEP_VARY, coarse_demo_file, no_other_threads

from adaptive_wear import sweep
from adaptive_wear.case import load_case, with_overrides

pytestmark = pytest.mark.skipif(
    sweep.START_METHOD != "fork" or (os.cpu_count() or 1) < 2,
    reason="the first build is forked only where fork is used and there are 2 CPUs",
)


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    p = coarse_demo_file(tmp_path_factory.mktemp("case"), steps=40)
    return sweep.build_plan(load_case(p), vary=SWEEP_VARY, samples=4, seed=5)


@pytest.fixture(autouse=True)
def _kernels_not_loaded(monkeypatch):
    """These tests drive the child build in a process whose kernels earlier tests loaded
    (where a study forks no child: :func:`test_no_child_once_this_process_has_the_kernels`)."""
    monkeypatch.setattr(sweep, "_kernels_loaded", lambda: False)


def test_no_child_once_this_process_has_the_kernels(plan, monkeypatch):
    from adaptive_wear import contact_kernel

    monkeypatch.undo()  # the real check
    no_other_threads()
    if not contact_kernel.AVAILABLE:
        pytest.skip("no numba: no kernels to load")
    sweep.preload_kernels()
    # loaded for certain (preload_kernels loads only what numba's cache holds)
    contact_kernel._pose(
        np.zeros(6), np.zeros(3), 1.0, np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    )
    assert sweep._kernels_loaded()
    assert sweep._build_in_child(plan.case) is None


def _task(plan, i=0):
    return {"overrides": plan.overrides(plan.inputs(i))}


def _state(plan) -> list:
    """This process's cached parts of sample 0 and this thread's field copy, flattened:
    (path, type, value) for every attribute reached, arrays by dtype, shape and bytes, and
    which paths are one object (the stage shares the insert's mesh, the copy the field's
    arrays)."""
    import numpy as np

    case = with_overrides(plan.case, plan.overrides(plan.inputs(0)))
    gkey = sweep.geometry_key(case)
    fkey = (gkey, *sweep._flexion_range(case))
    geometry, stage = sweep._GEOMETRY_CACHE[gkey]
    cached = sweep._FIELD_CACHE[fkey]
    mine = sweep._THREAD_FIELDS.__dict__["fields"][fkey]
    assert mine[0] is cached and mine[1] is not cached
    assert getattr(mine[1], "_kernel_grid", None) is not None
    out: list = []
    first_path: dict[int, str] = {}

    def walk(obj, path):
        if id(obj) in first_path and not isinstance(obj, (str, int, float, bool)):
            out.append((path, "same as", first_path[id(obj)]))
            return
        first_path[id(obj)] = path
        if isinstance(obj, np.ndarray):
            out.append((path, obj.dtype.str, obj.shape, obj.tobytes()))
        elif isinstance(obj, (tuple, list)):
            out.append((path, type(obj).__name__, len(obj)))
            for i, x in enumerate(obj):
                walk(x, f"{path}[{i}]")
        elif isinstance(obj, dict):
            out.append((path, "dict", list(obj)))
            for k, v in obj.items():
                walk(v, f"{path}[{k!r}]")
        elif hasattr(obj, "__dict__"):
            out.append((path, type(obj).__qualname__))
            walk(vars(obj), path + ".")
        else:
            out.append((path, type(obj).__qualname__, repr(obj)))

    walk((geometry, stage, cached, mine[1]), "parts")
    return out


def _geometry_builds_here(monkeypatch) -> list[int]:
    """pids of the processes that call build_geometry from now on, as seen from this one
    (a forked child's calls are not seen: its list is its own copy)."""
    import adaptive_wear.geometry as geometry

    calls: list[int] = []
    real = geometry.build_geometry

    def spy(*a, **k):
        calls.append(os.getpid())
        return real(*a, **k)

    monkeypatch.setattr(geometry, "build_geometry", spy)
    return calls


def test_child_build_gives_the_parts_this_process_would_build(plan, monkeypatch):
    no_other_threads()
    calls = _geometry_builds_here(monkeypatch)
    monkeypatch.setattr(sweep, "BUILD_IN_CHILD", False)
    sweep.clear_worker_cache()
    sweep._prepare(plan.case, _task(plan))
    geometry, stage, _ = sweep.shared_parts(
        with_overrides(plan.case, plan.overrides(plan.inputs(0)))
    )
    # the child also computes what the first cycle's foundation reads of the insert mesh
    stage.mesh.vertex_normals, stage.mesh.vertex_areas  # noqa: B018
    here = _state(plan)
    assert calls == [os.getpid()]
    assert sweep.CACHE_STATS == {"geometry_builds": 1, "field_builds": 1}

    monkeypatch.setattr(sweep, "BUILD_IN_CHILD", True)
    sweep.clear_worker_cache()
    sweep._prepare(plan.case, _task(plan))
    assert calls == [os.getpid()], "the parent built the geometry itself"
    assert sweep.CACHE_STATS == {"geometry_builds": 1, "field_builds": 1}
    assert _state(plan) == here  # every array bit for bit, the same shared references
    # a second look-up is a cache hit: nothing is built again
    sweep.shared_parts(with_overrides(plan.case, plan.overrides(plan.inputs(0))))
    assert calls == [os.getpid()]
    sweep.clear_worker_cache()


def test_a_child_that_dies_leaves_the_build_to_this_process(plan, monkeypatch):
    no_other_threads()
    parent = os.getpid()
    real = sweep.shared_parts

    def dying(case):
        if os.getpid() != parent:
            os._exit(3)  # the child dies without sending anything
        return real(case)

    monkeypatch.setattr(sweep, "shared_parts", dying)
    calls = _geometry_builds_here(monkeypatch)
    sweep.clear_worker_cache()
    sweep._prepare(plan.case, _task(plan))
    assert calls == [parent]
    monkeypatch.setattr(sweep, "shared_parts", real)
    monkeypatch.setattr(sweep, "BUILD_IN_CHILD", False)
    state = _state(plan)
    sweep.clear_worker_cache()
    sweep._prepare(plan.case, _task(plan))
    assert _state(plan) == state
    sweep.clear_worker_cache()


def test_no_child_while_another_thread_runs(plan, monkeypatch):
    import threading

    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        assert sweep._build_in_child(plan.case) is None
    finally:
        stop.set()
        other.join()


def _rows(plan, out, **kw) -> str:
    sweep.clear_worker_cache()
    s = sweep.run_sweep(plan, out, **kw)
    assert s["ok"] == plan.samples
    return (Path(out) / "sweep.csv").read_text()


def test_rows_the_same_with_and_without_the_child_build(plan, tmp_path, monkeypatch):
    no_other_threads()
    calls = _geometry_builds_here(monkeypatch)
    child2 = _rows(plan, tmp_path / "c2", workers=2)
    child1 = _rows(plan, tmp_path / "c1", workers=1)
    assert calls == []  # both studies' only geometry was built in the forked child
    monkeypatch.setattr(sweep, "BUILD_IN_CHILD", False)
    here2 = _rows(plan, tmp_path / "h2", workers=2)
    assert calls == [os.getpid()]
    assert child2 == child1 == here2
    sweep.clear_worker_cache()


def test_rows_the_same_after_cycles_ran_in_this_process(plan, tmp_path, monkeypatch):
    """A study after others in this process: its parts are built again in the child (the
    caches cleared), or taken from the caches, which cycles used (their scratch on the
    field, views into wall_kernel's buffers, would not survive a pickle: only a fresh build
    is sent); the rows are the first study's bit for bit either way."""
    no_other_threads()
    calls = _geometry_builds_here(monkeypatch)
    first = _rows(plan, tmp_path / "a", workers=1)
    s = sweep.run_sweep(plan, tmp_path / "b", workers=1)  # caches kept: no child build
    assert s["ok"] == plan.samples
    again = (tmp_path / "b" / "sweep.csv").read_text()
    cleared = _rows(plan, tmp_path / "c", workers=2)  # cleared: a child build again
    assert calls == []
    assert first == again == cleared
    sweep.clear_worker_cache()

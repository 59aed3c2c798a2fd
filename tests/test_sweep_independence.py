"""A sample's rows do not depend on what ran before it, or beside it, in the same process.

Dask's workers run several samples in one process (one after another, and on several
threads at once: ``dask worker`` starts a thread per core; the tests' LocalCluster with
``processes=False`` runs its workers as threads of the test process). The per-process
caches of :mod:`adaptive_wear.sweep` (geometry, stage, femoral field) are shared by those
samples, so any state a cycle leaves on them (scratch buffers kept on the field, a
remembered band or start) could change a later or a concurrent sample's iterates. These
tests run the same samples fresh, after other samples, and on concurrent threads, and
require bit-identical outputs.
"""

from __future__ import annotations

import sys
import threading

import pytest
from conftest import SWEEP_VARY, coarse_demo_file

from adaptive_wear import sweep
from adaptive_wear.case import load_case

VARY = SWEEP_VARY


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    p = coarse_demo_file(tmp_path_factory.mktemp("case"), steps=60)
    return sweep.build_plan(load_case(p), vary=VARY, samples=6, seed=11)


def task(plan, i: int) -> dict:
    inputs = plan.inputs(i)
    return {"sample": i, "inputs": inputs, "overrides": plan.overrides(inputs), "mode": "cycle"}


def outputs(plan, i: int) -> dict:
    rec = sweep.run_sample(task(plan, i), plan.case)
    assert rec["status"] == "ok", rec["error"]
    return rec["outputs"]


@pytest.fixture(scope="module")
def fresh(plan):
    """Each sample alone in a process whose caches were just cleared."""
    out = {}
    for i in range(plan.samples):
        sweep.clear_worker_cache()
        out[i] = outputs(plan, i)
    sweep.clear_worker_cache()
    return out


def test_the_samples_differ(plan, fresh):
    # otherwise the comparisons below could not tell one sample's state from another's
    rates = {fresh[i]["aab_mm3_per_Mc"] for i in fresh}
    assert len(rates) == plan.samples


@pytest.mark.parametrize("order", [(0, 1, 2, 3, 4, 5), (5, 3, 1, 4, 2, 0), (2, 2, 0, 5, 0, 2)])
def test_a_sample_after_other_samples_gives_its_fresh_outputs(plan, fresh, order):
    sweep.clear_worker_cache()
    for i in order:
        assert outputs(plan, i) == fresh[i], f"sample {i} in order {order}"
    sweep.clear_worker_cache()


@pytest.mark.parametrize("primed", [False, True], ids=["fresh_field", "field_used_before"])
def test_samples_on_concurrent_threads_give_their_fresh_outputs(plan, fresh, primed):
    sweep.clear_worker_cache()
    if primed:
        # a cycle on the process's shared field object first (cycle.femoral_field hands the
        # same object to every model of this femur): its kernels' buffers are on it before
        # the sweep's per-thread copies are made (the full suite's order; CI saw 3e-14)
        from adaptive_wear.cycle import CycleModel

        geometry, _, mine = sweep.shared_parts(plan.case)
        model = CycleModel(plan.case, geometry)
        assert model.field is not mine  # the object the threads' copies are made from
        assert any(f is model.field for f in sweep._FIELD_CACHE.values())
        model.run(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
        assert "_wall_kernel_buffers" in model.field.__dict__
        sweep._THREAD_FIELDS.__dict__.clear()
    got: dict[int, list] = {i: [] for i in range(plan.samples)}
    errors = []

    def work(ids):
        try:
            for i in ids:
                got[i].append(outputs(plan, i))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # switch threads often: a shared scratch array shows up
    try:
        threads = [
            threading.Thread(target=work, args=(ids,))
            for ids in ((0, 1, 2, 3, 4, 5), (5, 4, 3, 2, 1, 0), (2, 0, 4, 1, 5, 3))
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
        sweep.clear_worker_cache()
    assert not errors
    for i in range(plan.samples):
        assert len(got[i]) == 3
        for o in got[i]:
            assert o == fresh[i], f"sample {i}"


def test_threads_get_their_own_field_sharing_its_arrays(plan):
    """The structural guard behind the test above, which can only catch a race by chance:
    the scratch arrays the kernels keep on a field must not be shared between threads."""
    sweep.clear_worker_cache()
    case = plan.case
    try:
        g0, s0, f0 = sweep.shared_parts(case)
        assert sweep.shared_parts(case)[2] is f0  # one thread: one field, kept
        got = []
        t = threading.Thread(target=lambda: got.append(sweep.shared_parts(case)))
        t.start()
        t.join()
        g1, s1, f1 = got[0]
        assert g1 is g0 and s1 is s0  # geometry and stage: shared, built once
        assert f1 is not f0 and f1.radius is f0.radius and f1.x is f0.x
        assert sweep.CACHE_STATS == {"geometry_builds": 1, "field_builds": 1}
        # a scratch attribute set on one thread's field is not seen by the other's
        object.__setattr__(f1, "_probe", 1)
        assert not hasattr(f0, "_probe")
    finally:
        sweep.clear_worker_cache()


# ---------------------------------------------------------------------------------------
# the local pool: this process computes beside its forked children (issue 15)
# ---------------------------------------------------------------------------------------
fork_only = pytest.mark.skipif(sweep.START_METHOD != "fork", reason="needs a forking pool")


def _fake_sample(task, case):
    """A sample without a cycle: its output is a function of its inputs only."""
    import os

    x = task["inputs"]["simulator.friction"]
    return {
        "sample": int(task["sample"]),
        "inputs": task["inputs"],
        "status": "ok",
        "error": "",
        "outputs": {"aab_mm3_per_Mc": 1.0 + x, "peak_pressure_MPa": 2.0 * x},
        "runtime_s": 0.0,
        "worker": f"host:{os.getpid()}",
    }


def _slow_fake_sample(task, case):
    """long enough that every process gets samples (module level: the pool pickles it)"""
    import time

    time.sleep(0.05)
    return _fake_sample(task, case)


@fork_only
def test_this_process_computes_beside_its_children(plan, tmp_path, monkeypatch):
    import os

    import numpy as np

    parent = os.getpid()

    monkeypatch.setattr(sweep, "_prepare", lambda case, task: None)
    monkeypatch.setattr(sweep, "run_sample", _slow_fake_sample)
    big = sweep.build_plan(plan.case, vary=VARY, samples=40, seed=11)
    s = sweep.run_sweep(big, tmp_path / "o", workers=3)
    assert s["ok"] == 40 and s["backend"] == "3 local processes"
    recs = [
        __import__("json").loads(x)
        for x in (tmp_path / "o" / sweep.JOURNAL).read_text().splitlines()[1:]
    ]
    assert sorted(r["sample"] for r in recs) == list(range(40))  # each sample once
    pids = {int(r["worker"].split(":")[1]) for r in recs}
    assert parent in pids and len(pids) == 3  # this process and two children
    for r in recs:  # each record is its own sample's
        assert r["outputs"]["aab_mm3_per_Mc"] == 1.0 + r["inputs"]["simulator.friction"]
    from adaptive_wear.writers import read_csv

    t = read_csv(tmp_path / "o" / "sweep.csv")  # 10 significant digits
    np.testing.assert_allclose(t["aab_mm3_per_Mc"], 1.0 + t["simulator.friction"], rtol=1e-9)


@fork_only
def test_a_child_that_dies_loses_its_samples_and_this_process_runs_the_rest(
    plan, tmp_path, monkeypatch
):
    import os

    parent = os.getpid()

    def dies(task, case):
        if os.getpid() != parent:
            os._exit(3)  # a worker killed (out of memory, a signal)
        return _fake_sample(task, case)

    monkeypatch.setattr(sweep, "_prepare", lambda case, task: None)
    monkeypatch.setattr(sweep, "run_sample", dies)
    big = sweep.build_plan(plan.case, vary=VARY, samples=12, seed=11)
    s = sweep.run_sweep(big, tmp_path / "o", workers=2)
    lines = (tmp_path / "o" / sweep.JOURNAL).read_text().splitlines()[1:]
    journaled = {__import__("json").loads(x)["sample"] for x in lines}
    lost = 12 - len(journaled)
    assert 1 <= lost <= 2  # the samples the child held (one or two in hand)
    assert s["ok"] == 12 - lost and s["failed"] == lost
    # the lost samples are not journaled: a resume runs exactly them, here
    monkeypatch.setattr(sweep, "run_sample", _fake_sample)
    r = sweep.run_sweep(big, tmp_path / "o", workers=1, resume=True)
    assert r["ok"] == 12 and r["computed"] == lost


def test_preloaded_kernels_are_the_ones_a_cycle_calls(plan, fresh, tmp_path):
    """In a new process, after preload_kernels the first cycle loads and compiles nothing
    (this process ran the cycle, so numba's cache holds its kernels) and gives the rows
    of this process."""
    import json
    import os
    import subprocess

    pytest.importorskip("numba")
    if os.environ.get("ADAPTIVE_WEAR_NUMBA") == "0":
        pytest.skip("numba switched off")
    script = f"""
import json, sys
from adaptive_wear import sweep
from adaptive_wear.case import load_case
from numba.core.registry import CPUDispatcher
import adaptive_wear.cycle, adaptive_wear.run
n = sweep.preload_kernels()
def overloads():
    out = {{}}
    for name, m in list(sys.modules.items()):
        if m is not None and name.startswith(("adaptive_wear", "meshing")):
            for k, v in list(vars(m).items()):
                if isinstance(v, CPUDispatcher):
                    out[name + "." + k] = sorted(map(str, v.overloads))
    return out
before = overloads()
plan = sweep.build_plan(load_case({str(plan.case.path)!r}), vary={VARY!r}, samples=6, seed=11)
inputs = plan.inputs(3)
rec = sweep.run_sample(
    {{"sample": 3, "inputs": inputs, "overrides": plan.overrides(inputs), "mode": "cycle"}},
    plan.case,
)
after = overloads()
new = {{k: v for k, v in after.items() if v != before.get(k)}}
print(json.dumps({{"n": n, "new": new, "outputs": rec["outputs"]}}))
"""
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=600
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["n"] > 0
    assert got["new"] == {}
    assert got["outputs"] == fresh[3]

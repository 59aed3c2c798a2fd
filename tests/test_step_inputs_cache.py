"""cycle.step_inputs's cache (issue 15): a cached result is the fresh one bit for bit for
every key it depends on, a changed key gives a new one, and callers get their own arrays.
Also the cached BLAS thread limit (cycle._blas_single_threaded)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from adaptive_wear import cycle
from adaptive_wear.case import load_case, with_overrides

ROOT = Path(__file__).resolve().parents[1]
PROFILE_CSV = ROOT / "cases" / "library" / "profiles" / "iso3_ap0.5x.csv"
FIELDS = (
    "time_pct",
    "flexion_deg",
    "axial_force_N",
    "ap_mm",
    "ie_deg",
    "ap_force_N",
    "ie_torque_Nm",
    "axis_ml_mm",
    "axis_ap_mm",
)


def _uncached(case):
    """step_inputs computed with an empty cache (the cache is restored afterwards)."""
    saved = dict(cycle._STEP_INPUTS)
    cycle._STEP_INPUTS.clear()
    try:
        return cycle.step_inputs(case)
    finally:
        cycle._STEP_INPUTS.clear()
        cycle._STEP_INPUTS.update(saved)


def _same_bits(a, b) -> bool:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if (x is None) != (y is None):
            return False
        if x is not None and (x.dtype, x.shape, x.tobytes()) != (y.dtype, y.shape, y.tobytes()):
            return False
    return True


@pytest.fixture
def demo():
    cycle._STEP_INPUTS.clear()
    yield load_case(ROOT / "cases" / "demo.toml")
    cycle._STEP_INPUTS.clear()


# each key step_inputs reads, with a change of it that changes the inputs; the base case
# sets an IE axis offset (so geometry.medial and the axis keys matter)
CHANGES = {
    "simulator.profile": {"simulator.profile": str(PROFILE_CSV)},
    "simulator.load_scale": {"simulator.load_scale": 1.1},
    "simulator.kinematics_scale": {"simulator.kinematics_scale": 0.9},
    "simulator.steps_per_cycle": {"simulator.steps_per_cycle": 80},
    "simulator.ie_axis_medial_mm": {"simulator.ie_axis_medial_mm": 3.0},
    "simulator.ie_axis_anterior_mm": {"simulator.ie_axis_anterior_mm": -2.0},
    "geometry.medial": {"geometry.medial": "-x"},
}
BASE = {"simulator.ie_axis_medial_mm": 5.0, "simulator.ie_axis_anterior_mm": 1.0}


@pytest.mark.parametrize("key", list(CHANGES))
def test_cached_equals_fresh_and_changed_key_gives_new_inputs(demo, key):
    base = with_overrides(demo, BASE)
    changed = with_overrides(base, CHANGES[key])
    first = cycle.step_inputs(base)  # fills the cache
    assert _same_bits(first, _uncached(base))
    assert _same_bits(cycle.step_inputs(base), first)  # a hit
    got = cycle.step_inputs(changed)  # the base entry is cached: a key left out returns it
    assert _same_bits(got, _uncached(changed))
    assert not _same_bits(got, first), f"{key} changed nothing: the test is void"
    assert _same_bits(cycle.step_inputs(changed), got)


def test_control_alone_is_a_new_key(demo, tmp_path):
    """One CSV file with both column sets: the control alone picks the columns."""
    from adaptive_wear.profiles import builtin_profile

    d = builtin_profile("iso14243-3-walking")
    f = builtin_profile("iso14243-1-walking")
    path = tmp_path / "both.csv"
    names = ["flexion_deg", "axial_force_N", "ap_mm", "ie_deg", "ap_force_N", "ie_torque_Nm"]
    cols = {**d.columns, **{k: f.columns[k] for k in ("ap_force_N", "ie_torque_Nm")}}
    rows = [",".join(["time_pct", *names])]
    for i, t in enumerate(d.time_pct):
        rows.append(",".join(repr(float(x)) for x in [t, *(cols[k][i] for k in names)]))
    path.write_text("\n".join(rows) + "\n")
    base = with_overrides(demo, {"simulator.profile": str(path)})
    changed = with_overrides(base, {"simulator.control": "force"})
    first = cycle.step_inputs(base)
    got = cycle.step_inputs(changed)
    assert _same_bits(got, _uncached(changed))
    assert got.ap_mm is None and got.ap_force_N is not None and first.ap_force_N is None


def test_keys_that_step_inputs_does_not_read_share_one_entry(demo):
    a = cycle.step_inputs(demo)
    n = len(cycle._STEP_INPUTS)
    b = cycle.step_inputs(
        with_overrides(demo, {"simulator.friction": 0.07, "simulator.load_offset_ml_mm": 3.0})
    )
    assert len(cycle._STEP_INPUTS) == n
    assert _same_bits(a, b)


def test_callers_get_their_own_arrays(demo):
    a = cycle.step_inputs(demo)
    ref = _uncached(demo)
    a.axial_force_N[:] = -1.0
    a.flexion_deg[0] = 1e9
    b = cycle.step_inputs(demo)
    assert _same_bits(b, ref)
    assert not np.shares_memory(a.axial_force_N, b.axial_force_N)


def test_an_edited_profile_file_is_a_new_key(demo, tmp_path):
    path = tmp_path / "walk.csv"
    shutil.copy(PROFILE_CSV, path)
    case = with_overrides(demo, {"simulator.profile": str(path)})
    first = cycle.step_inputs(case)
    lines = path.read_text().splitlines()
    # scale the axial force column of the data rows by 1.5 (a new file, same path)
    head = next(i for i, line in enumerate(lines) if line.startswith("time_pct"))
    cols = lines[head].split(",")
    j = cols.index("axial_force_N")
    rows = []
    for line in lines[head + 1 :]:
        v = line.split(",")
        v[j] = repr(1.5 * float(v[j]))
        rows.append(",".join(v))
    path.write_text("\n".join(lines[: head + 1] + rows) + "\n")
    second = cycle.step_inputs(case)
    assert _same_bits(second, _uncached(case))
    np.testing.assert_allclose(second.axial_force_N, 1.5 * first.axial_force_N, rtol=1e-12)


def test_cache_is_bounded(demo):
    for n in range(40, 40 + cycle.STEP_INPUTS_CACHE_SIZE + 5):
        cycle.step_inputs(with_overrides(demo, {"simulator.steps_per_cycle": n}))
    assert len(cycle._STEP_INPUTS) == cycle.STEP_INPUTS_CACHE_SIZE


def test_blas_limit_is_threadpool_limits():
    """One BLAS thread inside, the previous counts restored after, and a new controller
    when modules were imported since (a library may have come with them)."""
    from threadpoolctl import ThreadpoolController

    before = [i["num_threads"] for i in ThreadpoolController().info() if i["user_api"] == "blas"]
    with cycle._blas_single_threaded():
        inside = [
            i["num_threads"] for i in ThreadpoolController().info() if i["user_api"] == "blas"
        ]
    after = [i["num_threads"] for i in ThreadpoolController().info() if i["user_api"] == "blas"]
    assert inside == [1] * len(before)
    assert after == before
    ctl = cycle._POOLS[1]
    with cycle._blas_single_threaded():
        pass
    assert cycle._POOLS[1] is ctl  # kept while no module was imported
    cycle._POOLS[0] -= 1  # as if a module had been imported since
    with cycle._blas_single_threaded():
        pass
    assert cycle._POOLS[1] is not ctl

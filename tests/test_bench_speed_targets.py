"""benchmarks/bench_speed.py: issue 15's targets as ratios, and the sweep table's columns."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location(
        "bench_speed", ROOT / "benchmarks" / "bench_speed.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# bench_sweep.py's tables at 61dffc7 and today (2026-12-17 05:44 UTC), the last row cut after "rows"
OLD_SWEEP = """case demo (cases/demo.toml), 16 single-cycle samples, 2 CPUs
backend                        wall s  samples/min  s/sample (worker)   ok
1 local process (in-process)     22.1         43.4               1.22   16
2 local processes                15.9         60.3               1.60   16  rows identical
"""
NEW_SWEEP = """case demo (cases/demo.toml), 16 single-cycle samples, 2 CPUs
backend                        wall s   CPU s  samples/min  steady/min  s/sample (worker)   ok
1 local process (in-process)      6.0     6.9        159.9       411.3               0.22   16
2 local processes                 2.5     4.1        379.7       773.6               0.17   16  rows
"""


def test_the_old_sweep_table_is_read_by_its_headings(bench):
    # positional reading took the old table's wall seconds (15.9) for its rate
    assert bench.sweep_row(OLD_SWEEP) == {"per_min": 60.3, "steady_per_min": None}
    assert bench.sweep_row(NEW_SWEEP) == {"per_min": 379.7, "steady_per_min": 773.6}


def _row(cycle_s, cpu_s):
    return {"cycle_s": cycle_s, "cycle_cpu_s": cpu_s}


def test_a_target_is_met_when_old_over_new_reaches_the_issues_ratio(bench):
    # the old code 3x slower here than in the issue (1.83 against 0.61 s at 10k)
    rows = {
        ("displacement", "10k"): (_row(1.83, 1.80), _row(0.40, 0.40)),  # 4.575 >= 4.07
        ("displacement", "40k"): (_row(4.2, 4.2), _row(2.0, 2.0)),  # 2.1 < 1.4 / 0.6
        ("force", "10k"): (_row(3.45, 3.45), _row(0.80, 0.70)),  # wall 4.31 < 4.6
    }
    table = {r["target"]: r for r in bench.target_rows(rows, None, 9.0, sweep_samples=16)}
    d10 = table["10k displacement <= 0.15 s"]
    assert d10["met"] and d10["needed"] == pytest.approx(0.61 / 0.15, rel=1e-12)
    assert d10["scaled"] == f"{0.40 / 3.0:.3f} s"
    d40 = table["40k displacement <= 0.6 s"]
    # the 40k old figure on the issue's machine estimated with the 10k row's factor 3
    assert d40["issue_old"] == "1.40 s (est.)"
    assert d40["needed"] == pytest.approx(1.4 / 0.6, rel=1e-12) and not d40["met"]
    f10 = table["10k force <= 0.25 s"]
    assert not f10["met"]  # the CPU ratio passes (4.93), the wall ratio does not
    assert "40k force <= 0.6 s" not in table  # no 40k force row measured
    corroborate = table["cold corroborate <= 10 s"]
    assert corroborate["met"] and corroborate["scaled"] == "3.0 s (est.)"  # 9 s / 3
    corroborate = bench.target_rows(rows, None, 12.0, sweep_samples=16)[-1]
    assert not corroborate["met"] and corroborate["met_scaled"]
    assert bench._verdict(corroborate) == "yes (est.); here no"


def test_the_sweep_target_compares_the_ratio_with_600_over_270(bench):
    sweep = ({"per_min": 60.3, "steady_per_min": None}, {"per_min": 130.0, "steady_per_min": 200.0})
    (row,) = bench.target_rows({}, sweep, None, sweep_samples=16)
    assert row["needed"] == pytest.approx(600 / 270, rel=1e-12)
    assert not row["met"]  # 2.156 < 2.222
    sweep[1]["per_min"] = 134.1  # 2.2239
    (row,) = bench.target_rows({}, sweep, None, sweep_samples=16)
    assert row["met"]

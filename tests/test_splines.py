"""adaptive_wear.splines against scipy.interpolate, bit for bit (issue 15: the profiles'
interpolants without importing scipy.interpolate)."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.interpolate import CubicSpline, PchipInterpolator

from adaptive_wear import profiles, splines


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    # bitwise, NaN included (np.array_equal would take 0.0 == -0.0)
    assert a.tobytes() == b.tobytes()


def _periodic_data(rng, n):
    t = np.sort(rng.uniform(0.0, 100.0, n))
    t = np.unique(np.round(t, 6))
    y = rng.normal(0.0, rng.choice([1e-3, 1.0, 3000.0]), len(t))
    tt = np.append(t, t[0] + 100.0)
    yy = np.append(y, y[0])
    return tt, yy


def _queries(rng, lo, hi, knots):
    q = rng.uniform(lo - 150.0, hi + 150.0, 500)
    # the knots themselves, their neighbours, the ends, and values scipy maps specially
    extra = [knots, np.nextafter(knots, -np.inf), np.nextafter(knots, np.inf)]
    special = [np.nan, -0.0, 0.0, lo, hi, lo - 100.0, hi + 100.0, 1e6, -1e6]
    return np.concatenate([q, *extra, special])


@pytest.mark.parametrize("seed", range(30))
def test_periodic_cubic_is_scipy_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    tt, yy = _periodic_data(rng, int(rng.integers(4, 260)))
    ours = splines.periodic_cubic(tt, yy)
    ref = CubicSpline(tt, yy, bc_type="periodic")
    q = _queries(rng, tt[0], tt[-1], tt)
    _same(ours(q), ref(q))
    _same(ours(q.reshape(-1, 1)), ref(q.reshape(-1, 1)))  # shape kept
    _same(ours(12.5), ref(12.5))  # a scalar


@pytest.mark.parametrize("seed", range(30))
def test_pchip_is_scipy_bit_for_bit(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(4, 80))
    x = np.unique(np.round(np.sort(rng.uniform(-200.0, 300.0, n)), 6))
    # flat runs, sign changes and steps: the branches of PCHIP's derivative rule
    y = rng.normal(0.0, 1.0, len(x))
    y[rng.random(len(x)) < 0.2] = 0.0
    y = np.where(rng.random(len(x)) < 0.2, np.roll(y, 1), y)
    ours = splines.pchip(x, y)
    ref = PchipInterpolator(x, y)
    q = _queries(rng, x[0], x[-1], x)
    _same(ours(q), ref(q))


def test_shipped_profiles_are_scipy_bit_for_bit():
    """The built-in profiles' PCHIP samples and their periodic resampling (what every
    CycleModel computes) equal scipy's."""
    t = 100.0 * np.arange(profiles._BUILTIN_POINTS) / profiles._BUILTIN_POINTS
    for knots in (
        profiles._FLEXION,
        profiles._AXIAL,
        profiles._AP_MM,
        profiles._IE_DEG,
        profiles._AP_FORCE_N,
        profiles._IE_TORQUE_NM,
    ):
        k = np.asarray(knots, dtype=float)
        tt = np.concatenate([k[:, 0] - 100, k[:, 0], k[:, 0] + 100, [k[0, 0] + 200]])
        yy = np.concatenate([k[:, 1], k[:, 1], k[:, 1], [k[0, 1]]])
        _same(profiles.periodic_pchip(knots)(t), PchipInterpolator(tt, yy)(t))
    for name in profiles.BUILTIN:
        p = profiles.builtin_profile(name)
        for n in (50, 100, 101, 360):
            r = profiles.resample(p, n)
            for col, v in p.columns.items():
                tt = np.append(p.time_pct, p.time_pct[0] + 100.0)
                ref = CubicSpline(tt, np.append(v, v[0]), bc_type="periodic")
                _same(r.columns[col], ref(100.0 * np.arange(n) / n))
        q = np.linspace(-250.0, 250.0, 777)
        at = p.at(q)
        for col, v in p.columns.items():
            tt = np.append(p.time_pct, p.time_pct[0] + 100.0)
            ref = CubicSpline(tt, np.append(v, v[0]), bc_type="periodic")
            _same(at[col], ref(np.mod(q, 100.0)))


def test_library_csv_profiles_resample_as_scipy():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "cases" / "library" / "profiles"
    files = sorted(folder.glob("*.csv"))
    assert files
    for f in files:
        try:
            p = profiles.load_profile_csv(f, "displacement")
        except Exception:  # noqa: BLE001 - a force-control table
            p = profiles.load_profile_csv(f, "force")
        r = profiles.resample(p, 100)
        for col, v in p.columns.items():
            tt = np.append(p.time_pct, p.time_pct[0] + 100.0)
            ref = CubicSpline(tt, np.append(v, v[0]), bc_type="periodic")
            _same(r.columns[col], ref(np.arange(100.0)))


def test_refusals_and_fallbacks_as_scipy():
    with pytest.raises(ValueError, match="strictly increasing"):
        splines.periodic_cubic([0.0, 2.0, 1.0, 3.0, 4.0], [0.0, 1.0, 2.0, 3.0, 0.0])
    with pytest.raises(ValueError, match="identical"):
        splines.periodic_cubic([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 2.0, 3.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        splines.pchip([0.0, 1.0, 2.0, 3.0], [0.0, np.nan, 2.0, 3.0])
    # two or three points: scipy's own classes (their special cases)
    x, y = [0.0, 40.0, 100.0], [1.0, -2.0, 1.0]
    q = np.linspace(-10.0, 110.0, 25)
    _same(splines.periodic_cubic(x, y)(q), CubicSpline(x, y, bc_type="periodic")(q))
    _same(splines.pchip(x[:2], y[:2])(q), PchipInterpolator(x[:2], y[:2])(q))


def test_profiles_and_cli_do_not_import_scipy_interpolate():
    """The cycle's modules and the CLI's commands leave scipy.interpolate unimported (it
    cost every command 0.3 s), and a built-in profile resamples without it."""
    code = (
        "import sys\n"
        "import adaptive_wear.cli, adaptive_wear.commands, adaptive_wear.cycle\n"
        "import adaptive_wear.run, adaptive_wear.sweep, adaptive_wear.corroborate\n"
        "from adaptive_wear import profiles\n"
        "profiles.resample(profiles.builtin_profile('iso14243-1-walking'), 100)\n"
        "bad = sorted(m for m in sys.modules if m.startswith(('scipy.interpolate', "
        "'scipy.optimize')))\n"
        "print(bad)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"

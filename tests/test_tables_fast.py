"""``writers.tables`` writes plain tables without pandas, byte for byte as pandas does
(issue 15: pandas' import was about a sixth of a command's start-up).

The reference is pandas' own ``DataFrame.to_csv(index=False, float_format="%.10g",
lineterminator="\\n")`` of the same data; random tables mix every kind of value the fast
path takes (floats with NaN, inf, -0.0, tiny and huge magnitudes; ints; ints mixed with
floats; strings with commas, quotes and line breaks) and the ones it leaves to pandas.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from adaptive_wear.writers import tables


def _pandas(data, columns=None) -> str:
    if isinstance(data, dict):
        frame = pd.DataFrame(dict(data))
    else:
        order = list(dict.fromkeys(k for rec in data for k in rec))
        frame = pd.DataFrame.from_records(list(data), columns=order)
    if columns is not None:
        frame = frame.loc[:, list(columns)]
    return frame.to_csv(index=False, float_format="%.10g", lineterminator="\n")


def _floats(rng, n):
    v = rng.choice(
        [
            rng.normal() * 10.0 ** rng.integers(-12, 12),
            math.nan,
            math.inf,
            -math.inf,
            -0.0,
            0.0,
            1.0,
            1e-300,
            123456789.123456789,
            float(rng.integers(-1000, 1000)),
        ],
        size=n,
    )
    return [float(x) for x in v]


TEXTS = ["a", "", "with, comma", 'say "hi"', "two\nlines", "tab\there", "ünï", " pad "]


def _column(rng, n, kind):
    if kind == "float":
        return _floats(rng, n)
    if kind == "int":
        return [int(x) for x in rng.integers(-(10**12), 10**12, size=n)]
    if kind == "mixed":  # ints and floats: pandas makes a float64 column
        return [int(x) if rng.random() < 0.5 else f for x, f in
                zip(rng.integers(-99, 99, size=n), _floats(rng, n), strict=True)]  # fmt: skip
    if kind == "str":
        return [str(rng.choice(TEXTS)) for _ in range(n)]
    if kind == "np":  # numpy scalars, as rows built from arrays hold
        return [np.float64(x) for x in _floats(rng, n)]
    # left to pandas
    if kind == "none":
        return [None if rng.random() < 0.5 else 1.5 for _ in range(n)]
    if kind == "bool":
        return [bool(rng.random() < 0.5) for _ in range(n)]
    if kind == "strnum":
        return ["x" if rng.random() < 0.5 else 2.5 for _ in range(n)]
    raise AssertionError(kind)


KINDS = ["float", "int", "mixed", "str", "np", "none", "bool", "strnum"]


@pytest.mark.parametrize("seed", range(40))
def test_records_and_columns_are_pandas_bytes(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 12))
    kinds = [str(k) for k in rng.choice(KINDS[:5] if seed % 2 else KINDS, size=6)]
    cols = {f"c{j}_{k}": _column(rng, n, k) for j, k in enumerate(kinds)}
    records = [{name: col[i] for name, col in cols.items()} for i in range(n)]
    assert tables.csv_text(records) == _pandas(records)
    assert tables.csv_text(cols) == _pandas(cols)
    pick = [str(c) for c in rng.permutation(list(cols))[:3]]
    assert tables.csv_text(records, columns=pick) == _pandas(records, columns=pick)


def test_arrays_are_pandas_bytes():
    rng = np.random.default_rng(5)
    data = {
        "t_s": np.linspace(0.0, 1.0, 101),
        "force_N": rng.normal(size=101) * 1e3,
        "step": np.arange(101),
        "small": np.arange(101, dtype=np.int32),
        "gap": np.where(rng.random(101) < 0.2, np.nan, rng.random(101)),
        "f32": rng.random(101).astype(np.float32),  # left to pandas
        "flag": rng.random(101) < 0.5,  # left to pandas
    }
    assert tables.csv_text(data) == _pandas(data)
    for drop in ("f32", "flag"):
        data.pop(drop)
        assert tables.csv_text(data) == _pandas(data)


def test_the_fast_path_is_taken_for_plain_tables_only():
    assert tables._plain_columns([{"a": 1.0, "b": "x", "c": 3}]) is not None
    assert tables._plain_columns({"a": np.zeros(3), "b": [1, 2, 3]}) is not None
    for data in (
        [{"a": 1.0}, {"b": 2.0}],  # a missing key: pandas writes NaN
        [{"a": None}],
        [{"a": True}],
        [{"a": "x"}, {"a": 1}],
        [{"a": 2**60}, {"a": 0.5}],  # not exact as a float64
        {"a": np.zeros(3), "b": [1, 2]},  # lengths differ: pandas raises
        {"a": 1.0},  # a scalar: pandas broadcasts or raises
        [],
    ):
        assert tables._plain_columns(data) is None, data


def test_errors_are_the_same(tmp_path):
    with pytest.raises(KeyError, match="columns not in the table: z"):
        tables.write_csv(tmp_path / "t.csv", [{"a": 1.0}], columns=["a", "z"])
    with pytest.raises(TypeError, match="record 1 is a list"):
        tables.write_csv(tmp_path / "t.csv", [{"a": 1.0}, [2.0]])
    with pytest.raises(ValueError):
        tables.write_csv(tmp_path / "t.csv", {"a": np.zeros(3), "b": [1, 2]})
    out = tables.write_csv(tmp_path / "t.csv", pd.DataFrame({"a": [0.1]}))
    assert out.read_text() == "a\n0.1\n"


def test_writing_plain_tables_does_not_import_pandas(tmp_path):
    code = (
        "import sys, numpy as np\n"
        "from adaptive_wear.writers import write_csv\n"
        f"write_csv({str(tmp_path / 'a.csv')!r}, [{{'a': 1.5, 'b': 'x'}}])\n"
        f"write_csv({str(tmp_path / 'b.csv')!r}, {{'t': np.arange(3.0)}})\n"
        "import adaptive_wear.run, adaptive_wear.corroborate, adaptive_wear.cli\n"
        "assert 'pandas' not in sys.modules, 'pandas was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert (tmp_path / "a.csv").read_text() == "a,b\n1.5,x\n"


def test_report_cells_are_the_escaped_ones():
    """report.html's table cells skip html.escape for numbers: the same text as before."""
    import html

    from adaptive_wear.writers import report

    def old_cell(text):
        try:
            f = float(text)
        except ValueError:
            return html.escape(str(text), quote=True)
        if text.strip().lstrip("+-").isdigit():
            return html.escape(str(text), quote=True)
        return html.escape(report._num(f), quote=True)

    rng = np.random.default_rng(3)
    texts = [" 12 ", "+7", "-0", "1_000", "nan", "-inf", "inf", "1e400", "0x1", "a<b", "&",
             '"q"', "'", "", " ", "1.5e-7", "\u0661\u0662", "NaN", "+.5", "5."]  # fmt: skip
    texts += [repr(float(x)) for x in rng.normal(size=200) * 10.0 ** rng.integers(-9, 9, 200)]
    texts += [str(int(x)) for x in rng.integers(-(10**15), 10**15, size=50)]
    for t in texts:
        assert report._cell(t) == old_cell(t), t

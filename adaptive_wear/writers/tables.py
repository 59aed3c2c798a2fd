"""CSV tables (history, per-step cycle data, comparisons) for pandas and spreadsheets.

Floats are written with ``%.10g``; column order is kept (a DataFrame's own order, or the
order in which keys first appear in a list of records); no index column; ``\\n`` line ends.

The text is pandas' ``DataFrame.to_csv`` (``index=False``, ``float_format="%.10g"``) byte
for byte. Tables of plain columns (every value of a column a float, an int, a mix of the
two, or a string; float64 and integer arrays) are written here with the standard ``csv``
module, as pandas writes them, without importing pandas (issue 15: its import was about a
sixth of a command's start-up, before any worker could start). Anything else (a
DataFrame, None, booleans, other dtypes, missing keys, mixed strings and numbers) goes
through pandas itself. ``tests/test_tables_fast.py`` checks the two paths agree.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from adaptive_wear.writers.atomic import write_text_atomic

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["write_csv", "read_csv", "FLOAT_FORMAT"]

FLOAT_FORMAT = "%.10g"
# integers a float64 column holds exactly, as pandas converts them (beyond this a mixed
# column may stay an object column, whose floats pandas writes with repr)
_EXACT_INT = 2**53


def _is_frame(data: Any) -> bool:
    import sys

    pd = sys.modules.get("pandas")  # a DataFrame exists only if pandas was imported
    return pd is not None and isinstance(data, pd.DataFrame)


def _frame(data: Any) -> pd.DataFrame:
    import pandas as pd

    if isinstance(data, pd.DataFrame):
        return data
    if isinstance(data, Mapping):
        return pd.DataFrame(dict(data))
    records = list(data)
    _check_records(records)
    order: dict[str, None] = {}
    for rec in records:
        for key in rec:
            order.setdefault(key, None)
    return pd.DataFrame.from_records(records, columns=list(order))


def _check_records(records: list) -> None:
    for k, rec in enumerate(records):
        if not isinstance(rec, Mapping):
            raise TypeError(f"record {k} is a {type(rec).__name__}, expected a mapping")


def _text_column(values: Sequence[Any]) -> list[str] | None:
    """A list column as pandas writes it, or None when pandas must decide (see module)."""
    kinds = set()
    for v in values:
        if isinstance(v, bool | np.bool_):
            return None
        if isinstance(v, float):  # np.float64 too
            kinds.add("f")
        elif isinstance(v, int | np.integer):
            kinds.add("i")
        elif isinstance(v, str):
            kinds.add("s")
        else:
            return None
    if not kinds:
        return None
    if kinds == {"s"}:
        return list(values)
    if kinds == {"i"}:
        return [str(v) for v in values]
    if "s" in kinds:
        return None
    if kinds == {"f", "i"} and any(
        isinstance(v, int | np.integer) and abs(int(v)) > _EXACT_INT for v in values
    ):
        return None
    return ["" if v != v else FLOAT_FORMAT % v for v in values]


def _array_column(values: np.ndarray) -> list[str] | None:
    if values.ndim != 1:
        return None
    if values.dtype == np.float64:
        return ["" if v != v else FLOAT_FORMAT % v for v in values.tolist()]
    if values.dtype.kind in "iu":
        return [str(v) for v in values.tolist()]
    return None


def _plain_columns(data: Any) -> tuple[list[str], list[list[str]]] | None:
    """(names, text columns) of a table pandas would write the same way, or None."""
    if isinstance(data, Mapping):
        names, texts, n = [], [], None
        for name, col in data.items():
            if isinstance(col, np.ndarray):
                text = _array_column(col)
            elif isinstance(col, list | tuple):
                text = _text_column(col)
            else:
                return None
            if text is None or not isinstance(name, str) or (n is not None and len(text) != n):
                return None
            n = len(text)
            names.append(name)
            texts.append(text)
        if not names or not n:
            return None
        return names, texts
    records = list(data)
    _check_records(records)
    if not records:
        return None
    order: dict[str, None] = {}
    for rec in records:
        for key in rec:
            order.setdefault(key, None)
    names = list(order)
    if not all(isinstance(name, str) for name in names):
        return None
    texts = []
    for name in names:
        try:
            col = [rec[name] for rec in records]
        except KeyError:  # pandas fills a missing key with NaN
            return None
        text = _text_column(col)
        if text is None:
            return None
        texts.append(text)
    return names, texts


def _csv_text(names: Sequence[Any], texts: Sequence[Sequence[str]]) -> str:
    buf = io.StringIO()
    # pandas' to_csv writes through this module with these settings
    writer = csv.writer(buf, lineterminator="\n", quoting=csv.QUOTE_MINIMAL)
    writer.writerow(names)
    writer.writerows(zip(*texts, strict=True))
    return buf.getvalue()


def csv_text(
    frame_or_records: pd.DataFrame | Iterable[Mapping[str, Any]] | Mapping[str, Sequence],
    *,
    columns: Sequence[str] | None = None,
    path: str | os.PathLike = "table",
) -> str:
    """The CSV text :func:`write_csv` writes (``path`` names the table in errors)."""
    data = frame_or_records
    if not _is_frame(data):
        if not isinstance(data, Mapping):
            data = list(data)
        plain = _plain_columns(data)
        if plain is not None:
            names, texts = plain
            if columns is not None:
                columns = list(columns)
                missing = [c for c in columns if c not in names]
                if missing:
                    raise KeyError(
                        f"{path}: columns not in the table: {', '.join(map(str, missing))}"
                    )
                where = {name: k for k, name in enumerate(names)}
                texts = [texts[where[c]] for c in columns]
                names = columns
            return _csv_text(names, texts)
    frame = _frame(data)
    if columns is not None:
        columns = list(columns)
        missing = [c for c in columns if c not in frame.columns]
        if missing:
            raise KeyError(f"{path}: columns not in the table: {', '.join(map(str, missing))}")
        frame = frame.loc[:, columns]
    return frame.to_csv(index=False, float_format=FLOAT_FORMAT, lineterminator="\n")


def write_csv(
    path: str | os.PathLike,
    frame_or_records: pd.DataFrame | Iterable[Mapping[str, Any]] | Mapping[str, Sequence],
    *,
    columns: Sequence[str] | None = None,
) -> Path:
    """Write a table to CSV atomically.

    frame_or_records : a DataFrame, a list of dicts (one per row) or a dict of columns
    columns : the columns to write and their order (each must exist); default all, in order

    Returns the target path.
    """
    return write_text_atomic(path, csv_text(frame_or_records, columns=columns, path=path))


def read_csv(path: str | os.PathLike, **kwargs: Any) -> pd.DataFrame:
    """Read a CSV written by :func:`write_csv` (extra keywords go to ``pandas.read_csv``)."""
    import pandas as pd

    return pd.read_csv(path, **kwargs)

"""Atomic file output: every file the project writes goes through here.

A target is never half-written: the content goes to a temporary file in the same directory
(``.<name>.tmp-<pid>-<k>[<suffix>]``, so ``os.replace`` stays on one file system and is
atomic), and only a complete file is moved onto the target. If the writer raises, the
temporary file is removed and the target (old content or absent) is left untouched.

What a crash leaves (docs/outputs.md): each file's content is fsynced once, before its
rename, so a target holds its old content (or is absent) or the whole new content, never
part of it, after a killed process or a crashed machine. Files are renamed one at a time
in the order they are written: a crash between two writes leaves the earlier files new and
the later ones as they were (a job folder's manifest lists a file before the file is
written, so a rerun cleans what a crash left). The folder is not fsynced: after a crash of
the machine a rename of its last moments may be lost, leaving the old file whole.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import enum
import itertools
import json
import math
import os
import signal
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "atomic_write",
    "write_text_atomic",
    "write_json_atomic",
    "to_jsonable",
    "add_write_observer",
    "remove_write_observer",
    "rename_count",
]

_counter = itertools.count()
_counter_lock = threading.Lock()
_observers: list[Callable[[Path], None]] = []
_renames = 0

#: test hook: SIGKILL this process right after its N-th atomic rename (see module docstring)
KILL_AFTER_RENAME_ENV = "ADAPTIVE_WEAR_KILL_AFTER_RENAME"


def add_write_observer(fn: Callable[[Path], None]) -> None:
    """Call ``fn(target)`` before every atomic write (of any file) in this process."""
    with _counter_lock:
        _observers.append(fn)


def remove_write_observer(fn: Callable[[Path], None]) -> None:
    with _counter_lock:
        with contextlib.suppress(ValueError):
            _observers.remove(fn)


def rename_count() -> int:
    """Atomic renames made by this process so far (for the fault-injection tests)."""
    return _renames


def notify_written(path: str | os.PathLike) -> None:
    """Tell this process's observers of a file another process wrote atomically for it
    (a forked child's writes reach only the child's observers, e.g. the job manifest)."""
    _notify(Path(path))


def _notify(path: Path) -> None:
    with _counter_lock:
        observers = list(_observers)
    for fn in observers:
        fn(path)


def _replace(tmp: Path, path: Path) -> None:
    global _renames
    os.replace(tmp, path)
    with _counter_lock:
        _renames += 1
        n = _renames
    limit = os.environ.get(KILL_AFTER_RENAME_ENV)
    if limit and n == int(limit):
        os.kill(os.getpid(), signal.SIGKILL)


def _temp_name(path: Path, keep_suffix: bool) -> Path:
    with _counter_lock:
        k = next(_counter)
    suffix = path.suffix if keep_suffix else ""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{k}{suffix}")


def _fsync_file(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(
    path: str | os.PathLike, *, keep_suffix: bool = True, synced: bool = False
) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it onto ``path``.

    keep_suffix : end the temporary name with the target's suffix (``.vtp``, ``.png``) for
        writers that choose the format from the file name.
    synced : the body fsynced the temporary file itself (its content is on disk before
        the rename); else it is fsynced here. One fsync per file either way: a second
        one of the same, clean file cost 4 ms of wall per file on this shared machine's
        disk (issue 15: about ten atomic writes per corroborate case).

    The caller must create the file at the yielded path. If the body raises (or does not
    create the file), the temporary file is removed, the exception propagates and the target
    is unchanged. Parent directories are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _notify(path)
    tmp = _temp_name(path, keep_suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"writer did not create the temporary file {tmp} for {path}")
        if not synced:
            _fsync_file(tmp)
        _replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write(
    path: str | os.PathLike, writer_fn: Callable[[Path], Any], *, keep_suffix: bool = True
) -> Path:
    """Call ``writer_fn(tmp_path)`` and atomically move the result onto ``path``.

    Returns the target path.
    """
    path = Path(path)
    with atomic_path(path, keep_suffix=keep_suffix) as tmp:
        writer_fn(tmp)
    return path


def write_text_atomic(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (newlines written as given)."""
    path = Path(path)
    with atomic_path(path, synced=True) as tmp:
        with open(tmp, "w", encoding=encoding, newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
    return path


def to_jsonable(obj: Any) -> Any:
    """Plain-JSON version of ``obj``.

    numpy scalars and arrays become numbers and (nested) lists; NaN and +-inf become None
    (JSON has neither); tuples and sets become lists (sets sorted when possible); Paths,
    enums and dates become strings; mapping keys become strings; dataclass-like objects are
    not guessed at (TypeError).
    """
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, complex | np.complexfloating):
        raise TypeError(f"complex value {obj!r} has no JSON form")
    if isinstance(obj, np.ndarray):
        return [to_jsonable(v) for v in obj.tolist()] if obj.ndim else to_jsonable(obj.item())
    if isinstance(obj, Mapping):
        return {_key(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, set | frozenset):
        items = list(obj)
        with contextlib.suppress(TypeError):
            items = sorted(items)
        return [to_jsonable(v) for v in items]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, _dt.datetime | _dt.date | _dt.time):
        return obj.isoformat()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def _key(k: Any) -> str:
    if isinstance(k, str):
        return k
    v = to_jsonable(k)
    if isinstance(v, str):
        return v
    if v is None or isinstance(v, bool | int | float):
        return json.dumps(v)
    raise TypeError(f"mapping key {k!r} cannot be a JSON key")


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int = 2) -> Path:
    """Write ``obj`` as JSON (indent 2, NaN -> null, numpy converted) atomically."""
    text = json.dumps(to_jsonable(obj), indent=indent, allow_nan=False, ensure_ascii=False)
    return write_text_atomic(path, text + "\n")

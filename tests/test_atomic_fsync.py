"""The atomic writer's fsyncs (issue 15): one per file, on the complete temporary file,
before the rename; a failure between writes leaves no partial file."""

from __future__ import annotations

import os

import pytest

from adaptive_wear.writers import atomic


@pytest.fixture
def events(monkeypatch):
    """Record every fsync (the path of the fd and its size) and rename, in order."""
    log: list[tuple] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        path = os.readlink(f"/proc/self/fd/{fd}")
        log.append(("fsync", os.path.basename(path), os.fstat(fd).st_size))
        return real_fsync(fd)

    def replace(src, dst):
        log.append(("rename", os.path.basename(str(src)), os.path.basename(str(dst))))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    return log


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_text_written_atomically_is_fsynced_once_whole_before_its_rename(tmp_path, events):
    text = "a,b\n" + "1.5,2\n" * 1000
    atomic.write_text_atomic(tmp_path / "t.csv", text)
    assert [e[0] for e in events] == ["fsync", "rename"]
    (_, synced, size), (_, src, dst) = events
    assert synced == src and src.startswith(".t.csv.tmp-") and dst == "t.csv"
    assert size == len(text.encode())  # the whole content, before the rename
    assert (tmp_path / "t.csv").read_text() == text


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_other_writers_temporary_file_fsynced_once_before_its_rename(tmp_path, events):
    # a writer that only creates the file (savefig, VTK): atomic_path syncs it
    with atomic.atomic_path(tmp_path / "f.png") as tmp:
        tmp.write_bytes(b"\x89PNG" + b"x" * 5000)
    assert [e[0] for e in events] == ["fsync", "rename"]
    assert events[0][1] == events[1][1] and events[0][2] == 5004
    events.clear()
    atomic.write_json_atomic(tmp_path / "s.json", {"a": [1.0, 2.0]})
    assert [e[0] for e in events] == ["fsync", "rename"]


def test_failure_between_writes_leaves_whole_files_only(tmp_path):
    # a set of files written one after the other: the writer of the second fails midway
    atomic.write_text_atomic(tmp_path / "one.txt", "old one\n")
    atomic.write_text_atomic(tmp_path / "two.txt", "old two\n")
    atomic.write_text_atomic(tmp_path / "one.txt", "new one\n")

    def half(tmp):
        with open(tmp, "w") as fh:
            fh.write("new tw")  # part of the new content, then the writer fails
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic.atomic_write(tmp_path / "two.txt", half)
    assert (tmp_path / "one.txt").read_text() == "new one\n"  # the earlier write: new
    assert (tmp_path / "two.txt").read_text() == "old two\n"  # the failed one: old, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.txt", "two.txt"]  # no temp

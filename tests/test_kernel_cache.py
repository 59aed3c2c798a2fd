"""kernel_cache: a cached kernel whose callee's file changed is compiled again.

numba keys its cache on the caller's own file only; these tests make that stale cache on a
small package of two files and check that ``clear_stale`` removes it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from adaptive_wear import kernel_cache

pytest.importorskip("numba")

CALLER = """
import numba
from callee import value

@numba.njit(cache=True)
def read():
    return value()
"""


def _callee(n: int) -> str:
    return f"import numba\n\n@numba.njit(cache=True)\ndef value():\n    return {n}\n"


def _run(pkg) -> int:
    """caller.read() in a fresh process, after ``clear_stale`` on its cache folder."""
    code = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(pkg)!r})
        from pathlib import Path
        from adaptive_wear import kernel_cache
        import caller
        folder = Path(caller.read._cache._cache_path)
        kernel_cache.clear_stale(folder, package=Path({str(pkg)!r}))
        print(caller.read())
        """
    )
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


def test_a_changed_callee_file_is_compiled_again(tmp_path):
    (tmp_path / "caller.py").write_text(CALLER)
    (tmp_path / "callee.py").write_text(_callee(1))
    assert _run(tmp_path) == 1  # compiled, cached, stamp written
    (tmp_path / "callee.py").write_text(_callee(2))
    st = (tmp_path / "callee.py").stat()
    os.utime(tmp_path / "callee.py", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    # numba alone would load caller's cached code with the old callee (numba 0.68.1)
    assert _run(tmp_path) == 2
    assert _run(tmp_path) == 2  # the new cache is kept and used


def test_only_a_kernel_files_change_clears_the_packages_cache(tmp_path):
    pkg, cache = tmp_path / "pkg", tmp_path / "cache"
    pkg.mkdir()
    cache.mkdir()
    (pkg / "kern.py").write_text(_callee(1))
    (pkg / "plain.py").write_text("X = 1\n")
    ours = ["kern.value-3.py311.nbi", "kern.value-3.py311.1.nbc"]
    theirs = "elsewhere.f-1.py311.nbi"  # a module of another package in the same folder

    def fill():
        for name in [*ours, theirs]:
            (cache / name).write_bytes(b"x")

    fill()
    assert kernel_cache.clear_stale(cache, package=pkg) == 2  # no stamp yet
    assert sorted(p.name for p in cache.iterdir()) == [kernel_cache.STAMP, theirs]
    fill()
    assert kernel_cache.clear_stale(cache, package=pkg) == 0  # unchanged sources
    (pkg / "plain.py").write_text("X = 2\n")  # not a kernel file
    assert kernel_cache.clear_stale(cache, package=pkg) == 0
    (pkg / "kern.py").write_text(_callee(3))
    assert kernel_cache.clear_stale(cache, package=pkg) == 2
    assert (cache / theirs).exists()
    stamp = (cache / kernel_cache.STAMP).read_text().strip()
    assert stamp == kernel_cache.sources_digest(pkg)


def test_the_packages_kernels_share_one_checked_folder():
    from adaptive_wear import contact_kernel, step_kernel

    folder = contact_kernel._pose._cache._cache_path
    assert step_kernel._run._cache._cache_path == folder
    stamp = (kernel_cache.Path(folder) / kernel_cache.STAMP).read_text().strip()
    assert stamp == kernel_cache.sources_digest()

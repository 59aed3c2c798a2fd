"""numba's on-disk cache of the package's kernels, kept consistent with their sources.

numba keys a cached function on the timestamp of its own source file only (its caching
notes: "cache invalidation fails to recognize changes in symbols defined in another file";
numba PRs 8396 and 9563 would extend it, unmerged). The compiled step loop
(``step_kernel._run``) contains code from five other files, and several kernels call
``contact_kernel``'s, so after an update of a checkout (``git pull``) that changes a
callee's file, a cached caller would run the old callee without a warning. On import of
``contact_kernel``, :func:`clear_stale` compares a SHA-256 of every kernel source file of
the package with the stamp kept in the cache folder and, when they differ, removes the
package's cached kernels there; numba compiles them again on first use (a few tens of
seconds once) and writes a new cache.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
#: the stamp's file name in the cache folder (the SHA-256 of the kernel sources)
STAMP = "adaptive_wear-kernels.sha256"


def sources_digest(package: Path = PACKAGE) -> str:
    """SHA-256 (hex) over the name and content of every ``*.py`` file of ``package`` that
    compiles kernels (mentions ``njit``), in name order."""
    h = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            h.update(path.name.encode() + b"\0" + text + b"\0")
    return h.hexdigest()


def clear_stale(cache_dir: Path, *, package: Path = PACKAGE) -> int:
    """Remove the cached kernels (``<module>.*.nbi``, ``.nbc``) of ``package``'s modules from
    ``cache_dir`` unless its stamp matches the sources, then write the stamp. Returns the
    number of files removed. A folder that cannot be written is left alone (numba then
    caches elsewhere)."""
    cache_dir = Path(cache_dir)
    digest = sources_digest(package)
    stamp = cache_dir / STAMP
    try:
        if stamp.read_text().strip() == digest:
            return 0
    except OSError:
        pass
    if not cache_dir.is_dir() or not os.access(cache_dir, os.W_OK):
        return 0
    modules = {p.stem for p in package.glob("*.py")}
    removed = 0
    for path in cache_dir.iterdir():
        if path.suffix in (".nbi", ".nbc") and path.name.split(".", 1)[0] in modules:
            try:
                path.unlink()
                removed += 1
            except FileNotFoundError:  # another process cleared it first
                pass
    fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=".stamp-")
    with os.fdopen(fd, "w") as f:
        f.write(digest + "\n")
    os.replace(tmp, stamp)
    return removed


def check(dispatcher) -> int:
    """:func:`clear_stale` on the cache folder numba uses for ``dispatcher`` (a cached
    ``numba.njit`` function of this package); 0 when it has none."""
    cache = getattr(dispatcher, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    if path is None:
        return 0
    os.makedirs(path, exist_ok=True)
    return clear_stale(Path(path))

"""Keeps numba's on-disk kernel caches consistent with the package's sources.

numba's ``cache=True`` keys each cached kernel on the modification time and size of the one
source file that defines it. A kernel that calls jitted functions of *another* module (the LBM
kernels call the generated per-cell code of ``kernels_generated.py``; the jet coupling calls
geometry helpers) is therefore loaded stale from the cache after that other module changed, for
example after ``git pull`` in an editable install; so is a kernel that captured a module-level
constant of another module as a compile-time value. To rule that out, :func:`refresh_stale_caches`
hashes every ``.py`` file of the subpackages that hold jitted code (:data:`JIT_SUBPACKAGES`); when
the digest differs from the one recorded with the caches, it deletes their numba cache files
(``__pycache__/*.nbi`` and ``*.nbc``) so that every kernel recompiles once, and records the new
digest. Edits elsewhere (the learner, the experiments) leave the caches alone.

It runs once per process at ``import mlprl`` (hashing ~0.4 MB of sources, about a millisecond).
Only the default cache location (``__pycache__`` beside the sources) is managed: with
``NUMBA_CACHE_DIR`` set, or where the package folder is read-only (numba then caches in a user-wide
folder), stale caches must be cleared by hand (delete that folder).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

JIT_SUBPACKAGES: tuple[str, ...] = ("lbm", "bodies", "envs")
"""Subpackages whose sources the jitted kernels are compiled from (jitted code and the constants
and functions it uses live only there)."""

STAMP_NAME = "mlprl-jit-sources.sha256"
"""File in the package's top-level ``__pycache__`` holding the digest the caches were built from."""


def _jit_dirs(package_dir: Path) -> list[Path]:
    return [package_dir / name for name in JIT_SUBPACKAGES if (package_dir / name).is_dir()]


def sources_digest(package_dir: Path) -> str:
    """SHA-256 over the relative paths and bytes of the ``.py`` files of the jitted subpackages."""
    h = hashlib.sha256()
    files = sorted(p for d in _jit_dirs(package_dir) for p in d.rglob("*.py"))
    for path in files:
        h.update(path.relative_to(package_dir).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def cache_files(package_dir: Path) -> list[Path]:
    """numba index and data files in the jitted subpackages' ``__pycache__`` folders."""
    out: list[Path] = []
    for cache_dir in (c for d in _jit_dirs(package_dir) for c in d.rglob("__pycache__")):
        out.extend(p for p in cache_dir.iterdir() if p.suffix in (".nbi", ".nbc"))
    return sorted(out)


def refresh_stale_caches(package_dir: Path | None = None) -> bool:
    """Delete the package's numba caches if its sources changed since they were built.

    Args:
        package_dir: the package folder (default: the installed ``mlprl`` folder).

    Returns:
        True when caches were deleted (sources changed or no digest was recorded), else False.
        Nothing happens, and False is returned, when the folder is not writable.
    """
    package_dir = Path(__file__).resolve().parent if package_dir is None else Path(package_dir)
    stamp_dir = package_dir / "__pycache__"
    if not os.access(package_dir, os.W_OK):
        return False
    digest = sources_digest(package_dir)
    stamp = stamp_dir / STAMP_NAME
    try:
        if stamp.read_text().strip() == digest:
            return False
    except OSError:
        pass
    for path in cache_files(package_dir):
        try:
            path.unlink()
        except OSError:  # a concurrent process removed it first, or it is not ours to remove
            pass
    try:
        stamp_dir.mkdir(exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=stamp_dir, prefix=".stamp-")
        with os.fdopen(fd, "w") as fh:
            fh.write(digest + "\n")
        os.replace(tmp, stamp)  # atomic: concurrent imports see the old or the new digest
    except OSError:
        pass
    return True

"""The numba cache guard (mlprl.jitcache): stale caches go, fresh ones stay, on a copy of a
package tree in a temporary folder (the real package's caches are not touched)."""

from __future__ import annotations

from pathlib import Path

from mlprl import jitcache


def _tree(root: Path) -> Path:
    pkg = root / "pkg"
    for sub in ("lbm", "envs/jfc", "rl"):
        (pkg / sub / "__pycache__").mkdir(parents=True)
    (pkg / "lbm" / "kernels.py").write_text("X = 1\n")
    (pkg / "envs" / "jfc" / "coupling.py").write_text("Y = 2\n")
    (pkg / "rl" / "sac.py").write_text("Z = 3\n")
    return pkg


def _caches(pkg: Path) -> list[Path]:
    files = [
        pkg / "lbm" / "__pycache__" / "kernels.step-10.py311.nbi",
        pkg / "lbm" / "__pycache__" / "kernels.step-10.py311.1.nbc",
        pkg / "envs" / "jfc" / "__pycache__" / "coupling.f-3.py311.nbi",
    ]
    for f in files:
        f.write_bytes(b"cached")
    return files


def test_first_run_clears_then_keeps_caches(tmp_path):
    """No recorded digest: caches of unknown provenance are removed; then they are kept."""
    pkg = _tree(tmp_path)
    files = _caches(pkg)
    assert jitcache.refresh_stale_caches(pkg) is True
    assert not any(f.exists() for f in files)
    files = _caches(pkg)
    assert jitcache.refresh_stale_caches(pkg) is False
    assert all(f.exists() for f in files)


def test_edit_of_any_jitted_module_clears_all_caches(tmp_path):
    """A change in one jitted subpackage's module invalidates the caches of every module (a kernel
    elsewhere may call it or have compiled in its constants); edits outside them do not."""
    pkg = _tree(tmp_path)
    jitcache.refresh_stale_caches(pkg)
    files = _caches(pkg)
    (pkg / "rl" / "sac.py").write_text("Z = 4\n")
    assert jitcache.refresh_stale_caches(pkg) is False
    assert all(f.exists() for f in files)
    (pkg / "lbm" / "kernels.py").write_text("X = 5\n")
    assert jitcache.refresh_stale_caches(pkg) is True
    assert not any(f.exists() for f in files)
    other = pkg / "rl" / "__pycache__" / "sac.cpython-311.pyc"
    other.write_bytes(b"bytecode")
    (pkg / "envs" / "jfc" / "coupling.py").write_text("Y = 6\n")
    assert jitcache.refresh_stale_caches(pkg) is True
    assert other.exists()  # only numba's .nbi / .nbc files are removed


def test_digest_depends_on_content_and_names(tmp_path):
    """Same bytes under another name, or other bytes under the same name, change the digest."""
    pkg = _tree(tmp_path)
    d0 = jitcache.sources_digest(pkg)
    (pkg / "lbm" / "kernels.py").rename(pkg / "lbm" / "kernels2.py")
    d1 = jitcache.sources_digest(pkg)
    (pkg / "lbm" / "kernels2.py").write_text("X = 1 \n")
    d2 = jitcache.sources_digest(pkg)
    assert len({d0, d1, d2}) == 3

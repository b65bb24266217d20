"""Run folders: naming, atomic files, the metrics log and the checkpoint store.

Layout of ``runs/<env>__<method>__<seed>__<time>/``::

    config.yaml            the resolved config (every field, defaults included)
    run.json               run metadata: env, method, seed, machine, status, counters, cost split
    metrics.csv            one row per scalar: step, wall_s, lattice_updates, stage, level, key, value
    tb/                    TensorBoard event files (the same scalars)
    stage_timeline.json    stage, kind, level, start/end step, wall seconds, lattice updates
    checkpoints/
        step-000001000/    one checkpoint: method/ (the method's own save) + runner.json
        latest.json        name of the newest complete checkpoint (replaced atomically)
    eval/                  evaluation results (JSON), e.g. final-finest.json

Every file is written atomically (temporary file in the same folder, fsync, ``os.replace``), and a
checkpoint folder is assembled under a temporary name and renamed into place only once complete,
so a process killed at any instant leaves the previous checkpoint readable.

Integrity (docs/reliability.md). ``runner.json`` holds the sha256 of the method's
``manifest.json`` and of its own content, and the manifest the sha256 of every other file, so
:meth:`CheckpointStore.check` finds a checkpoint that was cut short or altered after it was
written; :meth:`CheckpointStore.newest_good` skips such checkpoints (resume then falls back to the
previous good one) and :meth:`CheckpointStore.quarantine` renames them ``damaged-step-*``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mlprl.rl.checkpoint import sha256_file

METRIC_COLUMNS = ("step", "wall_s", "lattice_updates", "stage", "level", "key", "value")
"""Columns of ``metrics.csv`` (long format: one scalar per row, like TensorBoard)."""


def run_name(env_family: str, method: str, seed: int, when: float | None = None) -> str:
    """``<env>__<method>__<seed>__<YYYYmmdd-HHMMSS>`` (local time)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(when if when is not None else time.time()))
    return f"{env_family}__{method}__{seed}__{stamp}"


def create_run_dir(root: str | Path, name: str) -> Path:
    """Create ``root/name`` (``name-2``, ``name-3``, ... if it exists) and return it."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(1, 1000):
        path = root / (name if i == 1 else f"{name}-{i}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RuntimeError(f"could not create a fresh run folder for {name!r} under {root}")


def publish_run_dir(staging: str | Path, root: str | Path, name: str) -> Path:
    """Rename a fully written ``staging`` folder to ``root/name`` (``name-2``, ... if taken)."""
    staging, root = Path(staging), Path(root)
    for i in range(1, 1000):
        path = root / (name if i == 1 else f"{name}-{i}")
        if path.exists():
            continue
        try:
            os.rename(staging, path)
        except OSError:
            if path.exists():
                continue
            raise
        _fsync_dir(root)
        return path
    raise RuntimeError(f"could not create a fresh run folder for {name!r} under {root}")


def _fsync_dir(path: Path) -> None:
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


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Atomically write ``obj`` as indented JSON."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _write_delay() -> None:
    """The soak test's slow-write option (``MLPRL_CHECKPOINT_FILE_DELAY_S``, see
    :mod:`mlprl.rl.checkpoint`), without importing torch here."""
    try:
        delay = float(os.environ.get("MLPRL_CHECKPOINT_FILE_DELAY_S", "0") or 0)
    except ValueError:
        delay = 0.0
    if delay > 0:
        time.sleep(delay)


def _json_default(obj: Any) -> Any:
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_json(path: str | Path) -> Any:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


class MetricsLog:
    """Append-only ``metrics.csv`` in long format (see :data:`METRIC_COLUMNS`).

    Rows are flushed at once so that a killed run keeps everything logged before the kill. On
    resume, :meth:`truncate_after` drops the rows of steps past the checkpoint (they are redone),
    so that the log continues without duplicated or orphaned points.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self.rows = 0 if new else count_rows(self.path)
        """Data rows in the file (saved with each checkpoint: resume cuts the file back to it)."""
        self._fh = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._fh)
        if new:
            self._writer.writerow(METRIC_COLUMNS)
            self._fh.flush()

    def log(
        self, step: int, wall_s: float, lattice_updates: int, stage: int, level: int,
        scalars: dict[str, float],
    ) -> None:
        """Append one row per scalar."""
        for key, value in scalars.items():
            self._writer.writerow(
                (int(step), f"{wall_s:.4f}", int(lattice_updates), int(stage), int(level), key,
                 repr(float(value)))
            )
            self.rows += 1
        self._fh.flush()

    def sync(self) -> None:
        """Flush and fsync (before a checkpoint: the rows it counts are on disk)."""
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    @staticmethod
    def truncate_after(path: str | Path, step: int, rows_at_step: int | None = None) -> int:
        """Rewrite ``path`` atomically keeping rows with ``step <= step`` (and, when
        ``rows_at_step`` is given, only the first ``rows_at_step`` rows: those logged before the
        checkpoint was written; rows of the same step logged after it are redone by the resumed
        run); returns the number of rows dropped."""
        path = Path(path)
        if not path.exists():
            return 0
        rows = read_metrics(path)
        keep = [r for r in rows if r["step"] <= step]
        if rows_at_step is not None:
            keep = keep[: max(0, int(rows_at_step))]
        lines = [",".join(METRIC_COLUMNS)]
        for r in keep:
            lines.append(
                f"{r['step']},{r['wall_s']:.4f},{r['lattice_updates']},{r['stage']},{r['level']},"
                f"{r['key']},{r['value']!r}"
            )
        atomic_write_text(path, "\n".join(lines) + "\n")
        return len(rows) - len(keep)


def count_rows(path: str | Path) -> int:
    """Data rows of a ``metrics.csv`` as :func:`read_metrics` reads them."""
    return len(read_metrics(path))


def read_metrics(path: str | Path, keys: Iterable[str] | None = None) -> list[dict[str, Any]]:
    """Rows of a ``metrics.csv`` (typed), optionally only the given keys; partial lines skipped."""
    wanted = set(keys) if keys is not None else None
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        for rec in csv.DictReader(fh):
            try:
                row = {
                    "step": int(rec["step"]),
                    "wall_s": float(rec["wall_s"]),
                    "lattice_updates": int(rec["lattice_updates"]),
                    "stage": int(rec["stage"]),
                    "level": int(rec["level"]),
                    "key": rec["key"],
                    "value": float(rec["value"]),
                }
            except (TypeError, ValueError, KeyError):
                continue  # a line cut by a kill
            if wanted is None or row["key"] in wanted:
                rows.append(row)
    return rows


@dataclass(frozen=True)
class CheckpointInfo:
    """One complete checkpoint on disk."""

    path: Path
    """Checkpoint folder (holds ``method/`` and ``runner.json``)."""
    step: int
    """Global control step at which it was taken."""
    reason: str
    """``start`` (step 0, written when the run is created), ``periodic``, ``stage_end`` or
    ``final``."""


def _state_digest(state: dict[str, Any]) -> str:
    """sha256 of a runner state without its ``checksum`` entry (canonical JSON)."""
    body = {k: v for k, v in state.items() if k != "checksum"}
    text = json.dumps(body, sort_keys=True, default=_json_default, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class CheckpointStore:
    """Atomic checkpoints under ``<run>/checkpoints``; keeps the newest periodic ones.

    A checkpoint is complete when its folder has its final name and holds ``runner.json``
    (written last, inside the temporary folder, before the rename); it is good when
    :meth:`check` finds every file as written.
    """

    RUNNER_FILE = "runner.json"

    def __init__(self, root: str | Path, keep_periodic: int = 2) -> None:
        if keep_periodic < 1:
            raise ValueError(f"keep_periodic must be >= 1, got {keep_periodic}")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.keep_periodic = keep_periodic

    def clean_partial(self) -> list[Path]:
        """Remove temporary folders left by a kill; returns what was removed. A checkpoint moved
        aside to be replaced (``.tmp-old-<name>-<pid>``) whose replacement never arrived is moved
        back instead."""
        removed = []
        for p in self.root.glob(".tmp-old-*"):
            name = p.name[len(".tmp-old-"):].rsplit("-", 1)[0]
            if name.startswith("step-") and not (self.root / name).exists():
                os.replace(p, self.root / name)
        for p in self.root.glob(".tmp-*"):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
        return removed

    def save(
        self, step: int, reason: str, write: Callable[[Path], None], runner_state: dict[str, Any]
    ) -> CheckpointInfo:
        """Write a checkpoint: ``write(tmp_dir)`` then ``runner.json``, then rename into place."""
        name = f"step-{int(step):09d}"
        final = self.root / name
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{name}-", dir=self.root))
        try:
            write(tmp)
            state = dict(runner_state, step=int(step), reason=reason, written=time.time())
            manifest = tmp / "method" / "manifest.json"
            if manifest.is_file():
                state["manifest_sha256"] = sha256_file(manifest)
            state["checksum"] = _state_digest(state)
            _write_delay()
            atomic_write_json(tmp / self.RUNNER_FILE, state)
            if final.exists():
                # Same step saved twice (periodic and stage end coincide): keep the stronger reason.
                old = self._info(final)
                if old is not None and old.reason != "periodic" and reason == "periodic":
                    shutil.rmtree(tmp, ignore_errors=True)
                    return old
                trash = self.root / f".tmp-old-{name}-{os.getpid()}"
                os.replace(final, trash)
                os.replace(tmp, final)
                shutil.rmtree(trash, ignore_errors=True)
            else:
                os.replace(tmp, final)
            _fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        atomic_write_json(self.root / "latest.json", {"name": name, "step": int(step)})
        self._prune()
        return CheckpointInfo(final, int(step), reason)

    def _info(self, path: Path) -> CheckpointInfo | None:
        runner = path / self.RUNNER_FILE
        if not runner.is_file():
            return None
        try:
            state = read_json(runner)
        except (OSError, json.JSONDecodeError):
            return None
        try:
            return CheckpointInfo(path, int(state["step"]), str(state.get("reason", "periodic")))
        except (KeyError, TypeError, ValueError):
            return None

    def check(self, info: CheckpointInfo) -> str | None:
        """``None`` if the checkpoint is good, else one line saying what is damaged: runner.json
        altered, method/manifest.json missing or altered, a file listed in the manifest missing
        or altered. Checkpoints written before checksums existed are checked for presence."""
        from mlprl.rl.checkpoint import DamagedCheckpoint, verify_checkpoint

        try:
            state = read_json(info.path / self.RUNNER_FILE)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return f"{self.RUNNER_FILE} unreadable ({exc})"
        if not isinstance(state, dict):
            return f"{self.RUNNER_FILE} does not hold a JSON object"
        if "checksum" in state and state["checksum"] != _state_digest(state):
            return f"{self.RUNNER_FILE} does not match its checksum"
        manifest = info.path / "method" / "manifest.json"
        if not manifest.is_file():
            return "method/manifest.json is missing"
        if "manifest_sha256" in state and sha256_file(manifest) != state["manifest_sha256"]:
            return "method/manifest.json does not match its sha256 in runner.json"
        try:
            verify_checkpoint(info.path / "method")
        except DamagedCheckpoint as exc:
            return str(exc).replace(str(info.path) + os.sep, "")
        return None

    def newest_good(self) -> tuple[CheckpointInfo | None, list[tuple[CheckpointInfo, str]]]:
        """The newest good checkpoint (by step, whatever ``latest.json`` says: it may lag
        behind a checkpoint renamed into place just before a kill) and the damaged ones newer
        than it, newest first, each with :meth:`check`'s reason."""
        damaged = []
        for info in reversed(self.list()):
            problem = self.check(info)
            if problem is None:
                return info, damaged
            damaged.append((info, problem))
        return None, damaged

    def quarantine(self, info: CheckpointInfo) -> Path:
        """Rename a damaged checkpoint ``damaged-<name>`` (kept for inspection, never loaded)."""
        for i in range(1, 1000):
            dest = self.root / (f"damaged-{info.path.name}" + ("" if i == 1 else f"-{i}"))
            if not dest.exists():
                os.replace(info.path, dest)
                _fsync_dir(self.root)
                return dest
        raise RuntimeError(f"could not rename damaged checkpoint {info.path}")

    def list(self) -> list[CheckpointInfo]:
        """Complete checkpoints, oldest first."""
        infos = [self._info(p) for p in sorted(self.root.glob("step-*")) if p.is_dir()]
        return sorted((i for i in infos if i is not None), key=lambda i: i.step)

    def latest(self) -> CheckpointInfo | None:
        """The newest complete checkpoint: the newest folder by step (``latest.json`` is
        written after the folder is renamed into place, so a kill in between leaves it one
        checkpoint behind)."""
        infos = self.list()
        return infos[-1] if infos else None

    def resolve(self, name: str | None) -> CheckpointInfo:
        """A checkpoint by folder name, step number, ``latest`` or ``None`` (= latest)."""
        if name in (None, "latest", "final"):
            info, damaged = self.newest_good()
            if info is None:
                what = f" ({len(damaged)} damaged)" if damaged else ""
                raise ValueError(f"no good checkpoint in {self.root}{what}")
            return info
        candidates = {i.path.name: i for i in self.list()}
        if name in candidates:
            return candidates[name]
        try:
            step = int(name)
        except ValueError:
            step = None
        for info in candidates.values():
            if info.step == step:
                return info
        raise ValueError(
            f"--checkpoint {name!r} not found in {self.root} (available: latest, "
            f"{', '.join(candidates) or 'none'})"
        )

    def runner_state(self, info: CheckpointInfo) -> dict[str, Any]:
        return read_json(info.path / self.RUNNER_FILE)

    def _prune(self) -> None:
        infos = self.list()
        periodic = [i for i in infos if i.reason == "periodic"]
        newest = infos[-1].path if infos else None
        for info in periodic[: max(0, len(periodic) - self.keep_periodic)]:
            if info.path != newest:
                shutil.rmtree(info.path, ignore_errors=True)

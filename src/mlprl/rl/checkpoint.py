"""Checkpoint folders: a JSON manifest, torch state dicts and numpy arrays, written atomically.

Layout of a checkpoint folder::

    manifest.json      method name, API version, config, counters, timeline, numpy RNG states
    <name>.pt          torch.save of a dict of tensors / plain containers (read with weights_only)
    <name>.npz         numpy arrays (the replay buffer)

:func:`write_checkpoint` writes everything into a temporary sibling folder and renames it onto
the target (an existing target is first moved aside and removed after the rename), so a reader
never sees a half-written checkpoint. No Python object is pickled.

Integrity. The manifest lists the sha256 of every other file (``checksums``); :func:`verify_checkpoint`
recomputes them and raises :class:`DamagedCheckpoint` naming the first file that is missing, cut
short or altered (and for an unreadable or missing manifest). Checkpoints written before checksums
existed (no ``checksums`` key) are accepted as they are.

Test hook. ``MLPRL_CHECKPOINT_FILE_DELAY_S`` (seconds, default 0) sleeps before each file is
written, so that a soak test (``mlprl bench soak``) lands kills inside checkpoint writes often.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

MANIFEST = "manifest.json"
CHECKSUMS = "checksums"
"""Manifest key: ``{file name: sha256 hex}`` of every other file of the checkpoint."""
DELAY_ENV = "MLPRL_CHECKPOINT_FILE_DELAY_S"
"""Environment variable: seconds to sleep before each checkpoint file is written (tests only)."""


class DamagedCheckpoint(ValueError):
    """A checkpoint folder is incomplete or altered (missing file, bad checksum, bad manifest)."""


def write_delay() -> None:
    """Sleep ``$MLPRL_CHECKPOINT_FILE_DELAY_S`` seconds (the soak test's slow-write option)."""
    try:
        delay = float(os.environ.get(DELAY_ENV, "0") or 0)
    except ValueError:
        delay = 0.0
    if delay > 0:
        time.sleep(delay)


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_bytes(path: Path, data: bytes | memoryview) -> Path:
    """Write and fsync a file; returns ``path`` (an OSError names the file)."""
    try:
        with open(path, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        if exc.filename is None:
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    return path


def write_checkpoint(
    directory: str | Path,
    manifest: Mapping[str, Any],
    tensors: Mapping[str, Mapping[str, Any]] | None = None,
    arrays: Mapping[str, Mapping[str, np.ndarray]] | None = None,
) -> Path:
    """Atomically write ``manifest.json``, ``<name>.pt`` per ``tensors`` entry and ``<name>.npz``
    per ``arrays`` entry into ``directory`` (replacing a previous checkpoint there)."""
    target = Path(directory).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        files: list[Path] = []
        # serialised in memory, then written with plain file I/O: a full disk or a file-size
        # limit then raises OSError (errno, file name) instead of torch's zip writer's
        # RuntimeError ("unexpected pos ...")
        for name, state in (tensors or {}).items():
            write_delay()
            buf = io.BytesIO()
            torch.save(dict(state), buf)
            files.append(_write_bytes(tmp / f"{name}.pt", buf.getbuffer()))
        for name, group in (arrays or {}).items():
            write_delay()
            buf = io.BytesIO()
            np.savez(buf, **{k: np.asarray(v) for k, v in group.items()})
            files.append(_write_bytes(tmp / f"{name}.npz", buf.getbuffer()))
        manifest = dict(manifest)
        manifest[CHECKSUMS] = {p.name: sha256_file(p) for p in files}
        text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False)
        write_delay()
        with open(tmp / MANIFEST, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            os.replace(target, old / "ckpt")
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def read_manifest(directory: str | Path) -> dict[str, Any]:
    """The manifest of a checkpoint folder."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise DamagedCheckpoint(f"directory {str(directory)!r} is not a checkpoint: no {MANIFEST}")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DamagedCheckpoint(f"{path} is not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise DamagedCheckpoint(f"{path} does not hold a JSON object")
    return manifest


def verify_checkpoint(directory: str | Path) -> dict[str, Any]:
    """Check a checkpoint folder against its manifest's checksums; returns the manifest.

    Raises :class:`DamagedCheckpoint` (one line naming the file) if the manifest is missing or
    unreadable, or a listed file is missing or its sha256 differs. A manifest without checksums
    (written before they existed) passes unchecked."""
    manifest = read_manifest(directory)
    sums = manifest.get(CHECKSUMS)
    if sums is None:
        return manifest
    if not isinstance(sums, dict):
        raise DamagedCheckpoint(f"{Path(directory) / MANIFEST}: {CHECKSUMS!r} is not a mapping")
    for name, expected in sorted(sums.items()):
        path = Path(directory) / name
        if not path.is_file():
            raise DamagedCheckpoint(f"{path} is missing")
        if sha256_file(path) != expected:
            raise DamagedCheckpoint(f"{path} does not match its sha256 in {MANIFEST}")
    return manifest


def read_tensors(directory: str | Path, name: str) -> dict[str, Any]:
    """``<name>.pt`` of a checkpoint (loaded with ``weights_only=True``, on CPU)."""
    path = Path(directory) / f"{name}.pt"
    if not path.is_file():
        raise ValueError(f"checkpoint {str(directory)!r} lacks {name}.pt")
    return torch.load(path, map_location="cpu", weights_only=True)


def read_arrays(directory: str | Path, name: str) -> dict[str, np.ndarray]:
    """``<name>.npz`` of a checkpoint as a dict of arrays."""
    path = Path(directory) / f"{name}.npz"
    if not path.is_file():
        raise ValueError(f"checkpoint {str(directory)!r} lacks {name}.npz")
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def buffer_arrays(state: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Split a :meth:`ReplayBuffer.state_dict` into (arrays for npz, JSON-able scalars)."""
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    scalars = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    return arrays, scalars


def rng_state_to_json(gen: np.random.Generator) -> dict[str, Any]:
    """A numpy Generator's bit-generator state (plain ints and strings, JSON-safe)."""
    return json.loads(json.dumps(gen.bit_generator.state))


def rng_from_json(state: Mapping[str, Any]) -> np.random.Generator:
    """Rebuild a numpy Generator (PCG64) from :func:`rng_state_to_json`'s output."""
    if state.get("bit_generator") != "PCG64":
        raise ValueError(
            f"only PCG64 generator states are supported, got {state.get('bit_generator')!r}"
        )
    gen = np.random.Generator(np.random.PCG64())
    gen.bit_generator.state = dict(state)
    return gen

"""Checkpoint folders: a JSON manifest, torch state dicts and numpy arrays, written atomically.

Layout of a checkpoint folder::

    manifest.json      method name, API version, config, counters, timeline, numpy RNG states
    <name>.pt          torch.save of a dict of tensors / plain containers (read with weights_only)
    <name>.npz         numpy arrays (the replay buffer)

:func:`write_checkpoint` writes everything into a temporary sibling folder and renames it onto
the target (an existing target is first moved aside and removed after the rename), so a reader
never sees a half-written checkpoint. No Python object is pickled.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

MANIFEST = "manifest.json"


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
        for name, state in (tensors or {}).items():
            torch.save(dict(state), tmp / f"{name}.pt")
        for name, group in (arrays or {}).items():
            np.savez(tmp / f"{name}.npz", **{k: np.asarray(v) for k, v in group.items()})
        text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False)
        (tmp / MANIFEST).write_text(text)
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
        raise ValueError(f"directory {str(directory)!r} is not a checkpoint: no {MANIFEST}")
    return json.loads(path.read_text())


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

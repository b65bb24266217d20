"""Runs saved by earlier versions of the learner load and evaluate to the same numbers.

The fixtures in ``tests/data/checkpoint_v0`` were written and evaluated by the code before the
learner package was reorganised (see the README there); evaluation is deterministic on CPU, so
the numbers must match exactly.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from mlprl.experiments.runner import evaluate_run_dir

DATA = Path(__file__).parent / "data" / "checkpoint_v0"
VOLATILE = ("wall_s", "created", "machine")


def _strip(obj: Any) -> Any:
    """``obj`` without the fields that depend on the machine or the clock."""
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


@pytest.mark.parametrize("method", ["progressive", "sac"])
def test_v0_run_evaluates_identically(method: str, tmp_path: Path) -> None:
    expected = json.loads((DATA / "expected_eval.json").read_text())[method]
    run_dir = tmp_path / f"run_toy_{method}"
    shutil.copytree(DATA / f"run_toy_{method}", run_dir)
    result, _ = evaluate_run_dir(run_dir)
    assert _strip(json.loads(json.dumps(result))) == expected

"""The short soak: a progressive toy run crossing a level switch, SIGKILLed 3 times and resumed.

``mlprl bench soak`` with 3 kills (docs/reliability.md has the long runs' figures). Episodes of 40
steps and checkpoints every 30 steps do not line up, so resumes cut running episodes: the final
policy must equal, bit for bit, the uninterrupted run that abandons its episodes at the same
steps, and every other check of the soak must hold.
"""

from __future__ import annotations

import json
from pathlib import Path

from mlprl.bench.soak import run_soak

CONFIG = """\
method: progressive
env: {id: mlprl/ToyAttitude-v0, ladder: default, levels: [0, 1], max_episode_steps: 40}
sac: {batch_size: 16, hidden_sizes: [16, 16], learning_starts: 30, buffer_size: 2000}
schedule: {level_steps: [120, 90], filter_steps: 30}
train: {checkpoint_every_steps: 30, eval_every_steps: 0, eval_tasks: [10]}
"""


def test_short_soak_three_kills(tmp_path: Path) -> None:
    cfg = tmp_path / "soak.yaml"
    cfg.write_text(CONFIG)
    summary = run_soak(str(cfg), [], kills=3, seed=3, out=tmp_path / "soak", delay_s=0.1,
                       timeout_s=300.0, quiet=True)
    assert summary["kills_done"] == 3
    assert summary["finished"] and summary["final_global_step"] == 240
    assert summary["checkpoints"]["unreadable"] == 0 and summary["checkpoints"]["checkpoints_on_disk"] >= 3
    assert summary["step_counter_regressions"] == 0
    assert all(0 <= lost <= 30 for lost in summary["lost_steps_per_kill"])
    m = summary["metrics"]
    assert m["duplicated_rows"] == 0 and m["steps_missing"] == 0 and m["steps_logged"] == 240
    assert m["rows_missing_vs_reference"] == 0 and m["rows_extra_vs_reference"] == 0
    assert m["tb_duplicated_steps"] == 0 and m["n_tb_tags_differing"] == 0
    assert summary["policy_vs_cut_reference"]["identical"]
    assert summary["passed"]
    written = json.loads((tmp_path / "soak" / "summary.json").read_text())
    assert written["kills_done"] == 3 and "| kills (done / planned) | 3 / 3 |" in (
        tmp_path / "soak" / "summary.md").read_text()

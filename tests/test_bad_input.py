"""Bad input at the command line and in configs: one line, exit code 2, no traceback.

:data:`CASES` is the table of ``docs/reliability.md`` ("Bad input"): each row is a kind of bad
input, the command that gives it and the one-line message mlprl answers with. The test runs every
command and checks the exit code, that the output is that single line (no traceback), and that the
doc lists exactly these rows. ``python tests/test_bad_input.py`` prints the rows as they come out
(paths under the test's folder shown as ``<tmp>``), to paste into the doc when a message changes.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mlprl.cli import app

DATA = Path(__file__).parent / "data" / "checkpoint_v0"
DOC = Path(__file__).parents[1] / "docs" / "reliability.md"

TOY = """\
method: sac
env: {id: mlprl/ToyAttitude-v0, ladder: default, levels: [0, 1], max_episode_steps: 20}
sac: {batch_size: 8, hidden_sizes: [8, 8], learning_starts: 10, buffer_size: 200}
schedule: {level_steps: [20, 20]}
train: {checkpoint_every_steps: 10, eval_every_steps: 0, eval_tasks: [10]}
"""

# (kind of bad input, command line; {t} = the test's folder)
CASES: list[tuple[str, str]] = [
    ("unknown config key", "train {t}/toy.yaml --set sac.batchsize=64"),
    ("unknown config section", "train {t}/toy.yaml --set optimizer.lr=0.1"),
    ("wrong type (text for an integer)", "train {t}/toy.yaml --set sac.batch_size=abc"),
    ("wrong type (boolean for a number)", "train {t}/toy.yaml --set sac.learning_rate=true"),
    ("out of range (integer)", "train {t}/toy.yaml --set sac.batch_size=0"),
    ("out of range (float)", "train {t}/toy.yaml --set sac.gamma=1.5"),
    ("unknown method", "train {t}/toy.yaml --set method=ppo"),
    ("unknown environment id", "train {t}/toy.yaml --set env.id=mlprl/Nope-v0"),
    ("unknown ladder", "train {t}/toy.yaml --set env.ladder=huge"),
    ("ladder level that does not exist", "train {t}/toy.yaml --set env.levels=[0,7]"),
    ("ladder levels not coarse to fine", "train {t}/toy.yaml --set env.levels=[1,0]"),
    ("jet grid that is not (nx, 2nx)",
     "train {t}/toy.yaml --set env.id=mlprl/JetFlowControl-v0 --set env.ladder=tiny "
     "--set env.levels=null --set env.kwargs={{grid:[32,48]}}"),
    ("evaluation task out of range", "train {t}/toy.yaml --set train.eval_tasks=[30]"),
    ("unknown evaluation suite", "train {t}/toy.yaml --set eval.suite=nosuch"),
    ("--set without a value", "train {t}/toy.yaml --set sac.batch_size"),
    ("YAML syntax error", "train {t}/syntax.yaml"),
    ("empty config file", "train {t}/empty.yaml"),
    ("config that is not a mapping", "train {t}/list.yaml"),
    ("directory given as config", "train {t}/adir"),
    ("config file that does not exist", "train {t}/nofile.yaml"),
    ("no config and no --resume", "train"),
    ("--resume together with a config", "train {t}/toy.yaml --resume {t}/run"),
    ("resume folder that is not a run", "train --resume {t}/adir"),
    ("resume folder that does not exist", "train --resume {t}/nowhere"),
    ("run folder of a newer version", "train --resume {t}/run_new"),
    ("run folder without a good checkpoint", "train --resume {t}/run_nockpt"),
    ("eval level out of range", "eval {t}/run --level 5"),
    ("eval checkpoint that does not exist", "eval {t}/run --checkpoint step-000000999"),
    ("eval suite that does not exist", "eval {t}/run --tasks nosuch"),
    ("render task out of range", "render {t}/run --task #99 --out {t}/x.gif"),
    ("render task that is not a number", "render {t}/run --task abc --out {t}/x.gif"),
    ("benchmark of an unknown env family", "bench env --env nope"),
]


def make_inputs(t: Path) -> None:
    """The files and folders the commands of :data:`CASES` name."""
    (t / "toy.yaml").write_text(TOY)
    (t / "syntax.yaml").write_text("method: [progressive\nseed: 0\n")
    (t / "empty.yaml").write_text("")
    (t / "list.yaml").write_text("- method\n- sac\n")
    (t / "adir").mkdir()
    shutil.copytree(DATA / "run_toy_sac", t / "run")
    shutil.copytree(DATA / "run_toy_sac", t / "run_new")
    manifest = next((t / "run_new" / "checkpoints").glob("step-*")) / "method" / "manifest.json"
    data = json.loads(manifest.read_text())
    data["api_version"] = 99
    manifest.write_text(json.dumps(data))
    shutil.copytree(DATA / "run_toy_sac", t / "run_nockpt")
    for p in (t / "run_nockpt" / "checkpoints").glob("step-*"):
        shutil.rmtree(p)


def run_case(command: str, t: Path) -> tuple[int, str, BaseException | None]:
    args = command.format(t=t).split(" ")
    result = CliRunner().invoke(app, args)
    return result.exit_code, result.output.replace(str(t), "<tmp>"), result.exception


def doc_rows() -> list[tuple[str, str, str]]:
    """(kind, command, message) rows of the "Bad input" table of docs/reliability.md."""
    text = DOC.read_text()
    section = text.split("## Bad input", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        if not line.startswith("| ") or line.startswith("| # ") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        assert len(cells) == 4, line
        _, kind, command, message = cells
        rows.append((kind, command.strip("`").replace("\\|", "|"), message.strip("`").replace("\\|", "|")))
    return rows


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    t = tmp_path_factory.mktemp("bad")
    make_inputs(t)
    return t


@pytest.mark.parametrize("kind,command", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2(kind: str, command: str, inputs: Path) -> None:
    code, output, exc = run_case(command, inputs)
    assert code == 2, output
    assert isinstance(exc, SystemExit), f"{kind}: {exc!r}"  # no exception escaped (no traceback)
    lines = output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), output
    documented = {c: m for _, c, m in doc_rows()}
    shown = command.replace("{{", "{").replace("}}", "}").replace("{t}", "<tmp>")
    assert documented.get(shown) == lines[0], f"docs/reliability.md row for {shown!r}"


def test_doc_lists_exactly_the_cases() -> None:
    rows = doc_rows()
    assert len(rows) >= 20
    expected = [(k, c.replace("{{", "{").replace("}}", "}").replace("{t}", "<tmp>")) for k, c in CASES]
    assert [(k, c) for k, c, _ in rows] == expected


if __name__ == "__main__":  # print the table rows as they come out now
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        t = Path(d)
        make_inputs(t)
        for i, (kind, command) in enumerate(CASES, 1):
            code, output, _ = run_case(command, t)
            shown = command.replace("{{", "{").replace("}}", "}").replace("{t}", "<tmp>")
            msg = output.strip().replace("|", "\\|")
            sys.stdout.write(f"| {i} | {kind} | `{shown}` | `{msg}` |\n")

"""Experiment configs: strict validation with field-named messages, overrides, round trips.

Each kind of bad input the issue lists (unknown key, wrong type, out-of-range value) is checked
both in the library (``ConfigError`` naming the dotted field) and through the real ``mlprl train``
entry point (exit code 2, one line, no traceback).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mlprl.cli import app
from mlprl.experiments.config import (
    ConfigError,
    ExperimentConfig,
    build_config,
    config_reference,
    dump_config,
    load_config,
    parse_yaml,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize(
    ("data", "field", "fragment"),
    [
        ({"sac": {"batchsize": 5}}, "sac.batchsize", "unknown key"),
        ({"colour": 1}, "colour", "unknown key"),
        ({"sac": {"batch_size": "64"}}, "sac.batch_size", "valid integer"),
        ({"sac": {"learning_rate": True}}, "sac.learning_rate", "valid number"),
        ({"env": {"levels": "0,1"}}, "env.levels", "valid list"),
        ({"sac": {"batch_size": 0}}, "sac.batch_size", "greater than or equal to 1"),
        ({"sac": {"gamma": 1.5}}, "sac.gamma", "less than or equal to 1"),
        ({"method": "ppo"}, "method", "'progressive', 'sac', 'sac-mr' or 'pid'"),
        ({"eval": {"level": "middle"}}, "eval.level", "'finest' or 'coarsest' or a valid integer"),
        ({"env": {"levels": [2, 1]}}, "env.levels", "strictly increasing"),
        ({"pid": {"gains": [1.0, 2.0]}}, "pid.gains", "three finite numbers"),
        ({"train": {"eval_tasks": [1, 1]}}, "train.eval_tasks", "distinct"),
    ],
)
def test_bad_values_name_the_field(data: dict, field: str, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        build_config(data)
    message = str(info.value)
    assert f"'{field}'" in message
    assert fragment in message


def test_unknown_key_lists_the_allowed_keys() -> None:
    with pytest.raises(ConfigError, match="allowed keys: .*batch_size"):
        build_config({"sac": {"batchsize": 5}})


def test_cross_field_rules() -> None:
    with pytest.raises(ConfigError, match="level_seconds has 1 entries"):
        build_config({"schedule": {"level_steps": [10, 10], "level_seconds": [5.0]}})
    with pytest.raises(ConfigError, match="cannot be combined"):
        build_config({"schedule": {"sac_seconds": 5.0, "wall_budget_s": 10.0}})


def test_yaml_scientific_floats_and_overrides() -> None:
    """``1e-3`` is a float (YAML 1.1 would read a string); overrides use dotted keys."""
    cfg = build_config(
        parse_yaml("sac:\n  learning_rate: 1e-3\n", "t"),
        ["sac.batch_size=64", "schedule.level_steps=[20, 30]", "method=sac"],
    )
    assert cfg.sac.learning_rate == 1e-3
    assert cfg.sac.batch_size == 64
    assert cfg.schedule.level_steps == [20, 30]
    assert cfg.method == "sac"
    with pytest.raises(ConfigError, match="expected key=value"):
        build_config({}, ["sac.batch_size"])
    with pytest.raises(ConfigError, match="is a value, not a section"):
        build_config({"seed": 1}, ["seed.x=1"])


def test_dump_round_trip_is_exact() -> None:
    cfg = build_config({"method": "sac-mr", "sac": {"hidden_sizes": [7, 9]}, "seed": 3})
    again = build_config(parse_yaml(dump_config(cfg), "dump"))
    assert again == cfg


def test_every_field_has_a_description_and_a_default() -> None:
    def leaves(model, prefix=""):
        for name, f in model.model_fields.items():
            ann = f.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                yield from leaves(ann, f"{prefix}{name}.")
            else:
                yield f"{prefix}{name}", f

    fields = dict(leaves(ExperimentConfig))
    for key, f in fields.items():
        assert f.description, f"{key} has no description"
        assert not f.is_required(), f"{key} has no default"
    table = config_reference().splitlines()
    assert len(table) == 2 + len(fields)
    for key in fields:
        assert any(row.startswith(f"| `{key}` |") for row in table)


def test_shipped_configs_load() -> None:
    files = sorted(CONFIGS.glob("*.yaml"))
    names = {f.name for f in files}
    assert {"jfc-tiny.yaml", "jfc-cpu.yaml", "jfc-paper.yaml", "demo.yaml"} <= names
    for f in files:
        if f.name.startswith("demo"):
            from mlprl.experiments.demo import load_demo

            load_demo(f, [])
        else:
            load_config(f)
    paper = load_config(CONFIGS / "jfc-paper.yaml")
    assert paper.env.ladder == "paper"
    assert (paper.devices.sim_device, paper.devices.learner_device) == ("cuda", "cpu")


@pytest.mark.parametrize(
    ("yaml_text", "fragment"),
    [
        ("sac:\n  batchsize: 5\n", "config field 'sac.batchsize': unknown key"),
        ("sac:\n  batch_size: many\n", "config field 'sac.batch_size': Input should be a valid integer"),
        ("sac:\n  tau: 2.0\n", "config field 'sac.tau': Input should be less than or equal to 1"),
        ("env:\n  id: mlprl/Nope-v0\n", "config field 'env.id': unknown environment"),
        ("env:\n  id: mlprl/ToyAttitude-v0\n  ladder: huge\n", "config field 'env.ladder': unknown ladder"),
        ("sac: [1, 2\n", "not valid YAML"),
    ],
)
def test_cli_reports_config_errors_with_exit_code_2(tmp_path: Path, yaml_text: str, fragment: str) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml_text)
    result = CliRunner().invoke(app, ["train", str(cfg), "--out", str(tmp_path / "runs"), "--quiet"])
    assert result.exit_code == 2, result.output
    assert fragment in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_cli_bad_override_and_missing_file(tmp_path: Path) -> None:
    runner = CliRunner()
    missing = runner.invoke(app, ["train", str(tmp_path / "none.yaml")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
    cfg = tmp_path / "ok.yaml"
    cfg.write_text("env:\n  id: mlprl/ToyAttitude-v0\n  ladder: default\n")
    bad = runner.invoke(app, ["train", str(cfg), "--set", "sac.gamma=-1", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "'sac.gamma'" in bad.output
    resume = runner.invoke(app, ["train", "--resume", str(tmp_path / "nothing")])
    assert resume.exit_code == 2 and "not a run folder" in resume.output


def test_docs_config_reference_is_current() -> None:
    docs = (Path(__file__).resolve().parents[1] / "docs" / "experiments.md").read_text()
    assert config_reference() in docs, "regenerate the table in docs/experiments.md"

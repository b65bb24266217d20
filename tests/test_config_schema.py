"""One config schema: the run config's ``sac`` section and the learner's ``SACConfig`` share one
declaration of fields, defaults, ranges and descriptions, and the docs' reference is generated
from it."""

from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import numpy as np
import pytest

from mlprl.experiments import configdoc
from mlprl.experiments.config import ExperimentConfig, build_config
from mlprl.experiments.methodcfg import method_config
from mlprl.rl.config import SACConfig, SACHyperParameters, SACSettings

DOCS = Path(__file__).resolve().parents[1] / "docs" / "experiments.md"


def _no_plan(_config: object) -> list:
    raise AssertionError("a config without per-stage seconds needs no stage plan")


def test_sacconfig_is_generated_from_the_schema() -> None:
    fields = {f.name: f for f in dataclasses.fields(SACConfig)}
    assert list(fields) == list(SACSettings.model_fields)
    for name, info in SACSettings.model_fields.items():
        default = info.get_default(call_default_factory=True)
        made = getattr(SACConfig(), name)
        assert made == (tuple(default) if isinstance(default, list) else default), name
        assert fields[name].metadata["description"] == info.description, name
        assert info.description, f"SACSettings.{name} has no description"
    assert ExperimentConfig.model_fields["sac"].annotation is SACHyperParameters
    assert set(SACHyperParameters.model_fields) < set(SACSettings.model_fields)


def test_the_experiment_defaults_are_the_only_defaults() -> None:
    """Where the layers used to differ, the run configs' values won (what `mlprl train` ran)."""
    cfg = SACConfig()
    assert (cfg.learning_starts, cfg.buffer_size) == (500, 100_000)
    assert SACHyperParameters().learning_starts == cfg.learning_starts


@pytest.mark.parametrize(
    "data",
    [{}, {"seed": 7, "devices": {"learner_device": "cuda"}, "sac": {"hidden_sizes": [7, 9],
                                                                      "learning_starts": 40}}],
)
def test_method_config_passes_the_sac_section_through(data: dict) -> None:
    cfg = build_config(data)
    sac = method_config(cfg, len(cfg.schedule.level_steps), _no_plan).sac
    expected = SACConfig(
        **cfg.sac.model_dump(), device=cfg.devices.learner_device, seed=cfg.seed
    )
    assert sac == expected
    for name, value in cfg.sac.model_dump().items():
        assert getattr(sac, name) == (tuple(value) if isinstance(value, list) else value)


def test_sacconfig_validates_with_one_line_naming_the_field() -> None:
    with pytest.raises(ValueError) as info:
        SACConfig(batch_size=0)
    assert str(info.value) == (
        "SACConfig.batch_size: Input should be greater than or equal to 1 (got 0)"
    )
    with pytest.raises(ValueError, match=r"^SACConfig\.log_std_bounds: .*low < high"):
        dataclasses.replace(SACConfig(), log_std_bounds=(2.0, -20.0))
    with pytest.raises(ValueError, match=r"^SACConfig\.buffer_size: .*less than or equal"):
        SACConfig(buffer_size=10**9)
    for bad in (dict(learning_rate=float("nan")), dict(hidden_sizes=[0]), dict(seed=-1)):
        with pytest.raises(ValueError, match=f"SACConfig.{next(iter(bad))}"):
            SACConfig(**bad)


def test_sacconfig_normalises_values() -> None:
    cfg = SACConfig(batch_size=np.int64(64), hidden_sizes=[32, 16], log_std_bounds=[-5, 1])
    assert type(cfg.batch_size) is int and cfg.batch_size == 64
    assert cfg.hidden_sizes == (32, 16) and cfg.log_std_bounds == (-5.0, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.batch_size = 3  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert SACConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.to_dict()["hidden_sizes"] == [32, 16]


def test_docs_reference_equals_the_generated_one() -> None:
    text = DOCS.read_text()
    assert configdoc.extract(text) == configdoc.reference_markdown(), (
        "docs/experiments.md is stale: run python -m mlprl.experiments.configdoc --write"
    )
    assert configdoc.main(["--check", "--doc", str(DOCS)]) == 0


def test_configdoc_splice_and_markers(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(f"# T\n\n{configdoc.BEGIN}\nold table\n{configdoc.END}\n\nafter\n")
    assert configdoc.main(["--check", "--doc", str(doc)]) == 1
    assert configdoc.main(["--write", "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("# T\n\n") and text.endswith(f"{configdoc.END}\n\nafter\n")
    assert configdoc.extract(text) == configdoc.reference_markdown()
    with pytest.raises(ValueError, match="markers are missing"):
        configdoc.extract("no markers here")


def test_reference_lists_every_field_with_its_range() -> None:
    table = configdoc.reference_markdown()
    assert "| `sac.batch_size` | `int` | `256` | `[1, 65536]` |" in table
    assert "| `sac.learning_rate` | `float` | `0.001` | `(0, 1]` |" in table
    assert "| `pid.tuning_level` | `Literal['finest', 'coarsest'] \\| int` | `finest` |" in table
    assert "| `SACConfig.seed` | `int` | `0` | `>= 0` |" in table
    for name in set(SACSettings.model_fields) - set(SACHyperParameters.model_fields):
        assert f"| `SACConfig.{name}` |" in table


def test_progressive_published_is_algorithm_1_in_one_setting() -> None:
    """`progressive.published: true` gives the method Algorithm 1's residual stage (no bound, pull,
    gate, conservative term or data warm-up); the defaults keep the project's additions; an
    addition set beside `published` is an error naming it."""
    from mlprl.experiments.config import PUBLISHED_ALGORITHM_1, ConfigError

    paper = method_config(build_config({"progressive": {"published": True}}), 2, _no_plan)
    for name, value in PUBLISHED_ALGORITHM_1.items():
        assert getattr(paper, name) == value
    default = method_config(build_config({}), 2, _no_plan)
    assert default.residual_bound == 1.5 and default.residual_gate_episodes == 10
    assert default.residual_bc_weight == 0.01
    with pytest.raises(ConfigError, match="progressive.residual_gate_episodes"):
        build_config({"progressive": {"published": True, "residual_gate_episodes": 10}})

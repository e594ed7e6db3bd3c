"""Run configs: preset/file/override layering, type checks, unknown keys."""

import pytest

from equiperceiver.config import ConfigError
from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config


def test_layering_and_model_shortcut(tmp_path):
    spec = load_task("tasks/stereo_depth")
    extra = tmp_path / "extra.yaml"
    extra.write_text("train:\n  lr: 0.001\n")
    cfg, _ = load_run_config(
        spec.default_config, preset="smoke", config_file=extra, overrides=["model=define", "train.steps=7"]
    )
    assert cfg.train.steps == 7 and cfg.train.lr == 0.001 and cfg.train.batch_size == 2
    model = cfg.model_config()
    assert (
        model.kind == "define" and model.num_latents == 8
    )  # the smoke preset's sizes survive the preset switch


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.stepz=3", r"train: unknown key\(s\) \['stepz'\]"),
        ("train.steps=many", "train.steps: expected an integer"),
        ("model.kind=transformer", "model.kind: expected one of"),
        ("model.hidden_irreps=banana", "hidden_irreps"),
    ],
)
def test_bad_overrides_are_named(override, message):
    spec = load_task("tasks/stereo_depth")
    with pytest.raises(ConfigError, match=message):
        cfg, _ = load_run_config(spec.default_config, preset="smoke", overrides=[override])
        cfg.model_config()


@pytest.mark.parametrize(
    "overrides",
    [
        ["model.matching.aggregation=64", "model=define_stereo"],
        ["model=define_stereo", "model.num_latents=8"],
    ],
)
def test_a_model_shortcut_and_model_keys_together_are_refused(overrides):
    """In either order: the shortcut would replace the model.* overrides (or be one of them)."""
    spec = load_task("tasks/stereo_depth")
    with pytest.raises(ConfigError, match=r"model is both a value and a section.*model\.preset=NAME"):
        load_run_config(spec.default_config, overrides=overrides)


def test_a_model_preset_key_goes_with_model_keys():
    spec = load_task("tasks/stereo_depth")
    cfg, _ = load_run_config(
        spec.default_config, overrides=["model.preset=define_stereo", "model.matching.aggregation=64"]
    )
    model = cfg.model_config()
    assert model.kind == "define" and model.matching.aggregation == 64 and model.matching.hypotheses == 32

"""The run configuration: model, training, evaluation and the task's own section."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from equiperceiver.config import ConfigError, from_dict, load_yaml, merge, parse_overrides, to_dict
from equiperceiver.devices import DEVICE_PATTERN
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.presets import model_config_dict


def _require(obj, section: str, **checks: tuple[bool, str]) -> None:
    """Raise ``ValueError("section.key: expected ..., got ...")`` for the first failed check
    (``key=(ok, expected)``)."""
    for key, (ok, expected) in checks.items():
        if not ok:
            raise ValueError(f"{section}.{key}: expected {expected}, got {getattr(obj, key)!r}")


# ModelConfig integers (any section) that must be >= 1; every other integer must be >= 0
_POSITIVE_MODEL_INTS = {
    "num_latents",
    "cross_heads",
    "self_heads",
    "mlp_ratio",
    "width",
    "num_heads",
    "widths",
    "blocks_per_stage",
    "channels",
    "query_chunk",
    "query_pool",
    "sh_orders",
}


def check_model_sizes(cfg, path: str = "model") -> None:
    """ConfigError naming the key for a non-positive size in a ModelConfig (latents, widths, heads, ...)."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        key = f"{path}.{f.name}"
        if dataclasses.is_dataclass(value):
            check_model_sizes(value, key)
            continue
        items = value if isinstance(value, (list, tuple)) else [value]
        if not items or not all(isinstance(v, int) and not isinstance(v, bool) for v in items):
            if all(isinstance(v, float) for v in items) and not all(math.isfinite(v) for v in items):
                raise ConfigError(f"{key}: expected a finite number, got {value!r}")
            continue
        low = 1 if f.name in _POSITIVE_MODEL_INTS else 0
        if min(items) < low:
            raise ConfigError(f"{key}: expected {'>= 1' if low else '>= 0'}, got {value!r}")


@dataclass
class TrainConfig:
    """Optimiser and loop. Defaults follow the paper: AdamW (0.9, 0.999), weight decay 1e-4, lr 2e-4
    halved on a schedule (the paper: every 80 of 200 epochs, i.e. every 40% of training)."""

    steps: int = 1000
    batch_size: int = 4  # global batch (split across DDP ranks)
    lr: float = 2e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 1e-4
    lr_halve_every: int = 0  # steps between halvings; 0 = 40% of steps
    warmup_steps: int = 0
    grad_clip: float = 1.0
    bf16: bool = False  # autocast to bfloat16 (CPU AMX / GPU); equivariance checks stay in float32/64
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 250
    max_minutes: float = 0.0  # stop training after this wall-clock budget (0 = no limit)
    num_workers: int = 0
    device: str = "auto"  # auto | cpu | cuda
    threads: int = 0  # torch intra-op threads per process; 0 = auto (cores left free by other load)
    # start from another checkpoint's weights where names and shapes match (run folder or pretrained:NAME)
    init_from: str = ""

    def __post_init__(self) -> None:
        _require(
            self,
            "train",
            steps=(self.steps >= 0, ">= 0"),
            batch_size=(self.batch_size >= 1, ">= 1"),
            lr=(self.lr > 0 and math.isfinite(self.lr), "a finite number > 0"),
            betas=(all(0.0 <= b < 1.0 for b in self.betas), "two numbers in [0, 1)"),
            weight_decay=(self.weight_decay >= 0, ">= 0"),
            lr_halve_every=(self.lr_halve_every >= 0, ">= 0"),
            warmup_steps=(self.warmup_steps >= 0, ">= 0"),
            grad_clip=(self.grad_clip >= 0, ">= 0 (0 = no clipping)"),
            log_every=(self.log_every >= 1, ">= 1"),
            checkpoint_every=(self.checkpoint_every >= 0, ">= 0"),
            max_minutes=(self.max_minutes >= 0, ">= 0 (0 = no limit)"),
            num_workers=(self.num_workers >= 0, ">= 0"),
            threads=(self.threads >= 0, ">= 0 (0 = auto)"),
            device=(DEVICE_PATTERN.fullmatch(self.device) is not None, "auto, cpu, cuda, cuda:N or mps"),
        )


@dataclass
class EvalConfig:
    """Evaluation in the dataset's own frame and averaged over ``random_frames`` random SE(3) world frames."""

    random_frames: int = 3
    translation_scale: float = 2.0  # std of the random frames' translations (m)
    batch_size: int = 2
    max_batches: int = 0  # 0 = the whole eval set
    previews: int = 2  # batches written as PNG previews
    seed: int = 1234

    def __post_init__(self) -> None:
        _require(
            self,
            "eval",
            random_frames=(self.random_frames >= 0, ">= 0"),
            translation_scale=(self.translation_scale >= 0, ">= 0"),
            batch_size=(self.batch_size >= 1, ">= 1"),
            max_batches=(self.max_batches >= 0, ">= 0 (0 = all)"),
            previews=(self.previews >= 0, ">= 0"),
        )


@dataclass
class RunConfig:
    """``model``: a mapping with ``preset`` (name or YAML path) plus any ``ModelConfig`` overrides."""

    model: dict[str, Any] = field(default_factory=lambda: {"preset": "epio"})
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    task: dict[str, Any] = field(default_factory=dict)

    def model_config(self, contract=None) -> ModelConfig:
        """The typed model config; keys a task's contract replaced (``inputs``, ``decoder.query``,
        ``points.normals``, in older run folders) are dropped, and checked against ``contract`` when given."""
        from equiperceiver.model.contract import drop_legacy_model_keys

        data = dict(self.model)
        preset = data.pop("preset", "epio")
        try:
            merged = drop_legacy_model_keys(merge(model_config_dict(preset), data), contract)
            cfg = from_dict(ModelConfig, merged, path="model")
        except ConfigError:
            raise
        except ValueError as err:
            raise ConfigError(f"model: {err}") from err
        check_model_sizes(cfg)
        return cfg


def _normalise_model(section: dict) -> dict:
    if "model" in section and isinstance(section["model"], str):
        section = {**section, "model": {"preset": section["model"]}}
    return section


def load_run_config(
    default: Path | None,
    *,
    preset: str | None = None,
    config_file: str | Path | None = None,
    overrides: list[str] | None = None,
) -> tuple[RunConfig, dict]:
    """Task default YAML -> its ``presets: {NAME: ...}`` section -> ``--config`` file -> ``key=value``
    overrides.

    Returns the typed run config (task section still a dict) and the merged plain dict.
    """
    data: dict = load_yaml(default) if default else {}
    presets = data.pop("presets", {}) or {}
    data = _normalise_model(data)
    if preset is not None:
        if preset not in presets:
            raise ConfigError(f"{default}: no preset {preset!r}; available: {sorted(presets) or 'none'}")
        data = merge(data, _normalise_model(presets[preset]))
    if config_file is not None:
        extra = load_yaml(config_file)
        extra.pop("presets", None)
        data = merge(data, _normalise_model(extra))
    if overrides:
        data = merge(data, _normalise_model(parse_overrides(overrides)))
    return from_dict(RunConfig, data), data


def resolved_dict(cfg: RunConfig, task_cfg) -> dict:
    out = to_dict(cfg)
    out["task"] = to_dict(task_cfg)
    return out

"""Model presets: YAML files under ``configs/model/`` (and ``configs/model/ablations/``), found by name or
path.

A preset may start with ``inherit: NAME`` to be merged over another preset; nothing else is special.
"""

from __future__ import annotations

from pathlib import Path

from equiperceiver.config import ConfigError, from_dict, load_yaml, merge, parse_overrides
from equiperceiver.model.config import ModelConfig
from equiperceiver.resources import CONFIGS_DIR

PRESET_DIRS = [CONFIGS_DIR / "model", CONFIGS_DIR / "model" / "ablations"]


def available_presets() -> list[str]:
    return sorted(p.stem for d in PRESET_DIRS if d.is_dir() for p in d.glob("*.yaml"))


def preset_path(spec: str | Path) -> Path:
    """A preset name (``epio_small``) or a YAML path -> the file."""
    path = Path(spec)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise ConfigError(f"{path}: model config file not found")
        return path
    for d in PRESET_DIRS:
        candidate = d / f"{spec}.yaml"
        if candidate.is_file():
            return candidate
    raise ConfigError(
        f"model preset {spec!r} not found; available: "
        f"{', '.join(available_presets()) or '(none: configs/ missing)'}"
    )


def model_config_dict(spec: str | Path, _seen: tuple[str, ...] = ()) -> dict:
    path = preset_path(spec)
    if str(path) in _seen:
        raise ConfigError(f"{path}: 'inherit' cycle through {' -> '.join(_seen)}")
    data = load_yaml(path)
    parent = data.pop("inherit", None)
    if parent is not None:
        if not isinstance(parent, str):
            raise ConfigError(f"{path}: inherit: expected a preset name, got {parent!r}")
        data = merge(model_config_dict(parent, _seen + (str(path),)), data)
    return data


def load_model_config(
    spec: str | Path | dict | ModelConfig, overrides: list[str] | None = None
) -> ModelConfig:
    """Preset name, YAML path, dict or config (+ optional ``key=value`` overrides) -> :class:`ModelConfig`."""
    if isinstance(spec, ModelConfig) and not overrides:
        return spec
    if isinstance(spec, ModelConfig):
        from equiperceiver.config import to_dict

        data = to_dict(spec)
    elif isinstance(spec, dict):
        data = dict(spec)
    else:
        data = model_config_dict(spec)
    if overrides:
        data = merge(data, parse_overrides(overrides))
    return from_dict(ModelConfig, data)

"""Typed configs: nested dataclasses filled from YAML/dicts, with ``key=value`` overrides.

YAML is only data: unknown keys are errors, values are type-checked against the dataclass field
types (``int``, ``float``, ``bool``, ``str``, ``list[...]``, ``tuple[...]``, ``Optional[...]``,
``Literal[...]`` and nested dataclasses), and nothing is ever evaluated or imported from a string.
"""

from __future__ import annotations

import dataclasses
import types
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from equiperceiver.errors import ConfigError

T = TypeVar("T")


def _convert(value: Any, annotation: Any, path: str) -> Any:
    origin = get_origin(annotation)
    if annotation is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(annotation)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, path)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(f"{path}: {value!r} matches none of {annotation}: " + "; ".join(errors))
    if origin is Literal:
        if value not in get_args(annotation):
            raise ConfigError(f"{path}: expected one of {list(get_args(annotation))}, got {value!r}")
        return value
    if dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, dict):
            raise ConfigError(
                f"{path}: expected a mapping for {annotation.__name__}, got {type(value).__name__}"
            )
        return from_dict(annotation, value, path=path)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {type(value).__name__} {value!r}")
        args = get_args(annotation)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{path}: expected {len(args)} items, got {len(value)}")
            items = [_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            item_type = args[0] if args else Any
            items = [_convert(v, item_type, f"{path}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a mapping, got {type(value).__name__}")
        return dict(value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported config type {annotation}")


def from_dict(cls: type[T], data: dict, *, path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; missing keys keep their defaults, unknown keys raise."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = path or cls.__name__
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(names)}")
    kwargs = {k: _convert(v, hints[k], f"{path}.{k}" if path else k) for k, v in data.items()}
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(_key_message(str(err), path, names) if path else f"{cls.__name__}: {err}") from err
    return obj


def _key_message(message: str, path: str, names: set[str]) -> str:
    """A validation message under its full key: ``lr: ...`` in section ``train`` -> ``train.lr: ...``;
    a message that already starts with the section (``train: ...``, ``backbone.x: ...``) is not prefixed
    twice."""
    head = message.split(":", 1)[0]
    last = path.rsplit(".", 1)[-1]
    parent = path.rsplit(".", 1)[0] if "." in path else ""
    if head.split(".")[0].split("[")[0] in names and " " not in head:
        return f"{path}.{message}"
    if head == last or (head.startswith(last + ".") and " " not in head):
        return f"{parent}.{message}" if parent else message
    return f"{path}: {message}"


def to_dict(obj: Any) -> Any:
    """Dataclass (nested) -> plain dicts/lists, for YAML/JSON."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def load_yaml(path: str | Path) -> dict:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def merge(base: dict, update: dict) -> dict:
    """Recursive dict merge (update wins); lists are replaced, not merged."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_overrides(overrides: list[str]) -> dict:
    """``["model.num_latents=64", "train.lr=1e-3"]`` -> nested dict; values parsed as YAML scalars/lists."""
    out: dict = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        if not key:
            raise ConfigError(f"override {item!r}: empty key")
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError as err:
            raise ConfigError(f"override {item!r}: cannot parse value: {err}") from None
        node = out
        parts = key.split(".")
        for depth, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(_value_and_section(item, ".".join(parts[: depth + 1])))
        if isinstance(node.get(parts[-1]), dict) and not isinstance(value, dict):
            raise ConfigError(_value_and_section(item, key))  # would drop the earlier key.* overrides
        node[parts[-1]] = value
    return out


def _value_and_section(item: str, key: str) -> str:
    hint = " (a model preset with model.* overrides: model.preset=NAME)" if key == "model" else ""
    return f"override {item!r}: {key} is both a value and a section{hint}"


def load_config(cls: type[T], *sources: dict | str | Path, overrides: list[str] | None = None) -> T:
    """Merge dicts / YAML files in order, then ``key=value`` overrides, into dataclass ``cls``."""
    data: dict = {}
    for source in sources:
        data = merge(data, source if isinstance(source, dict) else load_yaml(source))
    if overrides:
        data = merge(data, parse_overrides(overrides))
    return from_dict(cls, data)

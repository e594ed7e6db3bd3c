"""Devices: the names a user may give (``auto``, ``cpu``, ``cuda[:N]``, ``mps``), the device they choose, and
moving a batch there."""

from __future__ import annotations

import re

import torch

from equiperceiver.errors import ConfigError

DEVICE_PATTERN = re.compile(r"auto|cpu|cuda(:\d+)?|mps")


def choose_device(name: str, *, key: str = "train.device") -> torch.device:
    """``auto`` (cuda if available, else cpu), ``cpu``, ``cuda[:N]`` or ``mps``; ConfigError naming ``key``
    for an unknown or unavailable device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if DEVICE_PATTERN.fullmatch(name) is None:
        raise ConfigError(f"{key}: expected auto, cpu, cuda, cuda:N or mps, got {name!r}")
    if name.startswith("cuda"):
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(name.partition(":")[2] or 0)
        if index >= count:
            raise ConfigError(
                f"{key}: {name} is not available on this machine ({count} CUDA device(s)); use cpu or auto"
            )
    if name == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ConfigError(f"{key}: mps is not available on this machine; use cpu or auto")
    return torch.device(name)


def move_to(obj, device: torch.device):
    """Tensors (also inside dicts, lists and dataclasses with ``.to``) to ``device``."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, dict):
        return {k: move_to(v, device) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(move_to(v, device) for v in obj)
    if hasattr(obj, "to") and callable(obj.to) and device.type != "cpu":
        return obj.to(device=device)
    return obj

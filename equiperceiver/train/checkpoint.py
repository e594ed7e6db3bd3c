"""Checkpoints: ``model.safetensors`` + ``config.yaml`` (+ ``trainer.pt`` for resuming), written atomically.

A checkpoint is a folder. It is written as ``<name>.tmp`` and then swapped in by renames, so an
interrupted write never leaves a half checkpoint where a whole one was. ``trainer.pt`` (optimiser,
scheduler, RNG states, step) holds only tensors and plain containers and is read with
``torch.load(weights_only=True)``; nothing is ever unpickled.
"""

from __future__ import annotations

import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch
import yaml
from safetensors.torch import save_model

MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.yaml"
TRAINER_FILE = "trainer.pt"


def rng_state() -> dict:
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "cached": float(np_state[4])},
        "python": [list(random.getstate()[1]), random.getstate()[0], random.getstate()[2]],
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    py = state["python"]
    random.setstate((py[1], tuple(py[0]), py[2]))


def save_checkpoint(directory: str | Path, *, model: torch.nn.Module, config: dict, trainer_state: dict | None = None) -> Path:
    """Write ``directory`` (a folder) atomically; returns it."""
    directory = Path(directory)
    tmp = directory.with_name(directory.name + ".tmp")
    old = directory.with_name(directory.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_model(model, str(tmp / MODEL_FILE))
    (tmp / CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    if trainer_state is not None:
        torch.save(trainer_state, tmp / TRAINER_FILE)
    for f in tmp.iterdir():  # flush before the swap
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        os.replace(directory, old)
    os.replace(tmp, directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder, a run folder holding ``checkpoint/``, or a shipped ``pretrained:NAME``
    (see :mod:`equiperceiver.pretrained`)."""
    from equiperceiver.pretrained import is_pretrained, pretrained_folder

    if is_pretrained(path):
        return pretrained_folder(str(path))
    path = Path(path)
    for candidate in (path, path / "checkpoint"):
        if (candidate / MODEL_FILE).is_file() and (candidate / CONFIG_FILE).is_file():
            return candidate
    raise FileNotFoundError(f"{path}: no checkpoint here (expected {MODEL_FILE} and {CONFIG_FILE}, or a run folder with checkpoint/)")


def read_checkpoint_config(path: str | Path) -> dict:
    ckpt = find_checkpoint(path)
    data = yaml.safe_load((ckpt / CONFIG_FILE).read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{ckpt / CONFIG_FILE}: expected a mapping")
    return data


def load_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Load ``model.safetensors`` of a checkpoint into ``model`` (built from the checkpoint's config).

    A compact (exported) checkpoint may store weights in float16 and omit the frozen pretrained backbone
    weights, which the model restores itself when it is built; every other key must be present with
    its shape."""
    from safetensors.torch import load_file

    from equiperceiver.model.backbone import pretrained_state_keys

    ckpt = find_checkpoint(path)
    file = ckpt / MODEL_FILE
    try:
        state = load_file(str(file))
    except Exception as err:
        raise ValueError(f"{file}: not a readable safetensors file ({err})") from None
    own = model.state_dict()
    missing = sorted(set(own) - set(state) - pretrained_state_keys(model))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in state if k in own and state[k].shape != own[k].shape)
    if missing or unexpected or wrong:
        raise ValueError(f"{file}: weights do not fit the model (missing {missing[:5]}, unexpected {unexpected[:5]}, "
                         f"wrong shapes {wrong[:5]})")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=False)


def export_checkpoint(source: str | Path, out_dir: str | Path, *, model: torch.nn.Module, dtype: torch.dtype = torch.float16,
                      extra_config: dict | None = None) -> Path:
    """Write a compact inference checkpoint of ``model`` (loaded from ``source``) to ``out_dir``: weights in
    ``dtype`` without the frozen pretrained backbone weights, the source's ``config.yaml`` (plus
    ``extra_config``), no trainer state. Written atomically like :func:`save_checkpoint`."""
    from safetensors.torch import save_file

    from equiperceiver.model.backbone import pretrained_state_keys

    config = read_checkpoint_config(source)
    config.update(extra_config or {})
    skip = pretrained_state_keys(model)
    state = {k: (v.to(dtype) if v.is_floating_point() else v).contiguous() for k, v in model.state_dict().items() if k not in skip}
    out_dir = Path(out_dir)
    tmp = out_dir.with_name(out_dir.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file(state, str(tmp / MODEL_FILE), metadata={"format": "equiperceiver-compact", "dtype": str(dtype).replace("torch.", "")})
    (tmp / CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    old = out_dir.with_name(out_dir.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if out_dir.exists():
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    shutil.rmtree(old, ignore_errors=True)
    return out_dir


def load_trainer_state(path: str | Path) -> dict:
    ckpt = find_checkpoint(path)
    f = ckpt / TRAINER_FILE
    if not f.is_file():
        raise FileNotFoundError(f"{ckpt}: no {TRAINER_FILE}; this checkpoint cannot resume training")
    return torch.load(f, weights_only=True)

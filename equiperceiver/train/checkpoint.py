"""Checkpoints: ``model.safetensors`` + ``config.yaml`` (+ ``trainer.pt`` for resuming), written atomically.

A checkpoint is a folder. It is written as ``<name>.tmp`` (``manifest.json``, the size of every
file, written last) and then swapped in by two renames (``<name>`` -> ``<name>.old``, ``<name>.tmp``
-> ``<name>``), so an interrupted write never leaves a half checkpoint where a whole one was. A kill
between the two renames leaves no ``<name>``: :func:`find_checkpoint` then renames the complete
``.tmp`` (manifest checked) or else the ``.old`` back into place. ``trainer.pt`` (optimiser,
scheduler, RNG states, step) holds only tensors and plain containers and is read with
``torch.load(weights_only=True)``; nothing is ever unpickled. Every problem reading a checkpoint is a
:class:`CheckpointError` naming the file.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import sys
from pathlib import Path

import numpy as np
import torch
import yaml
from safetensors.torch import save_model

from equiperceiver.errors import CheckpointError

MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.yaml"
TRAINER_FILE = "trainer.pt"
MANIFEST_FILE = "manifest.json"
# The checkpoint layout this code reads and writes, recorded in manifest.json as "format_version". A manifest
# without it (written before versions were recorded) is version 1: the same layout.
FORMAT_VERSION = 1

CHECKPOINT_FILES = frozenset({MODEL_FILE, CONFIG_FILE, TRAINER_FILE, MANIFEST_FILE})


def _remove_leftover(folder: Path) -> None:
    """Delete ``folder``, a ``.tmp`` or ``.old`` left by an interrupted write, only if it holds nothing but
    checkpoint files: a user's folder that happens to have that name is refused, never deleted."""
    if not folder.exists() and not folder.is_symlink():
        return
    foreign = (
        sorted(f.name for f in folder.iterdir() if f.name not in CHECKPOINT_FILES or not f.is_file())
        if folder.is_dir() and not folder.is_symlink()
        else [folder.name]
    )
    if foreign:
        raise CheckpointError(
            f"{folder}: in the way of the checkpoint write and not a checkpoint (holds {foreign[0]}); "
            "move it away"
        )
    shutil.rmtree(folder)


def _write_manifest(folder: Path) -> None:
    """Record every file's size in ``manifest.json`` and fsync all files and the folder (the manifest last).
    Every file gets the umask's ordinary mode (safetensors writes 0600)."""
    from equiperceiver.files import ordinary_permissions

    sizes = {f.name: f.stat().st_size for f in sorted(folder.iterdir()) if f.name != MANIFEST_FILE}
    (folder / MANIFEST_FILE).write_text(
        json.dumps({"format_version": FORMAT_VERSION, "files": sizes}, indent=1)
    )
    for f in [*(folder / n for n in sizes), folder / MANIFEST_FILE]:
        ordinary_permissions(f)
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    _fsync_dir(folder)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def checkpoint_complete(folder: Path) -> bool | None:
    """True when ``folder``'s manifest matches its files, False when it does not (or the model/config file is
    missing), None when it has no manifest (checkpoints written before manifests existed)."""
    if not ((folder / MODEL_FILE).is_file() and (folder / CONFIG_FILE).is_file()):
        return False
    manifest = folder / MANIFEST_FILE
    if not manifest.is_file():
        return None
    try:
        sizes = json.loads(manifest.read_text())["files"]
        return all(
            (folder / name).is_file() and (folder / name).stat().st_size == size
            for name, size in sizes.items()
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False


def recover_checkpoint(directory: str | Path) -> bool:
    """If ``directory`` is missing because a swap was cut between its two renames, rename the complete
    ``.tmp`` (the newer; manifest required) or else the ``.old`` into place. Returns True if it did."""
    directory = Path(directory)
    if directory.exists():
        return False
    tmp = directory.with_name(directory.name + ".tmp")
    old = directory.with_name(directory.name + ".old")
    for candidate, ok in ((tmp, lambda c: c is True), (old, lambda c: c is not False)):
        if candidate.is_dir() and ok(checkpoint_complete(candidate)):
            os.replace(candidate, directory)
            _fsync_dir(directory.parent)
            print(
                f"recovered {directory} from {candidate.name} (an earlier checkpoint write was interrupted)",
                file=sys.stderr,
            )
            return True
    return False


def rng_state() -> dict:
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "key": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached": float(np_state[4]),
        },
        "python": [list(random.getstate()[1]), random.getstate()[0], random.getstate()[2]],
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        ("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"])
    )
    py = state["python"]
    random.setstate((py[1], tuple(py[0]), py[2]))


def save_checkpoint(
    directory: str | Path, *, model: torch.nn.Module, config: dict, trainer_state: dict | None = None
) -> Path:
    """Write ``directory`` (a folder) atomically; returns it."""
    directory = Path(directory)
    tmp = directory.with_name(directory.name + ".tmp")
    _remove_leftover(tmp)
    tmp.mkdir(parents=True)
    save_model(model, str(tmp / MODEL_FILE))
    (tmp / CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    if trainer_state is not None:
        torch.save(trainer_state, tmp / TRAINER_FILE)
    _write_manifest(tmp)  # flush before the swap; marks tmp complete
    _swap_in(tmp, directory)
    return directory


def _swap_in(tmp: Path, directory: Path) -> None:
    """``directory`` -> ``.old``, ``tmp`` -> ``directory``, drop ``.old`` (see :func:`recover_checkpoint`)."""
    old = directory.with_name(directory.name + ".old")
    _remove_leftover(old)
    if directory.exists():
        os.replace(directory, old)
    os.replace(tmp, directory)
    _fsync_dir(directory.parent)
    shutil.rmtree(old, ignore_errors=True)


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder, a run folder holding ``checkpoint/``, or a shipped ``pretrained:NAME``
    (see :mod:`equiperceiver.pretrained`)."""
    from equiperceiver.pretrained import is_pretrained, pretrained_folder

    if is_pretrained(path):
        return pretrained_folder(str(path))
    path = Path(path)
    for candidate in (path, path / "checkpoint"):
        recover_checkpoint(candidate)
        if (candidate / MODEL_FILE).is_file() and (candidate / CONFIG_FILE).is_file():
            if checkpoint_complete(candidate) is False:
                raise CheckpointError(
                    f"{candidate}: incomplete checkpoint (its files do not match {MANIFEST_FILE})"
                )
            return candidate
    raise FileNotFoundError(
        f"{path}: no checkpoint here (expected {MODEL_FILE} and {CONFIG_FILE}, or a run folder with "
        "checkpoint/)"
    )


def check_format_version(folder: Path) -> int:
    """The checkpoint's format version (``manifest.json``'s ``format_version``; 1 without a manifest or
    field); a CheckpointError naming the manifest, the expected and the found version when this code cannot
    read it."""
    manifest = folder / MANIFEST_FILE
    if not manifest.is_file():
        return 1
    try:
        found = json.loads(manifest.read_text()).get("format_version", 1)
    except (OSError, ValueError, AttributeError):
        raise CheckpointError(f"{manifest}: not a valid manifest (expected a JSON object)") from None
    if found != FORMAT_VERSION:
        hint = (
            " (written by a newer equiperceiver: upgrade it)"
            if isinstance(found, int) and found > FORMAT_VERSION
            else ""
        )
        raise CheckpointError(
            f"{manifest}: checkpoint format version {found!r}, this equiperceiver reads version "
            f"{FORMAT_VERSION}{hint}"
        )
    return found


def read_checkpoint_config(path: str | Path) -> dict:
    """The checkpoint's ``config.yaml`` (plain YAML only: tags such as ``!!python/...`` are refused), after
    checking the checkpoint's format version (:func:`check_format_version`)."""
    ckpt = find_checkpoint(path)
    check_format_version(ckpt)
    file = ckpt / CONFIG_FILE
    try:
        data = yaml.safe_load(file.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        problem = " ".join(str(err).split())
        raise CheckpointError(
            f"{file}: not a valid checkpoint config (plain YAML expected: {problem[:200]})"
        ) from None
    if not isinstance(data, dict):
        raise CheckpointError(
            f"{file}: not a valid checkpoint config (expected a mapping, got {type(data).__name__})"
        )
    for key, kind in (("task", str), ("model", dict), ("run", dict)):
        if not isinstance(data.get(key), kind):
            raise CheckpointError(
                f"{file}: not a valid checkpoint config ({key!r} missing or not a {kind.__name__})"
            )
    return data


def _read_weights(path: str | Path) -> tuple[Path, dict[str, torch.Tensor]]:
    """``model.safetensors`` of the checkpoint at ``path`` and its tensors; CheckpointError if unreadable."""
    from safetensors.torch import load_file

    file = find_checkpoint(path) / MODEL_FILE
    try:
        return file, load_file(str(file))
    except Exception as err:  # noqa: BLE001 - safetensors raises several types for a bad file
        problem = " ".join(str(err).split())
        raise CheckpointError(
            f"{file}: not a readable safetensors file (truncated or corrupt: {problem[:200]})"
        ) from None


def load_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Load ``model.safetensors`` of a checkpoint into ``model`` (built from the checkpoint's config).

    A compact (exported) checkpoint may store weights in float16 and omit the frozen pretrained backbone
    weights, which the model restores itself when it is built; every other key must be present with
    its shape."""
    from equiperceiver.model.backbone import pretrained_state_keys

    file, state = _read_weights(path)
    own = model.state_dict()
    missing = sorted(set(own) - set(state) - pretrained_state_keys(model))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in state if k in own and state[k].shape != own[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{file}: weights do not fit the model in {CONFIG_FILE} (missing {missing[:5]}, unexpected "
            f"{unexpected[:5]}, wrong shapes {wrong[:5]})"
        )
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=False)


def init_weights(model: torch.nn.Module, path: str | Path) -> tuple[int, list[str]]:
    """Start ``model`` from another checkpoint's weights (``train.init_from``: fine-tuning, e.g. a task
    from the shipped stereo model): every tensor whose name and shape match is copied, the rest keep
    their initialisation (a frozen pretrained backbone, which an exported checkpoint omits, keeps its
    pretrained weights). Returns (tensors copied, names kept). Raises CheckpointError when nothing
    matches (another architecture)."""
    from equiperceiver.model.backbone import pretrained_state_keys

    file, state = _read_weights(path)
    own = model.state_dict()
    fitting = {k: v.to(own[k].dtype) for k, v in state.items() if k in own and v.shape == own[k].shape}
    if not fitting:
        raise CheckpointError(
            f"{file}: train.init_from: no tensor fits this model (another architecture; expected names and "
            f"shapes like {next(iter(own))!r} {tuple(next(iter(own.values())).shape)})"
        )
    model.load_state_dict(fitting, strict=False)
    return len(fitting), sorted(set(own) - set(fitting) - pretrained_state_keys(model))


def export_checkpoint(
    source: str | Path,
    out_dir: str | Path,
    *,
    model: torch.nn.Module,
    dtype: torch.dtype = torch.float16,
    extra_config: dict | None = None,
) -> Path:
    """Write a compact inference checkpoint of ``model`` (loaded from ``source``) to ``out_dir``: weights in
    ``dtype`` without the frozen pretrained backbone weights, the source's ``config.yaml`` (plus
    ``extra_config``), no trainer state. Written atomically like :func:`save_checkpoint`."""
    from safetensors.torch import save_file

    from equiperceiver.model.backbone import pretrained_state_keys

    config = read_checkpoint_config(source)
    config.update(extra_config or {})
    skip = pretrained_state_keys(model)
    state = {
        k: (v.to(dtype) if v.is_floating_point() else v).contiguous()
        for k, v in model.state_dict().items()
        if k not in skip
    }
    out_dir = Path(out_dir)
    tmp = out_dir.with_name(out_dir.name + ".tmp")
    _remove_leftover(tmp)
    tmp.mkdir(parents=True)
    save_file(
        state,
        str(tmp / MODEL_FILE),
        metadata={"format": "equiperceiver-compact", "dtype": str(dtype).replace("torch.", "")},
    )
    (tmp / CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    _write_manifest(tmp)
    _swap_in(tmp, out_dir)
    return out_dir


def load_trainer_state(path: str | Path) -> dict:
    ckpt = find_checkpoint(path)
    f = ckpt / TRAINER_FILE
    if not f.is_file():
        raise CheckpointError(f"{ckpt}: no {TRAINER_FILE}; this checkpoint cannot resume training")
    import pickle

    try:
        state = torch.load(f, weights_only=True)
    except pickle.UnpicklingError:
        # torch's own message explains how to load the file unsafely: never that
        raise CheckpointError(
            f"{f}: not a valid checkpoint (it holds objects other than tensors and plain "
            "containers, which are never unpickled)"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError) as err:
        problem = " ".join(str(err).split())
        raise CheckpointError(
            f"{f}: not a valid checkpoint (truncated or corrupt: {problem[:160]})"
        ) from None
    if not isinstance(state, dict) or not {"optimizer", "scheduler", "rng", "step"} <= set(state):
        raise CheckpointError(f"{f}: not a valid checkpoint (expected optimizer, scheduler, rng and step)")
    return state

"""``run_task``: build a task's data and model, train, evaluate in both frames, write the run folder.

Run folder::

    config.yaml        the resolved run config (model, train, eval, task)
    metrics.json       {"dataset": {...}, "random_se3": {...}, "reference": {...}, ...}
    checkpoint/        model.safetensors, config.yaml, trainer.pt (resume state)
    tb/                TensorBoard scalars
    previews/          PNGs written by the task
    summary.txt        the printed summary
"""

from __future__ import annotations

import random
import shutil
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import torch
import yaml

from equiperceiver.config import from_dict, to_dict
from equiperceiver.devices import choose_device
from equiperceiver.files import write_json_atomic, write_text_atomic
from equiperceiver.model import count_parameters
from equiperceiver.progress import honours_progress
from equiperceiver.tasks import load_task
from equiperceiver.train.checkpoint import init_weights, load_weights
from equiperceiver.train.config import RunConfig, load_run_config, resolved_dict
from equiperceiver.train.distributed import init_distributed, shutdown_distributed
from equiperceiver.train.evaluate import evaluate
from equiperceiver.train.loop import train
from equiperceiver.train.threads import apply_threads
from equiperceiver.train.trained import build_task_and_model


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def format_summary(
    name: str, model_kind: str, metrics: dict, *, steps: int, seconds: float, columns: tuple[str, ...] = ()
) -> str:
    """The printed summary: ``columns`` (the task's ``summary_metrics``) of the dataset, random-frame and
    reference rows; without any of them present, the first six metric names."""
    keys = [k for k in columns if k in metrics["dataset"]] or sorted(metrics["dataset"])[:6]
    lines = [
        f"task {name}, model {model_kind}: {steps} steps in {seconds / 60:.1f} min, {metrics['num_images']} "
        "eval images"
    ]
    widths = [max(11, len(k) + 2) for k in keys]
    head = f"  {'':<28}" + "".join(f"{k:>{w}}" for k, w in zip(keys, widths))
    lines.append(head)
    for label, section in (
        ("model, dataset frame", "dataset"),
        ("model, random SE(3) frames", "random_se3"),
        ("reference", "reference"),
    ):
        row = metrics.get(section, {})
        lines.append(
            f"  {label:<28}" + "".join(f"{row.get(k, float('nan')):>{w}.4f}" for k, w in zip(keys, widths))
        )
    return "\n".join(lines)


RUN_ARTEFACTS = (
    "config.yaml",
    "metrics.json",
    "summary.txt",
    "checkpoint",
    "checkpoint.tmp",
    "checkpoint.old",
    "tb",
    "previews",
)


def holds_run(folder: Path) -> bool:
    """True when ``folder`` holds a run's config or checkpoint (what --resume / --overwrite are about)."""
    return any(
        (folder / name).exists() for name in ("config.yaml", "checkpoint", "checkpoint.tmp", "checkpoint.old")
    )


@honours_progress  # progress=False: no bar of any kind, the task's data rendering included
def run_task(
    task_ref: str | Path,
    *,
    preset: str | None = None,
    config_file: str | Path | None = None,
    overrides: list[str] | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Train and evaluate a task; returns the run folder.

    ``resume`` continues the run in ``out_dir`` (its saved config, plus ``overrides``); ``overwrite`` replaces
    the run there; without either an ``out_dir`` holding a run is refused. Nothing in ``out_dir`` is touched
    until the config, task, model, data and (resuming) checkpoint have all loaded."""
    from equiperceiver.config import ConfigError, load_yaml, merge, parse_overrides
    from equiperceiver.files import check_writable_dir
    from equiperceiver.train.checkpoint import CheckpointError, find_checkpoint, load_trainer_state
    from equiperceiver.train.config import _normalise_model

    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    if resume and out_dir is None:
        raise ConfigError("--resume needs --out RUN_DIR (the run to continue)")
    if resume and (preset is not None or config_file is not None):
        raise ConfigError(
            "--resume continues the run's saved config.yaml: --preset and --config do not apply "
            "(key=value overrides do)"
        )
    spec = load_task(task_ref)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"{spec.name}-{{kind}}-{stamp}"
    if out_dir is not None:
        check_writable_dir(out, "--out")
    checkpoint_dir = out / "checkpoint"
    trainer_state = None
    if resume:
        if not out.is_dir():
            raise ConfigError(f"--resume: {out} is not a run folder (no such folder)")
        if not (out / "config.yaml").is_file():
            raise CheckpointError(f"{out / 'config.yaml'}: --resume: not found (not a run folder?)")
        saved = load_yaml(out / "config.yaml")
        if overrides:
            saved = merge(saved, _normalise_model(parse_overrides(overrides)))
        try:
            run_cfg = from_dict(RunConfig, saved)
        except ConfigError as err:
            if overrides:
                raise
            raise CheckpointError(f"{out / 'config.yaml'}: {err}") from None
        try:
            find_checkpoint(checkpoint_dir)
        except FileNotFoundError:
            raise CheckpointError(f"{checkpoint_dir}: --resume: no checkpoint to continue from") from None
        trainer_state = load_trainer_state(checkpoint_dir)
    else:
        if out_dir is not None and holds_run(out) and not overwrite:
            raise ConfigError(
                f"--out {out}: already holds a run; pass --resume to continue it or --overwrite to replace it"
            )
        run_cfg, _ = load_run_config(
            spec.default_config, preset=preset, config_file=config_file, overrides=overrides
        )
    device = choose_device(run_cfg.train.device)
    # a resumed run keeps the thread count it started with: other counts round differently
    threads = apply_threads(run_cfg.train.threads, saved=(trainer_state or {}).get("threads"))
    dist_info = init_distributed(device)
    seed_everything(run_cfg.train.seed)
    built = build_task_and_model(spec, run_cfg)
    task, task_cfg, model, model_cfg = built.task, built.task_config, built.model, built.model_config
    model.to(device)
    if out_dir is None:
        out = Path(str(out).replace("{kind}", model_cfg.kind))
        checkpoint_dir = out / "checkpoint"
    if resume:
        load_weights(model, checkpoint_dir)
    elif run_cfg.train.init_from:
        copied, kept = init_weights(model, run_cfg.train.init_from)
        if progress:
            print(
                f"train.init_from {run_cfg.train.init_from}: {copied} tensors copied, {len(kept)} keep their "
                f"initialisation"
                + (f" ({', '.join(kept[:4])}{', ...' if len(kept) > 4 else ''})" if kept else "")
            )
    resolved = resolved_dict(run_cfg, task_cfg)
    train_ds = task.build_dataset("train")
    stats = task.train_statistics(train_ds)
    ckpt_config = {
        "task": spec.name,
        "task_source": spec.source,
        "run": resolved,
        "model": to_dict(model_cfg),
        "train_statistics": stats,
    }

    def start_writing():
        """Called by the loop once the resume state has loaded: from here on the run folder is written."""
        if not dist_info.is_main:
            return None
        if overwrite:
            for name in RUN_ARTEFACTS:
                target = out / name
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(str(out / "tb"))

    if dist_info.is_main and progress:
        print(
            f"{spec.name}: {model_cfg.kind} model, {count_parameters(model):,} parameters, {len(train_ds)} "
            f"training samples, {threads} threads, run folder {out}"
        )
    result = train(
        model=model,
        loss_fn=lambda m, batch, step: task.training_loss(m, batch, step=step),
        dataset=train_ds,
        collate=task.collate,
        cfg=run_cfg.train,
        device=device,
        dist_info=dist_info,
        checkpoint_dir=checkpoint_dir,
        checkpoint_config=ckpt_config,
        resume=resume,
        trainer_state=trainer_state,
        on_start=start_writing,
        progress=progress,
    )
    writer = result.writer
    if dist_info.is_main:
        metrics = evaluate_run(task, model, run_cfg, stats, device=device, out=out, progress=progress)
        metrics.update(
            {
                "task": spec.name,
                "model": model_cfg.kind,
                "steps": result.step,
                "train_seconds": result.seconds,
                "interrupted": result.interrupted,
                "final_loss": result.last_loss,
            }
        )
        write_json_atomic(out / "metrics.json", metrics)
        summary = format_summary(
            spec.name,
            model_cfg.kind,
            metrics,
            steps=result.step,
            seconds=result.seconds,
            columns=task.summary_metrics,
        )
        write_text_atomic(out / "summary.txt", summary + "\n")
        if writer is not None:
            for section in ("dataset", "random_se3", "reference"):
                for k, v in metrics[section].items():
                    writer.add_scalar(f"eval_{section}/{k}", v, result.step)
            writer.close()
        if progress:
            print(summary)
    shutdown_distributed()
    return out


def evaluate_run(
    task,
    model,
    run_cfg: RunConfig,
    stats: dict,
    *,
    device,
    out: Path,
    progress: bool,
    source: str | None = None,
) -> dict:
    eval_ds = task.build_dataset("eval", source=source)
    t0 = time.perf_counter()
    metrics = evaluate(
        task,
        model,
        eval_ds,
        cfg=run_cfg.eval,
        device=device,
        train_statistics=stats,
        preview_dir=out / "previews",
        progress=progress,
    )
    metrics.update(task.dataset_report(model, eval_ds, device=device))  # source-specific extra output
    metrics["eval_seconds"] = time.perf_counter() - t0
    metrics["train_statistics"] = stats
    return metrics


@honours_progress
def evaluate_checkpoint(
    path: str | Path,
    *,
    source: str | None = None,
    out_dir: str | Path | None = None,
    overrides: list[str] | None = None,
    progress: bool = True,
    task: str | Path | None = None,
    device: str | None = None,
) -> dict:
    """Re-evaluate a saved checkpoint (run folder, checkpoint folder or ``pretrained:NAME``), optionally on
    another data source: :func:`~equiperceiver.train.trained.load_trained` then :func:`evaluate_trained`.

    The task is the checkpoint's registered task, or the folder ``task`` the user names. ``device``: auto,
    cpu, cuda[:N] (``--device``); None = the saved ``train.device``."""
    from equiperceiver.train.trained import load_trained

    return evaluate_trained(
        load_trained(path, task=task, overrides=overrides),
        source=source,
        out_dir=out_dir,
        progress=progress,
        device=device,
    )


@honours_progress
def evaluate_trained(
    trained,
    *,
    source: str | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    device: str | None = None,
) -> dict:
    """Evaluate a loaded :class:`~equiperceiver.train.trained.Trained` and write ``metrics.json`` to
    ``out_dir`` (default beside the checkpoint: ``RUN/eval``) on ``device`` (None: the saved
    ``train.device``). Fails with a DataError naming the data when no evaluation image has valid ground truth
    (the metrics would be empty)."""
    from equiperceiver.errors import DataError
    from equiperceiver.files import check_writable_dir

    device = (
        choose_device(device, key="--device")
        if device is not None
        else choose_device(trained.run.train.device)
    )
    model = trained.model.to(device)
    out = Path(out_dir) if out_dir is not None else trained.path.parent / "eval"
    check_writable_dir(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    stats = trained.saved.get("train_statistics")
    if stats is None:  # an old checkpoint; {} is a task without statistics (pose): no training data needed
        stats = trained.task.train_statistics(trained.task.build_dataset("train"))
    metrics = evaluate_run(
        trained.task, model, trained.run, stats, device=device, out=out, progress=progress, source=source
    )
    if not metrics.get("dataset") and "sparse_agreement" not in metrics:
        raise DataError(
            source or "the task's evaluation data",
            f"no evaluation image has valid ground-truth depth "
            f"({metrics.get('num_images', 0)} images read): nothing to evaluate",
        )
    metrics.update(
        {
            "task": trained.spec.name,
            "model": trained.saved["model"].get("kind", "?"),
            "checkpoint": str(trained.path),
            "data": source or "task default",
        }
    )
    write_json_atomic(out / "metrics.json", metrics)
    return metrics

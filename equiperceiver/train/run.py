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
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import torch
import yaml

from equiperceiver.config import from_dict, to_dict
from equiperceiver.data.files import write_json_atomic, write_text_atomic
from equiperceiver.model import build_model, count_parameters
from equiperceiver.model.config import ModelConfig
from equiperceiver.plugins import TaskSpec, load_task
from equiperceiver.train.checkpoint import find_checkpoint, load_weights, read_checkpoint_config
from equiperceiver.train.config import RunConfig, load_run_config, resolved_dict
from equiperceiver.train.distributed import init_distributed, shutdown_distributed
from equiperceiver.train.evaluate import evaluate
from equiperceiver.train.loop import train
from equiperceiver.train.threads import apply_threads


def choose_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def format_summary(name: str, model_kind: str, metrics: dict, *, steps: int, seconds: float) -> str:
    keys = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1"]
    keys = [k for k in keys if k in metrics["dataset"]] or sorted(metrics["dataset"])[:6]
    lines = [f"task {name}, model {model_kind}: {steps} steps in {seconds / 60:.1f} min, {metrics['num_images']} eval images"]
    widths = [max(11, len(k) + 2) for k in keys]
    head = f"  {'':<28}" + "".join(f"{k:>{w}}" for k, w in zip(keys, widths))
    lines.append(head)
    for label, section in (("model, dataset frame", "dataset"), ("model, random SE(3) frames", "random_se3"), ("reference", "reference")):
        row = metrics.get(section, {})
        lines.append(f"  {label:<28}" + "".join(f"{row.get(k, float('nan')):>{w}.4f}" for k, w in zip(keys, widths)))
    return "\n".join(lines)


def build_task_and_model(spec: TaskSpec, run_cfg: RunConfig):
    task_cfg = from_dict(spec.config_class, run_cfg.task, path="task")
    model_cfg = run_cfg.model_config()
    task = spec.build(task_cfg)
    model = build_model(model_cfg, head_factory=task.head_factory)
    return task, task_cfg, model, model_cfg


def run_task(
    task_ref: str | Path,
    *,
    preset: str | None = None,
    config_file: str | Path | None = None,
    overrides: list[str] | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Train and evaluate a task; returns the run folder. ``resume`` continues the run in ``out_dir``."""
    spec = load_task(task_ref)
    if resume:
        if out_dir is None:
            raise ValueError("--resume needs --out RUN_DIR (the run to continue)")
        saved = yaml.safe_load((Path(out_dir) / "config.yaml").read_text())
        run_cfg = from_dict(RunConfig, saved)
    else:
        run_cfg, _ = load_run_config(spec.default_config, preset=preset, config_file=config_file, overrides=overrides)
    device = choose_device(run_cfg.train.device)
    threads = apply_threads(run_cfg.train.threads)
    dist_info = init_distributed(device)
    seed_everything(run_cfg.train.seed)
    task, task_cfg, model, model_cfg = build_task_and_model(spec, run_cfg)
    model.to(device)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"{spec.name}-{model_cfg.kind}-{stamp}"
    checkpoint_dir = out / "checkpoint"
    if resume:
        load_weights(model, checkpoint_dir)
    resolved = resolved_dict(run_cfg, task_cfg)
    if dist_info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
    writer = None
    if dist_info.is_main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"))
    train_ds = task.build_dataset("train")
    stats = task.train_statistics(train_ds)
    ckpt_config = {"task": spec.name, "task_source": spec.source, "run": resolved, "model": to_dict(model_cfg), "train_statistics": stats}
    if dist_info.is_main and progress:
        print(f"{spec.name}: {model_cfg.kind} model, {count_parameters(model):,} parameters, {len(train_ds)} training samples, "
              f"{threads} threads, run folder {out}")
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
        writer=writer,
        resume=resume,
        progress=progress,
    )
    if dist_info.is_main:
        metrics = evaluate_run(task, model, run_cfg, stats, device=device, out=out, progress=progress)
        metrics.update({"task": spec.name, "model": model_cfg.kind, "steps": result.step, "train_seconds": result.seconds,
                        "interrupted": result.interrupted, "final_loss": result.last_loss})
        write_json_atomic(out / "metrics.json", metrics)
        summary = format_summary(spec.name, model_cfg.kind, metrics, steps=result.step, seconds=result.seconds)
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


def evaluate_run(task, model, run_cfg: RunConfig, stats: dict, *, device, out: Path, progress: bool, source: str | None = None) -> dict:
    eval_ds = task.build_dataset("eval", source=source)
    t0 = time.perf_counter()
    metrics = evaluate(task, model, eval_ds, cfg=run_cfg.eval, device=device, train_statistics=stats,
                       preview_dir=out / "previews", progress=progress)
    report = getattr(task, "dataset_report", None)  # optional Task hook: source-specific extra output
    if report is not None:
        metrics.update(report(model, eval_ds, device=device))
    metrics["eval_seconds"] = time.perf_counter() - t0
    metrics["train_statistics"] = stats
    return metrics


def evaluate_checkpoint(path: str | Path, *, source: str | None = None, out_dir: str | Path | None = None,
                        overrides: list[str] | None = None, progress: bool = True) -> dict:
    """Re-evaluate a saved checkpoint (run folder or checkpoint folder), optionally on another data source."""
    ckpt = find_checkpoint(path)
    saved = read_checkpoint_config(ckpt)
    source_folder = saved.get("task_source", "")
    spec = load_task(source_folder if source_folder and Path(source_folder).is_dir() else saved["task"])
    run_data = saved["run"]
    if overrides:
        from equiperceiver.config import merge, parse_overrides

        run_data = merge(run_data, parse_overrides(overrides))
    run_cfg = from_dict(RunConfig, run_data)
    task_cfg = from_dict(spec.config_class, run_cfg.task, path="task")
    task = spec.build(task_cfg)
    model = build_model(from_dict(ModelConfig, saved["model"]), head_factory=task.head_factory)
    load_weights(model, ckpt)
    device = choose_device(run_cfg.train.device)
    model.to(device)
    out = Path(out_dir) if out_dir is not None else ckpt.parent / "eval"
    out.mkdir(parents=True, exist_ok=True)
    stats = saved.get("train_statistics") or task.train_statistics(task.build_dataset("train"))
    metrics = evaluate_run(task, model, run_cfg, stats, device=device, out=out, progress=progress, source=source)
    metrics.update({"task": spec.name, "model": saved["model"]["kind"], "checkpoint": str(ckpt), "data": source or "task default"})
    write_json_atomic(out / "metrics.json", metrics)
    return metrics

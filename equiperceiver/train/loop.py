"""The training loop: AdamW, step-halving schedule, clipping, optional bf16, DDP, resumable checkpoints."""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import Dataset
from tqdm import tqdm

from equiperceiver.devices import move_to
from equiperceiver.nn import kernels
from equiperceiver.train.checkpoint import load_trainer_state, rng_state, save_checkpoint, set_rng_state
from equiperceiver.train.config import TrainConfig
from equiperceiver.train.distributed import DistInfo, local_slice


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig):
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), weight_decay=cfg.weight_decay
    )
    every = cfg.lr_halve_every or max(1, int(0.4 * cfg.steps))
    warmup = cfg.warmup_steps

    def factor(step: int) -> float:
        w = min(1.0, (step + 1) / warmup) if warmup else 1.0
        return w * 0.5 ** (step // every)

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    return optimizer, scheduler


def batch_indices(num_samples: int, batch_size: int, step: int, seed: int) -> list[int]:
    """The global batch of ``step``: epochs of a seeded permutation, so it depends on (seed, step) only."""
    per_epoch = max(1, num_samples // batch_size)
    epoch, k = divmod(step, per_epoch)
    perm = torch.randperm(
        num_samples, generator=torch.Generator().manual_seed(seed * 100003 + epoch)
    ).tolist()
    if num_samples < batch_size:  # tiny datasets: repeat
        perm = (perm * math.ceil(batch_size / num_samples))[:batch_size]
        return perm
    return perm[k * batch_size : (k + 1) * batch_size]


@dataclass
class TrainResult:
    step: int  # steps completed
    interrupted: bool
    seconds: float
    last_loss: float
    writer: object = None  # the writer ``on_start`` returned (or the one passed in)


def train(
    *,
    model: torch.nn.Module,
    loss_fn: Callable[[torch.nn.Module, dict, int], tuple[torch.Tensor, dict]],
    dataset: Dataset,
    collate: Callable[[list], dict],
    cfg: TrainConfig,
    device: torch.device,
    dist_info: DistInfo,
    checkpoint_dir: Path,
    checkpoint_config: dict,
    writer=None,
    resume: bool = False,
    trainer_state: dict | None = None,
    on_start: Callable[[], object] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Run ``cfg.steps`` optimisation steps (from the last checkpoint when ``resume``).

    ``loss_fn(model, batch, step)`` returns the loss of this rank's share of the global batch. Ctrl-C
    saves a checkpoint and returns with ``interrupted=True``. ``trainer_state``: the resume state, if already
    read. ``on_start()`` runs once the resume state has loaded, before the first step; what it returns
    (if not None) becomes the ``writer``.
    """
    from equiperceiver.train.checkpoint import TRAINER_FILE, CheckpointError

    optimizer, scheduler = make_optimizer(model, cfg)
    start = 0
    if resume:
        state = trainer_state if trainer_state is not None else load_trainer_state(checkpoint_dir)
        try:
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            set_rng_state(state["rng"])
            start = int(state["step"])
        except (ValueError, KeyError, TypeError, RuntimeError, IndexError) as err:
            problem = " ".join(str(err).split())
            raise CheckpointError(
                f"{checkpoint_dir / TRAINER_FILE}: optimiser state does not fit this model ({problem[:160]})"
            ) from None
    if on_start is not None:
        writer = on_start() or writer
    trained = DistributedDataParallel(model) if dist_info.enabled else model

    def save(step: int) -> None:
        if dist_info.is_main:
            save_checkpoint(
                checkpoint_dir,
                model=model,
                config=checkpoint_config,
                trainer_state={
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "rng": rng_state(),
                    "step": step,
                    "threads": torch.get_num_threads(),
                },
            )

    if device.type == "cpu" and kernels.enabled():
        kernels.load()  # a first use compiles the fused kernels: before the time budget starts
    t0 = time.perf_counter()
    bar = tqdm(
        total=cfg.steps,
        initial=start,
        desc="train",
        unit="step",
        disable=not (progress and dist_info.is_main),
        dynamic_ncols=True,
    )
    step, loss_value, interrupted = start, float("nan"), False
    autocast = (
        (lambda: torch.autocast(device_type=device.type, dtype=torch.bfloat16))
        if cfg.bf16
        else contextlib.nullcontext
    )
    try:
        while step < cfg.steps:
            if cfg.max_minutes and (time.perf_counter() - t0) / 60.0 > cfg.max_minutes:
                break
            indices = local_slice(batch_indices(len(dataset), cfg.batch_size, step, cfg.seed), dist_info)
            batch = collate([dataset[i] for i in indices])
            batch = move_to(batch, device)
            model.train()
            with autocast():
                loss, logs = loss_fn(trained, batch, step)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = (
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                if cfg.grad_clip > 0
                else torch.tensor(0.0)
            )
            optimizer.step()
            scheduler.step()
            step += 1
            loss_value = float(loss.detach())
            if not math.isfinite(loss_value):
                raise FloatingPointError(f"training loss became {loss_value} at step {step}")
            bar.update(1)
            bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{scheduler.get_last_lr()[0]:.2e}")
            if writer is not None and dist_info.is_main and (step % cfg.log_every == 0 or step == 1):
                writer.add_scalar("train/loss", loss_value, step)
                writer.add_scalar("train/lr", scheduler.get_last_lr()[0], step)
                writer.add_scalar("train/grad_norm", float(grad_norm), step)
                for k, v in logs.items():
                    writer.add_scalar(f"train/{k}", v, step)
            if cfg.checkpoint_every and step % cfg.checkpoint_every == 0 and step < cfg.steps:
                save(step)
    except KeyboardInterrupt:
        interrupted = True
        bar.write(f"interrupted at step {step}: saving a checkpoint to {checkpoint_dir}")
    finally:
        bar.close()
    if dist_info.enabled:
        check_ranks_in_sync(model)
    save(step)
    return TrainResult(
        step=step,
        interrupted=interrupted,
        seconds=time.perf_counter() - t0,
        last_loss=loss_value,
        writer=writer,
    )


def check_ranks_in_sync(model: torch.nn.Module, *, atol: float = 1e-6) -> None:
    """Raise if the parameters differ between DDP ranks (max over ranks of |p - p_rank0|)."""
    import torch.distributed as dist

    flat = torch.cat([p.detach().reshape(-1).float().cpu() for p in model.parameters()])
    reference = flat.clone()
    dist.broadcast(reference, src=0)
    diff = (flat - reference).abs().max()
    dist.all_reduce(diff, op=dist.ReduceOp.MAX)
    if float(diff) > atol:
        raise RuntimeError(f"DDP ranks out of sync: parameters differ by up to {float(diff):.3g}")

"""Detector training over several processes with `DistributedDataParallel` (`train_ddp`).

`torchrun --nproc-per-node N -m maritime_sod train-detector ...` runs `train_ddp(config)` in every process:

* model: built with the same seed on every rank, wrapped in `torch.nn.parallel.DistributedDataParallel`
  (gradients all-reduced, i.e. averaged, after each backward; gloo on CPU, NCCL on `cuda:LOCAL_RANK`);
* data: `batch_size` is per rank, so a step sees `batch_size * world_size` images. Every epoch has one order for
  all ranks (seeded by seed and epoch, as in `maritime_sod.models.training.train`); global batch `b` is
  `order[b * B * W:(b + 1) * B * W]` and rank `r` takes every W-th image of it from the r-th
  (`rank_batch`), so the ranks see disjoint images and the union is what one process with batch `B * W`
  sees. Augmentation randomness is the rank's own: a generator seeded by (seed, rank, step)
  (`rank_generator`), which also makes a resumed run draw what the uninterrupted one would have;
* loop: `maritime_sod.trainer.TrainingLoop`, the one of `train` (stopping rules, the time budget of this
  invocation, resume mid-epoch, progress bar and loss lines on rank 0, threads restored), with `agree` plugged
  in: after every step the ranks agree (one all-gather) on the largest elapsed time, on whether any rank must
  stop and on the mean loss, so the time budget is shared, they all stop after the same step and use the same
  learning rate;
* rank 0 validates and writes the checkpoints (the format of `maritime_sod.models.save_checkpoint`, resumable
  by `train` and `train_ddp`); the others wait. At the end every rank takes rank 0's BatchNorm statistics
  (`sync_buffers`), the ranks compare a checksum of their weights, and the run fails if they differ.

`resume` continues a checkpoint; with another number of processes than the run that wrote it, only a checkpoint
written at the end of an epoch can be continued (the positions inside an epoch depend on the global batch).
"""
from __future__ import annotations

import math
import time
from typing import Any, Dict, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from ..classes import NUM_CLASSES
from .. import distributed as D
from ..trainer import TrainingLoop, log_line, torch_threads
from .checkpoint import load_checkpoint, save_checkpoint
from .factory import build_detector
from .training import (TrainConfig, WarmupCosine, check_train_config, epoch_order, evaluate_detector, init_weights,
                       load_sample, metrics_summary, rng_state, schedule_progress, train_mode)

__all__ = ["train_ddp", "rank_batch", "steps_per_epoch", "rank_generator", "agree", "wrap_model",
           "sync_buffers", "weights_checksum"]


def steps_per_epoch(num_images: int, batch_size: int, world_size: int) -> int:
    """Steps of one epoch: `ceil(num_images / (batch_size * world_size))` (at least 1 for a non-empty set)."""
    if num_images < 1:
        raise ValueError(f"num_images: expected at least 1, got {num_images!r}")
    return math.ceil(num_images / (batch_size * world_size))


def rank_batch(order: Tensor, step_in_epoch: int, batch_size: int, rank: int, world_size: int) -> Tensor:
    """The image indices of `rank` at step `step_in_epoch` of an epoch.

    Args:
        order (Tensor[N]): the epoch's order (a permutation, the same on every rank).
        step_in_epoch: in [0, steps_per_epoch(N, batch_size, world_size)).
        batch_size: images per rank and step.
        rank, world_size: this process in the job.

    Returns:
        Tensor[K] with 1 <= K <= batch_size: every `world_size`-th index of the global batch
        `order[s * B * W:(s + 1) * B * W]` from the `rank`-th on. A last global batch with fewer images than
        ranks is topped up from the start of the order, so that no rank has an empty step (DDP needs every rank
        in every backward).
    """
    n = int(order.numel())
    if not 0 <= step_in_epoch < steps_per_epoch(n, batch_size, world_size):
        raise ValueError(f"step_in_epoch: expected an integer in [0, {steps_per_epoch(n, batch_size, world_size)}), "
                         f"got {step_in_epoch!r}")
    glob = order[step_in_epoch * batch_size * world_size:(step_in_epoch + 1) * batch_size * world_size]
    if glob.numel() < world_size:
        extra = order[torch.arange(world_size - glob.numel()) % n]
        glob = torch.cat([glob, extra])
    return glob[rank::world_size]


def rank_generator(seed: int, rank: int, step: int) -> torch.Generator:
    """A torch.Generator for the augmentation of (seed, rank, step): distinct streams per rank and step."""
    state = np.random.SeedSequence([int(seed) % (2 ** 32), int(rank), int(step)]).generate_state(2, np.uint32)
    g = torch.Generator()
    g.manual_seed(int(state[0]) << 32 | int(state[1]))
    return g


def agree(stop: bool, elapsed_s: float, loss: float) -> Tuple[bool, float, float]:
    """One all-gather per step: (any rank stops, largest elapsed time, mean loss over ranks).

    One process: the arguments unchanged."""
    if not D.is_initialized():
        return bool(stop), float(elapsed_s), float(loss)
    import torch.distributed as dist

    mine = torch.tensor([1.0 if stop else 0.0, float(elapsed_s), float(loss)], dtype=torch.float64)
    parts = [torch.zeros_like(mine) for _ in range(dist.get_world_size())]
    try:
        dist.all_gather(parts, mine)
    except RuntimeError as exc:
        raise D.timeout_error(exc, "train-detector: step") from None
    table = torch.stack(parts)
    return bool(table[:, 0].max() > 0), float(table[:, 1].max()), float(table[:, 2].mean())


def wrap_model(model: nn.Module, device: torch.device) -> nn.Module:
    """`DistributedDataParallel(model)` on `device` (the model itself in one process)."""
    if not D.is_initialized():
        return model
    from torch.nn.parallel import DistributedDataParallel

    if device.type == "cuda":
        return DistributedDataParallel(model, device_ids=[device.index], output_device=device.index)
    return DistributedDataParallel(model)


def sync_buffers(model: nn.Module, src: int = 0) -> None:
    """Broadcast the buffers (BatchNorm running statistics) of rank `src` to every rank (no-op in one process).

    DDP broadcasts them at the start of every forward, so after the last step each rank still holds the
    statistics of its own last batch."""
    if not D.is_initialized():
        return
    import torch.distributed as dist

    for b in model.buffers():
        if b.is_floating_point() or b.dtype in (torch.int64, torch.int32):
            dist.broadcast(b.data, src)


def weights_checksum(model: nn.Module) -> Tensor:
    """Tensor[P] float64: the sum of each parameter and buffer (a cheap fingerprint of the weights)."""
    return torch.stack([t.detach().double().sum().cpu() for t in model.state_dict().values()
                        if t.is_floating_point()])


def _log(info: D.DistInfo, msg: str) -> None:
    if info.main:
        log_line(msg)


def train_ddp(config: TrainConfig) -> Dict[str, Any]:
    """Train as `maritime_sod.models.training.train` does, as one rank of a torchrun job (see the module
    docstring); in a single process it is the same loop without DDP.

    The loop is `maritime_sod.trainer.TrainingLoop`, the one of `train`, with `agree` plugged in: the same
    stopping, time-budget (of this invocation, shared by the ranks), resume, progress and logging rules (rank 0
    logs, on stderr), and `torch.set_num_threads(threads)` restored after the run.

    Returns:
        On every rank the summary of `train` (`checkpoint`, `steps`, `epochs`, `history`, `val`, `minutes`,
        `minutes_this_run`, `stopped`, `losses`: the mean over ranks per step) plus `world_size`,
        `global_batch_size`, `images_per_second` (all ranks together, training steps only) and `model` (this
        rank's unwrapped model).

    Raises:
        ValueError: bad settings (messages name the field; `workers` must be 0), or a resume across world sizes
            from inside an epoch.
        RuntimeError: the ranks' weights differ at the end, or a rank did not arrive within the timeout.
    """
    cfg = check_train_config(config)
    if cfg.workers:
        raise ValueError(f"workers: expected 0 under torchrun (each rank loads its own share of a batch), got "
                         f"{cfg.workers}")
    with torch_threads(cfg.threads):  # restored after training, as in `train`
        return _train_ddp(cfg)


def _train_ddp(cfg: TrainConfig) -> Dict[str, Any]:
    """`train_ddp` after the checks: setup, `maritime_sod.trainer.TrainingLoop` with `agree`, save, compare."""
    import random

    from ..data.coco import CocoDetection

    info = D.dist_info()
    device = torch.device(cfg.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if device.type == "cuda" and info.distributed:
        device = torch.device("cuda", info.local_rank if device.index is None or info.local_world_size > 1
                              else device.index)
    D.init(device=device)
    world = info.world_size if D.is_initialized() else 1

    random.seed(cfg.seed)
    np.random.seed(cfg.seed % (2 ** 32))
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank (DDP also broadcasts rank 0's)
    dataset = CocoDetection(cfg.train, image_dir=cfg.images)
    if len(dataset) == 0:
        raise ValueError(f"train: expected a COCO file with images, got none in {cfg.train}")
    model = build_detector(cfg.preset, num_classes=NUM_CLASSES, **cfg.overrides).to(device)

    spe = steps_per_epoch(len(dataset), cfg.batch_size, world)
    total_steps = cfg.epochs * spe
    epoch, step, elapsed_before, history = 0, 0, 0.0, []
    ck: Dict[str, Any] = {}
    if cfg.init:
        init_weights(model, cfg.init, cfg.preset, device)
        _log(info, f"weights initialised from {cfg.init} (fresh optimizer and schedule)")
    if cfg.resume:
        resumed, ck = load_checkpoint(cfg.resume, device=device)
        model.load_state_dict(resumed.state_dict())
        del resumed
    decay, no_decay = [], []
    for _, p in model.named_parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                                   {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr)
    schedule = WarmupCosine(optimizer, cfg.warmup_steps, cfg.min_lr_ratio)
    use_amp = bool(cfg.amp and device.type == "cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    if ck and "optimizer" in ck:
        optimizer.load_state_dict(ck["optimizer"])
        schedule.load_state_dict(ck["scheduler"])
        if use_amp and ck.get("scaler"):
            scaler.load_state_dict(ck["scaler"])
        epoch, step = int(ck["epoch"]), int(ck["step"])
        elapsed_before = float(ck.get("elapsed_s", 0.0))
        history = list(ck.get("history", []))
        old_world = int(ck.get("meta", {}).get("world_size", 1))
        if old_world != world:
            old_batch = int(ck.get("meta", {}).get("train_config", {}).get("batch_size", cfg.batch_size))
            old_spe = steps_per_epoch(len(dataset), old_batch, old_world)
            if step != epoch * old_spe:
                raise ValueError(f"resume: {cfg.resume} stopped inside epoch {epoch + 1} of a run with {old_world} "
                                 f"process(es); continue it with {old_world} (--nproc-per-node), or from a "
                                 f"checkpoint written at the end of an epoch")
            step = epoch * spe
        _log(info, f"resumed from {cfg.resume} at epoch {epoch}, step {step}")
    net = wrap_model(model, device)

    loop = TrainingLoop(cfg.epochs, spe, max_steps=cfg.max_steps, max_minutes=cfg.max_minutes,
                        progress=cfg.progress, log_every=cfg.log_every, agree=agree, quiet=not info.main)
    # Under a time budget the schedule anneals over the budget of this invocation, from where it stood (as in
    # `train`); the loop's elapsed time is the agreed one, so every rank sets the same learning rate.
    progress_at_start = float(schedule.progress)
    last_val: Dict[str, Any] = {}
    state: Dict[str, Any] = {"epoch": epoch, "step": step, "g": rank_generator(cfg.seed, info.rank, step),
                             "seconds": 0.0, "images": 0}

    def minutes() -> float:
        return (elapsed_before + loop.elapsed()) / 60.0

    def progress_fraction() -> float:
        return schedule_progress(state["step"], total_steps, progress_at_start,
                                 loop.time_fraction() if cfg.max_minutes is not None else None)

    def save() -> None:
        if not info.main:
            return
        meta = {"train_config": cfg.to_dict(), "epoch": state["epoch"], "step": state["step"], "minutes": minutes(),
                "device": str(device), "torch": torch.__version__, "val": metrics_summary(last_val),
                "world_size": world, "global_batch_size": cfg.batch_size * world, **cfg.meta}
        save_checkpoint(cfg.out, model, meta=meta, optimizer=optimizer.state_dict(), scheduler=schedule.state_dict(),
                        scaler=scaler.state_dict() if use_amp else None, epoch=state["epoch"], step=state["step"],
                        elapsed_s=elapsed_before + loop.elapsed(), history=history, rng=rng_state(state["g"]))

    def validate() -> Dict[str, Any]:
        if not cfg.val or not info.main:
            return {}
        model.eval()
        m = evaluate_detector(model, cfg.val, image_dir=cfg.val_images, batch_size=4,
                              max_images=cfg.val_max_images, progress=False)
        train_mode(model, cfg.freeze_norm)
        history.append({"epoch": state["epoch"], "step": state["step"], "minutes": round(minutes(), 2),
                        **metrics_summary(m)})
        _log(info, f"val epoch {state['epoch']} step {state['step']}: AP {m['AP']:.4f} AP50 {m['AP50']:.4f} "
                   f"AP50_small {m.get('AP50_small', float('nan')):.4f}")
        return m

    orders: Dict[int, Tensor] = {}

    def step_fn(ep: int, b: int) -> float:
        t_step = time.perf_counter()
        if ep not in orders:  # one order per epoch for all ranks, from (seed, epoch) only
            orders.clear()
            orders[ep] = epoch_order(len(dataset), cfg.seed, ep)
        g = state["g"] = rank_generator(cfg.seed, info.rank, state["step"])
        samples = [load_sample(dataset, int(i), cfg.augment, g)
                   for i in rank_batch(orders[ep], b, cfg.batch_size, info.rank, world)]
        images = [s[0].to(device, non_blocking=True) for s in samples]
        targets = [{k: v.to(device) for k, v in s[1].items()} for s in samples]
        with torch.autocast(device.type, enabled=use_amp):
            parts = net(images, targets)
            loss = sum(parts.values())
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()  # DDP averages the gradients over the ranks here
        scaler.unscale_(optimizer)
        nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        state["step"] += 1
        schedule.step(progress_fraction())
        value = float(loss.detach())
        state["seconds"] += time.perf_counter() - t_step
        state["images"] += len(samples) * world
        return value  # the total only: the loop logs the mean over ranks that `agree` returns

    def on_epoch_end(done: int, complete: bool) -> None:
        nonlocal last_val
        if not complete:
            return
        state["epoch"] = done
        if cfg.val and cfg.val_every and done % cfg.val_every == 0 and done < cfg.epochs:
            last_val = validate()
        save()

    budget = "" if cfg.max_minutes is None else f", at most {cfg.max_minutes:g} min in this run"
    _log(info, f"training {cfg.preset} on {len(dataset)} images with {world} process(es) ({cfg.batch_size} per "
               f"process, {cfg.batch_size * world} per step, {spe} steps/epoch, schedule of {total_steps} steps"
               f"{budget}) on {device}")
    train_mode(net, cfg.freeze_norm)
    result = loop.run(step_fn, start_epoch=epoch, start_step=step, on_epoch_end=on_epoch_end)
    state["epoch"], state["step"] = result.epoch, result.step
    sync_buffers(model)  # BatchNorm statistics of the last step are each rank's own: take rank 0's everywhere
    last_val = validate()
    save()
    sums = D.all_gather_objects(weights_checksum(model), what="train-detector: final weights")
    if any(not torch.allclose(sums[0], s, rtol=1e-6, atol=1e-6) for s in sums[1:]):
        raise RuntimeError(f"train-detector: the weights of the {world} ranks differ after {result.step} steps (DDP "
                           "lost synchronisation); the checkpoint of rank 0 was written but should not be trusted")
    D.barrier("train-detector: checkpoint written")
    _log(info, f"stopped ({result.stopped}) after {result.step} steps, {minutes():.1f} min; wrote {cfg.out}")
    seconds, images = state["seconds"], state["images"]
    return {"checkpoint": str(cfg.out), "steps": result.step, "epochs": result.epoch, "history": history,
            "val": last_val, "minutes": minutes(), "minutes_this_run": result.seconds / 60.0,
            "stopped": result.stopped, "losses": result.losses, "world_size": world,
            "global_batch_size": cfg.batch_size * world,
            "images_per_second": images / seconds if seconds > 0 else float("nan"), "model": model}

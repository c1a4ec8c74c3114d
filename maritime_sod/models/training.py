"""Detector training: time-bounded, resumable, deterministic (`TrainConfig` + `train(config)`).

* loop: `maritime_sod.trainer.TrainingLoop`, the one shared with the VAE and `maritime_sod.models.ddp.train_ddp`
  (stopping rules, the time budget of this invocation, resume mid-epoch, progress bar, loss lines on stderr,
  threads restored after training);
* data: COCO files (tiled training sets of `maritime_sod.data.tiled`) read with
  `maritime_sod.data.coco.CocoDetection`; augmentation of `maritime_sod.models.augment`;
* optimisation: AdamW, linear warm-up then cosine decay; AMP on CUDA; gradient clipping;
* validation: COCO AP of the model on the validation set (`maritime_sod.eval.evaluate_coco`);
* checkpoints (`maritime_sod.models.save_checkpoint`) hold model, optimizer, schedule, epoch, step and
  RNG states, so `resume=` continues where a run stopped (`max_minutes` stops cleanly, validates, saves).

Runs are deterministic for a fixed seed and no `max_minutes` (the time bound makes the schedule depend on
speed); on CPU torch kernels are deterministic. The synthetic training sets of the shipped weights
(`prepare_synthetic_data`) are made by `maritime_sod.data.synthetic.prepare` (re-exported here).
"""
from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Union

import numpy as np
import torch
from torch import Tensor, nn

from ..classes import NUM_CLASSES, TARGET_CLASS_IDS
from .augment import AugmentConfig, augment
from .checkpoint import load_checkpoint, save_checkpoint
from .factory import DEFAULT_PRESET, build_detector
from ..trainer import TrainingLoop, log_line, torch_threads
from ..validation import check_bool, check_int, check_number
from .sliced import model_device

__all__ = ["TrainConfig", "train", "evaluate_detector", "WarmupCosine", "predict_dataset", "init_weights",
           "check_train_config", "schedule_progress", "prepare_synthetic_data", "BatchPrefetcher", "epoch_order",
           "sample_seed", "freeze_batch_norm", "train_mode"]

PathLike = Union[str, Path]


@dataclass
class TrainConfig:
    """Settings of :func:`train`.

    Attributes:
        train: training COCO file (e.g. a tiled set); ``images``: its image folder (default: CocoDetection's).
        val: validation COCO file (``None``: no validation); ``val_images``: its image folder.
        out: checkpoint written at the end (and at every validation; ``<out>.last.pt`` is not used).
        preset, overrides: model of :func:`build_detector`.
        epochs: passes over the training set (upper bound when ``max_minutes`` is set).
        max_minutes: wall-clock budget of this invocation in minutes: a run resumed with `max_minutes=0.5`
            trains half a minute more, whatever the earlier runs took. Under a budget the learning-rate schedule
            anneals over it, from where it stood at the start of the invocation. Training stops cleanly after
            the step that spends it, then validates and saves.
        batch_size, lr, weight_decay, warmup_steps, min_lr_ratio, grad_clip: optimisation.
        augment: :class:`AugmentConfig` (``None``: no augmentation, full images).
        val_every: validate every this many epochs (and at the end).
        val_max_images: validate on at most this many images (``None``: all).
        device: ``"cpu"``, ``"cuda"``, ... (default: CUDA when available).
        amp: mixed precision (CUDA only).
        seed: seeds torch, numpy, random and the augmentation generator.
        resume: checkpoint to continue from (same config expected).
        init: checkpoint whose weights start this run (fine-tuning, a warm restart): only the model's weights
            are read; optimizer, schedule, epoch and step start fresh, so a finished run (learning rate
            annealed to its minimum) can be trained further on new data. Same preset expected; exclusive with
            ``resume``.
        progress: show a progress bar (``None``: when stderr is a TTY).
        log_every: a loss line on stderr every this many steps, terminal or not (0: one line per epoch only).
        max_steps: stop after this many optimisation steps in total (tests, smoke runs); unlike ``epochs`` it does
            not change the schedule, so a run stopped by it and resumed matches an uninterrupted one.
        meta: extra metadata stored in the checkpoint (e.g. the command line).
        threads: ``torch.set_num_threads`` for the run (``None``: torch's default), restored when training ends.
            On a CPU shared with other jobs, 1 thread can be several times faster than 2 (no OpenMP spinning).
        freeze_norm: the model's BatchNorm layers keep their running statistics (they normalise with them and do
            not update them; their scale and shift still train), as torchvision freezes the BatchNorm of its
            detection backbones. For fine-tuning with few images per step (e.g. whole 640 px tiles 2 at a time
            on a CPU), whose batch statistics would be noisy; GroupNorm layers (the FCOS head's) are unaffected.
        workers: processes that load and augment the training samples ahead of the steps (a GPU otherwise
            waits for JPEG decoding and augmentation on one core). 0 (default): in the training process, one
            random stream for the whole run (what every shipped round used). >= 1: each sample's augmentation is
            drawn from its own generator, seeded from (seed, epoch, batch, position) (`sample_seed`), so a run
            gives the same batches with any number of workers and after a resume, but not those of 0 workers.
    """

    train: PathLike = ""
    val: Optional[PathLike] = None
    out: PathLike = "detector.pt"
    images: Optional[PathLike] = None
    val_images: Optional[PathLike] = None
    preset: str = DEFAULT_PRESET
    overrides: Dict[str, Any] = field(default_factory=dict)
    epochs: int = 30
    max_minutes: Optional[float] = None
    batch_size: int = 8
    lr: float = 2e-3
    weight_decay: float = 0.05
    warmup_steps: int = 200
    min_lr_ratio: float = 0.02
    grad_clip: float = 10.0
    augment: Optional[AugmentConfig] = field(default_factory=AugmentConfig)
    val_every: int = 5
    val_max_images: Optional[int] = None
    device: Optional[str] = None
    amp: bool = True
    seed: int = 0
    resume: Optional[PathLike] = None
    init: Optional[PathLike] = None
    progress: Optional[bool] = None
    log_every: int = 50
    max_steps: Optional[int] = None
    meta: Dict[str, Any] = field(default_factory=dict)
    threads: Optional[int] = None
    workers: int = 0
    freeze_norm: bool = False

    def to_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


class WarmupCosine:
    """Learning-rate schedule on a progress fraction: linear warm-up over ``warmup_steps``, then cosine from
    ``base_lr`` to ``min_lr_ratio * base_lr`` as progress goes 0 -> 1.

    The constructor sets the lr of the first step (``factor(0, 0)``); ``step(progress)`` after each optimisation
    step sets the lr of the next; ``state_dict``/``load_state_dict`` for resuming.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, warmup_steps: int, min_lr_ratio: float) -> None:
        self.optimizer = optimizer
        self.base_lrs = [g["lr"] for g in optimizer.param_groups]
        self.warmup_steps = int(warmup_steps)
        self.min_lr_ratio = float(min_lr_ratio)
        self.steps = 0
        self.progress = 0.0
        f = self.factor(0, 0.0)  # the first optimisation step already runs warmed up, not at the peak lr
        for g, lr in zip(self.optimizer.param_groups, self.base_lrs):
            g["lr"] = lr * f

    def factor(self, steps: int, progress: float) -> float:
        warm = min(1.0, (steps + 1) / self.warmup_steps) if self.warmup_steps > 0 else 1.0
        p = min(max(progress, 0.0), 1.0)
        return warm * (self.min_lr_ratio + (1 - self.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * p)))

    def step(self, progress: float) -> float:
        self.steps += 1
        self.progress = float(progress)
        f = self.factor(self.steps, self.progress)
        for g, lr in zip(self.optimizer.param_groups, self.base_lrs):
            g["lr"] = lr * f
        return f

    def state_dict(self) -> Dict[str, Any]:
        return {"base_lrs": self.base_lrs, "warmup_steps": self.warmup_steps, "min_lr_ratio": self.min_lr_ratio,
                "steps": self.steps, "progress": self.progress}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        self.base_lrs = list(state["base_lrs"])
        self.warmup_steps = int(state["warmup_steps"])
        self.min_lr_ratio = float(state["min_lr_ratio"])
        self.steps = int(state["steps"])
        self.progress = float(state["progress"])


def freeze_batch_norm(model: nn.Module) -> int:
    """Put every BatchNorm layer of `model` in eval mode (normalise with, and keep, its running statistics).

    `nn.Module.train()` undoes this, so call it after each `train()` (`train_mode` does both). The layers'
    affine parameters keep their ``requires_grad``. Returns the number of layers frozen (0 for a model without
    BatchNorm).
    """
    layers = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    for m in layers:
        m.eval()
    return len(layers)


def train_mode(model: nn.Module, freeze_norm: bool = False) -> nn.Module:
    """`model.train()`, then `freeze_batch_norm(model)` when `freeze_norm` (`TrainConfig.freeze_norm`)."""
    model.train()
    if freeze_norm:
        freeze_batch_norm(model)
    return model


def _seed_everything(seed: int) -> torch.Generator:
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)
    g = torch.Generator()
    g.manual_seed(seed)
    return g


def rng_state(g: torch.Generator) -> Dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
             "augment": g.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Dict[str, Any], g: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    g.set_state(state["augment"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


@torch.inference_mode()
def predict_dataset(detector: Callable[[List[Tensor]], List[Dict[str, Tensor]]], dataset: Any,
                    batch_size: int = 4, max_images: Optional[int] = None, progress: Optional[bool] = None,
                    desc: str = "predict", with_meta: bool = False) -> List[Dict[str, Any]]:
    """Run ``detector`` over a :class:`CocoDetection` dataset.

    Args:
        detector: a torchvision-style model in eval mode, a :class:`SlicedDetector`, or an
            :class:`AltitudeAwareDetector` (then ``with_meta=True`` passes ``metas=``).
        dataset: yields ``(image, target, meta)``.

    Returns:
        One dict per image: ``image_id``, ``boxes``, ``scores``, ``labels`` (CPU tensors), for
        :func:`maritime_sod.data.coco.predictions_to_coco_results`.
    """
    from ..progress import progress as bar

    n = len(dataset) if max_images is None else min(len(dataset), max_images)
    module = detector if isinstance(detector, nn.Module) else None
    device = model_device(module) if module is not None else torch.device("cpu")
    out: List[Dict[str, Any]] = []
    starts = range(0, n, batch_size)
    for s in bar(starts, total=len(starts), desc=desc, force=bool(progress)) if progress is not False else starts:
        items = [dataset[i] for i in range(s, min(n, s + batch_size))]
        images = [it[0].to(device) for it in items]
        if with_meta:
            preds = detector(images, metas=[it[2] for it in items])
        else:
            preds = detector(images)
        for (_, target, _), p in zip(items, preds):
            out.append({"image_id": int(target["image_id"]), "boxes": p["boxes"].detach().cpu(),
                        "scores": p["scores"].detach().cpu(), "labels": p["labels"].detach().cpu()})
    return out


def evaluate_detector(detector: Any, ann_file: PathLike, image_dir: Optional[PathLike] = None,
                      batch_size: int = 4, max_images: Optional[int] = None, protocol: str = "coco",
                      progress: Optional[bool] = None, with_meta: bool = False,
                      results_path: Optional[PathLike] = None) -> Dict[str, Any]:
    """COCO metrics of ``detector`` on a COCO dataset (:func:`maritime_sod.eval.evaluate_coco`).

    Args:
        detector: see :func:`predict_dataset`.
        ann_file, image_dir: the dataset (as :class:`maritime_sod.data.coco.CocoDetection`).
        max_images: evaluate on the first ``max_images`` images only (the ground truth is restricted too).
        protocol: ``"coco"`` or ``"seadronessee"``.
        results_path: also write the COCO results JSON there.

    Returns:
        The dict of ``evaluate_coco`` (AP, AP50, ..., per_class) plus ``num_images`` and ``num_detections``.
    """
    from ..data.coco import CocoDetection, load_coco, predictions_to_coco_results, write_coco_results
    from ..eval import evaluate_coco

    dataset = CocoDetection(ann_file, image_dir=image_dir)
    preds = predict_dataset(detector, dataset, batch_size=batch_size, max_images=max_images, progress=progress,
                            desc="evaluate", with_meta=with_meta)
    if results_path is not None:
        write_coco_results(results_path, preds)
    results = predictions_to_coco_results(preds)
    gt: Any = ann_file
    if max_images is not None and max_images < len(dataset):
        gt = load_coco(ann_file)
        ids = {p["image_id"] for p in preds}
        gt = {**gt, "images": [im for im in gt["images"] if im["id"] in ids],
              "annotations": [a for a in gt["annotations"] if a["image_id"] in ids]}
    metrics: Dict[str, Any] = evaluate_coco(gt, results, protocol=protocol)  # no detections: all metrics 0
    metrics["num_images"] = len(preds)
    metrics["num_detections"] = len(results)
    return metrics


def load_sample(dataset: Any, index: int, aug: Optional[AugmentConfig], g: torch.Generator):
    image, target, _ = dataset[index]
    boxes, labels = target["boxes"].float(), target["labels"].long()
    keep = torch.isin(labels, torch.tensor(TARGET_CLASS_IDS))
    boxes, labels = boxes[keep], labels[keep]
    if aug is not None:
        image, boxes, labels = augment(image, boxes, labels, aug, g)
    return image, {"boxes": boxes, "labels": labels}


def _log(msg: str) -> None:
    log_line(msg)


def epoch_order(num_samples: int, seed: int, epoch: int) -> Tensor:
    """The sample order of an epoch (LongTensor[num_samples]): a permutation that depends on (seed, epoch) only,
    so a mid-epoch resume sees the same order."""
    return torch.randperm(num_samples, generator=torch.Generator().manual_seed(seed * 100003 + epoch))


def sample_seed(seed: int, epoch: int, batch: int, position: int) -> int:
    """Seed of the augmentation of one sample with `TrainConfig.workers` >= 1: a function of the run's seed, the
    epoch, the batch within it and the sample's position in the batch (a 63-bit integer)."""
    h = 1469598103934665603  # FNV-1a over the four numbers
    for v in (seed, epoch, batch, position):
        h = ((h ^ (int(v) & 0xFFFFFFFFFFFFFFFF)) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h >> 1


class _BatchSource(torch.utils.data.Dataset):
    """Item (epoch, batch) -> that batch's samples, each augmented with its `sample_seed` (worker processes)."""

    def __init__(self, dataset: Any, aug: Optional[AugmentConfig], seed: int, batch_size: int) -> None:
        self.dataset, self.aug, self.seed, self.batch_size = dataset, aug, seed, batch_size
        self._order: Optional[tuple] = None  # (epoch, order) of the last epoch seen, per worker

    def __getitem__(self, key):
        epoch, batch = key
        if self._order is None or self._order[0] != epoch:
            self._order = (epoch, epoch_order(len(self.dataset), self.seed, epoch))
        idx = self._order[1][batch * self.batch_size:(batch + 1) * self.batch_size]
        return [load_sample(self.dataset, int(i), self.aug,
                            torch.Generator().manual_seed(sample_seed(self.seed, epoch, batch, j)))
                for j, i in enumerate(idx.tolist())]


class _Batches(torch.utils.data.Sampler):
    """(epoch, batch) keys from `start` on, epoch by epoch, up to `epochs`."""

    def __init__(self, start: tuple, epochs: int, steps_per_epoch: int) -> None:
        self.start, self.epochs, self.steps_per_epoch = start, epochs, steps_per_epoch

    def __iter__(self):
        epoch, batch = self.start
        while epoch < self.epochs:
            yield epoch, batch
            batch += 1
            if batch == self.steps_per_epoch:
                epoch, batch = epoch + 1, 0

    def __len__(self) -> int:
        return max(0, (self.epochs - self.start[0]) * self.steps_per_epoch - self.start[1])


def _as_is(batch: Any) -> Any:
    return batch


class BatchPrefetcher:
    """The training samples of `TrainConfig.workers` >= 1: `batch(epoch, b)` returns that batch's samples, loaded
    ahead by `workers` processes (a torch DataLoader over the keys that follow). Asked for another key than the
    next one (only after a resume or in tests), it starts over from there. `close()` ends the workers."""

    def __init__(self, dataset: Any, aug: Optional[AugmentConfig], seed: int, batch_size: int, epochs: int,
                 steps_per_epoch: int, workers: int, pin_memory: bool = False) -> None:
        self.source = _BatchSource(dataset, aug, seed, batch_size)
        self.epochs, self.steps_per_epoch = epochs, steps_per_epoch
        self.workers = check_int("workers", workers, 1)
        self.pin_memory = pin_memory
        self._it = None
        self._next: Optional[tuple] = None

    def batch(self, epoch: int, b: int) -> List[Any]:
        if self._it is None or self._next != (epoch, b):
            self.close()
            loader = torch.utils.data.DataLoader(
                self.source, sampler=_Batches((epoch, b), self.epochs, self.steps_per_epoch), batch_size=None,
                collate_fn=_as_is, num_workers=self.workers, prefetch_factor=4, pin_memory=self.pin_memory)
            self._it = iter(loader)
        out = next(self._it)
        b += 1
        self._next = (epoch + 1, 0) if b == self.steps_per_epoch else (epoch, b)
        return out

    def close(self) -> None:
        self._it = None  # the DataLoader iterator's finaliser ends its workers


def train(config: TrainConfig) -> Dict[str, Any]:
    """Train a detector as configured; returns a summary (``checkpoint``, ``steps``, ``epochs``, ``history``,
    ``val`` metrics of the last validation, ``minutes``, ``stopped``).

    Under torchrun (`WORLD_SIZE` > 1) every rank trains with DistributedDataParallel instead
    (`maritime_sod.models.ddp.train_ddp`: `batch_size` per rank, rank 0 validates and saves).

    Raises:
        ValueError: bad settings (messages name the field).
        FileNotFoundError: a missing annotation or image file.
    """
    from ..distributed import world_size

    if world_size() > 1:  # issue 16: one rank of a torchrun job
        from .ddp import train_ddp

        return train_ddp(config)
    cfg = check_train_config(config)
    with torch_threads(cfg.threads):  # restored after training
        return _train(cfg)


def schedule_progress(step: int, total_steps: int, progress_at_start: float = 0.0,
                      time_fraction: Optional[float] = None) -> float:
    """Where the learning-rate schedule stands after `step` of `total_steps` (0 -> 1): the step fraction, or under
    a time budget (`time_fraction` of it spent, in [0, 1]) the budget's share of what was left at the start of the
    invocation (`progress_at_start`), whichever is further."""
    p = step / max(total_steps, 1)
    if time_fraction is not None:
        p = max(p, progress_at_start + (1.0 - progress_at_start) * time_fraction)
    return p


def check_train_config(cfg: TrainConfig) -> TrainConfig:
    """The checks `train` and `maritime_sod.models.ddp.train_ddp` share; returns `cfg`.

    Raises:
        ValueError: an empty `train`, `epochs` / `batch_size` < 1, `max_minutes` <= 0, `threads` < 1, or both
            `init` and `resume` (messages name the field).
    """
    if not cfg.train:
        raise ValueError("train: expected a COCO annotation file, got an empty path")
    check_int("epochs", cfg.epochs, 1)
    check_int("batch_size", cfg.batch_size, 1)
    check_number("max_minutes", cfg.max_minutes, 0.0, low_open=True, allow_none=True,
                 what="a positive number or None")
    check_int("threads", cfg.threads, 1, allow_none=True, what="None or an int >= 1")
    check_int("workers", cfg.workers, 0, what="an int >= 0")
    check_bool("freeze_norm", cfg.freeze_norm)
    if cfg.init and cfg.resume:
        raise ValueError(f"train: expected init or resume, got both (init={str(cfg.init)!r}, "
                         f"resume={str(cfg.resume)!r})")
    return cfg


def _train(cfg: TrainConfig) -> Dict[str, Any]:
    """`train` after the checks, inside its thread setting: setup, `maritime_sod.trainer.TrainingLoop`, save."""
    from ..data.coco import CocoDetection

    device = torch.device(cfg.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    g = _seed_everything(cfg.seed)
    dataset = CocoDetection(cfg.train, image_dir=cfg.images)
    if len(dataset) == 0:
        raise ValueError(f"train: expected a COCO file with images, got none in {cfg.train}")

    model = build_detector(cfg.preset, num_classes=NUM_CLASSES, **cfg.overrides).to(device)
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                                   {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr)
    schedule = WarmupCosine(optimizer, cfg.warmup_steps, cfg.min_lr_ratio)
    use_amp = bool(cfg.amp and device.type == "cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)

    steps_per_epoch = math.ceil(len(dataset) / cfg.batch_size)
    total_steps = cfg.epochs * steps_per_epoch  # the schedule's length; max_steps / max_minutes only stop early
    epoch, step, elapsed_before, history = 0, 0, 0.0, []
    if cfg.init:
        init_weights(model, cfg.init, cfg.preset, device)
        _log(f"weights initialised from {cfg.init} (fresh optimizer and schedule)")
    if cfg.resume:
        resumed, ck = load_checkpoint(cfg.resume, device=device)
        model.load_state_dict(resumed.state_dict())
        if "optimizer" in ck:
            optimizer.load_state_dict(ck["optimizer"])
            schedule.load_state_dict(ck["scheduler"])
            scaler.load_state_dict(ck.get("scaler", {})) if use_amp and ck.get("scaler") else None
            epoch, step = int(ck["epoch"]), int(ck["step"])
            elapsed_before = float(ck.get("elapsed_s", 0.0))
            history = list(ck.get("history", []))
            set_rng_state(ck["rng"], g)
        _log(f"resumed from {cfg.resume} at epoch {epoch}, step {step}")

    loop = TrainingLoop(cfg.epochs, steps_per_epoch, max_steps=cfg.max_steps, max_minutes=cfg.max_minutes,
                        progress=cfg.progress, log_every=cfg.log_every)
    # Under a time budget the schedule anneals over the budget of this invocation, from where it stood.
    progress_at_start = float(schedule.progress)
    last_val: Dict[str, Any] = {}
    state = {"epoch": epoch, "step": step}

    def minutes() -> float:
        return (elapsed_before + loop.elapsed()) / 60.0

    def progress_fraction() -> float:
        return schedule_progress(state["step"], total_steps, progress_at_start,
                                 loop.time_fraction() if cfg.max_minutes is not None else None)

    def save(path: PathLike) -> None:
        meta = {
            "train_config": cfg.to_dict(), "epoch": state["epoch"], "step": state["step"], "minutes": minutes(),
            "device": str(device), "torch": torch.__version__, "val": metrics_summary(last_val), **cfg.meta,
        }
        save_checkpoint(path, model, meta=meta, optimizer=optimizer.state_dict(), scheduler=schedule.state_dict(),
                        scaler=scaler.state_dict() if use_amp else None, epoch=state["epoch"], step=state["step"],
                        elapsed_s=elapsed_before + loop.elapsed(), history=history, rng=rng_state(g))

    def validate() -> Dict[str, Any]:
        if not cfg.val:
            return {}
        model.eval()
        m = evaluate_detector(model, cfg.val, image_dir=cfg.val_images, batch_size=4,
                              max_images=cfg.val_max_images, progress=False)
        train_mode(model, cfg.freeze_norm)
        history.append({"epoch": state["epoch"], "step": state["step"], "minutes": round(minutes(), 2),
                        **metrics_summary(m)})
        _log(f"val epoch {state['epoch']} step {state['step']}: AP {m['AP']:.4f} AP50 {m['AP50']:.4f} "
             f"AP50_small {m.get('AP50_small', float('nan')):.4f}")
        return m

    orders: Dict[int, Tensor] = {}
    prefetch = None if cfg.workers == 0 else BatchPrefetcher(
        dataset, cfg.augment, cfg.seed, cfg.batch_size, cfg.epochs, steps_per_epoch, cfg.workers,
        pin_memory=device.type == "cuda")

    def step_fn(ep: int, b: int) -> Dict[str, float]:
        if prefetch is not None:
            samples = prefetch.batch(ep, b)
        else:
            if ep not in orders:
                orders.clear()
                orders[ep] = epoch_order(len(dataset), cfg.seed, ep)
            idx = orders[ep][b * cfg.batch_size:(b + 1) * cfg.batch_size]
            samples = [load_sample(dataset, int(i), cfg.augment, g) for i in idx]
        images = [s[0].to(device, non_blocking=True) for s in samples]
        targets = [{k: v.to(device) for k, v in s[1].items()} for s in samples]
        with torch.autocast(device.type, enabled=use_amp):
            losses = model(images, targets)
            loss = sum(losses.values())
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        state["step"] += 1
        schedule.step(progress_fraction())
        return {k: float(v.detach()) for k, v in losses.items()}

    def on_epoch_end(done: int, complete: bool) -> None:
        nonlocal last_val
        if not complete:
            return
        state["epoch"] = done
        if cfg.val and cfg.val_every and done % cfg.val_every == 0 and done < cfg.epochs:
            last_val = validate()
        save(cfg.out)

    budget = "" if cfg.max_minutes is None else f", at most {cfg.max_minutes:g} min in this run"
    _log(f"training {cfg.preset} on {len(dataset)} images ({steps_per_epoch} steps/epoch, schedule of {total_steps} "
         f"steps{budget}) on {device}")
    if cfg.freeze_norm:
        _log(f"BatchNorm frozen: {freeze_batch_norm(model)} layers keep their running statistics")
    train_mode(model, cfg.freeze_norm)
    try:
        result = loop.run(step_fn, start_epoch=epoch, start_step=step, on_epoch_end=on_epoch_end)
    finally:
        if prefetch is not None:
            prefetch.close()
    state["epoch"], state["step"] = result.epoch, result.step
    last_val = validate()
    save(cfg.out)
    _log(f"stopped ({result.stopped}) after {result.step} steps, {minutes():.1f} min; wrote {cfg.out}")
    return {"checkpoint": str(cfg.out), "steps": result.step, "epochs": result.epoch, "history": history,
            "val": last_val, "minutes": minutes(), "minutes_this_run": result.seconds / 60.0,
            "stopped": result.stopped, "losses": result.losses}


def init_weights(model: nn.Module, path: PathLike, preset: str, device: Optional[torch.device] = None) -> None:
    """Copy the weights of the detector checkpoint `path` into `model` (`TrainConfig.init`: fine-tuning).

    Raises:
        ValueError: `path` holds another preset than `preset` (or is no detector checkpoint).
    """
    start, ck = load_checkpoint(path, device=device)
    found = ck["model"].get("preset")
    if found != preset:
        raise ValueError(f"train: init={str(path)!r} holds a {found!r} model, expected preset {preset!r}")
    model.load_state_dict(start.state_dict())


def metrics_summary(metrics: Dict[str, Any]) -> Dict[str, Any]:
    """JSON-friendly copy of a metrics dict (floats rounded)."""
    def conv(v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, (float, np.floating)):
            return round(float(v), 5)
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v
    return conv(metrics)


def __getattr__(name: str) -> Any:
    """`prepare_synthetic_data` moved to `maritime_sod.data.synthetic.prepare` (imported on first use here, so
    that importing the trainer does not import the renderer)."""
    if name == "prepare_synthetic_data":
        from ..data.synthetic.prepare import prepare_synthetic_data

        return prepare_synthetic_data
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

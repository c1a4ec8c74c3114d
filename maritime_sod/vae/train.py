"""Training, calibration, checkpoints and loading of the VAE.

:func:`train_vae` fits a :class:`ConvVAE` on inlier (background) patches (:class:`PatchDataset`), holds out a share
of the *images* for validation, writes a checkpoint after every epoch and, at the end, calibrates the scores on the
held-out background patches (see :func:`calibrate`). Training is bounded by ``epochs`` and ``max_minutes``.

Checkpoint (``torch.save`` dict): ``format`` ("maritime_sod.vae"), ``version`` (1), ``preset``, ``config``
(:class:`VAEConfig` as a dict), ``input_size``, ``state_dict`` (float32), ``calibration`` (dict, below) and
``training`` (metadata: data, patches, epochs, steps, minutes, lr, batch size, losses, seed, versions).

Calibration (all from held-out *background* patches, so all-background images can be recognised; every score is
the per-pixel ``error`` of :func:`feature_score` named in ``calibration["error"]``, with ``error_kwargs``, which
:class:`RoiProposer` then uses by default):

* ``pixel_quantiles``: percentiles {50, 90, 99, 99.9} of the per-pixel feature score;
* ``patch_max_quantiles``: percentiles {50, 90, 99, 99.5, 99.9, 100} of the per-patch maximum of the
  post-processed heat map (max pooling ``pool`` then ``smoothing``, the :class:`RoiProposer` defaults);
* ``block_quantiles``: percentiles {50, 80, 90, 95, 97.5, 98, 99, 99.5, 99.9} of all post-processed block values
  (threshold "background" of :class:`RoiProposer`: an absolute threshold that flags ``100 - q`` % of a clean sea);
* ``min_score``: ``block_quantiles[min_score_quantile]`` (default q = 90) -- the default absolute floor of
  :class:`RoiProposer`'s threshold. The held-out background mixes all sea conditions, so this value sits in the
  tail of rough, glittering seas: a calm or clean sea has no block above it and gives no ROIs, whatever its
  histogram threshold says. (A floor high enough to silence whitecaps and glitter too, e.g.
  ``patch_max_quantiles["99.5"]``, lies above most objects' peaks and costs most of the recall on the synthetic
  benchmark; see maritime_sod/weights/VAE_README.md.)
* ``mixed_threshold`` (when ``mixed_data`` is given): :func:`infer_threshold` of pixel feature scores on a mixed
  set of held-out background and object patches at ``inlier:outlier = mixed_ratio`` and ``threshold_perc``.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from ..trainer import TrainingLoop, log_line, torch_threads
from ..validation import check_choice, check_int, check_number
from .data import PatchDataset, build_mixed_set
from .model import ConvVAE, get_vae_preset, vae_loss
from .roi import max_pool_heatmap, smooth_heatmap
from .scores import PIXEL_ERRORS, feature_score, infer_threshold, percentile

__all__ = ["TrainConfig", "train_vae", "calibrate", "recalibrate", "save_checkpoint", "load_vae", "DEFAULT_WEIGHTS",
           "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "maritime_sod.vae"
DEFAULT_WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "vae_compact.pt"
PIXEL_QUANTILES = (50.0, 90.0, 99.0, 99.9)
PATCH_MAX_QUANTILES = (50.0, 90.0, 99.0, 99.5, 99.9, 100.0)
BLOCK_QUANTILES = (50.0, 80.0, 90.0, 95.0, 97.5, 98.0, 99.0, 99.5, 99.9)


@dataclass
class TrainConfig:
    """Settings of :func:`train_vae`.

    Args:
        data: COCO annotation file(s) whose inlier patches are the training set (e.g. the synthetic
            "background" recipe, plus object images whose box-free patches are used).
        out: checkpoint path (written after every epoch and at the end).
        image_dir: images folder (default per :class:`~maritime_sod.data.coco.CocoDetection`).
        preset: :data:`VAE_PRESETS` name; ``overrides``: :class:`VAEConfig` fields to change.
        epochs, max_minutes: stop after this many epochs or minutes of training, whichever comes first.
        batch_size, lr: Adam on mini-batches. The thesis used lr 1e-4 with batch 64 for 50-100 epochs on a GPU;
            our default 1e-3 reaches a comparable loss in the few epochs a CPU allows (the compact net is small
            and stable at that rate).
        beta, likelihood_scale: loss weights (:func:`vae_loss`).
        val_fraction: share of images held out for validation and calibration (at least one image).
        max_patches: cap on training patches (seeded subset).
        flip: random horizontal/vertical flips (the sea has no preferred orientation).
        threads: ``torch.set_num_threads`` for the run (None: leave as is), restored when training ends.
        mixed_data: optional COCO file(s) with objects for the mixed-set percentile threshold.
        mixed_ratio, threshold_perc: the mixed set's inlier:outlier ratio and percentile (thesis: 200:75, 90).
        pool, smoothing, min_score_quantile: post-processing and quantile behind ``calibration["min_score"]``.
        error, error_kwargs: per-pixel error the calibration is made for (`maritime_sod.vae.scores.PIXEL_ERRORS`:
            "mse" or "glitter"), recorded in the checkpoint and used by `RoiProposer` by default.
        margin, scaling: patching (see :func:`~maritime_sod.vae.data.image_patches`).
        seed: everything random.
        progress: progress bars on stderr (None: when stderr is a terminal; True: always).
        log_every: a loss line on stderr every this many steps (0, the default: one line per epoch).
        num_threads, show_progress: deprecated aliases of `threads` and `progress` (a DeprecationWarning; the
            new name wins when both are given).

    The loop is `maritime_sod.trainer.TrainingLoop`, shared with the detector: `max_minutes` is the budget of
    this call, checked after every step; an epoch cut short by it is still validated and saved.
    """

    data: Union[str, Sequence[str]]
    out: str
    image_dir: Optional[str] = None
    preset: str = "compact"
    overrides: Dict[str, object] = field(default_factory=dict)
    epochs: int = 20
    max_minutes: Optional[float] = None
    batch_size: int = 64
    lr: float = 1e-3
    beta: float = 1.0
    likelihood_scale: float = 0.05
    val_fraction: float = 0.1
    max_patches: Optional[int] = None
    flip: bool = True
    threads: Optional[int] = None
    mixed_data: Optional[Union[str, Sequence[str]]] = None
    mixed_ratio: Tuple[int, int] = (200, 75)
    threshold_perc: float = 90.0
    pool: int = 4
    smoothing: Optional[str] = None
    min_score_quantile: float = 90.0
    error: str = "mse"
    error_kwargs: Dict[str, float] = field(default_factory=dict)
    margin: float = 4.0
    scaling: Union[str, int, None] = "thesis"
    seed: int = 0
    progress: Optional[bool] = None
    log_every: int = 0
    num_threads: Optional[int] = None  # deprecated: threads
    show_progress: Optional[bool] = None  # deprecated: progress

    def __post_init__(self) -> None:
        import warnings

        for old, new in (("num_threads", "threads"), ("show_progress", "progress")):
            if getattr(self, old) is not None:
                warnings.warn(f"TrainConfig.{old} is deprecated, use {new}", DeprecationWarning, stacklevel=3)
                if getattr(self, new) is None:
                    setattr(self, new, getattr(self, old))
        check_int("threads", self.threads, 1, allow_none=True, what="None or an int >= 1")
        check_int("log_every", self.log_every, 0)
        check_int("epochs", self.epochs, 1)
        check_number("max_minutes", self.max_minutes, 0.0, low_open=True, allow_none=True,
                     what="a float > 0 or None")
        check_int("batch_size", self.batch_size, 1)
        check_number("lr", self.lr, 0.0, low_open=True, what="a float > 0")
        check_number("val_fraction", self.val_fraction, 0.0, 1.0, high_open=True, what="a float in [0, 1)")
        check_choice("min_score_quantile", self.min_score_quantile, BLOCK_QUANTILES)
        PIXEL_ERRORS.check(self.error)
        get_vae_preset(self.preset)


def _as_list(x) -> List[str]:
    if x is None:
        return []
    return [str(v) for v in x] if isinstance(x, (list, tuple)) else [str(x)]


@torch.no_grad()
def calibrate(model: ConvVAE, background: Tensor, outliers: Optional[Tensor] = None, samples: int = 4,
              pool: int = 4, smoothing: Optional[str] = None, min_score_quantile: float = 90.0,
              mixed_ratio: Tuple[int, int] = (200, 75), threshold_perc: float = 90.0, batch_size: int = 256,
              seed: int = 0, error: str = "mse", error_kwargs: Optional[Dict[str, float]] = None
              ) -> Dict[str, object]:
    """Score statistics on held-out patches (see the module doc).

    Args:
        background (uint8 or float Tensor[N, C, S, S]): held-out inlier patches (N >= 1).
        outliers (Tensor[M, C, S, S] or None): object patches for ``mixed_threshold``.
        error, error_kwargs: per-pixel error of :func:`feature_score` ("mse" or "glitter"), stored in the result.
    """
    PIXEL_ERRORS.check(error)
    error_kwargs = {k: float(v) for k, v in dict(error_kwargs or {}).items()}
    if background.shape[0] == 0:
        raise ValueError("background: expected at least one held-out background patch, got none")
    to_f = (lambda t: t.float() / 255.0) if background.dtype == torch.uint8 else (lambda t: t.float())
    fs = feature_score(model, to_f(background), samples=samples, batch_size=batch_size, error=error,
                       error_kwargs=error_kwargs)
    post = smooth_heatmap(max_pool_heatmap(fs, pool, expand=False), smoothing)
    pmax = post.flatten(1).amax(1)
    cal: Dict[str, object] = {
        "samples": samples,
        "pool": pool,
        "smoothing": smoothing,
        "error": error,
        "error_kwargs": error_kwargs,
        "num_patches": int(background.shape[0]),
        "pixel_quantiles": {str(q): float(percentile(fs, q)) for q in PIXEL_QUANTILES},
        "patch_max_quantiles": {str(q): float(percentile(pmax, q)) for q in PATCH_MAX_QUANTILES},
        "block_quantiles": {str(q): float(percentile(post, q)) for q in BLOCK_QUANTILES},
        "min_score_quantile": min_score_quantile,
    }
    if str(float(min_score_quantile)) not in cal["block_quantiles"]:
        raise ValueError(f"min_score_quantile: expected one of {BLOCK_QUANTILES}, got {min_score_quantile}")
    cal["min_score"] = cal["block_quantiles"][str(float(min_score_quantile))]
    if outliers is not None and outliers.shape[0] > 0:
        items, _ = build_mixed_set(background, outliers, ratio=mixed_ratio, seed=seed)
        mfs = feature_score(model, to_f(items), samples=samples, batch_size=batch_size, error=error,
                            error_kwargs=error_kwargs)
        cal["mixed_threshold"] = float(infer_threshold(mfs, threshold_perc))
        cal["mixed_ratio"] = list(mixed_ratio)
        cal["threshold_perc"] = threshold_perc
        cal["mixed_size"] = int(items.shape[0])
    return cal


def save_checkpoint(path: Union[str, Path], model: ConvVAE, calibration: Optional[dict] = None,
                    training: Optional[dict] = None) -> Path:
    """Write ``model`` (+ calibration and training metadata) in the checkpoint format of the module doc."""
    from ..checkpoint_io import write_checkpoint

    path = Path(path)
    state = {k: v.detach().to("cpu", torch.float32).clone() for k, v in model.state_dict().items()}
    blob = {
        "format": CHECKPOINT_FORMAT,
        "version": 1,
        "preset": model.preset,
        "config": model.config.to_dict(),
        "input_size": model.input_size,
        "state_dict": state,
        "calibration": dict(calibration or {}),
        "training": dict(training or {}),
    }
    write_checkpoint(path, blob)  # plain values only (loads with weights_only=True), atomic
    return path


def load_vae(path: Union[str, Path, None] = None, preset: Optional[str] = None, input_size: Optional[int] = None,
             map_location: Union[str, torch.device] = "cpu") -> ConvVAE:
    """Load a VAE checkpoint (default: the shipped ``maritime_sod/weights/vae_compact.pt``).

    Args:
        path: checkpoint file written by :func:`train_vae` / :func:`save_checkpoint`.
        preset, input_size: if given, the checkpoint must match them (else a ``ValueError`` naming the file).
        map_location: device for the weights.

    Returns:
        The :class:`ConvVAE` in eval mode, with attributes ``calibration`` (dict) and ``checkpoint`` (the path and
        training metadata).
    """
    from ..checkpoint_io import read_checkpoint

    path = DEFAULT_WEIGHTS if path is None else Path(path)
    if not path.exists():
        raise FileNotFoundError(f"VAE checkpoint {path}: no such file" + (
            " (the shipped weights are missing: train them with `maritime-sod train-vae`, see "
            "maritime_sod/weights/VAE_README.md)" if path == DEFAULT_WEIGHTS else ""))
    # weights_only=True: a file holding Python objects is refused unread; wrong kinds get one line naming the file
    blob = read_checkpoint(path, CHECKPOINT_FORMAT, f"VAE checkpoint {path}", map_location="cpu")
    if "state_dict" not in blob or "config" not in blob:
        raise ValueError(f"VAE checkpoint {path}: expected 'config' and 'state_dict' entries, got keys "
                         f"{sorted(map(str, blob))}")
    ck_preset, ck_size = blob.get("preset"), int(blob.get("input_size", -1))
    if preset is not None and ck_preset != preset:
        raise ValueError(f"VAE checkpoint {path}: expected preset {preset!r}, got {ck_preset!r}")
    if input_size is not None and ck_size != int(input_size):
        raise ValueError(f"VAE checkpoint {path}: expected input size {input_size}, got {ck_size}")
    from .model import VAEConfig

    cfg = VAEConfig.from_dict(blob["config"])
    base = get_vae_preset(ck_preset).to_dict()
    overrides = {k: v for k, v in cfg.__dict__.items() if (list(v) if isinstance(v, tuple) else v) != base[k]}
    model = ConvVAE(ck_preset, **overrides)
    try:
        model.load_state_dict(blob["state_dict"])
    except RuntimeError as exc:
        raise ValueError(f"VAE checkpoint {path}: weights do not fit preset {ck_preset!r} ({exc})") from exc
    model.to(map_location).eval()
    model.calibration = dict(blob.get("calibration") or {})
    model.checkpoint = {"path": str(path), "training": dict(blob.get("training") or {})}
    return model


def recalibrate(path: Union[str, Path], out: Optional[Union[str, Path]] = None,
                mixed_data: Optional[Union[str, Sequence[str]]] = None, **overrides) -> Dict[str, object]:
    """Recompute the calibration of a checkpoint written by :func:`train_vae` and save it (to ``out`` or in place).

    The held-out background patches are rebuilt from the training data and split stored in the checkpoint's
    metadata; ``mixed_data`` (object images) adds ``mixed_threshold``; ``overrides`` change calibration settings
    (``pool``, ``smoothing``, ``min_score_quantile``, ``mixed_ratio``, ``threshold_perc``, ``error``,
    ``error_kwargs``).
    """
    model = load_vae(path)
    training = dict(model.checkpoint["training"])
    tc = dict(training.get("config") or {})
    if not tc:
        raise ValueError(f"VAE checkpoint {path}: expected training metadata (written by train_vae), got none")
    keys = ("pool", "smoothing", "min_score_quantile", "mixed_ratio", "threshold_perc", "error", "error_kwargs")
    unknown = set(overrides) - set(keys)
    if unknown:
        raise ValueError(f"overrides: expected some of {keys}, got {sorted(unknown)}")
    settings = {k: overrides.get(k, tc.get(k)) for k in keys}
    settings["mixed_ratio"] = tuple(settings["mixed_ratio"])
    settings["error"] = settings["error"] or "mse"  # checkpoints from before the option
    settings["error_kwargs"] = dict(settings["error_kwargs"] or {})
    scaling = tc.get("scaling", "thesis")
    scaling = int(scaling) if isinstance(scaling, str) and scaling.isdigit() else (None if scaling in (None, "None") else scaling)
    ds = PatchDataset(_as_list(tc["data"]), tc.get("image_dir"), kind="inlier", patch_size=model.input_size,
                      scaling=scaling, margin=float(tc.get("margin", 4.0)))
    _, val_idx = _split_by_image(ds, float(tc.get("val_fraction", 0.1)), int(tc.get("seed", 0)))
    outliers = None
    if mixed_data:
        outliers = PatchDataset(_as_list(mixed_data), tc.get("image_dir"), kind="outlier",
                                patch_size=model.input_size, scaling=scaling, margin=0.0).patches
    cal = calibrate(model, ds.patches[val_idx], outliers, seed=int(tc.get("seed", 0)), **settings)
    if mixed_data:
        training["mixed_data"] = _as_list(mixed_data)
    save_checkpoint(path if out is None else out, model, cal, training)
    return cal


def _split_by_image(ds: PatchDataset, val_fraction: float, seed: int) -> Tuple[Tensor, Tensor]:
    n_img = ds.num_images
    if n_img <= 1 or val_fraction == 0:
        idx = torch.arange(len(ds))
        return idx, idx[:0]
    n_val = min(n_img - 1, max(1, int(round(n_img * val_fraction))))
    g = torch.Generator().manual_seed(seed + 1)
    val_imgs = torch.randperm(n_img, generator=g)[:n_val]
    is_val = torch.isin(ds.image_ids, val_imgs)
    return torch.nonzero(~is_val).reshape(-1), torch.nonzero(is_val).reshape(-1)


def train_vae(config: TrainConfig) -> Dict[str, object]:
    """Train, calibrate and save a VAE (see the module doc). Returns the training metadata (also in the file).

    `torch.set_num_threads` is set to `config.threads` for the call and restored after it."""
    with torch_threads(config.threads):
        return _train_vae(config)


def _train_vae(config: TrainConfig) -> Dict[str, object]:
    torch.manual_seed(config.seed)
    data = _as_list(config.data)
    if not data:
        raise ValueError("data: expected at least one COCO annotation file, got none")
    show = config.progress if config.progress is not None else (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    t_start = time.perf_counter()
    cfg = get_vae_preset(config.preset)
    ds = PatchDataset(data, config.image_dir, kind="inlier", patch_size=cfg.input_size, scaling=config.scaling,
                      margin=config.margin, show_progress=show)
    train_idx, val_idx = _split_by_image(ds, config.val_fraction, config.seed)
    if config.max_patches is not None and train_idx.numel() > config.max_patches:
        g = torch.Generator().manual_seed(config.seed + 2)
        train_idx = train_idx[torch.randperm(train_idx.numel(), generator=g)[:config.max_patches]]
    if train_idx.numel() == 0:
        raise ValueError(f"data: expected background patches in {data}, found none")
    train_patches = ds.patches[train_idx]
    val_patches = ds.patches[val_idx] if val_idx.numel() else ds.patches[train_idx[: min(512, train_idx.numel())]]
    outliers = None
    if config.mixed_data:
        outliers = PatchDataset(_as_list(config.mixed_data), config.image_dir, kind="outlier",
                                patch_size=cfg.input_size, scaling=config.scaling, margin=0.0,
                                show_progress=show).patches
    prep_s = time.perf_counter() - t_start

    model = ConvVAE(config.preset, beta=config.beta, likelihood_scale=config.likelihood_scale, **config.overrides)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    n = train_patches.shape[0]
    loop = TrainingLoop(config.epochs, math.ceil(n / config.batch_size), max_minutes=config.max_minutes,
                        progress=show, log_every=config.log_every)
    history: List[Dict[str, float]] = []
    g = torch.Generator().manual_seed(config.seed)
    meta: Dict[str, object] = {
        "data": data, "mixed_data": _as_list(config.mixed_data), "train_patches": int(n),
        "val_patches": int(val_patches.shape[0]), "images": ds.num_images, "config": _jsonable(asdict(config)),
        "torch": str(torch.__version__), "threads": torch.get_num_threads(), "prep_seconds": round(prep_s, 1),
    }
    epoch_state = {"epoch": -1, "perm": None, "total": 0.0, "count": 0, "steps": 0}

    def step(epoch: int, b: int) -> float:
        if epoch != epoch_state["epoch"]:  # a new epoch: its order, fresh sums
            model.train()
            epoch_state.update(epoch=epoch, perm=torch.randperm(n, generator=g), total=0.0, count=0)
        x = train_patches[epoch_state["perm"][b * config.batch_size:(b + 1) * config.batch_size]].float() / 255.0
        if config.flip:
            fh = torch.rand(x.shape[0], generator=g) < 0.5
            fv = torch.rand(x.shape[0], generator=g) < 0.5
            x = torch.where(fh[:, None, None, None], x.flip(3), x)
            x = torch.where(fv[:, None, None, None], x.flip(2), x)
        x_hat, mu, logvar = model(x)
        loss, nll, kl = vae_loss(x, x_hat, mu, logvar, config.beta, config.likelihood_scale)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        epoch_state["steps"] += 1
        value = float(loss.detach())
        epoch_state["total"] += value * x.shape[0]
        epoch_state["count"] += x.shape[0]
        return value

    def on_epoch_end(done: int, complete: bool) -> None:
        number = done if complete else done + 1  # an epoch cut short by the budget is recorded and saved too
        val = _val_loss(model, val_patches, config)
        train_loss = epoch_state["total"] / max(epoch_state["count"], 1)
        history.append({"epoch": number, "train_loss": train_loss, "val_loss": val,
                        "minutes": round(loop.elapsed() / 60.0, 2)})
        log_line(f"epoch {number}: train loss {train_loss:.1f}, val loss {val:.1f}, "
                 f"{history[-1]['minutes']:.1f} min")
        meta.update(history=history, epochs=number, steps=epoch_state["steps"],
                    stopped="epochs" if complete else "max_minutes", minutes=history[-1]["minutes"])
        save_checkpoint(config.out, model, None, meta)

    result = loop.run(step, on_epoch_end=on_epoch_end)
    meta["stopped"] = result.stopped
    model.eval()
    cal = calibrate(model, val_patches, outliers, pool=config.pool, smoothing=config.smoothing,
                    min_score_quantile=config.min_score_quantile, mixed_ratio=config.mixed_ratio,
                    threshold_perc=config.threshold_perc, seed=config.seed, error=config.error,
                    error_kwargs=config.error_kwargs)
    meta["total_minutes"] = round((time.perf_counter() - t_start) / 60.0, 2)
    save_checkpoint(config.out, model, cal, meta)
    meta["calibration"] = cal
    meta["out"] = str(config.out)
    return meta


@torch.no_grad()
def _val_loss(model: ConvVAE, patches: Tensor, config: TrainConfig) -> float:
    if patches.shape[0] == 0:
        return float("nan")
    model.eval()
    total = 0.0
    for s in range(0, patches.shape[0], 256):
        x = patches[s:s + 256].float() / 255.0
        x_hat, mu, logvar = model(x)
        total += float(vae_loss(x, x_hat, mu, logvar, config.beta, config.likelihood_scale)[0]) * x.shape[0]
    model.train()
    return total / patches.shape[0]


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if isinstance(d, (str, int, float, bool)) or d is None:
        return d
    return str(d)

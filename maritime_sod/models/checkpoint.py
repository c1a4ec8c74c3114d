"""Checkpoints that rebuild their model alone: weights + model config + class names + training metadata.

A checkpoint is a ``torch.save``'d dict::

    {"format": "maritime_sod.detector", "version": 1,
     "model": {"preset": str, "num_classes": int, "overrides": dict},
     "state_dict": {...}, "class_names": {id: name}, "meta": {...},
     # optional, for resuming training:
     "optimizer": ..., "scheduler": ..., "scaler": ..., "epoch": int, "step": int, "rng": {...}}

Everything in it is a tensor or a plain value (`maritime_sod.checkpoint_io.to_plain` converts numpy RNG
states, `torch.__version__` and the like when saving), and every checkpoint is read with
`torch.load(weights_only=True)` (`maritime_sod.checkpoint_io.read_checkpoint`): a file holding Python
objects is refused before anything in it runs, a VAE checkpoint or any other file gets one line naming it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import torch
from torch import nn

from ..classes import CLASS_NAMES, NUM_CLASSES
from .factory import DEFAULT_PRESET, build_detector

__all__ = ["save_checkpoint", "load_checkpoint", "load_detector", "default_weights_path", "average_checkpoints",
           "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "maritime_sod.detector"
_VERSION = 1
PathLike = Union[str, Path]


def default_weights_path() -> Path:
    """Path of the shipped checkpoint, ``maritime_sod/weights/detector.pt``."""
    return Path(__file__).resolve().parent.parent / "weights" / "detector.pt"


def _model_config(model: nn.Module) -> Dict[str, Any]:
    cfg = getattr(model, "maritime_sod_config", None)
    if cfg is None:
        raise ValueError(
            "model: expected a model from maritime_sod.models.build_detector (with a maritime_sod_config "
            f"attribute), got {type(model).__name__} without one"
        )
    return {"preset": cfg["preset"], "num_classes": int(cfg["num_classes"]), "overrides": dict(cfg["overrides"])}


def save_checkpoint(path: PathLike, model: nn.Module, meta: Optional[Dict[str, Any]] = None,
                    **extra: Any) -> Path:
    """Write ``model`` (built by :func:`build_detector`) with its config, class names and ``meta``.

    Args:
        path: output file (parent folders are created); written atomically (temp file + fsync + rename, see
            `maritime_sod.outputs`).
        model: the detector.
        meta: training metadata (JSON-like: epochs, data, metrics, command, ...).
        **extra: more top-level entries (``optimizer``, ``scheduler``, ``epoch``, ``rng`` ... for resuming).
            Stored as plain values (`maritime_sod.checkpoint_io.to_plain`: numpy arrays become lists, str
            subclasses str, ...), so the file loads with `weights_only=True`.

    Returns:
        The path written.
    """
    from ..checkpoint_io import write_checkpoint

    if getattr(model, "batchnorm_folded", False):
        raise ValueError("model: its BatchNorm layers were folded for inference (fold_batchnorm), so its weights no "
                         "longer match its preset; save the unfolded model, or keep the checkpoint it was loaded from")
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "version": _VERSION,
        "model": _model_config(model),
        "state_dict": state,
        "class_names": dict(CLASS_NAMES),
        "meta": dict(meta or {}),
        **extra,
    }
    write_checkpoint(path, ckpt)
    return path


def load_checkpoint(path: PathLike, device: Optional[Union[str, torch.device]] = None,
                    num_classes: Optional[int] = NUM_CLASSES,
                    fold_batchnorm: bool = False) -> Tuple[nn.Module, Dict[str, Any]]:
    """Rebuild the detector stored in ``path``.

    Args:
        path: a file written by :func:`save_checkpoint`.
        device: where to put the model (default CPU).
        num_classes: the class count the caller expects (default the project's 6); ``None`` accepts any.
        fold_batchnorm: fold the backbone's BatchNorm into its convs (`maritime_sod.models.factory.fold_batchnorm`:
            the same outputs up to float rounding, one normalisation pass per layer fewer; inference only, the
            model can then not be trained or saved). The pipelines that load their own weights
            (`build_field_detector`, `build_video_detector`, `maritime-sod detect` and `track`) fold; the default
            False keeps the model trainable.

    Returns:
        ``(model in eval mode, checkpoint dict)``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is corrupt / not a maritime_sod detector checkpoint (a VAE checkpoint is named as
            such), holds Python objects (refused unread: loading is `weights_only=True`), or holds another class
            count (messages name the file).
    """
    from ..checkpoint_io import read_checkpoint

    path = Path(path)
    ckpt = read_checkpoint(path, CHECKPOINT_FORMAT)  # weights_only=True; one-line errors
    cfg = ckpt.get("model")
    if "state_dict" not in ckpt or not isinstance(cfg, dict) or not isinstance(cfg.get("num_classes"), int):
        raise ValueError(f"checkpoint {str(path)!r}: expected 'model' (preset, num_classes) and 'state_dict' "
                         f"entries, got keys {sorted(map(str, ckpt))}")
    n = int(cfg["num_classes"])
    if num_classes is not None and n != num_classes:
        raise ValueError(
            f"checkpoint {str(path)!r}: expected a detector for {num_classes} classes, got one for {n} classes"
        )
    names = {int(k): v for k, v in ckpt.get("class_names", {}).items()}
    if num_classes == NUM_CLASSES and names and names != dict(CLASS_NAMES):
        raise ValueError(f"checkpoint {str(path)!r}: expected class names {dict(CLASS_NAMES)}, got {names}")
    try:
        model = build_detector(cfg.get("preset", DEFAULT_PRESET), num_classes=n, **cfg.get("overrides", {}))
        model.load_state_dict(ckpt["state_dict"])
    except (RuntimeError, ValueError, TypeError) as exc:
        raise ValueError(f"checkpoint {str(path)!r}: weights do not match its model config ({exc})") from None
    model.eval()
    if device is not None:
        model.to(device)
    if fold_batchnorm:
        from .factory import fold_batchnorm as fold

        fold(model)
    return model, ckpt


def load_detector(path: Optional[PathLike] = None, device: Optional[Union[str, torch.device]] = None,
                  fold_batchnorm: bool = False, **overrides: Any) -> nn.Module:
    """Load a detector checkpoint (default: the shipped ``maritime_sod/weights/detector.pt``) in eval mode.

    Args:
        path: checkpoint file; ``None`` for the shipped weights.
        device: ``"cpu"``, ``"cuda"``... (default CPU).
        fold_batchnorm: as in `load_checkpoint`.
        **overrides: post-processing attributes to set on the model (``score_thresh``, ``nms_thresh``,
            ``detections_per_img``, ``topk_candidates``, ``centerness_weight``: see `DetectorConfig`).
    """
    model, _ = load_checkpoint(default_weights_path() if path is None else path, device=device,
                               fold_batchnorm=fold_batchnorm)
    allowed = ("score_thresh", "nms_thresh", "detections_per_img", "topk_candidates", "centerness_weight")
    for k, v in overrides.items():
        if k not in allowed:
            raise ValueError(f"overrides: expected some of {list(allowed)}, got {k!r}")
        setattr(model, k, v)  # centerness_weight: checked by SmallObjectFCOS
    return model


def average_checkpoints(paths: Sequence[PathLike], out: PathLike) -> Path:
    """Average the weights of detectors fine-tuned from one starting point (a "model soup", Wortsman et al.
    2022) and write them as one checkpoint.

    Every floating-point entry of the state dicts (weights, biases, batch-norm running statistics) is the mean of
    the checkpoints' entries; integer entries (batch-norm step counters) are the first checkpoint's. Averaging is
    only meaningful for models that share a starting point (e.g. fine-tunes of one checkpoint on different data
    or seeds); it is checked only that the models are the same (preset, class count, options, entry names and
    shapes). The written checkpoint has no optimizer or schedule state (it resumes nothing) and the first
    checkpoint's `meta` with `weight_average_of` (the paths) added and `operating_threshold` removed (the
    threshold of one member does not hold for the average: run `maritime-sod calibrate-detector` on it).

    Args:
        paths: two or more checkpoints written by :func:`save_checkpoint`.
        out: output file (written atomically).

    Returns:
        The path written.

    Raises:
        ValueError: fewer than two paths, or checkpoints of different models (the message names the first two
            files that differ and how).
    """
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise ValueError(f"paths: expected two or more checkpoints to average, got {len(paths)}")
    loaded = [load_checkpoint(p) for p in paths]
    (model, first), states = loaded[0], [m.state_dict() for m, _ in loaded]
    for path, (_, ck), state in zip(paths[1:], loaded[1:], states[1:]):
        if ck["model"] != first["model"]:
            raise ValueError(f"checkpoint {str(path)!r}: expected the model of {str(paths[0])!r} "
                             f"({first['model']}), got {ck['model']}")
        shapes = {k: tuple(v.shape) for k, v in state.items()}
        expected = {k: tuple(v.shape) for k, v in states[0].items()}
        if shapes != expected:
            diff = sorted(set(shapes.items()) ^ set(expected.items()))[:3]
            raise ValueError(f"checkpoint {str(path)!r}: expected the entries of {str(paths[0])!r}, "
                             f"they differ in {diff}")
    average = {k: (torch.stack([s[k] for s in states]).mean(0) if v.is_floating_point() else v)
               for k, v in states[0].items()}
    model.load_state_dict(average)
    meta = {k: v for k, v in dict(first.get("meta", {})).items() if k != "operating_threshold"}
    meta["weight_average_of"] = [str(p) for p in paths]
    out = Path(out)
    save_checkpoint(out, model, meta=meta)
    return out

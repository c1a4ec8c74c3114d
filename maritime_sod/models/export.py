"""Export of the per-tile detector for the edge (ONNX, TorchScript) and models that run the exported files.

What is exported is one tile detector: normalisation, backbone, FPN, head, box decoding, the score threshold, the
per-level top-k, per-class NMS and the top `detections_per_img` selection, i.e. everything torchvision's FCOS does
in eval mode except batching images of different sizes. Slicing and merging stay in the library:
`OnnxTileModel` and `TorchScriptTileModel` follow torchvision's detection interface, so `SlicedDetector` and
`AltitudeAwareDetector` drive an exported file exactly as they drive the PyTorch model.

The exported graph (`ExportableTileDetector`) has fixed-size inputs and outputs, so that no dynamic output shapes
reach the runtime:

* inputs: `images` Tensor[B, 3, T, T] float in [0, 1] (T = `tile_size`, 640 by default) and `image_sizes`
  Tensor[B, 2] float, the valid (height, width) of each tile. Pixels beyond the valid size are ignored (they are
  set to the normalised zero, i.e. the mean colour, as torchvision pads a batch) and boxes are clipped to it, so
  a tile smaller than T gives the boxes torchvision gives for it in a batch padded to T;
* outputs: `boxes` Tensor[B, K, 4] (x1, y1, x2, y2 in tile pixels), `scores` Tensor[B, K] and `labels`
  LongTensor[B, K], K = `detections_per_img`, sorted by decreasing score; unused slots have score 0 and label -1;
* the batch size B is dynamic (or fixed with `batch_size`, for runtimes that want static shapes).

NMS: in ONNX, the per-class, per-image NMS is one standard NonMaxSuppression node (boxes Tensor[B, N, 4], scores
Tensor[B, C, N]); in TorchScript it is `torchvision.ops.batched_nms`, so a TorchScript file needs torchvision's
operators at load time (`import torchvision` in Python; libtorchvision in C++).

The ONNX file carries its settings (tile size, mean/std, class names, thresholds) as JSON in the metadata entry
`maritime_sod`; the TorchScript file in the extra file `maritime_sod.json`. Both are written atomically (see
`maritime_sod.outputs`).

onnx and onnxruntime are optional dependencies (`pip install maritime_sod[onnx]`), imported only here when needed.
"""
from __future__ import annotations

import contextlib
import io
import json
import sys
import warnings
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..validation import check_int
from .factory import fcos_scores

__all__ = [
    "ExportableTileDetector",
    "export_onnx",
    "export_torchscript",
    "export_detector",
    "OnnxTileModel",
    "TorchScriptTileModel",
    "EXPORT_FORMATS",
    "METADATA_KEY",
    "DEFAULT_OPSET",
]

#: Formats of `export_detector` (and `maritime-sod export --format`).
EXPORT_FORMATS = ("onnx", "torchscript")
#: Name of the metadata entry (ONNX) / extra file stem (TorchScript) holding the export settings as JSON.
METADATA_KEY = "maritime_sod"
#: ONNX opset of `export_onnx`.
DEFAULT_OPSET = 17
_FORMAT = "maritime_sod.tile_detector"
_VERSION = 1
_ONNX_HINT = "pip install maritime_sod[onnx]"
PathLike = Union[str, Path]


def _require(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(f"{module} is needed for ONNX export and inference: {_ONNX_HINT}") from None


def _batched_class_nms(boxes: Tensor, class_scores: Tensor, iou_threshold: float, score_threshold: float) -> Tensor:
    """Per-image, per-class NMS with torchvision: boxes Tensor[B, N, 4], class_scores Tensor[B, C, N] ->
    LongTensor[M, 3] of kept (image, class, candidate) triplets (see `_BatchedClassNMS`)."""
    from torchvision.ops import batched_nms

    num_classes = class_scores.shape[1]
    sel = torch.nonzero(class_scores > score_threshold)  # (b, c, n), [M, 3]
    b, c, n = sel[:, 0], sel[:, 1], sel[:, 2]
    keep = batched_nms(boxes[b, n], class_scores[b, c, n], b * num_classes + c, iou_threshold)
    return sel[keep]


class _BatchedClassNMS(torch.autograd.Function):
    """Per-image, per-class NMS: exported as one ONNX NonMaxSuppression node, traced as torchvision's NMS.

    forward(boxes Tensor[B, N, 4], class_scores Tensor[B, C, N], iou_threshold, score_threshold) ->
    LongTensor[M, 3] of (image, class, candidate) triplets kept (boxes scored above `score_threshold` that no
    higher-scored box of the same image and class overlaps with IoU > `iou_threshold`).
    """

    @staticmethod
    def forward(ctx, boxes: Tensor, class_scores: Tensor, iou_threshold: float,  # type: ignore[override]
                score_threshold: float) -> Tensor:
        return _batched_class_nms(boxes, class_scores, iou_threshold, score_threshold)

    @staticmethod
    def symbolic(g, boxes, class_scores, iou_threshold: float, score_threshold: float):
        max_out = g.op("Constant", value_t=torch.tensor([sys.maxsize], dtype=torch.long))
        iou = g.op("Constant", value_t=torch.tensor([iou_threshold], dtype=torch.float))
        thr = g.op("Constant", value_t=torch.tensor([score_threshold], dtype=torch.float))
        return g.op("NonMaxSuppression", boxes, class_scores, max_out, iou, thr)


class ExportableTileDetector(nn.Module):
    """A torchvision FCOS detector (`maritime_sod.models.build_detector`) as a fixed-shape tile detector.

    Args:
        model: the FCOS model (its backbone, head, anchor generator, normalisation and post-processing settings
            are used; its weights are shared, not copied).
        tile_size: side T of the square input tiles (a multiple of the largest FPN stride, 32 for the presets).

    `forward(images Tensor[B, 3, T, T] in [0, 1], image_sizes Tensor[B, 2] (valid height, width) or None)` ->
    `(boxes Tensor[B, K, 4], scores Tensor[B, K], labels LongTensor[B, K])`, K = `detections_per_img`; see the
    module docstring. Equals the model's own output for each tile (up to float rounding and the order of equal
    scores), the model's post-processing settings (`score_thresh`, `nms_thresh`, `topk_candidates`,
    `detections_per_img`, `centerness_weight`: see `fcos_scores`) being fixed at construction.
    """

    def __init__(self, model: nn.Module, tile_size: int = 640) -> None:
        super().__init__()
        needed = ("backbone", "head", "anchor_generator", "transform", "score_thresh", "nms_thresh",
                  "detections_per_img", "topk_candidates")
        missing = [a for a in needed if not hasattr(model, a)]
        if missing:
            raise ValueError(f"model: expected a torchvision FCOS detector (maritime_sod.models.build_detector), "
                             f"got {type(model).__name__} without {missing}")
        if not isinstance(tile_size, int) or isinstance(tile_size, bool) or tile_size <= 0:
            raise ValueError(f"tile_size: expected a positive int, got {tile_size!r}")
        divisible = int(getattr(model.transform, "size_divisible", 1))
        if tile_size % divisible:
            raise ValueError(f"tile_size: expected a multiple of {divisible} (the model's largest stride), "
                             f"got {tile_size}")
        self.backbone = model.backbone
        self.head = model.head
        self.tile_size = tile_size
        self.score_thresh = float(model.score_thresh)
        self.centerness_weight = float(getattr(model, "centerness_weight", 0.5))
        self.nms_thresh = float(model.nms_thresh)
        self.detections_per_img = int(model.detections_per_img)
        self.topk_candidates = int(model.topk_candidates)
        mean = torch.tensor(list(model.transform.image_mean), dtype=torch.float32)
        std = torch.tensor(list(model.transform.image_std), dtype=torch.float32)
        self.image_mean = [float(v) for v in mean]
        self.image_std = [float(v) for v in std]
        self.register_buffer("mean", mean.view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", std.view(1, 3, 1, 1), persistent=False)
        # Anchors and level sizes of a T x T input are constants: computed once, as torchvision does per call.
        from torchvision.models.detection.image_list import ImageList

        device = next(iter(model.parameters())).device
        was_training = model.training
        model.eval()
        with torch.no_grad():
            probe = torch.zeros(1, 3, tile_size, tile_size, device=device)
            feats = list(model.backbone(probe).values())
            anchors = model.anchor_generator(ImageList(probe, [(tile_size, tile_size)]), feats)[0]
        model.train(was_training)
        self.level_sizes = [int(f.shape[-2] * f.shape[-1]) for f in feats]
        self.num_classes = int(model.head.classification_head.num_classes)
        self.register_buffer("anchors", anchors.float(), persistent=False)
        if self.detections_per_img > sum(min(self.topk_candidates, n * self.num_classes) for n in self.level_sizes):
            raise ValueError(f"model.detections_per_img: expected at most the number of candidates, got "
                             f"{self.detections_per_img}")

    def metadata(self) -> Dict[str, Any]:
        """The settings an exported file carries (JSON-able)."""
        from ..classes import CLASS_NAMES

        return {
            "format": _FORMAT, "version": _VERSION, "tile_size": self.tile_size,
            "image_mean": self.image_mean, "image_std": self.image_std, "num_classes": self.num_classes,
            "score_thresh": self.score_thresh, "nms_thresh": self.nms_thresh,
            "centerness_weight": self.centerness_weight, "detections_per_img": self.detections_per_img,
            "topk_candidates": self.topk_candidates,
            "class_names": {str(k): v for k, v in CLASS_NAMES.items()} if self.num_classes == len(CLASS_NAMES)
            else {},
            "inputs": {"images": "float32[B, 3, T, T] in [0, 1]", "image_sizes": "float32[B, 2] valid (h, w)"},
            "outputs": {"boxes": "float32[B, K, 4] x1 y1 x2 y2", "scores": "float32[B, K] (0: unused)",
                        "labels": "int64[B, K] (-1: unused)"},
        }

    def forward(self, images: Tensor, image_sizes: Optional[Tensor] = None) -> Tuple[Tensor, Tensor, Tensor]:
        t = self.tile_size
        batch = images.shape[0]
        x = (images - self.mean) / self.std
        if image_sizes is not None:
            rows = torch.arange(t, device=images.device, dtype=image_sizes.dtype)
            valid_y = rows[None, :] < image_sizes[:, 0:1]  # [B, T]
            valid_x = rows[None, :] < image_sizes[:, 1:2]
            valid = valid_y[:, None, :, None] & valid_x[:, None, None, :]
            x = x * valid.to(x.dtype)
            hi = torch.stack((image_sizes[:, 1], image_sizes[:, 0], image_sizes[:, 1], image_sizes[:, 0]), dim=1)
        else:
            hi = torch.full((batch, 4), float(t), device=images.device)
        feats = list(self.backbone(x).values())
        out = self.head(feats)
        logits, regression, ctrness = out["cls_logits"], out["bbox_regression"], out["bbox_ctrness"]
        scores_all = fcos_scores(logits, ctrness, self.centerness_weight)  # [B, A, C]
        c = self.num_classes
        cand_scores, cand_anchor, cand_label = [], [], []
        start = 0
        for n in self.level_sizes:  # per level: the top-k (anchor, class) pairs, as torchvision
            level = scores_all[:, start:start + n, :].reshape(batch, n * c)
            top_s, top_i = level.topk(min(self.topk_candidates, n * c), dim=1)
            cand_scores.append(top_s)
            cand_anchor.append(torch.div(top_i, c, rounding_mode="floor") + start)
            cand_label.append(top_i % c)
            start += n
        scores = torch.cat(cand_scores, dim=1)  # [B, N]
        anchor_idx = torch.cat(cand_anchor, dim=1)
        labels = torch.cat(cand_label, dim=1)
        num = scores.shape[1]
        rel = torch.gather(regression, 1, anchor_idx[:, :, None].expand(batch, num, 4))
        boxes = self.head.box_coder.decode(rel, self.anchors[anchor_idx])  # [B, N, 4]
        boxes = torch.minimum(boxes.clamp(min=0.0), hi[:, None, :])
        onehot = labels[:, None, :] == torch.arange(c, device=labels.device)[None, :, None]  # [B, C, N]
        class_scores = scores[:, None, :] * onehot.to(scores.dtype)
        if torch.onnx.is_in_onnx_export():  # one NonMaxSuppression node
            sel = _BatchedClassNMS.apply(boxes, class_scores, self.nms_thresh, self.score_thresh)
        else:  # eager and TorchScript tracing: torchvision's NMS (a traced autograd.Function cannot be saved)
            sel = _batched_class_nms(boxes, class_scores, self.nms_thresh, self.score_thresh)
        flat = sel[:, 0] * num + sel[:, 2]
        kept = torch.zeros(batch * num, dtype=torch.bool, device=scores.device)
        kept[flat] = True
        ranked = torch.where(kept.view(batch, num), scores, torch.full_like(scores, -1.0))
        top_s, top_i = ranked.topk(self.detections_per_img, dim=1)  # [B, K], decreasing
        used = top_s >= 0
        out_scores = torch.where(used, top_s, torch.zeros_like(top_s))
        out_labels = torch.where(used, torch.gather(labels, 1, top_i), torch.full_like(top_i, -1))
        out_boxes = torch.gather(boxes, 1, top_i[:, :, None].expand(batch, self.detections_per_img, 4))
        out_boxes = out_boxes * used[:, :, None].to(out_boxes.dtype)
        return out_boxes, out_scores, out_labels


@contextlib.contextmanager
def _exportable(model: nn.Module, tile_size: int) -> Iterator[ExportableTileDetector]:
    """The wrapper of `model` in eval mode; the modules' train/eval modes are restored afterwards."""
    wrapper = model if isinstance(model, ExportableTileDetector) else ExportableTileDetector(model, tile_size)
    modes = [(m, m.training) for m in model.modules()]
    try:
        yield wrapper.eval()
    finally:
        for m, mode in modes:
            m.training = mode


def _example_inputs(wrapper: ExportableTileDetector, batch: int) -> Tuple[Tensor, Tensor]:
    device = wrapper.anchors.device
    g = torch.Generator().manual_seed(0)
    images = torch.rand(batch, 3, wrapper.tile_size, wrapper.tile_size, generator=g).to(device)
    sizes = torch.full((batch, 2), float(wrapper.tile_size), device=device)
    return images, sizes


def export_onnx(model: nn.Module, path: PathLike, tile_size: int = 640, batch_size: Optional[int] = None,
                opset: int = DEFAULT_OPSET) -> Path:
    """Export the tile detector of `model` to an ONNX file (written atomically).

    Args:
        model: a FCOS detector from `maritime_sod.models.build_detector` / `load_detector`, or an
            `ExportableTileDetector`.
        path: the .onnx file to write.
        tile_size: input side T (default 640).
        batch_size: None (default): dynamic batch; an int: a fixed batch (static shapes).
        opset: ONNX opset (>= 17).

    Uses the TorchScript-based exporter (`torch.onnx.export(..., dynamo=False)`), which takes the NMS as a custom
    symbolic; the torch.export-based exporter would need the onnxscript package, not a dependency. Needs the onnx
    package (for the metadata). The modules of `model` keep their train/eval modes.
    """
    check_int("batch_size", batch_size, 1, allow_none=True, what="None (dynamic) or an int >= 1")
    if not isinstance(opset, int) or opset < 17:
        raise ValueError(f"opset: expected an int >= 17, got {opset!r}")
    onnx = _require("onnx")
    dynamic = None
    if batch_size is None:
        dynamic = {name: {0: "batch"} for name in ("images", "image_sizes", "boxes", "scores", "labels")}
    buf = io.BytesIO()
    with _exportable(model, tile_size) as wrapper, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer warnings
        torch.onnx.export(wrapper, _example_inputs(wrapper, batch_size or 2), buf, dynamo=False,
                          opset_version=opset, input_names=["images", "image_sizes"],
                          output_names=["boxes", "scores", "labels"], dynamic_axes=dynamic, do_constant_folding=True)
        meta = wrapper.metadata()
    proto = onnx.load_from_string(buf.getvalue())
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(meta)
    proto.producer_name = "maritime_sod"
    from ..outputs import atomic_write_bytes

    return atomic_write_bytes(path, proto.SerializeToString())


def export_torchscript(model: nn.Module, path: PathLike, tile_size: int = 640,
                       batch_size: Optional[int] = None) -> Path:
    """Export the tile detector of `model` as a traced TorchScript module (written atomically).

    Args: as `export_onnx` (a traced module accepts any batch size; `batch_size` only sets the example batch).
    The module is traced in eval mode on the device of `model`'s weights and runs there; the modules of `model`
    keep their train/eval modes.
    """
    check_int("batch_size", batch_size, 1, allow_none=True, what="None (dynamic) or an int >= 1")
    with _exportable(model, tile_size) as wrapper, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings (the candidate counts are constants of T)
        traced = torch.jit.trace(wrapper, _example_inputs(wrapper, batch_size or 2), check_trace=False)
        buf = io.BytesIO()
        torch.jit.save(traced, buf, _extra_files={f"{METADATA_KEY}.json": json.dumps(wrapper.metadata())})
    from ..outputs import atomic_write_bytes

    return atomic_write_bytes(path, buf.getvalue())


def export_detector(model: nn.Module, path: PathLike, format: str = "onnx", tile_size: int = 640,
                    batch_size: Optional[int] = None) -> Path:
    """`export_onnx` or `export_torchscript` by name (`format` in `EXPORT_FORMATS`)."""
    if format == "onnx":
        return export_onnx(model, path, tile_size=tile_size, batch_size=batch_size)
    if format == "torchscript":
        return export_torchscript(model, path, tile_size=tile_size, batch_size=batch_size)
    raise ValueError(f"format: expected one of {list(EXPORT_FORMATS)}, got {format!r}")


def _check_meta(meta: Dict[str, Any], path: Path) -> Dict[str, Any]:
    if meta.get("format") != _FORMAT or not isinstance(meta.get("tile_size"), int):
        raise ValueError(f"{str(path)!r}: expected a tile detector exported by maritime_sod (metadata "
                         f"{METADATA_KEY!r} with format {_FORMAT!r}), got {meta.get('format')!r}")
    return meta


class _TileRunner(nn.Module):
    """Shared torchvision-style front end of the exported models: pad tiles to T, batch, unpad the outputs."""

    tile_size: int
    fixed_batch: Optional[int]
    meta: Dict[str, Any]

    def _run(self, images: Tensor, sizes: Tensor) -> Tuple[Tensor, Tensor, Tensor]:  # pragma: no cover
        raise NotImplementedError

    def _device(self) -> torch.device:
        return torch.device("cpu")

    def forward(self, images: Sequence[Tensor]) -> List[Dict[str, Tensor]]:
        """`images`: list of Tensor[3, h, w] float in [0, 1] with h, w <= T -> list of dict(boxes Tensor[k, 4],
        scores Tensor[k], labels LongTensor[k]) in tile pixels, on the device of the first image."""
        if isinstance(images, Tensor):
            images = list(images.unbind(0)) if images.dim() == 4 else [images]
        if len(images) == 0:
            return []
        t = self.tile_size
        for i, im in enumerate(images):
            if not isinstance(im, Tensor) or im.dim() != 3 or im.shape[0] != 3:
                what = tuple(im.shape) if isinstance(im, Tensor) else type(im).__name__
                raise ValueError(f"images[{i}]: expected a Tensor[3, h, w], got {what}")
            if not im.is_floating_point():
                raise ValueError(f"images[{i}]: expected a float tensor in [0, 1], got {im.dtype}")
            if im.shape[1] > t or im.shape[2] > t or im.shape[1] == 0 or im.shape[2] == 0:
                raise ValueError(f"images[{i}]: expected a tile of at most {t} x {t} pixels (the exported tile "
                                 f"size), got {im.shape[1]} x {im.shape[2]}")
        out_device = images[0].device
        device = self._device()
        step = self.fixed_batch or len(images)
        results: List[Dict[str, Tensor]] = []
        for start in range(0, len(images), step):
            chunk = images[start:start + step]
            n = self.fixed_batch or len(chunk)
            batch = torch.empty(n, 3, t, t, device=device)
            if n > len(chunk):
                batch[len(chunk):].zero_()  # fill of a fixed batch
            sizes = torch.full((n, 2), float(t), device=device)
            for j, im in enumerate(chunk):
                h, w = int(im.shape[1]), int(im.shape[2])
                if h < t or w < t:
                    batch[j].zero_()  # ignored by the model (image_sizes), zeroed to be deterministic
                batch[j, :, :h, :w] = im
                sizes[j, 0], sizes[j, 1] = h, w
            boxes, scores, labels = self._run(batch, sizes)
            for j in range(len(chunk)):
                keep = labels[j] >= 0
                results.append({"boxes": boxes[j][keep].to(out_device), "scores": scores[j][keep].to(out_device),
                                "labels": labels[j][keep].long().to(out_device)})
        return results

    def extra_repr(self) -> str:
        batch = "dynamic" if self.fixed_batch is None else self.fixed_batch
        return f"path={str(self.path)!r}, tile_size={self.tile_size}, batch={batch}"


class OnnxTileModel(_TileRunner):
    """An exported ONNX tile detector run by onnxruntime, with torchvision's detection interface.

    Args:
        path: a file written by `export_onnx` (or `maritime-sod export --format onnx`).
        providers: onnxruntime execution providers (default `["CPUExecutionProvider"]`).
        session_options: an `onnxruntime.SessionOptions` (e.g. `intra_op_num_threads`); default onnxruntime's.

    `model(list of Tensor[3, h, w] float in [0, 1], h, w <= tile size)` -> list of dict(boxes Tensor[k, 4],
    scores Tensor[k], labels LongTensor[k]) in tile pixels. Tiles smaller than the tile size are padded (the
    padding is ignored by the model and boxes are clipped to the tile). It has no parameters: `SlicedDetector`
    feeds it CPU tensors (`maritime_sod.models.sliced.model_device`), and it accepts it like any detector::

        SlicedDetector(OnnxTileModel("fcos_tiny.onnx"), tile_size=640)

    Raises:
        ImportError: onnxruntime is not installed (`pip install maritime_sod[onnx]`).
        FileNotFoundError: no such file. ValueError: not a maritime_sod tile detector.
    """

    def __init__(self, path: PathLike, providers: Optional[Sequence[str]] = None,
                 session_options: Any = None) -> None:
        super().__init__()
        ort = _require("onnxruntime")
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"path: no such ONNX file {str(self.path)!r}")
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=session_options,
                                                providers=list(providers or ["CPUExecutionProvider"]))
        except Exception as exc:  # onnxruntime raises its own exception types
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(f"{str(self.path)!r}: onnxruntime could not load it ({first})") from None
        raw = self.session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)
        self.meta = _check_meta(json.loads(raw) if raw else {}, self.path)
        self.tile_size = int(self.meta["tile_size"])
        dim = self.session.get_inputs()[0].shape[0]
        self.fixed_batch = dim if isinstance(dim, int) else None

    def _run(self, images: Tensor, sizes: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        boxes, scores, labels = self.session.run(None, {"images": images.numpy(), "image_sizes": sizes.numpy()})
        return torch.from_numpy(boxes), torch.from_numpy(scores), torch.from_numpy(labels)


class TorchScriptTileModel(_TileRunner):
    """An exported TorchScript tile detector, with torchvision's detection interface (as `OnnxTileModel`).

    Args:
        path: a file written by `export_torchscript` (or `maritime-sod export --format torchscript`).
        device: where to load it (default: CPU; a module traced on CPU runs on CPU only).
    """

    def __init__(self, path: PathLike, device: Optional[Union[str, torch.device]] = None) -> None:
        super().__init__()
        import torchvision  # noqa: F401 - registers the torchvision::nms operator the file uses

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"path: no such TorchScript file {str(self.path)!r}")
        extra = {f"{METADATA_KEY}.json": ""}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)  # torch >= 2.10 flags torch.jit as deprecated
                self.module = torch.jit.load(str(self.path), map_location=device or "cpu", _extra_files=extra)
        except (RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(f"{str(self.path)!r}: not a TorchScript file ({first})") from None
        raw = extra[f"{METADATA_KEY}.json"]
        self.meta = _check_meta(json.loads(raw) if raw else {}, self.path)
        self.tile_size = int(self.meta["tile_size"])
        self.fixed_batch = None
        self._load_device = torch.device(device or "cpu")

    def _device(self) -> torch.device:
        return self._load_device

    def _run(self, images: Tensor, sizes: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        return self.module(images, sizes)

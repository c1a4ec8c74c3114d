"""The inference core that every detection pipeline composes.

`SlicedDetector`, `AltitudeAwareDetector`, `TwoStageDetector` and the video pipeline are thin compositions of
these steps (each a pure function of tensors, batched, on the model's device):

1. **Inputs** (`prepare_images`, `images_for_resize`): any image form -> `Tensor[3, H, W]` float in [0, 1] on the
   model's device (uint8 bound for a CPU resize stays uint8 until resized). The float range check of
   `maritime_sod.data.image.to_float_image` runs here, once per public call (`validate=True`: a row sample;
   "full": every value; False: skipped).
2. **Scale** (`maritime_sod.meta.frame_geometry`, `maritime_sod.tiling.scaling.target_sizes`, `rescale`): the
   altitude, camera and gimbal pitch of each frame, the policy's size, the resized float frames and their exact
   scale factors.
3. **Windows**: tiles (`maritime_sod.tiling.grid.iter_tile_views`), planned crops
   (`maritime_sod.tiling.crops.plan_crops`) and the full-frame pass (`detect_resized`).
4. **Model on batches of windows** (`run_model`, `detect_windows`, `detect_tiles`, `iter_window_batches`): a
   torchvision-style model on lists of window tensors; its boxes, flat across windows and frames
   (`flatten_outputs`, `Detections`), shifted to frame pixels (`maritime_sod.tiling.grid.shift_boxes`) and
   clipped to their window (`to_frames`; `detect_tiles` maps the boxes of all its batches at once).
5. **Merge per image** (`merge_per_image`): clipped to the frame, empty boxes and low scores dropped, merged
   (`maritime_sod.tiling.merge.merge_predictions` through a `MergeSpec`), one dict per image.
6. **Map back** (`unscale_results`, `apply_size_prior`): boxes in original pixels; the metric size prior.

Host copies: the window plans are built from Python ints (image sizes) and copied to the device once per call;
`merge_per_image` reads the number of boxes per image (one synchronisation per call, not per image); the merge
itself syncs where its algorithm needs counts (see `maritime_sod.tiling.merge`). No value check runs inside these
steps: they take the checked tensors of step 1.

The model interface: in eval mode `model(list of Tensor[3, h, w] float in [0, 1]) -> list of dict(boxes
Tensor[K, 4], scores Tensor[K], labels LongTensor[K])`, boxes x1, y1, x2, y2 in absolute pixels of each input.
"""
from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..data.image import is_uint8_image, to_float_image, to_uint8_image
from ..tiling.boxes import BOX_METRICS, clip_boxes, clip_to_windows
from ..tiling.fragments import FragmentFilter
from ..tiling.grid import check_tile_count, iter_tile_views, overlap_pixels, planned_tile_size, shift_boxes
from ..tiling.merge import MERGE_METHODS, candidate_pairs, merge_predictions, restrict_pairs, takes_pairs
from ..tiling.scaling import resize_image, unscale_boxes
from ..validation import check_fraction, check_int, is_int

__all__ = [
    "ImagesLike", "model_device", "image_list", "prepare_images", "images_for_resize", "image_sizes",
    "Detections", "MergeSpec", "run_model", "flatten_outputs", "to_frames", "detect_windows", "detect_tiles",
    "detect_resized", "scaled_input_caps", "INPUT_CAPS", "iter_window_batches", "merge_per_image", "rescale",
    "CPU_BATCH_PIXELS", "ACCELERATOR_BATCH_SIZE", "windows_per_call",
    "size_scale", "unscale_results",
    "apply_size_prior", "resolve_policy", "resolve_camera_arg", "resolve_size_prior", "LazyFrames", "StageTimer",
]

ImagesLike = Union[Tensor, Sequence[Any]]
Result = Dict[str, Tensor]


# ---------------------------------------------------------------------------------------------------------------
# 1. Inputs
# ---------------------------------------------------------------------------------------------------------------


def model_device(model: nn.Module) -> torch.device:
    """Device of the first parameter or buffer of `model` (CPU for a model without any)."""
    for t in model.parameters():
        return t.device
    for t in model.buffers():
        return t.device
    return torch.device("cpu")


def image_list(images: ImagesLike) -> Sequence[Any]:
    """`images` (a Tensor[B, C, H, W], a Tensor[C, H, W] or a list/tuple) as a non-empty sequence of images."""
    if isinstance(images, Tensor):
        if images.dim() == 4:
            seq: Sequence[Any] = list(images.unbind(0))
        elif images.dim() == 3:
            seq = [images]
        else:
            raise ValueError(
                f"images: expected a Tensor[B, C, H, W], a Tensor[C, H, W] or a list of images, "
                f"got a tensor of shape {tuple(images.shape)}"
            )
    elif isinstance(images, (list, tuple)):
        seq = images
    else:
        raise ValueError(f"images: expected a tensor or a list of images, got {type(images).__name__}")
    if len(seq) == 0:
        raise ValueError("images: expected at least one image, got an empty batch")
    return seq


def _uint8_image(img: Any, device: Optional[torch.device]) -> Optional[Tensor]:
    """A uint8 image (tensor or numpy) as Tensor[3, H, W] uint8 on `device` (the compact pixels travel, not
    their float32 copy); None for any other input."""
    if is_uint8_image(img):
        t = to_uint8_image(img)
        return t if device is None else t.to(device, non_blocking=True)
    return None


def prepare_images(images: ImagesLike, device: Optional[torch.device] = None,
                   validate: Union[bool, str] = True) -> List[Tensor]:
    """Check and convert a batch of images to a list of Tensor[3, H, W] float in [0, 1] on `device`.

    Args:
        images: a Tensor[B, C, H, W], a Tensor[C, H, W] (one image), or a list/tuple of images in any form
            `maritime_sod.data.image.to_float_image` accepts (numpy or tensor, HWC or CHW, grayscale, RGBA,
            uint8, uint16, float in [0, 1]). uint8 images are moved to `device` before conversion.
        device: target device (default: keep).
        validate: the float range check of `to_float_image`: True (a row sample), "full" (every value) or False
            (skipped), see there.

    Raises:
        ValueError: empty batch, wrong rank, floats outside [0, 1], NaN/inf (from `to_float_image`).
    """
    out = []
    for img in image_list(images):
        u = _uint8_image(img, device)
        t = to_float_image(u if u is not None else img, validate=validate)  # float32 [3, H, W]: no copy if so
        if device is not None:
            t = t.to(device, non_blocking=True)
        out.append(t)
    return out


def images_for_resize(images: ImagesLike, device: Optional[torch.device] = None,
                      validate: Union[bool, str] = True) -> List[Tensor]:
    """Like `prepare_images`, but uint8 images bound for the CPU stay Tensor[3, H, W] uint8.

    For pipelines that resize before detecting: `maritime_sod.tiling.scaling.resize_image` is several times
    faster on uint8 than on float32 on a CPU, and the float copy is then made of the smaller image (`rescale`).
    On other devices every image is float32 (uint8 resizing is CPU-only), converted after the move.
    """
    out = []
    for img in image_list(images):
        u = _uint8_image(img, device)
        if u is not None and u.device.type != "cpu":
            u = to_float_image(u)
        out.append(u if u is not None else prepare_images([img], device, validate)[0])
    return out


def image_sizes(images: Sequence[Tensor]) -> List[Tuple[int, int]]:
    """`(height, width)` of each Tensor[C, H, W] (host ints: no device access)."""
    return [(int(im.shape[-2]), int(im.shape[-1])) for im in images]


# ---------------------------------------------------------------------------------------------------------------
# 4. Detections of many windows
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class Detections:
    """Raw detections of many windows of many frames, flat.

    Attributes:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 float32 in frame pixels (window pixels straight out of `run_model`).
        scores (Tensor[N]): float32.
        labels (LongTensor[N]): class ids.
        image (LongTensor[N]): index of the frame (or of the input, straight out of `run_model`) of each box.
        window (Tensor[N, 4] | None): x1, y1, x2, y2 of the window (tile, crop, or the whole frame for the
            full-frame pass) each box was detected in, frame pixels (`None`: not known; fragment suppression,
            `maritime_sod.tiling.fragments`, needs it).
    """

    boxes: Tensor
    scores: Tensor
    labels: Tensor
    image: Tensor
    window: Optional[Tensor] = None

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    @classmethod
    def empty(cls, device: Union[str, torch.device, None] = None) -> "Detections":
        return cls(torch.zeros(0, 4, device=device), torch.zeros(0, device=device),
                   torch.zeros(0, dtype=torch.int64, device=device), torch.zeros(0, dtype=torch.int64, device=device),
                   torch.zeros(0, 4, device=device))

    @classmethod
    def cat(cls, parts: Sequence["Detections"], device: Union[str, torch.device, None] = None) -> "Detections":
        """All `parts` in one (`Detections.empty(device)` for none); `window` is kept when every part has it."""
        if not parts:
            return cls.empty(device)
        if len(parts) == 1:
            return parts[0]
        windows = None
        if all(p.window is not None for p in parts):
            windows = torch.cat([p.window.to(p.boxes.dtype) for p in parts])
        return cls(torch.cat([p.boxes for p in parts]), torch.cat([p.scores for p in parts]),
                   torch.cat([p.labels for p in parts]), torch.cat([p.image for p in parts]), windows)

    def select(self, keep: Tensor) -> "Detections":
        """The boxes where `keep` (BoolTensor[N] or LongTensor of indices)."""
        if keep.dtype == torch.bool:
            keep = keep.nonzero().squeeze(1)  # once, instead of once per field
        return Detections(self.boxes.index_select(0, keep), self.scores.index_select(0, keep),
                          self.labels.index_select(0, keep), self.image.index_select(0, keep),
                          None if self.window is None else self.window.index_select(0, keep))


@dataclass(frozen=True)
class MergeSpec:
    """How the boxes of overlapping windows are merged (`maritime_sod.tiling.merge.merge_predictions`).

    Attributes:
        merge: a name of `maritime_sod.tiling.merge.MERGE_METHODS` (`"greedy_nmm"`, `"nmm"`, `"nms"`, `"none"`).
        match_metric: `"ios"` or `"iou"` (`maritime_sod.tiling.boxes.BOX_METRICS`).
        match_threshold: in [0, 1].
        class_agnostic: merge across classes.

    Raises:
        ValueError: an unknown method or metric, a threshold outside [0, 1] (messages name the attribute).
    """

    merge: str = "greedy_nmm"
    match_metric: str = "ios"
    match_threshold: float = 0.5
    class_agnostic: bool = False

    def __post_init__(self) -> None:
        MERGE_METHODS.check(self.merge, arg="merge")
        BOX_METRICS.check(self.match_metric, arg="match_metric")
        object.__setattr__(self, "match_threshold", check_fraction("match_threshold", self.match_threshold))
        object.__setattr__(self, "class_agnostic", bool(self.class_agnostic))

    @property
    def takes_pairs(self) -> bool:
        """Whether the method uses candidate pairs found earlier (`maritime_sod.tiling.merge.takes_pairs`)."""
        return takes_pairs(self.merge)

    def __call__(self, boxes: Tensor, scores: Tensor, labels: Tensor,
                 pairs: Optional[Tuple[Tensor, Tensor]] = None) -> Tuple[Tensor, Tensor, Tensor]:
        """Merge one image's boxes (no value checks: the core's tensors are checked); `pairs`: their candidate
        pairs (`maritime_sod.tiling.merge.candidate_pairs`), if known."""
        return merge_predictions(boxes, scores, labels, method=self.merge, metric=self.match_metric,
                                 threshold=self.match_threshold, class_agnostic=self.class_agnostic,
                                 validate=False, pairs=pairs)


#: On a CPU, the pixels of the windows (tiles, crops, the full-frame pass) one model call gets when the caller
#: leaves the batch size to the core (`batch_size=None`): two 640 x 640 tiles. A call of many tiles is slower per
#: pixel there, because each layer's activations of the whole batch no longer stay in the caches: on this project's
#: 2-core CPU a 4K frame's 32 tiles run 1.35-1.6x faster through `SlicedDetector` in calls of one or two tiles
#: than of eight (`python -m benchmarks.bench_detector --batches 8 2 1`, README "Detector speed").
CPU_BATCH_PIXELS = 2 * 640 * 640
#: Windows per model call on a GPU or another accelerator when the caller leaves it to the core.
ACCELERATOR_BATCH_SIZE = 8


def windows_per_call(batch_size: Optional[int], window: Tuple[int, int], device: Union[str, torch.device],
                     model: Any = None) -> int:
    """How many windows of `window` = (h, w) pixels go into one model call.

    Args:
        batch_size: the caller's number (returned as it is), or None: the model's fixed batch when it has one
            (an int `fixed_batch`, as the exported runners of a static batch do: fewer windows would be padded to
            it, so it costs the same), else on a CPU as many as fit in `CPU_BATCH_PIXELS` (at least one), on any
            other device `ACCELERATOR_BATCH_SIZE`.
        window: (h, w) of the windows, positive.
        device: where the model runs.
        model: the model that will be called (None: none known).
    """
    if batch_size is not None:
        return check_int("batch_size", batch_size, minimum=1, what="None or a positive int")
    fixed = getattr(model, "fixed_batch", None)
    if is_int(fixed) and fixed >= 1:
        return int(fixed)
    if torch.device(device).type != "cpu":
        return ACCELERATOR_BATCH_SIZE
    h, w = (check_int("window", int(v), minimum=1) for v in window)
    return max(1, CPU_BATCH_PIXELS // (h * w))


def run_model(model: Callable[[List[Tensor]], List[Mapping[str, Tensor]]], inputs: Sequence[Tensor]) -> Detections:
    """One model call on a list of inputs -> their boxes, flat, with the index of the input of each box.

    Args:
        model: a torchvision-style detector (module docstring).
        inputs: Tensor[3, h, w] each, on the model's device.

    Returns:
        `Detections` in input pixels, `image` = position of the input in `inputs`, on the first input's device.
    """
    return flatten_outputs(model(list(inputs)), inputs[0].device)


def flatten_outputs(outs: Sequence[Mapping[str, Tensor]], device: Union[str, torch.device]) -> Detections:
    """A torchvision-style detector's output dicts (one per input, perhaps of several calls) -> `Detections` on
    `device`, `image` = position of the dict in `outs`."""
    sizes = [int(o["boxes"].shape[0]) for o in outs]
    device = torch.device(device)

    # one conversion of each concatenation (outputs on another device, e.g. a runtime's CPU tensors for CUDA
    # inputs, are moved first; torch.cat promotes mixed dtypes)
    def field(key: str, shape: Tuple[int, ...], dtype: torch.dtype) -> Tensor:
        parts = [o[key] if o[key].device == device else o[key].to(device) for o in outs]
        return torch.cat([p.reshape(shape) for p in parts]).to(dtype)

    boxes = field("boxes", (-1, 4), torch.float32)
    scores = field("scores", (-1,), torch.float32)
    labels = field("labels", (-1,), torch.int64)
    counts = torch.tensor(sizes, device=device)
    index = torch.repeat_interleave(torch.arange(len(outs), device=device), counts, output_size=sum(sizes))
    return Detections(boxes, scores, labels, index)


def to_frames(dets: Detections, windows: Tensor, image_index: Tensor) -> Detections:
    """Window-local detections (`image` = the window's position in `windows`) -> frame pixels: each box shifted by
    its window's top-left corner (`maritime_sod.tiling.grid.shift_boxes`) and clipped to its window (a model
    returning boxes outside its input is not trusted); `image` = the frame index, `window` = the window.

    Args:
        dets: `Detections` of the windows (`run_model`, `flatten_outputs`).
        windows (LongTensor[n, 4]): x1, y1, x2, y2 of each window in its frame, on the detections' device.
        image_index (LongTensor[n]): the frame of each window.
    """
    win = windows.to(dets.boxes.dtype).index_select(0, dets.image)  # converted per window, not per box
    boxes = clip_to_windows(shift_boxes(dets.boxes, win[:, :2]), win)
    return Detections(boxes, dets.scores, dets.labels, image_index.index_select(0, dets.image), win)


def detect_windows(model: Callable, inputs: Sequence[Tensor], windows: Tensor, image_index: Tensor) -> Detections:
    """The model on a batch of windows (tiles or crops) of frames; boxes mapped to frame pixels (`to_frames`).

    Args:
        model: a torchvision-style detector.
        inputs: the window pixels, Tensor[3, h, w] each (views or gathered crops), one per window.
        windows (LongTensor[n, 4]): x1, y1, x2, y2 of each window in its frame, on the inputs' device.
        image_index (LongTensor[n]): the frame of each window.

    Returns:
        `Detections` in frame pixels, `image` = the frame index.
    """
    return to_frames(run_model(model, inputs), windows, image_index)


def detect_tiles(model: Callable, images: Sequence[Tensor], tile_size: Union[int, Tuple[int, int]] = 640,
                 overlap: Union[float, int] = 0.2, batch_size: Optional[int] = None, max_stretch: float = 0.0,
                 max_tile_side: Optional[int] = None) -> Detections:
    """The model on the tiles of `images` (`maritime_sod.tiling.grid.iter_tile_views`: zero-copy views, batches of
    `batch_size` tiles across images, None: `windows_per_call` of each tile size; the model normalises and batches
    its inputs anyway, so a gather into a tile tensor first would only add a copy of every pixel). Each frame is cut
    with the tile size of `maritime_sod.tiling.grid.planned_tile_size`: `tile_size`, or with `max_stretch` > 0 tiles
    up to that share larger where that saves a row or column (`fit_tile_size`), or with `max_tile_side` the fewest
    tiles of at most that side (`cover_tile_size`: one input when the frame fits), the overlap in pixels kept;
    frames of one size are batched together. A tile larger than `tile_size` keeps as many boxes per tile area as a
    `tile_size` one: the model's per-input cap (`INPUT_CAPS`: torchvision's `detections_per_img`, where present)
    grows with its area for that call. Returns `Detections` in frame pixels."""
    device = images[0].device
    images = list(images)
    pixels = overlap_pixels(tile_size, overlap)
    th0, tw0 = planned_tile_size(1, 1, tile_size, overlap)
    planned: Dict[Tuple[int, int], List[int]] = {}
    for i, im in enumerate(images):
        # the tile cap is checked on the fixed grid (a fitted one has fewer tiles), so its error names the tile
        # size and overlap as given
        check_tile_count(int(im.shape[-2]), int(im.shape[-1]), tile_size, overlap)
        size = planned_tile_size(int(im.shape[-2]), int(im.shape[-1]), tile_size, overlap, max_stretch, max_tile_side)
        planned.setdefault(size, []).append(i)
    outs, windows, frames = [], [], []  # the model per batch; the boxes of all batches mapped back at once
    for (th, tw), members in planned.items():
        index = None if len(members) == len(images) else torch.tensor(members, dtype=torch.int64, device=device)
        with scaled_input_caps(model, th * tw / float(th0 * tw0)):
            for batch in iter_tile_views([images[i] for i in members], tile_size=(th, tw), overlap=pixels,
                                         batch_size=windows_per_call(batch_size, (th, tw), device, model)):
                outs.extend(model(list(batch.tiles)))
                windows.append(batch.windows)
                frames.append(batch.image_index if index is None else index[batch.image_index])
    if not outs:
        return Detections.empty(device)
    return to_frames(flatten_outputs(outs, device), torch.cat(windows), torch.cat(frames))


#: Per-input caps of torchvision's detectors that `scaled_input_caps` grows with a tile's area: the boxes kept per
#: input after its NMS. The candidates kept per level before the NMS (`topk_candidates`, the best-scoring ones)
#: are not grown: more of them make the model's NMS slower, and a frame's best 1000 per level hold its objects.
INPUT_CAPS = ("detections_per_img",)


@contextmanager
def scaled_input_caps(model: Any, factor: float) -> Iterator[None]:
    """Within the block, the model's per-input caps (`INPUT_CAPS`, the ones it has as int attributes) are
    `ceil(factor * cap)`; restored on exit (also on an error). `factor <= 1` changes nothing."""
    saved = {name: getattr(model, name) for name in INPUT_CAPS if is_int(getattr(model, name, None))}
    if factor <= 1.0 or not saved:
        yield
        return
    try:
        for name, cap in saved.items():
            setattr(model, name, int(math.ceil(factor * cap)))
        yield
    finally:
        for name, cap in saved.items():
            setattr(model, name, cap)


def detect_resized(model: Callable, images: Sequence[Tensor], tile_size: Union[int, Tuple[int, int]] = 640,
                   batch_size: Optional[int] = None) -> Detections:
    """The full-frame pass: the model on each frame resized to the tile size (longest side = the tile's longest
    side, aspect ratio kept; the common tools' "standard prediction"), boxes mapped back to frame pixels. Frames
    that fit in one tile are skipped (their one tile is the whole frame already). `batch_size`: frames per model
    call (None: `windows_per_call` of a tile x tile window)."""
    device = images[0].device
    tile = tile_size if isinstance(tile_size, int) else max(tile_size)
    batch_size = windows_per_call(batch_size, (tile, tile), device, model)
    big = [i for i, im in enumerate(images) if max(im.shape[-2:]) > tile]
    parts = []
    for start in range(0, len(big), batch_size):
        chunk = big[start:start + batch_size]
        small, factors = [], []
        for i in chunk:
            h, w = images[i].shape[-2:]
            f = tile / max(h, w)
            resized, scale = resize_image(images[i], (max(1, round(h * f)), max(1, round(w * f))))
            small.append(resized)
            factors.append(scale.flip(0).repeat(2))  # (sy, sx) -> (sx, sy, sx, sy)
        dets = run_model(model, small)
        boxes = dets.boxes / torch.stack(factors)[dets.image]
        frames = torch.tensor([[0, 0, images[i].shape[-1], images[i].shape[-2]] for i in chunk],
                              dtype=boxes.dtype, device=device)  # the window of the pass is the whole frame
        parts.append(Detections(boxes, dets.scores, dets.labels, torch.tensor(chunk, device=device)[dets.image],
                                frames[dets.image]))
    return Detections.cat(parts, device)


def iter_window_batches(extract: Callable[[int, Tensor, Tensor], None], windows: Tensor, image_index: Sequence[int],
                        batch_size: int, shape: Tuple[int, int, int], device: torch.device
                        ) -> Iterator[Tuple[Tensor, Tensor, Tensor]]:
    """Batches of planned windows (e.g. crops of several frames) gathered into one tensor each.

    Args:
        extract: `extract(image, windows, out)` writes the pixels of `windows` (LongTensor[k, 4], CPU) of frame
            `image` into `out` (Tensor[k, C, h, w]); called once per frame segment of a batch (e.g.
            `maritime_sod.tiling.grid.gather_windows` or `maritime_sod.tiling.crops.crop_and_resize`).
        windows (LongTensor[N, 4]): all windows, grouped by frame, on the CPU.
        image_index: the frame of each window (N ints, grouped).
        batch_size: windows per batch.
        shape: `(C, h, w)` of a window.
        device: where the batches live.

    Yields:
        `(pixels Tensor[n, C, h, w] float32, windows LongTensor[n, 4], image_index LongTensor[n])` on `device`.
    """
    n = len(image_index)
    for g0 in range(0, n, batch_size):
        g1 = min(g0 + batch_size, n)
        batch = torch.empty((g1 - g0, *shape), dtype=torch.float32, device=device)
        k = g0
        while k < g1:  # one extraction per frame segment of the batch
            e = k
            while e < g1 and image_index[e] == image_index[k]:
                e += 1
            extract(image_index[k], windows[k:e], batch[k - g0:e - g0])
            k = e
        yield batch, windows[g0:g1].to(device), torch.tensor(image_index[g0:g1], dtype=torch.int64, device=device)


# ---------------------------------------------------------------------------------------------------------------
# 5. Merge per image
# ---------------------------------------------------------------------------------------------------------------


def merge_per_image(dets: Detections, sizes: Sequence[Tuple[int, int]], spec: MergeSpec,
                    score_threshold: Optional[float] = None, fragments: Optional[FragmentFilter] = None
                    ) -> List[Result]:
    """Flat detections -> one merged dict per frame.

    Every box is clipped to its frame (`sizes[image]`, `(height, width)`), boxes that become empty and scores
    below `score_threshold` are dropped, with `fragments` (a `maritime_sod.tiling.fragments.FragmentFilter`) the
    fragments of larger objects cut by their window's edge are dropped (needs `dets.window`; ignored without
    it), and each frame's boxes are merged by `spec`.

    Returns:
        `len(sizes)` dicts of `boxes` (Tensor[K, 4]), `scores` (Tensor[K]), `labels` (LongTensor[K]).
    """
    n = len(sizes)
    device = dets.boxes.device
    if len(dets):
        frame = torch.tensor([[0, 0, w, h] for h, w in sizes], dtype=dets.boxes.dtype, device=device)
        # one frame: its window broadcasts (no per-box gather)
        boxes = clip_to_windows(dets.boxes, frame[0] if n == 1 else frame.index_select(0, dets.image))
        keep = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        if score_threshold is not None:
            keep &= dets.scores >= score_threshold
        dets = Detections(boxes, dets.scores, dets.labels, dets.image, dets.window).select(keep)
    if n > 1 and len(dets):
        order = torch.sort(dets.image, stable=True)[1]
        dets = dets.select(order)
        counts = torch.bincount(dets.image, minlength=n).tolist()  # one host sync per call
    else:
        counts = [len(dets)] if n == 1 else [0] * n
    results = []
    start = 0
    for c in counts:
        b, s, l = dets.boxes[start:start + c], dets.scores[start:start + c], dets.labels[start:start + c]
        pairs = None
        if fragments is not None and dets.window is not None and c > 1:
            h, w = sizes[len(results)]
            # one candidate search for both passes when the merge can use it (the fragment filter's pairs are
            # class-agnostic, a superset of a class-aware merge's)
            pairs = candidate_pairs(b) if spec.takes_pairs else None
            keep = fragments(b, s, dets.window[start:start + c], h, w, pairs=pairs)
            if pairs is not None:
                pairs = restrict_pairs(pairs, keep)
            idx = keep.nonzero().squeeze(1)
            b, s, l = b.index_select(0, idx), s.index_select(0, idx), l.index_select(0, idx)
        b, s, l = spec(b, s, l, pairs=pairs)
        results.append({"boxes": b, "scores": s, "labels": l})
        start += c
    return results


# ---------------------------------------------------------------------------------------------------------------
# 2. / 6. Scale and map back
# ---------------------------------------------------------------------------------------------------------------


def size_scale(size: Tuple[int, int], target: Tuple[int, int], device: Union[str, torch.device, None] = None
               ) -> Tensor:
    """`(sy, sx) = (new_h / H, new_w / W)` float32, as `resize_image` returns it for that resize."""
    return torch.tensor([target[0] / size[0], target[1] / size[1]], dtype=torch.float32, device=device)


def rescale(images: Sequence[Tensor], sizes: Sequence[Tuple[int, int]]) -> Tuple[List[Tensor], List[Optional[Tensor]]]:
    """Resize each frame to its target size and make it float.

    Args:
        images: Tensor[3, H, W] float in [0, 1], or uint8 (CPU; converted after the resize, on the smaller
            frame).
        sizes: `(new_h, new_w)` per frame.

    Returns:
        (float frames Tensor[3, new_h, new_w], scales): `scale` is `resize_image`'s `(sy, sx)`, None for a frame
        kept at its size (the frame itself is returned then, converted if uint8).
    """
    scaled, scales = [], []
    for img, size in zip(images, sizes):
        if tuple(size) == tuple(img.shape[-2:]):
            out, scale = img, None
        else:
            out, scale = resize_image(img, size)
        scaled.append(to_float_image(out) if out.dtype == torch.uint8 else out)
        scales.append(scale)
    return scaled, scales


def unscale_results(results: Sequence[Result], scales: Sequence[Optional[Tensor]],
                    sizes: Sequence[Tuple[int, int]]) -> List[Result]:
    """Boxes of resized frames mapped back to the original frames (`unscale_boxes` with the resize's exact
    factors, then clipped to the original `(height, width)`); a None scale leaves a result as it is."""
    out = []
    for res, scale, (h, w) in zip(results, scales, sizes):
        if scale is None:
            out.append(dict(res))
            continue
        out.append({**res, "boxes": clip_boxes(unscale_boxes(res["boxes"], scale, validate=False), h, w)})
    return out


def apply_size_prior(results: Sequence[Result], geometry: Sequence[Tuple[Any, Any, Any]],
                     sizes: Sequence[Tuple[int, int]], prior: Any) -> List[Result]:
    """The metric size prior (`maritime_sod.models.SizePrior`) on every frame whose altitude and camera are known
    (GSD at each box from `geometry[i] = (altitude_m, camera, gimbal_pitch)`); other frames pass unchanged."""
    if prior is None:
        return list(results)
    from .size_prior import frame_box_gsd

    out = []
    for res, (alt, cam, pitch), (h, w) in zip(results, geometry, sizes):
        if alt is not None and cam is not None:
            res = prior.apply(res, frame_box_gsd(res["boxes"], h, w, cam, alt, pitch))
        out.append(res)
    return out


# ---------------------------------------------------------------------------------------------------------------
# Constructor arguments shared by the altitude-aware pipelines
# ---------------------------------------------------------------------------------------------------------------


def resolve_policy(policy: Any) -> Any:
    """`policy` argument -> a ScalePolicy (None: `dss_policy("dss_v2")`; a name: `dss_policy(name)`)."""
    from ..tiling.scaling import dss_policy

    if policy is None:
        policy = dss_policy("dss_v2")
    elif isinstance(policy, str):
        policy = dss_policy(policy)
    if not hasattr(policy, "target_size"):
        raise ValueError(f"policy: expected None, a policy name or a ScalePolicy, got {type(policy).__name__}")
    return policy


def resolve_camera_arg(camera: Any) -> Any:
    """`camera` argument -> a Camera or None (a preset name is looked up)."""
    from ..tiling.camera import Camera, get_camera

    if isinstance(camera, str):
        return get_camera(camera)
    if camera is not None and not isinstance(camera, Camera):
        raise ValueError(f"camera: expected None, a preset name or a Camera, got {type(camera).__name__}")
    return camera


def resolve_size_prior(size_prior: Any) -> Any:
    """`size_prior` argument -> a SizePrior or None ("default": `SizePrior()`)."""
    from .size_prior import SizePrior

    if isinstance(size_prior, str) and size_prior == "default":
        return SizePrior()
    if size_prior is not None and not isinstance(size_prior, SizePrior):
        raise ValueError(f"size_prior: expected 'default', None or a SizePrior, got {size_prior!r}")
    return size_prior


# ---------------------------------------------------------------------------------------------------------------
# Helpers of multi-stage pipelines
# ---------------------------------------------------------------------------------------------------------------


class LazyFrames:
    """The frames of one call, converted only when a step needs them (each at most once).

    Args:
        images: Tensor[3, H, W] float, or uint8 on a CPU (`images_for_resize`).
        targets: the scaled size `(new_h, new_w)` of each frame.

    `full(i)`: frame `i` as float at its own size; `scaled(i)`: as float at its target size (resized from the
    given pixels, so a uint8 frame is resized before its float copy is made).
    """

    def __init__(self, images: List[Tensor], targets: List[Tuple[int, int]]) -> None:
        self.images, self.targets = images, targets
        self._float: Dict[int, Tensor] = {}
        self._scaled: Dict[int, Tensor] = {}

    def full(self, i: int) -> Tensor:
        if i not in self._float:
            im = self.images[i]
            self._float[i] = im if im.is_floating_point() else to_float_image(im)
        return self._float[i]

    def scaled(self, i: int) -> Tensor:
        if i not in self._scaled:
            im = self.images[i]
            out = im if tuple(im.shape[-2:]) == self.targets[i] else resize_image(im, self.targets[i])[0]
            self._scaled[i] = out if out.is_floating_point() else to_float_image(out)
        return self._scaled[i]


class StageTimer:
    """Seconds per named stage, summed over `with timer("name"):` blocks (CUDA synchronised at both ends, so a
    stage's kernels are counted in it); `totals` starts with `keys` at 0. Blocks may nest (a model call inside a
    detector stage is counted in both)."""

    def __init__(self, device: torch.device, keys: Sequence[str] = ("proposer_s", "detector_s", "model_s")) -> None:
        self.sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        self.totals: Dict[str, float] = {k: 0.0 for k in keys}

    @contextmanager
    def __call__(self, key: str) -> Iterator[None]:
        self.sync()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.sync()
            self.totals[key] = self.totals.get(key, 0.0) + time.perf_counter() - t0

"""Framework overhead of sliced inference around the detector: what a `SlicedDetector` call costs besides the model.

A 3840x2160 float32 frame in [0, 1] is cut into 640-px tiles at 20 % overlap (32 tiles). A near-free stand-in
detector (an `nn.Module` returning K pre-generated random boxes per tile; its own time is measured and excluded)
stands in for the model; the boxes are shifted to frame coordinates, clipped and merged with greedy NMM (IoS 0.5,
class-aware). Reported: milliseconds per frame (median over repeats), all variants of one K run round-robin in
one process so that background load hits them alike:

* `SlicedDetector`: `SlicedDetector(stand_in, 640, 0.2, batch_size, merge="greedy_nmm", match_metric="ios")` called
  on the float frame, exactly what a user calls (input conversion, the default float range check of
  `to_float_image` on a row sample, and the default fragment filter of `maritime_sod.tiling.fragments` included);
* `SlicedDetector validate=False`: the same with the range check skipped (`validate=False`, for frames known to be
  in [0, 1]);
* `SlicedDetector fragments=False`: the defaults without the fragment filter: the same work as the common tools'
  loop, which has no such filter (its output equals the naive loop's);
* `naive`: a per-tile loop with per-box Python objects and a keeper-by-keeper merge, as the common tools do (the
  per-image overhead they add around the same stand-in model), at K = 100;
* slicer variants (`float32`, `float32+buffer`, `uint8`, `uint8+buffer`: `iter_tile_batches` gathering tiles into
  one tensor per batch, fresh or into a reused buffer; `float32 views`: `iter_tile_views`) with the same shift and
  merge written out, to compare the slicers.

`ratio_naive` in the JSON is the naive time over each SlicedDetector variant's at K = 100.

Also timed (``conversions`` in the JSON): ``resize_image`` of the 3840x2160 frame to 2304x1296 (a DSS size) in
float32, in uint8 (channels-first memory) and in uint8 as ``load_image`` returns a colour file (a channels-first
view of channels-last memory), and ``to_float_image`` of the uint8 frame.

Run: ``python -m benchmarks.bench_overhead [--k 20 100 300] [--device cpu] [--repeat 15] [--naive-repeat 3]
[--threads N]``. Other CPU jobs on the machine inflate every figure: check the load averages stored in the JSON.
Writes ``benchmarks/results/bench_overhead.json`` (machine info, command, figures) and prints a markdown table.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List

import torch

from torch import nn

from benchmarks._common import machine_info, median_seconds
from maritime_sod.models import SlicedDetector
from maritime_sod.outputs import atomic_write_json
from maritime_sod.tiling import greedy_nmm, iter_tile_batches, iter_tile_views, shift_boxes, tile_grid

HEIGHT, WIDTH, TILE, OVERLAP = 2160, 3840, 640, 0.2
RESULTS = Path(__file__).parent / "results" / "bench_overhead.json"


def make_predictions(num_tiles: int, k: int, seed: int, device: torch.device) -> List[Dict[str, torch.Tensor]]:
    """K random tile-local boxes per tile (sides 8-64 px, scores U(0, 1), labels 1..5), torchvision format."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(num_tiles):
        wh = 8 + torch.rand(k, 2, generator=g) * 56
        xy = torch.rand(k, 2, generator=g) * (TILE - wh)
        out.append(
            {
                "boxes": torch.cat((xy, xy + wh), dim=1).to(device),
                "scores": torch.rand(k, generator=g).to(device),
                "labels": torch.randint(1, 6, (k,), generator=g).to(device),
            }
        )
    return out


class StandIn:
    """Near-free detector: returns the pre-generated predictions of the next tiles (a list lookup)."""

    def __init__(self, predictions: List[Dict[str, torch.Tensor]]):
        self.predictions = predictions
        self.next = 0

    def __call__(self, tiles) -> List[Dict[str, torch.Tensor]]:
        n = len(tiles)  # a Tensor[n, C, h, w] or a list of n views
        out = self.predictions[self.next : self.next + n]
        self.next = (self.next + n) % len(self.predictions)
        return out


class StandInModel(nn.Module):
    """`StandIn` as a torchvision-style `nn.Module` (what `SlicedDetector` takes) that times its own calls."""

    def __init__(self, predictions: List[Dict[str, torch.Tensor]]):
        super().__init__()
        self.stand_in = StandIn(predictions)
        self.seconds = 0.0

    def forward(self, tiles) -> List[Dict[str, torch.Tensor]]:
        t = time.perf_counter()
        out = self.stand_in(tiles)
        self.seconds += time.perf_counter() - t
        return out


def sliced_detector_run(detector: SlicedDetector, image: torch.Tensor) -> Dict[str, float]:
    """One `SlicedDetector` call on `image`; ms of the call minus the stand-in model's own time, box counts."""
    model = detector.model
    sync(image.device)
    model.seconds = 0.0
    t0 = time.perf_counter()
    (result,) = detector([image])
    sync(image.device)
    total = time.perf_counter() - t0
    boxes_in = sum(int(p["boxes"].shape[0]) for p in model.stand_in.predictions)
    return {"total": (total - model.seconds) * 1e3, "model_excluded": model.seconds * 1e3, "boxes_in": boxes_in,
            "boxes_out": int(result["boxes"].shape[0])}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def fast_pipeline(
    image: torch.Tensor, detector: StandIn, batch_size: int, buffer: torch.Tensor | str | None
) -> Dict[str, float]:
    """A slicer variant with the shift and merge written out; returns stage times in ms (extraction, shift,
    merge) and box counts.

    ``buffer``: None (fresh tile tensors), a reused Tensor, or ``"views"`` (:func:`iter_tile_views`)."""
    device = image.device
    t_extract = t_shift = 0.0
    boxes, scores, labels = [], [], []
    t0 = time.perf_counter()
    if isinstance(buffer, str):
        it = iter_tile_views(image, TILE, OVERLAP, batch_size=batch_size)
    else:
        it = iter_tile_batches(image, TILE, OVERLAP, batch_size=batch_size, buffer=buffer)
    while True:
        try:
            batch = next(it)
        except StopIteration:
            break
        sync(device)
        t1 = time.perf_counter()
        t_extract += t1 - t0
        preds = detector(batch.tiles)
        t2 = time.perf_counter()  # stand-in cost excluded
        counts = torch.tensor([len(p["boxes"]) for p in preds], device=device)
        off = torch.repeat_interleave(batch.offsets, counts, dim=0)
        boxes.append(shift_boxes(torch.cat([p["boxes"] for p in preds]), off))
        scores.append(torch.cat([p["scores"] for p in preds]))
        labels.append(torch.cat([p["labels"] for p in preds]))
        sync(device)
        t0 = time.perf_counter()
        t_shift += t0 - t2
    t3 = time.perf_counter()
    b, s, l = torch.cat(boxes), torch.cat(scores), torch.cat(labels)
    mb, ms, ml = greedy_nmm(b, s, l, threshold=0.5, metric="ios")
    sync(device)
    t4 = time.perf_counter()
    t_shift += t3 - t0
    return {
        "extract": t_extract * 1e3,
        "shift": t_shift * 1e3,
        "merge": (t4 - t3) * 1e3,
        "total": (t_extract + t_shift + t4 - t3) * 1e3,
        "boxes_in": int(b.shape[0]),
        "boxes_out": int(mb.shape[0]),
    }


# ----------------------------------------------------------------------------------------------- naive baseline
@dataclass
class ObjectPrediction:
    """Per-box Python object, as the common tools keep predictions."""

    bbox: List[float]
    score: float
    category: int

    def shifted(self, dx: float, dy: float) -> "ObjectPrediction":
        x1, y1, x2, y2 = self.bbox
        return ObjectPrediction([x1 + dx, y1 + dy, x2 + dx, y2 + dy], self.score, self.category)


def _naive_greedy_nmm(preds: torch.Tensor, threshold: float) -> Dict[int, List[int]]:
    """Keeper-by-keeper greedy NMM on a (N, 6) tensor (x1, y1, x2, y2, score, label), one class."""
    x1, y1, x2, y2, scores = preds[:, 0], preds[:, 1], preds[:, 2], preds[:, 3], preds[:, 4]
    areas = (x2 - x1) * (y2 - y1)
    order = scores.argsort()
    keep_to_merge: Dict[int, List[int]] = {}
    while len(order) > 0:
        idx = order[-1]
        order = order[:-1]
        if len(order) == 0:
            keep_to_merge[idx.tolist()] = []
            break
        xx1 = torch.max(x1[order], x1[idx])
        yy1 = torch.max(y1[order], y1[idx])
        xx2 = torch.min(x2[order], x2[idx])
        yy2 = torch.min(y2[order], y2[idx])
        inter = (xx2 - xx1).clamp(min=0) * (yy2 - yy1).clamp(min=0)
        ios = inter / torch.min(areas[order], areas[idx])
        mask = ios < threshold
        matched = order[(~mask).nonzero().flatten()].flip(dims=(0,))
        unmatched = order[mask.nonzero().flatten()]
        order = unmatched[scores[unmatched].argsort()]
        keep_to_merge[idx.tolist()] = matched.tolist()
    return keep_to_merge


def naive_pipeline(image: torch.Tensor, detector: StandIn) -> Dict[str, float]:
    """Per-tile loop, per-box Python objects, per-class keeper loop, pairwise Python merging."""
    device = image.device
    t_extract = 0.0
    objects: List[ObjectPrediction] = []
    t_start = time.perf_counter()
    for x1, y1, x2, y2 in tile_grid(HEIGHT, WIDTH, TILE, OVERLAP).tolist():
        t0 = time.perf_counter()
        tile = image[:, y1:y2, x1:x2].contiguous()[None]
        sync(device)
        t_extract += time.perf_counter() - t0
        (pred,) = detector(tile)
        for box, score, label in zip(pred["boxes"].tolist(), pred["scores"].tolist(), pred["labels"].tolist()):
            objects.append(ObjectPrediction(box, score, label).shifted(x1, y1))
    merged: List[ObjectPrediction] = []
    for category in sorted({o.category for o in objects}):
        group = [o for o in objects if o.category == category]
        table = torch.tensor([o.bbox + [o.score, o.category] for o in group])
        for keep, absorbed in _naive_greedy_nmm(table, 0.5).items():
            obj = group[keep]
            for j in absorbed:
                other = group[j]
                box = [
                    min(obj.bbox[0], other.bbox[0]),
                    min(obj.bbox[1], other.bbox[1]),
                    max(obj.bbox[2], other.bbox[2]),
                    max(obj.bbox[3], other.bbox[3]),
                ]
                obj = ObjectPrediction(box, max(obj.score, other.score), obj.category)
            merged.append(obj)
    total = (time.perf_counter() - t_start) * 1e3
    return {"extract": t_extract * 1e3, "total": total, "boxes_in": len(objects), "boxes_out": len(merged)}


# ------------------------------------------------------------------------------------------------------- driver
def _median(runs: List[Dict[str, float]], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def _row(k: int, name: str, runs: List[Dict[str, float]]) -> Dict[str, object]:
    """Median and min over runs; the stage split is the median of each stage."""
    has_stages = "merge" in runs[0]
    has_extract = "extract" in runs[0]
    return {
        "k": k,
        "variant": name,
        "ms_per_image": _median(runs, "total"),
        "ms_min": min(r["total"] for r in runs),
        "ms_max": max(r["total"] for r in runs),
        "extract_ms": _median(runs, "extract") if has_extract else None,
        "shift_ms": _median(runs, "shift") if has_stages else None,
        "merge_ms": _median(runs, "merge") if has_stages else None,
        "boxes_in": runs[0]["boxes_in"],
        "boxes_out": runs[0]["boxes_out"],
        "repeats": len(runs),
    }


def run(ks: List[int], device: torch.device, repeat: int, naive_repeat: int, batch_size: int,
        slicers: bool = True) -> Dict[str, object]:
    """All settings; the variants of one K run round-robin so that background load hits them alike."""
    g = torch.Generator().manual_seed(0)
    image_f = torch.rand(3, HEIGHT, WIDTH, generator=g).to(device)
    image_u8 = (image_f * 255).to(torch.uint8)
    num_tiles = int(tile_grid(HEIGHT, WIDTH, TILE, OVERLAP).shape[0])
    buf_f = image_f.new_empty((batch_size, 3, TILE, TILE))
    buf_u8 = image_u8.new_empty((batch_size, 3, TILE, TILE))
    variants = {
        "float32": (image_f, None),
        "float32+buffer": (image_f, buf_f),
        "float32 views": (image_f, "views"),
        "uint8": (image_u8, None),
        "uint8+buffer": (image_u8, buf_u8),
    } if slicers else {}
    rows = []
    ratios: Dict[str, float] = {}
    for k in ks:
        predictions = make_predictions(num_tiles, k, seed=k, device=device)
        detector = StandIn(predictions)
        sliced = {name: SlicedDetector(StandInModel(predictions), tile_size=TILE, overlap=OVERLAP,
                                       batch_size=batch_size, merge="greedy_nmm", match_metric="ios",
                                       match_threshold=0.5, validate=validate, fragments=fragments)
                  for name, validate, fragments in (
                      ("SlicedDetector", True, "default"),
                      ("SlicedDetector validate=False", False, "default"),
                      ("SlicedDetector fragments=False", True, False))}
        runs: Dict[str, List[Dict[str, float]]] = {name: [] for name in list(sliced) + list(variants)}
        for name, det in sliced.items():
            sliced_detector_run(det, image_f)  # warm-up
        for name, (image, buffer) in variants.items():
            fast_pipeline(image, detector, batch_size, buffer)  # warm-up
        naive_runs: List[Dict[str, float]] = []
        for r in range(repeat):
            for name, det in sliced.items():
                runs[name].append(sliced_detector_run(det, image_f))
            for name, (image, buffer) in variants.items():
                runs[name].append(fast_pipeline(image, detector, batch_size, buffer))
            if k == 100 and r < naive_repeat:  # the naive baseline interleaved with the others
                naive_runs.append(naive_pipeline(image_f, detector))
        rows += [_row(k, name, r) for name, r in runs.items()]
        if naive_runs:
            rows.append(_row(k, "naive", naive_runs))
            naive_ms = _median(naive_runs, "total")
            ratios = {name: naive_ms / _median(runs[name], "total") for name in sliced}
    return {"rows": rows, "num_tiles": num_tiles, "ratio_naive": ratios}


def time_conversions(device: torch.device, repeat: int) -> Dict[str, float]:
    """Median ms of resizing the frame to a DSS size (float32 vs uint8) and of converting uint8 to float."""
    from maritime_sod.data.image import to_float_image
    from maritime_sod.tiling import resize_image

    g = torch.Generator().manual_seed(1)
    image_u8 = (torch.rand(3, HEIGHT, WIDTH, generator=g) * 255).to(torch.uint8).to(device)
    image_f = to_float_image(image_u8)
    # the memory `load_image(dtype=uint8)` and the video reader give a colour frame: a channels-first view of the
    # decoded channels-last pixels (`maritime_sod.data.image.rgb_hwc_to_chw`)
    image_cl = image_u8.permute(1, 2, 0).contiguous().permute(2, 0, 1)
    jobs = {"resize_float32": lambda: resize_image(image_f, (1296, 2304)),
            "resize_uint8": lambda: resize_image(image_u8, (1296, 2304)),
            "resize_uint8_channels_last": lambda: resize_image(image_cl, (1296, 2304)),
            "to_float_image_uint8": lambda: to_float_image(image_u8)}
    return {name: round(1000 * median_seconds(job, device, repeat, warmup=1), 1) for name, job in jobs.items()}


def markdown(rows: List[Dict[str, object]]) -> str:
    def f(v):
        return "—" if v is None else f"{v:.1f}"

    lines = [
        "| K | variant | ms/image (median) | min–max | extract | shift | merge | boxes in → out |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['k']} | {r['variant']} | {f(r['ms_per_image'])} | {f(r['ms_min'])}–{f(r['ms_max'])} | "
            f"{f(r['extract_ms'])} | {f(r['shift_ms'])} | {f(r['merge_ms'])} | {r['boxes_in']} → {r['boxes_out']} |"
        )
    return "\n".join(lines)


def main(argv: List[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_overhead", description=__doc__.split("\n")[0])
    parser.add_argument("--k", type=int, nargs="+", default=[20, 100, 300], help="boxes per tile")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeat", type=int, default=15, help="timed runs per setting (median reported)")
    parser.add_argument("--naive-repeat", type=int, default=3, help="runs of the naive baseline at K=100 (0: skip)")
    parser.add_argument("--batch-size", type=int, default=8, help="tiles per batch")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--no-slicers", action="store_true",
                        help="time only SlicedDetector and the naive baseline (skip the slicer variants)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output path")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    load_before = os.getloadavg()
    result = run(args.k, device, args.repeat, args.naive_repeat, args.batch_size, slicers=not args.no_slicers)
    conversions = time_conversions(device, args.repeat)
    print("conversions (ms per 3840x2160 frame): " + ", ".join(f"{k} {v}" for k, v in conversions.items()))
    load_after = os.getloadavg()
    table = markdown(result["rows"])
    print(table)
    for name, ratio in result["ratio_naive"].items():
        print(f"naive / {name} at K=100: {ratio:.1f}x")
    payload = {
        "command": "python -m benchmarks.bench_overhead " + " ".join(argv if argv is not None else sys.argv[1:]),
        "setup": {
            "image": f"{WIDTH}x{HEIGHT}",
            "tile": TILE,
            "overlap": OVERLAP,
            "tiles": result["num_tiles"],
            "batch_size": args.batch_size,
            "merge": "greedy_nmm, IoS 0.5, class-aware",
            "device": str(device),
            "timed": "SlicedDetector call (or the slicer variants' extraction + shifting + merging); stand-in "
                     "detector excluded",
        },
        "machine": machine_info(),
        "load_average_1m": {"before": load_before[0], "after": load_after[0]},
        "results": result["rows"],
        "ratio_naive": result["ratio_naive"],
        "conversions_ms": conversions,
        "markdown": table,
    }
    atomic_write_json(args.out, payload, indent=2)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

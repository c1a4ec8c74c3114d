"""Overhead of sliced inference around the detector: tile extraction + shifting + greedy NMM.

A 3840x2160 image is cut into 640-px tiles at 20 % overlap (32 tiles). A near-free stand-in detector returns
K random boxes per tile (pre-generated, so its own cost is excluded); the pipeline shifts them to image
coordinates and merges them with greedy NMM (IoS 0.5, class-aware). Reported: milliseconds per image (median
over repeats) for

* ``float32``: float image, a fresh tensor per tile batch (the library default);
* ``float32+buffer``: float image, ``iter_tile_batches(..., buffer=buf)`` with one buffer kept across images;
* ``float32 views``: float image, ``iter_tile_views`` (zero-copy views, what ``SlicedDetector`` passes to a
  torchvision-style model, whose own transform then normalises and batches them);
* ``uint8`` / ``uint8+buffer``: the decoded 8-bit frame is tiled (the detector converts each batch to float
  itself, as torchvision detectors normalise their input anyway);
* ``naive``: a per-tile loop with per-box Python objects and a keeper-by-keeper merge, as common tools do.

Also timed (``conversions`` in the JSON): ``resize_image`` of the 3840x2160 frame to 2304x1296 (a DSS size) in
float32 and in uint8, and ``to_float_image`` of the uint8 frame.

Run: ``python -m benchmarks.bench_overhead [--k 20 100 300] [--device cpu] [--repeat 15] [--naive-repeat 3]
[--threads N]``. Other CPU jobs on the machine inflate every figure: check the load averages stored in the JSON.
Writes ``benchmarks/results/bench_overhead.json`` (machine info, command, figures) and prints a markdown table.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List

import torch

from benchmarks._common import machine_info, median_seconds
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


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def fast_pipeline(
    image: torch.Tensor, detector: StandIn, batch_size: int, buffer: torch.Tensor | str | None
) -> Dict[str, float]:
    """The library path; returns stage times in ms (extraction, shift, merge) and box counts.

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
    return {
        "k": k,
        "variant": name,
        "ms_per_image": _median(runs, "total"),
        "ms_min": min(r["total"] for r in runs),
        "ms_max": max(r["total"] for r in runs),
        "extract_ms": _median(runs, "extract"),
        "shift_ms": _median(runs, "shift") if has_stages else None,
        "merge_ms": _median(runs, "merge") if has_stages else None,
        "boxes_in": runs[0]["boxes_in"],
        "boxes_out": runs[0]["boxes_out"],
        "repeats": len(runs),
    }


def run(ks: List[int], device: torch.device, repeat: int, naive_repeat: int, batch_size: int) -> Dict[str, object]:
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
    }
    rows = []
    for k in ks:
        detector = StandIn(make_predictions(num_tiles, k, seed=k, device=device))
        runs: Dict[str, List[Dict[str, float]]] = {name: [] for name in variants}
        for name, (image, buffer) in variants.items():
            fast_pipeline(image, detector, batch_size, buffer)  # warm-up
        for _ in range(repeat):
            for name, (image, buffer) in variants.items():
                runs[name].append(fast_pipeline(image, detector, batch_size, buffer))
        rows += [_row(k, name, r) for name, r in runs.items()]
        if naive_repeat > 0 and k == 100:
            rows.append(_row(k, "naive", [naive_pipeline(image_f, detector) for _ in range(naive_repeat)]))
    return {"rows": rows, "num_tiles": num_tiles}


def time_conversions(device: torch.device, repeat: int) -> Dict[str, float]:
    """Median ms of resizing the frame to a DSS size (float32 vs uint8) and of converting uint8 to float."""
    from maritime_sod.data.image import to_float_image
    from maritime_sod.tiling import resize_image

    g = torch.Generator().manual_seed(1)
    image_u8 = (torch.rand(3, HEIGHT, WIDTH, generator=g) * 255).to(torch.uint8).to(device)
    image_f = to_float_image(image_u8)
    jobs = {"resize_float32": lambda: resize_image(image_f, (1296, 2304)),
            "resize_uint8": lambda: resize_image(image_u8, (1296, 2304)),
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
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output path")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    load_before = os.getloadavg()
    result = run(args.k, device, args.repeat, args.naive_repeat, args.batch_size)
    conversions = time_conversions(device, args.repeat)
    print("conversions (ms per 3840x2160 frame): " + ", ".join(f"{k} {v}" for k, v in conversions.items()))
    load_after = os.getloadavg()
    table = markdown(result["rows"])
    print(table)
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
            "timed": "tile extraction + shifting + merging; stand-in detector excluded",
        },
        "machine": machine_info(),
        "load_average_1m": {"before": load_before[0], "after": load_after[0]},
        "results": result["rows"],
        "conversions_ms": conversions,
        "markdown": table,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

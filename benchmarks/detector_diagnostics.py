"""What limits the detector's AP: merging method, per-tile detection cap, class confusion, large objects.

The detector (shipped weights unless ``--weights``) runs once per test frame, sliced at native resolution
(640 px tiles, 20 % overlap, score >= 0.05, up to 300 detections per tile); its raw tile outputs are recorded and
replayed through :class:`maritime_sod.models.SlicedDetector` with each setting, so every figure scores the same
predictions:

* ``cap``: 300 vs 100 detections kept per tile (NMS/IoU 0.5 merge), AP and merge time per frame;
* ``merge``: NMS/IoU 0.5 vs greedy NMM/IoS 0.5 at score >= 0.05 and >= 0.4 (100 per tile);
* ``class_agnostic``: AP50 with every box and object relabelled as one class (is class confusion the loss?);
* ``ignore_larger_than``: AP50 with objects whose longer side exceeds 128 / 640 px set to COCO "ignore" (are
  objects larger than the tile overlap / the tile the loss?).

Run: ``python -m benchmarks.detector_diagnostics [--weights CKPT] [--coco ANN.json --images DIR] [--limit N]
[--threads N]``; default data: the synthetic benchmark test set of ``benchmarks.fps_vs_map``. Writes
``benchmarks/results/detector_diagnostics.json`` and prints a summary.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import torch
from torch import nn

from benchmarks._common import machine_info
from maritime_sod.data.coco import CocoDetection, load_coco, predictions_to_coco_results
from maritime_sod.eval import evaluate_coco
from maritime_sod.models import SlicedDetector, load_detector

RESULTS = Path(__file__).resolve().parent / "results" / "detector_diagnostics.json"
KEYS = ("AP", "AP50", "AP50_small", "AP50_medium", "AP50_large")


class Replay(nn.Module):
    """Runs ``model`` once and records its outputs; then replays them, keeping the first ``cap`` per tile."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.outputs: List[List[Dict[str, torch.Tensor]]] = []
        self.position: Optional[int] = None  # None: record
        self.cap = 300

    def forward(self, images):
        if self.position is None:
            out = self.model(images)
            self.outputs.append(out)
            return out
        out = self.outputs[self.position]
        self.position += 1
        return [{k: v[: self.cap] for k, v in d.items()} for d in out]

    def rewind(self, cap: int) -> "Replay":
        self.position, self.cap = 0, cap
        return self


def _scores(gt, preds) -> Dict[str, float]:
    m = evaluate_coco(gt, predictions_to_coco_results(preds))
    return {k: round(float(m[k]), 4) for k in KEYS}


def run(args: argparse.Namespace) -> dict:
    if args.coco:
        ann, image_dir = Path(args.coco), Path(args.images) if args.images else None
    else:
        from benchmarks.fps_vs_map import ensure_test_set

        ann, image_dir = ensure_test_set()
    model = load_detector(args.weights)
    model.score_thresh, model.detections_per_img = 0.05, 300
    dataset = CocoDetection(ann, image_dir=image_dir)
    n = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    images, replays = [], []
    with torch.inference_mode():
        for i in range(n):
            image, target, _ = dataset[i]
            replay = Replay(model)
            SlicedDetector(replay)([image])  # record the raw tile outputs
            images.append((int(target["image_id"]), image))
            replays.append(replay)
            print(f"[{i + 1}/{n}] recorded", file=sys.stderr)

    def merged(cap: int, **merge) -> tuple:
        preds, seconds = [], 0.0
        with torch.inference_mode():
            for (image_id, image), replay in zip(images, replays):
                sliced = SlicedDetector(replay.rewind(cap), **merge)
                t = time.perf_counter()
                out = sliced([image])[0]
                seconds += time.perf_counter() - t
                preds.append({"image_id": image_id, **out})
        return preds, 1000.0 * seconds / max(len(images), 1)

    gt = load_coco(ann)
    ids = {image_id for image_id, _ in images}
    gt = {**gt, "images": [im for im in gt["images"] if im["id"] in ids],
          "annotations": [a for a in gt["annotations"] if a["image_id"] in ids]}
    nms = dict(merge="nms", match_metric="iou", match_threshold=0.5)
    report: dict = {"cap": {}, "merge": {}, "ignore_larger_than": {}}
    base = None
    for cap in (300, 100):
        preds, ms = merged(cap, **nms)
        report["cap"][str(cap)] = {**_scores(gt, preds), "replay_and_merge_ms_per_image": round(ms, 1)}
        base = preds
    for name, merge in (("nms_iou_score0.05", dict(nms, score_threshold=0.05)),
                        ("greedy_nmm_ios_score0.05", dict(merge="greedy_nmm", match_metric="ios",
                                                          match_threshold=0.5, score_threshold=0.05)),
                        ("greedy_nmm_ios_score0.4", dict(merge="greedy_nmm", match_metric="ios",
                                                         match_threshold=0.5, score_threshold=0.4))):
        report["merge"][name] = _scores(gt, merged(100, **merge)[0])
    results = predictions_to_coco_results(base)
    one = copy.deepcopy(gt)
    for a in one["annotations"]:
        if a["category_id"] > 0:
            a["category_id"] = 1
    report["class_agnostic"] = {k: round(float(v), 4) for k, v in evaluate_coco(
        one, [{**d, "category_id": 1} for d in results]).items() if k in KEYS}
    for limit in (128, 640):
        g = copy.deepcopy(gt)
        ignored = 0
        for a in g["annotations"]:
            if max(a["bbox"][2], a["bbox"][3]) > limit:
                a["iscrowd"], ignored = 1, ignored + 1
        m = evaluate_coco(g, results)
        report["ignore_larger_than"][str(limit)] = {"objects_ignored": ignored,
                                                    **{k: round(float(m[k]), 4) for k in KEYS}}
    return {"images": n, "annotations": str(ann) if args.coco else "synthetic default test set (fps_vs_map)",
            "weights": args.weights or "shipped", **report, "machine": machine_info(),
            "command": "python -m benchmarks.detector_diagnostics " + " ".join(sys.argv[1:])}


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="detector checkpoint (default: the shipped weights)")
    parser.add_argument("--coco", default=None, help="COCO annotations (default: the synthetic test set)")
    parser.add_argument("--images", default=None, help="image folder of --coco")
    parser.add_argument("--limit", type=int, default=None, help="first N images only")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.limit is not None and args.limit < 1:
        parser.error(f"--limit: expected a positive count, got {args.limit}")
    if args.coco and not args.images:
        parser.error("--images: required with --coco")
    if args.threads:
        torch.set_num_threads(args.threads)
    result = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    for section in ("cap", "merge", "ignore_larger_than"):
        for name, row in result[section].items():
            print(f"{section} {name}: {row}")
    print(f"class_agnostic: {result['class_agnostic']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

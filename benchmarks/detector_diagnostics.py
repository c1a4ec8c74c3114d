"""What limits the detector's AP: error analysis (thesis Figure 4.1), false positives by cause, merging method,
per-tile detection cap, class confusion, large objects.

The detector (shipped weights unless ``--weights``) runs once per test frame, sliced at native resolution
(640 px tiles, 20 % overlap, score >= 0.05, up to 300 detections per tile); its raw tile outputs are recorded and
replayed through :class:`maritime_sod.models.SlicedDetector` with each setting, so every figure scores the same
predictions:

* ``cap``: 300 vs 100 detections kept per tile (NMS/IoU 0.5 merge), AP and merge time per frame;
* ``merge``: NMS/IoU 0.5 vs greedy NMM/IoS 0.5 at score >= 0.05 and >= 0.4 (100 per tile);
* ``class_agnostic``: AP50 with every box and object relabelled as one class (is class confusion the loss?);
* ``ignore_larger_than``: AP50 with objects whose longer side exceeds 128 / 640 px set to COCO "ignore" (are
  objects larger than the tile overlap / the tile the loss?);
* ``error_analysis``: the COCO analysis tool's PR curves C75, C50, Loc, Sim, Oth, BG, FN for all classes, per
  size and per class (`maritime_sod.eval.analyze_errors`; the thesis's Figure 4.1). All our classes share
  one supercategory, so Sim equals Oth, as in the thesis;
* ``false_positive_causes``: the confident false positives (score >= 0.3, and at the checkpoint's
  ``meta["operating_threshold"]`` when it has one) by cause from the synthetic renderer's metadata: which
  distractor, part of an object, duplicate, wrong class, poor localisation, background (glitter / whitecap sea
  apart) (`maritime_sod.eval.false_positive_causes`);
* ``rescue``: swimmer recall at <= 1 false alarm per image (`maritime_sod.eval.recall_at_fppi`).

The last three score the NMS-merged predictions at score >= 0.05, 100 per tile (the ``cap`` 100 row).

Run: ``python -m benchmarks.detector_diagnostics [--weights CKPT] [--coco ANN.json --images DIR] [--limit N]
[--threads N]``; default data: the synthetic benchmark test set of ``benchmarks.fps_vs_map``. Writes
``benchmarks/results/detector_diagnostics.json``, ``detector_diagnostics.png`` (when matplotlib is installed: PR
curves for all sizes and small objects, AP per curve and size, false positives by cause) and prints a summary.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import torch
from torch import nn

from benchmarks._common import default_output, machine_info, pyplot, save_figure
from maritime_sod.data.coco import CocoDetection, load_coco, predictions_to_coco_results
from maritime_sod.eval import ERROR_TYPES, analyze_errors, evaluate_coco, false_positive_causes, recall_at_fppi
from maritime_sod.models import SlicedDetector
from maritime_sod.models.checkpoint import default_weights_path, load_checkpoint
from maritime_sod.models.pipeline import stored_operating_threshold
from maritime_sod.outputs import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results" / "detector_diagnostics.json"
KEYS = ("AP", "AP50", "AP50_small", "AP50_medium", "AP50_large")
#: "Confident" false positives: score at least this (and, when the checkpoint has one, its operating threshold).
CONFIDENT_SCORE = 0.3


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
    t_start = time.perf_counter()
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    if args.coco:
        ann, image_dir = Path(args.coco), Path(args.images) if args.images else None
    else:
        from benchmarks.fps_vs_map import ensure_test_set

        ann, image_dir = ensure_test_set()
    model, ckpt = load_checkpoint(default_weights_path() if args.weights is None else args.weights)
    model.score_thresh, model.detections_per_img = 0.05, 300
    operating = stored_operating_threshold(ckpt)  # the calibrated score threshold, or None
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
    report["error_analysis"] = analyze_errors(gt, results).to_dict()
    causes = {f"score>={CONFIDENT_SCORE:g}": false_positive_causes(gt, results, score_threshold=CONFIDENT_SCORE)}
    if operating is not None:
        causes[f"operating_threshold={operating:.3f}"] = false_positive_causes(gt, results, score_threshold=operating)
    report["false_positive_causes"] = causes
    report["rescue"] = recall_at_fppi(gt, results)
    return {"images": n, "annotations": str(ann) if args.coco else "synthetic default test set (fps_vs_map)",
            "weights": args.weights or "shipped", "operating_threshold": operating,
            "predictions": "sliced 640 px / 20 % overlap, NMS IoU 0.5 merge, score >= 0.05, 100 per tile",
            **report, "machine": machine_info(),
            "load_average_at_start": None if load is None else [round(v, 2) for v in load],
            "seconds": round(time.perf_counter() - t_start, 1),
            "command": "python -m benchmarks.detector_diagnostics " + " ".join(sys.argv[1:])}


def plot(result: dict, path: Path) -> Optional[Path]:
    """PR curves (all sizes, small) as the COCO analysis tool draws them, AP per curve and size, and the false
    positives by cause. Needs matplotlib (None and a message without it)."""
    plt = pyplot()
    if plt is None:
        return None
    analysis = result["error_analysis"]
    rs = analysis["recall_thresholds"]
    colours = [(1, 1, 1), (0.31, 0.51, 0.74), (0.75, 0.31, 0.30), (0.36, 0.90, 0.38), (0.50, 0.39, 0.64),
               (1, 0.6, 0), (0.8, 0.8, 0.8)]  # the tool's palette; C75 filled white, as there
    fig, axes = plt.subplots(2, 2, figsize=(13, 9.5))
    for ax, area in ((axes[0, 0], "all"), (axes[0, 1], "small")):
        curves = analysis["curves"][area]
        previous = [0.0] * len(rs)
        for t, colour in zip(ERROR_TYPES, colours):
            ax.plot(rs, curves[t], color="black", linewidth=0.5)
            ax.fill_between(rs, previous, curves[t], color=colour, label=f"[{analysis['ap'][area][t]:.3f}] {t}")
            previous = curves[t]
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"all classes, {area} objects" if area == "small" else "all classes, all sizes")
        ax.legend(loc="lower left", fontsize=8)
    ax = axes[1, 0]
    areas = [a for a in analysis["areas"] if analysis["ap"][a]["FN"] >= 0]
    width = 0.8 / len(ERROR_TYPES)
    for i, (t, colour) in enumerate(zip(ERROR_TYPES, colours)):
        ax.bar([j + i * width for j in range(len(areas))], [max(analysis["ap"][a][t], 0) for a in areas], width,
               color=colour, edgecolor="black", linewidth=0.4, label=t)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(areas))], areas)
    ax.set_ylabel("area under the curve (AP)")
    ax.set_ylim(0, 1.22)
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_title("AP per curve and object size")
    ax.legend(ncol=7, fontsize=8, loc="upper center", handlelength=1.2, columnspacing=0.8)
    ax = axes[1, 1]
    groups = {k: v for k, v in result["false_positive_causes"].items() if "causes" in v}
    names = sorted({c for v in groups.values() for c in v["causes"]},
                   key=lambda c: -max(v["causes"].get(c, 0) for v in groups.values()))
    height = 0.8 / max(len(groups), 1)
    for i, (label, v) in enumerate(groups.items()):
        thr = v["score_threshold"]
        desc = f"score >= {thr:g}" if isinstance(thr, (int, float)) else "operating threshold (per class)"
        ax.barh([j + i * height for j in range(len(names))], [v["causes"].get(c, 0) for c in names], height,
                label=f"{desc}: {v['num_false_positives']} false positives of {v['num_detections']}")
    ax.set_yticks([j + 0.4 - height / 2 for j in range(len(names))], names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("false positives")
    ax.set_title("confident false positives by cause (renderer metadata)")
    ax.legend(fontsize=8)
    fig.suptitle(f"error analysis (COCO analysis tool, thesis Figure 4.1): {result['annotations']}, "
                 f"{result['images']} images, weights {result['weights']}\n"
                 f"predictions: {result.get('predictions', '')}\n"
                 f"{analysis['note']}", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    return save_figure(fig, path, dpi=100)


def redraw(json_path: Path = RESULTS) -> Optional[Path]:
    """Redraw the PNG beside ``json_path`` from a written result (no detector run)."""
    json_path = Path(json_path)
    return plot(json.loads(json_path.read_text()), json_path.with_suffix(".png"))


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="detector checkpoint (default: the shipped weights)")
    parser.add_argument("--coco", default=None, help="COCO annotations (default: the synthetic test set)")
    parser.add_argument("--images", default=None, help="image folder of --coco")
    parser.add_argument("--limit", type=int, default=None, help="first N images only")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--out", default=None,
                        help="JSON to write, the PNG beside it (default: benchmarks/results/detector_diagnostics.json "
                             "for the built-in test set; with --coco runs/detector_diagnostics_<annotation file "
                             "stem>/detector_diagnostics.json under the current directory)")
    args = parser.parse_args(argv)
    if args.limit is not None and args.limit < 1:
        parser.error(f"--limit: expected a positive count, got {args.limit}")
    if args.coco and not args.images:
        parser.error("--images: required with --coco")
    if args.threads:
        torch.set_num_threads(args.threads)
    args.out = default_output(args.out, RESULTS, "detector_diagnostics", args.coco)
    result = run(args)
    atomic_write_json(args.out, result, indent=1)
    png = plot(result, args.out.with_suffix(".png"))
    for section in ("cap", "merge", "ignore_larger_than"):
        for name, row in result[section].items():
            print(f"{section} {name}: {row}")
    print(f"class_agnostic: {result['class_agnostic']}")
    analysis = result["error_analysis"]
    for area in ("all", "small"):
        print(f"error analysis ({area}): " + ", ".join(f"{t} {analysis['ap'][area][t]:.3f}" for t in ERROR_TYPES))
    print(f"  {analysis['note']}")
    for label, v in result["false_positive_causes"].items():
        if "causes" in v:
            print(f"false positives ({label}): {v['num_false_positives']} of {v['num_detections']}: {v['causes']}")
    r = result["rescue"]
    print(f"swimmer recall at <= 1 false alarm / image: {r['recall']:.3f} (threshold {r['threshold']}, "
          f"FPPI {r['fppi']:.2f}, {r['num_gt']} swimmers)")
    print(f"wrote {args.out}" + (f" and {png}" if png else "") + f" in {result['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

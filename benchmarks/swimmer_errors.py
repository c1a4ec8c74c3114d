"""What keeps the rescue metric down: the swimmer false alarms and misses of the DSS v2 pipeline at its operating
point, by cause, and what fixing the boxes that cover only part of a swimmer would give.

Usage::

    python -m benchmarks.swimmer_errors --coco ANN.json --images DIR [--rescorer auto|none|default|CKPT]

The detector runs as the ``dss_v2`` row of `benchmarks.fps_vs_map` (the same pipeline, the decoded uint8 frames).
At the rescue metric's operating point (`maritime_sod.eval.recall_at_fppi`: the lowest swimmer score with at most
one false alarm per image) each false alarm gets one cause, from its overlap with the truth:

* ``inside_swimmer``: IoU 0.1-0.5 with a swimmer, at least 80 % of the box inside it (a box of the visible body
  where the annotation also takes in the limbs: a false alarm and a miss at once);
* ``on_swimmer``: IoU 0.1-0.5 with a swimmer otherwise;
* ``duplicate``: IoU >= 0.5 with a swimmer that a higher-scored box already matched;
* ``other_class``: IoU >= 0.1 with an object of another class;
* ``background``: none of these.

Each missed swimmer is ``never_boxed`` (no swimmer box of any score at IoU >= 0.5) or ``below_threshold``. The
``oracle`` is the rescue metric with every swimmer box at IoU 0.3-0.5 with a swimmer moved onto it and the boxes
merged again (NMS at IoU 0.5 per class): an upper bound for a second stage that fixes such boxes. JSON: ``--out``
(default ``runs/swimmer_errors_<annotation stem>.json``).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import torch

FA_CAUSES = ("inside_swimmer", "on_swimmer", "duplicate", "other_class", "background")
MISS_CAUSES = ("never_boxed", "below_threshold")


def _gt_boxes(anns: Sequence[Mapping[str, Any]]) -> torch.Tensor:
    from maritime_sod.tiling import xywh_to_xyxy

    return xywh_to_xyxy(torch.tensor([a["bbox"] for a in anns], dtype=torch.float32).reshape(-1, 4))


def swimmer_errors(gt: Mapping[str, Any], preds: Sequence[Mapping[str, Any]], oracle_iou: float = 0.3
                   ) -> Dict[str, Any]:
    """The causes of the rescue metric's false alarms and misses (module docstring).

    Args:
        gt: COCO ground truth (dict).
        preds: per image dict(image_id, boxes Tensor[N, 4] xyxy pixels, scores Tensor[N], labels Tensor[N]).
        oracle_iou: swimmer boxes at IoU in [oracle_iou, 0.5) with a swimmer are moved onto it for the oracle.

    Returns:
        dict with ``rescue`` (`recall_at_fppi`), ``false_alarms`` and ``misses`` (counts per cause, at the operating
        threshold) and ``oracle`` (`recall_at_fppi` of the moved boxes).
    """
    from torchvision.ops import batched_nms

    from maritime_sod.data.coco import predictions_to_coco_results
    from maritime_sod.eval.matching import FALSE_POSITIVE, TRUE_POSITIVE, coco_match
    from maritime_sod.eval.rescue import SWIMMER_ID, recall_at_fppi
    from maritime_sod.tiling import box_cover, box_iou, xywh_to_xyxy

    results = predictions_to_coco_results(list(preds))
    rescue = recall_at_fppi(gt, results)
    threshold = rescue["threshold"]
    m = coco_match(gt, results, categories=[SWIMMER_ID])
    anns: Dict[int, List[Mapping[str, Any]]] = {}
    for a in m.data["annotations"]:
        anns.setdefault(int(a["image_id"]), []).append(a)
    kept = [i for i, r in enumerate(results) if r["category_id"] == SWIMMER_ID
            and threshold is not None and r["score"] >= threshold]
    causes: Counter = Counter()
    for i in kept:
        if m.status[i] != FALSE_POSITIVE:
            continue
        img = anns.get(int(results[i]["image_id"]), [])
        box = xywh_to_xyxy(torch.tensor([results[i]["bbox"]], dtype=torch.float32))
        swim = [a for a in img if a["category_id"] == SWIMMER_ID and not a.get("iscrowd", 0)]
        other = [a for a in img if a["category_id"] != SWIMMER_ID]
        iou_s = box_iou(box, _gt_boxes(swim))[0] if swim else torch.zeros(0)
        best = float(iou_s.max()) if len(iou_s) else 0.0
        if best >= 0.5:
            causes["duplicate"] += 1
        elif best >= 0.1:
            g = _gt_boxes(swim)[int(iou_s.argmax())][None]
            causes["inside_swimmer" if float(box_cover(box, g)[0]) >= 0.8 else "on_swimmer"] += 1
        elif other and float(box_iou(box, _gt_boxes(other)).max()) >= 0.1:
            causes["other_class"] += 1
        else:
            causes["background"] += 1
    hit = {int(m.gt_index[i]) for i in kept if m.status[i] == TRUE_POSITIVE}
    swimmer_boxes = {int(p["image_id"]): p["boxes"][p["labels"] == SWIMMER_ID].float() for p in preds}
    misses: Counter = Counter()
    for k, a in enumerate(m.data["annotations"]):
        if a["category_id"] != SWIMMER_ID or a.get("iscrowd", 0) or k in hit:
            continue
        boxes = swimmer_boxes.get(int(a["image_id"]), torch.zeros(0, 4))
        boxed = len(boxes) > 0 and float(box_iou(boxes, _gt_boxes([a])).max()) >= 0.5
        misses["below_threshold" if boxed else "never_boxed"] += 1
    moved = []
    for p in preds:
        boxes, labels = p["boxes"].float().clone(), p["labels"]
        swim = [a for a in anns.get(int(p["image_id"]), []) if a["category_id"] == SWIMMER_ID]
        if swim and len(boxes):
            g = _gt_boxes(swim)
            best, arg = box_iou(boxes, g).max(dim=1)
            fix = (labels == SWIMMER_ID) & (best >= oracle_iou) & (best < 0.5)
            boxes[fix] = g[arg[fix]]
        keep = batched_nms(boxes, p["scores"].float(), labels, 0.5)
        moved.append({"image_id": p["image_id"], "boxes": boxes[keep], "scores": p["scores"][keep],
                      "labels": labels[keep]})
    return {"rescue": rescue, "false_alarms": {c: causes[c] for c in FA_CAUSES},
            "misses": {c: misses[c] for c in MISS_CAUSES},
            "oracle": recall_at_fppi(gt, predictions_to_coco_results(moved)), "oracle_iou": oracle_iou}


def main(argv: Optional[List[str]] = None) -> int:
    from benchmarks.fps_vs_map import DEFAULT_MERGE, build_setups, rescorer_from_args
    from maritime_sod.commands._common import add_rescorer_arg
    from maritime_sod.data.coco import CocoDetection
    from maritime_sod.data.image import load_image
    from maritime_sod.models import load_detector
    from maritime_sod.models.rescore import describe_rescorer
    from maritime_sod.outputs import atomic_write_json

    p = argparse.ArgumentParser(prog="python -m benchmarks.swimmer_errors", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--coco", required=True, help="COCO annotation file (altitude in the image meta)")
    p.add_argument("--images", required=True, help="image folder of --coco")
    p.add_argument("--weights", default=None, help="detector checkpoint (default: the shipped weights)")
    add_rescorer_arg(p, "the dss_v2 row's candidates")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--out", default=None, help="JSON path (default runs/swimmer_errors_<annotation stem>.json)")
    args = p.parse_args(argv)
    ann, image_dir = Path(args.coco), Path(args.images)
    for option, path in (("--coco", ann), ("--images", image_dir)):
        if not path.exists():
            p.error(f"{option}: no such file or folder {str(path)!r}")
    rescorer = rescorer_from_args(p, args)
    if args.threads:
        torch.set_num_threads(args.threads)
    detector = load_detector(args.weights, fold_batchnorm=True).eval()
    (setup,) = build_setups(detector, ["dss_v2"], torch.device("cpu"), None, dict(DEFAULT_MERGE), rescorer=rescorer)
    dataset = CocoDetection(ann, image_dir=image_dir, load_images=False)
    preds = []
    for i in range(len(dataset)):
        meta = dataset.get_meta(i)
        out = setup.run(load_image(image_dir / meta["file_name"], dtype=torch.uint8), meta)
        preds.append({"image_id": int(dataset.image_ids[i]), **{k: v.cpu() for k, v in out.items()}})
    with open(ann) as fh:
        gt = json.load(fh)
    res = swimmer_errors(gt, preds)
    res.update({"command": "python -m benchmarks.swimmer_errors " + " ".join(sys.argv[1:] if argv is None else argv),
                "annotations": str(ann), "rescorer": describe_rescorer(args.rescorer, rescorer)})
    r, o = res["rescue"], res["oracle"]
    print(f"swimmer R@1FA {r['recall']:.3f} ({r['num_true_positives']} of {r['num_gt']} at {r['num_false_alarms']} "
          f"false alarms, threshold {r['threshold']})")
    print("false alarms: " + ", ".join(f"{k} {v}" for k, v in res["false_alarms"].items()))
    print("misses: " + ", ".join(f"{k} {v}" for k, v in res["misses"].items()))
    print(f"oracle (swimmer boxes at IoU {res['oracle_iou']}-0.5 moved onto the swimmer): R@1FA {o['recall']:.3f}")
    out = Path(args.out) if args.out else Path("runs") / f"swimmer_errors_{ann.stem}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, res, indent=2)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What each accuracy lever changes, on the same test frames: the table of maritime_sod/weights/README.md.

Usage::

    python -m benchmarks.detector_levers                                  # shipped weights, seeds 2023 and 7
    python -m benchmarks.detector_levers --weights A.pt --baseline B.pt   # two checkpoints side by side
    python -m benchmarks.detector_levers --rescorer runs/r.pt             # another rescorer's `+ rescorer` row

For each checkpoint and each synthetic test set (recipe `default`; seed 2023 is the benchmark set of
`benchmarks.fps_vs_map`, seed 7 a fresh set no training run uses) the detector runs once per setting and the
levers are replayed exactly on its outputs:

* `sliced`: SlicedDetector at native resolution (640 tiles, 20 % overlap, NMS IoU 0.5, score >= 0.05): its tile
  boxes unmerged (`SlicedDetector.detections`), then merged with `merge_per_image` — the function SlicedDetector
  calls;
* `+ full_image_pass`: the frame resized to 640 run once more, its boxes (mapped back) merged with the tiles', as
  `SlicedDetector(full_image_pass=True)` does;
* `+ fragments`: the part-of-object boxes cut by an inner tile edge dropped before the merge
  (`maritime_sod.tiling.fragments.FragmentFilter`, SlicedDetector's default);
* `+ size_prior`: the metric prior (maritime_sod.models.SizePrior, GSD at each box from the frame's altitude,
  camera and gimbal pitch), applied to the merged boxes in original pixels as AltitudeAwareDetector applies it;
* `dss_v2`, `dss_v2 + fragments`, `dss_v2 + fragments + size_prior`: AltitudeAwareDetector without and with
  the fragment filter and the prior, on the fixed grid of 640 px tiles;
* `+ fitted tiles`: the same with the tiles fitted to the scaled frame (`SlicedDetector(max_stretch=0.25)`,
  `maritime_sod.models.pipeline.DEFAULT_MAX_STRETCH`, what `maritime-sod detect` cuts);
* `+ NMS IoU 0.3`: the same with `maritime-sod detect`'s merge threshold
  (`maritime_sod.models.pipeline.DEFAULT_MERGE_IOU`, chosen on validation frames; every row above merges at 0.5);
  the rows up to here run `AltitudeAwareDetector(..., verifier=None)`;
* `+ zoom verification`: the pipeline's last stage (`maritime_sod.models.verify.ZoomVerifier()`, the
  AltitudeAwareDetector default) on the boxes of the row above: its best boxes looked at again at native
  resolution and re-scored;
* `+ rescorer`: the candidate classifier's re-scoring (`maritime_sod.models.rescore`) of the row above's boxes, as
  the pipelines run it after the verification by default with the shipped detector (`--rescorer auto`, the
  default: no row for other weights; `--rescorer CKPT` names another classifier, `none` drops the row);
* `detect defaults`: `build_field_detector()`'s post-processing (one box per object, the operating threshold: the
  rescorer's when it is on, else the checkpoint's) on the last row: boxes shown per ground-truth object and the
  AP50 of exactly those boxes.

Every row reports AP, AP50, AP50_small (COCO, maritime_sod.eval.evaluate_coco) and, where the evaluation offers it,
swimmer recall at <= 1 false alarm per image. JSON: benchmarks/results/detector_levers.json.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import torch

from benchmarks._common import machine_info
from benchmarks.fps_vs_map import add_zoom_args, check_zoom_magnify
from maritime_sod.data.coco import CocoDetection, load_coco, predictions_to_coco_results
from maritime_sod.eval import evaluate_coco
from maritime_sod.models import AltitudeAwareDetector, SlicedDetector, load_checkpoint
from maritime_sod.models.core import MergeSpec, merge_per_image, model_device, prepare_images
from maritime_sod.models.pipeline import (DEFAULT_MAX_STRETCH, DEFAULT_MERGE_IOU, FALLBACK_THRESHOLD,
                                          FieldDetector, stored_operating_threshold)
from maritime_sod.commands._common import add_rescorer_arg, check_rescorer_option
from maritime_sod.models.rescore import resolve_rescorer, rescorer_from_name
from maritime_sod.models.size_prior import SizePrior, frame_box_gsd
from maritime_sod.models.verify import ZoomVerifier, first_look_scales
from maritime_sod.outputs import atomic_write_json
from maritime_sod.tiling.fragments import FragmentFilter

REPO = Path(__file__).resolve().parents[1]
CACHE = REPO / "cache"
RESULTS = REPO / "benchmarks" / "results"

#: The row of `detect`'s merge threshold (the name shows the value).
IOU_ROW = f"dss_v2 + fragments + size_prior + fitted tiles + NMS IoU {DEFAULT_MERGE_IOU:g}"
VERIFY_ROW = IOU_ROW + " + zoom verification"
RESCORE_ROW = VERIFY_ROW + " + rescorer"


def ensure_set(seed: int, num_images: Optional[int] = None) -> Path:
    """The `default` recipe at `seed` (generated once, cached, keyed on the renderer version)."""
    from maritime_sod.data.synthetic import RENDERER_VERSION, generate_dataset

    out = CACHE / f"fps_vs_map_default_{seed}_{num_images or 'default'}_r{RENDERER_VERSION}"
    ann = out / "annotations.json"
    if not ann.exists():
        print(f"generating the synthetic test set {out} (once; cached) ...", file=sys.stderr)
        ann = Path(generate_dataset(out, recipe="default", seed=seed, num_images=num_images, workers=2))
    return ann


def score_predictions(gt: dict, preds: List[Dict[str, Any]]) -> Dict[str, Any]:
    """AP, AP50, AP50 by size, swimmer recall at <= 1 false alarm per image and the box count of `preds`."""
    m = evaluate_coco(gt, predictions_to_coco_results(preds))
    row = {k: round(float(m[k]), 4) for k in ("AP", "AP50", "AP50_small", "AP50_medium", "AP50_large") if k in m}
    for key in ("swimmer_recall_at_1fppi", "swimmer_recall_1fppi"):
        if key in m:
            v = m[key]
            row["swimmer_recall_1fppi"] = round(float(v["recall"] if isinstance(v, dict) else v), 4)
    row["boxes"] = sum(int(p["boxes"].shape[0]) for p in preds)
    return row


def run_levers(weights: Path, ann: Path, limit: Optional[int] = None,
               verifier: Optional[ZoomVerifier] = None, rescorer: object = "auto") -> Dict[str, Any]:
    """The table's rows for one checkpoint and set; `verifier`: the zoom verification row's (default
    `ZoomVerifier()`, the pipelines'); `rescorer`: the `+ rescorer` row's ("auto": the pipelines' default for
    these weights, `maritime_sod.models.rescore.auto_rescorer`; None: no such row; a checkpoint path or a
    `CandidateRescorer`)."""
    model, ckpt = load_checkpoint(weights)
    model.score_thresh = 0.05
    threshold = stored_operating_threshold(ckpt)
    rescorer = (rescorer_from_name(rescorer, weights) if rescorer is None or isinstance(rescorer, str)
                else resolve_rescorer(rescorer))
    if rescorer is not None and rescorer.operating_threshold is not None:
        threshold = rescorer.operating_threshold
    merge = dict(merge="nms", match_metric="iou", match_threshold=0.5)
    # one model run per frame: the tiles' and the full-frame pass's boxes with their windows, unmerged
    raw = SlicedDetector(model, tile_size=640, overlap=0.2, full_image_pass=True, fragments=False, **merge)
    spec = MergeSpec(**merge)  # the merge of `raw`, replayed on its unmerged boxes
    dss = AltitudeAwareDetector(SlicedDetector(model, tile_size=640, overlap=0.2, fragments=False, **merge),
                                policy="dss_v2", size_prior=None, verifier=None)
    dss_frag = AltitudeAwareDetector(SlicedDetector(model, tile_size=640, overlap=0.2, **merge),
                                     policy="dss_v2", size_prior=None, verifier=None)
    dss_fit = AltitudeAwareDetector(SlicedDetector(model, tile_size=640, overlap=0.2, max_stretch=DEFAULT_MAX_STRETCH,
                                                   **merge), policy="dss_v2", verifier=None)
    # the last lever: `detect`'s merge threshold (DEFAULT_MERGE_IOU, chosen on validation frames) for the 0.5 above
    dss_iou = AltitudeAwareDetector(SlicedDetector(model, tile_size=640, overlap=0.2, max_stretch=DEFAULT_MAX_STRETCH,
                                                   **dict(merge, match_threshold=DEFAULT_MERGE_IOU)), policy="dss_v2",
                                    verifier=None)
    # and the pipeline's last stage, the zoom verification of `detect` (the defaults), on the row above's boxes
    verifier = ZoomVerifier() if verifier is None else verifier
    prior = SizePrior()
    field = FieldDetector(dss_iou, score_threshold=threshold if threshold is not None else FALLBACK_THRESHOLD)
    dataset = CocoDetection(ann)
    n = len(dataset) if limit is None else min(limit, len(dataset))
    rows: Dict[str, List[Dict[str, Any]]] = {k: [] for k in (
        "sliced", "sliced + full_image_pass", "sliced + full_image_pass + fragments",
        "sliced + full_image_pass + fragments + size_prior", "dss_v2", "dss_v2 + fragments",
        "dss_v2 + fragments + size_prior", "dss_v2 + fragments + size_prior + fitted tiles", IOU_ROW, VERIFY_ROW,
        *([RESCORE_ROW] if rescorer is not None else []), "detect defaults")}
    t0 = time.perf_counter()
    with torch.inference_mode():
        for i in range(n):
            image, target, meta = dataset[i]
            image_id = int(target["image_id"])
            h, w = image.shape[-2:]
            alt, cam, pitch = dss.frame_geometry([image], metas=[meta])[0]

            def gated(p):
                if alt is None or cam is None:
                    return p
                return prior.apply(p, frame_box_gsd(p["boxes"], h, w, cam, alt, pitch))

            dets = raw.detections(prepare_images([image], model_device(model)))
            whole = (dets.window == dets.window.new_tensor([0, 0, w, h])).all(1) if max(h, w) > 640 else \
                torch.zeros(len(dets), dtype=torch.bool)
            sliced = merge_per_image(dets.select(~whole), [(h, w)], spec)[0]
            sliced_full = merge_per_image(dets, [(h, w)], spec)[0]
            sliced_frag = merge_per_image(dets, [(h, w)], spec, fragments=FragmentFilter())[0]
            d = dss([image], metas=[meta])[0]
            d_frag = dss_frag([image], metas=[meta])[0]
            d_prior = gated(d_frag)
            d_fit = dss_fit([image], metas=[meta])[0]
            d_iou = dss_iou([image], metas=[meta])[0]
            scales = first_look_scales([(h, w)], dss_iou.target_sizes([image], metas=[meta]))
            d_ver = verifier(model, prepare_images([image], model_device(model)), [d_iou], first_scales=scales)[0]
            # the pipeline's last stage: the rescorer's row where it is on, else the verified row itself
            last = rescorer([image], [d_ver])[0] if rescorer is not None else d_ver
            rescored = [(RESCORE_ROW, last)] if rescorer is not None else []
            shown = field.postprocess(last)
            for key, p in (("sliced", sliced), ("sliced + full_image_pass", sliced_full),
                           ("sliced + full_image_pass + fragments", sliced_frag),
                           ("sliced + full_image_pass + fragments + size_prior", gated(sliced_frag)),
                           ("dss_v2", d), ("dss_v2 + fragments", d_frag),
                           ("dss_v2 + fragments + size_prior", d_prior),
                           ("dss_v2 + fragments + size_prior + fitted tiles", d_fit), (IOU_ROW, d_iou),
                           (VERIFY_ROW, d_ver), *rescored, ("detect defaults", shown)):
                rows[key].append({"image_id": image_id, **{k: v.cpu() for k, v in p.items()
                                                            if k in ("boxes", "scores", "labels")}})
    seconds = time.perf_counter() - t0
    gt = load_coco(ann)
    ids = {r["image_id"] for r in rows["sliced"]}
    gt = {**gt, "images": [im for im in gt["images"] if im["id"] in ids],
          "annotations": [a for a in gt["annotations"] if a["image_id"] in ids]}
    n_gt = sum(1 for a in gt["annotations"] if a["category_id"] > 0)
    out = {name: score_predictions(gt, preds) for name, preds in rows.items()}
    out["detect defaults"]["boxes_per_object"] = round(out["detect defaults"]["boxes"] / max(n_gt, 1), 3)
    out["detect defaults"]["threshold"] = field.score_threshold
    return {"weights": str(weights), "annotations": str(ann), "images": n, "objects": n_gt,
            "seconds": round(seconds, 1), "rows": out}


def markdown(result: Dict[str, Any]) -> str:
    lines = []
    for run in result["runs"]:
        lines.append(f"\n{run['weights']} on {run['annotations']} ({run['images']} frames, {run['objects']} objects)\n")
        lines.append("| setting | AP | AP50 | AP50 small | swimmer R@1FA | boxes |")
        lines.append("|---|---|---|---|---|---|")
        for name, r in run["rows"].items():
            extra = f" ({r['boxes_per_object']} per object, threshold {r['threshold']:.2f})" \
                if "boxes_per_object" in r else ""
            lines.append(f"| {name} | {r['AP']:.3f} | {r['AP50']:.3f} | {r.get('AP50_small', float('nan')):.3f} | "
                         f"{r.get('swimmer_recall_1fppi', float('nan')):.3f} | {r['boxes']}{extra} |")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", type=Path, default=None, help="checkpoint (default: the shipped weights)")
    p.add_argument("--baseline", type=Path, default=None, help="a second checkpoint to compare")
    p.add_argument("--seeds", type=int, nargs="+", default=[2023, 7], help="test-set seeds (default 2023 7)")
    p.add_argument("--limit", type=int, default=None, help="first N frames of each set")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=RESULTS / "detector_levers.json")
    add_zoom_args(p)  # the settings of the `+ zoom verification` row and of `detect defaults`
    add_rescorer_arg(p, "the `+ rescorer` row's candidates (and `detect defaults`')",
                     "the checkpoint's as `detect defaults`' threshold")
    args = p.parse_args(argv)
    check_zoom_magnify(p, args)
    try:
        check_rescorer_option(args.rescorer)
    except FileNotFoundError as exc:
        p.error(str(exc))
    if args.threads:
        torch.set_num_threads(args.threads)
    from maritime_sod.models.checkpoint import default_weights_path

    weights = [args.weights or default_weights_path()] + ([args.baseline] if args.baseline else [])
    runs = []
    for seed in args.seeds:
        ann = ensure_set(seed)
        for wpath in weights:
            print(f"{wpath} on seed {seed} ...", file=sys.stderr, flush=True)
            runs.append(run_levers(wpath, ann, args.limit, ZoomVerifier(take_box=args.zoom_take_box,
                                                                        magnify=args.zoom_magnify),
                                   rescorer=args.rescorer))
    result = {"machine": machine_info(), "zoom_take_box": args.zoom_take_box, "zoom_magnify": args.zoom_magnify,
              "rescorer": args.rescorer, "runs": runs}
    atomic_write_json(args.out, result, indent=1)
    print(markdown(result))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""How `TwoStageDetector`'s crop defaults were chosen: ms per frame and AP of crop sizes and ROI caps against dss_v2.

Usage::

    python -m benchmarks.two_stage_settings --coco runs/synth_v6/splits/val.json \
        --images runs/synth_v6/train_full/images --limit 20

Run it on validation frames (the command above: round 3's, `maritime_sod/weights/README.md` command 3 makes them),
not on the test set. Every setting shares the shipped detector, DSS v2 and fitted tiles (`maritime-sod detect`'s
slicing); the frames are decoded uint8, one at a time, and each setting runs on a frame before the next frame is
read, so background load hits them alike. Torch runs on one thread. Prints one line per setting; no JSON.
"""
from __future__ import annotations

import argparse
import time
from typing import List, Optional, Sequence, Tuple

import torch

from benchmarks.detector_levers import score_predictions
from maritime_sod.data.coco import CocoDetection, load_coco
from maritime_sod.models import AltitudeAwareDetector, SlicedDetector, TwoStageDetector, load_checkpoint
from maritime_sod.models.pipeline import DEFAULT_MAX_STRETCH, DEFAULT_MERGE_IOU

#: (crop_size, max_rois) pairs compared; (640, 64) were the defaults before (320, 32).
SETTINGS: Sequence[Tuple[int, int]] = ((640, 64), (640, 32), (448, 32), (320, 64), (320, 32), (320, 16))


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--coco", required=True, help="validation frames (COCO JSON with altitude meta)")
    p.add_argument("--images", default=None, help="image folder of --coco (default: next to the JSON)")
    p.add_argument("--limit", type=int, default=20, help="first N frames (default 20)")
    p.add_argument("--weights", default=None, help="detector checkpoint (default: the shipped weights)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from maritime_sod.models.checkpoint import default_weights_path

    model, _ = load_checkpoint(args.weights or default_weights_path())
    model.score_thresh = 0.05
    sliced = SlicedDetector(model, tile_size=640, overlap=0.2, max_stretch=DEFAULT_MAX_STRETCH,
                            merge="nms", match_metric="iou", match_threshold=DEFAULT_MERGE_IOU)
    setups = {"dss_v2": AltitudeAwareDetector(sliced, policy="dss_v2")}
    for crop, rois in SETTINGS:
        setups[f"vae crop {crop} rois {rois}"] = TwoStageDetector.from_names("vae", detector=sliced, crop_size=crop,
                                                                             max_rois=rois)
    dataset = CocoDetection(args.coco, image_dir=args.images)
    n = min(args.limit, len(dataset))
    preds = {k: [] for k in setups}
    seconds = {k: 0.0 for k in setups}
    with torch.inference_mode():
        for i in range(n):
            image, target, meta = dataset[i]
            frame = (image * 255).round().to(torch.uint8)  # what a decoder gives
            for name, det in setups.items():
                t = time.perf_counter()
                out = det([frame], metas=[meta])[0]
                seconds[name] += time.perf_counter() - t
                preds[name].append({"image_id": int(target["image_id"]),
                                    **{k: out[k] for k in ("boxes", "scores", "labels")}})
    gt = load_coco(args.coco)
    ids = {p["image_id"] for p in preds["dss_v2"]}
    gt = {**gt, "images": [im for im in gt["images"] if im["id"] in ids],
          "annotations": [a for a in gt["annotations"] if a["image_id"] in ids]}
    base = seconds["dss_v2"]
    for name in setups:
        s = score_predictions(gt, preds[name])
        print(f"{name:24s} {1000 * seconds[name] / n:7.1f} ms  ({base / seconds[name]:.2f}x dss_v2)  "
              f"AP50 {s['AP50']:.3f}  AP {s['AP']:.3f}  AP50_small {s.get('AP50_small', float('nan')):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Derive the size prior's default ranges from the real SeaDronesSee val annotations, and check them.

Usage::

    python -m benchmarks.size_prior          # prints the table, writes benchmarks/results/size_prior.json

For every box of an image with an altitude (`tests/fixtures/seadronessee/instances_val.json`, CC0): the camera
from the image size and source (maritime_sod.tiling.camera.camera_for_image), the GSD at the box centre from the
oblique ground geometry with the image's gimbal pitch (maritime_sod.models.size_prior.frame_box_gsd), the long
side in metres. Per class the 0.5th / 99.5th percentiles, widened 1.5x, with the low end at most a physical floor
divided by the same margin (`PHYSICAL_MIN_LONG_SIDE_M`: a swimmer's head alone, 0.2 m) and the high end at least a
physical ceiling times it (`PHYSICAL_MAX_LONG_SIDE_M`: a 25-person life raft, 4 m; see
maritime_sod.models.size_prior.derive_size_ranges), are `DEFAULT_SIZE_RANGES_M`; the share of real boxes each range
rejects is printed (target: at most 1 % over all boxes with an altitude).
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch

from maritime_sod.classes import CLASS_NAMES, TARGET_CLASS_IDS
from maritime_sod.data.coco import load_coco, read_altitude, read_gimbal_pitch, read_source
from maritime_sod.models.size_prior import (DEFAULT_MARGIN, DEFAULT_QUANTILES, DEFAULT_SIZE_RANGES_M,
                                            PHYSICAL_MAX_LONG_SIDE_M, PHYSICAL_MIN_LONG_SIDE_M, derive_size_ranges, frame_box_gsd,
                                            long_side_m)
from maritime_sod.tiling.camera import camera_for_image
from maritime_sod.outputs import atomic_write_json

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ANN = REPO / "tests" / "fixtures" / "seadronessee" / "instances_val.json"


def real_long_sides(ann: Path) -> Dict[int, List[float]]:
    """Class id -> long sides in metres of every box of an image with an altitude and a known camera."""
    coco = load_coco(ann)
    by_image: Dict[int, list] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    out: Dict[int, List[float]] = {}
    for im in coco["images"]:
        alt = read_altitude(im)
        anns = by_image.get(im["id"], [])
        cam = camera_for_image(im["width"], im["height"], read_source(im))
        if alt is None or cam is None or not anns:
            continue
        xywh = torch.tensor([a["bbox"] for a in anns], dtype=torch.float64)
        boxes = torch.cat([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], dim=1)
        gsd = frame_box_gsd(boxes, im["height"], im["width"], cam, alt, read_gimbal_pitch(im))
        for a, length in zip(anns, long_side_m(boxes, gsd).tolist()):
            out.setdefault(int(a["category_id"]), []).append(length)
    return out


def run(ann: Path) -> dict:
    sides = real_long_sides(ann)
    derived = derive_size_ranges(sides, DEFAULT_QUANTILES, DEFAULT_MARGIN)
    rows = {}
    total = rejected = 0
    for cid in TARGET_CLASS_IDS:
        v = np.asarray(sides.get(cid, []), dtype=np.float64)
        finite = v[np.isfinite(v)]
        lo, hi = DEFAULT_SIZE_RANGES_M[cid]
        rej = int(((finite < lo) | (finite > hi)).sum())
        total += v.size
        rejected += rej
        rows[CLASS_NAMES[cid]] = {"boxes": int(v.size), "unknown_gsd": int(v.size - finite.size),
                                  "p5_m": round(float(np.percentile(finite, 5)), 3),
                                  "median_m": round(float(np.median(finite)), 3),
                                  "p95_m": round(float(np.percentile(finite, 95)), 3),
                                  "derived_range_m": list(derived.get(cid, (None, None))),
                                  "default_range_m": [lo, hi], "rejected": rej,
                                  "rejected_share": round(rej / max(v.size, 1), 4)}
    return {"annotations": str(ann.relative_to(REPO)) if ann.is_relative_to(REPO) else str(ann),
            "quantiles": list(DEFAULT_QUANTILES), "margin": DEFAULT_MARGIN,
            "floors_m": {CLASS_NAMES[c]: v for c, v in sorted(PHYSICAL_MIN_LONG_SIDE_M.items())},
            "ceilings_m": {CLASS_NAMES[c]: v for c, v in sorted(PHYSICAL_MAX_LONG_SIDE_M.items())}, "classes": rows,
            "boxes": total, "rejected": rejected, "rejected_share": round(rejected / max(total, 1), 4),
            "defaults_match_derivation": all(tuple(derived[c]) == tuple(DEFAULT_SIZE_RANGES_M[c]) for c in derived)}


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--annotations", type=Path, default=DEFAULT_ANN)
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "size_prior.json")
    args = p.parse_args(argv)
    res = run(args.annotations)
    print("| class | boxes | p5 m | median m | p95 m | derived range m | default range m | rejected |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in res["classes"].items():
        print(f"| {name} | {r['boxes']} | {r['p5_m']} | {r['median_m']} | {r['p95_m']} | "
              f"{r['derived_range_m'][0]}-{r['derived_range_m'][1]} | {r['default_range_m'][0]}-"
              f"{r['default_range_m'][1]} | {r['rejected']} ({100 * r['rejected_share']:.2f} %) |")
    print(f"all: {res['rejected']} of {res['boxes']} real boxes with an altitude rejected "
          f"({100 * res['rejected_share']:.2f} %); defaults match the derivation: {res['defaults_match_derivation']}")
    atomic_write_json(args.out, res, indent=1)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Anomaly ROI proposal on synthetic scenes with ground-truth masks: VAE vs the thesis's OpenCV Otsu baseline.

Usage::

    python -m benchmarks.anomaly_roi [--limit N] [--weights CKPT] [--data COCO] [--threshold frame] [--no-plot]
    python -m benchmarks.anomaly_roi --fine 1024     # also the VAE on finer patches (the committed results)

Evaluation resolution: every image is first resized (bilinear, antialiased) so its longer side is at most
``--max-side`` (default 1920: 4K and 20 MP frames are halved or more, 1080p and multispectral frames are
unchanged); both methods see that image, boxes and masks are scaled alike. The VAE's own input (Table 3.3, shorter
side 512) is the same either way; the cap keeps a run to a few minutes on 2 CPU cores.

Default test set: the synthetic "default" recipe (40 images, seed 0; generated once into
``cache/anomaly_roi/default_s0_r<RENDERER_VERSION>/``, git-ignored). Per image, the VAE (:class:`RoiProposer`,
shipped compact weights unless ``--weights``) and the baseline (:class:`OtsuProposer`: OpenCV Otsu on the grayscale image, Figure 4.6) give a
heat map at the original size and ROI boxes. Measured, overall and per ``sea_condition``:

* ``pixel_auroc``: rank-based (Mann-Whitney) AUROC of the heat map against the union of the objects' RLE masks
  (target classes 1-5; area-resized: object pixel at >= 50 % cover, mixed pixels and "ignored" regions left out).
  Up to 50,000 object and 100,000 background pixels per image are sampled uniformly (with replacement) and
  weighted by the inverse sampling rate, so the estimate is that of all pixels pooled (each pixel counts once);
* ``object_recall``: share of ground-truth boxes touched (intersection > 0) by at least one ROI box, also by COCO
  size (small < 32^2 px, medium < 96^2, large, in original pixels);
* ``flagged_boxes``: share of the image covered by the union of the ROI boxes (what a second stage must look at);
  ``flagged_mask``: share of pixels above the threshold; ``rois_per_image``;
* ``sweep``: object recall vs share flagged for one *absolute* threshold over all images (recall: the maximum
  heat inside the object's box is above it; flagged: pixels above it), and ``recall_at_10pct``, the recall where <= 10 % of the
  pixels are flagged.

``vae_altitude`` (beyond the thesis, sections 3.5.2 / 5.2): the same proposer called with each image's altitude and
camera from its meta, so it patchifies at the altitude-aware scale where a 0.3 m swimmer's head spans 4 px
(`maritime_sod.vae.proposers.altitude_scaling`) instead of Table 3.3; images without altitude keep Table 3.3.
Every method reports ``ms_by_altitude``: its mean ms per image in the altitude bins of ``benchmarks.fps_vs_map``.

Writes ``benchmarks/results/anomaly_roi.json`` and, with matplotlib, ``benchmarks/results/anomaly_roi.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch

from benchmarks._common import pyplot, save_figure
from maritime_sod.outputs import atomic_write_json

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / "cache" / "anomaly_roi"
RESULTS = Path(__file__).resolve().parent / "results"
MAX_POS, MAX_NEG = 50_000, 100_000
SWEEP_QUANTILES = np.concatenate([np.linspace(0.5, 0.99, 50), np.linspace(0.991, 0.9999, 30)])


def weighted_auroc(scores: torch.Tensor, labels: torch.Tensor, weights: Optional[torch.Tensor] = None) -> float:
    """Rank-based AUROC ``P(s_pos > s_neg) + P(s_pos = s_neg) / 2`` with per-sample weights.

    Args:
        scores (Tensor[N]), labels (BoolTensor[N]), weights (Tensor[N] or None: ones).
    Returns NaN when one class is missing.
    """
    s = scores.double().reshape(-1)
    y = labels.reshape(-1).bool()
    w = torch.ones_like(s) if weights is None else weights.double().reshape(-1)
    wp, wn = (w * y).sum(), (w * ~y).sum()
    if wp <= 0 or wn <= 0:
        return float("nan")
    uniq, inv = torch.unique(s, return_inverse=True)
    pos = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, w * y)
    neg = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, w * ~y)
    neg_below = torch.cumsum(neg, 0) - neg
    return float(((pos * (neg_below + 0.5 * neg)).sum() / (wp * wn)))


def union_share(boxes: torch.Tensor, height: int, width: int) -> float:
    """Share of an ``height x width`` image covered by the union of ``boxes (Tensor[K, 4])`` (xyxy pixels)."""
    if boxes.numel() == 0:
        return 0.0
    b = boxes.round().long()
    x1, y1 = b[:, 0].clamp(0, width), b[:, 1].clamp(0, height)
    x2, y2 = b[:, 2].clamp(0, width), b[:, 3].clamp(0, height)
    diff = torch.zeros((height + 1, width + 1), dtype=torch.int32)
    ones = torch.ones_like(x1, dtype=torch.int32)
    diff.index_put_((y1, x1), ones, accumulate=True)
    diff.index_put_((y1, x2), -ones, accumulate=True)
    diff.index_put_((y2, x1), -ones, accumulate=True)
    diff.index_put_((y2, x2), ones, accumulate=True)
    cover = diff.cumsum(0).cumsum(1)[:height, :width] > 0
    return float(cover.float().mean())


def boxes_touched(gt: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """``BoolTensor[N]``: ground-truth box touched (positive-area intersection) by any ROI."""
    if gt.numel() == 0 or rois.numel() == 0:
        return torch.zeros(gt.shape[0], dtype=torch.bool)
    iw = torch.minimum(gt[:, None, 2], rois[None, :, 2]) - torch.maximum(gt[:, None, 0], rois[None, :, 0])
    ih = torch.minimum(gt[:, None, 3], rois[None, :, 3]) - torch.maximum(gt[:, None, 1], rois[None, :, 1])
    return ((iw > 0) & (ih > 0)).any(1)


def ensure_test_set(data: Optional[str], seed: int) -> Path:
    if data:
        return Path(data)
    from maritime_sod.data.synthetic import RENDERER_VERSION, generate_dataset

    out = CACHE / f"default_s{seed}_r{RENDERER_VERSION}"  # keyed on the renderer version: no stale sets
    ann = out / "annotations.json"
    if not ann.is_file():

        print(f"generating the synthetic 'default' test set (seed {seed}) into {out} ...", file=sys.stderr)
        ann = Path(generate_dataset(out, recipe="default", seed=seed))
    return ann


def gt_masks(coco: dict, image: dict, scale: float = 1.0):
    """Ground truth of one image at the evaluation resolution (``scale`` x the original size).

    Object masks (RLE) are area-resized: an evaluation pixel is an object pixel when the objects cover >= half of
    it, background when nothing (objects or "ignored" regions) touches it, and left out otherwise (mixed pixels).

    Returns:
        ``(objects BoolTensor[h, w], left_out BoolTensor[h, w], boxes Tensor[N, 4] (eval pixels),
        areas Tensor[N] (original px^2))``.
    """
    import cv2
    from pycocotools import mask as mask_utils

    from maritime_sod.tiling.boxes import xywh_to_xyxy

    H, W = int(image["height"]), int(image["width"])
    h, w = max(1, round(H * scale)), max(1, round(W * scale))
    anns = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
    obj = np.zeros((H, W), np.uint8)
    ign = np.zeros((H, W), np.uint8)
    boxes, areas = [], []
    for a in anns:
        x, y, bw, bh = a["bbox"]
        seg = a.get("segmentation")
        if isinstance(seg, dict):
            rle = seg if isinstance(seg["counts"], (bytes, str)) else mask_utils.frPyObjects(seg, H, W)
            if isinstance(rle.get("counts"), str):
                rle = {"size": rle["size"], "counts": rle["counts"].encode()}
            m = mask_utils.decode(rle)
        elif seg:
            m = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(seg, H, W)))
        else:
            m = np.zeros((H, W), np.uint8)
            m[int(y):int(math.ceil(y + bh)), int(x):int(math.ceil(x + bw))] = 1
        if a["category_id"] == 0:
            ign |= m
            continue
        obj |= m
        boxes.append(a["bbox"])
        areas.append(float(a.get("area", bw * bh)))
    if (h, w) != (H, W):
        cover = cv2.resize(obj.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        icover = cv2.resize(ign.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    else:
        cover, icover = obj.astype(np.float32), ign.astype(np.float32)
    objects = (cover >= 0.5) & (icover == 0)
    left_out = ~objects & ((cover > 0) | (icover > 0))
    bx = xywh_to_xyxy(torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)) * scale
    return torch.from_numpy(objects), torch.from_numpy(left_out), bx, torch.tensor(areas)


def object_max(heat: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """``Tensor[N]``: maximum of ``heat (Tensor[h, w])`` inside each box (at least the pixel it lies on)."""
    h, w = heat.shape
    out = []
    for x1, y1, x2, y2 in boxes.tolist():  # benchmark bookkeeping, a few boxes per image
        c1, r1 = min(int(math.floor(x1)), w - 1), min(int(math.floor(y1)), h - 1)
        c2, r2 = max(c1 + 1, int(math.ceil(x2))), max(r1 + 1, int(math.ceil(y2)))
        out.append(float(heat[r1:r2, c1:c2].max()))
    return torch.tensor(out, dtype=torch.float32)


class Accumulator:
    """Collects per-image samples of one method, grouped by sea condition."""

    def __init__(self) -> None:
        self.scores: Dict[str, List[torch.Tensor]] = defaultdict(list)
        self.labels: Dict[str, List[torch.Tensor]] = defaultdict(list)
        self.weights: Dict[str, List[torch.Tensor]] = defaultdict(list)
        self.obj_max: Dict[str, List[torch.Tensor]] = defaultdict(list)
        self.touched: Dict[str, List[torch.Tensor]] = defaultdict(list)
        self.sizes: Dict[str, List[torch.Tensor]] = defaultdict(list)
        self.flag_boxes: Dict[str, List[float]] = defaultdict(list)
        self.flag_mask: Dict[str, List[float]] = defaultdict(list)
        self.n_rois: Dict[str, List[int]] = defaultdict(list)
        self.seconds: List[float] = []

    def add(self, cond, heat, res, obj, left_out, gt_boxes, areas, gen, seconds):
        h, w = heat.shape
        flat = heat.reshape(-1).float().cpu()
        valid = ~left_out.reshape(-1)
        pos_idx = torch.nonzero(obj.reshape(-1) & valid).reshape(-1)
        neg_idx = torch.nonzero(~obj.reshape(-1) & valid).reshape(-1)
        for idx, cap, label in ((pos_idx, MAX_POS, True), (neg_idx, MAX_NEG, False)):
            if idx.numel() == 0:
                continue
            # uniform sampling with replacement: unbiased for the pooled AUROC
            take = idx if idx.numel() <= cap else idx[torch.randint(0, idx.numel(), (cap,), generator=gen)]
            self.scores[cond].append(flat[take])
            self.labels[cond].append(torch.full((take.numel(),), label))
            self.weights[cond].append(torch.full((take.numel(),), idx.numel() / take.numel(), dtype=torch.float64))
        self.obj_max[cond].append(object_max(heat, gt_boxes))
        self.touched[cond].append(boxes_touched(gt_boxes, res["boxes"].cpu()))
        self.sizes[cond].append(areas)
        self.flag_boxes[cond].append(union_share(res["boxes"].cpu(), h, w))
        self.flag_mask[cond].append(float((heat > res["threshold"]).float().mean()))
        self.n_rois[cond].append(int(res["boxes"].shape[0]))
        self.seconds.append(seconds)

    def summary(self, conds: List[str]) -> dict:
        s = torch.cat([x for c in conds for x in self.scores[c]])
        y = torch.cat([x for c in conds for x in self.labels[c]])
        wt = torch.cat([x for c in conds for x in self.weights[c]])
        touched = torch.cat([x for c in conds for x in self.touched[c]] or [torch.zeros(0, dtype=torch.bool)])
        sizes = torch.cat([x for c in conds for x in self.sizes[c]] or [torch.zeros(0)])
        out = {
            "images": sum(len(self.flag_boxes[c]) for c in conds),
            "objects": int(touched.numel()),
            "pixel_auroc": round(weighted_auroc(s, y, wt), 4),
            "object_recall": round(float(touched.float().mean()), 4) if touched.numel() else None,
            "flagged_boxes": round(float(np.mean([v for c in conds for v in self.flag_boxes[c]])), 4),
            "flagged_mask": round(float(np.mean([v for c in conds for v in self.flag_mask[c]])), 4),
            "rois_per_image": round(float(np.mean([v for c in conds for v in self.n_rois[c]])), 2),
        }
        for name, lo, hi in (("small", 0, 32 ** 2), ("medium", 32 ** 2, 96 ** 2), ("large", 96 ** 2, float("inf"))):
            sel = (sizes >= lo) & (sizes < hi)
            out[f"recall_{name}"] = round(float(touched[sel].float().mean()), 4) if sel.any() else None
            out[f"objects_{name}"] = int(sel.sum())
        return out

    def sweep(self) -> dict:
        conds = list(self.scores)
        s = torch.cat([x for c in conds for x in self.scores[c]]).double()
        wt = torch.cat([x for c in conds for x in self.weights[c]])
        omax = torch.cat([x for c in conds for x in self.obj_max[c]]).double()
        order = torch.argsort(s)
        cw = torch.cumsum(wt[order], 0)
        qs = torch.tensor(SWEEP_QUANTILES, dtype=torch.float64)
        idx = torch.searchsorted(cw / cw[-1], qs).clamp(max=len(s) - 1)
        thr = s[order][idx]
        flagged = [float((wt * (s > t)).sum() / wt.sum()) for t in thr]
        recall = [float((omax > t).double().mean()) for t in thr]
        ok = [r for f, r in zip(flagged, recall) if f <= 0.10]
        return {"flagged": [round(v, 5) for v in flagged], "recall": [round(v, 4) for v in recall],
                "recall_at_10pct": round(max(ok), 4) if ok else None}


def run(args: argparse.Namespace) -> dict:
    from maritime_sod.data.coco import load_coco
    from maritime_sod.data.image import load_image
    from maritime_sod.utils.progress import progress
    from maritime_sod.tiling.scaling import resize_image
    from maritime_sod.eval.coco_eval import altitude_label, altitude_order
    from maritime_sod.meta import frame_geometry
    from maritime_sod.vae import OtsuProposer, RoiProposer, load_vae

    torch.manual_seed(0)
    if args.threads:
        torch.set_num_threads(args.threads)
    ann = ensure_test_set(args.data, args.seed)
    coco = load_coco(ann)
    image_dir = Path(args.images) if args.images else ann.parent / "images"
    images = coco["images"][: args.limit] if args.limit else coco["images"]
    vae = load_vae(args.weights)
    # threshold, frame quantile and error: RoiProposer's defaults (the shipped ones) unless given
    given = {k: v for k, v in (("threshold", args.threshold), ("frame_quantile", args.frame_quantile),
                               ("error", args.error)) if v is not None}
    vae_prop = RoiProposer(vae, samples=args.samples, pool=args.pool,
                           smoothing=None if args.smoothing == "none" else args.smoothing, min_score=args.min_score,
                           min_peak=args.min_peak, background_quantile=args.background_quantile, **given)
    otsu = OtsuProposer()
    methods = [("vae", vae_prop), ("otsu", otsu)]
    if args.fine:
        fine = RoiProposer(vae, threshold=args.fine_threshold, samples=args.samples, pool=args.pool, smoothing=None,
                           min_score=args.min_score, scaling=args.fine, error=vae_prop.error,
                           error_kwargs=vae_prop.error_kwargs)
        methods.insert(1, ("vae_fine", fine))
    if not args.no_altitude:
        methods.insert(1, ("vae_altitude", vae_prop))
    acc = {name: Accumulator() for name, _ in methods}
    ms_bins: Dict[str, Dict[str, List[float]]] = {name: defaultdict(list) for name, _ in methods}
    gen = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    for im in progress(images, desc="anomaly_roi", force=True, min_interval=15.0):
        cond = im.get("sea_condition") or (im.get("meta") or {}).get("sea_condition") or "unknown"
        image = load_image(image_dir / im["file_name"])
        H, W = image.shape[1:]
        scale = min(1.0, args.max_side / max(H, W)) if args.max_side else 1.0
        if scale < 1.0:
            image = resize_image(image, (max(1, round(H * scale)), max(1, round(W * scale))))[0].clamp(0, 1)
        obj, left_out, boxes, areas = gt_masks(coco, im, scale)
        # altitude and camera as the detectors read them (meta keys, camera guessed from the original size)
        ((altitude, camera, _),) = frame_geometry([(int(im["height"]), int(im["width"]))], None, [im])
        for name, prop in methods:
            t = time.perf_counter()
            if name == "vae_altitude":
                res = prop([image], altitudes=[altitude], cameras=[camera])[0]
            else:
                res = prop([image])[0]
            sec = time.perf_counter() - t
            acc[name].add(cond, res["heatmap"].cpu(), res, obj, left_out, boxes, areas, gen, sec)
            ms_bins[name][altitude_label(altitude)].append(1000.0 * sec)
    conds = sorted({c for a in acc.values() for c in a.flag_boxes})
    result = {
        "benchmark": "anomaly_roi",
        "data": str(ann.relative_to(ROOT)) if ann.is_relative_to(ROOT) else str(ann),
        "images": len(images),
        "weights": str(args.weights or "maritime_sod/weights/vae_compact.pt"),
        "vae_settings": {"threshold": vae_prop.threshold, "frame_quantile": vae_prop.frame_quantile,
                         "error": vae_prop.error, "error_kwargs": vae_prop.error_kwargs, "pool": args.pool,
                         "smoothing": args.smoothing, "samples": args.samples, "min_score": vae_prop.min_score,
                         "min_peak": vae_prop.min_peak, "background_quantile": args.background_quantile,
                         "scaling": "thesis (Table 3.3)"},
        "baseline": "OpenCV Otsu on the 8-bit grayscale image, minority class as foreground",
        "eval_max_side": args.max_side,
        "methods": {},
        "seconds_total": round(time.perf_counter() - t0, 1),
        "machine": f"{platform.machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads",
    }
    order = altitude_order()
    for name, a in acc.items():
        result["methods"][name] = {
            "overall": a.summary(conds),
            "by_sea_condition": {c: a.summary([c]) for c in conds},
            "sweep": a.sweep(),
            "seconds_per_image": round(float(np.mean(a.seconds)), 3),
            "ms_by_altitude": {b: {"images": len(v), "ms_per_image": round(float(np.mean(v)), 1)}
                               for b, v in sorted(ms_bins[name].items(), key=lambda kv: order.index(kv[0]))},
        }
    o = result["methods"]["otsu"]
    result["targets"] = {}
    for name in [m for m in result["methods"] if m != "otsu"]:
        v = result["methods"][name]
        result["targets"][name] = {
            "auroc_above_baseline_every_condition": all(
                v["by_sea_condition"][c]["pixel_auroc"] > o["by_sea_condition"][c]["pixel_auroc"] for c in conds),
            "recall_ge_0.9": (v["overall"]["object_recall"] or 0) >= 0.9,
            "flagged_boxes_le_0.1": v["overall"]["flagged_boxes"] <= 0.10,
        }
    if args.fine:
        result["vae_fine_settings"] = {"threshold": args.fine_threshold, "pool": args.pool, "smoothing": "none",
                                       "samples": args.samples, "min_score": vae_prop.min_score, "side": args.fine,
                                       "scaling": f"shorter side {args.fine} (beyond the thesis: 4x the patches)"}
    return result


def plot(result: dict, path: Path) -> Optional[Path]:
    plt = pyplot()
    if plt is None:
        return None
    names = list(result["methods"])
    fine = result.get("vae_fine_settings", {})
    labels_of = {"vae": "VAE, Table 3.3 scaling", "vae_altitude": "VAE, altitude-aware scale", "vae_fine": f"VAE, shorter side {fine.get('side')}",
                 "otsu": "Otsu on gray (baseline)"}
    conds = list(result["methods"]["vae"]["by_sea_condition"])
    fig, axes = plt.subplots(1, 3, figsize=(18, 5))
    x = np.arange(len(conds) + 1)
    labels = conds + ["overall"]
    width = 0.8 / len(names)

    def series(m, key):
        return [m["by_sea_condition"][c][key] or 0 for c in conds] + [m["overall"][key] or 0]

    for i, name in enumerate(names):
        off = (i - (len(names) - 1) / 2) * width
        axes[0].bar(x + off, series(result["methods"][name], "pixel_auroc"), width, label=labels_of.get(name, name))
        axes[1].bar(x + off, series(result["methods"][name], "object_recall"), width, label=f"{labels_of.get(name, name)}")
        axes[1].scatter(x + off, series(result["methods"][name], "flagged_boxes"), marker="_", s=120, color="k",
                        zorder=3, label="share flagged (ROI boxes)" if i == 0 else None)
        m = result["methods"][name]
        axes[2].plot(m["sweep"]["flagged"], m["sweep"]["recall"], label=labels_of.get(name, name))
    for ax in axes[:2]:
        ax.set_xticks(x, labels, rotation=35, ha="right")
    axes[0].set_ylim(0.4, 1.1)
    axes[0].set_ylabel("pixel AUROC")
    axes[0].legend(loc="upper center", ncol=2, fontsize=7)
    axes[0].set_title("pixel AUROC by sea condition")
    axes[1].axhline(0.9, color="k", lw=0.8, ls="--")
    axes[1].axhline(0.1, color="gray", lw=0.8, ls=":")
    axes[1].set_ylim(0, 1.25)
    axes[1].set_ylabel("object recall (bars), share flagged (ticks)")
    axes[1].set_title("ROIs at the default settings")
    axes[1].legend(fontsize=7, loc="upper center", ncol=2)
    axes[2].axvline(0.1, color="gray", lw=0.8, ls=":")
    axes[2].axhline(0.9, color="k", lw=0.8, ls="--")
    axes[2].set_xscale("log")
    axes[2].set_xlabel("share of pixels flagged (one absolute threshold)")
    axes[2].set_ylabel("object recall")
    axes[2].set_title("recall vs flagged (threshold sweep)")
    axes[2].legend(fontsize=8)
    fig.suptitle(f"anomaly ROI proposal, synthetic 'default' set ({result['images']} images)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=90)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--limit", type=int, default=None, help="first N images only")
    p.add_argument("--data", default=None, help="COCO file with RLE masks (default: synthetic 'default' set)")
    p.add_argument("--images", default=None, help="image folder (default: <data dir>/images)")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated default set")
    p.add_argument("--weights", default=None, help="VAE checkpoint (default: shipped compact)")
    p.add_argument("--threshold", default=None,
                   help="yen | otsu | triangle | percentile | background | frame | float (default: RoiProposer's, "
                        "frame)")
    p.add_argument("--frame-quantile", type=float, default=None,
                   help="percentile of each frame's block map for --threshold frame (default: RoiProposer's, 97)")
    p.add_argument("--error", default=None, choices=["mse", "glitter"],
                   help="per-pixel error of the VAE score (default: the checkpoint's calibrated one)")
    p.add_argument("--min-score", type=float, default=None, help="absolute floor (default: calibrated)")
    p.add_argument("--min-peak", type=float, default=None, help="drop ROIs whose peak is below (default: off)")
    p.add_argument("--background-quantile", type=float, default=97.5, help="for --threshold background")
    p.add_argument("--pool", type=int, default=4)
    p.add_argument("--smoothing", default="none", choices=["knn", "median", "none"])
    p.add_argument("--samples", type=int, default=1, help="VAE reconstructions per patch (default 1, the proposer's)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--max-side", type=int, default=1920,
                   help="evaluate at the original size capped to this longest side (default 1920; 0 = original)")
    p.add_argument("--out", default=str(RESULTS / "anomaly_roi.json"))
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--no-altitude", action="store_true",
                   help="skip the vae_altitude row (the VAE at the altitude-aware scale of each image's meta)")
    p.add_argument("--fine", type=int, default=None, metavar="SIDE",
                   help="also run the VAE with the shorter side scaled to SIDE (e.g. 1024: 4x the patches of "
                        "Table 3.3) as method 'vae_fine'")
    p.add_argument("--fine-threshold", default="frame",
                   help="threshold of the 'vae_fine' run (default frame, RoiProposer's default)")
    args = p.parse_args(argv)
    try:
        args.threshold = None if args.threshold is None else float(args.threshold)
    except ValueError:
        pass
    result = run(args)
    out = Path(args.out)
    if not args.no_plot:
        png = plot(result, out.with_suffix(".png"))
        if png:
            result["figure"] = png.name
    atomic_write_json(out, result, indent=1)
    for name, m in result["methods"].items():
        ov = m["overall"]
        print(f"{name}: AUROC {ov['pixel_auroc']}, recall {ov['object_recall']}, flagged boxes {ov['flagged_boxes']}, "
              f"mask {ov['flagged_mask']}, ROIs/img {ov['rois_per_image']}, recall@10% {m['sweep']['recall_at_10pct']}")
        for c, s in m["by_sea_condition"].items():
            print(f"   {c:18s} AUROC {s['pixel_auroc']}  recall {s['object_recall']}  flagged {s['flagged_boxes']}")
    print(f"targets: {json.dumps(result['targets'])}  ({result['seconds_total']} s) -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Paired bootstrap over images: a confidence interval for the difference of a metric between two detectors.

Method
------
The images are the sampling unit. For b = 1..B, draw n image ids with replacement from the n images of the
ground truth (`bootstrap_indices`, NumPy's default generator with a fixed seed); evaluate both prediction sets on
that same resampled set; the difference metric(A) - metric(B) is sample b. The interval is the percentile
interval of the B samples (95 %: the 2.5th and 97.5th percentiles, NumPy's linear interpolation). A resampled
set is a new COCO set in which every drawn image is a separate image (`resample_coco`: ids renumbered 1..n in
draw order, annotations and detections copied and renumbered), so an image drawn twice counts twice.

Two ways to evaluate a resampled set, with the same result:

* reference: any `metric_fn(gt, predictions) -> float` on the `resample_coco` set (one COCOeval per sample and
  prediction set: slow, B x 2 evaluations);
* fast, exact for COCO AP (`CocoAP`, `MatchTable`): COCOeval matches each (image, category) independently of every
  other, so the per-image match tables (scores, true/false positive and ignore flags of up to 100 detections,
  number of non-ignored ground-truth boxes) are computed once with pycocotools' `evaluate()`; a resampled set's AP
  concatenates the tables of the drawn images in draw order and repeats `COCOeval.accumulate()`'s arithmetic (stable
  sort by score, cumulative sums, interpolated precision at the 101 recall thresholds, mean over the classes with
  ground truth). The result equals `evaluate_coco` on the `resample_coco` set (tested to 1e-12; same operations in
  the same order). One proviso: pycocotools treats a ground-truth box with annotation id 0 as never matched;
  `resample_coco` renumbers from 1, the tables keep the original ids.

A resample in which a metric is undefined (no ground truth of that kind: evaluate_coco's -1) gives no sample: it is
dropped and counted in `num_undefined`.
"""
from __future__ import annotations

import copy
import math
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from .coco_eval import PathLike, coco_category_ids, coco_pair, load_inputs, quiet_pycocotools
from ..validation import check_int

__all__ = ["bootstrap_indices", "percentile_interval", "resample_coco", "MatchTable", "CocoAP", "paired_bootstrap",
           "COCO_AP_KEYS"]

#: Keys `CocoAP` computes: (IoU threshold, COCO area range), as evaluate_coco defines them.
COCO_AP_KEYS: Dict[str, Tuple[float, str]] = {
    "AP50": (0.5, "all"), "AP75": (0.75, "all"),
    "AP50_small": (0.5, "small"), "AP50_medium": (0.5, "medium"), "AP50_large": (0.5, "large"),
}


def bootstrap_indices(num_images: int, num_samples: int, seed: int = 0) -> np.ndarray:
    """Image positions drawn with replacement.

    Args:
        num_images: n, images in the set (>= 1).
        num_samples: B (>= 1).
        seed: seed of `numpy.random.default_rng`; the same (n, B, seed) always gives the same draws.

    Returns:
        ndarray[B, n] int64 of positions in 0..n-1.
    """
    n = check_int("num_images", num_images, 1)
    b = check_int("num_samples", num_samples, 1)
    return np.random.default_rng(seed).integers(0, n, size=(b, n), dtype=np.int64)


def percentile_interval(samples: Sequence[float], level: float = 0.95) -> Tuple[float, float]:
    """The central `level` percentile interval of `samples` (NaN, NaN when there are none)."""
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0.0 < float(level) < 1.0:
        raise ValueError(f"level: expected a number in (0, 1), got {level!r}")
    values = np.asarray(samples, dtype=np.float64)
    if values.size == 0:
        return float("nan"), float("nan")
    tail = 100.0 * (1.0 - float(level)) / 2.0
    low, high = np.percentile(values, [tail, 100.0 - tail])
    return float(low), float(high)


def _image_order(data: Mapping[str, Any]) -> List[int]:
    """The image ids in the order COCOeval uses them (sorted)."""
    return sorted(int(im["id"]) for im in data["images"])


def resample_coco(gt: Mapping[str, Any], predictions: Sequence[Mapping[str, Any]], image_ids: Sequence[int]
                  ) -> Tuple[Dict[str, Any], List[Dict[str, Any]]]:
    """A resampled COCO set in which each entry of `image_ids` is a separate image.

    Args:
        gt: COCO ground-truth dict (not modified).
        predictions: COCO results list of that ground truth (not modified).
        image_ids: ids of `gt` images, repeats allowed; entry j becomes image j + 1.

    Returns:
        (gt', predictions'): image ids 1..len(image_ids) in that order, annotation ids 1..M (in image order, then
        the original order), every other field copied.

    Raises:
        ValueError: an id that is not a `gt` image.
    """
    images = {int(im["id"]): im for im in gt["images"]}
    anns: Dict[int, List[Mapping[str, Any]]] = {}
    for a in gt.get("annotations", []):
        anns.setdefault(int(a["image_id"]), []).append(a)
    dets: Dict[int, List[Mapping[str, Any]]] = {}
    for d in predictions:
        dets.setdefault(int(d["image_id"]), []).append(d)
    new_images, new_anns, new_dets = [], [], []
    for j, image_id in enumerate(image_ids, start=1):
        if int(image_id) not in images:
            raise ValueError(f"image_ids: {image_id!r} is not an image id of the ground truth")
        new_images.append({**copy.deepcopy(images[int(image_id)]), "id": j})
        for a in anns.get(int(image_id), []):
            new_anns.append({**copy.deepcopy(a), "id": len(new_anns) + 1, "image_id": j})
        for d in dets.get(int(image_id), []):
            new_dets.append({**copy.deepcopy(d), "image_id": j})
    out = {k: copy.deepcopy(v) for k, v in gt.items() if k not in ("images", "annotations")}
    out.update(images=new_images, annotations=new_anns)
    return out, new_dets


class MatchTable:
    """Per-image COCO match tables of one prediction set, for exact AP on resampled image sets (module docstring).

    Args:
        gt: ground-truth COCO path or dict.
        predictions: COCO results path or list, or detector outputs.
        iou_thresholds: IoU thresholds to tabulate (default 0.5).
        categories: evaluated category ids (default as evaluate_coco's "coco" protocol: every GT category but 0).

    Attributes:
        image_ids (list of int): the images, in COCOeval's (sorted) order; `ap` takes positions in this list.
        categories (list of int).
    """

    AREAS: Tuple[str, ...] = ("all", "small", "medium", "large")

    def __init__(self, gt: Union[PathLike, Mapping[str, Any]],
                 predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
                 iou_thresholds: Sequence[float] = (0.5,), categories: Optional[Sequence[int]] = None) -> None:
        from pycocotools.cocoeval import COCOeval

        thresholds = [float(t) for t in iou_thresholds]
        if not thresholds or not all(0.0 < t <= 1.0 for t in thresholds):
            raise ValueError(f"iou_thresholds: expected numbers in (0, 1], got {list(iou_thresholds)!r}")
        data, results, _ = load_inputs(gt, predictions)
        names = {c["id"]: str(c.get("name", c["id"])) for c in data["categories"]}
        self.categories = coco_category_ids(names, "coco", categories)
        self.image_ids = _image_order(data)
        self.iou_thresholds = thresholds
        coco_gt, coco_dt = coco_pair(data, results)
        E = COCOeval(coco_gt, coco_dt, "bbox")
        E.params.catIds = list(self.categories)
        E.params.iouThrs = np.array(thresholds)
        E.params.maxDets = [100]
        with quiet_pycocotools(False):
            E.evaluate()
        self.recall_thresholds = np.asarray(E.params.recThrs, dtype=np.float64)
        assert list(E.params.areaRngLbl) == list(self.AREAS)
        n_img, n_area, n_t = len(self.image_ids), len(self.AREAS), len(thresholds)
        # per (category, area): detections of all images concatenated in image order, and per-image segments
        self._tables = {}
        for k in range(len(self.categories)):
            for a in range(n_area):
                scores, tps, fps, lengths = [], [], [], np.zeros(n_img, dtype=np.int64)
                npig = np.zeros(n_img, dtype=np.int64)
                present = np.zeros(n_img, dtype=bool)
                for i in range(n_img):
                    e = E.evalImgs[k * n_area * n_img + a * n_img + i]
                    if e is None:
                        continue
                    present[i] = True
                    dtm, dtig = e["dtMatches"][:, :100], e["dtIgnore"][:, :100]
                    scores.append(np.asarray(e["dtScores"][:100], dtype=np.float64))
                    tps.append(np.logical_and(dtm, np.logical_not(dtig)))
                    fps.append(np.logical_and(np.logical_not(dtm), np.logical_not(dtig)))
                    lengths[i] = len(e["dtScores"][:100])
                    npig[i] = np.count_nonzero(e["gtIgnore"] == 0)
                starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
                self._tables[k, a] = (
                    np.concatenate(scores) if scores else np.zeros(0),
                    np.concatenate(tps, axis=1) if tps else np.zeros((n_t, 0), dtype=bool),
                    np.concatenate(fps, axis=1) if fps else np.zeros((n_t, 0), dtype=bool),
                    starts, lengths, npig, present)

    def _check_positions(self, positions: Any) -> np.ndarray:
        idx = np.asarray(positions, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self.image_ids)):
            raise ValueError(f"positions: expected image positions in 0..{len(self.image_ids) - 1}, got "
                             f"{idx.min()}..{idx.max()}")
        return idx

    def precision(self, positions: Optional[Sequence[int]] = None, iou: float = 0.5, area: str = "all") -> np.ndarray:
        """Interpolated precision [R, K] (101 recall thresholds x categories; -1 for a category without ground
        truth there) of the image set `positions` (default: every image once), as COCOeval.accumulate gives it."""
        if area not in self.AREAS:
            raise ValueError(f"area: expected one of {list(self.AREAS)}, got {area!r}")
        matches = [t for t, v in enumerate(self.iou_thresholds) if math.isclose(v, iou)]
        if not matches:
            raise ValueError(f"iou: expected one of the tabulated thresholds {self.iou_thresholds}, got {iou!r}")
        t = matches[0]
        idx = np.arange(len(self.image_ids)) if positions is None else self._check_positions(positions)
        a = self.AREAS.index(area)
        rec = self.recall_thresholds
        out = -np.ones((rec.size, len(self.categories)))
        for k in range(len(self.categories)):
            scores, tps, fps, starts, lengths, npig, present = self._tables[k, a]
            if not present[idx].any():
                continue
            n_pos = int(npig[idx].sum())
            if n_pos == 0:
                continue
            lens = lengths[idx]
            total = int(lens.sum())
            # indices of the drawn images' detections, concatenated in draw order
            seg = np.repeat(starts[idx] - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens) + np.arange(total)
            order = np.argsort(-scores[seg], kind="mergesort")
            tp = np.cumsum(tps[t, seg][order]).astype(float)
            fp = np.cumsum(fps[t, seg][order]).astype(float)
            q = np.zeros(rec.size)
            if total:
                rc = tp / n_pos
                pr = tp / (fp + tp + np.spacing(1))
                pr = np.maximum.accumulate(pr[::-1])[::-1]
                inds = np.searchsorted(rc, rec, side="left")
                valid = inds < total
                q[valid] = pr[inds[valid]]
            out[:, k] = q
        return out

    def ap(self, positions: Optional[Sequence[int]] = None, iou: float = 0.5, area: str = "all") -> float:
        """AP of the image set `positions` (mean of the defined precision values; -1 when none is defined)."""
        p = self.precision(positions, iou=iou, area=area)
        defined = p[p > -1]
        return float(np.mean(defined)) if defined.size else -1.0


class CocoAP:
    """A COCO AP metric for `paired_bootstrap`: one or more of `COCO_AP_KEYS` ("AP50", "AP50_small", ...).

    Called as `metric(gt, predictions)` it runs evaluate_coco (the reference); `prepare(gt, predictions)` builds a
    `MatchTable` once and returns `f(positions)` for resampled sets (exact, fast). Values are floats for one key
    and dicts for several; undefined values (evaluate_coco's -1) are NaN.

    Args:
        *keys: metric names (default "AP50").
        categories: evaluated category ids (default: every GT category but 0).
    """

    def __init__(self, *keys: str, categories: Optional[Sequence[int]] = None) -> None:
        keys = keys or ("AP50",)
        for key in keys:
            if key not in COCO_AP_KEYS:
                raise ValueError(f"keys: expected names from {list(COCO_AP_KEYS)}, got {key!r}")
        self.keys = tuple(keys)
        self.categories = None if categories is None else list(categories)

    def _pack(self, values: Dict[str, float]) -> Union[float, Dict[str, float]]:
        values = {k: (float("nan") if v < 0 else float(v)) for k, v in values.items()}
        return values[self.keys[0]] if len(self.keys) == 1 else values

    def __call__(self, gt, predictions) -> Union[float, Dict[str, float]]:
        from .coco_eval import evaluate_coco

        result = evaluate_coco(gt, predictions, categories=self.categories)
        return self._pack({k: result[k] for k in self.keys})

    def prepare(self, gt, predictions) -> Callable[[Optional[np.ndarray]], Union[float, Dict[str, float]]]:
        ious = sorted({COCO_AP_KEYS[k][0] for k in self.keys})
        table = MatchTable(gt, predictions, iou_thresholds=ious, categories=self.categories)

        def evaluate(positions: Optional[np.ndarray] = None):
            return self._pack({k: table.ap(positions, *COCO_AP_KEYS[k]) for k in self.keys})

        return evaluate


def _summary(delta: float, samples: List[float], level: float) -> Dict[str, Any]:
    kept = [s for s in samples if math.isfinite(s)]
    low, high = percentile_interval(kept, level)
    return {"delta": delta, "mean": float(np.mean(kept)) if kept else float("nan"), "low": low, "high": high,
            "level": float(level), "num_samples": len(kept), "num_undefined": len(samples) - len(kept),
            "samples": kept}


def paired_bootstrap(
    gt: Union[PathLike, Mapping[str, Any]],
    preds_a: Union[PathLike, Sequence[Mapping[str, Any]]],
    preds_b: Union[PathLike, Sequence[Mapping[str, Any]]],
    metric_fn: Union[Callable[..., Any], CocoAP],
    num_samples: int = 200,
    seed: int = 0,
    level: float = 0.95,
) -> Dict[str, Any]:
    """Paired bootstrap interval of metric(A) - metric(B) over images (module docstring).

    Args:
        gt: ground-truth COCO path or dict.
        preds_a, preds_b: two prediction sets for that ground truth (COCO results paths or lists, or detector
            outputs).
        metric_fn: `f(gt, predictions) -> float` (or dict of floats), evaluated on `resample_coco` sets; or an
            object with `prepare(gt, predictions) -> g(positions)` (e.g. `CocoAP`), evaluated on image positions
            of the sorted image ids (fast path).
        num_samples: B >= 1 resamples; the same draws for both sets.
        seed: seed of the draws (`bootstrap_indices`).
        level: interval coverage in (0, 1).

    Returns:
        dict(delta: metric(A) - metric(B) on the full set, mean: mean of the samples, low / high: the percentile
        interval, samples: the B differences, num_samples (kept), num_undefined (dropped: NaN in either), level);
        for a metric returning a dict, such a dict per key.

    Raises:
        ValueError: bad inputs, `num_samples` < 1, `level` outside (0, 1), a ground truth without images.
    """
    check_int("num_samples", num_samples, 1)
    percentile_interval([], level)  # checks level
    data, results_a, _ = load_inputs(gt, preds_a)
    _, results_b, _ = load_inputs(data, preds_b)
    image_ids = _image_order(data)
    if not image_ids:
        raise ValueError("gt: expected at least one image to resample, got none")
    draws = bootstrap_indices(len(image_ids), num_samples, seed)
    if hasattr(metric_fn, "prepare"):
        fa, fb = metric_fn.prepare(data, results_a), metric_fn.prepare(data, results_b)
        full_a, full_b = fa(None), fb(None)
        pairs = ((fa(idx), fb(idx)) for idx in draws)
    else:
        full_a, full_b = metric_fn(data, results_a), metric_fn(data, results_b)
        ids = np.asarray(image_ids, dtype=np.int64)

        def resampled(idx):
            g, pa = resample_coco(data, results_a, ids[idx].tolist())
            _, pb = resample_coco(data, results_b, ids[idx].tolist())
            return metric_fn(g, pa), metric_fn(g, pb)

        pairs = (resampled(idx) for idx in draws)
    pairs = list(pairs)
    if isinstance(full_a, Mapping):
        return {key: _summary(float(full_a[key]) - float(full_b[key]),
                              [float(a[key]) - float(b[key]) for a, b in pairs], level) for key in full_a}
    return _summary(float(full_a) - float(full_b), [float(a) - float(b) for a, b in pairs], level)

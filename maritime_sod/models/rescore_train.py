"""Training the candidate classifier of `maritime_sod.models.rescore` on the detector's own candidates.

1. `mine_candidates`: run a detection pipeline (the shipped detector's DSS v2 pipeline without the rescorer, as
   `maritime-sod train-rescorer` builds it) on training frames, keep each frame's candidates (score >=
   `min_score`, the `max_per_image` best), add `gt_copies` jittered copies of every ground-truth box (so objects
   the detector scores low still teach the classifier), crop them all (`candidate_crops`) and label them by IoU with
   the ground truth (`label_candidates`): the class of the best-matching object at IoU >= 0.5, background below 0.3,
   ignored in between (part boxes of an object are neither). Each candidate also keeps its best match among the
   objects (`match_candidates`: IoU, the share of the candidate inside it, its class, the box deltas to it), so
   that training can relabel part boxes and regress boxes without mining again.
2. `train_classifier`: cross-entropy (label smoothing 0.05) with AdamW and a one-cycle schedule, flips and
   quarter turns (a nadir view has no up) and a brightness jitter. With a box head (`RescorerConfig.box_head`)
   also a smooth-L1 loss on the box deltas of candidates matched to an object, and with `part_cover` the part
   boxes of an object (inside it, IoU >= `part_iou`) take its class: the refined box is then the object's.

The frames must not be those the fusion weight or the benchmarks are chosen on.
"""
from __future__ import annotations

import time
from typing import Callable, Dict, Iterable, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

from ..tiling.boxes import box_cover
from ..validation import check_fraction, check_int, check_number
from .rescore import (CandidateClassifier, RescorerConfig, box_log_side, candidate_crops, candidate_windows,
                      encode_box_deltas, mirror_x_deltas, mirror_y_deltas, transpose_deltas)

__all__ = ["label_candidates", "match_candidates", "part_box_labels", "jitter_boxes", "part_boxes", "mine_candidates",
           "merge_mined", "train_classifier", "augment_crops", "MINED_KEYS", "MATCH_KEYS"]

#: Keys of a mined set (`mine_candidates`): crops uint8 [N, 3, S, S], log_side [N], labels [N] (-1 ignored),
#: scores [N] (-1 for a copy of a ground-truth box: jittered or a part box), image_ids [N].
MINED_KEYS = ("crops", "log_side", "labels", "scores", "image_ids")
#: Keys of a mined set's matches (`match_candidates`; sets mined before them lack them): match_iou [N],
#: match_cover [N], match_class [N] (0: no object overlaps), box_deltas [N, 4] (NaN where no object overlaps).
MATCH_KEYS = ("match_iou", "match_cover", "match_class", "box_deltas")


def label_candidates(boxes: Tensor, gt_boxes: Tensor, gt_labels: Tensor, positive_iou: float = 0.5,
                     negative_iou: float = 0.3) -> Tensor:
    """The classifier's target of each candidate.

    Args:
        boxes (Tensor[K, 4]), gt_boxes (Tensor[G, 4]): x1, y1, x2, y2 in pixels of one frame.
        gt_labels (LongTensor[G]): class ids; 0 marks an ignored region (its matches are ignored, not positive).
        positive_iou: IoU with the best-matching object from which a candidate takes its class.
        negative_iou: below this IoU with every object a candidate is background (0); in between: -1 (ignored).

    Returns:
        LongTensor[K] on the boxes' device: the class id, 0 (background) or -1 (ignored).
    """
    from torchvision.ops import box_iou

    positive_iou = check_fraction("positive_iou", positive_iou)
    negative_iou = check_fraction("negative_iou", negative_iou)
    if negative_iou > positive_iou:
        raise ValueError(f"negative_iou: expected <= positive_iou {positive_iou}, got {negative_iou}")
    k = int(boxes.shape[0])
    if k == 0 or gt_boxes.shape[0] == 0:
        return torch.zeros(k, dtype=torch.long, device=boxes.device)
    iou = box_iou(boxes.float(), gt_boxes.float().to(boxes.device))
    best, arg = iou.max(dim=1)
    cls = gt_labels.to(boxes.device).long()[arg]
    out = torch.full((k,), -1, dtype=torch.long, device=boxes.device)
    out[best < negative_iou] = 0
    pos = (best >= positive_iou) & (cls > 0)
    out[pos] = cls[pos]
    return out


def match_candidates(boxes: Tensor, gt_boxes: Tensor, gt_labels: Tensor, windows: Tensor) -> Dict[str, Tensor]:
    """Each candidate's best-matching object (highest IoU; ignored regions, label 0, are not objects).

    Args:
        boxes (Tensor[K, 4]), gt_boxes (Tensor[G, 4]): x1, y1, x2, y2 in pixels of one frame.
        gt_labels (LongTensor[G]): class ids (0: an ignored region).
        windows (Tensor[K, 4]): the candidates' windows (`candidate_windows`), the unit of the deltas.

    Returns:
        dict of `MATCH_KEYS` on the boxes' device: `match_iou` (Tensor[K]), `match_cover` (the share of the
        candidate's area inside the object), `match_class` (LongTensor[K], 0 where no object overlaps) and
        `box_deltas` (Tensor[K, 4], `encode_box_deltas` to the object; NaN where no object overlaps).
    """
    from torchvision.ops import box_iou

    k = int(boxes.shape[0])
    b = boxes.float()
    keep = gt_labels.to(boxes.device) > 0
    g, gl = gt_boxes.float().to(boxes.device)[keep], gt_labels.to(boxes.device).long()[keep]
    out = {"match_iou": torch.zeros(k, device=boxes.device), "match_cover": torch.zeros(k, device=boxes.device),
           "match_class": torch.zeros(k, dtype=torch.long, device=boxes.device),
           "box_deltas": torch.full((k, 4), float("nan"), device=boxes.device)}
    if k == 0 or g.shape[0] == 0:
        return out
    iou = box_iou(b, g)
    best, arg = iou.max(dim=1)
    m = g[arg]
    hit = best > 0
    out["match_iou"] = best
    out["match_cover"] = box_cover(b, m)
    out["match_class"] = torch.where(hit, gl[arg], torch.zeros_like(arg))
    deltas = encode_box_deltas(b, m, windows)
    out["box_deltas"] = torch.where(hit[:, None], deltas, torch.full_like(deltas, float("nan")))
    return out


def part_box_labels(labels: Tensor, match_iou: Tensor, match_cover: Tensor, match_class: Tensor,
                    part_cover: float = 0.7, part_iou: float = 0.15) -> Tensor:
    """`labels` (LongTensor[N], `label_candidates`) with the part boxes of objects labelled as those objects: a
    candidate with at least `part_cover` of its area inside its best-matching object and IoU >= `part_iou` with
    it takes the object's class (`match_class`), as its refined box should become the object's box."""
    part_cover = check_fraction("part_cover", part_cover)
    part_iou = check_fraction("part_iou", part_iou)
    part = (match_cover >= part_cover) & (match_iou >= part_iou) & (match_class > 0)
    return torch.where(part, match_class, labels)


def jitter_boxes(boxes: Tensor, copies: int = 2, scale_sigma: float = 0.15, shift_sigma: float = 0.1,
                 generator: Optional[torch.Generator] = None) -> Tensor:
    """`copies` randomly perturbed copies of each box, as a detector's boxes of it scatter.

    Each copy keeps the box's centre moved by a normal offset of `shift_sigma` times its width / height and its
    width and height scaled by `exp(N(0, scale_sigma))` each. Returns Tensor[K * copies, 4] (float32; copy j of
    box i at row i * copies + j).
    """
    copies = check_int("copies", copies, minimum=0)
    check_number("scale_sigma", scale_sigma, 0.0)
    check_number("shift_sigma", shift_sigma, 0.0)
    b = boxes.float().repeat_interleave(copies, dim=0)
    if b.shape[0] == 0:
        return b.reshape(0, 4)
    wh = b[:, 2:] - b[:, :2]
    noise = torch.randn((b.shape[0], 4), generator=generator).to(b.device)
    centre = (b[:, :2] + b[:, 2:]) / 2 + noise[:, :2] * shift_sigma * wh
    size = wh * torch.exp(noise[:, 2:] * scale_sigma)
    return torch.cat([centre - size / 2, centre + size / 2], dim=1)


def part_boxes(boxes: Tensor, copies: int = 3, low: float = 0.4, high: float = 0.85,
               generator: Optional[torch.Generator] = None) -> Tensor:
    """`copies` random boxes inside each box, as a detector's boxes of the visible part of an object.

    Each copy's width and height are the box's times a uniform factor in [`low`, `high`] each, at a uniform
    position inside the box. Returns Tensor[K * copies, 4] (float32; copy j of box i at row i * copies + j).
    """
    copies = check_int("copies", copies, minimum=0)
    low, high = check_fraction("low", low), check_fraction("high", high)
    if low > high:
        raise ValueError(f"low: expected <= high {high}, got {low}")
    b = boxes.float().repeat_interleave(copies, dim=0)
    if b.shape[0] == 0:
        return b.reshape(0, 4)
    u = torch.rand((b.shape[0], 4), generator=generator).to(b.device)
    wh = b[:, 2:] - b[:, :2]
    size = wh * (low + (high - low) * u[:, :2])
    start = b[:, :2] + (wh - size) * u[:, 2:]
    return torch.cat([start, start + size], dim=1)


def mine_candidates(pipeline: Optional[Callable], frames: Iterable, config: Optional[RescorerConfig] = None,
                    min_score: float = 0.1, max_per_image: int = 150, gt_copies: int = 2, seed: int = 0,
                    on_frame: Optional[Callable[[int], None]] = None, part_copies: int = 0) -> Dict[str, Tensor]:
    """Labelled crops of a pipeline's candidates on training frames.

    Args:
        pipeline: `pipeline(image, meta) -> dict(boxes, scores, labels)` for one frame (boxes in its pixels);
            None: no detector candidates, only the copies of the ground truth below.
        frames: (image Tensor[3, H, W] uint8 or float, meta dict or None, gt_boxes Tensor[G, 4], gt_labels
            LongTensor[G], image_id int) per frame.
        config: the crop settings (`RescorerConfig`; default the default config).
        min_score, max_per_image: which candidates are kept (score >= min_score, the best max_per_image).
        gt_copies: jittered copies of every ground-truth box added (`jitter_boxes`).
        part_copies: boxes inside every ground-truth box added (`part_boxes`: what a detector's box of the
            visible part of an object looks like; labelled by IoU like the rest, `part_box_labels` relabels them).
        seed: the generator seed of the jitter and the part boxes.
        on_frame: called with the running frame count after each frame (progress).

    Returns:
        dict of `MINED_KEYS` and `MATCH_KEYS` (CPU tensors).
    """
    config = config or RescorerConfig()
    check_fraction("min_score", min_score)
    check_int("max_per_image", max_per_image, minimum=1)
    gen = torch.Generator().manual_seed(int(seed))
    parts: Dict[str, list] = {k: [] for k in MINED_KEYS + MATCH_KEYS}
    count = 0
    check_int("part_copies", part_copies, minimum=0)
    for image, meta, gt_boxes, gt_labels, image_id in frames:
        if pipeline is None:
            scores, order, boxes = torch.zeros(0), torch.zeros(0, dtype=torch.long), torch.zeros((0, 4))
        else:
            with torch.inference_mode():
                out = pipeline(image, meta)
            scores = out["scores"].float().cpu()
            order = torch.sort(scores, descending=True, stable=True)[1]
            order = order[scores[order] >= min_score][:max_per_image]
            boxes = out["boxes"].float().cpu()[order]
        targets = gt_boxes.float().cpu()[gt_labels.cpu() > 0]
        jittered = jitter_boxes(targets, gt_copies, generator=gen)
        if part_copies:
            jittered = torch.cat([jittered, part_boxes(targets, part_copies, generator=gen)])
        allb = torch.cat([boxes, jittered])
        h, w = int(image.shape[-2]), int(image.shape[-1])
        windows = candidate_windows(allb, h, w, context=config.context, min_window=config.min_window)
        crops = candidate_crops(image.cpu(), allb, config.crop_size, config.context, config.min_window,
                                windows=windows)
        parts["crops"].append((crops * 255.0).round().to(torch.uint8))
        parts["log_side"].append(box_log_side(allb))
        parts["labels"].append(label_candidates(allb, gt_boxes.cpu(), gt_labels.cpu()))
        parts["scores"].append(torch.cat([scores[order], torch.full((len(jittered),), -1.0)]))
        parts["image_ids"].append(torch.full((len(allb),), int(image_id), dtype=torch.long))
        for key, v in match_candidates(allb, gt_boxes.cpu(), gt_labels.cpu(), windows).items():
            parts[key].append(v)
        count += 1
        if on_frame is not None:
            on_frame(count)
    s = config.crop_size
    empty = {"crops": torch.zeros((0, 3, s, s), dtype=torch.uint8), "log_side": torch.zeros(0),
             "labels": torch.zeros(0, dtype=torch.long), "scores": torch.zeros(0),
             "image_ids": torch.zeros(0, dtype=torch.long), "match_iou": torch.zeros(0),
             "match_cover": torch.zeros(0), "match_class": torch.zeros(0, dtype=torch.long),
             "box_deltas": torch.zeros((0, 4))}
    return {k: torch.cat(v) if v else empty[k] for k, v in parts.items()}


def merge_mined(sets: Iterable[Dict[str, Tensor]]) -> Dict[str, Tensor]:
    """One mined set from several (`mine_candidates`' dicts, concatenated key by key; the `MATCH_KEYS` only when
    every set has them)."""
    sets = list(sets)
    if not sets:
        raise ValueError("sets: expected at least one mined set, got none")
    for i, d in enumerate(sets):
        missing = [k for k in MINED_KEYS if k not in d]
        if missing:
            raise ValueError(f"sets[{i}]: expected the keys {list(MINED_KEYS)}, missing {missing}")
    keys = MINED_KEYS + (MATCH_KEYS if all(k in d for d in sets for k in MATCH_KEYS) else ())
    return {k: torch.cat([d[k] for d in sets]) for k in keys}


def augment_crops(x: Tensor, gen: torch.Generator, deltas: Optional[Tensor] = None
                  ) -> Tuple[Tensor, Optional[Tensor]]:
    """The training's augmentation of a batch of crops: a random left-right mirror, upside-down flip and quarter
    turns (the same for the batch) and a brightness gain in [0.85, 1.15] per crop.

    Args:
        x (Tensor[B, 3, S, S]): crops, float in [0, 1].
        gen: the random generator.
        deltas (Tensor[B, 4] or None): box deltas (`encode_box_deltas`) that follow the crops (a quarter turn,
            `rot90` from y towards x, moves a point (x, y) of the unit square to (y, 1 - x): a transpose, then an
            upside-down flip).

    Returns:
        (crops Tensor[B, 3, S, S] in [0, 1], deltas Tensor[B, 4] or None).
    """
    if torch.rand((), generator=gen) < 0.5:
        x = x.flip(3)
        deltas = None if deltas is None else mirror_x_deltas(deltas)
    if torch.rand((), generator=gen) < 0.5:
        x = x.flip(2)
        deltas = None if deltas is None else mirror_y_deltas(deltas)
    turns = int(torch.randint(0, 4, (), generator=gen))
    x = torch.rot90(x, turns, (2, 3))
    for _ in range(turns if deltas is not None else 0):
        deltas = mirror_y_deltas(transpose_deltas(deltas))
    gain = 0.85 + 0.3 * torch.rand((x.shape[0], 1, 1, 1), generator=gen)
    return (x * gain).clamp(0.0, 1.0), deltas


def train_classifier(mined: Dict[str, Tensor], config: Optional[RescorerConfig] = None, epochs: int = 6,
                     batch_size: int = 256, lr: float = 2e-3, weight_decay: float = 1e-4,
                     max_minutes: Optional[float] = None, seed: int = 0,
                     log: Optional[Callable[[str], None]] = None, part_cover: Optional[float] = None,
                     part_iou: float = 0.15, box_weight: float = 5.0, box_iou: float = 0.3) -> CandidateClassifier:
    """A `CandidateClassifier` trained on a mined set (ignored samples, label -1, left out).

    Args:
        mined: `mine_candidates` (or `merge_mined`) output.
        config: the classifier's config; its `crop_size` must be the crops'.
        epochs, batch_size, lr, weight_decay: AdamW with a one-cycle schedule over `epochs` passes.
        max_minutes: stop after this much wall time (None: no limit); the schedule is not stretched.
        seed: initialisation, shuffling and augmentation.
        log: called with one line per epoch.
        part_cover, part_iou: label part boxes as their objects (`part_box_labels`; None: as mined).
        box_weight: the share of the box loss (smooth L1, beta 0.02, summed over the four deltas) with a box head.
        box_iou: candidates regressed: matched to an object at IoU >= `box_iou`, and the part boxes.

    Returns:
        the classifier, in eval mode.
    """
    config = config or RescorerConfig()
    check_int("epochs", epochs, minimum=1)
    check_int("batch_size", batch_size, minimum=1)
    check_number("lr", lr, 0.0)
    labels = mined["labels"]
    has_match = all(k in mined for k in MATCH_KEYS)
    if (part_cover is not None or config.box_head) and not has_match:
        raise ValueError(f"mined: part boxes and a box head need the keys {list(MATCH_KEYS)} (mined by this version "
                         "of mine_candidates); this set lacks them")
    part = torch.zeros_like(labels, dtype=torch.bool)
    if part_cover is not None:
        relabelled = part_box_labels(labels, mined["match_iou"], mined["match_cover"], mined["match_class"],
                                     part_cover, part_iou)
        part = relabelled != labels
        labels = relabelled
    check_number("box_weight", box_weight, 0.0)
    box_iou = check_fraction("box_iou", box_iou)
    keep = labels >= 0
    x, s, y = mined["crops"][keep], mined["log_side"][keep].float(), labels[keep]
    if config.box_head:
        regress = ((mined["match_iou"] >= box_iou) | part) & (mined["match_class"] > 0)
        nan = torch.full_like(mined["box_deltas"], float("nan"))
        d = torch.where(regress[:, None], mined["box_deltas"].float(), nan)
        d = d[keep]
    if tuple(x.shape[1:]) != (3, config.crop_size, config.crop_size):
        raise ValueError(f"mined: expected crops of {config.crop_size} px (config.crop_size), got {tuple(x.shape[1:])}")
    n = int(y.shape[0])
    if n == 0:
        raise ValueError("mined: no labelled candidates to train on")
    if int(y.max()) >= config.num_classes:
        raise ValueError(f"mined: labels up to {int(y.max())}, expected < num_classes {config.num_classes}")
    if log is not None:
        extra = f", {int(part.sum())} part boxes labelled as their objects" if part_cover is not None else ""
        if config.box_head:
            extra += f", {int(torch.isfinite(d).all(dim=1).sum())} with a box target"
        log(f"training on {n} labelled candidates{extra}")
    torch.manual_seed(int(seed))
    gen = torch.Generator().manual_seed(int(seed))
    net = CandidateClassifier(config)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    bs = min(batch_size, n)
    per_epoch = max(1, n // bs)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * per_epoch, pct_start=0.1)
    t0 = time.perf_counter()
    net.train()
    stop = False
    for epoch in range(epochs):
        perm = torch.randperm(n, generator=gen)
        total = correct = 0
        loss_sum = 0.0
        for i in range(per_epoch):
            idx = perm[i * bs:(i + 1) * bs]
            xb, db = augment_crops(x[idx].float() / 255.0, gen, d[idx] if config.box_head else None)
            logits, pred = net.predict(xb, s[idx])
            loss = F.cross_entropy(logits, y[idx], label_smoothing=0.05)
            if db is not None:
                on = torch.isfinite(db).all(dim=1)
                if bool(on.any()):
                    box_loss = F.smooth_l1_loss(pred[on], db[on], beta=0.02, reduction="none").sum(dim=1).mean()
                    loss = loss + box_weight * box_loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            loss_sum += float(loss.detach()) * len(idx)
            total += len(idx)
            correct += int((logits.detach().argmax(1) == y[idx]).sum())
            if max_minutes is not None and (time.perf_counter() - t0) / 60.0 > max_minutes:
                stop = True
                break
        if log is not None:
            log(f"epoch {epoch + 1}/{epochs}: loss {loss_sum / max(total, 1):.4f}, accuracy "
                f"{correct / max(total, 1):.4f}, {time.perf_counter() - t0:.0f} s")
        if stop:
            break
    return net.eval()

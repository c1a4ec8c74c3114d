"""Drawing detections for a person to look at: boxes, readable captions, a legend with counts.

`draw_detections(image_rgb, boxes, scores, labels, ...)` returns a BGR copy for OpenCV writers: captions scale with
the image (a 4K frame gets text that is legible when the image is viewed whole), sit on a filled background in the
class colour, and a legend in the top-left corner lists every class with its colour and the count of boxes
drawn. Colours come from maritime_sod.classes.CLASS_COLORS (one place).
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from .classes import CLASS_COLORS, CLASS_NAMES, TARGET_CLASS_IDS

__all__ = ["draw_detections", "text_scale"]

_SHORT = {1: "swimmer", 2: "boat", 3: "jet-ski", 4: "LSA", 5: "buoy"}


def text_scale(height: int, width: int) -> tuple:
    """(font scale, line thickness) for an image: about 1/60 of the longer side per text line, at least legible
    on a 640 px image."""
    longest = max(int(height), int(width))
    scale = max(0.45, longest / 2400.0)
    return scale, max(1, int(round(scale * 1.6)))


def _luma(rgb) -> float:
    return 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]


def draw_detections(image_rgb: np.ndarray, boxes: Sequence[Sequence[float]], scores: Sequence[float],
                    labels: Sequence[int], legend: bool = True, title: Optional[str] = None) -> np.ndarray:
    """A BGR copy of `image_rgb` (ndarray[H, W, 3] uint8 RGB) with the detections drawn.

    Args:
        boxes: K boxes x1, y1, x2, y2 in the image's pixels; scores (K floats); labels (K class ids).
        legend: draw the class legend with counts in the top-left corner.
        title: an extra first legend line (e.g. "120 m, dss_v2 2176x1224, 12 tiles").

    Returns:
        ndarray[H, W, 3] uint8 BGR.
    """
    import cv2

    if not (isinstance(image_rgb, np.ndarray) and image_rgb.ndim == 3 and image_rgb.shape[2] == 3
            and image_rgb.dtype == np.uint8):
        raise ValueError(f"image_rgb: expected an ndarray[H, W, 3] uint8, got "
                         f"{getattr(image_rgb, 'shape', type(image_rgb).__name__)}")
    if not (len(boxes) == len(scores) == len(labels)):
        raise ValueError(f"boxes, scores, labels: expected equal lengths, got {len(boxes)}, {len(scores)}, "
                         f"{len(labels)}")
    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    h, w = canvas.shape[:2]
    fs, th = text_scale(h, w)
    font = cv2.FONT_HERSHEY_SIMPLEX
    counts: Dict[int, int] = {}
    order = np.argsort(np.asarray(scores, dtype=np.float64))  # best boxes drawn last, on top
    for k in order.tolist():
        x1, y1, x2, y2 = (int(round(v)) for v in boxes[k])
        c = int(labels[k])
        counts[c] = counts.get(c, 0) + 1
        rgb = CLASS_COLORS.get(c, (255, 255, 255))
        bgr = rgb[::-1]
        pad = max(2, th)  # keep tiny boxes visible: draw a little outside the object
        cv2.rectangle(canvas, (x1 - pad, y1 - pad), (x2 + pad, y2 + pad), bgr, th, cv2.LINE_8)
        text = f"{_SHORT.get(c, CLASS_NAMES.get(c, str(c)))} {float(scores[k]):.2f}"
        (tw, tht), base = cv2.getTextSize(text, font, fs, th)
        tx = min(max(0, x1 - pad), max(0, w - tw - 4))
        ty = y1 - pad - 4 if y1 - pad - tht - base - 4 >= 0 else min(h - base - 2, y2 + pad + tht + 4)
        cv2.rectangle(canvas, (tx, ty - tht - 2), (tx + tw + 4, ty + base), bgr, -1)
        ink = (0, 0, 0) if _luma(rgb) > 140 else (255, 255, 255)
        cv2.putText(canvas, text, (tx + 2, ty), font, fs, ink, th, cv2.LINE_AA)
    if legend:
        lines = ([(title, (255, 255, 255))] if title else []) + [
            (f"{_SHORT[c]}: {counts.get(c, 0)}", CLASS_COLORS[c]) for c in TARGET_CLASS_IDS]
        sizes = [cv2.getTextSize(t, font, fs, th)[0] for t, _ in lines]
        lh = max(s[1] for s in sizes) + int(10 * fs) + 4
        box_w = max(s[0] for s in sizes) + lh + 16
        overlay = canvas.copy()
        cv2.rectangle(overlay, (0, 0), (min(w - 1, box_w), min(h - 1, lh * len(lines) + 8)), (0, 0, 0), -1)
        canvas = cv2.addWeighted(overlay, 0.6, canvas, 0.4, 0)
        for i, (t, rgb) in enumerate(lines):
            y = 4 + lh * (i + 1) - int(6 * fs)
            if t != title:
                cv2.rectangle(canvas, (6, y - lh + int(10 * fs)), (6 + lh - int(8 * fs), y), rgb[::-1], -1)
            cv2.putText(canvas, t, (lh + 8 if t != title else 6, y), font, fs, (255, 255, 255), th, cv2.LINE_AA)
    return canvas

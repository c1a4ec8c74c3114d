"""`maritime-sod anomaly`: VAE anomaly heat maps and ROI boxes for images.

Examples:

    maritime-sod anomaly photo.jpg --out runs/anomaly
    maritime-sod anomaly images/ --out runs/anomaly --threshold otsu --weights runs/vae.pt
    maritime-sod anomaly images/ --out runs/anomaly --baseline otsu      # the thesis's OpenCV baseline

Writes `OUT/<image stem>_anomaly.jpg` (JET heat map blended over the image, ROI boxes in green; stems shared
by several inputs, `x.jpg` and `x.png`, give `x__jpg_anomaly.jpg` and `x__png_anomaly.jpg`),
`OUT/rois.json` (per image: file, boxes x1, y1, x2, y2 in pixels, scores, threshold) and `OUT/run.json`
(status, skipped inputs). Files are written atomically; `--out` may not be the input folder unless
`--overwrite`; an image that cannot be read is reported and skipped (exit status 1, `--strict`: stop);
Ctrl-C keeps the results of the images done so far (exit status 130).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from ._common import finite_float, nonnegative_float, positive_int

__all__ = ["register", "run"]

def _threshold_names():
    """Named thresholds of RoiProposer (maritime_sod.vae.proposers.THRESHOLD_MODES: the histogram-threshold
    registry plus "percentile", "background" and "frame")."""
    from ..vae.proposers import THRESHOLD_MODES

    return THRESHOLD_MODES


def _threshold(value: str):
    """--threshold: a method name, or a finite absolute score >= 0 (NaN would flag nothing without a word)."""
    known = _threshold_names()
    if value.lower() in known:
        return value.lower()
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(known)} or a number, got {value!r}") \
            from None
    if not math.isfinite(number) or number < 0:
        raise argparse.ArgumentTypeError(f"expected a finite absolute score >= 0, got {value!r}")
    return number


def _quantile(value: str) -> float:
    number = finite_float(value)
    if not 0.0 < number < 100.0:
        raise argparse.ArgumentTypeError(f"expected a percentile in (0, 100), got {value!r}")
    return number


def register(subparsers) -> argparse.ArgumentParser:
    from ..registry import names

    baselines = [n for n in names("proposer") if n != "vae"]
    p = subparsers.add_parser("anomaly", help="VAE anomaly heat maps and ROI boxes",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="IMAGE_OR_DIR", help="an image file or a folder of images")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--weights", metavar="CKPT", help="VAE checkpoint (default: the shipped compact weights)")
    p.add_argument("--threshold", type=_threshold, default="frame",
                   help=f"{' | '.join(_threshold_names())} (default frame: the frame's own 97th percentile, "
                        f"raised to the calibrated floor) | a float (absolute score)")
    p.add_argument("--min-score", type=nonnegative_float, default=None,
                   help="absolute floor of the threshold (default: the checkpoint's calibrated value)")
    p.add_argument("--pool", type=positive_int, default=4, help="block max-pooling size (default 4; 1 = off)")
    p.add_argument("--smoothing", default="none", choices=names("smoothing"),
                   help="smoothing of the pooled block map (default none: max pooling alone)")
    p.add_argument("--min-peak", type=nonnegative_float, default=None,
                   help="drop ROIs whose peak score is not above this")
    p.add_argument("--background-quantile", type=_quantile, default=97.5,
                   help="percentile for --threshold background (a key of the checkpoint's block_quantiles)")
    p.add_argument("--samples", type=positive_int, default=4, help="stochastic reconstructions per patch (default 4)")
    p.add_argument("--baseline", choices=baselines, default=None,
                   help="run this registered proposer instead of the VAE (otsu: the thesis's OpenCV baseline)")
    p.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    p.add_argument("--strict", action="store_true",
                   help="stop at the first image that cannot be read (default: report it, skip it, exit status 1)")
    p.add_argument("--overwrite", action="store_true", help="allow --out to be a folder holding the inputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..data.image import load_image
    from ..outputs import OutputDir
    from ..utils.progress import progress
    from ..proposers import get_proposer
    from ..vae.proposers import RoiProposer
    from ..vae.train import load_vae
    from ..vae.visualize import overlay_heatmap
    from ._common import BatchRun, names_for, one_line, resolve_device
    from .detect import find_images

    files = find_images(Path(args.input))
    device = resolve_device(args.device)
    protected = files + ([Path(args.weights)] if args.weights else [])
    with OutputDir(args.out, inputs=protected, input_dirs=sorted({f.parent for f in files}),
                   allow_inputs=args.overwrite) as out:
        if args.baseline is not None:
            proposer = get_proposer(args.baseline)
            if hasattr(proposer, "to"):
                proposer = proposer.to(device)
        else:
            vae = load_vae(args.weights, map_location=device)
            proposer = RoiProposer(vae, threshold=args.threshold, pool=args.pool,
                                   smoothing=None if args.smoothing == "none" else args.smoothing,
                                   samples=args.samples, min_score=args.min_score, min_peak=args.min_peak,
                                   background_quantile=args.background_quantile)
        names = names_for(files, ".jpg", "_anomaly")
        batch = BatchRun("anomaly", strict=args.strict)
        records = []
        items = files if args.no_progress else progress(files, desc="anomaly")
        try:
            for path in items:
                image = batch.read(path, lambda: load_image(path))
                if image is None:
                    continue
                res = proposer([image.to(device)])[0]
                vmax = None
                if args.baseline is None:
                    vmax = max(float(res["heatmap"].max()), 2.0 * proposer.min_score) if res["heatmap"].numel() \
                        else None
                heat = res.get("heatmap")  # a registered proposer need not return one: an empty map then
                heat = image.new_zeros(image.shape[-2:]) if heat is None else heat.cpu()
                overlay = overlay_heatmap(image, heat, res["boxes"].cpu(), vmax=vmax)
                out.write_image(names[path], _to_bgr(overlay))
                threshold = res.get("threshold")
                records.append({"file": str(path), "boxes": res["boxes"].cpu().tolist(),
                                "scores": res["scores"].cpu().tolist(),
                                "threshold": None if threshold is None else float(threshold)})
                batch.done += 1
        except KeyboardInterrupt:
            batch.interrupted = True
        except BaseException as exc:
            batch.failed = one_line(exc)
            raise
        finally:  # what is complete is written (atomically); run.json says how the run ended
            if batch.done or batch.interrupted or batch.skipped:
                out.write_json("rois.json", records, indent=1)
            out.write_json("run.json", batch.record(len(files)), indent=1)
    print(f"{len(records)} image(s), {sum(len(r['boxes']) for r in records)} ROI(s) -> {out.path}")
    batch.report(len(files), out.path)
    return batch.exit_code()


def _to_bgr(image):
    """An overlay (anything maritime_sod.data.image.save_image takes) as ndarray[H, W, 3] uint8 BGR."""
    import cv2

    from ..data.image import image_to_uint8_hwc

    return cv2.cvtColor(image_to_uint8_hwc(image), cv2.COLOR_RGB2BGR)

"""`maritime-sod export`: export the per-tile detector as ONNX or TorchScript, for edge devices.

Examples:

    maritime-sod export --format onnx --out fcos_tiny.onnx
    maritime-sod export --weights runs/det.pt --format torchscript --out det.ts.pt
    maritime-sod export --format onnx --batch 8 --out fcos_tiny_b8.onnx     # static batch of 8 tiles

The file holds one tile detector (normalisation, backbone, head, box decoding, score threshold, per-class NMS;
input images float32[B, 3, T, T] in [0, 1] and image_sizes float32[B, 2], outputs boxes [B, K, 4], scores [B, K],
labels [B, K] with -1 for unused slots; see maritime_sod.models.export). Slicing and merging stay in the library:
`SlicedDetector(OnnxTileModel("fcos_tiny.onnx"))` runs the exported file on whole frames. ONNX needs
`pip install maritime_sod[onnx]`.
"""
from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run"]

_SUFFIX_FORMATS = {".onnx": "onnx", ".ts": "torchscript", ".torchscript": "torchscript", ".pt": "torchscript",
                   ".pth": "torchscript"}


def register(subparsers) -> argparse.ArgumentParser:
    from ._common import positive_int

    p = subparsers.add_parser("export", help="export the tile detector as ONNX or TorchScript",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", metavar="CKPT", help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--format", choices=["onnx", "torchscript"], default=None,
                   help="file format (default: from the --out extension, .onnx or .ts/.pt)")
    p.add_argument("--out", required=True, metavar="FILE", help="file to write")
    p.add_argument("--batch", type=positive_int, default=None, metavar="N",
                   help="fixed batch of N tiles (static shapes); default: dynamic batch")
    p.add_argument("--tile-size", type=positive_int, default=640, metavar="PX",
                   help="input tile side (default 640, a multiple of 32)")
    p.add_argument("--device", default="cpu",
                   help="device the TorchScript module is traced on and runs on (default cpu)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..models.checkpoint import default_weights_path, load_detector
    from ..models.export import export_detector
    from ..outputs import check_output_file
    from ._common import resolve_device

    weights = Path(args.weights) if args.weights else default_weights_path()
    if not weights.is_file():
        raise FileNotFoundError(f"--weights: no such file {str(weights)!r}")
    fmt = args.format or _SUFFIX_FORMATS.get(Path(args.out).suffix.lower())
    if fmt is None:
        raise ValueError(f"--format: expected onnx or torchscript (not implied by the --out extension "
                         f"{Path(args.out).suffix or 'none'!r}), got none")
    device = resolve_device(args.device)
    if fmt == "onnx" and device.type != "cpu":
        raise ValueError(f"--device: ONNX is exported on the CPU (the file runs anywhere), got {args.device!r}")
    out = check_output_file(args.out, "--out", inputs=[weights])
    model = load_detector(weights, device=device)
    try:
        export_detector(model, out, format=fmt, tile_size=args.tile_size, batch_size=args.batch)
    except ImportError as exc:
        raise ValueError(f"--format {fmt}: {exc}") from None
    except ValueError as exc:
        if str(exc).startswith("tile_size"):
            raise ValueError(f"--tile-size{str(exc)[len('tile_size'):]}") from None
        raise
    size_mb = out.stat().st_size / 2 ** 20
    batch = "dynamic batch" if args.batch is None else f"batch {args.batch}"
    print(f"wrote {out} ({fmt}, {args.tile_size} x {args.tile_size} tiles, {batch}, {size_mb:.1f} MB) from "
          f"{weights}; run it with maritime_sod.models.export."
          f"{'OnnxTileModel' if fmt == 'onnx' else 'TorchScriptTileModel'}")
    return 0

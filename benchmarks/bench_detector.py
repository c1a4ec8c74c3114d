"""Detector speed: ms per 640 x 640 tile at batch 1 and 8, and the overhead of sliced inference.

* ``ms_per_tile``: median over ``--repeat`` timed calls (after warm-up) of ``model(list of tiles)`` under
  ``torch.inference_mode``, divided by the batch size (``_folded``: with the BatchNorm folded into the convs,
  ``maritime_sod.models.factory.fold_batchnorm``, as the pipelines load it; the ``sliced`` and ``batched``
  sections time that model); the model is the shipped checkpoint
  (``maritime_sod/weights/detector.pt``) when present, else a randomly initialised ``--preset`` (with
  ``score_thresh`` raised to 0.3 so that the untrained model's post-processing does not dominate).
* ``sliced``: one :class:`maritime_sod.models.SlicedDetector` call (640 tiles, 20 % overlap, its default tiles
  per call for the device, ``maritime_sod.models.core.windows_per_call``: 2 on a CPU, 8 on a GPU) on a
  3840 x 2160 image (a synthetic scene when the renderer is available, else a smooth random image); the
  model's forward calls are timed inside the call by a wrapper module, and ``outside_share`` is the part of the
  call spent elsewhere (tiling, shifting, clipping, merging; target <= 5 %).

* ``batched`` (on CUDA, or with ``--batches``): tiles/s at each batch size (default 1, 8, 16, 32) for the model
  alone on 640 x 640 tiles and through ``SlicedDetector`` and ``AltitudeAwareDetector`` (policy none, so the
  same 32 tiles) on the 3840 x 2160 frame handed over as uint8 on the device (moved once, converted there);
  ``pipeline_share_of_peak`` is the pipeline's tiles/s over the model's best batched tiles/s (target >= 0.9),
  and ``host_syncs_per_sliced_call`` counts the warnings of ``torch.cuda.set_sync_debug_mode("warn")`` during
  one sliced call (CUDA only).

Run: ``python -m benchmarks.bench_detector [--device cpu|cuda] [--preset NAME] [--weights CKPT] [--repeat N]``;
writes ``benchmarks/results/bench_detector.json`` (``--out``) and prints a summary. On a shared machine the
load average is recorded with the figures.
"""
from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Dict, List

import torch
from torch import nn

from benchmarks._common import median_seconds
from maritime_sod.models import SlicedDetector, build_detector, default_weights_path, load_detector
from maritime_sod.models.core import windows_per_call
from maritime_sod.models.factory import fold_batchnorm
from maritime_sod.outputs import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results" / "bench_detector.json"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class TimedModel(nn.Module):
    """Wraps a detector and accumulates the wall time of its forward calls (``seconds``, ``calls``)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.seconds = 0.0
        self.calls = 0

    def forward(self, images: List[torch.Tensor]):
        device = images[0].device
        _sync(device)
        t = time.perf_counter()
        out = self.model(images)
        _sync(device)
        self.seconds += time.perf_counter() - t
        self.calls += 1
        return out


def _test_image(device: torch.device) -> tuple:
    try:
        from maritime_sod.data.image import to_float_image
        from maritime_sod.data.synthetic import render_scene

        image, anns = render_scene("dji_mavic_4k", altitude_m=40.0, seed=0)
        return to_float_image(image).to(device), f"synthetic dji_mavic_4k scene at 40 m ({len(anns)} objects)"
    except Exception as exc:  # noqa: BLE001 - the renderer is optional here
        g = torch.Generator().manual_seed(0)
        low = torch.rand(1, 3, 68, 120, generator=g)
        image = torch.nn.functional.interpolate(low, size=(2160, 3840), mode="bilinear")[0]
        return image.to(device), f"smooth random image (renderer unavailable: {type(exc).__name__})"


def batched_throughput(model: nn.Module, image: torch.Tensor, device: torch.device, repeat: int,
                       batches=(1, 8, 16, 32)) -> Dict[str, Any]:
    """tiles/s of `model` alone and through the sliced and altitude-aware detectors at each batch size.

    Args:
        model: the detector in eval mode on `device`.
        image (Tensor[3, H, W]): the frame, float in [0, 1] (sent to the pipelines as uint8 on `device`).
    """
    import warnings

    from maritime_sod.data.image import to_uint8_image
    from maritime_sod.models import AltitudeAwareDetector
    from maritime_sod.tiling.grid import count_tiles

    frame = to_uint8_image(image.cpu()).to(device)  # moved once as uint8
    h, w = frame.shape[-2:]
    n_tiles = count_tiles(int(h), int(w), 640, 0.2)
    tiles = torch.rand(max(batches), 3, 640, 640, device=device)
    rows = []
    for bs in batches:
        batch = list(tiles[:bs].unbind(0))
        model_s = median_seconds(lambda: model(batch), device, repeat)
        sliced = SlicedDetector(model, tile_size=640, overlap=0.2, batch_size=bs, merge="nms", match_metric="iou")
        aware = AltitudeAwareDetector(sliced, policy="none", size_prior=None, verifier=None)
        sliced_s = median_seconds(lambda: sliced([frame]), device, max(3, repeat // 3))
        aware_s = median_seconds(lambda: aware([frame], altitudes=[40.0]), device, max(3, repeat // 3))
        rows.append({"batch": bs, "model_tiles_per_s": round(bs / model_s, 2),
                     "sliced_tiles_per_s": round(n_tiles / sliced_s, 2),
                     "altitude_aware_tiles_per_s": round(n_tiles / aware_s, 2)})
    peak = max(r["model_tiles_per_s"] for r in rows)
    for r in rows:
        r["sliced_share_of_peak"] = round(r["sliced_tiles_per_s"] / peak, 3)
        r["altitude_aware_share_of_peak"] = round(r["altitude_aware_tiles_per_s"] / peak, 3)
    res: Dict[str, Any] = {"frame": f"{w}x{h} uint8 on {device}", "tiles": n_tiles, "rows": rows,
                           "model_peak_tiles_per_s": peak,
                           "pipeline_share_of_peak": max(r["sliced_share_of_peak"] for r in rows)}
    if device.type == "cuda":
        sliced = SlicedDetector(model, tile_size=640, overlap=0.2, batch_size=max(batches), merge="nms",
                                match_metric="iou")
        with torch.inference_mode(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            torch.cuda.set_sync_debug_mode("warn")
            try:
                sliced([frame])
                torch.cuda.synchronize(device)
            finally:
                torch.cuda.set_sync_debug_mode(0)
        res["host_syncs_per_sliced_call"] = sum("synchroniz" in str(c.message) for c in caught)
    return res


def run(device_name: str, preset: str, weights: str, repeat: int, batches=None) -> Dict[str, Any]:
    device = torch.device(device_name)
    if weights or default_weights_path().is_file():
        path = weights or str(default_weights_path())
        model = load_detector(path, device=device)
        source = f"checkpoint {path}"
    else:
        model = build_detector(preset, score_thresh=0.3).eval().to(device)
        source = f"random init {preset} (score_thresh 0.3)"
    torch.manual_seed(0)
    res: Dict[str, Any] = {"device": str(device), "model": source,
                           "preset": getattr(model, "maritime_sod_config", {}).get("preset"),
                           "score_thresh": float(model.score_thresh),
                           "params": sum(p.numel() for p in model.parameters())}
    tiles = torch.rand(8, 3, 640, 640, device=device)
    # as trained, and with its BatchNorm folded into the convs as the pipelines load it (fold_batchnorm)
    folded = fold_batchnorm(copy.deepcopy(model))
    for suffix, m in (("", model), ("_folded", folded)):
        for bs in (1, 8):
            batch = list(tiles[:bs].unbind(0))
            sec = median_seconds(lambda: m(batch), device, repeat)
            res[f"ms_per_tile_batch{bs}{suffix}"] = round(1000 * sec / bs, 2)
    # the same weights in the default (NCHW) memory format, to show what channels_last buys
    contiguous = copy.deepcopy(model).to(memory_format=torch.contiguous_format)
    sec = median_seconds(lambda m=contiguous: m([tiles[0]]), device, repeat)
    res["ms_per_tile_batch1_contiguous_format"] = round(1000 * sec, 2)
    del contiguous
    model = folded  # the sliced and batched sections time the model as the pipelines run it
    image, what = _test_image(device)
    timed = TimedModel(model)
    sliced = SlicedDetector(timed, tile_size=640, overlap=0.2)  # the default tiles per call for the device
    with torch.inference_mode():
        sliced([image])  # warm-up
        totals, shares, inside = [], [], []
        for _ in range(max(3, repeat // 3)):
            timed.seconds, timed.calls = 0.0, 0
            _sync(device)
            t = time.perf_counter()
            out = sliced([image])
            _sync(device)
            total = time.perf_counter() - t
            totals.append(total)
            inside.append(timed.seconds)
            shares.append(1.0 - timed.seconds / total)
    res["sliced"] = {
        "image": f"3840x2160, {what}",
        "tiles": 32, "batch_size": windows_per_call(None, (640, 640), device), "forward_calls": timed.calls,
        "detections": int(out[0]["boxes"].shape[0]),
        "total_ms": round(1000 * statistics.median(totals), 1),
        "model_forward_ms": round(1000 * statistics.median(inside), 1),
        "outside_share": round(statistics.median(shares), 4),
    }
    if batches or device.type == "cuda":
        res["batched"] = batched_throughput(model, image, device, repeat, tuple(batches or (1, 8, 16, 32)))
    return res


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None, help="cpu | cuda (default: both when CUDA is present)")
    parser.add_argument("--preset", default="fcos_tiny", help="preset when no checkpoint is used")
    parser.add_argument("--weights", default="", help="checkpoint (default: the shipped weights if present)")
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default torch's)")
    parser.add_argument("--batches", type=int, nargs="+", default=None, metavar="B",
                        help="batch sizes of the batched tiles/s section (default on CUDA: 1 8 16 32; CPU: off)")
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = [args.device] if args.device else (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    report = {
        "command": "python -m benchmarks.bench_detector" + (f" --device {args.device}" if args.device else "")
                   + (f" --threads {args.threads}" if args.threads else "")
                   + (f" --repeat {args.repeat}" if args.repeat != 10 else "")
                   + (" --batches " + " ".join(map(str, args.batches)) if args.batches else ""),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "torch": torch.__version__, "loadavg_before": [round(x, 2) for x in os.getloadavg()]},
        "results": [run(d, args.preset, args.weights, args.repeat, args.batches) for d in devices],
    }
    report["machine"]["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    atomic_write_json(args.out, report, indent=1)
    for r in report["results"]:
        s = r["sliced"]
        print(f"{r['device']}: {r['ms_per_tile_batch1']} ms/tile (batch 1), {r['ms_per_tile_batch8']} ms/tile "
              f"(batch 8), {r['ms_per_tile_batch1_contiguous_format']} ms/tile at batch 1 without channels_last, "
              f"{r['ms_per_tile_batch1_folded']} / {r['ms_per_tile_batch8_folded']} ms/tile (batch 1 / 8) with "
              "BatchNorm folded; "
              f"sliced 3840x2160 ({s['batch_size']} tiles per call): {s['total_ms']} ms total, "
              f"{s['model_forward_ms']} ms in forward, "
              f"outside share {100 * s['outside_share']:.1f} %  [{r['model']}]")
        b = r.get("batched")
        if b:
            for row in b["rows"]:
                print(f"  batch {row['batch']}: model {row['model_tiles_per_s']} tiles/s, sliced "
                      f"{row['sliced_tiles_per_s']} ({100 * row['sliced_share_of_peak']:.0f} % of the model's peak), "
                      f"altitude-aware {row['altitude_aware_tiles_per_s']}")
            if "host_syncs_per_sliced_call" in b:
                print(f"  host syncs in one sliced call: {b['host_syncs_per_sliced_call']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Per-tile time of the exported detector: onnxruntime (CPU provider) and TorchScript against PyTorch.

The shipped checkpoint is exported (`maritime_sod.models.export`: ONNX opset 17 with a dynamic batch, and a traced
TorchScript module) to a temporary folder; 8 crops of 640 x 640 px of a synthetic dji_mavic_4k scene at 40 m are
the tiles. For each thread count (`--threads`, default 1 and 2: `torch.set_num_threads(n)` and onnxruntime's
`intra_op_num_threads=n`, `inter_op_num_threads=1`) and batch size (1 and 8 tiles per call), the median over
`--repeat` calls (after one warm-up) of

* `pytorch`: the torchvision FCOS model, `model(list of tiles)` under `torch.inference_mode`;
* `torchscript`: `TorchScriptTileModel(list of tiles)`;
* `onnxruntime`: `OnnxTileModel(list of tiles)` (padding/batching in torch, the session run, unpadding);
* `onnxruntime_graph`: the bare `session.run` on a prepared float32 batch (what an edge runtime pays),

divided by the batch size, in ms per tile. The variants run round-robin so that background load hits them alike;
the 1-minute load average before and after is stored: on a shared CPU every figure is inflated.

Run: `python -m benchmarks.bench_export [--repeat 5] [--threads 1 2]`; writes `benchmarks/results/bench_export.json`
(`--out`). Needs `pip install maritime_sod[onnx]`.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List

import torch

from benchmarks._common import machine_info

RESULTS = Path(__file__).resolve().parent / "results" / "bench_export.json"
TILE = 640


def bench_tiles(n: int = 8) -> List[torch.Tensor]:
    """`n` 640 x 640 crops (row-major grid) of a synthetic dji_mavic_4k scene at 40 m, float in [0, 1]."""
    from maritime_sod.data.image import to_float_image
    from maritime_sod.data.synthetic import render_scene

    image, _ = render_scene("dji_mavic_4k", altitude_m=40.0, seed=0)
    frame = to_float_image(image)
    tiles = []
    for y in range(0, frame.shape[1] - TILE + 1, TILE):
        for x in range(0, frame.shape[2] - TILE + 1, TILE):
            tiles.append(frame[:, y:y + TILE, x:x + TILE].contiguous())
    return tiles[:n]


def _time_round_robin(jobs: Dict[str, Callable[[], object]], repeat: int) -> Dict[str, float]:
    """Median seconds per job, the jobs interleaved (one warm-up call each)."""
    times: Dict[str, List[float]] = {name: [] for name in jobs}
    with torch.inference_mode():
        for job in jobs.values():
            job()
        for _ in range(repeat):
            for name, job in jobs.items():
                t = time.perf_counter()
                job()
                times[name].append(time.perf_counter() - t)
    return {name: statistics.median(v) for name, v in times.items()}


def run(repeat: int, threads: List[int], batches: List[int]) -> Dict[str, object]:
    import onnxruntime as ort

    from maritime_sod.models import default_weights_path, load_detector
    from maritime_sod.models.export import OnnxTileModel, TorchScriptTileModel, export_onnx, export_torchscript

    model = load_detector()
    tiles = bench_tiles(max(batches))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = export_onnx(model, Path(tmp) / "tile.onnx")
        ts_path = export_torchscript(model, Path(tmp) / "tile.ts")
        sizes = {"onnx_mb": round(onnx_path.stat().st_size / 2 ** 20, 2),
                 "torchscript_mb": round(ts_path.stat().st_size / 2 ** 20, 2)}
        scripted = TorchScriptTileModel(ts_path)
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = n_threads
            opts.inter_op_num_threads = 1
            opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            onnx_model = OnnxTileModel(onnx_path, session_options=opts)
            for bs in batches:
                batch = tiles[:bs]
                images = torch.stack(batch).numpy()
                feed = {"images": images, "image_sizes": torch.full((bs, 2), float(TILE)).numpy()}
                jobs = {
                    "pytorch": lambda: model(batch),
                    "torchscript": lambda: scripted(batch),
                    "onnxruntime": lambda: onnx_model(batch),
                    "onnxruntime_graph": lambda: onnx_model.session.run(None, feed),
                }
                med = _time_round_robin(jobs, repeat)
                row = {"threads": n_threads, "batch": bs}
                row.update({f"{k}_ms_per_tile": round(1000 * v / bs, 1) for k, v in med.items()})
                row["onnxruntime_speedup_vs_pytorch"] = round(med["pytorch"] / med["onnxruntime"], 2)
                rows.append(row)
                print(f"threads {n_threads}, batch {bs}: " + ", ".join(
                    f"{k} {row[f'{k}_ms_per_tile']} ms/tile" for k in jobs), file=sys.stderr)
    with torch.inference_mode():
        detections = [int(d["boxes"].shape[0]) for d in model(tiles)]
    return {"rows": rows, "files": sizes, "weights": str(default_weights_path()),
            "detections_per_tile": detections}


def markdown(rows: List[Dict[str, object]]) -> str:
    lines = ["| threads | batch | PyTorch | TorchScript | onnxruntime (OnnxTileModel) | onnxruntime graph only |"
             " speed-up |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['threads']} | {r['batch']} | {r['pytorch_ms_per_tile']} | {r['torchscript_ms_per_tile']} "
                     f"| {r['onnxruntime_ms_per_tile']} | {r['onnxruntime_graph_ms_per_tile']} "
                     f"| {r['onnxruntime_speedup_vs_pytorch']}x |")
    return "\n".join(lines)


def main(argv: List[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_export", description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed calls per setting (median reported)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts (torch and ORT)")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 8], help="tiles per call")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output path")
    args = parser.parse_args(argv)
    from maritime_sod.outputs import atomic_write_json

    load_before = os.getloadavg()
    result = run(args.repeat, args.threads, args.batch)
    load_after = os.getloadavg()
    import onnxruntime

    table = markdown(result["rows"])
    print(table)
    busy = max(load_before[0], load_after[0]) > 0.5 * (os.cpu_count() or 1)
    payload = {
        "command": "python -m benchmarks.bench_export " + " ".join(argv if argv is not None else sys.argv[1:]),
        "setup": {"tiles": f"{TILE} x {TILE} crops of a synthetic dji_mavic_4k scene at 40 m",
                  "timed": "median wall time per call / batch size, after 1 warm-up, variants round-robin",
                  "onnxruntime": f"{onnxruntime.__version__}, CPUExecutionProvider, sequential, "
                                 "inter_op_num_threads 1, intra_op_num_threads = threads",
                  "export": "ONNX opset 17 (TorchScript-based exporter), dynamic batch; TorchScript traced"},
        "machine": machine_info(),
        "load_average_1m": {"before": round(load_before[0], 2), "after": round(load_after[0], 2)},
        "under_load": busy,
        "note": ("timings taken while other jobs (a training run) shared the CPU: absolute figures are inflated "
                 "and noisy; re-run on a quiet machine" if busy else "machine was quiet"),
        **result,
        "markdown": table,
    }
    atomic_write_json(args.out, payload, indent=1)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

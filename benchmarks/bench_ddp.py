"""Training throughput with 1 and 2 processes (DistributedDataParallel through torchrun, gloo on CPU).

Each setting is one `torchrun --standalone --nproc-per-node N` run of `maritime_sod.models.ddp.train_ddp`
(`--steps` optimisation steps, `--batch-size` images per process, `fcos_tiny`, no augmentation, no validation)
on generated `--size` px images with a few bright squares. Reported per setting: steps/s and images/s (all
processes together; the loop's own clock: data loading, forward, backward, all-reduce, optimiser; not the start,
the data or the checkpoint), from the median of `--repeat` runs. One process runs the same loop without DDP.

Run: `python -m benchmarks.bench_ddp [--procs 1 2] [--threads 1] [--steps 20] [--batch-size 4] [--size 256]`;
writes `benchmarks/results/bench_ddp.json` (`--out`) with the load average before and after, and prints a
table. On a shared machine the figures are a lower bound of what the hardware does.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Dict, List

RESULTS = Path(__file__).resolve().parent / "results" / "bench_ddp.json"
REPO = Path(__file__).resolve().parents[1]


def _make_data(root: Path, n: int, size: int) -> Path:
    import torch

    from maritime_sod.data.coco import write_coco
    from maritime_sod.data.image import save_image

    g = torch.Generator().manual_seed(0)
    images, anns = [], []
    for i in range(n):
        img = torch.zeros(3, size, size)
        img[1], img[2] = 0.2, 0.4
        for j in range(4):
            w = int(torch.randint(8, 24, (), generator=g))
            x, y = (int(torch.randint(0, size - w, (), generator=g)) for _ in range(2))
            img[:, y:y + w, x:x + w] = 1.0 if j % 2 == 0 else 0.6
            anns.append({"image_id": i + 1, "category_id": 1 + j % 2, "bbox": [x, y, w, w]})
        save_image(root / "images" / f"im{i}.png", img)
        images.append({"id": i + 1, "file_name": f"im{i}.png", "width": size, "height": size})
    return write_coco(root / "annotations.json", images, anns)


def _worker(coco: str, out: str, steps: int, batch_size: int, threads: int) -> None:
    import torch

    from maritime_sod.distributed import rank
    from maritime_sod.models.ddp import train_ddp
    from maritime_sod.outputs import atomic_write_text
    from maritime_sod.models.training import TrainConfig

    cfg = TrainConfig(train=coco, out=str(Path(out).with_suffix(".pt")), epochs=1000, batch_size=batch_size,
                      augment=None, max_steps=steps, threads=threads, log_every=0, progress=False)
    s = train_ddp(cfg)
    if rank() == 0:
        atomic_write_text(out, json.dumps({"steps": s["steps"], "images_per_second": s["images_per_second"],
                                         "world_size": s["world_size"], "torch_threads": torch.get_num_threads()}))


def _run(procs: int, threads: int, coco: Path, tmp: Path, args: argparse.Namespace) -> Dict[str, Any]:
    rates = []
    for r in range(args.repeat):
        out = tmp / f"p{procs}_t{threads}_{r}.json"
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   OMP_NUM_THREADS=str(threads))
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={procs}",
               "-m", "benchmarks.bench_ddp", "--worker", str(coco), str(out), str(args.steps),
               str(args.batch_size), str(threads)]
        subprocess.run(cmd, check=True, env=env, cwd=REPO, capture_output=True)
        rates.append(json.loads(out.read_text())["images_per_second"])
    ips = statistics.median(rates)
    return {"processes": procs, "threads_per_process": threads, "batch_per_process": args.batch_size,
            "global_batch": args.batch_size * procs, "images_per_s": round(ips, 2),
            "steps_per_s": round(ips / (args.batch_size * procs), 3), "runs": [round(x, 2) for x in rates]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worker", nargs=5, metavar=("COCO", "OUT", "STEPS", "BATCH", "THREADS"), help=argparse.SUPPRESS)
    p.add_argument("--procs", type=int, nargs="+", default=[1, 2])
    p.add_argument("--threads", type=int, nargs="+", default=[1], help="torch threads per process")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=4, help="images per process and step")
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args(argv)
    if args.worker:
        coco, out, steps, batch, threads = args.worker
        _worker(coco, out, int(steps), int(batch), int(threads))
        return 0
    from benchmarks._common import machine_info

    load_before = [round(x, 2) for x in os.getloadavg()]
    rows: List[Dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        coco = _make_data(tmp / "data", 64, args.size)
        for procs in args.procs:
            for threads in args.threads:
                rows.append(_run(procs, threads, coco, tmp, args))
    report = {"command": "python -m benchmarks.bench_ddp " + " ".join(sys.argv[1:]), "machine": machine_info(),
              "loadavg_before": load_before, "loadavg_after": [round(x, 2) for x in os.getloadavg()],
              "setup": f"fcos_tiny, {args.size} px images, no augmentation, {args.steps} steps, gloo",
              "results": rows, "gpu": "not measured (no GPU lent)"}
    from maritime_sod.outputs import atomic_write_json

    atomic_write_json(args.out, report, indent=1)
    print(f"load average before {load_before}, after {report['loadavg_after']}")
    print("| processes | threads each | images/step | steps/s | images/s |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['processes']} | {r['threads_per_process']} | {r['global_batch']} | {r['steps_per_s']} | "
              f"{r['images_per_s']} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

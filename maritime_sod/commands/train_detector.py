"""`maritime-sod train-detector`: train a detector on COCO sets (or on freshly generated synthetic data).

Examples:

    maritime-sod train-detector --train tiles/train.json --val tiles/val.json --out runs/det.pt --epochs 30
    maritime-sod train-detector --synthetic runs/synth --out maritime_sod/weights/detector.pt --max-minutes 45

With `--synthetic DIR` the training, validation and test sets are generated (once) under DIR with
`maritime_sod.models.training.prepare_synthetic_data`; the test set is then evaluated sliced at native
resolution and the metrics are written next to the checkpoint (`--metrics-out`).

Before any data is prepared or any step is trained, `--out` and `--metrics-out` are checked to be writable
file names (not folders, not an input), `--device` to exist and `--resume` to be a detector checkpoint; the
checkpoint is written atomically (a failed or interrupted save leaves the previous one), and a lock file next to
it keeps a second run from writing the same checkpoint.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    from ..registry import names
    from ._common import positive_int

    p = subparsers.add_parser("train-detector", help="train a small-object detector (FCOS) on COCO tiles",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    data = p.add_argument_group("data")
    data.add_argument("--train", metavar="COCO", help="training annotations (COCO JSON, e.g. tiled)")
    data.add_argument("--val", metavar="COCO", help="validation annotations (COCO JSON)")
    data.add_argument("--images", metavar="DIR", help="image folder of --train (default: next to the JSON)")
    data.add_argument("--val-images", metavar="DIR", help="image folder of --val")
    data.add_argument("--test", metavar="COCO", help="full-size test set evaluated sliced at the end")
    data.add_argument("--test-images", metavar="DIR", help="image folder of --test")
    data.add_argument("--test-tile-size", type=int, default=640, help="tile side of the sliced test (640)")
    data.add_argument("--synthetic", metavar="DIR",
                      help="generate synthetic train/val/test sets under DIR (reused if present) and use them")
    data.add_argument("--synthetic-images", type=int, default=None, metavar="N",
                      help="with --synthetic: frames rendered for train + val (default: the 'train' recipe's 400)")
    data.add_argument("--synthetic-scales", nargs="+", default=["none"], metavar="POLICY", choices=names("scale policy"),
                      help="with --synthetic: tile every frame at each of these scale policies (e.g. none dss_v2: "
                           "native and DSS-scaled tiles; default none)")
    data.add_argument("--synthetic-workers", type=positive_int, default=2, metavar="N",
                      help="with --synthetic: processes that render the frames (default 2)")
    data.add_argument("--synthetic-flights", type=int, default=0, metavar="N",
                      help="with --synthetic: also train on the frames of N synthetic flights (sweeps, descents and "
                           "a hover in the M210 cameras, MP4-compressed; maritime_sod.data.synthetic.flight_frames; "
                           "training split only; default 0)")
    data.add_argument("--synthetic-flight-every", type=positive_int, default=1, metavar="K",
                      help="with --synthetic-flights: every K-th frame of each flight (default 1: all)")
    data.add_argument("--empty-share", type=float, default=None, metavar="F",
                      help="with --synthetic: empty tiles up to this share of the set, hard negatives first "
                           "(default: 15 %% of the empty tiles)")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint to write")
    p.add_argument("--preset", default="fcos_tiny", choices=names("detector preset"),
                   help="model preset (maritime_sod.models.DETECTOR_PRESETS; default fcos_tiny)")
    p.add_argument("--cls-loss", default=None, choices=["focal", "quality_focal"],
                   help="classification loss: focal (torchvision's FCOS; the default) or quality_focal (IoU-valued "
                        "targets, DetectorConfig.cls_loss); --resume keeps the checkpoint's")
    p.add_argument("--epochs", type=int, default=30, help="passes over the training set; the schedule's length (30)")
    p.add_argument("--max-minutes", type=float, default=None, help="time budget of this run in minutes (after --resume too: the earlier run does not count); "
                        "stops cleanly after the step that spends it, then validates and saves")
    p.add_argument("--batch-size", type=int, default=8, help="images per optimisation step (8)")
    p.add_argument("--lr", type=float, default=2e-3, help="peak AdamW learning rate (2e-3)")
    p.add_argument("--warmup-steps", type=int, default=200, help="linear warm-up steps before the cosine decay (200)")
    p.add_argument("--crop-size", type=int, default=416, help="random crop side for training (0: none)")
    p.add_argument("--scale-jitter", type=float, nargs=2, default=(0.75, 1.33), metavar=("LO", "HI"),
                   help="log-uniform scale jitter range (default 0.75 1.33; 1 1 disables it)")
    p.add_argument("--val-every", type=int, default=5, help="validate every N epochs (and at the end)")
    p.add_argument("--val-max-images", type=int, default=None, metavar="N",
                   help="validate on the first N images only (default: all)")
    p.add_argument("--resume", metavar="CKPT", help="continue from a checkpoint")
    p.add_argument("--init", metavar="CKPT",
                   help="start from this detector's weights with a fresh optimizer and schedule (fine-tuning, e.g. "
                        "the shipped weights on new data); same --preset; not with --resume")
    p.add_argument("--device", default=None, help="cpu | cuda | cuda:N (default: cuda when available)")
    p.add_argument("--seed", type=int, default=0, help="seed of data order, augmentation and weights (0)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default torch's; 1 is faster on a CPU shared with other jobs)")
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="processes that load and augment the training samples ahead of the steps (default 0: in "
                        "the training process, as every shipped round; N >= 1 seeds each sample's augmentation "
                        "from (seed, epoch, batch, position): the same batches with any N, not those of 0; for a "
                        "GPU, which otherwise waits for one core's JPEG decoding)")
    p.add_argument("--freeze-norm", action="store_true",
                   help="BatchNorm layers keep their running statistics (TrainConfig.freeze_norm): for fine-tuning "
                        "with few images per step, e.g. --crop-size 640 --batch-size 2")
    p.add_argument("--metrics-out", metavar="JSON", help="write validation/test metrics here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..checkpoint_io import read_checkpoint
    from ..distributed import is_main_process
    from ..models.checkpoint import CHECKPOINT_FORMAT
    from ..outputs import RunLock, check_output_file
    from ._common import command_line, resolve_device

    started = time.perf_counter()
    command = command_line()
    # pre-flight: every place the run will write, the device and the resumed checkpoint, before any work
    inputs = [p for p in (args.train, args.val, args.test, args.resume, args.init) if p]
    out = check_output_file(args.out, "--out", inputs=inputs)
    if args.metrics_out:
        check_output_file(args.metrics_out, "--metrics-out", inputs=inputs + [args.out])
        if Path(args.metrics_out).absolute() == out.absolute():
            raise ValueError(f"--metrics-out {args.metrics_out!r}: is the same file as --out")
    for name, path in (("--train", args.train), ("--val", args.val), ("--test", args.test)):
        if path and not Path(path).is_file():
            raise FileNotFoundError(f"{name}: no such file {path!r}")
    if not args.train and not args.synthetic:
        raise ValueError("--train: expected a COCO annotation file (or --synthetic DIR), got none")
    if args.synthetic_flights < 0:
        raise ValueError(f"--synthetic-flights: expected an int >= 0, got {args.synthetic_flights}")
    if args.synthetic_flights and not args.synthetic:
        raise ValueError(f"--synthetic-flights {args.synthetic_flights}: expected --synthetic DIR as well, got none")
    if args.device is not None:
        resolve_device(args.device)
    if args.resume and args.init:
        raise ValueError(f"--init {args.init!r}: expected --init or --resume, got both")
    if args.resume:
        resume_ck = read_checkpoint(args.resume, CHECKPOINT_FORMAT, f"--resume {args.resume!r}")
        stored = ((resume_ck.get("model") or {}).get("overrides") or {}).get("cls_loss", "focal")
        if args.cls_loss is not None and args.cls_loss != stored:
            raise ValueError(f"--cls-loss {args.cls_loss}: --resume {args.resume!r} was trained with {stored!r}; "
                             f"expected --cls-loss {stored} or none")
        args.cls_loss = stored
    if args.init:
        init_ck = read_checkpoint(args.init, CHECKPOINT_FORMAT, f"--init {args.init!r}")
        init_preset = (init_ck.get("model") or {}).get("preset")
        if init_preset != args.preset:
            raise ValueError(f"--init {args.init!r}: holds a {init_preset!r} model, expected --preset {args.preset!r}")
    if args.workers < 0:
        raise ValueError(f"--workers: expected an int >= 0, got {args.workers}")
    if args.max_minutes is not None and not (args.max_minutes > 0 and args.max_minutes < float("inf")):
        raise ValueError(f"--max-minutes: expected a positive number of minutes, got {args.max_minutes!r}")
    lock = RunLock(out.parent, name=f".{out.name}.lock", option="--out")
    if is_main_process():  # torchrun: rank 0 writes the checkpoint, so it alone holds the lock (issue 16)
        lock.acquire()
    try:
        return _run(args, started, command)
    finally:
        lock.release()


def _run(args: argparse.Namespace, started: float, command: str) -> int:
    from ..models import AugmentConfig, SlicedDetector, TrainConfig, evaluate_detector, load_checkpoint, train
    from ..distributed import is_main_process, rank0_first
    from ..models.training import prepare_synthetic_data
    from ..outputs import atomic_write_text

    train_json, val_json, test_json = args.train, args.val, args.test
    if args.synthetic:
        with rank0_first("train-detector: synthetic data"):  # torchrun: rank 0 generates, the others reuse
            sets = prepare_synthetic_data(args.synthetic, seed=args.seed, show_progress=not args.no_progress,
                                          num_train=args.synthetic_images, scales=args.synthetic_scales,
                                          empty_share=args.empty_share, workers=args.synthetic_workers,
                                          flights=args.synthetic_flights, flight_every=args.synthetic_flight_every)
        train_json, val_json = str(sets["train"]), str(sets["val"])
        test_json = test_json or str(sets["test"])
    if not train_json:
        raise ValueError("--train: expected a COCO annotation file (or --synthetic DIR), got none")
    for name, path in (("--train", train_json), ("--val", val_json), ("--test", test_json)):
        if path and not Path(path).is_file():
            raise FileNotFoundError(f"{name}: no such file {path!r}")
    aug = AugmentConfig(crop_size=args.crop_size or None, scale_range=tuple(args.scale_jitter))
    cfg = TrainConfig(
        train=train_json, val=val_json, out=args.out, images=args.images, val_images=args.val_images,
        preset=args.preset, epochs=args.epochs, max_minutes=args.max_minutes, batch_size=args.batch_size,
        lr=args.lr, warmup_steps=args.warmup_steps, augment=aug, val_every=args.val_every,
        val_max_images=args.val_max_images,
        device=args.device, seed=args.seed, resume=args.resume, init=args.init, threads=args.threads,
        workers=args.workers, freeze_norm=args.freeze_norm,
        progress=False if args.no_progress else None, meta={"command": command},
        overrides={} if args.cls_loss in (None, "focal") else {"cls_loss": args.cls_loss},
    )
    summary = train(cfg)  # under torchrun (WORLD_SIZE > 1): DistributedDataParallel, maritime_sod.models.ddp
    if not is_main_process():  # rank 0 tests and reports
        return 0
    report = {"command": command, "checkpoint": str(args.out), "steps": summary["steps"],
              "epochs": summary["epochs"], "minutes": round(summary["minutes"], 2), "stopped": summary["stopped"],
              "val": summary["val"], "history": summary["history"]}
    if test_json:
        model, _ = load_checkpoint(args.out, device=args.device)
        model.score_thresh = 0.05
        tile = args.test_tile_size
        # NMS/IoU merging for COCO AP at score 0.05: greedy NMM/IoS unions of low-score boxes swallow the good
        # ones (shipped weights: AP50 0.053 vs 0.229, python -m benchmarks.detector_diagnostics).
        sliced = SlicedDetector(model, tile_size=tile, overlap=0.2, batch_size=8, merge="nms", match_metric="iou",
                                match_threshold=0.5)
        print(f"evaluating {test_json} sliced at native resolution ({tile} px tiles, 20 % overlap)", flush=True)
        report["test"] = evaluate_detector(sliced, test_json, image_dir=args.test_images, batch_size=1,
                                           progress=not args.no_progress)
        report["test"]["setup"] = (f"SlicedDetector(tile_size={tile}, overlap=0.2, merge=nms, iou 0.5), score_thresh "
                                   "0.05, native resolution")
        t = report["test"]
        print(f"test: AP {t['AP']:.4f} AP50 {t['AP50']:.4f} AP50_small {t['AP50_small']:.4f} "
              f"AP50_medium {t['AP50_medium']:.4f} AP50_large {t['AP50_large']:.4f}", flush=True)
    report["total_minutes"] = round((time.perf_counter() - started) / 60.0, 2)  # data + training + test
    if args.metrics_out:
        atomic_write_text(args.metrics_out, json.dumps(report, indent=1, default=str))
        print(f"wrote {args.metrics_out}")
    return 0

"""Run by tests/distributed/test_ddp.py under torchrun: two short trainings through
maritime_sod.models.training.train (which hands over to train_ddp under torchrun); every rank saves its own
weights so that the test can compare the ranks.

Usage: python -m torch.distributed.run ... _ddp_worker.py SAME_COCO VARIED_COCO OUT_DIR
"""
import json
import sys
from pathlib import Path

import torch

from maritime_sod.distributed import rank
from maritime_sod.models.training import TrainConfig, train

same, varied, out = sys.argv[1], sys.argv[2], Path(sys.argv[3])
for name, coco in (("same", same), ("varied", varied)):
    cfg = TrainConfig(train=coco, out=str(out / f"{name}.pt"), epochs=1, batch_size=2, lr=1e-2, warmup_steps=0,
                      augment=None, max_steps=3, seed=0, threads=1, log_every=0, progress=False,
                      overrides={"channels_last": False})  # NCHW: conv results do not depend on the batch size
    summary = train(cfg)
    torch.save(summary["model"].state_dict(), out / f"{name}_rank{rank()}.pt")
    (out / f"{name}_rank{rank()}.json").write_text(json.dumps(
        {k: summary[k] for k in ("steps", "world_size", "global_batch_size", "losses", "stopped")}))

"""Run by tests/distributed/test_torchrun.py under torchrun: the sharded detect runner with a stand-in for the
single-process command, so that one rank can die outright (os._exit) or hang.

Usage: python -m torch.distributed.run ... _detect_worker.py {die|hang} IMAGE_DIR OUT
"""
import os
import sys
import time

from maritime_sod.cli import build_parser
from maritime_sod.distributed import rank, run_sharded_detect

mode, images, out = sys.argv[1:4]
args = build_parser().parse_args(["detect", images, "--out", out, "--no-progress", "--device", "cpu"])


def stand_in(shard_args):
    if rank() == 1:
        if mode == "die":
            os._exit(3)  # no exception, no cleanup: as a segfault or the OOM killer would end it
        time.sleep(60)  # hang: the others must not wait for ever
    return 0


sys.exit(run_sharded_detect(args, stand_in))

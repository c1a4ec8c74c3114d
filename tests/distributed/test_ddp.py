"""DDP training with 2 CPU processes (gloo): the ranks' weights stay identical, and with identical images the
run matches one process training with the doubled batch; `torchrun ... train-detector` writes a checkpoint."""
import json

import pytest
import torch

from maritime_sod.data.coco import write_coco
from maritime_sod.data.image import save_image
from maritime_sod.models.checkpoint import load_checkpoint
from maritime_sod.models.ddp import train_ddp
from maritime_sod.models.factory import build_detector
from maritime_sod.models.training import TrainConfig, train

from .conftest import HERE, torchrun


def _coco(root, n, same):
    """`n` 64 px images with two squares (class 1 and 2); all the same image when `same`."""
    g = torch.Generator().manual_seed(1)
    images, anns = [], []
    for i in range(n):
        if same:
            g.manual_seed(1)
        img = torch.zeros(3, 64, 64)
        img[1], img[2] = 0.2, 0.4
        for c in (1, 2):
            w = int(torch.randint(8, 14, (), generator=g))
            x, y = (int(torch.randint(0, 64 - w, (), generator=g)) for _ in range(2))
            img[:, y:y + w, x:x + w] = 1.0 if c == 1 else 0.6
            anns.append({"image_id": i + 1, "category_id": c, "bbox": [x, y, w, w]})
        save_image(root / "images" / f"im{i}.png", img)
        images.append({"id": i + 1, "file_name": f"im{i}.png", "width": 64, "height": 64})
    return write_coco(root / "annotations.json", images, anns)


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp")
    same, varied = _coco(root / "same", 12, True), _coco(root / "varied", 12, False)
    out = root / "out"
    out.mkdir()
    proc = torchrun([HERE / "_ddp_worker.py", same, varied, out], cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return same, out, proc


def _state(path):
    return torch.load(path, weights_only=True)


def test_ranks_keep_identical_weights_on_different_images(ddp_run):
    _, out, _ = ddp_run
    r0, r1 = _state(out / "varied_rank0.pt"), _state(out / "varied_rank1.pt")
    assert r0.keys() == r1.keys()
    assert all(torch.equal(r0[k], r1[k]) for k in r0)  # gradients all-reduced: bit-identical updates
    ckpt, _ = load_checkpoint(out / "varied.pt")
    assert all(torch.equal(v, r0[k]) for k, v in ckpt.state_dict().items())  # rank 0 wrote the checkpoint
    info = json.loads((out / "varied_rank1.json").read_text())
    assert info["steps"] == 3 and info["world_size"] == 2 and info["global_batch_size"] == 4
    assert info["stopped"] == "max_steps"


def test_two_ranks_match_one_process_with_the_doubled_batch(ddp_run, tmp_path):
    same, out, _ = ddp_run
    # NCHW weights: there, a convolution of 2 images gives what it gives for 4 (channels_last kernels change
    # the summation order with the batch, and AdamW's first steps turn that rounding into sign flips)
    cfg = TrainConfig(train=str(same), out=str(tmp_path / "single.pt"), epochs=1, batch_size=4, lr=1e-2,
                      warmup_steps=0, augment=None, max_steps=3, seed=0, threads=1, log_every=0, progress=False,
                      overrides={"channels_last": False})
    summary = train(cfg)
    single, _ = load_checkpoint(tmp_path / "single.pt")
    ddp = _state(out / "same_rank0.pt")
    torch.manual_seed(0)
    init = build_detector("fcos_tiny", channels_last=False).state_dict()
    # running_var is left out: BatchNorm's unbiased running variance uses each process's own batch (n / (n - 1))
    keys = [k for k, v in ddp.items() if v.is_floating_point() and not k.endswith("running_var")]
    moved = max(float((ddp[k] - init[k]).abs().max()) for k in keys)
    worst = max(float((single.state_dict()[k] - ddp[k]).abs().max()) for k in keys)
    # three steps at lr 1e-2 move the weights by about 3e-2 (one step fewer, or another learning rate, by 1e-2
    # or more); the two runs differ by rounding only, which AdamW's sign-like first steps turn into at most
    # ~5e-4 on weights whose gradient is almost 0
    assert moved > 2e-2
    assert worst < 2e-3
    losses = json.loads((out / "same_rank0.json").read_text())["losses"]
    assert losses == pytest.approx(summary["losses"], rel=1e-4)


def test_torchrun_train_detector_writes_a_resumable_checkpoint(ddp_run, tmp_path):
    same, _, _ = ddp_run

    def command(out, *more):
        return ["-m", "maritime_sod", "train-detector", "--train", same, "--out", out, "--batch-size", "2",
                "--crop-size", "0", "--no-progress", "--threads", "1", "--warmup-steps", "0", *more]

    first_ckpt, second_ckpt = tmp_path / "det.pt", tmp_path / "det2.pt"
    proc = torchrun(command(first_ckpt, "--epochs", "1"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _, first = load_checkpoint(first_ckpt)
    assert (first["epoch"], first["step"], first["meta"]["world_size"]) == (1, 3, 2)  # 12 images, 4 per step
    proc = torchrun(command(second_ckpt, "--epochs", "2", "--resume", first_ckpt), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _, second = load_checkpoint(second_ckpt)
    # rank 0 logs on stderr, as one process does (the one loop of maritime_sod.trainer)
    assert (second["epoch"], second["step"]) == (2, 6) and "resumed from" in proc.stderr
    assert "epoch 2/2: 3 steps" in proc.stderr and proc.stderr.count("resumed from") == 1  # rank 0 only


def test_train_ddp_runs_the_loop_of_train_with_its_budget_rules(ddp_run, tmp_path, fake_clock):
    # in one process (no torchrun) train_ddp is the same TrainingLoop: the fake clock advances one minute per
    # reading, so a 2.5 min budget gives exactly 3 steps; a resume gets the budget of its own invocation (1.5 min:
    # 2 more steps), the checkpoint's elapsed time goes on counting, and the thread setting is restored
    same, _, _ = ddp_run
    base = dict(train=str(same), out=str(tmp_path / "det.pt"), epochs=5, batch_size=2, warmup_steps=0,
                augment=None, seed=0, threads=2, log_every=0, progress=False, overrides={"channels_last": False})
    before = torch.get_num_threads()  # 1 (conftest)
    first = train_ddp(TrainConfig(max_minutes=2.5, **base))
    assert (first["stopped"], first["steps"], first["world_size"]) == ("max_minutes", 3, 1)
    assert first["minutes"] == pytest.approx(3.0) and len(first["losses"]) == 3
    again = train_ddp(TrainConfig(max_minutes=1.5, resume=str(tmp_path / "det.pt"), **base))
    assert (again["stopped"], again["steps"]) == ("max_minutes", 5)
    assert again["minutes_this_run"] == pytest.approx(2.0) and again["minutes"] == pytest.approx(5.0)
    _, ckpt = load_checkpoint(tmp_path / "det.pt")
    assert ckpt["step"] == 5 and ckpt["elapsed_s"] == pytest.approx(300.0)
    assert torch.get_num_threads() == before


def test_train_ddp_freeze_norm_keeps_the_batch_norm_statistics(ddp_run, tmp_path):
    # one process, no torchrun: from scratch the BatchNorm layers start at mean 0, variance 1, no batch seen;
    # frozen they end there after 2 steps, free they move
    same, _, _ = ddp_run
    base = dict(train=str(same), epochs=1, max_steps=2, batch_size=2, warmup_steps=0, augment=None, seed=0,
                log_every=0, progress=False, overrides={"channels_last": False})
    stats = {}
    for freeze in (True, False):
        train_ddp(TrainConfig(out=str(tmp_path / f"{freeze}.pt"), freeze_norm=freeze, **base))
        model, _ = load_checkpoint(tmp_path / f"{freeze}.pt")
        stats[freeze] = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert stats[True] and all(int(m.num_batches_tracked) == 0 and torch.all(m.running_mean == 0)
                               and torch.all(m.running_var == 1) for m in stats[True])
    assert all(int(m.num_batches_tracked) == 2 for m in stats[False])

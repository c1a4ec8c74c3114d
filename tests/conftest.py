"""Fixtures shared by every test directory: fixture files, devices and dtypes, a fake clock, and the small
generated data sets (a toy detector COCO set, tiny VAE sea sets and a VAE trained on them) that the library tests
(tests/models, tests/vae) and the command-line tests (tests/commands) both use."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from maritime_sod.data.coco import write_coco
from maritime_sod.data.image import save_image

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    """tests/fixtures: small real data shipped with the tests (see tests/fixtures/README.md)."""
    return FIXTURES


# ------------------------------------------------------------------------------------------------ devices, dtypes
@pytest.fixture(params=["cpu", "cuda"])
def device(request):
    """Every device a test should hold on: the CPU always, CUDA when there is one (skipped otherwise). Parity
    tests compare what runs on `device` with the CPU result."""
    import torch

    if request.param == "cuda" and not torch.cuda.is_available():
        pytest.skip("needs CUDA")
    return torch.device(request.param)


@pytest.fixture(params=["float32", "float64"])
def float_dtype(request):
    """The floating dtypes box and image code must handle alike."""
    import torch

    return getattr(torch, request.param)


# ------------------------------------------------------------------------------------------------------- clock
class FakeClock:
    """Advances `step` seconds at every reading (`maritime_sod.trainer.TrainingLoop` reads its clock once at the
    start and once after each step, so a time budget gives an exact number of steps)."""

    def __init__(self, step: float) -> None:
        self.t, self.step = 0.0, step

    def __call__(self) -> float:
        value = self.t
        self.t += self.step
        return value


@pytest.fixture
def fake_clock(monkeypatch):
    """Install a FakeClock of one minute per reading as the training loop's clock; returns it."""
    from maritime_sod import trainer

    clock = FakeClock(60.0)
    monkeypatch.setattr(trainer, "CLOCK", clock)
    return clock


# ------------------------------------------------------------------------------------------- toy detector data
def make_toy_coco(root: Path, n: int = 6, size: int = 96, seed: int = 0) -> Path:
    """``n`` dark-blue ``size`` px images with 3 bright squares each (class 1 white, class 2 red); COCO file."""
    g = torch.Generator().manual_seed(seed)
    images, anns = [], []
    for i in range(n):
        img = torch.zeros(3, size, size)
        img[1], img[2] = 0.2, 0.4
        for j in range(3):
            w = int(torch.randint(6, 16, (), generator=g))
            x = int(torch.randint(0, size - w, (), generator=g))
            y = int(torch.randint(0, size - w, (), generator=g))
            c = 1 + j % 2
            color = [1.0, 1.0, 1.0] if c == 1 else [1.0, 0.2, 0.1]
            img[:, y:y + w, x:x + w] = torch.tensor(color)[:, None, None]
            anns.append({"image_id": i + 1, "category_id": c, "bbox": [x, y, w, w]})
        save_image(root / "images" / f"img{i}.png", img)
        images.append({"id": i + 1, "file_name": f"img{i}.png", "width": size, "height": size,
                       "meta": {"altitude": 20.0 + i}})
    return write_coco(root / "annotations.json", images, anns)


@pytest.fixture(scope="session")
def toy_coco(tmp_path_factory) -> Path:
    return make_toy_coco(tmp_path_factory.mktemp("toy"))


# --------------------------------------------------------------------------------------------------- VAE data
def sea(seed, h=128, w=192):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    base = np.array([0.10, 0.30, 0.45], np.float32) + rng.uniform(-0.05, 0.05, 3).astype(np.float32)
    waves = 0.03 * np.sin(xx / 6.0 + rng.uniform(0, 6)) * np.cos(yy / 9.0)
    img = base[None, None, :] + waves[..., None] + rng.normal(0, 0.01, (h, w, 1)).astype(np.float32)
    return np.clip(img, 0, 1)


def write_set(root, n=6, objects=True, h=128, w=192):
    images, anns = [], []
    (root / "images").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        img = sea(i, h, w)
        if objects and i % 2 == 0:
            img[40:52, 100:112] = (0.95, 0.9, 0.2)
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1, "bbox": [100, 40, 12, 12],
                         "area": 144, "iscrowd": 0})
        name = f"img_{i}.png"
        save_image(root / "images" / name, (img * 255).round().astype(np.uint8))
        images.append({"id": i + 1, "file_name": name, "width": w, "height": h})
    cats = [{"id": 1, "name": "swimmer"}]
    path = root / "annotations.json"
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": cats}))
    return path


@pytest.fixture(scope="session")
def tiny_coco(tmp_path_factory):
    return write_set(tmp_path_factory.mktemp("vae_coco"))


@pytest.fixture(scope="session")
def tiny_background(tmp_path_factory):
    return write_set(tmp_path_factory.mktemp("vae_bg"), n=8, objects=False)


@pytest.fixture(scope="session")
def trained_ckpt(tmp_path_factory, tiny_background):
    """A compact VAE trained for a few epochs on the tiny backgrounds (shared by several tests)."""
    import torch

    from maritime_sod.vae import TrainConfig, train_vae

    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("vae_ckpt") / "vae.pt"
    # one thread: small convs gain nothing from more, and a busy CI machine punishes oversubscription (train_vae
    # restores the previous setting itself)
    meta = train_vae(TrainConfig(data=str(tiny_background), out=str(out), epochs=6, batch_size=16, lr=2e-3,
                                 val_fraction=0.25, progress=False, min_score_quantile=99.9, threads=1))
    return out, meta

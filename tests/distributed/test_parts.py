"""The parts of the distributed path that run in one process: rank discovery, sharding, the DDP batch split, the
gather of detect shards, the frame loader and the --amp wrapper (no process group is started here)."""
import json
import random

import pytest
import torch

from maritime_sod import distributed as D
from maritime_sod.accel import amp_dtype, autocast, wrap_detect
from maritime_sod.data.image import load_image, save_image
from maritime_sod.data.loader import FrameLoader
from maritime_sod.models.ddp import agree, rank_batch, rank_generator, steps_per_epoch, weights_checksum
from maritime_sod.outputs import OutputDir

TORCHRUN_ENV = {"WORLD_SIZE": "2", "RANK": "1", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2",
                "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "29500"}


# ------------------------------------------------------------------------------------------ rank discovery
def test_dist_info_reads_torchrun_variables():
    info = D.dist_info(TORCHRUN_ENV)
    assert (info.rank, info.world_size, info.local_rank, info.local_world_size) == (1, 2, 1, 2)
    assert (info.master_addr, info.master_port) == ("127.0.0.1", 29500)
    assert info.distributed and not info.main


def test_dist_info_without_torchrun_is_one_process():
    info = D.dist_info({})
    assert (info.rank, info.world_size, info.local_rank, info.master_addr) == (0, 1, 0, None)
    assert not info.distributed and info.main


@pytest.mark.parametrize("change, message", [
    ({"RANK": "one"}, r"RANK: expected an integer >= 0, got 'one'"),
    ({"RANK": "2"}, r"RANK: expected an integer below WORLD_SIZE=2, got 2"),
    ({"WORLD_SIZE": "0"}, r"WORLD_SIZE: expected an integer >= 1, got '0'"),
    ({"LOCAL_RANK": "3"}, r"LOCAL_RANK: expected an integer below LOCAL_WORLD_SIZE=2, got 3"),
    ({"MASTER_PORT": None}, r"MASTER_PORT: expected with WORLD_SIZE=2"),
    ({"MASTER_ADDR": None, "MASTER_PORT": None}, r"MASTER_ADDR and MASTER_PORT: expected with WORLD_SIZE=2"),
])
def test_dist_info_errors_name_the_variable(change, message):
    env = {k: v for k, v in {**TORCHRUN_ENV, **change}.items() if v is not None}
    with pytest.raises(ValueError, match=message):
        D.dist_info(env)


def test_timeout_from_environment():
    assert D.timeout_seconds({}) == 1800.0
    assert D.timeout_seconds({D.TIMEOUT_ENV: "2.5"}) == 2.5
    for bad in ("soon", "0", "-3", "inf"):
        with pytest.raises(ValueError, match=f"MARITIME_SOD_DIST_TIMEOUT: expected a positive number of seconds, "
                                             f"got '{bad}'"):
            D.timeout_seconds({D.TIMEOUT_ENV: bad})


def test_backend_choice():
    assert D.default_backend("cpu") == "gloo"
    assert D.default_backend(None) == "gloo"
    assert D.default_backend(torch.device("cuda", 1)) == "cpu:gloo,cuda:nccl"


def test_collectives_are_no_ops_in_one_process(monkeypatch):
    for name in TORCHRUN_ENV:
        monkeypatch.delenv(name, raising=False)
    assert D.init() == D.DistInfo() and not D.is_initialized()
    D.barrier()
    assert D.broadcast_object({"a": 1}) == {"a": 1}
    assert D.all_gather_objects("x") == ["x"]
    ran = []
    with D.rank0_first():
        ran.append(1)
    assert ran == [1]
    assert agree(True, 3.0, 0.5) == (True, 3.0, 0.5)


# ------------------------------------------------------------------------------------------------ sharding
def test_shard_is_sorted_and_rank_strided():
    assert D.shard(["c", "a", "b", "d", "e"], 0, 2) == ["a", "c", "e"]
    assert D.shard(["c", "a", "b", "d", "e"], 1, 2) == ["b", "d"]
    assert D.shard(["b", "a"], 2, 3) == []  # more ranks than items: this rank gets none
    assert D.shard(["b", "a"], 0, 1) == ["a", "b"]
    assert D.shard([], 0, 4) == []
    assert D.shard(["b", "a", "c"], 0, 2, key=None) == ["b", "c"]  # the given order


def test_shard_partitions_any_input():
    rng = random.Random(0)
    for _ in range(50):
        items = [f"f{rng.randrange(1000):04d}.jpg" for _ in range(rng.randrange(0, 30))]
        world = rng.randrange(1, 7)
        shards = [D.shard(items, r, world) for r in range(world)]
        assert sorted(x for s in shards for x in s) == sorted(items)
        sizes = [len(s) for s in shards]
        assert max(sizes) - min(sizes) <= 1
        random.Random(1).shuffle(items)
        assert [D.shard(items, r, world) for r in range(world)] == shards  # input order does not matter


@pytest.mark.parametrize("rank, world, message", [(2, 2, r"rank: expected an integer in \[0, 2\), got 2"),
                                                  (-1, 2, r"rank: expected an integer in \[0, 2\), got -1"),
                                                  (0, 0, r"world_size: expected an integer >= 1, got 0")])
def test_shard_errors(rank, world, message):
    with pytest.raises(ValueError, match=message):
        D.shard(["a"], rank, world)


def test_normalise_results_orders_by_image_class_score_box():
    a = {"image_id": 2, "category_id": 1, "bbox": [0, 0, 1, 1], "score": 0.5}
    b = {"image_id": 1, "category_id": 3, "bbox": [5, 0, 1, 1], "score": 0.9}
    c = {"image_id": 1, "category_id": 1, "bbox": [9, 0, 1, 1], "score": 0.2}
    d = {"image_id": 1, "category_id": 1, "bbox": [1, 0, 1, 1], "score": 0.7}
    assert D.normalise_results([a, b, c, d]) == [d, c, b, a]
    assert D.normalise_results([]) == []


# --------------------------------------------------------------------------------------- DDP batch split
def test_rank_batches_split_the_global_batch():
    order = torch.tensor([5, 3, 0, 1, 4, 2])
    assert steps_per_epoch(6, 2, 2) == 2
    assert rank_batch(order, 0, 2, 0, 2).tolist() == [5, 0]
    assert rank_batch(order, 0, 2, 1, 2).tolist() == [3, 1]
    assert rank_batch(order, 1, 2, 0, 2).tolist() == [4]
    assert rank_batch(order, 1, 2, 1, 2).tolist() == [2]
    # 5 images: the last global batch [2] is topped up from the start of the order (no rank without images)
    order5 = torch.tensor([4, 1, 3, 0, 2])
    assert rank_batch(order5, 1, 2, 0, 2).tolist() == [2]
    assert rank_batch(order5, 1, 2, 1, 2).tolist() == [4]
    with pytest.raises(ValueError, match=r"step_in_epoch: expected an integer in \[0, 2\), got 2"):
        rank_batch(order, 2, 2, 0, 2)


def test_rank_batches_cover_the_epoch_like_one_process_with_the_global_batch():
    rng = random.Random(3)
    for _ in range(40):
        n, b, w = rng.randrange(1, 40), rng.randrange(1, 5), rng.randrange(1, 5)
        order = torch.randperm(n, generator=torch.Generator().manual_seed(rng.randrange(100)))
        for s in range(steps_per_epoch(n, b, w)):
            parts = [rank_batch(order, s, b, r, w) for r in range(w)]
            assert all(1 <= len(p) <= b for p in parts)
            single = order[s * b * w:(s + 1) * b * w].tolist()
            got = sorted(x for p in parts for x in p.tolist())
            if len(single) >= w:
                assert got == sorted(single)  # what one process with batch b * w takes at this step
            else:
                assert set(single) <= set(got)


def test_rank_generators_differ_by_rank_and_step_and_repeat():
    def draw(*key):
        return torch.rand(4, generator=rank_generator(*key)).tolist()

    assert draw(0, 0, 0) == draw(0, 0, 0)
    assert len({tuple(draw(0, r, s)) for r in range(3) for s in range(3)}) == 9
    assert draw(1, 0, 0) != draw(0, 0, 0)


def test_weights_checksum_sees_a_change():
    model = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.BatchNorm1d(2))
    before = weights_checksum(model)
    with torch.no_grad():
        model[0].weight[0, 0] += 1.0
    after = weights_checksum(model)
    assert after[0] - before[0] == pytest.approx(1.0)
    assert torch.equal(after[1:], before[1:])


# ------------------------------------------------------------------------------------------ shard gather
def _shard(root, rank, images, results, record, drawings=()):
    d = root / D.SHARDS_DIR / f"rank-{rank:05d}"
    d.mkdir(parents=True)
    (d / "images.json").write_text(json.dumps(images))
    (d / "detections.json").write_text(json.dumps(results))
    (d / "run.json").write_text(json.dumps(record))
    for name, text in drawings:
        (d / name).write_text(text)
    return d


def _det(image_id, x):
    return {"image_id": image_id, "category_id": 1, "bbox": [x, 0.0, 2.0, 2.0], "score": 0.5}


@pytest.mark.parametrize("meta", [False, True])
def test_gather_renumbers_ids_orders_and_renames_drawings_as_one_process(tmp_path, meta):
    src = tmp_path / "in"
    files = [src / "x.jpg", src / "x.png", src / "y.jpg"]  # sorted; rank 0: x.jpg, y.jpg; rank 1: x.png
    out = tmp_path / "out"
    # one process would number x.jpg 1, x.png 2, y.jpg 3 (with --meta giving y.jpg id 10: 11, 12 and 10)
    ids0 = {"x.jpg": 11, "y.jpg": 10} if meta else {"x.jpg": 1, "y.jpg": 2}
    ids1 = {"x.png": 11} if meta else {"x.png": 1}
    missing0, missing1 = (["x.jpg"], ["x.png"]) if meta else ([], [])
    d0 = _shard(out, 0, [{"id": ids0["x.jpg"], "file_name": str(files[0]), "drawing": "x.jpg"},
                         {"id": ids0["y.jpg"], "file_name": str(files[2]), "drawing": "y.jpg"}],
                [_det(ids0["x.jpg"], 1.0), _det(ids0["y.jpg"], 3.0), _det(ids0["x.jpg"], 1.5)],
                {"status": "complete", "skipped": [], "images_without_meta": missing0, "counts": {"swimmer": 3},
                 "started": "2024-01-01T10:00:02", "score_threshold": {"value": 0.4, "source": "fallback"}},
                [("x.jpg", "A"), ("y.jpg", "B")])
    d1 = _shard(out, 1, [{"id": ids1["x.png"], "file_name": str(files[1]), "drawing": "x.jpg"}],
                [_det(ids1["x.png"], 2.0)],
                {"status": "complete_with_skips", "skipped": [{"file": str(src / "w.jpg"), "error": "bad"}],
                 "images_without_meta": missing1, "counts": {"swimmer": 1, "boat": 0},
                 "started": "2024-01-01T10:00:01", "score_threshold": {"value": 0.4, "source": "fallback"}},
                [("x.jpg", "C")])
    with OutputDir(out, lock=False) as o:
        summary = D.gather_detect_shards(o, files, [d0, d1], meta_given=meta)
    new = {"x.jpg": 11, "x.png": 12, "y.jpg": 10} if meta else {"x.jpg": 1, "x.png": 2, "y.jpg": 3}
    results = json.loads((out / "detections.json").read_text())
    assert results == [_det(new["x.jpg"], 1.0), _det(new["x.jpg"], 1.5), _det(new["x.png"], 2.0),
                       _det(new["y.jpg"], 3.0)]
    index = json.loads((out / "images.json").read_text())
    assert [(e["id"], e["drawing"]) for e in index] == [(new["x.jpg"], "x__jpg.jpg"), (new["x.png"], "x__png.jpg"),
                                                         (new["y.jpg"], "y.jpg")]
    assert [(out / n).read_text() for n in ("x__jpg.jpg", "x__png.jpg", "y.jpg")] == ["A", "C", "B"]
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "complete_with_skips" and record["done"] == 3 and record["inputs"] == 3
    assert record["counts"] == {"swimmer": 4, "boat": 0}
    assert record["score_threshold"] == {"value": 0.4, "source": "fallback"}
    assert record["started"] == "2024-01-01T10:00:01"
    assert record["images_without_meta"] == (["x.jpg", "x.png"] if meta else [])
    assert summary["done"] == 3 and summary["detections"] == 4 and len(summary["skipped"]) == 1


def test_gather_of_shards_without_images_writes_no_results(tmp_path):
    out = tmp_path / "out"
    empty = out / D.SHARDS_DIR / "rank-00001"
    empty.mkdir(parents=True)
    with OutputDir(out, lock=False) as o:
        summary = D.gather_detect_shards(o, [], [empty], meta_given=False)
    assert summary["done"] == 0 and not (out / "detections.json").exists()
    assert json.loads((out / "run.json").read_text())["status"] == "complete"


def test_gather_refuses_shards_naming_other_images(tmp_path):
    out = tmp_path / "out"
    d = _shard(out, 0, [{"id": 1, "file_name": "/elsewhere/z.jpg"}], [], {"status": "complete"})
    with OutputDir(out, lock=False) as o, pytest.raises(ValueError, match="not inputs of this run"):
        D.gather_detect_shards(o, [tmp_path / "a.jpg"], [d], meta_given=False)


# -------------------------------------------------------------------------------------------- FrameLoader
@pytest.fixture()
def frames(tmp_path):
    paths = []
    for i in range(3):
        img = torch.zeros(3, 8, 10)
        img[0, i, i] = 1.0
        paths.append(save_image(tmp_path / f"f{i}.png", img))
    bad = tmp_path / "f1b.png"
    bad.write_bytes(b"not a png")
    return [paths[0], paths[1], bad, paths[2]]


@pytest.mark.parametrize("workers", [0, 1])
def test_frame_loader_hands_out_frames_in_order_and_decoding_errors_in_their_turn(frames, workers):
    loader = FrameLoader(frames, workers=workers, device="cpu")
    assert loader.pin_memory is False and len(loader) == 4
    got = [loader.get(frames[0]), loader.get(frames[1])]
    with pytest.raises(ValueError, match="f1b.png"):
        loader.get(frames[2])
    got.append(loader.get(frames[3]))
    for path, image in zip([frames[0], frames[1], frames[3]], got):
        assert image.dtype == torch.uint8 and torch.equal(image, load_image(path, dtype=torch.uint8))
    with pytest.raises(RuntimeError, match="expected no more frames"):
        loader.get(frames[0])
    loader.close()


def test_frame_loader_iterates_pairs_and_refuses_out_of_order(frames):
    pairs = list(FrameLoader(frames, workers=0))
    assert [p for p, _ in pairs] == frames
    assert isinstance(pairs[2][1], ValueError) and pairs[3][1].shape == (3, 8, 10)
    loader = FrameLoader(frames)
    with pytest.raises(RuntimeError, match=r"expected the next file in order, .*f0.png.*, got .*f1.png"):
        loader.get(frames[1])
    for bad, message in (({"workers": -1}, r"workers: expected an integer >= 0, got -1"),
                         ({"prefetch": 0}, r"prefetch: expected an integer >= 1, got 0")):
        with pytest.raises(ValueError, match=message):
            FrameLoader(frames, **bad)


# ------------------------------------------------------------------------------------------------- --amp
def test_amp_dtypes_and_errors():
    assert amp_dtype("bf16") is torch.bfloat16 and amp_dtype("fp16") is torch.float16 and amp_dtype(None) is None
    with pytest.raises(ValueError, match=r"--amp: expected one of \['bf16', 'fp16'\], got 'fp8'"):
        amp_dtype("fp8")


def test_wrap_detect_runs_under_autocast_and_returns_float32():
    import argparse

    seen = []

    def detect(images, altitudes, metas):
        seen.append(torch.is_autocast_enabled("cpu"))
        y = torch.nn.functional.linear(images[0], torch.ones(2, 2))  # bf16 under CPU autocast
        return [{"boxes": y, "scores": y[:, 0], "labels": torch.tensor([1, 2])}]

    plain = argparse.Namespace(amp=None, device="cpu")
    assert wrap_detect(plain, detect) is detect
    amp = wrap_detect(argparse.Namespace(amp="bf16", device="cpu"), detect)
    out = amp([torch.ones(2, 2)], [None], [None])[0]
    assert seen == [True]
    assert out["boxes"].dtype == torch.float32 and out["scores"].dtype == torch.float32
    assert out["labels"].dtype == torch.int64 and out["boxes"].tolist() == [[2.0, 2.0], [2.0, 2.0]]
    with autocast("cpu", None):
        assert not torch.is_autocast_enabled("cpu")

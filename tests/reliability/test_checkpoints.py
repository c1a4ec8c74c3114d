"""Checkpoints are read with weights_only=True: a malicious pickle never runs, wrong kinds and non-checkpoints get
one line naming the file, the shipped weights load, and what save_checkpoint stores is plain."""
import os
import pickle

import numpy as np
import pytest
import torch

from maritime_sod.checkpoint_io import read_checkpoint, resave_plain, to_plain
from maritime_sod.models import build_detector, load_checkpoint, load_detector, save_checkpoint
from maritime_sod.models.checkpoint import default_weights_path
from maritime_sod.vae.train import DEFAULT_WEIGHTS, load_vae

SMALL = dict(widths=(8, 16, 16, 16), depths=(0, 0, 0, 0), strides=(4, 8, 16), fpn_channels=16)


class SystemCall:
    """Unpickling this runs `os.system(command)`."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class OpenForWriting:
    """Unpickling this runs `open(path, "w")`, creating the file."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.fixture
def evil_files(tmp_path):
    marker = tmp_path / "PWNED"
    files = {}
    payloads = {"system": SystemCall(f"touch {marker}"), "open": OpenForWriting(str(marker))}
    for name, payload in payloads.items():
        blob = {"format": "maritime_sod.detector", "version": 1, "model": {"preset": "fcos_tiny"}, "x": payload}
        torch.save(blob, tmp_path / f"{name}.pt")  # torch's zip format
        with open(tmp_path / f"{name}.pkl", "wb") as fh:  # a bare pickle
            pickle.dump({**blob, "format": "maritime_sod.vae"}, fh)
        files[name] = (tmp_path / f"{name}.pt", tmp_path / f"{name}.pkl")
    return marker, files


@pytest.mark.parametrize("payload", ["system", "open"])
@pytest.mark.parametrize("loader", [load_detector, load_vae])
def test_a_malicious_pickle_is_refused_and_never_runs(evil_files, payload, loader):
    marker, files = evil_files
    zipped, bare = files[payload]
    global_name = "posix.system" if payload == "system" and os.name == "posix" else None
    with pytest.raises(ValueError, match=r"refused, it holds Python objects .*nothing of it was run") as info:
        loader(zipped)
    assert "\n" not in str(info.value) and str(zipped) in str(info.value)
    if global_name:
        assert global_name in str(info.value)
    with pytest.raises(ValueError, match=rf"{bare.name}.*(cannot be read|refused)"):
        loader(bare)
    assert not marker.exists()


def test_wrong_kind_is_one_line_naming_both_kinds():
    with pytest.raises(ValueError) as info:
        load_detector(DEFAULT_WEIGHTS)
    msg = str(info.value)
    assert msg == (f"checkpoint {str(DEFAULT_WEIGHTS)!r}: expected a 'maritime_sod.detector' checkpoint (a detector, "
                   "written by maritime-sod train-detector), got a 'maritime_sod.vae' checkpoint (a VAE, written by "
                   "maritime-sod train-vae)")
    with pytest.raises(ValueError, match=r"expected a 'maritime_sod.vae' checkpoint \(a VAE.*got a "
                                         r"'maritime_sod.detector' checkpoint \(a detector"):
        load_vae(default_weights_path())


@pytest.mark.parametrize("content, match", [
    (b"", r"the file is empty \(0 bytes\)"),
    (b"\xff\xd8\xff\xe0 a jpeg", r"cannot be read, not a torch checkpoint \(Unsupported operand"),
    (b"hello, I am a text file\n", r"cannot be read(, not| as) a torch checkpoint"),
    ("zip_cut", r"cannot be read as a torch checkpoint"),
])
def test_non_checkpoints_get_one_line(tmp_path, content, match):
    bad = tmp_path / "bad.pt"
    if content == "zip_cut":  # a real checkpoint cut short
        content = DEFAULT_WEIGHTS.read_bytes()[:20000]
    bad.write_bytes(content)
    for loader in (load_detector, load_vae):
        with pytest.raises(ValueError, match=match) as info:
            loader(bad)
        assert "\n" not in str(info.value) and "bad.pt" in str(info.value)
    with pytest.raises(ValueError, match="expected a checkpoint file, got a folder"):
        load_detector(tmp_path)


def test_shipped_weights_hold_only_plain_values():
    for path in (default_weights_path(), DEFAULT_WEIGHTS):
        assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []
        blob = torch.load(path, map_location="cpu", weights_only=True)
        assert isinstance(blob["state_dict"], dict)
    assert type(torch.load(default_weights_path(), weights_only=True)["meta"]["torch"]) is str


def test_saved_training_state_is_plain_and_round_trips(tmp_path):
    np.random.seed(7)
    state = np.random.get_state()
    model = build_detector("fcos_tiny", **SMALL)
    path = save_checkpoint(tmp_path / "m.pt", model, meta={"torch": torch.__version__, "path": tmp_path},
                           rng={"numpy": state, "torch": torch.get_rng_state()}, epoch=np.int64(3))
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []
    _, ckpt = load_checkpoint(path)
    assert ckpt["epoch"] == 3 and type(ckpt["epoch"]) is int
    assert ckpt["meta"] == {"torch": str(torch.__version__), "path": str(tmp_path)}
    np.random.set_state(ckpt["rng"]["numpy"])  # a list of ints restores numpy's generator exactly
    a = np.random.rand(3)
    np.random.set_state(state)
    assert np.array_equal(a, np.random.rand(3))


def test_to_plain_and_resave_plain(tmp_path):
    from torch.torch_version import TorchVersion

    legacy = {"format": "maritime_sod.detector", "v": TorchVersion("2.1"), "a": np.arange(3, dtype=np.uint32),
              "f": np.float32(0.5), "t": (1, "x", None)}
    plain = to_plain(legacy)
    assert plain == {"format": "maritime_sod.detector", "v": "2.1", "a": [0, 1, 2], "f": 0.5, "t": (1, "x", None)}
    assert type(plain["v"]) is str
    old = tmp_path / "old.pt"
    torch.save(legacy, old)
    with pytest.raises(ValueError, match="TorchVersion"):
        read_checkpoint(old, "maritime_sod.detector")
    resave_plain(old, tmp_path / "new.pt")
    assert read_checkpoint(tmp_path / "new.pt", "maritime_sod.detector")["a"] == [0, 1, 2]

"""Shared fixtures of the detector tests: one torch thread (the toy COCO set `toy_coco` is in tests/conftest.py)."""
import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny models run fastest on one thread (and a shared CPU does not make OpenMP spin); restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

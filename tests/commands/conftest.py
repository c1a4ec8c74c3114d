"""Command-line tests: one torch thread per test (tiny models gain nothing from more on a shared CPU), restored."""
import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

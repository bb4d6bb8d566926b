"""Runs the control tests single-threaded: their matrices are tiny, and on a shared 2-core machine
torch's intra-op threads make small LAPACK calls up to ~100x slower. The setting is restored after each test."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

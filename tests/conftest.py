"""Fixtures shared across the test folders."""

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """Run a test single-threaded and restore the thread count after it: the LQR's matrices are tiny, and on a
    shared 2-core machine torch's intra-op threads make small LAPACK calls up to ~100x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

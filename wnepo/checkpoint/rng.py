"""The process-wide random generators (torch's CPU and CUDA, NumPy's legacy global, Python's) as plain data.

Example:
    >>> import random, torch
    >>> state = capture_rng()
    >>> a = (torch.rand(1).item(), random.random())
    >>> restore_rng(state)
    >>> a == (torch.rand(1).item(), random.random())
    True
"""

from __future__ import annotations

import random

import numpy as np
import torch

from wnepo.plain import random_state_from_plain, random_state_to_plain


def capture_rng() -> dict:
    """``{"torch": uint8 tensor, "numpy": {...}, "python": tuple, "cuda": [uint8 tensor per device]}``."""
    return {"torch": torch.get_rng_state(),
            "numpy": random_state_to_plain(np.random.get_state()),
            "python": random.getstate(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []}


def restore_rng(state: dict) -> None:
    """Inverse of :func:`capture_rng`."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(random_state_from_plain(state["numpy"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


__all__ = ["capture_rng", "restore_rng"]

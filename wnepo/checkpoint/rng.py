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


def random_state_to_plain(state: tuple) -> dict:
    """A NumPy ``RandomState.get_state()`` tuple as ``{"name", "keys": int64 (624,), "pos", "has_gauss",
    "cached_gaussian"}`` (tensors and plain numbers)."""
    name, keys, pos, has_gauss, cached = state
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}


def random_state_from_plain(plain: dict) -> tuple:
    """Inverse of :func:`random_state_to_plain`: the tuple ``RandomState.set_state`` takes."""
    return (plain.get("name", "MT19937"), plain["keys"].numpy().astype(np.uint32), int(plain["pos"]),
            int(plain["has_gauss"]), float(plain["cached_gaussian"]))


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


__all__ = ["capture_rng", "random_state_from_plain", "random_state_to_plain", "restore_rng"]

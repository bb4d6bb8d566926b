"""Shared test material: synthetic trajectories, a brute-force admission oracle, state comparison."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from hypothesis import strategies as st
from tensordict import TensorDict, TensorDictBase

OBS_DIM = 3
TAG_STRIDE = 1000  # tag = trajectory number * TAG_STRIDE + step: identifies every step


def value_score(trajectory: TensorDictBase) -> float:
    """Score = the per-trajectory constant stored in ``"value"`` (lets the tests force ties)."""
    return float(trajectory["value"][0])


def episode(
    number: int,
    length: int,
    value: float,
    *,
    traj_id: int | None = None,
    source: int | None = None,
    reward: torch.Tensor | None = None,
    truncated_end: bool = False,
) -> TensorDict:
    """One whole trajectory ``[length]`` whose last step is done (terminated, or truncated)."""
    steps = torch.arange(length)
    end = torch.zeros(length, 1, dtype=torch.bool)
    end[-1] = True
    data = {
        "observation": torch.randn(length, OBS_DIM),
        "action": torch.randn(length, 1),
        "value": torch.full((length,), float(value), dtype=torch.float64),
        "tag": number * TAG_STRIDE + steps,
        ("next", "observation"): torch.randn(length, OBS_DIM),
        ("next", "reward"): torch.randn(length, 1) if reward is None else reward.reshape(length, 1).float(),
        ("next", "done"): end.clone(),
        ("next", "terminated"): torch.zeros_like(end) if truncated_end else end.clone(),
        ("next", "truncated"): end.clone() if truncated_end else torch.zeros_like(end),
    }
    if traj_id is not None:
        data[("collector", "traj_ids")] = torch.full((length,), traj_id)
    if source is not None:
        data[("traj", "source")] = torch.full((length,), source)
    return TensorDict(data, [length])


def draw_pieces(draw, total: int, make) -> list:
    """Hypothesis draw of ``(data, rows, count)`` pieces covering ``total`` rows, each a whole ``make(count,
    first_tag)`` TensorDict, a slice of a larger one, or its rows in reverse order (an index tensor)."""
    pieces, covered, tag = [], 0, 0
    while covered < total:
        count = draw(st.integers(1, total - covered))
        kind = draw(st.sampled_from(["whole", "slice", "index"]))
        if kind == "whole":
            pieces.append((make(count, tag), slice(None), count))
        else:
            data = make(count + 5, tag - 2)
            rows = slice(2, 2 + count) if kind == "slice" else torch.arange(2, 2 + count).flip(0)
            pieces.append((data, rows, count))
        tag += 100
        covered += count
    return pieces


@dataclass(frozen=True)
class Offer:
    number: int  # test-side trajectory number
    value: float
    length: int


def oracle_admission(offers: list[Offer], capacity: int, max_transitions: float = math.inf) -> dict[int, int]:
    """Brute-force replay of the admission rules; returns {trajectory number: buffer id} of the kept ones.

    Ranks are ``(value, id)`` (ties: the older, lower id, goes first). A newcomer evicts the lowest
    ranked while it does not fit, unless that one ranks above it, in which case it is rejected and
    nothing is evicted. Non-finite values are skipped without using an id.
    """
    stored: list[tuple[float, int, int, int]] = []  # (value, id, length, number)
    next_id = 0
    for offer in offers:
        if not math.isfinite(offer.value):
            continue
        rank = (offer.value, next_id)
        ascending = sorted(stored)
        victims = 0
        while len(stored) - victims >= capacity or (
            sum(s[2] for s in ascending[victims:]) + offer.length > max_transitions
        ):
            if victims == len(ascending) or ascending[victims][:2] > rank:
                victims = -1
                break
            victims += 1
        if victims >= 0:
            stored = ascending[victims:] + [(offer.value, next_id, offer.length, offer.number)]
        next_id += 1
    return {number: traj_id for _, traj_id, _, number in stored}


def top_k(offers: list[Offer], capacity: int) -> set[int]:
    """Closed form without a transition budget: the ``capacity`` best by (value, offer order)."""
    finite = [(offer.value, i, offer.number) for i, offer in enumerate(offers) if math.isfinite(offer.value)]
    return {number for _, _, number in sorted(finite)[-capacity:]}


def stored_by_number(rb) -> dict[int, TensorDictBase]:
    """The buffer's stored trajectories keyed by test-side number (from their step tags)."""
    result = {}
    for trajectory in rb.storage.trajectories():
        tags = trajectory["tag"]
        result[int(tags[0]) // TAG_STRIDE] = trajectory
    return result


def assert_same_state(first, second, path: str = "state") -> None:
    """Recursively compares nested state dicts (tensors bit for bit, NaN == NaN)."""
    if isinstance(first, TensorDictBase):
        first = first.to_dict()
    if isinstance(second, TensorDictBase):
        second = second.to_dict()
    if isinstance(first, dict):
        assert isinstance(second, dict), path
        assert set(first) == set(second), f"{path}: keys {set(first) ^ set(second)}"
        for key in first:
            assert_same_state(first[key], second[key], f"{path}.{key}")
    elif isinstance(first, (list, tuple)):
        assert len(first) == len(second), path
        for i, (a, b) in enumerate(zip(first, second, strict=True)):
            assert_same_state(a, b, f"{path}[{i}]")
    elif isinstance(first, torch.Tensor):
        assert isinstance(second, torch.Tensor), path
        assert first.dtype == second.dtype and first.shape == second.shape, path
        if first.dtype.is_floating_point:
            torch.testing.assert_close(first, second, rtol=0, atol=0, equal_nan=True, msg=path)
        else:
            assert torch.equal(first, second), path
    else:
        assert first == second, f"{path}: {first!r} != {second!r}"


def used_state(rb) -> dict:
    """The buffer's state without the free storage rows (whose contents are arbitrary)."""
    state = rb.state_dict()
    storage = rb.storage
    if storage.initialized:
        live = storage.layout.live_handles()
        rows = storage.layout.slots_of(live)
        state["_storage"]["_storage"] = storage._storage[rows].to_dict()
    return state

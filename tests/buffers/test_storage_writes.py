"""TrajectoryStorage.write_rows (slice copies per run, or one scatter) against plain indexing."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from wnepo.buffers import TrajectoryStorage

from .helpers import draw_pieces

NUM_SLOTS = 64


def rows_data(count: int, first_tag: int) -> TensorDict:
    tags = torch.arange(first_tag, first_tag + count)
    observation = tags.unsqueeze(-1).float().expand(count, 3).clone()
    return TensorDict({"tag": tags, "observation": observation, ("next", "flag"): tags % 2 == 0}, [count])


@st.composite
def writes(draw):
    """A write of M rows: storage runs covering M distinct slots, and pieces covering M source rows."""
    if draw(st.booleans()):  # a few runs of consecutive slots, in any order
        points = sorted(draw(st.lists(st.integers(0, NUM_SLOTS), min_size=2, max_size=6, unique=True)))
        intervals = [(a, b) for a, b in zip(points[::2], points[1::2], strict=False) if b > a]
        intervals = draw(st.permutations(intervals))
        slots = torch.cat([torch.arange(a, b) for a, b in intervals])
    else:  # scattered slots
        slots = torch.tensor(draw(st.permutations(range(NUM_SLOTS)))[: draw(st.integers(1, 30))])
    total = slots.numel()
    runs, start = [], 0
    breaks = ((slots.diff() != 1).nonzero().squeeze(-1) + 1).tolist()
    for stop in [*breaks, total]:
        runs.append((int(slots[start]), stop - start))
        start = stop
    pieces = draw_pieces(draw, total, rows_data)
    return slots, runs, pieces


@settings(max_examples=150, deadline=None)
@given(writes(), writes())
def test_write_rows_matches_indexed_assignment(first, second):
    storage = TrajectoryStorage(4, max_transitions=NUM_SLOTS)
    expected, written = None, torch.zeros(NUM_SLOTS, dtype=torch.bool)
    for slots, runs, pieces in (first, second):
        parts = [data[rows] for data, rows, _ in pieces]
        merged = torch.cat(parts) if len(parts) > 1 else parts[0].clone()
        extra = {("traj", "id"): torch.arange(slots.numel()) + 1000, "index": slots}
        storage.write_rows(slots, runs, pieces, extra)
        merged.set(("traj", "id"), extra[("traj", "id")])
        merged.set("index", slots)
        if expected is None:
            expected = torch.zeros_like(storage._storage)
        expected[slots] = merged
        written[slots] = True
        for key in ("tag", "observation", ("next", "flag"), ("traj", "id"), "index"):
            assert torch.equal(storage._storage[key][written], expected[key][written]), key

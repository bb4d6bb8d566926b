"""Packed rows (one tensor per dtype): layout, packed writes, and the NumPy cut against the torch one."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from wnepo.buffers import (
    TrajectoryMemmapStorage,
    TrajectoryStorage,
    segments,
    weighted_replay_buffer,
)
from wnepo.buffers.packing import PackedSteps, RowPacking, packed_rows
from wnepo.buffers.segments import Columns, cut_segments

from .helpers import TAG_STRIDE, assert_same_state, draw_pieces, episode, stored_by_number, used_state, value_score

NUM_SLOTS = 64
WIDE = 40  # floats: the float32 rows reach 128 bytes, so they are padded and copied as complex128


def steps_data(count: int, first_tag: int) -> TensorDict:
    tags = torch.arange(first_tag, first_tag + count)
    return TensorDict(
        {
            "tag": tags,
            "wide": tags.unsqueeze(-1).float() + torch.arange(WIDE) / 100,
            "matrix": tags.view(-1, 1, 1).double().expand(count, 2, 3).clone(),
            ("next", "flag"): (tags % 2 == 0).unsqueeze(-1),
            ("next", "reward"): tags.float().unsqueeze(-1),
        },
        [count],
    )


def test_packing_layout_and_round_trip():
    data = Columns.of(steps_data(7, 3))
    packing = RowPacking.of(data.entries)
    reordered = RowPacking.of(dict(reversed(list(data.entries.items()))))
    assert packing == reordered and hash(packing) == hash(reordered)
    assert packing.padding[torch.float32] == 3 and packing.widths[torch.float32] == WIDE + 4  # 176 bytes
    assert packing.wide == {  # rows copied as fewer, larger elements where their size allows
        torch.float32: torch.complex128, torch.int64: None, torch.float64: torch.complex128, torch.bool: None
    }
    rows = packing.pack(data.entries, 7)
    assert {dtype: tuple(value.shape) for dtype, value in rows.items()} == {
        torch.float32: (7, WIDE + 4), torch.int64: (7, 1), torch.float64: (7, 6), torch.bool: (7, 1)
    }
    for key, value in packing.unpack(rows).items():
        assert torch.equal(value, data.entries[key]), key
    steps = PackedSteps.pack(packing, data)
    tail = steps.copy(slice(4, None))
    assert tail.length == 3 and torch.equal(tail.get("tag"), torch.tensor([7, 8, 9]))
    assert torch.equal(tail.get(("next", "reward")), data.get(("next", "reward"))[4:])
    joined = steps.copy(slice(0, 4)).concat(tail)
    assert isinstance(joined, PackedSteps) and torch.equal(joined.get("matrix"), data.get("matrix"))
    assert packed_rows(data, packing).keys() == rows.keys()  # unpacked steps of the same layout are packed
    assert RowPacking.of({"x": torch.zeros(3), "y": [1, 2, 3]}) is None


@st.composite
def writes(draw):
    """A write of M rows: storage runs (few, or many short ones), and the pieces laid over them."""
    if draw(st.booleans()):
        points = sorted(draw(st.lists(st.integers(0, NUM_SLOTS), min_size=2, max_size=14, unique=True)))
        intervals = draw(st.permutations([(a, b) for a, b in zip(points[::2], points[1::2], strict=False) if b > a]))
    else:
        intervals = [(a, a + 1) for a in draw(st.permutations(range(NUM_SLOTS)))[: draw(st.integers(1, 30))]]
    runs = [(a, b - a) for a, b in intervals]
    pieces = draw_pieces(draw, sum(size for _, size in runs), steps_data)
    return torch.cat([torch.arange(a, b) for a, b in intervals]), runs, pieces


def _extra(slots: torch.Tensor) -> dict:
    return {
        ("traj", "score"): slots.float() / 2,
        ("traj", "id"): slots + 1000,
        "index": slots,
    }


@settings(max_examples=120, deadline=None)
@given(st.lists(writes(), min_size=1, max_size=3))
def test_packed_writes_match_entry_by_entry_writes(batches):
    packed, plain = TrajectoryStorage(4, max_transitions=NUM_SLOTS), TrajectoryStorage(4, max_transitions=NUM_SLOTS)
    first = steps_data(1, -5)
    for storage in (packed, plain):  # the first write creates the storage (entry by entry)
        storage.write_rows(torch.tensor([0]), [(0, 1)], [(first, slice(None), 1)], _extra(torch.tensor([0])))
    assert packed.packing is not None and packed.accepts_packed(RowPacking.of(Columns.of(first).entries))
    written = torch.zeros(NUM_SLOTS, dtype=torch.bool)
    written[0] = True
    for slots, runs, pieces in batches:
        plain.write_rows(slots, runs, pieces, _extra(slots))
        columns = [(Columns.of(data), rows, count) for data, rows, count in pieces]
        packed.write_packed(slots, runs, [(packed_rows(c, packed.packing), r, n) for c, r, n in columns], _extra(slots))
        written[slots] = True
    for key, value in plain._storage.items(include_nested=True, leaves_only=True):
        assert torch.equal(packed._storage[key][written], value[written]), key


def test_storage_entries_are_views_of_the_packed_rows(tmp_path):
    def build():
        return weighted_replay_buffer(3, score=value_score, max_trajectory_length=10)

    def is_packed(storage) -> bool:
        pointers = {value.untyped_storage().data_ptr() for value in storage.packed_rows.values()}
        unpacked = ("index", ("traj", "id"), ("traj", "score"))
        packed = [key for key in storage._storage.keys(True, True) if key not in unpacked]
        return all(storage._storage[key].untyped_storage().data_ptr() in pointers for key in packed)

    rb = build()
    rb.extend(torch.cat([episode(0, 4, 1.0), episode(1, 3, 2.0)]))
    rb.extend(torch.cat([episode(2, 5, 3.0), episode(3, 6, 4.0)[:2]]))  # a pending tail, held packed
    assert is_packed(rb.storage) and isinstance(rb.writer.pending.get(-1), PackedSteps)
    restored = build()
    restored.load_state_dict(rb.state_dict())
    assert is_packed(restored.storage)
    rb.dumps(tmp_path / "saved")
    loaded = build()
    loaded.loads(tmp_path / "saved")
    assert is_packed(loaded.storage)
    for other in (restored, loaded):
        assert_same_state(used_state(other), used_state(rb))
    for buffer in (rb, restored, loaded):
        buffer.extend(episode(3, 6, 4.0)[2:])
        assert set(stored_by_number(buffer)) == {1, 2, 3}
        assert torch.equal(stored_by_number(buffer)[3]["tag"], 3 * TAG_STRIDE + torch.arange(6))
    assert TrajectoryMemmapStorage(2, scratch_dir=tmp_path / "mm").packing is None


def test_wide_rows_in_a_fragmented_storage_are_stored_intact():
    generator = torch.Generator().manual_seed(0)
    rb = weighted_replay_buffer(20, score=value_score, max_transitions=48)
    batches, number = [], 0
    for _ in range(30):
        parts = []
        for _ in range(int(torch.randint(1, 5, (1,), generator=generator))):
            length = int(torch.randint(1, 7, (1,), generator=generator))
            part = episode(number, length, float(torch.rand((), generator=generator)))
            part["wide"] = torch.randn(length, WIDE, generator=generator)
            parts.append(part)
            number += 1
        batches.append(torch.cat(parts))
    data = torch.cat(batches)
    for start in range(0, data.shape[0], 20):  # cut across trajectories: pending tails, prefixes
        rb.extend(data[start : start + 20])
        rb.storage.layout.check_invariants()
        for number, trajectory in stored_by_number(rb).items():
            rows = data["tag"] // TAG_STRIDE == number
            for key in ("wide", "observation", ("next", "reward"), ("next", "done"), "value"):
                assert torch.equal(trajectory[key], data[key][rows]), key


@st.composite
def flat_batches(draw):
    n = draw(st.integers(1, 40))
    ids = torch.tensor(draw(st.lists(st.integers(0, 5), min_size=n, max_size=n)))
    if draw(st.booleans()):
        ids = ids.sort().values
    done = torch.tensor(draw(st.lists(st.booleans(), min_size=n, max_size=n))).unsqueeze(-1)
    data = {("next", "done"): done, ("next", "truncated"): torch.zeros_like(done)}
    if draw(st.booleans()):
        data[("collector", "traj_ids")] = ids
    return TensorDict(data, [n])


@settings(max_examples=150, deadline=None)
@given(flat_batches())
def test_cut_segments_numpy_and_torch_agree(batch):
    keys = (("next", "done"), ("next", "truncated"))
    with_numpy = cut_segments(batch, keys, ("collector", "traj_ids"))
    segments.USE_NUMPY = False
    try:
        with_torch = cut_segments(Columns.of(batch), keys, ("collector", "traj_ids"))
    finally:
        segments.USE_NUMPY = True
    for field in ("starts", "lengths", "keys", "complete", "first_of_key", "first_rows", "last_rows"):
        assert getattr(with_numpy, field) == getattr(with_torch, field), field
    assert (with_numpy.order is None) == (with_torch.order is None)
    if with_numpy.order is not None:
        assert torch.equal(with_numpy.order, with_torch.order)

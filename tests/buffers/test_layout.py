"""The slot allocator and position index of TrajectoryLayout, against a simple model."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from wnepo.buffers import TrajectoryLayout


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 6), st.integers(1, 30), st.lists(st.tuples(st.booleans(), st.integers(1, 30)), max_size=60))
def test_random_inserts_and_removals_keep_slots_whole_and_disjoint(capacity, num_slots, operations):
    layout = TrajectoryLayout(capacity, num_slots)
    model: dict[int, torch.Tensor] = {}  # handle -> slots given at insertion
    for insert, size in operations:
        if insert:
            if not layout.fits(size):
                assert len(model) == capacity or num_slots - sum(len(s) for s in model.values()) < size
                continue
            handle = layout.insert(size, float(size), len(model))
            assert layout.place() == [handle]
            assert handle not in model
            model[handle] = layout.slots(handle)
            assert model[handle].shape == (size,)
        elif model:
            handle = sorted(model)[size % len(model)]
            layout.remove(handle)
            del model[handle]
        layout.check_invariants()
        for handle, slots in model.items():
            assert torch.equal(layout.slots(handle), slots), "a stored trajectory moved"
        assert layout.num_transitions == sum(len(s) for s in model.values())
        ranks = torch.arange(layout.num_transitions)
        every = layout.transition_slots(ranks)
        expected = torch.cat([model[h] for h in sorted(model)]) if model else torch.zeros(0, dtype=torch.long)
        assert torch.equal(every, expected)


def test_positions_are_packed_when_full_and_slots_survive():
    layout = TrajectoryLayout(2, 10)
    first = layout.insert(4, 0.0, 0)
    layout.place()
    kept = layout.slots(first)
    for i in range(20):  # every insert appends 6 positions; the 20-entry table must be packed often
        second = layout.insert(6, 1.0, i + 1)
        layout.place()
        layout.check_invariants()
        assert torch.equal(layout.slots(first), kept)
        layout.remove(second)
    assert layout._positions_end <= 20


def test_state_round_trip_and_size_check():
    layout = TrajectoryLayout(3, 12)
    for i, size in enumerate((5, 3, 4)):
        layout.insert(size, float(i), i)
    layout.place()
    layout.remove(1)
    copy = TrajectoryLayout(3, 12)
    copy.load_state_dict(layout.state_dict())
    copy.check_invariants()
    for handle in layout.live_handles().tolist():
        assert torch.equal(copy.slots(handle), layout.slots(handle))
    assert copy.insert(3, 9.0, 9) == layout.insert(3, 9.0, 9)
    copy.place()
    layout.place()
    assert torch.equal(copy.slots(copy.live_handles()[-1]), layout.slots(layout.live_handles()[-1]))
    with pytest.raises(ValueError, match="same sizes"):
        TrajectoryLayout(4, 12).load_state_dict(layout.state_dict())


def test_no_room_raises():
    layout = TrajectoryLayout(1, 5)
    layout.insert(5, 0.0, 0)
    layout.place()
    with pytest.raises(RuntimeError):
        layout.insert(1, 0.0, 1)


def test_booked_together_are_placed_in_one_run_and_evicted_bookings_cost_nothing():
    layout = TrajectoryLayout(4, 20)
    first = layout.insert(5, 0.0, 0)
    second = layout.insert(3, 1.0, 1)
    layout.remove(first)  # evicted before being placed
    third = layout.insert(6, 2.0, 2)
    assert layout.place() == [second, third]
    assert layout.runs_of([second, third]) == [(0, 9)]
    layout.check_invariants()
    with pytest.raises(RuntimeError, match="placed"):
        layout.insert(1, 0.0, 3)
        layout.state_dict()

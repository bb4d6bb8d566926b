"""The FIFO baseline buffer: last-N transitions, trajectory entries, slices, state."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wnepo.buffers import fifo_replay_buffer

from .helpers import TAG_STRIDE, assert_same_state, episode, value_score

SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def fifo_scenarios(draw):
    capacity = draw(st.integers(1, 30))
    with_ids = draw(st.booleans())
    specs = draw(st.lists(st.tuples(st.integers(1, 8), st.integers(0, 4)), min_size=1, max_size=10))
    stream = torch.cat([
        episode(i, length, value, traj_id=i if with_ids else None) for i, (length, value) in enumerate(specs)
    ])
    cuts = []
    if stream.shape[0] > 1:
        cuts = sorted(draw(st.lists(st.integers(1, stream.shape[0] - 1), max_size=6, unique=True)))
    bounds = [0, *cuts, stream.shape[0]]
    batches = [stream[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    unfinished_tail = draw(st.integers(0, specs[-1][0] - 1))  # drop the end of the last trajectory
    if unfinished_tail:
        batches[-1] = batches[-1][: max(batches[-1].shape[0] - unfinished_tail, 1)]
    return capacity, specs, batches


@SETTINGS
@given(fifo_scenarios())
def test_keeps_the_last_transitions_with_their_trajectory_entries(scenario):
    capacity, specs, batches = scenario
    rb = fifo_replay_buffer(capacity, score=value_score)
    fed = []
    for batch in batches:
        rb.extend(batch)
        fed += batch["tag"].tolist()
        stored = rb.storage[:]
        assert len(rb) == min(len(fed), capacity)
        assert sorted(stored["tag"].tolist()) == sorted(fed[-capacity:])
        numbers = stored["tag"] // TAG_STRIDE
        finished = {tag // TAG_STRIDE for tag in fed if tag % TAG_STRIDE == specs[tag // TAG_STRIDE][0] - 1}
        for number, traj_id, score in zip(numbers.tolist(), stored["traj", "id"].tolist(),
                                          stored["traj", "score"].tolist(), strict=True):
            assert traj_id == number  # numbered in order of appearance
            if number in finished:
                assert score == specs[number][1]
            else:
                assert math.isnan(score)


@SETTINGS
@given(fifo_scenarios(), st.integers(1, 5), st.integers(0, 2**31 - 1))
def test_slices_stay_inside_one_trajectory(scenario, slice_len, seed):
    capacity, _, batches = scenario
    rb = fifo_replay_buffer(capacity, sampler="slice", slice_len=slice_len)
    for batch in batches:
        rb.extend(batch)
    torch.manual_seed(seed)
    num_slices = 20
    sample = rb.sample(num_slices * slice_len).reshape(num_slices, slice_len)
    numbers = sample["tag"] // TAG_STRIDE
    steps = sample["tag"] % TAG_STRIDE
    mask = sample["collector", "mask"]
    assert (numbers == numbers[:, :1]).all()
    assert (steps.diff(dim=1)[mask[:, 1:]] == 1).all()
    assert mask[:, 0].all()
    assert sample["next", "truncated"].reshape(num_slices, slice_len)[mask].sum() >= num_slices


@SETTINGS
@given(scenario=fifo_scenarios(), through_files=st.booleans())
def test_state_round_trip(scenario, through_files, tmp_path_factory):
    capacity, _, batches = scenario
    original = fifo_replay_buffer(capacity, score=value_score)
    for batch in batches[:-1]:
        original.extend(batch)
    restored = fifo_replay_buffer(capacity, score=value_score)
    if len(original):
        if through_files:
            path = tmp_path_factory.mktemp("fifo")
            original.dumps(path)
            restored.loads(path)
        else:
            restored.load_state_dict(original.state_dict())
        assert_same_state(restored.storage[:].to_dict(), original.storage[:].to_dict())
    else:
        restored = original
    original.extend(batches[-1].clone())
    restored.extend(batches[-1].clone())
    assert_same_state(restored.storage[:].to_dict(), original.storage[:].to_dict())
    assert_same_state(restored.writer.state_dict(), original.writer.state_dict())


def test_transition_sampling_and_entries():
    rb = fifo_replay_buffer(100, batch_size=16)
    rb.extend(torch.cat([episode(0, 5, 1.0, source=0), episode(1, 4, 2.0, source=1)]))
    sample = rb.sample()
    assert sample.shape == (16,)
    for key in (("traj", "id"), ("traj", "score"), ("traj", "source"), "index"):
        assert key in sample.keys(True)
    assert torch.equal(sample["traj", "source"], sample["tag"] // TAG_STRIDE)


@pytest.mark.parametrize("kwargs, match", [
    ({"capacity_transitions": 0}, "capacity_transitions"),
    ({"capacity_transitions": 1.5}, "capacity_transitions"),
    ({"capacity_transitions": 10, "sampler": "score"}, "sampler"),
    ({"capacity_transitions": 10, "sampler": "slice"}, "slice_len"),
    ({"capacity_transitions": 10, "score": value_score, "gamma": 0.5}, "either score"),
    ({"capacity_transitions": 10, "alpha": (1, 2)}, "alpha"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fifo_replay_buffer(**kwargs)


def test_missing_reward_is_named():
    with pytest.raises(ValueError, match="reward"):
        fifo_replay_buffer(10).extend(episode(0, 3, 1.0).exclude(("next", "reward")))

"""Property tests of the weighted buffer against a brute-force oracle (hypothesis)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from wnepo.buffers import weighted_replay_buffer

from .helpers import (
    TAG_STRIDE,
    Offer,
    assert_same_state,
    episode,
    oracle_admission,
    stored_by_number,
    top_k,
    used_state,
)

MAX_LENGTH = 8
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@dataclass
class Scenario:
    capacity: int
    budget: int | None
    batches: list[TensorDict]
    values: dict[int, float]  # trajectory number -> value
    lengths: dict[int, int]

    def build(self, **kwargs):
        return weighted_replay_buffer(
            self.capacity,
            score=lambda trajectory: float(trajectory["value"][0]),
            max_transitions=self.budget,
            max_trajectory_length=None if self.budget else MAX_LENGTH,
            **kwargs,
        )

    def offers_of(self, batch: TensorDict) -> list[Offer]:
        """Trajectories finished in ``batch``, in the order of their last step (the documented rule)."""
        ends = batch["next", "done"].reshape(-1).nonzero().squeeze(-1)
        numbers = (batch["tag"][ends] // TAG_STRIDE).tolist()
        return [Offer(n, self.values[n], self.lengths[n]) for n in numbers]


@st.composite
def scenarios(
    draw, max_trajectories_per_env: int = 8, min_trajectories_per_env: int = 0, fragmenting: bool = False
) -> Scenario:
    if fragmenting:  # many short stored trajectories under a binding transition budget
        capacity, budget = draw(st.integers(6, 20)), draw(st.integers(MAX_LENGTH, 30))
    else:
        capacity = draw(st.integers(1, 5))
        budget = draw(st.one_of(st.none(), st.integers(MAX_LENGTH, 40)))
    num_envs = draw(st.integers(1, 3))
    with_ids = num_envs > 1 or draw(st.booleans())
    time_major = draw(st.booleans())
    values, lengths, streams = {}, {}, []
    number = 0
    for _ in range(num_envs):
        pieces = []
        for length, value in draw(
            st.lists(
                st.tuples(st.integers(1, MAX_LENGTH), st.integers(0, 4)),
                min_size=min_trajectories_per_env,
                max_size=max_trajectories_per_env,
            )
        ):
            pieces.append(episode(number, length, value, traj_id=number if with_ids else None))
            values[number], lengths[number] = float(value), length
            number += 1
        streams.append(torch.cat(pieces) if pieces else None)
    cursors = [0] * num_envs
    batches = []
    chunk_plan = draw(
        st.lists(
            st.lists(st.integers(0, 12), min_size=num_envs, max_size=num_envs),
            min_size=min_trajectories_per_env,
            max_size=max_trajectories_per_env,
        )
    )
    chunk_plan.append([10**6] * num_envs)  # the last call feeds whatever is left
    for chunks in chunk_plan:
        parts = []
        for env, size in enumerate(chunks):
            stream = streams[env]
            if stream is None:
                continue
            part = stream[cursors[env] : cursors[env] + size]
            cursors[env] += part.shape[0]
            if part.shape[0]:
                parts.append(part)
        if not parts:
            continue
        if time_major and len(parts) > 1:
            order = sorted(
                ((step, env) for env, part in enumerate(parts) for step in range(part.shape[0])),
            )
            batch = torch.stack([parts[env][step] for step, env in order])
        else:
            batch = torch.cat(parts)
        batches.append(batch)
    return Scenario(capacity, budget, batches, values, lengths)


def check_extend_result(rb, batch: TensorDict, index: torch.Tensor) -> None:
    stored_rows = index >= 0
    if stored_rows.any():
        assert torch.equal(rb.storage._storage["tag"][index[stored_rows]], batch["tag"][stored_rows])
    stored = stored_by_number(rb)
    ends = batch["next", "done"].reshape(-1)
    numbers = batch["tag"] // TAG_STRIDE
    for row in ends.nonzero().squeeze(-1).tolist():
        number = int(numbers[row])
        rows_of_trajectory = numbers == number
        assert bool(stored_rows[rows_of_trajectory].all()) == (number in stored)


@SETTINGS
@given(scenarios())
def test_stored_set_is_oracle_top_k(scenario: Scenario):
    check_against_oracle(scenario)


@settings(SETTINGS, max_examples=40)
@given(scenarios(max_trajectories_per_env=40, min_trajectories_per_env=20, fragmenting=True))
def test_long_streams_fragmenting_the_storage(scenario: Scenario):
    check_against_oracle(scenario)


def check_against_oracle(scenario: Scenario) -> None:
    rb = scenario.build()
    offers = []
    for batch in scenario.batches:
        index = rb.extend(batch)
        offers += scenario.offers_of(batch)
        expected = oracle_admission(offers, scenario.capacity, scenario.budget or math.inf)
        stored = stored_by_number(rb)
        assert set(stored) == set(expected)
        if scenario.budget is None:
            assert set(stored) == top_k(offers, scenario.capacity)
        for number, trajectory in stored.items():
            # Whole, in order, unchanged, and labelled with the buffer id and score.
            assert torch.equal(trajectory["tag"], number * TAG_STRIDE + torch.arange(scenario.lengths[number]))
            assert (trajectory["traj", "id"] == expected[number]).all()
            assert (trajectory["traj", "score"] == scenario.values[number]).all()
        assert len(rb) == sum(scenario.lengths[n] for n in stored)
        assert len(stored) <= scenario.capacity
        if scenario.budget is not None:
            assert len(rb) <= scenario.budget
        rb.storage.layout.check_invariants()
        check_extend_result(rb, batch, index)
    assert rb.writer.pending_transitions == 0


@SETTINGS
@given(scenario=scenarios(), cut=st.integers(0, 8), through_files=st.booleans())
def test_state_round_trip_mid_stream(scenario: Scenario, cut: int, through_files: bool, tmp_path_factory):
    cut = min(cut, len(scenario.batches))
    original = scenario.build()
    for batch in scenario.batches[:cut]:
        original.extend(batch)
    restored = scenario.build()
    if through_files:
        path = tmp_path_factory.mktemp("rb")
        original.dumps(path)
        restored.loads(path)
    else:
        restored.load_state_dict(original.state_dict())
    assert_same_state(used_state(original), used_state(restored))
    for batch in scenario.batches[cut:]:
        assert torch.equal(original.extend(batch.clone()), restored.extend(batch.clone()))
    assert_same_state(used_state(original), used_state(restored))
    assert set(stored_by_number(original)) == set(stored_by_number(restored))


def _filled(scenario: Scenario, **kwargs):
    rb = scenario.build(**kwargs)
    for batch in scenario.batches:
        rb.extend(batch)
    return rb


@SETTINGS
@given(scenarios(), st.integers(0, 2**31 - 1))
def test_transition_sampling_covers_exactly_the_stored_steps(scenario: Scenario, seed: int):
    rb = _filled(scenario)
    if not len(rb):
        return
    stored_tags = {int(t) for trajectory in rb.storage.trajectories() for t in trajectory["tag"]}
    torch.manual_seed(seed)
    sample = rb.sample(40 * len(rb))
    assert set(sample["tag"].tolist()) == stored_tags
    assert torch.equal(sample["tag"], rb.storage._storage["tag"][sample["index"]])


@SETTINGS
@given(scenarios(), st.integers(1, 6), st.sampled_from(["slice", "score"]), st.integers(0, 2**31 - 1))
def test_slices_stay_inside_one_trajectory_and_cover_it(scenario: Scenario, slice_len: int, kind: str, seed: int):
    rb = _filled(scenario, sampler=kind, slice_len=slice_len, temperature=50.0)
    stored = stored_by_number(rb)
    if not stored:
        return
    torch.manual_seed(seed)
    num_slices = 60 * len(rb)
    sample = rb.sample(num_slices * slice_len).reshape(num_slices, slice_len)
    mask = sample["collector", "mask"]
    truncated = sample["next", "truncated"].squeeze(-1)
    done = sample["next", "done"].squeeze(-1)
    numbers = sample["tag"] // TAG_STRIDE
    steps = sample["tag"] % TAG_STRIDE
    assert (numbers == numbers[:, :1]).all(), "a slice crosses a trajectory boundary"
    lengths = torch.tensor([scenario.lengths[int(n)] for n in numbers[:, 0]])
    real = torch.minimum(lengths, torch.tensor(slice_len))
    assert torch.equal(mask.sum(1), real)
    assert torch.equal(mask, torch.arange(slice_len) < real.unsqueeze(1))
    step_gaps = steps.diff(dim=1)
    assert (step_gaps[mask[:, 1:]] == 1).all(), "real steps of a slice are not consecutive"
    assert (step_gaps[~mask[:, 1:]] == 0).all(), "padding does not repeat the last real step"
    last_real = torch.zeros_like(mask)
    last_real[torch.arange(num_slices), real - 1] = True
    assert torch.equal(truncated, last_real | ~mask)
    assert done[truncated].all()
    covered = set(sample["tag"][mask].tolist())
    assert covered == {int(t) for trajectory in stored.values() for t in trajectory["tag"]}

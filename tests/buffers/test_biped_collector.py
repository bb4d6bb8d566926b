"""The weighted buffer fed by a real TorchRL Collector on the biped (random policy)."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector

from wnepo.buffers import TrajectoryScore, weighted_replay_buffer

envs = pytest.importorskip("wnepo.envs")


def split_by_trajectory(data):
    """All finished trajectories of a concatenated collector output, in the order in which they end."""
    ids = data["collector", "traj_ids"]
    finished = []
    for traj_id in torch.unique(ids).tolist():
        steps = data[ids == traj_id]
        if steps["next", "done"][-1].item():
            finished.append((int((ids == traj_id).nonzero()[-1]), steps))
    return [steps for _, steps in sorted(finished, key=lambda item: item[0])]


def test_collector_batches_store_the_top_whole_trajectories():
    capacity = 5
    score = TrajectoryScore()
    rb = weighted_replay_buffer(capacity, max_trajectory_length=400, batch_size=64)
    collector = Collector(
        lambda: envs.make_env("biped", seed=0), None, frames_per_batch=150, total_frames=900
    )
    batches = []
    for batch in collector:
        rb.extend(batch.reshape(-1))
        batches.append(batch.reshape(-1).exclude("index"))
    collector.shutdown()

    trajectories = split_by_trajectory(torch.cat(batches))
    assert len(trajectories) > capacity, "the random biped should fall several times in 900 steps"
    scores = [score(trajectory) for trajectory in trajectories]
    best = sorted(range(len(trajectories)), key=lambda i: (scores[i], i))[-capacity:]

    stored = rb.storage.trajectories()
    assert len(stored) == capacity
    stored_by_collector_id = {int(t["collector", "traj_ids"][0]): t for t in stored}
    expected_by_collector_id = {int(trajectories[i]["collector", "traj_ids"][0]): i for i in best}
    assert set(stored_by_collector_id) == set(expected_by_collector_id)
    for collector_id, i in expected_by_collector_id.items():
        kept, original = stored_by_collector_id[collector_id], trajectories[i]
        assert kept.shape == original.shape  # whole
        steps = kept["step_count"].reshape(-1)
        assert torch.equal(steps, steps[0] + torch.arange(steps.numel()))
        assert kept["next", "done"].reshape(-1).nonzero().reshape(-1).tolist() == [kept.shape[0] - 1]
        for key in ("observation", "action", ("next", "reward"), ("next", "observation")):
            assert torch.equal(kept[key], original[key])
        assert kept["traj", "score"][0].item() == pytest.approx(scores[i], rel=1e-6)
    sample = rb.sample()
    assert sample["observation"].shape == (64, 29)
    assert set(sample["collector", "traj_ids"].tolist()) <= set(stored_by_collector_id)

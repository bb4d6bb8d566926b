"""The traditional first-in-first-out buffer of Figure 2 (left), with the same trajectory entries."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import SliceSampler
from torchrl.data.replay_buffers.writers import TensorDictRoundRobinWriter

from .keys import (
    COLLECTOR_TRAJ_KEY,
    DONE_KEY,
    INDEX_KEY,
    MASK_KEY,
    REWARD_KEY,
    TRAJ_ID_KEY,
    TRAJ_SCORE_KEY,
    TRUNCATED_KEY,
)
from .score import score_trajectories
from .segments import FinishedTrajectories, cut_segments, require_flat_batch, update_pending
from .writer import ScoreFn, track_trajectories


class FifoTrajectoryWriter(TensorDictRoundRobinWriter):
    """Round-robin (FIFO) writer that also labels every step with its trajectory.

    Each step is stored as soon as it arrives and the oldest step is overwritten when the storage is
    full, exactly as TorchRL's ``TensorDictRoundRobinWriter`` does. In addition each step gets
    ``("traj", "id")`` (numbered when the trajectory starts; trajectories are cut as in
    :class:`~wnepo.buffers.TrajectoryScoreWriter`) and ``("traj", "score")``, NaN until the
    trajectory ends; then its score is written into those of its steps that are still stored. To
    score it, the writer keeps a copy of each unfinished trajectory. Non-finite rewards are stored as
    they are (the score is then NaN).

    Args:
        score: trajectory score, as in :class:`~wnepo.buffers.TrajectoryScoreWriter`.

    Keyword Args:
        reward_key, done_key, truncated_key, traj_key: as in :class:`~wnepo.buffers.TrajectoryScoreWriter`.
    """

    def __init__(
        self,
        score: ScoreFn | None = None,
        *,
        reward_key: NestedKey = REWARD_KEY,
        done_key: NestedKey = DONE_KEY,
        truncated_key: NestedKey | None = TRUNCATED_KEY,
        traj_key: NestedKey | None = COLLECTOR_TRAJ_KEY,
    ) -> None:
        super().__init__()
        track_trajectories(self, score, reward_key, done_key, truncated_key, traj_key)

    def add(self, data: TensorDictBase) -> int:
        return int(self.extend(data.unsqueeze(0))[0])

    def extend(self, data: TensorDictBase) -> torch.Tensor:
        require_flat_batch(data, self.reward_key, self.done_key)
        data = data.clone(False)
        if INDEX_KEY in data.keys():
            del data[INDEX_KEY]
        segments = cut_segments(data, self.end_keys, self.traj_key)
        segment_ids = torch.empty(len(segments), dtype=torch.long)
        for k in sorted(range(len(segments)), key=segments.first_rows.__getitem__):
            prefix = self.pending.get(segments.keys[k]) if segments.first_of_key[k] else None
            if prefix is None:
                segment_ids[k] = self._next_trajectory_id
                self._next_trajectory_id += 1
            else:
                segment_ids[k] = prefix.get(TRAJ_ID_KEY)[0]
        grouped = torch.repeat_interleave(segment_ids, torch.tensor(segments.lengths))
        if segments.order is None:
            traj_ids = grouped
        else:
            traj_ids = torch.empty(data.shape[0], dtype=torch.long)
            traj_ids[segments.order] = grouped
        data.set(TRAJ_ID_KEY, traj_ids)
        data.set(TRAJ_SCORE_KEY, torch.full((data.shape[0],), float("nan")))
        index = super().extend(data)  # also writes "index" (the storage row) into data
        finished = [k for k in range(len(segments)) if segments.complete[k]]
        if finished:
            self._write_scores(FinishedTrajectories(data, segments, finished, self.pending))
        update_pending(data, segments, self.pending)
        return index

    def _write_scores(self, finished: FinishedTrajectories) -> None:
        scores = score_trajectories(self.score, finished).float()
        rows = finished.entry(INDEX_KEY)
        ids = finished.entry(TRAJ_ID_KEY)
        stored = self._storage._storage
        still_there = stored.get(TRAJ_ID_KEY)[rows] == ids
        step_scores = torch.repeat_interleave(scores, finished.lengths)
        stored.get(TRAJ_SCORE_KEY)[rows[still_there]] = step_scores[still_there]
        self._storage._bump_mutation_revision()

    @property
    def pending_transitions(self) -> int:
        """Steps copied for trajectories that have not ended yet."""
        return self.pending.num_transitions

    def _empty(self, empty_write_count: bool = True) -> None:
        super()._empty(empty_write_count=empty_write_count)
        self.pending.clear()
        self._next_trajectory_id = 0

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["next_trajectory_id"] = self._next_trajectory_id
        state["pending"] = self.pending.state_dict()
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        self._next_trajectory_id = int(state_dict["next_trajectory_id"])
        self.pending.load_state_dict(state_dict["pending"])

    def dumps(self, path) -> None:
        super().dumps(path)
        path = Path(path)
        (path / "trajectories.json").write_text(json.dumps({"next_trajectory_id": self._next_trajectory_id}))
        self.pending.dumps(path / "pending")

    def loads(self, path) -> None:
        super().loads(path)
        path = Path(path)
        self._next_trajectory_id = json.loads((path / "trajectories.json").read_text())["next_trajectory_id"]
        self.pending.loads(path / "pending")


class FifoSliceSampler(SliceSampler):
    """TorchRL's ``SliceSampler`` over ``("traj", "id")`` that always writes the padding mask.

    ``SliceSampler(strict_length=False, pad_output=True)`` pads short trajectories and writes
    ``("collector", "mask")`` only when some slice was padded; this subclass writes an all-true mask
    otherwise, so the output has the same entries as :class:`~wnepo.buffers.TrajectorySliceSampler`.
    Slices follow storage order, so they are whole trajectory pieces only when each trajectory's steps
    are contiguous in the FIFO (feed environment-major batches, e.g. ``[B, T]`` collector output
    reshaped with ``reshape(-1)``, not step-interleaved ones).

    Args:
        slice_len: steps per slice.

    Keyword Args:
        done_key: end-of-trajectory flag.
    """

    def __init__(self, slice_len: int, *, done_key: NestedKey = DONE_KEY) -> None:
        super().__init__(
            slice_len=slice_len,
            traj_key=TRAJ_ID_KEY,
            end_key=done_key,
            strict_length=False,
            pad_output=True,
            cache_values=True,
        )

    def sample(self, storage, batch_size: int):
        index, info = super().sample(storage, batch_size)
        if MASK_KEY not in info:
            rows = index[0] if isinstance(index, tuple) else index
            info[MASK_KEY] = torch.ones(rows.shape[0], dtype=torch.bool, device=rows.device)
        return index, info

"""Writer that keeps the best-scored whole trajectories (paper §3.1, Figure 2, right)."""

from __future__ import annotations

import heapq
import json
import math
import warnings
from collections.abc import Callable
from multiprocessing.context import get_spawning_popen
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.writers import Writer

from .keys import (
    COLLECTOR_TRAJ_KEY,
    DONE_KEY,
    INDEX_KEY,
    REWARD_KEY,
    TRAJ_ID_KEY,
    TRAJ_SCORE_KEY,
    TRUNCATED_KEY,
)
from .layout import TrajectoryLayout
from .packing import PackedSteps, RowPacking, batch_signature, packed_rows
from .score import TrajectoryScore, trajectory_score_list
from .segments import (
    Columns,
    FinishedTrajectories,
    PendingTrajectories,
    cut_segments,
    require_flat_batch,
    update_pending,
)

ScoreFn = Callable[[TensorDictBase], float]


_UNKNOWN = object()


def _fits_packing(prefix: Columns | None, packing: RowPacking) -> bool:
    if prefix is None:
        return True
    if isinstance(prefix, PackedSteps) and (prefix.packing is packing or prefix.packing == packing):
        return True
    return RowPacking.of(prefix.entries) == packing


class NonFiniteTrajectoryWarning(UserWarning):
    """A trajectory was dropped because a reward or its score was NaN or infinite."""


def track_trajectories(
    writer: Writer,
    score: ScoreFn | None,
    reward_key: NestedKey,
    done_key: NestedKey,
    truncated_key: NestedKey | None,
    traj_key: NestedKey | None,
) -> None:
    """Give a writer what cutting flat batches into scored trajectories needs (shared by both writers)."""
    writer.score = TrajectoryScore(reward_key=reward_key) if score is None else score
    writer.reward_key = reward_key
    writer.done_key = done_key
    writer.end_keys = (done_key,) if truncated_key is None else (done_key, truncated_key)
    writer.traj_key = traj_key
    writer.pending = PendingTrajectories()
    writer._next_trajectory_id = 0


class TrajectoryScoreWriter(Writer):
    """Stores whole trajectories and evicts the lowest-scored one when the storage is full.

    Works on a :class:`~wnepo.buffers.TrajectoryStorage` (or its memory-mapped variant), which sets
    the limits: at most ``max_trajectories`` trajectories and ``num_slots`` transitions.

    ``extend(data)`` takes flat ``[N]`` batches as TorchRL collectors produce them. Trajectories end at
    a step whose ``("next", "done")`` (or ``("next", "truncated")``) is set; when
    ``("collector", "traj_ids")`` is present, steps are grouped by it, so several environments may be
    interleaved. A trajectory not finished at the end of a batch is held by the writer (a copy, packed
    like the storage's rows when the storage is packed: :class:`~wnepo.buffers.packing.PackedSteps`)
    and completed by later batches; it is offered to the buffer only when it ends, and is then never
    split nor partially evicted.

    Admission of a finished trajectory with score ``W`` (trajectories are offered in the order in
    which they end; each gets the next ``("traj", "id")``):

    * Trajectories are ranked by ``(score, id)``: among equal scores the oldest ranks lowest.
    * While the newcomer does not fit (trajectory count at capacity, or too few free transitions),
      the lowest-ranked stored trajectory is evicted, provided it ranks below the newcomer. If the
      newcomer would have to evict a trajectory that scores higher, nothing is evicted and the
      newcomer is rejected. So a newcomer scoring below every stored one is never stored, and without
      a transition budget the stored set is always the top-``capacity`` trajectories offered so far.
    * A trajectory with a NaN or infinite reward (or score) is dropped with a
      :class:`NonFiniteTrajectoryWarning`; the buffer is left as it was (no id is used).

    Bookkeeping per offered trajectory is O(log n) in the number of stored trajectories: a min-heap of
    ``(score, id)`` for the ranking, and the run allocator of
    :class:`~wnepo.buffers.layout.TrajectoryLayout` (Python work, no per-transition loop). The
    trajectories admitted by one ``extend`` get their rows in one allocation. When the storage is
    packed (the in-memory :class:`~wnepo.buffers.TrajectoryStorage`) and the batch has the stored
    entries, the batch is packed once (one ``torch.column_stack`` per dtype) and the rows are written
    with one copy per dtype and run of consecutive rows (``TrajectoryStorage.write_packed``);
    otherwise (memory-mapped storage, the first write, or entries that differ from the stored ones)
    entry by entry (``TrajectoryStorage.write_rows``). The score is computed by ``score(trajectory)``;
    when the score object has a ``score_list(rewards, lengths)`` or ``segment_scores(rewards,
    lengths)`` method (as :class:`TrajectoryScore` has), all trajectories of a batch are scored in one
    vectorised call.

    Each stored step gets ``("traj", "score")`` (float32), ``("traj", "id")`` (int64) and ``"index"``
    (its storage row). ``extend`` returns, for every input row, the storage row it went to, or -1
    (still pending, rejected, or evicted again by a later trajectory of the same batch).

    Args:
        score: callable mapping one trajectory (a ``[T]`` TensorDict) to a number. Defaults to
            :class:`TrajectoryScore` ``()`` (Eq. 6 with the paper's weights).

    Keyword Args:
        reward_key: step reward entry (checked for presence and finiteness).
        done_key: end-of-trajectory flag entry.
        truncated_key: second end flag, used when present.
        traj_key: collector trajectory-id entry, used when present.

    Raises:
        ValueError: from ``extend``, when the data lack the reward or done entry, are not a flat
            ``[N]`` batch, or hold a trajectory longer than the storage can ever hold. The buffer is
            then unchanged.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import TensorDictReplayBuffer
        >>> from wnepo.buffers import TrajectoryScoreWriter, TrajectoryStorage, TransitionSampler
        >>> rb = TensorDictReplayBuffer(
        ...     storage=TrajectoryStorage(2, max_trajectory_length=10),
        ...     writer=TrajectoryScoreWriter(score=lambda traj: traj["next", "reward"].sum().item()),
        ...     sampler=TransitionSampler(),
        ... )
        >>> def trajectory(reward, length):
        ...     done = torch.zeros(length, 1, dtype=torch.bool)
        ...     done[-1] = True
        ...     reward = torch.full((length, 1), reward)
        ...     return TensorDict({("next", "reward"): reward, ("next", "done"): done}, [length])
        >>> _ = rb.extend(torch.cat([trajectory(1.0, 3), trajectory(5.0, 2), trajectory(2.0, 4)]))
        >>> sorted(set(rb.sample(50)["traj", "id"].tolist()))  # trajectory 0 (W = 3) was evicted
        [1, 2]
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
        self._write_count = 0
        self._heap: list[tuple[float, int, int, int]] | None = []
        self._packings: dict[tuple, RowPacking | None] = {}  # batch signature -> its packing

    def register_storage(self, storage) -> None:
        if not isinstance(getattr(storage, "layout", None), TrajectoryLayout):
            raise ValueError(
                f"{type(self).__name__} needs a TrajectoryStorage or TrajectoryMemmapStorage, "
                f"got {type(storage).__name__}"
            )
        super().register_storage(storage)
        self._heap = None

    @property
    def layout(self) -> TrajectoryLayout:
        return self._storage.layout

    @property
    def pending_transitions(self) -> int:
        """Steps held for trajectories that have not ended yet."""
        return self.pending.num_transitions

    def discard_pending(self) -> None:
        """Drops every unfinished trajectory (e.g. after the collector was recreated)."""
        self.pending.clear()

    def _ranking(self) -> list[tuple[float, int, int, int]]:
        # Entries (score, trajectory id, handle, length); rebuilt from the layout after a load.
        if self._heap is None:
            self._heap = self.layout.ranking_entries()
            heapq.heapify(self._heap)
        return self._heap

    def add(self, data: TensorDictBase) -> int:
        return int(self.extend(data.unsqueeze(0))[0])

    def extend(self, data: TensorDictBase) -> torch.Tensor:
        if not isinstance(data, TensorDictBase) or data.ndim != 1:
            require_flat_batch(data, self.reward_key, self.done_key)
        # The leaves, without the "index" a TensorDictReplayBuffer may have written into reused data.
        steps = Columns.of(data, skip=INDEX_KEY)
        rewards = steps.get(self.reward_key)
        if rewards is None or steps.get(self.done_key) is None:
            require_flat_batch(data, self.reward_key, self.done_key)
            rewards = data.get(self.reward_key)
        if rewards.numel() != rewards.shape[0]:
            raise ValueError(f"expected one reward per step in {self.reward_key!r}, got {tuple(rewards.shape)}")
        segments = cut_segments(steps, self.end_keys, self.traj_key)
        # Everything that can raise runs before the first change to the buffer.
        ending = self._plan(segments)
        packing = self._packing_for(steps)
        if packing is not None:
            steps = PackedSteps.pack(packing, steps)
        finished = FinishedTrajectories(steps, segments, ending, self.pending) if ending else None
        if finished is not None:
            if packing is not None and not all(_fits_packing(prefix, packing) for prefix in finished.prefixes):
                packing = None  # a prefix held with other entries: write entry by entry
            scores, rejected = self._evaluate(finished)
        update_pending(steps, segments, self.pending)
        index = np.full(steps.length, -1, dtype=np.int64)
        if finished is not None:
            admitted, ids = self._admit(finished.length_list, scores, rejected)
            if admitted:
                self._write(finished, scores, ids, admitted, index, packing)
        return torch.from_numpy(index)

    def _packing_for(self, steps: Columns) -> RowPacking | None:
        """The packing of the batch when the storage takes packed writes of it, else ``None``."""
        storage = self._storage
        if storage.packing is None:
            return None
        signature = batch_signature(steps.entries)
        packing = self._packings.get(signature, _UNKNOWN) if signature is not None else None
        if packing is _UNKNOWN:
            if len(self._packings) >= 16:
                self._packings.clear()
            same_device = len(signature[2]) == 1
            packing = self._packings[signature] = RowPacking.of(steps.entries) if same_device else None
        return packing if packing is not None and storage.accepts_packed(packing) else None

    def _plan(self, segments) -> list[int]:
        """Validates lengths (before any change) and lists the segments that finish a trajectory."""
        longest = self._storage.max_trajectory_length
        finished = []
        for k, key in enumerate(segments.keys):
            prefix = self.pending.length(key) if segments.first_of_key[k] else 0
            length = prefix + int(segments.lengths[k])
            if length > longest:
                raise ValueError(
                    f"a trajectory of {length} steps (or more, if unfinished) cannot fit: this storage "
                    f"holds trajectories of at most {longest} steps (raise max_trajectory_length or "
                    "max_transitions)"
                )
            if segments.complete[k]:
                finished.append(k)
        if segments.order is not None:  # offer trajectories in the order in which they end
            finished.sort(key=lambda k: int(segments.last_rows[k]))
        return finished

    def _evaluate(self, finished: FinishedTrajectories) -> tuple[list[float], list[bool]]:
        """Scores the finished trajectories and flags those with a non-finite reward or score."""
        scores = trajectory_score_list(self.score, finished)
        rejected = [not math.isfinite(score) for score in scores]
        eq6 = type(self.score) is TrajectoryScore and self.score.reward_key == self.reward_key
        if not eq6:  # Eq. 6 is NaN whenever a reward is, so only other scores need the reward check
            rewards = finished.entry(self.reward_key).reshape(-1)
            if not bool(torch.isfinite(rewards).all()):
                lengths = finished.lengths
                segment = torch.repeat_interleave(
                    torch.arange(lengths.shape[0]), lengths, output_size=rewards.shape[0]
                )
                bad_steps = torch.zeros(lengths.shape[0], dtype=torch.float64).index_add_(
                    0, segment, (~torch.isfinite(rewards)).double()
                )
                rejected = [bad or bool(count) for bad, count in zip(rejected, bad_steps.tolist(), strict=True)]
        return scores, rejected

    def _admit(self, lengths: list[int], scores: list[float], rejected: list[bool]) -> tuple[dict[int, int], list[int]]:
        """Runs the admission rules in order; returns {handle: trajectory} of those to write, and the ids."""
        layout = self.layout
        heap = self._ranking()
        admitted: dict[int, int] = {}
        ids = [-1] * len(lengths)
        for k, (score, length, is_bad) in enumerate(zip(scores, lengths, rejected, strict=True)):
            if is_bad:
                warnings.warn(
                    f"dropped a trajectory of {length} steps with a non-finite reward or score; "
                    "the buffer is unchanged",
                    NonFiniteTrajectoryWarning,
                    stacklevel=5,
                )
                continue
            traj_id = self._next_trajectory_id
            self._next_trajectory_id += 1
            ids[k] = traj_id
            victims = []
            # layout.fits, inlined: room for one more trajectory and for its steps, once the victims go
            spare_handles = layout.max_trajectories - layout.num_trajectories
            spare_slots = layout.num_slots - layout.num_transitions - length
            while spare_handles < 1 or spare_slots < 0:
                if not heap or heap[0][:2] > (score, traj_id):
                    break
                victim = heapq.heappop(heap)
                victims.append(victim)
                spare_handles += 1
                spare_slots += victim[3]
            if spare_handles < 1 or spare_slots < 0:
                for victim in victims:
                    heapq.heappush(heap, victim)
                continue
            for _, _, handle, _ in victims:
                layout.remove(handle)
                admitted.pop(handle, None)  # evicted by a later trajectory of the same batch
            handle = layout.insert(length, score, traj_id)
            heapq.heappush(heap, (score, traj_id, handle, length))
            admitted[handle] = k
        return admitted, ids

    def _write(self, finished, scores, ids, admitted, index, packing) -> None:
        layout = self.layout
        order = layout.place()  # booking order is batch order, so rows stay contiguous
        chosen = [admitted[handle] for handle in order]
        slots = layout.slots_of(order)
        runs = layout.runs_of(order)
        lengths = [finished.length_list[k] for k in chosen]
        extra = {
            TRAJ_SCORE_KEY: torch.from_numpy(np.array([scores[k] for k in chosen], np.float32).repeat(lengths)),
            TRAJ_ID_KEY: torch.from_numpy(np.array([ids[k] for k in chosen], np.int64).repeat(lengths)),
            INDEX_KEY: slots,
        }
        pieces = finished.pieces(chosen)
        storage = self._storage
        if packing is None:
            storage.write_rows(slots, runs, pieces, extra)
        else:
            packed = [(packed_rows(steps, packing), rows, count) for steps, rows, count in pieces]
            storage.write_packed(slots, runs, packed, extra)
        storage._set_last_cursor(runs[-1][0] + runs[-1][1] - 1)
        storage.sync_length()
        self._write_count += slots.shape[0]
        start, rows_of_slots = 0, slots.numpy()
        for data, rows, count in pieces:
            if data is finished.data:
                index[rows if isinstance(rows, slice) else rows.numpy()] = rows_of_slots[start : start + count]
            start += count
        for entity in storage._attached_entities_iter():
            entity.mark_update(slots)

    def _empty(self, empty_write_count: bool = True) -> None:
        self.pending.clear()
        self._heap = []
        self._next_trajectory_id = 0
        if empty_write_count:
            self._write_count = 0

    def state_dict(self) -> dict[str, Any]:
        return {
            "next_trajectory_id": self._next_trajectory_id,
            "write_count": self._write_count,
            "pending": self.pending.state_dict(),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._next_trajectory_id = int(state_dict["next_trajectory_id"])
        self._write_count = int(state_dict["write_count"])
        self.pending.load_state_dict(state_dict["pending"])
        self._heap = None

    def dumps(self, path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        metadata = {"next_trajectory_id": self._next_trajectory_id, "write_count": self._write_count}
        (path / "metadata.json").write_text(json.dumps(metadata))
        self.pending.dumps(path / "pending")

    def loads(self, path) -> None:
        path = Path(path)
        metadata = json.loads((path / "metadata.json").read_text())
        self._next_trajectory_id = metadata["next_trajectory_id"]
        self._write_count = metadata["write_count"]
        self.pending.loads(path / "pending")
        self._heap = None

    def __getstate__(self):
        if get_spawning_popen() is not None:
            raise RuntimeError(
                f"{type(self).__name__} keeps process-local bookkeeping and cannot be shared with "
                "another process; extend the buffer from the main process"
            )
        return super().__getstate__()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(score={self.score!r}, next_trajectory_id={self._next_trajectory_id}, "
            f"pending_transitions={self.pending_transitions})"
        )

"""Cutting flat collector batches into trajectories, and holding unfinished ones between calls."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from .keys import INDEX_KEY

#: Pending-trajectory key used when the data carry no collector trajectory ids (one time-ordered stream).
STREAM_KEY = -1


def concat_ranges(starts: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Returns ``cat([arange(s, s + n) for s, n in zip(starts, lengths)])`` without a Python loop.

    Args:
        starts: int64 tensor ``[K]``.
        lengths: int64 tensor ``[K]``, non-negative.

    Returns:
        int64 tensor ``[lengths.sum()]``.

    Examples:
        >>> concat_ranges(torch.tensor([5, 0]), torch.tensor([2, 3]))
        tensor([5, 6, 0, 1, 2])
    """
    total = int(lengths.sum())
    if total == 0:
        return torch.zeros(0, dtype=torch.long)
    shift = starts - (torch.cumsum(lengths, 0) - lengths)
    return torch.repeat_interleave(shift, lengths, output_size=total) + torch.arange(total)


def require_flat_batch(data: TensorDictBase, reward_key: NestedKey, done_key: NestedKey) -> None:
    """Raises ``ValueError`` unless ``data`` is a non-empty ``[N]`` TensorDict with reward and done entries."""
    if not isinstance(data, TensorDictBase):
        raise ValueError(f"expected a TensorDict, got {type(data).__name__}")
    if data.ndim != 1:
        raise ValueError(
            f"expected a flat [N] batch of transitions, got batch size {tuple(data.shape)}; "
            "flatten collector output with data.reshape(-1) (keep ('collector', 'traj_ids') so that "
            "interleaved environments are told apart)"
        )
    for role, key in (("reward", reward_key), ("done", done_key)):
        if data.get(key, None) is None:
            raise ValueError(f"the data have no {role} entry {key!r}")


Rows = slice | torch.Tensor


@dataclass
class Segments:
    """Maximal runs of one trajectory inside a batch.

    Segment ``k`` is the batch rows ``rows(k)``, in time order: a slice when the batch is one stream or
    its collector trajectory ids never decrease, else a slice of ``order``, the batch rows grouped by
    trajectory id. A segment is ``complete`` when its last step is done or truncated; only the last
    segment of a key can be incomplete. Per-segment fields are Python lists (a batch holds few).
    """

    order: torch.Tensor | None
    starts: list[int]
    lengths: list[int]
    keys: list[int]
    complete: list[bool]
    first_of_key: list[bool]
    first_rows: list[int]
    last_rows: list[int]

    def __len__(self) -> int:
        return len(self.keys)

    def rows(self, index: int) -> Rows:
        start = self.starts[index]
        stop = start + self.lengths[index]
        return slice(start, stop) if self.order is None else self.order[start:stop]


def cut_segments(
    data: TensorDictBase, end_keys: tuple[NestedKey, ...], traj_key: NestedKey | None
) -> Segments:
    """Splits a flat ``[N]`` batch into trajectory segments (vectorised; O(segments) Python).

    Args:
        data: ``[N]`` transitions in time order per trajectory.
        end_keys: per-step flags that end a trajectory (e.g. ``("next", "done")``,
            ``("next", "truncated")``); missing ones are skipped.
        traj_key: entry with the collector's trajectory id of each step. When the data have it, steps
            are grouped by it (several environments may be interleaved); otherwise the batch is read as
            one time-ordered stream.
    """
    n = data.shape[0]
    ends = None
    for key in end_keys:
        flags = data.get(key, None)
        if flags is not None:
            flags = flags.reshape(n) if flags.numel() == n else flags.reshape(n, -1).any(-1)
            ends = flags if ends is None else ends | flags
    traj_ids = data.get(traj_key, None) if traj_key is not None else None
    order = None
    if traj_ids is not None:
        traj_ids = traj_ids.reshape(n)
        if n > 1 and not bool((traj_ids[1:] >= traj_ids[:-1]).all()):
            order = torch.argsort(traj_ids, stable=True)
            traj_ids, ends = traj_ids[order], ends[order]
        cut_after = ends[:-1] | (traj_ids[1:] != traj_ids[:-1])
    else:
        cut_after = ends[:-1]
    starts = [0, *(cut_after.nonzero().squeeze(-1) + 1).tolist()]
    lengths = [b - a for a, b in zip(starts, [*starts[1:], n], strict=True)]
    last = [start + length - 1 for start, length in zip(starts, lengths, strict=True)]
    end_rows = set(ends.nonzero().squeeze(-1).tolist())
    if traj_ids is None:
        keys = [STREAM_KEY] * len(starts)
    else:
        keys = traj_ids[torch.tensor(starts)].tolist()
    first_of_key = [True] + [keys[k] != keys[k - 1] for k in range(1, len(keys))]
    first_rows = starts if order is None else order[torch.tensor(starts)].tolist()
    last_rows = last if order is None else order[torch.tensor(last)].tolist()
    return Segments(
        order=order,
        starts=starts,
        lengths=lengths,
        keys=keys,
        complete=[row in end_rows for row in last],
        first_of_key=first_of_key,
        first_rows=first_rows,
        last_rows=last_rows,
    )


class PendingTrajectories:
    """Unfinished trajectories (copies of their steps so far), keyed by collector trajectory id."""

    def __init__(self) -> None:
        self.parts: dict[int, TensorDictBase] = {}

    def __contains__(self, key: int) -> bool:
        return key in self.parts

    def __len__(self) -> int:
        return len(self.parts)

    def length(self, key: int) -> int:
        part = self.parts.get(key)
        return 0 if part is None else part.shape[0]

    @property
    def num_transitions(self) -> int:
        return sum(part.shape[0] for part in self.parts.values())

    def get(self, key: int) -> TensorDictBase | None:
        return self.parts.get(key)

    def set(self, key: int, steps: TensorDictBase) -> None:
        self.parts[key] = steps

    def pop(self, key: int) -> TensorDictBase | None:
        return self.parts.pop(key, None)

    def clear(self) -> None:
        self.parts.clear()

    def state_dict(self) -> dict:
        keys = list(self.parts)
        return {
            "keys": torch.tensor(keys, dtype=torch.long),
            "parts": [self.parts[key].to_dict() for key in keys],
            "lengths": [self.parts[key].shape[0] for key in keys],
        }

    def load_state_dict(self, state: dict) -> None:
        self.parts = {
            int(key): TensorDict(part, batch_size=[length]).clone()
            for key, part, length in zip(state["keys"].tolist(), state["parts"], state["lengths"], strict=True)
        }

    def dumps(self, path: Path) -> None:
        if path.exists():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        keys = list(self.parts)
        for i, key in enumerate(keys):
            self.parts[key].memmap(path / str(i))
        (path / "keys.json").write_text(json.dumps(keys))

    def loads(self, path: Path) -> None:
        keys = json.loads((path / "keys.json").read_text())
        self.parts = {key: TensorDict.load_memmap(path / str(i)).clone() for i, key in enumerate(keys)}


Piece = tuple[TensorDictBase, Rows, int]  # (tensordict, its rows, number of rows)


class FinishedTrajectories:
    """Trajectories that end in the current batch, each with its pending prefix from earlier batches.

    Nothing is copied until asked: the scores of :class:`~wnepo.buffers.TrajectoryScore` only need the
    rewards, and only the admitted trajectories are written, piece by piece.

    Args:
        data: the current ``[N]`` batch.
        segments: its segments.
        finished: indices of the segments that end a trajectory, in the order in which they are offered.
        pending: unfinished trajectories from earlier batches (read, not changed).
    """

    def __init__(
        self, data: TensorDictBase, segments: Segments, finished: list[int], pending: PendingTrajectories
    ) -> None:
        self.data = data
        self.batch_rows = [segments.rows(k) for k in finished]
        self.batch_counts = [segments.lengths[k] for k in finished]
        self.prefixes = [pending.get(segments.keys[k]) if segments.first_of_key[k] else None for k in finished]
        self.length_list = [
            count + (0 if prefix is None else prefix.shape[0])
            for count, prefix in zip(self.batch_counts, self.prefixes, strict=True)
        ]
        self.lengths = torch.tensor(self.length_list, dtype=torch.long)
        self._entries: dict = {}

    def __len__(self) -> int:
        return len(self.batch_rows)

    def entry(self, key) -> torch.Tensor:
        """One entry of all the trajectories laid end to end (a tensor of ``sum(lengths)`` rows)."""
        if key not in self._entries:
            columns = [data.get(key)[rows] for data, rows, _ in self.pieces()]
            self._entries[key] = columns[0] if len(columns) == 1 else torch.cat(columns)
        return self._entries[key]

    def pieces(self, chosen: list[int] | None = None) -> list[Piece]:
        """The ``chosen`` trajectories (default: all), laid end to end, as ``(tensordict, rows, count)``.

        Nothing is copied; adjacent batch rows are merged into one piece (a slice when consecutive; batch
        slices separated by a gap stay separate pieces).
        Pieces whose tensordict is ``self.data`` come from the current batch, the others are prefixes.
        """
        chosen = range(len(self)) if chosen is None else chosen
        pieces: list[Piece] = []
        run: list[Rows] = []
        count = 0
        for k in chosen:
            prefix = self.prefixes[k]
            if prefix is not None:
                if run:
                    pieces.append((self.data, _merge_rows(run), count))
                run, count = [], 0
                pieces.append((prefix, slice(None), prefix.shape[0]))
            rows = self.batch_rows[k]
            if run and isinstance(rows, slice) and isinstance(run[-1], slice) and run[-1].stop != rows.start:
                # A gap (a trajectory not chosen): two slice pieces copy faster than one gathered piece.
                pieces.append((self.data, _merge_rows(run), count))
                run, count = [], 0
            run.append(rows)
            count += self.batch_counts[k]
        if run:
            pieces.append((self.data, _merge_rows(run), count))
        return pieces

    def assemble(self, chosen: list[int] | None = None) -> TensorDictBase:
        """The ``chosen`` trajectories (default: all) laid end to end, as one TensorDict (a copy)."""
        parts = [data[rows] for data, rows, _ in self.pieces(chosen)]
        return parts[0].clone() if len(parts) == 1 else torch.cat(parts)


def _merge_rows(run: list[Rows]) -> Rows:
    if all(isinstance(rows, slice) for rows in run):
        if all(a.stop == b.start for a, b in zip(run[:-1], run[1:], strict=True)):
            return slice(run[0].start, run[-1].stop)
        return torch.cat([torch.arange(rows.start, rows.stop) for rows in run])
    return as_slice(torch.cat([torch.arange(r.start, r.stop) if isinstance(r, slice) else r for r in run]))


def as_slice(rows: torch.Tensor) -> Rows:
    """``rows`` as a slice when they are one ascending run of consecutive integers, else unchanged."""
    count = rows.numel()
    if count == 0:
        return rows
    first, last = int(rows[0]), int(rows[-1])
    if last - first + 1 == count and (count == 1 or bool((rows.diff() == 1).all())):
        return slice(first, last + 1)
    return rows


def update_pending(data: TensorDictBase, segments: Segments, pending: PendingTrajectories) -> None:
    """Drops the prefixes of finished trajectories and stores (copies of) the unfinished ones."""
    for k, key in enumerate(segments.keys):
        prefix = pending.pop(key) if segments.first_of_key[k] else None
        if segments.complete[k]:
            continue
        rows = segments.rows(k)
        steps = data[rows].clone() if isinstance(rows, slice) else data[rows]
        pending.set(key, steps if prefix is None else torch.cat([prefix, steps]))


def without_index(data: TensorDictBase) -> TensorDictBase:
    """Drops the ``"index"`` entry a TensorDictReplayBuffer may have written into reused collector data."""
    return data.exclude(INDEX_KEY) if INDEX_KEY in data.keys() else data

"""Cutting flat collector batches into trajectories, and holding unfinished ones between calls."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey, unravel_key

#: Pending-trajectory key used when the data carry no collector trajectory ids (one time-ordered stream).
STREAM_KEY = -1
#: Whether :func:`cut_segments` uses NumPy for CPU data (the torch code is used otherwise; tests compare both).
USE_NUMPY = True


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
    data: TensorDictBase | Columns, end_keys: tuple[NestedKey, ...], traj_key: NestedKey | None
) -> Segments:
    """Splits a flat ``[N]`` batch into trajectory segments (vectorised; O(segments) Python).

    Args:
        data: ``[N]`` transitions in time order per trajectory (a TensorDict or its :class:`Columns`).
        end_keys: per-step flags that end a trajectory (e.g. ``("next", "done")``,
            ``("next", "truncated")``); missing ones are skipped.
        traj_key: entry with the collector's trajectory id of each step. When the data have it, steps
            are grouped by it (several environments may be interleaved); otherwise the batch is read as
            one time-ordered stream.
    """
    n = data.shape[0]
    flags = [value for value in (data.get(key, None) for key in end_keys) if value is not None]
    traj_ids = data.get(traj_key, None) if traj_key is not None else None
    on_cpu = USE_NUMPY and all(value.is_cpu for value in flags) and (traj_ids is None or traj_ids.is_cpu)
    # On the CPU the cuts are found with NumPy (zero-copy views; about 1 µs less per operation than torch).
    ends = None
    for value in flags:
        if on_cpu:
            value = value.numpy()
            count = value.size
        else:
            count = value.numel()
        value = value.reshape(n) if count == n else value.reshape(n, -1).any(-1)
        ends = value if ends is None else ends | value
    end_rows = (ends.nonzero()[0] if on_cpu else ends.nonzero().view(-1)).tolist()
    if traj_ids is None:
        starts = [0, *(row + 1 for row in end_rows if row + 1 < n)]
        return _segments(starts, [STREAM_KEY] * len(starts), end_rows, n)
    ids = traj_ids.reshape(n).numpy() if on_cpu else traj_ids.reshape(n)
    # Rows where the collector id changes; the ids of the groups they start tell whether ids never decrease.
    changes = [0]
    if n > 1:
        step = ids[1:] != ids[:-1]
        changes += ((step.nonzero()[0] if on_cpu else step.nonzero().view(-1)) + 1).tolist()
    group_ids = ids[changes].tolist()
    if all(a < b for a, b in zip(group_ids[:-1], group_ids[1:], strict=True)):
        starts = sorted({*changes, *(row + 1 for row in end_rows if row + 1 < n)})
        keys, group = [], 0
        for start in starts:
            while group + 1 < len(changes) and changes[group + 1] <= start:
                group += 1
            keys.append(group_ids[group])
        return _segments(starts, keys, end_rows, n)
    traj_ids = traj_ids.reshape(n)
    ends = torch.from_numpy(ends) if on_cpu else ends
    order = torch.argsort(traj_ids, stable=True)
    traj_ids, ends = traj_ids[order], ends[order]
    cut_after = ends[:-1] | (traj_ids[1:] != traj_ids[:-1])
    starts = [0, *(cut_after.nonzero().squeeze(-1) + 1).tolist()]
    keys = traj_ids[torch.tensor(starts)].tolist()
    return _segments(starts, keys, ends.nonzero().squeeze(-1).tolist(), n, order)


def _segments(
    starts: list[int], keys: list[int], end_rows: list[int], n: int, order: torch.Tensor | None = None
) -> Segments:
    """Segments starting at ``starts`` (positions in ``order``, or batch rows when ``order`` is None)."""
    lengths = [b - a for a, b in zip(starts, [*starts[1:], n], strict=True)]
    last = [start + length - 1 for start, length in zip(starts, lengths, strict=True)]
    end_set = set(end_rows)
    return Segments(
        order=order,
        starts=starts,
        lengths=lengths,
        keys=keys,
        complete=[row in end_set for row in last],
        first_of_key=[True] + [keys[k] != keys[k - 1] for k in range(1, len(keys))],
        first_rows=starts if order is None else order[torch.tensor(starts)].tolist(),
        last_rows=last if order is None else order[torch.tensor(last)].tolist(),
    )


_MISSING = object()


def copy_rows(tensors: dict, rows: Rows, length: int) -> tuple[dict, int]:
    """Copies of the rows ``rows`` of every ``[length, ...]`` tensor of ``tensors``, and their number."""
    if isinstance(rows, slice):
        return {key: value[rows].clone() for key, value in tensors.items()}, len(range(*rows.indices(length)))
    return {key: value[rows] for key, value in tensors.items()}, rows.shape[0]


class Columns:
    """``length`` steps as a flat ``{key: [length, ...] tensor}`` dict (nested keys as tuples).

    A light stand-in for a TensorDict where the writers slice, copy and concatenate steps: one tensor
    op per entry, without TensorDict bookkeeping. Keys are those of
    ``TensorDict.items(include_nested=True, leaves_only=True)``.
    """

    __slots__ = ("_entries", "length")

    def __init__(self, entries: dict, length: int) -> None:
        self._entries = entries
        self.length = length

    @classmethod
    def of(cls, data: TensorDictBase, skip: NestedKey | None = None) -> Columns:
        """The leaves of a ``[N]`` TensorDict (views, not copies), without the entry ``skip``."""
        entries = _plain_leaves(data, {}, ()) if type(data) is TensorDict else None
        if entries is None:
            entries = dict(data.items(include_nested=True, leaves_only=True))
        if skip is not None:
            entries.pop(skip, None)
        return cls(entries, data.shape[0])

    @property
    def entries(self) -> dict:
        return self._entries

    @property
    def shape(self) -> torch.Size:
        return torch.Size([self.length])

    def get(self, key: NestedKey, default=None):
        entries = self.entries
        value = entries.get(key, _MISSING)
        if value is _MISSING:
            value = entries.get(unravel_key(key), default)
        return value

    def copy(self, rows: Rows) -> Columns:
        """A copy of the rows ``rows``."""
        return Columns(*copy_rows(self.entries, rows, self.length))

    def concat(self, other: Columns) -> Columns:
        """These steps followed by ``other`` (a copy); raises ``ValueError`` when their entries differ."""
        first, second = self.entries, other.entries
        if first.keys() != second.keys():
            raise ValueError(
                "the steps of one trajectory have different entries in different batches: "
                f"{sorted(map(str, first.keys() ^ second.keys()))}"
            )
        entries = {key: torch.cat([value, second[key]]) for key, value in first.items()}
        return Columns(entries, self.length + other.length)

    def to_tensordict(self, rows: Rows | None = None) -> TensorDict:
        """The steps (or the rows ``rows`` of them) as a ``[T]`` TensorDict; sliced rows are views."""
        if rows is None:
            return TensorDict(dict(self.entries), batch_size=[self.length])
        if not isinstance(rows, slice):
            return self.copy(rows).to_tensordict()
        entries = {key: value[rows] for key, value in self.entries.items()}
        return TensorDict(entries, batch_size=[len(range(*rows.indices(self.length)))])


def _plain_leaves(data: TensorDict, out: dict, prefix: tuple) -> dict | None:
    """``dict(data.items(include_nested=True, leaves_only=True))`` for plain TensorDicts of tensors
    (about twice as fast); ``None`` when ``data`` holds anything else (non-tensor data, lazy stacks)."""
    for key, value in data._tensordict.items():
        if type(value) is TensorDict:
            if _plain_leaves(value, out, (*prefix, key)) is None:
                return None
        elif isinstance(value, torch.Tensor):
            out[(*prefix, key) if prefix else key] = value
        else:
            return None
    return out


def rows_of(table: TensorDictBase | Columns, rows: Rows) -> TensorDictBase:
    """The rows ``rows`` of a TensorDict or :class:`Columns`, as a TensorDict."""
    return table.to_tensordict(rows) if isinstance(table, Columns) else table[rows]


class PendingTrajectories:
    """Unfinished trajectories, keyed by collector id: copies of their steps so far, as :class:`Columns`
    (:class:`~wnepo.buffers.packing.PackedSteps` when the weighted writer's storage is packed)."""

    def __init__(self) -> None:
        self.parts: dict[int, Columns] = {}

    def __contains__(self, key: int) -> bool:
        return key in self.parts

    def __len__(self) -> int:
        return len(self.parts)

    def length(self, key: int) -> int:
        part = self.parts.get(key)
        return 0 if part is None else part.length

    @property
    def num_transitions(self) -> int:
        return sum(part.length for part in self.parts.values())

    def get(self, key: int) -> Columns | None:
        return self.parts.get(key)

    def set(self, key: int, steps: Columns) -> None:
        self.parts[key] = steps

    def pop(self, key: int) -> Columns | None:
        return self.parts.pop(key, None)

    def clear(self) -> None:
        self.parts.clear()

    def state_dict(self) -> dict:
        keys = list(self.parts)
        return {
            "keys": torch.tensor(keys, dtype=torch.long),
            "parts": [self.parts[key].to_tensordict().to_dict() for key in keys],
            "lengths": [self.parts[key].length for key in keys],
        }

    def load_state_dict(self, state: dict) -> None:
        self.parts = {
            int(key): Columns.of(TensorDict(part, batch_size=[length]).clone())
            for key, part, length in zip(state["keys"].tolist(), state["parts"], state["lengths"], strict=True)
        }

    def dumps(self, path: Path) -> None:
        if path.exists():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        keys = list(self.parts)
        for i, key in enumerate(keys):
            self.parts[key].to_tensordict().memmap(path / str(i))
        (path / "keys.json").write_text(json.dumps(keys))

    def loads(self, path: Path) -> None:
        keys = json.loads((path / "keys.json").read_text())
        self.parts = {key: Columns.of(TensorDict.load_memmap(path / str(i)).clone()) for i, key in enumerate(keys)}


Piece = tuple[TensorDictBase | Columns, Rows, int]  # (steps, the rows taken from them, number of rows)


class FinishedTrajectories:
    """Trajectories that end in the current batch, each with its pending prefix from earlier batches.

    Nothing is copied until asked: the scores of :class:`~wnepo.buffers.TrajectoryScore` only need the
    rewards, and only the admitted trajectories are written, piece by piece.

    Args:
        data: the current ``[N]`` batch (a TensorDict, or its :class:`Columns`).
        segments: its segments.
        finished: indices of the segments that end a trajectory, in the order in which they are offered.
        pending: unfinished trajectories from earlier batches (read, not changed).
    """

    def __init__(
        self,
        data: TensorDictBase | Columns,
        segments: Segments,
        finished: list[int],
        pending: PendingTrajectories,
    ) -> None:
        self.data = data
        self.batch_rows = [segments.rows(k) for k in finished]
        self.batch_counts = [segments.lengths[k] for k in finished]
        self.prefixes = [pending.get(segments.keys[k]) if segments.first_of_key[k] else None for k in finished]
        self.length_list = [
            count + (0 if prefix is None else prefix.length)
            for count, prefix in zip(self.batch_counts, self.prefixes, strict=True)
        ]
        self._lengths: torch.Tensor | None = None
        self._entries: dict = {}

    @property
    def lengths(self) -> torch.Tensor:
        """int64 ``[K]``: the trajectory lengths (prefix included)."""
        if self._lengths is None:
            self._lengths = torch.tensor(self.length_list, dtype=torch.long)
        return self._lengths

    def __len__(self) -> int:
        return len(self.batch_rows)

    def entry(self, key) -> torch.Tensor:
        """One entry of all the trajectories laid end to end (a tensor of ``sum(lengths)`` rows)."""
        if key not in self._entries:
            columns = self.entry_parts(key)
            self._entries[key] = columns[0] if len(columns) == 1 else torch.cat(columns)
        return self._entries[key]

    def entry_parts(self, key) -> list[torch.Tensor]:
        """:meth:`entry` as the list of its pieces' rows (views where the rows are a slice)."""
        return [data.get(key)[rows] for data, rows, _ in self.pieces()]

    def pieces(self, chosen: list[int] | None = None) -> list[Piece]:
        """The ``chosen`` trajectories (default: all), laid end to end, as ``(tensordict, rows, count)``.

        Nothing is copied; adjacent batch rows are merged into one piece (a slice when consecutive; batch
        slices separated by a gap stay separate pieces).
        Pieces whose steps are ``self.data`` come from the current batch, the others are prefixes
        (:class:`Columns`).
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
                pieces.append((prefix, slice(None), prefix.length))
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
        parts = [rows_of(data, rows) for data, rows, _ in self.pieces(chosen)]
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


def update_pending(
    data: TensorDictBase | Columns, segments: Segments, pending: PendingTrajectories
) -> None:
    """Drops the prefixes of finished trajectories and stores (copies of) the unfinished ones."""
    table = None
    for k, key in enumerate(segments.keys):
        prefix = pending.pop(key) if segments.first_of_key[k] else None
        if segments.complete[k]:
            continue
        if table is None:
            table = data if isinstance(data, Columns) else Columns.of(data)
        steps = table.copy(segments.rows(k))
        pending.set(key, steps if prefix is None else prefix.concat(steps))

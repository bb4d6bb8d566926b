"""Where each stored trajectory lives in a flat slot storage: the free-space allocator and its index."""

from __future__ import annotations

import heapq

import numpy as np
import torch

from .segments import concat_ranges


class TrajectoryLayout:
    """Bookkeeping of whole trajectories stored in ``num_slots`` rows of a 1-D storage.

    Design:

    * **Slots** (storage rows) are handed out in runs of consecutive rows. Free space is a set of
      maximal free runs, indexed by start and by end (O(1) merging of a freed run with its free
      neighbours) and by length in a max-heap. A trajectory of ``T`` steps takes ``T`` rows from the
      longest free run; if that run is shorter it takes the whole run and goes on with the next
      longest, so a trajectory may span several runs. Hence any set of trajectories whose total length
      fits in ``num_slots`` can be stored (fragmentation never blocks an admission), nothing is ever
      moved, and trajectories mostly occupy one run, which keeps writes to a few slice copies.
    * **Positions**: the slots of a trajectory, in time order, are listed contiguously in an int64
      table (``positions[offset : offset + length]``), so step ``t`` of trajectory ``h`` is the slot
      ``positions[offset[h] + t]`` and a slice is one vectorised gather. The table is append-only with
      twice ``num_slots`` entries; when its end is reached the live lists are packed to the front
      (an O(num_slots) int copy at most once every ``num_slots`` stored steps, so O(1) amortised).
      It is one buffer seen as a NumPy array (written by :meth:`place`) and as a tensor (read by the
      samplers).
    * **Handles** ``0 .. max_trajectories - 1`` index the per-trajectory arrays ``lengths``,
      ``offsets``, ``scores`` and ``traj_ids`` (a free handle has length 0). They are kept as Python
      lists, which ``insert`` and ``remove`` update in O(1), and mirrored into tensors for the
      samplers, refreshed on first read after a change.

    ``insert`` books a trajectory (accounting only) and :meth:`place` allocates rows for everything
    booked since the last call in one request, so the trajectories admitted by one ``extend`` usually
    share one run, and a trajectory admitted then evicted within the same ``extend`` costs nothing.
    ``remove`` and ``place`` cost O(log n) per run (heap), plus one ``arange`` per run written into the
    positions table. Tensors derived for the samplers (live handles, cumulative lengths) are cached
    until the next change (``revision``).

    Args:
        max_trajectories: most trajectories stored at once.
        num_slots: storage rows available.
    """

    def __init__(self, max_trajectories: int, num_slots: int) -> None:
        if max_trajectories <= 0 or num_slots <= 0:
            raise ValueError(f"need max_trajectories > 0 and num_slots > 0, got {max_trajectories}, {num_slots}")
        self.max_trajectories = int(max_trajectories)
        self.num_slots = int(num_slots)
        self.revision = 0
        self.clear()

    def clear(self) -> None:
        """Forgets every trajectory (the storage rows are left as they are)."""
        capacity = self.max_trajectories
        self._length = [0] * capacity
        self._offset = [0] * capacity
        self._score = [0.0] * capacity
        self._traj_id = [-1] * capacity
        self._tensors = {
            "lengths": torch.zeros(capacity, dtype=torch.long),
            "offsets": torch.zeros(capacity, dtype=torch.long),
            "scores": torch.zeros(capacity, dtype=torch.float64),
            "traj_ids": torch.full((capacity,), -1, dtype=torch.long),
        }
        self._stale: set[int] = set()
        self._free_handles = list(range(capacity - 1, -1, -1))
        self._runs: list[list[tuple[int, int]]] = [[] for _ in range(capacity)]
        self._unplaced: list[int] = []
        self._free_by_start: dict[int, int] = {}  # start -> length of each maximal free run
        self._free_by_end: dict[int, int] = {}  # end (exclusive) -> start
        self._free_heap: list[tuple[int, int]] = []  # (-length, start), stale entries skipped
        self._release(0, self.num_slots)
        self._new_positions()
        self._positions_end = 0
        self.num_trajectories = 0
        self.num_transitions = 0
        self._touch()

    def _touch(self) -> None:
        self.revision += 1
        self._cache: dict[str, torch.Tensor] = {}

    def _tensor(self, name: str) -> torch.Tensor:
        if self._stale:
            handles = sorted(self._stale)
            index = torch.tensor(handles, dtype=torch.long)
            tensors = self._tensors
            tensors["lengths"][index] = torch.tensor([self._length[h] for h in handles], dtype=torch.long)
            tensors["offsets"][index] = torch.tensor([self._offset[h] for h in handles], dtype=torch.long)
            tensors["scores"][index] = torch.tensor([self._score[h] for h in handles], dtype=torch.float64)
            tensors["traj_ids"][index] = torch.tensor([self._traj_id[h] for h in handles], dtype=torch.long)
            self._stale.clear()
        return self._tensors[name]

    @property
    def lengths(self) -> torch.Tensor:
        """int64 ``[max_trajectories]``: length of the trajectory under each handle (0: free)."""
        return self._tensor("lengths")

    @property
    def offsets(self) -> torch.Tensor:
        """int64 ``[max_trajectories]``: where each trajectory's slot list starts in the positions."""
        return self._tensor("offsets")

    @property
    def scores(self) -> torch.Tensor:
        """float64 ``[max_trajectories]``: score of each stored trajectory."""
        return self._tensor("scores")

    @property
    def traj_ids(self) -> torch.Tensor:
        """int64 ``[max_trajectories]``: buffer trajectory id under each handle (-1: free)."""
        return self._tensor("traj_ids")

    def length_of(self, handle: int) -> int:
        return self._length[handle]

    @property
    def free_slot_count(self) -> int:
        return self.num_slots - self.num_transitions

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_positions"]  # a view of _positions_np, rebuilt on unpickling
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._positions = torch.from_numpy(self._positions_np)

    def _new_positions(self) -> None:
        # One int64 buffer seen both as a NumPy array (cheap small writes) and as a tensor (gathers).
        self._positions_np = np.empty(2 * self.num_slots, dtype=np.int64)
        self._positions = torch.from_numpy(self._positions_np)

    def _release(self, start: int, length: int) -> None:
        """Returns a run of rows to the free space, merging it with free neighbours."""
        end = start + length
        before = self._free_by_end.pop(start, None)
        if before is not None:
            del self._free_by_start[before]
            start = before
        after = self._free_by_start.pop(end, None)
        if after is not None:
            end += after
            del self._free_by_end[end]
        self._free_by_start[start] = end - start
        self._free_by_end[end] = start
        heapq.heappush(self._free_heap, (start - end, start))
        if len(self._free_heap) > 2 * len(self._free_by_start) + 64:
            self._free_heap = [(-length, begin) for begin, length in self._free_by_start.items()]
            heapq.heapify(self._free_heap)

    def _allocate(self, length: int) -> list[tuple[int, int]]:
        """Takes ``length`` free rows, longest free runs first; returns the runs ``(start, length)``."""
        runs = []
        while length:
            negative, start = heapq.heappop(self._free_heap)
            size = -negative
            if self._free_by_start.get(start) != size:
                continue  # stale heap entry
            del self._free_by_start[start]
            del self._free_by_end[start + size]
            take = min(size, length)
            if take < size:
                rest = start + take
                self._free_by_start[rest] = size - take
                self._free_by_end[start + size] = rest
                heapq.heappush(self._free_heap, (take - size, rest))
            runs.append((start, take))
            length -= take
        return runs

    def fits(self, length: int, freed_trajectories: int = 0, freed_slots: int = 0) -> bool:
        """Whether a trajectory of ``length`` steps fits once the given amounts are freed."""
        return (
            self.num_trajectories - freed_trajectories < self.max_trajectories
            and self.free_slot_count + freed_slots >= length
        )

    def insert(self, length: int, score: float, traj_id: int) -> int:
        """Books room for a trajectory and returns its handle; :meth:`place` then gives it its rows.

        Booking is accounting only, so trajectories admitted and evicted again within one batch cost
        no allocation, and those booked together are placed with one allocation (usually one run).
        """
        if not self.fits(length):
            raise RuntimeError("no room for the trajectory; evict first")
        handle = self._free_handles.pop()
        self._length[handle], self._score[handle], self._traj_id[handle] = length, score, traj_id
        self._unplaced.append(handle)
        self._stale.add(handle)
        self.num_trajectories += 1
        self.num_transitions += length
        self._touch()
        return handle

    def place(self) -> list[int]:
        """Gives rows to the booked trajectories (in booking order) and returns their handles."""
        handles = self._unplaced
        if not handles:
            return []
        total = sum(self._length[h] for h in handles)
        runs = self._allocate(total)
        if self._positions_end + total > self._positions.shape[0]:
            self._pack_positions()  # skips the handles being placed
        self._unplaced = []
        position = self._positions_end
        table = self._positions_np
        if len(runs) <= 3:
            for start, size in runs:
                table[position : position + size] = np.arange(start, start + size)
                position += size
        else:  # many runs: concat_ranges in NumPy, a fixed number of operations
            starts, sizes = np.array(runs).T
            shift = starts - (sizes.cumsum() - sizes)
            table[position : position + total] = shift.repeat(sizes) + np.arange(total)
        run_index, used = 0, 0  # how much of runs[run_index] earlier handles took
        position = self._positions_end
        for handle in handles:
            need = self._length[handle]
            self._offset[handle] = position
            position += need
            mine = []
            while need:
                start, size = runs[run_index]
                take = min(size - used, need)
                mine.append((start + used, take))
                need -= take
                used += take
                if used == size:
                    run_index, used = run_index + 1, 0
            self._runs[handle] = mine
        self._positions_end = position
        self._touch()
        return handles

    def remove(self, handle: int) -> None:
        """Frees the slots and the handle of a stored trajectory."""
        length = self._length[handle]
        if length == 0:
            raise KeyError(f"handle {handle} holds no trajectory")
        if handle in self._unplaced:
            self._unplaced.remove(handle)
        for start, size in self._runs[handle]:
            self._release(start, size)
        self._runs[handle] = []
        self._length[handle], self._score[handle], self._traj_id[handle] = 0, 0.0, -1
        self._stale.add(handle)
        self._free_handles.append(handle)
        self.num_trajectories -= 1
        self.num_transitions -= length
        self._touch()

    def _pack_positions(self) -> None:
        unplaced = set(self._unplaced)
        live = sorted((self._offset[h], h) for h in self.live_handle_list() if h not in unplaced)
        handles = [h for _, h in live]
        lengths = torch.tensor([self._length[h] for h in handles], dtype=torch.long)
        offsets = torch.tensor([offset for offset, _ in live], dtype=torch.long)
        packed = self._positions[concat_ranges(offsets, lengths)]
        self._positions[: packed.shape[0]] = packed
        end = 0
        for handle in handles:
            self._offset[handle] = end
            end += self._length[handle]
        self._stale.update(handles)
        self._positions_end = end

    def slots(self, handle: int) -> torch.Tensor:
        """Storage rows of one trajectory, in time order (a copy)."""
        offset = self._offset[handle]
        return self._positions[offset : offset + self._length[handle]].clone()

    def slots_of(self, handles: list[int] | torch.Tensor) -> torch.Tensor:
        """Storage rows of several trajectories, concatenated in the order of ``handles``.

        Returns a view of the positions table when their lists are adjacent there (the usual case for
        trajectories inserted one after the other); read it before the next ``insert``.
        """
        handles = handles.tolist() if isinstance(handles, torch.Tensor) else list(handles)
        if not handles:
            return torch.zeros(0, dtype=torch.long)
        start = self._offset[handles[0]]
        end = start
        for handle in handles:
            if self._offset[handle] != end:
                break
            end += self._length[handle]
        else:
            return self._positions[start:end]
        offsets = torch.tensor([self._offset[h] for h in handles], dtype=torch.long)
        lengths = torch.tensor([self._length[h] for h in handles], dtype=torch.long)
        return self._positions[concat_ranges(offsets, lengths)]

    def runs_of(self, handles: list[int]) -> list[tuple[int, int]]:
        """Storage row runs ``(start, length)`` of several trajectories, in order, adjacent runs merged."""
        merged: list[tuple[int, int]] = []
        for handle in handles:
            for start, size in self._runs[handle]:
                if merged and merged[-1][0] + merged[-1][1] == start:
                    merged[-1] = (merged[-1][0], merged[-1][1] + size)
                else:
                    merged.append((start, size))
        return merged

    def step_slots(self, handles: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """Storage rows of step ``steps[i]`` of trajectory ``handles[i]`` (any matching shapes)."""
        return self._positions[self.offsets[handles] + steps]

    def live_handles(self) -> torch.Tensor:
        """Handles of stored trajectories, ascending (cached)."""
        if "live" not in self._cache:
            self._cache["live"] = (self.lengths > 0).nonzero().squeeze(-1)
        return self._cache["live"]

    def ranking_entries(self) -> list[tuple[float, int, int, int]]:
        """``(score, traj_id, handle, length)`` of every stored trajectory."""
        return [(self._score[h], self._traj_id[h], h, self._length[h]) for h in self.live_handle_list()]

    def live_handle_list(self) -> list[int]:
        return [h for h in range(self.max_trajectories) if self._length[h]]

    def transition_slots(self, ranks: torch.Tensor) -> torch.Tensor:
        """Maps ranks ``0 <= r < num_transitions`` (trajectories in handle order) to storage rows."""
        if "cumulative" not in self._cache:
            lengths = self.lengths
            cumulative = torch.cumsum(lengths, 0)
            self._cache["cumulative"] = cumulative
            # positions index of rank r in trajectory h: offsets[h] + r - (first rank of h)
            self._cache["shift"] = self.offsets - (cumulative - lengths)
        handles = torch.searchsorted(self._cache["cumulative"], ranks, right=True)
        return self._positions[self._cache["shift"][handles] + ranks]

    def state_dict(self) -> dict:
        if self._unplaced:
            raise RuntimeError("booked trajectories must be placed before saving")
        return {
            "max_trajectories": self.max_trajectories,
            "num_slots": self.num_slots,
            "lengths": self.lengths.clone(),
            "offsets": self.offsets.clone(),
            "scores": self.scores.clone(),
            "traj_ids": self.traj_ids.clone(),
            "free_handles": torch.tensor(self._free_handles, dtype=torch.long),
            "run_counts": torch.tensor([len(runs) for runs in self._runs], dtype=torch.long),
            "runs": torch.tensor([run for runs in self._runs for run in runs], dtype=torch.long).reshape(-1, 2),
            "free_runs": torch.tensor(sorted(self._free_by_start.items()), dtype=torch.long).reshape(-1, 2),
            "positions": self._positions[: self._positions_end].clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        self._unplaced = []
        if (state["max_trajectories"], state["num_slots"]) != (self.max_trajectories, self.num_slots):
            raise ValueError(
                "saved buffer layout has "
                f"(max_trajectories, num_slots) = ({state['max_trajectories']}, {state['num_slots']}), "
                f"this buffer has ({self.max_trajectories}, {self.num_slots}); build it with the same sizes"
            )
        self._tensors = {name: state[name].clone() for name in ("lengths", "offsets", "scores", "traj_ids")}
        self._stale = set()
        self._length = self._tensors["lengths"].tolist()
        self._offset = self._tensors["offsets"].tolist()
        self._score = self._tensors["scores"].tolist()
        self._traj_id = self._tensors["traj_ids"].tolist()
        self._free_handles = state["free_handles"].tolist()
        flat_runs = [tuple(run) for run in state["runs"].tolist()]
        self._runs, start = [], 0
        for count in state["run_counts"].tolist():
            self._runs.append(flat_runs[start : start + count])
            start += count
        self._free_by_start = {begin: size for begin, size in state["free_runs"].tolist()}
        self._free_by_end = {begin + size: begin for begin, size in self._free_by_start.items()}
        self._free_heap = [(-size, begin) for begin, size in self._free_by_start.items()]
        heapq.heapify(self._free_heap)
        positions = state["positions"]
        self._new_positions()
        self._positions[: positions.shape[0]] = positions
        self._positions_end = positions.shape[0]
        self.num_trajectories = sum(1 for length in self._length if length)
        self.num_transitions = sum(self._length)
        self._touch()

    def check_invariants(self) -> None:
        """Asserts that handles, slots and counters agree (used by the tests)."""
        assert not self._unplaced, "booked trajectories were not placed"
        live = self.live_handles()
        assert live.tolist() == self.live_handle_list()
        assert self.lengths.tolist() == self._length and self.offsets.tolist() == self._offset
        assert self.scores.tolist() == self._score and self.traj_ids.tolist() == self._traj_id
        assert len(self._free_handles) + live.numel() == self.max_trajectories
        assert set(self._free_handles).isdisjoint(live.tolist())
        assert self.num_trajectories == live.numel()
        assert self.num_transitions == sum(self._length)
        used = self.slots_of(live)
        for handle in live.tolist():
            from_runs = [row for start, size in self._runs[handle] for row in range(start, start + size)]
            assert self.slots(handle).tolist() == from_runs, "positions disagree with the runs"
        free = [row for start, size in self._free_by_start.items() for row in range(start, start + size)]
        every = torch.cat([used, torch.tensor(free, dtype=torch.long)]).sort().values
        assert torch.equal(every, torch.arange(self.num_slots)), "slots lost or shared"
        for start, size in self._free_by_start.items():
            assert size > 0 and self._free_by_end[start + size] == start
            assert start + size not in self._free_by_start, "adjacent free runs not merged"
        assert len(self._free_by_end) == len(self._free_by_start)
        ends = [self._offset[h] + self._length[h] for h in live.tolist()]
        assert not ends or max(ends) <= self._positions_end

"""Row packing: the entries of one dtype laid side by side, so that writing a step is one copy per dtype.

A :class:`~wnepo.buffers.TrajectoryStorage` keeps the entries of its steps packed (see its docstring):
the entries of one dtype share one ``[rows, width]`` tensor, each entry flattened into ``prod(S)``
consecutive columns (``S``: its per-step shape), and the storage's TensorDict holds strided views of those
columns. :class:`~wnepo.buffers.TrajectoryScoreWriter` packs each incoming batch the same way (one
``torch.column_stack`` per dtype), keeps unfinished trajectories packed (:class:`PackedSteps`) and writes
rows with one copy per dtype and run of storage rows, instead of one per entry.
"""

from __future__ import annotations

import math

import torch
from tensordict.utils import NestedKey, unravel_key

from .keys import INDEX_KEY, TRAJ_ID_KEY, TRAJ_SCORE_KEY
from .segments import Columns, Rows, copy_rows

#: Entries written by the weighted writer for every stored step (score, buffer id, storage row): kept as
#: plain tensors of their own next to the packed ones (they are written from separate sources).
UNPACKED_KEYS = frozenset({TRAJ_SCORE_KEY, TRAJ_ID_KEY, INDEX_KEY})


def _sort_key(field) -> tuple:
    key, dtype, _ = field
    return (str(dtype), key if isinstance(key, tuple) else (key,))


_WIDE_DTYPES = {16: torch.complex128, 8: torch.complex64, 4: torch.int32, 2: torch.int16}


def _padding(width: int, itemsize: int) -> int:
    """Unused columns that make a row of at least 128 bytes a multiple of 16 bytes (0 for narrow rows)."""
    extra = -(width * itemsize) % 16
    return extra // itemsize if width * itemsize >= 128 and extra % itemsize == 0 else 0


def _wide_dtype(row_bytes: int, itemsize: int) -> torch.dtype | None:
    for size, dtype in _WIDE_DTYPES.items():
        if size > itemsize and row_bytes % size == 0 and row_bytes:
            return dtype
    return None


class RowPacking:
    """Where the entries of a step sit in per-dtype rows.

    ``fields`` are ``(key, dtype, step shape)`` triples; entries of one dtype are laid out in the
    order of their keys, each taking ``prod(step shape)`` columns of that dtype's ``[rows, width]``
    tensor. A wide row (128 bytes or more) gets a few unused columns at its end so that its size is a
    multiple of 16 bytes: scattered rows are then copied as ``complex128`` elements (see
    :attr:`wide`), about three times faster than element by element. Two packings with the same
    fields are equal, whatever the order of the entries in the data.

    Args:
        fields: ``(key, dtype, step shape)`` of every packed entry.

    Examples:
        >>> done = torch.zeros(5, dtype=torch.bool)
        >>> steps = {"observation": torch.randn(5, 33), "reward": torch.ones(5, 1), "done": done}
        >>> packing = RowPacking.of(steps)
        >>> packing.columns["observation"], packing.columns["reward"]
        ((torch.float32, 0, 33, (33,)), (torch.float32, 33, 34, (1,)))
        >>> rows = packing.pack(steps, 5)  # 34 floats padded to 36 (144 bytes)
        >>> rows[torch.float32].shape, rows[torch.bool].shape, packing.wide[torch.float32]
        (torch.Size([5, 36]), torch.Size([5, 1]), torch.complex128)
        >>> torch.equal(packing.view(rows, "observation"), steps["observation"])
        True
    """

    def __init__(self, fields) -> None:
        self.fields = tuple(sorted(fields, key=_sort_key))
        self.widths: dict[torch.dtype, int] = {}  # columns per dtype, padding included
        self.columns: dict[NestedKey, tuple[torch.dtype, int, int, tuple[int, ...]]] = {}
        plan: dict[torch.dtype, list[tuple[NestedKey, bool]]] = {}
        for key, dtype, shape in self.fields:
            start = self.widths.get(dtype, 0)
            width = math.prod(shape)
            self.columns[key] = (dtype, start, start + width, shape)
            self.widths[dtype] = start + width
            plan.setdefault(dtype, []).append((key, len(shape) > 1))
        self.padding = {dtype: _padding(width, dtype.itemsize) for dtype, width in self.widths.items()}
        self.widths = {dtype: width + self.padding[dtype] for dtype, width in self.widths.items()}
        #: dtype whose elements span several columns, to copy rows with fewer, larger elements (or None)
        self.wide = {dtype: _wide_dtype(width * dtype.itemsize, dtype.itemsize) for dtype, width in self.widths.items()}
        self._plan = [
            (dtype, [key for key, _ in keys], [flat for _, flat in keys], self.padding[dtype])
            for dtype, keys in plan.items()
        ]
        self._zeros: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}

    @classmethod
    def of(cls, entries: dict) -> RowPacking | None:
        """The packing of ``[N, ...]`` entries, or ``None`` when one of them is not a tensor with a batch dim."""
        fields = []
        for key, value in entries.items():
            if not isinstance(value, torch.Tensor) or value.ndim == 0:
                return None
            fields.append((key, value.dtype, tuple(value.shape[1:])))
        return cls(fields)

    def __eq__(self, other) -> bool:
        return isinstance(other, RowPacking) and self.fields == other.fields

    def __hash__(self) -> int:
        return hash(self.fields)

    def keys(self) -> set:
        return set(self.columns)

    def pack(self, entries: dict, length: int) -> dict[torch.dtype, torch.Tensor]:
        """``{dtype: [length, width]}`` rows of ``entries`` (a copy, or a view for a lone 1-D/2-D entry)."""
        groups = {}
        for dtype, keys, flatten, padding in self._plan:
            parts = [
                entries[key].reshape(length, -1) if flat else entries[key]
                for key, flat in zip(keys, flatten, strict=True)
            ]
            if padding:
                parts.append(self._zero(dtype, parts[0].device).expand(length, padding))
            groups[dtype] = parts[0].reshape(length, -1) if len(parts) == 1 else torch.column_stack(parts)
        return groups

    def _zero(self, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """A cached 0-d zero (expanded into the padding columns: creating one costs more than the copy)."""
        zero = self._zeros.get((dtype, device))
        if zero is None:
            zero = self._zeros[dtype, device] = torch.zeros((), dtype=dtype, device=device)
        return zero

    def view(self, groups: dict[torch.dtype, torch.Tensor], key: NestedKey) -> torch.Tensor:
        """The entry ``key`` of packed rows, as a ``[rows, *step shape]`` view."""
        dtype, start, stop, shape = self.columns[key]
        rows = groups[dtype]
        if not shape:
            return rows[:, start]
        column = rows[:, start:stop]
        return column if len(shape) == 1 else column.unflatten(1, shape)

    def unpack(self, groups: dict[torch.dtype, torch.Tensor]) -> dict:
        """Every entry of packed rows, as views."""
        return {key: self.view(groups, key) for key in self.columns}

    def allocate(self, rows: int, device) -> dict[torch.dtype, torch.Tensor]:
        """Uninitialised ``{dtype: [rows, width]}`` tensors (``torch.empty``: untouched rows cost no RAM)."""
        return {dtype: torch.empty(rows, width, dtype=dtype, device=device) for dtype, width in self.widths.items()}


class PackedSteps(Columns):
    """Steps held as packed rows (``{dtype: [length, width]}``, laid out by ``packing``).

    Behaves like :class:`~wnepo.buffers.segments.Columns` (its ``entries`` are views of the rows, made on
    first use); ``groups`` is what the packed write path copies. ``entries`` may be given when the
    steps are a batch that was packed from them.
    """

    __slots__ = ("packing", "groups")

    def __init__(self, packing: RowPacking, groups: dict, length: int, entries: dict | None = None) -> None:
        super().__init__(entries, length)
        self.packing = packing
        self.groups = groups

    @classmethod
    def pack(cls, packing: RowPacking, steps: Columns) -> PackedSteps:
        return cls(packing, packing.pack(steps.entries, steps.length), steps.length, steps.entries)

    @property
    def entries(self) -> dict:
        if self._entries is None:
            self._entries = self.packing.unpack(self.groups)
        return self._entries

    def get(self, key: NestedKey, default=None):
        if self._entries is not None:
            return super().get(key, default)
        if key not in self.packing.columns:
            key = unravel_key(key)
            if key not in self.packing.columns:
                return default
        return self.packing.view(self.groups, key)

    def copy(self, rows: Rows) -> PackedSteps:
        return PackedSteps(self.packing, *copy_rows(self.groups, rows, self.length))

    def concat(self, other: Columns) -> Columns:
        if isinstance(other, PackedSteps) and other.packing == self.packing:
            groups = {dtype: torch.cat([value, other.groups[dtype]]) for dtype, value in self.groups.items()}
            return PackedSteps(self.packing, groups, self.length + other.length)
        return super().concat(other)


def packed_rows(steps: Columns, packing: RowPacking) -> dict[torch.dtype, torch.Tensor]:
    """The rows of ``steps`` packed by ``packing`` (no copy when they already are)."""
    if isinstance(steps, PackedSteps) and (steps.packing is packing or steps.packing == packing):
        return steps.groups
    if RowPacking.of(steps.entries) != packing:
        raise ValueError(
            "the steps of one trajectory have different entries (keys, dtypes or shapes) in different batches"
        )
    return packing.pack(steps.entries, steps.length)


def batch_signature(entries: dict) -> tuple | None:
    """What decides a batch's packing: ``(keys, (dtype, shape) of each entry, devices)``, or ``None``
    for non-tensor data (the batch size is part of the shapes)."""
    values = entries.values()
    try:
        layout = tuple([(value.dtype, value.shape) for value in values])
        on_cpu = all([value.is_cpu for value in values])
    except AttributeError:
        return None
    return tuple(entries), layout, _CPU if on_cpu else frozenset([value.device for value in values])


_CPU = frozenset([torch.device("cpu")])

"""Samplers over a :class:`~wnepo.buffers.TrajectoryStorage` (pure torch, no C++ extension)."""

from __future__ import annotations

from abc import abstractmethod

import torch
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import Sampler

from .keys import DONE_KEY, MASK_KEY, TERMINATED_KEY, TRUNCATED_KEY
from .layout import TrajectoryLayout


def _layout_of(storage) -> TrajectoryLayout:
    layout = getattr(storage, "layout", None)
    if not isinstance(layout, TrajectoryLayout):
        raise ValueError(f"this sampler needs a TrajectoryStorage, got {type(storage).__name__}")
    if layout.num_trajectories == 0:
        raise RuntimeError("Cannot sample from an empty buffer: no trajectory has been stored yet.")
    return layout


class _StatelessSampler(Sampler):
    requires_shared_state = False

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        return

    def _empty(self) -> None:
        return

    def dumps(self, path) -> None:
        return

    def loads(self, path) -> None:
        return

    def _uniform(self, shape) -> torch.Tensor:
        return torch.rand(shape, generator=self._rng, dtype=torch.float64)


class TransitionSampler(_StatelessSampler):
    """Draws stored transitions uniformly, with replacement.

    Returns storage rows ``[batch_size]``; every stored step has probability ``1 / len(buffer)``.

    Examples:
        >>> from wnepo.buffers import weighted_replay_buffer
        >>> rb = weighted_replay_buffer(8, sampler="transition", batch_size=500)
        >>> type(rb.sampler).__name__
        'TransitionSampler'
    """

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        layout = _layout_of(storage)
        ranks = torch.randint(0, layout.num_transitions, (batch_size,), generator=self._rng)
        return layout.transition_slots(ranks), {}


class _TrajectoryDrawSampler(_StatelessSampler):
    """Shared logic: pick trajectories, then one step or one contiguous slice inside each."""

    def __init__(
        self,
        slice_len: int | None,
        *,
        done_key: NestedKey = DONE_KEY,
        truncated_key: NestedKey = TRUNCATED_KEY,
        terminated_key: NestedKey = TERMINATED_KEY,
        mask_key: NestedKey = MASK_KEY,
    ) -> None:
        if slice_len is not None and (int(slice_len) != slice_len or slice_len <= 0):
            raise ValueError(f"slice_len must be a positive integer, got {slice_len!r}")
        self.slice_len = None if slice_len is None else int(slice_len)
        self.done_key = done_key
        self.truncated_key = truncated_key
        self.terminated_key = terminated_key
        self.mask_key = mask_key

    @abstractmethod
    def _draw_handles(self, layout: TrajectoryLayout, count: int) -> torch.Tensor:
        """``(count,)`` handles of stored trajectories to draw steps or slices from."""

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        layout = _layout_of(storage)
        if self.slice_len is None:
            handles = self._draw_handles(layout, batch_size)
            lengths = layout.lengths[handles]
            steps = (self._uniform(batch_size) * lengths).long().clamp_max(lengths - 1)
            return layout.step_slots(handles, steps), {}
        if batch_size % self.slice_len:
            raise ValueError(
                f"batch_size ({batch_size}) must be a multiple of slice_len ({self.slice_len}): "
                "it counts transitions"
            )
        return self._sample_slices(storage, layout, batch_size // self.slice_len)

    def _sample_slices(self, storage, layout, num_slices: int) -> tuple[torch.Tensor, dict]:
        width = self.slice_len
        handles = self._draw_handles(layout, num_slices)
        lengths = layout.lengths[handles]
        starts = (self._uniform(num_slices) * (lengths - width + 1).clamp_min(1)).long()
        starts = torch.minimum(starts, (lengths - width).clamp_min(0))
        offsets = torch.arange(width)
        real = offsets < lengths.unsqueeze(1)
        steps = torch.minimum(starts.unsqueeze(1) + offsets, (lengths - 1).unsqueeze(1))
        index = layout.step_slots(handles.unsqueeze(1).expand(-1, width), steps).reshape(-1)
        real = real.reshape(-1)
        last_real = torch.zeros(num_slices, width, dtype=torch.bool)
        last_real[torch.arange(num_slices), torch.minimum(lengths, torch.tensor(width)) - 1] = True
        cut = (last_real | ~real.view(num_slices, width)).reshape(-1)
        return index, self._boundary_info(storage, index, real, cut)

    def _boundary_info(self, storage, index, real, cut) -> dict:
        data = storage._storage
        done = data.get(self.done_key)[index]
        cut = cut.reshape(-1, *([1] * (done.ndim - 1))).expand_as(done).to(done.device)
        terminated = data.get(self.terminated_key, None)
        terminated = torch.zeros_like(done) if terminated is None else terminated[index]
        return {
            self.mask_key: real.to(done.device),
            self.truncated_key: cut,
            self.done_key: done | cut,
            self.terminated_key: terminated,
        }


class TrajectorySliceSampler(_TrajectoryDrawSampler):
    """Draws contiguous slices of ``slice_len`` steps inside single trajectories.

    Like TorchRL's ``SliceSampler``: trajectories are drawn uniformly (with replacement), then a start
    uniformly among the positions where a whole slice fits; a slice never crosses a trajectory
    boundary. ``batch_size`` counts transitions: ``batch_size / slice_len`` slices are returned.

    Output layout: flat ``[num_slices * slice_len]``, slice after slice, so
    ``sample.reshape(num_slices, slice_len)`` gives ``[slice, time]``. A trajectory shorter than
    ``slice_len`` comes back whole, padded by repeating its last step. The sampled TensorDict gets:

    * ``("collector", "mask")`` (bool ``[B]``): ``True`` on real steps, ``False`` on padding;
    * ``("next", "truncated")``: ``True`` on the last real step of every slice and on padding;
    * ``("next", "done")``: the stored flag OR the above; ``("next", "terminated")``: the stored flag.

    So a value estimator run on the sample (e.g. ``GAE`` on the flat batch or on the reshaped
    ``[slice, time]`` one) bootstraps at every slice end, never across slices, and terminal steps stay
    terminal; drop padded steps from the loss with the mask.

    Args:
        slice_len: steps per slice.

    Keyword Args:
        done_key, truncated_key, terminated_key, mask_key: entry names of the flags above.

    Examples:
        >>> from wnepo.buffers import weighted_replay_buffer
        >>> rb = weighted_replay_buffer(8, sampler="slice", slice_len=50, batch_size=500)
        >>> rb.sampler.slice_len
        50
    """

    def __init__(self, slice_len: int, **keys) -> None:
        if slice_len is None:
            raise ValueError("TrajectorySliceSampler needs slice_len")
        super().__init__(slice_len, **keys)

    def _draw_handles(self, layout: TrajectoryLayout, count: int) -> torch.Tensor:
        live = layout.live_handles()
        return live[torch.randint(0, live.shape[0], (count,), generator=self._rng)]


class ScoreSampler(_TrajectoryDrawSampler):
    """Draws trajectories with probability ``softmax(score / temperature)``, pure torch.

    Without ``slice_len``, each of the ``batch_size`` draws picks a trajectory and then one of its steps
    uniformly. With ``slice_len``, each of the ``batch_size / slice_len`` draws picks a trajectory and
    then a slice inside it, with the layout and flags of :class:`TrajectorySliceSampler`.

    A low temperature concentrates the draws on the best trajectories; a high one approaches uniform
    sampling over trajectories.

    Args:
        temperature: positive softmax temperature, in score units.
        slice_len: optional slice length.

    Examples:
        >>> from wnepo.buffers import weighted_replay_buffer
        >>> rb = weighted_replay_buffer(8, sampler="score", temperature=2.0, batch_size=500)
        >>> rb.sampler.temperature
        2.0
    """

    def __init__(self, temperature: float = 1.0, slice_len: int | None = None, **keys) -> None:
        temperature = float(temperature)
        if not temperature > 0.0:
            raise ValueError(f"temperature must be positive, got {temperature}")
        super().__init__(slice_len, **keys)
        self.temperature = temperature
        self._cached: tuple | None = None

    def probabilities(self, layout: TrajectoryLayout) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``(handles, probabilities)`` of the stored trajectories (cached until a change)."""
        cached = self._cached
        if cached is None or cached[0] != id(layout) or cached[1] != layout.revision:
            handles = layout.live_handles()
            probabilities = torch.softmax(layout.scores[handles] / self.temperature, 0)
            cumulative = torch.cumsum(probabilities, 0)
            self._cached = cached = (id(layout), layout.revision, handles, probabilities, cumulative)
        return cached[2], cached[3]

    def _draw_handles(self, layout: TrajectoryLayout, count: int) -> torch.Tensor:
        handles, _ = self.probabilities(layout)
        cumulative = self._cached[4]
        picks = torch.searchsorted(cumulative, self._uniform(count) * cumulative[-1], right=True)
        return handles[picks.clamp_max(handles.shape[0] - 1)]

    def __getstate__(self):
        state = super().__getstate__()
        state["_cached"] = None
        return state

"""Ready-made replay buffers: the weighted buffer of §3.1 and the FIFO baseline of Figure 2."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler

from .fifo import FifoSliceSampler, FifoTrajectoryWriter
from .keys import DONE_KEY, REWARD_KEY
from .samplers import ScoreSampler, TrajectorySliceSampler, TransitionSampler
from .score import DEFAULT_ALPHA, DEFAULT_GAMMA, TrajectoryScore
from .storage import TrajectoryMemmapStorage, TrajectoryStorage
from .writer import ScoreFn, TrajectoryScoreWriter

WEIGHTED_SAMPLERS = ("transition", "slice", "score")
FIFO_SAMPLERS = ("transition", "slice")


def _resolve_score(score, alpha, gamma, reward_key) -> ScoreFn:
    if score is not None:
        if alpha is not None or gamma is not None:
            raise ValueError("pass either score or alpha/gamma, not both: alpha and gamma configure the default score")
        if not callable(score):
            raise ValueError(f"score must be callable, got {type(score).__name__}")
        return score
    return TrajectoryScore(
        alpha=DEFAULT_ALPHA if alpha is None else alpha,
        gamma=DEFAULT_GAMMA if gamma is None else gamma,
        reward_key=reward_key,
    )


def _check_sampling(sampler, choices, slice_len, batch_size) -> None:
    if sampler not in choices:
        raise ValueError(f"sampler must be one of {choices}, got {sampler!r}")
    if batch_size is not None and (int(batch_size) != batch_size or batch_size <= 0):
        raise ValueError(f"batch_size must be a positive integer (transitions), got {batch_size!r}")
    if slice_len is not None and (int(slice_len) != slice_len or slice_len <= 0):
        raise ValueError(f"slice_len must be a positive integer, got {slice_len!r}")
    if sampler == "slice" and slice_len is None:
        raise ValueError('sampler="slice" needs slice_len')
    if slice_len is not None and batch_size is not None and batch_size % slice_len:
        raise ValueError(
            f"batch_size ({batch_size}) counts transitions and must be a multiple of slice_len ({slice_len})"
        )


def weighted_replay_buffer(
    capacity: int,
    *,
    score: ScoreFn | None = None,
    alpha: Sequence[float] | None = None,
    gamma: float | None = None,
    batch_size: int | None = None,
    sampler: str = "transition",
    slice_len: int | None = None,
    max_transitions: int | None = None,
    scratch_dir: str | Path | None = None,
    max_trajectory_length: int | None = None,
    temperature: float = 1.0,
    reward_key: NestedKey = REWARD_KEY,
    done_key: NestedKey = DONE_KEY,
    device: torch.device | str = "cpu",
) -> TensorDictReplayBuffer:
    """Builds the weighted replay buffer of paper §3.1 (Figure 2, right) for any TorchRL algorithm.

    The buffer keeps at most ``capacity`` whole trajectories (and at most ``max_transitions``
    transitions when given), ranked by their score ``W`` (Eq. 6 by default); when full, the
    lowest-scored trajectory is evicted (ties: the oldest), and a newcomer scoring below every stored
    trajectory is not stored. Feed it flat ``[N]`` collector batches with ``rb.extend(batch)``;
    unfinished trajectories are held until they end. See :class:`TrajectoryScoreWriter` for the exact
    rules and :class:`TrajectoryStorage` for the memory layout.

    Every sampled step carries ``("traj", "score")``, ``("traj", "id")`` and, when the data have it,
    ``("traj", "source")`` (see :mod:`wnepo.buffers.keys`), plus ``"index"`` (its storage row).

    Args:
        capacity: most trajectories stored at once (> 0).

    Keyword Args:
        score: callable ``[T] TensorDict -> float`` replacing Eq. 6. Exclusive with ``alpha``/``gamma``.
        alpha: Eq. 6 weights ``(alpha_1, alpha_2, alpha_3)``; ``None`` means the paper's
            ``(0.4, 0.5, 0.1)``.
        gamma: Eq. 6 discount in ``[0, 1]``; ``None`` means ``0.99``.
        batch_size: default ``rb.sample()`` size, in transitions (with ``slice_len``:
            ``batch_size / slice_len`` slices).
        sampler: ``"transition"`` (uniform over stored transitions, :class:`TransitionSampler`),
            ``"slice"`` (contiguous within-trajectory slices of ``slice_len`` steps,
            :class:`TrajectorySliceSampler`; output layout and GAE flags documented there) or
            ``"score"`` (trajectories drawn with probability ``softmax(W / temperature)``, then one step,
            or one slice when ``slice_len`` is given, :class:`ScoreSampler`).
        slice_len: slice length for ``"slice"`` (required) and ``"score"`` (optional).
        max_transitions: most transitions stored at once; also the storage size. ``None``: the storage
            has ``capacity * max_trajectory_length`` rows (allocated lazily, untouched rows cost no RAM).
        scratch_dir: memory-map the storage in this directory (CPU only).
        max_trajectory_length: longest storable trajectory when ``max_transitions`` is ``None``
            (default 1000: a dm_control episode; the biped's is 400); a hard cap when both are given.
        temperature: softmax temperature of the ``"score"`` sampler.
        reward_key: step reward entry.
        done_key: end-of-trajectory flag (``("next", "truncated")`` also ends one when present).
        device: device of the stored data (in-memory storage only).

    Returns:
        A :class:`torchrl.data.TensorDictReplayBuffer` with a :class:`TrajectoryStorage` (or
        :class:`TrajectoryMemmapStorage`), a :class:`TrajectoryScoreWriter` and one of our samplers.
        ``len(rb)`` is the number of stored transitions. ``rb.state_dict()``/``load_state_dict()``,
        ``rb.dumps(path)``/``loads(path)`` and ``torchrl.checkpoint.Checkpoint`` save everything,
        including unfinished trajectories; load into a buffer built with the same arguments.

    Raises:
        ValueError: ``capacity <= 0``; ``alpha`` not of length 3; ``gamma`` outside ``[0, 1]``;
            ``score`` together with ``alpha``/``gamma``; bad ``sampler``/``slice_len``/``batch_size``.
            Later, from ``extend``: missing reward/done entries, a trajectory longer than the storage
            can hold.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rb = weighted_replay_buffer(2, alpha=(1.0, 0.0, 0.0), gamma=1.0, batch_size=4)
        >>> def episode(reward, length):
        ...     done = torch.zeros(length, 1, dtype=torch.bool)
        ...     done[-1] = True
        ...     return TensorDict({
        ...         "observation": torch.randn(length, 29),
        ...         ("next", "reward"): torch.full((length, 1), reward),
        ...         ("next", "done"): done,
        ...     }, [length])
        >>> _ = rb.extend(torch.cat([episode(1.0, 5), episode(3.0, 2), episode(0.5, 3)]))
        >>> len(rb), sorted(traj["traj", "score"][0].item() for traj in rb.storage.trajectories())
        (7, [5.0, 6.0])
        >>> rb.sample()["observation"].shape
        torch.Size([4, 29])
    """
    if isinstance(capacity, bool) or int(capacity) != capacity or capacity <= 0:
        raise ValueError(f"capacity must be a positive integer (trajectories), got {capacity!r}")
    score_fn = _resolve_score(score, alpha, gamma, reward_key)
    _check_sampling(sampler, WEIGHTED_SAMPLERS, slice_len, batch_size)
    limits = {"max_transitions": max_transitions, "max_trajectory_length": max_trajectory_length}
    if scratch_dir is not None:
        storage = TrajectoryMemmapStorage(int(capacity), scratch_dir=scratch_dir, **limits)
    else:
        storage = TrajectoryStorage(int(capacity), device=device, **limits)
    if sampler == "transition":
        chosen = TransitionSampler()
    elif sampler == "slice":
        chosen = TrajectorySliceSampler(slice_len, done_key=done_key)
    else:
        chosen = ScoreSampler(temperature, slice_len=slice_len, done_key=done_key)
    return TensorDictReplayBuffer(
        storage=storage,
        writer=TrajectoryScoreWriter(score_fn, reward_key=reward_key, done_key=done_key),
        sampler=chosen,
        batch_size=batch_size,
    )


def fifo_replay_buffer(
    capacity_transitions: int,
    *,
    score: ScoreFn | None = None,
    alpha: Sequence[float] | None = None,
    gamma: float | None = None,
    batch_size: int | None = None,
    sampler: str = "transition",
    slice_len: int | None = None,
    scratch_dir: str | Path | None = None,
    reward_key: NestedKey = REWARD_KEY,
    done_key: NestedKey = DONE_KEY,
    device: torch.device | str = "cpu",
) -> TensorDictReplayBuffer:
    """Builds the traditional first-in-first-out buffer of Figure 2 (left), for the baselines.

    Transitions are stored as they arrive and the oldest transition is overwritten when
    ``capacity_transitions`` are stored (TorchRL's ``LazyTensorStorage`` + round-robin writer). Steps
    carry the same ``("traj", ...)`` entries as :func:`weighted_replay_buffer` (see
    :class:`FifoTrajectoryWriter`; the score is NaN until a trajectory ends).

    Args:
        capacity_transitions: most transitions stored (> 0).

    Keyword Args:
        score, alpha, gamma: the score written to ``("traj", "score")``, as in
            :func:`weighted_replay_buffer`.
        batch_size: default sample size, in transitions.
        sampler: ``"transition"`` (TorchRL ``RandomSampler``) or ``"slice"`` (:class:`FifoSliceSampler`,
            TorchRL's ``SliceSampler`` over ``("traj", "id")`` with ``strict_length=False,
            pad_output=True``: flat ``[batch_size]`` output of ``batch_size / slice_len`` slices, short
            trajectories padded, ``("collector", "mask")`` and ``("next", "truncated")`` as in
            :class:`TrajectorySliceSampler`, except that padding copies keep their stored flags).
        slice_len: slice length (required with ``"slice"``).
        scratch_dir: memory-map the storage in this directory.
        reward_key, done_key: as in :func:`weighted_replay_buffer`.
        device: device of the stored data (in-memory storage only).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rb = fifo_replay_buffer(4, batch_size=2)
        >>> done = torch.tensor([[False], [True], [False], [False], [True]])
        >>> _ = rb.extend(TensorDict({("next", "reward"): torch.ones(5, 1), ("next", "done"): done}, [5]))
        >>> len(rb), rb.storage[:]["traj", "id"].tolist()  # the first step was overwritten
        (4, [1, 0, 1, 1])
    """
    if isinstance(capacity_transitions, bool) or int(capacity_transitions) != capacity_transitions:
        raise ValueError(f"capacity_transitions must be a positive integer, got {capacity_transitions!r}")
    if capacity_transitions <= 0:
        raise ValueError(f"capacity_transitions must be a positive integer, got {capacity_transitions!r}")
    score_fn = _resolve_score(score, alpha, gamma, reward_key)
    _check_sampling(sampler, FIFO_SAMPLERS, slice_len, batch_size)
    if scratch_dir is not None:
        storage = LazyMemmapStorage(int(capacity_transitions), scratch_dir=scratch_dir)
    else:
        storage = LazyTensorStorage(int(capacity_transitions), device=device)
    if sampler == "transition":
        chosen = RandomSampler()
    else:
        chosen = FifoSliceSampler(slice_len, done_key=done_key)
    return TensorDictReplayBuffer(
        storage=storage,
        writer=FifoTrajectoryWriter(score_fn, reward_key=reward_key, done_key=done_key),
        sampler=chosen,
        batch_size=batch_size,
    )

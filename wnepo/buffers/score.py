"""Experience scoring (paper §3.1, Eq. 6)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from .keys import REWARD_KEY
from .segments import FinishedTrajectories

DEFAULT_ALPHA = (0.4, 0.5, 0.1)
DEFAULT_GAMMA = 0.99
_NUMPY_FLOATS = (torch.float32, torch.float64)


class TrajectoryScore:
    r"""Scores one trajectory with Eq. 6 of the paper.

    .. math::

        W(\tau) = \alpha_1 R(\tau) + \alpha_2 \operatorname{var}_\tau(r) + \alpha_3 T_\tau,
        \qquad R(\tau) = \sum_{t=0}^{T-1} \gamma^t r_t

    where ``var`` is the population variance (divide by ``T``) of the step rewards and ``T`` the number
    of steps. Computed in float64.

    Any callable with the same signature (a ``[T]`` TensorDict in, a number out) can replace it as the
    ``score`` of :func:`~wnepo.buffers.weighted_replay_buffer`.

    Args:
        alpha: the three weights ``(alpha_1, alpha_2, alpha_3)``.
        gamma: discount in ``[0, 1]``.
        reward_key: entry holding the step rewards, shape ``[T]`` or ``[T, 1]``.

    Raises:
        ValueError: ``alpha`` is not three finite numbers, or ``gamma`` is outside ``[0, 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> trajectory = TensorDict({("next", "reward"): torch.tensor([[1.0], [0.0], [2.0]])}, [3])
        >>> score = TrajectoryScore(alpha=(1.0, 0.0, 0.0), gamma=0.5)
        >>> score(trajectory)  # 1 + 0.5 * 0 + 0.25 * 2
        1.5
        >>> TrajectoryScore(alpha=(0.0, 1.0, 1.0))(trajectory)  # var([1, 0, 2]) + T
        3.6666666666666665
    """

    def __init__(
        self,
        alpha: Sequence[float] = DEFAULT_ALPHA,
        gamma: float = DEFAULT_GAMMA,
        reward_key: NestedKey = REWARD_KEY,
    ) -> None:
        alpha = tuple(alpha) if isinstance(alpha, Sequence) and not isinstance(alpha, str) else (alpha,)
        if len(alpha) != 3:
            raise ValueError(f"alpha must hold 3 weights (return, reward variance, length), got {alpha!r}")
        try:
            alpha = tuple(float(a) for a in alpha)
        except (TypeError, ValueError) as error:
            raise ValueError(f"alpha must hold 3 numbers, got {alpha!r}") from error
        if not all(math.isfinite(a) for a in alpha):
            raise ValueError(f"alpha must be finite, got {alpha!r}")
        gamma = float(gamma)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
        self.alpha = alpha
        self.gamma = gamma
        self.reward_key = reward_key

    def __call__(self, trajectory: TensorDictBase) -> float:
        """Returns ``W`` of one trajectory (a TensorDict with batch size ``[T]``, ``T >= 1``)."""
        reward = trajectory.get(self.reward_key, None)
        if reward is None:
            raise ValueError(f"the trajectory has no reward entry {self.reward_key!r}")
        length = trajectory.shape[0] if trajectory.ndim else 0
        if trajectory.ndim != 1 or length == 0:
            raise ValueError(f"expected one trajectory with batch size [T], T >= 1, got {trajectory.shape}")
        return float(self.segment_scores(reward, torch.tensor([length]))[0])

    def segment_scores(self, rewards: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Scores several trajectories laid end to end, without a Python loop.

        On the CPU (float32/float64 rewards) the sums run in NumPy, otherwise in torch; both are float64.

        Args:
            rewards: ``[N]`` or ``[N, 1]`` step rewards of ``K`` trajectories concatenated in order.
            lengths: int64 ``[K]`` trajectory lengths (each >= 1), summing to ``N``.

        Returns:
            float64 tensor ``[K]`` of scores.
        """
        count = rewards.shape[0]
        if rewards.numel() != count:
            raise ValueError(f"expected one reward per step, got reward shape {tuple(rewards.shape)}")
        if rewards.device.type == "cpu" and rewards.dtype in _NUMPY_FLOATS and lengths.device.type == "cpu":
            steps = lengths.tolist()
            if steps and min(steps) >= 1:
                scores = self._numpy_scores(rewards.detach().reshape(count).numpy().astype(np.float64), steps)
                return torch.tensor(scores, dtype=torch.float64)
        rewards = rewards.reshape(count).double()
        lengths = lengths.long()
        num = lengths.shape[0]
        segment = torch.repeat_interleave(torch.arange(num), lengths, output_size=count)
        first = torch.cumsum(lengths, 0) - lengths
        step = (torch.arange(count) - first[segment]).double()
        per_step = torch.stack([torch.pow(self.gamma, step) * rewards, rewards], 1)
        sums = torch.zeros(num, 2, dtype=torch.float64).index_add_(0, segment, per_step)
        steps = lengths.double()
        centred = rewards - (sums[:, 1] / steps)[segment]  # two-pass population variance, in float64
        var = torch.zeros(num, dtype=torch.float64).index_add_(0, segment, centred * centred) / steps
        a_return, a_var, a_length = self.alpha
        return a_return * sums[:, 0] + a_var * var + a_length * steps

    def score_list(self, rewards: torch.Tensor | list[torch.Tensor], lengths: list[int]) -> list[float]:
        """:meth:`segment_scores` with the lengths and the scores as Python lists (what the writer uses).

        ``rewards`` may also be given as consecutive pieces (a list of ``[n_i]`` or ``[n_i, 1]`` tensors).
        """
        parts = [rewards] if isinstance(rewards, torch.Tensor) else rewards
        if all(part.is_cpu and part.dtype in _NUMPY_FLOATS for part in parts) and lengths and min(lengths) >= 1:
            arrays = []
            for part in parts:
                if part.numel() != part.shape[0]:
                    raise ValueError(f"expected one reward per step, got reward shape {tuple(part.shape)}")
                arrays.append((part.detach() if part.requires_grad else part).numpy().reshape(-1))
            if len(arrays) == 1:
                return self._numpy_scores(arrays[0].astype(np.float64), lengths)
            return self._numpy_scores(np.concatenate(arrays, dtype=np.float64), lengths)
        rewards = parts[0] if len(parts) == 1 else torch.cat(parts)
        return self.segment_scores(rewards, torch.tensor(lengths, dtype=torch.long)).tolist()

    def _numpy_scores(self, rewards: np.ndarray, lengths: list[int]) -> list[float]:
        # The same sums as the torch code above, in NumPy (float64 ``rewards``): about 1 µs less per
        # operation than torch on small arrays.
        counts = np.array(lengths)
        firsts = counts.cumsum() - counts
        table = self._discounts(max(lengths))
        discounts = table[: lengths[0]] if len(lengths) == 1 else np.concatenate([table[:n] for n in lengths])
        returns = np.add.reduceat(discounts * rewards, firsts).tolist()
        centred = rewards - (np.add.reduceat(rewards, firsts) / counts).repeat(counts)  # two-pass variance
        variances = np.add.reduceat(centred * centred, firsts).tolist()
        a_return, a_var, a_length = self.alpha
        return [
            a_return * ret + a_var * (var / length) + a_length * length
            for ret, var, length in zip(returns, variances, lengths, strict=True)
        ]

    def _discounts(self, length: int) -> np.ndarray:
        """``gamma ** t`` for ``t < length`` (float64), cached."""
        cached = getattr(self, "_discount_table", None)
        if cached is None or cached[0] != self.gamma or cached[1].shape[0] < length:
            size = max(length, 2 * (0 if cached is None else cached[1].shape[0]), 64)
            cached = (self.gamma, np.power(self.gamma, np.arange(size, dtype=np.float64)))
            self._discount_table = cached
        return cached[1]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(alpha={self.alpha}, gamma={self.gamma}, reward_key={self.reward_key!r})"


def score_trajectories(score, finished: FinishedTrajectories) -> torch.Tensor:
    """Scores the trajectories of ``finished``; returns float64 ``[K]``.

    Uses ``score.segment_scores(rewards, lengths)`` when the score has it (one vectorised call on the
    rewards alone, as :class:`TrajectoryScore`), else calls ``score`` on each assembled ``[T]`` trajectory.
    """
    segment_scores = getattr(score, "segment_scores", None)
    if segment_scores is not None:
        rewards = finished.entry(getattr(score, "reward_key", REWARD_KEY))
        return segment_scores(rewards, finished.lengths).double()
    steps = finished.assemble()
    starts = (torch.cumsum(finished.lengths, 0) - finished.lengths).tolist()
    values = [float(score(steps[s : s + n])) for s, n in zip(starts, finished.lengths.tolist(), strict=True)]
    return torch.tensor(values, dtype=torch.float64)


def trajectory_score_list(score, finished: FinishedTrajectories) -> list[float]:
    """:func:`score_trajectories` as a list of floats (the fast path of :class:`TrajectoryScore`)."""
    score_list = getattr(score, "score_list", None)
    if score_list is not None:
        return score_list(finished.entry_parts(getattr(score, "reward_key", REWARD_KEY)), finished.length_list)
    return score_trajectories(score, finished).tolist()

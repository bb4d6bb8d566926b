"""Running observation normalisation that lives inside the networks, so it is saved with them.

The statistics are buffers of the module: they travel in the policy's ``state_dict`` (hence in every
checkpoint), are applied at evaluation without any env transform, and are frozen between calls of
:meth:`ObservationNormalizer.update`. The PPO algorithms call ``update`` after each policy update with the
observations of the iteration just used, so the data of one update are always normalised with the
statistics their behaviour policy saw.

Example:
    >>> import torch
    >>> norm = ObservationNormalizer(3)
    >>> norm.update(torch.randn(100, 3) * 5 + 2)
    >>> norm(torch.full((1, 3), 2.0)).abs().max() < 1
    tensor(True)
"""

from __future__ import annotations

import torch
from torch import nn


class ObservationNormalizer(nn.Module):
    """``clip((o - mean) / sqrt(var + eps), -clip, clip)`` with running mean and variance.

    Before the first update it is the identity on ``[-clip, clip]`` (mean 0, variance 1).

    Args:
        obs_dim: observation size.
        clip: bound on the normalised values.
        eps: added to the variance.
    """

    def __init__(self, obs_dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        if clip <= 0:
            raise ValueError(f"obs_norm clip must be > 0, got {clip}")
        self.clip = float(clip)
        self.eps = float(eps)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(obs_dim, dtype=torch.float64))

    @torch.no_grad()
    def update(self, observations: torch.Tensor) -> None:
        """Merge the moments of a batch ``(*, obs_dim)`` into the running ones (Chan et al.'s formula)."""
        batch = observations.reshape(-1, self.mean.shape[0]).to(torch.float64)
        n = batch.shape[0]
        if n == 0:
            return
        batch_mean = batch.mean(0)
        batch_var = batch.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        new_mean = self.mean + delta * (n / total)
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Normalise ``(*, obs_dim)``; returns the input's dtype."""
        mean = self.mean.to(observation.dtype)
        std = (self.var + self.eps).sqrt().to(observation.dtype)
        return ((observation - mean) / std).clamp(-self.clip, self.clip)

"""The action distribution of every network policy: a diagonal Gaussian whose samples are clamped to the
action box, with the exact log-probability of the clamped action.

Why clamping rather than tanh squashing: the mean μ(x) stays in normalised action units, so guided policy
search can regress the network's mean on a controller's actions (Eq. 25), and the deterministic action is
simply ``clamp(μ(x))``. Why the exact clamped log-probability rather than the log-density of the unclamped
sample (CleanRL's choice): the action stored in a trajectory is the one the env executed, and its
log-probability is a function of that action alone, so the PPO ratio is correct for any behaviour that
produced it, a controller's clamped actions included. At a bound the clamped Gaussian has a point mass,
``P(u_i = high) = P(X_i >= high) = Φ((μ_i - high) / σ_i)``; in the interior it has the Gaussian density.
Both policies of a ratio share that base measure, so the ratio is a proper density ratio (this is the
"clipped action policy gradient" of Fujita & Maeda, ICML 2018).

Example:
    >>> import torch
    >>> dist = ClampedNormal(torch.zeros(2, 3), torch.ones(2, 3))
    >>> dist.sample().shape, dist.log_prob(torch.ones(2, 3)).shape
    (torch.Size([2, 3]), torch.Size([2]))
"""

from __future__ import annotations

import math

import torch
from torch import distributions as D

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_SCALAR_SHAPE = torch.Size()


class ClampedNormal(D.Distribution):
    """``u = clamp(x, low, high)`` with ``x ~ N(loc, diag(scale²))`` (Eq. 5), independent over the last dim.

    Args:
        loc: mean μ(x), ``(*batch, dU)``, in normalised action units.
        scale: standard deviation σ(x) > 0, ``(*batch, dU)``.
        low: lower bound of every action dimension.
        high: upper bound of every action dimension.

    ``log_prob`` and ``entropy`` reduce over the last (event) dim and return ``(*batch,)``.
    """

    arg_constraints = {"loc": D.constraints.real, "scale": D.constraints.positive}
    has_rsample = True

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, low: float = -1.0, high: float = 1.0,
                 validate_args: bool | None = False):
        if not low < high:
            raise ValueError(f"ClampedNormal needs low < high, got low={low}, high={high}")
        self.loc, self.scale = torch.broadcast_tensors(loc, scale)
        self.low = float(low)
        self.high = float(high)
        super().__init__(batch_shape=self.loc.shape[:-1], event_shape=self.loc.shape[-1:],
                         validate_args=validate_args)

    @property
    def support(self):
        return D.constraints.independent(D.constraints.interval(self.low, self.high), 1)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        """``clamp(μ(x))``: the action under ``ExplorationType.DETERMINISTIC``, ``(*batch, dU)``."""
        return self.loc.clamp(self.low, self.high)

    @property
    def mode(self) -> torch.Tensor:
        return self.deterministic_sample

    def rsample(self, sample_shape: torch.Size = _SCALAR_SHAPE) -> torch.Tensor:
        shape = self._extended_shape(sample_shape)
        noise = torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device)
        return (self.loc + self.scale * noise).clamp(self.low, self.high)

    def sample(self, sample_shape: torch.Size = _SCALAR_SHAPE) -> torch.Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Gaussian log-density inside the box, log of the tail mass at a bound; summed over dU."""
        z = (value - self.loc) / self.scale
        interior = -0.5 * z.pow(2) - self.scale.log() - _LOG_SQRT_2PI
        at_high = torch.special.log_ndtr((self.loc - self.high) / self.scale)
        at_low = torch.special.log_ndtr((self.low - self.loc) / self.scale)
        per_dim = torch.where(value >= self.high, at_high, torch.where(value <= self.low, at_low, interior))
        return per_dim.sum(-1)

    def entropy(self) -> torch.Tensor:
        """Entropy of the unclamped Gaussian, ``(*batch,)``: what an entropy bonus acts on."""
        return (0.5 + _LOG_SQRT_2PI + self.scale.log()).sum(-1)

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        shape = batch_shape + self.event_shape
        return ClampedNormal(self.loc.expand(shape), self.scale.expand(shape), self.low, self.high)

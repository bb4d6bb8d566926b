"""The time-varying linear-Gaussian controller p(u_t | x_t) = N(K_t x_t + k_t, C_t), also a TorchRL policy.

As a module it reads the (float32) simulator state under ``"state"`` and the step index under
``"step_count"`` (int64, shape ``[..., 1]``, as written by :class:`torchrl.envs.StepCounter`), and writes
``"action"`` (clamped to the action bounds, float32) and ``"action_log_prob"`` (the Gaussian
log-density of the unclamped sample). Its gains are buffers, so ``TensorDict.from_module`` and the
collectors' ``update_policy_weights_()`` carry them to worker processes: update a running policy in
place with :meth:`LinearGaussianController.copy_from` and then call ``update_policy_weights_()``.
Under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` (or MODE/MEAN) it returns the mean.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from wnepo.control import LinearGaussianController
    >>> T, dX, dU = 3, 2, 1
    >>> ctrl = LinearGaussianController(
    ...     torch.zeros(T, dU, dX), torch.full((T, dU), 0.5), torch.eye(dU).expand(T, dU, dU) * 0.01,
    ...     low=-1.0, high=1.0)
    >>> td = TensorDict(state=torch.zeros(4, dX), step_count=torch.zeros(4, 1, dtype=torch.int64), batch_size=[4])
    >>> out = ctrl(td)
    >>> out["action"].shape, out["action"].dtype, out["action_log_prob"].shape
    (torch.Size([4, 1]), torch.float32, torch.Size([4]))
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, interaction_type

from ._checks import (
    DTYPE,
    as_f64,
    broadcast_batch,
    check_finite,
    check_trailing,
    precision_to_scale_tril,
    sym,
)

__all__ = ["LinearGaussianController"]

_DETERMINISTIC = (InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN, InteractionType.MEDIAN)


class LinearGaussianController(TensorDictModuleBase):
    """u_t ~ N(K_t x_t + k_t, cov_t) for t = 0..T-1, optionally one per condition (paper Eq. 21).

    Args:
        K: ``(..., T, dU, dX)`` feedback gains.
        k: ``(..., T, dU)`` open-loop terms.
        cov: ``(..., T, dU, dU)`` action covariances C_t (positive definite).
        scale_tril: optional ``(..., T, dU, dU)`` lower Cholesky factor of ``cov`` if already known.
        action_spec: optional bounded TorchRL spec whose ``space.low/high`` bound the action.
        low: lower action bound (scalar or ``(dU,)``), instead of ``action_spec``; default -inf.
        high: upper action bound; default +inf.
        state_key: key of the state read from the tensordict.
        step_key: key of the step index (int64, ``[..., 1]``), t in [0, T).
        condition_key: key of the condition index, read only when the controller is batched
            (K of shape ``(M, T, dU, dX)``).
        action_key: key of the written (clamped) action.
        log_prob_key: key of the written log-density of the unclamped action.
        action_dtype: dtype of the written action and log-density.
        default_interaction_type: used when no interaction/exploration type is set; RANDOM samples.
        generator: optional ``torch.Generator`` for the sampling noise; leave it None under
            multi-process collectors, whose workers would each receive a copy of the same stream.

    Attributes:
        K, k, cov, scale_tril, low, high: buffers (float64).
    """

    def __init__(
        self,
        K: torch.Tensor,
        k: torch.Tensor,
        cov: torch.Tensor,
        *,
        scale_tril: torch.Tensor | None = None,
        action_spec=None,
        low: float | torch.Tensor | None = None,
        high: float | torch.Tensor | None = None,
        state_key: str = "state",
        step_key: str = "step_count",
        condition_key: str = "condition",
        action_key: str = "action",
        log_prob_key: str = "action_log_prob",
        action_dtype: torch.dtype = torch.float32,
        default_interaction_type: InteractionType = InteractionType.RANDOM,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        K, k, cov = as_f64("K", K), as_f64("k", k), as_f64("cov", cov)
        if K.ndim < 3:
            raise ValueError(f"K must have shape (..., T, dU, dX), got {tuple(K.shape)}")
        T, dU, dX = K.shape[-3:]
        bK = check_trailing("K", K, (T, dU, dX), "T, dU, dX")
        bk = check_trailing("k", k, (T, dU), "T, dU")
        bc = check_trailing("cov", cov, (T, dU, dU), "T, dU, dU")
        batch = broadcast_batch(K=bK, k=bk, cov=bc)
        if len(batch) > 1:
            raise ValueError(f"a controller has at most one leading (condition) dimension, got batch shape {batch}")
        for name, a in (("K", K), ("k", k), ("cov", cov)):
            check_finite(f"LinearGaussianController.{name}", a)
        cov = sym(cov)
        if scale_tril is None:
            scale_tril, info = torch.linalg.cholesky_ex(cov)
            if bool((info != 0).any()):
                bad = (info != 0).nonzero()[0].tolist()
                raise ValueError(f"cov must be positive definite; cov{bad} is not")
        else:
            scale_tril = as_f64("scale_tril", scale_tril)
            check_trailing("scale_tril", scale_tril, (T, dU, dU), "T, dU, dU")
            check_finite("LinearGaussianController.scale_tril", scale_tril)
        lo, hi = _bounds(action_spec, low, high, dU)
        full = (*batch, T)
        self.register_buffer("K", K.expand(*full, dU, dX).clone())
        self.register_buffer("k", k.expand(*full, dU).clone())
        self.register_buffer("cov", cov.expand(*full, dU, dU).clone())
        self.register_buffer("scale_tril", scale_tril.expand(*full, dU, dU).clone())
        self.register_buffer("low", lo)
        self.register_buffer("high", hi)
        self.state_key, self.step_key, self.condition_key = state_key, step_key, condition_key
        self.action_key, self.log_prob_key = action_key, log_prob_key
        self.action_dtype = action_dtype
        self.default_interaction_type = default_interaction_type
        self.generator = generator
        self.in_keys = [state_key, step_key] + ([condition_key] if batch else [])
        self.out_keys = [action_key, log_prob_key]

    @classmethod
    def from_precision(
        cls, K: torch.Tensor, k: torch.Tensor, precision: torch.Tensor, **kwargs
    ) -> LinearGaussianController:
        """Builds the controller from its precision ``(..., T, dU, dU)`` (C_t = Q_uu⁻¹ of Eq. 21).

        Neither ``cov`` nor its factor is obtained by re-factorising an explicit inverse.
        """
        precision = sym(as_f64("precision", precision))
        L, info = torch.linalg.cholesky_ex(precision)
        if bool((info != 0).any()):
            raise ValueError("precision must be positive definite")
        return cls(K, k, torch.cholesky_inverse(L), scale_tril=precision_to_scale_tril(precision), **kwargs)

    @property
    def T(self) -> int:
        """Horizon."""
        return self.K.shape[-3]

    @property
    def dU(self) -> int:
        """Action dimension."""
        return self.K.shape[-2]

    @property
    def dX(self) -> int:
        """State dimension."""
        return self.K.shape[-1]

    @property
    def batch_shape(self) -> torch.Size:
        """Leading (condition) shape: ``()`` or ``(M,)``."""
        return self.K.shape[:-3]

    @property
    def precision(self) -> torch.Tensor:
        """``(..., T, dU, dU)`` C_t⁻¹ from the Cholesky factor."""
        return torch.cholesky_inverse(self.scale_tril)

    @property
    def log_det_cov(self) -> torch.Tensor:
        """``(..., T)`` log |C_t|."""
        return 2.0 * torch.log(torch.diagonal(self.scale_tril, dim1=-2, dim2=-1)).sum(-1)

    def __getitem__(self, condition: int) -> LinearGaussianController:
        """The controller of one condition of a batched controller."""
        if not self.batch_shape:
            raise IndexError("this controller has no condition dimension")
        return self._like(self.K[condition], self.k[condition], self.cov[condition], self.scale_tril[condition])

    def _like(self, K, k, cov, scale_tril) -> LinearGaussianController:
        return type(self)(
            K,
            k,
            cov,
            scale_tril=scale_tril,
            low=self.low,
            high=self.high,
            state_key=self.state_key,
            step_key=self.step_key,
            condition_key=self.condition_key,
            action_key=self.action_key,
            log_prob_key=self.log_prob_key,
            action_dtype=self.action_dtype,
            default_interaction_type=self.default_interaction_type,
            generator=self.generator,
        )

    def copy_from(self, other: LinearGaussianController) -> LinearGaussianController:
        """Copies ``other``'s gains and covariance into this controller's buffers, in place.

        This is the one mutating method: it lets a policy that a collector already holds take the
        result of an LQR update before ``collector.update_policy_weights_()``.

        Raises:
            ValueError: when the shapes differ.
        """
        for name in ("K", "k", "cov", "scale_tril"):
            mine, theirs = getattr(self, name), getattr(other, name)
            if mine.shape != theirs.shape:
                raise ValueError(f"copy_from: {name} has shape {tuple(mine.shape)}, other has {tuple(theirs.shape)}")
        with torch.no_grad():
            for name in ("K", "k", "cov", "scale_tril"):
                getattr(self, name).copy_(getattr(other, name))
        return self

    def _at(self, t: torch.Tensor, condition: torch.Tensor | None):
        idx = (t,) if condition is None else (condition, t)
        return self.K[idx], self.k[idx], self.scale_tril[idx]

    def mean_action(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        """K_t x + k_t.

        Args:
            x: ``(..., dX)`` states.
            t: ``(...)`` int64 step indices.
            condition: ``(...)`` int64 condition indices (batched controllers only).

        Returns:
            ``(..., dU)`` mean actions (float64).
        """
        K, k, _ = self._at(t, condition)
        return (K @ as_f64("x", x).unsqueeze(-1)).squeeze(-1) + k

    def log_prob(
        self, u: torch.Tensor, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Gaussian log-density ``(...)`` of actions ``u (..., dU)`` at states ``x (..., dX)``, steps ``t``."""
        K, k, L = self._at(t, condition)
        mean = (K @ as_f64("x", x).unsqueeze(-1)).squeeze(-1) + k
        return _gauss_log_prob(as_f64("u", u), mean, L)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(self.state_key)
        if x.shape[-1] != self.dX:
            raise ValueError(f"{self.state_key!r} must have shape (..., dX={self.dX}), got {tuple(x.shape)}")
        x = x.to(DTYPE)
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{self.state_key!r} holds a non-finite value")
        t = tensordict.get(self.step_key).reshape(x.shape[:-1]).long()
        if bool(((t < 0) | (t >= self.T)).any()):
            raise ValueError(
                f"{self.step_key!r} must lie in [0, T={self.T}) for this controller, got values in "
                f"[{int(t.min())}, {int(t.max())}] (cap the episode with StepCounter(max_steps=T))"
            )
        cond = None
        if self.batch_shape:
            cond = tensordict.get(self.condition_key).reshape(x.shape[:-1]).long()
        K, k, L = self._at(t, cond)
        mean = (K @ x.unsqueeze(-1)).squeeze(-1) + k
        mode = interaction_type()
        if mode is None:
            mode = self.default_interaction_type
        if mode in _DETERMINISTIC:
            u = mean
        else:
            eps = torch.randn(mean.shape, dtype=DTYPE, device=mean.device, generator=self.generator)
            u = mean + (L @ eps.unsqueeze(-1)).squeeze(-1)
        logp = _gauss_log_prob(u, mean, L)
        action = torch.maximum(torch.minimum(u, self.high), self.low)
        tensordict.set(self.action_key, action.to(self.action_dtype))
        tensordict.set(self.log_prob_key, logp.to(self.action_dtype))
        return tensordict


def _gauss_log_prob(u: torch.Tensor, mean: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
    z = torch.linalg.solve_triangular(L, (u - mean).unsqueeze(-1), upper=False).squeeze(-1)
    half_logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * (z * z).sum(-1) - half_logdet - 0.5 * u.shape[-1] * math.log(2 * math.pi)


def _bounds(action_spec, low, high, dU):
    if action_spec is not None:
        if low is not None or high is not None:
            raise ValueError("give either action_spec or low/high, not both")
        space = getattr(action_spec, "space", action_spec)
        if not (hasattr(space, "low") and hasattr(space, "high")):
            raise TypeError(f"action_spec must be a bounded spec with space.low/high, got {type(action_spec).__name__}")
        low, high = space.low, space.high
    lo = torch.full((dU,), -math.inf, dtype=DTYPE) if low is None else as_f64("low", low).expand(dU).clone()
    hi = torch.full((dU,), math.inf, dtype=DTYPE) if high is None else as_f64("high", high).expand(dU).clone()
    if bool((lo > hi).any()):
        raise ValueError(f"action bounds must satisfy low <= high, got low={lo.tolist()}, high={hi.tolist()}")
    return lo, hi

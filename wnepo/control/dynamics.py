"""Time-varying linear-Gaussian dynamics and their fit from rollouts (paper §3.2.1, Eq. 10-12).

The model is x_{t+1} ~ N(Fm_t [x_t; u_t] + fv_t, cov_t) (Eq. 10). :func:`fit_dynamics` estimates it per
time step by conditioning the joint Gaussian of y_t = [x_t; u_t; x_{t+1}] (Eq. 11-12), optionally under
a normal-inverse-Wishart prior (:class:`NormalInverseWishart`, or the pooled GMM prior
:class:`~wnepo.control.prior.DynamicsPriorGMM`) that makes the fit usable with a handful of samples.

Example:
    >>> import torch
    >>> from wnepo.control import fit_dynamics
    >>> g = torch.Generator().manual_seed(0)
    >>> X = torch.randn(50, 6, 2, generator=g, dtype=torch.float64)
    >>> U = torch.randn(50, 6, 1, generator=g, dtype=torch.float64)
    >>> for t in range(5):                             # x' = 0.9 x + [1, 1] u, no noise
    ...     X[:, t + 1] = 0.9 * X[:, t] + U[:, t]
    >>> dyn = fit_dynamics(X, U)
    >>> dyn.Fm.shape, dyn.T, dyn.dX, dyn.dU
    (torch.Size([6, 2, 3]), 6, 2, 1)
    >>> F = torch.tensor([[0.9, 0, 1], [0, 0.9, 1]], dtype=torch.float64)
    >>> bool(torch.allclose(dyn.Fm[:-1], F, atol=1e-4))
    True
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch

from ._checks import as_f64, broadcast_batch, check_finite, check_trailing, eye_like, sym

__all__ = ["LinearGaussianDynamics", "NormalInverseWishart", "DynamicsPrior", "fit_dynamics"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class LinearGaussianDynamics:
    """Time-varying linear-Gaussian dynamics x_{t+1} ~ N(Fm_t [x_t; u_t] + fv_t, cov_t) (Eq. 10).

    All fields are float64 tensors (inputs are converted) and may carry the same leading batch shape
    ``...`` of conditions. Row ``T-1`` maps the last state to one past the horizon; the LQR backward
    pass does not use it.

    Attributes:
        Fm: ``(..., T, dX, dX+dU)`` the stacked ``[f_x, f_u]`` of Eq. 10.
        fv: ``(..., T, dX)`` the offset ``f_t``.
        cov: ``(..., T, dX, dX)`` the noise covariance ``F_t``.
        x0_mean: ``(..., dX)`` mean of the initial state.
        x0_cov: ``(..., dX, dX)`` covariance of the initial state.

    Raises:
        ValueError: when the shapes disagree (the message names the tensors) or a value is not finite.
    """

    Fm: torch.Tensor
    fv: torch.Tensor
    cov: torch.Tensor
    x0_mean: torch.Tensor
    x0_cov: torch.Tensor

    def __post_init__(self):
        for name in ("Fm", "fv", "cov", "x0_mean", "x0_cov"):
            object.__setattr__(self, name, as_f64(name, getattr(self, name)))
        if self.Fm.ndim < 3:
            raise ValueError(f"Fm must have shape (..., T, dX, dX+dU), got {tuple(self.Fm.shape)}")
        T, dX, dZ = self.Fm.shape[-3:]
        if dZ <= dX:
            raise ValueError(f"Fm must have shape (..., T, dX, dX+dU) with dU >= 1, got {tuple(self.Fm.shape)}")
        b = {
            "Fm": check_trailing("Fm", self.Fm, (T, dX, dZ), "T, dX, dX+dU"),
            "fv": check_trailing("fv", self.fv, (T, dX), "T, dX"),
            "cov": check_trailing("cov", self.cov, (T, dX, dX), "T, dX, dX"),
            "x0_mean": check_trailing("x0_mean", self.x0_mean, (dX,), "dX"),
            "x0_cov": check_trailing("x0_cov", self.x0_cov, (dX, dX), "dX, dX"),
        }
        broadcast_batch(**b)
        for name in ("Fm", "fv", "cov", "x0_mean", "x0_cov"):
            check_finite(f"LinearGaussianDynamics.{name}", getattr(self, name))

    @property
    def T(self) -> int:
        """Horizon (number of time steps)."""
        return self.Fm.shape[-3]

    @property
    def dX(self) -> int:
        """State dimension."""
        return self.Fm.shape[-2]

    @property
    def dU(self) -> int:
        """Action dimension."""
        return self.Fm.shape[-1] - self.Fm.shape[-2]

    @property
    def batch_shape(self) -> torch.Size:
        """Broadcast leading (condition) shape of the fields."""
        return torch.broadcast_shapes(
            self.Fm.shape[:-3],
            self.fv.shape[:-2],
            self.cov.shape[:-3],
            self.x0_mean.shape[:-1],
            self.x0_cov.shape[:-2],
        )


@dataclass(frozen=True, eq=False)
class NormalInverseWishart:
    """Normal-inverse-Wishart prior on the joint Gaussian of a fit, in cbfinn/gps's parameterisation.

    The posterior covariance given N points with mean μ̂ and (1/N) scatter S is
    ``(N S + Phi + N m / (N + m) (μ̂ − mu0)(μ̂ − mu0)ᵀ) / (N + n0)``, so ``m`` and ``n0`` count
    pseudo-samples and ``Phi / n0`` is the prior's covariance.

    Attributes:
        mu0: ``(..., D)`` prior mean; for dynamics D = 2 dX + dU over ``[x_t; u_t; x_{t+1}]``, and
            ``...`` may include the time axis ``T-1`` (one prior per step).
        Phi: ``(..., D, D)`` prior scatter.
        m: ``(...)`` pseudo-count of the mean (> 0).
        n0: ``(...)`` pseudo-count of the covariance (> 0).
    """

    mu0: torch.Tensor
    Phi: torch.Tensor
    m: torch.Tensor | float = 1.0
    n0: torch.Tensor | float = 1.0

    def __post_init__(self):
        for name in ("mu0", "Phi", "m", "n0"):
            object.__setattr__(self, name, as_f64(name, getattr(self, name)))
        D = self.mu0.shape[-1] if self.mu0.ndim else 0
        check_trailing("Phi", self.Phi, (D, D), "D, D")
        for name in ("mu0", "Phi", "m", "n0"):
            check_finite(f"NormalInverseWishart.{name}", getattr(self, name))
        if bool((self.m <= 0).any()) or bool((self.n0 <= 0).any()):
            raise ValueError(f"m and n0 must be > 0, got m={self.m.tolist()}, n0={self.n0.tolist()}")

    def posterior_cov(self, n: torch.Tensor, mean: torch.Tensor, scatter: torch.Tensor) -> torch.Tensor:
        """MAP covariance of the joint Gaussian (reference §1.3).

        Args:
            n: ``(...)`` number of points (may be 0).
            mean: ``(..., D)`` their empirical mean.
            scatter: ``(..., D, D)`` their (1/n) empirical covariance.

        Returns:
            ``(..., D, D)`` symmetric posterior covariance.
        """
        d = (mean - self.mu0).unsqueeze(-1)
        w = n * self.m / (n + self.m)
        num = n[..., None, None] * scatter + self.Phi + w[..., None, None] * (d @ d.transpose(-1, -2))
        return sym(num / (n + self.n0)[..., None, None])


@runtime_checkable
class DynamicsPrior(Protocol):
    """What :func:`fit_dynamics` needs from a prior such as :class:`~wnepo.control.DynamicsPriorGMM`."""

    def eval(self, X: torch.Tensor, U: torch.Tensor, mask: torch.Tensor | None = None) -> NormalInverseWishart:
        """Per-step prior ``(T-1, D)`` over ``[x_t; u_t; x_{t+1}]`` for the samples ``X (N, T, dX)``."""

    def initial_state(self) -> NormalInverseWishart | None:
        """Prior ``(dX,)`` over the initial state, or ``None``."""


def fit_dynamics(
    X: torch.Tensor,
    U: torch.Tensor,
    prior: NormalInverseWishart | DynamicsPrior | None = None,
    regularization: float = 1e-6,
    *,
    mask: torch.Tensor | None = None,
    initial_state_var: float = 1e-6,
) -> LinearGaussianDynamics:
    """Fits time-varying linear-Gaussian dynamics to rollouts by Eq. 11-12.

    For each step t < T-1, the joint Gaussian of y = [x_t; u_t; x_{t+1}] over the samples (its mean
    and (1/N) covariance, or the MAP covariance under ``prior``) is conditioned on z = [x_t; u_t]:
    ``Fm_t = cov(x', z) cov(z, z)⁻¹`` (Eq. 11), ``fv_t = E[x'] − Fm_t E[z]`` and the residual
    covariance ``cov_t = cov(x', x') − Fm_t cov(z, z) Fm_tᵀ`` (Eq. 12 printed with a ``+``: that is a
    sign error). ``regularization`` is added to the diagonal of cov(z, z); a step whose cov(z, z) still
    fails to factorise gets ten times more, repeatedly, with a logged warning. Row ``T-1`` is zero.
    With a prior, ``fv`` uses the empirical mean (as cbfinn/gps). The initial state gets the sample
    mean and the diagonal sample variance floored at ``initial_state_var`` (the NIW posterior of it
    when the prior provides ``initial_state()``).

    Args:
        X: ``(..., N, T, dX)`` states of N rollouts.
        U: ``(..., N, T, dU)`` actions.
        prior: ``None`` (plain regression), a :class:`NormalInverseWishart` over the D = 2dX+dU
            vector (shape ``(D,)`` shared by all steps or ``(T-1, D)`` one per step), or an object with
            ``eval(X, U, mask)`` and ``initial_state()`` such as :class:`DynamicsPriorGMM`.
        regularization: ridge added to cov(z, z).
        mask: optional ``(..., N, T)`` bool, True where sample i is valid (alive) at step t. Step t's
            fit uses the samples valid at both t and t+1; with fewer than two of them it needs a
            prior (with none at all the prior alone gives the step's dynamics).
        initial_state_var: floor of the initial-state variance.

    Returns:
        The fitted :class:`LinearGaussianDynamics` with batch shape ``...``.

    Raises:
        ValueError: on mismatched shapes, non-finite data, or too few samples without a prior.
    """
    X = as_f64("X", X)
    U = as_f64("U", U)
    if X.ndim < 3 or U.ndim < 3:
        raise ValueError(f"X must be (..., N, T, dX) and U (..., N, T, dU), got {tuple(X.shape)} and {tuple(U.shape)}")
    if X.shape[:-1] != U.shape[:-1]:
        raise ValueError(f"X (..., N, T, dX) and U (..., N, T, dU) disagree: X {tuple(X.shape)}, U {tuple(U.shape)}")
    check_finite("X", X)
    check_finite("U", U)
    N, T, dX = X.shape[-3:]
    dU = U.shape[-1]
    dZ, D = dX + dU, 2 * dX + dU
    if T < 2:
        raise ValueError(f"need at least 2 time steps to fit dynamics, got T={T}")
    mask, valid = _validity(mask, X, "(..., N, T)")

    y = torch.cat([X[..., :-1, :], U[..., :-1, :], X[..., 1:, :]], dim=-1)  # (..., N, T-1, D)
    w = valid[..., :-1] * valid[..., 1:]  # (..., N, T-1)
    n, mean, scatter = _weighted_moments(y, w)

    niw, x0_prior = _resolve_prior(prior, X, U, mask, D)
    mean, sigma = _joint_gaussian(n, mean, scatter, niw, "dynamics")

    Fm, fv, cov = _condition(sigma, mean, dX, dZ, regularization)
    Fm = torch.cat([Fm, Fm.new_zeros(*Fm.shape[:-3], 1, dX, dZ)], dim=-3)
    fv = torch.cat([fv, fv.new_zeros(*fv.shape[:-2], 1, dX)], dim=-2)
    cov = torch.cat([cov, cov.new_zeros(*cov.shape[:-3], 1, dX, dX)], dim=-3)

    x0, v0 = valid[..., 0], X[..., 0, :]
    n0 = x0.sum(-1)
    if bool((n0 == 0).any()):
        raise ValueError("no valid sample at t=0 (mask[..., :, 0] is all False)")
    x0_mean = (x0.unsqueeze(-1) * v0).sum(-2) / n0.unsqueeze(-1)
    x0_var = (x0.unsqueeze(-1) * (v0 - x0_mean.unsqueeze(-2)) ** 2).sum(-2) / n0.unsqueeze(-1)
    x0_cov = torch.diag_embed(x0_var.clamp(min=initial_state_var))
    if x0_prior is not None:
        x0_cov = x0_prior.posterior_cov(n0, x0_mean, x0_cov)
    return LinearGaussianDynamics(Fm, fv, cov, x0_mean, x0_cov)


def _resolve_prior(prior, X, U, mask, D):
    if prior is None:
        return None, None
    if isinstance(prior, NormalInverseWishart):
        niw, x0_prior = prior, None
    elif isinstance(prior, DynamicsPrior):
        if X.ndim != 3:
            raise ValueError(
                f"a {type(prior).__name__} belongs to one condition: X must be (N, T, dX), got {tuple(X.shape)}"
            )
        niw, x0_prior = prior.eval(X, U, mask), prior.initial_state()
    else:
        raise TypeError(f"prior must be None, a NormalInverseWishart or a DynamicsPrior, got {type(prior).__name__}")
    if niw.mu0.shape[-1] != D:
        raise ValueError(
            f"prior.mu0 must have shape (..., D) with D = 2dX+dU = {D} over [x_t; u_t; x_t+1], "
            f"got {tuple(niw.mu0.shape)}"
        )
    return niw, x0_prior


def _validity(mask, X, labels):
    """``(mask, valid)``: the mask as a tensor (or None) and the float64 weights ``X.shape[:-1]`` it gives (1 for
    valid); a mask of another shape raises, naming the expected one with ``labels`` (e.g. ``"(N, T)"``)."""
    if mask is None:
        return None, torch.ones(X.shape[:-1], dtype=torch.float64)
    mask = torch.as_tensor(mask)
    if mask.shape != X.shape[:-1]:
        raise ValueError(f"mask must have shape {labels} = {tuple(X.shape[:-1])}, got {tuple(mask.shape)}")
    return mask, mask.to(torch.float64)


def _weighted_moments(y, w):
    """Per-step count, weighted mean and (1/n) scatter of points ``y (..., N, S, D)`` with weights ``w (..., N, S)``.

    Returns:
        ``n (..., S)``, ``mean (..., S, D)`` and ``scatter (..., S, D, D)`` (zero where n = 0).
    """
    n = w.sum(-2)  # (..., S)
    mean = (w.unsqueeze(-1) * y).sum(-3) / n.clamp(min=1.0).unsqueeze(-1)
    centred = (y - mean.unsqueeze(-3)) * w.unsqueeze(-1).sqrt()
    scatter = torch.einsum("...nti,...ntj->...tij", centred, centred) / n.clamp(min=1.0)[..., None, None]
    return n, mean, scatter


def _joint_gaussian(n, mean, scatter, niw, what):
    """Mean and covariance of the joint Gaussian per step: empirical, or MAP under ``niw``.

    Without a prior every step needs two valid samples (``ValueError`` naming the step and ``what``
    is fitted); with one, a step without samples takes the prior's mean.
    """
    if niw is None:
        few = (n < 2).nonzero()
        if few.numel():
            t = int(few[0, -1])
            raise ValueError(
                f"cannot fit {what} at step {t} on {int(n[tuple(few[0])])} valid sample(s) without a prior; "
                "give at least 2 samples or a prior"
            )
        return mean, sym(scatter)
    mean = torch.where((n == 0).unsqueeze(-1), niw.mu0.expand_as(mean), mean)
    return mean, niw.posterior_cov(n, mean, scatter)


def _condition(sigma, mean, dX, dZ, regularization, name="fit_dynamics"):
    """Conditions the joint Gaussian ``(..., D, D)`` of [z; x'] on z (Eq. 11-12); ``name`` labels messages."""
    reg = regularization
    eye = eye_like(dZ, sigma)
    s_zz, s_zy, s_yy = sigma[..., :dZ, :dZ], sigma[..., :dZ, dZ:], sigma[..., dZ:, dZ:]
    extra = torch.zeros(sigma.shape[:-2], dtype=sigma.dtype)
    for _ in range(12):
        L, info = torch.linalg.cholesky_ex(s_zz + (reg + extra)[..., None, None] * eye)
        bad = info != 0
        if not bool(bad.any()):
            break
        extra = torch.where(bad, torch.where(extra == 0, 10 * reg + 1e-12, 10 * extra), extra)
        log.warning(
            "%s: cov(z, z) not positive definite at %d step(s); regularisation raised to %.3g",
            name,
            int(bad.sum()),
            float(extra.max()),
        )
    else:
        raise ValueError(f"{name}: cov(z, z) could not be made positive definite (is the data degenerate?)")
    G = torch.cholesky_solve(s_zy, L)  # cov(z,z)^{-1} cov(z, x')
    Fm = G.transpose(-1, -2)
    fv = mean[..., dZ:] - (Fm @ mean[..., :dZ].unsqueeze(-1)).squeeze(-1)
    W = torch.linalg.solve_triangular(L, s_zy, upper=False)
    cov = sym(s_yy - W.transpose(-1, -2) @ W)
    for label, a in (("Fm", Fm), ("fv", fv), ("cov", cov)):
        check_finite(f"{name} result {label}", a)
    return Fm, fv, cov

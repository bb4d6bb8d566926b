"""The policy's linearisation around the controller's samples, for BADMM's trajectory step (reference §3.5).

The trajectory step's cost holds −ν_t log π̂(u|x) (Eq. 15), with π̂ a time-varying linear-Gaussian
stand-in for the network: per step t, the joint Gaussian of [x_t; μ(o_t)] over the controller's samples
(the MAP covariance under a normal-inverse-Wishart prior, as :func:`~wnepo.control.fit_dynamics` does),
conditioned on x_t, gives π̂(u|x_t) = N(K_t x_t + k_t, cov_t), where cov_t is the conditional covariance
plus the policy's own, state-independent covariance (cbfinn/gps's ``pol_S += mean pol_sig``, exact
because that covariance does not depend on the state). :class:`PolicyPriorGMM` is the pooled GMM prior
over [x_t; μ_t] that makes the fit usable with a handful of samples, as
:class:`~wnepo.control.DynamicsPriorGMM` does for the dynamics; the result feeds
:class:`~wnepo.control.PolicyTerm`.

Example:
    >>> import torch
    >>> from wnepo.gps import linearize_policy
    >>> g = torch.Generator().manual_seed(0)
    >>> X = torch.randn(20, 5, 3, generator=g, dtype=torch.float64)
    >>> Kp = torch.tensor([[1.0, -2.0, 0.5]], dtype=torch.float64)
    >>> mu = X @ Kp.T + 0.3                             # the network's mean, here linear in x
    >>> K, k, cov = linearize_policy(X, mu, 0.01 * torch.eye(1, dtype=torch.float64))
    >>> K.shape, k.shape, cov.shape
    (torch.Size([5, 1, 3]), torch.Size([5, 1]), torch.Size([5, 1, 1]))
    >>> bool(torch.allclose(K, Kp.expand(5, 1, 3))), bool(torch.allclose(k, torch.tensor(0.3, dtype=torch.float64)))
    (True, True)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch

from wnepo.control._checks import as_f64, broadcast_batch, check_finite, check_trailing, eye_like, sym
from wnepo.control.dynamics import (
    NormalInverseWishart,
    _condition,
    _joint_gaussian,
    _validity,
    _weighted_moments,
)
from wnepo.control.prior import PooledGMMPrior

__all__ = ["PolicyPriorGMM", "linearize_policy"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class PolicyPriorGMM(PooledGMMPrior):
    """GMM prior on the policy's linearisation of one condition, over y = [x_t; μ_t] for every t.

    The same machinery, fields and defaults as :class:`~wnepo.control.DynamicsPriorGMM` (cbfinn/gps's
    policy prior uses the same defaults), pooled over the pairs of a state and the network's mean
    action there. ``update(X, U, mask)`` takes ``U (N, T, dU)`` = the network's mean at the samples;
    a pair is kept where ``mask`` is True. :meth:`eval` returns ``mu0 (T, dX+dU)``.

    Example:
        >>> import torch
        >>> g = torch.Generator().manual_seed(0)
        >>> X = torch.randn(10, 8, 2, generator=g, dtype=torch.float64)
        >>> prior = PolicyPriorGMM(max_clusters=3).update(X, X[..., :1] ** 2)
        >>> prior.eval(X[:3], X[:3, :, :1] ** 2).mu0.shape
        torch.Size([8, 3])
    """

    _D = "dX+dU"

    def _tuples(self, X, U, valid):
        return torch.cat([X, U], dim=-1), valid


def linearize_policy(
    X: torch.Tensor,
    policy_mean: torch.Tensor,
    policy_cov: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    prior: PolicyPriorGMM | NormalInverseWishart | None = None,
    regularization: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fits the time-varying linear-Gaussian π̂(u|x_t) = N(K_t x_t + k_t, cov_t) to the policy (reference §3.5).

    For each step t the joint Gaussian of [x_t; μ_t] over the valid samples (empirical mean and (1/n)
    covariance, or the MAP covariance under ``prior``, with the empirical mean as cbfinn/gps and
    :func:`~wnepo.control.fit_dynamics`) is conditioned on x_t: ``K_t = cov(μ, x) cov(x, x)⁻¹``,
    ``k_t = E[μ] − K_t E[x]`` and ``cov_t = cov(μ, μ) − K_t cov(x, x) K_tᵀ + policy_cov``.
    ``regularization`` is added to the diagonal of cov(x, x) (more, with a logged warning, where it
    does not factorise) and to cov_t where cov_t is not positive definite (likewise raised tenfold).

    Args:
        X: ``(N, T, dX)`` the samples' states (a leading batch of conditions ``(..., N, T, dX)`` is
            accepted without a :class:`PolicyPriorGMM`).
        policy_mean: ``(N, T, dU)`` the network's mean μ(o_t) at those samples' observations.
        policy_cov: ``(dU, dU)`` or ``(T, dU, dU)`` the policy's own state-independent covariance
            (e.g. :func:`~wnepo.gps.policy_covariance`).
        mask: optional ``(N, T)`` bool, True where sample i is valid (alive) at step t.
        prior: ``None``, a fitted :class:`PolicyPriorGMM`, or a :class:`~wnepo.control.NormalInverseWishart`
            with ``mu0 (dX+dU,)`` or ``(T, dX+dU)``.
        regularization: ridge of cov(x, x), and of cov_t where needed.

    Returns:
        ``K (T, dU, dX)``, ``k (T, dU)`` and ``cov (T, dU, dU)`` (positive definite), float64.

    Raises:
        ValueError: mismatched shapes, non-finite data, or a step with fewer than 2 valid samples and no
            prior (the message names the step).
    """
    X = as_f64("X", X)
    M = as_f64("policy_mean", policy_mean)
    if X.ndim < 3 or M.ndim < 3 or X.shape[:-1] != M.shape[:-1]:
        raise ValueError(
            f"X must be (N, T, dX) and policy_mean (N, T, dU) with the same N, T, got {tuple(X.shape)} "
            f"and {tuple(M.shape)}"
        )
    check_finite("X", X)
    check_finite("policy_mean", M)
    N, T, dX = X.shape[-3:]
    dU = M.shape[-1]
    S = as_f64("policy_cov", policy_cov)
    if S.ndim == 2:
        check_trailing("policy_cov", S, (dU, dU), "dU, dU")
    else:
        broadcast_batch(X=X.shape[:-3], policy_cov=check_trailing("policy_cov", S, (T, dU, dU), "T, dU, dU"))
    check_finite("policy_cov", S)
    if not regularization > 0:
        raise ValueError(f"regularization must be > 0, got {regularization}")
    mask, valid = _validity(mask, X, "(N, T)")

    y = torch.cat([X, M], dim=-1)  # (..., N, T, D)
    n, mean, scatter = _weighted_moments(y, valid)
    niw = _resolve_prior(prior, X, M, mask, dX + dU)
    mean, sigma = _joint_gaussian(n, mean, scatter, niw, "the policy")
    K, k, cond = _condition(sigma, mean, dX, dX, regularization, name="linearize_policy")
    cov = sym(cond + S)

    eye = eye_like(dU, cov)
    extra = torch.zeros(cov.shape[:-2], dtype=cov.dtype)
    for _ in range(12):
        _, info = torch.linalg.cholesky_ex(cov + extra[..., None, None] * eye)
        bad = info != 0
        if not bool(bad.any()):
            break
        extra = torch.where(bad, torch.where(extra == 0, regularization, 10 * extra), extra)
        log.warning(
            "linearize_policy: cov not positive definite at %d step(s); %.3g added to its diagonal",
            int(bad.sum()),
            float(extra.max()),
        )
    else:
        raise ValueError("linearize_policy: cov could not be made positive definite (is policy_cov PSD?)")
    return K, k, cov + extra[..., None, None] * eye


def _resolve_prior(prior, X, M, mask, D):
    if prior is None:
        return None
    if isinstance(prior, NormalInverseWishart):
        niw = prior
    elif callable(getattr(prior, "eval", None)):
        if X.ndim != 3:
            raise ValueError(
                f"a {type(prior).__name__} belongs to one condition: X must be (N, T, dX), got {tuple(X.shape)}"
            )
        niw = prior.eval(X, M, mask)
    else:
        raise TypeError(f"prior must be None, a NormalInverseWishart or a PolicyPriorGMM, got {type(prior).__name__}")
    if niw.mu0.shape[-1] != D:
        raise ValueError(
            f"prior.mu0 must have shape (..., D) with D = dX+dU = {D} over [x_t; u_t], got {tuple(niw.mu0.shape)}"
        )
    return niw

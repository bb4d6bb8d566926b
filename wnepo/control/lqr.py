"""LQR by dynamic programming and the KL-constrained controller update (paper §3.2.2, Eq. 13-22).

* :func:`lqr_backward` — time-varying LQR on linear-Gaussian dynamics and a quadratic cost, with
  C_t = Q_uu⁻¹ (Eq. 17-22), i.e. the maximum-entropy solution.
* :func:`forward_marginals` — Gaussian state-action marginals of a controller under the dynamics.
* :func:`kl_divergence` — E_{x_t}[KL(p_new(u|x) ‖ p_old(u|x))] per step, in closed form.
* :func:`expected_cost` — E[ℓ_t] per step under the marginals.
* :func:`lqr_step` — the update of Eq. 13-16: the cost augmented by the previous controller's
  log-likelihood scaled by η (and BADMM's policy terms of Eq. 15 when a :class:`PolicyTerm` is given),
  η found by a bracketing search in log space so that Σ_t KL meets ``kl_epsilon``.

All tensors are float64 and may carry a leading batch shape of conditions. The loops over t are the
only Python loops; each runs on the whole batch (conditions × η candidates) at once.

Example:
    >>> import torch
    >>> from wnepo.control import LinearGaussianDynamics, QuadraticCost, lqr_backward, lqr_step
    >>> T, dX, dU = 20, 2, 1
    >>> A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=torch.float64)
    >>> B = torch.tensor([[0.0], [0.1]], dtype=torch.float64)
    >>> dyn = LinearGaussianDynamics(
    ...     torch.cat([A, B], 1).expand(T, dX, dX + dU), torch.zeros(T, dX),
    ...     1e-4 * torch.eye(dX).expand(T, dX, dX), torch.tensor([1.0, 0.0]), 1e-4 * torch.eye(dX))
    >>> cost = QuadraticCost(torch.diag(torch.tensor([1.0, 0.1, 0.01])).expand(T, 3, 3),
    ...                      torch.zeros(T, 3), torch.zeros(T))
    >>> opt = lqr_backward(dyn, cost)
    >>> opt.K.shape
    torch.Size([20, 1, 2])
    >>> prev = lqr_backward(dyn, QuadraticCost(torch.eye(3).expand(T, 3, 3), torch.zeros(T, 3), torch.zeros(T)))
    >>> res = lqr_step(dyn, cost, prev, kl_epsilon=0.5)
    >>> bool(abs(res.kl - 0.5) <= 0.05), bool(1e-8 < res.eta < 1e16)
    (True, True)
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import torch

from ._checks import as_f64, broadcast_batch, check_finite, check_trailing, eye_like, precision_to_scale_tril, sym
from .controller import LinearGaussianController
from .cost import QuadraticCost
from .dynamics import LinearGaussianDynamics

__all__ = [
    "Marginals",
    "PolicyTerm",
    "LQRResult",
    "lqr_backward",
    "forward_marginals",
    "kl_divergence",
    "expected_cost",
    "lqr_step",
    "lqr_at_eta",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Marginals:
    """Gaussian marginals of z_t = [x_t; u_t] under a controller and dynamics (reference §2.4).

    Attributes:
        mean: ``(..., T, dX+dU)``.
        cov: ``(..., T, dX+dU, dX+dU)``.
        dX: state dimension (splits z).
    """

    mean: torch.Tensor
    cov: torch.Tensor
    dX: int

    @property
    def state_mean(self) -> torch.Tensor:
        """``(..., T, dX)``."""
        return self.mean[..., : self.dX]

    @property
    def state_cov(self) -> torch.Tensor:
        """``(..., T, dX, dX)``."""
        return self.cov[..., : self.dX, : self.dX]

    def __iter__(self):
        return iter((self.mean, self.cov))


@dataclass(frozen=True, eq=False)
class PolicyTerm:
    """BADMM's policy terms in the trajectory step (Eq. 9, Eq. 13-15; reference §3.4).

    The per-step cost becomes ℓ − uᵀ(λ_K x + λ_k) − ν_t log π̂(u|x) − η log p̂(u|x), divided by
    (η + ν_t), with π̂ the policy's linearisation N(K x + k, cov) around the controller's samples.

    Attributes:
        K: ``(..., T, dU, dX)`` linearised policy gains K_π.
        k: ``(..., T, dU)`` k_π.
        cov: ``(..., T, dU, dU)`` Σ_π (positive definite).
        nu: ``(..., T)`` weights ν_t >= 0.
        lambda_k: ``(..., T, dU)`` multipliers λ_t of Eq. 9; zeros when None.
        lambda_K: ``(..., T, dU, dX)`` optional multipliers of the state-dependent part; zeros when None.
    """

    K: torch.Tensor
    k: torch.Tensor
    cov: torch.Tensor
    nu: torch.Tensor
    lambda_k: torch.Tensor | None = None
    lambda_K: torch.Tensor | None = None

    def __post_init__(self):
        for name in ("K", "k", "cov", "nu", "lambda_k", "lambda_K"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, as_f64(f"PolicyTerm.{name}", v))
        T, dU, dX = self.K.shape[-3:]
        check_trailing("PolicyTerm.k", self.k, (T, dU), "T, dU")
        check_trailing("PolicyTerm.cov", self.cov, (T, dU, dU), "T, dU, dU")
        check_trailing("PolicyTerm.nu", self.nu, (T,), "T")
        if self.lambda_k is None:
            object.__setattr__(self, "lambda_k", torch.zeros_like(self.k))
        if self.lambda_K is None:
            object.__setattr__(self, "lambda_K", torch.zeros_like(self.K))
        check_trailing("PolicyTerm.lambda_k", self.lambda_k, (T, dU), "T, dU")
        check_trailing("PolicyTerm.lambda_K", self.lambda_K, (T, dU, dX), "T, dU, dX")
        for name in ("K", "k", "cov", "nu", "lambda_k", "lambda_K"):
            check_finite(f"PolicyTerm.{name}", getattr(self, name))
        if bool((self.nu < 0).any()):
            raise ValueError("PolicyTerm.nu must be >= 0")


@dataclass(frozen=True, eq=False)
class LQRResult:
    """Outcome of :func:`lqr_step`.

    Attributes:
        controller: the new :class:`LinearGaussianController` (batch shape of the inputs).
        eta: ``(...)`` the dual variable η chosen.
        kl: ``(...)`` Σ_t E[KL(p_new ‖ p_prev)] under the new controller's marginals.
        kl_per_step: ``(..., T)`` its terms.
        converged: ``(...)`` bool; True when |kl − ε| <= tolerance·ε, or when η is at its lower
            bound with kl <= ε (the constraint is inactive). False when the target cannot be met
            (η at its upper bound with kl > ε) or the search ran out of passes (kl <= ε then).
        passes: number of batched backward/forward passes the search used.
    """

    controller: LinearGaussianController
    eta: torch.Tensor
    kl: torch.Tensor
    kl_per_step: torch.Tensor
    converged: torch.Tensor
    passes: int = 0


# --------------------------------------------------------------------------------------------------
# core recursions on raw tensors


def _homogeneous_dynamics(Fm: torch.Tensor, fv: torch.Tensor, dX: int) -> torch.Tensor:
    """``(..., T, dX+1, dZ+1)`` map of [x; 1; u] to [x'; 1]."""
    batch = torch.broadcast_shapes(Fm.shape[:-3], fv.shape[:-2])
    T, dZ = Fm.shape[-3], Fm.shape[-1]
    out = Fm.new_zeros(*batch, T, dX + 1, dZ + 1)
    out[..., :dX, :dX] = Fm[..., :dX]
    out[..., :dX, dX] = fv
    out[..., :dX, dX + 1 :] = Fm[..., dX:]
    out[..., dX, dX] = 1.0
    return out


def _homogeneous_cost(C: torch.Tensor, c: torch.Tensor, dX: int) -> torch.Tensor:
    """``(..., T, dZ+1, dZ+1)`` Hessian of ½zᵀCz + cᵀz in the ordering [x; 1; u] (constant dropped)."""
    batch = torch.broadcast_shapes(C.shape[:-3], c.shape[:-2])
    T, dZ = C.shape[-3], C.shape[-1]
    out = C.new_zeros(*batch, T, dZ + 1, dZ + 1)
    out[..., :dX, :dX] = C[..., :dX, :dX]
    out[..., :dX, dX + 1 :] = C[..., :dX, dX:]
    out[..., dX + 1 :, :dX] = C[..., dX:, :dX]
    out[..., dX + 1 :, dX + 1 :] = C[..., dX:, dX:]
    out[..., :dX, dX] = c[..., :dX]
    out[..., dX, :dX] = c[..., :dX]
    out[..., dX + 1 :, dX] = c[..., dX:]
    out[..., dX, dX + 1 :] = c[..., dX:]
    return out


def _per_step(a: torch.Tensor, batch, nb: int) -> tuple[torch.Tensor, ...]:
    """Splits ``(..., T, m, n)`` into T contiguous ``(nb, m, n)`` tensors over the flattened batch."""
    a = a.expand(*batch, *a.shape[-3:]).reshape(nb, *a.shape[-3:])
    return a.transpose(0, 1).contiguous().unbind(0)


def _backward(Fh: torch.Tensor, Ch: torch.Tensor, dX: int):
    """Riccati recursion in homogeneous coordinates [x; 1; u] (Eq. 17-22).

    Args:
        Fh: ``(..., T, dX+1, dZ+1)`` from :func:`_homogeneous_dynamics` (BADMM's value rescaling
            (η + ν_{t+1}) / (η + ν_t) enters as the square root of it multiplying ``Fh[t]``).
        Ch: ``(..., T, dZ+1, dZ+1)`` from :func:`_homogeneous_cost`.

    Returns:
        K ``(..., T, dU, dX)``, k ``(..., T, dU)``, Lq ``(..., T, dU, dU)`` the lower Cholesky factor of
        Q_uu (identity where it failed), ok ``(...)`` True where every Q_uu was positive definite.
    """
    batch = torch.broadcast_shapes(Fh.shape[:-3], Ch.shape[:-3])
    nb = int(torch.Size(batch).numel())
    n, T, dU = dX + 1, Ch.shape[-3], Ch.shape[-1] - dX - 1
    # the loop runs on 3-D (nb, ., .) tensors: bmm/baddbmm avoid matmul's broadcasting overhead
    F_list = _per_step(Fh, batch, nb)
    C_list = _per_step(Ch, batch, nb)
    Ls, Ws, infos = [None] * T, [None] * T, [None] * T
    V = None
    for t in range(T - 1, -1, -1):
        if V is None:
            Q = C_list[t]
        else:
            F = F_list[t]
            Q = torch.baddbmm(C_list[t], torch.bmm(F.transpose(1, 2), V), F)
        # cholesky_ex reads only the lower triangle, so Q_uu needs no symmetrisation
        L, info = torch.linalg.cholesky_ex(Q[:, n:, n:])
        W = torch.linalg.solve_triangular(L, Q[:, n:, :n], upper=False)
        V = torch.baddbmm(Q[:, :n, :n], W.transpose(1, 2), W, alpha=-1.0)
        V = 0.5 * (V + V.transpose(1, 2))
        Ls[t], Ws[t], infos[t] = L, W, info
    L = torch.stack(Ls, dim=1)
    W = torch.stack(Ws, dim=1)
    ok_t = torch.stack(infos, dim=1) == 0
    ok = ok_t.all(-1)
    L = torch.where(ok_t[..., None, None], L, eye_like(dU, L))
    W = torch.where(ok_t[..., None, None], W, torch.zeros_like(W))
    G = -torch.linalg.solve_triangular(L.transpose(-1, -2), W, upper=True)
    K, k = G[..., :dX], G[..., dX]
    return K.reshape(*batch, T, dU, dX), k.reshape(*batch, T, dU), L.reshape(*batch, T, dU, dU), ok.reshape(batch)


def _forward(Fm, fv, dyn_cov, x0_mean, x0_cov, K, k, cov, dX):
    """State marginals (reference §2.4) via the closed loop x' = (A + BK) x + Bk + fv + noise.

    Returns:
        mx ``(..., T, dX)`` and Sx ``(..., T, dX, dX)``.
    """
    A, B = Fm[..., :dX], Fm[..., dX:]
    Acl = A + B @ K
    bcl = (B @ k.unsqueeze(-1)) + fv.unsqueeze(-1)
    Qn = B @ cov @ B.transpose(-1, -2) + dyn_cov
    batch = torch.broadcast_shapes(Acl.shape[:-3], bcl.shape[:-3], Qn.shape[:-3], x0_mean.shape[:-1], x0_cov.shape[:-2])
    nb = int(torch.Size(batch).numel())
    T = K.shape[-3]
    Acl, bcl, Qn = (_per_step(a, batch, nb) for a in (Acl, bcl, Qn))
    mu = x0_mean.expand(*batch, dX).reshape(nb, dX, 1)
    S = x0_cov.expand(*batch, dX, dX).reshape(nb, dX, dX)
    mus, Ss = [mu], [S]
    for t in range(T - 1):
        At = Acl[t]
        mu = torch.baddbmm(bcl[t], At, mu)
        S = torch.baddbmm(Qn[t], torch.bmm(At, S), At.transpose(1, 2))
        S = 0.5 * (S + S.transpose(1, 2))
        mus.append(mu)
        Ss.append(S)
    mx = torch.stack(mus, dim=1).reshape(*batch, T, dX)
    return mx, torch.stack(Ss, dim=1).reshape(*batch, T, dX, dX)


def _joint(mx, Sx, K, k, cov):
    """Marginals of [x; u] from the state marginals ``mx (..., T, dX)``, ``Sx (..., T, dX, dX)``."""
    dX = mx.shape[-1]
    mu_u = (K @ mx.unsqueeze(-1)).squeeze(-1) + k
    Sxu = Sx @ K.transpose(-1, -2)
    Suu = sym(K @ Sxu + cov)
    full = torch.broadcast_shapes(mx.shape[:-1], mu_u.shape[:-1], Sxu.shape[:-2], Suu.shape[:-2])
    mean = torch.cat([mx.expand(*full, dX), mu_u.expand(*full, -1)], dim=-1)
    Sxu = Sxu.expand(*full, *Sxu.shape[-2:])
    top = torch.cat([Sx.expand(*full, dX, dX), Sxu], dim=-1)
    bottom = torch.cat([Sxu.transpose(-1, -2), Suu.expand(*full, *Suu.shape[-2:])], dim=-1)
    return mean, torch.cat([top, bottom], dim=-2)


def _kl(Kn, kn, cov_n, logdet_n, Ko, ko, prec_o, logdet_o, mx, Sx):
    """Per-step E_x[KL(N(Kn x + kn, cov_n) ‖ N(Ko x + ko, cov_o))], x ~ N(mx, Sx) (reference §2.5)."""
    dK = Kn - Ko
    dm = (dK @ mx.unsqueeze(-1)).squeeze(-1) + (kn - ko)
    PdK = prec_o @ dK
    quad = (dm.unsqueeze(-2) @ prec_o @ dm.unsqueeze(-1)).squeeze(-1).squeeze(-1)
    tr_cov = (prec_o * cov_n).sum((-1, -2))
    tr_gain = (PdK * (dK @ Sx)).sum((-1, -2))
    dU = Kn.shape[-2]
    kl = 0.5 * (logdet_o - logdet_n - dU + tr_cov + quad + tr_gain)
    return kl.clamp(min=0.0)


def _loglik_quadratic(K, k, scale_tril):
    """−log N(u | K x + k, L Lᵀ) as ½ zᵀ M z + vᵀ z + const of z = [x; u].

    Returns:
        M ``(..., T, dZ, dZ)``, v ``(..., T, dZ)``, const ``(..., T)``.
    """
    dU = K.shape[-2]
    G = torch.linalg.solve_triangular(
        scale_tril, torch.cat([-K, eye_like(dU, K).expand(*K.shape[:-1], dU)], dim=-1), upper=False
    )
    g = torch.linalg.solve_triangular(scale_tril, k.unsqueeze(-1), upper=False)
    M = G.transpose(-1, -2) @ G
    v = -(G.transpose(-1, -2) @ g).squeeze(-1)
    half_logdet = torch.log(torch.diagonal(scale_tril, dim1=-2, dim2=-1)).sum(-1)
    const = 0.5 * (g * g).sum((-1, -2)) + half_logdet + 0.5 * dU * math.log(2 * math.pi)
    return M, v, const


# --------------------------------------------------------------------------------------------------
# public functions


def _check_pair(dynamics: LinearGaussianDynamics, cost: QuadraticCost):
    if not isinstance(dynamics, LinearGaussianDynamics):
        raise TypeError(f"dynamics must be a LinearGaussianDynamics, got {type(dynamics).__name__}")
    if not isinstance(cost, QuadraticCost):
        raise TypeError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    if cost.T != dynamics.T or cost.dZ != dynamics.dX + dynamics.dU:
        raise ValueError(
            f"cost.C has shape {tuple(cost.C.shape)} but the dynamics need (..., T, dX+dU, dX+dU) = "
            f"(..., {dynamics.T}, {dynamics.dX + dynamics.dU}, {dynamics.dX + dynamics.dU}) "
            f"(dynamics.Fm {tuple(dynamics.Fm.shape)})"
        )
    return broadcast_batch(dynamics=dynamics.batch_shape, cost=cost.C.shape[:-3])


def _check_controller(name, ctrl, dynamics):
    if not isinstance(ctrl, LinearGaussianController):
        raise TypeError(f"{name} must be a LinearGaussianController, got {type(ctrl).__name__}")
    if (ctrl.T, ctrl.dU, ctrl.dX) != (dynamics.T, dynamics.dU, dynamics.dX):
        raise ValueError(
            f"{name}.K has shape {tuple(ctrl.K.shape)} but the dynamics need (..., T, dU, dX) = "
            f"(..., {dynamics.T}, {dynamics.dU}, {dynamics.dX}) (dynamics.Fm {tuple(dynamics.Fm.shape)})"
        )


def lqr_backward(
    dynamics: LinearGaussianDynamics, cost: QuadraticCost, **controller_kwargs
) -> LinearGaussianController:
    """Time-varying LQR by dynamic programming (Eq. 17-22).

    With V_T = 0 and, backwards in t, Q_t = ℓ_t + V_{t+1}(Fm_t z + fv_t) expanded to second order
    (Eq. 18-19): K_t = −Q_uu⁻¹ Q_ux, k_t = −Q_uu⁻¹ q_u and C_t = Q_uu⁻¹ (Eq. 21), V_t by Eq. 22. Q_uu is
    factorised once by Cholesky; no matrix is inverted. The noise of the dynamics does not change the
    gains. Row T-1 of the dynamics is not used.

    Args:
        dynamics: :class:`LinearGaussianDynamics`, ``Fm (..., T, dX, dX+dU)``.
        cost: :class:`QuadraticCost`, ``C (..., T, dX+dU, dX+dU)``; batch shapes broadcast.
        **controller_kwargs: passed to :class:`LinearGaussianController` (keys, action bounds).

    Returns:
        :class:`LinearGaussianController` with ``K (..., T, dU, dX)``, ``k (..., T, dU)``,
        ``cov (..., T, dU, dU)``.

    Raises:
        ValueError: when a Q_uu is not positive definite (the cost is not convex in u there; use
            :func:`lqr_step`, which raises η until it is), or on shape mismatches.
    """
    _check_pair(dynamics, cost)
    dX = dynamics.dX
    Fh = _homogeneous_dynamics(dynamics.Fm, dynamics.fv, dX)
    K, k, L, ok = _backward(Fh, _homogeneous_cost(cost.C, cost.c, dX), dX)
    if not bool(ok.all()):
        raise ValueError(
            "lqr_backward: Q_uu is not positive definite at some step (the cost-to-go is not convex in u); "
            "lqr_step handles this by raising eta"
        )
    return _controller_from(K, k, L, **controller_kwargs)


def _controller_from(K, k, L, **kwargs) -> LinearGaussianController:
    prec = L @ L.transpose(-1, -2)
    for name, a in (("K", K), ("k", k), ("Q_uu", prec)):
        check_finite(f"LQR result {name}", a)
    cov = torch.cholesky_inverse(L)
    return LinearGaussianController(K, k, cov, scale_tril=precision_to_scale_tril(prec), **kwargs)


def forward_marginals(dynamics: LinearGaussianDynamics, controller: LinearGaussianController) -> Marginals:
    """Gaussian marginals of [x_t; u_t] when ``controller`` runs on ``dynamics`` (reference §2.4).

    x_0 ~ N(x0_mean, x0_cov); u_t | x_t ~ N(K_t x_t + k_t, cov_t); x_{t+1} by Eq. 10.

    Args:
        dynamics: ``Fm (..., T, dX, dX+dU)``.
        controller: ``K (..., T, dU, dX)``; batch shapes broadcast.

    Returns:
        :class:`Marginals` with ``mean (..., T, dX+dU)`` and ``cov (..., T, dX+dU, dX+dU)``.
    """
    _check_controller("controller", controller, dynamics)
    d = dynamics
    c = controller
    mx, Sx = _forward(d.Fm, d.fv, d.cov, d.x0_mean, d.x0_cov, c.K, c.k, c.cov, d.dX)
    mean, cov = _joint(mx, Sx, c.K, c.k, c.cov)
    check_finite("forward_marginals mean", mean)
    check_finite("forward_marginals cov", cov)
    return Marginals(mean, cov, d.dX)


def kl_divergence(new: LinearGaussianController, old: LinearGaussianController, marginals: Marginals) -> torch.Tensor:
    """Per-step expected KL E_{x_t}[KL(new(u|x_t) ‖ old(u|x_t))] under ``marginals`` (reference §2.5).

    Closed form: ½[log|C_o| − log|C_n| − dU + tr(C_o⁻¹ C_n) + Δμᵀ C_o⁻¹ Δμ + tr(ΔKᵀ C_o⁻¹ ΔK Σ_x)] with
    Δμ = ΔK μ_x + Δk; tiny negative round-off is clipped to 0.

    Args:
        new: ``K (..., T, dU, dX)``.
        old: same shapes.
        marginals: state marginals to average over (usually ``forward_marginals(dyn, new)``).

    Returns:
        ``(..., T)`` KL terms; sum over the last axis for the trajectory KL.
    """
    if (new.T, new.dU, new.dX) != (old.T, old.dU, old.dX):
        raise ValueError(f"new.K has shape {tuple(new.K.shape)}, old.K has {tuple(old.K.shape)}")
    check_trailing("marginals.mean", marginals.mean, (new.T, new.dX + new.dU), "T, dX+dU")
    return _kl(
        new.K,
        new.k,
        new.cov,
        new.log_det_cov,
        old.K,
        old.k,
        old.precision,
        old.log_det_cov,
        marginals.state_mean,
        marginals.state_cov,
    )


def expected_cost(cost: QuadraticCost, marginals: Marginals) -> torch.Tensor:
    """E[½ zᵀC_t z + c_tᵀ z + c0_t] = ½ tr(C_t Σ_t) + ½ μ_tᵀ C_t μ_t + c_tᵀ μ_t + c0_t per step.

    Returns:
        ``(..., T)`` expected costs (the Laplace estimate of reference §2.7).
    """
    mu, S = marginals.mean, marginals.cov
    check_trailing("marginals.mean", mu, (cost.T, cost.dZ), "T, dX+dU")
    quad = torch.einsum("...ti,...tij,...tj->...t", mu, cost.C, mu)
    return 0.5 * ((cost.C * S).sum((-1, -2)) + quad) + (cost.c * mu).sum(-1) + cost.c0


class _AugmentedProblem:
    """The η-independent pieces of Eq. 15's augmented cost, flattened to ``nb`` conditions."""

    def __init__(self, dynamics, cost, previous, policy):
        batch = _check_pair(dynamics, cost)
        _check_controller("previous", previous, dynamics)
        batch = broadcast_batch(problem=batch, previous=previous.batch_shape)
        if policy is not None:
            if not isinstance(policy, PolicyTerm):
                raise TypeError(f"policy must be a PolicyTerm, got {type(policy).__name__}")
            if policy.K.shape[-3:] != previous.K.shape[-3:]:
                raise ValueError(
                    f"PolicyTerm.K has shape {tuple(policy.K.shape)}, the controller's K is {tuple(previous.K.shape)}"
                )
            batch = broadcast_batch(problem=batch, policy=policy.K.shape[:-3])
        d, T, dX, dU = dynamics, dynamics.T, dynamics.dX, dynamics.dU
        nb = int(torch.Size(batch).numel())
        self.batch, self.nb, self.T, self.dX, self.dU = batch, nb, T, dX, dU
        self.policy = policy is not None

        M_p, v_p, _ = _loglik_quadratic(previous.K, previous.k, previous.scale_tril)
        C, c = cost.C, cost.c
        if policy is not None:
            lam_K, lam_k = policy.lambda_K, policy.lambda_k
            zx = torch.zeros(*lam_K.shape[:-3], T, dX, dX, dtype=C.dtype)
            zu = torch.zeros(*lam_K.shape[:-3], T, dU, dU, dtype=C.dtype)
            # −uᵀ λ_K x written symmetrically into the Hessian
            C = C - torch.cat([torch.cat([zx, lam_K.transpose(-1, -2)], -1), torch.cat([lam_K, zu], -1)], -2)
            c = c - torch.cat([torch.zeros(*lam_k.shape[:-1], dX, dtype=c.dtype), lam_k], -1)
            M_pi, v_pi, _ = _loglik_quadratic(policy.K, policy.k, torch.linalg.cholesky(sym(policy.cov)))

        def flat(a, tail):
            return a.expand(*batch, *a.shape[a.ndim - tail :]).reshape(nb, *a.shape[a.ndim - tail :])

        self.Fh = flat(_homogeneous_dynamics(d.Fm, d.fv, dX), 3)
        self.Ch = flat(_homogeneous_cost(C, c, dX), 3)
        self.Ph = flat(_homogeneous_cost(M_p, v_p, dX), 3)
        self.Fm, self.fv, self.dcov = flat(d.Fm, 3), flat(d.fv, 2), flat(d.cov, 3)
        self.x0m, self.x0c = flat(d.x0_mean, 1), flat(d.x0_cov, 2)
        self.Kp, self.kp = flat(previous.K, 3), flat(previous.k, 2)
        self.Pp, self.ldp = flat(previous.precision, 3), flat(previous.log_det_cov, 1)
        if policy is not None:
            self.Pih, self.nu = flat(_homogeneous_cost(M_pi, v_pi, dX), 3), flat(policy.nu, 1)

    def evaluate(self, log_eta: torch.Tensor):
        """Backward + forward + KL for η = 10**log_eta of shape ``(G, nb)``.

        Returns:
            K ``(G, nb, T, dU, dX)``, k, L (Cholesky factor of Q_uu), KL per step ``(G, nb, T)``
            (inf where a Q_uu was not positive definite).
        """
        dX = self.dX
        e = (10.0**log_eta)[..., None, None, None]  # (G, nb, 1, 1, 1)
        if not self.policy:
            K, k, L, ok = _backward(self.Fh, self.Ch / e + self.Ph, dX)
        else:
            nu = self.nu
            den = e[..., 0] + nu[..., None]  # (G, nb, T, 1)
            Ca = (self.Ch + e * self.Ph + nu[..., None, None] * self.Pih) / den[..., None]
            scale = torch.cat([den[..., 1:, :] / den[..., :-1, :], torch.ones_like(den[..., :1, :])], dim=-2)
            K, k, L, ok = _backward(self.Fh * scale.sqrt()[..., None], Ca, dX)
        cov = torch.cholesky_inverse(L)
        logdet = -2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        mx, Sx = _forward(self.Fm, self.fv, self.dcov, self.x0m, self.x0c, K, k, cov, dX)
        klt = _kl(K, k, cov, logdet, self.Kp, self.kp, self.Pp, self.ldp, mx, Sx)
        klt = torch.where(ok[..., None] & torch.isfinite(klt), klt, torch.full_like(klt, math.inf))
        return K, k, L, klt


def lqr_at_eta(
    dynamics: LinearGaussianDynamics,
    cost: QuadraticCost,
    previous: LinearGaussianController,
    eta: float | torch.Tensor,
    *,
    policy: PolicyTerm | None = None,
    **controller_kwargs,
) -> tuple[LinearGaussianController, torch.Tensor]:
    """The controller that minimises Eq. 14's Lagrangian at a fixed η (one step of :func:`lqr_step`).

    Args:
        dynamics: ``Fm (..., T, dX, dX+dU)``.
        cost: ``C (..., T, dX+dU, dX+dU)``.
        previous: p̂, ``K (..., T, dU, dX)``.
        eta: η > 0, scalar or ``(...)``.
        policy: optional BADMM :class:`PolicyTerm`.
        **controller_kwargs: passed to :class:`LinearGaussianController`.

    Returns:
        The controller and its KL to ``previous`` per step ``(..., T)``.

    Raises:
        ValueError: when a Q_uu is not positive definite at this η.
    """
    prob = _AugmentedProblem(dynamics, cost, previous, policy)
    e = as_f64("eta", eta).expand(prob.batch).reshape(1, prob.nb)
    if not bool((e > 0).all()):
        raise ValueError(f"eta must be > 0, got {e.flatten().tolist()}")
    K, k, L, klt = prob.evaluate(torch.log10(e))
    if not bool(torch.isfinite(klt).all()):
        raise ValueError("lqr_at_eta: Q_uu is not positive definite at this eta; raise eta")
    b, T, dX, dU = prob.batch, prob.T, prob.dX, prob.dU
    K, k, L = K.reshape(*b, T, dU, dX), k.reshape(*b, T, dU), L.reshape(*b, T, dU, dU)
    ctrl = _controller_from(K, k, L, **controller_kwargs)
    return ctrl, klt.reshape(*b, T)


def lqr_step(
    dynamics: LinearGaussianDynamics,
    cost: QuadraticCost,
    previous: LinearGaussianController,
    kl_epsilon: float | torch.Tensor,
    *,
    policy: PolicyTerm | None = None,
    eta: float | torch.Tensor = 1.0,
    min_eta: float = 1e-8,
    max_eta: float = 1e16,
    tolerance: float = 0.1,
    num_candidates: int = 1,
    max_passes: int = 50,
    **controller_kwargs,
) -> LQRResult:
    """KL-constrained controller update (Eq. 13-16) with η found by a search in log space.

    For a given η the new controller is the maximum-entropy LQR solution (:func:`lqr_backward`'s
    recursion) of the augmented per-step cost (Eq. 15, divided by η + ν_t)::

        c̃_t = (ℓ_t − uᵀ(λ_K x + λ_k) − η log p̂(u|x) − ν_t log π̂(u|x)) / (η + ν_t)

    with V_{t+1} rescaled by (η + ν_{t+1}) / (η + ν_t) (reference §3.4); without ``policy``, ν = λ = 0
    and c̃_t = ℓ_t / η − log p̂(u|x). As in cbfinn/gps one η serves all steps: the constraint is on
    the summed KL (the per-step η_t of Eq. 14 is not implemented).

    Σ_t E[KL(p ‖ p̂)] (under the new controller's marginals) decreases with η, so η is found by a
    safeguarded secant search on log KL against log η inside [min_eta, max_eta]: from the warm start
    ``eta`` it extrapolates with the observed slope (−2 at first: KL ∝ η⁻² for small steps) until the
    target is bracketed, then takes log-log secant steps, bisecting when one side stalls. With
    ``num_candidates`` > 1 each pass evaluates that many values of η as one batch (extra points fill the
    bracket). A candidate whose Q_uu is not positive definite at some step counts as "η too small", so
    η is raised until the augmented problem is convex. The search stops at the candidate closest to
    the target among those with |KL − ε| <= tolerance·ε; at η = min_eta when even the least
    constrained step has KL <= ε; at η = max_eta with a warning when the target cannot be met (KL > ε
    there); or after ``max_passes`` at the smallest η seen with KL < ε, with a warning.

    Args:
        dynamics: fitted dynamics, ``Fm (..., T, dX, dX+dU)``.
        cost: ``C (..., T, dX+dU, dX+dU)``.
        previous: the controller p̂ of the previous iteration, ``K (..., T, dU, dX)``.
        kl_epsilon: target ε (> 0) of the summed KL, scalar or ``(...)`` (cbfinn/gps: kl_step · T).
        policy: optional BADMM :class:`PolicyTerm`.
        eta: warm start, scalar or ``(...)`` (e.g. the previous result's ``eta``).
        min_eta: lower bound of η.
        max_eta: upper bound of η.
        tolerance: relative tolerance on the KL.
        num_candidates: η values per batched pass (>= 1; 1, the default, is fastest on a CPU).
        max_passes: cap on the number of passes.
        **controller_kwargs: passed to the new :class:`LinearGaussianController`.

    Returns:
        :class:`LQRResult`.

    Raises:
        ValueError: on shape mismatches or non-finite inputs, a non-positive ε, or when even
            η = max_eta gives no positive-definite Q_uu (the previous controller is degenerate).
    """
    if not (0 < min_eta < max_eta) or num_candidates < 1 or max_passes < 1 or not tolerance > 0:
        raise ValueError(
            f"need 0 < min_eta < max_eta, num_candidates >= 1, max_passes >= 1 and tolerance > 0; got "
            f"{min_eta}, {max_eta}, {num_candidates}, {max_passes}, {tolerance}"
        )
    prob = _AugmentedProblem(dynamics, cost, previous, policy)
    batch, nb, T, dX, dU = prob.batch, prob.nb, prob.T, prob.dX, prob.dU
    eps = as_f64("kl_epsilon", kl_epsilon).expand(batch).reshape(-1)
    if not bool((eps > 0).all()) or not bool(torch.isfinite(eps).all()):
        raise ValueError(f"kl_epsilon must be finite and > 0, got {eps.tolist()}")
    eta0 = as_f64("eta", eta).expand(batch).reshape(-1).clamp(min_eta, max_eta)
    evaluate = prob.evaluate

    lo_b, hi_b = math.log10(min_eta), math.log10(max_eta)
    search = _EtaSearch(eps.tolist(), torch.log10(eta0).tolist(), lo_b, hi_b, tolerance, num_candidates)
    chosen: list = [None] * nb  # (K, k, L, kl per step, log10 η) per condition
    passes = 0
    while not search.finished:
        if passes >= max_passes:
            search.give_up()
            break
        cands = search.propose()  # G lists of nb values of log10 η
        K, k, L, klt = evaluate(torch.tensor(cands, dtype=torch.float64))
        passes += 1
        for b, g in search.observe(cands, klt.sum(-1).tolist()):
            chosen[b] = (K[g, b], k[g, b], L[g, b], klt[g, b], cands[g][b])
    missing = [b for b, ch in enumerate(chosen) if ch is None]
    if missing:
        # reached only when no pass found KL <= eps before max_passes: fall back on eta = max_eta
        K, k, L, klt = evaluate(torch.full((1, nb), hi_b, dtype=torch.float64))
        passes += 1
        for b in missing:
            chosen[b] = (K[0, b], k[0, b], L[0, b], klt[0, b], hi_b)
    if any(not math.isfinite(float(ch[3].sum())) for ch in chosen):
        raise ValueError(
            "lqr_step: Q_uu is not positive definite even at eta = max_eta; the previous controller's "
            "covariance or the cost is degenerate"
        )
    for msg in search.messages:
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
        log.warning(msg)
    Ks = torch.stack([ch[0] for ch in chosen]).reshape(*batch, T, dU, dX)
    ks = torch.stack([ch[1] for ch in chosen]).reshape(*batch, T, dU)
    Ls = torch.stack([ch[2] for ch in chosen]).reshape(*batch, T, dU, dU)
    klt = torch.stack([ch[3] for ch in chosen]).reshape(*batch, T)
    etas = (10.0 ** torch.tensor([ch[4] for ch in chosen], dtype=torch.float64)).reshape(batch)
    converged = torch.tensor(search.converged, dtype=torch.bool).reshape(batch)
    controller = _controller_from(Ks, ks, Ls, **controller_kwargs)
    return LQRResult(controller, etas, klt.sum(-1), klt, converged, passes)


class _EtaSearch:
    """Safeguarded secant search on log10 η with log10 KL(η) decreasing; one bracket per condition.

    ``lo`` is the largest η seen with KL > ε (or Q_uu not PD, KL = inf), ``hi`` the smallest with
    KL <= ε. Inside a bracket the next point is the log-log secant (Illinois-safeguarded); outside
    one, an extrapolation with the slope of the two points nearest the unexplored side (−2 by
    default: KL ∝ η⁻² for small steps), 10% beyond the target and capped at 3 decades per pass.
    Extra candidates (num_candidates > 1) fill the bracket log-evenly, or spread around the estimate.
    """

    # overshooting an extrapolation a little makes the next point likely to close a bracket
    MAX_STEP, MIN_STEP, DEFAULT_SLOPE, OVERSHOOT = 3.0, 0.02, -2.0, 1.1

    def __init__(self, eps, x0, lo_bound, hi_bound, tol, G):
        self.eps, self.x0, self.lo_bound, self.hi_bound, self.tol, self.G = eps, x0, lo_bound, hi_bound, tol, G
        nb = len(eps)
        self.pts: list[list[tuple[float, float]]] = [[] for _ in range(nb)]
        self.lo: list[tuple[float, float] | None] = [None] * nb
        self.hi: list[tuple[float, float] | None] = [None] * nb
        self.side: list[list[int]] = [[] for _ in range(nb)]  # +1: the estimate landed below ε
        self.done = [False] * nb
        self.converged = [False] * nb
        self.messages: list[str] = []

    @property
    def finished(self) -> bool:
        return all(self.done)

    def propose(self) -> list[list[float]]:
        cols = []
        for b in range(len(self.eps)):
            if self.done[b]:
                x = self.hi[b][0] if self.hi[b] else self.hi_bound
                cols.append([x] * self.G)
            else:
                cols.append([min(max(x, self.lo_bound), self.hi_bound) for x in self._propose(b)])
        return [[cols[b][g] for b in range(len(cols))] for g in range(self.G)]

    def _slope(self, pts, towards_small: bool):
        """log10 KL / log10 η slope from the two finite points nearest the unexplored side."""
        fin = sorted((x, kl) for x, kl in pts if math.isfinite(kl) and kl > 0)
        if towards_small:
            fin = fin[:2]
        else:
            fin = fin[-2:]
        if len(fin) == 2 and fin[1][0] - fin[0][0] > 1e-9:
            (x1, k1), (x2, k2) = fin
            s = (math.log10(k2) - math.log10(k1)) / (x2 - x1)
            return min(max(s, -4.0), -0.25)
        return self.DEFAULT_SLOPE

    def _propose(self, b):
        G, eps, lo, hi = self.G, self.eps[b], self.lo[b], self.hi[b]
        if not self.pts[b]:
            x0 = self.x0[b]
            return [x0] + [x0 + 2.0 * (i + 1) / G * (1 if i % 2 == 0 else -1) for i in range(G - 1)]
        ye = math.log10(eps)
        if lo is not None and hi is not None:
            (xl, kl), (xh, kh) = lo, hi
            w = xh - xl
            side = self.side[b]
            if math.isfinite(kl) and kh > 0 and not (len(side) >= 2 and side[-1] == side[-2]):
                x = xl + (ye - math.log10(kl)) * w / (math.log10(kh) - math.log10(kl))
                x = min(max(x, xl + 0.1 * w), xh - 0.1 * w)
            else:
                x = xl + 0.5 * w
            extra = [xl + w * (i + 1) / G for i in range(G - 1)]
            return [x] + extra
        if lo is not None:  # every η so far too small
            xl, kl = lo
            if math.isfinite(kl):
                step = self.OVERSHOOT * (ye - math.log10(kl)) / self._slope(self.pts[b], False)
                step = min(max(step, self.MIN_STEP), self.MAX_STEP)
            else:
                step = 1.0
            x = xl + step
            if x >= self.hi_bound:
                x = self.hi_bound
            return [x] + [x + step * (i + 1) / G for i in range(G - 1)]
        xh, kh = hi  # every η so far too large (KL below target)
        if kh > 0:
            step = self.OVERSHOOT * (ye - math.log10(kh)) / self._slope(self.pts[b], True)
            step = max(min(step, -self.MIN_STEP), -self.MAX_STEP)
        else:
            step = -self.MAX_STEP
        x = xh + step
        if x <= self.lo_bound:
            x = self.lo_bound
        return [x] + [x + step * (i + 1) / G for i in range(G - 1)]

    def observe(self, cands, kls):
        """Updates the brackets; returns (condition, candidate) pairs whose results must be kept."""
        keep = []
        for b in range(len(self.eps)):
            if self.done[b]:
                continue
            eps, tol = self.eps[b], self.tol
            best, best_err, new_hi = None, math.inf, None
            for g in range(len(cands)):
                x, kl = cands[g][b], kls[g][b]
                if not math.isfinite(kl):
                    kl = math.inf
                self.pts[b].append((x, kl))
                if abs(kl - eps) <= tol * eps:
                    err = abs(math.log(kl / eps))
                    if err < best_err:
                        best, best_err = g, err
                if kl > eps:
                    if self.lo[b] is None or x > self.lo[b][0]:
                        self.lo[b] = (x, kl)
                elif self.hi[b] is None or x < self.hi[b][0]:
                    self.hi[b] = (x, kl)
                    new_hi = g
            self.side[b].append(1 if kls[0][b] <= eps else -1)
            if best is not None:
                keep.append((b, best))
                self.done[b] = self.converged[b] = True
                self.hi[b] = (cands[best][b], kls[best][b])
                continue
            if new_hi is not None:
                keep.append((b, new_hi))
            if self.hi[b] is not None and self.hi[b][0] <= self.lo_bound:
                self.done[b] = self.converged[b] = True  # constraint inactive: KL <= ε at min_eta
            elif self.lo[b] is not None and self.lo[b][0] >= self.hi_bound:
                self.done[b] = True
                keep.append((b, max(range(len(cands)), key=lambda gg: cands[gg][b])))
                self.hi[b] = self.lo[b]
                self.messages.append(
                    f"lqr_step: the KL target {eps:.4g} cannot be met: KL = {self.lo[b][1]:.4g} at "
                    f"eta = max_eta (condition {b})"
                )
            elif self.lo[b] is not None and self.hi[b] is not None and self.hi[b][0] - self.lo[b][0] < 1e-9:
                self.done[b] = True
                self._stopped(b)
        return keep

    def give_up(self):
        for b in range(len(self.eps)):
            if not self.done[b]:
                self.done[b] = True
                self._stopped(b)

    def _stopped(self, b):
        if self.hi[b] is None:
            self.messages.append(f"lqr_step: eta search found no eta with KL <= eps; using max_eta (condition {b})")
        else:
            self.messages.append(
                f"lqr_step: eta search stopped before |KL - eps| <= {self.tol} eps; using eta = "
                f"{10 ** self.hi[b][0]:.4g} with KL = {self.hi[b][1]:.4g} < eps = {self.eps[b]:.4g} (condition {b})"
            )

"""BADMM's closed forms for the imitation side of guided policy search (paper §3.2, Eq. 7-9 and 23-25).

BADMM relaxes the constraint p(u|x) = π_θ(u|x) of Eq. 7 to equal first moments with multipliers λ_t
and alternates a trajectory step, a policy step and a dual step (Eq. 9). With the controller
p(u|x) = N(μ_p = K_t x + k_t, C_t) and a state-independent policy covariance, the policy step splits
into

* the mean: per sample, minimise ν_t/2 (μ − μ_p)ᵀ C_t⁻¹ (μ − μ_p) + λ_tᵀ μ (:func:`imitation_objective`),
  whose minimiser is the regression target μ_p − C_t λ_t / ν_t (:func:`policy_targets`); the network is
  trained on the precision-weighted squared error to it (:func:`precision_weighted_loss`, Eq. 25).
  Eq. 25 as printed has no ν_t (ν = 1 there). cbfinn/gps computes μ_p − ν_t C_t λ_t instead
  (reference §3.6; ``form="cbfinn"``): with ν ~ 1e-2 the two differ by a factor ν² ~ 1e-4;
* the covariance: Σ^π = (mean_i C_i⁻¹)⁻¹ (Eq. 24, :func:`policy_covariance`), with cbfinn's entropy
  term 2·ent_reg added to the averaged precision.

The dual step (:func:`dual_step`) moves λ_t along E_π[u] − E_p[u] (Eq. 9), optionally preconditioned by
the controller's precision as cbfinn/gps does, and :func:`update_nu` adapts the weights ν_t from the
per-step KL(p ‖ π) (cbfinn/gps's ``fixed_lg_step = 3``). :func:`gaussian_kl` is the closed-form KL of
two Gaussians.

Everything is plain torch and works in any floating dtype (the inputs are promoted to a common one);
leading dimensions ``...`` are batch dimensions (samples N, or (N, T), or (M, T) for conditions).

Example:
    >>> import torch
    >>> from wnepo.gps import imitation_objective, policy_targets
    >>> mu_p = torch.tensor([[0.5, -0.2]], dtype=torch.float64)
    >>> C = torch.tensor([[[0.2, 0.05], [0.05, 0.1]]], dtype=torch.float64)
    >>> lam, nu = torch.tensor([[1.0, -2.0]], dtype=torch.float64), torch.tensor([0.5], dtype=torch.float64)
    >>> target = policy_targets(mu_p, C, lam, nu).requires_grad_()
    >>> target.detach()
    tensor([[0.3000, 0.1000]], dtype=torch.float64)
    >>> imitation_objective(target, mu_p, torch.linalg.inv(C), lam, nu).sum().backward()
    >>> bool(target.grad.abs().max() < 1e-12)
    True
"""

from __future__ import annotations

import math
from functools import reduce

import torch

__all__ = [
    "NU_SCHEDULES",
    "TARGET_FORMS",
    "dual_step",
    "gaussian_kl",
    "imitation_objective",
    "policy_covariance",
    "policy_targets",
    "precision_weighted_loss",
    "update_nu",
]

#: ``policy_targets`` forms: ``"derived"`` μ_p − C λ / ν (the minimiser), ``"cbfinn"`` μ_p − ν C λ.
TARGET_FORMS = ("derived", "cbfinn")

#: ``update_nu`` schedules: ``"constant"`` (ν unchanged) and ``"adaptive"`` (cbfinn/gps's mode 3).
NU_SCHEDULES = ("constant", "adaptive")


# --------------------------------------------------------------------------------------------------
# input checks (shared by wnepo.gps, private)


def _tensor(name: str, value) -> torch.Tensor:
    """``value`` as a floating tensor (a tensor is kept as it is; numbers and integers become float64)."""
    if isinstance(value, torch.Tensor):
        return value if value.is_floating_point() else value.to(torch.float64)
    try:
        return torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor or array of numbers, got {type(value).__name__}") from err


def _expect(name: str, tensor: torch.Tensor, shape: tuple, labels: str) -> None:
    """Raises ``ValueError`` naming ``tensor`` unless its shape is exactly ``shape`` (described by ``labels``)."""
    if tuple(tensor.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape ({labels}) = {tuple(shape)}, got {tuple(tensor.shape)}")


def _finite(name: str, tensor: torch.Tensor) -> None:
    """Raises ``ValueError`` naming ``tensor`` and its shape if it holds a NaN or an infinity."""
    bad = ~torch.isfinite(tensor.detach())
    if bool(bad.any()):
        raise ValueError(
            f"{name} {tuple(tensor.shape)} contains {int(bad.sum())} non-finite value(s) (NaN or inf)"
        )


def _positive(name: str, tensor: torch.Tensor) -> None:
    """Raises ``ValueError`` naming ``tensor`` and its shape unless all its values are > 0."""
    if bool((tensor.detach() <= 0).any()):
        raise ValueError(f"{name} {tuple(tensor.shape)} must be > 0, got min {float(tensor.min()):g}")


def _common(*tensors: torch.Tensor | None) -> list[torch.Tensor | None]:
    """The tensors cast to their promoted floating dtype and the first one's device (``None`` passes)."""
    present = [t for t in tensors if t is not None]
    dtype = reduce(torch.promote_types, (t.dtype for t in present))
    device = present[0].device
    return [None if t is None else t.to(device=device, dtype=dtype) for t in tensors]


def _scalar(name: str, value, *, positive: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or (positive and not value > 0):
        raise ValueError(f"{name} must be a finite number{' > 0' if positive else ''}, got {value}")
    return value


def _sym(a: torch.Tensor) -> torch.Tensor:
    return 0.5 * (a + a.transpose(-1, -2))


def _check_means(names, means, covs, lam, nu):
    """Validates the per-sample inputs ``(..., dU)``, ``(..., dU, dU)``, ``(..., dU)``, ``(...)``; returns them."""
    n_mean, n_mat, n_lam, n_nu = names
    mean, mat, lam, nu = (_tensor(n, v) for n, v in zip(names, (means, covs, lam, nu), strict=True))
    if mean.ndim < 1 or mean.shape[-1] == 0:
        raise ValueError(f"{n_mean} must have shape (..., dU) with dU >= 1, got {tuple(mean.shape)}")
    batch, dU = tuple(mean.shape[:-1]), mean.shape[-1]
    _expect(n_mat, mat, batch + (dU, dU), "..., dU, dU")
    _expect(n_lam, lam, batch + (dU,), "..., dU")
    _expect(n_nu, nu, batch, "...")
    for n, t in zip(names, (mean, mat, lam, nu), strict=True):
        _finite(n, t)
    _positive(n_nu, nu)
    return _common(mean, mat, lam, nu)


# --------------------------------------------------------------------------------------------------
# the policy step (Eq. 9, 23-25)


def policy_targets(
    controller_mean: torch.Tensor,
    controller_cov: torch.Tensor,
    lambda_k: torch.Tensor,
    nu: torch.Tensor,
    form: str = "derived",
) -> torch.Tensor:
    """Regression targets of the policy mean: Eq. 9's policy step, per sample.

    ``"derived"``: μ_p − C λ / ν, the minimiser of ν/2 (μ − μ_p)ᵀ C⁻¹ (μ − μ_p) + λᵀμ
    (:func:`imitation_objective`; Eq. 9 with ν_t φ_t; Eq. 25 as printed omits ν_t, i.e. ν = 1).
    ``"cbfinn"``: μ_p − ν C λ, what cbfinn/gps computes (reference §3.6). Both equal μ_p when λ = 0.

    Args:
        controller_mean: ``(N, dU)`` the controller's mean μ_p = K_t x + k_t at each sample
            (``N`` may be any leading shape, e.g. ``(N, T)``).
        controller_cov: ``(N, dU, dU)`` its covariance C_t.
        lambda_k: ``(N, dU)`` the multipliers λ_t of the samples' steps.
        nu: ``(N,)`` the weights ν_t > 0.
        form: one of :data:`TARGET_FORMS`.

    Returns:
        ``(N, dU)`` targets, in the promoted dtype of the inputs.

    Raises:
        ValueError: unknown ``form``, wrong shapes, non-finite values or ν <= 0 (naming the argument).
    """
    if form not in TARGET_FORMS:
        raise ValueError(f"form={form!r} is unknown; valid: {', '.join(TARGET_FORMS)}")
    mean, cov, lam, nu = _check_means(("controller_mean", "controller_cov", "lambda_k", "nu"),
                                      controller_mean, controller_cov, lambda_k, nu)
    shift = (cov @ lam.unsqueeze(-1)).squeeze(-1)  # C λ
    if form == "derived":
        return mean - shift / nu.unsqueeze(-1)
    return mean - nu.unsqueeze(-1) * shift


def imitation_objective(
    policy_mean: torch.Tensor,
    controller_mean: torch.Tensor,
    controller_precision: torch.Tensor,
    lambda_k: torch.Tensor,
    nu: torch.Tensor,
) -> torch.Tensor:
    """Per-sample mean part of the policy step (Eq. 9, 23): ν/2 (μ − μ_p)ᵀ P (μ − μ_p) + λᵀ μ.

    P = C⁻¹ is the controller's precision; differentiable in ``policy_mean``. Its minimiser over μ is
    :func:`policy_targets` with ``form="derived"``.

    Args:
        policy_mean: ``(N, dU)`` the policy's mean μ (``N`` may be any leading shape).
        controller_mean: ``(N, dU)`` μ_p.
        controller_precision: ``(N, dU, dU)`` P = C⁻¹.
        lambda_k: ``(N, dU)`` λ.
        nu: ``(N,)`` ν > 0.

    Returns:
        ``(N,)`` the objective per sample.
    """
    mu, nu_ = _tensor("policy_mean", policy_mean), nu
    mean, prec, lam, nu_ = _check_means(("controller_mean", "controller_precision", "lambda_k", "nu"),
                                        controller_mean, controller_precision, lambda_k, nu_)
    _expect("policy_mean", mu, tuple(mean.shape), "..., dU")
    _finite("policy_mean", mu)
    mu, mean, prec, lam, nu_ = _common(mu, mean, prec, lam, nu_)
    d = mu - mean
    quad = torch.einsum("...i,...ij,...j->...", d, prec, d)
    return 0.5 * nu_ * quad + (lam * mu).sum(-1)


def precision_weighted_loss(
    policy_mean: torch.Tensor,
    target: torch.Tensor,
    precision: torch.Tensor,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 25's regression loss: mean over the batch of w_i ½ (μ_i − target_i)ᵀ P_i (μ_i − target_i).

    Differentiable in ``policy_mean`` (the network's output); train it with Adam.

    Args:
        policy_mean: ``(N, dU)`` the policy's mean at the samples' observations.
        target: ``(N, dU)`` the targets (:func:`policy_targets`).
        precision: ``(N, dU, dU)`` the weights P_i (the controller's precision C⁻¹).
        weight: optional ``(N,)`` per-sample weights w_i (1 when ``None``).

    Returns:
        The scalar loss, in the promoted dtype of the inputs.

    Raises:
        ValueError: wrong shapes or non-finite values (naming the argument).
    """
    mu, tgt, prec = _tensor("policy_mean", policy_mean), _tensor("target", target), _tensor("precision", precision)
    w = None if weight is None else _tensor("weight", weight)
    if mu.ndim != 2:
        raise ValueError(f"policy_mean must have shape (N, dU), got {tuple(mu.shape)}")
    N, dU = mu.shape
    _expect("target", tgt, (N, dU), "N, dU")
    _expect("precision", prec, (N, dU, dU), "N, dU, dU")
    if w is not None:
        _expect("weight", w, (N,), "N")
    for name, t in (("policy_mean", mu), ("target", tgt), ("precision", prec), ("weight", w)):
        if t is not None:
            _finite(name, t)
    if N == 0:
        raise ValueError("policy_mean (0, dU): the batch is empty")
    mu, tgt, prec, w = _common(mu, tgt, prec, w)
    return _weighted_quadratic(mu, tgt, prec, w)


def _weighted_quadratic(mu, tgt, prec, w):
    """The loss of :func:`precision_weighted_loss` on checked tensors of one dtype and device."""
    d = mu - tgt
    per_sample = 0.5 * torch.einsum("ni,nij,nj->n", d, prec, d)
    if w is not None:
        per_sample = per_sample * w
    return per_sample.mean()


def policy_covariance(precisions: torch.Tensor, ent_reg: float = 0.0) -> torch.Tensor:
    """The state-independent policy covariance of Eq. 24: Σ^π = (mean_i P_i + 2·ent_reg·I)⁻¹.

    It is the exact minimiser of mean_i [tr(P_i Σ) − log|Σ|] + 2·ent_reg·tr(Σ), the covariance part of
    Eq. 23 with cbfinn/gps's entropy regulariser. cbfinn/gps keeps only the diagonal of the
    bracket (1 / diag(mean P + 2 ent_reg)); this is the dense inverse, whose diagonal is larger or equal.

    Args:
        precisions: ``(N, dU, dU)`` the controller precisions C⁻¹ at the N training samples (any
            leading shape, e.g. ``(N, T)``: the mean runs over all of it).
        ent_reg: entropy regularisation (>= 0).

    Returns:
        ``(dU, dU)`` symmetric positive definite Σ^π.

    Raises:
        ValueError: no precisions, wrong shape, non-finite values, ``ent_reg < 0``, or a mean
            precision that is not positive definite.
    """
    P = _tensor("precisions", precisions)
    if P.ndim < 3 or P.shape[-1] != P.shape[-2] or P.shape[-1] == 0:
        raise ValueError(f"precisions must have shape (N, dU, dU), got {tuple(P.shape)}")
    _finite("precisions", P)
    dU = P.shape[-1]
    P = P.reshape(-1, dU, dU)
    if P.shape[0] == 0:
        raise ValueError(f"precisions {tuple(precisions.shape)} is empty: Eq. 24 needs at least one sample")
    ent_reg = _scalar("ent_reg", ent_reg)
    if ent_reg < 0:
        raise ValueError(f"ent_reg must be >= 0, got {ent_reg}")
    A = _sym(P.mean(0)) + 2.0 * ent_reg * torch.eye(dU, dtype=P.dtype, device=P.device)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) != 0:
        raise ValueError(f"the mean of precisions {tuple(precisions.shape)} is not positive definite")
    return _sym(torch.cholesky_inverse(L))


# --------------------------------------------------------------------------------------------------
# the dual step and the weights ν (Eq. 9; reference §3.3)


def dual_step(
    lambda_k: torch.Tensor,
    nu: torch.Tensor,
    policy_action_mean: torch.Tensor,
    controller_action_mean: torch.Tensor,
    rate: float,
    precision: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 9's dual update λ_t ← λ_t + α ν_t (E_π[u] − E_p[u]).

    With ``precision`` the step is preconditioned by it, λ_t + α ν_t P_t (E_π[u] − E_p[u]), as
    cbfinn/gps does with the controller's precision C_t⁻¹ (``policy_dual_rate = 0.1``, reference §3.3).

    Args:
        lambda_k: ``(T, dU)`` the multipliers λ_t (any leading shape, e.g. ``(M, T, dU)``).
        nu: ``(T,)`` the weights ν_t > 0.
        policy_action_mean: ``(T, dU)`` E_{p(x_t) π}[u_t], the policy's mean action averaged over the
            controller's samples at step t.
        controller_action_mean: ``(T, dU)`` E_{p(x_t) p}[u_t].
        rate: the step size α.
        precision: optional ``(T, dU, dU)`` preconditioner P_t.

    Returns:
        ``(T, dU)`` the new λ.

    Raises:
        ValueError: wrong shapes, non-finite values or ν <= 0 (naming the argument).
    """
    lam, nu_ = _tensor("lambda_k", lambda_k), _tensor("nu", nu)
    e_pi, e_p = _tensor("policy_action_mean", policy_action_mean), _tensor("controller_action_mean",
                                                                         controller_action_mean)
    P = None if precision is None else _tensor("precision", precision)
    if lam.ndim < 2:
        raise ValueError(f"lambda_k must have shape (T, dU), got {tuple(lam.shape)}")
    batch, dU = tuple(lam.shape[:-1]), lam.shape[-1]
    _expect("nu", nu_, batch, "T")
    _expect("policy_action_mean", e_pi, batch + (dU,), "T, dU")
    _expect("controller_action_mean", e_p, batch + (dU,), "T, dU")
    if P is not None:
        _expect("precision", P, batch + (dU, dU), "T, dU, dU")
    for name, t in (("lambda_k", lam), ("nu", nu_), ("policy_action_mean", e_pi),
                    ("controller_action_mean", e_p), ("precision", P)):
        if t is not None:
            _finite(name, t)
    _positive("nu", nu_)
    rate = _scalar("rate", rate)
    lam, nu_, e_pi, e_p, P = _common(lam, nu_, e_pi, e_p, P)
    step = e_pi - e_p
    if P is not None:
        step = (P @ step.unsqueeze(-1)).squeeze(-1)
    return lam + rate * nu_.unsqueeze(-1) * step


def update_nu(
    nu: torch.Tensor,
    kl: torch.Tensor,
    schedule: str = "adaptive",
    increase: float = 2.0,
    decrease: float = 0.5,
    lower: float = 1.0,
    upper: float = 0.5,
    min_nu: float = 1e-6,
    max_nu: float = 1e2,
) -> torch.Tensor:
    """Updates the BADMM weights ν_t from the per-step KL(p ‖ π) (reference §3.3).

    ``"constant"`` returns ν unchanged. ``"adaptive"`` is cbfinn/gps's ``fixed_lg_step = 3``: with the
    mean m and population standard deviation s of KL over the steps, ν_t × ``decrease`` where
    KL_t < m − ``lower``·s, else ν_t × ``increase`` where KL_t >= m + ``upper``·s; then clamped to
    [``min_nu``, ``max_nu``]. As in cbfinn/gps, a KL constant over the steps (s = 0) increases every ν_t.

    Args:
        nu: ``(T,)`` current weights ν_t > 0 (any leading shape; the statistics run over the last axis).
        kl: ``(T,)`` KL(p ‖ π) per step.
        schedule: one of :data:`NU_SCHEDULES`.
        increase: factor (> 0) for the steps with large KL.
        decrease: factor (> 0) for the steps with small KL.
        lower: threshold of the decrease, in standard deviations below the mean.
        upper: threshold of the increase, in standard deviations above the mean.
        min_nu: lower clamp (> 0).
        max_nu: upper clamp (>= ``min_nu``).

    Returns:
        ``(T,)`` the new ν.

    Example:
        >>> import torch
        >>> update_nu(torch.ones(5), torch.tensor([0.0, 2.0, 2.0, 2.0, 4.0]))
        tensor([0.5000, 1.0000, 1.0000, 1.0000, 2.0000])
    """
    if schedule not in NU_SCHEDULES:
        raise ValueError(f"schedule={schedule!r} is unknown; valid: {', '.join(NU_SCHEDULES)}")
    nu_, kl_ = _tensor("nu", nu), _tensor("kl", kl)
    if nu_.ndim < 1 or nu_.shape[-1] == 0:
        raise ValueError(f"nu must have shape (T,) with T >= 1, got {tuple(nu_.shape)}")
    _expect("kl", kl_, tuple(nu_.shape), "T")
    _finite("nu", nu_)
    _finite("kl", kl_)
    _positive("nu", nu_)
    increase = _scalar("increase", increase, positive=True)
    decrease = _scalar("decrease", decrease, positive=True)
    lower, upper = _scalar("lower", lower), _scalar("upper", upper)
    min_nu = _scalar("min_nu", min_nu, positive=True)
    max_nu = _scalar("max_nu", max_nu, positive=True)
    if max_nu < min_nu:
        raise ValueError(f"need min_nu <= max_nu, got min_nu={min_nu}, max_nu={max_nu}")
    if schedule == "constant":
        return nu_.clone()
    nu_, kl_ = _common(nu_, kl_)
    m = kl_.mean(-1, keepdim=True)
    s = kl_.std(-1, correction=0, keepdim=True)
    small = kl_ < m - lower * s
    large = (kl_ >= m + upper * s) & ~small
    factor = torch.where(small, decrease, torch.where(large, increase, 1.0)).to(nu_.dtype)
    return (nu_ * factor).clamp(min_nu, max_nu)


def gaussian_kl(mean_p: torch.Tensor, cov_p: torch.Tensor, mean_q: torch.Tensor, cov_q: torch.Tensor) -> torch.Tensor:
    """KL(N(mean_p, cov_p) ‖ N(mean_q, cov_q)) in closed form, via Cholesky factors.

    ½ [tr(Σ_q⁻¹ Σ_p) + (μ_q − μ_p)ᵀ Σ_q⁻¹ (μ_q − μ_p) − d + log|Σ_q| − log|Σ_p|].

    Args:
        mean_p: ``(..., d)``.
        cov_p: ``(..., d, d)`` positive definite.
        mean_q: ``(..., d)``.
        cov_q: ``(..., d, d)`` positive definite. The leading shapes broadcast (e.g. ``cov_q (d, d)``).

    Returns:
        ``(...)`` the KL per batch element (>= 0 up to round-off).

    Raises:
        ValueError: wrong or non-broadcasting shapes, non-finite values, or a covariance that is not
            positive definite (naming it).

    Example:
        >>> import torch
        >>> float(gaussian_kl(torch.zeros(1), torch.eye(1), torch.ones(1), torch.eye(1)))
        0.5
    """
    names = ("mean_p", "cov_p", "mean_q", "cov_q")
    mp, cp, mq, cq = (_tensor(n, v) for n, v in zip(names, (mean_p, cov_p, mean_q, cov_q), strict=True))
    if mp.ndim < 1 or mp.shape[-1] == 0:
        raise ValueError(f"mean_p must have shape (..., d) with d >= 1, got {tuple(mp.shape)}")
    d = mp.shape[-1]
    for n, t, k in (("cov_p", cp, 2), ("mean_q", mq, 1), ("cov_q", cq, 2)):
        if t.ndim < k or tuple(t.shape[-k:]) != (d,) * k:
            labels = "..., d" if k == 1 else "..., d, d"
            raise ValueError(f"{n} must have shape ({labels}) with d = {d}, got {tuple(t.shape)}")
    try:
        batch = torch.broadcast_shapes(mp.shape[:-1], cp.shape[:-2], mq.shape[:-1], cq.shape[:-2])
    except RuntimeError as err:
        desc = ", ".join(f"{n} {tuple(t.shape)}" for n, t in zip(names, (mp, cp, mq, cq), strict=True))
        raise ValueError(f"the batch dimensions do not broadcast: {desc}") from err
    for n, t in zip(names, (mp, cp, mq, cq), strict=True):
        _finite(n, t)
    mp, cp, mq, cq = _common(mp, cp, mq, cq)
    factors = []
    for n, c in (("cov_p", cp), ("cov_q", cq)):
        L, info = torch.linalg.cholesky_ex(_sym(c))
        if bool((info != 0).any()):
            raise ValueError(f"{n} {tuple(c.shape)} is not positive definite")
        factors.append(L)
    Lp, Lq = (L.expand(*batch, d, d) for L in factors)
    M = torch.linalg.solve_triangular(Lq, Lp, upper=False)  # Lq⁻¹ Lp: tr(Σq⁻¹ Σp) = ‖M‖²
    diff = (mq - mp).expand(*batch, d).unsqueeze(-1)
    z = torch.linalg.solve_triangular(Lq, diff, upper=False)
    logdet_q = 2.0 * torch.log(torch.diagonal(Lq, dim1=-2, dim2=-1)).sum(-1)
    logdet_p = 2.0 * torch.log(torch.diagonal(Lp, dim1=-2, dim2=-1)).sum(-1)
    return 0.5 * (M.square().sum((-2, -1)) + z.square().sum((-2, -1)) - d + logdet_q - logdet_p)

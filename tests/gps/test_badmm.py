"""BADMM's closed forms (Eq. 9, 24, 25) against independent oracles: autograd, a numerical minimiser,
hand-computed numbers, Monte Carlo and torch.distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from wnepo.gps import (
    NU_SCHEDULES,
    TARGET_FORMS,
    dual_step,
    gaussian_kl,
    imitation_objective,
    policy_covariance,
    policy_targets,
    precision_weighted_loss,
    update_nu,
)

F64 = torch.float64
SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def gen(seed):
    return torch.Generator().manual_seed(seed)


def randn(g, *shape):
    return torch.randn(*shape, generator=g, dtype=F64)


def spd(g, *lead_n, floor=0.1):
    *lead, n = lead_n
    a = randn(g, *lead, n, n)
    return a @ a.transpose(-1, -2) / n + floor * torch.eye(n, dtype=F64)


def problem(seed, N, dU, log_nu):
    g = gen(seed)
    mu_p, C, lam = randn(g, N, dU), spd(g, N, dU), randn(g, N, dU)
    nu = torch.full((N,), 10.0**log_nu, dtype=F64) * torch.exp(0.3 * randn(g, N))
    return mu_p, C, lam, nu


def objective_gradient(mu, mu_p, C, lam, nu):
    mu = mu.detach().clone().requires_grad_()
    imitation_objective(mu, mu_p, torch.linalg.inv(C), lam, nu).sum().backward()
    return mu.grad


# --------------------------------------------------------------------------------------------------
# policy targets


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    N=st.integers(1, 5),
    dU=st.integers(1, 4),
    log_nu=st.floats(-3.0, 2.0),
)
def test_derived_target_zeroes_the_objective_gradient(seed, N, dU, log_nu):
    mu_p, C, lam, nu = problem(seed, N, dU, log_nu)
    target = policy_targets(mu_p, C, lam, nu, form="derived")
    grad = objective_gradient(target, mu_p, C, lam, nu)
    # the gradient is ν P (μ − μ_p) + λ; round-off of the solve is ~ eps · cond(C) · |λ|
    cond = torch.linalg.cond(C).max()
    assert grad.abs().max() <= 1e-12 * cond * (1 + lam.abs().max())
    # and it is a minimum: any move increases the objective (P is positive definite)
    P = torch.linalg.inv(C)
    base = imitation_objective(target, mu_p, P, lam, nu)
    moved = imitation_objective(target + 1e-3 * randn(gen(seed + 1), N, dU), mu_p, P, lam, nu)
    assert bool((moved >= base - 1e-12).all())


@pytest.mark.parametrize("nu_value", [0.01, 0.5, 3.0])
def test_cbfinn_target_leaves_the_gradient_one_minus_nu_squared_lambda(nu_value):
    """At μ_p − ν C λ the gradient ν P (−ν C λ) + λ is (1 − ν²) λ: nonzero for λ ≠ 0 and ν ≠ 1."""
    mu_p, C, lam, _ = problem(3, 4, 3, 0.0)
    nu = torch.full((4,), nu_value, dtype=F64)
    target = policy_targets(mu_p, C, lam, nu, form="cbfinn")
    torch.testing.assert_close(target, mu_p - nu_value * (C @ lam.unsqueeze(-1)).squeeze(-1))
    grad = objective_gradient(target, mu_p, C, lam, nu)
    torch.testing.assert_close(grad, (1 - nu_value**2) * lam, atol=1e-10, rtol=1e-9)
    assert grad.abs().max() > 0.1 * (1 - nu_value**2) * lam.abs().max()


def test_forms_agree_without_multipliers_or_at_unit_weight():
    mu_p, C, lam, nu = problem(4, 6, 2, -1.0)
    zero = torch.zeros_like(lam)
    for form in TARGET_FORMS:
        assert torch.equal(policy_targets(mu_p, C, zero, nu, form=form), mu_p)
    one = torch.ones_like(nu)
    derived, cbfinn = (policy_targets(mu_p, C, lam, one, form) for form in TARGET_FORMS)
    torch.testing.assert_close(derived, cbfinn)


def test_targets_accept_a_sample_and_time_batch_and_float32():
    mu_p, C, lam, nu = problem(5, 12, 2, -1.0)
    flat = policy_targets(mu_p, C, lam, nu)
    batched = policy_targets(mu_p.reshape(3, 4, 2), C.reshape(3, 4, 2, 2), lam.reshape(3, 4, 2), nu.reshape(3, 4))
    torch.testing.assert_close(batched.reshape(12, 2), flat)
    f32 = policy_targets(mu_p.float(), C.float(), lam.float(), nu.float())
    assert f32.dtype == torch.float32
    torch.testing.assert_close(f32.double(), flat, atol=1e-4, rtol=1e-4)


def test_bad_inputs_are_named_with_their_shape():
    mu_p, C, lam, nu = problem(6, 5, 2, 0.0)
    with pytest.raises(ValueError, match=r"form='typo' is unknown; valid: derived, cbfinn"):
        policy_targets(mu_p, C, lam, nu, form="typo")
    with pytest.raises(ValueError, match=r"controller_cov must have shape .* got \(5, 3, 3\)"):
        policy_targets(mu_p, torch.eye(3, dtype=F64).expand(5, 3, 3), lam, nu)
    with pytest.raises(ValueError, match=r"nu must have shape .* got \(4,\)"):
        policy_targets(mu_p, C, lam, nu[:4])
    with pytest.raises(ValueError, match=r"nu \(5,\) must be > 0"):
        policy_targets(mu_p, C, lam, torch.zeros(5, dtype=F64))
    bad = lam.clone()
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"lambda_k \(5, 2\) contains 1 non-finite"):
        policy_targets(mu_p, C, bad, nu)
    with pytest.raises(ValueError, match=r"policy_mean must have shape .* got \(5, 3\)"):
        imitation_objective(torch.zeros(5, 3), mu_p, C, lam, nu)
    with pytest.raises(ValueError, match=r"precision must have shape \(N, dU, dU\)"):
        precision_weighted_loss(mu_p, mu_p, C[:, :1, :1])
    with pytest.raises(ValueError, match=r"weight must have shape \(N\) = \(5,\), got \(6,\)"):
        precision_weighted_loss(mu_p, mu_p, C, torch.ones(6))


# --------------------------------------------------------------------------------------------------
# the regression loss (Eq. 25)


def test_precision_weighted_loss_matches_an_explicit_sum_and_is_differentiable():
    g = gen(7)
    mu, tgt, P, w = randn(g, 6, 3), randn(g, 6, 3), spd(g, 6, 3), torch.rand(6, generator=g, dtype=F64)
    expected = sum(0.5 * w[i] * (mu[i] - tgt[i]) @ P[i] @ (mu[i] - tgt[i]) for i in range(6)) / 6
    torch.testing.assert_close(precision_weighted_loss(mu, tgt, P, w), expected)
    unweighted = sum(0.5 * (mu[i] - tgt[i]) @ P[i] @ (mu[i] - tgt[i]) for i in range(6)) / 6
    torch.testing.assert_close(precision_weighted_loss(mu, tgt, P), unweighted)
    # its gradient in μ is w P (μ − target) / N, and it is zero at the target
    m = mu.clone().requires_grad_()
    precision_weighted_loss(m, tgt, P, w).backward()
    torch.testing.assert_close(m.grad, (w[:, None] * (P @ (mu - tgt).unsqueeze(-1)).squeeze(-1)) / 6)
    assert float(precision_weighted_loss(tgt, tgt, P)) == 0.0
    # a float32 network output against float64 targets works
    assert precision_weighted_loss(mu.float(), tgt, P).dtype == F64


# --------------------------------------------------------------------------------------------------
# the policy covariance (Eq. 24)


def numerical_minimiser(P, ent_reg):
    """Minimises mean_i tr(P_i Σ) − log|Σ| + 2 ent_reg tr(Σ) over Σ = L Lᵀ (log-diagonal L) with L-BFGS."""
    dU = P.shape[-1]
    rows, cols = torch.tril_indices(dU, dU)
    Pm = P.mean(0)

    def sigma(theta):
        L = torch.zeros(dU, dU, dtype=F64)
        L[rows, cols] = theta
        L = L - torch.diag(torch.diagonal(L)) + torch.diag(torch.exp(torch.diagonal(L)))
        return L @ L.T, 2 * torch.diagonal(L).log().sum()

    def f(x):
        theta = torch.tensor(x, dtype=F64, requires_grad=True)
        S, logdet = sigma(theta)
        value = torch.trace(Pm @ S) - logdet + 2 * ent_reg * torch.trace(S)
        value.backward()
        return float(value.detach()), theta.grad.numpy().copy()

    res = minimize(f, np.zeros(len(rows)), jac=True, method="L-BFGS-B", options={"gtol": 1e-13, "ftol": 1e-15,
                                                                                "maxiter": 1000})
    return sigma(torch.tensor(res.x, dtype=F64))[0]


@pytest.mark.parametrize("ent_reg", [0.0, 0.3])
def test_policy_covariance_is_the_minimiser_of_eq_23s_covariance_terms(ent_reg):
    g = gen(8)
    P = torch.linalg.inv(spd(g, 40, 3, floor=0.2))  # controller precisions C⁻¹
    closed = policy_covariance(P, ent_reg=ent_reg)
    assert closed.shape == (3, 3) and torch.equal(closed, closed.T)
    torch.testing.assert_close(closed, numerical_minimiser(P, ent_reg), atol=1e-5, rtol=0)


def test_policy_covariance_averages_every_leading_dimension_and_rejects_empty_input():
    g = gen(9)
    P = torch.linalg.inv(spd(g, 5, 4, 2))
    torch.testing.assert_close(policy_covariance(P), policy_covariance(P.reshape(20, 2, 2)))
    torch.testing.assert_close(policy_covariance(P[:1, :1]), torch.linalg.inv(P[0, 0]))
    with pytest.raises(ValueError, match="empty"):
        policy_covariance(torch.zeros(0, 2, 2))
    with pytest.raises(ValueError, match="ent_reg must be >= 0"):
        policy_covariance(P, ent_reg=-1.0)
    with pytest.raises(ValueError, match="not positive definite"):
        policy_covariance(-P)


# --------------------------------------------------------------------------------------------------
# the dual step (Eq. 9)

LAM = torch.tensor([[1.0, -1.0], [0.0, 2.0]], dtype=F64)
NU = torch.tensor([0.5, 2.0], dtype=F64)
E_PI = torch.tensor([[0.3, 0.1], [1.0, 1.0]], dtype=F64)
E_P = torch.tensor([[0.1, 0.2], [0.0, 1.5]], dtype=F64)


def test_dual_step_moves_lambda_along_the_mean_action_gap():
    new = dual_step(LAM, NU, E_PI, E_P, rate=0.1)
    # t=0: λ + 0.1·0.5·(0.2, −0.1); t=1: λ + 0.1·2·(1, −0.5)
    torch.testing.assert_close(new, torch.tensor([[1.01, -1.005], [0.2, 1.9]], dtype=F64))
    move, gap = new - LAM, E_PI - E_P
    cosine = (move * gap).sum(-1) / (move.norm(dim=-1) * gap.norm(dim=-1))
    torch.testing.assert_close(cosine, torch.ones(2, dtype=F64))
    assert torch.equal(dual_step(LAM, NU, E_P, E_P, rate=0.1), LAM)  # no gap, no move


def test_preconditioned_dual_step_moves_lambda_along_p_times_the_gap():
    P = torch.tensor([[[2.0, 0.0], [0.0, 1.0]], [[1.0, 0.5], [0.5, 1.0]]], dtype=F64)
    new = dual_step(LAM, NU, E_PI, E_P, rate=0.1, precision=P)
    # t=0: P (0.2, −0.1) = (0.4, −0.1); t=1: P (1, −0.5) = (0.75, 0)
    torch.testing.assert_close(new, torch.tensor([[1.02, -1.005], [0.15, 2.0]], dtype=F64))
    with pytest.raises(ValueError, match=r"precision must have shape \(T, dU, dU\) = \(2, 2, 2\), got \(2, 2\)"):
        dual_step(LAM, NU, E_PI, E_P, rate=0.1, precision=P[0])
    with pytest.raises(ValueError, match=r"nu \(2,\) must be > 0"):
        dual_step(LAM, -NU, E_PI, E_P, rate=0.1)


# --------------------------------------------------------------------------------------------------
# the weights ν (cbfinn/gps mode 3)


def test_update_nu_adaptive_on_a_hand_made_kl_vector():
    kl = torch.tensor([0.0, 2.0, 2.0, 2.0, 4.0], dtype=F64)  # mean 2, population std √1.6 ≈ 1.265
    nu = torch.tensor([1.0, 0.1, 1.0, 10.0, 1.0], dtype=F64)
    # decrease below 2 − 1.265, increase at or above 2 + 0.632
    torch.testing.assert_close(update_nu(nu, kl), torch.tensor([0.5, 0.1, 1.0, 10.0, 2.0], dtype=F64))
    # upper = 0: every KL at or above the mean increases
    torch.testing.assert_close(update_nu(nu, kl, upper=0.0), torch.tensor([0.5, 0.2, 2.0, 20.0, 2.0], dtype=F64))
    # lower = 2 puts the threshold below every KL: only the increase remains
    torch.testing.assert_close(update_nu(nu, kl, lower=2.0), torch.tensor([1.0, 0.1, 1.0, 10.0, 2.0], dtype=F64))
    # clamped to [min_nu, max_nu]
    edge = torch.tensor([1.5e-6, 1.0, 1.0, 1.0, 80.0], dtype=F64)
    torch.testing.assert_close(update_nu(edge, kl), torch.tensor([1e-6, 1.0, 1.0, 1.0, 100.0], dtype=F64))
    # rows of a (M, T) batch are independent
    both = update_nu(torch.stack([nu, nu]), torch.stack([kl, kl.flip(0)]))
    torch.testing.assert_close(both[0], update_nu(nu, kl))
    torch.testing.assert_close(both[1], update_nu(nu, kl.flip(0)))


def test_update_nu_constant_and_bad_arguments():
    nu, kl = torch.tensor([0.3, 2.0]), torch.tensor([5.0, 0.0])
    assert NU_SCHEDULES == ("constant", "adaptive")
    assert torch.equal(update_nu(nu, kl, schedule="constant"), nu)
    with pytest.raises(ValueError, match="schedule='fixed' is unknown; valid: constant, adaptive"):
        update_nu(nu, kl, schedule="fixed")
    with pytest.raises(ValueError, match=r"kl must have shape \(T\) = \(2,\), got \(3,\)"):
        update_nu(nu, torch.zeros(3))
    with pytest.raises(ValueError, match="min_nu <= max_nu"):
        update_nu(nu, kl, min_nu=1.0, max_nu=0.5)


# --------------------------------------------------------------------------------------------------
# Gaussian KL


def test_gaussian_kl_matches_monte_carlo():
    g = gen(10)
    d = 3
    mp, mq = randn(g, d), randn(g, d)
    cp, cq = spd(g, d, floor=0.3), spd(g, d, floor=0.3)
    p = torch.distributions.MultivariateNormal(mp, cp)
    q = torch.distributions.MultivariateNormal(mq, cq)
    x = mp + randn(g, 100_000, d) @ torch.linalg.cholesky(cp).T  # samples of p
    ratio = p.log_prob(x) - q.log_prob(x)
    mc, se = float(ratio.mean()), float(ratio.std() / math.sqrt(x.shape[0]))
    kl = float(gaussian_kl(mp, cp, mq, cq))
    assert abs(kl - mc) < 3 * se, (kl, mc, se)


def test_gaussian_kl_matches_torch_distributions_batched_and_broadcast():
    g = gen(11)
    B, d = (4, 5), 2
    mp, cp, mq = randn(g, *B, d), spd(g, *B, d), randn(g, *B, d)
    cq = spd(g, d)  # one covariance for the whole batch
    ours = gaussian_kl(mp, cp, mq, cq)
    ref = torch.distributions.kl_divergence(
        torch.distributions.MultivariateNormal(mp, cp), torch.distributions.MultivariateNormal(mq, cq.expand(*B, d, d))
    )
    assert ours.shape == B
    torch.testing.assert_close(ours, ref, atol=1e-12, rtol=1e-10)
    torch.testing.assert_close(gaussian_kl(mp, cp, mp, cp), torch.zeros(B, dtype=F64), atol=1e-12, rtol=0)
    assert bool((ours > 0).all())
    with pytest.raises(ValueError, match=r"cov_q \(2, 2\) is not positive definite"):
        gaussian_kl(mp, cp, mq, -cq)
    with pytest.raises(ValueError, match=r"cov_p must have shape \(\.\.\., d, d\) with d = 2, got \(4, 5, 3, 3\)"):
        gaussian_kl(mp, spd(g, *B, 3), mq, cq)
    with pytest.raises(ValueError, match="do not broadcast"):
        gaussian_kl(mp, cp, mq[:3], cq)

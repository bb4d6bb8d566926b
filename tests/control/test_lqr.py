"""LQR, marginals, KL and the KL-constrained step against independent oracles (reference §6.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import torch

from wnepo.control import (
    LinearGaussianController,
    LinearGaussianDynamics,
    PolicyTerm,
    QuadraticCost,
    expected_cost,
    forward_marginals,
    kl_divergence,
    lqr_at_eta,
    lqr_backward,
    lqr_step,
)

from ._systems import F64, gen, randn, random_controller, random_cost, random_dynamics, rollout, spd


def lti(g, T, dX, dU):
    A = torch.eye(dX, dtype=F64) + 0.2 * randn(g, dX, dX)  # not necessarily stable: DARE still applies
    B = randn(g, dX, dU)
    Q = spd(g, dX, 1.0, 0.1)
    R = spd(g, dU, 1.0, 0.1)
    dyn = LinearGaussianDynamics(
        torch.cat([A, B], 1).expand(T, dX, dX + dU),
        torch.zeros(T, dX, dtype=F64),
        0.01 * torch.eye(dX, dtype=F64).expand(T, dX, dX),
        torch.zeros(dX, dtype=F64),
        torch.eye(dX, dtype=F64),
    )
    cost = QuadraticCost(torch.block_diag(Q, R).expand(T, dX + dU, dX + dU), torch.zeros(T, dX + dU), torch.zeros(T))
    return A, B, Q, R, dyn, cost


def test_lqr_backward_long_horizon_matches_discrete_riccati():
    A, B, Q, R, dyn, cost = lti(gen(0), 400, 4, 2)
    ctrl = lqr_backward(dyn, cost)
    a, b, q, r = (m.numpy() for m in (A, B, Q, R))
    P = scipy.linalg.solve_discrete_are(a, b, q, r)
    S = r + b.T @ P @ b
    K_dare = -np.linalg.solve(S, b.T @ P @ a)
    np.testing.assert_allclose(ctrl.K[0].numpy(), K_dare, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ctrl.cov[0].numpy(), np.linalg.inv(S), rtol=0, atol=1e-8)
    np.testing.assert_allclose(ctrl.k[0].numpy(), 0.0, atol=1e-12)
    # the last step has no future: K = -R^-1 * 0 (no cross term), cov = R^-1
    np.testing.assert_allclose(ctrl.cov[-1].numpy(), np.linalg.inv(r), atol=1e-12)


def brute_force_open_loop(dyn, cost, x0):
    """Minimises Σ_t ℓ_t over the stacked action sequence by one linear solve (deterministic system)."""
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    Fm, fv = dyn.Fm.numpy(), dyn.fv.numpy()
    # x_t = Phi_t x0 + G_t U + h_t as affine maps of U (T*dU)
    n = T * dU
    Mx, hx = np.zeros((dX, n)), x0.numpy().copy()
    H, h = np.zeros((n, n)), np.zeros(n)
    for t in range(T):
        Mu = np.zeros((dU, n))
        Mu[:, t * dU : (t + 1) * dU] = np.eye(dU)
        Mz = np.vstack([Mx, Mu])
        hz = np.concatenate([hx, np.zeros(dU)])
        C, c = cost.C[t].numpy(), cost.c[t].numpy()
        H += Mz.T @ C @ Mz
        h += Mz.T @ (C @ hz + c)
        A, B = Fm[t, :, :dX], Fm[t, :, dX:]
        Mx, hx = A @ Mx + B @ Mu, A @ hx + fv[t]
    return np.linalg.solve(H, -h).reshape(T, dU)


def test_finite_horizon_lqr_equals_brute_force_solve():
    g = gen(1)
    T, dX, dU = 7, 3, 2
    dyn = random_dynamics(g, T, dX, dU)
    cost = random_cost(g, T, dX, dU)
    ctrl = lqr_backward(dyn, cost)
    x = dyn.x0_mean
    U_lqr = []
    for t in range(T):
        u = ctrl.K[t] @ x + ctrl.k[t]
        U_lqr.append(u)
        x = dyn.Fm[t] @ torch.cat([x, u]) + dyn.fv[t]
    U_bf = brute_force_open_loop(dyn, cost, dyn.x0_mean)
    np.testing.assert_allclose(torch.stack(U_lqr).numpy(), U_bf, rtol=0, atol=1e-9)


def test_forward_marginals_and_expected_cost_match_monte_carlo():
    g = gen(2)
    T, dX, dU = 5, 3, 2
    dyn = random_dynamics(g, T, dX, dU, noise=0.05)
    ctrl = random_controller(g, T, dX, dU)
    cost = random_cost(g, T, dX, dU)
    m = forward_marginals(dyn, ctrl)
    n = 200_000
    X, U = rollout(dyn, ctrl, n, g)
    Z = torch.cat([X, U], -1)
    mc_mean = Z.mean(0)
    mc_cov = torch.einsum("nti,ntj->tij", Z - mc_mean, Z - mc_mean) / (n - 1)
    sd = torch.sqrt(torch.diagonal(m.cov, dim1=-2, dim2=-1))
    assert ((mc_mean - m.mean).abs() / sd).max() < 5 / math.sqrt(n) * 1.5
    scale = sd.unsqueeze(-1) * sd.unsqueeze(-2)
    assert ((mc_cov - m.cov).abs() / scale).max() < 0.02
    mc_cost = cost(X, U).mean(0)
    np.testing.assert_allclose(expected_cost(cost, m).numpy(), mc_cost.numpy(), rtol=0.02, atol=0.02)


def test_kl_divergence_matches_monte_carlo_and_is_zero_on_itself():
    g = gen(3)
    T, dX, dU = 4, 3, 2
    dyn = random_dynamics(g, T, dX, dU, noise=0.05)
    new = random_controller(g, T, dX, dU)
    old = random_controller(g, T, dX, dU)
    m = forward_marginals(dyn, new)
    kl = kl_divergence(new, old, m)
    n = 200_000
    X, U = rollout(dyn, new, n, g)
    t = torch.arange(T).expand(n, T)
    lr = new.log_prob(U, X, t) - old.log_prob(U, X, t)
    mc, se = lr.mean(0), lr.std(0) / math.sqrt(n)
    assert torch.all((mc - kl).abs() < 5 * se + 1e-3), (mc, kl, se)
    assert torch.all(kl > 0)
    assert kl_divergence(new, new, m).abs().max() < 1e-12


def problem(seed, T=30, dX=4, dU=2):
    g = gen(seed)
    dyn = random_dynamics(g, T, dX, dU)
    cost = random_cost(g, T, dX, dU)
    prev = random_controller(g, T, dX, dU, gain=0.1, var=1.0)
    return dyn, cost, prev


@pytest.mark.parametrize("eps", [0.3, 3.0, 30.0])
@pytest.mark.parametrize("eta0", [1.0, 1e5])
@pytest.mark.parametrize("candidates", [1, 4])
def test_lqr_step_meets_kl_target_with_eta_inside_bounds(eps, eta0, candidates):
    dyn, cost, prev = problem(4)
    res = lqr_step(dyn, cost, prev, eps, eta=eta0, num_candidates=candidates)
    assert abs(float(res.kl) - eps) <= 0.1 * eps
    assert bool(res.converged)
    assert 1e-8 < float(res.eta) < 1e16
    # the reported KL is that of the returned controller under its own marginals
    kl = kl_divergence(res.controller, prev, forward_marginals(dyn, res.controller))
    np.testing.assert_allclose(kl.numpy(), res.kl_per_step.numpy(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(float(res.kl), float(res.kl_per_step.sum()), rtol=1e-12)


def test_kl_decreases_with_eta_and_the_step_is_the_lagrangian_minimiser():
    dyn, cost, prev = problem(5)
    etas = torch.logspace(-2, 4, 13, dtype=F64)
    kls = torch.stack([lqr_at_eta(dyn, cost, prev, e)[1].sum() for e in etas])
    assert torch.all(kls[1:] < kls[:-1])
    # η → ∞ gives back the previous controller; η → 0 gives the LQR gains of the cost alone
    far, kl_far = lqr_at_eta(dyn, cost, prev, 1e12)
    assert float(kl_far.sum()) < 1e-12
    torch.testing.assert_close(far.K, prev.K, atol=1e-9, rtol=0)
    near, _ = lqr_at_eta(dyn, cost, prev, 1e-9)
    opt = lqr_backward(dyn, cost)
    torch.testing.assert_close(near.K, opt.K, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(near.k, opt.k, atol=1e-6, rtol=1e-6)


def test_lqr_step_reports_targets_at_the_bounds():
    dyn, cost, prev = problem(6)
    with pytest.warns(RuntimeWarning, match="cannot be met"):
        res = lqr_step(dyn, cost, prev, 1e-3, max_eta=1.0)
    assert float(res.eta) == pytest.approx(1.0)
    assert float(res.kl) > 1e-3 and not bool(res.converged)
    # a target so loose that the least constrained η already satisfies it: η at its lower bound
    res = lqr_step(dyn, cost, prev, 1e6, min_eta=1e-2)
    assert float(res.eta) == pytest.approx(1e-2) and float(res.kl) <= 1e6 and bool(res.converged)


def test_search_out_of_passes_keeps_a_safe_eta_and_says_so():
    dyn, cost, prev = problem(6)
    with pytest.warns(RuntimeWarning, match="found no eta with KL <= eps"):
        res = lqr_step(dyn, cost, prev, 3.0, eta=1e-6, max_passes=1)  # η0 far too small: KL > ε
    assert float(res.eta) == pytest.approx(1e16) and float(res.kl) <= 3.0 and not bool(res.converged)
    with pytest.warns(RuntimeWarning, match="stopped before"):
        res = lqr_step(dyn, cost, prev, 3.0, eta=1e6, max_passes=1)  # η0 far too large: KL < ε
    assert float(res.eta) == pytest.approx(1e6) and float(res.kl) < 3.0 and not bool(res.converged)


def test_non_pd_quu_raises_eta_instead_of_failing():
    dyn, cost, prev = problem(7, T=20)
    C = cost.C.clone()
    C[5:8, 4:, 4:] = -3.0 * torch.eye(2, dtype=F64)  # concave in u at three steps
    bad = QuadraticCost(C, cost.c, cost.c0)
    with pytest.raises(ValueError, match="not positive definite"):
        lqr_backward(dyn, bad)
    with pytest.raises(ValueError, match="not positive definite"):
        lqr_at_eta(dyn, bad, prev, 1e-3)
    res = lqr_step(dyn, bad, prev, 50.0, eta=1e-3)
    assert torch.isfinite(res.controller.K).all()
    assert float(res.kl) <= 55.0
    assert torch.linalg.eigvalsh(res.controller.cov).min() > 0
    # the chosen η is one at which the augmented problem is convex
    lqr_at_eta(dyn, bad, prev, res.eta)


def test_batched_conditions_match_separate_calls():
    probs = [problem(s, T=15) for s in (10, 11, 12)]
    dyn = LinearGaussianDynamics(
        *(torch.stack([getattr(p[0], f) for p in probs]) for f in ("Fm", "fv", "cov", "x0_mean", "x0_cov"))
    )
    cost = QuadraticCost(*(torch.stack([getattr(p[1], f) for p in probs]) for f in ("C", "c", "c0")))
    prev = LinearGaussianController(*(torch.stack([getattr(p[2], f) for p in probs]) for f in ("K", "k", "cov")))
    eps = torch.tensor([1.0, 5.0, 20.0], dtype=F64)
    res = lqr_step(dyn, cost, prev, eps)
    assert res.controller.K.shape == (3, 15, 2, 4) and res.eta.shape == (3,)
    for i, (d, c, p) in enumerate(probs):
        ctrl, kl = lqr_at_eta(d, c, p, res.eta[i])
        torch.testing.assert_close(res.controller.K[i], ctrl.K, atol=1e-10, rtol=1e-8)
        torch.testing.assert_close(res.kl_per_step[i], kl, atol=1e-10, rtol=1e-8)
        assert abs(float(res.kl[i]) - float(eps[i])) <= 0.1 * float(eps[i])


def badmm_oracle(dyn, cost, prev, pol, eta):
    """Eq. 15 solved by an unscaled numpy recursion: Q_t = c_t + V_{t+1}, C_t = (η + ν_t) Q_uu⁻¹."""
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    npy = {k: v.numpy() for k, v in dict(Fm=dyn.Fm, fv=dyn.fv, C=cost.C, c=cost.c).items()}

    def neg_loglik(K, k, S):
        P = np.linalg.inv(S)
        J = np.hstack([-K, np.eye(dU)])
        return J.T @ P @ J, -J.T @ P @ k

    V, v = np.zeros((dX, dX)), np.zeros(dX)
    Ks, ks, covs = [None] * T, [None] * T, [None] * T
    for t in reversed(range(T)):
        nu = float(pol.nu[t])
        Mp, mp = neg_loglik(prev.K[t].numpy(), prev.k[t].numpy(), prev.cov[t].numpy())
        Mq, mq = neg_loglik(pol.K[t].numpy(), pol.k[t].numpy(), pol.cov[t].numpy())
        C = npy["C"][t] + eta * Mp + nu * Mq
        C[dX:, :dX] -= pol.lambda_K[t].numpy()
        C[:dX, dX:] -= pol.lambda_K[t].numpy().T
        c = npy["c"][t] + eta * mp + nu * mq
        c[dX:] -= pol.lambda_k[t].numpy()
        F, f = npy["Fm"][t], npy["fv"][t]
        Q = C + F.T @ V @ F
        q = c + F.T @ (v + V @ f)
        Quu, Qux, qu = Q[dX:, dX:], Q[dX:, :dX], q[dX:]
        Ks[t] = -np.linalg.solve(Quu, Qux)
        ks[t] = -np.linalg.solve(Quu, qu)
        covs[t] = (eta + nu) * np.linalg.inv(Quu)
        V = Q[:dX, :dX] + Qux.T @ Ks[t]
        V = 0.5 * (V + V.T)
        v = q[:dX] + Qux.T @ ks[t]
    return np.stack(Ks), np.stack(ks), np.stack(covs)


def test_badmm_policy_term_matches_an_unscaled_oracle():
    dyn, cost, prev = problem(8, T=12)
    g = gen(80)
    T, dX, dU = 12, 4, 2
    pol_ctrl = random_controller(g, T, dX, dU, gain=0.2, var=0.5)
    pol = PolicyTerm(
        pol_ctrl.K,
        pol_ctrl.k,
        pol_ctrl.cov,
        nu=torch.linspace(0.01, 2.0, T, dtype=F64),
        lambda_k=randn(g, T, dU),
        lambda_K=0.1 * randn(g, T, dU, dX),
    )
    res = lqr_step(dyn, cost, prev, 5.0, policy=pol)
    assert abs(float(res.kl) - 5.0) <= 0.5
    K, k, cov = badmm_oracle(dyn, cost, prev, pol, float(res.eta))
    np.testing.assert_allclose(res.controller.K.numpy(), K, atol=1e-8, rtol=1e-7)
    np.testing.assert_allclose(res.controller.k.numpy(), k, atol=1e-8, rtol=1e-7)
    np.testing.assert_allclose(res.controller.cov.numpy(), cov, atol=1e-8, rtol=1e-7)
    # with ν = 0 and λ = 0 the policy term changes nothing
    zero = PolicyTerm(pol_ctrl.K, pol_ctrl.k, pol_ctrl.cov, nu=torch.zeros(T, dtype=F64))
    a, _ = lqr_at_eta(dyn, cost, prev, 2.0, policy=zero)
    b, _ = lqr_at_eta(dyn, cost, prev, 2.0)
    torch.testing.assert_close(a.K, b.K, atol=1e-12, rtol=1e-10)


def test_plain_step_matches_the_oracle_too():
    dyn, cost, prev = problem(9, T=10)
    T = 10
    zero = PolicyTerm(prev.K, prev.k, prev.cov, nu=torch.zeros(T, dtype=F64))
    ctrl, _ = lqr_at_eta(dyn, cost, prev, 0.7)
    K, k, cov = badmm_oracle(dyn, cost, prev, zero, 0.7)
    np.testing.assert_allclose(ctrl.K.numpy(), K, atol=1e-9, rtol=1e-8)
    np.testing.assert_allclose(ctrl.cov.numpy(), cov, atol=1e-9, rtol=1e-8)


def test_shape_mismatches_name_the_tensors():
    dyn, cost, prev = problem(13, T=6)
    short = QuadraticCost(cost.C[:5], cost.c[:5], cost.c0[:5])
    with pytest.raises(ValueError, match=r"cost\.C has shape \(5, 6, 6\)"):
        lqr_backward(dyn, short)
    with pytest.raises(ValueError, match=r"previous\.K has shape"):
        lqr_step(dyn, cost, LinearGaussianController(prev.K[:, :1], prev.k[:, :1], prev.cov[:, :1, :1]), 1.0)
    with pytest.raises(ValueError, match=r"fv must have shape \(\.\.\., T, dX\)"):
        LinearGaussianDynamics(dyn.Fm, dyn.fv[:, :2], dyn.cov, dyn.x0_mean, dyn.x0_cov)
    with pytest.raises(ValueError, match=r"c must have shape"):
        QuadraticCost(cost.C, cost.c[:, :3], cost.c0)


def test_nan_never_passes_silently():
    dyn, cost, prev = problem(14, T=6)
    Fm = dyn.Fm.clone()
    Fm[2, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="Fm contains 1 non-finite"):
        LinearGaussianDynamics(Fm, dyn.fv, dyn.cov, dyn.x0_mean, dyn.x0_cov)
    C = cost.C.clone()
    C[0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="non-finite"):
        QuadraticCost(C, cost.c, cost.c0)
    with pytest.raises(ValueError, match="kl_epsilon"):
        lqr_step(dyn, cost, prev, float("nan"))

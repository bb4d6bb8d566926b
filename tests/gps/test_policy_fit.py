"""linearize_policy and PolicyPriorGMM (reference §3.5) on policies whose linearisation is known."""

from __future__ import annotations

import pytest
import torch

from wnepo.control import NormalInverseWishart, PolicyTerm
from wnepo.gps import PolicyPriorGMM, linearize_policy

F64 = torch.float64
T, dX, dU = 4, 3, 2
POLICY_COV = torch.tensor([[0.04, 0.01], [0.01, 0.09]], dtype=F64)


def gen(seed):
    return torch.Generator().manual_seed(seed)


def randn(g, *shape):
    return torch.randn(*shape, generator=g, dtype=F64)


def linear_policy(g, N, time_varying=True):
    """States X (N, T, dX) and the noiseless means μ = K_t x + k_t (N, T, dU) of a linear policy."""
    K = randn(g, T, dU, dX) if time_varying else randn(g, dU, dX).expand(T, dU, dX)
    k = randn(g, T, dU) if time_varying else randn(g, dU).expand(T, dU)
    X = 1.5 * randn(g, N, T, dX) + 0.5
    mu = torch.einsum("tux,ntx->ntu", K, X) + k
    return X, mu, K, k


def test_recovers_a_noiseless_linear_policy_exactly():
    X, mu, K, k = linear_policy(gen(0), 20)
    # the ridge on cov(x, x) biases K by ~ regularization / eig(cov(x, x)); a tiny one makes the fit exact
    Kf, kf, cov = linearize_policy(X, mu, POLICY_COV, regularization=1e-13)
    assert Kf.shape == (T, dU, dX) and kf.shape == (T, dU) and cov.shape == (T, dU, dU)
    torch.testing.assert_close(Kf, K, atol=1e-8, rtol=0)
    torch.testing.assert_close(kf, k, atol=1e-8, rtol=0)
    # no residual: the covariance is the policy's own
    torch.testing.assert_close(cov, POLICY_COV.expand(T, dU, dU), atol=1e-8, rtol=0)
    # the default ridge (1e-6) stays close
    Kd, kd, covd = linearize_policy(X, mu, POLICY_COV)
    torch.testing.assert_close(Kd, K, atol=1e-5, rtol=0)
    torch.testing.assert_close(covd, POLICY_COV.expand(T, dU, dU), atol=1e-5, rtol=0)
    # a per-step policy covariance is added step by step; the result feeds the LQR's PolicyTerm
    per_step = POLICY_COV * torch.arange(1, T + 1, dtype=F64)[:, None, None]
    _, _, cov_t = linearize_policy(X, mu, per_step, regularization=1e-13)
    torch.testing.assert_close(cov_t, per_step, atol=1e-8, rtol=0)
    PolicyTerm(Kf, kf, cov_t, torch.ones(T, dtype=F64))


def test_conditional_covariance_of_a_noisy_policy_is_added():
    """μ = K x + k + ε with ε ~ N(0, S): cov_t ≈ S + policy_cov (many samples)."""
    g = gen(1)
    X, mu, K, k = linear_policy(g, 4000)
    S = torch.tensor([[0.2, -0.05], [-0.05, 0.1]], dtype=F64)
    noisy = mu + randn(g, 4000, T, dU) @ torch.linalg.cholesky(S).T
    Kf, kf, cov = linearize_policy(X, noisy, POLICY_COV)
    assert (Kf - K).abs().max() < 0.03 and (kf - k).abs().max() < 0.05
    torch.testing.assert_close(cov, (S + POLICY_COV).expand(T, dU, dU), atol=0.02, rtol=0)


def test_masked_samples_are_ignored():
    g = gen(2)
    X, mu, K, k = linear_policy(g, 20)
    mask = torch.rand(20, T, generator=g) > 0.3
    assert int(mask.sum(0).min()) >= dX + 1  # enough live samples per step to pin K down
    fit = linearize_policy(X, mu, POLICY_COV, mask=mask, regularization=1e-13)
    corrupt_X, corrupt_mu = X.clone(), mu.clone()
    corrupt_X[~mask] = 1e3 * randn(g, int((~mask).sum()), dX)
    corrupt_mu[~mask] = -1e3
    corrupted = linearize_policy(corrupt_X, corrupt_mu, POLICY_COV, mask=mask, regularization=1e-13)
    for a, b in zip(fit, corrupted, strict=True):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)
    torch.testing.assert_close(corrupted[0], K, atol=1e-8, rtol=0)
    torch.testing.assert_close(corrupted[1], k, atol=1e-8, rtol=0)
    # without the mask the corruption wrecks the fit
    assert (linearize_policy(corrupt_X, corrupt_mu, POLICY_COV)[0] - K).abs().max() > 0.1


def test_too_few_samples_without_a_prior_names_the_step():
    X, mu, _, _ = linear_policy(gen(3), 5)
    mask = torch.ones(5, T, dtype=torch.bool)
    mask[1:, 2] = False
    with pytest.raises(ValueError, match="cannot fit the policy at step 2 on 1 valid sample"):
        linearize_policy(X, mu, POLICY_COV, mask=mask)


def test_gmm_prior_makes_three_samples_enough():
    """N = 3 < dX + 1 leaves cov(x, x) singular; the prior pooled over past samples of the same (time-
    invariant) policy supplies the missing directions."""
    g = gen(4)
    past_X, past_mu, K, k = linear_policy(g, 20, time_varying=False)
    noise = 0.05 * randn(g, *past_mu.shape)
    prior = PolicyPriorGMM(max_clusters=3, min_samples_per_cluster=20).update(past_X, past_mu + noise)
    X = 1.5 * randn(g, 3, T, dX) + 0.5
    mu = torch.einsum("tux,ntx->ntu", K, X) + k
    niw = prior.eval(X, mu)
    assert niw.mu0.shape == (T, dX + dU) and niw.Phi.shape == (T, dX + dU, dX + dU)
    Kf, kf, cov = linearize_policy(X, mu, POLICY_COV, prior=prior)
    assert bool(torch.isfinite(Kf).all() and torch.isfinite(kf).all() and torch.isfinite(cov).all())
    assert bool((torch.linalg.eigvalsh(cov) > 0).all())
    assert (Kf - K).abs().max() < 0.05 and (kf - k).abs().max() < 0.05
    plain = linearize_policy(X, mu, POLICY_COV)[0]
    assert (plain - K).abs().max() > 3 * (Kf - K).abs().max()
    # a masked step with no live sample falls back on the prior
    mask = torch.ones(3, T, dtype=torch.bool)
    mask[:, 1] = False
    Km, _, covm = linearize_policy(X, mu, POLICY_COV, mask=mask, prior=prior)
    assert bool(torch.isfinite(Km).all()) and bool((torch.linalg.eigvalsh(covm) > 0).all())
    # a plain NormalInverseWishart works too
    y = torch.cat([past_X, past_mu + noise], -1).reshape(-1, dX + dU)
    pooled = NormalInverseWishart(y.mean(0), torch.cov(y.T), 1.0, 1.0)
    assert bool(torch.isfinite(linearize_policy(X, mu, POLICY_COV, prior=pooled)[0]).all())


def test_policy_prior_keeps_valid_pairs_and_checks_its_inputs():
    g = gen(5)
    X, mu, _, _ = linear_policy(g, 6)
    mask = torch.ones(6, T, dtype=torch.bool)
    mask[0, 2:] = False
    prior = PolicyPriorGMM(max_samples=4, max_clusters=2, min_samples_per_cluster=5)
    with pytest.raises(ValueError, match="PolicyPriorGMM.eval called before update"):
        prior.eval(X, mu)
    p1 = prior.update(X[:3], mu[:3], mask[:3])
    assert [len(p) for p in p1.points] == [2, T, T]
    p2 = p1.update(X[3:], mu[3:])
    assert len(p2.points) == 4 and p2.points[0].shape == (T, dX + dU)
    with pytest.raises(ValueError, match=r"the prior holds 5"):
        p2.update(X[..., :2], mu)
    with pytest.raises(ValueError, match=r"samples have D = dX\+dU = 4, the prior was fitted on D = 5"):
        linearize_policy(X[..., :2], mu, POLICY_COV, prior=p2)
    wrong = NormalInverseWishart(torch.zeros(4, dtype=F64), torch.eye(4, dtype=F64))
    with pytest.raises(ValueError, match=r"prior.mu0 must have shape \(\.\.\., D\) with D = dX\+dU = 5"):
        linearize_policy(X, mu, POLICY_COV, prior=wrong)


def test_bad_inputs_are_named():
    X, mu, _, _ = linear_policy(gen(6), 5)
    with pytest.raises(ValueError, match=r"X must be \(N, T, dX\) and policy_mean \(N, T, dU\)"):
        linearize_policy(X, mu[:, :2], POLICY_COV)
    with pytest.raises(ValueError, match=r"policy_cov must have shape"):
        linearize_policy(X, mu, torch.eye(3, dtype=F64))
    with pytest.raises(ValueError, match=r"mask must have shape"):
        linearize_policy(X, mu, POLICY_COV, mask=torch.ones(5, T + 1, dtype=torch.bool))
    bad = mu.clone()
    bad[0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="policy_mean contains 1 non-finite"):
        linearize_policy(X, bad, POLICY_COV)

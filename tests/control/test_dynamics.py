"""fit_dynamics (Eq. 11-12), the NIW prior and the GMM prior."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wnepo.control import (
    DynamicsPriorGMM,
    GaussianMixture,
    LinearGaussianController,
    LinearGaussianDynamics,
    NormalInverseWishart,
    fit_dynamics,
)

from ._systems import F64, gen, randn, rollout, spd

SIGMA = 0.05


def lti_system(g, T, dX, dU, sigma=SIGMA):
    A = 0.9 * torch.linalg.qr(randn(g, dX, dX))[0]
    B = randn(g, dX, dU)
    c = 0.2 * randn(g, dX)
    dyn = LinearGaussianDynamics(
        torch.cat([A, B], 1).expand(T, dX, dX + dU),
        c.expand(T, dX),
        sigma**2 * torch.eye(dX, dtype=F64).expand(T, dX, dX),
        randn(g, dX),
        0.5 * torch.eye(dX, dtype=F64),
    )
    explore = LinearGaussianController(
        torch.zeros(T, dU, dX, dtype=F64), torch.zeros(T, dU, dtype=F64), torch.eye(dU, dtype=F64).expand(T, dU, dU)
    )
    return A, B, c, dyn, explore


def test_fit_recovers_a_b_offset_and_noise():
    g = gen(0)
    T, dX, dU = 6, 3, 2
    A, B, c, dyn, explore = lti_system(g, T, dX, dU)
    X, U = rollout(dyn, explore, 2000, g)
    fit = fit_dynamics(X, U)
    F = torch.cat([A, B], 1)
    assert (fit.Fm[:-1] - F).abs().max() < 0.02
    assert (fit.fv[:-1] - c).abs().max() < 0.02
    ratio = torch.diagonal(fit.cov[:-1], dim1=-2, dim2=-1) / SIGMA**2
    assert ratio.min() > 0.85 and ratio.max() < 1.15
    off = fit.cov[:-1] - torch.diag_embed(torch.diagonal(fit.cov[:-1], dim1=-2, dim2=-1))
    assert off.abs().max() < 0.15 * SIGMA**2
    # the last row is not fitted
    assert fit.Fm[-1].abs().max() == 0
    np.testing.assert_allclose(fit.x0_mean.numpy(), dyn.x0_mean.numpy(), atol=0.06)
    np.testing.assert_allclose(torch.diagonal(fit.x0_cov).numpy(), 0.5, rtol=0.1)


def test_residual_covariance_has_the_corrected_sign():
    """Eq. 12 as printed adds f cov(x̃) fᵀ; the residual of an exact linear map must be ~0 instead."""
    g = gen(1)
    T, dX, dU = 4, 2, 1
    A, B, c, dyn, explore = lti_system(g, T, dX, dU, sigma=1e-6)
    X, U = rollout(dyn, explore, 500, g)
    # the ridge alone leaves F (reg I) Fᵀ ~ 1e-6; the printed sign would give 2 F cov(x̃) Fᵀ ~ 1
    assert torch.linalg.matrix_norm(fit_dynamics(X, U).cov[:-1]).max() < 1e-4
    assert torch.linalg.matrix_norm(fit_dynamics(X, U, regularization=0.0).cov[:-1]).max() < 1e-9


def test_five_samples_with_prior_beat_plain_regression():
    g = gen(2)
    T, dX, dU = 20, 4, 2
    A, B, c, dyn, explore = lti_system(g, T, dX, dU)
    F = torch.cat([A, B], 1)
    past_X, past_U = rollout(dyn, explore, 20, g)
    X, U = rollout(dyn, explore, 5, g)
    plain = fit_dynamics(X, U)
    prior = DynamicsPriorGMM(max_clusters=4, min_samples_per_cluster=40).update(past_X, past_U)
    with_prior = fit_dynamics(X, U, prior=prior)
    err_plain = (plain.Fm[:-1] - F).abs().max()
    err_prior = (with_prior.Fm[:-1] - F).abs().max()
    assert err_plain > 0.5  # rank-deficient: 5 samples for 6 regressors
    assert err_prior < 0.1
    assert err_prior < err_plain / 10
    # a single-Gaussian NIW prior built from the past data does as well
    y = torch.cat([past_X[:, :-1], past_U[:, :-1], past_X[:, 1:]], -1).reshape(-1, 2 * dX + dU)
    niw = NormalInverseWishart(y.mean(0), torch.cov(y.T), 1.0, 1.0)
    assert (fit_dynamics(X, U, prior=niw).Fm[:-1] - F).abs().max() < 0.1


def test_weak_prior_with_many_samples_equals_plain_regression():
    g = gen(3)
    T, dX, dU = 5, 2, 2
    A, B, c, dyn, explore = lti_system(g, T, dX, dU)
    X, U = rollout(dyn, explore, 400, g)
    D = 2 * dX + dU
    niw = NormalInverseWishart(torch.zeros(D, dtype=F64), 1e-9 * torch.eye(D, dtype=F64), 1e-9, 1e-9)
    a, b = fit_dynamics(X, U), fit_dynamics(X, U, prior=niw)
    torch.testing.assert_close(a.Fm, b.Fm, atol=1e-9, rtol=1e-7)
    torch.testing.assert_close(a.cov, b.cov, atol=1e-9, rtol=1e-6)


def test_niw_posterior_matches_the_textbook_update():
    g = gen(4)
    N, D = 7, 3
    y = randn(g, N, D)
    mu0, Phi, m, n0 = randn(g, D), spd(g, D), 2.0, 3.0
    ybar = y.numpy().mean(0)
    scatter = sum(np.outer(r - ybar, r - ybar) for r in y.numpy())
    d = ybar - mu0.numpy()
    expect = (Phi.numpy() + scatter + (m * N / (m + N)) * np.outer(d, d)) / (N + n0)
    S = torch.from_numpy(scatter / N)
    got = NormalInverseWishart(mu0, Phi, m, n0).posterior_cov(
        torch.tensor(float(N), dtype=F64), torch.from_numpy(ybar), S
    )
    np.testing.assert_allclose(got.numpy(), expect, rtol=1e-12)


def test_mask_drops_dead_samples_step_by_step():
    g = gen(5)
    T, dX, dU = 6, 2, 1
    A, B, c, dyn, explore = lti_system(g, T, dX, dU)
    X, U = rollout(dyn, explore, 30, g)
    mask = torch.ones(30, T, dtype=torch.bool)
    mask[:10, 3:] = False  # ten samples fall at step 3
    fit = fit_dynamics(X, U, mask=mask)
    full = fit_dynamics(X, U)
    alive = fit_dynamics(X[10:], U[10:])
    torch.testing.assert_close(fit.Fm[:2], full.Fm[:2])
    torch.testing.assert_close(fit.Fm[2:], alive.Fm[2:])
    torch.testing.assert_close(fit.cov[2:], alive.cov[2:])


def test_batched_fit_matches_separate_fits():
    g = gen(6)
    T, dX, dU = 5, 2, 1
    sys = [lti_system(g, T, dX, dU) for _ in range(2)]
    data = [rollout(s[3], s[4], 50, g) for s in sys]
    both = fit_dynamics(torch.stack([d[0] for d in data]), torch.stack([d[1] for d in data]))
    for i, (X, U) in enumerate(data):
        one = fit_dynamics(X, U)
        torch.testing.assert_close(both.Fm[i], one.Fm)
        torch.testing.assert_close(both.x0_cov[i], one.x0_cov)


def test_bad_input_is_named():
    X = torch.zeros(5, 4, 3, dtype=F64)
    with pytest.raises(ValueError, match=r"X \(\.\.\., N, T, dX\) and U \(\.\.\., N, T, dU\) disagree"):
        fit_dynamics(X, torch.zeros(5, 3, 2))
    Xn = X.clone()
    Xn[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="X contains 1 non-finite"):
        fit_dynamics(Xn, torch.zeros(5, 4, 2))
    with pytest.raises(ValueError, match="without a prior"):
        fit_dynamics(X[:1], torch.zeros(1, 4, 2))
    with pytest.raises(ValueError, match=r"prior\.mu0 must have shape"):
        fit_dynamics(X, torch.zeros(5, 4, 2), prior=NormalInverseWishart(torch.zeros(3), torch.eye(3)))


def test_degenerate_data_is_regularised_not_nan():
    g = gen(7)
    X = randn(g, 4, 3, 2)
    U = torch.zeros(4, 3, 2, dtype=F64)  # no excitation in u at all
    fit = fit_dynamics(X, U)
    assert torch.isfinite(fit.Fm).all() and torch.isfinite(fit.cov).all()


def two_component_data(g, n=1500):
    means = torch.tensor([[-2.0, 0.0, 1.0], [2.0, 1.0, -1.0]], dtype=F64)
    covs = torch.stack([spd(g, 3, 0.3, 0.05), spd(g, 3, 0.5, 0.05)])
    weights = torch.tensor([0.3, 0.7], dtype=F64)
    z = torch.multinomial(weights, n, replacement=True, generator=g)
    L = torch.linalg.cholesky(covs)
    x = means[z] + (L[z] @ randn(g, n, 3, 1)).squeeze(-1)
    return x, z, weights, means, covs


def test_gmm_recovers_a_known_mixture_deterministically():
    g = gen(8)
    x, z, weights, means, covs = two_component_data(g)
    gmm = GaussianMixture.fit(x, 2, seed=3)
    order = torch.argsort(gmm.means[:, 0])
    torch.testing.assert_close(gmm.weights[order], weights, atol=0.04, rtol=0)
    torch.testing.assert_close(gmm.means[order], means, atol=0.1, rtol=0)
    torch.testing.assert_close(gmm.covs[order], covs, atol=0.1, rtol=0)
    again = GaussianMixture.fit(x, 2, seed=3)
    assert torch.equal(again.means, gmm.means) and torch.equal(again.covs, gmm.covs)
    # inference from points of one component returns that component's moments
    resp = gmm.responsibilities(x[z == 1]).mean(0)
    mu0, phi = gmm.moments(resp)
    torch.testing.assert_close(mu0, means[1], atol=0.1, rtol=0)
    torch.testing.assert_close(phi, covs[1], atol=0.12, rtol=0)


def test_dynamics_prior_keeps_exactly_max_samples_and_is_deterministic():
    g = gen(9)
    T, dX, dU = 8, 2, 1
    A, B, c, dyn, explore = lti_system(g, T, dX, dU)
    prior = DynamicsPriorGMM(max_samples=6, max_clusters=3, min_samples_per_cluster=10)
    batches = [rollout(dyn, explore, 4, g) for _ in range(3)]
    p1 = p2 = prior
    for X, U in batches:
        p1, p2 = p1.update(X, U), p2.update(X, U)
    assert len(p1.points) == 6 and p1.initial_states.shape == (6, dX)
    assert torch.equal(p1.gmm.means, p2.gmm.means)
    niw = p1.eval(*batches[-1])
    assert niw.mu0.shape == (T - 1, 2 * dX + dU) and niw.Phi.shape == (T - 1, 5, 5)
    with pytest.raises(ValueError, match="before update"):
        prior.eval(*batches[0])


def test_gmm_prior_supplies_the_local_mode_of_piecewise_linear_dynamics():
    """Two regimes far apart in state space; 5 samples in one of them. The GMM prior must pick that
    regime's dynamics, where one Gaussian pooled over both regimes blurs them."""
    g = gen(10)
    T, dX, dU = 15, 3, 2
    regimes = []
    for centre in (6.0, -6.0):
        A = 0.8 * torch.linalg.qr(randn(g, dX, dX))[0]
        B = randn(g, dX, dU)
        c = torch.full((dX,), centre, dtype=F64)
        regimes.append((A, B, c))

    def run(regime, n):
        A, B, c = regimes[regime]
        dyn = LinearGaussianDynamics(
            torch.cat([A, B], 1).expand(T, dX, dX + dU),
            (c - A @ c).expand(T, dX),
            SIGMA**2 * torch.eye(dX, dtype=F64).expand(T, dX, dX),
            c,
            0.3 * torch.eye(dX, dtype=F64),
        )
        explore = LinearGaussianController(
            torch.zeros(T, dU, dX, dtype=F64), torch.zeros(T, dU, dtype=F64), torch.eye(dU, dtype=F64).expand(T, dU, dU)
        )
        return rollout(dyn, explore, n, g)

    past = [run(0, 10), run(1, 10)]
    pX, pU = torch.cat([p[0] for p in past]), torch.cat([p[1] for p in past])
    prior = DynamicsPriorGMM(max_clusters=2, min_samples_per_cluster=20, max_samples=20).update(pX, pU)
    X, U = run(1, 5)
    F = torch.cat(regimes[1][:2], 1)
    err_gmm = (fit_dynamics(X, U, prior=prior).Fm[:-1] - F).abs().max()
    y = torch.cat([pX[:, :-1], pU[:, :-1], pX[:, 1:]], -1).reshape(-1, 2 * dX + dU)
    pooled = NormalInverseWishart(y.mean(0), torch.cov(y.T), 1.0, 1.0)
    err_pooled = (fit_dynamics(X, U, prior=pooled).Fm[:-1] - F).abs().max()
    assert err_gmm < 0.15
    assert err_gmm < err_pooled / 3

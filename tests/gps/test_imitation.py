"""train_policy_mean (Eq. 25) makes a GaussianActor imitate a known teacher; its bookkeeping."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from wnepo.gps import loss_precisions, rmse, train_policy_mean
from wnepo.policies import GaussianActor

F64 = torch.float64


def gen(seed):
    return torch.Generator().manual_seed(seed)


def random_precisions(g, N, dU, scale):
    a = torch.randn(N, dU, dU, generator=g, dtype=F64)
    return scale * (a @ a.transpose(-1, -2) / dU + 0.2 * torch.eye(dU, dtype=F64))


def test_rmse_against_a_hand_computation():
    assert rmse(torch.zeros(2, 2), torch.tensor([[1.0, -1.0], [1.0, 1.0]])) == 1.0
    a, b = torch.tensor([0.0, 3.0]), torch.tensor([4.0, 3.0], dtype=F64)
    assert math.isclose(rmse(a, b), math.sqrt(8.0))
    with pytest.raises(ValueError, match=r"b must have shape"):
        rmse(torch.zeros(3), torch.zeros(2))


def test_actor_imitates_a_linear_gaussian_teacher_on_held_out_observations():
    """Teacher μ = clamp(A o + b) in normalised action units (13% of the targets clamped), precisions
    spread over 1e4-scale SPD matrices; 2000 training samples, Adam lr 1e-3, 40 epochs of 32."""
    torch.manual_seed(0)
    g = gen(0)
    A = 0.25 * torch.randn(2, 6, generator=g)
    b = torch.tensor([0.3, -0.2])

    def teacher(o):
        return (o @ A.T + b).clamp(-1.0, 1.0)

    obs, held_out = torch.randn(2000, 6, generator=g), torch.randn(500, 6, generator=g)
    P = random_precisions(g, 2000, 2, 1e4)
    actor = GaussianActor(obs_dim=6, action_dim=2, hidden_sizes=[64, 64])
    with torch.no_grad():
        before = rmse(actor.mean(held_out), teacher(held_out))
    opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    seen = []
    history = train_policy_mean(actor, obs, teacher(obs).double(), P, opt, epochs=40, batch_size=32, generator=g,
                                progress=lambda epoch, e: seen.append((epoch, e)))
    assert len(history) == 40 and seen == list(enumerate(history, start=1))
    with torch.no_grad():
        after = rmse(actor.mean(held_out), teacher(held_out))
    assert after < 0.05 < before
    assert history[-1] < 0.05 and history[-1] < history[0]


class LinearMean(nn.Module):
    """A stand-in actor with a linear mean μ = o W, enough for the bookkeeping tests."""

    def __init__(self, dO, dU):
        super().__init__()
        self.W = nn.Parameter(torch.zeros(dO, dU))

    def mean(self, obs):
        return obs @ self.W


class CountingSGD(torch.optim.SGD):
    def __init__(self, params, lr):
        super().__init__(params, lr=lr)
        self.steps = 0

    def step(self, closure=None):
        self.steps += 1
        return super().step(closure)


def data(seed, N=10, dO=3, dU=2):
    g = gen(seed)
    obs = torch.randn(N, dO, generator=g)
    return obs, torch.randn(N, dU, generator=g, dtype=F64), random_precisions(g, N, dU, 1.0)


def test_every_minibatch_steps_including_the_last_partial_one():
    obs, tgt, P = data(0)
    actor = LinearMean(3, 2)
    opt = CountingSGD(actor.parameters(), lr=0.01)
    history = train_policy_mean(actor, obs, tgt, P, opt, epochs=3, batch_size=4, generator=gen(1))
    assert opt.steps == 3 * 3  # ceil(10 / 4) per epoch
    with torch.no_grad():
        assert history[-1] == pytest.approx(rmse(actor.mean(obs), tgt), rel=1e-6)  # targets cast to float32
    assert train_policy_mean(actor, obs, tgt, P, opt, epochs=0, batch_size=4) == []


def test_training_is_invariant_to_the_scale_of_precisions_and_weights():
    """The precisions are rescaled by their mean trace and the weights by their mean: multiplying either
    by a constant leaves the training unchanged (here plain SGD, whose step is not scale-free)."""
    obs, tgt, P = data(1, N=40)
    w = torch.rand(40, generator=gen(2), dtype=F64)
    runs = []
    for p_scale, w_scale in ((1.0, 1.0), (1e5, 1.0), (1e-3, 50.0)):
        actor = LinearMean(3, 2)
        opt = torch.optim.SGD(actor.parameters(), lr=0.05)
        runs.append(train_policy_mean(actor, obs, tgt, p_scale * P, opt, epochs=5, batch_size=8, generator=gen(3),
                                      weights=w_scale * w))
    for other in runs[1:]:
        assert other == pytest.approx(runs[0], rel=1e-5)
    # and the weights do matter: uniform weights train differently
    actor = LinearMean(3, 2)
    uniform = train_policy_mean(actor, obs, tgt, P, torch.optim.SGD(actor.parameters(), lr=0.05), epochs=5,
                                batch_size=8, generator=gen(3))
    assert uniform != pytest.approx(runs[0], rel=1e-3)


def test_shuffling_follows_the_generator():
    obs, tgt, P = data(2, N=30)

    def run(seed):
        actor = LinearMean(3, 2)
        opt = torch.optim.Adam(actor.parameters(), lr=0.05)
        return train_policy_mean(actor, obs, tgt, P, opt, epochs=3, batch_size=7, generator=gen(seed))

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_non_finite_loss_names_the_epoch():
    obs, tgt, P = data(3)
    actor = LinearMean(3, 2)
    with torch.no_grad():
        actor.W.fill_(1.0)
    opt = torch.optim.SGD(actor.parameters(), lr=0.0)
    # finite float32 inputs whose squared error overflows float32
    with pytest.raises(FloatingPointError, match="non-finite in epoch 1 of 2"):
        train_policy_mean(actor, obs * 1e20, tgt, P, opt, epochs=2, batch_size=4)


def test_bad_inputs_are_named():
    obs, tgt, P = data(4)
    actor = LinearMean(3, 2)
    opt = torch.optim.SGD(actor.parameters(), lr=0.1)
    kw = {"epochs": 1, "batch_size": 4}
    with pytest.raises(ValueError, match=r"precisions must have shape \(N, dU, dU\) = \(10, 2, 2\), got \(9, 2, 2\)"):
        train_policy_mean(actor, obs, tgt, P[:9], opt, **kw)
    with pytest.raises(ValueError, match=r"observations must have shape \(N, dO\)"):
        train_policy_mean(actor, obs[:8], tgt, P, opt, **kw)
    bad = tgt.clone()
    bad[3, 0] = float("nan")
    with pytest.raises(ValueError, match=r"targets \(10, 2\) contains 1 non-finite"):
        train_policy_mean(actor, obs, bad, P, opt, **kw)
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1"):
        train_policy_mean(actor, obs, tgt, P, opt, epochs=1, batch_size=0)
    with pytest.raises(ValueError, match="weights"):
        train_policy_mean(actor, obs, tgt, P, opt, weights=-torch.ones(10), **kw)


def test_clipped_precisions_cap_the_eigenvalues_at_the_median_multiple():
    """Oracle: for P_i = Q D_i Qᵀ the clipped set is Q min(D_i, clip·median(D)) Qᵀ (median over every
    eigenvalue of the set); "precision" is the identity map and "uniform" gives I."""
    g = gen(7)
    Q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=F64))
    D = torch.exp(4.0 * torch.randn(50, 3, generator=g, dtype=F64))  # eigenvalues spread over ~1e±8
    P = Q @ torch.diag_embed(D) @ Q.T
    expected = Q @ torch.diag_embed(D.clamp(max=10.0 * float(D.flatten().median()))) @ Q.T
    torch.testing.assert_close(loss_precisions(P, "clipped", clip=10.0), expected, rtol=1e-8, atol=1e-8)
    assert torch.equal(loss_precisions(P, "precision"), P)
    torch.testing.assert_close(loss_precisions(P, "uniform"), torch.eye(3, dtype=F64).expand(50, 3, 3))
    with pytest.raises(ValueError, match="weighting='magic' is unknown"):
        loss_precisions(P, "magic")
    with pytest.raises(ValueError, match="clip must be > 0"):
        loss_precisions(P, "clipped", clip=0.0)
    with pytest.raises(ValueError, match="median eigenvalue is 0"):
        loss_precisions(torch.zeros(4, 3, 3, dtype=F64), "clipped")


def test_uniform_weights_reach_least_squares_and_eq25_the_precision_weighted_solution():
    """A linear mean trained to convergence on a target it cannot represent lands on the closed forms: ordinary
    least squares with "uniform", and per action dimension the weighted least squares with weights P_i[d, d]
    under Eq. 25 (diagonal precisions, 5 of 60 samples 10⁴ times more precise). Least squares has the lowest
    unweighted RMSE of any linear mean, so Eq. 25's weighting costs RMSE where the model cannot fit every
    sample; this is the measured failure of the MPC expert's imitation (RESULTS.md)."""
    g = gen(11)
    N, dO, dU = 60, 3, 2
    obs = torch.randn(N, dO, generator=g, dtype=F64)
    tgt = torch.sin(3.0 * obs[:, :dU]) + 0.3 * torch.randn(N, dU, generator=g, dtype=F64)
    diag = torch.ones(N, dU, dtype=F64)
    diag[:5] = 1e4
    P = torch.diag_embed(diag)
    ols = torch.linalg.lstsq(obs, tgt).solution
    wls = torch.stack([torch.linalg.lstsq(obs * diag[:, d:d + 1].sqrt(), tgt[:, d:d + 1] * diag[:, d:d + 1].sqrt())
                       .solution[:, 0] for d in range(dU)], dim=1)
    fitted = {}
    for weighting in ("uniform", "precision"):
        actor = LinearMean(dO, dU).double()
        opt = torch.optim.Adam(actor.parameters(), lr=0.02)
        history = train_policy_mean(actor, obs, tgt, loss_precisions(P, weighting), opt, epochs=1500, batch_size=N,
                                    generator=gen(0))
        fitted[weighting] = (actor.W.detach(), history[-1])
    torch.testing.assert_close(fitted["uniform"][0], ols, rtol=0, atol=2e-3)
    torch.testing.assert_close(fitted["precision"][0], wls, rtol=0, atol=2e-3)
    assert fitted["uniform"][1] < fitted["precision"][1] - 0.01


def test_fit_policy_regresses_on_the_chosen_weights_and_keeps_eq24_on_the_precisions():
    """``algo.badmm.imitation_weights=uniform`` trains the mean exactly as :func:`train_policy_mean` on identity
    weights, while Σ^π (Eq. 24) is still the inverse mean of the controllers' precisions in both cases."""
    from wnepo.gps.trainer import BADMMSettings, fit_policy, policy_step_state

    g = gen(5)
    obs = torch.randn(50, 4, generator=g)
    tgt = torch.randn(50, 2, generator=g, dtype=F64).clamp(-1, 1)
    P = random_precisions(g, 50, 2, 3.0)
    results = {}
    for weighting in ("precision", "uniform", "reference"):
        torch.manual_seed(0)
        actor = GaussianActor(4, 2, hidden_sizes=(8,))
        settings = BADMMSettings(policy_epochs=3, policy_batch_size=16,
                                 imitation_weights="uniform" if weighting == "reference" else weighting)
        _, optimizer, generator, faults = policy_step_state(settings, actor, 4, 0, 10)
        if weighting == "reference":
            history = train_policy_mean(actor, obs, tgt, torch.eye(2, dtype=F64).expand(50, 2, 2), optimizer,
                                        epochs=3, batch_size=16, generator=generator)
            cov = None
        else:
            history, cov = fit_policy(actor, optimizer, obs, tgt, P, settings, generator=generator, faults=faults)
        results[weighting] = (history, cov)
    assert results["uniform"][0] == pytest.approx(results["reference"][0], rel=1e-6)
    assert results["uniform"][0] != pytest.approx(results["precision"][0], rel=1e-3)
    expected = torch.diag(torch.linalg.inv(P.mean(0)).diagonal())
    torch.testing.assert_close(results["uniform"][1], expected, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(results["precision"][1], expected, rtol=1e-5, atol=1e-7)

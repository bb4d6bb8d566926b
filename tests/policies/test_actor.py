"""The Gaussian actor of Eq. 5, its clamped-Gaussian distribution, the std head (Eq. 24) and the normaliser."""

import math

import pytest
import torch
from scipy import stats
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from wnepo.policies import LOG_PROB_KEY, ClampedNormal, GaussianActor, ObservationNormalizer, make_critic


def observations(n, dim=29, seed=0):
    return torch.randn(n, dim, generator=torch.Generator().manual_seed(seed)) * 2


def test_clamped_log_prob_matches_scipy_inside_and_at_the_bounds():
    loc = torch.tensor([[0.2, -0.5, 0.9]], dtype=torch.float64)
    scale = torch.tensor([[0.3, 0.7, 0.2]], dtype=torch.float64)
    action = torch.tensor([[0.1, -1.0, 1.0]], dtype=torch.float64)
    expected = (stats.norm.logpdf(0.1, 0.2, 0.3) + stats.norm.logcdf(-1.0, -0.5, 0.7)
                + stats.norm.logsf(1.0, 0.9, 0.2))
    got = ClampedNormal(loc, scale).log_prob(action)
    assert got.shape == (1,)
    assert got.item() == pytest.approx(expected, rel=1e-9)


def test_clamped_samples_stay_in_the_box_and_hit_the_bounds():
    dist = ClampedNormal(torch.zeros(2000, 6), torch.full((2000, 6), 1.5))
    sample = dist.sample()
    assert sample.min() == -1.0 and sample.max() == 1.0
    assert torch.isfinite(dist.log_prob(sample)).all()
    # P(X >= 1) for N(0, 1.5²): about a quarter of the coordinates sit on each bound
    assert (sample == 1.0).float().mean().item() == pytest.approx(stats.norm.sf(1.0, 0, 1.5), abs=0.02)


def test_actor_writes_action_and_log_prob_under_the_project_key():
    actor = GaussianActor(29, 6)
    td = actor(TensorDict({"observation": observations(8)}, [8]))
    assert td["action"].shape == (8, 6) and td[LOG_PROB_KEY].shape == (8,)
    assert (td["action"].abs() <= 1).all()
    recomputed = actor.get_dist(td.select("observation")).log_prob(td["action"])
    torch.testing.assert_close(recomputed, td[LOG_PROB_KEY])


def test_deterministic_action_is_the_clamped_mean():
    actor = GaussianActor(29, 6)
    with torch.no_grad():
        actor.net.mean_head.bias.copy_(torch.tensor([3.0, -3.0, 0.0, 0.5, -0.5, 0.0]))
    obs = observations(5)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        first = actor(TensorDict({"observation": obs}, [5]))["action"]
        second = actor(TensorDict({"observation": obs}, [5]))["action"]
    torch.testing.assert_close(first, actor.mean(obs).detach().clamp(-1, 1))
    torch.testing.assert_close(first, second)
    assert (first[:, 0] == 1.0).all() and (first[:, 1] == -1.0).all()


def test_mean_is_unsquashed_so_imitation_can_regress_on_it():
    actor = GaussianActor(29, 6)
    with torch.no_grad():
        actor.net.mean_head.bias.fill_(2.5)
    assert (actor.mean(observations(3)) > 2.0).all()


def test_std_head_starts_state_independent_at_init_std():
    actor = GaussianActor(29, 6, init_std=0.4)
    std = actor.std(observations(10))
    torch.testing.assert_close(std, torch.full_like(std, 0.4))


def test_set_state_independent_std_from_a_vector_and_from_a_covariance():
    actor = GaussianActor(29, 6, init_std=0.6)
    with torch.no_grad():  # make the std state-dependent first, as training would
        actor.net.log_std_head.weight.normal_()
    assert actor.std(observations(4)).std(0).max() > 1e-3

    target = torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    actor.set_state_independent_std(target)
    assert (actor.net.log_std_head.weight == 0).all()
    torch.testing.assert_close(actor.std(observations(7, seed=3)), target.expand(7, 6))

    covariance = torch.diag(target.pow(2)) + 0.01 * (1 - torch.eye(6))  # Eq. 24: a full Σ; its diagonal is used
    actor.set_state_independent_std(covariance * 4)
    torch.testing.assert_close(actor.std(observations(2)), (2 * target).expand(2, 6))


def test_set_std_keeps_the_head_trainable():
    actor = GaussianActor(29, 6)
    actor.set_state_independent_std(torch.full((6,), 0.3))
    actor.std(observations(4)).sum().backward()
    assert actor.net.log_std_head.weight.grad.abs().sum() > 0  # PPO can make σ state-dependent again


@pytest.mark.parametrize("bad,match", [
    (torch.full((5,), 0.3), "shape"),
    (torch.full((6,), 1e-9), "must lie in"),
    (torch.full((6,), 100.0), "must lie in"),
])
def test_set_std_rejects_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        GaussianActor(29, 6).set_state_independent_std(bad)


def test_normalizer_matches_batch_moments_and_is_in_the_state_dict():
    norm = ObservationNormalizer(3, clip=100.0)
    data = torch.randn(1000, 3, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1]) + torch.tensor([2.0, -1.0, 7.0])
    for chunk in data.split(137):
        norm.update(chunk)
    torch.testing.assert_close(norm.mean, data.mean(0))
    torch.testing.assert_close(norm.var, data.var(0, unbiased=False))
    normalised = norm(data.float())
    assert normalised.mean(0).abs().max() < 1e-4 and (normalised.std(0) - 1).abs().max() < 1e-2

    actor = GaussianActor(3, 2, normalizer=norm)
    assert {"module.0.module.normalizer.mean", "module.0.module.normalizer.var"} <= set(actor.state_dict())


def test_normalizer_clips():
    norm = ObservationNormalizer(1, clip=5.0)
    norm.update(torch.randn(100, 1))
    assert norm(torch.tensor([[1e6]])).item() == 5.0


def test_critic_shares_the_normalizer_and_outputs_state_value():
    norm = ObservationNormalizer(29)
    critic = make_critic(29, normalizer=norm)
    td = critic(TensorDict({"observation": observations(4)}, [4]))
    before = td["state_value"].clone()
    norm.update(observations(100, seed=1) * 10 + 5)
    after = critic(TensorDict({"observation": observations(4)}, [4]))["state_value"]
    assert before.shape == (4, 1) and not torch.allclose(before, after)


def test_hidden_sizes_are_configurable():
    actor = GaussianActor(29, 6, hidden_sizes=[400, 300])
    widths = [m.out_features for m in actor.net.hidden if isinstance(m, torch.nn.Linear)]
    assert widths == [400, 300]
    assert math.isclose(actor.std(observations(1)).mean().item(), 0.6, rel_tol=1e-6)

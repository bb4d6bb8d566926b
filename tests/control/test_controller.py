"""LinearGaussianController as a distribution and as a TorchRL policy inside collectors."""

from __future__ import annotations

import math

import pytest
import scipy.stats
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.weight_update import SharedMemWeightSyncScheme

from wnepo.control import LinearGaussianController

from ._env import DU, DX, HORIZON, make_env
from ._systems import F64, gen, random_controller


def td(state, t, cond=None):
    n = state.shape[0]
    d = {"state": state.float(), "step_count": torch.as_tensor(t).reshape(n, 1).long()}
    if cond is not None:
        d["condition"] = torch.as_tensor(cond).reshape(n, 1).long()
    return TensorDict(d, batch_size=[n])


def test_clamped_action_and_log_prob_by_hand():
    T, dX, dU = 3, 2, 2
    K = torch.tensor([[1.0, 0.0], [0.0, -2.0]], dtype=F64).expand(T, dU, dX)
    k = torch.tensor([0.1, 0.2], dtype=F64).expand(T, dU)
    cov = torch.tensor([[0.5, 0.2], [0.2, 0.3]], dtype=F64).expand(T, dU, dU)
    ctrl = LinearGaussianController(
        K,
        k,
        cov,
        low=torch.tensor([-0.5, -1.0]),
        high=torch.tensor([0.5, 1.0]),
        generator=torch.Generator().manual_seed(7),
    )
    x = torch.tensor([[0.3, -0.4], [2.0, 1.0], [-3.0, -1.0]])
    out = ctrl(td(x, [0, 1, 2]))
    eps = torch.randn(3, dU, dtype=F64, generator=torch.Generator().manual_seed(7))
    mean = x.double() @ K[0].T + k[0]
    L = torch.linalg.cholesky(cov[0])
    u = mean + eps @ L.T
    expect = torch.stack([u[:, 0].clamp(-0.5, 0.5), u[:, 1].clamp(-1.0, 1.0)], -1)
    assert out["action"].dtype == torch.float32
    torch.testing.assert_close(out["action"], expect.float())
    ref = scipy.stats.multivariate_normal(cov=cov[0].numpy())
    lp = torch.tensor([ref.logpdf((u[i] - mean[i]).numpy()) for i in range(3)])
    torch.testing.assert_close(out["action_log_prob"].double(), lp, atol=1e-5, rtol=1e-6)
    # the unclamped draws really were outside the bounds for some rows, so clamping was exercised
    assert (u.float() != out["action"]).any()


@pytest.mark.parametrize(
    "ctx",
    [
        lambda: set_interaction_type(InteractionType.DETERMINISTIC),
        lambda: set_exploration_type(ExplorationType.DETERMINISTIC),
    ],
)
def test_deterministic_interaction_returns_the_mean(ctx):
    g = gen(0)
    ctrl = random_controller(g, 4, 3, 2)
    x = torch.randn(5, 3, generator=g)
    t = torch.tensor([0, 1, 2, 3, 3])
    with ctx():
        out = ctrl(td(x, t))
    mean = ctrl.mean_action(x.double(), t)
    torch.testing.assert_close(out["action"], mean.float())
    torch.testing.assert_close(
        out["action_log_prob"].double(), ctrl.log_prob(mean, x.double(), t), rtol=1e-5, atol=1e-5
    )
    # and random otherwise
    assert not torch.allclose(ctrl(td(x, t))["action"], mean.float())


def test_batched_controller_picks_the_condition():
    g = gen(1)
    a, b = random_controller(g, 4, 3, 2), random_controller(g, 4, 3, 2)
    both = LinearGaussianController(torch.stack([a.K, b.K]), torch.stack([a.k, b.k]), torch.stack([a.cov, b.cov]))
    assert both.in_keys == ["state", "step_count", "condition"]
    x = torch.randn(2, 3, generator=g)
    with set_interaction_type(InteractionType.DETERMINISTIC):
        out = both(td(x, [2, 2], cond=[1, 0]))
    torch.testing.assert_close(out["action"][0], b.mean_action(x[0].double(), torch.tensor(2)).float())
    torch.testing.assert_close(out["action"][1], a.mean_action(x[1].double(), torch.tensor(2)).float())
    torch.testing.assert_close(both[1].K, b.K)


def test_bad_inputs_raise():
    ctrl = random_controller(gen(2), 4, 3, 2)
    with pytest.raises(ValueError, match=r"step_count.*\[0, T=4\)"):
        ctrl(td(torch.zeros(1, 3), [4]))
    with pytest.raises(ValueError, match="non-finite"):
        ctrl(td(torch.full((1, 3), float("nan")), [0]))
    with pytest.raises(ValueError, match=r"'state' must have shape \(\.\.\., dX=3\)"):
        ctrl(td(torch.zeros(1, 2), [0]))
    with pytest.raises(ValueError, match="cov must be positive definite"):
        LinearGaussianController(ctrl.K, ctrl.k, -ctrl.cov)
    with pytest.raises(ValueError, match=r"k must have shape \(\.\.\., T, dU\)"):
        LinearGaussianController(ctrl.K, ctrl.k[:, :1], ctrl.cov)


def test_gains_are_buffers_and_precision_round_trips():
    ctrl = random_controller(gen(3), 4, 3, 2)
    assert {"K", "k", "cov", "scale_tril", "low", "high"} <= set(dict(ctrl.named_buffers()))
    assert TensorDict.from_module(ctrl)["K"].shape == (4, 2, 3)
    back = LinearGaussianController.from_precision(ctrl.K, ctrl.k, ctrl.precision)
    torch.testing.assert_close(back.cov, ctrl.cov)
    torch.testing.assert_close(back.scale_tril, ctrl.scale_tril)


def constant_controller(value, action_spec=None):
    T = HORIZON
    return LinearGaussianController(
        torch.zeros(T, DU, DX),
        torch.full((T, DU), value),
        0.01 * torch.eye(DU).expand(T, DU, DU),
        action_spec=action_spec,
    )


def test_runs_in_a_collector_with_feedback_and_clamping():
    env = make_env()
    g = gen(4)
    ctrl = random_controller(g, HORIZON, DX, DU, gain=2.0)
    ctrl = LinearGaussianController(ctrl.K, ctrl.k, ctrl.cov, action_spec=env.action_spec)
    col = Collector(
        make_env,
        ctrl,
        frames_per_batch=2 * HORIZON,
        total_frames=2 * HORIZON,
        exploration_type=ExplorationType.DETERMINISTIC,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(col))
    col.shutdown()
    t = batch["step_count"].squeeze(-1)
    assert t.tolist() == list(range(HORIZON)) * 2
    mean = ctrl.mean_action(batch["state"].double(), t)
    torch.testing.assert_close(batch["action"], mean.clamp(-1, 1).float())
    assert (mean.abs() > 1).any()  # the bounds of the env's action spec did bind
    # the next state is the env's response to the clamped action
    A = torch.tensor([[1.0, 0.1], [0.0, 1.0]])
    B = torch.tensor([[0.0], [0.1]])
    torch.testing.assert_close(batch["next", "state"], batch["state"] @ A.T + batch["action"] @ B.T)
    lp = ctrl.log_prob(mean, batch["state"].double(), t)
    torch.testing.assert_close(batch["action_log_prob"].double(), lp, rtol=1e-5, atol=1e-5)


def test_weight_update_reaches_multiprocess_workers():
    policy = constant_controller(0.5)
    col = MultiSyncCollector(
        [make_env, make_env],
        policy,
        frames_per_batch=2 * HORIZON,
        total_frames=-1,
        exploration_type=ExplorationType.DETERMINISTIC,
        auto_register_policy_transforms=False,
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
    )
    try:
        it = iter(col)
        first = next(it)
        assert torch.allclose(first["action"], torch.tensor(0.5))
        policy.copy_from(constant_controller(-0.25))
        stale = next(it)
        assert torch.allclose(stale["action"], torch.tensor(0.5))  # workers hold their own copy
        col.update_policy_weights_()
        fresh = next(it)
        assert torch.allclose(fresh["action"], torch.tensor(-0.25))
    finally:
        col.shutdown()


def test_copy_from_checks_shapes():
    a = random_controller(gen(5), 4, 3, 2)
    b = random_controller(gen(6), 5, 3, 2)
    with pytest.raises(ValueError, match=r"copy_from: K has shape \(4, 2, 3\), other has \(5, 2, 3\)"):
        a.copy_from(b)
    c = random_controller(gen(7), 4, 3, 2)
    a.copy_from(c)
    assert torch.equal(a.K, c.K) and torch.equal(a.scale_tril, c.scale_tril)
    assert math.isfinite(float(a.log_det_cov.sum()))

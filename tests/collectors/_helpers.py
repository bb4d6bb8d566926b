"""Shared pieces of the collector tests: policies of both kinds and TensorDict comparison."""

import copy

import torch
from tensordict.nn import InteractionType, TensorDictModule

from wnepo.collectors.rollouts import _condition_task
from wnepo.envs import make_env
from wnepo.envs.runtime_state import capture_env_state, dm_env_of
from wnepo.experts.ilqg import pd_stance_controller
from wnepo.policies import GaussianActor


def network_actor(seed=0):
    """The PPO policy of the biped (small hidden layers: the test is about data, not capacity)."""
    torch.manual_seed(seed)
    return GaussianActor(29, 6, hidden_sizes=[32, 32])


def mlp_module(seed=0):
    """A plain TensorDictModule (the direct call path of PolicyCaller)."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(29, 16), torch.nn.Tanh(), torch.nn.Linear(16, 6), torch.nn.Tanh())
    return TensorDictModule(net, in_keys=["observation"], out_keys=["action"])


def controller(env, horizon, seed=0, std=0.3):
    """The PD stance controller of iLQG's initialisation, with its own noise generator."""
    x0 = env.reset()["state"].to(torch.float64)
    model = dm_env_of(env).physics.model.ptr
    return pd_stance_controller(model, x0, horizon + 1, 30.0, 1.0, std, action_spec=env.action_spec,
                                generator=torch.Generator().manual_seed(seed))


def short_env(seed, **kw):
    """A biped with a 1 s horizon (40 steps), so that batches cross episode ends."""
    return make_env("biped", seed=seed, time_limit=1.0, **kw)


def assert_same(a, b):
    """Same keys, shapes, dtypes and values (exactly)."""
    keys_a, keys_b = set(a.keys(True, True)), set(b.keys(True, True))
    assert keys_a == keys_b, keys_a ^ keys_b
    assert a.batch_size == b.batch_size
    for key in keys_a:
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape, (key, x.dtype, y.dtype, x.shape, y.shape)
        assert torch.equal(x, y), (key, (x != y).sum())


def worker_reference(envs, ctrls, samples, horizon):
    """What the process/ray backends of ``controller_rollouts`` compute, run here on copies of the controllers
    and fresh envs restored to the given envs' states (which stay untouched)."""
    out = []
    for env, ctrl in zip(envs, ctrls, strict=True):
        gen = torch.Generator()
        gen.set_state(ctrl.generator.get_state())
        seed = int(torch.randint(0, 2**62, (), generator=gen))
        worker_ctrl = copy.copy(ctrl)
        worker_ctrl.generator = torch.Generator()
        args = {**env.make_env_args}
        episodes, _ = _condition_task(args, capture_env_state(env), worker_ctrl, seed, samples, horizon,
                                      InteractionType.RANDOM)
        out.append(episodes)
    return out

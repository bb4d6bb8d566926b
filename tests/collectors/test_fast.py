"""The fast collection path yields TorchRL's data: the plain ``Collector`` and ``env.rollout`` for both policy
kinds, bit for bit; one collector with W envs equals W worker processes; a collector restored from its
``state_dict`` mid-episode continues exactly; ``collector.backend`` is validated."""

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.collectors._helpers import (
    assert_same,
    controller,
    mlp_module,
    network_actor,
    short_env,
    worker_reference,
)
from wnepo.algos.base import EnvFactory
from wnepo.collectors import FastCollector, ProcessCollector, controller_rollouts, fast_rollout, make_collector
from wnepo.collectors.backends import validate_collector_config
from wnepo.collectors.rollouts import shutdown_pools
from wnepo.envs.runtime_state import capture_env_state, dm_env_of, restore_env_state

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FACTORY = EnvFactory("biped", {"seed": 3, "time_limit": 1.0})  # 40 steps an episode: batches cross resets


def batches(collector, n, seed=None):
    if seed is not None:
        torch.manual_seed(seed)  # the plain Collector draws the policy noise from the global generator
    out = []
    for batch in collector:
        out.append(batch)
        if len(out) == n:
            break
    collector.shutdown()
    return out


@pytest.mark.parametrize("make_policy", [network_actor, mlp_module], ids=["gaussian_actor", "tensordict_module"])
def test_fast_collector_yields_the_plain_collectors_batches(make_policy):
    policy = make_policy()
    plain = Collector(FACTORY, policy, frames_per_batch=60, total_frames=-1, auto_register_policy_transforms=False)
    plain.set_seed(5)
    plain.reset()
    fast = FastCollector(FACTORY, policy, frames_per_batch=60)
    fast.set_seed(5)
    fast.reset()
    expected, got = batches(plain, 3, seed=5), batches(fast, 3)
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)
        assert a.names == b.names == ["time"]
    flat = torch.cat(got)
    assert int(flat["next", "done"].sum()) >= 3  # episode ends inside and across batches
    assert flat["collector", "traj_ids"].unique().numel() >= 4


def test_fast_rollout_of_the_controller_equals_env_rollout():
    env_a, env_b = short_env(7, condition=1), short_env(7, condition=1)
    ctrl_a, ctrl_b = controller(env_a, 40, seed=2), controller(env_b, 40, seed=2)
    for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        for _ in range(3):
            with torch.no_grad(), set_exploration_type(mode):
                a = env_a.rollout(40, ctrl_a, break_when_any_done=True)
            with set_exploration_type(mode):
                b = fast_rollout(env_b, ctrl_b, 40)
            assert_same(a, b)
            assert a.names == b.names
    assert torch.equal(ctrl_a.generator.get_state(), ctrl_b.generator.get_state())
    # both envs stand in the same place afterwards: runtime states equal
    sa, sb = capture_env_state(env_a), capture_env_state(env_b)
    assert torch.equal(sa["physics"], sb["physics"]) and torch.equal(sa["random"]["keys"], sb["random"]["keys"])


def test_controller_rollouts_local_equals_the_env_rollout_loop():
    envs = [short_env(1 + i, condition=i) for i in range(2)]
    ctrls = [controller(e, 40, seed=0) for e in envs]
    ref_envs = [short_env(1 + i, condition=i) for i in range(2)]
    ref_ctrls = [controller(e, 40, seed=0) for e in ref_envs]
    recorded = []
    with set_exploration_type(ExplorationType.RANDOM):
        got = controller_rollouts(envs, ctrls, 2, 40, record=recorded.append)
        expected = [[env.rollout(40, c, break_when_any_done=True) for _ in range(2)]
                    for env, c in zip(ref_envs, ref_ctrls, strict=True)]
    assert len(recorded) == 4
    for eps_a, eps_b in zip(expected, got, strict=True):
        for a, b in zip(eps_a, eps_b, strict=True):
            assert_same(a, b)
    calls = iter([False, False, True])
    with set_exploration_type(ExplorationType.RANDOM):
        assert controller_rollouts(envs, ctrls, 2, 40, stop=lambda: next(calls)) is None


def test_controller_rollouts_in_worker_processes():
    envs = [short_env(1 + i, condition=i) for i in range(2)]
    ctrls = [controller(e, 40, seed=0) for e in envs]
    expected = worker_reference(envs, ctrls, 2, 40)
    with set_exploration_type(ExplorationType.RANDOM):
        got = controller_rollouts(envs, ctrls, 2, 40, backend="process", num_workers=2)
    shutdown_pools()
    for eps_a, eps_b in zip(expected, got, strict=True):
        for a, b in zip(eps_a, eps_b, strict=True):
            assert_same(a, b)
    # the envs here continue from where the workers' envs ended: their state is the last episode's last one
    for eps, env in zip(got, envs, strict=True):
        here = torch.from_numpy(dm_env_of(env).physics.tangent_state()).to(torch.float32)
        assert torch.equal(here, eps[-1]["next", "state"][-1])


def test_state_dict_restores_a_collector_mid_episode(tmp_path):
    policy = network_actor()
    original = FastCollector([FACTORY, FACTORY], policy, frames_per_batch=50)
    original.set_seed(11)
    first = original.next()
    assert not bool(first["next", "done"][:, -1].any())  # both envs are mid-episode at the cut
    path = tmp_path / "collector.pt"
    torch.save(original.state_dict(), path)
    expected = [original.next() for _ in range(3)]
    restored = FastCollector([FACTORY, FACTORY], policy, frames_per_batch=50)
    restored.set_seed(999)  # overwritten by the state
    restored.load_state_dict(torch.load(path, weights_only=True))
    got = [restored.next() for _ in range(3)]
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)
    original.shutdown()
    restored.shutdown()


def test_restore_env_state_on_the_plain_torchrl_env():
    env = short_env(2)
    carrier = env.rollout(13, break_when_any_done=False)[-1]["next"].clone()
    state = capture_env_state(env)

    def play():  # 30 random steps from the carrier; they cross the episode end (40 steps) and reset once
        torch.manual_seed(0)
        return env.rollout(30, auto_reset=False, tensordict=carrier.clone(), break_when_any_done=False)

    a = play()
    restore_env_state(env, state)
    b = play()
    assert bool(a["next", "done"].any())
    assert_same(a, b)


def test_local_envs_equal_worker_processes():
    policy = mlp_module()
    local = FastCollector([FACTORY, FACTORY], policy, frames_per_batch=80)
    local.set_seed(4)
    procs = ProcessCollector(FACTORY, policy, num_workers=2, frames_per_batch=80)
    procs.set_seed(4)
    try:
        expected, got = [local.next(), local.next()], [procs.rollout(), procs.rollout()]
        with torch.no_grad():
            policy.module[0].weight.mul_(0.5)
        local.update_policy_weights_()
        procs.update_policy_weights_()
        expected.append(local.next())
        got.append(procs.rollout())
    finally:
        procs.shutdown()
        local.shutdown()
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)
    ids = expected[0]["collector", "traj_ids"]
    assert set(ids[0].tolist()).isdisjoint(ids[1].tolist())  # trajectory ids unique across envs


@pytest.mark.parametrize(("block", "message"), [
    ({"backend": "slurm"}, "collector.backend='slurm' is unknown; valid: local, process, ray"),
    ({"num_workers": 0}, "collector.num_workers=0 must be an integer > 0"),
    ({"backend": "ray", "fast": False}, "collector.fast=false"),
    ({"ray": {"num_gpus": -1}}, "collector.ray.num_gpus=-1 must be a number >= 0"),
])
def test_collector_config_is_validated(block, message):
    from wnepo.errors import ConfigError

    cfg = OmegaConf.create({"backend": "local", "num_workers": 1, "frames_per_batch": 10, "fast": True, **block})
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        validate_collector_config(cfg)
    assert "\n" not in str(err.value)


def test_make_collector_local_backend_is_the_fast_collector():
    cfg = OmegaConf.create({"backend": "local", "num_workers": 2, "frames_per_batch": 41})
    collector = make_collector(cfg, FACTORY, mlp_module(), seed=0)
    assert isinstance(collector, FastCollector) and collector.frames_per_batch == 40
    assert collector.next().shape == (2, 20)
    collector.shutdown()

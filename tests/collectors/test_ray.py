"""``collector.backend=ray`` on a local Ray instance: two actors give the batches of the ``local`` backend with
two envs for the same seed, before and after a weight update, and the iLQG rollouts run as Ray tasks
exactly as the worker function computes them."""

import importlib.util

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.collectors._helpers import assert_same, controller, mlp_module, short_env, worker_reference
from wnepo.algos.base import EnvFactory
from wnepo.collectors import controller_rollouts, make_collector

pytestmark = [
    pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                       reason="ray is not installed (pip install -e '.[ray]')"),
    pytest.mark.usefixtures("one_torch_thread"),
]

FACTORY = EnvFactory("biped", {"seed": 3, "time_limit": 1.0})


@pytest.fixture(scope="module")
def local_ray():
    import ray

    # a fresh instance for these tests, on the loopback interface, whatever cluster runs here
    ray.init(address="local", num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def test_ray_backend_equals_the_local_backend(local_ray):
    block = {"num_workers": 2, "frames_per_batch": 80}
    local_policy, ray_policy = mlp_module(), mlp_module()
    local = make_collector(OmegaConf.create({"backend": "local", **block}), FACTORY, local_policy, seed=8)
    remote = make_collector(OmegaConf.create({"backend": "ray", **block}), FACTORY, ray_policy, seed=8)
    try:
        it = iter(remote)
        expected, got = [local.next(), local.next()], [next(it), next(it)]
        for policy in (local_policy, ray_policy):
            with torch.no_grad():
                policy.module[0].weight.mul_(0.5)
        local.update_policy_weights_()
        remote.update_policy_weights_()
        expected.append(local.next())
        got.append(next(it))
    finally:
        remote.shutdown()
        local.shutdown()
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)


def test_controller_rollouts_as_ray_tasks(local_ray):
    envs = [short_env(1 + i, condition=i) for i in range(2)]
    ctrls = [controller(e, 40, seed=0) for e in envs]
    expected = worker_reference(envs, ctrls, 2, 40)
    with set_exploration_type(ExplorationType.RANDOM):
        got = controller_rollouts(envs, ctrls, 2, 40, backend="ray")
    for eps_a, eps_b in zip(expected, got, strict=True):
        for a, b in zip(eps_a, eps_b, strict=True):
            assert_same(a, b)

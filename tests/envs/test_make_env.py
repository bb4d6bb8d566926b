"""The TorchRL side of the envs: specs, keys, seeding, pinned conditions, registration with dm_control."""

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from wnepo.envs import BIPED_DOMAIN, ENV_NAMES, make_env

ENVS = ["biped", "biped_mathworks", "walker-walk"]


@pytest.mark.parametrize("name", ENVS)
def test_check_env_specs(name):
    env = make_env(name, seed=0)
    check_env_specs(env, seed=0)


@pytest.mark.parametrize("name", ENVS)
def test_layout_is_float32_with_pipeline_keys(name):
    env = make_env(name, seed=0)
    td = env.rollout(5)
    assert td["observation"].dtype == torch.float32
    assert td["state"].dtype == torch.float32
    assert td["step_count"].squeeze(-1).tolist() == [0, 1, 2, 3, 4]
    assert td["condition"].squeeze(-1).tolist() == [-1] * 5
    physics = env.base_env._env.physics
    # The last "next" state is the simulator's current state, read independently.
    assert np.allclose(td["next", "torso_x"][-1].item(), physics.data.xipos[1, 0], atol=1e-6)
    assert td["next", "state"][-1, physics.model.nv:].numpy() == pytest.approx(physics.data.qvel, abs=1e-5)
    for key in ("done", "terminated", "truncated"):
        assert ("next", key) in td.keys(True)


def test_biped_observation_has_29_entries():
    env = make_env("biped", seed=0)
    assert env.observation_spec["observation"].shape == (29,)
    assert env.observation_spec["state"].shape == (24,)
    assert env.action_spec.shape == (6,)
    assert env.action_spec.space.low.min() == -1 and env.action_spec.space.high.max() == 1


def test_time_limit_is_truncation_and_fall_is_termination():
    # Zero torque stands for a couple of seconds (the joint damping slows the collapse): a 2 s limit
    # truncates after 80 steps of 25 ms.
    env = make_env("biped", seed=0, time_limit=2.0)
    td = env.reset()
    steps = 0
    while True:
        td["action"] = torch.zeros(6)
        td = env.step(td)
        steps += 1
        if td["next", "done"].item():
            break
        td = td["next"].clone()
    assert not td["next", "terminated"].item(), f"zero torque fell after {steps} steps"
    assert steps == 80 and td["next", "truncated"].item()

    random_td = env.rollout(1000, break_when_any_done=True)
    assert random_td.shape[0] < 400
    assert random_td["next", "terminated"][-1].item() and not random_td["next", "truncated"][-1].item()


def test_same_seed_same_rollout_different_seed_differs():
    def rollout(seed):
        env = make_env("biped", seed=seed)
        torch.manual_seed(123)
        return env.rollout(30, break_when_any_done=False)

    a, b, c = rollout(4), rollout(4), rollout(5)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert not torch.equal(a["next", "observation"], c["next", "observation"])


def test_pinned_condition_gives_the_same_initial_state_every_episode():
    env = make_env("biped", seed=0, condition=2)
    starts = [env.reset()["state"] for _ in range(4)]
    assert all(torch.equal(s, starts[0]) for s in starts)
    assert env.reset()["condition"].item() == 2
    other = make_env("biped", seed=0, condition=1).reset()["state"]
    assert not torch.equal(other, starts[0])
    # the same set of conditions in every process: another seed pins the same state
    assert torch.equal(make_env("biped", seed=99, condition=2).reset()["state"], starts[0])


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="valid names: biped, biped_mathworks, .*walker-walk"):
        make_env("bipd")


def test_condition_on_stock_task_is_rejected():
    with pytest.raises(ValueError, match="condition"):
        make_env("walker-walk", condition=0)


def test_env_names():
    assert ENV_NAMES[:2] == ("biped", "biped_mathworks")
    assert "walker-walk" in ENV_NAMES and "wnepo_biped-walk" not in ENV_NAMES


def test_registered_with_dm_control_suite_and_torchrl():
    from dm_control import suite
    from torchrl.envs import DMControlEnv

    env = suite.load(BIPED_DOMAIN, "walk", task_kwargs={"random": 0})
    ts = env.reset()
    assert ts.observation["observation"].shape == (29,)
    assert (BIPED_DOMAIN, "walk") in suite.ALL_TASKS
    assert "walk" in suite.TASKS_BY_DOMAIN[BIPED_DOMAIN]

    torchrl_env = DMControlEnv(BIPED_DOMAIN, "walk")
    td = torchrl_env.rollout(3)
    assert td["observation"].shape == (3, 29)


def test_overrides_reach_the_model():
    env = make_env("biped", joint_damping=0.25)
    assert env.base_env._env.physics.model.dof_damping[-1] == pytest.approx(0.25)

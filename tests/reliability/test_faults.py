"""Fault injection: non-finite observations, rewards and simulator states end the episode as terminated and are
counted; a non-finite loss skips its step; a non-finite dynamics-fit input and an indefinite Q_uu are absorbed
by the controller update; repeated faults stop the run after writing a checkpoint, with a message saying where.

(The unit-level guarantees behind the controller side are in tests/control/test_lqr.py,
``test_non_pd_quu_raises_eta_instead_of_failing`` and ``test_nan_never_passes_silently``, and
tests/algos/test_ilqg.py, ``test_non_finite_states_end_the_valid_part_and_are_noted``.)
"""

from __future__ import annotations

import csv
import logging
import math

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from torchrl.envs.utils import RandomPolicy

from wnepo.control import QuadraticCost
from wnepo.envs import make_env
from wnepo.faults import RunFault
from wnepo.metrics import episode_metrics
from wnepo.train import run_training


def compose_config(*overrides):
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=["+experiment=smoke", "progress=false", "eval.trials=1", *overrides])


def curve(run_dir):
    with open(run_dir / "curve.csv", newline="") as f:
        return list(csv.DictReader(f))


def rollout_with(inject, steps=30):
    """A random-action biped rollout in which ``inject(dm_env, step)`` runs before each control step."""
    env = make_env("biped", seed=0)
    dm_env = env.base_env._env
    original = dm_env.task.before_step
    count = {"step": 0}

    def before_step(action, physics):
        count["step"] += 1
        original(action, physics)
        inject(dm_env, count["step"])

    dm_env.task.before_step = before_step
    torch.manual_seed(0)
    return env.rollout(steps, RandomPolicy(env.action_spec), break_when_any_done=True)


def nan_velocity_at(step):
    def inject(dm_env, k):
        if k == step:
            dm_env.physics.data.qvel[3] = np.nan
    return inject


@pytest.mark.parametrize("kind", ["state", "observation", "reward"])
def test_a_non_finite_simulator_step_ends_the_episode_as_terminated(kind, caplog):
    env = make_env("biped", seed=0)
    task = env.base_env._env.task
    if kind == "state":
        episode = rollout_with(nan_velocity_at(7))
    else:
        name = "get_observation" if kind == "observation" else "get_reward"
        original = getattr(task, name)
        calls = {"n": 0}

        def poisoned(physics):
            calls["n"] += 1
            value = original(physics)
            if calls["n"] == (8 if kind == "observation" else 7):  # step 7 (reset observes, gets no reward)
                if kind == "observation":
                    value["observation"] = value["observation"] * np.nan
                else:
                    value = math.nan
            return value

        setattr(task, name, poisoned)
        torch.manual_seed(0)
        with caplog.at_level(logging.WARNING, logger="wnepo.envs.faults"):
            episode = env.rollout(30, RandomPolicy(env.action_spec), break_when_any_done=True)
        assert "simulator fault at control step 7" in caplog.text
    assert episode.shape[0] == 7
    assert bool(episode["next", "terminated"][-1]) and int(episode["next", "sim_fault"][-1]) == 1
    assert int(episode["next", "sim_fault"][:-1].sum()) == 0
    assert all(bool(torch.isfinite(v).all()) for v in episode.select("observation", "state", ("next", "reward"),
                                                                     ("next", "observation")).values(True, True))
    metrics = episode_metrics(episode)
    assert metrics.fault and metrics.fell
    # the next episode starts normally
    td = env.reset()
    assert int(td["sim_fault"]) == 0 and bool(torch.isfinite(td["observation"]).all())


def poison_biped_every_episode(monkeypatch, step, every=1):
    """Training envs whose physics blows up at control step ``step`` of every ``every``-th episode."""
    from wnepo.envs import factory

    original = factory._make_dm_env

    def make(name, **kwargs):
        dm_env = original(name, **kwargs)
        task, before = dm_env.task, dm_env.task.before_step
        state = {"episode": 0, "step": 0}
        init = task.initialize_episode

        def initialize_episode(physics):
            state["episode"] += 1
            state["step"] = 0
            init(physics)

        def before_step(action, physics):
            state["step"] += 1
            before(action, physics)
            if state["step"] == step and state["episode"] % every == 0:
                physics.data.qvel[3] = np.nan

        task.initialize_episode, task.before_step = initialize_episode, before_step
        return dm_env

    monkeypatch.setattr(factory, "_make_dm_env", make)


def test_a_run_with_simulator_blow_ups_completes_and_counts_them(tmp_path, monkeypatch):
    poison_biped_every_episode(monkeypatch, step=5, every=3)
    results = run_training(compose_config("algo=ppo", "budget.episodes=12"), tmp_path)
    rows = curve(tmp_path)
    assert results["episodes"] == 12 and len(rows) == 12
    faulted = [r for r in rows if r["fault"] == "True"]
    assert faulted and all(r["steps"] == "5" and r["fell"] == "True" for r in faulted)
    assert all(r["fault"] == "False" for r in rows if r["steps"] != "5")


def test_repeated_simulator_blow_ups_stop_the_run_after_a_checkpoint(tmp_path, monkeypatch):
    poison_biped_every_episode(monkeypatch, step=3)
    with pytest.raises(RunFault, match=r"episode ended by a simulator fault: 3 in a row.*fault\.pt"):
        run_training(compose_config("algo=ppo", "faults.max_consecutive=3"), tmp_path)
    state = torch.load(tmp_path / "checkpoints" / "fault.pt", weights_only=True)
    assert state["algo"] == "ppo" and len(curve(tmp_path)) == 3


def nan_losses(monkeypatch, first):
    """PPO losses that are NaN for the first ``first`` mini-batches."""
    from torchrl.objectives import ClipPPOLoss

    original = ClipPPOLoss.forward
    calls = {"n": 0}

    def forward(self, td):
        out = original(self, td)
        calls["n"] += 1
        if calls["n"] <= first:
            out.set("loss_objective", out["loss_objective"] * math.nan)
        return out

    monkeypatch.setattr(ClipPPOLoss, "forward", forward)
    return calls


def test_a_non_finite_loss_skips_its_step_with_a_warning(tmp_path, monkeypatch, caplog):
    calls = nan_losses(monkeypatch, first=2)
    with caplog.at_level(logging.WARNING, logger="wnepo.faults"):
        run_training(compose_config("algo=ppo", "algo.steps_per_iteration=500", "algo.epochs=4"), tmp_path)
    assert calls["n"] > 2
    assert caplog.text.count("non-finite PPO loss at update 1: the step is skipped") == 2
    from wnepo.algos.ppo import PPOAlgorithm  # noqa: F401  (the checkpoint is of this class)

    state = torch.load(tmp_path / "checkpoints" / "final.pt", weights_only=True)["state"]
    assert all(bool(torch.isfinite(p).all()) for p in state["actor"].values() if p.is_floating_point())


def test_repeated_non_finite_losses_stop_the_run_after_a_checkpoint(tmp_path, monkeypatch):
    nan_losses(monkeypatch, first=10**6)
    with pytest.raises(RunFault, match=r"non-finite PPO loss: 4 in a row, the last at update 1.*fault\.pt"):
        run_training(compose_config("algo=ppo", "faults.max_consecutive=4"), tmp_path)
    assert (tmp_path / "checkpoints" / "fault.pt").is_file()


def test_non_finite_dynamics_fit_inputs_and_an_indefinite_quu_are_absorbed(tmp_path, monkeypatch):
    """One rollout's states turn NaN and the cost turns concave in u: the iterations still end with finite
    controllers, the fault noted in iterations.csv."""
    from wnepo.control.biped_cost import BipedCost
    from wnepo.experts import ilqg

    original_pad = ilqg.pad_episodes

    def poisoned_pad(episodes, horizon, notes):
        episodes = [ep.clone() for ep in episodes]
        episodes[0]["next", "state"][4:] = math.nan
        return original_pad(episodes, horizon, notes)

    original_quadratize = BipedCost.quadratize

    def concave(self, X, U, mask=None):
        q = original_quadratize(self, X, U, mask) if mask is not None else original_quadratize(self, X, U)
        C = q.C.clone()
        C[..., 5:9, -6:, -6:] -= 50.0 * torch.eye(6, dtype=C.dtype)
        return QuadraticCost(C, q.c, q.c0)

    monkeypatch.setattr(ilqg, "pad_episodes", poisoned_pad)
    monkeypatch.setattr(BipedCost, "quadratize", concave)
    run_training(compose_config("algo=ilqg"), tmp_path)
    with open(tmp_path / "iterations.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and any("non-finite state" in r["notes"] for r in rows)
    assert all(math.isfinite(float(r["eta"])) for r in rows)
    state = torch.load(tmp_path / "checkpoints" / "final.pt", weights_only=True)["state"]
    assert all(bool(torch.isfinite(state[f"controller.{n}"]).all()) for n in ("K", "k", "cov"))


def test_repeated_non_finite_imitation_losses_stop_the_run_after_a_checkpoint(tmp_path, monkeypatch):
    from wnepo.gps import imitation

    monkeypatch.setattr(imitation, "_weighted_quadratic", lambda *args: torch.tensor(math.nan, requires_grad=True))
    with pytest.raises(RunFault, match=r"non-finite imitation loss: 3 in a row.*fault\.pt"):
        run_training(compose_config("algo=gps", "faults.max_consecutive=3"), tmp_path)
    assert (tmp_path / "checkpoints" / "fault.pt").is_file()

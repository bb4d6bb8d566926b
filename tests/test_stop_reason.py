"""``results.json``'s ``stop_reason``: which cap ended a run, read from the config, the counts and the method's
summary (hand-built cases as the oracle), and as a real run writes it."""

from __future__ import annotations

import json

import pytest
from omegaconf import OmegaConf

from wnepo.train import stop_reason


def _cfg(**overrides):
    """A config with the keys ``stop_reason`` reads; ``a__b=v`` sets ``a.b``."""
    cfg = {"budget": {"episodes": 100, "env_steps": None}, "algo": {"num_conditions": 4, "iterations": None,
                                                                     "stop_when_converged": True},
           "expert": {"episodes_per_condition": None}}
    cfg = OmegaConf.create(cfg)
    for key, value in overrides.items():
        OmegaConf.update(cfg, key.replace("__", "."), value)
    return cfg


@pytest.mark.parametrize(("overrides", "spent", "summary", "expected"), [
    ({}, "budget.episodes", {}, "budget.episodes"),
    ({"budget__env_steps": 4000}, "budget.env_steps", {}, "budget.env_steps"),
    ({}, "budget.episodes", {"stopped_by_time_limit": True}, "algo.time_limit_s"),
    ({}, None, {"stopped_by_time_limit": False}, "none of the caps"),
    ({"expert__episodes_per_condition": 5}, None, {"expert_episodes": 20}, "expert.episodes_per_condition"),
    ({"expert__episodes_per_condition": 5}, None, {"expert_episodes": 19}, "none of the caps"),
    ({}, None, {"ilqg_converged_iteration": 2}, "converged"),
    ({}, None, {"controllers_converged_iteration": 5}, "converged"),
    ({"algo__stop_when_converged": False}, None, {"controllers_converged_iteration": 5}, "none of the caps"),
    ({"algo__stop_when_converged": False, "algo__iterations": 3}, None, {"ilqg_converged_iteration": 2},
     "algo.iterations"),
    ({"algo__iterations": 3}, None, {"ilqg_converged_iteration": None}, "algo.iterations"),
])
def test_the_cap_that_ended_the_run_is_named(overrides, spent, summary, expected):
    """``spent`` is the recorder's :attr:`~wnepo.recording.EpisodeRecorder.spent_budget` (its own tests check
    which budget it names)."""
    assert stop_reason(_cfg(**overrides), spent, summary) == expected


def test_a_run_writes_its_stop_reason(tmp_path):
    from hydra import compose, initialize_config_module

    from wnepo.train import run_training

    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=["algo=ppo", "+experiment=smoke", "progress=false", "video=false",
                                           "logger.backend=none", "eval.trials=1", "budget.episodes=3",
                                           "budget.env_steps=null"])
    results = run_training(cfg, tmp_path)
    assert results["stop_reason"] == "budget.episodes"
    assert json.loads((tmp_path / "results.json").read_text())["stop_reason"] == "budget.episodes"

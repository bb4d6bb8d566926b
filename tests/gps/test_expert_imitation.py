"""The guided methods with ``expert=mpc``: Eq. 25's targets from the recorded laws, the imitation, the phase
switch at the expert's budget, the shared buffer D, and episodes shared between methods through the cache."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from wnepo.experts.mpc_source import controller_from_episode, expert_targets
from wnepo.gps.expert_imitation import with_expert_keys

#: A planner small enough for a test (3-step plans of 2 substeps) on 0.25 s episodes.
TINY = ["expert=mpc", "progress=false", "video=false", "logger.backend=none", "eval.trials=1",
        "env.options.time_limit=0.25", "algo.num_conditions=2", "expert.horizon=3", "expert.iterations=1",
        "expert.planner_substeps=2", "expert.threads=1"]


def _compose(*overrides):
    from hydra import compose, initialize_config_module

    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=[*TINY, *overrides])


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _random_episode(n=7, dU=6, dX=24, seed=0):
    """Random laws whose means at the states fall inside and outside the box [-1, 1]."""
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(n, dU, dU, generator=g)
    cov = a @ a.transpose(-1, -2) + 0.1 * torch.eye(dU)
    return TensorDict({"expert_K": torch.randn(n, dU, dX, generator=g), "expert_k": torch.randn(n, dU, generator=g),
                       "expert_cov": cov, "state": torch.randn(n, dX, generator=g)}, [n])


def test_expert_targets_are_the_recorded_law_at_the_recorded_state():
    episode = _random_episode()
    mean, precision, _ = expert_targets(episode)
    assert bool((mean.abs() == 1).any()) and bool((mean.abs() < 1).any())
    K, k, cov, x = (episode.get(key).double().numpy() for key in ("expert_K", "expert_k", "expert_cov", "state"))
    for t in range(episode.shape[0]):  # one step at a time, in numpy: the oracle
        np.testing.assert_allclose(mean[t].numpy(), np.clip(K[t] @ x[t] + k[t], -1, 1), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(precision[t].double().numpy() @ cov[t], np.eye(6), atol=1e-3)
    ctrl = controller_from_episode(episode, points=10)
    assert ctrl.T == 10 and torch.equal(ctrl.K[9], ctrl.K[6])
    assert torch.equal(ctrl.K[3], episode.get("expert_K")[3].double())


def test_a_rounded_indefinite_covariance_becomes_positive_definite_with_its_large_directions_kept():
    from wnepo.experts.mpc_source import COVARIANCE_FLOOR, expert_covariance

    q, _ = torch.linalg.qr(torch.randn(6, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64))
    evals = torch.tensor([1e-3, -1e-9, 1e-9, 0.5, 2.0, 10.0], dtype=torch.float64)
    cov = (q @ torch.diag(evals) @ q.T).unsqueeze(0)
    fixed = expert_covariance(TensorDict({"expert_cov": cov.float()}, [1]))[0]
    got = torch.linalg.eigvalsh(fixed)
    assert float(got.min()) >= 10.0 * COVARIANCE_FLOOR * 0.999
    torch.testing.assert_close(got[-3:], evals[-3:], rtol=1e-5, atol=1e-6)


def test_policy_steps_get_zero_expert_targets_of_the_experts_shapes():
    steps = with_expert_keys(TensorDict({"action": torch.ones(4, 6)}, [4]), 6)
    assert steps.get("expert_mean").shape == (4, 6) and steps.get("expert_precision").shape == (4, 6, 6)
    assert not steps.get("expert_precision").any()


@pytest.mark.parametrize("algo", ["gps", "we_gps"])
def test_gps_with_the_mpc_expert_imitates_its_episodes_and_stops_at_its_budget(tmp_path, algo):
    from wnepo.train import run_training

    results = run_training(_compose(f"algo={algo}", "expert.episodes_per_condition=3", "algo.badmm.policy_epochs=30",
                                    "budget.episodes=100"), tmp_path)
    assert results["episodes"] == 6 and results["gps_iterations"] == 3 and results["expert_episodes"] == 6
    assert results["stop_reason"] == "expert.episodes_per_condition"
    assert {r["source"] for r in _rows(tmp_path / "curve.csv")} == {"controller"}
    rows = _rows(tmp_path / "iterations.csv")
    assert [int(r["buffer_controller_trajectories"]) for r in rows] == [2, 4, 6]
    assert all(r["controller_cost_gap"] in ("inf", "") for r in rows)  # no controller step, no gap
    assert all(float(r["policy_kl"]) >= 0 for r in rows)
    fits = [[float(r["rmse"]) for r in _rows(tmp_path / "imitation.csv") if int(r["iteration"]) == k] for k in range(3)]
    assert all(len(f) == 30 and all(np.isfinite(f)) for f in fits)


def test_the_policy_step_lowers_eq25s_precision_weighted_error_on_the_experts_steps(tmp_path):
    """Oracle: Eq. 25's objective Σ_i (μ_θ(o_i) − μ_i)ᵀ C_i⁻¹ (μ_θ(o_i) − μ_i), evaluated here from the buffer,
    before and after the policy step (the unweighted RMSE it logs need not fall: C⁻¹ spans 1e-2…1e4)."""
    from wnepo.algos import RunContext, algorithm_class
    from wnepo.gps.trainer import controller_steps

    cfg = _compose("algo=gps", "algo.badmm.policy_epochs=100")
    algo = algorithm_class("gps")(cfg, RunContext(cfg=cfg, run_dir=tmp_path, recorder=None))
    trainer = algo.guidance.trainer
    trainer.step(imitate=False)
    data = controller_steps(trainer.buffer)
    assert data.shape[0] == 20 and bool((data.get("expert_mean").abs() <= 1).all())

    def weighted_error():
        with torch.no_grad():
            d = (algo.actor.mean(data.get("observation")) - data.get("expert_mean")).double()
        return float(torch.einsum("ni,nij,nj->n", d, data.get("expert_precision").double(), d).mean())

    before = weighted_error()
    rmses = trainer.imitate()
    assert len(rmses) == 100 and weighted_error() < 0.5 * before


def test_held_out_expert_episodes_are_never_trained_on_and_their_rmse_is_logged(tmp_path):
    """Each condition's last episode of 3 is held out: the buffer holds the first two iterations' episodes only;
    the held-out set is the third iteration's; its RMSE, recomputed here from the policy and the recorded laws
    (the oracle), is the logged one; and the normaliser counts no held-out observation."""
    from wnepo.algos import RunContext, algorithm_class
    from wnepo.gps.trainer import controller_steps

    cfg = _compose("algo=gps", "expert.episodes_per_condition=3", "expert.holdout_episodes=1",
                   "algo.badmm.policy_epochs=5")
    algo = algorithm_class("gps")(cfg, RunContext(cfg=cfg, run_dir=tmp_path, recorder=None))
    trainer = algo.guidance.trainer
    episodes = []
    entries = [trainer.step(record=episodes.append) for _ in range(3)]
    trained, held = episodes[:4], episodes[4:]
    assert trainer.source.counts == [3, 3]
    assert controller_steps(trainer.buffer).shape[0] == sum(ep.shape[0] for ep in trained)
    assert all(np.isnan(e.holdout_rmse) for e in entries[:2])
    assert torch.equal(trainer.holdout.get("observation"), torch.cat([ep.get("observation") for ep in held]))
    with torch.no_grad():
        diff = torch.cat([algo.actor.mean(ep.get("observation")) - expert_targets(ep)[0] for ep in held]).double()
    assert entries[2].holdout_rmse == pytest.approx(float(diff.square().mean().sqrt()), rel=1e-6)
    summary = algo.guidance.expert.summary()
    assert summary["expert_episodes_held_out"] == 2
    assert summary["holdout_rmse_final"] == pytest.approx(entries[2].holdout_rmse)
    if trainer.normalizer is not None:
        assert int(trainer.normalizer.count) == sum(ep.shape[0] for ep in trained)


def test_wnepo_with_the_mpc_expert_switches_at_its_budget_and_practises_on_both_sources(tmp_path):
    from wnepo.train import run_training

    results = run_training(_compose("algo=wnepo", "expert.episodes_per_condition=5", "budget.episodes=60",
                                    "algo.max_imitation_fraction=0.1", "algo.practice.controller_every=1",
                                    "algo.steps_per_iteration=100", "algo.mini_batch_size=100",
                                    "collector.frames_per_batch=100", "buffer.slice_len=10"), tmp_path)
    # the imitation cap (6 of 60 episodes) ends the imitation phase after 3 iterations of 2 expert episodes
    assert results["switch_reason"] == "imitation budget" and results["switch_episode"] == 6
    assert results["practice_updates"] > 2 and results["expert_episodes"] == 10  # 2 more iterations in practice
    rows = _rows(tmp_path / "iterations.csv")
    practice = [r for r in rows if r["phase"] == "practice"]
    assert len(practice) == 2
    assert int(practice[-1]["buffer_controller_trajectories"]) == 10
    assert int(practice[-1]["buffer_policy_trajectories"]) > 0
    sources = [r["source"] for r in _rows(tmp_path / "curve.csv")]
    assert sources[:6] == ["controller"] * 6 and "policy" in sources[6:] and sources.count("controller") == 10


def test_gps_ppo_with_the_mpc_expert_switches_when_the_expert_budget_is_spent(tmp_path):
    from wnepo.train import run_training

    results = run_training(_compose("algo=gps_ppo", "expert.episodes_per_condition=2", "budget.episodes=40",
                                    "algo.steps_per_iteration=100", "algo.mini_batch_size=100",
                                    "collector.frames_per_batch=100"), tmp_path)
    assert results["switch_reason"] == "expert budget" and results["switch_episode"] == 4
    assert results["episodes"] == 40


def test_the_guided_methods_reuse_the_episodes_algo_ilqg_computed(tmp_path):
    """Oracle: the same method without a cache. Condition i's expert env is seeded alike in every method, so
    a gps run finds every episode an ilqg run of the seed computed, and trains exactly as if it computed them."""
    from wnepo.train import run_training

    cache = f"expert.cache_dir={tmp_path / 'cache'}"
    common = ("expert.episodes_per_condition=2", "budget.episodes=100")
    run_training(_compose("algo=ilqg", cache, *common), tmp_path / "ilqg")
    cached = run_training(_compose("algo=gps", cache, *common), tmp_path / "gps_cached")
    assert cached["expert_episodes_cached"] == 4 and cached["expert_episodes_computed"] == 0
    plain = run_training(_compose("algo=gps", *common), tmp_path / "gps")
    drop = {"expert_episodes_cached", "expert_episodes_computed"}
    assert {k: v for k, v in cached.items() if k not in drop} == {k: v for k, v in plain.items() if k not in drop}
    assert _rows(tmp_path / "gps_cached" / "imitation.csv") == _rows(tmp_path / "gps" / "imitation.csv")
    assert json.loads((tmp_path / "gps" / "results.json").read_text())["expert"] == "mpc"

"""The guided methods (gps, we_gps, gps_ppo, wnepo): imitation targets from the current controllers, the
latched phase switch, the practice phase's mixed buffer, faults, config checks, and every method of §4.1.3
under ``+experiment=smoke``."""

import csv
import json
import math

import pytest
import torch
from hydra import compose, initialize_config_module

from wnepo.algos import RunContext, algorithm_class
from wnepo.algos.gps import PhaseSwitch, buffer_sources, fits_imitation_budget
from wnepo.buffers import SOURCE_CONTROLLER, SOURCE_POLICY, TRAJ_SOURCE_KEY
from wnepo.errors import ConfigError
from wnepo.gps.trainer import NonFinitePolicyError, buffer_contents
from wnepo.recording import EpisodeRecorder
from wnepo.reporting import PAPER_ORDER
from wnepo.runfiles import ITERATIONS_FIELDS
from wnepo.train import run_training, stop_reason

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: 0.25 s episodes (10 steps), two conditions of two rollouts: an iteration costs 4 episodes and 40 steps.
TINY = ["progress=false", "video=false", "logger.backend=none", "eval.trials=2", "env.options.time_limit=0.25",
        "algo.num_conditions=2", "algo.samples_per_condition=2", "algo.badmm.policy_epochs=3",
        "algo.actor.hidden_sizes=[32,32]"]


def compose_config(algo, *overrides):
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=[f"algo={algo}", *TINY, *overrides])


def build(tmp_path, algo, *overrides, episodes=40):
    cfg = compose_config(algo, f"budget.episodes={episodes}", "budget.env_steps=null", *overrides)
    recorder = EpisodeRecorder(tmp_path, max_episodes=episodes, progress=False)
    return algorithm_class(algo)(cfg, RunContext(cfg=cfg, run_dir=tmp_path, recorder=recorder))


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------------------------ switch logic


def test_phase_switch_latches_at_the_first_gap_within_tolerance():
    switch = PhaseSwitch(tol=1.0)
    gaps = [12.0, 3.5, float("nan"), 0.9, 40.0, 0.1]
    states = [switch.observe(g, k) for k, g in enumerate(gaps)]
    assert states == [False, False, False, True, True, True]
    assert switch.iteration == 3
    assert PhaseSwitch(tol=0.0).observe(-0.0, 0) and not PhaseSwitch(tol=0.5).observe(-0.6, 0)


@pytest.mark.parametrize("used,steps,expected", [((0, 0), None, True), ((30, 0), None, True), ((31, 0), None, False),
                                                 ((0, 0), 1000, True), ((0, 201), 1000, False)])
def test_imitation_budget_counts_episodes_and_capped_steps(used, steps, expected):
    # budget 100 episodes, fraction 0.5: an iteration of 20 episodes (at most 300 steps) must end by 50 / 500
    assert fits_imitation_budget(used[0], used[1], 20, 300, 100, steps, 0.5) is expected
    assert fits_imitation_budget(10**6, 10**6, 20, 300, 100, steps, None)


# ------------------------------------------------------------------------------------------------ targets


def test_targets_are_recomputed_from_the_current_controller_of_each_step(tmp_path):
    algo = build(tmp_path, "gps")
    trainer = algo.guidance.trainer
    trainer.collect()
    data = buffer_contents(trainer.buffer)
    assert data.shape[0] == 4 * 10 and set(data.get("condition").reshape(-1).tolist()) == {0, 1}
    # replace condition 1's controller by a known one and give it multipliers
    state = trainer.controllers.conditions[1]
    ctrl = state.controller
    g = torch.Generator().manual_seed(0)
    K = torch.randn(ctrl.K.shape, generator=g, dtype=torch.float64) * 0.1
    k = torch.randn(ctrl.k.shape, generator=g, dtype=torch.float64) * 0.1
    state.controller = type(ctrl)(K, k, ctrl.cov, **trainer.controllers.controller_kwargs)
    trainer.lambda_k[1] = torch.randn(trainer.lambda_k[1].shape, generator=g, dtype=torch.float64)
    target, precision = trainer.targets(data)
    for i in range(data.shape[0]):
        c, t = int(data["condition"][i]), int(data["step_count"][i])
        x = data["state"][i].to(torch.float64)
        ctl = trainer.controllers.conditions[c].controller
        expected = ctl.K[t] @ x + ctl.k[t] - ctl.cov[t] @ trainer.lambda_k[c, t] / trainer.nu[c, t]
        torch.testing.assert_close(target[i], expected)
        torch.testing.assert_close(precision[i], torch.linalg.inv(ctl.cov[t]))


def test_one_iteration_imitates_sets_eq24_sigma_and_moves_the_duals(tmp_path):
    algo = build(tmp_path, "gps")
    trainer = algo.guidance.trainer
    first = trainer.step()
    assert len(first.imitation_rmse) == 3 and first.imitation_rmse[-1] < first.imitation_rmse[0]
    # Eq. 24: sigma^2 = 1 / mean precision (diagonal of the state-independent head)
    data = buffer_contents(trainer.buffer)
    _, precision = trainer.targets(data)
    expected = torch.linalg.inv(precision.mean(0)).diagonal().sqrt()
    std = algo.actor.std(data.get("observation")[:5]).detach()
    torch.testing.assert_close(std, expected.float().expand_as(std), rtol=1e-4, atol=1e-6)
    lam_before = trainer.lambda_k.clone()
    second = trainer.step()
    assert second is not None and not torch.equal(trainer.lambda_k, lam_before)
    assert len(algo.guidance.expert.setup.trainer.conditions) == 2 and trainer.iteration == 2


def test_a_non_finite_policy_stops_with_the_iteration_and_observation(tmp_path):
    algo = build(tmp_path, "gps")
    trainer = algo.guidance.trainer
    trainer.step()
    with torch.no_grad():
        algo.actor.net.mean_head.bias.fill_(float("nan"))
    (tmp_path / "checkpoints").mkdir(exist_ok=True)
    with pytest.raises(NonFinitePolicyError, match=r"iteration 1: the policy returned a non-finite action for the "
                                                   r"observation \[-?\d"):
        algo.guidance.iterate("imitation")
    assert (tmp_path / "checkpoints" / "fault.pt").is_file()


# ------------------------------------------------------------------------------------------------ practice phase


def test_wnepo_practice_draws_from_a_buffer_of_controller_and_policy_trajectories(tmp_path, monkeypatch):
    algo = build(tmp_path, "wnepo", "algo.mini_batch_size=50", "algo.steps_per_iteration=100", "buffer.slice_len=10",
                 "algo.practice.controller_every=1", "algo.switch_tol=1e9", "collector.frames_per_batch=50",
                 episodes=40)
    seen = []
    sample = algo.buffer.sample

    def spy(*args, **kwargs):
        batch = sample(*args, **kwargs)
        seen.append((buffer_sources(algo.buffer), batch.get(TRAJ_SOURCE_KEY).unique().tolist()))
        return batch

    monkeypatch.setattr(algo.buffer, "sample", spy)
    algo.train()
    assert algo.phase == "practice" and algo.run.summary["switch_episode"] == 4
    assert algo.run.summary["switch_iteration"] == 0
    assert algo.run.summary["switch_reason"] == "converged" and algo.practice_updates >= 1
    assert seen, "the practice phase never sampled the buffer"
    held, _ = seen[-1]
    assert held.controller_trajectories >= 4 and held.policy_trajectories >= 1
    assert held.score_min <= held.score_mean <= held.score_max
    assert any(set(sources) == {SOURCE_CONTROLLER, SOURCE_POLICY} for _, sources in seen)
    rows = read_csv(tmp_path / "iterations.csv")
    assert [r["phase"] for r in rows][:1] == ["imitation"] and "practice" in [r["phase"] for r in rows]


# ------------------------------------------------------------------------------------------------ config checks


@pytest.mark.parametrize("algo,override,match", [
    ("gps", "algo.badmm.target_form=halfway", "algo.badmm.target_form='halfway' is unknown; valid: derived, cbfinn"),
    ("gps", "algo.badmm.nu_schedule=sometimes", "algo.badmm.nu_schedule='sometimes' is unknown"),
    ("gps", "algo.badmm.init_nu=0", "algo.badmm.init_nu=0 must be a number > 0"),
    ("we_gps", "buffer=fifo", "algo=we_gps trains on the weighted buffer"),
    ("wnepo", "algo.switch_tol=-1", "algo.switch_tol=-1 must be a number >= 0"),
    ("wnepo", "buffer=fifo", "algo=wnepo keeps its experiences in the weighted buffer D"),
    ("wnepo", "algo.practice.critic_warmup_steps=-1", "algo.practice.critic_warmup_steps=-1 must be an integer >= 0"),
    ("gps_ppo", "algo.max_imitation_fraction=2", "algo.max_imitation_fraction=2 must be a number in"),
    ("gps_ppo", "algo.stop_when_converged=true", "algo=gps_ppo switches to PPO where the controllers converge"),
    ("wnepo", "algo.stop_when_converged=true", "algo=wnepo switches to PPO where the controllers converge"),
    ("gps_ppo", "algo.switch_std=0", "algo.switch_std=0 must be null (keep the imitated σ of Eq. 24) or a number in"),
    ("wnepo", "algo.switch_std=9", "algo.switch_std=9 must be null"),
    ("wnepo", "algo.switch_std=wide", "algo.switch_std='wide' must be null"),
])
def test_config_checks_name_the_key(algo, override, match):
    cfg = compose_config(algo, override)
    with pytest.raises(ConfigError, match=match.replace("(", r"\(").replace(")", r"\)")):
        algorithm_class(algo).validate_config(cfg)


# ------------------------------------------------------------------------------------------------ smoke runs


@pytest.mark.parametrize("algo", PAPER_ORDER)
def test_every_method_completes_under_the_smoke_experiment(tmp_path, algo):
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"algo={algo}", "+experiment=smoke", "progress=false",
                                           "logger.backend=none"])
    run_training(cfg, tmp_path)
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["algo"] == algo and results["episodes"] == 60
    # the report tells imitation weightings apart by this key (wnepo.reporting.method_id)
    assert results["imitation_weights"] == ("precision" if algo in ("gps", "we_gps", "gps_ppo", "wnepo") else None)
    assert (tmp_path / "curve.png").is_file() and (tmp_path / "eval_trials.csv").is_file()
    if algo in ("ilqg", "gps", "we_gps", "gps_ppo", "wnepo"):
        rows = read_csv(tmp_path / "iterations.csv")
        assert rows and set(ITERATIONS_FIELDS) <= set(rows[0])
    if algo in ("gps", "we_gps", "gps_ppo", "wnepo"):
        rows = read_csv(tmp_path / "iterations.csv")
        assert all(r["policy_return"] != "" for r in rows if r["phase"] == "imitation")
        assert read_csv(tmp_path / "imitation.csv")
    if algo in ("gps_ppo", "wnepo"):
        assert results["switch_episode"] is not None and results["policy_updates"] >= 1


def test_gps_brings_the_policy_within_ten_percent_of_the_controllers_cost(tmp_path):
    """On the biped cut to 0.5 s (a small task: stand, keep the posture), after three BADMM iterations the noise-free
    policy's cost (minus its return) is within 10% of the noise-free controllers'."""
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=["algo=gps", "+experiment=smoke", "progress=false", "logger.backend=none"])
    run_training(cfg, tmp_path)
    last = read_csv(tmp_path / "iterations.csv")[-1]
    policy_cost, controller_cost = -float(last["policy_return"]), -float(last["deterministic_return"])
    assert abs(policy_cost - controller_cost) <= 0.1 * abs(controller_cost)
    assert float(last["imitation_rmse"]) < 0.05


def test_the_fault_checkpoint_restores_the_whole_method(tmp_path):
    algo = build(tmp_path, "wnepo")
    algo.guidance.iterate("imitation")
    with torch.no_grad():
        algo.actor.net.mean_head.bias.fill_(float("nan"))
    with pytest.raises(NonFinitePolicyError, match="checkpoint written to"):
        algo.guidance.iterate("imitation")
    (tmp_path / "fresh").mkdir()
    fresh = build(tmp_path / "fresh", "wnepo")
    fresh.load_checkpoint(tmp_path / "checkpoints" / "fault.pt")
    torch.testing.assert_close(fresh.guidance.trainer.lambda_k, algo.guidance.trainer.lambda_k)
    assert len(fresh.buffer) == len(algo.buffer) > 0


@pytest.mark.parametrize("algo_name", ["gps", "wnepo"])
def test_final_checkpoint_holds_the_trained_method_and_the_run_checkpoint_the_rest(tmp_path, algo_name):
    algo = build(tmp_path, algo_name)
    algo.guidance.iterate("imitation")
    final = torch.load(algo.save_checkpoint(tmp_path / "final.pt"), weights_only=True)["state"]
    run = torch.load(algo.save_checkpoint(tmp_path / "run.pt", run=True), weights_only=True)["state"]
    parts = (".dynamics.", ".cost.", ".prior.")
    fit_keys = [k for k in run["badmm"]["controllers"] if any(part in k for part in parts)]
    assert fit_keys and not set(fit_keys) & set(final["badmm"]["controllers"])
    assert "priors" in run["badmm"] and "priors" not in final["badmm"]
    assert {"buffer", "guidance.buffer"} & set(run) and not {"buffer", "guidance.buffer"} & set(final)

    (tmp_path / "fresh").mkdir()
    fresh = build(tmp_path / "fresh", algo_name)
    fresh.load_checkpoint(tmp_path / "final.pt")
    obs = torch.randn(5, 29)
    with torch.no_grad():
        torch.testing.assert_close(fresh.actor.mean(obs), algo.actor.mean(obs))
    for mine, theirs in zip(fresh.guidance.trainer.controllers.conditions, algo.guidance.trainer.controllers.conditions,
                            strict=True):
        torch.testing.assert_close(mine.controller.K, theirs.controller.K)


def test_nu_moves_only_on_rows_with_live_samples(tmp_path):
    algo = build(tmp_path, "gps", "algo.badmm.nu_schedule=adaptive")
    trainer = algo.guidance.trainer
    trainer.step()
    episodes = trainer.collect()
    samples, _ = trainer.controllers.summarise(episodes)
    from wnepo.gps.trainer import _episode_observations

    observations = [_episode_observations(eps, trainer.controllers.points) for eps in episodes]
    for smp in samples:  # every sample "falls" after step 3: rows 4.. have no live sample
        smp.mask[:, 4:] = False
    before = trainer.nu.clone()
    for _ in range(3):
        trainer.dual_step(samples, observations)
    torch.testing.assert_close(trainer.nu[:, 4:], before[:, 4:])
    assert not torch.equal(trainer.nu[:, :4], before[:, :4])


def test_practice_controllers_never_overspend_the_budget(tmp_path):
    algo = build(tmp_path, "wnepo", "algo.mini_batch_size=50", "algo.steps_per_iteration=50", "buffer.slice_len=10",
                 "algo.practice.controller_every=1", "algo.switch_tol=1e9", "collector.frames_per_batch=50",
                 episodes=24)
    algo.train()
    recorder = algo.run.recorder
    assert recorder.episodes <= 24
    policy_steps = sum(int(t.shape[0]) for t in algo.buffer.storage.trajectories()
                       if int(t.get(TRAJ_SOURCE_KEY)[0]) == SOURCE_POLICY)
    assert policy_steps <= recorder.env_steps


@pytest.mark.parametrize("algo_name", ["gps", "we_gps"])
def test_stop_when_converged_ends_gps_at_the_first_converged_iteration(tmp_path, algo_name):
    """With a tolerance every gap meets, Algorithm 1 line 10's test passes on iteration 0: the run stops there
    (4 of its 40 episodes) and says so; without ``algo.stop_when_converged`` the same run spends the budget."""
    (tmp_path / "stop").mkdir()
    algo = build(tmp_path / "stop", algo_name, "algo.stop_when_converged=true", "algo.converge_tol=1e12")
    algo.train()
    assert algo.run.recorder.episodes == 4 and len(algo.guidance.history) == 1
    assert algo.run.summary["controllers_converged_iteration"] == 0
    assert stop_reason(algo.cfg, algo.run.recorder.spent_budget, algo.run.summary) == "converged"
    algo.train()  # as a resumed run: it stays stopped
    assert algo.run.recorder.episodes == 4
    (tmp_path / "go").mkdir()
    algo = build(tmp_path / "go", algo_name, "algo.converge_tol=1e12", episodes=12)
    algo.train()
    assert algo.run.recorder.episodes == 12 and len(algo.guidance.history) == 3
    assert stop_reason(algo.cfg, algo.run.recorder.spent_budget, algo.run.summary) == "budget.episodes"


@pytest.mark.parametrize("algo_name", ["gps_ppo", "wnepo"])
@pytest.mark.parametrize("switch_std", [None, 0.6])
def test_the_switch_sets_sigma_to_switch_std_or_keeps_the_imitated_one(tmp_path, monkeypatch, algo_name, switch_std):
    switch_now = "algo.switch_tol=1e9" if algo_name == "wnepo" else "algo.converge_tol=1e12"  # after iteration 0
    algo = build(tmp_path, algo_name, f"algo.switch_std={'null' if switch_std is None else switch_std}", switch_now,
                 "algo.max_imitation_fraction=null", episodes=8)
    second_phase = type(algo).__mro__[1]  # PPO (gps_ppo) or WE-PPO (wnepo), to which the switch hands over
    observations = torch.randn(3, algo.actor.net.hidden[0].in_features)
    stds = []
    monkeypatch.setattr(second_phase, "train", lambda self: stds.append(self.actor.std(observations).detach()))
    algo.train()
    assert len(stds) == 1, "the run never reached its PPO phase"
    imitated = algo.guidance.history[-1].policy_std  # mean over the action dimensions
    assert torch.allclose(stds[0], stds[0][:1].expand_as(stds[0]))  # state-independent either way
    if switch_std is None:
        assert float(stds[0].mean()) == pytest.approx(imitated, rel=1e-5)
    else:
        assert torch.allclose(stds[0], torch.full_like(stds[0], switch_std), rtol=1e-6)
    assert abs(imitated - 0.6) > 0.05  # Eq. 24's σ differs from the value set, so the test tells them apart
    assert algo.run.summary["switch_std"] == switch_std and algo.run.summary["imitated_std"] == pytest.approx(imitated)


def test_a_run_that_never_switches_records_null_switch_entries(tmp_path):
    algo = build(tmp_path, "wnepo", "algo.switch_tol=0", "algo.max_imitation_fraction=null", episodes=8)
    algo.train()
    assert algo.phase == "imitation"
    assert {k: algo.run.summary[k] for k in ("switch_episode", "switch_reason", "switch_iteration")} == {
        "switch_episode": None, "switch_reason": None, "switch_iteration": None}


def test_critic_warm_up_trains_the_critic_only_on_sequences_of_d(tmp_path):
    algo = build(tmp_path, "wnepo", "algo.mini_batch_size=20", "buffer.slice_len=10")
    algo.guidance.iterate("imitation")  # 4 episodes of 10 steps in D
    actor_before = [p.detach().clone() for p in algo.actor.parameters()]
    critic_before = [p.detach().clone() for p in algo.critic.parameters()]
    losses = algo.warm_up_critic(30)
    assert len(losses) == 30 and all(map(math.isfinite, losses))
    assert all(torch.equal(a, b) for a, b in zip(actor_before, algo.actor.parameters(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(critic_before, algo.critic.parameters(), strict=True))
    assert algo.warm_up_critic(0) == []


def test_gps_trains_on_a_fifo_of_the_weighted_buffers_transition_capacity_and_we_gps_on_the_weighted(tmp_path):
    gps = build(tmp_path, "gps")
    assert gps.guidance.buffer.storage.max_size == 600 * 10  # buffer.capacity trajectories x 10-step episodes
    assert not hasattr(gps.guidance.buffer.storage, "trajectories")
    (tmp_path / "we").mkdir()
    we_gps = build(tmp_path / "we", "we_gps")
    assert hasattr(we_gps.guidance.buffer.storage, "trajectories")
    for algo in (gps, we_gps):
        algo.guidance.trainer.collect()
        held = buffer_sources(algo.guidance.buffer)
        assert (held.transitions, held.controller_trajectories, held.policy_trajectories) == (40, 4, 0)


@pytest.mark.parametrize("algo_name", ["gps", "we_gps", "gps_ppo", "wnepo"])
def test_each_guided_method_names_itself_and_its_expert_in_its_figures(tmp_path, algo_name):
    assert build(tmp_path, algo_name).run_label == f"{algo_name} (fitted dynamics)"

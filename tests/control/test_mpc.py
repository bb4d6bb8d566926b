"""The receding-horizon iLQG expert (``wnepo.control.mpc``) against independent oracles.

* on a linear point mass (whole control steps known in closed form) the first gain of a long-horizon plan is
  the infinite-horizon LQR gain of ``scipy.linalg.solve_discrete_are``;
* with |u| <= 1 active, the full-horizon box-constrained iLQR reaches the optimum of the same problem solved
  as a bounded QP by ``scipy.optimize.minimize`` (L-BFGS-B), and receding-horizon MPC comes within a few %;
* ``box_qp`` against L-BFGS-B on random QPs;
* the recorded laws reproduce the executed actions through ``LinearGaussianController``, C_t is SPD;
* the line search rejects every candidate of a wrong-signed gradient (never a cost increase);
* ``BipedMPCCost`` equals ``BipedCost`` (torch) and its derivatives equal finite differences;
* bad settings and shapes raise ValueErrors naming the value.
"""

import mujoco
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import torch

from tests.control.test_mujoco_dynamics import POINT_MASS_XML, point_mass_jacobians
from wnepo.control.biped_cost import BipedCost, BipedShaping
from wnepo.control.mpc import BipedMPCCost, MPCExpert, MPCSettings, QuadraticTrackingCost, box_qp

N_SUB = 5
Q = np.diag([4.0, 2.0, 0.2, 0.1])
R = np.diag([0.05, 0.02])


def point_mass_expert(settings, goal=(0.0, 0.0, 0.0, 0.0), bound=100.0):
    model = mujoco.MjModel.from_xml_string(POINT_MASS_XML)
    cost = QuadraticTrackingCost(Q, R, np.asarray(goal, dtype=np.float64))
    return MPCExpert(model, cost, settings, n_substeps=N_SUB, action_low=-bound, action_high=bound)


def test_long_horizon_gain_is_the_riccati_gain():
    settings = MPCSettings(horizon=120, iterations=1, replan_every=1, threads=1, mu_init=1e-12, mu_min=1e-12)
    expert = point_mass_expert(settings)
    x0 = np.array([0.3, -0.2, 0.1, 0.05])
    step = expert.act_state(x0, 0)
    A, B = point_mass_jacobians(N_SUB)
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)  # S = Q + P: the cost sits on x_{t+1}
    K_dare = -np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    np.testing.assert_allclose(step.K, K_dare, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(step.mean, K_dare @ x0, rtol=1e-5, atol=1e-7)  # goal 0: no offset
    # C_0 = Q_uu^-1 = (R + Bᵀ S B)^-1 at the converged value function
    np.testing.assert_allclose(step.cov, np.linalg.inv(R + B.T @ S @ B), rtol=1e-5)


def _qp_optimum(x0, goal, T, bound):
    """The bounded QP over the T actions of the linear point mass, by L-BFGS-B (the oracle)."""
    A, B = point_mass_jacobians(N_SUB)

    def f(flat):
        U = flat.reshape(T, 2)
        x, J, xs = x0, 0.0, []
        for t in range(T):
            x = A @ x + B @ U[t]
            xs.append(x)
            e = x - goal
            J += 0.5 * U[t] @ R @ U[t] + 0.5 * e @ Q @ e
        # gradient by the adjoint
        g = np.zeros((T, 2))
        lam = np.zeros(4)
        for t in range(T - 1, -1, -1):
            lam = Q @ (xs[t] - goal) + lam
            g[t] = R @ U[t] + B.T @ lam
            lam = A.T @ lam
        return J, g.ravel()

    res = scipy.optimize.minimize(f, np.zeros(2 * T), jac=True, method="L-BFGS-B",
                                  bounds=[(-bound, bound)] * (2 * T), options={"ftol": 1e-14, "gtol": 1e-10,
                                                                               "maxiter": 5000})
    return res.fun, res.x.reshape(T, 2)


def test_box_constrained_full_horizon_ilqr_matches_the_qp_and_mpc_is_close():
    T, bound = 40, 1.0
    goal = np.array([1.0, -0.5, 0.0, 0.0])
    x0 = np.zeros(4)
    J_qp, U_qp = _qp_optimum(x0, goal, T, bound)
    assert np.abs(U_qp).max() == pytest.approx(bound)  # the bounds are active
    full = point_mass_expert(MPCSettings(horizon=T, iterations=15, replan_every=T, threads=1), goal, bound)
    full.act_state(x0, 0)
    assert full.plan["J"] == pytest.approx(J_qp, rel=1e-6)
    assert np.abs(full.plan["U"]).max() <= bound

    mpc = point_mass_expert(MPCSettings(horizon=20, iterations=2, replan_every=2, threads=2), goal, bound)
    x, J = x0, 0.0
    for t in range(T):
        u = mpc.act_state(x, t).action
        assert np.abs(u).max() <= bound
        x = mpc.simulate(x, u)
        J += float(mpc.cost.action(u) + mpc.cost.state(x))
    assert J_qp <= J <= 1.05 * J_qp
    A, B = point_mass_jacobians(N_SUB)
    x_qp = x0
    for u in U_qp:
        x_qp = A @ x_qp + B @ u
    assert np.linalg.norm(x[:2] - goal[:2]) < 0.2 * np.linalg.norm(x0[:2] - goal[:2])  # most of the way there
    assert np.linalg.norm(x[:2] - x_qp[:2]) < 0.1  # and about where the optimal open-loop plan ends


def test_box_qp_matches_lbfgsb():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = 6
        M = rng.normal(size=(n, n))
        H = M @ M.T + 0.1 * np.eye(n)
        g = 3 * rng.normal(size=n)
        lo, hi = -rng.uniform(0.1, 1, n), rng.uniform(0.1, 1, n)
        x, free, _ = box_qp(H, g, lo, hi)
        res = scipy.optimize.minimize(lambda z, H=H, g=g: (0.5 * z @ H @ z + g @ z, H @ z + g), np.zeros(n), jac=True,
                                      method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)),
                                      options={"ftol": 1e-15, "gtol": 1e-12})
        np.testing.assert_allclose(x, res.x, atol=1e-5)
        assert np.all(free == ((x > lo) & (x < hi)))


def test_recorded_laws_reproduce_the_executed_actions_and_cov_is_spd():
    goal = np.array([1.0, -0.5, 0.0, 0.0])
    expert = point_mass_expert(MPCSettings(horizon=15, iterations=2, replan_every=3, threads=1), goal, 1.0)
    x, X, U = np.zeros(4), [], []
    for t in range(12):
        X.append(x)
        step = expert.act_state(x, t)
        U.append(step.action)
        if step.replanned:  # the law's mean at the replan state is the plan's first (clipped) action
            np.testing.assert_allclose(step.mean, expert.plan["U"][0], atol=1e-12)
        x = expert.simulate(x, step.action)
    ctrl = expert.controller(points=13)
    assert ctrl.T == 13
    mean = ctrl.mean_action(torch.tensor(np.array(X)), torch.arange(12)).numpy()
    np.testing.assert_allclose(np.clip(mean, -1, 1), np.array(U), atol=1e-12)
    for s in expert.history:
        np.testing.assert_allclose(s.cov, s.cov.T, atol=1e-12)
        assert np.linalg.eigvalsh(s.cov).min() > 0
    assert [s.replanned for s in expert.history] == [t % 3 == 0 for t in range(12)]


class _WrongGradient(QuadraticTrackingCost):
    """Reports the negated gradient: every line-search candidate goes uphill."""

    def state_derivatives(self, X):
        lx, lxx = super().state_derivatives(X)
        return -lx, lxx

    def action_derivatives(self, U):
        lu, luu = super().action_derivatives(U)
        return -lu, luu


def test_line_search_never_accepts_a_cost_increase():
    model = mujoco.MjModel.from_xml_string(POINT_MASS_XML)
    goal = np.array([1.0, -0.5, 0.0, 0.0])
    settings = MPCSettings(horizon=10, iterations=3, replan_every=1, threads=2)
    expert = MPCExpert(model, _WrongGradient(Q, R, goal), settings, n_substeps=N_SUB)
    expert.act_state(np.zeros(4), 0)
    assert expert.stats.accepted == 0 and expert.stats.cost_increases_rejected == 3
    np.testing.assert_allclose(expert.plan["U"], 0.0)  # the seed plan (u = 0) was kept
    # with the right gradient, each iteration's cost never rises
    good = point_mass_expert(settings, goal, 1.0)
    good.act_state(np.zeros(4), 0)
    x0 = np.zeros(4)
    costs = [good.plan["J"]]
    for _ in range(5):
        good.iterate(x0, good.sim.qpos_of(x0))
        costs.append(good.plan["J"])
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False))


def test_biped_cost_matches_the_torch_cost_and_its_derivatives():
    shaping = BipedShaping(posture=5, angular_velocity=0.01, tilt_barrier=1000, tilt_limit=0.25,
                           height_barrier=1000, height_limit=-0.03, speed_cap_weight=5, speed_cap=0.4)
    T = 6
    ref = BipedCost(horizon=T, shaping=shaping)
    mine = BipedMPCCost(duration_reward=25.0 / T, shaping=shaping)
    rng = np.random.default_rng(3)
    X = rng.normal(scale=0.3, size=(2, T + 1, 24))
    U = rng.uniform(-1, 1, size=(2, T + 1, 6))
    U[:, -1] = 0.0
    total_ref = ref(torch.tensor(X), torch.tensor(U)).sum(-1).numpy()
    total = mine.action(U[:, :T]).sum(-1) + mine.state(X[:, 1:]).sum(-1)
    np.testing.assert_allclose(total, total_ref, rtol=1e-10)
    plain_ref = ref.reward_part(torch.tensor(X), torch.tensor(U)).sum(-1).numpy()
    np.testing.assert_allclose(mine.action(U[:, :T]).sum(-1) + mine.reward_state(X[:, 1:]).sum(-1), plain_ref,
                               rtol=1e-10)
    x = X[0, 1]
    lx, lxx = mine.state_derivatives(x[None])
    eps = 1e-6
    fd = np.array([(mine.state(x + eps * e) - mine.state(x - eps * e)) / (2 * eps) for e in np.eye(24)])
    np.testing.assert_allclose(lx[0], fd, rtol=1e-5, atol=1e-6)
    fd2 = np.array([(mine.state_derivatives((x + eps * e)[None])[0][0] - mine.state_derivatives(
        (x - eps * e)[None])[0][0]) / (2 * eps) for e in np.eye(24)])
    np.testing.assert_allclose(lxx[0], fd2, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"horizon": 0}, "horizon"), ({"horizon": 5, "replan_every": 6}, "replan_every=6"),
     ({"iterations": 0}, "iterations"), ({"line_search": (1.0, 2.0)}, "line_search"),
     ({"planner_model": "exact"}, "planner_model"), ({"fd_eps": 0.0}, "fd_eps")],
)
def test_bad_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPCSettings(**kwargs)


def test_bad_shapes_raise():
    expert = point_mass_expert(MPCSettings(horizon=5, iterations=1, threads=1))
    with pytest.raises(ValueError, match=r"x must have shape \(dX,\) = \(4,\)"):
        expert.act_state(np.zeros(3), 0)
    with pytest.raises(ValueError, match="initial_gain"):
        MPCExpert(mujoco.MjModel.from_xml_string(POINT_MASS_XML), QuadraticTrackingCost(Q, R, np.zeros(4)),
                  n_substeps=1, initial_gain=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="Q must be"):
        QuadraticTrackingCost(np.eye(3), R, np.zeros(4))


def test_biped_episode_has_the_rollout_layout():
    from wnepo.envs import make_env
    from wnepo.experts.mpc import biped_expert, run_episode

    settings = MPCSettings(horizon=4, iterations=1, replan_every=2, planner_substeps=4, threads=1)
    expert = biped_expert("biped", settings, BipedShaping())
    env = make_env("biped", seed=0)
    episode, report = run_episode(env, expert, 3)
    plain = env.rollout(3, lambda td: td.set("action", torch.zeros(6)), break_when_any_done=True)
    assert set(plain.keys(True)) <= set(episode.keys(True))
    assert episode.get("expert_K").shape == (3, 6, 24) and episode.get("action_log_prob").shape == (3,)
    assert report.steps == 3 and report.replans == 2
    assert report.plain_cost == pytest.approx(-report.returns, abs=1e-4)  # no fall: minus the return
    ctrl = expert.controller(points=401)
    states = episode.get("state").to(torch.float64)
    mean = ctrl.mean_action(states, torch.arange(3)).clamp(-1, 1)
    # the env's float32 state: the law read the exact float64 physics state
    torch.testing.assert_close(mean.float(), episode.get("action"), atol=1e-4, rtol=0)
    env.close()


def _compose(*overrides):
    from hydra import compose, initialize_config_module

    base = ["algo=ilqg", "expert=mpc", "progress=false", "video=false", "logger.backend=none", "eval.trials=1",
            "env.options.time_limit=0.25", "algo.num_conditions=1", "algo.iterations=2", "expert.horizon=3",
            "expert.iterations=1", "expert.planner_substeps=2", "expert.threads=1"]
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=[*base, *overrides])


def test_algo_ilqg_expert_mpc_trains_evaluates_and_writes_results(tmp_path):
    import csv
    import json

    from wnepo.algos import RunContext, algorithm_class, algorithm_for
    from wnepo.algos.mpc_expert import MPCExpertAlgorithm
    from wnepo.train import run_training

    cfg = _compose()
    results = run_training(cfg, tmp_path)
    assert results["algo"] == "ilqg" and results["expert"] == "mpc" and results["episodes"] == 2
    with open(tmp_path / "iterations.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert all(float(r["compute_s"]) > 0 and r["shaped_cost"] != "" for r in rows)
    assert json.loads((tmp_path / "results.json").read_text())["eval_fall_rate"] >= 0
    assert algorithm_class("ilqg").for_config(cfg) is MPCExpertAlgorithm is algorithm_for(cfg)
    algo = algorithm_for(cfg)(cfg, RunContext(cfg=cfg, run_dir=tmp_path / "x", recorder=None))
    algo.load_checkpoint(tmp_path / "checkpoints" / "final.pt")
    assert algo.iteration == 2 and algo.controllers[0].T == 11


def test_algo_ilqg_expert_mpc_rejects_bad_settings():
    from wnepo.errors import ConfigError
    from wnepo.validation import validate_config

    with pytest.raises(ConfigError, match="expert: replan_every=4 must be <= horizon=3"):
        validate_config(_compose("expert.replan_every=4"))


def test_cached_expert_episodes_continue_the_run_exactly_as_computed_ones(tmp_path):
    """Oracle: the same run without a cache. A run that reads every episode from the cache writes the same
    training curve, controllers and results as one that computed them (the cache restores the env's state
    after each episode), and reports where its episodes came from."""
    import csv
    import json

    from wnepo.train import run_training

    def run(name, *extra):
        run_dir = tmp_path / name
        results = run_training(_compose("expert.episodes_per_condition=2", "algo.iterations=null", *extra), run_dir)
        with open(run_dir / "curve.csv", newline="") as f:
            curve = list(csv.DictReader(f))
        return results, curve, torch.load(run_dir / "checkpoints" / "final.pt", weights_only=True)

    cache = f"expert.cache_dir={tmp_path / 'cache'}"
    plain, filled, cached = run("plain"), run("filled", cache), run("cached", cache)
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 2
    assert filled[0]["expert_episodes_computed"] == 2 and filled[0]["expert_episodes_cached"] == 0
    assert cached[0]["expert_episodes_computed"] == 0 and cached[0]["expert_episodes_cached"] == 2
    assert plain[0]["episodes"] == 2  # episodes_per_condition ended the run, not algo.iterations
    drop = ("expert_episodes_computed", "expert_episodes_cached")
    for other in (filled, cached):
        assert {k: v for k, v in other[0].items() if k not in drop} == \
            {k: v for k, v in plain[0].items() if k not in drop}
        assert [(r["return"], r["distance_m"], r["steps"]) for r in other[1]] == \
            [(r["return"], r["distance_m"], r["steps"]) for r in plain[1]]
        for name in ("K", "k", "cov"):
            key = f"condition0.controller.{name}"
            assert torch.equal(other[2]["state"][key], plain[2]["state"][key]), name
    assert json.loads(json.dumps(cached[0]))["expert"] == "mpc"


def test_the_planners_thread_count_changes_no_episode_so_a_cache_serves_any(tmp_path):
    """Oracle: the run computed with one thread. Two threads compute the same episodes (the same curve,
    controllers and results), and a one-thread run finds every episode the two-thread run cached."""
    import csv

    from wnepo.train import run_training

    def run(name, *extra):
        run_dir = tmp_path / name
        results = run_training(_compose("expert.episodes_per_condition=2", "algo.iterations=null", *extra), run_dir)
        with open(run_dir / "curve.csv", newline="") as f:
            return results, list(csv.DictReader(f))

    cache = f"expert.cache_dir={tmp_path / 'cache'}"
    one = run("one", "expert.threads=1")
    two = run("two", "expert.threads=2", cache)
    one_cached = run("one_cached", "expert.threads=1", cache)
    assert two[0]["expert_episodes_computed"] == 2
    assert one_cached[0]["expert_episodes_cached"] == 2 and one_cached[0]["expert_episodes_computed"] == 0
    drop = ("expert_episodes_computed", "expert_episodes_cached")
    for other in (two, one_cached):
        assert {k: v for k, v in other[0].items() if k not in drop} == {k: v for k, v in one[0].items()
                                                                         if k not in drop}
        assert other[1] == one[1]


def test_a_damaged_cache_entry_is_recomputed(tmp_path):
    from wnepo.train import run_training

    cache = tmp_path / "cache"
    overrides = ("algo.iterations=1", f"expert.cache_dir={cache}")
    run_training(_compose(*overrides), tmp_path / "a")
    (entry,) = cache.glob("*.pt")
    entry.write_bytes(b"not a checkpoint")
    results = run_training(_compose(*overrides), tmp_path / "b")
    assert results["expert_episodes_computed"] == 1 and results["expert_episodes_cached"] == 0
    results = run_training(_compose(*overrides), tmp_path / "c")
    assert results["expert_episodes_cached"] == 1


def test_one_key_is_computed_by_one_process_at_a_time(tmp_path):
    """Two claimants of one key (threads here; flock also excludes them, as it does processes) never overlap,
    so parallel runs of one seed compute each expert episode once."""
    import threading
    import time

    from wnepo.experts.mpc_source import EpisodeCache

    cache, events = EpisodeCache(tmp_path), []

    def claimant(name):
        with cache.claim("k"):
            events.append((name, "in"))
            time.sleep(0.2)
            events.append((name, "out"))

    threads = [threading.Thread(target=claimant, args=(n,)) for n in "ab"]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [e[1] for e in events] == ["in", "out", "in", "out"] and events[0][0] == events[1][0]
    cache.put("k", {"x": torch.zeros(2)})
    assert cache.get("k") is None  # an entry without the episode's keys is a miss
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_cache_keys_frame_their_values_so_distinct_values_never_collide():
    import hashlib

    from hypothesis import given, settings
    from hypothesis import strategies as st

    from wnepo.experts.mpc_source import _hash_value

    def key(value):
        h = hashlib.sha256()
        _hash_value(h, value)
        return h.hexdigest()

    assert key([1, 23]) != key([12, 3]) and key([1, 2]) != key((1, 2)) and key("1") != key(1)
    assert key(torch.zeros(2)) != key(torch.zeros(2, dtype=torch.float64)) != key(torch.zeros(1, 2))
    values = st.recursive(st.integers() | st.text(max_size=3) | st.booleans(),
                          lambda inner: st.lists(inner, max_size=3), max_leaves=6)

    @settings(deadline=None)  # a loaded machine is no reason to fail
    @given(values, values)
    def distinct(a, b):
        if a != b or type(a) is not type(b):
            assert key(a) != key(b)

    distinct()


def test_the_code_hash_reads_every_file_and_function_an_episode_depends_on(monkeypatch):
    import wnepo.experts.ilqg as ilqg_expert
    from wnepo.experts import mpc_source

    assert "experts/mpc.py" in mpc_source.CODE_FILES  # the episode loop, the expert's settings and its cost
    before = mpc_source.code_hash()
    assert before == mpc_source.code_hash()
    monkeypatch.setattr(mpc_source, "CODE_FILES", mpc_source.CODE_FILES[1:])
    without_planner = mpc_source.code_hash()
    monkeypatch.setattr(ilqg_expert, "pd_stance_controller", ilqg_expert.pad_episodes)  # "edit" the initial law
    assert mpc_source.code_hash() != without_planner != before

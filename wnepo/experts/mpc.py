"""The MPC expert of a biped env (the receding-horizon iLQG of :mod:`wnepo.control.mpc` with the cost
l = −r of Eq. 26 plus shaping), its settings, and one episode of it on a TorchRL env.

:mod:`wnepo.experts.mpc_source` serves these episodes (cached) to the methods that imitate them;
:mod:`wnepo.algos.mpc_expert` runs the expert as a method of its own (``algo=ilqg expert=mpc``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from wnepo.biped_reward import EQ26
from wnepo.control.biped_cost import BipedShaping
from wnepo.control.mpc import BipedMPCCost, MPCExpert, MPCPolicy, MPCSettings
from wnepo.control.walking_cost import WalkingCost, WalkingResiduals

#: Keys of ``cfg.expert`` that are :class:`~wnepo.control.mpc.MPCSettings` fields.
_SETTINGS_KEYS = ("horizon", "iterations", "replan_every", "derivative_skip", "fd_eps", "line_search", "mu_init",
                  "mu_min", "mu_max", "mu_increase", "mu_decrease", "mu_reset", "threads", "planner_substeps",
                  "planner_model", "action_noise")


def settings_from_config(values: Mapping[str, Any]) -> tuple[MPCSettings, BipedShaping, WalkingResiduals, dict]:
    """``(MPCSettings, BipedShaping, WalkingResiduals, init)`` from the ``expert`` group as plain data
    (``OmegaConf.to_container`` of ``cfg.expert``); a ValueError or TypeError names a bad key."""
    settings = MPCSettings(**{k: (tuple(values[k]) if k == "line_search" else values[k])
                              for k in _SETTINGS_KEYS if k in values})
    shaping = BipedShaping(**values.get("shaping", {}))
    walking = WalkingResiduals(**(values.get("walking") or {}))
    return settings, shaping, walking, dict(values.get("init", {"kp": 3.0, "kd": 0.1}))


def pd_law(model, kp: float, kd: float):
    """``x₀ (24,) -> (K₀ (6, 24), k₀ (6,))``: the joint PD law holding x₀'s pose (``ilqg``'s stance init)."""
    from wnepo.experts.ilqg import pd_stance_controller

    def law(x0: np.ndarray):
        c = pd_stance_controller(model, torch.from_numpy(np.asarray(x0, np.float64)), 1, kp, kd, 1.0)
        return c.K[0].numpy(), c.k[0].numpy()

    return law


def biped_expert(env_name: str, settings: MPCSettings, shaping: BipedShaping, *, env_options: dict | None = None,
                 kp: float = 3.0, kd: float = 0.1, seed: int = 0,
                 walking: WalkingResiduals | None = None) -> MPCExpert:
    """The MPC expert of a biped env: the planner on the env's model with nominal contact (no noise drawn),
    the cost l = −r of Eq. 26 (+ ``shaping``) plus the ``walking`` residuals
    (:class:`~wnepo.control.walking_cost.WalkingCost`: the two foot boxes' midpoint, the whole robot's centre of
    mass, targets measured on the nominal crouch), the PD stance law around each episode's first state as the
    initial plan and tail law."""
    from wnepo.envs import make_env
    from wnepo.envs.biped.model import FEET
    from wnepo.envs.biped.reset import nominal_pose

    options = {**(env_options or {}), "contact_noise": 0.0}
    nominal = make_env(env_name, seed=0, **options)
    nominal.reset()
    dm_env = nominal.base_env._env
    model = dm_env.physics.model.ptr
    horizon_steps = int(round(dm_env._step_limit))
    height_weight = EQ26.height_weight_for(bool(options.get("normalized_z_reward", False)))
    reward = BipedMPCCost(height_weight=height_weight, duration_reward=EQ26.duration_reward / horizon_steps,
                          shaping=shaping,
                          height_offset=dm_env.task.parameters.reference_height_offset)
    physics = dm_env.physics
    dm_env.task.apply_pose(physics, nominal_pose(dm_env.task.parameters))
    cost = WalkingCost(model, reward, walking or WalkingResiduals(), feet=FEET, root_body="torso",
                       reference_qpos=physics.data.qpos.copy())
    expert = MPCExpert(model, cost, settings, n_substeps=int(dm_env._n_sub_steps), action_low=-1.0,
                       action_high=1.0, initial_law=pd_law(model, kp, kd), seed=seed)
    nominal.close()
    return expert


@dataclass
class EpisodeReport:
    """One MPC episode's figures; ``saturated_share`` is the share of executed action values at ±1 and
    ``mean_action_change`` the mean |u_t − u_{t−1}| per action dimension (how hard a target the walk is for
    Eq. 25's regression)."""

    returns: float
    shaped_cost: float
    plain_cost: float
    distance_m: float
    steps: int
    fell: bool
    compute_s: float
    replans: int
    accepted_share: float
    substeps: int
    saturated_share: float = 0.0
    mean_action_change: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def run_episode(env, expert: MPCExpert, max_steps: int, *, record_law: bool = True):
    """One episode of the expert on ``env`` (a ``make_env`` biped) through ``env.rollout``.

    The expert reads the env's exact state and warm start from its physics. Returns the episode (the layout
    of ``env.rollout``, plus ``expert_K (L, 6, 24)``, ``expert_k (L, 6)``, ``expert_cov (L, 6, 6)``) and its
    :class:`EpisodeReport`; the shaped and plain costs are Σ_t l_u(u_t) + l_x(x_{t+1}) with and without the
    shaping (the plain one is minus the return while the robot stands).
    """
    policy = MPCPolicy(expert, physics=env.base_env._env.physics, record_law=record_law)
    start = time.perf_counter()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        episode = env.rollout(max_steps, policy, break_when_any_done=True)
    wall = time.perf_counter() - start
    X = episode.get(("next", "state")).to(torch.float64).numpy()
    U = episode.get("action").to(torch.float64).numpy()
    cost = expert.cost
    plain = float(cost.action(U).sum() + cost.reward_state(X).sum())
    shaped = float(cost.action(U).sum() + cost.state(X).sum())
    st = expert.stats
    report = EpisodeReport(
        returns=float(episode.get(("next", "reward")).sum()), shaped_cost=shaped, plain_cost=plain,
        distance_m=float(episode.get(("next", "torso_x"))[-1] - episode.get("torso_x")[0]),
        steps=int(episode.shape[0]), fell=bool(episode.get(("next", "terminated"))[-1]), compute_s=wall,
        replans=st.replans, accepted_share=st.accepted / max(st.iterations, 1), substeps=st.substeps,
        saturated_share=float((np.abs(U) >= 1.0 - 1e-6).mean()),
        mean_action_change=float(np.abs(np.diff(U, axis=0)).mean()) if U.shape[0] > 1 else 0.0,
    )
    return episode, report

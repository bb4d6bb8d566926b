"""The guided methods with ``expert=mpc``: the policy imitates the MPC expert's recorded laws (Eq. 25, λ = 0).

With ``expert=mpc`` the controllers of ``gps``, ``we_gps``, ``gps_ppo`` and ``wnepo`` are the receding-horizon
iLQG expert of :mod:`wnepo.control.mpc` instead of the KL-constrained LQR iterations, and
:class:`ExpertImitationTrainer` takes the place of :class:`~wnepo.gps.trainer.BADMMTrainer`. One iteration:

1. **Expert episodes** — one MPC episode per condition (:class:`~wnepo.experts.mpc_source.MPCEpisodeSource`:
   the expert acts without noise by default, ``expert.action_noise=0``, so ``algo.samples_per_condition``
   does not apply; each reset draws new contact). Every step goes into the policy's buffer with its executed
   law's mean μ^p_t = K_t x_t + k_t clamped to the action box, i.e. the executed action up to float32
   rounding when the expert acts without noise (``"expert_mean"``, ``(dU,)``), and the precision C_t⁻¹
   (``"expert_precision"``, ``(dU, dU)``; C_t = Q̃_uu⁻¹ of the replan that produced the step, made positive
   definite by :func:`~wnepo.experts.mpc_source.expert_covariance`), with ``("traj", "source") = 0``
   (:func:`~wnepo.experts.mpc_source.expert_targets` says why the clamp).
2. **Policy step** — Eq. 25's precision-weighted regression of the network's mean on μ^p over every expert
   step in the buffer, then Σ^π by Eq. 24, as in BADMM (:func:`~wnepo.gps.trainer.fit_policy`).

**Held-out episodes.** With ``expert.holdout_episodes`` = h, each condition's last h of its
``expert.episodes_per_condition`` episodes never enter the buffer or the normaliser; after each policy step the
unweighted RMSE of the policy's mean against their μ^p (the training RMSE's measure, normalised action units) is
logged as ``holdout_rmse``, over every held-out step so far, and ``results.json`` gets the trained policy's
(``holdout_rmse_final``). The training RMSE alone cannot tell a policy that learned the expert's law from one
that memorised its states.

**Why λ = 0 and no controller step.** BADMM's dual λ_t (Eq. 9) prices the disagreement between two sides
that both respond to it: the controllers' LQR cost carries −uᵀλ_t and ν_t·KL(p ‖ π̂) (Eq. 15). The MPC expert
plans on the model's cost alone and never sees λ or the policy, so a dual step would only bend the policy's
targets away from the expert's actions (an integral term on the imitation error) with nothing pulling the
expert towards the policy. The policy step is therefore Eq. 25 at λ = 0: ``target_form`` and the ν schedule
do not apply. Because the expert does not depend on the policy, its episodes can be shared by runs
(``expert.cache_dir``).

**The switch of Algorithm 1 line 10.** Its test |E_p[l] − E_p̂[l]| is the controller step's predicted
improvement, which an MPC expert does not have (it takes no step), so ``controller_cost_gap`` is empty and
``wnepo``/``gps_ppo`` switch to PPO when ``expert.episodes_per_condition`` is spent (``"expert budget"``) or
at ``algo.max_imitation_fraction``. The paper's prose criterion is logged instead: ``policy_kl`` is
KL(p ‖ π) at this iteration's expert states with p = N(μ^p_t, C_t).

**The expert's steps under PPO** (``wnepo``'s practice phase): their ``action_log_prob`` is set to
log N(u_t; μ^p_t, C_t) of the executed action (μ^p_t the clamped mean above, C_t made positive definite), the
density of the law the step recorded; the truncated importance ratio of :mod:`wnepo.algos.wnepo` applies to it.
Where C_t is small that density is large, so π_θ/p is small and the step weighs little in PPO unless π_θ is as
sure of it as the expert. Policy steps in D carry zeros under the expert keys
(:func:`with_expert_keys`); the imitation reads expert steps only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from wnepo.buffers import SOURCE_CONTROLLER, TRAJ_SOURCE_KEY
from wnepo.envs.runtime_state import capture_env_state, restore_env_state
from wnepo.experts.ilqg import ConditionLog, IterationLog
from wnepo.experts.mpc_source import MPCEpisodeSource, expert_targets
from wnepo.gps.badmm import gaussian_kl
from wnepo.gps.imitation import rmse
from wnepo.gps.trainer import (
    BUFFER_KEYS,
    CONTROLLER_TRAJ_ID_OFFSET,
    BADMMSettings,
    GPSIterationLog,
    NonFinitePolicyError,
    controller_steps,
    evaluate_policy_rollouts,
    fit_policy,
    policy_covariance_at,
    policy_step_state,
)

#: The per-step targets of Eq. 25 an expert step is stored with.
EXPERT_KEYS = ("expert_mean", "expert_precision")
#: What every buffered step keeps with ``expert=mpc``.
EXPERT_BUFFER_KEYS = (*BUFFER_KEYS, *EXPERT_KEYS)


def with_expert_keys(steps: TensorDictBase, dU: int) -> TensorDictBase:
    """``steps`` (``[N]``, not the expert's) with zero ``expert_mean (N, dU)`` and ``expert_precision
    (N, dU, dU)`` on their device, so that they share one buffer layout with the expert's steps (zero
    precision: no weight)."""
    n = steps.shape[0]
    steps.set("expert_mean", torch.zeros(n, dU, device=steps.device))
    steps.set("expert_precision", torch.zeros(n, dU, dU, device=steps.device))
    return steps


class ExpertImitationTrainer:
    """Imitation of the MPC expert; see the module docstring. The trainer interface of
    :class:`~wnepo.gps.trainer.BADMMTrainer` (``step``, ``iteration``, ``state_dict``) that the guided methods
    use through :class:`~wnepo.algos.experts.MPCExpertGuide`.

    Args:
        settings: :class:`~wnepo.gps.trainer.BADMMSettings` (the regression's epochs, batch, learning rate,
            weight decay and ``ent_reg``; the dual keys do not apply).
        source: the expert's episodes.
        actor: the policy; its std head is set by Eq. 24 after each policy step.
        buffer: the policy's training set.
        policy_envs: one env per condition for the noise-free policy rollouts (None: no evaluation).
        normalizer: the actor's observation normaliser, updated with each iteration's observations before the
            policy step (None: left alone).
        seed: seeds the regression's shuffling.
        max_consecutive_faults: non-finite imitation losses in a row that stop the run.
    """

    def __init__(self, settings: BADMMSettings, source: MPCEpisodeSource, actor, buffer, *,
                 policy_envs: Sequence[Any] | None = None, normalizer=None, seed: int = 0,
                 max_consecutive_faults: int = 10):
        self.settings, self.source, self.actor, self.buffer = settings, source, actor, buffer
        self.policy_envs = None if policy_envs is None else list(policy_envs)
        self.normalizer = normalizer
        self.horizon = source.horizon
        obs_dim = int(source.envs[0].observation_spec["observation"].shape[-1])
        self.policy_cov, self.optimizer, self.generator, self.loss_faults = policy_step_state(
            settings, actor, obs_dim, seed, max_consecutive_faults)
        self.imitated = False
        self.iteration = 0
        self._episodes = 0
        #: The held-out expert steps so far: ``observation (N, dO)`` and ``expert_mean (N, dU)``.
        self.holdout: TensorDictBase | None = None

    @staticmethod
    def _with_targets(episode: TensorDictBase) -> TensorDictBase:
        """A shallow copy of ``episode`` with Eq. 25's ``expert_mean (L, dU)`` and ``expert_precision (L, dU, dU)``
        and the repaired ``expert_cov (L, dU, dU)`` float64 (for :meth:`policy_kl`; the buffer does not keep it)."""
        episode = episode.clone(False)
        mean, precision, cov = expert_targets(episode)
        episode.set("expert_mean", mean)
        episode.set("expert_precision", precision)
        episode.set("expert_cov", cov)
        return episode

    def _hold_out(self, episode: TensorDictBase) -> TensorDictBase:
        """``episode`` with its targets (:meth:`_with_targets`), kept in :attr:`holdout`, not in the buffer."""
        episode = self._with_targets(episode)
        steps = episode.select("observation", "expert_mean")
        self.holdout = steps if self.holdout is None else torch.cat([self.holdout, steps])
        return episode

    @torch.no_grad()
    def holdout_rmse(self) -> float:
        """RMSE of the policy's mean against μ^p over every held-out step (NaN without any)."""
        if self.holdout is None:
            return math.nan
        return rmse(self.actor.mean(self.holdout.get("observation")), self.holdout.get("expert_mean"))

    def _store(self, episode: TensorDictBase) -> TensorDictBase:
        steps = episode.shape[0]
        episode = self._with_targets(episode)
        behaviour = torch.distributions.MultivariateNormal(episode.get("expert_mean").to(torch.float64),
                                                           covariance_matrix=episode.get("expert_cov"))
        episode.set("action_log_prob", behaviour.log_prob(episode.get("action").to(torch.float64)).to(torch.float32))
        episode.set(TRAJ_SOURCE_KEY, torch.full((steps,), SOURCE_CONTROLLER, dtype=torch.int64))
        episode.set(("collector", "traj_ids"),
                    torch.full((steps,), CONTROLLER_TRAJ_ID_OFFSET + self._episodes, dtype=torch.int64))
        self._episodes += 1
        self.buffer.extend(episode.select(*EXPERT_BUFFER_KEYS, strict=False))
        return episode

    def step(self, record: Callable[[TensorDictBase], Any] | None = None, stop: Callable[[], bool] | None = None,
             *, imitate: bool = True) -> GPSIterationLog | None:
        """One iteration (module docstring); ``imitate=False`` only adds expert episodes (WNEPO's practice).

        Returns:
            The iteration's log, or None when ``stop()`` (the budget) interrupted the expert episodes.
        """
        start = time.perf_counter()
        episodes, trained, logs = [], [], []
        for c in range(self.source.num_conditions):
            if stop is not None and stop():
                return None
            held_out = self.source.held_out(c)
            episode, report, cached = self.source.next_episode(c)
            if record is not None:
                record(episode)
            episodes.append(self._hold_out(episode) if held_out else self._store(episode))
            if not held_out:
                trained.append(episodes[-1])
            logs.append(ConditionLog(condition=c, returns=report.returns, distance_m=report.distance_m,
                                     steps=float(report.steps), fall_rate=float(report.fell),
                                     sample_cost=report.shaped_cost, sample_reward_cost=report.plain_cost,
                                     notes=[f"MPC episode from the cache (computed in {report.compute_s:.0f} s)"]
                                     if cached else [f"MPC episode computed in {report.compute_s:.0f} s"]))
        entry = GPSIterationLog(IterationLog(self.iteration, logs, rollout_s=time.perf_counter() - start))
        self.iteration += 1
        if self.imitated and not imitate:  # PPO has trained the std head since the last Eq. 24
            self.policy_cov = policy_covariance_at(self.actor, torch.cat([ep.get("observation") for ep in episodes]))
        if imitate:
            start = time.perf_counter()
            if self.normalizer is not None and trained:
                self.normalizer.update(torch.cat([ep.get("observation") for ep in trained]))
            entry.imitation_rmse = self.imitate()
            entry.imitation_s = time.perf_counter() - start
            if self.imitated:
                entry.holdout_rmse = self.holdout_rmse()
        if self.imitated:
            entry.policy_kl = self.policy_kl(episodes)
        entry.policy_std = float(self.policy_cov.diagonal().sqrt().mean())
        if self.policy_envs is not None:
            evaluate_policy_rollouts(self.policy_envs, self.actor, self.horizon, entry)
        return entry

    def imitate(self) -> list[float]:
        """The policy step (Eq. 24-25, λ = 0) on every expert step in the buffer; the RMSE after each epoch."""
        data = controller_steps(self.buffer)
        if data is None:
            return []
        rmses, self.policy_cov = fit_policy(self.actor, self.optimizer, data.get("observation"),
                                            data.get("expert_mean"), data.get("expert_precision").to(torch.float64),
                                            self.settings, generator=self.generator, faults=self.loss_faults)
        self.imitated = True
        return rmses

    @torch.no_grad()
    def policy_kl(self, episodes: Sequence[TensorDictBase]) -> float:
        """Mean KL(p ‖ π) over the steps of ``episodes`` (as :meth:`_store` returns them, C_t repaired), p =
        N(μ^p_t, C_t) the expert's law at each step and π = N(μ_θ(o_t), Σ^π)."""
        data = torch.cat([ep.select("observation", "expert_mean", "expert_cov") for ep in episodes])
        mean_pi = self.actor.mean(data.get("observation")).to(torch.float64)
        if not bool(torch.isfinite(mean_pi).all()):
            raise NonFinitePolicyError(f"iteration {self.iteration - 1}: the policy returned a non-finite action "
                                       f"at an expert state")
        kl = gaussian_kl(data.get("expert_mean").to(torch.float64), data.get("expert_cov"), mean_pi, self.policy_cov)
        value = float(kl.mean())
        return value if math.isfinite(value) else math.nan

    def state_dict(self, *, run: bool = True) -> dict:
        """Plain tensors: Σ^π, the regression's optimiser and counters; with ``run`` (what resuming needs) also
        the generator, the expert source and the policy-evaluation envs' simulator states."""
        state = {"iteration": torch.tensor(self.iteration), "policy_cov": self.policy_cov.clone(),
                 "imitated": torch.tensor(self.imitated), "optimizer": self.optimizer.state_dict(),
                 "episodes": torch.tensor(self._episodes)}
        if self.holdout is not None:
            state["holdout"] = {key: self.holdout.get(key).clone() for key in ("observation", "expert_mean")}
        if run:
            state.update(generator=self.generator.get_state(), loss_faults=self.loss_faults.state_dict(),
                         source=self.source.state_dict(),
                         policy_envs=[capture_env_state(env) for env in self.policy_envs or []])
        return state

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        self.policy_cov = state["policy_cov"].clone()
        self.imitated = bool(state["imitated"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._episodes = int(state["episodes"])
        held = state.get("holdout")
        self.holdout = None if held is None else TensorDict(dict(held), batch_size=[held["observation"].shape[0]])
        if "generator" in state:  # checkpoints of runs, not only of trained policies
            self.generator.set_state(state["generator"])
            self.loss_faults.load_state_dict(state["loss_faults"])
            self.source.load_state_dict(state["source"])
            for env, env_state in zip(self.policy_envs or [], state["policy_envs"], strict=True):
                restore_env_state(env, env_state)


__all__ = ["EXPERT_BUFFER_KEYS", "EXPERT_KEYS", "ExpertImitationTrainer", "with_expert_keys"]

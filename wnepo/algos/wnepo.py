"""``algo=wnepo``: Algorithm 1 of the paper, a two-phase framework (imitation, then practice).

**Imitation phase** (Algorithm 1 lines 3–11). BADMM iterations of :mod:`wnepo.gps.trainer`: the
linear-Gaussian controllers (one per fixed initial condition, ``control.dynamics=fitted`` or ``mujoco``) interact
M times each and every step goes into the weighted buffer D (§3.1, ``buffer=weighted``: 600 trajectories ranked by
Eq. 6) with ``("traj", "source") = 0``; the dynamics are fitted, each controller takes a KL-constrained step
(Eq. 16) with the BADMM policy terms, and the network imitates the controllers (Eq. 25, Σ^π by Eq. 24) on the
controller steps in D, with targets recomputed from the current controllers. After each iteration the switch
test of line 10 compares the controller step's |E_p[l] − E_p̂[l]| (Laplace estimates, mean over conditions) with
``algo.switch_tol``; the switch is one-way (latched). It also happens, at the latest, when the next iteration
would take the imitation phase past ``algo.max_imitation_fraction`` of the budget (Algorithm 1's K), so that
a run always practises. ``iterations.csv`` logs the gap (``controller_cost_gap``) beside the paper's prose
criterion, the distance between policy and controllers (``policy_kl``, and the noise-free returns of both);
``results.json`` records ``switch_episode``, ``switch_iteration`` and ``switch_reason``.

**Practice phase** (lines 12–17). PPO as ``algo=we_ppo`` does it (:mod:`wnepo.algos.ppo_weighted`): the policy
collects episodes into D (``("traj", "source") = 1``), mini-batches of contiguous sequences are drawn from D, θ is
updated by ``ClipPPOLoss``. Every ``algo.practice.controller_every`` PPO updates the controllers run one more BADMM
iteration without a policy step (M rollouts per condition into D, the dynamics fit, a controller step with the
policy term, and λ's dual update of line 17), so D keeps receiving near-optimal trajectories (§4.2.2).

**With** ``expert=mpc`` the controllers are the MPC expert (:mod:`wnepo.gps.expert_imitation`): an imitation
iteration is one expert episode per condition and Eq. 25 at λ = 0; the switch comes when
``expert.episodes_per_condition`` is spent (``"expert budget"``) or at the imitation-budget cap, because the
cost gap of line 10 is not defined for a planner that takes no controller step; in the practice phase the
expert adds one episode per condition every ``controller_every`` updates while its budget lasts.

**The σ at the switch** (``algo.switch_std``, as for ``gps_ppo``): null keeps the imitated Σ^π of Eq. 24; a
number sets σ(x) to it in every action dimension when the practice phase begins
(:func:`wnepo.algos.gps.reset_std_at_switch`).

**Controller steps in D under PPO.** Their stored ``action_log_prob`` is the controller's log p(u|x), the
density they were drawn from, so the ratio π_θ/μ is a true importance ratio. By default
(``algo.importance_weights=truncated``) it is capped at ``algo.max_importance_ratio`` (ρ̄ = 1) and clipping acts
on π_θ/π_prox (the decoupled objective of :mod:`wnepo.algos.ppo_weighted`): a controller step much more likely
under π_θ than under p cannot dominate the update, and one that π_θ would rarely take contributes in proportion
to its ratio. ``algo.importance_weights=ratio`` uses PPO's plain clipped ratio instead. A known inexactness:
on an action dimension the controller drove past ±1, D holds the clamped action while the stored log p(u|x) is
the Gaussian density of the unclamped draw, whereas π_θ's ``ClampedNormal`` puts a point mass at the bound; the
ratio of such a step is then not a density ratio (the cap bounds its weight, it does not correct it).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase

from wnepo.algos.base import RunContext
from wnepo.algos.gps import (
    NO_SWITCH,
    Guidance,
    PhaseSwitch,
    refuse_stop_when_converged,
    reset_std_at_switch,
    validate_badmm_config,
    validate_switch_std,
)
from wnepo.algos.ppo_weighted import WEPPOAlgorithm, validate_we_ppo_config
from wnepo.buffers import MASK_KEY, SOURCE_POLICY, TRAJ_SOURCE_KEY
from wnepo.errors import ConfigError, is_int, is_number


def validate_wnepo_config(cfg: DictConfig) -> None:
    """WE-PPO's, BADMM's and iLQG's checks, the switch and the practice keys; one line per failure."""
    validate_badmm_config(cfg)
    validate_we_ppo_config(cfg)
    refuse_stop_when_converged(cfg)
    validate_switch_std(cfg)
    a = cfg.algo
    if cfg.buffer.get("kind") != "weighted":
        raise ConfigError(f"buffer.kind={cfg.buffer.get('kind')!r}: algo=wnepo keeps its experiences in the weighted "
                          f"buffer D; use buffer=weighted")
    tol = a.get("switch_tol")
    if not (is_number(tol) and tol >= 0):
        raise ConfigError(f"algo.switch_tol={tol!r} must be a number >= 0 (cost units)")
    for key in ("controller_every", "critic_warmup_steps"):
        value = (a.get("practice") or {}).get(key)
        if not (is_int(value) and value >= 0):
            raise ConfigError(f"algo.practice.{key}={value!r} must be an integer >= 0")


class WNEPOAlgorithm(WEPPOAlgorithm):
    """Algorithm 1; see the module docstring.

    Attributes:
        guidance: the controllers and the BADMM trainer (:class:`~wnepo.algos.gps.Guidance`), sharing D.
        phase: ``"imitation"`` or ``"practice"`` (latched).
    """

    name = "wnepo"

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        validate_wnepo_config(cfg)

    def __init__(self, cfg: DictConfig, run: RunContext):
        super().__init__(cfg, run)
        self.guidance = Guidance(cfg, run, self.actor, self.normalizer, buffer=self.buffer, algorithm=self)
        self.guidance.switch = dict(NO_SWITCH)
        self.switch = PhaseSwitch(float(cfg.algo.switch_tol))
        self.phase = "imitation"
        self.practice_updates = 0

    def train(self) -> None:
        try:
            if self.phase == "imitation":  # a run resumed in the practice phase goes on practising
                reason = self.guidance.imitate_until(
                    lambda entry: self.switch.observe(self.guidance.cost_gap(entry), entry.iteration))
                if reason is None:
                    return
                self.switch_to_practice(reason)
                losses = self.warm_up_critic(int(self.cfg.algo.practice.get("critic_warmup_steps", 0) or 0))
                if losses:
                    self.run.summary["critic_warmup_loss"] = [losses[0], losses[-1]]
            super().train()
        finally:
            self.guidance.close()
            self.run.summary.update(self.guidance.switch)
            self.run.summary["practice_updates"] = self.practice_updates

    def switch_to_practice(self, reason: str) -> None:
        """Latches the practice phase and records where it began."""
        if self.phase == "practice":
            return
        self.phase = "practice"
        self.guidance.switch = {**self.guidance.switch_record(reason),
                                **reset_std_at_switch(self.cfg, self.actor, self.guidance)}

    def warm_up_critic(self, steps: int) -> list[float]:
        """Critic-only gradient steps on sequences of D before the first PPO update (``algo.practice.
        critic_warmup_steps``): at the switch the critic has never been trained, and the first advantages
        would be noise on top of an imitated policy. Each step recomputes GAE's value targets with the current
        critic on a fresh sample (fitted TD(λ)); the policy is not touched. Returns the loss per step."""
        mini_batch, slice_len = int(self.cfg.algo.mini_batch_size), int(self.cfg.buffer.slice_len)
        if steps <= 0 or len(self.buffer) < mini_batch:
            return []
        losses = []
        for _ in range(steps):
            sample = self._prepare(self.buffer.sample(mini_batch), extra_keys=(MASK_KEY,))
            sequences = sample.reshape(mini_batch // slice_len, slice_len)
            self._estimate_advantage(sequences)
            flat = sequences.reshape(-1)
            flat = flat[flat.get(MASK_KEY)]
            value = self.critic(flat.select("observation").clone()).get("state_value")
            loss = (value - flat.get("value_target")).pow(2).mean()
            self.critic_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.cfg.algo.max_grad_norm:
                torch.nn.utils.clip_grad_norm_(self.critic.parameters(), float(self.cfg.algo.max_grad_norm))
            self.critic_optimizer.step()
            losses.append(float(loss.detach()))
        return losses

    def _observe(self, batch: TensorDictBase) -> None:
        flat = batch.reshape(-1)
        flat.set(TRAJ_SOURCE_KEY, torch.full(flat.shape, SOURCE_POLICY, dtype=torch.int64))
        self.buffer.extend(self.guidance.policy_steps(flat))

    def _after_iteration(self) -> None:
        self.practice_updates += 1
        every = int(self.cfg.algo.practice.controller_every)
        if every and self.practice_updates % every == 0 and self.guidance.expert_budget_left():
            self.guidance.iterate("practice", imitate=False)

    def evaluation_policy(self, trial: int) -> tuple[Any, dict]:
        return self.actor, {}

    def state_dict(self) -> dict:
        return {**super().state_dict(), **self.guidance.state_dict(run=False), "phase": self.phase,
                "practice_updates": self.practice_updates, "switch": dataclasses.asdict(self.switch)}

    def run_state_dict(self) -> dict:
        return {**super().run_state_dict(), **self.guidance.state_dict(run=True)}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.guidance.load_state_dict(state)
        self.phase = str(state["phase"])
        self.practice_updates = int(state["practice_updates"])
        if "switch" in state:
            self.switch = PhaseSwitch(**state["switch"])

"""``algo=gps``, ``algo=we_gps`` and ``algo=gps_ppo``: guided policy search by BADMM (§3.2, §4.1.3).

* ``gps`` — the BADMM iterations of :mod:`wnepo.gps.trainer` until the budget is spent: controllers on the
  simulator state, one per fixed initial condition, KL-constrained LQR steps with the policy terms of Eq. 15,
  and the network's mean trained by Eq. 25 on a FIFO buffer (the paper's "traditional" buffer) of as many
  transitions as the weighted buffer can hold (``buffer.capacity`` × the episode length, 600 × 400 by default;
  with ``buffer=fifo``, ``buffer.capacity_transitions``).
* ``we_gps`` — the same, with the policy's training set kept by the weighted buffer (``buffer=weighted``,
  Eq. 6: whole trajectories, the lowest-scored out).
* ``gps_ppo`` — ``gps`` until the controllers' cost converges (Algorithm 1 line 10: every condition's
  |E_p[l] − E_p̂[l]| <= ``algo.converge_tol``; or when the imitation phase would overrun
  ``algo.max_imitation_fraction`` of the budget), then PPO (:mod:`wnepo.algos.ppo`) on on-policy data only, no
  buffer, starting from the imitated network (its mean, and the state-independent σ of Eq. 24, or
  ``algo.switch_std`` where set: :func:`reset_std_at_switch`).

The policy evaluated at the end is the network (the protocol of :mod:`wnepo.evaluate`). Logs:
``iterations.csv`` (``ITERATIONS_FIELDS``, then :data:`GPS_FIELDS`: the policy's and the controllers'
noise-free reward and distance, η, ν, λ, KL(p ‖ π) per iteration), ``ilqg_conditions.csv``,
``imitation.csv`` (RMSE per epoch, Figure 5), ``fig4.png`` and ``fig5.png``; ``results.json`` gets
``switch_episode`` (``gps_ppo``) and the number of BADMM iterations.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase

from wnepo.algos.base import Algorithm, RunContext, buffer_discount
from wnepo.algos.experts import Expert, expert_class, make_expert
from wnepo.algos.ilqg import validate_ilqg_config
from wnepo.algos.ppo import PPOAlgorithm, build_actor, validate_ppo_config
from wnepo.algos.ppo_weighted import buffer_capacity_transitions
from wnepo.buffers import (
    SOURCE_CONTROLLER,
    SOURCE_POLICY,
    TRAJ_ID_KEY,
    TRAJ_SCORE_KEY,
    TRAJ_SOURCE_KEY,
    fifo_replay_buffer,
    weighted_replay_buffer,
)
from wnepo.errors import ConfigError, is_int, is_number, require
from wnepo.gps.badmm import NU_SCHEDULES, TARGET_FORMS
from wnepo.gps.imitation import IMITATION_WEIGHTS
from wnepo.gps.trainer import (
    BUFFER_KEYS,
    GPSIterationLog,
    NonFinitePolicyError,
    buffer_contents,
    settings_from_config,
)
from wnepo.plain import dataclasses_from_json, dataclasses_to_json
from wnepo.recording import open_log
from wnepo.runfiles import GPS_FIELDS, IMITATION_FIELDS, IterationWriter, controller_row
from wnepo.schema import buffer_problem

log = logging.getLogger(__name__)

#: ``results.json``'s switch entries of a run that never left the imitation phase.
NO_SWITCH = {"switch_episode": None, "switch_reason": None, "switch_iteration": None}


def validate_badmm_config(cfg: DictConfig) -> None:
    """The checks of the BADMM keys (``algo.badmm``), the iLQG keys and the actor's, and the expert's
    (``expert=mpc``); one line per failure."""
    validate_ilqg_config(cfg)
    expert_class(cfg).validate_config(cfg)
    b = cfg.algo.get("badmm")

    require(b is not None, "algo.badmm is missing: the guided methods need their BADMM settings")
    problem = buffer_problem(cfg.buffer) if "buffer" in cfg else None
    require(problem is None, problem)
    require(b.get("target_form") in TARGET_FORMS,
            f"algo.badmm.target_form={b.get('target_form')!r} is unknown; valid: {', '.join(TARGET_FORMS)}")
    require(b.get("nu_schedule") in NU_SCHEDULES,
            f"algo.badmm.nu_schedule={b.get('nu_schedule')!r} is unknown; valid: {', '.join(NU_SCHEDULES)}")
    for key in ("dual_rate", "ent_reg", "policy_weight_decay"):
        require(is_number(b.get(key)) and b.get(key) >= 0, f"algo.badmm.{key}={b.get(key)!r} must be a number >= 0")
    require(b.get("imitation_weights") in IMITATION_WEIGHTS,
            f"algo.badmm.imitation_weights={b.get('imitation_weights')!r} is unknown; valid: "
            f"{', '.join(IMITATION_WEIGHTS)}")
    for key in ("init_nu", "policy_lr", "nu_increase", "nu_decrease", "min_nu", "max_nu", "regularization",
                "precision_clip"):
        require(is_number(b.get(key)) and b.get(key) > 0, f"algo.badmm.{key}={b.get(key)!r} must be a number > 0")
    require(b.min_nu <= b.init_nu <= b.max_nu,
            f"algo.badmm.init_nu={b.init_nu!r} must lie in [min_nu, max_nu] = [{b.min_nu}, {b.max_nu}]")
    for key in ("policy_epochs", "policy_batch_size"):
        require(is_int(b.get(key)) and b.get(key) > 0, f"algo.badmm.{key}={b.get(key)!r} must be an integer > 0")
    for key in ("dual_precondition", "policy_prior", "evaluate_policy"):
        require(isinstance(b.get(key), bool), f"algo.badmm.{key}={b.get(key)!r} must be true or false")
    frac = cfg.algo.get("max_imitation_fraction")
    require(frac is None or (is_number(frac) and 0 < frac <= 1),
            f"algo.max_imitation_fraction={frac!r} must be a number in (0, 1] or null")


@dataclass
class PhaseSwitch:
    """Algorithm 1 line 10 as a one-way switch: the imitation phase ends at the first gap <= ``tol``.

    Example:
        >>> switch = PhaseSwitch(tol=0.5)
        >>> [switch.observe(gap, k) for k, gap in enumerate([4.0, 0.7, 0.3, 9.0])]
        [False, False, True, True]
        >>> switch.iteration
        2

    Attributes:
        tol: the threshold α (cost units), ``algo.switch_tol``.
        switched: whether the switch has happened (it stays so).
        iteration: the iteration whose gap switched it.
    """

    tol: float
    switched: bool = False
    iteration: int | None = None

    def observe(self, gap: float, iteration: int) -> bool:
        """Feeds |E_p[l] − E_p̂[l]| of ``iteration``; returns whether the practice phase has begun."""
        if not self.switched and math.isfinite(gap) and abs(gap) <= self.tol:
            self.switched, self.iteration = True, int(iteration)
        return self.switched


def fits_imitation_budget(used_episodes: int, used_steps: int, next_episodes: int, next_steps: int,
                          max_episodes: int, max_steps: int | None, fraction: float | None) -> bool:
    """Whether an iteration of ``next_episodes`` episodes (at most ``next_steps`` steps) keeps the imitation
    phase within ``fraction`` of the budget (episodes, and env steps when they are capped); None: no cap.

    Example:
        >>> fits_imitation_budget(20, 8000, 20, 8000, 100, None, 0.5)
        True
        >>> fits_imitation_budget(40, 0, 20, 0, 100, None, 0.5)
        False
    """
    if fraction is None:
        return True
    if used_episodes + next_episodes > fraction * max_episodes:
        return False
    return not (max_steps and used_steps + next_steps > fraction * max_steps)


def _policy_buffer(cfg: DictConfig, horizon: int, weighted: bool):
    """The policy's training set: a weighted buffer (``we_gps``) or a FIFO one of the same transition capacity."""
    b = cfg.buffer
    if weighted:  # buffer.kind == "weighted": GPSAlgorithm.validate_config checked it
        return weighted_replay_buffer(
            int(b.capacity), alpha=tuple(b.alpha), gamma=buffer_discount(cfg), sampler="transition",
            max_transitions=None if b.get("max_transitions") is None else int(b.max_transitions),
            max_trajectory_length=horizon)
    return fifo_replay_buffer(buffer_capacity_transitions(b, horizon), sampler="transition")


@dataclass(frozen=True)
class BufferContents:
    """What a wnepo buffer holds, from its ``("traj", "id")``, ``("traj", "source")`` and ``("traj", "score")``.

    Attributes:
        transitions: stored steps.
        controller_trajectories, policy_trajectories: stored trajectories by source (0 without sources).
        score_mean, score_min, score_max: over stored trajectories whose score is known (NaN if none).
    """

    transitions: int = 0
    controller_trajectories: int = 0
    policy_trajectories: int = 0
    score_mean: float = math.nan
    score_min: float = math.nan
    score_max: float = math.nan


def buffer_sources(buffer) -> BufferContents:
    """The :class:`BufferContents` of a wnepo buffer (weighted or FIFO)."""
    data = buffer_contents(buffer)
    if data is None:
        return BufferContents()
    ids = data.get(TRAJ_ID_KEY).reshape(-1)
    first = torch.ones_like(ids, dtype=torch.bool)
    first[1:] = ids[1:] != ids[:-1]  # one entry per stored trajectory (steps of one trajectory are contiguous)
    scores = data.get(TRAJ_SCORE_KEY).reshape(-1)[first].to(torch.float64)
    scores = scores[torch.isfinite(scores)]
    counts = [0, 0]
    if TRAJ_SOURCE_KEY in data.keys(True):
        sources = data.get(TRAJ_SOURCE_KEY).reshape(-1)[first]
        counts = [int((sources == SOURCE_CONTROLLER).sum()), int((sources == SOURCE_POLICY).sum())]
    stats = (float(scores.mean()), float(scores.min()), float(scores.max())) if scores.numel() else (math.nan,) * 3
    return BufferContents(int(data.shape[0]), counts[0], counts[1], *stats)


class Guidance:
    """What the four guided methods share: the controllers, the :class:`~wnepo.gps.trainer.BADMMTrainer`,
    the imitation-phase budget rule and the logs.

    Args:
        cfg: the run's config.
        run: the run context.
        actor: the policy network.
        normalizer: its observation normaliser (updated before each policy step when ``algo.obs_norm.enabled``).
        buffer: the policy's training set, or None to build the method's own (:func:`_policy_buffer`).
        weighted: with ``buffer=None``, build the weighted buffer rather than the FIFO one.
        algorithm: the method this guidance belongs to: its checkpoints are written at iteration boundaries
            and on a fault.
    """

    def __init__(self, cfg: DictConfig, run: RunContext, actor, normalizer, buffer=None, *, weighted: bool = False,
                 algorithm=None):
        self.cfg, self.run = cfg, run
        self.algorithm = algorithm
        self.expert: Expert = make_expert(cfg, run)
        self.num_conditions, self.horizon = self.expert.num_conditions, self.expert.horizon
        env_extra = self.expert.env_extra
        a = cfg.algo
        use_norm = bool(a.obs_norm.enabled) if a.get("obs_norm") is not None else False
        policy_envs = None
        if a.badmm.evaluate_policy:
            policy_envs = [run.make_env(seed_offset=2001 + i, condition=i, **env_extra)
                           for i in range(self.num_conditions)]
        self.owns_buffer = buffer is None
        self.buffer = buffer if buffer is not None else _policy_buffer(cfg, self.horizon, weighted)
        self.trainer = self.expert.make_trainer(
            settings_from_config(a), actor, self.buffer, policy_envs=policy_envs,
            normalizer=normalizer if use_norm else None, seed=int(cfg.seed),
            max_consecutive_faults=run.max_consecutive_faults)
        self.history: list[GPSIterationLog] = []
        self._writer: IterationWriter | None = None
        self._imitation_file = None
        self.switch: dict[str, Any] = {}

    @property
    def label(self) -> str:
        """The method and its expert, as figures name them (e.g. ``"gps (fitted dynamics)"``)."""
        return f"{self.cfg.algo.name} ({self.expert.label})"

    def expert_budget_left(self) -> bool:
        """False once the expert's own budget is spent (the MPC expert's ``expert.episodes_per_condition``)."""
        return self.expert.budget_left()

    def policy_steps(self, steps: TensorDictBase) -> TensorDictBase:
        """The keys of ``steps`` (``[N]``, the policy's) that go into the shared buffer D."""
        return self.expert.policy_steps(steps.select(*BUFFER_KEYS, strict=False))

    @property
    def episodes_per_iteration(self) -> int:
        return self.expert.episodes_per_iteration

    def imitation_budget_left(self) -> bool:
        """Whether one more imitation iteration fits in ``algo.max_imitation_fraction`` of the budget (episodes
        and, when capped, env steps, counting a full-length episode each). The first iteration always runs."""
        if not self.history:
            return True
        recorder = self.run.recorder
        return fits_imitation_budget(recorder.episodes, recorder.env_steps, self.episodes_per_iteration,
                                     self.episodes_per_iteration * self.horizon, recorder.max_episodes,
                                     recorder.max_env_steps, self.cfg.algo.get("max_imitation_fraction"))

    def imitate_until(self, converged: Callable[[GPSIterationLog], bool]) -> str | None:
        """Imitation iterations until ``converged(entry)`` (Algorithm 1 line 10, as the method reads it), the
        imitation budget (:meth:`imitation_budget_left`) or the whole budget ends them.

        Returns:
            Why the imitation phase ended: ``"converged"``, ``"imitation budget"``, ``"expert budget"`` (the MPC
            expert's ``expert.episodes_per_condition`` spent), or None when the whole budget ran out first (no
            switch to practice).
        """
        recorder = self.run.recorder
        while not recorder.exhausted:
            if not self.imitation_budget_left():
                return "imitation budget"
            if not self.expert_budget_left():
                return "expert budget"
            entry = self.iterate("imitation")
            if entry is None:
                return None
            if converged(entry):
                return "converged"
            if not recorder.exhausted:
                self.run.boundary(self.algorithm)
        return None

    def iterate(self, phase: str, *, imitate: bool = True) -> GPSIterationLog | None:
        """One BADMM iteration, logged; None when the budget ran out during its rollouts."""
        recorder = self.run.recorder
        try:
            entry = self.trainer.step(record=lambda td: recorder.record_episode(td, source="controller"),
                                      stop=lambda: recorder.exhausted, imitate=imitate)
        except NonFinitePolicyError as err:
            path = Path(self.run.run_dir) / "checkpoints" / "fault.pt"
            if self.algorithm is not None:
                self.algorithm.save_checkpoint(path, run=True)
            else:
                path.parent.mkdir(parents=True, exist_ok=True)
                torch.save({"algo": self.cfg.algo.name, "state": self.state_dict(run=True)}, path)
            raise NonFinitePolicyError(f"{err} (checkpoint written to {path})") from err
        if entry is None:
            log.warning("%s: the budget ran out during iteration %d's rollouts", self.cfg.algo.name,
                        self.trainer.iteration)
            return None
        self.history.append(entry)
        self._write(entry, phase)
        return entry

    def switch_record(self, reason: str) -> dict[str, Any]:
        """What ``results.json`` records of the switch to PPO: the episodes recorded before it, why, and the
        last imitation iteration (None before any)."""
        return {"switch_episode": self.run.recorder.episodes, "switch_reason": reason,
                "switch_iteration": self.history[-1].iteration if self.history else None}

    def cost_gap(self, entry: GPSIterationLog) -> float:
        """|E_p[l] − E_p̂[l]| of the iteration's controller step, mean over conditions (Algorithm 1 line 10)."""
        values = [abs(c.predicted_improvement) for c in entry.controllers.conditions
                  if math.isfinite(c.predicted_improvement)]
        return sum(values) / len(values) if values else math.inf

    def _open(self) -> None:
        run_dir = Path(self.run.run_dir)
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        append = self.run.resuming
        self._writer = IterationWriter(run_dir, GPS_FIELDS, logger=self.run.logger, prefix=self.cfg.algo.name,
                                       append=append)
        self._writer.__enter__()
        self._imitation_file, header = open_log(run_dir / "imitation.csv", append)
        self._imitation = csv.DictWriter(self._imitation_file, fieldnames=IMITATION_FIELDS)
        if header:
            self._imitation.writeheader()

    def close(self) -> None:
        """Closes the logs (``fig4.png`` and ``fig5.png`` are drawn from them when the run ends)."""
        if self._writer is not None:
            self._writer.__exit__(None, None, None)
            self._imitation_file.close()
            self._writer = None
        converged = next((e.iteration for e in self.history if e.controllers.converged), None)
        self.run.summary.update({"gps_iterations": len(self.history), "controllers_converged_iteration": converged,
                                 **self.switch, **self.expert.summary()})

    def _write(self, entry: GPSIterationLog, phase: str) -> None:
        if self._writer is None:
            self._open()
        recorder = self.run.recorder
        row = controller_row(entry.controllers, recorder)
        held = buffer_sources(self.buffer)
        row.update({
            "policy_return": entry.policy_return, "policy_distance_m": entry.policy_distance_m, "phase": phase,
            "policy_fall_rate": entry.policy_fall_rate, "policy_kl": entry.policy_kl, "policy_std": entry.policy_std,
            "nu_mean": entry.nu_mean, "lambda_norm": entry.lambda_norm,
            "imitation_rmse": entry.imitation_rmse[-1] if entry.imitation_rmse else "",
            "imitation_epochs": len(entry.imitation_rmse), "holdout_rmse": entry.holdout_rmse,
            "controller_cost_gap": self.cost_gap(entry),
            "buffer_transitions": held.transitions, "buffer_controller_trajectories": held.controller_trajectories,
            "buffer_policy_trajectories": held.policy_trajectories, "buffer_score_mean": held.score_mean,
            "buffer_score_min": held.score_min, "buffer_score_max": held.score_max, "imitation_s": entry.imitation_s,
        })
        if entry.notes:
            row["notes"] = " | ".join(filter(None, [row.get("notes", ""), *entry.notes]))
        self._writer.write(entry.controllers, row)
        for epoch, rmse in enumerate(entry.imitation_rmse, start=1):
            self._imitation.writerow({"iteration": entry.iteration, "epoch": epoch, "rmse": rmse})
        self._imitation_file.flush()

    def state_dict(self, *, run: bool) -> dict:
        """The trainer's state (BADMM's, or with ``expert=mpc`` the expert imitation's); with ``run`` (what
        resuming needs) its full state (fits, generators, the expert's envs), the LQR controller envs' runtime
        state, the iteration logs and the switch. The policy's buffer when it is the method's own (WNEPO's D is
        saved by WE-PPO): with ``run``, or with ``algo.checkpoint_buffer`` in the trained method's too."""
        state = {"badmm": self.trainer.state_dict(run=run)}
        if run:
            state.update({"guidance.history": dataclasses_to_json(self.history),
                          "guidance.switch": json.dumps(self.switch)})
            state.update(self.expert.state_dict())
        if self.owns_buffer and (run or bool(self.cfg.algo.get("checkpoint_buffer", False))):
            state["guidance.buffer"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.trainer.load_state_dict(state["badmm"])
        if "guidance.history" in state:  # a checkpoint of a run, not only of a trained policy
            self.expert.load_state_dict(state)
            self.history = dataclasses_from_json(GPSIterationLog, state["guidance.history"])
            self.switch = json.loads(state["guidance.switch"])
        if "guidance.buffer" in state:
            self.buffer.load_state_dict(state["guidance.buffer"])


class GPSAlgorithm(Algorithm):
    """``algo=gps`` (``we_gps`` with the weighted buffer); see the module docstring."""

    name = "gps"
    weighted = False

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        validate_badmm_config(cfg)
        if cls.weighted and cfg.buffer.get("kind") != "weighted":
            raise ConfigError(f"buffer.kind={cfg.buffer.get('kind')!r}: algo={cfg.algo.name} trains on the "
                              f"weighted buffer; use buffer=weighted (or algo=gps for the FIFO buffer)")

    def __init__(self, cfg: DictConfig, run: RunContext):
        super().__init__(cfg, run)
        self.actor, self.normalizer = build_actor(cfg, run)
        self.guidance = Guidance(cfg, run, self.actor, self.normalizer, weighted=self.weighted, algorithm=self)

    def train(self) -> None:
        max_iterations = self.cfg.algo.get("iterations")
        try:
            while self._continues(max_iterations):
                if self.guidance.iterate("imitation") is None:
                    break
                if self._continues(max_iterations):
                    self.run.boundary(self)
        finally:
            self.guidance.close()

    def _continues(self, max_iterations) -> bool:
        """Whether another iteration runs: budget, expert budget and ``algo.iterations`` left, and, with
        ``algo.stop_when_converged``, the last iteration's controllers not yet converged (Algorithm 1 line 10's
        test, every condition within ``algo.converge_tol``; a resumed run that stopped there stays stopped)."""
        history = self.guidance.history
        converged = bool(self.cfg.algo.get("stop_when_converged")) and bool(history) \
            and history[-1].controllers.converged
        return (not converged and not self.run.recorder.exhausted and self.guidance.expert_budget_left()
                and (max_iterations is None or self.guidance.trainer.iteration < max_iterations))

    def evaluation_policy(self, trial: int) -> tuple[Any, dict]:
        return self.actor, {}

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), **self.guidance.state_dict(run=False)}

    def run_state_dict(self) -> dict:
        return {**self.state_dict(), **self.guidance.state_dict(run=True)}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.guidance.load_state_dict(state)


class WEGPSAlgorithm(GPSAlgorithm):
    """``algo=we_gps``: GPS whose policy trains on the weighted buffer."""

    name = "we_gps"
    weighted = True


def refuse_stop_when_converged(cfg: DictConfig) -> None:
    """gps_ppo and wnepo turn Algorithm 1 line 10's test into their switch to PPO, so ``algo.stop_when_converged``
    (end the run there, for ilqg, gps and we_gps) would end them before their second phase."""
    if cfg.algo.get("stop_when_converged"):
        raise ConfigError(f"algo.stop_when_converged=true: algo={cfg.algo.name} switches to PPO where the "
                          f"controllers converge instead of stopping; leave it false")


def validate_switch_std(cfg: DictConfig) -> None:
    """gps_ppo and wnepo: ``algo.switch_std`` is null or a σ within ``[algo.actor.min_std, algo.actor.max_std]``."""
    value = cfg.algo.get("switch_std")
    if value is None:
        return
    low, high = float(cfg.algo.actor.min_std), float(cfg.algo.actor.max_std)
    if not (is_number(value) and low <= value <= high):
        raise ConfigError(f"algo.switch_std={value!r} must be null (keep the imitated σ of Eq. 24) or a number in "
                          f"[algo.actor.min_std, algo.actor.max_std] = [{low:g}, {high:g}]")


def reset_std_at_switch(cfg: DictConfig, actor, guidance: Guidance) -> dict[str, Any]:
    """The policy's exploration noise at the switch to PPO (gps_ppo, wnepo): with ``algo.switch_std`` set, σ(x)
    becomes that value in every action dimension (state-independent, as Eq. 24 leaves it); null keeps the
    imitated Σ^π of Eq. 24.

    The paper leaves open what σ the second phase starts from. Eq. 24 sets Σ^π from the controllers'
    covariances, which are small where they converged: on ``biped_mathworks`` the imitated σ is about 0.09
    (paper's iLQG) and 0.02 (MPC expert), against PPO's own start of 0.6 (``algo.actor.init_std``).

    Returns:
        what ``results.json`` records: ``switch_std`` (the value set, or None) and ``imitated_std`` (the
        policy's mean σ after the last imitation step, None before any).
    """
    value = cfg.algo.get("switch_std")
    imitated = float(guidance.history[-1].policy_std) if guidance.history else None
    if value is not None:
        actor.set_state_independent_std(torch.full((actor.action_dim,), float(value)))
        log.info("%s: σ set to %g at the switch to PPO (imitated σ %s)", cfg.algo.name, float(value), imitated)
    return {"switch_std": None if value is None else float(value), "imitated_std": imitated}


class GPSPPOAlgorithm(PPOAlgorithm):
    """``algo=gps_ppo``: GPS until the controllers converge, then on-policy PPO from the imitated network."""

    name = "gps_ppo"

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        validate_badmm_config(cfg)
        validate_ppo_config(cfg)
        refuse_stop_when_converged(cfg)
        validate_switch_std(cfg)

    def __init__(self, cfg: DictConfig, run: RunContext):
        super().__init__(cfg, run)
        self.guidance = Guidance(cfg, run, self.actor, self.normalizer, algorithm=self)
        self.guidance.switch = dict(NO_SWITCH)
        self.phase = "imitation"

    def train(self) -> None:
        if self.phase == "imitation":  # a run resumed in the PPO phase goes on with PPO
            try:
                reason = self.guidance.imitate_until(lambda entry: entry.controllers.converged)
            finally:
                self.guidance.close()
            self.run.summary.update(self.guidance.switch)
            if reason is None:
                return
            self.phase = "ppo"
            self.guidance.switch = {**self.guidance.switch_record(reason),
                                    **reset_std_at_switch(self.cfg, self.actor, self.guidance)}
            self.run.summary.update(self.guidance.switch)
        super().train()

    def state_dict(self) -> dict:
        return {**super().state_dict(), **self.guidance.state_dict(run=False), "phase": self.phase}

    def run_state_dict(self) -> dict:
        return {**super().run_state_dict(), **self.guidance.state_dict(run=True)}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.guidance.load_state_dict(state)
        self.phase = str(state.get("phase", "imitation"))

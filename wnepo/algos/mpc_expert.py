"""``algo=ilqg expert=mpc``: the receding-horizon iLQG expert of :mod:`wnepo.control.mpc` as a method.

``expert=lqr`` (the default) leaves ``algo=ilqg`` as it is (KL-constrained LQR iterations,
:mod:`wnepo.algos.ilqg`); ``expert=mpc`` makes :class:`~wnepo.algos.ilqg.ILQGAlgorithm` build
:class:`MPCExpertAlgorithm` instead. It does not learn: each iteration runs one MPC episode per fixed initial
condition (``make_env(condition=i)``, contact drawn afresh at every reset), records it as a training episode
(``source="controller"``) and logs its plain return (Eq. 26), shaped cost, distance, fall and compute time.
The planner sees the nominal model (``expert.planner_model=nominal``, the default: the drawn contact is not
observable) or the episode's own (``episode``: the drawn contact too, the simulator as known dynamics). The
executed laws (K_t, k_t, C_t) of each condition's last episode are kept as a
:class:`~wnepo.control.LinearGaussianController` (the checkpoint holds them). Evaluation runs the MPC expert
itself (:class:`~wnepo.control.mpc.MPCPolicy`) from each condition's initial state under freshly drawn contact,
planning on the nominal model (a policy cannot see the evaluation env's physics). ``algo.iterations`` (or the
budget) bounds the run: an episode costs minutes of compute.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from wnepo.algos.base import Algorithm, RunContext
from wnepo.algos.experts import MPCExpertGuide, mpc_episode_source
from wnepo.control import LinearGaussianController
from wnepo.control.mpc import MPCExpert, MPCPolicy
from wnepo.errors import ConfigError
from wnepo.experts.mpc import EpisodeReport, biped_expert
from wnepo.experts.mpc_source import controller_from_episode
from wnepo.runfiles import ITERATIONS_FIELDS, MPC_FIELDS, IterationWriter

log = logging.getLogger(__name__)


class MPCExpertAlgorithm(Algorithm):
    """``algo=ilqg expert=mpc``: see the module docstring."""

    name = "ilqg"

    @property
    def run_label(self) -> str:
        return "ilqg (MPC expert)"

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:

        MPCExpertGuide.validate_config(cfg)
        its = cfg.algo.get("iterations")
        if its is not None and (not isinstance(its, int) or isinstance(its, bool) or its < 1):
            raise ConfigError(f"algo.iterations={its!r} must be an integer > 0 or null")

    def __init__(self, cfg: DictConfig, run: RunContext):
        super().__init__(cfg, run)
        self.source = mpc_episode_source(cfg, run)
        self.settings, self.shaping, self._init = self.source.settings, self.source.shaping, self.source.init
        self.num_conditions, self.env_extra = self.source.num_conditions, self.source.env_extra
        self.envs, self.horizon, self.expert = self.source.envs, self.source.horizon, self.source.expert
        self._eval_expert: MPCExpert | None = None
        self.controllers: list[LinearGaussianController | None] = [None] * self.num_conditions
        self.iteration = 0
        self.history: list[list[EpisodeReport]] = []

    def train(self) -> None:
        from wnepo.experts.ilqg import IterationLog

        recorder = self.run.recorder
        max_iterations = self.cfg.algo.get("iterations")
        run_dir = Path(self.run.run_dir)
        fields = (*ITERATIONS_FIELDS, *MPC_FIELDS)
        with IterationWriter(run_dir, MPC_FIELDS, logger=self.run.logger, prefix="mpc",
                             append=self.run.resuming) as writer:
            while self._continues(max_iterations):
                reports = []
                for i in range(self.num_conditions):
                    if recorder.exhausted:
                        break
                    episode, report, _ = self.source.next_episode(i)
                    recorder.record_episode(episode, source="controller")
                    self.controllers[i] = controller_from_episode(episode, self.horizon + 1)
                    reports.append(report)
                    log.info("mpc iteration %d, condition %d: %s", self.iteration, i, report.as_dict())
                if not reports:
                    break
                self.history.append(reports)
                row = {k: "" for k in fields}
                row.update(iteration=self.iteration, episodes=recorder.episodes, env_steps=recorder.env_steps,
                           controller_return=_mean(r.returns for r in reports),
                           controller_distance_m=_mean(r.distance_m for r in reports),
                           fall_rate=_mean(float(r.fell) for r in reports),
                           shaped_cost=_mean(r.shaped_cost for r in reports),
                           plain_cost=_mean(r.plain_cost for r in reports),
                           steps=_mean(r.steps for r in reports), compute_s=_mean(r.compute_s for r in reports),
                           compute_s_per_step=_mean(r.compute_s / max(r.steps, 1) for r in reports),
                           replans=_mean(r.replans for r in reports),
                           accepted_share=_mean(r.accepted_share for r in reports),
                           substeps_per_step=_mean(r.substeps / max(r.steps, 1) for r in reports))
                writer.write(IterationLog(self.iteration, []), row)
                self.iteration += 1
                if self._continues(max_iterations):
                    self.run.boundary(self)
        self.run.summary.update({**self.source.summary(), "mpc_iterations": self.iteration})

    def _continues(self, max_iterations) -> bool:
        return (not self.run.recorder.exhausted and self.source.budget_left()
                and (max_iterations is None or self.iteration < max_iterations))

    def evaluation_trials(self, default: int) -> int:
        """``expert.eval_trials`` (null: ``eval.trials``): each trial is an MPC episode, minutes of compute."""
        trials = self.cfg.expert.get("eval_trials")
        return default if trials is None else int(trials)

    def evaluation_policy(self, trial: int) -> tuple[Any, dict]:
        """The MPC expert from condition i's initial state; the evaluation env's physics is not visible to a
        policy, so with ``planner_model=episode`` it plans on the nominal model (contact not known)."""
        i = trial % self.num_conditions
        if self.settings.planner_model == "episode":
            if self._eval_expert is None:
                self._eval_expert = biped_expert(
                    self.cfg.env.name, dataclasses.replace(self.settings, planner_model="nominal"), self.shaping,
                    env_options=self.run.env_options, kp=self._init[0], kd=self._init[1], seed=int(self.cfg.seed),
                    walking=self.source.walking)
            return MPCPolicy(self._eval_expert), {"condition": i, **self.env_extra}
        return MPCPolicy(self.expert), {"condition": i, **self.env_extra}

    def state_dict(self) -> dict:
        """The last walk of each condition as a linear-Gaussian law and the iteration counter."""
        out: dict[str, Any] = {"iteration": torch.tensor(self.iteration)}
        for i, c in enumerate(self.controllers):
            if c is not None:
                for name in ("K", "k", "cov"):
                    out[f"condition{i}.controller.{name}"] = getattr(c, name)
        return out

    def run_state_dict(self) -> dict:
        """Also the episode reports (JSON), the expert's noise generator and the envs' simulator states."""
        return {**self.state_dict(), "source": self.source.state_dict(),
                "history": json.dumps([[r.as_dict() for r in reports] for reports in self.history])}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for i in range(self.num_conditions):
            p = f"condition{i}.controller."
            if p + "K" in state:
                self.controllers[i] = LinearGaussianController(state[p + "K"], state[p + "k"], state[p + "cov"])
        if "history" in state:  # a checkpoint of a run, not only of the walks
            self.history = [[EpisodeReport(**r) for r in reports] for reports in json.loads(state["history"])]
            if "source" in state:
                self.source.load_state_dict(state["source"])
            else:  # written before MPCEpisodeSource: the expert's generator and the envs, no episode counts
                self.source.load_state_dict({"counts": torch.tensor([len(self.history)] * self.num_conditions),
                                             "expert_rng": state["expert_rng"], "origin": torch.tensor([0, 0]),
                                             "envs": state["envs"]})


def _mean(values) -> float:
    values = [float(v) for v in values]
    values = [v for v in values if math.isfinite(v)]
    return sum(values) / len(values) if values else math.nan

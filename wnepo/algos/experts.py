"""The expert a guided method imitates, chosen once by ``cfg.expert.name``: the interface
:class:`~wnepo.algos.gps.Guidance` holds, and its two implementations.

* ``lqr`` (:class:`LQRExpert`, the paper's): the time-varying linear-Gaussian controllers of
  :mod:`wnepo.experts.ilqg`, improved by KL-constrained LQR with the policy's BADMM terms
  (:class:`~wnepo.gps.trainer.BADMMTrainer`); ``algo.samples_per_condition`` rollouts per condition and
  iteration.
* ``mpc`` (:class:`MPCExpertGuide`): one MPC episode per condition and iteration from
  :class:`~wnepo.experts.mpc_source.MPCEpisodeSource`, imitated by Eq. 25 with the per-step targets the
  episode carries (:class:`~wnepo.gps.expert_imitation.ExpertImitationTrainer`); ``expert.episodes_per_condition``
  bounds how many.

A third expert is one more class with the attributes and methods of :class:`Expert` and one entry in
:data:`EXPERTS`.
"""

from __future__ import annotations

from typing import Any, Protocol

from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase

from wnepo.algos.base import RunContext, expert_name
from wnepo.algos.ilqg import ControllerSetup
from wnepo.errors import ConfigError, is_int, require
from wnepo.experts.mpc import settings_from_config
from wnepo.experts.mpc_source import MPCEpisodeSource
from wnepo.gps.expert_imitation import ExpertImitationTrainer, with_expert_keys
from wnepo.gps.trainer import BADMMSettings, BADMMTrainer


class Expert(Protocol):
    """What a guided method needs of its expert.

    Attributes:
        name: ``cfg.expert.name``.
        label: how figures name it (e.g. ``"fitted dynamics"``, ``"MPC expert"``).
        num_conditions: fixed initial conditions (the biped's ``condition=i``).
        env_extra: the extra ``make_env`` options every condition's env needs.
        horizon: T, control steps per episode.
        episodes_per_iteration: expert episodes one iteration records.
        trainer: after :meth:`make_trainer`, the imitation trainer: ``step(record, stop, imitate=) ->
            GPSIterationLog | None``, ``iteration``, ``state_dict()``, ``load_state_dict()``.
    """

    name: str
    label: str
    num_conditions: int
    env_extra: dict
    horizon: int
    episodes_per_iteration: int
    trainer: Any

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        """The expert's own config checks (a :class:`~wnepo.errors.ConfigError` line each), before any env."""

    def make_trainer(self, settings: BADMMSettings, actor, buffer, **common) -> Any:
        """Builds (and keeps) the trainer that imitates this expert with ``actor`` on ``buffer``."""

    def budget_left(self) -> bool:
        """Whether the expert can run another iteration (its own budget, not the run's)."""

    def policy_steps(self, steps: TensorDictBase) -> TensorDictBase:
        """``steps`` (the policy's, ``[N]``) with the keys this expert's steps carry in the shared buffer."""

    def summary(self) -> dict:
        """What ``results.json`` records of the expert."""

    def state_dict(self) -> dict:
        """The checkpointed state beside the trainer's (``"badmm"``)."""

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict` (a checkpoint of a whole run)."""


class LQRExpert:
    """``expert=lqr``: the linear-Gaussian controllers and BADMM (see the module docstring)."""

    name = "lqr"

    def __init__(self, cfg: DictConfig, run: RunContext):
        self.setup = ControllerSetup.from_config(cfg, run)
        self.label = f"{cfg.control.dynamics} dynamics"
        self.num_conditions, self.env_extra = self.setup.num_conditions, self.setup.env_extra
        self.horizon = self.setup.horizon
        self.episodes_per_iteration = self.num_conditions * int(cfg.algo.samples_per_condition)
        self.trainer: BADMMTrainer | None = None

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        """Nothing beyond the iLQG keys, which every guided method checks itself."""

    def make_trainer(self, settings: BADMMSettings, actor, buffer, **common) -> BADMMTrainer:
        self.trainer = BADMMTrainer(settings, self.setup.trainer, self.setup.envs, actor, buffer,
                                    deterministic_envs=self.setup.deterministic_envs, **common)
        return self.trainer

    def budget_left(self) -> bool:
        return True

    def policy_steps(self, steps: TensorDictBase) -> TensorDictBase:
        return steps

    def summary(self) -> dict:
        return {}

    def state_dict(self) -> dict:
        return {"guidance.runtime": self.setup.runtime_state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.setup.load_runtime_state_dict(state["guidance.runtime"])


class MPCExpertGuide:
    """``expert=mpc``: MPC episodes imitated by Eq. 25 (see the module docstring); the source's envs are in the
    trainer's state."""

    name = "mpc"
    label = "MPC expert"

    def __init__(self, cfg: DictConfig, run: RunContext):
        self.source = mpc_episode_source(cfg, run)
        self.num_conditions, self.env_extra = self.source.num_conditions, self.source.env_extra
        self.horizon = self.source.horizon
        self.episodes_per_iteration = self.num_conditions
        self.trainer: ExpertImitationTrainer | None = None

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        """The checks of ``expert=mpc``, shared by every method that uses it (``algo=ilqg expert=mpc`` too)."""
        from wnepo.envs.factory import BIPED_ENVS

        if cfg.env.name not in BIPED_ENVS:
            raise ConfigError(f"env.name={cfg.env.name!r}: expert=mpc needs a biped env ({', '.join(BIPED_ENVS)})")
        n = cfg.algo.get("num_conditions")
        require(is_int(n) and n >= 1, f"algo.num_conditions={n!r} must be an integer >= 1")
        for key in ("episodes_per_condition", "eval_trials"):
            v = cfg.expert.get(key)
            require(v is None or (is_int(v) and v >= 1), f"expert.{key}={v!r} must be an integer >= 1 or null")
        held, limit = cfg.expert.get("holdout_episodes", 0), cfg.expert.get("episodes_per_condition")
        require(is_int(held) and held >= 0, f"expert.holdout_episodes={held!r} must be an integer >= 0")
        require(not held or (limit is not None and held < limit),
                f"expert.holdout_episodes={held} needs expert.episodes_per_condition above it (got {limit!r})")
        require(not held or cfg.algo.name != "ilqg",
                "expert.holdout_episodes applies to the guided methods (the policy's held-out imitation); "
                "algo=ilqg trains no policy")
        folder = cfg.expert.get("cache_dir")
        require(folder is None or (isinstance(folder, str) and folder),
                f"expert.cache_dir={folder!r} must be a folder path or null")
        try:
            settings_from_config(OmegaConf.to_container(cfg.expert, resolve=True))
        except (TypeError, ValueError) as err:
            raise ConfigError(f"expert: {err}") from err

    def make_trainer(self, settings: BADMMSettings, actor, buffer, **common) -> ExpertImitationTrainer:
        self.trainer = ExpertImitationTrainer(settings, self.source, actor, buffer, **common)
        return self.trainer

    def budget_left(self) -> bool:
        return self.source.budget_left()

    def policy_steps(self, steps: TensorDictBase) -> TensorDictBase:
        return with_expert_keys(steps, int(steps.get("action").shape[-1]))

    def summary(self) -> dict:
        summary = self.source.summary()
        if self.trainer is not None and self.trainer.holdout is not None:
            summary["holdout_rmse_final"] = self.trainer.holdout_rmse()
        return summary

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


def mpc_episode_source(cfg: DictConfig, run: RunContext) -> MPCEpisodeSource:
    """The MPC expert's episodes of a run's config (``cfg.env``, ``cfg.expert``, ``cfg.algo.num_conditions``,
    ``cfg.seed``), its groups handed down as plain data."""
    return MPCEpisodeSource(OmegaConf.to_container(cfg.env, resolve=True),
                            OmegaConf.to_container(cfg.expert, resolve=True), int(cfg.algo.num_conditions),
                            int(cfg.seed), run)


#: ``cfg.expert.name`` -> the expert class.
EXPERTS: dict[str, type] = {"lqr": LQRExpert, "mpc": MPCExpertGuide}


def expert_class(cfg: DictConfig) -> type:
    """The class of the expert named by ``cfg.expert.name`` (``lqr`` without an expert group)."""
    name = expert_name(cfg)
    if name not in EXPERTS:
        raise ConfigError(f"expert.name={name!r} is unknown; valid: {', '.join(EXPERTS)}")
    return EXPERTS[name]


def make_expert(cfg: DictConfig, run: RunContext) -> Expert:
    """The expert named by ``cfg.expert.name`` (``lqr`` without an expert group), built for the run."""
    return expert_class(cfg)(cfg, run)


__all__ = ["EXPERTS", "Expert", "LQRExpert", "MPCExpertGuide", "expert_class", "make_expert", "mpc_episode_source"]

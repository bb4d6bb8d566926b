"""The checks of a composed run config, before any env is built or anything is simulated: the run-level keys
here, then each method's own (:meth:`wnepo.algos.Algorithm.validate_config`) and the env's options. Every
failure is one :class:`~wnepo.errors.ConfigError` line naming the key and what is allowed.
"""

from __future__ import annotations

from omegaconf import DictConfig, ListConfig, OmegaConf

from wnepo.errors import ConfigError

#: The methods that read the ``expert`` group (the others have no expert and refuse ``expert=mpc``).
EXPERT_METHODS = ("ilqg", "gps", "we_gps", "gps_ppo", "wnepo")


def validate_config(cfg: DictConfig) -> None:
    """Checks that must pass before any env is built; each failure names the key and what is allowed.

    The run-level checks (:func:`validate_run_config`) come first and import neither torch nor dm_control, so
    that a mistake there is reported in about a second; then the env's name, the method's own checks and one
    build of the env (which compiles the model but runs no step)."""
    validate_run_config(cfg)
    from wnepo.algos import algorithm_for
    from wnepo.envs import ENV_NAMES, make_env

    if cfg.env.name not in ENV_NAMES:
        raise ConfigError(f"env.name={cfg.env.name!r} is unknown; valid: biped, biped_mathworks, or a "
                          f"dm_control task such as walker-walk (all: {', '.join(ENV_NAMES)})")
    algorithm_for(cfg).validate_config(cfg)
    try:
        make_env(cfg.env.name, **(OmegaConf.to_container(cfg.env.options, resolve=True) or {})).close()
    except (ValueError, TypeError) as err:
        raise ConfigError(f"env.options: {err}") from err


def validate_run_config(cfg: DictConfig) -> None:
    """The checks of :func:`validate_config` that need neither torch nor dm_control: ``_target_`` entries, the
    schema of every group, the method's name, and the run-level keys."""
    from wnepo.algos import algo_names
    from wnepo.collectors.backends import validate_collector_config
    from wnepo.schema import buffer_problem, check_config

    check_targets(cfg)
    if cfg.get("algo") is not None and cfg.algo.get("name") not in algo_names():
        raise ConfigError(f"algo.name={cfg.algo.get('name')!r} is unknown; valid: {', '.join(algo_names())}")
    check_config(cfg)
    problem = buffer_problem(cfg.buffer) if cfg.get("buffer") is not None else None
    if problem is not None:
        raise ConfigError(problem)
    if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool):
        raise ConfigError(f"seed={cfg.seed!r} must be an integer")
    if not isinstance(cfg.budget.episodes, int) or cfg.budget.episodes <= 0:
        raise ConfigError(f"budget.episodes={cfg.budget.episodes!r} must be an integer > 0")
    if cfg.budget.env_steps is not None and (not isinstance(cfg.budget.env_steps, int)
                                             or cfg.budget.env_steps <= 0):
        raise ConfigError(f"budget.env_steps={cfg.budget.env_steps!r} must be an integer > 0 or null")
    if not isinstance(cfg.eval.trials, int) or cfg.eval.trials <= 0:
        raise ConfigError(f"eval.trials={cfg.eval.trials!r} must be an integer > 0")
    if not isinstance(cfg.collector.frames_per_batch, int) or cfg.collector.frames_per_batch <= 0:
        raise ConfigError(f"collector.frames_per_batch={cfg.collector.frames_per_batch!r} must be an integer > 0")
    validate_collector_config(OmegaConf.to_container(cfg.collector, resolve=True))  # backend, num_workers, fast, ray
    expert = (cfg.get("expert") or {}).get("name", "lqr")
    if expert != "lqr" and cfg.algo.name not in EXPERT_METHODS:
        raise ConfigError(f"expert={expert} is used by algo={','.join(EXPERT_METHODS)} only, not "
                          f"algo={cfg.algo.name}: it has no expert")
    if cfg.faults.max_consecutive < 1:
        raise ConfigError(f"faults.max_consecutive={cfg.faults.max_consecutive!r} must be an integer >= 1")
    if cfg.checkpoint.every < 0:
        raise ConfigError(f"checkpoint.every={cfg.checkpoint.every!r} must be an integer >= 0 (0: only on a signal)")
    if cfg.checkpoint.keep < 1:
        raise ConfigError(f"checkpoint.keep={cfg.checkpoint.keep!r} must be an integer >= 1")
    kill_at = cfg.debug.get("sigkill_at_episode")
    if kill_at is not None and kill_at < 1:
        raise ConfigError(f"debug.sigkill_at_episode={kill_at!r} must be an episode number >= 1 or null")
    if cfg.device not in ("cpu", "cuda") and not str(cfg.device).startswith("cuda:"):
        raise ConfigError(f"device={cfg.device!r} is unknown; valid: cpu, cuda, cuda:N")
    if cfg.deterministic and int(cfg.collector.get("num_workers", 1)) != 1:
        raise ConfigError(f"collector.num_workers={cfg.collector.num_workers} must be 1 with deterministic=true: "
                          f"worker processes deliver their batches in a varying order")
    if cfg.deterministic and cfg.algo.get("time_limit_s") is not None:
        raise ConfigError(f"algo.time_limit_s={cfg.algo.time_limit_s} must be null with deterministic=true: a "
                          f"wall-clock limit stops runs at varying points")
    if cfg.logger.backend not in ("csv", "tensorboard", "wandb", "none"):
        raise ConfigError(f"logger.backend={cfg.logger.backend!r} is unknown; valid: csv, tensorboard, wandb, none")


#: Packages whose classes a ``_target_`` in the job config may name. wnepo builds its objects itself and
#: instantiates nothing from the config; a ``_target_`` elsewhere would be a class some other code could be
#: made to import and call, so it is refused. (Hydra's own ``hydra.launcher._target_`` is not job config.)
ALLOWED_TARGET_PACKAGES = ("wnepo.", "torchrl.")


def check_targets(cfg: DictConfig, path: str = "") -> None:
    """Refuse any ``_target_`` outside :data:`ALLOWED_TARGET_PACKAGES` in the job config."""
    if isinstance(cfg, ListConfig):
        for i, value in enumerate(cfg):
            check_targets(value, f"{path}[{i}]")
        return
    for key, value in (cfg.items() if isinstance(cfg, DictConfig) else []):
        where = f"{path}.{key}" if path else str(key)
        if key == "_target_" and not str(value).startswith(ALLOWED_TARGET_PACKAGES):
            raise ConfigError(f"{where}={value!r} is not allowed: a _target_ may only name a class of "
                              f"{' or '.join(p.rstrip('.') for p in ALLOWED_TARGET_PACKAGES)}")
        if isinstance(value, DictConfig | ListConfig):
            check_targets(value, where)

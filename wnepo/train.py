"""``wnepo-train``: the Hydra application that trains one method and writes a results folder.

The run-directory contract, which every method keeps (Hydra's run directory, ``outputs/DATE/TIME_ALGO_ENV_sSEED``
by default, or ``multirun/DATE/TIME/ALGO_ENV_sSEED`` for a sweep):

* ``results.json``: ``algo``, ``env``, ``seed``, ``episodes``, ``env_steps`` (every training interaction with
  the simulator, controller rollouts included, evaluation excluded) and the evaluation summary
  ``eval_{return,distance_m,steps,effort}_{mean,std}``, ``eval_fall_rate``; no wall-clock figures;
* ``timing.json``: wall-clock seconds of training and evaluation;
* ``curve.csv``: one row per training episode (episode, env_steps, source, return, distance_m, steps, ...);
* ``eval_trials.csv``: one row per evaluation trial;
* ``curve.png``: the learning curve;
* ``walk.csv``: a step-by-step trace of one evaluation walk (actions, torques, torso x/y/z, vx, foot contact
  forces) and ``walk.mp4`` (or ``.gif``) of it where GL is available, else ``video_note.txt`` saying why not;
* ``iterations.csv`` (methods with controllers): one row per controller iteration, the columns
  ``iteration, episodes, env_steps, controller_return, controller_distance_m, policy_return, policy_distance_m,
  eta, kl`` (``episodes``/``env_steps`` cumulative at the iteration's end, ``eta`` the dual variable and
  ``kl`` the KL divergence of the controller update; any value may be left empty);
* ``imitation.csv`` (methods that imitate controllers): one row per imitation epoch, ``iteration, epoch, rmse``;
* ``logs/``: the TorchRL logger's output (CSV by default); ``checkpoints/final.pt``; ``.hydra/``: the config.

``wnepo-report`` (:mod:`wnepo.report`) reads these files; the column lists are also
``wnepo.report.ITERATIONS_FIELDS`` and ``IMITATION_FIELDS``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from wnepo.algos import RunContext, algorithm_class
from wnepo.evaluate import MAX_EVAL_STEPS, evaluate_policy, write_trials_csv
from wnepo.metrics import summarize
from wnepo.plots import plot_learning_curve
from wnepo.recording import EpisodeRecorder
from wnepo.render import GLUnavailableError, configure_gl, record_walk, video_fps, write_trace_csv, write_video


class ConfigError(ValueError):
    """A bad config value, reported as one line before anything is simulated."""


def validate_config(cfg: DictConfig) -> None:
    """Checks that must pass before any env is built; each failure names the key and what is allowed."""
    from wnepo.algos import algo_names
    from wnepo.envs import ENV_NAMES

    if cfg.env.name not in ENV_NAMES:
        raise ConfigError(f"env.name={cfg.env.name!r} is unknown; valid: biped, biped_mathworks, or a "
                          f"dm_control task such as walker-walk (all: {', '.join(ENV_NAMES)})")
    if cfg.algo.name not in algo_names():
        raise ConfigError(f"algo.name={cfg.algo.name!r} is unknown; valid: {', '.join(algo_names())}")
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
    if cfg.logger.backend not in ("csv", "tensorboard", "wandb", "none"):
        raise ConfigError(f"logger.backend={cfg.logger.backend!r} is unknown; valid: csv, tensorboard, wandb, none")
    algorithm_class(cfg.algo.name).validate_config(cfg)
    # Env options are checked by building the dm_control task once: that compiles the model but runs no step.
    from wnepo.envs import make_env

    try:
        make_env(cfg.env.name, **(OmegaConf.to_container(cfg.env.options, resolve=True) or {})).close()
    except (ValueError, TypeError) as err:
        raise ConfigError(f"env.options: {err}") from err


def make_logger(cfg: DictConfig, run_dir: Path):
    """The TorchRL logger named by ``logger.backend`` (``none`` for no logger)."""
    if cfg.logger.backend == "none":
        return None
    from torchrl.record.loggers import get_logger

    kwargs = {}
    if cfg.logger.backend == "wandb":
        kwargs = {"project": cfg.logger.get("project", "wnepo"), "offline": cfg.logger.get("offline", True),
                  "config": OmegaConf.to_container(cfg, resolve=True)}
    return get_logger(cfg.logger.backend, logger_name=str(run_dir / "logs"), experiment_name="train", **kwargs)


def build_algorithm(cfg: DictConfig, run_dir: Path, recorder: EpisodeRecorder | None, logger=None):
    """The algorithm named by ``cfg.algo.name`` with its run context."""
    run = RunContext(cfg=cfg, run_dir=Path(run_dir), recorder=recorder, logger=logger)
    return algorithm_class(cfg.algo.name)(cfg, run)


def seed_everything(seed: int) -> None:
    """Seeds torch, NumPy's and Python's global generators: some libraries (dm_control's task randomness when
    an env is built without a seed, before a collector reseeds it) draw from the global NumPy state."""
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def run_training(cfg: DictConfig, run_dir: Path) -> dict:
    """Train, evaluate and write the run directory; returns the content of ``results.json``."""
    validate_config(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_everything(int(cfg.seed))
    logger = make_logger(cfg, run_dir)
    timing = {}
    with EpisodeRecorder(run_dir, int(cfg.budget.episodes), cfg.budget.env_steps, logger=logger,
                         progress=bool(cfg.progress)) as recorder:
        algo = build_algorithm(cfg, run_dir, recorder, logger)
        start = time.perf_counter()
        algo.train()
        timing["train_s"] = time.perf_counter() - start
    algo.save_checkpoint(run_dir / "checkpoints" / "final.pt")

    start = time.perf_counter()
    env_options = OmegaConf.to_container(cfg.env.options, resolve=True) or {}
    trials = evaluate_policy(algo.evaluation_policy, cfg.env.name, trials=int(cfg.eval.trials),
                             seed=int(cfg.seed) + int(cfg.eval.seed_offset), env_options=env_options,
                             progress=bool(cfg.progress))
    timing["eval_s"] = time.perf_counter() - start
    write_trials_csv(trials, run_dir / "eval_trials.csv")

    results = {"algo": cfg.algo.name, "env": cfg.env.name, "seed": int(cfg.seed),
               "episodes": recorder.episodes, "env_steps": recorder.env_steps,
               **summarize(trials), **run_summary(algo)}
    (run_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    if recorder.history:
        plot_learning_curve(recorder.history, run_dir / "curve.png",
                            title=f"{cfg.algo.name} on {cfg.env.name}, seed {cfg.seed}")
    start = time.perf_counter()
    write_walk(algo, cfg, run_dir, env_options)
    timing["walk_s"] = time.perf_counter() - start
    (run_dir / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    return results


def run_summary(algo) -> dict:
    """Method-specific entries of ``results.json`` (e.g. WNEPO's ``switch_episode``)."""
    return dict(algo.run.summary)


def write_walk(algo, cfg: DictConfig, run_dir: Path, env_options: dict) -> None:
    """One evaluation walk (the first trial's env and policy): ``walk.csv`` always, ``walk.mp4`` if
    ``cfg.video`` and GL is available, else ``video_note.txt`` saying why not."""
    from wnepo.envs import make_env

    policy, extra = algo.evaluation_policy(0)
    env = make_env(cfg.env.name, seed=int(cfg.seed) + int(cfg.eval.seed_offset), **{**env_options, **extra})
    frame_every = 2
    try:
        try:
            trace, frames = record_walk(env, policy, max_steps=MAX_EVAL_STEPS, render=bool(cfg.video),
                                        frame_every=frame_every)
        except GLUnavailableError as err:
            (run_dir / "video_note.txt").write_text(f"No video was rendered: {err}\n")
            trace, frames = record_walk(env, policy, max_steps=MAX_EVAL_STEPS, render=False)
        write_trace_csv(trace, run_dir / "walk.csv")
        if frames:
            write_video(frames, run_dir / "walk.mp4", fps=video_fps(env.base_env._env.control_timestep(),
                                                                    frame_every))
    finally:
        env.close()


@hydra.main(version_base="1.3", config_path="pkg://wnepo.conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    try:
        results = run_training(cfg, Path(HydraConfig.get().runtime.output_dir))
    except ConfigError as err:
        print(f"wnepo-train: {err}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps({k: results[k] for k in ("algo", "env", "episodes", "eval_distance_m_mean",
                                              "eval_return_mean", "eval_fall_rate")}))


def main() -> None:
    """Console-script entry point (``wnepo-train``)."""
    configure_gl()
    _hydra_main()


if __name__ == "__main__":
    main()

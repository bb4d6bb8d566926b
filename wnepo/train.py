"""``wnepo-train``: the Hydra application that trains one method and writes a results folder.

The run-directory contract, which every method keeps (Hydra's run directory, ``outputs/DATE/TIME_ALGO_ENV_sSEED``
by default, or ``multirun/DATE/TIME/ALGO_ENV_sSEED`` for a sweep):

* ``results.json``: ``algo``, ``env``, ``seed``, ``episodes``, ``env_steps`` (every training interaction with
  the simulator, controller rollouts included, evaluation excluded) and the evaluation summary
  ``eval_{return,distance_m,steps,effort}_{mean,std}``, ``eval_fall_rate``, ``eval_faults``, ``stop_reason``
  (the key that ended training, :func:`stop_reason`); no wall-clock figures;
* ``timing.json``: wall-clock seconds of training and evaluation;
* ``curve.csv``: one row per training episode (episode, env_steps, source, return, distance_m, steps, effort,
  fell, fault);
* ``eval_trials.csv``: one row per evaluation trial;
* ``curve.png``: the learning curve;
* ``walk.csv``: a step-by-step trace of one evaluation walk (actions, torques, torso x/y/z, vx, foot contact
  forces) and ``walk.mp4`` (or ``.gif``) of it where GL is available, else ``video_note.txt`` saying why not;
* ``iterations.csv`` (methods with controllers): one row per controller iteration, the columns
  ``iteration, episodes, env_steps, controller_return, controller_distance_m, policy_return, policy_distance_m,
  eta, kl`` (``episodes``/``env_steps`` cumulative at the iteration's end, ``eta`` the dual variable and
  ``kl`` the KL divergence of the controller update; any value may be left empty);
* ``imitation.csv`` (methods that imitate controllers): one row per imitation epoch, ``iteration, epoch, rmse``;
* ``logs/``: the TorchRL logger's output (CSV by default); ``checkpoints/final.pt``, the periodic
  ``checkpoints/ckpt_NNNNNN.pt`` that ``resume`` continues from (:mod:`wnepo.checkpoint`); ``.hydra/``: the
  config.

``wnepo-report`` (:mod:`wnepo.reporting`) reads these files; their columns are :mod:`wnepo.runfiles`
(``ITERATIONS_FIELDS``, ``IMITATION_FIELDS``, ...).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from wnepo.algos import build_algorithm
from wnepo.checkpoint import Checkpointer, CheckpointError, RunInterrupted
from wnepo.checkpoint.signals import StopRequest
from wnepo.envs import has_fall_rule
from wnepo.errors import ConfigError
from wnepo.evaluate import MAX_EVAL_STEPS, evaluate_policy, write_trials_csv
from wnepo.faults import RunFault
from wnepo.metrics import summarize, time_to_walk_episode
from wnepo.recording import EpisodeRecorder
from wnepo.render import (
    configure_gl,
    record_walk_any_gl,
    schematic_path,
    video_fps,
    write_trace_csv,
    write_video,
)
from wnepo.reporting.figures import plot_learning_curve, write_run_figures
from wnepo.reporting.methods import config_method_id
from wnepo.runfiles import folder_part
from wnepo.validation import validate_config

log = logging.getLogger(__name__)


OmegaConf.register_new_resolver("wnepo.folder", folder_part, replace=True)  # run folders: conf/config.yaml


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


def seed_everything(seed: int) -> None:
    """Seeds torch, NumPy's and Python's global generators: some libraries (dm_control's task randomness when
    an env is built without a seed, before a collector reseeds it) draw from the global NumPy state."""
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def configure_determinism(cfg: DictConfig) -> None:
    """``deterministic=true``: deterministic torch kernels, one intra-op thread, and a configuration whose
    collection order is fixed (one worker, no wall-clock time limit). Same seed, config and machine then give
    byte-identical ``results.json`` and ``curve.csv``; every run is seeded either way."""
    if not bool(cfg.deterministic):
        return
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)


def resume_directory(cfg: DictConfig, run_dir: Path) -> Path | None:
    """The run directory to continue: ``resume=true`` the command's own (``hydra.run.dir``), ``resume=PATH``
    that path; None for a fresh run."""
    resume = cfg.get("resume", False)
    if resume is None or resume is False:
        return None
    if resume is True:
        return Path(run_dir)
    if isinstance(resume, str) and resume:
        path = Path(resume)
        if not path.is_dir():
            raise ConfigError(f"resume={resume!r}: no such run directory (valid: true, false or a run directory)")
        return path
    raise ConfigError(f"resume={resume!r} must be true, false or the path of a run directory")


#: Keys a resumed run takes from its command line rather than from the checkpoint's config.
COMMAND_LINE_KEYS = ("resume", "progress", "debug")


def config_to_resume(cfg: DictConfig, payload: dict) -> DictConfig:
    """The checkpoint's config with :data:`COMMAND_LINE_KEYS` from ``cfg``; other differences are logged."""
    saved = OmegaConf.create(payload["config"])
    mine = OmegaConf.to_container(cfg, resolve=True)
    theirs = OmegaConf.to_container(saved, resolve=True)
    changed = sorted(k for k in set(mine) | set(theirs) if k not in COMMAND_LINE_KEYS and mine.get(k) != theirs.get(k))
    if changed:
        log.warning("resume: the run continues with its checkpoint's config; the command line differs in: %s",
                    ", ".join(changed))
    for key in COMMAND_LINE_KEYS:
        if key in cfg:
            OmegaConf.update(saved, key, OmegaConf.to_container(cfg, resolve=True)[key], force_add=True)
    return saved


def _kill_hook(cfg: DictConfig):
    """``debug.sigkill_at_episode=N``: the process kills itself (SIGKILL, no clean-up) after recording episode
    N, for the tests that resume a killed run."""
    at = (cfg.get("debug") or {}).get("sigkill_at_episode")
    if at is None:
        return None

    def hook(episodes: int) -> None:
        if episodes == int(at):
            os.kill(os.getpid(), signal.SIGKILL)

    return hook


def run_training(cfg: DictConfig, run_dir: Path) -> dict:
    """Train, evaluate and write the run directory; returns the content of ``results.json``.

    With ``resume`` set, the run continues from the newest usable checkpoint of the run directory it names.
    """
    resume_dir = resume_directory(cfg, run_dir)
    payload = checkpoint_path = None
    if resume_dir is not None:
        run_dir = resume_dir
        payload, checkpoint_path = Checkpointer(run_dir, every=0).load_any()
        cfg = config_to_resume(cfg, payload)
    validate_config(cfg)
    configure_determinism(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_everything(int(cfg.seed))
    checkpointer = Checkpointer(run_dir, every=int(cfg.checkpoint.every), keep=int(cfg.checkpoint.keep),
                                config=OmegaConf.to_yaml(cfg, resolve=True))
    if payload is not None:
        checkpointer.check(payload, checkpoint_path, cfg.algo.name)
    else:
        stale = checkpointer.store.clear()
        if stale:
            log.warning("a fresh run in %s: removed the %d checkpoints of the run that was there before (%s)",
                        run_dir, len(stale), ", ".join(p.name for p in stale))
    logger = make_logger(cfg, run_dir)
    timing = {}
    with StopRequest() as stop, EpisodeRecorder(
            run_dir, int(cfg.budget.episodes), cfg.budget.env_steps, logger=logger, progress=bool(cfg.progress),
            append=payload is not None, on_episode=_kill_hook(cfg),
            max_consecutive_faults=int(cfg.faults.max_consecutive)) as recorder:
        algo = build_algorithm(cfg, run_dir, recorder, logger)
        algo.run.checkpointer, checkpointer.stop = checkpointer, stop
        if payload is not None:
            algo.run.resuming = True
            message = checkpointer.restore(payload, checkpoint_path, algo, recorder)
            print(f"wnepo-train: {message}", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            if payload is None or not payload.get("training_finished", False):
                algo.train()
            if stop.requested:  # the signal came during the last iteration: no boundary followed it
                raise RunInterrupted(stop.requested, checkpointer.save(algo, recorder, finished=True))
        except RunFault as err:
            path = run_dir / "checkpoints" / "fault.pt"
            if not path.exists() or "fault.pt" not in str(err):  # the method may have written it where it failed
                algo.save_checkpoint(path, run=True)
            last = checkpointer.last_path.name if checkpointer.last_path else "none yet"
            raise RunFault(f"{err} (episode {recorder.episodes}, env step {recorder.env_steps}); the state at the "
                           f"fault is in {path}, the last periodic checkpoint is {last} (resume=true continues "
                           f"from it)") from err
        timing["train_s"] = time.perf_counter() - start
    algo.save_checkpoint(run_dir / "checkpoints" / "final.pt")

    start = time.perf_counter()
    env_options = OmegaConf.to_container(cfg.env.options, resolve=True) or {}
    trials = evaluate_policy(algo.evaluation_policy, cfg.env.name,
                             trials=algo.evaluation_trials(int(cfg.eval.trials)),
                             seed=int(cfg.seed) + int(cfg.eval.seed_offset), env_options=env_options,
                             progress=bool(cfg.progress))
    timing["eval_s"] = time.perf_counter() - start
    write_trials_csv(trials, run_dir / "eval_trials.csv")

    walk_episode = time_to_walk_episode(recorder.history)
    results = {"algo": cfg.algo.name, "env": cfg.env.name, "seed": int(cfg.seed),
               "gamma": OmegaConf.select(cfg, "algo.gamma"), "buffer": OmegaConf.select(cfg, "buffer.kind"),
               "imitation_weights": OmegaConf.select(cfg, "algo.badmm.imitation_weights"),
               "episodes": recorder.episodes, "env_steps": recorder.env_steps,
               "time_to_walk_episode": walk_episode,
               **summarize(trials, falls=has_fall_rule(cfg.env.name)), **run_summary(algo)}
    results["stop_reason"] = stop_reason(cfg, recorder.spent_budget, results)
    timing["time_to_walk_s"] = None if walk_episode is None else recorder.wall_s[walk_episode - 1]
    (run_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    if recorder.history:
        plot_learning_curve(recorder.history, run_dir / "curve.png",
                            title=f"{cfg.algo.name} on {cfg.env.name}, seed {cfg.seed}")
    write_run_figures(run_dir, config_method_id(cfg),
                      f"{algo.run_label}, seed {cfg.seed}")  # fig4.png, fig5.png where the method logs iterations
    start = time.perf_counter()
    write_walk(algo, cfg, run_dir, env_options)
    timing["walk_s"] = time.perf_counter() - start
    (run_dir / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    return results


def stop_reason(cfg: DictConfig, spent_budget: str | None, summary: dict) -> str:
    """The key that ended training, for ``results.json`` (the Table 3 issue: "report which cap bound each run"):
    ``algo.time_limit_s`` (the method's wall-clock cap), ``budget.episodes``, ``budget.env_steps``,
    ``expert.episodes_per_condition`` (every condition spent its expert episodes), ``converged`` (the controllers'
    convergence test, Algorithm 1 line 10, with ``algo.stop_when_converged``: ilqg, gps, we_gps),
    ``algo.iterations``, or ``none of the caps`` (the method ended for a reason of its own). ``spent_budget`` is
    the recorder's (:attr:`~wnepo.recording.EpisodeRecorder.spent_budget`), ``summary`` what the method recorded
    (``run.summary``)."""
    if summary.get("stopped_by_time_limit"):
        return "algo.time_limit_s"
    if spent_budget is not None:
        return spent_budget
    limit = OmegaConf.select(cfg, "expert.episodes_per_condition")
    conditions = OmegaConf.select(cfg, "algo.num_conditions")
    if limit is not None and conditions is not None and summary.get("expert_episodes") == int(limit) * int(conditions):
        return "expert.episodes_per_condition"
    converged = summary.get("ilqg_converged_iteration", summary.get("controllers_converged_iteration"))
    if converged is not None and OmegaConf.select(cfg, "algo.stop_when_converged"):
        return "converged"
    if OmegaConf.select(cfg, "algo.iterations") is not None:
        return "algo.iterations"
    return "none of the caps"


def run_summary(algo) -> dict:
    """Method-specific entries of ``results.json`` (e.g. WNEPO's ``switch_episode``)."""
    return dict(algo.run.summary)


def write_walk(algo, cfg: DictConfig, run_dir: Path, env_options: dict) -> None:
    """One evaluation walk (the first trial's env and policy): ``walk.csv`` always; with ``cfg.video``
    ``walk.mp4`` where GL is available, else ``walk_schematic.mp4`` (or ``.gif``) drawn without GL and
    ``video_note.txt`` saying why; with ``video=false`` only the note."""
    from wnepo.envs import make_env

    policy, extra = algo.evaluation_policy(0)
    env = make_env(cfg.env.name, seed=int(cfg.seed) + int(cfg.eval.seed_offset), **{**env_options, **extra})
    frame_every = 2
    note = run_dir / "video_note.txt"
    video = run_dir / "walk.mp4"
    try:
        trace, frames, gl_error = record_walk_any_gl(env, policy, max_steps=MAX_EVAL_STEPS, render=bool(cfg.video),
                                                     frame_every=frame_every)
        note.unlink(missing_ok=True)  # a resumed or repeated run: the note of an earlier try is stale
        if gl_error is not None:
            video = schematic_path(video)
            note.write_text(f"MuJoCo's render needs OpenGL, which is missing here: {gl_error}. The video is a "
                            f"schematic drawn from the model's geoms instead ({video.name}).\n")
        write_trace_csv(trace, run_dir / "walk.csv")
        if frames:
            write_video(frames, video, fps=video_fps(env.base_env._env.control_timestep(), frame_every))
        elif not cfg.video:
            note.write_text("No video: the run was made with video=false.\n")
    finally:
        env.close()


@hydra.main(version_base="1.3", config_path="pkg://wnepo.conf", config_name="config")
def run_app(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    try:
        results = run_training(cfg, Path(HydraConfig.get().runtime.output_dir))
    except ConfigError as err:
        print(f"wnepo-train: {err}", file=sys.stderr)
        sys.exit(2)
    except CheckpointError as err:
        print(f"wnepo-train: {err}", file=sys.stderr)
        sys.exit(1)
    except RunInterrupted as err:
        print(f"wnepo-train: {err}", file=sys.stderr)
        sys.exit(err.exit_status)
    except RunFault as err:
        print(f"wnepo-train: stopped: {err}", file=sys.stderr)
        sys.exit(1)
    print(json.dumps({k: results[k] for k in ("algo", "env", "episodes", "eval_distance_m_mean",
                                              "eval_return_mean", "eval_fall_rate")}))


def main() -> None:
    """``python -m wnepo.train [OVERRIDES]``: the command line checked (:func:`wnepo.overrides.preflight`), then
    the Hydra app (the console script ``wnepo-train`` is :func:`wnepo.launch.train`, which checks first)."""
    from wnepo.overrides import preflight

    configure_gl()
    preflight(sys.argv[1:])
    run_app()


if __name__ == "__main__":
    main()

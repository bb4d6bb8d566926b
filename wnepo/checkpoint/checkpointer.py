"""The run's checkpointer: when to write a checkpoint, what it holds, and how a run resumes from one.

Methods call :meth:`wnepo.algos.RunContext.boundary` at the end of each of their iterations (a PPO update, an
iLQG or BADMM iteration), where nothing is half done; the checkpointer writes a checkpoint there every
``every``-th boundary and whenever a stop signal is pending, after which it raises :class:`RunInterrupted`.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from wnepo.checkpoint.rng import capture_rng, restore_rng
from wnepo.checkpoint.run_files import file_sizes, truncate_to
from wnepo.checkpoint.signals import EXIT_STATUS, StopRequest
from wnepo.checkpoint.store import CheckpointError, CheckpointStore

log = logging.getLogger(__name__)

FORMAT = 1


#: Hydra's record of a run, kept in each checkpoint so that a resumed run's ``.hydra/`` stays the run's own.
HYDRA_FILES = ("config.yaml", "overrides.yaml", "hydra.yaml")


def read_hydra_files(run_dir: Path) -> dict[str, str]:
    folder = Path(run_dir) / ".hydra"
    return {name: (folder / name).read_text() for name in HYDRA_FILES if (folder / name).is_file()}


class RunInterrupted(Exception):
    """A stop signal ended the run at an iteration boundary, after writing ``path``."""

    def __init__(self, signal_name: str, path: Path):
        super().__init__(f"stopped by {signal_name} after writing {path}; continue with resume=true")
        self.signal_name, self.path = signal_name, path

    @property
    def exit_status(self) -> int:
        return EXIT_STATUS.get(self.signal_name, 1)


class Checkpointer:
    """Periodic and on-signal checkpoints of one run (see the package docstring).

    Args:
        run_dir: the run directory; checkpoints go to ``run_dir/checkpoints``.
        every: write one every this many iteration boundaries (0: only on a signal).
        keep: how many periodic checkpoints to keep.
        stop: the signal watcher (None: signals are not watched).
        config: the run's resolved config (YAML), stored in each checkpoint: a resumed run continues with it.
    """

    def __init__(self, run_dir: Path, every: int, keep: int = 2, stop: StopRequest | None = None,
                 config: str = ""):
        if every < 0:
            raise ValueError(f"checkpoint.every={every} must be >= 0")
        self.run_dir = Path(run_dir)
        self.store = CheckpointStore(self.run_dir / "checkpoints", keep=keep)
        self.every = every
        self.stop = stop
        self.config = config
        self.hydra_files = read_hydra_files(self.run_dir)
        self.boundaries = 0
        self.last_path: Path | None = None

    def boundary(self, algo, recorder) -> None:
        """One iteration boundary of ``algo``: checkpoint if due or if a stop was requested (then raise)."""
        self.boundaries += 1
        requested = self.stop.requested if self.stop is not None else None
        if requested or (self.every and self.boundaries % self.every == 0):
            self.save(algo, recorder)
        if requested:
            raise RunInterrupted(requested, self.last_path)

    def payload(self, algo, recorder, finished: bool = False) -> dict:
        """Everything the run needs to continue: tensors and plain data only. ``finished``: training is over
        (a signal came during its last iteration); a resumed run goes on to the evaluation."""
        return {"format": FORMAT, "algo": algo.name, "config": self.config, "hydra_files": self.hydra_files,
                "boundaries": self.boundaries, "training_finished": finished,
                "state": algo.run_state_dict(), "recorder": recorder.state_dict(), "rng": capture_rng(),
                "summary": json.dumps(algo.run.summary), "files": file_sizes(self.run_dir)}

    def save(self, algo, recorder, finished: bool = False) -> Path:
        self.last_path = self.store.save(self.payload(algo, recorder, finished), self.boundaries)
        log.info("checkpoint %s (episode %d, env step %d)", self.last_path.name, recorder.episodes,
                 recorder.env_steps)
        return self.last_path

    def load_any(self) -> tuple[dict, Path]:
        """The newest usable checkpoint and its path, with the run's files cut back to it (call before the
        recorder and the method open them). A damaged newer checkpoint is reported (warning) and skipped.

        Raises:
            CheckpointError: no usable checkpoint.
        """
        payload, path, problems = self.store.load_latest()
        for problem in problems:
            log.warning("%s; using an older checkpoint", problem)
            print(f"wnepo-train: {problem}; using {path.name}", file=sys.stderr, flush=True)
        try:
            truncate_to(self.run_dir, payload["files"])
        except ValueError as err:
            raise CheckpointError(f"cannot resume from {path}: {err}") from err
        return payload, path

    @staticmethod
    def check(payload: dict, path: Path, algo_name: str) -> None:
        """Raises CheckpointError when the checkpoint is of another method."""
        if payload["algo"] != algo_name:
            raise CheckpointError(f"{path} is a checkpoint of algo={payload['algo']}, not algo={algo_name}")

    def restore(self, payload: dict, path: Path, algo, recorder) -> str:
        """Restore ``algo``, ``recorder`` and the global generators from a :meth:`load` ed checkpoint; returns
        the line the run logs."""
        algo.load_state_dict(payload["state"])
        recorder.load_state_dict(payload["recorder"])
        # Hydra rewrote RUN_DIR/.hydra/ for the resuming command (resume=true): put the run's own files back
        self.hydra_files = dict(payload.get("hydra_files") or {})
        for name, text in self.hydra_files.items():
            (self.run_dir / ".hydra" / name).write_text(text)
        algo.run.summary.clear()
        algo.run.summary.update(json.loads(payload["summary"]))
        restore_rng(payload["rng"])
        self.boundaries = int(payload["boundaries"])
        self.last_path = path
        message = (f"resumed from {path.relative_to(self.run_dir)} (episode {recorder.episodes}, "
                   f"env step {recorder.env_steps}, iteration boundary {self.boundaries})")
        log.info(message)
        return message


__all__ = ["Checkpointer", "RunInterrupted"]

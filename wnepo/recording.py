"""Training-side bookkeeping: every finished training episode becomes a row of ``curve.csv``, a point of the
TorchRL logger's learning curve, and a tick of the progress bar; the recorder also owns the budget.

Collectors hand out flat ``[N]`` batches in which an episode may start in one batch and end in a later one.
:meth:`EpisodeRecorder.record_batch` keeps the unfinished tail of each trajectory (keyed by
``("collector", "traj_ids")``) until its ``("next", "done")`` step arrives, so every episode is counted once
and whole.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from wnepo.faults import FaultCounter
from wnepo.metrics import EpisodeMetrics, episode_metrics
from wnepo.plain import tensordict_from_plain, tensordict_to_plain

CURVE_FIELDS = ("episode", "env_steps", "source", "return", "distance_m", "steps", "effort", "fell", "fault")


def open_log(path: Path, append: bool):
    """``(file, needs_header)``: ``path`` opened to append to (a resumed run's existing log) or anew."""
    append = append and path.exists() and path.stat().st_size > 0
    return path.open("a" if append else "w", newline=""), not append


class EpisodeRecorder:
    """Writes ``curve.csv``, logs the learning curve and enforces the episode / env-step budget.

    Args:
        run_dir: the run directory; ``curve.csv`` is written there.
        max_episodes: the episode budget (``budget.episodes``).
        max_env_steps: optional env-step budget (``budget.env_steps``).
        logger: an optional TorchRL logger (``log_scalar(name, value, step)``).
        progress: show a tqdm progress bar.
        append: continue an existing ``curve.csv`` (a resumed run; :meth:`load_state_dict` restores the
            counters) instead of starting a new one.
        on_episode: called with the episode count after each recorded episode (fault injection in tests).
        max_consecutive_faults: episodes in a row ended by a simulator fault that stop the run
            (:class:`~wnepo.faults.RunFault`).
    """

    def __init__(self, run_dir: Path, max_episodes: int, max_env_steps: int | None = None, logger=None,
                 progress: bool = True, append: bool = False, on_episode=None, max_consecutive_faults: int = 10):
        if max_episodes <= 0:
            raise ValueError(f"budget.episodes must be > 0, got {max_episodes}")
        if max_env_steps is not None and max_env_steps <= 0:
            raise ValueError(f"budget.env_steps must be > 0 or null, got {max_env_steps}")
        self.path = Path(run_dir) / "curve.csv"
        self.max_episodes = max_episodes
        self.max_env_steps = max_env_steps
        self.logger = logger
        self.episodes = 0
        self.env_steps = 0
        self.history: list[dict] = []
        self._pending: dict[int, list[TensorDictBase]] = {}
        self._start = time.perf_counter()
        self._steps_at_start = 0
        self._episodes_at_start = 0  # counts at the start or the resume: the bar's rate counts what came after
        self._wall_offset = 0.0
        self.wall_s: list[float] = []  # training wall time at the end of each episode (kept out of curve.csv)
        self.on_episode = on_episode
        self.faults = FaultCounter("episode ended by a simulator fault", max_consecutive_faults, warn=False)
        self._file, header = open_log(self.path, append)
        self._writer = csv.DictWriter(self._file, fieldnames=CURVE_FIELDS)
        if header:
            self._writer.writeheader()
        # smoothing=0: the ETA from the mean rate, which stays right when the bar changes budget (below);
        # miniters=1: tqdm's dynamic miniters would grow to the jump of a resume or a budget switch and stall
        # the redraws for as long
        self._bar = tqdm(total=max_episodes, unit="ep", desc="train", disable=not progress, dynamic_ncols=True,
                         smoothing=0, miniters=1)
        self._advance_bar()

    def binding_budget(self) -> tuple[int, int, str]:
        """``(done, total, unit)`` of the budget nearer to its end: episodes (``"ep"``) or env steps (``"step"``).

        Training stops at whichever budget runs out first, so that is the one the progress bar counts.
        """
        if self.max_env_steps is not None and (
            self.env_steps / self.max_env_steps > self.episodes / self.max_episodes
        ):
            return (self.env_steps, self.max_env_steps, "step")
        return (self.episodes, self.max_episodes, "ep")

    def _advance_bar(self) -> None:
        done, total, unit = self.binding_budget()
        self._bar.total, self._bar.unit = total, unit
        # tqdm's rate (and ETA) is (n - initial) / elapsed: a resumed run's earlier work is not counted as done now
        self._bar.initial = self._steps_at_start if unit == "step" else self._episodes_at_start
        self._bar.update(done - self._bar.n)  # tqdm's own rate limit decides when to redraw

    @property
    def spent_budget(self) -> str | None:
        """The budget that is spent, by its config key: ``"budget.episodes"`` (checked first),
        ``"budget.env_steps"``, or None while both remain."""
        if self.episodes >= self.max_episodes:
            return "budget.episodes"
        if self.max_env_steps is not None and self.env_steps >= self.max_env_steps:
            return "budget.env_steps"
        return None

    @property
    def exhausted(self) -> bool:
        """True once either budget is spent."""
        return self.spent_budget is not None

    def record_episode(self, episode: TensorDictBase, source: str = "policy") -> EpisodeMetrics:
        """Record one whole training episode (batch size ``[T]``)."""
        metrics = episode_metrics(episode)
        self.episodes += 1
        self.env_steps += metrics.steps
        row = {"episode": self.episodes, "env_steps": self.env_steps, "source": source, **metrics.as_row()}
        self.history.append(row)
        self.wall_s.append(self._wall_offset + time.perf_counter() - self._start)
        self._writer.writerow(row)
        self._file.flush()
        if self.logger is not None:
            for name in ("return", "distance_m", "steps", "effort"):
                self.logger.log_scalar(f"train/{name}", float(row[name]), step=self.episodes)
            self.logger.log_scalar("train/env_steps", float(self.env_steps), step=self.episodes)
        elapsed = max(time.perf_counter() - self._start, 1e-9)
        self._bar.set_postfix(ep=self.episodes, ret=f"{metrics.return_:.1f}", dist=f"{metrics.distance_m:.2f}m",
                              sps=f"{(self.env_steps - self._steps_at_start) / elapsed:.0f}", src=source,
                              refresh=False)
        self._advance_bar()
        if self.logger is not None and metrics.fault:
            self.logger.log_scalar("train/sim_faults", float(self.faults.total + 1), step=self.episodes)
        self.faults.record(not metrics.fault, f"episode {self.episodes} (step {metrics.steps})")
        if self.on_episode is not None:
            self.on_episode(self.episodes)
        return metrics

    def record_batch(self, batch: TensorDictBase, source: str = "policy") -> list[EpisodeMetrics]:
        """Record every episode that ends in a flat ``[N]`` collector batch; keep unfinished ones pending.

        Steps of an episode still running when the budget runs out are not counted: the budget counts
        whole episodes, and ``env_steps`` is the sum of their lengths.
        """
        batch = batch.reshape(-1)
        done = batch.get(("next", "done")).reshape(-1)
        traj_ids = batch.get(("collector", "traj_ids"), None)
        if traj_ids is None:
            traj_ids = torch.cumsum(done.long(), 0) - done.long()
        traj_ids = traj_ids.reshape(-1)
        finished = []
        for traj_id in torch.unique_consecutive(traj_ids).tolist():
            steps = batch[traj_ids == traj_id]
            self._pending.setdefault(traj_id, []).append(steps)
            if bool(steps.get(("next", "done"))[-1]):
                parts = self._pending.pop(traj_id)
                episode = parts[0] if len(parts) == 1 else torch.cat(parts)
                if not self.exhausted:
                    finished.append(self.record_episode(episode, source=source))
        return finished

    def drop_pending(self) -> None:
        """Forget the unfinished episodes (their collector was rebuilt and will not finish them)."""
        self._pending.clear()

    def state_dict(self) -> dict:
        """Counters, the rows so far and the pending partial episodes, as tensors and plain data."""
        return {"episodes": self.episodes, "env_steps": self.env_steps, "history": [dict(r) for r in self.history],
                "faults": self.faults.state_dict(), "wall_s": list(self.wall_s),
                "pending": {int(k): [tensordict_to_plain(p) for p in parts] for k, parts in self._pending.items()}}

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict` (``curve.csv`` must already be cut back to ``state``'s rows)."""
        self.episodes, self.env_steps = int(state["episodes"]), int(state["env_steps"])
        self.history = [dict(r) for r in state["history"]]
        self.wall_s = [float(t) for t in state.get("wall_s", [])]  # absent in checkpoints of older versions
        self.wall_s += [float("nan")] * (len(self.history) - len(self.wall_s))
        self._wall_offset = self.wall_s[-1] if self.wall_s else 0.0
        self._start = time.perf_counter()
        self.faults.load_state_dict(state["faults"])
        self._pending = {int(k): [tensordict_from_plain(p) for p in parts] for k, parts in state["pending"].items()}
        self._steps_at_start, self._episodes_at_start = self.env_steps, self.episodes
        self._bar.reset()
        self._advance_bar()

    def close(self) -> None:
        self._bar.close()
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

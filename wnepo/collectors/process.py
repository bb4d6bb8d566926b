"""``ProcessCollector``: one worker process per env, each running a :class:`~wnepo.collectors.FastCollector`.

``collector.backend=process``. Worker w steps its own env and evaluates its own copy of the policy; a batch
asks every worker for F/W steps at once and stacks the answers into ``[W, F/W]``, so the workers simulate in
parallel and the trainer's process only waits. The data equal those of one ``FastCollector`` over the same
W envs (same seeds, same trajectory ids; see :mod:`wnepo.collectors.fast`). Workers are started by a
``forkserver`` and keep one torch thread each; new weights reach them at :meth:`update_policy_weights_`.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import BaseCollector
from torchrl.envs.utils import ExplorationType


def worker_context():
    """The multiprocessing context of the worker processes: ``forkserver`` with the collectors preloaded, so
    that only the fork server imports torch, TorchRL and MuJoCo and each worker starts in a fraction of a
    second (a fork of a clean single-threaded process, unlike a fork of the trainer)."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["wnepo.collectors.fast", "wnepo.collectors.rollouts", "wnepo.algos.base"])
    return ctx


def _worker(conn, create_env_fn, policy, frames: int, index: int, total: int, exploration_type) -> None:
    torch.set_num_threads(1)
    from wnepo.collectors.fast import FastCollector

    collector = None
    try:
        collector = FastCollector([create_env_fn], policy, frames_per_batch=frames, slot_offset=index,
                                  total_slots=total, exploration_type=exploration_type)
        conn.send(("ok", None))
    except Exception:  # noqa: BLE001 - reported to the parent
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        cmd, arg = conn.recv()
        try:
            if cmd == "next":
                out = collector.rollout()
            elif cmd == "seed":
                out = collector.set_seed(*arg)
            elif cmd == "weights":
                out = collector.load_policy_weights(arg)
            elif cmd == "reset":
                out = collector.reset()
            elif cmd == "state_dict":
                out = collector.state_dict()
            elif cmd == "load_state_dict":
                out = collector.load_state_dict(arg)
            elif cmd == "close":
                collector.shutdown()
                conn.send(("ok", None))
                return
            else:
                raise ValueError(f"unknown command {cmd!r}")
            conn.send(("ok", out))
        except Exception:  # noqa: BLE001 - reported to the parent
            conn.send(("error", traceback.format_exc()))


class ProcessCollector(BaseCollector):
    """Collect with ``num_workers`` processes, one env each.

    Args:
        create_env_fn: a picklable env constructor (e.g. :class:`wnepo.algos.base.EnvFactory`).
        policy: the policy (pickled into every worker).
        num_workers: W.
        frames_per_batch: F, over all workers (a multiple of W).
        total_frames: stop after this many frames (-1: never).
        exploration_type: as :class:`~wnepo.collectors.FastCollector`.
    """

    def __init__(self, create_env_fn: Callable, policy: Any, *, num_workers: int, frames_per_batch: int,
                 total_frames: int = -1, exploration_type: ExplorationType = ExplorationType.RANDOM):
        super().__init__()
        if num_workers < 1 or frames_per_batch <= 0 or frames_per_batch % num_workers:
            raise ValueError(f"frames_per_batch={frames_per_batch} must be a positive multiple of "
                             f"num_workers={num_workers}")
        self.policy = policy
        self.frames_per_batch = self.requested_frames_per_batch = int(frames_per_batch)
        self.total_frames = float("inf") if total_frames is None or total_frames < 0 else int(total_frames)
        self.trajs_per_batch = None
        self.replay_write_mode = None
        self._iterator = None
        self._frames = 0
        ctx = worker_context()
        self._conns, self._procs = [], []
        frames = self.frames_per_batch // num_workers
        for w in range(num_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, create_env_fn, policy, frames, w, num_workers,
                                                     exploration_type), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        self._gather()

    def _gather(self) -> list:
        out = []
        errors = []
        for w, conn in enumerate(self._conns):
            status, value = conn.recv()
            if status == "error":
                errors.append(f"worker {w}:\n{value}")
            out.append(value)
        if errors:
            self.shutdown()
            raise RuntimeError("ProcessCollector worker failed: " + "\n".join(errors))
        return out

    def _all(self, cmd: str, args: list | None = None) -> list:
        for w, conn in enumerate(self._conns):
            conn.send((cmd, None if args is None else args[w]))
        return self._gather()

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """The seed chain of :class:`~wnepo.collectors.FastCollector`, worker after worker."""
        for conn in self._conns:
            conn.send(("seed", (seed, static_seed)))
            status, value = conn.recv()
            if status == "error":
                raise RuntimeError(f"ProcessCollector worker failed:\n{value}")
            seed = value
        return seed

    def reset(self) -> None:
        """Reset every worker's env (a new trajectory each), as :meth:`FastCollector.reset`."""
        self._all("reset")

    def iterator(self) -> Iterator[TensorDictBase]:
        while self._frames < self.total_frames:
            batch = self.rollout()
            self._frames += batch.numel()
            yield batch

    def rollout(self) -> TensorDict:
        """One batch ``[W, F/W]`` (``[F]`` with one worker)."""
        parts = self._all("next")
        return parts[0] if len(parts) == 1 else torch.stack(parts)

    def update_policy_weights_(self, policy_or_weights: Any = None, **kwargs) -> None:
        """Send the policy's current weights (or the given ``TensorDict`` of weights) to every worker."""
        if isinstance(policy_or_weights, TensorDictBase):
            weights = policy_or_weights
        else:
            weights = TensorDict.from_module(policy_or_weights or self.policy).data
        weights = weights.cpu().clone()
        self._all("weights", [weights] * len(self._conns))

    def state_dict(self) -> dict:
        """``{"frames": int, "workers": [FastCollector.state_dict(), ...]}``."""
        return {"frames": int(self._frames), "workers": self._all("state_dict")}

    def load_state_dict(self, state_dict: dict, strict: bool = True) -> None:
        workers = state_dict["workers"]
        if len(workers) != len(self._conns):
            raise ValueError(f"the state has {len(workers)} workers, this collector {len(self._conns)}")
        self._all("load_state_dict", list(workers))
        self._frames = int(state_dict["frames"])

    # the names wnepo.checkpoint.collector_state looks for
    runtime_state_dict = state_dict
    load_runtime_state_dict = load_state_dict

    def shutdown(self, timeout: float | None = None, close_env: bool = True, raise_on_error: bool = True) -> None:
        for conn, proc in zip(self._conns, self._procs, strict=True):
            if proc.is_alive():
                try:
                    conn.send(("close", None))
                    conn.recv()
                except (EOFError, BrokenPipeError, OSError):
                    pass
            proc.join(timeout=5 if timeout is None else timeout)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []


__all__ = ["ProcessCollector"]

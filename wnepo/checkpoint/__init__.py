"""Checkpoints that let a killed run continue as if it had never stopped (``resume=true``).

A run writes ``RUN_DIR/checkpoints/ckpt_NNNNNN.pt`` at every ``checkpoint.every``-th iteration boundary of its
method and when it receives SIGTERM or SIGINT (at the next boundary, then it exits with status 143 or 130),
atomically (write, then rename), keeping the last ``checkpoint.keep``. A checkpoint holds everything the run
needs to continue: the method's full state (networks, optimisers, controllers, dynamics and their priors, λ,
ν, η, the WNEPO phase, the buffers, the collector's in-flight episode and the envs' simulator states), the
global random generators, the episode recorder (counters, pending partial episodes) and the sizes of the
run's append-only files, which a resumed run truncates back to, so that no episode is lost or counted twice.

Checkpoints are plain tensors and Python data, loaded with ``torch.load(weights_only=True)``: loading one never
executes pickled code. A truncated or corrupted checkpoint is reported and the previous one is used.

Modules: :mod:`~wnepo.checkpoint.store` (files), :mod:`~wnepo.plain` (objects to plain data),
:mod:`~wnepo.checkpoint.rng` (random generators), :mod:`~wnepo.checkpoint.run_files` (append-only logs),
:mod:`~wnepo.checkpoint.signals` (SIGTERM/SIGINT), :mod:`~wnepo.checkpoint.checkpointer` (the run's
checkpointer).
"""

from wnepo.checkpoint.checkpointer import Checkpointer, RunInterrupted
from wnepo.checkpoint.store import CheckpointError, CheckpointStore

__all__ = ["CheckpointError", "CheckpointStore", "Checkpointer", "RunInterrupted"]

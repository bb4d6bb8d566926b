"""Replay buffers of WNEPO (paper §3.1, Figure 2), built from TorchRL storage/writer/sampler parts.

* :func:`weighted_replay_buffer`: keeps the best whole trajectories by score ``W`` (Eq. 6,
  :class:`TrajectoryScore`), evicting the lowest-scored trajectory when full.
* :func:`fifo_replay_buffer`: the traditional first-in-first-out transition buffer (the baseline).

Both return a ``torchrl.data.TensorDictReplayBuffer`` usable by any TorchRL algorithm; their steps carry
the ``("traj", ...)`` entries of :mod:`wnepo.buffers.keys`.
"""

from .factory import fifo_replay_buffer, weighted_replay_buffer
from .fifo import FifoSliceSampler, FifoTrajectoryWriter
from .keys import MASK_KEY, SOURCE_CONTROLLER, SOURCE_POLICY, TRAJ_ID_KEY, TRAJ_SCORE_KEY, TRAJ_SOURCE_KEY
from .layout import TrajectoryLayout
from .samplers import ScoreSampler, TrajectorySliceSampler, TransitionSampler
from .score import TrajectoryScore
from .storage import DEFAULT_MAX_TRAJECTORY_LENGTH, TrajectoryMemmapStorage, TrajectoryStorage
from .writer import NonFiniteTrajectoryWarning, TrajectoryScoreWriter

__all__ = [
    "DEFAULT_MAX_TRAJECTORY_LENGTH",
    "FifoSliceSampler",
    "FifoTrajectoryWriter",
    "MASK_KEY",
    "NonFiniteTrajectoryWarning",
    "SOURCE_CONTROLLER",
    "SOURCE_POLICY",
    "ScoreSampler",
    "TRAJ_ID_KEY",
    "TRAJ_SCORE_KEY",
    "TRAJ_SOURCE_KEY",
    "TrajectoryLayout",
    "TrajectoryScore",
    "TrajectoryScoreWriter",
    "TrajectorySliceSampler",
    "TrajectoryStorage",
    "TrajectoryMemmapStorage",
    "TransitionSampler",
    "fifo_replay_buffer",
    "weighted_replay_buffer",
]

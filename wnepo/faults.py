"""Numerical faults of the learners: a non-finite loss skips its update with a warning; too many in a row stop
the run.

:class:`FaultCounter` counts the faults of one kind (e.g. PPO's non-finite losses); the entry point
(:mod:`wnepo.train`) turns the :class:`RunFault` it raises into a checkpoint (``checkpoints/fault.pt``) and a
one-line message saying where the run stopped. Simulator faults are handled where they happen, in the env
(:mod:`wnepo.envs.faults`), and counted by the episode recorder.

Example:
    >>> counter = FaultCounter("non-finite PPO loss", limit=2)
    >>> counter.record(False, "update 3, mini-batch 1")
    False
    >>> counter.record(True, "update 3, mini-batch 2")
    True
    >>> counter.total, counter.consecutive
    (1, 0)
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)


class RunFault(RuntimeError):
    """The same fault too many times in a row: the run cannot go on."""


class FaultCounter:
    """Counts faults of one kind; ``limit`` in a row raise :class:`RunFault`.

    Args:
        what: the fault, as a noun phrase for messages ("non-finite PPO loss").
        limit: consecutive faults that stop the run (``faults.max_consecutive``), >= 1.
        warn: log each fault (False where the code that met it already did).
    """

    def __init__(self, what: str, limit: int = 10, warn: bool = True):
        if limit < 1:
            raise ValueError(f"faults.max_consecutive={limit} must be >= 1")
        self.what, self.limit, self.warn = what, int(limit), warn
        self.total = self.consecutive = 0

    def state_dict(self) -> list[int]:
        """``[total, consecutive]``: what a resumed run needs to go on counting."""
        return [self.total, self.consecutive]

    def load_state_dict(self, state) -> None:
        self.total, self.consecutive = (int(v) for v in state)

    def record(self, ok: bool, where: str) -> bool:
        """One outcome at ``where``; returns ``ok``. A fault is logged; the ``limit``-th in a row raises."""
        if ok:
            self.consecutive = 0
            return True
        self.total += 1
        self.consecutive += 1
        if self.consecutive >= self.limit:
            raise RunFault(f"{self.what}: {self.consecutive} in a row, the last at {where}")
        if self.warn:
            log.warning("%s at %s: the step is skipped (%d in a row, the run stops at %d)", self.what, where,
                        self.consecutive, self.limit)
        return False


__all__ = ["FaultCounter", "RunFault"]

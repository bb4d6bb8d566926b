"""The methods, selected by ``algo.name`` in the Hydra config.

Example:
    >>> from wnepo.algos import algo_names
    >>> "zero" in algo_names()
    True
"""

from __future__ import annotations

from wnepo.algos.base import Algorithm, EnvFactory, RunContext
from wnepo.algos.baselines import RandomAlgorithm, ZeroAlgorithm, ZeroPolicy
from wnepo.algos.gps import GPSAlgorithm, GPSPPOAlgorithm, WEGPSAlgorithm
from wnepo.algos.ilqg import ILQGAlgorithm
from wnepo.algos.ppo import PPOAlgorithm
from wnepo.algos.ppo_weighted import WEPPOAlgorithm
from wnepo.algos.wnepo import WNEPOAlgorithm

ALGORITHMS: dict[str, type[Algorithm]] = {cls.name: cls for cls in (
    ZeroAlgorithm,
    RandomAlgorithm,
    PPOAlgorithm,
    WEPPOAlgorithm,
    ILQGAlgorithm,
    GPSAlgorithm,
    WEGPSAlgorithm,
    GPSPPOAlgorithm,
    WNEPOAlgorithm,
)}


def algo_names() -> tuple[str, ...]:
    return tuple(ALGORITHMS)


def algorithm_class(name: str) -> type[Algorithm]:
    """The class registered under ``name``; a ValueError lists the valid names."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"algo.name={name!r} is unknown; valid: {', '.join(ALGORITHMS)}") from None


__all__ = ["ALGORITHMS", "Algorithm", "EnvFactory", "RunContext", "ZeroPolicy", "algo_names",
           "algorithm_class"]

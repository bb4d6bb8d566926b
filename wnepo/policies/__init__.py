"""Policy and value networks shared by the network methods (PPO, WE-PPO, GPS, WNEPO).

Example:
    >>> from wnepo.policies import GaussianActor, make_critic
    >>> actor, critic = GaussianActor(29, 6), make_critic(29)
"""

from wnepo.policies.distributions import ClampedNormal
from wnepo.policies.networks import (
    LOG_PROB_KEY,
    GaussianActor,
    GaussianPolicyNet,
    ValueNet,
    make_critic,
)
from wnepo.policies.normalization import ObservationNormalizer

__all__ = ["LOG_PROB_KEY", "ClampedNormal", "GaussianActor", "GaussianPolicyNet", "ObservationNormalizer",
           "ValueNet", "make_critic"]

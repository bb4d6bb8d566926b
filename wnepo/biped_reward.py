"""Eq. 26's weights, written once: the biped task's reward (:class:`wnepo.envs.biped.task.WalkTask`) and every
cost that optimises against it (iLQG's :class:`wnepo.control.biped_cost.BipedCost`, the MPC expert's
:class:`wnepo.control.mpc.BipedMPCCost`) read them from :data:`EQ26`.

    r_t = vx − 3 y² − 50 (z − z0)² + 25 Ts/Tf − 0.02 Σ u²

Example:
    >>> EQ26.height_weight_for(normalized=True) == 50.0 / 0.05**2
    True
    >>> EQ26.duration_reward / 400  # per control step of a 10 s episode at Ts = 25 ms
    0.0625
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BipedReward:
    """The weights of Eq. 26.

    Attributes:
        lateral_weight: of y², the torso's sideways offset (m).
        height_weight: of (z − z0)², the torso height's error (m).
        action_weight: of Σ u², the normalised torques just applied.
        duration_reward: 25: the survival bonus 25 Ts/Tf summed over a whole episode (25/T per step).
        height_normalisation: MathWorks' "Scale Height" gain, 0.05 m: the observation's height error is
            (z − z0)/0.05, and so is the reward's with the env's ``normalized_z_reward`` (a reading of Eq. 26).
    """

    lateral_weight: float = 3.0
    height_weight: float = 50.0
    action_weight: float = 0.02
    duration_reward: float = 25.0
    height_normalisation: float = 0.05

    def height_weight_for(self, normalized: bool) -> float:
        """The weight of the height error in metres: 50, or 50/0.05² when the error is normalised."""
        return self.height_weight / self.height_normalisation**2 if normalized else self.height_weight


#: Eq. 26 as the paper states it.
EQ26 = BipedReward()

__all__ = ["EQ26", "BipedReward"]

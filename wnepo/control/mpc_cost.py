"""Costs of the MPC expert (:mod:`wnepo.control.mpc`), in numpy, split as l_x(x_{t+1}) + l_u(u_t).

A cost the expert can plan with has ``state(X (..., dX)) -> (...)``, ``action(U (..., dU)) -> (...)``,
``state_derivatives(X (N, dX)) -> (l_x (N, dX), l_xx (N, dX, dX))``, ``action_derivatives(U (N, dU)) -> (l_u,
l_uu)`` and ``reward_state`` (the part that is the task's own measure, reported beside the planned cost), and
optionally ``action_change``: a weight w of w |u_t − u_{t−1}|² over the plan, which the expert adds itself
since it couples consecutive actions (:meth:`~wnepo.control.mpc.MPCExpert.plan_cost`).

* :class:`QuadraticTrackingCost`: ½ (x − goal)ᵀ Q (x − goal) + ½ uᵀ R u, for small systems and tests.
* :class:`BipedMPCCost`: −r of Eq. 26 plus :class:`~wnepo.control.biped_cost.BipedShaping`.
* :class:`~wnepo.control.walking_cost.WalkingCost` adds MJPC-style kinematic residuals to the latter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wnepo.biped_reward import EQ26

from .biped_cost import REFERENCE_HEIGHT_OFFSET, STATE_INDEX, BipedShaping

__all__ = ["BipedMPCCost", "QuadraticTrackingCost"]



class QuadraticTrackingCost:
    """l_x(x) = ½ (x − goal)ᵀ Q (x − goal), l_u(u) = ½ uᵀ R u (a generic cost for small systems).

    Args:
        Q: ``(dX, dX)`` PSD state weight.
        R: ``(dU, dU)`` PD action weight.
        goal: ``(dX,)`` target state.
    """

    def __init__(self, Q: np.ndarray, R: np.ndarray, goal: np.ndarray):
        self.Q, self.R = np.asarray(Q, dtype=np.float64), np.asarray(R, dtype=np.float64)
        self.goal = np.asarray(goal, dtype=np.float64)
        dX, dU = self.goal.shape[0], self.R.shape[0]
        if self.Q.shape != (dX, dX) or self.R.shape != (dU, dU):
            raise ValueError(f"Q must be (dX, dX) = ({dX}, {dX}) and R (dU, dU), got {self.Q.shape}, {self.R.shape}")

    def state(self, X: np.ndarray) -> np.ndarray:
        """``(...)`` l_x of ``X (..., dX)``."""
        e = X - self.goal
        return 0.5 * np.einsum("...i,ij,...j->...", e, self.Q, e)

    def action(self, U: np.ndarray) -> np.ndarray:
        """``(...)`` l_u of ``U (..., dU)``."""
        return 0.5 * np.einsum("...i,ij,...j->...", U, self.R, U)

    def state_derivatives(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``l_x (N, dX)``, ``l_xx (N, dX, dX)`` at ``X (N, dX)``."""
        return (X - self.goal) @ self.Q.T, np.broadcast_to(self.Q, (X.shape[0], *self.Q.shape))

    def action_derivatives(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``l_u (N, dU)``, ``l_uu (N, dU, dU)`` at ``U (N, dU)``."""
        return U @ self.R.T, np.broadcast_to(self.R, (U.shape[0], *self.R.shape))

    def reward_state(self, X: np.ndarray) -> np.ndarray:
        return self.state(X)


@dataclass(frozen=True)
class BipedMPCCost:
    """The biped's l = −r of Eq. 26 in numpy, split as l_x(x_{t+1}) + l_u(u_t), plus :class:`BipedShaping`.

    l_x(x) = −vx + 3 y² + w_z (z − z0)² − 25 Ts/Tf + shaping(x), l_u(u) = 0.02 |u|²: the terms of
    :class:`~wnepo.control.biped_cost.BipedCost` (whose point t carries l_x(x_t) + l_u(u_t)); the barriers are
    piecewise quadratic, so their Gauss–Newton derivatives are exact away from the kinks.

    Attributes:
        height_weight: w_z (50, or 50/0.05² with ``normalized_z_reward``).
        lateral_weight, action_weight: 3 and 0.02.
        duration_reward: 25 Ts/Tf (0.0625 at Tf = 10 s).
        shaping: the optional terms; reported separately from the plain reward.
        height_offset: z0 minus the crouch height, m: the height error is ``x[2] − height_offset``.
    """

    height_weight: float = EQ26.height_weight
    lateral_weight: float = EQ26.lateral_weight
    action_weight: float = EQ26.action_weight
    duration_reward: float = EQ26.duration_reward / 400  # 0.0625: a 10 s episode of 25 ms steps
    shaping: BipedShaping = field(default_factory=BipedShaping)
    height_offset: float = REFERENCE_HEIGHT_OFFSET

    dX = 24
    dU = 6

    def reward_state(self, X: np.ndarray) -> np.ndarray:
        """``(...)`` the plain −g(x) − 25 Ts/Tf of Eq. 26 (no shaping) of ``X (..., 24)``."""
        i = STATE_INDEX
        return (-X[..., i["vx"]] + self.lateral_weight * X[..., i["y"]] ** 2
                + self.height_weight * (X[..., i["dz"]] - self.height_offset) ** 2 - self.duration_reward)

    def shaping_state(self, X: np.ndarray) -> np.ndarray:
        """``(...)`` the shaping terms of ``X (..., 24)``."""
        s, i = self.shaping, STATE_INDEX
        rot, w = X[..., i["rotvec"]], X[..., i["angular_velocity"]]
        out = s.posture * (rot**2).sum(-1) + s.angular_velocity * (w**2).sum(-1)
        out = out + s.tilt_barrier * (np.maximum(np.abs(rot) - s.tilt_limit, 0.0) ** 2).sum(-1)
        out = out + s.height_barrier * np.maximum(s.height_limit - (X[..., i["dz"]] - self.height_offset), 0.0) ** 2
        return out + s.speed_cap_weight * np.maximum(X[..., i["vx"]] - s.speed_cap, 0.0) ** 2

    def state(self, X: np.ndarray) -> np.ndarray:
        return self.reward_state(X) + self.shaping_state(X)

    def action(self, U: np.ndarray) -> np.ndarray:
        return self.action_weight * (U**2).sum(-1)

    def state_derivatives(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``l_x (N, 24)``, ``l_xx (N, 24, 24)`` at ``X (N, 24)`` (exact; one-sided at the barriers' kinks)."""
        s, i = self.shaping, STATE_INDEX
        N = X.shape[0]
        lx = np.zeros((N, 24))
        lxx = np.zeros((N, 24, 24))
        y, dz, vx = i["y"], i["dz"], i["vx"]
        lx[:, vx] = -1.0
        lx[:, y] = 2 * self.lateral_weight * X[:, y]
        lxx[:, y, y] = 2 * self.lateral_weight
        lx[:, dz] = 2 * self.height_weight * (X[:, dz] - self.height_offset)
        lxx[:, dz, dz] = 2 * self.height_weight
        for j in range(24)[i["rotvec"]]:
            r = X[:, j]
            excess = np.maximum(np.abs(r) - s.tilt_limit, 0.0)
            lx[:, j] += 2 * s.posture * r + 2 * s.tilt_barrier * excess * np.sign(r)
            lxx[:, j, j] += 2 * s.posture + 2 * s.tilt_barrier * (excess > 0)
        for j in range(24)[i["angular_velocity"]]:
            lx[:, j] += 2 * s.angular_velocity * X[:, j]
            lxx[:, j, j] += 2 * s.angular_velocity
        below = np.maximum(s.height_limit - (X[:, dz] - self.height_offset), 0.0)
        lx[:, dz] += -2 * s.height_barrier * below
        lxx[:, dz, dz] += 2 * s.height_barrier * (below > 0)
        over = np.maximum(X[:, vx] - s.speed_cap, 0.0)
        lx[:, vx] += 2 * s.speed_cap_weight * over
        lxx[:, vx, vx] += 2 * s.speed_cap_weight * (over > 0)
        return lx, lxx

    def action_derivatives(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eye = 2 * self.action_weight * np.eye(U.shape[-1])
        return 2 * self.action_weight * U, np.broadcast_to(eye, (U.shape[0], *eye.shape))

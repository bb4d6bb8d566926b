"""The biped's cost l = −r of Eq. 26 on the simulator state, quadratised exactly, plus optional shaping.

The biped's ``state`` (24,) is the tangent state ``[Δq (12); q̇ (12)]``: ``Δq[0:3]`` the root slides
(x, y, z − 0.21: the torso body's origin, which is its centre of mass, relative to the nominal crouch
height 0.21 m, so the reward's height error z − z0 is ``Δq[2] − height_offset`` with MathWorks'
z0 = 0.210125 m, ``height_offset`` = 1.25e-4 m), ``Δq[3:6]`` the torso's rotation vector,
``Δq[6:12]`` the hinges; ``q̇[0]`` is vx of the torso centre of mass (the slides are world-aligned and
precede the ball joint), ``q̇[3:6]`` the torso's angular velocity.

Eq. 26's reward of step t, ``r_t = g(x_{t+1}) + 25 Ts/Tf − 0.02 |a_t|²`` with
``g(x) = vx − 3 y² − w_z (z − z0)²`` (w_z = 50, or 50/0.05² with ``normalized_z_reward``), is evaluated
*after* the step on the state it leads to, and penalises the (clipped) action just applied. So the cost
is defined on the T + 1 time points of an episode of T control steps, x_0 … x_T, with the controller's
extra last row acting on nothing::

    l_t(x_t, u_t) = [t >= 1] (−g(x_t) − 25 Ts/Tf) + 0.02 |u_t|²,      t = 0 … T,

for which Σ_t l_t = −Σ_t r_t exactly on an episode whose T actions are u_0 … u_{T−1} and whose never
executed u_T is 0 (the u_T term only keeps the last Q_uu positive definite in the unconstrained LQR).
Every term is a polynomial of degree <= 2 of (x, u), so :meth:`BipedCost.reward_cost` is the exact
quadratic. g(x_0) is left out: it is fixed by the initial condition. The per-sample costs
(:meth:`BipedCost.__call__`, :meth:`BipedCost.reward_part`) take an ``alive`` mask: points after a fall
(which the ``ilqg`` trainer fills with the fallen pose at rest) get no survival reward, since the env pays
none; the quadratic keeps it everywhere, a constant that does not change the LQR.

Shaping (:class:`BipedShaping`, all off by default, config values of ``algo=ilqg``) adds, at t >= 1,
``posture |rotvec|² + angular_velocity |ω|² + tilt_barrier Σ_i relu(|rotvec_i| − tilt_limit)²
+ height_barrier relu(height_limit − (z − z0))² + speed_cap_weight relu(vx − speed_cap)²``: the
posture and angular-velocity terms are exact quadratics, the three one-sided barriers are quadratised by
second-order expansion at the samples (averaged over them, :meth:`~wnepo.control.QuadraticCost.from_function`),
which is exact for every sample on the same side of the barrier's kink.

Example:
    >>> import torch
    >>> cost = BipedCost(horizon=400)
    >>> X, U = torch.zeros(1, 401, 24, dtype=torch.float64), torch.zeros(1, 401, 6, dtype=torch.float64)
    >>> X[:, 1:, 12] = 0.5                                  # vx = 0.5 m/s from t = 1 on, no action
    >>> X[:, :, 2] = cost.height_offset                     # the torso at z0
    >>> round(float(-cost(X, U).sum()), 6)                  # the env's return: 400 (0.5 + 0.0625)
    225.0
    >>> q = cost.quadratize(X, U)
    >>> bool(torch.allclose(q(X[0], U[0]), cost(X, U)[0]))
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wnepo.biped_reward import EQ26

from .cost import QuadraticCost

__all__ = ["BipedCost", "BipedShaping", "REFERENCE_HEIGHT_OFFSET", "STATE_INDEX"]

REFERENCE_HEIGHT_OFFSET = 0.210125 - 0.21
"""z0 of Eq. 26 above the crouch height that ``Δq[2]`` is measured from, m (the biped's defaults; builders pass
``torso_reference_height - nominal_torso_height`` of the env's parameters)."""

#: Indices of the biped's 24-dim tangent state used by the cost.
STATE_INDEX = {"y": 1, "dz": 2, "rotvec": slice(3, 6), "vx": 12, "angular_velocity": slice(15, 18)}


@dataclass(frozen=True)
class BipedShaping:
    """Optional shaping terms beyond −r (applied at t >= 1, on the state only); 0 switches a term off.

    Attributes:
        posture: weight of |rotvec|² (torso attitude), 1/rad².
        angular_velocity: weight of |ω|² of the torso.
        tilt_barrier: weight of Σ_i relu(|rotvec_i| − tilt_limit)² (the env falls at |angle| >= π/4).
        tilt_limit: rad.
        height_barrier: weight of relu(height_limit − (z − z0))² (the env falls at z <= 0.1 m, z − z0 <= −0.11).
        height_limit: m, relative to z0.
        speed_cap_weight: weight of relu(vx − speed_cap)² (the study's cure for ballistic dives).
        speed_cap: m/s.
    """

    posture: float = 0.0
    angular_velocity: float = 0.0
    tilt_barrier: float = 0.0
    tilt_limit: float = 0.4
    height_barrier: float = 0.0
    height_limit: float = -0.05
    speed_cap_weight: float = 0.0
    speed_cap: float = 0.4

    def __post_init__(self):
        for name in ("posture", "angular_velocity", "tilt_barrier", "height_barrier", "speed_cap_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"shaping weight {name} must be >= 0, got {getattr(self, name)!r}")
        if not self.tilt_limit >= 0:
            raise ValueError(f"tilt_limit must be >= 0 rad, got {self.tilt_limit!r}")

    @property
    def active(self) -> bool:
        return any(
            getattr(self, n) > 0
            for n in ("posture", "angular_velocity", "tilt_barrier", "height_barrier", "speed_cap_weight")
        )

    @property
    def has_barriers(self) -> bool:
        return self.tilt_barrier > 0 or self.height_barrier > 0 or self.speed_cap_weight > 0


@dataclass(frozen=True)
class BipedCost:
    """l = −r of Eq. 26 on T + 1 time points, plus :class:`BipedShaping`; see the module docstring.

    Attributes:
        horizon: T, control steps per episode (400 for Tf = 10 s).
        height_weight: w_z, 50 (or 50 / 0.05² for the env's ``normalized_z_reward``).
        lateral_weight: 3.
        action_weight: 0.02.
        duration_reward: Eq. 26's 25 Ts/Tf per step (0.0625 at Tf = 10 s).
        shaping: the optional shaping terms.
        height_offset: z0 minus the crouch height, m: the height error is ``Δq[2] − height_offset``.
    """

    horizon: int
    height_weight: float = EQ26.height_weight
    lateral_weight: float = EQ26.lateral_weight
    action_weight: float = EQ26.action_weight
    duration_reward: float | None = None
    shaping: BipedShaping = BipedShaping()
    height_offset: float = REFERENCE_HEIGHT_OFFSET

    dX = 24
    dU = 6

    def __post_init__(self):
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.duration_reward is None:
            object.__setattr__(self, "duration_reward", EQ26.duration_reward / self.horizon)

    @property
    def points(self) -> int:
        """T + 1 time points x_0 … x_T."""
        return self.horizon + 1

    def _check(self, X, U):
        X = torch.as_tensor(X, dtype=torch.float64)
        U = torch.as_tensor(U, dtype=torch.float64)
        if X.ndim == 2:
            X, U = X.unsqueeze(0), U.unsqueeze(0)
        if X.shape[1:] != (self.points, self.dX) or U.shape != (X.shape[0], self.points, self.dU):
            raise ValueError(
                f"X must be (N, T+1, 24) = (N, {self.points}, 24) and U (N, T+1, 6), got "
                f"{tuple(X.shape)} and {tuple(U.shape)}"
            )
        return X, U

    def reward_cost(self) -> QuadraticCost:
        """−r of Eq. 26 on the T + 1 points as the exact :class:`QuadraticCost` (no shaping)."""
        P, dZ = self.points, self.dX + self.dU
        C = torch.zeros(P, dZ, dZ, dtype=torch.float64)
        c = torch.zeros(P, dZ, dtype=torch.float64)
        c0 = torch.zeros(P, dtype=torch.float64)
        i = STATE_INDEX
        C[1:, i["y"], i["y"]] = 2 * self.lateral_weight
        C[1:, i["dz"], i["dz"]] = 2 * self.height_weight
        c[1:, i["dz"]] = -2 * self.height_weight * self.height_offset  # w (dz - o)^2 = w dz^2 - 2 w o dz + w o^2
        c[1:, i["vx"]] = -1.0
        c0[1:] = self.height_weight * self.height_offset**2 - self.duration_reward
        u = torch.arange(self.dX, dZ)
        C[:, u, u] = 2 * self.action_weight
        return QuadraticCost(C, c, c0)

    def _shaping_quadratic(self) -> QuadraticCost:
        P, dZ = self.points, self.dX + self.dU
        C = torch.zeros(P, dZ, dZ, dtype=torch.float64)
        s, i = self.shaping, STATE_INDEX
        for idx in range(24)[i["rotvec"]]:
            C[1:, idx, idx] += 2 * s.posture
        for idx in range(24)[i["angular_velocity"]]:
            C[1:, idx, idx] += 2 * s.angular_velocity
        return QuadraticCost(C, torch.zeros(P, dZ, dtype=torch.float64), torch.zeros(P, dtype=torch.float64))

    def _barrier(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Σ of the one-sided barriers at one state ``x (24,)``, step ``t`` (zero at t = 0)."""
        s, i = self.shaping, STATE_INDEX
        rot = x[i["rotvec"]]
        value = s.tilt_barrier * torch.relu(rot.abs() - s.tilt_limit).pow(2).sum()
        value = value + s.height_barrier * torch.relu(s.height_limit - (x[i["dz"]] - self.height_offset)).pow(2)
        value = value + s.speed_cap_weight * torch.relu(x[i["vx"]] - s.speed_cap).pow(2)
        return value * (t >= 1).to(x.dtype)

    def quadratize(self, X: torch.Tensor, U: torch.Tensor) -> QuadraticCost:
        """The cost as a :class:`QuadraticCost` of horizon T + 1, barriers expanded at the samples.

        Args:
            X: ``(N, T+1, 24)`` (or ``(T+1, 24)``) states, post-fall steps already filled in.
            U: ``(N, T+1, 6)`` actions.
        """
        cost = self.reward_cost()
        if self.shaping.active:
            cost = cost + self._shaping_quadratic()
        if self.shaping.has_barriers:
            X, U = self._check(X, U)
            cost = cost + QuadraticCost.from_function(lambda x, u, t: self._barrier(x, t), X, U)
        return cost

    def _no_bonus_after_fall(self, out: torch.Tensor, alive: torch.Tensor | None) -> torch.Tensor:
        if alive is None:
            return out
        alive = torch.as_tensor(alive, dtype=torch.bool)
        if alive.shape != out.shape:
            raise ValueError(f"alive must have shape (N, T+1) = {tuple(out.shape)}, got {tuple(alive.shape)}")
        return out + self.duration_reward * (~alive).to(out.dtype)

    def reward_part(self, X: torch.Tensor, U: torch.Tensor, alive: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, T+1)`` per-point −r (no shaping); summed over t, minus the return of an episode that did not fall.

        Args:
            X: ``(N, T+1, 24)`` states.
            U: ``(N, T+1, 6)`` actions.
            alive: optional ``(N, T+1)`` bool, False at the points after a fall, which lose the survival
                reward 25 Ts/Tf (the env pays none after a fall).
        """
        X, U = self._check(X, U)
        return self._no_bonus_after_fall(self.reward_cost()(X, U), alive)

    def __call__(self, X: torch.Tensor, U: torch.Tensor, alive: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, T+1)`` per-point cost with shaping (``alive`` as in :meth:`reward_part`)."""
        X, U = self._check(X, U)
        out = self._no_bonus_after_fall(self.reward_cost()(X, U), alive)
        if self.shaping.active:
            out = out + self._shaping_quadratic()(X, U)
        if self.shaping.has_barriers:
            t = torch.arange(self.points)
            barrier = torch.func.vmap(torch.func.vmap(self._barrier, in_dims=(0, 0)), in_dims=(0, None))
            out = out + barrier(X, t)
        return out

"""MJPC-style walking residuals for the MPC expert: balance over the feet, height, speed, posture.

The MPC expert's cost on the reward alone (−r of Eq. 26, :class:`~wnepo.control.mpc_cost.BipedMPCCost`) sees only
the torso; a short-horizon planner then dives forward, since Eq. 26 pays vx now and the fall comes after the
horizon. MuJoCo MPC's humanoid and biped ``walk`` tasks plan instead on residuals of the whole body's kinematics,
which keep the robot balanced within any horizon. :class:`WalkingCost` adds such residuals (each weight 0
switches its term off; Eq. 26 stays the reported measure, :meth:`WalkingCost.reward_state`) to a base cost::

    l_x(x) = base(x) + Σ_k w_k |r_k(x)|²

    r_height   = (c_z − f_z) − h*                      CoM height above the feet's midpoint
    r_balance  = (c_xy + t_c · ċ_xy) − f_xy            capture point over the feet's midpoint
    r_pelvis   = p_xy − f_xy                           the torso body over the feet
    r_speed    = ċ_x − v*                              forward speed of the CoM
    r_posture  = q_hinges − q*_hinges                  the leg joints near the reference crouch

with c the centre of mass of the whole robot (``subtree_com`` of the root body), ċ = J_c q̇ its velocity, f the
midpoint of the two feet geoms, p the root body's position, t_c = sqrt(h*/g) the capture time of a linear
inverted pendulum of height h* unless given, and h*, q* measured on a reference pose (the nominal crouch).

**Derivatives** (Gauss–Newton, :meth:`WalkingCost.state_derivatives`): l_x = 2 Σ_k w_k J_kᵀ r_k and
l_xx ≈ 2 Σ_k w_k J_kᵀ J_k, with J_k = ∂r_k/∂x in the tangent coordinates x = [Δq; q̇] of the expert. The position
Jacobians come from ``mj_jacSubtreeCom``, ``mj_jacGeom`` and ``mj_jacBody`` (which are ∂/∂q̇-space, i.e. local
angular displacements for a ball joint), times the right Jacobian of SO(3) at the ball's rotation vector, since
``mj_integratePos(qpos0, Δq)`` puts the ball at q0 ⊗ exp(Δθ) and exp(θ + δ) = exp(θ) exp(J_r(θ) δ) to first
order. The velocity residuals' dependence on the pose (∂(J_c q̇)/∂q) is left out, as Gauss–Newton's usual
approximation; the line search of the expert evaluates the true cost, so the approximation only shapes the step.

Example:
    >>> import mujoco, numpy as np
    >>> xml = '''<mujoco><worldbody><body name="root" pos="0 0 1">
    ...   <joint name="x" type="slide" axis="1 0 0"/><joint name="z" type="slide" axis="0 0 1"/>
    ...   <geom size="0.1" mass="1"/>
    ...   <body name="leg"><joint name="h" type="hinge" axis="0 1 0"/>
    ...     <geom name="foot" pos="0 0 -0.5" size="0.05" mass="0.1"/></body></body></worldbody></mujoco>'''
    >>> model = mujoco.MjModel.from_xml_string(xml)
    >>> only_pelvis = WalkingResiduals(height=0, balance=0, pelvis_feet=1.0, speed=0, action_change=0)
    >>> cost = WalkingCost(model, None, only_pelvis, feet=("foot", "foot"), root_body="root",
    ...                    reference_qpos=model.qpos0)
    >>> x = np.zeros(6); x[2] = np.arcsin(0.2)          # the hinge swings the foot 0.5 sin(θ) = 10 cm back
    >>> round(float(cost.state(x)), 6)                   # 1.0 * 0.1²
    0.01
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["WalkingCost", "WalkingResiduals", "right_jacobian_so3"]

_WEIGHTS = ("height", "balance", "pelvis_feet", "speed", "posture")


@dataclass(frozen=True)
class WalkingResiduals:
    """Weights and targets of :class:`WalkingCost`; the defaults are ``conf/expert/mpc.yaml``'s ``walking``
    group, and a weight of 0 switches its term off.

    Attributes:
        height: weight of (c_z − f_z − h*)², 1/m².
        height_target: h*, m; None: measured on the reference pose.
        balance: weight of |c_xy + t_c ċ_xy − f_xy|² (the capture point over the feet), 1/m².
        capture_time: t_c, s; None: sqrt(h*/g).
        pelvis_feet: weight of |p_xy − f_xy|² (the torso body over the feet), 1/m².
        speed: weight of (ċ_x − v*)², s²/m².
        speed_target: v*, m/s.
        posture: weight of |q_hinges − q*_hinges|², 1/rad² (q*: the reference pose's).
        action_change: weight of |u_t − u_{t−1}|² over the plan (the expert adds it; the first step's u_{−1} is
            the last executed action), in normalised action units.
    """

    height: float = 1000.0
    height_target: float | None = None
    balance: float = 500.0
    capture_time: float | None = None
    pelvis_feet: float = 1000.0
    speed: float = 25.0
    speed_target: float = 0.55
    posture: float = 0.0
    action_change: float = 0.5

    def __post_init__(self):
        for name in (*_WEIGHTS, "action_change"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"walking residual weight {name} must be a finite number >= 0, got {value!r}")
        if self.height_target is not None and not self.height_target > 0:
            raise ValueError(f"height_target must be None or > 0 m, got {self.height_target!r}")
        if self.capture_time is not None and not self.capture_time >= 0:
            raise ValueError(f"capture_time must be None or >= 0 s, got {self.capture_time!r}")

    @property
    def active(self) -> bool:
        """Whether any kinematic residual is on (``action_change`` is the expert's, not a state term)."""
        return any(getattr(self, n) > 0 for n in _WEIGHTS)


def right_jacobian_so3(theta: np.ndarray) -> np.ndarray:
    """``(3, 3)`` J_r(θ) with exp(θ + δ) ≈ exp(θ) exp(J_r(θ) δ) for a rotation vector ``theta (3,)``."""
    angle = float(np.linalg.norm(theta))
    S = np.array([[0.0, -theta[2], theta[1]], [theta[2], 0.0, -theta[0]], [-theta[1], theta[0], 0.0]])
    if angle < 1e-6:
        return np.eye(3) - 0.5 * S
    return (np.eye(3) - (1 - math.cos(angle)) / angle**2 * S
            + (angle - math.sin(angle)) / angle**3 * S @ S)


class WalkingCost:
    """A base cost plus the walking residuals of the module docstring, on a copy of a MuJoCo model.

    Args:
        model: the planner's ``MjModel`` (its kinematics; contact parameters do not matter).
        base: the cost the residuals add to (e.g. :class:`~wnepo.control.mpc_cost.BipedMPCCost`), or None for the
            residuals alone; its ``action`` terms are the cost's.
        residuals: :class:`WalkingResiduals`.
        feet: names of the two foot geoms whose midpoint is f.
        root_body: name of the body whose subtree is the robot (c) and whose position is p.
        reference_qpos: ``(nq,)`` the pose that h* and q* are measured on.
    """

    def __init__(self, model: mujoco.MjModel, base, residuals: WalkingResiduals, *, feet: tuple[str, str],
                 root_body: str, reference_qpos: np.ndarray):
        self.model = model = copy.copy(model)
        self.data = mujoco.MjData(model)
        self.base, self.residuals = base, residuals
        self.nq, self.nv = model.nq, model.nv
        self.dX = 2 * model.nv
        self.dU = model.nu if base is None else base.dU
        self.action_change = residuals.action_change
        self._feet = [self._id(mujoco.mjtObj.mjOBJ_GEOM, name) for name in feet]
        self._root = self._id(mujoco.mjtObj.mjOBJ_BODY, root_body)
        if any(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE for j in range(model.njnt)):
            raise ValueError("WalkingCost supports slide, hinge and ball joints, not free joints (their rotation "
                             "dofs would need the right Jacobian too); model the root as slides plus a ball")
        self._balls = [int(model.jnt_dofadr[j]) for j in range(model.njnt)
                       if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL]
        self._hinges = np.array([int(model.jnt_dofadr[j]) for j in range(model.njnt)
                                 if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE], dtype=int)
        reference_qpos = np.asarray(reference_qpos, dtype=np.float64)
        if reference_qpos.shape != (self.nq,):
            raise ValueError(f"reference_qpos must have shape (nq,) = ({self.nq},), got {reference_qpos.shape}")
        ref = np.zeros(self.nv)
        mujoco.mj_differentiatePos(model, ref, 1.0, model.qpos0, reference_qpos)
        self.posture_target = ref[self._hinges]
        self._posture_jacobian = np.zeros((self._hinges.size, self.dX))  # ∂(q_hinges)/∂x: a constant selection
        self._posture_jacobian[np.arange(self._hinges.size), self._hinges] = 1.0
        com, feet = self._points(np.concatenate([ref, np.zeros(self.nv)]))[:2]
        r = residuals
        self.height_target = float(com[2] - feet[2]) if r.height_target is None else float(r.height_target)
        gravity = float(np.linalg.norm(model.opt.gravity)) or 9.81
        self.capture_time = (math.sqrt(max(self.height_target, 0.0) / gravity) if r.capture_time is None
                             else float(r.capture_time))

    def _id(self, kind, name: str) -> int:
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise ValueError(f"the model has no {kind.name[6:].lower()} named {name!r}")
        return i

    # ------------------------------------------------------------------------------------------ kinematics

    def _points(self, x: np.ndarray, jacobians: bool = False):
        """c, f, p, ċ of tangent state ``x (dX,)``; with ``jacobians`` also ∂c/∂Δq, ∂f/∂Δq, ∂p/∂Δq (3, nv)."""
        m, d, nv = self.model, self.data, self.nv
        d.qpos[:] = m.qpos0
        mujoco.mj_integratePos(m, d.qpos, x[:nv], 1.0)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        com = d.subtree_com[self._root].copy()
        feet = 0.5 * (d.geom_xpos[self._feet[0]] + d.geom_xpos[self._feet[1]])
        pelvis = d.xpos[self._root].copy()
        Jc = np.zeros((3, nv))
        mujoco.mj_jacSubtreeCom(m, d, Jc, self._root)
        com_vel = Jc @ x[nv:]
        if not jacobians:
            return com, feet, pelvis, com_vel
        Jf, Jp, jac = np.zeros((3, nv)), np.zeros((3, nv)), np.zeros((3, nv))
        for g in self._feet:
            mujoco.mj_jacGeom(m, d, jac, None, g)
            Jf += 0.5 * jac
        mujoco.mj_jacBody(m, d, Jp, None, self._root)
        Jc_vel = Jc.copy()
        for a in self._balls:
            Jr = right_jacobian_so3(x[a : a + 3])
            for J in (Jc, Jf, Jp):
                J[:, a : a + 3] = J[:, a : a + 3] @ Jr
        return com, feet, pelvis, com_vel, Jc, Jf, Jp, Jc_vel

    def _terms(self, x: np.ndarray, jacobians: bool = False):
        """[(w, r (k,), J (k, dX) or None)] of the active residuals at ``x (dX,)``."""
        r = self.residuals
        com, feet, pelvis, vel, *jacs = self._points(x, jacobians)
        J_height = J_balance = J_pelvis = J_speed = J_posture = None
        if jacobians:
            Jc, Jf, Jp, Jv = jacs
            zero = np.zeros_like(Jc)
            J_height = np.hstack([Jc - Jf, zero])[2:3]
            J_balance = np.hstack([Jc - Jf, self.capture_time * Jv])[:2]
            J_pelvis = np.hstack([Jp - Jf, zero])[:2]
            J_speed = np.hstack([zero, Jv])[:1]
            J_posture = self._posture_jacobian
        terms = []
        if r.height > 0:
            terms.append((r.height, np.array([com[2] - feet[2] - self.height_target]), J_height))
        if r.balance > 0:
            terms.append((r.balance, com[:2] + self.capture_time * vel[:2] - feet[:2], J_balance))
        if r.pelvis_feet > 0:
            terms.append((r.pelvis_feet, pelvis[:2] - feet[:2], J_pelvis))
        if r.speed > 0:
            terms.append((r.speed, np.array([vel[0] - r.speed_target]), J_speed))
        if r.posture > 0:
            terms.append((r.posture, x[self._hinges] - self.posture_target, J_posture))
        return terms

    # ------------------------------------------------------------------------------------------ the cost

    def residual_state(self, X: np.ndarray) -> np.ndarray:
        """``(...)`` Σ_k w_k |r_k|² of ``X (..., dX)`` (the residuals alone)."""
        X = np.asarray(X, dtype=np.float64)
        flat = X.reshape(-1, X.shape[-1])
        out = np.zeros(flat.shape[0])
        if self.residuals.active:
            for i, x in enumerate(flat):
                out[i] = sum(w * float(res @ res) for w, res, _ in self._terms(x))
        return out.reshape(X.shape[:-1])

    def reward_state(self, X: np.ndarray) -> np.ndarray:
        """The base cost's own measure (Eq. 26's −g(x) − 25 Ts/Tf for the biped); zeros without a base."""
        return np.zeros(np.shape(X)[:-1]) if self.base is None else self.base.reward_state(X)

    def state(self, X: np.ndarray) -> np.ndarray:
        base = 0.0 if self.base is None else self.base.state(X)
        return base + self.residual_state(X)

    def action(self, U: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(U)[:-1]) if self.base is None else self.base.action(U)

    def state_derivatives(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``l_x (N, dX)``, ``l_xx (N, dX, dX)`` at ``X (N, dX)``: the base's plus the Gauss–Newton residuals'."""
        X = np.asarray(X, dtype=np.float64)
        if self.base is None:
            lx, lxx = np.zeros(X.shape), np.zeros((X.shape[0], self.dX, self.dX))
        else:
            lx, lxx = (np.array(a, dtype=np.float64) for a in self.base.state_derivatives(X))
        if self.residuals.active:
            for i, x in enumerate(X):
                for w, res, J in self._terms(x, jacobians=True):
                    lx[i] += 2 * w * J.T @ res
                    lxx[i] += 2 * w * J.T @ J
        return lx, lxx

    def action_derivatives(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.base is None:
            return np.zeros(np.shape(U)), np.zeros((np.shape(U)[0], self.dU, self.dU))
        return self.base.action_derivatives(U)

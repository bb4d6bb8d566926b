"""Receding-horizon iLQG on known MuJoCo dynamics: the MPC expert (``expert=mpc``, issue #5).

At every replan (every ``replan_every`` control steps) the expert solves an H-step trajectory optimisation
from the current simulator state by ``iterations`` iLQR iterations, warm-started from the shifted previous
plan, and executes the plan's feedback law until the next replan. One iLQR iteration (Tassa, Erez & Todorov
2012, the "improved value update" with its regularisation μ on V_xx; box-constrained actions by a projected-
Newton active set, Tassa et al. 2014) is:

1. **Linearisation** x_{t+1} ≈ A_t x_t + B_t u_t + … of whole control steps by one-sided finite differences,
   all H time points (every ``derivative_skip``-th one, linearly interpolated in between, MJPC's derivative
   skipping) in *one* batched ``mujoco.rollout`` call, each perturbed copy starting from the nominal state
   with the nominal ``qacc_warmstart``;
2. **Backward pass** on the exact derivatives of the (numpy) cost, which is the quadratic l = −r of Eq. 26
   (:class:`BipedMPCCost`, the same terms as :class:`~wnepo.control.biped_cost.BipedCost`) plus optional
   shaping: Q_uu = l_uu + Bᵀ V'_xx B, K_t = −Q̃_uu⁻¹ Q̃_ux, k_t the box-QP step (Eq. 17–22 with the
   regularised Q̃ = … + Bᵀ μI B);
3. **Parallel line search**: all step sizes α of ``line_search`` are rolled out closed loop,
   u_t = clip(ū_t + α k_t + K_t (x_t − x̄_t)), at once (one ``MjData`` per thread, MuJoCo releases the GIL), and
   the cheapest candidate is accepted only if it lowers the cost (μ ← μ/3); otherwise the plan is kept and
   μ ← 10 μ.

**Coordinates.** States are the env's ``"state"``: the tangent state x = [Δq; q̇] of
:func:`wnepo.envs.factory.tangent_state` (``mj_differentiatePos(qpos0 → qpos)``, so the biped's ball joint is
a rotation vector), and every finite difference perturbs those coordinates, so the recorded law acts on the
env's state directly: the executed step t of a replan made at τ has

    u_t ~ N(K_t x_t + k_t, C_t),    k_t = ū_{t−τ} − K_t x̄_{t−τ},    C_t = Q̃_uu⁻¹ (Eq. 21),

which :meth:`MPCExpert.controller` turns into a :class:`~wnepo.control.LinearGaussianController` of the
executed walk: μ^p(x_t) and C_t, what the imitation objective of Eq. 25 needs. The executed action is the
mean K_t x_t + k_t clipped to the bounds (``action_noise`` > 0 adds N(0, action_noise² C_t)).

**Model.** The planner steps a *copy* of the env's MuJoCo model (``planner_model=nominal``: the env's
nominal contact parameters, since an episode's drawn contact is not observable; ``episode``: the episode's own
model, copied at each reset when the policy is given the env's physics), holding the action for
``n_substeps`` physics steps per control step (the env's 40 unless ``planner_substeps`` asks for fewer, with
the timestep scaled so a control step stays 25 ms; a coarser, cheaper model, documented where used).

**Cost of a plan** from x_0 over H steps: J = Σ_{t<H} [l_u(u_t) + l_x(x_{t+1})] (the env's reward of step t is
evaluated on the state the step leads to), no terminal term beyond l_x(x_H).

Example:
    >>> import mujoco, numpy as np
    >>> xml = '''<mujoco><option timestep="0.01" gravity="0 0 0"/><worldbody><body>
    ...   <joint name="s" type="slide" axis="1 0 0"/><geom size="0.1" mass="1"/></body></worldbody>
    ...   <actuator><motor joint="s"/></actuator></mujoco>'''
    >>> model = mujoco.MjModel.from_xml_string(xml)
    >>> cost = QuadraticTrackingCost(Q=np.diag([10.0, 1.0]), R=np.eye(1) * 0.01, goal=np.array([0.5, 0.0]))
    >>> expert = MPCExpert(model, cost, MPCSettings(horizon=20, iterations=2, replan_every=2, threads=1),
    ...                    n_substeps=5, action_low=-1.0, action_high=1.0)
    >>> x = np.zeros(2)
    >>> for t in range(40):
    ...     step = expert.act_state(x, t)
    ...     x = expert.simulate(x, step.action)
    >>> bool(abs(x[0] - 0.5) < 0.05)
    True
"""

from __future__ import annotations

import copy
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .controller import LinearGaussianController
from .mpc_cost import BipedMPCCost, QuadraticTrackingCost

__all__ = [
    "BipedMPCCost",
    "MPCExpert",
    "MPCPolicy",
    "MPCSettings",
    "MPCStep",
    "QuadraticTrackingCost",
    "box_qp",
]

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


# ---------------------------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class MPCSettings:
    """The numbers of the receding-horizon iLQG expert (``conf/expert/mpc.yaml`` documents the defaults, which
    are these).

    Attributes:
        horizon: H, control steps planned at each replan (14 = 0.35 s on the biped).
        iterations: iLQR iterations per replan.
        replan_every: control steps executed between replans (1 <= replan_every <= H).
        derivative_skip: linearise every this many time points and interpolate between (1: all).
        fd_eps: finite-difference step in the tangent coordinates and the action.
        line_search: step sizes α tried in parallel at each iteration (all in (0, 1]).
        mu_init, mu_min, mu_max: the regularisation μ on V_xx (Tassa 2012) and its bounds.
        mu_increase, mu_decrease: μ ← μ·increase after a failed iteration, μ ← μ/decrease after a success.
        mu_reset: restart μ at ``mu_init`` at every replan (else it carries over from the last replan).
        threads: threads of the batched rollouts (finite differences and line search).
        planner_substeps: physics steps per control step in the planner's model; None: the env's.
        planner_model: ``"nominal"`` (the env's nominal contact) or ``"episode"`` (the episode's own model).
        action_noise: scale of the executed noise N(0, action_noise² C_t); 0 executes the mean.
    """

    horizon: int = 14
    iterations: int = 2
    replan_every: int = 1
    derivative_skip: int = 2
    fd_eps: float = 1e-3
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)
    mu_init: float = 1e-3
    mu_min: float = 1e-6
    mu_max: float = 1e8
    mu_increase: float = 10.0
    mu_decrease: float = 3.0
    mu_reset: bool = True
    threads: int = 2
    planner_substeps: int | None = None
    planner_model: str = "nominal"
    action_noise: float = 0.0

    def __post_init__(self):
        def need(ok, message):
            if not ok:
                raise ValueError(message)

        for name in ("horizon", "iterations", "replan_every", "derivative_skip", "threads"):
            v = getattr(self, name)
            need(isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1,
                 f"{name} must be an integer >= 1, got {v!r}")
        need(self.replan_every <= self.horizon,
             f"replan_every={self.replan_every} must be <= horizon={self.horizon} (the plan must cover the steps "
             f"executed before the next replan)")
        ps = self.planner_substeps
        need(ps is None or (isinstance(ps, int) and not isinstance(ps, bool) and ps >= 1),
             f"planner_substeps must be None or an integer >= 1, got {ps!r}")
        need(self.fd_eps > 0, f"fd_eps must be > 0, got {self.fd_eps!r}")
        ls = tuple(float(a) for a in self.line_search)
        need(len(ls) >= 1 and all(0 < a <= 1 for a in ls),
             f"line_search must be a non-empty list of step sizes in (0, 1], got {self.line_search!r}")
        object.__setattr__(self, "line_search", ls)
        need(0 < self.mu_min <= self.mu_init <= self.mu_max,
             f"need 0 < mu_min <= mu_init <= mu_max, got {self.mu_min!r}, {self.mu_init!r}, {self.mu_max!r}")
        need(self.mu_increase > 1 and self.mu_decrease >= 1,
             f"need mu_increase > 1 and mu_decrease >= 1, got {self.mu_increase!r}, {self.mu_decrease!r}")
        need(self.planner_model in ("nominal", "episode"),
             f"planner_model must be 'nominal' or 'episode', got {self.planner_model!r}")
        need(self.action_noise >= 0, f"action_noise must be >= 0, got {self.action_noise!r}")


# ---------------------------------------------------------------------------------------------- box QP


def box_qp(H: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray | None = None,
           iterations: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """min ½ xᵀ H x + gᵀ x subject to lower <= x <= upper, by projected Newton with an Armijo search.

    Args:
        H: ``(n, n)`` positive definite.
        g: ``(n,)``.
        lower, upper: ``(n,)`` bounds (lower <= upper).
        x0: optional ``(n,)`` start (clipped into the box).
        iterations: at most this many Newton steps.

    Returns:
        ``x (n,)``, ``free (n,)`` bool (the dimensions not held at a bound), and the Cholesky factor of
        ``H[free][:, free]`` (None when no dimension is free).

    Raises:
        np.linalg.LinAlgError: when ``H[free][:, free]`` is not positive definite.
    """
    n = g.shape[0]
    x = np.clip(np.zeros(n) if x0 is None else x0, lower, upper)

    def value(z):
        return 0.5 * z @ H @ z + g @ z

    free = np.ones(n, dtype=bool)
    L = None
    for _ in range(iterations):
        grad = g + H @ x
        clamped = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~clamped
        if not free.any():
            L = None
            break
        L = np.linalg.cholesky(H[np.ix_(free, free)])
        step = np.zeros(n)
        step[free] = -_chol_solve(L, grad[free])
        if np.abs(step).max() < 1e-12:
            break
        f0, beta = value(x), 1.0
        while beta > 1e-8:
            cand = np.clip(x + beta * step, lower, upper)
            if value(cand) <= f0 + 0.1 * grad @ (cand - x):
                break
            beta *= 0.5
        if np.abs(cand - x).max() < 1e-12:
            break
        x = cand
    grad = g + H @ x
    free = ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))
    L = np.linalg.cholesky(H[np.ix_(free, free)]) if free.any() else None
    return x, free, L


def _chol_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.solve(L.T, np.linalg.solve(L, b))


# ---------------------------------------------------------------------------------------------- simulator


class _Simulator:
    """Whole control steps of a copied MuJoCo model in tangent coordinates, batched over threads."""

    def __init__(self, model: mujoco.MjModel, n_substeps: int, low: np.ndarray, high: np.ndarray, threads: int):
        self.model = copy.copy(model)
        self.n_substeps = int(n_substeps)
        self.nq, self.nv, self.nu = self.model.nq, self.model.nv, self.model.nu
        self.low, self.high = low, high
        self.threads = int(threads)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.threads)]
        self.scratch = mujoco.MjData(self.model)
        self.nstate = mujoco.mj_stateSize(self.model, _FULL)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.substeps_run = 0

    def set_model(self, model: mujoco.MjModel, timestep: float) -> None:
        self.model = copy.copy(model)
        self.model.opt.timestep = timestep
        self.datas = [mujoco.MjData(self.model) for _ in range(self.threads)]
        self.scratch = mujoco.MjData(self.model)

    def qpos_of(self, x: np.ndarray) -> np.ndarray:
        qpos = self.model.qpos0.copy()
        mujoco.mj_integratePos(self.model, qpos, x[: self.nv], 1.0)
        return qpos

    def tangent_of(self, qpos: np.ndarray, qvel: np.ndarray, out: np.ndarray) -> None:
        mujoco.mj_differentiatePos(self.model, out[: self.nv], 1.0, self.model.qpos0, qpos)
        out[self.nv :] = qvel

    def rollout(self, x0: np.ndarray, qpos0: np.ndarray, warm0: np.ndarray, K: np.ndarray, b: np.ndarray,
                d: np.ndarray, alphas: np.ndarray):
        """Closed-loop rollouts u_t = clip(K_t x_t + b_t + α d_t), one per α, in parallel.

        Args:
            x0: ``(dX,)`` start tangent state; qpos0: its ``(nq,)`` qpos; warm0: ``(nv,)`` warm start.
            K: ``(H, dU, dX)``; b, d: ``(H, dU)``; alphas: ``(n,)``.

        Returns:
            ``X (n, H+1, dX)``, ``U (n, H, dU)`` (clipped), ``W (n, H+1, nv)`` warm starts.
        """
        H, n, nv = K.shape[0], alphas.shape[0], self.nv
        X = np.empty((n, H + 1, 2 * nv))
        U = np.empty((n, H, self.nu))
        W = np.empty((n, H + 1, nv))
        m, nsub = self.model, self.n_substeps

        def work(worker):
            data = self.datas[worker]
            for c in range(worker, n, self.threads):
                data.qpos[:] = qpos0
                data.qvel[:] = x0[nv:]
                data.act[:] = 0.0
                data.qacc_warmstart[:] = warm0
                data.time = 0.0
                X[c, 0], W[c, 0] = x0, warm0
                for t in range(H):
                    u = np.clip(K[t] @ X[c, t] + b[t] + alphas[c] * d[t], self.low, self.high)
                    U[c, t] = u
                    data.ctrl[:] = u
                    mujoco.mj_step(m, data, nsub)
                    self.tangent_of(data.qpos, data.qvel, X[c, t + 1])
                    W[c, t + 1] = data.qacc_warmstart

        if self._pool is None or n == 1:
            for w in range(min(self.threads, n)):
                work(w)
        else:
            list(self._pool.map(work, range(min(self.threads, n))))
        self.substeps_run += n * H * nsub
        return X, U, W

    def linearize(self, X: np.ndarray, U: np.ndarray, W: np.ndarray, eps: float):
        """``A (m, dX, dX)``, ``B (m, dX, dU)`` at ``X (m, dX)``, ``U (m, dU)`` with warm starts ``W (m, nv)``.

        One-sided differences of whole control steps; an action at its upper bound is perturbed downwards,
        so saturated actions keep their (inward) authority.
        """
        m_pts, nv, nu, nq = X.shape[0], self.nv, self.nu, self.nq
        dX = 2 * nv
        dZ = dX + nu
        rows = m_pts * (dZ + 1)
        init = np.zeros((rows, self.nstate))
        ctrl = np.empty((rows, nu))
        warm = np.repeat(W, dZ + 1, axis=0)
        sign = np.where(U + eps > self.high, -1.0, 1.0)  # (m, nu)
        sc, model = self.scratch, self.model
        qs = slice(1, 1 + nq)
        vs = slice(1 + nq, 1 + nq + nv)
        for p in range(m_pts):
            base = p * (dZ + 1)
            qpos = self.qpos_of(X[p])
            sc.qpos[:] = qpos
            sc.qvel[:] = X[p, nv:]
            sc.act[:] = 0.0
            sc.time = 0.0
            mujoco.mj_getState(model, sc, init[base], _FULL)
            init[base + 1 : base + dZ + 1] = init[base]
            ctrl[base : base + dZ + 1] = U[p]
            for i in range(nv):
                xp = X[p, :nv].copy()
                xp[i] += eps
                q = model.qpos0.copy()
                mujoco.mj_integratePos(model, q, xp, 1.0)
                init[base + 1 + i, qs] = q
            for i in range(nv):
                init[base + 1 + nv + i, 1 + nq + i] += eps
            for i in range(nu):
                ctrl[base + 1 + dX + i, i] += sign[p, i] * eps
        ctrl = np.clip(ctrl, self.low, self.high)
        control = np.repeat(ctrl[:, None, :], self.n_substeps, axis=1)
        states, _ = mujoco.rollout.rollout(model, self.datas, init, control, initial_warmstart=warm)
        self.substeps_run += rows * self.n_substeps
        last = states[:, -1]
        nxt = np.empty((rows, dX))
        for r in range(rows):
            self.tangent_of(last[r, qs], last[r, vs], nxt[r])
        nxt = nxt.reshape(m_pts, dZ + 1, dX)
        J = (nxt[:, 1:] - nxt[:, :1]) / eps  # (m, dZ, dX)
        J[:, dX:] *= sign[:, :, None]
        J = J.transpose(0, 2, 1)
        return J[:, :, :dX], J[:, :, dX:]


# ---------------------------------------------------------------------------------------------- the expert


@dataclass
class MPCStep:
    """One executed control step of the expert.

    Attributes:
        action: ``(dU,)`` the executed action, clip(mean (+ noise)).
        mean: ``(dU,)`` K x + k, the law's mean at the state it saw.
        K: ``(dU, dX)``, k: ``(dU,)``, cov: ``(dU, dU)`` the law of this step in state coordinates.
        replanned: whether a replan happened at this step.
        compute_s: wall time of this call.
    """

    action: np.ndarray
    mean: np.ndarray
    K: np.ndarray
    k: np.ndarray
    cov: np.ndarray
    replanned: bool
    compute_s: float


@dataclass
class MPCStats:
    """Counters of one episode (reset by :meth:`MPCExpert.reset`)."""

    replans: int = 0
    iterations: int = 0
    accepted: int = 0
    backward_failures: int = 0
    compute_s: float = 0.0
    substeps: int = 0
    cost_increases_rejected: int = 0


class MPCExpert:
    """Receding-horizon iLQG on a copy of a MuJoCo model (see the module docstring).

    Args:
        model: the ``MjModel`` to plan on (copied).
        cost: a cost with ``state``, ``action``, ``state_derivatives``, ``action_derivatives``
            (:class:`BipedMPCCost`, :class:`QuadraticTrackingCost`).
        settings: :class:`MPCSettings`.
        n_substeps: physics steps per control step of the env (``planner_substeps`` may lower it).
        action_low, action_high: scalar or ``(dU,)`` bounds.
        initial_gain, initial_offset: the affine law u = K₀ x + k₀ (``(dU, dX)``, ``(dU,)``) that seeds the
            first plan and every plan's new tail rows (e.g. the PD stance controller); default u = 0.
        initial_law: optional ``x₀ (dX,) -> (K₀, k₀)``, called at every episode start with its first state
            (e.g. a PD law holding that episode's initial pose); overrides the two above from then on.
        seed: seeds the executed noise (``action_noise`` > 0).
    """

    def __init__(self, model: mujoco.MjModel, cost, settings: MPCSettings | None = None, *, n_substeps: int,
                 action_low: float | np.ndarray = -1.0, action_high: float | np.ndarray = 1.0,
                 initial_gain: np.ndarray | None = None, initial_offset: np.ndarray | None = None,
                 initial_law=None, seed: int = 0):
        self.settings = s = settings if settings is not None else MPCSettings()
        if not isinstance(n_substeps, int) or n_substeps < 1:
            raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps!r}")
        self.control_timestep = float(model.opt.timestep) * n_substeps
        sub = s.planner_substeps or n_substeps
        self.nv, self.nu = model.nv, model.nu
        self.dX, self.dU = 2 * model.nv, model.nu
        low = np.broadcast_to(np.asarray(action_low, dtype=np.float64), (self.dU,)).copy()
        high = np.broadcast_to(np.asarray(action_high, dtype=np.float64), (self.dU,)).copy()
        if np.any(low > high):
            raise ValueError(f"action_low must be <= action_high, got {low} and {high}")
        self.sim = _Simulator(model, sub, low, high, s.threads)
        self.sim.model.opt.timestep = self.control_timestep / sub
        self.cost = cost
        self.initial_law = initial_law
        self._set_initial_law(np.zeros((self.dU, self.dX)) if initial_gain is None else initial_gain,
                              np.zeros(self.dU) if initial_offset is None else initial_offset)
        _, luu = cost.action_derivatives(np.zeros((1, self.dU)))
        self._tail_cov = np.linalg.inv(luu[0])
        self.rng = np.random.default_rng(seed)
        self.reset()

    # ------------------------------------------------------------------------------------------ state

    def _set_initial_law(self, K0, k0) -> None:
        K0, k0 = np.asarray(K0, dtype=np.float64), np.asarray(k0, dtype=np.float64)
        if K0.shape != (self.dU, self.dX) or k0.shape != (self.dU,):
            raise ValueError(f"initial_gain must be (dU, dX) = ({self.dU}, {self.dX}) and initial_offset (dU,), "
                             f"got {K0.shape} and {k0.shape}")
        self.K0, self.k0 = K0, k0

    def reset(self) -> None:
        """Forgets the plan (call at every episode start)."""
        self.plan = None  # dict: X (H+1,dX), U (H,dU), W (H+1,nv), K (H,dU,dX), b (H,dU), C (H,dU,dU)
        self.offset = 0  # steps executed since the plan was made
        self.mu = self.settings.mu_init
        self.stats = MPCStats()
        self.history: list[MPCStep] = []

    def set_model(self, model: mujoco.MjModel) -> None:
        """Plan on another model from now on (e.g. the episode's, with ``planner_model=episode``)."""
        self.sim.set_model(model, self.control_timestep / self.sim.n_substeps)

    @property
    def action_change(self) -> float:
        """w of the cost's optional w Σ_t |u_t − u_{t−1}|² (0 without one)."""
        return float(getattr(self.cost, "action_change", 0.0))

    def _previous_action(self) -> np.ndarray | None:
        """u_{−1} of a plan: the last executed action (None at an episode's start: no change term for u_0)."""
        return self.history[-1].action if self.history else None

    def plan_cost(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``(n,)`` J = Σ_t l_u(u_t) + l_x(x_{t+1}) (+ w |u_t − u_{t−1}|²) of ``X (n, H+1, dX)``, ``U (n, H, dU)``."""
        J = self.cost.action(U).sum(-1) + self.cost.state(X[:, 1:]).sum(-1)
        w = self.action_change
        if w > 0:
            J = J + w * (np.diff(U, axis=-2) ** 2).sum((-1, -2))
            prev = self._previous_action()
            if prev is not None:
                J = J + w * ((U[..., 0, :] - prev) ** 2).sum(-1)
        return J

    def _action_change_derivatives(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(H, dU)`` gradient and ``(H,)`` diagonal Hessian of w Σ_t |u_t − u_{t−1}|² in each u_t.

        The backward pass is a chain of per-step problems, so the term's coupling of neighbours (a tridiagonal
        Hessian) is kept only in its diagonal, each u_t with its neighbours at the nominal; the line search
        evaluates the whole term (:meth:`plan_cost`).
        """
        w, H = self.action_change, U.shape[0]
        g, h = np.zeros_like(U), np.zeros(H)
        D = np.diff(U, axis=0)
        g[1:] += 2 * w * D
        g[:-1] -= 2 * w * D
        h[1:] += 2 * w
        h[:-1] += 2 * w
        prev = self._previous_action()
        if prev is not None:
            g[0] += 2 * w * (U[0] - prev)
            h[0] += 2 * w
        return g, h

    # ------------------------------------------------------------------------------------------ iLQR

    def _backward(self, A, B, X, U, mu):
        """The box-constrained backward pass; returns (K, kff, C, dV) or None if Q̃_uu is not PD."""
        H, dX, dU = U.shape[0], self.dX, self.dU
        lx, lxx = self.cost.state_derivatives(X[1:])  # state cost of x_{t+1} belongs to step t
        lu, luu = self.cost.action_derivatives(U)
        if self.action_change > 0:
            g, h = self._action_change_derivatives(U)
            lu, luu = lu + g, luu + h[:, None, None] * np.eye(dU)
        Vx, Vxx = np.zeros(dX), np.zeros((dX, dX))
        K = np.zeros((H, dU, dX))
        kff = np.zeros((H, dU))
        C = np.zeros((H, dU, dU))
        dV = np.zeros(2)
        eye = np.eye(dX)
        for t in range(H - 1, -1, -1):
            # value of x_{t+1} includes its own state cost
            Vx_n = lx[t] + Vx
            Vxx_n = lxx[t] + Vxx
            At, Bt = A[t], B[t]
            Qx = At.T @ Vx_n
            Qu = lu[t] + Bt.T @ Vx_n
            BV = Bt.T @ Vxx_n
            Qxx = At.T @ Vxx_n @ At
            Quu = luu[t] + BV @ Bt
            Qux = BV @ At
            BVr = Bt.T @ (Vxx_n + mu * eye)
            Quu_r = luu[t] + BVr @ Bt
            Qux_r = BVr @ At
            Quu_r = 0.5 * (Quu_r + Quu_r.T)
            try:
                k, free, L = box_qp(Quu_r, Qu, self.sim.low - U[t], self.sim.high - U[t], x0=kff[t])
                C[t] = np.linalg.inv(Quu_r)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(k)):
                return None
            Kt = np.zeros((dU, dX))
            if L is not None:
                Kt[free] = -_chol_solve(L, Qux_r[free])
            K[t], kff[t] = Kt, k
            dV += (k @ Qu, 0.5 * k @ Quu @ k)
            Vx = Qx + Kt.T @ Quu @ k + Kt.T @ Qu + Qux.T @ k
            Vxx = Qxx + Kt.T @ Quu @ Kt + Kt.T @ Qux + Qux.T @ Kt
            Vxx = 0.5 * (Vxx + Vxx.T)
        return K, kff, C, dV

    def _linearize(self, X, U, W):
        s, H = self.settings, U.shape[0]
        idx = np.unique(np.r_[np.arange(0, H, s.derivative_skip), H - 1])
        A_s, B_s = self.sim.linearize(X[idx], U[idx], W[idx], s.fd_eps)
        if idx.shape[0] == H:
            return A_s, B_s
        A = np.empty((H, self.dX, self.dX))
        B = np.empty((H, self.dX, self.dU))
        for j in range(idx.shape[0] - 1):
            t0, t1 = idx[j], idx[j + 1]
            for t in range(t0, t1):
                w = (t - t0) / (t1 - t0)
                A[t] = (1 - w) * A_s[j] + w * A_s[j + 1]
                B[t] = (1 - w) * B_s[j] + w * B_s[j + 1]
        A[H - 1], B[H - 1] = A_s[-1], B_s[-1]
        return A, B

    def iterate(self, x0: np.ndarray, qpos0: np.ndarray) -> bool:
        """One iLQR iteration on the current plan from ``x0``; True when a step was accepted.

        The line search rolls out every α at once and accepts the cheapest only if its cost is strictly
        lower than the current plan's (never a cost increase).
        """
        s, p = self.settings, self.plan
        self.stats.iterations += 1
        A, B = self._linearize(p["X"][:-1], p["U"], p["W"][:-1])
        result = None
        while result is None and self.mu <= s.mu_max:
            result = self._backward(A, B, p["X"], p["U"], self.mu)
            if result is None:
                self.stats.backward_failures += 1
                self.mu *= s.mu_increase
        if result is None:
            self.mu = s.mu_max
            return False
        K, kff, C, _ = result
        b = p["U"] - np.einsum("tij,tj->ti", K, p["X"][:-1])
        alphas = np.asarray(s.line_search)
        X, U, W = self.sim.rollout(x0, qpos0, p["W"][0], K, b, kff, alphas)
        costs = self.plan_cost(X, U)
        costs = np.where(np.isfinite(costs) & np.all(np.isfinite(X), axis=(1, 2)), costs, np.inf)
        best = int(np.argmin(costs))
        # the feedback law is re-expanded at the current nominal (α = 0 reproduces it) even when rejected
        p["K"], p["C"], p["b"] = K, C, b
        if costs[best] < p["J"]:
            p.update(X=X[best], U=U[best], W=W[best], J=float(costs[best]))
            p["b"] = U[best] - np.einsum("tij,tj->ti", K, X[best, :-1])
            self.mu = max(self.mu / s.mu_decrease, s.mu_min)
            self.stats.accepted += 1
            return True
        self.stats.cost_increases_rejected += 1
        self.mu = min(self.mu * s.mu_increase, s.mu_max)
        return False

    def _seed_plan(self, x0, qpos0, warm0):
        """The shifted previous law, its tail filled with the initial law, rolled out from x0 (α = 0)."""
        H = self.settings.horizon
        K = np.repeat(self.K0[None], H, 0)
        b = np.repeat(self.k0[None], H, 0)
        C = np.repeat(self._tail_cov[None], H, 0)
        if self.plan is not None:
            keep = H - self.offset
            K[:keep], b[:keep], C[:keep] = (self.plan[n][self.offset :] for n in ("K", "b", "C"))
        X, U, W = self.sim.rollout(x0, qpos0, warm0, K, b, np.zeros_like(b), np.zeros(1))
        self.plan = {"X": X[0], "U": U[0], "W": W[0], "K": K, "b": b, "C": C,
                     "J": float(self.plan_cost(X, U)[0])}
        # the rows must read u = K x + b with the nominal actions (b re-centred on the clipped rollout)
        self.plan["b"] = U[0] - np.einsum("tij,tj->ti", K, X[0, :-1])
        self.offset = 0

    def act(self, qpos: np.ndarray, qvel: np.ndarray, warmstart: np.ndarray | None, t: int) -> MPCStep:
        """The action at control step ``t`` of an episode from the full state (``qpos (nq,)``, ``qvel (nv,)``,
        ``warmstart (nv,)`` or None for the plan's prediction), replanning when due."""
        start = time.perf_counter()
        s = self.settings
        x = np.empty(self.dX)
        self.sim.tangent_of(np.asarray(qpos, np.float64), np.asarray(qvel, np.float64), x)
        if t == 0:
            if self.plan is not None and self.offset != 0:
                self.reset()
            if self.initial_law is not None:
                self._set_initial_law(*self.initial_law(x.copy()))
        replanned = self.plan is None or self.offset >= s.replan_every
        if replanned:
            if warmstart is None:
                warmstart = (self.plan["W"][self.offset] if self.plan is not None else np.zeros(self.nv))
            before = self.sim.substeps_run
            self._seed_plan(x, np.asarray(qpos, np.float64), np.asarray(warmstart, np.float64))
            if s.mu_reset:
                self.mu = s.mu_init
            for _ in range(s.iterations):
                self.iterate(x, np.asarray(qpos, np.float64))
            self.stats.replans += 1
            self.stats.substeps += self.sim.substeps_run - before
        j = self.offset
        K, b, C = self.plan["K"][j], self.plan["b"][j], self.plan["C"][j]
        mean = K @ x + b
        u = mean
        if s.action_noise > 0:
            u = mean + s.action_noise * np.linalg.cholesky(C) @ self.rng.standard_normal(self.dU)
        action = np.clip(u, self.sim.low, self.sim.high)
        self.offset += 1
        step = MPCStep(action, mean, K.copy(), b.copy(), C.copy(), replanned, time.perf_counter() - start)
        self.stats.compute_s += step.compute_s
        self.history.append(step)
        return step

    def act_state(self, x: np.ndarray, t: int) -> MPCStep:
        """:meth:`act` from a tangent state ``x (dX,)`` (warm start predicted by the plan)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.dX,):
            raise ValueError(f"x must have shape (dX,) = ({self.dX},), got {x.shape}")
        return self.act(self.sim.qpos_of(x), x[self.nv :], None, t)

    def simulate(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One control step of the planner's model from tangent ``x (dX,)`` with ``u (dU,)`` (for tests)."""
        X, _, _ = self.sim.rollout(np.asarray(x, np.float64), self.sim.qpos_of(x), np.zeros(self.nv),
                                   np.zeros((1, self.dU, self.dX)), np.asarray(u, np.float64)[None],
                                   np.zeros((1, self.dU)), np.zeros(1))
        return X[0, 1]

    def controller(self, points: int | None = None, **kwargs) -> LinearGaussianController:
        """The executed steps' laws as a :class:`~wnepo.control.LinearGaussianController` (float64).

        Args:
            points: rows of the controller (default: the executed steps); extra rows repeat the last law.
            **kwargs: passed to the controller (``action_spec``, ``low``/``high``, ``generator``).
        """
        if not self.history:
            raise ValueError("the expert has executed no step since its reset")
        n = len(self.history)
        points = n if points is None else int(points)
        if points < n:
            raise ValueError(f"points={points} must be >= the {n} executed steps")
        idx = [min(i, n - 1) for i in range(points)]
        K = torch.from_numpy(np.stack([self.history[i].K for i in idx]))
        k = torch.from_numpy(np.stack([self.history[i].k for i in idx]))
        C = torch.from_numpy(np.stack([self.history[i].cov for i in idx]))
        return LinearGaussianController(K, k, C, **kwargs)


# ---------------------------------------------------------------------------------------------- TorchRL policy


class MPCPolicy(TensorDictModuleBase):
    """The MPC expert as a TorchRL policy: reads ``"state"`` and ``"step_count"``, writes ``"action"``,
    ``"action_log_prob"`` (the log-density of the executed action under N(K_t x_t + k_t, C_t)) and, with
    ``record_law``, the step's law under ``"expert_K"`` ``(dU, dX)``, ``"expert_k"`` ``(dU,)`` and
    ``"expert_cov"`` ``(dU, dU)`` (float32), so an ``env.rollout`` of it carries Eq. 25's targets.

    Stateful (the plan lives in the expert) and unbatched: use it with ``env.rollout`` or a single-env,
    in-process collector. A step count of 0 starts a new plan.

    Args:
        expert: the :class:`MPCExpert`.
        physics: optional dm_control ``Physics`` of the env being controlled: the expert then reads the exact
            float64 state and ``qacc_warmstart`` from it (and, with ``planner_model=episode``, copies its
            model at each episode start) instead of the float32 ``"state"``.
        record_law: also write the ``expert_*`` keys.
    """

    def __init__(self, expert: MPCExpert, physics=None, *, record_law: bool = False,
                 state_key: str = "state", step_key: str = "step_count"):
        super().__init__()
        self.expert, self.physics, self.record_law = expert, physics, record_law
        self.state_key, self.step_key = state_key, step_key
        if expert.settings.planner_model == "episode" and physics is None:
            raise ValueError("planner_model='episode' needs the env's physics (MPCPolicy(expert, physics=...))")
        self.in_keys = [state_key, step_key]
        self.out_keys = ["action", "action_log_prob"] + (["expert_K", "expert_k", "expert_cov"] if record_law
                                                          else [])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(self.state_key)
        if x.numel() != self.expert.dX:
            raise ValueError(f"MPCPolicy is unbatched: {self.state_key!r} must hold dX={self.expert.dX} values, "
                             f"got shape {tuple(x.shape)}")
        t = int(tensordict.get(self.step_key).reshape(-1)[0])
        if t == 0:
            self.expert.reset()
            if self.physics is not None and self.expert.settings.planner_model == "episode":
                self.expert.set_model(self.physics.model.ptr)
        if self.physics is not None:
            d = self.physics.data
            step = self.expert.act(d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy(), t)
        else:
            step = self.expert.act_state(x.detach().to(torch.float64).reshape(-1).numpy(), t)
        cov = torch.from_numpy(step.cov)
        dist = torch.distributions.MultivariateNormal(torch.from_numpy(step.mean),
                                                      covariance_matrix=0.5 * (cov + cov.T))
        shape = x.shape[:-1]
        tensordict.set("action", torch.from_numpy(step.action).to(torch.float32).reshape(*shape, -1))
        logp = dist.log_prob(torch.from_numpy(step.action))
        tensordict.set("action_log_prob", logp.to(torch.float32).reshape(shape))
        if self.record_law:
            tensordict.set("expert_K", torch.from_numpy(step.K).to(torch.float32).reshape(*shape, *step.K.shape))
            tensordict.set("expert_k", torch.from_numpy(step.k).to(torch.float32).reshape(*shape, -1))
            tensordict.set("expert_cov", cov.to(torch.float32).reshape(*shape, *step.cov.shape))
        return tensordict

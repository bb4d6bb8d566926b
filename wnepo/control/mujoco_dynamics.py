"""Known dynamics: whole MuJoCo control steps, linearised by finite differences (reference §5.4).

The state is the simulator's tangent state x = [Δq; q̇] of :func:`wnepo.envs.factory.tangent_state`
(``mj_differentiatePos(qpos0 → qpos)`` then ``qvel``, ``2 nv`` values) and the action u is what the env
receives; one control step holds ``ctrl = clip(u, low, high)`` for ``n_substeps`` calls of ``mj_step``, as
``dm_control``'s ``Environment.step`` does. :class:`ControlStepModel` evaluates that map for a batch of
(x, u) pairs in one ``mujoco.rollout.rollout`` call and linearises it by finite differences of the
*whole* control step: composing ``mjd_transitionFD``'s per-substep Jacobians over 40 substeps through
intermittent foot contact compounds their errors, and one batched rollout of the perturbed copies is
as cheap (the feasibility study: 2.1 s for a T = 400 biped linearisation).

:func:`known_dynamics` turns the Jacobians along a mean trajectory into the same
:class:`~wnepo.control.LinearGaussianDynamics` (Eq. 10, absolute coordinates) that
:func:`~wnepo.control.fit_dynamics` returns, so ``control.dynamics=mujoco`` and ``=fitted`` share the LQR.

Example:
    >>> import mujoco, numpy as np
    >>> xml = '''<mujoco><option timestep="0.01"/><worldbody><body><joint name="s" type="slide" axis="1 0 0"/>
    ...   <geom size="0.1" mass="1"/></body></worldbody><actuator><motor joint="s"/></actuator></mujoco>'''
    >>> step = ControlStepModel(mujoco.MjModel.from_xml_string(xml), n_substeps=1)
    >>> A, B, f = step.linearize(np.zeros((1, 2)), np.zeros((1, 1)))
    >>> np.round(A[0], 6).tolist(), np.round(B[0], 6).tolist()
    ([[1.0, 0.01], [0.0, 1.0]], [[0.0001], [0.01]])
"""

from __future__ import annotations

import logging

import mujoco
import mujoco.rollout
import numpy as np
import torch

from ._checks import check_finite
from .dynamics import LinearGaussianDynamics

__all__ = ["ControlStepModel", "known_dynamics", "mean_trajectory"]

log = logging.getLogger(__name__)

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


class ControlStepModel:
    """x_{t+1} = f(x_t, u_t): one control step of a MuJoCo model in tangent coordinates.

    Args:
        model: the ``MjModel`` (copied, so later changes to the caller's model do not leak in).
        n_substeps: ``mj_step`` calls per control step (dm_control's ``n_sub_steps``).
        action_low: lower bound of u (scalar or ``(nu,)``); the control is ``clip(u, low, high)``.
        action_high: upper bound of u.
        threads: threads of ``mujoco.rollout`` (one ``MjData`` each).
        chunk: (x, u) pairs per rollout call (bounds the memory of the per-substep state output).

    Attributes:
        nv, nu: tangent and control sizes; ``dX = 2 nv``, ``dU = nu``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        n_substeps: int,
        action_low: float | np.ndarray = -np.inf,
        action_high: float | np.ndarray = np.inf,
        threads: int = 1,
        chunk: int = 1024,
    ):
        if n_substeps < 1 or threads < 1 or chunk < 1:
            raise ValueError(f"n_substeps, threads and chunk must be >= 1, got {n_substeps}, {threads}, {chunk}")
        self.model = _copy_model(model)
        self.n_substeps = int(n_substeps)
        self.nv, self.nu = self.model.nv, self.model.nu
        self.low = np.broadcast_to(np.asarray(action_low, dtype=np.float64), (self.nu,)).copy()
        self.high = np.broadcast_to(np.asarray(action_high, dtype=np.float64), (self.nu,)).copy()
        self.chunk = int(chunk)
        self._datas = [mujoco.MjData(self.model) for _ in range(int(threads))]
        self._scratch = mujoco.MjData(self.model)
        self._nstate = mujoco.mj_stateSize(self.model, _FULL)
        self._qpos_slice = slice(1, 1 + self.model.nq)  # FULLPHYSICS = [time, qpos, qvel, act, ...]
        self._qvel_slice = slice(1 + self.model.nq, 1 + self.model.nq + self.nv)

    @classmethod
    def from_env(cls, env, **kwargs) -> ControlStepModel:
        """The control step of a TorchRL env over a dm_control ``Environment`` (``make_env``'s envs).

        The model is copied as it is now: build the env with the parameters the known dynamics should
        have (e.g. the biped with ``contact_noise=0.0`` after a reset, for the nominal contact).
        """
        dm_env = env.base_env._env
        spec = env.action_spec
        space = getattr(spec, "space", spec)
        low = np.asarray(space.low, dtype=np.float64)
        high = np.asarray(space.high, dtype=np.float64)
        return cls(dm_env.physics.model.ptr, dm_env._n_sub_steps, low, high, **kwargs)

    @property
    def dX(self) -> int:
        return 2 * self.nv

    @property
    def dU(self) -> int:
        return self.nu

    def _full_states(self, X: np.ndarray) -> np.ndarray:
        d, m = self._scratch, self.model
        out = np.empty((X.shape[0], self._nstate))
        for i, x in enumerate(X):
            d.qpos[:] = m.qpos0
            mujoco.mj_integratePos(m, d.qpos, x[: self.nv], 1.0)
            d.qvel[:] = x[self.nv :]
            d.act[:] = 0.0
            d.time = 0.0
            mujoco.mj_getState(m, d, out[i], _FULL)
        return out

    def _tangent(self, full: np.ndarray) -> np.ndarray:
        m = self.model
        out = np.empty((full.shape[0], self.dX))
        for i, s in enumerate(full):
            mujoco.mj_differentiatePos(m, out[i, : self.nv], 1.0, m.qpos0, s[self._qpos_slice])
        out[:, self.nv :] = full[:, self._qvel_slice]
        return out

    def step(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Applies one control step to each pair.

        Args:
            X: ``(N, 2 nv)`` tangent states.
            U: ``(N, nu)`` actions (clipped to the bounds before they become controls).

        Returns:
            ``(N, 2 nv)`` next tangent states.
        """
        X = np.asarray(X, dtype=np.float64)
        U = np.asarray(U, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dX or U.shape != (X.shape[0], self.dU):
            raise ValueError(
                f"X must be (N, 2nv) = (N, {self.dX}) and U (N, nu) = (N, {self.dU}), got {X.shape} and {U.shape}"
            )
        out = np.empty_like(X)
        ctrl = np.clip(U, self.low, self.high)
        for start in range(0, X.shape[0], self.chunk):
            sl = slice(start, start + self.chunk)
            init = self._full_states(X[sl])
            control = np.repeat(ctrl[sl, None, :], self.n_substeps, axis=1)
            states, _ = mujoco.rollout.rollout(self.model, self._datas, init, control)
            out[sl] = self._tangent(states[:, -1])
        return out

    def linearize(
        self, X: np.ndarray, U: np.ndarray, eps: float = 1e-5, centered: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Jacobians of f at T points by finite differences of whole control steps, in one batch.

        Args:
            X: ``(T, 2 nv)`` expansion states.
            U: ``(T, nu)`` expansion actions.
            eps: perturbation of each coordinate.
            centered: central differences (twice the rollouts, O(eps²) error) instead of forward ones.

        Returns:
            ``A (T, 2nv, 2nv) = ∂f/∂x``, ``B (T, 2nv, nu) = ∂f/∂u`` and ``f (T, 2nv)`` = f(X, U).
        """
        X = np.asarray(X, dtype=np.float64)
        U = np.asarray(U, dtype=np.float64)
        T, dX, dU = X.shape[0], self.dX, self.dU
        if X.shape != (T, dX) or U.shape != (T, dU):
            raise ValueError(f"X must be (T, {dX}) and U (T, {dU}), got {X.shape} and {U.shape}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        dZ = dX + dU
        Z = np.concatenate([X, U], axis=1)
        offsets = eps * np.eye(dZ)
        signs = (1.0, -1.0) if centered else (1.0,)
        batch = [Z] + [Z[:, None, :] + s * offsets[None] for s in signs]
        flat = np.concatenate([batch[0]] + [b.reshape(T * dZ, dZ) for b in batch[1:]])
        nxt = self.step(flat[:, :dX], flat[:, dX:])
        f0 = nxt[:T]
        plus = nxt[T : T + T * dZ].reshape(T, dZ, dX)
        if centered:
            minus = nxt[T + T * dZ :].reshape(T, dZ, dX)
            J = (plus - minus) / (2 * eps)
        else:
            J = (plus - f0[:, None, :]) / eps
        J = J.transpose(0, 2, 1)  # (T, dX, dZ)
        return J[:, :, :dX].copy(), J[:, :, dX:].copy(), f0


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.copy(model)


def mean_trajectory(X: torch.Tensor, U: torch.Tensor, mask: torch.Tensor | None = None):
    """Per-step mean of the valid samples; steps with none hold the last step that had one.

    Args:
        X: ``(N, T, dX)``.
        U: ``(N, T, dU)``.
        mask: optional ``(N, T)`` bool validity.

    Returns:
        ``(T, dX)`` and ``(T, dU)`` float64 means.
    """
    X = torch.as_tensor(X, dtype=torch.float64)
    U = torch.as_tensor(U, dtype=torch.float64)
    w = torch.ones(X.shape[:2], dtype=torch.float64) if mask is None else torch.as_tensor(mask).to(torch.float64)
    n = w.sum(0)
    if float(n[0]) == 0:
        raise ValueError("mean_trajectory: no valid sample at t=0")
    xm = (w[..., None] * X).sum(0) / n.clamp(min=1)[:, None]
    um = (w[..., None] * U).sum(0) / n.clamp(min=1)[:, None]
    for t in range(1, X.shape[1]):
        if n[t] == 0:
            xm[t], um[t] = xm[t - 1], um[t - 1]
    return xm, um


def known_dynamics(
    step_model: ControlStepModel,
    X: torch.Tensor,
    U: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    eps: float = 1e-5,
    centered: bool = False,
    noise_floor: float = 1e-6,
    initial_state_var: float = 1e-6,
) -> LinearGaussianDynamics:
    """Linear-Gaussian dynamics from the known model, linearised along the samples' mean trajectory.

    At each step the control step is linearised at the mean (x̄_t, ū_t) of the samples valid at t
    (:func:`mean_trajectory`): ``Fm_t = [A_t B_t]`` and, in absolute coordinates,
    ``fv_t = f(x̄_t, ū_t) − A_t x̄_t − B_t ū_t`` (Eq. 10). The noise ``cov_t`` is the covariance of the
    valid samples' residuals x_{t+1} − (Fm_t z_t + fv_t) (it holds contact randomisation and the
    linearisation error) plus ``noise_floor``·I; the initial state is fitted as by
    :func:`~wnepo.control.fit_dynamics`. Row T-1 is zero, as in a fit.

    Args:
        step_model: the :class:`ControlStepModel`.
        X: ``(N, T, dX)`` sampled states (float64 or float32).
        U: ``(N, T, dU)`` executed actions.
        mask: optional ``(N, T)`` bool, True where a sample is valid (alive); a transition t counts when
            t and t+1 are valid.
        eps: finite-difference step.
        centered: central differences.
        noise_floor: diagonal added to the residual covariance.
        initial_state_var: floor of the initial-state variance.

    Returns:
        :class:`~wnepo.control.LinearGaussianDynamics` with ``Fm (T, dX, dX+dU)``.

    Raises:
        ValueError: on shape mismatches or when the simulator returns non-finite states.
    """
    X = torch.as_tensor(X, dtype=torch.float64)
    U = torch.as_tensor(U, dtype=torch.float64)
    N, T, dX = X.shape
    dU = U.shape[-1]
    if (dX, dU) != (step_model.dX, step_model.dU) or U.shape[:2] != (N, T):
        raise ValueError(
            f"X must be (N, T, dX={step_model.dX}) and U (N, T, dU={step_model.dU}) for this model, got "
            f"{tuple(X.shape)} and {tuple(U.shape)}"
        )
    valid = torch.ones(N, T, dtype=torch.bool) if mask is None else torch.as_tensor(mask, dtype=torch.bool)
    xm, um = mean_trajectory(X, U, valid)
    A, B, f0 = step_model.linearize(xm[:-1].numpy(), um[:-1].numpy(), eps=eps, centered=centered)
    A, B, f0 = (torch.from_numpy(a) for a in (A, B, f0))
    for name, a in (("A", A), ("B", B), ("f(x̄, ū)", f0)):
        check_finite(f"known_dynamics: the finite-difference {name}", a)
    Fm = torch.cat([A, B], dim=-1)  # (T-1, dX, dZ)
    zbar = torch.cat([xm[:-1], um[:-1]], dim=-1)
    fv = f0 - (Fm @ zbar.unsqueeze(-1)).squeeze(-1)

    z = torch.cat([X[:, :-1], U[:, :-1]], dim=-1)  # (N, T-1, dZ)
    resid = X[:, 1:] - (torch.einsum("tij,ntj->nti", Fm, z) + fv)
    w = (valid[:, :-1] & valid[:, 1:]).to(torch.float64)
    n = w.sum(0)
    rmean = (w[..., None] * resid).sum(0) / n.clamp(min=1)[:, None]
    centred = (resid - rmean) * w[..., None].sqrt()
    cov = torch.einsum("nti,ntj->tij", centred, centred) / (n - 1).clamp(min=1)[:, None, None]
    cov = cov * (n >= 2).to(cov.dtype)[:, None, None] + noise_floor * torch.eye(dX, dtype=torch.float64)

    Fm = torch.cat([Fm, Fm.new_zeros(1, dX, dX + dU)])
    fv = torch.cat([fv, fv.new_zeros(1, dX)])
    cov = torch.cat([cov, cov.new_zeros(1, dX, dX)])
    x0 = X[valid[:, 0], 0]
    x0_cov = torch.diag_embed(x0.var(0, unbiased=False).clamp(min=initial_state_var))
    return LinearGaussianDynamics(Fm, fv, cov, x0.mean(0), x0_cov)

"""Random linear-Gaussian problems shared by the control tests."""

from __future__ import annotations

import torch

from wnepo.control import LinearGaussianController, LinearGaussianDynamics, QuadraticCost

F64 = torch.float64


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def randn(g, *shape):
    return torch.randn(*shape, generator=g, dtype=F64)


def spd(g, n, scale=1.0, floor=0.1, *lead):
    a = randn(g, *lead, n, n)
    return scale * (a @ a.transpose(-1, -2) / n) + floor * torch.eye(n, dtype=F64)


def random_dynamics(g, T, dX, dU, noise=1e-2, x0_var=0.1, radius=0.95, time_varying=True):
    """A stable-ish time-varying system x' = A_t x + B_t u + f_t + N(0, noise·S_t)."""
    base = randn(g, dX, dX)
    base = radius * base / torch.linalg.matrix_norm(base, ord=2)
    A = base + (0.05 * randn(g, T, dX, dX) if time_varying else 0.0)
    A = A.expand(T, dX, dX)
    B = (randn(g, dX, dU) + (0.1 * randn(g, T, dX, dU) if time_varying else 0.0)).expand(T, dX, dU)
    fv = 0.1 * randn(g, T, dX)
    cov = noise * spd(g, dX, 1.0, 0.1, T)
    return LinearGaussianDynamics(torch.cat([A, B], -1), fv, cov, randn(g, dX), x0_var * spd(g, dX, 1.0, 0.1))


def random_cost(g, T, dX, dU, cross=True):
    """A convex quadratic cost with cross terms and linear terms."""
    dZ = dX + dU
    C = spd(g, dZ, 1.0, 0.05, T)
    if not cross:
        C[..., :dX, dX:] = 0
        C[..., dX:, :dX] = 0
    return QuadraticCost(C, randn(g, T, dZ), randn(g, T))


def random_controller(g, T, dX, dU, gain=0.3, var=0.3):
    return LinearGaussianController(gain * randn(g, T, dU, dX), randn(g, T, dU), var * spd(g, dU, 1.0, 0.2, T))


def rollout(dyn: LinearGaussianDynamics, ctrl: LinearGaussianController, n: int, g):
    """Samples n trajectories; returns X (n, T, dX), U (n, T, dU)."""
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    Lx0 = torch.linalg.cholesky(dyn.x0_cov)
    x = dyn.x0_mean + randn(g, n, dX) @ Lx0.T
    Ld = torch.linalg.cholesky(dyn.cov[:-1] + 1e-300 * torch.eye(dX, dtype=F64))
    X, U = [], []
    for t in range(T):
        u = x @ ctrl.K[t].T + ctrl.k[t] + randn(g, n, dU) @ ctrl.scale_tril[t].T
        X.append(x)
        U.append(u)
        if t < T - 1:
            z = torch.cat([x, u], -1)
            x = z @ dyn.Fm[t].T + dyn.fv[t] + randn(g, n, dX) @ Ld[t].T
    return torch.stack(X, 1), torch.stack(U, 1)

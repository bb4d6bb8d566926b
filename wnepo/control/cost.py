"""Quadratic costs in absolute coordinates and their construction from a callable (paper Eq. 18-19).

The LQR of :mod:`wnepo.control.lqr` works in absolute coordinates z = [x; u] with no nominal
trajectory (reference §1.9), so a cost is ½ zᵀ C_t z + c_tᵀ z + c0_t per step.
:meth:`QuadraticCost.from_function` quadratises any twice-differentiable l(x, u, t) by autograd along
one trajectory or averaged over several (the `ilqg` method uses it for l = −r of Eq. 26).

Example:
    >>> import torch
    >>> from wnepo.control import QuadraticCost
    >>> def l(x, u, t):
    ...     return (x ** 2).sum() + 0.1 * (u ** 2).sum() + x[0] * u[0]
    >>> X, U = torch.zeros(5, 2, dtype=torch.float64), torch.zeros(5, 1, dtype=torch.float64)
    >>> cost = QuadraticCost.from_function(l, X, U)
    >>> cost.C[0]
    tensor([[2.0000, 0.0000, 1.0000],
            [0.0000, 2.0000, 0.0000],
            [1.0000, 0.0000, 0.2000]], dtype=torch.float64)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ._checks import as_f64, broadcast_batch, check_finite, check_trailing, sym

__all__ = ["QuadraticCost"]


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    """The cost ½ zᵀ C_t z + c_tᵀ z + c0_t of z = [x_t; u_t] in absolute coordinates.

    Attributes:
        C: ``(..., T, dX+dU, dX+dU)`` Hessians (stored symmetrised).
        c: ``(..., T, dX+dU)`` linear terms.
        c0: ``(..., T)`` constants.
    """

    C: torch.Tensor
    c: torch.Tensor
    c0: torch.Tensor

    def __post_init__(self):
        for name in ("C", "c", "c0"):
            object.__setattr__(self, name, as_f64(name, getattr(self, name)))
        if self.C.ndim < 3:
            raise ValueError(f"C must have shape (..., T, dX+dU, dX+dU), got {tuple(self.C.shape)}")
        T, dZ = self.C.shape[-3], self.C.shape[-1]
        broadcast_batch(
            C=check_trailing("C", self.C, (T, dZ, dZ), "T, dX+dU, dX+dU"),
            c=check_trailing("c", self.c, (T, dZ), "T, dX+dU"),
            c0=check_trailing("c0", self.c0, (T,), "T"),
        )
        for name in ("C", "c", "c0"):
            check_finite(f"QuadraticCost.{name}", getattr(self, name))
        object.__setattr__(self, "C", sym(self.C))

    @property
    def T(self) -> int:
        """Horizon."""
        return self.C.shape[-3]

    @property
    def dZ(self) -> int:
        """dX + dU."""
        return self.C.shape[-1]

    def __call__(self, X: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        """Cost per step of trajectories.

        Args:
            X: ``(..., T, dX)`` states.
            U: ``(..., T, dU)`` actions.

        Returns:
            ``(..., T)`` costs.
        """
        z = torch.cat([as_f64("X", X), as_f64("U", U)], dim=-1)
        check_trailing("[X, U]", z, (self.T, self.dZ), "T, dX+dU")
        return 0.5 * torch.einsum("...ti,...tij,...tj->...t", z, self.C, z) + (self.c * z).sum(-1) + self.c0

    def __add__(self, other: QuadraticCost) -> QuadraticCost:
        return QuadraticCost(self.C + other.C, self.c + other.c, self.c0 + other.c0)

    @classmethod
    def from_function(
        cls,
        fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor],
        X: torch.Tensor,
        U: torch.Tensor,
    ) -> QuadraticCost:
        """Second-order expansion of ``fn`` around trajectories, in absolute coordinates.

        With value l, gradient g and Hessian H of ``fn`` at ẑ_t = [x̂_t; û_t] (``torch.func``),
        ``C = H``, ``c = g − H ẑ`` and ``c0 = l − gᵀẑ + ½ ẑᵀHẑ``; given several trajectories the
        expansions are averaged over them (cbfinn/gps ``_eval_cost``). Exact for a quadratic ``fn``.

        Args:
            fn: ``fn(x (dX,), u (dU,), t ()) -> ()`` scalar cost, t an int64 step index; it must be
                written with torch operations that ``torch.func.vmap`` and ``hessian`` support.
            X: ``(T, dX)`` or ``(N, T, dX)`` expansion states.
            U: ``(T, dU)`` or ``(N, T, dU)`` expansion actions.

        Returns:
            A :class:`QuadraticCost` with horizon T.
        """
        X, U = as_f64("X", X), as_f64("U", U)
        if X.ndim == 2:
            X, U = X.unsqueeze(0), U.unsqueeze(0)
        if X.ndim != 3 or U.ndim != 3 or X.shape[:2] != U.shape[:2]:
            raise ValueError(f"X must be (N, T, dX) and U (N, T, dU), got {tuple(X.shape)} and {tuple(U.shape)}")
        N, T, dX = X.shape
        z = torch.cat([X, U], dim=-1).reshape(N * T, -1)
        t = torch.arange(T).repeat(N)

        def f(zz, tt):
            return fn(zz[:dX], zz[dX:], tt)

        val = torch.func.vmap(f)(z, t)
        grad = torch.func.vmap(torch.func.grad(f))(z, t)
        hess = torch.func.vmap(torch.func.hessian(f))(z, t)
        for name, a in (("value", val), ("gradient", grad), ("Hessian", hess)):
            check_finite(f"QuadraticCost.from_function: the cost's {name}", a)
        Hz = (hess @ z.unsqueeze(-1)).squeeze(-1)
        C = sym(hess)
        c = grad - Hz
        c0 = val - (grad * z).sum(-1) + 0.5 * (z * Hz).sum(-1)
        dZ = z.shape[-1]
        return cls(C.reshape(N, T, dZ, dZ).mean(0), c.reshape(N, T, dZ).mean(0), c0.reshape(N, T).mean(0))

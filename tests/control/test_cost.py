"""QuadraticCost and its autograd construction from a callable."""

from __future__ import annotations

import pytest
import torch

from wnepo.control import QuadraticCost

from ._systems import F64, gen, randn, spd


def test_from_function_is_exact_on_a_known_time_varying_quadratic():
    g = gen(0)
    T, dX, dU = 5, 3, 2
    dZ = dX + dU
    H = spd(g, dZ)
    h, target = randn(g, dZ), randn(g, dX)

    def fn(x, u, t):
        z = torch.cat([x, u])
        final = torch.where(t == T - 1, 10.0, 1.0)
        return 0.5 * z @ H @ z + h @ z + final * ((x - target) ** 2).sum() + 0.3 * t

    X, U = randn(g, T, dX), randn(g, T, dU)  # any expansion point gives the same exact expansion
    cost = QuadraticCost.from_function(fn, X, U)
    Xq, Uq = randn(g, 7, T, dX), randn(g, 7, T, dU)
    expect = torch.stack([torch.stack([fn(Xq[n, t], Uq[n, t], torch.tensor(t)) for t in range(T)]) for n in range(7)])
    torch.testing.assert_close(cost(Xq, Uq), expect, atol=1e-10, rtol=1e-10)
    assert cost.C[-1, 0, 0] == pytest.approx(H[0, 0] + 20.0)


def test_from_function_averages_expansions_over_samples_and_matches_value_and_gradient():
    g = gen(1)
    T, dX, dU = 3, 2, 1

    def fn(x, u, t):
        return torch.log(1.0 + (x**2).sum()) + torch.cos(u).sum() * (t + 1)

    X, U = randn(g, 4, T, dX), randn(g, 4, T, dU)
    avg = QuadraticCost.from_function(fn, X, U)
    each = [QuadraticCost.from_function(fn, X[i], U[i]) for i in range(4)]
    torch.testing.assert_close(avg.C, torch.stack([e.C for e in each]).mean(0))
    torch.testing.assert_close(avg.c0, torch.stack([e.c0 for e in each]).mean(0))
    # a single expansion reproduces the value and gradient at its own point
    e = each[0]
    z = torch.cat([X[0], U[0]], -1).requires_grad_(True)
    vals = e(z[:, :dX], z[:, dX:])
    exact = torch.stack([fn(X[0, t], U[0, t], torch.tensor(t)) for t in range(T)])
    torch.testing.assert_close(vals.detach(), exact)
    (grad,) = torch.autograd.grad(vals.sum(), z)
    zz = torch.cat([X[0], U[0]], -1).requires_grad_(True)
    ref = torch.stack([fn(zz[t, :dX], zz[t, dX:], torch.tensor(t)) for t in range(T)]).sum()
    (ref_grad,) = torch.autograd.grad(ref, zz)
    torch.testing.assert_close(grad, ref_grad)


def test_addition_and_validation():
    g = gen(2)
    a = QuadraticCost(spd(g, 3, 1.0, 0.1, 4), randn(g, 4, 3), randn(g, 4))
    b = QuadraticCost(spd(g, 3, 1.0, 0.1, 4), randn(g, 4, 3), randn(g, 4))
    X, U = randn(g, 4, 2), randn(g, 4, 1)
    torch.testing.assert_close((a + b)(X, U), a(X, U) + b(X, U))
    with pytest.raises(ValueError, match=r"c0 must have shape \(\.\.\., T\)"):
        QuadraticCost(a.C, a.c, torch.zeros(3, dtype=F64))
    with pytest.raises(ValueError, match=r"\[X, U\] must have shape"):
        a(X[:3], U[:3])

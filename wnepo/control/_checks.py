"""Shape, dtype and finiteness checks shared by ``wnepo.control`` (private)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

DTYPE = torch.float64


def as_f64(name: str, value) -> torch.Tensor:
    """Returns ``value`` as a float64 tensor (no copy when it already is one)."""
    try:
        return torch.as_tensor(value, dtype=DTYPE)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor or array of numbers, got {type(value).__name__}") from err


def check_trailing(name: str, tensor: torch.Tensor, expected: Sequence[int | None], labels: str) -> tuple:
    """Checks the trailing dimensions of ``tensor`` and returns its leading (batch) shape.

    Args:
        name: name of the tensor in the error message, e.g. ``"Fm"``.
        tensor: the tensor.
        expected: the required trailing sizes; ``None`` accepts any size.
        labels: the trailing shape in words, e.g. ``"T, dX, dX+dU"``.

    Raises:
        ValueError: naming the tensor, the shape it should have and the shape it has.
    """
    n = len(expected)
    shape = tuple(tensor.shape)
    ok = len(shape) >= n and all(e is None or s == e for s, e in zip(shape[len(shape) - n :], expected, strict=True))
    if not ok:
        want = ", ".join("?" if e is None else str(e) for e in expected)
        raise ValueError(f"{name} must have shape (..., {labels}) = (..., {want}), got {shape}")
    return shape[: len(shape) - n]


def check_finite(name: str, tensor: torch.Tensor) -> None:
    """Raises ``ValueError`` if ``tensor`` holds a NaN or an infinity."""
    if not bool(torch.isfinite(tensor).all()):
        bad = int((~torch.isfinite(tensor)).sum())
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf)")


def broadcast_batch(**shapes: tuple) -> torch.Size:
    """Broadcasts the batch shapes of several tensors, naming them when they do not fit."""
    try:
        return torch.broadcast_shapes(*shapes.values())
    except RuntimeError as err:
        desc = ", ".join(f"{k} {tuple(v)}" for k, v in shapes.items())
        raise ValueError(f"batch (condition) dimensions do not broadcast: {desc}") from err


def sym(a: torch.Tensor) -> torch.Tensor:
    """Symmetric part ``(A + Aᵀ) / 2`` of a batch of square matrices."""
    return 0.5 * (a + a.transpose(-1, -2))


def eye_like(n: int, ref: torch.Tensor) -> torch.Tensor:
    """Identity of size ``n`` with the dtype and device of ``ref``."""
    return torch.eye(n, dtype=ref.dtype, device=ref.device)


def precision_to_scale_tril(precision: torch.Tensor) -> torch.Tensor:
    """Lower Cholesky factor of ``P⁻¹`` computed from ``P`` without forming ``P⁻¹``.

    Factorising ``P⁻¹`` after inverting ``P`` can fail in round-off when ``P`` is badly scaled
    (cbfinn/gps issue #116). With ``J`` the exchange matrix, ``J P J = M Mᵀ`` (lower ``M``) gives
    ``P = R Rᵀ`` with the upper ``R = J M J``, so ``P⁻¹ = R⁻ᵀ R⁻¹`` and ``R⁻ᵀ`` is lower triangular.

    Args:
        precision: ``(..., n, n)`` symmetric positive definite.

    Returns:
        ``(..., n, n)`` lower-triangular ``S`` with ``S Sᵀ = P⁻¹``.
    """
    n = precision.shape[-1]
    m = torch.linalg.cholesky(torch.flip(precision, (-2, -1)))
    r_t = torch.flip(m, (-2, -1)).transpose(-1, -2)
    eye = eye_like(n, precision).expand_as(precision)
    return torch.linalg.solve_triangular(r_t, eye, upper=False)

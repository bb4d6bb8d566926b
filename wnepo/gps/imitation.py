"""Supervised training of the policy network's mean on the controllers' targets (Eq. 25).

The policy step of BADMM (Eq. 9, 23-25) reduces, for a state-independent policy covariance, to a
precision-weighted regression of the network's mean μ_θ(o) on per-sample targets
(:func:`~wnepo.gps.policy_targets`) with the controllers' precisions C⁻¹ as weights;
:func:`train_policy_mean` runs it with a torch optimiser (Adam in the paper) over shuffled mini-batches.
The covariance is then set in closed form (Eq. 24, :func:`~wnepo.gps.policy_covariance`, and
:meth:`~wnepo.policies.GaussianActor.set_state_independent_std`).

Example:
    >>> import torch
    >>> from wnepo.gps import rmse
    >>> rmse(torch.zeros(2, 2), torch.tensor([[1.0, -1.0], [1.0, 1.0]]))
    1.0
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from wnepo.faults import FaultCounter

from .badmm import _expect, _finite, _tensor, _weighted_quadratic

__all__ = ["IMITATION_WEIGHTS", "loss_precisions", "rmse", "train_policy_mean"]

_EVAL_CHUNK = 65536

#: The weightings of the imitation loss (``algo.badmm.imitation_weights``, :func:`loss_precisions`).
IMITATION_WEIGHTS = ("precision", "clipped", "uniform")


def loss_precisions(precisions: torch.Tensor, weighting: str = "precision", clip: float = 100.0) -> torch.Tensor:
    """The weights P_i that the regression of :func:`train_policy_mean` uses, from the controllers' C_i⁻¹.

    * ``"precision"``: C_i⁻¹ itself, Eq. 25 as printed.
    * ``"clipped"``: each C_i⁻¹ with its eigenvalues capped at ``clip`` × the median eigenvalue over the whole
      set, every step's and dimension's together (eigenvectors kept; a set whose median is not positive is
      refused). Where most eigenvalues are tiny the cap is tiny too, so read ``clip`` against that median.
      Measured on the MPC expert's episodes (``benchmarks/RESULTS.md``, "Why the imitation does not fit"):
      tr C_t⁻¹ has a median of 33 and a 99th percentile of 5.5·10⁵, so under Eq. 25 1 % of the steps hold
      78 % of the total precision and the other 99 % are barely fitted.
    * ``"uniform"``: the identity, plain least squares on the targets.

    Eq. 24's covariance is computed from the controllers' precisions either way (:func:`~wnepo.gps.trainer.
    fit_policy`); only the mean's loss changes.

    Args:
        precisions: ``(N, dU, dU)`` symmetric positive-definite C_i⁻¹.
        weighting: one of :data:`IMITATION_WEIGHTS`.
        clip: ``"clipped"``'s cap as a multiple of the median eigenvalue (> 0).

    Returns:
        ``(N, dU, dU)`` in ``precisions``' dtype.

    Example:
        >>> import torch
        >>> P = torch.diag_embed(torch.tensor([[1.0, 1.0], [1.0, 1e6]]))
        >>> loss_precisions(P, "clipped", clip=10.0).diagonal(dim1=-2, dim2=-1)
        tensor([[ 1.,  1.],
                [ 1., 10.]])
    """
    if weighting not in IMITATION_WEIGHTS:
        raise ValueError(f"weighting={weighting!r} is unknown; valid: {', '.join(IMITATION_WEIGHTS)}")
    P = _tensor("precisions", precisions)
    if P.ndim != 3 or P.shape[-1] != P.shape[-2]:
        raise ValueError(f"precisions must be (N, dU, dU), got {tuple(P.shape)}")
    if weighting == "precision":
        return P
    if weighting == "uniform":
        return torch.eye(P.shape[-1], dtype=P.dtype, device=P.device).expand_as(P).clone()
    if not clip > 0:
        raise ValueError(f"clip must be > 0, got {clip}")
    evals, evecs = torch.linalg.eigh(0.5 * (P + P.transpose(-1, -2)).to(torch.float64))
    median = float(evals.median())
    if not median > 0:
        raise ValueError(f"precisions {tuple(P.shape)}: the median eigenvalue is {median:g}; 'clipped' needs it > 0")
    evals = evals.clamp(min=0.0, max=float(clip) * median)
    return (evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)).to(P.dtype)


def rmse(a: torch.Tensor, b: torch.Tensor) -> float:
    """Root mean squared difference sqrt(mean((a − b)²)) over all elements, computed in float64.

    Args:
        a: any shape.
        b: the same shape as ``a`` (moved to ``a``'s device).

    Raises:
        ValueError: different shapes or no elements.
    """
    a, b = _tensor("a", a), _tensor("b", b)
    _expect("b", b, tuple(a.shape), "same as a")
    if a.numel() == 0:
        raise ValueError(f"rmse of empty tensors {tuple(a.shape)}")
    d = a.detach().to(torch.float64) - b.detach().to(device=a.device, dtype=torch.float64)
    return float(d.square().mean().sqrt())


def train_policy_mean(
    actor,
    observations: torch.Tensor,
    targets: torch.Tensor,
    precisions: torch.Tensor,
    optimizer: torch.optim.Optimizer,
    *,
    epochs: int,
    batch_size: int,
    generator: torch.Generator | None = None,
    weights: torch.Tensor | None = None,
    progress: Callable[[int, float], None] | None = None,
    faults: FaultCounter | None = None,
) -> list[float]:
    """Trains ``actor.mean`` on the precision-weighted loss of Eq. 25 (:func:`~wnepo.gps.precision_weighted_loss`).

    Each epoch shuffles the set (``torch.randperm`` with ``generator``) and steps ``optimizer`` once per
    mini-batch of ``batch_size`` samples, the last partial batch included. The data are moved once to
    the device and dtype of the actor's parameters.

    Scale: the precisions are divided once by s = mean_i tr(P_i) / dU over the whole set, and the
    weights by their mean, so that the loss is O(1) however confident the controllers are (their
    precisions can be 1e2-1e6). Adam's step is nearly invariant to the scale of the loss, but its
    ``eps`` (1e-8) is not: with tiny gradients the steps shrink. Only the relative weights of the
    samples and action dimensions matter; the overall scale is left to the learning rate.

    A mini-batch whose loss is not finite is skipped (no step), and counted by ``faults`` (which logs it and
    stops the run after too many in a row); an epoch in which every mini-batch was skipped raises.

    Args:
        actor: a :class:`~wnepo.policies.GaussianActor` (anything with ``mean(obs) -> (N, dU)`` and
            ``parameters()``).
        observations: ``(N, dO)`` the network's inputs (float32 for the network).
        targets: ``(N, dU)`` the targets in normalised action units (:func:`~wnepo.gps.policy_targets`).
        precisions: ``(N, dU, dU)`` the weights P_i of the loss (the controllers' C⁻¹).
        optimizer: a torch optimiser over (at least) the actor's mean parameters, e.g. Adam lr 1e-3.
        epochs: number of passes over the set (>= 0).
        batch_size: mini-batch size (>= 1).
        generator: the shuffling's random generator (CPU); the global one when ``None``.
        weights: optional ``(N,)`` non-negative per-sample weights (e.g. ν_t), normalised to mean 1.
        progress: optional ``progress(epoch, rmse)`` called after each epoch, ``epoch`` counted from 1.
        faults: optional :class:`~wnepo.faults.FaultCounter` of the skipped mini-batches.

    Returns:
        The RMSE between ``actor.mean(observations)`` and ``targets`` after each epoch (normalised action
        units, no precision weighting), evaluated without gradient on the whole set; ``epochs`` floats.

    Raises:
        ValueError: wrong shapes, non-finite or non-positive inputs (naming the argument).
        FloatingPointError: without ``faults``, the loss was non-finite on every mini-batch of an epoch (naming
            the epoch).
        wnepo.faults.RunFault: ``faults``' limit of consecutive non-finite losses was reached.
    """
    params = list(actor.parameters())
    if not params:
        raise ValueError("actor has no parameters")
    device, dtype = params[0].device, params[0].dtype
    obs, tgt, prc = _tensor("observations", observations), _tensor("targets", targets), _tensor("precisions",
                                                                                               precisions)
    w = None if weights is None else _tensor("weights", weights)
    if obs.ndim != 2 or tgt.ndim != 2:
        raise ValueError(
            f"observations must be (N, dO) and targets (N, dU), got {tuple(obs.shape)} and {tuple(tgt.shape)}"
        )
    N, dU = tgt.shape
    _expect("observations", obs, (N, obs.shape[1]), "N, dO")
    _expect("precisions", prc, (N, dU, dU), "N, dU, dU")
    if w is not None:
        _expect("weights", w, (N,), "N")
    for name, t in (("observations", obs), ("targets", tgt), ("precisions", prc), ("weights", w)):
        if t is not None:
            _finite(name, t)
    if N == 0:
        raise ValueError(f"observations {tuple(obs.shape)}: the training set is empty")
    if int(epochs) != epochs or epochs < 0:
        raise ValueError(f"epochs must be an integer >= 0, got {epochs}")
    if int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size}")
    epochs, batch_size = int(epochs), int(batch_size)

    scale = float((torch.diagonal(prc.to(torch.float64), dim1=-2, dim2=-1).sum(-1) / dU).mean())
    if not scale > 0:
        raise ValueError(f"precisions {tuple(prc.shape)} must have a positive mean trace, got {scale * dU:g}")
    if w is not None:
        if bool((w < 0).any()) or not float(w.mean()) > 0:
            raise ValueError(f"weights {tuple(w.shape)} must be >= 0 with a positive mean")
        w = (w.to(torch.float64) / w.to(torch.float64).mean()).to(device=device, dtype=dtype)
    obs = obs.to(device=device, dtype=dtype)
    tgt = tgt.to(device=device, dtype=dtype)
    prc = (prc.to(torch.float64) / scale).to(device=device, dtype=dtype)

    history: list[float] = []
    for epoch in range(1, epochs + 1):
        perm = torch.randperm(N, generator=generator).to(device)
        stepped = 0
        for batch, start in enumerate(range(0, N, batch_size), start=1):
            idx = perm[start : start + batch_size]
            loss = _weighted_quadratic(actor.mean(obs[idx]), tgt[idx], prc[idx], None if w is None else w[idx])
            finite = bool(torch.isfinite(loss))
            if faults is not None:
                faults.record(finite, f"imitation epoch {epoch}, mini-batch {batch}")
            if not finite:
                continue  # skipped: a step on a non-finite loss would write NaN into every parameter
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            stepped += 1
        if stepped == 0 and faults is None:  # with a counter, the skipped steps count towards its limit
            raise FloatingPointError(
                f"train_policy_mean: the imitation loss became non-finite in epoch {epoch} of {epochs} "
                "(check the targets' and precisions' scale, or lower the learning rate)"
            )
        with torch.no_grad():
            pred = torch.cat([actor.mean(obs[i : i + _EVAL_CHUNK]) for i in range(0, N, _EVAL_CHUNK)])
        history.append(rmse(pred, tgt))
        if progress is not None:
            progress(epoch, history[-1])
    return history

"""The GMM dynamics prior pooled over recent trajectories (reference §1.4-1.5).

A Gaussian mixture over the tuples y = [x_t; u_t; x_{t+1}] of the last ``max_samples`` trajectories of
one condition, pooled over time, gives each step a normal-inverse-Wishart prior: the mixture's
moments under the components that explain that step's samples. The prior is worth ``strength``
pseudo-samples in mean and covariance (m = n0 = strength). cbfinn/gps sets n0 = (P − 2 − D) / P, which
tends to 1 for many points and turns negative for few (reference §1.4); a constant avoids that. This is
what lets :func:`~wnepo.control.fit_dynamics` work with ~5 samples where plain regression is singular.

The machinery is :class:`PooledGMMPrior`; a subclass says which tuples it pools (``_tuples``):
:class:`DynamicsPriorGMM` the transitions, :class:`wnepo.gps.PolicyPriorGMM` the pairs [x_t; π(x_t)].

Example:
    >>> import torch
    >>> from wnepo.control import DynamicsPriorGMM, fit_dynamics
    >>> g = torch.Generator().manual_seed(0)
    >>> X = torch.randn(20, 10, 2, generator=g, dtype=torch.float64)
    >>> U = torch.randn(20, 10, 1, generator=g, dtype=torch.float64)
    >>> prior = DynamicsPriorGMM(max_clusters=4).update(X, U)
    >>> dyn = fit_dynamics(X[:5], U[:5], prior=prior)
    >>> dyn.Fm.shape
    torch.Size([10, 2, 3])
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from ._checks import as_f64, check_finite
from .dynamics import NormalInverseWishart
from .gmm import GaussianMixture

__all__ = ["DynamicsPriorGMM", "PooledGMMPrior"]


@dataclass(frozen=True, eq=False)
class PooledGMMPrior:
    """GMM prior pooled over the tuples of recent trajectories; immutable, :meth:`update` returns a new prior.

    A subclass defines ``_tuples(X, U, valid)``, the per-step points ``(N, S, D)`` of a batch of
    trajectories and which of them are valid ``(N, S)``, and ``_D``, how D is made, for messages. Defaults
    are cbfinn/gps's (``dynamics/config.py``). The number of components is
    ``max(2, min(max_clusters, P // min_samples_per_cluster))`` for P pooled points; EM is seeded
    (``seed``) and warm-started from the previous mixture when that number is unchanged, so a
    sequence of updates is deterministic.

    Attributes:
        max_clusters: cap on the number of components.
        min_samples_per_cluster: points per component used to choose their number.
        max_samples: number of most recent trajectories kept (exactly this many, not one fewer).
        strength: pseudo-counts m = n0 of the prior per step.
        seed: seed of the EM initialisation.
        max_iterations: EM iteration cap per update (5, ``conf/algo/ilqg.yaml``'s ``prior.max_iterations``:
            each update warm-starts EM from the previous mixture).
        points: the kept trajectories' valid tuples, one ``(n_i, D)`` tensor each.
        gmm: the fitted mixture, ``None`` before the first :meth:`update`.
    """

    max_clusters: int = 50
    min_samples_per_cluster: int = 20
    max_samples: int = 20
    strength: float = 1.0
    seed: int = 0
    max_iterations: int = 5
    points: tuple[torch.Tensor, ...] = ()
    gmm: GaussianMixture | None = None

    _D = "D"

    def __post_init__(self):
        if self.max_clusters < 1 or self.min_samples_per_cluster < 1 or self.max_samples < 1:
            raise ValueError(
                "max_clusters, min_samples_per_cluster and max_samples must be >= 1, got "
                f"{self.max_clusters}, {self.min_samples_per_cluster}, {self.max_samples}"
            )
        if not self.strength > 0:
            raise ValueError(f"strength must be > 0, got {self.strength}")

    def _tuples(self, X: torch.Tensor, U: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Points ``(N, S, D)`` of the trajectories and their validity ``(N, S)`` bool."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The pooled data and the mixture as plain tensors (empty before the first :meth:`update`):
        ``points (P, D)`` with ``lengths (n,)``, ``gmm.{weights, means, covs}`` and the subclass's extra
        tensor fields."""
        if self.gmm is None:
            return {}
        out = {"points": torch.cat(self.points), "lengths": torch.tensor([len(a) for a in self.points])}
        out.update({f"gmm.{name}": getattr(self.gmm, name) for name in ("weights", "means", "covs")})
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name not in ("points", "gmm") and isinstance(value, torch.Tensor):
                out[f.name] = value
        return out

    def with_state(self, state: dict[str, torch.Tensor]):
        """A copy of this prior holding the data of :meth:`state_dict` (itself when ``state`` is empty)."""
        if not state:
            return self
        points = tuple(torch.split(state["points"], state["lengths"].tolist()))
        gmm = GaussianMixture(*(state[f"gmm.{name}"] for name in ("weights", "means", "covs")))
        extra = {k: v for k, v in state.items() if k not in ("points", "lengths") and not k.startswith("gmm.")}
        return dataclasses.replace(self, points=points, gmm=gmm, **extra)

    def _kept(self, X: torch.Tensor) -> dict:
        """Extra fields an :meth:`update` replaces, besides ``points`` and ``gmm``."""
        return {}

    def _inputs(self, X, U, mask, finite=False):
        X, U = as_f64("X", X), as_f64("U", U)
        if X.ndim != 3 or U.ndim != 3 or X.shape[:2] != U.shape[:2]:
            raise ValueError(f"X must be (N, T, dX) and U (N, T, dU), got {tuple(X.shape)} and {tuple(U.shape)}")
        if finite:
            check_finite("X", X)
            check_finite("U", U)
        N, T, _ = X.shape
        valid = torch.ones(N, T, dtype=torch.bool) if mask is None else torch.as_tensor(mask, dtype=torch.bool)
        if valid.shape != (N, T):
            raise ValueError(f"mask must have shape (N, T) = {(N, T)}, got {tuple(valid.shape)}")
        return X, U, valid

    def update(self, X: torch.Tensor, U: torch.Tensor, mask: torch.Tensor | None = None):
        """Adds trajectories, keeps the last ``max_samples`` and refits the mixture.

        Args:
            X: ``(N, T, dX)`` states.
            U: ``(N, T, dU)`` actions.
            mask: optional ``(N, T)`` bool validity (see the subclass for which tuples it keeps).

        Returns:
            A new prior of the same class.
        """
        X, U, valid = self._inputs(X, U, mask, finite=True)
        y, keep = self._tuples(X, U, valid)
        new_points = tuple(y[i][keep[i]] for i in range(X.shape[0]))
        if self.points and new_points[0].shape[-1] != self.points[0].shape[-1]:
            got, held = new_points[0].shape[-1], self.points[0].shape[-1]
            raise ValueError(f"trajectories have D = {self._D} = {got}, the prior holds {held}")
        points = (self.points + new_points)[-self.max_samples :]
        data = torch.cat(points)
        K = int(max(2, min(self.max_clusters, data.shape[0] // self.min_samples_per_cluster)))
        gmm = GaussianMixture.fit(data, K, seed=self.seed, init=self.gmm, max_iterations=self.max_iterations)
        return dataclasses.replace(self, points=points, gmm=gmm, **self._kept(X))

    def eval(self, X: torch.Tensor, U: torch.Tensor, mask: torch.Tensor | None = None) -> NormalInverseWishart:
        """The per-step prior for a fit on ``X (N, T, dX)``, ``U (N, T, dU)``.

        At step t the responsibilities of the N points of that step are averaged (over the valid ones)
        into component weights w_k, and the prior is the moment-matched mixture
        ``mu0 = Σ w_k μ_k``, ``Phi = m Σ w_k (Σ_k + (μ_k − mu0)(μ_k − mu0)ᵀ)``, ``m = n0 = strength``.

        Returns:
            :class:`NormalInverseWishart` with ``mu0 (S, D)``, ``Phi (S, D, D)`` for the S steps of
            the subclass's tuples.
        """
        if self.gmm is None:
            raise ValueError(f"{type(self).__name__}.eval called before update(): the prior holds no data")
        X, U, valid = self._inputs(X, U, mask)
        y, keep = self._tuples(X, U, valid)  # (N, S, D)
        N, S, D = y.shape
        if D != self.gmm.means.shape[-1]:
            held = self.gmm.means.shape[-1]
            raise ValueError(f"samples have D = {self._D} = {D}, the prior was fitted on D = {held}")
        w = keep.to(torch.float64)
        resp = self.gmm.responsibilities(y.reshape(-1, D)).reshape(N, S, -1)
        # steps with no valid sample fall back on the mixture's own weights
        avg = (w.unsqueeze(-1) * resp).sum(0) + 1e-12 * self.gmm.weights
        mu0, phi = self.gmm.moments(avg)
        s = torch.full((S,), float(self.strength), dtype=torch.float64)
        return NormalInverseWishart(mu0, phi * s[:, None, None], s, s)


@dataclass(frozen=True, eq=False)
class DynamicsPriorGMM(PooledGMMPrior):
    """GMM prior on the dynamics of one condition, over the transitions y = [x_t; u_t; x_{t+1}], t < T-1.

    See :class:`PooledGMMPrior` for the fields and defaults; :meth:`update` also keeps the initial
    states of the last ``max_samples`` trajectories, and a transition t is kept when t and t+1 are valid.
    :meth:`eval` returns ``mu0 (T-1, 2dX+dU)``.

    Attributes:
        initial_states: ``(n, dX)`` the kept trajectories' initial states.
    """

    initial_states: torch.Tensor | None = None

    _D = "2dX+dU"

    def _tuples(self, X, U, valid):
        y = torch.cat([X[:, :-1], U[:, :-1], X[:, 1:]], dim=-1)
        return y, valid[:, :-1] & valid[:, 1:]

    def _kept(self, X):
        x0 = X[:, 0] if self.initial_states is None else torch.cat([self.initial_states, X[:, 0]])
        return {"initial_states": x0[-self.max_samples :]}

    def initial_state(self) -> NormalInverseWishart | None:
        """Prior ``(dX,)`` on the initial state: kept trajectories' mean and diagonal variance."""
        if self.initial_states is None:
            return None
        x0 = self.initial_states
        var = x0.var(0, unbiased=False).clamp(min=1e-6)
        s = float(self.strength)
        return NormalInverseWishart(x0.mean(0), torch.diag(var) * s, s, s)

"""A deterministic (seeded) Gaussian mixture fitted by EM, for the dynamics prior (reference §1.4).

Example:
    >>> import torch
    >>> from wnepo.control import GaussianMixture
    >>> g = torch.Generator().manual_seed(0)
    >>> a = torch.randn(300, 2, generator=g, dtype=torch.float64) * 0.1
    >>> data = torch.cat([a - 3.0, a + 3.0])
    >>> gmm = GaussianMixture.fit(data, 2, seed=0)
    >>> sorted(round(v) for v in gmm.means[:, 0].tolist())
    [-3, 3]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ._checks import as_f64, check_finite, check_trailing, eye_like, sym

__all__ = ["GaussianMixture"]


@dataclass(frozen=True, eq=False)
class GaussianMixture:
    """A Gaussian mixture; build one with :meth:`fit`.

    Attributes:
        weights: ``(K,)`` mixing weights, summing to 1.
        means: ``(K, D)`` component means.
        covs: ``(K, D, D)`` component covariances.
        log_likelihood: mean log-likelihood per point of the data it was fitted on.
        iterations: EM iterations used.
    """

    weights: torch.Tensor
    means: torch.Tensor
    covs: torch.Tensor
    log_likelihood: float = float("nan")
    iterations: int = 0

    def __post_init__(self):
        for name in ("weights", "means", "covs"):
            object.__setattr__(self, name, as_f64(name, getattr(self, name)))
        K, D = self.means.shape
        check_trailing("weights", self.weights, (K,), "K")
        check_trailing("covs", self.covs, (K, D, D), "K, D, D")

    @property
    def n_components(self) -> int:
        """Number of components K."""
        return self.means.shape[0]

    def component_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``log w_k + log N(x | μ_k, Σ_k)`` for every point and component.

        Args:
            x: ``(P, D)`` points.

        Returns:
            ``(P, K)`` joint log-densities.
        """
        x = as_f64("x", x)
        check_trailing("x", x, (self.means.shape[1],), "D")
        L = torch.linalg.cholesky(self.covs)
        D = x.shape[-1]
        out = []
        for k in range(self.n_components):
            z = torch.linalg.solve_triangular(L[k], (x - self.means[k]).T, upper=False)
            logdet = 2.0 * torch.log(torch.diagonal(L[k])).sum()
            out.append(-0.5 * ((z * z).sum(0) + logdet + D * math.log(2 * math.pi)))
        return torch.stack(out, dim=-1) + torch.log(self.weights)

    def responsibilities(self, x: torch.Tensor) -> torch.Tensor:
        """Posterior component probabilities ``(P, K)`` of the points ``x (P, D)``."""
        lp = self.component_log_prob(x)
        return torch.softmax(lp, dim=-1)

    def moments(self, resp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Moment-matched Gaussian of the mixture re-weighted by averaged responsibilities.

        Args:
            resp: ``(..., K)`` component weights (e.g. responsibilities averaged over query points).

        Returns:
            ``mu0 (..., D)`` and ``Phi (..., D, D) = Σ_k w_k (Σ_k + (μ_k − mu0)(μ_k − mu0)ᵀ)``.
        """
        w = resp / resp.sum(-1, keepdim=True)
        mu0 = w @ self.means
        d = self.means - mu0.unsqueeze(-2)  # (..., K, D)
        phi = torch.einsum("...k,kij->...ij", w, self.covs) + torch.einsum("...k,...ki,...kj->...ij", w, d, d)
        return mu0, sym(phi)

    @classmethod
    def fit(
        cls,
        data: torch.Tensor,
        n_components: int,
        *,
        seed: int = 0,
        init: GaussianMixture | None = None,
        max_iterations: int = 100,
        tolerance: float = 1e-5,
        regularization: float = 1e-6,
    ) -> GaussianMixture:
        """Fits a mixture by EM; deterministic for a given ``seed``.

        The start is ``init`` when it has ``n_components`` components (a warm start), else k-means++
        seeding from a ``torch.Generator`` with ``seed`` followed by hard assignment. A component whose
        mass falls below ``1e-4 / K`` is restarted at the worst-explained point with the data
        covariance. EM stops after ``max_iterations`` or when the mean log-likelihood changes by less
        than ``tolerance`` times its magnitude.

        Args:
            data: ``(P, D)`` points, P >= 2.
            n_components: K >= 1.
            seed: seed of the initial seeding.
            init: previous mixture to warm-start from.
            max_iterations: EM iteration cap.
            tolerance: relative convergence threshold.
            regularization: added to the diagonal of every covariance.

        Returns:
            The fitted :class:`GaussianMixture`.
        """
        x = as_f64("data", data)
        if x.ndim != 2 or x.shape[0] < 2:
            raise ValueError(f"data must have shape (P, D) with P >= 2, got {tuple(x.shape)}")
        if n_components < 1:
            raise ValueError(f"n_components must be >= 1, got {n_components}")
        check_finite("data", x)
        P, D = x.shape
        K = min(n_components, P)
        eye = eye_like(D, x)
        global_cov = sym(torch.cov(x.T).reshape(D, D)) + regularization * eye

        if init is not None and init.n_components == K and init.means.shape[1] == D:
            gmm = init
        else:
            gmm = cls._seed(x, K, seed, global_cov, regularization)

        # EM on the data centred on their mean (EM is translation-equivariant; centring keeps the second
        # moments below well-conditioned), with both steps as single matrix products over the quadratic
        # features phi(y) = [y_i y_j]_{i <= j} (P, D(D+1)/2), computed once: the E-step's Mahalanobis terms
        # are phi @ w_k - 2 y @ (P_k mu_k) + mu_k' P_k mu_k, the M-step's second moments resp' @ phi.
        # ~4x faster than a triangular solve and a weighted product per component at the biped's size.
        centre = x.mean(0)
        xc = x - centre
        iu = torch.triu_indices(D, D)
        phi = xc[:, iu[0]] * xc[:, iu[1]]
        off_diagonal = (iu[0] != iu[1]).to(x.dtype) + 1.0  # weights 2 on x_i x_j, i < j
        gmm = cls(gmm.weights, gmm.means - centre, gmm.covs)
        prev = -math.inf
        ll = -math.inf
        it = 0
        for it in range(1, max_iterations + 1):
            lp = cls._log_prob_features(gmm, xc, phi, iu, off_diagonal)
            lse = torch.logsumexp(lp, dim=-1)
            ll = float(lse.mean())
            resp = torch.exp(lp - lse.unsqueeze(-1))
            mass = resp.sum(0)
            small = mass < 1e-4 * P / K
            if bool(small.any()):
                # restart the collapsed components at the points the mixture explains worst
                worst = torch.argsort(lse)[: int(small.sum())]
                resp = resp.clone()
                resp[:, small] = 0.0
                resp[worst] = 0.0
                resp[worst, small.nonzero().squeeze(-1)] = 1.0
                mass = resp.sum(0)
            means = (resp.T @ xc) / mass.unsqueeze(-1)
            second = torch.zeros(K, D, D, dtype=x.dtype)
            second[:, iu[0], iu[1]] = (resp.T @ phi) / mass.unsqueeze(-1)
            second = second + second.transpose(-1, -2) - torch.diag_embed(torch.diagonal(second, dim1=-2, dim2=-1))
            covs = sym(second - means.unsqueeze(-1) * means.unsqueeze(-2)) + regularization * eye
            gmm = cls(mass / mass.sum(), means, covs, ll, it)
            if abs(ll - prev) < tolerance * max(abs(prev), 1e-12):
                break
            prev = ll
        return cls(gmm.weights, gmm.means + centre, gmm.covs, ll, it)

    @staticmethod
    def _log_prob_features(gmm, xc, phi, iu, off_diagonal) -> torch.Tensor:
        """:meth:`component_log_prob` of the centred points ``xc (P, D)`` from their quadratic features."""
        D = xc.shape[-1]
        L = torch.linalg.cholesky(gmm.covs)
        precision = torch.cholesky_inverse(L)  # (K, D, D)
        w = precision[:, iu[0], iu[1]] * off_diagonal  # (K, F)
        b = (precision @ gmm.means.unsqueeze(-1)).squeeze(-1)  # (K, D)
        c = (b * gmm.means).sum(-1)  # (K,)
        maha = (phi @ w.T - 2.0 * (xc @ b.T) + c).clamp_min(0.0)  # (P, K)
        logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        return -0.5 * (maha + logdet + D * math.log(2 * math.pi)) + torch.log(gmm.weights)

    @classmethod
    def _seed(cls, x, K, seed, global_cov, regularization):
        """k-means++ seeding and one hard assignment."""
        P, D = x.shape
        g = torch.Generator().manual_seed(seed)
        centres = [x[int(torch.randint(P, (1,), generator=g))]]
        for _ in range(1, K):
            d2 = torch.cdist(x, torch.stack(centres)).min(dim=1).values ** 2
            if float(d2.sum()) <= 0:
                idx = int(torch.randint(P, (1,), generator=g))
            else:
                idx = int(torch.multinomial(d2 / d2.sum(), 1, generator=g))
            centres.append(x[idx])
        c = torch.stack(centres)
        assign = torch.cdist(x, c).argmin(dim=1)
        weights, means, covs = [], [], []
        eye = eye_like(D, x)
        for k in range(K):
            pts = x[assign == k]
            if pts.shape[0] >= 2:
                means.append(pts.mean(0))
                covs.append(sym(torch.cov(pts.T).reshape(D, D)) + 2 * regularization * eye)
            else:
                means.append(c[k])
                covs.append(global_cov)
            weights.append(max(pts.shape[0], 1))
        w = torch.tensor(weights, dtype=torch.float64)
        return cls(w / w.sum(), torch.stack(means), torch.stack(covs))

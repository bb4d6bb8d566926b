"""wnepo.control: linear-Gaussian controllers, dynamics fitting and KL-constrained LQR (paper §3.2.1-3.2.2).

Public API (torch float64; every class may carry a leading batch dimension of conditions):

* :class:`LinearGaussianDynamics`, :func:`fit_dynamics`, :class:`NormalInverseWishart`,
  :class:`DynamicsPriorGMM`, :class:`GaussianMixture` — Eq. 10-12 and the prior of reference §1.3-1.5.
* :class:`QuadraticCost` — ½ zᵀ C_t z + c_tᵀ z + c0_t, with ``from_function`` (autograd quadratisation).
* :class:`LinearGaussianController` — N(K_t x_t + k_t, C_t), also a TorchRL policy.
* :func:`lqr_backward`, :func:`forward_marginals`, :func:`kl_divergence`, :func:`expected_cost`,
  :func:`lqr_step` (→ :class:`LQRResult`), :func:`lqr_at_eta`, :class:`PolicyTerm`, :class:`Marginals` — Eq. 13-22.
"""

from .controller import LinearGaussianController
from .cost import QuadraticCost
from .dynamics import DynamicsPrior, LinearGaussianDynamics, NormalInverseWishart, fit_dynamics
from .gmm import GaussianMixture
from .lqr import (
    LQRResult,
    Marginals,
    PolicyTerm,
    expected_cost,
    forward_marginals,
    kl_divergence,
    lqr_at_eta,
    lqr_backward,
    lqr_step,
)
from .prior import DynamicsPriorGMM

__all__ = [
    "DynamicsPrior",
    "DynamicsPriorGMM",
    "GaussianMixture",
    "LQRResult",
    "LinearGaussianController",
    "LinearGaussianDynamics",
    "Marginals",
    "NormalInverseWishart",
    "PolicyTerm",
    "QuadraticCost",
    "expected_cost",
    "fit_dynamics",
    "forward_marginals",
    "kl_divergence",
    "lqr_at_eta",
    "lqr_backward",
    "lqr_step",
]

"""wnepo.gps: the imitation side of guided policy search (paper §3.2 and §3.2.3, Eq. 7-9 and 23-25).

BADMM (Eq. 8-9) alternates a trajectory step on the linear-Gaussian controllers (``wnepo.control``), a
policy step that trains the network to imitate them, and a dual step on the multipliers λ_t of the
relaxed constraint E_π[u_t] = E_p[u_t]. This package holds everything but the trajectory step
(torch; float64 for the control math):

* :mod:`~wnepo.gps.badmm` — the closed forms: :func:`policy_targets` (μ_p − C λ / ν, or cbfinn/gps's
  μ_p − ν C λ, :data:`TARGET_FORMS`), :func:`imitation_objective`, :func:`precision_weighted_loss`
  (Eq. 25), :func:`policy_covariance` (Eq. 24), :func:`dual_step` (Eq. 9), :func:`update_nu`
  (:data:`NU_SCHEDULES`) and :func:`gaussian_kl`;
* :mod:`~wnepo.gps.policy_fit` — :func:`linearize_policy`, the network's time-varying linear-Gaussian
  stand-in π̂(u|x) around the controller's samples for :class:`~wnepo.control.PolicyTerm`, with the
  pooled GMM prior :class:`PolicyPriorGMM` (reference §3.5);
* :mod:`~wnepo.gps.imitation` — :func:`train_policy_mean`, the supervised regression of the
  network's mean with Adam, and :func:`rmse`.

Example:
    >>> import torch
    >>> from wnepo.gps import dual_step
    >>> dual_step(torch.zeros(1, 2), torch.ones(1), torch.tensor([[1.0, 0.0]]), torch.zeros(1, 2), rate=0.1)
    tensor([[0.1000, 0.0000]])
"""

from .badmm import (
    NU_SCHEDULES,
    TARGET_FORMS,
    dual_step,
    gaussian_kl,
    imitation_objective,
    policy_covariance,
    policy_targets,
    precision_weighted_loss,
    update_nu,
)
from .imitation import IMITATION_WEIGHTS, loss_precisions, rmse, train_policy_mean
from .policy_fit import PolicyPriorGMM, linearize_policy

__all__ = [
    "IMITATION_WEIGHTS",
    "NU_SCHEDULES",
    "TARGET_FORMS",
    "PolicyPriorGMM",
    "dual_step",
    "gaussian_kl",
    "imitation_objective",
    "linearize_policy",
    "policy_covariance",
    "policy_targets",
    "loss_precisions",
    "precision_weighted_loss",
    "rmse",
    "train_policy_mean",
    "update_nu",
]

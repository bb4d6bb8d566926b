"""One BADMM guided-policy-search iteration (Eq. 8-9, 13-16, 23-25): controllers, imitation and the duals.

:class:`BADMMTrainer` couples the trajectory side (an :class:`~wnepo.experts.ilqg.ILQGTrainer` with one
linear-Gaussian controller p_c per fixed initial condition c, acting on the simulator state ``"state"``) with a
network policy π_θ (a :class:`~wnepo.policies.GaussianActor` on the 29-dim ``"observation"``) and a replay
buffer that is the policy's training set. One iteration k:

1. **Rollouts** — M episodes per condition with the current controllers (training episodes, recorded with
   ``source="controller"``); every step goes into the buffer with its ``"state"``, ``"condition"`` and time
   index ``"step_count"``, and ``("traj", "source") = 0``.
2. **Controller step** (Eq. 9 top, Eq. 13-16) — the dynamics are fitted and each controller takes one
   KL-constrained LQR step whose cost carries BADMM's policy terms, −uᵀλ_t and ν_t·KL(p ‖ π̂) (Eq. 15, through
   :class:`~wnepo.control.PolicyTerm`), with π̂ the policy linearised around this iteration's samples
   (:func:`~wnepo.gps.linearize_policy`, with a GMM prior pooled over recent samples, reference §3.5). Before the
   first imitation the policy is untrained, so iteration 0's step carries no policy term (plain iLQG), as in
   cbfinn/gps.
3. **Policy step** (Eq. 9 middle, Eq. 23-25) — the network's mean is trained with Adam on every step in the
   buffer towards the target of Eq. 25 computed from the *current* controller of that step's condition at its
   stored state and time index (not frozen at collection time): μ* = K_t x + k_t − C_t λ_t / ν_t
   (``target_form="derived"``, the exact minimiser of ν_t/2 ‖μ − μ_p‖²_{C_t⁻¹} + λ_tᵀμ; Eq. 25 as printed is
   the case ν_t = 1) or cbfinn/gps's μ_p − ν_t C_t λ_t (``"cbfinn"``), weighted by the precision C_t⁻¹. Then
   Σ^π is set in closed form by Eq. 24 (mean precision over the training set, diagonal because the network's
   std head is), state-independent.
4. **Dual step** (Eq. 9 bottom) — λ_t ← λ_t + α ν_t (E_π[u_t] − E_p[u_t]), both expectations over this
   iteration's sample states (optionally preconditioned by C_t⁻¹, cbfinn/gps's form), and ν_t follows
   ``nu_schedule``: ``constant``, or cbfinn/gps's adaptive rule (×2 where KL_t(p ‖ π) is well above its mean
   over t, ×0.5 where well below), KL_t being the closed-form Gaussian KL averaged over the sample states.
5. **Evaluation** — one noise-free rollout of the policy from each condition (logged; not a training episode,
   like iLQG's noise-free controller rollouts).

Algorithm 1 nests the policy step inside the J controller updates; here J = ``algo.inner_updates`` LQR steps
share one fit and the policy step follows them, which is the same for the default J = 1.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from wnepo.buffers import SOURCE_CONTROLLER, TRAJ_SOURCE_KEY
from wnepo.control import PolicyTerm
from wnepo.envs.runtime_state import capture_env_state, restore_env_state
from wnepo.experts.ilqg import CaptureWarnings, IterationLog, Samples
from wnepo.faults import FaultCounter, RunFault
from wnepo.gps.badmm import dual_step, gaussian_kl, policy_covariance, policy_targets, update_nu
from wnepo.gps.imitation import loss_precisions, train_policy_mean
from wnepo.gps.policy_fit import PolicyPriorGMM, linearize_policy

#: Keys every buffered step keeps: the PPO loss's inputs, the collector's trajectory ids, the source, and what
#: the imitation targets are recomputed from (state, condition, time index).
BUFFER_KEYS = ("observation", "action", "action_log_prob", ("next", "observation"), ("next", "reward"),
               ("next", "done"), ("next", "terminated"), ("next", "truncated"), ("collector", "traj_ids"),
               TRAJ_SOURCE_KEY, "state", "condition", "step_count")
#: Controller episodes get collector trajectory ids from here up, apart from any collector's.
CONTROLLER_TRAJ_ID_OFFSET = 1 << 40


class NonFinitePolicyError(RunFault, FloatingPointError):
    """The policy network returned a non-finite action; the message names the iteration and the observation.
    A :class:`~wnepo.faults.RunFault`: the run stops after writing ``checkpoints/fault.pt``."""


@dataclass(frozen=True)
class BADMMSettings:
    """The BADMM numbers of ``conf/algo/gps.yaml`` (each default is explained there).

    Attributes:
        target_form: ``"derived"`` or ``"cbfinn"`` (module docstring, step 3).
        dual_rate: α of Eq. 9.
        dual_precondition: precondition the λ step by C_t⁻¹ (cbfinn/gps).
        init_nu: ν_t at the start.
        nu_schedule: ``"constant"`` or ``"adaptive"``.
        nu_increase, nu_decrease, nu_upper, nu_lower, min_nu, max_nu: the adaptive rule's factors, thresholds (in
            standard deviations of KL_t over t) and bounds.
        ent_reg: entropy regulariser added to Eq. 24's mean precision (2·ent_reg·I).
        policy_epochs: passes over the buffer per policy step.
        policy_batch_size: mini-batch of the regression.
        policy_lr: Adam's learning rate for the regression.
        policy_weight_decay: Adam's weight decay.
        imitation_weights: the regression's weights, ``"precision"`` (Eq. 25), ``"clipped"`` or ``"uniform"``
            (:func:`~wnepo.gps.imitation.loss_precisions`).
        precision_clip: ``"clipped"``'s cap, a multiple of the median eigenvalue of the precisions.
        policy_prior: fit the policy linearisation with a GMM prior.
        prior_max_clusters, prior_min_samples_per_cluster, prior_max_samples, prior_strength,
            prior_max_iterations: that prior.
        regularization: ridge of the linearisation's covariance.
    """

    target_form: str = "derived"
    dual_rate: float = 0.1
    dual_precondition: bool = False
    init_nu: float = 0.01
    nu_schedule: str = "adaptive"
    nu_increase: float = 2.0
    nu_decrease: float = 0.5
    nu_upper: float = 0.5
    nu_lower: float = 1.0
    min_nu: float = 1e-6
    max_nu: float = 1e2
    ent_reg: float = 0.0
    policy_epochs: int = 10
    policy_batch_size: int = 500
    policy_lr: float = 1e-3
    policy_weight_decay: float = 0.0
    imitation_weights: str = "precision"
    precision_clip: float = 100.0
    policy_prior: bool = True
    prior_max_clusters: int = 20
    prior_min_samples_per_cluster: int = 40
    prior_max_samples: int = 20
    prior_strength: float = 1.0
    prior_max_iterations: int = 5
    regularization: float = 1e-6


@dataclass
class GPSIterationLog:
    """One BADMM iteration: the controller side's :class:`~wnepo.experts.ilqg.IterationLog` and the policy side.

    Attributes:
        controllers: the controllers' log (per condition: samples, fit, LQR step).
        imitation_rmse: RMSE (normalised action units) between the policy's mean and the targets after each
            epoch of this iteration's policy step (empty when there was none).
        holdout_rmse: the same RMSE on the held-out expert episodes after the policy step (``expert=mpc`` with
            ``expert.holdout_episodes``; NaN otherwise).
        policy_returns, policy_distances, policy_fell: the noise-free policy rollout of each condition.
        policy_kl: mean over conditions, steps and sample states of KL(p ‖ π) after the iteration.
        policy_std: the policy's state-independent σ (mean over action dimensions) after Eq. 24.
        nu_mean: mean ν_t; lambda_norm: RMS of λ over conditions, steps and actions.
        imitation_s: wall time of the policy step.
        notes: what went wrong where (also logged as warnings).
    """

    controllers: IterationLog
    imitation_rmse: list[float] = field(default_factory=list)
    holdout_rmse: float = math.nan
    policy_returns: list[float] = field(default_factory=list)
    policy_distances: list[float] = field(default_factory=list)
    policy_fell: list[bool] = field(default_factory=list)
    policy_kl: float = math.nan
    policy_std: float = math.nan
    nu_mean: float = math.nan
    lambda_norm: float = math.nan
    imitation_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def iteration(self) -> int:
        return self.controllers.iteration

    @property
    def policy_return(self) -> float:
        return _mean(self.policy_returns)

    @property
    def policy_distance_m(self) -> float:
        return _mean(self.policy_distances)

    @property
    def policy_fall_rate(self) -> float:
        return _mean([float(f) for f in self.policy_fell])


def _mean(values: Sequence[float]) -> float:
    values = [v for v in values if math.isfinite(v)]
    return sum(values) / len(values) if values else math.nan


def buffer_contents(buffer) -> TensorDictBase | None:
    """Every step a wnepo replay buffer holds, as one ``[N]`` TensorDict (None when empty).

    The weighted buffer's storage hands out its whole trajectories; the FIFO buffer's rows are all filled.
    """
    if len(buffer) == 0:
        return None
    storage = buffer.storage
    if hasattr(storage, "trajectories"):
        return torch.cat(storage.trajectories())
    return storage[: len(storage)]


def controller_steps(buffer) -> TensorDictBase | None:
    """The buffered steps that the controllers (the expert) took, ``("traj", "source") = 0`` (all steps of a
    buffer without sources); None when there are none."""
    data = buffer_contents(buffer)
    if data is None:
        return None
    if TRAJ_SOURCE_KEY in data.keys(True):
        data = data[data.get(TRAJ_SOURCE_KEY) == SOURCE_CONTROLLER]
    return data if data.shape[0] else None


def policy_step_state(settings: BADMMSettings, actor, obs_dim: int, seed: int, max_consecutive_faults: int):
    """What a trainer keeps for its policy steps, at the start: Σ^π ``(dU, dU)`` float64 (the actor's initial
    σ², diagonal), the regression's Adam, its shuffling generator (seeded) and its fault counter."""
    std = actor.std(torch.zeros(1, obs_dim)).detach()[0]
    optimizer = torch.optim.Adam(actor.parameters(), lr=settings.policy_lr, weight_decay=settings.policy_weight_decay)
    return (torch.diag(std.to(torch.float64) ** 2), optimizer, torch.Generator().manual_seed(int(seed)),
            FaultCounter("non-finite imitation loss", max_consecutive_faults))


@torch.no_grad()
def policy_covariance_at(actor, observations: torch.Tensor) -> torch.Tensor:
    """Σ^π ``(dU, dU)`` float64 when the policy was not just set by Eq. 24 (e.g. PPO has trained its std head
    since): the mean of diag σ(o)² over ``observations (N, dO)`` (cbfinn/gps's ``pol_S += mean pol_sig``)."""
    return torch.diag(actor.std(observations).to(torch.float64).pow(2).mean(0))


def fit_policy(actor, optimizer, observations: torch.Tensor, target: torch.Tensor, precision: torch.Tensor,
               settings: BADMMSettings, *, generator: torch.Generator,
               faults: FaultCounter) -> tuple[list[float], torch.Tensor]:
    """The policy step of Eq. 24-25 on ``N`` steps: the mean regressed on ``target (N, dU)`` weighted by
    ``precision (N, dU, dU)`` (as ``settings.imitation_weights`` makes it, :func:`~wnepo.gps.imitation.
    loss_precisions`), then the state-independent σ of Eq. 24 (from ``precision`` itself, clamped to the actor's
    bounds) set in the actor. Returns the RMSE after each epoch and Σ^π ``(dU, dU)`` float64 (diagonal)."""
    weights = loss_precisions(precision, settings.imitation_weights, settings.precision_clip)
    rmses = train_policy_mean(actor, observations.to(torch.float32), target.to(torch.float32),
                              weights.to(torch.float32), optimizer, epochs=settings.policy_epochs,
                              batch_size=settings.policy_batch_size, generator=generator, faults=faults)
    cov = policy_covariance(precision, ent_reg=settings.ent_reg)
    net = actor.net
    std = cov.diagonal().clamp_min(0.0).sqrt().clamp(math.exp(net.log_min_std), math.exp(net.log_max_std))
    actor.set_state_independent_std(std.to(torch.float32))
    return rmses, torch.diag(std.to(torch.float64) ** 2)


def evaluate_policy_rollouts(envs: Sequence[Any], actor, horizon: int, entry: GPSIterationLog) -> None:
    """One noise-free rollout of ``actor`` per env (condition) of at most ``horizon`` steps, into ``entry``'s
    policy figures (not training episodes); a non-finite action raises :class:`NonFinitePolicyError`."""
    for env in envs:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            ep = env.rollout(horizon, actor, break_when_any_done=True)
        action = ep.get("action")
        if not bool(torch.isfinite(action).all()):
            bad = (~torch.isfinite(action).all(-1)).nonzero()[0, 0]
            raise NonFinitePolicyError(
                f"iteration {entry.iteration}: the policy returned a non-finite action for the observation "
                f"{[round(float(v), 6) for v in ep.get('observation')[bad]]}"
            )
        entry.policy_returns.append(float(ep.get(("next", "reward")).sum()))
        entry.policy_distances.append(float(ep.get(("next", "torso_x"))[-1] - ep.get("torso_x")[0]))
        entry.policy_fell.append(bool(ep.get(("next", "terminated"))[-1]))


def _episode_observations(episodes: Sequence[TensorDictBase], points: int) -> torch.Tensor:
    """``(M, points, dO)`` float32: each episode's observations o_0 … o_L, zeros after (masked by the samples)."""
    dO = int(episodes[0].get("observation").shape[-1])
    out = torch.zeros(len(episodes), points, dO)
    for i, ep in enumerate(episodes):
        obs = torch.cat([ep.get("observation"), ep.get(("next", "observation"))[-1:]])
        n = min(int(obs.shape[0]), points)
        out[i, :n] = obs[:n]
    return out


class BADMMTrainer:
    """Guided policy search by BADMM; see the module docstring.

    Args:
        settings: :class:`BADMMSettings`.
        controllers: the :class:`~wnepo.experts.ilqg.ILQGTrainer` (its conditions' controllers are updated in
            place; its ``inner_updates`` LQR steps make one controller step).
        envs: one training env per condition, pinned to it.
        actor: the policy; its std head is set by Eq. 24 after each policy step.
        buffer: the policy's training set (FIFO or weighted, from :mod:`wnepo.buffers`).
        policy_envs: one env per condition for the noise-free policy rollouts (None: no evaluation).
        deterministic_envs: one env per condition for the controllers' noise-free rollouts (or None).
        normalizer: the actor's observation normaliser, updated with each iteration's observations before the
            policy step (None: left alone).
        seed: seeds the policy priors and the regression's shuffling.
        max_consecutive_faults: non-finite imitation losses in a row that stop the run (the others are
            skipped, :class:`~wnepo.faults.FaultCounter`).
    """

    def __init__(
        self,
        settings: BADMMSettings,
        controllers,
        envs: Sequence[Any],
        actor,
        buffer,
        *,
        policy_envs: Sequence[Any] | None = None,
        deterministic_envs: Sequence[Any] | None = None,
        normalizer=None,
        seed: int = 0,
        max_consecutive_faults: int = 10,
    ):
        self.settings = settings
        self.controllers = controllers
        self.envs = list(envs)
        self.actor = actor
        self.buffer = buffer
        self.policy_envs = None if policy_envs is None else list(policy_envs)
        self.deterministic_envs = deterministic_envs
        self.normalizer = normalizer
        first = controllers.conditions[0].controller
        C, P, dU = len(controllers.conditions), first.T, first.dU
        self.lambda_k = torch.zeros(C, P, dU, dtype=torch.float64)
        self.nu = torch.full((C, P), float(settings.init_nu), dtype=torch.float64)
        self.policy_cov, self.optimizer, self.generator, self.loss_faults = policy_step_state(
            settings, actor, int(envs[0].observation_spec["observation"].shape[-1]), seed, max_consecutive_faults)
        self.imitated = False
        s = settings
        self.priors = [
            PolicyPriorGMM(max_clusters=s.prior_max_clusters, min_samples_per_cluster=s.prior_min_samples_per_cluster,
                           max_samples=s.prior_max_samples, strength=s.prior_strength, seed=int(seed) + 100 + c,
                           max_iterations=s.prior_max_iterations)
            for c in range(C)
        ]
        self._episodes = 0

    @property
    def iteration(self) -> int:
        return self.controllers.iteration

    # ------------------------------------------------------------------------------------------ rollouts

    def _store(self, episode: TensorDictBase) -> None:
        steps = episode.shape[0]
        episode = episode.clone(False)
        episode.set(TRAJ_SOURCE_KEY, torch.full((steps,), SOURCE_CONTROLLER, dtype=torch.int64))
        episode.set(("collector", "traj_ids"),
                    torch.full((steps,), CONTROLLER_TRAJ_ID_OFFSET + self._episodes, dtype=torch.int64))
        self._episodes += 1
        self.buffer.extend(episode.select(*BUFFER_KEYS, strict=False))

    def collect(self, record: Callable[[TensorDictBase], Any] | None = None, stop: Callable[[], bool] | None = None):
        """M controller rollouts per condition, each recorded and stored; None when ``stop()`` interrupted."""

        def record_and_store(episode):
            if record is not None:
                record(episode)
            self._store(episode)

        return self.controllers.collect(self.envs, record_and_store, stop)

    @torch.no_grad()
    def _policy_mean(self, observations: torch.Tensor) -> torch.Tensor:
        mean = self.actor.mean(observations)
        bad = ~torch.isfinite(mean).all(-1)
        if bool(bad.any()):
            obs = observations[bad][0]
            raise NonFinitePolicyError(
                f"iteration {self.iteration}: the policy returned a non-finite action for the observation "
                f"{[round(float(v), 6) for v in obs]}"
            )
        return mean.to(torch.float64)

    # ------------------------------------------------------------------------------------------ one iteration

    def step(
        self,
        record: Callable[[TensorDictBase], Any] | None = None,
        stop: Callable[[], bool] | None = None,
        *,
        imitate: bool = True,
    ) -> GPSIterationLog | None:
        """One iteration (module docstring); ``imitate=False`` skips the policy step (WNEPO's practice phase).

        Returns:
            The iteration's log, or None when ``stop()`` interrupted the rollouts (nothing is updated then).
        """
        start = time.perf_counter()
        episodes = self.collect(record, stop)
        if episodes is None:
            return None
        rollout_s = time.perf_counter() - start
        observations = [_episode_observations(eps, self.controllers.points) for eps in episodes]
        notes: list[str] = []

        def terms(samples: list[Samples]) -> list[PolicyTerm | None] | None:
            if self.imitated and not imitate:  # PPO has trained the std head since the last Eq. 24
                self.policy_cov = policy_covariance_at(
                    self.actor, torch.cat([o[smp.mask] for o, smp in zip(observations, samples, strict=True)]))
            return self.policy_terms(samples, observations, notes) if self.imitated else None

        controllers, samples = self.controllers.iterate(episodes, rollout_s, self.deterministic_envs, terms)
        entry = GPSIterationLog(controllers, notes=notes)
        if imitate:
            start = time.perf_counter()
            if self.normalizer is not None:
                self.normalizer.update(torch.cat([o[s.mask] for o, s in zip(observations, samples, strict=True)]))
            entry.imitation_rmse = self.imitate()
            entry.imitation_s = time.perf_counter() - start
        if self.imitated:
            entry.policy_kl = self.dual_step(samples, observations)
        entry.policy_std = float(self.policy_cov.diagonal().sqrt().mean())
        entry.nu_mean = float(self.nu.mean())
        entry.lambda_norm = float(self.lambda_k.pow(2).mean().sqrt())
        if self.policy_envs is not None:
            self.evaluate_policy(entry)
        return entry

    def policy_terms(self, samples: Sequence[Samples], observations: Sequence[torch.Tensor],
                     notes: list[str]) -> list[PolicyTerm | None]:
        """The policy's linearisation around each condition's samples, with ν and λ, for the LQR (Eq. 15)."""
        terms: list[PolicyTerm | None] = []
        for c, (smp, obs) in enumerate(zip(samples, observations, strict=True)):
            mean = self._policy_mean(obs)
            mean = torch.where(smp.mask[..., None], mean, torch.zeros_like(mean))
            prior = None
            with CaptureWarnings(notes):
                try:
                    if self.settings.policy_prior:
                        self.priors[c] = self.priors[c].update(smp.X, mean, smp.mask)
                        prior = self.priors[c]
                    K, k, cov = linearize_policy(smp.X, mean, self.policy_cov, mask=smp.mask, prior=prior,
                                                 regularization=self.settings.regularization)
                    terms.append(PolicyTerm(K, k, cov, self.nu[c], lambda_k=self.lambda_k[c]))
                except (ValueError, RuntimeError) as err:
                    notes.append(f"c{c}: policy linearisation failed, no policy term this iteration ({err})")
                    terms.append(None)
        return terms

    def targets(self, data: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 25's targets and precisions ``(N, dU)``, ``(N, dU, dU)`` for buffered steps, from the current
        controller of each step's condition at its stored state and time index."""
        conds = self.controllers.conditions
        c = data.get("condition").reshape(-1).long()
        t = data.get("step_count").reshape(-1).long()
        if bool((c < 0).any()) or bool((c >= len(conds)).any()):
            raise ValueError(f"buffered steps carry conditions outside 0..{len(conds) - 1}: {sorted(set(c.tolist()))}")
        K = torch.stack([s.controller.K for s in conds])[c, t]  # (N, dU, dX)
        k = torch.stack([s.controller.k for s in conds])[c, t]
        cov = torch.stack([s.controller.cov for s in conds])[c, t]
        precision = torch.stack([s.controller.precision for s in conds])[c, t]
        x = data.get("state").to(torch.float64)
        mean = (K @ x.unsqueeze(-1)).squeeze(-1) + k
        target = policy_targets(mean, cov, self.lambda_k[c, t], self.nu[c, t], form=self.settings.target_form)
        return target, precision

    def imitate(self) -> list[float]:
        """The policy step (Eq. 24-25) on the whole buffer; returns the RMSE after each epoch."""
        data = controller_steps(self.buffer)
        if data is None:
            return []
        target, precision = self.targets(data)
        rmses, self.policy_cov = fit_policy(self.actor, self.optimizer, data.get("observation"), target, precision,
                                            self.settings, generator=self.generator, faults=self.loss_faults)
        self.imitated = True
        return rmses

    def dual_step(self, samples: Sequence[Samples], observations: Sequence[torch.Tensor]) -> float:
        """λ (Eq. 9) and ν updates at this iteration's samples; returns the mean KL(p ‖ π) over the samples."""
        s = self.settings
        kls = []
        for c, (smp, obs) in enumerate(zip(samples, observations, strict=True)):
            ctrl = self.controllers.conditions[c].controller
            w = smp.mask.to(torch.float64)  # (M, P)
            n = w.sum(0).clamp_min(1.0)  # (P,)
            mean_pi = self._policy_mean(obs)  # (M, P, dU)
            mean_p = (ctrl.K @ smp.X.unsqueeze(-1)).squeeze(-1) + ctrl.k  # (M, P, dU)
            e_pi = (w[..., None] * mean_pi).sum(0) / n[:, None]
            e_p = (w[..., None] * mean_p).sum(0) / n[:, None]
            precision = ctrl.precision if s.dual_precondition else None
            self.lambda_k[c] = dual_step(self.lambda_k[c], self.nu[c], e_pi, e_p, s.dual_rate, precision=precision)
            kl = gaussian_kl(mean_p, ctrl.cov, torch.where(smp.mask[..., None], mean_pi, mean_p), self.policy_cov)
            kl_t = (w * kl).sum(0) / n  # (P,)
            # ν moves only where KL_t is measured: rows with a live sample, the never-executed row T excluded
            # (a row after every sample fell would read KL_t = 0 and halve ν there at every iteration)
            live = w[:, :-1].sum(0) >= 1
            if bool(live.any()):
                rows = live.nonzero().squeeze(-1)
                self.nu[c, rows] = update_nu(self.nu[c, rows], kl_t[rows], schedule=s.nu_schedule,
                                             increase=s.nu_increase, decrease=s.nu_decrease, lower=s.nu_lower,
                                             upper=s.nu_upper, min_nu=s.min_nu, max_nu=s.max_nu)
            kls.append(float((w * kl).sum() / w.sum().clamp_min(1.0)))
        return _mean(kls)

    def evaluate_policy(self, entry: GPSIterationLog) -> None:
        """One noise-free policy rollout per condition into ``entry`` (not a training episode)."""
        evaluate_policy_rollouts(self.policy_envs, self.actor, self.controllers.horizon, entry)

    # ------------------------------------------------------------------------------------------ checkpoints

    def state_dict(self, *, run: bool = True) -> dict:
        """Plain tensors: the controllers, λ, ν, Σ^π, the regression's optimiser and counters; with ``run`` (what
        resuming needs) also the controllers' fits, the generator, the policy priors and the policy-evaluation
        envs' simulator states."""
        state = {"controllers": self.controllers.state_dict(fits=run), "lambda_k": self.lambda_k.clone(),
                 "nu": self.nu.clone(), "policy_cov": self.policy_cov.clone(), "imitated": torch.tensor(self.imitated),
                 "optimizer": self.optimizer.state_dict(), "episodes": torch.tensor(self._episodes)}
        if run:
            state.update(generator=self.generator.get_state(), priors=[prior.state_dict() for prior in self.priors],
                         loss_faults=self.loss_faults.state_dict(),
                         policy_envs=[capture_env_state(env) for env in self.policy_envs or []])
        return state

    def load_state_dict(self, state: dict) -> None:
        self.controllers.load_state_dict(state["controllers"])
        if state["lambda_k"].shape != self.lambda_k.shape:
            raise ValueError(f"checkpoint lambda_k has shape {tuple(state['lambda_k'].shape)}, this run needs "
                             f"{tuple(self.lambda_k.shape)}")
        self.lambda_k = state["lambda_k"].clone()
        self.nu = state["nu"].clone()
        self.policy_cov = state["policy_cov"].clone()
        self.imitated = bool(state["imitated"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._episodes = int(state["episodes"])
        if "generator" in state:  # checkpoints of runs, not only of trained policies
            self.generator.set_state(state["generator"])
            self.loss_faults.load_state_dict(state["loss_faults"])
            self.priors = [prior.with_state(p) for prior, p in zip(self.priors, state["priors"], strict=True)]
            for env, env_state in zip(self.policy_envs or [], state["policy_envs"], strict=True):
                restore_env_state(env, env_state)


def settings_from_config(algo) -> BADMMSettings:
    """:class:`BADMMSettings` from ``cfg.algo.badmm`` (and the dynamics prior's settings for the policy prior)."""
    b, prior = algo.badmm, algo.prior
    fields = {f.name for f in dataclasses.fields(BADMMSettings)}
    values = {k: v for k, v in b.items() if k in fields}
    values.update(prior_max_clusters=int(prior.max_clusters),
                  prior_min_samples_per_cluster=int(prior.min_samples_per_cluster),
                  prior_max_samples=int(prior.max_samples), prior_strength=float(prior.strength),
                  prior_max_iterations=int(prior.max_iterations))
    return BADMMSettings(**values)


__all__ = ["BADMMSettings", "BADMMTrainer", "BUFFER_KEYS", "GPSIterationLog", "NonFinitePolicyError",
           "buffer_contents", "controller_steps", "evaluate_policy_rollouts", "fit_policy", "policy_covariance_at",
           "policy_step_state", "settings_from_config"]

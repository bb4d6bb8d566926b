"""``algo=ppo``: PPO-clip (§3.2.3, Schulman et al. 2017 [28]) from TorchRL parts, on-policy.

Each iteration collects with the collector of ``collector.backend`` (:func:`wnepo.collectors.make_collector`:
``collector.num_workers`` envs in this process, in worker processes or on Ray; with ``collector.fast=false``
TorchRL's ``Collector``, or a ``MultiSyncCollector`` with one env per worker) until at least
``algo.episodes_per_iteration`` episodes have ended and ``algo.steps_per_iteration`` steps (never fewer than one
mini-batch) have been taken, then runs ``algo.epochs`` epochs of ``ClipPPOLoss`` over shuffled mini-batches of
``algo.mini_batch_size`` (500, §4.1.2) transitions, recomputing ``GAE`` with the current critic at every epoch.
Episodes in flight at the end of an iteration are bootstrapped with V(x) where they are cut, time-limit
truncations are bootstrapped, falls (``terminated``) are terminal.

Networks (:mod:`wnepo.policies`): the Gaussian policy N(μ(x), Σ(x)) of Eq. 5 with state-dependent mean and
std and actions clamped to [-1, 1], and a separate critic, both with two hidden layers ``(300, 400)``;
Adam for each (§4.1.2: 1e-4 for the policy, 2e-3 for the critic; the default ``lr_actor`` is 3e-4, see
``conf/algo/ppo.yaml``). Both networks share one running observation
normaliser (:class:`~wnepo.policies.ObservationNormalizer`, ``algo.obs_norm``) whose statistics are updated
after each policy update with that iteration's observations, so every update sees the data normalised as
its behaviour policy saw them; the statistics are part of the actor's ``state_dict`` and therefore of the
checkpoint and of evaluation.

The config keys and their defaults are in ``conf/algo/ppo.yaml``; the defaults that deviate from the paper
(which gives only the network sizes, the learning rates, the mini-batch and the episode budget) say why.
"""

from __future__ import annotations

import time

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from wnepo.algos.base import Algorithm, RunContext
from wnepo.checkpoint.collector_state import collector_state, continue_collection
from wnepo.errors import is_int, is_number, require
from wnepo.faults import FaultCounter
from wnepo.policies import LOG_PROB_KEY, GaussianActor, ObservationNormalizer, make_critic

#: Loss-module outputs averaged over an iteration's mini-batches and logged as ``ppo/<name>``.
LOGGED_LOSS_KEYS = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx",
                    "explained_variance", "mean_ratio")


def validate_ppo_config(cfg: DictConfig) -> None:
    """The checks shared by ``ppo`` and ``we_ppo``; each failure is one line naming the key."""
    algo = cfg.algo
    for key in ("lr_actor", "lr_critic"):
        value = algo.get(key)
        require(is_number(value) and value > 0, f"algo.{key}={value!r} must be a number > 0")
    for key in ("epochs", "mini_batch_size", "episodes_per_iteration"):
        value = algo.get(key)
        require(is_int(value) and value > 0, f"algo.{key}={value!r} must be an integer > 0")
    steps = algo.get("steps_per_iteration")
    require(is_int(steps) and steps >= 0, f"algo.steps_per_iteration={steps!r} must be an integer >= 0")
    clip = algo.get("clip_epsilon")
    require(is_number(clip) and 0 < clip < 1, f"algo.clip_epsilon={clip!r} must be in (0, 1)")
    for key in ("gamma", "gae_lambda"):
        value = algo.get(key)
        require(is_number(value) and 0 <= value <= 1, f"algo.{key}={value!r} must be in [0, 1]")
    for key in ("entropy_coeff", "max_grad_norm"):
        value = algo.get(key)
        require(value is None or (is_number(value) and value >= 0),
                 f"algo.{key}={value!r} must be a number >= 0 or null")
    scale = algo.get("reward_scale")
    require(is_number(scale) and scale > 0, f"algo.reward_scale={scale!r} must be a number > 0")
    require(algo.get("critic_loss") in ("l2", "l1", "smooth_l1"),
             f"algo.critic_loss={algo.get('critic_loss')!r} is unknown; valid: l2, l1, smooth_l1")
    for net in ("actor", "critic"):
        sizes = OmegaConf.to_container(algo[net].hidden_sizes) if algo[net].get("hidden_sizes") else None
        require(isinstance(sizes, list) and len(sizes) > 0 and all(is_int(h) and h > 0 for h in sizes),
                 f"algo.{net}.hidden_sizes={sizes!r} must be a non-empty list of positive integers")
        require(algo[net].get("activation") in ("tanh", "relu", "elu"),
                 f"algo.{net}.activation={algo[net].get('activation')!r} is unknown; valid: tanh, relu, elu")
    std = {k: algo.actor.get(k) for k in ("init_std", "min_std", "max_std")}
    require(all(is_number(v) for v in std.values()) and 0 < std["min_std"] <= std["init_std"] <= std["max_std"],
             f"algo.actor std bounds must satisfy 0 < min_std <= init_std <= max_std, got {std}")
    obs_clip = algo.obs_norm.get("clip")
    require(is_number(obs_clip) and obs_clip > 0, f"algo.obs_norm.clip={obs_clip!r} must be a number > 0")
    limit = algo.get("time_limit_s")
    require(limit is None or (is_number(limit) and limit > 0),
             f"algo.time_limit_s={limit!r} must be a number of seconds > 0 or null")
    threads = algo.get("torch_threads")
    require(threads is None or (is_int(threads) and threads > 0),
             f"algo.torch_threads={threads!r} must be an integer > 0 or null")
    workers = cfg.collector.get("num_workers", 1)
    require(is_int(workers) and workers > 0, f"collector.num_workers={workers!r} must be an integer > 0")

    episodes = cfg.budget.episodes
    require(episodes >= algo.episodes_per_iteration,
             f"budget.episodes={episodes} cannot hold one iteration of "
             f"algo.episodes_per_iteration={algo.episodes_per_iteration} episodes")
    env_steps = cfg.budget.env_steps
    require(env_steps is None or env_steps >= algo.mini_batch_size,
             f"budget.env_steps={env_steps} cannot hold one mini-batch of "
             f"algo.mini_batch_size={algo.mini_batch_size} transitions")


def build_actor(cfg: DictConfig, run: RunContext) -> tuple[GaussianActor, ObservationNormalizer]:
    """The Gaussian policy of ``cfg.algo.actor`` (Eq. 5) for the run's env, with its observation normaliser.

    Every network method builds its policy here, so PPO, the imitation of GPS and the hand-over of ``gps_ppo``
    and ``wnepo`` use one network class and one config block.
    """
    env = run.make_env()
    try:
        obs_dim = int(env.observation_spec["observation"].shape[-1])
        action_spec = env.action_spec
    finally:
        env.close()
    return actor_from_config(cfg.algo, obs_dim, int(action_spec.shape[-1]), action_spec=action_spec)


def actor_from_config(algo: DictConfig, obs_dim: int, action_dim: int,
                      action_spec=None) -> tuple[GaussianActor, ObservationNormalizer]:
    """:func:`build_actor`'s network for given sizes, without an env (e.g. ``scripts/imitation_fit.py``):
    ``algo.actor`` and ``algo.obs_norm.clip``."""
    normalizer = ObservationNormalizer(obs_dim, clip=float(algo.obs_norm.clip))
    actor = GaussianActor(
        obs_dim, action_dim, action_spec=action_spec, normalizer=normalizer,
        hidden_sizes=list(algo.actor.hidden_sizes), activation=algo.actor.activation,
        init_std=float(algo.actor.init_std), min_std=float(algo.actor.min_std), max_std=float(algo.actor.max_std))
    return actor, normalizer


class PPOAlgorithm(Algorithm):
    """PPO-clip with the Gaussian policy of Eq. 5; see the module docstring.

    Attributes:
        actor: the policy, a :class:`~wnepo.policies.GaussianActor`.
        critic: V(x), a TorchRL ``ValueOperator``.
        normalizer: the observation normaliser shared by both.
        loss: the ``ClipPPOLoss`` (log-prob key ``"action_log_prob"``).
        advantage: the ``GAE`` estimator.
        updates: the number of policy updates (iterations trained on) so far.
    """

    name = "ppo"

    def __init__(self, cfg: DictConfig, run: RunContext):
        super().__init__(cfg, run)
        algo = cfg.algo
        if algo.get("torch_threads"):
            # Process-wide: these networks are small, and intra-op threads only add synchronisation cost
            # (a 2-thread forward pass measured 13 ms against 0.06 ms on one thread on a busy 2-core machine).
            torch.set_num_threads(int(algo.torch_threads))
        self.actor, self.normalizer = build_actor(cfg, run)
        obs_dim = int(self.normalizer.mean.shape[-1])
        self.critic = make_critic(obs_dim, hidden_sizes=list(algo.critic.hidden_sizes),
                                  activation=algo.critic.activation, normalizer=self.normalizer)
        self.loss = self._make_loss()
        # The values are written by _estimate_advantage (skip_existing): GAE's own call would run the critic on
        # every observation twice. Vectorised GAE without vmap: 5x faster on a CPU (RESULTS.md, "PPO update").
        self.advantage = GAE(gamma=float(algo.gamma), lmbda=float(algo.gae_lambda), value_network=self.critic,
                             average_gae=False, vectorized=True, deactivate_vmap=True, skip_existing=True)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=float(algo.lr_actor),
                                                eps=float(algo.adam_eps))
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=float(algo.lr_critic),
                                                 eps=float(algo.adam_eps))
        self.updates = 0
        self._collector = None  # the collector while train() runs: its in-flight state is checkpointed
        self._collector_state: dict | None = None  # a checkpoint's collector state, restored by train()
        self.loss_faults = FaultCounter("non-finite PPO loss", run.max_consecutive_faults)

    @classmethod
    def validate_config(cls, cfg: DictConfig) -> None:
        validate_ppo_config(cfg)

    def _make_loss(self, **kwargs) -> ClipPPOLoss:
        algo = self.cfg.algo
        entropy_coeff = float(algo.entropy_coeff or 0.0)
        loss = ClipPPOLoss(self.actor, self.critic, clip_epsilon=float(algo.clip_epsilon),
                           entropy_bonus=entropy_coeff > 0, entropy_coeff=entropy_coeff or None,
                           critic_coeff=1.0, loss_critic_type=algo.critic_loss,
                           normalize_advantage=bool(algo.normalize_advantage), **kwargs)
        loss.set_keys(sample_log_prob=LOG_PROB_KEY, action="action")
        return loss

    # ----------------------------------------------------------------------------------------------------
    # collection

    def _make_collector(self):
        from wnepo.collectors import make_collector

        # collector.backend (local, process, ray) and collector.fast; the env factory is seeded so that the
        # carrier a collector takes at construction is reproducible
        seed = int(self.cfg.seed)
        collector = make_collector(OmegaConf.to_container(self.cfg.collector, resolve=True),
                                   self.run.env_factory(seed=seed), self.actor, seed=seed)
        # The collector reset its env when it was built, before the seed: without this reset the first
        # episode would start from an unseeded draw and runs with the same seed would differ.
        collector.reset()
        return collector

    def _min_iteration_steps(self) -> int:
        return max(int(self.cfg.algo.steps_per_iteration), int(self.cfg.algo.mini_batch_size))

    def train(self) -> None:
        """Collect, record and update until the recorder's budget is spent (see the module docstring)."""
        recorder = self.run.recorder
        time_limit = self.cfg.algo.get("time_limit_s")
        start = time.perf_counter()
        collector = continue_collection(self)
        chunks: list[TensorDictBase] = []
        steps = episodes = 0
        out_of_time = False
        try:
            for batch in collector:
                recorder.record_batch(batch)
                self._observe(batch)
                chunks.append(batch)
                steps += batch.numel()
                episodes += int(batch.get(("next", "done")).sum())
                out_of_time = time_limit is not None and time.perf_counter() - start >= float(time_limit)
                last = recorder.exhausted or out_of_time
                if last or (episodes >= int(self.cfg.algo.episodes_per_iteration)
                            and steps >= self._min_iteration_steps()):
                    if steps >= int(self.cfg.algo.mini_batch_size):
                        updates = self.updates
                        self._train_iteration(torch.cat(chunks, dim=-1))
                        collector.update_policy_weights_()
                        if self.updates > updates and not recorder.exhausted:
                            self._after_iteration()
                    chunks, steps, episodes = [], 0, 0
                    if not (last or recorder.exhausted):
                        self.run.boundary(self)
                if last or recorder.exhausted:  # _after_iteration may have spent the budget (wnepo's controllers)
                    break
        finally:
            self._collector = None
            collector.shutdown()
        self.run.summary["policy_updates"] = self.updates
        if time_limit is not None:
            self.run.summary["stopped_by_time_limit"] = bool(out_of_time)

    def _observe(self, batch: TensorDictBase) -> None:
        """Hook for every collected batch (WE-PPO stores it in its buffer)."""

    def _after_iteration(self) -> None:
        """Hook after each policy update that took place (WE-PPO skips one while its buffer holds less than a
        mini-batch), while budget remains: WNEPO's controllers add trajectories here."""

    # ----------------------------------------------------------------------------------------------------
    # update

    def _train_iteration(self, data: TensorDictBase) -> None:
        """One PPO update on an iteration's data ``[T]`` (or ``[workers, T]``), then the normaliser update."""
        self._anneal_learning_rates()
        totals: dict[str, float] = {"policy_std": float(data.get("scale").mean())} if "scale" in data.keys() else {}
        data = self._prepare(data)
        count = 0
        mini_batch = int(self.cfg.algo.mini_batch_size)
        for _ in range(int(self.cfg.algo.epochs)):
            self._estimate_advantage(data)
            flat = data.reshape(-1)
            order = torch.randperm(flat.shape[0])
            for start in range(0, flat.shape[0] - mini_batch + 1, mini_batch):
                out = self._step(flat[order[start:start + mini_batch]])
                if out is None:
                    continue
                for key in LOGGED_LOSS_KEYS:
                    if key in out.keys():
                        totals[key] = totals.get(key, 0.0) + float(out[key].detach().mean())
                count += 1
        self._after_update(data)
        self._log({k: v if k == "policy_std" else v / max(count, 1) for k, v in totals.items()})

    def _prepare(self, data: TensorDictBase, extra_keys=()) -> TensorDictBase:
        """A copy of the data with the loss's keys (and ``extra_keys``) only, the reward scaled by
        ``algo.reward_scale``."""
        keys = ["observation", "action", LOG_PROB_KEY, ("next", "observation"), ("next", "reward"),
                ("next", "done"), ("next", "terminated"), ("next", "truncated"), *extra_keys]
        data = data.select(*keys, strict=False).clone()
        scale = float(self.cfg.algo.reward_scale)
        if scale != 1.0:
            data.set(("next", "reward"), data.get(("next", "reward")) * scale)
        return data

    @torch.no_grad()
    def _estimate_advantage(self, data: TensorDictBase) -> None:
        """GAE with the current critic on ``[..., T]`` data: writes ``advantage``, ``value_target``,
        ``state_value`` and ``("next", "state_value")`` ``(..., T, 1)``."""
        self._write_values(data)
        self.advantage(data)

    def _write_values(self, data: TensorDictBase) -> None:
        """V(s_t) and V(s'_t) of the current critic on ``[..., T]`` data.

        Within an episode s'_t is s_{t+1}, so the critic runs on every observation once and on the next
        observation only where the time axis does not chain: at episode ends and at the last step. Data
        that do not chain there (checked) get the critic on every next observation.
        """
        observation = data.get("observation")
        next_observation = data.get(("next", "observation"))
        value = self.critic(data.select("observation")).get("state_value")
        ends = data.get(("next", "done")).squeeze(-1).clone()
        ends[..., -1] = True
        chains = ~ends[..., :-1]
        if torch.equal(next_observation[..., :-1, :][chains], observation[..., 1:, :][chains]):
            next_value = torch.roll(value, -1, dims=-2)
            next_value[ends] = self.critic(data.get("next")[ends].select("observation")).get("state_value")
        else:
            next_value = self.critic(data.get("next").select("observation")).get("state_value")
        data.set("state_value", value)
        data.set(("next", "state_value"), next_value)

    def _step(self, mini_batch: TensorDictBase) -> TensorDictBase | None:
        """One gradient step of both networks on a mini-batch with advantages; returns the loss outputs, or None
        when the loss was not finite and the step was skipped (:class:`~wnepo.faults.FaultCounter`)."""
        out = self.loss(mini_batch)
        total = out["loss_objective"] + out["loss_critic"]
        if "loss_entropy" in out.keys():
            total = total + out["loss_entropy"]
        if not self.loss_faults.record(bool(torch.isfinite(total)), f"update {self.updates + 1}"):
            return None
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.critic_optimizer.zero_grad(set_to_none=True)
        total.backward()
        max_norm = self.cfg.algo.max_grad_norm
        if max_norm:
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), float(max_norm))
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), float(max_norm))
        self.actor_optimizer.step()
        self.critic_optimizer.step()
        return out

    def _after_update(self, data: TensorDictBase) -> None:
        if bool(self.cfg.algo.obs_norm.enabled):
            self.normalizer.update(data.get("observation"))
        self.updates += 1

    def _anneal_learning_rates(self) -> None:
        """Linear decay to 0 over the budget when ``algo.anneal_lr`` (progress: the larger budget fraction)."""
        if not bool(self.cfg.algo.anneal_lr) or self.run.recorder is None:
            return
        recorder = self.run.recorder
        progress = recorder.episodes / recorder.max_episodes
        if recorder.max_env_steps:
            progress = max(progress, recorder.env_steps / recorder.max_env_steps)
        factor = max(1.0 - progress, 0.0)
        for optimizer, lr in ((self.actor_optimizer, self.cfg.algo.lr_actor),
                              (self.critic_optimizer, self.cfg.algo.lr_critic)):
            for group in optimizer.param_groups:
                group["lr"] = float(lr) * factor

    # ----------------------------------------------------------------------------------------------------
    # evaluation and checkpoints

    def evaluation_policy(self, trial: int):
        """The actor; under ``ExplorationType.DETERMINISTIC`` (the evaluation's) it plays ``clamp(μ(x))``."""
        return self.actor, {}

    def state_dict(self) -> dict:
        """Actor (with the normaliser's statistics), critic, both optimisers, the normaliser and counters; while
        :meth:`train` runs, also the collector's in-flight state (:mod:`wnepo.checkpoint.collector_state`)."""
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "obs_normalizer": self.normalizer.state_dict(), "updates": self.updates,
                "loss_faults": self.loss_faults.state_dict(),
                **({"collector": collector_state(self._collector)} if self._collector is not None else {})}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.normalizer.load_state_dict(state["obs_normalizer"])
        self.updates = int(state["updates"])
        self._collector_state = state.get("collector")
        if "loss_faults" in state:
            self.loss_faults.load_state_dict(state["loss_faults"])

"""The MPC expert's training episodes for a run: one env per condition, the expert, a per-condition episode
budget and an optional on-disk cache.

:class:`MPCEpisodeSource` is what ``algo=ilqg expert=mpc`` (:mod:`wnepo.algos.mpc_expert`) and the guided
methods with ``expert=mpc`` (:mod:`wnepo.gps.expert_imitation`) draw expert episodes from. Condition ``i``'s
env is ``run.make_env(seed_offset=1 + i, condition=i)`` in every method, so episode ``j`` of condition ``i``
is the same episode in all runs of one seed.

**Why a cache.** An MPC episode costs minutes of compute (``benchmarks/RESULTS.md``), and it does not depend
on anything a method learns: the planner sees the env's model and state, never the policy (the guided methods
imitate the expert; they do not change it). So the episode is a deterministic function of the env's state
before it (its random generator draws the initial pose and the contact), the expert's settings and noise
generator, the config and the code. ``expert.cache_dir`` keeps each computed episode under a key that hashes
exactly those (:func:`episode_key`), with the env's and the expert generator's state *after* it; a run that
finds its key restores both, so it continues exactly as if it had computed the episode (tested). Delete the
folder to recompute; a change to the planner's, its cost's, the env's or the episode loop's code, or to a
library version (:func:`code_hash`), changes every key.

``expert.episodes_per_condition`` (null: no limit) caps the expert episodes of a run per condition: the
methods stop asking for them there (``algo=ilqg``, ``gps`` and ``we_gps`` end training, ``wnepo`` and ``gps_ppo``
switch to their PPO phase with the reason ``"expert budget"``). ``expert.holdout_episodes`` of them, each
condition's last, are the guided methods' held-out set (:meth:`MPCEpisodeSource.held_out`): computed like the
others, never trained on.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import socket
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from wnepo.envs.runtime_state import capture_env_state, restore_env_state

log = logging.getLogger(__name__)

#: Keys of ``cfg.expert`` that say how much of the expert a run uses or how it is computed, not what an
#: episode is: the planner's ``threads`` only split its rollouts, and an episode is the same with any number
#: (tested), so machines with other core counts share a cache.
RUN_KEYS = ("cache_dir", "episodes_per_condition", "eval_trials", "holdout_episodes", "run_suffix", "threads")
#: The code an MPC episode depends on: whole modules (relative to the ``wnepo`` package) and, of a module
#: that holds more than the expert needs, the functions it uses. Their text is part of
#: every key, so that editing the planner, its cost, the env or the episode loop invalidates the cache while
#: editing a method does not.
CODE_FILES = ("control/mpc.py", "control/mpc_cost.py", "control/walking_cost.py", "control/biped_cost.py",
              "experts/mpc.py", "envs/factory.py", "envs/faults.py",
              "envs/registration.py", "envs/runtime_state.py", "envs/biped/domain.py", "envs/biped/model.py",
              "envs/biped/physics.py", "envs/biped/reset.py", "envs/biped/task.py")
CODE_OBJECTS = ("wnepo.experts.ilqg:pd_stance_controller",)
#: The libraries whose versions are part of every key.
LIBRARIES = ("mujoco", "dm_control", "numpy", "torch", "torchrl")


def code_hash() -> str:
    """SHA-256 over :data:`CODE_FILES`, the source of :data:`CODE_OBJECTS` and the versions of :data:`LIBRARIES`."""
    import importlib
    import importlib.metadata
    import inspect

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for name in LIBRARIES:
        _hash_value(h, (name, importlib.metadata.version(name.replace("_", "-"))))
    for name in CODE_FILES:
        _hash_value(h, (name, (root / name).read_bytes()))
    for name in CODE_OBJECTS:
        module, _, attribute = name.partition(":")
        _hash_value(h, (name, inspect.getsource(getattr(importlib.import_module(module), attribute))))
    return h.hexdigest()


def _hash_value(h, value: Any) -> None:
    """Feeds ``value`` to ``h`` with its type and length, so that distinct values never feed the same bytes
    (``[1, 23]`` and ``[12, 3]``, a list and a tuple)."""
    def frame(tag: str, payload: bytes) -> None:
        h.update(f"{tag}:{len(payload)}:".encode())
        h.update(payload)

    if isinstance(value, torch.Tensor):
        frame("tensor", str((value.dtype, tuple(value.shape))).encode())
        frame("data", value.detach().cpu().contiguous().numpy().tobytes())
    elif isinstance(value, dict):
        frame("dict", str(len(value)).encode())
        for k in sorted(value, key=str):
            frame("key", str(k).encode())
            _hash_value(h, value[k])
    elif isinstance(value, list | tuple):
        frame(type(value).__name__, str(len(value)).encode())
        for v in value:
            _hash_value(h, v)
    elif isinstance(value, bytes):
        frame("bytes", value)
    else:
        frame(type(value).__name__, repr(value).encode())


def episode_key(identity: dict, env_state: dict, expert_rng: dict, condition: int) -> str:
    """The cache key of the next episode: SHA-256 of the run's identity (:meth:`MPCEpisodeSource.identity`),
    the env's runtime state before the episode (:func:`~wnepo.envs.runtime_state.capture_env_state`), the
    expert's generator state and the condition."""
    h = hashlib.sha256()
    _hash_value(h, {"identity": identity, "env": env_state, "expert_rng": json.dumps(expert_rng, sort_keys=True),
                    "condition": int(condition)})
    return h.hexdigest()


class EpisodeCache:
    """A folder of ``KEY.pt`` files, each one computed MPC episode; written atomically (a uniquely named
    temporary file, then a rename), read with ``weights_only``. An unreadable or incomplete entry is a miss
    (recomputed and overwritten).

    :meth:`claim` serialises the computation of one key between processes on one machine (``fcntl.flock`` on
    ``KEY.lock``, released when the holder finishes or dies): parallel runs of one seed (``-m`` with
    ``n_jobs`` > 1) then compute each episode once, the others waiting for it. On a shared network folder the
    lock may not hold; the worst case is an episode computed twice (same result, the last rename wins).
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def get(self, key: str) -> dict | None:
        path = self.folder / f"{key}.pt"
        if not path.exists():
            return None
        try:
            entry = torch.load(path, weights_only=True)
            missing = [k for k in ENTRY_KEYS if k not in entry]
            if missing:
                raise KeyError(f"no {', '.join(missing)}")
            return entry
        except Exception as err:  # noqa: BLE001 - a damaged entry is recomputed
            log.warning("MPC episode cache: %s is unreadable (%s); recomputing", path, err)
            return None

    def put(self, key: str, entry: dict) -> None:
        path = self.folder / f"{key}.pt"
        tmp = path.with_name(f".{key}.{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
        try:
            torch.save(entry, tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    @contextlib.contextmanager
    def claim(self, key: str):
        """Holds ``KEY.lock`` exclusively for the block (waits while another process holds it)."""
        with open(self.folder / f"{key}.lock", "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)


#: What a cache entry holds (an entry without one of them is a miss).
ENTRY_KEYS = ("episode", "steps", "report", "env_after", "expert_rng_after")


class MPCEpisodeSource:
    """The MPC expert's episodes of a run (module docstring).

    Args:
        env: the run's ``env`` group as plain data (``name``, ``options``).
        expert: the ``expert`` group (the MPC expert's settings, ``episodes_per_condition``, ``cache_dir``).
        num_conditions: the fixed initial conditions (``algo.num_conditions``).
        seed: the run's seed (the expert's noise).
        run: the run context (its ``make_env``).

    Attributes:
        envs: one env per condition.
        expert: the :class:`~wnepo.control.mpc.MPCExpert`.
        horizon: control steps per episode.
        counts: expert episodes run so far, per condition.
        computed, cached: how many of them were computed here and how many came from the cache.
    """

    def __init__(self, env: Mapping[str, Any], expert: Mapping[str, Any], num_conditions: int, seed: int, run):
        from wnepo.experts.mpc import biped_expert, settings_from_config

        self.env_group, self.expert_group = dict(env), dict(expert)
        self.settings, self.shaping, self.walking, init = settings_from_config(self.expert_group)
        self.init = (float(init["kp"]), float(init["kd"]))
        self.num_conditions = int(num_conditions)
        self.env_extra = {"num_conditions": self.num_conditions} if self.num_conditions > 4 else {}
        self.envs = [run.make_env(seed_offset=1 + i, condition=i, **self.env_extra)
                     for i in range(self.num_conditions)]
        self.horizon = int(round(self.envs[0].base_env._env._step_limit))
        self.expert = biped_expert(self.env_group["name"], self.settings, self.shaping, env_options=run.env_options,
                                   kp=self.init[0], kd=self.init[1], seed=int(seed), walking=self.walking)
        limit = self.expert_group.get("episodes_per_condition")
        self.limit = None if limit is None else int(limit)
        self.holdout = int(self.expert_group.get("holdout_episodes") or 0)
        if self.holdout and (self.limit is None or self.holdout >= self.limit):
            raise ValueError(f"expert.holdout_episodes={self.holdout} needs expert.episodes_per_condition above it "
                             f"(got {self.limit})")
        #: A condition's episodes from this index on are held out (None: none is).
        self.holdout_start = self.limit - self.holdout if self.holdout else None
        folder = self.expert_group.get("cache_dir")
        self.cache = EpisodeCache(folder) if folder else None
        self.counts = [0] * self.num_conditions
        self.computed = 0
        self.cached = 0
        self._identity = None

    def identity(self) -> dict:
        """What, besides the env's and the expert's state, an episode depends on: the env group, the expert
        group without :data:`RUN_KEYS`, the number of conditions and the code."""
        if self._identity is None:
            expert = {k: v for k, v in self.expert_group.items() if k not in RUN_KEYS}
            self._identity = {"env": self.env_group, "expert": expert,
                              "num_conditions": self.num_conditions, "code": code_hash()}
        return self._identity

    def budget_left(self, condition: int | None = None) -> bool:
        """Whether condition ``condition`` (None: every condition) may run another expert episode."""
        if self.limit is None:
            return True
        conditions = range(self.num_conditions) if condition is None else [condition]
        return all(self.counts[c] < self.limit for c in conditions)

    def held_out(self, condition: int) -> bool:
        """Whether condition ``condition``'s next episode is one of its last ``expert.holdout_episodes`` (of
        ``expert.episodes_per_condition``): held out from training."""
        return self.holdout_start is not None and self.counts[condition] >= self.holdout_start

    def next_episode(self, condition: int):
        """Condition ``condition``'s next expert episode: ``(episode, report, from_cache)``.

        ``episode`` has ``env.rollout``'s layout (``[L]``) plus ``expert_K (L, dU, dX)``, ``expert_k (L, dU)``,
        ``expert_cov (L, dU, dU)``; ``report`` is its :class:`~wnepo.experts.mpc.EpisodeReport` (the
        compute time is the one measured when it was computed).
        """
        from wnepo.experts.mpc import run_episode

        if not self.budget_left(condition):
            raise RuntimeError(f"condition {condition} has run its expert.episodes_per_condition={self.limit} "
                               f"episodes")
        env = self.envs[condition]
        if self.cache is None:
            episode, report = run_episode(env, self.expert, self.horizon)
        else:
            key = episode_key(self.identity(), capture_env_state(env), self.expert.rng.bit_generator.state,
                              condition)
            with self.cache.claim(key):
                entry = self.cache.get(key)
                hit = None if entry is None else self._read_entry(entry)
                if hit is not None:
                    restore_env_state(env, entry["env_after"])
                    self.expert.rng.bit_generator.state = json.loads(entry["expert_rng_after"])
                    self.counts[condition] += 1
                    self.cached += 1
                    return (*hit, True)
                episode, report = run_episode(env, self.expert, self.horizon)
                self.cache.put(key, {"episode": episode.to_dict(), "steps": int(episode.shape[0]),
                                     "report": json.dumps(report.as_dict()), "env_after": capture_env_state(env),
                                     "expert_rng_after": json.dumps(self.expert.rng.bit_generator.state)})
        self.counts[condition] += 1
        self.computed += 1
        return episode, report, False

    @staticmethod
    def _read_entry(entry: dict):
        """``(episode, report)`` of a cache entry, or None (logged) when it does not parse; nothing is changed
        before it has parsed."""
        from wnepo.experts.mpc import EpisodeReport

        try:
            episode = TensorDict.from_dict(entry["episode"], batch_size=[int(entry["steps"])])
            json.loads(entry["expert_rng_after"])
            return episode, EpisodeReport(**json.loads(entry["report"]))
        except (TypeError, ValueError, KeyError, RuntimeError) as err:
            log.warning("MPC episode cache: an entry does not parse (%s); recomputing", err)
            return None

    def state_dict(self) -> dict:
        """The per-condition counts (and how many were computed and cached), the expert's generator and every
        env's runtime state."""
        return {"counts": torch.tensor(self.counts), "expert_rng": json.dumps(self.expert.rng.bit_generator.state),
                "origin": torch.tensor([self.computed, self.cached]),
                "envs": [capture_env_state(env) for env in self.envs]}

    def load_state_dict(self, state: dict) -> None:
        self.counts = [int(v) for v in state["counts"]]
        self.computed, self.cached = (int(v) for v in state["origin"])
        self.expert.rng.bit_generator.state = json.loads(state["expert_rng"])
        if len(state["envs"]) != len(self.envs):
            raise ValueError(f"the checkpoint holds {len(state['envs'])} expert envs, this run has {len(self.envs)}")
        for env, env_state in zip(self.envs, state["envs"], strict=True):
            restore_env_state(env, env_state)

    def summary(self) -> dict:
        """``results.json``'s record of the expert: its name, the episodes per condition and their origin."""
        start = self.holdout_start
        held_out = 0 if start is None else sum(max(0, n - start) for n in self.counts)
        return {"expert": "mpc", "expert_episodes": sum(self.counts), "expert_episodes_computed": self.computed,
                "expert_episodes_cached": self.cached, "expert_episodes_held_out": held_out}


#: Eigenvalues of a recorded C_t below this share of its largest are raised to it (:func:`expert_covariance`).
COVARIANCE_FLOOR = 1e-6


def expert_covariance(episode: TensorDictBase) -> torch.Tensor:
    """The recorded C_t ``(L, dU, dU)`` as positive-definite float64 matrices: symmetrised, eigenvalues raised to
    at least :data:`COVARIANCE_FLOOR` × the largest. C_t = Q̃_uu⁻¹ is stored in float32 and can be ill-conditioned
    (condition numbers of 1e5 and more were seen), so its rounded copy may have tiny or negative eigenvalues that
    would make C_t⁻¹ meaningless; float32 resolves about 1e-7 of the largest eigenvalue, the floor is above it."""
    cov = episode.get("expert_cov").to(torch.float64)
    evals, evecs = torch.linalg.eigh(0.5 * (cov + cov.transpose(-1, -2)))
    floor = evals.amax(-1, keepdim=True).clamp_min(1e-300) * COVARIANCE_FLOOR
    evals = torch.maximum(evals, floor)
    return evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)


def expert_targets(episode: TensorDictBase, low: float = -1.0,
                   high: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eq. 25's targets and precisions of an expert episode's steps, λ = 0 (module docstring of
    :mod:`wnepo.gps.expert_imitation`): ``μ_t = clamp(K_t x_t + k_t, low, high)`` ``(L, dU)`` and ``C_t⁻¹``
    ``(L, dU, dU)``, float32, from the recorded laws at the recorded states; and the C_t they use ``(L, dU, dU)``
    float64 (of :func:`expert_covariance`).

    The clamp: the recorded law is affine about the plan it came from, and between replans its mean at the
    actual state can leave the action box (measured: up to 5.4 on a dimension); the env executes the clamped
    action, which is the expert's behaviour and what a clamped policy can reproduce. With no noise the target
    is the executed action."""
    K = episode.get("expert_K").to(torch.float64)
    k = episode.get("expert_k").to(torch.float64)
    x = episode.get("state").to(torch.float64)
    mean = ((K @ x.unsqueeze(-1)).squeeze(-1) + k).clamp(low, high)
    cov = expert_covariance(episode)
    precision = torch.linalg.inv(cov)
    return mean.to(torch.float32), (0.5 * (precision + precision.transpose(-1, -2))).to(torch.float32), cov


def controller_from_episode(episode: TensorDictBase, points: int):
    """The walk's executed laws as a :class:`~wnepo.control.LinearGaussianController` of ``points`` rows (rows
    after the last executed step repeat it), as :meth:`MPCExpert.controller` builds it but from the episode's
    float32 copy of the laws (float64 tensors of float32 values; C_t made positive definite by
    :func:`expert_covariance`), so that a cached episode gives the same controller as a computed one."""
    from wnepo.control import LinearGaussianController

    n = int(episode.shape[0])
    if points < n:
        raise ValueError(f"points={points} must be >= the {n} executed steps")
    idx = torch.tensor([min(i, n - 1) for i in range(max(points, n))])
    K, k = (episode.get(f"expert_{name}").to(torch.float64)[idx] for name in ("K", "k"))
    return LinearGaussianController(K, k, expert_covariance(episode)[idx])


__all__ = ["CODE_FILES", "CODE_OBJECTS", "COVARIANCE_FLOOR", "LIBRARIES", "EpisodeCache", "MPCEpisodeSource",
           "code_hash", "controller_from_episode", "episode_key", "expert_covariance", "expert_targets"]

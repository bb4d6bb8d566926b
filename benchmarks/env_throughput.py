"""Control steps per second of the biped: raw dm_control loops against the collection pipeline.

Every figure is a ratio to a raw baseline measured in the same run, the measurements interleaved and
repeated (``--repeats``, medians), so that the load of a shared machine hits them alike. The raw baseline is
a plain dm_control loop on the same env (``wnepo.envs.biped.walk``, the default physics timestep), resets
included, evaluating the same policy object per step:

* network policy: the 29→64→64→6 tanh MLP on ``torch.as_tensor(observation)`` (the pipeline runs the same
  MLP as a ``TensorDictModule``);
* linear-Gaussian controller: iLQG's PD stance controller (T = 400; the config's kp 3, kd 0.1, std 0.1)
  called on a TensorDict holding ``state`` and ``step_count``, M episodes of up to T steps on a pinned
  condition, ended by falls.

Headline figures (``wnepo.collectors``):

* ``collect_vs_raw_1worker``: ``FastCollector`` with one env (``collector.backend=local``) over one raw loop;
* ``collect_vs_raw_2workers``: ``ProcessCollector`` with two workers (``collector.backend=process``) over two
  raw loops running at once in two processes (both as total steps over wall time);
* ``controller_vs_raw``: ``controller_rollouts`` (the iLQG rollouts, ``local``) over the raw controller loop.

For comparison, TorchRL's plain path (``collector.fast=false``): ``Collector`` with one env,
``MultiSyncCollector`` with two workers, and ``env.rollout`` of the controller (``torchrl_*_vs_raw``).

Usage: ``python benchmarks/env_throughput.py [--quick] [--steps N] [--repeats R]``; the last line printed
is JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import time

import numpy as np
import torch
from torch import nn

POLICY_HIDDEN = 64
HORIZON = 400


def make_mlp(obs_dim: int = 29, act_dim: int = 6) -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(obs_dim, POLICY_HIDDEN), nn.Tanh(), nn.Linear(POLICY_HIDDEN, POLICY_HIDDEN),
                         nn.Tanh(), nn.Linear(POLICY_HIDDEN, act_dim), nn.Tanh())


def _mlp_policy():
    from tensordict.nn import TensorDictModule

    return TensorDictModule(make_mlp(), in_keys=["observation"], out_keys=["action"])


# ------------------------------------------------------------------------------------------ raw loops


def raw_loop(steps: int, seed: int = 0) -> float:
    """Steps per second of a plain dm_control loop on the biped with the MLP per step."""
    torch.set_num_threads(1)
    from wnepo.envs import biped

    env = biped.walk(random=seed)
    mlp = make_mlp()
    ts = env.reset()
    start = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            obs = torch.as_tensor(ts.observation["observation"], dtype=torch.float32)
            ts = env.step(mlp(obs).numpy())
            if ts.last():
                ts = env.reset()
    return steps / (time.perf_counter() - start)


def _raw_worker(args):
    steps, seed, barrier = args
    raw_loop(50, seed)  # imports and first steps
    barrier.wait()
    raw_loop(steps, seed)
    return time.perf_counter()


def raw_pair(steps: int) -> float:
    """Two raw loops at once in two processes: 2·steps over the wall time from their common start."""
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        barrier = manager.Barrier(3)
        with ctx.Pool(2) as pool:
            result = pool.map_async(_raw_worker, [(steps, 0, barrier), (steps, 1, barrier)])
            barrier.wait()
            start = time.perf_counter()
            ends = result.get()
    return 2 * steps / (max(ends) - start)


def _controller(env, seed=0):
    from wnepo.envs.runtime_state import dm_env_of
    from wnepo.experts.ilqg import pd_stance_controller

    x0 = env.reset()["state"].to(torch.float64)
    return pd_stance_controller(dm_env_of(env).physics.model.ptr, x0, HORIZON + 1, 3.0, 0.1, 0.1,
                                action_spec=env.action_spec, generator=torch.Generator().manual_seed(seed))


def raw_controller_loop(env, ctrl, episodes: int) -> float:
    """The controller evaluated per step on the dm_control env under ``env``; steps per second."""
    from tensordict import TensorDict

    from wnepo.envs.runtime_state import dm_env_of

    dm_env = dm_env_of(env)
    steps = 0
    start = time.perf_counter()
    with torch.no_grad():
        for _ in range(episodes):
            ts = dm_env.reset()
            for t in range(HORIZON):
                x = torch.as_tensor(ts.observation["state"], dtype=torch.float32)
                td = TensorDict(state=x, step_count=torch.tensor([t]), batch_size=[])
                ts = dm_env.step(ctrl(td)["action"].numpy().astype(np.float64))
                steps += 1
                if ts.last():
                    break
    return steps / (time.perf_counter() - start)


# ------------------------------------------------------------------------------------------ pipelines


def _timed_batches(collector, steps: int) -> float:
    """Frames per second over enough batches for ``steps`` frames, after one warm-up batch."""
    it = iter(collector)
    next(it)
    collected = 0
    start = time.perf_counter()
    while collected < steps:
        collected += next(it).numel()
    return collected / (time.perf_counter() - start)


def fast_rate(steps: int, workers: int) -> float:
    from wnepo.algos.base import EnvFactory
    from wnepo.collectors import FastCollector, ProcessCollector

    factory = EnvFactory("biped", {"seed": 0})
    if workers == 1:
        collector = FastCollector(factory, _mlp_policy(), frames_per_batch=HORIZON)
    else:
        collector = ProcessCollector(factory, _mlp_policy(), num_workers=workers, frames_per_batch=HORIZON * workers)
    collector.set_seed(0)
    try:
        return _timed_batches(collector, steps)
    finally:
        collector.shutdown()


def torchrl_rate(steps: int, workers: int) -> float:
    from torchrl.collectors import Collector, MultiSyncCollector

    from wnepo.algos.base import EnvFactory

    factory = EnvFactory("biped", {"seed": 0})
    if workers == 1:
        collector = Collector(factory, _mlp_policy(), frames_per_batch=HORIZON, total_frames=-1,
                              auto_register_policy_transforms=False)
    else:
        collector = MultiSyncCollector([factory] * workers, _mlp_policy(), frames_per_batch=HORIZON * workers,
                                       total_frames=-1, cat_results="stack")
    collector.set_seed(0)
    try:
        return _timed_batches(collector, steps)
    finally:
        collector.shutdown()


def controller_rates(episodes: int) -> dict:
    """Raw loop, fast rollouts and TorchRL's env.rollout of the same controller on the same env."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from wnepo.collectors import controller_rollouts
    from wnepo.envs import make_env

    env = make_env("biped", seed=1, condition=0)
    ctrl = _controller(env)
    out = {"controller_raw": raw_controller_loop(env, ctrl, episodes)}
    for name, fast in (("controller_fast", True), ("controller_torchrl", False)):
        with set_exploration_type(ExplorationType.RANDOM):
            start = time.perf_counter()
            eps = controller_rollouts([env], [ctrl], episodes, HORIZON, fast=fast)
            out[name] = sum(e.numel() for e in eps[0]) / (time.perf_counter() - start)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a run under a minute")
    parser.add_argument("--steps", type=int, default=None, help="steps per measurement (default 2000, quick 800)")
    parser.add_argument("--repeats", type=int, default=None, help="interleaved repeats (default 3, quick 1)")
    parser.add_argument("--episodes", type=int, default=None, help="controller episodes M (default 5, quick 2)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    steps = args.steps or (800 if args.quick else 2000)
    repeats = args.repeats or (1 if args.quick else 3)
    episodes = args.episodes or (2 if args.quick else 5)

    runs: dict[str, list[float]] = {}
    for _ in range(repeats):
        for name, fn in (("raw_1", lambda: raw_loop(steps)), ("fast_1", lambda: fast_rate(steps, 1)),
                         ("raw_2", lambda: raw_pair(steps)), ("fast_2", lambda: fast_rate(steps, 2)),
                         ("torchrl_1", lambda: torchrl_rate(steps, 1)), ("torchrl_2", lambda: torchrl_rate(steps, 2))):
            runs.setdefault(name, []).append(fn())
        for name, value in controller_rates(episodes).items():
            runs.setdefault(name, []).append(value)
    med = {k: statistics.median(v) for k, v in runs.items()}
    results = {
        "steps": steps, "repeats": repeats, "controller_episodes": episodes,
        "raw_mlp_steps_per_s": med["raw_1"],
        "fast_1worker_steps_per_s": med["fast_1"],
        "raw_mlp_2procs_steps_per_s": med["raw_2"],
        "fast_2workers_steps_per_s": med["fast_2"],
        "torchrl_collector_steps_per_s": med["torchrl_1"],
        "torchrl_multisync_2workers_steps_per_s": med["torchrl_2"],
        "controller_raw_steps_per_s": med["controller_raw"],
        "controller_fast_steps_per_s": med["controller_fast"],
        "controller_torchrl_steps_per_s": med["controller_torchrl"],
        "collect_vs_raw_1worker": med["fast_1"] / med["raw_1"],
        "collect_vs_raw_2workers": med["fast_2"] / med["raw_2"],
        "controller_vs_raw": med["controller_fast"] / med["controller_raw"],
        "torchrl_collect_vs_raw_1worker": med["torchrl_1"] / med["raw_1"],
        "torchrl_collect_vs_raw_2workers": med["torchrl_2"] / med["raw_2"],
        "torchrl_controller_vs_raw": med["controller_torchrl"] / med["controller_raw"],
    }
    for key, value in results.items():
        print(f"{key:42s} {value:12.3f}" if isinstance(value, float) else f"{key:42s} {value}")
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in results.items()}))


if __name__ == "__main__":
    main()

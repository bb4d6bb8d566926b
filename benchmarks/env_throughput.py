"""Control steps per second of the biped: raw dm_control against the TorchRL pipeline.

Every figure is a ratio to a raw baseline measured in the same run (machines here are noisy):

* ``raw``: a plain dm_control loop on the same env and physics timestep (``env.step`` with a fixed random
  action sequence, resets included);
* ``raw_mlp``: the same loop with the small MLP policy evaluated per step on the observation (the baseline
  for the collector figures, which run the same policy);
* ``torchrl_env``: ``make_env("biped").rollout`` with random actions;
* ``collector_mlp``: ``Collector`` with the MLP policy, one env;
* ``multisync_mlp_2workers``: ``MultiSyncCollector`` with one env per worker, two workers, against two raw
  MLP loops running at once in two processes.

Usage: ``python benchmarks/env_throughput.py [--quick] [--steps N]``; the last line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time

import numpy as np
import torch
from torch import nn

POLICY_HIDDEN = 64


def make_mlp(obs_dim: int = 29, act_dim: int = 6) -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(obs_dim, POLICY_HIDDEN), nn.Tanh(), nn.Linear(POLICY_HIDDEN, POLICY_HIDDEN),
                         nn.Tanh(), nn.Linear(POLICY_HIDDEN, act_dim), nn.Tanh())


def raw_loop(steps: int, with_mlp: bool, seed: int = 0) -> float:
    """Steps per second of a plain dm_control loop on the biped."""
    torch.set_num_threads(1)
    from wnepo.envs import biped

    env = biped.walk(random=seed)
    mlp = make_mlp() if with_mlp else None
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(1024, 6))
    ts = env.reset()
    start = time.perf_counter()
    with torch.no_grad():
        for i in range(steps):
            if mlp is not None:
                obs = torch.as_tensor(ts.observation["observation"], dtype=torch.float32)
                action = mlp(obs).numpy()
            else:
                action = actions[i % len(actions)]
            ts = env.step(action)
            if ts.last():
                ts = env.reset()
    return steps / (time.perf_counter() - start)


def _raw_worker(args):
    steps, seed = args
    return raw_loop(steps, with_mlp=True, seed=seed)


def torchrl_rollout(steps: int) -> float:
    from wnepo.envs import make_env

    env = make_env("biped", seed=0)
    env.rollout(50, break_when_any_done=False)
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return steps / (time.perf_counter() - start)


def _mlp_policy():
    from tensordict.nn import TensorDictModule

    return TensorDictModule(make_mlp(), in_keys=["observation"], out_keys=["action"])


def collector_rate(steps: int, workers: int) -> float:
    from torchrl.collectors import Collector, MultiSyncCollector

    from wnepo.algos import EnvFactory

    factory = EnvFactory("biped", {})
    frames_per_batch = 400 * workers
    total = max(steps // frames_per_batch, 1) * frames_per_batch + frames_per_batch
    if workers == 1:
        collector = Collector(factory, _mlp_policy(), frames_per_batch=frames_per_batch, total_frames=total)
    else:
        collector = MultiSyncCollector([factory] * workers, _mlp_policy(), frames_per_batch=frames_per_batch,
                                       total_frames=total, cat_results="stack")
    collector.set_seed(0)
    collected = 0
    start = None
    for batch in collector:  # the first batch is warm-up (process start, first compile)
        if start is None:
            start = time.perf_counter()
            continue
        collected += batch.numel()
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return collected / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a run under a minute")
    parser.add_argument("--steps", type=int, default=None, help="steps per measurement")
    args = parser.parse_args()
    steps = args.steps or (2000 if args.quick else 8000)

    results = {"steps": steps}
    results["raw_steps_per_s"] = raw_loop(steps, with_mlp=False)
    results["raw_mlp_steps_per_s"] = raw_loop(steps, with_mlp=True)
    results["torchrl_env_steps_per_s"] = torchrl_rollout(steps)
    results["collector_mlp_steps_per_s"] = collector_rate(steps, workers=1)
    results["multisync_mlp_2workers_steps_per_s"] = collector_rate(steps, workers=2)
    with mp.get_context("spawn").Pool(2) as pool:
        # Each process times its own loop (after its imports); the loops overlap, so the rates add up.
        results["raw_mlp_2procs_steps_per_s"] = sum(pool.map(_raw_worker, [(steps, 0), (steps, 1)]))

    raw, raw_mlp = results["raw_steps_per_s"], results["raw_mlp_steps_per_s"]
    results["torchrl_env_vs_raw"] = results["torchrl_env_steps_per_s"] / raw
    results["collect_vs_raw_1worker"] = results["collector_mlp_steps_per_s"] / raw_mlp
    results["collect_vs_raw_2workers"] = (results["multisync_mlp_2workers_steps_per_s"]
                                          / results["raw_mlp_2procs_steps_per_s"])
    for key, value in results.items():
        print(f"{key:40s} {value:12.3f}" if isinstance(value, float) else f"{key:40s} {value}")
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in results.items()}))


if __name__ == "__main__":
    main()

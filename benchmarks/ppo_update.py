"""Share of one PPO iteration spent in the update, at the paper's sizes (the walking issue's speed target).

One iteration as ``PPOAlgorithm.train`` runs it with ``+experiment=paper env=biped_mathworks algo=ppo``
(networks 300 → 400, mini-batch 500, 10 epochs, GAE recomputed every epoch): collecting
``algo.steps_per_iteration`` = 4096 steps (11 batches of 400 on the fast collector), then
``_train_iteration`` on them. Iterations are repeated (``--repeats``, medians); the figure to read is
``update_share`` = update / (collection + update), a ratio measured within the run, so the load of a shared
machine hits both parts alike. ``gae_ms`` is one ``_estimate_advantage`` call on the iteration's data.

Usage: ``python benchmarks/ppo_update.py [--repeats N]``; the last line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def build():
    from hydra import compose, initialize_config_module

    from wnepo.algos import build_algorithm

    overrides = ["algo=ppo", "+experiment=paper", "env=biped_mathworks", "logger.backend=none", "progress=false"]
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    return build_algorithm(cfg, Path(tempfile.mkdtemp()), None)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    import torch

    algo = build()
    batches = -(-int(algo.cfg.algo.steps_per_iteration) // int(algo.cfg.collector.frames_per_batch))
    collector = algo._make_collector()
    stream = iter(collector)
    rows = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        data = torch.cat([next(stream) for _ in range(batches)], dim=-1)
        collected = time.perf_counter()
        prepared = algo._prepare(data)
        gae_start = time.perf_counter()
        algo._estimate_advantage(prepared)
        gae_ms = 1e3 * (time.perf_counter() - gae_start)
        update_start = time.perf_counter()
        algo._train_iteration(data)
        updated = time.perf_counter()
        collector.update_policy_weights_()
        rows.append({"collect_s": collected - start, "update_s": updated - update_start, "gae_ms": gae_ms,
                     "update_share": (updated - update_start) / (collected - start + updated - update_start)})
    collector.shutdown()
    result = {key: statistics.median(row[key] for row in rows) for key in rows[0]}
    result["steps"] = int(data.numel())
    print(f"| collect s | update s | GAE ms | update share |\n|---:|---:|---:|---:|\n"
          f"| {result['collect_s']:.2f} | {result['update_s']:.2f} | {result['gae_ms']:.0f} | "
          f"{result['update_share']:.2f} |")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()

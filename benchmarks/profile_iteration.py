"""cProfile of one training iteration: PPO (collection of 11 batches of 400 steps, then the update) or iLQG (the second
iteration of 4 conditions × 5 rollouts, T = 400, fitted dynamics, J = 1).

``--plain`` runs TorchRL's plain collection path (``collector.fast=false``: ``Collector`` /
``env.rollout``) instead of :mod:`wnepo.collectors`; ``--compare`` profiles both in this process, one after
the other, and reports the wall-time ratio plain / fast. Prints the top entries by internal time, then one
JSON line with the wall times.

Usage: ``python benchmarks/profile_iteration.py {ppo,ilqg} [--quick] [--plain | --compare] [--top N] [--out DIR]``
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import tempfile
import time
from pathlib import Path


def _compose(overrides, plain: bool):
    from hydra import compose, initialize_config_module

    base = ["logger.backend=none", "progress=false", "video=false", *overrides]
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=base)
        if "fast" in cfg.collector:  # a tree from before wnepo.collectors has only the plain path
            cfg = compose("config", overrides=[*base, f"collector.fast={str(not plain).lower()}"])
    return cfg


def ppo_iteration(plain: bool, profiler: cProfile.Profile, quick: bool = False) -> float:
    """One PPO iteration as ``PPOAlgorithm.train`` runs it: build the collector, collect 11 batches of 400
    steps (``algo.steps_per_iteration`` = 4096; quick: 5), one update of 10 epochs; wall seconds."""
    import torch

    from wnepo.algos import build_algorithm

    cfg = _compose(["algo=ppo"], plain)
    algo = build_algorithm(cfg, Path(tempfile.mkdtemp()), None)
    batches = 5 if quick else -(-int(cfg.algo.steps_per_iteration) // int(cfg.collector.frames_per_batch))
    start = time.perf_counter()
    profiler.enable()
    collector = algo._make_collector()
    it = iter(collector)
    data = torch.cat([next(it) for _ in range(batches)], dim=-1)
    algo._train_iteration(data)
    collector.shutdown()
    profiler.disable()
    return time.perf_counter() - start


def ilqg_iteration(plain: bool, profiler: cProfile.Profile, quick: bool = False) -> float:
    """The second iLQG iteration (the first fits the GMM prior from scratch; quick: 2 conditions); wall
    seconds."""
    from wnepo.algos import RunContext
    from wnepo.algos.ilqg import ControllerSetup

    cfg = _compose(["algo=ilqg", *(["algo.num_conditions=2"] if quick else [])], plain)
    setup = ControllerSetup.from_config(cfg, RunContext(cfg=cfg, run_dir=Path(tempfile.mkdtemp()), recorder=None))
    setup.trainer.step(setup.envs, deterministic_envs=setup.deterministic_envs)
    start = time.perf_counter()
    profiler.enable()
    entry = setup.trainer.step(setup.envs, deterministic_envs=setup.deterministic_envs)
    profiler.disable()
    wall = time.perf_counter() - start
    print(f"rollout_s={entry.rollout_s:.2f} fit_s={entry.fit_s:.2f} lqr_s={entry.lqr_s:.2f} total_s={wall:.2f}")
    return wall


def profile(algo: str, plain: bool, top: int, out: Path | None, quick: bool = False) -> float:
    profiler = cProfile.Profile()
    wall = (ppo_iteration if algo == "ppo" else ilqg_iteration)(plain, profiler, quick)
    label = f"{algo}_{'plain' if plain else 'fast'}"
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(out / f"{label}.prof")
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    print(f"== {label}: {wall:.2f} s\n" + text.getvalue().split("\n\n", 1)[-1])
    return wall


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("algo", choices=("ppo", "ilqg"))
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--plain", action="store_true", help="TorchRL's plain collection path")
    mode.add_argument("--compare", action="store_true", help="plain, then fast, in this process")
    parser.add_argument("--quick", action="store_true", help="a smaller iteration (under a minute)")
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--out", type=Path, default=None, help="write the .prof files here")
    args = parser.parse_args(argv)
    out = {"algo": args.algo}
    modes = (True, False) if args.compare else (bool(args.plain),)
    for plain in modes:
        out[f"{'plain' if plain else 'fast'}_s"] = round(profile(args.algo, plain, args.top, args.out, args.quick), 3)
    if args.compare:
        out["plain_over_fast"] = round(out["plain_s"] / out["fast_s"], 3)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

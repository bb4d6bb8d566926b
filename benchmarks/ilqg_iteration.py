"""Wall-time split of one iLQG iteration on the biped: rollouts against dynamics fit and LQR.

The default ``algo=ilqg`` configuration (4 conditions × 5 samples, J = 1 LQR update, T = 400, fitted dynamics
with the GMM prior, one noise-free rollout per condition) runs ``--iterations`` iterations of
``ILQGTrainer.step``; each reports

* ``rollout_s``: the 20 training rollouts (``collector.backend``, fast path unless ``--plain``);
* ``fit_s``: GMM prior update, per-step dynamics fit, dead-step handling and cost quadratisation;
* ``lqr_s``: the KL-constrained LQR update with its η search and the Laplace estimates;
* ``total_s``: the whole ``step`` (also the noise-free rollouts and the per-condition summaries).

``fit_lqr_share`` = (fit_s + lqr_s) / total_s, the median over the iterations after the first (the first
fits with an empty prior). Beside it, ``numpy_lqr_step_s`` / ``torch_lqr_step_s``: one LQR update at the
same size by ``benchmarks/lqr_speed.py``'s plain-numpy baseline (cbfinn/gps's ``TrajOptLQRPython``) and by
``wnepo.control.lqr_step`` (``lqr_s`` covers four such updates, one per condition).

``--quick`` runs 2 iterations of 2 conditions. ``--em-iterations N`` caps the EM iterations of every GMM
prior update at N (the default config allows 100, and a warm start from the previous iteration's mixture
typically takes 25-60 at the biped's size): the GMM prior update is most of the fit's time, and this shows
what a cap would buy (it is not a config key).

``--profile FILE`` writes a cProfile of the iterations and prints its top entries.

Usage: ``python benchmarks/ilqg_iteration.py [--quick] [--iterations K] [--plain] [--em-iterations N]
[--profile FILE] [OVERRIDES...]``; the last line printed is JSON.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path


def build(overrides):
    from hydra import compose, initialize_config_module

    from wnepo.algos import RunContext
    from wnepo.algos.ilqg import ControllerSetup

    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=["algo=ilqg", "logger.backend=none", *overrides])
    run = RunContext(cfg=cfg, run_dir=Path(tempfile.mkdtemp()), recorder=None)
    return ControllerSetup.from_config(cfg, run)


def lqr_baseline() -> dict:
    sys.path.insert(0, str(Path(__file__).parent))
    import lqr_speed

    out = lqr_speed.main(["--quick", "--repeats", "1"])
    return {"numpy_lqr_step_s": out["numpy_step_s"], "torch_lqr_step_s": out["torch_step_s"]}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 iterations of 2 conditions (under a minute)")
    parser.add_argument("--iterations", type=int, default=None, help="default 4, quick 2")
    parser.add_argument("--plain", action="store_true", help="TorchRL's env.rollout (collector.fast=false)")
    parser.add_argument("--em-iterations", type=int, default=None, help="cap on the GMM prior's EM iterations")
    parser.add_argument("--profile", default=None, help="write a cProfile of the iterations here")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. collector.backend=process")
    args = parser.parse_args(argv)
    iterations = args.iterations or (2 if args.quick else 4)
    overrides = list(args.overrides) + (["collector.fast=false"] if args.plain else [])
    if args.quick:
        overrides.append("algo.num_conditions=2")
    setup = build(overrides)
    trainer = setup.trainer
    if args.em_iterations is not None:
        for c in trainer.conditions:
            c.prior = dataclasses.replace(c.prior, max_iterations=int(args.em_iterations))
    rows = []
    profiler = cProfile.Profile() if args.profile else None
    for _ in range(iterations):
        start = time.perf_counter()
        if profiler is not None:
            profiler.enable()
        entry = trainer.step(setup.envs, deterministic_envs=setup.deterministic_envs)
        if profiler is not None:
            profiler.disable()
        total = time.perf_counter() - start
        row = {"rollout_s": entry.rollout_s, "fit_s": entry.fit_s, "lqr_s": entry.lqr_s, "total_s": total,
               "steps": sum(c.steps for c in entry.conditions) * trainer.settings.samples_per_condition}
        row["fit_lqr_share"] = (entry.fit_s + entry.lqr_s) / total
        rows.append(row)
        print(" ".join(f"{k}={v:.3f}" for k, v in row.items()), flush=True)
    later = rows[1:] or rows
    out = {"iterations": iterations, "plain": bool(args.plain), "em_iterations": args.em_iterations,
           "overrides": overrides}
    for key in ("rollout_s", "fit_s", "lqr_s", "total_s", "fit_lqr_share"):
        out[key] = round(statistics.median(r[key] for r in later), 4)
    out["rollout_steps_per_s"] = round(statistics.median(r["steps"] / r["rollout_s"] for r in later), 1)
    out.update(lqr_baseline())
    if profiler is not None:
        profiler.dump_stats(args.profile)
        pstats.Stats(args.profile).sort_stats("cumulative").print_stats(25)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

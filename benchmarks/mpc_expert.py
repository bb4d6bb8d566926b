"""The MPC expert on the biped: distance, falls, plain return (Eq. 26), shaped cost and compute per episode.

``python benchmarks/mpc_expert.py [--episodes 10] [--steps 400] [--quick] [--set key=value ...]`` runs
``--episodes`` episodes of the receding-horizon iLQG expert (``conf/expert/mpc.yaml``'s settings, overridden by
``--set horizon=40 --set shaping.posture=1 ...``) on the biped with randomised contact (the env's default
``contact_noise``, one env seeded ``--seed`` whose every reset draws new contact parameters and a new initial
pose), the planner on the nominal model. ``--quick`` runs 2 episodes of 20 steps with a small plan (H = 10,
1 iteration, 10 planner substeps), under a minute. Per episode it prints one line; the figures come last as
one JSON line: means and per-episode lists of distance (m), falls, plain return, shaped cost, compute seconds
per episode (wall time of the whole episode, env steps included) and per control step. ``--out FILE`` also
writes the experts issue's record: ``{"env", "settings", "load_average", "episodes": [{"distance_m", "fell",
"steps", "compute_s", "planner_substeps", ...}, ...]}`` (``compute_s`` the episode's wall time with the
planner's threads, ``planner_substeps`` the physics steps its planning simulated, ``load_average`` the mean of
the 1-minute load average at the episodes' ends), e.g. into ``benchmarks/results/experts/mpc_expert_ENV.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from omegaconf import OmegaConf

from wnepo.envs import make_env
from wnepo.experts.mpc import biped_expert, run_episode, settings_from_config

CONF = Path(__file__).resolve().parents[1] / "conf" / "expert" / "mpc.yaml"
QUICK = ["horizon=10", "iterations=1", "planner_substeps=10", "replan_every=2"]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--steps", type=int, default=400, help="control steps per episode (400 = 10 s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env", default="biped")
    parser.add_argument("--quick", action="store_true", help="2 episodes of 20 steps with a small plan")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a key of conf/expert/mpc.yaml (OmegaConf dotlist)")
    parser.add_argument("--out", type=Path, default=None, help="also write the per-episode record (JSON) here")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes, args.steps = min(args.episodes, 2), min(args.steps, 20)
        args.set = QUICK + args.set
    cfg = OmegaConf.merge(OmegaConf.load(CONF), OmegaConf.from_dotlist(args.set))
    settings, shaping, walking, init = settings_from_config(OmegaConf.to_container(cfg, resolve=True))
    expert = biped_expert(args.env, settings, shaping, kp=float(init["kp"]), kd=float(init["kd"]), seed=args.seed,
                          walking=walking)
    env = make_env(args.env, seed=args.seed)
    reports, loads = [], []
    for i in range(args.episodes):
        _, report = run_episode(env, expert, args.steps)
        reports.append(report)
        loads.append(os.getloadavg()[0])
        print(f"episode {i}: {json.dumps(report.as_dict())}", flush=True)
    env.close()
    n = len(reports)

    def mean(name):
        return sum(float(getattr(r, name)) for r in reports) / n

    out = {
        "benchmark": "mpc_expert", "env": args.env, "episodes": n, "steps": args.steps, "seed": args.seed,
        "settings": OmegaConf.to_container(cfg, resolve=True), "cpu_count": os.cpu_count(),
        "load_avg": os.getloadavg()[0], "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "distance_m_mean": mean("distance_m"), "falls": sum(r.fell for r in reports),
        "return_mean": mean("returns"), "shaped_cost_mean": mean("shaped_cost"), "plain_cost_mean": mean("plain_cost"),
        "steps_mean": mean("steps"), "compute_s_per_episode": mean("compute_s"),
        "compute_s_per_step": sum(r.compute_s for r in reports) / max(sum(r.steps for r in reports), 1),
        "distance_m": [r.distance_m for r in reports], "fell": [r.fell for r in reports],
        "returns": [r.returns for r in reports], "compute_s": [r.compute_s for r in reports],
        "episode_steps": [r.steps for r in reports],
    }
    print(json.dumps(out))
    if args.out is not None:
        record = {
            "env": args.env, "seed": args.seed, "steps_per_episode": args.steps,
            "settings": out["settings"], "load_average": sum(loads) / n, "cpu_count": out["cpu_count"],
            "time": out["time"], "distance_m_mean": out["distance_m_mean"], "falls": out["falls"],
            "compute_s_mean": out["compute_s_per_episode"],
            "episodes": [{"distance_m": r.distance_m, "fell": r.fell, "steps": r.steps, "compute_s": r.compute_s,
                          "planner_substeps": r.substeps, "return": r.returns, "replans": r.replans,
                          "accepted_share": r.accepted_share, "saturated_share": r.saturated_share,
                          "mean_action_change": r.mean_action_change, "load_average": load}
                         for r, load in zip(reports, loads, strict=True)],
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])

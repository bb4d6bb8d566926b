"""How well can the policy network fit the MPC expert's recorded laws? A diagnostic of Eq. 25 on cached episodes.

Reads the expert episodes of an MPC episode cache (``expert.cache_dir`` of a run with ``expert=mpc``), holds a
few whole episodes out, and fits a fresh policy mean (the guided methods' network and regression as ``algo=gps``
configures them: ``algo.actor``, ``algo.obs_norm``, ``algo.badmm``'s Adam and mini-batch; ``--override`` changes
them) to the rest, as the policy step of
:class:`~wnepo.gps.expert_imitation.ExpertImitationTrainer` does: targets μ^p_t = clamp(K_t x_t + k_t), weights
from C_t⁻¹ by ``algo.badmm.imitation_weights`` (:func:`~wnepo.gps.imitation.loss_precisions`). For each
weighting, number of training episodes and number of epochs it prints the training and held-out RMSE
(unweighted, normalised action units, the policy's mean clamped to the action box as the env executes it),
and the spread of tr C_t⁻¹ that Eq. 25 weights by.

Which episodes are held out is drawn by ``--seed``; the cache does not record an episode's condition, so this is
not the run's "last episodes of each condition" split, only the same number of whole unseen episodes.

Usage::

    python scripts/imitation_fit.py outputs/mpc_cache --holdout 4 --train-episodes 4,8,16 --epochs 30,100 \\
        --out benchmarks/results/experts/imitation_fit.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from wnepo.algos.ppo import actor_from_config
from wnepo.experts.mpc_source import EpisodeCache, expert_targets
from wnepo.gps.imitation import IMITATION_WEIGHTS, rmse
from wnepo.gps.trainer import fit_policy, policy_step_state, settings_from_config


def load_episodes(folder: Path) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """``(observation (L, dO), μ^p (L, dU), C⁻¹ (L, dU, dU))`` of every cache entry that holds recorded laws,
    in file-name order (:meth:`~wnepo.experts.mpc_source.EpisodeCache.get` reads them; it skips, with a
    warning, what it cannot)."""
    cache = EpisodeCache(folder)
    out = []
    for path in sorted(folder.glob("*.pt")):
        entry = cache.get(path.stem)
        if entry is None:
            continue
        episode = TensorDict.from_dict(entry["episode"], batch_size=[int(entry["steps"])])
        if "expert_K" not in episode.keys():
            continue
        mean, precision, _ = expert_targets(episode)
        out.append((episode.get("observation").to(torch.float32), mean, precision))
    return out


def step_chatter(targets: list[torch.Tensor]) -> float:
    """RMSE of each μ^p_t ``(L, dU)`` against the mean of its neighbours μ^p_{t−1} and μ^p_{t+1}, over every
    interior step: the step-to-step alternation of the expert's actions. Over one 25 ms step the state moves
    little, so a policy that is a smooth function of the observation cannot follow this part of the law; it
    is a rough floor for the imitation RMSE."""
    mid = torch.cat([m[1:-1] for m in targets if m.shape[0] > 2])
    around = torch.cat([0.5 * (m[:-2] + m[2:]) for m in targets if m.shape[0] > 2])
    return rmse(around, mid)


def gps_config(overrides: list[str]):
    """The config of ``algo=gps`` with ``overrides``: the network (``algo.actor``, ``algo.obs_norm``) and the
    regression (``algo.badmm``, ``faults.max_consecutive``) that the guided methods' policy step uses."""
    from wnepo.schema import compose_packaged

    return compose_packaged(["algo=gps", *overrides])


def fit(train, held, weighting: str, epochs: int, *, clip: float, seed: int, cfg) -> dict:
    """One policy step as the guided methods take it (:func:`~wnepo.gps.trainer.fit_policy`, its optimiser from
    :func:`~wnepo.gps.trainer.policy_step_state`) on a fresh network of ``cfg.algo``, ``epochs`` long."""
    algo = cfg.algo
    obs, target, precision = (torch.cat([ep[i] for ep in train]) for i in range(3))
    settings = dataclasses.replace(settings_from_config(algo), policy_epochs=epochs, imitation_weights=weighting,
                                   precision_clip=clip)
    torch.manual_seed(seed)
    actor, normalizer = actor_from_config(algo, obs.shape[1], target.shape[1])
    normalizer.update(obs)
    _, optimizer, generator, faults = policy_step_state(settings, actor, obs.shape[1], seed,
                                                          int(cfg.faults.max_consecutive))
    fit_policy(actor, optimizer, obs, target, precision, settings, generator=generator, faults=faults)
    with torch.no_grad():
        train_rmse = rmse(actor.mean(obs).clamp(-1, 1), target)
        held_obs, held_target = torch.cat([ep[0] for ep in held]), torch.cat([ep[1] for ep in held])
        held_rmse = rmse(actor.mean(held_obs).clamp(-1, 1), held_target)
    return {"weighting": weighting, "train_episodes": len(train), "train_steps": int(obs.shape[0]),
            "epochs": epochs, "train_rmse": round(train_rmse, 4), "holdout_rmse": round(held_rmse, 4)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("cache", type=Path, help="an MPC episode cache folder (expert.cache_dir)")
    parser.add_argument("--holdout", type=int, default=4, help="whole episodes held out (default 4)")
    parser.add_argument("--train-episodes", default="all", help="comma-separated training-set sizes, or 'all'")
    parser.add_argument("--epochs", default="30,100", help="comma-separated epoch counts (default 30,100)")
    parser.add_argument("--weights", default=",".join(IMITATION_WEIGHTS),
                        help=f"comma-separated weightings of {IMITATION_WEIGHTS}")
    parser.add_argument("--clip", type=float, default=None,
                        help="'clipped''s cap (default: algo.badmm.precision_clip of the config)")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a Hydra override of the algo=gps config the network and regression are read from, "
                             "e.g. algo.badmm.policy_lr=3e-4 (repeatable)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="also write the table and the precision spread as JSON")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    if not args.cache.is_dir():
        parser.error(f"{args.cache} is not a folder")
    episodes = load_episodes(args.cache)
    if len(episodes) <= args.holdout or args.holdout < 1:
        parser.error(f"{args.cache} holds {len(episodes)} expert episodes with recorded laws: need more than "
                     f"--holdout={args.holdout} (>= 1)")
    weights = args.weights.split(",")
    unknown = [w for w in weights if w not in IMITATION_WEIGHTS]
    if unknown:
        parser.error(f"--weights: unknown {unknown}; valid: {', '.join(IMITATION_WEIGHTS)}")
    cfg = gps_config(args.override)
    algo = cfg.algo
    clip = args.clip if args.clip is not None else float(algo.badmm.precision_clip)
    network = {"hidden_sizes": list(algo.actor.hidden_sizes), "activation": str(algo.actor.activation),
               "policy_lr": float(algo.badmm.policy_lr), "policy_batch_size": int(algo.badmm.policy_batch_size)}
    order = torch.randperm(len(episodes), generator=torch.Generator().manual_seed(args.seed)).tolist()
    held = [episodes[i] for i in order[:args.holdout]]
    pool = [episodes[i] for i in order[args.holdout:]]
    sizes = [len(pool)] if args.train_episodes == "all" else [int(s) for s in args.train_episodes.split(",")]
    if any(not 0 < s <= len(pool) for s in sizes):
        parser.error(f"--train-episodes must lie in 1..{len(pool)}, got {args.train_episodes}")

    trace = torch.cat([ep[2].diagonal(dim1=-2, dim2=-1).sum(-1) for ep in pool]).to(torch.float64)
    quantiles = [0.0, 0.1, 0.5, 0.9, 0.99, 1.0]
    spread = dict(zip([f"q{int(q * 100)}" for q in quantiles],
                      torch.quantile(trace, torch.tensor(quantiles, dtype=torch.float64)).tolist(), strict=True))
    top = trace.sort(descending=True).values
    spread["loss_share_of_top_1pct"] = float(top[:max(1, len(top) // 100)].sum() / top.sum())
    held_target = torch.cat([ep[1] for ep in held])
    pool_target = torch.cat([ep[1] for ep in pool])
    null = rmse(pool_target.mean(0).expand_as(held_target), held_target)
    print(f"{len(episodes)} expert episodes; {args.holdout} held out ({held_target.shape[0]} steps); "
          f"predicting the training mean gives a held-out RMSE of {null:.3f}")
    print("tr C_t^-1 over the training steps: " + ", ".join(f"{k} {v:.3g}" for k, v in spread.items()))
    chatter = step_chatter([ep[1] for ep in episodes])
    print(f"the expert's chatter (RMSE of mu_t against the mean of mu_t-1 and mu_t+1): {chatter:.3f}")
    print(f"{'weighting':10s} {'episodes':>8s} {'epochs':>6s} {'train RMSE':>10s} {'held-out RMSE':>13s}")
    rows = []
    for weighting in weights:
        for size in sizes:
            for epochs in (int(e) for e in args.epochs.split(",")):
                row = fit(pool[:size], held, weighting, epochs, clip=clip, seed=args.seed, cfg=cfg)
                rows.append(row)
                print(f"{weighting:10s} {size:8d} {epochs:6d} {row['train_rmse']:10.3f} {row['holdout_rmse']:13.3f}",
                      flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"episodes": len(episodes), "holdout_episodes": args.holdout,
                                        "seed": args.seed, "clip": clip, "network": network,
                                        "null_holdout_rmse": round(null, 4),
                                        "step_chatter": round(chatter, 4),
                                        "precision_trace": spread, "fits": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

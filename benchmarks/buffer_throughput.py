"""Extend and sample throughput of the weighted trajectory buffer against TorchRL baselines.

Compared, at several numbers of stored transitions, in one process and one run:

* ``weighted``: :func:`wnepo.buffers.weighted_replay_buffer` with its default layout, bounded by the
  trajectory count: ``capacity = size // 300`` trajectories (Eq. 6 favours long episodes, which
  average about 300 steps among the kept ones, so about ``size`` transitions are stored),
  ``max_trajectory_length=400``, transition sampler.
* ``weighted_budget``: the same buffer bounded by transitions instead: ``capacity = size // 20``,
  ``max_transitions = size`` (the storage is exactly full, so free rows are scattered).

  In both, every new trajectory scores higher than the stored ones (rewards drift upwards), so every
  extend of a full buffer evicts: the worst case for writes.
* ``fifo``: TorchRL ``TensorDictReplayBuffer(LazyTensorStorage(size), RandomSampler())`` with its
  default round-robin writer: the reference of the ratios.
* ``max_value``: TorchRL ``TensorDictMaxValueWriter`` with one storage item per trajectory (the
  wrapped-trajectory workaround: each trajectory padded to 400 steps, ranked by its reward sum,
  ``size // 300`` items, as many trajectories as the weighted buffer keeps). Its extend
  includes cutting the batch into padded trajectories; pieces of trajectories split across batches
  are stored as they are (no carry-over, which favours it). Its sample draws ``batch`` items through
  the buffer API and keeps one real step of each.

Batches mimic collector output: ``--frames-per-batch`` transitions holding biped-like episodes of
20 to 400 steps (falls), with observation (29 floats), action (6), action log-prob, reward, done /
terminated / truncated, step count and collector trajectory ids, plus their ``next`` counterparts.

Timings are medians over interleaved repetitions (the buffers take turns, so machine load hits them
alike). The figures are printed last as one JSON line.

    python benchmarks/buffer_throughput.py            # full run
    python benchmarks/buffer_throughput.py --quick    # under a minute
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictMaxValueWriter, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler

from wnepo.buffers import weighted_replay_buffer

OBS_DIM = 29
ACTION_DIM = 6
MIN_EPISODE, MAX_EPISODE = 20, 400
# Eq. 6 favours long episodes (R and T grow with length), so the kept ones average about 300 steps.
MEAN_KEPT_EPISODE = 300
SIZES = (10**3, 10**4, 10**5, 10**6)


class EpisodeStream:
    """Endless flat stream of biped-like transitions, cut into batches like a collector's output."""

    def __init__(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)
        self.next_traj_id = 0
        self.left_in_episode = 0
        self.step_in_episode = 0
        self.reward_offset = 0.0

    def _episode_plan(self, frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectory id and step count of each of the next ``frames`` steps."""
        ids, steps = [], []
        produced = 0
        while produced < frames:
            if self.left_in_episode == 0:
                length = int(torch.randint(MIN_EPISODE, MAX_EPISODE + 1, (1,), generator=self.generator))
                self.left_in_episode, self.step_in_episode = length, 0
                self.next_traj_id += 1
            take = min(self.left_in_episode, frames - produced)
            ids.append(torch.full((take,), self.next_traj_id))
            steps.append(torch.arange(self.step_in_episode, self.step_in_episode + take))
            self.left_in_episode -= take
            self.step_in_episode += take
            produced += take
        return torch.cat(ids), torch.cat(steps)

    def batch(self, frames: int) -> TensorDict:
        traj_ids, steps = self._episode_plan(frames)
        end = torch.zeros(frames, 1, dtype=torch.bool)
        end[:-1, 0] = traj_ids[1:] != traj_ids[:-1]
        end[-1, 0] = self.left_in_episode == 0
        falls = end & (torch.rand(frames, 1, generator=self.generator) < 0.8)
        self.reward_offset += 1.0
        not_end = torch.zeros_like(end)

        def uniform(*shape):
            return torch.rand(*shape, generator=self.generator)

        return TensorDict(
            {
                "observation": uniform(frames, OBS_DIM),
                "action": uniform(frames, ACTION_DIM) * 2 - 1,
                "action_log_prob": uniform(frames),
                "done": not_end.clone(),
                "terminated": not_end.clone(),
                "truncated": not_end.clone(),
                "step_count": steps.unsqueeze(-1),
                ("collector", "traj_ids"): traj_ids,
                ("next", "observation"): uniform(frames, OBS_DIM),
                ("next", "reward"): uniform(frames, 1) + self.reward_offset,
                ("next", "done"): end,
                ("next", "terminated"): falls,
                ("next", "truncated"): end & ~falls,
                ("next", "step_count"): steps.unsqueeze(-1) + 1,
            },
            [frames],
        )


def wrap_trajectories(batch: TensorDict) -> TensorDict:
    """Cuts a flat batch into trajectories padded to MAX_EPISODE steps: one item each, with a score."""
    frames = batch.shape[0]
    ids = batch["collector", "traj_ids"]
    starts = torch.ones(frames, dtype=torch.bool)
    starts[1:] = ids[1:] != ids[:-1]
    first = starts.nonzero().squeeze(-1)
    lengths = torch.diff(first, append=torch.tensor([frames]))
    offsets = torch.arange(MAX_EPISODE)
    rows = (first.unsqueeze(1) + offsets).clamp_max(frames - 1)
    mask = offsets < lengths.unsqueeze(1)
    items = batch[rows.reshape(-1)].reshape(first.shape[0], MAX_EPISODE)
    items.set("mask", mask)
    score = (batch["next", "reward"].reshape(-1) * 1.0).split(lengths.tolist())
    return TensorDict(
        {"trajectory": items, "score": torch.stack([s.sum() for s in score])}, [first.shape[0]]
    )


class Contender:
    def __init__(self, name: str, buffer, extend, sample) -> None:
        self.name, self.buffer = name, buffer
        self._extend, self._sample = extend, sample
        self.extend_times: list[float] = []
        self.sample_times: list[float] = []

    def extend(self, batch: TensorDict) -> None:
        start = time.perf_counter()
        self._extend(self.buffer, batch)
        self.extend_times.append(time.perf_counter() - start)

    def sample(self, batch_size: int) -> None:
        start = time.perf_counter()
        self._sample(self.buffer, batch_size)
        self.sample_times.append(time.perf_counter() - start)


def _extend_plain(buffer, batch):
    buffer.extend(batch)


def _sample_plain(buffer, batch_size):
    return buffer.sample(batch_size)


def _extend_wrapped(buffer, batch):
    buffer.extend(wrap_trajectories(batch))


def _sample_wrapped(buffer, batch_size):
    items = buffer.sample(batch_size)["trajectory"]
    lengths = items["mask"].sum(-1)
    steps = (torch.rand(batch_size) * lengths).long()
    return items[torch.arange(batch_size), steps]


def make_contenders(size: int) -> list[Contender]:
    weighted = weighted_replay_buffer(max(size // MEAN_KEPT_EPISODE, 1), max_trajectory_length=MAX_EPISODE)
    weighted_budget = weighted_replay_buffer(size // MIN_EPISODE, max_transitions=size)
    fifo = TensorDictReplayBuffer(storage=LazyTensorStorage(size), sampler=RandomSampler())
    max_value = TensorDictReplayBuffer(
        storage=LazyTensorStorage(max(size // MEAN_KEPT_EPISODE, 1)),
        writer=TensorDictMaxValueWriter(rank_key="score"),
        sampler=RandomSampler(),
    )
    return [
        Contender("fifo", fifo, _extend_plain, _sample_plain),
        Contender("weighted", weighted, _extend_plain, _sample_plain),
        Contender("weighted_budget", weighted_budget, _extend_plain, _sample_plain),
        Contender("max_value", max_value, _extend_wrapped, _sample_wrapped),
    ]


def prefill(contenders: list[Contender], stream: EpisodeStream, size: int, chunk: int) -> None:
    """Writes about twice the capacity, so that every buffer is full and evicting."""
    written = 0
    while written < 2 * size + 2 * MAX_EPISODE:
        batch = stream.batch(min(chunk, max(size, 2 * MAX_EPISODE)))
        for contender in contenders:
            contender._extend(contender.buffer, batch)
        written += batch.shape[0]


def measure_size(size: int, args, stream: EpisodeStream) -> dict:
    contenders = make_contenders(size)
    prefill(contenders, stream, size, chunk=50_000)
    batches = [stream.batch(args.frames_per_batch) for _ in range(args.extends)]
    for batch in batches:
        for contender in contenders:  # interleaved: each buffer gets the same batches in turn
            contender.extend(batch)
    for contender in contenders:
        contender.sample(args.batch_size)  # warm-up (builds the samplers' caches)
        contender.sample_times.clear()
    for _ in range(args.samples):
        for contender in contenders:
            contender.sample(args.batch_size)
    result = {"size": size}
    for contender in contenders:
        extend = statistics.median(contender.extend_times)
        sample = statistics.median(contender.sample_times)
        result[contender.name] = {
            "extend_ms": extend * 1e3,
            "sample_ms": sample * 1e3,
            "extend_transitions_per_s": args.frames_per_batch / extend,
            "sample_transitions_per_s": args.batch_size / sample,
            "stored_transitions": _stored_transitions(contender),
        }
    fifo = result["fifo"]
    for name in ("weighted", "weighted_budget", "max_value"):
        result[name]["extend_ratio_vs_fifo"] = fifo["extend_ms"] / result[name]["extend_ms"]
        result[name]["sample_ratio_vs_fifo"] = fifo["sample_ms"] / result[name]["sample_ms"]
    return result


def _stored_transitions(contender: Contender) -> int:
    if contender.name == "max_value":
        storage = contender.buffer.storage
        return int(storage[: len(storage)]["trajectory", "mask"].sum())
    return len(contender.buffer)


def _rounded(value):
    if isinstance(value, float):
        return round(value, 4)
    if isinstance(value, dict):
        return {key: _rounded(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_rounded(item) for item in value]
    return value


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (under a minute)")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="stored transitions")
    parser.add_argument("--frames-per-batch", type=int, default=1000, help="transitions per extend")
    parser.add_argument("--batch-size", type=int, default=500, help="transitions per sample (paper: 500)")
    parser.add_argument("--extends", type=int, default=None, help="timed extends per buffer and size")
    parser.add_argument("--samples", type=int, default=None, help="timed samples per buffer and size")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.extends is None:
        args.extends = 30 if args.quick else 60
    if args.samples is None:
        args.samples = 120 if args.quick else 300
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    stream = EpisodeStream(args.seed)
    started = time.perf_counter()
    rows = []
    for size in args.sizes:
        row = measure_size(size, args, stream)
        rows.append(row)
        ratios = " | ".join(
            f"{name}/fifo extend {row[name]['extend_ratio_vs_fifo']:.2f}x "
            f"sample {row[name]['sample_ratio_vs_fifo']:.2f}x"
            for name in ("weighted", "weighted_budget", "max_value")
        )
        print(f"size {size:>8}: {ratios} | fifo extend {row['fifo']['extend_ms']:.2f} ms", flush=True)
    summary = {
        "benchmark": "buffer_throughput",
        "quick": args.quick,
        "frames_per_batch": args.frames_per_batch,
        "batch_size": args.batch_size,
        "extends": args.extends,
        "samples": args.samples,
        "threads": args.threads,
        "torch": torch.__version__,
        "machine": platform.machine(),
        "seconds": round(time.perf_counter() - started, 1),
        "results": rows,
    }
    by_size = {row["size"]: row for row in rows}
    summary["targets"] = {}
    for name in ("weighted", "weighted_budget"):
        target = {
            "extend_ratio_min": min(row[name]["extend_ratio_vs_fifo"] for row in rows),
            "sample_ratio_min": min(row[name]["sample_ratio_vs_fifo"] for row in rows),
        }
        if min(by_size) != max(by_size):
            target["extend_cost_largest_over_smallest"] = (
                by_size[max(by_size)][name]["extend_ms"] / by_size[min(by_size)][name]["extend_ms"]
            )
        target["met"] = bool(
            target["extend_ratio_min"] >= 0.5
            and target["sample_ratio_min"] >= 0.9
            and target.get("extend_cost_largest_over_smallest", 1.0) <= 2.0
        )
        summary["targets"][name] = target
    print(json.dumps(_rounded(summary)))
    return summary


if __name__ == "__main__":
    main()

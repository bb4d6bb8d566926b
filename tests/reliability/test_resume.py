"""A run killed (SIGKILL) or stopped (SIGTERM) after a checkpoint and resumed ends exactly as an uninterrupted
run: the same ``results.json`` and ``curve.csv``, no episode lost or counted twice (deterministic mode)."""

from __future__ import annotations

import signal
import time

import pytest
import torch

from tests.reliability._runs import KILL_AT, METHOD_ARGS, episodes_in, train


@pytest.fixture(scope="module")
def reference_runs(tmp_path_factory):
    """Uninterrupted runs, one per method, made on first use."""
    runs = {}

    def get(algo):
        if algo not in runs:
            run_dir = tmp_path_factory.mktemp(f"reference_{algo}")
            done = train(run_dir, algo)
            assert done.returncode == 0, done.stderr[-3000:]
            runs[algo] = run_dir
        return runs[algo]

    return get


def assert_same_run(resumed, reference):
    assert (resumed / "results.json").read_bytes() == (reference / "results.json").read_bytes()
    assert (resumed / "curve.csv").read_bytes() == (reference / "curve.csv").read_bytes()
    # the checkpoints fall where the uninterrupted run's fell
    names = sorted(p.name for p in (resumed / "checkpoints").glob("ckpt_*.pt"))
    assert names == sorted(p.name for p in (reference / "checkpoints").glob("ckpt_*.pt"))
    episodes = episodes_in(resumed / "curve.csv")
    assert episodes == list(range(1, len(episodes) + 1)), "an episode was lost or counted twice"


def kill_and_resume(tmp_path, algo):
    run_dir = tmp_path / "run"
    killed = train(run_dir, algo, f"debug.sigkill_at_episode={KILL_AT}")
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    checkpoints = sorted((run_dir / "checkpoints").glob("ckpt_*.pt"))
    assert checkpoints, "the run was killed before its first periodic checkpoint"
    newest = torch.load(checkpoints[-1], weights_only=True)
    # killed in the middle of an iteration: episodes were recorded after the newest checkpoint
    assert newest["recorder"]["episodes"] < KILL_AT == len(episodes_in(run_dir / "curve.csv"))
    hydra_record = (run_dir / ".hydra" / "overrides.yaml").read_text()
    resumed = train(run_dir, algo, "resume=true")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    # Hydra rewrote .hydra/ for the resuming command; the run's own record is put back
    assert (run_dir / ".hydra" / "overrides.yaml").read_text() == hydra_record
    expected = f"resumed from checkpoints/{checkpoints[-1].name} (episode {newest['recorder']['episodes']}"
    assert expected in resumed.stderr
    return run_dir


def test_wnepo_killed_then_resumed_ends_as_an_uninterrupted_run(tmp_path, reference_runs):
    assert_same_run(kill_and_resume(tmp_path, "wnepo"), reference_runs("wnepo"))


def test_td3_killed_then_resumed_ends_as_an_uninterrupted_run(tmp_path, reference_runs):
    """The off-policy loop: buffer, target networks, optimisers and each env's exploration noise resume."""
    assert_same_run(kill_and_resume(tmp_path, "td3"), reference_runs("td3"))


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(set(METHOD_ARGS) - {"wnepo", "td3"}))
def test_every_method_killed_then_resumed_ends_as_an_uninterrupted_run(tmp_path, reference_runs, algo):
    assert_same_run(kill_and_resume(tmp_path, algo), reference_runs(algo))


def test_a_corrupted_checkpoint_is_reported_and_the_previous_one_used_by_resume_path(tmp_path, reference_runs):
    run_dir = tmp_path / "run"
    killed = train(run_dir, "wnepo", f"debug.sigkill_at_episode={KILL_AT}")
    assert killed.returncode == -signal.SIGKILL
    newest, previous = sorted((run_dir / "checkpoints").glob("ckpt_*.pt"))[::-1][:2]
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # a truncated write
    # resume=PATH: the run continues in PATH whatever the command's own run directory
    resumed = train(tmp_path / "elsewhere", "wnepo", f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"{newest.name} is truncated or damaged" in resumed.stderr
    assert f"resumed from checkpoints/{previous.name}" in resumed.stderr
    assert_same_run(run_dir, reference_runs("wnepo"))


def test_sigterm_stops_at_the_next_boundary_after_a_checkpoint_and_resumes(tmp_path, reference_runs):
    run_dir = tmp_path / "run"
    proc = train(run_dir, "wnepo", wait=False)
    deadline = time.monotonic() + 300
    while not list((run_dir / "checkpoints").glob("ckpt_*.pt")) and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 143, stderr[-3000:]
    assert "SIGTERM received" in stderr and "continue with resume=true" in stderr
    resumed = train(run_dir, "wnepo", "resume=true")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert_same_run(run_dir, reference_runs("wnepo"))


def test_resume_without_a_checkpoint_is_one_clear_line(tmp_path):
    done = train(tmp_path / "empty", "wnepo", "resume=true")
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1].startswith("wnepo-train: no checkpoint to resume from")
    assert "Traceback" not in done.stderr


MPC_ARGS = ("expert=mpc", "algo.num_conditions=2", "expert.horizon=3", "expert.iterations=1",
            "expert.planner_substeps=2", "expert.threads=1")


@pytest.mark.slow
def test_the_mpc_expert_killed_then_resumed_ends_as_an_uninterrupted_run(tmp_path):
    reference = tmp_path / "reference"
    done = train(reference, "ilqg", *MPC_ARGS)
    assert done.returncode == 0, done.stderr[-3000:]
    run_dir = tmp_path / "run"
    killed = train(run_dir, "ilqg", *MPC_ARGS, f"debug.sigkill_at_episode={KILL_AT - 1}")
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    resumed = train(run_dir, "ilqg", *MPC_ARGS, "resume=true")
    assert resumed.returncode == 0 and "resumed from checkpoints/ckpt_" in resumed.stderr, resumed.stderr[-3000:]
    assert_same_run(run_dir, reference)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gps", "wnepo"])
def test_a_guided_method_with_the_mpc_expert_killed_then_resumed_ends_as_an_uninterrupted_run(tmp_path, algo):
    # gps: killed among its expert iterations, 9 held-out episodes in (each condition's last 15 of 50 are held
    # out); wnepo: killed in the practice phase, D holding both sources
    extra = (*MPC_ARGS, *(("expert.episodes_per_condition=50", "expert.holdout_episodes=15") if algo == "gps"
                          else ("expert.episodes_per_condition=4",)))
    reference = tmp_path / "reference"
    done = train(reference, algo, *extra)
    assert done.returncode == 0, done.stderr[-3000:]
    run_dir = tmp_path / "run"
    killed = train(run_dir, algo, *extra, f"debug.sigkill_at_episode={KILL_AT - 1}")
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    resumed = train(run_dir, algo, *extra, "resume=true")
    assert resumed.returncode == 0 and "resumed from checkpoints/ckpt_" in resumed.stderr, resumed.stderr[-3000:]
    assert_same_run(run_dir, reference)


def test_a_fresh_run_in_the_directory_of_another_removes_its_checkpoints(tmp_path):
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "ckpt_000099.pt").write_bytes(b"an earlier run's")
    done = train(run_dir, "ppo", "budget.episodes=40")
    assert done.returncode == 0, done.stderr[-3000:]
    assert not (run_dir / "checkpoints" / "ckpt_000099.pt").exists()

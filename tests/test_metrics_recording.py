"""Episode metrics and the training recorder, on hand-made TensorDicts with known answers."""

import csv

import pytest
import torch
from tensordict import TensorDict
from tqdm import tqdm

from wnepo.metrics import EpisodeMetrics, episode_metrics, summarize
from wnepo.recording import EpisodeRecorder


def make_episode(rewards, x_start=0.0, dx=0.1, action=0.5, fell=False, traj_id=0):
    """An episode of len(rewards) steps whose torso advances dx per step."""
    T = len(rewards)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    terminated = done.clone() if fell else torch.zeros_like(done)
    x = x_start + dx * torch.arange(T + 1, dtype=torch.float32).unsqueeze(-1)
    return TensorDict({
        "action": torch.full((T, 6), action),
        "torso_x": x[:-1],
        ("collector", "traj_ids"): torch.full((T,), traj_id),
        "next": {"reward": torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1), "torso_x": x[1:],
                 "done": done, "terminated": terminated, "truncated": done & ~terminated},
    }, batch_size=[T])


def test_episode_metrics_match_hand_computation():
    m = episode_metrics(make_episode([1.0, 2.0, 3.0], x_start=0.5, dx=0.25, action=0.5, fell=True))
    assert m == EpisodeMetrics(return_=6.0, distance_m=pytest.approx(0.75), steps=3, effort=3 * 6 * 0.25,
                               fell=True)


def test_effort_counts_the_clamped_action():
    m = episode_metrics(make_episode([0.0, 0.0], action=2.0))
    assert m.effort == pytest.approx(2 * 6 * 1.0)


def test_summarize_uses_population_std_and_fall_rate():
    trials = [EpisodeMetrics(1.0, 1.0, 10, 0.0, True), EpisodeMetrics(3.0, 2.0, 20, 0.0, False)]
    s = summarize(trials)
    assert s["eval_return_mean"] == 2.0 and s["eval_return_std"] == 1.0
    assert s["eval_steps_mean"] == 15.0 and s["eval_fall_rate"] == 0.5
    assert summarize(trials, falls=False)["eval_fall_rate"] is None  # an env without a fall rule


def test_recorder_joins_episodes_split_across_batches(tmp_path):
    a = make_episode([1.0] * 5, traj_id=0)
    b = make_episode([2.0] * 3, traj_id=1)
    c = make_episode([3.0] * 4, traj_id=2)
    stream = torch.cat([a, b, c])
    with EpisodeRecorder(tmp_path, max_episodes=10, progress=False) as rec:
        for part in (stream[:2], stream[2:7], stream[7:12]):  # a and c split, b whole inside the 2nd
            rec.record_batch(part)
    rows = list(csv.DictReader((tmp_path / "curve.csv").open()))
    assert [float(r["return"]) for r in rows] == [5.0, 6.0, 12.0]
    assert [int(r["steps"]) for r in rows] == [5, 3, 4]
    assert [int(r["env_steps"]) for r in rows] == [5, 8, 12]
    assert rec.episodes == 3 and rec.env_steps == 12


def test_recorder_stops_counting_at_the_budget(tmp_path):
    stream = torch.cat([make_episode([1.0] * 2, traj_id=i) for i in range(5)])
    with EpisodeRecorder(tmp_path, max_episodes=3, progress=False) as rec:
        rec.record_batch(stream)
        assert rec.exhausted and rec.spent_budget == "budget.episodes"
    assert rec.episodes == 3 and rec.env_steps == 6


def test_recorder_env_step_budget(tmp_path):
    stream = torch.cat([make_episode([1.0] * 4, traj_id=i) for i in range(5)])
    with EpisodeRecorder(tmp_path, max_episodes=100, max_env_steps=8, progress=False) as rec:
        rec.record_batch(stream)
    assert rec.episodes == 2 and rec.exhausted and rec.spent_budget == "budget.env_steps"


@pytest.mark.parametrize(("max_episodes", "max_env_steps", "expected"), [
    (3, None, "budget.episodes"), (3, 100, "budget.episodes"), (100, 8, "budget.env_steps"),
    (3, 12, "budget.episodes"),  # both spent at once: the episodes are named first
    (100, 100, None), (100, None, None),
])
def test_the_spent_budget_is_named_by_its_key(tmp_path, max_episodes, max_env_steps, expected):
    with EpisodeRecorder(tmp_path, max_episodes=max_episodes, max_env_steps=max_env_steps, progress=False) as rec:
        for i in range(3):  # three episodes of 4 steps: 3 episodes, 12 steps
            rec.record_batch(make_episode([1.0] * 4, traj_id=i))
    assert rec.spent_budget == expected and rec.exhausted == (expected is not None)


@pytest.mark.parametrize("episodes,steps", [(0, None), (-1, None), (5, 0)])
def test_recorder_rejects_bad_budgets(tmp_path, episodes, steps):
    with pytest.raises(ValueError, match="budget"):
        EpisodeRecorder(tmp_path, max_episodes=episodes, max_env_steps=steps, progress=False)


@pytest.mark.parametrize(
    "max_episodes, max_env_steps, expected",
    [
        (5000, 50_000, (40, 50_000, "step")),  # the main job: the env-step cap binds
        (4, 50_000, (3, 4, "ep")),  # few episodes: the episode budget binds
        (10, None, (3, 10, "ep")),  # no env-step cap
    ],
)
def test_progress_bar_counts_the_binding_budget(tmp_path, capsys, max_episodes, max_env_steps, expected):
    stream = torch.cat([make_episode([1.0] * length, traj_id=i) for i, length in enumerate((10, 20, 10))])
    with EpisodeRecorder(tmp_path, max_episodes=max_episodes, max_env_steps=max_env_steps, progress=True) as rec:
        rec.record_batch(stream)
        assert rec.binding_budget() == expected
        assert (rec._bar.n, rec._bar.total, rec._bar.unit) == expected
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert f"{expected[0]}/{expected[1]}" in bar and "ep=3" in bar


def test_a_resumed_runs_progress_rate_counts_only_the_episodes_since_the_resume(tmp_path):
    first = EpisodeRecorder(tmp_path, max_episodes=100, progress=False)
    first.record_batch(torch.cat([make_episode([1.0] * 4, traj_id=i) for i in range(30)]))
    state = first.state_dict()
    first.close()
    (tmp_path / "resumed").mkdir()
    with EpisodeRecorder(tmp_path / "resumed", max_episodes=100, progress=True) as rec:
        rec.load_state_dict(state)
        rec.record_batch(torch.cat([make_episode([1.0] * 4, traj_id=i) for i in range(30, 40)]))
        meter = rec._bar.format_dict
        assert rec._bar.miniters == 1  # redraws do not wait for another jump the size of the resume's
    assert (meter["n"], meter["initial"]) == (40, 30)
    # tqdm's rate is (n - initial) / elapsed: 10 episodes in 2 s since the resume, not 40
    assert "5.00ep/s" in tqdm.format_meter(**{**meter, "elapsed": 2.0})


def test_after_a_resume_the_rate_counts_in_the_binding_budgets_unit(tmp_path):
    first = EpisodeRecorder(tmp_path, max_episodes=100, max_env_steps=1000, progress=False)
    first.record_batch(torch.cat([make_episode([1.0] * 4, traj_id=i) for i in range(10)]))  # 10 ep, 40 steps
    state = first.state_dict()
    first.close()
    (tmp_path / "resumed").mkdir()
    with EpisodeRecorder(tmp_path / "resumed", max_episodes=100, max_env_steps=1000, progress=True) as rec:
        rec.load_state_dict(state)
        assert (rec._bar.unit, rec._bar.initial) == ("ep", 10)  # 10 % of the episodes, 4 % of the steps
        rec.record_batch(torch.cat([make_episode([1.0] * 40, traj_id=i) for i in range(10, 15)]))
        # 15 episodes (15 %) and 240 steps (24 %): the step budget binds now, counted from the resume's 40 steps
        assert (rec._bar.unit, rec._bar.n, rec._bar.initial) == ("step", 240, 40)


def test_time_to_walk_is_the_first_full_window_that_walks():
    from wnepo.metrics import time_to_walk_episode

    rows = [{"episode": i + 1, "steps": 400, "distance_m": 4.0} for i in range(5)]
    assert time_to_walk_episode(rows, window=3) == 3  # the first full window
    rows[1]["steps"] = 100  # windows holding episode 2 last (400 + 100 + 400)/3 = 300 steps on average
    assert time_to_walk_episode(rows, window=3, min_steps=390) == 5
    rows[4]["distance_m"] = 0.0  # (4 + 4 + 0)/3 = 2.67 m < 3 m
    assert time_to_walk_episode(rows, window=3, min_steps=390) is None
    assert time_to_walk_episode(rows[:2], window=3, min_steps=0, min_distance=0) is None  # never a full window
    assert time_to_walk_episode(rows, window=1) == 1

"""``benchmarks/mpc_expert.py`` writes the experts issue's per-episode record, with the walking residuals on."""

import json

from tests._scripts import load_benchmark


def test_the_record_has_one_entry_per_episode_and_the_settings_it_ran(tmp_path):
    out = tmp_path / "experts" / "mpc_expert_biped.json"
    summary = load_benchmark("mpc_expert").main(
        ["--quick", "--episodes", "2", "--steps", "4", "--set", "walking.balance=100", "--set",
         "walking.action_change=0.5", "--out", str(out)])
    record = json.loads(out.read_text())
    assert record["env"] == "biped" and isinstance(record["load_average"], float)
    assert record["settings"]["walking"]["balance"] == 100 and record["settings"]["planner_model"] == "nominal"
    assert [e["steps"] for e in record["episodes"]] == [4, 4] == summary["episode_steps"]
    for episode in record["episodes"]:
        assert {"distance_m", "fell", "steps", "compute_s", "planner_substeps"} <= set(episode)
        # the quick plan: H = 10, 1 iteration, 10 substeps, a replan every 2 steps (2 replans of 4 steps)
        assert episode["planner_substeps"] > 0 and episode["compute_s"] > 0

"""scripts/iterations_table.py turns a run's iterations.csv into the Markdown table RESULTS.md shows."""

import csv

import pytest

from tests._scripts import load_script


def test_table_keeps_the_columns_the_run_has_and_formats_missing_values(tmp_path):
    # holdout_rmse is NaN in every row (no held-out episodes): the column is left out
    rows = [{"iteration": 0, "episodes": 20, "controller_return": 25.04567, "controller_distance_m": 0.0091,
             "policy_return": "", "phase": "imitation", "imitation_rmse": "nan", "holdout_rmse": "nan"},
            {"iteration": 1, "episodes": 40, "controller_return": 26.5, "controller_distance_m": 0.03,
             "policy_return": 24.0, "phase": "practice", "imitation_rmse": 0.02, "holdout_rmse": "nan"}]
    with (tmp_path / "iterations.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = load_script("iterations_table").table(tmp_path).splitlines()
    assert lines[0] == ("| k | phase | episodes | controller return | controller distance m | policy return | "
                        "imitation RMSE |")
    assert lines[2] == "| 0 | imitation | 20 | 25.05 | 0.009 | – | – |"
    assert lines[3] == "| 1 | practice | 40 | 26.50 | 0.030 | 24.00 | 0.0200 |"


def test_a_run_without_iterations_is_an_error(tmp_path, capsys):
    module = load_script("iterations_table")
    with pytest.raises(FileNotFoundError):
        module.table(tmp_path)
    assert module.main([str(tmp_path)]) == 2 and "iterations.csv" in capsys.readouterr().err

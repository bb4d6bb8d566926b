"""``scripts/imitation_fit.py`` on a synthetic MPC episode cache: the table it writes, and its refusals."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "imitation_fit.py"


def _script():
    spec = importlib.util.spec_from_file_location("imitation_fit", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_cache(folder: Path, episodes: int, L: int = 30, dX: int = 4, dU: int = 2) -> None:
    """Entries shaped as :class:`~wnepo.experts.mpc_source.MPCEpisodeSource` writes them: the laws u = K x + k
    with K fixed, so the targets are a linear function of the state (= the observation here)."""
    g = torch.Generator().manual_seed(0)
    K = 0.3 * torch.randn(dU, dX, generator=g)
    for i in range(episodes):
        x = torch.randn(L, dX, generator=g)
        cov = torch.eye(dU).expand(L, dU, dU).clone() * (1.0 + i)
        episode = TensorDict({"observation": x, "state": x.double(), "expert_K": K.expand(L, dU, dX).clone(),
                              "expert_k": torch.zeros(L, dU), "expert_cov": cov}, batch_size=[L])
        torch.save({"episode": episode.to_dict(), "steps": L, "report": {}, "env_after": {},
                    "expert_rng_after": "{}"}, folder / f"{i:04d}.pt")
    torch.save({"episode": {}, "steps": 0}, folder / "zz_incomplete.pt")  # not an entry: skipped


def test_the_table_has_one_row_per_weighting_size_and_epoch_count(tmp_path, capsys):
    _write_cache(tmp_path, 6)
    out = tmp_path / "fit.json"
    assert _script().main([str(tmp_path), "--holdout", "2", "--train-episodes", "2,4", "--epochs", "1,40",
                           "--weights", "precision,uniform", "--override", "algo.actor.hidden_sizes=[16,16]",
                           "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["network"]["hidden_sizes"] == [16, 16] and report["clip"] == 100.0  # read from the config
    assert report["episodes"] == 6 and report["holdout_episodes"] == 2
    rows = report["fits"]
    assert [(r["weighting"], r["train_episodes"], r["epochs"]) for r in rows] == [
        (w, n, e) for w in ("precision", "uniform") for n in (2, 4) for e in (1, 40)]
    assert all(r["train_steps"] == 30 * r["train_episodes"] for r in rows)
    # a linear law is learnable: 40 epochs fit it better than 1, on held-out episodes too
    by = {(r["weighting"], r["train_episodes"], r["epochs"]): r for r in rows}
    assert by[("uniform", 4, 40)]["holdout_rmse"] < by[("uniform", 4, 1)]["holdout_rmse"]
    # tr C^-1 = 2 / (1 + i): the spread printed is the training episodes' own
    assert 0 < report["precision_trace"]["q0"] <= report["precision_trace"]["q100"] <= 2.0
    assert "held out" in capsys.readouterr().out
    assert report["step_chatter"] > 0  # random states under a fixed law: the targets change every step


def test_step_chatter_against_a_hand_computation():
    """μ = [0, 1, 0, 1]: each interior step is 1 away from its neighbours' mean; a straight line has none."""
    chatter = _script().step_chatter
    assert chatter([torch.tensor([[0.0], [1.0], [0.0], [1.0]])]) == pytest.approx(1.0)
    assert chatter([torch.arange(5.0).reshape(5, 1), torch.ones(2, 1)]) == pytest.approx(0.0)


@pytest.mark.parametrize(("args", "message"), [
    (["--holdout", "6"], "need more than --holdout=6"),
    (["--weights", "magic"], "unknown ['magic']"),
    (["--train-episodes", "9"], "--train-episodes must lie in 1..4"),
])
def test_bad_arguments_are_refused(tmp_path, capsys, args, message):
    _write_cache(tmp_path, 6)
    with pytest.raises(SystemExit):
        _script().main([str(tmp_path), "--holdout", "2", *args])
    assert message in capsys.readouterr().err

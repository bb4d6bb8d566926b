"""The README's "Adding a method", followed step by step for its toy method: the code and the config are read
from the README itself, so the section cannot drift from what works."""

import json
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

import wnepo.algos
from wnepo.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def readme_section() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index("## Adding a method")
    return text[start:text.index("\n## ", start + 1)]


def code_block(section: str, language: str) -> str:
    blocks = re.findall(rf"```{language}\n(.*?)```", section, re.S)
    assert len(blocks) == 1, f"the section must hold one {language} block"
    return blocks[0]


@pytest.fixture
def fixed_gain(tmp_path, monkeypatch):
    section = readme_section()
    package = tmp_path / "toy_methods"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "fixed_gain.py").write_text(code_block(section, "python"))  # step 1
    monkeypatch.syspath_prepend(str(tmp_path))
    conf = ROOT / "conf" / "algo" / "fixed_gain.yaml"  # step 2: the packaged config group
    assert not conf.exists()
    conf.write_text(code_block(section, "yaml"))
    registered = re.search(r'`"fixed_gain": "wnepo\.algos\.fixed_gain:FixedGainAlgorithm"`', section)
    assert registered, "step 3 names the registry line"
    monkeypatch.setitem(wnepo.algos.ALGORITHMS, "fixed_gain", "toy_methods.fixed_gain:FixedGainAlgorithm")
    from wnepo.schema import derived_schema

    derived_schema.cache_clear()
    try:
        yield
    finally:
        conf.unlink()
        derived_schema.cache_clear()


def compose_config(*overrides):
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=["algo=fixed_gain", "+experiment=smoke", "progress=false", *overrides])


def test_the_toy_method_runs_checkpoints_and_evaluates(fixed_gain, tmp_path):
    from wnepo.evaluate import evaluate_run
    from wnepo.train import run_training
    from wnepo.validation import validate_config

    cfg = compose_config("algo.gain=1.0", "budget.episodes=4", "eval.trials=2")
    validate_config(cfg)
    run_dir = tmp_path / "run"
    (run_dir / ".hydra").mkdir(parents=True)
    OmegaConf.save(cfg, run_dir / ".hydra" / "config.yaml")
    results = run_training(cfg, run_dir)

    assert results["algo"] == "fixed_gain" and results["episodes"] >= 1
    assert json.loads((run_dir / "results.json").read_text()) == results
    rows = (run_dir / "curve.csv").read_text().splitlines()
    assert len(rows) == results["episodes"] + 1  # a header and one row per training episode
    state = torch.load(run_dir / "checkpoints" / "final.pt", weights_only=True)
    assert state["algo"] == "fixed_gain" and float(state["state"]["gain"]) == 1.0
    summary, _ = evaluate_run(run_dir, progress=False)  # wnepo-eval: from the checkpoint, same seeds
    assert summary["eval_distance_m_mean"] == pytest.approx(results["eval_distance_m_mean"])


def test_the_toy_methods_config_is_checked_like_any_other(fixed_gain):
    from wnepo.validation import validate_config

    with pytest.raises(ConfigError, match=r"algo.gain=-1.0 must be >= 0"):
        validate_config(compose_config("algo.gain=-1.0"))
    with pytest.raises(ConfigError, match=r"algo\.gian"):
        validate_config(compose_config("+algo.gian=1.0"))  # a misspelt key: not in conf/algo/fixed_gain.yaml

"""Bad overrides: each is refused before anything is built, with one line naming the key, the value and what is
allowed, and (on the command line) a non-zero exit without a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from wnepo.errors import ConfigError
from wnepo.overrides import check_overrides
from wnepo.validation import validate_config

#: (overrides, words the message must contain: the key, the value, what is allowed)
BAD = [
    (["algo=foo"], ["algo=foo", "unknown", "wnepo", "ppo"]),
    (["env=mars"], ["env=mars", "unknown", "biped"]),
    (["buffer=lifo"], ["buffer=lifo", "fifo", "weighted"]),
    (["logger=paper"], ["logger=paper", "csv", "tensorboard"]),
    (["hydra/launcher=nope"], ["hydra/launcher=nope", "local", "ray", "slurm"]),
    (["+experiment=nope"], ["experiment=nope", "paper", "smoke"]),
    (["algo=ilqg", "expert=oracle"], ["expert=oracle", "lqr", "mpc"]),
    (["seed=[1,2"], ["seed=[1,2", "cannot be parsed"]),
    (["algo.foo=2"], ["algo.foo=2", "valid keys"]),
    (["budget.episodez=3"], ["budget.episodez=3", "episodes"]),
    (["+algo.epoch=3"], ["algo.epoch=3", "epochs"]),
    (["+budget.foo=1"], ["budget.foo=1", "env_steps, episodes"]),
    (["+top_level_typo=1"], ["top_level_typo=1", "valid keys"]),
    (["seed=abc"], ["seed='abc'", "int"]),
    (["seed=1.5"], ["seed=1.5", "int"]),
    (["budget.episodes=0"], ["budget.episodes=0", "> 0"]),
    (["budget.episodes=many"], ["budget.episodes='many'", "int"]),
    (["budget.env_steps=-5"], ["budget.env_steps=-5", "> 0"]),
    (["eval.trials=0"], ["eval.trials=0", "> 0"]),
    (["collector.frames_per_batch=0"], ["collector.frames_per_batch=0", "> 0"]),
    (["collector.num_workers=two"], ["collector.num_workers='two'", "int"]),
    (["checkpoint.every=-1"], ["checkpoint.every=-1", ">= 0"]),
    (["checkpoint.keep=0"], ["checkpoint.keep=0", ">= 1"]),
    (["deterministic=maybe"], ["deterministic='maybe'", "bool"]),
    (["device=tpu"], ["device='tpu'", "cpu"]),
    (["env.name=mars"], ["env.name='mars'", "biped"]),
    (["env.options.contact_noise=-1"], ["contact_noise", "-1"]),
    (["+env.options.gravty=3"], ["gravty"]),
    (["logger.backend=paper"], ["logger.backend='paper'", "csv"]),
    (["algo=ppo", "algo.lr_actor=-1"], ["algo.lr_actor=-1", "> 0"]),
    (["algo=ppo", "algo.epochs=ten"], ["algo.epochs='ten'", "int"]),
    (["algo=ppo", "algo.clip_epsilon=1.5"], ["algo.clip_epsilon=1.5", "(0, 1)"]),
    (["algo=ppo", "algo.gamma=2"], ["algo.gamma=2", "[0, 1]"]),
    (["algo=ppo", "algo.critic_loss=l3"], ["algo.critic_loss='l3'", "l2"]),
    (["algo=ppo", "algo.actor.hidden_sizes=[a,b]"], ["algo.actor.hidden_sizes[0]='a'", "int"]),
    (["algo=ppo", "algo.actor.activation=sigmoid"], ["algo.actor.activation='sigmoid'", "tanh"]),
    (["algo=ilqg", "algo.num_conditions=0"], ["algo.num_conditions=0"]),
    (["algo=ilqg", "algo.kl_step=big"], ["algo.kl_step='big'", "float"]),
    (["algo=ilqg", "control.dynamics=oracle"], ["control.dynamics='oracle'", "fitted", "mujoco"]),
    (["algo=ilqg", "algo.prior.max_clusters=2.5"], ["algo.prior.max_clusters=2.5", "int"]),
    (["algo=gps", "algo.badmm.target_form=magic"], ["algo.badmm.target_form='magic'", "derived"]),
    (["algo=gps", "algo.badmm.dual_rate=fast"], ["algo.badmm.dual_rate='fast'", "float"]),
    (["algo=gps", "algo.badmm.imitation_weights=magic"], ["algo.badmm.imitation_weights='magic'", "uniform"]),
    (["algo=gps", "algo.badmm.precision_clip=0"], ["algo.badmm.precision_clip=0", "> 0"]),
    (["algo=wnepo", "algo.switch_tol=-1"], ["algo.switch_tol=-1", ">= 0"]),
    (["algo=wnepo", "buffer=fifo"], ["buffer.kind='fifo'", "weighted"]),
    (["buffer.alpha=[1,x,2]"], ["buffer.alpha[1]='x'", "float"]),
    (["buffer.capacity=lots"], ["buffer.capacity='lots'", "int"]),
    (["debug.sigkill_at_episode=0"], ["debug.sigkill_at_episode=0", ">= 1"]),
    (["+algo._target_=os.system"], ["algo._target_='os.system'", "wnepo or torchrl"]),
    (["deterministic=true", "collector.num_workers=2"], ["collector.num_workers=2", "deterministic=true"]),
    (["algo=ilqg", "+algo.lr_actr=1"], ["algo.lr_actr=1", "not a key of algo=ilqg"]),
    (["algo=ppo", "expert=mpc"], ["expert=mpc", "only", "algo=ppo", "no expert"]),
    (["algo=gps", "expert=mpc", "expert.episodes_per_condition=0"], ["expert.episodes_per_condition=0", ">= 1"]),
    (["algo=ilqg", "expert=mpc", "expert.eval_trials=-2"], ["expert.eval_trials=-2", ">= 1"]),
    (["algo=gps", "expert=mpc", "expert.holdout_episodes=1"], ["expert.holdout_episodes=1", "episodes_per_condition",
                                                               "None"]),
    (["algo=gps", "expert=mpc", "expert.episodes_per_condition=2", "expert.holdout_episodes=2"],
     ["expert.holdout_episodes=2", "above it", "got 2"]),
    (["algo=gps", "expert=mpc", "expert.holdout_episodes=-1"], ["expert.holdout_episodes=-1", ">= 0"]),
    (["algo=ilqg", "expert=mpc", "expert.episodes_per_condition=5", "expert.holdout_episodes=1"],
     ["expert.holdout_episodes", "algo=ilqg trains no policy"]),
    (["collector.backend=slurm"], ["collector.backend='slurm'", "local", "process", "ray"]),
]


def refusal(overrides: list[str]) -> str:
    with pytest.raises(ConfigError) as caught:
        cfg = check_overrides(overrides)
        job = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
        validate_config(job)
    return str(caught.value)


def test_there_are_at_least_30_distinct_bad_overrides():
    assert len({tuple(o) for o, _ in BAD}) >= 30


@pytest.mark.parametrize(("overrides", "words"), BAD, ids=[" ".join(o) for o, _ in BAD])
def test_a_bad_override_is_refused_in_one_line_naming_it(overrides, words):
    message = refusal(overrides)
    assert "\n" not in message
    for word in words:
        assert word in message, message


@pytest.mark.parametrize("override", ["algo=foo", "budget.episodes=0", "algo.epochs=ten", "algo.foo=2",
                                      "seed=[1,2"])
def test_on_the_command_line_a_bad_override_exits_2_with_one_line_and_no_traceback(tmp_path, override):
    done = subprocess.run([sys.executable, "-m", "wnepo.train", override, f"hydra.run.dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip() and "Warning" not in line
             and "warnings.warn" not in line]
    assert lines and lines[-1].startswith("wnepo-train: ") and "Traceback" not in done.stderr
    assert not (tmp_path / "curve.csv").exists()



def test_a_config_saved_before_a_key_existed_is_refused_by_name():
    """A checkpoint's config from code that lacked a key (here ``algo.badmm.precision_clip``) is not resumed with
    a silent default: the schema names the missing key."""
    from hydra import compose, initialize_config_module
    from omegaconf import open_dict

    with initialize_config_module("wnepo.conf", version_base="1.3"):
        cfg = compose("config", overrides=["algo=gps"])
    with open_dict(cfg):
        del cfg.algo.badmm["precision_clip"]
    with pytest.raises(ConfigError, match="algo.badmm.precision_clip is missing"):
        validate_config(cfg)

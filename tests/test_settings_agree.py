"""A setting has one value: the library's dataclass defaults are the values the packaged configs give, so a
user of the library without Hydra gets the runs' numbers (the architecture issue's "one home" rule)."""

import dataclasses

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from wnepo.algos import ilqg as ilqg_app
from wnepo.control.mpc import MPCSettings
from wnepo.experts.ilqg import ILQGSettings
from wnepo.experts.mpc import settings_from_config as mpc_settings
from wnepo.gps import trainer as gps_trainer
from wnepo.gps.trainer import BADMMSettings

#: Where a library default deliberately differs from the app's config, and why.
DELIBERATE = {
    # the library's MPC expert plans on the nominal model, which needs no env physics; training runs plan on
    # each episode's own model (conf/expert/mpc.yaml)
    ("MPCSettings", "planner_model"),
}


def compose_config(*overrides):
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=list(overrides))


def differences(name, settings_type, from_config):
    defaults = settings_type()
    return [(f.name, getattr(defaults, f.name), getattr(from_config, f.name))
            for f in dataclasses.fields(settings_type)
            if getattr(defaults, f.name) != getattr(from_config, f.name) and (name, f.name) not in DELIBERATE]


@pytest.mark.parametrize("algo", ["ilqg", "gps", "we_gps", "gps_ppo", "wnepo"])
def test_the_trajectory_settings_default_to_the_configs_values(algo):
    cfg = compose_config(f"algo={algo}")
    assert differences("ILQGSettings", ILQGSettings, ilqg_app.settings_from_config(cfg)) == []
    if algo != "ilqg":
        assert differences("BADMMSettings", BADMMSettings, gps_trainer.settings_from_config(cfg.algo)) == []


def test_the_mpc_settings_default_to_the_configs_values_but_the_planner_model():
    cfg = compose_config("algo=ilqg", "expert=mpc")
    settings, _, _ = mpc_settings(OmegaConf.to_container(cfg.expert, resolve=True))
    assert differences("MPCSettings", MPCSettings, settings) == []
    assert MPCSettings().planner_model == "nominal" and settings.planner_model == "episode"

"""A setting has one value: the library's dataclass defaults are the values the packaged configs give, so a
user of the library without Hydra gets the runs' numbers (the architecture issue's "one home" rule)."""

import dataclasses

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from wnepo.algos import ilqg as ilqg_app
from wnepo.control.mpc import MPCSettings
from wnepo.control.walking_cost import WalkingResiduals
from wnepo.experts.ilqg import ILQGSettings
from wnepo.experts.mpc import settings_from_config as mpc_settings
from wnepo.gps import trainer as gps_trainer
from wnepo.gps.trainer import BADMMSettings

#: Where a library default deliberately differs from the app's config, and why (none today).
DELIBERATE: set[tuple[str, str]] = set()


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


def test_the_mpc_settings_default_to_the_configs_values():
    cfg = compose_config("algo=ilqg", "expert=mpc")
    settings, shaping, walking, _ = mpc_settings(OmegaConf.to_container(cfg.expert, resolve=True))
    assert differences("MPCSettings", MPCSettings, settings) == []
    assert differences("WalkingResiduals", WalkingResiduals, walking) == []
    assert settings.planner_model == "nominal"  # the experts issue: the planner may not see the drawn contact

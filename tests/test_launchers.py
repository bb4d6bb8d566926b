"""The Hydra launchers of conf/hydra/launcher/: composition of each, and real sweeps through the CLI followed by
``wnepo-report``."""

import csv
import importlib.util
import os
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_module

SWEEP = ("algo=zero,random", "budget.episodes=1", "eval.trials=1", "video=false", "env.options.time_limit=0.5")


def compose_hydra(*overrides):
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def has_module(name):
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def run_cli(*args, cwd, timeout=600):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["PYTHONWARNINGS"] = "ignore"
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=timeout)


def check_sweep_and_report(sweep_dir, cwd):
    runs = sorted(p.name for p in sweep_dir.iterdir() if (p / "results.json").is_file())
    assert runs == ["random_biped_s0", "zero_biped_s0"]
    proc = run_cli("wnepo.reporting", str(sweep_dir), cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = sweep_dir / "report"
    with (report / "table3.csv").open(newline="") as f:
        measured = [r["method"] for r in csv.DictReader(f) if r["source"] == "measured"]
    assert measured == ["random", "zero"]
    with (report / "runs.csv").open(newline="") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["ok", "ok"]
    for name in ("table3.md", "summary.json", "fig4.png", "fig5.png", "fig6.png", "fig7.png", "fig8.png"):
        assert (report / name).stat().st_size > 0, name


def test_multirun_defaults_to_the_local_joblib_launcher():
    cfg = compose_hydra()
    assert cfg.hydra.runtime.choices["hydra/launcher"] == "local"
    assert cfg.hydra.launcher._target_ == "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"
    assert cfg.hydra.launcher.n_jobs == -1  # one job per core


def test_ray_launcher_config():
    launcher = compose_hydra("hydra/launcher=ray").hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    assert launcher.ray.init.address is None  # ray.init(): RAY_ADDRESS, else a running local cluster, else new
    assert launcher.ray.init.object_store_memory is None  # a size would make ray.init refuse an existing cluster
    assert launcher.ray.remote.num_cpus == 1


@pytest.mark.skipif(not has_module("hydra_plugins.hydra_submitit_launcher"),
                    reason="hydra-submitit-launcher is not installed (pip install -e '.[slurm]')")
def test_slurm_launcher_config():
    launcher = compose_hydra("hydra/launcher=slurm", "hydra.launcher.partition=cpu").hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert (launcher.partition, launcher.cpus_per_task, launcher.timeout_min) == ("cpu", 2, 720)


def test_local_launcher_sweep_then_report(tmp_path):
    sweep_dir = tmp_path / "multirun"
    proc = run_cli("wnepo.train", "-m", *SWEEP, f"hydra.sweep.dir={sweep_dir}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "JoblibLauncher" in (sweep_dir / "multirun.yaml").read_text()
    check_sweep_and_report(sweep_dir, tmp_path)


@pytest.mark.skipif(not (has_module("ray") and has_module("hydra_plugins.hydra_ray_launcher")),
                    reason="ray / hydra-ray-launcher are not installed (pip install -e '.[ray]')")
def test_ray_launcher_sweep_on_a_local_ray_instance(tmp_path):
    sweep_dir = tmp_path / "multirun"
    # address=local: a fresh Ray instance for this test, on the loopback interface, even if a cluster runs here.
    ray_local = ("hydra.launcher.ray.init.address=local", "+hydra.launcher.ray.init._node_ip_address=127.0.0.1",
                 "+hydra.launcher.ray.init.include_dashboard=false", "+hydra.launcher.ray.init.num_cpus=2")
    proc = run_cli("wnepo.train", "-m", "hydra/launcher=ray", *ray_local, *SWEEP, f"hydra.sweep.dir={sweep_dir}",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Ray Launcher is launching 2 jobs" in proc.stderr + proc.stdout
    check_sweep_and_report(sweep_dir, tmp_path)

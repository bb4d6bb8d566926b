"""scripts/publish_runs.py copies finished runs into the results without checkpoints or this machine's paths."""

import json

import pytest

from tests._scripts import load_script


def make_run(root, name="ppo_biped_s0", finished=True):
    run = root / "outputs" / name
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "ckpt_000010.pt").write_bytes(b"\0" * 64)
    (run / "checkpoints" / "notes.txt").write_text("inside checkpoints/, so left out")
    (run / "policy.pt").write_bytes(b"\0" * 8)
    (run / ".hydra").mkdir()
    (run / ".hydra" / "config.yaml").write_text("seed: 0\n")
    (run / ".hydra" / "overrides.yaml").write_text("- seed=0\n")
    (run / ".hydra" / "hydra.yaml").write_text(f"cwd: {root}\n")
    (run / "logs" / "train").mkdir(parents=True)
    (run / "logs" / "train" / "events.out").write_bytes(b"\x89PNG\xff\xfe binary")
    (run / "train.log").write_text(f"stopped after writing {root}/outputs/{name}/checkpoints/x.pt; cwd {root}\n")
    (run / "curve.csv").write_text("episode,return\n1,2.0\n")
    if finished:
        (run / "results.json").write_text(json.dumps({"algo": "ppo"}))
    return run


def published(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def test_a_finished_run_is_copied_without_checkpoints_weights_or_hydra_runtime(tmp_path):
    module = load_script("publish_runs")
    run = make_run(tmp_path)
    destination, copied, left_out = module.publish(run, tmp_path / "results", repo_root=tmp_path)
    assert destination == tmp_path / "results" / "ppo_biped_s0"
    assert published(destination) == [".hydra/config.yaml", ".hydra/overrides.yaml", "curve.csv",
                                       "logs/train/events.out", "results.json", "train.log"]
    assert (copied, left_out) == (6, 4)
    log = (destination / "train.log").read_text()
    assert str(tmp_path) not in log
    assert log == "stopped after writing outputs/ppo_biped_s0/checkpoints/x.pt; cwd .\n"
    assert (destination / "logs/train/events.out").read_bytes() == b"\x89PNG\xff\xfe binary"
    assert (run / "checkpoints" / "ckpt_000010.pt").exists()  # the source is left as it was


def test_an_unfinished_run_or_an_existing_destination_is_refused(tmp_path):
    module = load_script("publish_runs")
    unfinished = make_run(tmp_path, "gps_biped_s1", finished=False)
    with pytest.raises(module.PublishError, match="no results.json"):
        module.publish(unfinished, tmp_path / "results", repo_root=tmp_path)
    assert not (tmp_path / "results" / "gps_biped_s1").exists()
    run = make_run(tmp_path)
    module.publish(run, tmp_path / "results", repo_root=tmp_path)
    with pytest.raises(module.PublishError, match="--force"):
        module.publish(run, tmp_path / "results", repo_root=tmp_path)
    (run / "curve.csv").write_text("episode,return\n1,3.0\n")
    module.publish(run, tmp_path / "results", repo_root=tmp_path, force=True)
    assert (tmp_path / "results" / "ppo_biped_s0" / "curve.csv").read_text().endswith("3.0\n")


def test_the_command_refuses_the_whole_batch_when_one_run_is_unfinished(tmp_path, capsys):
    module = load_script("publish_runs")
    done = make_run(tmp_path, "ppo_biped_s0")
    unfinished = make_run(tmp_path, "ppo_biped_s1", finished=False)
    into = tmp_path / "results"
    assert module.main([str(done), str(unfinished), "--into", str(into), "--repo-root", str(tmp_path)]) == 2
    assert "ppo_biped_s1: no results.json" in capsys.readouterr().err
    assert not (into / "ppo_biped_s0").exists()
    assert module.main([str(done), "--into", str(into), "--repo-root", str(tmp_path)]) == 0
    assert "ppo_biped_s0: 6 files" in capsys.readouterr().out


def test_only_whole_path_components_of_the_root_are_rewritten_byte_for_byte(tmp_path):
    module = load_script("publish_runs")
    root = tmp_path / "repo"
    run = make_run(root)
    (run / "progress.log").write_bytes(f"a\r\n{root}/x\rb {root}2/y {root}-old {root}.\n\xff".encode("latin-1"))
    destination, _, _ = module.publish(run, tmp_path / "results", repo_root=root)
    assert (destination / "progress.log").read_bytes() == f"a\r\nx\rb {root}2/y {root}-old {root}.\n\xff".encode(
        "latin-1")  # ROOT. is ROOT followed by a period: a name could go on, so it is left
    with pytest.raises(module.PublishError, match="root"):
        module.publish(run, tmp_path / "other", repo_root="/", force=True)


def test_links_are_left_out_and_a_run_is_never_published_over_itself(tmp_path):
    module = load_script("publish_runs")
    run = make_run(tmp_path)
    (run / "latest.bin").symlink_to(run / "checkpoints" / "ckpt_000010.pt")
    (run / "outside").symlink_to(tmp_path, target_is_directory=True)
    destination, copied, left_out = module.publish(run, tmp_path / "results", repo_root=tmp_path)
    assert not (destination / "latest.bin").exists() and not (destination / "outside").exists()
    assert (copied, left_out) == (6, 6)
    with pytest.raises(module.PublishError, match="overlaps"):  # --force would delete the source first
        module.publish(destination, tmp_path / "results", repo_root=tmp_path, force=True)
    assert (destination / "results.json").is_file()


def test_two_runs_of_one_name_are_refused_before_anything_is_copied(tmp_path, capsys):
    module = load_script("publish_runs")
    first = make_run(tmp_path / "sweep_a")
    second = make_run(tmp_path / "sweep_b")
    into = tmp_path / "results"
    assert module.main([str(first), str(second), "--into", str(into), "--force", "--repo-root", str(tmp_path)]) == 2
    assert "have one name, ppo_biped_s0" in capsys.readouterr().err
    assert not into.exists()

"""``wnepo-report`` on a synthetic multirun directory whose every number is computed by hand, and unit tests of
the touchdown counter and the convergence criterion."""

import csv
import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wnepo.reporting import convergence_episode, count_touchdowns, main, method_id, moving_mean, walk_touchdowns
from wnepo.reporting.figures import FIG8_SPAN_RATIO, _pyplot, _variant_line, _variant_marker, span_panels
from wnepo.reporting.methods import label

FIGURES = ("fig4.png", "fig5.png", "fig6.png", "fig7.png", "fig8.png")


# ----------------------------------------------------------------------------------------- touchdown counter


def test_touchdowns_by_hand():
    # ground ground air air ground ground | air(1 step, a bounce) | ground ground
    forces = [3, 3, 0, 0, 3, 3, 0, 3, 3]
    assert count_touchdowns(forces, threshold=0.5, debounce=2) == 1
    assert count_touchdowns(forces, threshold=0.5, debounce=1) == 2
    assert count_touchdowns(forces, threshold=5.0, debounce=1) == 0  # never above the threshold
    assert count_touchdowns([0.5, 0.5, 0.6, 0.6], threshold=0.5, debounce=2) == 1  # strictly above counts
    assert count_touchdowns([0, 0, 2, 2, 2], debounce=3) == 1  # starts in the air: the landing counts
    assert count_touchdowns([2, 2, 0, 0, 2, 2], debounce=3) == 0  # too short a swing to count
    assert count_touchdowns([]) == 0
    with pytest.raises(ValueError, match="debounce"):
        count_touchdowns([1.0], debounce=0)


def _signal(first_on_ground: bool, durations: list[int]) -> list[float]:
    """Alternating ground (2 N) / air (0 N) phases of the given lengths, starting with ``first_on_ground``."""
    forces, on_ground = [], first_on_ground
    for length in durations:
        forces += [2.0 if on_ground else 0.0] * length
        on_ground = not on_ground
    return forces


@given(st.booleans(), st.lists(st.integers(3, 12), min_size=1, max_size=12))
def test_touchdowns_are_air_to_ground_phase_changes(first_on_ground, durations):
    expected = sum(1 for i in range(1, len(durations)) if (i % 2 == 0) == first_on_ground)
    assert count_touchdowns(_signal(first_on_ground, durations), threshold=0.5, debounce=3) == expected


@given(st.booleans(), st.lists(st.integers(4, 12), min_size=1, max_size=10), st.data())
def test_short_glitches_do_not_count(first_on_ground, durations, data):
    forces = _signal(first_on_ground, durations)
    clean = count_touchdowns(forces, debounce=2)
    # One-step glitches at least two steps apart, never at the first sample, never next to a phase change.
    boundaries = {sum(durations[:i]) for i in range(len(durations) + 1)}
    glitches = data.draw(st.sets(st.integers(1, len(forces) - 1), max_size=5))
    for i in sorted(glitches):
        if all(abs(i - b) > 1 for b in boundaries) and all(abs(i - j) > 2 for j in glitches if j != i):
            forces[i] = 0.0 if forces[i] > 0.5 else 2.0
    assert count_touchdowns(forces, debounce=2) == clean


@given(st.lists(st.floats(0, 5, allow_nan=False), max_size=60))
def test_debounce_one_counts_every_raw_touchdown(forces):
    raw = [f > 0.5 for f in forces]
    assert count_touchdowns(forces, 0.5, 1) == sum(1 for a, b in zip(raw[:-1], raw[1:], strict=True) if not a and b)


def test_walk_touchdowns_needs_the_biped_columns():
    rows = [{"contact_right": "2", "contact_left": "0"}, {"contact_right": "2", "contact_left": "0"},
            {"contact_right": "2", "contact_left": "2"}, {"contact_right": "2", "contact_left": "2"}]
    assert walk_touchdowns(rows).left == 1 and walk_touchdowns(rows).total == 1
    with pytest.raises(ValueError, match="contact_right"):
        walk_touchdowns([{"t": "0.025"}])


# ---------------------------------------------------------------------------------------- convergence criterion


def test_convergence_by_hand():
    # Returns 2, 4, ..., 100, then 100 to episode 100. W = round(0.05 * 100) = 5, smoothed S_k = 2 (k - 2) up to
    # k = 50; final 100; band 0.05 * max(100, 100 - 6) = 5; S_49 = 94 is out, S_50 = 96 and all later are in.
    episodes = list(range(1, 101))
    conv = convergence_episode(episodes, [2.0 * min(e, 50) for e in episodes])
    assert (conv.window, conv.final, conv.tolerance, conv.episode) == (5, 100.0, 5.0, 50)
    assert conv.tail == 51 and conv.required_tail == 10 and not conv.from_start


def test_still_rising_is_not_converged():
    # S_k = k - 2, final 98, band 4.9: only S_96..S_100 are in, 5 points < 10 % of 100 episodes.
    episodes = list(range(1, 101))
    conv = convergence_episode(episodes, [float(e) for e in episodes])
    assert conv.episode is None and conv.tail == 5


def test_negative_returns_and_flat_curves():
    # A curve rising from -100 to -10 and staying: band 0.05 * max(10, 90) = 4.5 (range, not |final|).
    episodes = list(range(1, 41))
    returns = [-100.0] * 10 + [-10.0] * 30
    conv = convergence_episode(episodes, returns, window=1)
    assert conv.tolerance == pytest.approx(4.5) and conv.episode == 11
    flat = convergence_episode(list(range(1, 6)), [25.0] * 5, window=1)
    assert flat.episode == 1 and flat.from_start  # converged "at once": the curve never moved
    assert not convergence_episode(episodes, returns, window=1).from_start
    # a handful of episodes (4 expert episodes, say) says nothing about convergence
    assert convergence_episode([1, 2, 3], [25.0, 25.0, 25.0], window=1).episode is None
    assert convergence_episode([7], [-3.0]).episode is None
    assert convergence_episode([1, 2, 3], [25.0] * 3, window=1, min_tail_episodes=1).episode == 1


@given(st.integers(1, 60), st.integers(1, 60))
def test_step_curve_converges_at_the_step(before, after):
    episodes = list(range(1, before + after + 1))
    conv = convergence_episode(episodes, [0.0] * before + [100.0] * after, window=1)
    expected = before + 1 if after >= max(5, math.ceil(0.1 * (before + after))) else None
    assert conv.episode == expected


@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=80),
       st.floats(0.01, 100.0), st.booleans())
def test_convergence_ignores_scale_and_sign(returns, scale, negate):
    episodes = list(range(1, len(returns) + 1))
    transformed = [(-scale if negate else scale) * r for r in returns]
    reference = convergence_episode(episodes, returns)
    conv = convergence_episode(episodes, transformed)
    if reference.tolerance > 1e-6:  # far from rounding at the band's edge
        edges = [abs(abs(s - reference.final) - reference.tolerance) for s in
                 moving_mean(returns, reference.window)]
        if min(edges) > 1e-6 * max(1.0, reference.tolerance):
            assert conv.episode == reference.episode


# ------------------------------------------------------------------------------------------ synthetic multirun


def _write_csv(path, rows):
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _walk(right, left):
    """walk.csv rows: 0.025 s steps, torques 0..5 set to their joint index, y/z/vx simple ramps."""
    return [{"t": 0.025 * (i + 1), **{f"torque_{j}": float(j) for j in range(6)}, "x": 0.01 * i, "y": 0.001 * i,
             "z": 0.18, "vx": 0.4, "contact_right": r, "contact_left": lf}
            for i, (r, lf) in enumerate(zip(right, left, strict=True))]


def make_run(sweep, name, *, algo, seed, distance=None, fall_rate=0.0, effort=10.0, returns=None, walk=None,
             env="biped", results_text=None, iterations=None, imitation=None, video=None, expert=None, buffer=None,
             walks_from=None, buffer_transitions=None, config_imitation_weights=None, imitation_weights=None):
    run = sweep / name
    (run / ".hydra").mkdir(parents=True)
    expert_block = f"expert:\n  name: {expert}\n" if expert else ""
    badmm_block = (f"  badmm:\n    imitation_weights: {config_imitation_weights}\n"
                   if config_imitation_weights else "")
    (run / ".hydra" / "config.yaml").write_text(f"algo:\n  name: {algo}\n{badmm_block}env:\n  name: {env}\n"
                                                f"seed: {seed}\n{expert_block}")
    if results_text is not None:
        (run / "results.json").write_text(results_text)
    elif distance is not None:
        (run / "results.json").write_text(json.dumps({
            "algo": algo, "env": env, "seed": seed, "episodes": len(returns), "env_steps": 400 * len(returns),
            "eval_distance_m_mean": distance, "eval_distance_m_std": 0.1, "eval_return_mean": 100.0,
            "eval_fall_rate": fall_rate, "eval_effort_mean": effort, **({"expert": expert} if expert else {}),
            **({"buffer": buffer} if buffer else {}),
            **({"buffer_capacity_transitions": buffer_transitions} if buffer_transitions else {}),
            **({"imitation_weights": imitation_weights} if imitation_weights else {})}))
    if returns is not None:  # walks_from: episodes of 4 m from this one on, else 0 m (all of 400 steps)
        _write_csv(run / "curve.csv", [{"episode": e, "env_steps": 400 * e, "source": "policy", "return": r,
                                        "distance_m": 4.0 if walks_from and e >= walks_from else 0.0,
                                        "steps": 400, "effort": 0.0, "fell": False}
                                       for e, r in enumerate(returns, start=1)])
    if walk is not None:
        _write_csv(run / "walk.csv", walk)
    if iterations is not None:
        _write_csv(run / "iterations.csv", iterations)
    if imitation is not None:
        _write_csv(run / "imitation.csv", imitation)
    if video is not None:
        (run / video).write_bytes(b"GIF89a fake video")
    return run


G, A = 2.5, 0.0  # a foot's contact force on the ground and in the air (N)


@pytest.fixture
def sweep(tmp_path):
    """multirun/DATE/TIME/ with two WNEPO seeds, one PPO seed that falls and never converges, one zero run,
    a GPS-PPO run whose results.json is corrupt and an iLQG run without results.json."""
    sweep = tmp_path / "multirun" / "2026-01-01" / "12-00-00"
    # Seed 0: right foot 3 touchdowns (one 1-step bounce ignored), left 2 -> 5 in all. Seed 1: 4 + 3 = 7.
    right0 = [G] * 4 + [A] * 3 + [G] * 4 + [A] * 3 + [G] * 3 + [A] + [G] * 2 + [A] * 2 + [G] * 4
    left0 = [A] * 2 + [G] * 6 + [A] * 4 + [G] * 14  # starts in the air: the first landing counts
    right1 = ([G] * 3 + [A] * 2) * 4 + [G] * 6
    left1 = ([A] * 3 + [G] * 3) * 3 + [G] * 8
    iterations = [{"iteration": k, "episodes": 5 * k, "env_steps": 2000 * k, "controller_return": 10.0 * k,
                   "controller_distance_m": 0.1 * k, "policy_return": "", "policy_distance_m": "", "eta": 1.0,
                   "kl": ""} for k in range(1, 6)]
    imitation = [{"iteration": k, "epoch": e, "rmse": 1.0 / (e + k)} for k in (1, 2) for e in range(1, 11)]
    make_run(sweep, "wnepo_biped_s0", algo="wnepo", seed=0, distance=4.0, effort=10.0,
             returns=[2.0 * min(e, 50) for e in range(1, 101)], walk=_walk(right0, left0), iterations=iterations,
             imitation=imitation)
    # Convergence by hand: final 58, band 0.05 * max(58, 58 - 6) = 2.9; S_29 = 54 is out, S_30 = 55.6 is in.
    make_run(sweep, "wnepo_biped_s1", algo="wnepo", seed=1, distance=5.0, effort=12.0,
             returns=[2.0 * min(e, 29) for e in range(1, 101)], walk=_walk(right1, left1), iterations=iterations,
             imitation=imitation, video="walk.gif")
    make_run(sweep, "ppo_biped_s0", algo="ppo", seed=0, distance=2.0, fall_rate=0.8, effort=30.0,
             returns=[float(e) for e in range(1, 101)], walk=_walk([G] * 10, [G] * 10))
    make_run(sweep, "zero_biped_s0", algo="zero", seed=0, distance=0.0, effort=0.0, returns=[25.0] * 20,
             walk=_walk([G] * 10, [G] * 10))
    make_run(sweep, "gps_ppo_biped_s0", algo="gps_ppo", seed=0, results_text='{"algo": "gps_ppo", "env": ',
             returns=[1.0] * 10)
    make_run(sweep, "ilqg_biped_s0", algo="ilqg", seed=0, returns=[1.0] * 10)
    (sweep / "multirun.yaml").write_text("hydra: {}\n")
    return sweep


def read_table(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_report_on_a_synthetic_sweep(sweep, capsys):
    root = sweep.parents[1]  # multirun/: the runs sit two levels down, as a Hydra sweep nests them
    assert main([str(root)]) == 0
    out = root / "report"
    err = capsys.readouterr().err
    assert "2026-01-01/12-00-00/gps_ppo_biped_s0/results.json is not valid JSON" in err
    assert "2026-01-01/12-00-00/ilqg_biped_s0/results.json is missing" in err

    rows = read_table(out / "table3.csv")
    measured = {r["method"]: r for r in rows if r["source"] == "measured"}
    paper = {r["method"]: r for r in rows if r["source"] == "paper"}
    assert list(measured) == ["ppo", "wnepo", "zero"]
    assert [r["method"] for r in rows] == ["ilqg", "gps", "we_gps", "ppo", "ppo", "we_ppo", "wnepo", "wnepo",
                                           "gps_ppo", "zero"]
    wnepo = measured["wnepo"]
    assert wnepo["seeds"] == "2"
    assert float(wnepo["distance_m_mean"]) == pytest.approx(4.5)
    assert float(wnepo["distance_m_std"]) == pytest.approx(math.sqrt(0.5))
    assert float(wnepo["steps_mean"]) == pytest.approx(6.0) and float(wnepo["steps_std"]) == pytest.approx(
        math.sqrt(2.0))
    assert float(wnepo["convergence_episodes_mean"]) == pytest.approx(40.0)
    assert float(wnepo["convergence_episodes_std"]) == pytest.approx(math.sqrt(200.0))
    assert wnepo["convergence"] == "40 ± 14" and wnepo["steps"] == "6.0 ± 1.4"
    assert float(wnepo["effort_mean"]) == pytest.approx(11.0)
    ppo = measured["ppo"]
    assert ppo["steps"] == "Failure" and ppo["convergence"] == "Not converged"
    assert float(ppo["distance_m_mean"]) == 2.0 and ppo["distance_m_std"] == ""
    # flat: W = 1, in the band from the first episode, which the cell says rather than pass off as a time to learn
    assert measured["zero"]["convergence"] == "1 (flat from the start: no learning to time)"
    assert wnepo["convergence"] == "40 ± 14"  # curves that moved carry no flag
    assert paper["wnepo"]["distance_m_mean"] == "4.95" and paper["wnepo"]["convergence"] == "1900"
    assert paper["gps_ppo"]["steps"] == "Failure" and paper["gps_ppo"]["convergence"] == "Not converged"

    md = (out / "table3.md").read_text()
    assert "| WNEPO | measured | 2 | 4.50 ± 0.71 | 6.0 ± 1.4 | 40 ± 14 | never | 0.00 ± 0.00 | 11.0 ± 1.4 |" in md
    assert "| WNEPO | paper |  | 4.95 | 71.4 | 1900 |  |  |  |" in md
    assert "| PPO | measured | 1 | 2.00 | Failure | Not converged | never | 0.80 | 30.0 |" in md
    assert ("WNEPO's time to walk over PPO's: not measurable (no seed on which both walked; seed 0 left out: WNEPO "
            "and PPO never walked; seed 1 left out: WNEPO never walked; no run of PPO)") in md
    assert "gps_ppo_biped_s0/results.json is not valid JSON" in md
    assert "ilqg_biped_s0/results.json is missing" in md

    for name in FIGURES:
        assert (out / name).stat().st_size > 5_000, name
    assert (out / "walk.gif").read_bytes() == b"GIF89a fake video"  # from the best run, wnepo seed 1

    summary = json.loads((out / "summary.json").read_text())
    assert summary["best_run"]["run"] == "2026-01-01/12-00-00/wnepo_biped_s1"
    assert all(status.startswith("written") for status in summary["figures"].values())
    by_run = {r["run"].rsplit("/", 1)[-1]: r for r in summary["runs"]}
    assert by_run["wnepo_biped_s0"]["touchdowns_right"] == 3 and by_run["wnepo_biped_s0"]["touchdowns_left"] == 2
    assert by_run["wnepo_biped_s1"]["convergence"]["tolerance"] == pytest.approx(2.9)
    assert {r["status"] for r in summary["left_out"]} == {"corrupt_results", "missing_results"}

    statuses = {r["run"].rsplit("/", 1)[-1]: r["status"] for r in read_table(out / "runs.csv")}
    assert statuses == {"wnepo_biped_s0": "ok", "wnepo_biped_s1": "ok", "ppo_biped_s0": "ok",
                        "zero_biped_s0": "ok", "gps_ppo_biped_s0": "corrupt_results",
                        "ilqg_biped_s0": "missing_results"}

    # A second report over the same folder does not mistake the first for a run.
    assert main([str(root), "--out", str(root / "report")]) == 0


def test_report_without_controller_files_still_draws_every_figure(tmp_path):
    sweep = tmp_path / "sweep"
    make_run(sweep, "random_biped_s0", algo="random", seed=0, distance=0.1, returns=[1.0, 2.0, 3.0])
    assert main([str(sweep), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["figures"]["fig4.png"].startswith("no data: no run wrote iterations.csv")
    assert summary["best_run"] is None  # no walk.csv
    assert all((tmp_path / "out" / name).is_file() for name in FIGURES)
    assert "walk.csv is missing" in (tmp_path / "out" / "table3.md").read_text()


def test_missing_curve_is_listed(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    make_run(sweep, "zero_biped_s0", algo="zero", seed=0, distance=0.0, returns=[1.0])
    make_run(sweep, "zero_biped_s1", algo="zero", seed=1, distance=0.0, returns=[1.0])
    (sweep / "zero_biped_s1" / "curve.csv").unlink()
    assert main([str(sweep)]) == 0
    assert "zero_biped_s1/curve.csv is missing" in capsys.readouterr().err
    assert read_table(sweep / "report" / "table3.csv")[-1]["seeds"] == "1"


def test_empty_directory_exits_2_and_writes_nothing(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty")]) == 2
    assert "no runs under" in capsys.readouterr().err
    assert list((tmp_path / "empty").iterdir()) == []
    assert main([str(tmp_path / "absent")]) == 2


def test_only_broken_runs_exit_2(tmp_path, capsys):
    make_run(tmp_path / "sweep", "ppo_biped_s0", algo="ppo", seed=0, results_text="not json", returns=[1.0])
    assert main([str(tmp_path / "sweep")]) == 2
    err = capsys.readouterr().err
    assert "ppo_biped_s0/results.json is not valid JSON" in err and "none of the 1 runs" in err
    assert not (tmp_path / "sweep" / "report").exists()


def test_runs_of_several_environments_get_one_report_each(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    make_run(sweep, "zero_biped_s0", algo="zero", seed=0, distance=0.0, returns=[1.0, 1.0])
    make_run(sweep, "zero_walker-walk_s0", algo="zero", seed=0, distance=0.2, returns=[1.0, 1.0],
             env="walker-walk")
    assert main([str(sweep)]) == 0
    assert "runs of 2 environments (biped: 1 runs, walker-walk: 1 runs)" in capsys.readouterr().err
    assert (sweep / "report" / "biped" / "table3.md").is_file()
    assert (sweep / "report" / "walker_walk" / "table3.md").is_file()  # named as env=walker_walk
    assert main([str(sweep), "--env", "walker-walk", "--out", str(tmp_path / "walker")]) == 0
    assert read_table(tmp_path / "walker" / "table3.csv")[-1]["distance_m_mean"] == "0.2"
    assert main([str(sweep), "--env", "cheetah"]) == 2


def test_runs_with_the_mpc_expert_are_their_own_methods_beside_the_default_experts(tmp_path):
    sweep = tmp_path / "sweep"
    for seed in (0, 1):
        make_run(sweep, f"gps_biped_s{seed}", algo="gps", seed=seed, distance=0.1, returns=[1.0, 2.0])
        make_run(sweep, f"gps_mpc_biped_s{seed}", algo="gps", seed=seed, distance=0.5 + seed, returns=[1.0, 2.0],
                 expert="mpc")
    make_run(sweep, "ilqg_mpc_biped_s0", algo="ilqg", seed=0, expert="mpc", returns=[1.0])  # no results.json
    assert main([str(sweep)]) == 0
    rows = [r for r in read_table(sweep / "report" / "table3.csv") if r["method"] in ("ilqg", "gps", "gps+mpc")]
    assert [(r["method"], r["label"], r["source"]) for r in rows] == [
        ("ilqg", "iLQG", "paper"), ("gps", "GPS", "measured"), ("gps", "GPS", "paper"),
        ("gps+mpc", "GPS (MPC expert)", "measured")]
    assert float(rows[-1]["distance_m_mean"]) == 1.0 and rows[-1]["seeds"] == "2"
    runs = read_table(sweep / "report" / "runs.csv")
    assert {r["run"]: r["algo"] for r in runs}["ilqg_mpc_biped_s0"] == "ilqg+mpc"  # listed as left out


def test_off_policy_runs_are_one_method_per_buffer_beyond_the_paper(tmp_path):
    sweep = tmp_path / "sweep"
    make_run(sweep, "ppo_biped_s0", algo="ppo", seed=0, distance=1.0, returns=[1.0, 2.0], buffer="weighted")
    for kind, distance in (("fifo", 2.0), ("weighted", 3.0)):
        make_run(sweep, f"td3_{kind}_biped_s0", algo="td3", seed=0, distance=distance, returns=[1.0, 2.0],
                 buffer=kind)
    assert main([str(sweep)]) == 0
    rows = {r["method"]: r for r in read_table(sweep / "report" / "table3.csv") if r["source"] == "measured"}
    assert set(rows) == {"ppo", "td3+fifo", "td3+weighted"}  # PPO's buffer entry names no variant
    assert rows["td3+weighted"]["label"] == "TD3 (weighted buffer; beyond the paper)"
    assert float(rows["td3+fifo"]["distance_m_mean"]) == 2.0


def test_an_off_policy_run_with_another_buffer_size_is_a_method_of_its_own(tmp_path):
    """MathWorks' 1e6 FIFO beside the comparison's 1e5 ones: not averaged into ``td3+fifo``."""
    sweep = tmp_path / "sweep"
    for seed, distance in ((0, 2.0), (1, 4.0)):
        make_run(sweep, f"td3_fifo_biped_s{seed}", algo="td3", seed=seed, distance=distance, returns=[1.0, 2.0],
                 buffer="fifo", buffer_transitions=100_000)
    make_run(sweep, "td3_fifo1e6_biped_s0", algo="td3", seed=0, distance=5.0, returns=[1.0, 2.0], buffer="fifo",
             buffer_transitions=1_000_000)
    assert main([str(sweep)]) == 0
    rows = {r["method"]: r for r in read_table(sweep / "report" / "table3.csv") if r["source"] == "measured"}
    assert set(rows) == {"td3+fifo", "td3+fifo1e6"}
    assert float(rows["td3+fifo"]["distance_m_mean"]) == 3.0 and float(rows["td3+fifo1e6"]["distance_m_mean"]) == 5.0
    assert rows["td3+fifo1e6"]["label"] == "TD3 (FIFO buffer of 1e6 transitions; beyond the paper)"


def test_guided_runs_that_imitate_by_other_weights_are_methods_of_their_own(tmp_path):
    """Eq. 25's precision weights and least squares are not averaged into one row; a run made before
    results.json named the weighting is identified by its saved config."""
    sweep = tmp_path / "sweep"
    make_run(sweep, "gps_mpc_biped_s0", algo="gps", seed=0, distance=1.0, returns=[1.0, 2.0], expert="mpc",
             imitation_weights="precision")
    make_run(sweep, "gps_mpc_biped_s0_uniform", algo="gps", seed=0, distance=3.0, returns=[1.0, 2.0],
             expert="mpc", imitation_weights="uniform")
    make_run(sweep, "gps_mpc_biped_s1_uniform_old", algo="gps", seed=1, distance=5.0, returns=[1.0, 2.0],
             expert="mpc", config_imitation_weights="uniform")
    assert main([str(sweep)]) == 0
    rows = {r["method"]: r for r in read_table(sweep / "report" / "table3.csv") if r["source"] == "measured"}
    assert set(rows) == {"gps+mpc", "gps+mpc+uniform"}
    assert float(rows["gps+mpc"]["distance_m_mean"]) == 1.0
    assert float(rows["gps+mpc+uniform"]["distance_m_mean"]) == 4.0  # seeds 0 and 1
    assert rows["gps+mpc+uniform"]["label"] == "GPS (MPC expert, least-squares imitation)"


@pytest.mark.parametrize(("args", "expected"), [
    (("td3", None, "fifo", None), "td3+fifo"), (("td3", None, "fifo", 100_000), "td3+fifo"),
    (("sac", None, "weighted", 1_000_000), "sac+weighted1e6"), (("td3", None, "fifo", 250_000), "td3+fifo250000"),
    (("td3", None, "fifo", 20_000), "td3+fifo2e4"), (("ppo", None, "weighted", 1_000_000), "ppo"),
    (("gps", "mpc", None, None), "gps+mpc"),
    # as YAML and JSON may give them: strings, whole floats; anything else names no size
    (("td3", None, "fifo", "1e6"), "td3+fifo1e6"), (("td3", None, "fifo", "100000"), "td3+fifo"),
    (("td3", None, "fifo", 1e6), "td3+fifo1e6"), (("td3", None, "fifo", True), "td3+fifo"),
    (("td3", None, "fifo", "lots"), "td3+fifo"), (("td3", None, "fifo", 1.5), "td3+fifo"),
    # the imitation's weighting names a variant unless it is Eq. 25's
    (("gps", "mpc", None, None, "uniform"), "gps+mpc+uniform"),
    (("wnepo", "lqr", None, None, "clipped"), "wnepo+clipped"),
    (("we_gps", "mpc", None, None, "precision"), "we_gps+mpc"), (("ppo", None, None, None, None), "ppo"),
    # so does a σ set at the switch to PPO; null (or a non-number) names none
    (("wnepo", "mpc", None, None, "uniform", 0.6), "wnepo+mpc+uniform+std0.6"),
    (("gps_ppo", "lqr", None, None, None, 1), "gps_ppo+std1"), (("gps_ppo", None, None, None, None, None), "gps_ppo"),
    (("gps_ppo", None, None, None, None, True), "gps_ppo"),
])
def test_method_ids(args, expected):
    assert method_id(*args) == expected


@pytest.mark.parametrize(("algo", "expected"), [
    ("wnepo+mpc+uniform+std0.6", "WNEPO (MPC expert, least-squares imitation, σ 0.6 at the switch)"),
    ("gps_ppo+std1", "GPS-PPO (σ 1 at the switch)"), ("gps+stdev", "GPS (stdev)"), ("gps+mpc", "GPS (MPC expert)"),
])
def test_labels_name_each_variant(algo, expected):
    assert label(algo) == expected


def test_time_to_walk_and_wnepos_sample_efficiency_over_ppo_seed_by_seed(tmp_path):
    sweep = tmp_path / "sweep"
    # Walking: the mean of the last 100 episodes covers >= 3 m, so 4 m episodes from episode k walk at k + 74.
    for algo, seed, start in (("wnepo", 0, 101), ("wnepo", 1, 201), ("wnepo", 2, None),
                              ("ppo", 0, 301), ("ppo", 1, 801), ("ppo", 2, 501)):
        make_run(sweep, f"{algo}_biped_s{seed}", algo=algo, seed=seed, distance=4.0, returns=[1.0] * 1000,
                 walks_from=start)
    assert main([str(sweep)]) == 0
    report = sweep / "report"
    rows = {r["method"]: r for r in read_table(report / "table3.csv") if r["source"] == "measured"}
    assert rows["wnepo"]["time_to_walk"] == "225 ± 71 (2 of 3 seeds)"  # 175 and 275
    assert float(rows["ppo"]["time_to_walk_mean"]) == pytest.approx((375 + 875 + 575) / 3)
    assert rows["ppo"]["walked_seeds"] == "3"
    runs = {r["run"]: r for r in read_table(report / "runs.csv")}
    assert runs["wnepo_biped_s0"]["time_to_walk_episode"] == "175"
    assert runs["wnepo_biped_s2"]["time_to_walk_episode"] == ""  # never walked
    efficiency = json.loads((report / "summary.json").read_text())["sample_efficiency"]
    assert efficiency["ratios"] == {"0": pytest.approx(175 / 375), "1": pytest.approx(275 / 875)}  # seed 2: never
    assert efficiency["ratio"]["mean"] == pytest.approx((175 / 375 + 275 / 875) / 2)
    assert efficiency["ratio"]["std"] == pytest.approx(abs(175 / 375 - 275 / 875) / math.sqrt(2))
    assert efficiency["ratio_of_means"] == pytest.approx((175 + 275) / (375 + 875))
    assert efficiency["left_out"] == {"2": "WNEPO never walked"}
    md = (report / "table3.md").read_text()
    assert ("WNEPO's time to walk over PPO's on the seeds where both walked: 0.39 ± 0.11 (mean ± std of the "
            "per-seed ratios over 2 seeds: seed 0: 0.47, seed 1: 0.31); ratio of the mean times on those seeds "
            "0.36; seed 2 left out: WNEPO never walked; for reference, the paper's ratio of convergence episodes "
            "(a different measure: Table 3's column) is 0.51 (1900 / 3700).") in md


def test_one_report_over_two_sweeps_names_each_run_by_its_sweep(tmp_path, capsys):
    lqr, mpc = tmp_path / "paper_48k", tmp_path / "paper_48k_mpc"
    make_run(lqr, "gps_biped_s0", algo="gps", seed=0, distance=0.1, returns=[1.0, 2.0])
    make_run(mpc, "gps_mpc_biped_s0", algo="gps", seed=0, distance=0.7, returns=[1.0, 2.0], expert="mpc")
    assert main([str(lqr), str(mpc)]) == 2  # several folders need --out
    assert "needs --out" in capsys.readouterr().err
    out = tmp_path / "both"
    assert main([str(lqr), str(mpc), "--out", str(out)]) == 0
    runs = {r["run"]: r["algo"] for r in read_table(out / "runs.csv")}
    assert runs == {"paper_48k/gps_biped_s0": "gps", "paper_48k_mpc/gps_mpc_biped_s0": "gps+mpc"}
    assert "From `paper_48k + paper_48k_mpc`" in (out / "table3.md").read_text()


def test_identical_curves_are_drawn_apart_and_labelled(tmp_path, monkeypatch):
    """GPS and WE-GPS give the same curves while the buffer never evicts: the second must not hide the first."""
    iterations = [{"iteration": k, "episodes": 5 * k, "env_steps": 2000 * k, "controller_return": 10.0 * k,
                   "controller_distance_m": 0.1 * k, "policy_return": "", "policy_distance_m": "", "eta": 1.0,
                   "kl": ""} for k in range(1, 4)]
    returns = [float(e) for e in range(1, 41)]
    for algo in ("gps", "we_gps"):
        make_run(tmp_path, f"{algo}_biped_s0", algo=algo, seed=0, distance=1.0, returns=returns,
                 iterations=iterations)
    make_run(tmp_path, "ppo_biped_s0", algo="ppo", seed=0, distance=1.0, returns=[r + 1 for r in returns])
    drawn = []
    real_plot = _pyplot().Axes.plot

    def recording_plot(ax, *args, **kwargs):
        drawn.append((kwargs.get("label"), args[2] if len(args) > 2 else "-", kwargs.get("marker")))
        return real_plot(ax, *args, **kwargs)

    monkeypatch.setattr(_pyplot().Axes, "plot", recording_plot)
    assert main([str(tmp_path)]) == 0
    fig8 = [d for d in drawn if d[0] and "(n=1)" in d[0] and "controllers" not in d[0]]
    labels = [d[0] for d in fig8]
    assert any("WE-GPS" in text and "identical to GPS" in text for text in labels), labels
    assert not any("PPO" in text and "identical" in text for text in labels)  # different curves: no note
    we_gps = next(d for d in fig8 if "identical" in d[0])
    assert we_gps[1] == "--" and we_gps[2] is not None


def test_a_runs_figures_are_the_reports_over_that_run_and_name_every_iteration(tmp_path, monkeypatch):
    from wnepo.reporting.figures import write_run_figures

    run = tmp_path / "gps_biped_s0"
    run.mkdir()
    iterations = [{"iteration": k, "controller_return": 10.0 * k, "controller_distance_m": 0.1 * k,
                   "policy_return": 5.0 * k, "policy_distance_m": "", "deterministic_return": 9.0 * k}
                  for k in range(3)]
    imitation = [{"iteration": k, "epoch": e, "rmse": 1.0 / (e + k)} for k in range(3) for e in range(1, 4)]
    for name, rows in (("iterations.csv", iterations), ("imitation.csv", imitation)):
        with (run / name).open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    drawn = []
    real_plot = _pyplot().Axes.plot

    def recording_plot(ax, *args, **kwargs):
        drawn.append((kwargs.get("label"), list(args[1]) if len(args) > 1 else None))
        return real_plot(ax, *args, **kwargs)

    monkeypatch.setattr(_pyplot().Axes, "plot", recording_plot)
    written = write_run_figures(run, "gps", "gps (fitted dynamics), seed 0")
    assert [p.name for p in written] == ["fig4.png", "fig5.png"] and all(p.is_file() for p in written)
    fig4 = [(text, ys) for text, ys in drawn if text and "iteration" not in text]
    assert fig4 == [("GPS controllers (n=1)", [0.0, 10.0, 20.0]), ("GPS policy (n=1)", [0.0, 5.0, 10.0]),
                    ("GPS noise-free controllers (n=1)", [0.0, 9.0, 18.0]),
                    ("GPS controllers (n=1)", [0.0, 0.1, 0.2])]  # distance: the policy's column is empty
    fig5 = [(text, ys) for text, ys in drawn if text and "iteration" in text]
    assert [text for text, _ in fig5] == [f"GPS iteration {k}" for k in range(3)]
    assert fig5[2][1] == pytest.approx([1 / 3, 1 / 4, 1 / 5])


def test_fig8_panels_group_methods_whose_spans_are_within_ten_times():
    spans = {"ilqg": 130.0, "ppo": 1400.0, "gps": 120.0, "ilqg+mpc": 4.0, "wnepo": 700.0}
    assert span_panels(spans) == [["ppo", "wnepo"], ["ilqg", "gps"], ["ilqg+mpc"]]
    assert span_panels({"ppo": 100.0, "we_ppo": 10.0}) == [["ppo", "we_ppo"]]  # exactly 10x: one axis


@given(st.dictionaries(st.text(min_size=1, max_size=4), st.floats(1.0, 1e5), min_size=1, max_size=12))
def test_fig8_panels_hold_every_method_once_within_the_ratio(spans):
    panels = span_panels(spans)
    assert sorted(n for panel in panels for n in panel) == sorted(spans)
    for panel in panels:
        assert min(spans[n] for n in panel) * FIG8_SPAN_RATIO >= max(spans[n] for n in panel)
    tops = [max(spans[n] for n in panel) for panel in panels]
    assert tops == sorted(tops, reverse=True)


def test_variants_of_one_method_are_drawn_apart():
    """A method's variants share its colour, so each needs a line and marker of its own."""
    families = [["gps", "gps+mpc", "gps+mpc+uniform", "gps+uniform", "gps+clipped"],
                ["td3", "td3+fifo", "td3+fifo1e6", "td3+weighted", "td3+weighted1e6"]]
    for family in families:
        styles = [(_variant_line(m), _variant_marker(m, "o")) for m in family]
        assert len(set(styles)) == len(family), dict(zip(family, styles, strict=True))


def test_a_seed_repeated_within_a_method_is_noted(tmp_path):
    """Runs that differ in a setting the method's id does not name would be averaged as seeds: say so."""
    sweep = tmp_path / "sweep"
    make_run(sweep, "gps_mpc_biped_s0", algo="gps", seed=0, distance=1.0, returns=[1.0, 2.0], expert="mpc")
    make_run(sweep, "gps_mpc_biped_s0_epochs100", algo="gps", seed=0, distance=2.0, returns=[1.0, 2.0], expert="mpc")
    make_run(sweep, "gps_mpc_biped_s1", algo="gps", seed=1, distance=2.0, returns=[1.0, 2.0], expert="mpc")
    assert main([str(sweep)]) == 0
    text = (sweep / "report" / "table3.md").read_text()
    assert text.count("seed 0 of gps+mpc appears in 2 runs") == 2
    assert "seed 1 of gps+mpc appears" not in text


def test_the_cap_that_ended_each_run_is_listed_per_method(tmp_path):
    """results.json's stop_reason and episodes, seed by seed, under the method's label; a run from before the key
    says so rather than passing for a full one, unless it spent its config's budget.episodes (only that cap
    stops a run exactly there)."""
    sweep = tmp_path / "sweep"
    for name, algo, seed, reason in [("gps_biped_s1", "gps", 1, "budget.episodes"), ("gps_biped_s0", "gps", 0,
                                      "converged"), ("ppo_biped_s0", "ppo", 0, None), ("ppo_biped_s1", "ppo", 1, None),
                                     ("ppo_biped_s2", "ppo", 2, None)]:
        run = make_run(sweep, name, algo=algo, seed=seed, distance=1.0, returns=[1.0] * (3 + seed))
        if reason:
            results = json.loads((run / "results.json").read_text())
            (run / "results.json").write_text(json.dumps({**results, "stop_reason": reason}))
        if algo == "ppo" and seed > 0:  # seed 1 spent its budget of 4 episodes, seed 2 stopped at 5 of 9
            with (run / ".hydra" / "config.yaml").open("a") as config:
                config.write(f"budget:\n  episodes: {4 if seed == 1 else 9}\n")
    assert main([str(sweep)]) == 0
    text = (sweep / "report" / "table3.md").read_text()
    section = text.split("## What ended each run")[1].split("##")[0]
    assert "- GPS: seed 0: `converged` at episode 3; seed 1: `budget.episodes` at episode 4" in section
    assert ("- PPO: seed 0: not recorded at episode 3; seed 1: `budget.episodes` (from its config) at "
            "episode 4; seed 2: not recorded at episode 5") in section
    assert section.index("- GPS:") < section.index("- PPO:")  # the paper's order

"""``intent-decision reproduce --quick`` on checkpoints made in a tmp dir."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from intent_decision.cli import main
from intent_decision.distributed import plan as pl
from intent_decision.distributed import reproduce as rp
from intent_decision.evaluation import tables
from intent_decision.learning.baselines import train_baseline
from intent_decision.methods import TRAINED

SCENARIO = "straight_road"


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """sb3_ppo with two seeds (seed aggregation) and sb3_dqn with one, tiny budgets."""
    root = tmp_path_factory.mktemp("repro")
    tiny = {
        "sb3_ppo": {"n_steps": 64, "n_epochs": 1, "net_arch": [16]},
        "sb3_dqn": {"learning_starts": 64, "buffer_size": 500, "net_arch": [16]},
    }
    for method, seeds in (("sb3_ppo", (1, 2)), ("sb3_dqn", (1,))):
        for seed in seeds:
            run = pl.run_dir_of(root / "runs", SCENARIO, method, seed)
            train_baseline(method, SCENARIO, 128, seed, run, config=tiny[method], progress=False)
            pl.export_checkpoint(run, method, seed, root / "ckpt" / SCENARIO)
    return root / "ckpt"


def test_find_checkpoints_layout(tmp_path):
    d = tmp_path / SCENARIO
    d.mkdir()
    for name in ("ours_seed1.pt", "ours_seed2.pt", "sb3_a2c.zip", "sb3_ppo.pt", "notes.txt"):
        (d / name).write_text("x")
    found = pl.find_checkpoints(tmp_path, SCENARIO)
    assert [s for s, _ in found["ours"]] == [1, 2]
    assert [s for s, _ in found["sb3_a2c"]] == [None]
    assert "sb3_ppo" not in found  # wrong suffix for an SB3 method


def test_aggregate_over_seeds():
    agg = tables.aggregate([60.0, 70.0, 80.0])
    assert agg["mean"] == pytest.approx(70.0) and agg["std"] == pytest.approx(10.0)
    assert agg["ci_low"] < 70.0 < agg["ci_high"]
    one = tables.aggregate([50.0], single_ci=[40.0, 60.0])
    assert (one["std"], one["ci_low"], one["ci_high"]) == (0.0, 40.0, 60.0)
    assert tables.aggregate([None])["mean"] is None


def test_plan_from_config():
    plan = pl.load_plan()
    assert plan.seeds["sb3_dqn"] == [1] and len(plan.seeds["ours"]) >= 2
    assert set(plan.timesteps) == {
        "straight_road",
        "intersection_v0",
        "intersection_v1",
        "roundabout",
    }
    assert (plan.eval_episodes, plan.eval_seed) == (100, 10000)


def test_plan_seeds_per_scenario(tmp_path):
    """A method trained on some scenarios only lists its seeds per scenario."""
    path = tmp_path / "plan.yaml"
    path.write_text(
        "reproduce:\n  seeds: {ours: [1, 2], ours_teacher: {roundabout: [3]}}\n"
        "  timesteps: {roundabout: 100, straight_road: 200}\n"
    )
    plan = pl.load_plan(path)
    assert plan.seeds_for("ours", "straight_road") == [1, 2]
    assert plan.seeds_for("ours_teacher", "roundabout") == [3]
    assert plan.seeds_for("ours_teacher", "straight_road") == []
    runs = pl.plan_runs(plan, ["straight_road", "roundabout"], tmp_path / "runs")
    assert [(r.method, r.scenario, r.seed) for r in runs] == [
        ("ours", "straight_road", 1),
        ("ours", "straight_road", 2),
        ("ours", "roundabout", 1),
        ("ours", "roundabout", 2),
        ("ours_teacher", "roundabout", 3),
    ]
    path.write_text(
        "reproduce:\n  seeds: {ours_teacher: {nowhere: [1]}}\n  timesteps: {roundabout: 100}\n"
    )
    with pytest.raises(ValueError, match=r"ours_teacher on scenario.*without timesteps: nowhere"):
        pl.load_plan(path)


def test_plan_is_what_the_repository_ships():
    """Full `reproduce` retrains exactly the shipped runs, with their budgets."""
    plan = pl.load_plan()
    root = tables.default_paper_table().parents[1] / "checkpoints"
    for scenario, budget in plan.timesteps.items():
        found = pl.find_checkpoints(root, scenario, TRAINED)
        planned = {m: plan.seeds_for(m, scenario) for m in plan.seeds}
        assert {m: sorted(s for s, _ in runs) for m, runs in found.items()} == {
            m: s for m, s in planned.items() if s
        }
        for runs in found.values():
            for _, path in runs:
                steps = pl.train_budget(path)
                assert budget <= steps < budget + 2048, (path, steps)


def _reproduce_quick(checkpoints, out, *extra: str) -> int:
    """``intent-decision reproduce --quick`` of SCENARIO, 5 episodes, on the checkpoints
    under ``checkpoints`` into ``out`` (``extra``: more arguments); its exit status."""
    argv = ["reproduce", "--quick", "--scenarios", SCENARIO, "--episodes", "5", *extra]
    return main([*argv, "--checkpoints", str(checkpoints), "--out", str(out), "--no-progress"])


def test_reproduce_quick(checkpoints, tmp_path, capsys):
    out = tmp_path / "results"
    rc = _reproduce_quick(checkpoints, out, "--seed", "10000")
    assert rc == 0
    with (out / "table2.csv").open() as fh:
        rows = {r["method"]: r for r in csv.DictReader(fh)}
    assert tuple(rows["sb3_ppo"]) == tables.TABLE_COLUMNS
    assert set(rows) == {"sb3_ppo", "sb3_dqn"}
    ppo, dqn = rows["sb3_ppo"], rows["sb3_dqn"]
    assert (ppo["n_seeds"], ppo["seeds"], dqn["n_seeds"]) == ("2", "1 2", "1")
    assert (ppo["episodes"], ppo["eval_seed_first"], ppo["eval_seed_last"]) == (
        "5",
        "10000",
        "10004",
    )
    assert int(ppo["train_timesteps"]) >= 128
    for row in rows.values():
        for metric in ("success", "safety"):
            lo, mean, hi = (float(row[f"{metric}_{k}"]) for k in ("ci_low", "mean", "ci_high"))
            assert 0.0 <= lo <= mean <= hi <= 100.0
    md = (out / "table2.md").read_text()
    assert f"## {SCENARIO}" in md and "| sb3_ppo | 2 |" in md
    assert "| 75 | 70 | 81 |" in md  # the paper's PPO row, straight road
    overview = md.split("## Overview", 1)[1].split("## ", 1)[0]
    assert (
        "| sb3_ppo (seeds: 2) |" in overview and "| *paper Ours* | *93* | *86* | *95* |" in overview
    )
    assert (out / "eval" / SCENARIO / "sb3_ppo_seed1.json").is_file()
    assert (out / f"curves_{SCENARIO}.png").is_file()
    assert "table2.md" in capsys.readouterr().out


def test_reproduce_quick_without_checkpoints(tmp_path, capsys):
    rc = _reproduce_quick(tmp_path, tmp_path / "r")
    assert rc == 2
    assert "no checkpoints" in capsys.readouterr().err


def test_paper_table_shipped_in_repo():
    paper = tables.load_paper_table()
    assert paper[("Ours", "roundabout")] == {"success": 93.0, "efficiency": 92.0, "safety": 96.0}
    assert len(paper) == 16
    assert tables.default_paper_table().parts[-2:] == ("results", "paper_table2.csv")


def test_plan_runs_are_the_plan(tmp_path):
    """One run spec per trained method x scenario x seed of the plan (derived methods are
    evaluated, never trained), in the train CLI's run-dir layout, absolute."""
    plan = pl.Plan(
        seeds={"ours": [1, 2], "sb3_dqn": [4]},
        timesteps={SCENARIO: 5000},
        config={"ours": {"n_steps": 64}},
    )
    specs = pl.plan_runs(plan, [SCENARIO], tmp_path / "runs", ("sb3_dqn", "ours", "ours_shield"))
    assert [(s.method, s.seed, s.timesteps) for s in specs] == [
        ("sb3_dqn", 4, 5000),
        ("ours", 1, 5000),
        ("ours", 2, 5000),
    ]
    assert specs[1].run_dir == str(pl.run_dir_of(tmp_path / "runs", SCENARIO, "ours", 1))
    assert specs[1].config == {"n_steps": 64} and specs[0].config == {}
    with pytest.raises(ValueError, match="no timesteps for scenario 'roundabout'"):
        pl.plan_runs(plan, ["roundabout"], tmp_path / "runs", ("ours",))


def test_reproduce_quick_parallel_is_identical(checkpoints, tmp_path):
    tables = []
    for jobs in ("1", "2"):
        out = tmp_path / f"r{jobs}"
        argv = [
            "reproduce",
            "--quick",
            "--scenarios",
            SCENARIO,
            "--episodes",
            "3",
            "--checkpoints",
            str(checkpoints),
            "--out",
            str(out),
            "--no-progress",
            "--methods",
            "sb3_ppo",
            "--jobs",
            jobs,
        ]
        assert main(argv) == 0
        tables.append((out / "table2.csv").read_text())
    assert tables[0] == tables[1]


def test_reproduce_full_mode_tiny_plan(tmp_path):
    plan = tmp_path / "plan.yaml"
    plan.write_text(
        "reproduce:\n  seeds: {sb3_dqn: [4]}\n  timesteps: {straight_road: 96}\n"
        "  eval_episodes: 2\n  eval_seed: 20000\n"
    )
    runs, out = tmp_path / "runs", tmp_path / "results"
    argv = [
        "reproduce",
        "--scenarios",
        SCENARIO,
        "--methods",
        "sb3_dqn",
        "--config",
        str(plan),
        "--runs",
        str(runs),
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(argv) == 0
    run_dir = runs / SCENARIO / "sb3_dqn_s4"
    assert (run_dir / "final.zip").is_file() and (run_dir / "metrics.csv").is_file()
    assert (runs / "checkpoints" / SCENARIO / "sb3_dqn_seed4.metrics.csv").is_file()
    with (out / "table2.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert (row["method"], row["seeds"], row["train_timesteps"]) == ("sb3_dqn", "4", "96")
    assert (row["eval_seed_first"], row["episodes"]) == ("20000", "2")
    mtime = (run_dir / "final.zip").stat().st_mtime
    assert main(argv) == 0  # a finished run is reused, not retrained
    assert (run_dir / "final.zip").stat().st_mtime == mtime


def test_reproduce_reuses_evaluations_of_unchanged_checkpoints(checkpoints, tmp_path, monkeypatch):
    out = tmp_path / "results"
    rows = rp.evaluate_checkpoints(checkpoints, [SCENARIO], 3, 10000, out, progress=False)
    calls = []
    real = rp._evaluate_one

    def counting(*args):
        calls.append(args[2])
        return real(*args)

    monkeypatch.setattr(rp, "_evaluate_one", counting)
    again = rp.evaluate_checkpoints(checkpoints, [SCENARIO], 3, 10000, out, progress=False)
    assert calls == [] and again == rows, "unchanged checkpoints are not evaluated again"
    rp.evaluate_checkpoints(checkpoints, [SCENARIO], 4, 10000, out, progress=False)
    assert len(calls) == 3, "another episode count is a new evaluation"
    calls.clear()
    report = out / "eval" / SCENARIO / "sb3_dqn_seed1.json"
    report.write_text(
        report.read_text().replace('"checkpoint_sha256": "', '"checkpoint_sha256": "x')
    )
    rp.evaluate_checkpoints(checkpoints, [SCENARIO], 4, 10000, out, progress=False)
    assert [p.rsplit("/", 1)[-1] for p in calls] == ["sb3_dqn_seed1.zip"]


def test_paired_differences_and_reference_rows(tmp_path):
    """ours - ppo_ablation paired over (seed, episode): discordant counts and McNemar p."""
    folder = tmp_path / "eval" / "intersection_v0"
    folder.mkdir(parents=True)

    def report(successes):
        return {"episodes": [{"seed": 10000 + i, "success": s} for i, s in enumerate(successes)]}

    # seed 1: ours solves episodes 0-5, the ablation 0-1 and 6; seed 2: both all but one
    (folder / "ours_seed1.json").write_text(json.dumps(report([True] * 6 + [False] * 4)))
    (folder / "ppo_ablation_seed1.json").write_text(
        json.dumps(report([True, True, False, False, False, False, True, False, False, False]))
    )
    (folder / "ours_seed2.json").write_text(json.dumps(report([True] * 9 + [False])))
    (folder / "ppo_ablation_seed2.json").write_text(json.dumps(report([True] * 9 + [False])))
    (d,) = tables.paired_differences(tmp_path, ["intersection_v0"], [("ours", "ppo_ablation")])
    assert (d["episodes"], d["only_a"], d["only_b"]) == (20, 4, 1)
    assert d["diff"] == pytest.approx(15.0)
    assert d["p"] == pytest.approx(0.375)  # 2 * P(X <= 1), X ~ Bin(5, 1/2)
    # the same pairs from the experiments' script, named by their files
    for f in folder.glob("*.json"):
        f.rename(folder / f"intersection_v0_{f.name}")
    script = Path(__file__).parents[1] / "scripts" / "experiments" / "paired.py"
    cmd = [
        sys.executable,
        str(script),
        str(folder / "*_ours_seed*.json"),
        "_ours_",
        "_ppo_ablation_",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    assert (
        "intersection_v0: 2 pairs, 20 episodes, a - b +15.0 points (4 / 1 discordant), p = 0.375"
        in out
    )
    bad = subprocess.run([*cmd[:3], "_ours_", "_dqn_"], capture_output=True, text=True)
    assert bad.returncode == 2 and "no counterpart" in bad.stderr
    for f in folder.glob("*.json"):
        f.rename(folder / f.name.removeprefix("intersection_v0_"))
    ref = tmp_path / "reference"
    ref.mkdir()
    summary = {"success_rate": 0.9, "efficiency": 0.8, "safety": 0.95, "episodes": 100}
    (ref / "intersection_v0_lookahead.json").write_text(json.dumps({"summary": summary}))
    (row,) = tables.reference_rows(tmp_path, ["intersection_v0"])
    assert row["policy"] == "lookahead" and row["success_rate"] == 0.9
    text = "\n".join(tables._extra_sections(tmp_path, ["intersection_v0"]))
    assert "| ours - ppo_ablation | intersection_v0 | 20 | +15.0 | 4 | 1 | 0.375 |" in text
    assert "| lookahead | intersection_v0 | 100 | 90.0 | 80.0 | 95.0 |" in text

"""Training on Ray: a plan's runs as tasks (interrupted, resumed, retried), sweeps, the
``ray`` env layout, and Ray kept out of every other import. One local Ray with 2 CPUs
for the module."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from model_sizes import SMALL

from intent_decision.cli import main
from intent_decision.distributed import plan as pl
from intent_decision.distributed import sweep as sw
from intent_decision.distributed.executor import ClusterOptions, execute_runs
from intent_decision.distributed.runs import RunSpec, run_state

SCENARIO = "straight_road"
#: ours with 64-step rollouts (2 envs x 32 steps), one epoch, a checkpoint per rollout
TINY_OURS = {"model": SMALL, "n_steps": 32, "n_epochs": 1, "checkpoint_every": 1}


def _steps(run_dir) -> list[int]:
    with (run_dir / "metrics.csv").open() as fh:
        return [int(float(row["global_step"])) for row in csv.DictReader(fh)]


def test_plan_interrupted_resumes_without_retraining_the_finished_run(local_ray, tmp_path):
    """A two-run plan: interrupted (the driver's KeyboardInterrupt) while the second run
    trains, after the first finished; run again, the first is not retrained and the
    second resumes from its last checkpoint; `reproduce` then evaluates both."""
    plan_file = tmp_path / "plan.yaml"
    plan_file.write_text(
        "reproduce:\n"
        "  seeds: {ours: [1, 2]}\n"
        f"  timesteps: {{{SCENARIO}: 384}}\n"
        "  eval_episodes: 1\n"
        "  eval_seed: 20000\n"
        f"  config: {{ours: {json.dumps(TINY_OURS)}}}\n"
    )
    runs = tmp_path / "runs"
    plan = pl.load_plan(plan_file)
    first, second = pl.plan_runs(plan, [SCENARIO], runs, ("ours",))

    def interrupt(status):
        if first.name in status["done"] and second.latest_checkpoint.is_file():
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        execute_runs(
            [first, second],
            ClusterOptions(max_concurrent=1, poll_s=0.1),
            progress=False,
            on_poll=interrupt,
        )
    assert run_state(first) == "finished"
    assert run_state(second) == "resumable" and not second.final_checkpoint.is_file()
    finished = first.final_checkpoint.stat().st_mtime_ns, first.final_checkpoint.read_bytes()
    interrupted_at = _steps(second.final_checkpoint.parent)[-1]
    assert interrupted_at < 384

    out = tmp_path / "results"
    argv = ["reproduce", "--scenarios", SCENARIO, "--methods", "ours", "--config"]
    argv += [str(plan_file), "--runs", str(runs), "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert (first.final_checkpoint.stat().st_mtime_ns, first.final_checkpoint.read_bytes()) == (
        finished
    ), "the finished run is not trained again"
    steps = _steps(second.final_checkpoint.parent)
    assert steps[-1] == 384 and steps[0] == 64 and set(steps) == set(range(64, 385, 64))
    assert "resumed from" in (second.final_checkpoint.parent / "train.log").read_text()
    assert pl.train_budget(second.final_checkpoint) == 384
    with (out / "table2.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert (row["method"], row["seeds"], row["episodes"]) == ("ours", "1 2", "1")
    log = (runs / "jobs.log").read_text()
    assert log.count("end rc=0 ours straight_road s2 384") == 1


def test_a_failing_run_is_retried_then_reported(local_ray, tmp_path, capsys):
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where the run dir should be")
    spec = RunSpec("sb3_dqn", SCENARIO, 1, 96, str(blocked))
    (report,) = execute_runs([spec], ClusterOptions(max_retries=1, poll_s=0.1), progress=False)
    assert (report.status, report.attempts) == ("failed", 2)
    assert "FileExistsError" in report.error or "exists" in report.error
    # reproduce: reported, not evaluated, exit status 1
    plan = tmp_path / "plan.yaml"
    plan.write_text(f"reproduce:\n  seeds: {{sb3_dqn: [1]}}\n  timesteps: {{{SCENARIO}: 96}}\n")
    (tmp_path / "runs" / SCENARIO).mkdir(parents=True)
    (tmp_path / "runs" / SCENARIO / "sb3_dqn_s1").write_text("in the way")
    argv = ["reproduce", "--scenarios", SCENARIO, "--methods", "sb3_dqn", "--config", str(plan)]
    argv += ["--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--no-progress"]
    assert main([*argv, "--max-retries", "0"]) == 1
    err = capsys.readouterr().err
    assert "failed   straight_road/sb3_dqn_s1 (1 attempt" in err and "1 of 1 run(s) failed" in err
    assert not (tmp_path / "out" / "table2.csv").exists()


def test_ray_layout_collects_the_collectors_rollout(local_ray):
    """Same seeds, same rollout as the `collectors` layout (env 1 stepped by a Ray
    actor), and the learner's new weights reach the actor before the next rollout."""
    from intent_decision.learning.collectors import make_collector
    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.ray_collectors import RayCollector
    from intent_decision.learning.rollout import scenario_env_factory
    from intent_decision.models import IntentModel
    from intent_decision.scenarios import get_scenario

    factory = scenario_env_factory(SCENARIO, duration=4.0)  # 20 decisions
    torch.manual_seed(0)
    model = IntentModel(JointPPOConfig(model=SMALL).model_config(8, 0.2)).eval()
    sm = get_scenario(SCENARIO).state_matrix
    out = {}
    for layout in ("collectors", "ray"):
        collector = make_collector(factory, 2, model, sm, run_seed=3, layout=layout)
        try:
            torch.manual_seed(5)
            buf, eps = collector.collect(45)  # resets in both envs
            out[layout] = (buf, sorted((e.env_index, e.seed, e.length) for e in eps))
            out[layout] += (list(collector.seeds_used),)
            if layout == "ray":
                assert isinstance(collector, RayCollector)
                assert collector.slices == [range(0, 1), range(1, 2)]
                with torch.no_grad():  # an update: one maneuver made certain
                    model.actor.head[2].bias.copy_(torch.tensor([0.0, 0.0, 0.0, 50.0, 0.0]))
                again, _ = collector.collect(5)
                assert (again.actions == 3).all()
        finally:
            collector.close()
    (a, eps_a, seeds_a), (b, eps_b, seeds_b) = out["collectors"], out["ray"]
    assert len(eps_a) >= 4 and eps_a == eps_b and seeds_a == seeds_b
    for name in ("actions", "states", "rewards", "terminated", "truncated", "ids"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_allclose(a.intentions, b.intentions, atol=1e-5)
    np.testing.assert_allclose(a.logprobs, b.logprobs, atol=1e-6)
    np.testing.assert_allclose(a.values, b.values, atol=1e-5)


def test_sweep_trains_and_evaluates_each_point(local_ray, tmp_path, capsys):
    argv = ["sweep", "--tag", "t", "--scenarios", SCENARIO, "--methods", "sb3_dqn"]
    argv += ["--timesteps", "96", "--set", "learning_starts=32", "--set", "net_arch=[16]"]
    argv += ["--reward", "w_col=-5,-20", "--episodes", "1", "--no-progress"]
    argv += ["--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    assert main(argv) == 0
    with (tmp_path / "out" / "t" / "sweep.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["point"] for r in rows] == ["w_col=-5", "w_col=-20"]
    for point in ("w_col=-5", "w_col=-20"):
        run = tmp_path / "runs" / "t" / point / SCENARIO / "sb3_dqn_s1"
        config = (run / "config.yaml").read_text()
        assert f"w_col: {point.split('=')[1]}" in config and "learning_starts: 32" in config
        assert (tmp_path / "out" / "t" / point / f"{SCENARIO}_sb3_dqn_s1.metrics.csv").is_file()
    capsys.readouterr()
    assert main(argv) == 0  # finished: nothing trained again
    assert "skipped" in capsys.readouterr().out


# --------------------------------------------------------------------------- no Ray needed


def test_sweep_grid_and_bad_arguments(tmp_path, capsys):
    grid = tmp_path / "grid.yaml"
    grid.write_text(
        "tag: g\nscenarios: [straight_road]\nmethods: [ours, sb3_ppo]\nseeds: [1, 2]\n"
        "timesteps: 1000\nconfig: {ent_coef: [0.0, 0.01]}\nreward: {w_col: [-5]}\n"
    )
    g = sw.load_grid(grid)
    points = g.points()
    assert [p[0] for p in points] == ["ent_coef=0.0", "ent_coef=0.01"]
    assert points[1][1:] == ({"ent_coef": 0.01}, {"w_col": -5})
    specs = g.runs(tmp_path / "runs", tmp_path / "out")
    assert len(specs) == 2 * 2 * 2 and specs[0].run_dir.endswith(
        "ent_coef=0.0/straight_road/ours_s1"
    )
    assert sw.split_values("[64,64],[128]") == ["[64,64]", "[128]"]
    bad = [
        (["--timesteps", "10"], "no scenarios"),
        (["--scenarios", "mars", "--timesteps", "10"], "unknown scenario"),
        (["--scenarios", SCENARIO, "--timesteps", "10", "--set", "foo=1"], "unknown config key"),
        (["--scenarios", SCENARIO, "--timesteps", "10", "--set", "ent_coef"], "KEY=V1"),
        (["--scenarios", SCENARIO, "--timesteps", "10", "--reward", "w_x=1"], "reward"),
        (["--grid", str(grid), "--cpus-per-run", "0"], "--cpus-per-run"),
    ]
    for args, message in bad:
        assert main(["sweep", "--dry-run", *args]) == 2, args
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, (args, err)
    assert main(["sweep", "--dry-run", "--grid", str(grid)]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 8


def test_ray_is_imported_only_by_the_ray_code_paths(tmp_path):
    """The core, the CLI's parser, evaluate, the learner and every ROS node import no Ray."""
    code = """
import sys
import intent_decision
from intent_decision.cli import build_parser
build_parser()
import intent_decision.evaluation.evaluate, intent_decision.distributed.reproduce
import intent_decision.learning.joint_ppo, intent_decision.learning.collectors
import intent_decision.learning.transitions
import intent_decision.distributed.executor, intent_decision.distributed.sweep
import intent_decision.ros.sim_bridge_node, intent_decision.ros.predictor_node
import intent_decision.ros.planner_node, intent_decision.ros.decision_node
import intent_decision.ros.trainer_node
print(sorted(m for m in sys.modules if m == "ray" or m.startswith("ray.")))
"""
    ran = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert ran.stdout.strip().splitlines()[-1] == "[]"


def test_bench_ray_rejects_bad_arguments():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "bench_ray.py"
    spec = importlib.util.spec_from_file_location("bench_ray", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    with pytest.raises(SystemExit):
        bench.main(["--steps", "0"])

"""Exact resume: a run interrupted between checkpoints and resumed ends with the weights
and the ``metrics.csv`` of the run never interrupted; the metrics log keeps strictly
increasing steps; the jobs log of a plan records every attempt's end."""

from __future__ import annotations

import csv
import math
import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from model_sizes import SMALL

from intent_decision.distributed.executor import (
    ClusterOptions,
    JobsLog,
    attempt_key,
    execute_runs,
    unended_attempts,
)
from intent_decision.distributed.runs import RunSpec
from intent_decision.learning import (
    CSV_COLUMNS,
    MetricsLogger,
    increasing_rows,
    read_metrics,
    truncate_metrics,
)
from intent_decision.learning.config import JointPPOConfig
from intent_decision.learning.joint_ppo import JointPPO
from intent_decision.learning.learner_checkpoint import unpack_state
from intent_decision.models.checkpoint import load_checkpoint

SCENARIO = "straight_road"
#: the wall-clock columns, which no two runs share
WALL_CLOCK = ("time", "charts/sps")


class Interrupt(KeyboardInterrupt):
    """What the tests raise to stop a run (as Ctrl-C would)."""


def _config(**extra) -> JointPPOConfig:
    """A tiny run: 6 rollouts of 2 envs x 32 steps, a checkpoint every 2 updates; the
    straight road's episodes (40 steps) span the rollouts, so the checkpoints are taken
    mid-episode."""
    fields = {
        "scenario": SCENARIO,
        "total_timesteps": 384,
        "n_steps": 32,
        "n_envs": 2,
        "n_epochs": 1,
        "checkpoint_every": 2,
        "progress_bar": False,
        "seed": 5,
    }
    return JointPPOConfig(**{**fields, **extra})


def _train_interrupted(config: JointPPOConfig, run: Path, after_updates: int, resume: bool):
    """Train, raising :class:`Interrupt` in the update that follows ``after_updates``
    updates (its rollout collected, the update not done), between two checkpoints."""
    learner = JointPPO(config, run, resume=resume, tensorboard=False)
    update = learner.update

    def interrupting(buf):
        if learner.n_updates == after_updates:
            raise Interrupt
        return update(buf)

    learner.update = interrupting
    with pytest.raises(Interrupt):
        learner.train()


def _metrics_rows(run: Path) -> list[dict[str, str]]:
    """The rows of ``metrics.csv`` without the wall-clock columns."""
    with (run / "metrics.csv").open(newline="") as fh:
        return [{k: v for k, v in row.items() if k not in WALL_CLOCK} for row in csv.DictReader(fh)]


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def _check_exact_resume(
    tmp_path: Path, cfg: JointPPOConfig, interrupts: tuple[int, ...] = (3, 5)
) -> None:
    """Interrupted after ``interrupts`` updates (3: the checkpoint of update 2 behind,
    the row of update 3 logged; then 5) and resumed each time: bit for bit the weights
    (every tensor), the optimizers' states and ``metrics.csv`` (all columns but the
    wall-clock ones) of the run never interrupted."""
    full, cut = tmp_path / "full", tmp_path / "interrupted"
    JointPPO(cfg, full, tensorboard=False).train()

    for k, after in enumerate(interrupts):
        _train_interrupted(cfg, cut, after_updates=after, resume=k > 0)
        assert [r["global_step"] for r in _metrics_rows(cut)] == [
            str(64 * u) for u in range(1, after + 1)
        ]
        latest = load_checkpoint(cut / "checkpoints" / "latest.pt").training
        assert latest["global_step"] == 64 * (after - after % cfg.checkpoint_every)
    JointPPO(cfg, cut, resume=True, tensorboard=False).train()

    a, b = _weights(full / "final.pt"), _weights(cut / "final.pt")
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    assert _metrics_rows(cut) == _metrics_rows(full)
    assert read_metrics(cut)["global_step"] == [64.0 * k for k in range(1, 7)]
    opt_a = torch.load(full / "checkpoints" / "latest.pt", weights_only=True)["optimizers"]
    opt_b = torch.load(cut / "checkpoints" / "latest.pt", weights_only=True)["optimizers"]
    for group in ("pred", "actor", "critic"):
        assert opt_a[group]["state"].keys() == opt_b[group]["state"].keys()
        for key, state in opt_a[group]["state"].items():
            for field, value in state.items():
                assert torch.equal(value, opt_b[group]["state"][key][field]), (group, field)


@pytest.mark.parametrize(
    "extra",
    [
        pytest.param({"model": SMALL}, id="ours"),
        pytest.param(
            {"model": {**SMALL, "decision_period": 3, "plan_features": True}},
            id="plan-held-maneuvers",
        ),
    ],
)
def test_interrupted_run_resumes_exactly(tmp_path, extra):
    """The ``collectors`` layout (env 1 in a forked process where there are 2 cores),
    the predictor's update in its subprocess; ours, and ours with the plan features and
    maneuvers held for 3 steps (the checks' and holds' state mid-episode)."""
    _check_exact_resume(tmp_path, _config(**extra))


def test_checkpoints_carry_the_training_state_and_load_for_inference(tmp_path):
    """``latest.pt`` and every ``step_*.pt`` hold the whole training state, under
    ``training["resume_state"]`` (a uint8 tensor: ``weights_only`` loading still works);
    ``final.pt`` is the inference checkpoint it was."""
    from intent_decision.models.agent import IntentAgent

    cfg = _config(model=SMALL, total_timesteps=128)
    run = tmp_path / "run"
    JointPPO(cfg, run, tensorboard=False).train()
    for path in (run / "checkpoints" / "latest.pt", run / "checkpoints" / "step_128.pt"):
        ckpt = load_checkpoint(path, SCENARIO)
        packed = ckpt.training["resume_state"]
        assert packed.dtype == torch.uint8 and ckpt.optimizers is not None
        state = unpack_state(packed)
        assert len(state["envs"]) == 2 and state["predictor_rng"] is not None
        assert all(env.obs is not None for env in state["envs"])
        assert [env.seeds_used for env in state["envs"]] == ckpt.training["seeds_used"]
    final = load_checkpoint(run / "final.pt", SCENARIO)
    assert "resume_state" not in final.training and final.optimizers is None
    assert IntentAgent.load(run / "final.pt", SCENARIO).use_intentions


# ------------------------------------------------------------------------- metrics log


def _write_metrics(run: Path, steps: list[int]) -> None:
    logger = MetricsLogger(run, tensorboard=False)
    for step in steps:
        logger.log(step, {"losses/value": step / 1000})
    logger.close()


def test_resume_truncates_the_metrics_log_to_the_checkpoint(tmp_path):
    """The rows after the checkpoint's step (and a row cut short by a kill) are dropped
    before the resumed run appends: the steps increase strictly."""
    run = tmp_path / "run"
    _write_metrics(run, [64, 128, 192, 256])
    with (run / "metrics.csv").open("a") as fh:
        fh.write("320,1.5,")  # killed mid-row
    logger = MetricsLogger(run, tensorboard=False, append=True, resume_step=128)
    for step in (192, 256, 320):
        logger.log(step, {"losses/value": 1.0})
    logger.close()
    cols = read_metrics(run)
    assert list(cols) == list(CSV_COLUMNS)
    assert cols["global_step"] == [64.0, 128.0, 192.0, 256.0, 320.0]
    assert cols["losses/value"] == [0.064, 0.128, 1.0, 1.0, 1.0]
    # without resume_step, append keeps every row (as before)
    MetricsLogger(run, tensorboard=False, append=True).close()
    assert len(read_metrics(run)["global_step"]) == 5


def test_truncation_repairs_a_log_with_repeated_steps(tmp_path):
    """A log an earlier version's resume left with repeated steps: the rows written last
    win, up to the checkpoint's step."""
    run = tmp_path / "run"
    _write_metrics(run, [512, 1024, 1536, 1536, 2048, 1536, 2048, 2560])
    assert truncate_metrics(run / "metrics.csv", 2048) == 4
    assert read_metrics(run)["global_step"] == [512.0, 1024.0, 1536.0, 2048.0]
    assert truncate_metrics(run / "metrics.csv", 2048) == 0


def test_plot_drops_superseded_rows(tmp_path):
    """The plot code never interpolates on non-increasing steps: of repeated steps it
    draws the rows written last."""
    from intent_decision.learning.plot import curve, plot_runs

    assert increasing_rows([512, 1024, 1536, 1536, 2048]) == [0, 1, 3, 4]
    assert increasing_rows([1, 2, 3, 2, 3, 4]) == [0, 3, 4, 5]
    assert increasing_rows([1.0, math.nan, 2.0]) == [0, 2]
    run = tmp_path / "straight_road" / "ours_s1"
    logger = MetricsLogger(run, tensorboard=False)
    for step, ret in ((512, 1.0), (1024, 2.0), (1536, 3.0), (1536, 4.0), (2048, 5.0)):
        logger.log(step, {"charts/episodic_return": ret})
    logger.close()
    x, y = curve(read_metrics(run), "charts/episodic_return")
    assert x.tolist() == [512, 1024, 1536, 2048] and y.tolist() == [1.0, 2.0, 4.0, 5.0]
    assert (np.diff(x) > 0).all()
    assert plot_runs([run, run], tmp_path / "fig.png").stat().st_size > 1000


# --------------------------------------------------------------------------- jobs log


def _spec(tmp_path: Path, seed: int, label: str = "") -> RunSpec:
    config = {"model": SMALL, "n_steps": 32, "n_epochs": 1, "checkpoint_every": 1}
    run_dir = tmp_path / "runs" / f"ours_s{seed}{label}"
    return RunSpec("ours", SCENARIO, seed, 256, str(run_dir), config=config, label=label)


def test_jobs_log_closes_attempts_left_without_an_end_line(tmp_path):
    """An attempt with a start line and no end line (its driver was killed outright) is
    closed by the next run of the plan, even one that trains nothing (no Ray)."""
    log = JobsLog(tmp_path / "jobs.log")
    a, b, c = _spec(tmp_path, 1), _spec(tmp_path, 2), _spec(tmp_path, 2, "ent_coef=0.1")
    log.start(a)
    log.end(1, a, 3.0, "RuntimeError: boom")  # failed, then retried: killed in the retry
    log.start(a)
    log.start(c)
    log.start(b)
    log.end(0, b, 10.0)
    lines = log.path.read_text().splitlines()
    assert [key for _, key in unended_attempts(lines)] == [attempt_key(a), attempt_key(c)]
    # the run is finished on disk: execute_runs starts no Ray, and closes the two attempts
    done = Path(b.run_dir)
    done.mkdir(parents=True)
    (done / "final.pt").write_bytes(b"")
    (done / "metrics.csv").write_text("global_step\n")
    (report,) = execute_runs([b], progress=False, jobs_log=log.path)
    assert report.status == "skipped"
    lines = log.path.read_text().splitlines()
    assert not unended_attempts(lines)
    closing = [ln.split(" ", 1)[1] for ln in lines if " end unrecorded " in ln]
    assert len(closing) == 2
    assert closing[0].startswith(f"end unrecorded {attempt_key(a)} started=")
    assert closing[1].startswith(f"end unrecorded {attempt_key(c)} started=")
    assert JobsLog(log.path).close_unended() == 0  # nothing left to close


def test_interrupted_run_in_the_ray_layout_resumes_exactly(local_ray, tmp_path):
    """The ``ray`` layout: env 1's state travels to and from its Ray actor."""
    _check_exact_resume(tmp_path, _config(model=SMALL, env_layout="ray"), interrupts=(3,))


def test_jobs_log_records_an_interrupted_attempt(local_ray, tmp_path):
    """The driver stopped with a run in flight, by Ctrl-C or SIGTERM: the attempt gets an
    ``end rc=130 .. interrupted`` line (which summarize_jobs does not read as a finished
    run) and the run is cancelled, its last checkpoint kept."""
    spec = _spec(tmp_path, 3)
    log = tmp_path / "jobs.log"
    sigterm_caught = []

    def interrupt(status):
        if status["running"]:
            raise Interrupt

    def terminate(status):  # Ray's driver makes SIGTERM raise SystemExit
        if status["running"]:
            sigterm_caught.append(signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL)
            if not sigterm_caught[-1]:
                raise Interrupt  # SIGTERM would end pytest: no handler in place
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises before

    with pytest.raises(Interrupt):
        execute_runs([spec], ClusterOptions(poll_s=0.1), False, jobs_log=log, on_poll=interrupt)
    lines = log.read_text().splitlines()
    assert len(lines) == 2 and " start ours straight_road s3 256" in lines[0]
    assert " end rc=130 ours straight_road s3 256 wall_s=" in lines[1]
    assert lines[1].endswith(" interrupted (KeyboardInterrupt)")

    with pytest.raises((SystemExit, Interrupt)):
        execute_runs([spec], ClusterOptions(poll_s=0.1), False, jobs_log=log, on_poll=terminate)
    lines = log.read_text().splitlines()
    assert len(lines) == 4 and not unended_attempts(lines)
    if sigterm_caught[0]:
        assert lines[3].endswith(f" interrupted (SystemExit {int(signal.SIGTERM)})")
    shutil.rmtree(spec.run_dir, ignore_errors=True)

"""Evaluation harness, rendering and CLI, on real highway-env (short episodes)."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import numpy as np
import pytest

from intent_decision import cli
from intent_decision.evaluation.evaluate import evaluate, run_episode
from intent_decision.evaluation.render import render_episode, world_to_pixels
from intent_decision.policies import RandomPolicy
from intent_decision.scenarios import make_env


def test_run_episode_result():
    env = make_env("straight_road", duration=1.0)
    r = run_episode(env, RandomPolicy(), 10000)
    assert r.seed == 10000 and r.outcome in ("timeout", "collision", "success")
    assert r.steps <= 5 and r.time == pytest.approx(0.2 * r.steps)


def test_evaluate_deterministic(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    ra = evaluate("intersection_v0", "random", episodes=3, seed=10000, progress=False, out=a)
    rb = evaluate("intersection_v0", "random", episodes=3, seed=10000, progress=False, out=b)
    assert a.read_text() == b.read_text()
    data = json.loads(a.read_text())
    assert [e["seed"] for e in data["episodes"]] == [10000, 10001, 10002]
    assert data["summary"] == ra["summary"] == rb["summary"]
    md = a.with_suffix(".md").read_text()
    assert "| method | succ.(%) | eff.(%) | safety(%) |" in md and ra["table_row"] in md


def test_evaluate_refuses_training_seeds():
    with pytest.raises(ValueError, match="evaluation seeds"):
        evaluate("roundabout", "idle", episodes=2, seed=999_999, progress=False)
    with pytest.raises(ValueError, match="unknown scenario"):
        evaluate("nowhere", "idle", episodes=1, progress=False)


def test_render_gif_not_black(tmp_path):
    calls = []

    def overlay(frame, env, step):
        px = world_to_pixels(env, env.unwrapped.vehicle.position[None])[0].astype(int)
        calls.append(step)
        frame[px[1] - 2 : px[1] + 2, px[0] - 2 : px[0] + 2] = (255, 0, 255)

    out = render_episode(
        "roundabout",
        "idle",
        10000,
        tmp_path / "ep.mp4",
        overlay=overlay,
        predicted=lambda env, step: [env.unwrapped.vehicle.position + np.array([[0, 0], [0, -10]])],
        max_steps=4,
    )
    path = tmp_path / "ep.gif"  # no ffmpeg plugin here: falls back to GIF
    assert out["path"] in (str(path), str(tmp_path / "ep.mp4"))
    frames = imageio.mimread(out["path"])
    assert len(frames) == out["frames"] == 5 and calls == [0, 1, 2, 3, 4]
    assert np.asarray(frames[-1])[..., :3].mean() > 30  # not black
    assert np.asarray(frames[-1])[..., :3].std() > 10  # not a flat colour


def test_cli_errors_are_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("intent_decision.evaluation.commands",))
    assert cli.main(["evaluate", "--scenario", "roundabout", "--policy", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("intent-decision evaluate: error:") and "\n" not in err
    assert (
        cli.main(
            [
                "evaluate",
                "--scenario",
                "roundabout",
                "--policy",
                "idle",
                "--seed",
                "1000000",
                "--episodes",
                "1",
            ]
        )
        == 2
    )
    out = tmp_path / "r.json"
    assert (
        cli.main(
            [
                "evaluate",
                "--scenario",
                "straight_road",
                "--policy",
                "idle",
                "--episodes",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert json.loads(out.read_text())["seeds"] == {"first": 10000, "count": 1}


def test_episode_errors_hand_case():
    from intent_decision.evaluation.prediction import (
        constant_velocity,
        episode_errors,
        step_errors,
        summarize_errors,
    )

    H = 3
    # vehicle 5 moves +1 m per step along x; vehicle 7 is missing at step 2
    positions = [{5: np.array([float(k), 0.0])} for k in range(6)]
    for k in (0, 1, 3, 4, 5):
        positions[k][7] = np.array([0.0, float(k)])
    exact = np.array([[[k + 1.0 + h, 0.0] for h in range(H)] for k in range(6)])
    off = exact + np.array([3.0, 4.0])  # 5 m off at every step
    preds = [(np.array([5, 7]), np.stack([off[k], np.zeros((H, 2))])) for k in range(6)]
    ade, fde = episode_errors(positions, preds)
    # step k scores vehicle 5 while k + H < 6 (k = 0..2); vehicle 7's futures from k = 0
    # and 1 cross the missing step 2, from k = 2: targets (0, 3), (0, 4), (0, 5)
    assert len(ade) == 4
    np.testing.assert_allclose(np.sort(ade), [4.0, 5.0, 5.0, 5.0])  # 4 = mean of 3, 4, 5
    assert sorted(fde) == [5.0, 5.0, 5.0, 5.0]
    assert episode_errors(positions, [None] * 6)[0].size == 0
    err = step_errors(positions, preds)
    assert err.shape == (4, H) and [3.0, 4.0, 5.0] in err.tolist()
    summary = summarize_errors(err)
    assert summary["samples"] == 4 and summary["ade_m"] == pytest.approx(4.75)
    assert summary["by_step_m"] == pytest.approx([4.5, 4.75, 5.0])
    # constant velocity is exact on a constant-velocity trajectory
    table = np.array([[1, 5, 2.0, 0.0, 5.0, 0.0, 0, 1]], np.float32)  # 5 m/s, dt 0.2 s
    cv = constant_velocity(table, np.array([0]), H, 0.2)
    np.testing.assert_allclose(cv[0], [[3.0, 0.0], [4.0, 0.0], [5.0, 0.0]], atol=1e-6)


def test_evaluate_prediction_error_keeps_decisions():
    from intent_decision.resources import default_checkpoint

    ckpt = str(default_checkpoint("straight_road"))
    kw = dict(episodes=2, seed=10000, progress=False, duration=6.0)
    plain = evaluate("straight_road", ckpt, **kw)
    scored = evaluate("straight_road", ckpt, prediction_error=True, **kw)
    assert scored["episodes"] == plain["episodes"]  # decoding changes no decision
    pred = scored["prediction"]
    assert pred["horizon_steps"] == 16 and pred["horizon_s"] == pytest.approx(3.2)
    p, cv = pred["predictor"], pred["constant_velocity"]
    assert p["samples"] == cv["samples"] > 0
    # a trained predictor on 3.2 s futures: metres, not tens of metres
    assert 0.0 < p["ade_m"] < 10.0 and 0.0 < cv["ade_m"] < 10.0 and p["fde_m"] > p["ade_m"]
    assert len(p["by_step_m"]) == 16 and p["by_step_m"][-1] == pytest.approx(p["fde_m"])
    assert cv["by_step_m"][0] < cv["by_step_m"][-1]  # errors grow with the horizon
    with pytest.raises(ValueError, match="prediction-error needs"):
        evaluate("straight_road", "idle", prediction_error=True, **kw)
    # the same predictor scored from outside (--predictor) on the same traffic: same errors
    outside = evaluate("straight_road", ckpt, predictor=ckpt, **kw)["prediction"]
    for key in ("predictor", "constant_velocity"):
        assert outside[key]["samples"] == pred[key]["samples"]
        assert outside[key]["ade_m"] == pytest.approx(pred[key]["ade_m"], rel=1e-5)
    # ... and on idle's traffic, which it does not change
    idle = evaluate("straight_road", "idle", **kw)
    on_idle = evaluate("straight_road", "idle", predictor=ckpt, **kw)
    assert on_idle["episodes"] == idle["episodes"] and on_idle["prediction"]["predictor"]["samples"]


def test_render_draws_another_predictor_beside_any_policy(tmp_path, monkeypatch, capsys):
    """`render --predictor CKPT`: that checkpoint predicts from its own buffer while
    another policy (here idle) drives; the same futures as the agent decodes itself."""
    from intent_decision.evaluation.commands import PredictionRecorder
    from intent_decision.features.trajectory_buffer import TrajectoryBuffer
    from intent_decision.models.agent import IntentAgent
    from intent_decision.policies import ConstantPolicy
    from intent_decision.ros.stack import make_untrained_checkpoint
    from intent_decision.scenarios import make_env

    ckpt = make_untrained_checkpoint(tmp_path / "a.pt", "straight_road", seed=1)
    agent = IntentAgent.load(ckpt, "straight_road")
    assert PredictionRecorder.wrap(ConstantPolicy()) is None  # idle has no predictor
    rec = PredictionRecorder.wrap(ConstantPolicy(), agent)
    env = make_env("straight_road")
    buf = TrajectoryBuffer(agent.horizon)
    try:
        table, _ = env.reset(seed=10000)
        rec.reset(10000)
        for _ in range(3):
            assert rec.act(table) == 1
            buf.push(table)
            own = agent.decode_trajectories(*agent.sv_histories(buf, table))
            drawn = rec.predicted(env, 0)
            present = table[1:, 0] > 0.5
            assert len(drawn) == present.sum() > 0
            assert np.array_equal(np.stack(drawn), own[present])
            table, *_ = env.step(1)
    finally:
        env.close()
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("intent_decision.evaluation.commands",))
    args = ["render", "--scenario", "straight_road", "--policy", "idle", "--predictor", str(ckpt)]
    out = tmp_path / "ep.gif"
    assert cli.main([*args, "--max-steps", "2", "--out", str(out)]) == 0 and out.is_file()
    assert cli.main([*args, "--no-predictions"]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_override_option_reads_numeric_scenario_fields_only():
    from intent_decision.evaluation.commands import scenario_overrides

    assert scenario_overrides(["idm_scale=0.8", "n_svs=8"]) == {"idm_scale": 0.8, "n_svs": 8}
    assert isinstance(scenario_overrides(["n_svs=8"])["n_svs"], int)
    for bad in (["name=x"], ["idm_scale"], ["idm_scale=fast"], ["target_speeds=1"]):
        with pytest.raises(ValueError):
            scenario_overrides(bad)

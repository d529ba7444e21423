"""Joint PPO: clip loss, GAE, prediction targets, rollout autoreset, a short training run."""

import argparse
import dataclasses

import numpy as np
import pytest
import torch
from model_sizes import SMALL

from intent_decision.learning import CSV_COLUMNS, read_metrics
from intent_decision.learning.config import JointPPOConfig, load_config
from intent_decision.learning.joint_ppo import JointPPO
from intent_decision.learning.ppo_update import JointUpdate, make_optimizers, ppo_clip_loss
from intent_decision.learning.predictor_worker import (
    PredictorJob,
    PredictorWorker,
    subprocess_supported,
)
from intent_decision.learning.rollout import RolloutCollector, scenario_env_factory
from intent_decision.learning.targets import compute_gae, prediction_targets
from intent_decision.learning.workers import EnvWorkers
from intent_decision.models import IntentModel, ModelConfig
from intent_decision.models.agent import IntentAgent
from intent_decision.seeding import TRAIN_SEED_BASE


def test_ppo_clip_loss_hand_case():
    old = torch.log(torch.tensor([0.5, 0.5, 0.5, 0.5]))
    new = torch.log(torch.tensor([0.8, 0.8, 0.3, 0.55]))  # ratios 1.6, 1.6, 0.6, 1.1
    adv = torch.tensor([1.0, -1.0, -2.0, 3.0])
    loss, kl, clipfrac = ppo_clip_loss(new, old, adv, clip=0.2)
    # min(r A, clip(r) A): 1.2, -1.6, -1.6, 3.3 -> mean 0.325
    assert loss.item() == pytest.approx(-0.325, abs=1e-6)
    assert clipfrac.item() == pytest.approx(0.75)
    r = torch.tensor([1.6, 1.6, 0.6, 1.1])
    assert kl.item() == pytest.approx(((r - 1) - r.log()).mean().item(), abs=1e-6)


def test_gae_truncation_vs_termination_hand_case():
    # columns: no end, truncated at t=1 (V(final obs) = 4), terminated at t=1
    rewards = np.array([[1, 1, 1], [2, 2, 2], [3, 3, 3]], np.float32)
    values = np.array([[0.5] * 3, [1.0] * 3, [1.5] * 3], np.float32)
    term = np.zeros((3, 3), bool)
    trunc = np.zeros((3, 3), bool)
    trunc[1, 1] = True
    term[1, 2] = True
    final = np.zeros((3, 3), np.float32)
    final[1, 1] = 4.0
    adv, ret = compute_gae(rewards, values, term, trunc, final, np.full(3, 2.0), 0.9, 0.5)
    expect = np.array([[3.12575, 3.47, 1.85], [3.835, 4.6, 1.0], [3.3, 3.3, 3.3]])
    np.testing.assert_allclose(adv, expect, atol=1e-5)
    np.testing.assert_allclose(ret, expect + values, atol=1e-5)


def test_gae_all_decisions_equals_plain_gae():
    rng = np.random.default_rng(0)
    T, E = 12, 3
    rewards, values = rng.normal(size=(T, E)), rng.normal(size=(T, E))
    term, trunc = rng.random((T, E)) < 0.1, rng.random((T, E)) < 0.1
    trunc &= ~term
    final, last = rng.normal(size=(T, E)), rng.normal(size=E)
    args = (rewards, values, term, trunc, final, last, 0.9, 0.8)
    a1, r1 = compute_gae(*args)
    a2, r2 = compute_gae(*args, np.ones((T, E), bool))
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(r1, r2)


def test_gae_held_maneuvers_hand_case():
    # one env, decisions at t = 0, 2 (held for 2 steps), 4 (the rollout ends at t = 5);
    # a second env whose episode terminates at t = 2, mid-hold, then decides at t = 3
    g, lam = 0.9, 0.5
    rewards = np.array([[1, 1], [2, 2], [3, 3], [4, 4], [5, 5], [6, 6]], np.float64)
    values = np.array([[10, 10], [0, 0], [20, 0], [0, 30], [40, 0], [0, 50]], np.float64)
    decision = np.array([[1, 1], [0, 0], [1, 0], [0, 1], [1, 0], [0, 1]], bool)
    term = np.zeros((6, 2), bool)
    term[2, 1] = True
    trunc = np.zeros((6, 2), bool)
    zero = np.zeros((6, 2))
    last = np.array([60.0, 70.0])
    adv, ret = compute_gae(rewards, values, term, trunc, zero, last, g, lam, decision)
    # env 0
    a4 = 5 + g * 6 + g**2 * 60 - 40
    a2 = 3 + g * 4 + g**2 * 40 - 20 + g**2 * lam * a4
    a0 = 1 + g * 2 + g**2 * 20 - 10 + g**2 * lam * a2
    np.testing.assert_allclose(adv[[0, 2, 4], 0], [a0, a2, a4])
    # env 1: the decision at 0 holds through the terminal step 2 (no bootstrap)
    b5 = 6 + g * 70 - 50
    b3 = 4 + g * 5 + g**2 * 50 - 30 + g**2 * lam * b5
    b0 = 1 + g * 2 + g**2 * 3 - 10
    np.testing.assert_allclose(adv[[0, 3, 5], 1], [b0, b3, b5])
    assert (adv[~decision] == 0).all()
    np.testing.assert_allclose(ret, adv + values)


def test_prediction_targets_hand_case():
    T, N, H = 4, 2, 3
    nxt = np.zeros((T, 1, 1 + N, 8), np.float32)
    nxt[:, 0, 0, :2] = [1, 0]  # ego
    for t in range(T):
        nxt[t, 0, 1, :3] = [1, 5 if t < 2 else 9, 10 + t]
    nxt[0, 0, 2, :3] = [1, 7, 50]
    ids = np.array([[5, 7], [5, 0], [9, 0], [9, 0]])[:, None]
    present = np.array([[1, 1], [1, 0], [1, 0], [1, 0]], bool)[:, None]
    dones = np.zeros((T, 1), bool)
    dones[1] = True  # episode ends at step 1 (next_tables[1] is its final obs)
    fut, mask = prediction_targets(nxt, ids, present, dones, H)
    m = mask[:, 0]
    assert m[0, 0].tolist() == [True, True, False]  # crosses the episode end at k=3
    assert fut[0, 0, 0, :2, 0].tolist() == [10, 11]
    assert m[0, 1].tolist() == [True, False, False]  # vehicle 7 left
    assert m[1, 0].tolist() == [True, False, False]  # final obs is a valid target
    assert m[2, 0].tolist() == [True, True, False]  # rollout ends
    assert fut[2, 0, 0, :2, 0].tolist() == [12, 13]
    assert m[3, 0].tolist() == [True, False, False]
    assert not m[1:, 1].any()  # padding rows never get targets


def test_config_yaml_merge_and_unknown_keys(tmp_path):
    cfg = JointPPOConfig()
    assert (cfg.gamma, cfg.learning_rate, cfg.batch_size, cfg.n_steps) == (0.99, 5e-4, 64, 1024)
    assert (cfg.ent_coef, cfg.vf_coef, cfg.clip_coef, cfg.gae_lambda) == (0.0, 0.5, 0.2, 0.95)
    assert load_config("config/train_default.yaml") == cfg
    (tmp_path / "a.yaml").write_text("n_epochs: 3\nmethod: ppo_ablation\n")
    got = load_config(tmp_path / "a.yaml", {"seed": 4, "n_envs": None})
    assert (got.n_epochs, got.method, got.seed, got.n_envs) == (3, "ppo_ablation", 4, 2)
    assert not got.use_intentions
    (tmp_path / "b.yaml").write_text("n_epoch: 3\n")
    with pytest.raises(ValueError, match="unknown config key"):
        load_config(tmp_path / "b.yaml")
    with pytest.raises(ValueError):
        JointPPOConfig(method="dqn")


def _straight_road_rollout(model):
    """25 steps of one straight-road env of 2 s (10 decisions) collected with ``model``
    (run seed 3): ``(buffer, episodes, done)``, ``done`` the env's ends per step."""
    from intent_decision.scenarios import get_scenario

    envs = EnvWorkers(scenario_env_factory("straight_road", duration=2.0), 1)
    col = RolloutCollector(envs, model, get_scenario("straight_road").state_matrix, run_seed=3)
    buf, episodes = col.collect(25)
    envs.close()
    return buf, episodes, buf.terminated[:, 0] | buf.truncated[:, 0]


def test_rollout_holds_maneuvers_between_decisions():
    torch.manual_seed(0)
    cfg = JointPPOConfig(model={**SMALL, "decision_period": 3})
    model = IntentModel(cfg.model_config(8, 0.2)).eval()
    assert model.config.decision_period == 3
    buf, _, done = _straight_road_rollout(model)
    starts = [0] + [t + 1 for t in np.flatnonzero(done) if t + 1 < 25]
    expect = np.zeros(25, bool)
    for a, b in zip(starts, [*starts[1:], 25], strict=True):
        expect[a:b:3] = True  # every episode's first step, then every third
    assert (buf.decision[:, 0] == expect).all()
    acts = buf.actions[:, 0]
    for t in range(25):
        if not expect[t]:
            assert acts[t] == acts[t - 1]
    assert len(set(acts[expect].tolist())) > 1  # the decisions themselves vary
    buf.finalize(0.99, 0.95)
    assert (buf.advantages[~expect, 0] == 0).all()


def test_rollout_autoreset_seeds_and_bootstrap():
    torch.manual_seed(0)
    cfg = JointPPOConfig(model=SMALL)
    model = IntentModel(cfg.model_config(8, 0.2)).eval()
    buf, episodes, done = _straight_road_rollout(model)
    assert len(episodes) == done.sum() >= 2
    assert all(ep.seed >= TRAIN_SEED_BASE for ep in episodes)
    for t in np.flatnonzero(done):
        if t + 1 < 25:  # next step starts a new episode from a reset obs, not the final obs
            assert not np.array_equal(buf.tables[t + 1, 0], buf.next_tables[t, 0])
        if buf.truncated[t, 0]:
            assert buf.final_values[t, 0] != 0.0
    inside = np.flatnonzero(~done[:-1])
    np.testing.assert_array_equal(buf.tables[inside + 1, 0], buf.next_tables[inside, 0])
    buf.finalize(0.99, 0.95)
    assert buf.future_mask[-1].sum() <= buf.future_mask[-1].size // 16  # last step: k=1 only


def test_short_training_run_and_resume(tmp_path):
    run = tmp_path / "run"
    cfg = JointPPOConfig(
        scenario="straight_road",
        total_timesteps=512,
        n_steps=128,
        n_envs=2,
        n_epochs=4,
        checkpoint_every=1,
        progress_bar=False,
        seed=1,
        model=SMALL,
    )
    learner = JointPPO(cfg, run)
    final = learner.train()
    hist = learner.history
    assert [h["global_step"] for h in hist] == [256, 512]
    assert hist[-1]["losses/pred"] < hist[0]["losses/pred"]  # the predictor learns
    cols = read_metrics(run)
    assert list(cols) == list(CSV_COLUMNS) and cols["global_step"] == [256.0, 512.0]
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert (run / "checkpoints" / "latest.pt").is_file()
    assert (run / "checkpoints" / "step_512.pt").is_file()
    latest = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)
    assert latest["optimizers"]["pred"]["state"]  # fetched from the predictor subprocess
    agent = IntentAgent.load(final, "straight_road")
    assert agent.use_intentions and agent.intention_dim == 8
    # resume: one more rollout, CSV appended, step counter continued
    cfg.total_timesteps = 768
    learner2 = JointPPO(cfg, run, resume=True)
    assert learner2.global_step == 512
    learner2.train()
    assert read_metrics(run)["global_step"] == [256.0, 512.0, 768.0]
    # plot
    from intent_decision.learning.plot import plot_runs

    out = plot_runs([run], tmp_path / "fig.png")
    assert out.stat().st_size > 1000
    timed = plot_runs([run], tmp_path / "timed.png", step_s=0.2)  # + simulated seconds
    assert timed.stat().st_size > out.stat().st_size  # the second axis is drawn


def test_cli_parser():
    from intent_decision.learning import commands

    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["train", "--scenario", "roundabout", "--timesteps", "10", "--no-intention"]
    )
    assert args.func is commands._train and args.seed == 0 and args.no_intention
    args = parser.parse_args(["plot", "a", "b", "--out", "f.png"])
    assert args.run_dirs == ["a", "b"] and args.scenario is None
    args = parser.parse_args(["plot", "a", "--out", "f.png", "--scenario", "nope"])
    with pytest.raises(ValueError, match="unknown scenario"):
        args.func(args)
    bad = parser.parse_args(
        ["train", "--scenario", "nope", "--timesteps", "10", "--run-dir", "/tmp/x_never"]
    )
    with pytest.raises(ValueError, match="unknown scenario"):
        bad.func(bad)


def _random_transitions(scenario: str, episodes: int) -> list[dict]:
    """Recorded transitions (as the ROS trainer collects them) of random maneuvers."""
    from intent_decision.scenarios import make_env

    env = make_env(scenario, duration=2.0)
    batch, rng = [], np.random.default_rng(0)
    for episode in range(episodes):
        obs, _ = env.reset(seed=TRAIN_SEED_BASE + episode)
        for step in range(30):
            action = int(rng.integers(5))
            nxt, reward, term, trunc, _ = env.step(action)
            batch.append(
                dict(episode=episode, step=step, table=obs, action=action, reward=reward,
                     terminated=term, truncated=trunc)
            )  # fmt: skip
            obs = nxt
            if term or trunc:
                break
    env.close()
    return batch


def test_update_from_transitions(tmp_path):
    from intent_decision.features.state_matrix import StateMatrixConfig
    from intent_decision.learning.transitions import update_from_transitions
    from intent_decision.models import load_checkpoint, save_checkpoint

    torch.manual_seed(0)
    cfg = JointPPOConfig(n_epochs=1, model=SMALL)
    model = IntentModel(cfg.model_config(8, 0.2))
    path = save_checkpoint(
        tmp_path / "a.pt",
        model,
        scenario="straight_road",
        method="ours",
        state_matrix=StateMatrixConfig(),
        training={"config": cfg.to_dict()},
    )
    batch = _random_transitions("straight_road", episodes=2)
    ckpt = load_checkpoint(path)
    before = {k: v.clone() for k, v in ckpt.model.state_dict().items()}
    out = update_from_transitions(ckpt, batch, output_dir=tmp_path / "out", update_index=3)
    assert out.name == "update_3.pt"
    new = load_checkpoint(out, "straight_road")
    assert new.training["global_step"] == len(batch)
    changed = [k for k, v in new.model.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("predictor.") for k in changed)
    assert any(k.startswith("actor.") for k in changed)


@pytest.mark.parametrize(
    ("scenario", "name", "budget"),
    [
        ("straight_road", "ours_seed1", 60000),
        ("straight_road", "ppo_ablation_seed2", 60000),
        ("intersection_v0", "ours_plan_seed1", 30000),
    ],
)
def test_update_from_a_shipped_checkpoint_with_a_flat_config(tmp_path, scenario, name, budget):
    """Shipped checkpoints trained before the nested config keep their training config in
    the flat form (architecture fields beside the others): read as the nested one, and
    the ROS trainer's update runs on them."""
    from intent_decision.learning.transitions import update_from_transitions
    from intent_decision.models import load_checkpoint
    from intent_decision.resources import package_file

    path = package_file(f"checkpoints/{scenario}/{name}.pt")
    ckpt = load_checkpoint(path)
    saved = ckpt.training["config"]
    assert "model" not in saved and saved["d_model"] == 32  # the flat form
    cfg = JointPPOConfig.from_dict(saved)
    assert (cfg.seed, cfg.total_timesteps, cfg.n_steps) == (saved["seed"], budget, 1024)
    plan = saved.get("plan_features", False)  # ours_plan
    want = JointPPOConfig(model={"plan_features": plan})
    assert cfg.model == want.model and cfg.model.plan_features == (name == "ours_plan_seed1")
    assert cfg.model_config(8, 0.2) == ckpt.model_config
    batch = _random_transitions(scenario, episodes=1)
    before = {k: v.clone() for k, v in ckpt.model.state_dict().items()}
    steps = int(ckpt.training["global_step"])
    out = update_from_transitions(ckpt, batch, output_dir=tmp_path, update_index=1)
    new = load_checkpoint(out, scenario)
    assert new.training["global_step"] == steps + len(batch)
    assert new.training["config"]["model"] == want.to_dict()["model"]
    assert JointPPOConfig.from_dict(new.training["config"]).seed == saved["seed"]
    changed = [k for k, v in new.model.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("actor.") for k in changed)


def test_clip_grad_norms_matches_torch_per_group():
    from intent_decision.learning.predictor_worker import clip_grad_norms_

    torch.manual_seed(0)
    groups = [[torch.nn.Parameter(torch.randn(4, 3)) for _ in range(3)] for _ in range(2)]
    groups.append([torch.nn.Parameter(torch.randn(5))])
    scales = (10.0, 0.01, 3.0)
    for group, scale in zip(groups, scales, strict=True):
        for p in group:
            p.grad = torch.randn_like(p) * scale
    expect = []
    for group in groups:
        grads = [torch.nn.Parameter(p.detach().clone()) for p in group]
        for g, p in zip(grads, group, strict=True):
            g.grad = p.grad.clone()
        torch.nn.utils.clip_grad_norm_(grads, 0.5)
        expect.append([g.grad for g in grads])
    clip_grad_norms_(groups, 0.5)
    for group, exp in zip(groups, expect, strict=True):
        for p, e in zip(group, exp, strict=True):
            assert torch.allclose(p.grad, e, rtol=1e-6, atol=1e-7)


def test_summed_backward_equals_separate_losses():
    """One backward of L_pred + L_policy + c·L_value gives each of the disjoint parameter
    groups exactly the gradient of its own loss (the basis of the fused update)."""
    torch.manual_seed(0)
    cfg = ModelConfig(n_svs=8, **SMALL)
    model = IntentModel(cfg)
    hist = torch.randn(20, 16, 6)
    mask = torch.rand(20, 16) > 0.2
    s, p = torch.randn(4, 9, 7), torch.randn(4, 8, SMALL["intention_dim"])
    s[..., 0] = 1.0

    def losses():
        pp, _ = model.predictor.from_history(hist, mask)
        l_pred = model.decoder(pp).square().mean()
        logits, value = model.logits_and_value(s, p)
        return l_pred, logits.log_softmax(-1)[:, 1].mean(), 0.5 * value.square().mean()

    params = list(model.parameters())
    sep = [torch.zeros_like(x) for x in params]
    for i in range(3):
        model.zero_grad(set_to_none=True)
        losses()[i].backward()
        sep = [a + (x.grad if x.grad is not None else 0) for a, x in zip(sep, params, strict=True)]
    model.zero_grad(set_to_none=True)
    sum(losses()).backward()
    for a, x in zip(sep, params, strict=True):
        assert torch.equal(a, x.grad)


def _small_rollout(model, steps=40):
    from intent_decision.scenarios import get_scenario

    envs = EnvWorkers(scenario_env_factory("straight_road", duration=2.0), 1)
    col = RolloutCollector(envs, model, get_scenario("straight_road").state_matrix, run_seed=4)
    buf, _ = col.collect(steps)
    envs.close()
    buf.finalize(0.99, 0.95)
    return buf


@pytest.mark.skipif(not subprocess_supported(), reason="the predictor subprocess needs fork")
def test_update_with_predictor_subprocess_equals_inline():
    """The predictor's steps give the same parameters bit for bit whether they run in the
    net's process after the policy's or in the subprocess beside them; predictor and
    policy both moved; the subprocess's Adam state comes back for checkpoints."""
    torch.manual_seed(0)
    cfg = JointPPOConfig(n_epochs=2, batch_size=16, pred_max_svs=32, model=SMALL)
    model = IntentModel(cfg.model_config(8, 0.2)).eval()
    buf = _small_rollout(model)
    init = {k: v.clone() for k, v in model.state_dict().items()}
    results, pred_losses = [], []
    for run in ("inline", "subprocess"):
        net = IntentModel(cfg.model_config(8, 0.2))
        net.load_state_dict(init)
        update = JointUpdate(net, cfg, make_optimizers(net, cfg))
        if run == "subprocess":
            update.worker = PredictorWorker(net, update.optimizers.pred, rows=cfg.pred_max_svs)
        try:
            torch.manual_seed(123)
            losses = update(buf)
            opt_state = update.optimizer_states()["pred"]
        finally:
            if update.worker is not None:
                update.worker.close()
        assert losses["losses/pred"] > 0 and "losses/approx_kl" in losses
        assert opt_state["state"], "the predictor's Adam state is empty"
        pred_losses.append(losses["losses/pred"])
        results.append({k: v.clone() for k, v in net.state_dict().items()})
    assert pred_losses[0] == pred_losses[1]
    for k, v in results[0].items():
        assert torch.equal(v, results[1][k]), k
    moved = {k.split(".")[0] for k, v in results[0].items() if not torch.equal(v, init[k])}
    assert {"predictor", "decoder", "actor", "critic"} <= moved


@pytest.mark.skipif(not subprocess_supported(), reason="the predictor subprocess needs fork")
def test_predictor_subprocess_reports_errors():
    cfg = JointPPOConfig(model=SMALL)
    model = IntentModel(cfg.model_config(8, 0.2))
    opt = torch.optim.Adam(model.predictor_parameters())
    worker = PredictorWorker(model, opt)
    try:
        bad = PredictorJob(
            hist=np.zeros((4, 8, 3, 6), np.float32),  # horizon 3, the model expects 16
            hist_mask=np.ones((4, 8, 3), bool),
            future=np.zeros((4, 8, 3, 6), np.float32),
            future_mask=np.ones((4, 8, 3), bool),
            sv_present=np.ones((4, 8), bool),
            perms=[torch.arange(4)],
            seed=0,
            batch_size=2,
            max_svs=0,
            max_grad_norm=0.5,
        )
        worker.submit(bad)
        with pytest.raises(RuntimeError, match="predictor subprocess failed"):
            worker.result()
    finally:
        worker.close()


def test_reward_overrides_reach_the_training_envs(tmp_path):
    """``--reward w_col=-20`` changes the collision penalty of the training envs of our
    learner and of the SB3 baselines; an unknown weight or a bad value is refused."""
    from intent_decision.learning.baselines import make_vec_env
    from intent_decision.learning.commands import parse_reward_overrides

    reward = parse_reward_overrides(["w_col=-20", "w_rel = 8"])
    assert reward == {"w_col": -20.0, "w_rel": 8.0}
    for bad in (["w_foo=1"], ["w_col"], ["w_col=abc"]):
        with pytest.raises(ValueError):
            parse_reward_overrides(bad)
    cfg = JointPPOConfig(reward=reward, model=SMALL)
    learner = JointPPO(cfg, tmp_path / "run", tensorboard=False)
    env = learner.env_factory()
    assert env.unwrapped.scenario.w_col == -20.0 and env.unwrapped.scenario.w_rel == 8.0
    env.close()
    venv = make_vec_env("straight_road", 1, n_envs=1, reward=reward)
    assert venv.envs[0].unwrapped.scenario.w_col == -20.0
    venv.close()
    with pytest.raises(ValueError, match="unknown reward weight"):
        JointPPOConfig(reward={"speed": 1.0})


def _broken_env_factory():
    raise RuntimeError("no road network")


def test_env_workers_step_independently_and_report_errors():
    """Each env steps on its own: two envs stepped in any order match one-env workers step
    for step (same seeds, same actions); a step is received once; an env factory's error
    is raised as it is."""
    factory = scenario_env_factory("straight_road", duration=2.0)
    both, alone = EnvWorkers(factory, 2), [EnvWorkers(factory, 1) for _ in range(2)]
    try:
        for e in range(2):
            a, b = both.reset(e, TRAIN_SEED_BASE + e), alone[e].reset(0, TRAIN_SEED_BASE + e)
            assert np.array_equal(a, b)
        for action in (1, 3, 0, 4):
            for e in (1, 0):  # any order: the envs share nothing
                both.step_async(e, action)
                alone[e].step_async(0, action)
            for e in (0, 1):
                a, b = both.step_wait(e), alone[e].step_wait(0)
                assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]
        with pytest.raises(RuntimeError, match="step_wait without step_async"):
            both.step_wait(0)
    finally:
        both.close()
        for workers in alone:
            workers.close()
    with pytest.raises(RuntimeError, match="no road network"):
        EnvWorkers(_broken_env_factory, 1)


def _small_model(seed: int = 0) -> IntentModel:
    torch.manual_seed(seed)
    return IntentModel(JointPPOConfig(model=SMALL).model_config(8, 0.2)).eval()


def test_collector_splits_collect_the_same_rollout():
    """One collector over both envs in one process (one batched act per step) and the
    ``collectors`` layout (env 1's steps and inference in a forked process, the buffers
    joined): the same actions, rewards, episode ends, seeds and episode records;
    intentions, log-probabilities and values to float32 rounding (batched matmuls may
    round differently). The removed layouts are refused."""
    from intent_decision.learning.collectors import ParallelCollector, make_collector
    from intent_decision.scenarios import get_scenario

    factory = scenario_env_factory("straight_road", duration=4.0)  # 20 decisions
    model = _small_model()
    sm = get_scenario("straight_road").state_matrix
    bufs, episodes, seeds = [], [], []
    for split in ("one process", "collectors"):
        if split == "collectors":
            collector = make_collector(factory, 2, model, sm, run_seed=3, layout=split)
        else:
            collector = RolloutCollector(EnvWorkers(factory, 2), model, sm, run_seed=3)
        try:
            if split == "collectors":
                assert isinstance(collector, ParallelCollector)
                assert collector.slices == [range(0, 1), range(1, 2)]
            torch.manual_seed(5)
            buf, eps = collector.collect(60)  # 20-step episodes: resets in both envs
        finally:
            collector.close()
        bufs.append(buf)
        episodes.append([(ep.env_index, ep.seed, ep.length, ep.outcome) for ep in eps])
        seeds.append(list(collector.seeds_used))
    a = bufs[0]
    assert len(episodes[0]) >= 4 and {ep[0] for ep in episodes[0]} == {0, 1}
    for b, eps, used in zip(bufs[1:], episodes[1:], seeds[1:], strict=True):
        assert sorted(eps) == sorted(episodes[0]) and used == seeds[0]
        for name in ("actions", "states", "rewards", "terminated", "truncated", "ids"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_allclose(a.intentions, b.intentions, atol=1e-5)
        np.testing.assert_allclose(a.logprobs, b.logprobs, atol=1e-6)
        np.testing.assert_allclose(a.values, b.values, atol=1e-5)
        np.testing.assert_allclose(a.last_values, b.last_values, atol=1e-5)
    for layout in ("hybrid", "subprocess", "threads"):
        with pytest.raises(ValueError, match="env_layout"):
            make_collector(factory, 2, model, sm, run_seed=3, layout=layout)
        with pytest.raises(ValueError, match="env_layout"):
            JointPPOConfig(env_layout=layout)


def test_collector_processes_act_with_the_current_weights():
    """The learner's in-place optimizer steps reach the collector processes (the weights
    are in shared memory): after the actor's output bias is pushed towards one
    maneuver, every env, the forked one included, picks it in the next rollout."""
    from intent_decision.learning.collectors import ParallelCollector
    from intent_decision.scenarios import get_scenario

    model = _small_model()
    sm = get_scenario("straight_road").state_matrix
    collector = ParallelCollector(
        scenario_env_factory("straight_road", duration=4.0), 2, model, sm, run_seed=3
    )
    try:
        if len(collector.slices) < 2:
            pytest.skip("needs 2 cores and fork")
        buf, _ = collector.collect(10)
        assert len(set(buf.actions.ravel().tolist())) > 1  # an untrained, stochastic policy
        with torch.no_grad():  # what an optimizer step does: write the tensor in place
            model.actor.head[2].bias.copy_(torch.tensor([0.0, 0.0, 0.0, 50.0, 0.0]))
        buf, _ = collector.collect(10)
        assert (buf.actions == 3).all()
    finally:
        collector.close()


class _FailsInChild:
    """An env factory that works in the process that made it and fails in a fork."""

    def __init__(self) -> None:
        import os

        self.pid = os.getpid()
        self.factory = scenario_env_factory("straight_road", duration=2.0)

    def __call__(self):
        import os

        if os.getpid() != self.pid:
            raise RuntimeError("no road network in the collector")
        return self.factory()


def test_collector_process_reports_errors():
    from intent_decision.learning.collectors import ParallelCollector, env_slices
    from intent_decision.scenarios import get_scenario

    assert env_slices(5, 2) == [range(0, 3), range(3, 5)]
    assert env_slices(2, 8) == [range(0, 1), range(1, 2)]
    assert env_slices(3, 1) == [range(0, 3)]
    sm = get_scenario("straight_road").state_matrix
    with pytest.raises(RuntimeError, match=r"(?s)envs \[1\] failed.*no road network"):
        ParallelCollector(_FailsInChild(), 2, _small_model(), sm, run_seed=3, processes=2)


def test_collectors_resume_each_env_seed_stream():
    """``--resume`` hands every env the count of training seeds it consumed; the forked
    collector's env continues its own stream (not the learner's, not from the start)."""
    from intent_decision.learning.collectors import ParallelCollector
    from intent_decision.scenarios import get_scenario
    from intent_decision.seeding import training_episode_seeds

    sm = get_scenario("straight_road").state_matrix
    factory = scenario_env_factory("straight_road", duration=2.0)  # 10 decisions
    collector = ParallelCollector(factory, 2, _small_model(), sm, run_seed=3, seeds_used=[2, 5])
    try:
        _, episodes = collector.collect(25)
        used = list(collector.seeds_used)
    finally:
        collector.close()
    for e, first in ((0, 2), (1, 5)):
        seeds = [ep.seed for ep in episodes if ep.env_index == e]
        assert len(seeds) >= 2
        assert seeds == training_episode_seeds(3, e, first + len(seeds))[first:]
        assert used[e] == first + 1 + len(seeds)  # the episodes that ended, and the current one


def test_teacher_warm_start_learns_the_labels_resumes_and_inits_ppo(tmp_path):
    from intent_decision.learning.teacher import TeacherConfig, class_weights, warm_start
    from intent_decision.models.checkpoint import load_checkpoint

    w = class_weights(np.array([3, 3, 3, 0]), 1.0)
    assert w[0] == pytest.approx(3 * w[3]) and (w[[1, 2, 4]] == 0).all()
    cfg = JointPPOConfig(model={**SMALL, "decision_period": 2}, scenario="straight_road", seed=2)
    teach = TeacherConfig(teacher="idle", rounds=1, episodes_per_round=1, epochs=40)
    out = tmp_path / "teach.pt"
    overrides = {"duration": 3.0}
    warm_start(cfg, teach, out, progress=False, env_overrides=overrides)
    rounds = load_checkpoint(out, "straight_road").training["teacher"]["rounds"]
    assert [r["round"] for r in rounds] == [0]
    assert rounds[0]["label_counts"] == [0, 8, 0, 0, 0]  # 15 steps, a decision every 2
    assert rounds[0]["teacher/accuracy"] == 1.0  # the student learned "always IDLE"
    # one more round continues from the saved state (round 0 is not collected again)
    more = dataclasses.replace(teach, rounds=2)
    warm_start(cfg, more, out, progress=False, env_overrides=overrides)
    ckpt = load_checkpoint(out, "straight_road")
    rounds = ckpt.training["teacher"]["rounds"]
    assert [r["round"] for r in rounds] == [0, 1] and rounds[1]["decisions"] == 16
    agent = IntentAgent(ckpt.model, scenario="straight_road", state_matrix_config=ckpt.state_matrix)
    # PPO starts from the student's weights
    run = JointPPO(dataclasses.replace(cfg, init_checkpoint=str(out)), tmp_path / "run")
    for a, b in zip(run.model.state_dict().values(), agent.model.state_dict().values()):
        assert torch.equal(a, b)


def test_teacher_student_with_plan_features_learns_on_its_check(tmp_path):
    """An ``ours_plan`` student is fit on S_t, the intentions and the candidates' check
    (recorded per step, in [0, 1]), and PPO starts from it with the same features."""
    from intent_decision.evaluation.policy_specs import load_policy
    from intent_decision.learning.joint_ppo import _scenario_info
    from intent_decision.learning.teacher import TeacherConfig, collect_episode, warm_start
    from intent_decision.models.checkpoint import load_checkpoint
    from intent_decision.models.networks import N_PLAN
    from intent_decision.models.traced import TracedGraphs
    from intent_decision.scenarios import make_env

    model = {**SMALL, "decision_period": 2, "plan_features": True}
    cfg = JointPPOConfig(model=model, scenario="straight_road", seed=4)
    n_svs, dt, sm = _scenario_info("straight_road")
    student = IntentModel(cfg.model_config(n_svs, dt)).eval()
    env = make_env("straight_road", None, duration=3.0)
    ep = collect_episode(
        env,
        load_policy("idle", "straight_road"),
        TracedGraphs(student, n_svs, 1),
        cfg,
        sm,
        seed=11,
        beta=1.0,
        rng=np.random.default_rng(0),
    )
    env.close()
    steps = len(ep["labels"])
    assert ep["plan"].shape == (steps, N_PLAN)
    assert ((ep["plan"] >= 0) & (ep["plan"] <= 1)).all()
    teach = TeacherConfig(teacher="idle", rounds=1, episodes_per_round=1, epochs=40)
    out = tmp_path / "teach_plan.pt"
    warm_start(cfg, teach, out, progress=False, env_overrides={"duration": 3.0})
    ckpt = load_checkpoint(out, "straight_road")
    assert ckpt.model.config.plan_features
    assert ckpt.training["teacher"]["rounds"][0]["teacher/accuracy"] == 1.0
    run = JointPPO(dataclasses.replace(cfg, init_checkpoint=str(out)), tmp_path / "run")
    for a, b in zip(run.model.state_dict().values(), ckpt.model.state_dict().values()):
        assert torch.equal(a, b)


def test_teacher_workers_collect_the_same_data(tmp_path):
    from intent_decision.learning.teacher import TeacherConfig, warm_start
    from intent_decision.models.checkpoint import load_checkpoint

    cfg = JointPPOConfig(model={**SMALL, "decision_period": 3}, scenario="straight_road", seed=3)
    teach = TeacherConfig(teacher="random", rounds=2, episodes_per_round=2, epochs=2)
    got = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}.pt"
        warm_start(
            cfg, teach, out, progress=False, env_overrides={"duration": 3.0}, workers=workers
        )
        got.append(load_checkpoint(out, "straight_road"))
    (a, b) = (g.training["teacher"]["rounds"] for g in got)
    assert [r["label_counts"] for r in a] == [r["label_counts"] for r in b]
    assert sum(a[-1]["label_counts"]) == a[-1]["decisions"] > 0
    for x, y in zip(got[0].model.state_dict().values(), got[1].model.state_dict().values()):
        assert torch.equal(x, y)

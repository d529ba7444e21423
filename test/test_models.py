"""Predictor, decoder, policy, checkpoint and the IntentAgent API (synthetic tensors)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from histories import moving_histories

from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.models import (
    CheckpointMismatchError,
    IntentModel,
    ModelConfig,
    load_checkpoint,
    prediction_loss,
    save_checkpoint,
)
from intent_decision.models.agent import IntentAgent
from intent_decision.planning.pipeline import IntentAgentPolicy

SMALL = ModelConfig(d_model=16, n_heads=2, intention_dim=8, pred_hidden=32, policy_hidden=32)


def _model(config=SMALL, seed=0):
    torch.manual_seed(seed)
    return IntentModel(config).eval()


def _hist(K, H=16, seed=0):
    hist = moving_histories(np.random.default_rng(seed), K, H, lateral_noise=0.1)
    hist[:, :, 5] = 1.0
    return hist, np.ones((K, H), bool)


def _table(n_present, N=8, seed=0):
    rng = np.random.default_rng(seed)
    table = np.zeros((1 + N, 8), np.float32)
    table[:, 7] = 1.0
    for i in range(1 + n_present):
        table[i, :6] = [1, i * 3, 50 + 15 * i + rng.normal(), 4 * (i % 3), 20 + rng.normal(), 0]
    return table


def test_predictor_shapes_and_padding():
    model = _model()
    hist, mask = _hist(5)
    mask[3] = False  # a padding row
    mask[4, :10] = False  # a short history
    p, ref = model.predictor.from_history(torch.from_numpy(hist), torch.from_numpy(mask))
    assert p.shape == (5, SMALL.intention_dim) and ref.shape == (5, 2)
    assert torch.all(p[3] == 0) and torch.any(p[4] != 0)
    fut = model.decoder(p)
    assert fut.shape == (5, 16, 6)
    # batched over a minibatch of steps: (B*N) rows give the same as one step at a time
    p2, _ = model.predictor.from_history(torch.from_numpy(hist[:2]), torch.from_numpy(mask[:2]))
    assert torch.allclose(p[:2], p2, atol=1e-6)


def test_missing_vehicle_changes_no_other_output():
    model = _model()
    hist, mask = _hist(4)
    p_all, _ = model.predictor.from_history(torch.from_numpy(hist), torch.from_numpy(mask))
    mask2, hist2 = mask.copy(), hist.copy()
    mask2[1] = False
    hist2[1] = 0.0
    p_miss, _ = model.predictor.from_history(torch.from_numpy(hist2), torch.from_numpy(mask2))
    keep = [0, 2, 3]
    assert torch.allclose(p_all[keep], p_miss[keep], atol=1e-6)
    assert torch.all(p_miss[1] == 0)


def test_prediction_loss_ignores_masked_targets():
    torch.manual_seed(0)
    pred, target = torch.randn(3, 16, 6), torch.randn(3, 16, 6)
    mask = torch.ones(3, 16, dtype=torch.bool)
    mask[0, 8:] = False
    mask[2] = False
    base = prediction_loss(pred, target, mask)
    target2 = target.clone()
    target2[~mask] = 1e6  # garbage where masked
    assert torch.allclose(prediction_loss(pred, target2, mask), base)
    # hand value: sum of per-sample Euclidean errors / (F * valid samples)
    err = torch.linalg.vector_norm(pred - target, dim=-1)
    assert torch.allclose(base, err[mask].sum() / (6 * mask.sum()), atol=1e-6)
    full = prediction_loss(pred, target, torch.ones(3, 16, dtype=torch.bool))
    assert torch.allclose(full, err.sum() / (16 * 6 * 3), atol=1e-6)  # paper's 1/(H·F)


def test_predictor_gets_no_gradient_from_policy():
    model = _model()
    hist, mask = _hist(8)
    p, _ = model.predictor.from_history(torch.from_numpy(hist), torch.from_numpy(mask))
    state = torch.zeros(1, 9, 7)
    state[0, :, 0] = 1
    model.logits(state, p[None]).sum().backward()
    assert all(q.grad is None for q in model.predictor.parameters())


def test_policy_ignores_padding_rows_and_ablation():
    model = _model()
    state = torch.zeros(1, 9, 7)
    state[0, :4, 0] = 1
    state[0, :4, 1:] = torch.randn(4, 6)
    p = torch.randn(1, 8, SMALL.intention_dim)
    a = model.logits(state, p)
    state2, p2 = state.clone(), p.clone()
    state2[0, 6, 1:] = 5.0  # padding row (presence 0) content
    p2[0, 6] = 7.0
    assert torch.allclose(a, model.logits(state2, p2), atol=1e-6)
    p3 = p.clone()
    p3[0, 0] += 1.0  # a present SV's intention changes the decision logits
    assert not torch.allclose(a, model.logits(state, p3))
    abl = _model(dataclasses.replace(SMALL, use_intentions=False))
    la = abl.logits(state, p)
    assert torch.allclose(la, abl.logits(state, p3)) and torch.allclose(la, abl.logits(state, None))


def _save(tmp_path, model, scenario="straight_road", name="a.pt"):
    return save_checkpoint(
        tmp_path / name,
        model,
        scenario=scenario,
        method="ours",
        state_matrix=StateMatrixConfig(),
        training={"global_step": 7},
    )


def test_checkpoint_round_trip_identical_actions(tmp_path):
    model = _model()
    path = _save(tmp_path, model)
    ckpt = load_checkpoint(path, "straight_road")
    assert ckpt.model_config == SMALL and ckpt.training["global_step"] == 7
    agent = IntentAgent.load(path, "straight_road")
    assert (agent.scenario, agent.horizon, agent.n_svs) == ("straight_road", 16, 8)
    assert agent.intention_dim == SMALL.intention_dim and agent.use_intentions
    rng = np.random.default_rng(1)
    for seed in range(5):
        table = _table(5, seed=seed)
        p = rng.normal(size=(8, SMALL.intention_dim)).astype(np.float32)
        s = torch.from_numpy(state_matrix(table))[None]
        p_t = torch.from_numpy(p)
        p_t[table[1:, 0] == 0] = 0
        with torch.no_grad():
            expect = int(model.logits(s, p_t[None]).argmax())
        assert agent.act(table, p) == expect


def test_checkpoint_refuses_wrong_scenario_and_shapes(tmp_path):
    path = _save(tmp_path, _model())
    with pytest.raises(CheckpointMismatchError, match="straight_road"):
        load_checkpoint(path, "roundabout")
    data = torch.load(path, weights_only=True)
    data["model_config"]["intention_dim"] = 4
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(CheckpointMismatchError, match="weights do not match"):
        load_checkpoint(tmp_path / "bad.pt")
    data["model_config"]["n_svs"] = 5
    torch.save(data, tmp_path / "bad2.pt")
    with pytest.raises(CheckpointMismatchError, match="SVs"):
        load_checkpoint(tmp_path / "bad2.pt")
    torch.save({"x": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointMismatchError):
        load_checkpoint(tmp_path / "other.pt")
    assert issubclass(CheckpointMismatchError, ValueError)


def test_agent_api_and_reload(tmp_path):
    agent = IntentAgent.load(_save(tmp_path, _model(seed=0)))
    assert agent.predict_intentions(np.zeros((0, 16, 6)), np.zeros((0, 16), bool)).shape == (0, 8)
    hist, mask = _hist(3)
    p = agent.predict_intentions(hist, mask)
    assert p.shape == (3, 8) and p.dtype == np.float32
    traj = agent.decode_trajectories(hist, mask)
    assert traj.shape == (3, 16, 2) and traj.dtype == np.float32
    buf = TrajectoryBuffer(16)
    table = _table(3)
    buf.push(table)
    rows = agent.intentions_for_table(buf, table)
    assert rows.shape == (8, 8) and np.all(rows[3:] == 0) and np.any(rows[:3] != 0)
    assert agent.act(table, None) in range(5)
    with pytest.raises(ValueError):
        agent.predict_intentions(np.zeros((2, 10, 6)), np.zeros((2, 10), bool))
    other = _save(tmp_path, _model(seed=3), name="b.pt")
    agent.reload(other)
    assert not np.allclose(agent.predict_intentions(hist, mask), p)
    wrong = _save(tmp_path, _model(ModelConfig()), name="c.pt")
    with pytest.raises(CheckpointMismatchError):
        agent.reload(wrong)


def test_policy_deterministic_across_instances(tmp_path):
    path = _save(tmp_path, _model())
    pols = [IntentAgentPolicy.from_checkpoint(path, "straight_road") for _ in range(2)]
    pols[1].decode_at_inference = True
    for pol in pols:
        pol.reset(0)
    tables = [_table(6, seed=s) for s in range(20)]
    for t, table in enumerate(tables):
        table[1:7, 2] += t * 4.0  # moving SVs
        a, b = (pol.act(table.copy()) for pol in pols)
        assert a == b
        assert np.array_equal(pols[0].last_intentions, pols[1].last_intentions)
    assert pols[1].last_trajectories.shape == (8, 16, 2)


FIXTURES = Path(__file__).parent / "fixtures"


def test_legacy_checkpoint_same_intentions_and_actions():
    """A checkpoint saved, and reference outputs recorded, with the code before the
    matrix-STFT / functional-forward rewrite (commit 38a3a2d) still load and give the same
    actions, and the same intentions / probabilities to float32 rounding."""
    ref = np.load(FIXTURES / "legacy_ours_ref.npz")
    pol = IntentAgentPolicy.from_checkpoint(FIXTURES / "legacy_ours.pt", "straight_road")
    pol.decode_at_inference = True
    pol.reset(0)
    for t, table in enumerate(ref["tables"]):
        assert pol.act(table) == ref["actions"][t]
        # float32 rounding: the reference was recorded on another CPU (other BLAS kernels)
        np.testing.assert_allclose(pol.last_intentions, ref["intentions"][t], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(
            pol.last_trajectories, ref["trajectories"][t], rtol=1e-5, atol=2e-3
        )
        probs = pol.agent.action_probabilities(table, pol.last_intentions)
        np.testing.assert_allclose(probs, ref["probs"][t], atol=1e-5)


def _reference_predictor(net, spec, fv):
    """The predictor's forward as it was written before (module calls, torch.stft input)."""
    K, W, M = spec.shape[0], net.n_freq, net.n_frames
    trend = spec.permute(0, 2, 1, 3, 4).reshape(K, W, 6 * M * 2)
    x = net.embed(torch.cat([trend, fv.reshape(K, 1, M).expand(K, W, M)], -1)) + net.freq_emb
    q, k, v = (
        f(x).reshape(K, W, net.n_heads, net.d_k).transpose(1, 2)
        for f in (net.L_q, net.L_k, net.L_v)
    )
    attn = torch.softmax(q @ k.transpose(-1, -2) / np.sqrt(net.d_k), dim=-1)
    x = net.norm1(x + net.combine((attn @ v).transpose(1, 2).reshape(K, W, -1)))
    x = net.norm2(x + net.ffn(x))
    return net.intention_decoder(x.reshape(K, -1))


def test_fast_paths_match_reference_default_size(tmp_path):
    """Default-size model: predictor (matrix STFT), decoder (matrix ISTFT), actor, critic
    against the reference computation; the saved state dict has the same keys/shapes."""
    from intent_decision.features.spectral import (
        frame_validity,
        istft,
        normalize_history,
        spectrogram_to_real,
        stft,
    )

    model = _model(ModelConfig(), seed=4)
    sd = load_checkpoint(_save(tmp_path, model), "straight_road").model.state_dict()
    assert {k: v.shape for k, v in sd.items()} == {
        k: v.shape for k, v in model.state_dict().items()
    }
    hist, mask = _hist(12, seed=2)
    mask[3, :9] = False
    mask[7] = False
    cfg = model.config.spectral
    with torch.no_grad():
        p, _ = model.predictor.from_history(torch.from_numpy(hist), torch.from_numpy(mask))
        norm, m, _ = normalize_history(hist, mask, cfg)
        spec = spectrogram_to_real(stft(norm, cfg))
        p_ref = _reference_predictor(model.predictor, spec, frame_validity(m, cfg))
        p_ref = p_ref * m.any(-1, keepdim=True)
        assert torch.allclose(p, p_ref, rtol=1e-5, atol=1e-5)
        d = model.decoder
        d_ref = istft(d.spectrogram(p), cfg, d.window)
        assert torch.allclose(d(p), d_ref, atol=1e-5)
        s = torch.from_numpy(np.stack([state_matrix(_table(n, seed=n)) for n in range(9)]))
        pp = p_ref[:8].expand(9, 8, -1).clone()
        logits, value = model.logits_and_value(s, pp)
        assert torch.equal(logits, model.actor(s, pp)) and torch.equal(value, model.value(s, pp))
        assert torch.equal(logits.argmax(-1), model.logits(s, pp).argmax(-1))


_DETERMINISM_SCRIPT = """
import sys, numpy as np
from intent_decision.planning.pipeline import IntentAgentPolicy
ref = np.load(sys.argv[1])
pol = IntentAgentPolicy.from_checkpoint(sys.argv[2], None)
pol.decode_at_inference = True
acts, ints = [], []
for table in ref["tables"]:
    acts.append(pol.act(table))
    ints.append(pol.last_intentions)
sys.stdout.write(np.array(acts).tobytes().hex() + " " + np.stack(ints).tobytes().hex())
"""


def test_two_processes_identical_intentions_and_actions():
    import subprocess
    import sys

    args = [
        sys.executable,
        "-c",
        _DETERMINISM_SCRIPT,
        str(FIXTURES / "legacy_ours_ref.npz"),
        str(FIXTURES / "legacy_ours.pt"),
    ]
    outs = [subprocess.run(args, capture_output=True, text=True, check=True).stdout for _ in "ab"]
    assert outs[0] == outs[1] and len(outs[0]) > 100


def test_traced_graphs_match_eager_and_follow_weight_updates():
    """The traced inference graphs compute what the eager modules compute, for masks the
    trace never saw (a missing vehicle, a short history), use the model's live weights,
    and fall back to the eager modules for other row counts."""
    from intent_decision.models.traced import TracedGraphs

    model = _model(ModelConfig(), seed=5)
    graphs = TracedGraphs(model, rows=8, batch=2)
    hist, mask = _hist(8, seed=3)
    mask[2] = False
    mask[5, :11] = False
    h, m = torch.from_numpy(hist), torch.from_numpy(mask)
    s = torch.from_numpy(np.stack([state_matrix(_table(n, seed=n)) for n in (3, 8)]))

    def check():
        with torch.inference_mode():
            p, ref = graphs.predictor(h, m)
            p_eager, ref_eager = model.predictor.from_history(h, m)
            torch.testing.assert_close(p, p_eager, rtol=1e-5, atol=1e-6)
            assert torch.equal(ref, ref_eager) and torch.all(p[2] == 0) and torch.any(p[5] != 0)
            last = torch.zeros(8, 6)
            xy = graphs.decode_xy(p, ref, last)
            assert xy.shape == (8, 16, 2)
            eager_xy = graphs.decode_xy(p[:3], ref[:3], last[:3])
            torch.testing.assert_close(xy[:3], eager_xy, rtol=1e-5, atol=1e-4)
            pp = p.expand(2, 8, -1)
            logits, value = graphs.actor_critic(s, pp)
            logits_e, value_e = model.logits_and_value(s, pp)
            torch.testing.assert_close(logits, logits_e, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(value, value_e, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(graphs.actor(s, pp), logits_e, rtol=1e-5, atol=1e-6)
            return p

    before = check()
    model.load_state_dict(_model(ModelConfig(), seed=6).state_dict())  # in place
    after = check()
    assert not torch.allclose(before, after)


def test_fused_decision_equals_separate_predictor_and_planner_calls(tmp_path):
    """IntentAgentPolicy (evaluate) decides through one fused graph; the ROS predictor and
    planner nodes call predict_intentions and act separately. Both give the same bits."""
    path = _save(tmp_path, _model(ModelConfig(), seed=7))
    pol = IntentAgentPolicy.from_checkpoint(path, "straight_road")
    agent = IntentAgent.load(path, "straight_road")
    buf = TrajectoryBuffer(16)
    for t in range(30):
        table = _table(2 + t % 7, seed=t)
        table[1:, 2] += t * 3.0
        action = pol.act(table)
        buf.push(table)
        p = agent.intentions_for_table(buf, table)
        assert np.array_equal(pol.last_intentions, p)
        assert action == agent.act(table, p)


def test_traced_prediction_loss_gradients_equal_eager():
    from intent_decision.features.spectral import history_spectrogram
    from intent_decision.models.traced import PredictionLossGraph

    model = _model(ModelConfig(), seed=8).train()
    hist, mask = _hist(12, seed=4)
    spec, fv, _ = history_spectrogram(hist, mask, model.config.spectral)
    tokens = model.predictor.tokens_input(spec, fv)
    target = torch.randn(12, 16, 6)
    tmask = torch.rand(12, 16) > 0.3
    graph = PredictionLossGraph(model, rows=12)
    grads = []
    for fn in (graph, graph.module, graph, graph):  # traced (profiled, then optimised), eager
        model.zero_grad(set_to_none=True)
        fn(tokens, target, tmask).backward()
        grads.append([p.grad.clone() for p in model.predictor_parameters()])
    assert graph._graph is not None
    for a, b, c, d in zip(*grads, strict=True):
        for traced in (a, c, d):  # TorchScript's autodiff: equal up to float32 rounding
            torch.testing.assert_close(traced, b, rtol=1e-4, atol=1e-6)


def test_decoder_composed_path_matches_istft_for_many_vehicles():
    """For large batches the decoder composes its last layer with the ISTFT matrix; output
    and gradients equal those of spectrogram -> torch.istft (float32 rounding)."""
    from intent_decision.features.spectral import istft

    model = _model(ModelConfig(), seed=9)
    d = model.decoder
    for K in (8, 300):  # spectrogram path, composed path
        p = torch.randn(K, 16, requires_grad=True)
        out = d(p)
        ref = istft(d.spectrogram(p), d.spectral, d.window)
        torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
        g = torch.autograd.grad(out.square().sum(), [d.mlp[2].weight, d.mlp[2].bias, p])
        g_ref = torch.autograd.grad(ref.square().sum(), [d.mlp[2].weight, d.mlp[2].bias, p])
        for a, b in zip(g, g_ref, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_act_graph_samples_by_inverse_cdf_and_matches_eager():
    """The collection graph's action is the first one whose cumulative probability
    reaches ``u`` (so ``u ~ U(0, 1)`` draws from π), its log-probability is the actor's,
    and the traced graph (2 envs) gives what the eager modules give."""
    from intent_decision.models.traced import TracedGraphs

    model = _model(ModelConfig(), seed=7)
    graphs = TracedGraphs(model, rows=16, batch=2)
    hist, mask = _hist(16, seed=4)
    h, m = torch.from_numpy(hist), torch.from_numpy(mask)
    s = torch.from_numpy(np.stack([state_matrix(_table(n, seed=n)) for n in (5, 8)]))
    with torch.inference_mode():
        p_ref, _ = model.predictor.from_history(h, m)
        logits = model.actor(s, p_ref.reshape(2, 8, -1))
        cdf = torch.softmax(logits, -1).cumsum(-1).numpy()
        logp = torch.log_softmax(logits, -1)
        for u in (0.0, 0.1, 0.37, 0.5, 0.81, 0.999, 1.0):
            uu = torch.full((2,), u)
            p, action, lp = graphs.act(h, m, s, uu)
            expected = [min(int(np.searchsorted(c, u, side="left")), 4) for c in cdf]
            assert action.tolist() == expected, u
            torch.testing.assert_close(lp, logp[torch.arange(2), action], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(p, p_ref, rtol=1e-5, atol=1e-6)
            # one env (other shapes than traced): the eager module, same numbers
            p1, a1, lp1 = graphs.act(h[:8], m[:8], s[:1], uu[:1])
            torch.testing.assert_close(p1, p_ref[:8], rtol=1e-5, atol=1e-6)
            assert int(a1[0]) == expected[0]
            torch.testing.assert_close(lp1[0], lp[0], rtol=1e-5, atol=1e-6)


def test_maneuver_hold_decides_by_episode_and_step():
    from intent_decision.models.agent import ManeuverHold

    hold = ManeuverHold(3)
    assert [hold.hold(0, t, 10 + t) for t in range(7)] == [10, 10, 10, 13, 13, 13, 16]
    assert hold.hold(1, 0, 4) == 4  # a new episode decides at once
    assert hold.hold(1, 2, 9) == 4
    assert hold.hold(1, 4, 7) == 7  # step 3 missed: step 4 is past the hold, decides
    assert hold.hold(1, 5, 8) == 7
    every = ManeuverHold(1)
    assert [every.hold(0, t, t) for t in range(3)] == [0, 1, 2]
    with pytest.raises(ValueError, match="decision period"):
        ManeuverHold(0)

"""The numpy inference engine against the torch modules it fuses (models/numpy_engine.py)."""

import dataclasses

import numpy as np
import pytest
import torch
from histories import moving_histories

from intent_decision.features.spectral import normalize_history
from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.models import IntentModel, ModelConfig, save_checkpoint
from intent_decision.models.agent import IntentAgent, fit_rows
from intent_decision.models.backends import NumpyBackend
from intent_decision.models.numpy_engine import NumpyEngine, fill_history, softmax
from intent_decision.models.torch_backend import TorchBackend
from intent_decision.planning.pipeline import IntentAgentPolicy

SM = StateMatrixConfig()


def _model(config=None, seed=0, scale=0.3):
    """A model with perturbed weights (zero-initialised parts would hide mistakes)."""
    torch.manual_seed(seed)
    model = IntentModel(config or ModelConfig()).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * scale)
    return model


def _histories(K=8, H=16, seed=0):
    """Moving vehicles with every kind of gap: a missing row, a short history, a gap in
    the middle, a vehicle seen once, a vehicle whose latest sample is missing."""
    rng = np.random.default_rng(seed)
    hist = moving_histories(rng, K, H, lateral_noise=0.3)
    hist[:, :, 3] = rng.normal(0, 1, (K, H))
    psi = rng.normal(0, 0.2, (K, H))
    hist[:, :, 4], hist[:, :, 5] = np.sin(psi), np.cos(psi)
    mask = np.ones((K, H), bool)
    mask[1] = False
    hist[1] = 0.0
    mask[2, :11] = False
    mask[3, 5:9] = False
    mask[4, :-1] = False
    mask[5, -3:] = False
    return hist, mask


def _table(seed=0, n_present=6):
    rng = np.random.default_rng(seed)
    table = np.zeros((9, 8), np.float32)
    table[:, 7] = 1.0
    for i in range(1 + n_present):
        table[i, :6] = [1, i, 40 + 12 * i + rng.normal(), 4 * (i % 4), 22 + rng.normal(), 0]
    return table


@pytest.mark.parametrize(
    "config",
    [
        ModelConfig(),
        ModelConfig(use_intentions=False),
        ModelConfig(d_model=16, n_heads=2),
        ModelConfig(residual_cv=True),
    ],
    ids=["default", "ablation", "small", "residual_cv"],
)
def test_engine_matches_the_torch_modules(config):
    model = _model(config, seed=3)
    engine = NumpyEngine.from_model(model)
    hist, mask = _histories()
    h, m = torch.from_numpy(hist), torch.from_numpy(mask)
    with torch.inference_mode():
        p_ref, ref_ref = model.predictor.from_history(h, m)
        last = normalize_history(h, m, config.spectral)[0][:, -1]
        fut = model.decoder(p_ref, last)
        xy_ref = fut[..., :2] * config.spectral.position_scale + ref_ref[:, None]
    p, ref = engine.predictor(hist, mask)
    assert p.dtype == ref.dtype == np.float32
    # intentions up to ~30 (random weights): float32 sums of that size round by ~1e-5
    # differently between numpy's and torch's BLAS kernels, so the tolerance scales with it
    p_scale = max(1.0, float(np.abs(p_ref.numpy()).max()))
    np.testing.assert_allclose(p, p_ref.numpy(), rtol=1e-5, atol=1e-5 * p_scale)
    assert np.array_equal(ref, ref_ref.numpy())
    assert np.all(p[1] == 0) and np.any(p[2] != 0)  # no history -> P = 0
    np.testing.assert_allclose(
        # world-frame positions up to ~1 km (random weights): float32 rounding differs
        # by ~1e-3 m between CPUs' BLAS kernels
        engine.predict_and_decode(hist, mask)[2],
        xy_ref.numpy(),
        rtol=1e-5,
        atol=5e-3,
    )
    states = np.stack([state_matrix(_table(s, n), SM) for s, n in ((0, 2), (1, 8))])
    pp = np.stack([p, p[::-1]])
    with torch.inference_mode():
        logits_ref = model.actor(torch.from_numpy(states), torch.from_numpy(pp)).numpy()
    logits = engine.actor(states, pp)
    logit_scale = max(1.0, float(np.abs(logits_ref).max()))
    np.testing.assert_allclose(logits, logits_ref, rtol=1e-5, atol=1e-5 * logit_scale)
    assert np.array_equal(logits.argmax(-1), logits_ref.argmax(-1))


def test_fill_history_is_normalize_history_before_scaling():
    cfg = ModelConfig().spectral
    hist, mask = _histories(seed=4)
    norm, _, ref = normalize_history(hist, mask, cfg)
    u, ref_np, valid = fill_history(hist, mask, cfg)
    scale = np.array([cfg.position_scale] * 2 + [cfg.velocity_scale] * 2 + [1, 1], np.float32)
    assert np.array_equal(valid, mask.any(-1)) and np.array_equal(ref_np, ref.numpy())
    np.testing.assert_allclose((u / scale)[valid], norm.numpy()[valid], rtol=1e-6, atol=1e-6)
    full = np.ones_like(mask)  # the no-gap fast path
    norm, _, ref = normalize_history(hist, full, cfg)
    u, ref_np, valid = fill_history(hist, full, cfg)
    np.testing.assert_allclose(u / scale, norm.numpy(), rtol=1e-6, atol=1e-6)
    assert valid.all() and np.array_equal(ref_np, ref.numpy())


def test_softmax_survives_rows_far_below_the_global_maximum():
    underflow = [[0.0, 1.0, 2.0], [-500.0, -499.0, -498.0], [1e3, 0.0, -1e9]]  # 0/0
    subnormal = [[0.0, 1.0, 2.0], [-95.0, -90.3, -91.0]]  # row 1: precision lost
    for x in (np.array(underflow, np.float32), np.array(subnormal, np.float32)):
        out = softmax(x, axis=-1)
        ref = torch.softmax(torch.from_numpy(x), dim=-1).numpy()
        assert np.isfinite(out).all()
        np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-7)


def test_engine_follows_in_place_weight_updates():
    """The snapshot is rebuilt when the parameters change in place, and only then."""
    model = _model(seed=1)
    engine = NumpyEngine.from_model(model)
    hist, mask = _histories(seed=2)
    before = engine.predictor(hist, mask)[0]
    built = engine.w_samples
    engine.predictor(hist, mask)
    assert engine.w_samples is built  # unchanged weights: no rebuild
    model.load_state_dict(_model(seed=2).state_dict())
    after = engine.predictor(hist, mask)[0]
    with torch.inference_mode():
        ref = model.predictor.from_history(torch.from_numpy(hist), torch.from_numpy(mask))[0]
    assert not np.allclose(before, after)
    # (these perturbed weights are poorly conditioned: float32 rounding shows at 1e-5)
    np.testing.assert_allclose(after, ref.numpy(), rtol=1e-4, atol=1e-4)
    with torch.no_grad():  # an optimizer-style update of one actor bias
        model.actor.head[2].bias.add_(torch.tensor([5.0, 0, 0, 0, 0]))
    s = state_matrix(_table(), SM)[None]
    assert engine.actor(s, after[None]).argmax() == 0


def _close_to_largest(a: np.ndarray, b: np.ndarray, rel: float = 1e-5) -> None:
    assert np.abs(a - b).max() <= rel * max(1.0, np.abs(b).max())


def test_backends_make_the_same_decisions(tmp_path):
    """A drive through IntentAgentPolicy with either backend: the same maneuvers, the
    intentions and decoded trajectories to float32 rounding; the ROS nodes' separate
    predictor + planner calls give the fused decision's bits."""
    path = save_checkpoint(
        tmp_path / "a.pt", _model(seed=5, scale=0.5), scenario="straight_road",
        method="ours", state_matrix=SM,
    )  # fmt: skip
    pols = {b: IntentAgentPolicy(IntentAgent.load(path, backend=b)) for b in ("numpy", "torch")}
    separate = IntentAgent.load(path)
    buf = TrajectoryBuffer(16)
    assert isinstance(pols["numpy"].agent.runtime, NumpyBackend)
    assert isinstance(pols["torch"].agent.runtime, TorchBackend)
    actions = {b: [] for b in pols}
    for t in range(60):
        table = _table(seed=t, n_present=2 + t % 7)
        table[1:, 2] += t * 3.0
        for b, pol in pols.items():
            pol.decode_at_inference = t % 2 == 0
            actions[b].append(pol.act(table))
        # to float32 rounding of the largest value (these weights give |P| ~ 60 and
        # decoded positions of kilometres)
        _close_to_largest(pols["numpy"].last_intentions, pols["torch"].last_intentions)
        if t % 2 == 0:
            _close_to_largest(pols["numpy"].last_trajectories, pols["torch"].last_trajectories)
        buf.push(table)
        p = separate.intentions_for_table(buf, table)
        assert np.array_equal(p, pols["numpy"].last_intentions)
        assert separate.act(fit_rows(table, 8), p) == actions["numpy"][-1]
    assert actions["numpy"] == actions["torch"] and len(set(actions["numpy"])) > 1


def test_backend_choice_and_errors(tmp_path):
    model = _model(seed=6)
    path = save_checkpoint(
        tmp_path / "t.pt", model, scenario="straight_road", method="ours",
        state_matrix=SM, inference={"backend": "torch"},
    )  # fmt: skip
    assert IntentAgent.load(path).backend == "torch"
    assert IntentAgent.load(path, backend="numpy").backend == "numpy"
    with pytest.raises(ValueError, match="unknown inference backend 'onnx'"):
        IntentAgent.load(path, backend="onnx")
    agent = IntentAgent.load(path, backend="numpy")
    other = save_checkpoint(
        tmp_path / "o.pt", _model(seed=7), scenario="straight_road", method="ours",
        state_matrix=dataclasses.replace(SM, position_scale=50.0),
    )  # fmt: skip
    hist, mask = _histories(seed=8)
    before = agent.predict_intentions(hist, mask)
    agent.reload(other)
    assert agent.state_matrix_config.position_scale == 50.0
    assert not np.allclose(agent.predict_intentions(hist, mask), before)
    assert agent.predict_intentions(hist[:0], mask[:0]).shape == (0, 16)


def _cv_drive(K=8, H=16, dt=0.2):
    """Vehicles at constant velocity: their histories and their true futures."""
    rng = np.random.default_rng(11)
    x0, y0 = rng.uniform(-80, 80, (K, 1)), rng.uniform(-10, 10, (K, 1))
    vx, vy = rng.uniform(5, 25, (K, 1)), rng.uniform(-2, 2, (K, 1))
    t = np.arange(2 * H)[None] * dt
    track = np.zeros((K, 2 * H, 6), np.float32)
    track[..., 0], track[..., 1] = x0 + vx * t, y0 + vy * t
    track[..., 2], track[..., 3] = vx, vy
    psi = np.arctan2(vy, vx)
    track[..., 4], track[..., 5] = np.sin(psi), np.cos(psi)
    return track[:, :H], np.ones((K, H), bool), track[:, H:]


def test_constant_velocity_future_is_exact_for_constant_velocity_traffic():
    from intent_decision.features.spectral import constant_velocity_future, normalize_future

    cfg = ModelConfig().spectral
    hist, mask, future = _cv_drive(dt=cfg.dt)
    norm, _, ref = normalize_history(hist, mask, cfg)
    cv = constant_velocity_future(norm[:, -1], cfg)
    np.testing.assert_allclose(cv.numpy(), normalize_future(future, ref, cfg).numpy(), atol=1e-5)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_untrained_residual_decoder_predicts_constant_velocity(tmp_path, backend):
    """A residual_cv decoder starts at zero residual: the decoded futures are the
    constant-velocity extrapolation, exact for constant-velocity traffic; the paper's
    decoder is nowhere near it untrained."""
    hist, mask, future = _cv_drive()
    for residual, close in ((True, True), (False, False)):
        torch.manual_seed(0)
        model = IntentModel(ModelConfig(residual_cv=residual))
        path = save_checkpoint(
            tmp_path / f"{residual}.pt", model, scenario="straight_road", method="ours",
            state_matrix=SM,
        )  # fmt: skip
        agent = IntentAgent.load(path, backend=backend)
        xy = agent.decode_trajectories(hist, mask)
        assert np.allclose(xy, future[..., :2], atol=1e-3) == close
        if residual:  # the decide path (render, decode_at_inference) decodes the same
            pol = IntentAgentPolicy(agent, decode_at_inference=True)
            table = np.zeros((9, 8), np.float32)
            table[:, 0], table[:, 1] = 1, np.arange(9)
            for k in range(16):
                table[0, 2:] = [k * 4.0, 0, 20, 0, 0, 1]
                table[1:, 2:] = hist[:, k]
                pol.act(table)
            np.testing.assert_allclose(pol.last_trajectories, future[..., :2], atol=1e-3)


def test_residual_training_target_is_the_deviation_from_constant_velocity():
    """The predictor's update compares the decoder's residual with targets minus the
    constant-velocity extrapolation: for constant-velocity traffic an untrained
    residual decoder has (almost) zero loss, and the loss is the full one's otherwise."""
    from intent_decision.learning.predictor_worker import PredictorJob, run_predictor_steps
    from intent_decision.models.traced import PredictionLossGraph

    hist, mask, future = _cv_drive()
    job = PredictorJob(
        hist=hist[None], hist_mask=mask[None], future=future[None],
        future_mask=np.ones((1, 8, 16), bool), sv_present=np.ones((1, 8), bool),
        perms=[torch.zeros(1, dtype=torch.long)], seed=0, batch_size=1, max_svs=0,
        max_grad_norm=0.5,
    )  # fmt: skip
    losses = {}
    for residual in (True, False):
        torch.manual_seed(0)
        model = IntentModel(ModelConfig(residual_cv=residual))
        opt = torch.optim.Adam(model.predictor_parameters(), lr=0.0)
        losses[residual] = run_predictor_steps(model, opt, PredictionLossGraph(model, 0), job)[0]
    assert losses[True] < 1e-5 < 0.01 < losses[False]

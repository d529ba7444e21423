"""The lookahead reference, the prediction shield and resumable evaluations."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from intent_decision.evaluation.evaluate import evaluate
from intent_decision.evaluation.policy_specs import PolicySpecError, load_policy
from intent_decision.features.vehicle_table import VX, VY, X, Y, empty_table
from intent_decision.maneuvers import FASTER, IDLE, SLOWER
from intent_decision.planning.lookahead import LookaheadConfig, LookaheadPolicy
from intent_decision.planning.shield import PredictionShield, rectangle_gap
from intent_decision.planning.shield_config import ShieldConfig, parse_shield_spec
from intent_decision.scenarios import make_env


# ----------------------------------------------------------------------------- lookahead
def test_lookahead_spec_parsing_and_errors():
    cfg = LookaheadConfig.from_spec("lookahead:horizon=4,candidates=FASTER+SLOWER,svs=cv")
    assert (cfg.horizon, cfg.candidates, cfg.svs) == (4, (FASTER, SLOWER), "cv")
    assert LookaheadConfig.from_spec("lookahead_cv").svs == "cv"
    assert LookaheadConfig.from_spec("lookahead") == LookaheadConfig()
    for bad in (
        "lookahead:horizon=0",
        "lookahead:depth=3",
        "lookahead:candidates=UP",
        "lookahead:x",
    ):
        with pytest.raises(PolicySpecError):
            load_policy(bad, "intersection_v0")
    with pytest.raises(RuntimeError, match="reads the simulator"):
        LookaheadPolicy("intersection_v0").act(empty_table(8))


def test_lookahead_route_svs_follow_their_lanes_at_constant_speed():
    """``svs=route``: in a copy every SV keeps its speed and stays on the lanes of its
    own route (no IDM, no right-of-way stop), the env itself is untouched."""
    import copy

    from intent_decision.planning.lookahead import _route_svs

    assert LookaheadConfig.from_spec("lookahead:svs=route").svs == "route"
    assert LookaheadPolicy("intersection_v0", LookaheadConfig(svs="route")).name == (
        "lookahead_route"
    )
    env = make_env("intersection_v0")
    env.reset(seed=900003)
    real = env.unwrapped
    for _ in range(10):  # let traffic build up
        env.step(IDLE)
    sim = copy.deepcopy(real)
    _route_svs(sim)
    svs = [v for v in sim.road.vehicles if v is not sim.vehicle]
    speeds = [v.speed for v in svs]
    routes = [[tuple(ln[:2]) for ln in v.route or []] for v in svs]
    for _ in range(10):
        sim.step(IDLE)
    moving = [(v, sp, r) for v, sp, r in zip(svs, speeds, routes, strict=True) if not v.crashed]
    assert len(moving) >= 3
    for v, speed, route in moving:
        assert v.speed == pytest.approx(speed, abs=0.3)
        _, lat = v.lane.local_coordinates(v.position)
        assert abs(lat) < 1.0 and (not route or tuple(v.lane_index[:2]) in route)
    assert not any("act" in vars(v) for v in real.road.vehicles)
    env.close()


def test_lookahead_solves_an_episode_idle_crashes():
    """Seed 10000 of intersection_v0: `idle` collides (results/reference), the lookahead
    waits for its gap and reaches the exit."""
    idle = evaluate("intersection_v0", "idle", episodes=1, seed=10000, progress=False)
    assert idle["episodes"][0]["outcome"] == "collision"
    la = evaluate("intersection_v0", "lookahead", episodes=1, seed=10000, progress=False)
    assert la["episodes"][0]["outcome"] == "success"
    assert la["method"] == "lookahead"


# ----------------------------------------------------------------------------- geometry
def test_rectangle_gap():
    d = np.array([[7.0, 0.0], [0.0, 3.0], [4.0, 0.0], [2.9, 2.9]])
    same = np.zeros(4)
    gap = rectangle_gap(d, same, same)
    assert gap[:3] == pytest.approx([2.0, 1.0, -1.0])  # ahead, beside, overlapping
    assert gap[3] > 0  # diagonal: apart
    # crossing at right angles: the SV's length lies across the ego
    cross = rectangle_gap(np.array([[0.0, 3.0]]), np.zeros(1), np.full(1, np.pi / 2))
    assert cross[0] == pytest.approx(3.0 - 1.0 - 2.5)
    # turned -45 deg off the ego's corner: apart along its own axis, though its extent
    # along both of the ego's axes overlaps the ego's (a bounding-box test would say hit)
    d = np.array([[3.2, 3.2]])
    diag = rectangle_gap(d, np.zeros(1), np.full(1, -np.pi / 4))
    assert diag[0] == pytest.approx(3.2 * np.sqrt(2) - (1.0 + 3.5 * np.sqrt(0.5)))


# ----------------------------------------------------------------------------- shield
@pytest.mark.parametrize("scenario", ["intersection_v0", "roundabout", "straight_road"])
def test_ego_rollout_follows_the_simulated_ego(scenario):
    """FASTER held for 2 s: the kinematic rollout stays within 1 m of the simulator's ego."""
    shield = PredictionShield(scenario)
    env = make_env(scenario)
    errors = []
    for seed in (900000, 900001):
        table, _ = env.reset(seed=seed)
        shield.reset()
        predicted, actual = [], []
        for _ in range(25):
            predicted.append(shield.ego_rollout(table, [FASTER])[0][0])
            shield.choose(table, None, FASTER)  # track what the ego is told
            table, _, term, trunc, _ = env.step(FASTER)
            actual.append(table[0, 2:4].astype(float))
            if term or trunc:
                break
        actual = np.array(actual)
        for k, p in enumerate(predicted):
            n = min(len(actual) - k, len(p))
            errors.append(np.linalg.norm(p[:n] - actual[k : k + n], axis=1).max())
    env.close()
    assert np.median(errors) < 1.0, errors


def _road_table(svs: list[tuple[float, float, float]]) -> np.ndarray:
    """Straight road: ego on lane 1 (y = 4 m) at x = 100 m, 25 m/s; SVs (x, y, speed)."""
    table = empty_table(8)
    rows = [(100.0, 4.0, 25.0), *svs]
    for i, (x, y, v) in enumerate(rows):
        table[i, :8] = (1.0, i, x, y, v, 0.0, 0.0, 1.0)
    return table


def test_shield_keeps_a_safe_proposal_and_vetoes_a_collision():
    free = PredictionShield("straight_road")
    assert free.choose(_road_table([]), None, FASTER) == FASTER
    assert free.stats.vetoes == 0
    blocked = PredictionShield("straight_road", ShieldConfig(predictions="cv"))
    table = _road_table([(125.0, 4.0, 5.0)])  # a slow SV 25 m ahead in the ego's lane
    action = blocked.choose(table, None, FASTER)
    assert action != FASTER and blocked.stats.vetoes == 1
    first = blocked.stats.last["first_collision_step"]
    assert first["FASTER"] < blocked.steps and first[blocked.stats.last["action"]] == blocked.steps


def test_shield_uses_the_decoded_futures():
    """The same table: an SV whose decoded future stops in front of the ego is a threat
    only with the decoded futures (its constant-velocity future drives away)."""
    table = _road_table([(130.0, 4.0, 25.0)])
    futures = np.zeros((8, 16, 2))
    futures[0] = (130.0, 4.0)  # the decoder says: it stops where it is
    decoded = PredictionShield("straight_road", ShieldConfig(predictions="decoded"))
    cv = PredictionShield("straight_road", ShieldConfig(predictions="cv"))
    assert cv.choose(table, futures, FASTER) == FASTER
    assert decoded.choose(table, futures, FASTER) != FASTER


def test_shield_restores_the_speed_the_policy_asked_for():
    # progress off: the shield itself would otherwise send FASTER on the clear road
    shield = PredictionShield("straight_road", ShieldConfig(predictions="cv", progress=False))
    # a slower SV 35 m ahead, both neighbouring lanes taken beside the ego: only SLOWER
    blocked = _road_table([(135.0, 4.0, 10.0), (100.0, 0.0, 25.0), (100.0, 8.0, 25.0)])
    assert shield.choose(blocked, None, IDLE) == SLOWER  # vetoed
    assert shield._actual < shield._intended
    speed = 25.0
    for _ in range(4):  # the lane ahead is clear again, the policy still says IDLE
        table = _road_table([])
        table[0, 4] = speed
        shield.choose(table, None, IDLE)
        speed = float(shield.target_speeds[shield._actual])  # the ego reaches its target
    assert shield.stats.restorations >= 1
    assert shield._actual == shield._intended and speed == 25.0


def test_shield_spec_and_config_errors():
    path, cfg = parse_shield_spec("shield:ckpt.pt,horizon_s=3.0,predictions=cv")
    assert path == "ckpt.pt" and cfg == ShieldConfig(horizon_s=3.0, predictions="cv")
    for bad in ("shield:", "shield:x.pt,depth=1", "shield:x.pt,margin=wide"):
        with pytest.raises((ValueError, PolicySpecError)):
            load_policy(bad, "straight_road")
    with pytest.raises(ValueError, match="predictions"):
        ShieldConfig(predictions="oracle")
    with pytest.raises(ValueError, match="horizon"):
        load_policy("shield:checkpoints/straight_road/ours_seed1.pt,horizon_s=9", "straight_road")


def test_shielded_checkpoint_evaluates_and_vetoes():
    spec = "shield:checkpoints/intersection_v0/ours_seed1.pt"
    pol = load_policy(spec, "intersection_v0")
    rep = evaluate("intersection_v0", pol, episodes=2, seed=900000, progress=False)
    assert rep["method"] == "ours_shield"
    assert pol.shield.stats.decisions == sum(e["steps"] for e in rep["episodes"])
    assert pol.shield.stats.vetoes > 0


def test_an_episode_does_not_depend_on_the_one_before():
    """A shielded ``ours_plan`` episode of the straight road ends the same after another
    episode as alone: the shield's lane tracking starts afresh (seed 10048 ends one lane
    beside where 10049 starts)."""
    spec = "shield:checkpoints/straight_road/ours_plan_seed1.pt"
    after = evaluate("straight_road", spec, episodes=2, seed=10048, progress=False)
    alone = evaluate("straight_road", spec, episodes=1, seed=10049, progress=False)
    assert after["episodes"][1] == alone["episodes"][0]


# ----------------------------------------------------------------------------- resume
class _Interrupting:
    """idle, interrupted (KeyboardInterrupt) at the start of its ``stop``-th episode."""

    name = "idle"

    def __init__(self, stop: int) -> None:
        self.stop, self.episodes = stop, 0

    def reset(self, seed=None) -> None:
        self.episodes += 1
        if self.episodes == self.stop:
            raise KeyboardInterrupt

    def act(self, table) -> int:
        return IDLE


def test_interrupted_evaluation_resumes_where_it_stopped(tmp_path):
    out = tmp_path / "idle.json"
    with pytest.raises(KeyboardInterrupt):
        evaluate(
            "intersection_v0", _Interrupting(3), episodes=4, seed=10000, progress=False, out=out
        )
    partial = tmp_path / "idle.json.partial.jsonl"
    assert len(partial.read_text().splitlines()) == 1 + 2  # header + 2 finished episodes
    resumed = _Interrupting(99)
    rep = evaluate("intersection_v0", resumed, episodes=4, seed=10000, progress=False, out=out)
    assert resumed.episodes == 2  # only the two unfinished episodes ran
    assert not partial.exists()
    whole = evaluate("intersection_v0", "idle", episodes=4, seed=10000, progress=False)
    assert rep["episodes"] == whole["episodes"] and rep["summary"] == whole["summary"]
    assert json.loads(out.read_text())["episodes"] == whole["episodes"]


# ----------------------------------------------------------------------------- plan features
def test_clearances_rank_the_candidates_and_follow_tracks_the_applied_maneuver():
    check = PredictionShield("straight_road", ShieldConfig(predictions="cv"))
    free = check.clearances(_road_table([]), None)
    assert free.dtype == np.float32 and np.array_equal(free, np.ones(5, np.float32))
    check.reset()
    blocked = _road_table([(125.0, 4.0, 5.0)])  # a slow SV 25 m ahead in the ego's lane
    c = check.clearances(blocked, None)
    assert ((c >= 0.0) & (c <= 1.0)).all()
    assert c[FASTER] <= c[IDLE] < c[SLOWER] < 1.0  # braking meets it latest
    ahead = _road_table([(140.0, 4.0, 15.0)])  # 40 m ahead at 15 m/s, the ego at 20 m/s
    ahead[0, 4] = 20.0
    check.reset()
    c_ahead = check.clearances(ahead, None)
    assert c_ahead[FASTER] < 1.0 and c_ahead[IDLE] == c_ahead[SLOWER] == 1.0
    check.reset()
    c = check.clearances(blocked, None)
    assert c[0] == 1.0 and c[2] == 1.0  # both neighbouring lanes are free
    # the same numbers as the veto's first colliding steps
    veto = PredictionShield("straight_road", ShieldConfig(predictions="cv"))
    veto.choose(blocked, None, IDLE)
    first = veto.stats.last["first_collision_step"]
    assert c[FASTER] == first["FASTER"] / veto.steps and c[IDLE] == first["IDLE"] / veto.steps
    before = check._actual
    check.follow(SLOWER)
    assert check._actual == before - 1  # the target speed follows what was applied


def test_plan_rows_in_the_policy_input():
    """(B, N, D) intentions equal (B, 1+N, D) with a zero ego row, in torch and numpy;
    a non-zero ego row changes the output."""
    import torch

    from intent_decision.models.networks import IntentModel, ModelConfig, with_plan
    from intent_decision.models.numpy_engine import NumpyEngine

    torch.manual_seed(0)
    model = IntentModel(ModelConfig(intention_dim=8, plan_features=True)).eval()
    rng = np.random.default_rng(0)
    state = rng.uniform(-1, 1, (3, 9, 7)).astype(np.float32)
    state[..., 0] = 1.0
    p = rng.normal(size=(3, 8, 8)).astype(np.float32)
    zero = with_plan(p, np.zeros((3, 5)))
    plan = with_plan(p, rng.uniform(0, 1, (3, 5)))
    assert zero.shape == (3, 9, 8) and np.array_equal(zero[:, 1:], p)
    with torch.no_grad():
        out = [
            model.actor(torch.from_numpy(state), torch.from_numpy(x)).numpy()
            for x in (p, zero, plan)
        ]
    assert np.array_equal(out[0], out[1]) and not np.allclose(out[0], out[2])
    engine = NumpyEngine.from_model(model)
    for x, ref in zip((p, zero, plan), out, strict=True):
        np.testing.assert_allclose(engine.actor(state, x), ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="use_intentions"):
        ModelConfig(use_intentions=False, plan_features=True)


def test_plan_features_train_and_evaluate(tmp_path):
    """A short ours_plan run: the buffer's ego rows hold the candidates' checks, the stored
    log-probabilities are the policy's on the stored inputs, and the checkpoint evaluates
    with the checks (an agent without them refuses)."""
    import sys

    import torch

    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import JointPPO
    from intent_decision.learning.rollout import RolloutCollector
    from intent_decision.learning.workers import EnvWorkers
    from intent_decision.models.agent import IntentAgent
    from intent_decision.models.networks import IntentModel
    from intent_decision.scenarios import get_scenario

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from model_sizes import SMALL

    with pytest.raises(ValueError, match="plan_features"):
        JointPPOConfig(method="ppo_ablation", model={"plan_features": True})
    cfg = JointPPOConfig(
        scenario="intersection_v0", progress_bar=False, model={**SMALL, "plan_features": True}
    )
    sc = get_scenario("intersection_v0")
    model = IntentModel(cfg.model_config(sc.n_svs, 1.0 / sc.policy_frequency)).eval()
    envs = EnvWorkers(lambda: make_env("intersection_v0"), 2)
    col = RolloutCollector(envs, model, sc.state_matrix, run_seed=5)
    buf, _ = col.collect(40)
    col.close()
    ego = buf.intentions[:, :, 0]
    assert buf.intentions.shape[2] == 1 + sc.n_svs
    assert ((ego[..., :5] >= 0) & (ego[..., :5] <= 1)).all() and not ego[..., 5:].any()
    assert (ego[..., :5] < 1).any()  # some candidate is predicted to collide somewhere
    with torch.no_grad():
        logits = model.actor(
            torch.from_numpy(buf.states.reshape(-1, 1 + sc.n_svs, 7)),
            torch.from_numpy(buf.intentions.reshape(-1, 1 + sc.n_svs, SMALL["intention_dim"])),
        )
    logp = torch.log_softmax(logits, -1).gather(1, torch.from_numpy(buf.actions.reshape(-1, 1)))
    np.testing.assert_allclose(logp[:, 0].numpy(), buf.logprobs.reshape(-1), atol=1e-5)

    run = tmp_path / "run"
    cfg.total_timesteps, cfg.n_steps, cfg.n_envs, cfg.n_epochs = 128, 64, 2, 1
    final = JointPPO(cfg, run).train()
    agent = IntentAgent.load(final)
    assert agent.plan_features
    with pytest.raises(ValueError, match="plan features"):
        agent.act(np.asarray(make_env("intersection_v0").reset(seed=900000)[0]))
    pol = load_policy(str(final), "intersection_v0")
    rep = evaluate("intersection_v0", pol, episodes=1, seed=900000, progress=False)
    assert rep["episodes"][0]["steps"] > 0 and pol.check is not None
    assert pol.last_trajectories is not None  # decoded for the checks


def test_the_ablation_with_plan_features_trains_and_evaluates(tmp_path):
    """ppo_ablation_plan: no predictor; the ego rows hold the constant-velocity checks, the
    SV rows zeros, the stored log-probabilities are the policy's, torch and numpy agree,
    and the checkpoint evaluates (in process) with the checks and no decoded futures."""
    import sys

    import torch

    from intent_decision import methods
    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import JointPPO
    from intent_decision.learning.rollout import RolloutCollector
    from intent_decision.learning.workers import EnvWorkers
    from intent_decision.models.agent import IntentAgent
    from intent_decision.models.networks import IntentModel
    from intent_decision.models.numpy_engine import NumpyEngine
    from intent_decision.scenarios import get_scenario

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from model_sizes import SMALL

    method = methods.get_method("ppo_ablation_plan")
    with pytest.raises(ValueError, match="plan_predictions must be cv"):
        JointPPOConfig(method="ppo_ablation", model={"plan_features": True})
    model_cfg = {**SMALL, **method.config["model"]}
    cfg = JointPPOConfig(
        scenario="intersection_v0", method=method.learner, progress_bar=False, model=model_cfg
    )
    sc = get_scenario("intersection_v0")
    model = IntentModel(cfg.model_config(sc.n_svs, 1.0 / sc.policy_frequency)).eval()
    assert not model.config.use_intentions and model.config.policy_takes_p
    envs = EnvWorkers(lambda: make_env("intersection_v0"), 2)
    col = RolloutCollector(envs, model, sc.state_matrix, run_seed=5)
    buf, _ = col.collect(40)
    col.close()
    ego, svs = buf.intentions[:, :, 0], buf.intentions[:, :, 1:]
    assert ((ego[..., :5] >= 0) & (ego[..., :5] <= 1)).all() and not ego[..., 5:].any()
    assert (ego[..., :5] < 1).any() and not svs.any()
    states = torch.from_numpy(buf.states.reshape(-1, 1 + sc.n_svs, 7))
    p = buf.intentions.reshape(-1, 1 + sc.n_svs, SMALL["intention_dim"])
    with torch.no_grad():
        logits = model.actor(states, torch.from_numpy(p))
    logp = torch.log_softmax(logits, -1).gather(1, torch.from_numpy(buf.actions.reshape(-1, 1)))
    np.testing.assert_allclose(logp[:, 0].numpy(), buf.logprobs.reshape(-1), atol=1e-5)
    np.testing.assert_allclose(
        NumpyEngine.from_model(model).actor(states.numpy(), p), logits.numpy(), rtol=1e-4, atol=1e-5
    )

    run = tmp_path / "run"
    cfg.total_timesteps, cfg.n_steps, cfg.n_envs, cfg.n_epochs = 128, 64, 2, 1
    final = JointPPO(cfg, run).train()
    agent = IntentAgent.load(final)
    assert agent.plan_features and not agent.use_intentions
    pol = load_policy(str(final), "intersection_v0")
    assert pol.name == "ppo_ablation_plan"
    rep = evaluate("intersection_v0", pol, episodes=1, seed=900000, progress=False)
    assert rep["episodes"][0]["steps"] > 0 and pol.check is not None
    assert pol.check.config.predictions == "cv" and pol.last_trajectories is None


def test_keep_clear_moves_off_where_the_ego_would_stand_in_the_junction():
    """``keep_clear``: standing still inside intersection_v0's box (11 m around the
    centre) counts as a collision, so an ego standing there is sent FASTER; standing at
    the stop line, outside the box, stays allowed. No box on the straight road."""
    from intent_decision.planning.shield import junction_box

    def standing_ego(y: float) -> np.ndarray:
        table = empty_table(8)
        table[0, :8] = (1.0, 0, 2.0, y, 0.0, 0.0, -1.0, 0.0)  # heading -90 deg, 0 m/s
        return table

    # no move-off rules: the box alone decides
    rules = {"predictions": "cv", "progress": False, "max_wait_s": float("inf")}
    keep, plain = ShieldConfig(keep_clear=True, **rules), ShieldConfig(keep_clear=False, **rules)
    for config, y, expected in (
        (keep, 5.0, FASTER),  # inside the box
        (plain, 5.0, IDLE),
        (keep, 15.0, IDLE),  # at the stop line
    ):
        shield = PredictionShield("intersection_v0", config)
        assert shield.choose(standing_ego(y), None, IDLE) == expected, (config, y)
    assert PredictionShield("intersection_v0", keep).box == 11.0
    assert PredictionShield("straight_road", keep).box is None
    assert junction_box(PredictionShield("roundabout").route.network) is None
    _path, cfg = parse_shield_spec("shield:ckpt.pt,keep_clear=true")
    assert cfg.keep_clear


def test_cv_lanes_follows_the_turn_the_decoded_future_points_to():
    """``cv_lanes``: an SV at the start of intersection_v0's junction, where its
    straight-on, left and right lanes still overlap, is predicted along the branch its
    decoded future points to (left here), at its speed; the straight line leaves every
    lane. Without a decoded future (``predictions: cv``) the branch nearest the straight
    line is taken."""
    from intent_decision.planning.route import LaneMap

    lanes = LaneMap("intersection_v0")
    net = lanes.network
    entry = net.get_lane(("ir1", "il2", 0))  # corner 1's left turn
    s0, speed = 2.0, 8.0  # [m], [m/s]
    pos, heading = entry.position(s0, 0.0), entry.heading_at(s0)
    fits = lanes.lanes_of(7, pos, heading)
    assert {f[0][:2] for f in fits} >= {("ir1", "il2"), ("ir1", "il0"), ("ir1", "il3")}
    table = empty_table(8)
    table[0, :8] = (1.0, 0, 2.0, 60.0, 0.0, 0.0, -1.0, 0.0)  # the ego far south, standing
    table[1, :8] = (
        1.0,
        7,
        *pos,
        speed * np.cos(heading),
        speed * np.sin(heading),
        np.sin(heading),
        np.cos(heading),
    )
    t = 0.2 * np.arange(1, 17)  # [s]
    left = np.array([net.get_lane(("ir1", "il2", 0)).position(s0 + speed * x, 0.0) for x in t])
    decoded = np.zeros((8, 16, 2))
    decoded[0] = left + 1.5  # the decoder roughly says: left
    config = {"predictions": "decoded", "cv_lanes": "nearest"}
    shield = PredictionShield("intersection_v0", ShieldConfig(**config), dt=0.2)
    cv = table[1, X : Y + 1] + t[:, None] * table[1, VX : VY + 1]
    cvs = np.broadcast_to(cv, (8, 16, 2)).copy()
    owner, along = shield._along_lanes(table[1:], cvs, decoded, t)
    assert owner.tolist() == list(range(8))
    on_turn = t * speed <= entry.length - s0
    assert np.abs(along[0] - left)[on_turn].max() < 0.05  # on the left turn, at its speed
    assert min(net.get_lane(("ir1", "il2", 0)).local_coordinates(p)[1] ** 2 for p in cv[-3:]) > 4
    plain = PredictionShield("intersection_v0", ShieldConfig(predictions="cv", cv_lanes="nearest"))
    _, straight = plain._along_lanes(table[1:], cvs, None, t)
    s_lane = net.get_lane(("ir1", "il3", 0))  # straight on
    assert max(abs(s_lane.local_coordinates(p)[1]) for p in straight[0]) < 0.5
    every = PredictionShield("intersection_v0", ShieldConfig(predictions="cv", cv_lanes="all"))
    owner, branches = every._along_lanes(table[1:], cvs, None, t)
    assert (owner == 0).sum() >= 3  # straight on, left, right
    assert np.abs(branches[owner == 0] - left)[:, on_turn].max(axis=(1, 2)).min() < 0.05
    assert parse_shield_spec("shield:ckpt.pt,cv_lanes=all")[1].cv_lanes == "all"
    assert parse_shield_spec("shield:ckpt.pt,cv_lanes=auto")[1].cv_lanes is None
    with pytest.raises(ValueError, match="cv_lanes"):
        ShieldConfig(cv_lanes="curved")


def test_cv_lanes_per_scenario_and_the_plan_check_keeps_the_straight_line():
    from intent_decision.models.networks import ModelConfig
    from intent_decision.planning.shield import (
        CV_LANES_BY_SCENARIO,
        pinned_check_config,
        plan_checker,
    )
    from intent_decision.scenarios import scenario_names

    assert set(CV_LANES_BY_SCENARIO) == set(scenario_names())
    assert PredictionShield("roundabout").cv_lanes == "all"
    assert PredictionShield("roundabout").lanes is not None
    assert PredictionShield("intersection_v0").lanes is None
    assert PredictionShield("roundabout", ShieldConfig(cv_lanes="straight")).lanes is None
    assert plan_checker("roundabout", ModelConfig()).cv_lanes == "straight"
    # the plan features' check is pinned, not the shield's defaults (keep_clear is on
    # there, off in the check the shipped ours_plan checkpoints were trained with)
    assert ShieldConfig().keep_clear and not pinned_check_config().keep_clear
    kept = plan_checker("intersection_v0", ModelConfig(plan_keep_clear=True))
    assert kept.config == pinned_check_config(True) and kept.box is not None
    assert plan_checker("intersection_v0", ModelConfig()).box is None
    assert plan_checker("intersection_v0", ModelConfig()).config.predictions == "both"
    cv = plan_checker("intersection_v0", ModelConfig(plan_predictions="cv"))
    assert cv.config == pinned_check_config(False, "cv")
    with pytest.raises(ValueError, match="plan_predictions must be one of"):
        ModelConfig(plan_predictions="oracle")
    # a decoded future that stops in the ego's lane 30 m ahead: only "both" clears it
    table = _road_table([(130.0, 8.0, 25.0)])  # an SV alongside, one lane to the left
    futures = np.zeros((8, 16, 2))
    futures[0] = (130.0, 4.0)
    road = ModelConfig(n_svs=8)
    both = plan_checker("straight_road", road).clearances(table, futures)
    alone = plan_checker("straight_road", replace(road, plan_predictions="cv"))
    assert both[IDLE] < 1.0 and alone.clearances(table, futures)[IDLE] == 1.0


@pytest.mark.parametrize("scenario", ["roundabout", "intersection_v1"])
def test_lane_frame_matches_highway_env(scenario):
    """The float-arithmetic lane frames give highway-env's own lane coordinates, heading
    and width (straight, sine and circular lanes)."""
    from intent_decision.planning.route import LaneMap, lane_frame

    net = LaneMap(scenario).network
    rng = np.random.default_rng(0)
    kinds = set()
    for lanes in (ls for to in net.graph.values() for ls in to.values()):
        for lane in lanes:
            kinds.add(type(lane).__name__)
            frame = lane_frame(lane)
            for s0, lat0 in zip(rng.uniform(-5, lane.length + 5, 5), rng.uniform(-3, 3, 5)):
                x, y = lane.position(s0, lat0)
                s, lat, heading, width = frame(float(x), float(y))
                ref_s, ref_lat = lane.local_coordinates(np.array([x, y]))
                assert (s, lat) == pytest.approx((ref_s, ref_lat), abs=1e-9)
                assert heading == pytest.approx(lane.heading_at(ref_s), abs=1e-9)
                assert width == lane.width_at(ref_s)
    assert "CircularLane" in kinds and "StraightLane" in kinds
    if scenario == "roundabout":
        assert "SineLane" in kinds


def test_lane_branches_never_turn_back():
    """An exit lane of intersection_v0 ends the map: its branch does not go on into the
    incoming lane that starts where it ends (back towards the junction)."""
    from intent_decision.planning.route import LaneMap

    lanes = LaneMap("intersection_v0")
    exit_lane = lanes.network.get_lane(("il1", "o1", 0))
    (branch,) = lanes.branches(("il1", "o1", 0))
    assert branch.s[-1] == pytest.approx(exit_lane.length)
    approach = lanes.branches(("o0", "ir0", 0))
    assert len(approach) == 3  # right, straight on, left
    for path in approach:
        assert np.all(np.cos(np.diff(path.heading)) > 0)


def test_pipeline_follows_each_applied_maneuver_once():
    """The decision pipeline's plan check tracks the maneuver applied after a state once: a
    state checked but never answered (superseded while it waited for its intentions)
    makes the next check follow nothing more, and an answer to an episode already left
    behind is not followed in the next one."""
    from intent_decision.models.agent import IntentAgent
    from intent_decision.planning.pipeline import DecisionPipeline

    agent = IntentAgent.load("checkpoints/straight_road/ours_plan_seed1.pt", "straight_road")
    pipeline = DecisionPipeline(agent)
    assert pipeline.check is not None

    class Check:  # records what the pipeline asks of the candidates' check
        def __init__(self) -> None:
            self.calls: list = []

        def reset(self) -> None:
            self.calls.append("reset")

        def follow(self, action: int) -> None:
            self.calls.append(action)

        def clearances(self, table, futures):
            return np.zeros(5, np.float32)

    pipeline.check = Check()
    table = empty_table(agent.n_svs)
    table[0, 0] = 1.0
    first = pipeline.observe(table, 0, 0)
    pipeline.applied(2, first.episode)
    pipeline.observe(table, 0, 1)  # follows 2
    pipeline.observe(table, 0, 2)  # the previous state got no answer: nothing to follow
    pipeline.applied(3)
    pipeline.observe(table, 0, 3)  # follows 3
    pipeline.observe(table, 1, 0)  # a new episode starts afresh
    pipeline.applied(4, first.episode)  # episode 0's last answer, come after 1's first state
    pipeline.observe(table, 1, 1)  # follows nothing of episode 0
    pipeline.applied(1)
    pipeline.observe(table, 1, 2)
    pipeline.observe(table, 1, 2)  # a step that does not increase: a restarted episode
    assert pipeline.check.calls == ["reset", 2, 3, "reset", 1, "reset"]


def test_shield_speed_index_is_the_nearest_target_speed_as_numpy_rounds():
    """The scalar target-speed index equals numpy's half-to-even rounding of the speed's
    position among the target speeds, clipped, on every scenario."""
    from intent_decision.scenarios import scenario_names

    rng = np.random.default_rng(0)
    for scenario in scenario_names():
        shield = PredictionShield(scenario, ShieldConfig())
        ts = shield.target_speeds
        grid = np.linspace(ts[0], ts[-1], 4 * (ts.size - 1) + 1)  # the halfway points too
        speeds = np.concatenate([rng.uniform(ts[0] - 5, ts[-1] + 5, 2000), grid, [-1e9, 1e9]])
        want = np.clip(
            np.round((speeds - ts[0]) / (ts[-1] - ts[0]) * (ts.size - 1)), 0, ts.size - 1
        )
        got = [shield._speed_index(float(v)) for v in speeds]
        assert got == want.astype(int).tolist(), scenario
        assert all(isinstance(i, int) for i in got)

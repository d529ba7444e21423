"""Scenario registry and environments, on real highway-env (no mocks)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from highway_env.vehicle.behavior import IDMVehicle

from intent_decision.features.vehicle_table import ID, PRESENCE, X, Y, validate_table
from intent_decision.scenarios import (
    SCENARIOS,
    ScenarioConfig,
    checkpoint_scenarios,
    get_scenario,
    gym_id,
    make_env,
    scenario_names,
)
from intent_decision.scenarios import vehicles as sv_classes

IDLE, LANE_LEFT, LANE_RIGHT, FASTER = 1, 0, 2, 3
IDM_DEFAULTS = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)


TRAINED = ["straight_road", "intersection_v0", "intersection_v1", "roundabout"]
ALL = scenario_names(include_evaluation_only=True)


def test_registry():
    assert scenario_names() == TRAINED
    assert [*TRAINED, "on_ramp"] == ALL == list(SCENARIOS)
    assert all(isinstance(c, ScenarioConfig) and c.n_svs == 8 for c in SCENARIOS.values())
    assert [n for n in ALL if SCENARIOS[n].evaluation_only] == ["on_ramp"]
    assert checkpoint_scenarios("on_ramp") == ("on_ramp", "straight_road")
    assert checkpoint_scenarios("roundabout") == ("roundabout",)
    assert checkpoint_scenarios("highway") == ("highway",)
    assert get_scenario("roundabout").policy_frequency == 5
    with pytest.raises(ValueError, match="straight_road, intersection_v0"):
        get_scenario("highway")


@pytest.mark.parametrize("name", ALL)
def test_reset_and_step(name):
    env = make_env(name)
    assert env.action_space == gymnasium.spaces.Discrete(5)
    assert env.observation_space.shape == (9, 8)
    obs, info = env.reset(seed=3)
    assert obs.shape == (9, 8) and obs.dtype == np.float32
    validate_table(obs)
    assert obs[0, ID] == 0 and info["outcome"] is None and info["time"] == 0.0
    assert obs[:, PRESENCE].sum() >= 5  # ego + SVs
    for action in range(5):
        obs, reward, terminated, truncated, info = env.step(action)
        validate_table(obs)
        assert set(info["reward_terms"]) >= {"r_rel", "r_col", "r_lc", "r_speed"}
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
        assert {"outcome", "time", "crashed", "on_road"} <= set(info)
        if terminated or truncated:
            break
    assert info["time"] == pytest.approx(0.2 * (action + 1))
    # ordered by distance to the ego
    present = obs[1:, PRESENCE] > 0
    d = np.hypot(obs[1:, X] - obs[0, X], obs[1:, Y] - obs[0, Y])[present]
    assert np.all(np.diff(d) >= 0)


def test_gym_id_and_same_seed_same_episode():
    env_a = gymnasium.make(gym_id("intersection_v0"))
    env_b = make_env("intersection_v0")
    for env in (env_a, env_b):
        env.reset(seed=11)
    obs_a, _ = env_a.reset(seed=5)
    obs_b, _ = env_b.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(8):
        np.testing.assert_array_equal(obs_a, obs_b)
        a = int(rng.integers(5))
        obs_a, *_ = env_a.step(a)
        obs_b, *_ = env_b.step(a)
    np.testing.assert_array_equal(obs_a, obs_b)


def test_intersection_v1_lane_change_on_approach():
    env = make_env("intersection_v1")
    changed = 0
    for seed in range(4):
        env.reset(seed=seed)
        ego = env.unwrapped.vehicle
        start = ego.lane_index
        assert start[:2] == ("o0", "ir0")
        action = LANE_RIGHT if start[2] == 0 else LANE_LEFT
        for _ in range(4):
            *_, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        lane = ego.lane_index
        if lane[:2] == ("o0", "ir0") and not info["crashed"]:
            assert lane[2] != start[2], (seed, start, lane)
            changed += 1
    assert changed >= 2


def test_ids_stable_while_vehicles_move():
    env = make_env("roundabout")
    obs, _ = env.reset(seed=2)
    prev = {int(r[ID]): r[[X, Y]].copy() for r in obs if r[PRESENCE] > 0}
    moved = 0
    for _ in range(6):
        obs, *_ = env.step(IDLE)
        cur = {int(r[ID]): r[[X, Y]].copy() for r in obs if r[PRESENCE] > 0}
        for vid, xy in cur.items():
            if vid in prev:
                step = np.linalg.norm(xy - prev[vid])
                assert step < 20.0 * 0.2 + 0.5  # at most ~20 m/s for 0.2 s
                moved += step > 0.5
        prev = cur
    assert moved > 10
    # the same vehicle object keeps its id
    ids = {id(v): v.intent_id for v in env.unwrapped.road.vehicles}
    env.step(IDLE)
    assert all(ids[id(v)] == v.intent_id for v in env.unwrapped.road.vehicles if id(v) in ids)


def test_no_idm_class_attribute_leak():
    for name in ("intersection_v0", "intersection_v1", "straight_road", "roundabout", "on_ramp"):
        make_env(name).reset(seed=0)
    assert IDM_DEFAULTS[:2] == (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX)
    assert IDM_DEFAULTS[0] == sv_classes.StraightRoadIDM.DISTANCE_WANTED
    assert IDM_DEFAULTS[2] == sv_classes.RoundaboutIDM.COMFORT_ACC_MIN
    assert sv_classes.IntersectionV0IDM.DISTANCE_WANTED == 7.0
    env = make_env("straight_road")
    env.reset(seed=0)
    others = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    assert all(type(v) is sv_classes.StraightRoadIDM for v in others)
    assert all(IDM_DEFAULTS[0] == v.DISTANCE_WANTED for v in others)
    env = make_env("on_ramp")
    env.reset(seed=0)
    others = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    assert all(type(v) is sv_classes.OnRampIDM for v in others)
    assert all(IDM_DEFAULTS[1] == v.COMFORT_ACC_MAX for v in others)


def _run(env, action=IDLE, limit=400):
    for _ in range(limit):
        _obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return reward, terminated, truncated, info
    raise AssertionError("episode did not end")


def test_success_detection_straight_road():
    env = make_env("straight_road", success_distance=15.0)
    for seed in range(5):
        env.reset(seed=seed)
        _reward, terminated, truncated, info = _run(env)
        if info["outcome"] == "success":
            break
    assert info["outcome"] == "success" and terminated and not truncated
    assert env.unwrapped.travelled() >= 15.0
    assert info["reward_terms"]["r_rel"] == SCENARIOS["straight_road"].w_rel


def test_timeout_truncates():
    env = make_env("roundabout", duration=1.0)
    env.reset(seed=1)
    _reward, terminated, truncated, info = _run(env, action=4)
    assert info["outcome"] == "timeout" and truncated and not terminated
    assert info["time"] == pytest.approx(1.0)
    assert info["reward_terms"]["r_to"] == SCENARIOS["roundabout"].w_timeout


def test_forced_collision():
    env = make_env("straight_road")
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    sv = next(v for v in env.unwrapped.road.vehicles if v is not ego)
    sv.position = ego.position + np.array([4.0, 0.0])
    sv.heading, sv.speed = ego.heading, 0.0
    _reward, terminated, _truncated, info = _run(env, limit=5)
    assert info["outcome"] == "collision" and terminated and info["crashed"]
    assert info["reward_terms"]["r_col"] < 0


def test_forced_offroad():
    env = make_env("intersection_v0")
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    ego.position = ego.position + np.array([30.0, 0.0])  # sideways off the approach
    _reward, terminated, _truncated, info = _run(env, limit=3)
    assert info["outcome"] == "offroad" and terminated and not info["on_road"]


@pytest.mark.parametrize("name", ["intersection_v0", "intersection_v1", "roundabout", "on_ramp"])
def test_indexed_lanes_answer_as_highway_env(name):
    """The vectorised closest-lane search gives highway-env's lane for points on, beside,
    before and past every lane, with and without a heading."""
    from highway_env.road.road import RoadNetwork

    from intent_decision.scenarios.roads import IndexedRoadNetwork, _LaneTable

    env = make_env(name)
    env.reset(seed=3)
    network = env.unwrapped.road.network
    assert isinstance(network, IndexedRoadNetwork)
    rng = np.random.default_rng(0)
    lanes = _LaneTable(network).lanes
    for lane in lanes:
        for s in [0.0, float(lane.length), *rng.uniform(-5.0, lane.length + 5.0, 8)]:
            position = lane.position(s, float(rng.normal()) * 2.0)
            for heading in (None, float(lane.heading_at(s)), float(rng.uniform(-4.0, 4.0))):
                assert network.get_closest_lane_index(position, heading) == (
                    RoadNetwork.get_closest_lane_index(network, position, heading)
                )


@pytest.mark.parametrize("name", ALL)
def test_fast_road_leaves_episodes_unchanged(name):
    """Random-maneuver episodes are bit for bit the same with highway-env's own closest
    lane scan and right-of-way pass."""
    from intent_decision.scenarios.roads import CachedRegulatedRoad, plain_road

    def rollout(plain: bool) -> np.ndarray:
        env = make_env(name)
        obs, _ = env.reset(seed=11)
        road = env.unwrapped.road
        assert isinstance(road, CachedRegulatedRoad) == name.startswith("intersection")
        if plain:  # vehicles placed at reset saw the fast road; from here on the plain one
            plain_road(road)
            assert type(road).__name__ in ("Road", "RegulatedRoad")
        rng = np.random.default_rng(11)
        seen = [obs.ravel()]
        for _ in range(100):
            obs, reward, terminated, truncated, _ = env.step(int(rng.integers(5)))
            seen += [obs.ravel(), np.array([reward])]
            if terminated or truncated:
                break
        return np.concatenate(seen)

    assert np.array_equal(rollout(False), rollout(True))


def test_traffic_perturbations_scale_the_svs_idm_and_the_right_of_way_period():
    """``idm_scale`` gives the SVs a subclass with scaled IDM parameters (the scenario's
    own class untouched), ``regulation_period_scale`` this road's rule period; both change
    the traffic, and 1 leaves the scenario as it is."""
    from highway_env.road.regulation import RegulatedRoad

    from intent_decision.scenarios import make_env, vehicles
    from intent_decision.scenarios.config import get_scenario

    base = vehicles.IntersectionV0IDM
    slow = vehicles.scaled(base, 0.8)
    assert slow is vehicles.scaled(base, 0.8) and issubclass(slow, base)
    for p in vehicles.IDM_PARAMETERS:
        assert getattr(slow, p) == pytest.approx(0.8 * getattr(base, p))
    assert base.COMFORT_ACC_MAX == 6.0 and vehicles.scaled(base, 1.0) is base
    with pytest.raises(ValueError):
        vehicles.scaled(base, 0.0)
    default = get_scenario("intersection_v0")
    assert default.with_overrides(idm_scale=1.0).env_config() == default.env_config()

    def drive(**overrides):
        env = make_env("intersection_v0", **overrides)
        table, _ = env.reset(seed=900000)
        road = env.unwrapped.road
        tables = [table]
        for _ in range(60):
            tables.append(env.step(1)[0])
        env.close()
        return road, np.stack(tables)

    road, plain = drive()
    assert road.REGULATION_FREQUENCY == RegulatedRoad.REGULATION_FREQUENCY
    road, later = drive(regulation_period_scale=1.2)
    expected = RegulatedRoad.REGULATION_FREQUENCY / 1.2
    assert abs(road.REGULATION_FREQUENCY - expected) < 1e-12
    assert type(road).REGULATION_FREQUENCY == RegulatedRoad.REGULATION_FREQUENCY
    road, scaled_idm = drive(idm_scale=1.2)
    svs = [v for v in road.vehicles if isinstance(v, IDMVehicle)]
    assert svs and all(type(v).__name__ == "IntersectionV0IDM_x1200" for v in svs)
    assert not np.array_equal(plain, scaled_idm)
    assert not np.array_equal(plain, later)


# ------------------------------------------------------------------------ on_ramp
def test_on_ramp_builds_steps_and_its_map_loads():
    """The evaluation-only road: three main lanes and an on-ramp, 8 SVs (2 or 3 on the
    ramp), the state matrix of the straight road's shape and scales, the ego kept off the
    acceleration lane, and its shipped map loads with highway-env's lane indices."""
    from intent_decision.features.state_matrix import state_matrix
    from intent_decision.maps import shipped_map, shipped_road

    sc = get_scenario("on_ramp")
    straight = get_scenario("straight_road")
    assert sc.evaluation_only and not straight.evaluation_only
    for field in ("duration", "t_min", "t_max", "success_distance", "target_speeds"):
        assert getattr(sc, field) == getattr(straight, field), field
    assert sc.state_matrix == straight.state_matrix
    env = make_env("on_ramp")
    ramp_counts = set()
    for seed in range(4):
        table, _ = env.reset(seed=seed)
        road = env.unwrapped.road
        ego = env.unwrapped.vehicle
        svs = [v for v in road.vehicles if v is not ego]
        assert len(svs) == 8 and all(isinstance(v, sv_classes.OnRampIDM) for v in svs)
        ramp_counts.add(sum(v.lane_index[:2] == ("j", "k") for v in svs))
        assert ego.lane_index[:2] == ("a", "b") and ego.lane_index[2] in (0, 1, 2)
        assert state_matrix(table, sc.state_matrix).shape == (9, 7)
        assert table[:, PRESENCE].sum() == 9
    assert ramp_counts <= {2, 3} and ramp_counts
    network = road.network
    assert len(network.graph["b"]["c"]) == 4 and network.get_lane(("b", "c", 3)).forbidden
    # the ego cannot enter the acceleration lane: LANE_RIGHT from the rightmost lane
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    ego.position = network.get_lane(("b", "c", 2)).position(10.0, 0.0)
    ego.lane_index = ego.target_lane_index = ("b", "c", 2)
    env.step(LANE_RIGHT)
    assert ego.target_lane_index[2] == 2
    road_map = shipped_road("on_ramp")
    assert shipped_map("on_ramp").is_file()
    assert road_map.get_lane(("k", "b", 0)).length == pytest.approx(
        network.get_lane(("k", "b", 0)).length
    )
    assert [tuple(i) for i in _indices(road_map)] == _indices(network)


def _indices(network) -> list[tuple]:
    return [
        (a, b, k) for a, to in network.graph.items() for b, ls in to.items() for k in range(len(ls))
    ]


def test_on_ramp_runs_the_straight_roads_checkpoints_only():
    """Zero-shot: a straight-road checkpoint loads on on_ramp (and plans on its road: the
    agent's scenario is on_ramp); another scenario's is refused, and so is the straight
    road's on the other trained scenarios."""
    from intent_decision.evaluation.policy_specs import load_policy
    from intent_decision.models import CheckpointMismatchError

    policy = load_policy("checkpoints/straight_road/ours_seed1.pt", "on_ramp")
    assert policy.agent.scenario == "on_ramp"
    with pytest.raises(CheckpointMismatchError, match="trained on scenario 'roundabout'"):
        load_policy("checkpoints/roundabout/ours_seed1.pt", "on_ramp")
    with pytest.raises(CheckpointMismatchError, match="not 'roundabout'"):
        load_policy("checkpoints/straight_road/ours_seed1.pt", "roundabout")

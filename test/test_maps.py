"""The road as data: Lanelet2 maps of the scenarios' roads, a drop-in for highway-env's.

The shipped maps (intent_decision/maps/data) must give the planners the road highway-env
builds: the same lanes, ids and connectivity, the same geometry to a millimetre, the same
priorities and speed limits, and the same shield decisions on recorded episodes.
"""

from __future__ import annotations

import math
from pathlib import Path

import highway_env.road.lane as hw_lane
import numpy as np
import pytest

import intent_decision.planning.route as route
from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.features.vehicle_table import COS, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.maneuvers import FASTER, IDLE
from intent_decision.maps import (
    SCENARIOS,
    MapRoad,
    PolylineLane,
    load_road,
    shipped_map,
    shipped_road,
)
from intent_decision.maps.export import export_map, main
from intent_decision.maps.lanelet_map import projector, read_lanelet_map
from intent_decision.planning.shield import PredictionShield, ShieldConfig
from intent_decision.policies import start_episode
from intent_decision.scenarios import checkpoint_scenarios, make_env, scenario_names

POSITION_TOL = 2e-3  # [m] on a lane (the chords leave the arcs by 1 mm at most)
PATH_TOL = 5e-3  # [m] along a path (its 20 m straight back: a heading 1e-4 rad off)
BEYOND_TOL = {"StraightLane": 2e-3, "CircularLane": 2e-3, "SineLane": 0.1}  # [m] 5 m out
HEADING_TOL = 1e-3  # [rad]


def _wrap(x: float) -> float:
    return (x + math.pi) % (2 * math.pi) - math.pi


def _indices(network) -> list[tuple]:
    return [
        (a, b, k) for a, to in network.graph.items() for b, ls in to.items() for k in range(len(ls))
    ]


# ------------------------------------------------------------------------- the roads
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_shipped_map_is_highway_envs_road(scenario):
    """Same nodes, roads and lanes in the same order; lengths, positions (on the centre
    line and 1.5 m aside), headings, widths, priorities and speed limits along each lane;
    local coordinates of points around it; the closest lane."""
    hw, road = route.road_network(scenario), load_road(shipped_map(scenario))
    assert isinstance(road, MapRoad)
    assert list(road.graph) == list(hw.graph)
    for a in hw.graph:
        assert list(road.graph[a]) == list(hw.graph[a])
    assert _indices(road) == _indices(hw)
    rng = np.random.default_rng(0)
    worst = {"length": 0.0, "position": 0.0, "local": 0.0, "heading": 0.0, "beyond": 0.0}
    for index in _indices(hw):
        lane, mine = hw.get_lane(index), road.get_lane(index)
        kind = type(lane).__name__
        assert mine.priority == lane.priority, index
        assert mine.speed_limit == pytest.approx(lane.speed_limit, abs=1e-12), index
        worst["length"] = max(worst["length"], abs(mine.length - lane.length))
        for s in np.linspace(0.0, lane.length, 41):
            for lat in (0.0, -1.5, 1.5):
                err = np.linalg.norm(mine.position(s, lat) - lane.position(s, lat))
                worst["position"] = max(worst["position"], err)
            worst["heading"] = max(
                worst["heading"], abs(_wrap(mine.heading_at(s) - lane.heading_at(s)))
            )
            assert mine.width_at(s) == pytest.approx(lane.width_at(s), abs=1e-9)
        for s, lat in zip(rng.uniform(0, lane.length, 40), rng.uniform(-3, 3, 40), strict=True):
            got = mine.local_coordinates(lane.position(s, lat))
            worst["local"] = max(worst["local"], abs(got[0] - s), abs(got[1] - lat))
        for s in (-5.0, -2.0, lane.length + 2.0, lane.length + 5.0):  # the extensions
            for lat in (0.0, 2.0):
                point = lane.position(s, lat)
                err = np.linalg.norm(mine.position(s, lat) - point)
                got = mine.local_coordinates(point)
                err = max(err, abs(got[0] - s), abs(got[1] - lat))
                assert err < BEYOND_TOL[kind], (index, s, lat, err)
                if kind != "SineLane":
                    worst["beyond"] = max(worst["beyond"], err)
        # the closest lane of points on the lane (not at its ends, where lanes overlap)
        for s in (0.3 * lane.length, 0.6 * lane.length):
            point, heading = lane.position(s, 0.5), lane.heading_at(s)
            assert road.get_closest_lane_index(point, heading) == tuple(
                hw.get_closest_lane_index(point, heading)
            )
    print(scenario, {k: f"{v:.2e}" for k, v in worst.items()})
    assert worst["length"] < 0.05
    assert worst["position"] < POSITION_TOL
    assert worst["local"] < POSITION_TOL
    assert worst["beyond"] < 2e-3
    assert worst["heading"] < HEADING_TOL


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_routes_paths_and_the_junction_box_are_the_same(scenario, monkeypatch):
    """EgoRoute's next lanes and paths, LaneMap's branches and the shield's junction box on
    the map road are highway-env's (paths through highway-env's sine lanes: see
    :func:`test_the_planners_on_highway_env_cut_the_sine_lanes`)."""
    from intent_decision.planning.shield import junction_box

    hw, road = route.road_network(scenario), shipped_road(scenario)
    monkeypatch.setattr(hw_lane, "StraightLane", _ExactStraightLane)
    assert junction_box(road) == pytest.approx(junction_box(hw), abs=1e-6)
    ego = [route.EgoRoute(scenario)]
    lanes = [route.LaneMap(scenario)]
    monkeypatch.setattr(route, "road_network", lambda s: road)
    ego.append(route.EgoRoute(scenario))
    lanes.append(route.LaneMap(scenario))
    for index in _indices(hw):
        assert ego[1]._next_lanes(index) == ego[0]._next_lanes(index)
        paths = [e.path(index) for e in ego]
        s = np.linspace(-20.0, paths[0].s[-1], 400)
        assert np.abs(paths[1].at(s)[0] - paths[0].at(s)[0]).max() < PATH_TOL
        branches = [m.branches(index) for m in lanes]
        assert len(branches[1]) == len(branches[0])
        for a, b in zip(*branches, strict=True):
            s = np.linspace(-20.0, a.s[-1], 200)
            assert np.abs(b.at(s)[0] - a.at(s)[0]).max() < PATH_TOL


def test_the_planners_on_highway_env_cut_the_sine_lanes():
    """route.build_path samples a lane that ``isinstance(lane, StraightLane)`` by its two
    ends, and highway-env's SineLane (the roundabout's entries and exits) is a
    StraightLane subclass: on highway-env's road the paths cut the sine lanes with a chord,
    ~0.55 m inside them; on the map road they follow the lanes."""
    hw, road = route.road_network("roundabout"), shipped_road("roundabout")
    index = ("ses", "se", 0)
    lane = hw.get_lane(index)
    mid = lane.position(lane.length / 2, 0.0)
    chord = route.build_path(hw, [index], 1.0, 100.0).at(np.array(lane.length / 2))[0]
    curve = route.build_path(road, [index], 1.0, 100.0).at(np.array(lane.length / 2))[0]
    assert np.linalg.norm(curve - mid) < PATH_TOL  # build_path's 1 m chords
    assert np.linalg.norm(chord - mid) > 0.3  # where build_path is fixed, drop this line


class _ExactStraightMeta(type):
    def __instancecheck__(cls, obj: object) -> bool:
        return type(obj) is _STRAIGHT


_STRAIGHT = hw_lane.StraightLane


class _ExactStraightLane(metaclass=_ExactStraightMeta):
    """Stands in for highway-env's StraightLane in the planners' ``isinstance`` checks
    (route.build_path, route.lane_frame) so that a SineLane counts as curved: highway-env's
    road as build_path means it (see the test above)."""


# ------------------------------------------------------------------------- decisions
SEEDS = (900000, 900001)


def _record(scenario: str, spec: str) -> list[list[tuple[np.ndarray, int]]]:
    """The vehicle tables and maneuvers of episodes ``SEEDS`` driven by ``spec``."""
    env, policy = make_env(scenario), load_policy(spec, scenario)
    episodes = []
    try:
        for seed in SEEDS:
            table, _ = env.reset(seed=seed)
            start_episode(policy, env, seed)
            rows, done = [], False
            while not done:
                action = int(policy.act(table))
                rows.append((np.array(table, dtype=np.float64), action))
                table, _, term, trunc, _ = env.step(action)
                done = term or trunc
            episodes.append(rows)
    finally:
        env.close()
    return episodes


def _shield(scenario: str, road, config: ShieldConfig, monkeypatch) -> PredictionShield:
    """A shield on ``road`` (None: highway-env's), through route.road_network."""
    with monkeypatch.context() as m:
        if road is not None:
            m.setattr(route, "road_network", lambda s: road)
        return PredictionShield(scenario, config)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_shield_decides_the_same_on_the_map_road(scenario, monkeypatch):
    """Two recorded episodes each of ``idle`` and the scenario's ``ours`` checkpoint (on
    the evaluation-only on_ramp: the straight road's, as evaluated there): a
    shield on highway-env's road and one on the shipped map's choose the same maneuvers
    with the same first collision step per candidate, and give the same clearances, at
    every step (constant-velocity futures; along the lanes as well at the intersections,
    where the scenario's default is the straight line). Not in these episodes, but seen
    once in ~11,900 replayed steps (intersection_v1, ``shield:ours_plan_seed1``, seed
    900006): where every candidate collides at the first step (the ego overlapping an SV
    by 2.4 m), the shield ranks them by clearance, and their clearances there differ by
    0.03 mm on highway-env's road: the map's sub-millimetre chords pick FASTER, not SLOWER.
    """
    trained = checkpoint_scenarios(scenario)[-1]  # on_ramp: the straight road's, zero-shot
    episodes = [
        ep
        for spec in ("idle", f"checkpoints/{trained}/ours_seed1.pt")
        for ep in _record(scenario, spec)
    ]
    road, _ = shipped_road(scenario), route.road_network(scenario)  # built unpatched
    monkeypatch.setattr(hw_lane, "StraightLane", _ExactStraightLane)
    configs = [ShieldConfig(predictions="cv")]
    if scenario.startswith("intersection"):
        configs.append(ShieldConfig(predictions="cv", cv_lanes="all"))
    steps = 0
    for config in configs:
        deciders = [_shield(scenario, r, config, monkeypatch) for r in (None, road)]
        checkers = [_shield(scenario, r, config, monkeypatch) for r in (None, road)]
        for rows in episodes:
            for shield in deciders + checkers:
                shield.reset()
            for k, (table, action) in enumerate(rows):
                chosen = [s.choose(table, None, action) for s in deciders]
                first = [s.stats.last["first_collision_step"] for s in deciders]
                clear = [c.clearances(table, None) for c in checkers]
                for c in checkers:
                    c.follow(action)
                where = (config.cv_lanes, k, table[0, X : Y + 1])
                assert chosen[1] == chosen[0], where
                assert first[1] == first[0], where
                np.testing.assert_allclose(clear[1], clear[0], atol=1e-4, err_msg=str(where))
                steps += 1
    assert steps > 50
    assert deciders[0].stats.vetoes == deciders[1].stats.vetoes


# ----------------------------------------------------------------------- the exporter
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_shipped_maps_are_what_the_exporter_writes(scenario, tmp_path):
    out = export_map(tmp_path / f"{scenario}.osm", scenario=scenario)
    fresh, shipped = load_road(out), shipped_road(scenario)
    assert _indices(fresh) == _indices(shipped)
    for index in _indices(shipped):
        a, b = fresh.get_lane(index), shipped.get_lane(index)
        assert a.lanelet_id == b.lanelet_id
        assert a.xy.shape == b.xy.shape, index
        assert np.abs(a.xy - b.xy).max() < 1e-6, index
        assert np.array_equal(a.s, b.s), index
        assert (a.priority, a.speed_limit, a.width) == (b.priority, b.speed_limit, b.width)


def test_the_export_command(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    assert "--scenario" in capsys.readouterr().out
    out = tmp_path / "road.osm"
    assert main(["--scenario", "straight_road", "--out", str(out)]) == 0
    assert _indices(load_road(out)) == _indices(route.road_network("straight_road"))
    with pytest.raises(SystemExit):
        main(["--scenario", "straight_road"])  # no --out


def test_shipped_map_names_the_scenarios():
    assert tuple(scenario_names(include_evaluation_only=True)) == SCENARIOS
    for scenario in SCENARIOS:
        assert shipped_map(scenario).is_file()
    with pytest.raises(ValueError, match="no shipped map"):
        shipped_map("highway")


# --------------------------------------------------------------------- a user's map
def _rewrite(scenario: str, tmp_path: Path, drop: tuple[str, ...]) -> Path:
    """The shipped map of ``scenario`` without the lanelet tags ``drop``."""
    import lanelet2

    lmap = read_lanelet_map(shipped_map(scenario))
    for ll in lmap.laneletLayer:
        for key in drop:
            if key in ll.attributes:
                del ll.attributes[key]
    out = tmp_path / f"{scenario}_plain.osm"
    lanelet2.io.write(str(out), lmap, projector())
    return out


@pytest.mark.parametrize("scenario", ["intersection_v1", "roundabout"])
def test_a_map_without_lane_ids_gets_made_up_ones(scenario, tmp_path):
    """Without from_node/to_node/lane_index: the same roads and lane numbers, a node
    wherever lanes meet with shared bounds; highway-env's joins with a gap (the
    roundabout's entries and exits, the intersection's turn back at the map's ends) are
    not successions there."""
    hw, shipped = route.road_network(scenario), shipped_road(scenario)
    plain = load_road(_rewrite(scenario, tmp_path, ("from_node", "to_node", "lane_index")))
    made_up = {plain.get_lane(i).lanelet_id: i for i in _indices(plain)}
    ids = {i: made_up[shipped.get_lane(i).lanelet_id] for i in _indices(hw)}
    assert len(set(ids.values())) == len(ids)
    for index, mine in ids.items():
        assert mine[2] == index[2]  # the same lane number on its road
        assert plain.get_lane(mine).length == pytest.approx(hw.get_lane(index).length)
    roads = {}
    for index, mine in ids.items():
        assert roads.setdefault(index[:2], mine[:2]) == mine[:2]  # roads stay together
    for a, b, k in _indices(hw):
        lane = hw.get_lane((a, b, k))
        end = lane.position(lane.length, 0.0)
        for c in hw.graph.get(b, {}):
            nxt = route.next_lane_on(hw, (a, b, k), c)
            start = hw.get_lane(nxt).position(0.0, 0.0)
            joined = ids[(a, b, k)][1] == ids[nxt][0]
            assert joined == bool(np.linalg.norm(start - end) < 1e-3), ((a, b, k), nxt)


@pytest.mark.parametrize("scenario", ["intersection_v0", "intersection_v1"])
def test_priorities_from_the_right_of_way_elements(scenario, tmp_path):
    plain = load_road(_rewrite(scenario, tmp_path, ("priority",)))
    hw = route.road_network(scenario)
    assert {i: plain.get_lane(i).priority for i in _indices(hw)} == {
        i: hw.get_lane(i).priority for i in _indices(hw)
    }


def test_mirror_negates_y_and_renumbers_the_lanes(tmp_path):
    plain = _rewrite("straight_road", tmp_path, ("from_node", "to_node", "lane_index"))
    road, mirrored = load_road(plain), load_road(plain, mirror=True)
    [(a, b)] = [(a, b) for a in road.graph for b in road.graph[a]]
    lanes = road.graph[a][b]
    flipped = mirrored.graph[a][b]
    assert [ln.lanelet_id for ln in flipped] == [ln.lanelet_id for ln in lanes][::-1]
    for lane, mine in zip(lanes, flipped[::-1], strict=True):
        p, q = lane.position(50.0, 1.0), mine.position(50.0, -1.0)
        assert q == pytest.approx([p[0], -p[1]], abs=1e-6)
        assert mine.heading_at(10.0) == pytest.approx(-lane.heading_at(10.0), abs=1e-9)


def _user_map(path: Path) -> Path:
    """A small hand-made Lanelet2 map: a two-lane road (3.5 m lanes, 50 km/h, bounds
    shared) that bends left, then a one-lane road after its right lane, no custom centre
    lines, no ids, no priorities."""
    import lanelet2
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d, getId

    def line(points):
        return LineString3d(getId(), [Point3d(getId(), x, y, 0.0) for x, y in points])

    theta = np.linspace(0.0, np.pi / 4, 46)

    def arc(radius):  # the bend: centre (0, 40), from (0, 40 - radius)
        return [(radius * np.sin(t), 40.0 - radius * np.cos(t)) for t in theta]

    outer, middle, inner = line(arc(40.0)), line(arc(36.5)), line(arc(33.0))
    tags = {"subtype": "road", "speed_limit": "50", "one_way": "yes"}
    right = Lanelet(getId(), middle, outer, AttributeMap(tags))  # left bound: the middle line
    left = Lanelet(getId(), inner, middle, AttributeMap(tags))
    end_out, end_mid = outer[-1], middle[-1]
    direction = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])

    def straight(start):
        p = np.array([start.x, start.y])
        return LineString3d(getId(), [start, Point3d(getId(), *(p + 30 * direction), 0.0)])

    after = Lanelet(getId(), straight(end_mid), straight(end_out), AttributeMap(tags))
    lmap = LaneletMap()
    for ll in (right, left, after):
        lmap.add(ll)
    lanelet2.io.write(str(path), lmap, projector())
    return path


def test_a_users_map_loads_and_the_shield_runs_on_it(tmp_path, monkeypatch):
    road = load_road(_user_map(tmp_path / "user.osm"))
    assert [(a, b, len(ls)) for a, to in road.graph.items() for b, ls in to.items()] == [
        ("n0", "n1", 2),
        ("n1", "n2", 1),
    ]
    right, left = road.graph["n0"]["n1"]
    assert right.local_coordinates(left.position(5.0, 0.0))[1] == pytest.approx(3.5, abs=0.05)
    assert right.width_at(10.0) == pytest.approx(3.5, abs=0.01)
    assert right.speed_limit == pytest.approx(50 / 3.6)
    assert right.priority == left.priority == 0
    assert right.length == pytest.approx(38.25 * np.pi / 4, abs=0.05)
    assert right.heading_at(right.length) == pytest.approx(np.pi / 4, abs=0.01)
    # the planners on it: an ego on the right lane, an SV stopped ahead
    monkeypatch.setattr(route, "road_network", lambda s: road)
    shield = PredictionShield("straight_road", ShieldConfig(predictions="cv"))
    ego_at, sv_at = right.position(5.0, 0.0), right.position(22.0, 0.0)
    table = np.zeros((3, 8))
    h = right.heading_at(5.0)
    table[0, [PRESENCE, X, Y, VX, VY, COS, SIN]] = [
        1,
        *ego_at,
        10 * np.cos(h),
        10 * np.sin(h),
        np.cos(h),
        np.sin(h),
    ]
    table[1, [PRESENCE, X, Y, COS, SIN]] = [1, *sv_at, np.cos(h), np.sin(h)]
    assert shield.route.lane_of(ego_at, h) == ("n0", "n1", 0)
    assert shield.route._next_lanes(("n0", "n1", 0)) == [("n1", "n2", 0)]
    assert shield.choose(table, None, FASTER) not in (FASTER, IDLE)  # it vetoes into the SV
    assert shield.stats.vetoes == 1


def test_bad_maps_are_reported(tmp_path):
    import lanelet2
    from lanelet2.core import LaneletMap

    with pytest.raises(FileNotFoundError):
        load_road(tmp_path / "missing.osm")
    empty = tmp_path / "empty.osm"
    lanelet2.io.write(str(empty), LaneletMap(), projector())
    with pytest.raises(ValueError, match="no lanelets"):
        load_road(empty)
    lmap = read_lanelet_map(shipped_map("intersection_v0"))
    del next(iter(lmap.laneletLayer)).attributes["to_node"]
    partial = tmp_path / "partial.osm"
    lanelet2.io.write(str(partial), lmap, projector())
    with pytest.raises(ValueError, match="tag all of them or none"):
        load_road(partial)


def test_speed_limits_with_units():
    from intent_decision.maps.lanelet_map import _speed

    assert _speed("36") == pytest.approx(10.0)
    assert _speed("50 km/h") == pytest.approx(50 / 3.6)
    assert _speed("30 mph") == pytest.approx(13.4112)
    assert _speed("12.5 m/s") == 12.5
    with pytest.raises(ValueError, match="speed_limit"):
        _speed("fast")


def test_a_polyline_lane_is_its_inverse():
    """position and local_coordinates undo each other on, before and beyond a bent lane."""
    t = np.linspace(0, np.pi / 2, 200)
    lane = PolylineLane(np.stack([20 * np.sin(t), 20 - 20 * np.cos(t)], axis=1), width=3.0)
    assert lane.length == pytest.approx(10 * np.pi, abs=1e-3)
    for s in np.linspace(-5, lane.length + 5, 50):
        for lat in (-2.0, 0.0, 2.0):
            got = lane.local_coordinates(lane.position(s, lat))
            assert got == pytest.approx((s, lat), abs=1e-6)
    assert lane.heading_at(lane.length + 5) == pytest.approx(np.pi / 2 + 5 / 20, abs=1e-3)
    with pytest.raises(ValueError, match="two distinct points"):
        PolylineLane(np.zeros((3, 2)))

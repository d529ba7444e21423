"""Tests of the interactive planner and its traffic model (traffic.py, interactive.py)."""

from __future__ import annotations

import numpy as np
import pytest

from intent_decision.planning import traffic
from intent_decision.planning.collisions import CollisionTest
from intent_decision.planning.interactive import InteractiveConfig, InteractivePlanner
from intent_decision.planning.road_model import LENGTH, WIDTH, RoadModel
from intent_decision.planning.route_belief import RouteBelief, SVHypotheses

EgoPlan, ReactiveTraffic, TrafficParams = (
    traffic.EgoPlan,
    traffic.ReactiveTraffic,
    traffic.TrafficParams,
)
World, build_worlds, rect_gap = traffic.World, traffic.build_worlds, traffic.rect_gap

FASTER, IDLE, SLOWER = 3, 1, 4
DT, STEPS = 0.2, 20


@pytest.fixture(scope="module")
def road() -> RoadModel:
    return RoadModel("intersection_v0")


def row(vid: int, x: float, y: float, speed: float, heading: float) -> list[float]:
    """A vehicle table row [presence, id, x, y, vx, vy, sin, cos]."""
    return [
        1.0,
        float(vid),
        x,
        y,
        speed * np.cos(heading),
        speed * np.sin(heading),
        np.sin(heading),
        np.cos(heading),
    ]


def ego_plan(road: RoadModel, lane: tuple, dest: str, s0: float, speed: float) -> EgoPlan:
    """The ego at constant ``speed`` along its route from arc length ``s0`` of ``lane``."""
    b = road.route(road.index[lane], dest)
    t = DT * np.arange(1, STEPS + 1)
    s = (s0 + speed * t)[None]
    xy, hd = road.positions(np.full((1, STEPS), b), s)
    return EgoPlan(xy=xy, heading=hd, speed=np.full((1, STEPS), speed), branch=np.array([b]), s=s)


def one_sv(road: RoadModel, lane: tuple, kind_to: str, s0: float, v0: float) -> World:
    """One SV on the branch of ``lane`` whose second lane goes to node ``kind_to``."""
    lid = road.index[lane]
    bid = next(
        b for b in road.branches(lid) if road.lanes[road.branch_list[b].lanes[1]][1] == kind_to
    )
    return World(
        branch=np.array([[bid]]),
        s0=np.array([[s0]]),
        lat0=np.zeros((1, 1)),
        v0=np.array([v0]),
        prob=np.ones(1),
    )


def min_gap(plan: EgoPlan, xs: np.ndarray, hs: np.ndarray) -> float:
    d = xs - plan.xy[:, None, None]
    return float(rect_gap(d, plan.heading[:, None, None], hs, LENGTH, WIDTH, LENGTH, WIDTH).min())


def test_road_priorities(road: RoadModel) -> None:
    pri = {lane: int(road.priority[i]) for i, lane in enumerate(road.lanes)}
    assert pri[("o1", "ir1", 0)] == 3  # horizontal approach
    assert pri[("ir1", "il3", 0)] == 3  # horizontal straight
    assert pri[("ir1", "il2", 0)] == 2  # horizontal left turn
    assert pri[("o0", "ir0", 0)] == 1  # vertical approach
    assert pri[("ir0", "il1", 0)] == 0  # vertical left turn (the ego's)
    # an approach lane has three branches: right, straight, left
    assert len(road.branches(road.index[("o0", "ir0", 0)])) == 3


def test_lower_priority_sv_yields_to_crossing_ego(road: RoadModel) -> None:
    # the ego eastbound on the horizontal road (priority 3) at 9 m/s, 29 m before the
    # crossing point (-2, 2); an SV southbound from the north (priority 1) at 8 m/s,
    # about as far: at constant speed they meet
    plan = ego_plan(road, ("o1", "ir1", 0), "o3", 80.0, 9.0)
    world = one_sv(road, ("o2", "ir2", 0), "il0", 87.0, 8.0)
    traffic = ReactiveTraffic(road, TrafficParams(), DT, STEPS)
    xs, hs, yielded = traffic.rollout(plan, world, reactive=True)
    xs_cv, hs_cv, _ = traffic.rollout(plan, world, reactive=False)
    assert min_gap(plan, xs_cv, hs_cv) < 0.0  # they would collide
    assert yielded[0, 0, 0]
    assert min_gap(plan, xs, hs) > 0.5  # the SV stops short of the ego


def test_higher_priority_sv_does_not_yield(road: RoadModel) -> None:
    # the same geometry with the roles swapped: the ego southbound (priority 1), the SV
    # eastbound (priority 3): the SV keeps going
    plan = ego_plan(road, ("o2", "ir2", 0), "o0", 87.0, 8.0)
    world = one_sv(road, ("o1", "ir1", 0), "il3", 80.0, 9.0)
    traffic = ReactiveTraffic(road, TrafficParams(), DT, STEPS)
    _, _, yielded = traffic.rollout(plan, world, reactive=True)
    assert not yielded.any()


def test_sv_follows_the_ego_without_running_into_it(road: RoadModel) -> None:
    lane = ("o0", "ir0", 0)
    plan = ego_plan(road, lane, "o1", 40.0, 2.0)  # slow ego ahead
    world = one_sv(road, lane, "il2", 22.0, 9.0)  # fast SV 18 m behind, same lane
    traffic = ReactiveTraffic(road, TrafficParams(), DT, STEPS)
    xs, hs, _ = traffic.rollout(plan, world, reactive=True)
    xs_cv, hs_cv, _ = traffic.rollout(plan, world, reactive=False)
    assert min_gap(plan, xs_cv, hs_cv) < 0.0  # at constant speed it would
    assert min_gap(plan, xs, hs) > 0.5
    speeds = np.hypot(*np.diff(xs[0, 0, 0], axis=0).T) / DT
    assert speeds[-1] < 4.0  # it slowed to about the ego's speed


def test_route_probabilities_drop_a_branch_the_sv_has_left(road: RoadModel) -> None:
    belief = RouteBelief(road)
    left = road.network.get_lane(("ir0", "il1", 0))  # the left turn from the south
    hyps = None
    for s in (1.0, 3.0, 6.0, 9.0):
        x, y = left.position(s, 0.0)
        table = np.array([row(0, 50.0, 50.0, 0.0, 0.0), row(7, x, y, 8.0, left.heading_at(s))])
        hyps, off = belief.update(table)
        assert not off
    (h,) = hyps
    kinds = {belief.kind(b): float(p) for b, p in zip(h.branches, h.probs, strict=True)}
    assert kinds.get("left", 0.0) > 0.95
    assert kinds.get("straight", 0.0) < 0.05


def test_route_prior_is_uniform_on_the_approach(road: RoadModel) -> None:
    belief = RouteBelief(road)
    lane = road.network.get_lane(("o2", "ir2", 0))
    x, y = lane.position(40.0, 0.0)
    hyps, _ = belief.update(
        np.array([row(0, 50.0, 50.0, 0.0, 0.0), row(3, x, y, 8.0, lane.heading_at(40.0))])
    )
    (h,) = hyps
    assert len(h.branches) == 3
    np.testing.assert_allclose(h.probs, 1 / 3, atol=1e-9)
    # worlds: the most likely one, then each other branch of the SV
    world = build_worlds(hyps)
    assert world.branch.shape == (3, 1)
    assert build_worlds(hyps, use_hypotheses=False).branch.shape == (1, 1)


def crossing_table(road: RoadModel) -> np.ndarray:
    """The ego northbound at 9 m/s 8 m before the junction; an SV eastbound at 10 m/s
    whose straight (and left) branch crosses the ego's path when the ego gets there."""
    ego_lane = road.network.get_lane(("o0", "ir0", 0))
    ex, ey = ego_lane.position(ego_lane.length - 8.0, 0.0)
    sv_lane = road.network.get_lane(("o1", "ir1", 0))
    sx, sy = sv_lane.position(sv_lane.length - 5.5, 0.0)
    return np.array(
        [
            row(0, ex, ey, 9.0, ego_lane.heading_at(0.0)),
            row(5, sx, sy, 10.0, sv_lane.heading_at(0.0)),
        ]
    )


def idle_tables(seed: int, n: int) -> list[np.ndarray]:
    """The first ``n`` vehicle tables of intersection_v0's episode ``seed``, ego IDLE."""
    from intent_decision.scenarios import make_env

    env = make_env("intersection_v0")
    tables = []
    table, _ = env.reset(seed=seed)
    for _ in range(n):
        tables.append(table)
        table, *_ = env.step(IDLE)
    env.close()
    return tables


def test_planner_vetoes_a_colliding_proposal() -> None:
    planner = InteractivePlanner("intersection_v0", InteractiveConfig())
    table = crossing_table(planner.road)
    assert planner.choose(table, FASTER) == SLOWER
    assert planner.stats.overrides == 1
    # with nobody around the proposal stands
    planner.reset()
    assert planner.choose(table[:1], FASTER) == FASTER


def test_planner_is_deterministic() -> None:
    tables = idle_tables(900123, 12)
    choices = []
    for _ in range(2):
        planner = InteractivePlanner("intersection_v0", InteractiveConfig())
        choices.append([planner.choose(t, IDLE) for t in tables])
    assert choices[0] == choices[1]


@pytest.mark.parametrize("scenario", ["intersection_v1", "roundabout", "straight_road"])
def test_planner_runs_on_every_road(scenario: str) -> None:
    from intent_decision.scenarios import make_env

    env = make_env(scenario)
    table, _ = env.reset(seed=900001)
    planner = InteractivePlanner(scenario, InteractiveConfig(horizon_s=2.0))
    for _ in range(3):
        action = planner.choose(table, IDLE)
        assert action in range(5)
        table, *_ = env.step(action)
    env.close()
    assert planner.stats.decisions == 3


def test_hypotheses_collapse_far_from_the_junction() -> None:
    planner = InteractivePlanner("intersection_v0", InteractiveConfig())
    road = planner.road
    lid = road.index[("o2", "ir2", 0)]
    bids = road.branches(lid)
    far = SVHypotheses(1, 3, bids, np.full(3, 1 / 3), np.full(3, 10.0), np.zeros(3), 8.0)
    near = SVHypotheses(1, 3, bids, np.full(3, 1 / 3), np.full(3, 90.0), np.zeros(3), 8.0)
    assert len(planner._collapse([far])[0].branches) == 1
    assert len(planner._collapse([near])[0].branches) == 3


def test_collisions_are_tested_at_every_frame() -> None:
    # the ego eastbound at 40 m/s past an SV standing across its path at the origin:
    # 0.5 m clear at both 0.2 s samples, through the SV in between
    planner = InteractivePlanner("intersection_v0", InteractiveConfig(horizon_s=0.4))
    t = np.array([0.2, 0.4])
    e_xy = np.stack([-4.0 + 40.0 * t, np.zeros(2)], -1)[None]  # (1, T, 2)
    s_xy = np.zeros((1, 2, 2))
    e0, s0 = np.array([[-4.0, 0.0]]), np.zeros((1, 2))
    h_e, h_s = np.zeros((1, 2)), np.full((1, 2), np.pi / 2)
    step_gap = rect_gap(s_xy - e_xy, h_e, h_s, LENGTH, WIDTH, LENGTH, WIDTH)
    assert step_gap.min() > planner.config.margin  # missed at the steps
    fe, fhe = planner.collide.frames_at(e0, e_xy, np.zeros(1), h_e)
    fs, fhs = planner.collide.frames_at(s0, s_xy, np.full(1, np.pi / 2), h_s)
    assert fe.shape == (1, 2 * planner.frames, 2)
    gaps = rect_gap(fs - fe, fhe, fhs, LENGTH, WIDTH, LENGTH, WIDTH)
    hit = planner.collide.first_hit(gaps[:, None, None])
    assert hit[0, 0] < planner.steps  # caught between them


@pytest.mark.parametrize("frame_check", [True, False])
def test_collision_test_at_the_near_steps_only_equals_the_full_test(frame_check: bool) -> None:
    """The planner tests the ego against an SV only at the steps where their centres can
    come close enough (``CollisionTest.hits``); on every rollout of a real episode (route
    hypotheses, several worlds) the first colliding step equals the full test's at
    every sample, and some pairs do collide."""
    config = InteractiveConfig(
        hypotheses=True, contingent=False, risk_budget=0.4, frame_check=frame_check
    )
    planner = InteractivePlanner("intersection_v0", config)
    compared = []

    class Checked(CollisionTest):
        def hits(self, ego, svs):
            hit = super().hits(ego, svs)
            np.testing.assert_array_equal(hit, self.first_hit(self.gaps(ego, svs)))
            compared.append(int((hit < self.steps).sum()))
            return hit

    test = planner.collide
    planner.collide = Checked(test.margin, test.steps, test.frames)
    for t in idle_tables(900321, 40):
        planner.choose(t, FASTER)
    assert len(compared) >= 30 and sum(compared) > 0


def test_regulation_checks_follow_the_clock() -> None:
    planner = InteractivePlanner("intersection_v0", InteractiveConfig(regulation_offset=45))
    # frames 46.. after the reset's 45; checks at multiples of 7: frame 49 (-> step 1),
    # 56 (step 3), 63 (step 6), ...
    assert sorted(planner._checks())[:3] == [1, 3, 6]
    planner._k = 1  # three frames later: 49, 56, 63 are frames 1, 8, 15 of the rollout
    assert sorted(planner._checks())[:3] == [0, 2, 5]
    unknown = InteractivePlanner("intersection_v0", InteractiveConfig(regulation_offset=None))
    assert unknown._checks() is None


def test_contingent_commitment_ends_when_the_routes_part() -> None:
    planner = InteractivePlanner("intersection_v0", InteractiveConfig())
    road = planner.road
    lane = road.network.get_lane(("o2", "ir2", 0))
    tables = {}
    for name, ahead in (("near", 3.0), ("far", 40.0)):
        x, y = lane.position(lane.length - ahead, 0.0)
        ego = row(0, 80.0, 80.0, 0.0, 0.0)
        tables[name] = np.array([ego, row(3, x, y, 8.0, lane.heading_at(0.0))])
    commits = {}
    for name, table in tables.items():
        planner.reset()
        hyps, _ = planner.belief.update(table)
        world = build_worlds(planner._collapse(hyps))
        lane_e = planner._track(table[0, 2:4], 0.0, 0.0)
        plan, *_ = planner._ego_plans(table, lane_e, 0.0)
        sv_xy, _, _ = planner.traffic.rollout(plan, world, True)
        commits[name] = planner._commit(world, sv_xy)
    assert commits["near"].shape[1] == 3  # straight, and two turns
    assert (commits["near"][:, 0] == planner.steps).all()  # world 0: the whole plan
    # near the junction the turns part from the straight route within ~1 s ...
    assert commits["near"][:, 1:].max() <= 8
    # ... 40 m before it, not within the horizon (the hypotheses collapse to one world)
    assert commits["far"].shape[1] == 1 or commits["far"][:, 1:].min() > 8
    # prefix agreement: a sequence agrees with itself over the whole horizon
    assert (np.diag(planner._prefix) == planner.steps).all()


def test_sv_target_speed_and_yielding_from_its_motion() -> None:
    planner = InteractivePlanner(
        "intersection_v0", InteractiveConfig(estimate_targets=True, yield_state=True)
    )
    road = planner.road
    lid = road.index[("o2", "ir2", 0)]
    bids = road.branches(lid)[:1]

    def hyp(speed: float) -> list[SVHypotheses]:
        return [SVHypotheses(1, 3, bids, np.ones(1), np.full(1, 30.0), np.zeros(1), speed)]

    # steady at 8 m/s: the target is its speed; then speeding up 8 -> 8.6 m/s in 0.2 s
    # (3 m/s2): IDM's free-road law puts its target well above
    for _ in range(2):
        assert planner._targets(hyp(8.0))[0] == pytest.approx(8.0)
        planner._sv_speed = {3: 8.0}
    assert planner._targets(hyp(8.6))[0] > 9.5
    # braking at 6 m/s2 (8 -> 6.8 m/s) or standing: yielding; cruising: not
    planner._sv_speed = {3: 8.0}
    assert planner._yielding(hyp(6.8))[0]
    assert planner._yielding(hyp(0.1))[0]
    assert not planner._yielding(hyp(8.0))[0]
    # a yielding SV stays put until the first right-of-way check
    traffic = ReactiveTraffic(road, TrafficParams(), DT, STEPS)
    plan = ego_plan(road, ("o1", "ir1", 0), "o3", 10.0, 5.0)  # far away
    world = one_sv(road, ("o2", "ir2", 0), "il0", 60.0, 0.0)
    moving, _, _ = traffic.rollout(plan, world, True, checks={5})
    world.yielding0 = np.ones(1, dtype=bool)
    held, _, _ = traffic.rollout(plan, world, True, checks={5})
    step4 = lambda xs: float(np.linalg.norm(xs[0, 0, 0, 4] - xs[0, 0, 0, 0]))  # noqa: E731
    assert step4(held) < 0.05 < 0.5 < step4(moving)


def test_risk_budget_trades_collision_probability_for_progress() -> None:
    """With route hypotheses and a risk budget: a budget of 0 vetoes FASTER into a
    crossing SV (the ego already at its top speed: IDLE is the proposal), a budget of 1
    accepts every sequence and keeps the proposal, which makes the most progress."""
    for budget, expected in ((0.0, SLOWER), (1.0, IDLE)):
        config = InteractiveConfig(hypotheses=True, contingent=False, risk_budget=budget)
        planner = InteractivePlanner("intersection_v0", config)
        assert planner.choose(crossing_table(planner.road), IDLE) == expected, budget


def test_pruned_hypotheses_change_no_decision() -> None:
    """Hypotheses that cannot bring an SV near the ego get no world: fewer worlds, the
    same maneuvers on a real episode."""
    tables = idle_tables(900321, 15)
    runs = {}
    for prune in (None, 10.0):
        config = InteractiveConfig(
            hypotheses=True, contingent=False, risk_budget=0.25, prune_distance=prune
        )
        planner = InteractivePlanner("intersection_v0", config)
        runs[prune] = ([planner.choose(t, IDLE) for t in tables], planner.stats.worlds)
    assert runs[None][0] == runs[10.0][0]
    assert runs[10.0][1] < runs[None][1]


def test_bench_interactive_times_each_configuration(capsys) -> None:
    """``bench/bench_interactive.py``: a short run prints a line per configuration; a bad
    option or a zero count is refused (exit status 2)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "bench_interactive.py"
    spec = importlib.util.spec_from_file_location("bench_interactive", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    argv = ["--scenario", "intersection_v0", "--decisions", "5"]
    assert bench.main([*argv, "--compare", "hypotheses=true,risk_budget=0.2"]) == 0
    out = capsys.readouterr().out
    assert "default" in out and "hypotheses=true,risk_budget=0.2" in out and "p99" in out
    for bad in (["--decisions", "0"], ["--compare", "nope=1"]):
        with pytest.raises(SystemExit) as exc:
            bench.main(bad)
        assert exc.value.code == 2

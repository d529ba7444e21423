"""What the surrounding vehicles (SVs) may do, and how they answer the ego: a traffic model
built from the static map only (no simulator, no true routes, no true futures).

Three parts, used by :class:`~intent_decision.planning.interactive.InteractivePlanner`:

* :class:`RoadModel` -- the road from the scenario's static road network: every lane as
  arrays (geometry, width, length, right-of-way ``priority``), where each lane leads
  (:meth:`RoadModel.branches`: every sequence of lanes continuing it, straight on or
  turning, as a :class:`Branch` with its centre line), the ego's own route, and
  vectorised lane-local coordinates.
* :class:`RouteBelief` -- route hypotheses per SV: the branches reachable from the
  lane(s) the SV may be on (tracked by id with :class:`~.route.LaneMap`), with a
  probability each: a uniform map prior over the branches, carried from one decision to
  the next and updated by the SV's observed lateral offset and heading with respect to
  each branch's centre line (a branch whose lane the SV has visibly left gets 0).
* :class:`ReactiveTraffic` -- a vectorised rollout of the SVs along route hypotheses,
  answering a set of planned ego trajectories: each SV follows its branch with
  IDM longitudinal control whose leader is the nearest vehicle ahead on its lane (the
  ego included, along the ego's rollout), and the junction's right of way: every
  ``regulation_period`` each SV is checked for a conflict with the ego and with the other
  SVs by constant-speed predictions along their routes; of a conflicting pair the one on
  the lane of lower priority yields (equal priorities: the one behind), and a yielding SV
  brakes at ``acc_max`` until the next check. This is the behaviour of highway-env's
  ``RegulatedRoad`` and ``IDMVehicle`` (the ego is never made to yield), with its
  parameters as fields of :class:`TrafficParams` (highway-env's values per scenario).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.planning.route import LaneMap, Path, build_path, next_lane_on, road_network

LENGTH, WIDTH = 5.0, 2.0  # [m] highway-env vehicle size
_STRAIGHT, _SINE, _CIRCLE = 0, 1, 2


# --------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrafficParams:
    """How the SVs drive and answer (defaults: highway-env's intersection values)."""

    acc_max: float = 6.0
    """Largest acceleration / braking an SV applies [m/s2] (``IDMVehicle.ACC_MAX``)."""
    comfort_acc_max: float = 6.0
    """IDM desired maximum acceleration [m/s2] (``COMFORT_ACC_MAX``)."""
    comfort_acc_min: float = -3.0
    """IDM desired maximum deceleration [m/s2] (``COMFORT_ACC_MIN``, negative)."""
    distance_wanted: float = 7.0
    """IDM jam distance, centre to centre [m] (``DISTANCE_WANTED``)."""
    time_wanted: float = 1.5
    """IDM desired time gap [s] (``TIME_WANTED``)."""
    delta: float = 4.0
    """IDM velocity exponent [-] (``DELTA``, drawn in [3.5, 4.5] per SV)."""
    target_speed_min: float = 8.0
    """An SV's IDM target speed is its observed speed, at least this [m/s] (SVs enter
    at 8 +- 1 m/s and resume the lane's speed limit after yielding), at most the
    lane's speed limit."""
    on_lane_margin: float = 1.0
    """A vehicle counts as on an SV's lane within half the lane width plus this [m]."""
    lane_extension: float = LENGTH
    """... and from this before the lane's start to this beyond its end [m]."""
    tau_lateral: float = 0.8
    """Time constant of an SV's lateral offset decay onto its centre line [s]."""
    regulated: bool = True
    """Whether the right of way is enforced (highway-env's ``RegulatedRoad``)."""
    regulation_period: float = 7.0 / 15.0
    """Time between two right-of-way checks [s] (``int(15 Hz / 2 Hz)`` frames)."""
    regulation_phase: float = 7.0 / 30.0
    """Time of the first check in a rollout [s] (the simulator's phase is unobserved)."""
    conflict_times: tuple[float, ...] = tuple(0.25 * k for k in range(1, 12))
    """Constant-speed prediction times of a conflict check [s] (0.25 .. 2.75)."""
    conflict_distance: float = LENGTH
    """Centres closer than this at a prediction time may conflict [m]."""
    conflict_scale: tuple[float, float] = (1.5, 0.9)
    """Length and width factors of the rectangles whose overlap is a conflict [-]."""
    sv_sv_rules: bool = True
    """Also resolve the SVs' conflicts with each other (evaluated once per world, on the
    first candidate's rollout: the SVs' mutual right of way barely depends on the ego)."""

    @classmethod
    def for_scenario(cls, scenario: str) -> TrafficParams:
        """highway-env's values for ``scenario`` (IDM defaults off the intersections)."""
        if scenario.startswith("intersection"):
            return cls()
        return cls(
            comfort_acc_max=3.0,
            comfort_acc_min=-5.0,
            distance_wanted=10.0,
            target_speed_min=0.0,
            regulated=False,
        )


# --------------------------------------------------------------------------------------
# road
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Branch:
    """A sequence of lanes (ids of :class:`RoadModel`) with its centre line."""

    lanes: tuple[int, ...]
    """Lane ids, each continuing the one before."""
    starts: np.ndarray
    """Arc length along :attr:`path` of each lane's start ``(K,)`` [m]."""
    path: Path
    """The centre line, arc length 0 at the start of the first lane."""


class RoadModel:
    """The scenario's static road as arrays (see the module docstring).

    :param step: spacing of the branch samples [m].
    :param reach: how far a branch reaches beyond the end of its first lane [m].
    """

    MAX_LANES = 8
    """Lanes per branch kept in the padded arrays."""

    def __init__(self, scenario: str, step: float = 1.0, reach: float = 100.0) -> None:
        from highway_env.road.lane import CircularLane, SineLane, StraightLane

        self.scenario = scenario
        self.network = net = road_network(scenario)
        self.step, self.reach = float(step), float(reach)
        self.lanes: list[tuple] = [
            (a, b, k) for a, to in net.graph.items() for b, ls in to.items() for k in range(len(ls))
        ]
        self.index = {lane: i for i, lane in enumerate(self.lanes)}
        n = len(self.lanes)
        self.kind = np.full(n, _STRAIGHT)
        self.origin = np.zeros((n, 2))  # straight/sine: start; circle: centre [m]
        self.direction = np.zeros((n, 2))
        self.lateral = np.zeros((n, 2))
        self.amplitude = np.zeros(n)  # [m]
        self.pulsation = np.zeros(n)  # [rad/m]
        self.phase = np.zeros(n)  # [rad]
        self.radius = np.ones(n)  # [m]
        self.start_phase = np.zeros(n)  # [rad]
        self.turn = np.ones(n)  # +1 clockwise
        self.length = np.zeros(n)  # [m]
        self.width = np.zeros(n)  # [m]
        self.priority = np.zeros(n, dtype=np.int64)  # right of way, higher goes first
        self.speed_limit = np.full(n, np.inf)  # [m/s]
        for k, index in enumerate(self.lanes):
            lane = net.get_lane(index)
            if isinstance(lane, CircularLane):
                self.kind[k] = _CIRCLE
                self.origin[k] = lane.center
                self.radius[k] = lane.radius
                self.start_phase[k] = lane.start_phase
                self.turn[k] = lane.direction
            elif isinstance(lane, StraightLane):
                self.origin[k] = lane.start
                self.direction[k] = lane.direction
                self.lateral[k] = lane.direction_lateral
                if isinstance(lane, SineLane):
                    self.kind[k] = _SINE
                    self.amplitude[k] = lane.amplitude
                    self.pulsation[k] = lane.pulsation
                    self.phase[k] = lane.phase
            else:  # pragma: no cover - no other lane type on our maps
                raise TypeError(f"unsupported lane type {type(lane).__name__}")
            self.length[k] = lane.length
            self.width[k] = lane.width_at(0.0)
            self.priority[k] = int(getattr(lane, "priority", 0))
            if getattr(lane, "speed_limit", None) is not None:
                self.speed_limit[k] = float(lane.speed_limit)
        self._has_sine = bool((self.kind == _SINE).any())
        self._has_circle = bool((self.kind == _CIRCLE).any())
        self.branch_list: list[Branch] = []
        self._branches: dict[int, list[int]] = {}
        self._routes: dict[tuple[int, str | None], int] = {}
        self._joined: tuple | None = None
        for lid in range(n):  # built now, not in the middle of a decision
            self.branches(lid)

    # ------------------------------------------------------------------ geometry
    def local(self, lane: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length along and lateral offset from lanes ``lane`` (ids, any shape) of
        positions ``xy`` ``(..., 2)`` (broadcast), as highway-env's
        ``lane.local_coordinates`` [m]."""
        dx = xy[..., 0] - self.origin[lane, 0]
        dy = xy[..., 1] - self.origin[lane, 1]
        s = dx * self.direction[lane, 0] + dy * self.direction[lane, 1]
        lat = dx * self.lateral[lane, 0] + dy * self.lateral[lane, 1]
        kind = self.kind[lane]
        if self._has_sine:
            wave = self.pulsation[lane] * s + self.phase[lane]
            lat = np.where(kind == _SINE, lat - self.amplitude[lane] * np.sin(wave), lat)
        if self._has_circle:
            start, turn, radius = self.start_phase[lane], self.turn[lane], self.radius[lane]
            phi = start + (np.arctan2(dy, dx) - start + np.pi) % (2 * np.pi) - np.pi
            circle = kind == _CIRCLE
            s = np.where(circle, turn * (phi - start) * radius, s)
            lat = np.where(circle, turn * (radius - np.hypot(dx, dy)), lat)
        return s, lat

    def successors(self, lid: int) -> list[int]:
        """The lanes a vehicle on lane ``lid`` may take next (no turning back)."""
        index = self.lanes[lid]
        last = self.network.get_lane(index)
        out = []
        for b in self.network.graph.get(index[1], {}):
            nxt = next_lane_on(self.network, index, b)
            turn = self.network.get_lane(nxt).heading_at(0.0) - last.heading_at(last.length)
            if math.cos(turn) >= 0.0:
                out.append(self.index[nxt])
        return out

    def branches(self, lid: int) -> list[int]:
        """Ids (into :attr:`branch_list`) of every branch from the start of lane ``lid``
        on through the lanes after it, ``reach`` beyond its end (or to the map's end)."""
        lid = int(lid)
        if lid not in self._branches:
            first = float(self.length[lid])
            sequences, stack = [], [([lid], first)]
            while stack:
                seq, length = stack.pop()
                nexts = self.successors(seq[-1]) if length < first + self.reach else []
                if not nexts or len(seq) >= self.MAX_LANES:
                    sequences.append(seq)
                    continue
                for nxt in nexts:
                    stack.append(([*seq, nxt], length + float(self.length[nxt])))
            self._branches[lid] = [self._add(seq) for seq in sequences]
        return self._branches[lid]

    def route(self, lid: int, destination: str | None) -> int:
        """Id of the branch from lane ``lid`` to ``destination`` (the ego's route: the
        shortest path, lanes by highway-env's ``next_lane`` rule; straight on without a
        destination)."""
        key = (int(lid), destination)
        if key not in self._routes:
            net, index = self.network, self.lanes[int(lid)]
            if destination is not None:
                nodes = net.shortest_path(index[1], destination) or [index[1]]
            else:
                nodes = [index[1]]
                while len(nodes) < 20 and net.graph.get(nodes[-1]):
                    nodes.append(next(iter(net.graph[nodes[-1]])))
            seq, prev = [int(lid)], index
            for b in nodes[1:]:
                prev = next_lane_on(net, prev, b)
                seq.append(self.index[prev])
            self._routes[key] = self._add(seq, length=250.0)
        return self._routes[key]

    def _add(self, seq: list[int], length: float | None = None) -> int:
        lanes = [self.lanes[i] for i in seq]
        reach = float(self.length[seq[0]]) + self.reach if length is None else length
        path = build_path(self.network, lanes, self.step, reach)
        self.branch_list.append(Branch(tuple(seq), self._starts(lanes), path))
        self._joined = None
        return len(self.branch_list) - 1

    def _starts(self, lanes: list[tuple]) -> np.ndarray:
        """Arc length of each lane's start along :func:`build_path`'s centre line."""
        offset, end, out = 0.0, None, []
        for index in lanes:
            lane = self.network.get_lane(index)
            if end is not None:
                start = float(np.clip(lane.local_coordinates(end)[0], 0.0, lane.length))
                offset += float(np.linalg.norm(lane.position(start, 0.0) - end)) - start
            out.append(offset)
            offset += lane.length
            end = lane.position(lane.length, 0.0)
        return np.asarray(out)

    def tables(self) -> tuple[np.ndarray, ...]:
        """The branches as arrays (rebuilt after a new branch): the joined arc-length
        axis, positions and headings of all centre lines laid end to end, each branch's
        offset on it and arc-length range, and its lanes and lane starts padded to
        ``MAX_LANES`` ``(B, K)`` (starts padded with +inf, lanes with the last one)."""
        if self._joined is None:
            paths = [b.path for b in self.branch_list]
            offsets = np.cumsum([0.0] + [p.s[-1] - p.s[0] + 10.0 for p in paths])
            k = self.MAX_LANES
            lanes = np.array(
                [list(b.lanes) + [b.lanes[-1]] * (k - len(b.lanes)) for b in self.branch_list]
            )
            starts = np.full((len(paths), k), np.inf)
            for i, b in enumerate(self.branch_list):
                starts[i, : len(b.lanes)] = b.starts
            self._joined = (
                np.concatenate([p.s - p.s[0] + o for p, o in zip(paths, offsets, strict=False)]),
                np.concatenate([p.xy for p in paths]),
                np.concatenate([p.heading for p in paths]),
                offsets[:-1],
                np.array([p.s[0] for p in paths]),
                np.array([p.s[-1] for p in paths]),
                lanes,
                starts,
            )
        return self._joined

    def positions(self, bid: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(..., 2)`` [m] and headings ``(...)`` [rad] at arc lengths ``s``
        along branches ``bid`` (broadcast; clamped to each branch)."""
        axis, xy, heading, offset, lo, hi = self.tables()[:6]
        q = np.clip(s, lo[bid], hi[bid]) - lo[bid] + offset[bid]
        return (
            np.stack([np.interp(q, axis, xy[:, 0]), np.interp(q, axis, xy[:, 1])], axis=-1),
            np.interp(q, axis, heading),
        )

    def lane_at(self, bid: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The lane id, lane-local arc length [m] and index in its branch of arc length
        ``s`` along branches ``bid`` (broadcast)."""
        lanes, starts = self.tables()[6:]
        s = np.asarray(s, dtype=np.float64)
        bid = np.broadcast_to(bid, np.broadcast_shapes(np.shape(bid), s.shape))
        s = np.broadcast_to(s, bid.shape)
        st = starts[bid]  # (..., K)
        seg = (s[..., None] >= st[..., 1:]).sum(axis=-1)
        lane = np.take_along_axis(lanes[bid], seg[..., None], axis=-1)[..., 0]
        start = np.take_along_axis(st, seg[..., None], axis=-1)[..., 0]
        return lane, s - start, seg


# --------------------------------------------------------------------------------------
# route hypotheses
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BeliefParams:
    """How route probabilities follow an SV's motion."""

    sigma_lat: float = 0.6
    """Spread of an SV's lateral offset from the centre line of the branch it takes [m]."""
    sigma_heading: float = 0.12
    """Spread of its heading about the centre line's [rad]."""
    forget: float = 0.05
    """Weight of the uniform prior mixed into the carried belief at every decision [-]."""
    p_min: float = 0.05
    """Hypotheses below this probability are dropped (the rest renormalised) [-]."""
    prior: dict[str, float] = field(default_factory=dict)
    """Map prior weight per branch kind (``straight``, ``left``, ``right``; missing: 1)."""


@dataclass
class SVHypotheses:
    """The route hypotheses of one SV row of the vehicle table."""

    row: int
    """Row of the SV in the table (1..N)."""
    vid: int
    """Its id."""
    branches: list[int]
    """Branch ids, most likely first."""
    probs: np.ndarray
    """Their probabilities ``(H,)`` (sum 1)."""
    s0: np.ndarray
    """Arc length of the SV along each branch ``(H,)`` [m]."""
    lat0: np.ndarray
    """Lateral offset from each branch ``(H,)`` [m] (left positive as highway-env)."""
    speed: float
    """Observed speed [m/s]."""


class RouteBelief:
    """Route hypotheses per SV (see the module docstring); one object per episode stream
    (call :meth:`reset` at each episode start)."""

    def __init__(self, road: RoadModel, params: BeliefParams = BeliefParams()) -> None:
        self.road = road
        self.params = params
        self.lane_map = LaneMap(road.scenario)
        self._post: dict[int, dict[tuple[int, ...], float]] = {}

    def reset(self) -> None:
        """Forget every SV."""
        self.lane_map.reset()
        self._post = {}

    def kind(self, bid: int) -> str:
        """``straight``, ``left`` or ``right``: the branch's net heading change."""
        h = self.road.branch_list[bid].path.heading
        turn = float(h[-1] - h[0])
        return "straight" if abs(turn) < math.radians(30) else ("right" if turn > 0 else "left")

    def update(self, table: np.ndarray) -> tuple[list[SVHypotheses], list[int]]:
        """The hypotheses of every present SV on the map, and the rows of present SVs
        on no lane (to be predicted at constant velocity)."""
        p = self.params
        out, off_map = [], []
        post_new: dict[int, dict[tuple[int, ...], float]] = {}
        for row in range(1, table.shape[0]):
            r = table[row]
            if r[PRESENCE] < 0.5:
                continue
            vid = int(r[ID])
            heading = float(np.arctan2(r[SIN], r[COS]))
            fits = self.lane_map.lanes_of(vid, r[X : Y + 1], heading)
            if not fits:
                off_map.append(row)
                continue
            cands: list[tuple[int, float, float, float]] = []  # branch, s, lat, log-lik
            for index, s, lat in fits:
                lid = self.road.index[tuple(index)]
                lane = self.road.network.get_lane(tuple(index))
                dh = (heading - float(lane.heading_at(s)) + math.pi) % (2 * math.pi) - math.pi
                loglik = -0.5 * (lat / p.sigma_lat) ** 2 - 0.5 * (dh / p.sigma_heading) ** 2
                for b in self.road.branches(lid):
                    cands.append((b, float(s), float(lat), loglik))
            old = self._post.get(vid, {})
            prior = np.array([p.prior.get(self.kind(c[0]), 1.0) for c in cands])
            prior = prior / prior.sum()
            carried = np.array([self._carried(old, c[0]) for c in cands])
            if carried.sum() > 0:
                prior = (1 - p.forget) * carried / carried.sum() + p.forget * prior
            loglik = np.array([c[3] for c in cands])
            w = prior * np.exp(loglik - loglik.max())
            w = w / w.sum()
            post_new[vid] = {
                self.road.branch_list[c[0]].lanes: float(x) for c, x in zip(cands, w, strict=True)
            }
            keep = np.flatnonzero(w >= p.p_min)
            if keep.size == 0:
                keep = np.array([int(np.argmax(w))])
            order = keep[np.argsort(-w[keep], kind="stable")]
            probs = w[order] / w[order].sum()
            out.append(
                SVHypotheses(
                    row=row,
                    vid=vid,
                    branches=[cands[i][0] for i in order],
                    probs=probs,
                    s0=np.array([cands[i][1] for i in order]),
                    lat0=np.array([cands[i][2] for i in order]),
                    speed=float(np.hypot(r[VX], r[VY])),
                )
            )
        self._post = post_new
        return out, off_map

    def _carried(self, old: dict[tuple[int, ...], float], bid: int) -> float:
        """The belief mass of the last decision on the routes consistent with branch
        ``bid`` (an old branch through the new one's first lane, agreeing after it)."""
        lanes = self.road.branch_list[bid].lanes
        mass = 0.0
        for seq, w in old.items():
            if lanes[0] not in seq:
                continue
            k = seq.index(lanes[0])
            rest, mine = seq[k:], lanes
            m = min(len(rest), len(mine))
            if rest[:m] == mine[:m]:
                mass += w
        return mass


# --------------------------------------------------------------------------------------
# reactive rollout
# --------------------------------------------------------------------------------------
@dataclass
class EgoPlan:
    """The ego's candidate rollouts, sampled at the traffic rollout's steps."""

    xy: np.ndarray
    """Positions ``(C, T, 2)`` [m] at ``dt, 2 dt, ...``."""
    heading: np.ndarray
    """Headings ``(C, T)`` [rad]."""
    speed: np.ndarray
    """Speeds ``(C, T)`` [m/s]."""
    branch: np.ndarray
    """The branch (route) each candidate drives ``(C,)``."""
    s: np.ndarray
    """Arc length along its branch ``(C, T)`` [m]."""


@dataclass
class World:
    """SVs each on one route hypothesis (a joint hypothesis), W of them stacked."""

    branch: np.ndarray
    """Branch of each SV ``(W, N)``."""
    s0: np.ndarray
    """Initial arc length along it ``(W, N)`` [m]."""
    lat0: np.ndarray
    """Initial lateral offset ``(W, N)`` [m]."""
    v0: np.ndarray
    """Initial speed ``(N,)`` [m/s]."""
    prob: np.ndarray
    """Probability of each world ``(W,)`` (of its deviating SV's hypothesis)."""
    v_target: np.ndarray | None = None
    """Estimated IDM target speed of each SV ``(N,)`` [m/s] (None: the observed speed;
    either way at least ``target_speed_min`` and at most the lane's limit)."""
    yielding0: np.ndarray | None = None
    """Whether each SV ``(N,)`` is taken to be yielding now (braking at ``acc_max`` until
    the first right-of-way check); None: none is."""


def rect_gap(
    d: np.ndarray, ha: np.ndarray, hb: np.ndarray, la: float, wa: float, lb: float, wb: float
) -> np.ndarray:
    """Separation [m] of two rectangles ``la x wa`` and ``lb x wb`` (negative: overlap) by
    the separating axis theorem; ``d`` ``(..., 2)`` is b's centre minus a's, headings
    broadcast against ``d[..., 0]``."""
    rel = hb - ha
    cr, sr = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    gaps = []
    for h, (l1, w1), (l2, w2) in ((ha, (la, wa), (lb, wb)), (hb, (lb, wb), (la, wa))):
        c, s = np.cos(h), np.sin(h)
        along = np.abs(d[..., 0] * c + d[..., 1] * s)
        across = np.abs(-d[..., 0] * s + d[..., 1] * c)
        gaps.append(
            np.maximum(along - (l1 + l2 * cr + w2 * sr) / 2, across - (w1 + l2 * sr + w2 * cr) / 2)
        )
    return np.maximum(gaps[0], gaps[1])


class ReactiveTraffic:
    """Vectorised rollout of the SVs answering the ego (see the module docstring).

    :param road: the road.
    :param params: the SVs' driving and right-of-way parameters.
    :param dt: rollout step [s].
    :param steps: number of steps.
    """

    def __init__(self, road: RoadModel, params: TrafficParams, dt: float, steps: int) -> None:
        self.road, self.params = road, params
        self.dt, self.steps = float(dt), int(steps)
        t = self.dt * np.arange(1, self.steps + 1)
        self.t = t  # [s]
        # the steps at whose start the right of way is checked
        checks, next_t = [], params.regulation_phase
        for j in range(self.steps):
            if j * self.dt >= next_t - 1e-9:
                checks.append(j)
                next_t += params.regulation_period
        self.checks = set(checks) if params.regulated else set()
        self.tau = np.asarray(params.conflict_times)  # [s]

    def rollout(
        self, ego: EgoPlan, world: World, reactive: bool = True, checks: set[int] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The SVs' positions ``(C, W, N, T, 2)`` [m], headings ``(C, W, N, T)`` [rad]
        and whether each yielded at some step ``(C, W, N)``; ``reactive=False``: every SV
        at its current speed along its branch (no IDM, no right of way). ``checks``: the
        steps at whose start the right of way is checked (None: the fixed phase of
        :class:`TrafficParams`)."""
        checks = self.checks if checks is None or not self.params.regulated else checks
        p, road = self.params, self.road
        c_n, t_n = ego.xy.shape[:2]
        w_n, n_n = world.branch.shape
        bid = world.branch  # (W, N)
        decay = np.exp(-self.t / p.tau_lateral)  # (T,)
        if not reactive or n_n == 0:
            s = world.s0[..., None] + world.v0[None, :, None] * self.t  # (W, N, T)
            xy, hd = road.positions(bid[..., None], s)
            xy = xy + self._offset(world.lat0[..., None] * decay, hd)
            shape = (c_n, w_n, n_n, t_n)
            return (
                np.broadcast_to(xy, (c_n, *xy.shape)),
                np.broadcast_to(hd, shape),
                np.zeros(shape[:3], dtype=bool),
            )
        shape = (c_n, w_n, n_n)
        s = np.broadcast_to(world.s0, shape).copy()
        v = np.broadcast_to(world.v0, shape).copy()
        lane0, _, _ = road.lane_at(bid, world.s0)
        wanted = world.v0 if world.v_target is None else np.maximum(world.v_target, world.v0)
        target = np.broadcast_to(
            np.minimum(np.maximum(wanted, p.target_speed_min), road.speed_limit[lane0]), shape
        ).copy()
        limit = np.broadcast_to(road.speed_limit[lane0], shape).copy()
        yielding = np.zeros(shape, dtype=bool)
        if world.yielding0 is not None and p.regulated:
            yielding |= np.asarray(world.yielding0, dtype=bool)
        ever = yielding.copy()
        xs = np.empty((*shape, t_n, 2))
        hs = np.empty((*shape, t_n))
        ab = 2.0 * math.sqrt(-p.comfort_acc_max * p.comfort_acc_min)
        eye = np.eye(n_n, dtype=bool)
        ego_xy0 = ego.xy[:, 0] - ego.speed[:, 0, None] * self.dt * np.stack(
            [np.cos(ego.heading[:, 0]), np.sin(ego.heading[:, 0])], axis=-1
        )
        for j in range(t_n):
            lane, s_l, seg = road.lane_at(bid, s)  # (C, W, N)
            xy, hd = road.positions(bid, s)
            lat = world.lat0 * (decay[j - 1] if j else 1.0)
            xy = xy + self._offset(lat, hd)
            # the ego's position at the start of this step
            e_xy = ego.xy[:, j - 1] if j else ego_xy0
            e_h = ego.heading[:, j - 1] if j else ego.heading[:, 0]
            e_v = ego.speed[:, j - 1] if j else ego.speed[:, 0]
            if j in checks:
                y_now = self._regulate(ego, j, xy, hd, s, v, bid, lane, e_xy, e_h, e_v)
                released = yielding & ~y_now
                target = np.where(released, limit, target)
                yielding = y_now
                ever |= y_now
            # leaders: the ego on this SV's lane ahead of it ...
            e_s, e_lat = road.local(lane, e_xy[:, None, None, :])
            on = (
                (np.abs(e_lat) <= road.width[lane] / 2 + p.on_lane_margin)
                & (e_s >= -p.lane_extension)
                & (e_s < road.length[lane] + p.lane_extension)
                & (e_s >= s_l)
            )
            gap = np.where(on, e_s - s_l, np.inf)
            lead_v = e_v[:, None, None] * np.cos(e_h[:, None, None] - hd)
            # ... or an SV on its lane (or the first metres of the next) ahead of it
            if n_n > 1:
                lanes_pad = road.tables()[6]
                nxt = np.take_along_axis(
                    np.broadcast_to(lanes_pad[bid], (*shape, RoadModel.MAX_LANES)),
                    np.minimum(seg + 1, RoadModel.MAX_LANES - 1)[..., None],
                    -1,
                )[..., 0]
                same = (lane[..., None, :] == lane[..., :, None]) & ~eye
                d_sv = np.where(same, s_l[..., None, :] - s_l[..., :, None], np.inf)
                d_sv = np.where(d_sv >= 0, d_sv, np.inf)
                follow = (lane[..., None, :] == nxt[..., :, None]) & (
                    s_l[..., None, :] < p.lane_extension
                )
                d_nx = road.length[lane][..., :, None] - s_l[..., :, None] + s_l[..., None, :]
                d_sv = np.minimum(d_sv, np.where(follow & ~eye, d_nx, np.inf))
                k = d_sv.argmin(axis=-1)
                g_sv = np.take_along_axis(d_sv, k[..., None], -1)[..., 0]
                closer = g_sv < gap
                gap = np.where(closer, g_sv, gap)
                lead_v = np.where(closer, np.take_along_axis(v, k, -1), lead_v)
            acc = p.comfort_acc_max * (1.0 - (v / np.maximum(target, 1e-2)) ** p.delta)
            d_star = p.distance_wanted + v * p.time_wanted + v * (v - lead_v) / ab
            has = np.isfinite(gap)
            acc = acc - np.where(
                has, p.comfort_acc_max * (d_star / np.maximum(gap, 1e-2)) ** 2, 0.0
            )
            acc = np.where(yielding, np.where(v > 0, -p.acc_max, 0.0), acc)
            acc = np.clip(acc, -p.acc_max, p.acc_max)
            s = s + v * self.dt
            v = np.maximum(v + acc * self.dt, 0.0)
            xy, hd = road.positions(bid, s)
            xy = xy + self._offset(world.lat0 * decay[j], hd)
            xs[..., j, :] = xy
            hs[..., j] = hd
        return xs, hs, ever

    @staticmethod
    def _offset(lat: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """World-frame offset ``(..., 2)`` of lateral offsets ``lat`` [m] from a centre
        line of heading ``heading`` (highway-env: lateral to the right of travel)."""
        return np.stack([-np.sin(heading) * lat, np.cos(heading) * lat], axis=-1)

    def _conflict(
        self, pa: np.ndarray, ha: np.ndarray, pb: np.ndarray, hb: np.ndarray
    ) -> np.ndarray:
        """Whether constant-speed predictions ``pa`` / ``pb`` ``(..., S, 2)`` (headings
        ``(..., S)``) conflict at some time: centres within ``conflict_distance`` and the
        scaled rectangles overlapping (highway-env's ``is_conflict_possible``)."""
        p = self.params
        d = pb - pa
        ha, hb = np.broadcast_to(ha, d.shape[:-1]), np.broadcast_to(hb, d.shape[:-1])
        close = np.hypot(d[..., 0], d[..., 1]) <= p.conflict_distance
        out = np.zeros(close.shape[:-1], dtype=bool)
        idx = np.nonzero(close)
        if idx[0].size:
            ln, wd = LENGTH * p.conflict_scale[0], WIDTH * p.conflict_scale[1]
            hit = rect_gap(d[idx], ha[idx], hb[idx], ln, wd, ln, wd) < 0
            out[idx[:-1]] |= hit
        return out

    def _regulate(
        self,
        ego: EgoPlan,
        j: int,
        xy: np.ndarray,
        hd: np.ndarray,
        s: np.ndarray,
        v: np.ndarray,
        bid: np.ndarray,
        lane: np.ndarray,
        e_xy: np.ndarray,
        e_h: np.ndarray,
        e_v: np.ndarray,
    ) -> np.ndarray:
        """``(C, W, N)``: which SVs yield at this right-of-way check (step ``j``)."""
        road, tau = self.road, self.tau
        # constant-speed predictions along the routes
        q = s[..., None] + v[..., None] * tau  # (C, W, N, S)
        sv_p, sv_h = road.positions(bid[None, ..., None], q)
        e_s = ego.s[:, j - 1] if j else ego.s[:, 0] - ego.speed[:, 0] * self.dt
        eq = e_s[:, None] + e_v[:, None] * tau  # (C, S)
        eg_p, eg_h = road.positions(ego.branch[:, None], eq)
        e_lane, _, _ = road.lane_at(ego.branch, e_s)
        pri_e = road.priority[e_lane][:, None, None]  # (C, 1, 1)
        pri = road.priority[lane]  # (C, W, N)
        conflict = self._conflict(eg_p[:, None, None], eg_h[:, None, None], sv_p, sv_h)
        dir_sv = np.stack([np.cos(hd), np.sin(hd)], axis=-1)
        dir_e = np.stack([np.cos(e_h), np.sin(e_h)], axis=-1)[:, None, None]
        rel = e_xy[:, None, None] - xy
        behind = (rel * dir_sv).sum(-1) > (-rel * dir_e).sum(-1)
        yields = conflict & ((pri < pri_e) | ((pri == pri_e) & behind))
        n_n = s.shape[-1]
        if self.params.sv_sv_rules and n_n > 1:
            # SV-SV, on the first candidate's states, for every candidate
            a_p, a_h = sv_p[0][:, :, None], sv_h[0][:, :, None]  # (W, N, 1, S)
            b_p, b_h = sv_p[0][:, None], sv_h[0][:, None]  # (W, 1, N, S)
            c = self._conflict(a_p, a_h, b_p, b_h)  # (W, N, N)
            c &= ~np.eye(n_n, dtype=bool)
            p0 = pri[0]
            rel = xy[0][:, None, :, :] - xy[0][:, :, None, :]  # (W, i, j, 2): j - i
            d_i = dir_sv[0][:, :, None, :]
            d_j = dir_sv[0][:, None, :, :]
            i_behind = (rel * d_i).sum(-1) > (-rel * d_j).sum(-1)
            lower = (p0[:, :, None] < p0[:, None, :]) | (
                (p0[:, :, None] == p0[:, None, :]) & i_behind
            )
            yields = yields | (c & lower).any(axis=-1)[None]
        return yields


def build_worlds(
    hyps: list[SVHypotheses], use_hypotheses: bool = True, max_worlds: int | None = None
) -> World:
    """Joint hypotheses: every SV on its most likely branch, then for each SV each of its
    other hypotheses with the others on their most likely one (``use_hypotheses=False``:
    the first world only). ``max_worlds`` keeps the most probable deviations."""
    n = len(hyps)
    base_b = np.array([h.branches[0] for h in hyps], dtype=np.int64)
    base_s = np.array([h.s0[0] for h in hyps])
    base_l = np.array([h.lat0[0] for h in hyps])
    rows_b, rows_s, rows_l, probs = [base_b], [base_s], [base_l], [1.0]
    if use_hypotheses:
        devs = [
            (float(h.probs[k]), i, k) for i, h in enumerate(hyps) for k in range(1, len(h.branches))
        ]
        devs.sort(key=lambda x: -x[0])
        if max_worlds is not None:
            devs = devs[: max(0, max_worlds - 1)]
        for pr, i, k in devs:
            b, s_, l_ = base_b.copy(), base_s.copy(), base_l.copy()
            b[i], s_[i], l_[i] = hyps[i].branches[k], hyps[i].s0[k], hyps[i].lat0[k]
            rows_b.append(b)
            rows_s.append(s_)
            rows_l.append(l_)
            probs.append(pr)
    return World(
        branch=np.array(rows_b, dtype=np.int64).reshape(len(rows_b), n),
        s0=np.array(rows_s).reshape(len(rows_b), n),
        lat0=np.array(rows_l).reshape(len(rows_b), n),
        v0=np.array([h.speed for h in hyps]),
        prob=np.array(probs),
    )

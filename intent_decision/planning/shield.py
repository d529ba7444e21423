"""The prediction-based safety check of ``ours_shield`` (no simulator involved).

At each decision the learned policy proposes a maneuver; the shield rolls every candidate
maneuver out for ``horizon_s`` on the ego's own motion model against the surrounding
vehicles' (SVs') futures decoded by our predictor, and vetoes a proposal whose rollout
collides. It runs the same in ``intent-decision evaluate`` (policy spec ``shield:CKPT``)
and in ``planner_node`` (parameter ``shield``), as the safety layer of the decision
pipeline (:mod:`~intent_decision.planning.pipeline`).

**Ego model** (highway-env's ``MDPVehicle``, which the scenarios drive): FASTER / SLOWER set
the target speed one step above / below the target speed nearest the current speed, IDLE
keeps it, a lane change moves the target lane by one; the speed follows the target with
a first-order lag (``TAU_ACC`` = 0.6 s, integrated at the simulation frequency) along the
centre line of the target lane on the ego's route (:class:`~.route.EgoRoute`, the static
map), the initial lateral offset decaying with ``tau_lateral``. Each candidate is held
for the whole rollout (a lane change applies once). The shield tracks the ego's target
speed and lane from the maneuvers it sends, as the vehicle does.

**SV futures**: each SV's future decoded by our predictor and (``predictions: both``) its
constant-velocity future, a straight line or (``cv_lanes``) along the map's lanes, on one
branch or on every branch of the roads ahead (:class:`~.route.LaneMap`).

**Collision test**: at every future step (the predictor's sampling, ``dt``), the SV's
predicted centre is compared with the ego's in the ego's frame; the two collide when
their rectangles (``LENGTH`` x ``WIDTH``, the SV's heading from its predicted motion) come
closer than ``margin``. An SV that follows the ego in its lane (behind it, heading the
same way) is left out: it is its own driver's job not to run into the ego.

**Veto**: if the proposal's rollout is collision-free it is sent unchanged. Otherwise the
shield sends the collision-free candidate whose target speed is nearest the one the policy
asked for (keeping the lane on ties), and where every candidate collides, the one that
collides last (the larger clearance on ties). After a veto the ego's target speed differs
from what the policy's maneuvers asked for; as long as it does, a proposal is read as the
target speed it asks for and sent as FASTER / SLOWER / IDLE towards it (a policy that
keeps asking IDLE at 9 m/s gets back to 9 m/s once it is safe).
"""

from __future__ import annotations

import numpy as np

from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.maneuvers import FASTER, IDLE, LANE_LEFT, LANE_RIGHT, MANEUVERS, SLOWER
from intent_decision.planning.route import EgoRoute, LaneMap
from intent_decision.planning.shield_config import (
    CV_LANES_BY_SCENARIO,
    PROGRESS_BY_SCENARIO,
    ShieldConfig,
    ShieldStats,
    pinned_check_config,
)
from intent_decision.scenarios import get_scenario

TAU_ACC = 0.6  # [s] highway-env ControlledVehicle speed lag
LENGTH, WIDTH = 5.0, 2.0  # [m] highway-env vehicle size
STOPPED = 0.5  # [m/s] below this the ego counts as standing still


def plan_checker(scenario: str, model_config) -> PredictionShield:
    """The :class:`PredictionShield` computing a ``plan_features`` model's inputs, in
    training and at inference alike (``model_config``: its ``ModelConfig``)."""
    return PredictionShield(
        scenario,
        pinned_check_config(model_config.plan_keep_clear, model_config.plan_predictions),
        dt=float(model_config.spectral.dt),
    )


def rectangle_gap(d: np.ndarray, heading_a: np.ndarray, heading_b: np.ndarray) -> np.ndarray:
    """Separation [m] of two ``LENGTH`` x ``WIDTH`` rectangles (negative: they overlap),
    by the separating axis theorem over the four edge normals; ``d`` ``(..., 2)`` is the
    centre of b minus the centre of a, the headings broadcast against ``d[..., 0]``."""
    half_l, half_w = LENGTH / 2, WIDTH / 2
    rel = heading_b - heading_a
    cr, sr = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    reach_l = half_l + half_l * cr + half_w * sr  # both rectangles along a long axis
    reach_w = half_w + half_l * sr + half_w * cr  # both along a short axis
    gaps = []
    for h in (heading_a, heading_b):
        c, s = np.cos(h), np.sin(h)
        along = np.abs(d[..., 0] * c + d[..., 1] * s)
        across = np.abs(-d[..., 0] * s + d[..., 1] * c)
        gaps.append(np.maximum(along - reach_l, across - reach_w))
    return np.maximum(gaps[0], gaps[1])


class PredictionShield:
    """See the module docstring.

    :param scenario: scenario name (its road, target speeds and frequencies).
    :param dt: time step of the SV futures [s] (the predictor's sampling; the decision
        period by default).
    """

    def __init__(
        self, scenario: str, config: ShieldConfig = ShieldConfig(), dt: float | None = None
    ) -> None:
        sc = get_scenario(scenario)
        self.config = config
        self.scenario = scenario
        self.route = EgoRoute(scenario)
        self.target_speeds = np.asarray(sc.target_speeds, dtype=np.float64)  # [m/s]
        self.dt = float(dt if dt is not None else 1.0 / sc.policy_frequency)  # [s]
        self.frames = round(self.dt * sc.simulation_frequency)  # per step
        self.frame_dt = self.dt / self.frames  # [s]
        self.steps = max(1, round(config.horizon_s / self.dt))
        self.candidates = (FASTER, IDLE, SLOWER, LANE_LEFT, LANE_RIGHT)
        self.progress = (
            PROGRESS_BY_SCENARIO.get(scenario, False)
            if config.progress is None
            else config.progress
        )
        self.box = junction_box(self.route.network) if config.keep_clear else None  # [m]
        self.cv_lanes = (
            CV_LANES_BY_SCENARIO.get(scenario, "straight")
            if config.cv_lanes is None
            else config.cv_lanes
        )
        self.lanes = LaneMap(scenario) if self.cv_lanes != "straight" else None
        self.stats = ShieldStats()
        self.reset()

    # ------------------------------------------------------------------ tracking
    def reset(self) -> None:
        """Forget the tracked target speed and lane (call at every episode start)."""
        self.route.reset()
        if self.lanes is not None:
            self.lanes.reset()
        self._actual: int | None = None  # target speed index the ego drives to
        self._intended: int | None = None  # target speed index the policy asked for
        self._segment: tuple | None = None  # (from, to) of the tracked lane
        self._lane_id = 0
        self._stopped_s = 0.0  # how long the ego has stood still [s]
        self._followed: tuple = ([], 0.0)  # lanes and speed of the last clearances()

    def _track(self, pos: np.ndarray, heading: float, v: float) -> tuple:
        """The lane the ego drives to, ``(from, to, id)``; starts the tracking at the first
        decision of an episode (target speed: the one nearest the ego's speed)."""
        lane = self.route.lane_of(pos, heading)
        if self._actual is None:
            self._actual = self._intended = int(self._speed_index(v))
        if lane[:2] != self._segment:  # a new road: the vehicle picked its lane on it
            self._segment, self._lane_id = lane[:2], int(lane[2])
        n_lanes = len(self.route.network.graph[lane[0]][lane[1]])
        self._lane_id = min(max(self._lane_id, 0), n_lanes - 1)
        return (*lane[:2], self._lane_id)

    def _speed_index(self, v: float) -> int:
        """The index of the target speed nearest ``v`` [m/s] (MDPVehicle's
        ``speed_to_index``), in plain float arithmetic: a scalar through numpy cost ~10 µs
        here, ten times per check."""
        ts = self.target_speeds
        n, lo = ts.size, float(ts[0])
        x = (float(v) - lo) / max(float(ts[-1]) - lo, 1e-9)
        return min(max(round(x * (n - 1)), 0), n - 1)  # round: half to even, as np.round

    def _apply_speed(self, index: int, action: int, v: float) -> int:
        """The target speed index after ``action`` (MDPVehicle semantics)."""
        n = self.target_speeds.size
        if action == FASTER:
            return int(min(self._speed_index(v) + 1, n - 1))
        if action == SLOWER:
            return int(max(self._speed_index(v) - 1, 0))
        return int(index)

    def _lane_target(self, lane_index: tuple, action: int) -> tuple:
        if action in (LANE_LEFT, LANE_RIGHT):
            other = self.route.neighbour(lane_index, -1 if action == LANE_LEFT else 1)
            if other is not None:
                return other
        return lane_index

    # ------------------------------------------------------------------ decision
    def choose(self, table: np.ndarray, futures: np.ndarray | None, proposal: int) -> int:
        """The maneuver to send for vehicle table ``table`` ``(1+N, 8)`` when the policy
        proposes ``proposal``; ``futures`` ``(N, >=steps, 2)``: each SV row's predicted
        world-frame positions at ``dt, 2 dt, ...`` (None or ``predictions: cv``: constant
        velocity). Updates the tracked target speed and lane."""
        table = np.asarray(table, dtype=np.float64)
        ego = table[0]
        pos = ego[X : Y + 1].copy()
        v = float(np.hypot(ego[VX], ego[VY]))  # [m/s]
        heading = float(np.arctan2(ego[SIN], ego[COS]))
        current = self._track(pos, heading, v)

        # the proposal, read against what the policy asked for so far
        command = int(proposal)
        diverged = self._actual != self._intended
        self._intended = self._apply_speed(self._intended, command, v)
        if diverged:  # the speed command whose target is nearest the one asked for
            self.stats.restorations += 1
            lane_change = command if command in (LANE_LEFT, LANE_RIGHT) else IDLE
            command = min(
                (lane_change, FASTER, SLOWER),
                key=lambda c: abs(self._apply_speed(self._actual, c, v) - self._intended),
            )

        order = [command, *[c for c in self.candidates if c != command]]
        first, clearance, targets, lanes = self._evaluate(table, futures, current, v, order)
        safe = [i for i in range(len(order)) if first[i] >= self.steps]
        if 0 in safe:
            pick = 0
        elif safe:
            self.stats.vetoes += 1
            pick = min(
                safe, key=lambda i: (abs(targets[i] - self._intended), lanes[i] != current, i)
            )
        else:
            self.stats.vetoes += 1
            self.stats.all_unsafe += 1
            pick = max(range(len(order)), key=lambda i: (first[i], clearance[i], -i))
        action = order[pick]
        self._stopped_s = self._stopped_s + self.dt if v < STOPPED else 0.0
        go = order.index(FASTER)
        top = self.target_speeds.size - 1
        slow = self.progress and self._apply_speed(self._actual, action, v) < top
        if (
            (slow or self._stopped_s > self.config.max_wait_s)
            and action != FASTER
            and first[go] >= self.steps
        ):
            self.stats.move_offs += 1
            action, pick = FASTER, go
            self._intended = max(self._intended, targets[go])
        self._actual = self._apply_speed(self._actual, action, v)
        self._lane_id = int(lanes[pick][2])
        self.stats.decisions += 1
        self.stats.last = {
            "proposal": MANEUVERS[int(proposal)],
            "command": MANEUVERS[command],
            "action": MANEUVERS[action],
            "first_collision_step": {
                MANEUVERS[c]: int(f) for c, f in zip(order, first, strict=True)
            },
        }
        return int(action)

    # ------------------------------------------------------------------ features
    def clearances(self, table: np.ndarray, futures: np.ndarray | None) -> np.ndarray:
        """The check of the veto as an input (``plan_features`` policies): for each of the
        five maneuvers (:data:`~intent_decision.maneuvers.MANEUVERS` order), the time to its
        rollout's first predicted collision as a fraction of ``horizon_s``, ``(5,)``
        float32 in ``[0, 1]`` (1: none within the horizon). Arguments as in
        :meth:`choose`; the tracked lane is updated as there, the target speed only by
        :meth:`follow` (call it with the maneuver applied)."""
        table = np.asarray(table, dtype=np.float64)
        ego = table[0]
        v = float(np.hypot(ego[VX], ego[VY]))  # [m/s]
        current = self._track(ego[X : Y + 1].copy(), float(np.arctan2(ego[SIN], ego[COS])), v)
        order = list(range(len(MANEUVERS)))
        first, _, _, lanes = self._evaluate(table, futures, current, v, order)
        self._followed = (lanes, v)
        return (np.minimum(first, self.steps) / self.steps).astype(np.float32)

    def follow(self, action: int) -> None:
        """Track ``action`` as the maneuver applied after the last :meth:`clearances`
        (its target speed and lane, as :meth:`choose` tracks what it sends)."""
        lanes, v = self._followed
        self._actual = self._intended = self._apply_speed(self._actual, int(action), v)
        self._lane_id = int(lanes[int(action)][2])

    # ------------------------------------------------------------------ rollouts
    def _evaluate(
        self, table: np.ndarray, futures: np.ndarray | None, lane: tuple, v: float, order: list
    ) -> tuple[np.ndarray, np.ndarray, list[int], list[tuple]]:
        """First colliding step (``steps`` = none) and minimum clearance [m] per candidate
        of ``order``, with each candidate's target speed index and lane."""
        lanes = [self._lane_target(lane, a) for a in order]
        targets = [self._apply_speed(self._actual, a, v) for a in order]
        sv_xy, sv_h, relevant = self._sv_futures(table, futures)
        if not relevant.any() and self.box is None:
            return np.full(len(order), self.steps), np.full(len(order), np.inf), targets, lanes
        # candidates that drive the same rollout (a lane change where there is no lane is
        # IDLE) are rolled out and checked once
        keys = [
            (FASTER if a == FASTER else SLOWER if a == SLOWER else -1, t, ln)
            for a, t, ln in zip(order, targets, lanes, strict=True)
        ]
        unique = list(dict.fromkeys(keys))
        rep = [order[keys.index(k)] for k in unique]
        pos0, rep_lanes = table[0, X : Y + 1], [k[2] for k in unique]
        xy, hd = self._rollout(pos0, v, rep, rep_lanes)
        sv_xy, sv_h = sv_xy[relevant], sv_h[relevant]
        if relevant.any():
            d = sv_xy[None] - xy[:, None]  # (U, K, T, 2)
            gap = rectangle_gap(d, hd[:, None], sv_h[None]).min(axis=1)  # (U, T) [m]
        else:
            gap = np.full(xy.shape[:2], np.inf)
        hit = gap < self.config.margin
        if self.box is not None:  # standing in the junction counts as a collision
            hit = hit | self._stands_in_box(table[0, X : Y + 1], xy)
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), self.steps)
        back = [unique.index(k) for k in keys]
        return first[back], gap.min(axis=1)[back], targets, lanes

    def _stands_in_box(self, pos0: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """``(U, T)``: the ego of rollout ``u`` (positions ``xy`` ``(U, T, 2)`` from
        ``pos0``) stands still inside the junction's box at step ``t`` (below ``STOPPED``
        and not moving off)."""
        prev = np.concatenate([np.broadcast_to(pos0, (xy.shape[0], 1, 2)), xy[:, :-1]], axis=1)
        speed = np.hypot(*(xy - prev).transpose(2, 0, 1)) / self.dt  # (U, T) [m/s]
        rising = np.zeros_like(speed, dtype=bool)
        if speed.shape[1] > 1:
            rising[:, :-1] = speed[:, 1:] > speed[:, :-1] + 1e-6
            rising[:, -1] = rising[:, -2]
        inside = (np.abs(xy) < self.box).all(axis=-1)
        return inside & (speed < STOPPED) & ~rising

    def ego_rollout(self, table: np.ndarray, actions: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The ego's predicted positions ``(C, T, 2)`` [m] and headings ``(C, T)`` [rad]
        at ``dt, 2 dt, ...`` with each of ``actions`` held, from the tracked state (what
        the veto compares with the SVs' futures; leaves the tracking unchanged)."""
        table = np.asarray(table, dtype=np.float64)
        ego = table[0]
        v = float(np.hypot(ego[VX], ego[VY]))
        current = self._track(ego[X : Y + 1], float(np.arctan2(ego[SIN], ego[COS])), v)
        lanes = [self._lane_target(current, a) for a in actions]
        return self._rollout(ego[X : Y + 1], v, list(actions), lanes)

    def _rollout(
        self, pos0: np.ndarray, v: float, order: list, lanes: list
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ego's positions ``(C, T, 2)`` and headings ``(C, T)`` with each candidate of
        ``order`` held on its lane of ``lanes``."""
        dist = self._longitudinal(v, order)  # (C, T) distance travelled [m]
        t = self.dt * np.arange(1, self.steps + 1)  # [s]
        xy = np.empty((len(order), self.steps, 2))
        hd = np.empty((len(order), self.steps))
        decay = np.exp(-t / self.config.tau_lateral)
        for i, li in enumerate(lanes):
            s0, lat0 = self.route.local(li, pos0)
            p, h = self.route.path(li).at(s0 + dist[i])
            normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
            xy[i] = p + (lat0 * decay)[:, None] * normal
            hd[i] = h
        return xy, hd

    def _longitudinal(self, v0: float, order: list) -> np.ndarray:
        """Distance travelled ``(C, T)`` [m] with each candidate held, first-order speed.

        Plain float arithmetic (the numpy version of these few hundred scalar steps cost
        five times as much), once per distinct speed rule: FASTER, SLOWER, or a fixed
        target (IDLE and the lane changes)."""
        ts = [float(x) for x in self.target_speeds]
        n, lo, span = len(ts), ts[0], max(ts[-1] - ts[0], 1e-9)
        fdt, k_a = self.frame_dt, self.frame_dt / TAU_ACC
        rows: dict[tuple[int, int], list[float]] = {}
        out = np.empty((len(order), self.steps))
        for c, a in enumerate(order):
            rule = (
                1 if a == FASTER else -1 if a == SLOWER else 0,
                self._apply_speed(self._actual, a, v0),
            )
            if rule not in rows:
                step, fixed = rule
                v, dist, row = float(v0), 0.0, []
                for _ in range(self.steps):
                    if step:
                        idx = min(max(round((v - lo) / span * (n - 1)), 0), n - 1)
                        idx = min(max(idx + step, 0), n - 1)
                    else:
                        idx = fixed
                    target = ts[idx]
                    for _ in range(self.frames):
                        dist = dist + v * fdt
                        v = v + k_a * (target - v)
                    row.append(dist)
                rows[rule] = row
            out[c] = rows[rule]
        return out

    def _sv_futures(
        self, table: np.ndarray, futures: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The SV futures to clear: positions ``(K, T, 2)``, headings ``(K, T)`` and which
        count ``(K,)``, K futures of the N SVs (N or 2 N, more with ``cv_lanes: all``)."""
        svs = table[1:]
        n = svs.shape[0]
        pos = svs[:, X : Y + 1]
        vel = svs[:, VX : VY + 1]
        head0 = np.arctan2(svs[:, SIN], svs[:, COS])
        t = self.dt * np.arange(1, self.steps + 1)
        cv = pos[:, None, :] + t[None, :, None] * vel[:, None, :]
        mode = self.config.predictions
        decoded = None
        if futures is not None and mode != "cv":
            f = np.asarray(futures, dtype=np.float64)
            if f.shape[0] < n or f.shape[1] < self.steps:
                raise ValueError(
                    f"futures must be (>= {n}, >= {self.steps}, 2), got {tuple(f.shape)}"
                )
            decoded = f[:n, : self.steps]
        # the futures to clear, each with the SV it belongs to
        own = np.arange(n)
        if self.lanes is not None and (decoded is None or mode == "both"):  # cv is used
            cv_own, cv = self._along_lanes(svs, cv, decoded, t)
        else:
            cv_own = own
        if decoded is None:
            owner, xy = cv_own, cv
        elif mode == "both":
            owner, xy = np.concatenate([own, cv_own]), np.concatenate([decoded, cv])
        else:
            owner, xy = own, decoded
        pos, head0 = pos[owner], head0[owner]
        prev = np.concatenate([pos[:, None, :], xy[:, :-1]], axis=1)
        step = xy - prev
        moving = np.hypot(step[..., 0], step[..., 1]) > 0.05
        heading = np.where(moving, np.arctan2(step[..., 1], step[..., 0]), head0[:, None])
        # followers in the ego's lane: behind it, heading the same way
        ego = table[0]
        rel = svs[:, X : Y + 1] - ego[X : Y + 1]
        fwd = rel[:, 0] * ego[COS] + rel[:, 1] * ego[SIN]
        lat = -rel[:, 0] * ego[SIN] + rel[:, 1] * ego[COS]
        same_way = svs[:, COS] * ego[COS] + svs[:, SIN] * ego[SIN] > np.cos(np.radians(30))
        follower = (fwd < -LENGTH / 2) & (np.abs(lat) < WIDTH) & same_way
        relevant = (svs[:, PRESENCE] > 0.5) & ~follower
        return xy, heading, relevant[owner]

    def _along_lanes(
        self, svs: np.ndarray, cv: np.ndarray, decoded: np.ndarray | None, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``cv_lanes``: each present SV's futures at its speed along its lane's centre
        line: on the branch nearest its decoded future (else its straight-line one
        ``cv``), or on every branch (``all``); the straight line where the SV is on no
        lane. Returns the SV of each future ``(K,)`` and the futures ``(K, T, 2)`` [m]."""
        rows, lanes, starts, lats, speeds = [], [], [], [], []  # one per (SV, branch)
        plain = []  # SVs on no lane: the straight line
        for k in range(svs.shape[0]):
            row = svs[k]
            fits = []
            if row[PRESENCE] > 0.5:
                heading = float(np.arctan2(row[SIN], row[COS]))
                fits = self.lanes.lanes_of(int(row[ID]), row[X : Y + 1], heading)
            if not fits:
                plain.append(k)
            for index, s0, lat0 in fits:
                for b in self.lanes.branch_ids(index):
                    rows.append(k)
                    lanes.append(b)
                    starts.append(s0)
                    lats.append(lat0)
                    speeds.append(float(np.hypot(row[VX], row[VY])))
        if not rows:
            return np.arange(svs.shape[0]), cv
        rows_a = np.asarray(rows)
        s = np.asarray(starts)[:, None] + np.asarray(speeds)[:, None] * t[None]  # [m]
        p, h = self.lanes.positions(np.asarray(lanes), s)  # (P, T, 2), (P, T)
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        decay = np.exp(-t / self.config.tau_lateral)
        p = p + (np.asarray(lats)[:, None] * decay[None])[..., None] * normal
        if self.cv_lanes == "all":  # branches parting beyond the horizon: once
            end = np.round(p[:, -1] / 0.5).astype(np.int64) + 10**6  # [0.5 m] cells
            key = (rows_a * 10**7 + end[:, 0]) * 10**7 + end[:, 1]  # (SV, end cell)
            chosen = np.unique(key, return_index=True)[1]
        else:  # per SV, the branch nearest the reference
            reference = cv if decoded is None else decoded
            err = np.hypot(*(p - reference[rows_a]).transpose(2, 0, 1)).mean(axis=1)  # [m]
            order = np.lexsort((err, rows_a))  # by SV, then error
            first = np.ones(len(rows), dtype=bool)
            first[1:] = rows_a[order][1:] != rows_a[order][:-1]
            chosen = order[first]
        keep = np.zeros(len(rows), dtype=bool)
        keep[chosen] = True
        owner = np.concatenate([rows_a[keep], np.asarray(plain, dtype=np.int64)])
        return owner, np.concatenate([p[keep], cv[plain]])


def junction_box(network) -> float | None:
    """Half-size [m] of the square around the origin where the roads of an intersection
    meet (the ends of the lanes into the junction, highway-env's ``o*`` -> ``ir*`` nodes),
    or None for a road without one."""
    ends = [
        float(np.abs(lanes[0].position(lanes[0].length, 0.0)).max())
        for start, to in network.graph.items()
        for end, lanes in to.items()
        if start.startswith("o") and end.startswith("ir")
    ]
    return min(ends) if ends else None

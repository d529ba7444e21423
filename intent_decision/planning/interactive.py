"""An interactive planner: ego maneuver sequences against SVs that react, robust over
their route hypotheses (no simulator: only the vehicle table and the static map).

At every decision the planner

1. updates the SVs' route hypotheses (:class:`~.traffic.RouteBelief`: the branches of
   the lanes each SV may be on, with probabilities from the map prior and the SV's
   observed offset and heading),
2. forms joint hypotheses ("worlds", :func:`~.traffic.build_worlds`): every SV on its
   most likely branch (the default, ``hypotheses=False``: this world only), and with
   ``hypotheses=True`` for each SV each other hypothesis above ``p_min`` with the
   others on their most likely one; an SV whose branches do not part within the
   horizon counts once,
3. rolls out a set of ego maneuver *sequences* over ``horizon_s`` (a first maneuver held
   for ``k`` decisions, then a second one held to the end; FASTER / IDLE / SLOWER and
   the lane changes the road has) on the ego's model (highway-env's ``MDPVehicle``: the
   target speed steps with FASTER / SLOWER from the one nearest the current speed, the
   speed follows with a first-order lag ``TAU_ACC`` integrated at the simulation
   frequency, along the centre line of the target lane on the ego's route),
4. rolls the SVs out against each sequence in every world (:class:`~.traffic.ReactiveTraffic`:
   IDM behind the nearest vehicle ahead on their lane, the ego included, and the
   junction's right of way) and tests for collisions at every simulation frame
   (``frame_check``: positions interpolated between the 0.2 s steps, as highway-env
   tests at 15 Hz),
5. picks, lexicographically: no predicted collision (one world; with hypotheses and
   ``contingent``: safe in world 0 and, for every other world, some sequence agreeing
   with it until that world's SV has visibly taken its other route is safe there; else
   safe in every world); then the most progress (distance travelled plus
   ``terminal_speed_s`` times the final speed, within ``progress_tol``; contingent: the
   worst world's best continuation); then the policy's proposal as the first maneuver;
   then comfort (fewest target-speed changes). Where every sequence collides somewhere,
   the one whose first collision comes last (larger clearance on ties); contingent,
   where no sequence covers every world, the one leaving the least probability
   uncovered.

It sends the chosen sequence's first maneuver and tracks the ego's target speed and lane
from what it sends, as :class:`~.shield.PredictionShield` does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from intent_decision.features.vehicle_table import COS, SIN, VX, VY, X, Y
from intent_decision.maneuvers import FASTER, IDLE, MANEUVERS, SLOWER
from intent_decision.planning.collisions import CollisionTest
from intent_decision.planning.interactive_config import (
    CONFIG_BY_SCENARIO,
    InteractiveConfig,
    PlannerStats,
)
from intent_decision.planning.road_model import LENGTH, WIDTH, RoadModel
from intent_decision.planning.route import EgoRoute
from intent_decision.planning.route_belief import BeliefParams, RouteBelief, SVHypotheses
from intent_decision.planning.shield import STOPPED, TAU_ACC, junction_box
from intent_decision.planning.traffic import (
    EgoPlan,
    ReactiveTraffic,
    TrafficParams,
    World,
    build_worlds,
    rect_gap,
)
from intent_decision.scenarios import get_scenario

LANE_LEFT, LANE_RIGHT = 0, 2


@dataclass
class _Outlook:
    """What the SVs do against every candidate: ``C`` candidates, ``W`` worlds, ``N``
    SVs (those on no lane last, the same in every world)."""

    hit: np.ndarray
    """First step at which candidate ``c`` meets SV ``n`` in world ``w`` ``(C, W, N)``
    (``T``: never)."""
    gaps: list[Callable[[], np.ndarray]]
    """Each computes gaps ``(C, W, N', S)`` [m] at every sample (the SVs in parts): what
    :meth:`clearance` reads, only where it is asked for."""
    weight: np.ndarray
    """How much each world weighs in each SV's collision probability ``(W, N)``."""
    world: World | None
    """The joint hypotheses (None: no SV on a lane)."""
    sv_xy: np.ndarray | None
    """The SVs' rolled-out positions ``(C, W, N_lane, T, 2)`` [m]."""

    def clearance(self) -> np.ndarray:
        """Least gap to any SV ``(C, W)`` [m] (inf: no SV)."""
        out = np.full(self.hit.shape[:2], np.inf)
        for gaps in self.gaps:
            g = gaps()
            if g.size:
                out = np.minimum(out, g.min(axis=(2, 3)))
        return out


class InteractivePlanner:
    """See the module docstring.

    :param scenario: scenario name (road, target speeds, frequencies, destination).
    :param config: the planner's parameters.
    :param dt: decision period [s].
    """

    def __init__(
        self, scenario: str, config: InteractiveConfig | None = None, dt: float = 0.2
    ) -> None:
        sc = get_scenario(scenario)
        config = config if config is not None else InteractiveConfig.for_scenario(scenario)
        self.scenario, self.config = scenario, config
        self.dt = float(dt)  # [s]
        self.frames = max(1, round(self.dt * sc.simulation_frequency))
        self.frame_dt = self.dt / self.frames  # [s]
        self.steps = max(1, round(config.horizon_s / self.dt))
        self.target_speeds = np.asarray(sc.target_speeds, dtype=np.float64)  # [m/s]
        self.destination = sc.destination
        self.road = RoadModel(scenario)
        self.route = EgoRoute(scenario)
        params = config.traffic or TrafficParams.for_scenario(scenario)
        self.traffic = ReactiveTraffic(self.road, params, self.dt, self.steps)
        belief = BeliefParams(**{**config.belief.__dict__, "p_min": config.p_min})
        self.belief = RouteBelief(self.road, belief)
        self.multi_lane = any(
            len(lanes) > 1 for to in self.road.network.graph.values() for lanes in to.values()
        )
        self.sequences = self._sequences()
        self.box = junction_box(self.road.network) if config.keep_clear else None  # [m]
        frames = self.frames if config.frame_check else 1
        self.collide = CollisionTest(config.margin, self.steps, frames)
        self.stats = PlannerStats()
        self.reset()

    # ------------------------------------------------------------------ tracking
    def reset(self) -> None:
        """Forget the tracked target speed, lane and SVs (call at every episode start)."""
        self.route.reset()
        self.belief.reset()
        self._actual: int | None = None  # target speed index the ego drives to
        self._segment: tuple | None = None
        self._lane_id = 0
        self._k = 0  # decisions since the episode start
        self._sv_speed: dict[int, float] = {}  # [m/s] at the last decision
        self._sv_target: dict[int, float] = {}  # estimated IDM target speeds [m/s]

    def _speed_index(self, v: float) -> int:
        """Index of the target speed nearest ``v`` [m/s] (``MDPVehicle.speed_to_index``)."""
        ts = self.target_speeds
        n, lo = ts.size, float(ts[0])
        x = (float(v) - lo) / max(float(ts[-1]) - lo, 1e-9)
        return min(max(round(x * (n - 1)), 0), n - 1)

    def _apply_speed(self, index: int, action: int, v: float) -> int:
        """The target speed index after ``action`` at speed ``v`` (MDPVehicle)."""
        n = self.target_speeds.size
        if action == FASTER:
            return min(self._speed_index(v) + 1, n - 1)
        if action == SLOWER:
            return max(self._speed_index(v) - 1, 0)
        return int(index)

    def _track(self, pos: np.ndarray, heading: float, v: float) -> tuple:
        lane = self.route.lane_of(pos, heading)
        if self._actual is None:
            self._actual = self._speed_index(v)
        if lane[:2] != self._segment:
            self._segment, self._lane_id = lane[:2], int(lane[2])
        n_lanes = len(self.road.network.graph[lane[0]][lane[1]])
        self._lane_id = min(max(self._lane_id, 0), n_lanes - 1)
        return (*lane[:2], self._lane_id)

    # ------------------------------------------------------------------ candidates
    def _sequences(self) -> list[tuple[int, int, int]]:
        """``(first, hold, second)`` maneuver sequences (the first held ``hold``
        decisions), distinct ones only."""
        speeds = (FASTER, IDLE, SLOWER)
        firsts = speeds + ((LANE_LEFT, LANE_RIGHT) if self.multi_lane else ())
        out = [(m, self.steps, m) for m in speeds]
        for m in firsts:
            for k in self.config.holds:
                if k >= self.steps:
                    continue
                for m2 in speeds:
                    if m2 != m or m in (LANE_LEFT, LANE_RIGHT):
                        out.append((m, k, m2))
        if self.multi_lane:
            out += [(m, self.steps, IDLE) for m in (LANE_LEFT, LANE_RIGHT)]
        return list(dict.fromkeys(out))

    def _speed_profiles(self, v: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every sequence's target speed index at each step, distance travelled [m] and
        speed [m/s] at each step's end, ``(S, T)`` each, from speed ``v`` [m/s] and the
        tracked target speed (MDPVehicle: FASTER / SLOWER step the target from the one
        nearest the current speed; the speed follows with lag ``TAU_ACC`` per frame)."""
        seqs = np.array(self.sequences)  # (S, 3): first, hold, second
        ts = self.target_speeds
        n, lo = ts.size, float(ts[0])
        span = max(float(ts[-1]) - lo, 1e-9)
        k_a = self.frame_dt / TAU_ACC
        idx = np.full(len(seqs), int(self._actual))
        vv = np.full(len(seqs), float(v))
        d = np.zeros(len(seqs))
        targets, dist, speed = (np.empty((len(seqs), self.steps)) for _ in range(3))
        for j in range(self.steps):
            m = np.where(j < seqs[:, 1], seqs[:, 0], seqs[:, 2])
            near = np.clip(np.rint((vv - lo) / span * (n - 1)), 0, n - 1).astype(np.int64)
            idx = np.where(m == FASTER, np.minimum(near + 1, n - 1), idx)
            idx = np.where(m == SLOWER, np.maximum(near - 1, 0), idx)
            targets[:, j] = idx
            for _ in range(self.frames):
                d = d + vv * self.frame_dt
                vv = vv + k_a * (ts[idx] - vv)
            dist[:, j], speed[:, j] = d, vv
        return targets.astype(np.int64), dist, speed

    def _ego_plans(
        self, table: np.ndarray, lane: tuple, v: float
    ) -> tuple[EgoPlan, list[int], list[tuple], np.ndarray]:
        """The rollouts of every distinct sequence: the plan, each sequence's row in it,
        each row's target lane, and each row's number of target-speed changes."""
        pos = table[0, X : Y + 1]
        seq_targets, seq_dist, seq_speed = self._speed_profiles(v)  # (S, T) each
        rows: dict[tuple, int] = {}
        back, lanes, dist, speed, changes = [], [], [], [], []
        for i, (first, _, _) in enumerate(self.sequences):
            target_lane = lane
            if first in (LANE_LEFT, LANE_RIGHT):
                other = self.route.neighbour(lane, -1 if first == LANE_LEFT else 1)
                target_lane = other if other is not None else lane
            targets = [int(x) for x in seq_targets[i]]
            key = (target_lane, tuple(targets))
            if key not in rows:
                rows[key] = len(lanes)
                lanes.append(target_lane)
                dist.append(seq_dist[i])
                speed.append(seq_speed[i])
                changes.append(int(np.count_nonzero(np.diff([self._actual, *targets]))))
            back.append(rows[key])
        keys = sorted(rows, key=rows.get)
        tg = np.array([k[1] for k in keys])  # (C, T) target speed indices
        same = (tg[:, None] == tg[None]).astype(np.int64)
        prefix = np.cumprod(same, axis=-1).sum(axis=-1)  # leading equal decisions
        lane_eq = np.array([[a[0] == b[0] for b in keys] for a in keys])
        self._prefix = np.where(lane_eq, prefix, 0)  # (C, C)
        dist_a, speed_a = np.asarray(dist), np.asarray(speed)  # (C, T)
        t = self.dt * np.arange(1, self.steps + 1)
        decay = np.exp(-t / self.config.tau_lateral)
        c_n = len(lanes)
        xy, hd, s = (
            np.empty((c_n, self.steps, 2)),
            np.empty((c_n, self.steps)),
            np.empty((c_n, self.steps)),
        )
        branch = np.empty(c_n, dtype=np.int64)
        psi0 = float(np.arctan2(table[0, SIN], table[0, COS]))  # [rad]
        for i, ln in enumerate(lanes):
            lid = self.road.index[ln]
            b = self.road.route(lid, self.destination)
            s0, lat0 = self.road.local(np.array(lid), pos)
            s[i] = float(s0) + dist_a[i]
            p, h = self.road.positions(np.full(self.steps, b), s[i])
            xy[i] = p + (float(lat0) * decay)[:, None] * np.stack([-np.sin(h), np.cos(h)], -1)
            h0 = float(self.road.positions(np.array(b), np.array(float(s0)))[1])
            hd[i] = h + ((psi0 - h0 + np.pi) % (2 * np.pi) - np.pi) * decay
            branch[i] = b
        plan = EgoPlan(xy=xy, heading=hd, speed=speed_a, branch=branch, s=s)
        return plan, back, lanes, np.asarray(changes)

    # ------------------------------------------------------------------ decision
    def _collapse(self, hyps: list[SVHypotheses]) -> list[SVHypotheses]:
        """Hypotheses of an SV whose branches all start on one lane and part beyond what
        it can reach in the horizon count as one (they predict the same)."""
        out = []
        horizon = self.steps * self.dt
        for h in hyps:
            if len(h.branches) > 1:
                firsts = {self.road.branch_list[b].lanes[0] for b in h.branches}
                if len(firsts) == 1:
                    lid = next(iter(firsts))
                    reach = max(h.speed, 10.0) * horizon + self.config.reach_slack
                    if float(h.s0[0]) + reach < float(self.road.length[lid]):
                        h = SVHypotheses(
                            h.row, h.vid, h.branches[:1], np.ones(1), h.s0[:1], h.lat0[:1], h.speed
                        )
            out.append(h)
        return out

    def choose(self, table: np.ndarray, proposal: int) -> int:
        """The maneuver to send for vehicle table ``table`` ``(1+N, 8)`` when the policy
        proposes ``proposal``; updates the tracked target speed and lane."""
        started = time.perf_counter()
        table = np.asarray(table, dtype=np.float64)
        ego = table[0]
        pos = ego[X : Y + 1].copy()
        v = float(np.hypot(ego[VX], ego[VY]))  # [m/s]
        psi0 = float(np.arctan2(ego[SIN], ego[COS]))  # [rad]
        lane = self._track(pos, psi0, v)
        plan, back, lanes, changes = self._ego_plans(table, lane, v)
        outlook = self._predict(table, plan, pos, psi0)
        pick, fallback, n_safe, first_hit = self._pick(plan, back, changes, outlook, proposal)
        action = int(self.sequences[pick][0])
        self._actual = self._apply_speed(self._actual, action, v)
        self._lane_id = int(lanes[back[pick]][2])
        n_worlds = 0 if outlook.world is None else int(outlook.world.branch.shape[0])
        self.stats.decisions += 1
        self.stats.overrides += int(action != int(proposal))
        self.stats.worlds += n_worlds
        self.stats.all_unsafe += int(fallback == "unsafe")
        self.stats.uncovered += int(fallback == "risk")
        self.stats.last = {
            "proposal": MANEUVERS[int(proposal)],
            "action": MANEUVERS[action],
            "sequence": tuple(self.sequences[pick]),
            "safe": n_safe,
            "worlds": n_worlds,
            "first_collision_step": first_hit,
            "fallback": fallback,
        }
        self._k += 1
        self.stats.latency_s.append(time.perf_counter() - started)
        return action

    def _predict(self, table: np.ndarray, plan: EgoPlan, pos: np.ndarray, psi0: float) -> _Outlook:
        """Roll the SVs out against every candidate in every world and find, per
        candidate, world and SV, the first step at which they meet."""
        cfg = self.config
        hyps, off_map = self.belief.update(table)
        hyps = self._collapse(hyps)
        if cfg.hypotheses and cfg.prune_distance is not None:
            hyps = self._prune(hyps, plan)
        c_n = plan.xy.shape[0]
        e_xy, e_h = self.collide.frames_at(
            np.broadcast_to(pos, (c_n, 2)), plan.xy, np.full(c_n, psi0), plan.heading
        )
        hit = np.full((c_n, 1, 0), self.steps, dtype=np.int64)
        parts: list[Callable[[], np.ndarray]] = []
        weight = np.ones((1, 0))
        world, sv_xy = None, None
        if hyps:
            world = build_worlds(hyps, cfg.hypotheses, cfg.max_worlds)
            if cfg.yield_state:
                world.yielding0 = self._yielding(hyps)
            if cfg.estimate_targets:
                world.v_target = self._targets(hyps)
            self._sv_speed = {h.vid: h.speed for h in hyps}
            sv_xy, sv_h, _ = self.traffic.rollout(plan, world, cfg.reactive, self._checks())
            rows = table[[h.row for h in hyps]]
            x0 = np.broadcast_to(rows[:, X : Y + 1], (*sv_xy.shape[:3], 2))
            h0 = np.broadcast_to(np.arctan2(rows[:, SIN], rows[:, COS]), sv_xy.shape[:3])
            ego = (np.broadcast_to(pos, (c_n, 2)), plan.xy, np.full(c_n, psi0), plan.heading)
            hit = self.collide.hits(ego, (x0, sv_xy, h0, sv_h))
            parts.append(lambda: self.collide.gaps(ego, (x0, sv_xy, h0, sv_h)))
            weight = self._world_weights(world, hyps)
        if off_map:  # SVs on no lane: constant velocity, no reaction, in every world
            e_xy, e_h = self.collide.frames_at(
                np.broadcast_to(pos, (c_n, 2)), plan.xy, np.full(c_n, psi0), plan.heading
            )
            rows = table[off_map]
            n_s = e_xy.shape[1]  # samples: steps, or steps x frames
            t = (self.dt * self.steps / n_s) * np.arange(1, n_s + 1)
            cv = rows[:, None, X : Y + 1] + t[None, :, None] * rows[:, None, VX : VY + 1]
            h = np.arctan2(rows[:, SIN], rows[:, COS])[:, None]
            gaps = rect_gap(
                cv[None] - e_xy[:, None], e_h[:, None], h[None], LENGTH, WIDTH, LENGTH, WIDTH
            )
            hit_o = self.collide.first_hit(gaps[:, None])
            w_n = hit.shape[1]
            hit = np.concatenate([hit, np.broadcast_to(hit_o, (c_n, w_n, len(off_map)))], axis=2)
            parts.append(lambda: np.broadcast_to(gaps[:, None], (c_n, w_n, *gaps.shape[1:])))
            w_o = np.zeros((w_n, len(off_map)))
            w_o[0] = 1.0
            weight = np.concatenate([weight, w_o], axis=1)
        return _Outlook(hit=hit, gaps=parts, weight=weight, world=world, sv_xy=sv_xy)

    def _prune(self, hyps: list[SVHypotheses], plan: EgoPlan) -> list[SVHypotheses]:
        """Each SV's hypotheses without the other routes that cannot bring it near the
        ego (:attr:`InteractiveConfig.prune_distance`); probabilities are kept as they
        are (the dropped mass counts as safe)."""
        horizon = self.steps * self.dt  # [s]
        ego = plan.xy.reshape(-1, 2)[:: max(1, plan.xy.shape[1] // 10)]  # (P, 2) [m]
        reach = np.linspace(0.0, 1.0, 25)
        out = []
        for h in hyps:
            if len(h.branches) < 2:
                out.append(h)
                continue
            keep = [0]
            fastest = max(h.speed, self.traffic.params.target_speed_min)
            limit = float(self.road.speed_limit[self.road.branch_list[h.branches[0]].lanes[0]])
            span = max(fastest, limit if np.isfinite(limit) else fastest) * horizon + LENGTH
            for k in range(1, len(h.branches)):
                xy, _ = self.road.positions(
                    np.full(reach.size, h.branches[k]), h.s0[k] + reach * span
                )
                d = np.linalg.norm(xy[:, None] - ego[None], axis=-1).min()
                if d <= self.config.prune_distance:
                    keep.append(k)
            if len(keep) < len(h.branches):
                idx = np.array(keep)
                h = SVHypotheses(
                    h.row,
                    h.vid,
                    [h.branches[k] for k in keep],
                    h.probs[idx],
                    h.s0[idx],
                    h.lat0[idx],
                    h.speed,
                )
            out.append(h)
        return out

    @staticmethod
    def _world_weights(world: World, hyps: list[SVHypotheses]) -> np.ndarray:
        """``(W, N)``: for each SV, the probability of each world that bears on it (world
        0 with its most likely route, and the worlds that put it on another route); 0
        elsewhere. A hypothesis without a world (pruned, or beyond ``max_worlds``)
        counts as safe."""
        w_n, n = world.branch.shape
        weight = np.zeros((w_n, n))
        weight[0] = [h.probs[0] for h in hyps]
        for w in range(1, w_n):
            dev = np.flatnonzero(world.branch[w] != world.branch[0])
            if dev.size:
                weight[w, dev[0]] = world.prob[w]
        return weight

    def _pick(
        self,
        plan: EgoPlan,
        back: list[int],
        changes: np.ndarray,
        outlook: _Outlook,
        proposal: int,
    ) -> tuple[int, str, int, int]:
        """The sequence to follow (lexicographic, see the module docstring), the fallback
        taken (``""``, ``"risk"`` or ``"unsafe"``), how many sequences were acceptable, and
        the chosen one's first predicted collision step."""
        cfg, t_n = self.config, self.steps
        hit_cw = outlook.hit.min(axis=2, initial=t_n)  # (C, W)
        box_t = np.full(plan.xy.shape[0], t_n)  # first step standing in the junction
        if self.box is not None:
            stands = self._stands_in_box(plan)
            box_t = np.where(stands.any(axis=1), stands.argmax(axis=1), t_n)
        progress = plan.s[:, -1] - plan.s[:, 0] + cfg.terminal_speed_s * plan.speed[:, -1]
        prog = progress[back]
        firsts = np.array([s[0] for s in self.sequences])
        seq_hit, seq_box = hit_cw.min(axis=1)[back], box_t[back]
        several = hit_cw.shape[1] > 1
        risk = np.zeros(len(back))
        fallback_ok = np.zeros(len(back), dtype=bool)
        if cfg.risk_budget is not None:
            r_n = (outlook.weight[None] * (outlook.hit < t_n)).sum(axis=1)  # (C, N)
            p_hit = 1.0 - np.prod(1.0 - np.clip(r_n, 0.0, 1.0), axis=1)
            risk = p_hit[back] + (seq_box < t_n)
            safe, score = risk <= cfg.risk_budget, prog
            fallback_ok = np.ones(len(back), dtype=bool)
        elif cfg.contingent and several:
            ok_cw = (hit_cw >= t_n) & (box_t >= t_n)[:, None]  # (C, W)
            commit = self._commit(outlook.world, outlook.sv_xy)  # (C, W)
            cover = (self._prefix[:, :, None] >= commit[:, None, :]) & ok_cw[None]  # (C, C', W)
            covered = cover.any(axis=1)  # (C, W)
            value = np.where(cover, progress[None, :, None], -np.inf).max(axis=1).min(axis=1)
            safe = (ok_cw[:, 0] & covered.all(axis=1))[back]
            risk = ((~covered[:, 1:]) * outlook.world.prob[1:]).sum(axis=1)[back]
            score, fallback_ok = value[back], ok_cw[:, 0][back]
        else:
            safe, score = (seq_hit >= t_n) & (seq_box >= t_n), prog
        if safe.any():
            best = score[safe].max()
            near = np.flatnonzero(safe & (score >= best - cfg.progress_tol))
            pick = min(near, key=lambda i: (firsts[i] != proposal, changes[back[i]], -score[i], i))
            fallback = ""
        elif fallback_ok.any():  # the least probability left uncovered
            cand = np.flatnonzero(fallback_ok)
            pick = min(cand, key=lambda i: (risk[i], firsts[i] != proposal, -prog[i], i))
            fallback = "risk"
        else:
            clearance = outlook.clearance().min(axis=1)
            pick = max(
                range(len(self.sequences)),
                key=lambda i: (
                    seq_hit[i],
                    seq_box[i],
                    clearance[back[i]],
                    prog[i],
                    firsts[i] == proposal,
                ),
            )
            fallback = "unsafe"
        return int(pick), fallback, int(safe.sum()), int(seq_hit[pick])

    def _stands_in_box(self, plan: EgoPlan) -> np.ndarray:
        """``(C, T)``: the ego of rollout ``c`` stands still inside the junction's box at
        step ``t`` (below ``STOPPED`` and not speeding up)."""
        speed = plan.speed
        rising = np.zeros_like(speed, dtype=bool)
        rising[:, :-1] = speed[:, 1:] > speed[:, :-1] + 1e-6
        rising[:, -1] = rising[:, -2] if speed.shape[1] > 1 else False
        inside = (np.abs(plan.xy) < self.box).all(axis=-1)
        return inside & (speed < STOPPED) & ~rising

    def _yielding(self, hyps: list[SVHypotheses]) -> np.ndarray:
        """``(N,)``: SVs taken to be yielding now: standing (below ``STOPPED``) or braking
        harder than IDM's comfort since the last decision (highway-env's yielding SVs
        brake at ``ACC_MAX`` = 6 m/s2 until the next check)."""
        out = np.zeros(len(hyps), dtype=bool)
        for i, h in enumerate(hyps):
            prev = self._sv_speed.get(h.vid)
            braking = prev is not None and (prev - h.speed) / self.dt > self.config.yield_decel
            out[i] = h.speed < STOPPED or braking
        return out

    def _targets(self, hyps: list[SVHypotheses]) -> np.ndarray:
        """Each SV's IDM target speed [m/s] from its observed acceleration since the last
        decision: inverting IDM's free-road law ``a = a_max (1 - (v / v0)^delta)``; kept
        at the largest estimate per SV (an SV's target only changes when it is released
        from yielding, to the lane's limit, which the rollout clips to)."""
        p = self.traffic.params
        out = np.empty(len(hyps))
        for i, h in enumerate(hyps):
            prev = self._sv_speed.get(h.vid)
            est = self._sv_target.get(h.vid, h.speed)
            if prev is not None:
                acc = (h.speed - prev) / self.dt  # [m/s2]
                if acc > self.config.target_acc_min:
                    ratio = 1.0 - min(acc / p.comfort_acc_max, 0.95)
                    est = max(est, h.speed / ratio ** (1.0 / p.delta))
            self._sv_target[h.vid] = est
            out[i] = est
        return out

    def _checks(self) -> set[int] | None:
        """The rollout steps at which the right of way is checked, from the decision count
        (highway-env's ``RegulatedRoad`` checks every ``int(15 / 2)`` = 7 frames, counted
        from the road's creation; the intersection's reset runs ``regulation_offset``
        frames before the first decision); None: :class:`TrafficParams`' fixed phase."""
        off = self.config.regulation_offset
        if off is None or not self.traffic.params.regulated:
            return None
        period = max(1, round(self.traffic.params.regulation_period / self.frame_dt))
        f0 = int(off) + self.frames * self._k
        frames = np.arange(1, self.frames * self.steps + 1)
        hits = frames[(f0 + frames) % period == 0]
        # braking starts the frame after the check: the step containing that frame
        return {int(m // self.frames) for m in hits if m // self.frames < self.steps}

    def _commit(self, world, sv_xy: np.ndarray) -> np.ndarray:
        """``(C, W)``: for how many decisions a plan for world ``w`` must agree with the
        plan for world 0 under candidate ``c``: until the SV that world ``w`` puts on
        another branch is ``part_distance`` away from where world 0 has it, plus
        ``reveal_delay`` decisions to see it (world 0 itself: the whole horizon)."""
        cfg, t_n = self.config, self.steps
        c_n, w_n = sv_xy.shape[:2]
        out = np.full((c_n, w_n), t_n)
        for w in range(1, w_n):
            dev = np.flatnonzero(world.branch[w] != world.branch[0])
            if dev.size == 0:
                continue
            sep = np.linalg.norm(sv_xy[:, w, dev] - sv_xy[:, 0, dev], axis=-1).max(axis=1)
            parted = sep > cfg.part_distance  # (C, T)
            tau = np.where(parted.any(axis=1), parted.argmax(axis=1), t_n)
            out[:, w] = np.minimum(tau + 1 + cfg.reveal_delay, t_n)
        return out


class InteractivePolicy:
    """A proposer (any policy with ``act``; ``applied`` is called where it has one, or
    None: IDLE) with the :class:`InteractivePlanner` choosing what is sent."""

    def __init__(
        self, scenario: str, proposer=None, config: InteractiveConfig | None = None
    ) -> None:
        self.proposer = proposer
        self.planner = InteractivePlanner(scenario, config)
        base = getattr(proposer, "name", "idle") if proposer is not None else "idle"
        self.name = f"{base}_interactive"

    def reset(self, seed: int | None = None) -> None:
        if self.proposer is not None:
            self.proposer.reset(seed)
        self.planner.reset()

    def act(self, table: np.ndarray) -> int:
        proposal = int(self.proposer.act(table)) if self.proposer is not None else IDLE
        action = self.planner.choose(table, proposal)
        applied = getattr(self.proposer, "applied", None)
        if applied is not None:
            applied(action)
        return action


__all__ = [
    "CONFIG_BY_SCENARIO",
    "InteractiveConfig",
    "InteractivePlanner",
    "InteractivePolicy",
    "PlannerStats",
]

"""What the surrounding vehicles (SVs) may do, and how they answer the ego: a traffic model
built from the static map only (no simulator, no true routes, no true futures).

Three parts, used by :class:`~intent_decision.planning.interactive.InteractivePlanner`
(the first two in modules of their own):

* :class:`~.road_model.RoadModel` -- the road from the scenario's static road network: every lane as
  arrays (geometry, width, length, right-of-way ``priority``), where each lane leads
  (:meth:`~.road_model.RoadModel.branches`: every sequence of lanes continuing it, straight on or
  turning, as a :class:`~.road_model.Branch` with its centre line), the ego's own route, and
  vectorised lane-local coordinates.
* :class:`~.route_belief.RouteBelief` -- route hypotheses per SV: the branches reachable from the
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
from dataclasses import dataclass

import numpy as np

from intent_decision.planning.road_model import LENGTH, WIDTH, RoadModel
from intent_decision.planning.route_belief import SVHypotheses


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
    sv_leaders: bool = True
    """IDM behind the SVs ahead on an SV's lane too (False: behind the ego only)."""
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
            return self._constant_speed(world, c_n)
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
        ego_xy0 = ego.xy[:, 0] - ego.speed[:, 0, None] * self.dt * np.stack(
            [np.cos(ego.heading[:, 0]), np.sin(ego.heading[:, 0])], axis=-1
        )
        # the ego at the start of each step, and its lane-local coordinates on every lane
        e_xys = np.concatenate([ego_xy0[:, None], ego.xy[:, :-1]], axis=1)  # (C, T, 2)
        e_hs = np.concatenate([ego.heading[:, :1], ego.heading[:, :-1]], axis=1)
        e_vs = np.concatenate([ego.speed[:, :1], ego.speed[:, :-1]], axis=1)
        # (on the lanes of the SVs' branches only: column slot[lane] of e_local)
        lanes = np.unique(road.tables()[6][bid])
        slot = np.zeros(road.length.size, dtype=np.int64)
        slot[lanes] = np.arange(lanes.size)
        e_local = road.local(lanes, e_xys[:, :, None, :])  # (C, T, lanes)
        xy, hd = road.positions(bid, s)
        xy = xy + self._offset(world.lat0, hd)
        rows = np.arange(c_n)[:, None, None]
        for j in range(t_n):
            lane, s_l, seg = road.lane_at(bid, s)  # (C, W, N)
            # (xy, hd: where the SVs are at the start of this step)
            e_xy, e_h, e_v = e_xys[:, j], e_hs[:, j], e_vs[:, j]
            if j in checks:
                y_now = self._regulate(ego, j, xy, hd, s, v, bid, lane, e_xy, e_h, e_v)
                released = yielding & ~y_now
                target = np.where(released, limit, target)
                yielding = y_now
                ever |= y_now
            e_loc = (e_local[0][rows, j, slot[lane]], e_local[1][rows, j, slot[lane]])
            gap, lead_v = self._leader(lane, s_l, seg, hd, v, bid, e_loc, e_h, e_v)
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

    def _constant_speed(self, world: World, c_n: int) -> tuple[np.ndarray, ...]:
        """:meth:`rollout` without reactions: every SV at its speed along its branch."""
        w_n, n_n = world.branch.shape
        decay = np.exp(-self.t / self.params.tau_lateral)  # (T,)
        s = world.s0[..., None] + world.v0[None, :, None] * self.t  # (W, N, T)
        xy, hd = self.road.positions(world.branch[..., None], s)
        xy = xy + self._offset(world.lat0[..., None] * decay, hd)
        shape = (c_n, w_n, n_n, self.steps)
        return (
            np.broadcast_to(xy, (c_n, *xy.shape)),
            np.broadcast_to(hd, shape),
            np.zeros(shape[:3], dtype=bool),
        )

    def _leader(
        self,
        lane: np.ndarray,
        s_l: np.ndarray,
        seg: np.ndarray,
        hd: np.ndarray,
        v: np.ndarray,
        bid: np.ndarray,
        e_local: tuple[np.ndarray, np.ndarray],
        e_h: np.ndarray,
        e_v: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each SV's gap to its leader [m] (inf: none) and the leader's speed along its
        lane [m/s], ``(C, W, N)``: the nearest of the ego (on the SV's lane, ahead of it)
        and the SVs on its lane or the first metres of the next one ahead of it.
        ``e_local``: the ego's arc length along and offset from each SV's lane [m]."""
        p, road = self.params, self.road
        shape, n_n = lane.shape, lane.shape[-1]
        eye = np.eye(n_n, dtype=bool)
        # leaders: the ego on this SV's lane ahead of it ...
        e_s, e_lat = e_local
        on = (
            (np.abs(e_lat) <= road.width[lane] / 2 + p.on_lane_margin)
            & (e_s >= -p.lane_extension)
            & (e_s < road.length[lane] + p.lane_extension)
            & (e_s >= s_l)
        )
        gap = np.where(on, e_s - s_l, np.inf)
        lead_v = e_v[:, None, None] * np.cos(e_h[:, None, None] - hd)
        # ... or an SV on its lane (or the first metres of the next) ahead of it
        if n_n > 1 and p.sv_leaders:
            lanes_pad = road.tables()[6]
            nxt = lanes_pad[
                np.broadcast_to(bid, shape), np.minimum(seg + 1, RoadModel.MAX_LANES - 1)
            ]
            same = (lane[..., None, :] == lane[..., :, None]) & ~eye
            d_sv = np.where(same, s_l[..., None, :] - s_l[..., :, None], np.inf)
            d_sv = np.where(d_sv >= 0, d_sv, np.inf)
            follow = (lane[..., None, :] == nxt[..., :, None]) & (
                s_l[..., None, :] < p.lane_extension
            )
            d_nx = road.length[lane][..., :, None] - s_l[..., :, None] + s_l[..., None, :]
            d_sv = np.minimum(d_sv, np.where(follow & ~eye, d_nx, np.inf))
            k = d_sv.argmin(axis=-1)
            g_sv = d_sv.min(axis=-1)
            closer = g_sv < gap
            gap = np.where(closer, g_sv, gap)
            lead_v = np.where(closer, np.take_along_axis(v, k, -1), lead_v)
        return gap, lead_v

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

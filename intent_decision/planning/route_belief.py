"""Route hypotheses per surrounding vehicle (SV): the branches reachable from the lane(s)
the SV may be on (tracked by id with :class:`~.route.LaneMap`), with a probability each:
a uniform map prior over the branches (or per-kind weights), carried from one decision to
the next and updated by the SV's observed lateral offset and heading with respect to each
branch's centre line (a branch whose lane the SV has visibly left gets 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.planning.road_model import RoadModel
from intent_decision.planning.route import LaneMap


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

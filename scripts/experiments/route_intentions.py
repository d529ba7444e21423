"""Route intentions and SV models on the intersections: how well is each SV's route known,
and how well are its next 3 s predicted, from what the vehicle table and the map show?

Drives episodes with the interactive planner (proposer ``idle``) and records, per decision
and per SV on a lane:

* the SV's true route kind (``left`` / ``straight`` / ``right``: the simulator's route,
  read for scoring only) and its time to its branch point (where its approach lane ends
  and the junction's lanes part; negative once past it) [s];
* route probabilities per kind from three sources: the **map prior** (uniform over the
  branches reachable from the lanes the SV may be on), the planner's **kinematic belief**
  (:class:`~intent_decision.planning.route_belief.RouteBelief`: the map prior times the
  likelihood of the SV's lateral offset and heading, carried over decisions), and a
  **learned route head** on the spectrum attention net's intentions (a softmax layer on
  the intention tensor ``P`` of a trained checkpoint, masked to the kinds the map still
  allows; trained here on episodes of the training seed range, on frozen intentions);
* its position 1, 2 and 3 s later, and what four SV models predicted for those times:
  constant velocity, the checkpoint's trajectory decoder, and the planner's rule-based
  reactive model (:class:`~intent_decision.planning.traffic.ReactiveTraffic`) rolled out
  against the ego's *actual* next 3 s, on its most likely route (as the planner uses it)
  and, privileged, on its true route; plus the same on the most likely route without
  reactions.

Usage::

    python scripts/experiments/route_intentions.py --scenario intersection_v0 \\
        --checkpoint checkpoints/intersection_v0/ours_plan_seed1.pt \\
        [--train-episodes 150] [--episodes 100] [--seed 900100] --out report.json

Training episodes use seeds of the training range (``training_episode_seeds(7, 0, n)``,
never evaluated anywhere), the report's episodes validation seeds (``--seed``, Table II's
seeds refused).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import simulator_vehicles, true_branch

from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.models.agent import IntentAgent, fit_rows
from intent_decision.planning.interactive import InteractiveConfig, InteractivePolicy
from intent_decision.planning.route_belief import BeliefParams, RouteBelief
from intent_decision.planning.traffic import EgoPlan, ReactiveTraffic, World, build_worlds
from intent_decision.scenarios import make_env
from intent_decision.seeding import check_validation_seeds, training_episode_seeds

KINDS = ("left", "straight", "right")
HORIZONS = (1.0, 2.0, 3.0)  # [s]
BINS = (-np.inf, -1.0, 0.0, 1.0, 2.0, 4.0, np.inf)  # time to the branch point [s]
MODELS = (
    "cv",
    "decoder",
    "reactive_ml",
    "reactive_true",
    "nonreactive_ml",
    "nonreactive_true",
    "reactive_ml_no_right_of_way",
    "reactive_ml_observed_speed",
    "reactive_true_without_ego",
    "reactive_true_no_right_of_way",
    "reactive_true_15hz",
    "reactive_true_yields_only",
    "reactive_true_no_gap_term",
    "reactive_true_ego_leader_observed",
    "reactive_ml_ego_leader_observed",
)


@dataclass
class Samples:
    """Per (decision, SV) records of one set of episodes."""

    kind: list[int] = field(default_factory=list)
    ttb: list[float] = field(default_factory=list)  # [s]
    allowed: list[np.ndarray] = field(default_factory=list)  # (3,) kinds the map allows
    prior: list[np.ndarray] = field(default_factory=list)  # (3,)
    belief: list[np.ndarray] = field(default_factory=list)  # (3,)
    intentions: list[np.ndarray] = field(default_factory=list)  # (D,)
    errors: dict[str, list[list[float]]] = field(
        default_factory=lambda: {m: [] for m in MODELS}
    )  # per model: rows of errors at HORIZONS [m]

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "kind": np.asarray(self.kind, dtype=np.int64),
            "ttb": np.asarray(self.ttb),
            "allowed": np.asarray(self.allowed, dtype=bool).reshape(-1, 3),
            "prior": np.asarray(self.prior).reshape(-1, 3),
            "belief": np.asarray(self.belief).reshape(-1, 3),
            "intentions": np.asarray(self.intentions, dtype=np.float32),
        }


def kind_probs(belief: RouteBelief, hyps) -> dict[int, np.ndarray]:
    """Per SV id: probability per route kind (sum over its branches of each kind)."""
    out = {}
    for h in hyps:
        p = np.zeros(3)
        for b, q in zip(h.branches, h.probs, strict=True):
            p[KINDS.index(belief.kind(b))] += q
        out[h.vid] = p / max(p.sum(), 1e-12)
    return out


def truth_of(env, road, belief: RouteBelief, hyps_map) -> dict[int, tuple[int, float, int]]:
    """Per SV id on the map: (true kind, time to branch point [s], true branch id)."""
    by_id = simulator_vehicles(env)
    out = {}
    for h in hyps_map:
        v = by_id.get(h.vid)
        k = true_branch(road, h.branches, v)
        if k is None:
            continue
        a, _, _ = v.lane_index
        s = float(v.lane.local_coordinates(v.position)[0])
        if a.startswith("o"):
            d = float(v.lane.length) - s
        elif a.startswith("ir"):
            d = -s
        else:
            continue  # on its exit: the route is known to everyone
        ttb = d / max(float(v.speed), 1.0)
        out[h.vid] = (KINDS.index(belief.kind(h.branches[k])), ttb, h.branches[k])
    return out


def reactive_errors(traffic: ReactiveTraffic, planner, steps: list[dict], k_h: list[int]) -> None:
    """Rule-based model errors (filled into each step's ``pred``) against the ego's actual
    future: most likely and true routes, with and without reactions, and two variants on
    the most likely route (no right of way; IDM target speed = the observed speed)."""
    road, t_n = planner.road, traffic.steps
    params = traffic.params
    variants = {
        "reactive_ml_no_right_of_way": ReactiveTraffic(
            road, dataclasses.replace(params, regulated=False), traffic.dt, t_n
        ),
        "reactive_ml_observed_speed": ReactiveTraffic(
            road, dataclasses.replace(params, target_speed_min=0.0), traffic.dt, t_n
        ),
        "reactive_15hz": ReactiveTraffic(road, params, traffic.dt / 3, 3 * t_n),
        "reactive_true_yields_only": ReactiveTraffic(
            road, dataclasses.replace(params, comfort_acc_max=1e-6), traffic.dt, t_n
        ),
        "reactive_true_no_gap_term": ReactiveTraffic(
            road, dataclasses.replace(params, distance_wanted=0.0, time_wanted=0.0), traffic.dt, t_n
        ),
    }
    ego_leader = dataclasses.replace(params, target_speed_min=0.0, sv_leaders=False)
    for name in ("reactive_true_ego_leader_observed", "reactive_ml_ego_leader_observed"):
        variants[name] = ReactiveTraffic(road, ego_leader, traffic.dt, t_n)
    for t, st in enumerate(steps):
        if t + t_n >= len(steps) or not st["hyps"]:
            continue
        fut = [steps[t + j + 1]["table"][0] for j in range(t_n)]
        xy = np.array([[r[X], r[Y]] for r in fut])[None]
        heading = np.array([np.arctan2(r[SIN], r[COS]) for r in fut])[None]
        speed = np.array([np.hypot(r[VX], r[VY]) for r in fut])[None]
        lid = road.index[st["ego_lane"]]
        b = road.route(lid, planner.destination)
        s0, _ = road.local(np.array(lid), st["table"][0, X : Y + 1])
        dist = np.cumsum(
            np.linalg.norm(np.diff(np.vstack([st["table"][0, X : Y + 1], xy[0]]), axis=0), axis=1)
        )
        plan = EgoPlan(
            xy=xy, heading=heading, speed=speed, branch=np.array([b]), s=(float(s0) + dist)[None]
        )
        hyps = st["hyps"]
        ml = build_worlds(hyps, False)
        true = World(
            branch=ml.branch.copy(), s0=ml.s0.copy(), lat0=ml.lat0.copy(), v0=ml.v0, prob=ml.prob
        )
        known = np.zeros(len(hyps), dtype=bool)
        for n, h in enumerate(hyps):
            tb = st["true_branch"].get(h.vid)
            alt = st["map_hyps"].get(h.vid)
            if tb is None or alt is None or tb not in alt.branches:
                continue
            k = alt.branches.index(tb)
            true.branch[0, n], true.s0[0, n], true.lat0[0, n] = tb, alt.s0[k], alt.lat0[k]
            known[n] = True
        runs = {
            "reactive_ml": traffic.rollout(plan, ml, True)[0],
            "reactive_true": traffic.rollout(plan, true, True)[0],
            "nonreactive_ml": traffic.rollout(plan, ml, False)[0],
            "nonreactive_true": traffic.rollout(plan, true, False)[0],
        }
        for name, variant in variants.items():
            runs[name] = variant.rollout(plan, ml, True)[0]
        far = EgoPlan(
            xy=plan.xy + 1e4, heading=plan.heading, speed=plan.speed, branch=plan.branch, s=plan.s
        )
        runs["reactive_true_without_ego"] = traffic.rollout(far, true, True)[0]
        runs["reactive_true_no_right_of_way"] = variants["reactive_ml_no_right_of_way"].rollout(
            plan, true, True
        )[0]
        # the same model integrated at the simulation's 15 Hz (the ego's future interpolated)
        fine = variants["reactive_15hz"]
        f = round(traffic.dt / fine.dt)
        tq = np.arange(1, fine.steps + 1) / f  # in 0.2 s steps
        tp = np.arange(0, t_n + 1)
        x0 = st["table"][0]
        exy = np.vstack([x0[X : Y + 1], xy[0]])
        eh = np.concatenate([[np.arctan2(x0[SIN], x0[COS])], heading[0]])
        ev = np.concatenate([[np.hypot(x0[VX], x0[VY])], speed[0]])
        es = np.concatenate([[float(s0)], float(s0) + dist])
        fplan = EgoPlan(
            xy=np.stack([np.interp(tq, tp, exy[:, 0]), np.interp(tq, tp, exy[:, 1])], -1)[None],
            heading=np.interp(tq, tp, np.unwrap(eh))[None],
            speed=np.interp(tq, tp, ev)[None],
            branch=plan.branch,
            s=np.interp(tq, tp, es)[None],
        )
        for name in (
            "reactive_true_yields_only",
            "reactive_true_no_gap_term",
            "reactive_true_ego_leader_observed",
            "reactive_ml_ego_leader_observed",
        ):
            world = true if "_true_" in name else ml
            runs[name] = variants[name].rollout(plan, world, True)[0]
        runs["reactive_true_15hz"] = fine.rollout(fplan, true, True)[0][:, :, :, f - 1 :: f]
        for n, h in enumerate(hyps):
            for name, sv_xy in runs.items():
                if name.endswith("_true") and not known[n]:
                    continue
                st["pred"].setdefault(h.vid, {})[name] = sv_xy[0, 0, n, [k - 1 for k in k_h]]


def collect(args, seeds: list[int], agent: IntentAgent, desc: str) -> Samples:
    env = make_env(args.scenario)
    policy = InteractivePolicy(args.scenario, None, InteractiveConfig.for_scenario(args.scenario))
    planner = policy.planner
    road = planner.road
    kinematic = RouteBelief(road, BeliefParams(p_min=0.0))
    mapped = RouteBelief(
        road, BeliefParams(sigma_lat=1e9, sigma_heading=1e9, forget=1.0, p_min=0.0)
    )
    traffic = ReactiveTraffic(
        road, planner.traffic.params, planner.dt, round(max(HORIZONS) / planner.dt)
    )
    k_h = [round(h / planner.dt) for h in HORIZONS]
    buffer = TrajectoryBuffer(agent.horizon)
    out = Samples()
    for seed in tqdm(seeds, desc=desc, file=sys.stderr):
        table, _ = env.reset(seed=seed)
        policy.reset(seed)
        kinematic.reset()
        mapped.reset()
        buffer.reset()
        steps: list[dict] = []
        done = False
        while not done:
            tab = fit_rows(table, agent.n_svs)
            buffer.push(tab)
            hist, mask = agent.sv_histories(buffer, tab)
            p, fut = agent.predict_and_decode(hist, mask)
            hyps_k, _ = kinematic.update(table)
            hyps_m, _ = mapped.update(table)
            map_hyps = {h.vid: h for h in hyps_m}
            truth = truth_of(env, road, mapped, hyps_m)
            ids = {int(r[ID]): i for i, r in enumerate(tab[1:]) if r[PRESENCE] > 0.5}
            st = {
                "table": np.array(table, dtype=np.float64),
                "hyps": [h for h in hyps_k],
                "map_hyps": map_hyps,
                "true_branch": {vid: tr[2] for vid, tr in truth.items()},
                "pred": {},
            }
            pb, pm = kind_probs(kinematic, hyps_k), kind_probs(mapped, hyps_m)
            for vid, (kind, ttb, _) in truth.items():
                if vid not in ids or vid not in pb:
                    continue
                row = ids[vid]
                out.kind.append(kind)
                out.ttb.append(ttb)
                out.allowed.append(pm[vid] > 0)
                out.prior.append(pm[vid])
                out.belief.append(pb[vid])
                out.intentions.append(p[row])
            for vid, row in ids.items():
                r = tab[1 + row]
                pred = st["pred"].setdefault(vid, {})
                pred["cv"] = np.array([[r[X] + h * r[VX], r[Y] + h * r[VY]] for h in HORIZONS])
                pred["decoder"] = fut[row, [k - 1 for k in k_h]]
            action = policy.act(table)
            st["ego_lane"] = (*planner._segment, planner._lane_id)
            steps.append(st)
            table, _, term, trunc, _ = env.step(action)
            done = bool(term or trunc)
        reactive_errors(traffic, planner, steps, k_h)
        score_positions(steps, k_h, out)
    env.close()
    return out


def score_positions(steps: list[dict], k_h: list[int], out: Samples) -> None:
    """Displacement errors at 1, 2, 3 s per model, for SVs present until 3 s later and
    predicted by every model."""
    for t, st in enumerate(steps):
        if t + k_h[-1] >= len(steps):
            break
        later = [
            {int(r[ID]): r[X : Y + 1] for r in steps[t + k]["table"][1:] if r[PRESENCE] > 0.5}
            for k in k_h
        ]
        for vid, pred in st["pred"].items():
            if not all(m in pred for m in MODELS) or not all(vid in lt for lt in later):
                continue
            truth = np.array([lt[vid] for lt in later])
            for m in MODELS:
                out.errors[m].append(np.linalg.norm(pred[m] - truth, axis=1).tolist())


# ----------------------------------------------------------------------------- the head
def fit_head(x: np.ndarray, y: np.ndarray, allowed: np.ndarray, epochs: int = 300) -> dict:
    """Softmax regression of the route kind on the intentions (standardised), with the
    kinds the map excludes masked out; full-batch gradient descent with a little L2."""
    mu, sd = x.mean(axis=0), x.std(axis=0) + 1e-6
    z = (x - mu) / sd
    rng = np.random.default_rng(0)
    w = rng.normal(0, 0.01, (z.shape[1], 3))
    b = np.zeros(3)
    onehot = np.eye(3)[y]
    lr, l2 = 0.5, 1e-3
    for _ in range(epochs):
        prob = head_probs({"mu": mu, "sd": sd, "w": w, "b": b}, x, allowed)
        g = (prob - onehot) / len(y)
        w -= lr * (z.T @ g + l2 * w)
        b -= lr * g.sum(axis=0)
    return {"mu": mu, "sd": sd, "w": w, "b": b}


def head_probs(head: dict, x: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    logits = ((x - head["mu"]) / head["sd"]) @ head["w"] + head["b"]
    logits = np.where(allowed, logits, -np.inf)
    logits -= logits.max(axis=1, keepdims=True)
    e = np.exp(logits)
    return e / e.sum(axis=1, keepdims=True)


def scores(p: np.ndarray, y: np.ndarray) -> dict:
    onehot = np.eye(3)[y]
    conf = p.max(axis=1)
    correct = p.argmax(axis=1) == y
    edges = np.linspace(0, 1, 11)
    ece = 0.0
    for lo, hi in itertools.pairwise(edges):
        m = (conf > lo) & (conf <= hi)
        if m.any():
            ece += m.mean() * abs(correct[m].mean() - conf[m].mean())
    return {
        "n": len(y),
        "accuracy": float(correct.mean()) if len(y) else float("nan"),
        "brier": float(((p - onehot) ** 2).sum(axis=1).mean()) if len(y) else float("nan"),
        "ece": float(ece),
    }


def report(train: dict, test: dict, errors: dict) -> dict:
    head = fit_head(train["intentions"], train["kind"], train["allowed"])
    sources = {
        "map_prior": test["prior"],
        "kinematic_belief": test["belief"],
        "learned_head": head_probs(head, test["intentions"], test["allowed"]),
    }
    mixed = sources["learned_head"] * np.where(
        test["prior"] > 0, test["belief"] / np.maximum(test["prior"], 1e-12), 0
    )
    sources["head_x_kinematic"] = mixed / np.maximum(mixed.sum(axis=1, keepdims=True), 1e-12)
    by_bin = []
    for lo, hi in itertools.pairwise(BINS):
        m = (test["ttb"] > lo) & (test["ttb"] <= hi)
        row = {"ttb_s": [lo, hi]}
        for name, p in sources.items():
            row[name] = scores(p[m], test["kind"][m])
        by_bin.append(row)
    near = (test["ttb"] > -np.inf) & (test["ttb"] <= 2.0) & (test["ttb"] > 0.0)
    window = {name: scores(p[near], test["kind"][near]) for name, p in sources.items()}
    ade = {}
    for m, rows in errors.items():
        e = np.asarray(rows).reshape(-1, len(HORIZONS))
        ade[m] = {
            f"{h:g}s": {"mean_m": float(e[:, i].mean()), "p90_m": float(np.percentile(e[:, i], 90))}
            for i, h in enumerate(HORIZONS)
        } | {"samples": int(e.shape[0]), "ade_3s_m": float(e.mean())}
    base = np.bincount(train["kind"], minlength=3) / len(train["kind"])
    return {
        "route_kinds_train_share": dict(zip(KINDS, base.tolist(), strict=True)),
        "routes_by_time_to_branch": by_bin,
        "routes_within_2s_before_branch": window,
        "sv_models": ade,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, choices=("intersection_v0", "intersection_v1"))
    ap.add_argument("--checkpoint", required=True, help="a .pt or .npz with the predictor")
    ap.add_argument("--train-episodes", type=int, default=150)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=900100, help="first validation seed")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        test_seeds = check_validation_seeds(args.seed, args.episodes)
    except ValueError as exc:
        ap.error(str(exc))
    agent = IntentAgent.load(args.checkpoint, args.scenario)
    train = collect(args, training_episode_seeds(7, 0, args.train_episodes), agent, "train")
    test = collect(args, test_seeds, agent, "held-out")
    rep = report(train.arrays(), test.arrays(), test.errors)
    rep = {
        "scenario": args.scenario,
        "checkpoint": args.checkpoint,
        "train_seeds": f"training_episode_seeds(7, 0, {args.train_episodes})",
        "test_seeds": {"first": args.seed, "count": args.episodes},
        **rep,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rep, indent=1))
    w = rep["routes_within_2s_before_branch"]
    for name, s in w.items():
        print(
            f"{name:18s} 0..2 s before branch: n {s['n']} acc {s['accuracy']:.3f} "
            f"brier {s['brier']:.3f} ece {s['ece']:.3f}"
        )
    for m, s in rep["sv_models"].items():
        print(
            f"{m:15s} "
            + " ".join(f"{h} {s[h]['mean_m']:.2f}" for h in ("1s", "2s", "3s"))
            + f"  ADE {s['ade_3s_m']:.2f} m (n {s['samples']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

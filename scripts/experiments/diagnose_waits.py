"""Why does a shielded policy time out? What holds the ego while it stands.

Drives the given episodes (e.g. the timeouts of an evaluation report, ``--timeouts-of
REPORT.json``) with a ``shield:CKPT`` policy and, for every decision with the ego standing
(below the shield's 0.5 m/s), compares two checks of moving off (FASTER held for the
shield's horizon, its kinematic rollout): against the SVs' *predicted* futures (what the
shield saw: its first colliding step for FASTER) and against their *true* futures (taken
from the recorded episode afterwards). A standing step where the prediction blocks and
the truth does not is a *false block*: waiting there was the check's caution, not
traffic. At the end of each episode it also counts the SVs standing (below 0.5 m/s)
within ``--centre`` metres of the scenario's centre (a jam in the conflict zone that no
maneuver of the ego clears), those of them that yield to another standing SV (a deadlock
of highway-env's right-of-way rule among the SVs), and whether any of them yields to the
ego.

Usage: ``python scripts/experiments/diagnose_waits.py shield:CKPT --scenario
intersection_v0 --timeouts-of REPORT.json [--out OUT.json]`` (or ``--seeds 900013,...``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from diagnose_policy import true_futures, write_summary

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.features.vehicle_table import COS, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.maneuvers import FASTER
from intent_decision.models.agent import fit_rows
from intent_decision.planning.shield import LENGTH, STOPPED, rectangle_gap
from intent_decision.policies import start_episode
from intent_decision.scenarios import make_env, scenario_names


def true_block(shield, tables: list[np.ndarray], k: int) -> bool:
    """Whether FASTER held for the shield's horizon from table ``k`` meets an SV's true
    future position (the recorded episode) within the shield's margin."""
    table = tables[k]
    xy, heading = shield.ego_rollout(table, [FASTER])  # (1, T, 2), (1, T)
    future = true_futures(tables, k, shield.steps)  # (N, T, 2), NaN where gone
    known = ~np.isnan(future[..., 0])
    previous = np.concatenate([table[1:, None, X : Y + 1], np.nan_to_num(future[:, :-1])], 1)
    step = future - previous
    sv_heading = np.where(
        np.hypot(step[..., 0], step[..., 1]) > 0.05,
        np.arctan2(step[..., 1], step[..., 0]),
        np.arctan2(table[1:, SIN], table[1:, COS])[:, None],
    )
    gap = rectangle_gap(np.nan_to_num(future, nan=1e6) - xy[0][None], heading[0][None], sv_heading)
    present = table[1:, PRESENCE] > 0.5
    return bool((np.where(known, gap, np.inf)[present] < shield.config.margin).any())


def block_kind(shield, table: np.ndarray, futures: np.ndarray | None) -> str | None:
    """How FASTER meets the SV it first collides with in the shield's own check of
    ``table`` (its SV ``futures``): ``sv_runs_into_ego`` when the ego is then more than
    half a length ahead of the SV along the SV's heading (the SV would have to brake),
    ``ego_runs_into_sv`` otherwise (the SV crosses or stands in front of the ego); None
    when FASTER is collision-free."""
    xy, heading = shield.ego_rollout(table, [FASTER])
    sv_xy, sv_h, relevant, _ = shield._sv_futures(table, futures)
    d = sv_xy[relevant] - xy[0][None]  # (K, T, 2) SV minus ego [m]
    sv_h = sv_h[relevant]
    hits = rectangle_gap(d, heading[0][None], sv_h) < shield.config.margin  # (K, T)
    if not hits.any():
        return None
    first = np.where(hits.any(axis=1), hits.argmax(axis=1), hits.shape[1])
    k = int(first.argmin())
    t = int(first[k])
    ahead = -(d[k, t, 0] * np.cos(sv_h[k, t]) + d[k, t, 1] * np.sin(sv_h[k, t]))
    return "sv_runs_into_ego" if ahead > LENGTH / 2 else "ego_runs_into_sv"


def sv_deadlock(env, centre: float) -> dict:
    """At the end of an episode: the SVs standing within ``centre`` metres of the centre
    that yield (highway-env's RegulatedRoad set their target speed to 0) to another
    standing SV it predicts to meet (a deadlock among the SVs: the one given way to
    stands too), and whether any SV there predicts to meet the ego."""
    from highway_env.road.regulation import RegulatedRoad

    unwrapped = env.unwrapped
    ego, vehicles = unwrapped.vehicle, unwrapped.road.vehicles
    near = [
        v
        for v in vehicles
        if v is not ego and np.linalg.norm(v.position) < centre and v.speed < STOPPED
    ]
    waiting_on_sv = 0
    for v in near:
        if not getattr(v, "is_yielding", False):
            continue
        partners = [w for w in vehicles if w is not v and RegulatedRoad.is_conflict_possible(v, w)]
        if any(w is not ego and w.speed < STOPPED for w in partners):
            waiting_on_sv += 1
    ego_conflict = any(RegulatedRoad.is_conflict_possible(v, ego) for v in near)
    return {"svs_yielding_to_a_standing_sv": waiting_on_sv, "ego_in_a_conflict": ego_conflict}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", help="shield:CKPT[,options] (see intent-decision evaluate)")
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--seeds", help="comma-separated episode seeds")
    group.add_argument("--timeouts-of", help="an evaluation report: its timeout episodes")
    parser.add_argument("--centre", type=float, default=12.0, help="jam radius [m]")
    parser.add_argument("--out", default=None, help="write the summary JSON here")
    args = parser.parse_args(argv)
    if args.seeds:
        seeds = [int(s) for s in args.seeds.split(",")]
    else:
        report = json.loads(Path(args.timeouts_of).read_text())
        seeds = [e["seed"] for e in report["episodes"] if e["timeout"]]
    policy = load_policy(args.policy, args.scenario)
    if getattr(policy, "shield", None) is None:
        parser.error("the policy must be shield:CKPT")
    shield = policy.shield
    env = make_env(args.scenario)
    episodes = []
    for seed in seeds:
        table, info = env.reset(seed=seed)
        start_episode(policy, env, seed)
        tables, predicted, kinds = [table.copy()], [], []
        while True:
            action = policy.act(table)
            predicted.append(shield.stats.last["first_collision_step"]["FASTER"] < shield.steps)
            tab = fit_rows(np.asarray(table, dtype=np.float64), policy.agent.n_svs)
            kinds.append(block_kind(shield, tab, policy.last_trajectories))
            table, _, terminated, truncated, info = env.step(int(action))
            tables.append(table.copy())
            if terminated or truncated:
                break
        speed = [float(np.hypot(t[0, VX], t[0, VY])) for t in tables[:-1]]
        standing = [k for k, v in enumerate(speed) if v < STOPPED]
        blocked = [k for k in standing if predicted[k]]
        sv_brakes = sum(1 for k in blocked if kinds[k] == "sv_runs_into_ego")
        truly = {k for k in standing if true_block(shield, tables, k)}
        last = tables[-1][1:]
        jam = (
            (last[:, PRESENCE] > 0.5)
            & (np.hypot(last[:, X], last[:, Y]) < args.centre)
            & (np.hypot(last[:, VX], last[:, VY]) < STOPPED)
        )
        episodes.append(
            {
                "seed": seed,
                "outcome": info.get("outcome") or ("timeout" if truncated else "collision"),
                "decisions": len(predicted),
                "first_stop": standing[0] if standing else None,
                "standing": len(standing),
                "predicted_block": len(blocked),
                "true_block": len(truly),
                "false_block": sum(1 for k in blocked if k not in truly),
                "block_sv_runs_into_ego": sv_brakes,
                "svs_jammed_at_end": int(jam.sum()),
                **sv_deadlock(env, args.centre),
            }
        )
        print(json.dumps(episodes[-1]), flush=True)
    env.close()
    counts = ("standing", "predicted_block", "true_block", "false_block", "block_sv_runs_into_ego")
    total = {k: sum(e[k] for e in episodes) for k in counts}
    summary = {
        "policy": args.policy,
        "scenario": args.scenario,
        "seeds": seeds,
        "horizon_s": shield.config.horizon_s,
        "centre_m": args.centre,
        "totals": total,
        "episodes_with_jam": sum(1 for e in episodes if e["svs_jammed_at_end"] >= 2),
        "episodes_with_sv_deadlock": sum(
            1 for e in episodes if e["svs_yielding_to_a_standing_sv"] >= 1
        ),
        "episodes_with_ego_in_a_conflict": sum(1 for e in episodes if e["ego_in_a_conflict"]),
        "median_first_stop_decision": float(
            np.median([e["first_stop"] for e in episodes if e["first_stop"] is not None])
        ),
        "episodes": episodes,
    }
    write_summary(summary, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Where and with whom the ego collides on ``on_ramp``.

    PYTHONHASHSEED=0 python results/experiments/fifth_road/diagnose.py \
        --policy checkpoints/straight_road/ours_plan_seed1.pt --seed 50000 --episodes 100 \
        --out results/experiments/fifth_road/diagnose_ours_plan.json

Replays the episodes as ``intent-decision evaluate`` runs them (same seeds, same policy
start) and, for each collision, records the ego's x and lane, the SV it hit (whether it
started on the ramp, whether it was changing lanes, its offset from the ego along the road
and across it) and the ego's last maneuvers.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.maneuvers import MANEUVERS
from intent_decision.policies import start_episode
from intent_decision.scenarios import make_env


def collision(env, ramp_ids: set[int], actions: list[int]) -> dict:
    u = env.unwrapped
    ego = u.vehicle
    hit = [v for v in u.road.vehicles if v is not ego and v.crashed]
    other = min(hit, key=lambda v: np.linalg.norm(v.position - ego.position)) if hit else None
    out = {
        "ego_x": round(float(ego.position[0]), 1),
        "ego_lane": list(ego.lane_index),
        "ego_speed": round(float(ego.speed), 1),
        "last_maneuvers": [MANEUVERS[a] for a in actions[-5:]],
    }
    if other is not None:
        dx, dy = other.position - ego.position
        out.update(
            sv_from_ramp=other.intent_id in ramp_ids,
            sv_lane=list(other.lane_index),
            sv_changing_lane=tuple(other.lane_index) != tuple(other.target_lane_index),
            sv_ahead_m=round(float(dx), 1),
            sv_beside_m=round(float(dy), 1),
            sv_speed=round(float(other.speed), 1),
        )
        out["kind"] = (
            "ramp SV merging into the ego"
            if out["sv_from_ramp"]
            else "ego runs into an SV ahead"
            if dx > 0 and abs(dy) < 1.5
            else "SV runs into the ego from behind"
            if dx < 0 and abs(dy) < 1.5
            else "side-by-side (a lane change)"
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True)
    parser.add_argument("--seed", type=int, default=50000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    env, policy = make_env("on_ramp"), load_policy(args.policy, "on_ramp")
    rows = []
    for seed in range(args.seed, args.seed + args.episodes):
        table, _ = env.reset(seed=seed)
        start_episode(policy, env, seed)
        u = env.unwrapped
        ramp_ids = {v.intent_id for v in u.road.vehicles if v.lane_index[0] == "j"}
        actions, done, info = [], False, {}
        while not done:
            actions.append(int(policy.act(table)))
            table, _, term, trunc, info = env.step(actions[-1])
            done = term or trunc
        row = {"seed": seed, "outcome": info["outcome"], "time": info["time"]}
        row["lane_changes"] = sum(a in (0, 2) for a in actions)
        if info["outcome"] == "collision":
            row.update(collision(env, ramp_ids, actions))
        rows.append(row)
    env.close()
    kinds = collections.Counter(r.get("kind") for r in rows if r["outcome"] == "collision")
    summary = {
        "policy": args.policy,
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "outcomes": dict(collections.Counter(r["outcome"] for r in rows)),
        "collision_kinds": dict(kinds),
        "collision_x": sorted(r["ego_x"] for r in rows if r["outcome"] == "collision"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"summary": summary, "episodes": rows}, indent=1) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

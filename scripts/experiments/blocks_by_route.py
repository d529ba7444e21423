"""Which SVs hold a slow ego back at the intersections, and where do they really go?
(a privileged diagnostic)

Drives validation episodes with ``shield:CKPT`` (options as in ``evaluate``). At every
decision where the ego is slower than 1 m/s and the shield predicts FASTER to collide,
each SV that alone blocks FASTER in the shield's own check (its SV futures) is counted
by its true route through the junction (highway-env's plan: ``left`` / ``straight`` /
``right``), by where it is (``approach``: before the junction, ``in``: on a junction lane,
``exit``: after it) and by whether its *true* future, the simulator copied and stepped
for the shield's horizon with the ego holding IDLE, blocks FASTER too (``real``) or not
(a false block). The SV hit in each collision is listed with its route.

Usage: ``python scripts/experiments/blocks_by_route.py shield:CKPT[,options]
--scenario intersection_v0 --episodes 40 [--seed 900000] [--out OUT.json]``
"""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import episode_parser, parse_shield_args
from oracle_shield import true_futures

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.maneuvers import FASTER
from intent_decision.models.agent import fit_rows
from intent_decision.planning.pipeline import IntentAgentPolicy
from intent_decision.policies import start_episode
from intent_decision.scenarios import make_env
from intent_decision.scenarios.envs import ID_ATTR

SLOW = 1.0  # [m/s] the ego counts as held back below this


def route_kind(vehicle) -> str:
    """``left`` / ``straight`` / ``right``: the turn of ``vehicle``'s route through the
    junction (its ``ir<a>`` -> ``il<b>`` lane), ``?`` where it has none."""
    junction = [li for li in [*(vehicle.route or []), vehicle.lane_index] if li[0].startswith("ir")]
    if not junction:
        return "?"
    a, b = int(junction[0][0][2:]), int(junction[0][1][2:])
    return {1: "left", 2: "straight", 3: "right"}.get((b - a) % 4, "?")


def place(vehicle) -> str:
    start, end = vehicle.lane_index[:2]
    if start.startswith("ir") and end.startswith("il"):
        return "in"
    return "approach" if end.startswith("ir") else "exit"


def blocks(shield, probe, table, futures, truth) -> list[tuple[int, bool]]:
    """``[(row, real), ...]``: the SV rows that alone block FASTER in ``probe``'s check
    (``probe``: the shield as it was before this decision), and whether ``truth`` does."""
    ego = table[0]
    v = float(np.hypot(ego[VX], ego[VY]))
    lane = probe._track(ego[X : Y + 1].copy(), float(np.arctan2(ego[SIN], ego[COS])), v)
    oracle = copy.deepcopy(probe)
    oracle.config = dataclasses.replace(probe.config, predictions="decoded")
    out = []
    for k in range(1, table.shape[0]):
        if table[k, PRESENCE] < 0.5:
            continue
        alone = table.copy()
        alone[1:, PRESENCE] = 0.0
        alone[k, PRESENCE] = 1.0
        first, *_ = probe._evaluate(alone, futures, lane, v, [FASTER])
        if first[0] < probe.steps:
            real, *_ = oracle._evaluate(alone, truth, lane, v, [FASTER])
            out.append((k, bool(real[0] < probe.steps)))
    return out


def main(argv: list[str] | None = None) -> int:
    scenarios = ["intersection_v0", "intersection_v1"]
    parser = episode_parser(__doc__, "policy", "shield:CKPT[,options]", scenarios, episodes=40)
    args = parse_shield_args(parser, argv, "write the counts as JSON here")
    policy = load_policy(args.policy, args.scenario)
    shield = policy.shield  # driven by hand below, after the unshielded proposal
    inner = IntentAgentPolicy(policy.agent, decode_at_inference=shield.config.predictions != "cv")
    env = make_env(args.scenario)
    counts: Counter = Counter()
    collisions = []
    for seed in tqdm(range(args.seed, args.seed + args.episodes), desc="episodes"):
        table, info = env.reset(seed=seed)
        start_episode(inner, env, seed)
        shield.reset()
        sim = env.unwrapped
        while True:
            proposal = inner.act(table)
            tab = fit_rows(table, inner.agent.n_svs)
            futures = inner.last_trajectories
            probe = copy.deepcopy(shield)
            action = shield.choose(tab, futures, proposal)
            inner.applied(action)
            slow = float(np.hypot(tab[0, VX], tab[0, VY])) < SLOW
            if slow and shield.stats.last["first_collision_step"]["FASTER"] < shield.steps:
                counts["held back decisions"] += 1
                truth = true_futures(env, tab, shield.steps)
                by_id = {getattr(v, ID_ATTR, None): v for v in sim.road.vehicles}
                found = blocks(shield, probe, tab, futures, truth)
                counts["held back, every block false"] += int(
                    bool(found) and not any(r for _, r in found)
                )
                for k, real in found:
                    sv = by_id.get(int(tab[k, ID]))
                    if sv is not None:
                        kind = "real" if real else "false"
                        counts[f"{kind} block: route {route_kind(sv)}, {place(sv)}"] += 1
            table, _, terminated, truncated, info = env.step(int(action))
            if terminated or truncated:
                outcome = info.get("outcome") or ("timeout" if truncated else "collision")
                counts[f"outcome {outcome}"] += 1
                if outcome == "collision":
                    for sv in sim.road.vehicles:
                        if sv is not sim.vehicle and sv.crashed:
                            collisions.append(
                                {
                                    "seed": seed,
                                    "route": route_kind(sv),
                                    "place": place(sv),
                                    "time": round(float(info["time"]), 1),
                                }
                            )
                break
    env.close()
    for key, value in sorted(counts.items()):
        print(f"{value:6d}  {key}")
    for c in collisions:
        print(json.dumps(c))
    if args.out:
        report = {
            "policy": args.policy,
            "scenario": args.scenario,
            "seeds": [args.seed, args.seed + args.episodes - 1],
            "counts": dict(sorted(counts.items())),
            "collisions": collisions,
        }
        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

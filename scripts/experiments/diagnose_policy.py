"""Does a learned policy tell a safe moment to go from an unsafe one?

Drives validation episodes (seeds 900000..) with a checkpoint of our method and, after
each episode, labels every decision with what the surrounding vehicles (SVs) then did: a
state is a *conflict* when the ego, driving on at the top target speed for the next
``--horizon`` seconds (the shield's kinematic rollout of FASTER, see
:mod:`intent_decision.planning.shield`), would come within the shield's margin of an SV's
*true* future position (taken from the recorded episode, not predicted). It then reports,
for conflict and free states near the conflict zone (ego within ``--near`` metres of the
origin, i.e. of the intersection's centre or the roundabout's), the policy's mean maneuver
probabilities and its critic's mean value, and how each episode ended. A policy that has
learned when to wait puts more probability on SLOWER in conflict states than in free ones,
and its critic values conflict states lower.

Usage: ``python scripts/experiments/diagnose_policy.py CKPT --scenario intersection_v0
--episodes 50 [--out results/experiments/diagnosis/intersection_v0_ours_seed1.json]``
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from intent_decision.features.state_matrix import state_matrix
from intent_decision.features.vehicle_table import ID, PRESENCE
from intent_decision.maneuvers import FASTER, MANEUVERS
from intent_decision.models.agent import fit_intentions, fit_rows
from intent_decision.planning.pipeline import IntentAgentPolicy
from intent_decision.planning.shield import PredictionShield, ShieldConfig, rectangle_gap
from intent_decision.scenarios import make_env, scenario_names


def true_futures(tables: list[np.ndarray], k: int, steps: int) -> np.ndarray:
    """Positions ``(N, steps, 2)`` of table ``k``'s SV rows at the next ``steps`` decisions
    (NaN where the SV is gone or the episode ended)."""
    rows = tables[k][1:]
    out = np.full((rows.shape[0], steps, 2), np.nan)
    for j in range(steps):
        if k + 1 + j >= len(tables):
            break
        later = tables[k + 1 + j]
        where = {int(r[ID]): r for r in later[1:] if r[PRESENCE] > 0.5}
        for i, r in enumerate(rows):
            if r[PRESENCE] > 0.5 and int(r[ID]) in where:
                out[i, j] = where[int(r[ID])][2:4]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--horizon", type=float, default=2.0, help="rollout [s]")
    parser.add_argument("--near", type=float, default=30.0, help="conflict zone radius [m]")
    parser.add_argument("--out", default=None, help="write the summary JSON here")
    args = parser.parse_args(argv)

    policy = IntentAgentPolicy.from_checkpoint(args.checkpoint, args.scenario)
    agent = policy.agent
    shield = PredictionShield(args.scenario, ShieldConfig(horizon_s=args.horizon))
    env = make_env(args.scenario)
    groups: dict[str, dict[str, list]] = {
        g: {"probs": [], "value": []} for g in ("conflict", "free")
    }
    outcomes: Counter = Counter()
    for seed in range(900000, 900000 + args.episodes):
        table, _ = env.reset(seed=seed)
        policy.reset(seed)
        shield.reset()
        tables, records = [table.copy()], []
        while True:
            action = policy.act(table)
            tab = fit_rows(table, agent.n_svs)
            s = torch.from_numpy(state_matrix(tab, agent.state_matrix_config)[None])
            p = fit_intentions(policy.last_intentions, agent.n_svs, agent.intention_dim)
            with torch.no_grad():
                logits, value = agent.model.logits_and_value(s, torch.from_numpy(p)[None])
            ego_xy, ego_h = shield.ego_rollout(tab, [FASTER])
            shield.choose(tab, None, action)  # keep the tracking in step
            records.append(
                (
                    tab,
                    torch.softmax(logits[0], -1).numpy(),
                    float(value.reshape(-1)[0]),
                    ego_xy[0],
                    ego_h[0],
                )
            )
            table, _, term, trunc, info = env.step(action)
            tables.append(table.copy())
            if term or trunc:
                break
        outcomes[info["outcome"]] += 1
        for k, (tab, probs, value, ego_xy, ego_h) in enumerate(records):
            if np.hypot(*tab[0, 2:4]) > args.near:
                continue
            fut = true_futures(tables, k, shield.steps)
            d = fut - ego_xy[None]
            sv_h = np.arctan2(tab[1:, 6], tab[1:, 7])[:, None]
            gap = rectangle_gap(d, ego_h[None], sv_h)
            conflict = bool(np.nanmin(np.where(np.isnan(gap), np.inf, gap)) < shield.config.margin)
            g = groups["conflict" if conflict else "free"]
            g["probs"].append(probs)
            g["value"].append(value)
    env.close()
    summary = {
        "checkpoint": args.checkpoint,
        "scenario": args.scenario,
        "seeds": [900000, args.episodes],
        "horizon_s": args.horizon,
        "near_m": args.near,
        "outcomes": dict(outcomes),
    }
    for name, g in groups.items():
        probs = np.asarray(g["probs"]).reshape(-1, len(MANEUVERS))
        summary[name] = {
            "states": len(g["value"]),
            "mean_probabilities": dict(
                zip(MANEUVERS, np.round(probs.mean(0).astype(float), 3).tolist(), strict=True)
            )
            if len(probs)
            else None,
            "mean_value": round(float(np.mean(g["value"])), 3) if g["value"] else None,
            "argmax_share": dict(
                zip(
                    MANEUVERS,
                    np.round(
                        np.bincount(probs.argmax(1), minlength=5) / max(len(probs), 1), 3
                    ).tolist(),
                    strict=True,
                )
            ),
        }
    write_summary(summary, args.out)
    return 0


def write_summary(summary: dict, out: str | None) -> None:
    """Print ``summary`` as JSON, and write it to ``out`` too unless that is None."""
    text = json.dumps(summary, indent=2)
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")


if __name__ == "__main__":
    raise SystemExit(main())

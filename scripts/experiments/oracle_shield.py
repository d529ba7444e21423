"""How far does the shield get with perfect SV predictions? (a privileged diagnostic)

Drives validation episodes with ``shield:CKPT`` (the shield's options as in ``evaluate``)
where, at every decision, the SVs' futures the shield checks are their *true* futures
instead of the decoded ones: the environment is deep-copied and stepped for the shield's
horizon with the ego holding IDLE, and each SV row's positions are read back by id (an SV
that has left the road is put far away). With ``predictions=decoded`` the
shield then checks the truth alone, with ``both`` the truth and constant velocity. The
outcome separates what better prediction could give from what the shield's own decision
rule (held candidates, ego model, horizon) leaves on the table.

Usage: ``python scripts/experiments/oracle_shield.py shield:CKPT,predictions=decoded
--scenario intersection_v0 --episodes 100 [--seed 900000] [--out OUT.json]``
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import episode_parser, parse_shield_args

from intent_decision.evaluation.evaluate import run_episode
from intent_decision.evaluation.metrics import format_summary, summarize, table_row
from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.features.vehicle_table import ID, PRESENCE
from intent_decision.maneuvers import IDLE
from intent_decision.models.agent import fit_rows
from intent_decision.planning.pipeline import IntentAgentPolicy
from intent_decision.scenarios import get_scenario, make_env
from intent_decision.scenarios.envs import ID_ATTR

FAR = 1e4  # [m] where an SV that left the road is put


def true_futures(env, table: np.ndarray, steps: int) -> np.ndarray:
    """``(N, steps, 2)``: each SV row's positions at the next ``steps`` decisions of a
    copy of ``env`` in which the ego holds IDLE."""
    sim = copy.deepcopy(env)
    rows = table[1:]
    out = np.full((rows.shape[0], steps, 2), FAR)
    ids = [int(r[ID]) if r[PRESENCE] > 0.5 else None for r in rows]
    for j in range(steps):
        sim.step(IDLE)
        where = {getattr(v, ID_ATTR, None): v.position for v in sim.road.vehicles}
        for k, i in enumerate(ids):
            if i is None:
                continue
            if i in where:
                out[k, j] = where[i]
    return out


class OracleShield:
    """``shield:CKPT`` whose SV futures are the true ones (:func:`true_futures`)."""

    def __init__(self, shielded) -> None:
        self.shield = shielded.shield  # driven here, after the unshielded proposal
        # the truth replaces the decoder
        self.inner = IntentAgentPolicy(shielded.agent, decode_at_inference=False)
        self.name = f"{shielded.name}_oracle"
        self._env = None

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)
        self.shield.reset()

    def attach_env(self, env) -> None:
        self._env = env.unwrapped

    def act(self, table: np.ndarray) -> int:
        inner, shield = self.inner, self.shield
        proposal = inner.act(table)
        tab = fit_rows(table, inner.agent.n_svs)
        action = shield.choose(tab, true_futures(self._env, tab, shield.steps), proposal)
        inner.applied(action)
        return action


def main(argv: list[str] | None = None) -> int:
    parser = episode_parser(__doc__, "policy", "shield:CKPT[,options]")
    args = parse_shield_args(parser, argv, "write the report JSON here")
    policy = OracleShield(load_policy(args.policy, args.scenario))
    sc = get_scenario(args.scenario)
    env = make_env(args.scenario)
    seeds = range(args.seed, args.seed + args.episodes)
    results = [run_episode(env, policy, s) for s in tqdm(seeds, desc=f"oracle {args.scenario}")]
    env.close()
    summary = summarize(results, sc.t_min, sc.t_max)
    print(format_summary(summary))
    print(table_row(policy.name, summary))
    if args.out:
        episodes = [{"seed": r.seed, "outcome": r.outcome, "time": r.time} for r in results]
        report = {
            "policy": args.policy,
            "futures": "true (oracle, ego holding IDLE)",
            "scenario": args.scenario,
            "summary": summary,
            "episodes": episodes,
        }
        Path(args.out).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What the experiment scripts' command lines share: a parser of a policy's episodes on a
scenario (:func:`episode_parser`) and, for the privileged ``shield:CKPT`` diagnostics on
validation seeds, the rest of their options and the checks (:func:`parse_shield_args`).

A script beside this one imports it as ``from _common import ...`` (its folder is the
first entry of ``sys.path`` when it runs).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from intent_decision.scenarios import scenario_names
from intent_decision.seeding import check_validation_seeds


def episode_parser(
    doc: str,
    name: str,
    help: str,
    scenarios: Sequence[str] | None = None,
    episodes: int = 100,
) -> argparse.ArgumentParser:
    """A parser described by the first paragraph of ``doc`` with the positional ``name``
    (what drives the episodes), ``--scenario`` (required; one of ``scenarios``, default
    every scenario) and ``--episodes`` (default ``episodes``)."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument(name, help=help)
    parser.add_argument(
        "--scenario",
        required=True,
        choices=list(scenarios) if scenarios is not None else scenario_names(),
    )
    parser.add_argument("--episodes", type=int, default=episodes)
    return parser


def parse_shield_args(
    parser: argparse.ArgumentParser, argv: list[str] | None, out_help: str
) -> argparse.Namespace:
    """``argv`` parsed by an :func:`episode_parser` of ``policy`` with ``--seed`` (first
    validation seed, 900000) and ``--out`` added; exits with a usage error unless the
    policy is a ``shield:CKPT`` spec and the episodes' seeds are validation seeds."""
    parser.add_argument("--seed", type=int, default=900000)
    parser.add_argument("--out", default=None, help=out_help)
    args = parser.parse_args(argv)
    if not args.policy.startswith("shield:"):
        parser.error("the policy must be a shield:CKPT spec")
    try:
        check_validation_seeds(args.seed, args.episodes)
    except ValueError as exc:
        parser.error(str(exc))
    return args


def simulator_vehicles(env) -> dict:
    """Privileged: the simulator's vehicles by the id the vehicle table gives them (those
    spawned since the last observation have none yet and are left out)."""
    from intent_decision.scenarios.base import ID_ATTR

    return {
        int(getattr(v, ID_ATTR)): v
        for v in env.unwrapped.road.vehicles
        if getattr(v, ID_ATTR, None) is not None
    }


def true_branch(road, branches: Sequence[int], vehicle) -> int | None:
    """Privileged: the index in ``branches`` (branch ids of ``road``, a
    :class:`~intent_decision.planning.road_model.RoadModel`) of the first branch that
    leads to ``vehicle``'s destination (its planned route's last node); None without one."""
    route = getattr(vehicle, "route", None)
    if not route:
        return None
    dest = route[-1][1]
    for k, b in enumerate(branches):
        if any(road.lanes[x][1] == dest for x in road.branch_list[b].lanes):
            return k
    return None

"""Paired success of two sets of evaluation reports, per scenario and over all.

    python scripts/experiments/paired.py A_GLOB OLD NEW

``A_GLOB`` selects the reports of policy a (e.g.
``'results/experiments/plan_cv/*_ours_plan_s*.json'``, quoted); each one's counterpart of
policy b is its path with ``OLD`` replaced by ``NEW`` (e.g. ``_ours_plan_s``
``_shipped_ours_plan_s``); a path that holds ``NEW`` is b's and skipped. Both must come
from the same episodes (``evaluate --seed``); a report's scenario is the start of its
file name. Prints one line per scenario and one over all: episodes, success of a minus
b [points], the discordant episodes and the exact McNemar p
(:func:`intent_decision.evaluation.tables.paired_success`).
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

from intent_decision.evaluation.tables import paired_success
from intent_decision.scenarios import scenario_names


def _scenario(name: str) -> str:
    for scenario in sorted(scenario_names(), key=len, reverse=True):
        if name.startswith(scenario + "_"):
            return scenario
    raise SystemExit(f"paired.py: {name}: the file name does not start with a scenario")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a_glob", help="reports of policy a (a glob)")
    ap.add_argument("old", help="the part of a report's path that names policy a")
    ap.add_argument("new", help="what names policy b there")
    args = ap.parse_args()
    files: dict[str, list[tuple[Path, Path]]] = {}
    for a in sorted(glob.glob(args.a_glob)):
        if args.new in a:  # b's own report, matched by a broad glob
            continue
        path_a = Path(a)
        path_b = Path(a.replace(args.old, args.new))
        if path_b == path_a or not path_b.is_file():
            print(f"paired.py: no counterpart {path_b} of {path_a}", file=sys.stderr)
            return 2
        files.setdefault(_scenario(path_a.name), []).append((path_a, path_b))
    if not files:
        print(f"paired.py: no report matches {args.a_glob}", file=sys.stderr)
        return 2
    every = [pair for pairs in files.values() for pair in pairs]
    for label, pairs in [*files.items(), ("all", every)]:
        r = paired_success(pairs)
        assert r is not None, f"{label}: the reports share no episode"
        print(
            f"{label}: {len(pairs)} pairs, {r['episodes']} episodes, a - b "
            f"{r['diff']:+.1f} points ({r['only_a']} / {r['only_b']} discordant), p = {r['p']:.3g}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

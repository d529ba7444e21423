"""Re-run the shipped evaluations with one inference backend and compare episode by episode.

Every ``results/eval/<scenario>/<name>.json`` of a ``.pt`` checkpoint (ours and the PPO
ablation) records the outcome, steps and return of each of its episodes. This script
evaluates the same checkpoint on the same seeds with ``--backend`` (default ``numpy``)
and reports, per checkpoint, how many episodes came out identical (outcome, steps and
return equal to the last bit). Exit status 0 when every episode is identical, 1
otherwise, 2 for bad arguments.

Usage::

    python scripts/check_backend_evaluations.py [--backend numpy] [--scenarios S ...]
        [--names ours_seed1 ...] [--episodes N]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    from intent_decision.evaluation.evaluate import evaluate
    from intent_decision.models.agent import BACKENDS
    from intent_decision.scenarios import scenario_names

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=BACKENDS, default=BACKENDS[0])
    parser.add_argument("--scenarios", nargs="+", choices=scenario_names(), default=None)
    parser.add_argument("--names", nargs="+", default=None, help="e.g. ours_seed1")
    parser.add_argument("--episodes", type=int, default=None, help="first N episodes only")
    parser.add_argument("--results", type=Path, default=ROOT / "results" / "eval")
    args = parser.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        parser.error("--episodes must be >= 1")
    reports = []
    for path in sorted(args.results.glob("*/*.json")):
        data = json.loads(path.read_text())
        if not str(data.get("policy", "")).endswith(".pt"):
            continue
        if args.scenarios and data["scenario"] not in args.scenarios:
            continue
        if args.names and path.stem not in args.names:
            continue
        reports.append((path, data))
    if not reports:
        parser.error(f"no .pt evaluations selected under {args.results}")
    print(f"backend {args.backend}: {len(reports)} shipped evaluations")
    all_same = True
    for path, data in reports:
        episodes = data["episodes"][: args.episodes] if args.episodes else data["episodes"]
        sha = hashlib.sha256((ROOT / data["policy"]).read_bytes()).hexdigest()
        if data.get("checkpoint_sha256") not in (None, sha):
            print(f"  {path}: the checkpoint changed since this evaluation; skipped")
            all_same = False
            continue
        t0 = time.perf_counter()
        new = evaluate(
            data["scenario"],
            str(ROOT / data["policy"]),
            episodes=len(episodes),
            seed=data["seeds"]["first"],
            progress=False,
            backend=args.backend,
            **data.get("overrides", {}),
        )
        same = sum(a == b for a, b in zip(episodes, new["episodes"], strict=True))
        all_same &= same == len(episodes)
        print(
            f"  {path.parent.name}/{path.stem}: {same}/{len(episodes)} episodes identical, "
            f"success {new['summary']['success_rate']:.3f} (shipped "
            f"{data['summary']['success_rate']:.3f}), {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    print("all identical" if all_same else "DIFFERENCES")
    return 0 if all_same else 1


if __name__ == "__main__":
    sys.exit(main())

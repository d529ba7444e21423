"""Markdown rows (and means over proposer seeds) from the reports of
``scripts/experiments/interactive_planner.py``.

Usage::

    python scripts/experiments/interactive_tables.py REPORT.json ... [--mean]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def row(path: Path) -> tuple[str, dict]:
    r = json.loads(path.read_text())
    s, lat = r["summary"], r["planner"]["latency"]
    first, count = r["seeds"]["first"], r["seeds"]["count"]
    prop = Path(r["proposer"]).stem if r["proposer"] != "idle" else "idle"
    vals = {
        "succ": 100 * s["success_rate"],
        "eff": 100 * (s["efficiency"] or 0.0),
        "safety": 100 * s["safety"],
        "col": s["collisions"] + s.get("offroads", 0),
        "to": s["timeouts"],
        "p50": lat["p50_ms"],
        "p99": lat["p99_ms"],
    }
    line = (
        f"| {r['scenario']} | {path.stem} | {prop} | {first}..{first + count - 1} | "
        f"{vals['succ']:.1f} | "
        f"{vals['eff']:.1f} | {vals['safety']:.1f} | {vals['col']} | {vals['to']} | "
        f"{vals['p50']:.0f} / {vals['p99']:.0f} | [json]({path.name}) |"
    )
    return line, vals


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("reports", nargs="+", type=Path)
    ap.add_argument("--mean", action="store_true", help="also the mean row")
    args = ap.parse_args()
    print(
        "| scenario | run | proposer | seeds | succ. (%) | eff. (%) | safety (%) | collisions | "
        "timeouts | latency p50 / p99 (ms) | report |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    vals = []
    for p in args.reports:
        line, v = row(p)
        print(line)
        vals.append(v)
    if args.mean and len(vals) > 1:
        m = {k: float(np.mean([v[k] for v in vals])) for k in vals[0]}
        print(
            f"| **mean of {len(vals)}** | | | | **{m['succ']:.1f}** | **{m['eff']:.1f}** | "
            f"**{m['safety']:.1f}** | {m['col']:.1f} | {m['to']:.1f} | "
            f"{m['p50']:.0f} / {m['p99']:.0f} | |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Whether two runs' ``metrics.csv`` agree, column by column (``time`` and ``charts/sps``
are wall-clock and skipped).

Usage: ``python scripts/compare_metrics.py A/metrics.csv B/metrics.csv [...pairs]``;
prints per pair and column ``same`` or the largest absolute difference, and exits 1 if
any pair differs anywhere.
"""

from __future__ import annotations

import csv
import sys

WALL_CLOCK = {"time", "charts/sps"}


def _rows(path: str) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def compare(a: str, b: str) -> dict[str, float]:
    """Largest absolute difference per column (0.0: identical); rows must line up."""
    ra, rb = _rows(a), _rows(b)
    if len(ra) != len(rb) or (ra and ra[0].keys() != rb[0].keys()):
        raise SystemExit(f"{a} and {b}: different rows or columns")
    out = {}
    for c in [c for c in (ra[0] if ra else {}) if c not in WALL_CLOCK]:
        pairs = [(x[c], y[c]) for x, y in zip(ra, rb, strict=True)]
        if all(u == v for u, v in pairs):
            out[c] = 0.0
        else:  # an empty cell against a number counts as infinitely far
            out[c] = max(
                abs(float(u) - float(v)) if u and v else float("inf") for u, v in pairs if u != v
            )
    return out


def main(argv: list[str]) -> int:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    differs = False
    for a, b in zip(argv[::2], argv[1::2]):
        result = compare(a, b)
        differs |= any(v != 0.0 for v in result.values())
        print(f"{a} vs {b}:")
        for col, diff in result.items():
            print(f"  {col:28s} {'same' if diff == 0.0 else f'max |diff| {diff:.3g}'}")
    return int(differs)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

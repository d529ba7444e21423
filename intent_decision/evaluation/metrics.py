"""The paper's three evaluation metrics (Section IV-B), with 95 % confidence intervals.

* **success rate**: share of episodes whose outcome is ``"success"``;
* **efficiency**: mean over *successful* episodes of ``(t_max - t) / (t_max - t_min)``
  clipped to [0, 1], ``t`` the completion time;
* **safety**: share of episodes without a collision with an SV *or* the road boundary
  (an off-road episode is unsafe; a timeout is safe).

Rates get a Wilson score interval; efficiency a Student-t interval on the mean of the
per-episode efficiencies (clipped to [0, 1]; a single success gives a degenerate
interval equal to the value, none gives ``None``).

Per-scenario thresholds (see :mod:`intent_decision.scenarios.config`): straight_road
t_min 20 s / t_max 60 s, intersection_v0 and intersection_v1 8 s / 20 s, roundabout
7 s / 25 s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

Z95 = 1.959963984540054


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one evaluation episode."""

    seed: int
    outcome: str
    """``"success"``, ``"collision"``, ``"offroad"`` or ``"timeout"``."""
    success: bool
    collision: bool
    offroad: bool
    timeout: bool
    time: float
    """Episode duration [s] (completion time for a success)."""
    return_: float
    """Undiscounted sum of rewards (``"return"`` in :meth:`to_dict`)."""
    steps: int

    @classmethod
    def from_outcome(
        cls, seed: int, outcome: str, time: float, return_: float = 0.0, steps: int = 0
    ) -> EpisodeResult:
        """Build from the outcome string (flags derived from it)."""
        if outcome not in ("success", "collision", "offroad", "timeout"):
            raise ValueError(f"unknown outcome {outcome!r}")
        return cls(
            seed=int(seed),
            outcome=outcome,
            success=outcome == "success",
            collision=outcome == "collision",
            offroad=outcome == "offroad",
            timeout=outcome == "timeout",
            time=float(time),
            return_=float(return_),
            steps=int(steps),
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["return"] = d.pop("return_")
        return d


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``(0, 1)`` for ``n == 0``)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def efficiency(t: float, t_min: float, t_max: float) -> float:
    """``(t_max - t) / (t_max - t_min)`` clipped to [0, 1]."""
    if t_max <= t_min:
        raise ValueError(f"t_max ({t_max}) must exceed t_min ({t_min})")
    return min(1.0, max(0.0, (t_max - t) / (t_max - t_min)))


def t_interval(values: Sequence[float]) -> tuple[float, float] | None:
    """95 % Student-t interval of the mean (clipped to [0, 1]); ``None`` if empty."""
    n = len(values)
    if n == 0:
        return None
    mean = sum(values) / n
    if n == 1:
        return (mean, mean)
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    from scipy import stats  # here: importing it costs ~1 s, the CLI starts without it

    half = float(stats.t.ppf(0.975, n - 1)) * math.sqrt(var / n)
    return (max(0.0, mean - half), min(1.0, mean + half))


def summarize(results: Sequence[EpisodeResult], t_min: float, t_max: float) -> dict[str, Any]:
    """Success rate, efficiency and safety (fractions in [0, 1]) with 95 % CIs.

    Keys: ``episodes``, ``success_rate``, ``success_ci`` (Wilson), ``efficiency``
    (``None`` without successes), ``efficiency_ci`` (Student t), ``safety``,
    ``safety_ci`` (Wilson), ``collisions``, ``offroads``, ``timeouts``, ``mean_return``,
    ``mean_time``, ``t_min``, ``t_max``, ``ci_method``.
    """
    n = len(results)
    if n == 0:
        raise ValueError("no episodes to summarize")
    n_success = sum(r.success for r in results)
    n_safe = sum(not (r.collision or r.offroad) for r in results)
    effs = [efficiency(r.time, t_min, t_max) for r in results if r.success]
    return {
        "episodes": n,
        "success_rate": n_success / n,
        "success_ci": list(wilson_interval(n_success, n)),
        "efficiency": (sum(effs) / len(effs)) if effs else None,
        "efficiency_ci": (list(ci) if (ci := t_interval(effs)) is not None else None),
        "safety": n_safe / n,
        "safety_ci": list(wilson_interval(n_safe, n)),
        "successes": n_success,
        "collisions": sum(r.collision for r in results),
        "offroads": sum(r.offroad for r in results),
        "timeouts": sum(r.timeout for r in results),
        "mean_return": sum(r.return_ for r in results) / n,
        "mean_time": sum(r.time for r in results) / n,
        "t_min": float(t_min),
        "t_max": float(t_max),
        "ci_method": "95%: Wilson score for success/safety, Student t for efficiency",
    }


def table_row(method: str, summary: dict[str, Any]) -> str:
    """One markdown row in the paper's Table II format (percentages, one decimal).

    ``| method | succ.(%) | eff.(%) | safety(%) |``; efficiency ``-`` without successes.
    """
    eff = summary["efficiency"]
    eff_s = "-" if eff is None else f"{100 * eff:.1f}"
    return (
        f"| {method} | {100 * summary['success_rate']:.1f} | {eff_s} | "
        f"{100 * summary['safety']:.1f} |"
    )


def format_summary(summary: dict[str, Any]) -> str:
    """One human-readable line: each metric in percent with its 95% interval."""

    def pct(name: str, ci: str) -> str:
        value = summary.get(name)
        if value is None:
            return f"{name} -"
        lo, hi = summary.get(ci) or (value, value)
        return f"{name} {100 * value:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"

    return (
        f"{summary['episodes']} episodes: "
        + ", ".join(
            (
                pct("success_rate", "success_ci"),
                pct("efficiency", "efficiency_ci"),
                pct("safety", "safety_ci"),
            )
        )
        + f" (95% CI); {summary['collisions']} collisions, {summary['offroads']} off-road, "
        f"{summary['timeouts']} timeouts"
    )


TABLE_HEADER = "| method | succ.(%) | eff.(%) | safety(%) |\n|---|---|---|---|"
"""Header of the markdown table :func:`table_row` rows belong to."""

"""Metrics on hand-made episode lists (exact numbers)."""

from __future__ import annotations

import pytest

from intent_decision.evaluation.metrics import (
    EpisodeResult,
    efficiency,
    summarize,
    table_row,
    wilson_interval,
)


def ep(seed, outcome, time, ret=0.0):
    return EpisodeResult.from_outcome(seed, outcome, time, ret, int(time * 5))


def test_efficiency_clipped():
    assert efficiency(12.0, 10.0, 20.0) == pytest.approx(0.8)
    assert efficiency(5.0, 10.0, 20.0) == 1.0
    assert efficiency(25.0, 10.0, 20.0) == 0.0
    with pytest.raises(ValueError):
        efficiency(1.0, 20.0, 10.0)


def test_wilson_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.49016, abs=1e-4) and hi == pytest.approx(0.94331, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == 1.0


def test_summarize_exact():
    results = [
        ep(0, "success", 12.0, 3.0),  # eff 0.8
        ep(1, "success", 15.0, 1.0),  # eff 0.5
        ep(2, "success", 25.0, 1.0),  # eff 0 (clipped)
        ep(3, "collision", 4.0, -5.0),
        ep(4, "offroad", 2.0, -1.0),  # unsafe too
        ep(5, "timeout", 20.0, 0.0),  # safe, not a success
    ]
    s = summarize(results, t_min=10.0, t_max=20.0)
    assert s["episodes"] == 6
    assert s["success_rate"] == pytest.approx(0.5)
    assert s["efficiency"] == pytest.approx((0.8 + 0.5 + 0.0) / 3)
    assert s["safety"] == pytest.approx(4 / 6)
    assert (s["collisions"], s["offroads"], s["timeouts"]) == (1, 1, 1)
    assert s["mean_return"] == pytest.approx(-1 / 6)
    assert s["success_ci"] == pytest.approx(list(wilson_interval(3, 6)))
    lo, hi = s["efficiency_ci"]
    # Student t, n=3: mean 0.4333, sd 0.4041, t(0.975, 2) = 4.3027 -> half width 1.0039
    assert lo == 0.0 and hi == 1.0
    assert table_row("ours", s) == "| ours | 50.0 | 43.3 | 66.7 |"


def test_summarize_t_interval_and_no_success():
    s = summarize([ep(i, "success", t) for i, t in enumerate([12, 14, 16, 18])], 10, 20)
    # effs 0.8 0.6 0.4 0.2: mean 0.5, sd 0.2582, se 0.1291, t(0.975,3)=3.1824
    assert s["efficiency"] == pytest.approx(0.5)
    assert s["efficiency_ci"] == pytest.approx([0.5 - 0.41084, 0.5 + 0.41084], abs=1e-4)
    none = summarize([ep(0, "collision", 3.0)], 10, 20)
    assert none["efficiency"] is None and none["efficiency_ci"] is None
    assert none["safety"] == 0.0 and table_row("x", none) == "| x | 0.0 | - | 0.0 |"
    with pytest.raises(ValueError):
        summarize([], 10, 20)
    with pytest.raises(ValueError):
        EpisodeResult.from_outcome(0, "crash", 1.0)
    assert ep(0, "success", 1.0).to_dict()["return"] == 0.0

"""Prediction error against the horizon, ours vs constant velocity, one panel per scenario.

    python scripts/plot_prediction.py results/prediction --out results/prediction_by_horizon.png

Reads the ``intent-decision evaluate --prediction-error`` reports in the folder (named
``SCENARIO_..._seed<K>.json``, as ``scripts/prediction_errors.sh`` writes them) and
draws, per scenario, the mean position error at each step of the 3.2 s horizon: the
mean over seeds as a line, the range over seeds as a band.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from intent_decision.scenarios import scenario_names

SCENARIOS = tuple(scenario_names())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--out", type=Path, default=Path("results/prediction_by_horizon.png"))
    args = parser.parse_args(argv)
    curves: dict[str, dict[str, list[list[float]]]] = defaultdict(lambda: defaultdict(list))
    dt = 0.2
    for path in sorted(args.folder.glob("*.json")):
        scenario = next((s for s in SCENARIOS if path.stem.startswith(s + "_")), None)
        pred = json.loads(path.read_text()).get("prediction")
        if scenario is None or pred is None or not pred["predictor"].get("by_step_m"):
            continue
        dt = pred["horizon_s"] / pred["horizon_steps"]
        curves[scenario]["ours (spectrum attention net)"].append(pred["predictor"]["by_step_m"])
        curves[scenario]["constant velocity"].append(pred["constant_velocity"]["by_step_m"])
    if not curves:
        parser.error(f"no --prediction-error reports with per-step errors in {args.folder}")
    fig, axes = plt.subplots(1, len(curves), figsize=(4 * len(curves), 3.4), squeeze=False)
    for ax, scenario in zip(axes[0], [s for s in SCENARIOS if s in curves], strict=False):
        for (name, runs), color in zip(curves[scenario].items(), ("C0", "C1"), strict=False):
            data = np.asarray(runs)
            t = dt * np.arange(1, data.shape[1] + 1)
            ax.plot(t, data.mean(0), color=color, label=f"{name} ({len(runs)} seeds)")
            ax.fill_between(t, data.min(0), data.max(0), color=color, alpha=0.2)
        ax.set_title(scenario)
        ax.set_xlabel("prediction horizon [s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("mean position error [m]")
    axes[0][0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Learning curves from run directories (paper Fig. 2 style).

Reads each run's ``metrics.csv`` (format in :mod:`intent_decision.learning`), keeps only
rows of strictly increasing ``global_step`` (a log that a resume of an earlier version
left with repeated steps: the rows written last win, :func:`curve`), drops rows where the
metric is empty, smooths with a Savitzky-Golay filter
(``scipy.signal.savgol_filter``, polynomial order 2, window shrunk to the number of
points) and draws episodic return and success rate against environment steps, one line
per run (raw values faint behind the smoothed line); given the seconds an environment step
simulates, a second axis on top gives the simulated time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from intent_decision.learning import drop_superseded_rows, read_metrics

PANELS: tuple[tuple[str, str], ...] = (
    ("charts/episodic_return", "episodic return"),
    ("charts/success_rate", "success rate"),
)


def smooth(values: np.ndarray, window: int = 21, polyorder: int = 2) -> np.ndarray:
    """Savitzky-Golay smoothing; the window is made odd and at most ``len(values)``."""
    from scipy.signal import savgol_filter

    values = np.asarray(values, dtype=float)
    n = len(values)
    w = min(window, n if n % 2 else n - 1)
    if w < 3 or w <= polyorder:
        return values
    return savgol_filter(values, w, min(polyorder, w - 1))


def curve(cols: dict[str, list[float]], column: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` of ``column`` in the columns of a ``metrics.csv``: the rows of
    strictly increasing steps (:func:`~intent_decision.learning.drop_superseded_rows`)
    where the metric was measured; empty arrays if it never was."""
    cols = drop_superseded_rows(cols)
    x = np.asarray(cols["global_step"], dtype=float)
    y = np.asarray(cols.get(column, [math.nan] * len(x)), dtype=float)
    ok = ~np.isnan(y)
    return x[ok], y[ok]


def run_label(run_dir: Path) -> str:
    """``<parent>/<name>`` of a run dir (e.g. ``straight_road/ours_s0``)."""
    return f"{run_dir.parent.name}/{run_dir.name}" if run_dir.parent.name else run_dir.name


def plot_runs(
    run_dirs: list[str | Path],
    out: str | Path,
    window: int = 21,
    title: str | None = None,
    step_s: float | None = None,
) -> Path:
    """Draw the learning curves of ``run_dirs`` into ``out`` (png/pdf/svg), one line per run
    (``step_s``: see :func:`plot_groups`)."""
    return plot_groups({run_label(Path(d)): [d] for d in run_dirs}, out, window, title, step_s)


def plot_groups(
    groups: dict[str, list[str | Path]],
    out: str | Path,
    window: int = 21,
    title: str | None = None,
    step_s: float | None = None,
) -> Path:
    """Learning curves with one line per group (e.g. a method over its training seeds).

    Each run is smoothed on its own; a group of one run is drawn with its raw values faint
    behind, a group of several as the mean over runs (on the steps all of them reached)
    with a min-max band. The legend gives the number of runs. ``step_s``: the simulated
    time of one environment step [s] (1 / the policy frequency), for an axis of simulated
    seconds on top (the budget as rl-agents counts it); None: none.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loaded = {label: [read_metrics(p) for p in paths] for label, paths in groups.items()}
    fig, axes = plt.subplots(1, len(PANELS), figsize=(5 * len(PANELS), 3.6))
    for ax, (column, label) in zip(axes, PANELS, strict=True):
        for name, runs in loaded.items():
            curves = []
            for cols in runs:
                x, y = curve(cols, column)
                if len(x):
                    curves.append((x, y))
            if not curves:
                continue
            legend = f"{name} (n={len(curves)})" if len(groups[name]) > 1 else name
            if len(curves) == 1:
                x, y = curves[0]
                (line,) = ax.plot(x, smooth(y, window), label=legend)
                ax.plot(x, y, color=line.get_color(), alpha=0.2, linewidth=0.8)
                continue
            grid = np.linspace(max(c[0][0] for c in curves), min(c[0][-1] for c in curves), 100)
            ys = np.stack([np.interp(grid, cx, smooth(cy, window)) for cx, cy in curves])
            (line,) = ax.plot(grid, ys.mean(0), label=legend)
            ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.2, color=line.get_color())
        ax.set_xlabel("environment steps")
        if step_s is not None:
            top = ax.secondary_xaxis("top", functions=(lambda x: x * step_s, lambda t: t / step_s))
            top.set_xlabel("simulated time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out

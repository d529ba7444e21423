"""Training: joint PPO + spectrum-attention learner, baselines, learning-curve plots.

Run directory layout (ours and the SB3 baselines alike)::

    <run_dir>/config.yaml        the full run config
    <run_dir>/metrics.csv        learning curves (format below)
    <run_dir>/tb/                TensorBoard event files (same metric names)
    <run_dir>/checkpoints/       step_<global_step>.pt periodic, latest.pt (resume)
    <run_dir>/final.pt           final checkpoint (SB3 baselines: final.zip)

``metrics.csv`` format (written by :class:`MetricsLogger`, read by
:mod:`intent_decision.learning.plot`): a header row, then one row per logging point (for
our learner: once per rollout/update). Column ``global_step`` (int, environment steps
summed over all envs so far) comes first, then the metric names of :data:`CSV_COLUMNS`;
an empty cell means "not measured at this row" (e.g. no episode ended during that
rollout, or a loss the method does not have). Episode metrics are means over the
episodes that *ended* since the previous row:

=========================  =============================================================
column                     meaning
=========================  =============================================================
global_step                env steps so far (all envs)
time                       wall-clock seconds since the run started
charts/episodic_return     mean undiscounted episode return
charts/episodic_length     mean episode length [steps]
charts/success_rate        fraction of episodes with ``info["outcome"] == "success"``
charts/episodes            episodes ended so far (cumulative)
charts/sps                 env steps per second since the run started
losses/pred                prediction loss L_pred (ours only)
losses/policy              PPO-clip policy loss (negated objective)
losses/value               value MSE
losses/entropy             mean policy entropy
losses/approx_kl           approximate KL(old || new), (r - 1) - log r estimator
losses/clipfrac            fraction of ratios outside [1 - ε, 1 + ε]
=========================  =============================================================
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

CSV_COLUMNS: tuple[str, ...] = (
    "global_step",
    "time",
    "charts/episodic_return",
    "charts/episodic_length",
    "charts/success_rate",
    "charts/episodes",
    "charts/sps",
    "losses/pred",
    "losses/policy",
    "losses/value",
    "losses/entropy",
    "losses/approx_kl",
    "losses/clipfrac",
)
"""Columns of ``metrics.csv``, in order."""

METRICS_CSV = "metrics.csv"


class MetricsLogger:
    """Writes metrics rows to ``<run_dir>/metrics.csv`` and TensorBoard ``<run_dir>/tb``.

    :param run_dir: the run directory.
    :param tensorboard: also write TensorBoard events.
    :param append: keep an existing CSV (``--resume``) instead of starting a new one.
    """

    def __init__(self, run_dir: str | Path, tensorboard: bool = True, append: bool = False):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.run_dir / METRICS_CSV
        new = not (append and self.csv_path.is_file())
        self._file = self.csv_path.open("w" if new else "a", newline="")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(CSV_COLUMNS)
            self._file.flush()
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tb"))

    def log(self, global_step: int, metrics: dict[str, Any]) -> None:
        """One row; unknown metric names go to TensorBoard only; None/NaN -> empty cell."""
        row: list[Any] = [int(global_step)]
        for name in CSV_COLUMNS[1:]:
            value = metrics.get(name)
            ok = value is not None and not (isinstance(value, float) and math.isnan(value))
            row.append(f"{float(value):.6g}" if ok else "")
        self._csv.writerow(row)
        self._file.flush()
        if self._tb is not None:
            for name, value in metrics.items():
                if value is None or (isinstance(value, float) and math.isnan(value)):
                    continue
                self._tb.add_scalar(name, float(value), int(global_step))
            self._tb.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(path: str | Path) -> dict[str, list[float]]:
    """Columns of a ``metrics.csv`` (or of ``<run_dir>/metrics.csv``) as float lists
    (empty cells -> NaN)."""
    path = Path(path)
    if path.is_dir():
        path = path / METRICS_CSV
    if not path.is_file():
        raise FileNotFoundError(f"no metrics CSV: {path}")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or "global_step" not in reader.fieldnames:
            raise ValueError(f"{path}: not a metrics CSV (no global_step column)")
        cols: dict[str, list[float]] = {name: [] for name in reader.fieldnames}
        for row in reader:
            for name in reader.fieldnames:
                cell = row.get(name) or ""
                cols[name].append(float(cell) if cell.strip() else math.nan)
    return cols

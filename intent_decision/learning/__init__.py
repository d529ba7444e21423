"""Training: joint PPO + spectrum-attention learner, baselines, learning-curve plots.

Modules (each imports only those above it in this list, and the layers below learning):

* :mod:`~intent_decision.learning.config`: the run config (:class:`JointPPOConfig`);
* :mod:`~intent_decision.learning.workers`, :mod:`~intent_decision.learning.targets`,
  :mod:`~intent_decision.learning.rollout`: the envs, what a rollout trains on (GAE,
  prediction targets), one process's rollout collection and storage;
* :mod:`~intent_decision.learning.sliced_collector`,
  :mod:`~intent_decision.learning.ray_collectors`,
  :mod:`~intent_decision.learning.collectors`: the run's envs split between processes or
  Ray actors, and :func:`~intent_decision.learning.collectors.make_collector`;
* :mod:`~intent_decision.learning.predictor_worker`,
  :mod:`~intent_decision.learning.ppo_update`: the joint update of Algorithm 1
  (:class:`~intent_decision.learning.ppo_update.JointUpdate`, its predictor's steps in a
  subprocess);
* :mod:`~intent_decision.learning.learner_checkpoint`: the learner's checkpoints and
  resume state;
* :mod:`~intent_decision.learning.joint_ppo`: the learner
  (:class:`~intent_decision.learning.joint_ppo.JointPPO`: rollouts, updates, logging,
  checkpoints, exact resume);
* :mod:`~intent_decision.learning.transitions`: the same update on the ROS trainer
  node's recorded transitions;
* :mod:`~intent_decision.learning.teacher`: the DAgger warm start of ``ours_teacher``;
* :mod:`~intent_decision.learning.sb3_observations`,
  :mod:`~intent_decision.learning.sb3_policy`, :mod:`~intent_decision.learning.baselines`:
  the Stable-Baselines3 baselines (observations, trained policy, training);
* :mod:`~intent_decision.learning.plot`, :mod:`~intent_decision.learning.commands`: the
  learning curves, the ``train`` / ``teach`` / ``plot`` commands.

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

``global_step`` strictly increases down the file: on ``--resume`` the logger first drops
the rows logged after the checkpoint it resumes from (:func:`truncate_metrics`), which the
resumed run logs again. :func:`increasing_rows` repairs a log that a resume of an earlier
version left with repeated steps (the rows written last win).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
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
    :param resume_step: with ``append``, the ``global_step`` of the checkpoint the run
        resumes from: the CSV's rows after it are dropped first (:func:`truncate_metrics`)
        and TensorBoard hides its events after it (``purge_step``), since the resumed run
        logs those steps again.
    """

    def __init__(
        self,
        run_dir: str | Path,
        tensorboard: bool = True,
        append: bool = False,
        resume_step: int | None = None,
    ):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.run_dir / METRICS_CSV
        new = not (append and self.csv_path.is_file())
        if append and resume_step is not None and not new:
            truncate_metrics(self.csv_path, resume_step)
        self._file = self.csv_path.open("w" if new else "a", newline="")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(CSV_COLUMNS)
            self._file.flush()
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            purge = None if not append or resume_step is None else int(resume_step) + 1
            self._tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=purge)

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
        """Close the CSV and the TensorBoard writer."""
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


def increasing_rows(steps: Sequence[float]) -> list[int]:
    """Indices of the rows to keep so that ``steps`` strictly increase, a row being dropped
    when a later one has the same or a smaller step (the later rows were logged again
    after a resume: they win). A NaN step drops its row.

    ``[512, 1024, 1536, 1536, 2048]`` keeps rows 0, 1, 3, 4.
    """
    keep: list[int] = []
    for i, step in enumerate(steps):
        if math.isnan(step):
            continue
        while keep and steps[keep[-1]] >= step:
            keep.pop()
        keep.append(i)
    return keep


def drop_superseded_rows(cols: dict[str, list[float]]) -> dict[str, list[float]]:
    """The columns of :func:`read_metrics` with only the :func:`increasing_rows` (a copy)."""
    keep = increasing_rows(cols["global_step"])
    return {name: [values[i] for i in keep] for name, values in cols.items()}


def _row_step(line: str, n_columns: int) -> float | None:
    """``global_step`` of one CSV data line, None if the line is cut short or unreadable."""
    cells = next(csv.reader([line]), [])
    if len(cells) != n_columns or not line.endswith("\n"):
        return None
    try:
        return float(cells[0])
    except ValueError:
        return None


def truncate_metrics(path: str | Path, last_step: int) -> int:
    """Keep only the rows of a ``metrics.csv`` up to ``global_step == last_step`` (what a
    run resumed from the checkpoint of that step logs anew comes after), and of those the
    :func:`increasing_rows`; a line cut short (a run killed mid-write) goes too. The kept
    lines are unchanged; the file is replaced atomically.

    :return: the number of data rows dropped.
    """
    path = Path(path)
    with path.open(newline="") as fh:
        lines = fh.read().splitlines(keepends=True)
    if not lines:
        return 0
    header, rows = lines[0], lines[1:]
    n_columns = len(next(csv.reader([header])))
    steps = [_row_step(line, n_columns) for line in rows]
    candidates = [i for i, s in enumerate(steps) if s is not None and s <= last_step]
    kept = [candidates[j] for j in increasing_rows([float(steps[i]) for i in candidates])]
    if len(kept) == len(rows):
        return 0
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        fh.write(header if header.endswith("\n") else header + "\r\n")  # csv's terminator
        fh.writelines(rows[i] for i in kept)
    tmp.replace(path)
    return len(rows) - len(kept)

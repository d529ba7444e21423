"""Run a list of training runs as Ray tasks: :func:`execute_runs`.

Local by default: ``ray.init()`` starts a private Ray on this machine with one CPU per core (no
dashboard; its logs and sockets under Ray's temp dir, ``/tmp/ray``), so as many runs go at
once as there are cores at one CPU per run. ``ClusterOptions.address`` joins a running
cluster instead (``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on
the others; every node needs this package installed, and a filesystem shared at the same
path for the run dirs if interrupted runs are to resume on another node).

Each run is a task that declares ``cpus_per_run`` CPUs and trains through
:func:`~intent_decision.distributed.runs.train_run`. Runs already finished on disk are
skipped without starting Ray at all; an interrupted run resumes from its last
checkpoint. A run that fails (an exception, or its worker dying) is submitted again up to
``max_retries`` times, each time resuming from its last checkpoint, and is then reported
as failed; the other runs go on. A task sends the files of its finished run back (final
checkpoint, sidecar, ``metrics.csv``, ``config.yaml``, evaluation report), and they are
written where they are missing, so the results land on this machine's disk even without
a shared filesystem. Progress: runs done / running / failed and env steps (from the
running runs' ``metrics.csv``).

The jobs log (:class:`JobsLog`, ``jobs_log``) gets a ``start`` line per attempt and an
``end`` line for every attempt's end: ``end rc=0`` (done), ``end rc=1 .. <error>``
(failed), ``end rc=130 .. interrupted (<why>)`` when the driver stops with runs in
flight (Ctrl-C; SIGTERM, which Ray's driver turns into ``SystemExit`` when it runs in
the main thread; an error of the driver's own). A driver killed outright writes
nothing, so the next :func:`execute_runs` on the same log first closes each attempt
left with a start line but no end line with an ``end unrecorded ..`` line.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import re
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from intent_decision.cli_args import forwarded
from intent_decision.distributed.runs import (
    RunSpec,
    check_spec,
    error_line,
    output_files,
    run_state,
    steps_done,
    train_run,
    write_output_files,
)


@dataclass
class ClusterOptions:
    """Where and how the runs execute."""

    address: str | None = None
    """Ray cluster to join (``HOST:6379`` as ``ray start --head`` prints it, ``auto`` for
    the one started on this machine); None: the cluster of ``RAY_ADDRESS`` if set, else
    a private local Ray started here (unless this process is connected already)."""
    num_cpus: int | None = None
    """CPUs of the local Ray (default: this machine's cores); not used with ``address``."""
    cpus_per_run: float = 1.0
    """CPUs each run declares (its task's ``num_cpus``): the cluster runs at most
    ``CPUs // cpus_per_run`` at once."""
    max_retries: int = 2
    """A failed run is submitted again this many times (resuming from its last
    checkpoint), then reported as failed."""
    max_concurrent: int | None = None
    """At most this many runs at once (default: as the declared CPUs allow)."""
    poll_s: float = 1.0
    """Seconds between progress updates."""


@dataclass
class RunReport:
    """What happened to one run of :func:`execute_runs`."""

    spec: RunSpec
    """The run."""
    status: str
    """``skipped`` (finished before), ``done`` (trained now), ``failed`` or, while the
    runs go on, ``pending``."""
    attempts: int = 0
    """Tasks started for it (0 when skipped)."""
    wall_s: float = 0.0
    """Wall time of its last attempt [s]."""
    resumed_from: int | None = None
    """The env step it resumed from (an interrupted run), else None."""
    error: str | None = None
    """The last attempt's error (one line) if it failed."""


class RunsFailedError(RuntimeError):
    """Some runs failed after their retries; ``reports`` holds every run's report."""

    def __init__(self, reports: list[RunReport]) -> None:
        self.reports = reports
        failed = [r for r in reports if r.status == "failed"]
        names = "; ".join(f"{r.spec.name}: {r.error}" for r in failed)
        super().__init__(f"{len(failed)} of {len(reports)} run(s) failed: {names}")


INTERRUPTED_RC = 130
"""The ``rc`` of an attempt's end line when the driver stopped with it in flight."""

_END = re.compile(
    r"^\S+ end (?:rc=\S+|unrecorded) (?P<tag>\S+ \S+ s\S+ \S+)(?: wall_s=\S+)?(?P<rest>.*)$"
)
"""An ``end`` line: its run's tag, then (``rest``) label, error or start time."""
_START = re.compile(r"^(?P<ts>\S+) start (?P<key>.+)$")
"""A ``start`` line: its timestamp and attempt key (:func:`attempt_key`)."""


def run_tag(spec: RunSpec) -> str:
    """``<method> <scenario> s<seed> <timesteps>``: how the jobs log names a run."""
    return f"{spec.method} {spec.scenario} s{spec.seed} {spec.timesteps}"


def attempt_key(spec: RunSpec) -> str:
    """What names an attempt of ``spec`` in the jobs log: its :func:`run_tag`, then the
    sweep label if any."""
    return f"{run_tag(spec)} {spec.label}" if spec.label else run_tag(spec)


def unended_attempts(lines: Sequence[str]) -> list[tuple[str, str]]:
    """``(start timestamp, attempt key)`` of every ``start`` line of a jobs log that no
    later ``end`` line closes, in log order. An end line closes the oldest open start of
    the longest key it begins with (its tag, then label and error follow)."""
    open_starts: list[tuple[str, str]] = []
    for line in lines:
        line = line.rstrip("\n")
        start = _START.match(line)
        if start:
            open_starts.append((start["ts"], start["key"]))
            continue
        end = _END.match(line)
        if not end:
            continue
        text = end["tag"] + end["rest"]
        fits = [
            (len(key), -i)
            for i, (_, key) in enumerate(open_starts)
            if text == key or text.startswith(key + " ")
        ]
        if fits:
            open_starts.pop(-max(fits)[1])
    return open_starts


class JobsLog:
    """The jobs log of :func:`execute_runs` (module doc); ``path`` None: nothing written.

    ``scripts/summarize_jobs.py`` reads its ``end rc=0`` lines.
    """

    def __init__(self, path: str | Path | None) -> None:
        self.path = None if path is None else Path(path)

    def write(self, line: str) -> None:
        """Append ``<timestamp> <line>``."""
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as fh:
            fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')} {line}\n")

    def start(self, spec: RunSpec) -> None:
        """An attempt of ``spec`` starts."""
        self.write(f"start {attempt_key(spec)}")

    def end(self, rc: int, spec: RunSpec, wall_s: float, error: str | None = None) -> None:
        """An attempt of ``spec`` ended with ``rc`` (0 done) after ``wall_s`` seconds."""
        extra = "".join(f" {x}" for x in (spec.label, error) if x)
        self.write(f"end rc={rc} {run_tag(spec)} wall_s={wall_s:.0f}{extra}")

    def interrupted(self, spec: RunSpec, wall_s: float, why: str) -> None:
        """An attempt of ``spec`` was in flight when the driver stopped (it was cancelled;
        the run resumes from its last checkpoint next time)."""
        self.end(INTERRUPTED_RC, spec, wall_s, f"interrupted ({why})")

    def close_unended(self) -> int:
        """Close every attempt of the log left without an end line (its driver was killed
        outright) with ``end unrecorded <key> started=<its start>``; returns how many."""
        if self.path is None or not self.path.is_file():
            return 0
        missing = unended_attempts(self.path.read_text().splitlines())
        for started, key in missing:
            self.write(f"end unrecorded {key} started={started} (the driver left no end line)")
        return len(missing)


def _why(exc: BaseException) -> str:
    """How an interruption of the driver is named in the jobs log."""
    if isinstance(exc, KeyboardInterrupt):
        return "KeyboardInterrupt"
    if isinstance(exc, SystemExit):
        return f"SystemExit {exc.code}"
    return error_line(exc)


def run_task(spec: dict[str, Any]) -> dict[str, Any]:
    """The body of one run's Ray task: train it, send its files back."""
    run = RunSpec(**spec)
    result = train_run(run)
    result["files"] = output_files(run)
    return result


def start_ray(options: ClusterOptions) -> bool:
    """Connect to the cluster of ``options`` (or start a local Ray); True if this call
    started it (and so should shut it down)."""
    import ray

    if ray.is_initialized():
        return False
    # the accelerator-env warning of Ray 2.x: this code declares CPUs only
    os.environ.setdefault("RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO", "0")
    kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,  # each run writes <run_dir>/train.log
        "logging_level": logging.WARNING,
    }
    address = options.address or os.environ.get("RAY_ADDRESS") or None
    if address:
        ray.init(address=address, **kwargs)
    else:
        # a private single-machine instance (not a `ray start` one): no token to set up
        os.environ.setdefault("RAY_AUTH_MODE", "disabled")
        ray.init(address="local", num_cpus=options.num_cpus or os.cpu_count() or 1, **kwargs)
    return True


def _concurrency(options: ClusterOptions) -> int:
    import ray

    cpus = float(ray.cluster_resources().get("CPU", 1.0))
    limit = max(1, int(cpus // max(options.cpus_per_run, 1e-9)))
    return min(limit, options.max_concurrent) if options.max_concurrent else limit


def execute_runs(
    specs: Sequence[RunSpec],
    options: ClusterOptions | None = None,
    progress: bool = True,
    jobs_log: str | Path | None = None,
    on_poll: Callable[[dict[str, Any]], None] | None = None,
) -> list[RunReport]:
    """Train every run of ``specs`` that is not finished, as Ray tasks (module doc).

    :param jobs_log: append ``start`` / ``end rc=.. wall_s=..`` lines per attempt here
        (:class:`JobsLog`; ``scripts/summarize_jobs.py`` reads them); attempts an earlier
        driver left without an end line are closed first.
    :param on_poll: called after every progress update with ``{"done", "running",
        "failed", "steps"}`` (run names and env steps).
    :return: one report per spec, in order; failed runs are reported, not raised.
    """
    options = options or ClusterOptions()
    specs = list(specs)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError("two runs of the plan have the same name")
    for spec in specs:
        check_spec(spec)
    jobs = JobsLog(jobs_log)
    jobs.close_unended()
    reports = [RunReport(spec, "skipped") for spec in specs]
    todo = deque(i for i, spec in enumerate(specs) if run_state(spec) != "finished")
    for i in todo:
        reports[i].status = "pending"
    if not todo:
        return reports
    import ray

    started_ray = start_ray(options)
    try:
        _run_all(specs, reports, todo, options, jobs, progress, on_poll)
    finally:
        if started_ray:
            ray.shutdown()
    return reports


def _run_all(
    specs: list[RunSpec],
    reports: list[RunReport],
    todo: deque[int],
    options: ClusterOptions,
    jobs: JobsLog,
    progress: bool,
    on_poll: Callable[[dict[str, Any]], None] | None,
) -> None:
    """The loop of :func:`execute_runs` on a connected Ray: submit, wait, retry, report.
    If it is left by an exception (the driver interrupted), the runs in flight are
    cancelled and their attempts logged as interrupted."""
    import ray
    from tqdm import tqdm

    runs = _Runs(specs, reports, todo, jobs, ray.remote(max_retries=0)(run_task))
    bar = tqdm(
        total=len(specs),
        initial=len(specs) - len(todo),
        desc="runs",
        unit="run",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        while todo or runs.inflight:
            runs.submit(_concurrency(options), options.cpus_per_run)
            ready, _ = ray.wait(list(runs.inflight), num_returns=1, timeout=options.poll_s)
            for ref in ready:
                if runs.receive(ref, options.max_retries):
                    bar.update()
            poll = runs.poll()
            bar.set_postfix_str(
                f"running {len(poll['running'])}, failed {len(poll['failed'])}, "
                f"steps {poll['steps'] / 1000:.1f}k/{runs.total_steps / 1000:.1f}k"
            )
            if on_poll is not None:
                on_poll(poll)
    except BaseException as exc:
        _cancel(runs.inflight, specs, reports, runs.begun, jobs, _why(exc))
        raise
    finally:
        bar.close()


class _Runs:
    """The runs of one :func:`_run_all`: those to submit (``todo``, indices into ``specs``
    and ``reports``), those in flight (Ray object ref -> index), the failed and done."""

    def __init__(
        self,
        specs: list[RunSpec],
        reports: list[RunReport],
        todo: deque[int],
        jobs: JobsLog,
        task: Any,
    ) -> None:
        self.specs, self.reports, self.todo, self.jobs, self.task = specs, reports, todo, jobs, task
        self.inflight: dict[Any, int] = {}
        self.begun: dict[int, float] = {}
        self.failed: list[int] = []
        self.done_now: list[int] = []
        self.total_steps = sum(int(s.timesteps) for s in specs)

    def submit(self, limit: int, cpus_per_run: float) -> None:
        """Start runs of ``todo`` until ``limit`` are in flight."""
        while self.todo and len(self.inflight) < limit:
            i = self.todo.popleft()
            spec = self.specs[i]
            self.reports[i].attempts += 1
            ref = self.task.options(num_cpus=cpus_per_run, name=spec.name).remote(spec.to_dict())
            self.inflight[ref] = i
            self.begun[i] = time.time()
            self.jobs.start(spec)

    def receive(self, ref: Any, max_retries: int) -> bool:
        """The end of the attempt of ``ref``: its files written (done), or the run back in
        ``todo`` (retried from its last checkpoint) or failed; True if the run ended (done
        or failed)."""
        import ray

        i = self.inflight.pop(ref)
        spec, report = self.specs[i], self.reports[i]
        report.wall_s = time.time() - self.begun[i]
        try:
            result = ray.get(ref)
        except Exception as exc:  # the run's error, or its worker's death
            report.error = error_line(exc)
            self.jobs.end(1, spec, report.wall_s, report.error)
            if report.attempts <= max_retries:
                self.todo.appendleft(i)  # again, from its last checkpoint
                return False
            report.status = "failed"
            self.failed.append(i)
            return True
        write_output_files(result.pop("files", {}))
        report.status, report.error = "done", None
        report.resumed_from = result.get("resumed_from")
        self.done_now.append(i)
        self.jobs.end(0, spec, report.wall_s)
        return True

    def poll(self) -> dict[str, Any]:
        """``{"done", "running", "failed", "steps"}``: run names and env steps (the
        pending runs' from their ``metrics.csv``)."""
        specs = self.specs
        steps = sum(
            min(int(s.timesteps), steps_done(s)) if r.status == "pending" else int(s.timesteps)
            for s, r in zip(specs, self.reports, strict=True)
            if r.status != "failed"
        )
        return {
            "done": [specs[i].name for i in self.done_now],
            "running": [specs[i].name for i in self.inflight.values()],
            "failed": [specs[i].name for i in self.failed],
            "steps": steps,
        }


def _cancel(
    inflight: dict[Any, int],
    specs: list[RunSpec],
    reports: list[RunReport],
    begun: dict[int, float],
    jobs: JobsLog,
    why: str,
) -> None:
    """Cancel the runs in flight (they keep their last checkpoints: a rerun resumes) and
    log each attempt's end as interrupted."""
    import ray

    for ref, i in inflight.items():
        reports[i].wall_s = time.time() - begun[i]
        with contextlib.suppress(Exception):  # every attempt gets its line
            ray.cancel(ref, force=True)
        jobs.interrupted(specs[i], reports[i].wall_s, why)


def summary(reports: Sequence[RunReport]) -> str:
    """One line per run: status, attempts, wall time, resume step, error."""
    lines = []
    for r in reports:
        text = f"{r.status:8s} {r.spec.name}"
        if r.attempts:
            text += f" ({r.attempts} attempt{'s' if r.attempts > 1 else ''}, {r.wall_s:.0f} s"
            if r.resumed_from is not None:
                text += f", resumed at step {r.resumed_from}"
            text += ")"
        if r.error:
            text += f": {r.error}"
        lines.append(text)
    return "\n".join(lines)


# --------------------------------------------------------------------------- options


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """The Ray options of the commands that train many runs (``reproduce``, ``sweep``)."""
    g = p.add_argument_group("training on Ray (full mode)")
    g.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join (HOST:6379 from `ray start --head`, or auto); "
        "default: a local Ray with one CPU per core",
    )
    g.add_argument(
        "--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: the cores)"
    )
    g.add_argument(
        "--cpus-per-run",
        type=float,
        default=1.0,
        help="CPUs each training run declares (default 1: one run per core at once)",
    )
    g.add_argument(
        "--max-concurrent",
        type=int,
        default=None,
        help="at most this many runs at once (default: as the CPUs allow)",
    )
    g.add_argument(
        "--max-retries",
        type=int,
        default=2,
        help="a failed run is retried this many times from its last checkpoint (default 2)",
    )


def cluster_options(args: argparse.Namespace) -> ClusterOptions:
    """:class:`ClusterOptions` from the arguments of
    :func:`add_cluster_arguments` (a bad value: one-line ``ValueError``)."""
    if args.cpus_per_run <= 0:
        raise ValueError(f"--cpus-per-run must be > 0, got {args.cpus_per_run}")
    for name in ("num_cpus", "max_concurrent"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.max_retries < 0:
        raise ValueError(f"--max-retries must be >= 0, got {args.max_retries}")
    names = ("address", "num_cpus", "cpus_per_run", "max_concurrent", "max_retries")
    return ClusterOptions(**forwarded(args, *names))

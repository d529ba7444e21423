"""Evaluation harness: run a policy on a scenario's evaluation seeds and score it.

Deterministic by construction: episode ``k`` is reset with seed ``seed + k`` (checked to
lie in the evaluation range by :func:`intent_decision.seeding.check_eval_seeds`) and the
policy is reset with the same seed, so the same seeds and policy give identical numbers.
"""

from __future__ import annotations

import json
import time as _time
from pathlib import Path
from typing import Any

import gymnasium
from tqdm import tqdm

from intent_decision.evaluation.metrics import (
    TABLE_HEADER,
    EpisodeResult,
    summarize,
    table_row,
)
from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.evaluation.prediction import PredictionScorer
from intent_decision.policies import Policy, start_episode
from intent_decision.scenarios import get_scenario, make_env
from intent_decision.seeding import check_eval_seeds


def run_episode(env: gymnasium.Env, policy: Policy, seed: int) -> EpisodeResult:
    """Run one episode of ``env`` reset with ``seed`` (policy reset with it too)."""
    table, info = env.reset(seed=int(seed))
    start_episode(policy, env, seed)
    total, steps = 0.0, 0
    while True:
        table, reward, terminated, truncated, info = env.step(int(policy.act(table)))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            break
    outcome = info.get("outcome") or ("timeout" if truncated else "collision")
    return EpisodeResult.from_outcome(seed, outcome, float(info["time"]), total, steps)


def evaluate(
    scenario: str,
    policy: str | Policy,
    episodes: int = 100,
    seed: int = 10000,
    progress: bool = True,
    out: str | Path | None = None,
    method: str | None = None,
    prediction_error: bool = False,
    predictor: str | None = None,
    backend: str | None = None,
    **env_overrides: Any,
) -> dict[str, Any]:
    """Evaluate ``policy`` on ``episodes`` episodes of ``scenario`` seeded ``seed..``.

    :param policy: a :class:`~intent_decision.policies.Policy` or a spec for
        :func:`~intent_decision.policies.load_policy` (``random``, ``idle``, ``.pt``, ``.zip``).
    :param out: if given, write the result JSON there and the markdown row next to it
        (same path with ``.md``).
    :param method: name for the table row (default: the policy's name).
    :param prediction_error: also score the predictor's decoded futures against what the
        SVs then did (our method only; see :mod:`~intent_decision.evaluation.prediction`);
        adds ``prediction`` to the result. The decisions are the same either way.
    :param predictor: score this checkpoint's predictor instead of the policy's own, on
        the traffic ``policy`` drives (implies ``prediction_error``).
    :param backend: inference backend of ``.pt`` checkpoints (``numpy`` or ``torch``;
        default: the checkpoint's); the decisions agree (``bench``/tests), the speed differs.
    :param env_overrides: passed to :func:`~intent_decision.scenarios.make_env`.
    :returns: dict with ``scenario``, ``policy``, ``method``, ``seeds`` (first, count),
        ``summary`` (see :func:`~intent_decision.evaluation.metrics.summarize`),
        ``episodes`` (per-episode dicts), ``table_row`` and, with ``prediction_error``,
        ``prediction``.
    :raises ValueError: unknown scenario, bad seeds, unknown policy spec, or
        ``prediction_error`` for a policy without a predictor.
    """
    config = get_scenario(scenario).with_overrides(**env_overrides)
    seeds = check_eval_seeds(int(seed), int(episodes))
    spec = policy if isinstance(policy, str) else getattr(policy, "name", type(policy).__name__)
    pol = load_policy(policy, scenario, backend) if isinstance(policy, str) else policy
    method = method or str(getattr(pol, "name", spec))
    scorer = None
    if prediction_error or predictor is not None:
        from intent_decision.models.agent import IntentAgent

        agent = IntentAgent.load(predictor, scenario, backend) if predictor else None
        scorer = PredictionScorer(pol, agent)
    runner = scorer or pol
    # episodes finished by an interrupted run of the same evaluation (none with a scorer:
    # the prediction error needs every episode's traffic)
    partial = (
        _Partial(out, scenario, str(spec), seeds, env_overrides) if out and not scorer else None
    )
    results: list[EpisodeResult] = partial.load() if partial else []
    env = make_env(scenario, **env_overrides)
    started = _time.perf_counter()
    try:
        todo = seeds[len(results) :]
        bar = tqdm(todo, desc=f"{scenario}/{method}", disable=not progress, unit="ep")
        for s in bar:
            results.append(run_episode(env, runner, s))
            if scorer is not None:
                scorer.end_episode()
            if partial is not None:
                partial.append(results[-1])
    finally:
        env.close()
    wall = _time.perf_counter() - started
    report = _report(scenario, str(spec), method, seed, episodes, env_overrides, results, config)
    if scorer is not None:
        report["prediction"] = scorer.summary()
        if predictor is not None:
            report["prediction"]["predictor_checkpoint"] = str(predictor)
    if out is not None:
        write_report(report, out)
    if partial is not None:
        partial.remove()
    report["wall_s"] = wall  # not written: keeps the JSON identical between runs
    return report


class _Partial:
    """The finished episodes of an evaluation in progress, one JSON line each, beside
    ``out`` (``<out>.partial.jsonl``): a rerun of the same evaluation (same scenario,
    policy spec, seeds and overrides) continues after them; removed when it completes."""

    def __init__(self, out, scenario, policy, seeds, overrides) -> None:
        self.path = Path(str(out) + ".partial.jsonl")
        self.header = {
            "scenario": scenario,
            "policy": policy,
            "seeds": [int(seeds[0]), len(seeds)],
            "overrides": {k: _jsonable(v) for k, v in overrides.items()},
        }

    def load(self) -> list[EpisodeResult]:
        """The episodes a matching earlier run finished (else start the file afresh)."""
        done: list[EpisodeResult] = []
        if self.path.is_file():
            lines = self.path.read_text().splitlines()
            if lines and json.loads(lines[0]) == self.header:
                for line in lines[1:]:
                    try:
                        d = json.loads(line)
                    except json.JSONDecodeError:
                        break  # a line cut by the interruption
                    done.append(
                        EpisodeResult.from_outcome(
                            d["seed"], d["outcome"], d["time"], d["return"], d["steps"]
                        )
                    )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("w") as f:  # rewrite: drops a cut line or another run's file
            f.write(json.dumps(self.header) + "\n")
            for r in done:
                f.write(json.dumps(r.to_dict()) + "\n")
        return done

    def append(self, result: EpisodeResult) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(result.to_dict()) + "\n")

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def _report(scenario, spec, method, seed, episodes, overrides, results, config) -> dict:
    """The evaluation report of ``results`` (see :func:`evaluate`'s return value)."""
    summary = summarize(results, config.t_min, config.t_max)
    return {
        "scenario": scenario,
        "policy": spec,
        "method": method,
        "seeds": {"first": int(seed), "count": int(episodes)},
        "overrides": {k: _jsonable(v) for k, v in overrides.items()},
        "summary": summary,
        "episodes": [r.to_dict() for r in results],
        "table_row": table_row(method, summary),
    }


def write_report(report: dict[str, Any], out: str | Path) -> Path:
    """Write ``report`` as JSON to ``out`` and its Table II row to ``out`` with ``.md``."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {k: v for k, v in report.items() if k != "wall_s"}
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    path.with_suffix(".md").write_text(
        f"{report['scenario']}\n\n{TABLE_HEADER}\n{report['table_row']}\n"
    )
    return path


def _jsonable(value: Any) -> Any:
    try:
        json.dumps(value)
        return value
    except TypeError:
        return repr(value)

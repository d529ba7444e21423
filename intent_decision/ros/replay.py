"""Evaluation from a bag alone: outcomes and metrics, predictor ADE/FDE, planner agreement.

What it reads: ``episode_events`` (outcomes, metrics), ``vehicle_states`` (prediction
errors, agreement) and ``maneuver`` (agreement); other topics are counted and ignored.
The planner agreement replays the recorded states through the decision pipeline of any
policy spec ``evaluate`` takes for a checkpoint (``CKPT.pt``, ``CKPT.npz``,
``shield:CKPT[,options]``), each state at its recorded episode and step, telling the
pipeline after each one the maneuver the bag says was applied (what the stack's planner
itself followed).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from intent_decision.ros import bags, contracts


def episode_results(events: list[dict]) -> list:
    """EpisodeResult-like records of ``end`` events (evaluation's type when available)."""
    out = []
    for ev in sorted(events, key=lambda e: e["episode"]):
        if ev.get("event") != "end" or ev.get("episode", -1) < 0:
            continue
        o = ev["outcome"]
        fields = {
            "seed": int(ev["seed"]),
            "outcome": o,
            "success": o == "success",
            "collision": o == "collision",
            "offroad": o == "offroad",
            "timeout": o == "timeout",
            "time": float(ev["time"]),
            "return": float(ev["return"]),
            "steps": int(ev["steps"]),
        }
        out.append(_make_result(fields))
    return out


def _make_result(fields: dict):
    from intent_decision.evaluation.metrics import EpisodeResult

    return EpisodeResult.from_outcome(
        fields["seed"], fields["outcome"], fields["time"], fields["return"], fields["steps"]
    )


def summary_of(results: list, scenario: str, overrides: dict | None = None) -> dict:
    """``evaluation.metrics.summarize`` over the results, as ``evaluate`` computes it."""
    from intent_decision.evaluation.metrics import summarize
    from intent_decision.scenarios import get_scenario

    cfg = get_scenario(scenario).with_overrides(**(overrides or {}))
    return dict(summarize(results, cfg.t_min, cfg.t_max))


def analyse_bag(
    path: str | Path,
    scenario: str | None = None,
    predictor_checkpoint: str | None = None,
    policy: str | None = None,
) -> dict:
    """Everything that can be evaluated from a bag: ``counts`` per topic, ``malformed``
    per reason, ``problems`` (a damaged or partial bag: what could not be read),
    ``unknown_topics``, ``scenario``, ``episodes`` and ``summary`` (from the episode
    events, as ``evaluate``), ``states`` and ``maneuvers`` read, and with a predictor
    checkpoint ``prediction`` (ADE/FDE [m] beside constant velocity), with a policy
    ``agreement``. Never raises for a damaged bag (its readable part is used).

    :raises FileNotFoundError: no bag at ``path``.
    """
    contents = bags.read_bag(path)
    report: dict = {
        "problems": list(contents.problems),
        "unknown_topics": list(contents.unknown_topics),
        "counts": defaultdict(int),
        "malformed": defaultdict(int),
    }
    events, states, maneuvers = [], [], {}
    for rec in contents.records:
        report["counts"][rec.topic] += 1
        if rec.topic not in bags.CONTRACT_TOPICS:
            continue
        try:
            msg = bags.deserialize(rec)
            if rec.topic == contracts.TOPIC_EPISODE_EVENTS:
                events.append(contracts.msg_to_event(msg))
            elif rec.topic == contracts.TOPIC_STATES:
                states.append(contracts.states_to_table(msg))
            elif rec.topic == contracts.TOPIC_MANEUVER:
                stamp, action = contracts.msg_to_maneuver(msg)
                maneuvers[stamp] = action
        except (contracts.ContractError, Exception) as exc:
            report["malformed"][getattr(exc, "reason", type(exc).__name__)] += 1
    report["counts"] = dict(report["counts"])
    report["malformed"] = dict(report["malformed"])
    if scenario is None:
        starts = [e for e in events if e["event"] == "start" and "scenario" in e]
        scenario = starts[0]["scenario"] if starts else "straight_road"
    report["scenario"] = scenario
    results = episode_results(events)
    report["episodes"] = [r if isinstance(r, dict) else r.__dict__ for r in results]
    report["summary"] = summary_of(results, scenario) if results else {}
    report["states"] = len(states)
    report["maneuvers"] = len(maneuvers)
    if predictor_checkpoint:
        report["prediction"] = prediction_errors(states, predictor_checkpoint, scenario)
    if policy:
        report["agreement"] = planner_agreement(states, maneuvers, policy, scenario)
    return report


def _episodes(states: list) -> list[list]:
    eps: dict[int, list] = defaultdict(list)
    for sm in sorted(states, key=lambda s: s.stamp_ns):
        eps[sm.episode].append(sm)
    return [sorted(v, key=lambda s: s.step) for _, v in sorted(eps.items())]


def prediction_errors(states: list, checkpoint: str, scenario: str) -> dict:
    """ADE/FDE [m] of decoded futures vs the positions recorded in the following states,
    and of constant-velocity extrapolation on the same samples (the scoring of
    :mod:`intent_decision.evaluation.prediction`)."""
    from intent_decision.evaluation.prediction import (
        constant_velocity,
        episode_errors,
        positions_of,
    )
    from intent_decision.features.trajectory_buffer import TrajectoryBuffer
    from intent_decision.models.agent import IntentAgent

    agent = IntentAgent.load(checkpoint, scenario)
    H, dt = agent.horizon, float(agent.config.spectral.dt)
    errors: dict[str, list[float]] = {"ade_m": [], "fde_m": [], "cv_ade_m": [], "cv_fde_m": []}
    for ep in _episodes(states):
        buf = TrajectoryBuffer(H)
        positions, predictions, cv = [], [], []
        for sm in ep:
            table = sm.padded(agent.n_svs)
            buf.push(table)
            positions.append(positions_of(sm.table))
            kept = sm.kept(agent.n_svs)  # the SVs the predictor sees (nearest beyond capacity)
            n = len(kept) - 1
            if n == 0:
                predictions.append(None)
                cv.append(None)
                continue
            hist, mask = agent.sv_histories(buf, table)
            ids = kept[1:, 1]
            predictions.append((ids, agent.decode_trajectories(hist[:n], mask[:n])))
            cv.append((ids, constant_velocity(kept, np.arange(1, 1 + n), H, dt)))
        for preds, prefix in ((predictions, ""), (cv, "cv_")):
            ade, fde = episode_errors(positions, preds)
            errors[prefix + "ade_m"].extend(ade.tolist())
            errors[prefix + "fde_m"].extend(fde.tolist())
    out: dict = {"samples": len(errors["ade_m"])}
    out.update({k: float(np.mean(v)) if v else float("nan") for k, v in errors.items()})
    return out


def planner_agreement(states: list, maneuvers: dict, policy: str, scenario: str) -> dict:
    """Share of the recorded maneuvers ``policy`` reproduces (see the module docstring):
    ``compared`` states with a recorded maneuver, ``agreement`` in [0, 1].

    :raises ValueError: a spec that is not a checkpoint's (``.pt``, ``.npz``, ``shield:``).
    """
    from intent_decision.evaluation.policy_specs import load_policy
    from intent_decision.planning.pipeline import IntentAgentPolicy

    pol = load_policy(policy, scenario)
    if not isinstance(pol, IntentAgentPolicy):
        raise ValueError(
            f"replay scores a checkpoint's planner: {policy!r} is not one (CKPT.pt, CKPT.npz "
            "or shield:CKPT)"
        )
    pipeline = pol.pipeline
    same = total = 0
    for ep in _episodes(states):
        pipeline.reset()
        for sm in ep:
            action = pipeline.step(sm.padded(pol.agent.n_svs), sm.episode, sm.step).action
            recorded = maneuvers.get(sm.stamp_ns)
            if recorded is None:
                continue
            pipeline.applied(recorded)  # what the stack applied, as its planner followed
            same += int(action == recorded)
            total += 1
    return {
        "policy": str(policy),
        "compared": total,
        "agreement": same / total if total else float("nan"),
    }


def republish(path: str | Path, rate: float = 1.0, discovery_s: float = 5.0) -> int:
    """Publish a bag's topics with their recorded timing (scaled by ``rate``); returns count.

    Waits up to ``discovery_s`` for a first subscriber (then 0.3 s more for the others to
    match), so the first messages are not lost to discovery, and for the acknowledgements
    of reliable subscribers at the end, so the last ones are not lost either. Timing: message k is
    published at ``t_start + (stamp_k - stamp_0) / rate`` (monotonic clock, no drift).
    """
    import time

    import rclpy

    contents = bags.read_bag(path)
    rclpy.init()
    node = rclpy.create_node("bag_replay")
    try:
        pubs = {
            t: node.create_publisher(
                bags.msg_class(ty), t, contents.qos.get(t, contracts.QOS_RELIABLE)
            )
            for t, ty in contents.types.items()
        }
        end = time.monotonic() + discovery_s
        while time.monotonic() < end and not any(p.get_subscription_count() for p in pubs.values()):
            time.sleep(0.02)
        time.sleep(0.3)  # let the other subscribers match too
        if not contents.records:
            return 0
        t0_bag, t0 = contents.records[0].timestamp_ns, time.monotonic()
        for rec in contents.records:
            due = t0 + (rec.timestamp_ns - t0_bag) / 1e9 / rate
            time.sleep(max(0.0, due - time.monotonic()))
            pubs[rec.topic].publish(rec.raw)
        # reliable topics: wait for the subscribers' acknowledgements before the
        # publishers are destroyed, or the last messages can be lost in flight
        from rclpy.duration import Duration

        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=2.0))
        return len(contents.records)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()

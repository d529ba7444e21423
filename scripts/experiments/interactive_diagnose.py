"""Diagnose the interactive planner's failures on validation episodes (privileged *only* for
the diagnosis: the simulator's vehicles are read after each step to classify what went
wrong; the planner itself sees the table only).

Usage::

    python scripts/experiments/interactive_diagnose.py --scenario intersection_v0 \\
        --episodes 40 [--set key=value ...] --out diag.json

Per collision: the SV hit, whether its true route matched the planner's most likely
branch 1 s before, whether the model had it yield (world 0, chosen sequence) and whether it
yielded, whether the planner found no safe sequence in the last 1 s, whether the ego stood
in the junction box, and the model's prediction error for that SV (chosen plan, world 0)
over 1 s. Per timeout: where the ego waited and why no faster sequence was taken.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from interactive_planner import parse_sets

from intent_decision.planning import interactive as ip
from intent_decision.planning.road_model import LENGTH, WIDTH
from intent_decision.planning.traffic import rect_gap
from intent_decision.scenarios import make_env


class Recorder:
    """Wraps the planner's rollout to keep, per decision, the worlds' predictions."""

    def __init__(self, planner: ip.InteractivePlanner) -> None:
        self.planner = planner
        self.log: list[dict] = []
        self._rollout = planner.traffic.rollout
        self._plans = planner._ego_plans
        self._build = ip.build_worlds
        planner.traffic.rollout = self.rollout
        planner._ego_plans = self.ego_plans
        ip.build_worlds = self.build
        self.cur: dict = {}

    def ego_plans(self, *a):
        out = self._plans(*a)
        self.cur["plan"], self.cur["back"] = out[0], out[1]
        return out

    def build(self, hyps, *a):
        w = self._build(hyps, *a)
        self.cur["hyps"] = hyps
        self.cur["world"] = w
        return w

    def rollout(self, plan, world, reactive=True, checks=None):
        out = self._rollout(plan, world, reactive, checks)
        self.cur["sv"] = out
        return out


def true_route_lanes(v) -> list:
    route = getattr(v, "route", None) or []
    return [tuple(x) for x in route]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=900000)
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    cfg = ip.InteractiveConfig(**parse_sets(args.set))
    planner = ip.InteractivePlanner(args.scenario, cfg)
    rec = Recorder(planner)
    road = planner.road
    env = make_env(args.scenario)
    box = planner.box
    cases = []
    counts: collections.Counter = collections.Counter()
    errs_1s = []
    for seed in range(args.seed, args.seed + args.episodes):
        table, info = env.reset(seed=seed)
        planner.reset()
        hist = []  # per decision
        while True:
            rec.cur = {}
            a = planner.choose(table, ip.IDLE)
            last = dict(planner.stats.last)
            # predictions of world 0 for the chosen sequence
            pred = {}
            if "sv" in rec.cur:
                seq_i = planner.sequences.index(tuple(last["sequence"]))
                c = rec.cur["back"][seq_i]
                sv_xy, _, ever = rec.cur["sv"]
                world = rec.cur["world"]
                for n, h in enumerate(rec.cur["hyps"]):
                    bl = road.branch_list[int(world.branch[0, n])].lanes
                    alts = [[road.lanes[x] for x in road.branch_list[b].lanes] for b in h.branches]
                    # which world indices deviate this SV
                    wi = [
                        w
                        for w in range(world.branch.shape[0])
                        if world.branch[w, n] != world.branch[0, n]
                    ]
                    pred[h.vid] = {
                        "xy": sv_xy[c, 0, n].copy(),
                        "yield": bool(ever[c, 0, n]),
                        "branch": [road.lanes[x] for x in bl],
                        "alts": alts,
                        "probs": h.probs.tolist(),
                        "alt_worlds": wi,
                    }
                plan = rec.cur["plan"]
                ego_pred = plan.xy[c].copy()
                # per world: is the chosen sequence colliding? and is some faster one safe
                # in world 0 but not elsewhere?
                d = sv_xy - plan.xy[:, None, None]
                gaps = rect_gap(
                    d, plan.heading[:, None, None], rec.cur["sv"][1], LENGTH, WIDTH, LENGTH, WIDTH
                )
                hit_w = (gaps < cfg.margin).any(axis=(2, 3))  # (C, W)
                prog = plan.s[:, -1] - plan.s[:, 0]
                safe0 = ~hit_w[:, 0]
                safe_all = ~hit_w.any(axis=1)
                last["timid"] = bool(
                    safe0.any() and prog[safe0].max() > prog[c] + 1.0 and not hit_w[c, 0]
                )
                last["best0"] = float(prog[safe0].max()) if safe0.any() else -1.0
                last["best_all"] = float(prog[safe_all].max()) if safe_all.any() else -1.0
                last["prog"] = float(prog[c])
            else:
                ego_pred = None
            table, _, term, trunc, info = env.step(a)
            u = env.unwrapped
            svs = {}
            for v in u.road.vehicles:
                if v is u.vehicle:
                    continue
                vid = getattr(v, "intent_id", None)
                if vid is None:
                    continue
                svs[int(vid)] = {
                    "xy": np.array(v.position, dtype=float),
                    "speed": float(v.speed),
                    "yielding": bool(getattr(v, "is_yielding", False)),
                    "lane": tuple(v.lane_index),
                    "route": true_route_lanes(v),
                    "crashed": bool(v.crashed),
                }
            hist.append(
                {
                    "last": last,
                    "pred": pred,
                    "ego_pred": ego_pred,
                    "ego": np.array(u.vehicle.position, dtype=float),
                    "ego_v": float(u.vehicle.speed),
                    "svs": svs,
                }
            )
            if term or trunc:
                break
        outcome = info.get("outcome") or ("timeout" if trunc else "collision")
        counts[outcome] += 1
        # prediction error at 1 s for every SV, every decision (world 0, chosen plan)
        for k in range(len(hist) - 4):
            for vid, p in hist[k]["pred"].items():
                if vid in hist[k + 4]["svs"]:
                    errs_1s.append(
                        float(np.linalg.norm(p["xy"][4] - hist[k + 4]["svs"][vid]["xy"]))
                    )
        if outcome == "success":
            continue
        case = {"seed": seed, "outcome": outcome, "time": float(info.get("time", 0))}
        n = len(hist)
        last5 = hist[max(0, n - 6) : n]
        case["all_unsafe_last1s"] = sum(h["last"].get("safe", 1) == 0 for h in last5)
        case["ego_speed_end"] = hist[-1]["ego_v"]
        ego_end = hist[-1]["ego"]
        case["ego_in_box"] = bool(box is not None and (np.abs(ego_end) < box).all())
        case["ego_xy"] = ego_end.round(1).tolist()
        if outcome == "collision":
            crashed = [vid for vid, s in hist[-1]["svs"].items() if s["crashed"]]
            if not crashed:
                crashed = [
                    min(
                        hist[-1]["svs"],
                        key=lambda i: np.linalg.norm(hist[-1]["svs"][i]["xy"] - ego_end),
                    )
                ]
            vid = min(crashed, key=lambda i: np.linalg.norm(hist[-1]["svs"][i]["xy"] - ego_end))
            case["sv"] = vid
            true = hist[-1]["svs"][vid]
            case["sv_true_route"] = [list(x) for x in true["route"]]
            # decision 1 s and 2 s before
            for lag in (5, 10):
                k = n - 1 - lag
                if k < 0:
                    continue
                p = hist[k]["pred"].get(vid)
                key = f"{lag // 5}s"
                if p is None:
                    case[f"pred_{key}"] = "not seen"
                    continue
                route = [tuple(x[:2]) for x in true["route"]]
                branch = p["branch"]

                def ok(br, route=route):
                    return all(tuple(ln[:2]) in route for ln in br[1:3]) if route else None

                agree = ok(branch)
                alt_ok = [ok(alt) for alt in p["alts"]]
                steps_left = min(lag, 19)
                err = float(np.linalg.norm(p["xy"][steps_left] - true["xy"]))
                e_err = (
                    float(np.linalg.norm(hist[k]["ego_pred"][steps_left] - ego_end))
                    if hist[k]["ego_pred"] is not None
                    else None
                )
                yielded = any(
                    hist[j]["svs"].get(vid, {}).get("yielding", False) for j in range(k, n)
                )
                case[f"pred_{key}"] = {
                    "route_ok": agree,
                    "alt_route_ok": alt_ok,
                    "probs": [round(x, 2) for x in p["probs"]],
                    "pred_yield": p["yield"],
                    "true_yield": yielded,
                    "sv_err_m": round(err, 2),
                    "branch": [list(x[:2]) for x in branch[:3]],
                    "ego_err_m": None if e_err is None else round(e_err, 2),
                    "safe": hist[k]["last"].get("safe"),
                    "first_collision_step": hist[k]["last"].get("first_collision_step"),
                    "action": hist[k]["last"].get("action"),
                    "fallback": hist[k]["last"].get("fallback"),
                }
            # automatic class
            p1 = case.get("pred_1s")
            if case["all_unsafe_last1s"] >= 3:
                cls = "all unsafe, fallback"
            elif not isinstance(p1, dict):
                cls = "SV not seen / off map"
            elif p1["route_ok"] is False:
                cls = "route mispredicted"
            elif p1["pred_yield"] and not p1["true_yield"]:
                cls = "predicted yield, did not"
            elif case["ego_in_box"] and case["ego_speed_end"] < 1.0:
                cls = "ego stuck in junction"
            elif p1["ego_err_m"] is not None and p1["ego_err_m"] > 1.5:
                cls = "ego model error"
            elif p1["sv_err_m"] > 1.5:
                cls = "SV model error (speed/IDM/SV-SV)"
            else:
                cls = "other (prediction ok)"
        else:
            waits = [h for h in hist if h["ego_v"] < 1.0]
            case["wait_decisions"] = len(waits)
            case["timid_decisions"] = sum(h["last"].get("timid", False) for h in waits)
            case["unsafe_wait_decisions"] = sum(h["last"].get("safe", 1) == 0 for h in waits)
            in_box = sum(bool(box is not None and (np.abs(h["ego"]) < box).all()) for h in waits)
            case["wait_in_box"] = in_box
            if case["timid_decisions"] > len(waits) / 3:
                cls = "hypotheses too timid"
            elif in_box > len(waits) / 2:
                cls = "ego stuck in junction"
            elif case["unsafe_wait_decisions"] > len(waits) / 3:
                cls = "every sequence unsafe (waiting)"
            else:
                cls = "waiting, world-0 collision predicted"
        case["class"] = cls
        cases.append(case)
        print(json.dumps(case, default=str), flush=True)
    env.close()
    classes = collections.Counter(c["class"] for c in cases)
    e = np.asarray(errs_1s)
    report = {
        "scenario": args.scenario,
        "config": args.set,
        "seeds": [args.seed, args.episodes],
        "outcomes": dict(counts),
        "classes": dict(classes),
        "sv_err_1s": {
            "p50": float(np.percentile(e, 50)) if e.size else None,
            "p90": float(np.percentile(e, 90)) if e.size else None,
            "frac_gt_1.5m": float((e > 1.5).mean()) if e.size else None,
        },
        "cases": cases,
    }
    print(json.dumps({k: v for k, v in report.items() if k != "cases"}))
    Path(args.out).write_text(json.dumps(report, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

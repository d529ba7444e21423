"""What a rollout trains on, from its ``(T, E)`` arrays (``T`` steps of ``E`` envs):
GAE(λ) advantages and returns over the policy's decisions (:func:`compute_gae`) and the
predictor's targets (:func:`prediction_targets`); the computations of
:meth:`~intent_decision.learning.rollout.RolloutBuffer.finalize`.

Prediction targets: for the SV with id ``i`` in row ``j`` at step ``t`` of env ``e``, the
target sample ``k`` (1..H) is the kinematics of the same id in the table observed at
``t + k`` of the same env and episode, i.e. ``next_tables[t+k-1]`` (the observation
returned by step ``t+k-1``, the final obs at an episode end). It is masked if the id is
not among that table's SV rows (vehicle left the N nearest / the scene), if an episode
ended at a step in ``[t, t+k-2]``, or if ``t+k-1`` is past the end of the rollout (so the
targets of the last H steps are partial).
"""

from __future__ import annotations

import numpy as np

from intent_decision.features.vehicle_table import ID, KINEMATICS, PRESENCE


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    final_values: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    gae_lambda: float,
    decision: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(λ) over ``(T, E)`` arrays with correct episode ends, over the steps where the
    policy decided (``decision``; default every step).

    With a decision at every step, ``V_next(t)`` is ``values[t+1]`` (``last_values``
    after the last step) inside an episode, ``final_values[t]`` (V of the final obs)
    where step t truncated, and 0 where it terminated; the λ-recursion is cut at every
    episode end::

        δ_t = r_t + γ V_next(t) − V(s_t)
        A_t = δ_t + γ λ (1 − done_t) A_{t+1}

    With held maneuvers (a semi-MDP), a decision at ``t`` whose maneuver runs for the
    ``Δ`` steps ``t .. t+Δ-1`` (up to the next decision, the episode's end or the
    rollout's) gets ``R_t = Σ_j γ^j r_{t+j}``, ``δ_t = R_t + γ^Δ V_next − V(s_t)`` and
    ``A_t = δ_t + γ^Δ λ A_{t+Δ}`` (0 across an episode end); ``V_next`` is the next
    decision's value, or as above at an episode's or the rollout's end. Steps without a
    decision get advantage 0 and return ``values``: PPO does not train on them.

    :return: ``(advantages, returns = advantages + values)`` float32.
    """
    T = rewards.shape[0]
    done = terminated | truncated
    if decision is None:
        decision = np.ones(rewards.shape, bool)
    adv = np.zeros_like(rewards, dtype=np.float64)
    # carried backwards from the next decision: discounted reward sum, its discount,
    # the value and advantage it bootstraps from
    acc = np.zeros(rewards.shape[1:], dtype=np.float64)
    disc = np.ones(rewards.shape[1:], dtype=np.float64)
    v_next = last_values.astype(np.float64)
    a_next = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in reversed(range(T)):
        v_end = np.where(terminated[t], 0.0, final_values[t])
        v_next = np.where(done[t], v_end, v_next)
        a_next = np.where(done[t], 0.0, a_next)
        acc = rewards[t] + gamma * np.where(done[t], 0.0, acc)
        disc = gamma * np.where(done[t], 1.0, disc)
        delta = acc + disc * v_next - values[t]
        here = delta + disc * gae_lambda * a_next
        d = decision[t]
        adv[t] = np.where(d, here, 0.0)
        acc = np.where(d, 0.0, acc)
        disc = np.where(d, 1.0, disc)
        v_next = np.where(d, values[t], v_next)
        a_next = np.where(d, here, a_next)
    adv32 = adv.astype(np.float32)
    return adv32, (adv + values).astype(np.float32)


def prediction_targets(
    next_tables: np.ndarray,
    ids: np.ndarray,
    present: np.ndarray,
    dones: np.ndarray,
    horizon: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Future kinematics ``(T, E, N, H, 6)`` and mask ``(T, E, N, H)`` (see module doc)."""
    T, E = dones.shape
    N = ids.shape[2]
    fut = np.zeros((T, E, N, horizon, 6), np.float32)
    fmask = np.zeros((T, E, N, horizon), bool)
    # cum[t] = number of episode ends in steps 0..t-1
    cum = np.concatenate([np.zeros((1, E), np.int64), np.cumsum(dones, axis=0)], axis=0)
    t_idx = np.arange(T)
    for k in range(1, horizon + 1):
        src = t_idx + k - 1
        in_range = src < T
        srcc = np.minimum(src, T - 1)
        # no episode end in steps t .. t+k-2
        same_ep = (cum[np.minimum(t_idx + k - 1, T)] - cum[t_idx]) == 0  # (T, E)
        cand = next_tables[srcc]  # (T, E, 1+N, 8)
        c_ids = cand[:, :, 1:, ID].astype(np.int64)  # (T, E, N)
        c_pres = cand[:, :, 1:, PRESENCE] > 0.5
        eq = (ids[:, :, :, None] == c_ids[:, :, None, :]) & c_pres[:, :, None, :]
        found = eq.any(-1) & present & (in_range[:, None] & same_ep)[:, :, None]
        j = eq.argmax(-1)  # (T, E, N)
        kin = np.take_along_axis(cand[:, :, 1:, KINEMATICS], j[..., None], axis=2)
        fut[:, :, :, k - 1] = np.where(found[..., None], kin, 0.0)
        fmask[:, :, :, k - 1] = found
    return fut, fmask

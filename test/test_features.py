"""Vehicle table validation, state matrix, trajectory buffer, seeding and simple policies."""

from __future__ import annotations

import numpy as np
import pytest

from intent_decision.evaluation.policy_specs import PolicySpecError, load_policy
from intent_decision.features import (
    InvalidTableError,
    StateMatrixConfig,
    TrajectoryBuffer,
    empty_table,
    state_matrix,
    validate_table,
)
from intent_decision.features.vehicle_table import ID, PRESENCE, VX, X, Y
from intent_decision.policies import ConstantPolicy, RandomPolicy
from intent_decision.seeding import (
    TRAIN_SEED_BASE,
    check_eval_seeds,
    check_validation_seeds,
    training_episode_seeds,
)


def table_with(rows: list[tuple[int, float, float]], n: int = 4) -> np.ndarray:
    """Table with present vehicles (id, x, y), the first being the ego."""
    table = empty_table(n)
    for k, (vid, x, y) in enumerate(rows):
        table[k, PRESENCE] = 1
        table[k, ID] = vid
        table[k, X] = x
        table[k, Y] = y
        table[k, VX] = 10.0 + vid
    return table


def test_validate_table_reasons():
    good = table_with([(0, 0, 0), (3, 10, 4)])
    validate_table(good)
    cases = {
        "shape": np.zeros((3, 5), np.float32),
        "NaN": np.where(np.arange(good.size).reshape(good.shape) == 10, np.nan, good),
        "duplicate": table_with([(0, 0, 0), (3, 1, 1), (3, 2, 2)]),
        "ego": empty_table(3),
        "zero rows": np.zeros((0, 8), np.float32),
    }
    for reason, bad in cases.items():
        with pytest.raises(InvalidTableError) as err:
            validate_table(bad)
        assert "\n" not in str(err.value), reason


def test_state_matrix_ego_absolute_others_relative():
    cfg = StateMatrixConfig(position_scale=100.0, velocity_scale=20.0, origin_x=50.0)
    table = table_with([(0, 60.0, 4.0), (2, 80.0, 8.0)])
    s = state_matrix(table, cfg)
    assert s.shape == (5, 7)
    np.testing.assert_allclose(s[0, :5], [1, 0.1, 0.04, 0.5, 0.0], rtol=1e-6)
    np.testing.assert_allclose(s[1, :5], [1, 0.2, 0.04, 2 / 20, 0.0], rtol=1e-6)
    assert np.all(s[2:] == 0), "padding rows are zero"
    batch = state_matrix(np.stack([table, table]), cfg)
    np.testing.assert_array_equal(batch[1], s)


def test_trajectory_buffer_order_masks_and_forgetting():
    buf = TrajectoryBuffer(horizon=3)
    buf.push(table_with([(0, 0, 0), (5, 1, 0)]))
    buf.push(table_with([(0, 1, 0), (7, 9, 0)]))  # 5 missing at this step, 7 appears
    buf.push(table_with([(0, 2, 0), (5, 3, 0), (7, 10, 0)]))
    hist, mask = buf.histories([5, 7, 99])
    assert hist.shape == (3, 3, 6)
    np.testing.assert_array_equal(mask[0], [True, False, True])
    np.testing.assert_array_equal(hist[0, [0, 2], 0], [1, 3])  # oldest first
    np.testing.assert_array_equal(mask[1], [False, True, True])
    assert not mask[2].any(), "unknown id is all missing"
    # 5 then disappears for H steps and is forgotten
    for k in range(3):
        buf.push(table_with([(0, 3 + k, 0), (7, 11 + k, 0)]))
    assert 5 not in buf and 7 in buf
    hist, mask = buf.histories([7])
    np.testing.assert_array_equal(hist[0, :, 0], [11, 12, 13])


def test_trajectory_buffer_short_history_masked():
    buf = TrajectoryBuffer(horizon=4)
    buf.push(table_with([(0, 0, 0), (1, 5, 0)]))
    _, mask = buf.histories([1])
    np.testing.assert_array_equal(mask[0], [False, False, False, True])
    buf.reset()
    _, mask = buf.histories([1])
    assert not mask.any()


def test_validation_seeds_avoid_table2_and_training():
    assert check_validation_seeds(900000, 100) == list(range(900000, 900100))
    assert check_validation_seeds(0, 10000)[-1] == 9999
    for first, n in ((9950, 100), (10099, 1), (10000, 100), (999950, 100)):
        with pytest.raises(ValueError):
            check_validation_seeds(first, n)


def test_eval_and_training_seeds_are_disjoint():
    assert check_eval_seeds(10000, 3) == [10000, 10001, 10002]
    with pytest.raises(ValueError):
        check_eval_seeds(TRAIN_SEED_BASE - 1, 2)
    with pytest.raises(ValueError):
        check_eval_seeds(-1, 1)
    seeds = training_episode_seeds(run_seed=1, env_index=0, count=1000)
    assert min(seeds) >= TRAIN_SEED_BASE
    assert seeds == training_episode_seeds(1, 0, 1000)
    assert seeds != training_episode_seeds(1, 1, 1000)


def test_simple_policies_and_specs():
    table = table_with([(0, 0, 0)])
    pol = RandomPolicy()
    pol.reset(3)
    first = [pol.act(table) for _ in range(20)]
    pol.reset(3)
    assert first == [pol.act(table) for _ in range(20)]
    assert set(first) <= set(range(5))
    assert ConstantPolicy().act(table) == 1
    assert load_policy("idle", "straight_road").act(table) == 1
    with pytest.raises(PolicySpecError):
        load_policy("nonsense", "straight_road")
    with pytest.raises(PolicySpecError):
        load_policy("/nonexistent/model.pt", "straight_road")


def test_gap_acceptance_rule_waits_for_a_conflicting_arrival():
    from intent_decision.maneuvers import FASTER, SLOWER

    pol = load_policy("gap", "intersection_v0")
    table = np.zeros((3, 8), np.float32)
    table[:, 0], table[:, 1], table[:, 7] = 1.0, [0, 1, 2], 1.0
    table[0, 2:6] = [2.0, 27.0, 0.0, -9.0]  # ego 27 m south of the centre, heading north
    table[1, 2:6] = [-40.0, -2.0, 13.0, 0.0]  # SV from the west: at the centre in ~3.1 s
    table[2, 0] = 0.0  # padding row
    assert pol.act(table) == SLOWER  # the ego would arrive in 3.0 s: too close
    table[1, 4] = 6.0  # the same SV at 6 m/s: there in 6.7 s, a gap
    assert pol.act(table) == FASTER
    table[1, 4] = -13.0  # driving away from the centre
    assert pol.act(table) == FASTER
    table[1, 4], table[0, 5] = 13.0, 0.0  # the ego stopped before the centre: still waits
    assert pol.act(table) == SLOWER
    table[0, 3] = 5.0  # ego inside the centre: never stops there
    assert pol.act(table) == FASTER
    with pytest.raises(PolicySpecError, match="intersections"):
        load_policy("gap", "roundabout")


def test_state_matrix_torch_same_bits_as_numpy():
    """The traced decision graph's state matrix (torch) equals the numpy one bit for bit:
    absolute ego row, relative SV rows, clipping, padding rows, a batch dimension."""
    import torch

    from intent_decision.features.state_matrix import state_matrix_torch

    rng = np.random.default_rng(3)
    cfg = StateMatrixConfig(position_scale=80.0, velocity_scale=15.0, origin_x=12.5, origin_y=-3.0)
    for shape in ((9, 8), (4, 9, 8)):
        table = rng.normal(0, 60, shape).astype(np.float32)
        table[..., 0] = rng.random(shape[:-1]) < 0.7
        table[..., 6:] = rng.uniform(-1, 1, (*shape[:-1], 2))
        for config in (StateMatrixConfig(), cfg):
            expected = state_matrix(table, config)
            got = state_matrix_torch(torch.from_numpy(table), config).numpy()
            assert got.dtype == np.float32 and np.array_equal(got, expected)

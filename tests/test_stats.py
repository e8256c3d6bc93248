"""Bootstrap intervals and paired differences on hand-made results with known answers."""

import numpy as np
import pytest

from jaxdrive.evaluation import stats


def test_a_cell_that_always_succeeds_has_no_spread():
    e = stats.success_interval(np.ones((1, 30)))
    assert (e.mean, e.low, e.high, e.episodes, e.seeds) == (100, 100, 100, 30, 1)


def test_the_interval_of_a_coin_matches_the_normal_approximation():
    success = (np.arange(400) % 2)[None]  # 50% of 400 episodes
    e = stats.success_interval(success)
    half = 1.96 * np.sqrt(0.25 / 400) * 100  # 4.9 points
    assert e.mean == 50
    assert abs((e.high - e.low) / 2 - half) < 0.8


def test_the_average_is_the_mean_of_cells_not_of_episodes():
    success = np.array([[1] * 10 + [0] * 30])  # cell 0: 10/10, cell 1: 0/30
    cells = np.array([0] * 10 + [1] * 30)
    assert stats.success_interval(success, cells).mean == 50
    assert stats.success_interval(success).mean == 25


def test_seed_to_seed_spread_widens_the_interval():
    success = np.stack([np.zeros(50), np.ones(50)])  # one seed never succeeds, the other always
    e = stats.success_interval(success)
    assert e.mean == 50 and e.seeds == 2
    assert e.low == 0 and e.high == 100  # seeds resampled: (0, 0) and (1, 1) are both drawn


def test_identical_variants_differ_by_an_interval_that_holds_zero():
    rng = np.random.default_rng(3)
    a = (rng.random((2, 60)) < 0.7).astype(float)
    d = stats.paired_difference(a, a.copy())
    assert d.low <= 0 <= d.high and not d.excludes_zero


def test_the_same_rate_on_other_episodes_is_not_a_difference():
    a = (np.arange(80) % 2)[None].astype(float)
    b = 1 - a  # 50% each, on the opposite episodes
    d = stats.paired_difference(a, b)
    assert d.mean == 0 and d.low < 0 < d.high


def test_a_variant_that_succeeds_where_the_other_fails_has_the_right_sign():
    b = np.zeros((1, 40))
    b[0, :10] = 1  # 25%
    a = np.ones((1, 40))  # succeeds on every episode b fails, and on the others
    d = stats.paired_difference(a, b)
    assert d.mean == 75 and d.low > 0 and d.excludes_zero
    reverse = stats.paired_difference(b, a)
    assert reverse.mean == -75 and reverse.high < 0 and reverse.excludes_zero


def test_pairing_removes_the_episodes_luck():
    # Both variants fail the same hard half of the episodes; a also wins 4 of the easy ones b fails.
    hard = np.arange(100) < 50
    b = (~hard).astype(float)
    b[50:54] = 0
    a = (~hard).astype(float)
    paired = stats.paired_difference(a[None], b[None])
    assert paired.mean == pytest.approx(4) and paired.low >= 0
    unpaired_half_width = 1.96 * np.sqrt(2 * 0.25 / 100) * 100  # about 14 points
    assert (paired.high - paired.low) / 2 < unpaired_half_width / 2


def test_bad_shapes_are_clear_errors():
    with pytest.raises(ValueError, match="seeds, episodes"):
        stats.success_interval(np.ones(5))
    with pytest.raises(ValueError, match="same episodes"):
        stats.paired_difference(np.ones((1, 4)), np.ones((1, 5)))
    with pytest.raises(ValueError, match="one cell per episode"):
        stats.success_interval(np.ones((1, 4)), cells=[0, 1])

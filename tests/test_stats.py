"""Intervals over seeds (gemsjax.evaluation.stats) against direct computations."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gemsjax.evaluation import stats


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=12))
def test_bootstrap_interval_brackets_the_resampled_means(x):
    lo, hi = stats.bootstrap_interval(x, reps=2000)
    assert min(x) - 1e-9 <= lo <= hi <= max(x) + 1e-9
    # the percentiles of the same resampling done here
    means = np.random.default_rng(0).choice(np.asarray(x), (2000, len(x))).mean(1)
    assert lo == pytest.approx(np.percentile(means, 2.5))
    assert hi == pytest.approx(np.percentile(means, 97.5))


def test_bootstrap_interval_of_one_value_and_of_none():
    assert stats.bootstrap_interval([3.0]) == (3.0, 3.0)
    with pytest.raises(ValueError):
        stats.bootstrap_interval([])


def test_seed_scores_average_each_seed_over_the_other_methods():
    def row(m, s, o, os, win, loss):
        return dict(
            method=m,
            seed=s,
            opponent=o,
            opponent_seed=os,
            win=win,
            tie=100 - win - loss,
            loss=loss,
            **{"return": 0},
        )

    rows = [
        row("a", "0", "b", "0", 60, 20),
        row("a", "0", "b", "1", 40, 40),
        row("a", "1", "b", "0", 10, 80),
        row("a", "1", "b", "1", 30, 50),
        row("a", "0", "a", "1", 99, 0),  # its own seeds: left out
        row("a", "0", "scripted", "", 0, 100),  # a reference player: left out
        row("b", "0", "a", "0", 20, 60),
        row("b", "1", "a", "1", 50, 30),
        row("scripted", "", "a", "0", 100, 0),
    ]
    got = stats.seed_scores(rows, ["a", "b"])
    np.testing.assert_allclose(got["a"], [50.0, 20.0])
    np.testing.assert_allclose(got["b"], [20.0, 50.0])
    margin = stats.seed_scores(rows, ["a", "b"], metric="margin")
    np.testing.assert_allclose(margin["a"], [20.0, -45.0])

"""GenOpt open-loop lookup against a plain-Python reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gemsjax import genopt
from gemsjax.genome import GenomeSpec, GenOptTable, random_scenarios

SPEC = GenomeSpec((0.0, 0.0), (1.0, 3.0), (False, True), l_max=6, action_dim=2, max_hold=5)


def ref_action(hold, action, length, t):
    """Walk the rows: row k plays for hold[k] steps; the last valid row holds on."""
    start = 0
    for k in range(length):
        if t < start + hold[k]:
            return action[k]
        start += hold[k]
    return action[length - 1]


_lookup = jax.jit(jax.vmap(genopt.action_at, in_axes=(None, None, 0)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), length=st.integers(1, SPEC.l_max))
def test_action_at_matches_reference(seed, length):
    rng = np.random.default_rng(seed)
    hold = rng.integers(1, SPEC.max_hold + 1, SPEC.l_max).astype(np.int32)
    action = rng.uniform(-1, 1, (SPEC.l_max, SPEC.action_dim)).astype(np.float32)
    ts = np.arange(-2, int(hold.sum()) + 5)
    got = np.asarray(_lookup(GenOptTable(hold, action), length, ts))
    want = np.stack([ref_action(hold, action, length, max(t, 0)) for t in ts])
    np.testing.assert_array_equal(got, want)


def test_row_boundaries_and_hold_after_end():
    hold = jnp.array([2, 1, 3, 4, 5, 1], jnp.int32)
    action = jnp.arange(6, dtype=jnp.float32)[:, None] * jnp.ones((1, 2))
    rows = [int(genopt.row_at(hold, 3, t)) for t in range(10)]
    # rows 0: t 0-1, row 1: t 2, row 2: t 3-5, then row 2 (the last valid) holds.
    assert rows == [0, 0, 1, 2, 2, 2, 2, 2, 2, 2]
    np.testing.assert_array_equal(genopt.action_at((hold, action), 3, 100), [2.0, 2.0])
    np.testing.assert_array_equal(genopt.action_at((hold, action), 1, 100), [0.0, 0.0])
    np.testing.assert_array_equal(genopt.action_at((hold, action), 6, 15), [5.0, 5.0])


def test_padding_rows_never_played():
    sc = random_scenarios(jax.random.key(0), SPEC, 32, 3)
    other = random_scenarios(jax.random.key(1), SPEC, 32, 3)
    rows = jnp.arange(SPEC.l_max)[None, :] < sc.genopt_length[:, None]
    mixed = sc.replace(
        genopt_hold=jnp.where(rows, sc.genopt_hold, other.genopt_hold),
        genopt_action=jnp.where(rows[..., None], sc.genopt_action, other.genopt_action),
    )
    horizon = SPEC.l_max * SPEC.max_hold + 3
    for t in range(horizon):
        np.testing.assert_array_equal(
            genopt.scenario_actions(sc, t), genopt.scenario_actions(mixed, t)
        )


def test_scenario_actions_per_scenario_time_jit():
    sc = random_scenarios(jax.random.key(2), SPEC, 16, 0)
    t = jnp.arange(16) * 3
    got = np.asarray(jax.jit(genopt.scenario_actions)(sc, t))
    assert got.shape == (16, SPEC.action_dim)
    for i in range(16):
        want = ref_action(
            np.asarray(sc.genopt_hold[i]),
            np.asarray(sc.genopt_action[i]),
            int(sc.genopt_length[i]),
            int(t[i]),
        )
        np.testing.assert_array_equal(got[i], want)


def test_episode_actions():
    sc = random_scenarios(jax.random.key(3), SPEC, 1, 0)
    hold, action = np.asarray(sc.genopt_hold[0]), np.asarray(sc.genopt_action[0])
    length = int(sc.genopt_length[0])
    plan = genopt.episode_actions(GenOptTable(hold, action), length, 20)
    for t in range(20):
        np.testing.assert_array_equal(plan[t], ref_action(hold, action, length, t))

"""MAESTRO's rules against NumPy references: the co-player distribution and each
co-player's level distribution on fixed states, the per-co-player buffers
(a level enters only its co-player's buffer, buffers are independent, the lowest
score is evicted), robust PLR's learn weight (0 on new levels, 1 on replayed),
the ring wrap, jit + vmap over seeds, and the gems_nogenetic ablation's single
buffer of whole genomes. End-to-end runs are in test_curricula.py."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tiny_config
from scipy import stats

import envs_jax
from gemsjax import curricula, genome, library
from gemsjax.curricula.base import Context, EpochResults
from gemsjax.curricula.maestro import LevelBuffers, LevelReplay, LevelReplayConfig
from gemsjax.evaluation.runs import metrics_rows
from gemsjax.run import train

ENV = envs_jax.make("pong")
SPEC = genome.GenomeSpec.from_env_spec(ENV.spec)
CAP = 8  # library capacity: the number of co-player buffers


def _maestro(**kw):
    args = dict(
        spec=SPEC,
        num_scenarios=16,
        buffer_size=6,
        exploration=0.1,
        replay_prob=0.5,
        temperature=0.3,
        staleness=0.3,
    )
    args.update(kw)
    return LevelReplay(**args)


def _lib(size, added=None, capacity=CAP):
    """A library of ``size`` filled slots (the curriculum reads only its counters
    and capacity, not the parameters)."""
    added = size if added is None else added
    return library.Library(jnp.zeros((capacity, 1)), jnp.int32(size), jnp.int32(added))


def _results(lib, regret):
    m = len(regret)
    z = jnp.zeros((m,), jnp.float32)
    return EpochResults(z, jnp.asarray(regret, jnp.float32), z, z + 1, lib, {})


def _buffers(cur, entries, k=CAP):
    """Buffers holding ``entries``: ``{slot: [score, ...]}`` in entry order; psi of
    entry ``(k, i)`` is distinct, last-drawn counts are ``k + i``."""
    b = cur.buffer_size
    score = np.zeros((k, b), np.float32)
    valid = np.zeros((k, b), bool)
    for slot, scores in entries.items():
        score[slot, : len(scores)] = scores
        valid[slot, : len(scores)] = True
    psi = genome.random_psi(jax.random.PRNGKey(11), SPEC, (k, b))
    last = np.add.outer(np.arange(k), np.arange(b)).astype(np.int32)
    return LevelBuffers(psi, jnp.asarray(score), jnp.asarray(last), jnp.asarray(valid))


# -- NumPy references ------------------------------------------------------------------


def _rank_ref(score, valid, beta):
    idx = np.flatnonzero(valid)
    out = np.zeros(len(score))
    if idx.size == 0:
        return np.full(len(score), 1 / len(score))
    order = idx[np.argsort(-score[idx], kind="stable")]  # ties: lower index first
    out[order] = (1.0 / np.arange(1, idx.size + 1)) ** (1 / beta)
    return out / out.sum()


def _stale_ref(last, valid, now):
    age = np.where(valid, np.maximum(now - last, 0), 0).astype(np.float64)
    return age / age.sum() if age.sum() > 0 else valid / valid.sum()


def _plr_ref(score, last, valid, now, beta, rho):
    if not valid.any():
        return np.full(len(score), 1 / len(score))
    return (1 - rho) * _rank_ref(score, valid, beta) + rho * _stale_ref(last, valid, now)


def _coplayer_ref(score, valid, last, size, now, lam, beta, prio, explore):
    k = score.shape[0]
    filled = np.arange(k) < size
    uniform = filled / filled.sum()
    has = valid.any(1) & filled
    best = np.where(valid, score, -np.inf).max(1)
    if not has.any():
        p_r = uniform
    elif prio == "rank":
        p_r = _rank_ref(best, has, beta)
    else:
        p_r = np.eye(k)[np.argmax(np.where(has, best, -np.inf))]
    p_e = _stale_ref(last, filled, now) if explore == "staleness" else uniform
    return (1 - lam) * p_r + lam * p_e


# -- the co-player distribution ----------------------------------------------------------


def test_coplayer_distribution_by_hand():
    """Slots 0 and 2 hold levels (best 0.5, 0.2), slot 1 none, 3 filled slots;
    beta = 1: P_R = (2/3, 0, 1/3); ages (6, 0, 2): P_C = (3/4, 0, 1/4)."""
    cur = _maestro(coplayer_temperature=1.0, exploration=0.1)
    buf = _buffers(cur, {0: [0.1, 0.5], 2: [0.2]})
    last = jnp.array([4, 10, 8, 0, 0, 0, 0, 0], jnp.int32)
    got = np.asarray(jax.jit(cur.coplayer_distribution)(buf, last, 3, 10))
    want = 0.9 * np.array([2 / 3, 0, 1 / 3]) + 0.1 * np.array([0.75, 0, 0.25])
    np.testing.assert_allclose(got, np.r_[want, np.zeros(5)], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("prio", ["rank", "max"])
@pytest.mark.parametrize("explore", ["staleness", "uniform"])
def test_coplayer_distribution_matches_numpy(prio, explore):
    cur = _maestro(coplayer_prioritisation=prio, coplayer_exploration=explore)
    fn = jax.jit(cur.coplayer_distribution)
    # Slot 1 and 4 empty, slots 2 and 5 tie on 0.9, slot 6 unfilled (its level
    # must get no mass), 6 of 8 slots filled.
    entries = {0: [0.1, 0.5], 2: [0.9, 0.2, 0.3], 3: [0.4], 5: [0.9], 6: [5.0]}
    buf = _buffers(cur, entries)
    last = np.array([0, 3, 10, 2, 12, 5, 0, 0], np.int32)
    cases = [(buf, last, 6, 12), (buf, np.full(8, 12, np.int32), 6, 12)]  # all ages 0
    cases.append((cur.empty_buffers(CAP), last, 6, 12))  # nothing buffered yet
    cases.append((buf, last, 1, 12))  # one co-player
    for b, la, size, now in cases:
        got = np.asarray(fn(b, jnp.asarray(la), size, now))
        want = _coplayer_ref(
            np.asarray(b.score), np.asarray(b.valid), la, size, now, 0.1, 0.3, prio, explore
        )
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
        assert np.all(got[size:] == 0) and abs(got.sum() - 1) < 1e-5


def test_level_distribution_per_coplayer_matches_numpy():
    cur = _maestro(buffer_size=10, temperature=0.5, staleness=0.4)
    rng = np.random.default_rng(0)
    score = rng.uniform(0, 1, (CAP, 10)).astype(np.float32)
    score[0, :4] = score[0, 4]  # ties within a buffer
    valid = rng.uniform(size=(CAP, 10)) < 0.6
    valid[3] = False  # an empty buffer
    last = rng.integers(0, 30, (CAP, 10)).astype(np.int32)
    buf = LevelBuffers(
        cur.empty_buffers(CAP).levels, jnp.asarray(score), jnp.asarray(last), jnp.asarray(valid)
    )
    got = np.asarray(jax.jit(cur.level_distribution)(buf, 30))
    for k in range(CAP):
        want = _plr_ref(score[k].astype(np.float64), last[k], valid[k], 30, 0.5, 0.4)
        np.testing.assert_allclose(got[k], want, rtol=1e-5, atol=1e-7)
        if valid[k].any():
            assert np.all(got[k][~valid[k]] == 0)


def test_draws_follow_both_distributions():
    """20k draws at once (p = 1): co-players follow P_B; each replays a level of
    its own buffer, by that buffer's PLR distribution; a buffer under min_fill is
    never replayed from; the draw counts of what was drawn are set."""
    m = 20_000
    cur = _maestro(num_scenarios=m, replay_prob=1.0, exploration=0.3, min_fill=0.5)
    entries = {0: [0.1, 0.5, 0.3], 2: [0.9, 0.2, 0.3, 0.8], 3: [0.4]}  # slot 3: 1 < 3
    buf = _buffers(cur, entries)
    last = jnp.array([0, 3, 10, 2, 12, 5, 0, 0], jnp.int32)
    lib = _lib(6)
    sc, replayed, buf2, last2 = jax.jit(cur.draw)(jax.random.PRNGKey(3), buf, last, 20, lib)
    slot = np.asarray(sc.opponent) - 1
    rep = np.asarray(replayed)
    p_cp = np.asarray(cur.coplayer_distribution(buf, last, 6, 20), np.float64)
    counts = np.bincount(slot, minlength=CAP)
    assert counts[6:].sum() == 0
    assert stats.chisquare(counts[:6], m * p_cp[:6] / p_cp[:6].sum()).pvalue > 1e-3
    np.testing.assert_array_equal(rep >= 0, np.isin(slot, [0, 2]))  # the replayable ones
    psi, got_psi = np.asarray(buf.levels), np.asarray(sc.psi)
    np.testing.assert_array_equal(got_psi[rep >= 0], psi[slot[rep >= 0], rep[rep >= 0]])
    assert bool(jnp.all(genome.is_valid(sc, SPEC, 6, False)))
    probs = np.asarray(cur.level_distribution(buf, 20))
    for k in (0, 2):
        n = len(entries[k])
        c = np.bincount(rep[slot == k], minlength=6)
        assert c[n:].sum() == 0
        want = probs[k, :n].astype(np.float64)
        assert stats.chisquare(c[:n], c.sum() * want / want.sum()).pvalue > 1e-3
    drawn = np.zeros((CAP, 6), bool)
    drawn[slot[rep >= 0], rep[rep >= 0]] = True
    np.testing.assert_array_equal(
        np.asarray(buf2.last_sampled), np.where(drawn, 20, np.asarray(buf.last_sampled))
    )
    np.testing.assert_array_equal(np.asarray(last2), np.where(counts > 0, 20, np.asarray(last)))


# -- the per-co-player buffers -----------------------------------------------------------


def _merge_ref(old_scores, new_scores, b):
    """Scores a buffer keeps: the best ``b`` of its entries then the new ones
    (stable: old entries first among equals)."""
    pool = np.r_[old_scores, new_scores]
    keep = np.argsort(-pool, kind="stable")[:b]
    return pool[keep], keep


def test_levels_enter_only_their_coplayers_buffer():
    cur = _maestro(num_scenarios=8, buffer_size=4)
    buf = _buffers(cur, {0: [0.5, 0.1, 0.7, 0.3], 1: [0.2], 4: [0.6, 0.6]})
    # New levels: two for slot 0 (0.4 evicts a 0.1; the other 0.1 ties the old
    # ones and loses), three for slot 1 (room for all), one for slot 3 (empty).
    # Levels 6 and 7 replay entries (0, 2) and (4, 1).
    slot = jnp.array([0, 0, 1, 1, 1, 3, 0, 4], jnp.int32)
    regret = jnp.array([0.4, 0.1, 0.9, 0.05, 0.0, 0.2, 0.1, 0.8], jnp.float32)
    replayed = jnp.array([-1, -1, -1, -1, -1, -1, 2, 1], jnp.int32)
    levels = genome.random_psi(jax.random.PRNGKey(2), SPEC, (8,))
    out = jax.jit(cur.insert)(buf, slot, levels, replayed, regret, jnp.int32(40))
    psi, new_psi = np.asarray(buf.levels), np.asarray(levels)
    score, valid = np.asarray(out.score), np.asarray(out.valid)
    # Slot 0: entry 2 refreshed to 0.1 (0.7 before); keeps 0.5, 0.4 (new), 0.3, and
    # of the three 0.1s the first old one.
    kept, keep = _merge_ref(np.array([0.5, 0.1, 0.1, 0.3]), np.array([0.4, 0.1]), 4)
    np.testing.assert_allclose(score[0], kept)
    np.testing.assert_array_equal(keep, [0, 4, 3, 1])
    np.testing.assert_array_equal(
        np.asarray(out.levels)[0], np.r_[psi[0, [0]], new_psi[[0]], psi[0, [3, 1]]]
    )
    np.testing.assert_array_equal(np.asarray(out.last_sampled)[0], [0, 40, 3, 1])
    assert valid[0].all()
    # Slot 1: its one old level and all three new ones, best first.
    np.testing.assert_allclose(score[1], [0.9, 0.2, 0.05, 0.0])
    want = np.r_[new_psi[[2]], psi[1, [0]], new_psi[[3, 4]]]
    np.testing.assert_array_equal(np.asarray(out.levels)[1], want)
    # Slot 3: the level played against it; slot 4: entry 1 refreshed to 0.8.
    assert valid[3].sum() == 1 and score[3, 0] == pytest.approx(0.2)
    np.testing.assert_array_equal(np.asarray(out.levels)[3, 0], new_psi[5])
    np.testing.assert_allclose(score[4, :2], [0.8, 0.6])
    # Buffers no new level was played against are unchanged, bit for bit.
    for k in (2, 5, 6, 7):
        for a, b in [(out.levels, buf.levels), (out.score, buf.score), (out.valid, buf.valid)]:
            np.testing.assert_array_equal(np.asarray(a)[k], np.asarray(b)[k])
        np.testing.assert_array_equal(
            np.asarray(out.last_sampled)[k], np.asarray(buf.last_sampled)[k]
        )


def test_replayed_score_is_the_mean_of_its_repeats():
    cur = _maestro(num_scenarios=3, buffer_size=4)
    buf = _buffers(cur, {2: [0.5, 0.1]})
    slot = jnp.array([2, 2, 2], jnp.int32)
    out = cur.insert(
        buf, slot, buf.levels[2, :3], jnp.array([1, 1, 0]), jnp.array([0.2, 0.6, 0.3]), 9
    )
    np.testing.assert_allclose(np.asarray(out.score)[2, :2], [0.4, 0.3], rtol=1e-6)
    assert np.asarray(out.valid)[2].sum() == 2  # replays add no entry


def test_unplayed_scenarios_leave_the_buffers_as_they_were():
    # A pool of envs (--epoch-steps) may play only some scenarios of a generation:
    # an unplayed replay keeps its score, an unplayed new level is not scored.
    cur = _maestro(num_scenarios=4, buffer_size=4)
    buf = _buffers(cur, {2: [0.5, 0.1]})
    slot = jnp.array([2, 2, 2, 2], jnp.int32)
    replayed, regret = jnp.array([0, 1, -1, -1]), jnp.array([0.0, 0.3, 0.0, 0.7])
    played = jnp.array([False, True, False, True])
    out = cur.insert(buf, slot, buf.levels[2, :4], replayed, regret, 9, played)
    np.testing.assert_allclose(np.asarray(out.score)[2, :3], [0.7, 0.5, 0.3], rtol=1e-6)
    assert np.asarray(out.valid)[2].sum() == 3  # the played new level only
    everyone = cur.insert(buf, slot, buf.levels[2, :4], replayed, regret, 9)
    assert np.asarray(everyone.valid)[2].sum() == 4
    np.testing.assert_allclose(np.asarray(everyone.score)[2], [0.7, 0.3, 0.0, 0.0], rtol=1e-6)


def test_ring_wrap_empties_the_overwritten_coplayers_buffer():
    cur = _maestro(num_scenarios=4, buffer_size=4, replay_prob=0.0)
    state = cur.init(jax.random.PRNGKey(0), _lib(CAP))
    state = state.replace(buffers=_buffers(cur, {k: [0.1 * (k + 1)] for k in range(CAP)}))
    state = state.replace(drawn_at=jnp.int32(36), count=jnp.int32(40), added=jnp.int32(10))
    # Checkpoint 11 went to slot 2 (0-based), which held checkpoint 3.
    new = jax.jit(cur.update)(jax.random.PRNGKey(1), state, _results(_lib(CAP, 11), [0.0] * 4))
    valid = np.asarray(new.buffers.valid)
    assert valid[2].sum() == 0  # emptied, this epoch's levels against slot 2 included
    assert all(valid[k, 0] for k in range(CAP) if k != 2)
    drawn_again = 2 in set(np.asarray(new.current.opponent) - 1)
    assert int(new.coplayer_last[2]) == (40 if drawn_again else 36)
    # Before the ring wraps nothing is dropped; the new slot's clock starts.
    fresh = cur.init(jax.random.PRNGKey(0), _lib(3))
    fresh = fresh.replace(buffers=_buffers(cur, {0: [0.3], 1: [0.2]}), drawn_at=jnp.int32(4))
    nxt = cur.retire(fresh.buffers, fresh.coplayer_last, _lib(4), jnp.int32(4))
    assert np.asarray(nxt[0].valid).sum() == 2 and int(nxt[1][3]) == 4


def test_several_checkpoints_a_generation_are_each_a_new_coplayer():
    # --checkpoint-steps: one generation added checkpoints 6-10 (0-based) to a ring
    # of 8 that held 0-5: slots 6 and 7 are new, slots 0-2 were overwritten (their
    # buffers emptied); every written slot's staleness clock starts at the epoch's
    # draw count; slots 3-5 keep their levels and clocks.
    cur = _maestro(num_scenarios=4, buffer_size=4, replay_prob=0.0)
    state = cur.init(jax.random.PRNGKey(0), _lib(6))
    assert int(state.added) == 6
    state = state.replace(
        buffers=_buffers(cur, {k: [0.1 * (k + 1)] for k in range(6)}),
        coplayer_last=jnp.arange(CAP, dtype=jnp.int32),
        drawn_at=jnp.int32(36),
        count=jnp.int32(40),
    )
    buffers, clock = cur.retire(state.buffers, state.coplayer_last, _lib(CAP, 11), jnp.int32(36), 6)
    valid = np.asarray(buffers.valid)
    assert [valid[k].sum() for k in range(CAP)] == [0, 0, 0, 1, 1, 1, 0, 0]
    np.testing.assert_array_equal(np.asarray(clock), [36, 36, 36, 3, 4, 5, 36, 36])
    new = jax.jit(cur.update)(jax.random.PRNGKey(1), state, _results(_lib(CAP, 11), [0.0] * 4))
    assert int(new.added) == 11
    kept = np.asarray(new.buffers.valid)[3:6, 0]
    assert kept.all()  # the levels of the slots no checkpoint touched stay
    # No checkpoint this generation (a short one): nothing changes.
    same, clock2 = cur.retire(state.buffers, state.coplayer_last, _lib(6), jnp.int32(36), 6)
    np.testing.assert_array_equal(np.asarray(same.valid), np.asarray(state.buffers.valid))
    np.testing.assert_array_equal(np.asarray(clock2), np.arange(CAP))


# -- robust PLR's learn weight, jit and vmap -----------------------------------------


def _run(cur, lib, epochs, seed=0):
    state = cur.init(jax.random.PRNGKey(seed), lib)
    update = jax.jit(cur.update)
    rng = np.random.default_rng(seed)
    for i in range(epochs):
        regret = rng.uniform(0, 1, cur.num_scenarios)
        state = update(jax.random.PRNGKey(100 + i), state, _results(lib, regret))
    return state


def test_learn_weight_is_zero_on_new_levels_and_one_on_replayed():
    cur = _maestro(num_scenarios=32, buffer_size=8, min_fill=0.25)
    lib = _lib(3)
    first = cur.init(jax.random.PRNGKey(0), lib)
    w = cur.learn_weight(first)
    assert w.shape == (32,) and w.dtype == jnp.float32 and np.all(np.asarray(w) == 0)
    state = _run(cur, lib, 3)
    rep = np.asarray(state.replayed)
    assert 0 < (rep >= 0).sum() < 32  # both kinds this epoch
    w = np.asarray(jax.jit(cur.learn_weight)(state))
    np.testing.assert_array_equal(w, (rep >= 0).astype(np.float32))
    # Replayed scenarios are levels of their co-player's buffer; new ones are not.
    slot = np.asarray(state.current.opponent) - 1
    stored = np.asarray(state.buffers.levels)[slot, np.maximum(rep, 0)]
    np.testing.assert_array_equal(np.asarray(state.current.psi)[rep >= 0], stored[rep >= 0])
    both = dataclasses.replace(cur, train_new_levels=True)
    assert np.all(np.asarray(both.learn_weight(state)) == 1)


def test_jit_and_vmap_over_seeds():
    """Three seeds with libraries of different sizes, vmapped; each seed's state
    equals the one it gets alone."""
    cur = _maestro(num_scenarios=12, buffer_size=6, min_fill=0.3)
    libs = [_lib(1), _lib(4), _lib(CAP, 13)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *libs)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    states = jax.jit(jax.vmap(cur.init))(keys, stacked)
    update = jax.jit(jax.vmap(cur.update))
    weight = jax.jit(jax.vmap(cur.learn_weight))
    update_one = jax.jit(cur.update)
    rng = np.random.default_rng(1)
    for i in range(4):
        regret = jnp.asarray(rng.uniform(0, 1, (3, 12)), jnp.float32)
        res = jax.vmap(_results)(stacked, regret)
        ukeys = jax.random.split(jax.random.PRNGKey(10 + i), 3)
        prev = states
        states = update(ukeys, states, res)
        one = jax.tree.map(lambda x: x[1], prev)
        alone = update_one(ukeys[1], one, _results(libs[1], regret[1]))
        for a, b in zip(jax.tree.leaves(states), jax.tree.leaves(alone), strict=True):
            np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(b))
    w = np.asarray(weight(states))
    np.testing.assert_array_equal(w, (np.asarray(states.replayed) >= 0).astype(np.float32))
    for s, lib in enumerate(libs):
        sc = jax.tree.map(lambda x, s=s: x[s], states.current)
        assert bool(jnp.all(genome.is_valid(sc, SPEC, lib.size, False)))
        valid = np.asarray(states.buffers.valid[s])
        assert not valid[int(lib.size) :].any()  # no level for an unfilled slot


# -- gems_nogenetic and the options ------------------------------------------------------


def _ctx(m):
    return Context(ENV, None, SPEC, m, 0.1)


def test_nogenetic_one_buffer_of_whole_genomes():
    options = curricula.method("gems_nogenetic").options(("buffer=8", "min_fill=0.25"))
    cur = curricula.build("gems_nogenetic", options, _ctx(32))
    assert not cur.coplayer and cur.allow_genopt
    lib = _lib(3)
    state = _run(cur, lib, 3)
    assert state.buffers.score.shape == (1, 8)
    assert isinstance(state.buffers.levels, genome.Scenarios)
    rep = np.asarray(state.replayed)
    assert 0 < (rep >= 0).sum() < 32
    w = np.asarray(cur.learn_weight(state))
    np.testing.assert_array_equal(w, (rep >= 0).astype(np.float32))
    stored = jax.tree.map(lambda x: x[0][np.maximum(rep, 0)], state.buffers.levels)
    for a, b in zip(jax.tree.leaves(state.current), jax.tree.leaves(stored), strict=True):
        np.testing.assert_array_equal(np.asarray(a)[rep >= 0], np.asarray(b)[rep >= 0])
    assert np.any(np.asarray(state.buffers.levels.opponent)[np.asarray(state.buffers.valid)] == 0)
    # Before the ring wraps nothing goes; then checkpoint 5 overwrites slot 1 (gene 2)
    # of 3: its entries go, the others stay.
    buf = state.buffers.replace(
        levels=state.buffers.levels.replace(opponent=jnp.array([[0, 1, 2, 3, 2, 1, 0, 2]])),
        valid=jnp.ones((1, 8), bool),
    )
    out, _ = cur.retire(buf, state.coplayer_last, _lib(3, 3, capacity=4), jnp.int32(0))
    np.testing.assert_array_equal(np.asarray(out.valid)[0], [1, 1, 1, 1, 1, 1, 1, 1])
    out, _ = cur.retire(buf, state.coplayer_last, _lib(3, 5, capacity=3), jnp.int32(0))
    np.testing.assert_array_equal(np.asarray(out.valid)[0], [1, 1, 0, 1, 0, 1, 1, 0])
    # Checkpoints 3-5 in one generation overwrite every slot: only GenOpt's stay.
    out, _ = cur.retire(buf, state.coplayer_last, _lib(3, 6, capacity=3), jnp.int32(0), 3)
    np.testing.assert_array_equal(np.asarray(out.valid)[0], [1, 0, 0, 0, 0, 0, 1, 0])


def test_options_and_defaults():
    cfg = LevelReplayConfig()
    assert (cfg.exploration, cfg.buffer, cfg.replay_prob) == (0.1, 1000, 0.5)
    assert (cfg.temperature, cfg.staleness, cfg.min_fill) == (0.3, 0.3, 0.5)
    assert cfg.coplayer_prioritisation == "rank" and cfg.coplayer_exploration == "staleness"
    assert not cfg.train_new_levels
    cur = curricula.build("maestro", cfg, _ctx(8))
    assert cur.coplayer and not cur.allow_genopt and cur.min_entries == 500
    lib = _lib(2)
    assert cur.init(jax.random.PRNGKey(0), lib).buffers.score.shape == (CAP, 1000)
    opts = curricula.method("maestro").options(("coplayer_exploration='uniform'",))
    assert opts.coplayer_exploration == "uniform"
    for bad in ("coplayer_exploration='x'", "coplayer_prioritisation='y'", "min_fill=2"):
        with pytest.raises(ValueError, match="out of range"):
            curricula.method("maestro").options((bad,)).check()


def test_a_run_whose_buffers_never_fill_says_it_trained_nothing(tmp_path):
    """Robust PLR trains on replayed levels only: with Table 9's buffer of 1000 a
    tiny run replays none, so its learner never trains; the run says so. With a
    buffer of 2 (one level to replay from) later generations train."""
    with pytest.warns(UserWarning, match="trained on no scenario"):
        run = train(tiny_config(algo="maestro", epochs=3, out=str(tmp_path / "never")))
    assert [r["trained_share"] for r in metrics_rows(run)] == [0.0, 0.0, 0.0]
    assert all(r["approx_kl"] == 0.0 for r in metrics_rows(run))  # no PPO step was taken

    options = ("buffer=2", "min_fill=0.5")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = train(
            tiny_config(algo="maestro", epochs=3, algo_options=options, out=str(tmp_path / "two"))
        )
    shares = [r["trained_share"] for r in metrics_rows(run)]
    assert shares[0] == 0.0 and max(shares) > 0.0  # the first generation has nothing to replay

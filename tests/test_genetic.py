"""The GEMS genetic step: reference tests against plain Python/NumPy, properties
(hypothesis) and statistics with fixed seeds (scipy)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

import envs_jax
from envs_jax.base import EnvSpec, Gene
from gemsjax import genetic
from gemsjax.genetic import GeneticConfig
from gemsjax.genome import GenomeSpec, Scenarios, is_valid, random_scenarios

PONG = GenomeSpec.from_env_spec(envs_jax.make("pong").spec)
# Mixed genes, a multi-column action, few rows (so clamping at L_max is common).
MIXED = GenomeSpec(
    psi_low=(-2.0, 0.5, 0.0),
    psi_high=(3.0, 1.5, 0.0),
    psi_discrete=(True, False, True),
    l_max=5,
    action_dim=4,
    max_hold=7,
)
NO_PSI = GenomeSpec((), (), (), l_max=3, action_dim=1, max_hold=2)
SPECS = (PONG, MIXED, NO_PSI)
K = 48  # pairs per batch in the property tests


# -- independent NumPy helpers ----------------------------------------------------


def np_genomes(rng, spec, num, library_size):
    """Random genomes built with NumPy; lengths favour the extremes 1 and L_max."""
    low, high = np.array(spec.psi_low), np.array(spec.psi_high)
    disc = np.array(spec.psi_discrete, bool)
    cont = rng.uniform(low, high, (num, spec.psi_dim))
    ints = rng.integers(low.astype(int), high.astype(int) + 1, (num, spec.psi_dim))
    length = rng.choice([1, spec.l_max, *range(1, spec.l_max + 1)], num)
    return Scenarios(
        opponent=jnp.asarray(rng.integers(0, library_size + 1, num), jnp.int32),
        genopt_hold=jnp.asarray(rng.integers(1, spec.max_hold + 1, (num, spec.l_max)), jnp.int32),
        genopt_action=jnp.asarray(
            rng.uniform(-1, 1, (num, spec.l_max, spec.action_dim)), jnp.float32
        ),
        genopt_length=jnp.asarray(length, jnp.int32),
        psi=jnp.asarray(np.where(disc, ints, cont), jnp.float32),
    )


def as_np(sc):
    return {f.name: np.asarray(getattr(sc, f.name)) for f in dataclasses.fields(sc)}


def np_valid(sc, spec, library_size, allow_genopt=True):
    s = as_np(sc)
    m = s["opponent"].shape[0]
    assert s["opponent"].dtype == np.int32 and s["genopt_hold"].dtype == np.int32
    assert s["genopt_length"].dtype == np.int32
    assert s["genopt_action"].dtype == np.float32 and s["psi"].dtype == np.float32
    assert s["genopt_hold"].shape == (m, spec.l_max)
    assert s["genopt_action"].shape == (m, spec.l_max, spec.action_dim)
    assert s["psi"].shape == (m, spec.psi_dim)
    lo = 0 if allow_genopt or library_size == 0 else 1
    ok = (s["opponent"] >= lo) & (s["opponent"] <= library_size)
    ok &= (s["genopt_length"] >= 1) & (s["genopt_length"] <= spec.l_max)
    ok &= ((s["genopt_hold"] >= 1) & (s["genopt_hold"] <= spec.max_hold)).all(1)
    ok &= (np.abs(s["genopt_action"]) <= 1).all((1, 2))
    psi = s["psi"]
    disc = np.array(spec.psi_discrete, bool)
    ok &= ((psi >= np.array(spec.psi_low)) & (psi <= np.array(spec.psi_high))).all(1)
    ok &= (~disc | (psi == np.round(psi))).all(1)
    return ok


def genome(s, i):
    """One genome as plain Python: head list and list of valid (hold, action) rows."""
    head = [int(s["opponent"][i])] + [float(v) for v in s["psi"][i]]
    rows = [
        (int(s["genopt_hold"][i, k]), tuple(s["genopt_action"][i, k].tolist()))
        for k in range(int(s["genopt_length"][i]))
    ]
    return head, rows


def all_rows(s, i):
    return {
        (int(s["genopt_hold"][i, k]), tuple(s["genopt_action"][i, k].tolist()))
        for k in range(s["genopt_hold"].shape[1])
    }


def ref_crossover(gm, gn, cut, l_max):
    """Appendix E with prefix-length cuts, clamped to [1, L_max] rows."""
    (hm, rm), (hn, rn) = gm, gn
    e0, e1, e2 = cut
    p_head, q_head = hm[:e0] + hn[e0:], hn[:e0] + hm[e0:]
    p_rows, q_rows = rm[:e1] + rn[e2:], rn[:e2] + rm[e1:]
    p_rows = (p_rows or rm[:1])[:l_max]
    q_rows = (q_rows or rn[:1])[:l_max]
    return (p_head, p_rows), (q_head, q_rows)


def np_cuts(rng, spec, m, n):
    """Uniform cut points, with the extremes forced a third of the time."""
    lm, ln = np.asarray(m.genopt_length), np.asarray(n.genopt_length)
    e0 = rng.integers(0, spec.head_size + 1, len(lm))
    e1, e2 = rng.integers(0, lm + 1), rng.integers(0, ln + 1)
    ext = rng.random((3, len(lm))) < 1 / 3
    side = rng.random((3, len(lm))) < 0.5
    e0 = np.where(ext[0], np.where(side[0], 0, spec.head_size), e0)
    e1 = np.where(ext[1], np.where(side[1], 0, lm), e1)
    e2 = np.where(ext[2], np.where(side[2], 0, ln), e2)
    return np.stack([e0, e1, e2], 1).astype(np.int32)


def assert_child(s, i, want):
    head, rows = genome(s, i)
    assert head == want[0]
    assert rows == want[1]


# -- jitted entry points (compiled once per spec) -------------------------------------

crossover_at = jax.jit(genetic.crossover_at, static_argnames="spec")
crossover = jax.jit(genetic.crossover, static_argnames="spec")
mutate_at = jax.jit(genetic.mutate_at, static_argnames="spec")
mutate_with = jax.jit(genetic.mutate_with, static_argnames=("spec", "return_mask"))
mutate = jax.jit(genetic.mutate, static_argnames=("spec", "allow_genopt", "return_mask"))
random_jit = jax.jit(random_scenarios, static_argnames=("spec", "num", "allow_genopt"))
valid_jit = jax.jit(is_valid, static_argnames=("spec", "allow_genopt"))


# -- genome ---------------------------------------------------------------------------


def test_genome_spec_from_env_spec():
    assert (PONG.l_max, PONG.action_dim, PONG.max_hold, PONG.psi_dim) == (16, 1, 75, 4)
    assert PONG.psi_discrete == (False, True, True, True)
    team = EnvSpec("t", 3, 5, act_dim=2, max_steps=25, genes=(Gene("g", 0, 2, True),), team_size=2)
    spec = GenomeSpec.from_env_spec(team, l_max=8)
    assert (spec.action_dim, spec.max_hold, spec.l_max) == (4, 6, 8)
    assert hash(spec) == hash(GenomeSpec.from_env_spec(team, l_max=8))
    with pytest.raises(ValueError, match="l_max"):
        GenomeSpec.from_env_spec(team, l_max=0)
    with pytest.raises(ValueError, match="low <= high"):
        GenomeSpec((1.0,), (0.0,), (False,))
    with pytest.raises(ValueError, match="integer bounds"):
        GenomeSpec((0.5,), (2.0,), (True,))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    library_size=st.integers(0, 40),
    allow_genopt=st.booleans(),
    spec=st.sampled_from(SPECS),
)
def test_random_scenarios_valid(seed, library_size, allow_genopt, spec):
    sc = random_jit(jax.random.key(seed), spec, 64, jnp.int32(library_size), allow_genopt)
    assert np_valid(sc, spec, library_size, allow_genopt).all()
    assert bool(valid_jit(sc, spec, library_size, allow_genopt).all())
    if not allow_genopt and library_size > 0:
        assert (np.asarray(sc.opponent) >= 1).all()


def test_random_scenarios_uniform_opponent_and_length():
    sc = random_jit(jax.random.key(7), MIXED, 6000, jnp.int32(5), True)
    for values, k in ((sc.opponent, 6), (sc.genopt_length - 1, MIXED.l_max)):
        counts = np.bincount(np.asarray(values), minlength=k)
        assert stats.chisquare(counts).pvalue > 1e-3
    disc = np.asarray(sc.psi[:, 0]).astype(int) + 2  # gene in {-2..3}
    assert stats.chisquare(np.bincount(disc, minlength=6)).pvalue > 1e-3
    sc = random_jit(jax.random.key(8), MIXED, 6000, jnp.int32(5), False)
    counts = np.bincount(np.asarray(sc.opponent), minlength=6)
    assert counts[0] == 0 and stats.chisquare(counts[1:]).pvalue > 1e-3
    empty = random_jit(jax.random.key(9), MIXED, 50, jnp.int32(0), False)
    assert (np.asarray(empty.opponent) == 0).all()  # GenOpt: the only valid index


# -- fitness and parents -------------------------------------------------------------


def test_parent_probabilities_formula_and_fallbacks():
    g = np.array([1.0, 0.0, -1.0, -0.5, 1.0])
    d = np.array([0.3, 0.2, 0.1, 0.0, 0.7])
    w = d * (1 - g)
    np.testing.assert_allclose(genetic.parent_probabilities(g, d), w / w.sum(), rtol=1e-6)
    zero = np.zeros(5)
    np.testing.assert_allclose(
        genetic.parent_probabilities(g, zero), (1 - g) / (1 - g).sum(), rtol=1e-6
    )
    # Regrets only on won scenarios: the product sums to 0, so (1 - G) too.
    won_only = np.array([0.5, 0, 0, 0, 0.5])
    np.testing.assert_allclose(
        genetic.parent_probabilities(g, won_only), (1 - g) / (1 - g).sum(), rtol=1e-6
    )
    np.testing.assert_allclose(genetic.parent_probabilities(np.ones(5), zero), np.full(5, 0.2))
    # Ablations.
    np.testing.assert_allclose(
        genetic.parent_probabilities(g, d, use_regret=False), (1 - g) / (1 - g).sum(), rtol=1e-6
    )
    np.testing.assert_allclose(
        genetic.parent_probabilities(g, d, use_outcome=False), d / d.sum(), rtol=1e-6
    )
    np.testing.assert_allclose(
        genetic.parent_probabilities(g, zero, use_outcome=False), np.full(5, 0.2)
    )
    np.testing.assert_allclose(
        genetic.parent_probabilities(np.ones(5), d, use_regret=False), np.full(5, 0.2)
    )
    p = jax.jit(genetic.parent_probabilities)(jnp.asarray(g), jnp.asarray(d))
    assert p.shape == (5,) and abs(float(p.sum()) - 1) < 1e-6


@pytest.mark.parametrize(
    "g,d",
    [
        ([1, 0, -1, -0.5, 0.25, -1, 0, 1], [0.3, 0.2, 0.1, 0.0, 0.7, 0.05, 0.4, 0.9]),
        ([1, 0, -1, -0.5, 0.25, -1, 0, 1], [0.0] * 8),  # fallback 1: p ∝ (1 - G)
        ([1.0] * 8, [0.0] * 8),  # fallback 2: uniform
    ],
)
def test_sampled_parent_frequencies_chi_square(g, d):
    g, d = np.asarray(g, np.float32), np.asarray(d, np.float32)
    probs = genetic.parent_probabilities(g, d)
    idx = np.asarray(genetic.sample_parents(jax.random.key(0), probs, 20000))
    counts = np.bincount(idx, minlength=len(g))
    expect = np.asarray(probs, np.float64) * len(idx)
    assert (counts[expect == 0] == 0).all()
    pos = expect > 0
    assert (
        stats.chisquare(counts[pos], expect[pos] * counts.sum() / expect[pos].sum()).pvalue > 1e-3
    )


@pytest.mark.parametrize("fallback", ["none", "regret_zero", "all_won"])
def test_next_generation_parent_frequencies(fallback):
    """End to end: with no crossover and no mutation the children are copies of
    their parents, identified here by a unique psi gene."""
    n = 10
    spec = GenomeSpec((0.0,), (100.0,), (False,), l_max=4, action_dim=1, max_hold=3)
    pop = random_scenarios(jax.random.key(1), spec, n, 3)
    pop = pop.replace(psi=jnp.arange(n, dtype=jnp.float32)[:, None])
    g = np.array([1, 1, 0, 0, -1, -1, 0.5, -0.5, 1, 0], np.float32)
    d = np.linspace(0.1, 1.0, n).astype(np.float32)
    if fallback == "regret_zero":
        d[:] = 0
    if fallback == "all_won":
        g[:], d[:] = 1, 0
    w = {"none": d * (1 - g), "regret_zero": 1 - g, "all_won": np.ones(n)}[fallback]
    w = w.astype(np.float64)
    cfg = GeneticConfig(m_train=5000, mutation_rate=0.0, use_crossover=False)
    kids = genetic.next_generation(jax.random.key(2), pop, g, d, cfg, 3, spec)
    counts = np.bincount(np.asarray(kids.psi[:, 0]).astype(int), minlength=n)
    pos = w > 0
    assert (counts[~pos] == 0).all()
    expect = w[pos] / w[pos].sum() * counts.sum()
    assert stats.chisquare(counts[pos], expect).pvalue > 1e-3


# -- crossover -----------------------------------------------------------------------


@pytest.mark.parametrize("spec", SPECS, ids=["pong", "mixed", "no_psi"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crossover_matches_reference(spec, seed):
    rng = np.random.default_rng(seed)
    m, n = np_genomes(rng, spec, K, 6), np_genomes(rng, spec, K, 6)
    cuts = np_cuts(rng, spec, m, n)
    p, q = crossover_at(m, n, cuts, spec)
    sm, sn, sp, sq = as_np(m), as_np(n), as_np(p), as_np(q)
    for i in range(K):
        want_p, want_q = ref_crossover(genome(sm, i), genome(sn, i), cuts[i], spec.l_max)
        assert_child(sp, i, want_p)
        assert_child(sq, i, want_q)
    assert np_valid(p, spec, 6).all() and np_valid(q, spec, 6).all()


def test_crossover_degenerate_cuts_hand_segments_over_whole():
    spec = MIXED
    rng = np.random.default_rng(5)
    m, n = np_genomes(rng, spec, 1, 4), np_genomes(rng, spec, 1, 4)
    m = m.replace(genopt_length=jnp.array([3], jnp.int32))
    n = n.replace(genopt_length=jnp.array([2], jnp.int32))
    sm, sn = as_np(m), as_np(n)
    (hm, rm), (hn, rn) = genome(sm, 0), genome(sn, 0)
    H = spec.head_size

    def cross(e0, e1, e2):
        p, q = crossover_at(m, n, np.array([[e0, e1, e2]], np.int32), spec)
        return genome(as_np(p), 0), genome(as_np(q), 0)

    (p, q) = cross(0, 0, 0)  # everything from the other parent, undivided
    assert p == (hn, rn) and q == (hm, rm)
    (p, q) = cross(H, 3, 2)  # everything kept
    assert p == (hm, rm) and q == (hn, rn)
    (p, q) = cross(0, 3, 0)  # m's table whole then n's whole, truncated to L_max
    assert p[0] == hn and q[0] == hm
    assert p[1] == (rm + rn)[: spec.l_max] and q[1] == rn[:1]  # q would be empty
    (p, q) = cross(H, 0, 2)  # n's table whole then m's whole; p would be empty
    assert q[1] == (rn + rm)[: spec.l_max] and p[1] == rm[:1]
    (p, q) = cross(2, 1, 1)  # interior cuts
    assert p[0] == hm[:2] + hn[2:] and q[0] == hn[:2] + hm[2:]
    assert p[1] == rm[:1] + rn[1:] and q[1] == rn[:1] + rm[1:]


def test_sample_cuts_uniform_and_in_range():
    spec = MIXED
    rng = np.random.default_rng(3)
    m, n = np_genomes(rng, spec, 5000, 2), np_genomes(rng, spec, 5000, 2)
    cuts = np.asarray(genetic.sample_cuts(jax.random.key(4), m, n, spec))
    lm, ln = np.asarray(m.genopt_length), np.asarray(n.genopt_length)
    assert (cuts >= 0).all() and (cuts[:, 0] <= spec.head_size).all()
    assert (cuts[:, 1] <= lm).all() and (cuts[:, 2] <= ln).all()
    counts = np.bincount(cuts[:, 0], minlength=spec.head_size + 1)
    assert stats.chisquare(counts).pvalue > 1e-3
    sel = lm == spec.l_max  # eta_1 uniform over {0..L_max} for full tables
    assert stats.chisquare(np.bincount(cuts[sel, 1], minlength=spec.l_max + 1)).pvalue > 1e-3


def _check_provenance(child, parents, spec):
    """Every gene of child i sits at its own head position in one of parents[*][i],
    and every table row (padding too) is a row of one of them."""
    sc, sps = as_np(child), [as_np(p) for p in parents]
    for i in range(child.opponent.shape[0]):
        assert any(sc["opponent"][i] == s["opponent"][i] for s in sps)
        for j in range(spec.psi_dim):
            assert any(sc["psi"][i, j] == s["psi"][i, j] for s in sps)
        rows = set().union(*(all_rows(s, i) for s in sps))
        assert all_rows(sc, i) <= rows


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), spec=st.sampled_from(SPECS))
def test_crossover_children_valid_and_inherited(seed, spec):
    rng = np.random.default_rng(seed)
    lib = int(rng.integers(0, 9))
    m, n = np_genomes(rng, spec, K, lib), np_genomes(rng, spec, K, lib)
    p, q = crossover(jax.random.key(seed), m, n, spec)
    for c in (p, q):
        assert np_valid(c, spec, lib).all()
        _check_provenance(c, (m, n), spec)
    # Rows are conserved unless a child was clamped.
    lm, ln = np.asarray(m.genopt_length), np.asarray(n.genopt_length)
    lp, lq = np.asarray(p.genopt_length), np.asarray(q.genopt_length)
    clamped = (lp == 1) | (lq == 1) | (lp == spec.l_max) | (lq == spec.l_max)
    assert ((lp + lq == lm + ln) | clamped).all()


# -- mutation -------------------------------------------------------------------------


@pytest.mark.parametrize("spec", SPECS, ids=["pong", "mixed", "no_psi"])
def test_mutate_at_matches_reference(spec):
    rng = np.random.default_rng(11)
    c, r = np_genomes(rng, spec, K, 3), np_genomes(rng, spec, K, 3)
    mutated, keep_first = rng.random(K) < 0.5, rng.random(K) < 0.5
    cuts = np_cuts(rng, spec, c, r)
    out = as_np(mutate_at(c, r, mutated, keep_first, cuts, spec))
    sc, sr = as_np(c), as_np(r)
    for i in range(K):
        if mutated[i]:
            pq = ref_crossover(genome(sc, i), genome(sr, i), cuts[i], spec.l_max)
            want = pq[0] if keep_first[i] else pq[1]
        else:
            want = genome(sc, i)
            for name in sc:  # untouched, padding included
                np.testing.assert_array_equal(out[name][i], sc[name][i])
        assert_child(out, i, want)


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    lib=st.integers(0, 30),
    allow_genopt=st.booleans(),
    spec=st.sampled_from(SPECS),
)
def test_mutation_valid_and_inherited(seed, lib, allow_genopt, spec):
    rng = np.random.default_rng(seed)
    kids = np_genomes(rng, spec, K, lib)
    if not allow_genopt and lib > 0:
        kids = kids.replace(opponent=jnp.maximum(kids.opponent, 1))
    partners = random_jit(jax.random.key(seed + 1), spec, K, jnp.int32(lib), allow_genopt)
    out, mask = mutate_with(jax.random.key(seed), kids, partners, spec, 0.5, return_mask=True)
    assert np_valid(out, spec, lib, allow_genopt).all()
    _check_provenance(out, (kids, partners), spec)
    mask = np.asarray(mask)
    for name, x in as_np(out).items():  # children not mutated are untouched
        np.testing.assert_array_equal(x[~mask], as_np(kids)[name][~mask])
    out = mutate(jax.random.key(seed), kids, spec, 0.5, jnp.int32(lib), allow_genopt)
    assert np_valid(out, spec, lib, allow_genopt).all()


def test_mutation_rate_holds():
    rng = np.random.default_rng(0)
    kids = np_genomes(rng, MIXED, 20000, 3)
    for rate in (0.1, 0.37):
        _, mask = mutate(jax.random.key(1), kids, MIXED, rate, jnp.int32(3), True, True)
        hits = int(np.asarray(mask).sum())
        assert stats.binomtest(hits, 20000, rate).pvalue > 1e-3
    out, mask = mutate(jax.random.key(2), kids, MIXED, 0.0, jnp.int32(3), True, True)
    assert not np.asarray(mask).any()
    assert all(
        (a == b).all() for a, b in zip(as_np(out).values(), as_np(kids).values(), strict=True)
    )
    _, mask = mutate(jax.random.key(3), kids, MIXED, 1.0, jnp.int32(3), True, True)
    assert np.asarray(mask).all()


# -- next generation -----------------------------------------------------------------

CONFIGS = (
    GeneticConfig(m_train=61),
    GeneticConfig(
        m_train=40, use_regret=False, use_outcome=False, use_crossover=False, mutation_rate=0.5
    ),
    GeneticConfig(m_train=33, allow_genopt=False, mutation_rate=1.0),
)


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    lib=st.integers(0, 20),
    grow=st.integers(0, 3),
    config=st.sampled_from(CONFIGS),
)
def test_next_generation_valid(seed, lib, grow, config):
    spec = MIXED
    rng = np.random.default_rng(seed)
    pop = np_genomes(rng, spec, 50, lib)
    g = rng.choice([-1.0, 0.0, 1.0], 50).astype(np.float32)
    d = (rng.random(50) * (rng.random(50) < 0.5)).astype(np.float32)
    new_lib = lib + grow  # the library grows between generations
    kids, info = genetic.next_generation(
        jax.random.key(seed), pop, g, d, config, jnp.int32(new_lib), spec, return_info=True
    )
    assert kids.opponent.shape == (config.m_train,)
    assert np_valid(kids, spec, new_lib, config.allow_genopt).all()
    if not config.allow_genopt and new_lib > 0:
        assert (np.asarray(kids.opponent) >= 1).all()
    probs = np.asarray(info["probs"])
    assert (probs[np.asarray(info["parents"])] > 0).all()


def test_next_generation_vmap_over_seeds_and_traced_library():
    spec, cfg = PONG, GeneticConfig(m_train=30)
    seeds = 8
    pops = jax.vmap(lambda k: random_scenarios(k, spec, 30, 4))(
        jax.random.split(jax.random.key(0), seeds)
    )
    g = jnp.zeros((seeds, 30)).at[:, ::3].set(-1.0)
    d = jnp.ones((seeds, 30))
    step = jax.jit(
        jax.vmap(
            lambda k, p, o, r, lib: genetic.next_generation(k, p, o, r, cfg, lib, spec),
            in_axes=(0, 0, 0, 0, None),
        )
    )
    keys = jax.random.split(jax.random.key(1), seeds)
    kids = step(keys, pops, g, d, jnp.int32(5))
    assert kids.psi.shape == (seeds, 30, spec.psi_dim)
    for s in range(seeds):
        one = jax.tree_util.tree_map(lambda x, s=s: x[s], kids)
        assert np_valid(one, spec, 5).all()
        if s >= 2:
            continue
        want = genetic.next_generation(
            keys[s], jax.tree_util.tree_map(lambda x, s=s: x[s], pops), g[s], d[s], cfg, 5, spec
        )
        for a, b in zip(
            jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(want), strict=True
        ):
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(kids.psi[0], kids.psi[1])


def test_no_genopt_moves_inherited_genopt_opponents():
    spec = MIXED
    pop = random_scenarios(jax.random.key(0), spec, 20, 0)  # all opponent 0
    cfg = GeneticConfig(m_train=20, allow_genopt=False)
    kids = genetic.next_generation(
        jax.random.key(1), pop, jnp.zeros(20), jnp.ones(20), cfg, 3, spec
    )
    assert (np.asarray(kids.opponent) >= 1).all() and (np.asarray(kids.opponent) <= 3).all()


def test_config_validate_and_shape_errors():
    GeneticConfig().validate()
    for bad, msg in (
        (dict(m_train=0), "m_train"),
        (dict(m_train=2.5), "m_train"),
        (dict(mutation_rate=1.5), "mutation_rate"),
        (dict(mutation_rate=-0.1), "mutation_rate"),
        (dict(use_regret=1), "use_regret"),
    ):
        with pytest.raises(ValueError, match=msg):
            GeneticConfig(**bad).validate()
    pop = random_scenarios(jax.random.key(0), MIXED, 10, 1)
    with pytest.raises(ValueError, match="outcome and regret"):
        genetic.next_generation(
            jax.random.key(0), pop, jnp.zeros(9), jnp.zeros(10), GeneticConfig(m_train=4), 1, MIXED
        )
    with pytest.raises(ValueError, match="genopt_hold"):
        genetic.next_generation(
            jax.random.key(0), pop, jnp.zeros(10), jnp.zeros(10), GeneticConfig(m_train=4), 1, PONG
        )


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), spec=st.sampled_from(SPECS))
def test_end_cuts_hand_segments_over_whole(seed, spec):
    """eta at 0 or the full length: the cut parent's segment goes whole to one child
    (the table up to truncation at L_max)."""
    rng = np.random.default_rng(seed)
    m, n = np_genomes(rng, spec, K, 5), np_genomes(rng, spec, K, 5)
    lm, ln = np.asarray(m.genopt_length), np.asarray(n.genopt_length)
    e0 = np.where(rng.random(K) < 0.5, 0, spec.head_size)
    e1 = np.where(rng.random(K) < 0.5, 0, lm)
    e2 = rng.integers(0, ln + 1)
    cuts = np.stack([e0, e1, e2], 1).astype(np.int32)
    p, q = crossover_at(m, n, cuts, spec)
    sm, sn, sp, sq = as_np(m), as_np(n), as_np(p), as_np(q)
    for i in range(K):
        (hm, rm), (hn, rn) = genome(sm, i), genome(sn, i)
        (hp, rp), (hq, rq) = genome(sp, i), genome(sq, i)
        assert (hp, hq) == ((hn, hm) if e0[i] == 0 else (hm, hn))
        if e1[i] == lm[i]:  # m's table whole at the start of p
            assert rp[: len(rm)] == rm
        else:  # e1 == 0: m's table whole after n's prefix in q
            assert rq == (rn[: e2[i]] + rm)[: spec.l_max]

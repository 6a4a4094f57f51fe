"""The baseline curricula (PSRO, GC+FSP, SPDL+FSP, MAESTRO) and the GEMS ablations:
every registered method end to end on Pong and the game-touching ones on Volley and
SimpleAdversary (tiny runs), then each method's own rules (meta-solver, payoff
matrix and its chunked evaluation, PLR distribution and replay frequencies, SPDL
trust region and KL penalty, GC parents, the ablation switches; MAESTRO's own rules
are in test_maestro.py)."""

import dataclasses
import hashlib
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization
from helpers import compiled, tiny_config
from scipy import optimize, stats

import envs_jax
from gemsjax import checkpoint, curricula, evaluation, genome, library, trainer
from gemsjax.config import resolve
from gemsjax.curricula import plr
from gemsjax.curricula.base import Context, EpochResults
from gemsjax.curricula.gc import GeneticCurriculum
from gemsjax.curricula.maestro import LevelReplay
from gemsjax.curricula.psro import PSRO, PSROConfig, sample_opponents, solve_nash
from gemsjax.curricula.spdl import SPDL, ContextDist, kl
from gemsjax.networks import Actor
from gemsjax.run import train

GAMES = ("pong", "volley", "simple_adversary")


def _tiny(env="pong", epochs=2, **kw):
    return tiny_config(env, epochs, **kw)


TINY = _tiny()
NO_GENOPT = {"fsp", "selfplay", "psro", "gc_fsp", "spdl_fsp", "maestro", "gems_nogenopt"}
ENV = envs_jax.make("pong")
SPEC = genome.GenomeSpec.from_env_spec(ENV.spec)
ACTOR = Actor(1, (16, 16))


# Every method on Pong; on the other games GEMS (its genome) and each method whose
# rules touch the game once: PSRO's and GC's own matches (SimpleAdversary's three
# players, Volley's), MAESTRO's levels and SPDL's gene distribution (SimpleAdversary's
# many continuous genes, Volley's signed ones). The switch ablations and FSP differ
# from these only in the curriculum.
PER_GAME = {
    "volley": ("gems", "gc_fsp", "spdl_fsp"),
    "simple_adversary": ("gems", "psro", "maestro", "spdl_fsp"),
}
END_TO_END = [("pong", a) for a in curricula.registered()] + [
    (g, a) for g in GAMES[1:] for a in PER_GAME[g]
]


# Pong's runs are generations of a fixed number of steps on a pool of envs
# (--epoch-steps: 100 steps an env, shorter than an episode limit, so episodes run
# on across generations); the other games' are whole-episode epochs.
POOL = dict(rollout_len=50, rollouts_per_epoch=None, epoch_steps=4 * 50 * 2, steps=4 * 50 * 2 * 2)


@pytest.mark.parametrize("env, algo", END_TO_END)
def test_trains_end_to_end(env, algo, tmp_path):
    cfg = _tiny(env, algo=algo, out=str(tmp_path / algo), **(POOL if env == "pong" else {}))
    run_dir = train(cfg)
    rows = [json.loads(line) for line in open(run_dir / checkpoint.METRICS)]
    assert len(rows) == 2
    assert all(np.isfinite(v) for r in rows for v in r.values())
    if env == "pong":
        assert [r["env_steps"] for r in rows] == [400, 800]
        assert rows[0]["carried_episodes"] == 0 <= rows[1]["carried_episodes"]
        assert all(r["carried_episodes"] <= r["episodes"] for r in rows)
    extra = [r["extra_steps"] for r in rows]
    rcfg = resolve(cfg)
    t = envs_jax.make(env).spec.max_steps
    if algo == "psro":  # epoch 1: 1 other slot, epoch 2: 2; match_times games each
        k = rcfg.method_options().match_times
        assert extra == [k * t, k * t * 3]
    elif algo == "gc_fsp":  # the evaluation set is M = 4 games per epoch
        assert extra == [4 * t, 4 * t * 2]
    else:
        assert extra == [0, 0]
    if algo in NO_GENOPT:
        assert all(r["genopt_share"] == 0 for r in rows)
    learner = trainer.make_learner(rcfg)
    template = jax.eval_shape(lambda: trainer.init_states(learner, [0]))
    states = checkpoint.load_checkpoint(run_dir, rcfg, template)
    sc = jax.vmap(learner.curriculum.scenarios)(states.curriculum)
    sc = jax.tree.map(lambda x: x[0], sc)
    ok = genome.is_valid(sc, learner.curriculum.spec, states.library.size[0], algo not in NO_GENOPT)
    assert bool(jnp.all(ok)) and sc.num == 4


# -- PSRO --------------------------------------------------------------------------------


def _antisymmetric(rng, n):
    a = np.triu(rng.uniform(-1, 1, (n, n)), 1)
    return a - a.T


def _lp_nash(a):
    """Row player's maximin mixture of ``a`` by linear programming."""
    n = a.shape[0]
    c = np.r_[np.zeros(n), -1.0]  # maximise v
    a_ub = np.c_[-a.T, np.ones(n)]  # v - sum_i x_i a[i, j] <= 0
    res = optimize.linprog(
        c, a_ub, np.zeros(n), np.r_[np.ones(n), 0.0][None], [1.0], [(0, None)] * n + [(None, None)]
    )
    return res.x[:n], res.x[n]


SOLVE = jax.jit(solve_nash, static_argnums=2)


def test_meta_solver_matches_linprog():
    rng = np.random.default_rng(0)
    solve = SOLVE
    for n, filled in [(3, 3), (5, 5), (8, 8), (8, 5), (16, 11)]:
        a = _antisymmetric(rng, n)
        mask = np.arange(n) < filled
        x = np.asarray(solve(jnp.asarray(a), jnp.asarray(mask), 2000))
        assert np.all(x[~mask] == 0) and abs(x.sum() - 1) < 1e-5 and np.all(x >= 0)
        sub = a[:filled, :filled]
        lp, value = _lp_nash(sub)
        assert abs(value) < 1e-7  # a symmetric zero-sum game has value 0
        assert (sub @ lp).max() < 1e-7
        assert (sub @ x[:filled]).max() < 0.05  # exploitability of the mixture


RPS = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def test_meta_solver_rock_paper_scissors_and_dominated_strategies():
    x = np.asarray(SOLVE(jnp.asarray(RPS), jnp.ones(3, bool), 2000))
    np.testing.assert_allclose(x, 1 / 3, atol=0.02)
    # RPS plus a fourth strategy that loses to all three: it gets no weight.
    a = np.pad(RPS, ((0, 1), (0, 1)))
    a[3, :3], a[:3, 3] = -1.0, 1.0
    x = np.asarray(SOLVE(jnp.asarray(a), jnp.ones(4, bool), 2000))
    assert x[3] < 0.01 and abs(x.sum() - 1) < 1e-5
    np.testing.assert_allclose(x[:3], 1 / 3, atol=0.02)
    # Strategy 1 beats both others (2 beats 0): the mixture concentrates on it.
    a = np.array([[0.0, -1.0, 0.5], [1.0, 0.0, 1.0], [-0.5, -1.0, 0.0]])
    x = np.asarray(SOLVE(jnp.asarray(a), jnp.ones(3, bool), 2000))
    assert x[1] > 0.99, x


def test_sample_opponents_follow_mixture():
    mix = jnp.array([0.5, 0.0, 0.3, 0.15, 0.05, 0.0, 0.0, 0.0])
    opp = np.asarray(sample_opponents(jax.random.PRNGKey(3), mix, 20_000))
    counts = np.bincount(opp - 1, minlength=8)
    assert counts[np.asarray(mix) == 0].sum() == 0
    keep = np.asarray(mix) > 0
    assert stats.chisquare(counts[keep], 20_000 * np.asarray(mix)[keep]).pvalue > 1e-3


def _library(capacity, filled, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), filled)
    params = [ACTOR.init(k, jnp.zeros((1, ENV.spec.obs_dim))) for k in keys]
    lib = library.init_library(params[0], capacity)
    for p in params[1:]:
        lib = library.add(lib, p)
    return lib, params


def _results(lib, m, seed=0, params=None):
    rng = np.random.default_rng(seed)
    return EpochResults(
        outcome=jnp.asarray(rng.choice([-1.0, 0.0, 1.0], m), jnp.float32),
        regret=jnp.asarray(rng.uniform(0, 1, m), jnp.float32),
        init_value=jnp.asarray(rng.normal(size=m), jnp.float32),
        episodes=jnp.ones((m,)),
        library=lib,
        params={"actor": params},
    )


def test_psro_payoff_row_matches_direct_play():
    cap, k = 4, 4
    cur = PSRO(SPEC, ENV, ACTOR, num_scenarios=8, match_times=k, solver_iters=200)
    lib, params = _library(cap, 3)
    state = cur.init(jax.random.PRNGKey(0), lib)
    prior = jnp.zeros((cap, cap)).at[0, 1].set(0.25).at[1, 0].set(-0.25)
    # The generation added the third checkpoint (slot 2).
    state = state.replace(payoff=prior, eval_games=jnp.int32(100), added=jnp.int32(2))
    key = jax.random.PRNGKey(7)
    update = compiled(cur.update, key, state, _results(lib, 8))
    new = update(key, state, _results(lib, 8))
    m = np.asarray(new.payoff)
    np.testing.assert_allclose(m, -m.T)
    assert np.all(np.diag(m) == 0)
    assert m[0, 1] == 0.25 and np.all(m[3] == 0) and np.all(m[:, 3] == 0)
    # The newest checkpoint is slot 2; replay its games with per-game opponents.
    k_eval, _ = jax.random.split(key)
    k_psi, k_play = jax.random.split(k_eval)
    psi = cur.match_psi(k_psi, cap)
    slots = jnp.repeat(jnp.arange(cap), k)
    opp = evaluation.batched_actor_policy(ACTOR, jax.tree.map(lambda b: b[slots], lib.params))
    ego = evaluation.actor_policy(ACTOR, params[2])
    direct = compiled(lambda p, kk: evaluation.play(ENV, ego, opp, p, kk), psi, k_play)(psi, k_play)
    row = np.asarray(direct.outcome).reshape(cap, k).mean(-1)
    np.testing.assert_allclose(m[2, :2], row[:2], atol=1e-6)
    # Seats balanced: the role gene alternates within each slot's games.
    np.testing.assert_array_equal(np.asarray(psi[:, 3]).reshape(cap, k), [[0, 1, 0, 1]] * cap)
    assert int(new.eval_games) == 100 + 2 * k
    mix = np.asarray(new.mixture)
    assert abs(mix.sum() - 1) < 1e-5 and mix[3] == 0
    assert set(np.asarray(new.current.opponent)) <= {i + 1 for i in range(3) if mix[i] > 0}
    # Two checkpoints in one generation, the second wrapping the ring: the fourth
    # fills slot 3, the fifth overwrites slot 0; each gets its row against the
    # three other filled slots; the entries between slots 1 and 2 stay.
    lib2 = library.add(library.add(lib, params[0]), params[1])
    new2 = update(jax.random.PRNGKey(8), new, _results(lib2, 8))
    m2 = np.asarray(new2.payoff)
    np.testing.assert_allclose(m2, -m2.T)
    np.testing.assert_array_equal(m2[1:3, 1:3], m[1:3, 1:3])
    assert np.any(m2[3, :3] != 0) and int(new2.added) == 5
    assert int(new2.eval_games) == int(new.eval_games) + 2 * 3 * k
    assert float(cur.extra_steps(new2)) == (100 + 8 * k) * 300.0


@pytest.mark.parametrize("algo", ["psro", "maestro"])
def test_a_checkpoint_from_before_the_seen_count_resumes_as_it_would_have(algo, tmp_path):
    # Curriculum states saved before they counted the checkpoints they had seen
    # (no ``added``) resume with the library's count: the same run as from the
    # file that has it.
    cfg = _tiny(algo=algo, epochs=2, epochs_per_chunk=1)
    part = train(dataclasses.replace(cfg, out=str(tmp_path / "new"), steps=cfg.steps // 2))
    old = tmp_path / "old"
    shutil.copytree(part, old)
    path = old / checkpoint.CHECKPOINT
    outer = serialization.msgpack_restore(path.read_bytes())
    body = serialization.msgpack_restore(outer["body"])
    assert "added" in body["curriculum"]
    del body["curriculum"]["added"]
    outer["body"] = serialization.msgpack_serialize(body)
    outer["head"]["sha256"] = hashlib.sha256(outer["body"]).hexdigest()
    path.write_bytes(serialization.msgpack_serialize(outer))
    for run_dir in (part, old):
        train(dataclasses.replace(cfg, resume=str(run_dir), steps=cfg.steps))
    rcfg = resolve(dataclasses.replace(cfg, out=str(part)))
    template = trainer.state_shapes(trainer.make_learner(rcfg), [0])
    a, b = (checkpoint.load_checkpoint(d, rcfg, template) for d in (part, old))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_psro_evaluation_stops_after_the_last_filled_chunk():
    """Chunks of 2 slots (capacity 5: the last chunk is shifted back to slots 3-4)
    give the rows of one call over the whole capacity for every filled slot, vmapped
    over seeds of different library sizes (exactly: Pong draws nothing from its
    keys); slots past the last filled chunk are not played (0)."""
    lib3, params = _library(5, 3)
    lib5 = library.add(library.add(lib3, params[0]), params[1])
    lib1 = lib5.replace(size=jnp.int32(1), added=jnp.int32(1))  # others: stale params
    libs = jax.tree.map(lambda *x: jnp.stack(x), lib3, lib5, lib1)
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    slots = jnp.array([2, 4, 0])
    rows = {}
    for chunk in (2, 16):
        cur = PSRO(SPEC, ENV, ACTOR, 8, match_times=2, solver_iters=10, eval_chunk=chunk)
        rows[chunk] = np.asarray(
            compiled(jax.vmap(cur.payoff_row), keys, libs, slots)(keys, libs, slots)
        )
    chunked, whole = rows[2], rows[16]
    np.testing.assert_array_equal(chunked[0, :4], whole[0, :4])  # chunks [0, 1], [2, 3]
    np.testing.assert_array_equal(chunked[1], whole[1])  # [0, 1], [2, 3], [3, 4]
    np.testing.assert_array_equal(chunked[2, :2], whole[2, :2])  # [0, 1] only
    assert np.all(chunked[0, 4:] == 0) and np.all(chunked[2, 2:] == 0)
    assert np.any(whole[2, 2:] != 0)  # the single call did play those slots


def _psro_plan(size, sizes, cap):
    """NumPy reference of the evaluation's calls: (start, slots) of each, the
    widest size first while the slots left fill it, the smallest for the rest."""
    calls, first = [], 0
    for level in range(len(sizes) - 1, -1, -1):
        n = sizes[level]
        while (size - first >= n) if level else (size - first > 0):
            calls.append((min(first, cap - n), n))
            first += n
    return calls


@pytest.mark.parametrize("chunk,widest", [(1, 4), (2, 5), (1, 2)])
def test_psro_calls_of_growing_size_play_the_filled_slots(chunk, widest):
    """Calls of ``chunk * 2**i`` slots up to ``widest`` (capacity 5): every seed's
    row equals one all-slot call's on the slots its calls cover (Pong draws
    nothing from its keys), 0 past them, and the calls cover every filled slot
    (the plan of a NumPy reference), vmapped over seeds of library sizes 1-5."""
    cap = 5
    lib, params = _library(cap, 1)
    libs = [lib]
    for j in range(1, cap):
        new = ACTOR.init(jax.random.PRNGKey(50 + j), jnp.zeros((1, ENV.spec.obs_dim)))
        lib = library.add(lib, new)
        libs.append(lib)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *libs)
    keys = jax.random.split(jax.random.PRNGKey(7), cap)
    slots = jnp.zeros((cap,), jnp.int32)
    grow = PSRO(SPEC, ENV, ACTOR, 8, 2, 10, eval_chunk=chunk, eval_max_chunk=widest)
    sizes = grow.call_sizes(cap)
    assert sizes[0] == chunk and sizes[-1] == min(widest, cap)
    assert all(b <= 2 * a for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    one = PSRO(SPEC, ENV, ACTOR, 8, 2, 10, eval_chunk=cap)
    got, whole = (
        np.asarray(compiled(jax.vmap(c.payoff_row), keys, stacked, slots)(keys, stacked, slots))
        for c in (grow, one)
    )
    for i, size in enumerate(range(1, cap + 1)):
        covered = np.zeros(cap, bool)
        assert grow.calls(size, cap) == _psro_plan(size, sizes, cap)
        for start, n in _psro_plan(size, sizes, cap):
            covered[start : start + n] = True
        assert covered[:size].all()
        np.testing.assert_array_equal(got[i, covered], whole[i, covered])
        assert np.all(got[i, ~covered] == 0)


def test_psro_call_sizes():
    cur = PSRO(SPEC, ENV, ACTOR, 8, 2, 10, eval_chunk=64, eval_max_chunk=1024)
    assert cur.call_sizes(701) == (64, 128, 256, 512, 701)
    assert cur.call_sizes(40) == (40,)
    assert dataclasses.replace(cur, eval_max_chunk=None).call_sizes(701) == (64,)
    assert dataclasses.replace(cur, eval_max_chunk=100).call_sizes(701) == (64, 100)
    # the plan: floor(size / widest) widest calls, at most one of each between
    assert [n for _, n in _psro_plan(700, cur.call_sizes(701), 701)] == [512, 128, 64]
    assert [n for _, n in _psro_plan(701, cur.call_sizes(701), 701)] == [701]
    assert len(_psro_plan(700, (64,), 701)) == 11


def test_psro_eval_chunk_setting():
    assert _built("psro", algo_options=("eval_chunk=3",)).eval_chunk == 3
    with pytest.raises(ValueError, match="eval_chunk must be >= 1"):
        _built("psro", algo_options=("eval_chunk=0",))
    grow = _built("psro", algo_options=("eval_chunk=3", "eval_max_chunk=12"))
    assert grow.call_sizes(100) == (3, 6, 12)
    assert _built("psro", algo_options=("eval_chunk=3", "eval_max_chunk=2")).call_sizes(100) == (3,)
    # the defaults per backend: one call size on a CPU, growing to 1024 elsewhere
    from_cpu, from_gpu = (PSROConfig().resolved(ENV, 8, b) for b in ("cpu", "gpu"))
    assert (from_cpu.eval_chunk, from_cpu.eval_max_chunk) == (16, 16)
    assert (from_gpu.eval_chunk, from_gpu.eval_max_chunk) == (64, 1024)
    assert PSROConfig(eval_max_chunk=8).resolved(ENV, 8, "gpu").eval_max_chunk == 64
    with pytest.raises(ValueError, match="eval_max_chunk must be >= 1"):
        _built("psro", algo_options=("eval_max_chunk=0",))
    with pytest.raises(ValueError, match="expected an integer"):
        _built("psro", algo_options=("eval_chunk=1.5",))
    with pytest.raises(ValueError, match="unknown option 'chunk'"):
        _built("psro", algo_options=("chunk=3",))


# -- PLR ---------------------------------------------------------------------------------


def _plr_reference(score, last, valid, now, beta, rho):
    b = len(score)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return np.full(b, 1 / b)
    order = idx[np.argsort(-score[idx], kind="stable")]  # ties: lower index first
    rank = np.ones(b)  # invalid entries: masked below
    rank[order] = np.arange(1, idx.size + 1)
    ps = np.where(valid, (1 / rank) ** (1 / beta), 0.0)
    age = np.where(valid, now - last, 0.0)
    pc = age / age.sum() if age.sum() > 0 else valid / valid.sum()
    return (1 - rho) * ps / ps.sum() + rho * pc


def test_plr_distribution_matches_numpy():
    fn = jax.jit(plr.replay_distribution)
    # By hand: ranks (1, 3, 2), beta = 1 -> P_S ∝ (1, 1/3, 1/2); staleness (4, 0, 2).
    got = fn(jnp.array([3.0, 1.0, 2.0]), jnp.array([6, 10, 8]), jnp.ones(3, bool), 10, 1.0, 0.5)
    want = 0.5 * np.array([1, 1 / 3, 1 / 2]) / (11 / 6) + 0.5 * np.array([4, 0, 2]) / 6
    np.testing.assert_allclose(got, want, rtol=1e-6)
    rng = np.random.default_rng(1)
    cases = [(0.3, 0.3), (0.1, 0.5), (1.0, 0.0), (0.3, 1.0), (0.5, 0.3), (0.3, 0.3)]
    for trial, (beta, rho) in enumerate(cases):
        b, now = 12, 20
        score = rng.uniform(0, 1, b).astype(np.float32)
        score[:3] = score[3]  # ties
        last = rng.integers(0, 20, b)
        valid = rng.uniform(size=b) < 0.7
        valid[0] = True
        if trial == 1:  # every entry drawn just now: staleness uniform over the valid
            last = np.full(b, now)
        if trial == 2:  # nothing to replay: uniform over all
            valid[:] = False
        got = np.asarray(fn(score, last, valid, now, beta, rho))
        want = _plr_reference(score.astype(np.float64), last, valid, now, beta, rho)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
        assert np.all(got[~valid] == 0) or not valid.any()
        if trial == 1:
            no_stale = _plr_reference(score.astype(np.float64), last, valid, now, beta, 0.0)
            np.testing.assert_allclose(
                got, (1 - rho) * no_stale + rho * valid / valid.sum(), rtol=1e-5
            )


def test_plr_replays_high_scores_more_often():
    """Over many draws (fixed seed) each entry's frequency follows its rank: the
    higher the score, the more often it is replayed; invalid entries never."""
    score = jnp.array([0.2, 0.9, 0.0, 0.5, 0.7, 0.1, 3.0, 0.3])  # not in index order
    valid = jnp.array([True] * 5 + [False] + [True] * 2)
    probs = plr.replay_distribution(score, jnp.zeros(8, jnp.int32), valid, 10, 1.0, 0.3)
    counts = np.bincount(np.asarray(plr.sample(jax.random.PRNGKey(0), probs, 20_000)), minlength=8)
    order = np.argsort(-np.where(np.asarray(valid), np.asarray(score), -np.inf))[:7]
    assert counts[5] == 0 and np.all(np.diff(counts[order]) < 0), counts[order]
    want = np.asarray(probs, np.float64)[order]
    assert stats.chisquare(counts[order], 20_000 * want / want.sum()).pvalue > 1e-3


# -- SPDL --------------------------------------------------------------------------------


def _spdl(**kw):
    args = dict(num_scenarios=64, penalty=1.0, offset=0, max_kl=0.05)
    args.update(kw)
    return SPDL(SPEC, **args)


SPDL_OFFSET = 10


@pytest.fixture(scope="module")
def spdl():
    """One SPDL teacher (offset 10) and its jitted update, compiled once."""
    cur = _spdl(offset=SPDL_OFFSET)
    lib, _ = _library(8, 3)
    return cur, jax.jit(cur.update), lib, cur.init(jax.random.PRNGKey(0), lib)


def test_spdl_trust_region_and_moves_toward_high_values(spdl):
    cur, update, lib, state = spdl  # 6 updates, all before the offset: alpha = 0
    means = [float(state.dist.mean[0])]
    for i in range(6):  # values favour a high ball_vy (continuous gene 0)
        res = _results(lib, 64, seed=i)._replace(init_value=state.z[:, 0] * 3 + 1)
        new = update(jax.random.PRNGKey(i), state, res)
        d = float(kl(state.dist, new.dist))
        assert 0 < d <= cur.max_kl + 1e-6, d
        assert float(new.alpha) == 0.0 and int(new.updates) == i + 1
        assert bool(jnp.all(genome.is_valid(new.current, SPEC, lib.size, False)))
        state = new
        means.append(float(state.dist.mean[0]))
    assert all(b > a for a, b in zip(means, means[1:], strict=False)), means
    wide = ContextDist(jnp.array([1.5]), jnp.array([1.0]), jnp.array([3.0, -3.0, 0.0]))
    sc, _, _ = cur.sample(jax.random.PRNGKey(1), wide, lib)
    assert bool(jnp.all(genome.is_valid(sc, SPEC, lib.size, False)))
    assert float(sc.psi[:, 0].max()) == 1.0 and float(sc.psi[:, 0].min()) < 1.0  # clipped


def _spdl_step(spdl, updates, value):
    """One teacher update from the start distribution after ``updates`` updates,
    every scenario valued ``value``; returns (old state, new state)."""
    _, update, lib, state = spdl
    state = state.replace(updates=jnp.int32(updates))
    values = jnp.broadcast_to(jnp.asarray(value, jnp.float32), (64,))
    return state, update(
        jax.random.PRNGKey(1), state, _results(lib, 64)._replace(init_value=values)
    )


def test_spdl_moves_toward_target_only_past_offset_with_positive_values(spdl):
    cur = spdl[0]
    to_target = lambda st: float(kl(st.dist, cur.target()))  # noqa: E731
    # Before the offset alpha = 0: flat values give the objective no slope at all,
    # so the distribution stays where it is, however good the values.
    for value in (2.0, 0.0, -2.0):
        old, new = _spdl_step(spdl, SPDL_OFFSET - 1, value)
        assert float(new.alpha) == 0.0
        jax.tree.map(np.testing.assert_array_equal, new.dist, old.dist)
    # Past the offset with a positive mean value: alpha = zeta * mean V / KL(p || mu)
    # and the step pulls toward the target (inside the trust region).
    old, new = _spdl_step(spdl, SPDL_OFFSET, 2.0)
    want = cur.penalty * 2.0 / to_target(old)
    np.testing.assert_allclose(float(new.alpha), want, rtol=1e-5)
    assert to_target(new) < to_target(old) - 0.05, (to_target(old), to_target(new))
    assert float(kl(old.dist, new.dist)) <= cur.max_kl + 1e-6
    # Past the offset with mean V <= 0: alpha stays 0, no pull.
    for value in (0.0, -2.0):
        old, new = _spdl_step(spdl, SPDL_OFFSET + 5, value)
        assert float(new.alpha) == 0.0
        jax.tree.map(np.testing.assert_array_equal, new.dist, old.dist)
    _, new = _spdl_step(spdl, SPDL_OFFSET, np.random.default_rng(0).normal(size=64) - 2.0)
    assert float(new.alpha) == 0.0  # noisy values of negative mean


def test_spdl_flat_values_with_rounding_do_not_move(spdl):
    old, new = _spdl_step(spdl, 0, 0.7)
    assert float(kl(old.dist, new.dist)) < 1e-6


def test_spdl_alpha_rule():
    cur = _spdl(offset=2, penalty=0.5)
    dist = cur.start()
    values = jnp.array([1.0, 2.0, 3.0])
    assert float(cur.alpha(dist, values, jnp.int32(1))) == 0.0
    want = 0.5 * 2.0 / float(kl(dist, cur.target()))
    np.testing.assert_allclose(float(cur.alpha(dist, values, jnp.int32(2))), want, rtol=1e-5)
    assert float(cur.alpha(dist, -values, jnp.int32(5))) == 0.0  # max(mean V, 0)


def test_spdl_rejects_non_binary_discrete_genes():
    spec = genome.GenomeSpec((0.0, 0.0), (1.0, 3.0), (False, True))
    with pytest.raises(ValueError, match="binary"):
        SPDL(spec, 8, 1.0, 0, 0.05)


# -- GC ----------------------------------------------------------------------------------


def test_gc_parents_only_from_failures():
    cur = GeneticCurriculum(SPEC, ENV, ACTOR, num_scenarios=64, eval_size=32, mutation_rate=0.1)
    eval_set = genome.random_scenarios(jax.random.PRNGKey(0), SPEC, 32, 5, False)
    outcome = jnp.asarray(np.random.default_rng(0).choice([1.0, 1.0, 0.0, -1.0], 32))
    breed = jax.jit(cur.breed, static_argnums=4)
    children, info = breed(jax.random.PRNGKey(1), eval_set, outcome, 5, True)
    failed = set(np.flatnonzero(np.asarray(outcome) < 1))
    assert failed and set(np.asarray(info["parents"])) <= failed
    assert bool(jnp.all(genome.is_valid(children, SPEC, 5, False))) and children.num == 64
    _, info = breed(jax.random.PRNGKey(1), eval_set, jnp.ones(32), 5, True)
    assert len(set(np.asarray(info["parents"]))) > 16  # all won: uniform over all


# -- ablations ---------------------------------------------------------------------------


def _built(algo, **kw):
    cfg = resolve(dataclasses.replace(TINY, algo=algo, **kw))
    spec = genome.GenomeSpec.from_env_spec(ENV.spec, l_max=cfg.genopt_rows)
    ctx = Context(ENV, ACTOR, spec, cfg.scenarios, cfg.mutation_rate)
    return curricula.build(algo, cfg.method_options(), ctx)


def test_ablation_switches():
    gems = _built("gems")
    assert gems.config.use_regret and gems.config.use_outcome and gems.config.use_crossover
    assert not _built("gems_noregret").config.use_regret
    assert not _built("gems_novic").config.use_outcome
    assert not _built("gems_nocrossover").config.use_crossover
    assert not gems.genopt_zero_action and _built("gems_noop").genopt_zero_action
    nogenopt = _built("gems_nogenopt", scenarios=64)
    lib, _ = _library(8, 3)
    state = nogenopt.init(jax.random.PRNGKey(0), lib)
    update = jax.jit(nogenopt.update)
    for i in range(3):
        assert np.all(np.asarray(state.opponent) >= 1)
        state = update(jax.random.PRNGKey(i), state, _results(lib, 64, seed=i))
    assert np.all(np.asarray(state.opponent) >= 1)
    nogen = _built("gems_nogenetic", scenarios=64)
    assert isinstance(nogen, LevelReplay) and not nogen.coplayer
    sc = nogen.scenarios(nogen.init(jax.random.PRNGKey(0), lib))
    assert np.any(np.asarray(sc.opponent) == 0)  # random search over the full genome


@pytest.mark.parametrize("off", ["evolve_psi", "evolve_opponent"])
def test_gems_switch_draws_that_gene_afresh(off):
    """A population of one genome bred without mutation copies its head genes
    (opponent, psi) into every child; with a switch off, that gene alone is drawn
    afresh each generation (uniform, as a random scenario's: a KS test for psi, a
    chi-square one for the opponent) and the GenOpt genes are bred as GEMS breeds
    them."""
    m, filled = 512, 9
    lib, _ = _library(16, filled)
    cur = {
        "on": _built("gems", scenarios=m, mutation_rate=0.0),
        "off": _built("gems", scenarios=m, mutation_rate=0.0, algo_options=(f"{off}=False",)),
    }
    assert getattr(cur["on"], off) and not getattr(cur["off"], off)
    one = cur["on"].init(jax.random.PRNGKey(0), lib)
    one = jax.tree.map(lambda x: jnp.broadcast_to(x[3:4], x.shape), one)
    one = one.replace(opponent=jnp.full_like(one.opponent, 4))
    child = {
        k: jax.jit(c.update)(jax.random.PRNGKey(1), one, _results(lib, m)) for k, c in cur.items()
    }
    fresh = "psi" if off == "evolve_psi" else "opponent"
    for gene in ("opponent", "psi"):  # the head genes: a copy in every child
        np.testing.assert_array_equal(getattr(child["on"], gene), getattr(one, gene))
        if gene != fresh:
            np.testing.assert_array_equal(getattr(child["off"], gene), getattr(one, gene))
    for gene in ("genopt_action", "genopt_hold", "genopt_length"):  # bred as GEMS breeds them
        np.testing.assert_array_equal(getattr(child["off"], gene), getattr(child["on"], gene))
    assert np.mean(getattr(child["off"], fresh) != getattr(one, fresh)) > 0.5
    assert bool(jnp.all(genome.is_valid(child["off"], cur["off"].spec, filled)))
    if off == "evolve_psi":
        psi, spec = np.asarray(child["off"].psi), cur["off"].spec
        for d in range(spec.psi_dim):
            lo, hi = spec.psi_low[d], spec.psi_high[d]
            if spec.psi_discrete[d]:
                counts = np.bincount((psi[:, d] - lo).astype(int), minlength=int(hi - lo) + 1)
                assert stats.chisquare(counts).pvalue > 1e-3
            else:
                assert stats.kstest(psi[:, d], stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3
    else:  # GenOpt and the 9 checkpoints, uniform (this spec has no GenOpt prior)
        counts = np.bincount(np.asarray(child["off"].opponent), minlength=filled + 1)
        assert counts.size == filled + 1 and stats.chisquare(counts).pvalue > 1e-3


class _OpponentActionReward:
    """Pong wrapper whose reward is the opponent's |action| (the ego plays left)."""

    def __init__(self, env):
        self.env, self.spec = env, env.spec

    def reset(self, key, psi):
        return self.env.reset(key, psi)

    def ego_mask(self, psi):
        return self.env.ego_mask(psi)

    def step(self, key, state, action):
        state, obs, reward, done, info = self.env.step(key, state, action)
        return state, obs, jnp.broadcast_to(jnp.abs(action[1, 0]), reward.shape), done, info


@pytest.mark.parametrize("algo", ["gems_noop", "gems"])
def test_noop_opponent_plays_zero_action(algo):
    """The epoch's GenOpt opponent acts through the trainer: zero under No-OP, its
    table (every action +-1) under GEMS (the control)."""
    cfg = resolve(dataclasses.replace(TINY, algo=algo, steps=8 * 300))
    learner = trainer.make_learner(cfg)
    learner = learner._replace(env=_OpponentActionReward(learner.env))
    ts = trainer.init_state(learner, jax.random.PRNGKey(0))
    sc = ts.curriculum
    sc = sc.replace(  # GenOpt everywhere, ego on the left, tables playing +-1
        opponent=jnp.zeros_like(sc.opponent),
        psi=sc.psi.at[:, 3].set(0.0),
        genopt_action=jnp.sign(sc.genopt_action) + (sc.genopt_action == 0),
    )
    ts = ts.replace(curriculum=sc)
    _, metrics = compiled(lambda s: trainer._epoch(learner, s), ts)(ts)
    assert float(metrics.genopt_share) == 1.0
    if algo == "gems_noop":
        assert float(metrics.mean_return) == 0.0
    else:  # |a| = 1 every step of every episode
        assert float(metrics.mean_return) >= 1.0

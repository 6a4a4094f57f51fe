"""Generations of a fixed number of env steps (``--epoch-steps``): the sizes
``resolve`` derives, the pool's queue and credit against a Python simulation on a
game whose episode lengths and outcomes the scenario fixes, the pool against the
whole-episode layout where the two must agree, and exact resume. Every method
trains in pool mode in tests/test_curricula.py (its Pong runs)."""

import dataclasses
import importlib.util
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from helpers import tiny_config

import envs_jax
from envs_jax.base import Env, EnvSpec, Gene, TrainDefaults
from gemsjax import checkpoint, genome, library, trainer
from gemsjax.config import PPOConfig, TrainConfig, epoch_layout, resolve
from gemsjax.curricula import Curriculum
from gemsjax.run import train

# -- a game whose scenario fixes its episode's length and outcome ---------------------------


@struct.dataclass
class ClockState:
    t: jax.Array
    psi: jax.Array


@dataclasses.dataclass(frozen=True)
class Clock(Env):
    """An episode lasts ``length`` steps (gene 1) whatever is played, and ends in
    ``result`` (gene 0: -1, 0, +1) for the ego, whose side is gene 2."""

    max_steps: int = 12
    name = "clock_test"
    defaults = TrainDefaults(scenarios=3, hidden=(8, 8), rollout_len=4, epoch_steps=0)

    @property
    def spec(self):
        genes = (
            Gene("result", -1.0, 1.0, True),
            Gene("length", 1.0, float(self.max_steps), True),
            Gene("ego_side", 0.0, 1.0, True),
        )
        return EnvSpec("clock_test", 2, 2, 1, self.max_steps, genes, role_gene=2)

    def _obs(self, s):
        row = jnp.stack([s.t / self.max_steps, s.psi[0]]).astype(jnp.float32)
        return jnp.broadcast_to(row, (2, 2))

    def reset(self, key, psi):
        s = ClockState(jnp.int32(0), self.spec.clip_psi(psi))
        return s, self._obs(s)

    def step(self, key, state, action):
        s = ClockState(state.t + 1, state.psi)
        done = s.t >= s.psi[1].astype(jnp.int32)
        ego = self.ego_mask(s.psi)
        outcome = jnp.where(done, s.psi[0], 0.0)
        info = {
            "outcome": outcome,
            "ego": ego,
            "terminated": done,
            "truncated": jnp.zeros((), bool),
        }
        return s, self._obs(s), jnp.where(ego, outcome, -outcome), done, info


def population(g, m_count, max_steps, fixed_length=None):
    """Generation ``g``'s lengths and results (a known function, so Python can
    follow the queue)."""
    m = np.arange(m_count)
    length = (
        1 + (5 * g + 3 * m) % max_steps if fixed_length is None else np.full(m_count, fixed_length)
    )
    result = (g + m) % 3 - 1
    return length.astype(np.int64), result.astype(np.int64)


class Scripted(Curriculum):
    """Generation g plays :func:`population` (GenOpt opponents, the ego on either
    side); the state keeps every generation's results."""

    def __init__(self, spec, m, generations, max_steps, fixed_length=None):
        self.spec, self.m, self.gens = spec, m, generations
        self.max_steps, self.fixed = max_steps, fixed_length
        self.table = [population(g, m, max_steps, fixed_length) for g in range(generations + 1)]

    def init(self, key, library):
        sc = genome.random_scenarios(key, self.spec, self.m, library.size, True)
        sc = dataclasses.replace(sc, opponent=jnp.zeros(self.m, jnp.int32))
        z = jnp.zeros((self.gens, self.m))
        return {"sc": sc, "g": jnp.int32(0), "episodes": z, "outcome": z, "regret": z, "played": z}

    def scenarios(self, state):
        length = jnp.asarray(np.stack([t[0] for t in self.table]), jnp.float32)[state["g"]]
        result = jnp.asarray(np.stack([t[1] for t in self.table]), jnp.float32)[state["g"]]
        side = (jnp.arange(self.m) % 2).astype(jnp.float32)
        psi = jnp.stack([result, length, side], -1)
        return dataclasses.replace(state["sc"], psi=psi)

    def update(self, key, state, results):
        g = state["g"]
        return dict(
            state,
            g=g + 1,
            episodes=state["episodes"].at[g].set(results.episodes),
            outcome=state["outcome"].at[g].set(results.outcome),
            regret=state["regret"].at[g].set(results.regret),
            played=state["played"]
            .at[g]
            .set(1.0 if results.steps is None else (results.steps > 0).astype(jnp.float32)),
        )


@pytest.fixture(scope="module")
def clock():
    envs_jax.register("clock_test", Clock, replace=True)
    yield
    envs_jax._REGISTRY.pop("clock_test", None)  # other modules list the registered games


def simulate(m, e, steps_per_gen, generations, max_steps, fixed_length=None, b=None, orders=None):
    """The pool of ``trainer._pool_epoch`` in Python, one env at a time: per
    generation the episodes credited to each scenario, their summed outcome, the
    carried episodes, whether each scenario was played a step; and the final pool.
    ``b`` envs (default ``m x e``) take generation ``g``'s scenarios in the order
    ``orders[g]`` (default: index order)."""
    b = m * e if b is None else b
    t = np.zeros(b, int)
    length = np.zeros(b, int)
    result = np.zeros(b, int)
    index = np.zeros(b, int)
    issued = np.zeros(b, int)
    out = []
    for g in range(generations):
        order = np.arange(m) if orders is None else orders[g]
        queue = lambda p, order=order: order[(p // e) % m]  # noqa: E731
        lengths, results = population(g, m, max_steps, fixed_length)
        episodes, total, played, carried = np.zeros(m), np.zeros(m), np.zeros(m, bool), 0
        reserved = [queue(i) for i in range(b)]
        pointer = b
        for i in range(b):  # an env that has taken no step starts the new population now
            if t[i] == 0:
                index[i], issued[i] = reserved[i], g
                length[i], result[i] = lengths[reserved[i]], results[reserved[i]]
                reserved[i] = queue(pointer)
                pointer += 1
        for _ in range(steps_per_gen):
            for i in range(b):
                if issued[i] == g:
                    played[index[i]] = True
                t[i] += 1
            for i in range(b):  # env order: the queue's ranks
                if t[i] < length[i]:
                    continue
                if issued[i] == g:
                    episodes[index[i]] += 1
                    total[index[i]] += result[i]
                else:
                    carried += 1
                t[i] = 0
                index[i], issued[i] = reserved[i], g
                length[i], result[i] = lengths[reserved[i]], results[reserved[i]]
                reserved[i] = queue(pointer)
                pointer += 1
        out.append((episodes, total, carried, played))
    return out, (t, index, issued)


def _clock_run(generations, epoch_steps, max_steps=12, fixed_length=None, keys=None, **kw):
    cfg = resolve(
        TrainConfig(
            env="clock_test",
            env_options=(f"max_steps={max_steps}",),
            scenarios=3,
            envs_per_scenario=2,
            epoch_steps=epoch_steps,
            steps=max(epoch_steps, 48) * generations,
            quiet=True,
            final_games=0,
            ppo=PPOConfig(num_minibatches=1, update_epochs=1),
            **kw,
        )
    )
    spec = genome.GenomeSpec.from_env_spec(envs_jax.make("clock_test").spec)
    cur = Scripted(spec, 3, generations, max_steps, fixed_length)
    learner = trainer.make_learner(cfg, curriculum=cur)
    states = trainer.init_states(learner, [0])
    if keys is None:
        states, metrics = trainer.make_chunk(learner, generations)(states)
    else:  # one generation a call, keeping each generation's key
        chunk, rows = trainer.make_chunk(learner, 1), []
        for _ in range(generations):
            keys.append(np.asarray(states.key)[0])
            states, m = chunk(states)
            rows.append(m)
        metrics = jax.tree.map(lambda *x: np.concatenate(x, axis=1), *rows)
    return cfg, jax.tree.map(lambda x: np.asarray(x)[0], states), metrics


def test_the_pool_credits_whole_episodes_through_the_queue(clock):
    # 6 envs (3 scenarios x 2), 8 steps each a generation, episodes of 1 to 12
    # steps: some end within a generation, some are carried into the next ones.
    gens = 5
    cfg, states, metrics = _clock_run(gens, epoch_steps=48)
    assert (cfg.rollout_len, cfg.rollouts_per_epoch, cfg.steps_per_epoch) == (4, 2, 48)
    want, (t, index, issued) = simulate(3, 2, 8, gens, 12)
    cur = states.curriculum
    carried = np.asarray(metrics.carried_episodes)[0]
    episodes = np.asarray(metrics.episodes)[0]
    for g, (eps, total, n_carried, played) in enumerate(want):
        np.testing.assert_array_equal(cur["episodes"][g], eps)
        np.testing.assert_allclose(cur["outcome"][g], total / np.maximum(eps, 1), atol=1e-6)
        assert carried[g] == n_carried and episodes[g] == eps.sum() + n_carried
        assert np.asarray(metrics.scored_share)[0, g] == pytest.approx((eps > 0).mean())
        # the scenarios played a step of: what the curriculum is told, 0 regret elsewhere
        np.testing.assert_array_equal(cur["played"][g], played)
        assert np.all(cur["regret"][g][~played] == 0)
    # each case met: carried episodes, unfinished and unplayed scenarios
    assert sum(w[2] for w in want) > 0 and any((w[0] == 0).any() for w in want)
    assert any((~w[3]).any() for w in want)
    np.testing.assert_array_equal(states.pool.t, t)
    np.testing.assert_array_equal(states.pool.index, index)
    np.testing.assert_array_equal(states.pool.issued, issued)
    assert int(states.epoch) == gens and int(states.env_steps) == gens * 48


def test_a_pool_smaller_than_the_population_takes_it_in_a_random_order(clock):
    # 2 envs for 3 scenarios x 2: 24 steps an env a generation, so most episodes
    # begin and end in one; the queue follows each generation's drawn order.
    gens, keys = 4, []
    cfg, states, metrics = _clock_run(gens, epoch_steps=48, pool_envs=2, keys=keys)
    assert (cfg.batch_envs, cfg.rollout_len, cfg.rollouts_per_epoch) == (2, 4, 6)
    assert cfg.steps_per_epoch == 48 and "a pool of 2 envs" in epoch_layout(cfg)
    orders = [np.asarray(trainer.queue_order(jnp.asarray(k), 3, 2, 2)) for k in keys]
    assert all(sorted(o) == [0, 1, 2] for o in orders)
    assert any(list(o) != [0, 1, 2] for o in orders)  # not the index order every time
    want, (t, index, issued) = simulate(3, 2, 24, gens, 12, b=2, orders=orders)
    cur = states.curriculum
    for g, (eps, total, n_carried, played) in enumerate(want):
        np.testing.assert_array_equal(cur["episodes"][g], eps)
        np.testing.assert_allclose(cur["outcome"][g], total / np.maximum(eps, 1), atol=1e-6)
        assert np.asarray(metrics.carried_episodes)[0, g] == n_carried
        np.testing.assert_array_equal(cur["played"][g], played)
    np.testing.assert_array_equal(states.pool.t, t)
    np.testing.assert_array_equal(states.pool.index, index)
    np.testing.assert_array_equal(states.pool.issued, issued)
    # the full pool keeps the index order
    np.testing.assert_array_equal(trainer.queue_order(jnp.asarray(keys[0]), 3, 6, 2), [0, 1, 2])


def test_the_pool_agrees_with_whole_episode_epochs(clock):
    # Every episode lasts the 8 steps of a generation, so each env ends its episode
    # on the generation's last step and starts the next population at once: the
    # pool plays what a whole-episode epoch plays, scenario b // E in env b.
    gens = 3
    _, pool, m_pool = _clock_run(gens, epoch_steps=48, max_steps=8, fixed_length=8)
    _, whole, m_whole = _clock_run(
        gens, epoch_steps=0, max_steps=8, fixed_length=8, rollout_len=4, rollouts_per_epoch=2
    )
    for name in ("episodes", "outcome"):
        np.testing.assert_array_equal(pool.curriculum[name], whole.curriculum[name])
    np.testing.assert_array_equal(pool.curriculum["episodes"], np.full((gens, 3), 2.0))
    for name in ("episodes", "win_rate", "tie_rate", "loss_rate", "carried_episodes"):
        np.testing.assert_array_equal(getattr(m_pool, name), getattr(m_whole, name))
    assert not hasattr(whole, "pool")  # a whole-episode run keeps the state it had


def test_epoch_sizes_follow_the_interval():
    pong = resolve(TrainConfig(steps=7_000_000))
    assert pong.epoch_steps == 10_000 and (pong.rollout_len, pong.rollouts_per_epoch) == (50, 1)
    assert pong.steps_per_epoch == 10_000 and pong.num_epochs == 700
    assert "a pool of 200 envs" in epoch_layout(pong) and "nearest" not in epoch_layout(pong)
    assert pong.pool_envs == 200 and resolve(TrainConfig(epoch_steps=0)).pool_envs is None
    small = resolve(TrainConfig(steps=7_000_000, pool_envs=20))
    assert (small.batch_envs, small.rollout_len, small.rollouts_per_epoch) == (20, 50, 10)
    assert small.steps_per_epoch == 10_000 and small.scenarios == 200
    volley = resolve(TrainConfig(env="volley"))
    assert volley.steps_per_epoch == 10_000
    adversary = resolve(TrainConfig(env="simple_adversary", steps=3_500_000))
    assert adversary.steps_per_epoch == 5_000 and adversary.num_epochs == 700
    ant = resolve(TrainConfig(env="ant_sumo"))  # Table 8's rollout kept: one of 36,900
    assert ant.epoch_steps == 50_000 and ant.steps_per_epoch == 300 * 123
    assert "nearest --epoch-steps 50,000" in epoch_layout(ant)
    assert resolve(TrainConfig(env="acm")).epoch_steps == 0  # host simulators: whole episodes
    # Independent of the curriculum size; rounded to whole rollouts.
    wide = resolve(TrainConfig(scenarios=400))
    assert (wide.rollout_len, wide.rollouts_per_epoch, wide.steps_per_epoch) == (25, 1, 10_000)
    odd = resolve(TrainConfig(scenarios=16, epoch_steps=1_000))
    assert (odd.rollout_len, odd.rollouts_per_epoch, odd.steps_per_epoch) == (50, 1, 800)
    assert resolve(TrainConfig(scenarios=16, rollout_len=20)).rollouts_per_epoch == 31
    # A rollout shorter than the episode limit is fine: episodes run on.
    assert (
        resolve(TrainConfig(scenarios=16, rollout_len=10, epoch_steps=320)).steps_per_epoch == 320
    )
    assert resolve(pong) == pong  # resolving again changes nothing
    whole = resolve(TrainConfig(epoch_steps=0))
    assert (whole.rollouts_per_epoch, whole.steps_per_epoch) == (6, 60_000)
    assert epoch_layout(whole) == "200 scenarios x 1 envs x 300 steps"


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(epoch_steps=-1), "--epoch-steps must be an integer >= 0"),
        (dict(rollouts_per_epoch=3), "--rollouts-per-epoch 3: with --epoch-steps 10000"),
        (dict(env="acm", epoch_steps=10_000), "acm's env states live outside JAX"),
        (dict(epoch_steps=0, rollout_len=10, rollouts_per_epoch=2), "shorter than"),
        (dict(pool_envs=0), "--pool-envs must be an integer >= 1"),
        (dict(epoch_steps=0, pool_envs=10), "only a pool"),
        (dict(checkpoint_steps=10_000), "--checkpoint-steps 10,000 needs --epoch-steps 0"),
        (dict(epoch_steps=0, checkpoint_steps=0), "--checkpoint-steps must be an integer >= 1"),
        (dict(epoch_steps=0, checkpoint_steps=9_999), "shorter than a rollout"),
    ],
)
def test_bad_epoch_settings(change, message):
    if change.get("env") == "acm":
        pytest.importorskip("jsbsim")
    with pytest.raises(ValueError, match=message):
        resolve(TrainConfig(**change))


def test_a_run_made_before_epoch_steps_keeps_whole_episode_epochs():
    saved = json.loads(resolve(tiny_config()).to_json())
    del saved["epoch_steps"]
    cfg = resolve(TrainConfig.from_dict(saved))
    assert cfg.epoch_steps == 0 and cfg == resolve(tiny_config())


POOL = tiny_config(
    scenarios=8,
    rollout_len=50,
    rollouts_per_epoch=None,
    epoch_steps=8 * 50 * 2,  # 100 steps an env: Pong's episodes run on across generations
    steps=8 * 50 * 2 * 4,
    # One compiled size: XLA without its optimisations (the tests' default) may round a
    # scan of 2 epochs and one of 1 differently.
    epochs_per_chunk=1,
    ppo=PPOConfig(hidden=(16, 16), num_minibatches=2, update_epochs=1),
)


def _rows(run_dir):
    rows = [json.loads(s) for s in open(run_dir / "metrics.jsonl")]
    for r in rows:
        r.pop("steps_per_s")
    return rows


def test_pool_resume_matches_uninterrupted_run(tmp_path):
    full = train(dataclasses.replace(POOL, out=str(tmp_path / "full")))
    part = train(dataclasses.replace(POOL, out=str(tmp_path / "part"), steps=POOL.steps // 4))
    train(dataclasses.replace(POOL, resume=str(part), steps=POOL.steps))
    cfg = resolve(dataclasses.replace(POOL, out=str(full)))
    learner = trainer.make_learner(cfg)
    template = trainer.state_shapes(learner, [0])
    a = checkpoint.load_checkpoint(full, cfg, template)
    b = checkpoint.load_checkpoint(part, cfg, template)
    assert isinstance(a, trainer.PoolTrainState)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    rows = _rows(full)
    assert rows == _rows(part) and len(rows) == 4
    assert [r["env_steps"] for r in rows] == [800, 1600, 2400, 3200]
    assert rows[0]["carried_episodes"] == 0 and sum(r["carried_episodes"] for r in rows) > 0


def test_the_pool_step_scatters_nothing():
    # The pool credits its episode ends to scenarios once a rollout: no scatter
    # runs at every env step (benchmarks/step_ops.py counts the step's primitives).
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "step_ops.py"
    spec = importlib.util.spec_from_file_location("step_ops", path)
    step_ops = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(step_ops)
    pool = resolve(tiny_config(rollout_len=50, rollouts_per_epoch=None, epoch_steps=4 * 50 * 2))
    whole = resolve(tiny_config())
    assert pool.epoch_steps and not whole.epoch_steps
    (c_pool, c_loops), (c_whole, _) = (
        step_ops.step_primitives(pool),
        step_ops.step_primitives(whole),
    )
    assert c_pool["scatter-add"] == c_pool["scatter"] == 0, c_pool
    # no env step gathers every env's opponent from the library: only the rows
    # of the envs that took a new scenario, in the refresh loop
    shapes = trainer.state_shapes(trainer.make_learner(pool), range(1))
    leaves = len(jax.tree.leaves(shapes.library.params))
    assert c_pool["library gather"] == c_whole["library gather"] == 0, c_pool
    assert c_loops["library gather"] == leaves, c_loops


@pytest.mark.parametrize("seed", range(4))
def test_refresh_rows_is_the_gather_of_the_changed_rows(seed):
    """trainer.refresh_rows against NumPy, alone and vmapped over seeds (the
    named axis of make_chunk) whose counts of changed rows differ: none, a few,
    more than a loop trip's, all."""
    rng = np.random.default_rng(seed)
    S, B, C = 4, 21, 6
    lib = library.Library(
        {
            "w": jnp.asarray(rng.normal(size=(S, C, 3, 2)), jnp.float32),
            "b": jnp.asarray(rng.normal(size=(S, C)), jnp.float32),
        },
        jnp.full((S,), C, jnp.int32),
        jnp.full((S,), C, jnp.int32),
    )
    params = {
        "w": jnp.asarray(rng.normal(size=(S, B, 3, 2)), jnp.float32),
        "b": jnp.asarray(rng.normal(size=(S, B)), jnp.float32),
    }
    genes = jnp.asarray(rng.integers(0, C + 1, size=(S, B)), jnp.int32)
    share = np.array([0.0, 0.2, 0.7, 1.0])[rng.permutation(4)]
    changed = jnp.asarray(rng.random((S, B)) < share[:, None])
    assert int(changed.sum(1).max()) > trainer.REFRESH_ROWS
    slot = np.clip(np.asarray(genes) - 1, 0, C - 1)
    want = {
        k: np.where(
            np.asarray(changed).reshape(S, B, *([1] * (v.ndim - 2))),
            np.take_along_axis(
                np.asarray(lib.params[k]), slot.reshape(S, B, *([1] * (v.ndim - 2))), 1
            ),
            np.asarray(v),
        )
        for k, v in params.items()
    }
    named = jax.jit(
        jax.vmap(lambda l, p, c, g: trainer.refresh_rows(l, p, c, g, "s"), axis_name="s")
    )(lib, params, changed, genes)
    alone = [
        trainer.refresh_rows(
            jax.tree.map(lambda x: x[i], lib),
            jax.tree.map(lambda x: x[i], params),
            changed[i],
            genes[i],
        )
        for i in range(S)
    ]
    for k in params:
        np.testing.assert_array_equal(np.asarray(named[k]), want[k])
        np.testing.assert_array_equal(np.stack([np.asarray(a[k]) for a in alone]), want[k])


@pytest.mark.optimized
def test_the_pool_trains_the_same_with_carried_or_gathered_opponent_rows():
    # Pong on a pool of 12 envs (library of 4, full after 4 generations), two
    # seeds vmapped (their episodes end at different steps): the carried rows
    # and their refresh give the state and metrics of the per-step gather, bit
    # for bit, compiled as a run compiles them (with XLA's optimisations off the
    # two programs round a few parameters differently in the last bit).
    def run(rows):
        cfg = resolve(
            tiny_config(
                scenarios=6,
                envs_per_scenario=2,
                rollout_len=20,  # Pong's episodes last 25 steps or more: they end mid-rollout
                rollouts_per_epoch=None,
                epoch_steps=12 * 20 * 2,
                steps=12 * 20 * 2 * 8,
                num_seeds=2,
                genopt_prob=0.0,  # every opponent a checkpoint: every row counts
                opponent_rows=rows,
            )
        )
        assert cfg.opponent_rows == rows and cfg.epoch_steps
        learner = trainer.make_learner(cfg)
        states = trainer.init_states(learner, range(2))
        states, metrics = trainer.make_chunk(learner, 8).lower(states).compile()(states)
        return jax.device_get((states, metrics))

    gathered, carried = run("gather"), run("carry")
    leaves_g, leaves_c = jax.tree.leaves(gathered), jax.tree.leaves(carried)
    assert len(leaves_g) == len(leaves_c)
    for a, b in zip(leaves_g, leaves_c, strict=True):
        np.testing.assert_array_equal(a, b)
    metrics = gathered[1]
    assert np.asarray(metrics.episodes).sum() > 12  # episodes ended, envs took new scenarios


def test_checkpoint_steps_count_the_library_slots():
    volley = resolve(TrainConfig(env="volley", steps=2_000_000, epoch_steps=0))
    assert volley.steps_per_epoch == 60_000 and volley.num_epochs == 34
    assert volley.library_capacity == 35  # the initial policy and one a generation
    paper = resolve(dataclasses.replace(volley, checkpoint_steps=10_000, library_capacity=None))
    assert paper.library_capacity == 34 * 60_000 // 10_000 + 1 == 205
    # Not a multiple of the rollouts (1e4 steps each): one at each rollout that reaches one.
    odd = resolve(dataclasses.replace(volley, checkpoint_steps=25_000, library_capacity=None))
    assert odd.library_capacity == 34 * 60_000 // 25_000 + 1


def _checkpointed_run(checkpoint_steps, epochs):
    # Pong, 4 scenarios x 1 env, 6 rollouts of 50 steps a generation (200 env steps
    # a rollout), two seeds vmapped; GenOpt never drawn, so every population's
    # opponents are checkpoints and a written one changes the next generation.
    cfg = resolve(
        tiny_config(
            rollout_len=50,
            rollouts_per_epoch=None,
            steps=4 * 300 * epochs,
            num_seeds=2,
            library_capacity=None,
            checkpoint_steps=checkpoint_steps,
            genopt_prob=0.0,
            algo="fsp",
        )
    )
    learner = trainer.make_learner(cfg)
    states = trainer.init_states(learner, range(2))
    states, metrics = trainer.make_chunk(learner, epochs).lower(states).compile()(states)
    return cfg, jax.device_get((states, metrics))


def _entry(tree, slot):
    """Library entry ``slot`` of every seed, flat: ``[seeds, parameters]``."""
    return np.concatenate(
        [np.asarray(x)[:, slot].reshape(len(x), -1) for x in jax.tree.leaves(tree)], 1
    )


def _distance(a, b):
    # Relative, per seed. Programs that differ in what they write round a few
    # parameters differently in the last bits (about 1e-7); a rollout apart, the
    # tiny network's entries differ by one PPO update (about 3e-4).
    return (np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)).max()


def test_checkpoint_steps_write_the_actor_at_the_rollouts_that_reach_them():
    # Within the first generation the opponents are the ones drawn at its start,
    # whatever is written: a checkpoint every rollout (200 steps) is the reference,
    # and a run checkpointing every 400 or 500 steps holds the reference's entries
    # of the rollouts that reach a multiple (ends at 400, 800, 1200; at 600, 1000).
    ref_cfg, (ref, _) = _checkpointed_run(200, 1)
    assert ref_cfg.library_capacity == 7
    np.testing.assert_array_equal(ref.library.added, [7, 7])
    np.testing.assert_array_equal(ref.library.size, [7, 7])
    for every, rollouts in ((400, [2, 4, 6]), (500, [3, 5])):
        cfg, (st, metrics) = _checkpointed_run(every, 1)
        assert cfg.library_capacity == 1200 // every + 1
        np.testing.assert_array_equal(st.library.added, [1 + len(rollouts)] * 2)
        np.testing.assert_array_equal(metrics.library_size[:, -1], [1 + len(rollouts)] * 2)
        np.testing.assert_array_equal(_entry(st.library.params, 0), _entry(ref.library.params, 0))
        for slot, r in enumerate(rollouts, start=1):
            entry = _entry(st.library.params, slot)
            assert _distance(entry, _entry(ref.library.params, r)) < 1e-5, (every, slot, r)
            assert _distance(entry, _entry(ref.library.params, r - 1)) > 1e-4, (every, slot, r)
    # The last rollout reached a multiple of 400: that entry is the actor the
    # generation ends with. Unset: one checkpoint a generation, the same actor.
    actor = np.concatenate(
        [np.asarray(x).reshape(2, -1) for x in jax.tree.leaves(st.learner.params["actor"])], 1
    )
    assert _distance(_entry(ref.library.params, 6), actor) < 1e-5
    cfg, (st, _) = _checkpointed_run(None, 1)
    np.testing.assert_array_equal(st.library.added, [2, 2])
    assert _distance(_entry(st.library.params, 1), _entry(ref.library.params, 6)) < 1e-5


def test_checkpoint_steps_over_generations_fill_the_library_once_each():
    # Two generations at a checkpoint every 400 steps: 7 entries, each written
    # once (none twice, none skipped at the generation's end), every one distinct.
    cfg, (st, metrics) = _checkpointed_run(400, 2)
    assert cfg.library_capacity == 7
    np.testing.assert_array_equal(st.library.added, [7, 7])
    np.testing.assert_array_equal(metrics.library_size, [[4, 7], [4, 7]])  # [seed, epoch]
    entries = [_entry(st.library.params, i) for i in range(7)]
    assert min(_distance(entries[i], entries[j]) for i in range(7) for j in range(i)) > 1e-4


def test_checkpoint_steps_resume_matches_uninterrupted_run(tmp_path):
    # Three checkpoints a generation (4 scenarios, 6 rollouts of 200 env steps),
    # four generations, stopped after one and resumed: the same state, library
    # files included, and metrics. The capacity is given (the 13 checkpoints of
    # the whole run), so both runs compile the same shapes; a library that grows
    # on resume is test_library's.
    base = tiny_config(
        rollout_len=50,
        rollouts_per_epoch=None,
        steps=4 * 300 * 4,
        library_capacity=13,
        checkpoint_steps=400,
        epochs_per_chunk=1,
    )
    full = train(dataclasses.replace(base, out=str(tmp_path / "full")))
    part = train(dataclasses.replace(base, out=str(tmp_path / "part"), steps=base.steps // 4))
    train(dataclasses.replace(base, resume=str(part), steps=base.steps))
    cfg = resolve(dataclasses.replace(base, out=str(full)))
    assert cfg.library_capacity == 13
    template = trainer.state_shapes(trainer.make_learner(cfg), [0])
    a = checkpoint.load_checkpoint(full, cfg, template)
    b = checkpoint.load_checkpoint(part, cfg, template)
    assert int(a.library.added[0]) == 13
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    rows = _rows(full)
    assert rows == _rows(part) and [r["library_size"] for r in rows] == [4, 7, 10, 13]


@pytest.mark.parametrize("algo", ["psro", "maestro", "gems_nogenetic"])
def test_checkpoint_steps_with_the_methods_that_keep_state_per_slot(algo, tmp_path):
    # Three checkpoints a generation (6 rollouts of 200 env steps, one every 400),
    # two generations: PSRO plays a payoff row for each new checkpoint against the
    # slots filled then (3 others each in the first generation, 6 in the second),
    # and its matrix is antisymmetric; MAESTRO starts a clock for every new
    # co-player; gems_nogenetic (one buffer) counts the checkpoints it has seen.
    cfg = tiny_config(
        rollout_len=50,
        rollouts_per_epoch=None,
        steps=4 * 300 * 2,
        library_capacity=None,
        checkpoint_steps=400,
        algo=algo,
        out=str(tmp_path / algo),
    )
    run_dir = train(cfg)
    rows = _rows(run_dir)
    assert [r["library_size"] for r in rows] == [4, 7]
    rcfg = resolve(dataclasses.replace(cfg, out=str(run_dir)))
    template = trainer.state_shapes(trainer.make_learner(rcfg), [0])
    st = checkpoint.load_checkpoint(run_dir, rcfg, template)
    assert int(st.curriculum.added[0]) == 7
    if algo == "psro":
        k, t = rcfg.method_options().match_times, 300
        assert [r["extra_steps"] for r in rows] == [3 * 3 * k * t, (9 + 3 * 6) * k * t]
        m = np.asarray(st.curriculum.payoff[0])
        np.testing.assert_allclose(m, -m.T)
        assert m.shape == (7, 7) and np.count_nonzero(m) > 0
    elif algo == "maestro":
        # The second generation's three co-players (slots 4-6) started their clocks
        # at its draw count (4), or were drawn for the third (8); none is still at 0.
        clock = np.asarray(st.curriculum.coplayer_last[0])
        assert set(clock[4:7].tolist()) <= {4, 8}, clock

"""The self-play trainer (paper Algorithm 1), jitted end to end.

A *generation* (one trainer epoch, one call of the curriculum, one checkpoint into
the opponent library, one metrics row): the ego trains on the curriculum's
``M_train`` scenarios, each played by ``envs_per_scenario`` (``E``) envs, the
learner (:mod:`gemsjax.learners`: PPO or SAC) acting at every step and learning
from every ``rollout_len`` steps, ``rollouts_per_epoch`` times. Per scenario it
sums the outcomes of finished episodes (``G`` is their mean) and the positive
parts of the learner's advantage estimates (the regret, PLR's positive value
loss). Then the curriculum makes the next scenarios and the ego policy joins
the opponent library. Two layouts, by ``--epoch-steps``:

**Whole-episode epochs** (``epoch_steps = 0``, :func:`_epoch`): every env starts
from its scenario's ``psi`` at the start of the epoch and restarts from it when an
episode ends (auto-reset), for at least one episode limit; the batch is ``[M,
E, ...]`` (scenario, env), the opponent's parameters are gathered once per
scenario per epoch (``[M, ...]``) and applied with a vmap over ``M``.

**A pool of envs** (``epoch_steps > 0``, :func:`_pool_epoch`), the paper's reading:
"pi_ego trains on Xi_train for an epoch consisting of a fixed number of steps",
a new population "at each fixed interval of steps" (section 3, Figure 1), the
interval Table 9's checkpoint interval (appendix D: "the same interval of steps
as the interval in which curriculum is generated"). A generation is a fixed
number of env steps whatever ``M`` and the episode limit, and the ``B`` envs of
:class:`Pool` (``M x E`` unless ``--pool-envs``) play on across generations
(they live in the train state, so a resume goes on with the same episodes):

- *Queue.* Each generation hands out its population through a queue: position
  ``p`` is scenario ``(p // E) % M`` (of a random order when the pool is smaller
  than ``M x E``). Every env holds a reservation, the queue position it plays
  when its episode ends (the reset needs the next ``psi`` before the step that
  ends the episode); at a generation's start env ``b`` reserves position ``b``,
  so with ``B = M x E`` the first wave is every scenario ``E`` times, as a
  whole-episode epoch lays them out. When envs finish an episode they start
  their reservation and reserve the next positions in env order (ranks by a
  cumulative sum of the ``done`` flags; the pointer advances by their number).
  An env that has taken no step of its episode when a generation starts (its
  episode ended on the last step of the one before, or training starts) starts
  its new reservation at once: no whole episode is spent on an old population.
- *Credit.* An episode's outcome, and the regret of its steps, go to the
  scenario that issued it, when that scenario belongs to the generation in
  play. An episode issued by an earlier generation that ends in this one (a
  *carried* episode) is credited to no scenario: its scenario is not in the
  population the curriculum is about to breed from, and an index of the new
  population names an unrelated scenario (a GEMS child, a fresh FSP draw). It
  trains the learner all the same (with the learn weight it was issued with)
  and is counted in the ``carried_episodes`` metric. So ``G`` is always the mean
  of whole episodes; a scenario that finished none has ``episodes = 0`` and
  ``G = 0`` (a regret over the steps it did play, 0 if none; ``EpochResults.steps``
  says which were played). What the curricula make of them: GEMS's fitness
  ``delta (1 - G)`` never picks an unplayed scenario as a parent (regret 0) unless
  none has regret, and takes an unfinished one as a tie; MAESTRO and
  gems_nogenetic leave a buffer entry nobody played as it was and score no
  unplayed new level; FSP, PSRO, GC+FSP and SPDL+FSP read no training outcome
  (PSRO's and GC's games are their own, SPDL's ``init_value`` comes from a fresh
  reset of every scenario). ``scored_share`` is the share with an outcome.
- *Opponents.* Each env's scenario is its own (a carried one differs from its
  slot's), so each env's opponent parameters (``[B, ...]``) are gathered from
  the library by its opponent gene: at every step (``opponent_rows="gather"``),
  or at every rollout's start, riding in the step's carry, with the rows of the
  envs that take a new scenario gathered again (``"carry"``,
  :func:`refresh_rows`). A carried episode whose ring
  slot a newer checkpoint takes (a library smaller than the run's checkpoints)
  plays on against the newer one.
- *Size.* ``rollout_len x rollouts_per_epoch x B`` env steps, the nearest whole
  rollouts to ``epoch_steps`` (:func:`gemsjax.config.resolve`). ``B`` is
  ``--pool-envs`` (default ``M x E``). With fewer steps per env than an episode
  lasts, most episodes are carried and most scenarios of a generation finish
  none: at Table 9's 1e4 steps and 200 envs a Pong env plays 50 steps a
  generation. A smaller pool plays longer per env (20 envs: 500 steps), so most
  episodes begin and end in one generation, as with the paper's one env; it
  takes the queue in a random order each generation, and plays part of the
  population.

Jit boundary: :func:`make_chunk` returns one function that runs ``n`` generations
with ``lax.scan`` and is ``vmap``-ed over seeds; the host loop (:mod:`gemsjax.run`)
calls it once per chunk for logging and checkpoints.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import envs_jax
from gemsjax import acting, curricula, genome, learners, library, parallel
from gemsjax.config import TrainConfig, make_env
from gemsjax.curricula import Context, Curriculum, EpochResults
from gemsjax.learners import LearnerState, Rollout


@struct.dataclass
class TrainState:
    learner: LearnerState  # params (with "actor"), optimizer state, memory (SAC's replay)
    library: library.Library
    curriculum: Any
    key: jax.Array
    epoch: jax.Array  # int32 epochs done
    env_steps: jax.Array  # int32 trained env steps per seed

    @property
    def params(self):
        """The learner's parameters (``params["actor"]``: the ego policy)."""
        return self.learner.params


@struct.dataclass
class Pool:
    """The envs of a run with ``--epoch-steps`` (leading axis ``B``, ``--pool-envs``), carried
    from one generation to the next (see the module docstring)."""

    env_state: Any  # AutoResetState; its psi: the env's reservation (what it restarts from)
    obs: jax.Array  # [B, N, D]: the observation the next step acts on
    t: jax.Array  # int32 [B]: steps taken in the episode (0: none yet)
    scenario: genome.Scenarios  # [B]: what the episode plays (opponent gene, GenOpt, psi)
    index: jax.Array  # int32 [B]: that scenario's index in the population that issued it
    issued: jax.Array  # int32 [B]: the generation (epoch) that issued it
    learn_weight: jax.Array  # float32 [B]: the curriculum's learn weight of it


@struct.dataclass
class PoolTrainState(TrainState):
    """The train state of a run with ``--epoch-steps``: a whole-episode run's, and
    its pool of envs (so whole-episode runs keep the state, and the checkpoint
    files, they had before the pool existed)."""

    pool: Pool


class EpochMetrics(NamedTuple):
    env_steps: jax.Array
    episodes: jax.Array
    win_rate: jax.Array
    tie_rate: jax.Array
    loss_rate: jax.Array
    mean_regret: jax.Array
    mean_return: jax.Array
    library_size: jax.Array
    genopt_share: jax.Array
    extra_steps: jax.Array
    carried_episodes: jax.Array  # of ``episodes``: issued by an earlier generation, to none
    scored_share: jax.Array  # share of the scenarios with an outcome G (a credited episode)
    trained_share: jax.Array  # the generation's mean learn weight (robust PLR withholds new levels)
    learner: dict  # the learner's statistics (its ``stat_names``)

    def flat(self) -> dict:
        """Every metric by name, the learner's among them (a metrics.jsonl row)."""
        out = self._asdict()
        return {**{k: v for k, v in out.items() if k != "learner"}, **out["learner"]}


class Learner(NamedTuple):
    """Everything static the compiled program closes over."""

    config: TrainConfig
    env: Any
    curriculum: Curriculum
    explorer: learners.Learner  # PPO or SAC
    mesh: Any = None  # jax.sharding.Mesh over several devices, or None
    placement: str | None = None  # "seeds", "batch" or None (gemsjax.parallel)

    @property
    def actor(self):
        """The policy module (what the library's checkpoints are)."""
        return self.explorer.actor

    def shard(self, x):
        """Split the scenario axis over devices under the "batch" placement."""
        return parallel.shard_scenarios(x, self.mesh, self.placement)


def make_learner(config: TrainConfig, curriculum: Curriculum | None = None, mesh=None) -> Learner:
    """``config`` must be resolved (:func:`gemsjax.config.resolve`); ``mesh`` (from
    :func:`gemsjax.parallel.make_mesh`) spreads the program over devices."""
    base_env = make_env(config)
    spec = base_env.spec
    explorer = learners.build(
        config.learner,
        config.learner_config,
        spec.act_dim,
        config.batch_envs * config.rollout_len,
        config.scan_unroll,
    )
    actor = explorer.actor
    if curriculum is None:
        ctx = Context(
            env=base_env,
            actor=actor,
            genome=genome.GenomeSpec.from_env_spec(
                spec, l_max=config.genopt_rows, genopt_prob=config.genopt_prob
            ),
            num_scenarios=config.scenarios,
            mutation_rate=config.mutation_rate,
        )
        curriculum = curricula.build(
            config.algo,
            config.method_options(),
            ctx,
            config.genopt_grad_steps,
            config.genopt_grad_lr,
        )
    how = parallel.placement(mesh, config.num_seeds, config.scenarios)
    if how == "batch" and config.epoch_steps and config.batch_envs % mesh.size:
        raise ValueError(
            f"--pool-envs {config.batch_envs}: the pool's envs are spread over the "
            f"{mesh.size} devices; give a multiple of {mesh.size}"
        )
    return Learner(
        config,
        envs_jax.AutoReset(base_env),
        curriculum,
        explorer,
        mesh,
        how,
    )


def init_state(learner: Learner, key: jax.Array) -> TrainState:
    spec = learner.env.spec
    k_learner, k_cur, key = jax.random.split(key, 3)
    ls = learner.explorer.init(k_learner, spec.obs_dim)
    lib = library.init_library(ls.params["actor"], learner.config.library_capacity)
    ts = TrainState(
        learner=ls,
        library=lib,
        curriculum=learner.curriculum.init(k_cur, lib),
        key=key,
        epoch=jnp.zeros((), jnp.int32),
        env_steps=jnp.zeros((), jnp.int32),
    )
    if not learner.config.epoch_steps:
        return ts
    # Every env starts at the first generation (each has taken no step), so this
    # reset only gives the pool its shapes and a valid state.
    cur = learner.curriculum
    pool = _init_pool(learner, cur.scenarios(ts.curriculum), cur.learn_weight(ts.curriculum), key)
    return PoolTrainState(**{f: getattr(ts, f) for f in ts.__dataclass_fields__}, pool=pool)


def _init_pool(learner: Learner, sc, learn_weight, key) -> Pool:
    cfg, env = learner.config, learner.env
    slots = jnp.arange(cfg.batch_envs, dtype=jnp.int32)
    first = (slots // cfg.envs_per_scenario) % cfg.scenarios  # queue position b
    keys = jax.random.split(jax.random.fold_in(key, 1), cfg.batch_envs)
    state, obs = jax.vmap(env.reset)(keys, sc.psi[first])
    return Pool(
        env_state=state,
        obs=obs,
        t=jnp.zeros_like(slots),
        scenario=sc.take(first),
        index=first,
        issued=jnp.zeros_like(slots),
        learn_weight=learn_weight[first],
    )


def init_states(learner: Learner, seeds) -> TrainState:
    """Stacked states, one per seed (leading axis).

    Each seed's state comes from one compiled, unbatched program run once per
    seed, and the states are stacked after: the same program vmapped over the
    seeds wedged XLA's CPU client for good in some configurations
    (docs/architecture.md)."""
    one = _state_maker(learner)
    states = [one(jax.random.PRNGKey(int(s))) for s in seeds]
    sharding = parallel.state_sharding(learner.mesh, learner.placement)
    stack = jax.jit(lambda *xs: jax.tree.map(lambda *x: jnp.stack(x), *xs), out_shardings=sharding)
    return stack(*states)


def _state_maker(learner: Learner):
    return jax.jit(lambda k: init_state(learner, k))


def initial_actor(learner: Learner, seed: int):
    """Seed ``seed``'s initial actor parameters as :func:`init_states` makes them
    (a leading axis of one seed), made again for a resumed run's final report."""
    actor = _state_maker(learner)(jax.random.PRNGKey(int(seed))).params["actor"]
    return jax.tree.map(lambda x: x[None], actor)


def state_shapes(learner: Learner, seeds) -> TrainState:
    """The structure, shapes and dtypes of :func:`init_states`' result, traced
    without compiling or running anything (the template a checkpoint loads into)."""
    keys = jax.ShapeDtypeStruct((len(list(seeds)), 2), jnp.uint32)
    return jax.eval_shape(jax.vmap(lambda k: init_state(learner, k)), keys)


def _transitions(explorer, seats, step, obs, ego_obs, action, ego_reward, weight, extras):
    """One step's ego samples for the learner, for a batch of any shape ``[*B]``
    (``obs``: the observation after the step, the next episode's first on an end)."""
    done, info = step.done, step.info
    per_seat = lambda x: jnp.broadcast_to(x[..., None], ego_reward.shape).astype(jnp.float32)  # noqa: E731
    next_obs = None
    if explorer.needs_next_obs:  # the observation that ended an episode, else the next
        next_obs = seats.ego(jnp.where(done[..., None, None], info["terminal_obs"], obs))
    return Rollout(
        obs=ego_obs,
        action=action,
        reward=ego_reward,
        done=per_seat(done),
        terminated=per_seat(info.get("terminated", done)),
        next_obs=next_obs,
        weight=weight,
        extras=extras,
    )


def _end_generation(
    learner: Learner, ts: TrainState, key, sc, ls, lib, stats, per_scenario, **ended
):
    """A generation's end, the same for both layouts: the ego's actor joins the
    library ``lib`` (unless ``--checkpoint-steps`` wrote the generation's
    checkpoints already), the curriculum makes the next population from the ``per_scenario``
    results (outcome, regret, init_value, episodes, steps: as
    :class:`EpochResults`) and the metrics row is made. ``ended``: the episodes
    that ended, scalars (``wins``, ``losses``, ``episodes``, ``carried``) and
    their summed ego return (``return_sum``). Returns the library, the
    curriculum state, the env-step counter and the metrics."""
    cfg, cur = learner.config, learner.curriculum
    if not cfg.checkpoint_steps:
        lib = library.add(lib, ls.params["actor"])
    results = EpochResults(**per_scenario, library=lib, params=ls.params)
    new_cur = cur.update(key, ts.curriculum, results)
    wins, losses, episodes = ended["wins"], ended["losses"], ended["episodes"]
    n = jnp.maximum(episodes, 1.0)
    if results.steps is None:  # every scenario played
        mean_regret = results.regret.mean()
    else:  # over the scenarios played a step
        was_played = (results.steps > 0).astype(jnp.float32)
        mean_regret = (results.regret * was_played).sum() / jnp.maximum(was_played.sum(), 1.0)
    env_steps = ts.env_steps + cfg.steps_per_epoch
    metrics = EpochMetrics(
        env_steps=env_steps,
        episodes=episodes,
        win_rate=wins / n,
        tie_rate=(episodes - wins - losses) / n,
        loss_rate=losses / n,
        mean_regret=mean_regret,
        mean_return=ended["return_sum"] / n,
        library_size=lib.size.astype(jnp.float32),
        genopt_share=(sc.opponent == 0).mean(),
        extra_steps=cur.extra_steps(new_cur).astype(jnp.float32),
        carried_episodes=ended["carried"],
        scored_share=(results.episodes > 0).mean(),
        trained_share=cur.learn_weight(ts.curriculum).mean(),
        learner=jax.tree.map(jnp.mean, stats),
    )
    return lib, new_cur, env_steps, metrics


def _epoch(learner: Learner, ts: TrainState):
    cfg, env, cur = learner.config, learner.env, learner.curriculum
    spec = env.spec
    M, E, T = cfg.scenarios, cfg.envs_per_scenario, spec.team_size
    key, k_reset, k_roll, k_cur = jax.random.split(ts.key, 4)

    sc = cur.scenarios(ts.curriculum)
    psi = learner.shard(jnp.broadcast_to(sc.psi[:, None], (M, E, spec.psi_dim)))
    reset_keys = jax.random.split(k_reset, M * E).reshape(M, E, -1)
    env_state, obs = learner.shard(jax.vmap(jax.vmap(env.reset))(reset_keys, psi))
    seats_m = acting.Seats.of(jax.vmap(env.ego_mask)(sc.psi), T)  # per scenario [M]
    seats = seats_m.broadcast((M, E))  # per env [M, E]
    # The ego learner's value of each scenario's first observation (SPDL's V(c)).
    explorer = learner.explorer
    first_obs = seats_m.ego(obs[:, 0])  # [M, T, D]
    ego_valid = seats_m.ego_valid
    first_value = explorer.value(ts.learner, first_obs, jax.random.fold_in(k_cur, 1))
    init_value = (first_value * ego_valid).sum(-1) / jnp.maximum(ego_valid.sum(-1), 1)
    opp_params = learner.shard(library.gather(ts.library, sc.opponent))  # once per scenario
    opponent = acting.scenario_opponent(learner.actor, opp_params, sc, spec)
    weight = seats.ego_weight  # [M, E, T]
    # What the learner trains on: the curriculum may withhold scenarios (robust PLR).
    learn_weight = weight * cur.learn_weight(ts.curriculum)[:, None, None]
    vector_steps = cfg.rollout_len * M * E  # env steps per rollout

    def env_step(carry, k):
        ls, env_steps, env_state, obs, t_ep, wins, losses, episodes, ret_sum = carry
        k_ego, k_opp, k_env = jax.random.split(k, 3)
        ego_obs = seats.ego(obs)  # [M, E, T, D]
        action, extras = explorer.act(ls, ego_obs, k_ego, env_steps)
        o_act = opponent(seats.opp(obs), t_ep, k_opp)
        step = acting.joint_step(env, seats, env_state, action, o_act, k_env)
        env_state, obs = learner.shard((step.state, step.obs))
        done, info = step.done, step.info
        ego_reward = seats.ego(step.reward)
        outcome = jnp.where(done, info["outcome"], 0.0)
        wins = wins + (outcome > 0).sum(1)
        losses = losses + (outcome < 0).sum(1)
        episodes = episodes + done.sum(1)
        ret_sum = ret_sum + (ego_reward * weight).sum((1, 2)) / jnp.maximum(ego_valid.sum(1), 1)
        t_ep = jnp.where(done, 0, t_ep + 1)
        tr = _transitions(
            explorer, seats, step, obs, ego_obs, action, ego_reward, learn_weight, extras
        )
        return (ls, env_steps, env_state, obs, t_ep, wins, losses, episodes, ret_sum), tr

    def rollout(carry, x):
        ls, lib, env_state, obs, t_ep, counts, regret_sum = carry
        k, r = x
        k_steps, k_upd = jax.random.split(k)
        step_keys = jax.random.split(k_steps, cfg.rollout_len)
        env_steps = ts.env_steps + r * vector_steps  # at the rollout's start
        (ls, _, env_state, obs, t_ep, *counts), tr = jax.lax.scan(
            env_step,
            (ls, env_steps, env_state, obs, t_ep, *counts),
            step_keys,
            unroll=cfg.scan_unroll,
        )
        ls, adv, stats = explorer.learn(k_upd, ls, tr, seats.ego(obs), env_steps)
        regret_sum = regret_sum + (jnp.maximum(adv, 0.0) * weight).sum((0, 2, 3))
        if cfg.checkpoint_steps:
            # This generation's opponents were gathered at its start: a checkpoint
            # written now is drawn from the next population on.
            every = cfg.checkpoint_steps
            due = (env_steps + vector_steps) // every > env_steps // every
            lib = library.add_if(lib, ls.params["actor"], due)
        return (ls, lib, env_state, obs, t_ep, counts, regret_sum), stats

    zeros_m = jnp.zeros((M,), jnp.float32)
    counts = [zeros_m, zeros_m, zeros_m, zeros_m]  # wins, losses, episodes, return sum
    t0 = jnp.zeros((M, E), jnp.int32)
    carry = (ts.learner, ts.library, env_state, obs, t0, counts, zeros_m)
    roll_keys = jax.random.split(k_roll, cfg.rollouts_per_epoch)
    index = jnp.arange(cfg.rollouts_per_epoch, dtype=jnp.int32)
    (ls, lib, _, _, _, counts, regret_sum), stats = jax.lax.scan(rollout, carry, (roll_keys, index))
    wins, losses, episodes, ret_sum = counts
    per_scenario_episodes = jnp.maximum(episodes, 1.0)
    outcome = (wins - losses) / per_scenario_episodes  # mean G per scenario
    steps_per_scenario = cfg.rollout_len * cfg.rollouts_per_epoch * E
    regret = regret_sum / (steps_per_scenario * jnp.maximum(ego_valid.sum(1), 1))
    per_scenario = dict(outcome=outcome, regret=regret, init_value=init_value, episodes=episodes)
    lib, new_cur, env_steps, metrics = _end_generation(
        learner, ts, k_cur, sc, ls, lib, stats, per_scenario,
        wins=wins.sum(), losses=losses.sum(), episodes=episodes.sum(),
        carried=jnp.zeros((), jnp.float32), return_sum=ret_sum.sum(),
    )  # fmt: skip
    new_ts = TrainState(
        learner=ls,
        library=lib,
        curriculum=new_cur,
        key=key,
        epoch=ts.epoch + 1,
        env_steps=env_steps,
    )
    return new_ts, metrics


def _select(mask: jax.Array, new, old):
    """``new`` where ``mask [B]`` holds, else ``old`` (pytrees of ``[B, ...]`` leaves)."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(pick, new, old)


def _begin(pool: Pool, mask, index, sc, learn_weight, generation) -> Pool:
    """``pool`` with the envs of ``mask`` playing scenario ``index`` of population
    ``sc`` (issued by ``generation``)."""
    return pool.replace(
        scenario=_select(mask, sc.take(index), pool.scenario),
        index=jnp.where(mask, index, pool.index),
        issued=jnp.where(mask, generation, pool.issued),
        learn_weight=jnp.where(mask, learn_weight[index], pool.learn_weight),
    )


def queue_order(key: jax.Array, m: int, b: int, e: int) -> jax.Array:
    """The order in which a generation (its train state's ``key``) hands out its
    ``m`` scenarios to a pool of ``b`` envs, ``e`` a scenario. A pool that holds
    the whole population starts every scenario in its first wave, in order; a
    smaller one takes them in a random order drawn each generation, so which
    scenarios go unplayed is chance, not their index."""
    if b >= m * e:
        return jnp.arange(m, dtype=jnp.int32)
    return jax.random.permutation(jax.random.fold_in(key, 0x51), m).astype(jnp.int32)


def _pool_epoch(learner: Learner, ts: PoolTrainState, seed_axis: str | None = None):
    """One generation of ``cfg.steps_per_epoch`` env steps on the pool (module
    docstring): the queue, the credit to the scenarios of this generation.
    ``seed_axis``: the name of a vmapped axis over seeds, if any (see
    :func:`refresh_rows`)."""
    cfg, env, cur = learner.config, learner.env, learner.curriculum
    spec, explorer = env.spec, learner.explorer
    M, E, T = cfg.scenarios, cfg.envs_per_scenario, spec.team_size
    B = cfg.batch_envs  # the pool: M x E unless --pool-envs
    key, k_start, k_roll, k_cur = jax.random.split(ts.key, 4)
    k_start, k_first = jax.random.split(k_start)
    sc = cur.scenarios(ts.curriculum)
    learn_m = cur.learn_weight(ts.curriculum)
    gen, lib = ts.epoch, ts.library
    seats_of = lambda psi: acting.Seats.of(jax.vmap(env.ego_mask)(psi), T)  # noqa: E731

    order = queue_order(ts.key, M, B, E)

    def queue(position):  # the scenario at a queue position of this generation
        return order[(position // E) % M]

    # The ego learner's value of each scenario's first observation (SPDL's V(c)),
    # from a fresh reset of each: the pool's envs are mid-episode.
    _, first_obs = jax.vmap(env.reset)(jax.random.split(k_first, M), sc.psi)
    seats_m = seats_of(sc.psi)
    first_value = explorer.value(ts.learner, seats_m.ego(first_obs), jax.random.fold_in(k_cur, 1))
    ego_valid = seats_m.ego_valid
    init_value = (first_value * ego_valid).sum(-1) / jnp.maximum(ego_valid.sum(-1), 1)

    # The generation starts: env b reserves queue position b; an env that has taken
    # no step of its episode starts its reservation now and reserves again.
    pool = ts.pool
    slots = jnp.arange(B, dtype=jnp.int32)
    fresh = pool.t == 0
    state, obs = jax.vmap(env.reset)(jax.random.split(k_start, B), sc.psi[queue(slots)])
    pool = _begin(pool, fresh, queue(slots), sc, learn_m, gen)
    pool = pool.replace(
        env_state=_select(fresh, state, pool.env_state), obs=_select(fresh, obs, pool.obs)
    )
    rank = jnp.cumsum(fresh.astype(jnp.int32)) - 1
    reserved = jnp.where(fresh, queue(B + rank), queue(slots))
    pointer = B + fresh.sum(dtype=jnp.int32)
    restart_psi = lambda r: spec.clip_psi(sc.psi[r])  # noqa: E731
    pool = pool.replace(env_state=pool.env_state.replace(psi=restart_psi(reserved)))
    pool = learner.shard(pool)
    vector_steps = cfg.rollout_len * B  # env steps per rollout
    carry_rows = cfg.opponent_rows == "carry"
    bins = M + 1  # per scenario, and one for what no scenario is credited with

    def env_step(carry, k):
        ls, env_steps, pool, reserved, pointer, ret_sum, opp_params = carry
        k_ego, k_opp, k_env = jax.random.split(k, 3)
        s = pool.scenario
        seats = seats_of(s.psi)
        weight = seats.ego_weight  # [B, T]
        ego_obs = seats.ego(pool.obs)
        action, extras = explorer.act(ls, ego_obs, k_ego, env_steps)
        # An env's scenario is its own (a carried one too), and so are its
        # opponent's parameters: from the library, or riding in the carry.
        params = opp_params if carry_rows else library.gather(lib, s.opponent)
        opponent = acting.scenario_opponent(learner.actor, params, s, spec)
        o_act = opponent(seats.opp(pool.obs)[:, None], pool.t[:, None], k_opp)[:, 0]
        step = acting.joint_step(env, seats, pool.env_state, action, o_act, k_env)
        env_state, obs = learner.shard((step.state, step.obs))
        done, info = step.done, step.info
        ego_reward = seats.ego(step.reward)
        credit = jnp.where(pool.issued == gen, pool.index, M)
        outcome = jnp.where(done, info["outcome"], 0.0)
        # An episode's end per env (won, lost, ended), credited once a rollout.
        ended = jnp.stack([outcome > 0, outcome < 0, done], -1)  # [B, 3]
        # Per env, summed over envs once a generation: a reduction at every step is
        # a kernel of its own on a GPU.
        ret_sum = ret_sum + (ego_reward * weight).sum(-1) / jnp.maximum(weight.sum(-1), 1)
        learn = weight * pool.learn_weight[:, None]
        tr = _transitions(explorer, seats, step, obs, ego_obs, action, ego_reward, learn, extras)
        # The finished envs were restarted from their reservation: they play it now
        # and reserve the next queue positions, in env order.
        pool = pool.replace(env_state=env_state, obs=obs, t=jnp.where(done, 0, pool.t + 1))
        pool = _begin(pool, done, reserved, sc, learn_m, gen)
        ends = jnp.cumsum(done.astype(jnp.int32))  # its last entry: the envs done
        reserved = jnp.where(done, queue(pointer + ends - 1), reserved)
        pointer = pointer + ends[-1]
        pool = pool.replace(env_state=pool.env_state.replace(psi=restart_psi(reserved)))
        if carry_rows:
            opp_params = refresh_rows(lib, opp_params, done, pool.scenario.opponent, seed_axis)
        carry = (ls, env_steps, pool, reserved, pointer, ret_sum, opp_params)
        # One array a step for the credit, not three (each is a write of its own):
        # the scenario credited (exact in float32), the episode ends, the seats' weight.
        f32 = jnp.float32
        book = jnp.concatenate([credit[:, None].astype(f32), ended.astype(f32), weight], -1)
        return carry, (tr, book)

    def rollout(carry, x):
        ls, pool, reserved, pointer, counts, regret_sum, credit_w = carry
        k, r = x
        k_steps, k_upd = jax.random.split(k)
        step_keys = jax.random.split(k_steps, cfg.rollout_len)
        env_steps = ts.env_steps + r * vector_steps  # at the rollout's start
        wins, losses, episodes, ret_sum = counts
        # [B, ...], once a rollout (cfg.opponent_rows "carry")
        opp_params = library.gather(lib, pool.scenario.opponent) if carry_rows else None
        (ls, _, pool, reserved, pointer, ret_sum, _), (tr, book) = jax.lax.scan(
            env_step,
            (ls, env_steps, pool, reserved, pointer, ret_sum, opp_params),
            step_keys,
            unroll=cfg.scan_unroll,
        )
        last_obs = seats_of(pool.scenario.psi).ego(pool.obs)
        ls, adv, stats = explorer.learn(k_upd, ls, tr, last_obs, env_steps)
        # Per scenario, over the rollout's L x B env steps: one scatter a rollout,
        # not one a step (the counts are integers: the same sums in any order).
        credit = book[..., 0].astype(jnp.int32).reshape(-1)
        ended, weight = book[..., 1:4], book[..., 4:]
        per_bin = jax.ops.segment_sum(ended.reshape(-1, 3), credit, bins)
        counts = (wins + per_bin[:, 0], losses + per_bin[:, 1], episodes + per_bin[:, 2], ret_sum)
        positive = (jnp.maximum(adv, 0.0) * weight).sum(-1).reshape(-1)  # [L * B]
        regret_sum = regret_sum + jax.ops.segment_sum(positive, credit, bins)
        credit_w = credit_w + jax.ops.segment_sum(weight.sum(-1).reshape(-1), credit, bins)
        return (ls, pool, reserved, pointer, counts, regret_sum, credit_w), stats

    zeros = jnp.zeros((bins,), jnp.float32)
    counts = (zeros, zeros, zeros, jnp.zeros((B,), jnp.float32))
    carry = (ts.learner, pool, reserved, pointer, counts, zeros, zeros)
    roll_keys = jax.random.split(k_roll, cfg.rollouts_per_epoch)
    index = jnp.arange(cfg.rollouts_per_epoch, dtype=jnp.int32)
    (ls, pool, _, _, counts, regret_sum, credit_w), stats = jax.lax.scan(
        rollout, carry, (roll_keys, index)
    )
    wins_b, losses_b, episodes_b, ret_sum = counts
    wins, losses, episodes = wins_b[:M], losses_b[:M], episodes_b[:M]
    outcome = (wins - losses) / jnp.maximum(episodes, 1.0)  # mean G of its whole episodes
    played = credit_w[:M]  # ego agent-steps each scenario was played for
    regret = regret_sum[:M] / jnp.maximum(played, 1.0)
    # The training metrics count every episode that ended, carried ones too.
    per_scenario = dict(
        outcome=outcome, regret=regret, init_value=init_value, episodes=episodes, steps=played
    )
    lib, new_cur, env_steps, metrics = _end_generation(
        learner, ts, k_cur, sc, ls, ts.library, stats, per_scenario,
        wins=wins_b.sum(), losses=losses_b.sum(), episodes=episodes_b.sum(),
        carried=episodes_b[M], return_sum=ret_sum.sum(),
    )  # fmt: skip
    new_ts = PoolTrainState(
        learner=ls,
        library=lib,
        curriculum=new_cur,
        key=key,
        epoch=ts.epoch + 1,
        env_steps=env_steps,
        pool=pool,
    )
    return new_ts, metrics


def refresh_rows(lib: library.Library, params, changed, genes, seed_axis: str | None = None):
    """``params`` (``[B, ...]``, the library's actors of ``B`` envs) with row ``b``
    gathered again from ``lib`` by ``genes[b]`` wherever ``changed[b]``: the
    same as ``library.gather(lib, genes)`` where the other rows already hold
    their genes' actors, at the cost of the changed rows only (a few an env
    step, against all ``B``), ``REFRESH_ROWS`` a loop trip.

    Under a ``vmap`` over seeds whose axis is named ``seed_axis`` the trip count
    is the largest over the seeds, so the loop stays a loop (a batched trip
    count would make every trip select over all of ``params``); the extra trips
    of a seed with fewer changed rows write nothing."""
    (B,) = changed.shape
    k = min(B, REFRESH_ROWS)
    rank = jnp.where(changed, jnp.cumsum(changed, dtype=jnp.int32) - 1, -1)
    trips = (changed.sum(dtype=jnp.int32) + k - 1) // k
    if seed_axis is not None:
        trips = jax.lax.pmax(trips, seed_axis)

    def trip(i, params):
        # the changed envs of ranks i k ... i k + k - 1 (B, dropped, past the last)
        match = rank[None, :] == (i * k + jnp.arange(k, dtype=jnp.int32))[:, None]  # [k, B]
        idx = jnp.where(match.any(1), jnp.argmax(match, 1), B)
        new = library.gather(lib, genes[jnp.minimum(idx, B - 1)])
        return jax.tree.map(lambda buf, x: buf.at[idx].set(x, mode="drop"), params, new)

    return jax.lax.fori_loop(0, trips, trip, params)


REFRESH_ROWS = 8
"""Rows :func:`refresh_rows` gathers a loop trip: a Pong pool of 200 envs ends
about one episode an env step."""

SEED_AXIS = "seed"
"""The name of :func:`make_chunk`'s vmapped axis over seeds."""


def make_chunk(learner: Learner, num_epochs: int):
    """A jitted function ``states -> (states, metrics)`` running ``num_epochs`` epochs
    for every seed of the stacked ``states``; metrics are ``[seeds, num_epochs]``."""

    if learner.config.epoch_steps:
        epoch = lambda ts: _pool_epoch(learner, ts, SEED_AXIS)  # noqa: E731
    else:
        epoch = lambda ts: _epoch(learner, ts)  # noqa: E731

    def one_seed(ts):
        return jax.lax.scan(lambda s, _: epoch(s), ts, None, length=num_epochs)

    sharding = parallel.state_sharding(learner.mesh, learner.placement)
    return jax.jit(
        jax.vmap(one_seed, axis_name=SEED_AXIS),
        donate_argnums=0,
        in_shardings=sharding,
        out_shardings=sharding,
    )

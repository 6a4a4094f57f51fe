"""The one acting core: seats, the joint step of ego and opponent, and the
episode scan, shared by training, evaluation and the differentiable episode.

Every game has two sides; the ego plays the agents ``env.ego_mask(psi)`` names
and the opponent the rest. :class:`Seats` holds, for a batch of envs with any
leading shape ``B``, both sides' agent indices padded to ``team_size``, so each
side's observations come out as ``[*B, team_size, obs_dim]`` (what one policy
network takes) and the two sides' actions go back onto the agents as ``[*B,
num_agents, act_dim]``.

A *policy* here is ``(obs [*B, T, obs_dim], t [*B], key) -> action [*B, T,
act_dim]`` (``t``: the step within the episode, which an open-loop GenOpt script
needs). Actions are clipped to [-1, 1] when the two sides are joined.

- :func:`joint_step`: one step of a batch of envs (with or without auto-reset).
- :func:`episode`: the first episode of each env of a batch, ``lax.scan`` over a
  fixed horizon with a live mask; a hook adds game-specific sums (the
  differentiable surrogate), and the game's ``episode_flags`` are recorded.
- :func:`trajectory`: the same scan, returning every step's state,
  observation, reward and end (to watch a match: ``gemsjax.render``).
- :func:`play`: one episode per scenario between two policies (evaluation,
  PSRO's and GC's games).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import envs_jax
from gemsjax import genopt
from gemsjax.networks import policy_action

Policy = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
"""``(obs [*B, T, obs_dim], t [*B], key) -> action [*B, T, act_dim]``."""


# -- seats ------------------------------------------------------------------------------


def gather_agents(x: jax.Array, idx: jax.Array) -> jax.Array:
    """``x [*B, N, *F]`` at agent indices ``idx [*B, T]`` -> ``[*B, T, *F]``."""
    b = idx.ndim - 1
    idx = idx.reshape(idx.shape + (1,) * (x.ndim - b - 1))
    return jnp.take_along_axis(x, idx, axis=b)


class Seats(NamedTuple):
    """Both sides' agents of a batch of envs ``[*B]`` (padded to ``team_size``)."""

    ego_idx: jax.Array  # int [*B, T]
    ego_valid: jax.Array  # bool [*B, T]: False on padding
    opp_idx: jax.Array  # int [*B, T]
    opp_valid: jax.Array  # bool [*B, T]
    ego_onehot: jax.Array  # float [*B, T, N]: seat t -> agent (0 on padding)
    opp_onehot: jax.Array  # float [*B, T, N]

    @staticmethod
    def of(ego_mask: jax.Array, team_size: int) -> Seats:
        """Seats from the ego's agents, bool ``[*B, N]`` (``env.ego_mask(psi)``).

        Each side's agents in index order, then the other side's as padding: the
        order of a stable ``argsort`` of the mask, computed from running counts
        (no sort: it runs at every env step of the pool, where a sort kernel and
        its gathers cost more than the few agents they order)."""
        n = ego_mask.shape[-1]
        seat = jnp.arange(team_size, dtype=jnp.int32)
        agent = jnp.arange(n, dtype=jnp.int32)

        def running(x):  # [*B, N] int: the sum of x over the agents before each
            # Unrolled over the few agents: elementwise adds fuse with the rest,
            # where a cumulative sum or a reduction is a kernel of its own.
            out, acc = [], jnp.zeros_like(x[..., 0])
            for i in range(n):
                out.append(acc)
                acc = acc + x[..., i]
            return jnp.stack(out, -1), acc

        def side(mine):  # seats of the side ``mine`` marks: index, valid, one-hot
            before, count = running(mine.astype(jnp.int32))  # own agents before n
            others = agent - before  # the other side's agents before n
            order = jnp.where(mine, before, count[..., None] + others)  # agent n's place
            at = order[..., None, :] == seat[:, None]  # [*B, T, N]: seat t holds agent n
            idx = jnp.zeros(at.shape[:-1], jnp.int32)
            for i in range(1, n):
                idx = idx + i * at[..., i]
            valid = seat < count[..., None]
            return idx, valid, at * valid[..., None]

        ego_idx, ego_valid, ego_at = side(ego_mask)
        opp_idx, opp_valid, opp_at = side(~ego_mask)
        f = jnp.float32
        return Seats(ego_idx, ego_valid, opp_idx, opp_valid, ego_at.astype(f), opp_at.astype(f))

    def broadcast(self, shape: tuple[int, ...]) -> Seats:
        """The same seats for a batch of shape ``shape`` whose leading axes are this
        batch's (one scenario's seats for each of its envs)."""
        k = self.ego_idx.ndim - 1

        def grow(x):
            extra = len(shape) - k
            x = x.reshape(x.shape[:k] + (1,) * extra + x.shape[k:])
            return jnp.broadcast_to(x, tuple(shape) + x.shape[k + extra :])

        return Seats(*(grow(x) for x in self))

    @property
    def ego_weight(self) -> jax.Array:
        """float ``[*B, T]``: 1 on the ego's real agents, 0 on padding."""
        return self.ego_valid.astype(jnp.float32)

    def ego(self, x: jax.Array) -> jax.Array:
        """The ego side's entries of per-agent ``x [*B, N, *F]``: ``[*B, T, *F]``."""
        return gather_agents(x, self.ego_idx)

    def opp(self, x: jax.Array) -> jax.Array:
        """The opponent side's entries of ``x [*B, N, *F]``: ``[*B, T, *F]``."""
        return gather_agents(x, self.opp_idx)

    def ego_mean(self, x: jax.Array) -> jax.Array:
        """Mean over the ego's real agents of per-agent ``x [*B, N]``: ``[*B]``."""
        return _side_mean(self.ego(x), self.ego_valid)

    def opp_mean(self, x: jax.Array) -> jax.Array:
        """Mean over the opponent's real agents of per-agent ``x [*B, N]``: ``[*B]``."""
        return _side_mean(self.opp(x), self.opp_valid)

    def ego_any(self, flag: jax.Array) -> jax.Array:
        """Whether per-agent bool ``flag [*B, N]`` holds for an ego agent: ``[*B]``."""
        return (self.ego(flag) & self.ego_valid).any(-1)

    def opp_any(self, flag: jax.Array) -> jax.Array:
        """Whether per-agent bool ``flag [*B, N]`` holds for an opponent agent: ``[*B]``."""
        return (self.opp(flag) & self.opp_valid).any(-1)

    def join(self, ego_action: jax.Array, opp_action: jax.Array) -> jax.Array:
        """Both sides' actions ``[*B, T, A]`` onto the agents, clipped: ``[*B, N, A]``."""
        e = jnp.einsum("...tn,...td->...nd", self.ego_onehot, jnp.clip(ego_action, -1.0, 1.0))
        o = jnp.einsum("...tn,...td->...nd", self.opp_onehot, jnp.clip(opp_action, -1.0, 1.0))
        return e + o


def _side_mean(x: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of a side's entries ``x [*B, T]`` over its real seats: ``[*B]``."""
    w = valid.astype(jnp.float32)
    return (x * w).sum(-1) / jnp.maximum(w.sum(-1), 1)


# -- one step, one episode ----------------------------------------------------------------


def batched(fn, batch_ndim: int):
    """``fn`` vmapped over ``batch_ndim`` leading axes of every argument."""
    for _ in range(batch_ndim):
        fn = jax.vmap(fn)
    return fn


def batch_keys(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """One key per env of a batch of shape ``shape``."""
    return jax.random.split(key, math.prod(shape)).reshape(tuple(shape) + (-1,))


class Step(NamedTuple):
    """What one joint step returns (per env of the batch)."""

    state: Any
    obs: jax.Array  # [*B, N, obs_dim] (the next episode's first, after an auto-reset)
    reward: jax.Array  # [*B, N]
    done: jax.Array  # bool [*B]
    info: dict
    action: jax.Array  # [*B, N, A] the joined, clipped action


def joint_step(env, seats: Seats, state, ego_action, opp_action, key) -> Step:
    """Join both sides' actions and step every env of the batch ``[*B]`` (``env``: a
    game, or an :class:`envs_jax.AutoReset` that restarts finished episodes)."""
    action = seats.join(ego_action, opp_action)
    shape = seats.ego_idx.shape[:-1]
    keys = batch_keys(key, shape)
    state, obs, reward, done, info = batched(env.step, len(shape))(keys, state, action)
    return Step(state, obs, reward, done, info, action)


class Episode(NamedTuple):
    """The first episode of each env of a batch ``[*B]``, in the ego's view."""

    outcome: jax.Array  # +1, 0, -1 (0 if the horizon ended first)
    ego_return: jax.Array  # the ego side's return (mean over its agents)
    steps: jax.Array  # int32: steps until the episode ended (the horizon if not)
    flags: dict  # name -> bool [*B]: the game's episode_flags, for the ego side
    sums: Any  # the hook's sums over the live steps (None without a hook)
    opp_return: jax.Array  # the opponent side's return (mean over its agents)
    opp_flags: dict  # name -> bool [*B]: the episode_flags for the opponent side


StepHook = Callable[[Any, Any, jax.Array], Any]
"""``(state before, state after, reward [*B, N]) -> pytree [*B, ...]``: a value per
step, summed over the live steps of the episode."""


def episode(
    env,
    seats: Seats,
    ego: Policy,
    opponent: Policy,
    state,
    obs: jax.Array,
    key: jax.Array,
    horizon: int,
    hook: StepHook | None = None,
    remat: bool = False,
) -> Episode:
    """Play the episode that starts at ``(state, obs)`` in every env of the batch
    for ``horizon`` steps; steps after an env's episode ended count for nothing.
    Each step splits its key into (ego, opponent, env). ``remat``: recompute each
    step in the backward pass (``jax.checkpoint``), keeping only the carries."""
    shape = seats.ego_idx.shape[:-1]
    flag_names = tuple(getattr(env, "episode_flags", ()))
    t0 = jnp.zeros(shape, jnp.int32)

    def body(carry, k):
        state, obs, t, live, outcome, ret, flags, sums = carry
        k_e, k_o, k_s = jax.random.split(k, 3)
        a_e = ego(seats.ego(obs), t, k_e)
        a_o = opponent(seats.opp(obs), t, k_o)
        prev = state
        st = joint_step(env, seats, state, a_e, a_o, k_s)
        step_ret = jnp.stack([seats.ego_mean(st.reward), seats.opp_mean(st.reward)])
        ret = ret + jnp.where(live, step_ret, 0.0)
        ended = live & st.done
        outcome = jnp.where(ended, st.info["outcome"], outcome)
        sides = lambda f: jnp.stack([seats.ego_any(f), seats.opp_any(f)])  # noqa: E731
        flags = {n: jnp.where(ended, sides(st.info[n]), f) for n, f in flags.items()}
        if hook is not None:
            sums = jax.tree.map(_add_live(live), sums, hook(prev, st.state, st.reward))
        steps_t = t + live.astype(jnp.int32)
        return (st.state, st.obs, steps_t, live & ~st.done, outcome, ret, flags, sums), None

    if remat:
        body = jax.checkpoint(body)
    sums0 = None
    if hook is not None:
        shapes = jax.eval_shape(lambda: hook(state, state, jnp.zeros(obs.shape[:-1])))
        sums0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    zeros = jnp.zeros(shape, jnp.float32)
    init = (
        state,
        obs,
        t0,
        jnp.ones(shape, bool),
        zeros,
        jnp.zeros((2, *shape), jnp.float32),  # both sides' returns
        {n: jnp.zeros((2, *shape), bool) for n in flag_names},
        sums0,
    )
    keys = jax.random.split(key, horizon)
    (_, _, steps, _, outcome, ret, flags, sums), _ = jax.lax.scan(body, init, keys)
    ego_flags = {n: f[0] for n, f in flags.items()}
    opp_flags = {n: f[1] for n, f in flags.items()}
    return Episode(outcome, ret[0], steps, ego_flags, sums, ret[1], opp_flags)


def _add_live(live):
    """``sum + part`` where the episode is live (``part``: ``[*B, ...]``)."""

    def add(total, part):
        mask = live.reshape(live.shape + (1,) * (part.ndim - live.ndim))
        return total + jnp.where(mask, part, 0.0)

    return add


class Trajectory(NamedTuple):
    """Every step of a batch of envs ``[*B]`` over a horizon ``H`` (time first)."""

    state: Any  # [H + 1, *B, ...]: the start, then the state after each step
    obs: jax.Array  # [H + 1, *B, N, obs_dim]
    action: jax.Array  # [H, *B, N, A] the joined, clipped actions
    reward: jax.Array  # [H, *B, N]
    done: jax.Array  # bool [H, *B]
    outcome: jax.Array  # [H, *B] info["outcome"] of each step
    live: jax.Array  # bool [H, *B]: the step belongs to the first episode

    @property
    def steps(self) -> jax.Array:
        """int32 ``[*B]``: the first episode's length (the horizon if it did not end)."""
        return self.live.sum(0).astype(jnp.int32)

    @property
    def first_outcome(self) -> jax.Array:
        """``[*B]``: the first episode's outcome (0 if the horizon ended first)."""
        return jnp.where(self.live & self.done, self.outcome, 0.0).sum(0)


def trajectory(
    env,
    seats: Seats,
    ego: Policy,
    opponent: Policy,
    state,
    obs: jax.Array,
    key: jax.Array,
    horizon: int,
) -> Trajectory:
    """:func:`episode`'s scan (the same keys, the same step counter given to the
    policies), keeping what every step saw. Envs go on stepping after their first
    episode ends, as in :func:`episode` (``live`` says which steps count); with a
    plain game (no auto-reset) its state then stays terminal or runs on, as the
    game decides."""
    shape = seats.ego_idx.shape[:-1]

    def body(carry, k):
        state, obs, t, live = carry
        k_e, k_o, k_s = jax.random.split(k, 3)
        a_e = ego(seats.ego(obs), t, k_e)
        a_o = opponent(seats.opp(obs), t, k_o)
        st = joint_step(env, seats, state, a_e, a_o, k_s)
        out = (st.state, st.obs, st.action, st.reward, st.done, st.info["outcome"], live)
        return (st.state, st.obs, t + live.astype(jnp.int32), live & ~st.done), out

    init = (state, obs, jnp.zeros(shape, jnp.int32), jnp.ones(shape, bool))
    _, (states, obs_t, action, reward, done, outcome, live) = jax.lax.scan(
        body, init, jax.random.split(key, horizon)
    )
    first = lambda x0, xs: jnp.concatenate([x0[None], xs])  # noqa: E731
    return Trajectory(
        jax.tree.map(first, state, states), first(obs, obs_t), action, reward, done, outcome, live
    )


# -- matches between two policies ---------------------------------------------------------


class MatchResult(NamedTuple):
    outcome: jax.Array  # [G] ego outcome per game: +1, 0, -1
    ego_return: jax.Array  # [G] the ego side's return (mean over its agents)
    flags: dict = {}  # name -> [G] bool: the game's episode_flags for the ego side
    opp_return: jax.Array | None = None  # [G] the opponent side's return
    opp_flags: dict = {}  # name -> [G] bool: the episode_flags for the opponent side

    def flag_rate(self, name: str) -> float | None:
        """Share of games in which flag ``name`` was set for the ego side (None:
        the game records no such flag)."""
        if name not in self.flags:
            return None
        return float(np.asarray(self.flags[name]).mean())

    def crash_rate(self) -> float | None:
        """Share of games in which the ego side crashed (games whose
        ``episode_flags`` include "crashed", ACM); None for the others."""
        return self.flag_rate("crashed")

    def wtl(self) -> tuple[float, float, float]:
        o = np.asarray(self.outcome)
        return float((o > 0).mean()), float((o == 0).mean()), float((o < 0).mean())


def play(env, ego: Policy, opponent: Policy, psi: jax.Array, key: jax.Array) -> MatchResult:
    """One episode per row of ``psi`` ``[G, psi_dim]`` (the game's ``max_steps``
    horizon); traceable (jit it)."""
    spec = env.spec
    k_reset, k_run = jax.random.split(key)
    state, obs = jax.vmap(env.reset)(jax.random.split(k_reset, psi.shape[0]), psi)
    seats = Seats.of(jax.vmap(env.ego_mask)(psi), spec.team_size)
    ep = episode(env, seats, ego, opponent, state, obs, k_run, spec.max_steps)
    return MatchResult(ep.outcome, ep.ego_return, ep.flags, ep.opp_return, ep.opp_flags)


def balanced_psi(spec, key, num_games: int) -> jax.Array:
    """Random scenarios with the ego on each side equally often (paper 4.3)."""
    psi = spec.sample_psi(key, (num_games,))
    side = (jnp.arange(num_games) % 2).astype(jnp.float32)
    return psi.at[:, spec.role_gene].set(spec.psi_low[spec.role_gene] + side)


# -- policies ---------------------------------------------------------------------------


def actor_policy(actor, params, deterministic: bool = True) -> Policy:
    """A trained actor as a policy (its deterministic action, or a sample)."""

    def policy(obs, t, key):
        mean, log_std = actor.apply(params, obs)
        return policy_action(actor, mean, log_std, None if deterministic else key)

    return policy


def batched_actor_policy(actor, params, deterministic: bool = True) -> Policy:
    """One actor per game: ``params`` has a leading ``[G]`` axis matching the
    observations ``[G, ..., obs_dim]`` (library checkpoints as opponents)."""

    def policy(obs, t, key):
        mean, log_std = jax.vmap(actor.apply)(params, obs)
        return policy_action(actor, mean, log_std, None if deterministic else key)

    return policy


def random_policy(act_dim: int) -> Policy:
    """Uniform actions in [-1, 1]."""

    def policy(obs, t, key):
        return jax.random.uniform(key, obs.shape[:-1] + (act_dim,), minval=-1.0, maxval=1.0)

    return policy


def zero_policy(act_dim: int) -> Policy:
    """The player that never acts (all controls 0): a standing Pong paddle, a limp
    ant (its motors off), the No-OP opponent of the paper's ablation (5.3)."""

    def policy(obs, t, key):
        return jnp.zeros(obs.shape[:-1] + (act_dim,), jnp.float32)

    return policy


def scenario_opponent(actor, opp_params, scenarios, spec) -> Policy:
    """The curriculum's opponent for a batch ``[M, E]`` (scenario, env): scenario
    ``m``'s library actor (``opp_params`` ``[M, ...]``, gathered once per scenario),
    sampled from its policy; its GenOpt script where its opponent gene is 0."""
    use_genopt = (scenarios.opponent == 0)[:, None, None, None]
    apply = jax.vmap(actor.apply)

    def policy(obs, t, key):  # obs [M, E, T, D], t [M, E]
        mean, log_std = apply(opp_params, obs)
        raw = policy_action(actor, mean, log_std, key)
        scripted = jax.vmap(genopt.scenario_actions, (None, 1), 1)(scenarios, t)
        return jnp.where(use_genopt, scripted.reshape(raw.shape), raw)

    return policy


def scripted_policy(env) -> Policy:
    """The game's hand-written player (``env.scripted_action``): ball tracking for
    Pong and Volley, goal seeking for SimpleAdversary, the spawn stance for Ant,
    pursuit for ACM. ``env``: a game, or a registered name (default options)."""
    env = envs_jax.make(env) if isinstance(env, str) else env
    if not env.has_scripted_player():
        raise ValueError(f"{env.spec.name} has no scripted player (Env.scripted_action)")
    return lambda obs, t, key: env.scripted_action(obs)


__all__ = [
    "Episode",
    "MatchResult",
    "Policy",
    "Seats",
    "Step",
    "Trajectory",
    "actor_policy",
    "balanced_psi",
    "batch_keys",
    "batched",
    "batched_actor_policy",
    "episode",
    "gather_agents",
    "joint_step",
    "play",
    "random_policy",
    "scenario_opponent",
    "scripted_policy",
    "trajectory",
    "zero_policy",
]

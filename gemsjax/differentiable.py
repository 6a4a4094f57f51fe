"""Gradients through the games: a fixed ego against a scenario, differentiated
with respect to the scenario's continuous ``psi`` genes and its GenOpt action table.

The pure-JAX games (Pong, Volley, SimpleAdversary) are pure functions, so one
episode, ``lax.scan`` over ``env.step``, is differentiable end to end: through
``env.reset(psi)``, the physics, the ego's actor network (it sees the opponent in
its observation) and the open-loop opponent's table lookup
(:func:`gemsjax.genopt.action_at`). :class:`DiffGame` plays such an episode and
returns its value and gradient; :func:`search` uses them to find scenarios the
ego loses (``goal="lose"``) or scenarios of a chosen difficulty (a target
surrogate return), with projected Adam steps; :func:`refine_genopt` is the few
steps per epoch behind ``--genopt-grad-steps`` (:mod:`gemsjax.curricula.gems`).

What moves and what does not
----------------------------
- ``psi``: only continuous genes (Pong's serve speed ``ball_vy``, Volley's serve
  ``ball_vx``, ``ball_vy``, SimpleAdversary's ten positions). Discrete genes (role,
  serve directions) have no gradient (``clip_psi`` rounds them) and stay as
  sampled; a search over them is a search over the starts it is given.
- GenOpt: only the action values; hold lengths and the table length are integers
  and stay as they are. Rows past the length, and rows whose interval starts after
  the episode ended, are never played and get zero gradient.
- The ego plays its deterministic action, the tanh-bounded mean of its Gaussian
  policy (``DiffGame.ego_noise=False``, the default; what the round robin plays).
  With ``ego_noise=True`` it plays ``mean + std * eps`` with ``eps`` drawn from the
  episode key, fixed for the whole search (reparameterised noise, common random
  numbers between steps); a sample outside [-1, 1] is clipped and passes no
  gradient.
- ``jax.checkpoint`` on the scan body (``remat=True``, the default) keeps only the
  carries of the episode for the backward pass; each step's network activations
  are recomputed, so a batch of 200 scenarios x 300 steps fits in little memory.

The games' gradients and their smooth surrogates
------------------------------------------------
The outcome (+1, 0, -1) is a step function of the scenario: its gradient is zero
wherever it is defined. Pong's and Volley's rewards are that outcome only (+-1 on
the deciding step), so the gradient of their return is zero too; contacts (a
paddle hit, a ball bounce) are hard switches, so gradients see a contact's effect
(spin, the reflected velocity) but never whether it happens. Gradients therefore
use a smooth surrogate of the outcome, the ego's *surrogate return* (the sum of
:attr:`Surrogate.step_value` over the episode), documented per game in
:data:`SURROGATES`:

- **pong**: the point (+1 a win, -1 a loss; zero gradient), plus at every
  step where the ball reaches a paddle's edge the squashed miss margin of that
  paddle, ``0.5 tanh((|ball y - paddle y| - reach) / 0.1)`` (> 0 a miss),
  counted for the ego when it is the opponent's paddle and against it when it is
  the ego's. The margin is the quantity that decides the point, so its gradient
  says how to make the ego's paddle miss and the opponent's return (the GenOpt
  paddle's position at its crossing, the spin of its hit, the ego's reaction
  through its observations). Optionally (``dense_weight``, default 0 for Pong)
  the game's tracking term ``-w |ball y - own paddle y|`` on the steps the ball
  travels toward an agent, as a zero-sum difference. Smooth parts: free flight
  and wall reflections (piecewise linear), the spin of a hit as a function of
  the hit offset, the paddles' motion (clipped at the walls).
- **volley**: half the difference of the two sides' rewards in the game with
  ``dense_weight = 0.01``: the point, plus ``(w/2)`` times the opponent's minus the
  ego's tracking error ``|ball x - own x| / 24``, counted on the steps the ball is
  over each one's own half. Smooth parts: flight under gravity, the speed cap, the players' runs and
  jumps, the reflection of a bounce as a function of the contact normal (the
  push-out is a whole number of ``NUDGE`` steps: zero gradient).
- **simple_adversary**: rewards are already smooth (Euclidean distances), and the
  outcome is the sign of the final margin ``m = |adversary - goal| - min_i
  |good_i - goal|`` (the good side wins when ``m > 0``). The surrogate is the mean
  over the episode of the ego-signed margin (``+m`` for the good team, ``-m`` for
  the adversary); it uses the good agents' reward, which is ``m`` at every step.
  Smooth everywhere except where the nearer good agent changes (a ``min``) and at
  zero distance.

``objective="return"`` differentiates the ego's game return instead (mean over its
agents, no surrogate): zero gradient for Pong and Volley (tested), the MPE shaped
reward for SimpleAdversary. Games without an entry here (MJX, JSBSim) are not
differentiable this way.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

import envs_jax
from gemsjax import genopt
from gemsjax.genome import GenomeSpec, GenOptTable, Scenarios
from gemsjax.trainer import team_slots

# -- surrogates -------------------------------------------------------------------


class Surrogate(NamedTuple):
    """A game's smooth surrogate of the outcome (module docstring)."""

    step_value: Callable[[Any, Any, jax.Array, jax.Array], jax.Array]
    """``(state before, state after, reward [N], ego_mask [N]) -> scalar``: one
    step's surrogate, in the ego's view (the game as trained: no dense option)."""
    scale: float = 1.0
    """The surrogate return is ``scale * sum_t step_value``."""


def _zero_sum(reward, ego):
    """Half the difference of the two sides' mean rewards ``[N]`` (mask ``ego``)."""
    ego = ego.astype(jnp.float32)
    mine = (reward * ego).sum() / jnp.maximum(ego.sum(), 1.0)
    theirs = (reward * (1.0 - ego)).sum() / jnp.maximum((1.0 - ego).sum(), 1.0)
    return 0.5 * (mine - theirs)


PONG_MARGIN_WEIGHT = 0.5
"""Pong: weight of each paddle crossing's miss margin in the surrogate."""
PONG_MARGIN_SCALE = 0.1
"""Pong: miss margins pass through ``tanh(margin / PONG_MARGIN_SCALE)`` (a paddle
half-height), so a far miss saturates and a near one has the steepest slope."""


def _pong(w: float) -> Surrogate:
    from envs_jax import pong

    reach = pong.PADDLE_HALF + pong.BALL_RADIUS

    def step_value(prev, state, reward, ego):
        # The crossings: where the ball went this step before any return.
        x_next = prev.ball[0] + prev.vel[0]
        cross = jnp.stack([(x_next < -0.5) & (prev.vel[0] < 0), (x_next > 0.5) & (prev.vel[0] > 0)])
        miss = jnp.tanh((jnp.abs(state.ball[1] - state.paddles) - reach) / PONG_MARGIN_SCALE)
        margin = -PONG_MARGIN_WEIGHT * cross.astype(jnp.float32) * miss  # [2] per paddle
        if w:  # the game's dense_weight term, -w |ball y - own y| toward each paddle
            toward = jnp.stack([state.vel[0] < 0.0, state.vel[0] > 0.0]).astype(jnp.float32)
            reward = reward - w * toward * jnp.abs(state.ball[1] - state.paddles)
        return _zero_sum(reward, ego) + _zero_sum(2.0 * margin, ego)

    return Surrogate(step_value)


def _volley(w: float) -> Surrogate:
    from envs_jax import volley

    side = jnp.asarray(volley._SIDE, jnp.float32)

    def step_value(prev, state, reward, ego):
        bx, px = state.ball[0], state.players[:, 0]
        own_half = (side * bx > 0.0).astype(jnp.float32)  # the game's dense_weight term
        track = -w * own_half * jnp.abs(bx - px) / (volley.REF_W / 2)
        return _zero_sum(reward + track, ego)

    return Surrogate(step_value)


def _simple_adversary(w: float) -> Surrogate:
    del w

    def step_value(prev, state, reward, ego):
        good_ego = ego[1]  # agent 1 is a good agent; its reward is the margin m
        return jnp.where(good_ego, reward[1], -reward[1])

    return Surrogate(step_value, 1.0 / 25.0)


DENSE_WEIGHT = {"pong": 0.0, "volley": 0.01}
"""Default weight of the tracking term (the games' ``dense_weight`` option) in each
game's surrogate: off for Pong, whose paddle-crossing margins are sharper (they
beat the tracking term in gradient search against a trained ego); 0.01 for
Volley, where over a 300-step episode the smooth part is then of the order of the
+-1 point."""

SURROGATES: dict[str, Callable[[float], Surrogate]] = {
    "pong": _pong,
    "volley": _volley,
    "simple_adversary": _simple_adversary,
}
"""Game name -> surrogate builder (argument: the tracking weight, for games with a
tracking term). The games that :class:`DiffGame` (and ``--genopt-grad-steps``)
support."""


def differentiable_games() -> list[str]:
    """Names of the games with a smooth surrogate (:data:`SURROGATES`)."""
    return sorted(SURROGATES)


# -- one episode -------------------------------------------------------------------


class Episode(NamedTuple):
    """What one episode (or a batch, leading axes) measured, in the ego's view."""

    objective: jax.Array
    """The differentiated value: ``surrogate`` or ``ret`` (``DiffGame.objective``)."""
    surrogate: jax.Array
    """The ego's surrogate return (module docstring)."""
    ret: jax.Array
    """The ego's return in the game as trained (mean over its agents; +-1 for
    Pong and Volley; the MPE reward for SimpleAdversary)."""
    outcome: jax.Array
    """+1 win, 0 tie, -1 loss (0 if the horizon ended first)."""
    steps: jax.Array
    """Steps until the episode ended (the horizon if it did not)."""


class Grads(NamedTuple):
    """Gradients of the objective: ``psi`` (zero on discrete genes) and the GenOpt
    action table (zero on rows never played)."""

    psi: jax.Array
    genopt_action: jax.Array


@dataclasses.dataclass(frozen=True)
class DiffGame:
    """One game made differentiable against a fixed ego (hashable, so a static
    ``jit`` argument).

    ``actor``: the ego's flax actor module (:class:`gemsjax.networks.Actor`); its
    parameters are an argument of every method. The opponent is the scenario's
    GenOpt table (open loop), or another actor's mean action when
    ``opponent_params`` is given (then only ``psi`` has a gradient).
    """

    env_name: str
    actor: Any
    horizon: int | None = None
    """Steps per episode; None: the game's ``max_steps``."""
    objective: str = "surrogate"
    """"surrogate" (the smooth surrogate) or "return" (the game's return)."""
    dense_weight: float | None = None
    """Weight of the tracking term in Pong's and Volley's surrogates (the games'
    ``dense_weight`` term); None: the game's (:data:`DENSE_WEIGHT`)."""
    ego_noise: bool = False
    """False: the ego plays its mean; True: reparameterised noise from the key."""
    remat: bool = True
    """``jax.checkpoint`` the scan body (recompute each step in the backward pass)."""

    def __post_init__(self):
        if self.env_name not in SURROGATES:
            raise ValueError(
                f"{self.env_name}: no differentiable surrogate; games with one: "
                f"{', '.join(differentiable_games())}"
            )
        if self.objective not in ("surrogate", "return"):
            raise ValueError(f"objective must be 'surrogate' or 'return', got {self.objective!r}")

    @property
    def surrogate_def(self) -> Surrogate:
        w = self.dense_weight
        return SURROGATES[self.env_name](DENSE_WEIGHT.get(self.env_name, 0.0) if w is None else w)

    @property
    def env(self):
        """The game the episode runs in: the game as trained (default options)."""
        return envs_jax.make(self.env_name)

    @property
    def spec(self):
        return self.env.spec

    @property
    def genome_spec(self) -> GenomeSpec:
        return GenomeSpec.from_env_spec(self.spec)

    @property
    def steps(self) -> int:
        return int(self.horizon or self.spec.max_steps)

    # The episode of one scenario ------------------------------------------------
    def episode(
        self, ego_params, psi, genopt_action, genopt_hold, genopt_length, key, opponent_params=None
    ) -> Episode:
        """One episode of one scenario; differentiable in ``psi`` ``[psi_dim]`` and
        ``genopt_action`` ``[L_max, team_size * act_dim]``."""
        env, sur = self.env, self.surrogate_def
        spec = env.spec
        T, N, A = spec.team_size, spec.num_agents, spec.act_dim
        k_reset, k_noise, k_step = jax.random.split(key, 3)
        state, obs = env.reset(k_reset, psi)
        ego_mask = env.ego_mask(jax.lax.stop_gradient(psi))
        ego_idx, ego_valid, opp_idx, opp_valid = team_slots(ego_mask, T)
        ego_seats = jax.nn.one_hot(ego_idx, N) * ego_valid[:, None]  # [T, N]
        opp_seats = jax.nn.one_hot(opp_idx, N) * opp_valid[:, None]
        w = ego_valid.astype(jnp.float32)
        table = GenOptTable(genopt_hold, genopt_action)
        H = self.steps
        noise = jax.random.normal(k_noise, (H, T, A)) if self.ego_noise else None

        def body(carry, xs):
            state, obs, live, sur_sum, ret_sum, outcome, steps = carry
            t, k = xs
            mean, log_std = self.actor.apply(ego_params, obs[ego_idx])
            a_e = mean
            if noise is not None:
                a_e = mean + jnp.exp(log_std) * noise[t]
            if opponent_params is None:
                a_o = genopt.action_at(table, genopt_length, t).reshape(T, A)
            else:
                a_o = self.actor.apply(opponent_params, obs[opp_idx])[0]
            action = ego_seats.T @ jnp.clip(a_e, -1.0, 1.0) + opp_seats.T @ jnp.clip(a_o, -1, 1)
            prev = state
            state, obs, reward, done, info = env.step(k, state, action)
            r_ego = (reward[ego_idx] * w).sum() / w.sum()
            point = jnp.where(live, sur.step_value(prev, state, reward, ego_mask), 0.0)
            sur_sum = sur_sum + point
            ret_sum = ret_sum + jnp.where(live, r_ego, 0.0)
            outcome = jnp.where(live & done, info["outcome"], outcome)
            steps = steps + live.astype(jnp.int32)
            return (state, obs, live & ~done, sur_sum, ret_sum, outcome, steps), None

        if self.remat:
            body = jax.checkpoint(body)
        zero = jnp.zeros((), jnp.float32)
        init = (state, obs, jnp.ones((), bool), zero, zero, zero, jnp.zeros((), jnp.int32))
        xs = (jnp.arange(H, dtype=jnp.int32), jax.random.split(k_step, H))
        (_, _, _, sur_sum, ret_sum, outcome, steps), _ = jax.lax.scan(body, init, xs)
        surrogate = sur.scale * sur_sum
        objective = surrogate if self.objective == "surrogate" else ret_sum
        return Episode(objective, surrogate, ret_sum, outcome, steps)

    # Batches of scenarios -----------------------------------------------------------
    def evaluate(self, ego_params, scenarios: Scenarios, key, opponent_params=None) -> Episode:
        """One episode per scenario (batch ``[M]``); every scenario plays its GenOpt
        table (its opponent gene is ignored) unless ``opponent_params`` (``[M, ...]``,
        one actor per scenario) is given."""
        keys = jax.random.split(key, scenarios.num)
        opp_axis = None if opponent_params is None else 0

        def one(psi, act, hold, length, k, opp):
            return self.episode(ego_params, psi, act, hold, length, k, opp)

        return jax.vmap(one, (0, 0, 0, 0, 0, opp_axis))(
            scenarios.psi,
            scenarios.genopt_action,
            scenarios.genopt_hold,
            scenarios.genopt_length,
            keys,
            opponent_params,
        )

    def value_and_grad(
        self, ego_params, scenarios: Scenarios, key, opponent_params=None
    ) -> tuple[Episode, Grads]:
        """Every scenario's episode and the gradient of its own ``objective`` with
        respect to its ``psi`` (continuous genes; discrete ones get 0) and GenOpt
        actions. Gradients are per scenario (the sum over the batch is
        differentiated; scenarios are independent)."""

        def total(psi, act):
            ep = self.evaluate(
                ego_params, scenarios.replace(psi=psi, genopt_action=act), key, opponent_params
            )
            return ep.objective.sum(), ep

        (_, ep), (g_psi, g_act) = jax.value_and_grad(total, (0, 1), has_aux=True)(
            scenarios.psi, scenarios.genopt_action
        )
        g_psi = jnp.where(jnp.asarray(self.spec.psi_discrete), 0.0, g_psi)
        return ep, Grads(g_psi, g_act)


# -- projection and search -------------------------------------------------------------


def project(scenarios: Scenarios, spec: GenomeSpec, start_psi=None) -> Scenarios:
    """Back into the genome's ranges: continuous ``psi`` genes clipped into their
    range, discrete genes set to ``start_psi``'s (they never move; default: their
    own value, rounded and clipped), GenOpt actions clipped into [-1, 1]."""
    low = jnp.asarray(spec.psi_low, jnp.float32)
    high = jnp.asarray(spec.psi_high, jnp.float32)
    disc = jnp.asarray(spec.psi_discrete, bool)
    ref = scenarios.psi if start_psi is None else start_psi
    psi = jnp.where(disc, jnp.clip(jnp.round(ref), low, high), jnp.clip(scenarios.psi, low, high))
    return scenarios.replace(psi=psi, genopt_action=jnp.clip(scenarios.genopt_action, -1.0, 1.0))


class SearchResult(NamedTuple):
    """A gradient search over a batch of ``K`` scenarios for ``S`` steps."""

    scenarios: Scenarios
    """The scenarios after the last step (projected)."""
    best: Scenarios
    """Per chain, the scenario evaluated with the best loss (losses first for
    ``goal="lose"``)."""
    best_episode: Episode
    """Its episode."""
    trace: Episode
    """``[S + 1, K]``: the episode of every evaluated iterate, the start first
    (step ``s`` evaluates the scenario after ``s`` updates)."""
    trace_psi: jax.Array
    """``[S + 1, K, psi_dim]``: the iterates' ``psi``."""
    trace_action: jax.Array
    """``[S + 1, K, L_max, action_dim]``: the iterates' GenOpt actions."""


def _search_loss(objective, outcome, goal):
    """Per-chain loss that the steps minimise, and the rank used to keep the best."""
    if goal == "lose":
        return objective, objective + 1e6 * (outcome >= 0)  # lost first, then lowest
    err = (objective - goal) ** 2
    return err, err


@functools.partial(jax.jit, static_argnames=("game", "steps", "goal", "move_psi", "move_genopt"))
def search(
    game: DiffGame,
    ego_params,
    start: Scenarios,
    key,
    steps: int,
    lr: float = 0.05,
    goal: str | float = "lose",
    move_psi: bool = True,
    move_genopt: bool = True,
    opponent_params=None,
) -> SearchResult:
    """Projected gradient search from ``start`` (``[K]`` scenarios, GenOpt opponents).

    ``goal="lose"``: descend the ego's objective (adversarial scenarios). A float:
    descend ``(objective - goal)^2`` (scenarios of a chosen difficulty; the
    objective's scale is the surrogate's, e.g. about -1 to 1 for Pong and Volley).
    Adam (``lr``) on range-normalised coordinates: each continuous ``psi`` gene
    divided by its range width, GenOpt actions as they are (range width 2); after
    each step :func:`project`. Discrete genes, holds and lengths never move. Each
    step is one forward and backward pass of every chain's episode (``steps + 1``
    rollouts a chain in all, the last iterate evaluated too). All episodes use
    ``key`` (fixed noise, if any). Jitted (``game``, ``steps``, ``goal``, ``move_*``
    static)."""
    spec = game.genome_spec
    width = jnp.asarray(spec.psi_high, jnp.float32) - jnp.asarray(spec.psi_low, jnp.float32)
    width = jnp.where(width > 0, width, 1.0)
    cont = ~jnp.asarray(spec.psi_discrete, bool)
    start = project(start, spec)
    tx = optax.adam(lr)

    def to_x(sc):
        return (sc.psi / width, sc.genopt_action)

    def from_x(x):
        return project(start.replace(psi=x[0] * width, genopt_action=x[1]), spec, start.psi)

    def loss_grad(x):
        sc = from_x(x)
        ep, g = game.value_and_grad(ego_params, sc, key, opponent_params)
        loss, rank = _search_loss(ep.objective, ep.outcome, goal)
        d = jnp.ones_like(ep.objective) if goal == "lose" else 2.0 * (ep.objective - goal)
        g_psi = d[..., None] * g.psi * width * cont if move_psi else jnp.zeros_like(g.psi)
        g_act = d[..., None, None] * g.genopt_action
        g_act = g_act if move_genopt else jnp.zeros_like(g_act)
        return ep, rank, (g_psi, g_act), sc

    def step(carry, _):
        x, opt, best, best_ep, best_rank = carry
        ep, rank, g, sc = loss_grad(x)
        better = rank < best_rank
        best = _where(better, sc, best)
        best_ep = _where(better, ep, best_ep)
        best_rank = jnp.where(better, rank, best_rank)
        upd, opt = tx.update(g, opt)
        x = optax.apply_updates(x, upd)
        x = to_x(from_x(x))
        return (x, opt, best, best_ep, best_rank), (ep, sc.psi, sc.genopt_action)

    x0 = to_x(start)
    shapes = jax.eval_shape(lambda: game.evaluate(ego_params, start, key, opponent_params))
    ep0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    carry = (x0, tx.init(x0), start, ep0, jnp.full(ep0.objective.shape, jnp.inf))
    (x, _, best, best_ep, best_rank), trace = jax.lax.scan(step, carry, None, length=steps)
    final = from_x(x)
    ep_last = game.evaluate(ego_params, final, key, opponent_params)
    _, rank_last = _search_loss(ep_last.objective, ep_last.outcome, goal)
    better = rank_last < best_rank
    best = _where(better, final, best)
    best_ep = _where(better, ep_last, best_ep)
    last = (ep_last, final.psi, final.genopt_action)
    trace = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), trace, last)
    return SearchResult(final, best, best_ep, *trace)


def _where(mask, a, b):
    def sel(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y)

    return jax.tree.map(sel, a, b)


def refine_genopt(
    game: DiffGame, ego_params, scenarios: Scenarios, key, steps: int, lr: float
) -> Scenarios:
    """``steps`` projected Adam steps on every scenario's GenOpt actions toward an
    ego loss on the scenario's own ``psi`` (which does not move); holds, lengths,
    opponent genes unchanged. What ``--genopt-grad-steps`` does to the curriculum
    each epoch. Returns the last iterate (not the best: no extra rollout)."""
    if steps <= 0:
        return scenarios
    spec = game.genome_spec
    start = project(scenarios, spec)
    tx = optax.adam(lr)

    def step(carry, _):
        act, opt = carry
        sc = start.replace(genopt_action=act)
        _, g = game.value_and_grad(ego_params, sc, key)
        upd, opt = tx.update(g.genopt_action, opt)
        act = jnp.clip(optax.apply_updates(act, upd), -1.0, 1.0)
        return (act, opt), None

    act0 = start.genopt_action
    (act, _), _ = jax.lax.scan(step, (act0, tx.init(act0)), None, length=steps)
    return scenarios.replace(genopt_action=act)


__all__ = [
    "DENSE_WEIGHT",
    "SURROGATES",
    "DiffGame",
    "Episode",
    "Grads",
    "SearchResult",
    "Surrogate",
    "differentiable_games",
    "project",
    "refine_genopt",
    "search",
]

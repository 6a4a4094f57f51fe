"""PSRO (Lanctot et al. 2017; OpenSpiel's psro_v2): training opponents drawn from
the Nash mixture of the meta-game over the opponent library.

- **Payoff matrix** ``M [capacity, capacity]`` over library *slots*, for the
  symmetric zero-sum game: ``M[j, i] = -M[i, j]``, ``M[i, i] = 0``, entries against
  empty slots 0. After each epoch every checkpoint the epoch added (one at the
  default schedule, the slot ``(added - 1) % capacity``; several, oldest first,
  with ``--checkpoint-steps``) plays every filled slot on
  ``match_times`` random ``psi`` each, its seat alternating game by game through
  the role gene (so each side equally often for an even ``match_times``); the
  entry is the mean ego outcome (win - loss). Its row and column are overwritten
  (with a full ring the slot's old checkpoint is gone). Both sides play their
  actor's mean action (deterministic, as the round-robin evaluation does).
- **Evaluation cost grows with the filled library, not the capacity.** The library
  fills slots ``0 .. size - 1`` in order, so the games are played in calls over
  consecutive slots (``n * match_times`` games for ``n`` slots, one
  :func:`gemsjax.acting.play` call each), from slot 0 on, until the last filled slot
  is played. A call's size is one of ``eval_chunk * 2**i`` slots up to
  ``eval_max_chunk``: each level, largest first, plays while the slots left number
  at least its size, and the smallest covers what remains, so a library of ``size``
  slots takes ``floor(size / eval_max_chunk)`` calls of the largest size, at most
  one of each size between and two of the smallest (with ``eval_max_chunk ==
  eval_chunk``, ``ceil(size / eval_chunk)`` calls of one size). Fewer, wider calls
  play the same games in fewer sequential episodes and wider batches (21% less time
  for a 700-slot row on an H200, docs/performance.md). (Vmapped over seeds, each
  size's loop runs until every seed is done; finished seeds' rows are left as they
  are.) A call that would pass the capacity is shifted back to end at the last slot
  (its first slots are played twice; the later result is kept). Within a call the
  opponent of game ``(j, k)`` is slot ``j``'s actor, applied with a vmap over the
  call's stacked parameters (no per-game copy). Games against empty slots of the
  last call and against itself are played (static shapes) but not used. The ``psi``
  of game ``(j, k)`` is the same for any call sizes (drawn for the whole capacity,
  then sliced); call 0 plays with the evaluation key itself, call ``c > 0`` with
  ``fold_in(key, c)``. That matters only for games whose reset or step draws from
  its key (SimpleAdversary's goal landmark): there a call past the first draws
  differently from one call over all slots (same distribution); call 0, and so a
  library within one call, gives exactly the games of one all-slot call (JAX's
  default partitionable threefry: ``split(key, n)[i]`` does not depend on ``n``).
- **Meta-solver**: regret matching+ on the masked matrix (``psro_solver_iters``
  iterations in ``lax.scan``), returning the linearly weighted average strategy.
  By symmetry of the game both players' iterates coincide, so one population's
  regrets suffice. Unfilled slots have probability 0.
- **Curriculum**: opponents drawn from the mixture, ``psi`` uniform (GenOpt never).
- **Extra steps**: each evaluation game used (``match_times`` per filled slot other
  than the row's own checkpoint) counts as ``env.spec.max_steps`` steps, what ``play``
  runs per game (an upper bound of the game's real length); the padding games of
  a chunk (empty slots, itself, the overlap of a shifted last chunk) are not
  counted. Cumulative, int32.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from gemsjax import acting, genome
from gemsjax.curricula.base import Context, Curriculum, register


@struct.dataclass
class PSROState:
    payoff: jax.Array  # float32 [C, C]
    mixture: jax.Array  # float32 [C]: the meta-Nash over slots
    current: genome.Scenarios  # [M]
    eval_games: jax.Array  # int32: evaluation games so far (steps = games x max_steps
    # would pass int32 within a paper-length run: 700 generations of Pong reach 2.2e9)
    added: jax.Array  # int32: the library's ``added`` when the matrix was last updated


def solve_nash(payoff, mask, iters: int) -> jax.Array:
    """Nash mixture ``[N]`` of the symmetric zero-sum game ``payoff`` (antisymmetric)
    restricted to the strategies in ``mask``: regret matching+ for ``iters``
    iterations, linearly weighted average. Unmasked entries get 0."""
    mask = jnp.asarray(mask, bool)
    a = jnp.where(mask[:, None] & mask[None, :], jnp.asarray(payoff, jnp.float32), 0.0)
    w = mask.astype(jnp.float32)
    uniform = w / jnp.maximum(w.sum(), 1.0)

    def strategy(regret):
        total = regret.sum()
        return jnp.where(total > 0.0, regret / jnp.where(total > 0.0, total, 1.0), uniform)

    def body(carry, t):
        regret, avg = carry
        x = strategy(regret)
        u = a @ x
        regret = jnp.maximum(regret + (u - x @ u) * w, 0.0)
        return (regret, avg + t * x), None

    init = (jnp.zeros_like(w), jnp.zeros_like(w))
    steps = jnp.arange(1, iters + 1, dtype=jnp.float32)
    (_, avg), _ = jax.lax.scan(body, init, steps)
    return avg / jnp.maximum(avg.sum(), 1e-30)


def sample_opponents(key, mixture, num: int) -> jax.Array:
    """int32 ``[num]`` 1-based opponent genes drawn from ``mixture`` over slots."""
    logits = jnp.where(mixture > 0.0, jnp.log(jnp.where(mixture > 0.0, mixture, 1.0)), -jnp.inf)
    return (jax.random.categorical(key, logits, shape=(num,)) + 1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class PSRO(Curriculum):
    spec: genome.GenomeSpec
    env: Any
    actor: Any
    num_scenarios: int
    match_times: int
    solver_iters: int
    eval_chunk: int = 16
    """Library slots of the smallest evaluation call (``eval_chunk * match_times``
    games)."""
    eval_max_chunk: int | None = None
    """Library slots of the largest evaluation call (calls of ``eval_chunk * 2**i``
    slots up to it); None: ``eval_chunk`` (calls of one size)."""

    def call_sizes(self, capacity: int) -> tuple[int, ...]:
        """The slots of each call size, smallest first: ``eval_chunk * 2**i`` up to
        ``eval_max_chunk``, none wider than the library."""
        sizes = [min(self.eval_chunk, capacity)]
        top = min(max(self.eval_max_chunk or 0, sizes[0]), capacity)
        while sizes[-1] < top:
            sizes.append(min(2 * sizes[-1], top))
        return tuple(sizes)

    def match_psi(self, key, capacity: int) -> jax.Array:
        """``[capacity * match_times, psi_dim]`` random ``psi``, game ``j * K + k``
        against slot ``j``; the ego's seat alternates with ``k``."""
        es, k = self.env.spec, self.match_times
        psi = es.sample_psi(key, (capacity, k))
        if es.role_gene >= 0:
            side = (jnp.arange(k) % 2).astype(jnp.float32)
            psi = psi.at[..., es.role_gene].set(es.psi_low[es.role_gene] + side)
        return psi.reshape(capacity * k, es.psi_dim)

    def calls(self, size: int, capacity: int) -> list[tuple[int, int]]:
        """``(first slot, slots)`` of each call :meth:`payoff_row` makes for a
        library of ``capacity`` slots with ``size`` filled, in order (the rule of
        its loops, in Python: for planning and benchmarks)."""
        sizes, out, first = self.call_sizes(capacity), [], 0
        for level in range(len(sizes) - 1, -1, -1):
            n = sizes[level]
            while (size - first >= n) if level else (size - first > 0):
                out.append((min(first, capacity - n), n))
                first += n
        return out

    def payoff_row(self, key, library, slot):
        """Mean outcome ``[capacity]`` of the checkpoint in ``slot`` against every
        filled slot, in calls of the sizes of :meth:`call_sizes` (module
        docstring); entries of slots past the last call are 0."""
        cap, k = library.capacity, self.match_times
        sizes = self.call_sizes(cap)
        k_psi, k_play = jax.random.split(key)
        psi = self.match_psi(k_psi, cap).reshape(cap, k, -1)
        ego = acting.actor_policy(self.actor, jax.tree.map(lambda b: b[slot], library.params))

        def play_call(n, c, first, row):
            start = jnp.minimum(first, cap - n)  # a call past the capacity: shifted back

            def take(x):  # slots start .. start + n - 1
                return jax.lax.dynamic_slice_in_dim(x, start, n)

            per_slot = acting.batched_actor_policy(self.actor, jax.tree.map(take, library.params))

            def opponent(obs, t, key):  # obs [n*K, ..., D]: game j*K+k meets slot start+j
                act = per_slot(obs.reshape((n, k) + obs.shape[1:]), t, key)
                return act.reshape(obs.shape[:-1] + act.shape[-1:])

            games = take(psi).reshape(n * k, -1)
            k_c = jax.lax.select(c == 0, k_play, jax.random.fold_in(k_play, c))
            result = acting.play(self.env, ego, opponent, games, k_c)
            out = result.outcome.reshape(n, k).mean(-1)
            return c + 1, first + n, jax.lax.dynamic_update_slice_in_dim(row, out, start, 0)

        carry = (jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros((cap,), jnp.float32))
        for level, n in reversed(list(enumerate(sizes))):
            # the largest sizes while the slots left fill them; the smallest: the rest
            enough = (lambda left, n=n: left >= n) if level else (lambda left: left > 0)
            carry = jax.lax.while_loop(
                lambda carry, enough=enough: enough(library.size - carry[1]),
                lambda carry, n=n: play_call(n, *carry),
                carry,
            )
        return carry[2]

    def _draw(self, key, mixture, library):
        k_sc, k_opp = jax.random.split(key)
        sc = genome.random_scenarios(k_sc, self.spec, self.num_scenarios, library.size, False)
        return sc.replace(opponent=sample_opponents(k_opp, mixture, self.num_scenarios))

    def init(self, key, library):
        cap = library.capacity
        filled = jnp.arange(cap) < library.size
        mixture = filled / filled.sum()
        return PSROState(
            payoff=jnp.zeros((cap, cap), jnp.float32),
            mixture=mixture.astype(jnp.float32),
            current=self._draw(key, mixture, library),
            eval_games=jnp.zeros((), jnp.int32),
            added=jnp.asarray(library.added, jnp.int32),
        )

    def scenarios(self, state):
        return state.current

    def update(self, key, state, results):
        lib = results.library
        cap = lib.capacity
        k_eval, k_draw = jax.random.split(key)
        newest = lib.added - 1

        def add_row(t, carry):  # checkpoint t (0-based) against every other filled slot
            payoff, games = carry
            slot = t % cap
            others = (jnp.arange(cap) < lib.size) & (jnp.arange(cap) != slot)
            k_row = jax.lax.select(t == newest, k_eval, jax.random.fold_in(k_eval, t))
            row = jnp.where(others, self.payoff_row(k_row, lib, slot), 0.0)
            payoff = payoff.at[slot, :].set(row).at[:, slot].set(-row)
            return payoff, games + others.sum().astype(jnp.int32) * self.match_times

        # A ring keeps only the last ``cap`` of them: older rows would be overwritten.
        first = jnp.maximum(state.added, lib.added - cap)
        payoff, games = jax.lax.fori_loop(
            first, lib.added, add_row, (state.payoff, jnp.zeros((), jnp.int32))
        )
        mixture = solve_nash(payoff, jnp.arange(cap) < lib.size, self.solver_iters)
        return PSROState(
            payoff=payoff,
            mixture=mixture,
            current=self._draw(k_draw, mixture, lib),
            eval_games=state.eval_games + games,
            added=jnp.asarray(lib.added, jnp.int32),
        )

    def extra_steps(self, state):
        return state.eval_games.astype(jnp.float32) * self.env.spec.max_steps


@dataclasses.dataclass(frozen=True)
class PSROConfig:
    """PSRO's options (paper Table 9, appendix D)."""

    match_times: int | None = None
    """Games per payoff-matrix entry; None: the game's (Table 9: 30; 10 for ACM and
    Ant; ``TrainDefaults.psro_match_times``)."""
    solver_iters: int = 2000
    """Iterations of the meta-solver (regret matching+, average strategy)."""
    eval_chunk: int | None = None
    """Library slots of the smallest evaluation call (chunk x match_times games at
    once); the calls stop after the last filled slot, so the evaluation cost grows
    with the filled library, in steps of this many slots. None: 16 on a CPU, where
    the games are compute-bound, 64 on an accelerator (docs/performance.md); fixed
    when the run is made."""
    eval_max_chunk: int | None = None
    """Library slots of the widest evaluation call: the filled library is played in
    calls of chunk x 2**i slots up to this many, the widest first (the same games
    in fewer sequential calls, module docstring). None: ``eval_chunk`` on a CPU
    (wider calls were no faster there), 1024 on an accelerator (a 700-slot row of
    10 Pong seeds 21% faster on an H200, docs/performance.md)."""

    def resolved(self, env, num_scenarios: int, backend: str) -> PSROConfig:
        del num_scenarios
        chunk = self.eval_chunk if self.eval_chunk is not None else (16 if backend == "cpu" else 64)
        match = self.match_times or env.defaults.psro_match_times
        widest = self.eval_max_chunk or (chunk if backend == "cpu" else 1024)
        widest = max(widest, chunk)
        return dataclasses.replace(self, match_times=match, eval_chunk=chunk, eval_max_chunk=widest)

    def check(self) -> None:
        if self.match_times is not None and self.match_times < 1:
            raise ValueError("psro option match_times must be >= 1")
        if self.solver_iters < 1:
            raise ValueError("psro option solver_iters must be >= 1")
        if self.eval_chunk is not None and self.eval_chunk < 1:
            raise ValueError("psro option eval_chunk must be >= 1")
        if self.eval_max_chunk is not None and self.eval_max_chunk < 1:
            raise ValueError("psro option eval_max_chunk must be >= 1")


@register(
    "psro",
    PSROConfig,
    summary="PSRO: payoff matrix between checkpoints, regret-matching Nash mixture",
)
def build(config: PSROConfig, ctx: Context) -> PSRO:
    return PSRO(
        ctx.genome,
        ctx.env,
        ctx.actor,
        ctx.num_scenarios,
        config.match_times,
        config.solver_iters,
        config.eval_chunk,
        config.eval_max_chunk,
    )

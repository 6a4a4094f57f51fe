"""MAESTRO (Samvelyan et al. 2023, "MAESTRO: Open-Ended Environment Design for
Multi-Agent Reinforcement Learning", ICLR): a regret-prioritised level buffer per
co-player, co-players drawn by the regret their buffers hold, robust PLR over each
buffer. The same level-replay machinery makes the ``gems_nogenetic`` ablation.

**Co-players and buffers** (MAESTRO Sec. 4, Fig. 1). The co-player population is
the opponent library; every library slot ``k`` owns a buffer ``Lambda(k)`` of
``buffer`` levels (GEMS paper Table 9, "curriculum buffer size": 1000). A MAESTRO
level is an environment ``psi`` only: the co-player is the buffer it sits in, and
the GenOpt opponent is not part of the method. Each entry holds ``psi``, its score
(the regret it last earned against that co-player), the draw count when it was
last drawn (PLR's ``C_i``) and a valid flag. A level played against co-player
``k`` enters ``Lambda(k)`` only; the buffers never exchange levels.

**Each epoch**, for each of its ``M`` scenarios (all drawn at the same count ``c``;
PLR's episode counter advances by ``M`` an epoch):

1. *Co-player* (MAESTRO's co-player prioritisation), over the filled slots::

       P_B(k) = (1 - lambda) * P_R(k) + lambda * P_C(k)

   ``P_R``: PLR's rank prioritisation (temperature ``coplayer_temperature``) of
   ``max_{theta in Lambda(k)} score`` over the slots whose buffer holds a level
   (uniform over the filled slots while none does); ``P_C``: co-player staleness,
   ``∝ c - C_k`` with ``C_k`` the count when slot ``k`` was last drawn (or when
   its checkpoint entered the library), uniform when every age is 0. ``lambda`` is
   the co-player exploration coefficient (Table 9: 0.1). See *Readings of the
   co-player rule* below for the alternative the options give.
2. *Replay decision* (robust PLR, Jiang et al. 2021, Algorithm 1): once the chosen
   co-player's buffer is at least ``min_fill`` full, replay with probability
   ``replay_prob`` a level drawn from it by
   :func:`gemsjax.curricula.plr.replay_distribution` (rank ``beta``, staleness
   ``rho``, within that buffer only); otherwise a new uniformly random ``psi``.
3. *Gradients* (robust PLR's ``PLR⊥``): a new level is played and scored but
   makes no gradient step, :meth:`LevelReplay.learn_weight` is 0 for it and 1 for
   a replayed level (``train_new_levels=True`` trains on both).

**Update** with the epoch's regrets: a replayed entry's score becomes the regret it
just earned (the mean when drawn several times); then each buffer keeps the best
``buffer`` of its entries and of the new levels played against its co-player
(empty entries go first, the lowest score next; a tie keeps the old entry).
Every checkpoint the epoch added (one at the default schedule; several with
``--checkpoint-steps``) is a new co-player: its staleness clock starts at the
count of the epoch that trained it, and where the library ring overwrote slot
``k`` with it, ``Lambda(k)`` is emptied (its scores were earned against the
checkpoint that left).

**Readings of the co-player rule.** The default ``P_B`` applies PLR's own
score-plus-staleness mixture to co-players, the reading that MAESTRO's co-player
prioritisation mirrors its level prioritisation. Another summary of MAESTRO takes
the highest-regret co-player with probability ``1 - lambda`` and a uniform one with
``lambda``; that is ``coplayer_prioritisation="max"``,
``coplayer_exploration="uniform"``, kept so runs can compare the two. That summary
also leaves out robust PLR's rule that newly sampled levels make no gradient
update, which MAESTRO inherits (step 3).

**Memory** per seed: ``library_capacity x buffer x (4 psi_dim + 9)`` bytes
(``psi`` float32, score, count, flag), e.g. 256 x 1000 levels: Pong 6.4 MB, Volley
5.4 MB, SimpleAdversary 13.6 MB, ACM 17.7 MB, Ant 3.3 MB. Storing ``psi`` alone
(not whole genomes, 152-588 bytes each) keeps the paper's 1000 per co-player.

**gems_nogenetic** (GEMS paper 5.3: "scenarios individually selected from a replay
buffer, new scenarios added through random search") uses one buffer of
``buffer`` whole genomes (opponent gene, GenOpt table, ``psi``) instead of the
per-co-player buffers: its opponent is a gene of the scenario, chosen by level
replay with the rest of it, and the GenOpt opponent (gene 0) belongs to no library
slot. New scenarios are uniformly random genomes, GenOpt allowed; the replay
decision, the PLR distribution and the no-gradient rule for new levels are
MAESTRO's. When the ring overwrites a slot, entries with that opponent gene are
dropped.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from gemsjax import genome
from gemsjax import library as lib_ops
from gemsjax.curricula import plr
from gemsjax.curricula.base import Context, Curriculum, register

COPLAYER_PRIORITISATION = ("rank", "max")
COPLAYER_EXPLORATION = ("staleness", "uniform")


@struct.dataclass
class LevelBuffers:
    """``K`` level buffers of ``B`` entries each (MAESTRO: ``K`` = library
    capacity, levels are ``psi [K, B, psi_dim]``; gems_nogenetic: ``K = 1``,
    levels are whole :class:`~gemsjax.genome.Scenarios` ``[1, B]``)."""

    levels: Any  # every leaf [K, B, ...]
    score: jax.Array  # float32 [K, B]: regret last earned
    last_sampled: jax.Array  # int32 [K, B]: draw count when last drawn (PLR's C_i)
    valid: jax.Array  # bool [K, B]: the entry holds a level


@struct.dataclass
class LevelReplayState:
    buffers: LevelBuffers
    coplayer_last: jax.Array  # int32 [K]: count when slot k was last drawn or entered
    current: genome.Scenarios  # [M]: this epoch's scenarios
    replayed: jax.Array  # int32 [M]: entry replayed in its buffer, -1 for a new level
    drawn_at: jax.Array  # int32: the count at which ``current`` was drawn
    count: jax.Array  # int32: levels drawn so far (PLR's c)
    added: jax.Array  # int32: the library's ``added`` at the last update


def _rows(mask, x):
    """``mask [M]`` broadcast against ``x [M, ...]``."""
    return mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))


@dataclasses.dataclass(frozen=True)
class LevelReplay(Curriculum):
    spec: genome.GenomeSpec
    num_scenarios: int
    buffer_size: int
    """Entries per buffer (per co-player for MAESTRO)."""
    exploration: float
    """lambda: weight of the exploration term of the co-player distribution."""
    replay_prob: float
    temperature: float
    staleness: float
    min_fill: float = 0.5
    """Share of a buffer that must hold levels before it is replayed from."""
    coplayer: bool = True
    """MAESTRO's per-co-player buffers and co-player step; False: one buffer of
    whole genomes, the opponent one more gene of the level (gems_nogenetic)."""
    coplayer_prioritisation: str = "rank"
    coplayer_exploration: str = "staleness"
    coplayer_temperature: float = 0.3
    train_new_levels: bool = False
    """Train on new levels too (False: robust PLR, only replayed levels train)."""
    allow_genopt: bool = False
    """New random levels may have the GenOpt opponent (gems_nogenetic)."""

    # -- pieces (public for tests) ---------------------------------------------------
    @property
    def min_entries(self) -> int:
        """Valid entries a buffer needs before it is replayed from (at least 1)."""
        return max(1, math.ceil(self.min_fill * self.buffer_size - 1e-9))

    def num_buffers(self, library_capacity: int) -> int:
        return library_capacity if self.coplayer else 1

    def empty_buffers(self, num_buffers: int) -> LevelBuffers:
        k, b, spec = num_buffers, self.buffer_size, self.spec
        low = jnp.asarray(spec.psi_low, jnp.float32)
        if self.coplayer:
            levels = jnp.broadcast_to(low, (k, b, spec.psi_dim))
        else:  # valid genomes, never played (valid is False)
            levels = genome.Scenarios(
                opponent=jnp.ones((k, b), jnp.int32),
                genopt_hold=jnp.ones((k, b, spec.l_max), jnp.int32),
                genopt_action=jnp.zeros((k, b, spec.l_max, spec.action_dim), jnp.float32),
                genopt_length=jnp.ones((k, b), jnp.int32),
                psi=jnp.broadcast_to(low, (k, b, spec.psi_dim)),
            )
        return LevelBuffers(
            levels=levels,
            score=jnp.zeros((k, b), jnp.float32),
            last_sampled=jnp.zeros((k, b), jnp.int32),
            valid=jnp.zeros((k, b), bool),
        )

    def level_of(self, scenarios: genome.Scenarios):
        """What a buffer stores of each scenario: ``psi`` (MAESTRO) or all of it."""
        return scenarios.psi if self.coplayer else scenarios

    def buffer_of(self, scenarios: genome.Scenarios, num_buffers: int) -> jax.Array:
        """int32 ``[M]``: the buffer each scenario belongs to (slot ``i_pi - 1``)."""
        if self.coplayer:
            return jnp.clip(scenarios.opponent - 1, 0, num_buffers - 1)
        return jnp.zeros_like(scenarios.opponent)

    def coplayer_distribution(self, buffers: LevelBuffers, coplayer_last, library_size, now):
        """``P_B`` ``[K]`` over the library slots (slot ``k`` is opponent gene
        ``k + 1``); 0 on the unfilled ones."""
        k = buffers.score.shape[0]
        filled = jnp.arange(k) < library_size
        uniform = filled.astype(jnp.float32) / jnp.maximum(filled.sum(), 1)
        best = jnp.max(jnp.where(buffers.valid, buffers.score, -jnp.inf), axis=-1)
        has = buffers.valid.any(-1) & filled
        if self.coplayer_prioritisation == "rank":
            p_regret = plr.rank_weights(best, has, self.coplayer_temperature)
        else:  # "max": all on the highest (the lowest slot among equals)
            top = jnp.argmax(jnp.where(has, best, -jnp.inf))
            p_regret = (jnp.arange(k) == top).astype(jnp.float32)
        p_regret = jnp.where(has.any(), p_regret, uniform)
        if self.coplayer_exploration == "staleness":
            p_explore = plr.staleness_weights(coplayer_last, filled, now)
        else:
            p_explore = uniform
        return (1.0 - self.exploration) * p_regret + self.exploration * p_explore

    def level_distribution(self, buffers: LevelBuffers, now) -> jax.Array:
        """PLR's replay distribution ``[K, B]`` within each buffer."""
        return jax.vmap(plr.replay_distribution, (0, 0, 0, None, None, None))(
            buffers.score,
            buffers.last_sampled,
            buffers.valid,
            now,
            self.temperature,
            self.staleness,
        )

    def replayable(self, buffers: LevelBuffers) -> jax.Array:
        """bool ``[K]``: buffers full enough to replay from."""
        return buffers.valid.sum(-1) >= self.min_entries

    def draw(self, key, buffers: LevelBuffers, coplayer_last, count, library):
        """This epoch's scenarios; returns ``(scenarios, replayed, buffers,
        coplayer_last)`` with the draw counts of the replayed entries and of the
        drawn co-players set to ``count``."""
        m = self.num_scenarios
        k = buffers.score.shape[0]
        k_cp, k_rep, k_idx, k_new = jax.random.split(key, 4)
        new = genome.random_scenarios(k_new, self.spec, m, library.size, self.allow_genopt)
        if self.coplayer:
            p_cp = self.coplayer_distribution(buffers, coplayer_last, library.size, count)
            slot = plr.sample(k_cp, p_cp, m)
            new = new.replace(opponent=slot + 1)
        else:
            slot = jnp.zeros((m,), jnp.int32)
        probs = self.level_distribution(buffers, count)[slot]  # [M, B]
        idx = plr.sample(k_idx, probs)
        replay = (jax.random.uniform(k_rep, (m,)) < self.replay_prob) & self.replayable(buffers)[
            slot
        ]
        old = jax.tree.map(lambda x: x[slot, idx], buffers.levels)
        if self.coplayer:
            scenarios = new.replace(psi=jnp.where(replay[:, None], old, new.psi))
        else:
            scenarios = jax.tree.map(lambda x, y: jnp.where(_rows(replay, x), x, y), old, new)
        replayed = jnp.where(replay, idx, -1)
        last = buffers.last_sampled.at[jnp.where(replay, slot, k), idx].set(count, mode="drop")
        if self.coplayer:
            coplayer_last = coplayer_last.at[slot].set(count)
        return scenarios, replayed, buffers.replace(last_sampled=last), coplayer_last

    def insert(self, buffers: LevelBuffers, slot, levels, replayed, regret, drawn_at, played=None):
        """Refresh the replayed entries' scores with ``regret`` (mean over repeats),
        then let each new level (``replayed == -1``) compete for a place in buffer
        ``slot`` only: every buffer keeps the best ``B`` of its entries and its new
        levels (old entries win ties). ``played`` (bool ``[M]``; None: all): the
        scenarios the generation played a step of; the others (a pool of envs
        reaches only some in a short generation, ``--epoch-steps``) earned no
        regret, so a replayed one keeps its score and a new one is not scored."""
        k, b = buffers.score.shape
        m = slot.shape[0]
        regret = jnp.asarray(regret, jnp.float32)
        regret = jnp.where(jnp.isfinite(regret), jnp.maximum(regret, 0.0), 0.0)
        is_rep = replayed >= 0
        if played is not None:
            is_rep = is_rep & played
        flat = jnp.where(is_rep, slot * b + replayed, k * b)
        total = jnp.zeros((k * b,), jnp.float32).at[flat].add(regret, mode="drop")
        times = jnp.zeros((k * b,), jnp.float32).at[flat].add(1.0, mode="drop")
        total, times = total.reshape(k, b), times.reshape(k, b)
        score = jnp.where(times > 0, total / jnp.maximum(times, 1.0), buffers.score)
        cand = (replayed < 0)[None, :] & (slot[None, :] == jnp.arange(k)[:, None])  # [K, M]
        if played is not None:
            cand = cand & played[None, :]
        key = jnp.concatenate(
            [jnp.where(buffers.valid, score, -jnp.inf), jnp.where(cand, regret[None, :], -jnp.inf)],
            axis=1,
        )
        keep = jnp.argsort(-key, axis=1, stable=True)[:, :b]  # [K, B]

        def merge(old, new):
            pool = jnp.concatenate([old, jnp.broadcast_to(new[None], (k,) + new.shape)], axis=1)
            return jnp.take_along_axis(pool, keep.reshape((k, b) + (1,) * (pool.ndim - 2)), axis=1)

        return LevelBuffers(
            levels=jax.tree.map(merge, buffers.levels, levels),
            score=merge(score, regret),
            last_sampled=merge(buffers.last_sampled, jnp.full((m,), drawn_at, jnp.int32)),
            valid=jnp.take_along_axis(jnp.concatenate([buffers.valid, cand], axis=1), keep, axis=1),
        )

    def retire(self, buffers: LevelBuffers, coplayer_last, library, entered_at, since=None):
        """After the checkpoints after the first ``since`` joined ``library`` (None:
        the newest alone): where one overwrote a slot, drop the levels scored
        against the checkpoint that left; start each new co-player's staleness
        clock at ``entered_at``."""
        since = library.added - 1 if since is None else since
        written, replaced = lib_ops.written_since(library, since)
        if self.coplayer:
            valid = buffers.valid & ~replaced[:, None]
            coplayer_last = jnp.where(written, entered_at, coplayer_last)
        else:
            gene = buffers.levels.opponent  # 0, GenOpt, belongs to no slot
            stale = (gene >= 1) & replaced[jnp.clip(gene - 1, 0, library.capacity - 1)]
            valid = buffers.valid & ~stale
        return buffers.replace(valid=valid), coplayer_last

    # -- the Curriculum interface ------------------------------------------------------
    def init(self, key, library):
        # What draw() gives from empty buffers (every co-player equally likely, every
        # level new), without tracing it: the trainer runs init outside jit.
        m = self.num_scenarios
        k = self.num_buffers(library.capacity)
        k_new, k_cp = jax.random.split(key)
        current = genome.random_scenarios(k_new, self.spec, m, library.size, self.allow_genopt)
        if self.coplayer:
            opp = genome.random_opponent(k_cp, (m,), library.size, False)
            current = current.replace(opponent=opp)
        zero = jnp.zeros((), jnp.int32)
        return LevelReplayState(
            buffers=self.empty_buffers(k),
            coplayer_last=jnp.zeros((k,), jnp.int32),
            current=current,
            replayed=jnp.full((m,), -1, jnp.int32),
            drawn_at=zero,
            count=zero + m,
            added=jnp.asarray(library.added, jnp.int32),
        )

    def scenarios(self, state):
        return state.current

    def learn_weight(self, state):
        """Robust PLR: 1 for a replayed level, 0 for a new one (it is played and
        scored, its regret decides whether it enters the buffer, but it makes no
        gradient step); all 1 with ``train_new_levels``."""
        if self.train_new_levels:
            return jnp.ones(state.replayed.shape, jnp.float32)
        return (state.replayed >= 0).astype(jnp.float32)

    def update(self, key, state, results):
        k = state.buffers.score.shape[0]
        slot = self.buffer_of(state.current, k)
        buffers = self.insert(
            state.buffers,
            slot,
            self.level_of(state.current),
            state.replayed,
            results.regret,
            state.drawn_at,
            None if results.steps is None else results.steps > 0,
        )
        lib = results.library
        buffers, coplayer_last = self.retire(
            buffers, state.coplayer_last, lib, state.drawn_at, state.added
        )
        current, replayed, buffers, coplayer_last = self.draw(
            key, buffers, coplayer_last, state.count, lib
        )
        return LevelReplayState(
            buffers=buffers,
            coplayer_last=coplayer_last,
            current=current,
            replayed=replayed,
            drawn_at=state.count,
            count=state.count + self.num_scenarios,
            added=jnp.asarray(lib.added, jnp.int32),
        )


@dataclasses.dataclass(frozen=True)
class LevelReplayConfig:
    """Level replay's options: MAESTRO's (Samvelyan et al. 2023; values of the GEMS
    paper's Table 9) and robust PLR's (Jiang et al. 2021); ``gems_nogenetic`` uses
    the same with one buffer of whole genomes and no co-player step."""

    exploration: float = 0.1
    """Co-player exploration coefficient lambda: weight of the exploration term in
    the co-player distribution (GEMS paper Table 9: 0.1, of {0.05, 0.1} tried)."""
    buffer: int = 1000
    """Level buffer capacity, per co-player for MAESTRO (GEMS paper Table 9,
    "curriculum buffer size": 1000, of {500, 1000} tried); the single buffer's
    for gems_nogenetic."""
    replay_prob: float = 0.5
    """Replay rate p: probability of replaying a buffered level instead of a new
    one (robust PLR, Jiang et al. 2021: 0.5)."""
    temperature: float = 0.3
    """Rank prioritisation temperature beta of the level distribution (robust PLR,
    Jiang et al. 2021: 0.3)."""
    staleness: float = 0.3
    """Staleness coefficient rho of the level distribution (robust PLR, Jiang et
    al. 2021: 0.3)."""
    min_fill: float = 0.5
    """Share of a buffer that must hold levels before it is replayed from (JaxUED's
    and minimax's PLR: half full)."""
    coplayer_prioritisation: str = "rank"
    """Regret term of the co-player distribution over each co-player's highest
    buffer score: "rank" (PLR's rank prioritisation, as MAESTRO prioritises
    co-players like levels) or "max" (all on the highest)."""
    coplayer_exploration: str = "staleness"
    """Exploration term of the co-player distribution, weighted by lambda:
    "staleness" (PLR's staleness over co-players, MAESTRO) or "uniform"."""
    coplayer_temperature: float = 0.3
    """Rank temperature of the co-player regret term (PLR's beta; MAESTRO gives
    no separate value, so the level distribution's 0.3)."""
    train_new_levels: bool = False
    """Train on newly sampled levels too (False: robust PLR's rule, adopted by
    MAESTRO: new levels are played and scored but make no gradient step)."""

    def check(self) -> None:
        for name, ok in (
            ("exploration", 0 <= self.exploration <= 1),
            ("buffer", self.buffer >= 1),
            ("replay_prob", 0 <= self.replay_prob <= 1),
            ("temperature", self.temperature > 0),
            ("staleness", 0 <= self.staleness <= 1),
            ("min_fill", 0 <= self.min_fill <= 1),
            ("coplayer_prioritisation", self.coplayer_prioritisation in COPLAYER_PRIORITISATION),
            ("coplayer_exploration", self.coplayer_exploration in COPLAYER_EXPLORATION),
            ("coplayer_temperature", self.coplayer_temperature > 0),
        ):
            if not ok:
                value = getattr(self, name)
                raise ValueError(f"level replay option {name} is out of range: {value!r}")


def level_replay(config: LevelReplayConfig, ctx: Context, coplayer: bool) -> LevelReplay:
    config.check()
    return LevelReplay(
        spec=ctx.genome,
        num_scenarios=ctx.num_scenarios,
        buffer_size=config.buffer,
        exploration=config.exploration if coplayer else 0.0,
        replay_prob=config.replay_prob,
        temperature=config.temperature,
        staleness=config.staleness,
        min_fill=config.min_fill,
        coplayer=coplayer,
        coplayer_prioritisation=config.coplayer_prioritisation,
        coplayer_exploration=config.coplayer_exploration,
        coplayer_temperature=config.coplayer_temperature,
        train_new_levels=config.train_new_levels,
        allow_genopt=not coplayer,
    )


@register(
    "maestro",
    LevelReplayConfig,
    summary="MAESTRO: a regret buffer of psi per co-player, co-players by regret and "
    "staleness, robust PLR (only replayed levels train)",
)
def build(config: LevelReplayConfig, ctx: Context) -> LevelReplay:
    return level_replay(config, ctx, coplayer=True)

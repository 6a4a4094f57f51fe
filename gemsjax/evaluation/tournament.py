"""The round robin between trained runs (paper 4.3 and 5.1) and the interim round
robins (paper 4.3, Figure 6): the games, and the statistics of what was played.

The games. All pairs play the same ``games`` scenarios: ``games / 2`` random ones
(:func:`gemsjax.evaluation.balanced_psi`), each played once from each side, so
every agent plays each side equally often and on the same starts. The ordered
pair (b, a) plays (a, b)'s scenarios with the role gene flipped (same keys). In a
game whose role swap is a mirror (``Env.role_swap_is_mirror``: all but ACM),
those are (a, b)'s games seen from the other side, so between deterministic
players "b vs a" is "a vs b" with the outcome negated and the returns swapped:
such a pair is played once and its mirror filled in (``mirror``), and the tables
are exact mirrors. In ACM, whose genes set the ego's start and the opponent's,
(b, a) plays other games, so both orders are played; so are pairs with the
random player, whose noise follows the seat.

The computation. The actors of all runs with one network shape are stacked into
one ``[A, ...]`` parameter pytree; one jitted call vmaps
:func:`gemsjax.evaluation.play` over a chunk of agent pairs (each pair's actors
gathered from the stack), every pair playing all its games; chunks hold at most
``max_games_per_call`` games and are padded to one shape (one compilation).
Scripted, random and zero-action reference players (``include_scripted``) ride in
the same call: a per-pair kind selects the actor's, the scripted, the random or the
zero action.

Challengers. ``challengers`` names runs that are compared against the others (the
field) and not among themselves, as the paper's ablation study compares "ablated
models against fully trained baselines" (5.3): only pairs of one challenger agent
and one field or reference agent are played, in both orders. A challenger's
"vs others" figures are then over the field's methods, and a field method's over
the challengers. The field's games among themselves are those of an ordinary
round robin of the field (same ``games`` and ``seed``, same scenarios).

The pair cache. With ``cache`` (a folder), every pair's games are written there
as they are played, one file per compiled call, each pair under a digest of what
decides its games (the game and its options, ``games``, ``seed``, ``deterministic``, which
side of the scenarios the pair plays, and each player: a trained actor by its
network and parameters, a reference by its kind). A later round robin with the
same cache loads those pairs instead of playing them: a killed round robin
resumes where it stopped, and one that adds runs to a finished study plays only
the new runs' pairs. The digest does not see the games' code: a cache belongs to
one version of the games (``CACHE_VERSION``); delete it after changing a game.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs_jax
from gemsjax import checkpoint as ckpt
from gemsjax import learners
from gemsjax.agent import load_snapshot_stack
from gemsjax.config import TrainConfig, make_env
from gemsjax.evaluation import matches
from gemsjax.evaluation.runs import Run, check_unique, load_runs

ACTOR, SCRIPTED, RANDOM, ZERO = 0, 1, 2, 3
"""Kinds of agent: a trained actor, the game's scripted player, uniform noise, the
player whose controls are all 0 (the zero-action ant; the No-OP of 5.3)."""
REFERENCES = {"scripted": SCRIPTED, "random": RANDOM, "zero": ZERO}
"""Labels of the reference agents that ``include_scripted`` adds."""
DEFAULT_MAX_GAMES_PER_CALL = 65_536
CACHE_VERSION = 1
"""Part of every cached pair's digest: raised when the games a pair plays change."""


# -- the round robin -------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AgentRef:
    """One player of the round robin: a seed of a run, or a reference player."""

    method: str
    kind: int  # ACTOR, SCRIPTED, RANDOM or ZERO
    seed: int | None = None  # the training seed (None for references)
    run: int | None = None  # index into RoundRobin.runs
    seed_index: int | None = None  # index into that run's seeds (load_agent's)
    group: int = 0  # network-shape group: which parameter stack
    member: int = 0  # index into that stack

    @property
    def name(self) -> str:
        return self.method if self.seed is None else f"{self.method}/seed{self.seed}"


def scenarios(spec, games: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, jax.Array]:
    """The games every pair plays: ``(psi, psi_mirrored, key)``. ``psi`` ``[games,
    psi_dim]`` holds ``games / 2`` random scenarios, game 2k with the ego on side 0
    and game 2k+1 the same scenario with the ego on side 1; ``psi_mirrored`` swaps
    the sides of every game; ``key`` is the ``play`` key of every pair."""
    if games < 2 or games % 2:
        raise ValueError(f"games must be even and >= 2 (each side equally often), got {games}")
    k_psi, k_play = jax.random.split(jax.random.PRNGKey(seed))
    psi = np.array(matches.balanced_psi(spec, k_psi, games))
    r = spec.role_gene % spec.psi_dim
    keep = np.arange(spec.psi_dim) != r
    psi[1::2, keep] = psi[0::2, keep]
    mirrored = psi.copy()
    mirrored[:, r] = spec.psi_low[r] + spec.psi_high[r] - psi[:, r]
    return psi, mirrored, k_play


def _actor(env_name: str, arch: tuple):
    return learners.actor_of_arch(arch, envs_jax.make(env_name).spec.act_dim)


def _mixed_policy(actor, params, kind, scripted, act_dim, deterministic) -> matches.Policy:
    """One pair's player: the actor, the scripted player, noise or zeros, chosen by
    ``kind``."""
    nn = matches.actor_policy(actor, params, deterministic)
    noise = matches.random_policy(act_dim)

    def policy(obs, t, key):
        a = nn(obs, t, key)
        s = scripted(obs, t, key) if scripted is not None else jnp.zeros_like(a)
        r = noise(obs, t, key)
        ref = jnp.where(kind == SCRIPTED, s, jnp.where(kind == RANDOM, r, jnp.zeros_like(a)))
        return jnp.where(kind == ACTOR, a, ref)

    return policy


@functools.lru_cache(maxsize=32)
def _match_fn(
    env_name: str, env_options: tuple, arch_e: tuple, arch_o: tuple, deterministic: bool
) -> Callable:
    env = make_env(TrainConfig(env=env_name, env_options=env_options))
    act_dim = env.spec.act_dim
    actor_e, actor_o = _actor(env_name, arch_e), _actor(env_name, arch_o)
    scripted = matches.scripted_policy(env) if env.has_scripted_player() else None

    def one_pair(pe, ke, po, ko, flip, psi, psi_m, key):
        ego = _mixed_policy(actor_e, pe, ke, scripted, act_dim, deterministic)
        opp = _mixed_policy(actor_o, po, ko, scripted, act_dim, deterministic)
        return matches.play(env, ego, opp, jnp.where(flip, psi_m, psi), key)

    def run(stack_e, idx_e, kind_e, stack_o, idx_o, kind_o, flip, psi, psi_m, key):
        pe = jax.tree.map(lambda x: x[idx_e], stack_e)
        po = jax.tree.map(lambda x: x[idx_o], stack_o)
        batched = jax.vmap(one_pair, in_axes=(0, 0, 0, 0, 0, None, None, None))
        return batched(pe, kind_e, po, kind_o, flip, psi, psi_m, key)

    return jax.jit(run)


@dataclasses.dataclass
class RoundRobin:
    """Everything a round robin found. Per-game results are indexed by agents
    ``[a, b, game]`` (``a`` the ego); method tables by ``[i, j]`` over ``methods``
    (``i`` the method reported on). Percentages are 0-100; ``*_std`` is the
    sample standard deviation over seed pairs (0 for a single pair)."""

    env: str
    games: int
    seed: int
    deterministic: bool
    self_matches: bool
    runs: list[Run]
    agents: list[AgentRef]
    methods: list[str]
    reference: list[str]  # the methods that are reference players
    psi: np.ndarray  # [games, psi_dim]: what (a, b) plays for a <= b
    psi_mirrored: np.ndarray  # what (a, b) plays for a > b
    key: np.ndarray  # the play key of every pair
    outcome: np.ndarray  # [A, A, games] int8: +1 / 0 / -1 for the ego a
    ego_return: np.ndarray  # [A, A, games] float32
    played: np.ndarray  # [A, A] bool
    seconds: float = 0.0
    pairs_played: int = 0  # ordered pairs whose games were played (the rest mirrored)
    pairs_cached: int = 0  # ordered pairs loaded from the pair cache, not played
    challengers: list[str] = dataclasses.field(default_factory=list)  # played only the field
    pair: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # [M, M] tables
    overall: dict[str, dict[str, dict[str, float]]] = dataclasses.field(default_factory=dict)

    @property
    def trained(self) -> list[str]:
        return [m for m in self.methods if m not in self.reference]

    def psi_for(self, a: int, b: int) -> np.ndarray:
        """The scenarios the ego ``a`` played against ``b``."""
        return self.psi if a <= b else self.psi_mirrored

    def agent_stats(self) -> dict[str, np.ndarray]:
        """Per agent pair ``[A, A]``: win, tie, loss (%), return; NaN where unplayed."""
        o = self.outcome.astype(np.float64)
        out = {
            "win": 100.0 * (o > 0).mean(-1),
            "tie": 100.0 * (o == 0).mean(-1),
            "loss": 100.0 * (o < 0).mean(-1),
            "return": self.ego_return.astype(np.float64).mean(-1),
        }
        for v in out.values():
            v[~self.played] = np.nan
        return out

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-game arrays)."""
        stats = self.agent_stats()
        agents = [dataclasses.asdict(a) | {"name": a.name} for a in self.agents]
        pairs = [
            {
                "ego": self.agents[a].name,
                "opponent": self.agents[b].name,
                **{k: float(v[a, b]) for k, v in stats.items()},
            }
            for a in range(len(self.agents))
            for b in range(len(self.agents))
            if self.played[a, b]
        ]
        return {
            "env": self.env,
            "games": self.games,
            "seed": self.seed,
            "deterministic": self.deterministic,
            "self_matches": self.self_matches,
            "seconds": self.seconds,
            "pairs_played": self.pairs_played,
            "pairs_cached": self.pairs_cached,
            "challengers": self.challengers,
            "runs": [
                {
                    "label": r.label,
                    "path": str(r.path),
                    "algo": r.algo,
                    "seeds": r.seeds,
                    "source": r.source,
                    "steps": r.config.steps,
                }
                for r in self.runs
            ],
            "methods": self.methods,
            "reference": self.reference,
            "agents": agents,
            "pair": {k: _nan_to_none(v.tolist()) for k, v in self.pair.items()},
            "overall": _nan_to_none(self.overall),
            "agent_pairs": _nan_to_none(pairs),
        }


def _nan_to_none(x):
    if isinstance(x, float):
        return None if math.isnan(x) else x
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    return x


def round_robin(
    runs: Sequence[Run | str | Path | tuple[str | None, str | Path]],
    *,
    games: int = 200,
    seed: int = 0,
    deterministic: bool = True,
    include_scripted: bool = False,
    self_matches: bool = True,
    mirror: bool = True,
    challengers: Sequence[str] = (),
    cache: str | Path | None = None,
    max_games_per_call: int | None = None,
    log: Callable[[str], None] | None = None,
) -> RoundRobin:
    """Play the round robin between every seed of ``runs`` (run folders, loaded
    :class:`Run` objects, or ``label=path``); see the module docstring for the
    games. ``deterministic``: actors play their mean (else a Gaussian sample).
    ``include_scripted``: add the game's scripted player, a uniform random player
    and a zero-action player as reference agents. ``self_matches``: also play each agent against
    itself (a method's diagonal entry then exists even with one seed). ``mirror``:
    where the mirrored games are the same games (module docstring), play them once
    (False: play every ordered pair, for a check). ``challengers``: labels of runs
    that play only the others and the references, not each other or themselves;
    ``cache``: a folder of played pairs to load from and write to (module
    docstring). ``max_games_per_call``: the most games a compiled call holds
    (None: the game's ``Env.max_games_per_call``, else
    ``DEFAULT_MAX_GAMES_PER_CALL``)."""
    if max_games_per_call is not None and max_games_per_call < 1:
        raise ValueError(f"max_games_per_call must be >= 1, got {max_games_per_call}")
    if not runs:
        raise ckpt.RunError("no run folders given")
    if all(isinstance(r, Run) for r in runs):
        runs = list(runs)
        envs = {(r.env, r.env_options) for r in runs}
        if len(envs) > 1:
            raise ckpt.RunError(f"runs of several games ({sorted(envs)}); use one game")
        check_unique([r.label for r in runs], [r.path for r in runs])
    else:
        runs = load_runs([r if not isinstance(r, Run) else (r.label, r.path) for r in runs])
    challengers = list(challengers)
    labels = [r.label for r in runs]
    if unknown := [c for c in challengers if c not in labels]:
        raise ckpt.RunError(f"challengers {unknown} are not among the runs' labels {labels}")
    if challengers and set(labels) <= set(challengers):
        raise ckpt.RunError("every run is a challenger: there is no field to play against")
    env_name, env_options = runs[0].env, runs[0].env_options
    env = make_env(runs[0].config)
    spec = env.spec
    psi, psi_m, key = scenarios(spec, games, seed)
    if max_games_per_call is None:
        max_games_per_call = env.max_games_per_call or DEFAULT_MAX_GAMES_PER_CALL

    # Agents and the parameter stacks, one per network shape.
    archs: list[tuple] = []
    stacks: list[list] = []
    agents: list[AgentRef] = []
    for r_i, run in enumerate(runs):
        if run.arch not in archs:
            archs.append(run.arch)
            stacks.append([])
        g = archs.index(run.arch)
        offset = sum(int(jax.tree.leaves(p)[0].shape[0]) for p in stacks[g])
        stacks[g].append(run.params)
        for s, seed_s in enumerate(run.seeds):
            agents.append(AgentRef(run.label, ACTOR, seed_s, r_i, s, g, offset + s))
    reference = []
    if include_scripted:
        if not env.has_scripted_player():
            raise ValueError(f"{env_name} has no scripted player (Env.scripted_action)")
        for label, kind in REFERENCES.items():
            if label in {r.label for r in runs}:
                raise ckpt.RunError(
                    f"a run is labelled {label!r}, the name of a reference player; "
                    "rename it with label=path"
                )
            agents.append(AgentRef(label, kind))
            reference.append(label)
    stack = [jax.tree.map(lambda *x: jnp.concatenate(x), *group) for group in stacks]
    A = len(agents)
    challenging = [agent.method in challengers for agent in agents]
    self_matches = self_matches and not challengers  # a challenger plays only the field

    def plays(a: int, b: int) -> bool:
        if challengers:
            return challenging[a] != challenging[b]
        return a != b or self_matches

    pairs = [(a, b) for a in range(A) for b in range(A) if plays(a, b)]
    if not pairs:
        raise ckpt.RunError("nothing to play: one agent and no self matches")

    mirror = mirror and deterministic and env.role_swap_is_mirror

    def mirrored(a: int, b: int) -> bool:
        """Whether (a, b) is filled in from (b, a) rather than played."""
        return mirror and a > b and RANDOM not in (agents[a].kind, agents[b].kind)

    outcome = np.zeros((A, A, games), np.int8)
    ego_return = np.zeros((A, A, games), np.float32)
    opp_return = np.zeros((A, A, games), np.float32)
    played = np.zeros((A, A), bool)
    per_call = max(1, max_games_per_call // games)
    t0 = time.perf_counter()
    pair_key, stored = None, {}
    if cache is not None:
        cache = Path(cache)
        cache.mkdir(parents=True, exist_ok=True)
        pair_key = _pair_keys(
            env_name, env_options, games, seed, deterministic, agents, archs, stack
        )
        stored = _load_cache(cache)
    cached = 0
    by_groups: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for a, b in pairs:
        if mirrored(a, b):
            continue
        if pair_key is not None and (loaded := stored.get(pair_key(a, b))) is not None:
            outcome[a, b], ego_return[a, b], opp_return[a, b] = loaded
            played[a, b] = True
            cached += 1
            continue
        by_groups.setdefault((agents[a].group, agents[b].group), []).append((a, b))
    if log and cached:
        log(f"loaded {cached} pairs from the pair cache {cache}")
    psi_j, psi_mj = jnp.asarray(psi), jnp.asarray(psi_m)
    for (g_e, g_o), group_pairs in by_groups.items():
        fn = _match_fn(env_name, env_options, archs[g_e], archs[g_o], deterministic)
        size = min(per_call, len(group_pairs))
        for start in range(0, len(group_pairs), size):
            chunk = group_pairs[start : start + size]
            padded = chunk + [chunk[-1]] * (size - len(chunk))
            ea = np.array([a for a, _ in padded])
            ob = np.array([b for _, b in padded])
            res = fn(
                stack[g_e],
                jnp.asarray([agents[a].member for a in ea]),
                jnp.asarray([agents[a].kind for a in ea]),
                stack[g_o],
                jnp.asarray([agents[b].member for b in ob]),
                jnp.asarray([agents[b].kind for b in ob]),
                jnp.asarray(ea > ob),
                psi_j,
                psi_mj,
                key,
            )
            o, ret = np.asarray(res.outcome), np.asarray(res.ego_return)
            n = len(chunk)
            outcome[ea[:n], ob[:n]] = np.rint(o[:n]).astype(np.int8)
            ego_return[ea[:n], ob[:n]] = ret[:n]
            opp_return[ea[:n], ob[:n]] = np.asarray(res.opp_return)[:n]
            played[ea[:n], ob[:n]] = True
            if pair_key is not None:
                _save_pairs(
                    cache,
                    [pair_key(a, b) for a, b in chunk],
                    outcome,
                    ego_return,
                    opp_return,
                    ea[:n],
                    ob[:n],
                )
            if log:
                log(f"played {start + n}/{len(group_pairs)} pairs x {games} games")
    for a, b in pairs:
        if mirrored(a, b):
            outcome[a, b], ego_return[a, b] = -outcome[b, a], opp_return[b, a]
            played[a, b] = True
    seconds = time.perf_counter() - t0
    methods = [r.label for r in runs] + reference
    rr = RoundRobin(
        env=env_name,
        games=games,
        seed=seed,
        deterministic=deterministic,
        self_matches=self_matches,
        runs=runs,
        agents=agents,
        methods=methods,
        reference=reference,
        psi=psi,
        psi_mirrored=psi_m,
        key=np.asarray(key),
        outcome=outcome,
        ego_return=ego_return,
        played=played,
        seconds=seconds,
        pairs_played=sum(len(p) for p in by_groups.values()),
        pairs_cached=cached,
        challengers=challengers,
    )
    rr.pair, rr.overall = summarize(rr)
    return rr


def _pair_keys(env_name, env_options, games, seed, deterministic, agents, archs, stack):
    """``(a, b) -> key``: the digest a pair's games are cached under (module docstring)."""
    context = repr((CACHE_VERSION, env_name, env_options, games, seed, deterministic))
    host = [[np.asarray(leaf) for leaf in jax.tree.leaves(g)] for g in stack]  # one copy a leaf
    ids = []
    for ag in agents:
        h = hashlib.sha256(context.encode())
        if ag.kind == ACTOR:
            h.update(repr(archs[ag.group]).encode())
            for leaf in host[ag.group]:
                h.update(np.ascontiguousarray(leaf[ag.member]).tobytes())
        else:
            h.update(f"reference {ag.kind}".encode())
        ids.append(h.hexdigest())

    def key(a: int, b: int) -> str:
        flip = "m" if a > b else "p"  # the mirrored scenarios or the plain ones
        return hashlib.sha256(f"{ids[a]} {ids[b]} {flip}".encode()).hexdigest()[:32]

    return key


def _load_cache(cache: Path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every pair in ``cache``: key -> (outcome, ego_return, opp_return). A file that
    cannot be read is skipped: its pairs are played again."""
    out = {}
    for path in sorted(cache.glob("*.npz")):
        try:
            with np.load(path) as z:
                keys, o, r, q = z["keys"], z["outcome"], z["ego_return"], z["opp_return"]
        except (OSError, KeyError, ValueError, EOFError):
            continue
        out.update({str(k): (o[i], r[i], q[i]) for i, k in enumerate(keys)})
    return out


def _save_pairs(cache: Path, keys, outcome, ego_return, opp_return, ea, ob) -> None:
    """One call's pairs, atomically, in a file named by their keys."""
    buf = io.BytesIO()
    np.savez(
        buf,
        keys=np.array(keys),
        outcome=outcome[ea, ob],
        ego_return=ego_return[ea, ob],
        opp_return=opp_return[ea, ob],
    )
    name = hashlib.sha256(" ".join(keys).encode()).hexdigest()[:32]
    ckpt.atomic_write(cache / f"{name}.npz", buf.getvalue())


# -- statistics ------------------------------------------------------------------

METRICS = ("win", "tie", "loss", "return")


def _mean_std(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if not np.isnan(x)], np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def summarize(rr: RoundRobin):
    """``(pair, overall)``. ``pair[metric]`` and ``pair[metric + "_std"]``
    ``[M, M]``: mean and standard deviation over the seed pairs of methods i and j
    (``pair["n"]``: how many). ``overall[method]["vs_others" | "vs_all"][metric
    (+ "_std")]``: per agent of the method, the mean over opponent methods (the
    trained ones, excluding or including its own) of its mean over their agents;
    then mean and standard deviation over the method's agents."""
    stats = rr.agent_stats()
    M = len(rr.methods)
    members = {m: [a for a, ag in enumerate(rr.agents) if ag.method == m] for m in rr.methods}
    pair = {}
    for k in METRICS:
        pair[k] = np.full((M, M), np.nan)
        pair[k + "_std"] = np.full((M, M), np.nan)
    pair["n"] = np.zeros((M, M), np.int64)
    for i, mi in enumerate(rr.methods):
        for j, mj in enumerate(rr.methods):
            cells = [(a, b) for a in members[mi] for b in members[mj] if rr.played[a, b]]
            pair["n"][i, j] = len(cells)
            for k in METRICS:
                pair[k][i, j], pair[k + "_std"][i, j] = _mean_std([stats[k][c] for c in cells])

    def per_agent(a, opponents, k):
        means = [np.nanmean(vals) for m in opponents if (vals := _row(stats[k], a, members[m]))]
        return float(np.mean(means)) if means else math.nan

    def _row(table, a, bs):
        return [table[a, b] for b in bs if rr.played[a, b]]

    overall = {}
    for mi in rr.methods:
        others = [m for m in rr.trained if m != mi]
        every = others + [mi]
        overall[mi] = {}
        for name, opps in (("vs_others", others), ("vs_all", every)):
            entry = {}
            for k in METRICS:
                entry[k], entry[k + "_std"] = _mean_std(
                    [per_agent(a, opps, k) for a in members[mi]]
                )
            overall[mi][name] = entry
    return pair, overall


# -- interim evaluation (paper 4.3, Figure 6) --------------------------------------


def common_marks(runs: Sequence[Run]) -> list[int]:
    """The interim marks (env steps per seed) every run has a snapshot for."""
    sets = [set(ckpt.list_snapshots(r.path)) for r in runs]
    return sorted(set.intersection(*sets)) if sets else []


def interim_round_robins(
    runs: Sequence[Run | str | Path | tuple[str | None, str | Path]],
    *,
    games: int = 200,
    seed: int = 0,
    include_scripted: bool = True,
    marks: Sequence[int] | None = None,
    challengers: Sequence[str] = (),
    cache: str | Path | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[int, RoundRobin]:
    """A round robin at each interim mark that every run has a snapshot of
    (``snapshot_every``): the agents are the runs' actors saved at that step, so
    the methods meet as they were at equal training budgets, the paper's interim
    evaluation (4.3). Same games as the final round robin; one compilation."""
    runs = [r for r in runs] if all(isinstance(r, Run) for r in runs) else load_runs(runs)
    marks = list(marks) if marks is not None else common_marks(runs)
    out = {}
    for mark in marks:
        at_mark = []
        for r in runs:
            params, steps = load_snapshot_stack(r.path, mark, r.config)
            params = jax.tree.map(jnp.asarray, params)
            at_mark.append(dataclasses.replace(r, params=params, source=f"snapshot@{steps}"))
        out[mark] = round_robin(
            at_mark,
            games=games,
            seed=seed,
            include_scripted=include_scripted,
            challengers=challengers,
            cache=cache,
        )
        if log:
            wins = ", ".join(
                f"{m} {out[mark].overall[m]['vs_others']['win']:.0f}%" for m in out[mark].trained
            )
            log(f"interim round robin at {mark:,} steps: win vs others {wins}")
    return out

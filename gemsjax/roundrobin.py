"""Round robin between trained runs (paper 4.3 and 5.1, Tables 1 and 3-6).

Every agent (each seed of each run folder) meets every agent, itself included,
over ``games`` games with random scenarios ``psi``; the results are Win:Tie:Lose
percentages and mean returns per pair of methods, with their spread over seed
pairs, per method overall, Markdown and CSV tables in the paper's layouts, a heat
map and training curves::

    rr = round_robin(["runs/pong-gems", "runs/pong-fsp"], games=200)
    print(markdown_table1(rr))
    write_results(rr, "runs/roundrobin-pong")

The games. All pairs play the same ``games`` scenarios: ``games / 2`` random ones
(:func:`gemsjax.evaluation.balanced_psi`), each played once from each side, so
every agent plays each side equally often and on the same starts. The ordered
pair (b, a) plays the mirror images of (a, b)'s games (same scenario and keys,
sides swapped), so for deterministic policies "a vs b" and "b vs a" are the same
games seen from either side and the tables are exact mirrors.

The computation. The actors of all runs with one network shape are stacked into
one ``[A, ...]`` parameter pytree; one jitted call vmaps
:func:`gemsjax.evaluation.play` over a chunk of agent pairs (each pair's actors
gathered from the stack), every pair playing all its games; chunks hold at most
``max_games_per_call`` games and are padded to one shape (one compilation).
Scripted, random and zero-action reference players (``include_scripted``) ride in
the same call: a per-pair kind selects the actor's, the scripted, the random or the
zero action.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import envs_jax
from gemsjax import checkpoint as ckpt
from gemsjax import evaluation
from gemsjax.agent import load_actor_stack, load_snapshot_stack
from gemsjax.config import TrainConfig, make_env, resolve
from gemsjax.networks import Actor

ACTOR, SCRIPTED, RANDOM, ZERO = 0, 1, 2, 3
"""Kinds of agent: a trained actor, the game's scripted player, uniform noise, the
player whose controls are all 0 (issue 7's zero-action ant; the No-OP of 5.3)."""
REFERENCES = {"scripted": SCRIPTED, "random": RANDOM, "zero": ZERO}
"""Labels of the reference agents that ``include_scripted`` adds."""
DEFAULT_MAX_GAMES_PER_CALL = 65_536


# -- loading runs ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Run:
    """One run folder: a method trained over ``num_seeds`` seeds."""

    label: str
    path: Path
    config: TrainConfig  # resolved
    params: Any = dataclasses.field(repr=False)  # actor parameters, leading [num_seeds]
    source: str = "agent"  # "agent": final agent.msgpack; "checkpoint": an unfinished run

    @property
    def env(self) -> str:
        return self.config.env

    @property
    def env_options(self) -> tuple[str, ...]:
        return tuple(self.config.env_options)

    @property
    def algo(self) -> str:
        return self.config.algo

    @property
    def seeds(self) -> list[int]:
        return [self.config.seed + i for i in range(self.config.num_seeds)]

    @property
    def arch(self) -> tuple:
        p = self.config.ppo
        return (tuple(p.hidden), p.activation, float(p.init_log_std))


def parse_run_arg(arg: str | Path) -> tuple[str | None, Path]:
    """``"label=path"`` or ``"path"`` -> ``(label or None, path)``. A path that
    exists as given wins over the ``label=`` reading."""
    s = str(arg)
    if "=" in s and not Path(s).exists():
        label, path = s.split("=", 1)
        if label and path:
            return label, Path(path)
    return None, Path(s)


def _actor(env_name: str, arch: tuple) -> Actor:
    hidden, activation, init_log_std = arch
    return Actor(envs_jax.make(env_name).spec.act_dim, hidden, activation, init_log_std)


def _load_params(run_dir: Path, cfg: TrainConfig) -> tuple[Any, str]:
    stacked, source = load_actor_stack(run_dir, cfg)
    return jax.tree.map(jnp.asarray, stacked), source


def load_runs(
    run_dirs: Sequence[str | Path | tuple[str | None, str | Path]],
) -> list[Run]:
    """Load every seed's actor of each run folder. Items are paths, ``"label=path"``
    strings or ``(label, path)`` pairs. Raises :class:`~gemsjax.checkpoint.RunError`
    for a folder that is not a run, has no agent or checkpoint, or belongs to
    another game than the first. Labels: the given one, else the run's ``algo``,
    else (two runs with one algo) the folder name."""
    if not run_dirs:
        raise ckpt.RunError("no run folders given")
    items = [tuple(r) if isinstance(r, tuple) else parse_run_arg(r) for r in run_dirs]
    loaded = []
    first_env = None
    for label, path in items:
        path = Path(path)
        cfg = ckpt.load_config(path)
        try:
            cfg = resolve(cfg)
        except ValueError as e:
            raise ckpt.RunError(f"{path}: unusable run configuration ({e})") from None
        if first_env is None:
            first_env = (cfg.env, path, cfg.env_options)
        elif cfg.env != first_env[0]:
            raise ckpt.RunError(
                f"{path}: a {cfg.env} run, but {first_env[1]} is a {first_env[0]} run; "
                "a round robin needs runs of one game"
            )
        elif cfg.env_options != first_env[2]:
            raise ckpt.RunError(
                f"{path}: game options {list(cfg.env_options)}, but {first_env[1]} has "
                f"{list(first_env[2])}; a round robin needs runs of one game"
            )
        params, source = _load_params(path, cfg)
        loaded.append((label, path, cfg, params, source))
    algos = [cfg.algo for label, _, cfg, _, _ in loaded if label is None]
    labels = []
    for label, path, cfg, _, _ in loaded:
        if label is None:
            label = cfg.algo if algos.count(cfg.algo) == 1 else path.resolve().name
        labels.append(label)
    _check_unique(labels, [p for _, p, *_ in loaded])
    return [Run(lb, p, c, pr, s) for lb, (_, p, c, pr, s) in zip(labels, loaded, strict=True)]


def _check_unique(labels: list[str], paths: list[Path]) -> None:
    seen: dict[str, Path] = {}
    for label, path in zip(labels, paths, strict=True):
        if label in seen:
            raise ckpt.RunError(
                f"two runs are labelled {label!r} ({seen[label]} and {path}); "
                "name them with label=path"
            )
        seen[label] = path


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
    psi = np.array(evaluation.balanced_psi(spec, k_psi, games))
    r = spec.role_gene % spec.psi_dim
    keep = np.arange(spec.psi_dim) != r
    psi[1::2, keep] = psi[0::2, keep]
    mirrored = psi.copy()
    mirrored[:, r] = spec.psi_low[r] + spec.psi_high[r] - psi[:, r]
    return psi, mirrored, k_play


def _mixed_policy(actor, params, kind, scripted, act_dim, deterministic) -> evaluation.Policy:
    """One pair's player: the actor, the scripted player, noise or zeros, chosen by
    ``kind``."""
    nn = evaluation.actor_policy(actor, params, deterministic)
    noise = evaluation.random_policy(act_dim)

    def policy(obs, key):
        a = nn(obs, key)
        s = scripted(obs, key) if scripted is not None else jnp.zeros_like(a)
        r = noise(obs, key)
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
    try:
        scripted = evaluation.scripted_policy(env_name)
    except AttributeError:
        scripted = None

    def one_pair(pe, ke, po, ko, flip, psi, psi_m, key):
        ego = _mixed_policy(actor_e, pe, ke, scripted, act_dim, deterministic)
        opp = _mixed_policy(actor_o, po, ko, scripted, act_dim, deterministic)
        return evaluation.play(env, ego, opp, jnp.where(flip, psi_m, psi), key)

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
    max_games_per_call: int = DEFAULT_MAX_GAMES_PER_CALL,
    log: Callable[[str], None] | None = None,
) -> RoundRobin:
    """Play the round robin between every seed of ``runs`` (run folders, loaded
    :class:`Run` objects, or ``label=path``); see the module docstring for the
    games. ``deterministic``: actors play their mean (else a Gaussian sample).
    ``include_scripted``: add the game's scripted player, a uniform random player
    and a zero-action player as reference agents. ``self_matches``: also play each agent against
    itself (a method's diagonal entry then exists even with one seed)."""
    if max_games_per_call < 1:
        raise ValueError(f"max_games_per_call must be >= 1, got {max_games_per_call}")
    if not runs:
        raise ckpt.RunError("no run folders given")
    if all(isinstance(r, Run) for r in runs):
        runs = list(runs)
        envs = {(r.env, r.env_options) for r in runs}
        if len(envs) > 1:
            raise ckpt.RunError(f"runs of several games ({sorted(envs)}); use one game")
        _check_unique([r.label for r in runs], [r.path for r in runs])
    else:
        runs = load_runs([r if not isinstance(r, Run) else (r.label, r.path) for r in runs])
    env_name, env_options = runs[0].env, runs[0].env_options
    spec = make_env(runs[0].config).spec
    psi, psi_m, key = scenarios(spec, games, seed)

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
        try:
            evaluation.scripted_policy(env_name)
        except AttributeError:
            raise ValueError(f"{env_name} has no scripted player (scripted_action)") from None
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
    pairs = [(a, b) for a in range(A) for b in range(A) if a != b or self_matches]
    if not pairs:
        raise ckpt.RunError("nothing to play: one agent and no self matches")

    outcome = np.zeros((A, A, games), np.int8)
    ego_return = np.zeros((A, A, games), np.float32)
    played = np.zeros((A, A), bool)
    per_call = max(1, max_games_per_call // games)
    t0 = time.perf_counter()
    by_groups: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for a, b in pairs:
        by_groups.setdefault((agents[a].group, agents[b].group), []).append((a, b))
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
            played[ea[:n], ob[:n]] = True
            if log:
                log(f"played {start + n}/{len(group_pairs)} pairs x {games} games")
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
    )
    rr.pair, rr.overall = summarize(rr)
    return rr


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


# -- tables ----------------------------------------------------------------------


def _pct(x: float) -> str:
    return "–" if math.isnan(x) else f"{x:.0f}"


def _wtl(e: dict, spread: bool = False) -> str:
    if math.isnan(e["win"]):
        return "–"
    if spread:
        return " : ".join(f"{_pct(e[k])}±{_pct(e[k + '_std'])}" for k in ("win", "tie", "loss"))
    return " : ".join(_pct(e[k]) for k in ("win", "tie", "loss"))


def _ret(mean: float, std: float) -> str:
    return "–" if math.isnan(mean) else f"{mean:.3f} ± {std:.3f}"


def _pair_entry(rr: RoundRobin, i: int, j: int) -> dict:
    return {k: float(v[i, j]) for k, v in rr.pair.items()}


def _md(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def table1_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Paper Table 1: each method's mean Win:Tie:Lose (%) against the other
    methods, also including itself, and against each reference player."""
    header = ["Method", f"{rr.env} W:T:L vs others", "W:T:L vs all (incl. itself)"]
    header += [f"vs {r}" for r in rr.reference]
    rows = []
    for i, m in enumerate(rr.methods):
        row = [m + (" (reference)" if m in rr.reference else "")]
        row += [_wtl(rr.overall[m]["vs_others"]), _wtl(rr.overall[m]["vs_all"])]
        row += [_wtl(_pair_entry(rr, i, rr.methods.index(r))) for r in rr.reference]
        rows.append(row)
    return header, rows


def table3_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Paper Tables 3/4: each method's mean return ± spread over its seeds, against
    the other methods (and including itself)."""
    header = ["Method", f"{rr.env} return vs others", "return vs all (incl. itself)"]
    rows = []
    for m in rr.methods:
        o, a = rr.overall[m]["vs_others"], rr.overall[m]["vs_all"]
        rows.append(
            [
                m + (" (reference)" if m in rr.reference else ""),
                _ret(o["return"], o["return_std"]),
                _ret(a["return"], a["return_std"]),
            ]
        )
    return header, rows


def table5_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Paper Tables 5/6: Win:Tie:Lose (%) of each method (row) against each
    (column), mean ± standard deviation over seed pairs."""
    header = ["Agent"] + [f"vs {m}" for m in rr.methods]
    rows = [
        [mi] + [_wtl(_pair_entry(rr, i, j), spread=True) for j in range(len(rr.methods))]
        for i, mi in enumerate(rr.methods)
    ]
    return header, rows


def return_matrix_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Mean return of each method (row) against each (column) ± spread over seed pairs."""
    header = ["Agent"] + [f"vs {m}" for m in rr.methods]
    rows = [
        [mi]
        + [
            _ret(rr.pair["return"][i, j], rr.pair["return_std"][i, j])
            for j in range(len(rr.methods))
        ]
        for i, mi in enumerate(rr.methods)
    ]
    return header, rows


def markdown_table1(rr: RoundRobin) -> str:
    return _md(*table1_rows(rr))


def markdown_report(rr: RoundRobin) -> str:
    """All tables, with what was played."""
    seeds = ", ".join(f"{r.label} {len(r.seeds)}" for r in rr.runs)
    unfinished = [r.label for r in rr.runs if r.source != "agent"]
    lines = [
        f"# Round robin: {rr.env}",
        "",
        f"{len(rr.agents)} agents (seeds: {seeds}), {int(rr.played.sum())} ordered pairs x "
        f"{rr.games} games ({rr.games // 2} random scenarios, each from both sides), "
        f"{'deterministic (mean)' if rr.deterministic else 'stochastic'} policies, "
        f"seed {rr.seed}, self matches {'on' if rr.self_matches else 'off'}; "
        f"{rr.seconds:.1f}s.",
        "Percentages are the row method's; ± is the standard deviation over seed pairs "
        "(Tables 1 and 3: over the method's seeds).",
    ]
    if unfinished:
        lines.append(f"Unfinished runs (last checkpoint used): {', '.join(unfinished)}.")
    for title, rows in (
        ("Table 1: mean Win:Tie:Lose (%)", table1_rows(rr)),
        ("Table 3: mean return", table3_rows(rr)),
        ("Table 5: Win:Tie:Lose (%) of each method against each", table5_rows(rr)),
        ("Mean return of each method against each", return_matrix_rows(rr)),
    ):
        lines += ["", f"## {title}", "", _md(*rows)]
    return "\n".join(lines) + "\n"


# -- writers ---------------------------------------------------------------------


def _write_csv(path: Path, header: list[str], rows: list[list]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def _num(x) -> str:
    return "" if isinstance(x, float) and math.isnan(x) else f"{x:.6g}"


def write_markdown(rr: RoundRobin, out: str | Path) -> Path:
    path = Path(out) / "roundrobin.md"
    path.write_text(markdown_report(rr))
    return path


def write_csv(rr: RoundRobin, out: str | Path) -> list[Path]:
    """The paper-layout tables (table1.csv, table3.csv, table5.csv,
    return_matrix.csv: the Markdown cells) and numbers in long form (pairs.csv per
    method pair, overall.csv per method, agents.csv per agent pair)."""
    out = Path(out)
    paths = [
        _write_csv(out / "table1.csv", *table1_rows(rr)),
        _write_csv(out / "table3.csv", *table3_rows(rr)),
        _write_csv(out / "table5.csv", *table5_rows(rr)),
        _write_csv(out / "return_matrix.csv", *return_matrix_rows(rr)),
    ]
    cols = [k + s for k in METRICS for s in ("", "_std")]
    rows = [
        [mi, mj, int(rr.pair["n"][i, j])] + [_num(float(rr.pair[c][i, j])) for c in cols]
        for i, mi in enumerate(rr.methods)
        for j, mj in enumerate(rr.methods)
    ]
    paths.append(_write_csv(out / "pairs.csv", ["method", "opponent", "seed_pairs"] + cols, rows))
    rows = [
        [m, name] + [_num(rr.overall[m][name][c]) for c in cols]
        for m in rr.methods
        for name in ("vs_others", "vs_all")
    ]
    paths.append(_write_csv(out / "overall.csv", ["method", "opponents"] + cols, rows))
    stats = rr.agent_stats()
    rows = [
        [
            x.method,
            x.seed if x.seed is not None else "",
            y.method,
            y.seed if y.seed is not None else "",
        ]
        + [_num(float(stats[k][a, b])) for k in METRICS]
        for a, x in enumerate(rr.agents)
        for b, y in enumerate(rr.agents)
        if rr.played[a, b]
    ]
    header = ["method", "seed", "opponent", "opponent_seed", "win", "tie", "loss", "return"]
    paths.append(_write_csv(out / "agents.csv", header, rows))
    return paths


def _figure(**kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)  # Agg, without touching pyplot's global backend
    return fig


def plot_heatmap(rr: RoundRobin, path: str | Path) -> Path:
    """Heat map of the mean (win - loss) % of each method (row) against each (column)."""
    d = rr.pair["win"] - rr.pair["loss"]
    M = len(rr.methods)
    fig = _figure(figsize=(1.2 * M + 2.5, 1.0 * M + 1.5), layout="constrained")
    ax = fig.add_subplot()
    im = ax.imshow(np.ma.masked_invalid(d), cmap="RdBu", vmin=-100, vmax=100)
    ax.set_xticks(range(M), rr.methods, rotation=45, ha="right")
    ax.set_yticks(range(M), rr.methods)
    ax.set_xlabel("opponent")
    ax.set_ylabel("method")
    for i in range(M):
        for j in range(M):
            if not np.isnan(d[i, j]):
                color = "white" if abs(d[i, j]) > 60 else "black"
                ax.text(j, i, f"{d[i, j]:.0f}", ha="center", va="center", fontsize=9, color=color)
    fig.colorbar(im, ax=ax, label="win % - loss %")
    ax.set_title(f"{rr.env}: round robin, {rr.games} games per pair")
    fig.savefig(path, dpi=120)
    return Path(path)


def read_metrics(run_dir: str | Path) -> dict[int, list[dict]]:
    """A run's metrics.jsonl: rows per seed, sorted by epoch ({} if none)."""
    path = Path(run_dir) / ckpt.METRICS
    by_seed: dict[int, list[dict]] = {}
    if not path.is_file():
        return by_seed
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a crash
        by_seed.setdefault(int(row["seed"]), []).append(row)
    for rows in by_seed.values():
        rows.sort(key=lambda r: r["epoch"])
    return by_seed


def training_curves(run_dir: str | Path, keys=("win_rate", "mean_regret")) -> dict | None:
    """``{"env_steps": [E], key: [S, E]}`` over the epochs every seed reached."""
    by_seed = read_metrics(run_dir)
    if not by_seed:
        return None
    E = min(len(rows) for rows in by_seed.values())
    seeds = sorted(by_seed)
    out = {"env_steps": np.array([r["env_steps"] for r in by_seed[seeds[0]][:E]], np.float64)}
    for k in keys:
        out[k] = np.array([[r.get(k, np.nan) for r in by_seed[s][:E]] for s in seeds], np.float64)
    return out


def plot_curves(runs: Sequence[Run], path: str | Path) -> Path | None:
    """Training curves from each run's metrics.jsonl: the curriculum's win rate and
    mean regret against trained env steps; a line per method (mean over seeds), a
    band from the lowest to the highest seed. None if no run has metrics."""
    keys = (("win_rate", "win rate (training curriculum)"), ("mean_regret", "mean regret"))
    curves = [(r.label, training_curves(r.path, [k for k, _ in keys])) for r in runs]
    curves = [(label, c) for label, c in curves if c is not None and len(c["env_steps"])]
    if not curves:
        return None
    fig = _figure(figsize=(11, 4), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, (k, title) in zip(axes, keys, strict=True):
        for label, c in curves:
            x, y = c["env_steps"], c[k]
            (line,) = ax.plot(x, np.nanmean(y, 0), label=label)
            if y.shape[0] > 1:
                ax.fill_between(
                    x, np.nanmin(y, 0), np.nanmax(y, 0), color=line.get_color(), alpha=0.2
                )
        ax.set_xlabel("env steps per seed")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"{runs[0].env}: training (line: mean over seeds; band: seed range)")
    fig.savefig(path, dpi=120)
    return Path(path)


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
        out[mark] = round_robin(at_mark, games=games, seed=seed, include_scripted=include_scripted)
        if log:
            wins = ", ".join(
                f"{m} {out[mark].overall[m]['vs_others']['win']:.0f}%" for m in out[mark].trained
            )
            log(f"interim round robin at {mark:,} steps: win vs others {wins}")
    return out


def interim_rows(rrs: dict[int, RoundRobin], final: RoundRobin | None = None, final_mark=None):
    """Rows ``[step, method, win, win_std, tie, loss, return]`` (vs the other
    methods, mean and spread over seeds) of each interim round robin, and of the
    final one at ``final_mark`` when given."""
    items = sorted(rrs.items())
    if final is not None and final_mark is not None and final_mark not in rrs:
        # A mark whose snapshots were saved at the very end holds the final agents:
        # the final round robin (its full games) stands for it.
        same = [m for m, rr in items if {r.source for r in rr.runs} == {f"snapshot@{final_mark}"}]
        items = [(m, rr) for m, rr in items if m not in same]
        items.append((same[0] if same else final_mark, final))
    rows = []
    for mark, rr in items:
        for m in rr.methods:
            o = rr.overall[m]["vs_others"]
            rows.append([mark, m, o["win"], o["win_std"], o["tie"], o["loss"], o["return"]])
    return rows


INTERIM_HEADER = ["env_steps", "method", "win", "win_std", "tie", "loss", "return"]


def plot_interim(rows, env: str, path: str | Path) -> Path | None:
    """Win % against the other methods at each interim mark, a line per method
    and a band of one standard deviation over its seeds (the paper's Figure 6)."""
    if not rows:
        return None
    fig = _figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    for m in dict.fromkeys(r[1] for r in rows):
        pts = sorted((r[0], r[2], r[3]) for r in rows if r[1] == m)
        x = np.array([p[0] for p in pts], np.float64)
        y = np.array([p[1] for p in pts])
        sd = np.nan_to_num(np.array([p[2] for p in pts]))
        style = "--" if m in REFERENCES else "-"
        (line,) = ax.plot(x, y, style, marker="o", ms=3, label=m)
        ax.fill_between(x, y - sd, y + sd, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("win % vs the other methods")
    ax.set_title(f"{env}: interim round robins (band: ±1 sd over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    return Path(path)


def write_interim(rows, env: str, out: str | Path) -> list[Path]:
    """``interim.csv``, ``interim.md`` and ``interim.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [_write_csv(out / "interim.csv", INTERIM_HEADER, rows)]
    methods = list(dict.fromkeys(r[1] for r in rows))
    marks = sorted({r[0] for r in rows})
    table = {(r[0], r[1]): r for r in rows}
    body = []
    for mark in marks:
        cells = [f"{mark:,}"]
        for m in methods:
            r = table.get((mark, m))
            cells.append("–" if r is None else f"{r[2]:.0f}±{_pct(r[3])}")
        body.append(cells)
    md = out / "interim.md"
    md.write_text(
        f"# {env}: interim round robins\n\nWin % against the other methods (± sd over "
        "seeds) at each interim mark.\n\n" + _md(["env steps"] + methods, body) + "\n"
    )
    paths.append(md)
    png = plot_interim(rows, env, out / "interim.png")
    if png is not None:
        paths.append(png)
    return paths


def write_results(rr: RoundRobin, out: str | Path) -> list[Path]:
    """Write roundrobin.md, the CSV tables, results.json, heatmap.png and
    curves.png (when the runs have metrics) into ``out``; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [write_markdown(rr, out)]
    paths += write_csv(rr, out)
    js = out / "results.json"
    js.write_text(json.dumps(rr.to_dict(), indent=1))
    paths.append(js)
    paths.append(plot_heatmap(rr, out / "heatmap.png"))
    curves = plot_curves(rr.runs, out / "curves.png")
    if curves is not None:
        paths.append(curves)
    return paths

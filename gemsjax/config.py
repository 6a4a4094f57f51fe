"""Typed, frozen configuration of a training run.

Defaults come from the paper (Table 8 for the learner, Table 9 for the curricula)
where it gives them; ``None`` means "the game's default", filled in by
:func:`resolve` (see ``GAME_DEFAULTS``). Every field is a ``train.py`` flag.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import math
from typing import Any

import jax

import envs_jax


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """The strategy explorer: PPO with a Gaussian policy (paper C.2, C.3)."""

    lr: float = 3e-4
    """Adam learning rate (paper Table 8)."""
    gamma: float = 0.98
    """Discount factor (paper Table 8)."""
    gae_lambda: float = 0.95
    """GAE lambda (Schulman et al. 2016's common default)."""
    clip_eps: float = 0.2
    """PPO ratio clipping."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    update_epochs: int = 8
    """Passes over each rollout's data (8 x 4 minibatches beat 4 x 4 on Pong at
    2e6 steps: benchmarks/learning.py, docs/benchmarks.md)."""
    num_minibatches: int = 4
    """Minibatches per pass."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer widths of actor and critic; None: the game's (paper C.2: 256x256,
    Ant 128x128)."""
    activation: str | None = None
    """'relu' or 'tanh'; None: the game's (paper C.2: ReLU, Ant tanh)."""
    init_log_std: float = -0.5
    """Initial log standard deviation of the Gaussian policy."""


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """Hyperparameters of the paper's baselines (Table 9, appendix D); ``None``
    means the game's value from Table 9."""

    psro_match_times: int | None = None
    """PSRO: games per payoff-matrix entry (Table 9: 30; 10 for ACM and Ant)."""
    psro_solver_iters: int = 2000
    """PSRO: iterations of the meta-solver (regret matching, average strategy)."""
    psro_eval_chunk: int | None = None
    """PSRO: library slots evaluated per call (chunk x match-times games at once); the
    calls stop after the last filled slot, so the evaluation cost grows with the
    filled library, in steps of this many slots. Larger: fewer, wider calls
    (better use of a GPU); smaller: a finer step. None: 16 on CPU, where the games
    are compute-bound, 64 on an accelerator, where one wide call costs about what a
    narrow one does (docs/performance.md)."""
    gc_eval_size: int | None = None
    """GC: evaluation set size N_E (Table 9: 200; 300 for ACM and Ant)."""
    spdl_penalty: float | None = None
    """SPDL: penalty proportion zeta (Table 9: 1; 0.1 for ACM and Ant)."""
    spdl_offset: int = 20
    """SPDL: teacher updates before the KL penalty is on (Table 9)."""
    spdl_max_kl: float = 0.05
    """SPDL: trust region KL(p_old || p_new) of one teacher update (Klink et al.)."""
    spdl_init_std: float = 0.1
    """SPDL: standard deviation of the narrow start distribution, as a fraction of
    each continuous gene's range (mean at the range centre)."""
    spdl_opt_steps: int = 50
    """SPDL: Adam steps of one teacher update, before the trust-region line search."""
    spdl_lr: float = 0.01
    """SPDL: Adam learning rate of the teacher update (parameters in range-normalised
    units: mean / range width, log std, Bernoulli logit)."""
    maestro_exploration: float = 0.1
    """MAESTRO: co-player exploration coefficient lambda (Table 9)."""
    maestro_buffer: int = 1000
    """MAESTRO: level buffer capacity (Table 9), one buffer of (opponent, psi) levels
    shared by the co-players (also gems_nogenetic's buffer of whole scenarios)."""
    plr_replay_prob: float = 0.5
    """PLR: probability of replaying a buffered level instead of a new one."""
    plr_temperature: float = 0.3
    """PLR: rank prioritisation temperature beta."""
    plr_staleness: float = 0.3
    """PLR: staleness mixing rho."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run: the game, the curriculum method, the budget and the learner."""

    env: str = "pong"
    """Game: pong, volley, simple_adversary, ant_sumo (MuJoCo MJX) or acm (JSBSim
    through a host callback); envs_jax.registered()."""
    env_options: tuple[str, ...] = ()
    """Configuration fields of the game as KEY=VALUE, e.g. max_time=60 for ACM
    (envs_jax.make(env, KEY=VALUE, ...); values read as Python literals, else as
    text). Saved with the run, so evaluation plays the same game."""
    algo: str = "gems"
    """Curriculum: gems; the paper's baselines fsp, psro, gc_fsp, spdl_fsp, maestro;
    GEMS's ablations gems_noregret, gems_nogenetic, gems_nocrossover, gems_nogenopt,
    gems_novic, gems_noop (paper 5.3); selfplay (plain self-play, a reference)."""
    steps: int = 1_000_000
    """Budget of trained env steps per seed (paper: 7e6; 3.5e6 SimpleAdversary)."""
    seed: int = 0
    """Seed of the first run; run i uses seed + i."""
    num_seeds: int = 1
    """Independent runs trained at once in one vmapped program."""
    out: str | None = None
    """Run folder; None: runs/<env>-<algo>-<time>."""
    resume: str | None = None
    """Resume the run in this folder from its last good checkpoint."""
    scenarios: int | None = None
    """Curriculum size M_train (paper Table 9: 200; 300 for ACM and Ant)."""
    envs_per_scenario: int = 1
    """Parallel envs that play each scenario (the batch is scenarios x this)."""
    rollout_len: int | None = None
    """Env steps between PPO updates; None: the game's (50 Pong and Volley, 25
    SimpleAdversary, 100 Ant and ACM)."""
    rollouts_per_epoch: int | None = None
    """PPO updates per epoch; None: enough steps for every scenario to finish an
    episode (ceil(max_steps / rollout_len))."""
    mutation_rate: float = 0.1
    """Probability that a child is crossed with a random scenario (Table 9)."""
    genopt_rows: int = 16
    """L_max: rows of a GenOpt action table."""
    genopt_grad_steps: int = 0
    """GEMS: Adam steps on every GenOpt action table of the new curriculum each
    epoch, after the genetic step, descending the ego's smooth surrogate return on
    the scenario's own psi (gemsjax.differentiable.refine_genopt; pure-JAX games
    only; their rollouts count in extra_steps). 0: off, the paper's method."""
    genopt_grad_lr: float = 0.02
    """GEMS: Adam step size of --genopt-grad-steps (GenOpt actions lie in [-1, 1])."""
    library_capacity: int = 256
    """Checkpoints kept in the opponent library (a ring: the oldest is replaced)."""
    devices: int | None = None
    """Devices to spread the seeds (or, when they do not divide, the scenarios) over;
    None: every visible device. See gemsjax.parallel."""
    distributed: bool = False
    """Call jax.distributed.initialize() first (several hosts: run the same command
    on each; see docs/performance.md)."""
    epochs_per_chunk: int = 5
    """Epochs per compiled call (between progress lines and checkpoints)."""
    scan_unroll: int = 1
    """Iterations unrolled per loop trip in the rollout's env-step scan and PPO's
    minibatch scan (lax.scan's unroll): on a GPU a small run is bound by loop trips
    (one seed of Pong: 35,100 env steps and 22,464 Adam steps in sequence), so
    unrolling cuts that at the price of a longer compile; the same computation."""
    snapshot_every: int | None = None
    """Save every seed's ego actor into snapshots/ each time this many env steps
    per seed have passed (at the end of the chunk that crosses the mark), for the
    interim round robins of paper 4.3; None: the game's (5e5; 2.5e5
    SimpleAdversary); 0: none."""
    log_every_chunks: int = 1
    """Print a progress line every this many chunks."""
    quiet: bool = False
    """No progress lines."""
    ppo: PPOConfig = PPOConfig()
    baselines: BaselineConfig = BaselineConfig()

    # -- derived sizes ---------------------------------------------------------
    @property
    def batch_envs(self) -> int:
        return self.scenarios * self.envs_per_scenario

    @property
    def steps_per_epoch(self) -> int:
        """Trained env steps per epoch per seed."""
        return self.batch_envs * self.rollout_len * self.rollouts_per_epoch

    @property
    def num_epochs(self) -> int:
        return max(1, math.ceil(self.steps / self.steps_per_epoch))

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        ppo = dict(d.pop("ppo", {}))
        if ppo.get("hidden") is not None:
            ppo["hidden"] = tuple(ppo["hidden"])
        baselines = dict(d.pop("baselines", {}))
        if "env_options" in d:
            d["env_options"] = tuple(d["env_options"])
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown configuration field(s): {sorted(unknown)}")
        return TrainConfig(**d, ppo=PPOConfig(**ppo), baselines=BaselineConfig(**baselines))


def env_kwargs(config: TrainConfig) -> dict[str, Any]:
    """``config.env_options`` as keyword arguments of ``envs_jax.make``."""
    out: dict[str, Any] = {}
    for item in config.env_options:
        key, sep, text = str(item).partition("=")
        if not sep or not key.strip():
            raise ValueError(f"items are KEY=VALUE, got {item!r}")
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            value = text.strip()
        out[key.strip()] = value
    return out


def make_env(config: TrainConfig) -> envs_jax.Env:
    """The game of a run: ``config.env`` with ``config.env_options``."""
    return envs_jax.make(config.env, **env_kwargs(config))


# Interim evaluation interval (paper 4.3): every 5e5 env steps, 2.5e5 for SimpleAdversary.
_SMALL_GAME = dict(
    scenarios=200,
    hidden=(256, 256),
    activation="relu",
    match_times=30,
    penalty=1.0,
    snapshot_every=500_000,
)
_BIG_GAME = dict(
    scenarios=300,
    hidden=(256, 256),
    activation="relu",
    match_times=10,
    penalty=0.1,
    snapshot_every=500_000,
)
GAME_DEFAULTS: dict[str, dict[str, Any]] = {
    # Paper Table 9 (curriculum size, PSRO match times, SPDL penalty proportion),
    # C.2 (network shapes); rollout lengths are ours.
    "pong": dict(_SMALL_GAME, rollout_len=50),
    "volley": dict(_SMALL_GAME, rollout_len=50),
    "simple_adversary": dict(_SMALL_GAME, rollout_len=25, snapshot_every=250_000),
    "ant_sumo": dict(_BIG_GAME, rollout_len=100, hidden=(128, 128), activation="tanh"),
    "acm": dict(_BIG_GAME, rollout_len=100),
}


def resolve(config: TrainConfig) -> TrainConfig:
    """Fill the game defaults and check every setting; raises ``ValueError`` with a
    clear message, before anything is compiled."""
    from gemsjax import curricula

    if config.env not in envs_jax.registered():
        raise ValueError(
            f"unknown game {config.env!r}; known games: {', '.join(envs_jax.registered())}"
        )
    if config.algo not in curricula.registered():
        raise ValueError(
            f"unknown algorithm {config.algo!r}; known: {', '.join(curricula.registered())}"
        )
    game = GAME_DEFAULTS.get(config.env, GAME_DEFAULTS["pong"])
    try:
        spec = make_env(config).spec
    except (TypeError, ValueError) as e:  # unknown option, or a value of the wrong kind
        raise ValueError(f"--env-options: {e}") from None
    rollout_len = config.rollout_len or min(game["rollout_len"], spec.max_steps)
    ppo = dataclasses.replace(
        config.ppo,
        hidden=tuple(config.ppo.hidden or game["hidden"]),
        activation=config.ppo.activation or game["activation"],
    )
    b = config.baselines
    scenarios = config.scenarios if config.scenarios is not None else game["scenarios"]
    baselines = dataclasses.replace(
        b,
        psro_match_times=b.psro_match_times or game["match_times"],
        psro_eval_chunk=(
            b.psro_eval_chunk
            if b.psro_eval_chunk is not None
            else (16 if jax.default_backend() == "cpu" else 64)
        ),
        gc_eval_size=b.gc_eval_size or scenarios,
        spdl_penalty=b.spdl_penalty if b.spdl_penalty is not None else game["penalty"],
    )
    cfg = dataclasses.replace(
        config,
        env_options=tuple(config.env_options),
        scenarios=scenarios,
        baselines=baselines,
        rollout_len=rollout_len,
        rollouts_per_epoch=config.rollouts_per_epoch or math.ceil(spec.max_steps / rollout_len),
        snapshot_every=(
            config.snapshot_every if config.snapshot_every is not None else game["snapshot_every"]
        ),
        ppo=ppo,
    )
    _check(cfg, spec)
    return cfg


def _check(c: TrainConfig, spec) -> None:
    def need(ok: bool, msg: str):
        if not ok:
            raise ValueError(msg)

    need(c.steps >= 1, f"--steps must be >= 1, got {c.steps}")
    need(c.num_seeds >= 1, f"--num-seeds must be >= 1, got {c.num_seeds}")
    need(c.scenarios >= 1, f"--scenarios (the curriculum size) must be >= 1, got {c.scenarios}")
    need(c.envs_per_scenario >= 1, f"--envs-per-scenario must be >= 1, got {c.envs_per_scenario}")
    need(c.rollout_len >= 1, f"--rollout-len must be >= 1, got {c.rollout_len}")
    need(c.rollouts_per_epoch >= 1, "--rollouts-per-epoch must be >= 1")
    need(
        c.rollout_len * c.rollouts_per_epoch >= spec.max_steps,
        f"an epoch of {c.rollout_len * c.rollouts_per_epoch} steps per env is shorter than "
        f"{c.env}'s episode limit ({spec.max_steps}): some scenarios would finish no "
        "episode; raise --rollout-len or --rollouts-per-epoch",
    )
    need(0.0 <= c.mutation_rate <= 1.0, f"--mutation-rate must be in [0, 1], got {c.mutation_rate}")
    need(c.genopt_rows >= 1, f"--genopt-rows must be >= 1, got {c.genopt_rows}")
    _check_genopt_grad(c, need)
    need(c.library_capacity >= 1, f"--library-capacity must be >= 1, got {c.library_capacity}")
    need(c.epochs_per_chunk >= 1, "--epochs-per-chunk must be >= 1")
    need(c.scan_unroll >= 1, f"--scan-unroll must be >= 1, got {c.scan_unroll}")
    need(c.snapshot_every >= 0, f"--snapshot-every must be >= 0, got {c.snapshot_every}")
    need(c.devices is None or c.devices >= 1, f"--devices must be >= 1, got {c.devices}")
    need(c.log_every_chunks >= 1, "--log-every-chunks must be >= 1")
    b = c.baselines
    need(b.psro_match_times >= 1, "--baselines.psro-match-times must be >= 1")
    need(b.psro_solver_iters >= 1, "--baselines.psro-solver-iters must be >= 1")
    need(b.psro_eval_chunk >= 1, "--baselines.psro-eval-chunk must be >= 1")
    need(b.gc_eval_size >= 1, "--baselines.gc-eval-size must be >= 1")
    need(b.spdl_penalty >= 0, "--baselines.spdl-penalty must be >= 0")
    need(b.spdl_offset >= 0, "--baselines.spdl-offset must be >= 0")
    need(b.spdl_max_kl > 0, "--baselines.spdl-max-kl must be > 0")
    need(b.spdl_init_std > 0, "--baselines.spdl-init-std must be > 0")
    need(b.spdl_opt_steps >= 1, "--baselines.spdl-opt-steps must be >= 1")
    need(b.spdl_lr > 0, "--baselines.spdl-lr must be > 0")
    need(0 <= b.maestro_exploration <= 1, "--baselines.maestro-exploration must be in [0, 1]")
    need(b.maestro_buffer >= 1, "--baselines.maestro-buffer must be >= 1")
    for name in ("plr_replay_prob", "plr_staleness"):
        need(0 <= getattr(b, name) <= 1, f"--baselines.{name.replace('_', '-')} must be in [0, 1]")
    need(b.plr_temperature > 0, "--baselines.plr-temperature must be > 0")
    p = c.ppo
    need(p.lr > 0, f"--ppo.lr must be > 0, got {p.lr}")
    need(0.0 <= p.gamma <= 1.0, f"--ppo.gamma must be in [0, 1], got {p.gamma}")
    need(0.0 <= p.gae_lambda <= 1.0, f"--ppo.gae-lambda must be in [0, 1], got {p.gae_lambda}")
    need(p.clip_eps > 0, "--ppo.clip-eps must be > 0")
    need(p.update_epochs >= 1, "--ppo.update-epochs must be >= 1")
    need(p.num_minibatches >= 1, "--ppo.num-minibatches must be >= 1")
    n = c.batch_envs * c.rollout_len * spec.team_size
    need(
        n % p.num_minibatches == 0,
        f"a rollout's {n} ego samples do not split into {p.num_minibatches} minibatches",
    )
    need(all(h >= 1 for h in p.hidden), f"--ppo.hidden widths must be >= 1, got {p.hidden}")
    need(
        p.activation in ("relu", "tanh"),
        f"--ppo.activation must be relu or tanh, got {p.activation!r}",
    )


GENOPT_GRAD_ALGOS = ("gems", "gems_noregret", "gems_novic", "gems_nocrossover")
"""Methods whose curriculum plays evolved GenOpt tables (--genopt-grad-steps)."""


def _check_genopt_grad(c: TrainConfig, need) -> None:
    from gemsjax.differentiable import differentiable_games

    steps = c.genopt_grad_steps
    need(
        not isinstance(steps, bool) and isinstance(steps, int) and steps >= 0,
        f"--genopt-grad-steps must be an integer >= 0, got {steps!r}",
    )
    need(c.genopt_grad_lr > 0, f"--genopt-grad-lr must be > 0, got {c.genopt_grad_lr}")
    if steps:
        need(
            c.algo in GENOPT_GRAD_ALGOS,
            f"--genopt-grad-steps refines GEMS's GenOpt tables; --algo {c.algo} plays none "
            f"(use one of {', '.join(GENOPT_GRAD_ALGOS)})",
        )
        need(
            c.env in differentiable_games(),
            f"--genopt-grad-steps needs a differentiable pure-JAX game "
            f"({', '.join(differentiable_games())}), got {c.env}",
        )

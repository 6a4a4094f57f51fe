"""Typed, frozen configuration of a training run.

Defaults come from the paper (Table 8 for the learner, Table 9 for the curricula)
where it gives them. ``None`` means "the game's default": :func:`resolve` fills
every such field once, when a run is made, from the game's
:class:`envs_jax.TrainDefaults` and the method's options, and the run folder
keeps the resolved configuration, so a run reads the same on any machine. Every
field is a ``train.py`` flag.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import json
import math
import typing
from typing import Any

import jax

import envs_jax
from gemsjax import curricula
from gemsjax.curricula.base import check_type
from gemsjax.differentiable import differentiable_games, is_differentiable
from gemsjax.learners import LEARNERS, PPOConfig, SACConfig
from gemsjax.learners.sac import num_updates as sac_updates

INT32_MAX = 2**31 - 1
"""The trainer counts env steps per seed in int32."""
SEED_LIMIT = 2**32
"""PRNG seeds are 32-bit: seed + i must stay below this, or two runs share a key."""
OPPONENT_ROWS = ("gather", "carry")
"""The values of ``TrainConfig.opponent_rows``."""
RESUME_OVERRIDES = (
    "steps",
    "ppo.lr",
    "sac.lr",
    "quiet",
    "log_every_chunks",
    "epochs_per_chunk",
    "opponent_rows",
)
"""The settings ``--resume`` may change (recorded in the run's config.json): the
budget, the learning rate, how the run reports and how the pool gives its envs
their opponents (the same training either way). Everything else is the run's."""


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
    gems_novic, gems_noop (paper 5.3); selfplay (plain self-play, a reference);
    gemsjax.curricula.registered()."""
    algo_options: tuple[str, ...] = ()
    """Options of the method as KEY=VALUE, e.g. match_times=10 for psro (each
    method's config in gemsjax/curricula/: PSROConfig, GCConfig, SPDLConfig,
    LevelReplayConfig, GEMSConfig). Saved with the run, every option filled in."""
    imports: tuple[str, ...] = ()
    """Python modules to import before the run is made (games and methods of your
    own that call envs_jax.register / gemsjax.curricula.register); saved with the
    run, so evaluation and resume import them too."""
    steps: int = 300_000
    """Budget of trained env steps per seed (paper: 7e6; 3.5e6 SimpleAdversary). The
    default is the quick start's, traded for time: 30 generations of Pong (Table 9's
    1e4 steps) at the paper's batch and network, under a minute on an idle 2-core
    CPU with compilation, enough to beat a random paddle clearly, far from the
    agent the paper's budget trains."""
    seed: int = 0
    """Seed of the first run; run i uses seed + i."""
    num_seeds: int = 1
    """Independent runs trained at once in one vmapped program."""
    out: str | None = None
    """Run folder; None: a new runs/<env>-<algo>-<time>-<random suffix>."""
    resume: str | None = None
    """Resume the run in this folder from its last good checkpoint. The folder's
    config.json decides the run; only --steps (a larger budget extends a finished
    run), --ppo.lr, --quiet, --log-every-chunks and --epochs-per-chunk may be given
    with it, and are recorded there."""
    scenarios: int | None = None
    """Curriculum size M_train (paper Table 9: 200; 300 for ACM and Ant)."""
    envs_per_scenario: int = 1
    """Parallel envs that play each scenario (the batch is scenarios x this)."""
    rollout_len: int | None = None
    """Env steps between PPO updates; None: the game's (50 Pong and Volley, 25
    SimpleAdversary, 100 Ant and ACM)."""
    rollouts_per_epoch: int | None = None
    """PPO updates per epoch; None: enough steps for every scenario to finish an
    episode (ceil(max_steps / rollout_len)) with --epoch-steps 0, else what
    --epoch-steps makes (it is derived then: give one or the other)."""
    epoch_steps: int | None = None
    """Trained env steps per seed between two generations (the curriculum's next
    population, the ego's checkpoint into the library, a metrics row); None: the
    game's (paper Table 9's checkpoint interval, which appendix D makes the
    curriculum's too: 1e4 Pong, Volley; 5e4 Ant; 5e3 SimpleAdversary, ours; ACM 0).
    N > 0: a pool of envs (--pool-envs; default scenarios x envs-per-scenario) plays
    on across generations; an env whose episode ends takes the next scenario of the
    current population, and a scenario's outcome G counts only the whole episodes it
    issued and that ended in its generation (gemsjax.trainer). A generation is
    rollouts_per_epoch rollouts of rollout_len steps of every env: rollout_len is
    the game's (at most N / envs), the rollouts the nearest whole number, so the
    interval is rounded to whole rollouts (the run's first line says by how much).
    Where an env plays fewer steps a generation than an episode lasts (Pong's
    default: 50 of up to 300), most episodes end in a later generation and count for
    no scenario (carried_episodes), and few scenarios get an outcome (scored_share;
    docs/training.md): a smaller --pool-envs helps. 0: a generation plays every
    scenario from its start for a whole episode limit (rollout_len x
    rollouts_per_epoch steps), the layout before this option."""
    pool_envs: int | None = None
    """With --epoch-steps N > 0: the envs of the pool; None: scenarios x
    envs-per-scenario (every scenario starts in the first wave of a generation).
    An env steps N / pool_envs times a generation, so a smaller pool plays more
    of its episodes from start to end inside the generation that issued them:
    with P envs and episodes of L steps about P x L of a generation's N steps
    are in episodes it cannot credit (begun before it or running on after it).
    The paper's learner steps one env at a time, so nearly every episode counts
    there. A pool smaller than the population plays the queue in a random order
    drawn each generation (which scenarios go unplayed is then chance, not their
    index). 0 epoch steps: must be unset."""
    checkpoint_steps: int | None = None
    """With --epoch-steps 0: trained env steps per seed between checkpoints into
    the library, apart from the generations. The ego's actor joins the library at
    the end of each rollout that reaches a multiple of it, so a generation (one
    whole episode limit of every scenario) may write several, and the next
    population draws from all of them; this is the schedule of the authors'
    published code (docs/training.md), which saves a checkpoint every fixed
    number of steps and makes the next population once every scenario of the
    current one has been played. Must be at least one rollout's env steps
    (rollout_len x scenarios x envs-per-scenario). None: one checkpoint a
    generation, at its end. Every method takes it (PSRO plays a payoff row for
    each new checkpoint, MAESTRO starts a co-player for each); --epoch-steps N > 0
    refuses it (a checkpoint with each generation there)."""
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
    library_capacity: int | None = None
    """Checkpoints the opponent library holds; past that many it is a ring, each
    new checkpoint replacing the oldest (and an inherited opponent gene then plays
    whichever checkpoint sits in its slot). None: every checkpoint the run writes,
    as the paper's library (library_slots: one per epoch and the initial policy),
    fixed when the run is made and kept in config.json. A capacity that holds
    every checkpoint grows with the budget when --resume --steps extends the run;
    one that holds fewer is announced with a warning before training."""
    genopt_prob: float | None = 0.5
    """Probability that a random scenario's opponent is GenOpt, the rest uniform over
    the library's filled checkpoints: wherever scenarios are drawn at random (GEMS's
    first population and mutation partners, gems_nogenetic's new levels). None:
    uniform over GenOpt and the checkpoints, GenOpt's share 1/(size + 1), falling as
    the library fills, as the authors' published code draws it. The paper states no
    prior; 0.5 is what the uniform draw gives at the start (a library of the initial
    policy alone, so the first population is drawn the same), and it stays there, so
    GenOpt's inflow through mutation does not fade to 1/(size + 1) (under 1% past
    100 generations with a library of every checkpoint) and its share of the
    population is left to selection. Methods without GenOpt (gems_nogenopt, the
    baselines) never draw it."""
    devices: int | None = None
    """Devices to spread the seeds (or, when they do not divide, the scenarios) over;
    None: every visible device. See gemsjax.parallel."""
    distributed: bool = False
    """Call jax.distributed.initialize() first (several hosts: run the same command
    on each; see docs/performance.md)."""
    deterministic: bool = False
    """XLA's deterministic GPU ops, so that two runs of one command give the same
    agent bit for bit (on a GPU they otherwise drift apart from the first update:
    reductions run in no fixed order); a CPU run is reproducible either way. It
    costs training speed (docs/performance.md measures how much). Applied before
    JAX starts; a process that has already computed with JAX refuses it."""
    epochs_per_chunk: int | None = None
    """Epochs per compiled call (between progress lines and checkpoints). None: 5
    on a CPU; on an accelerator a twentieth of the run's epochs (at least 5), no
    more than one snapshot interval holds, so that no interim mark is skipped: a
    GPU call of a small run is short, and each costs a dispatch and a metrics
    transfer (docs/performance.md measures what the calls cost)."""
    scan_unroll: int = 1
    """Iterations unrolled per loop trip in the rollout's env-step scan, PPO's
    minibatch scan and SAC's gradient-step scan (lax.scan's unroll): on a GPU a
    small run is bound by loop trips (one seed of Pong: 35,100 env steps and 22,464
    Adam steps in sequence), so unrolling cuts that at the price of a longer
    compile; the same computation."""
    opponent_rows: str | None = None
    """How the pool (``--epoch-steps`` > 0) gives each env its opponent's
    parameters at every env step: "gather" takes every env's row from the library
    at every step; "carry" takes them once a rollout, carries them through its
    steps and takes again only the rows of the envs that start a new scenario, in
    a loop whose trip count depends on the step (on a GPU such a loop reads its
    count back to the host at every step). The same training bit for bit. None:
    "carry" on a CPU (about 17% less training time at Pong's defaults), "gather"
    elsewhere (on an H200 "carry" took 6% more, docs/performance.md)."""
    snapshot_every: int | None = None
    """Save every seed's ego actor into snapshots/ each time this many env steps
    per seed have passed (at the end of the chunk that crosses the mark), for the
    interim round robins of paper 4.3; None: the game's (5e5; 2.5e5
    SimpleAdversary); 0: none."""
    log_every_chunks: int = 1
    """Print a progress line every this many chunks."""
    quiet: bool = False
    """No progress lines."""
    final_games: int = 100
    """Games every seed's final agent plays against each of the game's reference
    players (random, zero-action, scripted where the game has one) after training,
    sides balanced, deterministic ego: the W:T:L table printed at the end and saved
    as final.md and final.json, with the untrained agent's row; 0: none."""
    tensorboard: bool = True
    """TensorBoard event files in tb/seed_<s>/ (a scalar per metric, step = env
    steps per seed); needs tensorboardX, else a warning and the run goes on."""
    curves: bool = True
    """Draw the run's training curves (metrics.jsonl's panels against env steps per
    seed) into curves.png when it ends: about a second, matplotlib."""
    wandb: bool = False
    """Log the metrics to Weights & Biases as well (project: $WANDB_PROJECT, else
    gemsjax); needs the wandb package."""
    learner: str = "ppo"
    """Strategy explorer: ppo, sac, or paper (the paper's for the game, section 4.2:
    SAC for Pong, Volley, ACM and SimpleAdversary, PPO for Ant; Table 8's settings
    are each learner's defaults). PPO is the default because it is fast on a CPU:
    SAC at the paper's one gradient step per env step makes 7e6 sequential
    updates in a 7e6-step run, a GPU setting (docs/performance.md)."""
    ppo: PPOConfig = PPOConfig()
    sac: SACConfig = SACConfig()

    # -- derived sizes ---------------------------------------------------------
    @property
    def population_envs(self) -> int:
        """Envs of one pass over the population: scenarios x envs-per-scenario."""
        return self.scenarios * self.envs_per_scenario

    @property
    def batch_envs(self) -> int:
        """Envs that step at once: the pool's with --epoch-steps, else one pass."""
        if self.epoch_steps and self.pool_envs is not None:
            return self.pool_envs
        return self.population_envs

    @property
    def steps_per_epoch(self) -> int:
        """Trained env steps per epoch per seed."""
        return self.batch_envs * self.rollout_len * self.rollouts_per_epoch

    @property
    def learner_config(self) -> PPOConfig | SACConfig:
        """The options of the run's learner (``ppo`` or ``sac``)."""
        return self.sac if self.learner == "sac" else self.ppo

    @property
    def hidden(self) -> tuple[int, ...]:
        """Hidden widths of the run's networks (its learner's)."""
        return tuple(self.learner_config.hidden or ())

    @property
    def num_epochs(self) -> int:
        return max(1, -(-self.steps // self.steps_per_epoch))  # exact for any int

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        ppo = dict(d.pop("ppo", {}))
        sac = dict(d.pop("sac", {}))
        for sub in (ppo, sac):
            if sub.get("hidden") is not None:
                sub["hidden"] = tuple(sub["hidden"])
        # A run made before genopt_prob existed drew GenOpt uniformly with the
        # checkpoints: it resumes as it was made.
        d.setdefault("genopt_prob", None)
        # A run made before epoch_steps existed trained whole-episode epochs.
        d.setdefault("epoch_steps", 0)
        for name in ("env_options", "algo_options", "imports"):
            if name in d:
                d[name] = tuple(d[name])
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown configuration field(s): {sorted(unknown)}")
        return TrainConfig(**d, ppo=PPOConfig(**ppo), sac=SACConfig(**sac))

    def method_options(self) -> Any:
        """The method's config (its dataclass) from ``algo_options``."""
        return curricula.method(self.algo).options(self.algo_options)


def field_paths() -> list[str]:
    """Every setting of a run by its dotted name: ``"env"``, ..., ``"ppo.lr"``."""
    out = []
    subs = {"ppo": PPOConfig, "sac": SACConfig}
    for f in dataclasses.fields(TrainConfig):
        if f.name in subs:
            out += [f"{f.name}.{g.name}" for g in dataclasses.fields(subs[f.name])]
        else:
            out.append(f.name)
    return out


def get_field(config: TrainConfig, path: str) -> Any:
    """The setting ``path`` (a name of :func:`field_paths`) of ``config``."""
    value: Any = config
    for part in path.split("."):
        value = getattr(value, part)
    return value


def replace_field(config: TrainConfig, path: str, value: Any) -> TrainConfig:
    """``config`` with the setting ``path`` set to ``value``."""
    head, _, rest = path.partition(".")
    if rest:
        return dataclasses.replace(
            config, **{head: dataclasses.replace(getattr(config, head), **{rest: value})}
        )
    return dataclasses.replace(config, **{head: value})


def flag_name(path: str) -> str:
    """The command-line flag of a setting: ``"ppo.gae_lambda"`` -> ``--ppo.gae-lambda``."""
    return "--" + ".".join(p.replace("_", "-") for p in path.split("."))


def identity(config: TrainConfig) -> dict[str, Any]:
    """What makes a run the run it is: every setting but the ones ``--resume`` may
    change and where the folder is. Checkpoints and agent files carry it (as JSON
    values), so a file of another run is told apart before it is used."""
    skip = set(RESUME_OVERRIDES) | {"out", "resume"}
    return {p: json.loads(json.dumps(get_field(config, p))) for p in field_paths() if p not in skip}


def library_slots(config: TrainConfig) -> int:
    """Checkpoints a run adds to its library: the initial policy, then one per
    epoch (generation), or with --checkpoint-steps one per multiple of it that a
    rollout's end reaches (the rollouts tile the run, each at most one interval
    long, so every multiple up to the run's last step is reached once). A library
    of this capacity never overwrites one."""
    if config.checkpoint_steps:
        return config.num_epochs * config.steps_per_epoch // config.checkpoint_steps + 1
    return config.num_epochs + 1


def default_chunk(config: TrainConfig, backend: str) -> int:
    """``--epochs-per-chunk``'s default on ``backend`` (see the field)."""
    if backend == "cpu":
        return 5
    chunk = max(5, config.num_epochs // 20)
    if config.snapshot_every:
        chunk = min(chunk, max(1, config.snapshot_every // config.steps_per_epoch))
    return chunk


def library_overwrites(config: TrainConfig) -> str | None:
    """What a resolved run's library ring will overwrite, said for people; None
    when it holds every checkpoint the run writes."""
    cap, slots = config.library_capacity, library_slots(config)
    if cap >= slots:
        return None
    return (
        f"library capacity {cap} < {slots} checkpoints this run writes: from epoch {cap} on, "
        "new checkpoints replace old ones and inherited opponent genes point at other "
        "checkpoints (leave --library-capacity unset to keep every checkpoint)"
    )


def env_kwargs(config: TrainConfig) -> dict[str, Any]:
    """``config.env_options`` as keyword arguments of ``envs_jax.make``; each value
    read as a Python literal (else as text) and checked against the type of the
    game's field, so a wrong value is named here, not deep in a compiled program."""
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
    game = envs_jax.factory(config.env)
    if dataclasses.is_dataclass(game):
        try:
            hints = typing.get_type_hints(game)
        except Exception:  # a game's annotation that does not resolve: leave it to the game
            hints = {}
        fields = {f.name for f in dataclasses.fields(game) if f.init}
        for key, value in out.items():
            if key in fields and key in hints:  # unknown keys: envs_jax.make names them
                out[key] = check_type(f"{config.env} option {key}", value, hints[key])
    return out


def make_env(config: TrainConfig) -> envs_jax.Env:
    """The game of a run: ``config.env`` with ``config.env_options``."""
    return envs_jax.make(config.env, **env_kwargs(config))


def import_plugins(modules) -> None:
    """Import the modules a run names in ``imports`` (their ``register`` calls)."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise ValueError(f"--import {name}: {e}") from None


def resolve(config: TrainConfig) -> TrainConfig:
    """Fill the game's defaults and the method's options and check every setting;
    raises ``ValueError`` with a clear message, before anything is compiled.
    Resolving a resolved configuration changes nothing."""
    import_plugins(config.imports)
    if config.env not in envs_jax.registered():
        raise ValueError(
            f"unknown game {config.env!r}; known games: {', '.join(envs_jax.registered())}"
        )
    if config.algo not in curricula.registered():
        raise ValueError(
            f"unknown algorithm {config.algo!r}; known: {', '.join(curricula.registered())}"
        )
    try:
        env = make_env(config)
    except (TypeError, ValueError) as e:  # unknown option, or a value of the wrong kind
        raise ValueError(f"--env-options: {e}") from None
    spec, game = env.spec, env.defaults
    # 0 is a value the user gave (and refused below), not "the game's default".
    for name in ("rollout_len", "rollouts_per_epoch"):
        value = getattr(config, name)
        if value is not None and not value >= 1:
            raise ValueError(f"{flag_name(name)} must be >= 1, got {value}")
    epoch_steps = config.epoch_steps if config.epoch_steps is not None else game.epoch_steps
    if isinstance(epoch_steps, bool) or not isinstance(epoch_steps, int) or epoch_steps < 0:
        raise ValueError(
            f"--epoch-steps must be an integer >= 0 (0: a whole episode limit a "
            f"generation), got {epoch_steps!r}"
        )
    if epoch_steps and not env.persistent_state:
        raise ValueError(
            f"--epoch-steps {epoch_steps}: {config.env}'s env states live outside JAX "
            "(host simulators), so they cannot play on from one generation, compiled chunk "
            "or resume to the next; use --epoch-steps 0 (a whole episode limit a generation)"
        )
    scenarios = config.scenarios if config.scenarios is not None else game.scenarios
    rollout_len = (
        config.rollout_len
        if config.rollout_len is not None
        else min(game.rollout_len, spec.max_steps)
    )
    rollouts = config.rollouts_per_epoch
    pool_envs = config.pool_envs
    if pool_envs is not None and (
        isinstance(pool_envs, bool) or not isinstance(pool_envs, int) or pool_envs < 1
    ):
        raise ValueError(f"--pool-envs must be an integer >= 1, got {pool_envs!r}")
    if pool_envs is not None and not epoch_steps:
        raise ValueError(
            f"--pool-envs {pool_envs}: only a pool (--epoch-steps > 0) has one; with "
            "--epoch-steps 0 every scenario's envs play it (--envs-per-scenario)"
        )
    if epoch_steps:
        if pool_envs is None and isinstance(scenarios, int):
            pool_envs = scenarios * config.envs_per_scenario
        rollout_len, rollouts = _pool_sizes(config, epoch_steps, pool_envs, game.rollout_len, spec)
    elif rollouts is None:
        rollouts = math.ceil(spec.max_steps / rollout_len)
    if config.learner not in LEARNERS + ("paper",):
        raise ValueError(
            f"unknown learner {config.learner!r}; known: {', '.join(LEARNERS + ('paper',))}"
        )
    learner = game.paper_learner if config.learner == "paper" else config.learner
    ppo = dataclasses.replace(
        config.ppo,
        hidden=tuple(config.ppo.hidden or game.hidden),
        activation=config.ppo.activation or game.activation,
        update_epochs=(
            config.ppo.update_epochs
            if config.ppo.update_epochs is not None
            else game.ppo_update_epochs
        ),
        num_minibatches=(
            config.ppo.num_minibatches
            if config.ppo.num_minibatches is not None
            else game.ppo_minibatches
        ),
    )
    sac = dataclasses.replace(
        config.sac,
        hidden=tuple(config.sac.hidden or game.hidden),
        activation=config.sac.activation or game.activation,
        batch_size=(
            config.sac.batch_size if config.sac.batch_size is not None else game.sac_batch_size
        ),
    )
    options = config.method_options()
    if hasattr(options, "check"):
        options.check()
    if hasattr(options, "resolved"):
        options = options.resolved(env, scenarios, jax.default_backend())
    cfg = dataclasses.replace(
        config,
        env_options=tuple(config.env_options),
        algo_options=curricula.options_items(options),
        imports=tuple(config.imports),
        scenarios=scenarios,
        rollout_len=rollout_len,
        rollouts_per_epoch=rollouts,
        epoch_steps=epoch_steps,
        pool_envs=pool_envs,
        snapshot_every=(
            config.snapshot_every if config.snapshot_every is not None else game.snapshot_every
        ),
        opponent_rows=config.opponent_rows
        or ("carry" if jax.default_backend() == "cpu" else "gather"),
        learner=learner,
        ppo=ppo,
        sac=sac,
    )
    # The budget decides (the epochs are known now; an empty epoch is refused below).
    if cfg.library_capacity is None and cfg.steps_per_epoch >= 1:
        cfg = dataclasses.replace(cfg, library_capacity=library_slots(cfg))
    if cfg.epochs_per_chunk is None and cfg.steps_per_epoch >= 1:
        cfg = dataclasses.replace(cfg, epochs_per_chunk=default_chunk(cfg, jax.default_backend()))
    _check(cfg, env)
    return cfg


def _pool_sizes(config: TrainConfig, epoch_steps: int, envs, game_len: int, spec):
    """``(rollout_len, rollouts_per_epoch)`` of a generation of about ``epoch_steps``
    env steps: every env steps ``epoch_steps / envs`` times (rounded, at least
    once) in rollouts of the given length, else the game's (cut to that many
    steps), as many as come nearest. The learner's batch is kept over the exact
    interval: Ant's Table 8 rollout (36,900 steps) makes its 5e4 one rollout."""
    if not (isinstance(envs, int) and envs >= 1):
        return config.rollout_len or 1, config.rollouts_per_epoch or 1  # refused by _check
    per_env = max(1, (epoch_steps + envs // 2) // envs)
    rollout_len = config.rollout_len or min(game_len, spec.max_steps, per_env)
    rollouts = max(1, (per_env + rollout_len // 2) // rollout_len)
    if config.rollouts_per_epoch is not None and config.rollouts_per_epoch != rollouts:
        raise ValueError(
            f"--rollouts-per-epoch {config.rollouts_per_epoch}: with --epoch-steps "
            f"{epoch_steps} a generation is {rollouts} rollout(s) of {rollout_len} steps "
            f"of the {envs} envs; leave --rollouts-per-epoch unset, or give "
            "--epoch-steps 0 to set it (a whole episode limit a generation)"
        )
    return rollout_len, rollouts


def epoch_layout(config: TrainConfig) -> str:
    """A resolved run's generation in words, for its first progress line."""
    c = config
    steps = c.rollout_len * c.rollouts_per_epoch
    if not c.epoch_steps:
        return f"{c.scenarios} scenarios x {c.envs_per_scenario} envs x {steps} steps"
    sizes = (
        f"{c.scenarios} scenarios, a pool of {c.batch_envs} envs x {steps} steps "
        "playing on across generations"
    )
    if c.steps_per_epoch != c.epoch_steps:
        sizes += f"; the whole rollouts nearest --epoch-steps {c.epoch_steps:,}"
    return sizes


def _check(c: TrainConfig, env) -> None:
    spec = env.spec

    def need(ok: bool, msg: str):
        if not ok:
            raise ValueError(msg)

    need(c.steps >= 1, f"--steps must be >= 1, got {c.steps}")
    need(c.num_seeds >= 1, f"--num-seeds must be >= 1, got {c.num_seeds}")
    need(
        0 <= c.seed and c.seed + c.num_seeds <= SEED_LIMIT,
        f"--seed must be in [0, 2**32 - num_seeds] = [0, {SEED_LIMIT - c.num_seeds}] "
        f"(PRNG seeds are 32-bit), got {c.seed}",
    )
    need(c.scenarios >= 1, f"--scenarios (the curriculum size) must be >= 1, got {c.scenarios}")
    need(c.envs_per_scenario >= 1, f"--envs-per-scenario must be >= 1, got {c.envs_per_scenario}")
    need(c.rollout_len >= 1, f"--rollout-len must be >= 1, got {c.rollout_len}")
    need(c.rollouts_per_epoch >= 1, "--rollouts-per-epoch must be >= 1")
    total = c.num_epochs * c.steps_per_epoch
    need(
        total <= INT32_MAX,
        f"--steps {c.steps:,}: {c.num_epochs:,} epochs of {c.steps_per_epoch:,} env steps "
        f"make {total:,} env steps per seed, over the trainer's int32 step counter "
        f"(at most {INT32_MAX:,})",
    )
    # Only whole-episode epochs need it: a pool's episodes run on into the next
    # generation (--epoch-steps).
    need(
        c.epoch_steps > 0 or c.rollout_len * c.rollouts_per_epoch >= spec.max_steps,
        f"an epoch of {c.rollout_len * c.rollouts_per_epoch} steps per env is shorter than "
        f"{c.env}'s episode limit ({spec.max_steps}): some scenarios would finish no "
        "episode; raise --rollout-len or --rollouts-per-epoch, or give --epoch-steps "
        "(generations of a pool of envs, whose episodes run on across them)",
    )
    _check_checkpoint_steps(c, need)
    need(0.0 <= c.mutation_rate <= 1.0, f"--mutation-rate must be in [0, 1], got {c.mutation_rate}")
    need(c.genopt_rows >= 1, f"--genopt-rows must be >= 1, got {c.genopt_rows}")
    _check_genopt_grad(c, env, need)
    cap = c.library_capacity
    need(
        not isinstance(cap, bool) and isinstance(cap, int) and cap >= 1,
        f"--library-capacity must be an integer >= 1 (or unset: every checkpoint), got {cap!r}",
    )
    prob = c.genopt_prob
    need(
        prob is None
        or (not isinstance(prob, bool) and isinstance(prob, int | float) and 0.0 <= prob <= 1.0),
        f"--genopt-prob must be a probability in [0, 1] (or None: uniform over GenOpt and "
        f"the checkpoints), got {prob!r}",
    )
    need(c.epochs_per_chunk is None or c.epochs_per_chunk >= 1, "--epochs-per-chunk must be >= 1")
    need(c.scan_unroll >= 1, f"--scan-unroll must be >= 1, got {c.scan_unroll}")
    need(
        c.opponent_rows in OPPONENT_ROWS,
        f"--opponent-rows must be one of {', '.join(OPPONENT_ROWS)}, got {c.opponent_rows!r}",
    )
    need(c.snapshot_every >= 0, f"--snapshot-every must be >= 0, got {c.snapshot_every}")
    need(c.devices is None or c.devices >= 1, f"--devices must be >= 1, got {c.devices}")
    need(c.log_every_chunks >= 1, "--log-every-chunks must be >= 1")
    need(c.final_games >= 0, f"--final-games must be >= 0, got {c.final_games}")
    if c.learner == "sac":
        _check_sac(c, need)
    else:
        _check_ppo(c, spec, need)


def _check_checkpoint_steps(c: TrainConfig, need) -> None:
    cs = c.checkpoint_steps
    if cs is None:
        return
    need(
        not isinstance(cs, bool) and isinstance(cs, int) and cs >= 1,
        f"--checkpoint-steps must be an integer >= 1 (or unset: one a generation), got {cs!r}",
    )
    need(
        not c.epoch_steps,
        f"--checkpoint-steps {cs:,} needs --epoch-steps 0 (whole-episode generations); "
        f"with --epoch-steps {c.epoch_steps:,} each generation writes its checkpoint",
    )
    rollout = c.rollout_len * c.population_envs
    need(
        cs >= rollout,
        f"--checkpoint-steps {cs:,} is shorter than a rollout ({c.rollout_len} steps x "
        f"{c.population_envs} envs = {rollout:,} env steps), the most often a checkpoint "
        "can be written",
    )


def _check_ppo(c: TrainConfig, spec, need) -> None:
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


def _check_sac(c: TrainConfig, need) -> None:
    s = c.sac
    need(s.lr > 0, f"--sac.lr must be > 0, got {s.lr}")
    need(0.0 <= s.gamma <= 1.0, f"--sac.gamma must be in [0, 1], got {s.gamma}")
    need(0.0 < s.tau <= 1.0, f"--sac.tau must be in (0, 1], got {s.tau}")
    need(s.batch_size >= 1, f"--sac.batch-size must be >= 1, got {s.batch_size}")
    need(s.replay_size >= 1, f"--sac.replay-size must be >= 1, got {s.replay_size}")
    need(s.start_steps >= 0, f"--sac.start-steps must be >= 0, got {s.start_steps}")
    need(s.update_after >= 0, f"--sac.update-after must be >= 0, got {s.update_after}")
    need(s.init_alpha > 0, f"--sac.init-alpha must be > 0, got {s.init_alpha}")
    need(0.0 <= s.gae_lambda <= 1.0, f"--sac.gae-lambda must be in [0, 1], got {s.gae_lambda}")
    per_rollout = c.batch_envs * c.rollout_len
    updates = sac_updates(s, per_rollout)
    need(
        s.updates_per_step > 0 and updates >= 1,
        f"--sac.updates-per-step {s.updates_per_step}: a rollout of {per_rollout:,} env "
        "steps (--scenarios x --envs-per-scenario x --rollout-len) would make "
        f"{updates} gradient steps; it must make at least 1",
    )
    need(all(h >= 1 for h in s.hidden), f"--sac.hidden widths must be >= 1, got {s.hidden}")
    need(
        s.activation in ("relu", "tanh"),
        f"--sac.activation must be relu or tanh, got {s.activation!r}",
    )


def _check_genopt_grad(c: TrainConfig, env, need) -> None:
    steps = c.genopt_grad_steps
    need(
        not isinstance(steps, bool) and isinstance(steps, int) and steps >= 0,
        f"--genopt-grad-steps must be an integer >= 0, got {steps!r}",
    )
    need(c.genopt_grad_lr > 0, f"--genopt-grad-lr must be > 0, got {c.genopt_grad_lr}")
    if steps:
        refinable = [n for n in curricula.registered() if curricula.method(n).refinable]
        need(
            curricula.method(c.algo).refinable,
            f"--genopt-grad-steps refines evolved GenOpt tables; --algo {c.algo} plays none "
            f"(use one of {', '.join(refinable)})",
        )
        need(
            is_differentiable(env),
            f"--genopt-grad-steps needs a differentiable pure-JAX game "
            f"({', '.join(differentiable_games())}), got {c.env}",
        )

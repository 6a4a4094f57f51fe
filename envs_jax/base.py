"""The environment contract shared by every game.

An environment is a stateless object: its static facts live in ``env.spec`` (an
:class:`EnvSpec`, hashable, so it can be a static argument of ``jax.jit``) and its
configuration in frozen dataclass fields. Everything that changes, the game state
and the scenario's environment parameters ``psi``, is passed in and returned, so
``reset`` and ``step`` are pure functions that ``jit``, ``vmap`` and ``grad``
transform freely, and a curriculum can ``vmap`` over ``psi``.

Contract
--------
``state, obs = env.reset(key, psi)``
    ``psi`` is a float vector ``[spec.psi_dim]`` laid out as ``spec.genes``.
    Values outside a gene's range are clipped into it inside jit, and discrete
    genes are rounded to the nearest integer, so any real vector is a valid
    scenario (documented behaviour: a curriculum never has to be exact).
``state, obs, reward, done, info = env.step(key, state, action)``
    ``obs``: ``[num_agents, obs_dim]``, every agent seeing the game from its own
    side, so one policy can play any seat. ``action``: ``[num_agents, act_dim]``
    in ``[-1, 1]`` (clipped). ``reward``: ``[num_agents]``. ``done``: scalar bool.
    ``info`` holds at least:

    - ``"outcome"``: the ego side's result, +1 win, 0 tie, -1 loss (0 while the
      episode runs);
    - ``"ego"``: bool ``[num_agents]``, the agents the ego policy controls;
    - ``"terminated"``: the game was decided (or ended by its rules);
    - ``"truncated"``: the time limit ``max_steps`` was reached undecided (a tie).

Agents are split into two sides; ``spec.team_size`` is the most agents one side
has (1 for 1v1 games, 2 for SimpleAdversary's good team). Which side the ego plays
is one of the ``psi`` genes, so ``env.ego_mask(psi)`` gives the ego's agents
without running the game.

Games whose physics is large (MJX) or lives outside JAX (JSBSim, through a host
callback) keep the same signatures: their state is any pytree.

Pictures
--------
A 2-D game describes one state as data, ``env.frame(state) -> Frame``: a view
rectangle and a list of shapes (:class:`Circle`, :class:`Rect`, :class:`Line`,
:class:`Text`) in world coordinates, y up, with RGB colours; agents take their
side's colour from :data:`SIDE_COLORS`. No drawing library is involved here:
``gemsjax.render`` paints frames into images. A 3-D game gives its agents' world
positions instead (``env.positions(state)``), for a trajectory plot.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import numbers
from collections.abc import Callable
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Gene(NamedTuple):
    """One environment parameter of a scenario (paper Table 7)."""

    name: str
    low: float
    high: float
    discrete: bool = False


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Static facts of a game: shapes, limits and the layout of ``psi``."""

    name: str
    num_agents: int
    obs_dim: int
    act_dim: int
    max_steps: int
    genes: tuple[Gene, ...]
    team_size: int = 1
    """Most agents on one side (padding size for per-side batches)."""
    role_gene: int = -1
    """Index of the gene that says which side the ego plays."""
    agent_sides: tuple[int, ...] = (0, 1)
    """Side of each agent: the ego controls the agents whose side equals the value
    of the role gene."""

    @property
    def psi_dim(self) -> int:
        return len(self.genes)

    @property
    def psi_low(self) -> np.ndarray:
        return np.array([g.low for g in self.genes], np.float32)

    @property
    def psi_high(self) -> np.ndarray:
        return np.array([g.high for g in self.genes], np.float32)

    @property
    def psi_discrete(self) -> np.ndarray:
        return np.array([g.discrete for g in self.genes], bool)

    @property
    def gene_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.genes)

    def sample_psi(self, key: jax.Array, shape: tuple[int, ...] = ()) -> jax.Array:
        """Uniform scenario parameters: continuous genes uniform over their range,
        discrete genes uniform over the integers of their range."""
        low, high = jnp.asarray(self.psi_low), jnp.asarray(self.psi_high)
        u = jax.random.uniform(key, shape + (self.psi_dim,))
        cont = low + u * (high - low)
        disc = jnp.floor(low + u * (high - low + 1.0))
        return jnp.where(jnp.asarray(self.psi_discrete), jnp.minimum(disc, high), cont)

    def clip_psi(self, psi: jax.Array) -> jax.Array:
        """Clip into the gene ranges; round discrete genes (works inside jit)."""
        psi = jnp.clip(psi, self.psi_low, self.psi_high)
        return jnp.where(jnp.asarray(self.psi_discrete), jnp.round(psi), psi)


class Surrogate(NamedTuple):
    """A game's smooth surrogate of the outcome, for gradients through an episode
    (the outcome itself is a step function of the scenario: zero gradient)."""

    step_value: Callable[[Any, Any, jax.Array, jax.Array], jax.Array]
    """``(state before, state after, reward [N], ego_mask [N]) -> scalar``: one
    step's surrogate, in the ego's view."""
    scale: float = 1.0
    """The surrogate return is ``scale * sum_t step_value``."""


@dataclasses.dataclass(frozen=True)
class TrainDefaults:
    """What a game brings to a training run unless the run says otherwise. The
    values here are the paper's for its small games (Pong, Volley,
    SimpleAdversary); each game overrides what differs."""

    scenarios: int = 200
    """Curriculum size M_train (paper Table 9: 200; 300 for ACM and Ant)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of actor and critic (paper C.2: 256x256; Ant 128x128)."""
    activation: str = "relu"
    """Hidden activation (paper C.2: ReLU; Ant tanh)."""
    rollout_len: int = 50
    """Env steps between learner updates (PPO's rollout, SAC's update interval;
    ours: the paper's SAC updates every step, its PPO every 36,864 samples)."""
    paper_learner: str = "sac"
    """The paper's strategy explorer for the game (section 4.2: SAC; Ant PPO):
    what ``--learner paper`` picks."""
    ppo_update_epochs: int = 8
    """PPO passes over each rollout (ours, 8 x 4 minibatches; Ant 20, Table 8)."""
    ppo_minibatches: int = 4
    """PPO minibatches per pass (ours; Ant 1: the whole batch, Table 8)."""
    sac_batch_size: int = 256
    """SAC samples per gradient step (paper Table 8: 256; ACM 512)."""
    psro_match_times: int = 30
    """PSRO games per payoff-matrix entry (paper Table 9: 30; 10 for ACM and Ant)."""
    spdl_penalty: float = 1.0
    """SPDL penalty proportion zeta (paper Table 9: 1; 0.1 for ACM and Ant)."""
    snapshot_every: int = 500_000
    """Interim evaluation interval in env steps (paper 4.3: 5e5; 2.5e5
    SimpleAdversary)."""
    epoch_steps: int = 10_000
    """Generation interval in trained env steps per seed: the curriculum makes its
    next population and the ego joins the opponent library this often (paper
    Table 9, "checkpoint interval": 1e4 for Pong, Volley and ACM, 5e4 for Ant;
    appendix D: "the same interval of steps as the interval in which curriculum
    is generated"). SimpleAdversary has no column: 5e3, the 1e4 of the other
    small games scaled by its budget (3.5e6 against 7e6 steps, paper 4.3), so a
    run makes the same 700 generations. 0: a generation plays every scenario
    for a whole episode limit (``--epoch-steps 0``)."""


Color = tuple[int, int, int]
"""An RGB colour, each channel 0-255."""

SIDE_COLORS: tuple[Color, Color] = ((40, 100, 220), (220, 60, 40))
"""The colour of each side's agents in a frame: side 0 blue, side 1 red."""


class Circle(NamedTuple):
    """A disc (``width`` 0) or a ring ``width`` pixels wide, centre and radius in
    world units."""

    x: float
    y: float
    radius: float
    color: Color
    width: int = 0


class Rect(NamedTuple):
    """A filled axis-aligned rectangle between two corners, world units."""

    x0: float
    y0: float
    x1: float
    y1: float
    color: Color


class Line(NamedTuple):
    """A segment between two world points, ``width`` pixels wide."""

    x0: float
    y0: float
    x1: float
    y1: float
    color: Color
    width: int = 1


class Text(NamedTuple):
    """A label centred on a world point, ``size`` pixels high."""

    x: float
    y: float
    text: str
    color: Color
    size: int = 12


Shape = Circle | Rect | Line | Text


class Frame(NamedTuple):
    """One state as a picture: the world rectangle ``bounds`` = (x0, y0, x1, y1)
    to show (y up), the shapes painted in order over ``background``."""

    bounds: tuple[float, float, float, float]
    shapes: tuple[Shape, ...]
    background: Color = (250, 250, 250)


class Env(abc.ABC):
    """Base class of every game. Subclasses are frozen dataclasses whose fields are
    the game's configuration (the ``overrides`` of :func:`envs_jax.make`).

    Besides the contract, a game owns what it knows: its training ``defaults``,
    its hand-written player (:meth:`scripted_action`), its smooth surrogate
    (:meth:`surrogate`; none: not differentiable), the per-agent flags of its
    ``info`` that evaluation reports per episode (``episode_flags``) and a picture
    of a state (:meth:`frame` for a 2-D game, :meth:`positions` for a 3-D one)."""

    spec: EnvSpec
    name: ClassVar[str] = ""
    defaults: ClassVar[TrainDefaults] = TrainDefaults()
    persistent_state: ClassVar[bool] = True
    """Whether an env state may outlive the compiled call that made it: carried
    from one training chunk to the next and through a checkpoint and a resume
    (the trainer's pool of envs with ``--epoch-steps``). True for games whose
    state is JAX arrays; False for ACM, whose state is a handle to host
    simulators that live only as long as the program's reset site and the
    process."""
    role_swap_is_mirror: ClassVar[bool] = True
    """Whether flipping only the role gene of a scenario gives the same game seen
    from the other side (the other genes describe sides, not the ego and its
    opponent). Then, between deterministic players, a vs b on ``psi`` and b vs a
    on the flipped ``psi`` are one game, and the round robin plays it once. ACM:
    False (its genes set the ego's start and the opponent's)."""
    max_games_per_call: ClassVar[int | None] = None
    """Most games one compiled call of a round robin holds unless its caller sets
    it (None: the evaluator's own limit). For games whose state lives in host
    memory (ACM: a JSBSim simulator, about 1 MB a game); a smaller call also
    reports progress and caches its pairs sooner. Chunks play the same games."""
    episode_flags: ClassVar[tuple[str, ...]] = ()
    """Keys of bool ``[num_agents]`` entries of ``info``; evaluation records, per
    episode, whether one was set for an ego agent on the step the episode ended
    (ACM: ``("crashed",)``)."""

    def scripted_action(self, obs: jax.Array) -> jax.Array:
        """The game's hand-written player: observations ``[..., obs_dim]`` (one
        agent's view) to actions ``[..., act_dim]``. Games without one raise."""
        raise NotImplementedError(f"{self.spec.name} has no scripted player")

    @classmethod
    def has_scripted_player(cls) -> bool:
        return cls.scripted_action is not Env.scripted_action

    def frame(self, state: Any) -> Frame:
        """One env's state (unbatched, host arrays) as a :class:`Frame` of shapes, for
        ``gemsjax render``. Games without a 2-D picture raise."""
        raise NotImplementedError(f"{self.spec.name} has no 2-D frame (Env.frame)")

    @classmethod
    def has_frame(cls) -> bool:
        return cls.frame is not Env.frame

    def positions(self, state: Any) -> np.ndarray:
        """World positions ``[..., num_agents, 3]`` (x, y, z up) of every agent of a
        batch of states, on the host, for a 3-D trajectory plot. Games without
        one raise."""
        raise NotImplementedError(f"{self.spec.name} has no 3-D positions (Env.positions)")

    @classmethod
    def has_positions(cls) -> bool:
        return cls.positions is not Env.positions

    def surrogate(self, dense_weight: float | None = None) -> Surrogate | None:
        """A smooth surrogate of the outcome (``dense_weight``: the weight of the
        game's tracking term, None: the game's choice); None: not differentiable."""
        del dense_weight
        return None

    # -- the contract -------------------------------------------------------
    @abc.abstractmethod
    def reset(self, key: jax.Array, psi: jax.Array) -> tuple[Any, jax.Array]:
        """Start an episode of scenario ``psi``: ``(state, obs)``."""

    @abc.abstractmethod
    def step(self, key: jax.Array, state: Any, action: jax.Array):
        """Advance one agent step: ``(state, obs, reward, done, info)``."""

    def ego_mask(self, psi: jax.Array) -> jax.Array:
        """bool ``[..., num_agents]``: the agents the ego controls in scenario ``psi``
        (those on the side the role gene names; ``spec.agent_sides``)."""
        spec = self.spec
        side = spec.clip_psi(psi)[..., spec.role_gene]
        return jnp.asarray(spec.agent_sides, jnp.float32) == side[..., None]

    def step_autoreset(self, key: jax.Array, state: Any, action: jax.Array, psi: jax.Array):
        """One step that restarts a finished episode from ``psi`` (what
        :class:`envs_jax.AutoReset` calls). Returns ``(state, obs, reward, done, info,
        terminal_obs)``, where ``obs`` is the new episode's first observation when
        ``done``.

        The default runs ``step`` and ``reset`` and selects with ``where``, which is
        cheap for the pure-JAX games. Games whose reset is costly or lives outside
        JAX (JSBSim through a host callback) override it to reset only the slots
        that finished, inside the same step.
        """
        k_step, k_reset = jax.random.split(key)
        state, obs, reward, done, info = self.step(k_step, state, action)
        fresh_state, fresh_obs = self.reset(k_reset, psi)
        state = jax.tree.map(lambda f, s: jnp.where(done, f, s), fresh_state, state)
        return state, jnp.where(done, fresh_obs, obs), reward, done, info, obs

    # -- helpers shared by all games -----------------------------------------
    def need_int(self, field: str, low: int = 1, optional: bool = False) -> None:
        """A ValueError naming option ``field`` unless it is an integer >= ``low``
        (or None, when ``optional``). Plain Python: games check their options
        when made (``__post_init__``), before anything is traced."""
        value = getattr(self, field)
        if optional and value is None:
            return
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
            raise ValueError(
                f"{self.name} option {field} must be an integer >= {low}"
                f"{' or None' if optional else ''}, got {value!r}"
            )

    def need_number(self, field: str, low: float | None = None, positive: bool = False) -> None:
        """A ValueError naming option ``field`` unless it is a finite number (>= ``low``;
        > 0 when ``positive``)."""
        value = getattr(self, field)
        ok = (
            not isinstance(value, bool)
            and isinstance(value, numbers.Real)
            and math.isfinite(value)
            and (low is None or value >= low)
            and (not positive or value > 0)
        )
        if not ok:
            bound = " > 0" if positive else f" >= {low}" if low is not None else ""
            raise ValueError(
                f"{self.name} option {field} must be a finite number{bound}, got {value!r}"
            )

    def need_bool(self, field: str) -> None:
        """A ValueError naming option ``field`` unless it is True or False."""
        value = getattr(self, field)
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{self.name} option {field} must be True or False, got {value!r}")

    def check_psi(self, psi) -> jax.Array:
        """Host-boundary check of ``psi``'s shape and dtype, then clip (jit-safe)."""
        psi = _as_float_array(psi, "psi")
        if psi.shape[-1:] != (self.spec.psi_dim,):
            raise ValueError(
                f"{self.spec.name}: psi must end in shape ({self.spec.psi_dim},) "
                f"(genes {self.spec.gene_names}), got shape {tuple(psi.shape)}"
            )
        return self.spec.clip_psi(psi)

    def check_action(self, action) -> jax.Array:
        """Host-boundary check of an action batch's shape and dtype, then clip."""
        action = _as_float_array(action, "action")
        want = (self.spec.num_agents, self.spec.act_dim)
        if action.shape[-2:] != want:
            raise ValueError(
                f"{self.spec.name}: action must end in shape {want} "
                f"[num_agents, act_dim], got shape {tuple(action.shape)}"
            )
        return jnp.clip(action, -1.0, 1.0)


def _as_float_array(x, what: str) -> jax.Array:
    dtype = getattr(x, "dtype", None)
    if dtype is None:
        x = np.asarray(x)
        dtype = x.dtype
    if not (jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer)):
        raise TypeError(f"{what} must be a real-valued array, got dtype {dtype}")
    return jnp.asarray(x, jnp.float32) if not jnp.issubdtype(dtype, jnp.floating) else x


def side_outcome(ego_side: jax.Array, winner: jax.Array) -> jax.Array:
    """Ego outcome from the winning side: ``winner`` is 0 or 1 for a side, -1 for
    none (tie or still running). Returns +1, 0 or -1 as float32."""
    return jnp.where(winner < 0, 0.0, jnp.where(winner == ego_side, 1.0, -1.0)).astype(jnp.float32)


def zero_sum(reward, ego):
    """Half the difference of the two sides' mean rewards ``[N]`` (mask ``ego``)."""
    ego = ego.astype(jnp.float32)
    mine = (reward * ego).sum() / jnp.maximum(ego.sum(), 1.0)
    theirs = (reward * (1.0 - ego)).sum() / jnp.maximum((1.0 - ego).sum(), 1.0)
    return 0.5 * (mine - theirs)

"""The curriculum interface the trainer calls (GEMS, its ablations, the baselines),
and the registry that maps a method's name to its configuration and builder.

A curriculum is a stateless object over an explicit state pytree (in the manner of
evosax strategies): the trainer never looks inside the state, only at the
``Scenarios`` batch it asks for, and hands back what the epoch measured
(:class:`EpochResults`). All methods are pure and jittable; the trainer calls them
inside its compiled epoch and vmaps them over seeds.

A method is one module: a frozen configuration dataclass (its options, one
docstring per field; given as ``--algo-options KEY=VALUE``) and a builder
``(config, Context) -> Curriculum``, registered with :func:`register`.
"""

from __future__ import annotations

import abc
import ast
import dataclasses
import types
import typing
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from gemsjax.genome import GenomeSpec, Scenarios
from gemsjax.library import Library


class Context(NamedTuple):
    """What a builder gets besides its own options."""

    env: Any  # the run's game (envs_jax.Env, with its options), not auto-reset
    actor: Any  # the flax actor module; params come from the library or the ego
    genome: GenomeSpec  # the scenario genome of the game
    num_scenarios: int  # the curriculum size M_train
    mutation_rate: float  # the genetic methods' mutation rate (paper Table 9)


class EpochResults(NamedTuple):
    """What one epoch measured, per scenario (``[M_train]``), and the learner after it."""

    outcome: jax.Array  # mean G over the scenario's finished episodes (0 with none)
    regret: jax.Array  # mean positive GAE advantage over its steps (PLR; 0 with none)
    init_value: jax.Array  # ego critic's value of the scenario's first observation
    episodes: jax.Array  # finished episodes (whole ones: the trainer credits no other)
    library: Library  # the library after the ego joined it
    params: Any  # the ego's {"actor", "critic"} parameters after the epoch
    steps: Any = None
    """Ego agent-steps each scenario was played for ([M_train]); None: every scenario
    played from its start for a whole episode limit (whole-episode epochs). With
    ``--epoch-steps`` a generation may leave scenarios unplayed (steps 0, regret 0)
    or unfinished (episodes 0, outcome 0)."""


class Curriculum(abc.ABC):
    """Makes the scenarios of each epoch from the results of the last."""

    @abc.abstractmethod
    def init(self, key: jax.Array, library: Library) -> Any:
        """The state of the first epoch."""

    @abc.abstractmethod
    def scenarios(self, state: Any) -> Scenarios:
        """The ``M_train`` scenarios to train on this epoch."""

    @abc.abstractmethod
    def update(self, key: jax.Array, state: Any, results: EpochResults) -> Any:
        """Next epoch's state from this epoch's results."""

    def learn_weight(self, state: Any) -> jax.Array:
        """float ``[M_train]``: how much the learner trains on each scenario this
        epoch (1: fully; 0: the scenario is played and measured, but its samples
        make no gradient step, robust PLR's rule for newly sampled levels)."""
        return jnp.ones((self.scenarios(state).num,), jnp.float32)

    def extra_steps(self, state: Any) -> jax.Array:
        """Env steps the method has spent outside training (evaluation games), in
        total so far, as float32 (a count that may pass int32 in a long run); 0
        for methods that play none."""
        del state
        return jnp.zeros((), jnp.float32)

    def replace_scenarios(self, state: Any, scenarios: Scenarios) -> Any:
        """``state`` with its scenarios replaced (what GenOpt refinement needs of a
        method whose state holds its population); methods without one raise."""
        raise NotImplementedError(f"{type(self).__name__} does not hold a population")


# -- the registry --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class NoOptions:
    """A method without options."""


@dataclasses.dataclass(frozen=True)
class Method:
    """A registered curriculum method."""

    name: str
    config: type
    """Frozen dataclass of the method's options."""
    build: Callable[[Any, Context], Curriculum]
    defaults: tuple[tuple[str, Any], ...] = ()
    """Option values that differ from the config class's defaults (an ablation is
    its method with one switch set)."""
    refinable: bool = False
    """Its curriculum plays evolved GenOpt tables, so ``--genopt-grad-steps``
    (gradient refinement of them) applies."""
    summary: str = ""

    def options(self, items: tuple[str, ...] = ()) -> Any:
        """The method's config from ``KEY=VALUE`` items (typed, checked by name)."""
        base = dataclasses.replace(self.config(), **dict(self.defaults))
        return parse_options(self.name, base, items)


_METHODS: dict[str, Method] = {}


def register(
    name: str,
    config: type = NoOptions,
    *,
    defaults: dict[str, Any] | None = None,
    refinable: bool = False,
    summary: str = "",
    replace: bool = False,
):
    """Decorator registering ``build(config, ctx) -> Curriculum`` as method ``name``."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a method's name is an identifier, got {name!r}")
    if not dataclasses.is_dataclass(config):
        raise TypeError(f"{name}: config must be a dataclass, got {config!r}")

    def deco(build):
        if name in _METHODS and not replace:
            raise ValueError(f"method {name!r} is registered already (pass replace=True)")
        defaults_t = tuple(sorted((defaults or {}).items()))
        _METHODS[name] = Method(name, config, build, defaults_t, refinable, summary)
        return build

    return deco


def registered() -> list[str]:
    """Names of every registered method."""
    return sorted(_METHODS)


def method(name: str) -> Method:
    if name not in _METHODS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(registered())}")
    return _METHODS[name]


def parse_options(owner: str, base: Any, items: tuple[str, ...]) -> Any:
    """``base`` (a dataclass) with ``KEY=VALUE`` items applied; values read as
    Python literals and checked against the field's type."""
    fields = {f.name: f for f in dataclasses.fields(base)}
    hints = typing.get_type_hints(type(base))
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{owner}: options are KEY=VALUE, got {item!r}")
        if key not in fields:
            known = ", ".join(sorted(fields)) or "none"
            raise ValueError(f"{owner}: unknown option {key!r}; options: {known}")
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            value = text.strip()
        changes[key] = check_type(f"{owner} option {key}", value, hints[key])
    return dataclasses.replace(base, **changes)


def check_type(what: str, value: Any, hint: Any) -> Any:
    """``value`` as type ``hint`` (int, float, bool, str, tuples of them, Optional),
    or a ValueError that names ``what``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return check_type(what, value, arg)
            except ValueError as e:
                errors.append(e)
        if len(errors) == 1:  # X | None: say what X wants
            raise errors[0]
        raise ValueError(f"{what}: expected {hint}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            raise ValueError(f"{what}: expected a tuple, got {value!r}")
        inner = args[0] if args else Any
        return tuple(check_type(what, v, inner) for v in value)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"{what}: expected True or False, got {value!r}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ValueError(f"{what}: expected an integer, got {value!r}")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ValueError(f"{what}: expected a number, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"{what}: expected text, got {value!r}")
    return value


def options_items(options: Any) -> tuple[str, ...]:
    """Every field of a method's config as ``KEY=VALUE`` (what ``parse_options``
    reads back to the same config)."""
    return tuple(f"{f.name}={getattr(options, f.name)!r}" for f in dataclasses.fields(options))

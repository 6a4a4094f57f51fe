"""The curriculum interface the trainer calls (GEMS, its ablations, the baselines).

A curriculum is a stateless object over an explicit state pytree (in the manner of
evosax strategies): the trainer never looks inside the state, only at the
``Scenarios`` batch it asks for, and hands back what the epoch measured
(:class:`EpochResults`). All methods are pure and jittable; the trainer calls them
inside its compiled epoch and vmaps them over seeds.

Static things a method needs besides its configuration (the game, the actor
module, to play evaluation matches as PSRO and GC do) are given to its builder
as :class:`Tools`.
"""

from __future__ import annotations

import abc
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from gemsjax.genome import Scenarios
from gemsjax.library import Library


class Tools(NamedTuple):
    """Static helpers for curricula that play games of their own."""

    env: Any  # the base game (envs_jax.Env), not auto-reset
    actor: Any  # the flax actor module; params from the library or the ego


class EpochResults(NamedTuple):
    """What one epoch measured, per scenario (``[M_train]``), and the learner after it."""

    outcome: jax.Array  # mean G over the scenario's finished episodes
    regret: jax.Array  # mean positive GAE advantage over its steps (PLR)
    init_value: jax.Array  # ego critic's value of the scenario's first observation
    episodes: jax.Array  # finished episodes
    library: Library  # the library after the ego joined it
    params: Any  # the ego's {"actor", "critic"} parameters after the epoch


class Curriculum(abc.ABC):
    """Makes the scenarios of each epoch from the results of the last."""

    genopt_zero_action: bool = False
    """True when the open-loop opponent plays the zero action (the No-OP ablation)."""

    @abc.abstractmethod
    def init(self, key: jax.Array, library: Library) -> Any:
        """The state of the first epoch."""

    @abc.abstractmethod
    def scenarios(self, state: Any) -> Scenarios:
        """The ``M_train`` scenarios to train on this epoch."""

    @abc.abstractmethod
    def update(self, key: jax.Array, state: Any, results: EpochResults) -> Any:
        """Next epoch's state from this epoch's results."""

    def extra_steps(self, state: Any) -> jax.Array:
        """Env steps the method has spent outside training (evaluation games), in
        total so far; 0 for methods that play none."""
        del state
        return jnp.zeros((), jnp.int32)

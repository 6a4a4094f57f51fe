"""The curriculum interface the trainer calls (GEMS, its ablations, the baselines).

A curriculum is a stateless object over an explicit state pytree (in the manner of
evosax strategies): the trainer never sees what is inside the state, only the
``Scenarios`` batch it asks for and the per-scenario results it hands back. All
methods are pure and jittable, and the trainer vmaps them over seeds.
"""

from __future__ import annotations

import abc
from typing import Any

import jax

from gemsjax.genome import Scenarios


class Curriculum(abc.ABC):
    """Makes the scenarios of each epoch from the results of the last."""

    genopt_zero_action: bool = False
    """True when the open-loop opponent plays the zero action (the No-OP ablation)."""

    @abc.abstractmethod
    def init(self, key: jax.Array, library_size: jax.Array) -> Any:
        """The state of the first epoch."""

    @abc.abstractmethod
    def scenarios(self, state: Any) -> Scenarios:
        """The ``M_train`` scenarios to train on this epoch."""

    @abc.abstractmethod
    def update(
        self,
        key: jax.Array,
        state: Any,
        outcome: jax.Array,
        regret: jax.Array,
        library_size: jax.Array,
    ) -> Any:
        """Next epoch's state from this epoch's mean outcome ``G`` and regret per
        scenario (both ``[M_train]``) and the library size after this epoch."""

    def extra_steps(self, state: Any) -> jax.Array:
        """Env steps the method spent outside training (evaluation games); 0 here."""
        del state
        return jax.numpy.zeros((), jax.numpy.int32)

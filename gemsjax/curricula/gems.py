"""GEMS: the genetic curriculum of the paper (Algorithm 1, sections 3.3-3.4)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from gemsjax import genetic, genome
from gemsjax.curricula.base import Curriculum


@dataclasses.dataclass(frozen=True)
class GEMS(Curriculum):
    """The curriculum state is the population of scenarios itself (with
    ``genopt_grad`` on: a :class:`GradState` holding it)."""

    spec: genome.GenomeSpec
    config: genetic.GeneticConfig
    genopt_zero_action: bool = False
    genopt_grad: Any = None
    """Gradient refinement of the GenOpt tables after each genetic step
    (``--genopt-grad-steps``; a :class:`GenOptGrad`); None: off, the paper's method."""

    def init(self, key, library):
        population = genome.random_scenarios(
            key, self.spec, self.config.m_train, library.size, self.config.allow_genopt
        )
        if self.genopt_grad is None:
            return population
        return GradState(population, jnp.zeros((), jnp.int32))

    def scenarios(self, state):
        return state if self.genopt_grad is None else state.population

    def update(self, key, state, results):
        population = state if self.genopt_grad is None else state.population
        children = genetic.next_generation(
            key,
            population,
            results.outcome,
            results.regret,
            self.config,
            results.library.size,
            self.spec,
        )
        if self.genopt_grad is None:
            return children
        return self.genopt_grad.apply(jax.random.fold_in(key, 1), state, children, results)

    def extra_steps(self, state):
        if self.genopt_grad is None:
            return super().extra_steps(state)
        return state.grad_steps


# -- --genopt-grad-steps: gradient refinement of the GenOpt tables ---------------------


@struct.dataclass
class GradState:
    population: genome.Scenarios
    grad_steps: jax.Array  # int32: env steps of the refinement rollouts so far


@dataclasses.dataclass(frozen=True)
class GenOptGrad:
    """After the genetic step, ``steps`` Adam steps (``lr``) on every child's GenOpt
    actions toward an ego loss on the child's ``psi``, against the ego's actor after
    this epoch (:func:`gemsjax.differentiable.refine_genopt`). Each step is one
    episode of ``game.steps`` env steps per scenario, forward and backward; they
    count in ``extra_steps``."""

    game: Any  # gemsjax.differentiable.DiffGame
    steps: int
    lr: float

    def apply(self, key, state: GradState, children, results) -> GradState:
        from gemsjax.differentiable import refine_genopt

        refined = refine_genopt(
            self.game, results.params["actor"], children, key, self.steps, self.lr
        )
        spent = jnp.int32(self.steps * children.num * self.game.steps)
        return GradState(refined, state.grad_steps + spent)


def with_genopt_grad(curriculum, config, actor):
    """``curriculum`` with ``--genopt-grad-steps`` applied (a GEMS curriculum of a
    resolved ``config`` with ``genopt_grad_steps > 0``); otherwise unchanged."""
    steps = getattr(config, "genopt_grad_steps", 0)
    if not steps or not isinstance(curriculum, GEMS):
        return curriculum
    from gemsjax.differentiable import DiffGame

    grad = GenOptGrad(DiffGame(config.env, actor), steps, float(config.genopt_grad_lr))
    return dataclasses.replace(curriculum, genopt_grad=grad)

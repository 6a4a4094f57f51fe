"""GEMS: the genetic curriculum of the paper (Algorithm 1, sections 3.3-3.4)."""

from __future__ import annotations

import dataclasses

from gemsjax import genetic, genome
from gemsjax.curricula.base import Curriculum


@dataclasses.dataclass(frozen=True)
class GEMS(Curriculum):
    """The curriculum state is the population of scenarios itself."""

    spec: genome.GenomeSpec
    config: genetic.GeneticConfig
    genopt_zero_action: bool = False

    def init(self, key, library_size):
        return genome.random_scenarios(
            key, self.spec, self.config.m_train, library_size, self.config.allow_genopt
        )

    def scenarios(self, state):
        return state

    def update(self, key, state, outcome, regret, library_size):
        return genetic.next_generation(
            key, state, outcome, regret, self.config, library_size, self.spec
        )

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

    def init(self, key, library):
        return genome.random_scenarios(
            key, self.spec, self.config.m_train, library.size, self.config.allow_genopt
        )

    def scenarios(self, state):
        return state

    def update(self, key, state, results):
        return genetic.next_generation(
            key,
            state,
            results.outcome,
            results.regret,
            self.config,
            results.library.size,
            self.spec,
        )

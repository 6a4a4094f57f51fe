"""GEMS: the genetic curriculum of the paper (Algorithm 1, sections 3.3-3.4), and
the ablations of section 5.3 that are GEMS with one switch set."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from gemsjax import genetic, genome
from gemsjax.curricula.base import Context, Curriculum, register


@dataclasses.dataclass(frozen=True)
class GEMSConfig:
    """GEMS's switches (every one on: the paper's method; each ablation turns one
    off, paper 5.3)."""

    use_regret: bool = True
    """Weight fitness by regret (off: NoRegret, ``p ∝ 1 - G``)."""
    use_outcome: bool = True
    """Weight fitness by ``1 - G`` (off: NoVic, ``p ∝ regret``)."""
    use_crossover: bool = True
    """Make children by crossover (off: NoCrossover, copies of parents, then mutation)."""
    allow_genopt: bool = True
    """Allow the GenOpt opponent (off: NoGenOpt, opponents from the library only)."""
    genopt_zero_action: bool = False
    """The GenOpt opponent plays the zero action (No-OP: its table still evolves
    but what the trainer plays is all zeros)."""
    evolve_psi: bool = True
    """Breed the start parameters ``psi`` (off: every generation's scenarios get
    fresh uniform ``psi``, as FSP's do, and the genetic step chooses opponents
    and GenOpt's scripts only). Not one of the paper's ablations: a factor for
    finding what moves GEMS's rank."""
    evolve_opponent: bool = True
    """Breed the opponent gene (off: every generation's scenarios draw their
    opponent afresh as a random scenario does, GenOpt with the prior
    ``--genopt-prob``, else a uniform checkpoint; GenOpt's script and ``psi``
    still evolve). Not one of the paper's ablations, like ``evolve_psi``."""


@dataclasses.dataclass(frozen=True)
class GEMS(Curriculum):
    """The curriculum state is the population of scenarios itself."""

    spec: genome.GenomeSpec
    config: genetic.GeneticConfig
    genopt_zero_action: bool = False
    evolve_psi: bool = True
    evolve_opponent: bool = True

    def init(self, key, library):
        return genome.random_scenarios(
            key, self.spec, self.config.m_train, library.size, self.config.allow_genopt
        )

    def scenarios(self, state):
        if self.genopt_zero_action:
            return state.replace(genopt_action=jnp.zeros_like(state.genopt_action))
        return state

    def update(self, key, state, results):
        children = genetic.next_generation(
            key,
            state,
            results.outcome,
            results.regret,
            self.config,
            results.library.size,
            self.spec,
        )
        if self.evolve_psi and self.evolve_opponent:
            return children
        # A key of its own, so the bred genes are those GEMS itself would breed.
        fresh = genome.random_scenarios(
            jax.random.fold_in(key, 1),
            self.spec,
            children.num,
            results.library.size,
            self.config.allow_genopt,
        )
        if not self.evolve_psi:
            children = children.replace(psi=fresh.psi)
        if not self.evolve_opponent:
            children = children.replace(opponent=fresh.opponent)
        return children

    def replace_scenarios(self, state, scenarios):
        del state
        return scenarios


def _build(config: GEMSConfig, ctx: Context) -> GEMS:
    switches = genetic.GeneticConfig(
        m_train=ctx.num_scenarios,
        mutation_rate=ctx.mutation_rate,
        use_regret=config.use_regret,
        use_outcome=config.use_outcome,
        use_crossover=config.use_crossover,
        allow_genopt=config.allow_genopt,
    )
    return GEMS(
        ctx.genome,
        switches,
        config.genopt_zero_action,
        config.evolve_psi,
        config.evolve_opponent,
    )


_FITNESS = "genetic curriculum over (opponent, GenOpt script, psi), fitness regret x (1 - G)"
register("gems", GEMSConfig, refinable=True, summary=f"GEMS: {_FITNESS}")(_build)
register(
    "gems_noregret",
    GEMSConfig,
    defaults={"use_regret": False},
    refinable=True,
    summary="GEMS ablation: fitness 1 - G only",
)(_build)
register(
    "gems_novic",
    GEMSConfig,
    defaults={"use_outcome": False},
    refinable=True,
    summary="GEMS ablation: fitness regret only",
)(_build)
register(
    "gems_nocrossover",
    GEMSConfig,
    defaults={"use_crossover": False},
    refinable=True,
    summary="GEMS ablation: no crossover",
)(_build)
register(
    "gems_nogenopt",
    GEMSConfig,
    defaults={"allow_genopt": False},
    summary="GEMS ablation: no GenOpt opponent",
)(_build)
register(
    "gems_noop",
    GEMSConfig,
    defaults={"genopt_zero_action": True},
    summary="GEMS ablation: the GenOpt opponent plays the zero action",
)(_build)

"""Curriculum methods selectable with ``--algo``."""

from __future__ import annotations

from collections.abc import Callable

from gemsjax.curricula.base import Curriculum, EpochResults, Tools

_BUILDERS: dict[str, Callable] = {}


def register(name: str):
    def deco(fn):
        _BUILDERS[name] = fn
        return fn

    return deco


def registered() -> list[str]:
    return sorted(_BUILDERS)


def make(name: str, config, tools: Tools) -> Curriculum:
    """Build method ``name`` for a resolved ``TrainConfig``; ``tools`` gives the game
    and the actor module. A builder is ``(config, tools) -> Curriculum``. A GEMS
    curriculum gets ``--genopt-grad-steps`` here (unchanged when 0)."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(registered())}")
    from gemsjax.curricula.gems import with_genopt_grad

    return with_genopt_grad(_BUILDERS[name](config, tools), config, tools.actor)


def genome_spec(config, tools: Tools):
    from gemsjax import genome

    return genome.GenomeSpec.from_env_spec(tools.env.spec, l_max=config.genopt_rows)


def genetic_config(config, **switches):
    from gemsjax import genetic

    return genetic.GeneticConfig(
        m_train=config.scenarios, mutation_rate=config.mutation_rate, **switches
    )


@register("gems")
def _gems(config, tools):
    from gemsjax.curricula.gems import GEMS

    return GEMS(genome_spec(config, tools), genetic_config(config))


@register("fsp")
def _fsp(config, tools):
    from gemsjax.curricula.fsp import DomainRandomised

    return DomainRandomised(genome_spec(config, tools), config.scenarios, "uniform")


@register("selfplay")
def _selfplay(config, tools):
    from gemsjax.curricula.fsp import DomainRandomised

    return DomainRandomised(genome_spec(config, tools), config.scenarios, "latest")


@register("psro")
def _psro(config, tools):
    from gemsjax.curricula.psro import PSRO

    b = config.baselines
    return PSRO(
        genome_spec(config, tools),
        tools.env,
        tools.actor,
        config.scenarios,
        b.psro_match_times,
        b.psro_solver_iters,
        b.psro_eval_chunk,
    )


@register("gc_fsp")
def _gc_fsp(config, tools):
    from gemsjax.curricula.gc import GeneticCurriculum

    return GeneticCurriculum(
        genome_spec(config, tools),
        tools.env,
        tools.actor,
        config.scenarios,
        config.baselines.gc_eval_size,
        config.mutation_rate,
    )


@register("spdl_fsp")
def _spdl_fsp(config, tools):
    from gemsjax.curricula.spdl import SPDL

    b = config.baselines
    return SPDL(
        genome_spec(config, tools),
        config.scenarios,
        penalty=b.spdl_penalty,
        offset=b.spdl_offset,
        max_kl=b.spdl_max_kl,
        init_std=b.spdl_init_std,
        opt_steps=b.spdl_opt_steps,
        lr=b.spdl_lr,
    )


@register("maestro")
def _maestro(config, tools):
    from gemsjax.curricula.maestro import LevelReplay

    b = config.baselines
    return LevelReplay(
        spec=genome_spec(config, tools),
        num_scenarios=config.scenarios,
        buffer_size=b.maestro_buffer,
        exploration=b.maestro_exploration,
        replay_prob=b.plr_replay_prob,
        temperature=b.plr_temperature,
        staleness=b.plr_staleness,
        coplayer=True,
        allow_genopt=False,
    )


# -- ablations of GEMS (paper 5.3) ----------------------------------------------------


def _gems_with(config, tools, genopt_zero_action=False, **switches):
    from gemsjax.curricula.gems import GEMS

    return GEMS(
        genome_spec(config, tools),
        genetic_config(config, **switches),
        genopt_zero_action=genopt_zero_action,
    )


@register("gems_noregret")
def _gems_noregret(config, tools):
    return _gems_with(config, tools, use_regret=False)


@register("gems_novic")
def _gems_novic(config, tools):
    return _gems_with(config, tools, use_outcome=False)


@register("gems_nocrossover")
def _gems_nocrossover(config, tools):
    return _gems_with(config, tools, use_crossover=False)


@register("gems_nogenopt")
def _gems_nogenopt(config, tools):
    return _gems_with(config, tools, allow_genopt=False)


@register("gems_noop")
def _gems_noop(config, tools):
    return _gems_with(config, tools, genopt_zero_action=True)


@register("gems_nogenetic")
def _gems_nogenetic(config, tools):
    from gemsjax.curricula.ablations import no_genetic

    return no_genetic(genome_spec(config, tools), config)


__all__ = ["Curriculum", "EpochResults", "Tools", "make", "register", "registered"]

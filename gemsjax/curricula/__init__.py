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
    and the actor module. A builder is ``(config, tools) -> Curriculum``."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(registered())}")
    return _BUILDERS[name](config, tools)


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


__all__ = ["Curriculum", "EpochResults", "Tools", "make", "register", "registered"]
